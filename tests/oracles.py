"""Independent references for the tests: plain NumPy, extended precision, no jaxdmp code.

Segment/segment distance by exact enumeration of the candidate closest pairs. The squared
distance |P(s) - Q(t)|^2 is a convex quadratic on the square [0, 1]^2, so its minimum is either
the interior critical point (when it exists and lies in the square) or lies on an edge, where
it is the projection of one segment's endpoint onto the other segment. The minimum over these
five candidates is therefore exact.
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
