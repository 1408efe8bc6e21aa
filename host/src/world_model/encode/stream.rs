//! Chunks of steps to latent transitions. A chunk's last step waits for the
//! next chunk, which holds its successor; a recurrent encoder's state is
//! carried over the same boundary.

use super::super::bundle::{Encoder, ObsData};
use super::super::{Bundle, Manifest};
use super::steps::{Gathered, Steps};
use super::BATCH;
use crate::Result;

/// Transitions ready to be written or kept.
pub(super) struct Batch {
    pub z: Vec<f32>,
    pub u: Vec<f32>,
    pub z_pred: Vec<f32>,
    pub z_next: Vec<f32>,
    pub episode: Vec<i64>,
    pub t: Vec<i64>,
    /// The observation file's row of each transition.
    pub rows: Vec<usize>,
    /// Raw rows of each passed-through array.
    pub pass: Vec<Vec<u8>>,
}

/// The last step seen, whose transition needs the next step's latent.
struct Last {
    z: Vec<f32>,
    u: Vec<f32>,
    episode: i64,
    t: i64,
    row: usize,
    pass: Vec<Vec<u8>>,
}

pub(super) struct Stream {
    dz: usize,
    du: usize,
    last: Option<Last>,
}

fn views(obs: &[Gathered], per: &[usize], rows: &[usize]) -> Vec<Gathered> {
    fn pick<T: Copy>(flat: &[T], per: usize, rows: &[usize]) -> Vec<T> {
        let mut out = Vec::with_capacity(rows.len() * per);
        for &r in rows {
            out.extend_from_slice(&flat[r * per..(r + 1) * per]);
        }
        out
    }
    obs.iter()
        .zip(per)
        .map(|(g, &per)| match g {
            Gathered::F32(v) => Gathered::F32(pick(v, per, rows)),
            Gathered::U8(v) => Gathered::U8(pick(v, per, rows)),
        })
        .collect()
}

fn as_data(obs: &[Gathered]) -> Vec<ObsData<'_>> {
    obs.iter()
        .map(|g| match g {
            Gathered::F32(v) => ObsData::F32(v),
            Gathered::U8(v) => ObsData::U8(v),
        })
        .collect()
}

impl Stream {
    pub fn new(bundle: &Bundle) -> Stream {
        Stream {
            dz: bundle.dz(),
            du: bundle.du(),
            last: None,
        }
    }

    /// Latents of a chunk's steps, in batches of [`BATCH`] consecutive steps
    /// (slices of the chunk, not copies).
    fn encode_markov(&self, encoder: &mut Encoder, steps: &Steps) -> Result<Vec<f32>> {
        let mut z = Vec::with_capacity(steps.len * self.dz);
        let per = per_step(encoder.manifest);
        for start in (0..steps.len).step_by(BATCH) {
            let end = (start + BATCH).min(steps.len);
            let obs: Vec<ObsData<'_>> = steps
                .obs
                .iter()
                .zip(&per)
                .map(|(g, &w)| match g {
                    Gathered::F32(v) => ObsData::F32(&v[start * w..end * w]),
                    Gathered::U8(v) => ObsData::U8(&v[start * w..end * w]),
                })
                .collect();
            z.extend(encoder.encode(end - start, &obs, None)?);
        }
        Ok(z)
    }

    /// Latents of a chunk's steps for a recurrent encoder: step t of every
    /// episode in the chunk goes in one batch. An episode starts from zero
    /// latent and control; one that began in an earlier chunk goes on from
    /// that chunk's last step.
    fn encode_recurrent(&self, encoder: &mut Encoder, steps: &Steps) -> Result<Vec<f32>> {
        let (dz, du) = (self.dz, self.du);
        let mut starts = vec![0usize];
        starts.extend((1..steps.len).filter(|&i| steps.episode[i] != steps.episode[i - 1]));
        let lengths: Vec<usize> = starts
            .iter()
            .enumerate()
            .map(|(k, &s)| starts.get(k + 1).copied().unwrap_or(steps.len) - s)
            .collect();
        let carried = self.last.as_ref().filter(|l| l.episode == steps.episode[0]);
        let per = per_step(encoder.manifest);
        let mut z_all = vec![0.0f32; steps.len * dz];
        for t in 0..lengths.iter().copied().max().unwrap_or(0) {
            let active: Vec<usize> = (0..starts.len())
                .filter(|&e| lengths[e] > t)
                .map(|e| starts[e] + t)
                .collect();
            for chunk in active.chunks(BATCH) {
                let mut z_prev = vec![0.0f32; chunk.len() * dz];
                let mut u_prev = vec![0.0f32; chunk.len() * du];
                for (k, &r) in chunk.iter().enumerate() {
                    let (zp, up) = if t > 0 {
                        (&z_all[(r - 1) * dz..r * dz], &steps.u[(r - 1) * du..r * du])
                    } else if let Some(l) = carried.filter(|_| r == 0) {
                        (&l.z[..], &l.u[..])
                    } else {
                        continue;
                    };
                    z_prev[k * dz..(k + 1) * dz].copy_from_slice(zp);
                    u_prev[k * du..(k + 1) * du].copy_from_slice(up);
                }
                let obs = views(&steps.obs, &per, chunk);
                let z = encoder.encode(chunk.len(), &as_data(&obs), Some((&z_prev, &u_prev)))?;
                for (k, &r) in chunk.iter().enumerate() {
                    z_all[r * dz..(r + 1) * dz].copy_from_slice(&z[k * dz..(k + 1) * dz]);
                }
            }
        }
        Ok(z_all)
    }

    /// The transitions that end in this chunk; `z_pred` is left empty, for
    /// the dynamics to fill on their own thread.
    pub fn push(&mut self, encoder: &mut Encoder, steps: &Steps) -> Result<Batch> {
        let (dz, du) = (self.dz, self.du);
        let z = if encoder.manifest.is_recurrent() {
            self.encode_recurrent(encoder, steps)?
        } else {
            self.encode_markov(encoder, steps)?
        };
        let mut b = Batch {
            z: Vec::new(),
            u: Vec::new(),
            z_pred: Vec::new(),
            z_next: Vec::new(),
            episode: Vec::new(),
            t: Vec::new(),
            rows: Vec::new(),
            pass: vec![Vec::new(); steps.pass.len()],
        };
        let row_bytes: Vec<usize> = steps
            .pass
            .iter()
            .map(|p| p.len() / steps.len.max(1))
            .collect();
        // The last step of the chunk before, when this chunk goes on with its
        // episode: its transition ends at this chunk's first step.
        let carried = self.last.as_ref().filter(|l| l.episode == steps.episode[0]);
        if let Some(l) = carried {
            b.z.extend(&l.z);
            b.u.extend(&l.u);
            b.z_next.extend(&z[..dz]);
            b.episode.push(l.episode);
            b.t.push(l.t);
            b.rows.push(l.row);
            for (out, p) in b.pass.iter_mut().zip(&l.pass) {
                out.extend(p);
            }
        }
        // The position of each step in its episode.
        let mut t = Vec::with_capacity(steps.len);
        for i in 0..steps.len {
            let prev = match i {
                0 => carried.map(|l| l.t),
                _ if steps.episode[i] == steps.episode[i - 1] => Some(t[i - 1]),
                _ => None,
            };
            t.push(prev.map_or(0, |p| p + 1));
        }
        for i in 0..steps.len - 1 {
            if steps.episode[i + 1] != steps.episode[i] {
                continue;
            }
            b.z.extend(&z[i * dz..(i + 1) * dz]);
            b.u.extend(&steps.u[i * du..(i + 1) * du]);
            b.z_next.extend(&z[(i + 1) * dz..(i + 2) * dz]);
            b.episode.push(steps.episode[i]);
            b.t.push(t[i]);
            b.rows.push(steps.first + i);
            for ((out, p), &w) in b.pass.iter_mut().zip(&steps.pass).zip(&row_bytes) {
                out.extend(&p[i * w..(i + 1) * w]);
            }
        }
        let end = steps.len - 1;
        self.last = Some(Last {
            z: z[end * dz..].to_vec(),
            u: steps.u[end * du..].to_vec(),
            episode: steps.episode[end],
            t: t[end],
            row: steps.first + end,
            pass: steps
                .pass
                .iter()
                .zip(&row_bytes)
                .map(|(p, &w)| p[end * w..].to_vec())
                .collect(),
        });
        Ok(b)
    }
}

/// Values per step of each observation.
fn per_step(manifest: &Manifest) -> Vec<usize> {
    manifest
        .observations
        .iter()
        .map(|o| o.shape.iter().product())
        .collect()
}
