"""Train the visible-mask head (model.MaskHead) on the frozen, shipped keypoint network.

The head reads the features the heatmap head reads (the input of the last 1x1 convolution
of models/keypoints.onnx, computed by onnxruntime on the shipped graph), and
train/export_mask.py grafts it onto that graph as a second output, so the heatmaps stay
bit-identical to the shipped model's. Targets: the instance's
BOP mask_visib resampled onto the crop's heatmap grid (area average of the 4x4 input pixels of
each cell, i.e. the visible share of the cell), binary cross-entropy on the crop's object's
channel only. Crops use the same detector-like box noise, colour jitter and blur as the
keypoint training, but no synthetic occluder patches (they would change the visible mask).
With --plain-background P, a share P of the crops has everything outside the image's objects
(the union of its instances' mask_visib) replaced by one flat colour, black half of the time:
the background of the renders Meta Pose-Full runs the network on.

  python train/train_mask.py --onnx models/keypoints.onnx --card models/keypoints.yaml \
      --data /tmp/testbed --split train --steps 1000 --out train/runs/mask1
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import data as D  # noqa: E402
import geometry as geo  # noqa: E402
import yaml  # noqa: E402
from model import MaskHead  # noqa: E402


def feature_output(model):
    """Name of the tensor the heatmap head (the Conv producing `heatmaps`) reads."""
    head = next(n for n in model.graph.node if "heatmaps" in n.output)
    assert head.op_type == "Conv", head.op_type
    return head.input[0]


class Features:
    """The shipped graph with its head's input as an extra output, run by onnxruntime."""

    def __init__(self, onnx_path, threads):
        import onnx
        import onnxruntime as ort

        m = onnx.load(onnx_path)
        self.name = feature_output(m)
        m.graph.output.append(onnx.helper.make_tensor_value_info(self.name, onnx.TensorProto.FLOAT, None))
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        self.sess = ort.InferenceSession(m.SerializeToString(), so, providers=["CPUExecutionProvider"])

    def __call__(self, x):
        return torch.from_numpy(self.sess.run([self.name], {"input": x.numpy()})[0])


def mask_path(inst):
    return os.path.join(inst.scene_dir, "mask_visib", f"{inst.im_id:06d}_{inst.inst:06d}.png")


def objects_mask(inst):
    """HxWx1 float mask of every object instance visible in inst's image (union of mask_visib)."""
    d = os.path.join(inst.scene_dir, "mask_visib")
    union = None
    for name in sorted(os.listdir(d)):
        if name.startswith(f"{inst.im_id:06d}_"):
            m = np.asarray(Image.open(os.path.join(d, name))) > 0
            union = m if union is None else union | m
    return union.astype(np.float32)[..., None]


def flat_background(crop, inst, maker, ox, oy, side, rng):
    """crop (NxNx3, 0..255) with the pixels outside all objects set to one flat colour."""
    fg = geo.resample_crop(objects_mask(inst), ox, oy, side, maker.N)
    colour = np.zeros(3, np.float32) if rng.random() < 0.5 else rng.uniform(0.0, 255.0, 3).astype(np.float32)
    return (crop * fg + colour * (1.0 - fg)).astype(crop.dtype)


def make(inst, maker, rng, augment, plain_background=0.0):
    """(input 3xNxN, target MxM visible share, object index)."""
    img = maker.cache.get(inst.rgb_path)
    ox, oy, side = maker.crop_box(inst, rng if augment else None)
    crop = geo.resample_crop(img, ox, oy, side, maker.N)
    if augment and plain_background > 0.0 and rng.random() < plain_background:
        crop = flat_background(crop, inst, maker, ox, oy, side, rng)
    if augment:
        crop = D.photometric(crop, rng)
        if rng.random() < 0.3:
            crop = D.gaussian_blur(crop, rng.uniform(0.5, 1.5))
    m = (np.asarray(Image.open(mask_path(inst))) > 0).astype(np.float32)[..., None]
    mc = geo.resample_crop(m, ox, oy, side, maker.N)[..., 0]
    f = maker.N // maker.M
    tgt = mc.reshape(maker.M, f, maker.M, f).mean(axis=(1, 3))
    return D.normalise(crop), np.clip(tgt, 0.0, 1.0).astype(np.float32)


def batch(insts, maker, obj_index, rng, augment, plain_background=0.0):
    xs, ts, ks = [], [], []
    for inst in insts:
        x, t = make(inst, maker, rng, augment, plain_background)
        xs.append(x)
        ts.append(t)
        ks.append(obj_index[inst.obj_id])
    return torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(ts)), torch.tensor(ks)


def pick(logits, ks):
    return logits[torch.arange(len(ks)), ks]


def evaluate(feats, head, val, maker, obj_index, batch_size=64):
    head.eval()
    inter = union = 0.0
    bce = 0.0
    n = 0
    rng = np.random.default_rng(0)
    with torch.no_grad():
        for i in range(0, len(val), batch_size):
            x, t, k = batch(val[i:i + batch_size], maker, obj_index, rng, augment=False)
            z = pick(head(feats(x)), k)
            bce += float(F.binary_cross_entropy_with_logits(z, t, reduction="sum"))
            p = torch.sigmoid(z) > 0.5
            g = t > 0.5
            inter += float((p & g).sum())
            union += float((p | g).sum())
            n += t.numel()
    head.train()
    return {"bce": bce / max(n, 1), "iou": inter / max(union, 1.0)}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--onnx", default="models/keypoints.onnx", help="shipped keypoint network (frozen)")
    ap.add_argument("--card", default="models/keypoints.yaml")
    ap.add_argument("--data", default="/tmp/testbed")
    ap.add_argument("--split", default="train")
    ap.add_argument("--out", required=True)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--val-scenes", type=int, default=4, help="last N scenes held out")
    ap.add_argument("--val-max", type=int, default=400)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plain-background", type=float, default=0.0,
                    help="share of training crops whose background (outside all objects) is one flat colour")
    ap.add_argument("--init", default="", help="start from this mask_head.pt's weights (e.g. the head of an earlier network)")
    args = ap.parse_args(argv)
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    os.makedirs(args.out, exist_ok=True)
    feats = Features(args.onnx, args.threads)
    card = yaml.safe_load(open(args.card))
    objects, C, _ = D.load_objects(args.data)
    assert [o.id for o in objects] == [o["id"] for o in card["objects"]], "card and data disagree on objects"
    obj_index = {o.id: i for i, o in enumerate(objects)}
    maker = D.CropMaker(objects, C, card["input"]["width"], card["output"]["width"])
    insts, skipped = D.index_split(args.data, args.split, set(obj_index))
    scenes = sorted({i.scene_id for i in insts})
    val_scenes = set(scenes[-args.val_scenes:])
    train = [i for i in insts if i.scene_id not in val_scenes]
    val = [i for i in insts if i.scene_id in val_scenes][: args.val_max]
    print(f"{len(train)} training / {len(val)} validation instances (val scenes {sorted(val_scenes)}), skipped {skipped}",
          flush=True)
    x0, _, _ = batch(train[:1], maker, obj_index, rng=np.random.default_rng(0), augment=False)
    head = MaskHead(len(objects), ch=feats(x0).shape[1])
    if args.init:
        head.load_state_dict(torch.load(args.init, weights_only=False)["head"])
        print(f"initialised from {args.init}", flush=True)
    opt = torch.optim.AdamW(head.parameters(), lr=args.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr, total_steps=args.steps, pct_start=0.05)
    rng = np.random.default_rng([args.seed, 11])
    log = open(os.path.join(args.out, "metrics.jsonl"), "a")
    t0 = time.time()
    running = 0.0
    for step in range(1, args.steps + 1):
        idx = rng.integers(len(train), size=args.batch)
        x, t, k = batch([train[i] for i in idx], maker, obj_index, rng, augment=True,
                        plain_background=args.plain_background)
        z = pick(head(feats(x)), k)
        loss = F.binary_cross_entropy_with_logits(z, t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running = 0.98 * running + 0.02 * loss.item() if step > 1 else loss.item()
        if step % 50 == 0 or step == args.steps:
            rec = {"step": step, "loss": running, "crops_per_s": step * args.batch / (time.time() - t0)}
            if step % 250 == 0 or step == args.steps:
                rec["val"] = evaluate(feats, head, val, maker, obj_index)
                torch.save({"head": head.state_dict(), "objects": [o.id for o in objects], "step": step,
                            "args": vars(args), "val": rec["val"], "feature": feats.name,
                            "channels": feats(x0).shape[1], "train_instances": len(train),
                            "val_instances": len(val), "val_scenes": sorted(val_scenes)},
                           os.path.join(args.out, "mask_head.pt"))
            print(json.dumps(rec), flush=True)
            log.write(json.dumps(rec) + "\n")
            log.flush()


if __name__ == "__main__":
    main()
