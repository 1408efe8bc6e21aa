//! The proxy score as one ONNX graph, run on ONNX Runtime (its MLAS kernels
//! were the fastest CPU path measured for this network; see the README).
//!
//! The first layer sees [y, s, c]: its (z, u) part c . W_c + b does not
//! change along the path, so the graph computes it once, and each Euler step
//! adds the constant s_l w_s instead of concatenating s. The step size h is
//! folded into the output layer, so a step is y += field_h(y, s_l, c).

use oodtool_mlp::Mlp;
use oodtool_onnx::{Dim, Graph, Value};
use oodtool_sdk::PluginError;
use ort::session::Session;
use ort::value::TensorRef;

pub const Y: &str = "y";
pub const C: &str = "c";
pub const SCORE: &str = "score";

/// Serialized graph: y [B, dz] and c [B, dc], standardized, to 0.5 ||y_L||^2.
pub fn proxy_model(field: &Mlp, dz: usize, dc: usize, steps: usize) -> Vec<u8> {
    let h = 1.0 / steps as f32;
    let mut g = Graph::new("fm_proxy");
    let y0 = g.input(Y, &[Dim::Named("B"), Dim::Fixed(dz)]);
    let c = g.input(C, &[Dim::Named("B"), Dim::Fixed(dc)]);
    let first = &field.layers[0];
    let width = first.n_out;
    debug_assert_eq!(first.n_in, dz + 1 + dc);
    let rows = |from: usize, to: usize| first.w[from * width..to * width].to_vec();
    let w_y = g.constant("w_y", &[dz, width], &rows(0, dz));
    let w_s = &first.w[dz * width..(dz + 1) * width];
    let c_part = g.dense(&c, &rows(dz + 1, dz + 1 + dc), &first.b, dc, width);
    let hidden: Vec<(Value, Value)> = field.layers[1..]
        .iter()
        .enumerate()
        .map(|(i, l)| {
            let last = i + 2 == field.layers.len();
            let scale = if last { h } else { 1.0 };
            let w: Vec<f32> = l.w.iter().map(|v| v * scale).collect();
            let b: Vec<f32> = l.b.iter().map(|v| v * scale).collect();
            (
                g.constant("w", &[l.n_in, l.n_out], &w),
                g.constant("b", &[l.n_out], &b),
            )
        })
        .collect();
    let mut y = y0;
    for step in 0..steps {
        let s = step as f32 * h;
        let shift: Vec<f32> = w_s.iter().map(|w| s * w).collect();
        let shift = g.constant("s_w", &[width], &shift);
        let c_step = g.op("Add", &[&c_part, &shift]);
        let yw = g.op("MatMul", &[&y, &w_y]);
        let pre = g.op("Add", &[&yw, &c_step]);
        let mut x = g.silu(&pre);
        for (i, (w, b)) in hidden.iter().enumerate() {
            let xw = g.op("MatMul", &[&x, w]);
            x = g.op("Add", &[&xw, b]);
            if i + 1 < hidden.len() {
                x = g.silu(&x);
            }
        }
        y = g.op("Add", &[&y, &x]);
    }
    let sq = g.op("Mul", &[&y, &y]);
    let axes = g.constant_i64("axes", &[1]);
    let sum = g.node("ReduceSum", &[&sq, &axes], &[("keepdims", 0)], "");
    let half = g.constant("half", &[1], &[0.5]);
    let score = g.op("Mul", &[&sum, &half]);
    g.output(&score, SCORE, &[Dim::Named("B")]);
    g.finish()
}

/// Sessions over the proxy graph, one ONNX Runtime thread each; started on
/// first use so that a plugin that only fits never needs ONNX Runtime.
///
/// A batch is split by rows between the sessions, each run on its own
/// thread. One session with several intra-op threads instead hands each of
/// the graph's ~100 small operations across threads, and without spinning
/// (which a planner idling between steps cannot afford) every hand-over is
/// a wake-up: at 64 rows that took as long as the arithmetic.
pub struct ProxyRunner {
    sessions: Vec<Session>,
    dz: usize,
    dc: usize,
}

/// Fewer rows than this a session are not worth a thread.
const MIN_ROWS: usize = 16;

fn runtime_error(e: impl std::fmt::Display) -> PluginError {
    PluginError::score(format!("ONNX Runtime: {e}"))
}

impl ProxyRunner {
    pub fn new(
        field: &Mlp,
        dz: usize,
        dc: usize,
        steps: usize,
        threads: usize,
    ) -> Result<Self, PluginError> {
        let model = proxy_model(field, dz, dc, steps);
        let sessions = (0..threads.max(1))
            .map(|_| oodtool_onnx::session_from_bytes(&model, 1).map_err(runtime_error))
            .collect::<Result<_, _>>()?;
        Ok(ProxyRunner { sessions, dz, dc })
    }

    /// `y` [n, dz] and `c` [n, dc], standardized.
    pub fn run(&mut self, y: &[f32], c: &[f32], out: &mut [f32]) -> Result<(), PluginError> {
        let n = out.len();
        let parts = self.sessions.len().min(n.div_ceil(MIN_ROWS)).max(1);
        let rows = n.div_ceil(parts).max(1);
        let (dz, dc) = (self.dz, self.dc);
        let jobs = self
            .sessions
            .iter_mut()
            .zip(out.chunks_mut(rows))
            .zip(y.chunks(rows * dz).zip(c.chunks(rows * dc)));
        oodtool_mlp::parallel::run_jobs(jobs, |((s, o), (y, c))| run_one(s, y, c, dz, dc, o))
    }
}

fn run_one(
    session: &mut Session,
    y: &[f32],
    c: &[f32],
    dz: usize,
    dc: usize,
    out: &mut [f32],
) -> Result<(), PluginError> {
    let n = out.len();
    let y = TensorRef::from_array_view(([n, dz], y)).map_err(runtime_error)?;
    let c = TensorRef::from_array_view(([n, dc], c)).map_err(runtime_error)?;
    let outputs = session
        .run(ort::inputs![Y => y, C => c])
        .map_err(runtime_error)?;
    let (_, scores) = outputs[SCORE]
        .try_extract_tensor::<f32>()
        .map_err(runtime_error)?;
    out.copy_from_slice(scores);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{rngs::StdRng, Rng, SeedableRng};

    /// The Euler steps written out with the plain forward pass.
    fn reference(
        field: &Mlp,
        y: &[f32],
        c: &[f32],
        dz: usize,
        dc: usize,
        steps: usize,
    ) -> Vec<f32> {
        let n = y.len() / dz;
        let h = 1.0 / steps as f32;
        let mut y = y.to_vec();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for l in 0..steps {
            let mut input = Vec::new();
            for i in 0..n {
                input.extend_from_slice(&y[i * dz..(i + 1) * dz]);
                input.push(l as f32 * h);
                input.extend_from_slice(&c[i * dc..(i + 1) * dc]);
            }
            let v = field.forward(&input, n, &mut a, &mut b);
            for (yk, vk) in y.iter_mut().zip(v) {
                *yk += h * vk;
            }
        }
        y.chunks_exact(dz)
            .map(|r| 0.5 * r.iter().map(|v| v * v).sum::<f32>())
            .collect()
    }

    #[test]
    fn graph_and_cpu_path_match_the_plain_euler_steps() {
        let mut rng = StdRng::seed_from_u64(3);
        for (dz, du, width, depth, steps) in [(2, 1, 16, 1, 1), (8, 2, 32, 3, 10), (5, 3, 24, 2, 4)]
        {
            let dc = dz + du;
            let mut sizes = vec![dz + 1 + dc];
            sizes.extend(std::iter::repeat_n(width, depth));
            sizes.push(dz);
            let field = Mlp::init(&sizes, &mut rng);
            let n = 37;
            let y: Vec<f32> = (0..n * dz).map(|_| rng.gen_range(-2.0..2.0)).collect();
            let c: Vec<f32> = (0..n * dc).map(|_| rng.gen_range(-2.0..2.0)).collect();
            let mut got = vec![0.0; n];
            ProxyRunner::new(&field, dz, dc, steps, 1)
                .unwrap()
                .run(&y, &c, &mut got)
                .unwrap();
            let want = reference(&field, &y, &c, dz, dc, steps);
            // The CPU path of fit, its rows split between 3 threads.
            let cpu = crate::proxy_cpu::scores(&field, &y, &c, dz, steps, 3).unwrap();
            for ((g, w), p) in got.iter().zip(&want).zip(&cpu) {
                assert!(
                    (g - w).abs() <= 1e-4 * w.abs().max(1.0),
                    "{g} vs {w} (dz {dz}, L {steps})"
                );
                assert!((p - w).abs() <= 1e-4 * w.abs().max(1.0), "cpu {p} vs {w}");
            }
        }
    }
}
