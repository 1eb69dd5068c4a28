//! A picture for people to check a generated keyframe: the LiDAR sweep seen from above in the
//! ego frame (coloured by intensity, annotation boxes outlined, ego in the centre) beside one
//! camera image, with a legend.

use std::path::Path;

use super::geom2::V2;
use super::map_png::write_png;
use lidar2map::Result;

/// An RGB canvas.
#[derive(Clone, Debug)]
pub struct Canvas {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Packed RGB, top row first.
    pub rgb: Vec<u8>,
}

/// 3 x 5 glyphs (rows top to bottom, 3 bits each, most significant = left).
fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_uppercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [3, 4, 4, 4, 3],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [3, 4, 5, 5, 3],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 2],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [2, 5, 5, 5, 2],
        'P' => [6, 5, 6, 4, 4],
        'Q' => [2, 5, 5, 6, 3],
        'R' => [6, 5, 6, 5, 5],
        'S' => [3, 4, 2, 1, 6],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        '+' => [0, 2, 7, 2, 0],
        '-' => [0, 0, 7, 0, 0],
        '.' => [0, 0, 0, 0, 2],
        ',' => [0, 0, 0, 2, 4],
        '_' => [0, 0, 0, 0, 7],
        '/' => [1, 1, 2, 4, 4],
        ':' => [0, 2, 0, 2, 0],
        '(' => [2, 4, 4, 4, 2],
        ')' => [2, 1, 1, 1, 2],
        '=' => [0, 7, 0, 7, 0],
        _ => [0; 5],
    }
}

/// A colour for LiDAR intensity (0 dark blue, about 50 yellow, 100 and more red).
pub fn intensity_colour(v: f32) -> [u8; 3] {
    let t = (v / 100.0).clamp(0.0, 1.0);
    let stops: [(f32, [f32; 3]); 5] = [
        (0.0, [40.0, 50.0, 160.0]),
        (0.12, [40.0, 150.0, 230.0]),
        (0.3, [60.0, 210.0, 120.0]),
        (0.55, [250.0, 220.0, 40.0]),
        (1.0, [240.0, 40.0, 30.0]),
    ];
    for w in stops.windows(2) {
        let ((a, ca), (b, cb)) = (w[0], w[1]);
        if t <= b {
            let k = (t - a) / (b - a);
            return [0, 1, 2].map(|i| (ca[i] + (cb[i] - ca[i]) * k) as u8);
        }
    }
    [240, 40, 30]
}

impl Canvas {
    /// A canvas filled with `bg`.
    pub fn new(width: usize, height: usize, bg: [u8; 3]) -> Self {
        let mut rgb = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            rgb.extend_from_slice(&bg);
        }
        Canvas { width, height, rgb }
    }

    /// Sets one pixel (ignored outside the canvas).
    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A filled rectangle.
    pub fn rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: [u8; 3]) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.put(xx, yy, c);
            }
        }
    }

    /// A line (Bresenham-free: dense sampling).
    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), c: [u8; 3]) {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            self.put((a.0 + (b.0 - a.0) * t).round() as i64, (a.1 + (b.1 - a.1) * t).round() as i64, c);
        }
    }

    /// Text in the 3 x 5 font, each font pixel `scale` pixels.
    pub fn text(&mut self, x: i64, y: i64, s: &str, scale: i64, c: [u8; 3]) {
        for (i, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..3 {
                    if bits & (4 >> col) != 0 {
                        self.rect(x + (i as i64 * 4 + col) * scale, y + row as i64 * scale, scale, scale, c);
                    }
                }
            }
        }
    }

    /// Copies an RGB image in at (x, y).
    pub fn blit(&mut self, x: usize, y: usize, rgb: &[u8], w: usize, h: usize) {
        for yy in 0..h {
            for xx in 0..w {
                let i = (yy * w + xx) * 3;
                if let Some(px) = rgb.get(i..i + 3) {
                    self.put((x + xx) as i64, (y + yy) as i64, [px[0], px[1], px[2]]);
                }
            }
        }
    }
}

/// An oriented box outline in the ego frame (centre, yaw, length, width).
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

/// Draws the preview: `points_in_ego` (x, y, z, intensity), boxes, and a camera image.
pub fn write_preview(
    path: &Path,
    title: &str,
    points_in_ego: &[[f32; 4]],
    boxes: &[BoxInEgo],
    camera: (&str, &[u8], usize, usize),
) -> Result<()> {
    let (bev, res) = (800usize, 0.1f64);
    let (cam_name, cam_rgb, cw, ch) = camera;
    let width = bev + 24 + cw.max(420);
    let height = (bev + 40).max(ch + 300);
    let mut c = Canvas::new(width, height, [18, 18, 22]);
    c.text(8, 8, title, 3, [230, 230, 230]);
    let (ox, oy) = (0i64, 36i64);
    c.rect(ox, oy, bev as i64, bev as i64, [0, 0, 0]);
    // Ego frame: x forward = up, y left = left. 1 px = 0.1 m; the ego at the centre.
    let to_px =
        |x: f64, y: f64| (ox as f64 + bev as f64 * 0.5 - y / res, oy as f64 + bev as f64 * 0.5 - x / res);
    for ring_m in [10.0, 20.0, 30.0] {
        let n = 720;
        for k in 0..n {
            let a = k as f64 / n as f64 * std::f64::consts::TAU;
            let (px, py) = to_px(ring_m * a.cos(), ring_m * a.sin());
            c.put(px as i64, py as i64, [60, 60, 70]);
        }
    }
    // Brightest last, so that thin paint lines are not hidden by their darker neighbours.
    let mut order: Vec<&[f32; 4]> = points_in_ego.iter().collect();
    order.sort_by(|a, b| a[3].total_cmp(&b[3]));
    for p in order {
        let (px, py) = to_px(p[0] as f64, p[1] as f64);
        let (px, py) = (px as i64, py as i64);
        if px >= ox && py >= oy && px < ox + bev as i64 && py < oy + bev as i64 {
            c.put(px, py, intensity_colour(p[3]));
        }
    }
    let draw_box = |b: &BoxInEgo, colour: [u8; 3], c: &mut Canvas| {
        let f = V2::from_angle(b.yaw_rad);
        let l = f.left();
        let pts = [
            b.center + f * (b.length_m * 0.5) + l * (b.width_m * 0.5),
            b.center - f * (b.length_m * 0.5) + l * (b.width_m * 0.5),
            b.center - f * (b.length_m * 0.5) - l * (b.width_m * 0.5),
            b.center + f * (b.length_m * 0.5) - l * (b.width_m * 0.5),
        ];
        for i in 0..4 {
            let (a, bb) = (pts[i], pts[(i + 1) % 4]);
            c.line(to_px(a.x, a.y), to_px(bb.x, bb.y), colour);
        }
    };
    for b in boxes {
        draw_box(b, [255, 255, 255], &mut c);
    }
    let ego = BoxInEgo {
        center: V2::new(super::ego::CENTER_AHEAD_OF_ORIGIN_M, 0.0),
        yaw_rad: 0.0,
        length_m: 4.08,
        width_m: 1.73,
    };
    draw_box(&ego, [255, 80, 255], &mut c);
    c.text(
        ox + 6,
        oy + bev as i64 - 22,
        "LIDAR FROM ABOVE, EGO FRAME, 80 M X 80 M, RINGS 10/20/30 M",
        2,
        [200, 200, 200],
    );
    let (cx, cy) = (bev + 24, 36usize);
    c.text(cx as i64, cy as i64, cam_name, 2, [230, 230, 230]);
    c.blit(cx, cy + 14, cam_rgb, cw, ch);
    // Legend.
    let ly = (cy + ch + 40) as i64;
    c.text(cx as i64, ly, "LIDAR INTENSITY (0-255)", 2, [230, 230, 230]);
    for k in 0..400i64 {
        c.rect(cx as i64 + k, ly + 16, 1, 22, intensity_colour(k as f32 * 0.25 * 1.0001));
    }
    for (k, label) in [(0, "0"), (100, "25"), (200, "50"), (300, "75"), (396, "100+")] {
        c.rect(cx as i64 + k, ly + 38, 2, 6, [230, 230, 230]);
        c.text(cx as i64 + k - 2, ly + 48, label, 2, [230, 230, 230]);
    }
    c.text(cx as i64, ly + 76, "ASPHALT 3-10, CONCRETE 20-40, PAINT 60-100", 2, [200, 200, 200]);
    c.rect(cx as i64, ly + 100, 14, 14, [255, 255, 255]);
    c.text(cx as i64 + 22, ly + 102, "ANNOTATED BOX (SAMPLE_ANNOTATION)", 2, [200, 200, 200]);
    c.rect(cx as i64, ly + 124, 14, 14, [255, 80, 255]);
    c.text(cx as i64 + 22, ly + 126, "EGO VEHICLE", 2, [200, 200, 200]);
    write_png(path, width as u32, height as u32, png::ColorType::Rgb, &c.rgb)
}
