"""foci_ros: FOCI orientation-aware trajectory planning on 3D Gaussian splats."""

__version__ = "0.1.0"
