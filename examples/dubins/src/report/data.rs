//! Reading the parts of a `dubins generate` data set that the report needs,
//! checking every key's shape so that a wrong file fails here, naming the
//! file and the key, rather than deep inside a plot.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use ndarray::{Array, Array2, Array4, Array5, ArrayD, Dimension, Ix1, Ix3};
use ndarray_npy::{NpzReader, ReadableElement};

use super::error::{ReportError, Result};

/// What only the test part has: the successors under perturbed controls.
#[derive(Debug, Clone)]
pub struct Perturbed {
    /// `[P]`, rad/s.
    pub du_levels: Vec<f32>,
    /// `[N, P]` (the control is one-dimensional).
    pub u_perturbed: Array2<f32>,
    /// `[N, H, W, 3]`.
    pub image_next: Array4<u8>,
    /// `[N, P, H, W, 3]`.
    pub image_next_perturbed: Array5<u8>,
}

/// One part of the data set, one row per step.
#[derive(Debug, Clone)]
pub struct Split {
    pub path: PathBuf,
    /// `[N, H, W, 3]`.
    pub image: Array4<u8>,
    /// `[N]`: the control applied at this step.
    pub u: Vec<f32>,
    pub episode: Vec<i64>,
    /// `[N]`: the car's position, m.
    pub xy: Vec<[f32; 2]>,
    pub near: Vec<bool>,
    pub perturbed: Option<Perturbed>,
}

impl Split {
    pub fn len(&self) -> usize {
        self.u.len()
    }

    pub fn is_empty(&self) -> bool {
        self.u.is_empty()
    }

    /// The rows whose step has a successor in the same episode: the
    /// transitions the model was trained on (an episode's last control is
    /// never seen by the training loss).
    pub fn transitions(&self) -> Vec<usize> {
        (0..self.len().saturating_sub(1))
            .filter(|&i| self.episode[i] == self.episode[i + 1])
            .collect()
    }
}

struct Npz {
    path: PathBuf,
    reader: NpzReader<BufReader<File>>,
    names: Vec<String>,
}

impl Npz {
    fn open(path: &Path) -> Result<Npz> {
        let file = File::open(path).map_err(|e| {
            ReportError::input(
                path,
                format!("cannot open the data file ({e}); run `dubins generate` first"),
            )
        })?;
        let mut reader = NpzReader::new(BufReader::new(file))
            .map_err(|e| ReportError::input(path, format!("not an .npz archive: {e}")))?;
        let names = reader
            .names()
            .map_err(|e| ReportError::input(path, format!("unreadable .npz archive: {e}")))?;
        Ok(Npz {
            path: path.to_owned(),
            reader,
            names,
        })
    }

    fn has(&self, key: &str) -> bool {
        self.names.iter().any(|n| n == key)
    }

    fn read<T: ReadableElement, D: Dimension>(&mut self, key: &str) -> Result<Array<T, D>> {
        if !self.has(key) {
            return Err(ReportError::input(
                &self.path,
                format!("no key `{key}` (keys: {})", self.names.join(", ")),
            ));
        }
        let any: ArrayD<T> = self.reader.by_name(key).map_err(|e| {
            ReportError::input(
                &self.path,
                format!("key `{key}`: cannot read it as {}: {e}", type_name::<T>()),
            )
        })?;
        let ndim = any.ndim();
        any.into_dimensionality::<D>().map_err(|_| {
            ReportError::input(
                &self.path,
                format!(
                    "key `{key}` has {ndim} dimensions, expected {}",
                    D::NDIM.unwrap_or(0)
                ),
            )
        })
    }

    /// float32, or float64 narrowed: both are what NumPy writes for floats.
    fn read_f32<D: Dimension>(&mut self, key: &str) -> Result<Array<f32, D>> {
        match self.read::<f32, D>(key) {
            Ok(a) => Ok(a),
            Err(e32) => match self.read::<f64, D>(key) {
                Ok(a) => Ok(a.mapv(|v| v as f32)),
                Err(_) => Err(e32),
            },
        }
    }

    fn bad(&self, key: &str, problem: impl std::fmt::Display) -> ReportError {
        ReportError::input(&self.path, format!("key `{key}`: {problem}"))
    }
}

fn type_name<T>() -> &'static str {
    let full = std::any::type_name::<T>();
    full.rsplit("::").next().unwrap_or(full)
}

/// Reads one part; `with_perturbations` also reads the test part's keys.
pub fn read_split(path: &Path, with_perturbations: bool) -> Result<Split> {
    let mut npz = Npz::open(path)?;
    let image: Array4<u8> = npz.read("image")?;
    let n = image.shape()[0];
    if n == 0 {
        return Err(npz.bad("image", "no rows"));
    }
    if image.shape()[3] != 3 {
        return Err(npz.bad(
            "image",
            format!("shape {:?}, expected [N, H, W, 3]", image.shape()),
        ));
    }
    let u: Array2<f32> = npz.read_f32("u")?;
    if u.shape() != [n, 1] {
        return Err(npz.bad("u", format!("shape {:?}, expected [{n}, 1]", u.shape())));
    }
    if let Some(bad) = u.iter().position(|v| !v.is_finite()) {
        return Err(npz.bad("u", format!("row {bad} is not finite")));
    }
    let episode: Array<i64, Ix1> = npz.read("episode")?;
    let state: Array2<f32> = npz.read_f32("state")?;
    if state.nrows() != n || state.ncols() < 2 {
        return Err(npz.bad(
            "state",
            format!("shape {:?}, expected [{n}, 3]", state.shape()),
        ));
    }
    let near: Array<i64, Ix1> = npz.read("near")?;
    for (key, len) in [("episode", episode.len()), ("near", near.len())] {
        if len != n {
            return Err(npz.bad(key, format!("{len} rows, expected {n}")));
        }
    }
    if let Some(bad) = near.iter().position(|&v| v != 0 && v != 1) {
        return Err(npz.bad("near", format!("row {bad} is neither 0 nor 1")));
    }
    let perturbed = if with_perturbations {
        Some(read_perturbed(&mut npz, image.shape())?)
    } else {
        None
    };
    Ok(Split {
        path: path.to_owned(),
        u: u.iter().copied().collect(),
        episode: episode.to_vec(),
        xy: state.rows().into_iter().map(|r| [r[0], r[1]]).collect(),
        near: near.iter().map(|&v| v == 1).collect(),
        image,
        perturbed,
    })
}

fn read_perturbed(npz: &mut Npz, image_shape: &[usize]) -> Result<Perturbed> {
    let n = image_shape[0];
    let levels: Array<f32, Ix1> = npz.read_f32("du_levels")?;
    let p = levels.len();
    if p == 0 {
        return Err(npz.bad("du_levels", "no levels"));
    }
    if let Some(bad) = levels.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
        return Err(npz.bad("du_levels", format!("{bad} is not a positive perturbation")));
    }
    let u_perturbed: Array<f32, Ix3> = npz.read_f32("u_perturbed")?;
    if u_perturbed.shape() != [n, p, 1] {
        return Err(npz.bad(
            "u_perturbed",
            format!("shape {:?}, expected [{n}, {p}, 1]", u_perturbed.shape()),
        ));
    }
    let image_next: Array4<u8> = npz.read("image_next")?;
    if image_next.shape() != image_shape {
        return Err(npz.bad(
            "image_next",
            format!(
                "shape {:?}, expected {image_shape:?} like `image`",
                image_next.shape()
            ),
        ));
    }
    let image_next_perturbed: Array5<u8> = npz.read("image_next_perturbed")?;
    let want = [n, p, image_shape[1], image_shape[2], image_shape[3]];
    if image_next_perturbed.shape() != want {
        return Err(npz.bad(
            "image_next_perturbed",
            format!(
                "shape {:?}, expected {want:?}",
                image_next_perturbed.shape()
            ),
        ));
    }
    let u_perturbed = u_perturbed
        .into_shape_with_order((n, p))
        .expect("checked [n, p, 1]");
    Ok(Perturbed {
        du_levels: levels.to_vec(),
        u_perturbed,
        image_next,
        image_next_perturbed,
    })
}

/// The `near` radius the data set was made with (its `meta.json`), for
/// drawing; 0.8 m, the generator's default, when the file does not say.
pub fn near_radius(data_dir: &Path) -> f64 {
    meta_number(data_dir, &["near_radius"]).unwrap_or(crate::dataset::DEFAULT_NEAR_RADIUS)
}

/// The unsafe disk's radius the data set was made with (its `meta.json`),
/// for drawing; the paper's 0.4 m when the file does not say.
pub fn unsafe_radius(data_dir: &Path) -> f64 {
    meta_number(data_dir, &["physics", "unsafe_radius"]).unwrap_or(crate::sim::UNSAFE_RADIUS)
}

fn meta_number(data_dir: &Path, keys: &[&str]) -> Option<f64> {
    let text = std::fs::read_to_string(data_dir.join("meta.json")).ok()?;
    let mut v = serde_json::from_str::<serde_json::Value>(&text).ok()?;
    for k in keys {
        v = v.get(k)?.clone();
    }
    v.as_f64()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array1, Array2, Array4};
    use ndarray_npy::NpzWriter;

    fn write(path: &Path, u_cols: usize, near: i64) {
        let n = 3;
        let mut w = NpzWriter::new(File::create(path).unwrap());
        w.add_array("image", &Array4::<u8>::zeros((n, 4, 4, 3)))
            .unwrap();
        w.add_array("u", &Array2::<f32>::zeros((n, u_cols)))
            .unwrap();
        w.add_array("episode", &Array1::from(vec![0i64, 0, 1]))
            .unwrap();
        w.add_array("state", &Array2::<f32>::zeros((n, 3))).unwrap();
        w.add_array("near", &Array1::from(vec![0i64, near, 1]))
            .unwrap();
        w.finish().unwrap();
    }

    #[test]
    fn a_part_is_read_and_its_transitions_stay_within_episodes() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("train.npz");
        write(&p, 1, 1);
        let s = read_split(&p, false).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s.near, vec![false, true, true]);
        assert_eq!(s.transitions(), vec![0]);
    }

    #[test]
    fn malformed_parts_name_the_file_and_the_key() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("bad.npz");
        let says = |s: &str| {
            let e = read_split(&p, false).unwrap_err();
            assert!(e.is_user_error());
            let m = e.to_string();
            assert!(m.contains("bad.npz") && m.contains(s), "{m}");
        };
        write(&p, 2, 1);
        says("key `u`: shape [3, 2]");
        write(&p, 1, 7);
        says("key `near`: row 1 is neither 0 nor 1");
        write(&p, 1, 1);
        let e = read_split(&p, true).unwrap_err().to_string();
        assert!(e.contains("no key `du_levels`"), "{e}");
        std::fs::write(&p, b"not a zip").unwrap();
        says("not an .npz archive");
        std::fs::remove_file(&p).unwrap();
        says("cannot open the data file");
    }
}
