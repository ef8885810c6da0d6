"""The NLP itself: SX and MX builds agree, start/end constraints hold on the spline, the
Gauss-Newton overlap Hessian reaches CasADi as built, start progress inside the first segments."""
import casadi as ca
import numpy as np
import pytest

from foci_ros import spline
from foci_ros.callbacks import CollisionCallback, gauss_newton_blocks
from foci_ros.config import FociConfig
from foci_ros.planner import Planner


@pytest.fixture(scope="module")
def corridor(builtin_scene):
    built = builtin_scene("corridor")
    return built, Planner(built.scene, FociConfig())


@pytest.mark.slow
def test_sx_and_mx_graphs_give_the_same_nlp(corridor):
    built, planner = corridor
    r = planner.plan(built.start, built.goal)
    assert r.success
    out = {}
    for graph in ("sx", "mx"):
        cfg = FociConfig()
        cfg.ipopt.expression_graph = graph
        p = Planner(built.scene, cfg)
        out[graph] = p.plan(built.start, built.goal)
    a, b = out["sx"], out["mx"]
    assert a.success and b.success
    # same problem, same deterministic solver: the same iterates up to rounding
    assert a.ipopt_iterations == b.ipopt_iterations
    np.testing.assert_allclose(a.control, b.control, atol=1e-6)


@pytest.mark.slow
def test_start_progress_inside_the_first_segments(corridor):
    built, planner = corridor
    r = planner.plan(built.start, built.goal)
    sol0 = planner.last_solve
    m = sol0.time_scale
    q = r.control
    s_abs = 2.37
    start = spline.evaluate(q, np.array([s_abs]))[0]
    v0 = spline.evaluate(q, np.array([s_abs]), 1)[0] * m
    a0 = spline.evaluate(q, np.array([s_abs]), 2)[0] * m ** 2
    sol = planner.optimizer.solve(q, start, sol0.control[-1], n_samples=48, start_velocity=v0,
                                  start_acceleration=a0, time_scale=m, start_progress=s_abs,
                                  start_segments=4)
    s = np.array([s_abs])
    tol = planner.config.ipopt.constr_viol_tol  # equalities hold to IPOPT's constraint tolerance
    np.testing.assert_allclose(spline.evaluate(sol.control, s)[0][[0, 1, 3]], start[[0, 1, 3]], atol=tol)
    np.testing.assert_allclose(spline.evaluate(sol.control, s, 1)[0][[0, 1, 3]] * m, v0[[0, 1, 3]], atol=tol)
    np.testing.assert_allclose(spline.evaluate(sol.control, s, 2)[0][[0, 1, 3]] * m ** 2, a0[[0, 1, 3]],
                               atol=tol)
    # the control points wholly behind the start are held
    np.testing.assert_array_equal(sol.control[:2], q[:2])
    end = np.array([float(q.shape[0] - 3)])
    np.testing.assert_allclose(spline.evaluate(sol.control, end, 1)[0], 0.0, atol=tol)
    with pytest.raises(ValueError):
        planner.optimizer.solve(q, start, sol0.control[-1], n_samples=48, time_scale=m, start_progress=1.5)


def test_gauss_newton_hessian_reaches_casadi(corridor):
    _, planner = corridor
    k = 6
    cb = CollisionCallback("ov", planner.overlap, k, gauss_newton=True)
    x = ca.MX.sym("x", k, 4)
    hess, _ = ca.hessian(cb(x), x)
    f = ca.Function("f", [x], [hess])
    pts = np.c_[np.linspace(-0.6, 0.6, k), np.full(k, 0.3), np.full(k, 0.55), np.linspace(0, 1, k)]
    got = np.asarray(f(pts))
    _, grad = planner.overlap.evaluate(pts)
    per = planner.overlap.per_point(pts)
    assert per.max() > 0 and np.abs(grad).max() > 0  # near the doorway's jamb: a real cost
    blocks = gauss_newton_blocks(grad, per)
    want = np.zeros((4 * k, 4 * k))
    for j in range(k):
        idx = j + k * np.arange(4)  # CasADi's column-major vec of the (K, 4) points
        want[np.ix_(idx, idx)] = blocks[j]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    # positive semi-definite, and equal to g g^T / 2f in the gradient direction of each point
    assert np.linalg.eigvalsh(want).min() > -1e-9 * np.abs(want).max()
    j = int(np.argmax(per))
    g = grad[j]
    assert g @ blocks[j] @ g == pytest.approx((g @ g) ** 2 / (2 * per[j]), rel=1e-12)


def test_limit_ratio_bounds_the_whole_spline_and_the_nlp_keeps_inside():
    # the MINVO hulls bound every point of the spline (dense sampling never exceeds the ratio);
    # a converged solve keeps LIMIT_TIGHTENING inside the configured limits
    from foci_ros.optimizer import limit_ratio
    rng = np.random.default_rng(2)
    cfg = FociConfig()
    lim = cfg.limits
    for _ in range(5):
        q = np.cumsum(rng.normal(0, 0.3, (12, 4)), axis=0)
        q[:, 2] = 0.55
        m = rng.uniform(0.5, 2.0)
        s = np.linspace(0, 9, 2000)
        vel, acc = spline.evaluate(q, s, 1) * m, spline.evaluate(q, s, 2) * m ** 2
        sampled = max(np.linalg.norm(vel[:, :2], axis=1).max() / lim.max_velocity,
                      np.sqrt(np.linalg.norm(acc[:, :2], axis=1).max() / lim.max_acceleration),
                      np.abs(vel[:, 3]).max() / lim.max_yaw_rate,
                      np.sqrt(np.abs(acc[:, 3]).max() / lim.max_yaw_acceleration))
        r = limit_ratio(q, m, cfg)
        assert sampled <= r + 1e-12 and r < 1.5 * sampled
        # slowed down by the ratio, the spline meets the limits: the ratio scales as 1 / factor
        assert limit_ratio(q, m / r, cfg) == pytest.approx(1.0)


@pytest.mark.slow
def test_a_converged_solve_keeps_inside_the_limits(corridor):
    from foci_ros.optimizer import LIMIT_TIGHTENING, limit_ratio
    built, planner = corridor
    r = planner.plan(built.start, built.goal)
    sol = planner.last_solve
    assert r.success and sol.success
    ratio = limit_ratio(sol.control, sol.time_scale, planner.config)
    # the limits are active (the doorway) and met with room to spare: accelerations enter the
    # ratio as a square root (the time-scaling factor that brings them to the limit)
    assert 0.9 < ratio <= np.sqrt(1.0 - LIMIT_TIGHTENING + 1e-3) < 1.0
    assert r.duration_s == pytest.approx((sol.control.shape[0] - 3) / sol.time_scale)  # not retimed
