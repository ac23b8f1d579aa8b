"""Measure data and step time (wall and CPU) for the training loop: python train/bench.py --data DIR"""
import argparse, os, sys, time
import numpy as np, torch
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import data as D
from model import HourglassNet
from train import masked_mse

ap = argparse.ArgumentParser()
ap.add_argument("--data", default="/tmp/devdata"); ap.add_argument("--batch", type=int, default=32)
ap.add_argument("--steps", type=int, default=5); ap.add_argument("--threads", type=int, default=2)
ap.add_argument("--no-bf16", action="store_true"); ap.add_argument("--channels", type=int, default=128); ap.add_argument("--stem", default="light")
a = ap.parse_args()
torch.set_num_threads(a.threads)
objs, C, _ = D.load_objects(a.data)
insts, _ = D.index_split(a.data, "train", {o.id for o in objs})
mk = D.CropMaker(objs, C)
net = HourglassNet(C, ch=a.channels, stem=a.stem).to(memory_format=torch.channels_last)
opt = torch.optim.AdamW(net.parameters(), 1e-3)
rng = np.random.default_rng(0)
for s in range(a.steps + 1):
    t0, c0 = time.time(), time.process_time()
    b = [insts[i] for i in rng.integers(len(insts), size=a.batch)]
    x, y, m = mk.batch(b, rng)
    t1, c1 = time.time(), time.process_time()
    x = torch.from_numpy(x).contiguous(memory_format=torch.channels_last)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=not a.no_bf16):
        outs = net(x, all_stacks=True)
    loss = sum(masked_mse(o.float(), y, m) for o in outs)
    opt.zero_grad(); loss.backward(); opt.step()
    t2, c2 = time.time(), time.process_time()
    print(f"step {s}: data {t1-t0:.2f}s wall {c1-c0:.2f}s cpu | net {t2-t1:.2f}s wall {c2-c1:.2f}s cpu | "
          f"{a.batch/(t2-t0):.1f} img/s wall, {a.batch/(c2-c0)*a.threads:.1f} img/s if 2 cores were ours", flush=True)
