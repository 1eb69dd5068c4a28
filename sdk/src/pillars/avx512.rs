//! The pillarization passes in AVX-512 intrinsics, for CPUs that have AVX-512 F.
//!
//! The same arithmetic as the portable passes in the parent module, operation for operation
//! (IEEE results do not depend on the vector width and nothing is fused or reordered), so the
//! output is bit-identical to theirs; the parent's tests compare the two on every run.
//!
//! The work is split differently, to keep the vector units busy:
//! 1. [`bin`] takes sixteen points at a time (five plain loads and permutes when all their
//!    channels are finite, else masked gathers), bins them and *compresses* the kept ones into
//!    lists: input index, cell, and the offset from the cell centre as a 16-byte record
//!    `[dx, dy, dz, 1]`.
//! 2. [`accumulate`] adds each record to its cell, in input order (one 4-lane addition),
//!    overwriting the record with the cell's sums before the addition, and then lists the
//!    cells in the order they first appear (where that count was 0). Dropped points never touch
//!    an accumulator.
//! 3. [`write_rows`] builds each kept point's 15 columns in one 512-bit register from the point
//!    and its cell's `[centroid, count, centre]` (two permutes and a subtraction) and stores
//!    them with one masked store; for f16 features, converted in the register (round to
//!    nearest even, as `f16::from_f32`) and stored as 16 halves, the 16th overwritten by the
//!    next row. For f32 rows it prefetches the row 16 ahead and its cell's
//!    accumulator.

use std::arch::x86_64::*;
use std::mem::{offset_of, size_of};

use half::f16;

use super::{cell_out_of_range, Binning, CellAccumulator, NUM_POINT_FEATURES};
use crate::error::{Error, Result};
use crate::grid::GridSpec;
use crate::points::Point;
use crate::simd512::{to_f16_nearest, transpose_4x16};

/// Points binned together (one 512-bit vector of f32).
const LANES: usize = 16;

/// A [`Point`] in f32 slots (the gather stride).
const POINT_STRIDE: i32 = (size_of::<Point>() / size_of::<f32>()) as i32;

const _: () = assert!(size_of::<Point>().is_multiple_of(size_of::<f32>()) && POINT_STRIDE == 5);
const _: () = assert!(
    offset_of!(Point, x_m) == 0
        && offset_of!(Point, y_m) == 4
        && offset_of!(Point, z_m) == 8
        && offset_of!(Point, intensity) == 12
        && offset_of!(Point, time_lag_s) == 16
);
const _: () = assert!(offset_of!(CellAccumulator, sums) == 0 && offset_of!(CellAccumulator, centre) == 16);

/// A kept point's offset from its cell centre, and a 1 for the count: what [`accumulate`]
/// adds to the cell.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(16))]
pub(super) struct Delta([f32; 4]);

/// The kept points of one run, as [`bin`] lists them (each list is valid up to the kept count
/// and has room for a whole batch past it).
#[derive(Clone, Debug, Default)]
pub(super) struct KeptLists {
    src: Vec<u32>,
    cell: Vec<u32>,
    /// The records [`bin`] writes; [`accumulate`] overwrites each with its cell's sums before
    /// the point was added (one 16-byte store of what it loaded: a separate list of
    /// first-in-cell flags, set from a comparison, made the pass 20-25 % slower).
    delta: Vec<Delta>,
}

/// What [`bin`] counted.
#[derive(Clone, Copy, Debug)]
pub(super) struct Binned {
    pub(super) kept: usize,
    pub(super) non_finite: usize,
}

/// Whether the CPU runs this module's passes.
pub(super) fn available() -> bool {
    std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("popcnt")
}

/// Pass 1: bins every point and lists the kept ones in `lists`.
///
/// # Safety
/// The CPU must have AVX-512 F and POPCNT ([`available`]); `points_in_ego.len()` must be at most
/// [`super::MAX_POINTS`] (gather offsets are i32).
#[target_feature(enable = "avx512f,popcnt")]
pub(super) unsafe fn bin(points_in_ego: &[Point], b: &Binning, lists: &mut KeptLists) -> Binned {
    let n = points_in_ego.len();
    let room = n + LANES;
    if lists.src.len() < room {
        lists.src.resize(room, 0);
        lists.cell.resize(room, 0);
        lists.delta.resize(room, Delta::default());
    }
    let lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let stride = _mm512_mullo_epi32(lane, _mm512_set1_epi32(POINT_STRIDE));
    let channel = |k: i32| _mm512_add_epi32(stride, _mm512_set1_epi32(k));
    let (at_x, at_y, at_z, at_i, at_t) = (channel(0), channel(1), channel(2), channel(3), channel(4));
    let zero = _mm512_setzero_ps();
    let one = _mm512_set1_ps(1.0);
    let (x_min, x_max) = (_mm512_set1_ps(b.x_min_m), _mm512_set1_ps(b.x_max_m));
    let (y_min, y_max) = (_mm512_set1_ps(b.y_min_m), _mm512_set1_ps(b.y_max_m));
    let (z_min, z_max, z_centre) =
        (_mm512_set1_ps(b.z_min_m), _mm512_set1_ps(b.z_max_m), _mm512_set1_ps(b.z_centre_m));
    let resolution = _mm512_set1_ps(b.resolution_m);
    let (cols_f, rows_f) = (_mm512_set1_ps(b.cols_f), _mm512_set1_ps(b.rows_f));
    let cols = _mm512_set1_epi32(b.cols as i32);

    let base = points_in_ego.as_ptr() as *const f32;
    let (src_out, cell_out, delta_out) =
        (lists.src.as_mut_ptr(), lists.cell.as_mut_ptr(), lists.delta.as_mut_ptr() as *mut f32);
    let mut kept = 0usize;
    let mut non_finite = 0usize;
    let mut first = 0usize;
    let strided = [Strided::channel(0), Strided::channel(1), Strided::channel(2)];
    while first < n {
        let valid: __mmask16 = if n - first >= LANES { 0xFFFF } else { (1u16 << (n - first)) - 1 };
        // SAFETY: point `first` is in the slice.
        let p = unsafe { base.add(first * POINT_STRIDE as usize) };
        // SAFETY: a whole batch of sixteen points starts at `p`.
        let loaded = if valid == 0xFFFF { unsafe { load_finite_batch(p, &strided) } } else { None };
        let (x, y, z, finite) = match loaded {
            Some([x, y, z]) => (x, y, z, valid),
            None => {
                // SAFETY: lanes past the end of the slice are masked off, so every gathered
                // slot is inside it.
                let [x, y, z, intensity, time_lag] = unsafe {
                    [
                        _mm512_mask_i32gather_ps::<4>(zero, valid, at_x, p),
                        _mm512_mask_i32gather_ps::<4>(zero, valid, at_y, p),
                        _mm512_mask_i32gather_ps::<4>(zero, valid, at_z, p),
                        _mm512_mask_i32gather_ps::<4>(zero, valid, at_i, p),
                        _mm512_mask_i32gather_ps::<4>(zero, valid, at_t, p),
                    ]
                };
                // 0 * v is 0 for a finite v and NaN otherwise (as the portable pass).
                let mut zero_if_finite = _mm512_mul_ps(x, zero);
                for v in [y, z, intensity, time_lag] {
                    zero_if_finite = _mm512_add_ps(zero_if_finite, _mm512_mul_ps(v, zero));
                }
                (x, y, z, _mm512_mask_cmp_ps_mask::<_CMP_EQ_OQ>(valid, zero_if_finite, zero))
            }
        };
        let c = _mm512_div_ps(_mm512_sub_ps(x, x_min), resolution);
        let r = _mm512_div_ps(_mm512_sub_ps(y, y_min), resolution);
        let mut keep = _mm512_mask_cmp_ps_mask::<_CMP_GE_OQ>(finite, z, z_min);
        keep = _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(keep, z, z_max);
        keep = _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(keep, x, x_max);
        keep = _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(keep, y, y_max);
        keep = _mm512_mask_cmp_ps_mask::<_CMP_GE_OQ>(keep, c, zero);
        keep = _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(keep, c, cols_f);
        keep = _mm512_mask_cmp_ps_mask::<_CMP_GE_OQ>(keep, r, zero);
        keep = _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(keep, r, rows_f);
        non_finite += (valid & !finite).count_ones() as usize;
        // Kept lanes have c, r in [0, 2^22): truncation is the floor, and exact back in f32.
        let col = _mm512_maskz_cvttps_epu32(keep, c);
        let row = _mm512_maskz_cvttps_epu32(keep, r);
        let cell = _mm512_add_epi32(_mm512_mullo_epi32(row, cols), col);
        let dx = _mm512_sub_ps(x, cell_centre(col, x_min, resolution));
        let dy = _mm512_sub_ps(y, cell_centre(row, y_min, resolution));
        let dz = _mm512_sub_ps(z, z_centre);
        let src = _mm512_add_epi32(_mm512_set1_epi32(first as i32), lane);
        let records = transpose_4x16(
            _mm512_maskz_compress_ps(keep, dx),
            _mm512_maskz_compress_ps(keep, dy),
            _mm512_maskz_compress_ps(keep, dz),
            one,
        );
        // SAFETY: `kept <= first < n` and every list has `n + LANES` slots.
        unsafe {
            _mm512_storeu_si512(src_out.add(kept) as *mut _, _mm512_maskz_compress_epi32(keep, src));
            _mm512_storeu_si512(cell_out.add(kept) as *mut _, _mm512_maskz_compress_epi32(keep, cell));
            for (k, record) in records.into_iter().enumerate() {
                _mm512_storeu_ps(delta_out.add(4 * (kept + 4 * k)), record);
            }
        }
        kept += keep.count_ones() as usize;
        first += LANES;
    }
    Binned { kept, non_finite }
}

/// Where one channel of sixteen consecutive points lies in the five vectors that hold them
/// (80 f32: channel `k` of point `j` is slot `5j + k`).
#[derive(Clone, Copy)]
struct Strided {
    /// Permute indices into vectors 0 and 1 (slots 0..32), 2 and 3 (slots 32..64), and 4.
    low: __m512i,
    middle: __m512i,
    high: __m512i,
    /// Lanes taken from vectors 2 and 3, and from vector 4.
    middle_lanes: __mmask16,
    high_lanes: __mmask16,
}

impl Strided {
    #[target_feature(enable = "avx512f")]
    fn channel(k: usize) -> Strided {
        let (mut low, mut middle, mut high) = ([0i32; LANES], [0i32; LANES], [0i32; LANES]);
        let (mut middle_lanes, mut high_lanes) = (0u16, 0u16);
        for j in 0..LANES {
            let slot = (POINT_STRIDE as usize * j + k) as i32;
            match slot {
                0..32 => low[j] = slot,
                32..64 => {
                    middle[j] = slot - 32;
                    middle_lanes |= 1 << j;
                }
                _ => {
                    high[j] = slot - 64;
                    high_lanes |= 1 << j;
                }
            }
        }
        let load = |v: [i32; LANES]| {
            let [a, b, c, d, e, f, g, h, i, j, k, l, m, n, o, p] = v;
            _mm512_setr_epi32(a, b, c, d, e, f, g, h, i, j, k, l, m, n, o, p)
        };
        Strided { low: load(low), middle: load(middle), high: load(high), middle_lanes, high_lanes }
    }
}

/// x, y and z of the sixteen points at `p`, from five plain loads and permutes, when all
/// their 80 channels are finite; `None` otherwise (the caller gathers and tests each point).
///
/// # Safety
/// Sixteen points must start at `p`; the CPU must have AVX-512 F.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn load_finite_batch(p: *const f32, strided: &[Strided; 3]) -> Option<[__m512; 3]> {
    // SAFETY: 16 points are 80 f32 from `p` (the caller's contract).
    let v = unsafe {
        [
            _mm512_loadu_ps(p),
            _mm512_loadu_ps(p.add(16)),
            _mm512_loadu_ps(p.add(32)),
            _mm512_loadu_ps(p.add(48)),
            _mm512_loadu_ps(p.add(64)),
        ]
    };
    let zero = _mm512_setzero_ps();
    let mut non_finite: __mmask16 = 0;
    for w in v {
        // 0 * w is NaN exactly where w is infinite or NaN.
        non_finite |= _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(_mm512_mul_ps(w, zero), zero);
    }
    if non_finite != 0 {
        return None;
    }
    let channel = |s: &Strided| {
        let low = _mm512_permutex2var_ps(v[0], s.low, v[1]);
        let middle = _mm512_permutex2var_ps(v[2], s.middle, v[3]);
        _mm512_mask_permutexvar_ps(
            _mm512_mask_blend_ps(s.middle_lanes, low, middle),
            s.high_lanes,
            s.high,
            v[4],
        )
    };
    Some([channel(&strided[0]), channel(&strided[1]), channel(&strided[2])])
}

/// As [`GridSpec::cell_centre_m`] on sixteen lanes: `min + (index + 0.5) * resolution`, unfused.
#[inline]
#[target_feature(enable = "avx512f")]
fn cell_centre(index: __m512i, min: __m512, resolution: __m512) -> __m512 {
    let index_f = _mm512_cvtepu32_ps(index);
    _mm512_add_ps(min, _mm512_mul_ps(_mm512_add_ps(index_f, _mm512_set1_ps(0.5)), resolution))
}

/// Pass 2: adds the first `kept` records to their cells in input order, then lists in
/// `touched` each cell at its first point. Returns the number of cells listed (also when it
/// fails: those cells must be reset).
///
/// The cells are listed after the additions, from per-point flags: storing to
/// `touched[pillars]` inside the loop, at an address that depends on the count just loaded,
/// made the loop twice as slow.
///
/// # Safety
/// The CPU must have AVX-512 F and POPCNT ([`available`]); `lists` must come from [`bin`]
/// with at least `kept` points.
#[target_feature(enable = "avx512f,popcnt")]
pub(super) unsafe fn accumulate(
    cells: &mut [CellAccumulator],
    touched: &mut Vec<u32>,
    lists: &mut KeptLists,
    kept: usize,
    grid: &GridSpec,
) -> (usize, Result<()>) {
    let KeptLists { cell, delta, .. } = lists;
    let room = kept + LANES;
    if cell.len() < room || delta.len() < room {
        return (0, Err(Error::Internal(format!("{kept} kept points, {} listed", cell.len()))));
    }
    let mut bad_cell = None;
    for (&cell, record) in cell.iter().zip(delta.iter_mut()).take(kept) {
        let Some(acc) = cells.get_mut(cell as usize) else {
            bad_cell = Some(cell as usize);
            record.0 = [0.0, 0.0, 0.0, 1.0];
            continue;
        };
        let [x, y, z, n] = acc.sums;
        let [dx, dy, dz, one] = record.0;
        acc.sums = [x + dx, y + dy, z + dz, n + one];
        // The record, read, now keeps the cell's sums before the point: a count of 0 marks
        // the cell's first point.
        record.0 = [x, y, z, n];
    }
    if touched.len() < room {
        touched.resize(room, 0);
    }
    let (cell, records, touched) = (cell.as_ptr(), delta.as_ptr() as *const f32, touched.as_mut_ptr());
    // The count lanes of four records in each of two vectors.
    let count_lanes = _mm512_setr_epi32(3, 7, 11, 15, 19, 23, 27, 31, 3, 7, 11, 15, 19, 23, 27, 31);
    let mut pillars = 0usize;
    let mut i = 0usize;
    while i < kept {
        let valid: __mmask16 = if kept - i >= LANES { 0xFFFF } else { (1u16 << (kept - i)) - 1 };
        // SAFETY: the lists have `kept + LANES` slots (checked above), `touched` too, and
        // `pillars <= i`.
        unsafe {
            let r = records.add(4 * i);
            let low = _mm512_permutex2var_ps(_mm512_loadu_ps(r), count_lanes, _mm512_loadu_ps(r.add(16)));
            let high =
                _mm512_permutex2var_ps(_mm512_loadu_ps(r.add(32)), count_lanes, _mm512_loadu_ps(r.add(48)));
            let counts_before = _mm512_shuffle_f32x4::<0b01_00_01_00>(low, high);
            let first = _mm512_mask_cmp_ps_mask::<_CMP_EQ_OQ>(valid, counts_before, _mm512_setzero_ps());
            let cells = _mm512_loadu_si512(cell.add(i) as *const _);
            _mm512_storeu_si512(touched.add(pillars) as *mut _, _mm512_maskz_compress_epi32(first, cells));
            pillars += first.count_ones() as usize;
        }
        i += LANES;
    }
    (pillars, bad_cell.map_or(Ok(()), |cell| Err(cell_out_of_range(cell, grid))))
}

/// The error of a listed point outside the input or the grid (apart, and by value: formatting
/// it in the loop made the compiler store `src` and `cell` on the stack for every row).
#[cold]
#[inline(never)]
fn kept_point_out_of_range(src: u32, cell: u32, points: usize, grid: &GridSpec) -> Error {
    Error::Internal(format!(
        "kept point {src} in cell {cell}: past the {points} input points or outside the {} x {} grid",
        grid.rows(),
        grid.cols()
    ))
}

/// The element types [`write_rows`] writes (the choice is made at compile time, outside the
/// loop).
pub(super) trait RowValue: Copy {
    /// Whether rows are stored as f16.
    const HALF: bool;
}

impl RowValue for f32 {
    const HALF: bool = false;
}

impl RowValue for f16 {
    const HALF: bool = true;
}

/// How many rows ahead [`write_rows`] prefetches for f32 rows.
const PREFETCH_ROWS: usize = 16;

/// Pass 3: writes the 15 columns and the cell index of the first `kept` listed points, from
/// the point and its cell's finalised accumulator (`sums` = centroid and count, `centre`).
///
/// # Safety
/// The CPU must have AVX-512 F ([`available`]).
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn write_rows<T: RowValue>(
    points_in_ego: &[Point],
    cells: &[CellAccumulator],
    lists: &KeptLists,
    kept: usize,
    rows: &mut [T],
    cell_index: &mut [i64],
    grid: &GridSpec,
) -> Result<()> {
    if rows.len() != kept * NUM_POINT_FEATURES || cell_index.len() != kept {
        return Err(Error::Internal(format!(
            "pillar output for {kept} points has {} features and {} cell indices",
            rows.len(),
            cell_index.len()
        )));
    }
    let (len, rows) = (rows.len(), rows.as_mut_ptr());
    // Lanes 16.. of the permutes are the accumulator: [centroid x, y, z, count, centre x, y, z, 0].
    const ACC: i32 = 16;
    // [x, y, z, i, t, count, x, y, z, centroid x, y, z, x, y, z, -]
    let from_point_and_acc =
        _mm512_setr_epi32(0, 1, 2, 3, 4, ACC + 3, 0, 1, 2, ACC, ACC + 1, ACC + 2, 0, 1, 2, 0);
    // [0, 0, 0, 0, 0, 0, centroid x, y, z, 0, 0, 0, centre x, y, z, -] (zero lanes masked).
    let subtracted = _mm512_setr_epi32(0, 0, 0, 0, 0, 0, 0, 1, 2, 0, 0, 0, 4, 5, 6, 0);
    let subtracted_lanes: __mmask16 = 0b0111_0001_1100_0000;
    let row_lanes: __mmask16 = (1 << NUM_POINT_FEATURES) - 1;
    let (Some(src), Some(cell)) = (lists.src.get(..kept), lists.cell.get(..kept)) else {
        return Err(Error::Internal(format!("{kept} kept points, {} listed", lists.src.len())));
    };
    for (i, (&src, &cell)) in src.iter().zip(cell).enumerate() {
        // f32 rows: each row is about one cache line. Asking for the line of the row
        // `PREFETCH_ROWS` ahead and for its cell's accumulator took 10-15 % off the pass, on
        // warm caches and after a model run alike; for f16 rows (half a line) it measured
        // nothing or worse, so they go without. A read prefetch (`prefetchw`, for writing,
        // through `asm!` measured the same; `_MM_HINT_ET0` needs the unstable `prfchw`
        // feature and compiles to this one without it).
        if !T::HALF && i + PREFETCH_ROWS < kept {
            if let Some(ahead) = lists.cell.get(i + PREFETCH_ROWS).and_then(|&c| cells.get(c as usize)) {
                _mm_prefetch::<_MM_HINT_T0>(ahead as *const CellAccumulator as *const i8);
            }
            // SAFETY: row `i + PREFETCH_ROWS < kept` is inside `rows` (a prefetch never faults
            // anyway).
            let row_ahead = unsafe { rows.cast::<f32>().add((i + PREFETCH_ROWS) * NUM_POINT_FEATURES) };
            _mm_prefetch::<_MM_HINT_T0>(row_ahead as *const i8);
        }
        let (Some(p), Some(acc)) = (points_in_ego.get(src as usize), cells.get(cell as usize)) else {
            return Err(kept_point_out_of_range(src, cell, points_in_ego.len(), grid));
        };
        // SAFETY: five lanes of `p` are read (the rest masked off); the accumulator is 32
        // aligned bytes.
        let (point, acc) = unsafe {
            (
                _mm512_maskz_loadu_ps(0b1_1111, p as *const Point as *const f32),
                _mm512_castps256_ps512(_mm256_load_ps(acc as *const CellAccumulator as *const f32)),
            )
        };
        let minuend = _mm512_permutex2var_ps(point, from_point_and_acc, acc);
        let subtrahend = _mm512_maskz_permutexvar_ps(subtracted_lanes, subtracted, acc);
        // x - 0 is x exactly (also for -0.0), so the lanes that copy are exact too.
        let row = _mm512_sub_ps(minuend, subtrahend);
        let start = i * NUM_POINT_FEATURES;
        if T::HALF {
            let halves = to_f16_nearest(row);
            let out = rows.cast::<f16>();
            // SAFETY: `T` is f16 (`HALF`); row `i < kept` has 15 slots (checked above). When
            // 16 fit, the 16th is the next row's first, written again with that row; the last
            // row goes through `last`.
            unsafe {
                if start + LANES <= len {
                    _mm256_storeu_si256(out.add(start).cast(), halves);
                } else {
                    let mut last = [f16::ZERO; LANES];
                    _mm256_storeu_si256(last.as_mut_ptr().cast(), halves);
                    std::ptr::copy_nonoverlapping(last.as_ptr(), out.add(start), NUM_POINT_FEATURES);
                }
            }
        } else {
            // SAFETY: `T` is f32 (not `HALF`); row `i < kept` has 15 slots (checked above);
            // 15 lanes stored.
            unsafe { _mm512_mask_storeu_ps(rows.cast::<f32>().add(start), row_lanes, row) };
        }
    }
    // Apart from the rows: two interleaved output streams write much slower than one each.
    for (out, &cell) in cell_index.iter_mut().zip(cell) {
        *out = i64::from(cell);
    }
    Ok(())
}
