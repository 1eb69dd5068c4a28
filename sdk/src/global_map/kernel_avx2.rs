//! The warp + fuse kernel for four classes (the map setting) on x86-64 with AVX2, FMA and
//! F16C, written with intrinsics: one cell's four classes per 128-bit lane, two cells per
//! 256-bit vector (four per 512-bit vector where the CPU has AVX-512), each sampled, turned
//! into evidence and fused into the tile in registers, with no buffer between the steps.
//! Both widths give the same bits.
//!
//! It computes what the portable body in [`super::kernel`] computes: the same sample
//! positions (the planner's expression), the same logit (the operations of
//! [`crate::fast_math::fast_ln`], bit for bit with fused multiply-adds) and the same clamped
//! update; only the bilinear weights are applied in another order (down the rows, then
//! across), which changes the last bit of some samples.

use std::arch::x86_64::*;

use super::fusion::{Update, PROBABILITY_EPS};
use super::tile::{LogOdds, Tile};
use super::warp::{RowSpan, TilePlan, WarpPlan};
use crate::fast_math::{LN_SERIES, MANTISSA_BITS, ONE_EXPONENT_BITS};
use crate::simd512::transpose_4x16;

/// The class count this kernel is written for.
const CLASSES: usize = 4;

/// Cells whose sample positions are computed together (one 256-bit vector of each).
const LANES: usize = 8;

/// The vector width [`fuse_tile_4`] runs at.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Width {
    /// 256-bit vectors: two cells at a time (AVX2, FMA, F16C).
    Avx2,
    /// 512-bit vectors: four cells at a time (AVX-512 F, DQ and VL as well), the tail of a
    /// span two or one at a time.
    Avx512,
}

/// The widest [`Width`] this CPU runs, or None without AVX2, FMA or F16C.
pub(crate) fn detect() -> Option<Width> {
    let avx2 = std::is_x86_feature_detected!("avx2")
        && std::is_x86_feature_detected!("fma")
        && std::is_x86_feature_detected!("f16c");
    let avx512 = std::is_x86_feature_detected!("avx512f")
        && std::is_x86_feature_detected!("avx512dq")
        && std::is_x86_feature_detected!("avx512vl");
    match (avx2, avx512) {
        (true, true) => Some(Width::Avx512),
        (true, false) => Some(Width::Avx2),
        (false, _) => None,
    }
}

/// Warps the local map into one tile and fuses it, for four classes. False (and nothing
/// written) when the inputs are not what this kernel handles (another class count, a local
/// map too large for 32-bit lane indices, or `interleaved` not `rows x cols x 4` values); the
/// caller then takes the portable path.
///
/// # Safety
/// The CPU must support `width` (as [`detect`] reports).
///
/// # Shapes
/// `interleaved`: `[local_rows, local_cols, 4]`; `tile`: `tile_cells x tile_cells`.
pub(crate) unsafe fn fuse_tile_4(
    width: Width,
    plan: &WarpPlan,
    tile_plan: &TilePlan,
    interleaved: &[f32],
    update: &Update,
    tile: &mut Tile,
    tile_cells: usize,
) -> bool {
    let (rows, cols) = (plan.local_rows, plan.local_cols);
    let Some(values) = rows.checked_mul(cols).and_then(|cells| cells.checked_mul(CLASSES)) else {
        return false;
    };
    if update.prior_log_odds.len() != CLASSES
        || rows < 2
        || cols < 2
        || values > i32::MAX as usize
        || interleaved.len() != values
    {
        return false;
    }
    let constants = Constants::new(plan, update);
    for span in &tile_plan.spans {
        let (len, first_col) = (span.len as usize, span.start as usize);
        if first_col + len > tile_cells {
            continue;
        }
        let start = span.row as usize * tile_cells + first_col;
        let range = start * CLASSES..(start + len) * CLASSES;
        let Some(counts) = tile.counts.get_mut(start..start + len) else { continue };
        let c = &constants;
        // SAFETY (all arms): the CPU supports `width`; the slices hold exactly `len` cells;
        // `interleaved` holds `rows x cols x 4` values, checked above.
        match &mut tile.log_odds {
            LogOdds::F32(v) => {
                let Some(l) = v.get_mut(range) else { continue };
                let at = l.as_mut_ptr().cast();
                match width {
                    Width::Avx2 => unsafe { fuse_span_avx2::<F32Cells>(c, span, interleaved, at, len) },
                    Width::Avx512 => unsafe { fuse_span_avx512::<F32Cells>(c, span, interleaved, at, len) },
                }
            }
            LogOdds::F16(v) => {
                let Some(l) = v.get_mut(range) else { continue };
                let at = l.as_mut_ptr().cast();
                match width {
                    Width::Avx2 => unsafe { fuse_span_avx2::<F16Cells>(c, span, interleaved, at, len) },
                    Width::Avx512 => unsafe { fuse_span_avx512::<F16Cells>(c, span, interleaved, at, len) },
                }
            }
        }
        for c in counts {
            *c = c.saturating_add(1);
        }
    }
    true
}

/// What every span of one warp shares.
struct Constants {
    /// Largest first sample cell along local x and y (`cols - 2`, `rows - 2`), exact in f32.
    x_max: f32,
    y_max: f32,
    local_cols: i32,
    /// Values per local row, `cols * 4`.
    row_stride: usize,
    dfx_per_col: f32,
    dfy_per_col: f32,
    /// `logit(prior)` of the four classes, for two cells.
    prior: [f32; 2 * CLASSES],
    min: f32,
    max: f32,
}

impl Constants {
    fn new(plan: &WarpPlan, update: &Update) -> Self {
        let p = &update.prior_log_odds;
        Constants {
            x_max: (plan.local_cols - 2) as f32,
            y_max: (plan.local_rows - 2) as f32,
            local_cols: plan.local_cols as i32,
            row_stride: plan.local_cols * CLASSES,
            dfx_per_col: plan.dfx_per_col,
            dfy_per_col: plan.dfy_per_col,
            prior: std::array::from_fn(|k| p[k % CLASSES]),
            min: update.min,
            max: update.max,
        }
    }
}

/// Loads and stores of a tile's log-odds, one or two cells (4 or 8 values) at a time.
trait Cells {
    /// # Safety
    /// `at` points to two cells' values (8).
    unsafe fn load2(at: *const u8) -> __m256;
    /// # Safety
    /// `at` points to two cells' values (8).
    unsafe fn store2(at: *mut u8, v: __m256);
    /// The one cell at `at` in both halves.
    ///
    /// # Safety
    /// `at` points to one cell's values (4).
    unsafe fn load1(at: *const u8) -> __m256;
    /// The low half of `v` into the one cell at `at`.
    ///
    /// # Safety
    /// `at` points to one cell's values (4).
    unsafe fn store1(at: *mut u8, v: __m256);
    /// Bytes of one cell.
    const CELL_BYTES: usize;
}

struct F32Cells;
struct F16Cells;

impl Cells for F32Cells {
    const CELL_BYTES: usize = CLASSES * 4;
    #[inline(always)]
    unsafe fn load2(at: *const u8) -> __m256 {
        unsafe { _mm256_loadu_ps(at.cast()) }
    }
    #[inline(always)]
    unsafe fn store2(at: *mut u8, v: __m256) {
        unsafe { _mm256_storeu_ps(at.cast(), v) }
    }
    #[inline(always)]
    unsafe fn load1(at: *const u8) -> __m256 {
        unsafe {
            let one = _mm_loadu_ps(at.cast());
            _mm256_set_m128(one, one)
        }
    }
    #[inline(always)]
    unsafe fn store1(at: *mut u8, v: __m256) {
        unsafe { _mm_storeu_ps(at.cast(), _mm256_castps256_ps128(v)) }
    }
}

impl Cells for F16Cells {
    const CELL_BYTES: usize = CLASSES * 2;
    #[inline(always)]
    unsafe fn load2(at: *const u8) -> __m256 {
        unsafe { _mm256_cvtph_ps(_mm_loadu_si128(at.cast())) }
    }
    #[inline(always)]
    unsafe fn store2(at: *mut u8, v: __m256) {
        unsafe { _mm_storeu_si128(at.cast(), _mm256_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(v)) }
    }
    #[inline(always)]
    unsafe fn load1(at: *const u8) -> __m256 {
        unsafe {
            let one = _mm_cvtph_ps(_mm_loadl_epi64(at.cast()));
            _mm256_set_m128(one, one)
        }
    }
    #[inline(always)]
    unsafe fn store1(at: *mut u8, v: __m256) {
        unsafe {
            let half = _mm_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(_mm256_castps256_ps128(v));
            _mm_storel_epi64(at.cast(), half)
        }
    }
}

/// Defines a span kernel: `$name` fuses the `len` cells of one span, whose log-odds start
/// at `log_odds`; with `$wide`, four cells at a time on 512-bit vectors (the tail two or one
/// at a time). One body, compiled for each width.
macro_rules! fuse_span_kernel {
    ($name:ident, $features:literal, $wide:expr) => {
        /// # Safety
        /// The CPU supports the enabled features; `log_odds` points to `len` cells of `S`;
        /// `interleaved` holds `(x_max + 2) x (y_max + 2) x 4` values.
        #[target_feature(enable = $features)]
        unsafe fn $name<S: Cells>(
            c: &Constants,
            span: &RowSpan,
            interleaved: &[f32],
            log_odds: *mut u8,
            len: usize,
        ) {
            let base = interleaved.as_ptr();
            // SAFETY: the array holds 8 values.
            let prior = unsafe { _mm256_loadu_ps(c.prior.as_ptr()) };
            let (min, max) = (_mm256_set1_ps(c.min), _mm256_set1_ps(c.max));
            let (mut wx, mut wy, mut index) = ([0.0f32; LANES], [0.0f32; LANES], [0i32; LANES]);
            let mut k = 0;
            while k < len {
                sample_positions(c, span, k, &mut wx, &mut wy, &mut index);
                let mut j = 0;
                // SAFETY (both loops): x0 <= cols - 2 and y0 <= rows - 2, so the 2 x 2 cells at
                // `index` lie in `interleaved`; `log_odds` holds cells 0 .. len; the CPU
                // supports the enabled features.
                if $wide {
                    while j + 4 <= LANES && k + j + 4 <= len {
                        unsafe {
                            let p = sample_quad(base, c.row_stride, &index, j, &wx, &wy);
                            let at = log_odds.add((k + j) * S::CELL_BYTES);
                            let next = at.add(2 * S::CELL_BYTES);
                            let l = fuse_4(p, join(S::load2(at), S::load2(next)), c, join(prior, prior));
                            S::store2(at, _mm512_castps512_ps256(l));
                            S::store2(next, _mm512_extractf32x8_ps::<1>(l));
                        }
                        j += 4;
                    }
                }
                while j < LANES && k + j < len {
                    // The second cell of the pair, or the first again at the end of an odd span.
                    let two = k + j + 1 < len;
                    let j2 = if two { j + 1 } else { j };
                    unsafe {
                        let p = sample_pair(
                            base,
                            c.row_stride,
                            (index[j], index[j2]),
                            &[wx[j], wx[j2]],
                            &[wy[j], wy[j2]],
                        );
                        let evidence = _mm256_sub_ps(logit(p), prior);
                        let at = log_odds.add((k + j) * S::CELL_BYTES);
                        let l = if two { S::load2(at) } else { S::load1(at) };
                        let l = _mm256_min_ps(max, _mm256_max_ps(min, _mm256_add_ps(l, evidence)));
                        if two {
                            S::store2(at, l)
                        } else {
                            S::store1(at, l)
                        }
                    }
                    j += 2;
                }
                k += LANES;
            }
        }
    };
}

fuse_span_kernel!(fuse_span_avx2, "avx2,fma,f16c", false);
fuse_span_kernel!(fuse_span_avx512, "avx512f,avx512dq,avx512vl,avx2,fma,f16c", true);

/// Sample positions of cells `k .. k + 8` of a span as in `sample_span_const`: the planner's
/// expression (so every sample lies in the footprint), then the first cell pair clamped into
/// the map (floor is exact), its flat value index and the two weights.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn sample_positions(
    c: &Constants,
    span: &RowSpan,
    k: usize,
    wx: &mut [f32; LANES],
    wy: &mut [f32; LANES],
    index: &mut [i32; LANES],
) {
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let col = _mm256_cvtepi32_ps(_mm256_add_epi32(_mm256_set1_epi32(span.start as i32 + k as i32), lane));
    let fx =
        _mm256_add_ps(_mm256_set1_ps(span.fx_at_col0), _mm256_mul_ps(col, _mm256_set1_ps(c.dfx_per_col)));
    let fy =
        _mm256_add_ps(_mm256_set1_ps(span.fy_at_col0), _mm256_mul_ps(col, _mm256_set1_ps(c.dfy_per_col)));
    let (zero, one) = (_mm256_setzero_ps(), _mm256_set1_ps(1.0));
    let x0 = _mm256_floor_ps(clamp(fx, zero, _mm256_set1_ps(c.x_max)));
    let y0 = _mm256_floor_ps(clamp(fy, zero, _mm256_set1_ps(c.y_max)));
    let cell = _mm256_add_epi32(
        _mm256_mullo_epi32(_mm256_cvttps_epi32(y0), _mm256_set1_epi32(c.local_cols)),
        _mm256_cvttps_epi32(x0),
    );
    // SAFETY: the arrays hold 8 values.
    unsafe {
        _mm256_storeu_ps(wx.as_mut_ptr(), clamp(_mm256_sub_ps(fx, x0), zero, one));
        _mm256_storeu_ps(wy.as_mut_ptr(), clamp(_mm256_sub_ps(fy, y0), zero, one));
        _mm256_storeu_si256(index.as_mut_ptr().cast(), _mm256_slli_epi32::<2>(cell));
    }
}

/// The bilinear samples of two cells (low and high half), at first values `index` with
/// weights `wx[0..2]`, `wy[0..2]`.
///
/// # Safety
/// `base` holds values `i .. i + row_stride + 8` for both indices.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn sample_pair(
    base: *const f32,
    row_stride: usize,
    index: (i32, i32),
    wx: &[f32],
    wy: &[f32],
) -> __m256 {
    let (Some(&[wx_a, wx_b]), Some(&[wy_a, wy_b])) = (wx.first_chunk::<2>(), wy.first_chunk::<2>()) else {
        return _mm256_setzero_ps();
    };
    // SAFETY: as the caller guarantees.
    let (a, b) = unsafe {
        (
            sample_down(base, index.0 as usize, row_stride, wy_a),
            sample_down(base, index.1 as usize, row_stride, wy_b),
        )
    };
    let left = _mm256_permute2f128_ps::<0x20>(a, b);
    let right = _mm256_permute2f128_ps::<0x31>(a, b);
    let wx = _mm256_set_m128(_mm_set1_ps(wx_b), _mm_set1_ps(wx_a));
    _mm256_fmadd_ps(wx, _mm256_sub_ps(right, left), left)
}

/// The bilinear samples of cells `j .. j + 4` of a group (`j` is 0 or 4), one per 128-bit
/// lane: the operations of [`sample_pair`] on 512-bit vectors, bit for bit.
///
/// # Safety
/// `base` holds values `i .. i + row_stride + 8` for the four indices.
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
unsafe fn sample_quad(
    base: *const f32,
    row_stride: usize,
    index: &[i32; LANES],
    j: usize,
    wx: &[f32; LANES],
    wy: &[f32; LANES],
) -> __m512 {
    let Some(&[a, b, c, d]) = index.get(j..).and_then(|i| i.first_chunk::<4>()) else {
        return _mm512_setzero_ps();
    };
    // SAFETY: as the caller guarantees; the weight arrays hold 8 values.
    let ([za, zb, zc, zd], wx, wy) = unsafe {
        (
            [a, b, c, d].map(|i| two_rows(base, i, row_stride)),
            _mm512_castps256_ps512(_mm256_loadu_ps(wx.as_ptr())),
            _mm512_castps256_ps512(_mm256_loadu_ps(wy.as_ptr())),
        )
    };
    let j = _mm512_set1_epi32(j as i32);
    // Each 128-bit lane is one cell's four classes. z = [top x0, top x0 + 1, bottom x0,
    // bottom x0 + 1]; down the rows for two cells at a time gives [x0, x0 + 1] of both.
    let pair = _mm512_setr_epi32(0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1);
    let down = |z0: __m512, z1: __m512, first: __m512i| {
        let top = _mm512_shuffle_f32x4::<0b01_00_01_00>(z0, z1);
        let bottom = _mm512_shuffle_f32x4::<0b11_10_11_10>(z0, z1);
        let wy = _mm512_permutexvar_ps(_mm512_add_epi32(first, pair), wy);
        _mm512_fmadd_ps(wy, _mm512_sub_ps(bottom, top), top)
    };
    let ab = down(za, zb, j);
    let cd = down(zc, zd, _mm512_add_epi32(j, _mm512_set1_epi32(2)));
    // Then across, four cells at a time.
    let left = _mm512_shuffle_f32x4::<0b10_00_10_00>(ab, cd);
    let right = _mm512_shuffle_f32x4::<0b11_01_11_01>(ab, cd);
    let quad = _mm512_setr_epi32(0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3);
    let wx = _mm512_permutexvar_ps(_mm512_add_epi32(j, quad), wx);
    _mm512_fmadd_ps(wx, _mm512_sub_ps(right, left), left)
}

/// Cells x0 and x0 + 1 of rows y0 and y0 + 1 (`i` the first value of cell (x0, y0)), one
/// 512-bit vector.
///
/// # Safety
/// `base` holds values `i .. i + row_stride + 8`.
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx2")]
unsafe fn two_rows(base: *const f32, i: i32, row_stride: usize) -> __m512 {
    // SAFETY: as the caller guarantees.
    unsafe {
        let top = base.add(i as usize);
        join(_mm256_loadu_ps(top), _mm256_loadu_ps(top.add(row_stride)))
    }
}

/// Two 256-bit halves as one 512-bit vector.
#[inline]
#[target_feature(enable = "avx512f,avx512dq")]
fn join(low: __m256, high: __m256) -> __m512 {
    _mm512_insertf32x8::<1>(_mm512_castps256_ps512(low), high)
}

/// Four cells' log-odds `l` updated with their probabilities `p`: `clamp(l + logit(p) -
/// prior)`.
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
fn fuse_4(p: __m512, l: __m512, c: &Constants, prior: __m512) -> __m512 {
    let evidence = _mm512_sub_ps(logit512(p), prior);
    _mm512_min_ps(_mm512_set1_ps(c.max), _mm512_max_ps(_mm512_set1_ps(c.min), _mm512_add_ps(l, evidence)))
}

/// Columns x0 and x0 + 1 (low and high half) of the local map sampled between rows y0 and
/// y0 + 1 at weight `wy`; `i` is the first value of cell (x0, y0).
///
/// # Safety
/// `base` holds values `i .. i + row_stride + 8`.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn sample_down(base: *const f32, i: usize, row_stride: usize, wy: f32) -> __m256 {
    unsafe {
        let top = base.add(i);
        let bottom = top.add(row_stride);
        // Two 128-bit loads each: a 256-bit load would cross a cache line every fourth cell.
        let top = _mm256_loadu2_m128(top.add(CLASSES), top);
        let bottom = _mm256_loadu2_m128(bottom.add(CLASSES), bottom);
        _mm256_fmadd_ps(_mm256_set1_ps(wy), _mm256_sub_ps(bottom, top), top)
    }
}

/// `v` clamped to `[lo, hi]`, NaN to `lo` (as `clamp_0_to` and `clamp01`).
#[inline]
#[target_feature(enable = "avx2")]
fn clamp(v: __m256, lo: __m256, hi: __m256) -> __m256 {
    _mm256_min_ps(_mm256_max_ps(v, lo), hi)
}

/// [`super::fusion::logit_with`] with FMA, on 8 lanes, bit for bit.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn logit(p: __m256) -> __m256 {
    // max(p, eps) is p > eps ? p : eps, so NaN becomes eps, as in the scalar code.
    let p = _mm256_max_ps(p, _mm256_set1_ps(PROBABILITY_EPS));
    let p = _mm256_min_ps(p, _mm256_set1_ps(1.0 - PROBABILITY_EPS));
    ln(_mm256_div_ps(p, _mm256_sub_ps(_mm256_set1_ps(1.0), p)))
}

/// [`crate::fast_math::fast_ln`] with FMA, on 8 lanes, bit for bit.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn ln(x: __m256) -> __m256 {
    let bits = _mm256_castps_si256(x);
    let exponent = _mm256_sub_epi32(
        _mm256_and_si256(_mm256_srli_epi32::<23>(bits), _mm256_set1_epi32(0xff)),
        _mm256_set1_epi32(127),
    );
    let mantissa = _mm256_castsi256_ps(_mm256_or_si256(
        _mm256_and_si256(bits, _mm256_set1_epi32(MANTISSA_BITS as i32)),
        _mm256_set1_epi32(ONE_EXPONENT_BITS as i32),
    ));
    let big = _mm256_cmp_ps::<_CMP_GT_OQ>(mantissa, _mm256_set1_ps(std::f32::consts::SQRT_2));
    let m = _mm256_blendv_ps(mantissa, _mm256_mul_ps(mantissa, _mm256_set1_ps(0.5)), big);
    // The mask is -1 where big: subtracting it adds one.
    let e = _mm256_cvtepi32_ps(_mm256_sub_epi32(exponent, _mm256_castps_si256(big)));
    let one = _mm256_set1_ps(1.0);
    let z = _mm256_div_ps(_mm256_sub_ps(m, one), _mm256_add_ps(m, one));
    let z2 = _mm256_mul_ps(z, z);
    let [c0, c1, c2, c3] = LN_SERIES;
    let s = _mm256_fmadd_ps(z2, _mm256_set1_ps(c0), _mm256_set1_ps(c1));
    let s = _mm256_fmadd_ps(z2, s, _mm256_set1_ps(c2));
    let s = _mm256_fmadd_ps(z2, s, _mm256_set1_ps(c3));
    _mm256_fmadd_ps(e, _mm256_set1_ps(std::f32::consts::LN_2), _mm256_mul_ps(z, s))
}

/// [`ln`] on 16 lanes, bit for bit.
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
fn ln512(x: __m512) -> __m512 {
    let bits = _mm512_castps_si512(x);
    let exponent = _mm512_sub_epi32(
        _mm512_and_si512(_mm512_srli_epi32::<23>(bits), _mm512_set1_epi32(0xff)),
        _mm512_set1_epi32(127),
    );
    let mantissa = _mm512_castsi512_ps(_mm512_or_si512(
        _mm512_and_si512(bits, _mm512_set1_epi32(MANTISSA_BITS as i32)),
        _mm512_set1_epi32(ONE_EXPONENT_BITS as i32),
    ));
    let big = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(mantissa, _mm512_set1_ps(std::f32::consts::SQRT_2));
    let m = _mm512_mask_mul_ps(mantissa, big, mantissa, _mm512_set1_ps(0.5));
    let e = _mm512_cvtepi32_ps(_mm512_mask_add_epi32(exponent, big, exponent, _mm512_set1_epi32(1)));
    let one = _mm512_set1_ps(1.0);
    let z = _mm512_div_ps(_mm512_sub_ps(m, one), _mm512_add_ps(m, one));
    let z2 = _mm512_mul_ps(z, z);
    let [c0, c1, c2, c3] = LN_SERIES;
    let s = _mm512_fmadd_ps(z2, _mm512_set1_ps(c0), _mm512_set1_ps(c1));
    let s = _mm512_fmadd_ps(z2, s, _mm512_set1_ps(c2));
    let s = _mm512_fmadd_ps(z2, s, _mm512_set1_ps(c3));
    _mm512_fmadd_ps(e, _mm512_set1_ps(std::f32::consts::LN_2), _mm512_mul_ps(z, s))
}

/// [`logit`] on 16 lanes, bit for bit.
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
fn logit512(p: __m512) -> __m512 {
    let p = _mm512_max_ps(p, _mm512_set1_ps(PROBABILITY_EPS));
    let p = _mm512_min_ps(p, _mm512_set1_ps(1.0 - PROBABILITY_EPS));
    ln512(_mm512_div_ps(p, _mm512_sub_ps(_mm512_set1_ps(1.0), p)))
}

/// [`super::kernel::interleave_classes`] for four classes on 512-bit vectors: sixteen cells
/// per step, one 4 x 16 transpose in registers.
///
/// # Safety
/// The CPU must have AVX-512 F.
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn interleave_4_avx512(probabilities: &[f32], out: &mut Vec<f32>) {
    const CELLS: usize = 16;
    let cells = probabilities.len() / 4;
    // Every value is overwritten below: only a size change needs the buffer rebuilt.
    if out.len() != cells * 4 {
        out.clear();
        out.resize(cells * 4, 0.0);
    }
    let (p0, rest) = probabilities.split_at(cells);
    let (p1, rest) = rest.split_at(cells);
    let (p2, p3) = rest.split_at(cells);
    let planes = p0
        .chunks_exact(CELLS)
        .zip(p1.chunks_exact(CELLS))
        .zip(p2.chunks_exact(CELLS).zip(p3.chunks_exact(CELLS)));
    for (dst, ((a, b), (c, d))) in out.chunks_exact_mut(4 * CELLS).zip(planes) {
        // SAFETY: each source chunk holds 16 values and `dst` 64.
        unsafe {
            let [r0, r1, r2, r3] = transpose_4x16(
                _mm512_loadu_ps(a.as_ptr()),
                _mm512_loadu_ps(b.as_ptr()),
                _mm512_loadu_ps(c.as_ptr()),
                _mm512_loadu_ps(d.as_ptr()),
            );
            let at = dst.as_mut_ptr();
            _mm512_storeu_ps(at, r0);
            _mm512_storeu_ps(at.add(CELLS), r1);
            _mm512_storeu_ps(at.add(2 * CELLS), r2);
            _mm512_storeu_ps(at.add(3 * CELLS), r3);
        }
    }
    for cell in cells / CELLS * CELLS..cells {
        for class in 0..4 {
            if let (Some(dst), Some(&p)) =
                (out.get_mut(cell * 4 + class), probabilities.get(class * cells + cell))
            {
                *dst = p;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::fusion::logit_with;
    use super::*;

    #[test]
    fn the_vector_logits_equal_the_scalar_one_bit_for_bit() {
        let Some(width) = detect() else {
            eprintln!("skipped: no AVX2 / FMA / F16C on this CPU");
            return;
        };
        #[target_feature(enable = "avx2,fma")]
        fn logit8(p: &[f32; 16]) -> [f32; 16] {
            let mut out = [0.0f32; 16];
            // SAFETY: both arrays hold 16 values.
            unsafe {
                _mm256_storeu_ps(out.as_mut_ptr(), logit(_mm256_loadu_ps(p.as_ptr())));
                _mm256_storeu_ps(out.as_mut_ptr().add(8), logit(_mm256_loadu_ps(p.as_ptr().add(8))));
            }
            out
        }
        #[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
        fn logit16(p: &[f32; 16]) -> [f32; 16] {
            let mut out = [0.0f32; 16];
            // SAFETY: both arrays hold 16 values.
            unsafe { _mm512_storeu_ps(out.as_mut_ptr(), logit512(_mm512_loadu_ps(p.as_ptr()))) };
            out
        }
        let mut inputs: Vec<f32> = (0..=80_000).map(|i| i as f32 / 80_000.0).collect();
        inputs.extend([f32::NAN, -1.0, 2.0, f32::INFINITY, f32::NEG_INFINITY, 1e-30, 1.0 - 1e-7, 0.5]);
        let mut compared = 0;
        for chunk in inputs.chunks(16) {
            let mut p = [0.5f32; 16];
            p[..chunk.len()].copy_from_slice(chunk);
            // SAFETY: the CPU supports AVX2 and FMA, and AVX-512 where `width` says so.
            let mut vectors = vec![unsafe { logit8(&p) }];
            if width == Width::Avx512 {
                vectors.push(unsafe { logit16(&p) });
            }
            for vector in &vectors {
                for (v, &p) in vector.iter().zip(&p) {
                    assert_eq!(v.to_bits(), logit_with(p, true).to_bits(), "p = {p}");
                    compared += 1;
                }
            }
        }
        assert!(compared >= inputs.len());
    }
}
