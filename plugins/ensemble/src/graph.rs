//! The members' forward passes as one ONNX graph on ONNX Runtime: the first
//! layers of all members read the same input, so they are one wide MatMul;
//! the layers after it are a batched MatMul over the member axis.

use oodtool_mlp::Mlp;
use oodtool_onnx::{Dim, Graph};
use oodtool_sdk::PluginError;
use ort::session::Session;
use ort::value::TensorRef;

const X: &str = "x";
const OUT: &str = "out";

/// Serialized graph: x [B, din] to the raw outputs of every member,
/// [M, B, n_out]. The members must share one architecture.
pub fn members_model(members: &[Mlp]) -> Vec<u8> {
    let m = members.len();
    let first = &members[0].layers[0];
    let (din, width) = (first.n_in, first.n_out);
    let mut g = Graph::new("ensemble_members");
    let x = g.input(X, &[Dim::Named("B"), Dim::Fixed(din)]);
    // [din, M * width]: member k's columns are k * width .. (k + 1) * width.
    let mut w = Vec::with_capacity(din * m * width);
    for r in 0..din {
        for mem in members {
            w.extend_from_slice(&mem.layers[0].w[r * width..(r + 1) * width]);
        }
    }
    let b: Vec<f32> = members
        .iter()
        .flat_map(|mem| mem.layers[0].b.iter().copied())
        .collect();
    let h = g.dense(&x, &w, &b, din, m * width);
    let shape = g.constant_i64("shape", &[0, m as i64, width as i64]);
    let h = g.op("Reshape", &[&h, &shape]);
    let mut h = g.transpose(&h, &[1, 0, 2]);
    let n_layers = members[0].layers.len();
    for li in 1..n_layers {
        h = g.silu(&h);
        let l0 = &members[0].layers[li];
        let (n_in, n_out) = (l0.n_in, l0.n_out);
        let w: Vec<f32> = members
            .iter()
            .flat_map(|mem| mem.layers[li].w.iter().copied())
            .collect();
        let b: Vec<f32> = members
            .iter()
            .flat_map(|mem| mem.layers[li].b.iter().copied())
            .collect();
        let w = g.constant("w", &[m, n_in, n_out], &w);
        let b = g.constant("b", &[m, 1, n_out], &b);
        let hw = g.op("MatMul", &[&h, &w]);
        h = g.op("Add", &[&hw, &b]);
    }
    let n_out = members[0].n_out();
    g.output(
        &h,
        OUT,
        &[Dim::Fixed(m), Dim::Named("B"), Dim::Fixed(n_out)],
    );
    g.finish()
}

fn runtime_error(e: impl std::fmt::Display) -> PluginError {
    PluginError::score(format!("ONNX Runtime: {e}"))
}

pub struct MembersRunner {
    session: Session,
    din: usize,
}

impl MembersRunner {
    pub fn new(members: &[Mlp], threads: usize) -> Result<Self, PluginError> {
        let session = oodtool_onnx::session_from_bytes(&members_model(members), threads)
            .map_err(runtime_error)?;
        Ok(MembersRunner {
            session,
            din: members[0].layers[0].n_in,
        })
    }

    /// `x` [n, din] standardized; `out` receives [M, n, n_out].
    pub fn run(&mut self, x: &[f32], n: usize, out: &mut Vec<f32>) -> Result<(), PluginError> {
        let x = TensorRef::from_array_view(([n, self.din], x)).map_err(runtime_error)?;
        let outputs = self
            .session
            .run(ort::inputs![X => x])
            .map_err(runtime_error)?;
        let (_, values) = outputs[OUT]
            .try_extract_tensor::<f32>()
            .map_err(runtime_error)?;
        out.clear();
        out.extend_from_slice(values);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{rngs::StdRng, Rng, SeedableRng};

    #[test]
    fn graph_matches_each_members_forward_pass() {
        let mut rng = StdRng::seed_from_u64(5);
        for (m, sizes) in [
            (2, vec![3, 8, 4]),
            (5, vec![6, 16, 16, 10]),
            (3, vec![4, 5, 5, 5, 2]),
        ] {
            let members: Vec<Mlp> = (0..m).map(|_| Mlp::init(&sizes, &mut rng)).collect();
            let n = 23;
            let x: Vec<f32> = (0..n * sizes[0])
                .map(|_| rng.gen_range(-2.0..2.0))
                .collect();
            let mut got = Vec::new();
            MembersRunner::new(&members, 1)
                .unwrap()
                .run(&x, n, &mut got)
                .unwrap();
            let n_out = *sizes.last().unwrap();
            assert_eq!(got.len(), m * n * n_out);
            let (mut a, mut b) = (Vec::new(), Vec::new());
            for (k, mem) in members.iter().enumerate() {
                let want = mem.forward(&x, n, &mut a, &mut b);
                for (g, w) in got[k * n * n_out..(k + 1) * n * n_out].iter().zip(want) {
                    assert!(
                        (g - w).abs() <= 1e-5 * w.abs().max(1.0),
                        "member {k}: {g} vs {w}"
                    );
                }
            }
        }
    }
}
