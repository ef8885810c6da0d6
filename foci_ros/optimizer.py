"""The FOCI nonlinear program: CasADi over the spline control points, solved by IPOPT.

Decision variables: control points ``Q: (H, 4)`` of a uniform cubic B-spline over
(x, y, z, yaw), map frame, metres / rad. With ``X = PHI Q`` the K collision samples::

    min  w_c * overlap(X) + w_j * sum_k |jerk_k|^2 + w_g * |x_K - x_goal|^2
    s.t. x(0) = x_start                                   (4 equalities)
         z control points = h                             (legged robots: bounds, exact for all s)
         |p_K - p_goal|_inf <= position_tolerance / sqrt(dims), |psi_K - psi_goal| <= yaw_tolerance
         |m v_l|  <= v_max,   |m^2 a_l| <= a_max          (MINVO vertices of every segment)
         |m psi'_l| <= w_max, |m^2 psi''_l| <= alpha_max  (MINVO vertices, linear)

``overlap`` is a :class:`casadi.Callback` backed by :class:`foci_ros.collision.OverlapField`:
one Warp launch returns value and gradient together; the value is cached so IPOPT's gradient
request at the same point costs nothing. The jerk and goal terms are squared (smooth) where the
paper writes norms. The solver is built once per problem shape (H, K, options) and reused with
the start, goal and time scale as NLP parameters.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from . import spline
from .callbacks import CollisionCallback, StopCallback
from .collision import OverlapField
from .config import FociConfig


@dataclass
class SolveResult:
    """Outcome of one IPOPT solve.

    Attributes:
        control: (H, 4) optimised control points, map frame.
        success: IPOPT converged (to tolerance or acceptable level).
        status: IPOPT's return status string.
        iterations: IPOPT iterations.
        solve_time_s: wall time of the solve, seconds.
        cost_evaluations: overlap kernel launches during the solve.
        eval_time_s: wall time spent inside the overlap evaluations.
        objective: final objective terms {"collision", "jerk", "goal"} (unweighted).
    """
    control: np.ndarray
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    cost_evaluations: int
    eval_time_s: float
    objective: dict = field(default_factory=dict)


@dataclass
class ProblemShape:
    """What fixes the NLP's structure (a solver is cached per shape)."""
    n_control: int
    n_samples: int
    legged: bool
    freeze_yaw: bool


class TrajectoryOptimizer:
    """Builds (once per shape) and solves the FOCI NLP for one scene's overlap field."""

    #: solvers kept (H and K are bucketed by the planner, so few shapes occur)
    MAX_CACHED_SOLVERS = 12

    def __init__(self, overlap: OverlapField, config: FociConfig) -> None:
        self.overlap = overlap
        self.config = config
        #: built solvers by shape, least recently used first (bounded: each holds IPOPT + CasADi)
        self._solvers: "OrderedDict[tuple, tuple]" = OrderedDict()
        #: polled after every IPOPT iteration; return True to stop the solve (User_Requested_Stop)
        self.should_stop = lambda: False

    # ------------------------------------------------------------------ build
    def _build(self, shape: ProblemShape):
        import casadi as ca

        cfg = self.config
        h, k = shape.n_control, shape.n_samples
        s = spline.sample_progress(h, k)
        phi0 = spline.basis_matrix(h, s, 0)
        phi3 = spline.basis_matrix(h, s, 3)
        v_mat = spline.minvo_vertex_matrix(1)  # (3, 4)
        a_mat = spline.minvo_vertex_matrix(2)  # (2, 4)

        q = ca.MX.sym("Q", h, 4)
        p = ca.MX.sym("p", 4 + 4 + 1 + 3)  # start, goal, m, weights (collision, jerk, goal)
        x_start, x_goal, m = p[0:4], p[4:8], p[8]
        w_c, w_j, w_g = p[9], p[10], p[11]

        cb = CollisionCallback("overlap", self.overlap, k)
        x = ca.mtimes(ca.sparsify(ca.DM(phi0)), q)  # (K, 4); 4 nonzeros per row
        collision = cb(x)
        jerk = ca.mtimes(ca.sparsify(ca.DM(phi3)), q) * m ** 3
        jerk_cost = ca.sumsqr(jerk)
        x_end = x[k - 1, :].T
        goal_cost = ca.sumsqr(x_end - x_goal)
        objective = w_c * collision + w_j * jerk_cost + w_g * goal_cost

        g, lbg, ubg = [], [], []

        def add(expr, lo, hi):
            g.append(expr)
            n = expr.numel()
            lbg.extend([lo] * n)
            ubg.extend([hi] * n)

        add(x[0, :].T - x_start, 0.0, 0.0)
        pos_dims = [0, 1] if shape.legged else [0, 1, 2]
        # a square (cube) inscribed in the tolerance circle (sphere): linear, never degenerate
        box = cfg.goal.position_tolerance / np.sqrt(len(pos_dims))
        add(x_end[pos_dims] - x_goal[pos_dims], -box, box)
        if not shape.freeze_yaw:
            add(x_end[3] - x_goal[3], -cfg.goal.yaw_tolerance, cfg.goal.yaw_tolerance)
        lim = cfg.limits
        for seg in range(h - 3):
            qs = q[seg:seg + 4, :]
            vel = ca.mtimes(ca.DM(v_mat), qs) * m  # (3, 4) velocity vertices
            acc = ca.mtimes(ca.DM(a_mat), qs) * m ** 2  # (2, 4)
            for r in range(3):
                add(ca.sumsqr(vel[r, pos_dims]), -ca.inf, lim.max_velocity ** 2)
            for r in range(2):
                add(ca.sumsqr(acc[r, pos_dims]), -ca.inf, lim.max_acceleration ** 2)
            if not shape.freeze_yaw:
                add(vel[:, 3], -lim.max_yaw_rate, lim.max_yaw_rate)
                add(acc[:, 3], -lim.max_yaw_acceleration, lim.max_yaw_acceleration)

        ip = cfg.ipopt
        opts = {
            "ipopt.max_iter": ip.max_iter, "ipopt.tol": ip.tol,
            "ipopt.acceptable_tol": ip.acceptable_tol, "ipopt.acceptable_iter": ip.acceptable_iter,
            "ipopt.constr_viol_tol": ip.constr_viol_tol,
            "ipopt.acceptable_constr_viol_tol": ip.acceptable_constr_viol_tol,
            "ipopt.acceptable_obj_change_tol": ip.acceptable_obj_change_tol, "ipopt.linear_solver": ip.linear_solver,
            "ipopt.hessian_approximation": ip.hessian_approximation,
            "ipopt.mu_strategy": ip.mu_strategy, "ipopt.mu_oracle": ip.mu_oracle,
            "ipopt.limited_memory_max_history": ip.limited_memory_max_history,
            "ipopt.print_level": ip.print_level, "print_time": False,
            "ipopt.sb": "yes", "ipopt.max_wall_time": cfg.planning.time_budget,
        }
        g_all = ca.vertcat(*g)
        stop = StopCallback("stop", 4 * h, g_all.numel(), p.numel(),
                                               lambda: self.should_stop())
        opts["iteration_callback"] = stop
        nlp = {"x": ca.vec(q), "p": p, "f": objective, "g": g_all}
        solver = ca.nlpsol("foci", "ipopt", nlp, opts)
        terms = ca.Function("terms", [ca.vec(q), p], [collision, jerk_cost, goal_cost])
        return solver, (cb, stop), terms, np.array(lbg), np.array(ubg)

    def clear_cache(self) -> None:
        """Forget every built solver (after a change of limits, tolerances or IPOPT options)."""
        self._solvers.clear()

    def solver_for(self, shape: ProblemShape):
        """The cached solver tuple for a shape (built on first use)."""
        key = (shape.n_control, shape.n_samples, shape.legged, shape.freeze_yaw)
        if key in self._solvers:
            self._solvers.move_to_end(key)
        else:
            self._solvers[key] = self._build(shape)
            while len(self._solvers) > self.MAX_CACHED_SOLVERS:
                self._solvers.popitem(last=False)
        return self._solvers[key]

    # ------------------------------------------------------------------ solve
    def solve(self, initial: np.ndarray, start: np.ndarray, goal: np.ndarray, duration: float, *,
              n_samples: int, collision_weight: float | None = None, legged: bool | None = None,
              freeze_yaw: bool | None = None, height: float | None = None) -> SolveResult:
        """Optimise the control points from a warm start.

        Args:
            initial: (H, 4) initial control points (the fitted A* guess), map frame.
            start: (4,) start pose [x, y, z, yaw]; x(0) is constrained to it.
            goal: (4,) goal pose; its yaw already unwrapped to the guess's branch.
            duration: trajectory duration T, seconds (m = (H - 3) / T).
            n_samples: K collision samples.
            collision_weight: overrides ``weights.collision`` (the retry escalates it).
            legged / freeze_yaw / height: override the config.
        """
        cfg = self.config
        legged = cfg.robot.legged if legged is None else legged
        freeze_yaw = cfg.collision.freeze_yaw if freeze_yaw is None else freeze_yaw
        height = cfg.robot.planning_height if height is None else height
        initial = np.asarray(initial, dtype=np.float64).copy()
        n_control = initial.shape[0]
        shape = ProblemShape(n_control, n_samples, legged, freeze_yaw)
        solver, _, terms, lbg, ubg = self.solver_for(shape)
        m = (n_control - 3) / duration
        wc = cfg.weights.collision if collision_weight is None else collision_weight
        p = np.concatenate([start, goal, [m, wc, cfg.weights.jerk, cfg.weights.goal]])
        lbx = np.full((n_control, 4), -np.inf)
        ubx = np.full((n_control, 4), np.inf)
        if legged:
            lbx[:, 2] = ubx[:, 2] = height
            initial[:, 2] = height
        if freeze_yaw:
            lbx[:, 3] = ubx[:, 3] = start[3]
            initial[:, 3] = start[3]
        vec = lambda a: a.ravel(order="F")  # noqa: E731 - CasADi's column-major vec
        before_evals, before_time = self.overlap.stats.evaluations, self.overlap.stats.time_s
        t0 = time.perf_counter()
        sol = solver(x0=vec(initial), p=p, lbx=vec(lbx), ubx=vec(ubx), lbg=lbg, ubg=ubg)
        elapsed = time.perf_counter() - t0
        stats = solver.stats()
        control = np.asarray(sol["x"]).reshape((n_control, 4), order="F")
        status = str(stats.get("return_status", "unknown"))
        c, j, g = (float(v) for v in terms(vec(control), p))
        return SolveResult(
            control=control,
            success=bool(stats.get("success", False)) or status == "Solved_To_Acceptable_Level",
            status=status, iterations=int(stats.get("iter_count", -1)), solve_time_s=elapsed,
            cost_evaluations=self.overlap.stats.evaluations - before_evals,
            eval_time_s=self.overlap.stats.time_s - before_time,
            objective={"collision": c, "jerk": j, "goal": g})
