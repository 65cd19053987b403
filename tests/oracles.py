"""Independent references for the tests: plain NumPy, extended precision, no jaxdmp code.

Segment/segment distance by exact enumeration of the candidate closest pairs. The squared
distance |P(s) - Q(t)|^2 is a convex quadratic on the square [0, 1]^2, so its minimum is either
the interior critical point (when it exists and lies in the square) or lies on an edge, where
it is the projection of one segment's endpoint onto the other segment. The minimum over these
five candidates is therefore exact.

Kinova Gen3 forward kinematics: the product of the joint transforms of the 7-DOF joint table
in /work/shared/reference/kinova_gen3.md (URDF conventions), written from that table alone.
"""

from __future__ import annotations

import numpy as np

LD = np.longdouble


def point_segment(p, a, b):
    """Closest parameter t on [a, b] to p and the distance (extended precision)."""
    p, a, b = (np.asarray(v, LD) for v in (p, a, b))
    d = b - a
    dd = d @ d
    t = LD(0) if dd == 0 else min(max((p - a) @ d / dd, LD(0)), LD(1))
    return t, np.sqrt(np.sum((a + t * d - p) ** 2))


def segment_segment(a1, b1, a2, b2):
    """(distance between the axes, s, t) of segments [a1, b1] and [a2, b2], by enumeration."""
    a1, b1, a2, b2 = (np.asarray(v, LD) for v in (a1, b1, a2, b2))
    d1, d2, r = b1 - a1, b2 - a2, a1 - a2
    cands = []
    aa, ee, bb, cc, ff = d1 @ d1, d2 @ d2, d1 @ d2, d1 @ r, d2 @ r
    den = aa * ee - bb * bb
    if den > 0:
        s = (bb * ff - cc * ee) / den
        t = (aa * ff - bb * cc) / den
        if 0 <= s <= 1 and 0 <= t <= 1:
            cands.append((s, t))
    for s in (LD(0), LD(1)):
        t, _ = point_segment(a1 + s * d1, a2, b2)
        cands.append((s, t))
    for t in (LD(0), LD(1)):
        s, _ = point_segment(a2 + t * d2, a1, b1)
        cands.append((s, t))
    best = None
    for s, t in cands:
        dist = np.sqrt(np.sum((a1 + s * d1 - a2 - t * d2) ** 2))
        if best is None or dist < best[0]:
            best = (dist, s, t)
    return best


def capsule_distance(a1, b1, r1, a2, b2, r2):
    """Signed distance between two capsules (extended precision, returned as float64)."""
    return float(segment_segment(a1, b1, a2, b2)[0] - LD(r1) - LD(r2))


def capsule_distances(a1, b1, r1, a2, b2, r2):
    """Vectorised over a leading axis of arrays: (n, 3), (n, 3), (n,), ... -> (n,)."""
    return np.array([capsule_distance(*args) for args in zip(a1, b1, r1, a2, b2, r2)])


def dense_segment_distance(a1, b1, a2, b2, n=401):
    """Brute-force grid search over (s, t), then local refinement: a second, cruder oracle."""
    a1, b1, a2, b2 = (np.asarray(v, np.float64) for v in (a1, b1, a2, b2))
    s = np.linspace(0, 1, n)
    P = a1 + s[:, None] * (b1 - a1)
    Q = a2 + s[:, None] * (b2 - a2)
    D = np.linalg.norm(P[:, None, :] - Q[None, :, :], axis=-1)
    i, j = np.unravel_index(np.argmin(D), D.shape)
    si, tj, h = s[i], s[j], 1.0 / (n - 1)
    for _ in range(40):  # shrinking pattern search around the grid minimum
        grid = np.linspace(-h, h, 21)
        ss = np.clip(si + grid, 0, 1)
        tt = np.clip(tj + grid, 0, 1)
        P = a1 + ss[:, None] * (b1 - a1)
        Q = a2 + tt[:, None] * (b2 - a2)
        D = np.linalg.norm(P[:, None, :] - Q[None, :, :], axis=-1)
        i, j = np.unravel_index(np.argmin(D), D.shape)
        si, tj, h = ss[i], tt[j], h / 4
    return float(np.min(D))


# ------------------------------------------------------------------ Kinova Gen3 (7 DOF)

# kinova_gen3.md, 7-DOF joint table, base_link -> end_effector_link: xyz (m), roll (rad; pitch
# and yaw are 0 on every row), joint type. Every movable joint turns about its local z axis.
GEN3_TABLE = (
    ((0, 0, 0.15643), 3.1416, "continuous"),
    ((0, 0.005375, -0.12838), 1.5708, "revolute"),
    ((0, -0.21038, -0.006375), -1.5708, "continuous"),
    ((0, 0.006375, -0.21038), 1.5708, "revolute"),
    ((0, -0.20843, -0.006375), -1.5708, "continuous"),
    ((0, 0.00017505, -0.10593), 1.5708, "revolute"),
    ((0, -0.10593, -0.00017505), -1.5708, "continuous"),
    ((0, 0, -0.061525), 3.14159265358979, "fixed"),
)
# Indices into q of the continuous joints (joints 1, 3, 5, 7).
GEN3_CONTINUOUS = tuple(i for i, (_, _, kind) in enumerate(GEN3_TABLE[:-1])
                        if kind == "continuous")


def rx(a):
    """4x4 rotation about x by `a` rad."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def rz(a):
    """4x4 rotation about z by `a` rad."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def trans(xyz):
    """4x4 translation by `xyz` (m)."""
    t = np.eye(4)
    t[:3, 3] = xyz
    return t


def gen3_fk(q):
    """World <- frame poses of the 9 Gen3 frames (base_link first): q (..., 7) rad ->
    (..., 9, 4, 4), float64, one configuration at a time straight from the table."""
    q = np.asarray(q, np.float64)
    flat = q.reshape(-1, 7)
    out = np.empty((len(flat), 9, 4, 4))
    for k, qk in enumerate(flat):
        t, i = np.eye(4), 0
        out[k, 0] = t
        for f, (xyz, roll, kind) in enumerate(GEN3_TABLE, start=1):
            t = t @ trans(xyz) @ rx(roll)
            if kind != "fixed":
                t = t @ rz(qk[i])
                i += 1
            out[k, f] = t
    return out.reshape(*q.shape[:-1], 9, 4, 4)
