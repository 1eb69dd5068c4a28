//! The tree filter's sweeps as CubeCL kernels, for Burn's CubeCL backend (wgpu, CUDA, ROCm).
//!
//! The same arithmetic as the host passes of [`super::filter`], on the device: one thread per
//! (batch item, channel) runs that channel's sweeps along its item's tree, sequentially over
//! the positions (a sweep is a chain of dependencies from the leaves to the root and back, so
//! the parallelism is over channels). The normaliser `Z` (the sweeps of a map of ones) runs as
//! one more channel. Only the tree itself travels from the host: three `[B, N]` index arrays
//! (the breadth-first order, each position's parent position and parent edge), uploaded once
//! per call; the features, distances and gradients never leave the device.
//!
//! Layouts as in [`super::filter`]: features `[B, C, N]` in node order (row-major cells),
//! edge distances `[B, E]`; the kernels' scratch (`A`, `Y` and the adjoints) is in position
//! order. The per-channel contributions to `dL/dw` and `dL/dZ` are written per channel and
//! summed over the channels with Burn's reduction, then the denominator's adjoint and the
//! scatter to the edges run one thread per batch item.

use burn::backend::cubecl::dtype_to_storage_type;
use burn::backend::ops::{FloatTensorOps, IntTensorOps};
use burn::backend::TensorMetadata;
use burn::tensor::{DType, Shape, TensorData};
use burn_cubecl::kernel::into_contiguous;
use burn_cubecl::ops::numeric::{empty_device_dtype, zeros_client};
use burn_cubecl::tensor::CubeTensor;
use burn_cubecl::CubeBackend;
use cubecl::prelude::*;

use super::op::TreeSet;

/// Threads per cube of every launch.
const THREADS: u32 = 64;

/// The edge factor `w = exp(-d)` of the parent edge of position `k` (not a root).
#[cube]
fn factor<F: Float, I: Numeric>(
    dist: &Tensor<F>,
    parent_edge: &Tensor<I>,
    d_base: usize,
    t_base: usize,
    k: usize,
) -> F {
    let e = u32::cast_from(parent_edge[t_base + k]) as usize;
    (F::new(0.0_f32) - dist[d_base + e]).exp()
}

/// Both sweeps of one channel: `a` becomes the subtree sums, `y` the whole-tree sums
/// (position order). Channel `C` (one past the last) filters a map of ones: the normaliser.
#[cube(launch)]
fn sweeps_kernel<F: Float, I: Numeric>(
    x: &Tensor<F>,           // [B, C, N], node order
    dist: &Tensor<F>,        // [B, E]
    order: &Tensor<I>,       // [B, N]
    parent: &Tensor<I>,      // [B, N], a root points at itself
    parent_edge: &Tensor<I>, // [B, N]
    a: &mut Tensor<F>,       // [B, C + 1, N], position order
    y: &mut Tensor<F>,       // [B, C + 1, N], position order
    batch: u32,
    channels: u32,
    nodes: u32,
    edges: u32,
    #[define(F, I)] _dtypes: [ElemType; 2],
) {
    let n = nodes as usize;
    let c1 = channels as usize + 1;
    let thread = ABSOLUTE_POS;
    if thread >= batch as usize * c1 {
        terminate!();
    }
    let b = thread / c1;
    let c = thread % c1;
    let t_base = b * n;
    let d_base = b * edges as usize;
    let s_base = thread * n;
    let ones = c == channels as usize;
    let x_base = (b * channels as usize + c) * n;
    for k in 0..n {
        if ones {
            a[s_base + k] = F::new(1.0_f32);
        } else {
            let v = u32::cast_from(order[t_base + k]) as usize;
            a[s_base + k] = x[x_base + v];
        }
    }
    // Leaf → root: a[p] += w a[k], leaves (later positions) first.
    for i in 0..n {
        let k = n - 1 - i;
        let p = u32::cast_from(parent[t_base + k]) as usize;
        if p != k {
            let w = factor::<F, I>(dist, parent_edge, d_base, t_base, k);
            let v = w * a[s_base + k];
            a[s_base + p] += v;
        }
    }
    // Root → leaf: y[k] = w y[p] + (1 - w²) a[k].
    for k in 0..n {
        let p = u32::cast_from(parent[t_base + k]) as usize;
        if p == k {
            y[s_base + k] = a[s_base + k];
        } else {
            let w = factor::<F, I>(dist, parent_edge, d_base, t_base, k);
            y[s_base + k] = w * y[s_base + p] + (F::new(1.0_f32) - w * w) * a[s_base + k];
        }
    }
}

/// `out[b, c, order[k]] = Y[b, c, k] / Z[b, k]`, one thread per output value.
#[cube(launch)]
fn normalise_kernel<F: Float, I: Numeric>(
    y: &Tensor<F>,       // [B, C + 1, N]
    order: &Tensor<I>,   // [B, N]
    out: &mut Tensor<F>, // [B, C, N], node order
    batch: u32,
    channels: u32,
    nodes: u32,
    #[define(F, I)] _dtypes: [ElemType; 2],
) {
    let n = nodes as usize;
    let c = channels as usize;
    let i = ABSOLUTE_POS;
    if i >= batch as usize * c * n {
        terminate!();
    }
    let k = i % n;
    let bc = i / n;
    let b = bc / c;
    let ch = bc % c;
    let v = u32::cast_from(order[b * n + k]) as usize;
    let y_row = (b * (c + 1) + ch) * n;
    let z_row = (b * (c + 1) + c) * n;
    out[bc * n + v] = y[y_row + k] / y[z_row + k];
}

/// The adjoint of both sweeps of one channel (see `two_pass_adjoint` in [`super::filter`]).
/// On entry `gy` holds `dL/dY` (consumed); adds `dL/dw` into `gw` and leaves `dL/dA` in `ga`.
/// The offsets: of the item's tree rows (`t_base`), of its distances (`d_base`), of this
/// channel's `A` and `Y` rows (`s_base`) and of its adjoint rows (`g_base`: `gy`, `ga`, `gw`);
/// all rows in position order.
#[allow(clippy::too_many_arguments)]
#[cube]
fn adjoint_sweeps<F: Float, I: Numeric>(
    dist: &Tensor<F>,
    parent: &Tensor<I>,
    parent_edge: &Tensor<I>,
    a: &Tensor<F>,
    y: &Tensor<F>,
    gy: &mut Tensor<F>,
    ga: &mut Tensor<F>,
    gw: &mut Tensor<F>,
    t_base: usize,
    d_base: usize,
    s_base: usize,
    g_base: usize,
    n: usize,
) {
    // Adjoint of the root → leaf sweep, leaves first.
    for i in 0..n {
        let k = n - 1 - i;
        let p = u32::cast_from(parent[t_base + k]) as usize;
        let g = gy[g_base + k];
        if p == k {
            ga[g_base + k] = g;
        } else {
            let w = factor::<F, I>(dist, parent_edge, d_base, t_base, k);
            gw[g_base + k] += g * (y[s_base + p] - (w + w) * a[s_base + k]);
            ga[g_base + k] = (F::new(1.0_f32) - w * w) * g;
            gy[g_base + p] += w * g;
        }
    }
    // Adjoint of the leaf → root sweep, root first.
    for k in 0..n {
        let p = u32::cast_from(parent[t_base + k]) as usize;
        if p != k {
            let w = factor::<F, I>(dist, parent_edge, d_base, t_base, k);
            let gp = ga[g_base + p];
            gw[g_base + k] += gp * a[s_base + k];
            ga[g_base + k] += w * gp;
        }
    }
}

/// The adjoint of both sweeps of one channel of the numerator. Writes `dL/dx` (node order),
/// this channel's `dL/dw` and `dL/dZ` (position order).
#[cube(launch)]
fn numerator_adjoint_kernel<F: Float, I: Numeric>(
    grad_out: &Tensor<F>,    // [B, C, N], node order
    dist: &Tensor<F>,        // [B, E]
    order: &Tensor<I>,       // [B, N]
    parent: &Tensor<I>,      // [B, N]
    parent_edge: &Tensor<I>, // [B, N]
    a: &Tensor<F>,           // [B, C + 1, N] from the sweeps
    y: &Tensor<F>,           // [B, C + 1, N] from the sweeps
    gy: &mut Tensor<F>,      // [B, C, N] scratch
    ga: &mut Tensor<F>,      // [B, C, N] scratch
    gx: &mut Tensor<F>,      // [B, C, N], node order
    gw: &mut Tensor<F>,      // [B, C, N], position order
    gz: &mut Tensor<F>,      // [B, C, N], position order
    batch: u32,
    channels: u32,
    nodes: u32,
    edges: u32,
    #[define(F, I)] _dtypes: [ElemType; 2],
) {
    let n = nodes as usize;
    let cc = channels as usize;
    let thread = ABSOLUTE_POS;
    if thread >= batch as usize * cc {
        terminate!();
    }
    let b = thread / cc;
    let c = thread % cc;
    let t_base = b * n;
    let d_base = b * edges as usize;
    let g_base = thread * n;
    let s_base = (b * (cc + 1) + c) * n;
    let z_base = (b * (cc + 1) + cc) * n;
    // out = Y / Z: dY = g / Z, dZ = -g Y / Z².
    for k in 0..n {
        let v = u32::cast_from(order[t_base + k]) as usize;
        let g = grad_out[g_base + v];
        let z = y[z_base + k];
        gy[g_base + k] = g / z;
        gz[g_base + k] = F::new(0.0_f32) - (g * y[s_base + k]) / (z * z);
        gw[g_base + k] = F::new(0.0_f32);
    }
    adjoint_sweeps::<F, I>(dist, parent, parent_edge, a, y, gy, ga, gw, t_base, d_base, s_base, g_base, n);
    for k in 0..n {
        let v = u32::cast_from(order[t_base + k]) as usize;
        gx[g_base + v] = ga[g_base + k];
    }
}

/// The denominator's adjoint (the sweeps of the ones map seeded with `dL/dZ`, summed over the
/// channels) added to `dL/dw`, then `dL/dd = -w dL/dw` scattered to the edges; one thread per
/// batch item. `gd` must hold zeros on entry (edges off the tree keep them).
#[cube(launch)]
fn denominator_adjoint_kernel<F: Float, I: Numeric>(
    dist: &Tensor<F>,        // [B, E]
    parent: &Tensor<I>,      // [B, N]
    parent_edge: &Tensor<I>, // [B, N]
    a: &Tensor<F>,           // [B, C + 1, N] from the sweeps
    y: &Tensor<F>,           // [B, C + 1, N] from the sweeps
    gz: &mut Tensor<F>,      // [B, N], Σ_c dL/dZ; consumed
    gw: &mut Tensor<F>,      // [B, N], Σ_c dL/dw; completed
    ga: &mut Tensor<F>,      // [B, N] scratch
    gd: &mut Tensor<F>,      // [B, E], zeros on entry
    batch: u32,
    channels: u32,
    nodes: u32,
    edges: u32,
    #[define(F, I)] _dtypes: [ElemType; 2],
) {
    let n = nodes as usize;
    let cc = channels as usize;
    let b = ABSOLUTE_POS;
    if b >= batch as usize {
        terminate!();
    }
    let t_base = b * n;
    let d_base = b * edges as usize;
    let z_base = (b * (cc + 1) + cc) * n;
    adjoint_sweeps::<F, I>(dist, parent, parent_edge, a, y, gz, ga, gw, t_base, d_base, z_base, t_base, n);
    for k in 0..n {
        let p = u32::cast_from(parent[t_base + k]) as usize;
        if p != k {
            let e = u32::cast_from(parent_edge[t_base + k]) as usize;
            let w = factor::<F, I>(dist, parent_edge, d_base, t_base, k);
            gd[d_base + e] = F::new(0.0_f32) - w * gw[t_base + k];
        }
    }
}

/// The trees of a batch on the device: order, parent positions, parent edges, each `[B, N]`
/// as `i32` (a root's parent is itself; its parent edge, never read, is 0).
struct DeviceTrees {
    order: CubeTensor,
    parent: CubeTensor,
    parent_edge: CubeTensor,
}

impl DeviceTrees {
    fn upload(
        trees: &TreeSet,
        nodes: usize,
        device: &<CubeBackend as burn::backend::BackendTypes>::Device,
    ) -> Self {
        let b = trees.len();
        let mut order = Vec::with_capacity(b * nodes);
        let mut parent = Vec::with_capacity(b * nodes);
        let mut parent_edge = Vec::with_capacity(b * nodes);
        for tree in trees.trees() {
            order.extend(tree.order.iter().map(|&v| v as i32));
            parent.extend(tree.parent_pos.iter().map(|&v| v as i32));
            parent_edge.extend(tree.parent_edge.iter().map(|&e| if e == u32::MAX { 0 } else { e as i32 }));
        }
        let up = |v: Vec<i32>| CubeBackend::int_from_data(TensorData::new(v, [b, nodes]), device);
        Self { order: up(order), parent: up(parent), parent_edge: up(parent_edge) }
    }
}

/// Cubes for `threads` threads of [`THREADS`] each.
fn cubes(threads: usize) -> CubeCount {
    CubeCount::Static((threads as u32).div_ceil(THREADS).max(1), 1, 1)
}

/// The sweeps of every channel and of the ones map: `(A, Y)`, each `[B, C + 1, N]`.
fn sweeps(x: &CubeTensor, dist: &CubeTensor, t: &DeviceTrees, dims: [usize; 4]) -> (CubeTensor, CubeTensor) {
    let [b, c, n, e] = dims;
    let shape = Shape::new([b, c + 1, n]);
    let a = empty_device_dtype(x.client.clone(), x.device.clone(), shape.clone(), x.dtype);
    let y = empty_device_dtype(x.client.clone(), x.device.clone(), shape, x.dtype);
    sweeps_kernel::launch(
        &x.client,
        cubes(b * (c + 1)),
        CubeDim::new_1d(THREADS),
        x.clone().into_tensor_arg(),
        dist.clone().into_tensor_arg(),
        t.order.clone().into_tensor_arg(),
        t.parent.clone().into_tensor_arg(),
        t.parent_edge.clone().into_tensor_arg(),
        a.clone().into_tensor_arg(),
        y.clone().into_tensor_arg(),
        b as u32,
        c as u32,
        n as u32,
        e as u32,
        [dtype_to_storage_type(x.dtype), dtype_to_storage_type(t.order.dtype)],
    );
    (a, y)
}

/// Whether the kernels run these inputs: all `f32` (other precisions take the host path).
pub fn supports(inputs: &[&CubeTensor]) -> bool {
    inputs.iter().all(|t| t.dtype == DType::F32)
}

/// The shape of a call: `[B, C, N, E]`.
fn call_dims(features: &CubeTensor, edge_dist: &CubeTensor) -> [usize; 4] {
    let [b, c, n] = features.shape().dims::<3>();
    let [_, e] = edge_dist.shape().dims::<2>();
    [b, c, n, e]
}

/// The filter's forward on the device (see [`super::filter::forward_batch`]).
///
/// # Shapes
/// - `features`: `[B, C, N]`, `edge_dist`: `[B, E]` → `[B, C, N]`
pub fn forward(features: CubeTensor, edge_dist: CubeTensor, trees: &TreeSet) -> CubeTensor {
    let x = into_contiguous(features);
    let dist = into_contiguous(edge_dist);
    let dims @ [b, c, n, _] = call_dims(&x, &dist);
    let t = DeviceTrees::upload(trees, n, &x.device);
    let (_, y) = sweeps(&x, &dist, &t, dims);
    let out = empty_device_dtype(x.client.clone(), x.device.clone(), Shape::new([b, c, n]), x.dtype);
    normalise_kernel::launch(
        &x.client,
        cubes(b * c * n),
        CubeDim::new_1d(THREADS),
        y.into_tensor_arg(),
        t.order.clone().into_tensor_arg(),
        out.clone().into_tensor_arg(),
        b as u32,
        c as u32,
        n as u32,
        [dtype_to_storage_type(x.dtype), dtype_to_storage_type(t.order.dtype)],
    );
    out
}

/// The filter's backward on the device: `(dL/d features, dL/d edge_dist)` (see
/// [`super::filter::backward_batch`]).
///
/// # Shapes
/// - `features`, `grad_out`: `[B, C, N]`, `edge_dist`: `[B, E]`
pub fn backward(
    features: CubeTensor,
    edge_dist: CubeTensor,
    grad_out: CubeTensor,
    trees: &TreeSet,
) -> (CubeTensor, CubeTensor) {
    let x = into_contiguous(features);
    let dist = into_contiguous(edge_dist);
    let g = into_contiguous(grad_out);
    let dims @ [b, c, n, e] = call_dims(&x, &dist);
    let t = DeviceTrees::upload(trees, n, &x.device);
    let (a, y) = sweeps(&x, &dist, &t, dims);
    let per_channel =
        || empty_device_dtype(x.client.clone(), x.device.clone(), Shape::new([b, c, n]), x.dtype);
    let (gy, ga, gx, gw_c, gz_c) =
        (per_channel(), per_channel(), per_channel(), per_channel(), per_channel());
    let (fd, id) = (dtype_to_storage_type(x.dtype), dtype_to_storage_type(t.order.dtype));
    numerator_adjoint_kernel::launch(
        &x.client,
        cubes(b * c),
        CubeDim::new_1d(THREADS),
        g.into_tensor_arg(),
        dist.clone().into_tensor_arg(),
        t.order.clone().into_tensor_arg(),
        t.parent.clone().into_tensor_arg(),
        t.parent_edge.clone().into_tensor_arg(),
        a.clone().into_tensor_arg(),
        y.clone().into_tensor_arg(),
        gy.into_tensor_arg(),
        ga.into_tensor_arg(),
        gx.clone().into_tensor_arg(),
        gw_c.clone().into_tensor_arg(),
        gz_c.clone().into_tensor_arg(),
        b as u32,
        c as u32,
        n as u32,
        e as u32,
        [fd, id],
    );
    // Σ over the channels (Burn's reduction), [B, 1, N] → [B, N].
    let sum_channels = |t: CubeTensor| {
        into_contiguous(CubeBackend::float_reshape(CubeBackend::float_sum_dim(t, 1), Shape::new([b, n])))
    };
    let gw = sum_channels(gw_c);
    let gz = sum_channels(gz_c);
    let ga1 = empty_device_dtype(x.client.clone(), x.device.clone(), Shape::new([b, n]), x.dtype);
    let gd = zeros_client(x.client.clone(), x.device.clone(), Shape::new([b, e]), x.dtype);
    denominator_adjoint_kernel::launch(
        &x.client,
        cubes(b),
        CubeDim::new_1d(THREADS),
        dist.into_tensor_arg(),
        t.parent.clone().into_tensor_arg(),
        t.parent_edge.clone().into_tensor_arg(),
        a.into_tensor_arg(),
        y.into_tensor_arg(),
        gz.into_tensor_arg(),
        gw.into_tensor_arg(),
        ga1.into_tensor_arg(),
        gd.clone().into_tensor_arg(),
        b as u32,
        c as u32,
        n as u32,
        e as u32,
        [fd, id],
    );
    (gx, gd)
}
