"""Real-capture artifacts for the built-in scenes (opt-in; ``foci scene NAME --artifacts``).

A trained splat of a real place differs from :mod:`foci_ros.scenes`' clean scenes in ways that
break planners tuned on clean scenes: faint floaters at body height, big flat Gaussians (sigma up to 1 m,
many below the ground, tilted so that their 2-sigma ellipsoids reach up into the body's height
band), a slightly tilted ground and a non-metric, y-down reconstruction frame. This module adds
exactly those, deterministically from a seed, to a built-in scene. The clean scenes are not
touched (:func:`foci_ros.scenes.build` stays byte-identical); tests and CI use these, they never
replace the real captures.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .scenes import BuiltinScene
from .geometry import quat_multiply, rotmat_to_quat
from .splat import GaussianScene

__all__ = ["ArtifactScene", "add_artifacts", "Y_DOWN", "FLOATER_DENSITY", "BIG_DENSITY"]

#: Map (z up) -> capture axes (y down): file = (x, -z, y).
Y_DOWN: np.ndarray = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
#: Faint floaters at body height per square metre of floor.
FLOATER_DENSITY: float = 0.3
#: Big flat Gaussians per square metre of floor.
BIG_DENSITY: float = 0.05


@dataclass(eq=False)
class ArtifactScene:
    """A built-in scene with capture artifacts.

    Attributes:
        map_scene: the BuiltinScene with the artifacts added, in the MAP frame (metres, z up;
            the clean scene's start, goal and mesh are unchanged).
        file_scene: the same Gaussians in the capture ("file") frame, as written to disk.
        map_to_file: (4, 4) similarity ``p_file = M[:3, :3] p_map + M[:3, 3]`` whose 3x3 block
            is ``scale * Y_DOWN @ R_tilt``.
        scale: file units per metre.
        tilt_deg: tilt of the ground, degrees (rotation about a horizontal axis).
        n_floaters: faint floaters added (opacity 0.05-0.3, z 0.25-0.85 m).
        n_big: big flat Gaussians added (largest sigma 0.3-1.0 m).
    """
    map_scene: BuiltinScene
    file_scene: GaussianScene
    map_to_file: np.ndarray
    scale: float
    tilt_deg: float
    n_floaters: int
    n_big: int


def _random_quats(rng: np.random.Generator, k: int) -> np.ndarray:
    q = rng.normal(size=(k, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def add_artifacts(built: BuiltinScene, seed: int = 0, *, scale: float = 0.2,
                  tilt_deg: float | None = None, offset=(0.4, -0.3, 0.7)) -> ArtifactScene:
    """Add floaters, big flat Gaussians, a tilt and a y-down, non-metric frame to a scene.

    Args:
        built: a clean built-in scene (map frame, metres).
        seed: artifact RNG seed (independent of the scene's seed).
        scale: file units per metre (0.2: the capture is 5x smaller than the world).
        tilt_deg: ground tilt; default uniform in [2, 3] degrees.
        offset: (3,) translation of the capture frame, file units.

    Returns:
        The ArtifactScene.
    """
    rng = np.random.default_rng([int(seed), 10])
    sc = built.scene
    lo, hi = sc.means.min(axis=0).astype(np.float64), sc.means.max(axis=0).astype(np.float64)
    area = float((hi[0] - lo[0]) * (hi[1] - lo[1]))
    # faint floaters at body height
    kf = max(1, round(FLOATER_DENSITY * area))
    fm = np.column_stack([rng.uniform(lo[0], hi[0], kf), rng.uniform(lo[1], hi[1], kf),
                          rng.uniform(0.25, 0.85, kf)])
    fs = rng.uniform(0.03, 0.15, size=(kf, 3))
    fo = rng.uniform(0.05, 0.3, kf)
    fq = _random_quats(rng, kf)
    # big flat Gaussians: mostly just below the ground, the long axis tilted up to 40 degrees
    kb = max(1, round(BIG_DENSITY * area))
    below = rng.uniform(size=kb) < 0.7
    bz = np.where(below, rng.uniform(-0.6, -0.05, kb), rng.uniform(0.2, 1.8, kb))
    bm = np.column_stack([rng.uniform(lo[0], hi[0], kb), rng.uniform(lo[1], hi[1], kb), bz])
    bs = np.column_stack([rng.uniform(0.3, 1.0, kb), rng.uniform(0.05, 0.3, kb),
                          rng.uniform(0.001, 0.01, kb)])
    bo = rng.uniform(0.2, 0.9, kb)
    yaw = rng.uniform(-math.pi, math.pi, kb)
    tilt = np.radians(rng.uniform(0.0, 40.0, kb))
    rots = np.stack([_axis_angle([-math.sin(y), math.cos(y), 0.0], t) @ _axis_angle([0, 0, 1], y)
                     for y, t in zip(yaw, tilt)])
    bq = rotmat_to_quat(rots)
    scene = GaussianScene(np.vstack([sc.means, fm, bm]), np.vstack([sc.scales, fs, bs]),
                          np.vstack([sc.rotations, fq, bq]),
                          np.concatenate([sc.opacities, fo, bo]), name=f"{sc.name}_artifacts")
    map_scene = BuiltinScene(scene=scene, start=built.start.copy(), goal=built.goal.copy(),
                             mesh_vertices=built.mesh_vertices, mesh_triangles=built.mesh_triangles,
                             description=f"{built.description}; + {kf} faint floaters, {kb} big "
                             "flat Gaussians (artifacts)")
    # capture frame: tilt, y down, scaled, offset
    tdeg = float(rng.uniform(2.0, 3.0)) if tilt_deg is None else float(tilt_deg)
    ax = rng.uniform(-math.pi, math.pi)
    r_tilt = _axis_angle([math.cos(ax), math.sin(ax), 0.0], math.radians(tdeg))
    rot = Y_DOWN @ r_tilt
    m = np.eye(4)
    m[:3, :3] = scale * rot
    m[:3, 3] = np.asarray(offset, dtype=np.float64)
    means = (scene.means.astype(np.float64) @ rot.T) * scale + m[:3, 3]
    q = quat_multiply(rotmat_to_quat(rot)[None, :], scene.rotations.astype(np.float64))
    file_scene = GaussianScene(means, scene.scales.astype(np.float64) * scale, q,
                               scene.opacities, name=scene.name)
    return ArtifactScene(map_scene=map_scene, file_scene=file_scene, map_to_file=m,
                         scale=float(scale), tilt_deg=tdeg, n_floaters=kf, n_big=kb)
