"""The robot as a set of 3D Gaussians plus its body box, both in the base frame.

Base frame: x forward, y left, z up, origin at the base (the point the trajectory moves).
A pose is ``(x, y, z, yaw)``: metres and radians in the map frame; roll and pitch are zero.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


class RobotModelError(ValueError):
    """A robot model file is missing, malformed or physically meaningless."""


def yaw_rotation(yaw: np.ndarray | float) -> np.ndarray:
    """Rotation matrices about z: ``(..., 3, 3)`` for yaw ``(...)`` in radians."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.zeros(yaw.shape + (3, 3))
    r[..., 0, 0], r[..., 0, 1] = c, -s
    r[..., 1, 0], r[..., 1, 1] = s, c
    r[..., 2, 2] = 1.0
    return r


def _rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


@dataclass(frozen=True)
class RobotModel:
    """Robot Gaussians and body box in the base frame.

    Attributes:
        means: (M, 3) float64, metres, base frame: centres of the robot Gaussians.
        covariances: (M, 3, 3) float64, m^2, base frame.
        box_size: (3,) float64 metres: length (x), width (y), height (z) of the body box.
        box_offset: (3,) float64 metres: the box centre in the base frame.
        name: label for logs and reports.
    """

    means: np.ndarray
    covariances: np.ndarray
    box_size: np.ndarray
    box_offset: np.ndarray
    name: str = "robot"

    def __post_init__(self) -> None:
        means = np.asarray(self.means, dtype=np.float64).reshape(-1, 3)
        covs = np.asarray(self.covariances, dtype=np.float64).reshape(-1, 3, 3)
        if len(means) == 0 or len(means) != len(covs):
            raise RobotModelError(f"robot needs M >= 1 Gaussians with one covariance each "
                                  f"(got {len(means)} means, {len(covs)} covariances)")
        if not (np.all(np.isfinite(means)) and np.all(np.isfinite(covs))):
            raise RobotModelError("robot Gaussians contain non-finite values")
        if np.any(np.linalg.eigvalsh(0.5 * (covs + covs.transpose(0, 2, 1))) <= 0):
            raise RobotModelError("robot covariances must be positive definite")
        box = np.asarray(self.box_size, dtype=np.float64).reshape(3)
        if np.any(~np.isfinite(box)) or np.any(box <= 0):
            raise RobotModelError(f"box size must be positive, got {box.tolist()}")
        object.__setattr__(self, "means", means)
        object.__setattr__(self, "covariances", covs)
        object.__setattr__(self, "box_size", box)
        object.__setattr__(self, "box_offset", np.asarray(self.box_offset, dtype=np.float64).reshape(3))

    @property
    def n_gaussians(self) -> int:
        """M, the number of robot Gaussians."""
        return len(self.means)

    @property
    def half_width(self) -> float:
        """Half the box width, metres (used to inflate the A* occupancy grid)."""
        return 0.5 * float(self.box_size[1])

    @property
    def circumradius_xy(self) -> float:
        """Radius of the smallest base-centred circle containing the box footprint, metres."""
        corners = np.array([[sx * self.box_size[0] / 2, sy * self.box_size[1] / 2]
                            for sx in (-1, 1) for sy in (-1, 1)]) + self.box_offset[:2]
        return float(np.max(np.linalg.norm(corners, axis=1)))

    def world_gaussians(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Robot Gaussians in the map frame for one or many poses.

        Args:
            pose: (4,) or (K, 4) [x, y, z, yaw], metres / rad, map frame.
        Returns:
            means (K, M, 3) and covariances (K, M, 3, 3) in the map frame (K = 1 for one pose).
        """
        pose = np.atleast_2d(np.asarray(pose, dtype=np.float64))
        rot = yaw_rotation(pose[:, 3])  # (K, 3, 3)
        means = pose[:, None, :3] + np.einsum("kab,mb->kma", rot, self.means)
        covs = np.einsum("kab,mbc,kdc->kmad", rot, self.covariances, rot)
        return means, covs

    def to_dict(self) -> dict:
        """Plain description (for JSON reports)."""
        return {"name": self.name, "n_gaussians": self.n_gaussians,
                "means": self.means.tolist(),
                "sigmas": np.sqrt(np.linalg.eigvalsh(self.covariances)).tolist(),
                "box_size": self.box_size.tolist(), "box_offset": self.box_offset.tolist()}


def anymal() -> RobotModel:
    """Default ANYmal body: three Gaussians (front, centre, rear) over a 1.0 m x 0.5 m body.

    Front and rear sit 0.33 m ahead of / behind the base; their standard deviations are
    0.17 m along the body, 0.125 m across and 0.1 m vertically, so their 2-sigma ellipsoids
    together span the 1.0 m x 0.5 m footprint. The box is 1.0 x 0.5 x 0.3 m, centred on the base.
    """
    sig = np.array([[0.17, 0.125, 0.10], [0.20, 0.125, 0.10], [0.17, 0.125, 0.10]])
    means = np.array([[0.33, 0.0, 0.0], [0.0, 0.0, 0.0], [-0.33, 0.0, 0.0]])
    covs = np.stack([np.diag(s ** 2) for s in sig])
    return RobotModel(means, covs, np.array([1.0, 0.5, 0.3]), np.zeros(3), name="anymal")


def bounding_gaussian(model: RobotModel) -> RobotModel:
    """One isotropic Gaussian enclosing the whole robot (yaw-independent), same box.

    This is what a sphere-robot planner (Splat-Nav, GS-Planner) can express: the robot's
    orientation no longer changes the collision cost.
    """
    r = model.circumradius_xy
    sigma = r / 2.0  # 2-sigma sphere covers the footprint's circumcircle
    return RobotModel(np.zeros((1, 3)) + model.box_offset, np.eye(3)[None] * sigma ** 2,
                      model.box_size, model.box_offset, name=model.name + "-sphere")


def load_robot(path: str | Path | None) -> RobotModel:
    """Load a robot model YAML, or the default ANYmal for ``None`` / an empty path.

    Format::

        name: anymal
        gaussians:              # base frame, metres
          - mean: [0.33, 0.0, 0.0]
            scale: [0.17, 0.125, 0.10]   # standard deviations along the Gaussian's axes
            rpy: [0.0, 0.0, 0.0]         # optional rotation of those axes, radians
        box: {size: [1.0, 0.5, 0.3], offset: [0.0, 0.0, 0.0]}
    """
    if path is None or str(path) == "":
        return anymal()
    import yaml  # only robot-model files need it

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise RobotModelError(f"cannot read robot model {p}: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("gaussians"), list):
        raise RobotModelError(f"{p}: expected a mapping with a 'gaussians' list")
    means, covs = [], []
    try:
        for i, g in enumerate(data["gaussians"]):
            mean = np.asarray(g["mean"], dtype=np.float64).reshape(3)
            scale = np.asarray(g["scale"], dtype=np.float64).reshape(3)
            if np.any(scale <= 0):
                raise RobotModelError(f"{p}: gaussian {i} has a non-positive scale")
            rot = _rpy_matrix(*np.asarray(g.get("rpy", [0, 0, 0]), dtype=np.float64).reshape(3))
            means.append(mean)
            covs.append(rot @ np.diag(scale ** 2) @ rot.T)
        box = data.get("box", {})
        size = np.asarray(box.get("size", [1.0, 0.5, 0.3]), dtype=np.float64)
        offset = np.asarray(box.get("offset", [0.0, 0.0, 0.0]), dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, RobotModelError):
            raise
        raise RobotModelError(f"{p}: malformed robot model: {exc}") from exc
    return RobotModel(np.array(means), np.array(covs), size, offset, name=str(data.get("name", p.stem)))
