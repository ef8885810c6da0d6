"""A capture with nothing above the legs' terrain band, and Warp's start-up on a CPU machine."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foci_ros.collision import CullGrid, OverlapField, overlap_reference
from foci_ros.robot import anymal
from foci_ros.splat import GaussianScene
from foci_ros.ply import save_ply

ROOT = Path(__file__).resolve().parents[1]


def _flat_capture(path: Path) -> Path:
    """4000 Gaussians, every one entirely below z = 0.2 (z + 3 sigma < 0.16): a floor only, as a
    non-metric phone capture in file units looks in the map frame."""
    rng = np.random.default_rng(0)
    n = 4000
    means = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(-0.05, 0.1, n)])
    save_ply(GaussianScene(means, np.full((n, 3), 0.02), np.tile([1.0, 0, 0, 0], (n, 1)),
                           np.full(n, 0.9)), path)
    return path


def test_cull_grid_and_field_without_gaussians():
    robot = anymal()
    grid = CullGrid.build(np.zeros((0, 3)), np.zeros((0, 3, 3)), robot, 1e-8)
    assert grid.items.shape == (0,) and grid.max_cell_items == 0
    field = OverlapField(np.zeros((0, 3)), np.zeros((0, 3, 3)), robot, device="cpu")
    pts = np.array([[0.0, 0.0, 0.55, 0.0], [1.0, 2.0, 0.55, 1.0]])
    cost, grad = field.evaluate(pts)
    ref, _ = overlap_reference(pts, robot, np.zeros((0, 3)), np.zeros((0, 3, 3)))
    assert cost == ref == 0.0 and grad.shape == (2, 4) and not grad.any()
    assert field.per_point(pts).tolist() == [0.0, 0.0]


@pytest.mark.slow
def test_plan_on_a_capture_entirely_below_the_step_height(tmp_path, capsys):
    """Was: "zero-size array to reduction operation minimum" from CullGrid.build."""
    from foci_ros.tools.commands import plan_main

    ply = _flat_capture(tmp_path / "flat.ply")
    js = tmp_path / "plan.json"
    rc = plan_main([str(ply), "--start", "-1", "0", "0.55", "0", "--goal", "1", "0.5", "0.55", "0",
                    "--device", "cpu", "--json", str(js)])
    err = capsys.readouterr().err
    assert "zero-size" not in err
    assert rc == 0, err
    res = json.loads(js.read_text())
    assert res["success"] and res["collision_free"]


@pytest.mark.slow
def test_cli_on_a_cpu_machine_prints_no_cuda_driver_line(tmp_path):
    """Warp's native library prints "Could not find or load the NVIDIA CUDA driver" on every
    machine without one; with the device on cpu the CLI says nothing of it (nor Warp's greeting)."""
    ply = _flat_capture(tmp_path / "flat.ply")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-m", "foci_ros", "plan", str(ply), "--start", "-1", "0", "0.55",
                          "0", "--goal", "1", "0", "0.55", "0", "--device", "cpu"],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "collision-free" in out.stdout
    assert "CUDA driver" not in out.stderr + out.stdout
    assert "Warp" not in out.stderr + out.stdout
