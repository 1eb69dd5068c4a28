//! Small helpers over the ONNX protobuf (`onnx_ir`'s re-exported `ModelProto`): element types,
//! node and tensor construction, and graph queries used by the post-passes.

use std::collections::BTreeMap;

use lidar2map::{Error, Result};
use onnx_ir::{AttributeProto, AttributeType, GraphProto, ModelProto, NodeProto, TensorProto};

/// ONNX `TensorProto.DataType` FLOAT.
pub const FLOAT: i32 = 1;
/// ONNX `TensorProto.DataType` UINT8.
pub const UINT8: i32 = 2;
/// ONNX `TensorProto.DataType` INT8.
pub const INT8: i32 = 3;
/// ONNX `TensorProto.DataType` INT32.
pub const INT32: i32 = 6;
/// ONNX `TensorProto.DataType` INT64.
pub const INT64: i32 = 7;
/// ONNX `TensorProto.DataType` BOOL.
pub const BOOL: i32 = 9;
/// ONNX `TensorProto.DataType` FLOAT16.
pub const FLOAT16: i32 = 10;

/// The model's graph, or an error naming the missing part.
pub fn graph(model: &ModelProto) -> Result<&GraphProto> {
    model.graph.as_ref().ok_or_else(|| Error::Internal("exported ONNX model has no graph".into()))
}

/// The model's graph, mutably.
pub fn graph_mut(model: &mut ModelProto) -> Result<&mut GraphProto> {
    model.graph.as_mut().ok_or_else(|| Error::Internal("exported ONNX model has no graph".into()))
}

/// A node with the given operator, name, inputs and outputs (default domain, no attributes).
pub fn node(op_type: &str, name: &str, inputs: &[&str], outputs: &[&str]) -> NodeProto {
    let mut node = NodeProto::new();
    node.op_type = op_type.into();
    node.name = name.into();
    node.input = inputs.iter().map(|s| s.to_string()).collect();
    node.output = outputs.iter().map(|s| s.to_string()).collect();
    node
}

/// An INT attribute.
pub fn int_attribute(name: &str, value: i64) -> AttributeProto {
    let mut attribute = AttributeProto::new();
    attribute.name = name.into();
    attribute.type_ = AttributeType::INT.into();
    attribute.i = value;
    attribute
}

/// A TENSOR attribute.
pub fn tensor_attribute(name: &str, value: TensorProto) -> AttributeProto {
    let mut attribute = AttributeProto::new();
    attribute.name = name.into();
    attribute.type_ = AttributeType::TENSOR.into();
    *attribute.t.mut_or_insert_default() = value;
    attribute
}

/// The attribute `name` of `node`, if present.
pub fn attribute<'a>(node: &'a NodeProto, name: &str) -> Option<&'a AttributeProto> {
    node.attribute.iter().find(|a| a.name == name)
}

/// A 1-D INT64 tensor.
pub fn i64_tensor(name: &str, values: &[i64]) -> TensorProto {
    let mut tensor = TensorProto::new();
    tensor.name = name.into();
    tensor.data_type = INT64;
    tensor.dims = vec![values.len() as i64];
    tensor.raw_data = values.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>().into();
    tensor
}

/// A `[1]` tensor of the float type `data_type` (FLOAT or FLOAT16) holding `value`.
pub fn float_scalar_tensor(data_type: i32, value: f32) -> Result<TensorProto> {
    let mut tensor = TensorProto::new();
    tensor.data_type = data_type;
    tensor.dims = vec![1];
    tensor.raw_data = match data_type {
        FLOAT => value.to_le_bytes().to_vec().into(),
        FLOAT16 => half::f16::from_f32(value).to_le_bytes().to_vec().into(),
        other => return Err(Error::Internal(format!("float scalar of non-float ONNX type {other}"))),
    };
    Ok(tensor)
}

/// The values of a FLOAT tensor (`raw_data` little-endian or `float_data`), checked against
/// its dims.
pub fn float_values(tensor: &TensorProto) -> Result<Vec<f32>> {
    if tensor.data_type != FLOAT {
        return Err(Error::Internal(format!("tensor {} is not FLOAT", tensor.name)));
    }
    let values: Vec<f32> = if !tensor.raw_data.is_empty() {
        if !tensor.raw_data.len().is_multiple_of(4) {
            return Err(Error::Internal(format!(
                "tensor {}: raw_data length not a multiple of 4",
                tensor.name
            )));
        }
        tensor.raw_data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
    } else {
        tensor.float_data.clone()
    };
    if values.len() != element_count(tensor) {
        return Err(Error::Internal(format!(
            "tensor {}: {} values for dims {:?}",
            tensor.name,
            values.len(),
            tensor.dims
        )));
    }
    Ok(values)
}

/// A tensor named `name` of ONNX type `data_type` with `dims` and little-endian `raw_data`.
pub fn raw_tensor(name: &str, data_type: i32, dims: &[i64], raw_data: Vec<u8>) -> TensorProto {
    let mut tensor = TensorProto::new();
    tensor.name = name.into();
    tensor.data_type = data_type;
    tensor.dims = dims.to_vec();
    tensor.raw_data = raw_data.into();
    tensor
}

/// A FLOAT tensor named `name` holding `values` with `dims`.
pub fn f32_tensor(name: &str, dims: &[i64], values: &[f32]) -> TensorProto {
    raw_tensor(name, FLOAT, dims, values.iter().flat_map(|v| v.to_le_bytes()).collect())
}

/// A FLOAT attribute.
pub fn float_attribute(name: &str, value: f32) -> AttributeProto {
    let mut attribute = AttributeProto::new();
    attribute.name = name.into();
    attribute.type_ = AttributeType::FLOAT.into();
    attribute.f = value;
    attribute
}

/// Number of elements of a tensor from its dims.
pub fn element_count(tensor: &TensorProto) -> usize {
    tensor.dims.iter().map(|&d| d.max(0) as usize).product()
}

/// Whether `data_type` is a floating-point ONNX type this project uses.
pub fn is_float(data_type: i32) -> bool {
    data_type == FLOAT || data_type == FLOAT16
}

/// Element type of every named value of the graph: inputs, initializers and node outputs
/// (inferred per operator). Errors on an operator whose output type rule is unknown.
pub fn value_types(graph: &GraphProto) -> Result<BTreeMap<String, i32>> {
    let mut types = BTreeMap::new();
    for input in &graph.input {
        types.insert(input.name.clone(), input.type_.tensor_type().elem_type);
    }
    for init in &graph.initializer {
        types.insert(init.name.clone(), init.data_type);
    }
    for node in &graph.node {
        let first = || {
            node.input
                .iter()
                .find(|name| !name.is_empty())
                .and_then(|name| types.get(name).copied())
                .ok_or_else(|| {
                    Error::Internal(format!(
                        "ONNX node {} ({}) reads a value of unknown type",
                        node.name, node.op_type
                    ))
                })
        };
        let out_type = match node.op_type.as_str() {
            "Cast" => attribute(node, "to").map(|a| a.i as i32).unwrap_or(FLOAT),
            "ConstantOfShape" => {
                attribute(node, "value").and_then(|a| a.t.as_ref()).map(|t| t.data_type).unwrap_or(FLOAT)
            }
            "Shape" | "ArgMax" | "ArgMin" => INT64,
            "MatMul" | "Reshape" | "Add" | "Sub" | "Mul" | "Div" | "Neg" | "Abs" | "Relu" | "Sigmoid"
            | "Exp" | "Log" | "Sqrt" | "Tanh" | "BatchNormalization" | "Conv" | "Resize" | "Concat"
            | "ScatterElements" | "Slice" | "Gather" | "Identity" | "Pad" | "Unsqueeze" | "Squeeze" => {
                first()?
            }
            other => {
                return Err(Error::Internal(format!(
                    "ONNX post-pass: no type rule for operator {other} (node {})",
                    node.name
                )))
            }
        };
        for output in &node.output {
            types.insert(output.clone(), out_type);
        }
    }
    Ok(types)
}

/// For each value name, the indices of the nodes that read it.
pub fn consumers(graph: &GraphProto) -> BTreeMap<String, Vec<usize>> {
    let mut map: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, node) in graph.node.iter().enumerate() {
        for input in node.input.iter().filter(|n| !n.is_empty()) {
            map.entry(input.clone()).or_default().push(i);
        }
    }
    map
}

/// Renames every reference to value `from` (node inputs/outputs, graph inputs/outputs,
/// value infos, initializers) to `to`.
pub fn rename_value(graph: &mut GraphProto, from: &str, to: &str) {
    for node in graph.node.iter_mut() {
        for name in node.input.iter_mut().chain(node.output.iter_mut()) {
            if name == from {
                *name = to.to_string();
            }
        }
    }
    for info in graph.input.iter_mut().chain(graph.output.iter_mut()).chain(graph.value_info.iter_mut()) {
        if info.name == from {
            info.name = to.to_string();
        }
    }
    for init in graph.initializer.iter_mut() {
        if init.name == from {
            init.name = to.to_string();
        }
    }
}

/// Whether any value, node or initializer of the graph is already called `name`.
pub fn name_in_use(graph: &GraphProto, name: &str) -> bool {
    graph.node.iter().any(|n| n.name == name || n.input.iter().chain(n.output.iter()).any(|v| v == name))
        || graph.initializer.iter().any(|t| t.name == name)
        || graph.input.iter().chain(graph.output.iter()).any(|v| v.name == name)
}
