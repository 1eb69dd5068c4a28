//! Pinhole cameras like nuScenes' six, rendered by ray casting with material colours, Lambert
//! shading under a sun, a sky gradient and distance haze; written as JPEG.
//!
//! Intrinsics are those of the nuScenes cameras (1600 x 900) scaled to the requested image size,
//! so a 704 x 256 image is exactly what LSS-style models get after resizing a nuScenes image.
//! Camera frame: x right, y down, z forward (OpenCV / nuScenes).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use parry3d::math::Vector;
use rayon::prelude::*;

use super::lidar::Frame32;
use super::material::Material;
use super::raycast::SceneView;
use super::rng::{hash2, unit_f32};
use lidar2map::pose::Pose;
use lidar2map::{Error, Result};

/// One camera: its channel name, mounting and intrinsics.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraSpec {
    /// nuScenes channel, e.g. `CAM_FRONT`.
    pub channel: &'static str,
    /// Mounting: `ego_from_camera`.
    pub ego_from_camera: Pose,
    /// Focal lengths and principal point, pixels.
    pub fx: f64,
    /// Vertical focal length, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

/// nuScenes camera layout: channel, position on the ego (m), yaw (deg), focal length at 1600 px.
/// Rounded from the calibration of the real sample in `shared/data/nuscenes-sample/info.json`.
const RIG: [(&str, [f64; 3], f64, f64); 6] = [
    ("CAM_FRONT", [1.70, 0.02, 1.51], 0.0, 1266.4),
    ("CAM_BACK", [0.03, 0.0, 1.58], 180.0, 809.2),
    ("CAM_FRONT_LEFT", [1.52, 0.49, 1.51], 55.0, 1272.6),
    ("CAM_FRONT_RIGHT", [1.55, -0.49, 1.50], -56.0, 1260.8),
    ("CAM_BACK_LEFT", [1.04, 0.49, 1.59], 109.0, 1256.7),
    ("CAM_BACK_RIGHT", [1.02, -0.48, 1.56], -111.0, 1259.5),
];

/// The nuScenes channel order of the `sensor` table (clockwise from the front).
pub const ALL_CHANNELS: [&str; 6] =
    ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT"];

/// The first `count` cameras in the order front, back, front-left, front-right, back-left,
/// back-right (so 1 = front only, 2 = front and back, the best pair in the paper's Tab. 9).
pub fn nuscenes_cameras(count: usize, width: u32, height: u32) -> Vec<CameraSpec> {
    let (sx, sy) = (width as f64 / 1600.0, height as f64 / 900.0);
    RIG.iter()
        .take(count.min(6))
        .map(|&(channel, t, yaw_deg, f)| {
            let yaw = yaw_deg.to_radians();
            let (s, c) = yaw.sin_cos();
            // Columns: the camera's x (right), y (down), z (forward) axes in the ego frame.
            let m = Matrix3::new(s, 0.0, c, -c, 0.0, s, 0.0, -1.0, 0.0);
            let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
            let ego_from_camera =
                Pose(nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(t[0], t[1], t[2]), q));
            CameraSpec {
                channel,
                ego_from_camera,
                fx: f * sx,
                fy: f * sy,
                cx: width as f64 * 0.5,
                cy: height as f64 * 0.5,
                width,
                height,
            }
        })
        .collect()
}

impl CameraSpec {
    /// The 3 x 3 intrinsic matrix (row-major), as nuScenes' `camera_intrinsic`.
    pub fn intrinsic(&self) -> [[f64; 3]; 3] {
        [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]
    }

    /// Number of pixels (= rays per image).
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// Lighting of a scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lighting {
    /// Unit vector towards the sun (world frame).
    pub sun: [f32; 3],
    /// Share of light that is ambient (0..1).
    pub ambient: f32,
}

fn sky(dir: Vector) -> [f32; 3] {
    let t = dir.z.clamp(0.0, 1.0).sqrt();
    let horizon = [205.0, 215.0, 225.0];
    let zenith = [105.0, 145.0, 205.0];
    [0, 1, 2].map(|i| horizon[i] + (zenith[i] - horizon[i]) * t)
}

/// Renders the camera at `world_from_camera` into packed RGB bytes (row-major, top row first).
pub fn render(
    spec: &CameraSpec,
    scene: &SceneView<'_>,
    world_from_camera: &Pose,
    light: &Lighting,
    noise_key: u64,
) -> Vec<u8> {
    let frame = Frame32::new(world_from_camera);
    let origin = frame.origin();
    let (w, h) = (spec.width as usize, spec.height as usize);
    let sun = Vector::new(light.sun[0], light.sun[1], light.sun[2]);
    let mut rgb = vec![0u8; w * h * 3];
    rgb.par_chunks_mut(w * 3).enumerate().for_each(|(v, row)| {
        for u in 0..w {
            let x = ((u as f64 + 0.5 - spec.cx) / spec.fx) as f32;
            let y = ((v as f64 + 0.5 - spec.cy) / spec.fy) as f32;
            let n = (x * x + y * y + 1.0).sqrt();
            let dir = frame.rotate([x / n, y / n, 1.0 / n]);
            let colour = match scene.cast(origin, dir, 400.0) {
                None => sky(dir),
                Some(hit) => {
                    let lambert = hit.normal.dot(sun).max(0.0);
                    let mut shade = light.ambient + (1.0 - light.ambient) * lambert;
                    let p = origin + dir * hit.range_m;
                    // A little texture: 10 cm grain on the ground, coarser on everything else.
                    let (grain, depth) =
                        if hit.surface.material == Material::Asphalt { (10.0, 0.16) } else { (4.0, 0.06) };
                    let cell = ((p.x * grain).floor() as i64 as u64).wrapping_mul(0x9E37_79B9)
                        ^ ((p.y * grain).floor() as i64 as u64).wrapping_mul(0x85EB_CA6B)
                        ^ ((p.z * grain).floor() as i64 as u64).wrapping_mul(0xC2B2_AE35);
                    shade *= 1.0 - depth * 0.5 + depth * unit_f32(hash2(noise_key, cell));
                    let haze = 1.0 - (-hit.range_m / 450.0).exp();
                    let s = sky(dir);
                    [0, 1, 2].map(|i| {
                        let c = hit.surface.rgb[i] as f32 * shade;
                        c + (s[i] - c) * haze
                    })
                }
            };
            for (i, c) in colour.iter().enumerate() {
                row[u * 3 + i] = c.round().clamp(0.0, 255.0) as u8;
            }
        }
    });
    rgb
}

/// Encodes packed RGB as a baseline JPEG.
pub fn encode_jpeg(rgb: &[u8], width: u32, height: u32, quality: u8) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality)
        .encode(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::Internal(format!("JPEG encoding of a {width} x {height} image: {e}")))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::geom2::V2;
    use crate::data::synth::material::Surface;
    use crate::data::synth::mesh::MeshBuilder;

    #[test]
    fn rig_axes_and_painted_ground_in_view() {
        let cams = nuscenes_cameras(6, 352, 128);
        assert_eq!(cams.len(), 6);
        let front = &cams[0];
        assert_eq!(front.channel, "CAM_FRONT");
        // The optical axis (camera z) points along ego x; camera y points down.
        let z = front.ego_from_camera.0.rotation * nalgebra::Vector3::z();
        let y = front.ego_from_camera.0.rotation * nalgebra::Vector3::y();
        assert!((z.x - 1.0).abs() < 1e-9 && (y.z + 1.0).abs() < 1e-9);
        let back = &cams[1];
        let zb = back.ego_from_camera.0.rotation * nalgebra::Vector3::z();
        assert!((zb.x + 1.0).abs() < 1e-9);

        let mut mb = MeshBuilder::new();
        mb.strip(
            &[V2::new(-100.0, 100.0), V2::new(100.0, 100.0)],
            &[V2::new(-100.0, -100.0), V2::new(100.0, -100.0)],
            0.0,
            0.0,
            Surface::of(Material::Asphalt),
        );
        mb.strip(
            &[V2::new(4.0, 0.5), V2::new(40.0, 0.5)],
            &[V2::new(4.0, -0.5), V2::new(40.0, -0.5)],
            0.005,
            0.005,
            Surface::of(Material::PaintWhite),
        );
        let world = mb.build().unwrap().unwrap();
        let scene = SceneView { statics: &world, ground: None, movers: None };
        let light = Lighting { sun: [0.3, 0.2, 0.93], ambient: 0.4 };
        let img = render(front, &scene, &front.ego_from_camera, &light, 7);
        assert_eq!(img.len(), 352 * 128 * 3);
        let px = |u: usize, v: usize| img[(v * 352 + u) * 3] as u32;
        // Bottom centre looks at the paint, bottom left at asphalt, top row at the sky.
        assert!(px(176, 120) > 180, "paint {}", px(176, 120));
        assert!(px(20, 120) < 100, "asphalt {}", px(20, 120));
        assert!(px(176, 2) > 90 && img[(2 * 352 + 176) * 3 + 2] > 180, "sky");
        let jpg = encode_jpeg(&img, 352, 128, 90).unwrap();
        assert_eq!(&jpg[..2], &[0xFF, 0xD8]);
    }
}
