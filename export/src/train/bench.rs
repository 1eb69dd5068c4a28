//! `train --bench-steps K`: where a training step's time goes, on any backend.
//!
//! The model of the configuration is built on the device and trained for one warm-up step
//! (shader compilation and autotuning on CubeCL backends happen there), then for `K` timed
//! steps. Each step is split into data (the wait for the data loader, which assembles batches
//! ahead on a worker thread as in training, and the upload to the device), forward (both
//! branches and the loss, read back), backward (with the per-parameter gradients) and the optimiser's update, the device synchronised between
//! phases so that an asynchronous backend charges each phase its own work. Nothing is written
//! to disk.

use std::time::{Duration, Instant};

use lidar2map::{Error, Result};

use crate::model::precision::Precision;

use super::config::TrainConfig;
use super::dataset::PreparedSet;
use super::loader::{LoadPlan, Prefetch, PREFETCH_STEPS};
use super::parallel::TrainDevices;
use super::step::{optimizer, PhaseTimes, TrainModel};

/// The figures of a step benchmark.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchReport {
    /// The device(s) benchmarked.
    pub devices: TrainDevices,
    /// Timed steps (after the warm-up step).
    pub steps: usize,
    /// Frames per step.
    pub batch_size: usize,
    /// The convolutions' compute precision ([`TrainConfig::precision`]).
    pub precision: Precision,
    /// The warm-up step, whole.
    pub warm_up: Duration,
    /// The training thread's data time, summed over the timed steps: waiting for the data
    /// loader's batch and uploading it.
    pub data: Duration,
    /// The data loader's host work (batch assembly), summed over the timed steps; overlapped
    /// with training, so not part of [`Self::total`].
    pub assembly: Duration,
    /// Forward, backward and optimiser, summed over the timed steps.
    pub phases: PhaseTimes,
    /// The student's segmentation loss of every timed step (to compare backends).
    pub losses: Vec<f32>,
}

impl BenchReport {
    /// The timed steps' total wall time.
    pub fn total(&self) -> Duration {
        self.data + self.phases.forward + self.phases.backward + self.phases.optimiser
    }

    /// Training samples (frames) per second over the timed steps.
    pub fn samples_per_second(&self) -> f64 {
        (self.steps * self.batch_size) as f64 / self.total().as_secs_f64().max(1e-12)
    }

    /// A table of the figures, one phase per line.
    pub fn table(&self) -> String {
        let per_step = |d: Duration| d.as_secs_f64() / self.steps.max(1) as f64;
        let share = |d: Duration| 100.0 * d.as_secs_f64() / self.total().as_secs_f64().max(1e-12);
        let mut out = format!(
            "{} timed steps of batch {} on {}, precision {} (after a warm-up step of {:.2} s)\n",
            self.steps,
            self.batch_size,
            self.devices,
            self.precision.name(),
            self.warm_up.as_secs_f64()
        );
        out.push_str(&format!("{:<10} {:>10} {:>7}\n", "phase", "s/step", "share"));
        for (name, d) in [
            ("data", self.data),
            ("forward", self.phases.forward),
            ("backward", self.phases.backward),
            ("optimiser", self.phases.optimiser),
        ] {
            out.push_str(&format!("{name:<10} {:>10.4} {:>6.1} %\n", per_step(d), share(d)));
        }
        out.push_str(&format!(
            "{:<10} {:>10.4} {:>6.1} %\n(the data loader's batch assembly, on its worker thread \
             beside the steps: {:.4} s/step)\n{:.2} samples/s",
            "total",
            per_step(self.total()),
            100.0,
            per_step(self.assembly),
            self.samples_per_second()
        ));
        out
    }
}

/// Runs the step benchmark of `config` on `devices` (one, or several for a data-parallel step)
/// over the training frames of `data`.
pub fn bench_steps(
    config: &TrainConfig,
    data: &PreparedSet,
    devices: &TrainDevices,
    steps: usize,
) -> Result<BenchReport> {
    if steps == 0 {
        return Err(Error::InvalidArgument("--bench-steps: expected at least 1 step, found 0".into()));
    }
    if data.train.is_empty() {
        return Err(Error::InvalidArgument("--bench-steps: no training frame".into()));
    }
    config.validate()?;
    let replicas = devices.open()?;
    replicas.check_precision(config.precision)?;
    let mut model = TrainModel::init(config, replicas.main())?;
    let mut optim = optimizer(config);
    let loss = config.effective_loss().init();
    let lr = config.optim.learning_rate;
    let mut report = BenchReport {
        devices: devices.clone(),
        steps,
        batch_size: config.batch_size,
        precision: config.precision,
        warm_up: Duration::ZERO,
        data: Duration::ZERO,
        assembly: Duration::ZERO,
        phases: PhaseTimes::default(),
        losses: Vec::with_capacity(steps),
    };
    let shards = replicas.shards(config.batch_size)?;
    let plan = LoadPlan {
        frames: &data.train,
        layout: &data.layout,
        seed: config.seed,
        batch_size: config.batch_size,
        steps: 0..steps + 1,
        shards: &shards,
    };
    std::thread::scope(|scope| -> Result<()> {
        let mut loader = Prefetch::spawn(scope, plan, PREFETCH_STEPS);
        for step in 0..=steps {
            let start = Instant::now();
            let host = loader.next_step()?;
            let batches = replicas.upload(host.shards)?;
            replicas.sync()?;
            let data_time = start.elapsed();
            let (next, losses, times) = replicas.step(model, &mut optim, &batches, &loss, lr, true)?;
            model = next;
            if step == 0 {
                report.warm_up = start.elapsed();
                continue;
            }
            report.data += data_time;
            report.assembly += host.assembly;
            report.phases.forward += times.forward;
            report.phases.backward += times.backward;
            report.phases.optimiser += times.optimiser;
            report.losses.push(losses.student_seg);
        }
        Ok(())
    })?;
    Ok(report)
}
