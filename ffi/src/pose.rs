//! Poses across the ABI: translation + quaternion, or a row-major 4 x 4 matrix.

use lidar2map::pose::Pose;

use crate::error::{FfiError, FfiResult};

/// A rigid pose `a_from_b`: translation in metres and a unit quaternion (w, x, y, z; normalised
/// by the library), the nuScenes / AV2 convention. For `world_from_ego`: nuScenes' `ego_pose`,
/// AV2's `city_SE3_egovehicle`.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct l2m_pose_t {
    /// Translation (x, y, z), metres.
    pub translation_m: [f64; 3],
    /// Rotation as a quaternion (w, x, y, z).
    pub rotation_wxyz: [f64; 4],
}

impl l2m_pose_t {
    /// The SDK pose.
    ///
    /// # Errors
    /// A non-finite translation or a zero or non-finite quaternion.
    pub(crate) fn to_pose(self) -> lidar2map::Result<Pose> {
        Pose::from_translation_quaternion(self.translation_m, self.rotation_wxyz)
    }
}

/// Reads a row-major 4 x 4 rigid transform (16 doubles).
///
/// # Safety
/// `matrix` must point to 16 readable doubles.
pub(crate) unsafe fn read_pose_matrix(matrix: *const f64, function: &str, argument: &str) -> FfiResult<Pose> {
    if matrix.is_null() {
        return Err(FfiError::null(function, argument));
    }
    // SAFETY: the caller guarantees 16 doubles.
    let v = unsafe { std::slice::from_raw_parts(matrix, 16) };
    let mut m = [[0f64; 4]; 4];
    for (row, values) in m.iter_mut().zip(v.chunks_exact(4)) {
        row.copy_from_slice(values);
    }
    Pose::from_matrix_row_major(&m).map_err(|e| FfiError::invalid(function, format!("`{argument}`: {e}")))
}
