"""Check the overlap kernels on a CUDA device against the numpy reference (run on the GPU host).

    python -m foci_ros.tools.gpu_check [--json FILE]

The CPU test suite cannot exercise CUDA; this does the same comparisons there: value vs the
numpy brute-force sum (brute force and culled), gradient vs central finite differences.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from ..collision import OverlapField, overlap_reference
from ..robot import anymal


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json")
    args = ap.parse_args()
    import warp as wp
    wp.init()
    dev = "cuda:0"
    name = wp.get_device(dev).name
    rng = np.random.default_rng(0)
    n = 3000
    means = rng.uniform([-3, -3, 0], [3, 3, 1.5], size=(n, 3))
    a = rng.normal(size=(n, 3, 3)) * rng.uniform(0.02, 0.15, size=(n, 1, 1))
    covs = a @ a.transpose(0, 2, 1) + np.eye(3) * 1e-4
    robot = anymal()
    pts = np.c_[rng.uniform(-2, 2, (30, 2)), rng.uniform(0.4, 0.7, 30), rng.uniform(-4, 4, 30)]
    ref, _ = overlap_reference(pts, robot, means, covs)
    out = {"device": name}
    for label, brute in (("brute", True), ("culled", False)):
        f = OverlapField(means, covs, robot, brute_force=brute, tolerance=1e-9, device=dev)
        v, g = f.evaluate(pts)
        out[f"rel_err_value_{label}"] = abs(v - ref) / ref
        eps = 1e-5
        fd = np.zeros_like(g)
        for k in range(0, 30, 5):
            for c in range(4):
                p1, p2 = pts.copy(), pts.copy()
                p1[k, c] += eps
                p2[k, c] -= eps
                fd[k, c] = (f.evaluate(p1, False)[0] - f.evaluate(p2, False)[0]) / (2 * eps)
        sel = fd != 0
        out[f"rel_err_grad_fd_{label}"] = float(np.abs(g[sel] - fd[sel]).max() / np.abs(fd).max())
        t0 = time.perf_counter()
        for _ in range(50):
            f.evaluate(pts)
        out[f"eval_s_{label}"] = (time.perf_counter() - t0) / 50
    ok = all(out[k] < (1e-5 if "value" in k else 1e-3) for k in out if k.startswith("rel_err"))
    out["ok"] = ok
    print(json.dumps(out, indent=1))
    if args.json:
        open(args.json, "w").write(json.dumps(out, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
