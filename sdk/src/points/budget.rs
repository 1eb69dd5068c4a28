//! The model's point budget ([`SweepSpec::max_points`](crate::model_meta::SweepSpec)): what is
//! kept of a frame that has more points than the model takes. Training (the export crate's
//! dataset) and serving ([`Engine::infer_points`](crate::engine::Engine::infer_points), the C
//! ABI) both call [`fit_to_budget`], so they keep the same points.
//!
//! # The rule
//! A frame within the budget is used as given. A frame over it:
//! 1. loses its points outside the grid first (they would not reach a pillar anyway, so they
//!    must not use the budget up);
//! 2. is ordered by time lag (current sweep first; stable, so a sweep keeps its order);
//! 3. keeps whole sweeps (runs of equal time lag) while they fit; the sweep that does not fit
//!    is thinned evenly over its storage order to what is left, and older ones are dropped.
//!
//! The released LiDAR2Map / HDMapNet code keeps the first 81,920 points of the concatenated
//! sweeps, before any crop. For nuScenes' 32-beam sweeps (about 35k points) that only drops
//! older sweeps, but a 64- or 128-beam sweep alone can be over the budget, and its first points
//! in storage order are a few azimuth sectors, not a sample: on the Argoverse 2 sweep in
//! `../shared/data` (99,229 points, stored in firing order) the reference rule loses 10,664 of
//! the 72,787 points inside the 60 x 30 m grid, 30-60 % of them in four of twelve 30-degree
//! sectors. Cropping first and thinning evenly keeps every direction.

use std::borrow::Cow;

use crate::grid::GridSpec;
use crate::points::Point;

/// What [`fit_to_budget`] removed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BudgetStats {
    /// Points outside the grid removed before the budget (only for a frame over the budget;
    /// within it, pillarization drops them).
    pub cropped: usize,
    /// Points inside the grid dropped or thinned out by the budget.
    pub trimmed: usize,
}

/// The points of `points_in_ego` the model gets, at most `max_points` (see the module doc).
/// Borrows when the frame is within the budget.
pub fn fit_to_budget<'a>(
    points_in_ego: &'a [Point],
    grid: &GridSpec,
    max_points: usize,
) -> (Cow<'a, [Point]>, BudgetStats) {
    if points_in_ego.len() <= max_points {
        return (Cow::Borrowed(points_in_ego), BudgetStats::default());
    }
    let inside = |p: &Point| grid.cell_of(p.x_m, p.y_m, p.z_m).is_some();
    let mut kept: Vec<Point> = points_in_ego.iter().filter(|p| inside(p)).copied().collect();
    let cropped = points_in_ego.len() - kept.len();
    if kept.len() <= max_points {
        return (Cow::Owned(kept), BudgetStats { cropped, trimmed: 0 });
    }
    // `!(b < a)` on purpose: a NaN lag does not break the order (it is dropped later).
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    let sorted = kept.windows(2).all(|w| !(w[1].time_lag_s < w[0].time_lag_s));
    if !sorted {
        // NaN lags sort last (pillarization drops them).
        kept.sort_by(|a, b| {
            a.time_lag_s
                .partial_cmp(&b.time_lag_s)
                .unwrap_or_else(|| a.time_lag_s.is_nan().cmp(&b.time_lag_s.is_nan()))
        });
    }
    // The sweep that crosses the budget: [start, end) with one time lag.
    let start = {
        let mut s = max_points;
        while s > 0 && same_lag(&kept[s - 1], &kept[max_points]) {
            s -= 1;
        }
        s
    };
    let end = kept[start..].iter().position(|p| !same_lag(p, &kept[start])).map_or(kept.len(), |n| start + n);
    let (n, keep) = (end - start, max_points - start);
    // Evenly spread: the i-th kept point of the sweep is its (i * n / keep)-th, which is never
    // before the i-th, so the compaction can run in place, front to back.
    for i in 0..keep {
        kept[start + i] = kept[start + i * n / keep];
    }
    let trimmed = kept.len() - max_points;
    kept.truncate(max_points);
    (Cow::Owned(kept), BudgetStats { cropped, trimmed })
}

/// Whether two points belong to the same sweep (equal time lags; NaN lags together).
fn same_lag(a: &Point, b: &Point) -> bool {
    a.time_lag_s == b.time_lag_s || (a.time_lag_s.is_nan() && b.time_lag_s.is_nan())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> GridSpec {
        GridSpec {
            x_min_m: -10.0,
            x_max_m: 10.0,
            y_min_m: -5.0,
            y_max_m: 5.0,
            z_min_m: -3.0,
            z_max_m: 3.0,
            resolution_m: 0.5,
        }
    }

    fn pt(x_m: f32, time_lag_s: f32) -> Point {
        Point { x_m, y_m: 0.0, z_m: 0.0, intensity: 0.5, time_lag_s }
    }

    fn xs(points: &[Point]) -> Vec<f32> {
        points.iter().map(|p| p.x_m).collect()
    }

    #[test]
    fn a_frame_within_the_budget_is_borrowed_as_given() {
        // Outside points included: within the budget, pillarization drops them.
        let points = [pt(1.0, 0.0), pt(50.0, 0.0), pt(2.0, 0.1)];
        let (kept, stats) = fit_to_budget(&points, &grid(), 3);
        assert!(matches!(kept, Cow::Borrowed(_)));
        assert_eq!((xs(&kept), stats), (xs(&points), BudgetStats::default()));
    }

    #[test]
    fn points_outside_the_grid_do_not_use_the_budget() {
        // 4 of 7 points are outside the grid (x, y or z out of range, a NaN): the 3 inside fit.
        let mut points = vec![pt(1.0, 0.0), pt(50.0, 0.0), pt(2.0, 0.0), pt(f32::NAN, 0.0), pt(3.0, 0.1)];
        points.push(Point { y_m: 7.0, ..pt(4.0, 0.0) });
        points.push(Point { z_m: 3.0, ..pt(5.0, 0.0) });
        let (kept, stats) = fit_to_budget(&points, &grid(), 3);
        assert_eq!(xs(&kept), vec![1.0, 2.0, 3.0]);
        assert_eq!(stats, BudgetStats { cropped: 4, trimmed: 0 });
    }

    #[test]
    fn the_sweep_that_crosses_the_budget_is_thinned_evenly_and_older_ones_dropped() {
        // Keyframe: 4 points; the sweep before: 8 points; the oldest: 3. Budget 8: the keyframe
        // whole, then 4 of the 8 spread over the sweep (every second one), none of the oldest.
        let mut points: Vec<Point> = (0..4).map(|i| pt(i as f32, 0.0)).collect();
        points.extend((0..8).map(|i| pt(-(i as f32) - 0.5, 0.05)));
        points.extend((0..3).map(|_| pt(9.0, 0.1)));
        let (kept, stats) = fit_to_budget(&points, &grid(), 8);
        assert_eq!(xs(&kept), vec![0.0, 1.0, 2.0, 3.0, -0.5, -2.5, -4.5, -6.5]);
        assert_eq!(stats, BudgetStats { cropped: 0, trimmed: 7 });
        // A keyframe alone over the budget is thinned over all of it, not cut at its end.
        let sweep: Vec<Point> = (0..10).map(|i| pt(i as f32 - 5.0, 0.0)).collect();
        let (kept, stats) = fit_to_budget(&sweep, &grid(), 4);
        // i * 10 / 4 = 0, 2, 5, 7.
        assert_eq!(xs(&kept), vec![-5.0, -3.0, 0.0, 2.0]);
        assert_eq!(stats.trimmed, 6);
        // A budget that ends exactly at a sweep's end keeps the sweeps before it whole.
        let (kept, _) = fit_to_budget(&points, &grid(), 12);
        assert_eq!(xs(&kept), xs(&points[..12]));
    }

    #[test]
    fn an_unsorted_frame_is_taken_current_sweep_first_keeping_each_sweeps_order() {
        let points = [pt(5.0, 0.1), pt(1.0, 0.0), pt(3.0, f32::NAN), pt(6.0, 0.1), pt(2.0, 0.0)];
        let (kept, stats) = fit_to_budget(&points, &grid(), 3);
        // Lags 0, 0, then the 0.1 sweep thinned to one point; the NaN lag sorts last.
        assert_eq!(xs(&kept), vec![1.0, 2.0, 5.0]);
        assert_eq!(stats, BudgetStats { cropped: 0, trimmed: 2 });
    }
}
