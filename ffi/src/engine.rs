//! The engine: options, creation from a model file, metadata, inference on borrowed points.

use std::ffi::{c_char, CString};
use std::path::PathBuf;

use lidar2map::engine::{Engine, Provider};
use lidar2map::model_meta::Precision;
use lidar2map::sweeps::{accumulate_sweeps, Sweep};
use lidar2map::GridSpec;

use crate::args;
use crate::error::{l2m_status_t, FfiError, FfiResult};
use crate::local_map::l2m_local_map_t;
use crate::panic::{guard, guard_free};
use crate::points::{l2m_point_buffer_t, read_points};
use crate::pose::{l2m_pose_t, read_pose_matrix};

/// An execution provider: one of the `L2M_PROVIDER_*` values.
#[allow(non_camel_case_types)]
pub type l2m_provider_t = u32;
/// ONNX Runtime's CPU provider (always available).
pub const L2M_PROVIDER_CPU: l2m_provider_t = 0;
/// NVIDIA CUDA (needs a build with the sdk feature `cuda` and a GPU build of ONNX Runtime).
pub const L2M_PROVIDER_CUDA: l2m_provider_t = 1;
/// NVIDIA TensorRT (needs the sdk feature `tensorrt` and a GPU build of ONNX Runtime).
pub const L2M_PROVIDER_TENSORRT: l2m_provider_t = 2;

/// A model precision: one of the `L2M_PRECISION_*` values.
#[allow(non_camel_case_types)]
pub type l2m_precision_t = u32;
/// As an option: accept the model's precision, whatever it is.
pub const L2M_PRECISION_ANY: l2m_precision_t = 0;
/// 32-bit float tensors.
pub const L2M_PRECISION_FP32: l2m_precision_t = 1;
/// 16-bit float tensors (the engine converts to and from `float` at the boundary).
pub const L2M_PRECISION_FP16: l2m_precision_t = 2;
/// int8 weights and uint8 activations inside a QDQ graph (`float` inputs and outputs).
pub const L2M_PRECISION_INT8: l2m_precision_t = 3;

/// Options of [`l2m_engine_create`]. Start from [`l2m_engine_options_default`] and change
/// fields; zero means "the default" for the numeric fields.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct l2m_engine_options_t {
    /// Intra-op threads of each session; 0: ONNX Runtime's choice (one session) or the cores
    /// divided among the sessions (several).
    pub threads: u32,
    /// Sessions, i.e. inferences that can run at once on this engine; 0 means 1.
    pub sessions: u32,
    /// The execution provider (`L2M_PROVIDER_*`, default CPU).
    pub provider: l2m_provider_t,
    /// Non-zero: a provider that cannot be registered falls back to the CPU instead of failing.
    pub provider_fallback: u32,
    /// The precision the model must have (`L2M_PRECISION_*`); `L2M_PRECISION_ANY` accepts
    /// either. A model of another precision fails with `L2M_ERR_MODEL_MISMATCH`.
    pub precision: l2m_precision_t,
    /// The ONNX Runtime library file (e.g. `.../libonnxruntime.so.1.31.1`), or NULL to use
    /// `ORT_DYLIB_PATH` or search beside the executable. A process loads one library: once
    /// loaded, naming another file is `L2M_ERR_RUNTIME_LIBRARY`. Read during the call only.
    pub runtime_library: *const c_char,
}

/// The default options: ONNX Runtime's threads, 1 session, CPU, no fallback, any precision,
/// the library from `ORT_DYLIB_PATH` or beside the executable.
#[no_mangle]
pub extern "C" fn l2m_engine_options_default() -> l2m_engine_options_t {
    l2m_engine_options_t {
        threads: 0,
        sessions: 0,
        provider: L2M_PROVIDER_CPU,
        provider_fallback: 0,
        precision: L2M_PRECISION_ANY,
        runtime_library: std::ptr::null(),
    }
}

/// A BEV grid in the ego frame (x forward, y left, z up; metres). Row `r` covers
/// `y_min_m + r * resolution_m`, column `c` covers `x_min_m + c * resolution_m`; the flat
/// cell index is `r * cols + c` (row 0 is the rightmost strip, column 0 the rearmost).
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct l2m_grid_t {
    /// Lower bound of x, metres, inclusive (the origin's x).
    pub x_min_m: f32,
    /// Upper bound of x, metres, exclusive.
    pub x_max_m: f32,
    /// Lower bound of y, metres, inclusive (the origin's y).
    pub y_min_m: f32,
    /// Upper bound of y, metres, exclusive.
    pub y_max_m: f32,
    /// Lower bound of z, metres, inclusive.
    pub z_min_m: f32,
    /// Upper bound of z, metres, exclusive.
    pub z_max_m: f32,
    /// Cell edge length, metres.
    pub resolution_m: f32,
    /// Cells along y.
    pub rows: usize,
    /// Cells along x.
    pub cols: usize,
}

impl From<&GridSpec> for l2m_grid_t {
    fn from(g: &GridSpec) -> Self {
        l2m_grid_t {
            x_min_m: g.x_min_m,
            x_max_m: g.x_max_m,
            y_min_m: g.y_min_m,
            y_max_m: g.y_max_m,
            z_min_m: g.z_min_m,
            z_max_m: g.z_max_m,
            resolution_m: g.resolution_m,
            rows: g.rows(),
            cols: g.cols(),
        }
    }
}

/// What an engine's model expects and where it runs (see [`l2m_engine_info`]).
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct l2m_engine_info_t {
    /// The output grid (ego frame).
    pub grid: l2m_grid_t,
    /// Number of classes (class 0 is background).
    pub classes: usize,
    /// Sweeps the model was trained with (the keyframe plus earlier ones).
    pub sweeps: u32,
    /// The point budget: at most this many points inside the grid per frame (current sweep
    /// first; the sweep that crosses it thinned evenly).
    pub max_points: u32,
    /// Points nearer than this to the sensor were skipped in training, metres.
    pub min_distance_m: f32,
    /// `L2M_PRECISION_FP32`, `L2M_PRECISION_FP16` or `L2M_PRECISION_INT8`.
    pub precision: l2m_precision_t,
    /// The provider in use (`L2M_PROVIDER_CPU` after a fallback).
    pub provider: l2m_provider_t,
    /// Sessions (inferences that can run at once).
    pub sessions: usize,
}

/// A loaded model, ready for inference. Created by [`l2m_engine_create`], freed by
/// [`l2m_engine_free`]. Thread-safe: any number of threads may call `l2m_engine_*` functions
/// on one engine at once (up to `sessions` inferences run in parallel, others wait).
#[allow(non_camel_case_types)]
#[derive(Debug)]
pub struct l2m_engine_t {
    engine: Engine,
    class_names: Vec<CString>,
}

const PROVIDERS: [(l2m_provider_t, Provider); 3] = [
    (L2M_PROVIDER_CPU, Provider::Cpu),
    (L2M_PROVIDER_CUDA, Provider::Cuda),
    (L2M_PROVIDER_TENSORRT, Provider::TensorRt),
];

fn provider_code(p: Provider) -> l2m_provider_t {
    PROVIDERS.iter().find(|(_, q)| *q == p).map_or(L2M_PROVIDER_CPU, |(c, _)| *c)
}

fn precision_code(p: Precision) -> l2m_precision_t {
    match p {
        Precision::Fp32 => L2M_PRECISION_FP32,
        Precision::Fp16 => L2M_PRECISION_FP16,
        Precision::Int8 => L2M_PRECISION_INT8,
    }
}

/// Loads the model at `model_path` (a NUL-terminated path) with `options` (NULL for the
/// defaults) and stores a new engine in `*out_engine`, which the caller frees with
/// [`l2m_engine_free`].
///
/// Errors: `L2M_ERR_NULL_POINTER`, `L2M_ERR_INVALID_ARGUMENT` (an unknown provider or
/// precision value), `L2M_ERR_RUNTIME_LIBRARY`, `L2M_ERR_IO` (the file cannot be read),
/// `L2M_ERR_MODEL` (not an ONNX model), `L2M_ERR_MODEL_MISMATCH` (metadata, graph or
/// precision differ from what the SDK expects), `L2M_ERR_PROVIDER`. `*out_engine` is written on
/// success only.
///
/// # Safety
/// `model_path` and a non-NULL `options->runtime_library` must be NUL-terminated strings;
/// `options` must be NULL or point to an `l2m_engine_options_t`; `out_engine` must point to
/// writable storage for a pointer.
#[no_mangle]
pub unsafe extern "C" fn l2m_engine_create(
    model_path: *const c_char,
    options: *const l2m_engine_options_t,
    out_engine: *mut *mut l2m_engine_t,
) -> l2m_status_t {
    const F: &str = "l2m_engine_create";
    guard(F, || {
        // SAFETY: per this function's contract.
        let path = unsafe { args::path(model_path, F, "model_path") }?;
        let out = args::out(out_engine, F, "out_engine")?;
        // SAFETY: NULL or a valid options struct.
        let options = match unsafe { options.as_ref() } {
            Some(o) => *o,
            None => l2m_engine_options_default(),
        };
        let engine = create_impl(path, &options)?;
        // SAFETY: `out` is non-NULL and writable per the contract.
        unsafe { out.write(Box::into_raw(Box::new(engine))) };
        Ok(())
    })
}

fn create_impl(path: PathBuf, options: &l2m_engine_options_t) -> FfiResult<l2m_engine_t> {
    const F: &str = "l2m_engine_create";
    let provider =
        PROVIDERS.iter().find(|(c, _)| *c == options.provider).map(|(_, p)| *p).ok_or_else(|| {
            FfiError::invalid(
                F,
                format!(
                    "options->provider: expected 0 (cpu), 1 (cuda) or 2 (tensorrt), found {}",
                    options.provider
                ),
            )
        })?;
    let required = match options.precision {
        L2M_PRECISION_ANY => None,
        L2M_PRECISION_FP32 => Some(Precision::Fp32),
        L2M_PRECISION_FP16 => Some(Precision::Fp16),
        L2M_PRECISION_INT8 => Some(Precision::Int8),
        other => {
            return Err(FfiError::invalid(
                F,
                format!(
                    "options->precision: expected 0 (any), 1 (fp32), 2 (fp16) or 3 (int8), found {other}"
                ),
            ))
        }
    };
    let mut builder = Engine::builder(&path)
        .with_provider(provider)
        .with_provider_fallback(options.provider_fallback != 0)
        .with_sessions(options.sessions.max(1) as usize);
    if options.threads > 0 {
        builder = builder.with_threads(options.threads as usize);
    }
    if !options.runtime_library.is_null() {
        // SAFETY: a non-NULL runtime_library is NUL-terminated per l2m_engine_create's contract.
        builder = builder.with_runtime_library(unsafe {
            args::path(options.runtime_library, F, "options->runtime_library")
        }?);
    }
    let engine = builder.commit()?;
    let found = engine.meta().precision;
    if let Some(required) = required.filter(|r| *r != found) {
        return Err(lidar2map::Error::ModelMismatch {
            path,
            field: "precision (as required by options->precision)".into(),
            expected: required.as_str().into(),
            found: found.as_str().into(),
        }
        .into());
    }
    let class_names = args::c_strings(&engine.meta().classes);
    Ok(l2m_engine_t { engine, class_names })
}

/// Frees an engine. NULL is a no-op. No other call may be using the engine; local maps it
/// produced stay valid (they do not borrow from it). Using the engine afterwards is undefined
/// behaviour.
///
/// # Safety
/// `engine` must be NULL or a pointer from [`l2m_engine_create`] not yet freed.
#[no_mangle]
pub unsafe extern "C" fn l2m_engine_free(engine: *mut l2m_engine_t) {
    if engine.is_null() {
        return;
    }
    guard_free("l2m_engine_free", || {
        // SAFETY: a live pointer from Box::into_raw per the contract.
        drop(unsafe { Box::from_raw(engine) })
    });
}

/// Writes the engine's model description to `*out_info`.
///
/// # Safety
/// `engine` must be a live engine; `out_info` must point to writable storage.
#[no_mangle]
pub unsafe extern "C" fn l2m_engine_info(
    engine: *const l2m_engine_t,
    out_info: *mut l2m_engine_info_t,
) -> l2m_status_t {
    const F: &str = "l2m_engine_info";
    guard(F, || {
        // SAFETY: per the contract.
        let e = unsafe { args::borrow(engine, F, "engine") }?;
        let out = args::out(out_info, F, "out_info")?;
        let meta = e.engine.meta();
        let info = l2m_engine_info_t {
            grid: (&meta.grid).into(),
            classes: meta.classes.len(),
            sweeps: meta.sweeps.sweeps,
            max_points: meta.sweeps.max_points,
            min_distance_m: meta.sweeps.min_distance_m,
            precision: precision_code(meta.precision),
            provider: provider_code(e.engine.provider()),
            sessions: e.engine.sessions(),
        };
        // SAFETY: non-NULL, writable per the contract.
        unsafe { out.write(info) };
        Ok(())
    })
}

/// Stores in `*out_name` the name of class `class_index` (0 is background) as a NUL-terminated
/// string owned by the engine, valid until [`l2m_engine_free`].
///
/// # Safety
/// `engine` must be a live engine; `out_name` must point to writable storage for a pointer.
#[no_mangle]
pub unsafe extern "C" fn l2m_engine_class_name(
    engine: *const l2m_engine_t,
    class_index: usize,
    out_name: *mut *const c_char,
) -> l2m_status_t {
    const F: &str = "l2m_engine_class_name";
    guard(F, || {
        // SAFETY: per the contract.
        let e = unsafe { args::borrow(engine, F, "engine") }?;
        let out = args::out(out_name, F, "out_name")?;
        let name = e.class_names.get(class_index).ok_or_else(|| {
            FfiError::invalid(
                F,
                format!("class_index {class_index}: the model has {} classes", e.class_names.len()),
            )
        })?;
        // SAFETY: non-NULL, writable per the contract.
        unsafe { out.write(name.as_ptr()) };
        Ok(())
    })
}

/// Runs one frame: reads the caller's points (moved into the ego frame by `ego_from_sensor`, a
/// row-major 4 x 4 rigid transform of 16 doubles, or NULL when the points are in the ego frame
/// already), fits them to the model's `max_points` (points outside the grid do not count; the
/// smallest time lags first, the sweep that crosses the budget thinned evenly), pillarizes them on
/// the model's grid, runs the model and stores the new local map (class probabilities and
/// labels) in `*out_map`, which the caller frees with `l2m_local_map_free`.
///
/// Points outside the grid or not finite are dropped by pillarization. The buffer is only read
/// during the call. Thread-safe: several threads may run inference on one engine at once.
///
/// Errors: `L2M_ERR_NULL_POINTER` (engine, points, points->data, out_map),
/// `L2M_ERR_INVALID_ARGUMENT` (0 points, a zero stride, a field beyond the stride, a
/// non-rigid matrix), `L2M_ERR_INFERENCE`. `*out_map` is written on success only.
///
/// # Safety
/// `engine` must be a live engine; `points` must describe readable memory (see
/// `l2m_point_buffer_t`); `ego_from_sensor` must be NULL or point to 16 doubles; `out_map` must
/// point to writable storage for a pointer.
#[no_mangle]
pub unsafe extern "C" fn l2m_engine_infer(
    engine: *const l2m_engine_t,
    points: *const l2m_point_buffer_t,
    ego_from_sensor: *const f64,
    out_map: *mut *mut l2m_local_map_t,
) -> l2m_status_t {
    const F: &str = "l2m_engine_infer";
    guard(F, || {
        // SAFETY: per the contract.
        let e = unsafe { args::borrow(engine, F, "engine") }?;
        // SAFETY: per the contract.
        let buffer = unsafe { args::borrow(points, F, "points") }?;
        let out = args::out(out_map, F, "out_map")?;
        let pose = if ego_from_sensor.is_null() {
            None
        } else {
            // SAFETY: 16 doubles per the contract.
            Some(unsafe { read_pose_matrix(ego_from_sensor, F, "ego_from_sensor") }?)
        };
        // SAFETY: the buffer describes readable memory per the contract.
        let points_in_ego = unsafe { read_points(buffer, pose.as_ref(), F) }?;
        let (map, _timings) = e.engine.infer_points(&points_in_ego)?;
        // SAFETY: non-NULL, writable per the contract.
        unsafe { out.write(Box::into_raw(Box::new(l2m_local_map_t::new(map)))) };
        Ok(())
    })
}

/// One LiDAR sweep for [`l2m_engine_infer_sweeps`]: its points in the sensor frame, the
/// sensor's extrinsic, the ego pose at the sweep's time, and that time.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct l2m_sweep_t {
    /// The points in the sensor frame (their time lag field, if any, is ignored).
    pub points: l2m_point_buffer_t,
    /// `ego_from_sensor`, row-major 4 x 4 (nuScenes `lidar2ego` / `calibrated_sensor`).
    pub ego_from_sensor: [f64; 16],
    /// `world_from_ego` at this sweep's time (nuScenes `ego_pose`).
    pub world_from_ego: l2m_pose_t,
    /// The sweep's timestamp, seconds.
    pub timestamp_s: f64,
}

/// Runs one frame made of several sweeps, as the model was trained: `sweeps[0]` is the
/// keyframe, then earlier sweeps newest to oldest (at most the model's `sweeps` are used).
/// Each sweep's points are cleared of near-sensor returns (the model's `min_distance_m`), moved
/// into the keyframe's ego frame through the poses, and given their time lag; then as
/// [`l2m_engine_infer`]. Stores the new local map in `*out_map`.
///
/// Errors: `L2M_ERR_NULL_POINTER`, `L2M_ERR_INVALID_ARGUMENT` (no sweep, a bad buffer naming
/// the sweep, a non-rigid matrix, a bad quaternion or timestamp, sweeps out of time order),
/// `L2M_ERR_INFERENCE`. `*out_map` is written on success only.
///
/// # Safety
/// `engine` must be a live engine; `sweeps` must point to `sweep_count` sweeps whose buffers
/// describe readable memory; `out_map` must point to writable storage for a pointer.
#[no_mangle]
pub unsafe extern "C" fn l2m_engine_infer_sweeps(
    engine: *const l2m_engine_t,
    sweeps: *const l2m_sweep_t,
    sweep_count: usize,
    out_map: *mut *mut l2m_local_map_t,
) -> l2m_status_t {
    const F: &str = "l2m_engine_infer_sweeps";
    guard(F, || {
        // SAFETY: per the contract.
        let e = unsafe { args::borrow(engine, F, "engine") }?;
        if sweeps.is_null() {
            return Err(FfiError::null(F, "sweeps"));
        }
        if sweep_count == 0 {
            return Err(FfiError::invalid(F, "sweep_count is 0: expected at least the keyframe's sweep"));
        }
        let out = args::out(out_map, F, "out_map")?;
        // SAFETY: `sweep_count` sweeps per the contract.
        let given = unsafe { std::slice::from_raw_parts(sweeps, sweep_count) };
        let spec = e.engine.meta().sweeps;
        let used = &given[..given.len().min(spec.sweeps.max(1) as usize)];
        let mut points = Vec::with_capacity(used.len());
        let mut poses = Vec::with_capacity(used.len());
        for (i, s) in used.iter().enumerate() {
            let name = format!("{F} (sweeps[{i}])");
            // SAFETY: the buffer describes readable memory per the contract.
            points.push(unsafe { read_points(&s.points, None, &name) }?);
            // SAFETY: an inline array of 16 doubles.
            let ego_from_sensor =
                unsafe { read_pose_matrix(s.ego_from_sensor.as_ptr(), &name, "ego_from_sensor") }?;
            let world_from_ego = s
                .world_from_ego
                .to_pose()
                .map_err(|err| FfiError::invalid(&name, format!("world_from_ego: {err}")))?;
            poses.push((ego_from_sensor, world_from_ego, s.timestamp_s));
        }
        let frame: Vec<Sweep<'_>> = points
            .iter()
            .zip(&poses)
            .map(|(p, (ego_from_sensor, world_from_ego, timestamp_s))| Sweep {
                points_in_sensor: p,
                ego_from_sensor: *ego_from_sensor,
                world_from_ego: *world_from_ego,
                timestamp_s: *timestamp_s,
            })
            .collect();
        let accumulated = accumulate_sweeps(&frame, &spec)?;
        let (map, _timings) = e.engine.infer_points(&accumulated.points_in_ego)?;
        // SAFETY: non-NULL, writable per the contract.
        unsafe { out.write(Box::into_raw(Box::new(l2m_local_map_t::new(map)))) };
        Ok(())
    })
}
