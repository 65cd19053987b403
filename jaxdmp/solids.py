"""Solid obstacles beside the capsules: oriented boxes and superquadrics (ellipsoids, rounded
boxes), each kind a padded, masked block of its own in `Obstacles`.

A kind names its block (the `Obstacles` fields and the `obstacles` arguments), checks a batch
built by hand, and gives two kernels on one broadcast batch shape: the exact separation of
capsules and solids (differentiable), and the values-only distance that picks each link's
nearest solid. For boxes both are the one exact closed form (`jaxdmp.boxes`); for
superquadrics the selection runs the same solver with 8 golden-section steps instead of 12
(float32) / 36 (float64), and only the winner gets the full solve (a tie within the coarse
solve's error, ~2e-3 m, may pick either of two nearly equidistant solids).

Every consumer (the monitor, the steering field, the push, the safety layer, the clearance
metrics, the tuning loss) loops over the kinds present, so a new kind is one entry of `KINDS`.

Indices of the obstacle axis: the O capsule slots first, then each kind's block in `KINDS`
order (box k is O + k, superquadric k is O + B + k), then the other arms' links.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import boxes as _boxes
from jaxdmp import superquadrics as _sq
from jaxdmp._vec import split
from jaxdmp.geometry import NO_CONTACT, Capsule, argmin_last

__all__: list[str] = []  # internal: the kernels' shared entry points, no validation


@dataclasses.dataclass(frozen=True, eq=False)  # compared and hashed by identity
class SolidKind:
    """One kind of solid obstacle (static).

    Attributes:
        name: singular ("box"); `plural` the `Obstacles` field and `obstacles` argument
            ("boxes"), `name + "_mask"` its mask, `name + "_capacity"` its capacity.
        cls: the primitive's dataclass; `tails` its fields' (name, trailing shape), in order.
        pad: each field's value in a padding slot (masked out; finite, non-degenerate).
        separation: (a, b, r, *fields) -> Separation, every argument broadcast to one batch.
        selection: (a, b, r, *fields) -> distance (values only, may be coarser).
        check: (batch, name) -> batch, the Python-boundary checks of a hand-built batch.
    """

    name: str
    plural: str
    cls: type
    tails: tuple
    pad: tuple
    separation: Callable
    selection: Callable
    check: Callable

    @property
    def mask_field(self) -> str:
        return f"{self.name}_mask"

    @property
    def capacity_name(self) -> str:
        return f"{self.name}_capacity"

    def fields(self, prims) -> tuple:
        return tuple(getattr(prims, f) for f, _ in self.tails)


def _box_selection(a, b, r, center, rotation, half):
    return _boxes.capsule_box_kernel(a, b, r, center, rotation, half).distance


# The obstacles' superquadric solve: 36 golden-section steps in float64 (the kernel's
# default, float64 rounding), 12 in float32 (2.5x fewer support evaluations than the
# kernel's float32 default of 20; apart within 3e-5 m of the float64 value, measured in
# tests/test_superquadric_obstacles.py, far below what a controller's margin resolves).
ITERATIONS = {"float64": 36, "float32": 12}


def _sq_iterations(dtype) -> int:
    return ITERATIONS["float64" if jnp.dtype(dtype) == jnp.float64 else "float32"]


def _sq_separation(a, b, r, center, rotation, semi, expo):
    return _sq.capsule_superquadric_kernel(a, b, r, center, rotation, semi, expo,
                                           _sq_iterations(a.dtype))


SELECTION_ITERATIONS = 8  # the superquadric selection's golden-section steps (docstring)


def _sq_selection(a, b, r, center, rotation, semi, expo):
    return _sq.capsule_superquadric_kernel(a, b, r, center, rotation, semi, expo,
                                           SELECTION_ITERATIONS).distance


_EYE = np.eye(3)
BOX = SolidKind("box", "boxes", _boxes.Box,
                (("center", (3,)), ("rotation", (3, 3)), ("half_extents", (3,))),
                (np.zeros(3), _EYE, np.zeros(3)),
                _boxes.capsule_box_kernel, _box_selection, _boxes.check_box)
SUPERQUADRIC = SolidKind(
    "superquadric", "superquadrics", _sq.Superquadric,
    (("center", (3,)), ("rotation", (3, 3)), ("semi_axes", (3,)), ("exponents", (2,))),
    (np.zeros(3), _EYE, np.ones(3), np.ones(2)),
    _sq_separation, _sq_selection, _sq.check_superquadric)
KINDS = (BOX, SUPERQUADRIC)


# ------------------------------------------------------------------ blocks of an obstacle set


def capacity(obs, kind: SolidKind) -> int:
    """Static: the slots of `kind`'s block in `obs` (0 without one)."""
    m = getattr(obs, kind.mask_field)
    return 0 if m is None else int(np.shape(m)[-1])


def present(obs) -> tuple:
    """Static: the kinds with a block of at least one slot."""
    return tuple(k for k in KINDS if capacity(obs, k) > 0)


def total_capacity(obs) -> int:
    """Static: the solid slots of every kind (the other arms' links come after them)."""
    return sum(capacity(obs, k) for k in KINDS)


def offset(obs, kind: SolidKind) -> int:
    """Static: the obstacle index of `kind`'s first slot (module docstring)."""
    n = int(np.shape(obs.mask)[-1])
    for k in KINDS:
        if k is kind:
            return n
        n += capacity(obs, k)
    raise ValueError(f"unknown solid kind {kind.name}")


def block(obs, kind: SolidKind, dtype, arm_axis: bool = False):
    """(primitives of `dtype`, mask) of `kind`'s block: (..., K), or with `arm_axis`
    (..., 1, K), shared by the A arms of a scene."""
    prims = getattr(obs, kind.plural)
    mask = jnp.asarray(getattr(obs, kind.mask_field))
    prims = jax.tree.map(lambda v: jnp.asarray(v, dtype), prims)
    if arm_axis:
        n = mask.ndim  # a leaf's batch part ends at axis n - 1 (the solids' axis)
        prims = jax.tree.map(lambda v: jnp.expand_dims(v, n - 1), prims)
        mask = mask[..., None, :]
    return prims, mask


# ------------------------------------------------------------------ kernels over blocks


def _call(fn, kind: SolidKind, a, b, r, prims, expand: bool):
    """fn(a, b, r, *fields) with everything broadcast to one batch shape; `expand`: pairs
    (capsules (..., N) against solids (..., M) -> (..., N, M)), else elementwise."""
    fields = kind.fields(prims)
    if expand:
        a, b, r = a[..., :, None, :], b[..., :, None, :], r[..., :, None]
        fields = tuple(jnp.expand_dims(v, -1 - len(t) - 1)
                       for v, (_, t) in zip(fields, kind.tails))
    shapes = [a.shape[:-1], b.shape[:-1], r.shape] + [
        v.shape[:v.ndim - len(t)] for v, (_, t) in zip(fields, kind.tails)]
    shape = jnp.broadcast_shapes(*shapes)
    bc = lambda v, tail: jnp.broadcast_to(v, (*shape, *tail))  # noqa: E731
    return fn(bc(a, (3,)), bc(b, (3,)), bc(r, ()),
              *(bc(v, t) for v, (_, t) in zip(fields, kind.tails)))


def all_distances(kind: SolidKind, x: Capsule, prims):
    """(..., N, M) selection distances of every capsule of x (..., N) to every solid (..., M),
    values only (no derivatives)."""
    sg = jax.lax.stop_gradient
    prims = jax.tree.map(lambda v: sg(jnp.asarray(v, x.radius.dtype)), prims)
    return _call(kind.selection, kind, sg(x.a), sg(x.b), sg(x.radius), prims, True)


def pair_separations(kind: SolidKind, x: Capsule, prims):
    """Separation (..., N, M) of every capsule of x (..., N) and every solid (..., M), exact."""
    prims = jax.tree.map(lambda v: jnp.asarray(v, x.radius.dtype), prims)
    return _call(kind.separation, kind, x.a, x.b, x.radius, prims, True)


def _packed(kind: SolidKind, prims, dtype):
    """(..., M, P): the fields flattened into one row, one array to gather."""
    fields = [jnp.asarray(v, dtype) for v in kind.fields(prims)]
    lead = jnp.broadcast_shapes(*(v.shape[:v.ndim - len(t)]
                                  for v, (_, t) in zip(fields, kind.tails)))
    return jnp.concatenate([jnp.broadcast_to(v, (*lead, *t)).reshape(*lead, int(np.prod(t)))
                            for v, (_, t) in zip(fields, kind.tails)], axis=-1)


def _unpacked(kind: SolidKind, p):
    out, i = [], 0
    for _, t in kind.tails:
        n = int(np.prod(t))
        out.append(p[..., i:i + n].reshape(*p.shape[:-1], *t))
        i += n
    return kind.cls(*out)


def nearest(kind: SolidKind, x: Capsule, prims, mask, x_parts=None, d_all=None):
    """Per capsule of x (..., N) its nearest valid solid of `prims` (..., M) (both batch
    shapes broadcast once an N axis is inserted before the M axis; mask broadcastable to
    (..., N, M)).

    Returns (index (..., N) int32, valid (..., N), (distance, point_x 3-tuple, point_y
    3-tuple, normal 3-tuple)) like `geometry.nearest_components`: the selection by value (no
    gradient through the choice), the winner's separation exact and differentiable; distance
    `NO_CONTACT` where no solid is valid. `x_parts`: x's endpoints (a, b) as 3-tuples of
    component arrays, which the exact separation then reads. `d_all`: `all_distances(kind,
    x, prims)` where the caller has it (a second selection with another mask reuses it).
    """
    dtype = x.radius.dtype
    packed = _packed(kind, prims, dtype)  # (..., M, P)
    if d_all is None:
        d_all = all_distances(kind, x, prims)
    d_all = jnp.where(mask, d_all, jnp.inf)
    index, d_min = argmin_last(d_all)  # (..., N)
    valid = jnp.isfinite(d_min)
    packed = jnp.broadcast_to(packed, (*index.shape[:-1], *packed.shape[-2:]))
    win = _unpacked(kind, jnp.take_along_axis(packed, index[..., None], axis=-2))  # (..., N)
    lead = index.shape
    if x_parts is None:
        xa, xb = (jnp.broadcast_to(v, (*lead, 3)) for v in (x.a, x.b))
    else:
        xa, xb = (jnp.broadcast_to(jnp.stack(e, axis=-1), (*lead, 3)) for e in x_parts)
    sep = kind.separation(xa, xb, jnp.broadcast_to(x.radius, lead), *kind.fields(win))
    d = jnp.where(valid, sep.distance, jnp.asarray(NO_CONTACT, dtype))
    return index, valid, (d, split(sep.point_x), split(sep.point_y), split(sep.normal))


def point_closest(kind: SolidKind, x, prims, mask):
    """Each solid's closest surface point seen from points x (..., 3) (the steering field):
    prims (..., M) broadcast with x's batch, mask (..., M).

    Returns (to_surface (..., M, 3), the vector from x to the solid's closest surface point
    (inside: to where the shortest way out leaves it), distance (..., M) signed, NO_CONTACT
    where masked)."""
    p = jnp.asarray(x)[..., None, :]
    prims = jax.tree.map(lambda v: jnp.asarray(v, p.dtype), prims)
    sep = _call(kind.separation, kind, p, p, jnp.zeros(p.shape[:-1], p.dtype), prims, False)
    mask = jnp.broadcast_to(jnp.asarray(mask), sep.distance.shape)
    dist = jnp.where(mask, sep.distance, jnp.asarray(NO_CONTACT, p.dtype))
    return sep.point_y - sep.point_x, dist
