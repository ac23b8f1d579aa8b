"""Train the keypoint heatmap network on a BOP-format split (CPU), checkpointed and resumable.

  python train/train.py --data /tmp/testbed --out train/runs/NAME [--epochs E] [--resume]

Every batch draws its augmentation from an RNG seeded by (seed, epoch, step) and every epoch's
order from (seed, epoch), so `--resume` continues exactly: model, optimiser, scheduler and
position (epoch, step) come from OUT/last.pt. Checkpoints every --ckpt-minutes and at each epoch
end (and on SIGTERM/SIGINT). After the last epoch it exports the best checkpoint (val PCK@5)
with export.py unless --no-export.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import data as D  # noqa: E402
import geometry as geo  # noqa: E402
from model import build_network, has_offsets, n_params  # noqa: E402


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="/tmp/testbed")
    ap.add_argument("--split", default="train")
    ap.add_argument("--out", required=True)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--init", default="", help="start from this checkpoint's weights (fresh optimiser and schedule)")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--samples-per-epoch", type=int, default=0, help="0 = every training instance")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--weight-decay", type=float, default=1e-4)
    ap.add_argument("--warmup-steps", type=int, default=200)
    ap.add_argument("--schedule", default="cosine", choices=["cosine", "wsd"],
                    help="cosine after warm-up, or warmup-stable-decay (constant, then anneal)")
    ap.add_argument("--anneal-frac", type=float, default=0.2, help="wsd: share of the steps that anneal")
    ap.add_argument("--input-size", type=int, default=128)
    ap.add_argument("--heatmap-size", type=int, default=32)
    ap.add_argument("--sigma", type=float, default=1.25, help="target Gaussian, heatmap cells")
    ap.add_argument("--channels", type=int, default=128)
    ap.add_argument("--stacks", type=int, default=2)
    ap.add_argument("--fg-weight", type=float, default=10.0,
                    help="extra loss weight of target pixels > 0.1 (0 = plain MSE)")
    ap.add_argument("--min-visib", type=float, default=0.05)
    ap.add_argument("--val-frac", type=float, default=0.1)
    ap.add_argument("--val-scenes", default="",
                    help="comma-separated scene ids to hold out for validation (default: --val-frac of the scenes, by the seed)")
    ap.add_argument("--val-max", type=int, default=800, help="val instances used per epoch")
    ap.add_argument("--threads", default="auto",
                    help="torch threads: 1, 2 or auto (every 250 steps time 4 steps with 1 and 4 with 2 "
                         "threads and keep the faster: with other jobs on the 2 cores, 1 thread is faster)")
    ap.add_argument("--workers", type=int, default=1, help="data loader processes (0 = in the main process)")
    ap.add_argument("--stem", default="light", choices=["light", "full"])
    ap.add_argument("--no-bf16", action="store_true", help="same as --precision fp32")
    ap.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16"],
                    help="auto: time 6 steps of each at the start; bf16 only if clearly faster (< 0.9x fp32) "
                         "(bf16 autocast is ~11x slower than fp32 on CPUs without AVX-512-bf16/AMX)")
    ap.add_argument("--arch", default="hourglass", choices=["hourglass", "lite0-fpn"])
    ap.add_argument("--backbone-lr", type=float, default=0.0,
                    help="learning rate of a pretrained backbone (0 = --lr)")
    ap.add_argument("--no-pretrained", action="store_true", help="lite0-fpn from random weights")
    ap.add_argument("--symmetric-targets", action="store_true",
                    help="supervise an object with discrete symmetries (BOP symmetries_discrete) by the "
                         "symmetric twin of its ground truth nearest the network's prediction (min-of-twins loss)")
    ap.add_argument("--offset-head", action="store_true",
                    help="lite0-fpn: add a per-keypoint (dx, dy) offset head, L1 within --offset-radius cells")
    ap.add_argument("--offset-weight", type=float, default=0.01, help="weight of the offset L1 loss")
    ap.add_argument("--offset-radius", type=float, default=2.0, help="supervised cells around a keypoint")
    ap.add_argument("--train-eval", type=int, default=400,
                    help="training instances measured like the val ones each epoch (under/overfit)")
    ap.add_argument("--ckpt-minutes", type=float, default=5.0)
    ap.add_argument("--stop-after-minutes", type=float, default=0.0,
                    help="end this stint after so many minutes of training, with a checkpoint "
                         "(resume with --resume); 0 = run to the last epoch")
    ap.add_argument("--log-every", type=int, default=20)
    ap.add_argument("--max-steps", type=int, default=0, help="stop after this many steps in total (smoke tests)")
    ap.add_argument("--no-export", action="store_true")
    ap.add_argument("--onnx", default="models/keypoints.onnx")
    ap.add_argument("--card", default="models/keypoints.yaml")
    ap.add_argument("--synth-command", default="", help="the command that made the data, for the card")
    return ap.parse_args(argv)


def lr_lambda_factory(warmup, total, schedule="cosine", anneal_frac=0.2):
    """Learning-rate factor of global step `step`: linear warm-up, then either one cosine to 2 %
    over the rest ("cosine") or warmup-stable-decay ("wsd": constant until the last
    `anneal_frac` of the steps, then a cosine to 2 %). WSD keeps the rate flat for most of a long
    run, so that the run can be stopped, resumed or extended (raise --epochs) without bending the
    schedule that came before, and only the final stint anneals."""
    def f(step):
        if step < warmup:
            return (step + 1) / warmup
        if schedule == "wsd":
            start = warmup + (1.0 - anneal_frac) * max(1, total - warmup)
            if step < start:
                return 1.0
            p = min(1.0, (step - start) / max(1.0, total - start))
        else:
            p = min(1.0, (step - warmup) / max(1, total - warmup))
        return 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * p))
    return f


def offset_l1(off, pos, chan, radius):
    """Mean L1 (cells, both axes summed) of the offset head (B x 2C x M x M, (dx, dy) per
    channel) against the vector from each cell centre to the keypoint (`pos`: B x Kmax x 2
    continuous heatmap positions of channels `chan`, B x Kmax, -1 = padding), over the cells
    within `radius` cells of the keypoint."""
    B, C2, M, _ = off.shape
    off = off.view(B, C2 // 2, 2, M, M)
    pred = off[torch.arange(B, device=off.device)[:, None], chan.clamp(min=0)]  # B x Kmax x 2 x M x M
    g = torch.arange(M, dtype=off.dtype, device=off.device)
    tx = (pos[..., 0, None, None] - g[None, None, None, :]).expand(-1, -1, M, M)
    ty = (pos[..., 1, None, None] - g[None, None, :, None]).expand(-1, -1, M, M)
    w = ((tx ** 2 + ty ** 2 <= radius ** 2) & (chan >= 0)[..., None, None]).to(off.dtype)
    err = (pred[:, :, 0] - tx).abs() + (pred[:, :, 1] - ty).abs()
    return (err * w).sum() / w.sum().clamp(min=1)


@torch.no_grad()
def nearest_twins(pred, g, pos, chan, C, fg_weight=0.0):
    """Per sample, the twin (ground truth or a symmetric twin) whose targets the prediction is
    nearest by the heatmap loss: (g B x T x Kmax x M x M, pos B x T x Kmax x 2) ->
    (B x Kmax x M x M, B x Kmax x 2) of the chosen twins, and the share of samples whose twin
    is not the ground truth."""
    B, T = g.shape[:2]
    errs = []
    for t in range(T):
        y, mask = D.expand_targets(g[:, t], chan, C)
        errs.append(per_crop_squared_error(pred, y.to(pred.device), mask.to(pred.device), fg_weight))
    pick = torch.stack(errs, 1).argmin(dim=1).cpu()
    rows = torch.arange(B)
    return g[rows, pick], pos[rows, pick], float((pick > 0).float().mean())


def per_crop_squared_error(pred, target, mask, fg_weight=0.0):
    """Per crop (B), the sum over its object's channels (mask B x C) of each channel's mean
    squared error; pixels where the target exceeds 0.1 weigh 1 + fg_weight."""
    err = (pred - target) ** 2
    if fg_weight:
        err = err * (1.0 + fg_weight * (target > 0.1).to(err.dtype))
    return (err.mean(dim=(2, 3)) * mask).sum(dim=1)


def masked_mse(pred, target, mask, fg_weight=0.0):
    """MSE over the channels of each crop's object only (mask B x C); pixels where the target
    exceeds 0.1 weigh 1 + fg_weight (gets the network off the all-zero plateau far sooner)."""
    return per_crop_squared_error(pred, target, mask, fg_weight).sum() / mask.sum().clamp(min=1)


class Validator:
    """PCK@5 px / mean px error in image pixels and confidence by keypoint visibility, on
    held-out instances, with the clean GT box and with a fixed-seed detector-noise box."""

    def __init__(self, maker, val, args, limit=None, salt=11):
        self.maker = maker
        rng = np.random.default_rng([args.seed, salt])
        limit = args.val_max if limit is None else limit
        if len(val) > limit:
            val = [val[i] for i in sorted(rng.choice(len(val), limit, replace=False))]
        self.val = val
        self.items = []
        for inst in val:
            o = maker.objects[inst.obj_id]
            uv, z = maker.keypoints_uv(inst)
            vis = D.keypoint_visibility(inst, uv, z, o.diameter)
            self.items.append((inst, np.stack(maker.twin_uvs(inst)), vis))
        self.noisy_boxes = [maker.crop_box(inst, np.random.default_rng([args.seed, 13, n]))
                            for n, inst in enumerate(val)]
        self.batch = args.batch

    @torch.no_grad()
    def run(self, net, use_bf16, decode=geo.decode_heatmaps):
        """`net`: the network (or any callable with eval()/train() mapping an NCHW batch to
        heatmaps); `decode`: heatmaps (K x M x M) -> (positions K x 2, peaks K). A network with
        an offset head is decoded by its offsets (`geo.decode_heatmaps_offsets`); `decode` on
        its heatmaps alone then gives the extra entries "gt_box_heatmap" / "noisy_box_heatmap".
        Each entry has a symmetry-aware twin "<entry>_sym": errors against the ground truth's
        symmetric twin (the object's discrete symmetries) nearest the prediction, by mean error;
        equal to the entry for objects without symmetries."""
        net.eval()
        res = {}
        for mode in ("gt_box", "noisy_box"):
            names = [mode, mode + "_heatmap"] if has_offsets(net) else [mode]
            for name, (raw, sym) in zip(names, self._run_mode(net, use_bf16, mode, decode)):
                res[name], res[name + "_sym"] = raw, sym
        res["n_instances"] = len(self.items)
        net.train()
        return res

    def _run_mode(self, net, use_bf16, mode, decode):
        """The metrics of one box mode ("gt_box" / "noisy_box"): by `decode` on the heatmaps or,
        for a network with an offset head, by its offsets and then by `decode` (one forward
        pass for both); each as (metrics against the ground truth, symmetry-aware metrics)."""
        by_offsets = has_offsets(net)
        # per decoding: errors, symmetry-aware errors, confidences, visibility, occlusion
        found = [([], [], [], [], []) for _ in range(1 + by_offsets)]
        for b0 in range(0, len(self.items), self.batch):
            chunk = self.items[b0:b0 + self.batch]
            xs, crops = [], []
            for n, (inst, uv, vis) in enumerate(chunk):
                if mode == "gt_box":
                    box = self.maker.crop_box(inst, None)
                else:
                    box = self.noisy_boxes[b0 + n]
                img = self.maker.cache.get(inst.rgb_path)
                xs.append(D.normalise(geo.resample_crop(img, *box, self.maker.N)))
                crops.append(box)
            x = torch.from_numpy(np.stack(xs)).to(DEVICE).contiguous(memory_format=torch.channels_last)
            with torch.autocast(DEVICE.type, dtype=torch.bfloat16, enabled=use_bf16):
                if by_offsets:
                    hm, off = net.forward_with_offsets(x)
                    off = off.float().cpu().numpy()
                else:
                    hm = net(x)
            hm = hm.float().cpu().numpy()
            for n, (inst, uv, vis) in enumerate(chunk):
                o = self.maker.objects[inst.obj_id]
                h = hm[n, o.channel_start:o.channel_start + o.channel_count]
                decoded = [decode(h)]
                if by_offsets:
                    c0, c1 = 2 * o.channel_start, 2 * (o.channel_start + o.channel_count)
                    decoded.insert(0, geo.decode_heatmaps_offsets(
                        h, off[n, c0:c1].reshape(o.channel_count, 2, *h.shape[-2:])))
                ox, oy, side = crops[n]
                for (pos, peak), (errs, errs_sym, confs, viss, occl) in zip(decoded, found):
                    pu = geo.grid_to_image(pos[:, 0], ox, side, self.maker.M)
                    pv = geo.grid_to_image(pos[:, 1], oy, side, self.maker.M)
                    e_twins = np.hypot(pu - uv[:, :, 0], pv - uv[:, :, 1])  # twins x K
                    e = e_twins[0]
                    errs.append(e)
                    errs_sym.append(e_twins[int(np.argmin(e_twins.mean(axis=1)))])
                    confs.append(peak)
                    viss.append(vis)
                    occl.append(np.full(len(e), 1.0 - inst.visib_fract))
        out = []
        for errs, errs_sym, *rest in found:
            rest = [np.concatenate(a) for a in rest]
            out.append((self._metrics(np.concatenate(errs), *rest),
                        self._metrics(np.concatenate(errs_sym), *rest)))
        return out

    @staticmethod
    def _metrics(e, c, v, oc):
        """PCK, pixel errors and confidences by visibility and occlusion bin of keypoint errors `e`
        (px), confidences `c`, visibility `v` and their instances' occlusion `oc`."""
        r = {
            "pck2": float((e <= 2).mean()),
            "pck5": float((e <= 5).mean()),
            "pck5_visible": float((e[v] <= 5).mean()) if v.any() else None,
            "pck5_occluded": float((e[~v] <= 5).mean()) if (~v).any() else None,
            "mean_px": float(e.mean()),
            "median_px": float(np.median(e)),
            "mean_px_visible": float(e[v].mean()) if v.any() else None,
            "conf_visible": float(c[v].mean()) if v.any() else None,
            "conf_occluded": float(c[~v].mean()) if (~v).any() else None,
            "n_keypoints": int(len(e)),
            "n_visible": int(v.sum()),
            "pck5_by_occlusion": {},
        }
        for lo in (0.0, 0.2, 0.4, 0.6, 0.8):
            sel = (oc >= lo) & (oc < lo + 0.2 + (1e-9 if lo == 0.8 else 0))
            if sel.any():
                r["pck5_by_occlusion"][f"{int(lo*100)}-{int(lo*100)+20}"] = float((e[sel] <= 5).mean())
        return r


class EpochBatches(torch.utils.data.Dataset):
    """Batch k of an epoch from step `start` on; its RNG is seeded by (seed, epoch, step)."""

    def __init__(self, maker, train, order, seed, epoch, start, steps, batch, twins=False):
        self.maker, self.train, self.order = maker, train, order
        self.seed, self.epoch, self.start, self.steps, self.batch = seed, epoch, start, steps, batch
        self.twins = twins

    def __len__(self):
        return self.steps - self.start

    def __getitem__(self, k):
        step = self.start + k
        rng = np.random.default_rng([self.seed, self.epoch, step, 1])
        insts = [self.train[i] for i in self.order[step * self.batch:(step + 1) * self.batch]]
        x, g, chan, pos = self.maker.batch_compact(insts, rng, augment=True, twins=self.twins)
        return step, torch.from_numpy(x), torch.from_numpy(g), torch.from_numpy(chan), torch.from_numpy(pos)


def _worker_init(_):
    torch.set_num_threads(1)


class ThreadTuner:
    """Every `period` steps, time `probe` steps with 1 and with 2 threads; keep the faster."""

    def __init__(self, enabled, period=250, probe=4):
        self.enabled, self.period, self.probe = enabled, period, probe
        self.current = torch.get_num_threads()
        self.every = 1
        self.times = {1: [], 2: []}
        self.log = []

    def before(self, gstep):
        if not self.enabled:
            return
        ph = gstep % self.period
        if (gstep // self.period) % self.every and ph < 2 * self.probe + 1:
            if torch.get_num_threads() != self.current:
                torch.set_num_threads(self.current)
            return
        if ph < 2 * self.probe:
            want = 1 if ph < self.probe else 2
            if torch.get_num_threads() != want:
                torch.set_num_threads(want)
        elif ph == 2 * self.probe:
            t1 = np.median(self.times[1][1:]) if len(self.times[1]) > 1 else np.inf
            t2 = np.median(self.times[2][1:]) if len(self.times[2]) > 1 else np.inf
            self.current = 1 if t1 <= t2 else 2
            # a clear loss for 2 threads (others on the cores): probe less often (up to 4x)
            self.every = min(self.every * 2, 4) if t2 > 1.5 * t1 else 1
            self.log.append((gstep, float(t1), float(t2), self.current))
            print(f"threads: 1 -> {t1:.2f} s/step, 2 -> {t2:.2f} s/step; using {self.current}", flush=True)
            self.times = {1: [], 2: []}
            torch.set_num_threads(self.current)

    def after(self, gstep, dt):
        if self.enabled and gstep % self.period < 2 * self.probe and not (gstep // self.period) % self.every:
            self.times[torch.get_num_threads()].append(dt)


# CUDA when a GPU is at hand (the same script and checkpoints on either), else the CPU.
DEVICE = torch.device("cuda" if torch.cuda.is_available() else "cpu")


def cpu_flags():
    """The lscpu model name and the vector / matrix extensions that decide bf16 speed."""
    try:
        info = open("/proc/cpuinfo").read()
    except OSError:
        return "unknown CPU"
    model = next((ln.split(":", 1)[1].strip() for ln in info.splitlines() if ln.startswith("model name")), "?")
    flags = next((ln.split(":", 1)[1].split() for ln in info.splitlines() if ln.startswith("flags")), [])
    keep = sorted({f for f in flags if f.startswith(("avx512", "amx", "avx2", "avx_vnni"))})
    return f"{model}; {' '.join(keep) or 'no AVX2/AVX-512/AMX'}"


def pick_precision(net, maker, train, args, C, steps=6, margin=0.9):
    """Times `steps` optimiser steps (after one warm-up) in fp32 and in bf16 autocast, both
    channels_last, on a real batch, and returns whether bf16 is clearly faster (its median step
    under `margin` times fp32's: at a tie the more precise fp32 wins). The weights are restored
    afterwards, so the run itself is unchanged by the probe."""
    import copy
    saved = copy.deepcopy(net.state_dict())
    rng = np.random.default_rng([args.seed, 99])
    insts = [train[i] for i in rng.choice(len(train), min(args.batch, len(train)), replace=False)]
    x, g, chan, _ = maker.batch_compact(insts, rng, augment=True)
    x = torch.from_numpy(x).to(DEVICE).contiguous(memory_format=torch.channels_last)
    y, mask = D.expand_targets(torch.from_numpy(g), torch.from_numpy(chan), C)
    y, mask = y.to(DEVICE), mask.to(DEVICE)
    probe_opt = torch.optim.SGD(net.parameters(), lr=0.0)
    times = {}
    for bf16 in (False, True):
        ts = []
        for k in range(steps + 1):
            if bf16 and len(ts) == 1 and ts[0] > 2 * times[False]:
                break  # clearly slower: no need to time more of it
            t0 = time.time()
            with torch.autocast(DEVICE.type, dtype=torch.bfloat16, enabled=bf16):
                outs = net(x, all_stacks=True)
            loss = sum(masked_mse(o.float(), y, mask, args.fg_weight) for o in outs)
            probe_opt.zero_grad(set_to_none=True)
            loss.backward()
            probe_opt.step()
            if DEVICE.type == "cuda":
                torch.cuda.synchronize()
            if k:
                ts.append(time.time() - t0)
        times[bf16] = float(np.median(ts))
    net.load_state_dict(saved)
    net.zero_grad(set_to_none=True)
    print(f"cpu: {cpu_flags()}", flush=True)
    print(f"precision probe (batch {args.batch}, median of up to {steps} steps after a warm-up): "
          f"fp32 {times[False]:.3f} s/step, bf16 {times[True]:.3f} s/step "
          f"(bf16 only below {margin:.2f}x fp32)", flush=True)
    return times[True] < margin * times[False]


def save_ckpt(path, state):
    tmp = path + ".tmp"
    torch.save(state, tmp)
    os.replace(tmp, path)


def main(argv=None):
    args = parse_args(argv)
    threads = 2 if args.threads == "auto" else int(args.threads)
    torch.set_num_threads(threads)
    torch.manual_seed(args.seed)
    os.makedirs(args.out, exist_ok=True)
    use_bf16 = not args.no_bf16

    objects, C, obj_src = D.load_objects(args.data)
    insts, skipped = D.index_split(args.data, args.split, {o.id for o in objects}, args.min_visib)
    val_scenes = [int(v) for v in args.val_scenes.split(",") if v.strip()]
    train, val, how = D.split_train_val(insts, args.val_frac, args.seed, val_scenes)
    print(f"data {args.data}/{args.split}: {len(insts)} instances ({len(train)} train, {len(val)} val = {how}); "
          f"skipped {skipped}; objects from {obj_src}; {C} channels", flush=True)
    if not train:
        sys.exit("no training instances")
    maker = D.CropMaker(objects, C, args.input_size, args.heatmap_size, args.sigma)
    net = build_network(args.arch, C, stacks=args.stacks, ch=args.channels, stem=args.stem,
                        stride=args.input_size // args.heatmap_size, pretrained=not args.no_pretrained,
                        offsets=args.offset_head)
    print(f"model: {args.arch}, {n_params(net)/1e6:.3f} M parameters", flush=True)
    net = net.to(DEVICE).to(memory_format=torch.channels_last)
    print(f"device: {DEVICE}", flush=True)
    if hasattr(net, "backbone_parameters") and args.backbone_lr > 0:
        bb = {id(p) for p in net.backbone_parameters()}
        groups = [{"params": [p for p in net.parameters() if id(p) in bb], "lr": args.backbone_lr},
                  {"params": [p for p in net.parameters() if id(p) not in bb], "lr": args.lr}]
    else:
        groups = [{"params": list(net.parameters()), "lr": args.lr}]
    opt = torch.optim.AdamW(groups, lr=args.lr, weight_decay=args.weight_decay)
    per_epoch = len(train) if args.samples_per_epoch <= 0 else min(args.samples_per_epoch, len(train))
    steps_per_epoch = max(1, per_epoch // args.batch)
    total_steps = steps_per_epoch * args.epochs
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lr_lambda_factory(args.warmup_steps, total_steps, args.schedule, args.anneal_frac))
    epoch, step, gstep = 0, 0, 0
    history, best = [], {"pck5": -1.0, "epoch": -1}
    last_path = os.path.join(args.out, "last.pt")
    if args.init and not args.resume:
        ck = torch.load(args.init, weights_only=False, map_location="cpu")
        missing, unexpected = net.load_state_dict(ck["model"], strict=False)
        if unexpected or any(not k.startswith("offset.") for k in missing):
            sys.exit(f"--init {args.init} does not fit this network: missing {missing}, unexpected {unexpected}")
        if missing:
            print(f"the offset head starts at zero ({', '.join(missing)} not in {args.init})", flush=True)
        prior = ck.get("config", {}).get("args", {})
        print(f"initialised from {args.init} (its run: {ck.get('global_step', '?')} steps of batch "
              f"{prior.get('batch', '?')})", flush=True)
    if args.resume:
        ck = torch.load(last_path, weights_only=False, map_location="cpu")
        net.load_state_dict(ck["model"])
        if "optimizer" in ck:
            opt.load_state_dict(ck["optimizer"])
        else:
            # A committed (light) checkpoint keeps no AdamW moments: they restart from zero.
            print("checkpoint has no optimiser state: AdamW moments restart", flush=True)
        sched.load_state_dict(ck["scheduler"])
        torch.set_rng_state(ck["torch_rng"])
        epoch, step, gstep = ck["epoch"], ck["step"], ck["global_step"]
        history, best = ck["history"], ck["best"]
        if args.symmetric_targets and not ck["args"].get("symmetric_targets"):
            best = {"pck5": -1.0, "epoch": -1}  # selection now by symmetry-aware PCK@5
        if ck["args"]["epochs"] != args.epochs or ck["steps_per_epoch"] != steps_per_epoch:
            print(f"warning: resuming with a different schedule ({ck['args']['epochs']} epochs x "
                  f"{ck['steps_per_epoch']} steps before)", flush=True)
        print(f"resumed from {last_path}: epoch {epoch} step {step} (global {gstep})", flush=True)
    config = {"args": vars(args), "objects_source": obj_src, "n_instances": len(insts), "n_train": len(train),
              "n_val": len(val), "val_split": how, "skipped": skipped, "steps_per_epoch": steps_per_epoch,
              "channels": C, "params": n_params(net), "torch": str(torch.__version__)}
    json.dump(config, open(os.path.join(args.out, "config.json"), "w"), indent=1)
    validator = Validator(maker, val, args) if val else None
    train_probe = Validator(maker, train, args, limit=args.train_eval, salt=17) if args.train_eval > 0 else None
    if args.no_bf16:
        args.precision = "fp32"
    if args.precision == "auto":
        use_bf16 = pick_precision(net, maker, train, args, C)
    else:
        use_bf16 = args.precision == "bf16"
    print(f"precision: {'bf16 autocast' if use_bf16 else 'fp32'}, channels_last", flush=True)
    args.precision_used = "bf16 autocast, channels_last" if use_bf16 else "fp32, channels_last"

    def state():
        return {"model": net.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                "torch_rng": torch.get_rng_state(), "epoch": epoch, "step": step, "global_step": gstep,
                "history": history, "best": best, "args": vars(args), "steps_per_epoch": steps_per_epoch,
                "channels": C, "config": config}

    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    metrics_f = open(os.path.join(args.out, "metrics.jsonl"), "a")
    net.train()
    tuner = ThreadTuner(args.threads == "auto")
    offsets = has_offsets(net)
    last_ckpt = time.time()
    t_stint = time.time()
    t_log, n_log, loss_acc, off_acc, flip_acc = time.time(), 0, 0.0, 0.0, 0.0
    while epoch < args.epochs:
        order = D.epoch_order(train, args.seed, epoch)[:steps_per_epoch * args.batch]
        t_epoch = time.time()
        ds = EpochBatches(maker, train, order, args.seed, epoch, step, steps_per_epoch, args.batch,
                          twins=args.symmetric_targets)
        loader = torch.utils.data.DataLoader(ds, batch_size=None, shuffle=False, num_workers=args.workers,
                                             worker_init_fn=_worker_init if args.workers else None,
                                             prefetch_factor=3 if args.workers else None)
        for bstep, x, g, chan, pos in loader:
            assert bstep == step, (bstep, step)
            t_step = time.time()
            tuner.before(gstep)
            x = x.to(DEVICE).contiguous(memory_format=torch.channels_last)
            with torch.autocast(DEVICE.type, dtype=torch.bfloat16, enabled=use_bf16):
                if offsets:
                    h, off = net.forward_with_offsets(x)
                    outs = [h]
                else:
                    outs = net(x, all_stacks=True)
            if args.symmetric_targets:
                g, pos, flipped = nearest_twins(outs[-1].float(), g, pos, chan, C, args.fg_weight)
                flip_acc += flipped
            y, mask = D.expand_targets(g, chan, C)
            y, mask = y.to(DEVICE), mask.to(DEVICE)
            loss = sum(masked_mse(o.float(), y, mask, args.fg_weight) for o in outs)
            if offsets:
                off_loss = offset_l1(off.float(), pos.to(DEVICE), chan.to(DEVICE), args.offset_radius)
                loss = loss + args.offset_weight * off_loss
                off_acc += float(off_loss.detach())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            tuner.after(gstep, time.time() - t_step)
            step += 1
            gstep += 1
            loss_acc += float(outs[-1].detach().float().sub(y).pow(2).mean(dim=(2, 3)).mul(mask).sum() / mask.sum())
            n_log += 1
            if gstep % args.log_every == 0:
                dt = time.time() - t_log
                ips = n_log * args.batch / dt
                rec = {"t": time.time(), "epoch": epoch, "step": step, "global_step": gstep,
                       "loss_last_stack": loss_acc / n_log, "lr": sched.get_last_lr()[0], "images_per_s": ips}
                if offsets:
                    rec["offset_l1_cells"] = off_acc / n_log
                if args.symmetric_targets:
                    rec["twin_share"] = flip_acc / n_log
                metrics_f.write(json.dumps(rec) + "\n")
                metrics_f.flush()
                eta = (total_steps - gstep) * args.batch / max(ips, 1e-6) / 60
                print(f"epoch {epoch} step {step}/{steps_per_epoch} loss {loss_acc / n_log:.3e} "
                      f"lr {rec['lr']:.2e} {ips:.1f} img/s  ETA {eta:.1f} min", flush=True)
                t_log, n_log, loss_acc, off_acc, flip_acc = time.time(), 0, 0.0, 0.0, 0.0
            if args.stop_after_minutes and time.time() - t_stint > args.stop_after_minutes * 60:
                stop["flag"] = True
            if time.time() - last_ckpt > args.ckpt_minutes * 60 or stop["flag"]:
                save_ckpt(last_path, state())
                last_ckpt = time.time()
                print(f"checkpoint {last_path} (epoch {epoch} step {step})", flush=True)
            if stop["flag"]:
                print("stopped (signal or --stop-after-minutes); resume with --resume", flush=True)
                del loader
                return
            if args.max_steps and gstep >= args.max_steps:
                save_ckpt(last_path, state())
                print(f"max steps reached; checkpoint {last_path}", flush=True)
                return
        del loader
        train_s = time.time() - t_epoch
        rec = {"epoch": epoch, "epoch_train_s": train_s, "global_step": gstep, "threads_log": tuner.log}
        tuner.log = []
        if validator is not None:
            t0 = time.time()
            rec["val"] = validator.run(net, use_bf16)
            rec["val_s"] = time.time() - t0
        if train_probe is not None:
            probe = train_probe.run(net, use_bf16)
            rec["train_probe"], rec["train_probe_sym"] = probe["gt_box"], probe["gt_box_sym"]
            tp = rec["train_probe"]
            print(f"TRAIN epoch {epoch}: gt-box PCK@2 {tp['pck2']:.3f} PCK@5 {tp['pck5']:.3f} "
                  f"median {tp['median_px']:.2f} px", flush=True)
            g = rec["val"]["gt_box"]
            nb = rec["val"]["noisy_box"]
            print(f"VAL epoch {epoch}: gt-box PCK@5 {g['pck5']:.3f} (vis {g['pck5_visible']}, occ {g['pck5_occluded']}) "
                  f"mean {g['mean_px']:.2f} px median {g['median_px']:.2f} px conf vis {g['conf_visible']} occ {g['conf_occluded']} | "
                  f"noisy-box PCK@5 {nb['pck5']:.3f} mean {nb['mean_px']:.2f} px | symmetry-aware gt-box PCK@5 "
                  f"{rec['val']['gt_box_sym']['pck5']:.3f} | by occlusion {g['pck5_by_occlusion']} "
                  f"({rec['val_s']:.0f} s)", flush=True)
            if "gt_box_heatmap" in rec["val"]:
                gh = rec["val"]["gt_box_heatmap"]
                print(f"VAL epoch {epoch}: by offsets PCK@2 {g['pck2']:.3f} PCK@5 {g['pck5']:.3f} median "
                      f"{g['median_px']:.2f} px | heatmaps alone PCK@2 {gh['pck2']:.3f} PCK@5 {gh['pck5']:.3f} "
                      f"median {gh['median_px']:.2f} px", flush=True)
        history.append(rec)
        metrics_f.write(json.dumps(rec) + "\n")
        metrics_f.flush()
        epoch += 1
        step = 0
        select = "gt_box_sym" if args.symmetric_targets else "gt_box"
        score = rec["val"][select]["pck5"] if validator is not None else float(epoch)
        if score >= best["pck5"]:
            best = {"pck5": score, "epoch": epoch - 1}
            save_ckpt(os.path.join(args.out, "best.pt"), state())
        save_ckpt(last_path, state())
        last_ckpt = time.time()
        print(f"epoch {epoch - 1} done in {train_s/60:.1f} min; checkpoint {last_path}; best epoch {best['epoch']}", flush=True)
    print("training finished", flush=True)
    if not args.no_export:
        here = os.path.dirname(os.path.abspath(__file__))
        cmd = [sys.executable, os.path.join(here, "export.py"), "--run", args.out, "--onnx", args.onnx,
               "--card", args.card]
        if args.synth_command:
            cmd += ["--synth-command", args.synth_command]
        print("export:", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True)


if __name__ == "__main__":
    main()
