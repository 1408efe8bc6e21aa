//! What a monitor's alarm means, in numbers: Monte-Carlo streams of scores
//! through the monitor itself, exchangeable (the false-alarm rate over a
//! horizon, against delta) or shifted at a stated step (the detection
//! delay of the martingale and of the change statistics).
//!
//! Each stream draws its own calibration set and its scores from N(0, 1),
//! shifted to N(shift, 1) from step `shift_at` on. Streams are independent
//! and seeded by (seed, stream), so a run is reproducible whatever the
//! thread count.

use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;
use serde::Serialize;

use super::{Monitor, MonitorConfig};
use crate::seeds::stream_seed;
use crate::{Error, Result};

/// Caps on a simulation: at most this many streams, steps a stream,
/// calibration scores, and streams x steps.
pub const MAX_STREAMS: usize = 1_000_000;
pub const MAX_STEPS: usize = 10_000_000;
pub const MAX_CALIBRATION: usize = 1_000_000;
pub const MAX_WORK: u64 = 2_000_000_000;
pub const MAX_THREADS: usize = oodtool_sdk::limits::MAX_THREADS;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Shift {
    /// The first shifted step (1-based, as the monitor counts).
    pub at: u64,
    /// The scores' mean after the change, in calibration standard
    /// deviations.
    pub mean: f32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Simulation {
    pub config: MonitorConfig,
    pub streams: usize,
    pub steps: usize,
    pub calibration: usize,
    pub shift: Option<Shift>,
    pub seed: u64,
    pub threads: usize,
}

/// Delays (steps from the change to the alarm) of one statistic.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Delays {
    /// Streams whose alarm fired at or after the change.
    pub detected: usize,
    /// Streams whose alarm fired before the change (a false alarm).
    pub before_change: usize,
    pub median: Option<f64>,
    pub p90: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimulationReport {
    pub martingale: String,
    pub delta: f64,
    pub reference: String,
    pub streams: usize,
    pub steps: usize,
    pub calibration: usize,
    pub shift: Option<Shift>,
    /// Streams whose martingale alarmed (before the change, with a shift).
    pub false_alarms: usize,
    pub false_alarm_rate: f64,
    /// 95% Wilson interval of the false-alarm rate.
    pub false_alarm_interval: (f64, f64),
    pub cusum_false_alarms: usize,
    pub shiryaev_roberts_false_alarms: usize,
    /// With a shift: per statistic.
    pub martingale_delay: Option<Delays>,
    pub cusum_delay: Option<Delays>,
    pub shiryaev_roberts_delay: Option<Delays>,
}

/// One stream's first alarm steps: martingale, CUSUM, Shiryaev-Roberts.
type Alarms = (Option<u64>, Option<u64>, Option<u64>);

fn stream(sim: &Simulation, index: usize) -> Result<Alarms> {
    let mut rng = StdRng::seed_from_u64(stream_seed(sim.seed, index));
    let cal: Vec<f32> = (0..sim.calibration)
        .map(|_| rng.sample(StandardNormal))
        .collect();
    let config = MonitorConfig {
        seed: stream_seed(sim.seed ^ 0x5eed, index),
        ..sim.config
    };
    let mut m = Monitor::new(&cal, config)?;
    let mut last = None;
    for _ in 0..sim.steps {
        let t = m.t + 1;
        let shift = sim.shift.filter(|s| t >= s.at).map_or(0.0, |s| s.mean);
        let u = m.update_score(rng.sample::<f32, _>(StandardNormal) + shift);
        last = Some((u.alarm_at, u.cusum_alarm_at, u.shiryaev_roberts_alarm_at));
        // Once every statistic has fired, the rest of the stream changes
        // nothing that is reported.
        if u.alarm_at.is_some()
            && u.cusum_alarm_at.is_some()
            && u.shiryaev_roberts_alarm_at.is_some()
        {
            break;
        }
    }
    Ok(last.unwrap_or((None, None, None)))
}

fn wilson(k: usize, n: usize) -> (f64, f64) {
    let (k, n, z) = (k as f64, n as f64, 1.96f64);
    let p = k / n;
    let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
    let half = z * ((p * (1.0 - p) + z * z / (4.0 * n)) / n).sqrt() / (1.0 + z * z / n);
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    Some(sorted[i])
}

fn delays(alarms: &[Option<u64>], at: u64) -> Delays {
    let mut d: Vec<f64> = alarms
        .iter()
        .flatten()
        .filter(|&&t| t >= at)
        .map(|&t| (t - at) as f64)
        .collect();
    d.sort_by(f64::total_cmp);
    Delays {
        detected: d.len(),
        before_change: alarms.iter().flatten().filter(|&&t| t < at).count(),
        median: quantile(&d, 0.5),
        p90: quantile(&d, 0.9),
    }
}

impl Simulation {
    pub fn check(&self) -> Result<()> {
        self.config.check()?;
        let cap = |what: &str, n: usize, max: usize| {
            if n == 0 || n > max {
                Err(Error::Usage(format!(
                    "{what} must lie in 1..={max}, not {n}"
                )))
            } else {
                Ok(())
            }
        };
        cap("the number of streams", self.streams, MAX_STREAMS)?;
        cap("the steps a stream", self.steps, MAX_STEPS)?;
        cap(
            "the calibration scores a stream",
            self.calibration,
            MAX_CALIBRATION,
        )?;
        cap("the thread count", self.threads, MAX_THREADS)?;
        if (self.streams as u64).saturating_mul(self.steps as u64) > MAX_WORK {
            return Err(Error::Usage(format!(
                "{} streams of {} steps are more than {MAX_WORK} monitor updates",
                self.streams, self.steps
            )));
        }
        if let Some(s) = self.shift {
            if s.at == 0 || s.at > self.steps as u64 || !s.mean.is_finite() {
                return Err(Error::Usage(format!(
                    "the shift must start within the {} steps (1-based) and have a finite mean",
                    self.steps
                )));
            }
        }
        Ok(())
    }

    /// Runs every stream, `progress(done)` after each.
    pub fn run(&self, progress: &(dyn Fn(usize) + Sync)) -> Result<SimulationReport> {
        self.check()?;
        let next = std::sync::atomic::AtomicUsize::new(0);
        let results = std::sync::Mutex::new(vec![(None, None, None); self.streams]);
        let failure = std::sync::Mutex::new(None);
        std::thread::scope(|scope| {
            for _ in 0..self.threads {
                scope.spawn(|| loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if i >= self.streams {
                        break;
                    }
                    match stream(self, i) {
                        Ok(a) => {
                            let mut r = results.lock().unwrap_or_else(|p| p.into_inner());
                            r[i] = a;
                        }
                        Err(e) => {
                            *failure.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
                            break;
                        }
                    }
                    progress(i + 1);
                });
            }
        });
        if let Some(e) = failure.into_inner().unwrap_or_else(|p| p.into_inner()) {
            return Err(e);
        }
        let results = results.into_inner().unwrap_or_else(|p| p.into_inner());
        let at = self.shift.map_or(u64::MAX, |s| s.at);
        let before = |pick: fn(&Alarms) -> Option<u64>| {
            results
                .iter()
                .filter(|a| pick(a).is_some_and(|t| t < at))
                .count()
        };
        let false_alarms = before(|a| a.0);
        let column = |pick: fn(&Alarms) -> Option<u64>| -> Vec<Option<u64>> {
            results.iter().map(pick).collect()
        };
        Ok(SimulationReport {
            martingale: self.config.martingale.label(),
            delta: self.config.delta,
            reference: format!("{:?}", self.config.reference).to_lowercase(),
            streams: self.streams,
            steps: self.steps,
            calibration: self.calibration,
            shift: self.shift,
            false_alarms,
            false_alarm_rate: false_alarms as f64 / self.streams as f64,
            false_alarm_interval: wilson(false_alarms, self.streams),
            cusum_false_alarms: before(|a| a.1),
            shiryaev_roberts_false_alarms: before(|a| a.2),
            martingale_delay: self.shift.map(|s| delays(&column(|a| a.0), s.at)),
            cusum_delay: self.shift.map(|s| delays(&column(|a| a.1), s.at)),
            shiryaev_roberts_delay: self.shift.map(|s| delays(&column(|a| a.2), s.at)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::monitor::Reference;

    fn sim(shift: Option<Shift>, reference: Reference) -> Simulation {
        Simulation {
            config: MonitorConfig {
                delta: 0.05,
                reference,
                ..MonitorConfig::default()
            },
            streams: 400,
            steps: 1000,
            calibration: 200,
            shift,
            seed: 1,
            threads: 2,
        }
    }

    #[test]
    fn exchangeable_streams_alarm_at_most_delta_of_the_time() {
        let r = sim(None, Reference::Online).run(&|_| {}).unwrap();
        assert!(r.false_alarm_interval.0 <= 0.05, "{r:?}");
        assert!(r.false_alarm_rate <= 0.08, "{r:?}");
    }

    #[test]
    fn a_shift_is_detected_and_reported_with_its_delay() {
        let shift = Shift { at: 300, mean: 1.5 };
        let r = sim(Some(shift), Reference::Online).run(&|_| {}).unwrap();
        let d = r.martingale_delay.clone().unwrap();
        assert!(d.detected >= 380, "{r:?}");
        assert!(d.median.unwrap() < 100.0, "{r:?}");
        let c = r.cusum_delay.clone().unwrap();
        assert!(c.median.unwrap() <= d.median.unwrap(), "{r:?}");
        let bad = Simulation {
            streams: 0,
            ..sim(None, Reference::Online)
        };
        assert!(bad.run(&|_| {}).is_err());
    }
}
