//! One frame through the engine: trim, pillarize, run, softmax and argmax, with timings.

use std::borrow::Cow;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use super::io::Features;
use super::Engine;
use crate::error::Result;
use crate::grid::GridSpec;
use crate::local_map::LocalMap;
use crate::model_meta::Precision;
use crate::pillars::{PillarStats, Pillarizer, Pillars};
use crate::points::intensity::scaled_for_model;
use crate::points::Point;

/// Time spent in each stage of [`Engine::infer_points`], and what happened to the points.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameTimings {
    /// Trimming to the model's point budget and pillarization.
    pub pillarize: Duration,
    /// The ONNX Runtime run: feeding the inputs (for FP16 models, the features converted to
    /// f16), `Session::run`, and reading the logits.
    pub run: Duration,
    /// Of [`FrameTimings::run`], the time inside ONNX Runtime's `Session::run` alone. The whole
    /// frame ([`FrameTimings::total`]) divided by it is the SDK's overhead on the same session
    /// and input.
    pub session_run: Duration,
    /// Softmax over classes and argmax ([`LocalMap::from_logits`]).
    pub softmax_argmax: Duration,
    /// Point and pillar counts.
    pub stats: FrameStats,
}

impl FrameTimings {
    /// The sum of the stages.
    pub fn total(&self) -> Duration {
        self.pillarize + self.run + self.softmax_argmax
    }
}

/// What happened to one frame's points.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameStats {
    /// Points given.
    pub points_given: usize,
    /// Points dropped because the frame had more than the model's `sweeps.max_points`
    /// (the oldest: current sweep first, as in training).
    pub points_trimmed: usize,
    /// Pillarization of the remaining points (kept, outside the grid, non-finite).
    pub pillarization: PillarStats,
    /// Non-empty pillars.
    pub pillars: usize,
}

/// Reusable pillarizers, one per concurrent caller, each with its own output buffers, so
/// a steady stream of frames allocates nothing for pillars.
#[derive(Debug, Default)]
pub(crate) struct PillarizerPool(Mutex<Vec<Pillarizer>>);

impl PillarizerPool {
    /// Pillarizes `points_in_ego` on `grid` with a pooled [`Pillarizer`] writing features as
    /// `precision` (the model's), and hands the pillars, in its buffers, to `use_pillars`.
    fn with_pillars<T>(
        &self,
        points_in_ego: &[Point],
        grid: &GridSpec,
        precision: Precision,
        use_pillars: impl FnOnce(&Pillars) -> T,
    ) -> Result<T> {
        let pooled = self.0.lock().ok().and_then(|mut v| v.pop());
        let mut pillarizer = match pooled {
            Some(p) => p,
            None => Pillarizer::new(*grid)?.with_feature_precision(precision),
        };
        let result = pillarizer.run(points_in_ego).map(use_pillars);
        if let Ok(mut v) = self.0.lock() {
            v.push(pillarizer);
        }
        result
    }
}

/// The first `max_points` points in "current sweep first" order: by time lag, stable, so
/// points of equal lag keep their order (NaN lags last). Borrows when nothing needs to move.
/// What [`Engine::infer_points`](super::Engine::infer_points) keeps of a cloud with more
/// points than the model's `max_points`.
pub fn trim_points(points_in_ego: &[Point], max_points: usize) -> Cow<'_, [Point]> {
    if points_in_ego.len() <= max_points {
        return Cow::Borrowed(points_in_ego);
    }
    // `!(b < a)` on purpose: a NaN lag does not break the order (it is dropped later).
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    let sorted = points_in_ego.windows(2).all(|w| !(w[1].time_lag_s < w[0].time_lag_s));
    if sorted {
        return Cow::Borrowed(&points_in_ego[..max_points]);
    }
    let mut v = points_in_ego.to_vec();
    // NaN lags sort last (they are dropped by pillarization anyway).
    v.sort_by(|a, b| {
        a.time_lag_s
            .partial_cmp(&b.time_lag_s)
            .unwrap_or_else(|| a.time_lag_s.is_nan().cmp(&b.time_lag_s.is_nan()))
    });
    v.truncate(max_points);
    Cow::Owned(v)
}

impl Engine {
    /// Runs the model on pillars (made on this model's grid) and returns the raw logits. The
    /// features may be f32 or, for an FP16 model, f16 ([`Pillars::features_f16`]). The
    /// pillars' intensity must already be on the model's scale
    /// ([`crate::points::intensity::scaled_for_model`]).
    ///
    /// # Shapes
    /// - returns `[classes, rows, cols]`.
    ///
    /// # Errors
    /// As [`Engine::run_model_inputs`]; [`crate::Error::InvalidArgument`] for f16 features
    /// and an FP32 model.
    pub fn run_logits(&self, pillars: &Pillars) -> Result<Vec<f32>> {
        self.run_features(Features::of(pillars), &pillars.cell_index)
    }

    /// Runs the model on pillars and returns the local map (softmax and argmax).
    /// The pillars are used as given: no trimming to `sweeps.max_points`.
    ///
    /// # Errors
    /// As [`Engine::run_model_inputs`].
    pub fn infer_pillars(&self, pillars: &Pillars) -> Result<LocalMap> {
        let logits = self.run_logits(pillars)?;
        LocalMap::from_logits(self.meta.grid, self.meta.classes.clone(), &logits)
    }

    /// The whole frame: trims to the model's `sweeps.max_points` (current sweep first, i.e.
    /// keeping the smallest time lags), scales the intensity (0..1, as the readers give it) by
    /// the model's [`crate::model_meta::IntensitySpec`], pillarizes on the model's grid,
    /// runs, and returns the local map with the time of each stage.
    ///
    /// # Errors
    /// As [`crate::pillars::pillarize`] and [`Engine::run_model_inputs`].
    pub fn infer_points(&self, points_in_ego: &[Point]) -> Result<(LocalMap, FrameTimings)> {
        let t0 = Instant::now();
        let max_points = self.meta.sweeps.max_points as usize;
        let kept =
            scaled_for_model(trim_points(points_in_ego, max_points), self.meta.intensity.feature_scale);
        let (run, stats, num_pillars, t1) =
            self.pillarizers.with_pillars(&kept, &self.meta.grid, self.meta.precision, |pillars| {
                let t1 = Instant::now();
                // Made here on the model's grid, as the model's precision: finite features,
                // indices inside the grid, so the input checks of `run_model_inputs` are skipped.
                let logits = self.run_checked_inputs(Features::of(pillars), &pillars.cell_index);
                (logits, pillars.stats, pillars.num_pillars, t1)
            })?;
        let (logits, session_run) = run?;
        let t2 = Instant::now();
        let map = LocalMap::from_logits_vec(self.meta.grid, self.meta.classes.clone(), logits)?;
        let t3 = Instant::now();
        let timings = FrameTimings {
            pillarize: t1 - t0,
            run: t2 - t1,
            session_run,
            softmax_argmax: t3 - t2,
            stats: FrameStats {
                points_given: points_in_ego.len(),
                points_trimmed: points_in_ego.len() - kept.len(),
                pillarization: stats,
                pillars: num_pillars,
            },
        };
        Ok((map, timings))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(time_lag_s: f32, x_m: f32) -> Point {
        Point { x_m, y_m: 0.0, z_m: 0.0, intensity: 0.0, time_lag_s }
    }

    #[test]
    fn trimming_keeps_the_current_sweep() {
        let sorted = [p(0.0, 1.0), p(0.0, 2.0), p(0.05, 3.0), p(0.1, 4.0)];
        assert!(matches!(trim_points(&sorted, 10), Cow::Borrowed(s) if s.len() == 4));
        assert!(matches!(trim_points(&sorted, 3), Cow::Borrowed(s) if s.len() == 3));
        let shuffled = [p(0.1, 4.0), p(0.0, 1.0), p(0.05, 3.0), p(0.0, 2.0)];
        let t = trim_points(&shuffled, 3);
        let xs: Vec<f32> = t.iter().map(|q| q.x_m).collect();
        assert_eq!(xs, [1.0, 2.0, 3.0]);
        let with_nan = [p(f32::NAN, 9.0), p(0.1, 4.0), p(0.0, 1.0)];
        let xs: Vec<f32> = trim_points(&with_nan, 2).iter().map(|q| q.x_m).collect();
        assert_eq!(xs, [1.0, 4.0]);
    }
}
