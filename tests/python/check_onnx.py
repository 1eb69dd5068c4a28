#!/usr/bin/env python3
"""Checks an ONNX file with the reference tools and optionally runs it in ONNX Runtime.

    check_onnx.py MODEL.onnx [--input NAME=FILE.npy ...] [--inputs FILE.npz]
                  [--output-dir DIR] [--threads N]

1. `onnx.checker.check_model(model, full_check=True)` (strict shape inference included).
2. Prints one JSON line describing the model: IR version, opsets, inputs and outputs
   (name, element type, shape with symbolic axes) and metadata_props.
3. With inputs (.npy per name, or one .npz), runs the model on ONNX Runtime's CPU provider
   and writes each output as DIR/<output name>.npy (DIR defaults to the working folder).

Exit status 0 on success; 1 with the reason on stderr otherwise.
"""

import argparse
import json
import os
import sys

import numpy as np
import onnx


def describe(model):
    def value_info(v):
        t = v.type.tensor_type
        return {
            "name": v.name,
            "elem_type": onnx.TensorProto.DataType.Name(t.elem_type),
            "shape": [d.dim_param if d.dim_param else d.dim_value for d in t.shape.dim],
        }

    return {
        "ir_version": model.ir_version,
        "opsets": {o.domain or "ai.onnx": o.version for o in model.opset_import},
        "inputs": [value_info(v) for v in model.graph.input],
        "outputs": [value_info(v) for v in model.graph.output],
        "metadata": {p.key: p.value for p in model.metadata_props},
        "nodes": len(model.graph.node),
    }


def load_inputs(args):
    feeds = {}
    if args.inputs:
        with np.load(args.inputs) as npz:
            feeds.update({k: npz[k] for k in npz.files})
    for item in args.input or []:
        name, sep, path = item.partition("=")
        if not sep:
            raise SystemExit(f"--input expects NAME=FILE.npy, got {item!r}")
        feeds[name] = np.load(path)
    return feeds


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("--input", action="append", help="NAME=FILE.npy (repeatable)")
    parser.add_argument("--inputs", help="an .npz holding every input by name")
    parser.add_argument("--output-dir", default=".")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    try:
        model = onnx.load(args.model)
    except Exception as e:  # unreadable file or corrupt protobuf
        print(f"{args.model}: not a readable ONNX model: {e}", file=sys.stderr)
        return 1
    try:
        onnx.checker.check_model(model, full_check=True)
    except Exception as e:  # the checker raises several exception types
        print(f"{args.model}: onnx.checker failed: {e}", file=sys.stderr)
        return 1
    print(json.dumps(describe(model), sort_keys=True))

    feeds = load_inputs(args)
    if not feeds:
        return 0
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = args.threads
    options.inter_op_num_threads = 1
    session = ort.InferenceSession(args.model, options, providers=["CPUExecutionProvider"])
    names = [o.name for o in session.get_outputs()]
    outputs = session.run(names, feeds)
    os.makedirs(args.output_dir, exist_ok=True)
    for name, value in zip(names, outputs):
        np.save(os.path.join(args.output_dir, f"{name}.npy"), np.ascontiguousarray(value))
    return 0


if __name__ == "__main__":
    sys.exit(main())
