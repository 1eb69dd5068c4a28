//! Argoverse 2 LiDAR sweeps: Arrow IPC files (Feather v2), usually LZ4-frame compressed.
//!
//! Columns used: `x`, `y`, `z` (f16 or f32, metres, ego frame), `intensity` (u8 or f32, on
//! 0..255: divided by 255, [`super::intensity`]),
//! `laser_number` (u8 or u16, optional: the ring). `offset_ns` (the point's time within the
//! sweep) is not read: a file is one sweep and gets `time_lag_s` 0.

use std::fs::File;
use std::io::{BufReader, Cursor, Read, Seek, SeekFrom};
use std::path::Path;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float16Type, Float32Type, UInt16Type, UInt8Type};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_ipc::reader::FileReader;
use arrow_schema::{DataType, Schema};

use super::intensity::FULL_SCALE_U8;
use super::io::CHUNK_BYTES;
use super::{check_point_count, Point, PointCloud, MAX_POINTS_PER_FILE};
use crate::{Error, Result};

/// Height of Argoverse 2's ego origin (the centre of the rear axle) above the road, metres:
/// AV2's files hold points in that frame, while `points_in_ego` (nuScenes' convention, the one
/// models are trained in) has its origin on the road. Measured on the log in `../shared/data`:
/// the median over its 2,706 poses of pose z minus the map's ground-height raster is 0.323 m,
/// and its ground returns near the ego lie at z ≈ -0.33 m. Add it to an AV2 file's z (an
/// `ego_from_sensor` of +this along z) when no log-specific value is known.
pub const AV2_EGO_ORIGIN_HEIGHT_M: f64 = 0.33;

/// The magic bytes at both ends of an Arrow IPC file.
const ARROW_MAGIC: &[u8; 6] = b"ARROW1";
/// Largest footer or record-batch message header accepted, bytes.
const MAX_METADATA_BYTES: u64 = 16 << 20;
/// The coordinate columns, in the order [`Point`] holds them.
const COORDINATES: [&str; 3] = ["x", "y", "z"];

/// Reads an Argoverse 2 LiDAR sweep (`sensors/lidar/<timestamp_ns>.feather`): points in the
/// ego-vehicle frame, [`PointCloud::ring`] = `laser_number` (empty if the column is absent),
/// `time_lag_s` 0. A file with no rows reads as an empty cloud.
///
/// The row count is summed from the file's record-batch headers, and checked against
/// [`MAX_POINTS_PER_FILE`], before any column is decompressed.
///
/// # Errors
/// [`Error::Format`] if the file is not an Arrow IPC file, lacks a column or has one of an
/// unexpected type (named, with expected vs found) or with nulls, or cannot be decoded
/// (including LZ4 data); [`Error::TooLarge`]; [`Error::Io`].
pub fn read_av2_feather(path: impl AsRef<Path>) -> Result<PointCloud> {
    let path = path.as_ref();
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let len_bytes = file.metadata().map_err(|e| Error::io(path, e))?.len();
    decode(BufReader::with_capacity(CHUNK_BYTES, file), len_bytes, path)
}

/// [`read_av2_feather`] on bytes already in memory; `name` labels error messages.
///
/// # Errors
/// As [`read_av2_feather`], without [`Error::Io`].
pub fn parse_av2_feather(bytes: &[u8], name: impl AsRef<Path>) -> Result<PointCloud> {
    decode(Cursor::new(bytes), bytes.len() as u64, name.as_ref())
}

fn decode<R: Read + Seek>(mut reader: R, len_bytes: u64, name: &Path) -> Result<PointCloud> {
    let (schema, rows) = survey(&mut reader, len_bytes, name)?;
    let rows = check_point_count(rows, name, "the record batches' row counts")?;

    let column = |column: &str,
                  expected: &str,
                  accepts: &dyn Fn(&DataType) -> bool|
     -> Result<Option<usize>> {
        match schema.index_of(column) {
            Err(_) => Ok(None),
            Ok(index) => {
                let found = schema.field(index).data_type();
                if accepts(found) {
                    Ok(Some(index))
                } else {
                    Err(Error::format(name, format!("column '{column}': type {found}, expected {expected}")))
                }
            }
        }
    };
    let required = |column_name: &str, expected: &str, accepts: &dyn Fn(&DataType) -> bool| {
        column(column_name, expected, accepts)?.ok_or_else(|| {
            let found: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
            Error::format(
                name,
                format!(
                    "missing column '{column_name}' (required: x y z intensity; the file has: {})",
                    found.join(" ")
                ),
            )
        })
    };
    let is_float = |t: &DataType| matches!(t, DataType::Float16 | DataType::Float32);
    let mut projection = Vec::with_capacity(5);
    for c in COORDINATES {
        projection.push(required(c, "Float16 or Float32", &is_float)?);
    }
    projection.push(required("intensity", "UInt8 or Float32", &|t| {
        matches!(t, DataType::UInt8 | DataType::Float32)
    })?);
    let ring_column =
        column("laser_number", "UInt8 or UInt16", &|t| matches!(t, DataType::UInt8 | DataType::UInt16))?;
    projection.extend(ring_column);

    reader.seek(SeekFrom::Start(0)).map_err(|e| Error::io(name, e))?;
    let batches = FileReader::try_new(reader, Some(projection)).map_err(|e| arrow_error(name, e))?;
    let mut cloud = PointCloud {
        points: Vec::with_capacity(rows),
        ring: if ring_column.is_some() { Vec::with_capacity(rows) } else { Vec::new() },
        ..PointCloud::default()
    };
    for batch in batches {
        let batch = batch.map_err(|e| arrow_error(name, e))?;
        if cloud.points.len() + batch.num_rows() > rows {
            return Err(Error::format(
                name,
                format!("the record batches hold more than the {rows} rows their headers state"),
            ));
        }
        push_batch(&batch, ring_column.is_some(), &mut cloud, name)?;
    }
    // Argoverse 2 stores intensity on 0..255 (u8; an f32 column on the same scale).
    cloud.normalise_intensity(FULL_SCALE_U8);
    Ok(cloud)
}

/// Appends one record batch's points (and rings when `with_ring`).
fn push_batch(batch: &RecordBatch, with_ring: bool, cloud: &mut PointCloud, name: &Path) -> Result<()> {
    let [x, y, z] = COORDINATES.map(|c| floats(batch, c, name));
    let (x, y, z) = (x?, y?, z?);
    let intensity = floats(batch, "intensity", name)?;
    let n = batch.num_rows();
    if [x.len(), y.len(), z.len(), intensity.len()].iter().any(|&len| len != n) {
        return Err(Error::format(name, format!("a record batch's columns are not all {n} rows long")));
    }
    let points = x.iter().zip(&y).zip(&z).zip(&intensity).map(|(((&x_m, &y_m), &z_m), &intensity)| Point {
        x_m,
        y_m,
        z_m,
        intensity,
        time_lag_s: 0.0,
    });
    cloud.points.extend(points);
    if with_ring {
        let ring = non_null(batch, "laser_number", name)?;
        if let Some(r) = ring.as_primitive_opt::<UInt8Type>() {
            cloud.ring.extend(r.values().iter().map(|&v| u16::from(v)));
        } else if let Some(r) = ring.as_primitive_opt::<UInt16Type>() {
            cloud.ring.extend(r.values().iter().copied());
        }
        if cloud.ring.len() != cloud.points.len() {
            return Err(Error::format(
                name,
                "column 'laser_number' is not as long as the others".to_string(),
            ));
        }
    }
    Ok(())
}

/// The batch's column `column` (without nulls).
fn non_null<'a>(batch: &'a RecordBatch, column: &str, name: &Path) -> Result<&'a ArrayRef> {
    let array = batch
        .column_by_name(column)
        .ok_or_else(|| Error::format(name, format!("a record batch lacks column '{column}'")))?;
    if array.null_count() > 0 {
        return Err(Error::format(name, format!("column '{column}': {} null values", array.null_count())));
    }
    Ok(array)
}

/// Column `column` as f32, from f16, f32 or u8.
fn floats(batch: &RecordBatch, column: &str, name: &Path) -> Result<Vec<f32>> {
    let array = non_null(batch, column, name)?;
    if let Some(a) = array.as_primitive_opt::<Float16Type>() {
        Ok(a.values().iter().map(|v| v.to_f32()).collect())
    } else if let Some(a) = array.as_primitive_opt::<Float32Type>() {
        Ok(a.values().to_vec())
    } else if let Some(a) = array.as_primitive_opt::<UInt8Type>() {
        Ok(a.values().iter().map(|&v| f32::from(v)).collect())
    } else {
        Err(Error::format(name, format!("column '{column}': type {}, not a number type", array.data_type())))
    }
}

fn arrow_error(name: &Path, e: arrow_schema::ArrowError) -> Error {
    Error::format(name, format!("Arrow IPC: {e}"))
}

/// Reads the footer: the schema and the total row count of the record batches, from their
/// message headers only (no column data is read).
fn survey(reader: &mut (impl Read + Seek), len_bytes: u64, name: &Path) -> Result<(Schema, u64)> {
    let not_arrow = |why: String| Error::format(name, format!("not an Arrow IPC file (Feather v2): {why}"));
    if len_bytes == 0 {
        return Err(not_arrow("the file is empty".into()));
    }
    // Magic, 2 bytes of padding, ... footer, footer length (i32), magic.
    let tail_bytes = 10u64;
    if len_bytes < 8 + tail_bytes {
        return Err(not_arrow(format!("{len_bytes} bytes is too short")));
    }
    let mut magic = [0u8; 6];
    read_at(reader, 0, &mut magic, name)?;
    if &magic != ARROW_MAGIC {
        return Err(not_arrow(format!("it starts with {magic:?}, not \"ARROW1\"")));
    }
    let mut tail = [0u8; 10];
    read_at(reader, len_bytes - tail_bytes, &mut tail, name)?;
    let [l0, l1, l2, l3, end_magic @ ..] = tail;
    if &end_magic != ARROW_MAGIC {
        return Err(not_arrow("it does not end with \"ARROW1\" (truncated?)".into()));
    }
    let footer_len = u64::try_from(i32::from_le_bytes([l0, l1, l2, l3])).unwrap_or(u64::MAX);
    if footer_len > len_bytes - 8 - tail_bytes || footer_len > MAX_METADATA_BYTES {
        return Err(not_arrow(format!("footer length {footer_len} does not fit the {len_bytes}-byte file")));
    }
    let mut footer_bytes = vec![0u8; footer_len as usize];
    read_at(reader, len_bytes - tail_bytes - footer_len, &mut footer_bytes, name)?;
    let footer = arrow_ipc::root_as_footer(&footer_bytes).map_err(|e| not_arrow(format!("footer: {e}")))?;
    let schema = footer.schema().ok_or_else(|| not_arrow("the footer has no schema".into()))?;
    let schema = arrow_ipc::convert::try_fb_to_schema(schema).map_err(|e| arrow_error(name, e))?;

    let mut rows = 0u64;
    for (i, block) in footer.recordBatches().into_iter().flatten().enumerate() {
        let offset = u64::try_from(block.offset()).ok();
        let meta_len = u64::try_from(block.metaDataLength()).ok();
        let body_len = u64::try_from(block.bodyLength()).ok();
        let end = offset
            .zip(meta_len)
            .zip(body_len)
            .and_then(|((o, m), b)| o.checked_add(m)?.checked_add(b).map(|end| (o, m, end)));
        let Some((offset, meta_len, _)) =
            end.filter(|&(_, m, end)| end <= len_bytes && m <= MAX_METADATA_BYTES)
        else {
            return Err(not_arrow(format!("record batch {i} lies outside the {len_bytes}-byte file")));
        };
        let mut meta = vec![0u8; meta_len as usize];
        read_at(reader, offset, &mut meta, name)?;
        // An encapsulated message: [0xFFFFFFFF] i32 length, then the flatbuffer.
        let flatbuffer = match meta.as_slice() {
            [0xff, 0xff, 0xff, 0xff, _, _, _, _, rest @ ..] => rest,
            [_, _, _, _, rest @ ..] => rest,
            _ => return Err(not_arrow(format!("record batch {i}: message header too short"))),
        };
        let message = arrow_ipc::root_as_message(flatbuffer)
            .map_err(|e| not_arrow(format!("record batch {i}: {e}")))?;
        let batch = message
            .header_as_record_batch()
            .ok_or_else(|| not_arrow(format!("block {i} is not a record batch")))?;
        let length = u64::try_from(batch.length())
            .map_err(|_| not_arrow(format!("record batch {i}: negative length {}", batch.length())))?;
        rows = rows.saturating_add(length);
        if rows > MAX_POINTS_PER_FILE {
            break; // check_point_count reports it.
        }
    }
    Ok((schema, rows))
}

fn read_at(reader: &mut (impl Read + Seek), at: u64, buf: &mut [u8], name: &Path) -> Result<()> {
    reader.seek(SeekFrom::Start(at)).map_err(|e| Error::io(name, e))?;
    super::io::read_exact(reader, buf, name, "Arrow IPC metadata", at)
}
