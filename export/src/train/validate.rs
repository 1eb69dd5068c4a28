//! Validation: the student's (and the teacher's) argmax labels against the ground truth over
//! the whole validation set, with the SDK's reference [`IouAccumulator`].

use burn::module::Module;
use burn::prelude::*;
use lidar2map::metrics::{IouAccumulator, IouReport};
use lidar2map::{Error, Result};
use serde::{Deserialize, Serialize};

use crate::model::Student;

use super::dataset::{PreparedSample, SampleLayout};
use super::step::{Batch, TrainModel};

/// Validation result at one step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationMetrics {
    /// The training step after which it was measured.
    pub step: usize,
    /// Class names, background first.
    pub classes: Vec<String>,
    /// Per-class IoU, mIoU over the foreground classes, frames (the student's).
    pub report: IouReport,
    /// The same for the teacher (camera + LiDAR), where one trains.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teacher: Option<IouReport>,
}

/// Argmax class per cell of logits.
///
/// # Shapes
/// - `logits`: `[B, K, H, W]`
/// - output: `B` rasters of `H * W` class indices, row-major
pub fn argmax_labels(logits: Tensor<4>) -> Result<Vec<Vec<u8>>> {
    let [b, _, h, w] = logits.dims();
    let idx = logits
        .argmax(1)
        .into_data()
        .try_into_vec_as::<i64>()
        .map_err(|e| Error::Internal(format!("reading argmax: {e:?}")))?;
    Ok(idx.chunks(h * w).take(b).map(|c| c.iter().map(|&v| v.clamp(0, 255) as u8).collect()).collect())
}

/// Accumulates the student's IoU over `samples` (one frame at a time, in evaluation mode).
pub fn evaluate(
    student: &Student,
    samples: &[PreparedSample],
    layout: &SampleLayout,
    device: &Device,
) -> Result<IouReport> {
    let student = student.valid();
    let inner = device.clone().inner();
    let mut acc = IouAccumulator::new(layout.classes);
    let no_camera = SampleLayout { cameras: 0, ..layout.clone() };
    for s in samples {
        let plain = PreparedSample { images: Vec::new(), splat_cells: Vec::new(), ..s.clone() };
        let batch = Batch::new(&[&plain], &no_camera, &inner)?;
        let out = student.forward_with_features(batch.point_features, batch.cell_index, 1);
        for predicted in argmax_labels(out.logits)? {
            acc.add(&predicted, &s.labels, None)?;
        }
    }
    Ok(acc.report())
}

/// Accumulates the teacher's IoU over `samples` (one frame at a time, in evaluation mode, on
/// its LiDAR branch's pillar BEV map as in training: the student's, or a frozen teacher's own);
/// `None` without a teacher.
pub fn evaluate_teacher(
    model: &TrainModel,
    samples: &[PreparedSample],
    layout: &SampleLayout,
    device: &Device,
) -> Result<Option<IouReport>> {
    let Some((lidar, teacher)) = model.teacher_branch() else {
        return Ok(None);
    };
    let (student, teacher) = (lidar.valid(), teacher.valid());
    let inner = device.clone().inner();
    let mut acc = IouAccumulator::new(layout.classes);
    for s in samples {
        let batch = Batch::new(&[s], layout, &inner)?;
        let lidar = student.forward_with_features(batch.point_features, batch.cell_index, 1);
        let out = teacher.forward(lidar.fpd_input, batch.images, &batch.splat)?;
        for predicted in argmax_labels(out.decoded.logits)? {
            acc.add(&predicted, &s.labels, None)?;
        }
    }
    Ok(Some(acc.report()))
}
