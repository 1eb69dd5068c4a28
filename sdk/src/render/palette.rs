//! Colours shared by all pictures: one colour per class index, plus the fixed colours of the
//! picture furniture.

/// Background of pictures and of cells labelled class 0 (background).
pub const BACKGROUND: [u8; 3] = [24, 26, 30];
/// LiDAR points seen from above.
pub const POINT_GREY: [u8; 3] = [120, 124, 130];
/// Text, scale bars and the ego marker.
pub const FOREGROUND: [u8; 3] = [235, 235, 235];
/// Panel (legend) fill.
pub const PANEL: [u8; 3] = [40, 43, 50];
/// Panel border.
pub const PANEL_BORDER: [u8; 3] = [90, 95, 105];

/// Class colours: background, then well-separated hues (divider amber, pedestrian crossing
/// blue, boundary red in the map setting; vehicle amber in the vehicle setting).
const CLASS_COLOURS: [[u8; 3]; 10] = [
    BACKGROUND,
    [255, 176, 0],
    [30, 144, 255],
    [235, 45, 80],
    [60, 200, 90],
    [190, 90, 230],
    [0, 210, 200],
    [250, 120, 30],
    [150, 210, 40],
    [255, 105, 180],
];

/// The colour of class `class`. Classes past the table get a deterministic, distinct-looking
/// colour from a hue walk by the golden angle.
pub fn class_colour(class: usize) -> [u8; 3] {
    if let Some(c) = CLASS_COLOURS.get(class) {
        return *c;
    }
    let hue = (class as f32 * 137.507_77) % 360.0;
    hsv_to_rgb(hue, 0.75, 0.95)
}

/// Linear mix of two colours: `t = 0` gives `a`, `t = 1` gives `b` (clamped).
pub fn mix(a: [u8; 3], b: [u8; 3], t: f32) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let m = |x: u8, y: u8| (x as f32 + (y as f32 - x as f32) * t).round() as u8;
    [m(a[0], b[0]), m(a[1], b[1]), m(a[2], b[2])]
}

/// A LiDAR point's colour from its intensity (the readers' 0..1 reflectivity: dark blue, cyan,
/// green, yellow, red from 0.4 up, i.e. 100 on nuScenes' 0..255).
pub fn intensity_colour(intensity: f32) -> [u8; 3] {
    let t = if intensity.is_nan() { 0.0 } else { (intensity / 0.4).clamp(0.0, 1.0) };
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
            return [0, 1, 2].map(|i| (ca[i] + (cb[i] - ca[i]) * k).round() as u8);
        }
    }
    [240, 40, 30]
}

/// HSV (hue in degrees, saturation and value in [0, 1]) to RGB.
pub fn hsv_to_rgb(hue_deg: f32, saturation: f32, value: f32) -> [u8; 3] {
    let h = hue_deg.rem_euclid(360.0) / 60.0;
    let c = value * saturation;
    let x = c * (1.0 - (h % 2.0 - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = value - c;
    let to = |v: f32| ((v + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    [to(r), to(g), to(b)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_colours_are_distinct() {
        let colours: Vec<_> = (0..40).map(class_colour).collect();
        for i in 0..colours.len() {
            for j in i + 1..colours.len() {
                assert_ne!(colours[i], colours[j], "classes {i} and {j}");
            }
        }
        assert_eq!(class_colour(0), BACKGROUND);
    }

    #[test]
    fn mix_and_hsv() {
        assert_eq!(mix([0, 0, 0], [200, 100, 50], 0.5), [100, 50, 25]);
        assert_eq!(mix([0, 0, 0], [200, 100, 50], 7.0), [200, 100, 50]);
        assert_eq!(hsv_to_rgb(0.0, 1.0, 1.0), [255, 0, 0]);
        assert_eq!(hsv_to_rgb(120.0, 1.0, 1.0), [0, 255, 0]);
        assert_eq!(hsv_to_rgb(240.0, 1.0, 1.0), [0, 0, 255]);
    }

    #[test]
    fn intensity_colours_run_blue_to_red() {
        assert_eq!(intensity_colour(0.0), [40, 50, 160]);
        assert_eq!(intensity_colour(1.0), [240, 40, 30]);
        assert_eq!(intensity_colour(f32::NAN), [40, 50, 160]);
    }
}
