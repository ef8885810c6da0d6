"""The overlap cost a :class:`~foci_ros.world.World` gives the optimiser: which Gaussians enter
it, at which resolution, against which robot, and the sum of its fields.

* :func:`in_cost`: the obstacles of the cost (legged robots: what the legs step over and what
  the robot's Gaussians, which stay at the planning height, never reach within the cull
  tolerance are left out);
* :func:`cost_gaussians`: the peak measures see the Gaussians at one resolution
  (:mod:`foci_ros.merge`: big ones split, small ones merged);
* :func:`padded_robot`: the robot's Gaussians grown by the margin the check asks for;
* :class:`LayeredCost`: the static field plus the layer and emphasis fields.

Frames: map frame, metres, radians.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .collision import EvalStats, OverlapField
from .merge import merge_gaussians, split_gaussians
from .robot import RobotModel

__all__ = ["in_cost", "cost_gaussians", "padded_robot", "LayeredCost"]


def in_cost(means: np.ndarray, covs: np.ndarray, opacities: np.ndarray, *, obstacle_opacity: float,
            legged: bool, step_height: float, tolerance: float, planning_height: float,
            robot: RobotModel) -> np.ndarray:
    """(N,) bool: the Gaussians that enter the overlap cost.

    Args:
        means: (N, 3) metres. covs: (N, 3, 3) m^2. opacities: (N,), 0 for terrain.
        obstacle_opacity: fainter Gaussians are no obstacles.
        legged: for a legged robot, also a top (``z + 3 sigma_z``) at or above ``step_height``
            (the legs step over what is lower; negative = keep all) and a cull box that reaches
            the planning height (``collision.CullGrid``'s z half extent for ``tolerance``): the
            robot's Gaussians never leave ``planning_height`` + their z offsets, so the kernel
            would cull every pair of the others.
        robot: the robot the cost evaluates (its covariances set the cull box).
    """
    mask = np.asarray(opacities) >= obstacle_opacity
    if not legged:
        return mask
    var_z = np.maximum(np.asarray(covs)[:, 2, 2].astype(np.float64), 0.0)
    z = np.asarray(means)[:, 2]
    if step_height >= 0:
        mask &= z + 3.0 * np.sqrt(var_z) >= step_height
    if 0.0 < tolerance < 1.0:
        half_z = np.sqrt(2.0 * math.log(1.0 / tolerance) * (var_z + float(np.max(robot.covariances[:, 2, 2]))))
        zs = planning_height + robot.means[:, 2]
        mask &= np.any(np.abs(z[:, None] - zs[None, :]) <= half_z[:, None] * (1 + 1e-9), axis=1)
    return mask


def cost_gaussians(means: np.ndarray, covs: np.ndarray, opacities: np.ndarray, *, measure: str,
                   merge_size: float, merge_counts: bool, sigma_extent: float, faint_below: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, tuple[np.ndarray, np.ndarray]]:
    """The cost's Gaussians for the given ones (all of them obstacles of the cost).

    The peak measures see them at the resolution ``merge_size``: bigger ones are split into
    pieces that fill their ``sigma_extent`` ellipsoid, smaller ones merged per cube, those fainter
    than ``faint_below`` (the only ones footprint clearing clears) only with each other, so
    clearing a Gaussian clears the field Gaussians it went into (a few faint neighbours go with
    it, in the cost only). A merged Gaussian counts as its members (``merge_counts``) or once.
    The integral measure (no weights) and ``merge_size`` 0 take the Gaussians as they are.

    Args:
        means: (N, 3) metres. covs: (N, 3, 3) m^2. opacities: (N,).
    Returns:
        (means (M, 3), covariances (M, 3, 3), opacities (M,), weights (M,) or None,
        (members (P,), outputs (P,)): input index -> output index pairs).
    """
    n = len(means)
    opac = np.asarray(opacities, dtype=np.float64)
    if measure == "integral" or merge_size <= 0:
        return (np.asarray(means), np.asarray(covs), opac, None, (np.arange(n), np.arange(n)))
    pm, pc, src = split_gaussians(means, covs, merge_size, sigma_extent)
    popac = opac[src]
    # peak: every member counts 1; peak_opacity: its opacity (a merged one has opacity 1)
    member = popac if measure == "peak_opacity" else np.ones(len(pm))
    m, c, w, owner = merge_gaussians(pm, pc, member, merge_size, classes=popac >= faint_below)
    single = np.bincount(owner, minlength=len(m)) == 1
    o = np.ones(len(m))
    first = np.full(len(m), -1, dtype=np.int64)
    first[owner[::-1]] = np.arange(len(pm))[::-1]           # a member of each output
    o[single] = popac[first[single]]
    w[single] = 1.0
    if not merge_counts:
        w = np.minimum(w, 1.0)
    return m, c, o, w, (src, owner)


def padded_robot(robot: RobotModel, padding: float) -> RobotModel:
    """The robot with every Gaussian grown so that its 2-sigma ellipsoid lies ``padding`` metres
    farther out along each of its axes (sigma + padding / 2; the same box). The robot's
    Gaussians span its body with their 2-sigma ellipsoids, so the padded ones span the body plus
    the margin: the cost reacts where the check's margin begins."""
    if padding <= 0:
        return robot
    ev, vec = np.linalg.eigh(robot.covariances)
    sig = np.sqrt(np.maximum(ev, 0.0)) + 0.5 * padding
    covs = np.einsum("mab,mb,mcb->mac", vec, sig ** 2, vec)
    return RobotModel(robot.means, covs, robot.box_size, robot.box_offset, name=f"{robot.name}+{padding:g}m")


class LayeredCost:
    """The overlap cost of the static field plus optional layer and emphasis fields (the
    interface of :class:`~foci_ros.collision.OverlapField` the optimiser uses: ``evaluate``,
    ``per_point``, ``stats``, ``device``)."""

    def __init__(self, static: OverlapField) -> None:
        self.static = static
        #: the field over the layer Gaussians (None: no layer Gaussian is an obstacle)
        self.layer: OverlapField | None = None
        #: extra weight on the Gaussians a check found too close (None: none; see
        #: :meth:`World.set_emphasis`)
        self.emphasis: OverlapField | None = None
        self.stats = EvalStats()

    @property
    def device(self) -> str:
        return self.static.device

    def _fields(self) -> list[OverlapField]:
        return [f for f in (self.static, self.layer, self.emphasis) if f is not None]

    def evaluate(self, points: np.ndarray, gradient: bool = True) -> tuple[float, np.ndarray | None]:
        """Cost of the robot at ``points`` (K, 4) [x, y, z, yaw] (map frame) and its (K, 4)
        gradient (None unless ``gradient``): the sum of the fields."""
        t0 = time.perf_counter()
        value, grad = self.static.evaluate(points, gradient)
        for f in self._fields()[1:]:
            v2, g2 = f.evaluate(points, gradient)
            value += v2
            if gradient:
                grad = grad + g2
        self.stats.evaluations += 1
        self.stats.gradient_evaluations += int(gradient)
        self.stats.time_s += time.perf_counter() - t0
        return value, grad

    def per_point(self, points: np.ndarray) -> np.ndarray:
        """(K,) cost of each point separately."""
        out = self.static.per_point(points)
        for f in self._fields()[1:]:
            out = out + f.per_point(points)
        return out
