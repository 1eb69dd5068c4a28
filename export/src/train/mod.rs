//! Training of the student with the camera + LiDAR teacher and online distillation.
//!
//! - [`config`]: [`TrainConfig`] (student, teacher, distillation mode, loss weights, optimiser,
//!   budget) and its presets;
//! - [`dataset`]: keyframes prepared once (sweeps accumulated and pillarized, labels, camera
//!   images and frustum cells) and cached on disk;
//! - [`loader`]: batches assembled on the host ahead of the step by a worker thread;
//! - [`step`]: the trained modules, batches and one optimisation step;
//! - [`validate`]: mIoU with the SDK's reference accumulator;
//! - [`checkpoint`]: model, optimiser and loop state on disk, resume;
//! - [`plot`]: loss and mIoU curves as PNG;
//! - [`run`]: the training loop;
//! - [`summary`]: parameters and MACs per module;
//! - [`device`]: the backend and device training runs on (`--device`);
//! - [`parallel`]: data-parallel steps over several devices of one backend (`--devices`);
//! - [`ablation`]: the distillation and FPD-depth ablations over seeds (`lidar2map ablate`);
//! - [`bench`](mod@bench): a step's time split into data, forward, backward and optimiser.

pub mod ablation;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod dataset;
pub mod device;
pub mod loader;
pub mod parallel;
pub mod plot;
pub mod run;
pub mod step;
pub mod summary;
pub mod validate;

pub use config::{Distillation, OptimConfig, TrainConfig, TRAIN_PRESETS};
pub use dataset::{prepare_dataset, DatasetRecord, PreparedSample, PreparedSet, SampleLayout};
pub use device::{TrainBackend, TrainDevice};
pub use parallel::{Replicas, TrainDevices};
pub use run::{train, RunOptions, RunOutcome};
pub use step::TrainModel;
