"""BOP-format reading, detector-like crops, augmentation and heatmap targets."""

from __future__ import annotations

import json
import os
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import yaml
from PIL import Image

import geometry as geo

# Input normalisation (RGB order, applied to value / 255 after resampling).
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


@dataclass
class ObjectSpec:
    id: int
    name: str
    keypoints_mm: np.ndarray  # K x 3
    channel_start: int
    diameter: float
    # The object's discrete symmetries other than the identity (BOP `symmetries_discrete`), each
    # (R 3 x 3, t 3 mm) in the model frame: pose (R_gt, t_gt) looks the same as
    # (R_gt R_s, R_gt t_s + t_gt).
    symmetries: tuple = ()

    @property
    def channel_count(self):
        return len(self.keypoints_mm)


def models_info(data_root, fallback_dir="/work/main/models"):
    """BOP models_info.json of DATA/models (else the one in fallback_dir, the repository's)."""
    path = os.path.join(data_root, "models", "models_info.json")
    if not os.path.exists(path):
        path = os.path.join(fallback_dir, "models_info.json")
    return json.load(open(path))


def discrete_symmetries(entry):
    """The non-identity `symmetries_discrete` of a models_info entry (4 x 4 row-major, mm) as
    (R, t) pairs."""
    out = []
    for m in entry.get("symmetries_discrete", []):
        m = np.asarray(m, dtype=np.float64).reshape(4, 4)
        if not np.allclose(m, np.eye(4)):
            out.append((m[:3, :3], m[:3, 3]))
    return tuple(out)


def load_objects(data_root, fallback="/work/main/models/objects.yaml"):
    """Objects and keypoints, in channel order (sorted by object id, model-card keypoint order).

    Reads DATA/models/keypoints.yaml (written by `metapose synth`), else the repository's
    models/objects.yaml. Returns (objects, total_channels, source_path)."""
    cands = [os.path.join(data_root, "models", "keypoints.yaml"), fallback]
    src = next(p for p in cands if os.path.exists(p))
    card = yaml.safe_load(open(src))
    info = models_info(data_root, os.path.dirname(fallback))
    objs, start = [], 0
    for o in sorted(card["objects"], key=lambda o: int(o["id"])):
        kp = np.asarray(o["keypoints_mm"], dtype=np.float64).reshape(-1, 3)
        entry = info[str(o["id"])]
        objs.append(ObjectSpec(int(o["id"]), str(o.get("name", o["id"])), kp, start,
                               float(entry["diameter"]), discrete_symmetries(entry)))
        start += len(kp)
    return objs, start, src


@dataclass
class Instance:
    scene_dir: str
    scene_id: int
    im_id: int
    inst: int
    obj_id: int
    R: np.ndarray
    t: np.ndarray
    K: np.ndarray
    bbox_visib: tuple
    visib_fract: float

    @property
    def rgb_path(self):
        return os.path.join(self.scene_dir, "rgb", f"{self.im_id:06d}.png")

    @property
    def image_key(self):
        return (self.scene_id, self.im_id)


def index_split(root, split, obj_ids, min_visib=0.05, min_box_px=4):
    """All GT instances of DATA/<split>/ a detector would fire on (visib_fract >= min_visib)."""
    base = os.path.join(root, split)
    out, skipped = [], {"low_visib": 0, "tiny_box": 0, "unknown_obj": 0, "no_rgb": 0}
    for sc in sorted(os.listdir(base)):
        sdir = os.path.join(base, sc)
        if not (sc.isdigit() and os.path.exists(os.path.join(sdir, "scene_gt.json"))):
            continue
        gt = json.load(open(os.path.join(sdir, "scene_gt.json")))
        info = json.load(open(os.path.join(sdir, "scene_gt_info.json")))
        cam = json.load(open(os.path.join(sdir, "scene_camera.json")))
        for im in sorted(gt, key=int):
            if not os.path.exists(os.path.join(sdir, "rgb", f"{int(im):06d}.png")):
                skipped["no_rgb"] += len(gt[im])
                continue
            K = np.asarray(cam[im]["cam_K"], dtype=np.float64).reshape(3, 3)
            for k, (g, gi) in enumerate(zip(gt[im], info[im])):
                if int(g["obj_id"]) not in obj_ids:
                    skipped["unknown_obj"] += 1
                    continue
                if gi["visib_fract"] < min_visib:
                    skipped["low_visib"] += 1
                    continue
                bb = gi["bbox_visib"]
                if min(bb[2], bb[3]) < min_box_px:
                    skipped["tiny_box"] += 1
                    continue
                out.append(Instance(sdir, int(sc), int(im), k, int(g["obj_id"]),
                                    np.asarray(g["cam_R_m2c"], dtype=np.float64).reshape(3, 3),
                                    np.asarray(g["cam_t_m2c"], dtype=np.float64).reshape(3),
                                    K, tuple(float(b) for b in bb), float(gi["visib_fract"])))
    return out, skipped


def split_train_val(instances, val_frac, seed, val_scenes=None):
    """Hold out whole scenes (>= 5 scenes) or else whole images, chosen with the seed; or
    exactly the scenes `val_scenes` (ids), so that runs on a grown split validate on the same
    scenes as runs on its first part."""
    scenes = sorted({i.scene_id for i in instances})
    rng = np.random.default_rng([seed, 7])
    if val_scenes:
        val_keys = set(int(v) for v in val_scenes)
        is_val = [i.scene_id in val_keys for i in instances]
        how = f"scenes {sorted(val_keys)} (given)"
    elif len(scenes) >= 5:
        n_val = max(1, int(round(val_frac * len(scenes))))
        val_keys = set(rng.choice(scenes, size=n_val, replace=False).tolist())
        is_val = [i.scene_id in val_keys for i in instances]
        how = f"scenes {sorted(val_keys)}"
    else:
        ims = sorted({i.image_key for i in instances})
        n_val = max(1, int(round(val_frac * len(ims))))
        sel = rng.choice(len(ims), size=n_val, replace=False)
        val_keys = {ims[j] for j in sel}
        is_val = [i.image_key in val_keys for i in instances]
        how = f"{n_val} images"
    tr = [i for i, v in zip(instances, is_val) if not v]
    va = [i for i, v in zip(instances, is_val) if v]
    return tr, va, how


class ImageCache:
    def __init__(self, capacity=256):
        self.capacity = capacity
        self.d = OrderedDict()

    def get(self, path):
        if path in self.d:
            self.d.move_to_end(path)
            return self.d[path]
        img = np.asarray(Image.open(path).convert("RGB"))
        self.d[path] = img
        if len(self.d) > self.capacity:
            self.d.popitem(last=False)
        return img


def epoch_order(instances, seed, epoch, chunk_images=48):
    """Instance order of one epoch: images shuffled, taken in chunks of `chunk_images`, the
    instances of a chunk shuffled together (each image is decoded about once per epoch while
    a batch still mixes many images). Deterministic in (seed, epoch)."""
    rng = np.random.default_rng([seed, epoch, 3])
    by_img = OrderedDict()
    for n, i in enumerate(instances):
        by_img.setdefault(i.image_key, []).append(n)
    keys = list(by_img)
    perm = rng.permutation(len(keys))
    order = []
    for c in range(0, len(perm), chunk_images):
        chunk = [n for p in perm[c:c + chunk_images] for n in by_img[keys[p]]]
        order.extend(rng.permutation(chunk).tolist())
    return order


def jitter_box(box, rng, shift=0.07, scale=0.08, bad_prob=0.1):
    """Detector-like noise on a BOP box [x, y, w, h]: centre shift ~ N(0, shift * size) per
    axis, size x exp(N(0, scale)) clipped to +-15 % (per axis a further +-5 %); with
    probability bad_prob a worse detection (shift 0.2, scale +-35 %)."""
    cx, cy, w, h = geo.box_center_size(box)
    size = max(w, h)
    if rng.random() < bad_prob:
        sh, sc, lim = 0.2, 0.2, 0.35
    else:
        sh, sc, lim = shift, scale, 0.15
    cx += rng.normal(0, sh * size)
    cy += rng.normal(0, sh * size)
    f = float(np.exp(np.clip(rng.normal(0, sc), np.log(1 - lim), np.log(1 + lim))))
    fw, fh = f * rng.uniform(0.95, 1.05), f * rng.uniform(0.95, 1.05)
    return cx, cy, max(w * fw, 2.0), max(h * fh, 2.0)


def _ellipse_mask(n, cx, cy, rx, ry, ang):
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    ca, sa = np.cos(ang), np.sin(ang)
    x, y = xx - cx, yy - cy
    a = (x * ca + y * sa) / rx
    b = (-x * sa + y * ca) / ry
    return (a * a + b * b) <= 1.0


def _rect_mask(n, cx, cy, rx, ry, ang):
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    ca, sa = np.cos(ang), np.sin(ang)
    x, y = xx - cx, yy - cy
    a = np.abs(x * ca + y * sa)
    b = np.abs(-x * sa + y * ca)
    return (a <= rx) & (b <= ry)


def _texture(n, rng, donor):
    kind = rng.integers(0, 3)
    if kind == 0 and donor is not None:  # a region of another dataset image (real clutter)
        h, w = donor.shape[:2]
        side = rng.uniform(0.5, 2.0) * n
        ox, oy = rng.uniform(-0.2 * side, w - 0.8 * side), rng.uniform(-0.2 * side, h - 0.8 * side)
        return geo.resample_crop(donor, ox, oy, side, n)
    base = rng.uniform(0, 255, size=3).astype(np.float32)
    if kind == 1:  # stripes / gradient
        yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
        ang = rng.uniform(0, np.pi)
        per = rng.uniform(4, 40)
        s = np.sin((xx * np.cos(ang) + yy * np.sin(ang)) * 2 * np.pi / per)
        other = rng.uniform(0, 255, size=3).astype(np.float32)
        a = (0.5 + 0.5 * s)[..., None]
        tex = base * a + other * (1 - a)
    else:  # blotchy noise
        m = int(rng.integers(2, 9))
        low = rng.normal(0, 40, size=(m, m, 3)).astype(np.float32)
        tex = base + np.kron(low, np.ones((n // m + 1, n // m + 1, 1), np.float32))[:n, :n]
    tex = tex + rng.normal(0, rng.uniform(0, 15), size=tex.shape).astype(np.float32)
    return np.clip(tex, 0, 255)


def add_occluders(crop, rng, donor=None, prob=0.5):
    """Paste 1-2 textured rectangles/ellipses over part of the crop (in place)."""
    n = crop.shape[0]
    if rng.random() >= prob:
        return
    for _ in range(int(rng.integers(1, 3))):
        rx, ry = rng.uniform(0.1, 0.35, size=2) * n
        # centre so that the patch covers some of the object, often from a side
        cx, cy = rng.uniform(0.1, 0.9, size=2) * n
        ang = rng.uniform(0, np.pi)
        mk = (_ellipse_mask if rng.random() < 0.5 else _rect_mask)(n, cx, cy, rx, ry, ang)
        tex = _texture(n, rng, donor)
        crop[mk] = tex[mk]


def photometric(crop, rng):
    """Colour jitter and sensor noise on an n x n x 3 float crop in 0..255 (returns new array)."""
    x = crop
    # brightness, contrast, saturation, per-channel gain
    x = x * rng.uniform(0.6, 1.4)
    mean = x.mean()
    x = (x - mean) * rng.uniform(0.7, 1.3) + mean
    gray = x.mean(axis=2, keepdims=True)
    x = (x - gray) * rng.uniform(0.6, 1.4) + gray
    x = x * rng.uniform(0.9, 1.1, size=(1, 1, 3)).astype(np.float32)
    if rng.random() < 0.3:  # gamma
        x = 255.0 * (np.clip(x, 0, 255) / 255.0) ** rng.uniform(0.7, 1.4)
    if rng.random() < 0.5:
        x = x + rng.normal(0, rng.uniform(1, 8), size=x.shape).astype(np.float32)
    return np.clip(x, 0, 255).astype(np.float32)


def gaussian_blur(crop, sigma):
    """Separable Gaussian blur (reflect border) of an n x n x 3 crop."""
    r = max(1, int(np.ceil(3 * sigma)))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2).astype(np.float32)
    k /= k.sum()
    p = np.pad(crop, ((r, r), (r, r), (0, 0)), mode="reflect")
    tmp = sum(k[i] * p[:, i:i + crop.shape[1]] for i in range(2 * r + 1))
    return sum(k[i] * tmp[i:i + crop.shape[0]] for i in range(2 * r + 1)).astype(np.float32)


def normalise(crop):
    """n x n x 3 float (0..255, RGB) -> 3 x n x n normalised float32 (what the network eats)."""
    x = crop / 255.0
    x = (x - np.asarray(MEAN, np.float32)) / np.asarray(STD, np.float32)
    return np.ascontiguousarray(x.transpose(2, 0, 1), dtype=np.float32)


class CropMaker:
    def __init__(self, objects, total_channels, input_size=128, heatmap_size=32, sigma=1.25,
                 cache_images=256):
        self.objects = {o.id: o for o in objects}
        self.C = total_channels
        self.N = input_size
        self.M = heatmap_size
        self.sigma = sigma
        self.cache = ImageCache(cache_images)

    def keypoints_uv(self, inst):
        o = self.objects[inst.obj_id]
        uv, z = geo.project(o.keypoints_mm, inst.R, inst.t, inst.K)
        return uv, z

    def twin_uvs(self, inst):
        """The keypoints' image positions (K x 2, px) under the ground-truth pose and under each
        of its symmetric twins (the object's discrete symmetries): the ground truth first."""
        o = self.objects[inst.obj_id]
        uvs = [self.keypoints_uv(inst)[0]]
        for rs, ts in o.symmetries:
            uvs.append(geo.project(o.keypoints_mm, inst.R @ rs, inst.R @ ts + inst.t, inst.K)[0])
        return uvs

    def crop_box(self, inst, rng=None):
        if rng is None:
            cx, cy, w, h = geo.box_center_size(inst.bbox_visib)
        else:
            cx, cy, w, h = jitter_box(inst.bbox_visib, rng)
        return geo.crop_square(cx, cy, w, h)

    def make(self, inst, rng=None, augment=False, donor=None):
        """One sample: (input 3xNxN, target KxMxM, channel_start, crop (ox, oy, S), kp uv)."""
        x, tgts, c0, crop, uvs, _ = self.make_twins(inst, rng, augment, donor, twins=False)
        return x, tgts[0], c0, crop, uvs[0]

    def make_twins(self, inst, rng=None, augment=False, donor=None, twins=True):
        """As `make`, with the targets (T x K x M x M), keypoints (T x K x 2, px) and their
        continuous heatmap positions (T x K x 2, cells) of the ground truth and, with `twins`, of
        its symmetric twins (`twin_uvs`; T = 1 for an object without symmetries)."""
        img = self.cache.get(inst.rgb_path)
        ox, oy, side = self.crop_box(inst, rng if augment else None)
        crop = geo.resample_crop(img, ox, oy, side, self.N)
        if augment:
            add_occluders(crop, rng, donor)
            crop = photometric(crop, rng)
            if rng.random() < 0.3:
                crop = gaussian_blur(crop, rng.uniform(0.5, 1.5))
        uvs = np.stack(self.twin_uvs(inst) if twins else [self.keypoints_uv(inst)[0]])
        hxy = np.stack([geo.image_to_grid(uvs[..., 0], ox, side, self.M),
                        geo.image_to_grid(uvs[..., 1], oy, side, self.M)], -1)
        tgts = np.stack([geo.gaussian_targets(h, self.M, self.sigma) for h in hxy])
        o = self.objects[inst.obj_id]
        return normalise(crop), tgts, o.channel_start, (ox, oy, side), uvs, hxy

    def batch_compact(self, insts, rng, augment=True, twins=False):
        """Inputs B x 3 x N x N, per-sample targets B x Kmax x M x M, their channels B x Kmax
        (-1 = padding; expand with `expand_targets`) and the keypoints' continuous heatmap
        positions B x Kmax x 2 (hx, hy; the offset head's targets). With `twins`, targets and
        positions carry a twin axis after the batch (B x T x Kmax x M x M, B x T x Kmax x 2): the
        ground truth, then its symmetric twins (`make_twins`), an object with fewer symmetries
        than T - 1 repeating its ground truth; the same crops and augmentation either way."""
        B = len(insts)
        kmax = max(o.channel_count for o in self.objects.values())
        T = 1 + max(len(o.symmetries) for o in self.objects.values()) if twins else 1
        x = np.empty((B, 3, self.N, self.N), np.float32)
        g = np.zeros((B, T, kmax, self.M, self.M), np.float32)
        chan = np.full((B, kmax), -1, np.int64)
        pos = np.zeros((B, T, kmax, 2), np.float32)
        for b, inst in enumerate(insts):
            # occluder texture source: the image of a random instance of the same batch
            # (deterministic in the batch RNG, so a resumed run draws the same crops)
            donor = self.cache.get(insts[int(rng.integers(B))].rgb_path) if augment else None
            xi, ti, c0, _, _, hxy = self.make_twins(inst, rng, augment, donor, twins)
            x[b] = xi
            k = ti.shape[1]
            chan[b, :k] = np.arange(c0, c0 + k)
            for t in range(T):
                j = t if t < len(ti) else 0
                g[b, t, :k] = ti[j]
                pos[b, t, :k] = hxy[j]
        if not twins:
            g, pos = g[:, 0], pos[:, 0]
        return x, g, chan, pos

    def batch(self, insts, rng, augment=True):
        x, g, chan, _ = self.batch_compact(insts, rng, augment)
        y, mask = expand_targets(g, chan, self.C)
        return x, y, mask


def expand_targets(g, chan, C):
    """(B x Kmax x M x M, B x Kmax channels) -> full targets B x C x M x M and mask B x C."""
    import torch
    g, chan = torch.as_tensor(g), torch.as_tensor(chan)
    B, kmax, M, _ = g.shape
    idx = torch.where(chan < 0, torch.full_like(chan, C), chan)
    y = torch.zeros(B, C + 1, M, M, dtype=g.dtype)
    mask = torch.zeros(B, C + 1, dtype=g.dtype)
    rows = torch.arange(B)[:, None].expand(B, kmax)
    y[rows, idx] = g
    mask[rows, idx] = 1.0
    return y[:, :C], mask[:, :C]


def keypoint_visibility(inst, uv, z, diameter):
    """Per keypoint: visible = inside the image, on the instance's mask_visib, and (when a depth
    image exists) not behind the rendered surface by more than 5 % of the diameter
    (self-occlusion)."""
    m_path = os.path.join(inst.scene_dir, "mask_visib", f"{inst.im_id:06d}_{inst.inst:06d}.png")
    mask = np.asarray(Image.open(m_path)) > 0
    h, w = mask.shape[:2]
    ui = np.round(uv[:, 0]).astype(int)
    vi = np.round(uv[:, 1]).astype(int)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    vis = np.zeros(len(uv), bool)
    vis[inside] = mask[vi[inside], ui[inside]]
    d_path = os.path.join(inst.scene_dir, "depth", f"{inst.im_id:06d}.png")
    if os.path.exists(d_path):
        depth = np.asarray(Image.open(d_path)).astype(np.float64)
        scale = 0.1
        cam = os.path.join(inst.scene_dir, "scene_camera.json")
        try:
            scale = float(json.load(open(cam))[str(inst.im_id)].get("depth_scale", 0.1))
        except Exception:
            pass
        d = np.zeros(len(uv))
        d[inside] = depth[vi[inside], ui[inside]] * scale
        vis &= ~((d > 0) & (z > d + 0.05 * diameter))
    return vis
