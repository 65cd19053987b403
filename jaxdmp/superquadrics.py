"""Superquadrics (ellipsoids, rounded boxes), and the signed distance from a capsule to one.

The shape. A `Superquadric` is a centre c, a rotation R (world-from-body: its columns are the
body axes) and semi-axes (a, b, c) > 0 with exponents (e1, e2) in Barr's convention: in the
body frame the solid is F(x) <= 1 with the inside-outside function

    F(x, y, z) = (|x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1),

e2 shaping the xy cross-sections, e1 the profile along z. e1 = e2 = 1 is the ellipsoid;
e -> 0 tends to the box with half extents (a, b, c), 0 < e < 1 are rounded boxes, e -> 2 the
octahedron (diamond). The solid is convex and its surface C^1 for 0 < e1, e2 < 2, the range
accepted here.

The support function in closed form. g = F^(e1/2) is a nested l_p norm (p = 2/e2 inside,
q = 2/e1 outside, of (x/a, y/b) and z/c), so the support function h(n) = max_{y in S} n.y is its
dual norm: h(n) = || ( ||(a n_x, b n_y)||_p*, c n_z ) ||_q* with p* = 2/(2 - e2),
q* = 2/(2 - e1) (sqrt(a^2 n_x^2 + b^2 n_y^2 + c^2 n_z^2) for the ellipsoid, a|n_x| + b|n_y| +
c|n_z| for the box), and the support point is its gradient, on the surface by construction.
The norms are evaluated scaled by their largest entry, so p* up to ~1e6 (e close to 2) neither
overflows nor underflows.

The distance: a maximum over directions. For a capsule (segment x(t) = a + t (b - a) swept by
r) and a convex solid S, the signed distance (the distance apart, minus the translational
penetration depth when they overlap, the quantity coal's GJK / EPA return) is

    SD = max_{|n| = 1} G(n) - r,   G(n) = min(n.a, n.b) - h_S(n)                     (*)

(G(n) is the gap between the segment and S along n, n pointing from S to the segment: the
distance from the origin to the boundary of the Minkowski difference, signed). Every unit n
gives a lower bound G(n) on SD + r, so the reported value never exceeds the true one (to
rounding): an inexact solve errs on the side of contact.

The method: a global search, then golden-section searches on a gnomonic chart. G is concave on
R^3 (a minimum of linear functions minus a norm) and positively homogeneous. On the plane
{n0 + u t1 + v t2} tangent to the sphere at n0 (a gnomonic chart: great circles are lines),
G/|n| where G > 0 and G where G <= 0 is quasi-concave (its superlevel sets are convex), so a
nested golden-section search (outer over u, inner over v, each maximising a unimodal function
of one variable) converges to the maximum over the chart's square whenever the shapes are
apart; the segment's kink (n perpendicular to b - a, a line in the chart) is aligned with the
inner axis so that the inner searches are smooth. Steps:
1. seeds: 55 directions (the 26 of the cube's faces, edges and corners, the same scaled by the
   semi-axes' inverses, the gauge normals at a, b and the midpoint); the best G/|n| is n0;
2. pass A: the quasi-concave search above on the chart at n0, |u|, |v| <= 4 (76 degrees);
3. pass B: the same chart, maximising G/|n| (for overlapping pairs, where G < 0 everywhere and
   (*) is a non-concave search over the sphere: a local search from the best seed);
4. polish: a chart centred at the better of A and B, |u|, |v| <= 4 L golden^k, maximising G/|n|.
Each pass costs (k + 2)^2 evaluations of G (k = `iterations`, golden^k the bracket's
reduction; k = 36: brackets of 2e-7 after a pass, 1e-14 after the polish), about 4300
closed-form support functions a pair: fixed work, no data-dependent branches, and robust to the
stiffness of boxy shapes (the support point of e = 0.1 moves as |n_x|^(1/19): Newton steps on n
fail there, comparisons of G do not).

Why it is exact when apart, and what inside means. Apart, G > 0 near the optimum, the chart
search is a search of a quasi-concave function, and the answer is the global maximum provided
it lies within the 76-degree chart of the best seed (verified on random and degenerate pairs,
see tests/test_superquadrics.py). Overlapping, SD is minus the translational penetration depth
(coal's EPA) when the local search of step 3 finds the deepest-exit basin; otherwise it is a
lower bound (a deeper reported depth): continuous through contact, negative inside, never
shallower than EPA.

Measured (float64, tests/test_superquadrics.py, 36 iterations, the float64 default):
- ellipsoids against coal's GJK (`coal.Ellipsoid`, `coal.Capsule`, tolerance 1e-12), 200
  random and 5 degenerate pairs: apart, within 3.6e-9 m (coal's own error: our duality gap,
  the support point's distance to the segment minus the reported lower bound, is <= 3e-15);
  overlapping, equal to coal's EPA within 7e-9 m on 11 of 12 valid pairs and 3.4e-4 m deeper
  on one (a bound; coal itself fails on a few pairs: -DBL_MAX, or 0.026 m too deep);
- rounded superquadrics (e in [0.3, 1.9]): duality gap <= 1e-9 m; boxy (e = 0.1) values
  against a brute-force oracle (40000 surface samples, an upper bound) within its sampling
  error (< 5e-3 m) and never above it; e = 0.01 within the Hausdorff bound of `jaxdmp.boxes`.
  For boxy shapes the value is exact but the witness point_y (the support point, which moves
  as |n|^(e/(2-e))) is only a surface point near the true one (~2e-3 m at e = 0.1, no accuracy
  at e = 0.01).
Cost: ~4300 support evaluations a pair (float64; ~1450 at float32's 20 iterations); compile
~6 s.

Gradients (Danskin / envelope theorem). With the solver's direction n* and segment parameter t*
stopped, SD = n*.(a + t* (b - a)) - h_S(n*) - r is recomputed in closed form: its derivative
with respect to the capsule, the centre, the rotation, the semi-axes and the exponents is the
derivative of the maximum (exact wherever the maximiser is unique; a subgradient elsewhere).
t* splits the derivative between a and b when the optimum is on the kink (n* perpendicular to
the segment): the axis point is recovered from the support point, x* = y* + (SD + r) n*.
The normal and the witness points need the maximiser's own derivative (a push along the
normal, a Jacobian at the witness): one Newton step on the chart tangent at n* (2-D where the
optimum is an end of the segment, 1-D along the kink where it is interior), its Hessian at
stopped inputs, gives dn*/dtheta by the implicit function theorem; taken in value (when it is
below 1e-4 rad) it also refines n*. Checked against central differences (witnesses, normal).
Every power, root and quotient is guarded (double where), so values and gradients are finite
for every finite input (zero-length capsules, segments through the body, flat semi-axes,
exponents near 0 and 2).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks
from jaxdmp._vec import dot, split
from jaxdmp.geometry import Capsule, Separation, as_capsule

__all__ = ["Superquadric", "capsule_superquadric_separation", "check_superquadric", "ellipsoid",
           "superquadric", "surface_mesh"]

_GOLD = float((np.sqrt(5.0) - 1.0) / 2.0)  # a Python float: never promotes float32
_WINDOW = 4.0  # half-width of the main chart: tan(76 degrees)
# Largest exponent used inside the kernels: p* = 2 / (2 - e) stays below 2e6.
_E_MAX = 2.0 - 1e-6
_E_SEED = 1e-3  # smallest exponent used for the (approximate) gauge normals of the seeds


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Superquadric:
    """A batch of superquadric solids F(x) <= 1 (module docstring).

    Attributes:
        center: (..., 3) centre, m.
        rotation: (..., 3, 3) world-from-body rotation: column i is the body axis i.
        semi_axes: (..., 3) semi-axes (a, b, c) along the body axes, m (> 0).
        exponents: (..., 2) Barr's (e1, e2): e1 the profile along z, e2 the xy cross-sections;
            1 is elliptic, -> 0 square, -> 2 diamond (0 < e < 2).
    """

    center: jax.Array
    rotation: jax.Array
    semi_axes: jax.Array
    exponents: jax.Array


def _rotation(rotation, dtype, batch):
    if rotation is None:
        return jnp.broadcast_to(jnp.eye(3, dtype=dtype), (*batch, 3, 3))
    return _checks.rotation_matrix("rotation", rotation, dtype)


def superquadric(center, semi_axes, exponents, rotation=None) -> Superquadric:
    """A validated Superquadric; leading dimensions broadcast.

    Args:
        center: (..., 3) m.
        semi_axes: (..., 3) m, > 0.
        exponents: (..., 2) Barr's (e1, e2), each in (0, 2).
        rotation: (..., 3, 3) world-from-body (default: the world axes).

    Raises:
        TypeError: non-numeric input.
        ValueError: wrong shapes, non-finite values, semi-axes <= 0, exponents outside
            (0, 2) or a rotation that is not one.
    """
    dtype = _checks.float_dtype(_checks.as_array("center", center),
                                _checks.as_array("semi_axes", semi_axes),
                                _checks.as_array("exponents", exponents))
    c = _checks.check_finite("center", _checks.as_float_array("center", center, dtype))
    s = _checks.as_float_array("semi_axes", semi_axes, dtype)
    e = _checks.check_finite("exponents", _checks.as_float_array("exponents", exponents,
                                                                 dtype))
    _checks.check_last_axis("center", c, 3)
    _checks.check_last_axis("semi_axes", s, 3)
    _checks.check_last_axis("exponents", e, 2)
    _checks.check_positive("semi_axes", s)
    ev = _checks.host_values(e)
    if ev is not None and not np.all((np.asarray(ev) > 0) & (np.asarray(ev) < 2)):
        raise ValueError("exponents: expected values in (0, 2) (convex, smooth superquadrics)")
    rot = _rotation(rotation, dtype, c.shape[:-1])
    shape = _checks.broadcast_named(("center", c.shape[:-1]), ("semi_axes", s.shape[:-1]),
                                    ("exponents", e.shape[:-1]), ("rotation", rot.shape[:-2]))
    return Superquadric(jnp.broadcast_to(c, (*shape, 3)), jnp.broadcast_to(rot, (*shape, 3, 3)),
                        jnp.broadcast_to(s, (*shape, 3)), jnp.broadcast_to(e, (*shape, 2)))


def ellipsoid(center, semi_axes, rotation=None) -> Superquadric:
    """A validated ellipsoid (exponents (1, 1)): `center` (..., 3), `semi_axes` (..., 3) > 0,
    m; `rotation` (..., 3, 3) world-from-body (default: the world axes)."""
    s = _checks.as_array("semi_axes", semi_axes)
    _checks.check_last_axis("semi_axes", s, 3)
    ones = np.ones((*np.shape(s)[:-1], 2), dtype=_checks.float_dtype(s))
    return superquadric(center, semi_axes, ones, rotation)


def check_superquadric(sq, name: str = "superquadric") -> Superquadric:
    """The Python-boundary checks of a Superquadric built by hand: finite fields of the right
    shapes sharing one batch shape, semi-axes > 0, exponents in (0, 2), rotations orthonormal
    (where the values are on the host)."""
    if not isinstance(sq, Superquadric):
        raise TypeError(f"{name}: expected a jaxdmp Superquadric (see jaxdmp.superquadrics."
                        f"superquadric), got {type(sq).__name__}")
    tails = (("center", (3,)), ("rotation", (3, 3)), ("semi_axes", (3,)), ("exponents", (2,)))
    for f, tail in tails:
        v = _checks.check_finite(f"{name}.{f}", _checks.as_array(f"{name}.{f}", getattr(sq, f)))
        if tuple(np.shape(v)[-len(tail):]) != tail:
            raise ValueError(f"{name}.{f}: expected shape (..., {', '.join(map(str, tail))}), "
                             f"got {tuple(np.shape(v))}")
    sv = _checks.host_values(sq.semi_axes)
    if sv is not None and not np.all(np.asarray(sv) > 0):
        raise ValueError(f"{name}.semi_axes: expected values > 0")
    ev = _checks.host_values(sq.exponents)
    if ev is not None and not np.all((np.asarray(ev) > 0) & (np.asarray(ev) < 2)):
        raise ValueError(f"{name}.exponents: expected values in (0, 2) (convex, smooth "
                         "superquadrics)")
    _checks.rotation_matrix(f"{name}.rotation", sq.rotation,
                            _checks.float_dtype(_checks.as_array(f"{name}.rotation",
                                                                 sq.rotation)))
    shapes = {tuple(np.shape(getattr(sq, f))[:np.ndim(getattr(sq, f)) - len(t)])
              for f, t in tails}
    if len(shapes) != 1:
        raise ValueError(f"{name}: center, rotation, semi_axes and exponents must share their "
                         f"batch shape, got {sorted(shapes)}")
    return sq


# ------------------------------------------------------------------ kernels (pure, jit)


def surface_mesh(semi_axes, exponents, m: int = 20):
    """A closed triangle mesh of a superquadric's surface in its body frame (NumPy, for views
    and for simulators that collide meshes, e.g. `jaxdmp.mujoco`).

    Barr's parametrisation on an m x 2m grid of (eta, omega) (dense on the edges of boxy
    shapes), the poles closed by fans; every vertex lies on the surface (F = 1), so the
    mesh's convex hull lies inside the solid (0 < e <= 2 is convex); triangles wind
    counter-clockwise seen from outside.

    Args:
        semi_axes: (3,) m.
        exponents: (2,) Barr's (e1, e2).
        m: rings between the poles + 1.
    Returns:
        vertices (V, 3) float64, V = (m - 1) 2m + 2; triangles (F, 3) uint32 indices.
    """
    semi, expo = np.asarray(semi_axes, np.float64), np.asarray(exponents, np.float64)
    f = lambda w, p: np.sign(w) * np.abs(w) ** p  # noqa: E731
    eta = np.linspace(-np.pi / 2, np.pi / 2, m + 1)[1:-1]  # the rings between the poles
    om = np.linspace(-np.pi, np.pi, 2 * m, endpoint=False)
    et, o = np.meshgrid(eta, om, indexing="ij")
    ring = np.stack([semi[0] * f(np.cos(et), expo[0]) * f(np.cos(o), expo[1]),
                     semi[1] * f(np.cos(et), expo[0]) * f(np.sin(o), expo[1]),
                     semi[2] * f(np.sin(et), expo[0])], -1).reshape(-1, 3)
    verts = np.concatenate([ring, [[0.0, 0.0, -semi[2]], [0.0, 0.0, semi[2]]]])
    n_r, n_o = eta.size, om.size
    south, north = len(verts) - 2, len(verts) - 1
    faces = []
    for i in range(n_r - 1):
        for j in range(n_o):
            a, b = i * n_o + j, i * n_o + (j + 1) % n_o
            faces += [(a, b, b + n_o), (a, b + n_o, a + n_o)]
    for j in range(n_o):
        faces.append((south, (j + 1) % n_o, j))
        top = (n_r - 1) * n_o
        faces.append((north, top + j, top + (j + 1) % n_o))
    return verts, np.asarray(faces, np.uint32)


def _spow(x, p):
    """x ** p for x >= 0 (0 at 0) with finite derivatives of every order (double where)."""
    pos = x > 0
    return jnp.where(pos, jnp.exp(p * jnp.log(jnp.where(pos, x, 1.0))), 0.0)


def _norm2(u, v, p):
    """(||(u, v)||_p, d/du, d/dv) for u, v >= 0, p >= 1, scaled by max(u, v) (no overflow)."""
    m = jnp.maximum(u, v)
    pos = m > 0
    ms = jnp.where(pos, m, 1.0)
    s = _spow(u / ms, p) + _spow(v / ms, p)  # in [1, 2] where pos
    norm = jnp.where(pos, ms * jnp.exp(jnp.log(jnp.where(pos, s, 1.0)) / p), 0.0)
    ns = jnp.where(pos, norm, 1.0)
    return norm, _spow(u / ns, p - 1.0), _spow(v / ns, p - 1.0)


def _nested(x, y, z, sx, sy, sz, p_out, p_in):
    """The nested norm N(x, y, z) = ||( ||(sx|x|, sy|y|)||_p_in, sz|z| )||_p_out and its
    gradient (components). With the dual exponents and the semi-axes as scales it is the
    support function and the support point; with 2/e and their inverses, the gauge."""
    w, dwx, dwy = _norm2(sx * jnp.abs(x), sy * jnp.abs(y), p_in)
    h, dhw, dhz = _norm2(w, sz * jnp.abs(z), p_out)
    return h, (jnp.sign(x) * sx * dwx * dhw, jnp.sign(y) * sy * dwy * dhw, jnp.sign(z) * sz * dhz)


def _golden(f, lo, hi, iterations):
    """Elementwise maximum of a unimodal f over [lo, hi] by golden-section search.

    f(x) -> (value, aux) on arrays of the batch shape. Returns (x, value, aux) of the best
    probe; the maximiser lies within golden^iterations (hi - lo) of x."""
    g = _GOLD
    x1 = hi - g * (hi - lo)
    x2 = lo + g * (hi - lo)
    (f1, a1), (f2, a2) = f(x1), f(x2)

    def body(_, s):
        lo, hi, x1, x2, f1, f2, a1, a2 = s
        left = f1 >= f2  # the maximum lies in [lo, x2]
        lo, hi = jnp.where(left, lo, x1), jnp.where(left, x2, hi)
        xn = jnp.where(left, hi - g * (hi - lo), lo + g * (hi - lo))
        fn, an = f(xn)
        return (lo, hi, jnp.where(left, xn, x2), jnp.where(left, x1, xn),
                jnp.where(left, fn, f2), jnp.where(left, f1, fn),
                jnp.where(left, an, a2), jnp.where(left, a1, an))

    _, _, x1, x2, f1, f2, a1, a2 = jax.lax.fori_loop(
        0, iterations, body, (lo, hi, x1, x2, f1, f2, a1, a2))
    first = f1 >= f2
    return jnp.where(first, x1, x2), jnp.where(first, f1, f2), jnp.where(first, a1, a2)


def _unit3(v, fallback):
    vv = dot(v, v)
    ok = vv > 1e-200 if v[0].dtype == jnp.float64 else vv > 1e-30
    # 1 / sqrt, not rsqrt: XLA:CPU's float64 rsqrt is accurate to ~1e-8 only.
    inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, vv, 1.0)), 0.0)
    return tuple(jnp.where(ok, v[i] * inv, fallback[i]) for i in range(3))


def _chart_basis(n0, d):
    """Orthonormal t1, t2 tangent at the unit n0, t1 along d's tangential part (so that the
    segment's kink n.d = 0 is a line u = const of the chart); any tangent where d is along n0."""
    zero, one = jnp.zeros_like(n0[0]), jnp.ones_like(n0[0])
    use_x = jnp.abs(n0[0]) <= jnp.maximum(jnp.abs(n0[1]), jnp.abs(n0[2]))
    perp = _unit3((jnp.where(use_x, zero, -n0[2]), jnp.where(use_x, n0[2], zero),
                   jnp.where(use_x, -n0[1], n0[0])), (zero, zero, one))
    dn = dot(d, n0)
    dt = tuple(d[i] - dn * n0[i] for i in range(3))
    big = dot(dt, dt) > (1e-12 * dot(d, d))
    t1 = _unit3(tuple(jnp.where(big, dt[i], perp[i]) for i in range(3)), perp)
    t2 = (n0[1] * t1[2] - n0[2] * t1[1], n0[2] * t1[0] - n0[0] * t1[2],
          n0[0] * t1[1] - n0[1] * t1[0])
    return t1, t2


def _solve(pa, pb, semi, p_out, p_in, q_out, q_in, iterations):
    """The maximiser n* of (*) (body frame, unit, 3-tuple), values not differentiated."""
    sx, sy, sz = semi
    batch = pa[0].shape

    def gap(n):  # G(n) for an unnormalised n (3-tuple of arrays broadcasting with the batch)
        h, _ = _nested(*n, sx, sy, sz, p_out, p_in)
        return jnp.minimum(dot(n, pa), dot(n, pb)) - h

    # 1. Seeds (..., K): cube directions, the same scaled by 1/semi-axes, gauge normals.
    cube = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                     if (i, j, k) != (0, 0, 0)], dtype=float)
    seeds = [tuple(jnp.broadcast_to(jnp.asarray(cube[:, i], pa[0].dtype), (*batch, 26))
                   for i in range(3))]
    seeds.append(tuple(seeds[0][i] / s[..., None] for i, s in enumerate(semi)))
    mid = tuple(0.5 * (pa[i] + pb[i]) for i in range(3))
    inv = tuple(1.0 / s for s in semi)
    for p in (pa, pb, mid):
        _, grad = _nested(*p, *inv, q_out, q_in)
        seeds.append(tuple(gi[..., None] for gi in grad))
    seeds = tuple(jnp.concatenate([s[i] for s in seeds], axis=-1) for i in range(3))
    one = jnp.ones_like(seeds[0])
    seeds = _unit3(seeds, (0.0 * one, 0.0 * one, one))
    expand = lambda v: tuple(x[..., None] for x in v)  # noqa: E731
    sv = jnp.minimum(dot(seeds, expand(pa)), dot(seeds, expand(pb))) \
        - _nested(*seeds, *(s[..., None] for s in semi), p_out[..., None], p_in[..., None])[0]
    k = jnp.argmax(sv, axis=-1)[..., None]
    n0 = tuple(jnp.take_along_axis(s, k, axis=-1)[..., 0] for s in seeds)
    d = tuple(pb[i] - pa[i] for i in range(3))

    def chart(center, half, normalized):
        t1, t2 = _chart_basis(center, d)
        lo, hi = -half, half

        def point(u, v):
            return tuple(center[i] + u * t1[i] + v * t2[i] for i in range(3))

        def value(u, v):
            n = point(u, v)
            f = gap(n)
            f_unit = f / jnp.sqrt(dot(n, n))  # |n| >= 1 on the chart
            return jnp.where(normalized | (f > 0), f_unit, f)

        def outer(u):
            v, fv, _ = _golden(lambda v: (value(u, v), v), lo, hi, iterations)
            return fv, v

        u, _, v = _golden(outer, lo, hi, iterations)
        n = _unit3(point(u, v), center)
        return n, gap(n)

    # The three passes as one loop (one chart compiled): A (quasi-concave, at n0), B (G/|n|,
    # at n0), the polish (G/|n|, at the best so far, a window just wider than A's bracket).
    dtype = pa[0].dtype
    halves = jnp.asarray([_WINDOW, _WINDOW, 4.0 * _WINDOW * _GOLD ** iterations], dtype)
    flags = jnp.asarray([False, True, True])

    def one_pass(carry, xs):
        best, g_best, i = carry
        half, normalized = xs
        center = tuple(jnp.where(i < 2, n0[j], best[..., j]) for j in range(3))
        n, g = chart(center, jnp.full(batch, half, dtype), normalized)
        # One select of the stacked vector: XLA recomputes g in each consumer's fusion and may
        # round the copies differently, so per-component selects on a near-tie could mix two
        # directions into a non-unit one.
        better = g > g_best  # a pass never makes the answer worse
        best = jnp.where(better[..., None], jnp.stack(n, axis=-1), best)
        return (best, jnp.where(better, g, g_best), i + 1), None

    (best, _, _), _ = jax.lax.scan(one_pass, (jnp.stack(n0, axis=-1), gap(n0), 0),
                                   (halves, flags))
    return best[..., 0], best[..., 1], best[..., 2]


def _d1(f, x):
    """The elementwise derivative of f at x (f acts elementwise on arrays of x's shape)."""
    return jax.jvp(f, (x,), (jnp.ones_like(x),))[1]


def _implicit_direction(n, pa, pb, semi, p_out, p_in, end):
    """The solver's maximiser n (stopped, unit, body frame) made differentiable by the
    implicit function theorem: n + delta, delta one Newton step of the maximisation of
    G(n) / |n| on the chart tangent at n (~0 at the solver's optimum; its derivative
    -H^-1 dg/dtheta is the derivative of the maximiser). H is taken at stopped
    inputs (its own derivative meets g = 0). `end`: 0 the optimum's segment point is a, 1 b
    (G smooth: a 2-D step), -1 interior (n on the kink n.d = 0: a 1-D step along the kink,
    which moves with d). Where H is not safely negative definite the step is 0 (the
    direction's derivative dropped: flat faces, where the witness is not unique)."""
    sg = jax.lax.stop_gradient
    d = tuple(pb[i] - pa[i] for i in range(3))
    t1, t2 = _chart_basis(n, tuple(sg(c) for c in d))
    zero = jnp.zeros_like(n[0])
    live = (pa, pb, semi, p_out, p_in)
    stopped = jax.tree.map(sg, live)

    def chart(u, v):
        return tuple(n[i] + u * t1[i] + v * t2[i] for i in range(3))

    def f_end(u, v, args):
        pa, pb, semi, p_out, p_in = args
        m = chart(u, v)
        p = tuple(jnp.where(end == 1, pb[i], pa[i]) for i in range(3))
        h, _ = _nested(*m, *semi, p_out, p_in)
        return (dot(m, p) - h) / jnp.sqrt(dot(m, m))

    td = dot(t1, d)
    td_ok = jnp.abs(td) > 1e-12 * jnp.sqrt(dot(d, d)) + 1e-300

    def kink_u(v, args):  # u keeping the chart point on the kink n.d = 0 (d of args)
        pa, pb = args[0], args[1]
        dd = tuple(pb[i] - pa[i] for i in range(3))
        den = jnp.where(td_ok, dot(t1, dd), 1.0)
        return -(dot(n, dd) + v * dot(t2, dd)) / den

    def f_kink(v, args):
        pa, _, semi, p_out, p_in = args
        m = chart(kink_u(v, args), v)
        h, _ = _nested(*m, *semi, p_out, p_in)
        return (dot(m, pa) - h) / jnp.sqrt(dot(m, m))

    # 2-D step (an end point).
    gu = _d1(lambda u: f_end(u, zero, live), zero)
    gv = _d1(lambda v: f_end(zero, v, live), zero)
    huu = _d1(lambda u: _d1(lambda w: f_end(w, zero, stopped), u), zero)
    hvv = _d1(lambda v: _d1(lambda w: f_end(zero, w, stopped), v), zero)
    huv = _d1(lambda v: _d1(lambda u: f_end(u, v, stopped), zero), zero)
    det = huu * hvv - huv * huv
    ok2 = (huu < 0) & (det > 1e-12 * (huu * huu + hvv * hvv)) & jnp.isfinite(det)
    det_safe = jnp.where(ok2, det, 1.0)
    du2 = jnp.where(ok2, -(hvv * gu - huv * gv) / det_safe, 0.0)
    dv2 = jnp.where(ok2, -(huu * gv - huv * gu) / det_safe, 0.0)
    # 1-D step along the kink.
    gk = _d1(lambda v: f_kink(v, live), zero)
    hk = _d1(lambda v: _d1(lambda w: f_kink(w, stopped), v), zero)
    okk = (hk < 0) & td_ok & jnp.isfinite(hk) & (jnp.abs(hk) > 1e-12 * (jnp.abs(huu)
                                                                       + jnp.abs(hvv)))
    dvk = jnp.where(okk, -gk / jnp.where(okk, hk, -1.0), 0.0)
    duk = jnp.where(okk, kink_u(dvk, live), 0.0)
    kink = end < 0
    du, dv = jnp.where(kink, duk, du2), jnp.where(kink, dvk, dv2)
    ok = jnp.isfinite(du) & jnp.isfinite(dv)
    du, dv = jnp.where(ok, du, 0.0), jnp.where(ok, dv, 0.0)
    # A small step is also taken in value: it refines the direction the golden-section search
    # leaves ~sqrt(eps) off (G is flat at its maximum), so the witnesses are smooth functions
    # of the inputs. A larger one (a solve far from stationary, e.g. deep inside) is not.
    small = sg(du * du + dv * dv) < 1e-8
    du = jnp.where(small, du, du - sg(du))
    dv = jnp.where(small, dv, dv - sg(dv))
    return _unit3(chart(du, dv), n)


def capsule_superquadric_kernel(a, b, r, center, rotation, semi, expo, iterations):
    """Separation of capsules (a, b, r) and superquadrics, all broadcast to one batch shape."""
    sg = jax.lax.stop_gradient
    dtype = a.dtype
    e = jnp.clip(expo, 0.0, _E_MAX)
    p_out, p_in = 2.0 / (2.0 - e[..., 0]), 2.0 / (2.0 - e[..., 1])
    es = jnp.maximum(e, _E_SEED)
    q_out, q_in = 2.0 / es[..., 0], 2.0 / es[..., 1]
    rt = jnp.swapaxes(rotation, -1, -2)
    pa = jnp.einsum("...ij,...j->...i", rt, a - center)  # the segment in the body frame
    pb = jnp.einsum("...ij,...j->...i", rt, b - center)
    n = _solve(split(sg(pa)), split(sg(pb)), split(sg(semi)), sg(p_out), sg(p_in), sg(q_out),
               sg(q_in), iterations)
    n = tuple(sg(c) for c in n)
    semi_c = split(semi)
    h, y = _nested(*n, *semi_c, p_out, p_in)  # support value and point at the stopped n
    pa_c, pb_c = split(pa), split(pb)
    gap_a, gap_b = dot(n, pa_c), dot(n, pb_c)
    value = jnp.minimum(gap_a, gap_b) - h  # the lower bound G(n*): the reported value
    # t*: the axis point of the optimum, x* = y* + G n* projected on the segment; where n* is
    # clearly not perpendicular to the segment, the lower end.
    d = tuple(pb_c[i] - pa_c[i] for i in range(3))
    dd = dot(d, d)
    tiny = float(np.finfo(np.dtype(dtype)).tiny) ** 0.5
    nd = gap_b - gap_a
    tol = 1e-7 * jnp.sqrt(dd)
    long = dd > tiny
    end = sg(jnp.where(long, jnp.where(nd > tol, 0, jnp.where(nd < -tol, 1, -1)), 0))
    x_guess = tuple(y[i] + value * n[i] - pa_c[i] for i in range(3))
    t_proj = jnp.clip(dot(x_guess, d) / jnp.where(long, dd, 1.0), 0.0, 1.0)
    t_star = sg(jnp.where(end < 0, t_proj, end.astype(dtype)))
    # The distance: Danskin's derivative (n*, t* stopped; exact at a unique maximiser).
    g_t = gap_a + t_star * nd - h  # = value at the optimum, with the derivative split by t*
    axis_distance = sg(value) + g_t - sg(g_t)
    # The witnesses and the normal: from the maximiser made differentiable (implicit function
    # theorem), so that what reads them (a push along the normal, the Jacobian at the witness
    # point) has the derivative of the true maximiser, not of a frozen direction.
    n_live = _implicit_direction(n, split(pa), split(pb), semi_c, p_out, p_in, end)
    _, y_live = _nested(*n_live, *semi_c, p_out, p_in)
    x_live = tuple(y_live[i] + axis_distance * n_live[i] - pa_c[i] for i in range(3))
    t_live = jnp.where(end < 0, jnp.clip(dot(x_live, d) / jnp.where(long, dd, 1.0), 0.0,
                                         1.0), t_star)
    n_world = jnp.einsum("...ij,...j->...i", rotation, jnp.stack(n_live, axis=-1))
    normal = -n_world  # from the capsule towards the superquadric
    point_y = center + jnp.einsum("...ij,...j->...i", rotation, jnp.stack(y_live, axis=-1))
    axis_point = a + t_live[..., None] * (b - a)
    point_x = axis_point + r[..., None] * normal
    return Separation(axis_distance - r, point_x, point_y, normal)


_kernel_jit = jax.jit(capsule_superquadric_kernel, static_argnames="iterations")


def capsule_superquadric_separation(capsule: Capsule, sq: Superquadric,
                                    iterations: int | None = None) -> Separation:
    """Signed separation of capsules and superquadrics (leading dimensions broadcast).

    Args:
        capsule: Capsule (..., 3) endpoints, (...) radius, m.
        sq: Superquadric (see `superquadric`, `ellipsoid`).
        iterations: golden-section steps per search level (static; each pass costs
            (iterations + 2)^2 support evaluations, three passes). None: 36 in float64
            (float64 rounding), 20 in float32 (3x fewer evaluations; against 36, float64:
            ellipsoids within 8e-9 m apart and 7e-7 m inside, rounded boxes e = 0.3 within
            1.6e-7 m apart, 7e-5 m inside: below float32's resolution of metres apart).
    Returns a Separation: distance (...) m, the maximum of (*) minus r (apart: the distance;
    overlapping: minus the translational penetration depth, or a deeper bound, module
    docstring); point_x = the capsule's axis point + r normal; point_y the support point of
    the superquadric in the direction -normal (on its surface); normal (..., 3), unit, from the
    capsule towards the superquadric (moving the superquadric along it increases the
    distance). Apart, |point_y - point_x| = distance up to the solver's accuracy.
    """
    capsule = as_capsule(capsule)
    if not isinstance(sq, Superquadric):
        raise TypeError(f"sq: expected a jaxdmp Superquadric (see jaxdmp.superquadrics."
                        f"superquadric), got {type(sq).__name__}")
    dtype = _checks.float_dtype(capsule.a, sq.center)
    if iterations is None:
        iterations = 36 if jnp.dtype(dtype) == jnp.float64 else 20
    iterations = _checks.as_int("iterations", iterations, minimum=1, maximum=200)
    shape = jnp.broadcast_shapes(capsule.a.shape[:-1], np.shape(capsule.radius),
                                 sq.center.shape[:-1])
    bc = lambda v, tail: jnp.broadcast_to(jnp.asarray(v, dtype), (*shape, *tail))  # noqa: E731
    return _kernel_jit(bc(capsule.a, (3,)), bc(capsule.b, (3,)), bc(capsule.radius, ()),
                       bc(sq.center, (3,)), bc(sq.rotation, (3, 3)), bc(sq.semi_axes, (3,)),
                       bc(sq.exponents, (2,)), iterations=iterations)

