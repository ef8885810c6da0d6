"""A short soak: goals in a row with random preemption to the installed node (pillars)."""
import os

import pytest

from foci_ros.tools.soak import run_soak


@pytest.mark.slow
def test_short_soak(tmp_path):
    os.environ.setdefault("AMENT_PREFIX_PATH", "")
    rep = run_soak(12, "pillars", seed=3, start_node=True, preempt_prob=0.4, log_dir=tmp_path)
    assert rep["unanswered"] == 0, rep
    assert rep["stale_paths"] == 0 and rep["unmatched_paths"] == 0, rep
    assert rep["colliding_paths"] == 0, rep
    assert rep["none_without_path"] == 0, rep
    assert rep["paths"] >= 1 and rep["codes"].get("NONE", 0) == rep["paths"], rep
    assert rep["node_alive"] and rep["exit_code"] == 0 and rep["tracebacks_in_log"] == 0, rep
