"""Synthetic inputs of the ``foci bench`` sweeps: robots of M Gaussians along the body and pillar
fields of N Gaussians at a fixed density."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np


def robot_line(m: int, length: float = 1.0, width: float = 0.5,
               sigma: tuple[float, float, float] = (0.17, 0.125, 0.10), span: float = 0.66):
    """A robot of ``m`` equal Gaussians spread over a ``length`` x ``width`` body (base frame).

    Every Gaussian has ANYmal's front/rear standard deviations ``sigma`` (metres), so the work per
    robot Gaussian is the same for every ``m`` and the sweep isolates the dependence on M.
    ``m`` < 4: one row on the body axis; otherwise two rows at y = +-width / 4 (``m`` even).
    Along the body the centres are evenly spaced over ``span`` metres (ANYmal: -0.33 .. 0.33), a
    single column at x = 0. Box: ``length x width x 0.3`` m centred on the base (ANYmal's), so the
    clearance check is the same for every ``m``.
    """
    from ..robot import RobotModel
    if m < 1:
        raise ValueError("m must be >= 1")
    rows = 1 if m < 4 else 2
    if m % rows:
        raise ValueError(f"m = {m}: use 1-3 or an even number")
    cols = m // rows
    xs = np.linspace(-span / 2, span / 2, cols) if cols > 1 else np.zeros(1)
    ys = np.array([-width / 4, width / 4]) if rows == 2 else np.zeros(1)
    means = np.array([[x, y, 0.0] for x in xs for y in ys])
    cov = np.diag(np.square(np.asarray(sigma, dtype=np.float64)))
    return RobotModel(means, np.repeat(cov[None], m, axis=0), np.array([length, width, 0.3]),
                      np.zeros(3), name=f"line{m}")


@dataclass
class FieldScene:
    """A generated pillar field with its fixed query (see :func:`pillar_field`)."""
    scene: Any  # GaussianScene
    start: np.ndarray
    goal: np.ndarray
    tiles: tuple[int, int]
    description: str


_TILE = 3.0  # metres


_SPACING = 0.18  # surface sampling grid, metres (~45 Gaussians / m^2 of surface)


_PILLAR_HEIGHT = 2.0


def _yaw_quats(theta: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(theta / 2), np.zeros_like(theta), np.zeros_like(theta),
                     np.sin(theta / 2)], axis=1)


def _tile_gaussians(i: int, j: int, seed: int) -> tuple[np.ndarray, ...]:
    """Floor Gaussians of tile (i, j) and its pillar: (means, scales, quats, opacities).

    A pure function of (i, j, seed), so a tile looks the same in every field that contains it.
    """
    from ..geometry import rotmat_to_quat
    rng = np.random.default_rng([seed, i + 100_000, j + 100_000])
    s = _SPACING
    x0, y0 = i * _TILE, j * _TILE - _TILE / 2
    # floor: flat Gaussians on a jittered grid, normal +z, sunk 2 sigma_n below z = 0
    n = int(round(_TILE / s))
    gx, gy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    k = n * n
    fx = x0 + (gx.ravel() + 0.5 + rng.uniform(-0.25, 0.25, k)) * (_TILE / n)
    fy = y0 + (gy.ravel() + 0.5 + rng.uniform(-0.25, 0.25, k)) * (_TILE / n)
    fs = np.column_stack([rng.uniform(0.25, 0.35, k) * s, rng.uniform(0.25, 0.35, k) * s,
                          rng.uniform(0.003, 0.005, k)])
    fm = np.column_stack([fx, fy, -2.0 * fs[:, 2]])
    fq = _yaw_quats(rng.uniform(0.0, math.pi, k))
    # pillar at the tile centre (jittered), side surface only (2 m tall: the robot never sees a top)
    r = rng.uniform(0.2, 0.35)
    cx = x0 + _TILE / 2 + rng.uniform(-0.3, 0.3)
    cy = y0 + _TILE / 2 + rng.uniform(-0.3, 0.3)
    nphi, nz = max(6, int(round(2 * math.pi * r / s))), int(round(_PILLAR_HEIGHT / s))
    ip, iz = np.meshgrid(np.arange(nphi), np.arange(nz), indexing="ij")
    kp = nphi * nz
    phi = (ip.ravel() + 0.5 + rng.uniform(-0.25, 0.25, kp)) * (2 * math.pi / nphi)
    ps = np.column_stack([rng.uniform(0.25, 0.35, kp) * s, rng.uniform(0.25, 0.35, kp) * s,
                          rng.uniform(0.003, 0.005, kp)])
    ps[:, :2] = np.minimum(ps[:, :2], 0.25 * r)  # keep the flat ellipse's sag small on the cylinder
    z = np.clip((iz.ravel() + 0.5 + rng.uniform(-0.25, 0.25, kp)) * (_PILLAR_HEIGHT / nz),
                2 * ps[:, 0], _PILLAR_HEIGHT - 2 * ps[:, 0])
    nrm = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(kp)])
    tan = np.column_stack([-np.sin(phi), np.cos(phi), np.zeros(kp)])
    up = np.tile([0.0, 0.0, 1.0], (kp, 1))
    rot = np.stack([up, tan, nrm], axis=2)  # columns: local x (vertical), y (around), z (normal)
    pq = rotmat_to_quat(rot)
    rad = r - 2.0 * ps[:, 2]
    pm = np.column_stack([cx + rad * nrm[:, 0], cy + rad * nrm[:, 1], z])
    means = np.vstack([fm, pm])
    scales = np.vstack([fs, ps])
    quats = np.vstack([fq, pq])
    opac = rng.uniform(0.6, 1.0, len(means))
    return means, scales, quats, opac


def field_tiles(n_target: int) -> tuple[int, int]:
    """Tiles (along x, along y) of a pillar field with about ``n_target`` Gaussians.

    At least 8 x 3 tiles (24 x 9 m) so the fixed query and its neighbourhood always fit; ``ny``
    odd so the field is symmetric about y = 0; roughly square beyond that.
    """
    per_tile = sum(len(_tile_gaussians(0, j, 0)[0]) for j in range(-2, 3)) / 5.0
    tiles = max(24.0, n_target / per_tile)
    widest = max(3, int(tiles / 8) - (1 - int(tiles / 8) % 2))  # largest odd ny keeping nx >= 8
    ny = max(3, min(int(round(math.sqrt(tiles))) | 1, widest))
    nx = max(8, int(round(tiles / ny)))
    return nx, ny


def pillar_field(n_target: int, seed: int = 0) -> FieldScene:
    """A floor with one pillar per 3 x 3 m tile, ~``n_target`` Gaussians at a FIXED density.

    Tiles are pure functions of their index, so every field contains the same structure around
    the fixed 18 m query ``(-9, 0) -> (9, 0)`` (yaw 0 both ends, z = 0.55 m): six pillars on the
    line y = 0 block it, the robot weaves between the rows y = 0 and y = +-3 m. Only the area
    (and so N) grows; the local density along the path stays the same.
    """
    from ..scenes import PLANNING_HEIGHT
    from ..splat import GaussianScene
    nx, ny = field_tiles(n_target)
    parts = [_tile_gaussians(i, j, seed) for i in range(-(nx // 2), nx - nx // 2)
             for j in range(-(ny // 2), ny // 2 + 1)]
    means, scales, quats, opac = (np.concatenate([p[q] for p in parts]) for q in range(4))
    scene = GaussianScene(means=means, scales=scales, rotations=quats, opacities=opac,
                          name=f"pillar_field_{nx}x{ny}")
    start = np.array([-9.0, 0.0, PLANNING_HEIGHT, 0.0])
    goal = np.array([9.0, 0.0, PLANNING_HEIGHT, 0.0])
    desc = (f"pillar field {nx} x {ny} tiles of {_TILE:g} m ({nx * _TILE:g} x {ny * _TILE:g} m), "
            f"{len(scene)} Gaussians, surface spacing {_SPACING} m")
    return FieldScene(scene, start, goal, (nx, ny), desc)
