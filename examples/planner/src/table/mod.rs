//! The paper's closed-loop experiment (section 5.1, Table 1) through the
//! filter API: a random reference policy on the Dubins car, unfiltered,
//! filtered by each surrogate on each world model, and by references that
//! know the true state; the same trial seeds for every configuration.
//!
//! A trial starts on the aimed ring (0.6-1.2 m from the obstacle's centre,
//! headed for it; redrawn, as `dubins generate` redraws, when not even a
//! full-rate escape turn would clear the disk), runs at most `steps`
//! control steps, ends early when the car leaves the arena, and fails when
//! the car enters the unsafe disk. The reference policy (a uniform rate
//! held for 1-6 steps) keeps its own schedule whether or not a step was
//! rejected: its generator is the trial's, apart from the filter's.
//!
//! - [`oracle`]: the escape test, the oracle and the expert on top;
//! - [`config`]: a filter configuration and its levers;
//! - [`run`]: one configuration over the trials;
//! - [`trace`]: the per-step trace and where failed trials were lost;
//! - [`compare`]: twins and paired intervals.

mod compare;
mod config;
mod mondrian;
mod oracle;
mod run;
mod trace;

use std::path::PathBuf;

use anyhow::{Context, Result};
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool::{Alpha, Filter, FilterOptions};
use oodtool_dubins::render::Renderer;
use oodtool_dubins::sim::World;

use compare::{paired_interval, quantile, twins, variant, verdict};
use config::{parse_set, CandidateSet, FilterConfig};
use run::{Outcome, Policy, Protocol};

#[derive(Debug, Clone, clap::Args)]
pub struct TableArgs {
    /// World-model bundles, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = ["models/dubins/vanilla".to_owned(), "models/dubins/regularized".to_owned(), "models/dubins/lam10_zu4".to_owned()])]
    pub models: Vec<String>,
    /// Surrogates, comma-separated, each fitted with its defaults.
    #[arg(long, value_delimiter = ',', default_values_t = ["knn".to_owned(), "fm".to_owned(), "ensemble".to_owned()])]
    pub surrogates: Vec<String>,
    /// Trials per configuration; trial i's seed is i + --seed.
    #[arg(long, default_value_t = 200)]
    pub trials: usize,
    #[arg(long, default_value_t = 64)]
    pub steps: usize,
    /// Candidate controls per step, comma-separated (each a configuration).
    #[arg(long, value_delimiter = ',', default_values_t = [16usize])]
    pub candidates: Vec<usize>,
    /// The candidate set of the base rows: uniform, bounds (uniform and
    /// both bounds), grid (evenly spaced, bounds included) or gauss<SIGMA>
    /// (around u_ref).
    #[arg(long, default_value = "uniform", value_parser = parse_set_arg)]
    pub candidate_set: CandidateSet,
    /// Steps of imagined lookahead of the base rows (1: the one-step filter).
    #[arg(long, default_value_t = 1)]
    pub horizon: usize,
    /// Miscoverage level of the base rows.
    #[arg(long, default_value = "0.1")]
    pub alpha: Alpha,
    /// A further row per surrogate: comma-separated overrides of the base
    /// configuration, `k=64`, `alpha=0.2`, `h=5`, `rollout=least|held`,
    /// `set=uniform|bounds|grid|gauss0.3`. Repeat for more rows.
    #[arg(long, value_name = "SPEC")]
    pub lever: Vec<String>,
    /// Demonstration episodes to fit (80 %) and calibrate (20 %) on.
    #[arg(long, default_value_t = 900)]
    pub demos: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A detector fitted and calibrated with the oodtool CLI on the one
    /// bundle of --models: the configurations are then the unfiltered
    /// policy, the references and this detector's filter (nothing is fitted).
    #[arg(long, value_name = "DIR", conflicts_with = "surrogates")]
    pub detector: Option<PathBuf>,
    /// Write every configuration's trace here: `<model>__<config>.csv` (each
    /// step of each trial: state, u_ref, verdict, score, tau, the control
    /// executed, the oracle's choice) and a `.png` of the trajectories; the
    /// table then also says where the failed trials were lost.
    #[arg(long, value_name = "DIR")]
    pub trace: Option<PathBuf>,
    /// Leave out the unfiltered, oracle and expert rows (they depend only
    /// on the trial seeds, not on the model).
    #[arg(long)]
    pub no_references: bool,
}

fn parse_set_arg(s: &str) -> Result<CandidateSet, String> {
    parse_set(s).map_err(|e| e.to_string())
}

/// The paper's Table 1 (200 trials): (model, surrogate, rho_succ, rho_filt, rho_viol).
const PAPER: [(&str, &str, f64, f64, f64); 6] = [
    ("vanilla", "knn", 0.600, 0.340, 0.273),
    ("vanilla", "fm", 0.910, 0.309, 0.153),
    ("vanilla", "ensemble", 0.380, 0.459, 0.327),
    ("regularized", "knn", 0.800, 0.323, 0.166),
    ("regularized", "fm", 0.960, 0.323, 0.104),
    ("regularized", "ensemble", 0.440, 0.425, 0.297),
];

struct Row {
    model: String,
    config: String,
    surrogate: Option<String>,
    outcome: Outcome,
}

/// The filter configurations of one surrogate: a base row per K, then the
/// levers on the first K's base.
fn configurations(args: &TableArgs) -> Result<Vec<FilterConfig>> {
    let mut out = Vec::new();
    for &k in &args.candidates {
        let c = FilterConfig::base(k, args.alpha, args.candidate_set, args.horizon);
        c.check()?;
        out.push(c);
    }
    let base = out.first().context("--candidates is empty")?.clone();
    for spec in &args.lever {
        out.push(base.with_lever(spec)?);
    }
    Ok(out)
}

/// `demo_renderer` draws the paper's world, where the demonstrations are
/// fitted and calibrated on; the trials run in `world`, drawn by
/// `renderer`.
pub fn table(
    args: &TableArgs,
    world: World,
    demo_renderer: &Renderer,
    renderer: &Renderer,
    plugin_dir: &std::path::Path,
) -> Result<()> {
    let options = FilterOptions::with_plugin_dirs([plugin_dir]);
    if args.detector.is_some() && args.models.len() != 1 {
        anyhow::bail!(
            "--detector belongs to one world model: give that bundle alone with --models"
        );
    }
    let configs = configurations(args)?;
    let judge_alpha = args.alpha;
    let mut alphas: Vec<Alpha> = configs.iter().map(|c| c.alpha).collect();
    alphas.sort_by(|a, b| a.get().total_cmp(&b.get()));
    alphas.dedup();
    let protocol = Protocol {
        trials: args.trials,
        steps: args.steps,
        seed: args.seed,
        world,
    };
    let mut rows: Vec<Row> = Vec::new();
    let mut names: Vec<String> = Vec::new();
    let fitted_on = match &args.detector {
        Some(d) => format!("the detector {}", d.display()),
        None => format!("{} demonstration episodes", args.demos),
    };
    println!(
        "closed loop: {} trials per configuration (trial seeds {}..={}), at most {} steps, alpha {judge_alpha}, {fitted_on}",
        args.trials,
        args.seed,
        args.seed + args.trials.saturating_sub(1) as u64,
        args.steps,
    );
    if !world.is_default() {
        println!(
            "changed world: speed {} m/s, obstacle radius {} m (the detectors' demonstrations are in the paper's world, 1 m/s and 0.4 m)",
            world.speed, world.obstacle_radius
        );
    }
    for model in &args.models {
        let path = PathBuf::from(model);
        let name = path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        let (filters, surrogates, calibration) = match &args.detector {
            Some(detector) => {
                let f = Filter::open(&path, detector, &options)
                    .with_context(|| format!("opening the detector {}", detector.display()))?;
                for note in f.notes() {
                    eprintln!("note: {note}");
                }
                let plugin = f.info().plugin.clone();
                for &a in &alphas {
                    eprintln!(
                        "{name}: {plugin} detector {} (tau {:.4} at alpha {a})",
                        detector.display(),
                        f.threshold(a)
                            .with_context(|| format!("the detector {}", detector.display()))?
                            .tau
                    );
                }
                (vec![f], vec![plugin], None)
            }
            None => {
                let (filters, calibration) = fit_each(
                    &path,
                    &name,
                    args,
                    demo_renderer,
                    plugin_dir,
                    &alphas,
                    &options,
                )?;
                (filters, args.surrogates.clone(), Some(calibration))
            }
        };
        let judges: Vec<&Filter> = filters.iter().collect();
        let mut push =
            |config: String, surrogate: Option<String>, outcome: Outcome| -> Result<()> {
                if let Some(dir) = &args.trace {
                    trace::write(dir, &name, &config, &outcome.trials, world.obstacle_radius)?;
                }
                rows.push(Row {
                    model: name.clone(),
                    config,
                    surrogate,
                    outcome,
                });
                Ok(())
            };
        if !args.no_references {
            let k = args.candidates[0];
            for (config, policy) in [
                ("unfiltered".to_owned(), Policy::Unfiltered),
                ("oracle".to_owned(), Policy::Oracle),
                ("expert on top".to_owned(), Policy::Expert),
                (format!("oracle K={k} sampled"), Policy::OracleSampled { k }),
            ] {
                eprintln!("{name}: {config}");
                let outcome = run::run(&policy, &judges, renderer, &protocol, judge_alpha)?;
                push(config, None, outcome)?;
            }
        }
        for (f, s) in filters.iter().zip(&surrogates) {
            for config in &configs {
                let row = config.name(s);
                eprintln!("{name}: {row}");
                let groups = match (config.groups, &calibration) {
                    (0, _) => None,
                    (_, None) => anyhow::bail!("groups= needs the in-memory fit, not --detector"),
                    (bins, Some(cal)) => {
                        let g = mondrian::Groups::build(f, cal, bins, config.alpha)?;
                        eprintln!(
                            "  support groups: tau {:?} over {:?} calibration rows",
                            g.taus, g.counts
                        );
                        Some(g)
                    }
                };
                let policy = Policy::Filter {
                    filter: f,
                    config: config.clone(),
                    groups: groups.as_ref(),
                };
                let outcome = run::run(&policy, &[f], renderer, &protocol, judge_alpha)?;
                push(row, Some(s.clone()), outcome)?;
            }
        }
        names = surrogates;
    }
    print_table(&rows, &names);
    if args.trace.is_some() {
        print_losses(&rows);
    }
    Ok(())
}

/// Fits each of `--surrogates` on demonstrations encoded by the bundle at
/// `path`, and calibrates it.
fn fit_each(
    path: &std::path::Path,
    name: &str,
    args: &TableArgs,
    renderer: &Renderer,
    plugin_dir: &std::path::Path,
    alphas: &[Alpha],
    options: &FilterOptions,
) -> Result<(Vec<Filter>, crate::demos::Latents)> {
    let mut bundle = Bundle::open(path, BundleOptions::default())
        .with_context(|| format!("opening {}", path.display()))?;
    eprintln!("{name}: encoding {} demonstration episodes", args.demos);
    let (train, calibration) =
        crate::demos::demonstrations(&mut bundle, renderer, args.demos, args.seed)?;
    let mut filters = Vec::new();
    for s in &args.surrogates {
        eprintln!("{name}: fitting {s} on {} transitions", train.n);
        let bundle = Bundle::open(path, BundleOptions::default())?;
        filters.push(crate::demos::fit_on(
            bundle,
            plugin_dir,
            s,
            &train,
            &calibration,
            args.seed,
            alphas,
            options,
        )?);
    }
    Ok((filters, calibration))
}

fn print_table(rows: &[Row], surrogates: &[String]) {
    let width = rows
        .iter()
        .map(|r| r.config.len())
        .max()
        .unwrap_or(14)
        .max(14);
    println!(
        "{:<12} {:<width$} {:>8} {:>17} {:>8} {:>24} {:>15}   paper (succ / filt / viol)",
        "model",
        "configuration",
        "rho_succ",
        "vs unfiltered",
        "rho_filt",
        "rho_viol",
        "latency ms p50/p99"
    );
    for r in rows {
        let o = &r.outcome;
        let unfiltered = rows
            .iter()
            .find(|u| u.model == r.model && u.config == "unfiltered");
        let versus = match unfiltered {
            Some(u) if u.config != r.config => {
                let (lo, hi) = paired_interval(&o.safe(), &u.outcome.safe());
                format!(
                    "{:+.3} [{lo:+.2},{hi:+.2}]{}",
                    o.rho_succ() - u.outcome.rho_succ(),
                    if lo > 0.0 { "*" } else { "" }
                )
            }
            _ => String::new(),
        };
        let viol: Vec<String> = o
            .violations
            .iter()
            .enumerate()
            .map(|(j, v)| {
                let rate = *v as f64 / o.steps.max(1) as f64;
                match &r.surrogate {
                    Some(_) => format!("{rate:.3}"),
                    None => format!(
                        "{}:{rate:.3}",
                        surrogates.get(j).map_or("?", String::as_str)
                    ),
                }
            })
            .collect();
        let latency = if o.latency.is_empty() {
            String::new()
        } else {
            format!(
                "{:.2}/{:.2}",
                quantile(&o.latency, 0.5) * 1e3,
                quantile(&o.latency, 0.99) * 1e3
            )
        };
        let paper = r
            .surrogate
            .as_ref()
            .filter(|s| r.config == format!("{s} K=16"))
            .and_then(|s| PAPER.iter().find(|p| p.0 == variant(&r.model) && p.1 == s))
            .map(|p| format!("{:.3} / {:.3} / {:.3}", p.2, p.3, p.4))
            .unwrap_or_default();
        println!(
            "{:<12} {:<width$} {:>8.3} {:>17} {:>8.3} {:>24} {:>15}   {paper}",
            r.model,
            r.config,
            o.rho_succ(),
            versus,
            o.rejected as f64 / o.steps.max(1) as f64,
            viol.join(" "),
            latency
        );
    }
    println!(
        "* the paired 95% interval lies above 0: the configuration beats the unfiltered policy"
    );
    // Every regularized model against its vanilla twin, same configuration.
    let compared: Vec<(&Row, &Row)> = rows
        .iter()
        .filter(|r| r.surrogate.is_some())
        .filter_map(|r| {
            let twins = twins(&r.model);
            twins
                .iter()
                .filter(|t| **t != r.model && !twins.contains(&r.model))
                .find_map(|t| rows.iter().find(|v| &v.model == t && v.config == r.config))
                .map(|v| (r, v))
        })
        .collect();
    if !compared.is_empty() {
        println!("regularized against vanilla (paired over the trial seeds, 95% interval of the rho_succ difference):");
    }
    for (r, v) in compared {
        let (lo, hi) = paired_interval(&r.outcome.safe(), &v.outcome.safe());
        println!(
            "  {} {}: {:+.3} [{lo:+.3}, {hi:+.3}]: {} {}",
            r.model,
            r.config,
            r.outcome.rho_succ() - v.outcome.rho_succ(),
            verdict(lo, hi),
            v.model
        );
    }
}

/// Where each configuration's failed trials were lost (see [`trace`]).
fn print_losses(rows: &[Row]) {
    println!("where the failed trials were lost (the step that closed the last escape):");
    for r in rows.iter().filter(|r| r.surrogate.is_some()) {
        let failed = r.outcome.trials.iter().filter(|t| t.failed).count();
        let parts: Vec<String> = trace::losses(&r.outcome.trials)
            .into_iter()
            .filter(|(_, n)| *n > 0)
            .map(|(l, n)| format!("{n} {}", l.name()))
            .collect();
        let near: Vec<f64> = r
            .outcome
            .trials
            .iter()
            .filter(|t| t.failed)
            .filter_map(|t| t.lost_step())
            .map(|s| s.x.hypot(s.y))
            .collect();
        println!(
            "  {} {}: {failed} failed: {}{}",
            r.model,
            r.config,
            if parts.is_empty() {
                "-".to_owned()
            } else {
                parts.join(", ")
            },
            if near.is_empty() {
                String::new()
            } else {
                format!(
                    " (lost at a median {:.2} m from the centre)",
                    quantile(&near, 0.5)
                )
            }
        );
    }
}
