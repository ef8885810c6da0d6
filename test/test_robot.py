"""Robot model: transforms, YAML loading, validation."""
import math

import numpy as np
import pytest

from foci_ros.robot import RobotModelError, anymal, bounding_gaussian, load_robot


def test_world_gaussians_rotate_means_and_covariances():
    r = anymal()
    means, covs = r.world_gaussians(np.array([1.0, 2.0, 0.5, math.pi / 2]))
    np.testing.assert_allclose(means[0, 0], [1.0, 2.33, 0.5], atol=1e-12)  # front now along +y
    np.testing.assert_allclose(covs[0, 0, 0, 0], 0.125 ** 2, atol=1e-12)  # across-body variance on x
    np.testing.assert_allclose(covs[0, 0, 1, 1], 0.17 ** 2, atol=1e-12)


def test_anymal_covers_its_box():
    r = anymal()
    assert r.n_gaussians == 3
    front = r.means[0, 0] + 2 * math.sqrt(r.covariances[0, 0, 0])
    assert front >= 0.5 - 1e-9 and r.half_width == 0.25


def test_bounding_gaussian_is_yaw_invariant():
    b = bounding_gaussian(anymal())
    _, c0 = b.world_gaussians(np.array([0, 0, 0, 0.0]))
    _, c1 = b.world_gaussians(np.array([0, 0, 0, 1.2]))
    np.testing.assert_allclose(c0, c1, atol=1e-12)


def test_load_robot_yaml(tmp_path):
    p = tmp_path / "r.yaml"
    p.write_text("name: box\ngaussians:\n  - mean: [0.1, 0, 0]\n    scale: [0.2, 0.1, 0.1]\n"
                 "    rpy: [0, 0, 1.5707963267948966]\nbox: {size: [0.6, 0.4, 0.3]}\n")
    r = load_robot(p)
    assert r.name == "box" and r.n_gaussians == 1
    np.testing.assert_allclose(np.diag(r.covariances[0]), [0.01, 0.04, 0.01], atol=1e-12)
    assert load_robot("").name == "anymal"


@pytest.mark.parametrize("text, match", [
    ("gaussians: []\n", "M >= 1"),
    ("gaussians:\n  - mean: [0, 0, 0]\n    scale: [0.1, -0.1, 0.1]\n", "non-positive"),
    ("gaussians:\n  - mean: [0, 0]\n    scale: [0.1, 0.1, 0.1]\n", "malformed"),
    ("nothing: 1\n", "gaussians"),
])
def test_load_robot_rejects_bad_files(tmp_path, text, match):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(RobotModelError, match=match):
        load_robot(p)
