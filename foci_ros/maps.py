"""Maps: turn what the configuration names (a built-in scene or a splat/point-cloud file) into a
:class:`~foci_ros.splat.GaussianScene` in the map frame.

This is the one loader the CLI, the node, the demo, the soak and the evaluation share.
"""
from __future__ import annotations

import numpy as np

from . import scenes
from .splat import GaussianScene, load_ply


def load_configured(scene_config, name_or_path: str | None = None
                    ) -> tuple[GaussianScene, "scenes.BuiltinScene | None"]:
    """Load the scene a :class:`foci_ros.config.SceneConfig` names: a built-in name or a PLY path.

    The PLY goes through every loading option of the config (opacity and scale filters, crop box,
    similarity transform, point-only sigma, Gaussian-count cap). ``name_or_path`` overrides
    ``scene_config.splat_path``. Returns ``(GaussianScene, BuiltinScene | None)``; the second
    carries the built-in scene's default start and goal. Raises SplatError / ValueError.
    """
    sc = scene_config
    src = name_or_path or sc.splat_path
    if src in scenes.NAMES:
        built = scenes.build(src, seed=sc.seed)
        return built.scene, built
    transform = np.asarray(sc.transform, dtype=np.float64).reshape(4, 4)
    scene = load_ply(src, min_opacity=sc.min_opacity, max_scale=sc.max_scale,
                     crop_min=np.asarray(sc.crop_min), crop_max=np.asarray(sc.crop_max),
                     transform=transform, scale=sc.scale, default_sigma=sc.default_sigma,
                     max_gaussians=sc.max_gaussians)
    return scene, None
