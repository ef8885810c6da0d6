"""The FOCI nonlinear program: CasADi over the spline control points, solved by IPOPT.

Decision variables: control points ``Q: (H, 4)`` of a uniform cubic B-spline over
(x, y, z, yaw), map frame, metres / rad. With ``X = PHI Q`` the K collision samples::

    min  w_c * overlap(X) + w_j * sum_k |jerk_k|^2 + w_g * |x_K - x_goal|^2
    s.t. x(s0) = x_start, m x'(s0) = v_start              (start state; s0 in [0, B): replans)
         [m^2 x''(s0) = a_start]                          (replans: acceleration continuity)
         x'(H - 3) = 0, x''(H - 3) = 0                    (end at rest, exact on the spline)
         z control points = h                             (legged robots: bounds, exact for all s)
         |p_K - p_goal|_inf <= position_tolerance / sqrt(dims), |psi_K - psi_goal| <= yaw_tolerance
         |m v_l|  <= v_max,   |m^2 a_l| <= a_max          (MINVO vertices of every segment)
         |m psi'_l| <= w_max, |m^2 psi''_l| <= alpha_max  (MINVO vertices, linear)
                                            (each 0.5 % inside the limit, as a unitless row)

The start and end-state constraints only act on the free dimensions (x, y; z unless legged; yaw
unless frozen). ``overlap`` is a :class:`casadi.Callback` backed by
:class:`foci_ros.collision.OverlapField`: one Warp launch returns value and gradient together;
the value is cached so IPOPT's gradient request at the same point costs nothing. Everything but
the overlap is built as one SX function (``ipopt.expression_graph = "sx"``; "mx" builds the same
expressions as MX, for comparison). The jerk and goal terms are squared (smooth) where the paper
writes norms. The solver is built once per problem shape (H, K, options) and reused with the
start state, goal, time scale and start progress as NLP parameters.

Warm starts (receding-horizon replanning): :meth:`TrajectoryOptimizer.solve` takes initial
multipliers (``lam_g0``, ``lam_x0``); with ``warm=True`` the solver is built with IPOPT's
warm-start options (``warm_start_init_point`` and small bound pushes, a small initial barrier).
:func:`shift_multipliers` drops the constraints of segments the robot has passed.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import spline, threads
from .callbacks import CollisionCallback, StopCallback
from .collision import OverlapField
from .config import FociConfig
from .geometry import position_dims

#: the NLP's dynamic limits are this fraction inside the configured ones (the rows are unitless,
#: squared norms and rates divided by their limit, so IPOPT's constr_viol_tol of 1e-3 on them is
#: well inside this margin)
LIMIT_TIGHTENING = 0.005

#: NLP parameter vector layout: name -> (offset, length)
PARAM_LAYOUT = {"start": (0, 4), "start_vel": (4, 4), "start_acc": (8, 4), "goal": (12, 4),
                "m": (16, 1), "weights": (17, 3), "s0": (20, 1)}
N_PARAMS = 21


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
        lam_g: (G,) constraint multipliers at the solution (warm start of the next solve).
        lam_x: (H, 4) bound multipliers at the solution.
        layout: the constraint layout of the NLP (see :class:`ConstraintLayout`).
        time_scale: m = ds/dt, 1/s.
        start_progress: s0, the progress at which the trajectory starts (0 for full plans).
    """
    control: np.ndarray
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    cost_evaluations: int
    eval_time_s: float
    objective: dict = field(default_factory=dict)
    lam_g: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lam_x: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    layout: "ConstraintLayout | None" = None
    time_scale: float = 0.0
    start_progress: float = 0.0


@dataclass
class ProblemShape:
    """What fixes the NLP's structure (a solver is cached per shape)."""
    n_control: int
    n_samples: int
    legged: bool
    freeze_yaw: bool
    #: constrain the start acceleration too (replans: C2 with the executing trajectory)
    start_accel: bool = False
    #: IPOPT warm-start options (initial multipliers given)
    warm: bool = False
    #: B: the start progress s0 may lie anywhere in [0, B) (replans drop passed control points
    #: only B at a time, so a new NLP shape, i.e. a solver build, is needed every B segments)
    start_segments: int = 1

    def key(self) -> tuple:
        return (self.n_control, self.n_samples, self.legged, self.freeze_yaw, self.start_accel,
                self.warm, self.start_segments)


@dataclass
class ConstraintLayout:
    """Where the constraint groups sit in ``g``: ``head`` rows (start, end, goal), then
    ``n_segments`` groups of ``per_segment`` rows (velocity / acceleration hulls)."""
    head: int
    per_segment: int
    n_segments: int

    @property
    def size(self) -> int:
        return self.head + self.per_segment * self.n_segments


def shift_multipliers(lam_g: np.ndarray, lam_x: np.ndarray, old: ConstraintLayout,
                      new: ConstraintLayout, drop: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Multipliers of a solve re-indexed for the same trajectory with its first ``drop``
    control points (segments) removed.

    Args:
        lam_g: (G_old,) constraint multipliers; lam_x: (H_old, 4) bound multipliers.
        old / new: constraint layouts of the two NLPs.
        drop: control points removed at the front (>= 0).
    Returns:
        (lam_g (G_new,), lam_x (H_old - drop, 4)), or None when the layouts do not match (other
        start constraints, other segment count): the caller then starts the multipliers cold.
    """
    if drop < 0 or old.per_segment != new.per_segment or old.n_segments - drop != new.n_segments:
        return None
    # the head (start / end / goal rows) only carries over when it has the same rows; otherwise
    # its equality multipliers start at zero
    head = np.asarray(lam_g[:new.head]).copy() if old.head == new.head else np.zeros(new.head)
    segs = lam_g[old.head + drop * old.per_segment: old.size]
    return np.concatenate([head, segs]), np.asarray(lam_x)[drop:].copy()


def limit_ratio(control: np.ndarray, time_scale: float, config: FociConfig, *, legged: bool | None = None,
                freeze_yaw: bool | None = None) -> float:
    """How far a spline exceeds the dynamic limits: the largest of ``|v| / v_max``,
    ``sqrt(|a| / a_max)``, ``|yaw rate| / w_max`` and ``sqrt(|yaw acc| / alpha_max)`` over the MINVO
    hull vertices of every segment (the whole curve lies in the hulls, so <= 1 means every point
    of the spline meets the limits). Slowing the spline down by this factor (time scale / ratio)
    brings it to the limits exactly.

    Args:
        control: (H, 4) control points, map frame. time_scale: m = ds/dt, 1/s.
        legged / freeze_yaw: override the config (which dimensions move).
    """
    legged = config.robot.legged if legged is None else legged
    freeze_yaw = config.collision.freeze_yaw if freeze_yaw is None else freeze_yaw
    q = np.asarray(control, dtype=np.float64)
    segs = np.stack([q[i:i + 4] for i in range(q.shape[0] - 3)])          # (S, 4, 4)
    vel = np.einsum("rc,scd->srd", spline.minvo_vertex_matrix(1), segs) * time_scale
    acc = np.einsum("rc,scd->srd", spline.minvo_vertex_matrix(2), segs) * time_scale ** 2
    dims = position_dims(legged)
    lim = config.limits
    ratio = max(float(np.linalg.norm(vel[..., dims], axis=-1).max()) / lim.max_velocity,
                float(np.sqrt(np.linalg.norm(acc[..., dims], axis=-1).max() / lim.max_acceleration)))
    if not freeze_yaw:
        ratio = max(ratio, float(np.abs(vel[..., 3]).max()) / lim.max_yaw_rate,
                    float(np.sqrt(np.abs(acc[..., 3]).max() / lim.max_yaw_acceleration)))
    return ratio


def _never() -> bool:
    """The stop predicate of a solve that runs to IPOPT's own end."""
    return False


def _start_rows(s0, derivative: int, n_segments: int = 1):
    """Weights of q_0 .. q_{B+2} for the n-th progress derivative at progress ``s0`` in
    ``[0, B)`` (B = ``n_segments``: the start may lie in any of the first B segments).

    ``s0`` may be a CasADi symbol (then the weights are piecewise polynomials built with
    ``if_else``). Returns a list of B + 3 expressions.
    """
    import math

    import casadi as ca

    def local(t):
        mono = [0.0 if p < derivative else
                math.factorial(p) / math.factorial(p - derivative) * t ** (p - derivative) for p in range(4)]
        return [sum(mono[p] * spline.BSPLINE_BASIS[p, c] for p in range(4)) for c in range(4)]

    if n_segments == 1:
        return local(s0)
    rows = [0.0] * (n_segments + 3)
    for i in range(n_segments):
        inside = ca.logic_and(s0 >= i, s0 < i + 1) if i < n_segments - 1 else s0 >= i
        for c, w in enumerate(local(s0 - i)):
            rows[i + c] = rows[i + c] + ca.if_else(inside, w, 0.0)
    return rows


class TrajectoryOptimizer:
    """Builds (once per shape) and solves the FOCI NLP for one scene's overlap field."""

    #: solvers kept (H and K are bucketed by the planner, so few shapes occur)
    MAX_CACHED_SOLVERS = 24

    def __init__(self, overlap: OverlapField, config: FociConfig) -> None:
        self.overlap = overlap
        self.config = config
        threads.limit(config.planning.cpu_threads)  # numpy's / SciPy's pools, before the first guess
        #: built solvers by shape key, least recently used first (bounded: each holds IPOPT + CasADi)
        self._solvers: "OrderedDict[tuple, tuple]" = OrderedDict()
        #: the running solve's stop predicate (see :meth:`solve`); polled after every IPOPT iteration
        self._should_stop: Callable[[], bool] = _never
        #: seconds spent building solvers (reported by the replanning benchmark)
        self.build_time_s = 0.0

    # ------------------------------------------------------------------ build
    def _expressions(self, sym, shape: ProblemShape, q, p):
        """Everything of the NLP but the overlap, with symbols of class ``sym`` (SX or MX).

        Returns (X samples (K, 4), jerk cost, goal cost, g, lbg, ubg, layout).
        """
        import casadi as ca

        cfg = self.config
        h, k = shape.n_control, shape.n_samples
        s = spline.sample_progress(h, k)
        phi0 = spline.basis_matrix(h, s, 0)
        phi3 = spline.basis_matrix(h, s, 3)
        end = np.array([float(h - 3)])
        e0, e1, e2 = (spline.basis_matrix(h, end, d)[0] for d in (0, 1, 2))
        v_mat = spline.minvo_vertex_matrix(1)  # (3, 4)
        a_mat = spline.minvo_vertex_matrix(2)  # (2, 4)

        def seg(name):
            o, n = PARAM_LAYOUT[name]
            return p[o:o + n]

        x_start, v_start, a_start, x_goal = seg("start"), seg("start_vel"), seg("start_acc"), seg("goal")
        m, s0 = p[16], p[20]

        x = ca.mtimes(ca.sparsify(ca.DM(phi0)), q)  # (K, 4); 4 nonzeros per row
        jerk = ca.mtimes(ca.sparsify(ca.DM(phi3)), q) * m ** 3
        jerk_cost = ca.sumsqr(jerk)
        x_end = ca.mtimes(ca.DM(e0[None, :]), q).T
        goal_cost = ca.sumsqr(x_end - x_goal)

        g, lbg, ubg = [], [], []

        def add(expr, lo, hi):
            g.append(expr)
            n = expr.numel()
            lbg.extend([lo] * n)
            ubg.extend([hi] * n)

        pos_dims = position_dims(shape.legged)
        free = pos_dims + ([] if shape.freeze_yaw else [3])
        nb = shape.start_segments
        qb = q[0:nb + 3, :]

        def at_start(derivative):
            rows = _start_rows(s0, derivative, nb)
            return sum(rows[c] * qb[c, :] for c in range(nb + 3)).T

        add(at_start(0)[free] - x_start[free], 0.0, 0.0)
        add(at_start(1)[free] * m - v_start[free], 0.0, 0.0)
        if shape.start_accel:
            add(at_start(2)[free] * m ** 2 - a_start[free], 0.0, 0.0)
        # at rest at the end: x'(H-3) = x''(H-3) = 0 on the spline itself (q_{H-3} = q_{H-2} = q_{H-1})
        add(ca.mtimes(ca.DM(e1[None, :]), q)[:, free].T, 0.0, 0.0)
        add(ca.mtimes(ca.DM(e2[None, :]), q)[:, free].T, 0.0, 0.0)
        # a square (cube) inscribed in the tolerance circle (sphere): linear, never degenerate
        box = cfg.goal.position_tolerance / np.sqrt(len(pos_dims))
        add(x_end[pos_dims] - x_goal[pos_dims], -box, box)
        if not shape.freeze_yaw:
            add(x_end[3] - x_goal[3], -cfg.goal.yaw_tolerance, cfg.goal.yaw_tolerance)
        head = len(lbg)
        lim = cfg.limits
        # relative to each limit, a little inside it: an iterate IPOPT accepts (constr_viol_tol
        # on these unitless rows) still meets the configured limit itself
        inner = 1.0 - LIMIT_TIGHTENING
        for sg in range(h - 3):
            qs = q[sg:sg + 4, :]
            vel = ca.mtimes(ca.DM(v_mat), qs) * m  # (3, 4) velocity vertices
            acc = ca.mtimes(ca.DM(a_mat), qs) * m ** 2  # (2, 4)
            for r in range(3):
                add(ca.sumsqr(vel[r, pos_dims]) / lim.max_velocity ** 2, -ca.inf, inner ** 2)
            for r in range(2):
                add(ca.sumsqr(acc[r, pos_dims]) / lim.max_acceleration ** 2, -ca.inf, inner ** 2)
            if not shape.freeze_yaw:
                add(vel[:, 3] / lim.max_yaw_rate, -inner, inner)
                add(acc[:, 3] / lim.max_yaw_acceleration, -inner, inner)
        per_seg = (len(lbg) - head) // (h - 3)
        layout = ConstraintLayout(head, per_seg, h - 3)
        return x, jerk_cost, goal_cost, ca.vertcat(*g), lbg, ubg, layout

    def _build(self, shape: ProblemShape):
        import casadi as ca

        t_build = time.perf_counter()
        cfg = self.config
        ip = cfg.ipopt
        h, k = shape.n_control, shape.n_samples
        q = ca.MX.sym("Q", h, 4)
        p = ca.MX.sym("p", N_PARAMS)
        if ip.expression_graph == "sx":
            qs, ps = ca.SX.sym("Q", h, 4), ca.SX.sym("p", N_PARAMS)
            xs, js, gs, g_s, lbg, ubg, layout = self._expressions(ca.SX, shape, qs, ps)
            lin = ca.Function("lin", [qs, ps], [xs, js, gs, g_s])
            x, jerk_cost, goal_cost, g_all = lin(q, p)
        else:
            x, jerk_cost, goal_cost, g_all, lbg, ubg, layout = self._expressions(ca.MX, shape, q, p)
        cb = CollisionCallback("overlap", self.overlap, k,
                               gauss_newton=ip.hessian_approximation == "exact",
                               should_stop=lambda: self._should_stop())
        collision = cb(x)
        w_c, w_j, w_g = p[17], p[18], p[19]
        objective = w_c * collision + w_j * jerk_cost + w_g * goal_cost
        opts = {
            "ipopt.max_iter": cfg.planning.replan_max_iter if shape.warm else ip.max_iter,
            "ipopt.tol": ip.tol,
            "ipopt.acceptable_tol": ip.acceptable_tol, "ipopt.acceptable_iter": ip.acceptable_iter,
            "ipopt.constr_viol_tol": ip.constr_viol_tol,
            "ipopt.acceptable_constr_viol_tol": ip.acceptable_constr_viol_tol,
            "ipopt.acceptable_obj_change_tol": ip.acceptable_obj_change_tol, "ipopt.linear_solver": ip.linear_solver,
            "ipopt.hessian_approximation": ip.hessian_approximation,
            "ipopt.mu_strategy": ip.mu_strategy, "ipopt.mu_oracle": ip.mu_oracle,
            "ipopt.limited_memory_max_history": ip.limited_memory_max_history,
            "ipopt.print_level": ip.print_level, "print_time": False,
            "ipopt.sb": "yes", "ipopt.max_wall_time": cfg.planning.time_budget,
            "ipopt.nlp_scaling_method": ip.nlp_scaling_method,
        }
        if shape.warm:
            opts.update({"ipopt.warm_start_init_point": "yes",
                         "ipopt.warm_start_bound_push": ip.warm_start_push,
                         "ipopt.warm_start_bound_frac": ip.warm_start_push,
                         "ipopt.warm_start_slack_bound_push": ip.warm_start_push,
                         "ipopt.warm_start_slack_bound_frac": ip.warm_start_push,
                         "ipopt.warm_start_mult_bound_push": ip.warm_start_push,
                         "ipopt.mu_init": ip.warm_start_mu_init,
                         "ipopt.acceptable_iter": ip.warm_start_acceptable_iter})
        stop = StopCallback("stop", 4 * h, g_all.numel(), p.numel(), lambda: self._should_stop())
        opts["iteration_callback"] = stop
        nlp = {"x": ca.vec(q), "p": p, "f": objective, "g": g_all}
        solver = ca.nlpsol("foci", "ipopt", nlp, opts)
        threads.limit(cfg.planning.cpu_threads)  # after nlpsol: IPOPT's OpenBLAS is loaded by now
        terms = ca.Function("terms", [ca.vec(q), p], [collision, jerk_cost, goal_cost])
        self.build_time_s += time.perf_counter() - t_build
        return solver, (cb, stop), terms, np.array(lbg), np.array(ubg), layout

    def clear_cache(self) -> None:
        """Forget every built solver (after a change of limits, tolerances or IPOPT options)."""
        self._solvers.clear()

    def set_config(self, config: FociConfig) -> None:
        """Use ``config`` from the next solve on; the cached solvers are dropped (limits, goal
        tolerances and IPOPT options are part of a built NLP)."""
        self.config = config
        self.clear_cache()

    def solver_for(self, shape: ProblemShape):
        """The cached solver tuple for a shape (built on first use)."""
        key = shape.key()
        if key in self._solvers:
            self._solvers.move_to_end(key)
        else:
            self._solvers[key] = self._build(shape)
            while len(self._solvers) > self.MAX_CACHED_SOLVERS:
                self._solvers.popitem(last=False)
        return self._solvers[key]

    def layout_for(self, shape: ProblemShape) -> ConstraintLayout:
        """The constraint layout of a shape's NLP (builds the solver if needed)."""
        return self.solver_for(shape)[5]

    # ------------------------------------------------------------------ solve
    def solve(self, initial: np.ndarray, start: np.ndarray, goal: np.ndarray,
              duration: float | None = None, *, n_samples: int,
              start_velocity: np.ndarray | None = None, start_acceleration: np.ndarray | None = None,
              time_scale: float | None = None, start_progress: float = 0.0, start_segments: int = 1,
              lam_g0: np.ndarray | None = None, lam_x0: np.ndarray | None = None,
              fixed_from: int | None = None, collision_weight: float | None = None, legged: bool | None = None,
              freeze_yaw: bool | None = None, height: float | None = None,
              should_stop: Callable[[], bool] | None = None) -> SolveResult:
        """Optimise the control points from an initial guess (or a warm start).

        Args:
            initial: (H, 4) initial control points (the fitted A* guess, or the previous
                trajectory's remaining control points), map frame.
            start: (4,) start pose [x, y, z, yaw]; x(s0) is constrained to it.
            goal: (4,) goal pose; its yaw already unwrapped to the guess's branch.
            duration: trajectory duration T from s = 0, seconds (m = (H - 3) / T); ignored when
                ``time_scale`` is given.
            n_samples: K collision samples.
            start_velocity: (4,) [vx, vy, vz, yaw rate] at the start, m/s and rad/s, map frame
                (None: zero, i.e. standing).
            start_acceleration: (4,) m/s^2, rad/s^2; None leaves it free, a value constrains it
                (replans: C2 continuity with the executing trajectory).
            time_scale: m = ds/dt, 1/s (replans keep the executing trajectory's).
            start_progress: s0 in [0, start_segments): where the trajectory starts; control
                points of segments wholly before s0 are held fixed (they are behind the robot).
            start_segments: B, see :class:`ProblemShape`.
            lam_g0 / lam_x0: initial multipliers ((G,) and (H, 4)); given, the warm-start solver
                (IPOPT warm_start_init_point, at most ``planning.replan_max_iter`` iterations) is
                used.
            fixed_from: control points from this index on are held at their initial values (a
                receding-horizon window: the tail stays exactly as it was).
            collision_weight: overrides ``weights.collision`` (the retry escalates it).
            legged / freeze_yaw / height: override the config.
            should_stop: polled after every IPOPT iteration of this solve (from the solving
                thread); once it returns True the solve ends with IPOPT's
                ``User_Requested_Stop`` and the iterate reached so far. None: never stops early.
        """
        cfg = self.config
        legged = cfg.robot.legged if legged is None else legged
        freeze_yaw = cfg.collision.freeze_yaw if freeze_yaw is None else freeze_yaw
        height = cfg.robot.planning_height if height is None else height
        initial = np.asarray(initial, dtype=np.float64).copy()
        n_control = initial.shape[0]
        if not 0.0 <= start_progress < start_segments or start_segments > n_control - 3:
            raise ValueError(f"start_progress must lie in [0, {start_segments}) and start_segments "
                             f"<= H - 3, got {start_progress}, {start_segments}")
        warm = lam_g0 is not None
        shape = ProblemShape(n_control, n_samples, legged, freeze_yaw,
                             start_accel=start_acceleration is not None, warm=warm,
                             start_segments=start_segments)
        solver, _, terms, lbg, ubg, layout = self.solver_for(shape)
        if time_scale is None:
            if duration is None or duration <= 0:
                raise ValueError("give a positive duration or a time_scale")
            time_scale = (n_control - 3) / duration
        m = float(time_scale)
        wc = cfg.weights.collision if collision_weight is None else collision_weight
        zero = np.zeros(4)
        v0 = zero if start_velocity is None else np.asarray(start_velocity, dtype=np.float64)
        a0 = zero if start_acceleration is None else np.asarray(start_acceleration, dtype=np.float64)
        p = np.concatenate([start, v0, a0, goal, [m, wc, cfg.weights.jerk, cfg.weights.goal],
                            [start_progress]])
        lbx = np.full((n_control, 4), -np.inf)
        ubx = np.full((n_control, 4), np.inf)
        if legged:
            lbx[:, 2] = ubx[:, 2] = height
            initial[:, 2] = height
        if freeze_yaw:
            lbx[:, 3] = ubx[:, 3] = start[3]
            initial[:, 3] = start[3]
        passed = int(np.floor(start_progress))  # q_0 .. q_{passed-1} only shape passed segments
        lbx[:passed] = ubx[:passed] = initial[:passed]
        if fixed_from is not None and fixed_from < n_control:
            lbx[fixed_from:] = ubx[fixed_from:] = initial[fixed_from:]
        vec = lambda a: a.ravel(order="F")  # noqa: E731 - CasADi's column-major vec
        kw = {}
        if warm:
            kw["lam_g0"] = np.asarray(lam_g0, dtype=np.float64)
            if lam_x0 is not None:
                kw["lam_x0"] = vec(np.asarray(lam_x0, dtype=np.float64))
        before_evals, before_time = self.overlap.stats.evaluations, self.overlap.stats.time_s
        t0 = time.perf_counter()
        self._should_stop = should_stop or _never
        try:
            sol = solver(x0=vec(initial), p=p, lbx=vec(lbx), ubx=vec(ubx), lbg=lbg, ubg=ubg, **kw)
        finally:
            self._should_stop = _never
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
            objective={"collision": c, "jerk": j, "goal": g},
            lam_g=np.asarray(sol["lam_g"]).ravel(),
            lam_x=np.asarray(sol["lam_x"]).reshape((n_control, 4), order="F"),
            layout=layout, time_scale=m, start_progress=float(start_progress))
