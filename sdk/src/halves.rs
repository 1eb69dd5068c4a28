//! The f32 → f16 conversion of point features for FP16 models, into a buffer kept from frame
//! to frame (the engine's, for features given as f32; the pillarizer's portable passes).
//!
//! Rounding is to nearest, ties to even, as [`f16::from_f32`]: the result is the same bit for
//! bit on every path. Where the CPU has AVX-512 F, sixteen values are converted per
//! instruction; elsewhere `half`'s slice conversion (F16C where the CPU has it) does it.

use half::f16;
use half::slice::HalfFloatSliceExt;

/// Converts `src` into `dst`, which ends up `src.len()` long. `dst`'s allocation is reused:
/// only values beyond its previous length are initialised before being overwritten.
pub(crate) fn convert_into(src: &[f32], dst: &mut Vec<f16>) {
    dst.resize(src.len(), f16::ZERO);
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512 F (checked just above).
        unsafe { convert_avx512(src, dst) };
        return;
    }
    dst.convert_from_f32_slice(src);
}

/// Sixteen values per step, the last `len % 16` one by one with [`f16::from_f32`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn convert_avx512(src: &[f32], dst: &mut [f16]) {
    use std::arch::x86_64::*;
    let src_chunks = src.chunks_exact(16);
    let src_tail = src_chunks.remainder();
    let mut dst_chunks = dst.chunks_exact_mut(16);
    for (s, d) in src_chunks.zip(&mut dst_chunks) {
        // SAFETY: `s` holds 16 f32 and `d` 16 f16 (32 bytes); unaligned load and store.
        unsafe {
            let h = crate::simd512::to_f16_nearest(_mm512_loadu_ps(s.as_ptr()));
            _mm256_storeu_si256(d.as_mut_ptr().cast(), h);
        }
    }
    for (s, d) in src_tail.iter().zip(dst_chunks.into_remainder()) {
        *d = f16::from_f32(*s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every 251st f32 bit pattern (both signs, zeros, subnormals, the f16 overflow and
    /// underflow boundaries, infinities), converted in one slice, against `from_f32`.
    #[test]
    fn conversion_matches_from_f32_bit_for_bit() {
        let mut src: Vec<f32> =
            (0..=u32::MAX).step_by(251).map(f32::from_bits).filter(|v| !v.is_nan()).collect();
        src.extend([0.0, -0.0, 65504.0, 65519.99, 65520.0, -65520.0, 6.0e-8, 2.98e-8, 2.9802322e-8]);
        src.extend([f32::INFINITY, f32::NEG_INFINITY, f32::MIN_POSITIVE, f32::MAX, 1.0 + f32::EPSILON]);
        let mut dst = Vec::new();
        convert_into(&src, &mut dst);
        assert_eq!(dst.len(), src.len());
        for (i, (&s, &d)) in src.iter().zip(&dst).enumerate() {
            assert_eq!(d.to_bits(), f16::from_f32(s).to_bits(), "value {i}: {s:e} ({:#010x})", s.to_bits());
        }
    }

    /// Every length from 0 to 40 (all tails), into a buffer that shrinks and grows.
    #[test]
    fn every_length_and_a_reused_buffer() {
        let src: Vec<f32> = (0..40).map(|i| i as f32 * 0.37 - 5.0).collect();
        let mut dst = vec![f16::from_f32(99.0); 7];
        for len in (0..=40).chain((0..=40).rev()) {
            convert_into(&src[..len], &mut dst);
            let expected: Vec<u16> = src[..len].iter().map(|&v| f16::from_f32(v).to_bits()).collect();
            let found: Vec<u16> = dst.iter().map(|v| v.to_bits()).collect();
            assert_eq!(found, expected, "length {len}");
        }
    }
}
