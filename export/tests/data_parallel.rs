//! Data-parallel training (`--devices`) on two Flex replicas, the backend CI runs twice: one
//! step of 2 devices x batch b against one device with batch 2b, the gradient of distinct shards
//! against the shard-weighted gradients of one device, and the loop with two replicas resumed
//! on one device.

mod common;

use common::{all_params, config, dataset};
use lidar2map_export::burn::module::{Module, ModuleVisitor, Param};
use lidar2map_export::burn::optim::GradientsParams;
use lidar2map_export::burn::prelude::Device;
use lidar2map_export::burn::tensor::Tensor;
use lidar2map_export::train::checkpoint::load_checkpoint;
use lidar2map_export::train::step::{forward_loss, optimizer, Batch};
use lidar2map_export::train::{
    train, PreparedSample, PreparedSet, Replicas, RunOptions, TrainDevice, TrainDevices, TrainModel,
};

fn flex() -> Device {
    Device::flex().autodiff()
}

fn two_flex() -> Replicas {
    Replicas::on(TrainDevices::new(vec![TrainDevice::FLEX; 2]).unwrap(), vec![flex(), flex()]).unwrap()
}

/// The gradient of the mean loss of `samples` as one batch on one device.
fn one_device(model: &TrainModel, data: &PreparedSet, samples: &[&PreparedSample]) -> GradientsParams {
    let loss = config().effective_loss().init();
    let batch = Batch::new(samples, &data.layout, &flex()).unwrap();
    let terms = forward_loss(model, &batch, &loss).unwrap();
    GradientsParams::from_grads(terms.total.backward(), model)
}

/// Compares, parameter by parameter, `got` with `sum_i weight_i * reference_i`.
struct Compare<'a> {
    reference: Vec<(&'a GradientsParams, f32)>,
    got: &'a GradientsParams,
    /// Per parameter: (largest reference magnitude, largest difference).
    seen: Vec<(f32, f32)>,
    /// Per float of the modules, in [`all_params`] order: the reference gradient and its
    /// parameter's largest difference (infinite for a tensor without gradient).
    elements: Vec<(f32, f32)>,
}

impl ModuleVisitor for Compare<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let host =
            |g: &GradientsParams| g.get::<D>(param.id).map(|t| t.into_data().try_into_vec::<f32>().unwrap());
        let got = host(self.got);
        let mut want: Option<Vec<f32>> = None;
        for (g, w) in &self.reference {
            if let Some(v) = host(g) {
                let acc = want.get_or_insert_with(|| vec![0.0; v.len()]);
                acc.iter_mut().zip(&v).for_each(|(a, b)| *a += w * b);
            }
        }
        match (want, got) {
            (None, None) => {
                let len: usize = param.val().dims().iter().product();
                self.elements.extend(std::iter::repeat_n((0.0, f32::INFINITY), len));
            }
            (Some(want), Some(got)) => {
                let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
                let diff = want.iter().zip(&got).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
                self.seen.push((scale, diff));
                self.elements.extend(want.iter().map(|&v| (v, diff)));
            }
            (want, got) => panic!(
                "parameter {:?} has a gradient on one side only (reference {}, data-parallel {})",
                param.id,
                want.is_some(),
                got.is_some()
            ),
        }
    }
}

/// The largest difference of a parameter's gradient relative to that parameter's largest
/// reference magnitude, floored at 1e-3 of the model's largest: a gradient that is pure
/// cancellation (a bias before a batch norm, ideally 0) is judged against the model's scale.
fn compare(
    model: &TrainModel,
    reference: Vec<(&GradientsParams, f32)>,
    got: &GradientsParams,
) -> (usize, f32) {
    let (params, worst, _) = compare_elements(model, reference, got);
    (params, worst)
}

/// [`compare`], with the per-float (reference gradient, its parameter's difference).
fn compare_elements(
    model: &TrainModel,
    reference: Vec<(&GradientsParams, f32)>,
    got: &GradientsParams,
) -> (usize, f32, Vec<(f32, f32)>) {
    let mut c = Compare { reference, got, seen: Vec::new(), elements: Vec::new() };
    model.visit(&mut c);
    let global = c.seen.iter().fold(0f32, |m, s| m.max(s.0));
    let worst =
        c.seen.iter().map(|&(scale, diff)| diff / scale.max(1e-3 * global).max(1e-30)).fold(0f32, f32::max);
    let abs = c.seen.iter().fold(0f32, |m, s| m.max(s.1));
    println!(
        "{} parameters (largest gradient {global:.3e}): max relative difference {worst:.3e}, absolute {abs:.3e}",
        c.seen.len()
    );
    (c.seen.len(), worst, c.elements)
}

#[test]
fn two_devices_of_batch_b_equal_one_device_of_batch_2b() {
    let config = config();
    let data = dataset(&config);
    let model = TrainModel::init(&config, &flex()).unwrap();
    let loss = config.effective_loss().init();
    // The same frames on both replicas: every per-batch statistic (batch norm, the Lovász term
    // pooled over the batch) of a shard equals the whole batch's, so the identity is exact.
    let whole: Vec<&PreparedSample> = vec![&data.train[0], &data.train[0]];
    let single = one_device(&model, &data, &whole);
    let replicas = two_flex();
    let shards = replicas.batches(&whole, &data.layout).unwrap();
    assert_eq!(shards.iter().map(|b| b.size).collect::<Vec<_>>(), vec![1, 1]);
    let (parallel, losses, _) = replicas.gradients(&model, &shards, &loss).unwrap();
    let (params, worst, elements) = compare_elements(&model, vec![(&single, 1.0)], &parallel);
    assert!(params > 50, "only {params} parameters compared");
    assert!(worst <= 1e-4, "2 x batch 1 differs from 1 x batch 2 by {worst:e} (relative)");
    let batch = Batch::new(&whole, &data.layout, &flex()).unwrap();
    let one = lidar2map_export::train::step::StepLosses::read(&forward_loss(&model, &batch, &loss).unwrap());
    assert!((losses.total - one.total).abs() <= 1e-4 * one.total.abs(), "{losses:?} vs {one:?}");
    assert!(losses.logit_kd.is_some() && losses.feature_kd.is_some(), "{losses:?}");

    // One whole step each: the parameters after Adam agree as well. Adam's first step moves
    // every weight by about the learning rate times the sign of its gradient, so a weight whose
    // gradient is below the rounding noise (a bias before a batch norm, ideally 0) may move
    // either way: those are left out, every weight with a gradient 100x its noise is compared.
    let lr = config.optim.learning_rate;
    let (mut opt_a, mut opt_b) = (optimizer(&config), optimizer(&config));
    let single_step =
        replicas_of_one().step(model.clone(), &mut opt_a, &[batch], &loss, lr, false).unwrap().0;
    let parallel_step = replicas.step(model.clone(), &mut opt_b, &shards, &loss, lr, false).unwrap().0;
    let (a, b, before) = (all_params(&single_step), all_params(&parallel_step), all_params(&model));
    assert_eq!((a.len(), b.len()), (elements.len(), elements.len()));
    let (mut compared, mut diff) = (0usize, 0f32);
    for (i, &(g, noise)) in elements.iter().enumerate() {
        if g.abs() > 100.0 * noise {
            compared += 1;
            diff = diff.max((a[i] - b[i]).abs());
        }
    }
    println!("parameters after one step: {compared} of {} compared, max |diff| {diff:.3e}", a.len());
    assert!(compared > a.len() / 2, "only {compared} of {} weights compared", a.len());
    assert!(diff <= 1e-5, "parameters after one step differ by {diff}");
    assert_ne!(a, before, "the step changed nothing");
}

fn replicas_of_one() -> Replicas {
    Replicas::on(TrainDevices::default(), vec![flex()]).unwrap()
}

#[test]
fn distinct_shards_give_the_shard_weighted_gradient() {
    let config = config();
    let data = dataset(&config);
    let model = TrainModel::init(&config, &flex()).unwrap();
    let loss = config.effective_loss().init();
    // Three frames over two replicas: shards of 2 and 1, weighted 2/3 and 1/3.
    let frames: Vec<&PreparedSample> = data.train.iter().take(3).collect();
    let first = one_device(&model, &data, &frames[..2]);
    let second = one_device(&model, &data, &frames[2..]);
    let replicas = two_flex();
    let shards = replicas.batches(&frames, &data.layout).unwrap();
    assert_eq!(shards.iter().map(|b| b.size).collect::<Vec<_>>(), vec![2, 1]);
    let (parallel, _, _) = replicas.gradients(&model, &shards, &loss).unwrap();
    let (_, worst) = compare(&model, vec![(&first, 2.0 / 3.0), (&second, 1.0 / 3.0)], &parallel);
    // Scaling each shard's loss before its backward rounds differently from scaling its
    // gradient after: a few 1e-4 at most, while a shard routed wrong or weighted wrong is off by
    // O(1) (0.7 to 7 when tried).
    assert!(worst <= 1e-3, "the data-parallel gradient is not the shard-weighted one: {worst:e}");
    // Against one batch of all three: only batch norm's and the Lovász term's per-shard
    // statistics differ (printed for the record; not an identity).
    let whole = one_device(&model, &data, &frames);
    let (_, gap) = compare(&model, vec![(&whole, 1.0)], &parallel);
    println!("distinct shards vs one batch of 3 (per-shard batch statistics): {gap:.3e}");
    assert!(gap > worst, "distinct shards should differ from one batch by their batch statistics");
}

#[test]
fn the_loop_trains_on_two_replicas_and_resumes_on_one() {
    let mut config = config();
    config.steps = 3;
    config.val_every = 3;
    let data = dataset(&config);
    let tmp = tempfile::tempdir().unwrap();
    let options = |devices: TrainDevices, steps: Option<usize>, resume: bool| RunOptions {
        run_dir: tmp.path().join("run"),
        resume,
        steps,
        stop_after: None,
        progress: false,
        devices,
    };
    let two = TrainDevices::parse("flex,flex").unwrap();
    let trained = train(&config, &data, &options(two, None, false)).unwrap();
    assert_eq!(trained.state.step, 3);
    let initial = TrainModel::init(&config, &flex()).unwrap();
    assert_ne!(all_params(&trained.model), all_params(&initial));
    let loaded = load_checkpoint(&trained.checkpoint, &flex()).unwrap();
    assert_eq!(all_params(&trained.model), all_params(&loaded.model));
    let resumed = train(&config, &data, &options(TrainDevices::default(), Some(4), true)).unwrap();
    assert_eq!(resumed.state.step, 4);
    let csv = std::fs::read_to_string(tmp.path().join("run/losses.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5, "{csv}");
    // The batch of the configuration (2) cannot be split over three replicas.
    let three = TrainDevices::parse("flex,flex,flex").unwrap();
    let e = train(&config, &data, &options(three, None, false)).unwrap_err().to_string();
    assert!(e.contains("cannot be split over 3 devices"), "{e}");
}
