//! The paper's closed-loop experiment (section 5.1, Table 1) through the
//! filter API: a random reference policy on the Dubins car, unfiltered,
//! filtered by each surrogate on each world model, and by an oracle that
//! knows the true state; the same trial seeds for every configuration.
//!
//! A trial starts on the aimed ring (0.6-1.2 m from the obstacle's centre,
//! headed for it; redrawn, as `dubins generate` redraws, when not even a
//! full-rate escape turn would clear the disk), runs at most `steps`
//! control steps, ends early when the car leaves the arena, and fails when
//! the car enters the unsafe disk. The oracle knows the true state: it
//! rejects u_ref when neither full-rate escape turn after it clears the
//! disk within 20 steps, and then executes the candidate whose better
//! escape keeps the largest distance from the disk. The
//! reference policy (a uniform rate held for 1-6 steps) keeps its own
//! schedule whether or not a step was rejected: its generator is the
//! trial's, apart from the filter's.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use oodtool::filter::{uniform, Candidates};
use oodtool::world_model::bundle::ObsData;
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool::{Alpha, Filter, FilterOptions};
use oodtool_dubins::policy::{RandomSteering, Starts};
use oodtool_dubins::render::{self, Renderer};
use oodtool_dubins::sim::{State, UNSAFE_RADIUS, U_MAX};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Steps an escape turn is followed for by the oracle.
const ESCAPE_STEPS: usize = 20;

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
    /// Sampled alternatives per step, comma-separated (each a configuration).
    #[arg(long, value_delimiter = ',', default_values_t = [16usize])]
    pub candidates: Vec<usize>,
    /// Demonstration episodes to fit (80 %) and calibrate (20 %) on.
    #[arg(long, default_value_t = 900)]
    pub demos: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A detector fitted and calibrated with the oodtool CLI on the one
    /// bundle of --models: the configurations are then the unfiltered
    /// policy, the oracle and this detector's filter (nothing is fitted).
    #[arg(long, value_name = "DIR", conflicts_with = "surrogates")]
    pub detector: Option<PathBuf>,
}

/// `<variant>_seed<S>` split into (variant, S); `None` for seed 0's names.
fn seed_suffix(model: &str) -> Option<(&str, &str)> {
    model
        .rsplit_once("_seed")
        .filter(|(_, seed)| !seed.is_empty() && seed.bytes().all(|b| b.is_ascii_digit()))
}

/// Model families with a vanilla model of their own, named as the family
/// (`rssm_seed<S>`): the recurrent models of `models/dubins/train_rssm.py`,
/// and those trained longer. The first family a name starts with is its own.
const FAMILIES: &[&str] = &["rssm_long", "rssm"];

/// The vanilla models a model may be compared with, in order of
/// preference: `vanilla` for seed 0's names, `vanilla_seed<S>` for
/// `<variant>_seed<S>`, and for `_seed0` names also `vanilla` (the
/// committed seed-0 model carries no suffix); a model of a family in
/// `FAMILIES` (`rssm_g0.5_seed1`) is compared with its family's vanilla
/// model of the same seed first.
fn twins(model: &str) -> Vec<String> {
    let plain = |base: &str| match seed_suffix(model) {
        None => vec![base.to_owned()],
        Some((_, "0")) => vec![format!("{base}_seed0"), base.to_owned()],
        Some((_, seed)) => vec![format!("{base}_seed{seed}")],
    };
    let family = FAMILIES
        .iter()
        .find(|f| variant(model).starts_with(&format!("{f}_")));
    let mut out = family.map(|f| plain(f)).unwrap_or_default();
    out.extend(plain("vanilla"));
    out
}

/// The variant without its seed suffix (the paper's rows are by variant).
fn variant(model: &str) -> &str {
    seed_suffix(model).map_or(model, |(v, _)| v)
}

/// "A beats B" when the paired interval of the difference lies above 0.
fn verdict(lo: f64, hi: f64) -> &'static str {
    if lo > 0.0 {
        "beats"
    } else if hi < 0.0 {
        "loses to"
    } else {
        "does not separate from"
    }
}

/// What one configuration did over the trials.
#[derive(Debug, Clone, Default)]
struct Outcome {
    /// Per trial: no step entered the unsafe disk.
    safe: Vec<bool>,
    steps: usize,
    rejected: usize,
    /// Executed transitions each surrogate's detector classifies OOD.
    violations: Vec<usize>,
    latency: Vec<f64>,
}

impl Outcome {
    fn rho_succ(&self) -> f64 {
        self.safe.iter().filter(|s| **s).count() as f64 / self.safe.len() as f64
    }
}

enum Policy<'a> {
    Unfiltered,
    Oracle { k: usize },
    Filter { filter: &'a Filter, k: usize },
}

fn escape_margin(from: State) -> f64 {
    [U_MAX, -U_MAX]
        .iter()
        .map(|&turn| {
            let mut s = from;
            let mut closest = s.distance_to_origin() - UNSAFE_RADIUS;
            for _ in 0..ESCAPE_STEPS {
                s = s.step(turn);
                closest = closest.min(s.distance_to_origin() - UNSAFE_RADIUS);
            }
            closest
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Runs every trial of one configuration; `judges` score each executed
/// transition (one filter per surrogate on the same model).
fn run(
    policy: &Policy<'_>,
    judges: &[&Filter],
    renderer: &Renderer,
    args: &TableArgs,
    alpha: Alpha,
) -> Result<Outcome> {
    let mut out = Outcome {
        violations: vec![0; judges.len()],
        ..Outcome::default()
    };
    let control = judges[0].info().control.clone();
    let starts = Starts {
        aimed_fraction: 1.0,
        ..Starts::default()
    };
    let mut frame = vec![0u8; renderer.frame_len()];
    let mut observers: Vec<_> = judges.iter().map(|f| f.observer()).collect();
    for trial in 0..args.trials {
        if trial > 0 && trial % 50 == 0 {
            eprintln!("  {trial}/{} trials", args.trials);
        }
        let seed = args.seed + trial as u64;
        let mut start_rng = StdRng::seed_from_u64(seed);
        let mut reference_rng = StdRng::seed_from_u64(seed ^ 0x0005_eed0_f7e5);
        // As `dubins generate` redraws starts that collide, a start from
        // which no full-rate escape turn clears the disk is redrawn: no
        // filter could save it.
        let mut state = loop {
            let s = starts.sample(&mut start_rng);
            if render::in_view(&s) && escape_margin(s) > 0.0 {
                break s;
            }
        };
        let mut reference = RandomSteering::default();
        let mut u_prev = [0.0f32];
        observers.iter_mut().for_each(|o| o.reset());
        let mut safe = true;
        for step in 0..args.steps {
            renderer.render_into(&state, &mut frame);
            let zs: Vec<Vec<f32>> = observers
                .iter_mut()
                .map(|o| o.observe(&[ObsData::U8(&frame)], &u_prev))
                .collect::<Result<_, _>>()?;
            let u_ref = reference.act(&mut reference_rng) as f32;
            let cand_seed = (seed << 32) | step as u64;
            let u = match policy {
                Policy::Unfiltered => u_ref,
                Policy::Oracle { k } => {
                    if escape_margin(state.step(f64::from(u_ref))) > 0.0 {
                        u_ref
                    } else {
                        out.rejected += 1;
                        let cands = uniform(&control, *k, cand_seed, 0);
                        *cands
                            .iter()
                            .max_by(|a, b| {
                                escape_margin(state.step(f64::from(**a)))
                                    .total_cmp(&escape_margin(state.step(f64::from(**b))))
                            })
                            .expect("k > 0")
                    }
                }
                Policy::Filter { filter, k } => {
                    let t0 = Instant::now();
                    let d = filter.filter(
                        &zs[0],
                        &[u_ref],
                        &Candidates::Uniform {
                            k: *k,
                            seed: cand_seed,
                        },
                        alpha,
                    )?;
                    out.latency.push(t0.elapsed().as_secs_f64());
                    out.rejected += usize::from(d.reference_rejected);
                    d.control[0]
                }
            };
            for (j, judge) in judges.iter().enumerate() {
                let z = if matches!(policy, Policy::Filter { .. }) {
                    &zs[0]
                } else {
                    &zs[j]
                };
                let s = judge.score_controls(z, &Candidates::Explicit(&[u]), alpha)?;
                out.violations[j] += usize::from(s.ood[0]);
            }
            out.steps += 1;
            state = state.step(f64::from(u));
            u_prev = [u];
            if state.is_unsafe() {
                safe = false;
                break;
            }
            if !render::in_view(&state) {
                break;
            }
        }
        out.safe.push(safe);
    }
    Ok(out)
}

/// A 95% paired-bootstrap interval of rho_succ(a) - rho_succ(b) over the
/// shared trial seeds.
fn paired_interval(a: &[bool], b: &[bool]) -> (f64, f64) {
    let mut rng = StdRng::seed_from_u64(11);
    let n = a.len();
    let mut d: Vec<f64> = (0..2000)
        .map(|_| {
            let mut s = 0i64;
            for _ in 0..n {
                let i = rng.gen_range(0..n);
                s += i64::from(a[i]) - i64::from(b[i]);
            }
            s as f64 / n as f64
        })
        .collect();
    d.sort_by(f64::total_cmp);
    (d[(0.025 * 1999.0) as usize], d[(0.975 * 1999.0) as usize])
}

fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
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

pub fn table(args: &TableArgs, renderer: &Renderer, plugin_dir: &std::path::Path) -> Result<()> {
    let alpha = Alpha::new(0.1)?;
    let options = FilterOptions::with_plugin_dirs([plugin_dir]);
    if args.detector.is_some() && args.models.len() != 1 {
        anyhow::bail!(
            "--detector belongs to one world model: give that bundle alone with --models"
        );
    }
    let mut rows: Vec<Row> = Vec::new();
    let mut names: Vec<String> = Vec::new();
    let trial_seeds: Vec<String> = (0..args.trials)
        .map(|i| (args.seed + i as u64).to_string())
        .collect();
    let fitted_on = match &args.detector {
        Some(d) => format!("the detector {}", d.display()),
        None => format!("{} demonstration episodes", args.demos),
    };
    println!(
        "closed loop: {} trials per configuration (trial seeds {}..={}), at most {} steps, alpha {alpha}, {fitted_on}",
        args.trials,
        trial_seeds.first().map_or("", String::as_str),
        trial_seeds.last().map_or("", String::as_str),
        args.steps,
    );
    for model in &args.models {
        let path = PathBuf::from(model);
        let name = path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        let (filters, surrogates) = match &args.detector {
            Some(detector) => {
                let f = Filter::open(&path, detector, &options)
                    .with_context(|| format!("opening the detector {}", detector.display()))?;
                for note in f.notes() {
                    eprintln!("note: {note}");
                }
                let plugin = f.info().plugin.clone();
                eprintln!(
                    "{name}: {plugin} detector {} (tau {:.4} at alpha {alpha})",
                    detector.display(),
                    f.threshold(alpha)?.tau
                );
                (vec![f], vec![plugin])
            }
            None => (
                fit_each(&path, &name, args, renderer, plugin_dir, alpha, &options)?,
                args.surrogates.clone(),
            ),
        };
        let judges: Vec<&Filter> = filters.iter().collect();
        let k = args.candidates[0];
        for (config, policy) in [
            ("unfiltered", Policy::Unfiltered),
            ("oracle", Policy::Oracle { k }),
        ] {
            eprintln!("{name}: {config}");
            let outcome = run(&policy, &judges, renderer, args, alpha)?;
            rows.push(Row {
                model: name.clone(),
                config: config.into(),
                surrogate: None,
                outcome,
            });
        }
        for (f, s) in filters.iter().zip(&surrogates) {
            for &k in &args.candidates {
                eprintln!("{name}: {s}, K = {k}");
                let outcome = run(
                    &Policy::Filter { filter: f, k },
                    &[f],
                    renderer,
                    args,
                    alpha,
                )?;
                rows.push(Row {
                    model: name.clone(),
                    config: format!("{s} K={k}"),
                    surrogate: Some(s.clone()),
                    outcome,
                });
            }
        }
        names = surrogates;
    }
    print_table(&rows, &names);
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
    alpha: Alpha,
    options: &FilterOptions,
) -> Result<Vec<Filter>> {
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
            alpha,
            options,
        )?);
    }
    Ok(filters)
}

fn print_table(rows: &[Row], surrogates: &[String]) {
    println!(
        "{:<12} {:<14} {:>8} {:>17} {:>8} {:>24} {:>15}   paper (succ / filt / viol)",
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
                let (lo, hi) = paired_interval(&o.safe, &u.outcome.safe);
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
            .and_then(|s| PAPER.iter().find(|p| p.0 == variant(&r.model) && p.1 == s))
            .map(|p| format!("{:.3} / {:.3} / {:.3}", p.2, p.3, p.4))
            .unwrap_or_default();
        println!(
            "{:<12} {:<14} {:>8.3} {:>17} {:>8.3} {:>24} {:>15}   {paper}",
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
        let (lo, hi) = paired_interval(&r.outcome.safe, &v.outcome.safe);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_model_is_compared_with_the_vanilla_model_of_its_seed() {
        assert_eq!(twins("lam10_zu4"), ["vanilla"]);
        assert_eq!(twins("lam10_zu4_seed1"), ["vanilla_seed1"]);
        assert_eq!(twins("regularized_seed12"), ["vanilla_seed12"]);
        assert_eq!(twins("det_g0.5_seed0"), ["vanilla_seed0", "vanilla"]);
        assert_eq!(twins("odd_seedx"), ["vanilla"]);
        assert_eq!(twins("rssm_g0.5_seed1"), ["rssm_seed1", "vanilla_seed1"]);
        assert_eq!(twins("rssm_seed1"), ["vanilla_seed1"]);
        assert_eq!(
            twins("rssm_long_deter_lam30_g0.64_seed1"),
            ["rssm_long_seed1", "vanilla_seed1"]
        );
        assert_eq!(variant("regularized_seed1"), "regularized");
        assert_eq!(variant("lam10_zu4"), "lam10_zu4");
    }

    #[test]
    fn a_difference_holds_only_when_its_interval_excludes_zero() {
        assert_eq!(verdict(0.01, 0.2), "beats");
        assert_eq!(verdict(-0.2, -0.01), "loses to");
        assert_eq!(verdict(-0.01, 0.2), "does not separate from");
        let a = vec![true; 50];
        let b: Vec<bool> = (0..50).map(|i| i % 2 == 0).collect();
        let (lo, hi) = paired_interval(&a, &b);
        assert!(lo > 0.0 && hi <= 1.0, "{lo} {hi}");
    }
}
