//! Line plots (loss curves, validation mIoU) written as PNG with axes, tick labels and a
//! legend, drawn on the crate's [`Picture`].

use std::path::Path;

use lidar2map::Result;

use crate::data::preview::Picture;

/// One line of a plot.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// Line colour.
    pub colour: [u8; 3],
    /// `(x, y)` points in drawing order (non-finite values are skipped).
    pub points: Vec<(f64, f64)>,
}

/// Colours for successive series.
pub const PALETTE: [[u8; 3]; 6] =
    [[20, 20, 20], [30, 110, 220], [230, 80, 30], [40, 160, 60], [160, 60, 200], [200, 160, 0]];

const WIDTH: usize = 900;
const HEIGHT: usize = 540;
const LEFT: usize = 90;
const RIGHT: usize = 20;
const TOP: usize = 40;
const BOTTOM: usize = 110;

fn tick_label(v: f64) -> String {
    if v.abs() >= 100.0 || v == 0.0 {
        format!("{v:.0}")
    } else if v.abs() >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.3}")
    }
}

fn line(pic: &mut Picture, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3]) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
        if x >= 0.0 && y >= 0.0 {
            pic.fill_rect(x as usize, y as usize, 2, 2, c);
        }
    }
}

/// Renders `series` with x label `x_label`, title `title`; `y_range` fixes the y axis (else
/// it fits the data).
pub fn render_plot(title: &str, x_label: &str, series: &[Series], y_range: Option<(f64, f64)>) -> Picture {
    let mut pic = Picture::new(WIDTH, HEIGHT, [255, 255, 255]);
    let finite =
        || series.iter().flat_map(|s| s.points.iter()).filter(|(x, y)| x.is_finite() && y.is_finite());
    let (mut x_min, mut x_max) = finite().fold((f64::MAX, f64::MIN), |(a, b), &(x, _)| (a.min(x), b.max(x)));
    let (mut y_min, mut y_max) = y_range
        .unwrap_or_else(|| finite().fold((f64::MAX, f64::MIN), |(a, b), &(_, y)| (a.min(y), b.max(y))));
    if x_min > x_max {
        (x_min, x_max) = (0.0, 1.0);
    }
    if y_min > y_max {
        (y_min, y_max) = (0.0, 1.0);
    }
    if x_max - x_min < 1e-12 {
        x_max = x_min + 1.0;
    }
    if y_max - y_min < 1e-12 {
        y_max = y_min + 1.0;
    }
    let (pw, ph) = ((WIDTH - LEFT - RIGHT) as f64, (HEIGHT - TOP - BOTTOM) as f64);
    let px = |x: f64| LEFT as f64 + (x - x_min) / (x_max - x_min) * pw;
    let py = |y: f64| TOP as f64 + (1.0 - (y - y_min) / (y_max - y_min)) * ph;
    pic.text(LEFT, 10, title, 2, [0, 0, 0]);
    for k in 0..=5 {
        let t = k as f64 / 5.0;
        let (yv, xv) = (y_min + t * (y_max - y_min), x_min + t * (x_max - x_min));
        let (y, x) = (py(yv) as usize, px(xv) as usize);
        pic.fill_rect(LEFT, y, WIDTH - LEFT - RIGHT, 1, [225, 225, 225]);
        pic.fill_rect(x, TOP, 1, HEIGHT - TOP - BOTTOM, [225, 225, 225]);
        let yl = tick_label(yv);
        pic.text(LEFT.saturating_sub(6 + yl.len() * 12), y.saturating_sub(7), &yl, 2, [60, 60, 60]);
        let xl = tick_label(xv);
        pic.text(x.saturating_sub(xl.len() * 6), HEIGHT - BOTTOM + 8, &xl, 2, [60, 60, 60]);
    }
    pic.fill_rect(LEFT, TOP, 2, HEIGHT - TOP - BOTTOM, [0, 0, 0]);
    pic.fill_rect(LEFT, HEIGHT - BOTTOM, WIDTH - LEFT - RIGHT, 2, [0, 0, 0]);
    pic.text(
        LEFT + (WIDTH - LEFT - RIGHT) / 2 - x_label.len() * 6,
        HEIGHT - BOTTOM + 30,
        x_label,
        2,
        [0, 0, 0],
    );
    for s in series {
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .map(|&(x, y)| (px(x), py(y.clamp(y_min, y_max))))
            .collect();
        for w in pts.windows(2) {
            line(&mut pic, w[0], w[1], s.colour);
        }
        if let [only] = pts.as_slice() {
            pic.fill_rect(only.0 as usize, only.1 as usize, 4, 4, s.colour);
        }
    }
    let (mut x, y) = (LEFT, HEIGHT - BOTTOM + 62);
    for s in series {
        pic.fill_rect(x, y, 14, 14, s.colour);
        pic.text(x + 18, y, &s.name, 2, [0, 0, 0]);
        x += 18 + s.name.len() * 12 + 20;
    }
    pic
}

/// Renders and writes a plot (see [`render_plot`]) as PNG.
pub fn write_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    series: &[Series],
    y_range: Option<(f64, f64)>,
) -> Result<()> {
    render_plot(title, x_label, series, y_range).write_png(path)
}

/// Moving average over a window of `window` points (for noisy per-step losses).
pub fn smooth(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let window = window.max(1);
    let mut out = Vec::with_capacity(points.len());
    let mut sum = 0.0;
    for (i, &(x, y)) in points.iter().enumerate() {
        sum += y;
        if i >= window {
            sum -= points[i - window].1;
        }
        out.push((x, sum / (i + 1).min(window) as f64));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plot_draws_lines_and_legend() {
        let s = Series {
            name: "loss".into(),
            colour: [200, 0, 0],
            points: (0..50).map(|i| (i as f64, 1.0 / (1.0 + i as f64))).collect(),
        };
        let pic = render_plot("test", "step", std::slice::from_ref(&s), None);
        let red = pic.rgb.chunks(3).filter(|p| p == &[200, 0, 0]).count();
        assert!(red > 500, "{red} line pixels");
        assert_eq!(
            smooth(&[(0.0, 1.0), (1.0, 3.0), (2.0, 5.0)], 2),
            vec![(0.0, 1.0), (1.0, 2.0), (2.0, 4.0)]
        );
    }
}
