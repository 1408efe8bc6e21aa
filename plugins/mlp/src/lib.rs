//! The small MLPs of oodtool's trained surrogates (ensemble, flow
//! matching): weights initialised from a seeded RNG, trained by
//! backpropagation written out over sgemm with AdamW (`trainer`), and scored
//! with a plain forward pass.

pub mod bytes;
pub mod columns;
pub mod gemm;
mod mlp;
pub mod parallel;
mod trainer;
pub mod vexp;

pub use columns::{novelty_amount, Categorical, Columns};
pub use mlp::{affine, floored, forward_layers, Layer, Mlp};
pub use trainer::Trainer;

/// The threads a `threads` setting of 0 (one per core) or more stands for.
pub fn threads(setting: usize) -> usize {
    match setting {
        0 => std::thread::available_parallelism().map_or(1, |t| t.get()),
        t => t,
    }
}

/// Early stopping on a held-out loss.
#[derive(Debug, Clone)]
pub struct EarlyStopping {
    best: f64,
    stale: usize,
    patience: usize,
}

impl EarlyStopping {
    pub fn new(patience: usize) -> Self {
        EarlyStopping {
            best: f64::INFINITY,
            stale: 0,
            patience,
        }
    }

    /// Records an epoch's held-out loss: `Ok(true)` when it is the best so
    /// far (keep these weights), `Err` with a message when it is not finite.
    pub fn observe(&mut self, loss: f64, epoch: usize) -> Result<bool, String> {
        if !loss.is_finite() {
            return Err(format!(
                "held-out loss is {loss} at epoch {epoch}: lower learning_rate"
            ));
        }
        if loss < self.best {
            self.best = loss;
            self.stale = 0;
            Ok(true)
        } else {
            self.stale += 1;
            Ok(false)
        }
    }

    pub fn should_stop(&self) -> bool {
        self.stale >= self.patience
    }
}

/// The largest value each shared training count may take: beyond these a
/// network or a run is not a mistake to try but a way to exhaust the
/// machine, and products of them stay far from overflow.
pub const CAPS: &[(&str, usize)] = &[
    ("width", 1 << 16),
    ("depth", 256),
    ("epochs", 1_000_000),
    ("batch", 1 << 24),
    ("steps", 100_000),
    ("probes", 1 << 16),
    ("members", 1024),
];

/// Checks the training settings the trained surrogates share: every count
/// at least 1 and at most its cap in [`CAPS`], a positive finite learning
/// rate, a held-out fraction in [0, 0.5). The error names the key and the
/// problem.
pub fn check_training(
    counts: &[(&'static str, usize)],
    learning_rate: f64,
    holdout: f64,
) -> Result<(), (&'static str, String)> {
    if let Some((key, _)) = counts.iter().find(|(_, v)| *v == 0) {
        return Err((key, "must be at least 1".into()));
    }
    for (key, v) in counts {
        if let Some((_, cap)) = CAPS.iter().find(|(k, _)| k == key) {
            if v > cap {
                return Err((key, format!("{v} is more than the cap of {cap}")));
            }
        }
    }
    if !(learning_rate > 0.0 && learning_rate.is_finite()) {
        return Err(("learning_rate", "must be a positive number".into()));
    }
    if !(0.0..0.5).contains(&holdout) {
        return Err(("holdout", "must lie in [0, 0.5)".into()));
    }
    Ok(())
}

/// Checks that `copies` networks of layer sizes `sizes` fit in memory in
/// f32, with room for training (weights, gradients and two Adam moments:
/// four copies each). Called once the data's width is known.
pub fn check_network(sizes: &[usize], copies: usize) -> Result<(), String> {
    use oodtool_sdk::limits;
    let what = format!("a network of layer sizes {sizes:?} (x {copies})");
    let mut params = 0usize;
    for s in sizes.windows(2) {
        let layer = limits::product(&what, &[s[0] + 1, s[1]])?;
        params = params
            .checked_add(layer)
            .ok_or_else(|| format!("{what}: the parameter count overflows"))?;
    }
    let total = limits::product(&what, &[params, copies, 4])?;
    limits::allocation(&what, total, 4).map(|_| ())
}
