"""Oriented boxes, and the exact signed distance between a capsule and a box.

A `Box` is a centre, a rotation (its columns are the box's axes in world coordinates) and
three half-extents; batch dimensions lead, as for `Capsule`. `capsule_box_separation` gives
the signed distance of a capsule (segment a-b swept by a sphere of radius r) to a box, with
witness points and a normal, exact up to rounding, differentiable, NaN-free for every finite
input (zero-length capsules, flat or point boxes, segments on a face, edge or corner).

Why it is exact. In the box frame the segment is x(t) = p + t d, t in [0, 1], and the box's
signed distance function SDF(x) = |max(q, 0)| + min(max_i q_i, 0), q_i = |x_i| - h_i, is
convex, so its minimum over the segment is attained at one of finitely many candidates:
- outside the box, SDF^2 is piecewise quadratic in t, with breakpoints where |x_i(t)| = h_i
  (six, from the three slabs): the minimum lies at a breakpoint, an end, or the stationary
  point of one piece (a closed form, clipped to the piece);
- inside, SDF = max_i q_i(t) is the maximum of six linear functions of t (+-x_i(t) - h_i):
  its minimum lies at an end or where two of them cross (15 pairs).
Every candidate is a point of the segment, so the smallest SDF over the candidates is the
minimum itself. The candidates are closed forms of the inputs and the winner is picked by an
argmin: the distance's gradient is the derivative of the winner's closed form (Danskin: at a
smooth minimum the t-derivative vanishes; at a kink the kink is tracked), checked against
central differences. Fixed work per pair (8 + 7 + 17 candidates), no iteration.

Boxes as obstacles: `jaxdmp.obstacles(..., boxes=Box (..., B), box_mask=...)` holds them in
their own padded, masked block beside the capsules; `jaxdmp.solids` gives each link its
nearest box (the selection by value, then the winner's exact, differentiable separation), for
the monitor, the steering field and the safety layer, as for every solid kind.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks
from jaxdmp._vec import guarded_rsqrt
from jaxdmp.geometry import Capsule, Separation, as_capsule

__all__ = ["Box", "box", "capsule_box_separation", "check_box"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Box:
    """A batch of oriented boxes.

    Attributes:
        center: (..., 3) centre, m.
        rotation: (..., 3, 3) world-from-box rotation: column i is the box's axis i.
        half_extents: (..., 3) half side lengths along the box axes, m (>= 0).
    """

    center: jax.Array
    rotation: jax.Array
    half_extents: jax.Array


def box(center, half_extents, rotation=None) -> Box:
    """A validated Box (rotation default: the world axes); leading dimensions broadcast."""
    dtype = _checks.float_dtype(_checks.as_array("center", center),
                                _checks.as_array("half_extents", half_extents))
    c = _checks.check_finite("center", _checks.as_float_array("center", center, dtype))
    h = _checks.check_finite("half_extents",
                             _checks.as_float_array("half_extents", half_extents, dtype))
    _checks.check_last_axis("center", c, 3)
    _checks.check_last_axis("half_extents", h, 3)
    hv = _checks.host_values(h)
    if hv is not None and np.any(hv < 0):
        raise ValueError("half_extents: expected values >= 0")
    if rotation is None:
        rot = jnp.broadcast_to(jnp.eye(3, dtype=dtype), (*c.shape[:-1], 3, 3))
    else:
        rot = _checks.rotation_matrix("rotation", rotation, dtype)
    shape = jnp.broadcast_shapes(c.shape[:-1], h.shape[:-1], rot.shape[:-2])
    return Box(jnp.broadcast_to(c, (*shape, 3)), jnp.broadcast_to(rot, (*shape, 3, 3)),
               jnp.broadcast_to(h, (*shape, 3)))


def _safe_div(num, den, tiny):
    """num / den where |den| > tiny, else 0 (and a zero gradient there)."""
    ok = jnp.abs(den) > tiny
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def _sdf(x, h, tiny):
    """Box signed distance of points x (..., K, 3) in the box frame, half extents h (..., 1, 3)."""
    q = jnp.abs(x) - h
    out = jnp.maximum(q, 0.0)
    ss = jnp.sum(out * out, axis=-1)
    pos = ss > tiny * tiny
    outside = jnp.where(pos, jnp.sqrt(jnp.where(pos, ss, 1.0)), 0.0)
    return outside + jnp.minimum(jnp.max(q, axis=-1), 0.0)


# Batcher's odd-even merge network for 8 keys (19 compare-exchanges): element-wise min / max
# on the whole batch, where XLA:CPU's sort runs a comparator loop per row.
_NETWORK8 = ((0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (1, 2), (5, 6),
             (0, 4), (1, 5), (2, 6), (3, 7), (2, 4), (3, 5), (1, 2), (3, 4), (5, 6))


def _sort8(v):
    """(..., 8) sorted ascending along the last axis (a sorting network)."""
    keys = [v[..., i] for i in range(8)]
    for i, j in _NETWORK8:
        keys[i], keys[j] = jnp.minimum(keys[i], keys[j]), jnp.maximum(keys[i], keys[j])
    return jnp.stack(keys, axis=-1)


def _candidates(p, d, h, tiny):
    """(..., K) candidate parameters t in [0, 1] (module docstring)."""
    p, d, h = p[..., None, :], d[..., None, :], h[..., None, :]
    # Slab breakpoints: x_i(t) = +-h_i.
    lo = _safe_div(-h - p, d, tiny)[..., 0, :]
    hi = _safe_div(h - p, d, tiny)[..., 0, :]
    ends = jnp.zeros_like(lo[..., :2]).at[..., 1].set(1.0)
    breaks = jnp.clip(jnp.concatenate([ends, lo, hi], axis=-1), 0.0, 1.0)  # (..., 8)
    knots = _sort8(breaks)
    t0, t1 = knots[..., :-1], knots[..., 1:]  # the 7 pieces
    mid = 0.5 * (t0 + t1)
    x_mid = p + mid[..., None] * d  # (..., 7, 3)
    active = jnp.abs(x_mid) > h
    s = jnp.where(x_mid >= 0, 1.0, -1.0)
    # Stationary point of sum_active (s_i (p_i + t d_i) - h_i)^2 on each piece.
    num = -jnp.sum(jnp.where(active, s * d * (s * p - h), 0.0), axis=-1)
    den = jnp.sum(jnp.where(active, d * d, 0.0), axis=-1)
    stationary = jnp.clip(_safe_div(num, den, tiny * tiny), t0, t1)
    # Inside: where two of the six lines l(t) = sigma (p_i + t d_i) - h_i cross.
    pairs = list(itertools.combinations(range(6), 2))
    sig = jnp.asarray([1.0, 1.0, 1.0, -1.0, -1.0, -1.0], d.dtype)
    axis = np.array([0, 1, 2, 0, 1, 2])
    a_lin = sig * d[..., 0, axis]  # slopes (..., 6)
    b_lin = sig * p[..., 0, axis] - h[..., 0, axis]
    ii = np.array([i for i, _ in pairs])
    jj = np.array([j for _, j in pairs])
    cross = jnp.clip(_safe_div(b_lin[..., jj] - b_lin[..., ii], a_lin[..., ii] - a_lin[..., jj],
                               tiny), 0.0, 1.0)
    return jnp.concatenate([breaks, stationary, cross], axis=-1)


def capsule_box_kernel(a, b, r, center, rotation, half):
    """Separation of capsules (a, b, r) and boxes, all broadcast to one batch shape."""
    dtype = a.dtype
    tiny = float(jnp.finfo(dtype).tiny) ** 0.5
    eps_sq = float(jnp.finfo(dtype).eps) ** 2
    rt = jnp.swapaxes(rotation, -1, -2)
    p = jnp.einsum("...ij,...j->...i", rt, a - center)  # the segment in the box frame
    d = jnp.einsum("...ij,...j->...i", rt, b - a)
    # The candidates' closed forms are differentiable in p, d, h; the winner is chosen by
    # value (no gradient through the choice) and keeps its closed form's gradient.
    t_all = _candidates(p, d, half, tiny)
    sg = jax.lax.stop_gradient
    xs = sg(p)[..., None, :] + sg(t_all)[..., None] * sg(d)[..., None, :]
    k = jnp.argmin(_sdf(xs, sg(half)[..., None, :], tiny), axis=-1)
    t_star = jnp.take_along_axis(t_all, k[..., None], axis=-1)[..., 0]
    x = p + t_star[..., None] * d  # the axis point nearest the box (box frame)
    sdf = _sdf(x[..., None, :], half[..., None, :], tiny)[..., 0]
    # The box's witness point: the clamp (outside) or the nearest face (inside).
    q = jnp.abs(x) - half
    face = jnp.argmax(q, axis=-1)
    sign = jnp.where(jnp.take_along_axis(x, face[..., None], -1)[..., 0] >= 0, 1.0, -1.0)
    m = jax.nn.one_hot(face, 3, dtype=dtype) * sign[..., None]  # outward face normal
    clamp = jnp.clip(x, -half, half)
    inside = jnp.all(q <= 0.0, axis=-1)
    on_face = jnp.where(m != 0, m * half, x)  # x moved onto its nearest face
    y_local = jnp.where(inside[..., None], on_face, clamp)
    gap = y_local - x
    gg = jnp.sum(gap * gap, axis=-1)
    ok = (gg > eps_sq * jnp.maximum(jnp.sum(half * half, -1), 1.0)) & ~inside
    unit = gap * guarded_rsqrt(gg, ok)[..., None]
    n_local = jnp.where(ok[..., None], unit, -m)  # from the capsule towards the box
    world = lambda v: jnp.einsum("...ij,...j->...i", rotation, v)  # noqa: E731
    normal = world(n_local)
    axis_point = world(x) + center
    point_y = world(y_local) + center
    point_x = axis_point + r[..., None] * normal
    return Separation(sdf - r, point_x, point_y, normal)


_capsule_box_jit = jax.jit(capsule_box_kernel)


def capsule_box_separation(capsule: Capsule, box: Box) -> Separation:
    """Signed separation of capsules and boxes (leading dimensions broadcast).

    Returns a Separation: distance (...), point_x, point_y on the box's surface, normal from
    the capsule towards the box (moving the box along it increases the distance);
    |point_y - point_x| = |distance|. Apart, the distance equals coal's and point_x lies on
    the capsule's surface. Penetrating, the distance is minus the depth of the capsule's
    deepest axis point inside the box, minus r (the box's signed distance field on the
    capsule: continuous through contact, and never deeper than the translation that separates
    the shapes, coal's EPA depth), and point_x = that axis point + r normal.
    """
    capsule = as_capsule(capsule)
    if not isinstance(box, Box):
        raise TypeError(f"box: expected a jaxdmp Box (see jaxdmp.boxes.box), got "
                        f"{type(box).__name__}")
    dtype = jnp.result_type(capsule.a, box.center)
    shape = jnp.broadcast_shapes(capsule.a.shape[:-1], box.center.shape[:-1])
    bc = lambda v, tail: jnp.broadcast_to(jnp.asarray(v, dtype), (*shape, *tail))  # noqa: E731
    return _capsule_box_jit(bc(capsule.a, (3,)), bc(capsule.b, (3,)), bc(capsule.radius, ()),
                            bc(box.center, (3,)), bc(box.rotation, (3, 3)),
                            bc(box.half_extents, (3,)))


def check_box(bx, name: str = "box") -> Box:
    """The Python-boundary checks of a Box built by hand: finite fields of the right shapes,
    half extents >= 0, rotations orthonormal (where the values are on the host)."""
    if not isinstance(bx, Box):
        raise TypeError(f"{name}: expected a jaxdmp Box (see jaxdmp.boxes.box), got "
                        f"{type(bx).__name__}")
    for f, tail in (("center", (3,)), ("half_extents", (3,)), ("rotation", (3, 3))):
        v = _checks.check_finite(f"{name}.{f}", _checks.as_array(f"{name}.{f}", getattr(bx, f)))
        if tuple(np.shape(v)[-len(tail):]) != tail:
            raise ValueError(f"{name}.{f}: expected shape (..., {', '.join(map(str, tail))}), "
                             f"got {tuple(np.shape(v))}")
    hv = _checks.host_values(bx.half_extents)
    if hv is not None and np.any(np.asarray(hv) < 0):
        raise ValueError(f"{name}.half_extents: expected values >= 0")
    _checks.rotation_matrix(f"{name}.rotation", bx.rotation,
                            _checks.float_dtype(_checks.as_array(f"{name}.rotation",
                                                                 bx.rotation)))
    shapes = [tuple(np.shape(bx.center)[:-1]), tuple(np.shape(bx.half_extents)[:-1]),
              tuple(np.shape(bx.rotation)[:-2])]
    if len(set(shapes)) != 1:
        raise ValueError(f"{name}: center, half_extents and rotation must share their batch "
                         f"shape, got {shapes}")
    return bx
