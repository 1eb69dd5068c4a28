//! FP32 -> FP16 conversion of an exported graph.
//!
//! Weights, the float input and the logits become float16. The scatter-mean stays float32:
//! ONNX Runtime's CPU provider has no float16 `ScatterElements` with `reduction = add`, and
//! per-pillar sums and counts can exceed float16's range (65504). Precisely: every
//! `ScatterElements` node runs in float32, and so does every element-wise node whose
//! non-constant float inputs all come from float32 nodes (the count denominator and the
//! division). `Cast` nodes are inserted wherever a value crosses the boundary.

use std::collections::{BTreeMap, BTreeSet};

use lidar2map::Result;
use onnx_ir::{ModelProto, NodeProto, TensorProto};

use super::graph::{self, consumers, int_attribute, is_float, node, value_types, FLOAT, FLOAT16};

/// Operators always kept in float32.
pub const FP32_OPS: [&str; 1] = ["ScatterElements"];
/// Element-wise operators that stay in float32 when fed only by float32 nodes.
pub const FP32_PROPAGATING_OPS: [&str; 7] = ["Add", "Sub", "Mul", "Div", "Neg", "Relu", "Abs"];

/// Summary of a conversion.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Fp16Report {
    /// Nodes left in float32.
    pub fp32_nodes: usize,
    /// `Cast` nodes inserted.
    pub casts: usize,
    /// Initializers converted to float16.
    pub converted_initializers: usize,
}

/// Converts `model` (a float32 graph) to float16 in place.
pub fn convert_to_fp16(model: &mut ModelProto) -> Result<Fp16Report> {
    let graph = graph::graph_mut(model)?;
    let types = value_types(graph)?;
    let init_names: BTreeSet<String> = graph.initializer.iter().map(|t| t.name.clone()).collect();
    let float_value = |name: &str| types.get(name).copied().is_some_and(is_float);

    // 1. Which nodes run in float32.
    let mut fp32_values: BTreeSet<String> = BTreeSet::new();
    let mut fp32_node = vec![false; graph.node.len()];
    for (i, n) in graph.node.iter().enumerate() {
        let op = n.op_type.as_str();
        let keep = if FP32_OPS.contains(&op) {
            true
        } else if FP32_PROPAGATING_OPS.contains(&op) {
            let dynamic: Vec<&String> = n
                .input
                .iter()
                .filter(|v| !v.is_empty() && float_value(v) && !init_names.contains(*v))
                .collect();
            !dynamic.is_empty() && dynamic.iter().all(|v| fp32_values.contains(*v))
        } else {
            false
        };
        if keep {
            fp32_node[i] = true;
            fp32_values.extend(n.output.iter().filter(|v| float_value(v)).cloned());
        }
    }

    // 2. Initializers: float16 unless every reader is a float32 node; a float32 copy for
    //    float32 readers of a shared one.
    let readers = consumers(graph);
    let mut converted = 0;
    let mut fp32_copies: BTreeMap<String, String> = BTreeMap::new();
    let mut extra_inits: Vec<TensorProto> = Vec::new();
    for init in graph.initializer.iter_mut() {
        if init.data_type != FLOAT {
            continue;
        }
        let r = readers.get(&init.name).map(Vec::as_slice).unwrap_or(&[]);
        let fp32_readers = r.iter().filter(|&&i| fp32_node[i]).count();
        if !r.is_empty() && fp32_readers == r.len() {
            fp32_values.insert(init.name.clone());
            continue;
        }
        if fp32_readers > 0 {
            let mut copy = init.clone();
            copy.name = format!("{}__fp32", init.name);
            fp32_copies.insert(init.name.clone(), copy.name.clone());
            extra_inits.push(copy);
        }
        to_fp16_tensor(init)?;
        converted += 1;
    }
    graph.initializer.extend(extra_inits);

    // 3. Rewrite nodes, inserting casts at precision boundaries.
    let mut casts: BTreeMap<(String, i32), String> = BTreeMap::new();
    let mut new_nodes: Vec<NodeProto> = Vec::with_capacity(graph.node.len() + 16);
    for (i, mut n) in std::mem::take(&mut graph.node).into_iter().enumerate() {
        let want = if fp32_node[i] { FLOAT } else { FLOAT16 };
        for input in n.input.iter_mut() {
            if input.is_empty() || !float_value(input) {
                continue;
            }
            if want == FLOAT {
                if let Some(copy) = fp32_copies.get(input.as_str()) {
                    *input = copy.clone();
                    continue;
                }
            }
            let have = if fp32_values.contains(input.as_str()) { FLOAT } else { FLOAT16 };
            if have == want {
                continue;
            }
            let key = (input.clone(), want);
            let cast_name = match casts.get(&key) {
                Some(name) => name.clone(),
                None => {
                    let suffix = if want == FLOAT { "fp32" } else { "fp16" };
                    let name = format!("{input}__to_{suffix}");
                    let mut cast = node("Cast", &name, &[input.as_str()], &[name.as_str()]);
                    cast.attribute.push(int_attribute("to", want as i64));
                    new_nodes.push(cast);
                    casts.insert(key, name.clone());
                    name
                }
            };
            *input = cast_name;
        }
        if want == FLOAT16 {
            retarget_float_outputs(&mut n)?;
        }
        new_nodes.push(n);
    }
    graph.node = new_nodes;

    // 4. Graph inputs and outputs become float16; an output produced in float32 gets a cast.
    for input in graph.input.iter_mut() {
        let tensor = input.type_.mut_or_insert_default().mut_tensor_type();
        if tensor.elem_type == FLOAT {
            tensor.elem_type = FLOAT16;
        }
    }
    let mut out_casts = Vec::new();
    for output in graph.output.iter_mut() {
        let tensor = output.type_.mut_or_insert_default().mut_tensor_type();
        if tensor.elem_type != FLOAT {
            continue;
        }
        tensor.elem_type = FLOAT16;
        if fp32_values.contains(&output.name) {
            out_casts.push(output.name.clone());
        }
    }
    for name in out_casts {
        let inner = format!("{name}__fp32");
        graph::rename_value(graph, &name, &inner);
        if let Some(out) = graph.output.iter_mut().find(|o| o.name == inner) {
            out.name = name.clone();
        }
        let mut cast = node("Cast", &format!("{name}__to_fp16"), &[inner.as_str()], &[name.as_str()]);
        cast.attribute.push(int_attribute("to", FLOAT16 as i64));
        graph.node.push(cast);
    }
    // Intermediate value infos are optional; drop them rather than keep stale types.
    graph.value_info.clear();
    let fp32_nodes = fp32_node.iter().filter(|&&b| b).count();
    Ok(Fp16Report { fp32_nodes, casts: casts.len(), converted_initializers: converted })
}

/// A float16 node producing float values: `Cast` to float and float `ConstantOfShape`
/// values are retargeted to float16.
fn retarget_float_outputs(n: &mut NodeProto) -> Result<()> {
    let is_cast = n.op_type == "Cast";
    let is_constant = n.op_type == "ConstantOfShape";
    for a in n.attribute.iter_mut() {
        if is_cast && a.name == "to" && a.i == FLOAT as i64 {
            a.i = FLOAT16 as i64;
        }
        if is_constant && a.name == "value" && a.t.as_ref().is_some_and(|t| t.data_type == FLOAT) {
            to_fp16_tensor(a.t.mut_or_insert_default())?;
        }
    }
    Ok(())
}

/// Converts a FLOAT tensor's data to FLOAT16 (`raw_data` little-endian), round-to-nearest.
pub fn to_fp16_tensor(tensor: &mut TensorProto) -> Result<()> {
    let values = graph::float_values(tensor)?;
    let bytes: Vec<u8> = values.iter().flat_map(|&v| half::f16::from_f32(v).to_le_bytes()).collect();
    tensor.raw_data = bytes.into();
    tensor.float_data.clear();
    tensor.data_type = FLOAT16;
    Ok(())
}
