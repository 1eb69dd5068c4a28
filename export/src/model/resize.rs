//! Bilinear resizing of feature maps, on every training backend.
//!
//! On Flex (training here and the ONNX capture of the student) the resize is Burn's
//! `interpolate`, which the exporter writes as an ONNX `Resize`. Burn 0.22's CubeCL backends
//! (wgpu, CUDA, ROCm) have `interpolate` forward but no bilinear backward ("Bilinear
//! interpolation backward is not supported by JIT backend"), so there the same resize is
//! computed as two matrix products with the interpolation weights, `A_h · X · A_wᵀ`, whose
//! gradients every backend has. Both give the same values (tested on Flex, where both run).

use burn::prelude::*;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

/// Where output samples fall on the input grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Corners {
    /// The corner cells' centres of input and output coincide (`align_corners = true`).
    Aligned,
    /// Half-pixel centres (`align_corners = false`), sampling positions clamped to the input.
    HalfPixel,
}

/// Bilinear resize to `size = [rows, cols]`; the input itself when it already has that size.
///
/// # Shapes
/// - `x`: `[batch, channels, height, width]`
/// - output: `[batch, channels, rows, cols]`
pub fn resize_bilinear(x: Tensor<4>, size: [usize; 2], corners: Corners) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    if [h, w] == size {
        return x;
    }
    if has_bilinear_backward(&x.device()) {
        resize_by_interpolate(x, size, corners)
    } else {
        resize_by_matmul(x, size, corners)
    }
}

/// Whether Burn's bilinear `interpolate` has a backward on `device`'s backend (Flex does, the
/// CubeCL runtimes do not).
fn has_bilinear_backward(device: &Device) -> bool {
    // Only CubeCL devices report a hardware identity.
    #[cfg(any(feature = "wgpu", feature = "cuda", feature = "rocm"))]
    {
        device.identity().is_none()
    }
    #[cfg(not(any(feature = "wgpu", feature = "cuda", feature = "rocm")))]
    {
        let _ = device;
        true
    }
}

/// The resize as Burn's `interpolate` (an ONNX `Resize` when captured).
///
/// # Shapes
/// - `x`: `[B, C, H, W]` → `[B, C, size[0], size[1]]`
pub fn resize_by_interpolate(x: Tensor<4>, size: [usize; 2], corners: Corners) -> Tensor<4> {
    let options = InterpolateOptions::new(InterpolateMode::Bilinear)
        .with_align_corners(corners == Corners::Aligned)
        .with_output_size(size);
    interpolate(x, options)
}

/// The resize as `A_h · X · A_wᵀ` with the interpolation weight matrices.
///
/// # Shapes
/// - `x`: `[B, C, H, W]` → `[B, C, size[0], size[1]]`
pub fn resize_by_matmul(x: Tensor<4>, size: [usize; 2], corners: Corners) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    let [rows, cols] = size;
    let device = x.device();
    let weights_t = |input: usize, output: usize| {
        // `[input, output]`: column i holds output sample i's weights over the input cells.
        let mut m = vec![0.0f32; input * output];
        for (i, (i0, i1, frac)) in sample_positions(input, output, corners).into_iter().enumerate() {
            m[i0 * output + i] += 1.0 - frac;
            m[i1 * output + i] += frac;
        }
        Tensor::<2>::from_data(TensorData::new(m, [input, output]), &device)
    };
    let along_w = x.reshape([b * c * h, w]).matmul(weights_t(w, cols)).reshape([b, c, h, cols]);
    let along_h = along_w.swap_dims(2, 3).reshape([b * c * cols, h]).matmul(weights_t(h, rows));
    along_h.reshape([b, c, cols, rows]).swap_dims(2, 3)
}

/// For each of `output` samples: the two input cells it lies between and the weight of the
/// second, `(i0, i1, frac)`.
fn sample_positions(input: usize, output: usize, corners: Corners) -> Vec<(usize, usize, f32)> {
    let last = input.saturating_sub(1);
    (0..output)
        .map(|i| {
            let s = match corners {
                Corners::Aligned if output > 1 => i as f64 * last as f64 / (output - 1) as f64,
                Corners::Aligned => 0.0,
                Corners::HalfPixel => ((i as f64 + 0.5) * input as f64 / output as f64 - 0.5).max(0.0),
            };
            let i0 = (s.floor() as usize).min(last);
            let i1 = (i0 + 1).min(last);
            let frac = if i1 == i0 { 0.0 } else { (s - i0 as f64) as f32 };
            (i0, i1, frac)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(seed: u32, n: usize) -> Vec<f32> {
        (0..n).map(|i| (((i as u32).wrapping_mul(2654435761) ^ seed) % 1000) as f32 / 500.0 - 1.0).collect()
    }

    fn host(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// The matrix form equals `interpolate` in values and in gradients (Flex has both), for
    /// up- and down-sampling, both corner conventions, odd sizes and a size-1 axis.
    #[test]
    fn the_matrix_resize_equals_interpolate_forward_and_backward() {
        let device = Device::flex().autodiff();
        for (input, output) in [([5, 7], [10, 14]), ([8, 12], [3, 5]), ([4, 6], [9, 6]), ([1, 6], [3, 4])] {
            for corners in [Corners::Aligned, Corners::HalfPixel] {
                let dims = [2, 3, input[0], input[1]];
                let n = dims.iter().product();
                let x =
                    || Tensor::<4>::from_data(TensorData::new(values(7, n), dims), &device).require_grad();
                let upstream = Tensor::<4>::from_data(
                    TensorData::new(values(3, 2 * 3 * output[0] * output[1]), [2, 3, output[0], output[1]]),
                    &device,
                );
                let (xa, xb) = (x(), x());
                let a = resize_by_interpolate(xa.clone(), output, corners);
                let b = resize_by_matmul(xb.clone(), output, corners);
                let ga = (a.clone() * upstream.clone()).sum().backward();
                let gb = (b.clone() * upstream).sum().backward();
                let diff = |p: Vec<f32>, q: Vec<f32>| {
                    p.iter().zip(&q).map(|(u, v)| (u - v).abs()).fold(0.0, f32::max)
                };
                let forward = diff(host(a), host(b));
                let backward = diff(host(xa.grad(&ga).unwrap()), host(xb.grad(&gb).unwrap()));
                assert!(
                    forward < 1e-5 && backward < 1e-5,
                    "{input:?} -> {output:?} {corners:?}: forward differs by {forward}, gradient by {backward}"
                );
            }
        }
    }

    #[test]
    fn flex_resizes_by_interpolate() {
        assert!(has_bilinear_backward(&Device::flex()));
        assert!(has_bilinear_backward(&Device::flex().autodiff()));
    }
}
