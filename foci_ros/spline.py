"""Uniform cubic B-splines over (x, y, z, yaw) and MINVO convex hulls of their derivatives.

Conventions (FOCI paper, section "Trajectory Representation"):

* ``H`` control points ``Q: (H, d)``; knots ``{-3, -2, ..., H}``; progress ``s in [0, H - 3]``;
  segment ``i = floor(s)`` (clamped to ``H - 4`` at the end) uses control points ``i .. i + 3``
  and the local parameter ``s' = s - i in [0, 1]``.
* ``x(s') = [1 s' s'^2 s'^3] @ PHI @ Q[i:i+4]`` with :data:`BSPLINE_BASIS` = ``PHI``.
* Time derivatives: ``d^n x / dt^n = (d^n x / ds^n) * m^n`` with the constant time scale
  ``m = ds/dt = (H - 3) / duration``  (1/s).

Everything here is plain numpy; the NLP multiplies the same matrices with CasADi symbols.
"""
from __future__ import annotations

import math

import numpy as np

#: Cubic uniform B-spline basis: rows are coefficients of [1, s', s'^2, s'^3], columns the
#: weights of q_i .. q_{i+3}.
BSPLINE_BASIS = np.array(
    [[1.0, 4.0, 1.0, 0.0],
     [-3.0, 0.0, 3.0, 0.0],
     [3.0, -6.0, 3.0, 0.0],
     [-1.0, 3.0, -3.0, 1.0]]) / 6.0

#: MINVO bases on t in [0, 1] (Tordesillas & How 2022). Rows are the basis polynomials, columns
#: the coefficients of [t^n ... t 1].
MINVO_3 = np.array(
    [[-3.4416309794, 6.9895482693, -4.4622887880, 0.9143714980],
     [6.6792587679, -11.8459899521, 5.2523596863, 0.0],
     [-6.6792587679, 8.1917863515, -1.5981560857, 0.0856285020],
     [3.4416309794, -3.3353446687, 0.8080851874, 0.0]])
MINVO_2 = np.array(
    [[1.5, -2.3660254038, 0.9330127019],
     [-3.0, 3.0, 0.0],
     [1.5, -0.6339745962, 0.0669872981]])
MINVO_1 = np.array([[-1.0, 1.0], [1.0, 0.0]])
MINVO = {1: MINVO_1, 2: MINVO_2, 3: MINVO_3}


def num_segments(n_control: int) -> int:
    """Number of cubic segments of a uniform B-spline with ``n_control`` control points."""
    if n_control < 4:
        raise ValueError(f"a cubic B-spline needs at least 4 control points, got {n_control}")
    return n_control - 3


def sample_progress(n_control: int, n_samples: int) -> np.ndarray:
    """Equidistant progress values ``s_k`` covering the whole spline.

    Returns ``(K,) float64`` from 0 to ``H - 3`` inclusive (both ends sampled).
    """
    if n_samples < 2:
        raise ValueError(f"need at least 2 samples, got {n_samples}")
    return np.linspace(0.0, float(num_segments(n_control)), n_samples)


def basis_matrix(n_control: int, s: np.ndarray, derivative: int = 0) -> np.ndarray:
    """Matrix ``PHI_n: (K, H)`` with ``d^n x / ds^n (s_k) = PHI_n[k] @ Q``.

    Args:
        n_control: H, number of control points.
        s: (K,) progress values in ``[0, H - 3]``.
        derivative: order n of the derivative with respect to progress s (0..3).
    """
    s = np.asarray(s, dtype=np.float64)
    nseg = num_segments(n_control)
    if np.any(s < -1e-12) or np.any(s > nseg + 1e-12):
        raise ValueError(f"progress outside [0, {nseg}]")
    seg = np.clip(np.floor(s).astype(int), 0, nseg - 1)
    t = s - seg
    # derivative of the monomials [1, t, t^2, t^3]
    powers = np.zeros((len(s), 4))
    for p in range(derivative, 4):
        coef = math.factorial(p) / math.factorial(p - derivative)
        powers[:, p] = coef * t ** (p - derivative)
    local = powers @ BSPLINE_BASIS  # (K, 4)
    phi = np.zeros((len(s), n_control))
    for c in range(4):
        np.add.at(phi, (np.arange(len(s)), seg + c), local[:, c])
    return phi


def evaluate(control: np.ndarray, s: np.ndarray, derivative: int = 0) -> np.ndarray:
    """Evaluate the spline or a progress derivative: ``(K, d)`` for ``control: (H, d)``."""
    control = np.asarray(control, dtype=np.float64)
    return basis_matrix(control.shape[0], s, derivative) @ control


def power_coefficients(derivative: int) -> np.ndarray:
    """Per-segment power-basis coefficients of the n-th progress derivative.

    Returns ``C: (4 - n, 4)``: rows are the coefficients of ``[t^(3-n), ..., t, 1]`` (MINVO's
    ordering, highest power first), columns the weights of the segment's four control points.
    """
    n = derivative
    rows = []
    for p in range(3, n - 1, -1):  # monomial t^p of the position -> t^(p-n) after n derivatives
        coef = math.factorial(p) / math.factorial(p - n)
        rows.append(coef * BSPLINE_BASIS[p])
    return np.array(rows)


def minvo_vertex_matrix(derivative: int) -> np.ndarray:
    """Matrix ``V_n: (4 - n, 4)`` mapping a segment's 4 control points to the MINVO vertices of
    its n-th progress derivative (a polynomial of degree 3 - n).

    For a segment with control points ``Qs: (4, d)``, the vertices are ``V_n @ Qs: (4 - n, d)``
    and the derivative curve on t in [0, 1] lies in their convex hull.
    Derivation: ``P(t) = Pc^T T(t)`` (power form) and ``P(t) = V^T A T(t)`` (MINVO form with the
    basis matrix A), so ``V = A^{-T} Pc``.
    """
    degree = 3 - derivative
    if degree not in MINVO:
        raise ValueError(f"no MINVO basis for degree {degree}")
    a = MINVO[degree]
    return np.linalg.solve(a.T, power_coefficients(derivative))


def segment_hull_vertices(control: np.ndarray, derivative: int) -> np.ndarray:
    """MINVO vertices of the n-th progress derivative of every segment.

    Args:
        control: (H, d) control points.
        derivative: 1 (velocity, degree-2 hull) or 2 (acceleration, degree-1 hull).
    Returns:
        (H - 3, 4 - n, d) vertices; multiply by ``m^n`` for time derivatives.
    """
    control = np.asarray(control, dtype=np.float64)
    v = minvo_vertex_matrix(derivative)
    nseg = num_segments(control.shape[0])
    return np.stack([v @ control[i:i + 4] for i in range(nseg)])


def jerk_matrix(n_control: int) -> np.ndarray:
    """``J: (H - 3, H)`` with ``J @ Q`` = the (constant) third progress derivative of each segment."""
    nseg = num_segments(n_control)
    jm = np.zeros((nseg, n_control))
    for i in range(nseg):
        jm[i, i:i + 4] = [-1.0, 3.0, -3.0, 1.0]
    return jm


def fit_control_points(points: np.ndarray, n_control: int, *, start: np.ndarray | None = None,
                       end: np.ndarray | None = None, smoothing: float = 1e-3,
                       start_derivative: np.ndarray | None = None, end_rest: bool = False) -> np.ndarray:
    """Least-squares fit of H control points to a polyline, parameterised by arc length.

    Args:
        points: (P, d) polyline vertices (e.g. the A* path with a yaw column), P >= 2.
        n_control: H.
        start: optional (d,) value the spline must take at s = 0 (hard constraint).
        end: optional (d,) value the spline must take at s = H - 3 (hard constraint).
        smoothing: weight of a second-difference penalty on the control points (keeps the fit
            well posed when P is small).
        start_derivative: optional (d,) first progress derivative dx/ds at s = 0 (a start
            velocity divided by the time scale m); hard constraint.
        end_rest: also constrain dx/ds and d2x/ds2 to zero at s = H - 3 (ends at rest).
    Returns:
        (H, d) float64 control points.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or len(points) < 2:
        raise ValueError("need a (P, d) polyline with P >= 2")
    seg_len = np.linalg.norm(np.diff(points[:, :3] if points.shape[1] >= 3 else points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg_len)])
    if arc[-1] <= 0:
        arc = np.linspace(0.0, 1.0, len(points))
    s = arc / arc[-1] * num_segments(n_control)
    # densify so a short polyline still constrains every control point
    dense_s = np.linspace(0.0, s[-1], max(4 * n_control, len(points)))
    dense = np.stack([np.interp(dense_s, s, points[:, c]) for c in range(points.shape[1])], axis=1)
    phi = basis_matrix(n_control, dense_s)
    d2 = np.diff(np.eye(n_control), 2, axis=0)
    a = np.vstack([phi, math.sqrt(smoothing) * d2])
    rhs = np.vstack([dense, np.zeros((d2.shape[0], points.shape[1]))])
    eq_rows, eq_vals = [], []
    if start is not None:
        eq_rows.append(basis_matrix(n_control, np.array([0.0]))[0])
        eq_vals.append(np.asarray(start, dtype=np.float64))
    last = np.array([float(num_segments(n_control))])
    if end is not None:
        eq_rows.append(basis_matrix(n_control, last)[0])
        eq_vals.append(np.asarray(end, dtype=np.float64))
    if start_derivative is not None:
        eq_rows.append(basis_matrix(n_control, np.array([0.0]), 1)[0])
        eq_vals.append(np.asarray(start_derivative, dtype=np.float64))
    if end_rest:
        for d in (1, 2):
            eq_rows.append(basis_matrix(n_control, last, d)[0])
            eq_vals.append(np.zeros(points.shape[1]))
    if not eq_rows:
        return np.linalg.lstsq(a, rhs, rcond=None)[0]
    # equality-constrained least squares via the KKT system
    c = np.array(eq_rows)
    kkt = np.block([[2 * a.T @ a, c.T], [c, np.zeros((len(c), len(c)))]])
    rhs_kkt = np.vstack([2 * a.T @ rhs, np.array(eq_vals)])
    return np.linalg.solve(kkt, rhs_kkt)[:n_control]
