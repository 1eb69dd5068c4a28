//! One frame through the engine: point budget, pillarize, run, softmax and argmax, with timings.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use super::io::Features;
use super::Engine;
use crate::error::Result;
use crate::grid::GridSpec;
use crate::local_map::LocalMap;
use crate::model_meta::Precision;
use crate::pillars::{PillarStats, Pillarizer, Pillars};
use crate::points::budget::fit_to_budget;
use crate::points::intensity::{for_model_levelled, Levelling};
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
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameStats {
    /// Points given.
    pub points_given: usize,
    /// Points outside the grid removed before the point budget (only for a frame over the
    /// model's `sweeps.max_points`; otherwise pillarization counts them).
    pub points_cropped: usize,
    /// Points inside the grid dropped by the point budget (older sweeps first, the sweep that
    /// crosses it thinned evenly; see [`crate::points::budget`]).
    pub points_trimmed: usize,
    /// Pillarization of the remaining points (kept, outside the grid, non-finite).
    pub pillarization: PillarStats,
    /// Non-empty pillars.
    pub pillars: usize,
    /// How the frame's intensities were brought to the model's ground level (`None`: the model
    /// has none, or the frame too few ground returns; see [`crate::points::intensity`]).
    pub levelling: Option<Levelling>,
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

impl Engine {
    /// Runs the model on pillars (made on this model's grid) and returns the raw logits. The
    /// features may be f32 or, for an FP16 model, f16 ([`Pillars::features_f16`]). The
    /// pillars' intensity must already be on the model's scale
    /// ([`crate::points::intensity::for_model`]).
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

    /// The whole frame: fits the points to the model's `sweeps.max_points`
    /// ([`crate::points::budget::fit_to_budget`]: points outside the grid first, then older
    /// sweeps, the sweep that crosses the budget thinned evenly), turns the intensity (0..1, as the readers give it) into
    /// the model's feature ([`crate::model_meta::IntensitySpec`]: its scale, and its ground level), pillarizes on the model's grid,
    /// runs, and returns the local map with the time of each stage.
    ///
    /// # Errors
    /// As [`crate::pillars::pillarize`] and [`Engine::run_model_inputs`].
    pub fn infer_points(&self, points_in_ego: &[Point]) -> Result<(LocalMap, FrameTimings)> {
        let t0 = Instant::now();
        let max_points = self.meta.sweeps.max_points as usize;
        let (kept, budget) = fit_to_budget(points_in_ego, &self.meta.grid, max_points);
        let (kept, levelling) = for_model_levelled(kept, &self.meta.intensity);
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
                points_cropped: budget.cropped,
                points_trimmed: budget.trimmed,
                pillarization: stats,
                pillars: num_pillars,
                levelling,
            },
        };
        Ok((map, timings))
    }
}
