//! A local map: per-cell class probabilities and labels in the ego frame of one frame.
//!
//! The layout is the grid's ([`crate::grid`]): row `r` covers `y_min_m + r * resolution_m`
//! (row 0 is the rightmost strip), column `c` covers `x_min_m + c * resolution_m` (column 0 the
//! rearmost). Probabilities are stored class-major, `[classes, rows, cols]`; labels `[rows, cols]`.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::fast_math::exp_non_positive;
use crate::grid::GridSpec;

/// Pixels per parallel task of the softmax; smaller maps run on one thread.
const PIXELS_PER_TASK: usize = 8192;

/// Class probabilities and labels of one frame, in the ego frame.
#[derive(Clone, Debug, PartialEq)]
pub struct LocalMap {
    grid: GridSpec,
    class_names: Vec<String>,
    /// Softmax over classes, `[classes, rows, cols]`.
    probabilities: Vec<f32>,
    /// Argmax over classes, `[rows, cols]`.
    labels: Vec<u8>,
}

impl LocalMap {
    /// Builds a map from network logits: softmax over classes (numerically stable: the
    /// per-cell maximum is subtracted first) and argmax (ties go to the lower class index).
    ///
    /// # Shapes
    /// - `logits`: `[classes, rows, cols]` (the network output without its batch axis of 1),
    ///   with `classes = class_names.len()` and `rows`, `cols` from `grid`.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for an invalid grid, fewer than 2 or more than 256 classes, a
    /// `logits` length that does not match, or a non-finite logit (named by class, row, col).
    pub fn from_logits(grid: GridSpec, class_names: Vec<String>, logits: &[f32]) -> Result<LocalMap> {
        Self::from_logits_vec(grid, class_names, logits.to_vec())
    }

    /// [`LocalMap::from_logits`], turning the logits' own buffer into the probabilities.
    pub fn from_logits_vec(grid: GridSpec, class_names: Vec<String>, logits: Vec<f32>) -> Result<LocalMap> {
        grid.validate()?;
        let classes = class_names.len();
        if !(2..=256).contains(&classes) {
            return Err(Error::InvalidArgument(format!(
                "local map: expected 2 to 256 classes (labels are u8), found {classes}"
            )));
        }
        let cells = grid.cells();
        let expected = classes * cells;
        if logits.len() != expected {
            return Err(Error::InvalidArgument(format!(
                "local map: logits length: expected {expected} = {classes} classes x {} rows x {} cols, found {}",
                grid.rows(),
                grid.cols(),
                logits.len()
            )));
        }
        if let Some(i) = first_non_finite(&logits) {
            let (c, cell) = (i / cells, i % cells);
            return Err(Error::InvalidArgument(format!(
                "local map: logit of class {c} at row {} col {} is {} (expected a finite number)",
                cell / grid.cols(),
                cell % grid.cols(),
                logits[i]
            )));
        }
        let mut probabilities = logits;
        let mut labels = vec![0u8; cells];
        softmax_argmax_in_place(&mut probabilities, &mut labels, classes);
        Ok(LocalMap { grid, class_names, probabilities, labels })
    }

    /// The grid (ego frame).
    pub fn grid(&self) -> &GridSpec {
        &self.grid
    }

    /// Class names, index 0 first.
    pub fn class_names(&self) -> &[String] {
        &self.class_names
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.class_names.len()
    }

    /// Number of rows (cells along y).
    pub fn rows(&self) -> usize {
        self.grid.rows()
    }

    /// Number of columns (cells along x).
    pub fn cols(&self) -> usize {
        self.grid.cols()
    }

    /// Cell edge length, metres.
    pub fn resolution_m(&self) -> f32 {
        self.grid.resolution_m
    }

    /// The ego-frame (x, y) of the grid's corner at row 0, column 0 (its smallest x and y), metres.
    pub fn origin_m(&self) -> (f32, f32) {
        (self.grid.x_min_m, self.grid.y_min_m)
    }

    /// All probabilities, `[classes, rows, cols]`.
    pub fn probabilities(&self) -> &[f32] {
        &self.probabilities
    }

    /// The probability plane of one class, `[rows, cols]`, or `None` for an unknown class.
    pub fn class_probabilities(&self, class: usize) -> Option<&[f32]> {
        let cells = self.grid.cells();
        self.probabilities.get(class * cells..(class + 1) * cells)
    }

    /// Labels (argmax class per cell), `[rows, cols]`.
    pub fn labels(&self) -> &[u8] {
        &self.labels
    }

    /// The label of cell (row, col), or `None` outside the grid.
    pub fn label(&self, row: usize, col: usize) -> Option<u8> {
        if row < self.rows() && col < self.cols() {
            self.labels.get(row * self.cols() + col).copied()
        } else {
            None
        }
    }

    /// The probability of `class` at the ego-frame point (x, y), metres; `None` outside the
    /// grid or for an unknown class.
    pub fn probability_at(&self, x_in_ego_m: f32, y_in_ego_m: f32, class: usize) -> Option<f32> {
        let (row, col) = self.cell_of_xy(x_in_ego_m, y_in_ego_m)?;
        self.class_probabilities(class)?.get(row * self.cols() + col).copied()
    }

    /// The label at the ego-frame point (x, y), metres; `None` outside the grid.
    pub fn label_at(&self, x_in_ego_m: f32, y_in_ego_m: f32) -> Option<u8> {
        let (row, col) = self.cell_of_xy(x_in_ego_m, y_in_ego_m)?;
        self.label(row, col)
    }

    /// The (row, col) of the cell holding ego-frame (x, y), ignoring z.
    fn cell_of_xy(&self, x_in_ego_m: f32, y_in_ego_m: f32) -> Option<(usize, usize)> {
        self.grid.cell_of(x_in_ego_m, y_in_ego_m, self.grid.z_centre_m())
    }
}

/// The index of the first value that is NaN or infinite.
///
/// Chunks of [`FINITE_CHUNK`] values are tested branch-free (the exponent bits of every value,
/// which vectorises) and only a chunk that has one is searched; a plain `position` tests and
/// branches on every value (a quarter of the edge frame's softmax time).
fn first_non_finite(values: &[f32]) -> Option<usize> {
    const EXPONENT_BITS: u32 = 0x7f80_0000;
    for (k, chunk) in values.chunks(FINITE_CHUNK).enumerate() {
        if chunk.iter().fold(false, |any, v| any | (v.to_bits() & EXPONENT_BITS == EXPONENT_BITS)) {
            return chunk.iter().position(|v| !v.is_finite()).map(|i| k * FINITE_CHUNK + i);
        }
    }
    None
}

/// Values [`first_non_finite`] tests together.
const FINITE_CHUNK: usize = 64;

/// Softmax over the class axis and argmax, in place.
///
/// # Shapes
/// - `values`: `[classes, cells]` logits in, probabilities out.
/// - `labels`: `[cells]`.
fn softmax_argmax_in_place(values: &mut [f32], labels: &mut [u8], classes: usize) {
    let cells = labels.len();
    if cells == 0 || classes == 0 {
        return;
    }
    // Split every class plane into the same pixel ranges, so each task owns the values of its
    // pixels in all planes.
    let mut planes: Vec<std::slice::ChunksMut<'_, f32>> =
        values.chunks_mut(cells).map(|plane| plane.chunks_mut(PIXELS_PER_TASK)).collect();
    let tasks: Vec<(Vec<&mut [f32]>, &mut [u8])> = labels
        .chunks_mut(PIXELS_PER_TASK)
        .map(|label_chunk| (planes.iter_mut().filter_map(|p| p.next()).collect(), label_chunk))
        .collect();
    let run = |(mut class_chunks, label_chunk): (Vec<&mut [f32]>, &mut [u8])| {
        softmax_argmax_planes(&mut class_chunks, label_chunk)
    };
    if tasks.len() > 1 {
        tasks.into_par_iter().for_each(run);
    } else {
        tasks.into_iter().for_each(run);
    }
}

/// Pixels a [`softmax_argmax_planes`] step computes together (SIMD over pixels): four 512-bit
/// vectors per class, eight 256-bit ones. Blocks of eight pixels (one 256-bit vector) spent
/// much of their time on each block's copies and loops over the classes: 64 took 15 % off the
/// edge grid's softmax in the AVX2 build.
const LANES: usize = 64;

/// Softmax and argmax of the pixels of `labels`, whose logits (probabilities out) are the
/// same range of every class plane in `planes`.
///
/// Blocks of [`LANES`] pixels, each a fixed-size array per class, so the maximum, the
/// exponentials and the normalisation run as vector operations. In the last, partial block
/// the lanes past the end hold the previous block's finite values and are never written back.
///
/// # Shapes
/// - `planes`: `classes` slices of `labels.len()` values each.
fn softmax_argmax_planes(planes: &mut [&mut [f32]], labels: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512 F (checked just above).
        return unsafe { softmax_argmax_planes_avx512(planes, labels) };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { softmax_argmax_planes_avx2(planes, labels) };
    }
    softmax_argmax_planes_any(planes, labels)
}

/// [`softmax_argmax_planes_any`] compiled for AVX2: each block is 256-bit vectors per class.
/// The same IEEE operations lane by lane (nothing is fused), so the result is bit-identical
/// to the baseline build (tested).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn softmax_argmax_planes_avx2(planes: &mut [&mut [f32]], labels: &mut [u8]) {
    softmax_argmax_planes_any(planes, labels)
}

/// [`softmax_argmax_planes_any`] compiled for AVX-512 F: each block is 512-bit vectors per
/// class, half the instructions of AVX2 (a fifth off the edge grid's softmax); bit-identical
/// to the baseline build, as the AVX2 one (tested).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn softmax_argmax_planes_avx512(planes: &mut [&mut [f32]], labels: &mut [u8]) {
    softmax_argmax_planes_any(planes, labels)
}

/// The body of [`softmax_argmax_planes`], for whichever target it is compiled into.
#[inline(always)]
fn softmax_argmax_planes_any(planes: &mut [&mut [f32]], labels: &mut [u8]) {
    let classes = planes.len();
    let mut block = vec![[0f32; LANES]; classes];
    for (b, label_block) in labels.chunks_mut(LANES).enumerate() {
        let (start, n) = (b * LANES, label_block.len());
        for (values, plane) in block.iter_mut().zip(planes.iter()) {
            let src = plane.get(start..start + n).unwrap_or_default();
            // Fixed-size copies for whole blocks (a variable-length one is a library call).
            match <&[f32; LANES]>::try_from(src) {
                Ok(whole) => *values = *whole,
                Err(_) => values[..src.len()].copy_from_slice(src),
            }
        }
        let mut max = [f32::NEG_INFINITY; LANES];
        let mut best = [0u8; LANES];
        for (c, values) in block.iter().enumerate() {
            for j in 0..LANES {
                // Strictly greater: ties go to the lower class index.
                let above = values[j] > max[j];
                max[j] = if above { values[j] } else { max[j] };
                best[j] = if above { c as u8 } else { best[j] };
            }
        }
        let mut sum = [0f32; LANES];
        for values in block.iter_mut() {
            for j in 0..LANES {
                values[j] = exp_non_positive(values[j] - max[j]);
                sum[j] += values[j];
            }
        }
        let inv: [f32; LANES] = std::array::from_fn(|j| 1.0 / sum[j]);
        for (values, plane) in block.iter_mut().zip(planes.iter_mut()) {
            for j in 0..LANES {
                values[j] *= inv[j];
            }
            if let Some(dst) = plane.get_mut(start..start + n) {
                match <&mut [f32; LANES]>::try_from(&mut *dst) {
                    Ok(whole) => *whole = *values,
                    Err(_) => dst.copy_from_slice(&values[..n]),
                }
            }
        }
        match <&mut [u8; LANES]>::try_from(&mut *label_block) {
            Ok(whole) => *whole = best,
            Err(_) => label_block.copy_from_slice(&best[..n]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_grid() -> GridSpec {
        GridSpec {
            x_min_m: -1.0,
            x_max_m: 2.0,
            y_min_m: -1.0,
            y_max_m: 1.0,
            z_min_m: -5.0,
            z_max_m: 5.0,
            resolution_m: 1.0,
        }
    }

    fn names(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("c{i}")).collect()
    }

    #[test]
    fn softmax_matches_the_definition_and_argmax_picks_the_largest() {
        let g = small_grid(); // 2 rows x 3 cols
        let logits = [
            1.0, 0.0, -2.0, 5.0, 0.5, 0.0, // class 0
            0.0, 3.0, -2.0, 1.0, 0.5, 0.0, // class 1
            -1.0, 2.0, 4.0, 1.0, 0.5, 0.0, // class 2
        ];
        let m = LocalMap::from_logits(g, names(3), &logits).unwrap();
        assert_eq!(m.labels(), &[0, 1, 2, 0, 0, 0]);
        for cell in 0..6 {
            let l: Vec<f64> = (0..3).map(|c| logits[c * 6 + cell] as f64).collect();
            let z: f64 = l.iter().map(|v| v.exp()).sum();
            for (c, lc) in l.iter().enumerate() {
                let p = m.probabilities()[c * 6 + cell] as f64;
                assert!((p - lc.exp() / z).abs() < 1e-6, "cell {cell} class {c}");
            }
        }
        // Equal logits: uniform, tie goes to class 0.
        assert!((m.probabilities()[5] - 1.0 / 3.0).abs() < 1e-6);
    }

    /// The AVX2 build and the baseline build agree bit for bit, on every partial block too.
    #[test]
    fn vector_builds_and_baseline_softmax_are_bit_identical() {
        #[cfg(target_arch = "x86_64")]
        {
            type Build = fn(&mut [&mut [f32]], &mut [u8]);
            let mut builds: Vec<(&str, Build)> = Vec::new();
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2 (checked just above).
                builds.push(("avx2", |p, l| unsafe { softmax_argmax_planes_avx2(p, l) }));
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512 F (checked just above).
                builds.push(("avx512", |p, l| unsafe { softmax_argmax_planes_avx512(p, l) }));
            }
            let mut state = 0x1234_5678_u32;
            for (classes, cells) in [(4, 7200), (3, 37), (5, 8), (2, 1), (4, 130), (6, 64)] {
                let logits: Vec<f32> = (0..classes * cells)
                    .map(|_| {
                        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                        (state >> 8) as f32 / (1u32 << 24) as f32 * 60.0 - 30.0
                    })
                    .collect();
                let run = |build: Option<Build>| {
                    let (mut values, mut labels) = (logits.clone(), vec![0u8; cells]);
                    let mut planes: Vec<&mut [f32]> = values.chunks_mut(cells).collect();
                    match build {
                        Some(f) => f(&mut planes, &mut labels),
                        None => softmax_argmax_planes_any(&mut planes, &mut labels),
                    }
                    (values.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), labels)
                };
                let baseline = run(None);
                for &(name, f) in &builds {
                    assert!(run(Some(f)) == baseline, "{name}: {classes} classes, {cells} cells");
                }
            }
        }
    }

    #[test]
    fn the_first_non_finite_value_is_found_in_any_chunk() {
        let len = 3 * FINITE_CHUNK + 5;
        assert_eq!(first_non_finite(&vec![1.5f32; len]), None);
        for at in [0, 1, FINITE_CHUNK - 1, FINITE_CHUNK, FINITE_CHUNK + 1, 2 * FINITE_CHUNK + 7, len - 1] {
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                let mut values: Vec<f32> = (0..len).map(|i| i as f32 - 100.0).collect();
                values[at] = bad;
                // A second one later must not be the one named.
                if at + 3 < len {
                    values[at + 3] = f32::NAN;
                }
                assert_eq!(first_non_finite(&values), Some(at), "{bad} at {at}");
            }
        }
        // The largest finite values are finite.
        assert_eq!(first_non_finite(&[f32::MAX, f32::MIN, f32::MIN_POSITIVE, -0.0]), None);
    }

    #[test]
    fn softmax_is_stable_for_large_logits() {
        let g = small_grid();
        let mut logits = vec![0f32; 2 * 6];
        logits[0] = 1000.0;
        logits[6] = 999.0;
        logits[1] = -1000.0;
        logits[7] = -1001.0;
        let m = LocalMap::from_logits(g, names(2), &logits).unwrap();
        let p = m.probabilities();
        let expect = 1.0 / (1.0 + (-1.0f32).exp());
        assert!((p[0] - expect).abs() < 1e-6 && (p[1] - expect).abs() < 1e-6, "{p:?}");
        assert!(p.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn parallel_result_equals_a_plain_loop() {
        let g = GridSpec::MAP_SETTING; // 80,000 cells: several tasks
        let classes = 4;
        let cells = g.cells();
        let logits: Vec<f32> =
            (0..classes * cells).map(|i| ((i * 7919) % 1000) as f32 / 100.0 - 5.0).collect();
        let m = LocalMap::from_logits(g, crate::model_meta::map_classes(), &logits).unwrap();
        for cell in (0..cells).step_by(997) {
            let l: Vec<f32> = (0..classes).map(|c| logits[c * cells + cell]).collect();
            let best = (0..classes).fold(0, |b, c| if l[c] > l[b] { c } else { b });
            assert_eq!(m.labels()[cell] as usize, best);
            let sum: f32 = (0..classes).map(|c| m.probabilities()[c * cells + cell]).sum();
            assert!((sum - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn lookup_by_ego_point_follows_the_grid_layout() {
        let g = small_grid();
        // Class 1 wins only at row 1 (y in [0, 1)), col 2 (x in [1, 2)).
        let mut logits = vec![0f32; 2 * 6];
        logits[6 + 5] = 4.0;
        let m = LocalMap::from_logits(g, names(2), &logits).unwrap();
        assert_eq!(m.label_at(1.5, 0.5), Some(1));
        assert_eq!(m.label_at(1.5, -0.5), Some(0));
        assert_eq!(m.label_at(2.5, 0.5), None);
        let p = m.probability_at(1.5, 0.5, 1).unwrap();
        assert!((p - 1.0 / (1.0 + (-4.0f32).exp())).abs() < 1e-6);
        assert_eq!(m.probability_at(1.5, 0.5, 2), None);
        assert_eq!(m.origin_m(), (-1.0, -1.0));
        assert_eq!((m.rows(), m.cols(), m.resolution_m()), (2, 3, 1.0));
    }

    #[test]
    fn bad_logits_are_errors_naming_what_is_wrong() {
        let g = small_grid();
        let e = LocalMap::from_logits(g, names(2), &[0.0; 11]).unwrap_err().to_string();
        assert!(e.contains("expected 12") && e.contains("found 11"), "{e}");
        let mut logits = vec![0f32; 12];
        logits[6 + 4] = f32::NAN;
        let e = LocalMap::from_logits(g, names(2), &logits).unwrap_err().to_string();
        assert!(e.contains("class 1 at row 1 col 1"), "{e}");
        let e = LocalMap::from_logits(g, names(1), &[0.0; 6]).unwrap_err().to_string();
        assert!(e.contains("found 1"), "{e}");
    }
}
