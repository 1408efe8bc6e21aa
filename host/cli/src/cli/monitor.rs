use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};
use oodtool::monitor::episodes::{self, EpisodeStatistic};
use oodtool::monitor::simulate::{Shift, Simulation};
use oodtool::monitor::surprise::surprise;
use oodtool::monitor::{log, Kind, Monitor, MonitorConfig, MonitorState, MonitorUpdate, Reference};
use oodtool::scoring::score_file;

use super::{progress::Bars, CheckFailed, PluginArgs};

/// Watch the filter's guarantee over a deployment log, or simulate what the
/// alarm means.
///
/// The guarantee (false rejections at most alpha) holds while deployment
/// transitions are exchangeable with the calibration episodes. The monitor
/// bets against that with a conformal test martingale on smoothed p-values
/// of the executed transitions, one per step, in log order; it alarms when
/// the martingale reaches 1/delta. By Ville's inequality an exchangeable
/// deployment raises that alarm with probability at most delta, over the
/// whole deployment however long. CUSUM and Shiryaev-Roberts on the same
/// p-values are reported beside it: they react faster but carry no such
/// guarantee (only a mean time to a false alarm of about their threshold).
///
/// On a robot, bet once an episode (--per-episode max --calibration-data
/// CAL.npz): steps within an episode are correlated, and a step-by-step
/// martingale alarms on an unchanged world (it did on 7 of 8 unchanged
/// Dubins streams). --statistic surprise watches the world model's
/// prediction error instead of the detector's score, which also sees
/// changes of the dynamics.
///
/// The log is transitions (--data, .npz as for `score`, scored with
/// --detector) or a scores file (--scores: the .csv or .jsonl of `oodtool
/// score`, or of `oodtool filter`, whose reference control is the logged,
/// executed one).
///
/// --simulate runs Monte-Carlo streams through the same monitor instead:
/// the false-alarm rate of exchangeable streams over --steps, with a 95%
/// interval, and with --shift the detection delay after the change.
#[derive(Debug, Args)]
pub struct MonitorArgs {
    /// A calibrated detector: its calibration scores are the reference
    /// (not needed with --statistic surprise).
    #[arg(long, value_name = "DIR")]
    pub detector: Option<PathBuf>,
    /// What is watched: the detector's score of each transition, or the
    /// world model's surprise ||z_pred - z_next||^2, which sees a change of
    /// the dynamics that leaves the visited states alike (the detector
    /// scores the model's own prediction and cannot). The surprise needs
    /// --data and --calibration-data with `z_next`, as `encode` writes them.
    #[arg(long, value_enum, default_value_t = Statistic::Score)]
    pub statistic: Statistic,
    /// Transitions to score and watch, in deployment order.
    #[arg(long, value_name = "NPZ", conflicts_with_all = ["scores", "simulate"])]
    pub data: Option<PathBuf>,
    /// Scores to watch, in deployment order.
    #[arg(long, value_name = "FILE", conflicts_with = "simulate")]
    pub scores: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = Bet::Mixture)]
    pub martingale: Bet,
    /// The power martingale's eps, in (0, 1].
    #[arg(long, default_value_t = 0.5)]
    pub eps: f64,
    /// The Simple Jumper's jump rate J, in (0, 1].
    #[arg(long, default_value_t = oodtool::monitor::martingale::JUMPER_RATE)]
    pub jump_rate: f64,
    /// The alarm fires when the martingale reaches 1/delta.
    #[arg(long, default_value_t = 0.01)]
    pub delta: f64,
    /// Seeds the p-values' tie-breaking uniforms.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// What a score is ranked against: the calibration scores and every
    /// earlier score (online: independent, uniform p-values, as Ville's
    /// inequality needs), or the calibration scores alone.
    #[arg(long, value_enum, default_value_t = RankAgainst::Online)]
    pub reference: RankAgainst,
    /// CUSUM's and Shiryaev-Roberts' alarm level A (default 10^4): a mean
    /// run of about A steps between false alarms, not a probability.
    #[arg(long, value_name = "A")]
    pub change_threshold: Option<f64>,
    /// Adaptive conformal inference with this step size (opt-in; a
    /// long-run-frequency guarantee, not the filter's).
    #[arg(long, value_name = "GAMMA")]
    pub aci_gamma: Option<f64>,
    /// ACI's target level (default 0.1).
    #[arg(
        long,
        value_name = "ALPHA",
        default_value_t = 0.1,
        requires = "aci_gamma"
    )]
    pub aci_alpha: f64,
    /// Resume from this saved monitor state when it exists, and save the
    /// state there at the end.
    #[arg(long, value_name = "JSON", conflicts_with = "simulate")]
    pub state: Option<PathBuf>,
    /// Per-step path: t, p_value, log10 of the martingale, CUSUM and
    /// Shiryaev-Roberts, and ACI's level.
    #[arg(long, value_name = "CSV", conflicts_with = "simulate")]
    pub out: Option<PathBuf>,
    /// The martingale's path as a PNG, with the alarm level marked.
    #[arg(long, value_name = "PNG", conflicts_with = "simulate")]
    pub png: Option<PathBuf>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Bet once an episode, on its largest or mean score, ranked against
    /// the same statistic of the calibration episodes (--calibration-data):
    /// steps within an episode are correlated, and a step-by-step
    /// martingale's guarantee needs exchangeable observations.
    #[arg(long, value_enum, conflicts_with = "simulate")]
    pub per_episode: Option<PerEpisode>,
    /// The detector's calibration transitions (.npz with `episode`), for
    /// --per-episode and --statistic surprise.
    #[arg(long, value_name = "NPZ")]
    pub calibration_data: Option<PathBuf>,
    /// Exit 3 when the martingale's alarm fired.
    #[arg(long, conflicts_with = "simulate")]
    pub fail_on_alarm: bool,
    #[command(flatten)]
    pub model: super::ModelArg,
    #[command(flatten)]
    pub sim: SimulateArgs,
}

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Simulate streams instead of reading a log.
    #[arg(long)]
    pub simulate: bool,
    #[arg(long, default_value_t = 10_000, requires = "simulate")]
    pub streams: usize,
    /// Steps a stream.
    #[arg(long, default_value_t = 10_000, requires = "simulate")]
    pub steps: usize,
    /// Calibration scores a stream.
    #[arg(long, default_value_t = 1000, requires = "simulate")]
    pub calibration: usize,
    /// The first shifted step (1-based); with --shift.
    #[arg(long, value_name = "T", requires = "shift")]
    pub shift_at: Option<u64>,
    /// The scores' mean after the change, in calibration standard
    /// deviations.
    #[arg(long, value_name = "MEAN", requires = "shift_at")]
    pub shift: Option<f32>,
    /// Worker threads (at most 256).
    #[arg(long, default_value_t = 1, requires = "simulate")]
    pub threads: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Bet {
    Mixture,
    Jumper,
    Power,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Statistic {
    Score,
    Surprise,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PerEpisode {
    Max,
    Mean,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RankAgainst {
    Online,
    Calibration,
}

impl MonitorArgs {
    fn config(&self) -> MonitorConfig {
        MonitorConfig {
            martingale: match self.martingale {
                Bet::Mixture => Kind::Mixture,
                Bet::Jumper => Kind::Jumper {
                    rate: self.jump_rate,
                },
                Bet::Power => Kind::Power { eps: self.eps },
            },
            delta: self.delta,
            seed: self.seed,
            reference: match self.reference {
                RankAgainst::Online => Reference::Online,
                RankAgainst::Calibration => Reference::Calibration,
            },
            change_threshold: self.change_threshold,
            aci: self.aci_gamma.map(|g| (self.aci_alpha, g)),
        }
    }
}

pub fn run(args: MonitorArgs, plugins: &PluginArgs) -> anyhow::Result<()> {
    let config = args.config();
    config.check()?;
    if args.sim.simulate {
        return simulate(&args, config);
    }
    let (scores, reference) = watched(&args, plugins)?;
    let (scores, reference) = match args.per_episode {
        Some(stat) => {
            let stat = match stat {
                PerEpisode::Max => EpisodeStatistic::Max,
                PerEpisode::Mean => EpisodeStatistic::Mean,
            };
            let (Some(data), Some(cal_data)) = (&args.data, &args.calibration_data) else {
                anyhow::bail!(oodtool::Error::Usage(
                    "--per-episode needs the log as --data and --calibration-data (their `episode` ids)".into()
                ));
            };
            let per = |values: &[f32], path: &std::path::Path| -> anyhow::Result<Vec<f32>> {
                episodes::statistics(values, &episode_ids(path)?, stat)
                    .map_err(|e| oodtool::Error::input(path, e.to_string()).into())
            };
            (per(&scores, data)?, per(&reference, cal_data)?)
        }
        None => (scores, reference),
    };
    let cal = oodtool::Calibration::new(&reference)?;
    let mut monitor = match args.state.as_ref().filter(|p| p.exists()) {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("{}: cannot read the monitor state", p.display()))?;
            let state = MonitorState::from_json(&text)
                .map_err(|e| oodtool::Error::input(p, e.to_string()))?;
            if state.config != config {
                anyhow::bail!(oodtool::Error::input(
                    p,
                    "the saved monitor was configured otherwise (martingale, delta, seed, reference, thresholds or ACI): give the same flags, or another --state"
                ));
            }
            Monitor::restore(cal.scores(), state).map_err(|e| match e {
                oodtool::Error::Usage(m) => oodtool::Error::input(p, m),
                e => e,
            })?
        }
        None => Monitor::new(cal.scores(), config)?,
    };
    let path: Vec<MonitorUpdate> = scores.iter().map(|&s| monitor.update_score(s)).collect();
    let last = *path.last().expect("a log holds at least one score");
    if let Some(out) = &args.out {
        write_path(out, &path)?;
    }
    if let Some(png) = &args.png {
        super::monitor_figure::write(png, &path, &config)?;
    }
    if let Some(p) = &args.state {
        oodtool::perturb::write_bytes(p, monitor.state().to_json().as_bytes())?;
    }
    report(&args, &config, &path, &monitor)?;
    if args.fail_on_alarm && last.alarm {
        return Err(CheckFailed(format!(
            "the martingale reached 1/delta = {} at step {}",
            1.0 / config.delta,
            last.alarm_at.unwrap_or(0)
        ))
        .into());
    }
    Ok(())
}

/// The values watched, one per transition of the log, and the reference
/// they are ranked against, one per calibration transition.
fn watched(args: &MonitorArgs, plugins: &PluginArgs) -> anyhow::Result<(Vec<f32>, Vec<f32>)> {
    if args.statistic == Statistic::Surprise {
        let (Some(data), Some(cal_data)) = (&args.data, &args.calibration_data) else {
            anyhow::bail!(oodtool::Error::Usage(
                "--statistic surprise needs --data and --calibration-data (with `z_next`)".into()
            ));
        };
        return Ok((surprise(data)?, surprise(cal_data)?));
    }
    let Some(dir) = &args.detector else {
        anyhow::bail!(oodtool::Error::Usage(
            "give --detector: its calibration scores are what the log's scores are ranked against"
                .into()
        ));
    };
    let score = |data: &std::path::Path| -> anyhow::Result<Vec<f32>> {
        let table = score_file(
            dir,
            data,
            None,
            true,
            &mut args.model.loader()?,
            &plugins.registry(),
            &Bars::new(),
        )?;
        Ok(table.scored.scores)
    };
    let scores = match (&args.data, &args.scores) {
        (Some(data), None) => score(data)?,
        (None, Some(path)) => log::read_scores(path)?,
        _ => anyhow::bail!(oodtool::Error::Usage(
            "give the log to watch: --data TRANSITIONS.npz or --scores FILE.csv".into()
        )),
    };
    let meta = oodtool::detector::read_meta(dir)?;
    let Some(cal) = meta.calibration()? else {
        anyhow::bail!(oodtool::Error::Usage(format!(
            "{} is not calibrated: the monitor ranks against its calibration scores",
            dir.display()
        )));
    };
    let reference = match &args.calibration_data {
        Some(cal_data) => {
            // Per episode, the calibration transitions' own order and ids
            // are needed; their scores must be the detector's.
            let cal_scores = score(cal_data)?;
            same_calibration(cal_data, &cal_scores, cal.scores())?;
            cal_scores
        }
        None => cal.scores().to_vec(),
    };
    Ok((scores, reference))
}

/// The `episode` ids of a transition file.
fn episode_ids(path: &std::path::Path) -> anyhow::Result<Vec<i64>> {
    let mut npz = oodtool::npz::Npz::open(path)?;
    if !npz.has("episode") {
        anyhow::bail!(oodtool::Error::input(
            path,
            "has no `episode` ids: --per-episode needs them"
        ));
    }
    Ok(npz.vector_i64("episode")?.to_vec())
}

/// Refuses a --calibration-data file whose scores are not the detector's
/// calibration scores (to float rounding: kNN distances of a batch differ
/// from a scan's in the last bits).
fn same_calibration(path: &std::path::Path, got: &[f32], stored: &[f32]) -> anyhow::Result<()> {
    let mut got = got.to_vec();
    got.sort_by(f32::total_cmp);
    let same = got.len() == stored.len()
        && got
            .iter()
            .zip(stored)
            .all(|(a, b)| (a - b).abs() <= 1e-4 * (1.0 + b.abs()));
    if !same {
        anyhow::bail!(oodtool::Error::input(
            path,
            format!(
                "is not this detector's calibration data: its {} scores differ from the {} calibration scores the detector records",
                got.len(),
                stored.len()
            )
        ));
    }
    Ok(())
}

fn write_path(out: &std::path::Path, path: &[MonitorUpdate]) -> anyhow::Result<()> {
    let ln10 = std::f64::consts::LN_10;
    let mut text =
        String::from("t,p_value,log10_martingale,log10_cusum,log10_shiryaev_roberts,aci_alpha\n");
    for u in path {
        text.push_str(&format!(
            "{},{},{},{},{},{}\n",
            u.t,
            u.p_value,
            u.log_martingale / ln10,
            u.log_cusum / ln10,
            u.log_shiryaev_roberts / ln10,
            u.aci_alpha.map_or(String::new(), |a| a.to_string())
        ));
    }
    oodtool::perturb::write_bytes(out, text.as_bytes())?;
    Ok(())
}

fn report(
    args: &MonitorArgs,
    config: &MonitorConfig,
    path: &[MonitorUpdate],
    monitor: &Monitor,
) -> anyhow::Result<()> {
    let last = path.last().expect("at least one step");
    let max_log = path
        .iter()
        .map(|u| u.log_martingale)
        .fold(f64::NEG_INFINITY, f64::max);
    let aci = monitor.aci().map(|a| {
        let (err, bound) = a.long_run(a.alpha);
        serde_json::json!({"alpha": a.alpha, "gamma": a.gamma, "long_run_error": err, "bound": bound, "alpha_next": a.alpha_t})
    });
    if args.json {
        let out = serde_json::json!({
            "martingale": config.martingale.label(),
            "delta": config.delta,
            "steps": path.len(),
            "total_steps": last.t,
            "alarm_at": last.alarm_at,
            "final_log10_martingale": last.log_martingale / std::f64::consts::LN_10,
            "max_log10_martingale": max_log / std::f64::consts::LN_10,
            "cusum_alarm_at": last.cusum_alarm_at,
            "shiryaev_roberts_alarm_at": last.shiryaev_roberts_alarm_at,
            "aci": aci,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "{} steps ({} in all) with the {} martingale, alarm at 1/delta = {}",
        path.len(),
        last.t,
        config.martingale.label(),
        1.0 / config.delta
    );
    match last.alarm_at {
        Some(t) => println!("ALARM at step {t}: the log is not exchangeable with the calibration episodes (false-alarm probability at most {})", config.delta),
        None => println!(
            "no alarm: the martingale peaked at 10^{:.2} (alarm at 10^{:.2})",
            max_log / std::f64::consts::LN_10,
            (1.0 / config.delta).log10()
        ),
    }
    let at = |a: Option<u64>| a.map_or("never".to_owned(), |t| format!("step {t}"));
    println!(
        "change statistics (no Ville guarantee): CUSUM alarm {}, Shiryaev-Roberts alarm {}",
        at(last.cusum_alarm_at),
        at(last.shiryaev_roberts_alarm_at)
    );
    if let Some(a) = monitor.aci() {
        let (err, bound) = a.long_run(a.alpha);
        println!(
            "ACI (gamma {}): long-run error {err:.4} against alpha {} +- {bound:.4}; next level {:.4}",
            a.gamma, a.alpha, a.alpha_t
        );
    }
    Ok(())
}

fn simulate(args: &MonitorArgs, config: MonitorConfig) -> anyhow::Result<()> {
    let s = &args.sim;
    let shift = match (s.shift_at, s.shift) {
        (Some(at), Some(mean)) => Some(Shift { at, mean }),
        _ => None,
    };
    let sim = Simulation {
        config,
        streams: s.streams,
        steps: s.steps,
        calibration: s.calibration,
        shift,
        seed: args.seed,
        threads: s.threads,
    };
    sim.check()?;
    let bar = if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        indicatif::ProgressBar::new(s.streams as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    let r = sim.run(&|_| bar.inc(1))?;
    bar.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!(
        "{} streams of {} steps, {} calibration scores each, {} martingale, p-values ranked {}:",
        r.streams, r.steps, r.calibration, r.martingale, r.reference
    );
    let horizon = shift.map_or(r.steps as u64, |s| s.at - 1);
    println!(
        "  false alarms within {horizon} exchangeable steps: {} ({:.4}, 95% interval [{:.4}, {:.4}]) against delta {}",
        r.false_alarms, r.false_alarm_rate, r.false_alarm_interval.0, r.false_alarm_interval.1, r.delta
    );
    println!(
        "  CUSUM and Shiryaev-Roberts (no Ville guarantee): {} and {} false alarms",
        r.cusum_false_alarms, r.shiryaev_roberts_false_alarms
    );
    if let Some(sh) = shift {
        println!(
            "  after a shift of the scores' mean by {} at step {}:",
            sh.mean, sh.at
        );
        for (name, d) in [
            ("martingale", &r.martingale_delay),
            ("CUSUM", &r.cusum_delay),
            ("Shiryaev-Roberts", &r.shiryaev_roberts_delay),
        ] {
            let d = d.as_ref().expect("a shift gives delays");
            let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.0}"));
            println!(
                "    {name}: detected in {} of {} streams, delay median {} steps, 90th percentile {}",
                d.detected,
                r.streams,
                f(d.median),
                f(d.p90)
            );
        }
    }
    Ok(())
}
