#!/usr/bin/env python3
"""Scores `metapose pnp` answers against problems that carry their truth ("R_gt", "t_gt").

Usage: score_pnp.py PROBLEMS.jsonl ANSWERS.jsonl
"""
import json
import sys

import numpy as np


def main():
    problems = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
    answers = [json.loads(l) for l in open(sys.argv[2]) if l.strip()]
    assert len(problems) == len(answers), "one answer per problem"
    rot, trans, failed = [], [], 0
    for p, a in zip(problems, answers):
        if not a["ok"]:
            failed += 1
            continue
        R = np.array(a["R"]).reshape(3, 3)
        G = np.array(p["R_gt"]).reshape(3, 3)
        q = R @ G.T
        s = np.linalg.norm([q[2, 1] - q[1, 2], q[0, 2] - q[2, 0], q[1, 0] - q[0, 1]])
        rot.append(np.degrees(np.arctan2(s, np.trace(q) - 1)))
        trans.append(np.linalg.norm(np.array(a["t"]) - np.array(p["t_gt"])))
    rot = np.array(rot)
    print(f"{len(problems)} problems: {len(rot)} solved, {failed} not solved")
    print(f"rotation error: median {np.median(rot):.2f}°, 95th percentile {np.percentile(rot, 95):.2f}°, "
          f"share above 5° {np.mean(rot > 5):.1%}, above 10° {np.mean(rot > 10):.1%}")
    print(f"translation error: median {np.median(trans):.1f} mm")


if __name__ == "__main__":
    main()
