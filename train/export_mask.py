"""Ship a trained mask head (train/train_mask.py) beside the keypoint graph: the keypoint graph
gets the features its heatmap head reads as an extra output (no extra computation: the tensor
exists anyway), and the head becomes its own small model `mask_head.onnx` (features -> `masks`,
N x objects x M x M, probability that the cell shows the object, visible part). onnxruntime does
not prune unrequested outputs, so grafting the head into the keypoint graph would make every
plain (render-free) run pay for it; as a separate model it runs only for Meta Pose-Full.
Checks: heatmaps bit-identical to the shipped graph's, masks equal to PyTorch's.

  python train/export_mask.py --head train/runs/mask1/mask_head.pt \
      --onnx models/keypoints.onnx --card models/keypoints.yaml [--head-onnx models/mask_head.onnx]
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import os
import sys

import numpy as np
import onnx
import onnxruntime as ort
import torch
import yaml

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from export import FlowDumper  # noqa: E402
from model import MaskHead  # noqa: E402
from train_mask import feature_output  # noqa: E402


class Head(torch.nn.Module):
    def __init__(self, head):
        super().__init__()
        self.head = head

    def forward(self, f):
        return torch.sigmoid(self.head(f))


def strip_mask_parts(model, feat):
    """The keypoint graph without an earlier graft (nodes and weights under mask_head/, output
    masks) and without a features output."""
    keep = [n for n in model.graph.node if not n.name.startswith("mask_head/")]
    del model.graph.node[:]
    model.graph.node.extend(keep)
    keep_init = [i for i in model.graph.initializer if not i.name.startswith("mask_head/")]
    del model.graph.initializer[:]
    model.graph.initializer.extend(keep_init)
    outs = [o for o in model.graph.output if o.name not in ("masks", feat)]
    del model.graph.output[:]
    model.graph.output.extend(outs)
    return model


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--head", required=True)
    ap.add_argument("--onnx", default="models/keypoints.onnx")
    ap.add_argument("--card", default="models/keypoints.yaml")
    ap.add_argument("--head-onnx", default="", help="default: mask_head.onnx beside --onnx")
    args = ap.parse_args(argv)
    head_path = args.head_onnx or os.path.join(os.path.dirname(os.path.abspath(args.onnx)), "mask_head.onnx")
    ck = torch.load(args.head, weights_only=False, map_location="cpu")
    card = yaml.safe_load(open(args.card))
    ids = [o["id"] for o in card["objects"]]
    assert ck["objects"] == ids, (ck["objects"], ids)
    head = MaskHead(len(ids), ch=ck["channels"])
    head.load_state_dict(ck["head"])
    head.eval()
    M = card["output"]["height"]
    F = ck["channels"]

    shipped = onnx.load(args.onnx)
    feat = feature_output(shipped)
    assert feat == ck["feature"], (feat, ck["feature"])
    base = strip_mask_parts(shipped, feat)
    plain = base.SerializeToString()
    base.graph.output.append(onnx.helper.make_tensor_value_info(feat, onnx.TensorProto.FLOAT, ["batch", F, M, M]))
    onnx.checker.check_model(base)
    tmp_full = args.onnx + ".new"
    onnx.save(base, tmp_full)
    torch.onnx.export(Head(head), (torch.randn(2, F, M, M),), head_path, dynamo=False, opset_version=17,
                      input_names=["features"], output_names=["masks"],
                      dynamic_axes={"features": {0: "batch"}, "masks": {0: "batch"}}, do_constant_folding=True)
    onnx.checker.check_model(onnx.load(head_path))

    # Checks: heatmaps unchanged, masks = PyTorch head on the graph's own features.
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    old = ort.InferenceSession(plain, so, providers=["CPUExecutionProvider"])
    new = ort.InferenceSession(tmp_full, so, providers=["CPUExecutionProvider"])
    hs = ort.InferenceSession(head_path, so, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    worst_h = worst_m = 0.0
    for b in (1, 3, 8):
        x = rng.standard_normal((b, 3, card["input"]["height"], card["input"]["width"])).astype(np.float32)
        h_old = old.run(["heatmaps"], {"input": x})[0]
        h_new, f = new.run(["heatmaps", feat], {"input": x})
        m_new = hs.run(["masks"], {"features": f})[0]
        with torch.no_grad():
            m_ref = torch.sigmoid(head(torch.from_numpy(f))).numpy()
        assert m_new.shape == (b, len(ids), M, M), m_new.shape
        worst_h = max(worst_h, float(np.abs(h_new - h_old).max()))
        worst_m = max(worst_m, float(np.abs(m_new - m_ref).max()))
    print(f"heatmaps vs shipped graph: max |diff| {worst_h}; masks vs PyTorch: {worst_m}")
    if worst_h != 0.0 or worst_m > 1e-5:
        sys.exit("exported graphs do not match")
    os.replace(tmp_full, args.onnx)

    sha = hashlib.sha256(open(args.onnx, "rb").read()).hexdigest()
    card["onnx_sha256"] = sha
    card["mask_output"] = {
        "model": os.path.basename(head_path),
        "model_sha256": hashlib.sha256(open(head_path, "rb").read()).hexdigest(),
        "features": feat, "features_input": "features",
        "name": "masks", "layout": "NCHW", "dtype": "float32", "channels": len(ids), "height": M, "width": M,
        "meaning": "probability that the heatmap cell shows the object (its visible part), one channel per "
                   "object in `objects` order; cell geometry as heatmap_cell_to_image",
        "head": f"2 x (3x3 conv {F}->64, ReLU), 1x1 conv -> {len(ids)}, sigmoid, on the keypoint graph's output "
                "`features` (the input of its heatmap head; frozen keypoint network)",
        "training": {
            "data": f"{ck['args']['data']} ({ck['args']['split']}), {ck['train_instances']} instances; "
                    f"validation: scenes {ck['val_scenes']} ({ck['val_instances']} instances)",
            "target": "BOP mask_visib resampled onto the crop's heatmap grid (visible share of each cell)",
            "loss": "binary cross-entropy on the crop's object's channel",
            "steps": ck["step"], "batch": ck["args"]["batch"], "lr": ck["args"]["lr"], "seed": ck["args"]["seed"],
            "val": ck["val"],
        },
        "check": {"heatmaps_max_abs_diff_vs_shipped": worst_h, "masks_max_abs_diff_vs_torch": worst_m},
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    header = ("# Model card of keypoints.onnx (written by train/export.py; mask_output by train/export_mask.py; "
              "do not edit by hand).\n"
              "# Objects' keypoints are listed in channel order: channel = channel_start + k.\n")
    with open(args.card, "w") as f:
        f.write(header)
        yaml.dump(card, f, Dumper=FlowDumper, sort_keys=False, width=120, allow_unicode=True)
    print(f"wrote {args.onnx} (sha256 {sha[:12]}...), {head_path} and {args.card}")


if __name__ == "__main__":
    main()
