"""Recomputes the demo's validation IoU from its label PNGs, independently of the Rust code.

Usage: recompute_miou.py OUT_DIR
Reads OUT_DIR/metrics.json for the list of (pred, truth) PNG pairs and the class names, sums
intersections and unions per class over all pairs (the reference's convention: argmax labels,
counts pooled over the validation set, mean over the foreground classes whose union is not
empty) and prints one JSON object: {"miou": ..., "iou": [...], "frames": n}.
"""
import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image


def main() -> None:
    out = Path(sys.argv[1])
    metrics = json.loads((out / "metrics.json").read_text())
    classes = len(metrics["classes"])
    inter = np.zeros(classes, dtype=np.int64)
    union = np.zeros(classes, dtype=np.int64)
    frames = metrics["label_pngs"]["frames"]
    for f in frames:
        pred_img = Image.open(out / f["pred"])
        truth_img = Image.open(out / f["truth"])
        assert pred_img.mode == "L" and truth_img.mode == "L", (pred_img.mode, truth_img.mode)
        pred = np.asarray(pred_img, dtype=np.int64)
        truth = np.asarray(truth_img, dtype=np.int64)
        assert pred.shape == truth.shape, (f["pred"], pred.shape, truth.shape)
        for c in range(classes):
            p, t = pred == c, truth == c
            inter[c] += np.count_nonzero(p & t)
            union[c] += np.count_nonzero(p | t)
    iou = [float(i) / float(u) if u > 0 else None for i, u in zip(inter, union)]
    fg = [v for v in iou[1:] if v is not None]
    miou = sum(fg) / len(fg) if fg else 0.0
    print(json.dumps({"miou": miou, "iou": iou, "frames": len(frames)}))


if __name__ == "__main__":
    main()
