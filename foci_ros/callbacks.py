"""CasADi callbacks of the NLP: the overlap cost backed by the Warp kernel, and the IPOPT
iteration callback that cancels a solve.

:class:`CollisionCallback` is a CasADi function ``X (K x 4) -> overlap cost (1 x 1)`` whose exact
Jacobian (:class:`CollisionJacobian`) comes from the same kernel launch as the value: the result of
the last launch is cached by the bytes of ``X``, so IPOPT's gradient request at the point it just
evaluated costs nothing.

Cancellation is fast by design: once the solve's stop check is true, the overlap callbacks answer
with the last evaluated value and gradient without launching the kernel (an evaluation can take
a large part of a second on a loaded CPU), and :class:`StopCallback` ends the solve at the next
IPOPT iteration. Nothing raises from a callback: CasADi would print the traceback and IPOPT retry.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from typing import Callable

from .collision import OverlapField


class CollisionCallback(ca.Callback):
    """CasADi function X (K x 4) -> overlap cost (1 x 1), with an exact Jacobian."""

    def __init__(self, name: str, overlap: OverlapField, n_points: int, gauss_newton: bool = False,
                 should_stop: Callable[[], bool] | None = None):
        """``should_stop``: the running solve's stop check (polled before every kernel launch);
        once true, evaluations return the last result (zero before the first) unevaluated."""
        ca.Callback.__init__(self)
        self.overlap = overlap
        self.n_points = n_points
        self.should_stop = should_stop
        #: evaluations answered unevaluated because the solve was being stopped
        self.skipped = 0
        #: provide a Hessian (exact-Hessian IPOPT): per-point Gauss-Newton blocks, see
        #: :class:`CollisionHessian`
        self.gauss_newton = gauss_newton
        self._key: bytes | None = None
        self._value = 0.0
        self._grad = np.zeros((n_points, 4))
        self._per_point_key: bytes | None = None
        self._per_point = np.zeros(n_points)
        self._jac = None
        self.construct(name, {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.n_points, 4)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 1)

    def _stopping(self) -> bool:
        if self.should_stop is not None and self.should_stop():
            self.skipped += 1
            return True
        return False

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Overlap cost and its (K, 4) gradient at ``x`` (K, 4); the last result, unevaluated,
        while the solve is being stopped (the iterate is dropped or judged independently)."""
        key = x.tobytes()
        if key != self._key and not self._stopping():
            self._value, self._grad = self.overlap.evaluate(x, gradient=True)
            self._key = key
        return self._value, self._grad

    def per_point(self, x: np.ndarray) -> np.ndarray:
        """(K,) overlap of each point at ``x`` (cached like the value; the last result while the
        solve is being stopped)."""
        key = x.tobytes()
        if key != self._per_point_key and not self._stopping():
            self._per_point = self.overlap.per_point(x)
            self._per_point_key = key
        return self._per_point

    def eval(self, arg):
        value, _ = self.value_and_grad(np.asarray(arg[0], dtype=np.float64))
        return [value]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = CollisionJacobian(name, self, opts)
        return self._jac

class CollisionJacobian(ca.Callback):
    """d overlap / d vec(X): (1 x 4K), CasADi's column-major vectorisation."""

    def __init__(self, name: str, parent: "CollisionCallback", opts: dict):
        ca.Callback.__init__(self)
        self.parent = parent
        self.construct(name, opts)

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        if i == 0:
            return ca.Sparsity.dense(self.parent.n_points, 4)
        return ca.Sparsity(1, 1)  # nominal output: not used

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 4 * self.parent.n_points)

    def eval(self, arg):
        _, grad = self.parent.value_and_grad(np.asarray(arg[0], dtype=np.float64))
        return [grad.ravel(order="F")[None, :]]

    def has_jacobian(self):
        return self.parent.gauss_newton

    def get_jacobian(self, name, inames, onames, opts):
        self._hess = CollisionHessian(name, self.parent, opts)
        return self._hess


def gauss_newton_blocks(grad: np.ndarray, per_point: np.ndarray, floor: float = 1e-300) -> np.ndarray:
    """Per-point Gauss-Newton Hessian blocks of an overlap cost ``f = sum_k f_k(x_k)``.

    Writing ``f_k = r_k^2`` (``r_k = sqrt(f_k)``), Gauss-Newton keeps ``2 grad r_k grad r_k^T =
    g_k g_k^T / (2 f_k)``: positive semi-definite, exact in the gradient direction for a single
    Gaussian's ``exp`` near its peak, and zero where the cost vanishes.

    Args:
        grad: (K, 4) d f / d x_k.
        per_point: (K,) f_k >= 0.
    Returns:
        (K, 4, 4) blocks.
    """
    scale = np.where(per_point > floor, 0.5 / np.maximum(per_point, floor), 0.0)
    return grad[:, :, None] * grad[:, None, :] * scale[:, None, None]


class CollisionHessian(ca.Callback):
    """Gauss-Newton Hessian of the overlap cost for exact-Hessian IPOPT: the Jacobian of
    :class:`CollisionJacobian`, block-diagonal over the K points (4 x 4 per point), in CasADi's
    column-major vec(X) ordering (entry (k, c) of X is index k + K c)."""

    def __init__(self, name: str, parent: "CollisionCallback", opts: dict):
        ca.Callback.__init__(self)
        self.parent = parent
        k = parent.n_points
        rows, cols = [], []
        for i in range(4):
            for j in range(4):
                rows.append(np.arange(k) + k * i)
                cols.append(np.arange(k) + k * j)
        self._rows = np.concatenate(rows)
        self._cols = np.concatenate(cols)
        self._sp = ca.Sparsity.triplet(4 * k, 4 * k, self._rows.tolist(), self._cols.tolist())
        self.construct(name, opts)

    def get_n_in(self):
        return 3  # X, the Jacobian's nominal input, the Jacobian's nominal output

    def get_n_out(self):
        return 2  # d jac / d X, d jac / d nominal input

    def get_sparsity_in(self, i):
        k = self.parent.n_points
        return [ca.Sparsity.dense(k, 4), ca.Sparsity(1, 1), ca.Sparsity.dense(1, 4 * k)][i]

    def get_sparsity_out(self, i):
        if i == 0:
            return self._sp
        return ca.Sparsity(4 * self.parent.n_points, 1)

    def eval(self, arg):
        x = np.asarray(arg[0], dtype=np.float64)
        _, grad = self.parent.value_and_grad(x)
        blocks = gauss_newton_blocks(grad, self.parent.per_point(x))  # (K, 4, 4)
        vals = np.concatenate([blocks[:, i, j] for i in range(4) for j in range(4)])
        h = ca.DM.triplet(self._rows.tolist(), self._cols.tolist(), vals.tolist(),
                          4 * self.parent.n_points, 4 * self.parent.n_points)
        return [h, ca.DM(4 * self.parent.n_points, 1)]

class StopCallback(ca.Callback):
    """IPOPT iteration callback: returns 1 (stop the solve) once ``should_stop()`` is true."""

    def __init__(self, name: str, nx: int, ng: int, np_: int, should_stop):
        ca.Callback.__init__(self)
        self.sizes = {"x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "lam_p": np_, "f": 1}
        self.should_stop = should_stop
        self.construct(name, {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.sizes.get(ca.nlpsol_out(i), 0), 1)

    def eval(self, arg):
        return [1 if self.should_stop() else 0]
