//! The per-tile warp + fuse kernel: for every footprint span of a tile, sample the local map
//! bilinearly, take the logits, update the log-odds.
//!
//! One implementation, specialised twice over: by class count (1 to 4 become constants, so
//! the loops over a cell's classes unroll into SIMD lanes) and by CPU (on x86-64 with AVX2 and
//! FMA, detected at run time, the same code is compiled for those instructions: 8 lanes and
//! fused multiply-adds; elsewhere for the baseline target).

use super::fusion::Update;
use super::tile::Tile;
use super::warp::{RowSpan, TilePlan, WarpPlan};
use crate::fast_math::floor_below_2_pow_23;

/// Transposes `[classes, cells]` probabilities into `[cells, classes]` (into `out`), so a
/// cell's classes are adjacent for the sampler.
pub(crate) fn interleave_classes(probabilities: &[f32], classes: usize, out: &mut Vec<f32>) {
    #[cfg(target_arch = "x86_64")]
    if classes == 4 && super::kernel_avx2::detect() == Some(super::kernel_avx2::Width::Avx512) {
        // SAFETY: the CPU supports AVX-512 F, checked just above.
        unsafe { super::kernel_avx2::interleave_4_avx512(probabilities, out) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        unsafe { interleave_avx2(probabilities, classes, out) };
        return;
    }
    interleave_portable(probabilities, classes, out)
}

/// Dispatches on the class count so that 1 to 4 classes get constant-folded loops.
macro_rules! interleave_by_classes {
    ($probabilities:expr, $classes:expr, $out:expr) => {
        match $classes {
            1 => interleave_impl($probabilities, 1, $out),
            2 => interleave_impl($probabilities, 2, $out),
            3 => interleave_impl($probabilities, 3, $out),
            4 => interleave_impl($probabilities, 4, $out),
            c => interleave_impl($probabilities, c, $out),
        }
    };
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn interleave_avx2(probabilities: &[f32], classes: usize, out: &mut Vec<f32>) {
    interleave_by_classes!(probabilities, classes, out)
}

fn interleave_portable(probabilities: &[f32], classes: usize, out: &mut Vec<f32>) {
    interleave_by_classes!(probabilities, classes, out)
}

#[inline(always)]
fn interleave_impl(probabilities: &[f32], classes: usize, out: &mut Vec<f32>) {
    let cells = probabilities.len() / classes.max(1);
    // Every value is overwritten below: only a size change needs the buffer rebuilt.
    if out.len() != cells * classes {
        out.clear();
        out.resize(cells * classes, 0.0);
    }
    // Blocks of B cells.
    const B: usize = 4;
    if classes == 4 {
        // The common case: each block is a 4 x 4 transpose, done in registers.
        let (p0, rest) = probabilities.split_at(cells);
        let (p1, rest) = rest.split_at(cells);
        let (p2, p3) = rest.split_at(cells);
        let pairs =
            p0.chunks_exact(B).zip(p1.chunks_exact(B)).zip(p2.chunks_exact(B).zip(p3.chunks_exact(B)));
        for (dst, ((a, b), (c, d))) in out.chunks_exact_mut(B * 4).zip(pairs) {
            dst.copy_from_slice(&[
                a[0], b[0], c[0], d[0], a[1], b[1], c[1], d[1], a[2], b[2], c[2], d[2], a[3], b[3], c[3],
                d[3],
            ]);
        }
    } else {
        // B contiguous reads per class, one contiguous write.
        for (block, dst) in out.chunks_exact_mut(B * classes).enumerate() {
            for class in 0..classes {
                let from = class * cells + block * B;
                let Some(src) = probabilities.get(from..from + B) else { return };
                for (k, &p) in src.iter().enumerate() {
                    dst[k * classes + class] = p;
                }
            }
        }
    }
    for cell in (cells / B) * B..cells {
        for class in 0..classes {
            if let (Some(dst), Some(&p)) =
                (out.get_mut(cell * classes + class), probabilities.get(class * cells + cell))
            {
                *dst = p;
            }
        }
    }
}

/// Warps the local map into one tile and fuses it.
///
/// # Shapes
/// `interleaved`: `[local_rows, local_cols, classes]`; `tile`: `tile_cells x tile_cells`.
pub(crate) fn fuse_tile(
    plan: &WarpPlan,
    tile_plan: &TilePlan,
    interleaved: &[f32],
    update: &Update,
    tile: &mut Tile,
    tile_cells: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if let Some(width) = super::kernel_avx2::detect() {
        // SAFETY: the CPU supports `width`, as detected.
        if unsafe {
            super::kernel_avx2::fuse_tile_4(width, plan, tile_plan, interleaved, update, tile, tile_cells)
        } {
            return;
        }
    }
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU supports AVX2 and FMA, checked just above.
        unsafe { fuse_tile_avx2(plan, tile_plan, interleaved, update, tile, tile_cells) };
        return;
    }
    fuse_tile_portable(plan, tile_plan, interleaved, update, tile, tile_cells)
}

/// Dispatches on the class count so that 1 to 4 classes get constant-folded loops.
macro_rules! by_classes {
    ($fma:expr, $plan:expr, $tile_plan:expr, $interleaved:expr, $update:expr, $tile:expr, $n:expr) => {
        match $update.prior_log_odds.len() {
            1 => fuse_tile_body::<1>(1, $fma, $plan, $tile_plan, $interleaved, $update, $tile, $n),
            2 => fuse_tile_body::<2>(2, $fma, $plan, $tile_plan, $interleaved, $update, $tile, $n),
            3 => fuse_tile_body::<3>(3, $fma, $plan, $tile_plan, $interleaved, $update, $tile, $n),
            4 => fuse_tile_body::<4>(4, $fma, $plan, $tile_plan, $interleaved, $update, $tile, $n),
            c => fuse_tile_body::<0>(c, $fma, $plan, $tile_plan, $interleaved, $update, $tile, $n),
        }
    };
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fuse_tile_avx2(
    plan: &WarpPlan,
    tile_plan: &TilePlan,
    interleaved: &[f32],
    update: &Update,
    tile: &mut Tile,
    tile_cells: usize,
) {
    by_classes!(true, plan, tile_plan, interleaved, update, tile, tile_cells)
}

fn fuse_tile_portable(
    plan: &WarpPlan,
    tile_plan: &TilePlan,
    interleaved: &[f32],
    update: &Update,
    tile: &mut Tile,
    tile_cells: usize,
) {
    by_classes!(false, plan, tile_plan, interleaved, update, tile, tile_cells)
}

/// `C` is the class count as a constant, or 0 for any count (`classes`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fuse_tile_body<const C: usize>(
    classes: usize,
    fma: bool,
    plan: &WarpPlan,
    tile_plan: &TilePlan,
    interleaved: &[f32],
    update: &Update,
    tile: &mut Tile,
    tile_cells: usize,
) {
    let mut measured = vec![0.0f32; classes * tile_cells];
    let mut scratch = vec![0.0f32; classes * tile_cells];
    for span in &tile_plan.spans {
        let len = span.len as usize;
        let out = &mut measured[..classes * len];
        let sampled = if C == 0 {
            sample_span(classes, plan, span, interleaved, out)
        } else {
            sample_span_const::<C>(plan, span, interleaved, out)
        };
        if !sampled {
            continue;
        }
        let start = span.row as usize * tile_cells + span.start as usize;
        update.fuse_span(classes, fma, tile, (start, len), out, &mut scratch);
    }
}

/// Samples the local probabilities bilinearly for one span into `out[k * classes + class]`,
/// edge-clamped: outside the outer cell centres the border cells' values hold.
///
/// False (and `out` partly written) if a sample fell outside `interleaved`, which the
/// planner's spans rule out.
///
/// # Shapes
/// `interleaved`: `[local_rows, local_cols, classes]`; `out`: `[span.len, classes]`.
#[inline(always)]
fn sample_span(
    classes: usize,
    plan: &WarpPlan,
    span: &RowSpan,
    interleaved: &[f32],
    out: &mut [f32],
) -> bool {
    let (rows, cols) = (plan.local_rows, plan.local_cols);
    let (x_max, y_max) = (cols as i32 - 2, rows as i32 - 2);
    let row_stride = cols * classes;
    let start = span.start as i32;
    for (k, dst) in out.chunks_exact_mut(classes).take(span.len as usize).enumerate() {
        // The planner's expression, so every sample lies in the footprint.
        let col = (start + k as i32) as f32;
        let fx = span.fx_at_col0 + col * plan.dfx_per_col;
        let fy = span.fy_at_col0 + col * plan.dfy_per_col;
        // Cell pair (x0, x0 + 1) with x0 in [0, cols - 2]; the weight, clamped to [0, 1],
        // holds the border value beyond the outer cell centres.
        let x0 = (fx as i32).clamp(0, x_max);
        let y0 = (fy as i32).clamp(0, y_max);
        let wx = clamp01(fx - x0 as f32);
        let wy = clamp01(fy - y0 as f32);
        let i = (y0 as usize * cols + x0 as usize) * classes;
        let (Some(top), Some(bottom)) = (
            interleaved.get(i..i + 2 * classes),
            interleaved.get(i + row_stride..i + row_stride + 2 * classes),
        ) else {
            return false;
        };
        // Plain multiply-adds: fused ones keep this loop from becoming one SIMD operation.
        for c in 0..classes {
            let t = top[c] + wx * (top[classes + c] - top[c]);
            let b = bottom[c] + wx * (bottom[classes + c] - bottom[c]);
            dst[c] = t + wy * (b - t);
        }
    }
    true
}

/// Cells whose sample positions [`sample_span_const`] computes together.
const LANES: usize = 8;

/// [`sample_span`] for a constant class count. Per group of [`LANES`] cells, the sample
/// positions and weights are computed as arrays (SIMD over cells), then each cell's classes as
/// one array (SIMD over classes).
#[inline(always)]
fn sample_span_const<const C: usize>(
    plan: &WarpPlan,
    span: &RowSpan,
    interleaved: &[f32],
    out: &mut [f32],
) -> bool {
    let (rows, cols) = (plan.local_rows, plan.local_cols);
    if rows.max(cols) > MAX_CELLS_PER_AXIS_FOR_LANES || interleaved.len() > u32::MAX as usize {
        return sample_span(C, plan, span, interleaved, out);
    }
    // Exact in f32 (at most 2^22).
    let (x_max, y_max) = ((cols - 2) as f32, (rows - 2) as f32);
    let row_stride = cols * C;
    let (fx0, fy0, dfx, dfy) = (span.fx_at_col0, span.fy_at_col0, plan.dfx_per_col, plan.dfy_per_col);
    let len = span.len as usize;
    for (g, group) in out.chunks_mut(LANES * C).take(len.div_ceil(LANES)).enumerate() {
        let first = span.start as i32 + (g * LANES) as i32;
        // The planner's expression, so every sample lies in the footprint.
        let col: [f32; LANES] = std::array::from_fn(|j| (first + j as i32) as f32);
        let fx: [f32; LANES] = std::array::from_fn(|j| fx0 + col[j] * dfx);
        let fy: [f32; LANES] = std::array::from_fn(|j| fy0 + col[j] * dfy);
        // Cell pair (x0, x0 + 1) with x0 in [0, cols - 2]; the weight, clamped to [0, 1],
        // holds the border value beyond the outer cell centres. x0 is the same as
        // `(fx as i32).clamp(0, cols - 2)` in `sample_span`, but computed in f32 (a
        // saturating float-to-int cast does not vectorise).
        let x0: [(f32, u32); LANES] = std::array::from_fn(|j| floor_below_2_pow_23(clamp_0_to(fx[j], x_max)));
        let y0: [(f32, u32); LANES] = std::array::from_fn(|j| floor_below_2_pow_23(clamp_0_to(fy[j], y_max)));
        let wx: [f32; LANES] = std::array::from_fn(|j| clamp01(fx[j] - x0[j].0));
        let wy: [f32; LANES] = std::array::from_fn(|j| clamp01(fy[j] - y0[j].0));
        let index: [u32; LANES] = std::array::from_fn(|j| (y0[j].1 * cols as u32 + x0[j].1) * C as u32);
        for (j, dst) in group.chunks_exact_mut(C).enumerate() {
            let i = index[j] as usize;
            // One check for the 2 x 2 cells: rows y0 and y0 + 1, columns x0 and x0 + 1.
            let Some(window) = interleaved.get(i..i + row_stride + 2 * C) else { return false };
            let cell = |at: usize| -> Option<[f32; C]> { window.get(at..at + C)?.try_into().ok() };
            let (Some(a), Some(b), Some(c), Some(e)) =
                (cell(0), cell(C), cell(row_stride), cell(row_stride + C))
            else {
                return false;
            };
            let (wx, wy) = (wx[j], wy[j]);
            let v: [f32; C] = std::array::from_fn(|k| {
                let top = a[k] + wx * (b[k] - a[k]);
                let bottom = c[k] + wx * (e[k] - c[k]);
                top + wy * (bottom - top)
            });
            dst.copy_from_slice(&v);
        }
    }
    true
}

/// The most cells along an axis of a local map that [`sample_span_const`] handles (cell
/// positions as exact f32 below 2^23; the class-interleaved index, below 2^32, in u32);
/// larger maps take
/// [`sample_span`].
const MAX_CELLS_PER_AXIS_FOR_LANES: usize = 1 << 22;

/// `v` clamped to `[0, hi]` (`hi >= 0`), NaN to 0, as comparisons (min / max instructions).
#[inline(always)]
fn clamp_0_to(v: f32, hi: f32) -> f32 {
    let v = if v > 0.0 { v } else { 0.0 };
    if v < hi {
        v
    } else {
        hi
    }
}

/// `d` clamped to [0, 1], written as comparisons so it compiles to min / max instructions.
#[inline(always)]
fn clamp01(d: f32) -> f32 {
    let d = if d < 0.0 { 0.0 } else { d };
    if d > 1.0 {
        1.0
    } else {
        d
    }
}

#[cfg(test)]
mod tests {
    use super::super::config::Storage;
    #[cfg(target_arch = "x86_64")]
    use super::super::kernel_avx2::{fuse_tile_4 as fuse_4, Width};
    use super::super::test_support::drive_frame;
    use super::super::tile::{LogOdds, TileShape};
    use super::*;
    use crate::grid::GridSpec;

    fn log_odds(tile: &Tile) -> Vec<f32> {
        match &tile.log_odds {
            LogOdds::F32(v) => v.clone(),
            LogOdds::F16(v) => v.iter().map(|h| h.to_f32()).collect(),
        }
    }

    /// The dispatched interleaving (AVX-512 for four classes where the CPU has it) equals the
    /// portable one for every tail length and class count.
    #[test]
    fn interleavings_agree_on_every_tail() {
        for classes in 1..=5 {
            for cells in (0..40).chain([80_000 + 13]) {
                let p: Vec<f32> = (0..cells * classes).map(|i| i as f32 * 0.5).collect();
                let (mut dispatched, mut portable) = (vec![7.0; 3], Vec::new());
                interleave_classes(&p, classes, &mut dispatched);
                interleave_portable(&p, classes, &mut portable);
                assert_eq!(dispatched, portable, "{classes} classes, {cells} cells");
                assert_eq!(dispatched.len(), cells * classes);
                if let Some(last) = cells.checked_sub(1) {
                    assert_eq!(dispatched[last * classes + classes - 1], p[(classes - 1) * cells + last]);
                }
            }
        }
    }

    /// Every specialisation (CPU features, the four-class intrinsics kernel, constant or any
    /// class count) and the interleaving agree with each other.
    #[test]
    fn all_specialisations_agree() {
        let grid = GridSpec::MAP_SETTING;
        let (p, pose) = drive_frame(3);
        let mut interleaved = Vec::new();
        interleave_classes(&p, 4, &mut interleaved);
        let cells = grid.cells();
        for cell in [0, 1, 7, 8, cells / 3, cells - 1] {
            for c in 0..4 {
                assert_eq!(interleaved[cell * 4 + c], p[c * cells + cell]);
            }
        }
        let mut portable = Vec::new();
        interleave_portable(&p, 4, &mut portable);
        assert_eq!(portable, interleaved);

        let plan = WarpPlan::new(&grid, &pose.to_bev(), 0.15, 64, None).unwrap();
        let prior = vec![(0.25f32 / 0.75).ln(); 4];
        let update =
            Update { prior_row: prior.repeat(64), prior_log_odds: prior.clone(), min: -2.0, max: 3.5 };
        for storage in [Storage::F32, Storage::F16] {
            let shape = TileShape { tile_cells: 64, classes: 4, storage };
            let mut compared = 0;
            for tile_plan in &plan.tiles {
                let mut runs = Vec::new();
                let mut tile = Tile::new(&shape, &prior);
                fuse_tile(&plan, tile_plan, &interleaved, &update, &mut tile, 64);
                runs.push(tile);
                let mut tile = Tile::new(&shape, &prior);
                fuse_tile_portable(&plan, tile_plan, &interleaved, &update, &mut tile, 64);
                runs.push(tile);
                #[cfg(target_arch = "x86_64")]
                {
                    let mut by_width = Vec::new();
                    for width in [Width::Avx2, Width::Avx512] {
                        if super::super::kernel_avx2::detect()
                            .is_some_and(|best| best == Width::Avx512 || width == best)
                        {
                            let mut tile = Tile::new(&shape, &prior);
                            // SAFETY: the CPU supports `width`, checked just above.
                            let done = unsafe {
                                fuse_4(width, &plan, tile_plan, &interleaved, &update, &mut tile, 64)
                            };
                            assert!(done);
                            by_width.push(tile);
                        }
                    }
                    // Both widths give the same bits.
                    assert!(by_width.windows(2).all(|w| w[0] == w[1]));
                    runs.extend(by_width);
                }
                #[cfg(target_arch = "x86_64")]
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    let mut tile = Tile::new(&shape, &prior);
                    // SAFETY: the CPU supports AVX2 and FMA, checked just above.
                    unsafe { fuse_tile_avx2(&plan, tile_plan, &interleaved, &update, &mut tile, 64) };
                    runs.push(tile);
                }
                let mut tile = Tile::new(&shape, &prior);
                fuse_tile_body::<0>(4, false, &plan, tile_plan, &interleaved, &update, &mut tile, 64);
                runs.push(tile);
                let reference = log_odds(&runs[1]);
                for run in &runs {
                    assert_eq!(run.counts, runs[1].counts);
                    let worst =
                        log_odds(run).iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
                    // FMA rounding; f16 may round the other way.
                    assert!(
                        worst < if storage == Storage::F16 { 2e-3 } else { 1e-5 },
                        "{storage:?}: {worst}"
                    );
                }
                compared += runs[1].counts.iter().filter(|&&c| c > 0).count();
            }
            assert_eq!(compared, plan.cells());
        }
    }
}
