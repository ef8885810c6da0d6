"""The benchmark harness: ``foci bench --quick`` end to end (schema, report) and its helpers."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foci_ros.tools import bench, bench_inputs, bench_machine, bench_profile, bench_report

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """One ``foci bench --quick --profile corridor`` run through the CLI entry point."""
    out = tmp_path_factory.mktemp("bench")
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-m", "foci_ros", "bench", "--quick", "--json",
                           str(out / "bench.json"), "--report", str(out / "report"),
                           "--profile", "corridor"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    return proc, out


@pytest.mark.slow
def test_quick_bench_exits_cleanly(quick_run):
    proc, _ = quick_run
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "Machine:" in proc.stdout and "| target | measured | met |" in proc.stdout


@pytest.mark.slow
def test_quick_bench_json_schema(quick_run):
    _, out = quick_run
    runs = json.loads((out / "bench.json").read_text())
    assert isinstance(runs, list) and runs
    assert bench_report.validate_runs(runs) == []
    variants = {r["variant"] for r in runs}
    assert {"plan", "kernel_50k", "size", "robot_M", "points_K", "profile"} <= variants
    for r in runs:
        for k in bench_report.REQUIRED_KEYS:
            assert k in r, (r["variant"], k)
        assert r["machine"] and "cores" in r["machine"]
        assert r["machine_info"]["cores"] >= 1
    plan = [r for r in runs if r["variant"] == "plan"]
    assert [r["scene"] for r in plan] == ["corridor"]
    for r in plan:
        assert r["success"] and r["collision_free"]
        assert r["initial_guess_time_s"] + r["solve_time_s"] <= r["total_time_s"] + 1e-9
        assert r["rel_err_vs_brute"] is not None and 0 <= r["rel_err_vs_brute"] < 1e-3
        assert r["setup_time_s"] > 0 and r["repeats"] == 1
    kern = next(r for r in runs if r["variant"] == "kernel_50k")
    assert kern["robot_gaussians"] == 1 and kern["k_points"] == 40
    assert 40_000 <= kern["n_gaussians"] <= 60_000
    assert kern["brute_cpu_eval_s"] > kern["culled_cpu_eval_s"] > 0
    assert kern["rel_err_vs_brute"] < 1e-4
    sizes = sorted(r["n_gaussians"] for r in runs if r["variant"] == "size")
    assert len(sizes) == 2 and sizes[0] < sizes[1]
    assert sorted(r["robot_gaussians"] for r in runs if r["variant"] == "robot_M") == [1, 3]
    assert sorted(r["k_points"] for r in runs if r["variant"] == "points_K") == [20, 40]
    prof = next(r for r in runs if r["variant"] == "profile")
    b = prof["breakdown"]
    parts = (b["overlap_s"] + b["objective_glue_s"] + b["constraints_s"] + b["iteration_callback_s"]
             + b["ipopt_internal_s"])
    assert b["solve_wall_s"] > 0 and parts == pytest.approx(b["solve_wall_s"], rel=0.05)
    assert prof["per_iteration"]["solve_wall_per_iter_s"] > 0


@pytest.mark.slow
def test_quick_bench_markdown_report(quick_run):
    _, out = quick_run
    md = (out / "report" / "benchmarks.md").read_text()
    for heading in ("# foci bench report", "## Scenes", "## Kernel at 50k", "## Size sweep",
                    "## Robot sweep", "## Points sweep", "## Profile", "## Targets"):
        assert heading in md, heading
    assert "Machine: **" in md and "cores" in md
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert "plots skipped" in md
    else:
        for name in ("time_vs_N.png", "time_vs_M.png", "time_vs_K.png"):
            p = out / "report" / name
            assert p.exists() and 0 < p.stat().st_size < 200_000


# ----------------------------------------------------------------------------- helpers
def test_validate_runs_flags_bad_records():
    good = {k: 1.0 for k in bench_report.REQUIRED_KEYS}
    good.update(scene="s", device="cpu", variant="plan", machine="m", rel_err_vs_brute=None)
    assert bench_report.validate_runs([good]) == []
    missing = {k: v for k, v in good.items() if k != "eval_time_s"}
    assert "missing" in bench_report.validate_runs([missing])[0]
    for bad in (0.0, -1.0, float("nan"), None, True):
        assert bench_report.validate_runs([{**good, "solve_time_s": bad}]), bad
    assert bench_report.validate_runs([{**good, "rel_err_vs_brute": float("inf")}])
    assert bench_report.validate_runs([{**good, "variant": "nope"}])
    kern = {**good, "variant": "kernel_50k", "solve_time_s": None, "initial_guess_time_s": None}
    assert bench_report.validate_runs([kern]) == []


def test_json_clean_and_slope():
    cleaned = bench_report.json_clean({"a": np.float64(2.0), "b": [float("nan"), np.int32(3)],
                                "c": np.arange(2), "d": (1, float("inf"))})
    assert cleaned == {"a": 2.0, "b": [None, 3], "c": [0, 1], "d": [1, None]}
    json.dumps(cleaned, allow_nan=False)
    assert bench_report.loglog_slope([1, 2, 4], [3, 6, 12]) == pytest.approx(1.0)
    assert bench_report.loglog_slope([1, 10], [5, 5]) == pytest.approx(0.0)
    assert bench_report.loglog_slope([1], [1]) is None


def test_robot_line_tiles_the_body():
    for m in (1, 2, 3, 6, 12):
        r = bench_inputs.robot_line(m)
        assert r.n_gaussians == m
        assert np.all(np.abs(r.means[:, 0]) < 0.5) and np.all(np.abs(r.means[:, 1]) < 0.25)
        assert np.allclose(r.means.mean(axis=0), 0.0)
        assert np.allclose(r.box_size, [1.0, 0.5, 0.3])
    three = bench_inputs.robot_line(3)  # ANYmal's front / rear Gaussians, same spacing
    assert np.allclose(np.sqrt(three.covariances.diagonal(axis1=1, axis2=2)), [0.17, 0.125, 0.1])
    assert np.allclose(three.means[:, 0], [-0.33, 0.0, 0.33])
    assert len({r.covariances[0].tobytes() for r in map(bench_inputs.robot_line, (1, 6, 12))}) == 1
    with pytest.raises(ValueError):
        bench_inputs.robot_line(5)


def test_pillar_field_fixed_density_and_local_structure():
    small, large = bench_inputs.pillar_field(10_000), bench_inputs.pillar_field(30_000)
    assert 8_000 <= len(small.scene) <= 13_000
    assert 25_000 <= len(large.scene) <= 36_000
    np.testing.assert_array_equal(small.start, large.start)
    np.testing.assert_array_equal(small.goal, large.goal)
    # every Gaussian of the small field (around the query) is in the large one, bit for bit
    def near(sc):
        m = sc.means
        sel = (np.abs(m[:, 0]) < 11.0) & (np.abs(m[:, 1]) < 4.0)
        return m[sel][np.lexsort(m[sel].T)], sc.covariances[sel][np.lexsort(m[sel].T)]
    (ms, cs), (ml, cl) = near(small.scene), near(large.scene)
    np.testing.assert_array_equal(ms, ml)
    np.testing.assert_array_equal(cs, cl)
    # fixed density: Gaussians per floor area within 10 %
    area = lambda f: (f.tiles[0] * 9.0) * f.tiles[1]  # noqa: E731
    assert len(small.scene) / area(small) == pytest.approx(len(large.scene) / area(large), rel=0.1)
    # the query is collision free at both ends, and blocked on the straight line
    z = small.scene.means[:, 2]
    pillar = z > 0.05
    d_start = np.hypot(*(small.scene.means[pillar, :2] - small.start[:2]).T)
    assert d_start.min() > 0.6


def test_parse_ipopt_timing():
    text = ("Timing Statistics:\n\nOverallAlgorithm....................:      0.194 (sys:      0.000 wall:      0.248)\n"
            " PDSystemSolverTotal.................:      0.051 (sys:      0.001 wall:      0.060)\n"
            " Objective function gradient........:      0.004 (sys:      0.000 wall:      0.004)\n")
    t = bench_profile.parse_ipopt_timing(text)
    assert t["OverallAlgorithm"] == {"cpu": 0.194, "sys": 0.0, "wall": 0.248}
    assert t["PDSystemSolverTotal"]["wall"] == 0.060
    assert t["Objective function gradient"]["cpu"] == 0.004


def test_peak_memory_and_machine():
    mem = bench_machine.PeakMemory()
    mem.reset()
    v = mem.peak_mb()
    assert math.isfinite(v) and v > 1.0
    info = bench_machine.machine_info()
    assert info["cores"] >= 1 and info["cpu"] and "cores" in info["summary"]


def test_evaluate_targets_reads_runs():
    def rec(scene, dev, guess, solve, err=1e-6):
        return {"variant": "plan", "scene": scene, "device": dev, "initial_guess_time_s": guess,
                "solve_time_s": solve, "success": True, "rel_err_vs_brute": err}
    runs = [rec("pillars", "cpu", 0.01, 0.5), rec("hall", "cpu", 0.2, 3.5, 2e-4),
            rec("corridor", "cuda:0", 0.001, 0.04)]
    t = {x["target"]: x for x in bench_report.evaluate_targets(runs)}
    assert t["pillars: guess + solve <= 1 s on this CPU (cpu)"]["met"] is True
    assert t["hall: guess + solve <= 3 s on this CPU (cpu)"]["met"] is False
    assert t["corridor: guess + solve <= 0.05 s on the GPU (cuda:0)"]["met"] is True
    assert t["pillars: guess + solve <= 0.05 s on the GPU"]["met"] is None
    assert t["initial guess <= 0.1 s on every scene (CPU)"]["met"] is False
    assert not next(v for k, v in t.items() if k.startswith("culled vs brute"))["met"]


def test_cli_rejects_bad_arguments(capsys):
    assert bench.bench_cli(["--sweeps", "size,bogus"]) == 2
    assert bench.bench_cli(["--repeats", "0"]) == 2
