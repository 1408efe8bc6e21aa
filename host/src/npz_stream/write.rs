//! An `.npz` file written from columns that grow a chunk at a time. Each
//! column is spooled to an unnamed temporary file beside the output (so a
//! killed run leaves nothing behind), and the archive is assembled once
//! every row count is known.

use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::Path;

use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipWriter};

use super::header;
use crate::{Error, Result};

/// Entries from this size on get zip64 headers (the 32-bit fields stop at 4 GiB).
const ZIP64_FROM: u64 = u32::MAX as u64 - (1 << 20);

/// One array of the archive: its dtype, the shape of a row, and the rows
/// pushed so far.
pub struct Column {
    key: String,
    descr: String,
    row_shape: Vec<u64>,
    row_bytes: u64,
    rows: u64,
    /// A 0-d array (shape `()`), which holds one value.
    scalar: bool,
    spool: BufWriter<File>,
}

impl Column {
    /// A column spooled in `dir` (the output's folder).
    pub fn new(dir: &Path, key: &str, descr: &str, row_shape: &[u64]) -> Result<Column> {
        let item = header::item_size(descr)
            .ok_or_else(|| Error::Internal(format!("`{descr}` is not a plain dtype")))?;
        let spool = tempfile::tempfile_in(dir)
            .map_err(|e| Error::io(dir, "cannot create a temporary file in", e))?;
        Ok(Column {
            key: key.to_owned(),
            descr: descr.to_owned(),
            row_shape: row_shape.to_vec(),
            row_bytes: row_shape.iter().product::<u64>() * item,
            rows: 0,
            scalar: false,
            spool: BufWriter::with_capacity(1 << 20, spool),
        })
    }

    /// A 0-d column: one value of `descr`, written with shape `()`.
    pub fn scalar(dir: &Path, key: &str, descr: &str) -> Result<Column> {
        let mut c = Column::new(dir, key, descr, &[])?;
        c.scalar = true;
        Ok(c)
    }

    /// Appends `rows` whole rows of raw bytes in the column's dtype (the
    /// count is explicit, so that rows of zero bytes count too).
    pub fn push_rows(&mut self, bytes: &[u8], rows: u64) -> std::io::Result<()> {
        debug_assert_eq!(bytes.len() as u64, rows * self.row_bytes);
        self.rows += rows;
        self.spool.write_all(bytes)
    }

    /// Appends rows of a `<f4` column.
    pub fn push_f32(&mut self, values: &[f32]) -> std::io::Result<()> {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let rows = bytes.len() as u64 / self.row_bytes.max(1);
        self.push_rows(&bytes, rows)
    }

    /// Appends rows of a `<i8` column.
    pub fn push_i64(&mut self, values: &[i64]) -> std::io::Result<()> {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let rows = bytes.len() as u64 / self.row_bytes.max(1);
        self.push_rows(&bytes, rows)
    }

    pub fn key(&self) -> &str {
        &self.key
    }

    pub fn rows(&self) -> u64 {
        self.rows
    }

    fn shape(&self) -> Vec<u64> {
        if self.scalar {
            return Vec::new();
        }
        std::iter::once(self.rows)
            .chain(self.row_shape.iter().copied())
            .collect()
    }
}

/// A 1-D column of UTF-8 text, as the `meta.` entries hold it.
pub fn text_column(dir: &Path, key: &str, text: &str) -> Result<Column> {
    let mut c = Column::new(dir, key, "|u1", &[])?;
    c.push_rows(text.as_bytes(), text.len() as u64)
        .map_err(|e| Error::io(dir, "cannot write a temporary file in", e))?;
    Ok(c)
}

/// Writes the columns, in order, as an uncompressed `.npz` at `out`
/// (atomically: nothing is left at `out` unless it all succeeds).
pub fn write_npz(out: &Path, columns: Vec<Column>) -> Result<()> {
    crate::fileio::write_atomic_file(out, |file| {
        let mut zip = ZipWriter::new(BufWriter::with_capacity(1 << 20, file));
        let mut buf = vec![0u8; 1 << 20];
        for column in columns {
            let head = header::encode(&column.descr, &column.shape());
            let size = head.len() as u64 + column.rows * column.row_bytes;
            let options = SimpleFileOptions::default()
                .compression_method(CompressionMethod::Stored)
                .large_file(size >= ZIP64_FROM);
            zip.start_file(format!("{}.npy", column.key), options)
                .map_err(std::io::Error::other)?;
            zip.write_all(&head)?;
            let mut spool = column.spool.into_inner().map_err(|e| e.into_error())?;
            spool.seek(SeekFrom::Start(0))?;
            loop {
                let n = spool.read(&mut buf)?;
                if n == 0 {
                    break;
                }
                zip.write_all(&buf[..n])?;
            }
        }
        zip.finish().map_err(std::io::Error::other)?.flush()
    })
}
