//! Training on a second backend: Burn's wgpu backend (over Vulkan; Mesa's lavapipe on a machine
//! without a GPU, as in CI) against Flex, on the tiny world of `common`. The student's forward,
//! the tree filter's forward and gradients (its CubeCL kernels against Flex's host passes),
//! three training steps, a checkpoint written on wgpu resumed on Flex, and mixed precision
//! (computed as on Flex where the adapter has the type, refused by name where it does not).
//!
//! Part of `./dev.sh test` (CI), which builds it with the crate's `wgpu` feature after the
//! default build's tests; `./dev.sh test-wgpu` runs it alone (about 90 s over lavapipe on 2
//! cores, after the build). Without the feature (the default build) it is empty.

#![cfg(feature = "wgpu")]

mod common;

use common::{all_params, config, dataset};
use lidar2map_export::burn::module::{Module, ModuleVisitor, Param};
use lidar2map_export::burn::optim::GradientsParams;
use lidar2map_export::burn::prelude::Device;
use lidar2map_export::burn::tensor::{DType, Tensor, TensorData};
use lidar2map_export::distill::tree_filter::{affinity, FilterGuide};
use lidar2map_export::model::init::SplitMix64;
use lidar2map_export::model::precision::Precision;
use lidar2map_export::train::checkpoint::load_checkpoint;
use lidar2map_export::train::step::{forward_loss, optimizer, train_step, Batch};
use lidar2map_export::train::{train, PreparedSample, RunOptions, TrainDevice, TrainModel};

fn wgpu() -> Device {
    TrainDevice::parse("wgpu")
        .unwrap()
        .open()
        .unwrap_or_else(|e| panic!("the wgpu backend must start here (Mesa's lavapipe in CI): {e}"))
}

fn host(t: Tensor<4>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Largest difference relative to the largest magnitude of the reference.
fn max_rel_diff(reference: &[f32], other: &[f32]) -> f32 {
    let scale = reference.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-12);
    max_abs_diff(reference, other) / scale
}

#[test]
fn the_model_initialises_identically_and_its_forward_matches_flex() {
    let config = config();
    let data = dataset(&config);
    let (flex, gpu) = (Device::flex(), wgpu());
    let on_flex = TrainModel::init(&config, &flex).unwrap();
    let on_gpu = TrainModel::init(&config, &gpu).unwrap();
    assert_eq!(all_params(&on_flex), all_params(&on_gpu), "the deterministic init depends on the backend");
    let samples: Vec<&PreparedSample> = data.train.iter().take(2).collect();
    let logits = |model: &TrainModel, device: &Device| {
        let batch = Batch::new(&samples, &data.layout, device).unwrap();
        host(model.student.forward_with_features(batch.point_features, batch.cell_index, batch.size).logits)
    };
    let (a, b) = (logits(&on_flex, &flex), logits(&on_gpu, &gpu));
    let diff = max_abs_diff(&a, &b);
    println!("student logits: wgpu - flex max |diff| = {diff:e} over {} values", a.len());
    assert!(a.iter().any(|v| v.abs() > 1e-3), "the logits are all zero: the comparison would prove nothing");
    assert!(diff <= 1e-3, "student logits differ by {diff}");

    // The whole loss (student, teacher, feature and logit distillation) agrees too.
    let loss = config.effective_loss().init();
    let total = |model: &TrainModel, device: &Device| {
        let batch = Batch::new(&samples, &data.layout, device).unwrap();
        forward_loss(model, &batch, &loss).unwrap().total.into_scalar::<f32>()
    };
    let (lf, lg) = (total(&on_flex, &flex), total(&on_gpu, &gpu));
    println!("distillation loss: flex {lf}, wgpu {lg}");
    assert!((lf - lg).abs() <= 1e-3 * lf.abs().max(1.0), "loss flex {lf} vs wgpu {lg}");
}

/// The filter cascade of random features along random guides of `[b, c, h, w]` on `device`:
/// its output and the gradients of a weighted sum of it for the features and both guides.
fn tree_filter_run(device: Device, [b, c, h, w]: [usize; 4]) -> [Vec<f32>; 4] {
    let random = |channels: usize, seed: u64| {
        let mut rng = SplitMix64::new(seed);
        (0..b * channels * h * w).map(|_| 2.0 * rng.unit() as f32 - 1.0).collect::<Vec<f32>>()
    };
    let (x, low, high, weights) = (random(c, 1), random(3, 2), random(4, 3), random(c, 4));
    let device = device.autodiff();
    let t =
        |v: &Vec<f32>, ch: usize| Tensor::<4>::from_data(TensorData::new(v.clone(), [b, ch, h, w]), &device);
    let xs = t(&x, c).require_grad();
    let low_guide = t(&low, 3).require_grad();
    let high_guide = t(&high, 4).require_grad();
    let low_f = FilterGuide::from_features(low_guide.clone(), 0.7).unwrap();
    let high_f = FilterGuide::from_features(high_guide.clone(), 1.3).unwrap();
    let out = affinity(xs.clone(), &low_f, &high_f).unwrap();
    let grads = (out.clone() * t(&weights, c)).sum().backward();
    let g = |t: &Tensor<4>| host(t.grad(&grads).expect("no gradient"));
    [host(out), g(&xs), g(&low_guide), g(&high_guide)]
}

/// The filter's output and gradients on wgpu (the device kernels of
/// `distill/tree_filter/cube.rs`) against Flex (the host passes), within 1e-4 relative.
fn assert_tree_filter_matches_flex(dims: [usize; 4]) {
    let on_flex = tree_filter_run(Device::flex(), dims);
    let on_gpu = tree_filter_run(wgpu(), dims);
    let names = ["output", "d features", "d low guide", "d high guide"];
    for ((name, reference), other) in names.iter().zip(&on_flex).zip(&on_gpu) {
        let rel = max_rel_diff(reference, other);
        println!("tree filter {dims:?} {name}: wgpu vs flex relative difference {rel:e}");
        assert!(reference.iter().any(|v| v.abs() > 1e-6), "{name} is all zero");
        assert!(rel <= 1e-4, "tree filter {dims:?} {name} differs by {rel} (relative)");
    }
}

#[test]
fn the_tree_filter_forward_and_gradients_match_flex() {
    assert_tree_filter_matches_flex([2, 5, 9, 13]);
}

#[test]
fn the_tree_filter_kernels_match_flex_on_a_path_and_over_many_channels() {
    // One row: the spanning tree is the path itself, 47 levels deep from its root.
    assert_tree_filter_matches_flex([1, 3, 1, 48]);
    // 3 x 41 = 123 channel threads of the sweeps, two cubes of 64 and a partial one; a map of
    // the edge student's feature size (30 x 60 cells at 1 m).
    assert_tree_filter_matches_flex([3, 40, 30, 60]);
}

/// The learning rate of the three steps. Adam's first updates are about `lr * sign(g)` however
/// small `g` is, so where float rounding flips the sign of a near-zero gradient the two backends'
/// weights part by `2 lr`, and the difference compounds. At 3e-3 that moved the third step's
/// feature distillation by 1.1 % on an AMD EPYC host (with the tree filter on the host or on the
/// device alike), beyond the tolerance; the steps still change every loss at this rate.
const STEP_LR: f64 = 1e-4;

#[test]
fn three_training_steps_match_flex_and_a_wgpu_checkpoint_resumes_on_flex() {
    let config = config();
    let data = dataset(&config);
    let loss = config.effective_loss().init();
    let steps = |device: Device| {
        let device = device.autodiff();
        let mut model = TrainModel::init(&config, &device).unwrap();
        let mut optim = optimizer(&config);
        let mut out = Vec::new();
        for step in 0..3 {
            let samples: Vec<&PreparedSample> = data.train.iter().skip(2 * step).take(2).collect();
            let batch = Batch::new(&samples, &data.layout, &device).unwrap();
            let (next, losses) = train_step(model, &mut optim, &batch, &loss, STEP_LR).unwrap();
            model = next;
            out.push(losses);
        }
        out
    };
    let (on_flex, on_gpu) = (steps(Device::flex()), steps(wgpu()));
    // Within 1e-3 relative to the term (absolute below 1): the feature-distillation term is in
    // the hundreds here, and Adam's normalised update turns float-rounding differences of small
    // gradients into differences that grow with each step.
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-3 * a.abs().max(1.0);
    for (k, (f, g)) in on_flex.iter().zip(&on_gpu).enumerate() {
        println!("step {}: flex {f:?}\n        wgpu {g:?}", k + 1);
        let terms = |l: &lidar2map_export::train::step::StepLosses| {
            [Some(l.total), Some(l.student_seg), l.teacher_seg, l.feature_kd, l.logit_kd]
        };
        for (a, b) in terms(f).into_iter().zip(terms(g)) {
            let (a, b) = (a.expect("a term missing on flex"), b.expect("a term missing on wgpu"));
            assert!(close(a, b), "step {}: flex {f:?} vs wgpu {g:?}", k + 1);
        }
    }
    assert!(on_flex[2].total != on_flex[0].total, "the steps changed nothing");

    // A run trained on wgpu, its checkpoint loaded on Flex: the same parameters, bit for bit;
    // and the run resumes on Flex to its budget.
    let tmp = tempfile::tempdir().unwrap();
    let mut short = config.clone();
    short.steps = 3;
    short.val_every = 3;
    let options = |device: &str, resume: bool, steps: Option<usize>| RunOptions {
        run_dir: tmp.path().join("run"),
        resume,
        steps,
        stop_after: None,
        progress: false,
        devices: TrainDevice::parse(device).unwrap().into(),
    };
    let trained = train(&short, &data, &options("wgpu", false, None)).unwrap();
    assert_eq!(trained.state.step, 3);
    let loaded = load_checkpoint(&trained.checkpoint, &Device::flex().autodiff()).unwrap();
    assert_eq!(
        all_params(&trained.model),
        all_params(&loaded.model),
        "the checkpoint changed on its way to flex"
    );
    let resumed = train(&short, &data, &options("flex", true, Some(5))).unwrap();
    assert_eq!(resumed.state.step, 5);
    assert_eq!(resumed.state.validations.first().map(|v| v.step), Some(3));
}

/// Every parameter gradient of `model` in `grads`, in module order, as `f32` (the dtype is
/// asserted: the master weights' gradients are `f32` whatever the compute precision).
fn gradients_of(model: &TrainModel, grads: &GradientsParams) -> Vec<f32> {
    struct Flatten<'a>(&'a GradientsParams, Vec<f32>);
    impl ModuleVisitor for Flatten<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.0.get::<D>(param.id) {
                assert_eq!(g.dtype(), DType::F32, "a gradient of {:?}", param.id);
                self.1.extend(g.into_data().iter::<f32>());
            }
        }
    }
    let mut f = Flatten(grads, Vec::new());
    model.visit(&mut f);
    assert!(f.1.len() > 1000, "{} gradient values", f.1.len());
    f.1
}

fn cosine(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let dot: f64 = a.iter().zip(b).map(|(x, y)| f64::from(*x) * f64::from(*y)).sum();
    let norm = |v: &[f32]| v.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
    dot / (norm(a) * norm(b))
}

#[test]
fn mixed_precision_computes_on_wgpu_as_on_flex_or_is_refused_by_name() {
    let config = config();
    let data = dataset(&config);
    let loss = config.effective_loss().init();
    let samples: Vec<&PreparedSample> = data.train.iter().take(2).collect();
    let gpu = wgpu();
    for precision in [Precision::F16, Precision::Bf16] {
        match precision.check_device(&gpu, "wgpu") {
            Err(e) => {
                let message = e.to_string();
                println!("{}: refused on this adapter: {message}", precision.name());
                assert!(
                    message.contains("does not compute in") && message.contains("--precision f32"),
                    "{message}"
                );
            }
            Ok(()) => {
                // The loss and its gradient in `precision` (one forward and backward: each new
                // dtype costs lavapipe its own shader compilations and autotuning).
                let run = |device: Device| {
                    let device = device.autodiff();
                    let mut model = TrainModel::init(&config, &device).unwrap();
                    model.precision = precision;
                    let batch = Batch::new(&samples, &data.layout, &device).unwrap();
                    let total = forward_loss(&model, &batch, &loss).unwrap().total;
                    let value = total.clone().into_scalar::<f32>();
                    let grads = GradientsParams::from_grads(total.backward(), &model);
                    (value, gradients_of(&model, &grads))
                };
                let ((lf, gf), (lg, gg)) = (run(Device::flex()), run(wgpu()));
                let cos = cosine(&gf, &gg);
                println!(
                    "{}: loss flex {lf}, wgpu {lg}; gradient cosine {cos:.5} over {} values",
                    precision.name(),
                    gf.len()
                );
                assert!(
                    (lf - lg).abs() <= 1e-2 * lf.abs(),
                    "{}: loss flex {lf} vs wgpu {lg}",
                    precision.name()
                );
                assert!(
                    gg.iter().all(|v| v.is_finite()),
                    "{}: a gradient on wgpu is not finite",
                    precision.name()
                );
                // Measured over lavapipe: f16 loss 214.104 against Flex's 214.579 (2.2e-3),
                // gradient cosine 0.930 (the two backends round f16 differently; Flex's f16
                // gradient against its own f32 one: 0.992); bf16 refused (WGSL has no bf16).
                assert!(cos >= 0.8, "{}: gradient cosine {cos} between flex and wgpu", precision.name());
            }
        }
    }
}

#[test]
fn a_wgpu_device_that_does_not_exist_is_a_typed_error() {
    let err = TrainDevice::parse("wgpu:7").unwrap().open().expect_err("a ninth discrete GPU opened");
    assert_eq!(err.code(), lidar2map::ErrorCode::InvalidArgument);
    let m = err.to_string();
    println!("{m}");
    assert!(m.contains("wgpu:7") && m.contains("did not start") && m.contains("vulkaninfo"), "{m}");
}
