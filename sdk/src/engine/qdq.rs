//! The quantization nodes of a model file, checked before ONNX Runtime sees it.
//!
//! An INT8 student is a QDQ graph: `QuantizeLinear` / `DequantizeLinear` pairs whose scales
//! and zero points are initializers. ONNX Runtime loads a graph with a zero, negative or NaN
//! scale and computes nonsense with it, and reports an absent scale as an unnamed graph
//! error; this module reads the file's protobuf itself (the few fields it needs, no protobuf
//! library) and names the node and what is wrong.
//!
//! Checked for every `QuantizeLinear` / `DequantizeLinear` node:
//! - the scale (input 1) is a float32 initializer with at least one element, each finite
//!   and > 0; a scale that is not an initializer is refused (the exporter writes them so);
//! - the zero point (input 2) is present, an initializer of int8 or uint8 (int32 for a
//!   `DequantizeLinear`, as a bias is stored), with as many elements as the scale.

use std::collections::HashMap;
use std::path::Path;

use crate::error::{Error, Result};

/// ONNX `TensorProto.DataType` values the check reads.
const FLOAT: i32 = 1;
const UINT8: i32 = 2;
const INT8: i32 = 3;
const INT32: i32 = 6;

/// What the check found.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct QdqSummary {
    /// `QuantizeLinear` nodes.
    pub quantize: usize,
    /// `DequantizeLinear` nodes.
    pub dequantize: usize,
}

impl QdqSummary {
    /// Whether the graph has any quantization node.
    pub(crate) fn is_quantized(&self) -> bool {
        self.quantize + self.dequantize > 0
    }
}

/// Checks the quantization nodes of the ONNX model in `bytes` (read from `path`).
///
/// Returns `None` for bytes that are not a protobuf `ModelProto` with a graph: ONNX Runtime
/// then refuses the file with its own message.
///
/// # Errors
/// [`Error::ModelMismatch`] naming the node and the input (scale, zero point) that is absent
/// or malformed, with expected vs found.
pub(crate) fn check(path: &Path, bytes: &[u8]) -> Result<Option<QdqSummary>> {
    let mut graph = None;
    for field in Fields::new(bytes) {
        match field {
            Some((7, Value::Bytes(b))) => graph = Some(b),
            Some(_) => {}
            None => return Ok(None),
        }
    }
    let Some(graph) = graph else { return Ok(None) };
    let mut nodes = Vec::new();
    let mut initializers: HashMap<String, Tensor<'_>> = HashMap::new();
    for field in Fields::new(graph) {
        match field {
            Some((1, Value::Bytes(b))) => {
                let Some(node) = Node::parse(b) else { return Ok(None) };
                if node.op_type == "QuantizeLinear" || node.op_type == "DequantizeLinear" {
                    nodes.push(node);
                }
            }
            Some((5, Value::Bytes(b))) => {
                let Some(t) = Tensor::parse(b) else { return Ok(None) };
                initializers.insert(t.name.clone(), t);
            }
            Some(_) => {}
            None => return Ok(None),
        }
    }
    let mut summary = QdqSummary::default();
    for node in &nodes {
        let quantize = node.op_type == "QuantizeLinear";
        if quantize {
            summary.quantize += 1;
        } else {
            summary.dequantize += 1;
        }
        let mismatch = |input: &str, expected: &str, found: String| Error::ModelMismatch {
            path: path.to_path_buf(),
            field: format!("node {} ({}) {input}", node.name, node.op_type),
            expected: expected.into(),
            found,
        };
        let input = |i: usize| node.inputs.get(i).map(String::as_str).filter(|n| !n.is_empty());
        let scale_name = input(1).ok_or_else(|| mismatch("scale (input 1)", "present", "absent".into()))?;
        let scale = initializers.get(scale_name).ok_or_else(|| {
            mismatch(
                &format!("scale {scale_name}"),
                "a float32 initializer",
                "no initializer of that name".into(),
            )
        })?;
        let values = scale.floats().ok_or_else(|| {
            mismatch(
                &format!("scale {scale_name}"),
                "float32 values",
                format!("ONNX element type {} or unreadable data", scale.data_type),
            )
        })?;
        if values.is_empty() {
            return Err(mismatch(&format!("scale {scale_name}"), "at least one value", "none".into()));
        }
        if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !(v.is_finite() && **v > 0.0)) {
            return Err(mismatch(
                &format!("scale {scale_name}"),
                "finite values > 0",
                format!("{v} at element {i}"),
            ));
        }
        let zero_name =
            input(2).ok_or_else(|| mismatch("zero point (input 2)", "present", "absent".into()))?;
        let zero = initializers.get(zero_name).ok_or_else(|| {
            mismatch(
                &format!("zero point {zero_name}"),
                "an initializer",
                "no initializer of that name".into(),
            )
        })?;
        let types_ok = match zero.data_type {
            INT8 | UINT8 => true,
            INT32 => !quantize,
            _ => false,
        };
        if !types_ok {
            let expected = if quantize { "int8 or uint8" } else { "int8, uint8 or int32" };
            return Err(mismatch(
                &format!("zero point {zero_name} element type"),
                expected,
                format!("ONNX element type {}", zero.data_type),
            ));
        }
        if zero.element_count() != values.len() {
            return Err(mismatch(
                &format!("zero point {zero_name}"),
                &format!("{} elements (as its scale {scale_name})", values.len()),
                format!("{} elements", zero.element_count()),
            ));
        }
    }
    Ok(Some(summary))
}

/// One protobuf field value, by wire type.
#[derive(Clone, Copy, Debug)]
enum Value<'a> {
    Varint(u64),
    Fixed64,
    Bytes(&'a [u8]),
    Fixed32(u32),
}

/// The fields of one protobuf message; `None` for a malformed encoding (and then stops).
struct Fields<'a> {
    buf: &'a [u8],
    pos: usize,
    failed: bool,
}

impl<'a> Fields<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Fields { buf, pos: 0, failed: false }
    }

    fn varint(&mut self) -> Option<u64> {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let byte = *self.buf.get(self.pos)?;
            self.pos += 1;
            value |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return Some(value);
            }
        }
        None
    }

    fn take(&mut self, len: usize) -> Option<&'a [u8]> {
        let end = self.pos.checked_add(len)?;
        let bytes = self.buf.get(self.pos..end)?;
        self.pos = end;
        Some(bytes)
    }

    fn next_field(&mut self) -> Option<(u32, Value<'a>)> {
        let key = self.varint()?;
        let number = u32::try_from(key >> 3).ok()?;
        let value = match key & 7 {
            0 => Value::Varint(self.varint()?),
            1 => {
                self.take(8)?;
                Value::Fixed64
            }
            2 => {
                let len = usize::try_from(self.varint()?).ok()?;
                Value::Bytes(self.take(len)?)
            }
            5 => {
                let b = self.take(4)?;
                Value::Fixed32(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            }
            _ => return None,
        };
        Some((number, value))
    }
}

impl<'a> Iterator for Fields<'a> {
    type Item = Option<(u32, Value<'a>)>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed || self.pos >= self.buf.len() {
            return None;
        }
        let field = self.next_field();
        self.failed = field.is_none();
        Some(field)
    }
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// The parts of a `NodeProto` the check reads.
#[derive(Debug)]
struct Node {
    inputs: Vec<String>,
    name: String,
    op_type: String,
}

impl Node {
    fn parse(bytes: &[u8]) -> Option<Node> {
        let mut node = Node { inputs: Vec::new(), name: String::new(), op_type: String::new() };
        for field in Fields::new(bytes) {
            match field? {
                (1, Value::Bytes(b)) => node.inputs.push(text(b)),
                (3, Value::Bytes(b)) => node.name = text(b),
                (4, Value::Bytes(b)) => node.op_type = text(b),
                _ => {}
            }
        }
        Some(node)
    }
}

/// The parts of a `TensorProto` the check reads.
#[derive(Debug)]
struct Tensor<'a> {
    name: String,
    dims: Vec<i64>,
    data_type: i32,
    raw_data: &'a [u8],
    /// `float_data`, packed or not.
    float_data: Vec<f32>,
    /// Number of `int32_data` values (zero points of int8 / uint8 / int32 tensors).
    int32_count: usize,
}

impl<'a> Tensor<'a> {
    fn parse(bytes: &'a [u8]) -> Option<Tensor<'a>> {
        let mut t = Tensor {
            name: String::new(),
            dims: Vec::new(),
            data_type: 0,
            raw_data: &[],
            float_data: Vec::new(),
            int32_count: 0,
        };
        for field in Fields::new(bytes) {
            match field? {
                (1, Value::Varint(v)) => t.dims.push(v as i64),
                (1, Value::Bytes(b)) => {
                    let mut packed = Fields::new(b);
                    while packed.pos < b.len() {
                        t.dims.push(packed.varint()? as i64);
                    }
                }
                (2, Value::Varint(v)) => t.data_type = i32::try_from(v).ok()?,
                (4, Value::Fixed32(bits)) => t.float_data.push(f32::from_bits(bits)),
                (4, Value::Bytes(b)) => t
                    .float_data
                    .extend(b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))),
                (5, Value::Varint(_)) => t.int32_count += 1,
                (5, Value::Bytes(b)) => {
                    let mut packed = Fields::new(b);
                    while packed.pos < b.len() {
                        packed.varint()?;
                        t.int32_count += 1;
                    }
                }
                (8, Value::Bytes(b)) => t.name = text(b),
                (9, Value::Bytes(b)) => t.raw_data = b,
                _ => {}
            }
        }
        Some(t)
    }

    fn element_count(&self) -> usize {
        self.dims.iter().map(|&d| d.max(0) as usize).product()
    }

    /// The values of a float32 tensor whose data matches its dims.
    fn floats(&self) -> Option<Vec<f32>> {
        if self.data_type != FLOAT {
            return None;
        }
        let values: Vec<f32> = if !self.raw_data.is_empty() {
            if !self.raw_data.len().is_multiple_of(4) {
                return None;
            }
            self.raw_data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
        } else {
            self.float_data.clone()
        };
        (values.len() == self.element_count()).then_some(values)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Protobuf encoding helpers for hand-made models.
    fn varint(mut v: u64, out: &mut Vec<u8>) {
        loop {
            let byte = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                out.push(byte);
                return;
            }
            out.push(byte | 0x80);
        }
    }

    fn bytes_field(number: u32, payload: &[u8], out: &mut Vec<u8>) {
        varint(u64::from(number) << 3 | 2, out);
        varint(payload.len() as u64, out);
        out.extend_from_slice(payload);
    }

    fn varint_field(number: u32, v: u64, out: &mut Vec<u8>) {
        varint(u64::from(number) << 3, out);
        varint(v, out);
    }

    fn node(op: &str, name: &str, inputs: &[&str]) -> Vec<u8> {
        let mut out = Vec::new();
        for i in inputs {
            bytes_field(1, i.as_bytes(), &mut out);
        }
        bytes_field(2, format!("{name}_out").as_bytes(), &mut out);
        bytes_field(3, name.as_bytes(), &mut out);
        bytes_field(4, op.as_bytes(), &mut out);
        out
    }

    fn tensor(name: &str, data_type: i32, dims: &[i64], raw: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        for &d in dims {
            varint_field(1, d as u64, &mut out);
        }
        varint_field(2, data_type as u64, &mut out);
        bytes_field(8, name.as_bytes(), &mut out);
        bytes_field(9, raw, &mut out);
        out
    }

    fn floats(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn model(nodes: &[Vec<u8>], inits: &[Vec<u8>]) -> Vec<u8> {
        let mut graph = Vec::new();
        for n in nodes {
            bytes_field(1, n, &mut graph);
        }
        for t in inits {
            bytes_field(5, t, &mut graph);
        }
        let mut model = Vec::new();
        varint_field(1, 8, &mut model);
        bytes_field(7, &graph, &mut model);
        model
    }

    fn qdq_model(scale: &[f32], zero: Vec<u8>) -> Vec<u8> {
        model(
            &[
                node("QuantizeLinear", "q", &["x", "s", "z"]),
                node("DequantizeLinear", "dq", &["q_out", "s", "z"]),
            ],
            &[tensor("s", FLOAT, &[scale.len() as i64], &floats(scale)), zero],
        )
    }

    #[test]
    fn a_well_formed_pair_passes_and_is_counted() {
        let m = qdq_model(&[0.5, 0.25], tensor("z", UINT8, &[2], &[0, 3]));
        let s = check(Path::new("m.onnx"), &m).unwrap().unwrap();
        assert_eq!(s, QdqSummary { quantize: 1, dequantize: 1 });
        assert!(s.is_quantized());
        let plain = model(&[node("Conv", "c", &["x", "w"])], &[]);
        assert!(!check(Path::new("m.onnx"), &plain).unwrap().unwrap().is_quantized());
        // Not a protobuf: left to ONNX Runtime.
        assert_eq!(check(Path::new("m.onnx"), b"lidar2map: text, not an ONNX protobuf").unwrap(), None);
    }

    #[test]
    fn malformed_scales_and_zero_points_are_named() {
        let p = Path::new("m.onnx");
        let e = |m: Vec<u8>| check(p, &m).unwrap_err().to_string();
        let msg = e(qdq_model(&[0.5, 0.0], tensor("z", UINT8, &[2], &[0, 0])));
        assert!(msg.contains("node q (QuantizeLinear) scale s") && msg.contains("0 at element 1"), "{msg}");
        let msg = e(qdq_model(&[f32::NAN], tensor("z", UINT8, &[1], &[0])));
        assert!(msg.contains("finite values > 0") && msg.contains("NaN"), "{msg}");
        let msg = e(qdq_model(&[-1.0], tensor("z", UINT8, &[1], &[0])));
        assert!(msg.contains("-1 at element 0"), "{msg}");
        let msg = e(qdq_model(&[0.5], tensor("z", UINT8, &[2], &[0, 0])));
        assert!(msg.contains("zero point z") && msg.contains("expected 1 elements"), "{msg}");
        let msg = e(qdq_model(&[0.5], tensor("z", FLOAT, &[1], &floats(&[0.0]))));
        assert!(msg.contains("element type") && msg.contains("int8 or uint8"), "{msg}");
        // Scale absent: as an input, and as an initializer.
        let no_input = model(&[node("QuantizeLinear", "q", &["x"])], &[]);
        assert!(e(no_input).contains("scale (input 1): expected present, found absent"));
        let no_init = model(&[node("DequantizeLinear", "dq", &["x", "s", "z"])], &[]);
        let msg = e(no_init);
        assert!(
            msg.contains("node dq (DequantizeLinear) scale s") && msg.contains("no initializer"),
            "{msg}"
        );
        // A scale whose data does not match its dims.
        let short = model(
            &[node("DequantizeLinear", "dq", &["x", "s", "z"])],
            &[tensor("s", FLOAT, &[3], &floats(&[1.0])), tensor("z", INT8, &[3], &[0, 0, 0])],
        );
        assert!(e(short).contains("unreadable data"));
    }
}
