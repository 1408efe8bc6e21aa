//! Saved state: the standardization and every member's weights, as
//! little-endian numbers after a magic tag.

use oodtool_sdk::PluginError;

use crate::mlp::{Layer, Mlp};
use crate::Fitted;

const MAGIC: &[u8; 8] = b"OODENS01";

fn put_vec(out: &mut Vec<u8>, v: &[f32]) {
    out.extend_from_slice(&(v.len() as u64).to_le_bytes());
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

pub fn encode(f: &Fitted) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    for v in [f.din, f.dz, f.members.len()] {
        out.extend_from_slice(&(v as u64).to_le_bytes());
    }
    for v in [&f.x_mean, &f.x_std, &f.y_mean, &f.y_std] {
        put_vec(&mut out, v);
    }
    for m in &f.members {
        out.extend_from_slice(&(m.layers.len() as u64).to_le_bytes());
        for l in &m.layers {
            out.extend_from_slice(&(l.n_in as u64).to_le_bytes());
            out.extend_from_slice(&(l.n_out as u64).to_le_bytes());
            put_vec(&mut out, &l.w);
            put_vec(&mut out, &l.b);
        }
    }
    out
}

struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn u64(&mut self) -> Result<usize, PluginError> {
        let (head, rest) = self.0.split_at_checked(8).ok_or_else(truncated)?;
        self.0 = rest;
        Ok(u64::from_le_bytes(head.try_into().expect("8 bytes")) as usize)
    }
    fn vec(&mut self) -> Result<Vec<f32>, PluginError> {
        let n = self.u64()?;
        let bytes = n.checked_mul(4).ok_or_else(truncated)?;
        let (head, rest) = self.0.split_at_checked(bytes).ok_or_else(truncated)?;
        self.0 = rest;
        Ok(head
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect())
    }
}

fn truncated() -> PluginError {
    PluginError::state("ensemble state is truncated")
}

pub fn decode(bytes: &[u8]) -> Result<Fitted, PluginError> {
    let body = bytes
        .strip_prefix(MAGIC.as_slice())
        .ok_or_else(|| PluginError::state("not an ensemble state (bad magic)"))?;
    let mut r = Reader(body);
    let (din, dz, m) = (r.u64()?, r.u64()?, r.u64()?);
    let (x_mean, x_std, y_mean, y_std) = (r.vec()?, r.vec()?, r.vec()?, r.vec()?);
    let mut members = Vec::with_capacity(m.min(1024));
    for _ in 0..m {
        let n_layers = r.u64()?;
        let mut layers = Vec::with_capacity(n_layers.min(64));
        for _ in 0..n_layers {
            let (n_in, n_out) = (r.u64()?, r.u64()?);
            let (w, b) = (r.vec()?, r.vec()?);
            if w.len() != n_in * n_out || b.len() != n_out {
                return Err(PluginError::state(
                    "ensemble state has a layer of inconsistent size",
                ));
            }
            layers.push(Layer { n_in, n_out, w, b });
        }
        members.push(Mlp { layers });
    }
    if !r.0.is_empty() || x_mean.len() != din || y_mean.len() != dz {
        return Err(PluginError::state(
            "ensemble state has trailing or inconsistent data",
        ));
    }
    Ok(Fitted {
        din,
        dz,
        x_mean,
        x_std,
        y_mean,
        y_std,
        members,
        scratch: Default::default(),
    })
}
