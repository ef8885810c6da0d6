"""The cost's Gaussians at one resolution: small ones merged per cube (moment matching), big ones
split into pieces that fill their ellipsoid; weighted peak measures against the numpy reference."""
import numpy as np
import pytest

from foci_ros.collision import OverlapField, overlap_reference
from foci_ros.merge import merge_gaussians, split_gaussians
from foci_ros.robot import anymal, yaw_rotation


def _random(rng, n, spread=0.3, sigma=(0.005, 0.04)):
    means = rng.uniform(-spread, spread, (n, 3))
    r = np.stack([yaw_rotation(a) for a in rng.uniform(0, np.pi, n)])
    covs = np.einsum("nab,nb,ncb->nac", r, rng.uniform(*sigma, (n, 3)) ** 2, r)
    return means, covs


def test_merge_matches_the_moments_of_each_cube():
    rng = np.random.default_rng(3)
    means, covs = _random(rng, 300)
    w = rng.uniform(0.2, 1.0, 300)
    m, c, wout, owner = merge_gaussians(means, covs, w, 0.1)
    assert len(m) < 300 and len(owner) == 300
    for k in np.unique(owner)[:40]:
        mem = owner == k
        cube = np.floor(means[mem] / 0.1)
        assert np.all(cube == cube[0])                       # one cube per output
        ww = w[mem]
        mu = (ww[:, None] * means[mem]).sum(0) / ww.sum()
        d = means[mem] - mu
        second = (ww[:, None, None] * (covs[mem] + d[:, :, None] * d[:, None, :])).sum(0) / ww.sum()
        np.testing.assert_allclose(m[k], mu, atol=1e-12)
        np.testing.assert_allclose(c[k], second, atol=1e-12)
        assert wout[k] == pytest.approx(ww.sum())
        if mem.sum() == 1:                                   # alone: unchanged
            np.testing.assert_array_equal(c[k], covs[mem][0])
    # other cubes of every neighbour: never merged across
    keys = {tuple(np.floor(x / 0.1).astype(int)) for x in means}
    assert len(m) == len(keys)


def test_merge_keeps_classes_apart_and_big_gaussians_whole():
    rng = np.random.default_rng(4)
    means, covs = _random(rng, 200, spread=0.05)
    covs[:5] = np.eye(3) * 0.3 ** 2                          # bigger than the cube
    classes = np.arange(200) % 2
    m, c, w, owner = merge_gaussians(means, covs, np.ones(200), 0.1, classes=classes)
    for k in np.unique(owner):
        assert len(set(classes[owner == k])) == 1
    assert all(np.sum(owner == owner[i]) == 1 for i in range(5))


def test_split_fills_the_ellipsoid_of_a_big_gaussian():
    r = yaw_rotation(0.7)
    cov = r @ np.diag([0.6, 0.25, 0.004]) ** 2 @ r.T
    small = np.eye(3) * 0.02 ** 2
    m, c, owner = split_gaussians(np.array([[1.0, 2.0, 0.0], [0.0, 0.0, 0.0]]), np.stack([cov, small]), 0.1, 2.0)
    assert np.sum(owner == 1) == 1 and np.allclose(c[owner == 1][0], small)
    pieces = owner == 0
    assert 20 < pieces.sum() < 200
    d = m[pieces] - [1.0, 2.0, 0.0]
    maha = np.einsum("na,ab,nb->n", d, np.linalg.inv(cov), d)
    assert np.all(maha <= 4.0 + 1e-9)                        # inside the 2-sigma ellipsoid
    assert np.all(np.linalg.eigvalsh(c[pieces]).max(axis=1) <= 0.1 ** 2 + 1e-12)
    # the pieces' 2-sigma ellipsoids reach the ends of the long axis
    axis = r[:, 0]
    along = d @ axis
    assert along.max() + 2 * 0.1 == pytest.approx(2 * 0.6, abs=0.2)
    assert along.min() - 2 * 0.1 == pytest.approx(-2 * 0.6, abs=0.2)


@pytest.mark.parametrize("measure", ["peak", "peak_opacity"])
def test_weighted_field_matches_the_reference(measure):
    rng = np.random.default_rng(5)
    means, covs = _random(rng, 400, spread=1.5, sigma=(0.01, 0.2))
    opac = rng.uniform(0.3, 1.0, 400)
    weights = rng.uniform(0.5, 20.0, 400)
    robot = anymal()
    pts = np.c_[rng.uniform(-1.5, 1.5, (12, 2)), np.full(12, 0.3), rng.uniform(-3, 3, 12)]
    ref, ref_pp = overlap_reference(pts, robot, means, covs, measure=measure, opacities=opac, weights=weights)
    field = OverlapField(means, covs, robot, tolerance=1e-10, device="cpu", measure=measure,
                         opacities=opac, weights=weights)
    assert ref > 1.0
    np.testing.assert_allclose(field.per_point(pts), ref_pp, rtol=1e-5, atol=1e-9 * ref)
    # the weights multiply: the same field with weights 1 is the plain sum
    plain = overlap_reference(pts, robot, means, covs, measure=measure, opacities=opac)[1]
    assert not np.allclose(ref_pp, plain)
    with pytest.raises(ValueError):
        OverlapField(means, covs, robot, device="cpu", measure="integral", weights=weights)
    with pytest.raises(ValueError):
        OverlapField(means, covs, robot, device="cpu", measure=measure, weights=-weights)


def test_a_merged_surface_costs_about_what_its_gaussians_cost():
    # a dense wall of tiny Gaussians: the merged field (counting its members) is within 10 %
    # of the unmerged one at the robot's distances; the gradient points the same way
    rng = np.random.default_rng(6)
    y, z = rng.uniform(-1.0, 1.0, 3000), rng.uniform(0.2, 0.9, 3000)
    means = np.c_[np.full(3000, 1.0) + rng.normal(0, 0.01, 3000), y, z]
    covs = np.tile(np.diag([0.003, 0.02, 0.02]) ** 2, (3000, 1, 1))
    m, c, w, _ = merge_gaussians(means, covs, np.ones(3000), 0.1)
    robot = anymal()
    pts = np.array([[x, yy, 0.55, a] for x in (0.2, 0.35, 0.5) for yy in (-0.3, 0.2) for a in (0.0, 1.0)])
    full = OverlapField(means, covs, robot, tolerance=1e-9, device="cpu", measure="peak")
    merged = OverlapField(m, c, robot, tolerance=1e-9, device="cpu", measure="peak", weights=w)
    a, ga = full.evaluate(pts)
    b, gb = merged.evaluate(pts)
    assert len(m) < 400
    # a cube full of Gaussians: the merged peak is a little higher (its amplitude is the count,
    # its covariance the cube's spread)
    ratio = merged.per_point(pts) / full.per_point(pts)
    assert np.all((ratio > 1.0) & (ratio < 1.1)), ratio
    cos = np.sum(ga[:, :2] * gb[:, :2], 1) / np.linalg.norm(ga[:, :2], axis=1) / np.linalg.norm(gb[:, :2], axis=1)
    assert np.all(cos > 0.99)
