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
