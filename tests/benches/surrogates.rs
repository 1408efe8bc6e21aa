//! Training time and scoring throughput of the fm and ensemble plugins,
//! through the plugin ABI, beside the same networks written plainly in JAX
//! (models/bench_surrogates_reference.py) on the same machine and shapes.
//!
//! - fm: width-256 SiLU MLP with 3 hidden layers, Dz = 64, Du = 2, proxy
//!   score with L = 10 Euler steps.
//! - ensemble: the plugin's defaults (M = 10 members, width 64, 2 hidden
//!   layers), Dz = 64, Du = 2, closed-form order-2 JRD.
//!
//! Scoring: the 64-candidate step of a safety filter and a batch of 1024,
//! median of REPEATS calls. Training: 3 epochs of 4096 samples at batch 256
//! (no held-out part, so no early stop); JAX's figure leaves out its compile.
//! The training figure is `fit` up to its last epoch's progress report (the
//! standardization and the training loop, what the JAX reference does); the
//! whole fit, with the pass that scores 2048 training rows for the novelty
//! amount, is printed beside it.
//! Rounds alternate oodtool and JAX so both see the same load; the figure
//! is the time ratio oodtool / JAX (below 1: oodtool is faster) as the
//! ratio of medians over ROUNDS with a 95% bootstrap interval, against the
//! limits of the performance issue (training 1.05, scoring 0.67). Run with
//! `make bench`, or set OODTOOL_PYTHON to a Python with JAX and optax.

use std::time::Instant;

use oodtool_sdk::{
    NoProgress, PluginLibrary as Library, ProgressSink, SurrogateInstance as Detector,
};
use oodtool_tests::stats::{median, ratio_interval};
use oodtool_tests::{profile_dir, registry_in, Set};

const DZ: usize = 64;
const DU: usize = 2;
const REPEATS: usize = 21;
const ROUNDS: usize = 15;
const TRAIN_N: usize = 4096;
const EPOCHS: usize = 3;
const BATCH: usize = 256;
/// The fm network: the plugin's config, the JAX reference's arguments and
/// the FLOP count all read these.
const FM_WIDTH: usize = 256;
const FM_DEPTH: usize = 3;
const FM_STEPS: usize = 10;
/// Untimed scoring before each round's timed calls: the JAX process times
/// its calls after seconds of import and compile, and a CPU that has idled
/// meanwhile runs the first milliseconds of work slower.
const WARM: std::time::Duration = std::time::Duration::from_millis(300);

fn jax(args: &[String]) -> Option<f64> {
    oodtool_tests::python_reference("bench_surrogates_reference.py", args)?["seconds"].as_f64()
}

struct Case {
    label: String,
    /// The time compared, and for training the whole fit's.
    ours: Box<dyn FnMut() -> (f64, Option<f64>)>,
    jax: Vec<String>,
    /// FLOP of one call as our graph computes it, for the cases bound by
    /// matrix products.
    flop: Option<f64>,
}

/// Notes when a fit reports its last epoch (done = total), which both
/// trained plugins do before they score the training rows for the novelty
/// amount.
struct TrainingEnd {
    start: Instant,
    at: Option<f64>,
}

impl ProgressSink for TrainingEnd {
    fn report(&mut self, done: u64, total: u64, _message: &str) {
        if done == total && self.at.is_none() {
            self.at = Some(self.start.elapsed().as_secs_f64());
        }
    }
    fn is_cancelled(&self) -> bool {
        false
    }
}

fn strings(v: &[usize]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

fn fitted(lib: &Library, config: &str) -> Detector {
    let mut d = lib.create(config).unwrap();
    d.fit(
        &Set::gaussian(512, DZ, DU, 0.0, 1).view(),
        0,
        &mut NoProgress,
    )
    .unwrap();
    d
}

/// FLOP of the fm proxy score of `batch` rows: per row, L Euler steps of the
/// field's products (y into the first layer, the hidden layers, the output
/// layer); the (z, u) part of the first layer, computed once, is left out.
fn fm_flop(batch: usize) -> f64 {
    let per_step = 2 * DZ * FM_WIDTH + (FM_DEPTH - 1) * FM_WIDTH * FM_WIDTH;
    (2 * batch * FM_STEPS * per_step) as f64
}

fn scoring(label: &str, mut d: Detector, batch: usize, jax: Vec<String>) -> Case {
    let q = Set::gaussian(batch, DZ, DU, 0.3, 2);
    let mut out = vec![0.0; batch];
    d.score(&q.view(), &mut out).unwrap();
    Case {
        label: format!("{label} score, batch {batch}"),
        ours: Box::new(move || {
            let warm = Instant::now();
            while warm.elapsed() < WARM {
                d.score(&q.view(), &mut out).unwrap();
            }
            let times: Vec<f64> = (0..REPEATS)
                .map(|_| {
                    let t = Instant::now();
                    d.score(&q.view(), &mut out).unwrap();
                    t.elapsed().as_secs_f64()
                })
                .collect();
            (median(&times), None)
        }),
        jax,
        flop: None,
    }
}

fn training(label: &str, lib: &'static Library, config: String, jax: Vec<String>) -> Case {
    let data = Set::gaussian(TRAIN_N, DZ, DU, 0.0, 3);
    Case {
        label: format!("{label} train, {EPOCHS} epochs of {TRAIN_N}"),
        ours: Box::new(move || {
            // An untimed fit first, as the scoring cases warm up (WARM).
            let mut warm = lib.create(&config).unwrap();
            warm.fit(&data.view(), 1, &mut NoProgress).unwrap();
            let mut d = lib.create(&config).unwrap();
            let mut end = TrainingEnd {
                start: Instant::now(),
                at: None,
            };
            d.fit(&data.view(), 0, &mut end).unwrap();
            let whole = end.start.elapsed().as_secs_f64();
            (
                end.at.expect("the fit reported its last epoch"),
                Some(whole),
            )
        }),
        jax,
        flop: None,
    }
}

fn main() {
    let reg = Box::leak(Box::new(registry_in(&[&profile_dir()])));
    let fm: &'static Library = reg
        .get("fm")
        .expect("build the plugins: cargo build --release -p oodtool-fm -p oodtool-ensemble");
    let ens: &'static Library = reg
        .get("ensemble")
        .expect("build the plugins: cargo build --release -p oodtool-fm -p oodtool-ensemble");
    let fm_net = format!(r#""width": {FM_WIDTH}, "depth": {FM_DEPTH}, "steps": {FM_STEPS}"#);
    let train_common = format!(r#""epochs": {EPOCHS}, "batch": {BATCH}, "holdout": 0.0"#);
    let mut cases = Vec::new();
    for batch in [64, 1024] {
        let mut case = scoring(
            "fm",
            fitted(fm, &format!("{{{fm_net}, \"epochs\": 1}}")),
            batch,
            ["fm-score".into()]
                .into_iter()
                .chain(strings(&[
                    DZ, DU, FM_WIDTH, FM_DEPTH, FM_STEPS, batch, REPEATS,
                ]))
                .collect(),
        );
        case.flop = Some(fm_flop(batch));
        cases.push(case);
    }
    for batch in [64, 1024] {
        cases.push(scoring(
            "ensemble",
            fitted(ens, r#"{"epochs": 1}"#),
            batch,
            ["ensemble-score".into()]
                .into_iter()
                .chain(strings(&[DZ, DU, 64, 2, 10, batch, REPEATS]))
                .collect(),
        ));
    }
    cases.push(training(
        "fm",
        fm,
        format!("{{{fm_net}, {train_common}}}"),
        ["fm-train".into()]
            .into_iter()
            .chain(strings(&[
                DZ, DU, FM_WIDTH, FM_DEPTH, TRAIN_N, EPOCHS, BATCH,
            ]))
            .collect(),
    ));
    cases.push(training(
        "ensemble",
        ens,
        format!("{{{train_common}}}"),
        ["ensemble-train".into()]
            .into_iter()
            .chain(strings(&[DZ, DU, 64, 2, 10, TRAIN_N, EPOCHS, BATCH]))
            .collect(),
    ));
    // `cargo bench --bench surrogates -- TEXT` runs the cases whose label holds TEXT.
    let only: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    cases.retain(|c| only.iter().all(|o| c.label.contains(o.as_str())));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let peak = oodtool_tests::peak::fma_peak(cores);
    if let Some(p) = peak {
        println!(
            "the machine's f32 FMA peak, {cores} threads at once: {:.0} GFLOP/s",
            p / 1e9
        );
    }
    println!(
        "oodtool vs JAX, {ROUNDS} alternating rounds (Dz = {DZ}, Du = {DU}); time ratio oodtool / JAX, ratio of medians with a 95% bootstrap interval, limit on its upper end:"
    );
    for mut c in cases {
        let (mut ours, mut theirs, mut whole) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..ROUNDS {
            let (t, w) = (c.ours)();
            ours.push(t);
            whole.extend(w);
            if let Some(j) = jax(&c.jax) {
                theirs.push(j);
            }
        }
        if theirs.len() < ROUNDS {
            println!(
                "  {:<36} oodtool {:>10.3} ms   (no JAX reference: set OODTOOL_PYTHON)",
                c.label,
                median(&ours) * 1e3
            );
            continue;
        }
        let (lo, hi) = ratio_interval(&ours, &theirs);
        // Training must reach JAX's time; scoring must take two thirds of it.
        let limit = if c.label.contains("train") {
            1.05
        } else {
            0.67
        };
        println!(
            "  {:<36} oodtool {:>10.3} ms   jax {:>10.3} ms   {:.2} [{lo:.2}, {hi:.2}]  (limit {limit}: {})",
            c.label,
            median(&ours) * 1e3,
            median(&theirs) * 1e3,
            median(&ours) / median(&theirs),
            if hi <= limit { "met" } else { "not met" }
        );
        if let (Some(flop), Some(peak)) = (c.flop, peak) {
            println!(
                "  {:<36} {:.2} GFLOP a call: oodtool {:.0} GFLOP/s, JAX {:.0}; at the FMA peak it would take {:.2} of JAX's time",
                "",
                flop / 1e9,
                flop / median(&ours) / 1e9,
                flop / median(&theirs) / 1e9,
                flop / peak / median(&theirs),
            );
        }
        if !whole.is_empty() {
            let (lo, hi) = ratio_interval(&whole, &theirs);
            println!(
                "  {:<36} oodtool {:>10.3} ms   (the whole fit, novelty pass included: {:.2} [{lo:.2}, {hi:.2}] of JAX's training)",
                "",
                median(&whole) * 1e3,
                median(&whole) / median(&theirs),
            );
        }
    }
}
