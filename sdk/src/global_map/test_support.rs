//! Helpers shared by the global map's tests: a seeded generator and synthetic local maps.

/// SplitMix64: a small seeded generator for reproducible test inputs.
pub(crate) struct Rng(pub(crate) u64);

impl Rng {
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub(crate) fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller).
    pub(crate) fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// Softmax of `logits` into `out`.
pub(crate) fn softmax(logits: &[f64], out: &mut [f32]) {
    let m = logits.iter().cloned().fold(f64::MIN, f64::max);
    let e: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
    let s: f64 = e.iter().sum();
    for (o, v) in out.iter_mut().zip(e) {
        *o = (v / s) as f32;
    }
}

/// A `[classes, rows, cols]` local map whose class-`c` plane is `f(c, x_in_ego, y_in_ego)`.
pub(crate) fn local_map_from(
    grid: &crate::GridSpec,
    classes: usize,
    f: impl Fn(usize, f32, f32) -> f32,
) -> Vec<f32> {
    let (rows, cols) = (grid.rows(), grid.cols());
    let mut out = vec![0.0; classes * rows * cols];
    for c in 0..classes {
        for r in 0..rows {
            for k in 0..cols {
                let (x, y) = grid.cell_centre_m(r, k);
                out[(c * rows + r) * cols + k] = f(c, x, y);
            }
        }
    }
    out
}

/// Frame `k` of a synthetic drive: a map-setting local map with random probabilities (the
/// logits inside the default clamp bounds) and a pose 7 m further along a gentle curve.
pub(crate) fn drive_frame(k: usize) -> (Vec<f32>, crate::pose::Pose) {
    let grid = crate::GridSpec::MAP_SETTING;
    let cells = grid.cells();
    let mut rng = Rng(1000 + k as u64);
    let mut p = vec![0.0f32; 4 * cells];
    for cell in 0..cells {
        let mut sum = 0.0;
        for c in 1..4 {
            let v = 0.15 + 0.13 * rng.uniform() as f32;
            p[c * cells + cell] = v;
            sum += v;
        }
        p[cell] = 1.0 - sum;
    }
    let k = k as f64;
    (p, crate::pose::Pose::from_xy_yaw(100.0 + 7.0 * k, 50.0 + 3.0 * (0.2 * k).sin(), 0.1 * k))
}

/// Integrates `frames` into `map`.
pub(crate) fn integrate_frames(map: &mut super::GlobalMap, frames: std::ops::Range<usize>) {
    let grid = crate::GridSpec::MAP_SETTING;
    for k in frames {
        let (p, pose) = drive_frame(k);
        map.integrate(super::LocalMapView::new(&grid, 4, &p).unwrap(), &pose).unwrap();
    }
}

/// Asserts that two maps hold the same tiles with the same values and trajectories of the
/// same length.
pub(crate) fn assert_same_map(a: &super::GlobalMap, b: &super::GlobalMap) {
    assert_eq!(a.tile_keys(), b.tile_keys());
    for key in a.tile_keys() {
        assert!(a.tile_for_tests(key) == b.tile_for_tests(key), "{key} differs");
    }
    assert_eq!(a.trajectory().len(), b.trajectory().len());
    for (p, q) in a.trajectory().iter().zip(b.trajectory()) {
        let (u, v) = (p.transform_point([1.0, 2.0, 3.0]), q.transform_point([1.0, 2.0, 3.0]));
        assert!((0..3).all(|i| (u[i] - v[i]).abs() < 1e-9), "{u:?} vs {v:?}");
    }
    assert_eq!(a.config(), b.config());
}
