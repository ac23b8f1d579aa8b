"""A tiny BOP-format dataset rendered in numpy, only for developing and smoke-testing the
training loop before `metapose synth` output exists. Not training data: flat vertex-colour
shading, random-noise backgrounds, no bop_toolkit-exact GT (visib_fract ignores truncation).

  python train/devdata.py --models /work/main/models --out /tmp/devdata --images 24
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import struct

import numpy as np
import yaml
from PIL import Image

LMO_K = [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0]
W, H = 640, 480


def read_ply(path):
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode().splitlines()
    nv = nf = 0
    props = []
    for line in header:
        p = line.split()
        if p[:2] == ["element", "vertex"]:
            nv = int(p[2])
        elif p[:2] == ["element", "face"]:
            nf = int(p[2])
        elif p[0] == "property" and p[1] != "list" and nf == 0:
            props.append((p[2], p[1]))
    fmt = {"float": "f4", "uchar": "u1", "double": "f8", "int": "i4"}
    dt = np.dtype([(n, fmt[t]) for n, t in props]).newbyteorder("<")
    verts = np.frombuffer(data, dtype=dt, count=nv, offset=end)
    off = end + nv * dt.itemsize
    faces = np.frombuffer(data, dtype=np.dtype([("n", "u1"), ("i", "<i4", (3,))]), count=nf, offset=off)
    xyz = np.stack([verts["x"], verts["y"], verts["z"]], 1).astype(np.float64)
    rgb = np.stack([verts["red"], verts["green"], verts["blue"]], 1).astype(np.float32)
    nrm = np.stack([verts["nx"], verts["ny"], verts["nz"]], 1).astype(np.float64)
    return xyz, nrm, rgb, faces["i"].astype(np.int64)


def rot_random(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    a, b, c, d = q
    return np.array([
        [a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
        [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
        [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d],
    ])


def rasterize(zbuf, idbuf, colbuf, uv, z, col, faces, obj_index):
    """Per-triangle z-buffer rasterisation at pixel centres (integer coordinates)."""
    for f in faces:
        p = uv[f]
        zz = z[f]
        if np.any(zz <= 1):
            continue
        x0, y0 = np.floor(p.min(0)).astype(int)
        x1, y1 = np.ceil(p.max(0)).astype(int)
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, W - 1), min(y1, H - 1)
        if x1 < x0 or y1 < y0:
            continue
        xs, ys = np.meshgrid(np.arange(x0, x1 + 1), np.arange(y0, y1 + 1))
        (ax, ay), (bx, by), (cx, cy) = p
        den = (by - cy) * (ax - cx) + (cx - bx) * (ay - cy)
        if abs(den) < 1e-9:
            continue
        l0 = ((by - cy) * (xs - cx) + (cx - bx) * (ys - cy)) / den
        l1 = ((cy - ay) * (xs - cx) + (ax - cx) * (ys - cy)) / den
        l2 = 1 - l0 - l1
        inside = (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
        if not inside.any():
            continue
        depth = l0 * zz[0] + l1 * zz[1] + l2 * zz[2]
        sub = zbuf[y0:y1 + 1, x0:x1 + 1]
        win = inside & (depth < sub)
        if not win.any():
            continue
        sub[win] = depth[win]
        idbuf[y0:y1 + 1, x0:x1 + 1][win] = obj_index
        c = col[f[0]] * l0[..., None] + col[f[1]] * l1[..., None] + col[f[2]] * l2[..., None]
        colbuf[y0:y1 + 1, x0:x1 + 1][win] = c[win]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", default="/work/main/models")
    ap.add_argument("--out", default="/tmp/devdata")
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--images", type=int, default=8, help="images per scene")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    card = yaml.safe_load(open(os.path.join(args.models, "objects.yaml")))
    info = json.load(open(os.path.join(args.models, "models_info.json")))
    os.makedirs(os.path.join(args.out, "models"), exist_ok=True)
    objs = {}
    for o in card["objects"]:
        oid = o["id"]
        fn = f"obj_{oid:06d}.ply"
        shutil.copy(os.path.join(args.models, fn), os.path.join(args.out, "models", fn))
        objs[oid] = read_ply(os.path.join(args.models, fn))
    shutil.copy(os.path.join(args.models, "models_info.json"), os.path.join(args.out, "models"))
    with open(os.path.join(args.out, "models", "keypoints.yaml"), "w") as f:
        yaml.safe_dump({"objects": [{"id": o["id"], "name": o["name"], "keypoints_mm": o["keypoints_mm"]}
                                    for o in card["objects"]]}, f, sort_keys=False)
    K = np.array(LMO_K).reshape(3, 3)
    light = np.array([0.3, -0.5, -0.8])
    light /= np.linalg.norm(light)
    for sc in range(args.scenes):
        sdir = os.path.join(args.out, "train", f"{sc:06d}")
        for sub in ("rgb", "mask_visib", "depth"):
            os.makedirs(os.path.join(sdir, sub), exist_ok=True)
        gt, gti, cam = {}, {}, {}
        for im in range(args.images):
            ids = rng.choice(sorted(objs), size=rng.integers(3, 7), replace=False)
            bg = rng.uniform(30, 220, size=(H // 16 + 1, W // 16 + 1, 3))
            bg = np.kron(bg, np.ones((16, 16, 1)))[:H, :W]
            bg = bg + rng.normal(0, 12, size=bg.shape)
            zbuf = np.full((H, W), np.inf)
            idbuf = np.full((H, W), -1, dtype=np.int64)
            colbuf = bg.astype(np.float64)
            poses = []
            full_counts = []
            for k, oid in enumerate(ids):
                xyz, nrm, rgb, faces = objs[oid]
                R = rot_random(rng)
                zc = rng.uniform(450, 1000)
                uv_c = np.array([rng.uniform(80, W - 80), rng.uniform(60, H - 60)])
                t = np.linalg.solve(K, np.array([uv_c[0], uv_c[1], 1.0])) * zc
                pc = xyz @ R.T + t
                uv = (pc @ K.T)[:, :2] / pc[:, 2:3]
                shade = np.clip(-(nrm @ R.T) @ light, 0.15, 1.0)[:, None] * rng.uniform(0.7, 1.2)
                col = np.clip(rgb * shade, 0, 255)
                # alone, for px_count_all
                za = np.full((H, W), np.inf)
                ia = np.full((H, W), -1, dtype=np.int64)
                ca = np.zeros((H, W, 3))
                rasterize(za, ia, ca, uv, pc[:, 2], col, faces, k)
                full_counts.append(int((ia == k).sum()))
                rasterize(zbuf, idbuf, colbuf, uv, pc[:, 2], col, faces, k)
                poses.append((int(oid), R, t))
            img = np.clip(colbuf, 0, 255).astype(np.uint8)
            Image.fromarray(img).save(os.path.join(sdir, "rgb", f"{im:06d}.png"))
            depth = np.where(np.isfinite(zbuf), zbuf * 10.0, 0).astype(np.uint16)
            Image.fromarray(depth).save(os.path.join(sdir, "depth", f"{im:06d}.png"))
            gt[str(im)], gti[str(im)] = [], []
            cam[str(im)] = {"cam_K": LMO_K, "depth_scale": 0.1}
            for k, (oid, R, t) in enumerate(poses):
                m = idbuf == k
                ys, xs = np.nonzero(m)
                bb = [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())] if len(xs) else [-1, -1, -1, -1]
                Image.fromarray((m * 255).astype(np.uint8)).save(
                    os.path.join(sdir, "mask_visib", f"{im:06d}_{k:06d}.png"))
                gt[str(im)].append({"cam_R_m2c": R.reshape(-1).tolist(), "cam_t_m2c": t.tolist(), "obj_id": oid})
                gti[str(im)].append({"bbox_obj": bb, "bbox_visib": bb, "px_count_all": full_counts[k],
                                     "px_count_visib": int(m.sum()),
                                     "visib_fract": float(m.sum() / max(full_counts[k], 1))})
            print(f"scene {sc} image {im}: {len(poses)} objects", flush=True)
        json.dump(gt, open(os.path.join(sdir, "scene_gt.json"), "w"))
        json.dump(gti, open(os.path.join(sdir, "scene_gt_info.json"), "w"))
        json.dump(cam, open(os.path.join(sdir, "scene_camera.json"), "w"))


if __name__ == "__main__":
    main()
