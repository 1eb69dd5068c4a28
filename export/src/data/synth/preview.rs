//! A picture for people to check a generated keyframe: the LiDAR sweep seen from above in the
//! ego frame (coloured by intensity, annotation boxes outlined), one camera image, and the
//! HDMapNet map ground truth of the map setting over the same points (drawn by
//! [`crate::data::preview::render_bev`]), with legends. Orientation as in the ground-truth
//! pictures: ego x (forward) points right, ego y (left) points up.

use std::path::Path;

use super::geom2::V2;
use crate::data::preview::{render_bev, BevLayers, Picture};
use crate::data::rasterize::MapLabels;
use lidar2map::points::Point;
use lidar2map::{GridSpec, Result};

pub use lidar2map::render::palette::intensity_colour;

/// Sets a pixel given signed coordinates (ignored outside the picture).
fn put(pic: &mut Picture, x: f64, y: f64, c: [u8; 3]) {
    if x >= 0.0 && y >= 0.0 {
        pic.put(x as usize, y as usize, c);
    }
}

/// A straight line, densely sampled.
fn line(pic: &mut Picture, a: (f64, f64), b: (f64, f64), c: [u8; 3]) {
    let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for k in 0..=n {
        let t = k as f64 / n as f64;
        put(pic, (a.0 + (b.0 - a.0) * t).round(), (a.1 + (b.1 - a.1) * t).round(), c);
    }
}

/// Copies an RGB image (`w` x `h`) into `pic` at (x, y).
fn blit(pic: &mut Picture, x: usize, y: usize, rgb: &[u8], w: usize, h: usize) {
    for yy in 0..h {
        for xx in 0..w {
            let i = (yy * w + xx) * 3;
            if let Some(px) = rgb.get(i..i + 3) {
                pic.put(x + xx, y + yy, [px[0], px[1], px[2]]);
            }
        }
    }
}

/// An oriented box outline in the ego frame.
#[derive(Clone, Copy, Debug)]
pub struct BoxInEgo {
    /// Centre (x forward, y left), metres.
    pub center: V2,
    /// Yaw relative to the ego, radians.
    pub yaw_rad: f64,
    /// Length, metres.
    pub length_m: f64,
    /// Width, metres.
    pub width_m: f64,
}

/// What a preview shows.
#[derive(Clone, Copy, Debug)]
pub struct PreviewInputs<'a> {
    /// Title line.
    pub title: &'a str,
    /// The keyframe sweep in the ego frame.
    pub points_in_ego: &'a [Point],
    /// Annotated boxes.
    pub boxes: &'a [BoxInEgo],
    /// Camera: channel, packed RGB, width, height.
    pub camera: (&'a str, &'a [u8], usize, usize),
    /// Map ground truth on `grid`, when available.
    pub map: Option<(&'a MapLabels, &'a GridSpec)>,
}

/// Draws the preview PNG.
pub fn write_preview(path: &Path, inp: &PreviewInputs<'_>) -> Result<()> {
    let (bev, res) = (800usize, 0.1f64);
    let (cam_name, cam_rgb, cw, ch) = inp.camera;
    let gt = inp.map.map(|(labels, grid)| {
        render_bev(
            &BevLayers {
                grid,
                map: Some(labels),
                vehicles: None,
                points_in_ego: inp.points_in_ego,
                title: "HDMAPNET GROUND TRUTH, MAP SETTING 60 M X 30 M",
            },
            2,
        )
    });
    let right_w = cw.max(gt.as_ref().map_or(0, |g| g.width)).max(560);
    let right_h = 20 + ch + 20 + gt.as_ref().map_or(0, |g| g.height);
    let width = bev + 16 + right_w;
    let height = (36 + bev + 130).max(36 + right_h);
    let mut pic = Picture::new(width, height, [18, 18, 22]);
    pic.text(8, 8, inp.title, 2, [230, 230, 230]);
    let (ox, oy) = (0.0, 36.0);
    pic.fill_rect(0, 36, bev, bev, [0, 0, 0]);
    // 1 px = 0.1 m; ego x to the right, ego y up; the ego origin at the centre.
    let half = bev as f64 * 0.5;
    let to_px = |x: f64, y: f64| (ox + half + x / res, oy + half - y / res);
    for ring_m in [10.0, 20.0, 30.0] {
        for k in 0..720 {
            let a = k as f64 / 720.0 * std::f64::consts::TAU;
            let (px, py) = to_px(ring_m * a.cos(), ring_m * a.sin());
            put(&mut pic, px, py, [60, 60, 70]);
        }
    }
    // Brightest last, so that thin paint lines are not hidden by their darker neighbours.
    let mut order: Vec<&Point> = inp.points_in_ego.iter().collect();
    order.sort_by(|a, b| a.intensity.total_cmp(&b.intensity));
    for p in order {
        let (px, py) = to_px(p.x_m as f64, p.y_m as f64);
        if px >= ox && py >= oy && px < ox + bev as f64 && py < oy + bev as f64 {
            // The generator's points are on nuScenes' 0..255 scale, the palette takes 0..1.
            put(&mut pic, px, py, intensity_colour(p.intensity / 255.0));
        }
    }
    let draw_box = |b: &BoxInEgo, colour: [u8; 3], pic: &mut Picture| {
        let f = V2::from_angle(b.yaw_rad);
        let l = f.left();
        let (hl, hw) = (b.length_m * 0.5, b.width_m * 0.5);
        let pts = [
            b.center + f * hl + l * hw,
            b.center - f * hl + l * hw,
            b.center - f * hl - l * hw,
            b.center + f * hl - l * hw,
        ];
        for i in 0..4 {
            let (a, c) = (pts[i], pts[(i + 1) % 4]);
            line(pic, to_px(a.x, a.y), to_px(c.x, c.y), colour);
        }
    };
    for b in inp.boxes {
        draw_box(b, [255, 255, 255], &mut pic);
    }
    let ego = BoxInEgo {
        center: V2::new(super::ego::CENTER_AHEAD_OF_ORIGIN_M, 0.0),
        yaw_rad: 0.0,
        length_m: super::ego::EGO_SIZE_M[0],
        width_m: super::ego::EGO_SIZE_M[1],
    };
    draw_box(&ego, [255, 80, 255], &mut pic);
    // Legend under the LiDAR panel.
    let ly = 36 + bev + 8;
    pic.text(
        4,
        ly,
        "LIDAR FROM ABOVE, 80 M X 80 M, RINGS 10/20/30 M. INTENSITY (0-255):",
        2,
        [230, 230, 230],
    );
    for k in 0..400 {
        pic.fill_rect(4 + k, ly + 20, 1, 20, intensity_colour(k as f32 * 0.25 / 255.0));
    }
    for (k, label) in [(0, "0"), (100, "25"), (200, "50"), (300, "75"), (380, "100-255")] {
        pic.fill_rect(4 + k, ly + 40, 2, 6, [230, 230, 230]);
        pic.text(4 + k, ly + 50, label, 2, [230, 230, 230]);
    }
    pic.text(420, ly + 24, "ASPHALT 3-15, CONCRETE 15-35, PAINT 10-100", 2, [200, 200, 200]);
    pic.fill_rect(4, ly + 74, 14, 14, [255, 255, 255]);
    pic.text(24, ly + 75, "ANNOTATED BOX", 2, [200, 200, 200]);
    pic.fill_rect(220, ly + 74, 14, 14, [255, 80, 255]);
    pic.text(240, ly + 75, "EGO", 2, [200, 200, 200]);
    // Camera and ground truth on the right.
    let cx = bev + 16;
    pic.text(cx, 36, cam_name, 2, [230, 230, 230]);
    blit(&mut pic, cx, 56, cam_rgb, cw, ch);
    if let Some(g) = &gt {
        blit(&mut pic, cx, 56 + ch + 20, &g.rgb, g.width, g.height);
    }
    pic.write_png(path)
}
