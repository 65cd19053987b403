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
import numpy as np
from jax.custom_derivatives import SymbolicZero

from jaxdmp import _checks
from jaxdmp._fusion import materialize
from jaxdmp._vec import cross, dot, guarded_rsqrt, split, stack, tiny_length

__all__ = [
    "NO_CONTACT",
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
"""Distance, metres, of an entry with no valid partner (every candidate masked out)."""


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
        return capsule_batch_shape(self)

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
        shape = capsule_batch_shape(self)
        a = jnp.broadcast_to(jnp.asarray(self.a), (*shape, 3))
        b = jnp.broadcast_to(jnp.asarray(self.b), (*shape, 3))
        return Capsule(a[pidx], b[pidx], jnp.broadcast_to(jnp.asarray(self.radius), shape)[index])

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
    """A sphere as a zero-length capsule. `center` (..., 3), `radius` (...), metres.

    Examples:
        >>> import numpy as np, jaxdmp
        >>> ball = jaxdmp.sphere([0.0, 0.0, 1.0], 0.5)
        >>> ball.a.tolist() == ball.b.tolist(), float(ball.length), ball.batch_shape
        (True, 0.0, ())

        A batch of 4 spheres of one radius (`radius` broadcasts against `center`'s batch):

        >>> jaxdmp.sphere(np.zeros((4, 3)), 0.1).batch_shape
        (4,)
    """
    center = _checks.as_array("center", center)
    _checks.check_last_axis("center", center, 3)
    radius = _checks.as_array("radius", radius)
    _checks.broadcast_named(("center", np.shape(center)[:-1]), ("radius", np.shape(radius)))
    _checks.check_finite("center", center)
    _checks.check_nonnegative("radius", radius)
    return Capsule(center, center, radius)


def as_capsule(c, name: str = "capsule") -> Capsule:
    """Validates a Capsule at the Python boundary and returns it with array fields.

    Raises TypeError for non-capsules or non-numeric fields, ValueError for a last axis other
    than 3, shapes that do not broadcast, non-finite values or negative radii. Value checks are
    skipped for tracers so this is safe inside `jit`/`vmap`/`grad`. No device work is done:
    casting to one dtype and broadcasting happen inside the jitted kernels.
    """
    if not isinstance(c, Capsule):
        raise TypeError(f"{name}: expected a jaxdmp.Capsule, got {type(c).__name__}")
    a = _checks.as_array(f"{name}.a", c.a)
    b = a if c.b is c.a else _checks.as_array(f"{name}.b", c.b)  # a sphere's b is its a
    r = _checks.as_array(f"{name}.radius", c.radius)
    sa, sb, sr = np.shape(a), np.shape(b), np.shape(r)
    if not (sa and sa[-1] == 3 and sb and sb[-1] == 3 and sa == sb
            and (sr == () or sr == sa[:-1])):  # else the general checks, with their messages
        _checks.check_last_axis(f"{name}.a", a, 3)
        _checks.check_last_axis(f"{name}.b", b, 3)
        _checks.broadcast_named((f"{name}.a", sa[:-1]), (f"{name}.b", sb[:-1]),
                                (f"{name}.radius", sr))
    if not (_checks.values_pass(a) and (b is a or _checks.values_pass(b))
            and _checks.values_pass(r, "nonnegative")):  # the named checks, for the message
        _checks.check_finite(f"{name}.a", a)
        _checks.check_finite(f"{name}.b", b)
        _checks.check_nonnegative(f"{name}.radius", r)
    return Capsule(a, b, r)


def capsule_batch_shape(c: Capsule) -> tuple[int, ...]:
    return _checks.broadcast_batch("capsule fields", np.shape(c.a)[:-1], np.shape(c.b)[:-1],
                                   np.shape(c.radius))


def _prepare(x: Capsule, y: Capsule) -> tuple[Capsule, Capsule]:
    """Inside jit: one floating dtype for both, each capsule's fields broadcast together."""
    dtype = _checks.float_dtype(x.a, x.b, x.radius, y.a, y.b, y.radius)

    def fix(c):
        shape = capsule_batch_shape(c)
        return Capsule(jnp.broadcast_to(jnp.asarray(c.a, dtype), (*shape, 3)),
                       jnp.broadcast_to(jnp.asarray(c.b, dtype), (*shape, 3)),
                       jnp.broadcast_to(jnp.asarray(c.radius, dtype), shape))

    return fix(x), fix(y)


# --------------------------------------------------------------------- kernels (pure, jit)


def _normal_equations(p1, d1, p2, d2, tiny_sq):
    """The scalars of the segment/segment problem and the clamped refit s -> (s, t).

    Returns (r, aa, ee, bb, cc, ff, fit) with r = p1 - p2, aa = d1.d1, ee = d2.d2,
    bb = d1.d2, cc = d1.r, ff = d2.r, and fit(s): t optimal for s; where t leaves [0, 1] it is
    clamped and s re-solved for the clamped t.
    """
    r = tuple(p1[i] - p2[i] for i in range(3))
    aa, ee, bb = dot(d1, d1), dot(d2, d2), dot(d1, d2)
    cc, ff = dot(d1, r), dot(d2, r)
    deg1, deg2 = aa <= tiny_sq, ee <= tiny_sq
    inv_a = jnp.where(deg1, 0.0, 1.0 / jnp.where(deg1, 1.0, aa))
    inv_e = jnp.where(deg2, 0.0, 1.0 / jnp.where(deg2, 1.0, ee))

    def fit(s):
        # A point-like second segment pins t = 0: s must then be the projection, not the
        # guess (the trap of general-case code with e = 0).
        t = jnp.where(deg2, 0.0, (bb * s + ff) * inv_e)
        s = jnp.where((t < 0.0) | deg2, jnp.clip(-cc * inv_a, 0.0, 1.0),
                      jnp.where(t > 1.0, jnp.clip((bb - cc) * inv_a, 0.0, 1.0), s))
        return jnp.where(deg1, 0.0, s), jnp.clip(t, 0.0, 1.0)

    return r, aa, ee, bb, cc, ff, fit


def _segment_params(p1, d1, p2, d2, tiny_sq):
    """Closest parameters (s, t) in [0, 1] of P(s) = p1 + s d1 and Q(t) = p2 + t d2.

    All arguments are 3-tuples of broadcastable component arrays. Returns (s, t, diff,
    amp_sq) with diff = Q(t) - P(s) as a 3-tuple and amp_sq the squared rounding
    amplification of diff (see below).
    """
    r, aa, ee, bb, cc, ff, fit = _normal_equations(p1, d1, p2, d2, tiny_sq)

    def gap(s, t):
        return tuple(p2[i] + t * d2[i] - p1[i] - s * d1[i] for i in range(3))

    # Every decision below must be robust to rounding: XLA duplicates producers into each
    # consumer fusion and may round each copy differently (FMA contraction), so a comparison
    # that sits in rounding noise can come out differently for px.x and px.z. Hence no
    # threshold is placed near the noise floor of den, and ties go to a deterministic side.
    eps = jnp.finfo(jnp.result_type(aa)).eps
    den = aa * ee - bb * bb
    noise = 16.0 * eps * aa * ee
    # Below this band (sin^2(angle) < 4e-5 in float32, 1e-10 in float64; far above the noise
    # of den) the parallel-branch candidate competes.
    par_band = jnp.where(eps > 1e-10, 4e-5, 1e-10) * aa * ee
    # Candidate 1: interior solution of the normal equations (Ericson), clamped and refitted.
    s_in = jnp.clip((bb * ff - cc * ee) / jnp.where(den > noise, den, 1.0), 0.0, 1.0)
    s1, t1 = fit(jnp.where(den > noise, s_in, 0.0))
    # Candidate 2: the parallel branch (s = 0, then refitted): exact for parallel segments.
    s2, t2 = fit(jnp.zeros_like(s_in))
    g1, g2 = gap(s1, t1), gap(s2, t2)
    # Near parallel, candidate 1 is taken only when clearly better (a crossing): exact
    # parallel segments tie, and must resolve the same way in every fusion. The margin is the
    # rounding noise of |gap|^2, with gap components accurate to ~eps * coordinate magnitude.
    g_noise = 64.0 * eps * _magnitude(p1, d1, p2, d2)
    g2_sq = dot(g2, g2)
    margin = g_noise * (2.0 * jnp.sqrt(g2_sq) + g_noise)
    clearly_better = dot(g1, g1) < g2_sq - margin
    take1 = (den > par_band) | clearly_better
    s = jnp.where(take1, s1, s2)
    t = jnp.where(take1, t1, t2)
    # Rounding in the normal equations moves (s, t) along the valley by ~eps / sin^2(angle),
    # which moves the gap by ~eps / sin(angle): the gap's noise amplification, for callers that
    # must not take a direction from noise.
    amp_sq = jnp.where(take1, aa * ee / jnp.maximum(den, par_band + tiny_sq), 1.0)
    return s, t, gap(s, t), amp_sq


def _unit_or(v, fallback, floor_sq):
    """v / |v| where |v|^2 > floor_sq, else `fallback` (3-tuples); safe under autodiff."""
    vv = dot(v, v)
    ok = vv > floor_sq
    inv = guarded_rsqrt(vv, ok)
    return tuple(jnp.where(ok, v[i] * inv, fallback[i]) for i in range(3)), ok


def _perpendicular_unit(d, tiny_sq):
    """A unit perpendicular of d (+z for a zero d): d crossed with the coordinate axis least
    aligned with it (never parallel to it). A result below d's rounding floor counts as
    zero. The normal of a point on the axis d (`_fallback_normal` with a zero second axis)."""
    zero, one = jnp.zeros_like(d[0]), jnp.ones_like(d[0])
    eps = jnp.finfo(jnp.result_type(d[0])).eps
    # d x e_x = (0, d2, -d1), d x e_y = (-d2, 0, d0), written out.
    use_x = jnp.abs(d[0]) <= jnp.maximum(jnp.abs(d[1]), jnp.abs(d[2]))
    perp = (jnp.where(use_x, zero, -d[2]), jnp.where(use_x, d[2], zero),
            jnp.where(use_x, -d[1], d[0]))
    n, _ = _unit_or(perp, (zero, zero, one), jnp.maximum((64.0 * eps) ** 2 * dot(d, d), tiny_sq))
    return n


def _fallback_normal(d1, d2, tiny_sq):
    """A deterministic unit normal for when the axes meet: d1 x d2, else a perpendicular of d1
    (or of d2), else +z. A cross product below its rounding floor counts as zero, so nearly
    collinear axes get the perpendicular, never a direction made of rounding noise."""
    eps = jnp.finfo(jnp.result_type(d1[0])).eps
    aa, ee = dot(d1, d1), dot(d2, d2)
    use1 = aa > tiny_sq  # a perpendicular of the first axis, else of the second
    d = tuple(jnp.where(use1, d1[i], d2[i]) for i in range(3))
    n, _ = _unit_or(cross(d1, d2), _perpendicular_unit(d, tiny_sq),
                    jnp.maximum((64.0 * eps) ** 2 * aa * ee, tiny_sq))
    return n


def _max_abs(v):
    return jnp.maximum(jnp.maximum(jnp.abs(v[0]), jnp.abs(v[1])), jnp.abs(v[2]))


def _magnitude(p1, d1, p2, d2):
    """Size of the coordinates involved: the scale of their rounding errors."""
    return _max_abs(p1) + _max_abs(p2) + _max_abs(d1) + _max_abs(d2)


def separation_kernel(x: Capsule, y: Capsule) -> Separation:
    return stacked_separation(separation_components(
        split(x.a), split(x.b), x.radius, split(y.a), split(y.b), y.radius))


def stacked_separation(sep) -> Separation:
    """(distance, px, py, n) with 3-tuples of components -> Separation of (..., 3) arrays."""
    d, px, py, n = sep
    return Separation(d, stack(px), stack(py), stack(n))


def separation_components(p1, q1, r1, p2, q2, r2, barriers=False):
    """The separation kernel on component arrays: endpoints as 3-tuples of (...), radii (...).
    Returns (distance, point_x 3-tuple, point_y 3-tuple, normal 3-tuple).

    Internal callers that keep working on components (the controller) use this directly:
    XLA on CPU runs (..., 3)-shaped outputs several times slower than component arrays.
    `barriers` (static): compute (s, t) and the normal once (`materialize`), for a caller
    whose consumers XLA would otherwise fuse the whole kernel into, once per output (the
    safety layer's self rows); off, the kernel stays one fusion (the monitor: 17 kernels
    fewer per call)."""
    dtype = jnp.result_type(p1[0])
    tiny = tiny_length(dtype)
    tiny_sq = tiny * tiny
    d1 = tuple(q1[i] - p1[i] for i in range(3))
    d2 = tuple(q2[i] - p2[i] for i in range(3))
    s, t, diff, amp_sq = _segment_params(p1, d1, p2, d2, tiny_sq)
    # (s, t) computed once: else XLA:CPU re-runs the whole parameter search in the fusion of
    # each of the ten outputs (a 1024-arm safe step spent ~4 ms on 21 self pairs).
    if barriers:
        s, t, amp_sq = materialize(s), materialize(t), materialize(amp_sq)
    diff = tuple(p2[i] + t * d2[i] - p1[i] - s * d1[i] for i in range(3))
    # Below its noise floor the gap has no direction: use the deterministic fallback (for an
    # interior solution it is d1 x d2, the true common normal up to sign).
    eps = jnp.finfo(dtype).eps
    floor_sq = jnp.maximum((64.0 * eps * _magnitude(p1, d1, p2, d2)) ** 2 * amp_sq, tiny_sq)
    normal, _ = _unit_or(diff, _fallback_normal(d1, d2, tiny_sq), floor_sq)
    if barriers:
        normal = tuple(materialize(v) for v in normal)  # read by seven outputs

    # Distance by the envelope theorem: stopped (s, t) and a stopped unit normal give the exact
    # gradient wherever the distance is differentiable, and a finite subgradient elsewhere.
    sg = jax.lax.stop_gradient
    s0, t0, n0 = sg(s), sg(t), tuple(sg(c) for c in normal)
    gap0 = tuple(p2[i] + t0 * d2[i] - p1[i] - s0 * d1[i] for i in range(3))
    norm0 = jnp.sqrt(sg(dot(diff, diff)))
    axis_distance = norm0 + dot(gap0, n0) - sg(dot(gap0, n0))
    distance = axis_distance - r1 - r2

    px = tuple(p1[i] + s * d1[i] + r1 * normal[i] for i in range(3))
    py = tuple(p2[i] + t * d2[i] - r2 * normal[i] for i in range(3))
    return distance, px, py, normal


def _pair_distance(x: Capsule, y: Capsule) -> jax.Array:
    """Signed distance only, for choosing the nearest pair (values, never differentiated).

    The lean form of `_segment_params`: the interior candidate alone, with the parallel
    branch only where den is in rounding noise (exact for parallel segments). For nearly
    parallel segments the value may exceed the true distance by ~eps / angle (a valid pair
    either way); the winner is then recomputed exactly by `separation_kernel`.
    """
    tiny_sq = tiny_length(x.dtype) ** 2
    p1, q1 = split(x.a), split(x.b)
    p2, q2 = split(y.a), split(y.b)
    d1 = tuple(q1[i] - p1[i] for i in range(3))
    d2 = tuple(q2[i] - p2[i] for i in range(3))
    _, aa, ee, bb, cc, ff, fit = _normal_equations(p1, d1, p2, d2, tiny_sq)
    den = aa * ee - bb * bb
    ok = den > 16.0 * jnp.finfo(x.dtype).eps * aa * ee
    s, t = fit(jnp.where(ok, jnp.clip((bb * ff - cc * ee) / jnp.where(ok, den, 1.0), 0.0,
                                      1.0), 0.0))
    gap = tuple(p2[i] + t * d2[i] - p1[i] - s * d1[i] for i in range(3))
    return jnp.sqrt(dot(gap, gap)) - x.radius - y.radius


def inverse_length_sq(d):
    """1 / (d.d) for axes d (3-tuple of arrays), 0 for a sphere's zero axis (t = 0)."""
    dd = dot(d, d)
    deg = dd <= tiny_length(jnp.result_type(d[0])) ** 2
    return jnp.where(deg, 0.0, 1.0 / jnp.where(deg, 1.0, dd))


def _off_axis(w, d, inv_dd):
    """w = points - axis starts (3-tuples), axes d, inv_dd = 1 / (d.d) (0: a zero axis) ->
    (t in [0, 1] of the closest axis point, the offset w - t d from it to the points)."""
    t = jnp.clip(dot(w, d) * inv_dd, 0.0, 1.0)
    return t, tuple(w[i] - t * d[i] for i in range(3))


def project_onto_axis(x, a, d, inv_dd=None):
    """Projection of points x (3-tuple of (...)) onto capsule axes a + t d, t in [0, 1]
    (3-tuples of (..., O)). Returns (axis points, gap = x - axis point, |gap|^2,
    1 / |gap| or 0 where the gap is below the tiny length), the components 3-tuples of
    (..., O). `inv_dd`, 1 / (d.d) or 0 for spheres, may be passed when the axes are fixed
    (a static world computes it once, outside the time loop)."""
    tiny_sq = tiny_length(jnp.result_type(x[0])) ** 2
    w = tuple(x[i][..., None] - a[i] for i in range(3))
    t, gap = _off_axis(w, d, inverse_length_sq(d) if inv_dd is None else inv_dd)
    gg = dot(gap, gap)
    ok = gg > tiny_sq
    inv = guarded_rsqrt(gg, ok)
    return tuple(a[i] + t * d[i] for i in range(3)), gap, gg, inv


def argmin_last(d, payload=None):
    """(argmin, min) over the last axis by a pairwise tournament of elementwise selects;
    with `payload` (a tuple of arrays of d's shape), also the payload's values at the
    argmin: (argmin, min, payload tuple).

    XLA on CPU lowers `jnp.argmin` to a variadic reduction that does not vectorise (4x the
    cost of the whole distance kernel here); log2(M) rounds of `where` do. Ties keep the lower
    index, like `jnp.argmin`. From `CHUNKED_ARGMIN` entries on (a point cloud's 1e5 points),
    the rounds' strided reads cost more than the distances: the axis is cut into chunks of
    `ARGMIN_CHUNK`, a plain `min` (vectorised, contiguous) finds each chunk's minimum, the
    tournament picks the chunk and then the entry within it, and the payload is gathered at
    the winner (the same index and value; tests/test_geometry.py against `jnp.argmin`).
    """
    n = d.shape[-1]
    if n >= CHUNKED_ARGMIN:
        return _chunked_argmin_last(d, payload)
    idx = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), d.shape)
    pay = () if payload is None else tuple(payload)

    def pad(v, fill):
        return jnp.concatenate([v, jnp.full((*v.shape[:-1], 1), fill, v.dtype)], axis=-1)

    while n > 1:
        if n % 2:
            d, idx, pay = pad(d, jnp.inf), pad(idx, 0), tuple(pad(v, 0) for v in pay)
            n += 1
        take = d[..., 1::2] < d[..., 0::2]
        d, idx, *pay = (jnp.where(take, v[..., 1::2], v[..., 0::2]) for v in (d, idx, *pay))
        n //= 2
    if payload is None:
        return idx[..., 0], d[..., 0]
    return idx[..., 0], d[..., 0], tuple(v[..., 0] for v in pay)


CHUNKED_ARGMIN = 4096  # entries from which `argmin_last` takes the chunked path
ARGMIN_CHUNK = 128  # its chunk length (the fastest of 64 - 1024 at 1e5 points, 2 cores)


def _chunked_argmin_last(d, payload=None):
    """`argmin_last` for long axes (see there): chunk minima, then the tournament twice."""
    n, c = d.shape[-1], ARGMIN_CHUNK
    k = -(-n // c)
    blocks = jnp.pad(d, [(0, 0)] * (d.ndim - 1) + [(0, k * c - n)],
                     constant_values=jnp.inf).reshape(*d.shape[:-1], k, c)
    j, _ = argmin_last(jnp.min(blocks, axis=-1))  # the first chunk holding the minimum
    i, d_min = argmin_last(jnp.take_along_axis(blocks, j[..., None, None], axis=-2)[..., 0, :])
    index = j * c + i
    if payload is None:
        return index, d_min
    return index, d_min, tuple(
        jnp.take_along_axis(jnp.broadcast_to(v, d.shape), index[..., None], axis=-1)[..., 0]
        for v in payload)


def expand_pairs(x: Capsule, y: Capsule) -> tuple[Capsule, Capsule]:
    """x (..., N), y (..., M) -> x (..., N, 1), y (..., 1, M)."""
    xe = jax.tree.map(lambda v, k: jnp.expand_dims(v, k), x, Capsule(-2, -2, -1))
    ye = jax.tree.map(lambda v, k: jnp.expand_dims(v, k), y, Capsule(-3, -3, -2))
    return xe, ye


def nearest_kernel(x: Capsule, y: Capsule, mask, spheres: bool = False) -> Nearest:
    index, valid, sep = nearest_components(x, y, mask, spheres)
    return Nearest(index, stacked_separation(sep), valid)


def nearest_components(x: Capsule, y: Capsule, mask, spheres: bool = False, x_parts=None,
                       selection=None):
    """`nearest_kernel` with the winners' separations left as component arrays: (index, valid,
    (distance, point_x 3-tuple, point_y 3-tuple, normal 3-tuple)).

    `spheres` (static): every capsule of y is a sphere (a == b; `Obstacles.spheres`), so the
    point-segment kernels serve (the caller guarantees it; y.b is not read).
    `x_parts`: None, or x's endpoints (a, b) as 3-tuples of component arrays, which the
    exact separations then read (x is still read by the selection, without derivatives):
    a caller that differentiates through x gets its cotangents as components (no pads).
    `selection` (spheres only): `sphere_selection(x, y, mask)`, computed by the caller."""
    if spheres:
        return _nearest_spheres(x, y, mask, x_parts, selection)
    index, valid, win = nearest_candidates(x, y, mask)
    lead, n_x = index.shape[:-1], x.radius.shape[-1]
    if x_parts is None:
        xp = unpack_capsules(jnp.broadcast_to(pack_capsules(x), (*lead, n_x, 7)))
    else:
        shape = (*lead, n_x)
        xp = (*(tuple(jnp.broadcast_to(v, shape) for v in e) for e in x_parts),
              jnp.broadcast_to(x.radius, shape))
    d, px, py, n = separation_components(*xp, *unpack_capsules(win))
    d = jnp.where(valid, d, jnp.asarray(NO_CONTACT, d.dtype))
    return index, valid, (d, px, py, n)


def pack_capsules(c: Capsule) -> jax.Array:
    """Capsule (...) -> (..., 7) rows [a, b, radius]: one array to gather or concatenate
    (per-component gathers and concatenations each become a kernel of their own)."""
    return jnp.concatenate([c.a, c.b, c.radius[..., None]], axis=-1)


def unpack_capsules(p):
    """(..., 7) rows -> (a 3-tuple, b 3-tuple, radius) of component arrays (...)."""
    return (tuple(p[..., i] for i in range(3)), tuple(p[..., 3 + i] for i in range(3)),
            p[..., 6])


def nearest_candidates(x: Capsule, y: Capsule, mask):
    """The selection half of `nearest_kernel`: per x capsule the index of the nearest y (values
    only, never differentiated), whether one exists, and the winning y capsules packed as
    (..., N, 7) rows (see `pack_capsules`).

    Split out so that a caller can run the exact recompute of the winners in one kernel
    with other pairs (the monitor adds the self-collision pairs)."""
    xe, ye = expand_pairs(x, y)
    d_all = jax.lax.stop_gradient(_pair_distance(xe, ye))  # (..., N, M)
    if mask is not None:
        d_all = jnp.where(mask, d_all, jnp.inf)
    index, d_min = argmin_last(d_all)  # (..., N)
    valid = jnp.isfinite(d_min)
    # One packed gather: each consumer of `index` would otherwise get its own copy of the
    # all-pairs kernel.
    packed = pack_capsules(y)  # (..., M, 7)
    packed = jnp.broadcast_to(packed, (*index.shape[:-1], *packed.shape[-2:]))
    return index, valid, jnp.take_along_axis(packed, index[..., None], axis=-2)


def _sphere_primal(p1, q1, r1, c, r2):
    """The sphere separation's values and what its tangent map reads (see
    `_sphere_separation_components`)."""
    dtype = jnp.result_type(p1[0])
    tiny_sq = tiny_length(dtype) ** 2
    eps = jnp.finfo(dtype).eps
    d1 = tuple(q1[i] - p1[i] for i in range(3))
    w = tuple(c[i] - p1[i] for i in range(3))
    inv_dd = inverse_length_sq(d1)
    s, diff = _off_axis(w, d1, inv_dd)  # diff: axis point of x -> centre
    vv = dot(diff, diff)
    floor_sq = jnp.maximum((64.0 * eps * (_max_abs(p1) + _max_abs(c) + _max_abs(d1))) ** 2,
                           tiny_sq)
    big = vv > floor_sq
    inv = guarded_rsqrt(vv, big)
    ok = inv > 0.0  # = big; its consumers read the rsqrt's kernel, not the floor again
    fallback = lambda d: _perpendicular_unit(d, tiny_sq)  # noqa: E731
    fb = fallback(d1)
    normal = tuple(jnp.where(ok, diff[i] * inv, fb[i]) for i in range(3))
    distance = jnp.sqrt(vv) - r1 - r2
    px = tuple(p1[i] + s * d1[i] + r1 * normal[i] for i in range(3))
    py = tuple(c[i] - r2 * normal[i] for i in range(3))
    inner = (s > 0.0) & (s < 1.0)  # not clamped (a zero-length x has s = 0): s moves
    return (distance, px, py, normal), (d1, w, inv_dd, s, ok, inv, normal, inner, fallback)


@jax.custom_jvp
def _sphere_separation_components(p1, q1, r1, c, r2):
    """`separation_components` for a sphere y (centre c 3-tuple, radius r2): the same
    results (the general kernel with q2 = p2 reduces to this projection) at a fraction of
    the cost. Returns (distance, point_x, point_y, normal).

    Its JVP is written out (`_sphere_separation_jvp`): autodiff's reverse pass recomputed
    the projection and the fallback normal in each of the six kernels of the link
    endpoints' cotangents (the arm rollout's gradient: -10%)."""
    return _sphere_primal(p1, q1, r1, c, r2)[0]


def _sphere_separation_jvp(primals, tangents):
    """Tangents of the axis point a = p1 + s d1 (s = clip(w.d1 / d1.d1), w = c - p1) and
    of diff = c - a: the normal moves by (I - n n^T) d diff / |diff| (or as the fallback
    normal, where diff vanishes); the distance by n . (dc - (1 - s) dp1 - s dq1) - dr1 - dr2
    (envelope theorem: the s term is perpendicular to n). Shared terms are computed once
    (`materialize`), for the tangents here and for the cotangents in reverse mode."""
    out, (d1, w, inv_dd, s, ok, inv, n, inner, fallback) = _sphere_primal(*primals)
    dp1, dq1, dr1, dc, dr2 = tangents
    r1, r2 = primals[2], primals[4]
    zero = jnp.zeros_like(s)
    given = lambda v: tuple(zero if isinstance(e, SymbolicZero) else e for e in v)  # noqa: E731
    dp1, dq1, dc = given(dp1), given(dq1), given(dc)
    keep = lambda v: materialize(v, like=s)  # noqa: E731
    dd1 = tuple(dq1[i] - dp1[i] for i in range(3))
    dw = tuple(dc[i] - dp1[i] for i in range(3))
    ds = keep(jnp.where(inner, (dot(dw, d1) + dot(w, dd1) - 2.0 * s * dot(d1, dd1))
                        * inv_dd, 0.0))
    da = tuple(keep(dp1[i] + s * dd1[i] + ds * d1[i]) for i in range(3))
    ddiff = tuple(dc[i] - da[i] for i in range(3))
    proj = dot(n, ddiff)
    _, dfb = jax.jvp(fallback, (d1,), (dd1,))
    dn = tuple(keep(jnp.where(ok, (ddiff[i] - n[i] * proj) * inv, dfb[i])) for i in range(3))
    ddist = proj + ds * dot(n, d1)
    dpx = [da[i] + r1 * dn[i] for i in range(3)]
    dpy = [dc[i] - r2 * dn[i] for i in range(3)]
    if not isinstance(dr1, SymbolicZero):
        ddist = ddist - dr1
        dpx = [dpx[i] + dr1 * n[i] for i in range(3)]
    if not isinstance(dr2, SymbolicZero):
        ddist = ddist - dr2
        dpy = [dpy[i] - dr2 * n[i] for i in range(3)]
    return out, (ddist, tuple(dpx), tuple(dpy), dn)


_sphere_separation_components.defjvp(_sphere_separation_jvp, symbolic_zeros=True)


def sphere_selection(x: Capsule, y: Capsule, mask):
    """The selection half of `_nearest_spheres`: per x capsule the index of the nearest
    sphere of y (values only: x is not differentiated), whether one exists, and the
    winners' centres and radii (3-tuple + 1 of (..., N), differentiable in y)."""
    sg = jax.lax.stop_gradient
    p = tuple(v[..., :, None] for v in split(x.a))  # (..., N, 1)
    d = tuple((x.b[..., i] - x.a[..., i])[..., :, None] for i in range(3))
    c = tuple(v[..., None, :] for v in split(y.a))  # (..., 1, M)
    _, g = _off_axis(tuple(c[i] - p[i] for i in range(3)), d, inverse_length_sq(d))
    # x's radius is the same for every candidate of a row: left out of the comparison.
    d_all = sg(jnp.sqrt(dot(g, g)) - y.radius[..., None, :])
    if mask is not None:
        d_all = jnp.where(mask, d_all, jnp.inf)
    rows = tuple(jnp.broadcast_to(v[..., None, :], d_all.shape)
                 for v in (*split(y.a), y.radius))
    index, d_min, win = argmin_last(d_all, rows)  # (..., N)
    # Each read by several kernels: computed once (forward -10% with the two below).
    valid = jnp.isfinite(materialize(d_min))
    return index, valid, tuple(materialize(v) for v in win)


def _nearest_spheres(x: Capsule, y: Capsule, mask, x_parts=None, selection=None):
    """`nearest_components` for spheres y (..., M): the nearest by point-segment distances
    (~4x cheaper than the segment-segment kernel), the winners' centres and radii carried
    through the argmin tournament (a one-hot product or a gather cost more than the whole
    selection), and their exact separations by `_sphere_separation_components`.
    `selection`: `sphere_selection(x, y, mask)`, when the caller has it."""
    index, valid, win = sphere_selection(x, y, mask) if selection is None else selection
    p1, q1 = (split(x.a), split(x.b)) if x_parts is None else x_parts
    shape = jnp.broadcast_shapes(x.radius.shape, index.shape)
    p1, q1 = (tuple(jnp.broadcast_to(v, shape) for v in e) for e in (p1, q1))
    dist, px, py, n = _sphere_separation_components(p1, q1, x.radius, win[:3], win[3])
    dist = jnp.where(valid, dist, jnp.asarray(NO_CONTACT, dist.dtype))
    return index, valid, (dist, px, py, n)


def _power_of_two(m):
    """(2^E, 2^-E) with E = floor(log2 m) for m > 0, E clipped to [-100, 100] (so that both
    stay normal numbers: CPUs flush subnormals to zero); from the exponent bits alone."""
    if m.dtype == jnp.float64:
        itype, mask, top = jnp.int64, 0x7FF0000000000000, 2046 << 52
    else:
        itype, mask, top = jnp.int32, 0x7F800000, 254 << 23
    m = jnp.clip(m, np.asarray(2.0**-100, m.dtype), np.asarray(2.0**100, m.dtype))
    bits = jax.lax.bitcast_convert_type(m, itype) & mask
    return (jax.lax.bitcast_convert_type(bits, m.dtype),
            jax.lax.bitcast_convert_type(top - bits, m.dtype))


def _scaled_separation(x: Capsule, y: Capsule) -> Separation:
    """`separation_kernel` at any finite magnitude: each pair is scaled by a power of two (exact,
    so the results are the kernel's own wherever nothing overflows) that brings its largest
    coordinate or radius into [1, 2) before the kernel squares anything, and scaled back.
    Without it, float32 gaps beyond ~1e19 m overflowed |gap|^2 (distance inf, a fallback
    normal).

    Laid out for XLA:CPU (`benchmarks.geometry`, the all-pairs call over (1024, 7) x
    (1024, 64) capsules: 150-200 ms before, ~20 ms): each capsule's largest magnitude is taken
    on its own batch shape (not the pairs'), the pair's scale and the kernel's (s, t) and
    normal are computed once (`materialize`), and so is every output component before the
    (..., 3) stacks, which would otherwise re-run the whole kernel per stacked component."""
    def largest(c):
        parts = (*split(c.a), *split(c.b), c.radius)
        big = jnp.abs(parts[0])
        for v in parts[1:]:
            big = jnp.maximum(big, jnp.abs(v))
        return big

    up, down = _power_of_two(jax.lax.stop_gradient(jnp.maximum(largest(x), largest(y))))
    up, down = materialize(up), materialize(down)
    scaled = lambda v: tuple(u * down for u in split(v))  # noqa: E731
    d, px, py, n = separation_components(scaled(x.a), scaled(x.b), x.radius * down,
                                         scaled(y.a), scaled(y.b), y.radius * down,
                                         barriers=True)
    once = lambda v: tuple(materialize(u) for u in v)  # noqa: E731
    return stacked_separation((materialize(d * up), once(u * up for u in px),
                               once(u * up for u in py), once(n)))


_separation_jit = jax.jit(lambda x, y: _scaled_separation(*_prepare(x, y)))
_pairwise_jit = jax.jit(lambda x, y: _scaled_separation(*expand_pairs(*_prepare(x, y))))
_nearest_jit = jax.jit(lambda x, y, mask, spheres: nearest_kernel(*_prepare(x, y), mask, spheres),
                       static_argnums=3)


def all_spheres(c: Capsule) -> bool:
    """True when every capsule of c is concretely a sphere (a == b)."""
    return (_checks.is_concrete(c.a) and _checks.is_concrete(c.b)
            and bool(np.array_equal(np.asarray(c.a), np.asarray(c.b))))


# --------------------------------------------------------------------------- public API


def separation(x: Capsule, y: Capsule) -> Separation:
    """Signed separation of capsules `x` and `y`, broadcasting over leading dimensions.

    Args:
        x: Capsule (spheres are zero-length capsules).
        y: Capsule with a batch shape broadcastable with x's.

    Returns:
        Separation with batch shape broadcast(x.batch_shape, y.batch_shape): `distance` (...)
        (negative is penetration depth), witness points `point_x`, `point_y` (..., 3) on the two
        surfaces, and the unit `normal` (..., 3) from x towards y.

    Examples:
        Two spheres of radius 0.25 m whose centres are 1 m apart: 1 - 0.25 - 0.25 = 0.5 m
        between their surfaces, the witnesses a radius in from each centre.

        >>> import jaxdmp
        >>> s = jaxdmp.separation(jaxdmp.sphere([0.0, 0.0, 0.0], 0.25),
        ...                       jaxdmp.sphere([1.0, 0.0, 0.0], 0.25))
        >>> float(s.distance)
        0.5
        >>> s.point_x.tolist(), s.point_y.tolist(), s.normal.tolist()
        ([0.25, 0.0, 0.0], [0.75, 0.0, 0.0], [1.0, 0.0, 0.0])

        A vertical capsule (the segment 0..1 m on z, radius 0.125 m) and a sphere of radius
        0.25 m centred 0.5 m beside its middle: 0.5 - 0.125 - 0.25 = 0.125 m.

        >>> link = jaxdmp.Capsule(a=[0.0, 0.0, 0.0], b=[0.0, 0.0, 1.0], radius=0.125)
        >>> s = jaxdmp.separation(link, jaxdmp.sphere([0.5, 0.0, 0.5], 0.25))
        >>> float(s.distance), s.point_x.tolist()
        (0.125, [0.125, 0.0, 0.5])
    """
    x, y = as_capsule(x, "x"), as_capsule(y, "y")
    bx, by = capsule_batch_shape(x), capsule_batch_shape(y)
    if bx != by:
        _checks.broadcast_named(("x", bx), ("y", by))
    return _separation_jit(x, y)


def _check_sets(x, y):
    x, y = as_capsule(x, "x"), as_capsule(y, "y")
    bx, by = capsule_batch_shape(x), capsule_batch_shape(y)
    for name, shape in (("x", bx), ("y", by)):
        if not shape:
            raise ValueError(f"{name}: needs a set axis (x (..., N) and y (..., M)), got a "
                             "single capsule")
    _checks.broadcast_named(("x", bx[:-1]), ("y", by[:-1]))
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
        winning pair, `valid` (..., N). Entries with no valid partner (every pair masked out,
        or an empty y, M = 0) have distance NO_CONTACT, valid False and index 0.
    """
    x, y = _check_sets(x, y)
    bx, by = capsule_batch_shape(x), capsule_batch_shape(y)
    if mask is not None:
        mask = _checks.as_array("mask", mask)
        if np.ndim(mask) == 0 or mask.dtype != np.bool_:
            raise TypeError(f"mask: expected a bool array, got dtype {mask.dtype}")
        pair_shape = (*_checks.broadcast_batch("x and y", bx[:-1], by[:-1]), bx[-1], by[-1])
        if _checks._broadcast(tuple(mask.shape), pair_shape) != pair_shape:
            raise ValueError(f"mask: shape {tuple(mask.shape)} does not broadcast to the pair "
                             f"shape {pair_shape}")
    if by[-1] == 0:
        # An empty set: one masked-out stand-in, so that every entry is "no partner".
        dtype = _checks.float_dtype(y.a, y.b, y.radius)
        zero = np.zeros((*by[:-1], 1), dtype)
        y = Capsule(zero[..., None].repeat(3, -1), zero[..., None].repeat(3, -1), zero)
        mask = np.zeros((1,), bool)
    # Spheres for y (known here, from concrete values): the point-segment kernels.
    return _nearest_jit(x, y, mask, all_spheres(y))
