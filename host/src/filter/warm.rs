//! Warm-up at open: ONNX Runtime plans its memory and a plugin starts its
//! lazy sessions on the first run at a batch size, so each graph and the
//! surrogate run once at the sizes a control step uses before the planner's
//! first call.

use oodtool_sdk::{SurrogateInstance, Transitions};

use super::Warning;
use crate::world_model::bundle::ObsData;
use crate::world_model::manifest::Dtype;
use crate::world_model::Bundle;

/// Batch sizes from `max_rows` down to one.
fn sizes(max_rows: usize) -> Vec<usize> {
    let mut s = vec![max_rows.max(1), max_rows / 4 + 1, 2, 1];
    s.dedup();
    s.retain(|&n| n <= max_rows.max(1));
    s
}

pub(crate) fn warm_up(
    bundle: &mut Bundle,
    surrogate: &mut SurrogateInstance,
    max_rows: usize,
) -> Vec<Warning> {
    let mut notes = Vec::new();
    let (dz, du) = (bundle.dz(), bundle.du());
    let c = &bundle.manifest.control;
    let mid: Vec<f32> = c
        .low
        .iter()
        .zip(&c.high)
        .map(|(l, h)| 0.5 * (l + h))
        .collect();
    for n in sizes(max_rows) {
        let z = vec![0.0f32; n * dz];
        let u: Vec<f32> = mid.iter().copied().cycle().take(n * du).collect();
        for _ in 0..2 {
            match bundle.predict(n, &z, &u) {
                Ok(z_pred) => {
                    let t = Transitions::new(n, dz, du, &z, &u, &z_pred).expect("sizes agree");
                    let mut out = vec![0.0f32; n];
                    if let Err(e) = surrogate.score(&t, &mut out) {
                        notes.push(Warning::WarmUp(format!("the surrogate at {n} rows: {e}")));
                        return notes;
                    }
                }
                Err(e) => {
                    notes.push(Warning::WarmUp(format!("the dynamics at {n} rows: {e}")));
                    return notes;
                }
            }
        }
    }
    if let Err(e) = warm_encoder(bundle) {
        notes.push(Warning::WarmUp(format!("the encoder: {e}")));
    }
    notes
}

/// One all-zero observation through the encoder, as the observer sends it.
fn warm_encoder(bundle: &mut Bundle) -> crate::Result<()> {
    let (dz, du) = (bundle.dz(), bundle.du());
    let mut f32s = Vec::new();
    let mut u8s = Vec::new();
    for o in &bundle.manifest.observations {
        let size: usize = o.shape.iter().product();
        match o.dtype {
            Dtype::Float32 => f32s.push(vec![0.0f32; size]),
            Dtype::Uint8 => u8s.push(vec![0u8; size]),
        }
    }
    let (mut fi, mut ui) = (f32s.iter(), u8s.iter());
    let obs: Vec<ObsData<'_>> = bundle
        .manifest
        .observations
        .iter()
        .map(|o| match o.dtype {
            Dtype::Float32 => ObsData::F32(fi.next().expect("one per observation")),
            Dtype::Uint8 => ObsData::U8(ui.next().expect("one per observation")),
        })
        .collect();
    let (z0, u0) = (vec![0.0f32; dz], vec![0.0f32; du]);
    let previous = bundle.is_recurrent().then_some((&z0[..], &u0[..]));
    bundle.encode(1, &obs, previous).map(|_| ())
}
