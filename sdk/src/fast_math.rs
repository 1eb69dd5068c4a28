//! Branch-free f32 building blocks that vectorise: floors without float-to-int casts, and
//! `ln` / `exp` accurate to about 1e-7 (used where a frame evaluates them hundreds of
//! thousands of times: binning points, the log-odds update, the softmax).

/// 2^23: adding it to an f32 in [0, 2^23) rounds that value to an integer.
const TWO_POW_23: f32 = 8_388_608.0;

/// `(floor(v), floor(v) as u32)` for `v` in [0, 2^23), branch-free and without a
/// float-to-int conversion (which does not vectorise on x86-64's baseline): adding 2^23
/// rounds `v` to the nearest integer, read back from the bits; one is taken off if that
/// rounded up.
#[inline(always)]
pub(crate) fn floor_below_2_pow_23(v: f32) -> (f32, u32) {
    let t = v + TWO_POW_23;
    let nearest = t - TWO_POW_23;
    let above = (nearest > v) as u32;
    // 1.0 where it rounded up, else 0.0, by a mask rather than a select (which the x86
    // back end may turn into an unpredictable branch in scalar code).
    let one_if_above = f32::from_bits(1.0f32.to_bits() & above.wrapping_neg());
    (nearest - one_if_above, t.to_bits().wrapping_sub(TWO_POW_23.to_bits()).wrapping_sub(above))
}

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

/// The bits of an f32's mantissa.
pub(crate) const MANTISSA_BITS: u32 = 0x007f_ffff;

/// The exponent bits of 1.0: or-ed with a mantissa, a value in [1, 2).
pub(crate) const ONE_EXPONENT_BITS: u32 = 0x3f80_0000;

/// The odd series of `ln(m) = 2 atanh(z)` in `z^2`, highest power first: `ln(m) = z (c0 z^6 +
/// c1 z^4 + c2 z^2 + c3)`. Shared by [`fast_ln`] and the vector kernels that mirror it bit
/// for bit.
pub(crate) const LN_SERIES: [f32; 4] = [2.0 / 7.0, 2.0 / 5.0, 2.0 / 3.0, 2.0];

/// `ln(x)` for positive normal f32, accurate to about 1e-7 absolute; branch-free, so loops
/// over slices vectorise.
#[inline(always)]
pub(crate) fn fast_ln(x: f32, fma: bool) -> f32 {
    let bits = x.to_bits();
    let exponent = ((bits >> 23) & 0xff) as i32 - 127;
    let mantissa = f32::from_bits((bits & MANTISSA_BITS) | ONE_EXPONENT_BITS); // [1, 2)
                                                                               // Move the mantissa into [sqrt(1/2), sqrt(2)) so the series below converges fast.
    let big = mantissa > std::f32::consts::SQRT_2;
    let m = if big { mantissa * 0.5 } else { mantissa };
    let e = if big { exponent + 1 } else { exponent } as f32;
    // ln(m) = 2 atanh(z), z = (m - 1) / (m + 1), |z| < 0.172: the odd series to z^7
    // (the first term left out, 2 z^9 / 9, is below 3e-8).
    let z = (m - 1.0) / (m + 1.0);
    let z2 = z * z;
    let [c0, c1, c2, c3] = LN_SERIES;
    let s = madd(fma, z2, c0, c1);
    let s = madd(fma, z2, s, c2);
    let s = madd(fma, z2, s, c3);
    madd(fma, e, std::f32::consts::LN_2, z * s)
}

/// 1.5 * 2^23: adding it to an f32 of magnitude below 2^22 rounds that value to the nearest
/// integer, which the low mantissa bits then hold in two's complement.
const ROUND_MAGIC: f32 = 12_582_912.0;

/// Below this `exp_non_positive` returns 0 (e^-87.3 is the smallest normal f32).
const EXP_MIN_ARG: f32 = -87.0;

/// `e^x` for `x <= 0` (as in a softmax after subtracting the maximum), relative error about
/// 2e-7; `x < -87` gives 0 and NaN gives NaN. Branch-free: `x = n ln 2 + r`, `|r| <= ln 2 / 2`,
/// a degree-6 polynomial for `e^r`, and `2^n` built from its exponent bits.
#[inline(always)]
pub(crate) fn exp_non_positive(x: f32) -> f32 {
    // Comparisons, not `max`: single instructions, NaN kept (it fails the comparison).
    let underflow = x < EXP_MIN_ARG;
    let x = if underflow { EXP_MIN_ARG } else { x };
    let t = x * std::f32::consts::LOG2_E + ROUND_MAGIC;
    let n = t - ROUND_MAGIC;
    let n_int = t.to_bits().wrapping_sub(ROUND_MAGIC.to_bits()) as i32;
    // ln 2 in two parts, so n * LN2_HI is exact for |n| < 2^8.
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0 / 720.0;
    let p = p * r + 1.0 / 120.0;
    let p = p * r + 1.0 / 24.0;
    let p = p * r + 1.0 / 6.0;
    let p = p * r + 0.5;
    let p = p * r + 1.0;
    let p = p * r + 1.0;
    // n in [-126, 0]: 2^n is a normal f32.
    let scale = f32::from_bits(((n_int + 127) as u32) << 23);
    let e = p * scale;
    f32::from_bits(e.to_bits() & ((!underflow) as u32).wrapping_neg())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_is_exact() {
        for v in [
            0.0f32,
            -0.0,
            0.25,
            0.5,
            0.999_999_94,
            1.0,
            1.5,
            2.5,
            3.0,
            199.999_98,
            399.5,
            4_194_303.5,
            8_388_607.0,
        ] {
            let (f, i) = floor_below_2_pow_23(v);
            assert_eq!((f, i), (v.floor(), v.floor() as u32), "{v}");
        }
    }

    #[test]
    fn exp_matches_f64() {
        let mut worst = 0.0f64;
        for i in 0..=1_000_000 {
            let x = -87.0 * i as f32 / 1_000_000.0;
            let exact = (x as f64).exp();
            worst = worst.max(((exp_non_positive(x) as f64) - exact).abs() / exact);
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert_eq!(exp_non_positive(0.0), 1.0);
        assert_eq!(exp_non_positive(-88.0), 0.0);
        assert_eq!(exp_non_positive(f32::NEG_INFINITY), 0.0);
        assert!(exp_non_positive(f32::NAN).is_nan());
    }
}
