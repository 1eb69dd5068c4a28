//! Mixed-precision training (`train --precision f16|bf16`) on Flex: the convolutions compute in
//! half precision (the loss moves, by rounding only), the gradients reach the `f32` master
//! weights as `f32` and point the same way as in `f32`, an update keeps every parameter `f32`,
//! and an `f16` step whose scaled gradients overflow is skipped with the loss scale halved.

mod common;

use common::{all_params, config, dataset};
use lidar2map_export::burn::module::{Module, ModuleVisitor, Param};
use lidar2map_export::burn::optim::GradientsParams;
use lidar2map_export::burn::prelude::Device;
use lidar2map_export::burn::tensor::{DType, Tensor};
use lidar2map_export::model::precision::{LossScale, Precision};
use lidar2map_export::train::step::{forward_loss, optimizer, train_step, Batch};
use lidar2map_export::train::{PreparedSample, TrainModel};

fn flex() -> Device {
    Device::flex().autodiff()
}

/// Every parameter gradient in module order, flattened, with the dtypes seen.
struct Flatten<'a> {
    grads: &'a GradientsParams,
    values: Vec<f32>,
    dtypes: Vec<DType>,
}

impl ModuleVisitor for Flatten<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            self.dtypes.push(g.dtype());
            self.values
                .extend(g.cast(lidar2map_export::burn::tensor::FloatDType::F32).into_data().iter::<f32>());
        }
    }
}

fn gradients(model: &TrainModel, batch: &Batch) -> (f32, Vec<f32>, Vec<DType>) {
    let loss = config().effective_loss().init();
    let terms = forward_loss(model, batch, &loss).unwrap();
    let total = terms.total.clone().into_scalar::<f32>();
    let grads = GradientsParams::from_grads(terms.total.backward(), model);
    let mut f = Flatten { grads: &grads, values: Vec::new(), dtypes: Vec::new() };
    model.visit(&mut f);
    (total, f.values, f.dtypes)
}

fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| f64::from(*x) * f64::from(*y)).sum();
    let norm = |v: &[f32]| v.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
    dot / (norm(a) * norm(b))
}

/// The trained weights (not the batch norms' running statistics, which every forward in
/// training mode moves, as in PyTorch's skipped AMP steps).
fn weights(model: &TrainModel) -> Vec<f32> {
    struct Weights(Vec<f32>);
    impl ModuleVisitor for Weights {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let value = param.val();
            if value.is_require_grad() {
                self.0.extend(value.into_data().iter::<f32>());
            }
        }
    }
    let mut w = Weights(Vec::new());
    model.visit(&mut w);
    w.0
}

fn param_dtypes(model: &TrainModel) -> Vec<DType> {
    struct Dtypes(Vec<DType>);
    impl ModuleVisitor for Dtypes {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.push(param.val().dtype());
        }
    }
    let mut d = Dtypes(Vec::new());
    model.visit(&mut d);
    d.0
}

#[test]
fn half_precision_convolutions_follow_f32_and_train_f32_master_weights() {
    let config = config();
    let data = dataset(&config);
    let samples: Vec<&PreparedSample> = vec![&data.train[0], &data.train[1]];
    let batch = Batch::new(&samples, &data.layout, &flex()).unwrap();
    let model = TrainModel::init(&config, &flex()).unwrap();
    assert_eq!(model.precision, Precision::F32, "f32 is the default");
    let (loss_f32, grad_f32, dtypes_f32) = gradients(&model, &batch);
    assert!(dtypes_f32.iter().all(|d| *d == DType::F32));

    // Measured on the tiny world: loss 5.9e-4 (f16) and 6.5e-3 (bf16) relative to f32's, the
    // gradient's cosine to f32's 0.992 (f16, 11-bit mantissa) and 0.77 (bf16, 8 bits: the
    // rounding of every convolution's backward compounds through the network into the pillar
    // encoder's gradient). The 20-step test below shows that both still train as f32 does.
    for (precision, loss_tolerance, min_cosine) in
        [(Precision::F16, 2e-3, 0.98), (Precision::Bf16, 2e-2, 0.6)]
    {
        let mut half = model.clone();
        half.precision = precision;
        let (loss, grad, dtypes) = gradients(&half, &batch);
        let relative = f64::from((loss - loss_f32).abs() / loss_f32.abs());
        let cos = cosine(&grad, &grad_f32);
        println!(
            "{}: loss {loss} vs f32 {loss_f32} (relative {relative:.2e}), gradient cosine {cos:.6}",
            precision.name()
        );
        // The convolutions really ran in half precision: the loss is not f32's to the bit...
        assert_ne!(loss, loss_f32, "{}: the loss is f32's exactly", precision.name());
        // ...and differs from it by rounding only.
        assert!(relative <= loss_tolerance, "{}: loss {loss} vs {loss_f32}", precision.name());
        assert_eq!(grad.len(), grad_f32.len());
        assert!(cos >= min_cosine, "{}: gradient cosine {cos} to f32's", precision.name());
        assert!(dtypes.iter().all(|d| *d == DType::F32), "{}: gradient dtypes {dtypes:?}", precision.name());

        // One update: finite, f32, and it moved the weights.
        // (At scale 1: the first steps at the initial scale may overflow in f16 and be
        // skipped, which the next test covers.)
        half.loss_scale = LossScale::with_factor(1.0);
        let mut optim = optimizer(&config);
        let (next, losses) =
            train_step(half.clone(), &mut optim, &batch, &config.effective_loss().init(), 1e-3).unwrap();
        assert!(losses.total.is_finite());
        assert!(
            param_dtypes(&next).iter().all(|d| *d == DType::F32),
            "{}: a parameter left f32",
            precision.name()
        );
        let (before, after) = (all_params(&half), all_params(&next));
        assert!(after.iter().all(|v| v.is_finite()));
        assert!(before != after, "{}: the step changed nothing", precision.name());
        assert_eq!(next.loss_scale.factor(), 1.0, "{}: a good step keeps the scale", precision.name());
    }
}

#[test]
fn twenty_mixed_precision_steps_train_as_f32_steps_do() {
    let config = config();
    let data = dataset(&config);
    let loss = config.effective_loss().init();
    let batches: Vec<Batch> = (0..3)
        .map(|k| {
            let samples: Vec<&PreparedSample> = vec![&data.train[2 * k], &data.train[2 * k + 1]];
            Batch::new(&samples, &data.layout, &flex()).unwrap()
        })
        .collect();
    let curve = |precision: Precision| -> Vec<f32> {
        let mut model = TrainModel::init(&config, &flex()).unwrap();
        model.precision = precision;
        let mut optim = optimizer(&config);
        (0..20)
            .map(|step| {
                let (next, losses) =
                    train_step(model.clone(), &mut optim, &batches[step % batches.len()], &loss, 3e-3)
                        .unwrap();
                model = next;
                losses.student_seg
            })
            .collect()
    };
    // Measured: the student loss falls from 2.28 to a last-four mean of 1.86 (f32), 1.91 (f16,
    // whose first steps overflowed at the initial loss scale and were skipped) and 1.87
    // (bf16).
    let tail = |c: &[f32]| c[c.len() - 4..].iter().sum::<f32>() / 4.0;
    let reference = curve(Precision::F32);
    for p in [Precision::F16, Precision::Bf16] {
        let c = curve(p);
        println!(
            "{}: student loss {c:?}\n  first {:.4}, last-4 mean {:.4} (f32 {:.4})",
            p.name(),
            c[0],
            tail(&c),
            tail(&reference)
        );
        assert!(c.iter().all(|v| v.is_finite()));
        assert!(tail(&c) < 0.92 * c[0], "{}: did not train: {c:?}", p.name());
        assert!(
            (tail(&c) - tail(&reference)).abs() <= 0.1 * tail(&reference),
            "{}: {c:?} against f32 {reference:?}",
            p.name()
        );
    }
}

#[test]
fn an_f16_step_whose_scaled_gradients_overflow_is_skipped_and_the_scale_halves() {
    let config = config();
    let data = dataset(&config);
    let samples: Vec<&PreparedSample> = vec![&data.train[0], &data.train[1]];
    let batch = Batch::new(&samples, &data.layout, &flex()).unwrap();
    let mut model = TrainModel::init(&config, &flex()).unwrap();
    model.precision = Precision::F16;
    // 1e12 times any gradient above 1e-7 leaves f16's range (65504) inside the convolutions.
    model.loss_scale = LossScale::with_factor(1e12);
    let mut optim = optimizer(&config);
    let loss = config.effective_loss().init();
    let before = weights(&model);
    assert!(before.len() > 1000, "{} weights", before.len());
    let (next, losses) = train_step(model, &mut optim, &batch, &loss, 1e-3).unwrap();
    assert!(losses.total.is_finite(), "the forward is unscaled: {losses:?}");
    assert_eq!(next.loss_scale.factor(), 5e11, "the scale halves");
    assert!(weights(&next) == before, "an overflowing step must not update");
    // The same model at a scale that does not overflow updates.
    let mut sane = next;
    sane.loss_scale = LossScale::with_factor(64.0);
    let (moved, _) = train_step(sane, &mut optim, &batch, &loss, 1e-3).unwrap();
    assert_eq!(moved.loss_scale.factor(), 64.0);
    assert!(weights(&moved) != before, "a step at scale 64 did not update");
}
