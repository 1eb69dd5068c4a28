//! Mixed-precision training: the convolutions compute in `f16` or `bf16` while the weights,
//! the batch norms, the losses and the optimiser stay `f32`.
//!
//! The policy is PyTorch's autocast: a convolution casts its input, weight and bias to the
//! compute dtype and its output back to `f32`. The casts are in the autodiff graph, so the
//! gradients reach the `f32` master weights as `f32` (the backward of a cast casts the gradient
//! back), and everything between two convolutions (batch norm, activations, resizes, the tree
//! filter, the losses) runs in `f32`. The convolutions hold nearly all of a step's arithmetic.
//!
//! The compute precision is set per thread for the extent of a closure ([`autocast`]), as the
//! training step's forward does; outside one (validation, export, the SDK's reference runs)
//! every convolution is the plain `f32` one.

use std::cell::Cell;

use burn::nn::conv::Conv2d;
use burn::nn::PaddingConfig2d;
use burn::prelude::*;
use burn::tensor::ops::ConvOptions;
use burn::tensor::FloatDType;
use lidar2map::{Error, Result};
use serde::{Deserialize, Serialize};

use super::conv_train;

/// The dtype the convolutions of a training step compute in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// Everything in `f32` (the default).
    #[default]
    F32,
    /// Convolutions in IEEE half precision, with dynamic loss scaling ([`LossScale`]).
    F16,
    /// Convolutions in bfloat16 (the `f32` exponent range: no loss scaling).
    Bf16,
}

impl Precision {
    /// Every precision, in the order of the help text.
    pub const ALL: [Precision; 3] = [Self::F32, Self::F16, Self::Bf16];

    /// The name used in JSON and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::F16 => "f16",
            Self::Bf16 => "bf16",
        }
    }

    /// Parses [`Precision::name`].
    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name).ok_or_else(|| {
            Error::InvalidArgument(format!(
                "precision `{name}`: expected one of {}",
                Self::ALL.map(|p| p.name()).join(", ")
            ))
        })
    }

    /// The convolutions' compute dtype (`None` for [`Precision::F32`]: no cast at all).
    pub fn compute_dtype(self) -> Option<FloatDType> {
        match self {
            Self::F32 => None,
            Self::F16 => Some(FloatDType::F16),
            Self::Bf16 => Some(FloatDType::BF16),
        }
    }

    /// Whether the loss is scaled against gradient underflow (only `f16`, whose smallest
    /// normal number is 6.1e-5).
    pub fn scales_loss(self) -> bool {
        self == Self::F16
    }

    /// Refuses a precision the device cannot compute in, naming the device and what to use.
    pub fn check_device(self, device: &Device, device_name: &str) -> Result<()> {
        match self.compute_dtype() {
            Some(dtype) if !device.supports_dtype(dtype) => Err(Error::InvalidArgument(format!(
                "--precision {}: device {device_name} does not compute in {dtype:?}; train with \
                 --precision f32{}",
                self.name(),
                if self == Self::F16 { " or bf16" } else { " or f16" }
            ))),
            _ => Ok(()),
        }
    }
}

thread_local! {
    static COMPUTE: Cell<Precision> = const { Cell::new(Precision::F32) };
}

/// Runs `f` with the convolutions of this thread computing in `precision`; the previous
/// setting comes back afterwards, also when `f` panics.
pub fn autocast<R>(precision: Precision, f: impl FnOnce() -> R) -> R {
    struct Restore(Precision);
    impl Drop for Restore {
        fn drop(&mut self) {
            COMPUTE.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(COMPUTE.with(|c| c.replace(precision)));
    f()
}

/// The precision [`autocast`] set on this thread ([`Precision::F32`] outside one).
pub fn current() -> Precision {
    COMPUTE.with(Cell::get)
}

/// `conv.forward(x)` in the current [`autocast`] precision: in `f32` Burn's
/// [`Conv2d::forward`]; otherwise input, weight and bias cast to the compute dtype and the
/// output cast back to `f32`. A convolution with `Same` padding (none of ours) stays `f32`.
/// In training on Flex the weight gradient is computed by GEMMs ([`super::conv_train`]).
///
/// # Shapes
/// - `x`: `[batch, channels_in, height, width]`
/// - output: `[batch, channels_out, height_out, width_out]` as [`Conv2d::forward`]
pub fn conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let padding = match conv.padding {
        PaddingConfig2d::Explicit(top, left, bottom, right) => [(top, bottom), (left, right)],
        PaddingConfig2d::Valid => [(0, 0), (0, 0)],
        PaddingConfig2d::Same => return conv.forward(x),
    };
    let options = ConvOptions::new_with_padding(conv.stride, padding, conv.dilation, conv.groups);
    let (weight, bias) = (conv.weight.val(), conv.bias.as_ref().map(|b| b.val()));
    match current().compute_dtype() {
        None => conv_train::conv2d(x, weight, bias, options),
        Some(dtype) => {
            conv_train::conv2d(x.cast(dtype), weight.cast(dtype), bias.map(|b| b.cast(dtype)), options)
                .cast(FloatDType::F32)
        }
    }
}

/// Dynamic loss scaling for `f16`: the loss is multiplied by [`LossScale::factor`] before the
/// backward so that small gradients do not flush to zero in half precision, and the gradients
/// are divided by it before the update. A step whose gradients overflow is skipped and the
/// factor halved; after [`LossScale::GROWTH_INTERVAL`] good steps in a row it doubles.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossScale {
    factor: f32,
    good_steps: usize,
    skipped: usize,
}

impl LossScale {
    /// The first factor, 2^10.
    pub const INITIAL: f32 = 1024.0;
    /// Good steps in a row after which the factor doubles.
    pub const GROWTH_INTERVAL: usize = 200;
    /// The factor never drops below 1 (nor rises above 2^24).
    pub const RANGE: (f32, f32) = (1.0, 16_777_216.0);

    /// A scaler at [`LossScale::INITIAL`].
    pub fn new() -> Self {
        LossScale { factor: Self::INITIAL, good_steps: 0, skipped: 0 }
    }

    /// A scaler at `factor` (taken as given, not clamped to [`LossScale::RANGE`]).
    pub fn with_factor(factor: f32) -> Self {
        LossScale { factor, good_steps: 0, skipped: 0 }
    }

    /// The factor the loss is multiplied by now.
    pub fn factor(&self) -> f32 {
        self.factor
    }

    /// Steps skipped so far because their gradients overflowed.
    pub fn skipped_steps(&self) -> usize {
        self.skipped
    }

    /// Records whether the step's unscaled gradients were all finite; returns whether the
    /// update may be applied.
    pub fn update(&mut self, finite: bool) -> bool {
        if finite {
            self.good_steps += 1;
            if self.good_steps >= Self::GROWTH_INTERVAL {
                self.factor = (self.factor * 2.0).min(Self::RANGE.1);
                self.good_steps = 0;
            }
        } else {
            self.factor = (self.factor / 2.0).max(Self::RANGE.0);
            self.good_steps = 0;
            self.skipped += 1;
        }
        finite
    }
}

impl Default for LossScale {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_an_unknown_one_lists_the_choices() {
        for p in Precision::ALL {
            assert_eq!(Precision::parse(p.name()).unwrap(), p);
        }
        let err = Precision::parse("fp8").unwrap_err().to_string();
        assert!(err.contains("fp8") && err.contains("f32, f16, bf16"), "{err}");
    }

    #[test]
    fn autocast_is_scoped_and_restored_after_a_panic() {
        assert_eq!(current(), Precision::F32);
        autocast(Precision::F16, || {
            assert_eq!(current(), Precision::F16);
            autocast(Precision::Bf16, || assert_eq!(current(), Precision::Bf16));
            assert_eq!(current(), Precision::F16);
        });
        assert_eq!(current(), Precision::F32);
        let caught = std::panic::catch_unwind(|| autocast(Precision::Bf16, || panic!("inside")));
        assert!(caught.is_err());
        assert_eq!(current(), Precision::F32);
    }

    #[test]
    fn loss_scale_halves_on_overflow_and_doubles_after_a_run_of_good_steps() {
        let mut s = LossScale::new();
        assert!(!s.update(false));
        assert_eq!(s.factor(), LossScale::INITIAL / 2.0);
        assert_eq!(s.skipped_steps(), 1);
        for _ in 0..LossScale::GROWTH_INTERVAL - 1 {
            assert!(s.update(true));
        }
        assert_eq!(s.factor(), LossScale::INITIAL / 2.0);
        assert!(s.update(true));
        assert_eq!(s.factor(), LossScale::INITIAL);
        for _ in 0..40 {
            s.update(false);
        }
        assert_eq!(s.factor(), LossScale::RANGE.0);
    }
}
