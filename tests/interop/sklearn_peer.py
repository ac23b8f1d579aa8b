#!/usr/bin/env python3
"""scikit-learn as an independent peer for metapose's metrics and logistic regression.

Reads one JSON object on stdin, writes one on stdout:
  metrics: {"labels": [0/1], "scores": [f], "predicted": [0/1]} →
           {"auroc", "auprc", "accuracy", "f1"} (auroc null when sklearn returns NaN)
  lr:      {"X": [[f]], "y": [0/1], "C": f} → StandardScaler + LogisticRegression(lbfgs) run to
           convergence: {"mean", "scale", "coef", "intercept"}
"""
import json
import math
import sys
import warnings

import numpy as np
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import accuracy_score, average_precision_score, f1_score, roc_auc_score
from sklearn.preprocessing import StandardScaler


def main():
    warnings.simplefilter("ignore")
    mode = sys.argv[1]
    req = json.load(sys.stdin)
    if mode == "metrics":
        y = np.asarray(req["labels"], dtype=int)
        s = np.asarray(req["scores"], dtype=np.float64)
        p = np.asarray(req["predicted"], dtype=int)
        roc = float(roc_auc_score(y, s))
        out = {"auroc": None if math.isnan(roc) else roc,
               "auprc": float(average_precision_score(y, s)),
               "accuracy": float(accuracy_score(y, p)),
               "f1": float(f1_score(y, p, zero_division=0.0))}
    elif mode == "lr":
        X = np.asarray(req["X"], dtype=np.float64)
        y = np.asarray(req["y"], dtype=int)
        sc = StandardScaler().fit(X)
        lr = LogisticRegression(C=req["C"], solver="lbfgs", tol=1e-12, max_iter=100000)
        lr.fit(sc.transform(X), y)
        out = {"mean": sc.mean_.tolist(), "scale": sc.scale_.tolist(),
               "coef": lr.coef_[0].tolist(), "intercept": float(lr.intercept_[0])}
    else:
        raise SystemExit(f"unknown mode {mode}")
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
