"""Obstacles from point clouds (a depth camera's back-projected points).

`voxel_spheres` reduces an (N, 3) cloud to one sphere per occupied voxel of a grid of edge
`voxel` (m), a padded `Obstacles` set of static capacity: the monitor, the steering field and
the safety layer then see the cloud as they see any sphere set, and a new frame of the camera
never recompiles. Each sphere covers every point of its voxel (its radius is the largest
distance from its centre to them; the centre is the points' centroid or the voxel's centre,
whichever needs the smaller radius, at most voxel * sqrt(3) / 2). So a clearance to the
spheres is never larger than the clearance to the points, and smaller by at most twice the
largest radius: conservative, exact within voxel * sqrt(3).

`point_obstacles` keeps every point (zero-radius spheres, masked padding): the exact nearest
point per link, at the cost of one kernel over all N points per query.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks
from jaxdmp.geometry import sphere
from jaxdmp.world import Obstacles, obstacles

__all__ = ["VoxelSpheres", "point_obstacles", "voxel_spheres"]

_EMPTY = np.iinfo(np.int32).max  # the voxel key of masked-out points and of unused slots


class VoxelSpheres(NamedTuple):
    """Result of `voxel_spheres`.

    Attributes:
        obstacles: Obstacles (..., capacity) spheres, masked where unused.
        count: (...) int32 occupied voxels; more than `capacity` means voxels were dropped
            (the set then does not cover the cloud: raise the capacity).
    """

    obstacles: Obstacles
    count: jax.Array


def _check_cloud(points, mask):
    pts = _checks.check_finite("points", _checks.as_float_array("points", points))
    if pts.ndim < 2 or pts.shape[-1] != 3:
        raise ValueError(f"points: expected (..., N, 3), got shape {tuple(pts.shape)}")
    if mask is None:
        mask = jnp.ones(pts.shape[:-1], bool)
    else:
        mask = jnp.asarray(mask)
        if mask.dtype != bool or mask.shape != pts.shape[:-1]:
            raise ValueError(f"mask: expected a bool array of shape {tuple(pts.shape[:-1])}, "
                             f"got {mask.dtype} of shape {tuple(mask.shape)}")
    return pts, mask


def _voxel_spheres(points, mask, voxel, capacity: int):
    """One cloud: points (N, 3), mask (N,) -> centres (C, 3), radii (C,), valid (C,), count."""
    dtype = points.dtype
    lo = jnp.min(jnp.where(mask[:, None], points, jnp.inf), axis=0)
    lo = jnp.where(jnp.isfinite(lo), lo, 0.0)  # an empty cloud
    ijk = jnp.floor((points - lo) / voxel).astype(jnp.int32)
    ijk = jnp.where(mask[:, None], ijk, _EMPTY)
    # capacity + 1 slots: an occupied voxel in the last one means more than `capacity`.
    keys, inv = jnp.unique(ijk, axis=0, size=capacity + 1, fill_value=_EMPTY,
                           return_inverse=True)
    inv = inv.reshape(-1)
    used = keys[:, 0] != _EMPTY
    count = jnp.sum(used).astype(jnp.int32)
    keys, used = keys[:capacity], used[:capacity]
    member = mask & (inv < capacity)
    seg = jnp.where(member, inv, capacity)  # segment `capacity` collects the rest
    ones = member.astype(dtype)
    n = jax.ops.segment_sum(ones, seg, num_segments=capacity + 1)[:capacity]
    total = jax.ops.segment_sum(points * ones[:, None], seg, num_segments=capacity + 1)
    centroid = total[:capacity] / jnp.maximum(n, 1.0)[:, None]
    centre = lo + (keys.astype(dtype) + 0.5) * voxel

    def reach(c):  # the largest distance of a voxel's points from c (C, 3)
        d = jnp.linalg.norm(points - c[jnp.minimum(seg, capacity - 1)], axis=-1)
        return jax.ops.segment_max(jnp.where(member, d, 0.0), seg,
                                   num_segments=capacity + 1)[:capacity]

    r_mean, r_centre = reach(centroid), reach(centre)
    use_mean = r_mean < r_centre
    c = jnp.where(use_mean[:, None], centroid, centre)
    r = jnp.maximum(jnp.where(use_mean, r_mean, r_centre), 0.0)
    c = jnp.where(used[:, None], c, 0.0)
    return c, jnp.where(used, r, 0.0), used, count


_voxel_spheres_jit = jax.jit(_voxel_spheres, static_argnames=("capacity",))


def voxel_spheres(points, voxel: float, capacity: int, mask=None) -> VoxelSpheres:
    """One covering sphere per occupied voxel (module docstring).

    Args:
        points: (..., N, 3) clouds, m; leading dimensions are independent clouds.
        voxel: grid edge, m (> 0); the grid starts at each cloud's smallest coordinates.
        capacity: spheres per cloud (static: the size of the obstacle set).
        mask: optional (..., N) bool, False for padding points.

    Returns:
        VoxelSpheres. With concrete input, more occupied voxels than `capacity` raise a
        ValueError (under `jit`, check `count`).
    """
    pts, mask = _check_cloud(points, mask)
    voxel = _checks.as_scalar("voxel", voxel, positive=True)
    capacity = _checks.as_int("capacity", capacity, minimum=1)
    lead = pts.shape[:-2]
    fn = lambda p, m: _voxel_spheres_jit(p, m, jnp.asarray(voxel, p.dtype), capacity)  # noqa: E731
    for _ in lead:
        fn = jax.vmap(fn)
    c, r, valid, count = fn(pts, mask)
    counts = _checks.host_values(count)
    if counts is not None and np.any(counts > capacity):
        raise ValueError(f"capacity: {int(np.max(counts))} voxels are occupied, more than "
                         f"capacity {capacity}: raise it or the voxel size")
    return VoxelSpheres(obstacles(sphere(c, r), valid), count)


def point_obstacles(points, mask=None) -> Obstacles:
    """Every point as a zero-radius sphere (..., N), masked where `mask` is False: exact
    distances to the cloud through the same kernels as any sphere set."""
    pts, mask = _check_cloud(points, mask)
    return obstacles(sphere(pts, jnp.zeros(pts.shape[:-1], pts.dtype)), mask)
