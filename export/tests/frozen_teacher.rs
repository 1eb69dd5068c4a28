//! Distilling from a frozen teacher trained in an earlier run (`train --teacher-from RUN`, the
//! controlled experiment of issue #19): the teacher and its LiDAR branch do not change, get no
//! gradient and are not in the checkpoints, the distillation terms reach the student, the
//! validation reports that teacher's mIoU, resume and data-parallel replicas find it again, and
//! runs it cannot serve are refused.

mod common;

use common::{all_params, config, dataset, params_of};
use lidar2map_export::burn::module::{Module, ModuleVisitor, Param};
use lidar2map_export::burn::optim::GradientsParams;
use lidar2map_export::burn::prelude::Device;
use lidar2map_export::burn::tensor::Tensor;
use lidar2map_export::train::checkpoint::load_checkpoint;
use lidar2map_export::train::step::{forward_loss, Batch};
use lidar2map_export::train::{
    train, Distillation, PreparedSample, RunOptions, SampleLayout, TrainConfig, TrainDevices, TrainModel,
};

fn flex() -> Device {
    Device::flex().autodiff()
}

fn options(dir: &std::path::Path, devices: &str, steps: Option<usize>, resume: bool) -> RunOptions {
    RunOptions {
        run_dir: dir.to_path_buf(),
        resume,
        steps,
        stop_after: None,
        progress: false,
        devices: TrainDevices::parse(devices).unwrap(),
    }
}

/// Counts the parameters of a module that have a gradient in `grads`.
struct WithGradient<'a>(&'a GradientsParams, usize, usize);

impl ModuleVisitor for WithGradient<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.2 += 1;
        if self.0.get::<D>(param.id).is_some() {
            self.1 += 1;
        }
    }
}

fn with_gradient<M: Module>(module: &M, grads: &GradientsParams) -> (usize, usize) {
    let mut v = WithGradient(grads, 0, 0);
    module.visit(&mut v);
    (v.1, v.2)
}

#[test]
fn a_frozen_teacher_teaches_without_training() {
    let tmp = tempfile::tempdir().unwrap();
    let (teacher_run, student_run) = (tmp.path().join("teacher"), tmp.path().join("student"));
    let mut first = config();
    first.steps = 4;
    first.val_every = 4;
    let data = dataset(&first);
    let earlier = train(&first, &data, &options(&teacher_run, "flex", None, false)).unwrap();
    let earlier_teacher = earlier.model.teacher.clone().unwrap();
    let earlier_report = earlier.state.validations.last().unwrap().teacher.clone().unwrap();

    let mut second = config();
    second.seed = 7;
    second.steps = 3;
    second.val_every = 3;
    second.frozen_teacher = Some(teacher_run.to_string_lossy().into_owned());
    let model = TrainModel::init(&second, &flex()).unwrap();
    assert!(model.teacher.is_none(), "no teacher trains beside a frozen one");
    let frozen = model.frozen_teacher.clone().unwrap();
    assert_eq!(params_of(&frozen.teacher), params_of(&earlier_teacher));
    assert_eq!(params_of(&frozen.lidar), params_of(&earlier.model.student));
    assert!(frozen.source.starts_with(&teacher_run), "{}", frozen.source.display());

    // One step's gradient: every student parameter has one, no frozen parameter has any, and
    // the distillation terms are in the total while the teacher's own loss is not.
    let samples: Vec<&PreparedSample> = data.train.iter().take(2).collect();
    let batch = Batch::new(&samples, &data.layout, &flex()).unwrap();
    let terms = forward_loss(&model, &batch, &second.effective_loss().init()).unwrap();
    let read = |t: &Tensor<1>| t.clone().into_scalar::<f32>();
    let (fd, ld) = (read(terms.feature_kd.as_ref().unwrap()), read(terms.logit_kd.as_ref().unwrap()));
    assert!(fd > 0.0 && ld > 0.0, "fd {fd} ld {ld}");
    let w = &second.loss;
    let expected = (w.student_seg_weight * f64::from(read(&terms.student_seg))
        + w.feature_kd_weight * f64::from(fd)
        + w.logit_kd_weight * f64::from(ld)) as f32;
    assert!(
        (read(&terms.total) - expected).abs() < 1e-4 * expected.abs().max(1.0),
        "{} vs {expected}",
        read(&terms.total)
    );
    assert!(terms.teacher_seg.is_some(), "the frozen teacher's loss is still reported");
    let alone = forward_loss(&model, &batch, &second.effective_loss().init()).unwrap();
    let own = GradientsParams::from_grads(alone.student_seg.backward(), &model);
    let grads = GradientsParams::from_grads(terms.total.backward(), &model);
    // The same student tensors get a gradient (the batch-norm statistics get none)...
    let (student_with, student_all) = with_gradient(&model.student, &grads);
    assert_eq!(student_with, with_gradient(&model.student, &own).0, "of {student_all}");
    assert!(student_with > student_all / 2, "{student_with} of {student_all}");
    // ...and the distillation changes it: the teacher's knowledge reaches the student.
    let head = model.student.fpd.classifier.weight.id;
    let host = |g: &GradientsParams| g.get::<4>(head).unwrap().into_data().try_into_vec::<f32>().unwrap();
    let gap = host(&grads).iter().zip(host(&own)).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(gap > 1e-6, "the distillation terms leave the student's head gradient unchanged");
    assert_eq!(with_gradient(&frozen.teacher, &grads).0, 0);
    assert_eq!(with_gradient(&frozen.lidar, &grads).0, 0);

    // Training: the frozen modules do not move, the validation reports the earlier teacher.
    let trained = train(&second, &data, &options(&student_run, "flex", None, false)).unwrap();
    let after = trained.model.frozen_teacher.as_ref().unwrap();
    assert_eq!(params_of(&after.teacher), params_of(&earlier_teacher));
    assert_ne!(params_of(&trained.model.student), params_of(&model.student));
    let report = trained.state.validations.last().unwrap().teacher.clone().unwrap();
    assert_eq!(report, earlier_report, "the frozen teacher's validation is its run's");

    // The checkpoint holds the student only; loading it finds the teacher again by its run.
    let loaded = load_checkpoint(&trained.checkpoint, &flex()).unwrap();
    assert_eq!(all_params(&loaded.model), all_params(&trained.model));
    assert_eq!(params_of(&loaded.model.frozen_teacher.unwrap().teacher), params_of(&earlier_teacher));

    // Resumed on two replicas (the frozen teacher moved to each with the fork).
    let resumed = train(&second, &data, &options(&student_run, "flex,flex", Some(4), true)).unwrap();
    assert_eq!(resumed.state.step, 4);
    assert_eq!(params_of(&resumed.model.frozen_teacher.unwrap().teacher), params_of(&earlier_teacher));
}

#[test]
fn runs_a_frozen_teacher_cannot_serve_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let mut baseline = config();
    baseline.distillation = Distillation::Baseline;
    baseline.steps = 1;
    baseline.val_every = 1;
    // The tiny world without its camera inputs, as a baseline run reads it.
    let mut data = dataset(&config());
    data.layout = SampleLayout::of(&baseline).unwrap();
    for s in data.train.iter_mut().chain(data.val.iter_mut()) {
        s.images.clear();
        s.splat_cells.clear();
    }
    let no_teacher = tmp.path().join("baseline");
    train(&baseline, &data, &options(&no_teacher, "flex", None, false)).unwrap();
    let with = |c: &TrainConfig, run: &std::path::Path| {
        let mut c = c.clone();
        c.frozen_teacher = Some(run.to_string_lossy().into_owned());
        c
    };
    let e = TrainModel::init(&with(&config(), &no_teacher), &flex()).unwrap_err().to_string();
    assert!(e.contains("distillation baseline") && e.contains("a mode that trains a teacher"), "{e}");

    // Nothing to distil in these modes.
    for mode in [Distillation::Baseline, Distillation::Pgf2mOnly] {
        let mut c = with(&config(), &no_teacher);
        c.distillation = mode;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("feature_kd, logit_kd or all with a frozen teacher"), "{e}");
    }

    // A teacher of another grid.
    let mut other = config();
    other.steps = 1;
    other.val_every = 1;
    other.student.grid.z_max_m = 4.0;
    let other_run = tmp.path().join("other");
    train(&other, &dataset(&other), &options(&other_run, "flex", None, false)).unwrap();
    let e = TrainModel::init(&with(&config(), &other_run), &flex()).unwrap_err().to_string();
    assert!(e.contains("frozen teacher") && e.contains("grid"), "{e}");

    // No run there.
    let e = TrainModel::init(&with(&config(), &tmp.path().join("absent")), &flex()).unwrap_err().to_string();
    assert!(e.contains("absent") && e.contains("no checkpoint"), "{e}");
}
