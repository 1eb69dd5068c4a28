//! Compute cost of an ONNX model counted from its graph: static shapes are propagated from the
//! graph inputs (the dynamic `num_points` axis set to a given number of points N) through every
//! node, and the multiply-accumulates (MACs) of the matrix operators are counted.
//!
//! **Counted as MACs** (one multiply and one add each; a FLOP is 2 MACs):
//! - `Conv`: `N x C_out x prod(out spatial) x (C_in / group) x prod(kernel)`, with the output
//!   size from `strides`, `pads` / `auto_pad` and `dilations`;
//! - `ConvTranspose`: `N x C_in x (C_out / group) x prod(kernel) x prod(in spatial)` (every
//!   input pixel scatters one kernel);
//! - `MatMul` (NumPy semantics, broadcast batch dimensions): `batch x M x K x N`;
//! - `Gemm`: `M x K x N`.
//!
//! **Not counted as MACs**: biases (of `Conv`, `ConvTranspose`, `Gemm`), `alpha` / `beta`
//! scaling, and every other operator: batch norms, activations, additions, resizes, the
//! scatter-mean, pooling, reductions. Those are memory-bound; they are tallied separately per
//! operator ([`OpTally::output_elements`]), and [`GraphCost::elementwise_outputs`] sums the
//! output elements of the arithmetic ones (one output element ≈ one operation, an
//! approximation: a batch norm costs a few FLOPs per element, a linear resize several) while
//! leaving out pure data movement ([`LAYOUT_OPS`]: reshapes, concatenations, casts, ...). The
//! `Cast` nodes of a float16 file are layout, so an FP16 export counts the same as its FP32
//! twin.
//!
//! The shape rules cover the operators the student's exporter emits and the common layout and
//! elementwise operators around them: the four above; same-shape elementwise and normalisation
//! operators (`Relu`, `Sigmoid`, `Cast`, `BatchNormalization`, `Softmax`, ...); broadcasting
//! ones (`Add`, `Mul`, `Div`, `Where`, ...); `ScatterElements`, `ScatterND`; `Constant`,
//! `ConstantOfShape`, `Shape`, `Reshape`, `Flatten`, `Transpose`, `Unsqueeze`, `Squeeze`,
//! `Concat`, `Gather`, `Slice`, `Pad`, `Expand`, `Resize`; pooling (`MaxPool`, `AveragePool`,
//! `LpPool`, their global forms); reductions (`ReduceMean`, ...), `ArgMax`, `ArgMin`. Small
//! integer tensors (initializers, `Constant`, `Shape` and simple arithmetic on them) are folded,
//! so shape inputs computed in the graph are followed. An operator without a rule,
//! one from another domain, a shape input that is not constant, a symbolic input dimension
//! other than `num_points`, or a derived graph output that contradicts the declared one is a
//! [`Error::Model`] naming the node and operator: the count is then unknown rather than
//! partial. Control flow (`If`, `Loop`) and data-dependent shapes (`NonZero`) are not supported.
//!
//! On the exporter's students (FP32 and FP16) the count equals the analytical
//! [`student_cost`](crate::model::macs::student_cost)`(config, N).macs()` exactly (tested), and
//! `lidar2map bench` reports it as the model's GFLOPs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use lidar2map::{Error, Result};
use onnx_ir::{Message, ModelProto, NodeProto, TensorProto};

use super::graph::{self, attribute, FLOAT, FLOAT16, INT32, INT64};
use super::rewrite::POINT_AXIS;

/// ONNX `TensorProto.DataType` DOUBLE.
const DOUBLE: i32 = 11;
/// Integer and float constants at most this long are kept for shape arithmetic.
const MAX_FOLDED: usize = 4096;

/// The operators counted as MACs.
pub const MAC_OPS: [&str; 4] = ["Conv", "ConvTranspose", "MatMul", "Gemm"];

/// Operators that only move, copy or describe data; left out of
/// [`GraphCost::elementwise_outputs`].
pub const LAYOUT_OPS: [&str; 17] = [
    "Reshape",
    "Flatten",
    "Transpose",
    "Unsqueeze",
    "Squeeze",
    "Concat",
    "Gather",
    "Slice",
    "Pad",
    "Expand",
    "Identity",
    "Dropout",
    "Shape",
    "Constant",
    "ConstantOfShape",
    "Cast",
    "CastLike",
];

/// What the nodes of one operator type cost.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct OpTally {
    /// Nodes of this operator in the graph.
    pub nodes: u64,
    /// Multiply-accumulates (0 for operators not in [`MAC_OPS`]).
    pub macs: u64,
    /// Elements of the nodes' first outputs, summed.
    pub output_elements: u64,
}

/// The cost of one run of a model, counted from its graph ([`count_model`]).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct GraphCost {
    /// The number of points the dynamic axis was set to.
    pub points: usize,
    /// Per operator type.
    pub by_op: BTreeMap<String, OpTally>,
    /// The derived shape of every graph output.
    pub outputs: BTreeMap<String, Vec<u64>>,
}

impl GraphCost {
    /// Total multiply-accumulates.
    pub fn macs(&self) -> u64 {
        self.by_op.values().fold(0u64, |sum, t| sum.saturating_add(t.macs))
    }

    /// Total FLOPs of the counted operators (2 per MAC).
    pub fn flops(&self) -> u64 {
        self.macs().saturating_mul(2)
    }

    /// [`GraphCost::flops`] in units of 10^9.
    pub fn gflops(&self) -> f64 {
        self.flops() as f64 * 1e-9
    }

    /// Output elements of the arithmetic operators that are not MACs (neither in [`MAC_OPS`]
    /// nor in [`LAYOUT_OPS`]): roughly their operation count.
    pub fn elementwise_outputs(&self) -> u64 {
        self.by_op
            .iter()
            .filter(|(op, _)| !MAC_OPS.contains(&op.as_str()) && !LAYOUT_OPS.contains(&op.as_str()))
            .fold(0u64, |sum, (_, t)| sum.saturating_add(t.output_elements))
    }
}

/// Counts the cost of the ONNX file at `path` for `points` points on the `num_points` axis.
/// Errors on I/O, on a file that is not ONNX, and as [`count_model`] does.
pub fn count_file(path: &Path, points: usize) -> Result<GraphCost> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let model = ModelProto::parse_from_bytes(&bytes)
        .map_err(|e| Error::Model { path: path.to_path_buf(), what: format!("not an ONNX model: {e}") })?;
    count_in(&model, points).map_err(|what| Error::Model { path: path.to_path_buf(), what })
}

/// Counts the cost of `model` for `points` points on the `num_points` axis.
///
/// Errors ([`Error::Model`], the path reading `<in-memory ONNX model>`) on a graph whose shapes
/// cannot all be derived: an operator without a shape rule or from a non-default domain
/// (naming the node and operator), a non-constant shape input, a symbolic input dimension
/// other than `num_points`, inconsistent shapes, or a derived output shape that disagrees with
/// the declared one.
pub fn count_model(model: &ModelProto, points: usize) -> Result<GraphCost> {
    count_in(model, points)
        .map_err(|what| Error::Model { path: PathBuf::from("<in-memory ONNX model>"), what })
}

/// A value of the graph: its static shape and, for small integer or float tensors whose
/// contents are known (initializers, constants, shapes), the contents.
#[derive(Clone, Debug, Default, PartialEq)]
struct Value {
    shape: Vec<u64>,
    ints: Option<Vec<i64>>,
    floats: Option<Vec<f64>>,
}

impl Value {
    fn of_shape(shape: Vec<u64>) -> Value {
        Value { shape, ..Value::default() }
    }

    fn of_ints(shape: Vec<u64>, ints: Vec<i64>) -> Value {
        Value { shape, ints: Some(ints), floats: None }
    }

    fn rank(&self) -> usize {
        self.shape.len()
    }
}

type Fallible<T> = std::result::Result<T, String>;

fn count_in(model: &ModelProto, points: usize) -> Fallible<GraphCost> {
    let g = graph::graph(model).map_err(|e| e.to_string())?;
    let mut values: BTreeMap<String, Value> = BTreeMap::new();
    for init in &g.initializer {
        values.insert(
            init.name.clone(),
            tensor_value(init).map_err(|e| format!("initializer {}: {e}", init.name))?,
        );
    }
    for input in &g.input {
        if values.contains_key(&input.name) {
            continue;
        }
        let what = |e: String| format!("graph input {}: {e}", input.name);
        if !input.type_.has_tensor_type() {
            return Err(what("not a tensor".into()));
        }
        let tensor = input.type_.tensor_type();
        if tensor.shape.is_none() {
            return Err(what("no shape".into()));
        }
        let mut shape = Vec::with_capacity(tensor.shape.dim.len());
        for (k, dim) in tensor.shape.dim.iter().enumerate() {
            if dim.has_dim_value() && dim.dim_value() >= 0 {
                shape.push(dim.dim_value() as u64);
            } else if dim.has_dim_param() && dim.dim_param() == POINT_AXIS {
                shape.push(points as u64);
            } else {
                return Err(what(format!(
                    "dimension {k} is {}; only `{POINT_AXIS}` is known (set to the point count)",
                    if dim.has_dim_param() {
                        format!("symbolic `{}`", dim.dim_param())
                    } else {
                        "unknown".into()
                    }
                )));
            }
        }
        values.insert(input.name.clone(), Value::of_shape(shape));
    }

    // Outputs a rule did not derive, by the node that declared them (for the error message).
    let mut underived: BTreeMap<&str, String> = BTreeMap::new();
    let mut cost = GraphCost { points, ..GraphCost::default() };
    for (index, node) in g.node.iter().enumerate() {
        let label = if node.name.is_empty() { format!("#{index}") } else { node.name.clone() };
        let at = |e: String| format!("node {label} ({}): {e}", node.op_type);
        if !(node.domain.is_empty() || node.domain == "ai.onnx") {
            return Err(at(format!("operator of domain `{}` has no shape rule", node.domain)));
        }
        let mut inputs = Vec::with_capacity(node.input.len());
        for name in &node.input {
            if name.is_empty() {
                inputs.push(None);
                continue;
            }
            match values.get(name) {
                Some(v) => inputs.push(Some(v)),
                None => {
                    return Err(at(match underived.get(name.as_str()) {
                        Some(producer) => {
                            format!("input `{name}` has no derived shape (output of {producer})")
                        }
                        None => format!("input `{name}` is not produced earlier in the graph"),
                    }))
                }
            }
        }
        let (outputs, macs) = infer_node(node, &inputs).map_err(at)?;
        let first_elements = match outputs.first() {
            Some(v) => elements(&v.shape).map_err(at)?,
            None => 0,
        };
        let tally = cost.by_op.entry(node.op_type.clone()).or_default();
        tally.nodes += 1;
        tally.macs = tally.macs.checked_add(macs).ok_or_else(|| at("MAC count overflows".into()))?;
        tally.output_elements = tally
            .output_elements
            .checked_add(first_elements)
            .ok_or_else(|| at("element count overflows".into()))?;
        let mut outputs = outputs.into_iter();
        for name in &node.output {
            match outputs.next() {
                Some(v) if !name.is_empty() => {
                    values.insert(name.clone(), v);
                }
                Some(_) => {}
                None if !name.is_empty() => {
                    underived.insert(name, format!("node {label} ({})", node.op_type));
                }
                None => {}
            }
        }
    }

    for output in &g.output {
        let derived = values
            .get(&output.name)
            .ok_or_else(|| format!("graph output {} has no derived shape", output.name))?;
        if output.type_.has_tensor_type() && output.type_.tensor_type().shape.is_some() {
            let declared = &output.type_.tensor_type().shape.dim;
            let static_mismatch = declared.len() != derived.rank()
                || declared
                    .iter()
                    .zip(&derived.shape)
                    .any(|(d, &v)| d.has_dim_value() && d.dim_value() != v as i64);
            if static_mismatch {
                let shown: Vec<String> = declared
                    .iter()
                    .map(|d| {
                        if d.has_dim_value() {
                            d.dim_value().to_string()
                        } else {
                            d.dim_param().to_string()
                        }
                    })
                    .collect();
                return Err(format!(
                    "graph output {}: declared shape [{}], derived {:?}",
                    output.name,
                    shown.join(", "),
                    derived.shape
                ));
            }
        }
        cost.outputs.insert(output.name.clone(), derived.shape.clone());
    }
    Ok(cost)
}

/// Shape and known contents of an initializer or constant tensor.
fn tensor_value(t: &TensorProto) -> Fallible<Value> {
    let shape = t
        .dims
        .iter()
        .map(|&d| u64::try_from(d).map_err(|_| format!("negative dimension {d} in {:?}", t.dims)))
        .collect::<Fallible<Vec<u64>>>()?;
    let count = elements(&shape)?;
    if count > MAX_FOLDED as u64 {
        return Ok(Value::of_shape(shape));
    }
    let count = count as usize;
    let raw = &t.raw_data[..];
    let from_raw = |width: usize| (raw.len() == count * width).then(|| raw.chunks_exact(width));
    let ints = match t.data_type {
        INT64 if !raw.is_empty() => {
            from_raw(8).map(|c| c.map(|b| i64::from_le_bytes(b.try_into().unwrap_or([0; 8]))).collect())
        }
        INT64 => (t.int64_data.len() == count).then(|| t.int64_data.clone()),
        INT32 if !raw.is_empty() => from_raw(4)
            .map(|c| c.map(|b| i64::from(i32::from_le_bytes(b.try_into().unwrap_or([0; 4])))).collect()),
        INT32 => (t.int32_data.len() == count).then(|| t.int32_data.iter().map(|&v| i64::from(v)).collect()),
        _ => None,
    };
    let floats = match t.data_type {
        FLOAT if !raw.is_empty() => from_raw(4)
            .map(|c| c.map(|b| f64::from(f32::from_le_bytes(b.try_into().unwrap_or([0; 4])))).collect()),
        FLOAT => (t.float_data.len() == count).then(|| t.float_data.iter().map(|&v| f64::from(v)).collect()),
        FLOAT16 if !raw.is_empty() => from_raw(2).map(|c| {
            c.map(|b| f64::from(half::f16::from_le_bytes(b.try_into().unwrap_or([0; 2])).to_f32())).collect()
        }),
        FLOAT16 => (t.int32_data.len() == count).then(|| {
            t.int32_data.iter().map(|&v| f64::from(half::f16::from_bits(v as u16).to_f32())).collect()
        }),
        DOUBLE if !raw.is_empty() => {
            from_raw(8).map(|c| c.map(|b| f64::from_le_bytes(b.try_into().unwrap_or([0; 8]))).collect())
        }
        DOUBLE => (t.double_data.len() == count).then(|| t.double_data.clone()),
        _ => None,
    };
    Ok(Value { shape, ints, floats })
}

/// Product of `dims`, erroring on overflow.
fn elements(dims: &[u64]) -> Fallible<u64> {
    product(dims.iter().copied())
}

fn product(factors: impl IntoIterator<Item = u64>) -> Fallible<u64> {
    factors
        .into_iter()
        .try_fold(1u64, |acc, d| acc.checked_mul(d))
        .ok_or_else(|| "element or MAC count overflows 64 bits".to_string())
}

/// NumPy broadcasting of `shapes`.
fn broadcast(shapes: &[&[u64]]) -> Fallible<Vec<u64>> {
    let rank = shapes.iter().map(|s| s.len()).max().unwrap_or(0);
    let mut out = vec![1u64; rank];
    for shape in shapes {
        for (i, &d) in shape.iter().rev().enumerate() {
            let o = &mut out[rank - 1 - i];
            if *o == 1 {
                *o = d;
            } else if d != 1 && d != *o {
                return Err(format!("shapes {shapes:?} do not broadcast"));
            }
        }
    }
    Ok(out)
}

/// `axis` (possibly negative) as an index into `rank` dimensions.
fn axis_index(axis: i64, rank: usize) -> Fallible<usize> {
    let r = rank as i64;
    let a = if axis < 0 { axis + r } else { axis };
    if (0..r).contains(&a) {
        Ok(a as usize)
    } else {
        Err(format!("axis {axis} out of range for rank {rank}"))
    }
}

fn attr_i(node: &NodeProto, name: &str, default: i64) -> i64 {
    attribute(node, name).map_or(default, |a| a.i)
}

fn attr_ints<'a>(node: &'a NodeProto, name: &str) -> Option<&'a [i64]> {
    attribute(node, name).map(|a| a.ints.as_slice())
}

fn attr_s(node: &NodeProto, name: &str) -> Option<String> {
    attribute(node, name).map(|a| String::from_utf8_lossy(&a.s).into_owned())
}

/// `ints` as non-negative sizes.
fn as_sizes(ints: &[i64], what: &str) -> Fallible<Vec<u64>> {
    ints.iter()
        .map(|&v| u64::try_from(v).map_err(|_| format!("{what}: negative value {v} in {ints:?}")))
        .collect()
}

/// Operators whose (first) output has the shape of their first input.
const SAME_SHAPE_OPS: [&str; 44] = [
    "Identity",
    "QuantizeLinear",
    "DequantizeLinear",
    "Cast",
    "CastLike",
    "Neg",
    "Abs",
    "Relu",
    "LeakyRelu",
    "Sigmoid",
    "HardSigmoid",
    "HardSwish",
    "Tanh",
    "Exp",
    "Log",
    "Sqrt",
    "Reciprocal",
    "Erf",
    "Gelu",
    "Floor",
    "Ceil",
    "Round",
    "Sign",
    "Not",
    "Clip",
    "Softmax",
    "LogSoftmax",
    "Hardmax",
    "Softplus",
    "Softsign",
    "Elu",
    "Selu",
    "Celu",
    "Mish",
    "Sin",
    "Cos",
    "ThresholdedRelu",
    "BatchNormalization",
    "InstanceNormalization",
    "LayerNormalization",
    "LpNormalization",
    "MeanVarianceNormalization",
    "LRN",
    "Dropout",
];

/// Operators whose output is the broadcast of all their inputs.
const BROADCAST_OPS: [&str; 19] = [
    "Add",
    "Sub",
    "Mul",
    "Div",
    "Pow",
    "Mod",
    "Max",
    "Min",
    "Sum",
    "Mean",
    "PRelu",
    "Equal",
    "Less",
    "Greater",
    "LessOrEqual",
    "GreaterOrEqual",
    "And",
    "Or",
    "Where",
];

/// Reductions with `axes` and `keepdims`.
const REDUCE_OPS: [&str; 10] = [
    "ReduceMean",
    "ReduceSum",
    "ReduceMax",
    "ReduceMin",
    "ReduceProd",
    "ReduceL1",
    "ReduceL2",
    "ReduceLogSum",
    "ReduceLogSumExp",
    "ReduceSumSquare",
];

/// The output values of `node` (in order; fewer than its outputs when the trailing ones are not
/// derived) and its MACs, from its input values (`None` for an omitted optional input).
///
/// Shape rules: `Conv`, `ConvTranspose`, `MatMul`, `Gemm`; same-shape elementwise and
/// normalisation operators (`Relu`, `Sigmoid`, `Cast`, `BatchNormalization`, `Softmax`, ...);
/// broadcasting operators (`Add`, `Mul`, `Div`, `Where`, ...); `ScatterElements`, `ScatterND`;
/// `Constant`, `ConstantOfShape`, `Shape`, `Reshape`, `Flatten`, `Transpose`, `Unsqueeze`,
/// `Squeeze`, `Concat`, `Gather`, `Slice`, `Pad`, `Expand`, `Resize`; pooling (`MaxPool`,
/// `AveragePool`, `LpPool` and their global forms); reductions (`ReduceMean`, ...), `ArgMax`,
/// `ArgMin`. Anything else is an error.
fn infer_node(node: &NodeProto, inputs: &[Option<&Value>]) -> Fallible<(Vec<Value>, u64)> {
    let input = |i: usize| -> Fallible<&Value> {
        inputs.get(i).copied().flatten().ok_or_else(|| format!("input {i} is missing"))
    };
    let optional = |i: usize| inputs.get(i).copied().flatten();
    let op = node.op_type.as_str();
    let one = |v: Value| -> Fallible<(Vec<Value>, u64)> { Ok((vec![v], 0)) };
    match op {
        "Conv" => conv(node, input(0)?, input(1)?, optional(2)),
        "ConvTranspose" => conv_transpose(node, input(0)?, input(1)?),
        "MatMul" => matmul(input(0)?, input(1)?),
        "Gemm" => gemm(node, input(0)?, input(1)?, optional(2)),
        "Dropout" => {
            let x = input(0)?;
            Ok((vec![x.clone(), Value::of_shape(x.shape.clone())], 0))
        }
        "Cast" | "CastLike" | "Identity" => {
            let x = input(0)?;
            let to = if op == "Cast" { Some(attr_i(node, "to", FLOAT as i64) as i32) } else { None };
            let to_int = matches!(to, Some(INT64) | Some(INT32));
            let to_float = matches!(to, Some(FLOAT) | Some(FLOAT16) | Some(DOUBLE));
            let v = match to {
                None => x.clone(),
                Some(_) if to_int => Value { floats: None, ..x.clone() },
                Some(_) if to_float => Value {
                    shape: x.shape.clone(),
                    ints: None,
                    floats: x
                        .floats
                        .clone()
                        .or_else(|| x.ints.as_ref().map(|i| i.iter().map(|&v| v as f64).collect())),
                },
                Some(_) => Value::of_shape(x.shape.clone()),
            };
            one(v)
        }
        _ if SAME_SHAPE_OPS.contains(&op) => one(Value::of_shape(input(0)?.shape.clone())),
        _ if BROADCAST_OPS.contains(&op) => {
            let present: Vec<&Value> = inputs.iter().copied().flatten().collect();
            if present.is_empty() {
                return Err("no inputs".into());
            }
            let shapes: Vec<&[u64]> = present.iter().map(|v| v.shape.as_slice()).collect();
            let shape = broadcast(&shapes)?;
            let ints = match (op, present.as_slice()) {
                ("Add" | "Sub" | "Mul", [a, b]) => fold_binary(op, a, b, &shape),
                _ => None,
            };
            one(Value { shape, ints, floats: None })
        }
        "ScatterElements" | "ScatterND" => one(Value::of_shape(input(0)?.shape.clone())),
        "Constant" => one(constant(node)?),
        "ConstantOfShape" => {
            let dims = input(0)?.ints.as_ref().ok_or("the shape input is not a known constant")?;
            one(Value::of_shape(as_sizes(dims, "shape")?))
        }
        "Shape" => {
            let x = input(0)?;
            let rank = x.rank() as i64;
            let clamp = |v: i64| (if v < 0 { v + rank } else { v }).clamp(0, rank) as usize;
            let start = clamp(attr_i(node, "start", 0));
            let end = clamp(attr_i(node, "end", rank));
            let dims: Vec<i64> = x.shape[start..end.max(start)].iter().map(|&d| d as i64).collect();
            one(Value::of_ints(vec![dims.len() as u64], dims))
        }
        "Reshape" => {
            let x = input(0)?;
            let target = input(1)?.ints.as_ref().ok_or("the shape input is not a known constant")?;
            let shape = reshape(&x.shape, target, attr_i(node, "allowzero", 0) != 0)?;
            one(Value { shape, ints: x.ints.clone(), floats: x.floats.clone() })
        }
        "Flatten" => {
            let x = input(0)?;
            let rank = x.rank() as i64;
            let axis = attr_i(node, "axis", 1);
            let axis = if axis < 0 { axis + rank } else { axis };
            if !(0..=rank).contains(&axis) {
                return Err(format!("axis {axis} out of range for rank {rank}"));
            }
            let (a, b) = x.shape.split_at(axis as usize);
            one(Value::of_shape(vec![elements(a)?, elements(b)?]))
        }
        "Transpose" => {
            let x = input(0)?;
            let perm: Vec<usize> = match attr_ints(node, "perm") {
                Some(p) => p.iter().map(|&a| axis_index(a, x.rank())).collect::<Fallible<_>>()?,
                None => (0..x.rank()).rev().collect(),
            };
            let mut sorted = perm.clone();
            sorted.sort_unstable();
            if sorted != (0..x.rank()).collect::<Vec<_>>() {
                return Err(format!("perm {perm:?} is not a permutation of rank {}", x.rank()));
            }
            one(Value::of_shape(perm.iter().map(|&a| x.shape[a]).collect()))
        }
        "Unsqueeze" => {
            let x = input(0)?;
            let axes = axes_of(node, optional(1))?.ok_or("no axes")?;
            let rank = x.rank() + axes.len();
            let mut axes = axes.iter().map(|&a| axis_index(a, rank)).collect::<Fallible<Vec<_>>>()?;
            axes.sort_unstable();
            axes.dedup();
            if axes.len() + x.rank() != rank {
                return Err("repeated axes".into());
            }
            let mut rest = x.shape.iter();
            let shape = (0..rank).map(|i| if axes.contains(&i) { Some(1) } else { rest.next().copied() });
            let shape = shape.collect::<Option<Vec<u64>>>().ok_or("axes out of range")?;
            one(Value { shape, ints: x.ints.clone(), floats: x.floats.clone() })
        }
        "Squeeze" => {
            let x = input(0)?;
            let shape = match axes_of(node, optional(1))? {
                None => x.shape.iter().copied().filter(|&d| d != 1).collect(),
                Some(axes) => {
                    let axes = axes.iter().map(|&a| axis_index(a, x.rank())).collect::<Fallible<Vec<_>>>()?;
                    if let Some(&a) = axes.iter().find(|&&a| x.shape[a] != 1) {
                        return Err(format!("axis {a} of {:?} is not 1", x.shape));
                    }
                    x.shape.iter().enumerate().filter(|(i, _)| !axes.contains(i)).map(|(_, &d)| d).collect()
                }
            };
            one(Value { shape, ints: x.ints.clone(), floats: x.floats.clone() })
        }
        "Concat" => {
            let present: Vec<&Value> = inputs.iter().copied().flatten().collect();
            let first = present.first().ok_or("no inputs")?;
            let axis = axis_index(attr_i(node, "axis", 0), first.rank())?;
            let mut shape = first.shape.clone();
            shape[axis] = 0;
            for v in &present {
                let same_elsewhere = v.rank() == first.rank()
                    && v.shape.iter().zip(&first.shape).enumerate().all(|(i, (a, b))| i == axis || a == b);
                if !same_elsewhere {
                    return Err(format!("input shapes {:?} differ outside axis {axis}", v.shape));
                }
                shape[axis] = shape[axis].checked_add(v.shape[axis]).ok_or("concatenated size overflows")?;
            }
            let ints = if first.rank() == 1 {
                present.iter().map(|v| v.ints.clone()).collect::<Option<Vec<_>>>().map(|p| p.concat())
            } else {
                None
            };
            one(Value { shape, ints, floats: None })
        }
        "Gather" => {
            let (data, indices) = (input(0)?, input(1)?);
            let axis = axis_index(attr_i(node, "axis", 0), data.rank())?;
            let shape: Vec<u64> = [&data.shape[..axis], &indices.shape[..], &data.shape[axis + 1..]].concat();
            let ints = match (&data.ints, &indices.ints) {
                (Some(d), Some(idx)) if data.rank() == 1 => idx
                    .iter()
                    .map(|&i| {
                        let i = if i < 0 { i + d.len() as i64 } else { i };
                        usize::try_from(i).ok().and_then(|i| d.get(i).copied())
                    })
                    .collect::<Option<Vec<i64>>>(),
                _ => None,
            };
            one(Value { shape, ints, floats: None })
        }
        "Slice" => slice(input(0)?, input(1)?, input(2)?, optional(3), optional(4)),
        "Pad" => {
            let x = input(0)?;
            let pads = match optional(1) {
                Some(p) => p.ints.clone().ok_or("the pads input is not a known constant")?,
                None => attr_ints(node, "pads").ok_or("no pads")?.to_vec(),
            };
            let axes: Vec<usize> = match optional(3) {
                Some(a) => a
                    .ints
                    .as_ref()
                    .ok_or("the axes input is not a known constant")?
                    .iter()
                    .map(|&a| axis_index(a, x.rank()))
                    .collect::<Fallible<_>>()?,
                None => (0..x.rank()).collect(),
            };
            if pads.len() != 2 * axes.len() {
                return Err(format!("{} pads for {} axes", pads.len(), axes.len()));
            }
            let mut shape = x.shape.clone();
            for (k, &a) in axes.iter().enumerate() {
                let d = i128::from(shape[a]) + i128::from(pads[k]) + i128::from(pads[k + axes.len()]);
                shape[a] = u64::try_from(d).map_err(|_| format!("padded dimension {a} is negative ({d})"))?;
            }
            one(Value::of_shape(shape))
        }
        "Expand" => {
            let x = input(0)?;
            let target = input(1)?.ints.as_ref().ok_or("the shape input is not a known constant")?;
            let target = as_sizes(target, "shape")?;
            one(Value::of_shape(broadcast(&[&x.shape, &target])?))
        }
        "Resize" => one(Value::of_shape(resize(node, input(0)?, optional(2), optional(3))?)),
        "MaxPool" | "AveragePool" | "LpPool" => {
            let x = input(0)?;
            let kernel = as_sizes(attr_ints(node, "kernel_shape").ok_or("no kernel_shape")?, "kernel_shape")?;
            let spatial = spatial_out(node, &x.shape, &kernel, attr_i(node, "ceil_mode", 0) != 0)?;
            let shape = [&x.shape[..2], &spatial[..]].concat();
            Ok((vec![Value::of_shape(shape.clone()), Value::of_shape(shape)], 0))
        }
        "GlobalAveragePool" | "GlobalMaxPool" | "GlobalLpPool" => {
            let x = input(0)?;
            if x.rank() < 2 {
                return Err(format!("input {:?} has no channel axis", x.shape));
            }
            let shape = x.shape.iter().enumerate().map(|(i, &d)| if i < 2 { d } else { 1 }).collect();
            one(Value::of_shape(shape))
        }
        _ if REDUCE_OPS.contains(&op) => {
            let x = input(0)?;
            let axes = match axes_of(node, optional(1))? {
                Some(a) if !a.is_empty() => a,
                _ if attr_i(node, "noop_with_empty_axes", 0) != 0 => {
                    return one(Value::of_shape(x.shape.clone()))
                }
                _ => (0..x.rank() as i64).collect(),
            };
            one(Value::of_shape(reduce_shape(&x.shape, &axes, attr_i(node, "keepdims", 1) != 0)?))
        }
        "ArgMax" | "ArgMin" => {
            let x = input(0)?;
            let shape = reduce_shape(&x.shape, &[attr_i(node, "axis", 0)], attr_i(node, "keepdims", 1) != 0)?;
            one(Value::of_shape(shape))
        }
        other => Err(format!("no shape rule for operator {other}; cannot count the graph's FLOPs")),
    }
}

/// The value of a `Constant` node (its one `value*` attribute).
fn constant(node: &NodeProto) -> Fallible<Value> {
    let a = node.attribute.first().ok_or("no value attribute")?;
    match a.name.as_str() {
        "value" => tensor_value(a.t.as_ref().ok_or("the value attribute holds no tensor")?),
        "value_int" => Ok(Value::of_ints(vec![], vec![a.i])),
        "value_ints" => Ok(Value::of_ints(vec![a.ints.len() as u64], a.ints.clone())),
        "value_float" => Ok(Value { shape: vec![], ints: None, floats: Some(vec![f64::from(a.f)]) }),
        "value_floats" => Ok(Value {
            shape: vec![a.floats.len() as u64],
            ints: None,
            floats: Some(a.floats.iter().map(|&v| f64::from(v)).collect()),
        }),
        other => Err(format!("constant attribute {other} is not supported")),
    }
}

/// `Add`, `Sub` or `Mul` of two known integer vectors (shape arithmetic), when small.
fn fold_binary(op: &str, a: &Value, b: &Value, shape: &[u64]) -> Option<Vec<i64>> {
    let (x, y) = (a.ints.as_ref()?, b.ints.as_ref()?);
    if shape.len() > 1 {
        return None;
    }
    let n = shape.first().copied().unwrap_or(1) as usize;
    if n > MAX_FOLDED {
        return None;
    }
    let at = |v: &[i64], i: usize| if v.len() == 1 { v.first().copied() } else { v.get(i).copied() };
    (0..n)
        .map(|i| {
            let (p, q) = (at(x, i)?, at(y, i)?);
            match op {
                "Add" => p.checked_add(q),
                "Sub" => p.checked_sub(q),
                _ => p.checked_mul(q),
            }
        })
        .collect()
}

/// The `axes` of `Unsqueeze`, `Squeeze` or a reduction: the input (opset 13 / 18) or the
/// attribute (earlier opsets); `None` when neither is given.
fn axes_of(node: &NodeProto, input: Option<&Value>) -> Fallible<Option<Vec<i64>>> {
    match input {
        Some(v) => Ok(Some(v.ints.clone().ok_or("the axes input is not a known constant")?)),
        None => Ok(attr_ints(node, "axes").map(|a| a.to_vec())),
    }
}

fn reduce_shape(shape: &[u64], axes: &[i64], keepdims: bool) -> Fallible<Vec<u64>> {
    let axes = axes.iter().map(|&a| axis_index(a, shape.len())).collect::<Fallible<Vec<_>>>()?;
    Ok(shape
        .iter()
        .enumerate()
        .filter_map(|(i, &d)| match (axes.contains(&i), keepdims) {
            (false, _) => Some(d),
            (true, true) => Some(1),
            (true, false) => None,
        })
        .collect())
}

fn reshape(input: &[u64], target: &[i64], allow_zero: bool) -> Fallible<Vec<u64>> {
    let total = elements(input)?;
    let mut out = Vec::with_capacity(target.len());
    let mut infer = None;
    for (i, &t) in target.iter().enumerate() {
        match t {
            -1 if infer.is_none() => {
                infer = Some(i);
                out.push(1);
            }
            0 if !allow_zero => out.push(
                *input.get(i).ok_or_else(|| format!("shape {target:?}: no input dimension {i} to copy"))?,
            ),
            t if t >= 0 => out.push(t as u64),
            _ => return Err(format!("invalid target shape {target:?}")),
        }
    }
    let known = elements(&out)?;
    if let Some(i) = infer {
        if known == 0 || total % known != 0 {
            return Err(format!("cannot reshape {input:?} to {target:?}"));
        }
        out[i] = total / known;
    } else if known != total {
        return Err(format!("cannot reshape {input:?} ({total} elements) to {target:?}"));
    }
    Ok(out)
}

fn slice(
    data: &Value,
    starts: &Value,
    ends: &Value,
    axes: Option<&Value>,
    steps: Option<&Value>,
) -> Fallible<(Vec<Value>, u64)> {
    let known = |v: &Value, what: &str| {
        v.ints.clone().ok_or_else(|| format!("the {what} input is not a known constant"))
    };
    let starts = known(starts, "starts")?;
    let ends = known(ends, "ends")?;
    let axes = match axes {
        Some(a) => known(a, "axes")?,
        None => (0..starts.len() as i64).collect(),
    };
    let steps = match steps {
        Some(s) => known(s, "steps")?,
        None => vec![1; starts.len()],
    };
    if ends.len() != starts.len() || axes.len() != starts.len() || steps.len() != starts.len() {
        return Err("starts, ends, axes and steps differ in length".into());
    }
    let mut shape = data.shape.clone();
    let mut ranges = vec![None; data.rank()];
    for k in 0..starts.len() {
        let a = axis_index(axes[k], data.rank())?;
        let dim = i128::from(shape[a]);
        let step = i128::from(steps[k]);
        if step == 0 {
            return Err("step 0".into());
        }
        let norm = |v: i64| if v < 0 { i128::from(v) + dim } else { i128::from(v) };
        let (start, end) = if step > 0 {
            (norm(starts[k]).clamp(0, dim), norm(ends[k]).clamp(0, dim))
        } else {
            (norm(starts[k]).clamp(0, dim - 1), norm(ends[k]).clamp(-1, dim - 1))
        };
        let len = if step > 0 { (end - start + step - 1) / step } else { (start - end - step - 1) / -step };
        shape[a] = len.max(0) as u64;
        ranges[a] = Some((start, step));
    }
    let ints = match (&data.ints, data.rank()) {
        (Some(d), 1) => {
            let (start, step) = ranges[0].unwrap_or((0, 1));
            Some((0..shape[0] as i128).filter_map(|i| d.get((start + i * step) as usize).copied()).collect())
        }
        _ => None,
    };
    Ok((vec![Value { shape, ints, floats: None }], 0))
}

fn resize(node: &NodeProto, x: &Value, scales: Option<&Value>, sizes: Option<&Value>) -> Fallible<Vec<u64>> {
    let axes: Vec<usize> = match attr_ints(node, "axes") {
        Some(a) => a.iter().map(|&a| axis_index(a, x.rank())).collect::<Fallible<_>>()?,
        None => (0..x.rank()).collect(),
    };
    let mut shape = x.shape.clone();
    fn given(v: Option<&Value>) -> Option<&Value> {
        v.filter(|v| v.shape.iter().product::<u64>() > 0)
    }
    if let Some(sizes) = given(sizes) {
        let policy = attr_s(node, "keep_aspect_ratio_policy").unwrap_or_else(|| "stretch".into());
        if policy != "stretch" {
            return Err(format!("keep_aspect_ratio_policy {policy} is not supported"));
        }
        let sizes = as_sizes(sizes.ints.as_ref().ok_or("the sizes input is not a known constant")?, "sizes")?;
        if sizes.len() != axes.len() {
            return Err(format!("{} sizes for {} axes", sizes.len(), axes.len()));
        }
        for (&a, &s) in axes.iter().zip(&sizes) {
            shape[a] = s;
        }
    } else if let Some(scales) = given(scales) {
        let scales = scales.floats.as_ref().ok_or("the scales input is not a known constant")?;
        if scales.len() != axes.len() {
            return Err(format!("{} scales for {} axes", scales.len(), axes.len()));
        }
        for (&a, &s) in axes.iter().zip(scales) {
            if !(s.is_finite() && s > 0.0) {
                return Err(format!("scale {s}"));
            }
            shape[a] = (shape[a] as f64 * s).floor() as u64;
        }
    } else {
        return Err("neither scales nor sizes is given".into());
    }
    Ok(shape)
}

/// The node's INTS attribute `name` with `len` values (`default` each when absent or empty).
fn per_axis(node: &NodeProto, name: &str, default: i64, len: usize) -> Fallible<Vec<i64>> {
    match attr_ints(node, name) {
        Some(v) if v.len() == len => Ok(v.to_vec()),
        None | Some([]) => Ok(vec![default; len]),
        Some(v) => Err(format!("{name} {v:?}: expected {len} values")),
    }
}

/// Checks a window's kernel (no zero size), strides and dilations (at least 1) and pads (not
/// negative).
fn check_window(kernel: &[u64], strides: &[i64], dilations: &[i64], pads: &[i64]) -> Fallible<()> {
    if kernel.contains(&0) || strides.iter().chain(dilations).any(|&v| v < 1) || pads.iter().any(|&p| p < 0) {
        return Err(format!(
            "kernel {kernel:?}, strides {strides:?}, dilations {dilations:?}, pads {pads:?}: invalid window"
        ));
    }
    Ok(())
}

/// Spatial output size of a convolution or pooling window over `x` (`[N, C, spatial...]`) with
/// the node's `strides`, `dilations`, `pads` and `auto_pad`.
fn spatial_out(node: &NodeProto, x: &[u64], kernel: &[u64], ceil_mode: bool) -> Fallible<Vec<u64>> {
    let n = kernel.len();
    if x.len() != n + 2 {
        return Err(format!("input {x:?} does not have {n} spatial dimensions after N and C"));
    }
    let strides = per_axis(node, "strides", 1, n)?;
    let dilations = per_axis(node, "dilations", 1, n)?;
    let pads = per_axis(node, "pads", 0, 2 * n)?;
    check_window(kernel, &strides, &dilations, &pads)?;
    let auto_pad = attr_s(node, "auto_pad").unwrap_or_else(|| "NOTSET".into());
    (0..n)
        .map(|i| {
            let (input, s) = (i128::from(x[i + 2]), i128::from(strides[i]));
            let extent = (i128::from(kernel[i]) - 1) * i128::from(dilations[i]) + 1;
            let (begin, end) = (i128::from(pads[i]), i128::from(pads[i + n]));
            let size = |v: i128| u64::try_from(v).map_err(|_| format!("output size {v} on spatial axis {i}"));
            match auto_pad.as_str() {
                "SAME_UPPER" | "SAME_LOWER" => size((input + s - 1) / s),
                "NOTSET" | "VALID" => {
                    let (begin, end) = if auto_pad == "VALID" { (0, 0) } else { (begin, end) };
                    let span = input + begin + end - extent;
                    if span < 0 {
                        return Err(format!(
                            "window of {extent} does not fit input {input} padded by {begin} + {end}"
                        ));
                    }
                    let mut out = if ceil_mode { (span + s - 1) / s + 1 } else { span / s + 1 };
                    // The last window must start inside the input or its leading padding.
                    if ceil_mode && (out - 1) * s >= input + begin {
                        out -= 1;
                    }
                    size(out)
                }
                other => Err(format!("auto_pad {other}")),
            }
        })
        .collect()
}

fn conv(node: &NodeProto, x: &Value, w: &Value, bias: Option<&Value>) -> Fallible<(Vec<Value>, u64)> {
    let (xs, ws) = (&x.shape, &w.shape);
    if xs.len() < 3 || ws.len() != xs.len() {
        return Err(format!(
            "input {xs:?} and weight {ws:?}: expected [N, C, spatial...] and a weight of that rank"
        ));
    }
    let group = attr_i(node, "group", 1);
    let group = u64::try_from(group).ok().filter(|&g| g >= 1).ok_or_else(|| format!("group {group}"))?;
    let (batch, channels, out_channels, per_group) = (xs[0], xs[1], ws[0], ws[1]);
    if per_group.checked_mul(group) != Some(channels) || out_channels % group != 0 {
        return Err(format!("input {xs:?}, weight {ws:?} and group {group} disagree on the channels"));
    }
    let kernel = &ws[2..];
    if let Some(k) = attr_ints(node, "kernel_shape") {
        if as_sizes(k, "kernel_shape")? != kernel {
            return Err(format!("kernel_shape {k:?} differs from the weight {ws:?}"));
        }
    }
    if let Some(b) = bias {
        if b.shape != [out_channels] {
            return Err(format!("bias {:?} for {out_channels} output channels", b.shape));
        }
    }
    let spatial = spatial_out(node, xs, kernel, false)?;
    let macs = product([batch, out_channels, elements(&spatial)?, per_group, elements(kernel)?])?;
    let shape = [&[batch, out_channels][..], &spatial[..]].concat();
    Ok((vec![Value::of_shape(shape)], macs))
}

fn conv_transpose(node: &NodeProto, x: &Value, w: &Value) -> Fallible<(Vec<Value>, u64)> {
    let (xs, ws) = (&x.shape, &w.shape);
    if xs.len() < 3 || ws.len() != xs.len() {
        return Err(format!(
            "input {xs:?} and weight {ws:?}: expected [N, C, spatial...] and a weight of that rank"
        ));
    }
    let n = xs.len() - 2;
    let group = attr_i(node, "group", 1);
    let group = u64::try_from(group).ok().filter(|&g| g >= 1).ok_or_else(|| format!("group {group}"))?;
    let (batch, channels, per_group) = (xs[0], xs[1], ws[1]);
    if ws[0] != channels || channels % group != 0 {
        return Err(format!("input {xs:?}, weight {ws:?} and group {group} disagree on the channels"));
    }
    let kernel = &ws[2..];
    let strides = per_axis(node, "strides", 1, n)?;
    let dilations = per_axis(node, "dilations", 1, n)?;
    let output_padding = per_axis(node, "output_padding", 0, n)?;
    let pads = per_axis(node, "pads", 0, 2 * n)?;
    check_window(kernel, &strides, &dilations, &pads)?;
    if output_padding.iter().any(|&p| p < 0) {
        return Err(format!("output_padding {output_padding:?}"));
    }
    let auto_pad = attr_s(node, "auto_pad").unwrap_or_else(|| "NOTSET".into());
    let spatial: Vec<u64> = match attr_ints(node, "output_shape") {
        Some(s) if s.len() == n || s.len() == n + 2 => as_sizes(&s[s.len() - n..], "output_shape")?,
        Some(s) => return Err(format!("output_shape {s:?}: expected {n} values")),
        None => (0..n)
            .map(|i| {
                let (input, s) = (i128::from(xs[i + 2]), i128::from(strides[i]));
                let size =
                    |v: i128| u64::try_from(v).map_err(|_| format!("output size {v} on spatial axis {i}"));
                match auto_pad.as_str() {
                    "SAME_UPPER" | "SAME_LOWER" => size(input * s),
                    "NOTSET" | "VALID" => {
                        let (b, e) = if auto_pad == "VALID" {
                            (0, 0)
                        } else {
                            (i128::from(pads[i]), i128::from(pads[i + n]))
                        };
                        let extent = (i128::from(kernel[i]) - 1) * i128::from(dilations[i]) + 1;
                        size(s * (input - 1) + i128::from(output_padding[i]) + extent - b - e)
                    }
                    other => Err(format!("auto_pad {other}")),
                }
            })
            .collect::<Fallible<_>>()?,
    };
    let macs = product([batch, channels, per_group, elements(kernel)?, elements(&xs[2..])?])?;
    let out_channels = per_group.checked_mul(group).ok_or("output channels overflow")?;
    let shape = [&[batch, out_channels][..], &spatial[..]].concat();
    Ok((vec![Value::of_shape(shape)], macs))
}

fn matmul(a: &Value, b: &Value) -> Fallible<(Vec<Value>, u64)> {
    let (sa, sb) = (&a.shape, &b.shape);
    if sa.is_empty() || sb.is_empty() {
        return Err(format!("scalar operand ({sa:?} x {sb:?})"));
    }
    let a2: Vec<u64> = if sa.len() == 1 { vec![1, sa[0]] } else { sa.clone() };
    let b2: Vec<u64> = if sb.len() == 1 { vec![sb[0], 1] } else { sb.clone() };
    let (m, k) = (a2[a2.len() - 2], a2[a2.len() - 1]);
    let (k2, n) = (b2[b2.len() - 2], b2[b2.len() - 1]);
    if k != k2 {
        return Err(format!("inner dimensions of {sa:?} x {sb:?} differ"));
    }
    let batch = broadcast(&[&a2[..a2.len() - 2], &b2[..b2.len() - 2]])?;
    let mut shape = batch.clone();
    if sa.len() > 1 {
        shape.push(m);
    }
    if sb.len() > 1 {
        shape.push(n);
    }
    let macs = product([elements(&batch)?, m, k, n])?;
    Ok((vec![Value::of_shape(shape)], macs))
}

fn gemm(node: &NodeProto, a: &Value, b: &Value, c: Option<&Value>) -> Fallible<(Vec<Value>, u64)> {
    let (sa, sb) = (&a.shape, &b.shape);
    if sa.len() != 2 || sb.len() != 2 {
        return Err(format!("operands {sa:?} x {sb:?} are not matrices"));
    }
    let (m, k) = if attr_i(node, "transA", 0) != 0 { (sa[1], sa[0]) } else { (sa[0], sa[1]) };
    let (k2, n) = if attr_i(node, "transB", 0) != 0 { (sb[1], sb[0]) } else { (sb[0], sb[1]) };
    if k != k2 {
        return Err(format!("inner dimensions of {sa:?} x {sb:?} differ (transA / transB applied)"));
    }
    if let Some(c) = c {
        if broadcast(&[&c.shape, &[m, n]])? != [m, n] {
            return Err(format!("C {:?} does not broadcast to [{m}, {n}]", c.shape));
        }
    }
    Ok((vec![Value::of_shape(vec![m, n])], product([m, k, n])?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::macs::student_cost;
    use crate::model::StudentConfig;
    use crate::onnx::graph::{i64_tensor, int_attribute, node};
    use lidar2map::model_meta::OUTPUT_LOGITS;
    use lidar2map::GridSpec;
    use onnx_ir::{AttributeProto, AttributeType, GraphProto, ValueInfoProto};

    /// A dimension of a test input: static or symbolic.
    enum Dim {
        Fixed(i64),
        Param(&'static str),
    }

    fn value_info(name: &str, dims: &[Dim]) -> ValueInfoProto {
        let mut info = ValueInfoProto::new();
        info.name = name.into();
        let tensor = info.type_.mut_or_insert_default().mut_tensor_type();
        tensor.elem_type = FLOAT;
        let shape = tensor.shape.mut_or_insert_default();
        for d in dims {
            shape.dim.push(Default::default());
            let last = shape.dim.last_mut().unwrap();
            match d {
                Dim::Fixed(v) => last.set_dim_value(*v),
                Dim::Param(p) => last.set_dim_param(p.to_string()),
            }
        }
        info
    }

    fn weight(name: &str, dims: &[i64]) -> TensorProto {
        let mut t = TensorProto::new();
        t.name = name.into();
        t.data_type = FLOAT;
        t.dims = dims.to_vec();
        t
    }

    fn ints_attribute(name: &str, values: &[i64]) -> AttributeProto {
        let mut a = AttributeProto::new();
        a.name = name.into();
        a.type_ = AttributeType::INTS.into();
        a.ints = values.to_vec();
        a
    }

    fn model(
        inputs: Vec<ValueInfoProto>,
        inits: Vec<TensorProto>,
        nodes: Vec<NodeProto>,
        output: &str,
    ) -> ModelProto {
        let mut g = GraphProto::new();
        g.input = inputs;
        g.initializer = inits;
        g.node = nodes;
        g.output = vec![{
            let mut o = ValueInfoProto::new();
            o.name = output.into();
            o
        }];
        let mut m = ModelProto::new();
        *m.graph.mut_or_insert_default() = g;
        m
    }

    fn fixed(dims: &[i64]) -> Vec<Dim> {
        dims.iter().map(|&d| Dim::Fixed(d)).collect()
    }

    /// Grouped, strided, padded and dilated convolutions, a transposed convolution, a Gemm with
    /// transB and a batched MatMul: MACs by the formulas, shapes as ONNX Runtime derives them.
    #[test]
    fn matrix_operators_count_by_their_formulas() {
        let mut conv = node("Conv", "c", &["x", "w", "b"], &["y"]);
        conv.attribute = vec![
            int_attribute("group", 4),
            ints_attribute("strides", &[2, 1]),
            ints_attribute("pads", &[1, 0, 2, 3]),
            ints_attribute("dilations", &[2, 1]),
        ];
        // x [2, 8, 17, 10], w [12, 2, 3, 5]: rows (17 + 3 - 5) / 2 + 1 = 8, cols (10 + 3 - 5) + 1 = 9.
        let m = model(
            vec![value_info("x", &fixed(&[2, 8, 17, 10]))],
            vec![weight("w", &[12, 2, 3, 5]), weight("b", &[12])],
            vec![conv],
            "y",
        );
        let cost = count_model(&m, 0).unwrap();
        assert_eq!(cost.outputs["y"], [2, 12, 8, 9]);
        assert_eq!(cost.macs(), 2 * 12 * 8 * 9 * 2 * 3 * 5);
        assert_eq!(cost.flops(), 2 * cost.macs());

        let mut same = node("Conv", "s", &["x", "w"], &["y"]);
        same.attribute = vec![ints_attribute("strides", &[3, 3]), {
            let mut a = AttributeProto::new();
            a.name = "auto_pad".into();
            a.type_ = AttributeType::STRING.into();
            a.s = b"SAME_UPPER".to_vec().into();
            a
        }];
        let m = model(
            vec![value_info("x", &fixed(&[1, 3, 10, 11]))],
            vec![weight("w", &[4, 3, 3, 3])],
            vec![same],
            "y",
        );
        assert_eq!(count_model(&m, 0).unwrap().outputs["y"], [1, 4, 4, 4]);

        let mut up = node("ConvTranspose", "t", &["x", "w"], &["y"]);
        up.attribute = vec![
            ints_attribute("strides", &[2, 2]),
            ints_attribute("pads", &[1, 1, 1, 1]),
            ints_attribute("output_padding", &[1, 0]),
            int_attribute("group", 2),
        ];
        // x [1, 6, 5, 7], w [6, 3, 4, 4]: out 2 * (5 - 1) + 1 + 4 - 2 = 11, 2 * 6 + 4 - 2 = 14.
        let m = model(
            vec![value_info("x", &fixed(&[1, 6, 5, 7]))],
            vec![weight("w", &[6, 3, 4, 4])],
            vec![up],
            "y",
        );
        let cost = count_model(&m, 0).unwrap();
        assert_eq!(cost.outputs["y"], [1, 6, 11, 14]);
        assert_eq!(cost.macs(), 6 * 3 * 16 * 5 * 7);

        let mut gemm = node("Gemm", "g", &["a", "b", "c"], &["y"]);
        gemm.attribute = vec![int_attribute("transB", 1)];
        let m = model(
            vec![value_info("a", &[Dim::Param(POINT_AXIS), Dim::Fixed(15)])],
            vec![weight("b", &[32, 15]), weight("c", &[32])],
            vec![gemm],
            "y",
        );
        let cost = count_model(&m, 1000).unwrap();
        assert_eq!(cost.outputs["y"], [1000, 32]);
        assert_eq!(cost.macs(), 1000 * 15 * 32);

        let m = model(
            vec![value_info("a", &fixed(&[3, 1, 4, 5])), value_info("b", &fixed(&[7, 5, 6]))],
            vec![],
            vec![node("MatMul", "mm", &["a", "b"], &["y"])],
            "y",
        );
        let cost = count_model(&m, 0).unwrap();
        assert_eq!(cost.outputs["y"], [3, 7, 4, 6]);
        assert_eq!(cost.macs(), 3 * 7 * 4 * 5 * 6);
        assert_eq!(
            cost.by_op["MatMul"],
            OpTally { nodes: 1, macs: cost.macs(), output_elements: 3 * 7 * 4 * 6 }
        );
    }

    /// Shape arithmetic (Shape, Gather, Concat, Reshape with -1) and the elementwise tally.
    #[test]
    fn shapes_flow_through_layout_operators() {
        let nodes = vec![
            node("Shape", "shape", &["x"], &["s"]),
            node("Gather", "first", &["s", "zero"], &["n"]),
            node("Concat", "target", &["n", "minus_one"], &["t"]),
            node("Reshape", "flat", &["x", "t"], &["f"]),
            node("Relu", "relu", &["f"], &["r"]),
            node("Add", "add", &["r", "bias"], &["y"]),
        ];
        let mut concat_axis = nodes;
        concat_axis[2].attribute = vec![int_attribute("axis", 0)];
        let m = model(
            vec![value_info("x", &[Dim::Param(POINT_AXIS), Dim::Fixed(3), Dim::Fixed(4)])],
            vec![i64_tensor("zero", &[0]), i64_tensor("minus_one", &[-1]), weight("bias", &[12])],
            concat_axis,
            "y",
        );
        let cost = count_model(&m, 5).unwrap();
        assert_eq!(cost.outputs["y"], [5, 12]);
        assert_eq!(cost.macs(), 0);
        assert_eq!(cost.elementwise_outputs(), 2 * 60, "Relu and Add, not the layout operators");

        let mut scales = weight("scales", &[4]);
        scales.raw_data =
            [1f32, 1.0, 2.0, 2.0].iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>().into();
        let mut pool = node("MaxPool", "pool", &["x"], &["p"]);
        pool.attribute = vec![
            ints_attribute("kernel_shape", &[3, 3]),
            ints_attribute("strides", &[2, 2]),
            int_attribute("ceil_mode", 1),
        ];
        let mut transpose = node("Transpose", "nhwc", &["d"], &["t"]);
        transpose.attribute = vec![ints_attribute("perm", &[0, 2, 3, 1])];
        let mut reduce = node("ReduceSum", "sum", &["q", "one"], &["y"]);
        reduce.attribute = vec![int_attribute("keepdims", 0)];
        let nodes = vec![
            pool,                                                         // [1, 4, 5, 5]
            node("Resize", "up", &["p", "", "scales"], &["r"]),           // [1, 4, 10, 10]
            node("Slice", "crop", &["r", "start", "end", "two"], &["c"]), // [1, 4, 8, 10]
            node("Pad", "pad", &["c", "pads"], &["d"]),                   // [1, 4, 10, 10]
            transpose,                                                    // [1, 10, 10, 4]
            node("Flatten", "flat", &["t"], &["f"]),                      // [1, 400]
            node("Unsqueeze", "unsq", &["f", "zero"], &["u"]),            // [1, 1, 400]
            node("Squeeze", "sq", &["u", "zero"], &["q"]),                // [1, 400]
            reduce,                                                       // [1]
        ];
        let m = model(
            vec![value_info("x", &fixed(&[1, 4, 10, 10]))],
            vec![
                scales,
                i64_tensor("start", &[1]),
                i64_tensor("end", &[-1]),
                i64_tensor("two", &[2]),
                i64_tensor("pads", &[0, 0, 1, 0, 0, 0, 1, 0]),
                i64_tensor("zero", &[0]),
                i64_tensor("one", &[1]),
            ],
            nodes,
            "y",
        );
        let cost = count_model(&m, 0).unwrap();
        assert_eq!(cost.outputs["y"], [1]);
        assert_eq!(cost.by_op["MaxPool"].output_elements, 100);
        assert_eq!(cost.by_op["Slice"].output_elements, 320);
        assert_eq!(cost.by_op["Transpose"].output_elements, 400);
    }

    #[test]
    fn unknown_operators_and_shapes_are_errors_naming_the_node() {
        let m = model(
            vec![value_info("x", &fixed(&[4, 4]))],
            vec![],
            vec![node("Relu", "fine", &["x"], &["r"]), node("Einsum", "mystery", &["r", "r"], &["y"])],
            "y",
        );
        let e = count_model(&m, 0).unwrap_err();
        assert!(matches!(e, Error::Model { .. }), "{e:?}");
        let e = e.to_string();
        assert!(e.contains("mystery") && e.contains("Einsum") && e.contains("no shape rule"), "{e}");

        let mut custom = node("Relu", "vendor", &["x"], &["y"]);
        custom.domain = "com.microsoft".into();
        let e = count_model(&model(vec![value_info("x", &fixed(&[4]))], vec![], vec![custom], "y"), 0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("vendor") && e.contains("com.microsoft"), "{e}");

        let m = model(
            vec![value_info("x", &[Dim::Param("batch"), Dim::Fixed(4)])],
            vec![],
            vec![node("Relu", "r", &["x"], &["y"])],
            "y",
        );
        let e = count_model(&m, 10).unwrap_err().to_string();
        assert!(e.contains("graph input x") && e.contains("`batch`"), "{e}");

        // A reshape whose target is computed at run time cannot be followed.
        let m = model(
            vec![value_info("x", &fixed(&[4, 4])), value_info("t", &fixed(&[2]))],
            vec![],
            vec![node("Reshape", "dyn", &["x", "t"], &["y"])],
            "y",
        );
        let e = count_model(&m, 0).unwrap_err().to_string();
        assert!(e.contains("dyn") && e.contains("Reshape") && e.contains("not a known constant"), "{e}");

        let m = model(
            vec![value_info("x", &fixed(&[1, 3, 8, 8]))],
            vec![weight("w", &[4, 2, 3, 3])],
            vec![node("Conv", "bad", &["x", "w"], &["y"])],
            "y",
        );
        let e = count_model(&m, 0).unwrap_err().to_string();
        assert!(e.contains("bad") && e.contains("channels"), "{e}");

        let mut m = model(
            vec![value_info("x", &fixed(&[2, 3]))],
            vec![],
            vec![node("Relu", "r", &["x"], &["y"])],
            "y",
        );
        m.graph.mut_or_insert_default().output = vec![value_info("y", &fixed(&[3, 2]))];
        let e = count_model(&m, 0).unwrap_err().to_string();
        assert!(e.contains("graph output y") && e.contains("declared shape [3, 2]"), "{e}");

        let e = count_file(Path::new("/nonexistent/model.onnx"), 1).unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e:?}");
    }

    /// The configurations the graph count is checked on: small widths, grids with odd sides
    /// (strided sizes round down), 1 to 6 BEV-FPD layers, a stem narrower than the first stage
    /// (a 1x1 projection in stage 1) or not, 2 or 4 classes.
    fn configs() -> Vec<(&'static str, StudentConfig)> {
        let edge = StudentConfig::edge();
        let mut one_layer = StudentConfig::edge();
        one_layer.fpd_layers = 1;
        one_layer.grid = GridSpec { resolution_m: 30.0 / 45.0, ..GridSpec::MAP_SETTING };
        let mut six = StudentConfig::edge();
        six.fpd_layers = 6;
        six.grid = GridSpec { resolution_m: 1.2, ..GridSpec::MAP_SETTING };
        six.widths.fpd_stem = 12;
        six.widths.point = 5;
        let mut vehicle = StudentConfig::vehicle_setting_2();
        vehicle.widths = crate::model::StudentWidths::edge();
        vehicle.grid = GridSpec { resolution_m: 4.0, ..GridSpec::VEHICLE_SETTING_2 };
        vehicle.fpd_layers = 2;
        vec![
            ("edge", edge),
            ("edge, 1 layer, 45 x 90", one_layer),
            ("6 layers, 25 x 50, stem 12", six),
            ("vehicle 2, 2 layers, 25 x 25", vehicle),
        ]
    }

    /// The graph count of exported students equals the analytical count from their config,
    /// exactly, for the FP32 and the FP16 file and several point counts; the derived logits
    /// have the grid's shape.
    #[test]
    fn exported_students_count_as_their_config() {
        for (what, config) in configs() {
            let dir = tempfile::tempdir().unwrap();
            let out = super::super::export_untrained(&config, 3, dir.path()).unwrap();
            for points in [0, 1, 1009, 34_688, 81_920] {
                let expected = student_cost(&config, points).macs();
                let fp32 = count_file(&out.fp32, points).unwrap();
                let fp16 = count_file(&out.fp16, points).unwrap();
                assert_eq!(fp32.macs(), expected, "{what}, {points} points, fp32");
                assert_eq!(fp16.macs(), expected, "{what}, {points} points, fp16");
                assert_eq!(fp16.elementwise_outputs(), fp32.elementwise_outputs(), "{what}");
                assert_eq!(fp16.by_op["Conv"], fp32.by_op["Conv"], "{what}");
                assert!(fp16.by_op.contains_key("Cast") && !fp32.by_op.contains_key("Cast"), "{what}");
                let logits =
                    [1, config.classes.len() as u64, config.grid.rows() as u64, config.grid.cols() as u64];
                assert_eq!(fp32.outputs[OUTPUT_LOGITS], logits, "{what}");
                assert_eq!(fp32.by_op["MatMul"].macs, (points * 15 * config.widths.point) as u64, "{what}");
            }
        }
    }
}
