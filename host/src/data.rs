//! Latent-transition sets: `z` [N, Dz], `u` [N, Du], `z_pred` [N, Dz], with
//! optional `episode`, `t`, `label` and `sample` (which draw of
//! `encode --samples` a row is), and the `meta.bundle_sha256` entry that
//! `encode` records (see [`crate::npz`]).

use std::path::{Path, PathBuf};

use oodtool_sdk::Transitions;

use crate::npz::Npz;
use crate::{Error, Result};

#[derive(Debug, Clone)]
pub struct TransitionSet {
    pub path: PathBuf,
    pub n: usize,
    pub dz: usize,
    pub du: usize,
    pub z: Vec<f32>,
    pub u: Vec<f32>,
    pub z_pred: Vec<f32>,
    pub episode: Option<Vec<i64>>,
    pub label: Option<Vec<i64>>,
    /// Rows that are sampled successors of the same transitions.
    pub sample: Option<Vec<i64>>,
    /// The bundle that encoded the set, where the file records it.
    pub bundle_sha256: Option<String>,
    /// The latent's layout, where the file records it (`encode` does).
    pub layout: Option<oodtool_sdk::LatentLayout>,
}

impl TransitionSet {
    /// Reads and checks the shapes; values are checked by the caller, since
    /// fitting refuses non-finite rows and scoring flags them.
    pub fn load(path: &Path) -> Result<TransitionSet> {
        let mut npz = Npz::open(path)?;
        let z = npz.matrix_f32("z")?;
        let u = npz.matrix_f32("u")?;
        let z_pred = npz.matrix_f32("z_pred")?;
        let (n, dz) = z.dim();
        let du = u.ncols();
        if z_pred.dim() != (n, dz) {
            return Err(Error::input(
                path,
                format!(
                    "`z_pred` has shape {:?} but `z` has {:?}: they must agree",
                    z_pred.shape(),
                    z.shape()
                ),
            ));
        }
        if u.nrows() != n {
            return Err(Error::input(
                path,
                format!("`u` has {} rows but `z` has {n}", u.nrows()),
            ));
        }
        if n == 0 || dz == 0 {
            return Err(Error::input(
                path,
                format!("holds no transitions (`z` has shape {:?})", z.shape()),
            ));
        }
        use oodtool_sdk::limits::{MAX_CONTROL_WIDTH, MAX_LATENT_WIDTH};
        if dz > MAX_LATENT_WIDTH || du > MAX_CONTROL_WIDTH {
            return Err(Error::input(
                path,
                format!(
                    "`z` is {dz} wide and `u` {du}: plugins take latents of at most {MAX_LATENT_WIDTH} \
                     and controls of at most {MAX_CONTROL_WIDTH} values (the SDK's limits)"
                ),
            ));
        }
        let optional = |npz: &mut Npz, key: &str| -> Result<Option<Vec<i64>>> {
            if !npz.has(key) {
                return Ok(None);
            }
            let v = npz.vector_i64(key)?;
            if v.len() != n {
                return Err(Error::input(
                    path,
                    format!("`{key}` has {} entries for {n} transitions", v.len()),
                ));
            }
            Ok(Some(v.to_vec()))
        };
        let episode = optional(&mut npz, "episode")?;
        let label = optional(&mut npz, "label")?;
        let sample = optional(&mut npz, "sample")?;
        let bundle_sha256 = npz.meta(crate::npz::BUNDLE_SHA256)?;
        let layout = match npz.meta(crate::npz::LATENT_LAYOUT)? {
            None => None,
            Some(text) => {
                let layout = oodtool_sdk::LatentLayout::from_json(&text).map_err(|e| {
                    Error::input(
                        path,
                        format!(
                            "`{}` is not a latent layout: {e}",
                            crate::npz::LATENT_LAYOUT
                        ),
                    )
                })?;
                if layout.dz() != dz {
                    return Err(Error::input(
                        path,
                        format!(
                            "`{}` describes {} latent columns, but `z` has {dz}",
                            crate::npz::LATENT_LAYOUT,
                            layout.dz()
                        ),
                    ));
                }
                Some(layout)
            }
        };
        let flat =
            |a: ndarray::Array2<f32>| a.as_standard_layout().iter().copied().collect::<Vec<f32>>();
        Ok(TransitionSet {
            path: path.to_owned(),
            n,
            dz,
            du,
            z: flat(z),
            u: flat(u),
            z_pred: flat(z_pred),
            episode,
            label,
            sample,
            bundle_sha256,
            layout,
        })
    }

    /// The recorded layout, or one continuous part for a file without one.
    pub fn layout_or_continuous(&self) -> oodtool_sdk::LatentLayout {
        self.layout
            .clone()
            .unwrap_or_else(|| oodtool_sdk::LatentLayout::continuous(self.dz))
    }

    pub fn view(&self) -> Transitions<'_> {
        Transitions::new(self.n, self.dz, self.du, &self.z, &self.u, &self.z_pred)
            .expect("shapes checked at load")
    }

    /// True for each row with a NaN or infinite value in `z`, `u` or `z_pred`.
    pub fn nonfinite_rows(&self) -> Vec<bool> {
        crate::scoring::nonfinite_rows(&self.view())
    }

    /// Refuses the set if any value is NaN or infinite, naming the first one.
    pub fn require_finite(&self) -> Result<()> {
        let t = self.view();
        for (key, values, width) in [
            ("z", t.z(), self.dz),
            ("u", t.u(), self.du),
            ("z_pred", t.z_pred(), self.dz),
        ] {
            if let Some(pos) = values.iter().position(|v| !v.is_finite()) {
                let bad = self.nonfinite_rows().iter().filter(|b| **b).count();
                return Err(Error::input(
                    &self.path,
                    format!(
                        "key `{key}` holds a non-finite value ({}) at row {}, column {}; \
                         {bad} of {} rows have NaN/Inf values. A detector is never built on corrupt data",
                        values[pos],
                        pos / width,
                        pos % width,
                        self.n
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Refuses the set unless its dimensions are `dz` and `du`.
    pub fn require_dims(&self, dz: usize, du: usize, what: &str) -> Result<()> {
        if self.dz != dz || self.du != du {
            return Err(Error::input(
                &self.path,
                format!(
                    "dimension mismatch: the data has Dz = {}, Du = {}, but {what} has Dz = {dz}, Du = {du}",
                    self.dz, self.du
                ),
            ));
        }
        Ok(())
    }
}
