//! Rigid poses and frames.
//!
//! Frames: `sensor` (the LiDAR's own), `ego` (the vehicle: x forward, y left, z up, on the
//! ground below the rear axle in nuScenes), `world` (the log's global / city frame).
//! A [`Pose`] named `a_from_b` maps coordinates in frame `b` to frame `a`:
//! `p_in_a = a_from_b * p_in_b`. nuScenes' `ego_pose` is `world_from_ego`, its
//! `calibrated_sensor` is `ego_from_sensor`; AV2's `city_SE3_egovehicle` is `world_from_ego`.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A rigid 3D transform `a_from_b` (f64 for world coordinates in the kilometres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose(pub Isometry3<f64>);

impl Pose {
    /// The identity.
    pub fn identity() -> Self {
        Pose(Isometry3::identity())
    }

    /// A pure translation (no rotation), metres.
    pub fn from_translation_m(translation_m: [f64; 3]) -> Self {
        Pose(Isometry3::translation(translation_m[0], translation_m[1], translation_m[2]))
    }

    /// From a translation in metres and a unit quaternion given as (w, x, y, z), the nuScenes
    /// and AV2 order. The quaternion is normalised; a zero or non-finite one is an error.
    pub fn from_translation_quaternion(translation_m: [f64; 3], wxyz: [f64; 4]) -> Result<Self> {
        let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
        let n = q.norm();
        if !(n.is_finite() && n > 1e-9) || translation_m.iter().any(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "pose: translation {translation_m:?} / quaternion (w, x, y, z) {wxyz:?} is not finite or is zero"
            )));
        }
        Ok(Pose(Isometry3::from_parts(
            Translation3::new(translation_m[0], translation_m[1], translation_m[2]),
            UnitQuaternion::from_quaternion(q),
        )))
    }

    /// From a planar position (metres) and heading (radians, counter-clockwise about z).
    pub fn from_xy_yaw(x_m: f64, y_m: f64, yaw_rad: f64) -> Self {
        Pose(Isometry3::new(Vector3::new(x_m, y_m, 0.0), Vector3::new(0.0, 0.0, yaw_rad)))
    }

    /// From a row-major 4 x 4 homogeneous matrix (as in mmdetection3d's info files).
    /// The rotation block is re-orthonormalised; a non-rigid matrix is an error.
    pub fn from_matrix_row_major(m: &[[f64; 4]; 4]) -> Result<Self> {
        let r = nalgebra::Matrix3::new(
            m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
        );
        let rot = nalgebra::Rotation3::from_matrix_eps(&r, 1e-9, 100, nalgebra::Rotation3::identity());
        if (rot.matrix() - r).abs().max() > 1e-3 || m[3] != [0.0, 0.0, 0.0, 1.0] {
            return Err(Error::InvalidArgument(format!("pose matrix is not a rigid transform: {m:?}")));
        }
        Ok(Pose(Isometry3::from_parts(
            Translation3::new(m[0][3], m[1][3], m[2][3]),
            UnitQuaternion::from_rotation_matrix(&rot),
        )))
    }

    /// `self * other`: with `self = a_from_b` and `other = b_from_c`, gives `a_from_c`.
    pub fn then(&self, other: &Pose) -> Pose {
        Pose(self.0 * other.0)
    }

    /// The inverse: `b_from_a` for `a_from_b`.
    pub fn inverse(&self) -> Pose {
        Pose(self.0.inverse())
    }

    /// Maps a point from frame `b` to frame `a`.
    pub fn transform_point(&self, p_in_b: [f64; 3]) -> [f64; 3] {
        let p = self.0 * Point3::new(p_in_b[0], p_in_b[1], p_in_b[2]);
        [p.x, p.y, p.z]
    }

    /// The row-major 4 x 4 homogeneous matrix of this transform (the inverse of
    /// [`Pose::from_matrix_row_major`]).
    pub fn to_matrix_row_major(&self) -> [[f64; 4]; 4] {
        let m = self.0.to_homogeneous();
        let mut out = [[0.0; 4]; 4];
        for (r, row) in out.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = m[(r, c)];
            }
        }
        out
    }

    /// The translation (metres) and the unit quaternion as (w, x, y, z), the inverse of
    /// [`Pose::from_translation_quaternion`].
    pub fn to_translation_quaternion(&self) -> ([f64; 3], [f64; 4]) {
        let q = self.0.rotation.quaternion();
        (self.translation_m(), [q.w, q.i, q.j, q.k])
    }

    /// The translation, metres.
    pub fn translation_m(&self) -> [f64; 3] {
        let t = self.0.translation.vector;
        [t.x, t.y, t.z]
    }

    /// The heading: the angle of the x axis projected onto the xy plane, radians.
    pub fn yaw_rad(&self) -> f64 {
        let x_axis = self.0.rotation * Vector3::x();
        x_axis.y.atan2(x_axis.x)
    }

    /// The planar (BEV) part of this pose: position in xy and yaw, dropping z, roll and pitch.
    pub fn to_bev(&self) -> BevPose {
        let t = self.translation_m();
        BevPose { x_m: t[0], y_m: t[1], yaw_rad: self.yaw_rad() }
    }
}

/// A planar pose in the BEV plane: `world_from_ego` restricted to x, y and yaw.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BevPose {
    /// x of the ego origin in the world frame, metres.
    pub x_m: f64,
    /// y of the ego origin in the world frame, metres.
    pub y_m: f64,
    /// Heading, radians, counter-clockwise from the world x axis.
    pub yaw_rad: f64,
}

impl BevPose {
    /// Maps an ego-frame (x, y) to the world frame.
    pub fn ego_to_world(&self, x_in_ego_m: f64, y_in_ego_m: f64) -> (f64, f64) {
        let (s, c) = self.yaw_rad.sin_cos();
        (self.x_m + c * x_in_ego_m - s * y_in_ego_m, self.y_m + s * x_in_ego_m + c * y_in_ego_m)
    }

    /// Maps a world-frame (x, y) to the ego frame.
    pub fn world_to_ego(&self, x_in_world_m: f64, y_in_world_m: f64) -> (f64, f64) {
        let (s, c) = self.yaw_rad.sin_cos();
        let (dx, dy) = (x_in_world_m - self.x_m, y_in_world_m - self.y_m);
        (c * dx + s * dy, -s * dx + c * dy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_and_invert() {
        let a = Pose::from_xy_yaw(10.0, -2.0, std::f64::consts::FRAC_PI_2);
        let p = a.transform_point([1.0, 0.0, 0.0]);
        assert!((p[0] - 10.0).abs() < 1e-12 && (p[1] + 1.0).abs() < 1e-12);
        let back = a.inverse().transform_point(p);
        assert!((back[0] - 1.0).abs() < 1e-12 && back[1].abs() < 1e-12);
        let bev = a.to_bev();
        assert!((bev.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let (x, y) = bev.ego_to_world(1.0, 0.0);
        assert!((x - 10.0).abs() < 1e-12 && (y + 1.0).abs() < 1e-12);
        let (u, v) = bev.world_to_ego(x, y);
        assert!((u - 1.0).abs() < 1e-12 && v.abs() < 1e-12);
    }

    #[test]
    fn matrix_and_quaternion_round_trip() {
        let a = Pose::from_translation_quaternion([1.0, -2.0, 0.5], [0.9, 0.1, -0.2, 0.3]).unwrap();
        let b = Pose::from_matrix_row_major(&a.to_matrix_row_major()).unwrap();
        let (t, q) = b.to_translation_quaternion();
        let c = Pose::from_translation_quaternion(t, q).unwrap();
        let p = [3.0, 4.0, -1.0];
        for other in [b, c] {
            let (u, v) = (a.transform_point(p), other.transform_point(p));
            assert!((0..3).all(|i| (u[i] - v[i]).abs() < 1e-8), "{u:?} vs {v:?}");
        }
        assert_eq!(a.to_matrix_row_major()[3], [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn bad_quaternion_is_an_error() {
        assert!(Pose::from_translation_quaternion([0.0; 3], [0.0; 4]).is_err());
        assert!(Pose::from_translation_quaternion([f64::NAN, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]).is_err());
    }
}
