//! `oodtool encode`: observations -> latent transitions
//! `(z, u, z_pred, z_next, episode, t)`.
//!
//! `u[i]` is the control applied at `obs[i]`; the last step of an episode has
//! no successor and yields no transition. Steps of one episode must be
//! consecutive. Every other per-step array of the observation file passes
//! through under its own key.
//!
//! The file is read a chunk of steps at a time ([`steps`]), the next chunk
//! while the bundle encodes this one, whose successors the dynamics predict
//! on a third thread while the encoder takes the next chunk; the transitions
//! are written as they come ([`crate::npz_stream`]): memory does not grow
//! with the file, and observation files over 4 GiB (zip64) read as any
//! other. The paths that keep the latents in memory
//! ([`encode_observations`], for `--model`) hold the latents, never the
//! images.

mod steps;
mod stream;

pub use super::encoded::{EncodeSummary, Encoded, BATCH};
use std::path::Path;

use ndarray::ArrayD;

use super::bundle::{Bundle, Dynamics, ObsData};
use super::manifest::Dtype;
use crate::npz::{self, AnyArray, Npz};
use crate::npz_stream::{self as npzs, Column, NpyRows};
use crate::progress::Report;
use crate::{Error, Result};
use steps::StepReader;
use stream::{Batch, Stream};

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

/// Runs every chunk of `reader` through the bundle, reading the next chunk
/// on another thread meanwhile and predicting the successors on a third,
/// and hands each chunk's transitions to `sink` (on that third thread).
/// Returns how many controls lie outside the manifest's bounds.
fn run(
    bundle: &mut Bundle,
    mut reader: StepReader,
    report: &dyn Report,
    sink: &mut (dyn FnMut(Batch) -> Result<()> + Send),
) -> Result<usize> {
    let n = reader.steps as u64;
    let c = bundle.manifest.control.clone();
    let mut stream = Stream::new(bundle);
    let (mut encoder, mut dynamics) = bundle.split();
    let mut out_of_bounds = 0;
    report.stage("encoding", n);
    std::thread::scope(|scope| {
        // Chunks go to the encoder one at a time, and come back to be
        // refilled: two are in flight, and their buffers are allocated once.
        let (tx, rx) = std::sync::mpsc::sync_channel(0);
        let (back, returned) = std::sync::mpsc::sync_channel::<steps::Steps>(2);
        scope.spawn(move || loop {
            let next = reader.next_chunk(returned.try_recv().ok()).transpose();
            let stop = !matches!(next, Some(Ok(_)));
            if let Some(next) = next {
                if tx.send(next).is_err() {
                    break;
                }
            }
            if stop {
                break;
            }
        });
        // The dynamics predict one chunk's successors while the encoder
        // takes the next chunk: they are a sixth of a conv model's work.
        let (to_dynamics, batches) = std::sync::mpsc::sync_channel::<Batch>(0);
        let predicted = scope.spawn(move || -> Result<()> {
            for mut batch in batches {
                batch.z_pred = predict_all(&mut dynamics, &batch.z, &batch.u, &crate::NoReport)?;
                sink(batch)?;
            }
            Ok(())
        });
        let encoded = (|| {
            for steps in rx {
                let steps = steps?;
                let done = (steps.first + steps.len) as u64;
                let batch = stream.push(&mut encoder, &steps)?;
                let _ = back.try_send(steps);
                out_of_bounds += batch
                    .u
                    .chunks_exact(c.dim)
                    .filter(|row| {
                        row.iter()
                            .enumerate()
                            .any(|(j, &x)| x < c.low[j] || x > c.high[j])
                    })
                    .count();
                if to_dynamics.send(batch).is_err() {
                    break; // the dynamics stopped on an error, which join returns
                }
                report.position(done, n, "");
                if report.cancelled() {
                    return Err(Error::Usage("cancelled".into()));
                }
            }
            Ok(())
        })();
        drop(to_dynamics);
        let predicted = predicted
            .join()
            .unwrap_or_else(|_| Err(Error::Internal("the dynamics thread panicked".into())));
        // The dynamics work a chunk behind the encoder: their error is the
        // earlier one.
        predicted.and(encoded)
    })?;
    report.finish();
    Ok(out_of_bounds)
}

fn summary(reader: &StepReader) -> EncodeSummary {
    EncodeSummary {
        steps: reader.steps,
        transitions: reader.transitions,
        episodes: reader.episodes,
        out_of_bounds: 0,
        passthrough: reader.unused.clone(),
    }
}

/// Encodes every transition of `obs_path` into memory (the latents only).
pub fn encode_observations(
    bundle: &mut Bundle,
    obs_path: &Path,
    report: &dyn Report,
) -> Result<(Encoded, Npz)> {
    let npz = Npz::open(obs_path)?;
    let reader = StepReader::open(&npz, bundle, false)?;
    let mut summary = summary(&reader);
    let m = reader.transitions;
    let (dz, du) = (bundle.dz(), bundle.du());
    let mut enc = Encoded {
        z: Vec::with_capacity(m * dz),
        u: Vec::with_capacity(m * du),
        z_pred: Vec::with_capacity(m * dz),
        z_next: Vec::with_capacity(m * dz),
        episode: Vec::with_capacity(m),
        t: Vec::with_capacity(m),
        rows: Vec::with_capacity(m),
        sample: None,
        summary: summary.clone(),
    };
    summary.out_of_bounds = run(bundle, reader, report, &mut |b| {
        enc.z.extend(b.z);
        enc.u.extend(b.u);
        enc.z_pred.extend(b.z_pred);
        enc.z_next.extend(b.z_next);
        enc.episode.extend(b.episode);
        enc.t.extend(b.t);
        enc.rows.extend(b.rows);
        Ok(())
    })?;
    enc.summary = summary;
    Ok((enc, npz))
}

/// F(z, u) for every row, in batches of [`BATCH`], each reported as a
/// position of the caller's stage.
pub(crate) fn predict_all(
    dynamics: &mut Dynamics,
    z: &[f32],
    u: &[f32],
    report: &dyn Report,
) -> Result<Vec<f32>> {
    let (dz, du) = (dynamics.manifest.dz(), dynamics.manifest.control.dim);
    let n = u.len() / du.max(1);
    let mut z_pred = Vec::with_capacity(n * dz);
    for start in (0..n).step_by(BATCH) {
        let end = (start + BATCH).min(n);
        z_pred.extend(dynamics.predict(
            end - start,
            &z[start * dz..end * dz],
            &u[start * du..end * du],
        )?);
        report.position(end as u64, n as u64, "");
    }
    Ok(z_pred)
}

/// The columns every latent file starts with.
struct Latents {
    z: Column,
    u: Column,
    z_pred: Column,
    z_next: Column,
    episode: Column,
    t: Column,
}

impl Latents {
    fn new(dir: &Path, dz: usize, du: usize) -> Result<Latents> {
        let f = |key: &str, cols: usize| Column::new(dir, key, "<f4", &[cols as u64]);
        Ok(Latents {
            z: f("z", dz)?,
            u: f("u", du)?,
            z_pred: f("z_pred", dz)?,
            z_next: f("z_next", dz)?,
            episode: Column::new(dir, "episode", "<i8", &[])?,
            t: Column::new(dir, "t", "<i8", &[])?,
        })
    }

    fn push(
        &mut self,
        z: &[f32],
        u: &[f32],
        z_pred: &[f32],
        z_next: &[f32],
        episode: &[i64],
        t: &[i64],
    ) -> std::io::Result<()> {
        self.z.push_f32(z)?;
        self.u.push_f32(u)?;
        self.z_pred.push_f32(z_pred)?;
        self.z_next.push_f32(z_next)?;
        self.episode.push_i64(episode)?;
        self.t.push_i64(t)
    }

    fn into_columns(self) -> Vec<Column> {
        vec![
            self.z,
            self.u,
            self.z_pred,
            self.z_next,
            self.episode,
            self.t,
        ]
    }
}

/// The folder whose disk the temporary columns of `out` go to.
fn spool_dir(out: &Path) -> &Path {
    out.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// The observation file's metadata (but the bundle's hash and layout, which
/// are this encoding's own), then this encoding's.
fn meta_columns(bundle: &Bundle, obs_path: &Path, npz: &Npz, dir: &Path) -> Result<Vec<Column>> {
    let mut out = Vec::new();
    for key in npz.names().iter().filter(|k| npz::is_meta(k)) {
        if key == npz::BUNDLE_SHA256 || key == npz::LATENT_LAYOUT {
            continue;
        }
        let mut rows = NpyRows::open(obs_path, key)?;
        rows.require_c_order()?;
        let mut c = if rows.shape().is_empty() {
            Column::scalar(dir, key, rows.descr())?
        } else {
            Column::new(dir, key, rows.descr(), rows.row_shape())?
        };
        let mut bytes = Vec::new();
        rows.read_rows(rows.rows() as usize, &mut bytes)?;
        c.push_rows(&bytes, rows.rows())
            .map_err(|e| Error::io(dir, "cannot write a temporary file in", e))?;
        out.push(c);
    }
    let layout =
        serde_json::to_string(&bundle.layout()?).map_err(|e| Error::Internal(e.to_string()))?;
    out.push(npzs::text_column(dir, npz::BUNDLE_SHA256, &bundle.sha256)?);
    out.push(npzs::text_column(dir, npz::LATENT_LAYOUT, &layout)?);
    Ok(out)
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
    let dir = spool_dir(out);
    let (dz, du) = (bundle.dz(), bundle.du());
    let spool = |e: std::io::Error| Error::io(dir, "cannot write a temporary file in", e);
    let (mut columns, npz, summary) = match samples {
        None => {
            let npz = Npz::open(obs_path)?;
            let reader = StepReader::open(&npz, bundle, true)?;
            let mut summary = summary(&reader);
            let mut latents = Latents::new(dir, dz, du)?;
            let mut pass = reader
                .pass_keys
                .iter()
                .map(|p| Column::new(dir, &p.key, &p.descr, &p.row_shape))
                .collect::<Result<Vec<_>>>()?;
            summary.out_of_bounds = run(bundle, reader, report, &mut |b| {
                latents
                    .push(&b.z, &b.u, &b.z_pred, &b.z_next, &b.episode, &b.t)
                    .map_err(spool)?;
                for (c, bytes) in pass.iter_mut().zip(&b.pass) {
                    c.push_rows(bytes, b.rows.len() as u64).map_err(spool)?;
                }
                Ok(())
            })?;
            let mut columns = latents.into_columns();
            columns.extend(pass);
            (columns, npz, summary)
        }
        Some((k, seed)) => {
            let (enc, npz) = encode_observations(bundle, obs_path, report)?;
            let enc = super::sampling::sample_successors(bundle, enc, k, seed)?;
            let mut latents = Latents::new(dir, dz, du)?;
            latents
                .push(
                    &enc.z,
                    &enc.u,
                    &enc.z_pred,
                    &enc.z_next,
                    &enc.episode,
                    &enc.t,
                )
                .map_err(spool)?;
            let mut columns = latents.into_columns();
            let mut sample = Column::new(dir, "sample", "<i8", &[])?;
            sample
                .push_i64(enc.sample.as_deref().unwrap_or(&[]))
                .map_err(spool)?;
            columns.push(sample);
            for key in enc.summary.passthrough.iter().filter(|k| !npz::is_meta(k)) {
                let rows = NpyRows::open(obs_path, key)?;
                if !rows.shape().is_empty() && rows.rows() as usize == enc.summary.steps {
                    columns.push(select_rows(rows, &enc.rows, dir)?);
                }
            }
            (columns, npz, enc.summary)
        }
    };
    columns.extend(meta_columns(bundle, obs_path, &npz, dir)?);
    npzs::write_npz(out, columns)?;
    Ok(summary)
}

/// The rows at `index` (ascending, repeats allowed) of an entry, streamed
/// about 8 MiB of rows at a time; the rest of the entry is read too, for
/// its checksum.
fn select_rows(mut rows: NpyRows, index: &[usize], dir: &Path) -> Result<Column> {
    rows.require_c_order()?;
    let mut c = Column::new(dir, rows.key(), rows.descr(), rows.row_shape())?;
    let (w, total) = (rows.row_bytes(), rows.rows() as usize);
    let block = ((8 << 20) / w.max(1)).max(1);
    let spool = |e: std::io::Error| Error::io(dir, "cannot write a temporary file in", e);
    let (mut buf, mut at) = (Vec::new(), 0usize);
    for group in index.chunk_by(|a, b| b / block == a / block) {
        let (start, end) = (
            group[0] / block * block,
            ((group[0] / block + 1) * block).min(total),
        );
        while at < start {
            buf.clear();
            let skip = (start - at).min(block);
            rows.read_rows(skip, &mut buf)?;
            at += skip;
        }
        buf.clear();
        rows.read_rows(end - at, &mut buf)?;
        for &i in group {
            c.push_rows(&buf[(i - at) * w..(i - at + 1) * w], 1)
                .map_err(spool)?;
        }
        at = end;
    }
    rows.read_rest()?;
    Ok(c)
}
