"""Synthetic indoor captures for the up-axis tests: rooms with a floor AND a ceiling, furniture that
rests on the floor, a camera path on one side, and a corridor tile whose walls outnumber its floor.

Everything is generated in a z-up metric frame and turned into the file frame a capture tool
writes (ARKit / phone LiDAR: y up; COLMAP / INRIA 3DGS: y down; ...).
"""
from __future__ import annotations

import numpy as np

#: map (z up) -> file frame rotations: ``p_file = R @ p_map``; the key names the file's up axis
FRAMES: dict[str, np.ndarray] = {
    "+z": np.eye(3),
    "+y": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),     # ARKit: y up, z towards the viewer
    "-y": np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),     # COLMAP: y down
    "-z": np.diag([1.0, -1.0, -1.0]),
    "+x": np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]]),
    "-x": np.array([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]]),
}


def _rect(rng, origin, u, v, density):
    """Points on the parallelogram origin + a u + b v (a, b in [0, 1]), ``density`` per m^2."""
    u, v = np.asarray(u, float), np.asarray(v, float)
    area = np.linalg.norm(np.cross(u, v))
    k = max(1, int(area * density))
    ab = rng.uniform(0, 1, (k, 2))
    return np.asarray(origin, float) + ab[:, :1] * u + ab[:, 1:] * v


def _box(rng, lo, hi, density, bottom=False):
    """The faces of an axis-aligned box (no bottom face unless asked: it stands on something)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dx, dy, dz = hi - lo
    faces = [_rect(rng, [lo[0], lo[1], hi[2]], [dx, 0, 0], [0, dy, 0], density),
             _rect(rng, lo, [dx, 0, 0], [0, 0, dz], density),
             _rect(rng, [lo[0], hi[1], lo[2]], [dx, 0, 0], [0, 0, dz], density),
             _rect(rng, lo, [0, dy, 0], [0, 0, dz], density),
             _rect(rng, [hi[0], lo[1], lo[2]], [0, dy, 0], [0, 0, dz], density)]
    if bottom:
        faces.append(_rect(rng, lo, [dx, 0, 0], [0, dy, 0], density))
    return np.vstack(faces)


def room(seed=0, size=(5.0, 4.0), height=2.6, density=400.0, floor_seen=0.5, noise=0.005):
    """A furnished room, z up, metres: floor at z = 0, ceiling at ``height``, four walls with a
    door, a table (top 0.75 m, four legs), a bed (0.5 m block), a sofa, a shelf (1.8 m), a lamp
    hanging 0.4 m below the ceiling, and a camera path at 1.3-1.5 m along one side of the room.

    ``floor_seen``: the fraction of the floor's points kept (a phone scan sees less floor than
    ceiling: furniture occludes it).

    Returns:
        (points (N, 3), camera positions (M, 3)).
    """
    rng = np.random.default_rng(seed)
    w, l = size
    h = height
    parts = [
        _rect(rng, [0, 0, 0], [w, 0, 0], [0, l, 0], density * floor_seen),         # floor
        _rect(rng, [0, 0, h], [w, 0, 0], [0, l, 0], density),                       # ceiling
        _rect(rng, [0, 0, 0], [w, 0, 0], [0, 0, h], density),                       # walls
        _rect(rng, [0, l, 0], [w, 0, 0], [0, 0, h], density),
        _rect(rng, [0, 0, 0], [0, l, 0], [0, 0, h], density),
    ]
    east = _rect(rng, [w, 0, 0], [0, l, 0], [0, 0, h], density)
    door = (east[:, 1] > 1.0) & (east[:, 1] < 1.9) & (east[:, 2] < 2.05)
    parts.append(east[~door])
    # furniture resting on the floor
    parts.append(_box(rng, [1.0, 2.0, 0.72], [2.4, 3.0, 0.75], density))            # table top
    for x, y in ((1.05, 2.05), (2.35, 2.05), (1.05, 2.95), (2.35, 2.95)):
        parts.append(_box(rng, [x - 0.03, y - 0.03, 0.0], [x + 0.03, y + 0.03, 0.72], density))
    parts.append(_box(rng, [3.0, 0.2, 0.0], [4.8, 2.2, 0.5], density))              # bed
    parts.append(_box(rng, [0.2, 0.2, 0.0], [2.0, 1.0, 0.45], density))             # sofa seat
    parts.append(_box(rng, [0.2, 0.2, 0.45], [2.0, 0.4, 0.9], density))             # its back
    parts.append(_box(rng, [0.1, 3.5, 0.0], [1.5, 3.9, 1.8], density))              # shelf
    for z in (0.4, 0.8, 1.2):
        parts.append(_rect(rng, [0.1, 3.5, z], [1.4, 0, 0], [0, 0.4, 0], density))
    parts.append(_box(rng, [2.4, 1.8, h - 0.45], [2.8, 2.2, h - 0.4], density))     # lamp
    parts.append(_box(rng, [2.59, 1.99, h - 0.4], [2.61, 2.01, h], density))
    pts = np.vstack(parts)
    pts += rng.normal(0, noise, pts.shape)
    t = np.linspace(0, 1, 40)
    cams = np.column_stack([0.6 + 3.8 * t, np.full_like(t, 3.3) + 0.1 * np.sin(7 * t),
                            1.4 + 0.08 * np.sin(11 * t)])
    return pts, cams


def corridor_tile(seed=0, width=1.4, length=6.0, height=2.5, density=400.0, ceiling=False, noise=0.004):
    """A 3DGS-like tile of a corridor, z up, metres: floor at z = 0, two walls ``width`` apart
    (with a door frame in one), optionally the ceiling; the walls hold more Gaussians than the
    floor (they are taller than the corridor is wide).
    """
    rng = np.random.default_rng(seed)
    parts = [_rect(rng, [0, 0, 0], [length, 0, 0], [0, width, 0], density),
             _rect(rng, [0, 0, 0], [length, 0, 0], [0, 0, height], density)]
    far = _rect(rng, [0, width, 0], [length, 0, 0], [0, 0, height], density)
    door = (far[:, 0] > 2.0) & (far[:, 0] < 2.9) & (far[:, 2] < 2.05)
    parts.append(far[~door])
    parts.append(_box(rng, [2.0, width, 0.0], [2.05, width + 0.1, 2.05], density))   # door frame
    parts.append(_box(rng, [2.85, width, 0.0], [2.9, width + 0.1, 2.05], density))
    parts.append(_box(rng, [0.5, 0.0, 0.0], [1.1, 0.35, 0.9], density))               # a cabinet
    if ceiling:
        parts.append(_rect(rng, [0, 0, height], [length, 0, 0], [0, width, 0], density))
    pts = np.vstack(parts)
    return pts + rng.normal(0, noise, pts.shape)


def to_file(points: np.ndarray, up: str, scale: float = 1.0, offset=(0.3, -1.2, 0.7)) -> np.ndarray:
    """Map-frame points into a file frame whose up axis is ``up`` (``FRAMES``), times ``scale``,
    shifted by ``offset`` (file units)."""
    return scale * np.asarray(points) @ FRAMES[up].T + np.asarray(offset)
