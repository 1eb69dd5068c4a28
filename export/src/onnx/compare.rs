//! Two exports of one student compared on prepared frames through the SDK's engine: how often
//! their labels agree, and each one's IoU against the ground truth (how an INT8 or FP16 file
//! is judged against the FP32 one).

use lidar2map::engine::Engine;
use lidar2map::local_map::LocalMap;
use lidar2map::metrics::{IouAccumulator, IouReport};
use lidar2map::{Error, Result};
use serde::Serialize;

use crate::train::PreparedSample;

/// The result of [`compare_engines`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PrecisionComparison {
    /// Frames compared.
    pub frames: usize,
    /// Fraction of cells, over all frames, where the two argmax labels are equal.
    pub label_agreement: f64,
    /// The reference's IoU against the frames' ground truth.
    pub reference: IouReport,
    /// The candidate's IoU against the frames' ground truth.
    pub candidate: IouReport,
}

/// Runs `reference` and `candidate` (two models of one grid and class list) on every sample.
///
/// # Errors
/// [`Error::InvalidArgument`] when the engines' grids or classes differ, or without samples;
/// the engines' errors.
pub fn compare_engines(
    reference: &Engine,
    candidate: &Engine,
    samples: &[PreparedSample],
) -> Result<PrecisionComparison> {
    let (a, b) = (reference.meta(), candidate.meta());
    if a.grid != b.grid || a.classes != b.classes {
        return Err(Error::InvalidArgument(format!(
            "comparing {} with {}: grids or classes differ",
            reference.model_path().display(),
            candidate.model_path().display()
        )));
    }
    if samples.is_empty() {
        return Err(Error::InvalidArgument("comparing precisions: no frames".into()));
    }
    let mut accumulators = [IouAccumulator::new(a.classes.len()), IouAccumulator::new(a.classes.len())];
    let (mut agree, mut cells) = (0u64, 0u64);
    for s in samples {
        let mut labels = Vec::with_capacity(2);
        for (engine, acc) in [reference, candidate].into_iter().zip(accumulators.iter_mut()) {
            let logits = engine.run_model_inputs(&s.point_features, &s.cell_index)?;
            let map = LocalMap::from_logits_vec(a.grid, a.classes.clone(), logits)?;
            acc.add(map.labels(), &s.labels, None)?;
            labels.push(map);
        }
        let (x, y) = (labels[0].labels(), labels[1].labels());
        agree += x.iter().zip(y).filter(|(p, q)| p == q).count() as u64;
        cells += x.len() as u64;
    }
    let [r, c] = accumulators.map(|acc| acc.report());
    Ok(PrecisionComparison {
        frames: samples.len(),
        label_agreement: agree as f64 / cells.max(1) as f64,
        reference: r,
        candidate: c,
    })
}
