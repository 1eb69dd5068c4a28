//! Segmentation metrics, computed exactly as the reference does: per-class IoU on argmax labels
//! (no threshold), intersection and union summed over the whole evaluation set before dividing,
//! mIoU = mean over the foreground classes (1..classes; background excluded). No visibility mask.
//!
//! Used by training validation, the demo and the global-map evaluation alike.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Accumulates intersections and unions over many label rasters.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct IouAccumulator {
    intersection: Vec<u64>,
    union: Vec<u64>,
    /// Number of rasters added.
    pub frames: u64,
}

/// Per-class IoU and mIoU.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IouReport {
    /// IoU per class (index 0 = background); `None` where the union is empty.
    pub iou: Vec<Option<f64>>,
    /// Mean IoU over the foreground classes whose union is non-empty, in [0, 1].
    pub miou: f64,
    /// Rasters accumulated.
    pub frames: u64,
}

impl IouAccumulator {
    /// An accumulator for `classes` classes (including background).
    pub fn new(classes: usize) -> Self {
        IouAccumulator { intersection: vec![0; classes], union: vec![0; classes], frames: 0 }
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.intersection.len()
    }

    /// Adds one prediction / ground-truth pair of label rasters (class indices, same layout).
    /// Cells where `valid` is given and false are skipped (e.g. never observed in a global map).
    pub fn add(&mut self, predicted: &[u8], truth: &[u8], valid: Option<&[bool]>) -> Result<()> {
        if predicted.len() != truth.len() || valid.is_some_and(|v| v.len() != truth.len()) {
            return Err(Error::InvalidArgument(format!(
                "IoU: prediction has {} cells, ground truth {}{}",
                predicted.len(),
                truth.len(),
                valid.map(|v| format!(", mask {}", v.len())).unwrap_or_default()
            )));
        }
        let classes = self.classes();
        for (i, (&p, &t)) in predicted.iter().zip(truth).enumerate() {
            if valid.is_some_and(|v| !v[i]) {
                continue;
            }
            let (p, t) = (p as usize, t as usize);
            if p >= classes || t >= classes {
                return Err(Error::InvalidArgument(format!(
                    "IoU: cell {i} has class {} but there are {classes} classes",
                    p.max(t)
                )));
            }
            if p == t {
                self.intersection[p] += 1;
                self.union[p] += 1;
            } else {
                self.union[p] += 1;
                self.union[t] += 1;
            }
        }
        self.frames += 1;
        Ok(())
    }

    /// Adds another accumulator's counts.
    pub fn merge(&mut self, other: &IouAccumulator) -> Result<()> {
        if other.classes() != self.classes() {
            return Err(Error::InvalidArgument(format!(
                "IoU: cannot merge {} classes into {}",
                other.classes(),
                self.classes()
            )));
        }
        for c in 0..self.classes() {
            self.intersection[c] += other.intersection[c];
            self.union[c] += other.union[c];
        }
        self.frames += other.frames;
        Ok(())
    }

    /// The per-class IoU and the foreground mIoU so far.
    pub fn report(&self) -> IouReport {
        let iou: Vec<Option<f64>> = self
            .intersection
            .iter()
            .zip(&self.union)
            .map(|(&i, &u)| (u > 0).then(|| i as f64 / u as f64))
            .collect();
        let fg: Vec<f64> = iou.iter().skip(1).flatten().copied().collect();
        let miou = if fg.is_empty() { 0.0 } else { fg.iter().sum::<f64>() / fg.len() as f64 };
        IouReport { iou, miou, frames: self.frames }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_is_summed_over_frames_before_dividing() {
        let mut acc = IouAccumulator::new(3);
        // Frame 1: class 1 predicted on 2 cells, true on 1 of them -> I=1, U=2.
        acc.add(&[1, 1, 0, 0], &[1, 0, 0, 0], None).unwrap();
        // Frame 2: class 1 perfect on 2 cells -> I=2, U=2. Summed: 3/4 (a per-frame mean would be 0.75 too;
        // use class 2 to tell them apart).
        acc.add(&[1, 1, 2, 0], &[1, 1, 2, 2], None).unwrap();
        let r = acc.report();
        assert_eq!(r.iou[1], Some(3.0 / 4.0));
        // Class 2: I=1, U=2 in frame 2 only.
        assert_eq!(r.iou[2], Some(0.5));
        assert!((r.miou - (0.75 + 0.5) / 2.0).abs() < 1e-12);
        assert_eq!(r.frames, 2);
    }

    #[test]
    fn mask_and_bad_input() {
        let mut acc = IouAccumulator::new(2);
        acc.add(&[1, 1], &[1, 0], Some(&[true, false])).unwrap();
        assert_eq!(acc.report().iou[1], Some(1.0));
        assert!(acc.add(&[1], &[1, 0], None).is_err());
        assert!(acc.add(&[5, 0], &[1, 0], None).unwrap_err().to_string().contains("class 5"));
    }
}
