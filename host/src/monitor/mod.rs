//! Watching the guarantee in deployment. The filter's bound on false
//! rejections holds while deployment transitions are exchangeable with the
//! calibration episodes; a world that changes (a new obstacle, a worn
//! actuator, a policy that wanders elsewhere) breaks it silently. The
//! monitor turns the executed transitions' scores, one per control step,
//! into smoothed conformal p-values ([`pvalue`]) and bets against
//! exchangeability with a conformal test martingale ([`martingale`]). Its
//! alarm, M_t >= 1/delta, has Ville's guarantee: under exchangeability the
//! probability that it ever fires, over the whole deployment, is at most
//! delta. CUSUM and Shiryaev-Roberts statistics on the same p-values
//! ([`change`]) react faster without that guarantee, and adaptive conformal
//! inference ([`aci`]) is an opt-in, different guarantee.
//!
//! A monitor's state ([`MonitorState`]) is saved and restored whole, so a
//! robot's reboot does not reset the evidence.

pub mod aci;
pub mod change;
pub mod episodes;
pub mod log;
pub mod martingale;
pub mod pvalue;
pub mod simulate;
pub mod surprise;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::seeds::stream_seed;
use crate::{Error, Result};
pub use aci::Aci;
pub use change::ChangeStatistics;
pub use martingale::{Kind, Martingale};
pub use pvalue::Reference;

/// The change statistics' default alarm level: a mean run of at least
/// 10^4 steps (about 17 minutes at 10 Hz) between false alarms of
/// Shiryaev-Roberts on an unchanged world.
pub const DEFAULT_CHANGE_THRESHOLD: f64 = 1e4;

/// How a monitor bets and when it alarms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MonitorConfig {
    pub martingale: Kind,
    /// The martingale alarms at M_t >= 1/delta.
    pub delta: f64,
    /// Seeds the p-values' tie-breaking uniforms; the uniform of step t
    /// depends only on (seed, t), so a restored monitor draws on as if it
    /// had never stopped.
    pub seed: u64,
    pub reference: Reference,
    /// CUSUM and Shiryaev-Roberts alarm at this value (default
    /// [`DEFAULT_CHANGE_THRESHOLD`]). For them a level A bounds the mean
    /// time to a false alarm (at least A steps for Shiryaev-Roberts), not
    /// its probability: over a deployment much longer than A a false alarm
    /// is expected.
    pub change_threshold: Option<f64>,
    /// Adaptive conformal inference at (target alpha, gamma); opt-in.
    pub aci: Option<(f64, f64)>,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        MonitorConfig {
            martingale: Kind::Mixture,
            delta: 0.01,
            seed: 0,
            reference: Reference::Online,
            change_threshold: None,
            aci: None,
        }
    }
}

impl MonitorConfig {
    pub fn check(&self) -> Result<()> {
        self.martingale.check().map_err(Error::Usage)?;
        if !(self.delta > 0.0 && self.delta < 1.0) {
            return Err(Error::Usage(format!(
                "the monitor's delta must lie in (0, 1), not {}",
                self.delta
            )));
        }
        if let Some(a) = self
            .change_threshold
            .filter(|a| !(*a > 1.0 && a.is_finite()))
        {
            return Err(Error::Usage(format!(
                "the change statistics' alarm threshold must be a finite number above 1, not {a}"
            )));
        }
        if let Some((alpha, gamma)) = self.aci {
            Aci::new(alpha, gamma).map_err(Error::Usage)?;
        }
        Ok(())
    }

    fn change_log_threshold(&self) -> f64 {
        self.change_threshold
            .unwrap_or(DEFAULT_CHANGE_THRESHOLD)
            .ln()
    }
}

/// What one step did to the monitor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MonitorUpdate {
    /// Steps seen, this one included.
    pub t: u64,
    pub p_value: f64,
    /// M_t, and its logarithm (the value may overflow to +inf; the log does
    /// not).
    pub martingale: f64,
    pub log_martingale: f64,
    /// The martingale has reached 1/delta at some step so far (the alarm
    /// stays raised until `reset`), and the first such step.
    pub alarm: bool,
    pub alarm_at: Option<u64>,
    pub log_cusum: f64,
    pub log_shiryaev_roberts: f64,
    /// The change statistics' alarms (no Ville guarantee), first steps.
    pub cusum_alarm_at: Option<u64>,
    pub shiryaev_roberts_alarm_at: Option<u64>,
    /// With ACI: whether this step was an error at its level, and the level
    /// the next step is thresholded at.
    pub aci_error: Option<bool>,
    pub aci_alpha: Option<f64>,
}

/// A monitor's whole state, for saving across a reboot (JSON through
/// serde). It holds the online reference scores, so it grows by one score
/// a step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MonitorState {
    pub format: String,
    pub config: MonitorConfig,
    /// sha256 of the calibration scores the monitor started from: a state
    /// is restored only onto the same calibration.
    pub calibration_sha256: String,
    pub n_calibration: usize,
    pub t: u64,
    pub martingale: Martingale,
    pub change: ChangeStatistics,
    pub alarm_at: Option<u64>,
    pub cusum_alarm_at: Option<u64>,
    pub shiryaev_roberts_alarm_at: Option<u64>,
    pub aci: Option<Aci>,
    /// The scores seen since the calibration (online reference only);
    /// +inf (an unscorable transition) is written as null.
    #[serde(with = "infinite_as_null")]
    pub seen: Vec<f32>,
}

/// JSON has no infinity: a score of +inf goes out as null and comes back.
mod infinite_as_null {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &[f32], s: S) -> Result<S::Ok, S::Error> {
        let out: Vec<Option<f32>> = v.iter().map(|x| x.is_finite().then_some(*x)).collect();
        out.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        let v: Vec<Option<f32>> = Vec::deserialize(d)?;
        Ok(v.into_iter().map(|x| x.unwrap_or(f32::INFINITY)).collect())
    }
}

pub const STATE_FORMAT: &str = "oodtool-monitor-1";

impl MonitorState {
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a monitor state serializes")
    }

    /// Reads a state saved by [`MonitorState::to_json`]; the floats read
    /// back bit for bit, so a restored monitor goes on the same path.
    pub fn from_json(text: &str) -> Result<MonitorState> {
        serde_json::from_str(text).map_err(|e| Error::Usage(format!("not a monitor state: {e}")))
    }
}

fn fingerprint(scores: &[f32]) -> String {
    let mut sorted = scores.to_vec();
    sorted.sort_by(f32::total_cmp);
    let mut h = Sha256::new();
    for s in &sorted {
        h.update(s.to_le_bytes());
    }
    format!("{:x}", h.finalize())
}

/// A uniform in [0, 1) from (seed, t) alone.
fn uniform(seed: u64, t: u64) -> f64 {
    (stream_seed(seed, t as usize) >> 11) as f64 / (1u64 << 53) as f64
}

/// The monitor: feed it one executed transition per control step.
#[derive(Debug, Clone)]
pub struct Monitor {
    config: MonitorConfig,
    calibration: Vec<f32>,
    calibration_sha256: String,
    ranked: pvalue::Ranked,
    t: u64,
    martingale: Martingale,
    change: ChangeStatistics,
    alarm_at: Option<u64>,
    cusum_alarm_at: Option<u64>,
    shiryaev_roberts_alarm_at: Option<u64>,
    aci: Option<Aci>,
    seen: Vec<f32>,
}

impl Monitor {
    /// A monitor over the calibration scores behind the filter's
    /// thresholds.
    pub fn new(calibration: &[f32], config: MonitorConfig) -> Result<Monitor> {
        config.check()?;
        if calibration.is_empty() {
            return Err(Error::Usage(
                "the monitor needs the calibration scores; there are none".into(),
            ));
        }
        if let Some(i) = calibration.iter().position(|s| !s.is_finite()) {
            return Err(Error::Usage(format!(
                "calibration score {i} is not finite ({})",
                calibration[i]
            )));
        }
        let mut sorted = calibration.to_vec();
        sorted.sort_by(f32::total_cmp);
        Ok(Monitor {
            ranked: pvalue::Ranked::new(&sorted, config.reference),
            calibration_sha256: fingerprint(&sorted),
            calibration: sorted,
            t: 0,
            martingale: Martingale::new(config.martingale),
            change: ChangeStatistics::new(),
            alarm_at: None,
            cusum_alarm_at: None,
            shiryaev_roberts_alarm_at: None,
            aci: config
                .aci
                .map(|(a, g)| Aci::new(a, g).expect("checked with the config")),
            seen: Vec::new(),
            config,
        })
    }

    pub fn config(&self) -> &MonitorConfig {
        &self.config
    }

    /// One step: the score of the transition actually executed (NaN or
    /// +inf when it could not be scored: it fails closed, ranking above
    /// every calibration score).
    pub fn update_score(&mut self, score: f32) -> MonitorUpdate {
        let t = self.t + 1;
        let p = self.ranked.p_value(score, uniform(self.config.seed, t));
        if self.config.reference == Reference::Online {
            self.seen
                .push(if score.is_nan() { f32::INFINITY } else { score });
        }
        let aci_error = self
            .aci
            .as_mut()
            .map(|a| a.update(&self.calibration, score));
        self.step(p, aci_error)
    }

    /// One step from a p-value the caller computed (it must be valid: at
    /// most uniform under exchangeability). The online reference does not
    /// grow, and ACI, which needs the score, is not updated.
    pub fn update_p_value(&mut self, p: f64) -> Result<MonitorUpdate> {
        if !(0.0..=1.0).contains(&p) {
            return Err(Error::Usage(format!(
                "a p-value must lie in [0, 1], not {p}"
            )));
        }
        Ok(self.step(p, None))
    }

    fn step(&mut self, p: f64, aci_error: Option<bool>) -> MonitorUpdate {
        self.t += 1;
        let t = self.t;
        self.martingale.update(p);
        self.change.update(p);
        if self.alarm_at.is_none() && self.martingale.log_value >= (1.0 / self.config.delta).ln() {
            self.alarm_at = Some(t);
        }
        let a = self.config.change_log_threshold();
        if self.cusum_alarm_at.is_none() && self.change.log_cusum >= a {
            self.cusum_alarm_at = Some(t);
        }
        if self.shiryaev_roberts_alarm_at.is_none() && self.change.log_shiryaev_roberts >= a {
            self.shiryaev_roberts_alarm_at = Some(t);
        }
        MonitorUpdate {
            t,
            p_value: p,
            martingale: self.martingale.log_value.exp(),
            log_martingale: self.martingale.log_value,
            alarm: self.alarm_at.is_some(),
            alarm_at: self.alarm_at,
            log_cusum: self.change.log_cusum,
            log_shiryaev_roberts: self.change.log_shiryaev_roberts,
            cusum_alarm_at: self.cusum_alarm_at,
            shiryaev_roberts_alarm_at: self.shiryaev_roberts_alarm_at,
            aci_error,
            aci_alpha: self.aci.map(|a| a.alpha_t),
        }
    }

    /// The threshold ACI sets for the next step, when it is on.
    pub fn aci_tau(&self) -> Option<f32> {
        self.aci.map(|a| Aci::tau(&self.calibration, a.alpha_t))
    }

    pub fn aci(&self) -> Option<&Aci> {
        self.aci.as_ref()
    }

    /// Starts over: M = 1, no alarm, the online reference back to the
    /// calibration scores (after a change has been dealt with, say).
    pub fn reset(&mut self) {
        *self = Monitor::new(&self.calibration, self.config).expect("a valid monitor");
    }

    pub fn state(&self) -> MonitorState {
        MonitorState {
            format: STATE_FORMAT.into(),
            config: self.config,
            calibration_sha256: self.calibration_sha256.clone(),
            n_calibration: self.calibration.len(),
            t: self.t,
            martingale: self.martingale.clone(),
            change: self.change,
            alarm_at: self.alarm_at,
            cusum_alarm_at: self.cusum_alarm_at,
            shiryaev_roberts_alarm_at: self.shiryaev_roberts_alarm_at,
            aci: self.aci,
            seen: self.seen.clone(),
        }
    }

    /// A monitor as it was when `state` was taken, over the same
    /// calibration scores (refused for any other).
    pub fn restore(calibration: &[f32], state: MonitorState) -> Result<Monitor> {
        if state.format != STATE_FORMAT {
            return Err(Error::Usage(format!(
                "not a monitor state of this version (format `{}`, expected `{STATE_FORMAT}`)",
                state.format
            )));
        }
        let mut m = Monitor::new(calibration, state.config)?;
        if m.calibration_sha256 != state.calibration_sha256 {
            return Err(Error::Usage(format!(
                "the monitor state was taken over other calibration scores ({} of them, sha256 {}); \
                 this detector has {} (sha256 {})",
                state.n_calibration,
                state.calibration_sha256,
                m.calibration.len(),
                m.calibration_sha256
            )));
        }
        if state.martingale.kind != state.config.martingale || state.seen.len() as u64 > state.t {
            return Err(Error::Usage(
                "the monitor state is inconsistent (its martingale or its seen scores do not match its config)"
                    .into(),
            ));
        }
        if state.config.reference == Reference::Online {
            let mut all = m.calibration.clone();
            all.extend_from_slice(&state.seen);
            m.ranked = pvalue::Ranked::new(&all, Reference::Online);
        }
        m.t = state.t;
        m.martingale = state.martingale;
        m.change = state.change;
        m.alarm_at = state.alarm_at;
        m.cusum_alarm_at = state.cusum_alarm_at;
        m.shiryaev_roberts_alarm_at = state.shiryaev_roberts_alarm_at;
        m.aci = state.aci;
        m.seen = state.seen;
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cal() -> Vec<f32> {
        (0..200).map(|i| (i as f32 * 0.37).sin()).collect()
    }

    #[test]
    fn saving_and_restoring_gives_the_same_path() {
        let config = MonitorConfig {
            aci: Some((0.1, 0.01)),
            seed: 5,
            ..MonitorConfig::default()
        };
        let scores: Vec<f32> = (0..300)
            .map(|i| (i as f32 * 0.11).cos() + i as f32 / 300.0)
            .collect();
        let mut whole = Monitor::new(&cal(), config).unwrap();
        let path: Vec<MonitorUpdate> = scores.iter().map(|&s| whole.update_score(s)).collect();
        let mut first = Monitor::new(&cal(), config).unwrap();
        for &s in &scores[..120] {
            first.update_score(s);
        }
        let json = serde_json::to_string(&first.state()).unwrap();
        let state: MonitorState = serde_json::from_str(&json).unwrap();
        let mut second = Monitor::restore(&cal(), state).unwrap();
        let resumed: Vec<MonitorUpdate> = scores[120..]
            .iter()
            .map(|&s| second.update_score(s))
            .collect();
        let first_diff = path[120..].iter().zip(&resumed).position(|(a, b)| a != b);
        assert!(
            first_diff.is_none(),
            "{:?}",
            first_diff.map(|i| (path[120 + i], resumed[i]))
        );
        let other: Vec<f32> = cal().iter().map(|s| s + 1.0).collect();
        let e = Monitor::restore(&other, first.state()).unwrap_err();
        assert!(e.to_string().contains("other calibration scores"), "{e}");
    }

    #[test]
    fn a_fresh_state_and_one_with_unscorable_steps_read_back() {
        let fresh = Monitor::new(&cal(), MonitorConfig::default()).unwrap();
        let back = MonitorState::from_json(&fresh.state().to_json()).unwrap();
        assert_eq!(back, fresh.state());
        let mut m = Monitor::new(&cal(), MonitorConfig::default()).unwrap();
        m.update_score(f32::NAN);
        m.update_score(0.3);
        let state = m.state();
        assert_eq!(state.seen[0], f32::INFINITY);
        let back = MonitorState::from_json(&state.to_json()).unwrap();
        assert_eq!(back, state);
        let mut again = Monitor::restore(&cal(), back).unwrap();
        assert_eq!(again.update_score(0.7), m.update_score(0.7));
    }

    #[test]
    fn a_shift_raises_the_alarm_and_reset_clears_it() {
        let mut m = Monitor::new(&cal(), MonitorConfig::default()).unwrap();
        let mut fired = None;
        for t in 0..400 {
            let u = m.update_score(5.0 + t as f32 * 1e-3);
            if u.alarm && fired.is_none() {
                fired = Some(u.t);
            }
        }
        assert!(fired.is_some_and(|t| t < 50), "{fired:?}");
        m.reset();
        assert!(!m.update_score(0.0).alarm);
        assert!(Monitor::new(
            &cal(),
            MonitorConfig {
                delta: 0.0,
                ..MonitorConfig::default()
            }
        )
        .is_err());
        assert!(m.update_p_value(1.5).is_err());
    }
}
