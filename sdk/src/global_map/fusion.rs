//! The Bayesian log-odds update: per cell and class, `l = clamp(l + logit(p) - l_prior)`.
//!
//! Each class is an independent binary Bayes filter (as in OctoMap's occupancy update), fed
//! with the local map's softmax probability of that class. An observation equal to the prior
//! leaves the cell unchanged; the clamp bounds keep the map able to change its mind.

use half::slice::HalfFloatSliceExt;

use super::tile::{LogOdds, Tile};

/// Probabilities are clamped to `[PROBABILITY_EPS, 1 - PROBABILITY_EPS]` before the logit, so
/// 0, 1 and NaN give finite log-odds (NaN counts as 0).
pub const PROBABILITY_EPS: f32 = 1e-6;

/// `a * b + c`, fused when `fma` (only pass `true` in code compiled with the `fma` target
/// feature; elsewhere `mul_add` is a slow library call).
#[inline(always)]
pub(crate) fn madd(fma: bool, a: f32, b: f32, c: f32) -> f32 {
    if fma {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// `ln(x)` for positive normal f32, accurate to about 1e-7 absolute; branch-free, so loops
/// over slices vectorise.
#[inline(always)]
fn fast_ln(x: f32, fma: bool) -> f32 {
    let bits = x.to_bits();
    let exponent = ((bits >> 23) & 0xff) as i32 - 127;
    let mantissa = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // [1, 2)
    // Move the mantissa into [sqrt(1/2), sqrt(2)) so the series below converges fast.
    let big = mantissa > std::f32::consts::SQRT_2;
    let m = if big { mantissa * 0.5 } else { mantissa };
    let e = if big { exponent + 1 } else { exponent } as f32;
    // ln(m) = 2 atanh(z), z = (m - 1) / (m + 1), |z| < 0.172: the odd series to z^7
    // (the first term left out, 2 z^9 / 9, is below 3e-8).
    let z = (m - 1.0) / (m + 1.0);
    let z2 = z * z;
    let s = madd(fma, z2, 2.0 / 7.0, 2.0 / 5.0);
    let s = madd(fma, z2, s, 2.0 / 3.0);
    let s = madd(fma, z2, s, 2.0);
    madd(fma, e, std::f32::consts::LN_2, z * s)
}

/// [`logit`], with fused multiply-adds when `fma`.
#[inline(always)]
pub(crate) fn logit_with(p: f32, fma: bool) -> f32 {
    // Comparisons, not `max` / `min`: they compile to single min / max instructions, and a
    // NaN fails the first one and becomes PROBABILITY_EPS.
    let p = if p > PROBABILITY_EPS { p } else { PROBABILITY_EPS };
    let p = if p < 1.0 - PROBABILITY_EPS { p } else { 1.0 - PROBABILITY_EPS };
    fast_ln(p / (1.0 - p), fma)
}

/// `logit(p) = ln(p / (1 - p))`, with `p` clamped to `[PROBABILITY_EPS, 1 - PROBABILITY_EPS]`
/// (absolute error below 1e-6).
#[inline]
pub fn logit(p: f32) -> f32 {
    logit_with(p, false)
}

/// The logistic function, the inverse of [`logit`].
#[inline]
pub fn sigmoid(l: f32) -> f32 {
    1.0 / (1.0 + (-l).exp())
}

/// The constants of one map's update.
#[derive(Clone, Debug)]
pub(crate) struct Update {
    /// `logit(prior)` per class.
    pub(crate) prior_log_odds: Vec<f32>,
    pub(crate) min: f32,
    pub(crate) max: f32,
}

impl Update {
    /// Fuses one span of cells of a tile: flat cells `start .. start + len` (within one tile
    /// row), with `measured[k * classes + class]` the observed probability of cell
    /// `start + k`, replaced by its logit. `scratch` holds at least `len * classes` values
    /// (used for f16 storage). `classes` equals the prior's length; passing it as a constant
    /// lets the inlined loops specialise.
    ///
    /// # Shapes
    /// `measured`: `[len, classes]`.
    #[inline(always)]
    pub(crate) fn fuse_span(
        &self,
        classes: usize,
        fma: bool,
        tile: &mut Tile,
        (start, len): (usize, usize),
        measured: &mut [f32],
        scratch: &mut [f32],
    ) {
        let values = len * classes;
        let (Some(measured), Some(prior)) = (measured.get_mut(..values), self.prior_log_odds.get(..classes)) else {
            return;
        };
        for m in measured.iter_mut() {
            *m = logit_with(*m, fma);
        }
        if let Some(counts) = tile.counts.get_mut(start..start + len) {
            for c in counts {
                *c = c.saturating_add(1);
            }
        }
        let (min, max) = (self.min, self.max);
        let update = |l: &mut [f32]| {
            for (lc, mc) in l.chunks_exact_mut(classes).zip(measured.chunks_exact(classes)) {
                for ((l, &m), &p) in lc.iter_mut().zip(mc).zip(prior) {
                    let v = *l + (m - p);
                    let v = if v < min { min } else { v };
                    *l = if v > max { max } else { v };
                }
            }
        };
        let range = start * classes..start * classes + values;
        match &mut tile.log_odds {
            LogOdds::F32(v) => {
                if let Some(l) = v.get_mut(range) {
                    update(l);
                }
            }
            LogOdds::F16(v) => {
                if let (Some(l16), Some(buf)) = (v.get_mut(range), scratch.get_mut(..values)) {
                    l16.convert_to_f32_slice(buf);
                    update(buf);
                    l16.convert_from_f32_slice(buf);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_logit_matches_f64() {
        let mut worst = 0.0f64;
        for i in 0..=200_000 {
            let p = i as f32 / 200_000.0;
            let pc = p.max(PROBABILITY_EPS).min(1.0 - PROBABILITY_EPS) as f64;
            let exact = (pc / (1.0 - pc)).ln();
            worst = worst.max((logit(p) as f64 - exact).abs());
        }
        assert!(worst < 1e-6, "worst logit error {worst}");
        assert!(logit(f32::NAN).is_finite() && logit(0.0) < -13.0 && logit(1.0) > 13.0);
        assert!((sigmoid(logit(0.3)) - 0.3).abs() < 1e-6);
        // The fused variant agrees (mul_add is exact or better, whatever the CPU).
        for i in 1..1000 {
            let p = i as f32 / 1000.0;
            assert!((logit_with(p, true) - logit(p)).abs() < 1e-6, "p = {p}");
        }
    }
}
