"""NumPy vectorised versions of the kernels, the in-process peer the benchmarks compare with.

The same algorithms as jaxdmp (Ericson's clamped segment/segment solution with the parallel
candidate; nearest obstacle per link), written the way a NumPy user would: broadcasting over
all pairs, `np.where` for the branches.
"""

from __future__ import annotations

import numpy as np


def _fit(s, aa, bb, cc, ff, inv_a, inv_e, deg1, deg2):
    t = np.where(deg2, 0.0, (bb * s + ff) * inv_e)
    s = np.where((t < 0) | deg2, np.clip(-cc * inv_a, 0, 1),
                 np.where(t > 1, np.clip((bb - cc) * inv_a, 0, 1), s))
    return np.where(deg1, 0.0, s), np.clip(t, 0, 1)


def segment_distance(p1, d1, p2, d2):
    """Distance between the axes of segments p1 + s d1 and p2 + t d2, broadcasting (..., 3)."""
    r = p1 - p2
    aa = np.sum(d1 * d1, -1)
    ee = np.sum(d2 * d2, -1)
    bb = np.sum(d1 * d2, -1)
    cc = np.sum(d1 * r, -1)
    ff = np.sum(d2 * r, -1)
    tiny = 1e-20 if p1.dtype == np.float32 else 1e-40
    deg1, deg2 = aa <= tiny, ee <= tiny
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_a = np.where(deg1, 0.0, 1.0 / np.where(deg1, 1.0, aa))
        inv_e = np.where(deg2, 0.0, 1.0 / np.where(deg2, 1.0, ee))
        den = aa * ee - bb * bb
        eps = np.finfo(p1.dtype).eps
        ok = den > 16 * eps * aa * ee
        s_in = np.clip((bb * ff - cc * ee) / np.where(ok, den, 1.0), 0, 1)
    s1, t1 = _fit(np.where(ok, s_in, 0.0), aa, bb, cc, ff, inv_a, inv_e, deg1, deg2)
    s2, t2 = _fit(np.zeros_like(s_in), aa, bb, cc, ff, inv_a, inv_e, deg1, deg2)
    g1 = p2 + t1[..., None] * d2 - p1 - s1[..., None] * d1
    g2 = p2 + t2[..., None] * d2 - p1 - s2[..., None] * d1
    return np.sqrt(np.minimum(np.sum(g1 * g1, -1), np.sum(g2 * g2, -1)))


def capsule_distance(a1, b1, r1, a2, b2, r2):
    """Signed capsule distance, broadcasting: endpoints (..., 3), radii (...)."""
    return segment_distance(a1, b1 - a1, a2, b2 - a2) - r1 - r2


def nearest(a1, b1, r1, a2, b2, r2, mask=None):
    """Per capsule of x (..., N), the nearest capsule of y (..., M): (index, distance)."""
    d = capsule_distance(a1[..., :, None, :], b1[..., :, None, :], r1[..., :, None],
                         a2[..., None, :, :], b2[..., None, :, :], r2[..., None, :])
    if mask is not None:
        d = np.where(mask, d, np.inf)
    idx = np.argmin(d, axis=-1)
    return idx, np.take_along_axis(d, idx[..., None], axis=-1)[..., 0]


def fk(chain, q):
    """Forward kinematics of a jaxdmp Chain in NumPy: q (N, dof) -> world poses (N, F, 4, 4).

    The way a NumPy user writes it: per frame, parent pose @ joint origin @ joint motion
    (Rodrigues rotation about the axis, or a translation along it), batched over N.
    """
    q = np.asarray(q)
    dtype = q.dtype
    n = q.shape[0]
    origins = np.asarray(chain.origins, dtype)
    axes = np.asarray(chain.axes, dtype)
    out = np.empty((n, chain.n_frames, 4, 4), dtype)
    eye = np.eye(4, dtype=dtype)
    for f in range(chain.n_frames):
        p = chain.parents[f]
        parent = np.broadcast_to(eye, (n, 4, 4)) if p < 0 else out[:, p]
        local = np.broadcast_to(origins[f], (n, 4, 4))
        kind, i = chain.joint_types[f], chain.q_index[f]
        if kind in ("revolute", "continuous"):
            k = axes[f]
            c, s = np.cos(q[:, i]), np.sin(q[:, i])
            kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]], dtype)
            motion = np.zeros((n, 4, 4), dtype)
            motion[:, :3, :3] = (np.outer(k, k)[None] + c[:, None, None] * (np.eye(3) - np.outer(
                k, k))[None] + s[:, None, None] * kx[None])
            motion[:, 3, 3] = 1
            local = local @ motion
        elif kind == "prismatic":
            motion = np.broadcast_to(eye, (n, 4, 4)).copy()
            motion[:, :3, 3] = q[:, i, None] * axes[f]
            local = local @ motion
        out[:, f] = parent @ local
    return out
