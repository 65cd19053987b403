"""The obstacle world: `Obstacles`, the padded, masked set of capsules (spheres: zero-length
capsules), boxes and superquadrics that every monitor, field and controller reads, and its
builders and checks.

Fixed capacities with a validity mask: adding, moving or removing an obstacle changes values,
never shapes, so nothing recompiles.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks, solids
from jaxdmp.boxes import Box
from jaxdmp.geometry import (
    Capsule,
    all_spheres,
    as_capsule,
    capsule_batch_shape,
)
from jaxdmp.superquadrics import Superquadric

__all__ = ["Obstacles", "check_obstacles", "nonempty_obstacles", "obstacles"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Obstacles:
    """A padded set of obstacles: capsules (spheres are zero-length capsules) and, each in a
    block of their own, oriented boxes and superquadrics (`jaxdmp.solids`).

    Attributes:
        capsules: Capsule (..., O), metres; entries with mask False are ignored (any finite
            values, e.g. zeros).
        mask: (..., O) bool, True for a present obstacle.
        spheres: static: every capsule is a sphere (a == b), so the controller's link
            distances use the point-segment kernels (~2x faster). `obstacles` sets it when
            its input is concrete and every a equals its b; moving spheres stay spheres.
            Entry points refuse True for capsules that are not spheres.
        boxes: None, or Box (..., B) (`jaxdmp.boxes`): oriented boxes (a table, a shelf, a
            wall), exact capsule-box distances.
        box_mask: (..., B) bool, True for a present box (with `boxes`).
        superquadrics: None, or Superquadric (..., S) (`jaxdmp.superquadrics`): ellipsoids,
            rounded boxes; capsule distances by the fixed-iteration solver there.
        superquadric_mask: (..., S) bool, True for a present superquadric.
    A scenario's linear `obstacle_velocity` moves the capsules; boxes and superquadrics move
    in a rollout along `obstacle_traj` (the safety layer counts their centres' velocity),
    and the Monitor and the Controller move them between steps.

    Obstacle indices (`Nearest.index`, `Trajectory.nearest_obstacle`) run over the capsules
    first, then the boxes, then the superquadrics: box k is index O + k, superquadric k is
    O + B + k, O the capsule slots the kernels see (an empty capsule block, capacity 0, is
    one masked stand-in slot there: box k is then 1 + k).
    """

    capsules: Capsule
    mask: jax.Array
    spheres: bool = dataclasses.field(default=False, metadata=dict(static=True))
    boxes: Box | None = None
    box_mask: jax.Array | None = None
    superquadrics: Superquadric | None = None
    superquadric_mask: jax.Array | None = None

    @property
    def capacity(self) -> int:
        """Capsule slots O (boxes and superquadrics have their own capacities)."""
        return int(np.shape(self.mask)[-1])

    @property
    def box_capacity(self) -> int:
        return solids.capacity(self, solids.BOX)

    @property
    def superquadric_capacity(self) -> int:
        return solids.capacity(self, solids.SUPERQUADRIC)


def obstacles(capsules: Capsule | None = None, mask=None, capacity: int | None = None, *,
              boxes: Box | None = None, box_mask=None, box_capacity: int | None = None,
              superquadrics: Superquadric | None = None, superquadric_mask=None,
              superquadric_capacity: int | None = None) -> Obstacles:
    """Validated obstacle set from capsules (..., O), boxes (..., B) and / or superquadrics
    (..., S), each block optionally padded to its capacity.

    Padding adds masked-out zero-size spheres (boxes; unit spheres for superquadrics) at the
    origin; a fixed capacity keeps one compiled monitor for any number of obstacles up to it.
    An empty set (O = 0, capacity 0 or None, no solids) is valid: every entry point then
    reports no contact (distance `NO_CONTACT`).

    Args:
        capsules: Capsule (..., O), metres; None with solids: no capsules (O = 0).
        mask: optional bool (..., O), True for a present obstacle (default: all present).
        capacity: optional int >= O: the capsule axis is padded to it.
        boxes: optional Box (..., B) (`jaxdmp.boxes.box`); leading dimensions broadcast with
            the capsules'.
        box_mask: optional bool (..., B) (default: all present).
        box_capacity: optional int >= B: the box axis is padded to it.
        superquadrics: optional Superquadric (..., S) (`jaxdmp.superquadrics.superquadric`,
            `ellipsoid`).
        superquadric_mask: optional bool (..., S) (default: all present).
        superquadric_capacity: optional int >= S: the superquadric axis is padded to it.

    Examples:
        Two spheres padded to 4 slots: the two padding slots are masked out, zero-size
        spheres.

        >>> import numpy as np, jaxdmp
        >>> obs = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((2, 3)), np.full(2, 0.25)), capacity=4)
        >>> obs.mask.tolist(), obs.capsules.radius.tolist(), obs.spheres
        ([True, True, False, False], [0.25, 0.25, 0.0, 0.0], True)
    """
    given = dict(boxes=(boxes, box_mask, box_capacity),
                 superquadrics=(superquadrics, superquadric_mask, superquadric_capacity))
    checked = {}
    for kind in solids.KINDS:
        prims, m, cap = given[kind.plural]
        if prims is None:
            if m is not None or cap is not None:
                raise ValueError(f"{kind.mask_field}, {kind.capacity_name}: given without "
                                 f"{kind.plural}")
            continue
        prims = kind.check(prims, kind.plural)
        if np.ndim(prims.center) < 2:
            raise ValueError(f"{kind.plural}: need a {kind.name} axis, shape (..., K), got a "
                             f"single {kind.name} (add one with "
                             f"jax.tree.map(lambda v: v[None], {kind.name}))")
        checked[kind.plural] = prims
    if capsules is None:
        if not checked:
            raise TypeError("obstacles: give capsules, boxes, superquadrics, or some of them")
        first = next(iter(checked.values()))
        dtype = _checks.float_dtype(_checks.as_array("center", first.center))
        lead = tuple(np.shape(first.center)[:-2])
        capsules = Capsule(np.zeros((*lead, 0, 3), dtype), np.zeros((*lead, 0, 3), dtype),
                           np.zeros((*lead, 0), dtype))
    obs = _capsule_block(capsules, mask, capacity)
    for kind in solids.KINDS:
        if kind.plural in checked:
            _, m, cap = given[kind.plural]
            obs = dataclasses.replace(obs, **_solid_block(kind, checked[kind.plural], m, cap,
                                                          obs.mask.shape[:-1]))
    return obs


def _solid_block(kind, prims, mask, capacity, lead) -> dict:
    """The padded, masked block of one solid kind for `obstacles` (its two fields)."""
    shape = tuple(np.shape(prims.center)[:-1])
    if _checks._broadcast(tuple(shape[:-1]), tuple(lead)) is None:
        raise ValueError(f"{kind.plural}: batch shape {shape[:-1]} does not broadcast with the "
                         f"capsules' {tuple(lead)}")
    mname = kind.mask_field
    if mask is None:
        mask = np.ones(shape, bool)
    mask = _check_mask(mask, shape, mname)
    if _checks._broadcast(tuple(np.shape(mask)), shape) != shape:
        raise ValueError(f"{mname}: shape {tuple(np.shape(mask))} does not broadcast to "
                         f"the {kind.plural}' {shape}")
    dtype = _checks.float_dtype(_checks.as_array("center", prims.center))
    fields = [jnp.asarray(v, dtype) for v in kind.fields(prims)]
    m = jnp.broadcast_to(jnp.asarray(mask), shape)
    if capacity is not None:
        capacity = _checks.as_int(kind.capacity_name, capacity, minimum=0)
        extra = capacity - shape[-1]
        if extra < 0:
            raise ValueError(f"{kind.capacity_name}: {capacity} is below the {shape[-1]} "
                             f"{kind.plural} given")
        fields = [jnp.concatenate([v, jnp.broadcast_to(jnp.asarray(pad, dtype),
                                                       (*shape[:-1], extra, *t))], axis=-1 - len(t))
                  for v, pad, (_, t) in zip(fields, kind.pad, kind.tails)]
        m = jnp.pad(m, [(0, 0)] * (len(shape) - 1) + [(0, extra)])
    return {kind.plural: kind.cls(*fields), mname: m}


def _capsule_block(capsules, mask, capacity) -> Obstacles:
    """The capsule block of `obstacles`."""
    caps = as_capsule(capsules, "capsules")
    shape = capsule_batch_shape(caps)
    if not shape:
        raise ValueError("capsules: need an obstacle axis, shape (..., O), got a single "
                         "capsule (add one with capsule[None])")
    if capacity is not None:
        capacity = _checks.as_int("capacity", capacity, minimum=0)
    mask = np.ones(shape, bool) if mask is None else _check_mask(mask, shape)
    if _checks._broadcast(tuple(np.shape(mask)), shape) != shape:
        raise ValueError(f"mask: shape {tuple(np.shape(mask))} does not broadcast to the "
                         f"capsules' {shape}")
    dtype = _checks.float_dtype(caps.a, caps.b, caps.radius)
    a = jnp.broadcast_to(jnp.asarray(caps.a, dtype), (*shape, 3))
    b = jnp.broadcast_to(jnp.asarray(caps.b, dtype), (*shape, 3))
    r = jnp.broadcast_to(jnp.asarray(caps.radius, dtype), shape)
    mask = jnp.broadcast_to(jnp.asarray(mask), shape)
    if capacity is not None:
        extra = capacity - shape[-1]
        if extra < 0:
            raise ValueError(f"capacity: {capacity} is below the {shape[-1]} obstacles given")
        pad = [(0, 0)] * (len(shape) - 1) + [(0, extra)]
        a, b = jnp.pad(a, [*pad, (0, 0)]), jnp.pad(b, [*pad, (0, 0)])
        r, mask = jnp.pad(r, pad), jnp.pad(mask, pad)
    return Obstacles(Capsule(a, b, r), mask, all_spheres(Capsule(a, b, r)))


def _check_mask(mask, shape, name: str = "mask"):
    """A bool mask whose shape broadcasts to `shape` (..., O) with the same last axis O."""
    mask = _checks.as_array(name, mask)
    if isinstance(mask, bool) or np.ndim(mask) == 0 or mask.dtype != np.bool_:
        raise TypeError(f"{name}: expected a bool array (..., {shape[-1]}), got "
                        f"{getattr(mask, 'dtype', type(mask).__name__)} of shape "
                        f"{tuple(np.shape(mask))}")
    if np.shape(mask)[-1] != shape[-1] or _checks._broadcast(tuple(np.shape(mask)),
                                                              tuple(shape)) is None:
        raise ValueError(f"{name}: expected shape (..., {shape[-1]}) broadcasting with the "
                         f"capsules' {tuple(shape)}, got {tuple(np.shape(mask))}")
    return mask


def check_obstacles(obs, name: str = "obstacles") -> None:
    """The Python-boundary checks of an Obstacles: capsule fields, the mask, and `spheres`
    True only for spheres (a == b; checked when concrete)."""
    if not isinstance(obs, Obstacles):
        raise TypeError(f"{name}: expected jaxdmp.Obstacles (see jaxdmp.obstacles), got "
                        f"{type(obs).__name__}")
    as_capsule(obs.capsules, f"{name}.capsules")
    c = obs.capsules
    shape = capsule_batch_shape(c)
    if not shape:
        raise ValueError(f"{name}.capsules: need an obstacle axis, shape (..., O)")
    _check_mask(obs.mask, shape, f"{name}.mask")
    if obs.spheres and _checks.is_concrete(c.a) and _checks.is_concrete(c.b) \
            and not all_spheres(c):
        raise ValueError(f"{name}: spheres=True but some capsules have a != b")
    for kind in solids.KINDS:
        prims, m = getattr(obs, kind.plural), getattr(obs, kind.mask_field)
        if (prims is None) != (m is None):
            raise ValueError(f"{name}: {kind.plural} and {kind.mask_field} go together (see "
                             "jaxdmp.obstacles)")
        if prims is None:
            continue
        kind.check(prims, f"{name}.{kind.plural}")
        kshape = tuple(np.shape(prims.center)[:-1])
        if not kshape:
            raise ValueError(f"{name}.{kind.plural}: need a {kind.name} axis, shape (..., K)")
        _check_mask(m, kshape, f"{name}.{kind.mask_field}")
        if _checks._broadcast(kshape[:-1], tuple(shape[:-1])) is None:
            raise ValueError(f"{name}.{kind.plural}: batch shape {kshape[:-1]} does not "
                             f"broadcast with the capsules' {tuple(shape[:-1])}")


def nonempty_obstacles(obs: Obstacles) -> Obstacles:
    """`obs`, or for an empty set (capacity 0) one masked-out stand-in: the kernels select
    over the obstacle axis, and "every obstacle masked out" is the no-contact case they
    handle (an empty axis would have no entry to select)."""
    if np.shape(obs.mask)[-1] > 0:
        return obs
    c = obs.capsules
    lead = tuple(np.shape(obs.mask)[:-1])
    dtype = _checks.float_dtype(c.a, c.b, c.radius)
    zero = np.zeros((*lead, 1), dtype)
    point = np.zeros((*lead, 1, 3), dtype)
    return dataclasses.replace(obs, capsules=Capsule(point, point, zero),
                               mask=np.zeros((*lead, 1), bool), spheres=True)
