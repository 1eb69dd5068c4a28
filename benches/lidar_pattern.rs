//! A synthetic spinning-LiDAR sweep: a realistic spatial pattern for benchmarks.
//!
//! Beams at fixed elevations (like a 32-beam HDL-32E: −30.7° to +10.7°) rotate about the
//! sensor's z axis; each firing returns one point per beam, in firing order (azimuth-major,
//! as the sensors deliver them). A downward beam hits flat ground `sensor_height_m` below
//! the sensor; an upward or grazing beam hits a "building" 8 to 80 m away. Ranges and angles
//! carry a little deterministic noise, so pillars hold uneven numbers of points.

use lidar2map::points::Point;

/// Elevation of the lowest beam, degrees.
const LOWEST_BEAM_DEG: f32 = -30.67;
/// Elevation of the highest beam, degrees.
const HIGHEST_BEAM_DEG: f32 = 10.67;
/// Returns beyond this range are lost, metres.
const MAX_RANGE_M: f32 = 100.0;

/// `num_points` points of a `beams`-beam LiDAR mounted `sensor_height_m` above flat ground,
/// in the sensor frame; `seed` varies the noise and the buildings.
pub fn spinning_lidar_sweep(num_points: usize, beams: usize, sensor_height_m: f32, seed: u64) -> Vec<Point> {
    let beams = beams.max(1);
    let firings = num_points.div_ceil(beams);
    let mut rng = SplitMix64(seed);
    let mut points = Vec::with_capacity(num_points);
    // Buildings: the range of an upward beam changes every few degrees of azimuth.
    let sectors = 90;
    let wall_range_m: Vec<f32> = (0..sectors).map(|_| 8.0 + 72.0 * rng.unit()).collect();
    'firings: for f in 0..firings {
        let azimuth_rad = std::f32::consts::TAU * (f as f32 + 0.1 * rng.unit()) / firings as f32;
        let (sin_a, cos_a) = azimuth_rad.sin_cos();
        let wall_m = wall_range_m[(f * sectors / firings).min(sectors - 1)];
        for b in 0..beams {
            if points.len() == num_points {
                break 'firings;
            }
            let t = if beams == 1 { 0.0 } else { b as f32 / (beams - 1) as f32 };
            let elevation_rad = (LOWEST_BEAM_DEG + t * (HIGHEST_BEAM_DEG - LOWEST_BEAM_DEG)).to_radians();
            let (sin_e, cos_e) = elevation_rad.sin_cos();
            let ground_m = if sin_e < -1e-3 { sensor_height_m / -sin_e } else { f32::INFINITY };
            let range_m =
                (ground_m.min(wall_m / cos_e.max(1e-3)) * (1.0 + 0.01 * (rng.unit() - 0.5))).min(MAX_RANGE_M);
            points.push(Point {
                x_m: range_m * cos_e * cos_a,
                y_m: range_m * cos_e * sin_a,
                z_m: range_m * sin_e,
                intensity: (255.0 * rng.unit()).floor(),
                time_lag_s: 0.0,
            });
        }
    }
    points
}

/// A small deterministic generator (SplitMix64), so benchmarks need no `rand`.
#[derive(Debug)]
struct SplitMix64(u64);

impl SplitMix64 {
    /// A uniform number in [0, 1).
    fn unit(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 40) as f32 / (1u64 << 24) as f32
    }
}
