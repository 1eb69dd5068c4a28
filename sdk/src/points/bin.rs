//! Headerless `.bin` sweeps: nuScenes (N x 5 f32) and KITTI (N x 4 f32), little-endian.

use std::io::Read;
use std::path::Path;

use super::intensity::{full_scale_by_range, FULL_SCALE_U8};
use super::io::{open, read_exact, CHUNK_BYTES};
use super::{check_point_count, Point, PointCloud};
use crate::{Error, Result};

/// Reads a nuScenes `.pcd.bin` sweep: N records of 5 little-endian f32 (x, y, z in metres in
/// the LiDAR sensor frame, intensity 0..255, ring index). Fills [`PointCloud::ring`]; the
/// intensity is divided by 255 ([`super::intensity`]);
/// `time_lag_s` is 0. A point whose ring value is not a laser index (a whole number in
/// 0..=65535) is dropped and counted in [`PointCloud::dropped_points`]; a file where that is
/// so of most points is not a nuScenes sweep (a KITTI scan read as one, say) and is refused.
///
/// # Errors
/// [`Error::Format`] for a 0-byte file ("no points"), a size that is not a multiple of 20
/// bytes, or more than half of the points with a ring that is not a laser index (the message
/// gives the count and the first one); [`Error::TooLarge`] above
/// [`super::MAX_POINTS_PER_FILE`] points (checked from the size before reading);
/// [`Error::Io`].
pub fn read_nuscenes_bin(path: impl AsRef<Path>) -> Result<PointCloud> {
    let path = path.as_ref();
    let (reader, len_bytes) = open(path)?;
    decode::<5>(reader, len_bytes, path)
}

/// [`read_nuscenes_bin`] on bytes already in memory; `name` labels error messages.
///
/// # Errors
/// As [`read_nuscenes_bin`], without [`Error::Io`].
pub fn parse_nuscenes_bin(bytes: &[u8], name: impl AsRef<Path>) -> Result<PointCloud> {
    decode::<5>(bytes, bytes.len() as u64, name.as_ref())
}

/// Reads a KITTI `.bin` scan: N records of 4 little-endian f32 (x, y, z in metres in the
/// Velodyne frame, reflectance 0..1). [`PointCloud::ring`] stays empty; `time_lag_s` is 0. A
/// scan whose intensities exceed 1 (another sensor's 0..255 in KITTI's layout) is divided by
/// its full scale by range ([`super::intensity`]).
///
/// # Errors
/// [`Error::Format`] for a 0-byte file ("no points") or a size that is not a multiple of 16
/// bytes; [`Error::TooLarge`] above [`super::MAX_POINTS_PER_FILE`] points (checked from the
/// size before reading); [`Error::Io`].
pub fn read_kitti_bin(path: impl AsRef<Path>) -> Result<PointCloud> {
    let path = path.as_ref();
    let (reader, len_bytes) = open(path)?;
    decode::<4>(reader, len_bytes, path)
}

/// [`read_kitti_bin`] on bytes already in memory; `name` labels error messages.
///
/// # Errors
/// As [`read_kitti_bin`], without [`Error::Io`].
pub fn parse_kitti_bin(bytes: &[u8], name: impl AsRef<Path>) -> Result<PointCloud> {
    decode::<4>(bytes, bytes.len() as u64, name.as_ref())
}

/// Decodes `len_bytes` of records of `F` f32 each (4: KITTI, 5: nuScenes with ring).
fn decode<const F: usize>(mut reader: impl Read, len_bytes: u64, name: &Path) -> Result<PointCloud> {
    let record_bytes = 4 * F;
    let layout = if F == 5 { "x, y, z, intensity, ring" } else { "x, y, z, intensity" };
    if len_bytes == 0 {
        return Err(Error::format(
            name,
            format!("no points: the file is empty (expected {record_bytes}-byte records of f32 {layout})"),
        ));
    }
    let left_over = len_bytes % record_bytes as u64;
    if left_over != 0 {
        return Err(Error::format(
            name,
            format!(
                "size {len_bytes} bytes is not a multiple of the {record_bytes}-byte record \
                 (f32 {layout}): {left_over} bytes left over"
            ),
        ));
    }
    let n = check_point_count(len_bytes / record_bytes as u64, name, "from the file size")?;

    let mut cloud = PointCloud {
        points: Vec::with_capacity(n),
        ring: if F == 5 { Vec::with_capacity(n) } else { Vec::new() },
        ..PointCloud::default()
    };
    // The first point whose ring is not a laser index: (index, value).
    let mut first_bad_ring: Option<(usize, f32)> = None;
    let records_per_chunk = CHUNK_BYTES / record_bytes;
    let mut buf = vec![0u8; records_per_chunk * record_bytes];
    let mut done = 0usize;
    while done < n {
        let k = records_per_chunk.min(n - done);
        let chunk = buf
            .get_mut(..k * record_bytes)
            .ok_or_else(|| Error::Internal("bin reader: chunk larger than its buffer".into()))?;
        let at_byte = (done * record_bytes) as u64;
        read_exact(&mut reader, chunk, name, "point records", at_byte)?;
        let (words, _) = chunk.as_chunks::<4>();
        let (records, _) = words.as_chunks::<F>();
        for (i, record) in records.iter().enumerate() {
            let values = record.map(f32::from_le_bytes);
            let [x_m, y_m, z_m, intensity, rest @ ..] = values.as_slice() else {
                return Err(Error::Internal(format!("bin reader: {F}-value record")));
            };
            if let Some(&ring) = rest.first() {
                match ring_index(ring) {
                    Some(laser) => cloud.ring.push(laser),
                    None => {
                        cloud.dropped_points += 1;
                        first_bad_ring.get_or_insert((done + i, ring));
                        continue;
                    }
                }
            }
            cloud.points.push(Point {
                x_m: *x_m,
                y_m: *y_m,
                z_m: *z_m,
                intensity: *intensity,
                time_lag_s: 0.0,
            });
        }
        done += k;
    }
    if let Some((point, ring)) = first_bad_ring.filter(|_| 2 * cloud.dropped_points > n) {
        return Err(Error::format(
            name,
            format!(
                "{} of {n} points have a ring value that is not a laser index (a whole number 0..=65535; \
                 first: point {point}: ring {ring}): not a nuScenes sweep (a KITTI scan read as nuScenes?)",
                cloud.dropped_points
            ),
        ));
    }
    let full_scale = if F == 5 { FULL_SCALE_U8 } else { full_scale_by_range(&cloud.points) };
    cloud.normalise_intensity(full_scale);
    Ok(cloud)
}

/// The laser index a ring stored as f32 holds: a whole number in 0..=65535.
fn ring_index(ring: f32) -> Option<u16> {
    (ring.fract() == 0.0 && (0.0..=f32::from(u16::MAX)).contains(&ring)).then_some(ring as u16)
}
