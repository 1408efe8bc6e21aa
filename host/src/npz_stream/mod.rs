//! `.npz` archives read and written a chunk of rows at a time, so that a
//! file's size does not set the memory that reading or writing it takes.
//!
//! - [`NpyRows`] reads one entry's rows in order straight from the file:
//!   stored or deflated entries, zip64 archives (files and entries over
//!   4 GiB), C-ordered arrays of any plain dtype. The entry's header is
//!   checked against the bytes it holds before a row is read, and its CRC-32
//!   once the last row has been.
//! - [`Column`] and [`write_npz`] build an uncompressed archive from columns
//!   that grow chunk by chunk; entries of 4 GiB and more get zip64 headers.
//!
//! The rest of oodtool reads small files whole through [`crate::npz`].

pub(crate) mod header;
mod read;
mod write;

pub use header::{item_size, type_code, NpyHeader};
pub use read::NpyRows;
pub use write::{text_column, write_npz, Column};
