"""What the ``foci bench`` stages share: medians, per-evaluation timing, culled-vs-brute errors,
the benchmark configuration, a recorder of the optimiser's solves and the empty run record.

Times are seconds (``*_s``), memory MiB (``*_mb``).
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .bench_report import REQUIRED_KEYS

__all__ = ["median", "time_evaluations_stats", "relative_error", "default_config", "SolveRecorder",
           "base_record"]


def median(values: Sequence[float]) -> float | None:
    """Median of the finite values, ``None`` when there are none."""
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.median(vals)) if vals else None


def time_evaluations_stats(overlap, points: np.ndarray, n_calls: int = 20,
                           gradient: bool = True) -> tuple[float, float]:
    """(median, min) wall time (s) of one ``overlap.evaluate(points, gradient)`` over ``n_calls``.

    One untimed call first (compiles the kernel, allocates the buffers). Warp's ``numpy()``
    copy-back synchronises, so on CUDA each call is timed to completion. The minimum is the
    better estimate of the uncontended cost on a shared machine.
    """
    overlap.evaluate(points, gradient=gradient)
    times = []
    for _ in range(max(1, n_calls)):
        t0 = time.perf_counter()
        overlap.evaluate(points, gradient=gradient)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(np.min(times))


def relative_error(culled, brute, points: np.ndarray) -> dict[str, float]:
    """Culled vs brute-force overlap at ``points``: value and gradient relative errors.

    Returns ``{"value": |dv| / |v|, "gradient": ||dg|| / ||g||, "max": max of the two,
    "brute_value": v, "brute_time_s": time of the brute-force evaluation}`` (denominators floored
    at 1e-300).
    """
    vc, gc = culled.evaluate(points, gradient=True)
    t0 = time.perf_counter()
    vb, gb = brute.evaluate(points, gradient=True)
    tb = time.perf_counter() - t0
    dv = abs(vc - vb) / max(abs(vb), 1e-300)
    dg = float(np.linalg.norm(gc - gb)) / max(float(np.linalg.norm(gb)), 1e-300)
    return {"value": float(dv), "gradient": dg, "max": float(max(dv, dg)),
            "brute_value": float(vb), "brute_time_s": tb}


def default_config(device: str, config_path: str | None = None, overrides: dict | None = None):
    """The planner configuration the CLI uses (``config/planner.yaml`` when readable), on ``device``.

    Falls back to the dataclass defaults when the parameter file cannot be read.
    """
    from ..config import FociConfig, default_config_path, load_config
    values = {"collision.device": device, **(overrides or {})}
    path = config_path or default_config_path()
    try:
        return load_config(path if Path(path).exists() else None, values)
    except Exception as exc:  # noqa: BLE001 - e.g. PyYAML missing: defaults are the same values
        if config_path:
            raise
        print(f"bench: note: {path} unreadable ({exc}); using the built-in defaults")
        return FociConfig().updated(values)


class SolveRecorder:
    """Wraps ``planner.optimizer.solve`` to keep each solve's arguments and result.

    The planner calls ``self.optimizer.solve(...)``; an instance attribute shadows the method, so
    nothing in the planner changes. :attr:`calls` holds ``(args, kwargs, SolveResult)``.
    """

    def __init__(self, optimizer) -> None:
        self.optimizer = optimizer
        self._solve = optimizer.solve
        self.calls: list[tuple[tuple, dict, Any]] = []
        optimizer.solve = self

    def __call__(self, *args, **kwargs):
        res = self._solve(*args, **kwargs)
        self.calls.append((args, dict(kwargs), res))
        return res

    def clear(self) -> None:
        """Forget the recorded calls."""
        self.calls.clear()

    def last_points(self) -> np.ndarray:
        """(K, 4) collision samples of the last solve's optimised spline (what the NLP saw)."""
        from .. import spline
        args, kwargs, res = self.calls[-1]
        h = res.control.shape[0]
        k = int(kwargs["n_samples"])
        return spline.basis_matrix(h, spline.sample_progress(h, k), 0) @ res.control


def base_record(scene: str, device: str, variant: str, machine: str) -> dict[str, Any]:
    """A run record with every :data:`REQUIRED_KEYS` key (None) and its identity filled in."""
    rec: dict[str, Any] = {k: None for k in REQUIRED_KEYS}
    rec.update(scene=scene, device=device, variant=variant, machine=machine)
    return rec
