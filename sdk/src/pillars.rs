//! Pillarization: the 15 per-point features and the flat cell index of each point.
//!
//! This is the one pre-processing shared by training (`lidar2map-export`, Burn) and inference
//! (the ONNX Runtime engine): both call [`Pillarizer::run`] (or [`pillarize`]) on points in the
//! keyframe's ego frame (see [`crate::sweeps`]), so a model and the SDK cannot disagree about
//! its inputs.
//!
//! # What is computed
//! Every point inside the grid (the cell of [`GridSpec::cell_of`]: x, y and z inside their
//! ranges) is kept, in input order; the others are dropped and counted ([`PillarStats`]). A
//! *pillar* is the set of kept points sharing a cell; there is no cap on points per pillar
//! (dynamic pillars: the model scatter-means per-point embeddings by [`Pillars::cell_index`]).
//! Per kept point, the columns of [`Pillars::features`] are, in exactly the order of
//! [`POINT_FEATURES`]:
//!
//! | col | feature | value |
//! |---|---|---|
//! | 0..3 | `x_m`, `y_m`, `z_m` | the point, ego frame |
//! | 3 | `intensity` | as given (the readers give 0..1: [`crate::points::intensity`]) |
//! | 4 | `time_lag_s` | as given |
//! | 5 | `pillar_point_count` | number of kept points in the pillar, as f32 |
//! | 6..9 | `d{x,y,z}_from_pillar_centroid_m` | point − pillar centroid |
//! | 9..12 | `pillar_centroid_{x,y,z}_m` | mean of the pillar's kept points |
//! | 12..15 | `d{x,y,z}_from_cell_centre_m` | point − ([`GridSpec::cell_centre_m`], [`GridSpec::z_centre_m`]) |
//!
//! # Numeric conventions
//! - All arithmetic is f32 and sequential in input order, so the results are deterministic
//!   and bit-identical between training and inference on any machine (no FMA contraction, no
//!   thread-dependent summation order).
//! - Binning is exactly [`GridSpec::cell_of`]: `col = floor((x − x_min_m) / resolution_m)`,
//!   `row = floor((y − y_min_m) / resolution_m)` with an IEEE division (not a multiplication
//!   by the reciprocal, which would move points across cell edges); z in `[z_min_m, z_max_m)`.
//!   The cell centre is `x_min_m + (col + 0.5) · resolution_m` ([`GridSpec::cell_centre_m`]);
//!   the z "centre" is the middle of the single z bin ([`GridSpec::z_centre_m`]).
//! - The centroid is accumulated as an f32 sum of *offsets from the cell centre* (|dx|, |dy|
//!   ≤ resolution / 2), not of absolute coordinates, then `centroid = centre + sum / count`:
//!   this keeps about 1e-6 m for thousands of points per pillar, as good as f64 sums of
//!   absolute coordinates (checked against an f64 reference in the tests) at half the
//!   accumulator size.
//! - `d*_from_pillar_centroid_m = point − centroid`, both f32.
//! - A point is *non-finite* when any of its five channels (x, y, z, intensity, time lag) is
//!   NaN or infinite; such points are dropped before the grid test and counted apart.
//!
//! # Performance
//! Two passes and a short one between. Pass 1 bins eight points at a time (branch-free, so
//! the compiler vectorises the division and the grid test), adds each kept point to its
//! cell's 16-byte accumulator (one 4-lane addition: offsets and count) and lists the point,
//! and the cell when it is new. The cells listed then turn their sums into centroids. Pass 2
//! walks the kept points in order and writes the 15 columns, without a branch. Accumulators
//! are touched sparsely and reset only where touched; there is no hashing and, once the
//! buffers have grown to the largest frame seen, no allocation. One thread on purpose: pass 2 is bound
//! by memory bandwidth (68 bytes written per kept point; splitting it over two threads saved
//! about 0.1 ms of 1.2 ms on the 2-core development machine), and a second core does more
//! good running the next frame's pillarization beside this frame's inference. Measured in
//! `benches/benches/pillarize.rs`.
//!
//! On CPUs with AVX-512 F the passes in `pillars/avx512.rs` run instead: sixteen points binned per
//! step and the kept ones compressed into lists, the accumulation as a pass of its own over
//! those lists, and each row built in one register and written with one masked store, the
//! cell indices apart (two interleaved output streams write much slower than one each). They
//! are bit-identical to the portable passes (tested on every run); the portable passes
//! compiled for AVX2 serve CPUs without AVX-512.
//!
//! # f16 features
//! For an FP16 model, [`Pillarizer::with_feature_precision`] with [`Precision::Fp16`] writes
//! the features as f16 ([`Pillars::features_f16`]; rounded to nearest, ties to even, from the
//! same f32 values), so the engine need not convert them. The AVX-512 rows are converted in
//! the register they are built in and written at half the bytes; the portable passes write
//! f32 rows and convert them after. Both give the f16 of the f32 features, bit for bit.

use half::f16;

use crate::error::{Error, Result};
use crate::fast_math::floor_below_2_pow_23;
use crate::grid::GridSpec;
use crate::halves;
use crate::model_meta::{Precision, POINT_FEATURES};
use crate::points::Point;

#[cfg(target_arch = "x86_64")]
mod avx512;

/// Number of per-point features (columns of [`Pillars::features`]).
pub const NUM_POINT_FEATURES: usize = 15;

const _: () = assert!(NUM_POINT_FEATURES == POINT_FEATURES.len());

/// The largest grid a [`Pillarizer`] accepts, in cells (32 bytes of state per cell).
pub const MAX_GRID_CELLS: usize = 1 << 26;

/// The most cells along one axis a [`Pillarizer`] accepts (binning uses exact f32 integers).
pub const MAX_GRID_CELLS_PER_AXIS: usize = 1 << 22;

/// The most points one run accepts (2^24: a cell's point count is an f32, exact up to 2^24).
pub const MAX_POINTS: usize = 1 << 24;

/// Points binned together (one pass-1 batch).
const LANES: usize = 8;

/// Column of `pillar_point_count` in [`Pillars::features`].
const COL_COUNT: usize = 5;
/// First column of `d*_from_pillar_centroid_m`.
const COL_FROM_CENTROID: usize = 6;
/// First column of `pillar_centroid_*_m`.
const COL_CENTROID: usize = 9;
/// First column of `d*_from_cell_centre_m`.
const COL_FROM_CENTRE: usize = 12;

const _: () = assert!(
    COL_COUNT == 5
        && COL_FROM_CENTROID == 6
        && COL_CENTROID == 9
        && COL_FROM_CENTRE + 3 == NUM_POINT_FEATURES
);

/// Counts of what happened to the input points.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PillarStats {
    /// Points given.
    pub points_in: usize,
    /// Points kept (inside the grid and finite): the rows of [`Pillars::features`].
    pub kept: usize,
    /// Finite points outside the grid's x, y or z range.
    pub dropped_outside_grid: usize,
    /// Points with a NaN or infinite channel.
    pub dropped_non_finite: usize,
}

/// The model's inputs for one frame.
///
/// # Shapes
/// - `features`: `[num_points, NUM_POINT_FEATURES]`, row-major, f32 (the ONNX input
///   [`crate::model_meta::INPUT_POINT_FEATURES`]); empty when the pillarizer writes f16.
/// - `features_f16`: the same as f16, when the pillarizer writes f16
///   ([`Pillarizer::with_feature_precision`]); empty otherwise.
/// - `cell_index`: `[num_points]`, i64, the flat index `row * cols + col` of each point's cell
///   (row = y index, col = x index, as [`GridSpec`]); the ONNX input
///   [`crate::model_meta::INPUT_POINT_CELL_INDEX`] is this shaped `[num_points, 1]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Pillars {
    /// Per-point features, `num_points x 15`, row-major, columns as [`POINT_FEATURES`] (empty
    /// from a pillarizer that writes f16).
    pub features: Vec<f32>,
    /// The features as f16, `num_points x 15`, from a pillarizer made with
    /// [`Precision::Fp16`] features (empty otherwise).
    pub features_f16: Vec<f16>,
    /// Per-point flat cell index `row * cols + col`.
    pub cell_index: Vec<i64>,
    /// Number of non-empty pillars (distinct values in `cell_index`).
    pub num_pillars: usize,
    /// What happened to the input points.
    pub stats: PillarStats,
}

impl Pillars {
    /// Number of kept points (rows of `features`).
    pub fn num_points(&self) -> usize {
        self.cell_index.len()
    }

    /// The 15 features of kept point `i`, or `None` past the end.
    pub fn point_features(&self, i: usize) -> Option<&[f32]> {
        let start = i.checked_mul(NUM_POINT_FEATURES)?;
        self.features.get(start..start.checked_add(NUM_POINT_FEATURES)?)
    }

    /// Resets the counts; the buffers keep their contents until pass 2 resizes them (clearing
    /// them here would make pass 2 zero-fill the whole feature buffer again on every frame).
    fn reset_counts(&mut self, points_in: usize) {
        self.num_pillars = 0;
        self.stats = PillarStats { points_in, ..PillarStats::default() };
    }
}

/// Per-cell state, all zero between runs.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(32))]
struct CellAccumulator {
    /// `[x, y, z, count]`, one 16-byte lane group. During pass 1 `x, y, z` are sums of offsets
    /// from the cell centre; once the cell is finalised they are its centroid. `count` is the
    /// number of points as an exact f32 (at most [`MAX_POINTS`]).
    sums: [f32; 4],
    /// `[x, y, z, 0]` of the cell centre ([`GridSpec::cell_centre_m`], [`GridSpec::z_centre_m`]),
    /// set when the cell is finalised.
    centre: [f32; 4],
}

/// What pass 1 keeps of a point for pass 2.
#[derive(Clone, Copy, Debug, Default)]
struct KeptPoint {
    /// Index in the input.
    src: u32,
    /// Flat cell index.
    cell: u32,
}

/// The grid as pass 1 uses it.
#[derive(Clone, Copy, Debug)]
struct Binning {
    x_min_m: f32,
    x_max_m: f32,
    y_min_m: f32,
    y_max_m: f32,
    z_min_m: f32,
    z_max_m: f32,
    z_centre_m: f32,
    resolution_m: f32,
    cols_f: f32,
    rows_f: f32,
    cols: u32,
    /// First of the `LANES` scratch accumulators that dropped points are added to (so the
    /// batch needs no branch); they sit past the grid's cells and are reset after each run.
    first_dummy_cell: u32,
}

/// Running counts of pass 1.
#[derive(Clone, Copy, Debug, Default)]
struct BinCounts {
    kept: usize,
    /// Distinct cells of the kept points (listed in `Pillarizer::touched`).
    pillars: usize,
    non_finite: usize,
    outside: usize,
}

/// Reusable pillarization for one grid: keeps its buffers between frames, so a steady stream
/// of frames allocates nothing after the first (largest) one.
#[derive(Clone, Debug)]
pub struct Pillarizer {
    grid: GridSpec,
    binning: Binning,
    /// `grid.cells()` accumulators, then `LANES` scratch ones.
    cells: Vec<CellAccumulator>,
    /// Cells touched in this run, in the order of their first kept point (the first
    /// `num_pillars` entries are valid).
    touched: Vec<u32>,
    /// Kept points of this run (the first `BinCounts::kept` entries are valid).
    kept: Vec<KeptPoint>,
    out: Pillars,
    /// Which passes run (the best the CPU has; tests compare them).
    passes: Passes,
    /// f32 or f16 features.
    feature_precision: Precision,
    /// The kept points as the AVX-512 passes list them.
    #[cfg(target_arch = "x86_64")]
    kept_lists: avx512::KeptLists,
}

/// The implementations of the passes, all bit-identical.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Passes {
    /// The portable passes, compiled for the baseline target.
    Portable,
    /// The portable passes compiled for AVX2.
    Avx2,
    /// The passes of [`avx512`] (intrinsics).
    Avx512,
}

impl Passes {
    /// The best the CPU runs.
    fn detect() -> Passes {
        #[cfg(target_arch = "x86_64")]
        {
            if avx512::available() {
                return Passes::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Passes::Avx2;
            }
        }
        Passes::Portable
    }
}

impl Pillarizer {
    /// A pillarizer for `grid`, which must be valid ([`GridSpec::validate`]) and hold at most
    /// [`MAX_GRID_CELLS`] cells, at most [`MAX_GRID_CELLS_PER_AXIS`] along each axis.
    pub fn new(grid: GridSpec) -> Result<Self> {
        grid.validate()?;
        let (rows, cols) = (grid.rows(), grid.cols());
        let cells = grid.cells();
        if cells > MAX_GRID_CELLS || rows > MAX_GRID_CELLS_PER_AXIS || cols > MAX_GRID_CELLS_PER_AXIS {
            return Err(Error::InvalidArgument(format!(
                "grid {rows} x {cols} = {cells} cells: the pillarizer supports at most {MAX_GRID_CELLS} cells, \
                 {MAX_GRID_CELLS_PER_AXIS} along an axis"
            )));
        }
        let binning = Binning {
            x_min_m: grid.x_min_m,
            x_max_m: grid.x_max_m,
            y_min_m: grid.y_min_m,
            y_max_m: grid.y_max_m,
            z_min_m: grid.z_min_m,
            z_max_m: grid.z_max_m,
            z_centre_m: grid.z_centre_m(),
            resolution_m: grid.resolution_m,
            cols_f: cols as f32,
            rows_f: rows as f32,
            cols: cols as u32,
            first_dummy_cell: cells as u32,
        };
        Ok(Pillarizer {
            grid,
            binning,
            cells: vec![CellAccumulator::default(); cells + LANES],
            touched: Vec::new(),
            kept: Vec::new(),
            out: Pillars::default(),
            passes: Passes::detect(),
            feature_precision: Precision::Fp32,
            #[cfg(target_arch = "x86_64")]
            kept_lists: avx512::KeptLists::default(),
        })
    }

    /// Writes the features as a model of `precision` takes them ([`Precision::io`]): f32 into
    /// [`Pillars::features`] (the default; FP32 and INT8 models), or f16 into
    /// [`Pillars::features_f16`] (FP16 models).
    pub fn with_feature_precision(mut self, precision: Precision) -> Self {
        self.feature_precision = precision.io();
        self
    }

    /// Whether the features are written as f32 ([`Precision::Fp32`]) or f16 ([`Precision::Fp16`]).
    pub fn feature_precision(&self) -> Precision {
        self.feature_precision
    }

    /// The grid.
    pub fn grid(&self) -> &GridSpec {
        &self.grid
    }

    /// Pillarizes `points_in_ego` into the pillarizer's own buffer and returns it.
    ///
    /// Errors: [`Error::InvalidArgument`] when no point is kept (empty input, or every point
    /// non-finite or outside the grid), naming the counts; or more than [`MAX_POINTS`] points.
    pub fn run(&mut self, points_in_ego: &[Point]) -> Result<&Pillars> {
        let mut out = std::mem::take(&mut self.out);
        let result = self.run_into(points_in_ego, &mut out);
        self.out = out;
        result.map(|()| &self.out)
    }

    /// Pillarizes `points_in_ego` into `out`, reusing its buffers. On error `out` holds no
    /// points and its `stats` say why.
    ///
    /// # Shapes
    /// - `points_in_ego`: `[N]` points, ego frame.
    /// - `out.features`: `[K, 15]`, `out.cell_index`: `[K]`, with `K = out.stats.kept <= N`.
    pub fn run_into(&mut self, points_in_ego: &[Point], out: &mut Pillars) -> Result<()> {
        out.reset_counts(points_in_ego.len());
        let result = self.pillarize(points_in_ego, out);
        // Leave every accumulator at zero for the next run, whatever happened.
        let touched = self.touched.get(..out.num_pillars).unwrap_or_default();
        for (k, &cell) in touched.iter().enumerate() {
            prefetch_cell_ahead(&self.cells, touched, k);
            if let Some(acc) = self.cells.get_mut(cell as usize) {
                *acc = CellAccumulator::default();
            }
        }
        for acc in self.cells.iter_mut().skip(self.binning.first_dummy_cell as usize) {
            *acc = CellAccumulator::default();
        }
        match (&result, self.feature_precision) {
            (Err(_), _) => {
                out.features.clear();
                out.features_f16.clear();
                out.cell_index.clear();
                out.num_pillars = 0;
            }
            // Only the features of this pillarizer's precision are output.
            (Ok(()), Precision::Fp16) => out.features.clear(),
            (Ok(()), _) => out.features_f16.clear(),
        }
        result
    }

    /// The passes the CPU runs best: [`avx512`], or [`Self::pillarize_passes`] compiled for
    /// AVX2 or the baseline (the same arithmetic on wider vectors: IEEE results do not depend
    /// on the vector width, so the output is bit-identical in every case; tested).
    fn pillarize(&mut self, points_in_ego: &[Point], out: &mut Pillars) -> Result<()> {
        #[cfg(target_arch = "x86_64")]
        match self.passes {
            // SAFETY: `passes` is set from what the CPU reports (`Passes::detect`).
            Passes::Avx512 => return unsafe { self.pillarize_avx512(points_in_ego, out) },
            Passes::Avx2 => return unsafe { self.pillarize_avx2(points_in_ego, out) },
            Passes::Portable => {}
        }
        self.pillarize_passes(points_in_ego, out)
    }

    /// The passes of [`avx512`]; the counts, errors and output of [`Self::pillarize_passes`].
    ///
    /// # Safety
    /// The CPU must have what [`avx512::available`] checks.
    #[cfg(target_arch = "x86_64")]
    unsafe fn pillarize_avx512(&mut self, points_in_ego: &[Point], out: &mut Pillars) -> Result<()> {
        check_point_count(points_in_ego)?;
        let lists = &mut self.kept_lists;
        // SAFETY: the caller's CPU check; at most MAX_POINTS points (checked above).
        let binned = unsafe { avx512::bin(points_in_ego, &self.binning, lists) };
        // SAFETY: the caller's CPU check; `lists` from `bin` with `binned.kept` points.
        let (pillars, accumulated) =
            unsafe { avx512::accumulate(&mut self.cells, &mut self.touched, lists, binned.kept, &self.grid) };
        let counts = BinCounts {
            kept: binned.kept,
            pillars,
            non_finite: binned.non_finite,
            outside: points_in_ego.len() - binned.kept - binned.non_finite,
        };
        self.record_counts(points_in_ego, &counts, out)?;
        accumulated?;
        self.prepare_rows(&counts, self.feature_precision, out)?;
        let (cells, lists, grid) = (&self.cells, &self.kept_lists, &self.grid);
        let (kept, cell_index) = (counts.kept, &mut out.cell_index);
        // SAFETY: the caller's CPU check.
        unsafe {
            match self.feature_precision {
                Precision::Fp16 => avx512::write_rows(
                    points_in_ego,
                    cells,
                    lists,
                    kept,
                    &mut out.features_f16,
                    cell_index,
                    grid,
                ),
                _ => {
                    avx512::write_rows(points_in_ego, cells, lists, kept, &mut out.features, cell_index, grid)
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn pillarize_avx2(&mut self, points_in_ego: &[Point], out: &mut Pillars) -> Result<()> {
        self.pillarize_passes(points_in_ego, out)
    }

    #[inline(always)]
    fn pillarize_passes(&mut self, points_in_ego: &[Point], out: &mut Pillars) -> Result<()> {
        check_point_count(points_in_ego)?;
        let counts = self.bin_and_accumulate(points_in_ego);
        self.record_counts(points_in_ego, &counts, out)?;
        // f32 rows in every case; for f16 features, converted after.
        self.prepare_rows(&counts, Precision::Fp32, out)?;
        self.write_features(points_in_ego, counts.kept, out)?;
        if self.feature_precision == Precision::Fp16 {
            halves::convert_into(&out.features, &mut out.features_f16);
        }
        Ok(())
    }

    /// Between accumulation and the rows, whichever passes run: the centroids, and the output
    /// buffers sized for the kept points (`rows`: the features buffer the rows are written to).
    fn prepare_rows(&mut self, counts: &BinCounts, rows: Precision, out: &mut Pillars) -> Result<()> {
        self.finalise_centroids(counts.pillars)?;
        let len = counts.kept * NUM_POINT_FEATURES;
        match rows {
            Precision::Fp16 => out.features_f16.resize(len, f16::ZERO),
            _ => out.features.resize(len, 0.0),
        }
        out.cell_index.resize(counts.kept, 0);
        Ok(())
    }

    /// Copies pass 1's counts into `out`; an error naming them when no point was kept.
    fn record_counts(&self, points_in_ego: &[Point], counts: &BinCounts, out: &mut Pillars) -> Result<()> {
        out.num_pillars = counts.pillars;
        out.stats.kept = counts.kept;
        out.stats.dropped_non_finite = counts.non_finite;
        out.stats.dropped_outside_grid = counts.outside;
        let grid = &self.grid;
        if counts.kept == 0 {
            return Err(Error::InvalidArgument(format!(
                "no point inside the grid: {} points, {} non-finite, {} outside x [{}, {}) y [{}, {}) z [{}, {}) m",
                points_in_ego.len(),
                counts.non_finite,
                counts.outside,
                grid.x_min_m,
                grid.x_max_m,
                grid.y_min_m,
                grid.y_max_m,
                grid.z_min_m,
                grid.z_max_m
            )));
        }
        Ok(())
    }

    /// Between the passes: turns the sums of each touched cell into its centroid.
    fn finalise_centroids(&mut self, pillars: usize) -> Result<()> {
        let grid = &self.grid;
        let cols = self.binning.cols;
        let z_centre_m = self.binning.z_centre_m;
        let touched = self.touched.get(..pillars).unwrap_or_default();
        for (k, &cell) in touched.iter().enumerate() {
            prefetch_cell_ahead(&self.cells, touched, k);
            // u32 division (the grid has fewer than 2^26 cells): a 64-bit one costs several
            // times more on some CPUs.
            let (Some(acc), Some(row), Some(col)) =
                (self.cells.get_mut(cell as usize), cell.checked_div(cols), cell.checked_rem(cols))
            else {
                return Err(cell_out_of_range(cell as usize, grid));
            };
            let (cx, cy) = grid.cell_centre_m(row as usize, col as usize);
            let [sx, sy, sz, n] = acc.sums;
            let [mx, my, mz] = [sx / n, sy / n, sz / n];
            acc.sums = [cx + mx, cy + my, z_centre_m + mz, n];
            acc.centre = [cx, cy, z_centre_m, 0.0];
        }
        Ok(())
    }

    /// Pass 2: writes the 15 columns of every kept point, in input order, from the point, its
    /// cell's centroid and its offset from the cell centre.
    #[inline(always)]
    fn write_features(&self, points_in_ego: &[Point], kept: usize, out: &mut Pillars) -> Result<()> {
        let kept = self.kept.get(..kept).unwrap_or_default();
        let rows = out.features.chunks_exact_mut(NUM_POINT_FEATURES).zip(out.cell_index.iter_mut());
        for (kp, (row, cell_index)) in kept.iter().zip(rows) {
            let p = points_in_ego.get(kp.src as usize).ok_or_else(|| {
                Error::Internal(format!(
                    "kept point {} past the {} input points",
                    kp.src,
                    points_in_ego.len()
                ))
            })?;
            let cell = kp.cell as usize;
            let acc = self.cells.get(cell).ok_or_else(|| cell_out_of_range(cell, &self.grid))?;
            let [x, y, z, count] = acc.sums;
            let [cx, cy, cz, _] = acc.centre;
            row.copy_from_slice(&[
                p.x_m,
                p.y_m,
                p.z_m,
                p.intensity,
                p.time_lag_s,
                count,
                p.x_m - x,
                p.y_m - y,
                p.z_m - z,
                x,
                y,
                z,
                p.x_m - cx,
                p.y_m - cy,
                p.z_m - cz,
            ]);
            *cell_index = i64::from(kp.cell);
        }
        Ok(())
    }

    /// Pass 1: bins every point, adds the kept ones to their cells' accumulators and
    /// records them.
    #[inline(always)]
    fn bin_and_accumulate(&mut self, points_in_ego: &[Point]) -> BinCounts {
        // Room for a whole batch past the last kept point: a batch writes a slot per lane.
        let room = points_in_ego.len() + LANES;
        if self.kept.len() < room {
            self.kept.resize(room, KeptPoint::default());
        }
        if self.touched.len() < room {
            self.touched.resize(room, 0);
        }
        let mut counts = BinCounts::default();
        let mut non_finite = [0u32; LANES];
        let (batches, rest) = points_in_ego.as_chunks::<LANES>();
        for (i, batch) in batches.iter().enumerate() {
            self.bin_batch(batch, (i * LANES) as u32, &mut counts, &mut non_finite);
        }
        if !rest.is_empty() {
            // Pad with non-finite points, which are never kept, and take them off the count.
            let pad = Point { x_m: f32::NAN, ..Point::default() };
            let mut batch = [pad; LANES];
            for (slot, p) in batch.iter_mut().zip(rest) {
                *slot = *p;
            }
            self.bin_batch(&batch, (batches.len() * LANES) as u32, &mut counts, &mut non_finite);
        }
        let padding = (LANES - rest.len()) % LANES;
        counts.non_finite = non_finite.iter().map(|&n| n as usize).sum::<usize>() - padding;
        counts.outside = points_in_ego.len() - counts.kept - counts.non_finite;
        counts
    }

    /// Bins the points of `batch`, whose first point has input index `first`; counts the
    /// non-finite ones per lane in `non_finite`.
    ///
    /// Written so that it vectorises even without MIR inlining (which incremental builds
    /// turn off, and without which an `if` here stays a branch): the batch is first copied
    /// into per-channel lane arrays, then each step is a plain loop over lanes using masks,
    /// not `if`s, and only `as` casts.
    #[inline(always)]
    fn bin_batch(
        &mut self,
        batch: &[Point; LANES],
        first: u32,
        counts: &mut BinCounts,
        non_finite: &mut [u32; LANES],
    ) {
        let b = self.binning;
        let mut x = [0f32; LANES];
        let mut y = [0f32; LANES];
        let mut z = [0f32; LANES];
        // 0 * v is 0 for a finite v and NaN for an infinite or NaN one.
        let mut zero_if_finite = [0f32; LANES];
        for (j, p) in batch.iter().enumerate() {
            x[j] = p.x_m;
            y[j] = p.y_m;
            z[j] = p.z_m;
            zero_if_finite[j] =
                p.x_m * 0.0 + p.y_m * 0.0 + p.z_m * 0.0 + p.intensity * 0.0 + p.time_lag_s * 0.0;
        }
        let mut cell = [0u32; LANES];
        let mut dx_m = [0f32; LANES];
        let mut dy_m = [0f32; LANES];
        let mut valid = [0u32; LANES];
        for j in 0..LANES {
            let finite = zero_if_finite[j] == 0.0;
            let c = (x[j] - b.x_min_m) / b.resolution_m;
            let r = (y[j] - b.y_min_m) / b.resolution_m;
            // floor(c) in [0, cols) exactly when c in [0, cols): as GridSpec::cell_of, which
            // also tests the upper bounds explicitly.
            let inside = (z[j] >= b.z_min_m)
                & (z[j] < b.z_max_m)
                & (x[j] < b.x_max_m)
                & (y[j] < b.y_max_m)
                & (c >= 0.0)
                & (c < b.cols_f)
                & (r >= 0.0)
                & (r < b.rows_f);
            // All-ones where inside (resp. kept), by masks rather than `if`s.
            let inside_mask = (inside as u32).wrapping_neg();
            let keep = (finite & inside) as u32;
            let keep_mask = keep.wrapping_neg();
            // c and r where inside, else 0.0, so the floor below stays in its range.
            let (col_f, col) = floor_below_2_pow_23(f32::from_bits(c.to_bits() & inside_mask));
            let (row_f, row) = floor_below_2_pow_23(f32::from_bits(r.to_bits() & inside_mask));
            valid[j] = keep;
            cell[j] = ((row * b.cols + col) & keep_mask) | ((b.first_dummy_cell + j as u32) & !keep_mask);
            non_finite[j] += (!finite) as u32;
            // As GridSpec::cell_centre_m (col_f is the exact f32 of col).
            dx_m[j] = x[j] - (b.x_min_m + (col_f + 0.5) * b.resolution_m);
            dy_m[j] = y[j] - (b.y_min_m + (row_f + 0.5) * b.resolution_m);
        }
        for j in 0..LANES {
            // `cell` is in range by construction (a grid cell or a scratch one); `get_mut`
            // keeps that a checked fact rather than a panic.
            let mut first_in_cell = 0;
            if let Some(acc) = self.cells.get_mut(cell[j] as usize) {
                let [x, y, z_sum, n] = acc.sums;
                first_in_cell = (n == 0.0) as u32;
                acc.sums = [x + dx_m[j], y + dy_m[j], z_sum + (z[j] - b.z_centre_m), n + 1.0];
            }
            // Written for every lane, counted only for kept points (the slots past the count
            // are overwritten by the next lane or batch).
            if let Some(slot) = self.kept.get_mut(counts.kept) {
                *slot = KeptPoint { src: first + j as u32, cell: cell[j] };
            }
            if let Some(slot) = self.touched.get_mut(counts.pillars) {
                *slot = cell[j];
            }
            counts.kept += valid[j] as usize;
            counts.pillars += (valid[j] & first_in_cell) as usize;
        }
    }
}

/// An error past [`MAX_POINTS`] points.
fn check_point_count(points_in_ego: &[Point]) -> Result<()> {
    if points_in_ego.len() > MAX_POINTS {
        return Err(Error::InvalidArgument(format!(
            "pillarize: {} points, at most {MAX_POINTS} supported",
            points_in_ego.len()
        )));
    }
    Ok(())
}

/// How many listed cells ahead the passes over the touched cells prefetch.
const PREFETCH_CELLS: usize = 16;

/// In a pass over the touched cells at `touched[k]`: asks for the cache line of the cell
/// [`PREFETCH_CELLS`] further on (nothing past the end, or where the CPU has no prefetch
/// instruction).
#[inline(always)]
fn prefetch_cell_ahead(cells: &[CellAccumulator], touched: &[u32], k: usize) {
    let acc = touched.get(k + PREFETCH_CELLS).and_then(|&cell| cells.get(cell as usize));
    #[cfg(target_arch = "x86_64")]
    if let Some(acc) = acc {
        // SAFETY: SSE is part of x86_64; a prefetch reads nothing and never faults.
        unsafe {
            std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                acc as *const CellAccumulator as *const i8,
            )
        };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = acc;
}

fn cell_out_of_range(cell: usize, grid: &GridSpec) -> Error {
    Error::Internal(format!("cell {cell} outside the {} x {} grid", grid.rows(), grid.cols()))
}

/// One-shot pillarization of `points_in_ego` on `grid` (allocates; use a [`Pillarizer`] for
/// a stream of frames). Errors as [`Pillarizer::new`] and [`Pillarizer::run`].
pub fn pillarize(points_in_ego: &[Point], grid: &GridSpec) -> Result<Pillars> {
    let mut pillarizer = Pillarizer::new(*grid)?;
    let mut out = Pillars::default();
    pillarizer.run_into(points_in_ego, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(x_m: f32, y_m: f32, z_m: f32) -> Point {
        Point { x_m, y_m, z_m, intensity: 7.0, time_lag_s: 0.05 }
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-5
    }

    /// A small grid: x in [0, 4), y in [0, 2), 1 m cells, z in [-2, 4) (z centre 1 m).
    fn small_grid() -> GridSpec {
        GridSpec {
            x_min_m: 0.0,
            x_max_m: 4.0,
            y_min_m: 0.0,
            y_max_m: 2.0,
            z_min_m: -2.0,
            z_max_m: 4.0,
            resolution_m: 1.0,
        }
    }

    #[test]
    fn feature_names_match_model_meta() {
        assert_eq!(POINT_FEATURES[COL_COUNT], "pillar_point_count");
        assert_eq!(POINT_FEATURES[COL_FROM_CENTROID], "dx_from_pillar_centroid_m");
        assert_eq!(POINT_FEATURES[COL_CENTROID + 2], "pillar_centroid_z_m");
        assert_eq!(POINT_FEATURES[COL_FROM_CENTRE], "dx_from_cell_centre_m");
    }

    #[test]
    fn hand_computed_features_in_two_cells() {
        // Cell (row 0, col 1): centre (1.5, 0.5); points (1.2, 0.1, 0) and (1.8, 0.3, 2).
        // Cell (row 1, col 3): centre (3.5, 1.5); point (3.9, 1.6, -1).
        let points = [pt(1.2, 0.1, 0.0), pt(3.9, 1.6, -1.0), pt(1.8, 0.3, 2.0)];
        let p = pillarize(&points, &small_grid()).unwrap();
        assert_eq!(p.num_points(), 3);
        assert_eq!(p.num_pillars, 2);
        assert_eq!(p.cell_index, vec![1, 4 + 3, 1]);
        #[rustfmt::skip]
        let expected: [[f32; 15]; 3] = [
            // x, y, z, i, t, n, d-centroid (3), centroid (3), d-centre (3, z centre 1 m)
            [1.2, 0.1, 0.0, 7.0, 0.05, 2.0, -0.3, -0.1, -1.0, 1.5, 0.2, 1.0, -0.3, -0.4, -1.0],
            [3.9, 1.6, -1.0, 7.0, 0.05, 1.0, 0.0, 0.0, 0.0, 3.9, 1.6, -1.0, 0.4, 0.1, -2.0],
            [1.8, 0.3, 2.0, 7.0, 0.05, 2.0, 0.3, 0.1, 1.0, 1.5, 0.2, 1.0, 0.3, -0.2, 1.0],
        ];
        for (i, want) in expected.iter().enumerate() {
            let got = p.point_features(i).unwrap();
            assert!(got.iter().zip(want).all(|(a, b)| close(*a, *b)), "point {i}: {got:?} != {want:?}");
        }
        assert!(p.point_features(3).is_none());
        assert_eq!(
            p.stats,
            PillarStats { points_in: 3, kept: 3, dropped_outside_grid: 0, dropped_non_finite: 0 }
        );
    }

    #[test]
    fn dropped_points_are_counted() {
        let g = small_grid();
        let points = [
            pt(0.5, 0.5, 0.0),      // kept
            pt(-0.1, 0.5, 0.0),     // x below
            pt(4.0, 0.5, 0.0),      // x at the exclusive bound
            pt(0.5, 2.5, 0.0),      // y above
            pt(0.5, -3.0, 0.0),     // y below
            pt(0.5, 0.5, 4.0),      // z at the exclusive bound
            pt(0.5, 0.5, -2.5),     // z below
            pt(f32::NAN, 0.5, 0.0), // NaN x
            pt(0.5, f32::INFINITY, 0.0),
            pt(0.5, 0.5, f32::NEG_INFINITY),
            Point { intensity: f32::NAN, ..pt(0.5, 0.5, 0.0) },
            Point { time_lag_s: f32::INFINITY, ..pt(0.5, 0.5, 0.0) },
            pt(3.999, 1.999, -2.0), // kept: the inclusive lower z bound, last cell
        ];
        let p = pillarize(&points, &g).unwrap();
        assert_eq!(
            p.stats,
            PillarStats { points_in: 13, kept: 2, dropped_outside_grid: 6, dropped_non_finite: 5 }
        );
        assert_eq!(p.cell_index, vec![0, 7]);
        assert_eq!(p.features.len(), 2 * NUM_POINT_FEATURES);
    }

    #[test]
    fn nothing_kept_is_a_typed_error_naming_the_counts() {
        let g = GridSpec::MAP_SETTING;
        let e = pillarize(&[], &g).unwrap_err();
        assert_eq!(e.code(), crate::ErrorCode::InvalidArgument);
        assert!(e.to_string().contains("0 points"), "{e}");
        let mut points = vec![pt(f32::NAN, 0.0, 0.0); 1000];
        points.push(pt(100.0, 0.0, 0.0));
        let e = pillarize(&points, &g).unwrap_err().to_string();
        assert!(e.contains("1001 points, 1000 non-finite, 1 outside"), "{e}");
        // The pillarizer's own buffer is empty after the error, and it still works.
        let mut pz = Pillarizer::new(g).unwrap();
        let mut out = pillarize(&[pt(0.0, 0.0, 0.0)], &g).unwrap();
        assert!(pz.run_into(&points, &mut out).is_err());
        assert_eq!((out.num_points(), out.num_pillars, out.features.len()), (0, 0, 0));
        assert_eq!(out.stats.dropped_non_finite, 1000);
        assert_eq!(pz.run(&[pt(0.0, 0.0, 0.0)]).unwrap().num_points(), 1);
    }

    #[test]
    fn flat_index_is_row_times_cols_plus_col_with_row_along_y() {
        let g = GridSpec::MAP_SETTING;
        // x = 29.9 is the last column (399); y = -14.9 is the first row (0).
        let points = [pt(29.9, -14.9, 0.0), pt(-29.9, 14.9, 0.0), pt(0.01, 0.01, 0.0), pt(-29.9, -14.9, 0.0)];
        let p = pillarize(&points, &g).unwrap();
        let cols = g.cols() as i64;
        assert_eq!(cols, 400);
        for (point, &idx) in points.iter().zip(&p.cell_index) {
            let (r, c) = g.cell_of(point.x_m, point.y_m, point.z_m).unwrap();
            assert_eq!(idx, (r * g.cols() + c) as i64);
        }
        assert_eq!(p.cell_index, vec![399, 199 * cols, 100 * cols + 200, 0]);
        // The cell-centre offsets agree with GridSpec::cell_centre_m.
        let f = p.point_features(2).unwrap();
        let (cx, cy) = g.cell_centre_m(100, 200);
        assert!(close(f[12], 0.01 - cx) && close(f[13], 0.01 - cy) && close(f[14], 0.0));
    }

    #[test]
    fn vehicle_setting_grids_work() {
        for (g, cells) in
            [(GridSpec::VEHICLE_SETTING_1, (200, 400)), (GridSpec::VEHICLE_SETTING_2, (200, 200))]
        {
            assert_eq!((g.rows(), g.cols()), cells);
            let points: Vec<_> =
                (0..1000).map(|i| pt(-49.0 + 0.098 * i as f32, 24.0 - 0.048 * i as f32, 0.5)).collect();
            let p = pillarize(&points, &g).unwrap();
            assert_eq!(p.stats.kept, 1000);
            let distinct: std::collections::BTreeSet<_> = p.cell_index.iter().collect();
            assert_eq!(distinct.len(), p.num_pillars);
            assert!(p.cell_index.iter().all(|&c| c >= 0 && (c as usize) < g.cells()));
        }
        let too_big = GridSpec { resolution_m: 0.001, ..GridSpec::VEHICLE_SETTING_2 };
        assert!(Pillarizer::new(too_big).unwrap_err().to_string().contains("cells"));
        assert!(Pillarizer::new(GridSpec { resolution_m: 0.0, ..GridSpec::MAP_SETTING }).is_err());
    }

    /// A deterministic cloud with dense pillars, spread over the map-setting grid.
    fn cloud(n: usize, seed: u32) -> Vec<Point> {
        let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            s as f32 / u32::MAX as f32
        };
        (0..n)
            .map(|_| {
                // Clustered around a few spots so pillars hold many points.
                let spot = (next() * 8.0).floor();
                Point {
                    x_m: -28.0 + 7.0 * spot + 0.6 * next(),
                    y_m: -12.0 + 3.0 * spot + 0.6 * next(),
                    z_m: -2.0 + 4.0 * next(),
                    intensity: (next() * 255.0).floor(),
                    time_lag_s: if next() < 0.5 { 0.0 } else { 0.05 },
                }
            })
            .collect()
    }

    #[test]
    fn binning_matches_grid_cell_of_exactly() {
        // Points on and next to every cell edge of the map setting, plus a dense sweep.
        let g = GridSpec::MAP_SETTING;
        let mut points = Vec::new();
        for c in 0..=g.cols() {
            let edge = g.x_min_m + c as f32 * g.resolution_m;
            for x in
                [edge, f32::from_bits(edge.to_bits() + 1), f32::from_bits(edge.to_bits().wrapping_sub(1))]
            {
                points.push(pt(x, 0.07 * c as f32 - 14.0, 0.0));
            }
        }
        for r in 0..=g.rows() {
            let edge = g.y_min_m + r as f32 * g.resolution_m;
            for y in
                [edge, f32::from_bits(edge.to_bits() + 1), f32::from_bits(edge.to_bits().wrapping_sub(1))]
            {
                points.push(pt(0.3 * r as f32 - 29.0, y, -10.0));
            }
        }
        for (x, y) in [(g.x_max_m, 0.0), (0.0, g.y_max_m), (g.x_max_m, g.y_max_m), (g.x_min_m, g.y_min_m)] {
            for dx in [-1i32, 0, 1] {
                let x = f32::from_bits((x.to_bits() as i32 + dx) as u32);
                points.push(pt(x, y, 0.0));
                points.push(pt(y.min(29.0), x.clamp(-15.5, 15.5), 0.0));
            }
        }
        points.extend((0..20_000).map(|i| pt(-31.0 + 0.0031 * i as f32, 15.5 - 0.00155 * i as f32, 9.999)));
        let p = pillarize(&points, &g).unwrap();
        let mut kept = p.cell_index.iter().zip(0..);
        for q in &points {
            let Some((r, c)) = g.cell_of(q.x_m, q.y_m, q.z_m) else { continue };
            let (&idx, i) = kept.next().unwrap();
            assert_eq!(idx, (r * g.cols() + c) as i64, "{q:?}");
            let f = p.point_features(i).unwrap();
            let (cx, cy) = g.cell_centre_m(r, c);
            assert_eq!((f[0], f[12], f[13]), (q.x_m, q.x_m - cx, q.y_m - cy), "{q:?}");
        }
        assert!(kept.next().is_none());
        // (Stepping the bits of 0.0 down gives NaNs: those count as non-finite.)
        let outside = points
            .iter()
            .filter(|q| q.x_m.is_finite() && q.y_m.is_finite() && g.cell_of(q.x_m, q.y_m, q.z_m).is_none())
            .count();
        assert!(outside > 100);
        assert_eq!(p.stats.dropped_outside_grid, outside);
    }

    #[test]
    fn reuse_gives_the_same_results_as_a_fresh_run() {
        let g = GridSpec::MAP_SETTING;
        let a = cloud(5000, 1);
        let b = cloud(300, 2);
        let fresh_a = pillarize(&a, &g).unwrap();
        let fresh_b = pillarize(&b, &g).unwrap();
        assert_ne!(fresh_a, fresh_b);
        let mut pz = Pillarizer::new(g).unwrap();
        for _ in 0..3 {
            assert_eq!(pz.run(&a).unwrap(), &fresh_a);
            assert_eq!(pz.run(&b).unwrap(), &fresh_b);
        }
        let mut out = Pillars::default();
        pz.run_into(&b, &mut out).unwrap();
        pz.run_into(&a, &mut out).unwrap();
        assert_eq!(out, fresh_a);
    }

    /// The passes this CPU runs besides the portable ones.
    fn vector_passes() -> Vec<Passes> {
        let mut passes = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                passes.push(Passes::Avx2);
            }
            if avx512::available() {
                passes.push(Passes::Avx512);
            }
        }
        passes
    }

    /// Runs `points` through the portable passes and every vector one; all must agree bit for bit.
    fn assert_all_passes_agree(points: &[Point], g: GridSpec) -> Pillars {
        let mut baseline = Pillarizer::new(g).unwrap();
        baseline.passes = Passes::Portable;
        let expected = baseline.run(points).cloned();
        let bits = |p: &Pillars| p.features.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        for passes in vector_passes() {
            let mut vector = Pillarizer::new(g).unwrap();
            vector.passes = passes;
            // Twice: the second run starts from the state the first left.
            for _ in 0..2 {
                let got = vector.run(points).cloned();
                match (&got, &expected) {
                    (Ok(got), Ok(expected)) => {
                        assert_eq!(got.cell_index, expected.cell_index, "{passes:?}");
                        assert_eq!((got.num_pillars, got.stats), (expected.num_pillars, expected.stats));
                        assert_eq!(bits(got), bits(expected), "{passes:?}");
                    }
                    (Err(got), Err(expected)) => assert_eq!(got.to_string(), expected.to_string()),
                    _ => panic!("{passes:?}: {got:?} against {expected:?}"),
                }
            }
        }
        // f16 features, from every pass: `f16::from_f32` of the f32 features.
        let halves = |p: &Pillars| p.features.iter().map(|&v| f16::from_f32(v).to_bits()).collect::<Vec<_>>();
        let half_bits = |p: &Pillars| p.features_f16.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        for passes in [Passes::Portable].into_iter().chain(vector_passes()) {
            let mut f16_pillarizer = Pillarizer::new(g).unwrap().with_feature_precision(Precision::Fp16);
            f16_pillarizer.passes = passes;
            for _ in 0..2 {
                let got = f16_pillarizer.run(points).cloned();
                match (&got, &expected) {
                    (Ok(got), Ok(expected)) => {
                        assert!(got.features.is_empty(), "{passes:?}: f32 features next to f16 ones");
                        assert_eq!(got.cell_index, expected.cell_index, "{passes:?} f16");
                        assert_eq!((got.num_pillars, got.stats), (expected.num_pillars, expected.stats));
                        assert_eq!(half_bits(got), halves(expected), "{passes:?} f16");
                    }
                    (Err(got), Err(expected)) => assert_eq!(got.to_string(), expected.to_string()),
                    _ => panic!("{passes:?} f16: {got:?} against {expected:?}"),
                }
            }
        }
        expected.unwrap_or_default()
    }

    #[test]
    fn vector_and_portable_passes_are_bit_identical() {
        let g = GridSpec::MAP_SETTING;
        let mut points = cloud(20_003, 3);
        // Non-finite channels and points outside each bound, spread through the batches.
        for (i, p) in points.iter_mut().enumerate().step_by(97) {
            match i % 5 {
                0 => p.intensity = f32::NAN,
                1 => p.x_m = f32::INFINITY,
                2 => p.z_m = g.z_max_m,
                3 => p.y_m = g.y_min_m - 0.01,
                _ => p.time_lag_s = f32::NEG_INFINITY,
            }
        }
        let expected = assert_all_passes_agree(&points, g);
        assert!(expected.stats.dropped_non_finite > 0 && expected.stats.dropped_outside_grid > 0);
        // Every tail length, and clouds where nothing is kept.
        for n in 0..40 {
            assert_all_passes_agree(&points[..n], g);
        }
        assert_all_passes_agree(&[pt(f32::NAN, 0.0, 0.0); 17], g);
        // Cell edges, bounds and a dense sweep (the binning test's points), on a small grid too.
        let edges: Vec<Point> = (0..4000)
            .map(|i| {
                let x = g.x_min_m + (i % 401) as f32 * g.resolution_m;
                let y = g.y_min_m + (i % 201) as f32 * g.resolution_m;
                let nudge = |v: f32| f32::from_bits((v.to_bits() as i32 + (i % 3) - 1) as u32);
                pt(nudge(x), nudge(y), g.z_min_m + (i % 7) as f32)
            })
            .collect();
        let on_edges = assert_all_passes_agree(&edges, g);
        assert!(on_edges.stats.kept > 1000 && on_edges.stats.dropped_outside_grid > 0);
        assert_all_passes_agree(&cloud(5000, 4), small_grid());
    }

    /// Real clouds (nuScenes LIDAR_TOP, Velodyne PCD) through every pass, on the map setting and
    /// the vehicle setting grids.
    #[test]
    fn vector_and_portable_passes_agree_on_real_clouds() {
        use crate::points::{read_points, PointFormat};
        let data = crate::test_data::shared_dir().join("data");
        let files =
            [("nuscenes-sample", ".pcd.bin", PointFormat::NuScenesBin), ("pcd", ".pcd", PointFormat::Pcd)];
        let mut clouds = 0;
        for (dir, suffix, format) in files {
            let Ok(entries) = std::fs::read_dir(data.join(dir)) else { continue };
            let mut paths: Vec<_> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
            paths.sort();
            for path in paths.iter().filter(|p| p.to_string_lossy().ends_with(suffix)).take(2) {
                let cloud = read_points(path, format).unwrap();
                for grid in [GridSpec::MAP_SETTING, GridSpec::VEHICLE_SETTING_1] {
                    let p = assert_all_passes_agree(&cloud.points, grid);
                    assert!(p.stats.kept > 1000, "{}: {:?}", path.display(), p.stats);
                }
                clouds += 1;
            }
        }
        assert!(clouds >= 3, "the shared data holds real clouds, found {clouds} under {}", data.display());
    }

    #[test]
    fn features_match_an_f64_reference() {
        let g = GridSpec::MAP_SETTING;
        let points = cloud(20_000, 3);
        let p = pillarize(&points, &g).unwrap();
        // Reference: per-cell sums of absolute coordinates in f64.
        let mut sums = std::collections::HashMap::<i64, ([f64; 3], usize)>::new();
        for (i, &cell) in p.cell_index.iter().enumerate() {
            let f = p.point_features(i).unwrap();
            let e = sums.entry(cell).or_default();
            for (sum, &v) in e.0.iter_mut().zip(&f[..3]) {
                *sum += v as f64;
            }
            e.1 += 1;
        }
        assert_eq!(sums.len(), p.num_pillars);
        let max_count = sums.values().map(|v| v.1).max().unwrap();
        assert!(max_count > 100, "the test needs dense pillars, max {max_count}");
        let mut max_err = 0f64;
        for (i, &cell) in p.cell_index.iter().enumerate() {
            let f = p.point_features(i).unwrap();
            let (sum, n) = sums[&cell];
            assert_eq!(f[COL_COUNT], n as f32);
            for k in 0..3 {
                let centroid = sum[k] / n as f64;
                max_err = max_err.max((f[COL_CENTROID + k] as f64 - centroid).abs());
                max_err = max_err.max((f[COL_FROM_CENTROID + k] as f64 - (f[k] as f64 - centroid)).abs());
            }
        }
        assert!(max_err < 5e-6, "max error against f64: {max_err} m");
    }
}
