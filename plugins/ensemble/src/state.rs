//! Saved state: the standardization and every member's weights, as
//! little-endian numbers after a magic tag.

use oodtool_mlp::bytes::{Reader, Writer};
use oodtool_sdk::PluginError;

use crate::Fitted;

const MAGIC: &[u8; 8] = b"OODENS01";

pub fn encode(f: &Fitted) -> Vec<u8> {
    let mut w = Writer(MAGIC.to_vec());
    for v in [f.din, f.dz, f.members.len()] {
        w.u64(v);
    }
    for v in [&f.x_mean, &f.x_std, &f.y_mean, &f.y_std] {
        w.vec(v);
    }
    for m in &f.members {
        w.mlp(m);
    }
    w.0
}

pub fn decode(bytes: &[u8]) -> Result<Fitted, PluginError> {
    let body = bytes
        .strip_prefix(MAGIC.as_slice())
        .ok_or_else(|| PluginError::state("not an ensemble state (bad magic)"))?;
    let bad = |e: &str| PluginError::state(format!("ensemble state: {e}"));
    let mut r = Reader(body);
    let (din, dz, m) = (
        r.u64().map_err(bad)?,
        r.u64().map_err(bad)?,
        r.u64().map_err(bad)?,
    );
    let mut stats = Vec::new();
    for _ in 0..4 {
        stats.push(r.vec().map_err(bad)?);
    }
    let members = (0..m)
        .map(|_| r.mlp())
        .collect::<Result<Vec<_>, _>>()
        .map_err(bad)?;
    let stats: [Vec<f32>; 4] = stats.try_into().expect("four vectors");
    // Every size the scorer will index by must agree, so that a state that
    // loads can be scored (each member maps din inputs to a mean and a
    // log-variance of dz each).
    let consistent = stats[0].len() == din
        && stats[1].len() == din
        && stats[2].len() == dz
        && stats[3].len() == dz
        && !members.is_empty()
        && members
            .iter()
            .all(|mlp| mlp.layers[0].n_in == din && Some(mlp.n_out()) == dz.checked_mul(2));
    if !r.finished() || !consistent {
        return Err(bad("trailing or inconsistent data"));
    }
    Ok(Fitted::new(din, dz, stats, members))
}
