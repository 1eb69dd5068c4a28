//! File access shared by the readers: opening with the size known up front, and exact reads
//! whose early end is a format error rather than a bare I/O error.

use std::fs::File;
use std::io::{BufReader, ErrorKind, Read};
use std::path::Path;

use crate::{Error, Result};

/// Bytes the readers decode at a time (the streaming buffer's size).
pub(super) const CHUNK_BYTES: usize = 256 * 1024;

/// Opens `path` for buffered reading and returns it with its size in bytes.
pub(super) fn open(path: &Path) -> Result<(BufReader<File>, u64)> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let len_bytes = file.metadata().map_err(|e| Error::io(path, e))?.len();
    Ok((BufReader::with_capacity(CHUNK_BYTES, file), len_bytes))
}

/// Fills `buf` from `reader`; an early end of input becomes a [`Error::Format`] naming `what`
/// was being read and at which byte offset.
pub(super) fn read_exact(
    reader: &mut impl Read,
    buf: &mut [u8],
    name: &Path,
    what: &str,
    at_byte: u64,
) -> Result<()> {
    reader.read_exact(buf).map_err(|e| match e.kind() {
        ErrorKind::UnexpectedEof => Error::format(
            name,
            format!(
                "truncated: the input ended while reading {what} ({} bytes from byte {at_byte})",
                buf.len()
            ),
        ),
        _ => Error::io(name, e),
    })
}
