//! The PCD v0.7 header: field layout, point count and data encoding.

use std::io::{BufRead, Read};
use std::path::Path;

use super::super::check_point_count;
use crate::{Error, Result};

/// Longest header the reader accepts, bytes (comments included).
const MAX_HEADER_BYTES: u64 = 1 << 20;
/// Longest record the reader accepts, bytes (sum of SIZE x COUNT over the fields).
const MAX_POINT_BYTES: usize = 1 << 16;
/// The fields every PCD must have, in the order [`Header::xyzi`] lists them.
pub(super) const REQUIRED_FIELDS: [&str; 4] = ["x", "y", "z", "intensity"];

/// How the points follow the header (`DATA` line).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Encoding {
    /// One point per text line, values separated by white space.
    Ascii,
    /// Packed little-endian records, one per point, fields in header order.
    Binary,
    /// u32 compressed size, u32 uncompressed size, LZF data; uncompressed, each field's values
    /// for all points are stored together (field after field).
    BinaryCompressed,
}

/// A scalar type (`TYPE` letter and `SIZE` in bytes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Scalar {
    F16,
    F32,
    F64,
    U8,
    U16,
    U32,
    U64,
    I8,
    I16,
    I32,
    I64,
}

impl Scalar {
    /// Size in bytes.
    pub(super) fn bytes(self) -> usize {
        match self {
            Scalar::U8 | Scalar::I8 => 1,
            Scalar::F16 | Scalar::U16 | Scalar::I16 => 2,
            Scalar::F32 | Scalar::U32 | Scalar::I32 => 4,
            Scalar::F64 | Scalar::U64 | Scalar::I64 => 8,
        }
    }

    /// The little-endian value at the start of `bytes`, as f32 (`None` if `bytes` is short).
    pub(super) fn decode(self, bytes: &[u8]) -> Option<f32> {
        Some(match self {
            Scalar::F16 => half::f16::from_le_bytes(*bytes.first_chunk()?).to_f32(),
            Scalar::F32 => f32::from_le_bytes(*bytes.first_chunk()?),
            Scalar::F64 => f64::from_le_bytes(*bytes.first_chunk()?) as f32,
            Scalar::U8 => f32::from(*bytes.first()?),
            Scalar::U16 => f32::from(u16::from_le_bytes(*bytes.first_chunk()?)),
            Scalar::U32 => u32::from_le_bytes(*bytes.first_chunk()?) as f32,
            Scalar::U64 => u64::from_le_bytes(*bytes.first_chunk()?) as f32,
            Scalar::I8 => f32::from(i8::from_le_bytes(*bytes.first_chunk()?)),
            Scalar::I16 => f32::from(i16::from_le_bytes(*bytes.first_chunk()?)),
            Scalar::I32 => i32::from_le_bytes(*bytes.first_chunk()?) as f32,
            Scalar::I64 => i64::from_le_bytes(*bytes.first_chunk()?) as f32,
        })
    }

    fn from_type_and_size(type_token: &str, size: usize, field: &str, name: &Path) -> Result<Self> {
        let scalar = match (type_token, size) {
            ("F", 2) => Some(Scalar::F16),
            ("F", 4) => Some(Scalar::F32),
            ("F", 8) => Some(Scalar::F64),
            ("U", 1) => Some(Scalar::U8),
            ("U", 2) => Some(Scalar::U16),
            ("U", 4) => Some(Scalar::U32),
            ("U", 8) => Some(Scalar::U64),
            ("I", 1) => Some(Scalar::I8),
            ("I", 2) => Some(Scalar::I16),
            ("I", 4) => Some(Scalar::I32),
            ("I", 8) => Some(Scalar::I64),
            ("F" | "U" | "I", _) => None,
            _ => {
                return Err(Error::format(
                    name,
                    format!("TYPE of field '{field}': unknown type '{type_token}' (expected F, U or I)"),
                ))
            }
        };
        scalar.ok_or_else(|| {
            let sizes = if type_token == "F" { "2, 4 or 8" } else { "1, 2, 4 or 8" };
            Error::format(
                name,
                format!("SIZE of field '{field}' (TYPE {type_token}): {size}, expected {sizes}"),
            )
        })
    }
}

/// One field (column) of a point record.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Field {
    /// The field's name (`_` for padding).
    pub(super) name: String,
    /// Its scalar type.
    pub(super) scalar: Scalar,
    /// Scalars per point (`COUNT`).
    pub(super) count: usize,
    /// Byte offset of the field inside a binary record.
    pub(super) offset: usize,
    /// Index of the field's first value among a point's ascii values.
    pub(super) value_index: usize,
}

/// A parsed PCD header.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Header {
    /// The fields, in file order.
    pub(super) fields: Vec<Field>,
    /// Bytes per binary record.
    pub(super) point_bytes: usize,
    /// Scalars per point (ascii values per line).
    pub(super) values_per_point: usize,
    /// Number of points (`POINTS`, equal to `WIDTH x HEIGHT`).
    pub(super) points: usize,
    /// How the data is stored.
    pub(super) encoding: Encoding,
    /// Bytes from the start of the file to the first data byte.
    pub(super) header_bytes: u64,
    /// Number of lines in the header (the first data line is `header_lines + 1`).
    pub(super) header_lines: usize,
    /// Indices into `fields` of x, y, z and intensity.
    pub(super) xyzi: [usize; 4],
}

/// The header's lines, as token lists, before they are checked against each other.
#[derive(Default)]
struct Lines {
    fields: Option<Vec<String>>,
    size: Option<Vec<String>>,
    type_: Option<Vec<String>>,
    count: Option<Vec<String>>,
    width: Option<u64>,
    height: Option<u64>,
    points: Option<u64>,
}

/// Reads the header from the start of `reader`, leaving it at the first data byte.
pub(super) fn read_header(reader: &mut impl BufRead, name: &Path) -> Result<Header> {
    let mut lines = Lines::default();
    let mut consumed = 0u64;
    let mut line_no = 0usize;
    let mut buf = Vec::new();
    loop {
        buf.clear();
        let limit = MAX_HEADER_BYTES - consumed;
        let n = reader.by_ref().take(limit).read_until(b'\n', &mut buf).map_err(|e| Error::io(name, e))?;
        if n == 0 {
            let what = if consumed == 0 {
                "empty file: no PCD header".to_string()
            } else if limit == 0 {
                format!("the PCD header is longer than {MAX_HEADER_BYTES} bytes without a DATA line")
            } else {
                format!("the PCD header ends after {line_no} lines without a DATA line")
            };
            return Err(Error::format(name, what));
        }
        consumed += n as u64;
        line_no += 1;
        let text = std::str::from_utf8(&buf)
            .map_err(|_| Error::format(name, format!("line {line_no}: not text, so not a PCD header")))?;
        let text = text.trim();
        if text.is_empty() || text.starts_with('#') {
            continue;
        }
        let mut tokens = text.split_ascii_whitespace();
        let keyword = tokens.next().unwrap_or_default().to_ascii_uppercase();
        let values: Vec<String> = tokens.map(str::to_owned).collect();
        let number = |values: &[String]| parse_count(values, &keyword, line_no, name);
        let slot = match keyword.as_str() {
            "VERSION" | "VIEWPOINT" => continue,
            "FIELDS" | "COLUMNS" => &mut lines.fields,
            "SIZE" => &mut lines.size,
            "TYPE" => &mut lines.type_,
            "COUNT" => &mut lines.count,
            "WIDTH" => {
                lines.width = Some(number(&values)?);
                continue;
            }
            "HEIGHT" => {
                lines.height = Some(number(&values)?);
                continue;
            }
            "POINTS" => {
                lines.points = Some(number(&values)?);
                continue;
            }
            "DATA" => {
                let encoding = match values.first().map(|v| v.to_ascii_lowercase()).as_deref() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary") => Encoding::Binary,
                    Some("binary_compressed") => Encoding::BinaryCompressed,
                    other => {
                        return Err(Error::format(
                            name,
                            format!(
                                "line {line_no}: DATA '{}': unknown encoding (expected ascii, binary or \
                                 binary_compressed)",
                                other.unwrap_or_default()
                            ),
                        ))
                    }
                };
                return lines.finish(encoding, consumed, line_no, name);
            }
            _ => {
                return Err(Error::format(
                    name,
                    format!(
                        "line {line_no}: unknown PCD header keyword '{keyword}', so not a PCD v0.7 header"
                    ),
                ))
            }
        };
        *slot = Some(values);
    }
}

fn parse_count(values: &[String], keyword: &str, line_no: usize, name: &Path) -> Result<u64> {
    match values {
        [v] => v.parse().map_err(|_| {
            Error::format(name, format!("line {line_no}: {keyword} '{v}' is not a non-negative whole number"))
        }),
        _ => Err(Error::format(
            name,
            format!("line {line_no}: {keyword} needs 1 value, found {}", values.len()),
        )),
    }
}

impl Lines {
    fn finish(
        self,
        encoding: Encoding,
        header_bytes: u64,
        header_lines: usize,
        name: &Path,
    ) -> Result<Header> {
        let missing = |what: &str| Error::format(name, format!("the PCD header has no {what} line"));
        let field_names = self.fields.ok_or_else(|| missing("FIELDS"))?;
        let sizes = self.size.ok_or_else(|| missing("SIZE"))?;
        let types = self.type_.ok_or_else(|| missing("TYPE"))?;
        let counts = self.count.unwrap_or_else(|| vec!["1".to_string(); field_names.len()]);
        for (keyword, list) in [("SIZE", &sizes), ("TYPE", &types), ("COUNT", &counts)] {
            if list.len() != field_names.len() {
                return Err(Error::format(
                    name,
                    format!(
                        "{keyword} has {} entries but FIELDS has {} ({})",
                        list.len(),
                        field_names.len(),
                        field_names.join(" ")
                    ),
                ));
            }
        }

        let mut fields = Vec::with_capacity(field_names.len());
        let (mut offset, mut value_index) = (0usize, 0usize);
        for (((field, size), type_token), count) in field_names.iter().zip(&sizes).zip(&types).zip(&counts) {
            let size: usize = size.parse().map_err(|_| {
                Error::format(name, format!("SIZE of field '{field}': '{size}' is not a number"))
            })?;
            let scalar = Scalar::from_type_and_size(&type_token.to_ascii_uppercase(), size, field, name)?;
            let count: usize = count.parse().ok().filter(|&c| c >= 1).ok_or_else(|| {
                Error::format(name, format!("COUNT of field '{field}': '{count}' is not a whole number >= 1"))
            })?;
            if field != "_" && fields.iter().any(|f: &Field| &f.name == field) {
                return Err(Error::format(name, format!("field '{field}' appears twice in FIELDS")));
            }
            fields.push(Field { name: field.clone(), scalar, count, offset, value_index });
            offset = count
                .checked_mul(size)
                .and_then(|b| b.checked_add(offset))
                .filter(|&b| b <= MAX_POINT_BYTES)
                .ok_or_else(|| {
                    Error::format(name, format!("a point record is larger than {MAX_POINT_BYTES} bytes"))
                })?;
            value_index += count;
        }

        let mut xyzi = [0usize; 4];
        for (slot, required) in xyzi.iter_mut().zip(REQUIRED_FIELDS) {
            let index = fields.iter().position(|f| f.name == required).ok_or_else(|| {
                Error::format(
                    name,
                    format!(
                        "missing field '{required}' (required: {}; the file has: {})",
                        REQUIRED_FIELDS.join(" "),
                        field_names.join(" ")
                    ),
                )
            })?;
            if let Some(f) = fields.get(index).filter(|f| f.count != 1) {
                return Err(Error::format(
                    name,
                    format!("field '{required}': COUNT {}, expected 1", f.count),
                ));
            }
            *slot = index;
        }

        let width = self.width.ok_or_else(|| missing("WIDTH"))?;
        let height = self.height.unwrap_or(1);
        let grid = width.checked_mul(height);
        let points = self
            .points
            .or(grid)
            .ok_or_else(|| Error::format(name, format!("WIDTH {width} x HEIGHT {height} overflows")))?;
        if grid != Some(points) {
            return Err(Error::format(
                name,
                format!("POINTS {points} disagrees with WIDTH x HEIGHT = {width} x {height}"),
            ));
        }
        let points = check_point_count(points, name, "the header's POINTS")?;
        Ok(Header {
            fields,
            point_bytes: offset,
            values_per_point: value_index,
            points,
            encoding,
            header_bytes,
            header_lines,
            xyzi,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Header> {
        read_header(&mut text.as_bytes(), Path::new("t.pcd"))
    }

    #[test]
    fn layout_of_mixed_fields() {
        let h = parse(
            "# .PCD v0.7\nVERSION 0.7\nFIELDS ring x _ y z intensity t\nSIZE 2 4 1 8 4 1 4\n\
             TYPE U F U F F U F\nCOUNT 1 1 3 1 1 1 1\nWIDTH 5\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\n\
             POINTS 10\nDATA binary_compressed\n",
        )
        .unwrap();
        assert_eq!(h.encoding, Encoding::BinaryCompressed);
        assert_eq!(h.points, 10);
        assert_eq!(h.point_bytes, 2 + 4 + 3 + 8 + 4 + 1 + 4);
        assert_eq!(h.values_per_point, 9);
        assert_eq!(h.xyzi, [1, 3, 4, 5]);
        let y = &h.fields[3];
        assert_eq!((y.scalar, y.offset, y.value_index), (Scalar::F64, 9, 5));
        assert_eq!(h.header_lines, 11);
    }

    #[test]
    fn header_errors_name_the_problem() {
        let base = "FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nWIDTH 3\nPOINTS 3\nDATA ascii\n";
        assert!(parse(base).is_ok());
        let cases = [
            (base.replace("TYPE F F F F", "TYPE F F Q F"), "unknown type 'Q'"),
            (base.replace("SIZE 4 4 4 4", "SIZE 4 4 3 4"), "SIZE of field 'z' (TYPE F): 3"),
            (base.replace("SIZE 4 4 4 4", "SIZE 4 4 4"), "SIZE has 3 entries but FIELDS has 4"),
            (base.replace("POINTS 3", "POINTS 4"), "POINTS 4 disagrees with WIDTH x HEIGHT = 3 x 1"),
            (base.replace("DATA ascii", "DATA zip"), "DATA 'zip': unknown encoding"),
            (base.replace("FIELDS x y", "FIELDS x x"), "field 'x' appears twice"),
            (base.replace("WIDTH 3\n", ""), "no WIDTH line"),
            (base.replace("DATA ascii\n", ""), "without a DATA line"),
            (base.replace("WIDTH 3", "WIDTH -3"), "WIDTH '-3' is not a non-negative whole number"),
            (base.replace("WIDTH 3", "WIDTH 50000000").replace("POINTS 3", "POINTS 50000000"), "too large"),
            (format!("garbage\n{base}"), "unknown PCD header keyword 'GARBAGE'"),
            (String::new(), "empty file"),
        ];
        for (text, expected) in cases {
            let e = parse(&text).unwrap_err().to_string();
            assert!(e.contains(expected), "{e:?} lacks {expected:?}");
        }
    }
}
