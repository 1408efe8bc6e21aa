//! The steps of an observation file, read a chunk at a time: the controls,
//! the episode ids, every observation the bundle takes and the per-step
//! arrays that pass through. Each entry is checked against the bundle from
//! its header before any data is read.

use std::collections::HashSet;
use std::path::Path;

use super::super::manifest::Dtype;
use super::super::Bundle;
use crate::npz::{self, Npz};
use crate::npz_stream::{type_code, NpyRows};
use crate::{Error, Result};

/// About this much of the file is in memory per chunk (two chunks are in
/// flight: one read while the other is encoded).
const CHUNK_BYTES: usize = 8 << 20;
/// At most this many steps per chunk, whatever their size.
const CHUNK_STEPS: usize = 8 * super::BATCH;
/// A recurrent encoder batches step t of the episodes in one chunk, so its
/// chunks are larger: more episodes side by side, fewer, fuller batches.
const RECURRENT_CHUNK_BYTES: usize = 64 << 20;
const RECURRENT_CHUNK_STEPS: usize = 1 << 20;
/// Caps the steps per chunk (for less memory with very large observations;
/// the tests use it to put chunk boundaries inside episodes).
pub const CHUNK_STEPS_VAR: &str = "OODTOOL_ENCODE_CHUNK_STEPS";

/// One observation's rows for an encoder call.
pub(crate) enum Gathered {
    F32(Vec<f32>),
    U8(Vec<u8>),
}

/// Consecutive steps `first..first + len` of the file.
pub(super) struct Steps {
    pub first: usize,
    pub len: usize,
    pub u: Vec<f32>,
    pub episode: Vec<i64>,
    pub obs: Vec<Gathered>,
    /// Raw rows of each passed-through array.
    pub pass: Vec<Vec<u8>>,
}

/// A per-step array that goes through to the latent file unchanged.
pub(super) struct PassKey {
    pub key: String,
    pub descr: String,
    pub row_shape: Vec<u64>,
}

/// The file's entries, opened and checked, read in step order.
pub(super) struct StepReader {
    recurrent: bool,
    cap: Option<usize>,
    pub steps: usize,
    pub episodes: usize,
    pub transitions: usize,
    u: NpyRows,
    episode: NpyRows,
    obs: Vec<(NpyRows, Dtype)>,
    pass: Vec<NpyRows>,
    pub pass_keys: Vec<PassKey>,
    /// Keys of the file that are neither read nor metadata.
    pub unused: Vec<String>,
    next: usize,
    scratch: Vec<u8>,
}

/// An entry to stream: present, with contiguous rows. Its size is checked
/// against the entry's bytes, not against memory, since it is never held
/// whole.
fn open(npz: &Npz, key: &str) -> Result<NpyRows> {
    npz.present(key)?;
    let rows = NpyRows::open(npz.path(), key)?;
    rows.require_c_order()?;
    Ok(rows)
}

/// Walks the episode ids once, without keeping them: steps of one episode
/// must be consecutive. Returns (episodes, transitions).
fn scan_episodes(path: &Path, n: usize) -> Result<(usize, usize)> {
    let mut ids = NpyRows::open(path, "episode")?;
    let (mut scratch, mut chunk) = (Vec::new(), Vec::new());
    let mut seen = HashSet::new();
    let (mut transitions, mut last) = (0usize, None);
    let mut row = 0usize;
    while row < n {
        let count = (n - row).min(1 << 16);
        ids.read_i64(count, &mut scratch, &mut chunk)?;
        for (k, &id) in chunk.iter().enumerate() {
            if last == Some(id) {
                transitions += 1;
            } else if !seen.insert(id) {
                return Err(Error::input(
                    path,
                    format!("steps of one episode must be consecutive: episode {id} appears again at row {}", row + k),
                ));
            }
            last = Some(id);
        }
        row += count;
    }
    Ok((seen.len(), transitions))
}

impl StepReader {
    /// Opens the observation file for `bundle`; with `passthrough`, the
    /// per-step arrays that are not the bundle's go along too.
    pub fn open(npz: &Npz, bundle: &Bundle, passthrough: bool) -> Result<StepReader> {
        let path = npz.path().to_owned();
        let du = bundle.du();
        let u = open(npz, "u")?;
        if !u.is_float() {
            return Err(Error::input(
                &path,
                "key `u`: expected float32 or float64 values",
            ));
        }
        let cols = match u.shape() {
            [_] => 1,
            [_, d] => *d,
            s => {
                return Err(Error::input(
                    &path,
                    format!(
                        "key `u`: expected a 2-D array [N, D], found {}-D {s:?}",
                        s.len()
                    ),
                ))
            }
        };
        let n = u.rows() as usize;
        if n == 0 {
            return Err(Error::input(&path, "holds no steps (`u` is empty)"));
        }
        if cols != du as u64 {
            return Err(Error::input(
                &path,
                format!("`u` has {cols} columns, the bundle's control has {du}"),
            ));
        }
        let episode = open(npz, "episode")?;
        if !episode.is_int() || episode.shape().len() != 1 {
            return Err(Error::input(
                &path,
                "key `episode`: expected a 1-D int64 or int32 array",
            ));
        }
        if episode.rows() as usize != n {
            return Err(Error::input(
                &path,
                format!("`episode` has {} entries for {n} steps", episode.rows()),
            ));
        }
        let (episodes, transitions) = scan_episodes(&path, n)?;
        if transitions == 0 {
            return Err(Error::input(
                &path,
                "no episode has two steps, so there is no transition to encode",
            ));
        }
        let mut obs = Vec::new();
        for o in &bundle.manifest.observations {
            let rows = open(npz, &o.name)?;
            let fits = match o.dtype {
                Dtype::Float32 => type_code(rows.descr()) == "f4",
                Dtype::Uint8 => type_code(rows.descr()) == "u1",
            };
            if !fits {
                return Err(Error::input(
                    &path,
                    format!(
                        "observation `{}` has the wrong dtype: the bundle expects {:?}",
                        o.name, o.dtype
                    ),
                ));
            }
            let mut want = vec![n];
            want.extend(&o.shape);
            let shape: Vec<usize> = rows.shape().iter().map(|&d| d as usize).collect();
            if shape != want {
                return Err(Error::input(
                    &path,
                    format!("observation `{}` has shape {shape:?}, the bundle expects {want:?} (N = {n} steps)", o.name),
                ));
            }
            obs.push((rows, o.dtype.clone()));
        }
        let used: Vec<&str> = bundle
            .manifest
            .observations
            .iter()
            .map(|o| o.name.as_str())
            .chain(["u", "episode", "t"])
            .collect();
        let unused: Vec<String> = npz
            .names()
            .iter()
            .filter(|k| !used.contains(&k.as_str()))
            .cloned()
            .collect();
        let (mut pass, mut pass_keys) = (Vec::new(), Vec::new());
        if passthrough {
            for key in unused.iter().filter(|k| !npz::is_meta(k)) {
                let rows = NpyRows::open(npz.path(), key)?;
                // Only per-step arrays have a row for each transition.
                if rows.shape().is_empty() || rows.rows() as usize != n {
                    continue;
                }
                rows.require_c_order()?;
                pass_keys.push(PassKey {
                    key: key.clone(),
                    descr: rows.descr().to_owned(),
                    row_shape: rows.row_shape().to_vec(),
                });
                pass.push(rows);
            }
        }
        let cap = std::env::var(CHUNK_STEPS_VAR)
            .ok()
            .and_then(|v| v.parse::<usize>().ok())
            .filter(|&c| c > 0);
        Ok(StepReader {
            recurrent: bundle.is_recurrent(),
            cap,
            steps: n,
            episodes,
            transitions,
            u,
            episode,
            obs,
            pass,
            pass_keys,
            unused,
            next: 0,
            scratch: Vec::new(),
        })
    }

    /// Steps per chunk: about [`CHUNK_BYTES`] of them.
    pub fn chunk_steps(&self) -> usize {
        let per_step = self.u.row_bytes()
            + self.episode.row_bytes()
            + self.obs.iter().map(|(r, _)| r.row_bytes()).sum::<usize>()
            + self.pass.iter().map(NpyRows::row_bytes).sum::<usize>();
        let (bytes, most) = if self.recurrent {
            (RECURRENT_CHUNK_BYTES, RECURRENT_CHUNK_STEPS)
        } else {
            (CHUNK_BYTES, CHUNK_STEPS)
        };
        let steps = (bytes / per_step.max(1)).clamp(1, most);
        // Whole encoder batches, so that only the file's last batch is short.
        let steps = if steps >= super::BATCH {
            steps / super::BATCH * super::BATCH
        } else {
            steps
        };
        self.cap.map_or(steps, |c| steps.min(c))
    }

    /// The next chunk of steps, `None` after the last; refills `reuse` (a
    /// chunk the caller is done with) where given, so that a run of chunks
    /// allocates its buffers once.
    pub fn next_chunk(&mut self, reuse: Option<Steps>) -> Result<Option<Steps>> {
        let len = self.chunk_steps().min(self.steps - self.next);
        if len == 0 {
            return Ok(None);
        }
        let mut steps = reuse.unwrap_or_else(|| Steps {
            first: 0,
            len: 0,
            u: Vec::new(),
            episode: Vec::new(),
            obs: self
                .obs
                .iter()
                .map(|(_, d)| match d {
                    Dtype::Float32 => Gathered::F32(Vec::new()),
                    Dtype::Uint8 => Gathered::U8(Vec::new()),
                })
                .collect(),
            pass: vec![Vec::new(); self.pass.len()],
        });
        self.u.read_f32(len, &mut self.scratch, &mut steps.u)?;
        self.episode
            .read_i64(len, &mut self.scratch, &mut steps.episode)?;
        for ((rows, _), buf) in self.obs.iter_mut().zip(&mut steps.obs) {
            match buf {
                Gathered::F32(v) => rows.read_f32(len, &mut self.scratch, v)?,
                Gathered::U8(v) => {
                    v.clear();
                    rows.read_rows(len, v)?;
                }
            }
        }
        for (rows, buf) in self.pass.iter_mut().zip(&mut steps.pass) {
            buf.clear();
            rows.read_rows(len, buf)?;
        }
        steps.first = self.next;
        steps.len = len;
        self.next += len;
        Ok(Some(steps))
    }
}
