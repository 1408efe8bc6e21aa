//! Saved state: the standardization and every member's weights, as
//! little-endian numbers after a magic tag.

use oodtool_mlp::bytes::{Reader, Writer};
use oodtool_mlp::Columns;
use oodtool_sdk::PluginError;

use crate::Fitted;

/// The state before the novelty amount was kept (read, never written).
const MAGIC_1: &[u8; 8] = b"OODENS01";
const MAGIC: &[u8; 8] = b"OODENS02";

pub fn encode(f: &Fitted) -> Vec<u8> {
    let mut w = Writer(MAGIC.to_vec());
    for v in [f.din, f.dz, f.members.len()] {
        w.u64(v);
    }
    for v in [&f.x_cols.mean, &f.x_cols.std, &f.y_cols.mean, &f.y_cols.std] {
        w.vec(v);
    }
    w.vec(&[f.novelty]);
    for m in &f.members {
        w.mlp(m);
    }
    w.0
}

pub fn decode(bytes: &[u8]) -> Result<Fitted, PluginError> {
    let (body, with_novelty) = oodtool_mlp::bytes::versioned(bytes, MAGIC, MAGIC_1)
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
    let novelty = r.novelty(with_novelty).map_err(bad)?;
    let members = (0..m)
        .map(|_| r.mlp())
        .collect::<Result<Vec<_>, _>>()
        .map_err(bad)?;
    let [x_mean, x_std, y_mean, y_std]: [Vec<f32>; 4] = stats.try_into().expect("four vectors");
    let x_cols = Columns {
        mean: x_mean,
        std: x_std,
    };
    let y_cols = Columns {
        mean: y_mean,
        std: y_std,
    };
    // Every size the scorer will index by must agree, so that a state that
    // loads can be scored (each member maps din inputs to a mean and a
    // log-variance of dz each).
    let consistent = x_cols.check(din)
        && y_cols.check(dz)
        && !members.is_empty()
        && members
            .iter()
            .all(|mlp| mlp.layers[0].n_in == din && Some(mlp.n_out()) == dz.checked_mul(2));
    if !r.finished() || !consistent {
        return Err(bad("trailing or inconsistent data"));
    }
    Ok(Fitted::new(din, dz, [x_cols, y_cols], novelty, members))
}
