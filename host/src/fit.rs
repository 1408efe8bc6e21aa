//! Fitting a detector and calibrating it.

use std::path::{Path, PathBuf};

use crate::calibration::{Alpha, Calibration, Threshold};
use crate::detector::{self, CalibrationRecord, DataRecord, Meta, PluginRecord};
use crate::discovery::Registry;
use crate::fileio::{sha256_bytes, sha256_file, StagedDir};
use crate::progress::{PluginSink, Report};
use crate::scoring::score_all;
use crate::source::Loader;
use crate::{Detector, Error, Result};

/// Everything `oodtool fit` needs.
#[derive(Debug, Clone)]
pub struct FitRequest {
    pub surrogate: String,
    pub train: PathBuf,
    pub out: PathBuf,
    /// A JSON object; keys the plugin does not know are refused by it.
    pub config: serde_json::Map<String, serde_json::Value>,
    pub seed: u64,
    pub force: bool,
    /// Encode `train` (observations) with this world-model bundle first.
    pub model: Option<PathBuf>,
}

/// Parses `key=value`: the value as JSON where it parses (`k=20` is a
/// number, `index="ivf"` a string), as a plain string otherwise.
pub fn parse_config_pair(pair: &str) -> Result<(String, serde_json::Value)> {
    let (key, value) = pair
        .split_once('=')
        .ok_or_else(|| Error::Usage(format!("config pair `{pair}`: expected key=value")))?;
    let key = key.trim();
    if key.is_empty() {
        return Err(Error::Usage(format!("config pair `{pair}`: empty key")));
    }
    let value =
        serde_json::from_str(value).unwrap_or_else(|_| serde_json::Value::String(value.to_owned()));
    Ok((key.to_owned(), value))
}

/// Reads `--config-file`: a JSON object.
pub fn read_config_file(path: &Path) -> Result<serde_json::Map<String, serde_json::Value>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
    match serde_json::from_str(&text) {
        Ok(serde_json::Value::Object(m)) => Ok(m),
        Ok(_) => Err(Error::input(
            path,
            "the config file must hold a JSON object",
        )),
        Err(e) => Err(Error::input(path, format!("not valid JSON: {e}"))),
    }
}

fn data_record(path: &Path, n: usize) -> Result<DataRecord> {
    Ok(data_record_with(path, sha256_file(path)?, n))
}

fn data_record_with(path: &Path, sha256: String, n: usize) -> DataRecord {
    DataRecord {
        file: path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default(),
        sha256,
        n,
    }
}

pub fn fit(req: &FitRequest, registry: &Registry, report: &dyn Report) -> Result<Meta> {
    let lib = registry.get(&req.surrogate)?;
    let name = lib.info().name.clone();
    // Fail on the config before reading a large file.
    let config_json = serde_json::Value::Object(req.config.clone()).to_string();
    lib.create(&config_json)
        .map_err(|e| Error::plugin(&name, e))?;
    let staged = StagedDir::new(&req.out, req.force)?;

    let mut loader = Loader::with_model(req.model.as_deref())?;
    report.stage("reading training data", 0);
    let train = loader.load(&req.train, report)?;
    train.require_finite()?;
    let layout = train.layout_or_continuous();
    let mut instance = lib
        .create_with_layout(&config_json, &layout)
        .map_err(|e| Error::plugin(&name, e))?;
    let rows = crate::rowhash::to_bytes(&crate::rowhash::fingerprints(&train.view()));
    report.finish();

    report.stage(&format!("fitting {name}"), 0);
    instance
        .fit(&train.view(), req.seed, &mut PluginSink(report))
        .map_err(|e| Error::plugin(&name, e).with_path(&req.train))?;
    report.finish();
    let state = instance.save().map_err(|e| Error::plugin(&name, e))?;
    let resolved = instance
        .config_json()
        .map_err(|e| Error::plugin(&name, e))?;
    let meta = Meta {
        format: detector::FORMAT.into(),
        schema_version: detector::SCHEMA_VERSION,
        created_by: format!("oodtool {}", env!("CARGO_PKG_VERSION")),
        plugin: PluginRecord {
            name: name.clone(),
            version: lib.info().version.clone(),
            sdk_version: lib.sdk_version().to_owned(),
        },
        config: serde_json::from_str(&resolved).map_err(|e| {
            Error::Internal(format!(
                "plugin `{name}` returned a config that is not JSON: {e}"
            ))
        })?,
        dz: train.dz,
        du: train.du,
        seed: req.seed,
        train: data_record(&req.train, train.n)?,
        // The bundle that encoded the data: `--model`, or the one a latent
        // file records.
        model_sha256: train.bundle_sha256.clone(),
        state_sha256: sha256_bytes(&state),
        state_bytes: state.len(),
        train_rows_sha256: Some(sha256_bytes(&rows)),
        latent_layout: train.layout.clone(),
        calibration: None,
    };
    crate::fileio::write_atomic(&staged.path().join(crate::rowhash::FILE), |w| {
        w.write_all(&rows)
    })?;
    detector::write_new(staged.path(), &meta, &state)?;
    staged.commit()?;
    Ok(meta)
}

impl Error {
    /// Plugin data errors during fit are about the training file: say which.
    fn with_path(self, path: &Path) -> Error {
        match self {
            Error::Plugin { plugin, source } if source.kind == oodtool_sdk::ErrorKind::Data => {
                Error::input(path, format!("plugin `{plugin}`: {}", source.message))
            }
            other => other,
        }
    }
}

/// What a calibrate call produced.
#[derive(Debug, Clone)]
pub struct Calibrated {
    pub thresholds: Vec<Threshold>,
    pub replaced: bool,
    pub version_note: Option<String>,
    /// About the data, for the user: a bound detector calibrated on a file
    /// that records no world model.
    pub warnings: Vec<String>,
}

/// The risks `calibrate` takes only when asked.
#[derive(Debug, Clone, Copy, Default)]
pub struct CalibrateOptions {
    /// Write an alpha whose threshold is +inf. Risk: nothing is ever
    /// rejected at that alpha.
    pub allow_infinite_threshold: bool,
    /// Calibrate on several sampled successors of each transition (a
    /// `sample` key from `encode --samples`). Risk: draws of one transition
    /// are correlated, so the scores are not exchangeable with test
    /// transitions and the false-rejection bound no longer holds.
    pub allow_sampled_rows: bool,
}

/// Refuses a set holding several sampled successors per transition.
fn check_sampled(set: &crate::TransitionSet) -> Result<()> {
    let Some(sample) = &set.sample else {
        return Ok(());
    };
    let draws = sample
        .iter()
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    if draws > 1 {
        return Err(Error::input(
            &set.path,
            format!(
                "the rows are {draws} sampled successors of each transition (key `sample`, drawn by the encoder): \
                 draws of one transition are correlated, so their scores are not exchangeable with test transitions and \
                 the false-rejection bound would not hold; calibrate on encoded means (encoded without sampling) \
                 or on one draw per transition, or set `allow_sampled_rows` to accept that risk"
            ),
        ));
    }
    Ok(())
}

/// Calibrates the detector in `dir` on `data`. Refused, with nothing
/// written: the training file or data sharing rows with it, data encoded by
/// another world model than the detector's, several sampled successors per
/// transition (unless `options.allow_sampled_rows`), and an alpha whose
/// threshold comes out +inf (unless `options.allow_infinite_threshold`).
pub fn calibrate(
    dir: &Path,
    data: &Path,
    alphas: &[Alpha],
    options: CalibrateOptions,
    loader: &mut Loader,
    registry: &Registry,
    report: &dyn Report,
) -> Result<Calibrated> {
    if alphas.is_empty() {
        return Err(Error::Usage(
            "`alphas` is empty: give at least one alpha".into(),
        ));
    }
    let mut det = Detector::open(dir, registry)?;
    loader.check_detector(&det.meta, dir)?;
    // A calibration point that is also a reference point scores low (for
    // kNN, its own distance is zero), so tau comes out biased low and more
    // than alpha of new in-distribution transitions are rejected.
    let data_sha256 = sha256_file(data)?;
    if data_sha256 == det.meta.train.sha256 {
        return Err(Error::input(
            data,
            "this is the training file the detector was fitted on (same sha256): its scores are biased low \
             and the threshold would reject more than alpha; calibrate on a disjoint split (split by episode)",
        ));
    }
    let set = loader.load(data, report)?;
    set.require_dims(det.meta.dz, det.meta.du, "the detector")?;
    set.require_finite()?;
    let warnings: Vec<String> = crate::source::check_data(&det.meta, dir, &set)?
        .into_iter()
        .collect();
    if !options.allow_sampled_rows {
        check_sampled(&set)?;
    }
    if let Some(rows) = detector::read_train_rows(dir, &det.meta)? {
        let shared = crate::rowhash::shared_rows(&rows, &set.view());
        if !shared.is_empty() {
            return Err(crate::rowhash::shared_error(Some(data), &shared, set.n));
        }
    }
    let scored = score_all(&mut det.instance, &set.view(), &vec![false; set.n], report);
    if scored.failed_count() > 0 {
        return Err(Error::Internal(format!(
            "plugin `{}` could not score {} of {} calibration transitions ({}); refusing to calibrate on them",
            det.meta.plugin.name,
            scored.failed_count(),
            set.n,
            scored.first_error.unwrap_or_default()
        )));
    }
    let cal = Calibration::new(&scored.scores)?;
    let thresholds: Vec<Threshold> = alphas.iter().map(|&a| cal.threshold(a)).collect();
    if let Some(t) = thresholds
        .iter()
        .find(|t| t.is_infinite() && !options.allow_infinite_threshold)
    {
        return Err(t.infinite_error("`allow_infinite_threshold`"));
    }
    let replaced = det.meta.calibration.is_some();
    det.meta.calibration = Some(CalibrationRecord::new(
        data_record_with(data, data_sha256, set.n),
        alphas,
        scored.scores,
        &det.meta.config,
    ));
    detector::write_meta(dir, &det.meta)?;
    Ok(Calibrated {
        thresholds,
        replaced,
        version_note: det.version_note,
        warnings,
    })
}
