"""``foci bench``: the benchmark harness of the FOCI planner (scenes, kernel speed-up, sweeps).

Everything goes through the public :class:`foci_ros.planner.Planner` and
:class:`foci_ros.collision.OverlapField`, so the figures are those of the code the ROS node runs.
Stages (per Warp device; ``cuda`` is skipped with a note when Warp finds no CUDA device):

1. ``plan``       each built-in scene with its fixed default query: one warm-up plan (compiles
                  the Warp module, builds the IPOPT solver), then ``repeats`` plans; medians.
2. ``kernel_50k`` one cost + gradient evaluation, 50k Gaussians (pillars), ONE robot Gaussian,
                  K = 40: serial brute force on the CPU vs culled, on CPU and CUDA, in one record.
3. sweeps at a fixed query: ``size`` (N = 10k .. 1M at fixed density, :func:`pillar_field`),
   ``robot_M`` (M = 1, 3, 6, 12 robot Gaussians, :func:`robot_line`) and ``points_K``
   (K = 20 .. 160 collision samples) on the pillars scene.
4. ``profile``    (``--profile SCENE``) where one solve's wall time goes: overlap evaluations vs
                  CasADi function glue vs constraint evaluation vs IPOPT itself, per iteration,
                  with IPOPT's own timing statistics and a few solver-option experiments.

Output: a JSON list of run records (:data:`REQUIRED_KEYS` in each, plus the machine), a markdown
report and, when matplotlib imports, PNG plots. Only numpy, warp, casadi and the planner's own
dependencies are needed; psutil and matplotlib are optional.

Times are seconds (``*_s``), memory MiB (``*_mb``); ``eval_time_s`` is the median wall time of one
cost + gradient evaluation (``OverlapField.evaluate``) at the solved trajectory's K points.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

#: Keys every run record carries (``None`` where a figure does not apply or was not measured).
REQUIRED_KEYS: tuple[str, ...] = (
    "scene", "device", "variant", "n_gaussians", "robot_gaussians", "k_points",
    "initial_guess_time_s", "solve_time_s", "total_time_s", "ipopt_iterations",
    "cost_evaluations", "eval_time_s", "peak_rss_mb", "rel_err_vs_brute", "machine")
#: Variants whose records come from full plans (every timing key must be a positive number).
PLAN_VARIANTS: tuple[str, ...] = ("plan", "size", "robot_M", "points_K")
#: The sweeps ``--sweeps`` accepts.
SWEEPS: tuple[str, ...] = ("size", "robot", "points")

#: Paper figures (i7-8750H + RTX 2070 Max-Q, 3-Gaussian robot): (N, guess s, solve s).
PAPER: dict[str, tuple[int, float, float]] = {
    "corridor": (24_000, 0.24, 0.47), "pillars": (49_000, 0.25, 0.45),
    "hall": (243_000, 0.22, 2.12), "stonehenge": (138_000, 0.55, 0.83)}
#: Paper: GPU collision functor vs serial CPU at 50k Gaussians, one robot Gaussian.
PAPER_KERNEL_SPEEDUP = 320.0

SIZE_FULL: tuple[int, ...] = (10_000, 30_000, 100_000, 300_000, 1_000_000)
SIZE_QUICK: tuple[int, ...] = (10_000, 50_000)
ROBOT_FULL: tuple[int, ...] = (1, 3, 6, 12)
ROBOT_QUICK: tuple[int, ...] = (1, 3)
POINTS_FULL: tuple[int, ...] = (20, 40, 80, 160)
POINTS_QUICK: tuple[int, ...] = (20, 40)

#: Brute-force cross-checks in sweeps are skipped above this many (point, robot, env) pairs on
#: the CPU (~12 M pairs / s single-threaded); the ``plan`` scenes are always checked.
BRUTE_PAIR_BUDGET_CPU = 60_000_000


# ----------------------------------------------------------------------------- machine, memory
def cpu_model() -> str:
    """CPU model name (``lscpu``, then /proc/cpuinfo, then :func:`platform.processor`)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5).stdout
        for line in out.splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def machine_info() -> dict[str, Any]:
    """Description of this machine and the library versions; ``summary`` is one line."""
    import warp as wp

    from ..collision import cuda_device_names
    info: dict[str, Any] = {"cpu": cpu_model(), "cores": os.cpu_count() or 0,
                            "platform": platform.platform(), "python": platform.python_version(),
                            "numpy": np.__version__, "warp": getattr(wp, "__version__", "?")}
    try:
        import casadi
        info["casadi"] = casadi.__version__
    except ImportError:  # pragma: no cover - the planner needs it
        info["casadi"] = None
    info["gpus"] = cuda_device_names()
    try:
        info["load_avg"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        info["load_avg"] = None
    gpu = ", ".join(info["gpus"]) if info["gpus"] else "no CUDA GPU"
    info["summary"] = f"{info['cpu']} ({info['cores']} cores); {gpu}"
    return info


def gpu_memory_used_mb(device: str) -> float | None:
    """Device-wide used memory of a CUDA device (total - free, all processes), MiB."""
    try:
        import warp as wp
        d = wp.get_device(device)
        return float(d.total_memory - d.free_memory) / 2**20
    except Exception:  # noqa: BLE001 - informative only
        return None


class PeakMemory:
    """Peak resident set size of this process, resettable per run where Linux allows it.

    Linux: writing ``5`` to ``/proc/self/clear_refs`` resets ``VmHWM`` (the peak), which is then
    read from ``/proc/self/status``. Elsewhere: psutil's current RSS, else ``ru_maxrss`` (a
    process-lifetime peak). :attr:`source` names what was used.
    """

    def __init__(self) -> None:
        self.source = "VmHWM" if self._read_hwm() is not None else (
            "psutil.rss" if self._psutil() is not None else "ru_maxrss")

    @staticmethod
    def _read_hwm() -> float | None:
        try:
            for line in Path("/proc/self/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0
        except (OSError, ValueError, IndexError):
            return None
        return None

    @staticmethod
    def _psutil():
        try:
            import psutil
            return psutil.Process()
        except Exception:  # noqa: BLE001 - psutil is optional
            return None

    def reset(self) -> bool:
        """Start a new peak (Linux only); returns whether the reset worked."""
        try:
            Path("/proc/self/clear_refs").write_text("5")
            return True
        except OSError:
            return False

    def peak_mb(self) -> float:
        """Peak (or, with psutil only, current) RSS in MiB."""
        hwm = self._read_hwm()
        if hwm is not None:
            return hwm
        proc = self._psutil()
        if proc is not None:
            return float(proc.memory_info().rss) / 2**20
        import resource
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return float(rss) / (2**20 if sys.platform == "darwin" else 1024.0)


# ----------------------------------------------------------------------------- small helpers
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


def time_evaluations(overlap, points: np.ndarray, n_calls: int = 20, gradient: bool = True) -> float:
    """Median wall time (s) of one cost (+ gradient) evaluation (see :func:`time_evaluations_stats`)."""
    return time_evaluations_stats(overlap, points, n_calls, gradient)[0]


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


def loglog_slope(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Least-squares slope of log(y) over log(x) (``None`` with fewer than 2 valid points)."""
    pts = [(float(a), float(b)) for a, b in zip(x, y)
           if a is not None and b is not None and a > 0 and b > 0]
    if len(pts) < 2:
        return None
    lx, ly = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(lx, ly, 1)[0])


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


# ----------------------------------------------------------------------------- robots, scenes
def robot_line(m: int, length: float = 1.0, width: float = 0.5,
               sigma: tuple[float, float, float] = (0.17, 0.125, 0.10), span: float = 0.66):
    """A robot of ``m`` equal Gaussians spread over a ``length`` x ``width`` body (base frame).

    Every Gaussian has ANYmal's front/rear standard deviations ``sigma`` (metres), so the work per
    robot Gaussian is the same for every ``m`` and the sweep isolates the dependence on M.
    ``m`` < 4: one row on the body axis; otherwise two rows at y = +-width / 4 (``m`` even).
    Along the body the centres are evenly spaced over ``span`` metres (ANYmal: -0.33 .. 0.33), a
    single column at x = 0. Box: ``length x width x 0.3`` m centred on the base (ANYmal's), so the
    clearance check is the same for every ``m``.
    """
    from ..robot import RobotModel
    if m < 1:
        raise ValueError("m must be >= 1")
    rows = 1 if m < 4 else 2
    if m % rows:
        raise ValueError(f"m = {m}: use 1-3 or an even number")
    cols = m // rows
    xs = np.linspace(-span / 2, span / 2, cols) if cols > 1 else np.zeros(1)
    ys = np.array([-width / 4, width / 4]) if rows == 2 else np.zeros(1)
    means = np.array([[x, y, 0.0] for x in xs for y in ys])
    cov = np.diag(np.square(np.asarray(sigma, dtype=np.float64)))
    return RobotModel(means, np.repeat(cov[None], m, axis=0), np.array([length, width, 0.3]),
                      np.zeros(3), name=f"line{m}")


@dataclass
class FieldScene:
    """A generated pillar field with its fixed query (see :func:`pillar_field`)."""
    scene: Any  # GaussianScene
    start: np.ndarray
    goal: np.ndarray
    tiles: tuple[int, int]
    description: str


_TILE = 3.0  # metres
_SPACING = 0.18  # surface sampling grid, metres (~45 Gaussians / m^2 of surface)
_PILLAR_HEIGHT = 2.0


def _yaw_quats(theta: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(theta / 2), np.zeros_like(theta), np.zeros_like(theta),
                     np.sin(theta / 2)], axis=1)


def _tile_gaussians(i: int, j: int, seed: int) -> tuple[np.ndarray, ...]:
    """Floor Gaussians of tile (i, j) and its pillar: (means, scales, quats, opacities).

    A pure function of (i, j, seed), so a tile looks the same in every field that contains it.
    """
    from ..splat import rotmat_to_quat
    rng = np.random.default_rng([seed, i + 100_000, j + 100_000])
    s = _SPACING
    x0, y0 = i * _TILE, j * _TILE - _TILE / 2
    # floor: flat Gaussians on a jittered grid, normal +z, sunk 2 sigma_n below z = 0
    n = int(round(_TILE / s))
    gx, gy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    k = n * n
    fx = x0 + (gx.ravel() + 0.5 + rng.uniform(-0.25, 0.25, k)) * (_TILE / n)
    fy = y0 + (gy.ravel() + 0.5 + rng.uniform(-0.25, 0.25, k)) * (_TILE / n)
    fs = np.column_stack([rng.uniform(0.25, 0.35, k) * s, rng.uniform(0.25, 0.35, k) * s,
                          rng.uniform(0.003, 0.005, k)])
    fm = np.column_stack([fx, fy, -2.0 * fs[:, 2]])
    fq = _yaw_quats(rng.uniform(0.0, math.pi, k))
    # pillar at the tile centre (jittered), side surface only (2 m tall: the robot never sees a top)
    r = rng.uniform(0.2, 0.35)
    cx = x0 + _TILE / 2 + rng.uniform(-0.3, 0.3)
    cy = y0 + _TILE / 2 + rng.uniform(-0.3, 0.3)
    nphi, nz = max(6, int(round(2 * math.pi * r / s))), int(round(_PILLAR_HEIGHT / s))
    ip, iz = np.meshgrid(np.arange(nphi), np.arange(nz), indexing="ij")
    kp = nphi * nz
    phi = (ip.ravel() + 0.5 + rng.uniform(-0.25, 0.25, kp)) * (2 * math.pi / nphi)
    ps = np.column_stack([rng.uniform(0.25, 0.35, kp) * s, rng.uniform(0.25, 0.35, kp) * s,
                          rng.uniform(0.003, 0.005, kp)])
    ps[:, :2] = np.minimum(ps[:, :2], 0.25 * r)  # keep the flat ellipse's sag small on the cylinder
    z = np.clip((iz.ravel() + 0.5 + rng.uniform(-0.25, 0.25, kp)) * (_PILLAR_HEIGHT / nz),
                2 * ps[:, 0], _PILLAR_HEIGHT - 2 * ps[:, 0])
    nrm = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(kp)])
    tan = np.column_stack([-np.sin(phi), np.cos(phi), np.zeros(kp)])
    up = np.tile([0.0, 0.0, 1.0], (kp, 1))
    rot = np.stack([up, tan, nrm], axis=2)  # columns: local x (vertical), y (around), z (normal)
    pq = rotmat_to_quat(rot)
    rad = r - 2.0 * ps[:, 2]
    pm = np.column_stack([cx + rad * nrm[:, 0], cy + rad * nrm[:, 1], z])
    means = np.vstack([fm, pm])
    scales = np.vstack([fs, ps])
    quats = np.vstack([fq, pq])
    opac = rng.uniform(0.6, 1.0, len(means))
    return means, scales, quats, opac


def field_tiles(n_target: int) -> tuple[int, int]:
    """Tiles (along x, along y) of a pillar field with about ``n_target`` Gaussians.

    At least 8 x 3 tiles (24 x 9 m) so the fixed query and its neighbourhood always fit; ``ny``
    odd so the field is symmetric about y = 0; roughly square beyond that.
    """
    per_tile = sum(len(_tile_gaussians(0, j, 0)[0]) for j in range(-2, 3)) / 5.0
    tiles = max(24.0, n_target / per_tile)
    widest = max(3, int(tiles / 8) - (1 - int(tiles / 8) % 2))  # largest odd ny keeping nx >= 8
    ny = max(3, min(int(round(math.sqrt(tiles))) | 1, widest))
    nx = max(8, int(round(tiles / ny)))
    return nx, ny


def pillar_field(n_target: int, seed: int = 0) -> FieldScene:
    """A floor with one pillar per 3 x 3 m tile, ~``n_target`` Gaussians at a FIXED density.

    Tiles are pure functions of their index, so every field contains the same structure around
    the fixed 18 m query ``(-9, 0) -> (9, 0)`` (yaw 0 both ends, z = 0.55 m): six pillars on the
    line y = 0 block it, the robot weaves between the rows y = 0 and y = +-3 m. Only the area
    (and so N) grows; the local density along the path stays the same.
    """
    from ..scenes import PLANNING_HEIGHT
    from ..splat import GaussianScene
    nx, ny = field_tiles(n_target)
    parts = [_tile_gaussians(i, j, seed) for i in range(-(nx // 2), nx - nx // 2)
             for j in range(-(ny // 2), ny // 2 + 1)]
    means, scales, quats, opac = (np.concatenate([p[q] for p in parts]) for q in range(4))
    scene = GaussianScene(means=means, scales=scales, rotations=quats, opacities=opac,
                          name=f"pillar_field_{nx}x{ny}")
    start = np.array([-9.0, 0.0, PLANNING_HEIGHT, 0.0])
    goal = np.array([9.0, 0.0, PLANNING_HEIGHT, 0.0])
    desc = (f"pillar field {nx} x {ny} tiles of {_TILE:g} m ({nx * _TILE:g} x {ny * _TILE:g} m), "
            f"{len(scene)} Gaussians, surface spacing {_SPACING} m")
    return FieldScene(scene, start, goal, (nx, ny), desc)


# ----------------------------------------------------------------------------- planning runs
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


def _base_record(scene: str, device: str, variant: str, machine: str) -> dict[str, Any]:
    rec: dict[str, Any] = {k: None for k in REQUIRED_KEYS}
    rec.update(scene=scene, device=device, variant=variant, machine=machine)
    return rec


def bench_plan(label: str, gscene, start: np.ndarray, goal: np.ndarray, *, device: str,
               variant: str, machine: str, repeats: int = 3, config=None, robot=None,
               n_eval_calls: int = 20, brute_check: bool | None = None,
               memory: PeakMemory | None = None, extra: dict | None = None,
               log: Callable[[str], None] = print) -> dict[str, Any]:
    """Plan one query ``repeats`` times after a warm-up plan; one record of medians.

    Args:
        label: scene name for the record.
        gscene: the GaussianScene.
        start, goal: (4,) [x, y, z, yaw] poses, map frame.
        device: Warp device (``cpu``, ``cuda:0``).
        variant: record variant (``plan``, ``size``, ``robot_M``, ``points_K``).
        machine: machine summary line.
        repeats: timed plans (medians are reported; per-run values under ``samples``).
        config: FociConfig (default: :func:`default_config` on ``device``).
        robot: RobotModel (default: the configured one, ANYmal).
        n_eval_calls: calls for the per-evaluation median.
        brute_check: cross-check culled vs brute force at the solution; ``None`` = only when
            cheap (:data:`BRUTE_PAIR_BUDGET_CPU` on the CPU, always on CUDA).
        memory: the peak-RSS meter.
        extra: more keys for the record.
    """
    from ..collision import OverlapField
    from ..planner import Planner
    cfg = config or default_config(device)
    memory = memory or PeakMemory()
    rec = _base_record(label, device, variant, machine)
    memory.reset()
    t0 = time.perf_counter()
    planner = Planner(gscene, cfg, robot=robot)
    construct = time.perf_counter() - t0
    rec.update(n_gaussians_input=len(gscene), n_gaussians=len(planner.scene),
               robot_gaussians=planner.robot.n_gaussians, robot=planner.robot.name,
               setup_time_s=float(getattr(planner, "setup_time_s", construct)),
               construct_time_s=construct, grid_build_time_s=planner.overlap.build_time_s,
               grid_cells=int(np.prod(planner.overlap.grid.dims)),
               max_cell_items=planner.overlap.grid.max_cell_items, chunk=planner.overlap.chunk,
               setup_peak_rss_mb=memory.peak_mb(), repeats=repeats, median_of=repeats,
               peak_rss_source=memory.source)
    rec.update(extra or {})
    recorder = SolveRecorder(planner.optimizer)
    t0 = time.perf_counter()
    warm = planner.plan(start, goal)
    rec["warmup_total_s"] = time.perf_counter() - t0
    keys = ("initial_guess_time_s", "solve_time_s", "total_time_s", "ipopt_iterations",
            "cost_evaluations", "eval_total_s", "peak_rss_mb", "attempts", "plan_cpu_s")
    samples: dict[str, list] = {k: [] for k in keys}
    results = []
    for _ in range(max(1, repeats)):
        recorder.clear()
        memory.reset()
        c0 = time.process_time()
        res = planner.plan(start, goal)
        cpu = time.process_time() - c0
        peak = memory.peak_mb()
        results.append(res)
        for k, v in (("initial_guess_time_s", res.initial_guess_time_s),
                     ("solve_time_s", res.solve_time_s), ("total_time_s", res.total_time_s),
                     ("ipopt_iterations", res.ipopt_iterations),
                     ("cost_evaluations", res.cost_evaluations), ("eval_total_s", res.eval_time_s),
                     ("peak_rss_mb", peak), ("attempts", res.attempts), ("plan_cpu_s", cpu)):
            samples[k].append(float(v))
    for k in keys:
        rec[k] = median(samples[k])
    for k in ("ipopt_iterations", "cost_evaluations", "attempts"):
        rec[k] = None if rec[k] is None else float(rec[k])
    last = results[-1]
    rec.update(success=all(r.success for r in results), collision_free=all(r.collision_free for r in results),
               code=last.code, message=last.message, warmup_success=bool(warm.success),
               min_clearance_m=None if not math.isfinite(last.min_clearance_m) else last.min_clearance_m,
               path_length_m=last.path_length_m, duration_s=last.duration_s, samples=samples)
    if device.startswith("cuda"):
        rec["gpu_mem_used_mb"] = gpu_memory_used_mb(device)
    if not recorder.calls:  # failed before the optimiser (guess failed, start occupied, ...)
        log(f"  {label}: no solve ({last.code}: {last.message})")
        return rec
    pts = recorder.last_points()
    rec["k_points"] = int(len(pts))
    rec["h_control"] = int(recorder.calls[-1][2].control.shape[0])
    rec["eval_time_s"], rec["eval_time_min_s"] = time_evaluations_stats(planner.overlap, pts, n_eval_calls)
    if rec["solve_time_s"] and rec["eval_total_s"] is not None:
        rec["eval_fraction"] = rec["eval_total_s"] / rec["solve_time_s"]
    if rec["solve_time_s"] and rec["ipopt_iterations"]:
        rec["solve_time_per_iter_s"] = rec["solve_time_s"] / rec["ipopt_iterations"]
    # brute force over exactly the Gaussians of the culled field (legged robots leave the
    # terrain below collision.step_height out of the cost): this measures the cut alone
    mask = planner.field_mask
    pairs = len(pts) * planner.robot.n_gaussians * int(mask.sum())
    if brute_check is None:
        brute_check = device != "cpu" or pairs <= BRUTE_PAIR_BUDGET_CPU
    if brute_check:
        brute = OverlapField(planner.scene.means[mask], planner.scene.covariances[mask], planner.robot,
                             brute_force=True, device=device)
        err = relative_error(planner.overlap, brute, pts)
        rec.update(rel_err_vs_brute=err["max"], rel_err_value=err["value"],
                   rel_err_grad=err["gradient"], brute_eval_time_s=err["brute_time_s"],
                   cost_at_solution=err["brute_value"])
        del brute
    return rec


def bench_scenes(names: Sequence[str], device: str, repeats: int, machine: str, *,
                 config_path: str | None = None, n_eval_calls: int = 20,
                 memory: PeakMemory | None = None, log: Callable[[str], None] = print) -> list[dict]:
    """Stage 1: every named built-in scene with its default query (variant ``plan``)."""
    from .. import scenes
    out = []
    for name in names:
        t0 = time.perf_counter()
        built = scenes.build(name, seed=0)
        build_s = time.perf_counter() - t0
        paper = PAPER.get(name)
        rec = bench_plan(name, built.scene, built.start, built.goal, device=device, variant="plan",
                         machine=machine, repeats=repeats,
                         config=default_config(device, config_path), n_eval_calls=n_eval_calls,
                         brute_check=True, memory=memory,
                         extra={"scene_build_time_s": build_s,
                                "paper_guess_s": paper[1] if paper else None,
                                "paper_solve_s": paper[2] if paper else None})
        out.append(rec)
        log(_one_line(rec))
    return out


def _one_line(rec: dict) -> str:
    def f(v, fmt="{:.3f}"):
        return "-" if v is None else fmt.format(v)
    return (f"  [{rec['variant']}] {rec['scene']} on {rec['device']}: N={rec['n_gaussians']} "
            f"M={rec['robot_gaussians']} K={rec['k_points']} setup {f(rec.get('setup_time_s'))} s, "
            f"guess {f(rec['initial_guess_time_s'])} s, solve {f(rec['solve_time_s'])} s, "
            f"{f(rec['ipopt_iterations'], '{:.0f}')} it, eval {f(rec['eval_time_s'] and rec['eval_time_s'] * 1e3, '{:.2f}')} ms, "
            f"rel err {f(rec['rel_err_vs_brute'], '{:.1e}')}, ok={rec.get('success')}")


# ----------------------------------------------------------------------------- kernel speed-up
def kernel_points(start: np.ndarray, goal: np.ndarray, k: int = 40) -> np.ndarray:
    """(k, 4) points on the straight start-goal segment, yaw turning by pi/2 along it.

    For the pillars scene this line runs through pillars, so the culled kernel has real work.
    """
    t = np.linspace(0.0, 1.0, k)[:, None]
    pts = (1 - t) * start[None, :] + t * goal[None, :]
    pts[:, 3] = start[3] + t[:, 0] * math.pi / 2
    return pts


def bench_kernel(devices: Sequence[str], machine: str, *, quick: bool = False,
                 n_points: int = 40, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Stage 2: per-evaluation time at 50k Gaussians, ONE robot Gaussian, K = 40 (one record).

    Measures the serial brute-force kernel on the CPU (Warp's CPU backend runs one thread), the
    culled kernel on the CPU and, for every CUDA device in ``devices``, brute force and culled
    there; ratios are against the serial brute-force CPU time.
    """
    from .. import scenes
    from ..collision import OverlapField
    from ..robot import anymal
    built = scenes.build("pillars", seed=0)
    keep = built.scene.opacities >= 0.1
    sc = built.scene.subset(keep)
    a = anymal()
    centre = int(np.argmin(np.linalg.norm(a.means, axis=1)))
    from ..robot import RobotModel
    robot = RobotModel(a.means[centre:centre + 1], a.covariances[centre:centre + 1], a.box_size,
                       a.box_offset, name="anymal-centre")
    pts = kernel_points(built.start, built.goal, n_points)
    rec = _base_record("pillars", ",".join(["cpu", *[d for d in devices if d != "cpu"]]),
                       "kernel_50k", machine)
    rec.update(n_gaussians=len(sc), robot_gaussians=1, k_points=n_points, robot=robot.name)
    times: dict[str, float] = {}
    times_min: dict[str, float] = {}
    values: dict[str, float] = {}
    for dev in ["cpu", *[d for d in devices if d != "cpu"]]:
        for mode in ("brute", "culled"):
            f = OverlapField(sc.means, sc.covariances, robot, brute_force=(mode == "brute"), device=dev)
            slow = dev == "cpu" and mode == "brute"
            n = (3 if quick else 10) if slow else (10 if quick else 50)
            times[f"{mode}_{dev}"], times_min[f"{mode}_{dev}"] = time_evaluations_stats(f, pts, n)
            values[f"{mode}_{dev}"] = f.evaluate(pts)[0]
            if mode == "culled":
                rec[f"culled_{dev}_max_cell_items"] = f.grid.max_cell_items
            del f
    ref = times["brute_cpu"]
    for key, t in times.items():
        rec[f"{key}_eval_s"] = t
        rec[f"speedup_{key}"] = ref / t
    rec["eval_times_s"] = times
    rec["eval_times_min_s"] = times_min
    rec["cost_values"] = values
    rec["eval_time_s"] = min(v for k, v in times.items() if k.startswith("culled"))
    rec["rel_err_vs_brute"] = max(abs(values[f"culled_{d}"] - values[f"brute_{d}"]) / abs(values[f"brute_{d}"])
                                  for d in ["cpu", *[d for d in devices if d != "cpu"]])
    rec["paper_speedup"] = PAPER_KERNEL_SPEEDUP
    cuda = [d for d in devices if d != "cpu"]
    rec["gpu_speedup"] = max((rec[f"speedup_culled_{d}"] for d in cuda), default=None)
    rec["repeats"] = rec["median_of"] = None
    log("  [kernel_50k] " + ", ".join(f"{k} {v * 1e3:.3f} ms (x{ref / v:.1f})" for k, v in times.items()))
    return rec


# ----------------------------------------------------------------------------- sweeps
def bench_size(device: str, sizes: Sequence[int], repeats: int, machine: str, *,
               config_path: str | None = None, n_eval_calls: int = 20,
               memory: PeakMemory | None = None, log: Callable[[str], None] = print) -> list[dict]:
    """Size sweep (variant ``size``): pillar fields of growing area at fixed density."""
    out = []
    for n in sizes:
        t0 = time.perf_counter()
        fs = pillar_field(n)
        build_s = time.perf_counter() - t0
        rec = bench_plan("pillar_field", fs.scene, fs.start, fs.goal, device=device, variant="size",
                         machine=machine, repeats=repeats, config=default_config(device, config_path),
                         n_eval_calls=n_eval_calls, memory=memory,
                         extra={"n_target": n, "tiles": list(fs.tiles), "scene_build_time_s": build_s,
                                "description": fs.description})
        out.append(rec)
        log(_one_line(rec))
    return out


def bench_robot(device: str, ms: Sequence[int], repeats: int, machine: str, *,
                config_path: str | None = None, n_eval_calls: int = 20,
                memory: PeakMemory | None = None, log: Callable[[str], None] = print) -> list[dict]:
    """Robot sweep (variant ``robot_M``): :func:`robot_line` robots on the pillars scene."""
    from .. import scenes
    built = scenes.build("pillars", seed=0)
    out = []
    for m in ms:
        rec = bench_plan("pillars", built.scene, built.start, built.goal, device=device,
                         variant="robot_M", machine=machine, repeats=repeats,
                         config=default_config(device, config_path), robot=robot_line(m),
                         n_eval_calls=n_eval_calls, memory=memory)
        out.append(rec)
        log(_one_line(rec))
    return out


def bench_points(device: str, ks: Sequence[int], repeats: int, machine: str, *,
                 config_path: str | None = None, n_eval_calls: int = 20,
                 memory: PeakMemory | None = None, log: Callable[[str], None] = print) -> list[dict]:
    """Points sweep (variant ``points_K``): ``trajectory.samples = K`` on the pillars scene."""
    from .. import scenes
    built = scenes.build("pillars", seed=0)
    out = []
    for k in ks:
        rec = bench_plan("pillars", built.scene, built.start, built.goal, device=device,
                         variant="points_K", machine=machine, repeats=repeats,
                         config=default_config(device, config_path, {"trajectory.samples": int(k)}),
                         n_eval_calls=n_eval_calls, memory=memory, extra={"k_requested": int(k)})
        out.append(rec)
        log(_one_line(rec))
    return out


# ----------------------------------------------------------------------------- profiling
_TIMING_LINE = re.compile(r"^\s*([A-Za-z][A-Za-z0-9 ]*?)\.*:\s+([0-9.]+) \(sys:\s+([0-9.]+) wall:\s+([0-9.]+)\)")


def parse_ipopt_timing(text: str) -> dict[str, dict[str, float]]:
    """IPOPT's ``print_timing_statistics`` block: ``{name: {"cpu": s, "sys": s, "wall": s}}``.

    ``text`` may hold several solves; the last value of each name wins.
    """
    out: dict[str, dict[str, float]] = {}
    for line in text.splitlines():
        m = _TIMING_LINE.match(line)
        if m:
            out[m.group(1).strip()] = {"cpu": float(m.group(2)), "sys": float(m.group(3)),
                                       "wall": float(m.group(4))}
    return out


@contextlib.contextmanager
def capture_fd_stdout() -> Iterator[list[str]]:
    """Capture what native code (IPOPT) writes to file descriptor 1; the text lands in the list."""
    box: list[str] = []
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 1)
        try:
            yield box
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
            tmp.seek(0)
            box.append(tmp.read().decode(errors="replace"))


@contextlib.contextmanager
def ipopt_timing_solvers(print_level: int = 3) -> Iterator[list]:
    """While active, ``casadi.nlpsol`` builds IPOPT solvers that print timing statistics.

    Yields the list of solver Functions built meanwhile (for their ``stats()``). The optimiser
    looks ``nlpsol`` up on the casadi module at build time, so nothing in it changes.
    """
    import casadi as ca
    orig = ca.nlpsol
    built: list = []

    def patched(name, plugin, nlp, opts=None, *rest):
        opts = dict(opts or {})
        if plugin == "ipopt":
            opts["ipopt.print_timing_statistics"] = "yes"
            opts["ipopt.print_level"] = max(int(opts.get("ipopt.print_level", 0)), print_level)
        solver = orig(name, plugin, nlp, opts, *rest)
        built.append(solver)
        return solver

    ca.nlpsol = patched
    try:
        yield built
    finally:
        ca.nlpsol = orig


def launch_only_time(overlap, points: np.ndarray, n_calls: int = 20) -> float | None:
    """Minimum time of the bare kernel launch + synchronise (no host copies), or ``None``."""
    try:
        return overlap.launch_time(points, n_calls)
    except Exception:  # noqa: BLE001 - the figure is optional
        return None


PROFILE_EXPERIMENTS: tuple[tuple[str, dict], ...] = (
    ("baseline (config)", {}),
    ("L-BFGS history 5", {"ipopt.limited_memory_max_history": 5}),
    ("L-BFGS history 10", {"ipopt.limited_memory_max_history": 10}),
    ("mu_strategy monotone", {"ipopt.mu_strategy": "monotone"}),
    ("max_iter 1 (fixed cost)", {"ipopt.max_iter": 1}),
)


def profile_solve(scene_name: str, device: str, machine: str, *, repeats: int = 3,
                  config_path: str | None = None, experiments: bool = True,
                  log: Callable[[str], None] = print) -> dict[str, Any]:
    """Where one scene's solve time goes (variant ``profile``).

    Builds the planner with IPOPT timing statistics on (print level 3, output captured), plans
    once to warm up, then ``repeats`` times; reports per solve and per iteration: IPOPT wall
    time, time inside ``OverlapField.evaluate`` (its ``stats.time_s``), the rest of the objective
    evaluations (CasADi MX + Python callback glue), constraint evaluations, and IPOPT's own work
    (linear solves, barrier updates, line search). With ``experiments`` the last solve is
    replayed with a few IPOPT options changed (same overlap field, same initial guess).
    """
    from .. import scenes
    from ..planner import Planner
    built = scenes.build(scene_name, seed=0)
    cfg = default_config(device, config_path)
    rec = _base_record(scene_name, device, "profile", machine)
    with ipopt_timing_solvers() as solvers:
        planner = Planner(built.scene, cfg)
        recorder = SolveRecorder(planner.optimizer)
        with capture_fd_stdout():
            planner.plan(built.start, built.goal)  # warm-up: compile, build the solver
        rows = []
        for _ in range(max(1, repeats)):
            recorder.clear()
            ov0 = planner.overlap.stats.time_s
            with capture_fd_stdout() as out:
                res = planner.plan(built.start, built.goal)
            text = out[0] if out else ""
            timing = parse_ipopt_timing(text)
            st = solvers[-1].stats() if solvers else {}
            sol = recorder.calls[-1][2] if recorder.calls else None
            wall = sum(c[2].solve_time_s for c in recorder.calls)
            ov = planner.overlap.stats.time_s - ov0
            # CasADi's timers cover the last solve only; scale to all attempts if several
            f_s = float(st.get("t_wall_nlp_f", 0.0)) + float(st.get("t_wall_nlp_grad_f", 0.0))
            g_s = float(st.get("t_wall_nlp_g", 0.0)) + float(st.get("t_wall_nlp_jac_g", 0.0))
            cb_s = float(st.get("t_wall_callback_fun", 0.0))  # IPOPT iteration callback (cancel check)
            last_wall = sol.solve_time_s if sol else wall
            last_ov = sol.eval_time_s if sol else ov
            its = sol.iterations if sol else 0
            rows.append({
                "attempts": len(recorder.calls), "iterations": its, "solve_wall_s": last_wall,
                "overlap_s": last_ov, "objective_glue_s": max(f_s - last_ov, 0.0),
                "constraints_s": g_s, "iteration_callback_s": cb_s,
                "ipopt_internal_s": max(last_wall - f_s - g_s - cb_s, 0.0),
                "n_call_callback_fun": st.get("n_call_callback_fun"),
                "n_call_nlp_f": st.get("n_call_nlp_f"), "n_call_nlp_grad_f": st.get("n_call_nlp_grad_f"),
                "n_call_nlp_g": st.get("n_call_nlp_g"), "n_call_nlp_jac_g": st.get("n_call_nlp_jac_g"),
                "cost_evaluations": sol.cost_evaluations if sol else None,
                "ipopt_timing": timing, "plan_total_s": res.total_time_s,
                "plan_guess_s": res.initial_guess_time_s, "plan_success": bool(res.success),
                "plan_solve_s": res.solve_time_s})
    best = sorted(rows, key=lambda r: r["solve_wall_s"])[len(rows) // 2]  # the median solve
    its = max(best["iterations"], 1)
    per_iter = {k.replace("_s", "_per_iter_s"): best[k] / its
                for k in ("solve_wall_s", "overlap_s", "objective_glue_s", "constraints_s",
                          "iteration_callback_s", "ipopt_internal_s")}
    tm = best["ipopt_timing"]

    def wall(name: str) -> float | None:
        return tm[name]["wall"] if name in tm else None

    rec.update(n_gaussians=len(planner.scene), robot_gaussians=planner.robot.n_gaussians,
               repeats=repeats, median_of=repeats, initial_guess_time_s=best["plan_guess_s"],
               solve_time_s=best["solve_wall_s"], total_time_s=best["plan_total_s"],
               ipopt_iterations=float(best["iterations"]), cost_evaluations=best["cost_evaluations"],
               success=best["plan_success"], breakdown=best, per_iteration=per_iter, runs=rows,
               ipopt_linear_solves_s=wall("PDSystemSolverTotal"),
               ipopt_backsolve_s=wall("LinearSystemBackSolve"),
               ipopt_update_barrier_s=wall("UpdateBarrierParameter"),
               ipopt_line_search_s=wall("ComputeAcceptableTrialPoint"),
               ipopt_function_evals_s=wall("Function Evaluations"),
               ipopt_overall_s=wall("OverallAlgorithm"),
               ipopt_overall_cpu_s=tm.get("OverallAlgorithm", {}).get("cpu"))
    if recorder.calls:
        args, kwargs, sol = recorder.calls[-1]
        pts = recorder.last_points()
        rec["k_points"] = len(pts)
        rec["h_control"] = sol.control.shape[0]
        rec["eval_time_s"], rec["eval_time_min_s"] = time_evaluations_stats(planner.overlap, pts, 20)
        rec["launch_only_time_s"] = launch_only_time(planner.overlap, pts, 20)
        rec["peak_rss_mb"] = PeakMemory().peak_mb()
        if experiments:
            rec["experiments"] = _profile_experiments(planner, cfg, args, kwargs, log)
    log(format_profile(rec))
    return rec


def _profile_experiments(planner, cfg, args: tuple, kwargs: dict,
                         log: Callable[[str], None]) -> list[dict]:
    """Replay one solve with IPOPT options changed; median of 3 solves each (solver built once)."""
    from ..optimizer import TrajectoryOptimizer
    out = []
    for label, opts in PROFILE_EXPERIMENTS:
        c = cfg.updated(opts)
        opt = TrajectoryOptimizer(planner.overlap, c)
        sols = [opt.solve(*args, **kwargs) for _ in range(3)]
        sols.sort(key=lambda s: s.solve_time_s)
        s = sols[1]
        out.append({"label": label, "options": opts, "iterations": s.iterations,
                    "solve_time_s": s.solve_time_s, "overlap_s": s.eval_time_s,
                    "non_overlap_per_iter_s": (s.solve_time_s - s.eval_time_s) / max(s.iterations, 1),
                    "status": s.status, "success": bool(s.success),
                    "collision_cost": s.objective.get("collision")})
    return out


def format_profile(rec: dict) -> str:
    """Markdown tables of a ``profile`` record."""
    b = rec.get("breakdown") or {}
    if not b:
        return "(no profile)"
    w = b["solve_wall_s"] or 1e-12
    its = b["iterations"]
    lines = [f"Profile of one `{rec['scene']}` solve on `{rec['device']}` (N = {rec['n_gaussians']}, "
             f"K = {rec.get('k_points')}, H = {rec.get('h_control')}; median of {rec['repeats']} "
             f"solves, {its} IPOPT iterations, {b['cost_evaluations']} overlap evaluations):", "",
             "| part | total ms | per iteration ms | share |", "|---|---:|---:|---:|"]
    for label, key in (("IPOPT solve (wall)", "solve_wall_s"),
                       ("overlap evaluations (`OverlapField.evaluate`)", "overlap_s"),
                       ("objective glue (CasADi MX jerk/goal terms + Python callback)", "objective_glue_s"),
                       ("constraints + Jacobian (CasADi MX)", "constraints_s"),
                       ("IPOPT iteration callback (Python, cancel check)", "iteration_callback_s"),
                       ("IPOPT itself (linear algebra, barrier, line search)", "ipopt_internal_s")):
        v = b[key]
        lines.append(f"| {label} | {v * 1e3:.1f} | {v / max(its, 1) * 1e3:.2f} | {v / w:.0%} |")
    tm = b.get("ipopt_timing") or {}
    if tm:
        lines += ["", "IPOPT's own timing statistics (wall ms) of that solve:", "",
                  "| IPOPT timer | wall ms | cpu ms |", "|---|---:|---:|"]
        for name in ("OverallAlgorithm", "UpdateBarrierParameter", "ComputeSearchDirection",
                     "ComputeAcceptableTrialPoint", "CheckConvergence", "PDSystemSolverTotal",
                     "StdAugSystemSolverMultiSolve", "LinearSystemBackSolve",
                     "LinearSystemFactorization", "Function Evaluations", "Objective function",
                     "Objective function gradient", "Inequality constraint Jacobian"):
            if name in tm:
                lines.append(f"| {name} | {tm[name]['wall'] * 1e3:.1f} | {tm[name]['cpu'] * 1e3:.1f} |")
    ev, lo = rec.get("eval_time_min_s"), rec.get("launch_only_time_s")
    if ev:
        lines += ["", f"One evaluation (min of 20): {ev * 1e3:.3f} ms through `OverlapField.evaluate`"
                  + (f", {lo * 1e3:.3f} ms for the bare launch + synchronise (host glue: copy-in, "
                     f"two zeroings, two copy-backs: {(ev - lo) * 1e3:.3f} ms)" if lo else "") + "."]
    ex = rec.get("experiments")
    if ex:
        lines += ["", "Replays of the same solve with IPOPT options changed (median of 3):", "",
                  "| variant | iterations | solve ms | overlap ms | non-overlap ms / iteration | status |",
                  "|---|---:|---:|---:|---:|---|"]
        for e in ex:
            lines.append(f"| {e['label']} | {e['iterations']} | {e['solve_time_s'] * 1e3:.1f} | "
                         f"{e['overlap_s'] * 1e3:.1f} | {e['non_overlap_per_iter_s'] * 1e3:.2f} | {e['status']} |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- validation
def _is_pos(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def validate_runs(runs: Sequence[dict]) -> list[str]:
    """Schema problems of a run list (empty when fine).

    Every record has :data:`REQUIRED_KEYS`; plan-like records (:data:`PLAN_VARIANTS`) have
    finite positive counts and times (``rel_err_vs_brute`` null or finite >= 0); the kernel
    record has a positive ``eval_time_s`` and brute-force CPU time.
    """
    errors = []
    for i, r in enumerate(runs):
        tag = f"run {i} ({r.get('variant')}/{r.get('scene')}/{r.get('device')})"
        missing = [k for k in REQUIRED_KEYS if k not in r]
        if missing:
            errors.append(f"{tag}: missing {missing}")
            continue
        if r["variant"] in PLAN_VARIANTS:
            for k in ("n_gaussians", "robot_gaussians", "k_points", "initial_guess_time_s",
                      "solve_time_s", "total_time_s", "ipopt_iterations", "cost_evaluations",
                      "eval_time_s", "peak_rss_mb"):
                if not _is_pos(r[k]):
                    errors.append(f"{tag}: {k} = {r[k]!r} is not a finite positive number")
        elif r["variant"] in ("kernel_50k", "profile"):
            for k in ("n_gaussians", "robot_gaussians", "eval_time_s"):
                if not _is_pos(r[k]):
                    errors.append(f"{tag}: {k} = {r[k]!r} is not a finite positive number")
        else:
            errors.append(f"{tag}: unknown variant")
        e = r["rel_err_vs_brute"]
        if e is not None and not (isinstance(e, (int, float)) and math.isfinite(e) and e >= 0):
            errors.append(f"{tag}: rel_err_vs_brute = {e!r}")
    return errors


# ----------------------------------------------------------------------------- report
def _f(v: Any, fmt: str = "{:.3f}") -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def _ms(v: Any) -> str:
    return _f(None if v is None else v * 1e3, "{:.2f}")


def _eval_t(r: dict) -> float | None:
    """Per-evaluation time for scaling checks: the min of the timed calls where recorded."""
    return r.get("eval_time_min_s") or r.get("eval_time_s")


def evaluate_targets(runs: Sequence[dict]) -> list[dict[str, Any]]:
    """The project's performance targets against these runs: ``[{target, measured, met}]``.

    ``met`` is ``None`` where nothing was measured for a target.
    """
    out: list[dict[str, Any]] = []
    plans = [r for r in runs if r["variant"] == "plan"]

    def gs(r: dict) -> float | None:
        a, b = r.get("initial_guess_time_s"), r.get("solve_time_s")
        return None if a is None or b is None else a + b

    def add(target: str, measured: str, met: bool | None) -> None:
        out.append({"target": target, "measured": measured, "met": met})

    for dev_kind, limits in (("cpu", {"pillars": 1.0, "hall": 3.0}),
                             ("cuda", {"corridor": 0.05, "pillars": 0.05, "hall": 0.15})):
        for scene, lim in limits.items():
            rs = [r for r in plans if r["scene"] == scene and r["device"].startswith(dev_kind)]
            label = f"{scene}: guess + solve <= {lim:g} s on {'this CPU' if dev_kind == 'cpu' else 'the GPU'}"
            if not rs:
                add(label, "not run", None)
                continue
            for r in rs:
                v = gs(r)
                ok = v is not None and v <= lim and bool(r.get("success"))
                add(label + f" ({r['device']})", f"{_f(v)} s" + ("" if r.get("success") else " (plan failed)"), ok)
    guesses = [r for r in plans if r["device"] == "cpu"]
    if guesses:
        worst = max(guesses, key=lambda r: r["initial_guess_time_s"] or 0)
        add("initial guess <= 0.1 s on every scene (CPU)",
            f"max {_f(worst['initial_guess_time_s'])} s ({worst['scene']})",
            all((r["initial_guess_time_s"] or 1e9) <= 0.1 for r in guesses))
    errs = [r for r in plans if r.get("rel_err_vs_brute") is not None]
    if errs:
        worst = max(errs, key=lambda r: r["rel_err_vs_brute"])
        add("culled vs brute force within 1e-4 relative on every scene (value and gradient)",
            f"max {worst['rel_err_vs_brute']:.1e} ({worst['scene']}, {worst['device']})",
            all(r["rel_err_vs_brute"] <= 1e-4 for r in errs))
    for r in runs:
        if r["variant"] == "kernel_50k":
            g = r.get("gpu_speedup")
            add("kernel at 50k, M = 1: GPU culled >= 300x serial brute-force CPU",
                "no CUDA device in this run" if g is None else f"{g:.0f}x", None if g is None else g >= 300)
    for variant, key, what in (("robot_M", "robot_gaussians", "M"), ("points_K", "k_points", "K")):
        for dev in sorted({r["device"] for r in runs if r["variant"] == variant}):
            rs = sorted([r for r in runs if r["variant"] == variant and r["device"] == dev],
                        key=lambda r: r[key] or 0)
            s_eval = loglog_slope([r[key] for r in rs], [_eval_t(r) for r in rs])
            s_iter = loglog_slope([r[key] for r in rs], [r.get("solve_time_per_iter_s") for r in rs])
            if s_eval is None:
                continue
            add(f"time linear or better in {what} ({dev}): log-log slope of per-eval time (min of calls) <= 1.1",
                f"per-eval slope {s_eval:.2f}, solve-per-iteration slope {_f(s_iter, '{:.2f}')}",
                s_eval <= 1.1)
    for dev in sorted({r["device"] for r in runs if r["variant"] == "size"}):
        rs = sorted([r for r in runs if r["variant"] == "size" and r["device"] == dev],
                    key=lambda r: r["n_gaussians"] or 0)
        ev = [_eval_t(r) for r in rs]
        s_eval = loglog_slope([r["n_gaussians"] for r in rs], ev)
        s_iter = loglog_slope([r["n_gaussians"] for r in rs], [r.get("solve_time_per_iter_s") for r in rs])
        if s_eval is None:
            continue
        ratio = max(ev) / min(ev)
        add(f"flat in N at fixed density ({dev}): per-eval time (min of calls) max/min <= 1.5 over "
            f"{rs[0]['n_gaussians']}..{rs[-1]['n_gaussians']}",
            f"max/min {ratio:.2f}, slope {s_eval:.3f}; solve-per-iteration slope {_f(s_iter, '{:.3f}')}",
            ratio <= 1.5)
    return out


def markdown_report(runs: Sequence[dict], machine: dict, *, command: str = "",
                    notes: Sequence[str] = ()) -> str:
    """The markdown report of a bench run (machine, tables, targets)."""
    L: list[str] = ["# foci bench report", "",
                    f"Machine: **{machine['summary']}**; {machine['platform']}; Python {machine['python']}, "
                    f"numpy {machine['numpy']}, Warp {machine['warp']}, CasADi {machine.get('casadi')}.", ""]
    if command:
        L += [f"Command: `{command}`", ""]
    if machine.get("load_avg"):
        L += [f"Load average (1/5/15 min) at the start: {machine['load_avg']}"
              + (f", at the end: {machine['load_avg_end']}" if machine.get("load_avg_end") else "")
              + f" on {machine['cores']} cores.", ""]
    L += ["Times are medians over the repeats after one warm-up plan (kernels compiled, solver "
          "built); the machine may be shared, so single figures are noisy. `per-eval` is the "
          "median wall time of one cost + gradient evaluation at the solution's K points "
          "(`min` columns: the fastest of those calls, the better uncontended estimate).", ""]
    for n in notes:
        L.append(f"- note: {n}")
    if notes:
        L.append("")
    plans = [r for r in runs if r["variant"] == "plan"]
    if plans:
        L += ["## Scenes (default queries)", "",
              "| scene | device | N | M | K | setup s | guess s | solve s | guess+solve s | paper guess / solve s "
              "| plan CPU s | iters | evals | per-eval ms | eval share | rel. err vs brute | peak RSS MB | success |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---|"]
        for r in plans:
            gs = None if r["solve_time_s"] is None else (r["initial_guess_time_s"] or 0) + r["solve_time_s"]
            paper = (f"{r['paper_guess_s']:.2f} / {r['paper_solve_s']:.2f}" if r.get("paper_guess_s") else "–")
            L.append(f"| {r['scene']} | {r['device']} | {r['n_gaussians']} | {r['robot_gaussians']} | "
                     f"{_f(r['k_points'], '{}')} | {_f(r.get('setup_time_s'), '{:.2f}')} | "
                     f"{_f(r['initial_guess_time_s'], '{:.4f}')} | {_f(r['solve_time_s'])} | {_f(gs)} | {paper} | "
                     f"{_f(r.get('plan_cpu_s'))} | {_f(r['ipopt_iterations'], '{:.0f}')} | {_f(r['cost_evaluations'], '{:.0f}')} | "
                     f"{_ms(r['eval_time_s'])} | {_f(r.get('eval_fraction'), '{:.0%}')} | "
                     f"{_f(r['rel_err_vs_brute'], '{:.1e}')} | {_f(r['peak_rss_mb'], '{:.0f}')} | "
                     f"{r.get('success')} |")
        L.append("")
    for r in runs:
        if r["variant"] != "kernel_50k":
            continue
        L += [f"## Kernel at 50k Gaussians (N = {r['n_gaussians']}, M = 1, K = {r['k_points']})", "",
              "| kernel | device | per-eval ms (median) | min ms | speed-up vs serial brute-force CPU (median / min) |",
              "|---|---|---:|---:|---:|"]
        tmin = r.get("eval_times_min_s") or {}
        for key, t in r["eval_times_s"].items():
            mode, dev = key.split("_", 1)
            m = tmin.get(key)
            L.append(f"| {mode} | {dev} | {t * 1e3:.3f} | {_ms(m)} | {r['eval_times_s']['brute_cpu'] / t:.1f}x"
                     + (f" / {tmin['brute_cpu'] / m:.1f}x" if m and tmin.get("brute_cpu") else "") + " |")
        L += ["", f"Paper: GPU functor {PAPER_KERNEL_SPEEDUP:.0f}x the serial CPU one; target >= 300x. "
              f"Culled vs brute-force value: max relative difference {r['rel_err_vs_brute']:.1e}.", ""]
    for variant, title, key, label in (("size", "Size sweep (fixed density, fixed 18 m query)", "n_gaussians", "N"),
                                       ("robot_M", "Robot sweep (pillars)", "robot_gaussians", "M"),
                                       ("points_K", "Points sweep (pillars)", "k_points", "K")):
        rs = [r for r in runs if r["variant"] == variant]
        if not rs:
            continue
        L += [f"## {title}", "",
              f"| {label} | device | N | M | K | setup s | per-eval ms | min ms | solve s | iters | solve / iter ms "
              "| guess s | rel. err | success |", "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
        for r in sorted(rs, key=lambda r: (r["device"], r[key] or 0)):
            L.append(f"| {r[key]} | {r['device']} | {r['n_gaussians']} | {r['robot_gaussians']} | "
                     f"{_f(r['k_points'], '{}')} | {_f(r.get('setup_time_s'), '{:.2f}')} | "
                     f"{_ms(r['eval_time_s'])} | {_ms(r.get('eval_time_min_s'))} | {_f(r['solve_time_s'])} | "
                     f"{_f(r['ipopt_iterations'], '{:.0f}')} | {_ms(r.get('solve_time_per_iter_s'))} | {_f(r['initial_guess_time_s'], '{:.4f}')} | "
                     f"{_f(r['rel_err_vs_brute'], '{:.1e}')} | {r.get('success')} |")
        L.append("")
    for r in runs:
        if r["variant"] == "profile":
            L += ["## Profile", "", format_profile(r), ""]
    targets = evaluate_targets(runs)
    if targets:
        L += ["## Targets", "", "| target | measured | met |", "|---|---|---|"]
        for t in targets:
            met = "n/a" if t["met"] is None else ("met" if t["met"] else "**not met**")
            L.append(f"| {t['target']} | {t['measured']} | {met} |")
        L.append("")
    return "\n".join(L)


def plot_sweeps(runs: Sequence[dict], out_dir: str | Path) -> tuple[list[Path], str | None]:
    """``time_vs_N.png``, ``time_vs_M.png``, ``time_vs_K.png`` in ``out_dir`` (small PNGs).

    Returns (written paths, a note when matplotlib is missing).
    """
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except Exception as exc:  # noqa: BLE001 - optional
        return [], f"plots skipped: matplotlib unavailable ({exc.__class__.__name__})"
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for variant, key, xlabel, fname in (("size", "n_gaussians", "N (Gaussians)", "time_vs_N.png"),
                                        ("robot_M", "robot_gaussians", "M (robot Gaussians)", "time_vs_M.png"),
                                        ("points_K", "k_points", "K (collision samples)", "time_vs_K.png")):
        rs = [r for r in runs if r["variant"] == variant and r["eval_time_s"]]
        if not rs:
            continue
        fig, axes = plt.subplots(1, 3 if variant == "size" else 2, figsize=(9 if variant == "size" else 6.5, 2.8))
        panels = [("eval_time_s", "per-eval ms", 1e3), ("solve_time_s", "solve s", 1.0)]
        if variant == "size":
            panels.append(("setup_time_s", "setup s", 1.0))
        from matplotlib.ticker import FuncFormatter, NullFormatter
        for ax, (k, yl, scale) in zip(axes, panels):
            ys_all = []
            for dev in sorted({r["device"] for r in rs}):
                d = sorted([r for r in rs if r["device"] == dev], key=lambda r: r[key])
                xs = [r[key] for r in d]
                ys = [(r.get(k) or np.nan) * scale for r in d]
                ys_all += [y for y in ys if np.isfinite(y) and y > 0]
                ax.plot(xs, ys, "o-", label=dev)
                if k == "eval_time_s" and np.isfinite(ys[0]):  # the expected scaling
                    ref = [ys[0]] * len(xs) if variant == "size" else [ys[0] * x / xs[0] for x in xs]
                    ax.plot(xs, ref, "--", color="grey", lw=0.8,
                            label="flat" if variant == "size" else "linear")
                    ys_all += ref
            ax.set_xscale("log")
            ax.set_yscale("log")
            if ys_all:  # at least a factor 16 on the axis, so noise does not look like a trend
                lo, hi = min(ys_all), max(ys_all)
                c = math.sqrt(lo * hi)
                ax.set_ylim(min(lo, c / 4) * 0.9, max(hi, c * 4) * 1.1)
            for axis in (ax.xaxis, ax.yaxis):
                axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
                axis.set_minor_formatter(NullFormatter())
            ax.set_xlabel(xlabel, fontsize=8)
            ax.set_ylabel(yl, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
        fig.suptitle(f"{variant}: {rs[0]['machine']}", fontsize=7)
        fig.tight_layout()
        p = out_dir / fname
        fig.savefig(p, dpi=80)
        plt.close(fig)
        written.append(p)
    return written, None


# ----------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    """The ``foci bench`` argument parser."""
    p = argparse.ArgumentParser(prog="foci bench", description=__doc__.split("\n")[0])
    p.add_argument("--scenes", nargs="+", default=None, help="built-in scenes (default: corridor pillars hall)")
    p.add_argument("--devices", nargs="+", default=["cpu", "cuda"], help="Warp devices (cuda skipped if absent)")
    p.add_argument("--repeats", type=int, default=None,
                   help="timed plans per scene after the warm-up (default 3; 1 with --quick; sweeps use min(repeats, 2))")
    p.add_argument("--json", help="write the run records here")
    p.add_argument("--report", help="write DIR/benchmarks.md and the PNG plots here")
    p.add_argument("--quick", action="store_true", help="corridor only, 1 repeat, small sweeps (< 60 s on a laptop CPU)")
    p.add_argument("--sweeps", default=None,
                   help="comma list from size,robot,points; 'none' for no sweeps (default: all)")
    p.add_argument("--skip-plan", action="store_true", help="skip the scene benchmarks")
    p.add_argument("--skip-kernel", action="store_true", help="skip the 50k kernel speed-up")
    p.add_argument("--profile", nargs="?", const="pillars", default=None, metavar="SCENE",
                   help="profile one scene's solve (default scene: pillars)")
    p.add_argument("--sizes", type=lambda s: [int(float(v)) for v in s.split(",")], default=None,
                   help="comma list of N for the size sweep (overrides the default)")
    p.add_argument("--config", help="planner parameter YAML (default: config/planner.yaml)")
    return p


def resolve_devices(requested: Sequence[str]) -> tuple[list[str], list[str]]:
    """Warp device names for the requested ones, and notes on those skipped."""
    from ..collision import resolve_device
    devices, notes = [], []
    for d in requested:
        try:
            name = resolve_device(d)
        except RuntimeError as exc:
            notes.append(f"skipping device '{d}': {exc}")
            continue
        if name not in devices:
            devices.append(name)
    return devices, notes


def bench_cli(argv: Sequence[str] | None = None) -> int:
    """``foci bench ...``: run the stages, print the report, write JSON / markdown / plots.

    Returns 0 when the records pass :func:`validate_runs`, 1 otherwise, 2 on bad arguments.
    """
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    if args.repeats is not None and args.repeats < 1:
        print("foci bench: --repeats must be >= 1", file=sys.stderr)
        return 2
    t_start = time.perf_counter()
    quick = args.quick
    scene_names = args.scenes or (["corridor"] if quick else ["corridor", "pillars", "hall"])
    repeats = args.repeats or (1 if quick else 3)
    if args.sweeps is None:
        sweeps = list(SWEEPS)
    elif args.sweeps.strip().lower() in ("", "none"):
        sweeps = []
    else:
        sweeps = [s.strip() for s in args.sweeps.split(",") if s.strip()]
        bad = [s for s in sweeps if s not in SWEEPS]
        if bad:
            print(f"foci bench: unknown sweep(s) {bad}; choose from {','.join(SWEEPS)}", file=sys.stderr)
            return 2
    devices, notes = resolve_devices(args.devices)
    for n in notes:
        print(f"bench: note: {n}")
    if not devices:
        print("foci bench: no usable device", file=sys.stderr)
        return 2
    machine = machine_info()
    msum = machine["summary"]
    print(f"bench: machine {msum}; devices {', '.join(devices)}; repeats {repeats}"
          f"{' (quick)' if quick else ''}")
    memory = PeakMemory()
    n_eval = 5 if quick else 20
    sweep_repeats = 1 if quick else min(repeats, 2)
    runs: list[dict] = []

    def stage(title: str, fn: Callable[[], Any]) -> None:
        """Run one stage; a missing optional package skips it with a note instead of failing."""
        print(f"bench: {title}")
        try:
            got = fn()
        except ImportError as exc:
            notes.append(f"{title} skipped: {exc}")
            print(f"bench: note: {title} skipped: {exc}")
            return
        runs.extend(got if isinstance(got, list) else [got])

    if not args.skip_kernel:
        stage("kernel speed-up at 50k Gaussians, one robot Gaussian, K = 40",
              lambda: bench_kernel(devices, msum, quick=quick))
    for dev in devices:
        kw = dict(config_path=args.config, n_eval_calls=n_eval, memory=memory)
        if not args.skip_plan:
            stage(f"scenes {' '.join(scene_names)} on {dev}",
                  lambda: bench_scenes(scene_names, dev, repeats, msum, **kw))
        if "size" in sweeps:
            sizes = args.sizes or (SIZE_QUICK if quick else SIZE_FULL)
            stage(f"size sweep on {dev}: N ~ {list(sizes)}",
                  lambda: bench_size(dev, sizes, sweep_repeats, msum, **kw))
        if "robot" in sweeps:
            stage(f"robot sweep on {dev}",
                  lambda: bench_robot(dev, ROBOT_QUICK if quick else ROBOT_FULL, sweep_repeats, msum, **kw))
        if "points" in sweeps:
            stage(f"points sweep on {dev}",
                  lambda: bench_points(dev, POINTS_QUICK if quick else POINTS_FULL, sweep_repeats, msum, **kw))
        if args.profile:
            stage(f"profile of {args.profile} on {dev}",
                  lambda: profile_solve(args.profile, dev, msum, repeats=max(repeats, 1),
                                        config_path=args.config, experiments=not quick))
    elapsed = time.perf_counter() - t_start
    try:
        machine["load_avg_end"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        pass
    for r in runs:
        r["bench_wall_s"] = elapsed
    command = "foci bench " + " ".join(argv if argv is not None else sys.argv[1:])
    report = markdown_report(runs, machine, command=command,
                             notes=[*notes, f"whole bench took {elapsed:.0f} s"])
    if args.report:
        out = Path(args.report)
        out.mkdir(parents=True, exist_ok=True)
        pngs, note = plot_sweeps(runs, out)
        if note:
            print(f"bench: note: {note}")
            report += f"\n- note: {note}\n"
        elif pngs:
            report += "\n## Plots\n\n" + "\n".join(f"![{p.stem}]({p.name})" for p in pngs) + "\n"
        (out / "benchmarks.md").write_text(report)
        print(f"bench: wrote {out / 'benchmarks.md'}" + (f" and {len(pngs)} plots" if pngs else ""))
    print()
    print(report)
    if args.json:
        payload = [json_clean({**r, "machine_info": machine}) for r in runs]
        Path(args.json).write_text(json.dumps(payload, indent=1, allow_nan=False))
        print(f"bench: wrote {args.json} ({len(runs)} records)")
    errors = validate_runs(runs)
    for e in errors:
        print(f"bench: schema: {e}", file=sys.stderr)
    return 1 if errors else 0


def json_clean(o: Any) -> Any:
    """JSON-ready copy: numpy scalars / arrays to Python, non-finite floats to ``None``."""
    if isinstance(o, dict):
        return {str(k): json_clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return json_clean(o.tolist())
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if o is None or isinstance(o, (bool, int, float, str)):
        return o
    return str(o)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(bench_cli())
