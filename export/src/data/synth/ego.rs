//! The ego vehicle: its size, its sensor mounting (nuScenes conventions), the timeline of a
//! scene (20 Hz sweeps, 2 Hz keyframes) and the `world_from_ego` poses along its trajectory.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::actors::{ActorKind, ActorShape};
use super::crown::RoadSurface;
use super::geom2::V2;
use super::traffic::ActorState;
use lidar2map::pose::Pose;

/// nuScenes' ego car (a Renault Zoe): length, width, height, metres.
pub const EGO_SIZE_M: [f64; 3] = [4.08, 1.73, 1.56];
/// How far the car's box centre lies ahead of the ego origin (the rear axle), metres.
pub const CENTER_AHEAD_OF_ORIGIN_M: f64 = 1.3;
/// LiDAR sweeps per second.
pub const SWEEP_HZ: f64 = 20.0;
/// Sweeps per keyframe interval (keyframes at 2 Hz).
pub const SWEEPS_PER_KEYFRAME: usize = 10;
/// Sweeps recorded before the first keyframe, so that it has earlier sweeps to accumulate.
pub const PRE_ROLL_SWEEPS: usize = 9;

/// The ego's box, for the traffic simulation.
pub fn ego_shape() -> ActorShape {
    ActorShape {
        kind: ActorKind::Car,
        length_m: EGO_SIZE_M[0],
        width_m: EGO_SIZE_M[1],
        height_m: EGO_SIZE_M[2],
        rgb: [200, 200, 205],
        rgb2: [0, 0, 0],
    }
}

/// `ego_from_lidar` of LIDAR_TOP: 0.94 m ahead of the rear axle, 1.84 m up, yawed -90 deg
/// (sensor x = ego right, sensor y = ego forward), as in nuScenes' calibrated_sensor.
pub fn ego_from_lidar() -> Pose {
    ego_from_lidar_at(LIDAR_HEIGHT_M)
}

/// nuScenes' LIDAR_TOP mounting height above the ground, metres.
pub const LIDAR_HEIGHT_M: f64 = 1.84;

/// [`ego_from_lidar`] with the sensor `height_m` above the ground (the ego origin).
pub fn ego_from_lidar_at(height_m: f64) -> Pose {
    Pose(Isometry3::from_parts(
        Translation3::new(0.943, 0.0, height_m),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_2),
    ))
}

/// `world_from_ego` for an ego box state (origin on the ground below the rear axle).
pub fn world_from_ego(state: &ActorState) -> Pose {
    let (s, c) = state.yaw_rad.sin_cos();
    let x = state.pos.x - c * CENTER_AHEAD_OF_ORIGIN_M;
    let y = state.pos.y - s * CENTER_AHEAD_OF_ORIGIN_M;
    Pose::from_xy_yaw(x, y, state.yaw_rad)
}

/// [`world_from_ego`] on the road: the origin at the height of the road surface below it (a
/// crowned carriageway lifts the ego; the body stays level).
pub fn world_from_ego_on(state: &ActorState, surface: &RoadSurface) -> Pose {
    let flat = world_from_ego(state);
    let t = flat.translation_m();
    let z_m = surface.height_m(V2::new(t[0], t[1]));
    Pose(Isometry3::from_parts(Translation3::new(t[0], t[1], z_m), flat.0.rotation))
}

/// The sweep schedule of a scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Timeline {
    /// Keyframes in the scene.
    pub keyframes: usize,
}

impl Timeline {
    /// A timeline for a scene of `duration_s` (keyframes every 0.5 s, at least 1).
    pub fn for_duration(duration_s: f64) -> Self {
        let keyframes = ((duration_s * SWEEP_HZ / SWEEPS_PER_KEYFRAME as f64).floor() as usize).max(1);
        Timeline { keyframes }
    }

    /// Sweeps in the scene, pre-roll included.
    pub fn sweeps(&self) -> usize {
        PRE_ROLL_SWEEPS + (self.keyframes - 1) * SWEEPS_PER_KEYFRAME + 1
    }

    /// Time of sweep `k` relative to the first keyframe, seconds.
    pub fn time_s(&self, k: usize) -> f64 {
        (k as f64 - PRE_ROLL_SWEEPS as f64) / SWEEP_HZ
    }

    /// The keyframe index of sweep `k`, when it is one.
    pub fn keyframe_of(&self, k: usize) -> Option<usize> {
        let j = k.checked_sub(PRE_ROLL_SWEEPS)?;
        (j % SWEEPS_PER_KEYFRAME == 0).then_some(j / SWEEPS_PER_KEYFRAME)
    }

    /// The keyframe a sweep belongs to: the next keyframe at or after it.
    pub fn sample_of(&self, k: usize) -> usize {
        let j = k.saturating_sub(PRE_ROLL_SWEEPS);
        j.div_ceil(SWEEPS_PER_KEYFRAME).min(self.keyframes - 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::geom2::V2;

    #[test]
    fn timeline_and_mounting() {
        let t = Timeline::for_duration(20.0);
        assert_eq!(t.keyframes, 40);
        assert_eq!(t.sweeps(), 9 + 39 * 10 + 1);
        assert_eq!(t.keyframe_of(9), Some(0));
        assert_eq!(t.keyframe_of(19), Some(1));
        assert_eq!(t.keyframe_of(10), None);
        assert_eq!(t.sample_of(0), 0);
        assert_eq!(t.sample_of(10), 1);
        assert!((t.time_s(19) - 0.5).abs() < 1e-12);
        // Sensor x is the ego's right, sensor y its forward axis.
        let m = ego_from_lidar();
        let x = m.transform_point([1.0, 0.0, 0.0]);
        let y = m.transform_point([0.0, 1.0, 0.0]);
        assert!((x[1] + 1.0).abs() < 1e-9 && (y[0] - 0.943 - 1.0).abs() < 1e-9);
        let p = world_from_ego(&ActorState { pos: V2::new(10.0, 5.0), yaw_rad: 0.0, speed_mps: 0.0 });
        assert!((p.translation_m()[0] - (10.0 - CENTER_AHEAD_OF_ORIGIN_M)).abs() < 1e-12);
    }
}
