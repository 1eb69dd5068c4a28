//! PCD v0.7 files (the Point Cloud Library's format): ascii, binary and binary_compressed.

mod data;
mod header;

use std::io::BufRead;
use std::path::Path;

use super::io::open;
use super::PointCloud;
use crate::{Error, Result};

/// Reads a PCD v0.7 file (`DATA ascii`, `binary` or `binary_compressed`).
///
/// Fields may come in any order; `x`, `y`, `z` and `intensity` are required (COUNT 1, any of
/// the types F 2/4/8, U or I 1/2/4/8, converted to f32); every other field (`ring`, `time`,
/// `rgb`, `_` padding, any COUNT) is skipped. Points are in the file's (sensor) frame:
/// `VIEWPOINT` is not applied. [`PointCloud::ring`] stays empty and `time_lag_s` is 0.
/// `POINTS 0` reads as an empty cloud. The intensity is normalised to 0..1 by its field's type
/// (8-bit integers by 255, 16-bit by 65535, floats and wider integers by range: see
/// [`super::intensity`]).
///
/// Bytes after the points are accepted when they are zero padding (as KITTI conversions
/// have) or shorter than one record; a further whole record of non-zero bytes (binary) or a
/// further non-blank line (ascii) means the header's point count is wrong and is an error.
///
/// # Errors
/// [`Error::Format`] naming the problem: no or malformed header (line number), an unknown
/// TYPE or SIZE, a missing required field, `POINTS` unequal to `WIDTH x HEIGHT`, data shorter
/// than the header's points (expected vs found bytes), a malformed ascii number (line number),
/// a corrupt LZF stream. [`Error::TooLarge`] above [`super::MAX_POINTS_PER_FILE`] points,
/// checked from the header before the data is read. [`Error::Io`].
pub fn read_pcd(path: impl AsRef<Path>) -> Result<PointCloud> {
    let path = path.as_ref();
    let (reader, len_bytes) = open(path)?;
    decode(reader, len_bytes, path)
}

/// [`read_pcd`] on bytes already in memory; `name` labels error messages.
///
/// # Errors
/// As [`read_pcd`], without [`Error::Io`].
pub fn parse_pcd(bytes: &[u8], name: impl AsRef<Path>) -> Result<PointCloud> {
    decode(bytes, bytes.len() as u64, name.as_ref())
}

fn decode(mut reader: impl BufRead, len_bytes: u64, name: &Path) -> Result<PointCloud> {
    let header = header::read_header(&mut reader, name)?;
    let data_bytes = len_bytes
        .checked_sub(header.header_bytes)
        .ok_or_else(|| Error::format(name, "the input shrank while its header was read".to_string()))?;
    match header.encoding {
        header::Encoding::Ascii => data::decode_ascii(reader, &header, data_bytes, name),
        header::Encoding::Binary => data::decode_binary(reader, &header, data_bytes, name),
        header::Encoding::BinaryCompressed => data::decode_compressed(reader, &header, data_bytes, name),
    }
}
