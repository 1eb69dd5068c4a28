//! The Bayesian log-odds update: per cell and class, `l = clamp(l + logit(p) - l_prior)`.
//!
//! Each class is an independent binary Bayes filter (as in OctoMap's occupancy update), fed
//! with the local map's softmax probability of that class. An observation equal to the prior
//! leaves the cell unchanged; the clamp bounds keep the map able to change its mind.

use half::slice::HalfFloatSliceExt;

use super::tile::{LogOdds, Tile};
use crate::fast_math::fast_ln;

/// Probabilities are clamped to `[PROBABILITY_EPS, 1 - PROBABILITY_EPS]` before the logit, so
/// 0, 1 and NaN give finite log-odds (NaN counts as 0).
pub const PROBABILITY_EPS: f32 = 1e-6;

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
    /// `prior_log_odds` repeated for a tile row, `[tile_cells, classes]`, so the update of a
    /// span is one elementwise pass.
    pub(crate) prior_row: Vec<f32>,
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
        let (Some(measured), Some(prior)) = (measured.get_mut(..values), self.prior_row.get(..values)) else {
            return;
        };
        // The measurement's evidence, logit(p) - logit(prior).
        for (m, &p) in measured.iter_mut().zip(prior) {
            *m = logit_with(*m, fma) - p;
        }
        if let Some(counts) = tile.counts.get_mut(start..start + len) {
            for c in counts {
                *c = c.saturating_add(1);
            }
        }
        let (min, max) = (self.min, self.max);
        let update = |l: &mut [f32]| {
            for (l, &m) in l.iter_mut().zip(measured.iter()) {
                let v = *l + m;
                let v = if v < min { min } else { v };
                *l = if v > max { max } else { v };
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
    use super::super::test_support::{local_map_from, softmax, Rng};
    use super::super::{GlobalMap, GlobalMapConfig, LocalMapView, Storage, WorldRect, UNOBSERVED_LABEL};
    use super::*;
    use crate::grid::GridSpec;
    use crate::pose::Pose;

    /// A 12 m x 6 m local map at 0.15 m (80 x 40 cells).
    const SMALL: GridSpec = GridSpec {
        x_min_m: -6.0,
        x_max_m: 6.0,
        y_min_m: -3.0,
        y_max_m: 3.0,
        z_min_m: -10.0,
        z_max_m: 10.0,
        resolution_m: 0.15,
    };

    #[test]
    fn repeated_noisy_observations_converge_to_the_known_map() {
        // The truth: 1.5 m blocks of the 4 classes.
        let truth =
            |x: f32, y: f32| ((x / 1.5).floor() as i32 + 2 * (y / 1.5).floor() as i32).rem_euclid(4) as u8;
        let (rows, cols) = (SMALL.rows(), SMALL.cols());
        let cells = rows * cols;
        let mut rng = Rng(7);
        // World cells coincide with local cells (translation a multiple of 0.15 m).
        let pose = Pose::from_xy_yaw(30.0, -4.5, 0.0);
        // OctoMap's clamp bounds keep a bounded memory, so the residual error depends on the
        // noise: moderate noise with the default bounds, heavy noise with wide bounds.
        for (storage, signal, noise, bounds) in [
            (Storage::F16, 1.5, 1.0, (-2.0, 3.5)),
            (Storage::F32, 1.5, 1.0, (-2.0, 3.5)),
            (Storage::F32, 1.0, 1.2, (-30.0, 30.0)),
        ] {
            let config = GlobalMapConfig {
                storage,
                log_odds_min: bounds.0,
                log_odds_max: bounds.1,
                ..GlobalMapConfig::map_setting()
            };
            let mut m = GlobalMap::new(config).unwrap();
            let mut single_frame_correct = 0usize;
            let mut accuracy_after = Vec::new();
            for obs in 1..=30 {
                let mut p = vec![0.0f32; 4 * cells];
                let mut cell_p = [0.0f32; 4];
                for r in 0..rows {
                    for c in 0..cols {
                        let (x, y) = SMALL.cell_centre_m(r, c);
                        let t = truth(x, y) as usize;
                        let logits: Vec<f64> = (0..4)
                            .map(|k| if k == t { signal } else { 0.0 } + noise * rng.normal())
                            .collect();
                        softmax(&logits, &mut cell_p);
                        let best = (0..4).max_by(|&a, &b| cell_p[a].total_cmp(&cell_p[b])).unwrap();
                        if obs == 1 && best == t {
                            single_frame_correct += 1;
                        }
                        for k in 0..4 {
                            p[k * cells + r * cols + c] = cell_p[k];
                        }
                    }
                }
                m.integrate(LocalMapView::new(&SMALL, 4, &p).unwrap(), &pose).unwrap();
                if [1, 3, 10, 30].contains(&obs) {
                    let mut correct = 0;
                    for r in 0..rows {
                        for c in 0..cols {
                            let (x, y) = SMALL.cell_centre_m(r, c);
                            let label = m.label_at(x as f64 + 30.0, y as f64 - 4.5).unwrap();
                            correct += (label == Some(truth(x, y))) as usize;
                        }
                    }
                    accuracy_after.push(correct as f64 / cells as f64);
                }
            }
            let single = single_frame_correct as f64 / cells as f64;
            println!(
                "{storage:?}, bounds {bounds:?}: accuracy after 1, 3, 10, 30 observations {accuracy_after:?}"
            );
            assert!(single < 0.75, "{storage:?}: the observations are not noisy enough: {single}");
            assert!((accuracy_after[0] - single).abs() < 0.02, "{storage:?}: {accuracy_after:?} vs {single}");
            let a = &accuracy_after;
            // With the clamp the accuracy levels off (and fluctuates a little) near 99 %;
            // without it, it keeps rising.
            let wide = bounds.1 > 10.0;
            assert!(
                a[1] > a[0]
                    && a[2] > a[1]
                    && if wide { a[3] > a[2] && a[3] > 0.995 } else { a[2].min(a[3]) > 0.98 },
                "{storage:?}: accuracy after 1, 3, 10, 30 observations: {accuracy_after:?}"
            );
        }
    }

    #[test]
    fn clamping_bounds_hold_and_the_map_can_change_its_mind() {
        for (storage, min, max) in
            [(Storage::F32, -2.0, 3.5), (Storage::F16, -2.0, 3.5), (Storage::F32, -1.5, 1.0)]
        {
            let config = GlobalMapConfig {
                storage,
                log_odds_min: min,
                log_odds_max: max,
                ..GlobalMapConfig::map_setting()
            };
            let mut m = GlobalMap::new(config).unwrap();
            let pose = Pose::from_xy_yaw(0.0, 0.0, 0.3);
            // Extreme and invalid observations: 0, 1, NaN, and 0.5 (above the 0.25 prior).
            let extreme = local_map_from(&SMALL, 4, |c, _, _| [0.0, 1.0, f32::NAN, 0.5][c]);
            for _ in 0..20 {
                m.integrate(LocalMapView::new(&SMALL, 4, &extreme).unwrap(), &pose).unwrap();
                let cell = m.cell_at(0.0, 0.0).unwrap();
                assert!(cell.log_odds.iter().all(|l| (min..=max).contains(l)), "{:?}", cell.log_odds);
            }
            let cell = m.cell_at(0.0, 0.0).unwrap();
            assert_eq!(cell.log_odds, vec![min, max, min, max], "{storage:?}");
            assert_eq!(cell.observations, 20);
            // Bounded confidence: a few contrary observations turn the label.
            let contrary = local_map_from(&SMALL, 4, |c, _, _| [0.97, 0.01, 0.01, 0.01][c]);
            let mut turned_after = None;
            for k in 1..=5 {
                m.integrate(LocalMapView::new(&SMALL, 4, &contrary).unwrap(), &pose).unwrap();
                if turned_after.is_none() && m.label_at(0.0, 0.0).unwrap() == Some(0) {
                    turned_after = Some(k);
                }
            }
            assert!(turned_after.is_some_and(|k| k <= 3), "{storage:?}: label turned after {turned_after:?}");
        }
    }

    #[test]
    fn unobserved_cells_keep_their_prior_and_only_observed_cells_change() {
        let config = GlobalMapConfig::map_setting();
        let prior = config.prior_probabilities.clone();
        let prior_log_odds = config.prior_log_odds();
        let mut m = GlobalMap::new(config).unwrap();
        let a = local_map_from(&SMALL, 4, |c, x, _| if (x > 0.0) == (c == 1) { 0.6 } else { 0.4 / 3.0 });
        m.integrate(LocalMapView::new(&SMALL, 4, &a).unwrap(), &Pose::from_xy_yaw(10.0, 10.0, 0.0)).unwrap();
        // Outside the footprint but inside a touched tile, and in a tile never touched.
        for (x, y) in [(10.0, 14.0), (17.0, 10.0), (-500.0, 800.0)] {
            let cell = m.cell_at(x, y).unwrap();
            assert_eq!(cell.observations, 0);
            assert_eq!(cell.probabilities, prior, "({x}, {y})");
            assert_eq!(cell.log_odds, prior_log_odds, "({x}, {y})");
            assert_eq!(m.label_at(x, y).unwrap(), None);
        }
        assert_eq!(m.cell_at(13.0, 10.0).unwrap().label(), Some(1));
        let rect = WorldRect { x_min_m: 0.0, y_min_m: 0.0, x_max_m: 30.0, y_max_m: 20.0 };
        let before = m.rasterize(&rect).unwrap();
        // A second, shifted and turned local map changes only the cells it covers.
        let b = local_map_from(&SMALL, 4, |c, _, _| [0.1, 0.1, 0.7, 0.1][c]);
        let pose_b = Pose::from_xy_yaw(16.0, 11.0, 0.6);
        m.integrate(LocalMapView::new(&SMALL, 4, &b).unwrap(), &pose_b).unwrap();
        let after = m.rasterize(&rect).unwrap();
        let bev = pose_b.to_bev();
        let (mut changed, mut unchanged) = (0, 0);
        for row in 0..before.rows {
            for col in 0..before.cols {
                let (x, y) = (
                    before.x_min_m + (col as f64 + 0.5) * before.resolution_m,
                    before.y_min_m + (row as f64 + 0.5) * before.resolution_m,
                );
                let (u, v) = bev.world_to_ego(x, y);
                let inside = (-6.0..6.0).contains(&u) && (-3.0..3.0).contains(&v);
                let i = row * before.cols + col;
                let same = (0..4).all(|k| {
                    let j = k * before.rows * before.cols + i;
                    before.probabilities[j] == after.probabilities[j]
                }) && before.observations[i] == after.observations[i];
                // Cells within 1e-4 m of the footprint edge may go either way.
                let near_edge = (u.abs() - 6.0).abs() < 1e-4 || (v.abs() - 3.0).abs() < 1e-4;
                if !near_edge {
                    assert_eq!(same, !inside, "cell at ({x}, {y}), ego ({u}, {v})");
                }
                if inside {
                    changed += 1;
                } else {
                    unchanged += 1;
                }
            }
        }
        assert!(changed > 3000 && unchanged > 20000, "{changed} changed, {unchanged} unchanged");
        assert_eq!(after.labels[0], UNOBSERVED_LABEL);
    }

    #[test]
    fn fast_logit_matches_f64() {
        let mut worst = 0.0f64;
        for i in 0..=200_000 {
            let p = i as f32 / 200_000.0;
            let pc = p.clamp(PROBABILITY_EPS, 1.0 - PROBABILITY_EPS) as f64;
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
