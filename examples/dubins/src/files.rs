//! Writing the data set folder: `train.npz`, `cal.npz`, `test.npz` (or,
//! with [`Layout::Single`], `all.npz`) and `meta.json`. Every file is
//! written under a temporary name in the folder and renamed into place only
//! once all of them are complete, so a failure while generating or writing
//! leaves no half-written file and the files of an earlier run as they were.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use ndarray_npy::{NpzWriter, WriteNpzError};
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, DateTime};

use crate::arrays::{self, SplitArrays};
use crate::dataset::{self, GenerateConfig, Layout, SINGLE_NAME, SPLIT_FRACTIONS, SPLIT_NAMES};
use crate::render::{self, Renderer};
use crate::{policy, sim, Error, Result};

/// What one written part holds.
#[derive(Debug, Clone, PartialEq)]
pub struct PartSummary {
    pub name: &'static str,
    pub path: PathBuf,
    pub steps: usize,
    pub episodes: usize,
    /// Share of steps with the `near` flag.
    pub near_fraction: f64,
    /// Share of steps whose control the expert chose.
    pub expert_fraction: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    pub parts: Vec<PartSummary>,
    pub meta: PathBuf,
    /// Draws thrown away because they entered the unsafe disk.
    pub collided: usize,
    /// Draws thrown away because they left the arena within a few steps.
    pub too_short: usize,
    /// Kept episodes that end before a collision (the random policy's).
    pub cut: usize,
}

/// Generates the data set `config` describes into `dir` (created if
/// missing), replacing the files of an earlier run.
pub fn write_dataset(dir: &Path, config: &GenerateConfig) -> Result<Summary> {
    config.validate()?;
    let renderer = Renderer::for_world(config.render, &config.world)?;
    let drawn = dataset::generate_episodes(config)?;
    // Each part: its name, its episode ids and whether it is the test part.
    let parts: Vec<(&'static str, Vec<usize>, bool)> = match config.layout {
        Layout::Split => SPLIT_NAMES
            .into_iter()
            .zip(dataset::split_episodes(drawn.episodes.len(), config.seed))
            .zip([false, false, true])
            .map(|((name, ids), is_test)| (name, ids, is_test))
            .collect(),
        Layout::Single => vec![(SINGLE_NAME, (0..drawn.episodes.len()).collect(), false)],
    };
    fs::create_dir_all(dir).map_err(|e| Error::io(dir, "cannot create the folder", e))?;
    // Caught before anything is written: a rename over a folder fails, and
    // failing there would leave the earlier parts replaced and the rest not.
    let names = parts.iter().map(|(n, _, _)| format!("{n}.npz"));
    for target in names.chain(["meta.json".to_owned()]) {
        let target = dir.join(target);
        if target.is_dir() {
            return Err(Error::config(format!(
                "{} is a folder; remove it or write elsewhere",
                target.display()
            )));
        }
    }

    let mut staging = Staging::default();
    let mut summaries = Vec::new();
    for &(name, ref ids, is_test) in &parts {
        let episodes: Vec<_> = ids.iter().map(|&i| &drawn.episodes[i]).collect();
        let levels = is_test.then_some(config.du_levels.as_slice());
        let split = arrays::build(
            &episodes,
            &config.world,
            &renderer,
            config.near_radius,
            levels,
        );
        let path = dir.join(format!("{name}.npz"));
        let tmp = staging.add(&path);
        write_npz(&tmp, &split).map_err(|e| e.at(&path))?;
        summaries.push(summarize(name, path, ids.len(), &split));
    }
    let meta = dir.join("meta.json");
    let text = meta_json(config, &drawn, &summaries);
    let tmp = staging.add(&meta);
    write_synced(&tmp, |w| w.write_all(text.as_bytes()))
        .map_err(|e| Error::io(&meta, "cannot write", e))?;
    staging.commit(dir)?;
    Ok(Summary {
        parts: summaries,
        meta,
        collided: drawn.collided,
        too_short: drawn.too_short,
        cut: drawn.cut,
    })
}

fn summarize(name: &'static str, path: PathBuf, episodes: usize, a: &SplitArrays) -> PartSummary {
    let n = a.steps().max(1) as f64;
    PartSummary {
        name,
        path,
        steps: a.steps(),
        episodes,
        near_fraction: a.near.sum() as f64 / n,
        expert_fraction: a.expert.sum() as f64 / n,
    }
}

enum WriteError {
    Io(std::io::Error),
    Npz(WriteNpzError),
}

impl WriteError {
    fn at(self, path: &Path) -> Error {
        match self {
            WriteError::Io(e) => Error::io(path, "cannot write", e),
            WriteError::Npz(e) => Error::Npz {
                path: path.to_owned(),
                source: e,
            },
        }
    }
}

impl From<WriteNpzError> for WriteError {
    fn from(e: WriteNpzError) -> Self {
        WriteError::Npz(e)
    }
}

impl From<std::io::Error> for WriteError {
    fn from(e: std::io::Error) -> Self {
        WriteError::Io(e)
    }
}

fn write_npz(path: &Path, a: &SplitArrays) -> Result<(), WriteError> {
    let largest = a
        .perturbations
        .as_ref()
        .map_or(a.image.len(), |p| p.image_next_perturbed.len());
    // A fixed timestamp: the archive's bytes must depend on the data only.
    let options = SimpleFileOptions::default()
        .compression_method(CompressionMethod::Deflated)
        .compression_level(Some(1))
        .last_modified_time(DateTime::default())
        .large_file(largest >= (u32::MAX / 2) as usize);
    let mut npz = NpzWriter::new_with_options(BufWriter::new(File::create(path)?), options);
    npz.add_array("image", &a.image)?;
    npz.add_array("u", &a.u)?;
    npz.add_array("episode", &a.episode)?;
    npz.add_array("t", &a.t)?;
    npz.add_array("state", &a.state)?;
    npz.add_array("expert", &a.expert)?;
    npz.add_array("near", &a.near)?;
    if let Some(p) = &a.perturbations {
        npz.add_array("du_levels", &p.du_levels)?;
        npz.add_array("u_perturbed", &p.u_perturbed)?;
        npz.add_array("image_next", &p.image_next)?;
        npz.add_array("image_next_perturbed", &p.image_next_perturbed)?;
    }
    let file = npz.finish()?.into_inner().map_err(|e| e.into_error())?;
    file.sync_all()?;
    Ok(())
}

fn write_synced(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<&mut File>) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let mut file = File::create(path)?;
    {
        let mut w = BufWriter::new(&mut file);
        write(&mut w)?;
        w.flush()?;
    }
    file.sync_all()
}

/// Temporary files waiting to be renamed over their targets; dropped without
/// [`Staging::commit`], it removes them.
#[derive(Default)]
struct Staging {
    files: Vec<(PathBuf, PathBuf)>,
}

impl Staging {
    fn add(&mut self, target: &Path) -> PathBuf {
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = target.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
        self.files.push((tmp.clone(), target.to_owned()));
        tmp
    }

    fn commit(mut self, dir: &Path) -> Result<()> {
        let files = std::mem::take(&mut self.files);
        for (i, (tmp, target)) in files.iter().enumerate() {
            if let Err(e) = fs::rename(tmp, target) {
                for (rest, _) in &files[i..] {
                    let _ = fs::remove_file(rest);
                }
                return Err(Error::io(target, "cannot move into place", e));
            }
        }
        // Makes the renames themselves durable; not every platform can open
        // a folder for syncing, and the files are complete either way.
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        for (tmp, _) in &self.files {
            let _ = fs::remove_file(tmp);
        }
    }
}

fn meta_json(config: &GenerateConfig, drawn: &dataset::Episodes, parts: &[PartSummary]) -> String {
    let e = &config.expert;
    let s = &config.starts;
    let (fractions, du_levels): (&[f64], &[f64]) = match config.layout {
        Layout::Split => (&SPLIT_FRACTIONS, &config.du_levels),
        // One part, and no perturbations in it.
        Layout::Single => (&[1.0], &[]),
    };
    let mut value = serde_json::json!({
        "generator": concat!("oodtool-dubins ", env!("CARGO_PKG_VERSION")),
        "seed": config.seed,
        "episodes": config.episodes,
        "max_steps": config.steps,
        "min_steps": dataset::MIN_EPISODE_STEPS,
        "near_radius": config.near_radius,
        "du_levels": du_levels,
        "split_fractions": fractions,
        "policy": config.policy.name(),
        "physics": {
            "speed": config.world.speed,
            "dt": sim::DT,
            "u_max": sim::U_MAX,
            "unsafe_radius": config.world.obstacle_radius,
            "arena_half_width": sim::ARENA_HALF_WIDTH,
        },
        "render": {
            "size": config.render.size,
            "supersample": config.render.supersample,
            "metres_per_pixel": 2.0 * sim::ARENA_HALF_WIDTH / config.render.size as f64,
            "row0": "top (+y up)",
            "body_radius": render::BODY_RADIUS,
            "marker_radius": render::MARKER_RADIUS,
            "marker_offset": render::MARKER_OFFSET,
            "background": render::BACKGROUND,
            "obstacle": render::OBSTACLE,
            "body": render::BODY,
            "marker": render::MARKER,
        },
        "expert": { "lookahead": e.lookahead, "margin": e.margin, "noise": e.noise },
        "random_hold_steps": [policy::HOLD_MIN, policy::HOLD_MAX],
        "starts": {
            "aimed_fraction": s.aimed_fraction,
            "ring": [s.ring.0, s.ring.1],
            "aim_spread": s.aim_spread,
            "clearance": s.clearance,
        },
        "discarded": { "collided": drawn.collided, "too_short": drawn.too_short },
        "parts": parts.iter().map(|p| serde_json::json!({
            "name": p.name,
            "file": format!("{}.npz", p.name),
            "steps": p.steps,
            "episodes": p.episodes,
            "near_fraction": p.near_fraction,
            "expert_fraction": p.expert_fraction,
        })).collect::<Vec<_>>(),
    });
    if config.policy == policy::Policy::Random {
        // Kept, not discarded: episodes that end before the step into the disk.
        value["cut_before_collision"] = drawn.cut.into();
    }
    let mut text = serde_json::to_string_pretty(&value).expect("JSON values always serialize");
    text.push('\n');
    text
}
