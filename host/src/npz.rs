//! Reading and writing NumPy `.npz` archives (ndarray-npy), with errors that
//! name the file and the key.
//!
//! # Metadata entries
//!
//! A key that begins with `meta.` holds file-level metadata, not a per-row
//! array: a 1-D uint8 array of UTF-8 text (in NumPy,
//! `np.frombuffer(text.encode(), np.uint8)`; read back with
//! `bytes(f["meta.x"]).decode()`). `split` copies such entries unchanged
//! into every part, `encode` copies those of the observation file into the
//! latent file, and no row-count check applies to them. oodtool writes:
//!
//! | key | written by | value |
//! |---|---|---|
//! | `meta.bundle_sha256` | `encode` | sha256 of the world-model bundle that made `z` and `z_pred` |
//! | `meta.latent_layout` | `encode` | the latent's parts as JSON (`oodtool_sdk::LatentLayout`): which columns are continuous and which the one-hot classes of categorical variables |

use std::fs::File;
use std::path::{Path, PathBuf};

use ndarray::{Array1, Array2, ArrayD, Axis, Ix1, Ix2, IxDyn};
use ndarray_npy::{NpzReader, NpzWriter, ReadNpzError};

use crate::{Error, Result};

/// The prefix of metadata keys.
pub const META_PREFIX: &str = "meta.";
/// The bundle that encoded a latent file.
pub const BUNDLE_SHA256: &str = "meta.bundle_sha256";
/// The layout of a latent file's `z` and `z_pred` columns.
pub const LATENT_LAYOUT: &str = "meta.latent_layout";

/// True for a metadata key (see the module docs).
pub fn is_meta(key: &str) -> bool {
    key.starts_with(META_PREFIX)
}

/// A metadata entry's array.
pub fn meta_text(text: &str) -> ndarray::Array1<u8> {
    ndarray::Array1::from(text.as_bytes().to_vec())
}

pub struct Npz {
    path: PathBuf,
    reader: NpzReader<File>,
    names: Vec<String>,
    headers: crate::npz_guard::Sizes,
}

fn describe(e: &ReadNpzError) -> String {
    let text = e.to_string();
    if text.contains("descriptor") || text.contains("type") {
        format!("unsupported dtype or layout ({text})")
    } else {
        text
    }
}

impl Npz {
    pub fn open(path: &Path) -> Result<Npz> {
        let file = File::open(path).map_err(|e| Error::input(path, format!("cannot open: {e}")))?;
        if file.metadata().map(|m| m.len() == 0).unwrap_or(false) {
            return Err(Error::input(path, "the file is empty"));
        }
        let mut reader = NpzReader::new(file).map_err(|e| {
            Error::input(
                path,
                format!("not a readable .npz archive (truncated or corrupt?): {e}"),
            )
        })?;
        let names = reader
            .names()
            .map_err(|e| Error::input(path, format!("not a readable .npz archive: {e}")))?;
        Ok(Npz {
            path: path.to_owned(),
            reader,
            names,
            headers: crate::npz_guard::Sizes::read(path),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn has(&self, key: &str) -> bool {
        self.names.iter().any(|n| n == key)
    }

    /// A metadata entry's text, `None` when the file has no such key.
    pub fn meta(&mut self, key: &str) -> Result<Option<String>> {
        if !self.has(key) {
            return Ok(None);
        }
        self.guard(key)?;
        let bytes = self
            .reader
            .by_name::<ndarray::OwnedRepr<u8>, Ix1>(key)
            .map_err(|_| {
                Error::input(
                    &self.path,
                    format!("metadata key `{key}`: expected a 1-D uint8 array of UTF-8 text"),
                )
            })?;
        String::from_utf8(bytes.to_vec())
            .map(Some)
            .map_err(|_| Error::input(&self.path, format!("metadata key `{key}`: not UTF-8 text")))
    }

    /// Every metadata entry, for copying into a file made from this one.
    pub fn meta_entries(&mut self) -> Result<Vec<(String, AnyArray)>> {
        let keys: Vec<String> = self.names.iter().filter(|k| is_meta(k)).cloned().collect();
        keys.into_iter()
            .map(|k| Ok((k.clone(), self.any(&k)?)))
            .collect()
    }

    /// Refuses an entry whose header declares more data than it holds,
    /// before ndarray-npy allocates what the header declares.
    fn guard(&self, key: &str) -> Result<()> {
        self.headers
            .check(key)
            .map_err(|problem| Error::input(&self.path, format!("key `{key}`: {problem}")))
    }

    fn require(&self, key: &str) -> Result<()> {
        self.guard(key)?;
        self.present(key)
    }

    /// Refuses a missing key, naming the keys the file holds; checks nothing
    /// else (for readers that stream an entry rather than allocate it).
    pub(crate) fn present(&self, key: &str) -> Result<()> {
        if self.has(key) {
            Ok(())
        } else {
            Err(Error::input(
                &self.path,
                format!(
                    "missing key `{key}` (the file holds: {})",
                    if self.names.is_empty() {
                        "nothing".to_owned()
                    } else {
                        self.names.join(", ")
                    }
                ),
            ))
        }
    }

    fn bad(&self, key: &str, e: ReadNpzError) -> Error {
        Error::input(&self.path, format!("key `{key}`: {}", describe(&e)))
    }

    /// A float32 or float64 matrix, as f32. A 1-D array reads as one column.
    pub fn matrix_f32(&mut self, key: &str) -> Result<Array2<f32>> {
        self.require(key)?;
        if let Ok(a) = self.reader.by_name::<ndarray::OwnedRepr<f32>, IxDyn>(key) {
            return self.as_matrix(key, a);
        }
        match self.reader.by_name::<ndarray::OwnedRepr<f64>, IxDyn>(key) {
            Ok(a) => self.as_matrix(key, a.mapv(|v| v as f32)),
            Err(ReadNpzError::Npy(_)) => Err(Error::input(
                &self.path,
                format!("key `{key}`: expected float32 or float64 values"),
            )),
            Err(e) => Err(self.bad(key, e)),
        }
    }

    fn as_matrix(&self, key: &str, a: ArrayD<f32>) -> Result<Array2<f32>> {
        match a.ndim() {
            1 => {
                let n = a.len();
                Ok(a.into_shape_with_order((n, 1)).expect("1-D to column"))
            }
            2 => Ok(a.into_dimensionality::<Ix2>().expect("checked 2-D")),
            d => Err(Error::input(
                &self.path,
                format!(
                    "key `{key}`: expected a 2-D array [N, D], found {d}-D {:?}",
                    a.shape()
                ),
            )),
        }
    }

    /// An integer vector (int64 or int32), as i64.
    pub fn vector_i64(&mut self, key: &str) -> Result<Array1<i64>> {
        self.require(key)?;
        if let Ok(a) = self.reader.by_name::<ndarray::OwnedRepr<i64>, Ix1>(key) {
            return Ok(a);
        }
        match self.reader.by_name::<ndarray::OwnedRepr<i32>, Ix1>(key) {
            Ok(a) => Ok(a.mapv(i64::from)),
            Err(_) => Err(Error::input(
                &self.path,
                format!("key `{key}`: expected a 1-D int64 or int32 array"),
            )),
        }
    }

    /// Any array, whatever its dtype, for passing through unchanged.
    pub fn any(&mut self, key: &str) -> Result<AnyArray> {
        self.require(key)?;
        macro_rules! try_types {
            ($($variant:ident: $t:ty),*) => {
                $(if let Ok(a) = self.reader.by_name::<ndarray::OwnedRepr<$t>, IxDyn>(key) {
                    return Ok(AnyArray::$variant(a));
                })*
            };
        }
        try_types!(F32: f32, F64: f64, I64: i64, I32: i32, I16: i16, I8: i8, U64: u64, U32: u32, U16: u16, U8: u8, Bool: bool);
        Err(Error::input(
            &self.path,
            format!("key `{key}`: unsupported dtype"),
        ))
    }
}

/// An array of one of the dtypes `.npz` files commonly hold.
#[derive(Debug, Clone)]
pub enum AnyArray {
    F32(ArrayD<f32>),
    F64(ArrayD<f64>),
    I64(ArrayD<i64>),
    I32(ArrayD<i32>),
    I16(ArrayD<i16>),
    I8(ArrayD<i8>),
    U64(ArrayD<u64>),
    U32(ArrayD<u32>),
    U16(ArrayD<u16>),
    U8(ArrayD<u8>),
    Bool(ArrayD<bool>),
}

macro_rules! each {
    ($self:expr, $a:ident => $body:expr) => {
        match $self {
            AnyArray::F32($a) => $body,
            AnyArray::F64($a) => $body,
            AnyArray::I64($a) => $body,
            AnyArray::I32($a) => $body,
            AnyArray::I16($a) => $body,
            AnyArray::I8($a) => $body,
            AnyArray::U64($a) => $body,
            AnyArray::U32($a) => $body,
            AnyArray::U16($a) => $body,
            AnyArray::U8($a) => $body,
            AnyArray::Bool($a) => $body,
        }
    };
}

impl AnyArray {
    /// Length of the first axis (0 for a scalar).
    pub fn rows(&self) -> usize {
        each!(self, a => a.shape().first().copied().unwrap_or(0))
    }

    /// The rows at `index`, in that order.
    pub fn select_rows(&self, index: &[usize]) -> AnyArray {
        macro_rules! sel {
            ($($variant:ident),*) => {
                match self {
                    $(AnyArray::$variant(a) => AnyArray::$variant(a.select(Axis(0), index)),)*
                }
            };
        }
        sel!(F32, F64, I64, I32, I16, I8, U64, U32, U16, U8, Bool)
    }

    pub fn write(
        &self,
        writer: &mut NpzWriter<impl std::io::Write + std::io::Seek>,
        key: &str,
    ) -> std::result::Result<(), ndarray_npy::WriteNpzError> {
        each!(self, a => writer.add_array(key, a))
    }
}
