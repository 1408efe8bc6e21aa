//! `dubins report`: the paper's section 3 figures and tables for trained
//! Dubins world models (oodtool bundles), from the data set and the run
//! JSON of `models/dubins/train.py`.
//!
//! - [`bundles`]: which bundles, and their variant and seed;
//! - [`data`]: the data set's parts; [`runs`]: the run JSON;
//! - [`model`]: the bundle as encoder, dynamics and control Jacobian;
//! - [`measure`]: what is measured with each model, with [`heatmap`]
//!   (binning over position space) and [`response`] (E^F against E^O);
//! - [`plot`]: the PNGs, and [`trajectories`] the closed loop's; [`summary`],
//!   [`levers`], [`table`], [`markdown`]:
//!   the report.
//!
//! The library never prints: progress goes to a callback, and the outcome
//! is returned for the caller to summarise.

pub mod bundles;
pub mod data;
mod error;
pub mod heatmap;
pub mod levers;
pub mod markdown;
pub mod measure;
pub mod model;
pub mod plot;
pub mod response;
pub mod runs;
pub mod summary;
pub mod table;
pub mod trajectories;

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

pub use bundles::{discover_bundles, identity, BundleSpec};
pub use error::{ReportError, Result};

use bundles::check_label;

use heatmap::{value_range, Binned, Grid};
use measure::Measures;
use model::OnnxModel;
use plot::ColorScale;
use runs::Run;

use crate::sim::ARENA_HALF_WIDTH;

/// Where `models/dubins/regenerate.sh` puts things, relative to the
/// repository root.
pub const DATA_DIR: &str = "target/dubins/data";
pub const RUNS_DIR: &str = "models/dubins/runs";
pub const OUT_DIR: &str = "models/dubins/report";
/// Seed 0's bundles are committed here, one folder per variant.
pub const COMMITTED_BUNDLES: &str = "models/dubins";
/// The other seeds' bundles, `<variant>_seed<S>/`.
pub const SEED_BUNDLES: &str = "target/dubins/bundles";

#[derive(Debug, Clone)]
pub struct Config {
    /// The data set folder (`train.npz`, `test.npz`).
    pub data: PathBuf,
    pub bundles: Vec<BundleSpec>,
    /// The run JSON folder; `None` reports without them.
    pub runs: Option<PathBuf>,
    pub out: PathBuf,
    /// Heat-map bin side, m.
    pub bin: f64,
    /// Bins with fewer training pairs are left blank.
    pub min_count: usize,
    pub log_color: bool,
    /// One colour range for all heat maps, so that they compare by eye.
    pub shared_scale: bool,
    /// ONNX Runtime threads per graph run.
    pub threads: usize,
    /// At most this many training pairs for the heat map (evenly thinned).
    pub max_train: Option<usize>,
    /// The variant the others are compared with.
    pub baseline: String,
}

impl Config {
    pub fn new(data: PathBuf, bundles: Vec<BundleSpec>, out: PathBuf) -> Config {
        Config {
            data,
            bundles,
            runs: None,
            out,
            bin: 0.125,
            min_count: 1,
            log_color: true,
            shared_scale: true,
            threads: 1,
            max_train: None,
            baseline: "vanilla".into(),
        }
    }
}

/// One model's part of the report.
#[derive(Debug, Clone)]
pub struct ModelReport {
    pub label: String,
    pub dir: PathBuf,
    pub manifest_name: String,
    pub sha256: String,
    pub variant: String,
    pub seed: Option<i64>,
    pub derivative: &'static str,
    pub measures: Measures,
    pub binned: Binned,
    pub run: Option<Run>,
}

impl ModelReport {
    pub fn heatmap_file(&self) -> String {
        format!("{}_jacobian.png", self.label)
    }

    pub fn response_file(&self) -> String {
        format!("{}_response.png", self.label)
    }

    /// E_z as the run measured it, else as recomputed from the bundle.
    pub fn ez(&self) -> Option<f64> {
        self.run
            .as_ref()
            .map(|r| r.ez_sqnorm)
            .or(self.measures.ez.map(|s| s.mean))
    }
}

/// What [`make_report`] wrote and found.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub report: PathBuf,
    pub files: Vec<PathBuf>,
    pub models: Vec<ModelReport>,
    pub summary: summary::Summary,
}

fn run_path(runs: &Path, variant: &str, seed: Option<i64>, label: &str) -> PathBuf {
    match seed {
        Some(s) => runs.join(format!("{variant}_seed{s}.json")),
        None => runs.join(format!("{label}.json")),
    }
}

fn read_matching_run(
    runs: &Path,
    spec: &BundleSpec,
    variant: &str,
    seed: Option<i64>,
) -> Result<Run> {
    let path = run_path(runs, variant, seed, &spec.label);
    let run = runs::read_run(&path)?;
    if run.variant != variant || seed.is_some_and(|s| s != run.seed) {
        return Err(ReportError::input(
            &path,
            format!(
                "the run is {} seed {}, but bundle `{}` ({}) holds {variant}{}",
                run.variant,
                run.seed,
                spec.label,
                spec.dir.display(),
                seed.map(|s| format!(" seed {s}")).unwrap_or_default()
            ),
        ));
    }
    Ok(run)
}

fn check_config(config: &Config) -> Result<()> {
    if config.bundles.is_empty() {
        return Err(ReportError::Config("no bundles to report on".into()));
    }
    for (i, b) in config.bundles.iter().enumerate() {
        check_label(&b.label)?;
        if config.bundles[..i].iter().any(|a| a.label == b.label) {
            return Err(ReportError::Config(format!(
                "bundle label `{}` given twice; labels name the report's files",
                b.label
            )));
        }
    }
    if config.min_count == 0 {
        return Err(ReportError::Config("--min-count must be at least 1".into()));
    }
    Ok(())
}

/// Measures every bundle, draws its figures and writes `OUT/report.md`,
/// `OUT/report.json` and the PNGs, each under a temporary name first.
pub fn make_report(config: &Config, progress: &mut dyn FnMut(&str)) -> Result<Outcome> {
    check_config(config)?;
    let grid = Grid::with_bin(ARENA_HALF_WIDTH, config.bin)?;
    if let Some(runs) = &config.runs {
        if !runs.is_dir() {
            return Err(ReportError::input(
                runs,
                "no such folder of run JSON (pass --no-runs to report without them)",
            ));
        }
    }
    progress(&format!("reading {}", config.data.display()));
    let train = data::read_split(&config.data.join("train.npz"), false)?;
    let test = data::read_split(&config.data.join("test.npz"), true)?;
    if train.image.shape()[1..] != test.image.shape()[1..] {
        return Err(ReportError::input(
            &test.path,
            format!(
                "images of shape {:?}, but train.npz has {:?}",
                &test.image.shape()[1..],
                &train.image.shape()[1..]
            ),
        ));
    }
    let near_radius = data::near_radius(&config.data);
    let unsafe_radius = data::unsafe_radius(&config.data);

    // Every bundle and run JSON is checked before the slow part, so that a
    // bad one fails at once rather than after the others were measured.
    let mut opened = Vec::new();
    for spec in &config.bundles {
        progress(&format!("{}: opening {}", spec.label, spec.dir.display()));
        let model = OnnxModel::open(
            &spec.label,
            &spec.dir,
            &train.image.shape()[1..],
            config.threads,
        )?;
        let (variant, seed) = identity(&model.bundle().manifest.name, &spec.label);
        let run = config
            .runs
            .as_ref()
            .map(|r| read_matching_run(r, spec, &variant, seed))
            .transpose()?;
        opened.push((spec, model, variant, seed, run));
    }
    // Two bundles of one variant and seed (a copy left at both standard
    // places, say) would count that seed twice in the summary.
    for (i, (spec, _, variant, seed, _)) in opened.iter().enumerate() {
        if let Some((other, ..)) = opened[..i]
            .iter()
            .find(|(_, _, v, s, _)| seed.is_some() && v == variant && s == seed)
        {
            return Err(ReportError::Config(format!(
                "bundles `{}` ({}) and `{}` ({}) are both {variant} seed {}; report on one of them \
                 (--bundle)",
                other.label,
                other.dir.display(),
                spec.label,
                spec.dir.display(),
                seed.unwrap_or_default()
            )));
        }
    }
    let mut models = Vec::new();
    for (spec, mut model, variant, seed, run) in opened {
        let mut say = |m: &str| progress(&format!("{}: {m}", spec.label));
        let measures = measure::measure(&mut model, &train, &test, config.max_train, &mut say)?;
        let binned = Binned::new(grid, &measures.train_xy, &measures.train_jac);
        models.push(ModelReport {
            label: spec.label.clone(),
            dir: spec.dir.clone(),
            manifest_name: model.bundle().manifest.name.clone(),
            sha256: model.bundle().sha256.clone(),
            variant,
            seed,
            derivative: model.derivative(),
            measures,
            binned,
            run,
        });
    }
    summary::order(&mut models, &config.baseline);
    let (extra, unreadable) = match &config.runs {
        Some(dir) => extra_runs(dir, &models)?,
        None => (Vec::new(), Vec::new()),
    };
    let mut summary = summary::summarize(&models, &config.baseline, extra);
    summary.notes.extend(unreadable);

    fs::create_dir_all(&config.out)
        .map_err(|e| ReportError::io(&config.out, "cannot create the output folder", e))?;
    let scales = color_scales(&models, config);
    let mut files = Vec::new();
    for (m, scale) in models.iter().zip(&scales) {
        progress(&format!("{}: drawing", m.label));
        let title = format!(
            "{}: mean ‖J_u F‖² per {} m bin ({} training pairs)",
            m.label,
            table::short(grid.bin_width()),
            m.measures.train_jac.len()
        );
        let means = m.binned.means(config.min_count);
        let path = config.out.join(m.heatmap_file());
        let png = plot::heatmap_png(&plot::HeatMap {
            title: &title,
            grid,
            means: &means,
            scale: *scale,
            unsafe_radius,
            near_radius,
        });
        files.push(save_png(path, png)?);

        let rows = |near: bool| {
            let l = m.measures.levels.first();
            l.and_then(|l| if near { l.near } else { l.far })
                .map_or(0, |g| g.model.n)
        };
        let title = format!(
            "{}: response to a control change (test: {} near-obstacle, {} far-field rows)",
            m.label,
            rows(true),
            rows(false)
        );
        let path = config.out.join(m.response_file());
        let png = plot::response_png(&plot::ResponsePlot {
            title: &title,
            levels: &m.measures.levels,
        });
        files.push(save_png(path, png)?);
    }
    let context = markdown::Context {
        config,
        grid,
        near_radius,
        unsafe_radius,
        train_pairs: train.transitions().len(),
        test_rows: test.len(),
        scales: &scales,
    };
    let json_path = config.out.join("report.json");
    let levers = levers::rows(&models, &config.baseline);
    let json = markdown::json(&context, &models, &summary, &levers);
    write_atomic(&json_path, json.as_bytes())?;
    files.push(json_path);
    // Last, so that the report never links a figure that is not there yet.
    let report = config.out.join("report.md");
    write_atomic(
        &report,
        markdown::document(&context, &models, &summary, &levers).as_bytes(),
    )?;
    files.push(report.clone());
    Ok(Outcome {
        report,
        files,
        models,
        summary,
    })
}

/// The run JSON in `dir` that no reported model's run is, and a note for
/// each that cannot be read: those belong to no bundle asked about (a lever
/// run still being written, say), so they do not stop the report.
fn extra_runs(dir: &Path, models: &[ModelReport]) -> Result<(Vec<Run>, Vec<String>)> {
    let entries =
        fs::read_dir(dir).map_err(|e| ReportError::io(dir, "cannot list the run JSON", e))?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json") && p.is_file())
        .collect();
    paths.sort();
    let taken: Vec<&PathBuf> = models
        .iter()
        .filter_map(|m| Some(&m.run.as_ref()?.path))
        .collect();
    let (mut runs, mut notes) = (Vec::new(), Vec::new());
    for p in paths.into_iter().filter(|p| !taken.contains(&p)) {
        match runs::read_run(&p) {
            Ok(r) => runs.push(r),
            Err(e) => notes.push(format!(
                "skipped a run JSON that no bundle here belongs to: {e}"
            )),
        }
    }
    Ok((runs, notes))
}

/// One colour range per heat map: the range of all maps' bin means when
/// shared, else each map's own.
fn color_scales(models: &[ModelReport], config: &Config) -> Vec<ColorScale> {
    let means: Vec<Vec<Option<f64>>> = models
        .iter()
        .map(|m| m.binned.means(config.min_count))
        .collect();
    let range = |sets: &[&Vec<Option<f64>>]| {
        value_range(sets.iter().flat_map(|s| s.iter()), config.log_color).unwrap_or((0.1, 1.0))
    };
    let all: Vec<&Vec<Option<f64>>> = means.iter().collect();
    let shared = range(&all);
    means
        .iter()
        .map(|m| {
            let (lo, hi) = if config.shared_scale {
                shared
            } else {
                range(&[m])
            };
            ColorScale {
                log: config.log_color,
                lo,
                hi,
            }
        })
        .collect()
}

/// Writes a drawn PNG to `path`, which it returns; a drawing that failed is
/// an error naming the file.
fn save_png(path: PathBuf, png: std::result::Result<Vec<u8>, String>) -> Result<PathBuf> {
    let png = png.map_err(|message| ReportError::Plot {
        path: path.clone(),
        message,
    })?;
    write_atomic(&path, &png)?;
    Ok(path)
}

/// Writes `bytes` beside `path` and renames it into place, so that a reader
/// never sees half a file and a failure leaves the earlier one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let written = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written.and_then(|()| fs::rename(&tmp, path)) {
        let _ = fs::remove_file(&tmp);
        return Err(ReportError::io(path, "cannot write", e));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_writes_replace_the_file_and_leave_no_temporary() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("report.md");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"two");
        assert_eq!(fs::read_dir(d.path()).unwrap().count(), 1);
        let e = write_atomic(&d.path().join("missing/report.md"), b"x").unwrap_err();
        assert!(e.to_string().contains("missing/report.md"), "{e}");
    }
}
