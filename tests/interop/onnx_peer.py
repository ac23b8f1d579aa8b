#!/usr/bin/env python3
"""onnxruntime (Python) and numpy as independent peers for metapose's keypoint network.

  heatmaps MODEL   reads {"shape": [N, 3, H, W], "data": [...]} on stdin, runs onnxruntime (2 threads),
                   prints {"shape": [...], "data": [...]} of the output "heatmaps"
  crop             reads {"image": [[...]] H x W x 3 uint8, "box": [x, y, w, h], "factor": f, "n": N,
                   "mean": [3], "std": [3]}; prints the normalised N x N crop (CHW, flat) computed with
                   numpy from the card's mapping: input pixel (i, j) centre = o + (i + 0.5, j + 0.5) * S / N,
                   bilinear, zero outside the image
  decode CARD      reads {"shape": [N, 3, H, W], "data": [...]}, runs the card's model with onnxruntime and
                   decodes every channel by the card's output.decoding with train/geometry.py's
                   decode_by_rule; prints {"positions": N x C x 2 (heatmap cells), "peaks": N x C, "gaps":
                   N x C (top value minus the runner-up, to skip near-ties of the argmax)}
  bench MODEL      reads {"batch": B, "rounds": R}; prints median ms per run of onnxruntime at that batch
"""
import json
import sys
import time

import numpy as np
import onnxruntime as ort


def session(path):
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    so.inter_op_num_threads = 1
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


def crop(req):
    img = np.asarray(req["image"], dtype=np.float64)
    h, w = img.shape[:2]
    x, y, bw, bh = req["box"]
    side = req["factor"] * max(bw, bh)
    ox, oy = x + bw / 2 - side / 2, y + bh / 2 - side / 2
    n = req["n"]
    out = np.zeros((3, n, n))
    for j in range(n):
        v = oy + (j + 0.5) * side / n
        for i in range(n):
            u = ox + (i + 0.5) * side / n
            x0, y0 = int(np.floor(u)), int(np.floor(v))
            ax, ay = u - x0, v - y0
            acc = np.zeros(3)
            for (xx, yy, wt) in ((x0, y0, (1 - ax) * (1 - ay)), (x0 + 1, y0, ax * (1 - ay)),
                                 (x0, y0 + 1, (1 - ax) * ay), (x0 + 1, y0 + 1, ax * ay)):
                if 0 <= xx < w and 0 <= yy < h:
                    acc += wt * img[yy, xx]
            out[:, j, i] = (acc / 255.0 - np.asarray(req["mean"])) / np.asarray(req["std"])
    return out.reshape(-1).tolist()


def main():
    mode = sys.argv[1]
    req = json.load(sys.stdin)
    if mode == "heatmaps":
        s = session(sys.argv[2])
        x = np.asarray(req["data"], dtype=np.float32).reshape(req["shape"])
        y = s.run(["heatmaps"], {"input": x})[0]
        json.dump({"shape": list(y.shape), "data": y.reshape(-1).tolist()}, sys.stdout)
    elif mode == "crop":
        json.dump({"data": crop(req)}, sys.stdout)
    elif mode == "decode":
        import os
        import yaml
        root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
        sys.path.insert(0, os.path.join(root, "train"))
        import geometry as geo
        card = yaml.safe_load(open(sys.argv[2]))
        s = session(os.path.join(os.path.dirname(sys.argv[2]), card["model"]))
        x = np.asarray(req["data"], dtype=np.float32).reshape(req["shape"])
        names = [o.name for o in s.get_outputs()]
        out = dict(zip(names, s.run(names, {"input": x})))
        hm = out[card["output"]["name"]]
        off = card["output"].get("offsets")
        off = out[off["name"]].reshape(hm.shape[0], hm.shape[1], 2, *hm.shape[2:]) if off else None
        pos, peak = geo.decode_by_rule(hm, card["output"].get("decoding"), off)
        top2 = np.sort(hm.reshape(hm.shape[0], hm.shape[1], -1), axis=-1)[..., -2:]
        json.dump({"positions": pos.tolist(), "peaks": peak.tolist(),
                   "gaps": (top2[..., 1] - top2[..., 0]).tolist()}, sys.stdout)
    elif mode == "bench":
        s = session(sys.argv[2])
        shape = s.get_inputs()[0].shape
        x = np.random.default_rng(0).normal(size=(req["batch"], 3, shape[2], shape[3])).astype(np.float32)
        s.run(["heatmaps"], {"input": x})
        t = []
        for _ in range(req["rounds"]):
            t0 = time.perf_counter()
            s.run(["heatmaps"], {"input": x})
            t.append((time.perf_counter() - t0) * 1000.0)
        json.dump({"median_ms": float(np.median(t)), "onnxruntime": ort.__version__}, sys.stdout)


if __name__ == "__main__":
    main()
