//! Post-passes on the exported protobuf: contract names, metadata, compact zero targets, and
//! the full-rank `Resize` form.

use lidar2map::model_meta::{ModelMeta, INPUT_POINT_CELL_INDEX, INPUT_POINT_FEATURES, OUTPUT_LOGITS};
use lidar2map::{Error, Result};
use onnx_ir::{GraphProto, ModelProto};

use super::graph::{
    self, attribute, consumers, element_count, float_scalar_tensor, i64_tensor, is_float, name_in_use, node,
    rename_value, tensor_attribute, INT64,
};

/// Symbolic name of the point-count axis of both inputs.
pub const POINT_AXIS: &str = "num_points";
/// Graph name written into every exported model.
pub const GRAPH_NAME: &str = "lidar2map_student";

/// Renames the exporter's automatic I/O names (`tensor_<id>`) to the contract of
/// `lidar2map::model_meta`: the float input becomes [`INPUT_POINT_FEATURES`], the integer input
/// [`INPUT_POINT_CELL_INDEX`], the output [`OUTPUT_LOGITS`]; the dynamic axis is named
/// [`POINT_AXIS`]. Errors when the graph does not have exactly that signature.
pub fn set_contract_names(model: &mut ModelProto) -> Result<()> {
    let graph = graph::graph_mut(model)?;
    if graph.input.len() != 2 || graph.output.len() != 1 {
        return Err(Error::Internal(format!(
            "exported graph: expected 2 inputs and 1 output, found {} and {}",
            graph.input.len(),
            graph.output.len()
        )));
    }
    let mut features = None;
    let mut index = None;
    for input in &graph.input {
        let elem = input.type_.tensor_type().elem_type;
        if is_float(elem) {
            features = Some(input.name.clone());
        } else if elem == INT64 || elem == graph::INT32 {
            index = Some(input.name.clone());
        }
    }
    let (Some(features), Some(index)) = (features, index) else {
        return Err(Error::Internal("exported graph: expected one float and one integer input".into()));
    };
    let logits = graph.output[0].name.clone();
    for (from, to) in
        [(&features, INPUT_POINT_FEATURES), (&index, INPUT_POINT_CELL_INDEX), (&logits, OUTPUT_LOGITS)]
    {
        if from != to {
            if name_in_use(graph, to) {
                return Err(Error::Internal(format!("exported graph already uses the name {to}")));
            }
            rename_value(graph, from, to);
        }
    }
    for input in graph.input.iter_mut() {
        let shape = input.type_.mut_or_insert_default().mut_tensor_type().shape.mut_or_insert_default();
        if let Some(dim) = shape.dim.first_mut() {
            if dim.has_dim_param() {
                dim.set_dim_param(POINT_AXIS.to_string());
            }
        }
    }
    graph.name = GRAPH_NAME.into();
    Ok(())
}

/// Replaces the model's lidar2map metadata with `meta.to_props()` and sets the producer.
pub fn set_metadata(model: &mut ModelProto, meta: &ModelMeta) {
    let prefix = lidar2map::model_meta::KEY_PREFIX;
    model.metadata_props.retain(|entry| !entry.key.starts_with(prefix));
    for (key, value) in meta.to_props() {
        model.metadata_props.push(Default::default());
        if let Some(entry) = model.metadata_props.last_mut() {
            entry.key = key;
            entry.value = value;
        }
    }
    model.producer_name = "lidar2map-export".into();
    model.producer_version = env!("CARGO_PKG_VERSION").into();
    model.doc_string = format!(
        "LiDAR2Map student ({} classes, {} x {} grid at {} m); logits without softmax",
        meta.classes.len(),
        meta.grid.rows(),
        meta.grid.cols(),
        meta.grid.resolution_m
    );
}

/// Replaces every all-zero float initializer of at least `min_elements` elements (the
/// scatter targets) by a `ConstantOfShape` node, shrinking the file by their size.
/// Returns the number of bytes removed.
pub fn zeros_to_constant_of_shape(model: &mut ModelProto, min_elements: usize) -> Result<usize> {
    let graph = graph::graph_mut(model)?;
    let mut removed = 0;
    let mut new_nodes = Vec::new();
    let mut new_inits = Vec::new();
    let mut kept = Vec::with_capacity(graph.initializer.len());
    for init in std::mem::take(&mut graph.initializer) {
        let all_zero = init.float_data.iter().all(|&v| v == 0.0) && init.raw_data.iter().all(|&b| b == 0);
        if !(is_float(init.data_type) && element_count(&init) >= min_elements && all_zero) {
            kept.push(init);
            continue;
        }
        let shape_name = format!("{}_shape", init.name);
        new_inits.push(i64_tensor(&shape_name, &init.dims));
        let mut constant =
            node("ConstantOfShape", &format!("{}_constant", init.name), &[&shape_name], &[&init.name]);
        constant.attribute.push(tensor_attribute("value", float_scalar_tensor(init.data_type, 0.0)?));
        new_nodes.push(constant);
        removed += init.raw_data.len() + 4 * init.float_data.len();
    }
    kept.extend(new_inits);
    graph.initializer = kept;
    new_nodes.append(&mut graph.node);
    graph.node = new_nodes;
    Ok(removed)
}

/// Rewrites `Resize` nodes of the exporter's form (attribute `axes = [2, 3]` with a 2-element
/// `sizes`) into the full-rank form (no `axes`, `sizes = [1, C, H, W]`), which burn-onnx's own
/// importer also reads. The channel count is traced back through element-wise operators to
/// the producing `Conv`'s weight; batch is 1. Returns the number of rewritten nodes.
pub fn resize_full_rank(model: &mut ModelProto) -> Result<usize> {
    let graph = graph::graph_mut(model)?;
    let mut rewritten = 0;
    for i in 0..graph.node.len() {
        let n = &graph.node[i];
        if n.op_type != "Resize" {
            continue;
        }
        let Some(axes) = attribute(n, "axes") else { continue };
        if axes.ints != [2, 3] {
            return Err(Error::Internal(format!("Resize {}: unexpected axes {:?}", n.name, axes.ints)));
        }
        let (Some(input), Some(sizes_name)) = (n.input.first().cloned(), n.input.get(3).cloned()) else {
            return Err(Error::Internal(format!("Resize {}: expected 4 inputs", n.name)));
        };
        let channels = channels_of(graph, &input, 0)?;
        let node_name = n.name.clone();
        let sizes = graph.initializer.iter_mut().find(|t| t.name == sizes_name).ok_or_else(|| {
            Error::Internal(format!("Resize {node_name}: sizes {sizes_name} is not an initializer"))
        })?;
        let hw: Vec<i64> = sizes
            .raw_data
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
            .collect();
        if hw.len() != 2 || consumers(graph).get(&sizes_name).map_or(0, Vec::len) != 1 {
            return Err(Error::Internal(format!(
                "Resize {node_name}: sizes {sizes_name} is not a private [H, W]"
            )));
        }
        let full = i64_tensor(&sizes_name, &[1, channels, hw[0], hw[1]]);
        if let Some(sizes) = graph.initializer.iter_mut().find(|t| t.name == sizes_name) {
            *sizes = full;
        }
        graph.node[i].attribute.retain(|a| a.name != "axes");
        rewritten += 1;
    }
    Ok(rewritten)
}

/// Channel count of 4-D value `name`, traced back to a `Conv` weight or a `Concat` of such.
fn channels_of(graph: &GraphProto, name: &str, depth: usize) -> Result<i64> {
    let fail = || Error::Internal(format!("cannot infer the channel count of {name} for the Resize rewrite"));
    if depth > 64 {
        return Err(fail());
    }
    let producer = graph.node.iter().find(|n| n.output.iter().any(|o| o == name)).ok_or_else(fail)?;
    match producer.op_type.as_str() {
        "Conv" => {
            let weight = producer.input.get(1).ok_or_else(fail)?;
            let w = graph.initializer.iter().find(|t| &t.name == weight).ok_or_else(fail)?;
            w.dims.first().copied().ok_or_else(fail)
        }
        "Relu" | "BatchNormalization" | "Add" | "Sub" | "Mul" | "Div" | "Resize" | "Identity" | "Cast" => {
            channels_of(graph, producer.input.first().ok_or_else(fail)?, depth + 1)
        }
        "Concat" => {
            let mut sum = 0;
            for input in &producer.input {
                sum += channels_of(graph, input, depth + 1)?;
            }
            Ok(sum)
        }
        _ => Err(fail()),
    }
}

/// Renames the exporter's id-based names (`tensor_<id>`, ids count across captures in one
/// process) to names numbered in graph order (`t<k>`), and sorts the initializers by name, so
/// an export's bytes depend only on the model.
pub fn canonicalize_names(model: &mut ModelProto) -> Result<()> {
    let graph = graph::graph_mut(model)?;
    let automatic = |name: &str| name.starts_with("tensor_");
    let mut map: std::collections::BTreeMap<String, String> = std::collections::BTreeMap::new();
    let mut next = 0usize;
    let mut assign = |name: &str, map: &mut std::collections::BTreeMap<String, String>| {
        if automatic(name) && !map.contains_key(name) {
            map.insert(name.to_string(), format!("t{next}"));
            next += 1;
        }
    };
    for n in &graph.node {
        for name in n.input.iter().chain(n.output.iter()) {
            assign(name, &mut map);
        }
    }
    for init in &graph.initializer {
        assign(&init.name, &mut map);
    }
    if let Some(clash) = map.values().find(|new| name_in_use(graph, new)) {
        return Err(Error::Internal(format!("canonical name {clash} is already used by the exported graph")));
    }
    let rename = |name: &mut String| {
        if let Some(new) = map.get(name.as_str()) {
            *name = new.clone();
        }
    };
    for (i, n) in graph.node.iter_mut().enumerate() {
        n.input.iter_mut().chain(n.output.iter_mut()).for_each(rename);
        if automatic(&n.name) {
            n.name = format!("n{i}_{}", n.op_type);
        }
    }
    graph.initializer.iter_mut().for_each(|t| rename(&mut t.name));
    graph
        .input
        .iter_mut()
        .chain(graph.output.iter_mut())
        .chain(graph.value_info.iter_mut())
        .for_each(|v| rename(&mut v.name));
    graph.initializer.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(())
}
