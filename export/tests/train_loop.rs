//! The training loop on a tiny generated dataset (a 16 x 32 grid, a one-camera teacher, the
//! full distillation): the loss decreases, the run writes its CSV, plots, metrics and
//! checkpoints, and an interrupted run resumed from its checkpoint ends in exactly the state
//! of an uninterrupted one.

mod common;

use common::{all_params, config, dataset};
use lidar2map_export::train::checkpoint::{load_checkpoint, load_student};
use lidar2map_export::train::run::train_device;
use lidar2map_export::train::step::{optimizer, train_step, Batch};
use lidar2map_export::train::{train, PreparedSample, RunOptions, TrainModel};

fn options(dir: &std::path::Path, resume: bool, stop_after: Option<usize>) -> RunOptions {
    RunOptions {
        run_dir: dir.to_path_buf(),
        resume,
        steps: None,
        stop_after,
        progress: false,
        devices: Default::default(),
    }
}

fn losses(dir: &std::path::Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("losses.csv")).unwrap().lines().skip(1).map(str::to_string).collect()
}

fn classifier_weights(model: &lidar2map_export::model::Student) -> Vec<f32> {
    model.fpd.classifier.weight.val().into_data().try_into_vec::<f32>().unwrap()
}

#[test]
fn loss_decreases_and_resume_reproduces_the_uninterrupted_run() {
    let config = config();
    let data = dataset(&config);
    let tmp = tempfile::tempdir().unwrap();

    // Uninterrupted run.
    let full_dir = tmp.path().join("full");
    let full = train(&config, &data, &options(&full_dir, false, None)).unwrap();
    assert_eq!(full.state.step, 24);
    let rows = losses(&full_dir);
    assert_eq!(rows.len(), 24);
    let total = |r: &String| r.split(',').nth(2).unwrap().parse::<f64>().unwrap();
    let first: f64 = rows[..4].iter().map(total).sum::<f64>() / 4.0;
    let last: f64 = rows[20..].iter().map(total).sum::<f64>() / 4.0;
    println!("mean total loss: first 4 steps {first:.4}, last 4 steps {last:.4}");
    assert!(last < 0.8 * first, "loss did not decrease: {first} -> {last}");
    let seg = |r: &String| r.split(',').nth(3).unwrap().parse::<f64>().unwrap();
    let (seg_first, seg_last) =
        (rows[..4].iter().map(seg).sum::<f64>(), rows[20..].iter().map(seg).sum::<f64>());
    assert!(
        seg_last < 0.95 * seg_first,
        "student segmentation loss did not decrease: {seg_first} -> {seg_last}"
    );
    // Every distillation term was computed.
    assert!(rows.iter().all(|r| r.split(',').skip(2).all(|c| c.parse::<f64>().is_ok())), "{}", rows[0]);
    for f in ["loss.png", "miou.png", "metrics.json", "train.config.json", "checkpoints/latest"] {
        assert!(full_dir.join(f).is_file(), "{f} missing");
    }
    assert_eq!(full.state.validations.iter().map(|v| v.step).collect::<Vec<_>>(), vec![12, 24]);

    // Interrupted after 9 steps: the checkpoint holds exactly the in-memory state.
    let split_dir = tmp.path().join("split");
    let part = train(&config, &data, &options(&split_dir, false, Some(9))).unwrap();
    assert_eq!(part.state.step, 9);
    let ckpt_dir = split_dir.join("checkpoints/step-000009");
    let device = train_device();
    let ckpt = load_checkpoint(&ckpt_dir, &device).unwrap();
    assert_eq!((ckpt.state.step, ckpt.state.total_steps), (9, 24));
    let miou = |s: &lidar2map_export::train::checkpoint::LoopState| {
        s.validations.iter().map(|v| v.report.miou).collect::<Vec<_>>()
    };
    // serde_json's default float parsing may differ from the written value in the last ulp.
    let (a, b) = (miou(&ckpt.state), miou(&part.state));
    assert!(a.len() == b.len() && a.iter().zip(&b).all(|(x, y)| (x - y).abs() <= 1e-12), "{a:?} vs {b:?}");
    let (saved, loaded) = (all_params(&part.model), all_params(&ckpt.model));
    assert!(saved.len() > 10_000 && saved == loaded, "parameters changed in the checkpoint round trip");

    // One more step from the checkpoint equals one more step from memory (up to float
    // summation order), and differs from a step with a fresh Adam state.
    let loss = config.effective_loss().init();
    let samples: Vec<&PreparedSample> = data.train.iter().take(2).collect();
    let batch = Batch::new(&samples, &data.layout, &device).unwrap();
    let mut memory_optim = part.optim.clone();
    let (from_memory, l_memory) =
        train_step(part.model.clone(), &mut memory_optim, &batch, &loss, 1e-3).unwrap();
    let mut loaded_optim = ckpt.optim.clone();
    let (from_ckpt, l_ckpt) = train_step(ckpt.model.clone(), &mut loaded_optim, &batch, &loss, 1e-3).unwrap();
    let mut fresh_optim = optimizer(&config);
    let (from_fresh, _) = train_step(ckpt.model, &mut fresh_optim, &batch, &loss, 1e-3).unwrap();
    assert!(
        (l_memory.total - l_ckpt.total).abs() <= 1e-4 * l_memory.total.abs(),
        "{l_memory:?} vs {l_ckpt:?}"
    );
    let diff = |a: &TrainModel, b: &TrainModel| {
        classifier_weights(&a.student)
            .iter()
            .zip(classifier_weights(&b.student))
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max)
    };
    let (restored, fresh) = (diff(&from_memory, &from_ckpt), diff(&from_memory, &from_fresh));
    println!("after one step: restored optimiser differs by {restored:e}, a fresh one by {fresh:e}");
    assert!(restored < 1e-5 && fresh > 20.0 * restored.max(1e-7), "restored {restored}, fresh {fresh}");

    // Resuming continues to the budget: the CSV keeps the first 9 rows and gains the rest.
    let first_rows = losses(&split_dir);
    let mut changed = config.clone();
    changed.seed = 1; // ignored on resume: the checkpoint's configuration wins
    let resumed = train(&changed, &data, &options(&split_dir, true, None)).unwrap();
    assert_eq!(resumed.state.step, 24);
    assert_eq!(resumed.config.seed, config.seed);
    let resumed_rows = losses(&split_dir);
    assert_eq!(resumed_rows.len(), 24);
    assert_eq!(resumed_rows[..9], first_rows[..9]);
    assert_eq!(resumed.state.validations.iter().map(|v| v.step).collect::<Vec<_>>(), vec![9, 12, 24]);
    let resumed_last: f64 = resumed_rows[20..].iter().map(total).sum::<f64>() / 4.0;
    assert!(resumed_last < 0.8 * first, "resumed run did not keep learning: {first} -> {resumed_last}");

    // The exporter's entry point reads the student back from the run.
    let (saved_config, student, id) = load_student(&full_dir).unwrap();
    assert_eq!(serde_json::to_string(&saved_config).unwrap(), serde_json::to_string(&config).unwrap());
    assert_eq!(classifier_weights(&student), classifier_weights(&full.model.student));
    assert!(id.contains("step24"), "{id}");
}
