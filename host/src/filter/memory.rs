//! A filter built from arrays in memory, with no files: fit the surrogate
//! on training transitions and calibrate it on a disjoint set, for training
//! loops and tests.

use ndarray::ArrayView2;
use oodtool_sdk::{NoProgress, PluginLibrary, Transitions};

use super::{apply_threads, Filter, FilterOptions};
use crate::calibration::{Alpha, Calibration};
use crate::progress::NoReport;
use crate::scoring::score_all;
use crate::world_model::Bundle;
use crate::{Error, Result};

/// What [`Filter::fit`] needs besides the bundle and the plugin.
#[derive(Debug, Clone, Copy)]
pub struct FitSpec<'a> {
    /// The plugin's config, a JSON object (`{}` for its defaults).
    pub config: &'a str,
    pub seed: u64,
    /// Latent transitions of the bundle's training split.
    pub train: Transitions<'a>,
    /// A split disjoint from `train` (whole episodes), for the threshold.
    pub calibration: Transitions<'a>,
    pub alphas: &'a [Alpha],
}

/// Borrows three row-major ndarray views as transitions; views in another
/// layout are refused (call `.as_standard_layout()` first).
pub fn transitions<'a>(
    z: ArrayView2<'a, f32>,
    u: ArrayView2<'a, f32>,
    z_pred: ArrayView2<'a, f32>,
) -> Result<Transitions<'a>> {
    let slice = |a: ArrayView2<'a, f32>, name: &str| {
        a.to_slice().ok_or_else(|| {
            Error::Usage(format!(
                "`{name}` is not in row-major standard layout; pass `.as_standard_layout()`"
            ))
        })
    };
    let (n, dz) = z.dim();
    let du = u.ncols();
    Transitions::new(
        n,
        dz,
        du,
        slice(z, "z")?,
        slice(u, "u")?,
        slice(z_pred, "z_pred")?,
    )
    .map_err(|e| Error::Usage(e.message))
}

fn require(t: &Transitions<'_>, dz: usize, du: usize, what: &str) -> Result<()> {
    if t.is_empty() {
        return Err(Error::Usage(format!("the {what} set holds no transitions")));
    }
    if (t.dz(), t.du()) != (dz, du) {
        return Err(Error::Usage(format!(
            "the {what} set has Dz = {}, Du = {}; the bundle has Dz = {dz}, Du = {du}",
            t.dz(),
            t.du()
        )));
    }
    for (key, v) in [("z", t.z()), ("u", t.u()), ("z_pred", t.z_pred())] {
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(Error::Usage(format!(
                "the {what} set's `{key}` holds a non-finite value at flat index {i}"
            )));
        }
    }
    Ok(())
}

/// Rows checked against the dynamics per set: enough to catch a `z_pred`
/// of another model or of the wrong column, cheap beside the fit.
const DYNAMICS_SAMPLE: usize = 64;

/// Largest |z_pred - F(z, u)| / (1 + |F(z, u)|) accepted: latents encoded
/// by the same graphs elsewhere (JAX, PyTorch, another ONNX Runtime build)
/// differ by float rounding, far below this.
const DYNAMICS_TOLERANCE: f32 = 1e-3;

/// Refuses a set whose `z_pred` is not what the bundle's dynamics predict
/// from its `(z, u)`, on rows spread evenly over the set: the surrogate
/// would learn successors the filter never scores.
fn check_dynamics(bundle: &mut Bundle, t: &Transitions<'_>, what: &str) -> Result<()> {
    let n = t.len();
    let m = n.min(DYNAMICS_SAMPLE);
    let idx: Vec<usize> = (0..m).map(|j| j * n / m).collect();
    let z: Vec<f32> = idx
        .iter()
        .flat_map(|&i| t.z_row(i).iter().copied())
        .collect();
    let u: Vec<f32> = idx
        .iter()
        .flat_map(|&i| t.u_row(i).iter().copied())
        .collect();
    let predicted = bundle.predict(m, &z, &u)?;
    let dz = t.dz();
    let bad: Vec<usize> = idx
        .iter()
        .zip(predicted.chunks_exact(dz))
        .filter(|(&i, f)| {
            t.z_pred_row(i)
                .iter()
                .zip(f.iter())
                .any(|(a, b)| (a - b).abs() > DYNAMICS_TOLERANCE * (1.0 + b.abs()))
        })
        .map(|(&i, _)| i)
        .collect();
    if bad.is_empty() {
        return Ok(());
    }
    let shown: Vec<String> = bad.iter().take(5).map(usize::to_string).collect();
    Err(Error::Usage(format!(
        "the {what} set's `z_pred` is not the bundle's dynamics F(z, u) at {} of the {m} rows checked (rows {}{}): \
         it must be the bundle's one-step prediction from each row's z and u, as `oodtool encode` writes it",
        bad.len(),
        shown.join(", "),
        if bad.len() > 5 { ", ..." } else { "" }
    )))
}

impl Filter {
    /// Fits the plugin's surrogate on `spec.train`, calibrates it on
    /// `spec.calibration` at `spec.alphas`, and binds it to `bundle`.
    pub fn fit(
        mut bundle: Bundle,
        library: &PluginLibrary,
        spec: FitSpec<'_>,
        options: &FilterOptions,
    ) -> Result<Filter> {
        options.threads.check()?;
        let name = library.info().name.clone();
        let (dz, du) = (bundle.dz(), bundle.du());
        require(&spec.train, dz, du, "training")?;
        require(&spec.calibration, dz, du, "calibration")?;
        check_dynamics(&mut bundle, &spec.train, "training")?;
        check_dynamics(&mut bundle, &spec.calibration, "calibration")?;
        let shared = crate::rowhash::shared_rows(
            &crate::rowhash::fingerprints(&spec.train),
            &spec.calibration,
        );
        if !shared.is_empty() {
            return Err(crate::rowhash::shared_error(
                None,
                &shared,
                spec.calibration.len(),
            ));
        }
        let mut config: serde_json::Value = if spec.config.trim().is_empty() {
            serde_json::json!({})
        } else {
            serde_json::from_str(spec.config)
                .map_err(|e| Error::Usage(format!("the plugin config is not JSON: {e}")))?
        };
        apply_threads(&mut config, library, options.threads.surrogate);
        let layout = bundle.layout()?;
        let mut instance = library
            .create_with_layout(&config.to_string(), &layout)
            .map_err(|e| Error::plugin(&name, e))?;
        instance
            .fit(&spec.train, spec.seed, &mut NoProgress)
            .map_err(|e| Error::plugin(&name, e))?;
        let n = spec.calibration.len();
        let scored = score_all(&mut instance, &spec.calibration, &vec![false; n], &NoReport);
        if scored.failed_count() > 0 {
            return Err(Error::Internal(format!(
                "plugin `{name}` could not score {} of {n} calibration transitions ({}); refusing to calibrate on them",
                scored.failed_count(),
                scored.first_error.unwrap_or_default()
            )));
        }
        let calibration = Calibration::new(&scored.scores)?;
        Self::assemble(
            bundle,
            instance,
            library,
            (dz, du),
            calibration,
            spec.alphas,
            Vec::new(),
            options,
        )
    }
}

#[cfg(test)]
mod tests {
    use ndarray::Array2;

    #[test]
    fn ndarray_views_become_transitions_only_in_row_major_layout() {
        let z = Array2::from_shape_fn((3, 2), |(i, j)| (i * 2 + j) as f32);
        let u = Array2::from_elem((3, 1), 0.5f32);
        let t = super::transitions(z.view(), u.view(), z.view()).unwrap();
        assert_eq!((t.len(), t.dz(), t.du()), (3, 2, 1));
        assert_eq!(t.z_row(2), &[4.0, 5.0]);
        let zt = z.t().as_standard_layout().into_owned();
        let e = super::transitions(zt.t(), u.view(), z.view()).unwrap_err();
        assert!(e.to_string().contains("as_standard_layout"), "{e}");
        assert!(super::transitions(z.view(), u.slice(ndarray::s![..2, ..]), z.view()).is_err());
    }
}
