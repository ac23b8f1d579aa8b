#!/usr/bin/env python3
"""OpenCV as an independent peer for metapose's camera and PnP (tests and benchmarks).

Modes (JSON on stdin/stdout):
  problems --n N --seed S   writes N PnP problems shaped like LINEMOD-Occluded keypoints as JSON
                            lines (the `metapose pnp` input, plus "R_gt", "t_gt", "outliers")
  solve                     reads problems, answers each with cv2.solvePnPRansac (P3P, 100
                            iterations, 8 px, confidence 0.99) in `metapose pnp`'s output format
  bench --rounds R          reads problems, times cv2.solvePnPRansac single-threaded, prints JSON
  camera                    reads {"K", "D", "points_cam", "pixels"}; prints cv2.projectPoints of the
                            points and cv2.undistortPointsIter (P=K, tight criteria) of the pixels
"""
import argparse
import json
import sys
import time

import cv2
import numpy as np

W, H = 640, 480
K_LMO = [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0]


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def make_problem(rng, idx):
    """6–11 keypoints on an object of 80–250 mm diameter at 0.5–1.2 m, 0.5–3 px noise,
    up to 40 % outliers moved 15–120 px."""
    K = np.array(K_LMO).reshape(3, 3)
    n = int(rng.integers(6, 12))
    diameter = rng.uniform(80, 250)
    # Keypoints on the surface of an ellipsoid with random extents (like hand-picked
    # extremities of an object), spread over its extent.
    axes = rng.uniform(0.35, 1.0, size=3)
    axes *= 0.5 * diameter / np.max(axes)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    X = d * axes
    while True:
        R = random_rotation(rng)
        z = rng.uniform(500, 1200)
        # Object centre anywhere that keeps its projection inside the image.
        u = rng.uniform(60, W - 60)
        v = rng.uniform(60, H - 60)
        t = np.linalg.inv(K) @ np.array([u, v, 1.0]) * z
        Xc = X @ R.T + t
        uv = Xc[:, :2] / Xc[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        if np.all((uv > 0) & (uv < [W - 1, H - 1])):
            break
    noise = rng.uniform(0.5, 3.0)
    uv = uv + rng.normal(scale=noise, size=uv.shape)
    n_out = int(np.floor(rng.uniform(0.0, 0.4) * n + 0.5))
    out_idx = sorted(rng.choice(n, size=n_out, replace=False).tolist()) if n_out else []
    for i in out_idx:
        ang = rng.uniform(0, 2 * np.pi)
        r = rng.uniform(15, 120)
        uv[i] += r * np.array([np.cos(ang), np.sin(ang)])
    return {
        "id": idx,
        "K": K_LMO,
        "object_points": X.tolist(),
        "image_points": uv.tolist(),
        "R_gt": R.reshape(-1).tolist(),
        "t_gt": t.tolist(),
        "outliers": out_idx,
        "noise_px": noise,
    }


def cv_solve(p):
    X = np.asarray(p["object_points"], dtype=np.float64)
    uv = np.asarray(p["image_points"], dtype=np.float64)
    K = np.asarray(p["K"], dtype=np.float64).reshape(3, 3)
    return cv2.solvePnPRansac(X, uv, K, None, iterationsCount=100, reprojectionError=8.0,
                              confidence=0.99, flags=cv2.SOLVEPNP_P3P)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["problems", "solve", "bench", "camera"])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    cv2.setNumThreads(1)
    cv2.setRNGSeed(a.seed)
    if a.mode == "problems":
        rng = np.random.default_rng(a.seed)
        for i in range(a.n):
            print(json.dumps(make_problem(rng, i)))
        return
    if a.mode == "camera":
        req = json.load(sys.stdin)
        K = np.asarray(req["K"], dtype=np.float64).reshape(3, 3)
        D = np.asarray(req["D"], dtype=np.float64)
        pts = np.asarray(req["points_cam"], dtype=np.float64).reshape(-1, 1, 3)
        proj, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, D)
        pix = np.asarray(req["pixels"], dtype=np.float64).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
        und = cv2.undistortPointsIter(pix, K, D, None, K, crit)
        json.dump({"projected": proj.reshape(-1, 2).tolist(),
                   "undistorted": und.reshape(-1, 2).tolist()}, sys.stdout)
        return
    problems = [json.loads(line) for line in sys.stdin if line.strip()]
    if a.mode == "solve":
        for p in problems:
            ok, rvec, tvec, inl = cv_solve(p)
            if ok:
                R, _ = cv2.Rodrigues(rvec)
                print(json.dumps({"id": p["id"], "ok": True, "R": R.reshape(-1).tolist(),
                                  "t": tvec.reshape(-1).tolist(),
                                  "inliers": [] if inl is None else inl.reshape(-1).tolist()}))
            else:
                print(json.dumps({"id": p["id"], "ok": False, "error": "solvePnPRansac failed"}))
        return
    # bench: arrays prepared up front so only the call is timed.
    args = [(np.asarray(p["object_points"], dtype=np.float64),
             np.asarray(p["image_points"], dtype=np.float64),
             np.asarray(p["K"], dtype=np.float64).reshape(3, 3)) for p in problems]
    per_problem = []
    round_means = []
    for _ in range(a.rounds):
        times = []
        for X, uv, K in args:
            t0 = time.perf_counter_ns()
            cv2.solvePnPRansac(X, uv, K, None, iterationsCount=100, reprojectionError=8.0,
                               confidence=0.99, flags=cv2.SOLVEPNP_P3P)
            times.append(time.perf_counter_ns() - t0)
        per_problem.append(times)
        round_means.append(sum(times) / len(times) / 1000.0)
    # Binding overhead proxy: the cheapest cv2 call on the same kind of arguments.
    rv = np.zeros(3)
    t0 = time.perf_counter_ns()
    for _ in range(20000):
        cv2.Rodrigues(rv)
    overhead_us = (time.perf_counter_ns() - t0) / 20000 / 1000.0
    med = np.median(np.asarray(per_problem), axis=0)
    json.dump({"opencv": cv2.__version__, "threads": cv2.getNumThreads(),
               "round_mean_us": round_means, "median_of_problem_medians_us": float(np.median(med)) / 1000.0,
               "mean_of_problem_medians_us": float(np.mean(med)) / 1000.0,
               "binding_overhead_us": overhead_us}, sys.stdout)


if __name__ == "__main__":
    main()
