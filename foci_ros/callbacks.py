"""CasADi callbacks of the NLP: the overlap cost backed by the Warp kernel, and the IPOPT
iteration callback that cancels a solve.

:class:`CollisionCallback` is a CasADi function ``X (K x 4) -> overlap cost (1 x 1)`` whose exact
Jacobian (:class:`CollisionJacobian`) comes from the same kernel launch as the value: the result of
the last launch is cached by the bytes of ``X``, so IPOPT's gradient request at the point it just
evaluated costs nothing.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .collision import OverlapField


class CollisionCallback(ca.Callback):
    """CasADi function X (K x 4) -> overlap cost (1 x 1), with an exact Jacobian."""

    def __init__(self, name: str, overlap: OverlapField, n_points: int):
        ca.Callback.__init__(self)
        self.overlap = overlap
        self.n_points = n_points
        self._key: bytes | None = None
        self._value = 0.0
        self._grad = np.zeros((n_points, 4))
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

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        key = x.tobytes()
        if key != self._key:
            self._value, self._grad = self.overlap.evaluate(x, gradient=True)
            self._key = key
        return self._value, self._grad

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
