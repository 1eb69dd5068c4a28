//! Borrowed point buffers: the caller's memory, described by a stride and field offsets.

use std::ffi::c_void;

use lidar2map::points::Point;
use lidar2map::pose::Pose;

use crate::error::{FfiError, FfiResult};

/// A caller-owned array of points, read (never written or kept) during one call.
///
/// Point `i` starts at byte `i * stride_bytes` of `data`; each field is a native-endian IEEE
/// 754 `float` at its byte offset inside the point. No alignment is required. Extra bytes (e.g.
/// nuScenes' ring index) are ignored. For nuScenes `.pcd.bin` files (x, y, z, intensity, ring as
/// 5 floats): stride 20, offsets 0, 4, 8, 12, no time lag and intensity full scale 255.
///
/// The SDK reads intensity as reflectivity on 0..1: each intensity is divided by
/// `intensity_full_scale`, the value your sensor reports for full reflectivity (255 for
/// nuScenes and Argoverse 2, 1 for KITTI's 0..1, 65535 for 16-bit channels). It has no default:
/// 0 (a description that forgot it) is refused.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct l2m_point_buffer_t {
    /// The first point; must not be NULL.
    pub data: *const c_void,
    /// Number of points; must be at least 1.
    pub count: usize,
    /// Bytes from one point to the next; each field must fit inside it.
    pub stride_bytes: usize,
    /// Byte offset of x (metres).
    pub x_offset: usize,
    /// Byte offset of y (metres).
    pub y_offset: usize,
    /// Byte offset of z (metres).
    pub z_offset: usize,
    /// Byte offset of the intensity (as the sensor reports it; see `intensity_full_scale`).
    pub intensity_offset: usize,
    /// Byte offset of the time lag behind the keyframe (seconds), or a negative value when the
    /// points have none (all points then have lag 0: one sweep).
    pub time_lag_offset: isize,
    /// The stored intensity that means full reflectivity (255 for nuScenes and Argoverse 2,
    /// 1 for KITTI): intensities are divided by it. Must be finite and greater than 0.
    pub intensity_full_scale: f32,
}

/// A buffer description of `count` points with x, y, z, intensity as the first four floats of
/// each `stride_bytes`-byte point, no time lag, and intensities whose full reflectivity is
/// `intensity_full_scale` (255 for nuScenes `.pcd.bin` and Argoverse 2, 1 for KITTI).
#[no_mangle]
pub extern "C" fn l2m_point_buffer_xyzi(
    data: *const c_void,
    count: usize,
    stride_bytes: usize,
    intensity_full_scale: f32,
) -> l2m_point_buffer_t {
    l2m_point_buffer_t {
        data,
        count,
        stride_bytes,
        x_offset: 0,
        y_offset: 4,
        z_offset: 8,
        intensity_offset: 12,
        time_lag_offset: -1,
        intensity_full_scale,
    }
}

const FLOAT_BYTES: usize = std::mem::size_of::<f32>();

/// Copies the points out of the caller's buffer, moved into the ego frame by `ego_from_sensor`
/// when given.
///
/// # Errors
/// NULL data, zero points, a zero stride, a field that does not fit in the stride, or a buffer
/// size that overflows: [`FfiError`] naming the field.
///
/// # Safety
/// `buffer.data` must point to at least `(count - 1) * stride_bytes + (largest field offset + 4)`
/// readable bytes.
pub(crate) unsafe fn read_points(
    buffer: &l2m_point_buffer_t,
    ego_from_sensor: Option<&Pose>,
    function: &str,
) -> FfiResult<Vec<Point>> {
    if buffer.data.is_null() {
        return Err(FfiError::null(function, "points->data"));
    }
    if buffer.count == 0 {
        return Err(FfiError::invalid(function, "points->count is 0: expected at least 1 point"));
    }
    if buffer.stride_bytes == 0 {
        return Err(FfiError::invalid(function, "points->stride_bytes is 0"));
    }
    let full_scale = buffer.intensity_full_scale;
    if !(full_scale.is_finite() && full_scale > 0.0) {
        return Err(FfiError::invalid(
            function,
            format!(
                "points->intensity_full_scale is {full_scale}: expected the intensity your sensor reports \
                 for full reflectivity (255 for nuScenes and Argoverse 2, 1 for KITTI)"
            ),
        ));
    }
    let time_lag = usize::try_from(buffer.time_lag_offset).ok();
    let fields = [
        ("x_offset", Some(buffer.x_offset)),
        ("y_offset", Some(buffer.y_offset)),
        ("z_offset", Some(buffer.z_offset)),
        ("intensity_offset", Some(buffer.intensity_offset)),
        ("time_lag_offset", time_lag),
    ];
    let mut end = 0usize;
    for (name, offset) in fields {
        let Some(offset) = offset else { continue };
        let field_end = offset.saturating_add(FLOAT_BYTES);
        if field_end > buffer.stride_bytes {
            return Err(FfiError::invalid(
                function,
                format!(
                    "points->{name} {offset}: the 4-byte float ends at byte {field_end}, beyond points->stride_bytes {}",
                    buffer.stride_bytes
                ),
            ));
        }
        end = end.max(field_end);
    }
    let bytes_len = (buffer.count - 1)
        .checked_mul(buffer.stride_bytes)
        .and_then(|b| b.checked_add(end))
        .filter(|b| *b <= isize::MAX as usize)
        .ok_or_else(|| {
            FfiError::invalid(
                function,
                format!(
                    "points: {} points of {} bytes overflow the address space",
                    buffer.count, buffer.stride_bytes
                ),
            )
        })?;
    // SAFETY: the caller guarantees `bytes_len` readable bytes at `data` (u8 has no alignment).
    let bytes = unsafe { std::slice::from_raw_parts(buffer.data.cast::<u8>(), bytes_len) };
    let read = |at: usize| -> f32 {
        let mut b = [0u8; FLOAT_BYTES];
        if let Some(src) = bytes.get(at..at + FLOAT_BYTES) {
            b.copy_from_slice(src);
        }
        f32::from_ne_bytes(b)
    };
    let points = (0..buffer.count)
        .map(|i| {
            let base = i * buffer.stride_bytes;
            let (x, y, z) =
                (read(base + buffer.x_offset), read(base + buffer.y_offset), read(base + buffer.z_offset));
            let [x_m, y_m, z_m] = match ego_from_sensor {
                Some(pose) => pose.transform_point([x as f64, y as f64, z as f64]).map(|v| v as f32),
                None => [x, y, z],
            };
            Point {
                x_m,
                y_m,
                z_m,
                intensity: read(base + buffer.intensity_offset) / full_scale,
                time_lag_s: time_lag.map_or(0.0, |o| read(base + o)),
            }
        })
        .collect();
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strided_fields_are_read_and_checked() {
        // Two points of 6 floats: x y z i lag pad.
        let raw: [f32; 12] = [1.0, 2.0, 3.0, 4.0, 0.5, 9.0, 5.0, 6.0, 7.0, 8.0, 0.25, 9.0];
        let mut b = l2m_point_buffer_xyzi(raw.as_ptr().cast(), 2, 24, 1.0);
        b.time_lag_offset = 16;
        let p = unsafe { read_points(&b, None, "t") }.unwrap();
        assert_eq!(p[1], Point { x_m: 5.0, y_m: 6.0, z_m: 7.0, intensity: 8.0, time_lag_s: 0.25 });
        b.intensity_full_scale = 16.0;
        assert_eq!(unsafe { read_points(&b, None, "t") }.unwrap()[1].intensity, 0.5);
        for bad in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            b.intensity_full_scale = bad;
            let e = unsafe { read_points(&b, None, "t") }.unwrap_err();
            assert!(e.message.contains("intensity_full_scale") && e.message.contains("255"), "{}", e.message);
        }
        b.intensity_full_scale = 1.0;
        let shift = Pose::from_xy_yaw(10.0, 0.0, 0.0);
        let p = unsafe { read_points(&b, Some(&shift), "t") }.unwrap();
        assert_eq!(p[0].x_m, 11.0);
        b.stride_bytes = 16;
        let e = unsafe { read_points(&b, None, "t") }.unwrap_err();
        assert!(
            e.message.contains("time_lag_offset 16") && e.message.contains("stride_bytes 16"),
            "{}",
            e.message
        );
        b.count = 0;
        assert!(unsafe { read_points(&b, None, "t") }.unwrap_err().message.contains("count is 0"));
    }
}
