"""Graft a trained mask head (train/train_mask.py) onto the shipped keypoint graph as a second
output `masks` (N x objects x M x M, probability that the cell shows the object, visible part),
check it against PyTorch, and record it in the model card. The heatmap path of the graph is not
touched, so `heatmaps` stay bit-identical.

  python train/export_mask.py --head train/runs/mask1/mask_head.pt \
      --onnx models/keypoints.onnx --card models/keypoints.yaml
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


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--head", required=True)
    ap.add_argument("--onnx", default="models/keypoints.onnx")
    ap.add_argument("--card", default="models/keypoints.yaml")
    args = ap.parse_args(argv)
    ck = torch.load(args.head, weights_only=False, map_location="cpu")
    card = yaml.safe_load(open(args.card))
    ids = [o["id"] for o in card["objects"]]
    assert ck["objects"] == ids, (ck["objects"], ids)
    head = MaskHead(len(ids), ch=ck["channels"])
    head.load_state_dict(ck["head"])
    head.eval()

    base = onnx.load(args.onnx)
    if any(o.name == "masks" for o in base.graph.output):
        # Already grafted: drop the old head first (its nodes all live under mask_head/).
        keep = [n for n in base.graph.node if not n.name.startswith("mask_head/")]
        del base.graph.node[:]
        base.graph.node.extend(keep)
        keep_init = [i for i in base.graph.initializer if not i.name.startswith("mask_head/")]
        del base.graph.initializer[:]
        base.graph.initializer.extend(keep_init)
        outs = [o for o in base.graph.output if o.name != "masks"]
        del base.graph.output[:]
        base.graph.output.extend(outs)
    feat = feature_output(base)
    assert feat == ck["feature"], (feat, ck["feature"])
    M = card["output"]["height"]
    tmp = args.onnx + ".head.onnx"
    torch.onnx.export(Head(head), (torch.randn(2, ck["channels"], M, M),), tmp, dynamo=False, opset_version=17,
                      input_names=["features"], output_names=["masks"],
                      dynamic_axes={"features": {0: "batch"}, "masks": {0: "batch"}}, do_constant_folding=True)
    h = onnx.load(tmp)
    os.remove(tmp)
    rename = {"features": feat}
    for i in h.graph.initializer:
        rename[i.name] = "mask_head/" + i.name
    for n in h.graph.node:
        for v in list(n.output):
            if v != "masks":
                rename.setdefault(v, "mask_head/" + v)
    for i in h.graph.initializer:
        i.name = rename[i.name]
    for k, n in enumerate(h.graph.node):
        n.name = f"mask_head/{n.name or n.op_type + str(k)}"
        for j, v in enumerate(n.input):
            n.input[j] = rename.get(v, v)
        for j, v in enumerate(n.output):
            n.output[j] = rename.get(v, v)
    base.graph.node.extend(h.graph.node)
    base.graph.initializer.extend(h.graph.initializer)
    base.graph.output.extend([o for o in h.graph.output if o.name == "masks"])
    onnx.checker.check_model(base)
    tmp_full = args.onnx + ".new"
    onnx.save(base, tmp_full)

    # Check: heatmaps unchanged, masks = PyTorch head on the graph's own features.
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    old = ort.InferenceSession(args.onnx, so, providers=["CPUExecutionProvider"])
    new = ort.InferenceSession(tmp_full, so, providers=["CPUExecutionProvider"])
    probe = onnx.load(args.onnx)
    probe.graph.output.append(onnx.helper.make_tensor_value_info(feat, onnx.TensorProto.FLOAT, None))
    fsess = ort.InferenceSession(probe.SerializeToString(), so, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    worst_h = worst_m = 0.0
    for b in (1, 3, 8):
        x = rng.standard_normal((b, 3, card["input"]["height"], card["input"]["width"])).astype(np.float32)
        h_old = old.run(["heatmaps"], {"input": x})[0]
        h_new, m_new = new.run(["heatmaps", "masks"], {"input": x})
        f = fsess.run([feat], {"input": x})[0]
        with torch.no_grad():
            m_ref = torch.sigmoid(head(torch.from_numpy(f))).numpy()
        assert m_new.shape == (b, len(ids), M, M), m_new.shape
        worst_h = max(worst_h, float(np.abs(h_new - h_old).max()))
        worst_m = max(worst_m, float(np.abs(m_new - m_ref).max()))
    print(f"heatmaps vs shipped graph: max |diff| {worst_h}; masks vs PyTorch: {worst_m}")
    if worst_h != 0.0 or worst_m > 1e-5:
        sys.exit("grafted graph does not match")
    os.replace(tmp_full, args.onnx)

    sha = hashlib.sha256(open(args.onnx, "rb").read()).hexdigest()
    card["onnx_sha256"] = sha
    card["mask_output"] = {
        "name": "masks", "layout": "NCHW", "dtype": "float32", "channels": len(ids), "height": M, "width": M,
        "meaning": "probability that the heatmap cell shows the object (its visible part), one channel per "
                   "object in `objects` order; cell geometry as heatmap_cell_to_image",
        "head": f"2 x (3x3 conv {ck['channels']}->64, ReLU), 1x1 conv -> {len(ids)}, sigmoid, on the input of "
                "the heatmap head (frozen keypoint network)",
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
    print(f"wrote {args.onnx} (sha256 {sha[:12]}…) and {args.card}")


if __name__ == "__main__":
    main()
