//! One optimisation step: the trained modules, a batch on the device, forward of the student
//! (and teacher), the distillation loss, backward and the Adam update.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use lidar2map::{Error, Result};

use crate::distill::losses::{BranchOutput, DistillLoss, LossTerms};
use crate::model::fpd::Fpd;
use crate::model::init::reinit_deterministic;
use crate::model::precision::{autocast, LossScale, Precision};
use crate::model::Student;
use crate::teacher::{SplatIndex, Teacher};

use super::config::TrainConfig;
use super::dataset::{PreparedSample, SampleLayout};
use super::loader::HostBatch;

/// Everything that trains: the student and, unless the baseline, the teacher.
#[derive(Module, Debug)]
pub struct TrainModel {
    /// The LiDAR-only student (exported to ONNX).
    pub student: Student,
    /// The camera + LiDAR teacher trained with the student (training only; none with a
    /// frozen teacher).
    pub teacher: Option<Teacher<Fpd>>,
    /// A teacher from an earlier run that does not train ([`TrainConfig::frozen_teacher`]):
    /// not in the checkpoints (reloaded from its run), not moved by `fork`.
    #[module(skip)]
    pub frozen_teacher: Option<FrozenTeacher>,
    /// The precision the convolutions of a training step compute in
    /// ([`TrainConfig::precision`]); the parameters stay `f32`.
    #[module(skip)]
    pub precision: Precision,
    /// The dynamic loss scale of `f16` training (not checkpointed: a resumed run starts again
    /// at [`LossScale::INITIAL`]).
    #[module(skip)]
    pub loss_scale: LossScale,
}

impl TrainModel {
    /// Builds the modules of `config` on `device`, initialised deterministically from the
    /// config's seed (a frozen teacher is loaded from its run).
    pub fn init(config: &TrainConfig, device: &Device) -> Result<Self> {
        config.validate()?;
        let student = config.student.init(device)?;
        let frozen_teacher = match &config.frozen_teacher {
            Some(source) => Some(FrozenTeacher::load(Path::new(source), config, device)?),
            None => None,
        };
        let teacher = if config.distillation.has_teacher() && frozen_teacher.is_none() {
            Some(config.teacher.init(config.teacher_decoder().init(device), device)?)
        } else {
            None
        };
        let model = TrainModel {
            student,
            teacher,
            frozen_teacher: None,
            precision: config.precision,
            loss_scale: LossScale::new(),
        };
        Ok(reinit_deterministic(model, config.seed).with_frozen_teacher(frozen_teacher))
    }

    fn with_frozen_teacher(mut self, frozen: Option<FrozenTeacher>) -> Self {
        self.frozen_teacher = frozen;
        self
    }

    /// [`Module::fork`] to `device`, the frozen teacher (which `fork` leaves where it is)
    /// moved too: a data-parallel replica.
    pub fn replica_on(self, device: &Device) -> Self {
        let inner = device.clone().inner();
        let frozen = self.frozen_teacher.clone().map(|f| FrozenTeacher {
            source: f.source,
            lidar: f.lidar.to_device(&inner),
            teacher: f.teacher.to_device(&inner),
        });
        self.fork(device).with_frozen_teacher(frozen)
    }

    /// The teacher the student learns from and the LiDAR branch whose pillar BEV it reads:
    /// the trained teacher on this student, or the frozen one on its own run's student.
    pub fn teacher_branch(&self) -> Option<(&Student, &Teacher<Fpd>)> {
        match (&self.frozen_teacher, &self.teacher) {
            (Some(f), _) => Some((&f.lidar, &f.teacher)),
            (None, Some(t)) => Some((&self.student, t)),
            (None, None) => None,
        }
    }
}

/// A teacher trained in an earlier run, frozen, for the controlled experiment of distilling
/// from a teacher that is already ahead (the paper trains teacher and student together, online;
/// this is not its method). The teacher reads the pillar BEV map of the student it was trained
/// with, so that run's student comes along, frozen too, as the teacher's LiDAR branch: the
/// trained student's pillar BEV changes as it trains and is not what the teacher learnt on.
#[derive(Clone, Debug)]
pub struct FrozenTeacher {
    /// The checkpoint folder it was loaded from.
    pub source: PathBuf,
    /// The LiDAR branch (its run's student), on the device's inner backend (no autodiff).
    pub lidar: Student,
    /// The teacher, on the device's inner backend.
    pub teacher: Teacher<Fpd>,
}

impl FrozenTeacher {
    /// Loads the teacher of the run (newest checkpoint) or checkpoint folder `source` for a
    /// run of `config`: its grid, classes and camera inputs must be `config`'s.
    pub fn load(source: &Path, config: &TrainConfig, device: &Device) -> Result<Self> {
        let dir = super::checkpoint::resolve_checkpoint(source)?;
        let their = super::checkpoint::checkpoint_config(&dir)?;
        let what = |field: &str, expected: String, found: String| {
            Err(Error::InvalidArgument(format!(
                "frozen teacher {}: {field} {found} differs from this run's {expected}",
                dir.display()
            )))
        };
        if their.frozen_teacher.is_some() {
            return what("frozen_teacher", "none".into(), "a frozen teacher of its own".into());
        }
        if !their.distillation.has_teacher() {
            return what(
                "distillation",
                "a mode that trains a teacher".into(),
                their.distillation.name().into(),
            );
        }
        if their.student.grid != config.student.grid {
            return what("grid", format!("{:?}", config.student.grid), format!("{:?}", their.student.grid));
        }
        if their.student.classes != config.student.classes {
            return what(
                "classes",
                format!("{:?}", config.student.classes),
                format!("{:?}", their.student.classes),
            );
        }
        let (ours, theirs) = (SampleLayout::of(config)?, SampleLayout::of(&their)?);
        if ours != theirs {
            return what(
                "sample layout (cameras, image and frustum)",
                format!("{ours:?}"),
                format!("{theirs:?}"),
            );
        }
        let model = super::checkpoint::load_checkpoint(&dir, device)?.model;
        let teacher = model.teacher.ok_or_else(|| {
            Error::InvalidArgument(format!(
                "frozen teacher {}: its checkpoint holds no teacher",
                dir.display()
            ))
        })?;
        Ok(FrozenTeacher { source: dir, lidar: model.student.valid(), teacher: teacher.valid() })
    }

    /// The teacher's logits and feature-distillation levels for `batch`, in evaluation mode
    /// (batch norm on its running statistics, which stay as trained) and without autodiff: the
    /// outputs are constants of the student's graph.
    pub fn forward(&self, batch: &Batch) -> Result<BranchOutput> {
        let lidar = self.lidar.forward_with_features(
            batch.point_features.clone().inner(),
            batch.cell_index.clone().inner(),
            batch.size,
        );
        let splat: Vec<SplatIndex> =
            batch.splat.iter().map(|s| SplatIndex { index: s.index.clone().inner(), ..s.clone() }).collect();
        let out = self.teacher.forward(lidar.fpd_input, batch.images.clone().map(Tensor::inner), &splat)?;
        Ok(BranchOutput {
            logits: out.decoded.logits.autodiff(),
            levels: out.decoded.levels.into_iter().map(Tensor::autodiff).collect(),
        })
    }
}

/// The Adam optimiser of `config` (weight decay, per-parameter gradient-norm clipping).
pub fn optimizer(config: &TrainConfig) -> ModuleOptimizer {
    AdamConfig::new()
        .with_weight_decay(Some(burn::optim::decay::WeightDecayConfig::new(config.optim.weight_decay)))
        .with_grad_clipping(Some(burn::optim::grad_clipping::GradientClippingConfig::Norm(
            config.optim.grad_clip_norm,
        )))
        .init()
}

/// A batch of prepared samples on the device.
#[derive(Debug, Clone)]
pub struct Batch {
    /// Number of frames.
    pub size: usize,
    /// `[N, 15]`, every frame's points concatenated.
    pub point_features: Tensor<2>,
    /// `[N, 1]`, `frame * rows * cols + row * cols + col`.
    pub cell_index: Tensor<2, Int>,
    /// `[B, rows, cols]` class indices.
    pub labels: Tensor<3, Int>,
    /// `[B, cameras, 3, H, W]`, normalised, or none without cameras.
    pub images: Option<Tensor<5>>,
    /// One frustum index per frame (empty without cameras).
    pub splat: Vec<SplatIndex>,
}

impl Batch {
    /// Stacks `samples` (checked against `layout`) on `device`: [`HostBatch::assemble`] then
    /// [`HostBatch::upload`]. Images are scaled to `(v / 255 - 0.5) / 0.25`.
    pub fn new(samples: &[&PreparedSample], layout: &SampleLayout, device: &Device) -> Result<Self> {
        HostBatch::assemble(samples, layout).map(|host| host.upload(device))
    }
}

/// The loss terms of one step read back to the host (unweighted; `None` where not computed).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepLosses {
    /// The weighted total.
    pub total: f32,
    /// Student segmentation (CE + Lovász).
    pub student_seg: f32,
    /// Teacher segmentation.
    pub teacher_seg: Option<f32>,
    /// Feature distillation.
    pub feature_kd: Option<f32>,
    /// Logit distillation.
    pub logit_kd: Option<f32>,
}

impl StepLosses {
    /// Reads the terms of `terms` back to the host.
    pub fn read(terms: &LossTerms) -> Self {
        let host = |t: &Tensor<1>| t.clone().into_scalar::<f32>();
        StepLosses {
            total: host(&terms.total),
            student_seg: host(&terms.student_seg),
            teacher_seg: terms.teacher_seg.as_ref().map(host),
            feature_kd: terms.feature_kd.as_ref().map(host),
            logit_kd: terms.logit_kd.as_ref().map(host),
        }
    }

    /// Every term times `weight` (a shard's share of a data-parallel batch).
    pub fn scaled(&self, weight: f32) -> Self {
        StepLosses {
            total: self.total * weight,
            student_seg: self.student_seg * weight,
            teacher_seg: self.teacher_seg.map(|v| v * weight),
            feature_kd: self.feature_kd.map(|v| v * weight),
            logit_kd: self.logit_kd.map(|v| v * weight),
        }
    }

    /// The term-wise sum (a term absent from both stays absent).
    pub fn plus(&self, other: &Self) -> Self {
        let add = |a: Option<f32>, b: Option<f32>| match (a, b) {
            (None, None) => None,
            (a, b) => Some(a.unwrap_or(0.0) + b.unwrap_or(0.0)),
        };
        StepLosses {
            total: self.total + other.total,
            student_seg: self.student_seg + other.student_seg,
            teacher_seg: add(self.teacher_seg, other.teacher_seg),
            feature_kd: add(self.feature_kd, other.feature_kd),
            logit_kd: add(self.logit_kd, other.logit_kd),
        }
    }
}

/// The forward pass of both branches and the loss.
///
/// The feature-distillation levels are the BEV-FPD input, stem and stages of each branch,
/// resized to the layer3 resolution (the last stage's with fewer than 3 layers).
///
/// The convolutions compute in the model's [`Precision`] ([`autocast`]).
pub fn forward_loss(model: &TrainModel, batch: &Batch, loss: &DistillLoss) -> Result<LossTerms> {
    autocast(model.precision, || forward_loss_in_scope(model, batch, loss))
}

/// [`forward_loss`] in whatever precision the caller's [`autocast`] scope set.
fn forward_loss_in_scope(model: &TrainModel, batch: &Batch, loss: &DistillLoss) -> Result<LossTerms> {
    let s = model.student.forward_with_features(
        batch.point_features.clone(),
        batch.cell_index.clone(),
        batch.size,
    );
    let mut student_levels = Vec::with_capacity(s.fpd_levels.len() + 1);
    student_levels.push(s.fpd_input.clone());
    student_levels.extend(s.fpd_levels);
    let kd_level = student_levels.len().saturating_sub(1).min(4);
    let kd_size = student_levels.get(kd_level).map(|t| [t.dims()[2], t.dims()[3]]).unwrap_or([1, 1]);
    let student = BranchOutput { logits: s.logits, levels: student_levels };
    let teacher = match (&model.frozen_teacher, &model.teacher) {
        (Some(f), _) => Some(f.forward(batch)?),
        (None, Some(t)) => {
            let out = t.forward(s.fpd_input, batch.images.clone(), &batch.splat)?;
            Some(BranchOutput { logits: out.decoded.logits, levels: out.decoded.levels })
        }
        (None, None) => None,
    };
    loss.forward(&student, teacher.as_ref(), &batch.labels, Some(s.pillar_bev), kd_size)
}

impl TrainModel {
    /// The factor the loss is multiplied by before the backward: the loss scale in `f16`,
    /// else 1.
    pub fn loss_scale_factor(&self) -> f64 {
        if self.precision.scales_loss() {
            f64::from(self.loss_scale.factor())
        } else {
            1.0
        }
    }

    /// `total` times [`TrainModel::loss_scale_factor`], and `total` itself (no extra operation
    /// in the graph) when the loss is not scaled.
    pub fn scaled_loss(&self, total: Tensor<1>) -> Tensor<1> {
        if self.precision.scales_loss() {
            total * self.loss_scale_factor()
        } else {
            total
        }
    }
}

/// The Adam update with `grads`, the gradients of the loss times
/// [`TrainModel::loss_scale_factor`]. In `f16` they are divided by the factor first; if any is
/// not finite the update is skipped (the model comes back unchanged) and the scale halves.
pub fn apply_gradients(
    mut model: TrainModel,
    optim: &mut ModuleOptimizer,
    mut grads: GradientsParams,
    lr: f64,
) -> Result<TrainModel> {
    if model.precision.scales_loss() {
        let finite = unscale_gradients(&model, &mut grads, model.loss_scale.factor());
        if !model.loss_scale.update(finite) {
            return Ok(model);
        }
    }
    Ok(optim.step(lr, model, grads))
}

/// Divides every gradient of `model`'s parameters in `grads` by `factor`; returns whether all
/// of them are finite (one read-back for the whole model).
fn unscale_gradients(model: &TrainModel, grads: &mut GradientsParams, factor: f32) -> bool {
    struct Unscale<'a> {
        grads: &'a mut GradientsParams,
        inverse: f32,
        magnitude: Option<Tensor<1>>,
    }
    impl burn::module::ModuleVisitor for Unscale<'_> {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(param.id) {
                let g = g.mul_scalar(self.inverse);
                let m = g.clone().abs().sum();
                // Every gradient is on the model's device (data-parallel ones moved there).
                self.magnitude = Some(match self.magnitude.take() {
                    Some(acc) => acc + m,
                    None => m,
                });
                self.grads.register(param.id, g);
            }
        }
    }
    let mut visitor = Unscale { grads, inverse: 1.0 / factor, magnitude: None };
    model.visit(&mut visitor);
    visitor.magnitude.is_none_or(|m| m.into_scalar::<f32>().is_finite())
}

/// Wall-clock time of the phases of one step (see [`timed_train_step`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PhaseTimes {
    /// Forward of both branches and the loss, read back to the host.
    pub forward: Duration,
    /// Backward and the gradients collected per parameter.
    pub backward: Duration,
    /// The Adam update.
    pub optimiser: Duration,
}

/// One optimisation step at learning rate `lr`: returns the updated model and the losses.
/// Errors (before any update) when a loss is not finite.
pub fn train_step(
    model: TrainModel,
    optim: &mut ModuleOptimizer,
    batch: &Batch,
    loss: &DistillLoss,
    lr: f64,
) -> Result<(TrainModel, StepLosses)> {
    timed_train_step(model, optim, batch, loss, lr, None).map(|(m, l, _)| (m, l))
}

/// [`train_step`] with the time of each phase. With `sync_on` the device is synchronised
/// after the backward and after the update, so that asynchronous backends (wgpu, CUDA) charge
/// each phase its own work; the forward is already synchronised by reading the losses.
pub fn timed_train_step(
    model: TrainModel,
    optim: &mut ModuleOptimizer,
    batch: &Batch,
    loss: &DistillLoss,
    lr: f64,
    sync_on: Option<&Device>,
) -> Result<(TrainModel, StepLosses, PhaseTimes)> {
    let sync = || -> Result<()> {
        match sync_on {
            Some(device) => {
                device.sync().map_err(|e| Error::Internal(format!("training device synchronisation: {e:?}")))
            }
            None => Ok(()),
        }
    };
    let start = Instant::now();
    let terms = forward_loss(&model, batch, loss)?;
    let losses = StepLosses::read(&terms);
    if !losses.total.is_finite() {
        return Err(Error::Internal(format!("training loss is not finite: {losses:?}")));
    }
    let forwarded = Instant::now();
    let grads = model.scaled_loss(terms.total).backward();
    let grads = GradientsParams::from_grads(grads, &model);
    sync()?;
    let backwarded = Instant::now();
    let model = apply_gradients(model, optim, grads, lr)?;
    sync()?;
    let times = PhaseTimes {
        forward: forwarded - start,
        backward: backwarded - forwarded,
        optimiser: backwarded.elapsed(),
    };
    Ok((model, losses, times))
}
