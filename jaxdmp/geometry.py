"""Capsules, spheres and their exact signed distances.

A capsule is the set of points within `radius` of the segment [a, b]; a sphere is a capsule
with a == b. One segment/segment kernel therefore serves sphere-sphere, sphere-capsule and
capsule-capsule. Units are metres throughout.

The closest parameters (s, t) come from Ericson's clamped solution of the 2x2 normal equations
(Real-Time Collision Detection, 5.1.9), compared with the parallel-branch candidate (s = 0,
then re-projected) so that nearly parallel segments, where the normal equations are
ill-conditioned, still get the better of two exact candidates. Everything is branch-free: every
candidate is computed and selected with `jnp.where`, and every division is guarded by a
"double where" so that no unselected branch poisons a gradient with NaN.

Gradients: by the envelope theorem the distance does not depend on how (s, t) move, so the
distance is evaluated at stopped (s, t) with a unit normal that is itself stopped; the witness
points keep their full derivatives (they do move with (s, t)).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxdmp import _checks

__all__ = [
    "Capsule",
    "Nearest",
    "Separation",
    "as_capsule",
    "nearest",
    "pairwise_separation",
    "separation",
    "sphere",
]

# Distance returned for entries that have no valid partner (every candidate masked out):
# finite, so soft minima and penalties downstream stay finite, and far beyond any workspace.
NO_CONTACT = 1.0e6


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Capsule:
    """Segment [a, b] swept by a sphere of `radius`.

    Attributes:
        a: (..., 3) first endpoint, metres.
        b: (..., 3) second endpoint, metres (equal to `a` for a sphere).
        radius: (...) radius, metres, >= 0.
    """

    a: jax.Array
    b: jax.Array
    radius: jax.Array

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(jnp.shape(self.radius))

    @property
    def dtype(self):
        return jnp.result_type(self.a)

    @property
    def axis(self) -> jax.Array:
        """(..., 3) segment vector b - a."""
        return self.b - self.a

    @property
    def length(self) -> jax.Array:
        """(...) segment length (0 for a sphere)."""
        return jnp.sqrt(jnp.sum(self.axis**2, axis=-1))

    def __getitem__(self, index) -> Capsule:
        """Indexes the batch dimensions: `caps[..., 2]`, `caps[mask]`, `caps[:, 1:4]`."""
        idx = index if isinstance(index, tuple) else (index,)
        # An Ellipsis would otherwise reach the xyz axis of the endpoints.
        pidx = (*idx, slice(None)) if any(i is Ellipsis for i in idx) else index
        return Capsule(self.a[pidx], self.b[pidx], self.radius[index])

    def transform(self, pose: jax.Array) -> Capsule:
        """Capsules moved by homogeneous transforms `pose` (..., 4, 4) (world <- local)."""
        rot, trans = pose[..., :3, :3], pose[..., :3, 3]
        return Capsule(
            jnp.einsum("...ij,...j->...i", rot, self.a) + trans,
            jnp.einsum("...ij,...j->...i", rot, self.b) + trans,
            jnp.broadcast_to(self.radius, jnp.broadcast_shapes(self.radius.shape,
                                                              pose.shape[:-2])),
        )


class Separation(NamedTuple):
    """Signed separation of two shapes.

    Attributes:
        distance: (...) signed distance, metres; negative is penetration depth.
        point_x: (..., 3) witness point on the surface of x.
        point_y: (..., 3) witness point on the surface of y; |point_y - point_x| == |distance|.
        normal: (..., 3) unit vector from x towards y (from the closest axis point of x to that
            of y); moving y along it increases the distance. Defined even when the axes touch.
    """

    distance: jax.Array
    point_x: jax.Array
    point_y: jax.Array
    normal: jax.Array


class Nearest(NamedTuple):
    """For each capsule of x, its nearest valid capsule of y.

    Attributes:
        index: (..., N) int32 index into y's last batch axis.
        separation: Separation with leading shape (..., N).
        valid: (..., N) False where no capsule of y was valid (distance is then `NO_CONTACT`).
    """

    index: jax.Array
    separation: Separation
    valid: jax.Array


# ------------------------------------------------------------------ validation (Python side)


def sphere(center, radius) -> Capsule:
    """A sphere as a zero-length capsule. `center` (..., 3), `radius` (...), metres."""
    center = _checks.as_float_array("center", center)
    return as_capsule(Capsule(center, center, radius), "sphere")


def as_capsule(c, name: str = "capsule") -> Capsule:
    """Validates a Capsule and returns it with arrays of one floating dtype, broadcast.

    Raises TypeError for non-capsules or non-numeric fields, ValueError for a last axis other
    than 3, shapes that do not broadcast, non-finite values or negative radii. Value checks are
    skipped for tracers so this is safe inside `jit`/`vmap`/`grad`.
    """
    if not isinstance(c, Capsule):
        raise TypeError(f"{name}: expected a jaxdmp.Capsule, got {type(c).__name__}")
    dtype = _checks.float_dtype(c.a, c.b, c.radius)
    a = _checks.as_float_array(f"{name}.a", c.a, dtype)
    b = _checks.as_float_array(f"{name}.b", c.b, dtype)
    r = _checks.as_float_array(f"{name}.radius", c.radius, dtype)
    _checks.check_last_axis(f"{name}.a", a, 3)
    _checks.check_last_axis(f"{name}.b", b, 3)
    shape = _checks.broadcast_batch(name, a.shape[:-1], b.shape[:-1], r.shape)
    _checks.check_finite(f"{name}.a", a)
    _checks.check_finite(f"{name}.b", b)
    _checks.check_nonnegative(f"{name}.radius", r)
    return Capsule(
        jnp.broadcast_to(a, (*shape, 3)), jnp.broadcast_to(b, (*shape, 3)),
        jnp.broadcast_to(r, shape),
    )


def _same_dtype(x: Capsule, y: Capsule) -> tuple[Capsule, Capsule]:
    dtype = jnp.result_type(x.a, y.a)
    cast = lambda c: jax.tree.map(lambda v: v.astype(dtype), c)  # noqa: E731
    return cast(x), cast(y)


# --------------------------------------------------------------------- kernels (pure, jit)


def _tiny_length(dtype) -> float:
    """Length below which a segment or a separation vector counts as zero, metres.

    Far below any physical scale yet large enough that 1/length cannot overflow in gradients.
    """
    return 1e-10 if jnp.finfo(dtype).bits <= 32 else 1e-20


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _split(x):
    """(..., 3) -> tuple of three (...) component arrays (XLA vectorises them far better)."""
    return x[..., 0], x[..., 1], x[..., 2]


def _segment_params(p1, d1, p2, d2, tiny_sq):
    """Closest parameters (s, t) in [0, 1] of P(s) = p1 + s d1 and Q(t) = p2 + t d2.

    All arguments are 3-tuples of broadcastable component arrays. Returns (s, t, diff) with
    diff = Q(t) - P(s) as a 3-tuple.
    """
    r = tuple(p1[i] - p2[i] for i in range(3))
    aa, ee, bb = _dot(d1, d1), _dot(d2, d2), _dot(d1, d2)
    cc, ff = _dot(d1, r), _dot(d2, r)
    deg1, deg2 = aa <= tiny_sq, ee <= tiny_sq
    inv_a = jnp.where(deg1, 0.0, 1.0 / jnp.where(deg1, 1.0, aa))
    inv_e = jnp.where(deg2, 0.0, 1.0 / jnp.where(deg2, 1.0, ee))

    def fit(s):
        # t optimal for s; where it leaves [0, 1] clamp it and re-solve s for the clamped t.
        # A point-like second segment pins t = 0: s must then be the projection, not the
        # guess (the trap of general-case code with e = 0).
        t = jnp.where(deg2, 0.0, (bb * s + ff) * inv_e)
        s = jnp.where((t < 0.0) | deg2, jnp.clip(-cc * inv_a, 0.0, 1.0),
                      jnp.where(t > 1.0, jnp.clip((bb - cc) * inv_a, 0.0, 1.0), s))
        return jnp.where(deg1, 0.0, s), jnp.clip(t, 0.0, 1.0)

    def gap(s, t):
        return tuple(p2[i] + t * d2[i] - p1[i] - s * d1[i] for i in range(3))

    # Candidate 1: interior solution of the normal equations (Ericson).
    den = aa * ee - bb * bb
    eps = jnp.finfo(jnp.result_type(aa)).eps
    parallel = den <= eps * aa * ee
    s_in = jnp.clip((bb * ff - cc * ee) / jnp.where(parallel, 1.0, den), 0.0, 1.0)
    s1, t1 = fit(jnp.where(parallel, 0.0, s_in))
    # Candidate 2: the parallel-branch solution; exact for parallel segments, and the better
    # one near parallel, where candidate 1's s is dominated by rounding.
    s2, t2 = fit(jnp.zeros_like(s_in))
    g1, g2 = gap(s1, t1), gap(s2, t2)
    take2 = _dot(g2, g2) < _dot(g1, g1)
    s = jnp.where(take2, s2, s1)
    t = jnp.where(take2, t2, t1)
    diff = tuple(jnp.where(take2, g2[i], g1[i]) for i in range(3))
    return s, t, diff


def _unit_or(v, fallback, tiny_sq):
    """v / |v| where |v|^2 > tiny_sq, else `fallback` (3-tuples); safe under autodiff."""
    vv = _dot(v, v)
    ok = vv > tiny_sq
    inv = jnp.where(ok, jax.lax.rsqrt(jnp.where(ok, vv, 1.0)), 0.0)
    return tuple(jnp.where(ok, v[i] * inv, fallback[i]) for i in range(3)), ok


def _cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _fallback_normal(d1, d2, tiny_sq):
    """A deterministic unit normal for when the axes meet: d1 x d2, else a perpendicular of d1
    (or of d2), else +z."""
    zero, one = jnp.zeros_like(d1[0]), jnp.ones_like(d1[0])
    ez = (zero, zero, one)

    def perpendicular(d):
        # Cross with the coordinate axis least aligned with d (never parallel to it).
        use_x = jnp.abs(d[0]) <= jnp.maximum(jnp.abs(d[1]), jnp.abs(d[2]))
        helper = (jnp.where(use_x, one, zero), jnp.where(use_x, zero, one), zero)
        return _cross(d, helper)

    n, _ = _unit_or(perpendicular(d2), ez, tiny_sq)
    n, _ = _unit_or(perpendicular(d1), n, tiny_sq)
    n, _ = _unit_or(_cross(d1, d2), n, tiny_sq)
    return n


def _separation(x: Capsule, y: Capsule) -> Separation:
    dtype = x.dtype
    tiny = _tiny_length(dtype)
    tiny_sq = tiny * tiny
    p1, q1 = _split(x.a), _split(x.b)
    p2, q2 = _split(y.a), _split(y.b)
    d1 = tuple(q1[i] - p1[i] for i in range(3))
    d2 = tuple(q2[i] - p2[i] for i in range(3))
    s, t, diff = _segment_params(p1, d1, p2, d2, tiny_sq)
    normal, _ = _unit_or(diff, _fallback_normal(d1, d2, tiny_sq), tiny_sq)

    # Distance by the envelope theorem: stopped (s, t) and a stopped unit normal give the exact
    # gradient wherever the distance is differentiable, and a finite subgradient elsewhere.
    sg = jax.lax.stop_gradient
    s0, t0, n0 = sg(s), sg(t), tuple(sg(c) for c in normal)
    gap0 = tuple(p2[i] + t0 * d2[i] - p1[i] - s0 * d1[i] for i in range(3))
    norm0 = jnp.sqrt(sg(_dot(diff, diff)))
    axis_distance = norm0 + _dot(gap0, n0) - sg(_dot(gap0, n0))
    distance = axis_distance - x.radius - y.radius

    px = jnp.stack([p1[i] + s * d1[i] + x.radius * normal[i] for i in range(3)], axis=-1)
    py = jnp.stack([p2[i] + t * d2[i] - y.radius * normal[i] for i in range(3)], axis=-1)
    return Separation(distance, px, py, jnp.stack(normal, axis=-1))


def _pair_distance(x: Capsule, y: Capsule) -> jax.Array:
    """Signed distance only (no witnesses), for reductions; values only, no gradient use."""
    tiny_sq = _tiny_length(x.dtype) ** 2
    p1, q1 = _split(x.a), _split(x.b)
    p2, q2 = _split(y.a), _split(y.b)
    d1 = tuple(q1[i] - p1[i] for i in range(3))
    d2 = tuple(q2[i] - p2[i] for i in range(3))
    _, _, diff = _segment_params(p1, d1, p2, d2, tiny_sq)
    return jnp.sqrt(_dot(diff, diff)) - x.radius - y.radius


def _expand_pairs(x: Capsule, y: Capsule) -> tuple[Capsule, Capsule]:
    """x (..., N), y (..., M) -> x (..., N, 1), y (..., 1, M)."""
    xe = jax.tree.map(lambda v, k: jnp.expand_dims(v, k), x, Capsule(-2, -2, -1))
    ye = jax.tree.map(lambda v, k: jnp.expand_dims(v, k), y, Capsule(-3, -3, -2))
    return xe, ye


def _nearest(x: Capsule, y: Capsule, mask) -> Nearest:
    xe, ye = _expand_pairs(x, y)
    d_all = jax.lax.stop_gradient(_pair_distance(xe, ye))  # (..., N, M)
    if mask is not None:
        d_all = jnp.where(mask, d_all, jnp.inf)
    index = jnp.argmin(d_all, axis=-1).astype(jnp.int32)  # (..., N)
    valid = jnp.isfinite(jnp.take_along_axis(d_all, index[..., None], axis=-1)[..., 0])
    # Recompute only the winners, with witnesses and gradients.
    lead = index.shape[:-1]
    gather = lambda v: jnp.take_along_axis(  # noqa: E731
        jnp.broadcast_to(v, (*lead, *v.shape[-2:])), index[..., None], axis=-2)
    y_near = Capsule(gather(y.a), gather(y.b), gather(y.radius[..., None])[..., 0])
    sep = _separation(x, y_near)
    far = jnp.asarray(NO_CONTACT, sep.distance.dtype)
    sep = sep._replace(distance=jnp.where(valid, sep.distance, far))
    return Nearest(index, sep, valid)


_separation_jit = jax.jit(_separation)
_pairwise_jit = jax.jit(lambda x, y: _separation(*_expand_pairs(x, y)))
_nearest_jit = jax.jit(_nearest)


# --------------------------------------------------------------------------- public API


def separation(x: Capsule, y: Capsule) -> Separation:
    """Signed separation of capsules `x` and `y`, broadcasting over leading dimensions.

    Args:
        x, y: Capsules with broadcastable batch shapes (spheres are zero-length capsules).

    Returns:
        Separation with batch shape broadcast(x.batch_shape, y.batch_shape): `distance` (...)
        (negative is penetration depth), witness points `point_x`, `point_y` (..., 3) on the two
        surfaces, and the unit `normal` (..., 3) from x towards y.
    """
    x, y = _same_dtype(as_capsule(x, "x"), as_capsule(y, "y"))
    _checks.broadcast_batch("separation(x, y)", x.batch_shape, y.batch_shape)
    return _separation_jit(x, y)


def _check_sets(x, y):
    x, y = _same_dtype(as_capsule(x, "x"), as_capsule(y, "y"))
    if not x.batch_shape or not y.batch_shape:
        raise ValueError("x and y need a set axis: shapes (..., N) and (..., M)")
    _checks.broadcast_batch("x and y leading dims", x.batch_shape[:-1], y.batch_shape[:-1])
    return x, y


def pairwise_separation(x: Capsule, y: Capsule) -> Separation:
    """Every capsule of x (..., N) against every capsule of y (..., M): Separation (..., N, M)."""
    x, y = _check_sets(x, y)
    return _pairwise_jit(x, y)


def nearest(x: Capsule, y: Capsule, mask=None) -> Nearest:
    """For each capsule of x (..., N), the nearest valid capsule of y (..., M).

    Args:
        x: Capsules (..., N), e.g. the links of many arms.
        y: Capsules (..., M), e.g. obstacles padded to a fixed capacity.
        mask: optional bool, broadcastable to (..., N, M) (so (..., M) for padded obstacle sets
            needs a new axis: pass `mask[..., None, :]`), True where a pair counts.

    Returns:
        Nearest: `index` (..., N), `separation` (..., N) with witnesses and gradients of the
        winning pair, `valid` (..., N). Entries with no valid partner have distance NO_CONTACT.
    """
    x, y = _check_sets(x, y)
    if mask is not None:
        mask = jnp.asarray(mask)
        if mask.dtype != jnp.bool_:
            raise TypeError(f"mask: expected a bool array, got dtype {mask.dtype}")
        pair_shape = (*jnp.broadcast_shapes(x.batch_shape[:-1], y.batch_shape[:-1]),
                      x.batch_shape[-1], y.batch_shape[-1])
        try:
            jnp.broadcast_shapes(mask.shape, pair_shape)
        except ValueError as err:
            raise ValueError(f"mask: shape {mask.shape} does not broadcast to the pair shape "
                             f"{pair_shape}") from err
    return _nearest_jit(x, y, mask)
