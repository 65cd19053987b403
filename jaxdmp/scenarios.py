"""Seeded, batched scenario generators with a train / held-out split.

Every generator draws a batch of `Scenario`s (see `jaxdmp.rollout`) with jax.random, padded
to a fixed obstacle capacity with masks, so a batch has one shape whatever its content and
one compiled rollout (or tuning step) serves every draw. The kernels `sample_point` and
`sample_arm` take a PRNG key and are traceable (usable inside `jit`, e.g. to draw a fresh
mini-batch in every tuning step); `point_scenarios` and `arm_scenarios` are the seeded
fronts.

Splits. `split_key(seed, split, family)` derives the key from (seed, split, family) by
`fold_in`: the "train" and "test" streams are different hash chains of the same seed, so a
tuner that only ever derives its keys from `split_key(..., "train")` never draws a held-out
scene (no seed arithmetic such as seed + 1 can make them meet).

Families (`FAMILIES`; `family="mixed"` draws one per scene and reports it in
`ScenarioInfo.family`, for per-family gains):

- "static": spheres and capsule bars on and near the straight start-goal line.
- "crossing": the same field, every obstacle translating perpendicular to the line at
  `speed`, timed to pass through the line when the nominal DMP (default Hoffmann gains, time
  scale `tau`) reaches that point (`Scenario.obstacle_velocity`).
- "moving_goal": the static field, the goal translating at `goal_speed` in a random
  direction (`Scenario.goal_velocity`).

Obstacle field (`ObstacleSpec`): per scene a random number of obstacles in `n_obstacles`
(inclusive); each sits at a fraction `along` of the line, displaced perpendicular to it by
`offset` x its radius (offset < 1: the line pierces it), or, with probability `on_line`, by at
most `line_jitter` (0: exactly on the line, the steering term's unstable equilibrium: there
only rounding errors, which the instability amplifies, or other obstacles break the symmetry).
With probability `capsule` the obstacle is a bar (half length in `half_length`) perpendicular
to the line. Obstacles closer than `keep_clear` to the start or the goal (for an arm: to any
link at the start or the goal configuration) are masked out, so no scene starts or ends in
contact.

Arms (`sample_arm`): the Gen3 (or any Arm) from `q_nominal` + uniform noise; the goal is the
end effector of another random configuration near `q_nominal` (reachable by construction);
with probability `link_obstacles` an obstacle is put near a link's mid point at the mid
configuration instead of on the end-effector line (a job for whole-arm avoidance). Dual-arm
scenes (`n_arms=2`): two bases `separation` apart along y, both facing +x; arm 0 reaches
across towards arm 1 (by `reach`, passing above it); with `moving="both"` arm 1 reaches across
the other way (passing below), with `moving="one"` it holds its pose (goal = its start) and is
an obstacle that moves only if pushed by whole-arm avoidance. The links of the other arm are
obstacles through `ControlConfig.other_arms`.

Units: metres, seconds, radians.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks
from jaxdmp.geometry import Capsule, separation_kernel
from jaxdmp.rollout import Scenario
from jaxdmp.world import Obstacles

__all__ = [
    "ARM_OBSTACLES",
    "FAMILIES",
    "GEN3_NOMINAL",
    "ObstacleSpec",
    "ScenarioInfo",
    "arm_scenarios",
    "point_scenarios",
    "sample_arm",
    "sample_point",
    "split_key",
]

FAMILIES = ("static", "crossing", "moving_goal")
"""The scenario families: static obstacles, obstacles crossing the path, a moving goal."""
SPLITS = ("train", "test")
GEN3_NOMINAL = (0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0)  # EE about (0.54, -0.02, 0.37) m
"""(dof,) nominal Gen3 configuration of the arm scenarios, rad."""


@dataclasses.dataclass(frozen=True)
class ObstacleSpec:
    """Distribution of an obstacle field (static: a change recompiles the generator).

    Attributes:
        capacity: padded number of obstacles per scene.
        n_obstacles: (min, max) obstacles per scene, inclusive, max <= capacity.
        radius: (min, max) radius, m.
        along: (min, max) position along the start-goal line, fraction of its length.
        offset: (min, max) distance of the centre (the bar's axis) from the line, in radii.
        on_line: probability that an obstacle sits on the line instead.
        line_jitter: largest distance from the line of an "on the line" obstacle, m.
        capsule: probability that an obstacle is a capsule bar across the line.
        half_length: (min, max) half length of a bar, m.
        speed: (min, max) speed of crossing obstacles, m/s.
        goal_speed: (min, max) speed of a moving goal, m/s.
        keep_clear: obstacles nearer than this to the start or goal are masked out, m.
        tau: DMP time scale the crossings are timed for, s.
    """

    capacity: int = 8
    n_obstacles: tuple[int, int] = (1, 3)
    radius: tuple[float, float] = (0.02, 0.12)
    along: tuple[float, float] = (0.25, 0.75)
    offset: tuple[float, float] = (0.0, 1.2)
    on_line: float = 0.15
    line_jitter: float = 0.0
    capsule: float = 0.25
    half_length: tuple[float, float] = (0.05, 0.2)
    speed: tuple[float, float] = (0.1, 0.4)
    goal_speed: tuple[float, float] = (0.05, 0.25)
    keep_clear: float = 0.03
    tau: float = 1.0

    def __post_init__(self):
        capacity = _checks.as_int("capacity", self.capacity, minimum=1)
        lo, hi = _int_pair("n_obstacles", self.n_obstacles)
        if not (0 <= lo <= hi <= capacity):
            raise ValueError(f"n_obstacles {self.n_obstacles}: need 0 <= min <= max <= "
                             f"capacity ({capacity})")
        for name in ("radius", "along", "offset", "half_length", "speed", "goal_speed"):
            _range(name, getattr(self, name))
        for name in ("on_line", "capsule"):
            _probability(name, getattr(self, name))
        _checks.as_scalar("line_jitter", self.line_jitter, nonnegative=True)
        _checks.as_scalar("keep_clear", self.keep_clear, nonnegative=True)
        _checks.as_scalar("tau", self.tau, positive=True)


class ScenarioInfo(NamedTuple):
    """What a generator drew, per scene.

    Attributes:
        family: (B,) int32 index into FAMILIES.
        length: (B,) (point) or (B, A) (arms) straight start-goal distance, m.
        n_obstacles: (B,) int32 obstacles present (after masking out those at start/goal).
        moving: (B, A) bool, the arms that move (None for a free point).
    """

    family: jax.Array
    length: jax.Array
    n_obstacles: jax.Array
    moving: jax.Array | None = None


def _int_pair(name, v) -> tuple[int, int]:
    if not isinstance(v, tuple | list) or len(v) != 2:
        raise TypeError(f"{name}: expected a (min, max) pair of ints, got {v!r}")
    return (_checks.as_int(f"{name}[0]", v[0]), _checks.as_int(f"{name}[1]", v[1]))


def _range(name, v) -> tuple[float, float]:
    """A (min, max) pair with 0 <= min <= max, finite."""
    if not isinstance(v, tuple | list) or len(v) != 2:
        raise TypeError(f"{name}: expected a (min, max) pair of numbers, got {v!r}")
    a = _checks.as_scalar(f"{name}[0]", v[0])
    b = _checks.as_scalar(f"{name}[1]", v[1])
    if not 0.0 <= a <= b:
        raise ValueError(f"{name}: expected 0 <= min <= max, got {(a, b)}")
    return a, b


def _probability(name, v) -> float:
    v = _checks.as_scalar(name, v)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name}: expected a probability in [0, 1], got {v}")
    return v


def _float_dtype_arg(dtype):
    return _checks.as_float_dtype("dtype", dtype)


# ------------------------------------------------------------------------------ keys


def split_key(seed: int, split: str = "train", family: str = "static") -> jax.Array:
    """The PRNG key of (seed, split, family): distinct hash chains for 'train' and 'test'."""
    seed = _checks.as_int("seed", seed)
    if not isinstance(split, str):
        raise TypeError(f"split: expected one of {SPLITS}, got {type(split).__name__}")
    if split not in SPLITS:
        raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
    fam = _family_code(family)
    key = jax.random.fold_in(jax.random.key(seed), 0x5C1 + SPLITS.index(split))
    return jax.random.fold_in(key, fam)


def _family_code(family: str) -> int:
    if not isinstance(family, str):
        raise TypeError(f"family: expected one of {(*FAMILIES, 'mixed')}, got "
                        f"{type(family).__name__}")
    if family == "mixed":
        return len(FAMILIES)
    if family not in FAMILIES:
        raise ValueError(f"family: expected one of {(*FAMILIES, 'mixed')}, got {family!r}")
    return FAMILIES.index(family)


# ----------------------------------------------------------------- nominal DMP timing


def _nominal_progress(n: int = 2001, t_end: float = 2.0):
    """Progress u(t) in [0, 1] of the default Hoffmann DMP (K = 156.25, D = 25, alpha =
    ln 100, tau = 1, no forcing) along its straight line: the time table that times the
    crossing obstacles. Fine explicit Euler in NumPy (once, at import)."""
    dt = t_end / (n - 1)
    k, d, a = 156.25, 25.0, math.log(100.0)
    u, v, out = 0.0, 0.0, np.zeros(n)
    for i in range(1, n):
        s = math.exp(-a * (i - 1) * dt)
        v += dt * (k * (1.0 - u) - d * v - k * s)
        u += dt * v
        out[i] = u
    return np.maximum.accumulate(out), np.linspace(0.0, t_end, n)


_PROGRESS, _TIMES = _nominal_progress()


# ------------------------------------------------------------------------------ kernels


def _uniform(key, shape, rng, dtype):
    return jax.random.uniform(key, shape, dtype, rng[0], rng[1])


def _unit(v):
    # Callers pass vectors bounded away from 0 (random directions, cross products with the
    # least-aligned axis), so the floor only guards the autodiff of an impossible case.
    n2 = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = n2 > 1e-12
    return jnp.where(ok, v * jax.lax.rsqrt(jnp.where(ok, n2, 1.0)), 0.0)


def _perpendicular_basis(d):
    """Two unit vectors perpendicular to unit d (..., 3) and to each other."""
    ad = jnp.abs(d)
    helper = jax.nn.one_hot(jnp.argmin(ad, axis=-1), 3, dtype=d.dtype)
    e1 = _unit(jnp.cross(d, helper))
    return e1, jnp.cross(d, e1)


def _field(key, p0, p1, spec: ObstacleSpec, dtype):
    """Obstacles on and near the segments p0 -> p1 (B, 3). Returns the capsules (B, O), the
    mask (B, O) before clearance masking, the crossing velocity (B, O, 3) and time (B, O) (for
    the "crossing" family), and the displacement (B, O, 3) that puts each on the line."""
    b, o = p0.shape[0], spec.capacity
    ks = jax.random.split(key, 10)
    seg = p1 - p0
    d = _unit(seg)
    e1, e2 = _perpendicular_basis(d)
    ang = jax.random.uniform(ks[0], (b, o), dtype, 0.0, 2.0 * math.pi)
    axis = jnp.cos(ang)[..., None] * e1[:, None] + jnp.sin(ang)[..., None] * e2[:, None]
    normal = jnp.cross(d[:, None], axis)  # perpendicular to the line and to the bar
    frac = _uniform(ks[1], (b, o), spec.along, dtype)
    r = _uniform(ks[2], (b, o), spec.radius, dtype)
    on_line = jax.random.bernoulli(ks[3], spec.on_line, (b, o))
    off = jnp.where(on_line, spec.line_jitter * jax.random.uniform(ks[4], (b, o), dtype),
                    r * _uniform(ks[5], (b, o), spec.offset, dtype))
    half = jnp.where(jax.random.bernoulli(ks[6], spec.capsule, (b, o)),
                     _uniform(ks[7], (b, o), spec.half_length, dtype), 0.0)
    centre = p0[:, None] + frac[..., None] * seg[:, None] + off[..., None] * normal
    count = jax.random.randint(ks[8], (b, 1), spec.n_obstacles[0], spec.n_obstacles[1] + 1)
    mask = jnp.arange(o)[None, :] < count
    # Crossing: along the normal, either way, at the line when the nominal DMP gets there.
    sign = jnp.where(jax.random.bernoulli(ks[9], 0.5, (b, o)), 1.0, -1.0).astype(dtype)
    speed = _uniform(jax.random.fold_in(key, 11), (b, o), spec.speed, dtype)
    vel = (sign * speed)[..., None] * normal
    t_cross = spec.tau * jnp.interp(frac, jnp.asarray(_PROGRESS, dtype),
                                    jnp.asarray(_TIMES, dtype))
    caps = Capsule(centre - half[..., None] * axis, centre + half[..., None] * axis, r)
    return caps, mask, vel, t_cross, -off[..., None] * normal


def _shift(caps: Capsule, delta) -> Capsule:
    return Capsule(caps.a + delta, caps.b + delta, caps.radius)


def _point_distance(p, caps: Capsule):
    """Signed distance (B, O) from points p (B, 3) to capsules (B, O), the geometry kernel."""
    pt = Capsule(p[:, None], p[:, None], jnp.zeros(p.shape[:1] + (1,), p.dtype))
    return separation_kernel(pt, caps).distance


def _families(key, b, family: str):
    if family == "mixed":
        return jax.random.randint(key, (b,), 0, len(FAMILIES), jnp.int32)
    return jnp.full((b,), FAMILIES.index(family), jnp.int32)


def _motions(key, fam, vel, t_cross, to_line, goal_shape, spec, dtype):
    """Obstacle velocities (B, O, 3), their start shift (B, O, 3), goal velocity. A crossing
    obstacle is on the line at t_cross (its static offset is spent on the timing)."""
    crossing = (fam == FAMILIES.index("crossing"))[:, None, None]
    ov = jnp.where(crossing, vel, 0.0)
    start_shift = jnp.where(crossing, to_line - vel * t_cross[..., None], 0.0)
    k1, k2 = jax.random.split(key)
    gdir = _unit(jax.random.normal(k1, goal_shape, dtype))
    gspeed = _uniform(k2, goal_shape[:-1] + (1,), spec.goal_speed, dtype)
    moving = (fam == FAMILIES.index("moving_goal")).reshape((-1,) + (1,) * (len(goal_shape)
                                                                         - 1))
    return ov, start_shift, jnp.where(moving, gdir * gspeed, 0.0)


def sample_point(key, batch: int, family: str = "static", spec: ObstacleSpec = ObstacleSpec(),
                 length: tuple[float, float] = (0.5, 1.5), box: float = 0.25, dtype=None):
    """Traceable kernel: `batch` free-point scenes drawn from `key`.

    The start is uniform in the cube [-box, box]^3 (m), the direction uniform on the sphere,
    the straight start-goal distance uniform in `length` (m). Returns (Scenario, ScenarioInfo):
    start, goal (B, 3), obstacles (B, capacity).
    """
    dtype = jnp.result_type(float) if dtype is None else dtype
    ks = jax.random.split(key, 5)
    x0 = jax.random.uniform(ks[0], (batch, 3), dtype, -box, box)
    d = _unit(jax.random.normal(ks[1], (batch, 3), dtype))
    dist = _uniform(ks[2], (batch,), length, dtype)
    goal = x0 + dist[:, None] * d
    caps, mask, vel, t_cross, to_line = _field(ks[3], x0, goal, spec, dtype)
    fam = _families(jax.random.fold_in(ks[4], 1), batch, family)
    ov, shift, gv = _motions(jax.random.fold_in(ks[4], 2), fam, vel, t_cross, to_line,
                             goal.shape, spec, dtype)
    caps = _shift(caps, shift)
    clear = ((_point_distance(x0, caps) > spec.keep_clear)
             & (_point_distance(goal, caps) > spec.keep_clear))
    mask = mask & clear
    sc = Scenario(x0, goal, gv, Obstacles(caps, mask), ov, None)
    info = ScenarioInfo(fam, dist, jnp.sum(mask, axis=-1, dtype=jnp.int32), None)
    return sc, info


ARM_OBSTACLES = ObstacleSpec(radius=(0.02, 0.06), along=(0.35, 0.65), half_length=(0.05, 0.12),
                             speed=(0.05, 0.2), goal_speed=(0.02, 0.1), keep_clear=0.02)
"""The obstacle distribution of the arm scenarios (`sample_arm`, `arm_scenarios`)."""


def _translation(y, dtype, x=0.0):
    pose = jnp.eye(4, dtype=dtype)
    return pose.at[1, 3].set(y).at[0, 3].set(x)


def _arm_clearance(caps_arm: Capsule, caps: Capsule):
    """Smallest distance (B, O) from any link of any arm (B, A, L) to each obstacle (B, O)."""
    b = caps_arm.radius.shape[0]
    flat = Capsule(caps_arm.a.reshape(b, -1, 1, 3), caps_arm.b.reshape(b, -1, 1, 3),
                   caps_arm.radius.reshape(b, -1, 1))
    sep = separation_kernel(flat, Capsule(caps.a[:, None], caps.b[:, None], caps.radius[:, None]))
    return jnp.min(sep.distance, axis=1)


def _default_separation(n_arms: int) -> float:
    """Base spacing of a multi-arm scene, m (`sample_arm`)."""
    return 0.8 if n_arms == 4 else 0.6


def sample_arm(key, arm, batch: int, family: str = "static", spec: ObstacleSpec = ARM_OBSTACLES,
               n_arms: int = 1, moving: str = "one", q_nominal=GEN3_NOMINAL,
               q_spread: float = 0.25, goal_spread: float = 0.3,
               sweep: tuple[float, float] = (0.4, 0.9), link_obstacles: float = 0.3,
               separation: float | None = None, reach: tuple[float, float] = (0.3, 0.45),
               dtype=None):
    """Traceable kernel: `batch` arm scenes (A = n_arms arms each) drawn from `key`.

    Args:
        key: PRNG key.
        arm: an Arm (the Gen3 by default in `arm_scenarios`).
        batch: number of scenes B.
        family: one of FAMILIES or "mixed".
        spec: the obstacle field along the (first moving) end effector's straight path.
        n_arms: 1; 2 for a dual-arm scene (bases `separation` m apart along y); 4 for a
            4-arm cell (bases on the corners of a square of side `separation`).
        separation: m; None: 0.6 for two arms, 0.8 for a 4-arm cell (the arms of a 0.6 m
            square reach into the bases in front of them: half of such cells started with
            two arms in contact).
        moving: several arms only: "one" (arm 0 moves, the others hold) or "both" (every
            arm moves; the obstacles lie on arm 0's or arm 1's path).
        q_nominal: (dof,) nominal configuration, rad.
        q_spread: start noise, rad (uniform).
        goal_spread: noise of the goal configuration (single arm), rad.
        sweep: (min, max) turn of the first joint between start and goal configuration
            (either way), rad.
        link_obstacles: probability that an obstacle is put at a link instead of the path.
        reach: (min, max) sideways reach of a dual-arm goal, m.

    Returns:
        (Scenario, ScenarioInfo): start (B, A, dof), goal (B, A, 3), base (B, A, 4, 4) for
        several arms (None for one arm), obstacles (B, capacity).
    """
    if n_arms not in (1, 2, 4):
        raise ValueError(f"n_arms: expected 1, 2 or 4, got {n_arms}")
    if moving not in ("one", "both"):
        raise ValueError(f"moving: expected 'one' or 'both', got {moving!r}")
    dtype = jnp.result_type(float) if dtype is None else dtype
    separation = _default_separation(n_arms) if separation is None else separation
    ks = jax.random.split(key, 12)
    qn = jnp.asarray(q_nominal, dtype)
    lo, hi = jnp.asarray(arm.q_lower, dtype), jnp.asarray(arm.q_upper, dtype)
    q0 = jnp.clip(qn + jax.random.uniform(ks[0], (batch, n_arms, arm.dof), dtype, -q_spread,
                                          q_spread), lo, hi)
    if n_arms == 1:
        base = None
    elif n_arms == 2:
        poses = jnp.stack([_translation(-0.5 * separation, dtype),
                           _translation(0.5 * separation, dtype)])
        base = jnp.broadcast_to(poses, (batch, 2, 4, 4))
    else:  # a 4-arm cell: bases on the corners of a square of side `separation`
        h = 0.5 * separation
        poses = jnp.stack([_translation(y, dtype, x) for x, y in
                           ((-h, -h), (-h, h), (h, -h), (h, h))])
        base = jnp.broadcast_to(poses, (batch, 4, 4, 4))
    kin0 = arm.kinematics(q0, base)
    x0 = kin0.ee_pose[..., :3, 3]  # (B, A, 3)
    if n_arms == 1:
        turn = _uniform(ks[2], (batch, 1), sweep, dtype) * jnp.where(
            jax.random.bernoulli(ks[4], 0.5, (batch, 1)), 1.0, -1.0).astype(dtype)
        q1 = qn + jax.random.uniform(ks[1], (batch, 1, arm.dof), dtype, -goal_spread,
                                     goal_spread)
        q1 = jnp.clip(q1.at[..., 0].add(turn), lo, hi)
        goal = arm.kinematics(q1, base).ee_pose[..., :3, 3]
        move = jnp.ones((batch, 1), bool)
        end_caps = arm.kinematics(q1, base).capsules
        q_mid = 0.5 * (q0 + q1)
    else:
        # Each hand reaches sideways towards the cell's middle (the arms' paths cross).
        side = _uniform(ks[1], (batch, n_arms), reach, dtype)
        dz = jax.random.uniform(ks[2], (batch, n_arms), dtype, 0.05, 0.15)
        toward = np.where(np.arange(n_arms) % 2 == 0, 1.0, -1.0)  # bases at -y, +y, ...
        step = jnp.stack([jnp.zeros_like(side), side * jnp.asarray(toward, dtype),
                          dz * jnp.asarray(toward, dtype)], axis=-1)
        move = jnp.broadcast_to(jnp.asarray([True] + [moving == "both"] * (n_arms - 1)),
                                (batch, n_arms))
        goal = x0 + jnp.where(move[..., None], step, 0.0)
        end_caps = None
        q_mid = q0
    caps, mask, vel, t_cross, to_line = _field(ks[3], x0[:, 0], goal[:, 0], spec, dtype)
    if n_arms >= 2 and moving == "both":  # each obstacle on arm 0's or arm 1's path
        caps1, _, vel1, t1, to1 = _field(ks[4], x0[:, 1], goal[:, 1], spec, dtype)
        pick = jax.random.bernoulli(ks[5], 0.5, mask.shape)
        caps = jax.tree.map(lambda u, w: jnp.where(pick.reshape(pick.shape + (1,) * (u.ndim - 2)),
                                                   w, u), caps, caps1)
        vel, t_cross = jnp.where(pick[..., None], vel1, vel), jnp.where(pick, t1, t_cross)
        to_line = jnp.where(pick[..., None], to1, to_line)

    # Some obstacles near a link (not base or shoulder) of arm 0 at the mid configuration.
    mid = arm.kinematics(q_mid, base).capsules[:, 0]  # (B, L)
    n_links, o = mid.radius.shape[-1], spec.capacity
    link = jax.random.randint(ks[6], (batch, o), min(2, n_links - 1), n_links)
    take = lambda v: jnp.take_along_axis(v, link.reshape(link.shape + (1,) * (v.ndim - 2)),  # noqa: E731
                                         axis=1)
    centre_l = 0.5 * (take(mid.a) + take(mid.b))
    axis_l = _unit(take(mid.b) - take(mid.a) + 1e-9)
    dirn = _unit(jax.random.normal(ks[7], (batch, o, 3), dtype))
    dirn = _unit(dirn - jnp.sum(dirn * axis_l, -1, keepdims=True) * axis_l + 1e-9)
    r_l = caps.radius
    gap = take(mid.radius) + r_l * _uniform(ks[8], (batch, o), spec.offset, dtype)
    c_l = centre_l + gap[..., None] * dirn
    at_link = jax.random.bernoulli(ks[9], link_obstacles, (batch, o))[..., None]
    caps = Capsule(jnp.where(at_link, c_l, caps.a), jnp.where(at_link, c_l, caps.b), caps.radius)
    # A crossing link obstacle approaches the link, at its place near it at t_cross.
    vel = jnp.where(at_link, -jnp.linalg.norm(vel, axis=-1, keepdims=True) * dirn, vel)
    to_line = jnp.where(at_link, 0.0, to_line)

    fam = _families(ks[10], batch, family)
    ov, shift, gv = _motions(ks[11], fam, vel, t_cross, to_line, goal.shape, spec, dtype)
    gv = jnp.where(move[..., None], gv, 0.0)
    caps = _shift(caps, shift)
    clear = _arm_clearance(kin0.capsules, caps) > spec.keep_clear
    if end_caps is not None:
        clear &= _arm_clearance(end_caps, caps) > spec.keep_clear
    for a in range(n_arms):  # the goals themselves clear of obstacles (with a wrist's room)
        clear &= _point_distance(goal[:, a], caps) > spec.keep_clear + 0.05
    mask = mask & clear
    length = jnp.sqrt(jnp.sum((goal - x0) ** 2, axis=-1))
    sc = Scenario(q0, goal, gv, Obstacles(caps, mask), ov, base)
    return sc, ScenarioInfo(fam, length, jnp.sum(mask, axis=-1, dtype=jnp.int32), move)


_sample_point_jit = jax.jit(sample_point, static_argnames=("batch", "family", "spec", "length",
                                                          "box", "dtype"))
_sample_arm_jit = jax.jit(sample_arm, static_argnames=(
    "batch", "family", "spec", "n_arms", "moving", "q_nominal", "q_spread", "goal_spread",
    "sweep", "link_obstacles", "separation", "reach", "dtype"))


def _check_batch(batch) -> int:
    return _checks.as_int("batch", batch, minimum=1)


def _check_spec(spec) -> None:
    if not isinstance(spec, ObstacleSpec):
        raise TypeError(f"spec: expected jaxdmp.scenarios.ObstacleSpec, got {type(spec).__name__}")


def point_scenarios(batch: int, seed: int = 0, split: str = "train", family: str = "static",
                    spec: ObstacleSpec = ObstacleSpec(), length=(0.5, 1.5), box: float = 0.25,
                    dtype=None):
    """`batch` free-point scenes of the given split and family (see the module docstring);
    the same (seed, split, family, sizes) always gives the same scenes.

    Returns (Scenario, ScenarioInfo); start/goal (B, 3) m, obstacles (B, spec.capacity).
    """
    batch = _check_batch(batch)
    _check_spec(spec)
    length = _range("length", length)
    box = _checks.as_scalar("box", box, nonnegative=True)
    dtype = _float_dtype_arg(dtype)
    key = split_key(seed, split, family)
    return _sample_point_jit(key, batch, family, spec, length, box, dtype)


def arm_scenarios(arm, batch: int, seed: int = 0, split: str = "train", family: str = "static",
                  spec: ObstacleSpec = ARM_OBSTACLES, n_arms: int = 1, moving: str = "one",
                  q_nominal=GEN3_NOMINAL, q_spread: float = 0.25, goal_spread: float = 0.3,
                  sweep=(0.4, 0.9), link_obstacles: float = 0.3,
                  separation: float | None = None, reach=(0.3, 0.45), dtype=None):
    """`batch` arm scenes (one arm, or a dual-arm cell with n_arms=2) of the given split and
    family; see `sample_arm` for the arguments. Returns (Scenario, ScenarioInfo)."""
    batch = _check_batch(batch)
    _check_spec(spec)
    if not all(hasattr(arm, k) for k in ("kinematics", "dof", "q_lower", "q_upper")):
        raise TypeError(f"arm: expected a jaxdmp.Arm, got {type(arm).__name__}")
    n_arms = _checks.as_int("n_arms", n_arms, minimum=1, maximum=4)
    if n_arms == 3:
        raise ValueError("n_arms: expected 1, 2 or 4, got 3")
    q_nominal = _checks.as_array("q_nominal", q_nominal)
    _checks.check_shape("q_nominal", q_nominal, (arm.dof,))
    _checks.check_finite("q_nominal", q_nominal)
    q_nominal = tuple(float(v) for v in np.asarray(q_nominal))
    q_spread = _checks.as_scalar("q_spread", q_spread, nonnegative=True)
    goal_spread = _checks.as_scalar("goal_spread", goal_spread, nonnegative=True)
    sweep = _range("sweep", sweep)
    link_obstacles = _probability("link_obstacles", link_obstacles)
    separation = (_default_separation(n_arms) if separation is None
                  else _checks.as_scalar("separation", separation, nonnegative=True))
    reach = _range("reach", reach)
    dtype = _float_dtype_arg(dtype)
    key = split_key(seed, split, family)
    return _sample_arm_jit(key, arm, batch, family, spec, n_arms, moving, q_nominal,
                           q_spread, goal_spread, sweep, link_obstacles, separation, reach,
                           dtype)
