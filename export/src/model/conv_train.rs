//! The training convolution on Flex: Burn's `conv2d` forward and input gradient, with the weight
//! gradient computed as one matrix product per kernel tap.
//!
//! Burn computes a convolution's weight gradient (on backends without their own, Flex among
//! them) as a second convolution, of the input with the output gradient as its kernel, batch and
//! channels swapped: a kernel the size of the feature map over only `batch` input channels. Flex
//! takes that to its direct small-channel path, which on the demo's training spent 57 % of every
//! step in that one loop (perf, `train --bench-steps`). Here the weight gradient of tap
//! `(kh, kw)` is `Σ_b grad[b] · x_tap[b]ᵀ` (`[C_out, L] x [L, C_in]`, `L` the output cells whose
//! input cell at that tap lies inside the map: no padding is materialised), a GEMM, and the taps
//! are stacked into `[C_out, C_in, kh, kw]`.
//!
//! Used only for autodiff tensors on Flex ([`conv2d`]); on every other device, in evaluation
//! and in the ONNX capture it is Burn's `conv2d` itself. The CubeCL backends keep Burn's own
//! weight-gradient kernels.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::Autodiff;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Backend, Dispatch, Flex, TensorMetadata};
use burn::prelude::*;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Shape, Slice};

/// A bias-free 2D convolution whose weight gradient is computed by GEMMs.
#[backend_extension(Flex, Autodiff)]
pub trait ConvGemmGradBackend: Backend {
    /// `conv2d(x, weight)` without bias.
    ///
    /// # Shapes
    /// - `x`: `[B, C_in, H, W]`; `weight`: `[C_out, C_in, kh, kw]`
    /// - output: `[B, C_out, H_out, W_out]`
    fn conv2d_gemm_grad(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self>;
}

impl ConvGemmGradBackend for Flex {
    fn conv2d_gemm_grad(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self> {
        <Flex as burn::backend::ops::ModuleOps<Flex>>::conv2d(x, weight, None, options)
    }
}

/// The output cells `[start, end)` along one axis whose input cell at kernel tap `tap` lies
/// inside `0..size_in`, and that input cell for `start`.
fn tap_range(
    tap: usize,
    size_in: usize,
    size_out: usize,
    stride: usize,
    pad: usize,
    dilation: usize,
) -> (usize, usize, usize) {
    let offset = tap * dilation;
    let start = if offset >= pad { 0 } else { (pad - offset).div_ceil(stride) };
    let end =
        if size_in + pad <= offset { 0 } else { ((size_in - 1 + pad - offset) / stride + 1).min(size_out) };
    let first_in = (start * stride + offset).saturating_sub(pad);
    (start, end.max(start), first_in)
}

/// dL/d weight of a bias-free, ungrouped convolution: one GEMM per kernel tap.
///
/// # Shapes
/// - `x`: `[B, C_in, H, W]`; `grad`: `[B, C_out, H_out, W_out]`
/// - output: `weight_shape`, `[C_out, C_in, kh, kw]`
fn weight_grad_by_gemm<B: Backend>(
    x: FloatTensor<B>,
    grad: FloatTensor<B>,
    weight_shape: Shape,
    options: &ConvOptions<2>,
) -> FloatTensor<B> {
    let [batch, c_in, h, w] = x.shape().dims();
    let [_, c_out, h_out, w_out] = grad.shape().dims();
    let [_, _, kh, kw] = weight_shape.dims();
    let mut taps = Vec::with_capacity(kh * kw);
    for i in 0..kh {
        let (oh0, oh1, ih0) =
            tap_range(i, h, h_out, options.stride[0], options.padding[0].0, options.dilation[0]);
        for j in 0..kw {
            let (ow0, ow1, iw0) =
                tap_range(j, w, w_out, options.stride[1], options.padding[1].0, options.dilation[1]);
            let (nh, nw) = (oh1 - oh0, ow1 - ow0);
            if nh == 0 || nw == 0 {
                taps.push(B::float_zeros(Shape::new([c_out, c_in, 1]), &x.device(), x.dtype().into()));
                continue;
            }
            let strided = |first: usize, n: usize, stride: usize| {
                Slice::new(first as isize, Some((first + (n - 1) * stride + 1) as isize), stride as isize)
            };
            let x_tap = B::float_slice(
                x.clone(),
                &[
                    Slice::from(..),
                    Slice::from(..),
                    strided(ih0, nh, options.stride[0]),
                    strided(iw0, nw, options.stride[1]),
                ],
            );
            let g_tap = B::float_slice(
                grad.clone(),
                &[Slice::from(..), Slice::from(..), Slice::from(oh0..oh1), Slice::from(ow0..ow1)],
            );
            let x_tap = B::float_reshape(x_tap, Shape::new([batch, c_in, nh * nw]));
            let g_tap = B::float_reshape(g_tap, Shape::new([batch, c_out, nh * nw]));
            let per_frame = B::float_matmul(g_tap, B::float_swap_dims(x_tap, 1, 2));
            taps.push(B::float_reshape(B::float_sum_dim(per_frame, 0), Shape::new([c_out, c_in, 1])));
        }
    }
    B::float_reshape(B::float_cat(taps, 2), weight_shape)
}

/// The backward step: the saved input, weight and options.
#[derive(Debug)]
struct ConvGemmGradBackward;

impl<B: ConvGemmGradBackend> Backward<B, 2> for ConvGemmGradBackward {
    type State = (FloatTensor<B>, FloatTensor<B>, ConvOptions<2>);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_w] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (x, weight, options) = ops.state;
        if let Some(node) = node_x {
            let gx = B::conv2d_x_backward(x.clone(), weight.clone(), grad.clone(), options.clone());
            grads.register::<B>(node.id, gx);
        }
        if let Some(node) = node_w {
            grads.register::<B>(node.id, weight_grad_by_gemm::<B>(x, grad, weight.shape(), &options));
        }
    }
}

impl<B: ConvGemmGradBackend, C: CheckpointStrategy> ConvGemmGradBackend for Autodiff<B, C> {
    fn conv2d_gemm_grad(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self> {
        match ConvGemmGradBackward.prepare::<C>([x.node(), weight.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (xp, wp) = (x.primitive().clone(), weight.primitive().clone());
                let out = B::conv2d_gemm_grad(xp.clone(), wp.clone(), options.clone());
                prep.finish((xp, wp, options), out)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(B::conv2d_gemm_grad(x.into_primitive(), weight.into_primitive(), options))
            }
        }
    }
}

/// Burn's `conv2d(x, weight, bias, options)`, with the weight gradient by GEMMs when `x` is an
/// autodiff tensor on Flex and the convolution is ungrouped.
///
/// # Shapes
/// - `x`: `[B, C_in, H, W]`; `weight`: `[C_out, C_in, kh, kw]`; `bias`: `[C_out]`
/// - output: `[B, C_out, H_out, W_out]`
pub fn conv2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<2>,
) -> Tensor<4> {
    let device = x.device();
    let on_flex_autodiff = device.is_autodiff() && device.inner() == Device::flex();
    if !on_flex_autodiff || options.groups != 1 {
        return burn::tensor::module::conv2d(x, weight, bias, options);
    }
    let out = <Dispatch as ConvGemmGradBackend>::conv2d_gemm_grad(
        x.into_dispatch(),
        weight.into_dispatch(),
        options,
    );
    let out = Tensor::<4>::from_dispatch(out);
    match bias {
        Some(b) => {
            let channels = b.dims()[0];
            out + b.reshape([1, channels, 1, 1])
        }
        None => out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::init::SplitMix64;

    fn random(shape: [usize; 4], seed: u64, device: &Device) -> Tensor<4> {
        let mut rng = SplitMix64::new(seed);
        let n = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| 2.0 * rng.unit() as f32 - 1.0).collect();
        Tensor::<1>::from_floats(values.as_slice(), device).reshape(shape)
    }

    fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().iter::<f32>().collect()
    }

    fn rel(a: &[f32], b: &[f32]) -> f32 {
        let scale = a.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
        a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
    }

    /// Output and the gradients of x, weight and bias of a weighted sum, ours against Burn's.
    fn matches_burn(x_shape: [usize; 4], w_shape: [usize; 4], options: ConvOptions<2>, bias: bool) {
        let device = Device::flex().autodiff();
        let run = |ours: bool| {
            let x = random(x_shape, 1, &device).require_grad();
            let w = random(w_shape, 2, &device).require_grad();
            let b = bias.then(|| {
                let values: Vec<f32> = (0..w_shape[0]).map(|i| 0.5 - 0.1 * i as f32).collect();
                Tensor::<1>::from_floats(values.as_slice(), &device).require_grad()
            });
            let out = if ours {
                conv2d(x.clone(), w.clone(), b.clone(), options.clone())
            } else {
                burn::tensor::module::conv2d(x.clone(), w.clone(), b.clone(), options.clone())
            };
            let dims = out.dims();
            let weights = random(dims, 3, &device);
            let grads = (out.clone() * weights).sum().backward();
            let gb = b.map(|b| host(b.grad(&grads).unwrap()));
            (host(out), host(x.grad(&grads).unwrap()), host(w.grad(&grads).unwrap()), gb)
        };
        let (ours, burns) = (run(true), run(false));
        let (o, gx, gw) = (rel(&burns.0, &ours.0), rel(&burns.1, &ours.1), rel(&burns.2, &ours.2));
        assert!(o <= 1e-6 && gx <= 1e-6, "{x_shape:?} * {w_shape:?}: output {o}, dx {gx}");
        assert!(gw <= 1e-5, "{x_shape:?} * {w_shape:?} {options:?}: weight gradient differs by {gw}");
        if let (Some(a), Some(b)) = (&burns.3, &ours.3) {
            assert!(rel(a, b) <= 1e-6, "bias gradient");
        }
        assert!(burns.2.iter().any(|v| v.abs() > 1e-3), "the weight gradient is all zero");
    }

    #[test]
    fn the_gemm_weight_gradient_equals_burns_for_the_convolutions_the_model_uses() {
        // 3x3 "same" (the BEV layers), 3x3 stride 2 (downsampling), 7x7 stride 2 pad 3 (image
        // stem), 1x1 with bias (heads), an odd map and an asymmetric pad.
        matches_burn([2, 5, 9, 13], [7, 5, 3, 3], ConvOptions::new([1, 1], [1, 1], [1, 1], 1), false);
        matches_burn([2, 5, 9, 13], [7, 5, 3, 3], ConvOptions::new([2, 2], [1, 1], [1, 1], 1), false);
        matches_burn([1, 3, 16, 22], [4, 3, 7, 7], ConvOptions::new([2, 2], [3, 3], [1, 1], 1), false);
        matches_burn([3, 6, 5, 8], [4, 6, 1, 1], ConvOptions::new([1, 1], [0, 0], [1, 1], 1), true);
        matches_burn([2, 4, 10, 7], [3, 4, 3, 3], ConvOptions::new([1, 2], [2, 0], [2, 1], 1), true);
        matches_burn(
            [2, 4, 10, 7],
            [3, 4, 3, 2],
            ConvOptions::new_with_padding([2, 1], [(1, 0), (0, 1)], [1, 1], 1),
            false,
        );
    }

    #[test]
    fn tap_ranges_cover_exactly_the_inside_cells() {
        for (size_in, stride, pad, dilation, taps) in
            [(9, 1, 1, 1, 3), (9, 2, 1, 1, 3), (16, 2, 3, 1, 7), (10, 1, 2, 2, 3)]
        {
            let size_out = (size_in + 2 * pad - dilation * (taps - 1) - 1) / stride + 1;
            for tap in 0..taps {
                let (start, end, first) = tap_range(tap, size_in, size_out, stride, pad, dilation);
                let inside: Vec<usize> = (0..size_out)
                    .filter(|&o| {
                        let i = (o * stride + tap * dilation) as isize - pad as isize;
                        (0..size_in as isize).contains(&i)
                    })
                    .collect();
                assert_eq!(
                    (start..end).collect::<Vec<_>>(),
                    inside,
                    "{size_in} {stride} {pad} {dilation} tap {tap}"
                );
                if start < end {
                    assert_eq!(first, start * stride + tap * dilation - pad);
                }
            }
        }
    }
}
