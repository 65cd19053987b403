"""Obstacles from point clouds: the voxel spheres cover every point (NumPy check), there is one
per occupied voxel (NumPy's unique), and a capsule's clearance to them brackets its exact
clearance to the points (brute force) within voxel * sqrt(3)."""

import numpy as np
import pytest

import jaxdmp
from jaxdmp import point_clouds as PC
from tests import oracles

RNG = np.random.default_rng(11)


def cloud(n=3000):
    """Points on a tabletop and a box-shaped object, as a depth camera would see them."""
    table = np.column_stack([RNG.uniform(0.2, 0.8, n), RNG.uniform(-0.4, 0.4, n),
                             np.full(n, 0.1) + RNG.normal(0, 0.002, n)])
    face = np.column_stack([np.full(n // 3, 0.45), RNG.uniform(-0.05, 0.05, n // 3),
                            RNG.uniform(0.1, 0.3, n // 3)])
    return np.concatenate([table, face])


def test_voxel_spheres_cover_the_cloud_one_per_voxel():
    pts = cloud()
    mask = RNG.uniform(size=len(pts)) > 0.1
    voxel = 0.04
    res = PC.voxel_spheres(pts, voxel, capacity=512, mask=mask)
    obs = res.obstacles
    valid = np.asarray(obs.mask)
    c, r = np.asarray(obs.capsules.a)[valid], np.asarray(obs.capsules.radius)[valid]
    kept = pts[mask]
    lo = kept.min(0)
    want = len(np.unique(np.floor((kept - lo) / voxel).astype(int), axis=0))
    assert int(res.count) == want == valid.sum()
    d = np.linalg.norm(kept[:, None] - c[None], axis=-1) - r[None]
    assert np.all(d.min(1) <= 1e-6)  # every kept point inside a sphere
    assert np.all(r <= voxel * np.sqrt(3) / 2 + 1e-6)
    # The dropped points need not be covered: the mask really applies.
    assert valid.sum() < 512


def test_clearance_brackets_the_exact_one():
    pts = cloud(2000)
    voxel = 0.03
    obs = PC.voxel_spheres(pts, voxel, capacity=1024).obstacles
    exact = PC.point_obstacles(pts)
    a = RNG.uniform([0.1, -0.5, 0.15], [0.9, 0.5, 0.5], (20, 3))
    b = a + RNG.normal(0, 0.1, (20, 3))
    caps = jaxdmp.Capsule(a, b, np.full(20, 0.03))
    near_s = np.asarray(jaxdmp.nearest(caps, obs.capsules, obs.mask).separation.distance)
    near_p = np.asarray(jaxdmp.nearest(caps, exact.capsules, exact.mask).separation.distance)
    brute = np.array([min(float(oracles.point_segment(p, a[i], b[i])[1]) for p in pts) - 0.03
                      for i in range(20)])
    np.testing.assert_allclose(near_p, brute, atol=1e-9)  # the direct query is exact
    assert np.all(near_s <= brute + 1e-6)  # conservative
    assert np.all(near_s >= brute - voxel * np.sqrt(3) - 1e-6)  # within the stated bound


def test_batches_capacity_and_validation():
    pts = np.stack([cloud(500), cloud(500) + [0.0, 0.0, 0.5]])
    res = PC.voxel_spheres(pts, 0.05, capacity=256)
    assert res.obstacles.mask.shape == (2, 256) and res.count.shape == (2,)
    for k in range(2):
        lo = pts[k].min(0)
        want = len(np.unique(np.floor((pts[k] - lo) / 0.05).astype(int), axis=0))
        assert int(res.count[k]) == want
    with pytest.raises(ValueError, match="capacity"):
        PC.voxel_spheres(pts[0], 0.01, capacity=8)
    with pytest.raises(ValueError, match="voxel"):
        PC.voxel_spheres(pts[0], 0.0, capacity=8)
    with pytest.raises(ValueError, match="points"):
        PC.voxel_spheres(np.zeros((4, 2)), 0.1, capacity=8)
    with pytest.raises(ValueError, match="points"):
        PC.voxel_spheres(np.array([[0.0, np.nan, 0.0]]), 0.1, capacity=8)
    with pytest.raises(ValueError, match="mask"):
        PC.voxel_spheres(pts[0], 0.1, capacity=64, mask=np.ones(3, bool))
    empty = PC.voxel_spheres(pts[0], 0.1, capacity=4, mask=np.zeros(len(pts[0]), bool))
    assert int(empty.count) == 0 and not np.any(np.asarray(empty.obstacles.mask))
