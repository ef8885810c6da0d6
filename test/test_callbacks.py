"""Fast cancellation by design: once a solve's stop check is true the overlap callbacks answer
with the last result without launching the kernel, and the solve ends at the next iteration."""
import casadi as ca
import numpy as np
import pytest

from foci_ros.callbacks import CollisionCallback
from foci_ros.config import FociConfig
from foci_ros.planner import Planner
from foci_ros.result_codes import ResultCode


@pytest.fixture(scope="module")
def corridor(builtin_scene):
    built = builtin_scene("corridor")
    return built, Planner(built.scene, FociConfig())


def _points(k, x0):
    return np.c_[np.linspace(x0, x0 + 0.6, k), np.full(k, 0.3), np.full(k, 0.55), np.linspace(0, 1, k)]


def test_a_stopping_solve_skips_the_cost_evaluations(corridor):
    _, planner = corridor
    k = 6
    stop = [False]
    cb = CollisionCallback("ov", planner.overlap, k, should_stop=lambda: stop[0])
    x = ca.MX.sym("x", k, 4)
    f = ca.Function("f", [x], [cb(x), ca.jacobian(cb(x), x)])
    a, b = _points(k, -0.6), _points(k, -0.3)
    stats = planner.overlap.stats
    n0 = stats.evaluations
    va, ga = (np.asarray(v) for v in f(a))
    assert stats.evaluations == n0 + 1 and va.item() > 0  # near the doorway: a real cost
    want_b, _ = planner.overlap.evaluate(b)
    assert want_b != pytest.approx(va.item())
    n1 = stats.evaluations
    stop[0] = True
    vb, gb = (np.asarray(v) for v in f(b))
    assert stats.evaluations == n1 and cb.skipped >= 1  # no kernel launch
    assert vb.item() == va.item() and np.array_equal(gb, ga)  # the last result, finite
    stop[0] = False
    vb, _ = (np.asarray(v) for v in f(b))
    assert stats.evaluations == n1 + 1 and vb.item() == pytest.approx(want_b)


@pytest.mark.slow
def test_a_canceled_plan_evaluates_nothing_after_the_cancel(corridor):
    built, planner = corridor
    stats = planner.world.cost.stats  # what the optimiser evaluates (static scene + layers)
    seen = {"at_cancel": None}

    def cancel():
        # true from the 5th evaluation of this plan on; remember the count at that moment
        if stats.evaluations - start >= 5:
            if seen["at_cancel"] is None:
                seen["at_cancel"] = stats.evaluations
            return True
        return False

    start = stats.evaluations
    r = planner.plan(built.start, built.goal, cancel=cancel)
    assert r.code == ResultCode.CANCELED and not r.success
    assert seen["at_cancel"] is not None
    # no launch for the solve after the cancel; the optimiser's report of the objective terms at
    # the returned iterate (after the solve) is the one evaluation left
    assert stats.evaluations <= seen["at_cancel"] + 1
