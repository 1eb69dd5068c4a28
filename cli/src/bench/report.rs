//! Everything one model's benchmark found, as a table or a JSON object.

use std::path::{Path, PathBuf};

use lidar2map::engine::{runtime, Provider};
use lidar2map::model_meta::ModelMeta;
use lidar2map_export::model::macs::student_cost;
use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::flops;

use super::bare::BareRun;
use super::machine::Machine;
use super::python::{PythonBaseline, FEATURE_TOLERANCE};
use super::sdk_phase::{SdkRun, StageMedians};
use super::{BenchArgs, TARGET_FPS};

/// The target for SDK FPS ÷ Python FPS on the same model and cloud.
pub const TARGET_PYTHON_RATIO: f64 = 1.5;

/// One model's benchmark.
#[derive(Debug)]
pub struct Report {
    pub model: PathBuf,
    pub meta: ModelMeta,
    pub provider: Provider,
    pub threads: Option<usize>,
    /// Whether idle intra-op threads spin (`--no-spin` turns it off).
    pub spinning: bool,
    pub frames: usize,
    pub warmup: usize,
    pub points_source: String,
    pub points_given: usize,
    pub points_fed: usize,
    pub load_s: f64,
    pub stages: StageMedians,
    /// The bare phase's median `Session::run`; `None` with `--no-bare`.
    pub bare: Option<BareRun>,
    /// Counted from the ONNX graph at `points_fed` points; `None` when the graph cannot be
    /// followed (`gflops_error` says why).
    pub gflops: Option<f64>,
    /// Output elements of the arithmetic nodes that are not MACs, 10^9.
    pub elementwise_gops: Option<f64>,
    pub gflops_error: Option<String>,
    /// The analytical count from the metadata's student configuration, if it has one.
    pub gflops_config: Option<f64>,
    /// Peak resident memory at the end of the SDK phase.
    pub peak_memory_kib: Option<u64>,
    pub python: Option<PythonBaseline>,
    pub machine: Machine,
}

impl Report {
    /// Gathers the phases' results and counts the model's GFLOPs (after every session is gone).
    pub fn new(
        args: &BenchArgs,
        model: &Path,
        sdk: SdkRun,
        bare: Option<BareRun>,
        python: Option<PythonBaseline>,
    ) -> Report {
        // `train_config` is a student configuration (untrained exports) or a whole training
        // configuration whose `student` field is one (`export --run`).
        let meta = sdk.meta;
        let config: Option<StudentConfig> = serde_json::from_str(&meta.train_config).ok().or_else(|| {
            let value: serde_json::Value = serde_json::from_str(&meta.train_config).ok()?;
            serde_json::from_value(value.get("student")?.clone()).ok()
        });
        let counted = flops::count_file(model, sdk.points_fed);
        Report {
            model: model.to_path_buf(),
            provider: sdk.provider,
            threads: sdk.threads,
            spinning: !args.no_spin,
            frames: args.frames,
            warmup: args.warmup,
            points_source: sdk.points_source,
            points_given: sdk.points_given,
            points_fed: sdk.points_fed,
            load_s: sdk.load_s,
            stages: sdk.stages,
            bare,
            gflops: counted.as_ref().ok().map(|c| c.gflops()),
            elementwise_gops: counted.as_ref().ok().map(|c| c.elementwise_outputs() as f64 * 1e-9),
            gflops_error: counted.as_ref().err().map(|e| e.to_string()),
            gflops_config: config.as_ref().map(|c| student_cost(c, sdk.points_fed).gflops()),
            peak_memory_kib: sdk.peak_memory_kib,
            python,
            machine: Machine::describe(),
            meta,
        }
    }

    /// The SDK's own frame rate (one over the median whole frame, read included).
    pub fn fps(&self) -> f64 {
        if self.stages.frame > 0.0 {
            1.0 / self.stages.frame
        } else {
            0.0
        }
    }

    /// The SDK's frame rate without the read: the work the Python baseline also does.
    pub fn infer_fps(&self) -> f64 {
        if self.stages.infer > 0.0 {
            1.0 / self.stages.infer
        } else {
            0.0
        }
    }

    fn achieved_gflops_per_s(&self) -> Option<f64> {
        self.gflops.filter(|_| self.stages.run > 0.0).map(|g| g / self.stages.run)
    }

    /// Per frame, the whole frame (without the read) ÷ its own `Session::run`; the median.
    pub fn sdk_overhead(&self) -> Option<f64> {
        (self.stages.overhead_paired > 0.0).then_some(self.stages.overhead_paired)
    }

    /// The median whole frame (without the read) ÷ the median bare run of the bare phase.
    fn sdk_overhead_vs_bare(&self) -> Option<f64> {
        self.bare.filter(|b| b.session_run_s > 0.0).map(|b| self.stages.infer / b.session_run_s)
    }

    /// SDK FPS ÷ Python FPS on the same work (pillarize + run + softmax / argmax, no read).
    pub fn python_ratio(&self) -> Option<f64> {
        let python = self.python.as_ref()?;
        (python.fps() > 0.0).then(|| self.infer_fps() / python.fps())
    }

    /// The JSON object of this report.
    pub fn to_json(&self) -> serde_json::Value {
        let s = &self.stages;
        let bare_run = self.bare.map(|b| b.session_run_s).filter(|&v| v > 0.0);
        serde_json::json!({
            "model": self.model.display().to_string(),
            "precision": self.meta.precision.as_str(),
            "grid": { "rows": self.meta.grid.rows(), "cols": self.meta.grid.cols(), "resolution_m": self.meta.grid.resolution_m },
            "provider": self.provider.name(),
            "threads": self.threads,
            "spinning": self.spinning,
            "frames": self.frames,
            "warmup": self.warmup,
            "points_source": self.points_source,
            "points_given": self.points_given,
            "points_fed": self.points_fed,
            "load_s": self.load_s,
            "fps": self.fps(),
            "infer_fps": self.infer_fps(),
            "target_fps": TARGET_FPS,
            "meets_target": self.fps() >= TARGET_FPS,
            "phases": self.phases(),
            "median_s": {
                "read": s.read,
                "pillarize": s.pillarize,
                "run": s.run,
                "session_run": s.session_run,
                "softmax_argmax": s.softmax_argmax,
                "frame": s.frame,
                "warp_fuse": s.warp_fuse,
                "infer": s.infer,
                "bare_session_run": bare_run,
            },
            "gflops": self.gflops,
            "elementwise_gops": self.elementwise_gops,
            "gflops_error": self.gflops_error,
            "gflops_config": self.gflops_config,
            "achieved_gflops_per_s": self.achieved_gflops_per_s(),
            "sdk_overhead_ratio": self.sdk_overhead(),
            "sdk_overhead_vs_bare_ratio": self.sdk_overhead_vs_bare(),
            "python_baseline": self.python.as_ref().map(|p| self.python_json(p)),
            "sdk_vs_python_ratio": self.python_ratio(),
            "peak_memory_kib": self.peak_memory_kib,
            "machine": self.machine.to_json(),
        })
    }

    /// The phases run, in order (each alone on the machine).
    fn phases(&self) -> Vec<&'static str> {
        let mut phases = vec!["sdk"];
        if self.bare.is_some() {
            phases.push("bare");
        }
        if self.python.is_some() {
            phases.push("python");
        }
        phases
    }

    fn python_json(&self, p: &PythonBaseline) -> serde_json::Value {
        serde_json::json!({
            "interpreter": p.interpreter.display().to_string(),
            "script": p.script.display().to_string(),
            "onnxruntime": p.onnxruntime,
            "numpy": p.numpy,
            "fps": p.fps(),
            "median_s": {
                "frame": p.frame_s,
                "features": p.features_s,
                "run": p.run_s,
                "softmax_argmax": p.softmax_argmax_s,
            },
            "points_fed": p.points_fed,
            "features_max_abs_diff": p.features_max_abs_diff,
            "features_tolerance": FEATURE_TOLERANCE,
            "cells_equal": p.cells_equal,
            "same_work": p.same_work(self.points_fed),
            "target_ratio": TARGET_PYTHON_RATIO,
        })
    }

    /// Prints the table.
    pub fn print(&self) {
        let s = &self.stages;
        let ms = |v: f64| format!("{:9.2} ms", v * 1e3);
        println!(
            "model      {} ({}, {} x {} cells at {} m)",
            self.model.display(),
            self.meta.precision.as_str().to_uppercase(),
            self.meta.grid.rows(),
            self.meta.grid.cols(),
            self.meta.grid.resolution_m
        );
        self.print_machine();
        println!(
            "input      {}: {} points given, {} fed to the model",
            self.points_source, self.points_given, self.points_fed
        );
        println!(
            "frames     {} timed after {} warm-up (medians); model load {:.2} s; phases {} (one session at a time)",
            self.frames,
            self.warmup,
            self.load_s,
            self.phases().join(", then ")
        );
        println!();
        let verdict = if self.fps() >= TARGET_FPS { "meets" } else { "below" };
        println!(
            "FPS        {:9.2}   (the SDK's own frame rate; {verdict} the {TARGET_FPS} FPS target)",
            self.fps()
        );
        if let Some(read) = s.read {
            println!("  read           {}", ms(read));
        }
        println!("  pillarize      {}", ms(s.pillarize));
        println!("  run            {}", ms(s.run));
        println!("    Session::run {}   (inside the run)", ms(s.session_run));
        println!("  softmax/argmax {}", ms(s.softmax_argmax));
        println!("  whole frame    {}", ms(s.frame));
        if let Some(bare) = self.bare {
            println!(
                "  bare run       {}   (Session::run alone on a fresh session, after the SDK's was dropped)",
                ms(bare.session_run_s)
            );
        }
        println!(
            "  warp + fuse    {}   (into a global map, f16; after the frame, not in it)",
            ms(s.warp_fuse)
        );
        match self.sdk_overhead() {
            Some(r) => println!(
                "SDK overhead     {r:.3} x   (pillarize + run + softmax/argmax ÷ the Session::run in it, per frame)"
            ),
            None => println!("SDK overhead     not measured (Session::run took no measurable time)"),
        }
        if let Some(r) = self.sdk_overhead_vs_bare() {
            println!("                 {r:.3} x   against the bare run of the bare phase (medians)");
        }
        if let Some(p) = &self.python {
            self.print_python(p);
        }
        self.print_model_cost();
        match self.peak_memory_kib {
            Some(k) => println!("peak memory      {:.1} MiB (VmHWM, SDK phase)", k as f64 / 1024.0),
            None => println!("peak memory      unknown (/proc/self/status unreadable)"),
        }
    }

    /// The machine and runtime lines.
    pub fn print_machine(&self) {
        println!(
            "machine    {}, {} cores, load average {}",
            self.machine.cpu, self.machine.cores, self.machine.load_average
        );
        println!(
            "runtime    {} (expected {}), provider {}, threads {}, spinning {}",
            self.machine.ort_build,
            runtime::ORT_VERSION,
            self.provider,
            self.threads.map_or("default".to_string(), |t| t.to_string()),
            if self.spinning { "on" } else { "off" }
        );
    }

    fn print_python(&self, p: &PythonBaseline) {
        let ms = |v: f64| format!("{:.2} ms", v * 1e3);
        println!(
            "Python baseline  {:.2} FPS: {} per frame (numpy {} features {}, onnxruntime {} run {}, softmax/argmax {})",
            p.fps(),
            ms(p.frame_s),
            p.numpy,
            ms(p.features_s),
            p.onnxruntime,
            ms(p.run_s),
            ms(p.softmax_argmax_s)
        );
        if let Some(r) = self.python_ratio() {
            let verdict = if r >= TARGET_PYTHON_RATIO { "meets" } else { "below" };
            println!(
                "SDK ÷ Python     {r:.2} x   ({:.2} FPS without the read ÷ {:.2} FPS; {verdict} the {TARGET_PYTHON_RATIO} x target)",
                self.infer_fps(),
                p.fps()
            );
        }
        if p.same_work(self.points_fed) {
            println!(
                "                 same work: {} points, cell indices equal, features within {:.1e} of the SDK's",
                p.points_fed, p.features_max_abs_diff
            );
        } else {
            println!(
                "                 NOT the same work: {} points vs the SDK's {}, cells equal {}, features max |diff| {:.3e} \
                 (tolerance {FEATURE_TOLERANCE:.0e})",
                p.points_fed, self.points_fed, p.cells_equal, p.features_max_abs_diff
            );
        }
    }

    fn print_model_cost(&self) {
        match (self.gflops, self.achieved_gflops_per_s()) {
            (Some(g), Some(r)) => println!(
                "model            {g:.2} GFLOP per frame (2 x MACs, from the ONNX graph), {r:.1} GFLOP/s \
                 achieved in the run"
            ),
            (Some(g), None) => {
                println!("model            {g:.2} GFLOP per frame (2 x MACs, from the ONNX graph)")
            }
            (None, _) => println!(
                "model            GFLOPs unknown: {}",
                self.gflops_error.as_deref().unwrap_or("no count")
            ),
        }
        if let Some(e) = self.elementwise_gops {
            println!(
                "                 {e:.3} G elementwise outputs (batch norms, ReLUs, additions, resizes, ...)"
            );
        }
        if let (Some(graph), Some(config)) = (self.gflops, self.gflops_config) {
            if (graph - config).abs() > 1e-9 {
                println!(
                    "cross-check      the student config in the metadata gives {config:.4} GFLOP, the graph \
                     {graph:.4}: the model differs from its config"
                );
            }
        }
    }
}
