//! Feeding the device: batches assembled on the host by a worker thread ahead of the step.
//!
//! A training step's data is two parts: the host work (each frame checked against the layout,
//! every frame's points concatenated with their cell index moved to the frame's slot, labels
//! widened, camera images normalised to `(v / 255 - 0.5) / 0.25`, the frustum cells widened)
//! and the upload of the result to the device. [`HostBatch`] is the first part and
//! [`HostBatch::upload`] the second; [`Batch::new`] is both in a row.
//!
//! [`Prefetch`] runs the host part of the coming steps on a worker thread, up to `depth` steps
//! ahead, while the device trains on the current one: the frames of each step are the ones
//! [`batch_indices`] picks (the same as without prefetching), split into the replicas' shards,
//! and the frames of a batch are converted in parallel on rayon's pool. The training thread
//! only uploads. Dropping the [`Prefetch`] (a run stopped early, an error) stops the worker at
//! its next batch; the scope it was spawned in joins it.
//!
//! Burn uploads from ordinary host memory; page-locked ("pinned") staging is up to the backend
//! (CubeCL's CUDA runtime stages uploads itself), so none is allocated here.

use std::ops::Range;
use std::sync::mpsc::{sync_channel, Receiver};
use std::thread::Scope;
use std::time::{Duration, Instant};

use burn::prelude::*;
use burn::tensor::DType;
use lidar2map::{Error, Result};
use rayon::prelude::*;

use crate::teacher::SplatIndex;

use super::dataset::{PreparedSample, SampleLayout};
use super::run::batch_indices;
use super::step::Batch;

/// How many steps the data loader assembles ahead of the one training.
pub const PREFETCH_STEPS: usize = 2;

/// A batch assembled on the host, ready to upload (see [`HostBatch::upload`]).
#[derive(Clone, Debug, PartialEq)]
pub struct HostBatch {
    layout: SampleLayout,
    size: usize,
    /// `[N * 15]`, every frame's point features.
    point_features: Vec<f32>,
    /// `[N]`, `frame * rows * cols + cell`.
    cell_index: Vec<i64>,
    /// `[B * rows * cols]`.
    labels: Vec<i64>,
    /// `[B * cameras * 3 * H * W]`, normalised (empty without cameras).
    images: Vec<f32>,
    /// Per frame, its frustum cells (empty without cameras).
    splat_cells: Vec<Vec<u32>>,
}

/// One frame's converted parts.
struct FramePart {
    cell_index: Vec<i64>,
    labels: Vec<i64>,
    images: Vec<f32>,
}

impl HostBatch {
    /// Checks `samples` against `layout` and converts them, the frames in parallel.
    pub fn assemble(samples: &[&PreparedSample], layout: &SampleLayout) -> Result<Self> {
        if samples.is_empty() {
            return Err(Error::InvalidArgument("batch: no sample".into()));
        }
        let cells = (layout.rows * layout.cols) as i64;
        let parts = samples
            .par_iter()
            .enumerate()
            .map(|(b, s)| {
                layout.check(s)?;
                let offset = b as i64 * cells;
                Ok(FramePart {
                    cell_index: s.cell_index.iter().map(|&c| c + offset).collect(),
                    labels: s.labels.iter().map(|&l| i64::from(l)).collect(),
                    images: s.images.iter().map(|&v| (f32::from(v) / 255.0 - 0.5) / 0.25).collect(),
                })
            })
            .collect::<Result<Vec<FramePart>>>()?;
        let points: usize = samples.iter().map(|s| s.point_features.len()).sum();
        let mut point_features = Vec::with_capacity(points);
        for s in samples {
            point_features.extend_from_slice(&s.point_features);
        }
        let (mut cell_index, mut labels, mut images) = (Vec::new(), Vec::new(), Vec::new());
        for p in parts {
            cell_index.extend(p.cell_index);
            labels.extend(p.labels);
            images.extend(p.images);
        }
        let splat_cells = if layout.cameras > 0 {
            samples.iter().map(|s| s.splat_cells.clone()).collect()
        } else {
            Vec::new()
        };
        Ok(HostBatch {
            layout: layout.clone(),
            size: samples.len(),
            point_features,
            cell_index,
            labels,
            images,
            splat_cells,
        })
    }

    /// Number of frames.
    pub fn size(&self) -> usize {
        self.size
    }

    /// The batch on `device`.
    ///
    /// # Shapes
    /// See [`Batch`]: points `[N, 15]` and `[N, 1]`, labels `[B, rows, cols]`, images
    /// `[B, cameras, 3, H, W]`.
    pub fn upload(self, device: &Device) -> Batch {
        let HostBatch { layout, size: b, point_features, cell_index, labels, images, splat_cells } = self;
        let n = cell_index.len();
        let [h, w] = layout.image_size;
        let images = (layout.cameras > 0)
            .then(|| Tensor::<5>::from_data(TensorData::new(images, [b, layout.cameras, 3, h, w]), device));
        let splat = splat_cells
            .into_iter()
            .map(|cells| {
                let as_i64: Vec<i64> = cells.iter().map(|&c| i64::from(c)).collect();
                let len = as_i64.len();
                SplatIndex {
                    num_cameras: layout.cameras,
                    depth_bins: layout.depth_bins,
                    feature_size: layout.feature_size,
                    rows: layout.rows,
                    cols: layout.cols,
                    cell_of_point: cells,
                    index: Tensor::from_data(TensorData::new(as_i64, [len]), device),
                }
            })
            .collect();
        Batch {
            size: b,
            point_features: Tensor::from_data(TensorData::new(point_features, [n, 15]), device),
            cell_index: Tensor::from_data(TensorData::new(cell_index, [n, 1]), (device, DType::I64)),
            labels: Tensor::from_data(
                TensorData::new(labels, [b, layout.rows, layout.cols]),
                (device, DType::I64),
            ),
            images,
            splat,
        }
    }
}

/// The host batches of one step, one per shard, and the worker's time assembling them.
#[derive(Debug)]
pub struct StepData {
    /// The step these frames are for.
    pub step: usize,
    /// One batch per shard (per replica), in device order.
    pub shards: Vec<HostBatch>,
    /// The worker's time on this step (overlapped with training).
    pub assembly: Duration,
}

/// What to load: the frames of steps `steps` as [`batch_indices`] picks them.
#[derive(Clone, Debug)]
pub struct LoadPlan<'a> {
    /// The training frames.
    pub frames: &'a [PreparedSample],
    /// Their layout.
    pub layout: &'a SampleLayout,
    /// The run's seed (the epoch permutations).
    pub seed: u64,
    /// Frames per step.
    pub batch_size: usize,
    /// The steps, in order.
    pub steps: Range<usize>,
    /// The frame ranges of the shards of a batch (one per replica).
    pub shards: &'a [Range<usize>],
}

impl LoadPlan<'_> {
    /// The host batches of `step`.
    pub fn load(&self, step: usize) -> Result<StepData> {
        let start = Instant::now();
        let picks = batch_indices(self.seed, step, self.batch_size, self.frames.len());
        let samples: Vec<&PreparedSample> = picks.iter().filter_map(|&i| self.frames.get(i)).collect();
        let shards = self
            .shards
            .iter()
            .map(|range| {
                let frames = samples.get(range.clone()).ok_or_else(|| {
                    Error::InvalidArgument(format!(
                        "data loader: shard {range:?} outside the batch of {} frames",
                        samples.len()
                    ))
                })?;
                HostBatch::assemble(frames, self.layout)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(StepData { step, shards, assembly: start.elapsed() })
    }
}

/// Host batches assembled ahead by a worker thread (see the [module docs](self)).
#[derive(Debug)]
pub struct Prefetch {
    next: usize,
    end: usize,
    rx: Receiver<Result<StepData>>,
}

impl Prefetch {
    /// Spawns the worker in `scope`, at most `depth` (at least 1) steps ahead of the consumer.
    pub fn spawn<'scope, 'env: 'scope>(
        scope: &'scope Scope<'scope, 'env>,
        plan: LoadPlan<'env>,
        depth: usize,
    ) -> Self {
        let (tx, rx) = sync_channel(depth.max(1));
        let steps = plan.steps.clone();
        scope.spawn(move || {
            for step in plan.steps.clone() {
                let data = plan.load(step);
                let failed = data.is_err();
                // The receiver is gone: the run stopped, nothing more to load.
                if tx.send(data).is_err() || failed {
                    return;
                }
            }
        });
        Prefetch { next: steps.start, end: steps.end, rx }
    }

    /// The host batches of the next step (waiting for the worker if it is not ahead).
    pub fn next_step(&mut self) -> Result<StepData> {
        if self.next >= self.end {
            return Err(Error::InvalidArgument(format!(
                "data loader: step {} asked for, the plan ends at {}",
                self.next, self.end
            )));
        }
        let data = self.rx.recv().map_err(|_| {
            Error::Internal(format!("data loader: the worker stopped before step {}", self.next))
        })??;
        if data.step != self.next {
            return Err(Error::Internal(format!(
                "data loader: step {} delivered for step {}",
                data.step, self.next
            )));
        }
        self.next += 1;
        Ok(data)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> SampleLayout {
        SampleLayout {
            rows: 2,
            cols: 3,
            classes: 4,
            cameras: 1,
            image_size: [1, 2],
            depth_bins: 2,
            feature_size: [1, 1],
        }
    }

    /// Frame `i`: `i % 3 + 1` points whose features are all `i`, in cells `i % 6, ...`.
    fn frame(i: usize) -> PreparedSample {
        let n = i % 3 + 1;
        PreparedSample {
            scene: "s".into(),
            token: format!("frame-{i}"),
            point_features: vec![i as f32; n * 15],
            cell_index: (0..n).map(|k| ((i + k) % 6) as i64).collect(),
            labels: (0..6).map(|c| ((i + c) % 4) as u8).collect(),
            images: (0..6).map(|v| (i * 10 + v) as u8).collect(),
            splat_cells: vec![i as u32, 6],
        }
    }

    #[test]
    fn assembly_moves_cells_to_each_frames_slot_and_normalises_images() {
        let frames = [frame(4), frame(2)];
        let host = HostBatch::assemble(&[&frames[0], &frames[1]], &layout()).unwrap();
        assert_eq!(host.size(), 2);
        // Frame 4: 2 points in cells 4, 5; frame 2: 3 points in cells 2, 3, 4, moved by 6.
        assert_eq!(host.cell_index, vec![4, 5, 8, 9, 10]);
        assert_eq!(host.point_features.len(), 5 * 15);
        assert!(host.point_features[..30].iter().all(|&v| v == 4.0));
        assert!(host.point_features[30..].iter().all(|&v| v == 2.0));
        assert_eq!(host.labels, vec![0, 1, 2, 3, 0, 1, 2, 3, 0, 1, 2, 3]);
        assert_eq!(host.images[0], (40.0 / 255.0 - 0.5) / 0.25);
        assert_eq!(host.images[6], (20.0 / 255.0 - 0.5) / 0.25);
        assert_eq!(host.splat_cells, vec![vec![4, 6], vec![2, 6]]);

        let batch = host.upload(&Device::flex());
        assert_eq!(batch.point_features.dims(), [5, 15]);
        assert_eq!(batch.cell_index.dims(), [5, 1]);
        assert_eq!(batch.labels.dims(), [2, 2, 3]);
        assert_eq!(batch.images.as_ref().map(|t| t.dims()), Some([2, 1, 3, 1, 2]));
        assert_eq!(batch.splat.len(), 2);
        assert_eq!(
            batch.splat[1].index.clone().into_data().convert::<i64>().try_to_vec::<i64>().unwrap(),
            vec![2, 6]
        );
        assert_eq!(batch.splat[1].cell_of_point, vec![2, 6]);
    }

    fn plan<'a>(
        frames: &'a [PreparedSample],
        layout: &'a SampleLayout,
        shards: &'a [Range<usize>],
    ) -> LoadPlan<'a> {
        LoadPlan { frames, layout, seed: 9, batch_size: 3, steps: 0..12, shards }
    }

    #[test]
    fn the_loader_delivers_every_step_in_order_with_the_frames_batch_indices_picks() {
        let frames: Vec<PreparedSample> = (0..7).map(frame).collect();
        let (layout, shards) = (layout(), [0..2, 2..3]);
        std::thread::scope(|scope| {
            let mut loader = Prefetch::spawn(scope, plan(&frames, &layout, &shards), 2);
            for step in 0..12 {
                let data = loader.next_step().unwrap();
                assert_eq!(data.step, step);
                let picks = batch_indices(9, step, 3, frames.len());
                // The first feature of each frame names it; shard 0 holds picks 0 and 1.
                let mut got = Vec::new();
                for shard in &data.shards {
                    let mut at = 0;
                    for _ in 0..shard.size() {
                        let i = shard.point_features[at] as usize;
                        got.push(i);
                        at += frames[i].point_features.len();
                    }
                }
                assert_eq!(got, picks, "step {step}");
                assert_eq!(data.shards.iter().map(HostBatch::size).collect::<Vec<_>>(), vec![2, 1]);
            }
            let past = loader.next_step().unwrap_err().to_string();
            assert!(past.contains("step 12 asked for, the plan ends at 12"), "{past}");
        });
    }

    #[test]
    fn a_bad_frame_fails_the_first_step_that_picks_it_and_no_earlier_one() {
        let mut frames: Vec<PreparedSample> = (0..7).map(frame).collect();
        frames[5].labels.pop();
        let (layout, shards) = (layout(), [Range { start: 0, end: 3 }]);
        let first_bad = (0..12).find(|&s| batch_indices(9, s, 3, 7).contains(&5)).unwrap();
        std::thread::scope(|scope| {
            let mut loader = Prefetch::spawn(scope, plan(&frames, &layout, &shards), 2);
            for _ in 0..first_bad {
                loader.next_step().unwrap();
            }
            let e = loader.next_step().unwrap_err().to_string();
            assert!(e.contains("prepared sample frame-5") && e.contains("5 labels, expected 6"), "{e}");
            // The worker stopped after the error.
            assert!(loader.next_step().unwrap_err().to_string().contains("worker stopped"));
        });
    }

    #[test]
    fn a_loader_dropped_early_lets_its_scope_end() {
        let frames: Vec<PreparedSample> = (0..7).map(frame).collect();
        let (layout, shards) = (layout(), [Range { start: 0, end: 3 }]);
        let mut plan = plan(&frames, &layout, &shards);
        plan.steps = 0..usize::MAX;
        // Joined at the end of the scope: this returns only if the worker stops when its
        // receiver is gone, long before its plan of usize::MAX steps.
        let first = std::thread::scope(|scope| {
            let mut loader = Prefetch::spawn(scope, plan, 1);
            loader.next_step().unwrap().step
        });
        assert_eq!(first, 0);
    }
}
