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

/// `ln(x)` for positive normal f32, accurate to about 1e-7 absolute; branch-free, so loops
/// over slices vectorise.
#[inline(always)]
fn fast_ln(x: f32) -> f32 {
    let bits = x.to_bits();
    let exponent = ((bits >> 23) & 0xff) as i32 - 127;
    let mantissa = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // [1, 2)
    // Move the mantissa into [sqrt(1/2), sqrt(2)) so the series below converges fast.
    let big = mantissa > std::f32::consts::SQRT_2;
    let m = if big { mantissa * 0.5 } else { mantissa };
    let e = if big { exponent + 1 } else { exponent } as f32;
    // ln(m) = 2 atanh(z), z = (m - 1) / (m + 1), |z| < 0.172: the odd series to z^9.
    let z = (m - 1.0) / (m + 1.0);
    let z2 = z * z;
    let series = 2.0 + z2 * (2.0 / 3.0 + z2 * (2.0 / 5.0 + z2 * (2.0 / 7.0 + z2 * (2.0 / 9.0))));
    e * std::f32::consts::LN_2 + z * series
}

/// `logit(p) = ln(p / (1 - p))`, with `p` clamped to `[PROBABILITY_EPS, 1 - PROBABILITY_EPS]`.
#[inline(always)]
pub fn logit(p: f32) -> f32 {
    // `max` / `min` return the other operand for NaN.
    let p = p.max(PROBABILITY_EPS).min(1.0 - PROBABILITY_EPS);
    fast_ln(p / (1.0 - p))
}

/// The logistic function, the inverse of [`logit`].
#[inline]
pub fn sigmoid(l: f32) -> f32 {
    1.0 / (1.0 + (-l).exp())
}

/// Replaces probabilities by their logits, in place.
#[inline]
pub(crate) fn logits_in_place(values: &mut [f32]) {
    for v in values.iter_mut() {
        *v = logit(*v);
    }
}

/// The constants of one map's update.
#[derive(Clone, Debug)]
pub(crate) struct Update {
    /// `logit(prior)` per class.
    pub(crate) prior_log_odds: Vec<f32>,
    pub(crate) min: f32,
    pub(crate) max: f32,
}

#[inline]
fn update_f32(l: &mut [f32], measured_logit: &[f32], prior: f32, min: f32, max: f32) {
    for (l, &m) in l.iter_mut().zip(measured_logit) {
        *l = (*l + (m - prior)).clamp(min, max);
    }
}

impl Update {
    /// Fuses one span of cells of a tile: flat cells `start .. start + len` (within one tile
    /// row), with `measured_logits[class * len + k]` the logit of the observation of cell
    /// `start + k`. `scratch` holds at least `len` values (used for f16 storage).
    pub(crate) fn fuse_span(
        &self,
        tile: &mut Tile,
        start: usize,
        len: usize,
        measured_logits: &[f32],
        scratch: &mut [f32],
    ) {
        let n = tile.counts.len();
        if let Some(counts) = tile.counts.get_mut(start..start + len) {
            for c in counts {
                *c = c.saturating_add(1);
            }
        }
        for (class, &prior) in self.prior_log_odds.iter().enumerate() {
            let Some(measured) = measured_logits.get(class * len..(class + 1) * len) else { return };
            let range = class * n + start..class * n + start + len;
            match &mut tile.log_odds {
                LogOdds::F32(v) => {
                    if let Some(l) = v.get_mut(range) {
                        update_f32(l, measured, prior, self.min, self.max);
                    }
                }
                LogOdds::F16(v) => {
                    if let (Some(l16), Some(buf)) = (v.get_mut(range), scratch.get_mut(..len)) {
                        l16.convert_to_f32_slice(buf);
                        update_f32(buf, measured, prior, self.min, self.max);
                        l16.convert_from_f32_slice(buf);
                    }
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
    }
}
