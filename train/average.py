"""Uniform weight average of checkpoints of one architecture (stochastic weight averaging of
anneal-branch endpoints of one run), written as a checkpoint that export.py and eval_val.sh read.

    python train/average.py --out train/runs/NAME/avg.pt A-last.pt B-last.pt [...]

Floating-point tensors (weights and BatchNorm running statistics) are averaged; integer tensors
(BatchNorm's num_batches_tracked) and every other field (args, config, history, step) are the
last checkpoint's. The optimiser state is dropped. `averaged_from` lists the inputs.
"""
import argparse
import os

import torch


def average_states(states):
    """The element-wise mean of the floating-point tensors of `states` (same keys and shapes)."""
    keys = states[0].keys()
    for s in states[1:]:
        if s.keys() != keys:
            raise SystemExit("checkpoints have different parameters")
    out = {}
    for k in keys:
        ts = [s[k] for s in states]
        if any(t.shape != ts[0].shape for t in ts):
            raise SystemExit(f"parameter {k} has different shapes")
        out[k] = torch.stack([t.float() for t in ts]).mean(0).to(ts[0].dtype) if ts[0].is_floating_point() else ts[-1]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    cks = [torch.load(p, weights_only=False, map_location="cpu") for p in a.checkpoints]
    ck = dict(cks[-1])
    ck.pop("optimizer", None)
    ck["model"] = average_states([c["model"] for c in cks])
    ck["averaged_from"] = [{"path": p, "global_step": c.get("global_step")} for p, c in zip(a.checkpoints, cks)]
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    torch.save(ck, a.out)
    print(f"wrote {a.out}: mean of {len(cks)} checkpoints at global steps "
          f"{[c.get('global_step') for c in cks]}")


if __name__ == "__main__":
    main()
