//! Phase 2: a bare `Session::run` on a fresh plain session of the model, after the engine is
//! gone: no checks, no conversion, no output copy, alone on the machine.

use std::time::{Duration, Instant};

use lidar2map::engine::runtime;
use lidar2map::model_meta::{Precision, INPUT_POINT_CELL_INDEX, INPUT_POINT_FEATURES, POINT_FEATURES};
use lidar2map::pillars::{Pillarizer, Pillars};
use lidar2map::{Error, Result};
use ort::session::Session;
use ort::value::TensorRef;

use super::sdk_phase::SdkRun;
use super::{median, progress, BenchArgs};

/// What the bare phase measured.
#[derive(Clone, Copy, Debug)]
pub struct BareRun {
    /// Median `Session::run` over the timed frames, seconds.
    pub session_run_s: f64,
}

/// Times `args.frames` bare runs (after `args.warmup`) of the SDK phase's model on its cloud.
pub fn run(args: &BenchArgs, sdk: &SdkRun, label: Option<&str>) -> Result<BareRun> {
    let pillars = pillarize_like_engine(sdk)?;
    let mut session = bare_session(sdk, args.no_spin)?;
    let total = args.warmup + args.frames;
    let bar = progress::frames(total, "bare", label, args.json);
    let mut samples = Vec::with_capacity(args.frames);
    for i in 0..total {
        bar.set_message(if i < args.warmup { "warm-up" } else { "timed" });
        let elapsed = bare_run(&mut session, sdk.meta.precision, &pillars)?;
        if i >= args.warmup {
            samples.push(elapsed.as_secs_f64());
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(BareRun { session_run_s: median(samples) })
}

/// The SDK phase's cloud pillarized as the engine does for this model (f16 features for an
/// FP16 model); an error if the counts differ from what the engine reported.
pub fn pillarize_like_engine(sdk: &SdkRun) -> Result<Pillars> {
    let mut pillarizer = Pillarizer::new(sdk.meta.grid)?.with_feature_precision(sdk.meta.precision);
    let pillars = pillarizer.run(&sdk.cloud)?.clone();
    if pillars.num_points() != sdk.points_fed || pillars.num_pillars != sdk.pillars {
        return Err(Error::Internal(format!(
            "bench: the cloud kept for the bare run gives {} points in {} pillars, the engine fed {} in {}",
            pillars.num_points(),
            pillars.num_pillars,
            sdk.points_fed,
            sdk.pillars
        )));
    }
    Ok(pillars)
}

/// A plain ONNX Runtime session of the model, configured like the engine's (one inter-op
/// thread, the same intra-op threads, spinning and provider).
fn bare_session(sdk: &SdkRun, no_spin: bool) -> Result<Session> {
    let env = runtime::environment(None)?;
    let setup = |e: String| Error::Internal(format!("configuring the bare ONNX Runtime session: {e}"));
    let mut builder = Session::builder(&env).map_err(|e| setup(e.to_string()))?;
    builder = builder.with_inter_threads(1).map_err(|e| setup(e.to_string()))?;
    if let Some(t) = sdk.threads {
        builder = builder.with_intra_threads(t).map_err(|e| setup(e.to_string()))?;
    }
    if no_spin {
        builder = builder.with_intra_op_spinning(false).map_err(|e| setup(e.to_string()))?;
    }
    lidar2map::engine::provider::register(&mut builder, sdk.provider)?;
    builder.commit_from_file(&sdk.model).map_err(|e| Error::Model {
        path: sdk.model.clone(),
        what: format!("ONNX Runtime cannot load it for the bare session: {e}"),
    })
}

/// Times one bare `Session::run` on `pillars` (the input tensors are views made before the
/// clock starts).
fn bare_run(session: &mut Session, precision: Precision, pillars: &Pillars) -> Result<Duration> {
    let n = pillars.num_points();
    let width = POINT_FEATURES.len();
    let err = |e: ort::Error| Error::Inference(format!("bare session run: {e}"));
    let index = TensorRef::from_array_view(([n, 1usize], pillars.cell_index.as_slice())).map_err(err)?;
    let features = match precision.io() {
        Precision::Fp16 => TensorRef::from_array_view(([n, width], pillars.features_f16.as_slice()))
            .map(|t| t.into_dyn())
            .map_err(err)?,
        Precision::Fp32 | Precision::Int8 => {
            TensorRef::from_array_view(([n, width], pillars.features.as_slice()))
                .map(|t| t.into_dyn())
                .map_err(err)?
        }
    };
    let t = Instant::now();
    let out = session.run(ort::inputs![INPUT_POINT_FEATURES => features, INPUT_POINT_CELL_INDEX => index]);
    let elapsed = t.elapsed();
    out.map_err(err)?;
    Ok(elapsed)
}
