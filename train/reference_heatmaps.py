"""Reference input tensor and heatmaps from Python onnxruntime for one crop, so that the Rust
(ort) side can check that it builds the same input and gets the same heatmaps.

  # from an image and a BOP box [x, y, w, h]:
  python train/reference_heatmaps.py --image rgb/000000.png --box 210 140 80 95 --obj-id 4 --out DIR
  # from a dataset instance (box = GT bbox_visib):
  python train/reference_heatmaps.py --dataset /tmp/testbed --split test --scene 0 --im 0 --inst 1 --out DIR
  # without --scene/--im/--inst: an instance with 0.5 <= visib_fract < 0.95, a box >= 40 px, and
  # preferably a crop running past the image edge (see pick_instance)

With --cut, the image is first cut to the crop square plus --cut-margin px (clipped to the image)
and saved as DIR/source.png, the box translated into it; everything else is then computed on
that small image, so the fixture stays small and self-contained (taps past its edge read 0
exactly as they would past the edge of any image).

Writes DIR/crop_input.npy (1x3xNxN float32, the exact network input), DIR/heatmaps_ref.npy
(1xCxMxM float32, onnxruntime output), DIR/crop_rgb.npy (NxNx3 float32, the resampled 0..255
values before normalisation) and DIR/meta.json (box, crop geometry, object, decoded keypoints
in image px of the source image, versions).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys

import numpy as np
import yaml
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import geometry as geo  # noqa: E402


def normalise(crop, mean, std):
    x = crop / np.float32(255.0)
    x = (x - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None], dtype=np.float32)


def pick_instance(root, split, obj_ids, lo=0.5, hi=0.95, size_wh=(640, 480), max_scenes=10):
    """An instance of a known object with lo <= visib_fract < hi and a box of at least 40 px
    (partly occluded, clearly visible), preferring one whose crop square runs past the image
    edge (so that the fixture exercises the zero border): the first such in (scene, image,
    inst) order within the first max_scenes scenes, else the first without that."""
    base = os.path.join(root, split)
    fallback = None
    for sc in sorted(d for d in os.listdir(base) if d.isdigit())[:max_scenes]:
        gt = json.load(open(os.path.join(base, sc, "scene_gt.json")))
        info = json.load(open(os.path.join(base, sc, "scene_gt_info.json")))
        for im in sorted(gt, key=int):
            for k, (g, gi) in enumerate(zip(gt[im], info[im])):
                bb = gi["bbox_visib"]
                if int(g["obj_id"]) in obj_ids and lo <= gi["visib_fract"] < hi and max(bb[2:]) >= 40:
                    ox, oy, side = geo.crop_square(*geo.box_center_size(bb))
                    if ox < -0.5 or oy < -0.5 or ox + side > size_wh[0] - 0.5 or oy + side > size_wh[1] - 0.5:
                        return int(sc), int(im), k
                    fallback = fallback or (int(sc), int(im), k)
    if fallback:
        return fallback
    raise SystemExit(f"no instance with {lo} <= visib_fract < {hi} in {base}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="models/keypoints.onnx")
    ap.add_argument("--card", default="models/keypoints.yaml")
    ap.add_argument("--image")
    ap.add_argument("--box", type=float, nargs=4, metavar=("X", "Y", "W", "H"))
    ap.add_argument("--obj-id", type=int)
    ap.add_argument("--dataset")
    ap.add_argument("--split", default="test")
    ap.add_argument("--scene", type=int)
    ap.add_argument("--im", type=int)
    ap.add_argument("--inst", type=int)
    ap.add_argument("--cut", action="store_true")
    ap.add_argument("--cut-margin", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--modulated-sigma", type=float, default=1.25,
                    help="blur of the modulated rule's parity keypoints when the card names another rule (cells)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    import onnxruntime as ort

    card = yaml.safe_load(open(args.card))
    N = card["input"]["height"]
    M = card["output"]["height"]
    assert card["crop"]["factor"] == geo.CROP_FACTOR
    source = {}
    if args.dataset and args.scene is None:
        args.scene, args.im, args.inst = pick_instance(args.dataset, args.split, {int(o["id"]) for o in card["objects"]})
    if args.dataset:
        sdir = os.path.join(args.dataset, args.split, f"{args.scene:06d}")
        gt = json.load(open(os.path.join(sdir, "scene_gt.json")))[str(args.im)][args.inst]
        info = json.load(open(os.path.join(sdir, "scene_gt_info.json")))[str(args.im)][args.inst]
        image_path = os.path.join(sdir, "rgb", f"{args.im:06d}.png")
        box = [float(b) for b in info["bbox_visib"]]
        obj_id = int(gt["obj_id"])
        source = {"dataset": args.dataset, "split": args.split, "scene_id": args.scene, "im_id": args.im,
                  "inst": args.inst, "visib_fract": info["visib_fract"]}
    else:
        image_path, box, obj_id = args.image, list(args.box), args.obj_id
    img = np.asarray(Image.open(image_path).convert("RGB"))
    source["image"] = image_path
    source["box_in_image"] = box
    os.makedirs(args.out, exist_ok=True)
    cx, cy, w, h = geo.box_center_size(box)
    ox, oy, side = geo.crop_square(cx, cy, w, h)
    if args.cut:
        x0 = max(0, int(np.floor(ox)) - args.cut_margin)
        y0 = max(0, int(np.floor(oy)) - args.cut_margin)
        x1 = min(img.shape[1], int(np.ceil(ox + side)) + args.cut_margin)
        y1 = min(img.shape[0], int(np.ceil(oy + side)) + args.cut_margin)
        img = np.ascontiguousarray(img[y0:y1, x0:x1])
        Image.fromarray(img).save(os.path.join(args.out, "source.png"))
        box = [box[0] - x0, box[1] - y0, box[2], box[3]]
        source["cut_offset_xy"] = [x0, y0]
        cx, cy, w, h = geo.box_center_size(box)
        ox, oy, side = geo.crop_square(cx, cy, w, h)
    crop = geo.resample_crop(img, ox, oy, side, N)
    x = normalise(crop, card["input"]["mean"], card["input"]["std"])
    so = ort.SessionOptions()
    so.intra_op_num_threads = args.threads
    sess = ort.InferenceSession(args.model, so, providers=["CPUExecutionProvider"])
    hm = sess.run([card["output"]["name"]], {card["input"]["name"]: x})[0].astype(np.float32)
    np.save(os.path.join(args.out, "crop_input.npy"), x)
    np.save(os.path.join(args.out, "heatmaps_ref.npy"), hm)
    np.save(os.path.join(args.out, "crop_rgb.npy"), crop.astype(np.float32))
    meta = {"source": source, "image_for_box": "source.png" if args.cut else image_path,
            "image_size_wh": [int(img.shape[1]), int(img.shape[0])],
            "box": box, "box_centre": [cx, cy], "side": side, "origin": [ox, oy], "input_scale": side / N,
            "input_shape": list(x.shape), "heatmaps_shape": list(hm.shape),
            "model_sha256": hashlib.sha256(open(args.model, "rb").read()).hexdigest(),
            "onnxruntime": ort.__version__, "threads": args.threads}
    if obj_id is not None:
        o = next(o for o in card["objects"] if int(o["id"]) == obj_id)
        c0, cn = o["channel_start"], o["channel_count"]
        decoding = card["output"].get("decoding")
        pos, peak = geo.decode_by_rule(hm[0, c0:c0 + cn], decoding)
        # Both heatmap rules as well, whichever the card names, so that the Rust side's parity
        # test covers each on this real crop.
        sigma = float((decoding or {}).get("sigma_cells", args.modulated_sigma))
        pos_lp, _ = geo.decode_heatmaps(hm[0, c0:c0 + cn])
        pos_mod, _ = geo.decode_heatmaps_modulated(hm[0, c0:c0 + cn], sigma)
        u = geo.grid_to_image(pos[:, 0], ox, side, M)
        v = geo.grid_to_image(pos[:, 1], oy, side, M)
        meta.update({"obj_id": obj_id, "name": o["name"], "channel_start": c0, "channel_count": cn,
                     "keypoints_uvs": [[float(a), float(b), float(c)] for a, b, c in zip(u, v, peak)],
                     "keypoints_heatmap_xy": pos_lp.tolist(), "decoding": decoding or {"rule": "log_parabola"},
                     "modulated_sigma_cells": sigma, "keypoints_heatmap_xy_modulated": pos_mod.tolist()})
    json.dump(meta, open(os.path.join(args.out, "meta.json"), "w"), indent=1)
    print(json.dumps({k: meta[k] for k in ("box", "origin", "side", "input_shape", "heatmaps_shape")}))


if __name__ == "__main__":
    main()
