//! `oodtool encode`: observations -> latent transitions
//! `(z, u, z_pred, z_next, episode, t)`.
//!
//! `u[i]` is the control applied at `obs[i]`; the last step of an episode has
//! no successor and yields no transition. Steps of one episode must be
//! consecutive. Every other per-step array of the observation file passes
//! through under its own key.

use std::path::Path;

use ndarray::{Array1, Array2, ArrayD};
use ndarray_npy::NpzWriter;

use super::bundle::{Bundle, ObsData};
use super::manifest::Dtype;
use crate::npz::{self, AnyArray, Npz};
use crate::progress::Report;
use crate::{Error, Result};

/// Observations go through the graphs in batches of this many.
pub const BATCH: usize = 1024;

#[derive(Debug, Clone)]
pub struct EncodeSummary {
    pub steps: usize,
    pub transitions: usize,
    pub episodes: usize,
    /// Transitions whose control lies outside the manifest's bounds.
    pub out_of_bounds: usize,
    pub passthrough: Vec<String>,
}

/// Latent transitions in memory.
pub struct Encoded {
    pub z: Vec<f32>,
    pub u: Vec<f32>,
    pub z_pred: Vec<f32>,
    pub z_next: Vec<f32>,
    pub episode: Vec<i64>,
    pub t: Vec<i64>,
    /// Rows of the observation file that became transitions.
    pub rows: Vec<usize>,
    /// With sampled successors: which draw each row is.
    pub sample: Option<Vec<i64>>,
    pub summary: EncodeSummary,
}

pub(crate) enum ObsArray {
    F32(ArrayD<f32>),
    U8(ArrayD<u8>),
}

impl ObsArray {
    /// Step `i`'s observation, `size` values.
    pub(crate) fn row(&self, i: usize, size: usize) -> ObsData<'_> {
        match self {
            ObsArray::F32(a) => {
                ObsData::F32(&a.as_slice().expect("standard layout")[i * size..(i + 1) * size])
            }
            ObsArray::U8(a) => {
                ObsData::U8(&a.as_slice().expect("standard layout")[i * size..(i + 1) * size])
            }
        }
    }
}

/// Every manifest observation of the file, checked for dtype and shape [n, ...].
pub(crate) fn read_observations(npz: &mut Npz, bundle: &Bundle, n: usize) -> Result<Vec<ObsArray>> {
    let path = npz.path().to_owned();
    let mut out = Vec::new();
    for o in &bundle.manifest.observations {
        let array = match npz.any(&o.name)? {
            AnyArray::F32(a) if o.dtype == Dtype::Float32 => ObsArray::F32(a),
            AnyArray::U8(a) if o.dtype == Dtype::Uint8 => ObsArray::U8(a),
            _ => {
                return Err(Error::input(
                    &path,
                    format!(
                        "observation `{}` has the wrong dtype: the bundle expects {:?}",
                        o.name, o.dtype
                    ),
                ))
            }
        };
        let shape = match &array {
            ObsArray::F32(a) => a.shape().to_vec(),
            ObsArray::U8(a) => a.shape().to_vec(),
        };
        let mut want = vec![n];
        want.extend(&o.shape);
        if shape != want {
            return Err(Error::input(
                &path,
                format!("observation `{}` has shape {shape:?}, the bundle expects {want:?} (N = {n} steps)", o.name),
            ));
        }
        out.push(array);
    }
    Ok(out)
}

/// Observation rows gathered for one encoder call.
enum Gathered {
    F32(Vec<f32>),
    U8(Vec<u8>),
}

struct GatheredObs(Vec<Gathered>);

impl GatheredObs {
    fn views(&self) -> Vec<ObsData<'_>> {
        self.0
            .iter()
            .map(|g| match g {
                Gathered::F32(v) => ObsData::F32(v),
                Gathered::U8(v) => ObsData::U8(v),
            })
            .collect()
    }
}

fn gather_obs(bundle: &Bundle, obs: &[ObsArray], rows: &[usize]) -> GatheredObs {
    fn pick<T: Copy>(a: &ArrayD<T>, per: usize, rows: &[usize]) -> Vec<T> {
        let flat = a.as_slice().expect("standard layout");
        rows.iter()
            .flat_map(|&r| flat[r * per..(r + 1) * per].iter().copied())
            .collect()
    }
    GatheredObs(
        obs.iter()
            .zip(&bundle.manifest.observations)
            .map(|(a, o)| {
                let per: usize = o.shape.iter().product();
                match a {
                    ObsArray::F32(a) => Gathered::F32(pick(a, per, rows)),
                    ObsArray::U8(a) => Gathered::U8(pick(a, per, rows)),
                }
            })
            .collect(),
    )
}

/// Runs a recurrent encoder time step by time step, all episodes of the
/// file side by side: step t of every episode that long goes in one batch.
/// Each episode starts from zero latent and zero control.
fn encode_recurrent(
    bundle: &mut Bundle,
    obs: &[ObsArray],
    u: &[f32],
    starts: &[usize],
    n: usize,
    report: &dyn Report,
) -> Result<Vec<f32>> {
    let (dz, du) = (bundle.dz(), bundle.du());
    let mut z_all = vec![0.0f32; n * dz];
    let lengths: Vec<usize> = starts
        .iter()
        .enumerate()
        .map(|(k, &s)| starts.get(k + 1).copied().unwrap_or(n) - s)
        .collect();
    let longest = lengths.iter().copied().max().unwrap_or(0);
    let mut done = 0usize;
    for t in 0..longest {
        let active: Vec<usize> = (0..starts.len())
            .filter(|&e| lengths[e] > t)
            .map(|e| starts[e] + t)
            .collect();
        for chunk in active.chunks(BATCH) {
            let mut z_prev = vec![0.0f32; chunk.len() * dz];
            let mut u_prev = vec![0.0f32; chunk.len() * du];
            if t > 0 {
                for (k, &r) in chunk.iter().enumerate() {
                    z_prev[k * dz..(k + 1) * dz].copy_from_slice(&z_all[(r - 1) * dz..r * dz]);
                    u_prev[k * du..(k + 1) * du].copy_from_slice(&u[(r - 1) * du..r * du]);
                }
            }
            let z = bundle.encode(
                chunk.len(),
                &gather_obs(bundle, obs, chunk).views(),
                Some((&z_prev, &u_prev)),
            )?;
            for (k, &r) in chunk.iter().enumerate() {
                z_all[r * dz..(r + 1) * dz].copy_from_slice(&z[k * dz..(k + 1) * dz]);
            }
            done += chunk.len();
            report.position(done as u64, n as u64, "");
        }
    }
    Ok(z_all)
}

/// Start row of each run of equal episode ids, refusing an id that comes back.
fn episode_starts(path: &Path, episode: &[i64]) -> Result<Vec<usize>> {
    let mut starts = vec![0];
    let mut seen = std::collections::HashSet::new();
    seen.insert(episode[0]);
    for i in 1..episode.len() {
        if episode[i] != episode[i - 1] {
            if !seen.insert(episode[i]) {
                return Err(Error::input(
                    path,
                    format!("steps of one episode must be consecutive: episode {} appears again at row {i}", episode[i]),
                ));
            }
            starts.push(i);
        }
    }
    Ok(starts)
}

pub fn encode_observations(
    bundle: &mut Bundle,
    obs_path: &Path,
    report: &dyn Report,
) -> Result<(Encoded, Npz)> {
    let mut npz = Npz::open(obs_path)?;
    let du = bundle.du();
    let u_all = npz.matrix_f32("u")?;
    let n = u_all.nrows();
    if n == 0 {
        return Err(Error::input(obs_path, "holds no steps (`u` is empty)"));
    }
    if u_all.ncols() != du {
        return Err(Error::input(
            obs_path,
            format!(
                "`u` has {} columns, the bundle's control has {du}",
                u_all.ncols()
            ),
        ));
    }
    let episode = npz.vector_i64("episode")?.to_vec();
    if episode.len() != n {
        return Err(Error::input(
            obs_path,
            format!("`episode` has {} entries for {n} steps", episode.len()),
        ));
    }
    let starts = episode_starts(obs_path, &episode)?;
    let obs = read_observations(&mut npz, bundle, n)?;
    let u_all: Vec<f32> = u_all.iter().copied().collect();

    let dz = bundle.dz();
    report.stage("encoding", n as u64);
    let z_all = if bundle.is_recurrent() {
        encode_recurrent(bundle, &obs, &u_all, &starts, n, report)?
    } else {
        let mut z_all = Vec::with_capacity(n * dz);
        for start in (0..n).step_by(BATCH) {
            let rows: Vec<usize> = (start..(start + BATCH).min(n)).collect();
            z_all.extend(bundle.encode(
                rows.len(),
                &gather_obs(bundle, &obs, &rows).views(),
                None,
            )?);
            report.position((start + rows.len()) as u64, n as u64, "");
        }
        z_all
    };
    report.finish();

    let rows: Vec<usize> = (0..n.saturating_sub(1))
        .filter(|&i| episode[i + 1] == episode[i])
        .collect();
    if rows.is_empty() {
        return Err(Error::input(
            obs_path,
            "no episode has two steps, so there is no transition to encode",
        ));
    }
    let pick = |v: &[f32], w: usize, shift: usize| -> Vec<f32> {
        rows.iter()
            .flat_map(|&i| v[(i + shift) * w..(i + shift + 1) * w].iter().copied())
            .collect()
    };
    let z = pick(&z_all, dz, 0);
    let z_next = pick(&z_all, dz, 1);
    let u = pick(&u_all, du, 0);
    report.stage("predicting", rows.len() as u64);
    let z_pred = predict_all(bundle, &z, &u, report)?;
    report.finish();

    let c = &bundle.manifest.control;
    let out_of_bounds = u
        .chunks_exact(du)
        .filter(|row| {
            row.iter()
                .enumerate()
                .any(|(j, &x)| x < c.low[j] || x > c.high[j])
        })
        .count();
    let mut start_of = vec![0usize; n];
    for (k, &s) in starts.iter().enumerate() {
        let end = starts.get(k + 1).copied().unwrap_or(n);
        start_of[s..end].fill(s);
    }
    let used: Vec<&str> = bundle
        .manifest
        .observations
        .iter()
        .map(|o| o.name.as_str())
        .chain(["u", "episode", "t"])
        .collect();
    let passthrough = npz
        .names()
        .iter()
        .filter(|k| !used.contains(&k.as_str()))
        .cloned()
        .collect();
    let summary = EncodeSummary {
        steps: n,
        transitions: rows.len(),
        episodes: starts.len(),
        out_of_bounds,
        passthrough,
    };
    Ok((
        Encoded {
            z,
            u,
            z_pred,
            z_next,
            episode: rows.iter().map(|&i| episode[i]).collect(),
            t: rows.iter().map(|&i| (i - start_of[i]) as i64).collect(),
            rows,
            sample: None,
            summary,
        },
        npz,
    ))
}

/// F(z, u) for every row, in batches of [`BATCH`], each reported as a
/// position of the caller's stage.
pub(crate) fn predict_all(
    bundle: &mut Bundle,
    z: &[f32],
    u: &[f32],
    report: &dyn Report,
) -> Result<Vec<f32>> {
    let (dz, du) = (bundle.dz(), bundle.du());
    let n = u.len() / du.max(1);
    let mut z_pred = Vec::with_capacity(n * dz);
    for start in (0..n).step_by(BATCH) {
        let end = (start + BATCH).min(n);
        z_pred.extend(bundle.predict(
            end - start,
            &z[start * dz..end * dz],
            &u[start * du..end * du],
        )?);
        report.position(end as u64, n as u64, "");
    }
    Ok(z_pred)
}

/// Encodes `obs_path` and writes the transitions to `out` atomically; with
/// `samples = Some((k, seed))`, k sampled successors per transition.
pub fn encode_file(
    bundle: &mut Bundle,
    obs_path: &Path,
    out: &Path,
    samples: Option<(usize, u64)>,
    report: &dyn Report,
) -> Result<EncodeSummary> {
    let (enc, mut npz) = encode_observations(bundle, obs_path, report)?;
    let enc = match samples {
        Some((k, seed)) => super::sampling::sample_successors(bundle, enc, k, seed)?,
        None => enc,
    };
    let (dz, du, m) = (bundle.dz(), bundle.du(), enc.rows.len());
    let mut extra = Vec::new();
    for key in &enc.summary.passthrough {
        if npz::is_meta(key) {
            continue;
        }
        let a = npz.any(key)?;
        if a.rows() == enc.summary.steps {
            extra.push((key.clone(), a.select_rows(&enc.rows)));
        }
    }
    // The observation file's metadata goes through; the bundle's hash is
    // this encoding's own.
    extra.extend(
        npz.meta_entries()?
            .into_iter()
            .filter(|(k, _)| k != npz::BUNDLE_SHA256 && k != npz::LATENT_LAYOUT),
    );
    let bundle_sha256 = npz::meta_text(&bundle.sha256);
    let layout = bundle.layout()?;
    let layout = npz::meta_text(
        &serde_json::to_string(&layout).map_err(|e| crate::Error::Internal(e.to_string()))?,
    );
    crate::fileio::write_atomic_file(out, |file| {
        let e = |e: ndarray_npy::WriteNpzError| std::io::Error::other(e.to_string());
        let mut w = NpzWriter::new(file);
        let mat = |v: &[f32], cols: usize| {
            Array2::from_shape_vec((m, cols), v.to_vec()).expect("rows x cols")
        };
        w.add_array("z", &mat(&enc.z, dz)).map_err(e)?;
        w.add_array("u", &mat(&enc.u, du)).map_err(e)?;
        w.add_array("z_pred", &mat(&enc.z_pred, dz)).map_err(e)?;
        w.add_array("z_next", &mat(&enc.z_next, dz)).map_err(e)?;
        w.add_array("episode", &Array1::from(enc.episode.clone()))
            .map_err(e)?;
        w.add_array("t", &Array1::from(enc.t.clone())).map_err(e)?;
        if let Some(sample) = &enc.sample {
            w.add_array("sample", &Array1::from(sample.clone()))
                .map_err(e)?;
        }
        for (key, a) in &extra {
            a.write(&mut w, key).map_err(e)?;
        }
        w.add_array(npz::BUNDLE_SHA256, &bundle_sha256).map_err(e)?;
        w.add_array(npz::LATENT_LAYOUT, &layout).map_err(e)?;
        w.finish().map_err(e)?;
        Ok(())
    })?;
    Ok(enc.summary)
}
