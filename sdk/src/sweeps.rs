//! Multi-sweep accumulation: several LiDAR sweeps moved into the keyframe's ego frame.
//!
//! The reference (HDMapNet / LiDAR2Map, after the nuScenes devkit) feeds the model the
//! keyframe's sweep plus the earlier ones ([`SweepSpec::sweeps`] in all, 3 in the reference),
//! every point expressed in the keyframe's ego frame with its time lag as the fifth channel.
//!
//! For each sweep `s` (keyframe `k` first):
//! 1. points with a non-finite x, y, z or intensity (or that overflow when moved) are dropped
//!    ([`AccumulationStats::dropped_non_finite`]);
//! 2. points near the sensor (the vehicle's own body) are dropped
//!    ([`AccumulationStats::dropped_near_sensor`]): *near* means `|x| < d` **and** `|y| < d`
//!    in the sensor frame, `d` = [`SweepSpec::min_distance_m`] — the nuScenes devkit's
//!    `remove_close`, which the reference uses (a square in the sensor's xy plane, z ignored);
//! 3. the others are moved by `ego_from_world(k) · world_from_ego(s) · ego_from_sensor(s)`;
//! 4. their `time_lag_s` becomes `timestamp(k) − timestamp(s)` (0 for the keyframe); the input
//!    points' own `time_lag_s` is ignored.
//!
//! Points are appended keyframe first, then older and older sweeps. All of them are kept: the
//! model's point budget ([`SweepSpec::max_points`]) is applied afterwards, on the model's grid,
//! by [`crate::points::budget::fit_to_budget`].
//!
//! # Precision
//! The combined transform of each sweep is composed once in f64 (world coordinates are in the
//! kilometres, where f32 has only millimetres), which cancels the large world translation; the
//! resulting keyframe-ego-from-sensor transform (translations of metres) is then applied to
//! each point in f32.

use crate::error::{Error, Result};
use crate::model_meta::SweepSpec;
use crate::points::Point;
use crate::pose::Pose;

/// One LiDAR sweep with its calibration, pose and time.
#[derive(Clone, Copy, Debug)]
pub struct Sweep<'a> {
    /// The points, in the sensor frame (`time_lag_s` ignored).
    pub points_in_sensor: &'a [Point],
    /// The LiDAR's extrinsic calibration (nuScenes `calibrated_sensor`, `lidar2ego`).
    pub ego_from_sensor: Pose,
    /// The vehicle pose at this sweep's time (nuScenes `ego_pose`, `ego2global`).
    pub world_from_ego: Pose,
    /// The sweep's timestamp, seconds.
    pub timestamp_s: f64,
}

/// Counts of what happened to the input points.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AccumulationStats {
    /// Sweeps used (at most [`SweepSpec::sweeps`]).
    pub sweeps_used: usize,
    /// Points in the sweeps used.
    pub points_read: usize,
    /// Points dropped as near the sensor.
    pub dropped_near_sensor: usize,
    /// Points dropped for a NaN or infinite channel (before or after the transform).
    pub dropped_non_finite: usize,
}

/// Accumulated points in the keyframe's ego frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Accumulated {
    /// The points, keyframe's sweep first, then older sweeps; `time_lag_s` set.
    pub points_in_ego: Vec<Point>,
    /// What happened to the input points.
    pub stats: AccumulationStats,
}

/// Accumulates `sweeps` (the keyframe first, then earlier sweeps, newest to oldest) into the
/// keyframe's ego frame, following `spec`. Only the first `spec.sweeps` sweeps are used when
/// more are given; fewer are fine (the start of a log).
///
/// Errors ([`Error::InvalidArgument`]): no sweep; a `spec` with zero sweeps or points, or a
/// negative or non-finite distance; a non-finite timestamp or pose; a sweep newer than the
/// one before it (out of order).
pub fn accumulate_sweeps(sweeps: &[Sweep<'_>], spec: &SweepSpec) -> Result<Accumulated> {
    let mut out = Accumulated::default();
    accumulate_sweeps_into(sweeps, spec, &mut out)?;
    Ok(out)
}

/// As [`accumulate_sweeps`], reusing the buffer of `out` (cleared first; left empty on error).
pub fn accumulate_sweeps_into(sweeps: &[Sweep<'_>], spec: &SweepSpec, out: &mut Accumulated) -> Result<()> {
    out.points_in_ego.clear();
    out.stats = AccumulationStats::default();
    validate_spec(spec)?;
    let used = sweeps.get(..(spec.sweeps as usize).min(sweeps.len())).unwrap_or_default();
    let Some(key) = used.first() else {
        return Err(Error::InvalidArgument("accumulate_sweeps: no sweep given (need the keyframe's)".into()));
    };
    // Check everything before touching a point, so an error leaves `out` empty.
    let mut transforms = Vec::with_capacity(used.len());
    for (i, sweep) in used.iter().enumerate() {
        if !sweep.timestamp_s.is_finite() {
            return Err(Error::InvalidArgument(format!(
                "sweep {i}: timestamp_s is not finite ({})",
                sweep.timestamp_s
            )));
        }
        if let Some(newer) = i.checked_sub(1).and_then(|j| used.get(j)) {
            if sweep.timestamp_s > newer.timestamp_s {
                return Err(Error::InvalidArgument(format!(
                    "sweep {i} (t = {} s) is newer than sweep {} (t = {} s): give the keyframe first, \
                     then earlier sweeps, newest to oldest",
                    sweep.timestamp_s,
                    i - 1,
                    newer.timestamp_s
                )));
            }
        }
        let key_ego_from_sensor =
            key.world_from_ego.inverse().then(&sweep.world_from_ego).then(&sweep.ego_from_sensor);
        let transform = RigidF32::from_pose(&key_ego_from_sensor).ok_or_else(|| {
            Error::InvalidArgument(format!(
                "sweep {i}: the pose or calibration is not finite (world_from_ego {:?}, ego_from_sensor {:?})",
                sweep.world_from_ego, sweep.ego_from_sensor
            ))
        })?;
        transforms.push((transform, (key.timestamp_s - sweep.timestamp_s) as f32));
    }

    let total: usize = used.iter().map(|s| s.points_in_sensor.len()).sum();
    out.points_in_ego.reserve(total);
    out.stats.sweeps_used = used.len();
    out.stats.points_read = total;
    let filter = Filter { min_distance_m: spec.min_distance_m };
    for (sweep, &(transform, time_lag_s)) in used.iter().zip(&transforms) {
        let (batches, rest) = sweep.points_in_sensor.as_chunks::<LANES>();
        for batch in batches {
            append_batch(batch, LANES, &transform, time_lag_s, &filter, out);
        }
        if !rest.is_empty() {
            let mut batch = [Point::default(); LANES];
            for (slot, p) in batch.iter_mut().zip(rest) {
                *slot = *p;
            }
            append_batch(&batch, rest.len(), &transform, time_lag_s, &filter, out);
        }
    }
    Ok(())
}

/// Points transformed together (one batch, vectorised by the compiler).
const LANES: usize = 8;

/// The per-point tests of [`accumulate_sweeps_into`].
#[derive(Clone, Copy, Debug)]
struct Filter {
    min_distance_m: f32,
}

/// Appends the first `live` points of `batch` that pass the filters, moved by `transform`.
#[inline(always)]
fn append_batch(
    batch: &[Point; LANES],
    live: usize,
    transform: &RigidF32,
    time_lag_s: f32,
    filter: &Filter,
    out: &mut Accumulated,
) {
    let d = filter.min_distance_m;
    let mut moved = [[0f32; 3]; LANES];
    let mut finite = [false; LANES];
    let mut near = [false; LANES];
    // Branch-free, lane by lane, so that it vectorises.
    for j in 0..LANES {
        let p = &batch[j];
        let q = transform.apply([p.x_m, p.y_m, p.z_m]);
        finite[j] = p.x_m.is_finite()
            & p.y_m.is_finite()
            & p.z_m.is_finite()
            & p.intensity.is_finite()
            & q[0].is_finite()
            & q[1].is_finite()
            & q[2].is_finite();
        near[j] = (p.x_m.abs() < d) & (p.y_m.abs() < d);
        moved[j] = q;
    }
    let stats = &mut out.stats;
    for j in 0..live.min(LANES) {
        if !finite[j] {
            stats.dropped_non_finite += 1;
        } else if near[j] {
            stats.dropped_near_sensor += 1;
        } else {
            let [x_m, y_m, z_m] = moved[j];
            out.points_in_ego.push(Point { x_m, y_m, z_m, intensity: batch[j].intensity, time_lag_s });
        }
    }
}

fn validate_spec(spec: &SweepSpec) -> Result<()> {
    if spec.sweeps == 0
        || spec.max_points == 0
        || !(spec.min_distance_m >= 0.0 && spec.min_distance_m.is_finite())
    {
        return Err(Error::InvalidArgument(format!(
            "sweep spec: expected sweeps >= 1, max_points >= 1 and a finite min_distance_m >= 0, found {spec:?}"
        )));
    }
    Ok(())
}

/// A rigid transform applied in f32: `p' = R p + t`.
#[derive(Clone, Copy, Debug)]
struct RigidF32 {
    rotation: [[f32; 3]; 3],
    translation_m: [f32; 3],
}

impl RigidF32 {
    /// The f32 form of `pose`, or `None` if any entry is not finite.
    fn from_pose(pose: &Pose) -> Option<Self> {
        let r = pose.0.rotation.to_rotation_matrix();
        let m = r.matrix();
        let t = pose.translation_m();
        let rotation = [
            [m[(0, 0)] as f32, m[(0, 1)] as f32, m[(0, 2)] as f32],
            [m[(1, 0)] as f32, m[(1, 1)] as f32, m[(1, 2)] as f32],
            [m[(2, 0)] as f32, m[(2, 1)] as f32, m[(2, 2)] as f32],
        ];
        let translation_m = [t[0] as f32, t[1] as f32, t[2] as f32];
        let finite = rotation.iter().flatten().chain(&translation_m).all(|v| v.is_finite());
        finite.then_some(RigidF32 { rotation, translation_m })
    }

    #[inline]
    fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let [r0, r1, r2] = self.rotation;
        let t = self.translation_m;
        [
            r0[0] * p[0] + r0[1] * p[1] + r0[2] * p[2] + t[0],
            r1[0] * p[0] + r1[1] * p[1] + r1[2] * p[2] + t[1],
            r2[0] * p[0] + r2[1] * p[1] + r2[2] * p[2] + t[2],
        ]
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::FRAC_PI_2;
    use std::path::Path;

    use super::*;
    use crate::grid::GridSpec;
    use crate::pillars::pillarize;
    use crate::test_data::shared_dir;

    fn pt(x_m: f32, y_m: f32, z_m: f32) -> Point {
        // A stale time lag that accumulation must overwrite.
        Point { x_m, y_m, z_m, intensity: 9.0, time_lag_s: 123.0 }
    }

    fn sweep(points: &[Point], world_from_ego: Pose, timestamp_s: f64) -> Sweep<'_> {
        Sweep { points_in_sensor: points, ego_from_sensor: Pose::identity(), world_from_ego, timestamp_s }
    }

    fn spec(sweeps: u32, max_points: u32) -> SweepSpec {
        SweepSpec { sweeps, min_distance_m: 2.2, max_points }
    }

    fn assert_point(p: &Point, xyz: [f32; 3], time_lag_s: f32) {
        let ok = (p.x_m - xyz[0]).abs() < 1e-5
            && (p.y_m - xyz[1]).abs() < 1e-5
            && (p.z_m - xyz[2]).abs() < 1e-5
            && (p.time_lag_s - time_lag_s).abs() < 1e-6;
        assert!(ok, "{p:?} != {xyz:?} lag {time_lag_s}");
    }

    #[test]
    fn pure_translation_between_sweeps() {
        let key_points = [pt(3.0, 0.0, 0.0)];
        let old_points = [pt(3.0, 0.0, 0.0), pt(0.0, 4.0, -1.0)];
        // The vehicle was 2 m further back (world x) 0.1 s earlier.
        let sweeps = [
            sweep(&key_points, Pose::from_xy_yaw(1010.0, 505.0, 0.0), 100.0),
            sweep(&old_points, Pose::from_xy_yaw(1008.0, 505.0, 0.0), 99.9),
        ];
        let acc = accumulate_sweeps(&sweeps, &SweepSpec::REFERENCE).unwrap();
        assert_eq!(acc.points_in_ego.len(), 3);
        assert_point(&acc.points_in_ego[0], [3.0, 0.0, 0.0], 0.0);
        assert_point(&acc.points_in_ego[1], [1.0, 0.0, 0.0], 0.1);
        assert_point(&acc.points_in_ego[2], [-2.0, 4.0, -1.0], 0.1);
        assert_eq!(acc.points_in_ego[2].intensity, 9.0);
        assert_eq!(acc.stats, AccumulationStats { sweeps_used: 2, points_read: 3, ..Default::default() });
    }

    #[test]
    fn ninety_degree_yaw_and_an_extrinsic() {
        // Keyframe: ego at the world origin heading world +y. Earlier sweep: heading world +x.
        // Its LiDAR sits 1 m forward and 2 m up, turned 90° left.
        let old_points = [pt(3.0, 1.0, 0.5)];
        let key = sweep(&[], Pose::from_xy_yaw(0.0, 0.0, FRAC_PI_2), 10.0);
        let old = Sweep {
            points_in_sensor: &old_points,
            ego_from_sensor: Pose(nalgebra::Isometry3::new(
                nalgebra::Vector3::new(1.0, 0.0, 2.0),
                nalgebra::Vector3::new(0.0, 0.0, FRAC_PI_2),
            )),
            world_from_ego: Pose::identity(),
            timestamp_s: 9.95,
        };
        let acc = accumulate_sweeps(&[key, old], &SweepSpec::REFERENCE).unwrap();
        // Sensor (3, 1, 0.5) -> old ego (1 - 1, 2 + 3... ) = (1 - 1.0, 3.0, 2.5) = (0, 3, 2.5)
        // = world (0, 3, 2.5) -> key ego: forward = world y = 3, left = -world x = 0.
        assert_eq!(acc.points_in_ego.len(), 1);
        assert_point(&acc.points_in_ego[0], [3.0, 0.0, 2.5], 0.05);
        // And the other way round: a point on the old ego's x axis.
        let old_points = [pt(5.0, 0.0, 0.0)];
        let acc = accumulate_sweeps(&[key, sweep(&old_points, Pose::identity(), 9.9)], &SweepSpec::REFERENCE)
            .unwrap();
        assert_point(&acc.points_in_ego[0], [0.0, -5.0, 0.0], 0.1);
    }

    #[test]
    fn near_sensor_points_are_dropped_in_the_sensor_frame() {
        let points = [
            pt(1.0, 1.0, 0.0),    // near
            pt(2.0, -2.0, 5.0),   // near: z is ignored
            pt(2.3, 0.0, 0.0),    // |x| >= 2.2
            pt(0.0, -2.2, 0.0),   // |y| = 2.2 is not nearer than 2.2
            pt(-1.0, 3.0, 0.0),   // |y| >= 2.2
            pt(-2.19, 2.19, 0.0), // near
        ];
        // The sensor sits 10 m ahead of the ego origin: the test happens before the transform.
        let s = Sweep {
            points_in_sensor: &points,
            ego_from_sensor: Pose::from_xy_yaw(10.0, 0.0, 0.0),
            world_from_ego: Pose::identity(),
            timestamp_s: 0.0,
        };
        let acc = accumulate_sweeps(&[s], &SweepSpec::REFERENCE).unwrap();
        assert_eq!(acc.stats.dropped_near_sensor, 3);
        let xs: Vec<f32> = acc.points_in_ego.iter().map(|p| p.x_m).collect();
        assert_eq!(xs, vec![12.3, 10.0, 9.0]);
        let none = SweepSpec { min_distance_m: 0.0, ..SweepSpec::REFERENCE };
        assert_eq!(accumulate_sweeps(&[s], &none).unwrap().points_in_ego.len(), 6);
    }

    #[test]
    fn every_point_is_kept_keyframe_first_and_only_spec_sweeps_are_used() {
        let key_points: Vec<_> = (0..5).map(|i| pt(10.0 + i as f32, 0.0, 0.0)).collect();
        let old_points: Vec<_> = (0..5).map(|i| pt(20.0 + i as f32, 0.0, 0.0)).collect();
        let oldest_points: Vec<_> = (0..5).map(|i| pt(30.0 + i as f32, 0.0, 0.0)).collect();
        let sweeps = [
            sweep(&key_points, Pose::identity(), 3.0),
            sweep(&old_points, Pose::identity(), 2.5),
            sweep(&oldest_points, Pose::identity(), 2.0),
        ];
        // A budget of 7 does not trim here (that is `points::budget`, on the model's grid).
        let acc = accumulate_sweeps(&sweeps, &spec(3, 7)).unwrap();
        let xs: Vec<f32> = acc.points_in_ego.iter().map(|p| p.x_m).collect();
        let want: Vec<f32> =
            [&key_points, &old_points, &oldest_points].iter().flat_map(|v| v.iter().map(|p| p.x_m)).collect();
        assert_eq!(xs, want);
        let lags: Vec<f32> = acc.points_in_ego.iter().map(|p| p.time_lag_s).collect();
        assert_eq!(lags, [[0.0; 5], [0.5; 5], [1.0; 5]].concat());
        assert_eq!(acc.stats.points_read, 15);
        // Only spec.sweeps sweeps are used.
        let acc = accumulate_sweeps(&sweeps, &spec(2, 100)).unwrap();
        assert_eq!((acc.points_in_ego.len(), acc.stats.sweeps_used, acc.stats.points_read), (10, 2, 10));
        assert!(acc.points_in_ego.iter().all(|p| p.x_m < 30.0));
    }

    #[test]
    fn bad_input_is_a_typed_error() {
        let points = [pt(10.0, 0.0, 0.0)];
        let e = accumulate_sweeps(&[], &SweepSpec::REFERENCE).unwrap_err();
        assert_eq!(e.code(), crate::ErrorCode::InvalidArgument);
        assert!(e.to_string().contains("no sweep"), "{e}");
        // Out of order: an earlier sweep newer than the keyframe.
        let sweeps = [sweep(&points, Pose::identity(), 1.0), sweep(&points, Pose::identity(), 1.05)];
        let e = accumulate_sweeps(&sweeps, &SweepSpec::REFERENCE).unwrap_err().to_string();
        assert!(e.contains("sweep 1") && e.contains("newer than sweep 0"), "{e}");
        let e = accumulate_sweeps(&[sweep(&points, Pose::identity(), f64::NAN)], &SweepSpec::REFERENCE)
            .unwrap_err()
            .to_string();
        assert!(e.contains("timestamp"), "{e}");
        let mut bad_pose = Pose::identity();
        bad_pose.0.translation.vector.x = f64::INFINITY;
        let e = accumulate_sweeps(
            &[sweep(&points, Pose::identity(), 1.0), sweep(&points, bad_pose, 0.9)],
            &spec(3, 10),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("sweep 1") && e.contains("not finite"), "{e}");
        for bad in [spec(0, 10), spec(3, 0), SweepSpec { min_distance_m: f32::NAN, ..SweepSpec::REFERENCE }] {
            let e =
                accumulate_sweeps(&[sweep(&points, Pose::identity(), 1.0)], &bad).unwrap_err().to_string();
            assert!(e.contains("sweep spec"), "{e}");
        }
        // Errors leave a reused buffer empty.
        let mut out =
            accumulate_sweeps(&[sweep(&points, Pose::identity(), 1.0)], &SweepSpec::REFERENCE).unwrap();
        assert!(accumulate_sweeps_into(&sweeps, &SweepSpec::REFERENCE, &mut out).is_err());
        assert!(out.points_in_ego.is_empty());
    }

    #[test]
    fn full_batches_and_the_remainder_keep_order_and_match_f64() {
        // 21 points: two full batches of 8 and a remainder of 5, with near and NaN points
        // among them.
        let points: Vec<Point> = (0..21)
            .map(|i| match i {
                3 | 17 => pt(0.5, -0.5, 1.0),
                9 | 20 => pt(f32::NAN, 1.0, 1.0),
                _ => pt(3.0 + i as f32, -2.5 * i as f32, 0.1 * i as f32),
            })
            .collect();
        let ego_from_sensor =
            Pose::from_translation_quaternion([0.9, 0.1, 1.8], [0.9, 0.05, -0.02, 0.4]).unwrap();
        let world_from_key = Pose::from_xy_yaw(2411.0, 1180.0, 2.1);
        let world_from_ego = Pose::from_xy_yaw(2409.5, 1181.0, 2.0);
        let key = Sweep {
            points_in_sensor: &[],
            ego_from_sensor,
            world_from_ego: world_from_key,
            timestamp_s: 5.0,
        };
        let old = Sweep { points_in_sensor: &points, ego_from_sensor, world_from_ego, timestamp_s: 4.9 };
        let acc = accumulate_sweeps(&[key, old], &SweepSpec::REFERENCE).unwrap();
        assert_eq!((acc.stats.dropped_near_sensor, acc.stats.dropped_non_finite), (2, 2));
        let want = world_from_key.inverse().then(&world_from_ego).then(&ego_from_sensor);
        let kept: Vec<&Point> = points.iter().filter(|p| p.x_m.is_finite() && p.x_m > 1.0).collect();
        assert_eq!(acc.points_in_ego.len(), kept.len());
        for (p, q) in kept.iter().zip(&acc.points_in_ego) {
            let w = want.transform_point([p.x_m as f64, p.y_m as f64, p.z_m as f64]);
            assert_point(q, [w[0] as f32, w[1] as f32, w[2] as f32], 0.1);
        }
    }

    #[test]
    fn non_finite_points_are_dropped_and_counted() {
        let points = [
            pt(f32::NAN, 5.0, 0.0),
            pt(5.0, 5.0, f32::INFINITY),
            Point { intensity: f32::NAN, ..pt(5.0, 5.0, 0.0) },
            pt(5.0, 5.0, 0.0),
        ];
        let acc = accumulate_sweeps(&[sweep(&points, Pose::identity(), 0.0)], &SweepSpec::REFERENCE).unwrap();
        assert_eq!(acc.stats.dropped_non_finite, 3);
        assert_eq!(acc.points_in_ego.len(), 1);
    }

    // --- The real nuScenes sweep ---

    /// The sample's LIDAR_TOP points (N x 5 little-endian f32: x, y, z, intensity, ring).
    fn read_nuscenes_bin(dir: &Path) -> Vec<Point> {
        let path = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| p.to_string_lossy().contains("LIDAR_TOP") && p.to_string_lossy().ends_with(".pcd.bin"))
            .unwrap();
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(bytes.len() % 20, 0);
        bytes
            .chunks_exact(20)
            .map(|r| {
                let f = |i: usize| f32::from_le_bytes(r[4 * i..4 * i + 4].try_into().unwrap());
                Point { x_m: f(0), y_m: f(1), z_m: f(2), intensity: f(3), time_lag_s: 0.0 }
            })
            .collect()
    }

    fn matrix(v: &serde_json::Value) -> Pose {
        let rows: [[f64; 4]; 4] = serde_json::from_value(v.clone()).unwrap();
        Pose::from_matrix_row_major(&rows).unwrap()
    }

    #[test]
    fn real_nuscenes_sweep_into_the_ego_frame() {
        let dir = shared_dir().join("data/nuscenes-sample");
        let points = read_nuscenes_bin(&dir);
        assert_eq!(points.len(), 34_688);
        // info.json was written by Python's json and holds bare `NaN`s (box velocities), which
        // strict JSON lacks.
        let text = std::fs::read_to_string(dir.join("info.json")).unwrap().replace("NaN", "null");
        let info: serde_json::Value = serde_json::from_str(&text).unwrap();
        let sample = &info["data_list"][0];
        let ego_from_sensor = matrix(&sample["lidar_points"]["lidar2ego"]);
        let world_from_ego = matrix(&sample["ego2global"]);
        let timestamp_s = sample["timestamp"].as_f64().unwrap();
        assert!(world_from_ego.translation_m()[1] > 1000.0, "world coordinates are in the kilometres");

        // The keyframe alone: exactly ego_from_sensor, checked point by point in f64.
        let key = Sweep { points_in_sensor: &points, ego_from_sensor, world_from_ego, timestamp_s };
        let acc = accumulate_sweeps(&[key], &SweepSpec::REFERENCE).unwrap();
        let s = acc.stats;
        assert_eq!(s.points_read, 34_688);
        assert_eq!(s.dropped_near_sensor, 8_526);
        assert_eq!(s.dropped_non_finite, 0);
        assert_eq!(acc.points_in_ego.len(), 34_688 - 8_526);
        let kept = points.iter().filter(|p| !(p.x_m.abs() < 2.2 && p.y_m.abs() < 2.2));
        let mut max_err = 0f64;
        for (p, q) in kept.zip(&acc.points_in_ego) {
            let want = ego_from_sensor.transform_point([p.x_m as f64, p.y_m as f64, p.z_m as f64]);
            for (w, g) in want.iter().zip([q.x_m, q.y_m, q.z_m]) {
                max_err = max_err.max((w - g as f64).abs());
            }
            assert_eq!((q.intensity, q.time_lag_s), (p.intensity, 0.0));
        }
        assert!(max_err < 2e-5, "max error {max_err} m");
        // The LiDAR is about 1.84 m above the ego origin (the ground): most returns are near z = 0.
        let mut z: Vec<f32> = acc.points_in_ego.iter().map(|p| p.z_m).collect();
        z.sort_by(f32::total_cmp);
        assert!(z[z.len() / 4].abs() < 0.5, "lower quartile of z {}", z[z.len() / 4]);

        // Three sweeps of the same cloud, the vehicle 1 m further back (along its heading) and
        // 50 ms earlier each time: sweep s lands shifted by -s m along the keyframe's x.
        let sweeps: Vec<Sweep<'_>> = (0..3)
            .map(|s| Sweep {
                points_in_sensor: &points,
                ego_from_sensor,
                world_from_ego: world_from_ego.then(&Pose::from_xy_yaw(-(s as f64), 0.0, 0.0)),
                timestamp_s: timestamp_s - 0.05 * s as f64,
            })
            .collect();
        let per_sweep = acc.points_in_ego.len();
        // Accumulation keeps every point, over the budget too (3 x 26,162 = 78,486 here).
        let all =
            accumulate_sweeps(&sweeps, &SweepSpec { max_points: 60_000, ..SweepSpec::REFERENCE }).unwrap();
        assert_eq!(all.points_in_ego.len(), 3 * per_sweep);
        let mut max_err = 0f32;
        for (i, q) in all.points_in_ego.iter().enumerate() {
            let (s, p) = (i / per_sweep, &acc.points_in_ego[i % per_sweep]);
            assert!((q.time_lag_s - 0.05 * s as f32).abs() < 1e-6);
            max_err = max_err.max((q.x_m - (p.x_m - s as f32)).abs());
            max_err = max_err.max((q.y_m - p.y_m).abs()).max((q.z_m - p.z_m).abs());
        }
        assert!(max_err < 5e-5, "max error {max_err} m");

        // And into pillars on the map-setting grid.
        let pillars = pillarize(&all.points_in_ego, &GridSpec::MAP_SETTING).unwrap();
        let ps = pillars.stats;
        assert_eq!(ps.points_in, 3 * per_sweep);
        assert_eq!(ps.kept + ps.dropped_outside_grid + ps.dropped_non_finite, 3 * per_sweep);
        assert!(ps.kept > 30_000 && ps.kept == pillars.num_points(), "{ps:?}");
        assert!(pillars.num_pillars > 5_000 && pillars.num_pillars < ps.kept, "{}", pillars.num_pillars);
        let lagged =
            (0..pillars.num_points()).filter(|&i| pillars.point_features(i).unwrap()[4] > 0.0).count();
        assert!(lagged > 0 && lagged < ps.kept);
    }
}
