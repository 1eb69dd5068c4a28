//! The tree filter as a Burn custom operation (backend extension) with a hand-written backward.
//!
//! The extension trait [`TreeFilterBackend`] is implemented for the `Flex` CPU backend, for
//! Burn's CubeCL backend (`Cube`: wgpu, CUDA, ROCm; cargo features `wgpu`, `cuda`, `rocm`) and
//! for `Autodiff` over any backend that implements it. Flex runs the host passes of
//! [`super::filter`]; Cube runs the same passes as CubeCL kernels on the device
//! ([`super::cube`]: only the tree, built on the host, is uploaded), for `f32` inputs, and
//! other precisions through the host. The autodiff implementation records a backward step
//! that calls the backend's [`TreeFilterBackend::tree_filter_backward`] for the gradients of
//! the features and of the edge distances.

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::Autodiff;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, AutodiffBackend, Backend, BackendTypes, Flex, TensorMetadata};
use burn::tensor::{read_sync, DType, TensorData};

use super::bfs::BfsTree;
use super::filter;

/// One breadth-first spanning tree per batch item, shared cheaply between forward and backward.
#[derive(Clone, Debug)]
pub struct TreeSet {
    trees: Arc<Vec<BfsTree>>,
}

impl TreeSet {
    /// Wraps one tree per batch item.
    pub fn new(trees: Vec<BfsTree>) -> Self {
        Self { trees: Arc::new(trees) }
    }

    /// The trees, one per batch item.
    pub fn trees(&self) -> &[BfsTree] {
        &self.trees
    }

    /// Number of trees (the batch size).
    pub fn len(&self) -> usize {
        self.trees.len()
    }

    /// True when there are no trees.
    pub fn is_empty(&self) -> bool {
        self.trees.is_empty()
    }
}

/// The tree filter as a backend operation.
#[backend_extension(
    Flex,
    Cube: cfg(any(feature = "wgpu", feature = "cuda", feature = "rocm")),
    Fusion: cfg(any(feature = "wgpu", feature = "cuda", feature = "rocm")),
    Autodiff
)]
pub trait TreeFilterBackend: Backend {
    /// Filters `features` along one spanning tree per batch item.
    ///
    /// # Shapes
    /// - `features`: `[B, C, N]`, `N = rows * cols` cells in row-major order
    /// - `edge_dist`: `[B, E]`, distances of the grid edges in canonical order
    /// - output: `[B, C, N]`
    #[fusion(dtype = features, shape = features)]
    fn tree_filter(
        features: FloatTensor<Self>,
        edge_dist: FloatTensor<Self>,
        trees: TreeSet,
    ) -> FloatTensor<Self>;

    /// The gradients of [`tree_filter`](Self::tree_filter): `(dL/d features, dL/d edge_dist)`
    /// given `dL/d output`.
    ///
    /// # Shapes
    /// - `features`, `grad_out`: `[B, C, N]`; `edge_dist`: `[B, E]`
    /// - output: `([B, C, N], [B, E])`; edges off the trees get 0
    #[fusion(meta = |features, edge_dist, _grad_out, _trees| (features.clone(), edge_dist.clone()))]
    fn tree_filter_backward(
        features: FloatTensor<Self>,
        edge_dist: FloatTensor<Self>,
        grad_out: FloatTensor<Self>,
        trees: TreeSet,
    ) -> (FloatTensor<Self>, FloatTensor<Self>);
}

/// Reads a float primitive of any backend into host `f32` values with its shape and dtype.
fn host_values<B: Backend>(tensor: FloatTensor<B>) -> (Vec<f32>, Vec<usize>, DType) {
    let dtype = tensor.dtype();
    let shape = tensor.shape().to_vec();
    let data = read_sync(B::float_into_data(tensor))
        .unwrap_or_else(|e| panic!("tree filter: cannot read a tensor from the backend: {e:?}"));
    let values = data
        .try_into_vec_as::<f32>()
        .unwrap_or_else(|e| panic!("tree filter: tensor is not convertible to f32: {e:?}"));
    (values, shape, dtype)
}

/// Creates a float primitive of `dtype` from host `f32` values.
fn device_values<B: Backend>(
    values: Vec<f32>,
    shape: Vec<usize>,
    dtype: DType,
    device: &<B as BackendTypes>::Device,
) -> FloatTensor<B> {
    let data = TensorData::new(values, shape);
    let data = if dtype == DType::F32 {
        data
    } else {
        data.try_cast(dtype)
            .unwrap_or_else(|e| panic!("tree filter: cannot cast the result to {dtype:?}: {e:?}"))
    };
    B::float_from_data(data, device)
}

/// Forward on any backend through host memory.
fn forward_on<B: Backend>(
    features: FloatTensor<B>,
    edge_dist: FloatTensor<B>,
    trees: &TreeSet,
) -> FloatTensor<B> {
    let device = features.device();
    let (x, shape, dtype) = host_values::<B>(features);
    let (d, _, _) = host_values::<B>(edge_dist);
    let channels = shape.get(1).copied().unwrap_or(0);
    let out = filter::forward_batch(trees.trees(), &d, &x, channels);
    device_values::<B>(out, shape, dtype, &device)
}

/// Backward on any backend through host memory: (d features, d edge_dist).
fn backward_on<B: Backend>(
    features: FloatTensor<B>,
    edge_dist: FloatTensor<B>,
    grad_out: FloatTensor<B>,
    trees: &TreeSet,
) -> (FloatTensor<B>, FloatTensor<B>) {
    let device = features.device();
    let (x, x_shape, x_dtype) = host_values::<B>(features);
    let (d, d_shape, d_dtype) = host_values::<B>(edge_dist);
    let (g, _, _) = host_values::<B>(grad_out);
    let channels = x_shape.get(1).copied().unwrap_or(0);
    let (gx, gd) = filter::backward_batch(trees.trees(), &d, &x, &g, channels);
    (device_values::<B>(gx, x_shape, x_dtype, &device), device_values::<B>(gd, d_shape, d_dtype, &device))
}

impl TreeFilterBackend for Flex {
    fn tree_filter(
        features: FloatTensor<Self>,
        edge_dist: FloatTensor<Self>,
        trees: TreeSet,
    ) -> FloatTensor<Self> {
        forward_on::<Flex>(features, edge_dist, &trees)
    }

    fn tree_filter_backward(
        features: FloatTensor<Self>,
        edge_dist: FloatTensor<Self>,
        grad_out: FloatTensor<Self>,
        trees: TreeSet,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        backward_on::<Flex>(features, edge_dist, grad_out, &trees)
    }
}

/// Burn's CubeCL backend (wgpu, CUDA, ROCm) under its fusion layer, which defers to this.
#[cfg(any(feature = "wgpu", feature = "cuda", feature = "rocm"))]
impl TreeFilterBackend for burn_cubecl::CubeBackend {
    fn tree_filter(
        features: FloatTensor<Self>,
        edge_dist: FloatTensor<Self>,
        trees: TreeSet,
    ) -> FloatTensor<Self> {
        if super::cube::supports(&[&features, &edge_dist]) {
            super::cube::forward(features, edge_dist, &trees)
        } else {
            forward_on::<Self>(features, edge_dist, &trees)
        }
    }

    fn tree_filter_backward(
        features: FloatTensor<Self>,
        edge_dist: FloatTensor<Self>,
        grad_out: FloatTensor<Self>,
        trees: TreeSet,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        if super::cube::supports(&[&features, &edge_dist, &grad_out]) {
            super::cube::backward(features, edge_dist, grad_out, &trees)
        } else {
            backward_on::<Self>(features, edge_dist, grad_out, &trees)
        }
    }
}

/// The backward step: saved inputs and trees, gradients for both inputs.
#[derive(Debug)]
struct TreeFilterBackward;

impl<B: TreeFilterBackend> Backward<B, 2> for TreeFilterBackward {
    type State = (FloatTensor<B>, FloatTensor<B>, TreeSet);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_d] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (x, d, trees) = ops.state;
        let (gx, gd) = B::tree_filter_backward(x, d, grad, trees);
        if let Some(node) = node_x {
            grads.register::<B>(node.id, gx);
        }
        if let Some(node) = node_d {
            grads.register::<B>(node.id, gd);
        }
    }
}

impl<B: TreeFilterBackend, C: CheckpointStrategy> TreeFilterBackend for Autodiff<B, C> {
    fn tree_filter(
        features: FloatTensor<Self>,
        edge_dist: FloatTensor<Self>,
        trees: TreeSet,
    ) -> FloatTensor<Self> {
        match TreeFilterBackward.prepare::<C>([features.node(), edge_dist.node()]).compute_bound().stateful()
        {
            OpsKind::Tracked(prep) => {
                let x = features.primitive().clone();
                let d = edge_dist.primitive().clone();
                let out = B::tree_filter(x.clone(), d.clone(), trees.clone());
                prep.finish((x, d, trees), out)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(B::tree_filter(features.into_primitive(), edge_dist.into_primitive(), trees))
            }
        }
    }

    /// The gradients as constants (a second-order gradient through the filter is not recorded).
    fn tree_filter_backward(
        features: FloatTensor<Self>,
        edge_dist: FloatTensor<Self>,
        grad_out: FloatTensor<Self>,
        trees: TreeSet,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        let (gx, gd) = B::tree_filter_backward(
            features.into_primitive(),
            edge_dist.into_primitive(),
            grad_out.into_primitive(),
            trees,
        );
        (Self::from_inner(gx), Self::from_inner(gd))
    }
}
