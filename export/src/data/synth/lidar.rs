//! Spinning LiDARs, ray cast: the sensor models the generator draws per scene, their intensity
//! response and noise. Points are written in the SENSOR frame, ring 0 = lowest beam, column by
//! column (all rings of one azimuth, then the next), as in the nuScenes files; the intensity is
//! on nuScenes' 0..255 scale whatever the sensor.
//!
//! ## Sensor profiles ([`SensorModel`])
//!
//! | name | like | beams | vertical field of view | rotation | azimuth steps (native) |
//! |---|---|---:|---|---|---|
//! | `hdl32` | nuScenes HDL-32E | 32 | +10.67..-30.67 deg, uniform 1.33 deg | 20 Hz (70 %) or 10 Hz | 1084 / 2000 (1084 / 2168) |
//! | `av2` | Argoverse 2, two VLP-32C (one inverted) | 64 | -25..+25.2 deg, dense (1/3 deg) near the horizon | 10 Hz | 1000 (1800) |
//! | `hdl64` | KITTI HDL-64E | 64 | +2..-24.33 deg: 1/3 deg above -8.33, 1/2 deg below | 10 Hz (70 %) or 20 Hz | 1000 / 542 (2083 / 1042) |
//! | `os128` | Ouster OS1-128 | 128 | +22.5..-22.5 deg, uniform 0.35 deg | 10 Hz | 500 (1024) |
//! | `pandar128` | Hesai Pandar128 | 128 | +15..-25 deg, 0.125 deg from -6 to +2 deg | 10 Hz | 500 (1800) |
//!
//! Azimuth is subsampled so that no model casts more rays per second of scene than the HDL-32E
//! at 20 Hz ([`RAY_BUDGET_PER_S`], 693,760) nor more than [`MAX_RAYS_PER_SWEEP`] (64,000) per
//! sweep: generation time stays about that of one HDL-32E and a sweep stays under about 60,000
//! points (measured means: hdl32 27.6k at 20 Hz, av2 44k, hdl64 54k, os128 43k, pandar128 47k). A 10 Hz sensor writes every second 20 Hz sweep slot
//! (keyframes stay at 2 Hz, the sweep timestamps are 100 ms apart).
//!
//! With randomisation on ([`LidarSpec::randomised`]), each scene also draws its mounting height
//! (1.6..2.1 m, written to LIDAR_TOP's `calibrated_sensor`), range noise (0.015..0.035 m), base
//! dropout (1..4 %) and an [`IntensityResponse`]: gain 0.75..1.35, gamma 0.8..1.25 (around the
//! level 30), saturation 120..255, relative noise x0.8..1.5, range noise 0.6..2.0 (at 20 m) and
//! dropout of dark returns (below 1.5..5: +15..50 %). Off, every scene is nuScenes' HDL-32E
//! ([`LidarSpec::nuscenes_top`]): 1.84 m, 20 Hz, the nominal response.
//!
//! ## Intensity
//!
//! A return's intensity is the surface's reflectivity ([`Surface::reflectivity`], paint states
//! included) times an incidence factor (retro-reflective paint 0.85 + 0.15 cos, wet surfaces
//! 0.1 + 0.9 cos^1.5, others 0.4 + 0.6 cos), with a relative noise that grows with range and
//! incidence (spread x (1 + r / 40 m) x (1 + 0.5 (1 - cos))) plus an additive noise growing with
//! range (response.range_noise x r / 20 m x (2 - cos)), then the sensor's response curve. All
//! noise comes from per-ray hashes ([`hash2`]), so sweeps are deterministic.

use nalgebra::Matrix3;
use parry3d::math::Vector;
use rayon::prelude::*;

use super::material::{Material, Surface};
use super::raycast::SceneView;
use super::rng::{hash2, normal_f32, unit_f32, SynthRng};
use lidar2map::pose::Pose;

/// Rays per second of scene no sensor model exceeds: the HDL-32E's 32 x 1084 at 20 Hz.
pub const RAY_BUDGET_PER_S: usize = 32 * 1084 * 20;

/// Rays per sweep no sensor model exceeds (a sweep then stays under about 60,000 points).
pub const MAX_RAYS_PER_SWEEP: usize = 64_000;

/// The rate of the generator's sweep slots (the traffic simulation's step), Hz.
pub const SLOT_HZ: f64 = 20.0;

/// A LiDAR model the generator simulates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SensorModel {
    /// Velodyne HDL-32E (nuScenes LIDAR_TOP).
    Hdl32,
    /// Argoverse 2: two stacked Velodyne VLP-32C, the lower one inverted.
    Av2,
    /// Velodyne HDL-64E (KITTI).
    Hdl64,
    /// Ouster OS1-128.
    Os128,
    /// Hesai Pandar128.
    Pandar128,
}

/// The VLP-32C's beam elevations, degrees.
const VLP32C_DEG: [f32; 32] = [
    -25.0, -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667, -4.0, -3.667, -3.333, -3.0, -2.667,
    -2.333, -2.0, -1.667, -1.333, -1.0, -0.667, -0.333, 0.0, 0.333, 0.667, 1.0, 1.333, 1.667, 2.333, 3.333,
    4.667, 7.0, 10.333, 15.0,
];

impl SensorModel {
    /// Every model.
    pub const ALL: [SensorModel; 5] = [
        SensorModel::Hdl32,
        SensorModel::Av2,
        SensorModel::Hdl64,
        SensorModel::Os128,
        SensorModel::Pandar128,
    ];

    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            SensorModel::Hdl32 => "hdl32",
            SensorModel::Av2 => "av2",
            SensorModel::Hdl64 => "hdl64",
            SensorModel::Os128 => "os128",
            SensorModel::Pandar128 => "pandar128",
        }
    }

    /// Parses a name ([`SensorModel::name`], or an alias: `nuscenes`, `vlp32c`, `kitti`, `ouster`,
    /// `hesai`).
    pub fn parse(s: &str) -> Result<SensorModel, String> {
        Ok(match s.trim().to_ascii_lowercase().as_str() {
            "hdl32" | "hdl32e" | "nuscenes" => SensorModel::Hdl32,
            "av2" | "vlp32c" | "argoverse" => SensorModel::Av2,
            "hdl64" | "hdl64e" | "kitti" => SensorModel::Hdl64,
            "os128" | "os1-128" | "ouster" => SensorModel::Os128,
            "pandar128" | "hesai" => SensorModel::Pandar128,
            other => {
                return Err(format!(
                    "unknown LiDAR model {other:?}: expected hdl32, av2, hdl64, os128 or pandar128"
                ))
            }
        })
    }

    /// Parses a comma-separated list of names.
    pub fn parse_list(s: &str) -> Result<Vec<SensorModel>, String> {
        let v: Vec<SensorModel> = s
            .split(',')
            .filter(|p| !p.trim().is_empty())
            .map(SensorModel::parse)
            .collect::<Result<_, _>>()?;
        if v.is_empty() {
            return Err(format!("no LiDAR model in {s:?}"));
        }
        Ok(v)
    }

    /// Beam elevations, degrees, lowest first.
    pub fn elevations_deg(self) -> Vec<f32> {
        let mut v: Vec<f32> = match self {
            SensorModel::Hdl32 => (0..32).map(|r| -30.67 + (10.67 + 30.67) * r as f32 / 31.0).collect(),
            SensorModel::Av2 => VLP32C_DEG.iter().flat_map(|&e| [e, 0.167 - e]).collect(),
            SensorModel::Hdl64 => {
                (0..32).map(|i| 2.0 - i as f32 / 3.0).chain((0..32).map(|i| -8.83 - 0.5 * i as f32)).collect()
            }
            SensorModel::Os128 => (0..128).map(|r| -22.5 + 45.0 * r as f32 / 127.0).collect(),
            SensorModel::Pandar128 => (0..38)
                .map(|i| -25.0 + 18.875 * i as f32 / 38.0)
                .chain((0..64).map(|i| -6.0 + 0.125 * i as f32))
                .chain((0..26).map(|i| 2.5 + 0.5 * i as f32))
                .collect(),
        };
        v.sort_by(f32::total_cmp);
        v
    }

    /// Azimuth steps per revolution of the real sensor at 10 Hz.
    pub fn native_steps_10hz(self) -> usize {
        match self {
            SensorModel::Hdl32 => 2168,
            SensorModel::Av2 | SensorModel::Pandar128 => 1800,
            SensorModel::Hdl64 => 2083,
            SensorModel::Os128 => 1024,
        }
    }

    /// Rotation rates it runs at and their probabilities.
    pub fn rates_hz(self) -> &'static [(f64, f64)] {
        match self {
            SensorModel::Hdl32 => &[(20.0, 0.7), (10.0, 0.3)],
            SensorModel::Hdl64 => &[(10.0, 0.7), (20.0, 0.3)],
            SensorModel::Av2 | SensorModel::Os128 | SensorModel::Pandar128 => &[(10.0, 1.0)],
        }
    }

    /// Largest range simulated, metres.
    pub fn max_range_m(self) -> f32 {
        match self {
            SensorModel::Hdl32 => 70.0,
            SensorModel::Os128 => 75.0,
            _ => 80.0,
        }
    }

    /// Azimuth steps at `rate_hz`: the native resolution, subsampled to [`RAY_BUDGET_PER_S`] and
    /// [`MAX_RAYS_PER_SWEEP`].
    pub fn azimuth_steps(self, rate_hz: f64) -> usize {
        let beams = self.elevations_deg().len() as f64;
        let native = (self.native_steps_10hz() as f64 * 10.0 / rate_hz).round();
        let budget = (RAY_BUDGET_PER_S as f64 / (rate_hz * beams))
            .floor()
            .min((MAX_RAYS_PER_SWEEP as f64 / beams).floor());
        native.min(budget).max(16.0) as usize
    }
}

/// How a sensor turns the return strength into its intensity value (0..255).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IntensityResponse {
    /// Gain.
    pub gain: f32,
    /// Gamma of the curve around the level 30 (1: linear).
    pub gamma: f32,
    /// Largest value the sensor reports.
    pub saturation: f32,
    /// Multiplier of the materials' relative reflectivity spread.
    pub noise_scale: f32,
    /// Standard deviation of the additive noise at 20 m (grows linearly with range).
    pub range_noise: f32,
    /// Returns weaker than this are dark ...
    pub dark_level: f32,
    /// ... and lost with this extra probability.
    pub dark_dropout: f32,
}

impl IntensityResponse {
    /// The nominal response (nuScenes' HDL-32E as simulated before randomisation).
    pub const NOMINAL: IntensityResponse = IntensityResponse {
        gain: 1.0,
        gamma: 1.0,
        saturation: 255.0,
        noise_scale: 1.0,
        range_noise: 1.0,
        dark_level: 2.0,
        dark_dropout: 0.25,
    };

    /// A random response.
    pub fn random(rng: &mut SynthRng) -> Self {
        let mut u = |lo: f64, hi: f64| rng.uniform(lo, hi) as f32;
        IntensityResponse {
            gain: u(0.75, 1.35),
            gamma: u(0.8, 1.25),
            saturation: u(120.0, 255.0).round(),
            noise_scale: u(0.8, 1.5),
            range_noise: u(0.6, 2.0),
            dark_level: u(1.5, 5.0),
            dark_dropout: u(0.15, 0.5),
        }
    }

    /// The reported value of a return of strength `raw` (on the 0..255 scale).
    pub fn apply(&self, raw: f32) -> f32 {
        const LEVEL: f32 = 30.0;
        let x = raw.max(0.0);
        let curved = if self.gamma == 1.0 { x } else { LEVEL * (x / LEVEL).powf(self.gamma) };
        (self.gain * curved).min(self.saturation).round().clamp(0.0, 255.0)
    }
}

/// The LiDAR model of a scene.
#[derive(Clone, Debug, PartialEq)]
pub struct LidarSpec {
    /// Which sensor it is.
    pub model: SensorModel,
    /// Beam elevations, degrees, ring 0 first (lowest).
    pub elevations_deg: Vec<f32>,
    /// Azimuth steps per revolution.
    pub azimuth_steps: usize,
    /// Revolutions per second (10 or 20).
    pub rotation_hz: f64,
    /// Height of the sensor above the ground (the ego origin), metres.
    pub mount_height_m: f64,
    /// Largest range that returns, metres.
    pub max_range_m: f32,
    /// Returns nearer than this are dropped, metres.
    pub min_range_m: f32,
    /// Standard deviation of the range noise, metres.
    pub range_noise_m: f32,
    /// Base probability that a return is lost.
    pub dropout: f32,
    /// Its intensity response.
    pub response: IntensityResponse,
}

impl LidarSpec {
    /// nuScenes LIDAR_TOP: the HDL-32E, 1.84 m up, 20 Hz, 1,084 azimuth steps (0.332 deg, as
    /// counted in the real sweep in `shared/data/nuscenes-sample`), the nominal response.
    pub fn nuscenes_top() -> Self {
        Self::of(SensorModel::Hdl32, 20.0, super::ego::LIDAR_HEIGHT_M)
    }

    /// `model` at `rotation_hz`, `mount_height_m` up, with the nominal noise and response.
    pub fn of(model: SensorModel, rotation_hz: f64, mount_height_m: f64) -> Self {
        LidarSpec {
            model,
            elevations_deg: model.elevations_deg(),
            azimuth_steps: model.azimuth_steps(rotation_hz),
            rotation_hz,
            mount_height_m,
            max_range_m: model.max_range_m(),
            min_range_m: 0.5,
            range_noise_m: 0.02,
            dropout: 0.02,
            response: IntensityResponse::NOMINAL,
        }
    }

    /// A randomised sensor: a model from `models`, its rate, a mounting height of 1.6..2.1 m (to
    /// the millimetre), noise and an intensity response, all drawn from `rng`.
    pub fn randomised(models: &[SensorModel], rng: &mut SynthRng) -> Self {
        let model =
            models.get(rng.int(0, models.len().saturating_sub(1))).copied().unwrap_or(SensorModel::Hdl32);
        let rates = model.rates_hz();
        let rate = rates[rng.weighted(&rates.iter().map(|r| r.1).collect::<Vec<_>>())].0;
        let height = (rng.uniform(1.6, 2.1) * 1000.0).round() / 1000.0;
        let mut spec = Self::of(model, rate, height);
        spec.range_noise_m = rng.uniform(0.015, 0.035) as f32;
        spec.dropout = rng.uniform(0.01, 0.04) as f32;
        spec.response = IntensityResponse::random(rng);
        spec
    }

    /// Rays per revolution.
    pub fn rays_per_sweep(&self) -> usize {
        self.elevations_deg.len() * self.azimuth_steps
    }

    /// Sweep slots (at [`SLOT_HZ`]) per revolution: 1 at 20 Hz, 2 at 10 Hz.
    pub fn slots_per_sweep(&self) -> usize {
        ((SLOT_HZ / self.rotation_hz).round() as usize).max(1)
    }

    /// `ego_from_lidar`: LIDAR_TOP's nuScenes mounting at this sensor's height.
    pub fn ego_from_lidar(&self) -> Pose {
        super::ego::ego_from_lidar_at(self.mount_height_m)
    }

    /// A one-line description, e.g. `os128 (128 beams x 500, 10 Hz, 1.912 m)`.
    pub fn describe(&self) -> String {
        format!(
            "{} ({} beams x {}, {} Hz, {:.3} m)",
            self.model.name(),
            self.elevations_deg.len(),
            self.azimuth_steps,
            self.rotation_hz,
            self.mount_height_m
        )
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

/// The intensity a return from `surface` gives at incidence cosine `cos_i` and `range_m`, with
/// the sensor's `response`; `n1`, `n2` are standard normal draws (relative and additive noise).
pub fn intensity(
    surface: &Surface,
    cos_i: f32,
    range_m: f32,
    n1: f32,
    n2: f32,
    response: &IntensityResponse,
) -> f32 {
    let material = surface.material;
    let mut refl = surface.reflectivity();
    if matches!(material, Material::Wall | Material::CarPaint | Material::Cloth) {
        let rgb = surface.rgb;
        let lum = (0.3 * rgb[0] as f32 + 0.59 * rgb[1] as f32 + 0.11 * rgb[2] as f32) / 255.0;
        refl *= 0.5 + lum;
    }
    let c = cos_i.clamp(0.0, 1.0);
    let angle = if surface.wet {
        0.1 + 0.9 * c * c.sqrt()
    } else if material.retro_reflective() && surface.lidar_pct >= 30 {
        0.85 + 0.15 * c
    } else {
        0.4 + 0.6 * c
    };
    let rel = material.reflectivity_spread()
        * response.noise_scale
        * (1.0 + range_m / 40.0)
        * (1.0 + 0.5 * (1.0 - c));
    let add = response.range_noise * (range_m / 20.0) * (2.0 - c);
    response.apply(refl * angle * (1.0 + rel * n1) + add * n2)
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
    let response = spec.response;
    let add_key = noise_key ^ 0xADD0_15E5_0000_0000;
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
                let h_add = hash2(add_key, ray);
                let cos_i = -hit.normal.dot(dir);
                let range = hit.range_m + spec.range_noise_m * normal_f32(h_range);
                if range < spec.min_range_m {
                    continue;
                }
                let value = intensity(
                    &hit.surface,
                    cos_i,
                    hit.range_m,
                    normal_f32(h_int),
                    normal_f32(h_add),
                    &response,
                );
                let far = hit.range_m / spec.max_range_m;
                let mut p_drop = spec.dropout + 0.15 * far * far;
                if value < response.dark_level {
                    p_drop += response.dark_dropout;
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

    fn top_pose(height: f64) -> Pose {
        Pose::from_translation_quaternion(
            [0.0, 0.0, height],
            [std::f64::consts::FRAC_1_SQRT_2, 0.0, 0.0, -std::f64::consts::FRAC_1_SQRT_2],
        )
        .unwrap()
    }

    #[test]
    fn sensor_profiles_have_their_beams_fields_of_view_and_ray_budget() {
        let world = flat_world();
        let scene = SceneView { statics: &world, ground: None, movers: None };
        for (model, beams, lo, hi) in [
            (SensorModel::Hdl32, 32, -30.67, 10.67),
            (SensorModel::Av2, 64, -25.0, 25.17),
            (SensorModel::Hdl64, 64, -24.33, 2.0),
            (SensorModel::Os128, 128, -22.5, 22.5),
            (SensorModel::Pandar128, 128, -25.0, 15.0),
        ] {
            let e = model.elevations_deg();
            assert_eq!(e.len(), beams, "{model:?}");
            assert!(
                (e[0] - lo).abs() < 0.01 && (e[beams - 1] - hi).abs() < 0.01,
                "{model:?}: {:?}",
                (e[0], e[beams - 1])
            );
            assert!(e.windows(2).all(|w| w[1] - w[0] > 0.05), "{model:?}: beams not strictly increasing");
            assert_eq!(SensorModel::parse(model.name()), Ok(model));
            for &(rate, _) in model.rates_hz() {
                let spec = LidarSpec::of(model, rate, 1.9);
                assert!(
                    spec.rays_per_sweep() as f64 * rate <= RAY_BUDGET_PER_S as f64 + 1.0,
                    "{model:?} at {rate} Hz"
                );
                let sweep = simulate_sweep(&spec, &scene, &top_pose(1.9), 3);
                assert!(
                    sweep.points.len() <= 60_000,
                    "{model:?} at {rate} Hz: {} points",
                    sweep.points.len()
                );
                let rings = sweep.points.iter().map(|p| p[4] as usize).max().unwrap() + 1;
                assert!(rings <= beams && rings > beams / 3, "{model:?}: {rings} rings hit the ground");
                for p in &sweep.points {
                    assert!((p[2] + 1.9).abs() < 0.15, "{model:?}: ground point at sensor z {}", p[2]);
                }
            }
        }
        // 128 beams are subsampled in azimuth, the HDL-32E at 20 Hz is not.
        assert_eq!(LidarSpec::of(SensorModel::Os128, 10.0, 1.8).azimuth_steps, 500);
        assert_eq!(LidarSpec::nuscenes_top().azimuth_steps, 1084);
        assert_eq!(LidarSpec::of(SensorModel::Hdl32, 10.0, 1.8).azimuth_steps, 2000);
        assert_eq!(LidarSpec::of(SensorModel::Hdl64, 20.0, 1.8).azimuth_steps, 542);
        assert_eq!(LidarSpec::of(SensorModel::Hdl32, 10.0, 1.8).slots_per_sweep(), 2);
    }

    #[test]
    fn randomised_sensors_vary_per_stream_and_repeat_per_seed() {
        use crate::data::synth::rng::Stream;
        let draw =
            |i: u64| LidarSpec::randomised(&SensorModel::ALL, &mut SynthRng::new(9, Stream::Sensor(i)));
        let specs: Vec<LidarSpec> = (0..60).map(draw).collect();
        assert_eq!(draw(7), specs[7]);
        for m in SensorModel::ALL {
            assert!(specs.iter().any(|s| s.model == m), "{m:?} never drawn");
        }
        assert!(specs.iter().any(|s| s.rotation_hz == 10.0) && specs.iter().any(|s| s.rotation_hz == 20.0));
        assert!(specs.iter().all(|s| (1.6..=2.1).contains(&s.mount_height_m)));
        let (lo, hi) = specs
            .iter()
            .fold((9.0f64, 0.0f64), |(a, b), s| (a.min(s.mount_height_m), b.max(s.mount_height_m)));
        assert!(hi - lo > 0.3, "heights {lo}..{hi}");
        let gains: Vec<f32> = specs.iter().map(|s| s.response.gain).collect();
        assert!(gains.iter().any(|&g| g < 0.9) && gains.iter().any(|&g| g > 1.2));
        let only = LidarSpec::randomised(&[SensorModel::Os128], &mut SynthRng::new(1, Stream::Sensor(0)));
        assert_eq!(only.model, SensorModel::Os128);
    }

    fn std(v: &[f32]) -> f32 {
        let m = v.iter().sum::<f32>() / v.len() as f32;
        (v.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / v.len() as f32).sqrt()
    }

    #[test]
    fn intensity_noise_grows_with_range_and_wet_paint_is_dark_at_grazing_angles() {
        let world = flat_world();
        let scene = SceneView { statics: &world, ground: None, movers: None };
        let spec = LidarSpec::nuscenes_top();
        let (mut near, mut far) = (Vec::new(), Vec::new());
        for key in 0..6 {
            let sweep = simulate_sweep(&spec, &scene, &top_pose(1.84), key);
            for p in &sweep.points {
                // Asphalt only: away from the stripe.
                if p[0].abs() < 2.0 && (4.0..16.0).contains(&p[1]) {
                    continue;
                }
                let r = p[0].hypot(p[1]);
                if (8.0..12.0).contains(&r) {
                    near.push(p[3]);
                } else if (30.0..45.0).contains(&r) {
                    far.push(p[3]);
                }
            }
        }
        assert!(near.len() > 500 && far.len() > 500, "{} near, {} far", near.len(), far.len());
        assert!(
            std(&far) > 1.2 * std(&near),
            "asphalt intensity std {} at 30-45 m, {} at 8-12 m",
            std(&far),
            std(&near)
        );
        // Wet paint: specular, so dark at the grazing angles of the ground at range.
        let r = &IntensityResponse::NOMINAL;
        let new = Surface::of(Material::PaintWhite);
        let wet = new.with_lidar_scale(0.35, true);
        let asphalt = Surface::of(Material::Asphalt);
        let at = |s: &Surface, cos: f32| intensity(s, cos, 10.0, 0.0, 0.0, r);
        assert!(
            at(&wet, 0.15) <= at(&asphalt, 0.15) + 1.0,
            "wet {} asphalt {}",
            at(&wet, 0.15),
            at(&asphalt, 0.15)
        );
        assert!(at(&wet, 0.9) > 2.0 * at(&asphalt, 0.9));
        assert!(at(&new, 0.15) > 5.0 * at(&wet, 0.15));
        // The response curve is monotonic and saturates.
        let sat =
            IntensityResponse { gamma: 1.2, gain: 1.3, saturation: 150.0, ..IntensityResponse::NOMINAL };
        let ys: Vec<f32> = (0..100).map(|i| sat.apply(i as f32 * 3.0)).collect();
        assert!(ys.windows(2).all(|w| w[1] >= w[0]) && ys[99] == 150.0);
    }
}
