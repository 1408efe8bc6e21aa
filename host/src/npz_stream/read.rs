//! One `.npy` entry of an `.npz` file, read a few rows at a time.

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use super::header::{self, NpyHeader};
use crate::{Error, Result};

/// Read buffer per entry: large enough that image rows cost one copy, small
/// beside the rows in flight.
const BUFFER: usize = 1 << 20;

/// Counts and checksums what passes through, for the archive's CRC-32.
struct Checked<R> {
    inner: R,
    crc: crc32fast::Hasher,
}

impl<R: Read> Read for Checked<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.crc.update(&buf[..n]);
        Ok(n)
    }
}

/// The rows of one entry, in order, from the file itself (stored or
/// deflated, zip64 or not): only the rows asked for are in memory.
pub struct NpyRows {
    path: PathBuf,
    key: String,
    header: NpyHeader,
    row_bytes: usize,
    rows: u64,
    done: u64,
    reader: Checked<Box<dyn Read + Send>>,
    want_crc: u32,
}

impl std::fmt::Debug for NpyRows {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NpyRows")
            .field("path", &self.path)
            .field("key", &self.key)
            .field("header", &self.header)
            .finish()
    }
}

impl NpyRows {
    /// Opens `key` (without `.npy`) of the archive at `path`. A scalar reads
    /// as one row.
    pub fn open(path: &Path, key: &str) -> Result<NpyRows> {
        let bad = |problem: String| Error::input(path, format!("key `{key}`: {problem}"));
        let file = File::open(path).map_err(|e| Error::input(path, format!("cannot open: {e}")))?;
        let mut archive = zip::ZipArchive::new(file).map_err(|e| {
            Error::input(
                path,
                format!("not a readable .npz archive (truncated or corrupt?): {e}"),
            )
        })?;
        let (method, start, stored_size, size, want_crc) = {
            let entry = archive
                .by_name(&format!("{key}.npy"))
                .map_err(|e| bad(format!("cannot be read: {e}")))?;
            (
                entry.compression(),
                entry.data_start(),
                entry.compressed_size(),
                entry.size(),
                entry.crc32(),
            )
        };
        let mut file = archive.into_inner();
        let file_len = file
            .metadata()
            .map_err(|e| Error::input(path, format!("cannot read: {e}")))?
            .len();
        if start.saturating_add(stored_size) > file_len {
            return Err(bad(format!(
                "its {stored_size} bytes reach past the end of the {file_len}-byte file (truncated)"
            )));
        }
        file.seek(SeekFrom::Start(start))
            .map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
        let raw = BufReader::with_capacity(BUFFER, file.take(stored_size));
        let inner: Box<dyn Read + Send> = match method {
            zip::CompressionMethod::Stored => Box::new(raw),
            zip::CompressionMethod::Deflated => Box::new(BufReader::with_capacity(
                BUFFER,
                flate2::read::DeflateDecoder::new(raw),
            )),
            other => {
                return Err(bad(format!(
                    "it is compressed with {other}; oodtool reads stored and deflated entries (np.savez, np.savez_compressed)"
                )))
            }
        };
        let mut reader = Checked {
            inner,
            crc: crc32fast::Hasher::new(),
        };
        let header = header::read(&mut reader).map_err(bad)?;
        let item = header::item_size(&header.descr).ok_or_else(|| {
            bad(format!(
                "its dtype `{}` is not one oodtool reads (Python objects and structured types are not)",
                header.descr
            ))
        })?;
        let (rows, row_items) = match header.shape.split_first() {
            Some((&rows, rest)) => (rows, rest.iter().try_fold(1u64, |a, &d| a.checked_mul(d))),
            None => (1, Some(1)),
        };
        let row_bytes = row_items
            .and_then(|r| r.checked_mul(item))
            .and_then(|b| usize::try_from(b).ok())
            .ok_or_else(|| bad(format!("its shape {:?} overflows", header.shape)))?;
        let needed = rows
            .checked_mul(row_bytes as u64)
            .ok_or_else(|| bad(format!("its shape {:?} overflows", header.shape)))?;
        let available = size.saturating_sub(header.len);
        if needed > available {
            return Err(bad(format!(
                "its header declares the shape {:?} of {}, {needed} bytes, but the entry holds {available} (truncated or corrupt)",
                header.shape, header.descr
            )));
        }
        Ok(NpyRows {
            path: path.to_owned(),
            key: key.to_owned(),
            header,
            row_bytes,
            rows,
            done: 0,
            reader,
            want_crc,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn key(&self) -> &str {
        &self.key
    }

    /// Refuses an entry whose rows are not contiguous bytes: Fortran order
    /// with more than one row and more than one value a row.
    pub fn require_c_order(&self) -> Result<()> {
        let values_per_row: u64 = self.row_shape().iter().product();
        if self.header.fortran_order && self.rows > 1 && values_per_row > 1 {
            return Err(Error::input(
                &self.path,
                format!(
                    "key `{}`: it is stored in Fortran order, which cannot be read a row at a time; save it with np.ascontiguousarray",
                    self.key
                ),
            ));
        }
        Ok(())
    }

    /// Reads and drops the rows left, so that the checksum is checked.
    pub fn read_rest(&mut self) -> Result<()> {
        let mut buf = Vec::new();
        while self.done < self.rows {
            let count =
                ((self.rows - self.done) as usize).min((BUFFER / self.row_bytes.max(1)).max(1));
            buf.clear();
            self.read_rows(count, &mut buf)?;
        }
        Ok(())
    }

    pub fn descr(&self) -> &str {
        &self.header.descr
    }

    pub fn shape(&self) -> &[u64] {
        &self.header.shape
    }

    /// The shape of one row (the shape without its first axis).
    pub fn row_shape(&self) -> &[u64] {
        self.header.shape.get(1..).unwrap_or(&[])
    }

    pub fn rows(&self) -> u64 {
        self.rows
    }

    pub fn row_bytes(&self) -> usize {
        self.row_bytes
    }

    /// Appends the next `count` rows' bytes to `out`. After the last row the
    /// entry's checksum is checked, so corrupt data is an error, not values.
    pub fn read_rows(&mut self, count: usize, out: &mut Vec<u8>) -> Result<()> {
        self.require_c_order()?;
        let count = count as u64;
        if count > self.rows - self.done {
            return Err(Error::Internal(format!(
                "{}: key `{}`: asked for {count} rows with {} left",
                self.path.display(),
                self.key,
                self.rows - self.done
            )));
        }
        let at = out.len();
        out.resize(at + count as usize * self.row_bytes, 0);
        self.reader
            .read_exact(&mut out[at..])
            .map_err(|e| self.unreadable(e))?;
        self.done += count;
        if self.done == self.rows {
            self.finish()?;
        }
        Ok(())
    }

    fn unreadable(&self, e: std::io::Error) -> Error {
        Error::input(
            &self.path,
            format!(
                "key `{}`: cannot be read ({e}; truncated or corrupt)",
                self.key
            ),
        )
    }

    fn finish(&mut self) -> Result<()> {
        // The CRC covers the whole entry, including any bytes after the data.
        std::io::copy(&mut self.reader, &mut std::io::sink()).map_err(|e| self.unreadable(e))?;
        if self.reader.crc.clone().finalize() != self.want_crc {
            return Err(Error::input(
                &self.path,
                format!(
                    "key `{}`: its bytes do not match the archive's checksum (corrupt)",
                    self.key
                ),
            ));
        }
        Ok(())
    }

    /// The next `count` rows' bytes in `scratch`; true when they are
    /// big-endian.
    fn read_raw(&mut self, count: usize, scratch: &mut Vec<u8>) -> Result<bool> {
        scratch.clear();
        self.read_rows(count, scratch)?;
        Ok(header::big_endian(&self.header.descr))
    }

    /// The next `count` rows as f32 (from float32 or float64), into `out`.
    pub fn read_f32(
        &mut self,
        count: usize,
        scratch: &mut Vec<u8>,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        let be = self.read_raw(count, scratch)?;
        out.clear();
        match header::type_code(&self.header.descr) {
            "f4" => decode(
                scratch,
                be,
                f32::from_le_bytes,
                f32::from_be_bytes,
                |v| v,
                out,
            ),
            _ => decode(
                scratch,
                be,
                f64::from_le_bytes,
                f64::from_be_bytes,
                |v| v as f32,
                out,
            ),
        }
        Ok(())
    }

    /// The next `count` rows as i64 (from int64 or int32), into `out`.
    pub fn read_i64(
        &mut self,
        count: usize,
        scratch: &mut Vec<u8>,
        out: &mut Vec<i64>,
    ) -> Result<()> {
        let be = self.read_raw(count, scratch)?;
        out.clear();
        match header::type_code(&self.header.descr) {
            "i8" => decode(
                scratch,
                be,
                i64::from_le_bytes,
                i64::from_be_bytes,
                |v| v,
                out,
            ),
            _ => decode(
                scratch,
                be,
                i32::from_le_bytes,
                i32::from_be_bytes,
                i64::from,
                out,
            ),
        }
        Ok(())
    }

    /// True for a float32 or float64 entry.
    pub fn is_float(&self) -> bool {
        matches!(header::type_code(&self.header.descr), "f4" | "f8")
    }

    /// True for an int64 or int32 entry.
    pub fn is_int(&self) -> bool {
        matches!(header::type_code(&self.header.descr), "i8" | "i4")
    }
}

/// Values of `N` bytes each, in the entry's byte order, appended to `out`.
fn decode<const N: usize, T, U>(
    bytes: &[u8],
    big_endian: bool,
    le: fn([u8; N]) -> T,
    be: fn([u8; N]) -> T,
    widen: fn(T) -> U,
    out: &mut Vec<U>,
) {
    out.extend(bytes.chunks_exact(N).map(|b| {
        let b: [u8; N] = b.try_into().expect("chunks of N bytes");
        widen(if big_endian { be(b) } else { le(b) })
    }));
}
