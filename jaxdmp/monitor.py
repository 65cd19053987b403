"""Collision monitor: many arms, obstacles, self-collision and arm-arm distances in one call.

The seed's Monitor (distanceToObjects, distanceBetweenArmLinks), batched and jitted. A scene is
A arms of one model (each with its own base pose and configuration) and a padded set of
obstacles with a validity mask, so adding, moving or removing obstacles never recompiles.
Everything is a pure function; `Monitor` at the end is a thin stateful front for real-time
loops that only wraps them.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks, solids
from jaxdmp._vec import stack
from jaxdmp.arm import ArmKinematics
from jaxdmp.geometry import (
    NO_CONTACT,
    Capsule,
    Nearest,
    Separation,
    expand_pairs,
    nearest_candidates,
    nearest_kernel,
    pack_capsules,
    separation_components,
    separation_kernel,
    sphere_selection,
    stacked_separation,
    unpack_capsules,
)
from jaxdmp.world import Obstacles, check_obstacles, nonempty_obstacles

__all__ = [
    "Distances",
    "Monitor",
    "MonitorConfig",
    "MonitorResult",
    "monitor",
    "synchronous_dispatch",
]


@dataclasses.dataclass(frozen=True)
class MonitorConfig:
    """What the monitor computes (static: a change recompiles).

    Attributes:
        links: indices of the monitored links; None = every link. `(arm.n_links - 1,)` is the
            seed's end-effector-only query: the same code path on a smaller set.
        self_collision: separations of the arm's self-collision pairs.
        arm_arm: every monitored link against every link of the other arms in the scene.
        all_pairs: also every monitored link against every obstacle, (..., A, Lm, O).
    """

    links: tuple[int, ...] | None = None
    self_collision: bool = True
    arm_arm: bool = True
    all_pairs: bool = False


class MonitorResult(NamedTuple):
    """Everything the monitor measured for a batch of scenes (A arms each).

    Attributes:
        kinematics: ArmKinematics with leading (..., A).
        obstacle: Nearest (..., A, Lm): per monitored link its nearest obstacle (index into
            the capsule axis, O + k for box k, O + B + k for superquadric k), separation
            (point_x on the link, point_y on the obstacle).
        self_collision: Separation (..., A, P) for the arm's self pairs (None if off).
        arm_arm: Nearest (..., A, Lm): per monitored link the nearest link of another arm;
            index = other_arm * L + link (None if off or A == 1).
        all_obstacles: Separation (..., A, Lm, O + B + S) (the capsules, the boxes, the
            superquadrics),
            NO_CONTACT where masked (None if off).
        clearance: (..., A) the smallest signed distance over all of the above, metres.
    """

    kinematics: ArmKinematics
    obstacle: Nearest
    self_collision: Separation | None
    arm_arm: Nearest | None
    all_obstacles: Separation | None
    clearance: jax.Array


def _take_links(caps: Capsule, idx) -> Capsule:
    idx = np.asarray(idx)
    return Capsule(caps.a[..., idx, :], caps.b[..., idx, :], caps.radius[..., idx])


def _monitor(arm, q, obs: Obstacles, base, config: MonitorConfig) -> MonitorResult:
    kin = arm.kinematics(q, base)
    caps = kin.capsules  # (..., A, L)
    n_arms, n_links = caps.radius.shape[-2], caps.radius.shape[-1]
    links = tuple(range(n_links)) if config.links is None else config.links
    mon = _take_links(caps, links)  # (..., A, Lm)
    dtype = caps.radius.dtype
    ocaps = jax.tree.map(lambda v: jnp.asarray(v, dtype), obs.capsules)
    ocaps = jax.tree.map(lambda v: jnp.expand_dims(v, -2 if v.ndim == obs.mask.ndim else -3),
                         ocaps)  # (..., 1, O): shared by the A arms of a scene
    omask = obs.mask[..., None, None, :]  # (..., 1, 1, O) against (..., A, Lm, O)
    if obs.spheres:  # point-segment selection (a point cloud: 1e5 zero-radius spheres)
        index, valid, (cx, cy, cz, cr) = sphere_selection(mon, ocaps, omask)
        centre = jnp.stack([cx, cy, cz], axis=-1)
        win = jnp.concatenate([centre, centre, cr[..., None]], axis=-1)  # packed rows
    else:
        index, valid, win = nearest_candidates(mon, ocaps, omask)
    # The winners' exact separations and the self pairs' in one kernel, on packed [a, b, r]
    # rows: on one arm every kernel launch counts (~0.5 us each, ~10 for a separation).
    self_on = bool(config.self_collision and arm.self_pairs)
    i, j = (np.asarray(v, int) for v in zip(*arm.self_pairs)) if self_on else ((), ())
    rows = pack_capsules(caps)  # (..., A, L, 7)
    lead = jnp.broadcast_shapes(valid.shape[:-1], caps.radius.shape[:-1])
    px_rows = jnp.take(rows, np.concatenate([np.asarray(links, int), i]).astype(int), axis=-2)
    py_rows = jnp.concatenate([win, jnp.broadcast_to(jnp.take(rows, np.asarray(j, int), axis=-2),
                                                     (*lead, len(j), 7))], axis=-2)
    px_rows = jnp.broadcast_to(px_rows, py_rows.shape)
    d, px, py, n = separation_components(*unpack_capsules(px_rows), *unpack_capsules(py_rows))
    cut = len(links)
    head = lambda v: v[..., :cut]  # noqa: E731
    near = Nearest(index, stacked_separation(jax.tree.map(head, (
        jnp.where(valid, head(d), jnp.asarray(NO_CONTACT, d.dtype)), px, py, n))), valid)
    for kind in solids.present(obs):  # each link's nearest solid, where nearer than the rest
        prims, kmask = solids.block(obs, kind, dtype, arm_axis=True)
        ki, kv, (kd, kpx, kpy, kn) = solids.nearest(kind, mon, prims, kmask[..., None, :])
        take = kd < near.separation.distance
        sep = near.separation
        near = Nearest(
            jnp.where(take, ki + solids.offset(obs, kind), near.index).astype(near.index.dtype),
            Separation(jnp.where(take, kd, sep.distance),
                       *(jnp.where(take[..., None], stack(u), w) for u, w in (
                           (kpx, sep.point_x), (kpy, sep.point_y), (kn, sep.normal)))),
            near.valid | kv)
    clear = jnp.min(near.separation.distance, axis=-1)

    selfsep = None
    if self_on:
        selfsep = stacked_separation(jax.tree.map(lambda v: v[..., cut:], (d, px, py, n)))
        clear = jnp.minimum(clear, jnp.min(selfsep.distance, axis=-1))

    armarm = None
    if config.arm_arm and n_arms > 1:
        flat = jax.tree.map(lambda v: v.reshape(*v.shape[:-3], n_arms * n_links, 3)
                            if v.ndim == caps.radius.ndim + 1
                            else v.reshape(*v.shape[:-2], n_arms * n_links), caps)
        lead = caps.radius.shape[:-2]
        flat_mon = jax.tree.map(lambda v: v.reshape(*lead, 1, n_arms * len(links),
                                                    *v.shape[len(lead) + 2:]), mon)
        owner_x = np.repeat(np.arange(n_arms), len(links))
        owner_y = np.repeat(np.arange(n_arms), n_links)
        other = owner_x[:, None] != owner_y[None, :]  # (A*Lm, A*L) static
        flat = jax.tree.map(lambda v: jnp.expand_dims(v, -2 if v.ndim == len(lead) + 1
                                                       else -3), flat)
        nn = nearest_kernel(flat_mon, flat, jnp.asarray(other))
        armarm = jax.tree.map(lambda v: v.reshape(*lead, n_arms, len(links), *v.shape[len(lead)
                                                                                    + 2:]), nn)
        clear = jnp.minimum(clear, jnp.min(armarm.separation.distance, axis=-1))

    allsep = None
    if config.all_pairs:
        xe, ye = expand_pairs(mon, ocaps)
        allsep = separation_kernel(xe, ye)
        far = jnp.asarray(NO_CONTACT, dtype)
        allsep = allsep._replace(distance=jnp.where(omask, allsep.distance, far))
        for kind in solids.present(obs):  # each kind's columns after the capsules'
            prims, kmask = solids.block(obs, kind, dtype, arm_axis=True)  # (..., 1, K)
            ksep = solids.pair_separations(kind, mon, prims)  # (..., A, Lm, K)
            ksep = ksep._replace(distance=jnp.where(jnp.expand_dims(kmask, -2),
                                                    ksep.distance, far))
            lead = jnp.broadcast_shapes(allsep.distance.shape[:-1],
                                        ksep.distance.shape[:-1])
            allsep = Separation(*(jnp.concatenate(
                [jnp.broadcast_to(u, (*lead, *u.shape[len(lead):])),
                 jnp.broadcast_to(w, (*lead, *w.shape[len(lead):]))],
                axis=-1 if u.ndim == len(lead) + 1 else -2) for u, w in zip(allsep, ksep)))
    return MonitorResult(kin, near, selfsep, armarm, allsep, clear)


_monitor_jit = jax.jit(_monitor, static_argnames=("config",))


class Distances(NamedTuple):
    """The real-time subset of a MonitorResult (7 arrays; every returned array costs ~1.5 us
    per call on CPU, the full MonitorResult has 18).

    Attributes:
        obstacle_distance, obstacle_point_link, obstacle_point_obstacle: (..., A, Lm) and
            (..., A, Lm, 3): per monitored link its nearest obstacle's signed distance and the
            witness points on the link and on the obstacle, metres.
        self_distance, self_point_i, self_point_j: (..., A, P) and (..., A, P, 3) for the
            self-collision pairs (empty, P = 0, when self-collision is off).
        clearance: (..., A), metres.
    """

    obstacle_distance: jax.Array
    obstacle_point_link: jax.Array
    obstacle_point_obstacle: jax.Array
    self_distance: jax.Array
    self_point_i: jax.Array
    self_point_j: jax.Array
    clearance: jax.Array


def monitor_distances(arm, q, obs: Obstacles, base, config: MonitorConfig) -> Distances:
    res = _monitor(arm, q, obs, base, dataclasses.replace(config, all_pairs=False))
    o, s = res.obstacle.separation, res.self_collision
    if s is None:
        empty = jnp.zeros((*o.distance.shape[:-1], 0), o.distance.dtype)
        s = Separation(empty, empty[..., None].repeat(3, -1), empty[..., None].repeat(3, -1),
                       empty[..., None].repeat(3, -1))
    return Distances(o.distance, o.point_x, o.point_y, s.distance, s.point_x, s.point_y,
                     res.clearance)


def _check_arm(arm, name: str = "arm"):
    """An Arm-like model: the attributes every entry point reads."""
    if not all(hasattr(arm, k) for k in ("kinematics", "dof", "n_links")):
        raise TypeError(f"{name}: expected a jaxdmp.Arm or FunctionalArm (a model with "
                        f"kinematics(q, base), dof and n_links), got {type(arm).__name__}")
    return arm


def check_arm_inputs(arm, q, base):
    _check_arm(arm)
    q = _checks.as_array("q", q)
    _checks.check_last_axis("q", q, arm.dof)
    if np.ndim(q) < 2:
        raise ValueError(f"q: expected (..., A, {arm.dof}) with an arm axis A, got shape "
                         f"{np.shape(q)}; for one arm pass q[None]")
    _checks.check_finite("q", q)
    if base is not None:
        base = _checks.as_array("base", base)
        if np.shape(base)[-2:] != (4, 4):
            raise ValueError(f"base: expected (..., 4, 4) poses, got shape {np.shape(base)}")
        _checks.check_finite("base", base)
        _checks.broadcast_batch("q and base", np.shape(q)[:-1], np.shape(base)[:-2])
    return q, base


def monitor(arm, q, obstacles: Obstacles, base=None,
            config: MonitorConfig = MonitorConfig()) -> MonitorResult:
    """Monitors a batch of scenes: link-obstacle, self-collision and arm-arm separations.

    Args:
        arm: an Arm (or any model with the same `kinematics(q, base)` interface, such as a
            FunctionalArm wrapping user kinematics).
        q: (..., A, dof) joint positions of the A arms of each scene, radians (metres for
            prismatic joints).
        obstacles: Obstacles (..., O), broadcast against the scene batch (...).
        base: optional (..., A, 4, 4) base poses (default: the arm's own base).
        config: MonitorConfig (static).

    Returns:
        MonitorResult; see its fields for shapes.
    """
    q, base = check_arm_inputs(arm, q, base)
    check_obstacles(obstacles)
    _check_config(config, arm)
    res = _monitor_jit(arm, q, nonempty_obstacles(obstacles), base, config)
    if res.all_obstacles is not None and obstacles.capacity == 0:  # the stand-in's column
        res = res._replace(all_obstacles=jax.tree.map(
            lambda v: v[..., :0] if v.ndim == res.clearance.ndim + 2 else v[..., :0, :],
            res.all_obstacles))
    return res


def _check_config(config, arm):
    if not isinstance(config, MonitorConfig):
        raise TypeError(f"config: expected jaxdmp.MonitorConfig, got {type(config).__name__}")
    if config.links is not None:
        if not all(isinstance(i, int | np.integer) and not isinstance(i, bool)
                   for i in config.links):
            raise TypeError(f"config.links: expected link indices (ints), got {config.links}")
        bad = [i for i in config.links if not 0 <= i < arm.n_links]
        if bad or not config.links:
            raise ValueError(f"config.links: {bad or 'an empty tuple'} out of range for "
                             f"{arm.n_links} links")


def synchronous_dispatch() -> None:
    """Makes JAX run CPU computations inline, in the calling thread, for this process.

    For real-time loops of small calls (one arm, tens of obstacles). By default JAX hands
    every CPU computation above ~1000 flops to a worker thread and the caller then waits for
    it: two thread wake-ups a call, ~40-100 us on a small shared VM, more than the monitoring
    step itself (~35 us inline; `python -m benchmarks.table1` measures both). Batched work
    (thousands of scenes) loses nothing measurable either way.

    This is JAX's own `jax_cpu_enable_async_dispatch` option, which JAX reads once, when its
    CPU backend starts (the first JAX array or computation of the process; it cannot be
    changed afterwards). The rule: call this before creating any JAX array. Building models
    does not count: `kinova_gen3_arm`, `load_urdf`, `Arm.create` and the `Monitor` and
    `Controller` constructors keep their constants in NumPy and start no backend, so

        import jaxdmp
        arm = jaxdmp.kinova_gen3_arm()
        jaxdmp.synchronous_dispatch()   # fine: still before the first JAX array
        dmp, gains = jaxdmp.dmp_params(), jaxdmp.gains()   # these make JAX arrays

    works; after `jaxdmp.gains()`, `jaxdmp.obstacles(...)`, `jnp.asarray` or any computation
    it raises RuntimeError (the backend then already runs with asynchronous dispatch).
    The environment variable JAX_CPU_ENABLE_ASYNC_DISPATCH=false does the same from process
    start.
    """
    if not jax.config.read("jax_cpu_enable_async_dispatch"):
        return
    if _checks.backend_started():
        raise RuntimeError(
            "synchronous_dispatch() must run before the first JAX computation of the process, "
            "and creating a JAX array counts (the CPU backend already started with "
            "asynchronous dispatch; JAX reads the option only then): call it right after "
            "`import jaxdmp` or after building the arm, before jaxdmp.gains / dmp_params / "
            "obstacles; or set JAX_CPU_ENABLE_ASYNC_DISPATCH=false in the environment")
    jax.config.update("jax_cpu_enable_async_dispatch", False)


class Monitor:
    """A stateful front for real-time loops, shaped like the seed's Monitor class.

    Holds the arm configurations and a fixed-capacity obstacle buffer on the host; every query
    calls the one jitted `monitor` with the same shapes, so adding, moving or removing
    obstacles and updating poses never recompiles (the capacity doubles, with one recompile,
    only when it is exceeded).

    The obstacle buffer and the base poses are uploaded to the device only after they
    change, so a loop of `update_pose` + `distances()` moves one (A, dof) array per call. For
    the lowest latency, call `synchronous_dispatch()` at process start (see there).

    Example:
        ```python
        mon = Monitor(jaxdmp.kinova_gen3_arm(), capacity=64)
        h = mon.add_sphere([0.4, 0.0, 0.5], 0.05)
        mon.update_pose(q)
        res = mon.query()          # MonitorResult for the current state
        d = mon.distance_to_objects()   # (A, L) signed distances, metres
        ```
    """

    def __init__(self, arm, capacity: int = 64, n_arms: int = 1, bases=None,
                 config: MonitorConfig = MonitorConfig(), dtype=np.float32,
                 box_capacity: int = 0, superquadric_capacity: int = 0):
        _check_arm(arm)
        capacity = _checks.as_int("capacity", capacity, minimum=0)  # 0: grows on first add
        solid_capacity = {
            solids.BOX: _checks.as_int("box_capacity", box_capacity, minimum=0),
            solids.SUPERQUADRIC: _checks.as_int("superquadric_capacity",
                                                superquadric_capacity, minimum=0)}
        n_arms = _checks.as_int("n_arms", n_arms, minimum=1)
        _check_config(config, arm)
        try:
            self.dtype = np.dtype(dtype)
        except TypeError as err:
            raise TypeError(f"dtype: expected a floating dtype, got {dtype!r}") from err
        if self.dtype.kind != "f":
            raise TypeError(f"dtype: expected a floating dtype, got {self.dtype}")
        self.arm = arm
        self.config = config
        self.n_arms = n_arms
        self._q = np.zeros((n_arms, arm.dof), self.dtype)
        if bases is None:
            base = np.asarray(getattr(arm, "base", np.eye(4)), self.dtype)
            self._base = np.broadcast_to(base, (n_arms, 4, 4)).copy()
        else:
            bases = self._host("bases", bases)
            if bases.shape not in ((n_arms, 4, 4), (4, 4)) and not (
                    n_arms == 1 and bases.shape == (1, 4, 4)):
                raise ValueError(f"bases: expected shape ({n_arms}, 4, 4), got {bases.shape}")
            self._base = np.broadcast_to(bases, (n_arms, 4, 4)).copy()
        self._alloc(capacity)
        self._solids = {}  # kind -> [field arrays (K, ...)..., mask (K,)] on the host
        for kind, cap in solid_capacity.items():
            self._alloc_solids(kind, cap)
        self._device = None  # (Obstacles, base) on the device, None after a change
        self._result = None
        # The front's kernels close over the arm: its arrays become compile-time constants
        # (XLA folds the chain terms) and a call passes 6 arrays instead of 17.
        self._query_fn = jax.jit(functools.partial(_monitor, arm, config=config))
        self._distances_fn = jax.jit(functools.partial(monitor_distances, arm, config=config))

    # ------------------------------------------------------------ obstacles
    def _alloc(self, capacity):
        self._device = None
        self._a = np.zeros((capacity, 3), self.dtype)
        self._b = np.zeros((capacity, 3), self.dtype)
        self._r = np.zeros((capacity,), self.dtype)
        self._mask = np.zeros((capacity,), bool)

    def _grow(self):
        # Doubling keeps the recompiles logarithmic in the number of obstacles ever held.
        self._device = None
        for name in ("_a", "_b", "_r", "_mask"):
            old = getattr(self, name)
            new = np.zeros((max(1, 2 * old.shape[0]), *old.shape[1:]), old.dtype)
            new[: old.shape[0]] = old
            setattr(self, name, new)

    @property
    def capacity(self) -> int:
        return self._r.shape[0]

    def _host(self, name, x, shape=None):
        """x as a finite host array of this monitor's dtype, checked like every entry point."""
        x = _checks.as_array(name, x)
        if shape is not None:
            _checks.check_shape(name, x, shape)
        _checks.check_finite(name, x)
        if not _checks.is_concrete(x):
            raise TypeError(f"{name}: the Monitor stores values on the host; got a traced "
                            "value (call jaxdmp.monitor inside jit instead)")
        return np.asarray(x, self.dtype)

    def _arm_index(self, arm) -> int:
        return _checks.as_int("arm", arm, minimum=0, maximum=self.n_arms - 1)

    def add_capsule(self, a, b, radius) -> int:
        """Adds a capsule obstacle (endpoints a, b (3,), radius, metres); returns its handle
        (a slot index)."""
        return self._add(self._host("a", a, (3,)), self._host("b", b, (3,)),
                         _checks.as_scalar("radius", radius, nonnegative=True))

    def _add(self, a, b, radius) -> int:
        free = np.flatnonzero(~self._mask)
        if free.size == 0:
            self._grow()
            free = np.flatnonzero(~self._mask)
        h = int(free[0])
        self._a[h], self._b[h], self._r[h], self._mask[h] = a, b, radius, True
        self._device = None
        return h

    def add_sphere(self, center, radius) -> int:
        """Adds a sphere obstacle (center (3,), radius, metres); returns its handle."""
        center = self._host("center", center, (3,))
        return self._add(center, center, _checks.as_scalar("radius", radius, nonnegative=True))

    def move(self, handle: int, a, b=None):
        """Moves obstacle `handle` to endpoints (a, b) (a sphere: centre a)."""
        handle = self._check_handle(handle)
        a = self._host("a", a, (3,))
        b = a if b is None else self._host("b", b, (3,))
        self._a[handle], self._b[handle] = a, b
        self._device = None

    def add_obstacles(self, obstacles: Obstacles) -> np.ndarray:
        """Adds every unmasked capsule of an (O,) Obstacles set at once (e.g. a camera
        frame's `point_clouds.voxel_spheres(...).obstacles`); returns their handles (K,)
        int. The buffer grows (doubling, one recompile) only when they do not fit."""
        check_obstacles(obstacles)
        if np.ndim(obstacles.mask) != 1:
            raise ValueError(f"obstacles: expected one set (O,), got mask shape "
                             f"{np.shape(obstacles.mask)}")
        for kind in solids.KINDS:
            m = getattr(obstacles, kind.mask_field)
            if m is not None and np.any(_checks.host_values(m)):
                raise ValueError(f"obstacles: add_obstacles adds the capsules of a set; add "
                                 f"its {kind.plural} with add_{kind.name}")
        keep = _checks.host_values(obstacles.mask)
        if keep is None:
            raise TypeError("obstacles: the Monitor stores values on the host; got traced "
                            "values")
        keep = np.asarray(keep, bool)
        c = obstacles.capsules
        a = self._host("obstacles.capsules.a", c.a)[keep]
        b = self._host("obstacles.capsules.b", c.b)[keep]
        r = self._host("obstacles.capsules.radius", c.radius)[keep]
        if np.any(r < 0):
            raise ValueError("obstacles.capsules.radius: expected values >= 0")
        while np.count_nonzero(~self._mask) < r.shape[0]:
            self._grow()
        h = np.flatnonzero(~self._mask)[: r.shape[0]]
        self._a[h], self._b[h], self._r[h], self._mask[h] = a, b, r, True
        self._device = None
        return h

    def remove(self, handle):
        """Removes obstacle `handle`, or every handle of an array (as `add_obstacles` returns
        them); their slots are reused by later additions."""
        handle = self._check_handle(handle)
        self._mask[handle] = False
        self._device = None

    def _check_handle(self, handle):
        if np.ndim(handle) == 1:
            h = np.asarray(handle)
            if h.dtype.kind not in "iu":
                raise TypeError(f"handle: expected ints, got {h.dtype}")
            bad = h[(h < 0) | (h >= self.capacity)]
            if bad.size or not np.all(self._mask[h]):
                missing = bad if bad.size else h[~self._mask[h]]
                raise KeyError(f"handle: no obstacle with handle {int(missing[0])}")
            return h
        handle = _checks.as_int("handle", handle)
        if not (0 <= handle < self.capacity and self._mask[handle]):
            raise KeyError(f"handle: no obstacle with handle {handle}")
        return handle

    # ------------------------------------------------------------ boxes, superquadrics
    def _alloc_solids(self, kind, capacity):
        self._device = None
        self._solids[kind] = [np.broadcast_to(np.asarray(pad, self.dtype), (capacity, *t)).copy()
                              for pad, (_, t) in zip(kind.pad, kind.tails)] + [
            np.zeros((capacity,), bool)]

    @property
    def box_capacity(self) -> int:
        return self._solids[solids.BOX][-1].shape[0]

    @property
    def superquadric_capacity(self) -> int:
        return self._solids[solids.SUPERQUADRIC][-1].shape[0]

    def _add_solid(self, kind, values) -> int:
        """Stores one solid's checked field values in a free slot of its block (growing the
        block by doubling, one recompile, only when it is full); returns the slot."""
        mask = self._solids[kind][-1]
        free = np.flatnonzero(~mask)
        if free.size == 0:
            old = self._solids[kind]
            self._alloc_solids(kind, max(1, 2 * mask.shape[0]))
            for new, v in zip(self._solids[kind], old):
                new[:v.shape[0]] = v
            free = np.flatnonzero(~self._solids[kind][-1])
        k = int(free[0])
        for arr, v in zip(self._solids[kind], (*values, True)):
            arr[k] = v
        self._device = None
        return k

    def _check_solid_handle(self, kind, handle) -> int:
        handle = _checks.as_int("handle", handle)
        mask = self._solids[kind][-1]
        if not (0 <= handle < mask.shape[0] and mask[handle]):
            raise KeyError(f"handle: no {kind.name} with handle {handle}")
        return handle

    def _move_solid(self, kind, handle, center, rotation):
        k = self._check_solid_handle(kind, handle)
        self._solids[kind][0][k] = self._host("center", center, (3,))
        if rotation is not None:
            self._solids[kind][1][k] = self._rotation(rotation)
        self._device = None

    def _remove_solid(self, kind, handle):
        k = self._check_solid_handle(kind, handle)
        self._solids[kind][-1][k] = False
        self._device = None

    def _rotation(self, rotation):
        if rotation is None:
            return np.eye(3, dtype=self.dtype)
        rot = self._host("rotation", rotation, (3, 3))
        _checks.rotation_matrix("rotation", rot, self.dtype)
        return rot

    def add_box(self, center, half_extents, rotation=None) -> int:
        """Adds an oriented box obstacle (center (3,), half_extents (3,) >= 0, metres;
        rotation (3, 3) world-from-box, default the world axes); returns its box handle (a
        slot of the box block, apart from the capsules' handles). The box block grows
        (doubling, one recompile) only when it is full; the first box adds the block."""
        c = self._host("center", center, (3,))
        h = self._host("half_extents", half_extents, (3,))
        if np.any(h < 0):
            raise ValueError("half_extents: expected values >= 0")
        return self._add_solid(solids.BOX, (c, self._rotation(rotation), h))

    def move_box(self, handle: int, center, rotation=None):
        """Moves box `handle` to `center` (3,) and, if given, `rotation` (3, 3)."""
        self._move_solid(solids.BOX, handle, center, rotation)

    def remove_box(self, handle: int):
        """Removes box `handle`; its slot is reused by a later `add_box`."""
        self._remove_solid(solids.BOX, handle)

    def add_superquadric(self, center, semi_axes, exponents=(1.0, 1.0), rotation=None) -> int:
        """Adds a superquadric obstacle (`jaxdmp.superquadrics`: center (3,), semi_axes (3,)
        > 0, metres; exponents (2,) Barr's (e1, e2) in (0, 2), default (1, 1), the ellipsoid;
        rotation (3, 3) world-from-body, default the world axes); returns its handle in the
        superquadric block (grown like the boxes')."""
        c = self._host("center", center, (3,))
        semi = self._host("semi_axes", semi_axes, (3,))
        if not np.all(semi > 0):
            raise ValueError("semi_axes: expected values > 0")
        e = self._host("exponents", exponents, (2,))
        if not np.all((e > 0) & (e < 2)):
            raise ValueError("exponents: expected values in (0, 2) (convex, smooth "
                             "superquadrics)")
        return self._add_solid(solids.SUPERQUADRIC, (c, self._rotation(rotation), semi, e))

    def move_superquadric(self, handle: int, center, rotation=None):
        """Moves superquadric `handle` to `center` (3,) and, if given, `rotation` (3, 3)."""
        self._move_solid(solids.SUPERQUADRIC, handle, center, rotation)

    def remove_superquadric(self, handle: int):
        """Removes superquadric `handle`; its slot is reused by a later `add_superquadric`."""
        self._remove_solid(solids.SUPERQUADRIC, handle)

    @property
    def obstacles(self) -> Obstacles:
        obs = Obstacles(Capsule(self._a, self._b, self._r), self._mask)
        for kind, arrays in self._solids.items():
            if arrays[-1].shape[0]:
                obs = dataclasses.replace(obs, **{kind.plural: kind.cls(*arrays[:-1]),
                                                  kind.mask_field: arrays[-1]})
        return obs

    # ------------------------------------------------------------ arms
    def update_pose(self, q, arm: int = 0):
        """Sets the joint positions (dof,) of arm `arm` (radians)."""
        arm = self._arm_index(arm)
        self._q[arm] = self._host("q", q, (self.arm.dof,))

    def set_base(self, pose, arm: int = 0):
        """Sets the (4, 4) base pose of arm `arm`."""
        arm = self._arm_index(arm)
        self._base[arm] = self._host("pose", pose, (4, 4))
        self._device = None

    def _device_state(self):
        """(Obstacles, base) as device arrays, uploaded once per change."""
        if self._device is None:
            self._device = jax.device_put((nonempty_obstacles(self.obstacles), self._base))
        return self._device

    # ------------------------------------------------------------ queries
    def query(self) -> MonitorResult:
        """Runs the monitor on the current state (one jitted call)."""
        obs, base = self._device_state()
        self._result = self._query_fn(self._q, obs, base)
        return self._result

    def distances(self) -> Distances:
        """The real-time query (one jitted call, 7 arrays): nearest-obstacle and self-pair
        distances with witness points, and the clearance. See `Distances`."""
        obs, base = self._device_state()
        return self._distances_fn(self._q, obs, base)

    def distance_to_objects(self) -> np.ndarray:
        """(A, Lm) signed distance of each monitored link to its nearest obstacle, metres."""
        return np.asarray(self.distances().obstacle_distance)

    def distance_between_arm_links(self) -> np.ndarray:
        """(A, P) signed distances of the self-collision pairs, metres."""
        if not (self.config.self_collision and self.arm.self_pairs):
            raise ValueError("self-collision is off in this monitor's config")
        return np.asarray(self.distances().self_distance)
