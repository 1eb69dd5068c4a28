#!/usr/bin/env python3
"""The reference INT8 quantizer, as a cross-check of lidar2map's own (export/src/onnx/int8.rs).

    quantize_reference.py FP32.onnx OURS.int8.onnx --calibration DIR --eval DIR
                          [--method minmax|percentile] [--out REF.int8.onnx]

Quantizes FP32.onnx with ONNX Runtime's own static quantizer in the same configuration as
ours (QDQ format, symmetric per-channel int8 weights, uint8 activations, the same calibration
frames; Conv, Add, Concat and Resize quantized), then runs FP32, ours and the reference on the
evaluation frames and prints one JSON line:

    {"frames": N, "ours": {"rel_rms": .., "agreement": ..}, "reference": {...},
     "reference_nodes": {"QuantizeLinear": .., "DequantizeLinear": ..}}

rel_rms = RMS(logits - fp32 logits) / RMS(fp32 logits) over all frames; agreement = fraction
of cells whose argmax label equals FP32's.

A frame folder holds NNN.point_features.npy ([N, 15] float32) and NNN.point_cell_index.npy
([N, 1] int64) pairs. Exit status 0 on success; 1 with the reason on stderr otherwise.
"""

import argparse
import glob
import json
import os
import sys
import tempfile

import numpy as np
import onnxruntime as ort
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)


def frames(folder):
    paths = sorted(glob.glob(os.path.join(folder, "*.point_features.npy")))
    if not paths:
        raise SystemExit(f"no *.point_features.npy in {folder}")
    out = []
    for p in paths:
        index = p.replace(".point_features.npy", ".point_cell_index.npy")
        out.append({"point_features": np.load(p), "point_cell_index": np.load(index)})
    return out


class Reader(CalibrationDataReader):
    def __init__(self, feeds):
        self.feeds = iter(feeds)

    def get_next(self):
        return next(self.feeds, None)


def session(path):
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    return ort.InferenceSession(path, options, providers=["CPUExecutionProvider"])


def logits(sess, feeds):
    return [sess.run(["logits"], f)[0] for f in feeds]


def score(candidate, reference):
    diff = np.concatenate([(c - r).ravel() for c, r in zip(candidate, reference)])
    base = np.concatenate([r.ravel() for r in reference])
    rel_rms = float(np.sqrt(np.mean(diff**2)) / max(np.sqrt(np.mean(base**2)), 1e-12))
    same = sum(int((c.argmax(axis=1) == r.argmax(axis=1)).sum()) for c, r in zip(candidate, reference))
    cells = sum(r[:, 0].size for r in reference)
    return {"rel_rms": rel_rms, "agreement": same / cells}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("fp32")
    parser.add_argument("ours")
    parser.add_argument("--calibration", required=True)
    parser.add_argument("--eval", required=True)
    parser.add_argument("--method", default="minmax", choices=["minmax", "percentile"])
    parser.add_argument("--out")
    args = parser.parse_args()

    calibration = frames(args.calibration)
    evaluation = frames(args.eval)
    out = args.out or os.path.join(tempfile.mkdtemp(), "reference.int8.onnx")
    method = CalibrationMethod.MinMax if args.method == "minmax" else CalibrationMethod.Percentile
    quantize_static(
        args.fp32,
        out,
        Reader(calibration),
        quant_format=QuantFormat.QDQ,
        per_channel=True,
        activation_type=QuantType.QUInt8,
        weight_type=QuantType.QInt8,
        op_types_to_quantize=["Conv", "Add", "Concat", "Resize"],
        calibrate_method=method,
        extra_options={"ActivationSymmetric": False, "WeightSymmetric": True},
    )
    import onnx

    counts = {"QuantizeLinear": 0, "DequantizeLinear": 0}
    for n in onnx.load(out).graph.node:
        if n.op_type in counts:
            counts[n.op_type] += 1
    fp32 = logits(session(args.fp32), evaluation)
    result = {
        "frames": len(evaluation),
        "ours": score(logits(session(args.ours), evaluation), fp32),
        "reference": score(logits(session(out), evaluation), fp32),
        "reference_nodes": counts,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    try:
        main()
    except SystemExit:
        raise
    except Exception as e:  # noqa: BLE001 - reported to the Rust test
        print(f"{type(e).__name__}: {e}", file=sys.stderr)
        sys.exit(1)
