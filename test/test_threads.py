"""Thread pools of the planner's process: foci_ros.threads and planning.cpu_threads.

Pool sizes are fixed when a library loads, so each check runs in a fresh interpreter.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# builds one solver with planning.cpu_threads = N (argv[1]) and reports every pool before and after
_BUILD = r"""
import json, sys
from foci_ros import threads
import numpy as np
import casadi as ca
ca.load_nlpsol("ipopt")  # IPOPT's OpenBLAS: loaded before the build, so 'before' sees its own size
before = {p.path: p.threads for p in threads.pools() if p.kind == "openblas"}
from foci_ros.collision import OverlapField
from foci_ros.config import FociConfig
from foci_ros.optimizer import ProblemShape, TrajectoryOptimizer
from foci_ros.robot import anymal
rng = np.random.default_rng(0)
means = rng.uniform(-1, 1, (50, 3))
covs = np.tile(np.eye(3) * 0.01, (50, 1, 1))
cfg = FociConfig().updated({"collision.device": "cpu", "planning.cpu_threads": int(sys.argv[1])})
opt = TrajectoryOptimizer(OverlapField(means, covs, anymal(), device="cpu"), cfg)
opt.solver_for(ProblemShape(8, 16, True, False))
after = {p.path: p.threads for p in threads.pools() if p.kind == "openblas"}
print("POOLS " + json.dumps({"before": before, "after": after}))
"""

# limit(1), then a 400 x 400 product must run on this thread alone: process CPU time <= wall
_GEMM = r"""
import json, time
from foci_ros import threads
import numpy as np
a = np.random.default_rng(0).random((400, 400))
threads.limit(1)
a @ a
time.sleep(0.5)  # OpenBLAS's pool threads spin a while after start-up before they sleep
c0, t0, w0 = time.process_time(), time.thread_time(), time.perf_counter()
for _ in range(40):
    a @ a
print("GEMM " + json.dumps({"cpu": time.process_time() - c0, "mine": time.thread_time() - t0,
                            "wall": time.perf_counter() - w0,
                            "pools": [p.threads for p in threads.pools() if p.kind == "openblas"]}))
"""


def _run(code: str, *args: str, env: dict | None = None) -> dict:
    full = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
            **(env or {})}
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                         env=full, cwd=str(ROOT), timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    line = [ln for ln in out.stdout.splitlines() if ln.startswith(("POOLS ", "GEMM "))]
    assert line, out.stdout[-2000:]
    return json.loads(line[-1].split(" ", 1)[1])


def test_pools_finds_numpys_openblas_and_limit_validates():
    from foci_ros import threads
    import numpy  # noqa: F401
    found = [p for p in threads.pools() if p.kind == "openblas"]
    assert any("numpy" in p.path for p in found), [p.path for p in found]
    assert all(p.threads >= 1 and p.detail.startswith("OpenBLAS") for p in found)
    with pytest.raises(ValueError):
        threads.limit(-1)
    assert threads.process_threads() >= 1


@pytest.mark.slow
def test_solver_build_limits_every_openblas_pool_to_the_parameter():
    # OPENBLAS_NUM_THREADS=2 makes the libraries' own size 2 even on a 1-core machine, so each
    # setting below has to change something to pass
    env = {"OPENBLAS_NUM_THREADS": "2", "OMP_NUM_THREADS": "2"}
    one = _run(_BUILD, "1", env=env)
    assert any("casadi" in p for p in one["after"]), one  # IPOPT / MUMPS's own OpenBLAS
    assert any("numpy" in p for p in one["after"]), one
    assert set(one["before"].values()) == {2}, one
    assert set(one["after"].values()) == {1}, one
    three = _run(_BUILD, "3", env=env)
    assert set(three["after"].values()) == {3}, three
    # 0: the libraries keep their own sizes
    keep = _run(_BUILD, "0", env=env)
    assert keep["after"] == keep["before"], keep


@pytest.mark.slow
def test_limit_one_runs_blas_on_the_calling_thread_only():
    got = _run(_GEMM, env={"OPENBLAS_NUM_THREADS": "2"})
    assert set(got["pools"]) == {1}, got
    # a second worker would take about half of each 400^3 product: its CPU time, the process's
    # less the calling thread's, would be about the caller's (measured by CPU time, not against
    # the wall clock: cpu 0.085 s in 0.059 s wall failed once on a quiet machine)
    assert got["cpu"] - got["mine"] <= 0.25 * got["mine"] + 0.005, got


@pytest.mark.slow
def test_limit_zero_gives_back_the_libraries_sizes():
    code = r"""
import json
from foci_ros import threads
import numpy
first = [p.threads for p in threads.pools() if p.kind == "openblas"]
threads.limit(1)
one = [p.threads for p in threads.pools() if p.kind == "openblas"]
threads.limit(0)
back = [p.threads for p in threads.pools() if p.kind == "openblas"]
print("POOLS " + json.dumps({"first": first, "one": one, "back": back}))
"""
    got = _run(code, env={"OPENBLAS_NUM_THREADS": "2"})
    assert got["first"] == [2] * len(got["first"]) and got["first"], got
    assert got["one"] == [1] * len(got["first"]), got
    assert got["back"] == got["first"], got


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_other_threads_cpu_counts_workers_not_the_caller():
    import threading
    import time

    from foci_ros.tools.bench_host import other_threads_cpu_s

    def spin(seconds):
        end = time.process_time() + seconds
        while time.process_time() < end:
            pass

    before = other_threads_cpu_s()
    spin(0.15)  # the calling thread's own work is not counted
    mine = other_threads_cpu_s() - before
    done, leave = threading.Event(), threading.Event()

    def work():  # a pool worker: it stays alive after its job (an exited thread has no CPU record)
        spin(0.3)
        done.set()
        leave.wait(30)
    worker = threading.Thread(target=work)
    before = other_threads_cpu_s()
    worker.start()
    assert done.wait(30)
    theirs = other_threads_cpu_s() - before
    leave.set()
    worker.join()
    assert mine < 0.08, mine
    assert theirs >= 0.1, theirs
