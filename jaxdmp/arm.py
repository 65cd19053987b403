"""Arms: a kinematic model plus one capsule per collision link, and the "Arm interface".

The monitor and the controller see an arm only through this interface (the seed's Arm
interface, so that any user kinematics plugs in):

    arm.dof, arm.n_links, arm.link_names, arm.self_pairs
    arm.q_lower, arm.q_upper, arm.limited, arm.qd_max            # (dof,)
    arm.kinematics(q, base=None) -> ArmKinematics                # poses, capsules, Jacobians

`Arm` implements it from a URDF `Chain` (one FK pass, analytic Jacobians); `FunctionalArm`
from any user function q -> link poses (Jacobians by `jax.jacfwd`). `point_jacobian` turns the
link Jacobians into the Jacobian of any point on a link (a witness point of a distance, say).
Units: metres, radians, seconds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks, robots
from jaxdmp._fusion import materialize
from jaxdmp._vec import split
from jaxdmp.geometry import Capsule, as_capsule, separation
from jaxdmp.kinematics import (
    Chain,
    arrayish,
    as_float,
    call_bound,
    chain_fk,
    check_poses,
    check_vectors,
    concrete_or_array,
    fast_float_dtype,
    geometric_jacobians,
    host_constant,
    linear_combination,
    point_jacobian_columns,
    prepare,
    take_static,
)
from jaxdmp.robots import kinova_gen3

__all__ = [
    "Arm",
    "ArmKinematics",
    "FunctionalArm",
    "adjacent_pairs",
    "capsules",
    "derive_self_pairs",
    "kinova_gen3_arm",
    "point_jacobian",
    "sample_configurations",
]


class ArmKinematics(NamedTuple):
    """Everything the monitor and controller need from an arm at configurations q (...).

    Attributes:
        link_poses: (..., L, 4, 4) world pose of each collision link's frame.
        link_jacobians: (..., L, 6, dof) geometric Jacobian of each link frame's origin, world
            frame, linear rows first.
        capsules: Capsule with batch shape (..., L), world coordinates.
        ee_pose: (..., 4, 4) world pose of the end effector (tool point).
        ee_jacobian: (..., 6, dof) geometric Jacobian of the end-effector point.
    """

    link_poses: jax.Array
    link_jacobians: jax.Array
    capsules: Capsule
    ee_pose: jax.Array
    ee_jacobian: jax.Array


def _static(default=dataclasses.MISSING):
    return dataclasses.field(default=default, metadata=dict(static=True))


def _shifted_jacobian(jv, jw, r):
    """Linear Jacobian of the point at offset r (..., 3) from a frame's origin, from the
    frame's linear and angular Jacobians jv, jw (..., 3, dof): Jv + Jw x r column by column,
    written row by row (jnp.cross on swapped axes cost 3x in the backward pass)."""
    return jnp.stack([jv[..., i, :] + jw[..., (i + 1) % 3, :] * r[..., (i + 2) % 3, None]
                      - jw[..., (i + 2) % 3, :] * r[..., (i + 1) % 3, None] for i in range(3)],
                     axis=-2)


def _cast_capsule(c: Capsule, dtype) -> Capsule:
    return jax.tree.map(lambda v: v.astype(dtype), c)


def _apply(poses, points):
    """poses (..., 4, 4) applied to points (..., 3), as broadcast multiply-adds (XLA would
    make a small dot kernel of an einsum)."""
    return sum(poses[..., :3, j] * points[..., j, None] for j in range(3)) + poses[..., :3, 3]


def _world_capsules(local: Capsule, poses) -> Capsule:
    """Local capsules (L,) moved by link poses (..., L, 4, 4): Capsule (..., L)."""
    local = _cast_capsule(local, poses.dtype)
    radius = jnp.broadcast_to(local.radius, poses.shape[:-2])
    return Capsule(_apply(poses, local.a), _apply(poses, local.b), radius)


def _compose(a, b):
    """a @ b for (..., 4, 4) poses, column by column as multiply-adds: no dot kernel, and no
    broadcast of a's columns (whose transpose in reverse mode would be a reduce)."""
    return jnp.stack([sum(a[..., :, m] * b[..., m, j, None] for m in range(4))
                      for j in range(4)], axis=-1)


# --------------------------------------------------------------------------------- Arm


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Arm:
    """A chain with a capsule on each collision link, placed at a base pose.

    Data:
        chain: the kinematic chain (frames root first).
        local_capsules: Capsule (L,), endpoints in each link's own frame, metres.
        base: (4, 4) world pose of the chain's root frame.
        tool: (4, 4) end-effector frame -> tool point transform (identity: no tool).
    Static:
        link_frames: (L,) chain frame index of each collision link.
        link_names: (L,) their names.
        self_pairs: (i, j) link index pairs, i < j, checked for self-collision.
        ee_frame: chain frame index of the end effector.
    """

    chain: Chain
    local_capsules: Capsule
    base: jax.Array
    tool: jax.Array
    link_frames: tuple[int, ...] = _static()
    link_names: tuple[str, ...] = _static()
    self_pairs: tuple[tuple[int, int], ...] = _static()
    ee_frame: int = _static()

    @classmethod
    def create(cls, chain: Chain, link_names: Sequence[str], local_capsules: Capsule,
               base=None, tool=None, ee_frame=None, self_pairs=None) -> Arm:
        """Builds an Arm.

        Args:
            chain: kinematic chain.
            link_names: names of the chain frames that carry a capsule, in capsule order.
            local_capsules: Capsule (L,) in the link frames.
            base: (4, 4) world pose of the root (default identity).
            tool: end-effector tool offset: None, a distance along the end-effector z axis
                (m), a (3,) offset in the end-effector frame, or a (4, 4) transform.
            ee_frame: end-effector frame name or index (default: the chain's last frame).
            self_pairs: (i, j) link pairs checked for self-collision (default: every pair that
                is not adjacent, see `adjacent_pairs`; `derive_self_pairs` also drops pairs
                that always overlap).
        """
        link_names = tuple(link_names)
        frames = tuple(chain.frame_index(n) for n in link_names)
        local = as_capsule(local_capsules, "local_capsules")
        if local.batch_shape != (len(frames),):
            raise ValueError(f"local_capsules: expected batch shape ({len(frames)},), got "
                             f"{local.batch_shape}")
        ee = chain.n_frames - 1 if ee_frame is None else chain.frame_index(ee_frame)
        arm = cls(chain=chain, local_capsules=local, base=_as_base(base), tool=_as_tool(tool),
                  link_frames=frames, link_names=link_names, self_pairs=(), ee_frame=ee)
        pairs = _all_pairs(arm) if self_pairs is None else self_pairs
        return dataclasses.replace(arm, self_pairs=_check_pairs(pairs, len(frames)))

    @property
    def dof(self) -> int:
        return self.chain.dof

    @property
    def n_links(self) -> int:
        return len(self.link_frames)

    @property
    def q_lower(self) -> jax.Array:
        return self.chain.lower

    @property
    def q_upper(self) -> jax.Array:
        return self.chain.upper

    @property
    def limited(self) -> jax.Array:
        return self.chain.limited

    @property
    def qd_max(self) -> jax.Array:
        return self.chain.velocity

    def link_parents(self) -> tuple[int, ...]:
        """For each link, the index of the nearest collision link above it (-1: none)."""
        out = []
        for f in self.link_frames:
            p = self.chain.parents[f]
            while p >= 0 and p not in self.link_frames:
                p = self.chain.parents[p]
            out.append(self.link_frames.index(p) if p >= 0 else -1)
        return tuple(out)

    def link_poses(self, q, base=None) -> jax.Array:
        """(..., L, 4, 4) world poses of the collision links."""
        q, base = _prepare_arm(self, q, base)
        return call_bound(_arm_link_poses, _arm_link_poses_jit, self, q, base)

    def kinematics(self, q, base=None) -> ArmKinematics:
        """Poses, world capsules and analytic Jacobians at q (..., dof) in one FK pass.

        `base` (..., 4, 4) replaces the arm's own base pose when given (several bases at
        once, e.g. a dual-arm scene batched over arms).
        """
        q, base = _prepare_arm(self, q, base)
        return call_bound(_arm_kinematics, _arm_kinematics_jit, self, q, base)


def _as_base(base):
    # Model constants stay NumPy (`kinematics.host_constant`): building an arm starts no JAX
    # backend.
    if base is None:
        return host_constant(np.eye(4))
    base = _checks.as_array("base", base)
    base = (host_constant(np.asarray(base, _checks.float_dtype(base)))
            if isinstance(base, np.ndarray) else _checks.as_float_array("base", base))
    if base.shape != (4, 4):
        raise ValueError(f"base: expected shape (4, 4), got {tuple(base.shape)}")
    _checks.check_finite("base", base)
    return base


def _as_tool(tool):
    if tool is None:
        return host_constant(np.eye(4))
    t = np.asarray(tool, dtype=np.float64)
    if t.shape == ():
        t = np.array([0.0, 0.0, float(t)])
    if t.shape == (3,):
        pose = np.eye(4)
        pose[:3, 3] = t
        t = pose
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise ValueError(f"tool: expected a distance, a (3,) offset or a finite (4, 4) pose, "
                         f"got shape {t.shape}")
    return host_constant(t)


def _check_pairs(pairs, n_links: int) -> tuple[tuple[int, int], ...]:
    out = []
    for p in pairs:
        i, j = (int(v) for v in p)
        if not (0 <= i < n_links and 0 <= j < n_links) or i == j:
            raise ValueError(f"self pair {p} is not a pair of distinct links in [0, {n_links})")
        out.append((min(i, j), max(i, j)))
    return tuple(sorted(set(out)))


def adjacent_pairs(arm) -> tuple[tuple[int, int], ...]:
    """Link pairs joined by a joint (a link and the nearest collision link above it)."""
    if hasattr(arm, "link_parents"):
        parents = arm.link_parents()
    else:  # a FunctionalArm's links form a chain in their given order
        parents = tuple(range(-1, arm.n_links - 1))
    return tuple(sorted((p, i) for i, p in enumerate(parents) if p >= 0))


def _all_pairs(arm) -> tuple[tuple[int, int], ...]:
    adjacent = set(adjacent_pairs(arm))
    n = arm.n_links
    return tuple((i, j) for i in range(n) for j in range(i + 1, n) if (i, j) not in adjacent)


def _prepare_arm(arm, q, base):
    """Validated (q, base); base stays None when not given (the kernels then use arm.base)."""
    if isinstance(arm, Arm):
        q, base, _ = prepare(arm.chain, q, base)
        return q, base
    q, base = arrayish(q, "q"), None if base is None else arrayish(base, "base")
    dtype = fast_float_dtype(q) if base is None else fast_float_dtype(q, base)
    q = as_float("q", q, dtype)
    check_vectors("q", q, arm.dof)
    if base is not None:
        base = as_float("base", base, dtype)
        check_poses("base", base)
        _checks.broadcast_batch("q and base", q.shape[:-1], base.shape[:-2])
    return q, base


def _base(arm, base, dtype):
    return (arm.base if base is None else base).astype(dtype)


def _arm_link_poses(arm: Arm, q, base):
    poses = chain_fk(arm.chain, q, _base(arm, base, q.dtype))
    return take_static(poses, arm.link_frames, axis=-3)


def _arm_kinematics(arm: Arm, q, base) -> ArmKinematics:
    dtype = q.dtype
    poses = chain_fk(arm.chain, q, _base(arm, base, dtype))  # (..., F, 4, 4)
    link_poses = take_static(poses, arm.link_frames, axis=-3)
    link_jac = geometric_jacobians(arm.chain, poses, arm.link_frames, link_poses[..., :3, 3])
    ee_pose = _compose(poses[..., arm.ee_frame, :, :], arm.tool.astype(dtype))
    ee_jac = geometric_jacobians(arm.chain, poses, (arm.ee_frame,),
                                 ee_pose[..., None, :3, 3])[..., 0, :, :]
    caps = _world_capsules(arm.local_capsules, link_poses)
    return ArmKinematics(link_poses, link_jac, caps, ee_pose, ee_jac)


class ControlKinematics(NamedTuple):
    """What the controller needs from an arm at configurations q (...), as component arrays
    (3-tuples of (...)-shaped arrays, x, y, z): the controller's step differentiates through
    them, and slices of stacked (..., 3) or (..., 4, 4) arrays would each become a pad of the
    whole array in the backward pass (slow on XLA:CPU; see `kinematics._pose_components`).
    Jacobians come as columns, {joint index j: 3-tuple of arrays} (the rows of column j),
    so that the controller's products with them are element-wise (as batched matrix
    products they ran as small-dot kernels, XLA:CPU's slowest in the step).

    Attributes:
        x: end-effector (tool) point, 3-tuple of (...), m.
        ee_columns: its linear Jacobian as columns of (...) arrays (see above).
        a, b: link capsule endpoints, 3-tuples of (..., L), m.
        radius: (..., L) link capsule radii, m.
        point_columns: points on the links (3-tuple of (..., L), m) -> their linear
            Jacobians as columns of (..., L) arrays. Columns that are zero for every point
            (joints below all of them) may be left out. `point_columns(points, links)`:
            K points (3-tuple of (..., K)), point k on link links[k] (a static tuple).
    """

    x: tuple
    ee_columns: dict
    a: tuple
    b: tuple
    radius: jax.Array
    point_columns: Callable

    @property
    def capsules(self) -> Capsule:
        """The link capsules (..., L) as a Capsule."""
        return Capsule(jnp.stack(self.a, axis=-1), jnp.stack(self.b, axis=-1), self.radius)


def _columns(jac) -> dict:
    """(..., 3, dof) -> {j: 3-tuple of (...)}: a Jacobian's columns as components."""
    return {j: tuple(jac[..., i, j] for i in range(3)) for j in range(jac.shape[-1])}


def controller_fk(arm: Arm, q, base, unroll: bool = False):
    """An Arm's FK as `_pose_components` lists [f][row][col] of (...) arrays (`unroll`:
    see `kinematics.chain_fk`)."""
    q, base = _prepare_arm(arm, q, base)
    return chain_fk(arm.chain, q, _base(arm, base, q.dtype), components=True, unroll=unroll)


def controller_kinematics(arm, q, base, comps=None) -> ControlKinematics:
    """`ControlKinematics` of any arm at q (..., dof), base None or (..., 4, 4).

    For an `Arm`: the FK on components (`chain_fk(..., components=True)`; or `comps`, its result
    computed by the caller), the capsules and the end-effector point built from them, point
    Jacobians straight from the joint axes (z_j x (p - o_j); no link Jacobians). Other arms:
    their `kinematics`, split, and shifted link Jacobians."""
    if not isinstance(arm, Arm):
        kin = arm.kinematics(q, base)
        jv, jw = kin.link_jacobians[..., :3, :], kin.link_jacobians[..., 3:, :]
        origin = kin.link_poses[..., :3, 3]
        def columns(points, links=None):
            pick = (lambda v: v) if links is None else (  # noqa: E731
                lambda v: take_static(v, links, -3 if v.ndim > origin.ndim else -2))
            return _columns(_shifted_jacobian(pick(jv), pick(jw),
                                              jnp.stack(points, -1) - pick(origin)))

        return ControlKinematics(
            split(kin.ee_pose[..., :3, 3]), _columns(kin.ee_jacobian[..., :3, :]),
            split(kin.capsules.a), split(kin.capsules.b), kin.capsules.radius, columns)
    if comps is None:
        comps = controller_fk(arm, q, base)
    dtype = comps[0][0][0].dtype
    tool = concrete_or_array(arm.tool, dtype)
    ee = comps[arm.ee_frame]
    x = tuple(linear_combination(ee[i], tool[:, 3]) for i in range(3))  # (T_ee tool)[:3, 3]
    ee_cols = point_jacobian_columns(arm.chain, comps, (arm.ee_frame,),
                                     tuple(v[..., None] for v in x))
    ee_cols = {j: tuple(v[..., 0] for v in col) for j, col in ee_cols.items()}
    local = _cast_capsule(arm.local_capsules, dtype)
    la, lb = (concrete_or_array(v, dtype) for v in (local.a, local.b))
    ends = [tuple(jnp.stack([linear_combination(comps[f][i], (*e[k], 1))  # T_f applied to e[k]
                             for k, f in enumerate(arm.link_frames)], axis=-1)
                  for i in range(3)) for e in (la, lb)]
    # The endpoints computed once, as arrays: without the barrier XLA:CPU fused the FK into
    # every consumer of the backward pass (the 64 x 300 arm gradient's first call 270 s,
    # 141 s with it: `benchmarks.compile_times`; found with `benchmarks.profile --compile`).
    ends = [tuple(materialize(v) for v in e) for e in ends]
    radius = jnp.broadcast_to(local.radius, ends[0][0].shape)
    return ControlKinematics(
        x, ee_cols, ends[0], ends[1], radius,
        lambda points, links=None: point_jacobian_columns(
            arm.chain, comps, arm.link_frames if links is None
            else tuple(arm.link_frames[i] for i in links), points))


_arm_kinematics_jit = jax.jit(_arm_kinematics)
_arm_link_poses_jit = jax.jit(_arm_link_poses)


# ----------------------------------------------------------------------- FunctionalArm


def _vee_jacobian(poses, dposes):
    """Geometric Jacobian (..., 6, dof) from poses (..., 4, 4) and dposes (..., 4, 4, dof).

    Angular column j is vee(dR/dq_j R^T) (the antisymmetric part, exact for rotations)."""
    rot = poses[..., :3, :3]
    jv = dposes[..., :3, 3, :]
    omega = jnp.einsum("...ikj,...lk->...ilj", dposes[..., :3, :3, :], rot)  # dR R^T per j
    jw = 0.5 * jnp.stack([omega[..., 2, 1, :] - omega[..., 1, 2, :],
                          omega[..., 0, 2, :] - omega[..., 2, 0, :],
                          omega[..., 1, 0, :] - omega[..., 0, 1, :]], axis=-2)
    return jnp.concatenate([jv, jw], axis=-2)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FunctionalArm:
    """An arm defined by user kinematics: the seed's "Arm interface".

    Data:
        local_capsules: Capsule (L,), endpoints in each link's frame, metres.
        base: (4, 4) world pose of the arm's base frame.
        q_lower, q_upper: (dof,) position limits (+-inf where unlimited).
        limited: (dof,) bool.
        qd_max: (dof,) velocity limits.
    Static:
        link_poses_fn: q (dof,) -> (L, 4, 4) link poses in the base frame; any JAX-traceable
            function (it is vmapped over batches and differentiated with `jax.jacfwd`).
        ee_pose_fn: q (dof,) -> (4, 4) end-effector pose in the base frame; None: the last
            link's pose.
        link_names: (L,) names.
        self_pairs: (i, j) link pairs checked for self-collision.
    """

    local_capsules: Capsule
    base: jax.Array
    q_lower: jax.Array
    q_upper: jax.Array
    limited: jax.Array
    qd_max: jax.Array
    link_poses_fn: Callable = _static()
    ee_pose_fn: Callable | None = _static()
    link_names: tuple[str, ...] = _static()
    self_pairs: tuple[tuple[int, int], ...] = _static()

    @classmethod
    def create(cls, link_poses_fn: Callable, local_capsules: Capsule, q_lower, q_upper,
               qd_max=None, ee_pose_fn: Callable | None = None, base=None,
               link_names: Sequence[str] | None = None, self_pairs=None) -> FunctionalArm:
        """Builds a FunctionalArm; limits are (dof,) arrays (+-inf or NaN: unlimited).

        `self_pairs` defaults to every pair of links that are not consecutive in the given
        order (links are assumed to form a chain in that order)."""
        local = as_capsule(local_capsules, "local_capsules")
        if len(local.batch_shape) != 1:
            raise ValueError("local_capsules: expected batch shape (L,)")
        n = local.batch_shape[0]
        lo = np.asarray(q_lower, np.float64)
        hi = np.asarray(q_upper, np.float64)
        if lo.ndim != 1 or lo.shape != hi.shape:
            raise ValueError("q_lower and q_upper must be (dof,) arrays of the same shape")
        limited = np.isfinite(lo) & np.isfinite(hi)
        vel = np.full(lo.shape, np.inf) if qd_max is None else np.asarray(qd_max, np.float64)
        if vel.shape != lo.shape:
            raise ValueError("qd_max must have shape (dof,)")
        names = tuple(f"link_{i}" for i in range(n)) if link_names is None else tuple(link_names)
        if len(names) != n:
            raise ValueError(f"expected {n} link names, got {len(names)}")
        arm = cls(local_capsules=local, base=_as_base(base),
                  q_lower=jnp.asarray(np.where(limited, lo, -np.inf)),
                  q_upper=jnp.asarray(np.where(limited, hi, np.inf)),
                  limited=jnp.asarray(limited), qd_max=jnp.asarray(vel),
                  link_poses_fn=link_poses_fn, ee_pose_fn=ee_pose_fn, link_names=names,
                  self_pairs=())
        pairs = _all_pairs(arm) if self_pairs is None else self_pairs
        return dataclasses.replace(arm, self_pairs=_check_pairs(pairs, n))

    @property
    def dof(self) -> int:
        return int(self.q_lower.shape[-1])

    @property
    def n_links(self) -> int:
        return len(self.link_names)

    def link_poses(self, q, base=None) -> jax.Array:
        """(..., L, 4, 4) world poses of the links."""
        q, base = _prepare_arm(self, q, base)
        return call_bound(_functional_link_poses, _functional_link_poses_jit, self, q, base)

    def kinematics(self, q, base=None) -> ArmKinematics:
        """Poses, world capsules and Jacobians (by forward-mode autodiff) at q (..., dof)."""
        q, base = _prepare_arm(self, q, base)
        return call_bound(_functional_kinematics, _functional_kinematics_jit, self, q,
                          base)


def _ee_fn(arm: FunctionalArm):
    if arm.ee_pose_fn is not None:
        return arm.ee_pose_fn
    return lambda q: arm.link_poses_fn(q)[-1]


def _flat(q, base):
    batch = jnp.broadcast_shapes(q.shape[:-1], base.shape[:-2])
    size = int(np.prod(batch))
    qf = jnp.broadcast_to(q, (*batch, q.shape[-1])).reshape(size, q.shape[-1])
    bf = jnp.broadcast_to(base, (*batch, 4, 4)).reshape(size, 4, 4)
    return batch, qf, bf


def _functional_link_poses(arm: FunctionalArm, q, base):
    batch, qf, bf = _flat(q, _base(arm, base, q.dtype))
    poses = jax.vmap(lambda qq, b: _compose(b, arm.link_poses_fn(qq).astype(q.dtype)))(qf, bf)
    return poses.reshape(*batch, *poses.shape[1:])


def _functional_kinematics(arm: FunctionalArm, q, base) -> ArmKinematics:
    dtype = q.dtype
    batch, qf, bf = _flat(q, _base(arm, base, dtype))

    def one(qq, b):
        links = lambda x: _compose(b, arm.link_poses_fn(x).astype(dtype))  # noqa: E731
        ee = lambda x: _compose(b, _ee_fn(arm)(x).astype(dtype))  # noqa: E731
        poses, dposes = links(qq), jax.jacfwd(links)(qq)
        ee_pose, dee = ee(qq), jax.jacfwd(ee)(qq)
        return poses, _vee_jacobian(poses, dposes), ee_pose, _vee_jacobian(ee_pose, dee)

    poses, jac, ee_pose, ee_jac = jax.vmap(one)(qf, bf)
    unflat = lambda x: x.reshape(*batch, *x.shape[1:])  # noqa: E731
    poses, jac, ee_pose, ee_jac = map(unflat, (poses, jac, ee_pose, ee_jac))
    caps = _world_capsules(arm.local_capsules, poses)
    return ArmKinematics(poses, jac, caps, ee_pose, ee_jac)


_functional_kinematics_jit = jax.jit(_functional_kinematics)
_functional_link_poses_jit = jax.jit(_functional_link_poses)


# ------------------------------------------------------------------------ functions


def capsules(arm, q, base=None) -> Capsule:
    """World capsules (..., L) of an Arm or FunctionalArm at q (..., dof)."""
    if not isinstance(arm, Arm | FunctionalArm):
        raise TypeError(f"arm: expected an Arm or FunctionalArm, got {type(arm).__name__}")
    q, base = _prepare_arm(arm, q, base)
    return call_bound(_capsules, _capsules_jit, arm, q, base)


def _capsules(arm, q, base):
    poses = (_arm_link_poses(arm, q, base) if isinstance(arm, Arm)
             else _functional_link_poses(arm, q, base))
    return _world_capsules(arm.local_capsules, poses)


_capsules_jit = jax.jit(_capsules)


def point_jacobian(kin: ArmKinematics, link, point) -> jax.Array:
    """Linear Jacobian of world points fixed on links.

    Args:
        kin: ArmKinematics with batch shape (...).
        link: int link index per point, shape (...) (one point per configuration) or (..., K)
            (K points per configuration); broadcasts with kin's batch.
        point: (..., 3) or (..., K, 3) world point on that link, metres.

    Returns:
        (..., 3, dof) or (..., K, 3, dof): Jv - [p - o]x Jw of the link, so that
        J @ qd is the point's world velocity (m/s).
    """
    if not isinstance(kin, ArmKinematics):
        raise TypeError(f"kin: expected ArmKinematics, got {type(kin).__name__}")
    jac = kin.link_jacobians
    dtype = jac.dtype
    link = jnp.asarray(link)
    if not jnp.issubdtype(link.dtype, jnp.integer):
        raise TypeError(f"link: expected an integer array, got dtype {link.dtype}")
    n_links = jac.shape[-3]
    if _checks.is_concrete(link) and link.size and (
            int(jnp.min(link)) < 0 or int(jnp.max(link)) >= n_links):
        raise ValueError(f"link: indices must lie in [0, {n_links})")
    point = _checks.as_float_array("point", point, dtype)
    _checks.check_last_axis("point", point, 3)
    _checks.check_finite("point", point)
    nb = jac.ndim - 3
    if link.ndim > nb + 1:
        raise ValueError(f"link: expected shape (...) or (..., K) with ... = {jac.shape[:-3]}, "
                         f"got {link.shape}")
    return _point_jacobian_jit(jac, kin.link_poses, link, point)


def _point_jacobian(jac, poses, link, point):
    nb = jac.ndim - 3
    if link.ndim == nb + 1:  # K points per configuration: a new axis for K
        jac, poses = jac[..., None, :, :, :], poses[..., None, :, :, :]
    batch = jnp.broadcast_shapes(jac.shape[:-3], link.shape, point.shape[:-1])
    jac = jnp.broadcast_to(jac, (*batch, *jac.shape[-3:]))
    poses = jnp.broadcast_to(poses, (*batch, *poses.shape[-3:]))
    idx = jnp.broadcast_to(link, batch)[..., None, None, None].astype(jnp.int32)
    jl = jnp.take_along_axis(jac, idx, axis=-3)[..., 0, :, :]  # (..., 6, dof)
    origin = jnp.take_along_axis(poses, idx, axis=-3)[..., 0, :3, 3]  # (..., 3)
    r = jnp.broadcast_to(point, (*batch, 3)) - origin
    # v = v_o + w x r: column j gets Jw_j x r.
    return _shifted_jacobian(jl[..., :3, :], jl[..., 3:, :], r)


_point_jacobian_jit = jax.jit(_point_jacobian)


# ---------------------------------------------------------------- self-collision pairs


def sample_configurations(arm, n: int, seed: int = 0, dtype=None) -> jax.Array:
    """(n, dof) configurations uniform within the limits; unlimited joints in [-pi, pi]."""
    lo = np.where(np.asarray(arm.limited), np.asarray(arm.q_lower), -np.pi)
    hi = np.where(np.asarray(arm.limited), np.asarray(arm.q_upper), np.pi)
    u = np.random.default_rng(seed).uniform(size=(n, arm.dof))
    q = lo + (hi - lo) * u
    return jnp.asarray(q, dtype=dtype or jnp.result_type(float))


def derive_self_pairs(arm, n_samples: int = 20000, seed: int = 0,
                      margin: float = 0.0) -> tuple[tuple[int, int], ...]:
    """Non-adjacent link pairs that are not in contact at every sampled configuration.

    Pairs joined by a joint, and pairs whose capsules are closer than `margin` (m; 0: they
    overlap) at all `n_samples` random configurations within the limits, are dropped: they
    touch by construction, and checking them would report a permanent self-collision.
    Returns the sorted pairs that remain.
    """
    candidates = _all_pairs(arm)
    if not candidates:
        return ()
    caps = capsules(arm, sample_configurations(arm, n_samples, seed))  # (n, L)
    i = np.array([p[0] for p in candidates])
    j = np.array([p[1] for p in candidates])
    d = separation(caps[:, i], caps[:, j]).distance  # (n, P)
    always = np.all(np.asarray(d) < margin, axis=0)
    return tuple(p for p, a in zip(candidates, always) if not a)


# --------------------------------------------------------------------------- Kinova Gen3

def kinova_gen3_arm(base=None, camera: bool = True, dof: int = 7, tool=None) -> Arm:
    """The Kinova Gen3 with its default capsule model.

    Every capsule of the default model (`camera=True`) encloses its link's mesh in Kinova's
    description (the 7-DOF meshes, `bracelet_with_vision_link` on the bracelet; to 0.1 mm,
    tests/test_gen3_meshes.py): a clearance the library reports is a clearance of the robot's
    own geometry.

    Args:
        base: (4, 4) world pose of base_link (default identity).
        camera: True (default): the bracelet capsule of the vision module (radius 62.1 mm),
            which also encloses the plain bracelet. False: the slimmer capsule of the bracelet
            without the vision module (radius 38.5 mm); the vision module's mesh sticks out
            of it by up to 42.7 mm, so use it only for an arm without one.
        dof: 7 (8 links, base_link ... bracelet_link) or 6 (7 links).
        tool: tool offset beyond end_effector_link: a distance along its z axis (m; e.g.
            0.120 for a Robotiq 2F-85), a (3,) offset or a (4, 4) transform.
    """
    if not isinstance(camera, bool | np.bool_):
        raise TypeError(f"camera: expected a bool, got {type(camera).__name__}")
    chain = kinova_gen3(dof)
    table = robots.GEN3_CAPSULES[int(dof)]
    if camera:
        table = (*table[:-1], ("bracelet_link", *robots.GEN3_BRACELET_CAMERA))
    names = [row[0] for row in table]
    local = Capsule(host_constant([row[1] for row in table]),
                    host_constant([row[2] for row in table]),
                    host_constant([row[3] for row in table]))
    return Arm.create(chain, names, local, base=base, tool=tool, ee_frame="end_effector_link",
                      self_pairs=robots.GEN3_SELF_PAIRS[dof])
