//! FP32 -> INT8 conversion of an exported student: a QDQ graph, calibrated in ONNX Runtime.
//!
//! The result is what TensorRT and ONNX Runtime consume as "QDQ format": float tensors stay
//! in the graph, and `QuantizeLinear` / `DequantizeLinear` pairs mark where values are int8 /
//! uint8. ONNX Runtime fuses `DequantizeLinear -> Conv -> QuantizeLinear` into `QLinearConv`
//! (int8 weights, uint8 activations, integer accumulation on VNNI / AMX units), and removes a
//! `Relu` before a `QuantizeLinear` whose zero point is 0.
//!
//! The pass, in order:
//! 1. **Batch norms folded** into the convolutions before them (a quantized weight must be a
//!    constant the runtime cannot fold BN into any more).
//! 2. **Plan** ([`plan`]): the BEV network's convolutions are quantized, from the first
//!    `Conv` on; the per-point stage (linear layer, scatter-mean) stays float32, as do the
//!    convolutions [`Int8Options`] keeps (by default the head's last, which writes the
//!    logits). Quantized: each quantized `Conv`'s activation input, its output (after its
//!    `Relu` when it has one), and the activation inputs of the `Add`, `Concat` and `Resize`
//!    nodes between them. A `Resize`'s input and output share one set of parameters (bilinear
//!    interpolation stays inside the input's range, and ONNX Runtime then runs it on uint8),
//!    and so, by default, do a `Concat`'s inputs and output (ONNX Runtime then copies uint8
//!    values instead of requantizing each input); a group's range is the union of its
//!    tensors' ranges.
//! 3. **Calibration** ([`calibrate`]): the folded FP32 graph, with every quantized tensor added
//!    as an output, runs in ONNX Runtime over the calibration frames; each tensor's range is
//!    its min / max ([`RangeMethod::MinMax`]) or the given percentiles of all its values
//!    ([`RangeMethod::Percentile`], from a 2048-bin histogram over the min / max range, a
//!    second pass), widened to include 0.
//! 4. **QDQ insertion**: activations asymmetric uint8 (`scale = (hi - lo) / 255`, zero
//!    point `round(-lo / scale)`); weights symmetric int8 per output channel
//!    (`scale = max |w| / 127`, axis 0); biases int32 with `scale = s_input * s_weight`.

use std::collections::{BTreeMap, BTreeSet, HashMap};

use indicatif::{ProgressBar, ProgressStyle};
use lidar2map::model_meta::{INPUT_POINT_CELL_INDEX, INPUT_POINT_FEATURES, POINT_FEATURES};
use lidar2map::{Error, Result};
use onnx_ir::{GraphProto, Message, ModelProto, NodeProto, TensorProto, ValueInfoProto};
use ort::session::{Session, SessionOutputs};
use ort::value::TensorRef;

use super::graph::{
    self, attribute, consumers, f32_tensor, float_values, int_attribute, node, raw_tensor, FLOAT, INT32,
    INT8, UINT8,
};

/// How a tensor's range is taken from its calibration values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RangeMethod {
    /// The smallest and largest value seen.
    MinMax,
    /// The `100 - p` and `p` percentiles of all values seen (`p` in (50, 100]).
    Percentile(f64),
}

impl RangeMethod {
    /// The default: the 99.99th percentile (chosen by measurement, see the README).
    pub const DEFAULT: RangeMethod = RangeMethod::Percentile(99.99);

    /// `minmax` or `percentile-<p>` (as [`RangeMethod::parse`] reads it).
    pub fn name(&self) -> String {
        match self {
            RangeMethod::MinMax => "minmax".into(),
            RangeMethod::Percentile(p) => format!("percentile-{p}"),
        }
    }

    /// `minmax`, `percentile` (99.99) or `percentile-<p>` with `p` in (50, 100].
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] naming what was expected.
    pub fn parse(text: &str) -> Result<RangeMethod> {
        let bad = || {
            Error::InvalidArgument(format!(
                "calibration method: expected minmax, percentile or percentile-<p> with p in (50, 100], found {text:?}"
            ))
        };
        match text {
            "minmax" => Ok(RangeMethod::MinMax),
            "percentile" => Ok(RangeMethod::DEFAULT),
            _ => {
                let p: f64 = text.strip_prefix("percentile-").ok_or_else(bad)?.parse().map_err(|_| bad())?;
                if p > 50.0 && p <= 100.0 {
                    Ok(RangeMethod::Percentile(p))
                } else {
                    Err(bad())
                }
            }
        }
    }
}

/// What [`quantize_int8`] quantizes.
#[derive(Clone, Debug, PartialEq)]
pub struct Int8Options {
    /// The range method of the activations.
    pub method: RangeMethod,
    /// Keep the first BEV convolution (on the scatter-mean's pillar map) in float32.
    pub keep_first_conv: bool,
    /// Keep the head's last convolution (the logits) in float32.
    pub keep_last_conv: bool,
    /// Quantize each `Concat`'s inputs and output with one range, so ONNX Runtime concatenates
    /// uint8 values as they are instead of requantizing each input (`QLinearConcat`).
    pub concat_shares_range: bool,
    /// Intra-op threads of the calibration session (ONNX Runtime's choice when `None`).
    pub threads: Option<usize>,
    /// Show a progress bar over the calibration frames.
    pub progress: bool,
}

impl Default for Int8Options {
    fn default() -> Self {
        Int8Options {
            method: RangeMethod::DEFAULT,
            keep_first_conv: false,
            keep_last_conv: true,
            concat_shares_range: true,
            threads: None,
            progress: false,
        }
    }
}

/// One calibration input: what the engine feeds the model for a frame.
#[derive(Clone, Copy, Debug)]
pub struct CalibrationFrame<'a> {
    /// `[N, 15]` row-major.
    pub point_features: &'a [f32],
    /// `[N]` flat cell indices.
    pub cell_index: &'a [i64],
}

/// A summary of a conversion.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Int8Report {
    /// Batch normalizations folded into convolutions.
    pub folded_batch_norms: usize,
    /// Convolutions with int8 weights.
    pub quantized_convs: usize,
    /// Convolutions left in float32.
    pub float_convs: usize,
    /// Activation tensors with a QuantizeLinear / DequantizeLinear pair.
    pub quantized_tensors: usize,
    /// Calibration frames run.
    pub frames: usize,
}

/// Converts `fp32` (an exported FP32 student with the contract names) into a QDQ INT8 graph,
/// calibrated on `frames`. The metadata is left as it is (set it afterwards).
///
/// # Errors
/// [`Error::InvalidArgument`] without frames or for a frame whose lengths disagree;
/// [`Error::Internal`] for a graph that is not the exporter's; ONNX Runtime's errors.
pub fn quantize_int8(
    fp32: &ModelProto,
    frames: &[CalibrationFrame<'_>],
    options: &Int8Options,
) -> Result<(ModelProto, Int8Report)> {
    if frames.is_empty() {
        return Err(Error::InvalidArgument("INT8 calibration: no calibration frames".into()));
    }
    for (i, f) in frames.iter().enumerate() {
        if f.point_features.len() != f.cell_index.len() * POINT_FEATURES.len() || f.cell_index.is_empty() {
            return Err(Error::InvalidArgument(format!(
                "INT8 calibration frame {i}: {} feature values for {} points (expected {} per point, at least one point)",
                f.point_features.len(),
                f.cell_index.len(),
                POINT_FEATURES.len()
            )));
        }
    }
    let mut model = fp32.clone();
    let folded = fold_batch_norms(graph::graph_mut(&mut model)?)?;
    let plan = plan(graph::graph(&model)?, options)?;
    let ranges = calibrate(&model, &plan.tensors, frames, options)?;
    let graph = graph::graph_mut(&mut model)?;
    insert_qdq(graph, &plan, &ranges)?;
    let report = Int8Report {
        folded_batch_norms: folded,
        quantized_convs: plan.convs.len(),
        float_convs: plan.float_convs,
        quantized_tensors: plan.tensors.len(),
        frames: frames.len(),
    };
    Ok((model, report))
}

/// Folds every `BatchNormalization` that is the only reader of a `Conv`'s output into that
/// convolution's weights and bias; returns how many were folded.
///
/// # Errors
/// [`Error::Internal`] for a convolution or batch norm whose parameters are not FLOAT
/// initializers of the expected sizes.
pub fn fold_batch_norms(graph: &mut GraphProto) -> Result<usize> {
    let readers = consumers(graph);
    let producer: HashMap<String, usize> = graph
        .node
        .iter()
        .enumerate()
        .flat_map(|(i, n)| n.output.iter().map(move |o| (o.clone(), i)))
        .collect();
    let mut folds: Vec<(usize, usize)> = Vec::new();
    for (b, bn) in graph.node.iter().enumerate().filter(|(_, n)| n.op_type == "BatchNormalization") {
        let Some(&c) = producer.get(&bn.input[0]) else { continue };
        let conv = &graph.node[c];
        let sole_reader = readers.get(&bn.input[0]).is_some_and(|r| r.len() == 1);
        let outputs_ok = bn.output.len() == 1 && conv.output.len() == 1;
        if conv.op_type == "Conv" && sole_reader && outputs_ok {
            folds.push((c, b));
        }
    }
    let init_index: HashMap<String, usize> =
        graph.initializer.iter().enumerate().map(|(i, t)| (t.name.clone(), i)).collect();
    let floats = |graph: &GraphProto, name: &str| -> Result<Vec<f32>> {
        let i = init_index
            .get(name)
            .ok_or_else(|| Error::Internal(format!("BN folding: {name} is not an initializer")))?;
        float_values(&graph.initializer[*i])
    };
    let mut removed = BTreeSet::new();
    for &(c, b) in &folds {
        let (conv, bn) = (&graph.node[c], &graph.node[b]);
        let epsilon = attribute(bn, "epsilon").map_or(1e-5, |a| a.f);
        let [gamma, beta, mean, var] =
            [1, 2, 3, 4].map(|k| bn.input.get(k).map(|n| floats(graph, n)).unwrap_or_else(|| Ok(Vec::new())));
        let (gamma, beta, mean, var) = (gamma?, beta?, mean?, var?);
        let weight_name = conv.input.get(1).cloned().unwrap_or_default();
        let mut weight = floats(graph, &weight_name)?;
        let out_channels = gamma.len();
        if out_channels == 0
            || [beta.len(), mean.len(), var.len()].iter().any(|&l| l != out_channels)
            || !weight.len().is_multiple_of(out_channels)
        {
            return Err(Error::Internal(format!(
                "BN folding: {} and {}: parameter sizes disagree ({} channels, {} weights)",
                conv.name,
                bn.name,
                out_channels,
                weight.len()
            )));
        }
        let mut bias = match conv.input.get(2).filter(|n| !n.is_empty()) {
            Some(name) => floats(graph, name)?,
            None => vec![0.0; out_channels],
        };
        let per_channel = weight.len() / out_channels;
        for o in 0..out_channels {
            let k = gamma[o] / (var[o] + epsilon).sqrt();
            weight[o * per_channel..(o + 1) * per_channel].iter_mut().for_each(|w| *w *= k);
            bias[o] = (bias[o] - mean[o]) * k + beta[o];
        }
        let dims = graph.initializer[init_index[&weight_name]].dims.clone();
        let (new_w, new_b) = (format!("{}__folded_weight", conv.name), format!("{}__folded_bias", conv.name));
        graph.initializer.push(f32_tensor(&new_w, &dims, &weight));
        graph.initializer.push(f32_tensor(&new_b, &[out_channels as i64], &bias));
        let bn_out = bn.output[0].clone();
        let conv = &mut graph.node[c];
        conv.input.truncate(1);
        conv.input.push(new_w);
        conv.input.push(new_b);
        conv.output[0] = bn_out;
        removed.insert(b);
    }
    let mut index = 0;
    graph.node.retain(|_| {
        index += 1;
        !removed.contains(&(index - 1))
    });
    drop_unused_initializers(graph);
    Ok(folds.len())
}

/// Removes initializers no node reads.
fn drop_unused_initializers(graph: &mut GraphProto) {
    let used: BTreeSet<String> = graph.node.iter().flat_map(|n| n.input.iter().cloned()).collect();
    graph.initializer.retain(|t| used.contains(&t.name));
}

/// Which nodes and tensors [`quantize_int8`] quantizes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct QuantPlan {
    /// Indices of the `Conv` nodes with int8 weights.
    pub convs: Vec<usize>,
    /// `Conv` nodes left in float32.
    pub float_convs: usize,
    /// Activation tensors to quantize, in graph order.
    pub tensors: Vec<String>,
    /// For each tensor, its parameter group: tensors of one group are quantized with one scale
    /// and zero point, from the union of their ranges (a `Resize`'s input and output; with
    /// [`Int8Options::concat_shares_range`], a `Concat`'s inputs and output).
    pub group: BTreeMap<String, usize>,
}

impl QuantPlan {
    /// The groups of more than one tensor, each in graph order.
    pub fn shared_groups(&self) -> Vec<Vec<&String>> {
        let mut groups: BTreeMap<usize, Vec<&String>> = BTreeMap::new();
        for t in &self.tensors {
            groups.entry(self.group[t]).or_default().push(t);
        }
        groups.into_values().filter(|g| g.len() > 1).collect()
    }
}

/// Union-find over tensor indices: the parameter groups of [`plan`].
struct Groups(Vec<usize>);

impl Groups {
    fn root(&mut self, mut i: usize) -> usize {
        while self.0[i] != i {
            self.0[i] = self.0[self.0[i]];
            i = self.0[i];
        }
        i
    }

    fn join(&mut self, a: usize, b: usize) {
        let (a, b) = (self.root(a), self.root(b));
        self.0[a.max(b)] = a.min(b);
    }
}

/// Plans the quantization of a BN-folded student graph (see the module docs).
///
/// # Errors
/// [`Error::Internal`] for a graph without convolutions, or with a `Conv` whose weight is
/// not an initializer.
pub fn plan(graph: &GraphProto, options: &Int8Options) -> Result<QuantPlan> {
    let conv_nodes: Vec<usize> =
        graph.node.iter().enumerate().filter(|(_, n)| n.op_type == "Conv").map(|(i, _)| i).collect();
    let (Some(&first), Some(&last)) = (conv_nodes.first(), conv_nodes.last()) else {
        return Err(Error::Internal("INT8 plan: the graph has no Conv node".into()));
    };
    let inits: BTreeSet<&str> = graph.initializer.iter().map(|t| t.name.as_str()).collect();
    for &c in &conv_nodes {
        let n = &graph.node[c];
        if !n.input.get(1).is_some_and(|w| inits.contains(w.as_str())) {
            return Err(Error::Internal(format!("INT8 plan: Conv {} has no initializer weight", n.name)));
        }
    }
    // The BEV network: every node the first convolution reaches.
    let readers = consumers(graph);
    let mut downstream = vec![false; graph.node.len()];
    downstream[first] = true;
    for i in first..graph.node.len() {
        if downstream[i] {
            for out in &graph.node[i].output {
                for &r in readers.get(out).map(Vec::as_slice).unwrap_or(&[]) {
                    downstream[r] = true;
                }
            }
        }
    }
    let kept = |c: usize| (options.keep_first_conv && c == first) || (options.keep_last_conv && c == last);
    let convs: Vec<usize> = conv_nodes.iter().copied().filter(|&c| !kept(c)).collect();
    let mut wanted: BTreeSet<String> = BTreeSet::new();
    let activation = |name: &String| !name.is_empty() && !inits.contains(name.as_str());
    for &c in &convs {
        let n = &graph.node[c];
        wanted.insert(n.input[0].clone());
        // The output, after the Relu that is its only reader.
        let out = &n.output[0];
        let relu = match readers.get(out).map(Vec::as_slice) {
            Some([r]) if graph.node[*r].op_type == "Relu" => Some(*r),
            _ => None,
        };
        wanted.insert(relu.map_or_else(|| out.clone(), |r| graph.node[r].output[0].clone()));
    }
    // (data inputs, output) of the nodes whose tensors share parameters.
    let mut sharing: Vec<(Vec<String>, String)> = Vec::new();
    for (i, n) in graph.node.iter().enumerate() {
        if !downstream[i] || !["Add", "Concat", "Resize"].contains(&n.op_type.as_str()) {
            continue;
        }
        let data_inputs = if n.op_type == "Resize" { &n.input[..1] } else { &n.input[..] };
        let data_inputs: Vec<String> = data_inputs.iter().filter(|v| activation(v)).cloned().collect();
        wanted.extend(data_inputs.iter().cloned());
        if n.op_type == "Resize" || (n.op_type == "Concat" && options.concat_shares_range) {
            sharing.push((data_inputs, n.output[0].clone()));
        }
    }
    let outputs: BTreeSet<&str> = graph.output.iter().map(|o| o.name.as_str()).collect();
    // Graph order, and never a graph output (the logits stay float).
    let tensors: Vec<String> = graph
        .node
        .iter()
        .flat_map(|n| n.output.iter())
        .filter(|v| wanted.contains(*v) && !outputs.contains(v.as_str()))
        .cloned()
        .collect();
    let index: BTreeMap<&String, usize> = tensors.iter().enumerate().map(|(i, t)| (t, i)).collect();
    let mut groups = Groups((0..tensors.len()).collect());
    for (inputs, output) in &sharing {
        let members: Vec<usize> =
            inputs.iter().chain([output]).filter_map(|t| index.get(t).copied()).collect();
        for pair in members.windows(2) {
            groups.join(pair[0], pair[1]);
        }
    }
    let group = tensors.iter().enumerate().map(|(i, t)| (t.clone(), groups.root(i))).collect();
    Ok(QuantPlan { float_convs: conv_nodes.len() - convs.len(), convs, tensors, group })
}

/// Running statistics of one tensor.
#[derive(Clone, Debug)]
struct TensorStats {
    min: f32,
    max: f32,
    histogram: Vec<u64>,
}

const HISTOGRAM_BINS: usize = 2048;

impl TensorStats {
    fn new() -> Self {
        TensorStats { min: f32::INFINITY, max: f32::NEG_INFINITY, histogram: Vec::new() }
    }

    fn bin(&self, v: f32) -> usize {
        let width = (self.max - self.min).max(f32::MIN_POSITIVE);
        (((v - self.min) / width * HISTOGRAM_BINS as f32) as usize).min(HISTOGRAM_BINS - 1)
    }

    /// The value below which `fraction` of the values lie (a bin edge).
    fn quantile(&self, fraction: f64, upper_edge: bool) -> f32 {
        let total: u64 = self.histogram.iter().sum();
        let target = (fraction * total as f64).ceil() as u64;
        let mut seen = 0;
        let width = (self.max - self.min) / HISTOGRAM_BINS as f32;
        for (i, &count) in self.histogram.iter().enumerate() {
            seen += count;
            if seen >= target.max(1) {
                let edge = if upper_edge { i + 1 } else { i };
                return self.min + width * edge as f32;
            }
        }
        self.max
    }

    fn range(&self, method: RangeMethod) -> (f32, f32) {
        let (lo, hi) = match method {
            RangeMethod::MinMax => (self.min, self.max),
            RangeMethod::Percentile(p) => {
                let tail = (100.0 - p) / 100.0;
                (self.quantile(tail, false).max(self.min), self.quantile(1.0 - tail, true).min(self.max))
            }
        };
        (lo.min(0.0), hi.max(0.0))
    }
}

/// Runs `model` with `tensors` as extra outputs over `frames` and returns each tensor's range
/// (lo <= 0 <= hi) by `options.method`.
///
/// # Errors
/// ONNX Runtime's, as [`Error::Inference`]; a non-finite calibration value as
/// [`Error::InvalidArgument`].
pub fn calibrate(
    model: &ModelProto,
    tensors: &[String],
    frames: &[CalibrationFrame<'_>],
    options: &Int8Options,
) -> Result<HashMap<String, (f32, f32)>> {
    let mut probe = model.clone();
    let graph = graph::graph_mut(&mut probe)?;
    for name in tensors {
        let mut info = ValueInfoProto::new();
        info.name = name.clone();
        info.type_.mut_or_insert_default().mut_tensor_type().elem_type = FLOAT;
        graph.output.push(info);
    }
    let mut session = ProtoSession::new(&probe, options.threads)?;
    let passes = if matches!(options.method, RangeMethod::MinMax) { 1 } else { 2 };
    let bar = if options.progress {
        ProgressBar::new((passes * frames.len()) as u64).with_style(
            ProgressStyle::with_template("calibrating INT8 {bar:30} {pos}/{len} [{elapsed} < {eta}] {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        )
    } else {
        ProgressBar::hidden()
    };
    let mut stats: Vec<TensorStats> = vec![TensorStats::new(); tensors.len()];
    for pass in 0..passes {
        bar.set_message(if pass == 0 { "ranges" } else { "histograms" });
        if pass == 1 {
            for s in stats.iter_mut() {
                s.histogram = vec![0; HISTOGRAM_BINS];
            }
        }
        for frame in frames {
            session.run(frame, |outputs| {
                for (name, s) in tensors.iter().zip(stats.iter_mut()) {
                    let values = extract(outputs, name)?;
                    if pass == 0 {
                        if let Some(v) = values.iter().find(|v| !v.is_finite()) {
                            return Err(Error::InvalidArgument(format!(
                                "INT8 calibration: tensor {name} has a non-finite value ({v})"
                            )));
                        }
                        s.min = values.iter().fold(s.min, |m, &v| m.min(v));
                        s.max = values.iter().fold(s.max, |m, &v| m.max(v));
                    } else {
                        for &v in values {
                            let b = s.bin(v);
                            s.histogram[b] += 1;
                        }
                    }
                }
                Ok(())
            })?;
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    Ok(tensors.iter().cloned().zip(stats.iter().map(|s| s.range(options.method))).collect())
}

/// An ONNX Runtime session (CPU) over an in-memory model: the calibration's, and the tests'.
pub struct ProtoSession(Session);

impl std::fmt::Debug for ProtoSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ProtoSession")
    }
}

impl ProtoSession {
    /// Loads `model` (ONNX Runtime's library as the SDK finds it) with `threads` intra-op
    /// threads (ONNX Runtime's choice when `None`).
    ///
    /// # Errors
    /// [`Error::RuntimeLibrary`] without the library; ONNX Runtime's as [`Error::Inference`].
    pub fn new(model: &ModelProto, threads: Option<usize>) -> Result<ProtoSession> {
        let bytes =
            model.write_to_bytes().map_err(|e| Error::Internal(format!("serialising ONNX model: {e}")))?;
        let env = lidar2map::engine::runtime::environment(None)?;
        let mut builder = Session::builder(&env).map_err(|e| ort_error("session", e))?;
        if let Some(t) = threads {
            builder = builder.with_intra_threads(t).map_err(|e| ort_error("threads", e))?;
        }
        Ok(ProtoSession(builder.commit_from_memory(&bytes).map_err(|e| ort_error("loading the model", e))?))
    }

    /// Runs the model on `frame` and hands the outputs to `read`.
    ///
    /// # Errors
    /// ONNX Runtime's as [`Error::Inference`]; `read`'s.
    pub fn run<R>(
        &mut self,
        frame: &CalibrationFrame<'_>,
        read: impl FnOnce(&SessionOutputs<'_>) -> Result<R>,
    ) -> Result<R> {
        let n = frame.cell_index.len();
        let features = TensorRef::from_array_view(([n, POINT_FEATURES.len()], frame.point_features))
            .map_err(|e| ort_error("feature tensor", e))?;
        let index = TensorRef::from_array_view(([n, 1usize], frame.cell_index))
            .map_err(|e| ort_error("cell index tensor", e))?;
        let outputs = self
            .0
            .run(ort::inputs![INPUT_POINT_FEATURES => features, INPUT_POINT_CELL_INDEX => index])
            .map_err(|e| ort_error("run", e))?;
        read(&outputs)
    }
}

/// The float values of output `name`.
///
/// # Errors
/// [`Error::Internal`] when there is no such output; ONNX Runtime's for a non-f32 one.
pub fn extract<'a>(outputs: &'a SessionOutputs<'_>, name: &str) -> Result<&'a [f32]> {
    let value = outputs.get(name).ok_or_else(|| Error::Internal(format!("no output {name}")))?;
    Ok(value.try_extract_tensor::<f32>().map_err(|e| ort_error(name, e))?.1)
}

fn ort_error(what: &str, e: impl std::fmt::Display) -> Error {
    Error::Inference(format!("ONNX Runtime ({what}): {e}"))
}

/// uint8 parameters of the range `[lo, hi]` (lo <= 0 <= hi): scale and zero point.
pub fn uint8_params(lo: f32, hi: f32) -> (f32, u8) {
    let scale = ((hi - lo) / 255.0).max(1e-8);
    let zero = (-lo / scale).round().clamp(0.0, 255.0) as u8;
    (scale, zero)
}

/// Symmetric int8 parameters per output channel of a `[out, ...]` weight: scales and values.
pub fn int8_weights(weight: &[f32], out_channels: usize) -> (Vec<f32>, Vec<i8>) {
    let per = weight.len() / out_channels.max(1);
    let mut scales = Vec::with_capacity(out_channels);
    let mut values = Vec::with_capacity(weight.len());
    for chunk in weight.chunks(per.max(1)) {
        let max = chunk.iter().fold(0f32, |m, w| m.max(w.abs()));
        let scale = if max > 0.0 { max / 127.0 } else { 1.0 };
        scales.push(scale);
        values.extend(chunk.iter().map(|w| (w / scale).round().clamp(-127.0, 127.0) as i8));
    }
    (scales, values)
}

/// A per-output-channel quantized constant `{name}_q` (ONNX type and element width
/// `element`, `dims`, little-endian `raw`) with its scales, zero zero points and the
/// `DequantizeLinear` (axis 0) whose output `{name}_dq` replaces the float constant.
fn per_channel(
    name: &str,
    element: (i32, usize),
    dims: &[i64],
    raw: Vec<u8>,
    scales: &[f32],
) -> (Vec<TensorProto>, NodeProto) {
    let (data_type, width) = element;
    let channels = [scales.len() as i64];
    let (q, s, z) = (format!("{name}_q"), format!("{name}_scale"), format!("{name}_zero_point"));
    let inits = vec![
        raw_tensor(&q, data_type, dims, raw),
        f32_tensor(&s, &channels, scales),
        raw_tensor(&z, data_type, &channels, vec![0; width * scales.len()]),
    ];
    let mut dq =
        node("DequantizeLinear", &format!("{name}_dequantize"), &[&q, &s, &z], &[&format!("{name}_dq")]);
    dq.attribute.push(int_attribute("axis", 0));
    (inits, dq)
}

/// Inserts the QDQ pairs of `plan` with `ranges` and quantizes the planned convolutions'
/// weights and biases.
fn insert_qdq(graph: &mut GraphProto, plan: &QuantPlan, ranges: &HashMap<String, (f32, f32)>) -> Result<()> {
    // Activation parameters: one scale / zero point initializer per group, named after its
    // first tensor, from the union of its tensors' ranges.
    let mut union: BTreeMap<usize, (String, f32, f32)> = BTreeMap::new();
    for t in &plan.tensors {
        let &(lo, hi) = ranges.get(t).ok_or_else(|| Error::Internal(format!("no range for {t}")))?;
        let entry = union.entry(plan.group[t]).or_insert_with(|| (t.clone(), lo, hi));
        entry.1 = entry.1.min(lo);
        entry.2 = entry.2.max(hi);
    }
    let mut group_params: BTreeMap<usize, (String, String, f32)> = BTreeMap::new();
    for (g, (first, lo, hi)) in union {
        let (scale, zero) = uint8_params(lo, hi);
        let (s_name, z_name) = (format!("{first}__scale"), format!("{first}__zero_point"));
        graph.initializer.push(f32_tensor(&s_name, &[], &[scale]));
        graph.initializer.push(raw_tensor(&z_name, UINT8, &[], vec![zero]));
        group_params.insert(g, (s_name, z_name, scale));
    }
    let params: BTreeMap<String, (String, String, f32)> =
        plan.tensors.iter().map(|t| (t.clone(), group_params[&plan.group[t]].clone())).collect();
    let dq_name = |t: &str| format!("{t}__dq");
    let mut new_inits: Vec<TensorProto> = Vec::new();
    let init_index: HashMap<String, usize> =
        graph.initializer.iter().enumerate().map(|(i, t)| (t.name.clone(), i)).collect();
    let quantized_convs: BTreeSet<usize> = plan.convs.iter().copied().collect();
    let mut nodes: Vec<NodeProto> = Vec::with_capacity(graph.node.len() + 4 * plan.tensors.len());
    for (i, mut n) in std::mem::take(&mut graph.node).into_iter().enumerate() {
        let x = n.input.first().cloned().unwrap_or_default();
        for input in n.input.iter_mut() {
            if params.contains_key(input.as_str()) {
                *input = dq_name(input);
            }
        }
        if quantized_convs.contains(&i) {
            // The activation input's scale (its DequantizeLinear's).
            let &(_, _, s_x) = params
                .get(&x)
                .ok_or_else(|| Error::Internal(format!("Conv {}: input {x} not quantized", n.name)))?;
            let w_name = n.input[1].clone();
            let w = &graph.initializer[init_index[&w_name]];
            let out_channels = *w.dims.first().unwrap_or(&1) as usize;
            let (w_scales, w_values) = int8_weights(&float_values(w)?, out_channels);
            let w_dims = w.dims.clone();
            let prefix = n.name.clone();
            let q = |suffix: &str| format!("{prefix}__{suffix}");
            let w_raw = w_values.iter().map(|&v| v as u8).collect();
            let (inits, dq_w) = per_channel(&q("weight"), (INT8, 1), &w_dims, w_raw, &w_scales);
            new_inits.extend(inits);
            nodes.push(dq_w);
            n.input[1] = q("weight_dq");
            if let Some(b_name) = n.input.get(2).filter(|b| !b.is_empty()).cloned() {
                let bias = float_values(&graph.initializer[init_index[&b_name]])?;
                let b_scales: Vec<f32> = w_scales.iter().map(|s_w| s_w * s_x).collect();
                let b_raw: Vec<u8> = bias
                    .iter()
                    .zip(&b_scales)
                    .map(|(b, s)| {
                        (f64::from(*b) / f64::from(*s)).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
                    })
                    .flat_map(i32::to_le_bytes)
                    .collect();
                let (inits, dq_b) =
                    per_channel(&q("bias"), (INT32, 4), &[bias.len() as i64], b_raw, &b_scales);
                new_inits.extend(inits);
                nodes.push(dq_b);
                n.input[2] = q("bias_dq");
            }
        }
        let outputs = n.output.clone();
        nodes.push(n);
        for out in outputs.iter().filter(|o| params.contains_key(o.as_str())) {
            let (s, z, _) = &params[out];
            let quantized = format!("{out}__q");
            nodes.push(node("QuantizeLinear", &format!("{out}__quantize"), &[out, s, z], &[&quantized]));
            nodes.push(node(
                "DequantizeLinear",
                &format!("{out}__dequantize"),
                &[&quantized, s, z],
                &[&dq_name(out)],
            ));
        }
    }
    graph.node = nodes;
    graph.initializer.extend(new_inits);
    graph.value_info.clear();
    drop_unused_initializers(graph);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::init::SplitMix64;
    use crate::model::StudentConfig;
    use crate::onnx::export_untrained;
    use lidar2map::model_meta::OUTPUT_LOGITS;
    use lidar2map::points::Point;
    use lidar2map::GridSpec;

    /// A road-like cloud on `grid`: a ground plane with a few raised blocks, `n` points.
    fn cloud(grid: &GridSpec, n: usize, seed: u64) -> Vec<Point> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|_| {
                let x_m = rng.uniform(grid.x_min_m, grid.x_max_m);
                let y_m = rng.uniform(grid.y_min_m, grid.y_max_m);
                let raised = (x_m / 7.0).sin() * (y_m / 5.0).cos() > 0.6;
                let z_m = if raised { rng.uniform(0.0, 2.5) } else { rng.uniform(-1.9, -1.7) };
                Point {
                    x_m,
                    y_m,
                    z_m,
                    // Pillarized here directly: on the feature's scale (reflectivity x 255).
                    intensity: rng.uniform(0.0, 255.0),
                    time_lag_s: 0.05 * rng.below(3) as f32,
                }
            })
            .collect()
    }

    fn pillars(grid: &GridSpec, seed: u64) -> lidar2map::pillars::Pillars {
        lidar2map::pillars::pillarize(&cloud(grid, 20_000, seed), grid).unwrap()
    }

    fn logits(model: &ModelProto, p: &lidar2map::pillars::Pillars) -> Vec<f32> {
        let frame = CalibrationFrame { point_features: &p.features, cell_index: &p.cell_index };
        let mut session = ProtoSession::new(model, Some(2)).unwrap();
        session.run(&frame, |out| extract(out, OUTPUT_LOGITS).map(<[f32]>::to_vec)).unwrap()
    }

    fn exported(seed: u64) -> (tempfile::TempDir, ModelProto, StudentConfig) {
        let config = StudentConfig::cpu_small();
        let dir = tempfile::tempdir().unwrap();
        let out = export_untrained(&config, seed, dir.path()).unwrap();
        let model = ModelProto::parse_from_bytes(&std::fs::read(out.fp32).unwrap()).unwrap();
        (dir, model, config)
    }

    #[test]
    fn range_methods_parse_and_name_each_other() {
        for m in [RangeMethod::MinMax, RangeMethod::Percentile(99.9), RangeMethod::DEFAULT] {
            assert_eq!(RangeMethod::parse(&m.name()).unwrap(), m);
        }
        assert_eq!(RangeMethod::parse("percentile").unwrap(), RangeMethod::Percentile(99.99));
        for bad in ["entropy", "percentile-40", "percentile-101", "percentile-x"] {
            let e = RangeMethod::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad) && e.contains("minmax"), "{e}");
        }
    }

    #[test]
    fn parameters_cover_their_ranges() {
        let (scale, zero) = uint8_params(-1.0, 3.0);
        assert!((scale - 4.0 / 255.0).abs() < 1e-7 && zero == 64, "{scale} {zero}");
        for x in [-1.0f32, -0.3, 0.0, 1.7, 3.0] {
            let q = ((x / scale).round() + f32::from(zero)).clamp(0.0, 255.0);
            let back = (q - f32::from(zero)) * scale;
            assert!((back - x).abs() <= scale / 2.0 + 1e-6, "{x} -> {back}");
        }
        assert_eq!(uint8_params(0.0, 5.0).1, 0, "a Relu output's zero point is 0");
        assert!(uint8_params(0.0, 0.0).0 > 0.0, "an all-zero tensor still has a positive scale");
        let (scales, values) = int8_weights(&[0.5, -1.0, 0.25, 0.0, 0.0, 0.0], 2);
        assert_eq!(scales, vec![1.0 / 127.0, 1.0]);
        assert_eq!(values, vec![64, -127, 32, 0, 0, 0]);
    }

    #[test]
    fn a_percentile_range_leaves_out_rare_outliers() {
        let mut stats = TensorStats::new();
        let mut values: Vec<f32> = (0..100_000).map(|i| (i % 1000) as f32 / 1000.0).collect();
        values.push(1000.0);
        stats.min = 0.0;
        stats.max = 1000.0;
        stats.histogram = vec![0; HISTOGRAM_BINS];
        for v in &values {
            let b = stats.bin(*v);
            stats.histogram[b] += 1;
        }
        assert_eq!(stats.range(RangeMethod::MinMax), (0.0, 1000.0));
        let (lo, hi) = stats.range(RangeMethod::Percentile(99.99));
        assert_eq!(lo, 0.0);
        // The outlier is one value in 100,001: the range ends at the first histogram bin edge.
        assert!(hi > 0.9 && hi < 1.0 + 1000.0 / HISTOGRAM_BINS as f32 + 1e-3, "{hi}");
    }

    #[test]
    fn folding_batch_norms_keeps_the_outputs() {
        let (_dir, model, config) = exported(3);
        let mut folded = model.clone();
        let count = fold_batch_norms(graph::graph_mut(&mut folded).unwrap()).unwrap();
        let g = graph::graph(&folded).unwrap();
        let convs = g.node.iter().filter(|n| n.op_type == "Conv").count();
        // Every convolution's batch norm; only the per-point one (after the linear layer) stays.
        assert_eq!(count, convs - 1, "the classifier has no batch norm");
        assert_eq!(g.node.iter().filter(|n| n.op_type == "BatchNormalization").count(), 1);
        let p = pillars(&config.grid, 1);
        let (a, b) = (logits(&model, &p), logits(&folded, &p));
        let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
        let diff = a.iter().zip(&b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(diff <= 1e-4 * scale.max(1.0), "max |difference| {diff} (logits up to {scale})");
    }

    #[test]
    fn the_plan_quantizes_the_bev_network_and_not_the_points() {
        let (_dir, mut model, _) = exported(4);
        let g = graph::graph_mut(&mut model).unwrap();
        fold_batch_norms(g).unwrap();
        let convs = g.node.iter().filter(|n| n.op_type == "Conv").count();
        let plan = plan(g, &Int8Options::default()).unwrap();
        assert_eq!((plan.convs.len(), plan.float_convs), (convs - 1, 1));
        let first_conv = g.node.iter().position(|n| n.op_type == "Conv").unwrap();
        let upstream: BTreeSet<&String> = g.node[..first_conv].iter().flat_map(|n| n.output.iter()).collect();
        // Only the pillar map itself (the first convolution's input) is quantized upstream.
        let quantized_upstream: Vec<_> = plan.tensors.iter().filter(|t| upstream.contains(t)).collect();
        assert_eq!(quantized_upstream, vec![&g.node[first_conv].input[0]]);
        for &c in &plan.convs {
            assert!(plan.tensors.contains(&g.node[c].input[0]), "{}", g.node[c].name);
        }
        assert!(!plan.tensors.iter().any(|t| t == OUTPUT_LOGITS));
        let shared = plan.shared_groups();
        assert!(!shared.is_empty(), "the upsampling Resize outputs share their inputs' parameters");
        for n in g.node.iter().filter(|n| n.op_type == "Resize" || n.op_type == "Concat") {
            let (input, output) = (&n.input[0], &n.output[0]);
            assert_eq!(plan.group[input], plan.group[output], "{} {}", n.op_type, n.name);
        }
        let apart = Int8Options { concat_shares_range: false, ..Int8Options::default() };
        let apart = super::plan(g, &apart).unwrap();
        let concat = g.node.iter().find(|n| n.op_type == "Concat").unwrap();
        assert_ne!(apart.group[&concat.input[0]], apart.group[&concat.output[0]]);
        let keep_first = Int8Options { keep_first_conv: true, ..Int8Options::default() };
        let fewer = super::plan(g, &keep_first).unwrap();
        assert_eq!((fewer.convs.len(), fewer.float_convs), (convs - 2, 2));
        assert!(!fewer.tensors.contains(&g.node[first_conv].input[0]));
    }

    #[test]
    fn the_int8_graph_follows_the_fp32_one() {
        let (_dir, model, config) = exported(5);
        let calibration: Vec<_> = (10..14).map(|s| pillars(&config.grid, s)).collect();
        let frames: Vec<CalibrationFrame<'_>> = calibration
            .iter()
            .map(|p| CalibrationFrame { point_features: &p.features, cell_index: &p.cell_index })
            .collect();
        let (int8, report) = quantize_int8(&model, &frames, &Int8Options::default()).unwrap();
        assert_eq!(report.frames, 4);
        let g = graph::graph(&int8).unwrap();
        let count = |op: &str| g.node.iter().filter(|n| n.op_type == op).count();
        assert_eq!(count("QuantizeLinear"), report.quantized_tensors);
        // Activations, plus each quantized convolution's weight and bias.
        assert_eq!(count("DequantizeLinear"), report.quantized_tensors + 2 * report.quantized_convs);
        let int8_weights = g.initializer.iter().filter(|t| t.data_type == INT8 && t.dims.len() == 4).count();
        assert_eq!(int8_weights, report.quantized_convs);
        let p = pillars(&config.grid, 99);
        let (a, b) = (logits(&model, &p), logits(&int8, &p));
        let rms = |v: &mut dyn Iterator<Item = f32>| {
            let (sum, n) = v.fold((0f64, 0usize), |(s, n), x| (s + f64::from(x) * f64::from(x), n + 1));
            (sum / n.max(1) as f64).sqrt()
        };
        let error = rms(&mut a.iter().zip(&b).map(|(x, y)| x - y)) / rms(&mut a.iter().copied());
        assert!(error < 0.1, "INT8 logits differ from FP32's by {error} (relative RMS)");
        assert!(error > 0.0, "the INT8 graph computes something else than the FP32 one");
        // Calibration is deterministic.
        let (again, _) = quantize_int8(&model, &frames, &Int8Options::default()).unwrap();
        assert_eq!(again.write_to_bytes().unwrap(), int8.write_to_bytes().unwrap());
    }
}
