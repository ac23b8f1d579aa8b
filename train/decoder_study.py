"""Heatmap decoders compared on one exported network (no training): PCK@2 / PCK@5 / median px
error of the validation instances (and the training probe) of train.py's split, decoded by each
rule in train/geometry.py, the network run by onnxruntime.

  /work/trainvenv/bin/python train/decoder_study.py [--onnx models/keypoints.onnx] [--val-max 2000]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time

import numpy as np
import onnxruntime as ort
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import data as D  # noqa: E402
import geometry as geo  # noqa: E402
from train import Validator  # noqa: E402


class OrtNet:
    """An ONNX keypoint graph behind the callable interface `Validator.run` expects; outputs are
    memoised by input bytes, so that every decoder reads the same network outputs once computed."""

    def __init__(self, path, threads):
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        self.sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        self.input = self.sess.get_inputs()[0].name
        self.output = [o.name for o in self.sess.get_outputs() if o.name == "heatmaps"] or None
        self.memo = {}

    def eval(self):
        pass

    def train(self):
        pass

    def __call__(self, x):
        x = np.ascontiguousarray(x.numpy())
        key = hashlib.blake2b(x.tobytes(), digest_size=16).digest()
        if key not in self.memo:
            self.memo[key] = self.sess.run(self.output, {self.input: x})[0]
        return torch.from_numpy(self.memo[key])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="/tmp/testbed")
    ap.add_argument("--split", default="train")
    ap.add_argument("--onnx", default="models/keypoints.onnx")
    ap.add_argument("--sigma", type=float, default=1.25, help="the training target's sigma, heatmap cells")
    ap.add_argument("--val-max", type=int, default=2000)
    ap.add_argument("--train-eval", type=int, default=400)
    ap.add_argument("--seed", type=int, default=2026, help="train.py's seed (the same val split)")
    ap.add_argument("--val-frac", type=float, default=0.1)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default="", help="also write the results here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    objects, C, _ = D.load_objects(args.data)
    insts, _ = D.index_split(args.data, args.split, {o.id for o in objects}, 0.05)
    train, val, how = D.split_train_val(insts, args.val_frac, args.seed)
    maker = D.CropMaker(objects, C, 128, 32, args.sigma)
    net = OrtNet(args.onnx, args.threads)
    decoders = {
        "argmax": lambda h: (np.stack(np.divmod(h.reshape(len(h), -1).argmax(1), h.shape[-1])[::-1], 1),
                             h.reshape(len(h), -1).max(1)),
        "log-parabola (shipped)": geo.decode_heatmaps,
        "local mean 3x3": lambda h: geo.decode_heatmaps_local_mean(h, 1),
        "DARK, step 1": lambda h: geo.decode_heatmaps_dark(h, args.sigma, 1),
        "DARK, step 2": lambda h: geo.decode_heatmaps_dark(h, args.sigma, 2),
        "log-parabola on modulated": lambda h: geo.decode_heatmaps_modulated(h, args.sigma),
    }
    sets = {"val": Validator(maker, val, args, limit=args.val_max, salt=11)}
    if args.train_eval > 0:
        sets["train probe"] = Validator(maker, train, args, limit=args.train_eval, salt=17)
    print(f"{args.onnx}: {len(val)} val instances ({how}); using {len(sets['val'].items)}", flush=True)
    out = {}
    for name, dec in decoders.items():
        t0 = time.time()
        for sname, v in sets.items():
            r = v.run(net, False, decode=dec)
            out.setdefault(name, {})[sname] = r
            g, nb = r["gt_box"], r["noisy_box"]
            print(f"{name:28s} {sname:12s} PCK@2 {g['pck2']:.3f} PCK@5 {g['pck5']:.3f} median {g['median_px']:.2f} px"
                  f" | noisy box PCK@2 {nb['pck2']:.3f} PCK@5 {nb['pck5']:.3f} median {nb['median_px']:.2f} px"
                  f"  ({time.time() - t0:.0f} s)", flush=True)
    if args.json:
        json.dump(out, open(args.json, "w"), indent=1)


if __name__ == "__main__":
    main()
