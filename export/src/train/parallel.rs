//! Data-parallel training over several devices of one backend (`--devices cuda:0,cuda:1`).
//!
//! # The effective batch and the learning rate
//! The configuration's `batch_size` is the *effective* batch: every step draws that many frames
//! (the same frames as on one device) and splits them into contiguous shards, one per device,
//! as even as possible (5 frames on 2 devices: 3 + 2). The model lives on the first device;
//! each step it is forked to the others (Burn's [`Module::fork`]), every replica runs the
//! forward and backward of its shard in its own thread with its loss scaled by
//! `shard frames / batch frames`, the gradients are moved to the first device and summed
//! (Burn's [`GradientsParams::to_device`] and [`GradientsAccumulator`], as burn-train's
//! multi-device strategy) and the optimiser updates the one model there. The summed gradient is
//! the gradient of the batch's mean loss, so the learning rate needs no rescaling: the same
//! configuration trains the same way on one device or on N, and a checkpoint resumes on any
//! count. To train a larger batch on more devices, raise `--batch` and the learning rate
//! together as for one device.
//!
//! # What is per device
//! Batch normalisation's batch statistics and the Lovász term (pooled over the cells of a
//! batch) are computed per shard, as in data-parallel training without synchronised batch
//! norm. With that one exception, `N` devices of batch `b` compute what one device computes
//! for batch `N * b`: exactly so when the shards have equal statistics (the test runs the same
//! frames on each replica), within the batch-norm difference otherwise.
//!
//! A device may be named twice (`flex,flex`: two replicas on the one CPU device): the shards
//! then share the device, which trains as gradient accumulation does.

use std::fmt;
use std::time::{Duration, Instant};

use burn::optim::{GradientsAccumulator, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use lidar2map::{Error, Result};

use crate::distill::losses::DistillLoss;
use crate::model::precision::Precision;

use super::dataset::{PreparedSample, SampleLayout};
use super::device::TrainDevice;
use super::loader::HostBatch;
use super::step::{
    apply_gradients, forward_loss, timed_train_step, Batch, PhaseTimes, StepLosses, TrainModel,
};

/// The devices a run trains on: one, or several of one backend for data-parallel training.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct TrainDevices(Vec<TrainDevice>);

impl Default for TrainDevices {
    fn default() -> Self {
        Self::single(TrainDevice::FLEX)
    }
}

impl From<TrainDevice> for TrainDevices {
    fn from(device: TrainDevice) -> Self {
        Self::single(device)
    }
}

impl fmt::Display for TrainDevices {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<String> = self.0.iter().map(ToString::to_string).collect();
        f.write_str(&names.join(","))
    }
}

impl TrainDevices {
    /// One device.
    pub fn single(device: TrainDevice) -> Self {
        Self(vec![device])
    }

    /// Several devices, which must be of one backend.
    pub fn new(devices: Vec<TrainDevice>) -> Result<Self> {
        let Some(first) = devices.first() else {
            return Err(Error::InvalidArgument("--devices: expected at least one device, found none".into()));
        };
        if let Some(other) = devices.iter().find(|d| d.backend != first.backend) {
            let list = Self(devices.clone());
            return Err(Error::InvalidArgument(format!(
                "--devices `{list}`: devices of mixed backends ({} and {}); data-parallel training \
                 runs on one backend: name devices of one, e.g. `{0}:0,{0}:1`",
                first.backend.name(),
                other.backend.name()
            )));
        }
        Ok(Self(devices))
    }

    /// Reads a comma-separated list (`cuda:0,cuda:1`), each entry as [`TrainDevice::parse`].
    pub fn parse(text: &str) -> Result<Self> {
        let devices = text
            .split(',')
            .filter(|t| !t.trim().is_empty())
            .map(TrainDevice::parse)
            .collect::<Result<Vec<_>>>()?;
        Self::new(devices)
    }

    /// The devices of the command line: `--devices LIST` when given, else `--device NAME`.
    pub fn from_flags(device: &str, devices: Option<&str>) -> Result<Self> {
        match devices {
            Some(list) => Self::parse(list),
            None => TrainDevice::parse(device).map(Self::single),
        }
    }

    /// The devices, the first holding the model and the optimiser.
    pub fn as_slice(&self) -> &[TrainDevice] {
        &self.0
    }

    /// The device holding the model, the optimiser and validation.
    pub fn main(&self) -> TrainDevice {
        self.0[0]
    }

    /// Number of devices (replicas).
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Never true (a set has at least one device).
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Opens every device with autodiff (each checked as [`TrainDevice::open`]).
    pub fn open(&self) -> Result<Replicas> {
        let devices = self.0.iter().map(TrainDevice::open_autodiff).collect::<Result<Vec<_>>>()?;
        Ok(Replicas { names: self.clone(), devices })
    }
}

/// Opened devices: the first holds the model, the others receive a fork of it every step.
#[derive(Clone, Debug)]
pub struct Replicas {
    names: TrainDevices,
    devices: Vec<Device>,
}

impl Replicas {
    /// Replicas on already opened autodiff devices (tests; the CLI goes through
    /// [`TrainDevices::open`]).
    pub fn on(names: TrainDevices, devices: Vec<Device>) -> Result<Self> {
        if names.len() != devices.len() {
            return Err(Error::InvalidArgument(format!(
                "replicas: {} device names for {} devices",
                names.len(),
                devices.len()
            )));
        }
        Ok(Self { names, devices })
    }

    /// Refuses a mixed `precision` that one of the devices cannot compute in
    /// ([`Precision::check_device`]).
    pub fn check_precision(&self, precision: Precision) -> Result<()> {
        self.names
            .as_slice()
            .iter()
            .zip(&self.devices)
            .try_for_each(|(name, device)| precision.check_device(device, &name.to_string()))
    }

    /// The device names.
    pub fn names(&self) -> &TrainDevices {
        &self.names
    }

    /// The device holding the model.
    pub fn main(&self) -> &Device {
        &self.devices[0]
    }

    /// The contiguous shard of each device for a batch of `frames` frames: as even as
    /// possible, the first devices taking one more when it does not divide.
    pub fn shards(&self, frames: usize) -> Result<Vec<std::ops::Range<usize>>> {
        let n = self.devices.len();
        if frames < n {
            return Err(Error::InvalidArgument(format!(
                "--devices {}: a batch of {frames} frames cannot be split over {n} devices; \
                 raise --batch to at least {n}",
                self.names
            )));
        }
        let (base, extra) = (frames / n, frames % n);
        let mut start = 0;
        Ok((0..n)
            .map(|i| {
                let len = base + usize::from(i < extra);
                let range = start..start + len;
                start += len;
                range
            })
            .collect())
    }

    /// The batch of `samples` split into one shard per device, each on its device.
    pub fn batches(&self, samples: &[&PreparedSample], layout: &SampleLayout) -> Result<Vec<Batch>> {
        let host = self
            .shards(samples.len())?
            .into_iter()
            .map(|range| HostBatch::assemble(&samples[range], layout))
            .collect::<Result<Vec<_>>>()?;
        self.upload(host)
    }

    /// Host batches (one per shard, in device order) uploaded each to its device.
    pub fn upload(&self, shards: Vec<HostBatch>) -> Result<Vec<Batch>> {
        if shards.len() != self.devices.len() {
            return Err(Error::InvalidArgument(format!(
                "data-parallel upload: {} shards for {} devices",
                shards.len(),
                self.devices.len()
            )));
        }
        Ok(shards.into_iter().zip(&self.devices).map(|(host, device)| host.upload(device)).collect())
    }

    /// Synchronises every device.
    pub fn sync(&self) -> Result<()> {
        for device in &self.devices {
            device.sync().map_err(|e| Error::Internal(format!("training device synchronisation: {e:?}")))?;
        }
        Ok(())
    }

    /// The gradient of the mean loss over all shards (`shards[i]` on device `i`), on the main
    /// device, and the shard-weighted mean of the loss terms. The model must be on the main
    /// device. Returns the longest forward of the replicas beside.
    ///
    /// # Shapes
    /// - `shards`: one [`Batch`] per device, together the step's frames.
    pub fn gradients(
        &self,
        model: &TrainModel,
        shards: &[Batch],
        loss: &DistillLoss,
    ) -> Result<(GradientsParams, StepLosses, Duration)> {
        if shards.len() != self.devices.len() {
            return Err(Error::InvalidArgument(format!(
                "data-parallel step: {} shards for {} devices",
                shards.len(),
                self.devices.len()
            )));
        }
        let frames: usize = shards.iter().map(|b| b.size).sum();
        let main = self.main();
        let results: Vec<Result<(GradientsParams, StepLosses, Duration)>> = std::thread::scope(|scope| {
            let handles: Vec<_> = shards
                .iter()
                .zip(&self.devices)
                .enumerate()
                .map(|(i, (batch, device))| {
                    let replica = if i == 0 { model.clone() } else { model.clone().replica_on(device) };
                    let weight = batch.size as f64 / frames as f64;
                    scope.spawn(move || -> Result<(GradientsParams, StepLosses, Duration)> {
                        let start = Instant::now();
                        let terms = forward_loss(&replica, batch, loss)?;
                        let losses = StepLosses::read(&terms);
                        if !losses.total.is_finite() {
                            return Err(Error::Internal(format!(
                                "training loss is not finite on replica {i}: {losses:?}"
                            )));
                        }
                        let forward = start.elapsed();
                        let grads = (terms.total * (weight * replica.loss_scale_factor())).backward();
                        let grads = GradientsParams::from_grads(grads, &replica).to_device(main, &replica);
                        Ok((grads, losses.scaled(weight as f32), forward))
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join().unwrap_or_else(|_| {
                        Err(Error::Internal("data-parallel step: a replica's thread panicked".into()))
                    })
                })
                .collect()
        });
        let mut accumulator = GradientsAccumulator::<TrainModel>::new();
        let mut losses = StepLosses::default();
        let mut forward = Duration::ZERO;
        for result in results {
            let (grads, shard_losses, shard_forward) = result?;
            accumulator.accumulate(model, grads);
            losses = losses.plus(&shard_losses);
            forward = forward.max(shard_forward);
        }
        Ok((accumulator.grads(), losses, forward))
    }

    /// One optimisation step over `shards` (see [`Replicas::gradients`]); on one device, exactly
    /// [`timed_train_step`]. With `sync` the devices are synchronised after the backward and
    /// after the update so that each phase is charged its own work.
    pub fn step(
        &self,
        model: TrainModel,
        optim: &mut ModuleOptimizer,
        shards: &[Batch],
        loss: &DistillLoss,
        lr: f64,
        sync: bool,
    ) -> Result<(TrainModel, StepLosses, PhaseTimes)> {
        if let ([batch], [device]) = (shards, self.devices.as_slice()) {
            return timed_train_step(model, optim, batch, loss, lr, sync.then_some(device));
        }
        let start = Instant::now();
        let (grads, losses, forward) = self.gradients(&model, shards, loss)?;
        if sync {
            self.sync()?;
        }
        let backwarded = Instant::now();
        let model = apply_gradients(model, optim, grads, lr)?;
        if sync {
            self.sync()?;
        }
        let times = PhaseTimes {
            forward,
            backward: (backwarded - start).saturating_sub(forward),
            optimiser: backwarded.elapsed(),
        };
        Ok((model, losses, times))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_parse_and_mixed_backends_are_refused() {
        let set = TrainDevices::parse("cuda:0,cuda:1").unwrap();
        assert_eq!(set.len(), 2);
        assert_eq!(set.to_string(), "cuda:0,cuda:1");
        assert_eq!(TrainDevices::parse("flex").unwrap(), TrainDevices::default());
        let e = TrainDevices::parse("cuda:0,wgpu:0").unwrap_err().to_string();
        assert!(e.contains("mixed backends (cuda and wgpu)") && e.contains("cuda:0,cuda:1"), "{e}");
        let e = TrainDevices::parse(" , ").unwrap_err().to_string();
        assert!(e.contains("at least one device"), "{e}");
        let e = TrainDevices::parse("cuda:0,tpu").unwrap_err().to_string();
        assert!(e.contains("unknown backend `tpu`"), "{e}");
    }

    #[test]
    fn shards_are_contiguous_and_as_even_as_possible() {
        let flex = Device::flex().autodiff();
        let names = TrainDevices::new(vec![TrainDevice::FLEX; 2]).unwrap();
        let replicas = Replicas::on(names, vec![flex.clone(), flex]).unwrap();
        assert_eq!(replicas.shards(5).unwrap(), vec![0..3, 3..5]);
        assert_eq!(replicas.shards(4).unwrap(), vec![0..2, 2..4]);
        let e = replicas.shards(1).unwrap_err().to_string();
        assert!(e.contains("1 frames cannot be split over 2 devices") && e.contains("--batch"), "{e}");
    }
}
