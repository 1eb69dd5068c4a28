//! Small AVX-512 building blocks shared by the intrinsics passes ([`crate::pillars`]'s and the
//! global map's), so each is written once.

use std::arch::x86_64::*;

/// Sixteen `[a, b, c, d]` records from four vectors of sixteen lanes (a 4 x 16 transpose):
/// record `j` (`[a[j], b[j], c[j], d[j]]`) is lanes `4j % 16 .. 4j % 16 + 4` of result `j / 4`,
/// so storing the four results one after the other writes the records in order.
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn transpose_4x16(a: __m512, b: __m512, c: __m512, d: __m512) -> [__m512; 4] {
    // Per 128-bit block q, record 4q + k ends up in r_k's block q.
    let ab_lo = _mm512_unpacklo_ps(a, b);
    let ab_hi = _mm512_unpackhi_ps(a, b);
    let cd_lo = _mm512_unpacklo_ps(c, d);
    let cd_hi = _mm512_unpackhi_ps(c, d);
    let r0 = _mm512_shuffle_ps::<0x44>(ab_lo, cd_lo);
    let r1 = _mm512_shuffle_ps::<0xEE>(ab_lo, cd_lo);
    let r2 = _mm512_shuffle_ps::<0x44>(ab_hi, cd_hi);
    let r3 = _mm512_shuffle_ps::<0xEE>(ab_hi, cd_hi);
    // Then a 4 x 4 transpose of the blocks.
    let s0 = _mm512_shuffle_f32x4::<0x44>(r0, r1);
    let s1 = _mm512_shuffle_f32x4::<0x44>(r2, r3);
    let s2 = _mm512_shuffle_f32x4::<0xEE>(r0, r1);
    let s3 = _mm512_shuffle_f32x4::<0xEE>(r2, r3);
    [
        _mm512_shuffle_f32x4::<0x88>(s0, s1),
        _mm512_shuffle_f32x4::<0xDD>(s0, s1),
        _mm512_shuffle_f32x4::<0x88>(s2, s3),
        _mm512_shuffle_f32x4::<0xDD>(s2, s3),
    ]
}

/// Sixteen f32 to sixteen f16 (as `u16` bits in 256 bits), rounded to nearest, ties to even:
/// exactly `half::f16::from_f32` lane by lane.
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn to_f16_nearest(v: __m512) -> __m256i {
    _mm512_cvtps_ph::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose_writes_the_records_in_order() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            eprintln!("skipped: no AVX-512 F on this CPU");
            return;
        }
        #[target_feature(enable = "avx512f")]
        fn run(planes: &[[f32; 16]; 4]) -> [f32; 64] {
            let mut out = [0f32; 64];
            // SAFETY: every array holds the 16 (64) values read (written).
            unsafe {
                let [a, b, c, d] = planes.map(|p| _mm512_loadu_ps(p.as_ptr()));
                for (k, v) in transpose_4x16(a, b, c, d).into_iter().enumerate() {
                    _mm512_storeu_ps(out.as_mut_ptr().add(16 * k), v);
                }
            }
            out
        }
        let planes: [[f32; 16]; 4] = std::array::from_fn(|c| std::array::from_fn(|j| (100 * c + j) as f32));
        // SAFETY: the CPU has AVX-512 F (checked above).
        let out = unsafe { run(&planes) };
        for j in 0..16 {
            for c in 0..4 {
                assert_eq!(out[4 * j + c], planes[c][j], "record {j} channel {c}");
            }
        }
    }
}
