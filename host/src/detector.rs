//! The detector artifact: a folder with `detector.json` (metadata, config,
//! calibration scores) and `state.bin` (the plugin's fitted state).
//! The format is documented in the README; `schema_version` changes when it
//! does.

use std::fs;
use std::path::{Path, PathBuf};

use oodtool_sdk::{PluginLibrary, SurrogateInstance};
use serde::{Deserialize, Serialize};

use crate::calibration::{Alpha, Calibration, Threshold};
use crate::discovery::Registry;
use crate::fileio::{sha256_bytes, write_atomic};
use crate::{Error, Result};

pub const SCHEMA_VERSION: u32 = 1;
pub const FORMAT: &str = "oodtool-detector";
pub const META_FILE: &str = "detector.json";
pub const STATE_FILE: &str = "state.bin";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PluginRecord {
    pub name: String,
    pub version: String,
    pub sdk_version: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DataRecord {
    /// The file name as given, for people; the hash is what identifies it.
    pub file: String,
    pub sha256: String,
    pub n: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationRecord {
    pub data: DataRecord,
    /// Alphas given to the calibrate call, in order; the first is the default.
    pub alphas: Vec<f64>,
    /// The same alphas as the exact decimals the thresholds are computed
    /// from; absent in detectors calibrated before they were kept (the
    /// floats' shortest decimals stand in).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha_decimals: Option<Vec<String>>,
    /// One score per calibration transition, in data order.
    pub scores: Vec<f32>,
    /// sha256 of the plugin config the scores were made under (every key
    /// but `threads`, which does not change a score); a detector whose
    /// config no longer matches must be recalibrated. Absent in detectors
    /// calibrated before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config_sha256: Option<String>,
}

impl CalibrationRecord {
    pub fn new(
        data: DataRecord,
        alphas: &[Alpha],
        scores: Vec<f32>,
        config: &serde_json::Value,
    ) -> CalibrationRecord {
        CalibrationRecord {
            data,
            alphas: alphas.iter().map(|a| a.get()).collect(),
            alpha_decimals: Some(alphas.iter().map(Alpha::to_string).collect()),
            scores,
            config_sha256: Some(config_sha256(config)),
        }
    }

    /// The calibrated alphas, checked: at least one, each in (0, 1), and
    /// the decimals matching the floats.
    pub fn alphas(&self) -> std::result::Result<Vec<Alpha>, String> {
        if self.alphas.is_empty() {
            return Err("the calibration lists no alphas".into());
        }
        let parsed = match &self.alpha_decimals {
            Some(d) if d.len() != self.alphas.len() => {
                return Err(format!(
                    "{} alpha decimals for {} alphas",
                    d.len(),
                    self.alphas.len()
                ))
            }
            Some(d) => d
                .iter()
                .map(|s| s.parse::<Alpha>().map_err(|e| format!("alpha `{s}`: {e}")))
                .collect::<std::result::Result<Vec<_>, _>>()?,
            None => self
                .alphas
                .iter()
                .map(|&a| Alpha::new(a).map_err(|e| format!("alpha {a}: {e}")))
                .collect::<std::result::Result<Vec<_>, _>>()?,
        };
        if let Some((a, f)) = parsed
            .iter()
            .zip(&self.alphas)
            .find(|(a, f)| (a.get() - **f).abs() > 1e-12)
        {
            return Err(format!("alpha decimal {a} does not match the alpha {f}"));
        }
        Ok(parsed)
    }

    /// Everything a reader relies on, so that a malformed file is refused
    /// when it is read, not when a threshold is asked for.
    fn validate(&self) -> std::result::Result<(), String> {
        self.alphas()?;
        if self.scores.is_empty() {
            return Err("the calibration holds no scores".into());
        }
        if let Some(i) = self.scores.iter().position(|s| !s.is_finite()) {
            return Err(format!("calibration score {i} is not finite"));
        }
        if self.data.n != self.scores.len() {
            return Err(format!(
                "the calibration data has {} rows but {} scores are recorded",
                self.data.n,
                self.scores.len()
            ));
        }
        Ok(())
    }
}

/// The hash [`CalibrationRecord::config_sha256`] records.
pub fn config_sha256(config: &serde_json::Value) -> String {
    let mut c = config.clone();
    if let Some(map) = c.as_object_mut() {
        map.remove("threads");
    }
    crate::fileio::sha256_bytes(c.to_string().as_bytes())
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    pub format: String,
    pub schema_version: u32,
    pub created_by: String,
    pub plugin: PluginRecord,
    pub config: serde_json::Value,
    pub dz: usize,
    pub du: usize,
    pub seed: u64,
    pub train: DataRecord,
    /// sha256 of the world-model bundle the data was encoded with; `null`
    /// for a detector fitted on latent files that record none (unbound).
    pub model_sha256: Option<String>,
    pub state_sha256: String,
    pub state_bytes: usize,
    /// sha256 of `train_rows.bin`, the training rows' fingerprints (see
    /// [`crate::rowhash`]); absent in detectors fitted before they were kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_rows_sha256: Option<String>,
    /// The latent's layout as the training data recorded it; absent for
    /// data without one (all continuous) and in detectors fitted before
    /// layouts were kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latent_layout: Option<oodtool_sdk::LatentLayout>,
    pub calibration: Option<CalibrationRecord>,
}

impl Meta {
    /// The layout the detector was fitted on (all continuous where none was recorded).
    pub fn layout(&self) -> oodtool_sdk::LatentLayout {
        self.latent_layout
            .clone()
            .unwrap_or_else(|| oodtool_sdk::LatentLayout::continuous(self.dz))
    }

    fn validate(&self) -> std::result::Result<(), String> {
        if self.dz == 0 || self.du == 0 {
            return Err(format!(
                "dz = {} and du = {} must both be at least 1",
                self.dz, self.du
            ));
        }
        if self
            .dz
            .checked_add(self.du)
            .and_then(|w| w.checked_mul(2))
            .is_none()
        {
            return Err(format!("dz = {} and du = {} overflow", self.dz, self.du));
        }
        if let Some(l) = &self.latent_layout {
            oodtool_sdk::LatentLayout::new(l.parts.clone())
                .map_err(|e| format!("latent_layout: {e}"))?;
            if l.dz() != self.dz {
                return Err(format!(
                    "latent_layout describes {} columns, but dz is {}",
                    l.dz(),
                    self.dz
                ));
            }
        }
        match &self.calibration {
            Some(c) => c.validate().map_err(|e| format!("calibration: {e}")),
            None => Ok(()),
        }
    }

    pub fn calibration(&self) -> Result<Option<Calibration>> {
        self.calibration
            .as_ref()
            .map(|c| Calibration::new(&c.scores))
            .transpose()
    }

    /// Refuses a calibration made under another plugin config than the one
    /// `detector.json` now holds: its scores, and so its thresholds, would
    /// belong to another detector.
    pub fn check_calibration(&self, dir: &Path) -> Result<()> {
        let Some(recorded) = self
            .calibration
            .as_ref()
            .and_then(|c| c.config_sha256.as_ref())
        else {
            return Ok(());
        };
        let current = config_sha256(&self.config);
        if *recorded != current {
            return Err(Error::input(
                meta_path(dir),
                format!(
                    "the plugin config was changed after calibration (config sha256 {current}, calibrated under {recorded}): \
                     the calibration scores belong to the old config; calibrate {} again",
                    dir.display()
                ),
            ));
        }
        Ok(())
    }

    /// Refuses the detector for a world model other than the one it was
    /// fitted through; `named` says where the other's hash comes from (a
    /// bundle folder, the loader's `model`). An unbound detector passes: each caller
    /// decides what that is worth.
    pub fn check_bundle(&self, dir: &Path, bundle_sha256: &str, named: &str) -> Result<()> {
        match &self.model_sha256 {
            Some(fitted) if fitted != bundle_sha256 => Err(Error::Usage(format!(
                "{} was fitted on transitions of the world model with sha256 {fitted}, but {named} has sha256 {bundle_sha256}: \
                 its scores would mean nothing here; refit the detector with this model",
                dir.display()
            ))),
            _ => Ok(()),
        }
    }

    /// Thresholds for each alpha of the last calibrate call.
    pub fn thresholds(&self) -> Result<Vec<Threshold>> {
        let (Some(rec), Some(cal)) = (&self.calibration, self.calibration()?) else {
            return Ok(Vec::new());
        };
        let alphas = rec.alphas().map_err(Error::Usage)?;
        Ok(alphas.into_iter().map(|a| cal.threshold(a)).collect())
    }
}

fn meta_path(dir: &Path) -> PathBuf {
    dir.join(META_FILE)
}

/// The training rows' fingerprints, checked against their recorded hash;
/// `None` for a detector that kept none.
pub fn read_train_rows(dir: &Path, meta: &Meta) -> Result<Option<Vec<u64>>> {
    let Some(recorded) = &meta.train_rows_sha256 else {
        return Ok(None);
    };
    let path = dir.join(crate::rowhash::FILE);
    let bytes = fs::read(&path).map_err(|e| {
        Error::input(
            &path,
            format!("cannot read the training-row fingerprints: {e}"),
        )
    })?;
    if sha256_bytes(&bytes) != *recorded {
        return Err(Error::input(
            &path,
            "the training-row fingerprints do not match their recorded sha256 (corrupt or replaced)",
        ));
    }
    crate::rowhash::from_bytes(&bytes, &path).map(Some)
}

/// Writes both files into `dir` (a staging folder).
pub fn write_new(dir: &Path, meta: &Meta, state: &[u8]) -> Result<()> {
    write_atomic(&dir.join(STATE_FILE), |w| w.write_all(state))?;
    write_meta(dir, meta)
}

pub fn write_meta(dir: &Path, meta: &Meta) -> Result<()> {
    let json = serde_json::to_vec_pretty(meta).map_err(|e| Error::Internal(e.to_string()))?;
    write_atomic(&meta_path(dir), |w| {
        w.write_all(&json)?;
        w.write_all(b"\n")
    })
}

/// Reads `detector.json`, checking format and schema version.
pub fn read_meta(dir: &Path) -> Result<Meta> {
    let path = meta_path(dir);
    if !dir.is_dir() {
        return Err(Error::input(dir, "not a detector folder (no such folder)"));
    }
    let bytes = fs::read(&path)
        .map_err(|e| Error::input(&path, format!("cannot read the detector metadata: {e}")))?;
    let value: serde_json::Value = serde_json::from_slice(&bytes)
        .map_err(|e| Error::input(&path, format!("not valid JSON: {e}")))?;
    if value.get("format").and_then(|f| f.as_str()) != Some(FORMAT) {
        return Err(Error::input(
            &path,
            "not an oodtool detector (`format` is not \"oodtool-detector\")",
        ));
    }
    let version = value.get("schema_version").and_then(|v| v.as_u64());
    if version != Some(u64::from(SCHEMA_VERSION)) {
        return Err(Error::input(
            &path,
            format!(
                "detector schema version {version:?}; this oodtool reads version {SCHEMA_VERSION}"
            ),
        ));
    }
    let meta: Meta = serde_json::from_value(value)
        .map_err(|e| Error::input(&path, format!("malformed detector metadata: {e}")))?;
    meta.validate()
        .map_err(|e| Error::input(&path, format!("malformed detector metadata: {e}")))?;
    Ok(meta)
}

/// A detector opened for scoring: its metadata and a live plugin instance
/// holding the fitted state.
pub struct Detector {
    pub dir: PathBuf,
    pub meta: Meta,
    pub instance: SurrogateInstance,
    /// Set when the plugin's minor or patch version differs from the one
    /// that fitted the detector.
    pub version_note: Option<String>,
}

/// Same major version: loads, with a note if anything else differs.
/// Another major: refused, naming both.
pub fn check_plugin_version(recorded: &str, found: &str, name: &str) -> Result<Option<String>> {
    let parse = |v: &str| {
        semver::Version::parse(v)
            .map_err(|e| Error::Internal(format!("plugin `{name}` version `{v}`: {e}")))
    };
    let (r, f) = (parse(recorded)?, parse(found)?);
    if r.major != f.major {
        return Err(Error::Usage(format!(
            "the detector was fitted with plugin `{name}` {recorded}, but the plugin found is {found}: \
             major versions differ, so its saved state cannot be trusted; refit with {found} or install {name} {}.x",
            r.major
        )));
    }
    Ok((r != f).then(|| format!("fitted with `{name}` {recorded}, scoring with {found}")))
}

impl Detector {
    pub fn open(dir: &Path, registry: &Registry) -> Result<Detector> {
        let meta = read_meta(dir)?;
        let lib = registry.get(&meta.plugin.name)?;
        Self::open_with(dir, meta, lib)
    }

    pub fn open_with(dir: &Path, meta: Meta, lib: &PluginLibrary) -> Result<Detector> {
        let name = &meta.plugin.name;
        if let Err(e) = semver::Version::parse(&meta.plugin.version) {
            return Err(Error::input(
                meta_path(dir),
                format!(
                    "the recorded plugin version `{}` is not a version: {e}",
                    meta.plugin.version
                ),
            ));
        }
        let version_note = check_plugin_version(&meta.plugin.version, &lib.info().version, name)?;
        let state_path = dir.join(STATE_FILE);
        let state = fs::read(&state_path)
            .map_err(|e| Error::input(&state_path, format!("cannot read the fitted state: {e}")))?;
        if sha256_bytes(&state) != meta.state_sha256 {
            return Err(Error::input(
                &state_path,
                "the fitted state does not match its recorded sha256 (corrupt or replaced)",
            ));
        }
        let config =
            serde_json::to_string(&meta.config).map_err(|e| Error::Internal(e.to_string()))?;
        let mut instance =
            lib.create_with_layout(&config, &meta.layout())
                .map_err(|e| match e.kind {
                    oodtool_sdk::ErrorKind::Config => Error::input(
                        meta_path(dir),
                        format!("plugin `{name}` refuses the config recorded here: {e}"),
                    ),
                    _ => Error::plugin(name, e),
                })?;
        instance.load(&state).map_err(|e| match e.kind {
            oodtool_sdk::ErrorKind::State | oodtool_sdk::ErrorKind::Data => Error::input(
                &state_path,
                format!("plugin `{name}` cannot restore this fitted state: {e}"),
            ),
            _ => Error::plugin(name, e),
        })?;
        Ok(Detector {
            dir: dir.to_owned(),
            meta,
            instance,
            version_note,
        })
    }

    /// The threshold at `alpha`, or at the default alpha of the last
    /// calibrate call; `None` for an uncalibrated detector.
    pub fn threshold(&self, alpha: Option<Alpha>) -> Result<Option<Threshold>> {
        let Some(cal) = self.meta.calibration()? else {
            return Ok(None);
        };
        let alpha = match alpha {
            Some(a) => a,
            None => {
                let rec = self.meta.calibration.as_ref().expect("calibrated");
                rec.alphas()
                    .map_err(|e| Error::input(meta_path(&self.dir), e))?[0]
            }
        };
        Ok(Some(cal.threshold(alpha)))
    }
}
