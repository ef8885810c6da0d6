"""The foci CLI: plan JSON schema and plot, scene export, clear errors."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foci_ros.tools.cli import main
from foci_ros.ply import load_ply

ROOT = Path(__file__).resolve().parent.parent
REQUIRED = ("scene n_gaussians robot_gaussians device initial_guess_time_s solve_time_s total_time_s "
            "ipopt_iterations ipopt_status cost_evaluations success collision_free min_clearance_m "
            "path_length_m duration_s max_speed_mps max_accel_mps2 max_yaw_rate_rps start goal poses").split()


@pytest.mark.slow
def test_plan_writes_json_and_plot(tmp_path):
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    assert main(["plan", "corridor", "--json", str(out), "--plot", str(png), "--device", "cpu"]) == 0
    rep = json.loads(out.read_text())
    for key in REQUIRED:
        assert key in rep, key
    assert rep["success"] is True and rep["collision_free"] is True and rep["device"] == "cpu"
    poses = np.array(rep["poses"])
    assert poses.shape[1] == 5 and np.all(np.diff(poses[:, 0]) <= 0.1 + 1e-9)  # 10 Hz or finer
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_scene_export_and_plan_from_ply(tmp_path):
    ply = tmp_path / "c.ply"
    assert main(["scene", "corridor", "--out", str(ply)]) == 0
    assert len(load_ply(ply)) > 20_000
    out = tmp_path / "r.json"
    code = main(["plan", str(ply), "--start", "-1.5", "0", "0.55", "1.5708",
                 "--goal", "1.5", "0", "0.55", "1.5708", "--json", str(out)])
    assert code == 0 and json.loads(out.read_text())["collision_free"]


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "foci_ros", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


@pytest.mark.slow
def test_errors_exit_nonzero_with_one_clear_line(tmp_path):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n")
    r = run_cli("plan", str(bad), "--start", "0", "0", "0", "0", "--goal", "1", "0", "0", "0")
    assert r.returncode == 2
    err = [line for line in r.stderr.splitlines() if line.startswith("foci: error:")]
    assert len(err) == 1, r.stderr
    r = run_cli("plan", "nonexistent_scene_name")
    assert r.returncode == 2 and "foci: error:" in r.stderr
    # an unreachable goal (inside the cross wall) exits 1 with the Nav2-style code
    r = run_cli("plan", "corridor", "--goal", "0", "1.8", "0.55", "0")
    assert r.returncode == 1 and "GOAL_OCCUPIED" in r.stdout
