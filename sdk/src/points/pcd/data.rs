//! The data section after a PCD header, in each of its three encodings.

use std::io::{BufRead, Read};
use std::path::Path;

use super::header::{Field, Header, Scalar, REQUIRED_FIELDS};
use crate::points::intensity::{full_scale_by_range, FULL_SCALE_U16, FULL_SCALE_U8};
use crate::points::io::{read_exact, CHUNK_BYTES};
use crate::points::{lzf, Point, PointCloud, MAX_POINTS_PER_FILE};
use crate::{Error, Result};

/// Longest ascii data line accepted, bytes.
const MAX_ASCII_LINE_BYTES: u64 = 1 << 20;
/// Largest decompressed `binary_compressed` data accepted, bytes (64 bytes per point at
/// [`MAX_POINTS_PER_FILE`]).
const MAX_DECOMPRESSED_BYTES: u64 = MAX_POINTS_PER_FILE * 64;

/// The four fields the reader keeps: x, y, z, intensity.
fn kept_fields(header: &Header) -> Result<[&Field; 4]> {
    let pick = |i: usize| {
        header.fields.get(i).ok_or_else(|| Error::Internal(format!("PCD field index {i} out of range")))
    };
    let [x, y, z, intensity] = header.xyzi;
    Ok([pick(x)?, pick(y)?, pick(z)?, pick(intensity)?])
}

fn point_from(values: [f32; 4]) -> Point {
    let [x_m, y_m, z_m, intensity] = values;
    Point { x_m, y_m, z_m, intensity, time_lag_s: 0.0 }
}

/// The cloud of `points` with their intensity normalised by the intensity field's type: 8-bit
/// integers by 255, 16-bit by 65535, anything else by range ([`crate::points::intensity`]).
fn cloud_of(points: Vec<Point>, header: &Header) -> PointCloud {
    let scalar = header.fields.get(header.xyzi[3]).map(|f| f.scalar);
    let full_scale = match scalar {
        Some(Scalar::U8 | Scalar::I8) => FULL_SCALE_U8,
        Some(Scalar::U16 | Scalar::I16) => FULL_SCALE_U16,
        _ => full_scale_by_range(&points),
    };
    let mut cloud = PointCloud { points, ..PointCloud::default() };
    cloud.normalise_intensity(full_scale);
    cloud
}

fn corrupt(what: &str) -> Error {
    Error::Internal(format!("PCD reader: {what} outside its record"))
}

/// `DATA binary`: packed records, one per point.
pub(super) fn decode_binary(
    mut reader: impl Read,
    header: &Header,
    data_bytes: u64,
    name: &Path,
) -> Result<PointCloud> {
    let point_bytes = header.point_bytes;
    let needed = header.points as u64 * point_bytes as u64;
    if data_bytes < needed {
        return Err(Error::format(
            name,
            format!(
                "binary data: the header's POINTS {} x {point_bytes} bytes per point needs {needed} bytes, \
                 found {data_bytes} bytes after the header",
                header.points
            ),
        ));
    }
    let kept = kept_fields(header)?;
    let mut points = Vec::with_capacity(header.points);
    let records_per_chunk = (CHUNK_BYTES / point_bytes.max(1)).max(1);
    let mut buf = vec![0u8; records_per_chunk * point_bytes];
    while points.len() < header.points {
        let k = records_per_chunk.min(header.points - points.len());
        let chunk = buf.get_mut(..k * point_bytes).ok_or_else(|| corrupt("chunk"))?;
        let at_byte = header.header_bytes + (points.len() * point_bytes) as u64;
        read_exact(&mut reader, chunk, name, "binary point records", at_byte)?;
        for record in chunk.chunks_exact(point_bytes) {
            let mut values = [0f32; 4];
            for (value, field) in values.iter_mut().zip(kept) {
                let bytes = record.get(field.offset..).ok_or_else(|| corrupt(&field.name))?;
                *value = field.scalar.decode(bytes).ok_or_else(|| corrupt(&field.name))?;
            }
            points.push(point_from(values));
        }
    }
    check_zero_padding(&mut reader, data_bytes - needed, header, name)?;
    Ok(cloud_of(points, header))
}

/// Trailing bytes of at least one record must be zeros; otherwise the header's POINTS is short.
fn check_zero_padding(reader: &mut impl Read, trailing: u64, header: &Header, name: &Path) -> Result<()> {
    if trailing < header.point_bytes as u64 {
        return Ok(());
    }
    let mut buf = vec![0u8; CHUNK_BYTES];
    let mut left = trailing;
    while left > 0 {
        let k = (CHUNK_BYTES as u64).min(left) as usize;
        let chunk = buf.get_mut(..k).ok_or_else(|| corrupt("padding chunk"))?;
        read_exact(reader, chunk, name, "the bytes after the points", header.header_bytes)?;
        if chunk.iter().any(|&b| b != 0) {
            let needed = header.points as u64 * header.point_bytes as u64;
            return Err(Error::format(
                name,
                format!(
                    "binary data: the header's POINTS {} x {} bytes per point gives {needed} bytes, found \
                     {} bytes whose last {trailing} are not zero padding: the header's point count \
                     disagrees with the data",
                    header.points,
                    header.point_bytes,
                    needed + trailing
                ),
            ));
        }
        left -= k as u64;
    }
    Ok(())
}

/// `DATA binary_compressed`: sizes, then LZF data holding each field's values for all points
/// together, field after field in header order.
pub(super) fn decode_compressed(
    mut reader: impl Read,
    header: &Header,
    data_bytes: u64,
    name: &Path,
) -> Result<PointCloud> {
    let mut sizes = [0u8; 8];
    read_exact(&mut reader, &mut sizes, name, "the binary_compressed sizes", header.header_bytes)?;
    let [c0, c1, c2, c3, u0, u1, u2, u3] = sizes;
    let compressed = u64::from(u32::from_le_bytes([c0, c1, c2, c3]));
    let uncompressed = u64::from(u32::from_le_bytes([u0, u1, u2, u3]));
    let needed = header.points as u64 * header.point_bytes as u64;
    if uncompressed != needed {
        return Err(Error::format(
            name,
            format!(
                "binary_compressed: the header's POINTS {} x {} bytes per point needs {needed} bytes \
                 uncompressed, the data says {uncompressed}",
                header.points, header.point_bytes
            ),
        ));
    }
    let available = data_bytes.saturating_sub(8);
    if compressed > available {
        return Err(Error::format(
            name,
            format!("binary_compressed: {compressed} compressed bytes expected, found {available}"),
        ));
    }
    if needed > compressed * lzf::MAX_EXPANSION {
        return Err(Error::format(
            name,
            format!(
                "binary_compressed: {compressed} compressed bytes cannot expand to {needed} bytes (LZF \
                 expands at most {}x)",
                lzf::MAX_EXPANSION
            ),
        ));
    }
    if needed > MAX_DECOMPRESSED_BYTES {
        return Err(Error::TooLarge {
            path: name.to_path_buf(),
            what: format!("{needed} bytes of decompressed point data, more than {MAX_DECOMPRESSED_BYTES}"),
        });
    }
    let mut packed = vec![0u8; compressed as usize];
    read_exact(&mut reader, &mut packed, name, "the LZF data", header.header_bytes + 8)?;
    let data = lzf::decompress(&packed, needed as usize).map_err(|what| Error::format(name, what))?;
    drop(packed);

    let kept = kept_fields(header)?;
    // Field `f`'s values start after all points' values of the fields before it.
    let bases = kept.map(|f| f.offset * header.points);
    let mut points = Vec::with_capacity(header.points);
    for i in 0..header.points {
        let mut values = [0f32; 4];
        for ((value, field), base) in values.iter_mut().zip(kept).zip(bases) {
            let bytes = data.get(base + i * field.scalar.bytes()..).ok_or_else(|| corrupt(&field.name))?;
            *value = field.scalar.decode(bytes).ok_or_else(|| corrupt(&field.name))?;
        }
        points.push(point_from(values));
    }
    Ok(cloud_of(points, header))
}

/// `DATA ascii`: one point per line, `values_per_point` numbers separated by white space.
pub(super) fn decode_ascii(
    mut reader: impl BufRead,
    header: &Header,
    data_bytes: u64,
    name: &Path,
) -> Result<PointCloud> {
    let kept = kept_fields(header)?;
    let per_point = header.values_per_point;
    // Each value takes at least 2 bytes (a digit and a separator): never reserve more than that.
    let most_points = data_bytes / (2 * per_point as u64).max(1);
    let mut points = Vec::with_capacity(header.points.min(most_points as usize));
    let mut line_no = header.header_lines;
    let mut line = Vec::new();
    while points.len() < header.points {
        if !next_line(&mut reader, &mut line, &mut line_no, name)? {
            return Err(Error::format(
                name,
                format!(
                    "ascii data: the header's POINTS is {} but the data ends after {} points (line {line_no})",
                    header.points,
                    points.len()
                ),
            ));
        }
        let text = std::str::from_utf8(&line)
            .map_err(|_| Error::format(name, format!("line {line_no}: not text")))?;
        if text.trim().is_empty() {
            continue;
        }
        let mut values = [0f32; 4];
        let mut found = 0usize;
        for (index, token) in text.split_ascii_whitespace().enumerate() {
            found += 1;
            for ((value, field), required) in values.iter_mut().zip(kept).zip(REQUIRED_FIELDS) {
                if field.value_index == index {
                    *value = token.parse().map_err(|_| {
                        Error::format(
                            name,
                            format!("line {line_no}, field '{required}': cannot read '{token}' as a number"),
                        )
                    })?;
                }
            }
        }
        if found != per_point {
            return Err(Error::format(
                name,
                format!(
                    "line {line_no}: {found} values, expected {per_point} ({})",
                    header.fields.iter().map(|f| f.name.as_str()).collect::<Vec<_>>().join(" ")
                ),
            ));
        }
        points.push(point_from(values));
    }
    while next_line(&mut reader, &mut line, &mut line_no, name)? {
        if !line.iter().all(u8::is_ascii_whitespace) {
            return Err(Error::format(
                name,
                format!(
                    "line {line_no}: more point lines than the header's POINTS {}: the header's point \
                     count disagrees with the data",
                    header.points
                ),
            ));
        }
    }
    Ok(cloud_of(points, header))
}

/// Reads the next line into `line` (false at the end of the input), counting lines.
fn next_line(
    reader: &mut impl BufRead,
    line: &mut Vec<u8>,
    line_no: &mut usize,
    name: &Path,
) -> Result<bool> {
    line.clear();
    let n =
        reader.by_ref().take(MAX_ASCII_LINE_BYTES).read_until(b'\n', line).map_err(|e| Error::io(name, e))?;
    if n == 0 {
        return Ok(false);
    }
    *line_no += 1;
    if n as u64 == MAX_ASCII_LINE_BYTES && line.last() != Some(&b'\n') {
        return Err(Error::format(name, format!("line {line_no}: longer than {MAX_ASCII_LINE_BYTES} bytes")));
    }
    Ok(true)
}
