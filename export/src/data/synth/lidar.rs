//! A spinning LiDAR like nuScenes' LIDAR_TOP (Velodyne HDL-32E): 32 beams from +10.67 deg down
//! to -30.67 deg, 1,084 azimuth steps per revolution (0.332 deg, as counted in the real sweep in
//! `shared/data/nuscenes-sample`), 20 Hz, about 70 m range; range noise, dropout, and intensity
//! from the material with noise. Points are written in the SENSOR frame, ring 0 = lowest beam,
//! column by column (all rings of one azimuth, then the next), as in the nuScenes files.

use nalgebra::Matrix3;
use parry3d::math::Vector;
use rayon::prelude::*;

use super::material::Material;
use super::raycast::SceneView;
use super::rng::{hash2, normal_f32, unit_f32};
use lidar2map::pose::Pose;

/// The LiDAR model.
#[derive(Clone, Debug, PartialEq)]
pub struct LidarSpec {
    /// Beam elevations, degrees, ring 0 first (lowest).
    pub elevations_deg: Vec<f32>,
    /// Azimuth steps per revolution.
    pub azimuth_steps: usize,
    /// Largest range that returns, metres.
    pub max_range_m: f32,
    /// Returns nearer than this are dropped, metres.
    pub min_range_m: f32,
    /// Standard deviation of the range noise, metres.
    pub range_noise_m: f32,
    /// Base probability that a return is lost.
    pub dropout: f32,
}

impl LidarSpec {
    /// nuScenes LIDAR_TOP.
    pub fn nuscenes_top() -> Self {
        let (top, bottom) = (10.67f32, -30.67f32);
        let elevations_deg = (0..32).map(|r| bottom + (top - bottom) * r as f32 / 31.0).collect();
        LidarSpec {
            elevations_deg,
            azimuth_steps: 1084,
            max_range_m: 70.0,
            min_range_m: 0.5,
            range_noise_m: 0.02,
            dropout: 0.02,
        }
    }

    /// Rays per revolution.
    pub fn rays_per_sweep(&self) -> usize {
        self.elevations_deg.len() * self.azimuth_steps
    }
}

/// One simulated sweep.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sweep {
    /// Points in the sensor frame: x, y, z (metres), intensity (0..255), ring.
    pub points: Vec<[f32; 5]>,
    /// The object each point hit ([`super::mesh::NO_OBJECT`] for scenery).
    pub objects: Vec<u32>,
    /// Rays cast.
    pub rays: usize,
}

/// A rigid transform as f32 rotation rows and translation, for ray set-up.
#[derive(Clone, Copy, Debug)]
pub struct Frame32 {
    rot: [[f32; 3]; 3],
    origin: Vector,
}

impl Frame32 {
    /// From a `world_from_sensor` pose.
    pub fn new(world_from_sensor: &Pose) -> Self {
        let m: Matrix3<f64> = world_from_sensor.0.rotation.to_rotation_matrix().into_inner();
        let t = world_from_sensor.translation_m();
        let rot = [
            [m[(0, 0)] as f32, m[(0, 1)] as f32, m[(0, 2)] as f32],
            [m[(1, 0)] as f32, m[(1, 1)] as f32, m[(1, 2)] as f32],
            [m[(2, 0)] as f32, m[(2, 1)] as f32, m[(2, 2)] as f32],
        ];
        Frame32 { rot, origin: Vector::new(t[0] as f32, t[1] as f32, t[2] as f32) }
    }

    /// The frame's origin in the world.
    pub fn origin(&self) -> Vector {
        self.origin
    }

    /// Rotates a sensor-frame direction into the world frame.
    pub fn rotate(&self, d: [f32; 3]) -> Vector {
        let r = &self.rot;
        Vector::new(
            r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
            r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
            r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
        )
    }
}

/// The intensity a return of `material` (camera colour `rgb`) gives at incidence cosine `cos_i`.
pub fn intensity(material: Material, rgb: [u8; 3], cos_i: f32, noise: f32) -> f32 {
    let mut refl = material.reflectivity();
    if matches!(material, Material::Wall | Material::CarPaint | Material::Cloth) {
        let lum = (0.3 * rgb[0] as f32 + 0.59 * rgb[1] as f32 + 0.11 * rgb[2] as f32) / 255.0;
        refl *= 0.5 + lum;
    }
    let angle = if material.retro_reflective() { 0.85 + 0.15 * cos_i } else { 0.4 + 0.6 * cos_i.max(0.0) };
    (refl * angle * (1.0 + material.reflectivity_spread() * noise)).round().clamp(0.0, 255.0)
}

/// Casts one sweep from the sensor at `world_from_sensor`. `noise_key` seeds the per-ray noise.
pub fn simulate_sweep(
    spec: &LidarSpec,
    scene: &SceneView<'_>,
    world_from_sensor: &Pose,
    noise_key: u64,
) -> Sweep {
    let frame = Frame32::new(world_from_sensor);
    let origin = frame.origin();
    let rings = spec.elevations_deg.len();
    let trig: Vec<(f32, f32)> = spec.elevations_deg.iter().map(|e| e.to_radians().sin_cos()).collect();
    let step = std::f32::consts::TAU / spec.azimuth_steps as f32;
    let columns: Vec<Vec<([f32; 5], u32)>> = (0..spec.azimuth_steps)
        .into_par_iter()
        .map(|a| {
            // Clockwise seen from above, starting behind the sensor's -x axis.
            let phi = std::f32::consts::PI - a as f32 * step;
            let (sp, cp) = phi.sin_cos();
            let mut col = Vec::with_capacity(rings);
            for (ring, &(se, ce)) in trig.iter().enumerate() {
                let d_sensor = [ce * cp, ce * sp, se];
                let dir = frame.rotate(d_sensor);
                let Some(hit) = scene.cast(origin, dir, spec.max_range_m) else { continue };
                let ray = (a * rings + ring) as u64;
                let h_drop = hash2(noise_key, ray * 3);
                let h_range = hash2(noise_key, ray * 3 + 1);
                let h_int = hash2(noise_key, ray * 3 + 2);
                let cos_i = -hit.normal.dot(dir);
                let range = hit.range_m + spec.range_noise_m * normal_f32(h_range);
                if range < spec.min_range_m {
                    continue;
                }
                let value = intensity(hit.surface.material, hit.surface.rgb, cos_i, normal_f32(h_int));
                let far = hit.range_m / spec.max_range_m;
                let mut p_drop = spec.dropout + 0.15 * far * far;
                if value < 2.0 {
                    p_drop += 0.25;
                }
                if cos_i < 0.12 {
                    p_drop += 0.3;
                }
                if unit_f32(h_drop) < p_drop {
                    continue;
                }
                col.push((
                    [d_sensor[0] * range, d_sensor[1] * range, d_sensor[2] * range, value, ring as f32],
                    hit.object,
                ));
            }
            col
        })
        .collect();
    let n: usize = columns.iter().map(Vec::len).sum();
    let mut sweep =
        Sweep { points: Vec::with_capacity(n), objects: Vec::with_capacity(n), rays: spec.rays_per_sweep() };
    for col in columns {
        for (p, o) in col {
            sweep.points.push(p);
            sweep.objects.push(o);
        }
    }
    sweep
}

/// The sweep as the bytes of a nuScenes `.pcd.bin` file (N x 5 little-endian f32).
pub fn to_pcd_bin(points: &[[f32; 5]]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * 20);
    for p in points {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::geom2::V2;
    use crate::data::synth::material::Surface;
    use crate::data::synth::mesh::MeshBuilder;

    fn flat_world() -> crate::data::synth::mesh::TaggedMesh {
        let mut mb = MeshBuilder::new();
        let (a, b) = (V2::new(-200.0, 200.0), V2::new(200.0, 200.0));
        let (c, d) = (V2::new(-200.0, -200.0), V2::new(200.0, -200.0));
        mb.strip(&[a, b], &[c, d], 0.0, 0.0, Surface::of(Material::Asphalt));
        // A painted stripe 2 m wide along x from 5 m to 15 m ahead.
        mb.strip(
            &[V2::new(5.0, 1.0), V2::new(15.0, 1.0)],
            &[V2::new(5.0, -1.0), V2::new(15.0, -1.0)],
            0.005,
            0.005,
            Surface::of(Material::PaintWhite),
        );
        mb.build().unwrap().unwrap()
    }

    #[test]
    fn flat_ground_returns_at_the_right_height_with_paint_brighter_than_asphalt() {
        let world = flat_world();
        let scene = SceneView { statics: &world, ground: None, movers: None };
        let spec = LidarSpec::nuscenes_top();
        // nuScenes LIDAR_TOP: 1.84 m up, yawed -90 deg (sensor x = ego right, y = ego forward).
        let world_from_sensor = Pose::from_translation_quaternion(
            [0.0, 0.0, 1.84],
            [std::f64::consts::FRAC_1_SQRT_2, 0.0, 0.0, -std::f64::consts::FRAC_1_SQRT_2],
        )
        .unwrap();
        let sweep = simulate_sweep(&spec, &scene, &world_from_sensor, 1);
        assert_eq!(sweep.rays, 32 * 1084);
        // Beams at or above the horizon never reach a flat ground.
        assert!(sweep.points.iter().all(|p| p[4] < 23.0));
        let n = sweep.points.len() as f32;
        assert!(n > 0.8 * 23.0 * 1084.0 * 0.9, "too few returns: {n}");
        let (mut paint, mut asphalt) = (Vec::new(), Vec::new());
        for p in &sweep.points {
            assert!((p[2] + 1.84).abs() < 0.12, "ground point at sensor z {}", p[2]);
            // Sensor y is the ego's forward axis.
            let fwd = p[1];
            if (6.0..14.0).contains(&fwd) && p[0].abs() < 0.8 {
                paint.push(p[3]);
            } else {
                asphalt.push(p[3]);
            }
        }
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len().max(1) as f32;
        assert!(paint.len() > 20);
        assert!(
            mean(&paint) > 50.0 && mean(&asphalt) < 12.0 && mean(&asphalt) > 3.0,
            "paint {} asphalt {}",
            mean(&paint),
            mean(&asphalt)
        );
        // Ring 0 is the lowest beam: its points are nearest.
        let r0 = sweep.points.iter().filter(|p| p[4] == 0.0).map(|p| p[0].hypot(p[1])).fold(0.0f32, f32::max);
        assert!((r0 - 1.84 / (30.67f32.to_radians().tan())).abs() < 0.2, "ring 0 range {r0}");
        let again = simulate_sweep(&spec, &scene, &world_from_sensor, 1);
        assert_eq!(again, sweep, "same key, different sweep");
    }
}
