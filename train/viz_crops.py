"""Contact sheet of augmented training crops with the target keypoints (green: visible-ish in
crop) for a visual check: python train/viz_crops.py --data DIR --split S --out PNG"""
import argparse, os, sys
import numpy as np
from PIL import Image, ImageDraw
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import data as D, geometry as geo

ap = argparse.ArgumentParser(); ap.add_argument("--data"); ap.add_argument("--split", default="train")
ap.add_argument("--out", default="/tmp/crops.png"); ap.add_argument("--n", type=int, default=24)
ap.add_argument("--augment", type=int, default=1)
a = ap.parse_args()
objs, C, _ = D.load_objects(a.data)
insts, _ = D.index_split(a.data, a.split, {o.id for o in objs})
mk = D.CropMaker(objs, C)
rng = np.random.default_rng(5)
tiles = []
for k in rng.choice(len(insts), a.n, replace=False):
    inst = insts[k]
    donor = mk.cache.get(insts[int(rng.integers(len(insts)))].rgb_path)
    x, tgt, c0, (ox, oy, side), uv = mk.make(inst, rng, bool(a.augment), donor)
    img = (x.transpose(1, 2, 0) * np.array(D.STD) + np.array(D.MEAN)) * 255
    im = Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).resize((256, 256), Image.NEAREST)
    d = ImageDraw.Draw(im)
    for u, v in uv:  # keypoint in crop pixels: (u - o)/s - 0.5, drawn at x2
        cu = ((u - ox) / (side / 128) - 0.5) * 2 + 0.5
        cv = ((v - oy) / (side / 128) - 0.5) * 2 + 0.5
        d.ellipse([cu - 3, cv - 3, cu + 3, cv + 3], outline=(0, 255, 0))
    d.text((4, 4), f"obj {inst.obj_id} vis {inst.visib_fract:.2f}", fill=(255, 255, 0))
    tiles.append(im)
cols = 6
sheet = Image.new("RGB", (256 * cols, 256 * ((len(tiles) + cols - 1) // cols)))
for i, t in enumerate(tiles):
    sheet.paste(t, ((i % cols) * 256, (i // cols) * 256))
sheet.save(a.out); print(a.out)
