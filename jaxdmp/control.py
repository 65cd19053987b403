"""One control step: DMP + steering field + damped least squares + whole-arm avoidance.

The seed's controller (sections II.B, II.D, III) as pure functions over batches: the end
effector follows a Cartesian DMP whose coupling term is the Hoffmann steering field of the
closest obstacle points; its velocity is mapped to joint velocities by damped least squares.
The links then avoid obstacles by one of (`ControlConfig.avoidance`):
- "safe" (default): the whole-arm safety layer (`jaxdmp.safety`): that joint velocity is the
  nominal of a small QP per arm whose velocity dampers bound how fast each link may close on
  its two nearest obstacles and on its nearest link of another arm, with the velocity limits
  and the position-limit dampers as bounds: no link comes closer than `Gains.d_safe`;
- "push": every link's nearest-obstacle point pushed away through its point Jacobian in the
  null space of the end-effector task (the seed's future work; Maciejewski & Klein 1985);
  joint velocity limits by uniform scaling, revolute position limits by clamping;
- "ee": the seed's end-effector-only avoidance (limits as for "push").
The simulator integrates kinematically, q <- q + qdot dt.

The DMP is integrated by semi-implicit Euler, except the steering term: it is perpendicular to
the velocity, so it is applied first, as the exact rotation it describes (|v| unchanged), and
the spring-damper then acts on the turned velocity. A step never turns v past the direction
pointing away from an obstacle (`field._bound_turn`: the continuous system's angle rises to pi
and stops), so large gamma / small beta cannot flip v every step; with the steering doing no
work, |v| stays within the DMP's own energy bound for any gamma, beta >= 0 and any dt the
DMP's stability check allows.

The same step serves a free Cartesian point (no arm), for fast experiments and tuning.
Shapes: a batch of scenes (...), A arms per scene, L links, O obstacles, dof joints.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks, solids
from jaxdmp._fusion import materialize
from jaxdmp._vec import split, stack, tiny_length
from jaxdmp.arm import Arm, ControlKinematics, controller_fk, controller_kinematics
from jaxdmp.dmp import DMP, DMPState, dmp_acceleration_kernel, forcing_kernel
from jaxdmp.field import BETA_PYDMP, GAMMA_SEED, steering_toward
from jaxdmp.geometry import (
    NO_CONTACT,
    Capsule,
    inverse_length_sq,
    nearest_components,
    project_onto_axis,
    separation_components,
    sphere_selection,
)
from jaxdmp.kinematics import take_static
from jaxdmp.orientation import (
    OrientationState,
    orientation_acceleration_kernel,
    quat_exp,
    quat_from_matrix,
    quat_multiply,
    quat_normalize,
)
from jaxdmp.qp import PENALTY
from jaxdmp.safety import DamperGains, distance_rows, safe_velocity_kernel
from jaxdmp.world import Obstacles

__all__ = [
    "ArmState",
    "ControlConfig",
    "Gains",
    "StepRecord",
    "arm_step",
    "gains",
    "point_step",
]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Gains:
    """Differentiable gains of the controller; each broadcastable to the scene batch (...).

    Attributes:
        gamma: steering gain (seed eq. 5), in the units of tau v' per (m / s).
        beta: steering angular decay, 1/rad, >= 0.
        distance_decay: optional smooth distance weight exp(-k d) of the steering term, 1/m
            (0 = the published term).
        repulsion: the null-space push's speed at zero clearance, m/s (avoidance "push").
        margin: clearance below which the push acts, m (avoidance "push").
        xi: the safety layer's velocity dampers: approach speed allowed at the influence
            distance, m/s (avoidance "safe"; `jaxdmp.safety`).
        d_safe: distance the dampers stop every link at, m (>= 0).
        d_influence: distance within which the dampers act, m (> d_safe).
    """

    gamma: jax.Array
    beta: jax.Array
    distance_decay: jax.Array
    repulsion: jax.Array
    margin: jax.Array
    xi: jax.Array
    d_safe: jax.Array
    d_influence: jax.Array


def gains(gamma=GAMMA_SEED, beta=BETA_PYDMP, distance_decay=0.0, repulsion=1.0, margin=0.15,
          xi=0.5, d_safe=0.02, d_influence=0.15, dtype=None) -> Gains:
    """Gains with the seed's gamma = 35 and the published beta = 20 / pi by default; the
    dampers (`jaxdmp.safety`) stop links 2 cm from obstacles, act within 15 cm, and allow
    0.5 m/s of approach there."""
    values = {k: _checks.as_array(k, v) for k, v in dict(
        gamma=gamma, beta=beta, distance_decay=distance_decay, repulsion=repulsion,
        margin=margin, xi=xi, d_safe=d_safe, d_influence=d_influence).items()}
    dtype = _checks.as_float_dtype("dtype", dtype)
    if dtype is None:
        dtype = _checks.float_dtype(*values.values())
    arrays = {}
    for k, v in values.items():
        arr = _checks.check_finite(k, _checks.as_float_array(k, v, dtype))
        if k in ("margin", "xi"):
            _checks.check_positive(k, arr)
        elif k != "gamma":
            _checks.check_nonnegative(k, arr)
        arrays[k] = arr
    _checks.broadcast_named(*((k, jnp.shape(v)) for k, v in arrays.items()))
    d_s, d_i = arrays["d_safe"], arrays["d_influence"]
    if _checks.is_concrete(d_s) and _checks.is_concrete(d_i) and bool(
            np.any(np.asarray(d_i) <= np.asarray(d_s))):
        raise ValueError("d_influence: must be > d_safe")
    return Gains(**arrays)


AVOIDANCE = ("safe", "push", "ee")
SPACES = ("cartesian", "joint")


@dataclasses.dataclass(frozen=True)
class ControlConfig:
    """Static configuration of the controller (a change recompiles).

    Attributes:
        space: what the DMP drives:
            "cartesian" (default): the end effector's position (a DMP of dimension 3, goals
                (..., A, 3) in metres), mapped to the joints by damped least squares;
            "joint": the joints directly (a DMP of dimension dof, goals and starts
                (..., A, dof) in rad): the DMP's velocity is the nominal joint velocity, no
                steering field acts (it is a Cartesian term), and the links avoid obstacles
                through `avoidance` "safe" (the QP's metric is then the identity: the
                closest joint velocity) or "push" (added to the joint velocity; no task,
                no null space); "ee" runs the DMP alone. Joint limits as for Cartesian
                DMPs; goals must lie within the position limits.
        avoidance: how the links avoid obstacles (the end effector always steers by the
            field):
            "safe" (default): the whole-arm safety layer (`jaxdmp.safety`): the seed's
                end-effector command is the nominal of a small QP per arm and step whose
                velocity dampers keep every link at least `Gains.d_safe` from every obstacle
                and the other arms, and the joints inside their position limits;
            "push": every link pushed away from its nearest obstacle in the null space of
                the end-effector task (a soft preference: links can still touch);
            "ee": the seed's end-effector-only avoidance.
        damping: damped-least-squares lambda of the end-effector task, metres (keeps
            singular Jacobians finite).
        orientation_weight: w, metres per radian, of the end effector's orientation where
            the pose is tracked (a goal orientation given, `rollout`'s
            `Scenario.goal_orientation`): the task is [J_p; w J_w] qdot = [x_dot; w omega],
            one 6-D damped least squares (and the safety layer's metric J^T J + w_j I with
            that J). 1 (default): a radian of orientation error counts as a metre of
            position error; the DLS damping then lags the orientation DMP by ~0.01 rad on
            a 0.74 rad turn in 1.5 s (0.1 rad at w = 0.3, 0.002 at w = 3; tests).
        null_damping: lambda of the null-space projector I - J+ J. Kept small so the
            avoidance motion does not leak into the end effector (the projector stays bounded,
            eigenvalues in (0, 1], for any lambda > 0).
        ee_radius: radius of the controlled point for its distances, metres.
        other_arms: the links of the other arms of a scene count as obstacles.
        goal_filter: rate alpha_g (1/s) of a first-order goal filter g_f' = alpha_g (g - g_f)
            (Ijspeert et al. 2013): the DMP follows g_f, so even a goal that jumps gives a
            continuous acceleration. 0 (default) follows the goal itself.
        remat: recompute each step in the backward pass (memory O(steps) carries only).
        qp_iterations: interior-point iterations of the safety layer's QP (`jaxdmp.qp`).
            8: on 64 held-out scenes x 300 steps, 16, 8 and 6 iterations gave the same
            contacts, minimum clearance and goals (the exact feasibility scaling of
            `jaxdmp.safety` keeps a truncated solve inside the dampers).
        joint_weight: w of the safety layer's metric J^T J + w I (`jaxdmp.safety`).
        self_rows: the safety layer's self-collision dampers: the arm's `self_pairs`
            nearest to each other this step (static count; 0: none), each a damper on
            d_dot = -n^T (J_i - J_j) qdot (both links move with the arm's joints).
            Compile cost (Gen3, 2 cores): 4 rows took a short rollout's forward compile
            from 8 to 17 s and its gradient's from 67 to ~320 s (the QP's written-out
            algebra grows with its rows); 0 where the arm cannot fold onto itself and
            gradients compile often.
        obstacle_rows: the safety layer's obstacle dampers per link: 2 (default), one for
            its nearest obstacle and one for the next nearest; 1, the nearest only. With
            one, a link squeezed between two obstacles closed on whichever was second (a
            held-out one-arm scene: the forearm and the first wrist link between two
            spheres, the nearest alternating step by step, 2 cm through d_s into contact).
            With other arms (`other_arms`), the same for their links: 2 rows against the
            nearest and the next nearest link of another arm, 1 against the nearest.
        self_safe: distance the self-collision dampers stop a pair at, m (their influence
            distance is d_influence - d_safe + self_safe): smaller than `Gains.d_safe`
            because some non-adjacent Gen3 capsules are never more than 2.7-3 cm apart
            (base / half_arm_1, and spherical_wrist_1 / bracelet with the vision module;
            see `jaxdmp.robots`), and the capsules already cover the meshes.
        xi_joint, q_safe, q_influence: the joint position-limit dampers of the safety
            layer (rad/s, rad, rad; `jaxdmp.safety.DamperGains`).
        accel_max: None (default), or rad/s^2: the safety layer bounds the command's change
            from the previous command, |qdot_j - qdot_prev_j| <= accel_max dt, where a
            previous command is given (`arm_step(qdot_prev=...)`; the `Controller` carries
            its own), with rest always admissible (a stop is never refused, so the dampers
            stay feasible). For position servos: Menagerie's force-limited wrist servos
            chatter at ~180 rad/s when the command jumps from rest to qd_max in a 10 ms tick.
    """

    avoidance: str = "safe"
    space: str = "cartesian"
    damping: float = 0.05
    orientation_weight: float = 1.0
    null_damping: float = 0.005
    ee_radius: float = 0.0
    other_arms: bool = True
    goal_filter: float = 0.0
    remat: bool = True
    qp_iterations: int = 8
    joint_weight: float = 0.01
    self_rows: int = 4
    obstacle_rows: int = 2
    self_safe: float = 0.005
    xi_joint: float = 1.0
    q_safe: float = 0.02
    q_influence: float = 0.3
    accel_max: float | None = None

    def __post_init__(self):
        if self.avoidance not in AVOIDANCE:
            raise ValueError(f"avoidance: expected one of {AVOIDANCE}, got {self.avoidance!r}")
        if self.space not in SPACES:
            raise ValueError(f"space: expected one of {SPACES}, got {self.space!r}")
        if not (np.isfinite(self.orientation_weight) and self.orientation_weight > 0):
            raise ValueError(f"orientation_weight: must be > 0, got {self.orientation_weight}")
        if self.self_rows < 0:
            raise ValueError(f"self_rows: must be >= 0, got {self.self_rows}")
        if self.obstacle_rows not in (1, 2):
            raise ValueError(f"obstacle_rows: expected 1 or 2, got {self.obstacle_rows}")
        if not self.self_safe >= 0:
            raise ValueError(f"self_safe: must be >= 0, got {self.self_safe}")
        if self.accel_max is not None and not (np.isfinite(self.accel_max)
                                               and self.accel_max > 0):
            raise ValueError(f"accel_max: must be None or > 0, got {self.accel_max}")


class ArmState(NamedTuple):
    """State of A arms per scene.

    Attributes:
        q: (..., A, dof) joint positions, rad (m for prismatic joints).
        v: (..., A, 3) the end-effector DMP's scaled velocity tau dx/dt, m; in joint space
            (`ControlConfig.space`) (..., A, dof), the joint DMP's tau dq/dt, rad.
        s: (..., A) DMP phase.
        omega: None (the orientation is free), or (..., A, 3) the orientation DMP's scaled
            angular velocity tau omega (world frame), rad (`jaxdmp.orientation`).
    """

    q: jax.Array
    v: jax.Array
    s: jax.Array
    omega: jax.Array | None = None


class StepRecord(NamedTuple):
    """What one step measured (the rollout stacks these over time).

    Attributes:
        x: (..., [A,] 3) controlled point after the step, m.
        v: (..., [A,] 3) scaled DMP velocity after the step, m.
        q, qdot: (..., A, dof) joints after the step and the commanded rates (None: point).
        field: (..., [A,] 3) steering term p applied in the step (the published term, or
            less where the step's turn bound is active: `field._bound_turn`).
        clearance: (..., [A]) smallest signed distance of the arm (every link, the other
            arms included) or of the point to any obstacle before the step, m.
        orientation: None, or (..., A, 4) where the pose is tracked: the end effector's unit
            quaternion (w, x, y, z) after the step (first-order, as x).
        nearest_link: (..., A) int32, the link nearest to an obstacle (or another arm) before
            the step (None for a point).
        nearest_obstacle: (..., [A]) int32, what that link (or the point) is nearest to: an
            obstacle index in [0, O), or O + a L + l for link l of arm a (another arm);
            -1 where nothing is present.
    """

    x: jax.Array
    v: jax.Array
    q: jax.Array | None
    qdot: jax.Array | None
    field: jax.Array
    clearance: jax.Array
    orientation: jax.Array | None = None
    nearest_link: jax.Array | None = None
    nearest_obstacle: jax.Array | None = None


# --------------------------------------------------------------------------- helpers


def _solve_spd3(m, b, shift=0.0):
    """(m + shift I)^-1 b for symmetric positive definite 3x3 m + shift I: m its upper
    triangle (m00, m01, m02, m11, m12, m22), b a 3-tuple, each (...); returns a 3-tuple.
    Adjugate form, element-wise and exact enough for DLS (eigenvalues >= lambda^2)."""
    a, bb, c = m[0] + shift, m[1], m[2]
    d, e, f = m[3] + shift, m[4], m[5] + shift
    c00, c01, c02 = d * f - e * e, c * e - bb * f, bb * e - c * d
    c11, c12, c22 = a * f - c * c, bb * c - a * e, a * d - bb * bb
    det = a * c00 + bb * c01 + c * c02
    inv = 1.0 / det
    x0, x1, x2 = b
    return ((c00 * x0 + c01 * x1 + c02 * x2) * inv,
            (c01 * x0 + c11 * x1 + c12 * x2) * inv,
            (c02 * x0 + c12 * x1 + c22 * x2) * inv)


_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _jjt(cols):
    """J J^T (its upper triangle, 6 arrays) from J's columns {j: 3-tuple of arrays}."""
    return tuple(sum(col[a] * col[b] for col in cols.values()) for a, b in _UPPER)


def jacobian_times(cols, qd):
    """J qd (3-tuple) from J's columns and qd, a list of dof (...) arrays."""
    return tuple(sum(col[i] * qd[j] for j, col in cols.items()) for i in range(3))


def _dls(cols, xdot, damping, dof, jjt=None, sum_links=False):
    """Damped least squares J^T (J J^T + lambda^2 I)^-1 xdot, J as columns
    ({j: 3-tuple of (...)}, missing columns zero), xdot a 3-tuple of (...): a list of dof
    (...) arrays. `jjt`: `_jjt(cols)`, when the caller has it.

    `sum_links` (static): the arrays are (..., L), one task per link (the whole-arm
    avoidance), and the result is summed over L by adds (a reduce over L is a library
    call on XLA:CPU). Element-wise throughout: as batched (..., 3, dof) matrix products,
    J J^T and J^T y were the step's slowest kernels (small dots), forward and reverse; the
    entries of J J^T and the solutions y, read by several kernels each, are computed once."""
    if jjt is None:
        jjt = tuple(materialize(v) for v in _jjt(cols))
    y = tuple(materialize(v) for v in _solve_spd3(jjt, xdot, damping**2))
    zero = jnp.zeros_like(y[0][..., 0] if sum_links else y[0])
    out = []
    for j in range(dof):
        if j not in cols:
            out.append(zero)
            continue
        w = cols[j]
        r = w[0] * y[0] + w[1] * y[1] + w[2] * y[2]
        out.append(sum(jax.lax.unstack(r, axis=-1)) if sum_links else r)
    return out


def _dls_stacked(jac, xdot, damping):
    """Damped least squares J^T (J J^T + lambda^2 I)^-1 xdot for a stacked task Jacobian
    jac (..., k, dof) and xdot (..., k): the pose task (k = 6, `ControlConfig.
    orientation_weight`). Returns (..., dof)."""
    k = jac.shape[-2]
    jjt = jnp.einsum("...ik,...jk->...ij", jac, jac) + damping**2 * jnp.eye(k, dtype=jac.dtype)
    y = jnp.linalg.solve(jjt, xdot[..., None])[..., 0]
    return jnp.einsum("...kj,...k->...j", jac, y)


def _pose_task(arm, odmp, state, orientation, base, v_des, tau, dt, config):
    """The 6-D task of pose tracking: (J (..., A, 6, dof) = [J_p; w J_w], the desired
    [x_dot; w omega] (..., A, 6), the end effector's quaternion and angular Jacobian).

    The orientation DMP (`jaxdmp.orientation`) steps from the measured orientation and its
    scaled angular velocity state.omega, on the position DMP's phase."""
    goal_o, start_o = orientation
    kin = arm.kinematics(state.q, base)  # the public FK: rotation and angular Jacobian
    quat = quat_from_matrix(kin.ee_pose[..., :3, :3])
    jp, jw = kin.ee_jacobian[..., :3, :], kin.ee_jacobian[..., 3:, :]
    _, wdot, _ = orientation_acceleration_kernel(odmp, OrientationState(quat, state.omega, state.s),
                                           goal_o, start_o, 0.0)
    w = jnp.asarray(config.orientation_weight, jp.dtype)
    omega_des = (state.omega + dt * wdot) / tau
    jac = jnp.concatenate([jp, w * jw], axis=-2)
    return jac, jnp.concatenate([v_des / tau, w * omega_des], axis=-1), quat, jw


def _obstacles_for_arms(obs: Obstacles, caps: Capsule, other_arms: bool):
    """Per arm the obstacles it must avoid: the scene's obstacles and, optionally, every link
    of the other arms. Returns capsules (..., A, O') and mask (..., A, O')."""
    dtype = caps.radius.dtype
    n_arms, n_links = caps.radius.shape[-2:]
    lead = caps.radius.shape[:-2]
    o = jax.tree.map(lambda v: jnp.asarray(v, dtype), obs.capsules)
    o_shape = (*jnp.broadcast_shapes(lead, obs.mask.shape[:-1]), n_arms, obs.mask.shape[-1])
    o = Capsule(jnp.broadcast_to(o.a[..., None, :, :], (*o_shape, 3)),
                jnp.broadcast_to(o.b[..., None, :, :], (*o_shape, 3)),
                jnp.broadcast_to(o.radius[..., None, :], o_shape))
    mask = jnp.broadcast_to(obs.mask[..., None, :], o_shape)
    if not (other_arms and n_arms > 1):
        return o, mask
    shape = (*o_shape[:-1], n_arms * n_links)
    flat = Capsule(
        jnp.broadcast_to(caps.a.reshape(*lead, 1, n_arms * n_links, 3), (*shape, 3)),
        jnp.broadcast_to(caps.b.reshape(*lead, 1, n_arms * n_links, 3), (*shape, 3)),
        jnp.broadcast_to(caps.radius.reshape(*lead, 1, n_arms * n_links), shape))
    owner = np.repeat(np.arange(n_arms), n_links)
    other = jnp.asarray(owner[None, :] != np.arange(n_arms)[:, None])  # (A, A*L)
    both = jax.tree.map(lambda u, w: jnp.concatenate([u, w], axis=-2 if u.ndim > len(shape)
                                                     else -1), o, flat)
    return both, jnp.concatenate([mask, jnp.broadcast_to(other, shape)], axis=-1)


def _turn(v, accel, dt):
    """v after dt under an acceleration `accel` perpendicular to it, as an exact rotation.

    The steering term is perpendicular to v (R v with R a quarter turn), so it only turns v,
    at the rate |accel| / |v|. Integrating it as a rotation keeps |v| unchanged; an explicit
    Euler step would grow |v| by sqrt(1 + (dt |accel| / |v|)^2) per step and overflow for large
    gamma / beta (e.g. gamma = 1000, beta = 1, dt = 0.01 s reached inf in ~75 steps).
    v, accel (..., 3); returns (..., 3). Zero speed or zero accel: v unchanged.
    """
    return jnp.stack(_turn_components(split(v), split(accel), dt), axis=-1)


def _ramp(z):
    """0 below 0, z^2 above: a C1 onset of the repulsion (smooth for gradient tuning)."""
    return jnp.square(jnp.maximum(z, 0.0))


# --------------------------------------------------------------------------- steps


def point_step(dmp: DMP, g: Gains, state: DMPState, goal, x0, obs: Obstacles, dt,
               config: ControlConfig):
    """A free Cartesian point: steering from the obstacles' closest points, one DMP step.

    state: DMPState x, v (..., 3), s (...); goal, x0 (..., 3); obs: Obstacles (..., O).
    Returns (new DMPState, StepRecord).
    """
    world = obstacle_components(obs, state.x.dtype)
    x, v, s, rec = point_step_components(dmp, g, (split(state.x), split(state.v), state.s),
                                         split(goal), split(x0), world, dt, config)
    new = DMPState(stack(x), stack(v), s)
    return new, StepRecord(new.x, new.v, None, None, stack(rec[0]), rec[1],
                           nearest_obstacle=rec[2])


def obstacle_components(obs: Obstacles, dtype):
    """Obstacles as component arrays: (a 3-tuple, d = b - a 3-tuple, 1 / d.d (0 for spheres),
    radius, mask), each (..., O), and the solid blocks: a tuple of (kind, primitives (..., K)
    of `dtype`, mask (..., K)), one per kind present (`jaxdmp.solids`). The point rollout works
    on these (far faster on CPU than (..., 3) arrays); translating obstacles keep d and
    1 / d.d."""
    c = jax.tree.map(lambda v: jnp.asarray(v, dtype), obs.capsules)
    a = tuple(c.a[..., i] for i in range(3))
    d = tuple(c.b[..., i] - c.a[..., i] for i in range(3))
    blocks = tuple((kind, *solids.block(obs, kind, dtype)) for kind in solids.present(obs))
    return a, d, inverse_length_sq(d), c.radius, obs.mask, blocks


def _field_components(x, v, world, g: Gains, radius, by_adds=False, turn=None):
    """The steering term of a point x from the closest points of every obstacle, and its
    distances. x, v 3-tuples of (...); world from `obstacle_components` (..., O) (its solid blocks
    (..., K)); g's arrays (...).
    `by_adds` (static): sum over the obstacles by adds (see `field.steering_toward`).
    `turn`: dt / tau (...) of the step that applies the term (bounds its rotation, see
    `field._bound_turn`), or None for the published term.
    Returns (field 3-tuple (...), signed distances (..., O + B + S): the capsules, then the
    solid blocks, NO_CONTACT where masked)."""
    a, d, inv_dd, r, mask, blocks = world
    _, gap, gg, inv = project_onto_axis(x, a, d, inv_dd)
    norm = gg * inv  # |gap|: from the axis to x
    dist = jnp.where(mask, norm - r - radius, jnp.asarray(NO_CONTACT, gg.dtype))
    # The closest surface point is axis + r gap / |gap|, so the vector from x to it is
    # -gap (1 - r / |gap|): its direction is -+gap / |gap| and its length ||gap| - r|.
    # No second normalisation (one rsqrt less per obstacle and step).
    outside = norm > r
    sign = jnp.where(outside, -inv, inv)
    to_surface = jnp.abs(norm - r)
    has_a = (to_surface > tiny_length(gg.dtype)) & (inv > 0)
    ah = tuple(gap[i] * sign for i in range(3))
    for kind, prims, k_mask in blocks:
        # Each solid's closest surface point (inside: where the shortest way out leaves it).
        vec, b_dist = solids.point_closest(kind, jnp.stack(x, axis=-1), prims, k_mask)
        b_mask = jnp.broadcast_to(k_mask, b_dist.shape)
        vv = jnp.sum(vec * vec, axis=-1)
        tiny = tiny_length(gg.dtype)
        b_has = vv > tiny * tiny
        b_len = jnp.sqrt(jnp.where(b_has, vv, 1.0))
        b_ah = tuple(jnp.where(b_has, vec[..., i] / b_len, 0.0) for i in range(3))
        b_dist = jnp.where(b_mask, b_dist - radius, jnp.asarray(NO_CONTACT, gg.dtype))
        lead = jnp.broadcast_shapes(dist.shape[:-1], b_dist.shape[:-1])

        def cat(u, w, lead=lead):  # capsules, then the solids, along the obstacle axis
            return jnp.concatenate([jnp.broadcast_to(u, (*lead, u.shape[-1])),
                                    jnp.broadcast_to(w, (*lead, w.shape[-1]))], axis=-1)

        ah = tuple(cat(u, w) for u, w in zip(ah, b_ah))
        to_surface, has_a = cat(to_surface, b_len), cat(has_a, b_has)
        mask, dist = cat(mask, b_mask), cat(dist, b_dist)
    field = steering_toward(v, ah, to_surface, has_a,
                            g.gamma, g.beta, g.distance_decay, mask, by_adds, turn)
    return field, dist


def point_step_components(dmp: DMP, g: Gains, state, goal, x0, world, dt,
                          config: ControlConfig):
    """`point_step` on component arrays. state = (x 3-tuple, v 3-tuple, s); goal, x0
    3-tuples; world from `obstacle_components`. Returns (x, v, s, (field 3-tuple, clearance, the
    nearest obstacle's index or -1))."""
    x, v, s = state
    tau = jnp.asarray(dmp.tau)
    field, dist = _field_components(x, v, world, g, config.ee_radius, turn=dt / tau)

    def comp(arr):  # (..., dim) or (..., 1) parameters -> 3 components, own batch shape
        arr = jnp.asarray(arr)
        arr = jnp.broadcast_to(arr, (*arr.shape[:-1], 3)) if arr.ndim else jnp.full(3, arr)
        return tuple(arr[..., i] for i in range(3))

    K, D = comp(dmp.K), comp(dmp.D)
    # Splitting: the steering rotation first, then the spring-damper on the turned velocity.
    # Damping the velocity before the turn would, after a large turn, push along the new
    # direction (a turn by pi makes -D v an anti-damping: |v| grew x(1 + dt D / tau) a step).
    v = _turn_components(v, tuple(c / tau for c in field), dt)
    bracket = [K[i] * (goal[i] - x[i]) - D[i] * v[i] for i in range(3)]
    if dmp.form == "hoffmann":
        f = forcing_kernel(dmp, s)
        bracket = [bracket[i] + K[i] * (f[..., i] - (goal[i] - x0[i]) * s) for i in range(3)]
    v_new = tuple(v[i] + dt * bracket[i] / tau for i in range(3))
    x_new = tuple(x[i] + dt * v_new[i] / tau for i in range(3))
    s_new = s * jnp.exp(-dmp.alpha * dt / dmp.tau)
    nearest = jnp.where(jnp.any(dist < NO_CONTACT, axis=-1),
                        jnp.argmin(dist, axis=-1).astype(jnp.int32), -1)
    return x_new, v_new, s_new, (field, jnp.min(dist, axis=-1), nearest)


def _turn_components(v, accel, dt):
    """`_turn` on 3-tuples of component arrays (see `_turn`)."""
    tiny = 1e-30 if jnp.result_type(v[0]) == jnp.float64 else 1e-18
    vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    aa = accel[0] * accel[0] + accel[1] * accel[1] + accel[2] * accel[2]
    ok = (vv > tiny) & (aa > tiny)
    speed = jnp.sqrt(jnp.where(ok, vv, 1.0))
    amag = jnp.sqrt(jnp.where(ok, aa, 1.0))
    angle = dt * amag / speed
    c, sn = jnp.cos(angle), jnp.sin(angle) * speed / amag
    return tuple(jnp.where(ok, v[i] * c + accel[i] * sn, v[i]) for i in range(3))


def _spheres_only(obs: Obstacles, config: ControlConfig, n_arms: int) -> bool:
    """The links' obstacles are all spheres (no other arms' links among them): the
    point-segment kernels serve (static)."""
    return obs.spheres and not (config.other_arms and n_arms > 1)


def fk_and_sphere_selection(arm: Arm, q, obs: Obstacles, base, config: ControlConfig):
    """What `arm_step` computes first from q alone, for an `Arm`: the FK components and,
    for sphere obstacles, the links' nearest-sphere selection (else None). A rollout's
    gradient need not recompute them (see `rollout.rollout_kernel`)."""
    comps = controller_fk(arm, q, base)
    kin = controller_kinematics(arm, q, base, comps)
    if not _spheres_only(obs, config, kin.radius.shape[-2]):
        return comps, None
    caps, mask = _obstacles_for_arms(obs, kin.capsules, config.other_arms)
    return comps, sphere_selection(kin.capsules, caps, mask[..., None, :])


def _self_rows(kin: ControlKinematics, pairs, dof: int, k: int):
    """The k self-collision pairs nearest to each other: distances (..., A, k) and their
    d_dot = a . qdot rows (..., A, k, dof), a = -n^T (J_i(p_i) - J_j(p_j)) (`distance_rows`),
    p_i, p_j the witness points, each on its own link's rigid body."""
    si, sj = (tuple(int(i) for i in v) for v in zip(*pairs))
    take = lambda comp, idx: tuple(take_static(v, idx, -1) for v in comp)  # noqa: E731
    ri, rj = (take_static(kin.radius, idx, -1) for idx in (si, sj))
    dist, pi, pj, normal = separation_components(
        take(kin.a, si), take(kin.b, si), ri, take(kin.a, sj), take(kin.b, sj), rj,
        barriers=True)
    # Computed once: else XLA:CPU fuses the whole pair kernel into the rows' assembly and
    # re-runs it for every (row, joint) entry (29 of 84 ms of a 1024-arm safe step).
    dist = materialize(dist)
    pi, pj = (tuple(materialize(v) for v in p) for p in (pi, pj))
    rows = distance_rows(normal, kin.point_columns(pi, si), dof,
                         other_columns=kin.point_columns(pj, sj))  # (..., A, P, dof)
    if k >= len(pairs):
        return dist, rows
    # The k nearest (a selection by value: no gradient through the choice).
    _, pick = jax.lax.top_k(-jax.lax.stop_gradient(dist), k)
    return (jnp.take_along_axis(dist, pick, axis=-1),
            jnp.take_along_axis(rows, pick[..., None], axis=-2))


def arm_step(arm, dmp: DMP, g: Gains, state: ArmState, goal, x0, obs: Obstacles, base, dt,
             config: ControlConfig, prelude=None, obstacle_velocity=None, qdot_prev=None,
             orientation=None, odmp: DMP | None = None):
    """One closed-loop step of A arms per scene.

    Args:
        arm: Arm-like model (`kinematics(q, base)`, limits).
        dmp: DMP of the end effectors (dim 3), batch broadcastable to (..., A); in joint
            space (`config.space`) of the joints (dim dof).
        g: Gains, broadcastable to (...); they act on every arm of a scene.
        state: ArmState.
        goal: (..., A, 3) goal of each end effector, m; in joint space (..., A, dof), rad.
        x0: (..., A, 3) DMP start of each end effector, m; in joint space (..., A, dof), rad.
        obs: Obstacles (..., O).
        base: (..., A, 4, 4) base poses or None.
        dt: step, s.
        prelude: None, or (an `Arm` only) `fk_and_sphere_selection(arm, state.q, obs, base, config)`
            computed by the caller (a rollout computes it outside the step's
            rematerialised part).
        obstacle_velocity: None (static obstacles), or (..., O, 3) each obstacle's
            translation velocity, m/s: the safety layer's dampers then bound the closing
            speed of link and obstacle together (an obstacle that approaches makes the
            link retreat); or (..., O + B + S, 3), every obstacle index (`Obstacles`): the
            capsules', then the boxes' and the superquadrics' centre velocities.
        qdot_prev: None, or (..., A, dof) the previous step's joint velocity command,
            rad/s: with `config.accel_max`, the safety layer's bound on the command's change.
        orientation: None (the orientation is free), or (goal, start): (..., A, 4) unit
            quaternions (w, x, y, z) of the goal orientation and of the end effector at the
            start: the pose is tracked (6-D damped least squares, `config.
            orientation_weight`); state.omega then holds the orientation DMP's velocity.
        odmp: with `orientation`, the orientation DMP (dim 3, `jaxdmp.orientation`), on
            the position DMP's phase (its tau and alpha are the position DMP's).

    Returns:
        (new ArmState, StepRecord).
    """
    comps, selection = (None, None) if prelude is None else prelude
    kin = controller_kinematics(arm, state.q, base, comps)  # component arrays (docstring)
    dtype = kin.radius.dtype
    x = jnp.stack(kin.x, axis=-1)
    links = kin.capsules
    caps, mask = _obstacles_for_arms(obs, links, config.other_arms)
    ga = jax.tree.map(lambda v: jnp.asarray(v, dtype)[..., None], g)  # per arm of a scene

    tau_s = jnp.broadcast_to(jnp.asarray(dmp.tau, dtype), state.s.shape)
    tau = tau_s[..., None]
    dof = state.q.shape[-1]
    # Joint space on per-joint (..., A) arrays: J's columns, every product element-wise.
    ee = {j: tuple(materialize(v) for v in col) for j, col in kin.ee_columns.items()}
    joint = config.space == "joint"
    if joint:
        # The DMP drives q itself (x0, goal: joint positions): its velocity is the nominal.
        _, vdot, _ = dmp_acceleration_kernel(dmp, DMPState(state.q, state.v, state.s), goal, x0,
                                             0.0)
        v_des = state.v + dt * vdot
        qdot = [v_des[..., j] / tau_s for j in range(dof)]
        field = jnp.zeros_like(x)
        ee_dist = None
    else:
        # End effector: steering from the closest point of every obstacle (volumetric
        # obstacles). The velocity's components computed once: their cotangents then reach
        # the pad that assembles v's as arrays, not as the field's whole reverse pass per
        # element.
        vsplit = tuple(materialize(c) for c in split(state.v))
        world = obstacle_components(Obstacles(caps, mask), dtype)[:5] + (tuple(
            (kind, *solids.block(obs, kind, dtype, arm_axis=True))
            for kind in solids.present(obs)),)
        field, ee_dist = _field_components(kin.x, vsplit, world, ga, config.ee_radius,
                                           by_adds=True, turn=dt / tau_s)
        field = jnp.stack(field, axis=-1)
        # The steering rotation first, then the DMP's spring-damper on the turned velocity
        # (the splitting of `point_step`).
        turned = _turn(state.v, field / tau, dt)
        _, vdot, _ = dmp_acceleration_kernel(dmp, DMPState(x, turned, state.s), goal, x0, 0.0)
        v_des = turned + dt * vdot
        if orientation is None:
            ee_jjt = tuple(materialize(v) for v in _jjt(ee))  # both of its solves read it
            qdot = _dls(ee, split(v_des / tau), config.damping, dof, ee_jjt)
        else:
            pose_jac, pose_des, quat, jw = _pose_task(arm, odmp, state, orientation, base,
                                                      v_des, tau, dt, config)
            qdot = list(jnp.moveaxis(_dls_stacked(pose_jac, pose_des, config.damping), -1, 0))

    # Every link against its nearest obstacle: the clearance, and the whole-arm avoidance
    # (the safety layer adds each link's next nearest below).
    # Spheres alone (no other arms' links among the obstacles): point-segment kernels.
    spheres = _spheres_only(obs, config, kin.radius.shape[-2])
    n_obs = obs.mask.shape[-1]
    # The safety layer with other arms: a damper for each link's nearest obstacle AND one
    # for its nearest link of another arm. One row for the nearest of both let a link
    # squeezed between an obstacle and another arm close on whichever was second (a held-out
    # dual-arm cell: the bracelet 9 mm into the other arm's wrist, the sphere alternating).
    split_rows = (config.avoidance == "safe" and config.other_arms and kin.radius.shape[-2] > 1)
    if split_rows:
        def block(lo, hi):  # obstacles [0, n_obs), the other arms' links after them
            return jax.tree.map(lambda v: v[..., lo:hi, :] if v.ndim > mask.ndim
                                else v[..., lo:hi], caps), mask[..., None, lo:hi]

        index, valid, (d, c, _, normal) = nearest_components(
            links, *block(0, n_obs), obs.spheres, (kin.a, kin.b))
        arm_caps, arm_mask = block(n_obs, mask.shape[-1])
        arm_index, arm_valid, (arm_d, arm_c, _, arm_normal) = nearest_components(
            links, arm_caps, arm_mask, False, (kin.a, kin.b))
        d_links = d  # the obstacles' rows; the clearance takes both
        d = jnp.minimum(d, arm_d)
        near_index = jnp.where(arm_d < d_links, arm_index + n_obs, index)
        near_valid = valid | arm_valid
        obs_caps, obs_mask, obs_spheres = *block(0, n_obs), obs.spheres
    else:
        index, valid, (d, c, _, normal) = nearest_components(
            links, caps, mask[..., None, :], spheres, (kin.a, kin.b),
            selection)  # (..., A, L) each
        d_links = d
        near_index, near_valid = index, valid
        obs_caps, obs_mask, obs_spheres = caps, mask[..., None, :], spheres
    # Every link against its nearest solid of each kind (blocks of their own: one more damper
    # row per link and kind for the safety layer; the push takes the nearest of all).
    # Indices: the capsules, the solids (`jaxdmp.solids`), then the other arms' links.
    kinds = solids.present(obs)
    if kinds:
        near_index = jnp.where(near_index >= n_obs, near_index + solids.total_capacity(obs),
                               near_index)
    solid_near = []  # per kind: (kind, prims, mask, all distances, index, valid, d, c, normal)
    for kind in kinds:
        prims, k_mask = solids.block(obs, kind, dtype, arm_axis=True)
        k_mask = k_mask[..., None, :]  # (..., 1, 1, K) against the links (..., A, L)
        k_all = solids.all_distances(kind, links, prims)  # (..., A, L, K), values only
        k_index, k_valid, (k_d, k_c, _, k_normal) = solids.nearest(
            kind, links, prims, k_mask, (kin.a, kin.b), k_all)
        solid_near.append((kind, prims, k_mask, k_all, k_index, k_valid, k_d, k_c, k_normal))
        closer = k_d < d
        near_index = jnp.where(closer, k_index + solids.offset(obs, kind), near_index)
        near_valid = near_valid | k_valid
        if config.avoidance == "push":
            c = tuple(jnp.where(closer, u, w) for u, w in zip(k_c, c))
            normal = tuple(jnp.where(closer, u, w) for u, w in zip(k_normal, normal))
            valid = valid | k_valid
        d = jnp.minimum(d, k_d)
    qd_max = jnp.asarray(arm.qd_max, dtype)
    lower, upper = jnp.asarray(arm.q_lower, dtype), jnp.asarray(arm.q_upper, dtype)
    q = [state.q[..., j] for j in range(dof)]
    if config.avoidance == "push":
        margin, rep = ga.margin[..., None], ga.repulsion[..., None]
        push = rep * _ramp((margin - d) / margin) * valid
        # Away from the obstacle, m/s. Per component, as everything from the nearest
        # search: stacked (..., 3) results would transpose to pads, and a broadcast push
        # to a reduce, in reverse mode (both slow kernels on XLA:CPU).
        u = tuple(materialize(-normal[i] * push) for i in range(3))
        # Point Jacobians of c on its link, computed once (several kernels read each).
        jc = {j: tuple(materialize(v) for v in col) for j, col in kin.point_columns(c).items()}
        q_avoid = _dls(jc, u, config.damping, dof, sum_links=True)
        if joint:  # no task to keep: the push adds to the joint DMP's velocity
            qdot = [qdot[j] + q_avoid[j] for j in range(dof)]
        elif orientation is not None:  # the null space of the pose task
            qa = jnp.stack(q_avoid, axis=-1)
            back = _dls_stacked(pose_jac, jnp.einsum("...kj,...j->...k", pose_jac, qa),
                                config.null_damping)
            qdot = [qdot[j] + q_avoid[j] - back[..., j] for j in range(dof)]
        else:
            # Null space of the end-effector task: N q = q - J+ (J q).
            back = _dls(ee, jacobian_times(ee, q_avoid), config.null_damping, dof, ee_jjt)
            qdot = [qdot[j] + q_avoid[j] - back[j] for j in range(dof)]

    if config.avoidance == "safe":
        # The seed's command as the nominal of the velocity-damper QP (`jaxdmp.safety`):
        # every link's distance to its nearest obstacle may close at most at
        # xi (d - d_s) / (d_i - d_s); the joint limits are dampers on the velocity box.
        rows = distance_rows(normal, kin.point_columns(c), dof)  # (..., A, L, dof)
        # Another arm's link moves too, under its own QP: each arm takes half the closing
        # speed allowed (twice the row), so the pair's sum stays within the damper.
        rows = jnp.where((index >= n_obs)[..., None], 2.0 * rows, rows)
        d_rows, valid_rows, near = [d_links], [valid], [(index, normal)]
        if config.obstacle_rows == 2:
            # The next nearest obstacle of each link (config.obstacle_rows).
            others = obs_mask & (jnp.arange(obs_mask.shape[-1]) != index[..., None])
            index2, valid2, (d2, c2, _, normal2) = nearest_components(
                links, obs_caps, others, obs_spheres, (kin.a, kin.b))
            rows = jnp.concatenate(
                [rows, distance_rows(normal2, kin.point_columns(c2), dof)], -2)
            d_rows.append(d2)
            valid_rows.append(valid2)
            near.append((index2, normal2))
        arm_blocks = []  # (d, valid) of each block of rows against the other arms' links
        if split_rows:
            rows = jnp.concatenate(
                [rows, 2.0 * distance_rows(arm_normal, kin.point_columns(arm_c), dof)], -2)
            arm_blocks.append((arm_d, arm_valid))
            if config.obstacle_rows == 2:
                # The next nearest link of another arm too: with the nearest alone, a bracelet
                # between the other arm's wrist and bracelet closed on whichever was second,
                # the nearest alternating step by step (fig8_10's cell at K 1083: 3.7 mm deep).
                arm_others = arm_mask & (jnp.arange(arm_mask.shape[-1]) != arm_index[..., None])
                _, arm_valid2, (arm_d2, arm_c2, _, arm_normal2) = nearest_components(
                    links, arm_caps, arm_others, False, (kin.a, kin.b))
                rows = jnp.concatenate(
                    [rows, 2.0 * distance_rows(arm_normal2, kin.point_columns(arm_c2), dof)], -2)
                arm_blocks.append((arm_d2, arm_valid2))
            for arm_dk, arm_vk in arm_blocks:
                d_rows.append(arm_dk)
                valid_rows.append(arm_vk)
        solid_rows = []  # (kind, solid index, normal) of each solid row block, for the drift
        for kind, prims, k_mask, k_all, k_index, k_valid, k_d, k_c, k_normal in solid_near:
            # Each kind's rows, as the capsules'.
            rows = jnp.concatenate([rows, distance_rows(k_normal, kin.point_columns(k_c),
                                                        dof)], -2)
            d_rows.append(k_d)
            valid_rows.append(k_valid)
            solid_rows.append((kind, k_index, k_normal))
            if config.obstacle_rows == 2:  # each link's next nearest of the kind
                k_others = k_mask & (jnp.arange(k_mask.shape[-1]) != k_index[..., None])
                k_index2, k_valid2, (k_d2, k_c2, _, k_normal2) = solids.nearest(
                    kind, links, prims, k_others, (kin.a, kin.b), k_all)
                rows = jnp.concatenate(
                    [rows, distance_rows(k_normal2, kin.point_columns(k_c2), dof)], -2)
                d_rows.append(k_d2)
                valid_rows.append(k_valid2)
                solid_rows.append((kind, k_index2, k_normal2))
        d_rows = jnp.concatenate(d_rows, axis=-1)
        valid_rows = jnp.concatenate(valid_rows, axis=-1)
        drift = None
        if obstacle_velocity is not None:
            # d_dot = a . qdot + n . v_obstacle: the obstacle's own share of the closing speed
            # (another arm's link: 0, its QP takes its half).
            ov = jnp.asarray(obstacle_velocity, dtype)
            # (..., O, 3): the capsules' alone (the solids static); (..., O + B + S, 3):
            # every obstacle index, the solids' centre velocities too.
            n_all = ov.shape[-2]
            ov = jnp.broadcast_to(ov[..., None, :, :], (*index.shape[:-1], n_all, 3))
            drift = []
            for idx, nrm in near:
                v_o = jnp.take_along_axis(ov, jnp.minimum(idx, n_obs - 1)[..., None], -2)
                drift.append(jnp.where(idx < n_obs, sum(nrm[i] * v_o[..., i]
                                                        for i in range(3)), 0.0))
            for arm_dk, _ in arm_blocks:  # the other arms' rows: no drift (their QP takes
                drift.append(jnp.zeros_like(arm_dk))  # their half)
            for kind, k_idx, nrm in solid_rows:
                if n_all == n_obs:
                    drift.append(jnp.zeros_like(d_links))
                    continue
                v_o = jnp.take_along_axis(ov, (k_idx + solids.offset(obs, kind))[..., None],
                                          -2)
                drift.append(sum(nrm[i] * v_o[..., i] for i in range(3)))
            drift = jnp.concatenate(drift, axis=-1)
        pairs = tuple(getattr(arm, "self_pairs", ()))
        if config.self_rows and pairs:
            d_self, rows_self = _self_rows(kin, pairs, dof, config.self_rows)
            # The self dampers stop at self_safe: their distances shifted by
            # d_safe - self_safe (the one damper law, `jaxdmp.safety`); ga is per arm
            # (..., A), d_self per pair (..., A, k): per-scene gains broadcast over the pairs.
            d_self = d_self + (ga.d_safe[..., None] - jnp.asarray(config.self_safe, dtype))
            rows = jnp.concatenate([rows, rows_self], axis=-2)
            d_rows = jnp.concatenate([d_rows, d_self], axis=-1)
            valid_rows = jnp.concatenate([valid_rows, jnp.ones(d_self.shape, bool)], axis=-1)
            if drift is not None:
                drift = jnp.concatenate([drift, jnp.zeros_like(d_self)], axis=-1)
        # The QP's metric: the end-effector task's J^T J + w I; in joint space the identity
        # (the joint velocity closest to the joint DMP's).
        jac = None if joint else pose_jac if orientation is not None else jnp.stack(
            [jnp.stack(ee[j], axis=-1) if j in ee else jnp.zeros((*state.s.shape, 3), dtype)
             for j in range(dof)], axis=-1)  # (..., A, 3 (6 with the pose), dof)
        dampers = DamperGains(ga.xi, ga.d_safe, ga.d_influence,
                              *(jnp.asarray(v, dtype) for v in (
                                  config.xi_joint, config.q_safe, config.q_influence)))
        limited_arr = jnp.asarray(arm.limited, bool)
        qd, _ = safe_velocity_kernel(jnp.stack(qdot, axis=-1), jac, rows, d_rows, valid_rows,
                                     state.q,
                                     lower, upper, limited_arr, qd_max, dampers,
                                     1.0 if joint else config.joint_weight, config.qp_iterations,
                                     PENALTY, drift,
                                     None if config.accel_max is None or qdot_prev is None
                                     else (qdot_prev, config.accel_max * dt))
        # The box holds the velocity limits and the position-limit dampers: no scaling, no
        # clamp (a start outside a limit recovers within qd_max, at least qd_max / 2
        # inwards, and never snaps back).
        q_next = [q[j] + dt * qd[..., j] for j in range(dof)]
    else:
        # Joint limits: velocity by uniform scaling (keeps the direction), positions by
        # clamping.
        ratio = jnp.abs(qdot[0]) / qd_max[0]
        for j in range(1, dof):
            ratio = jnp.maximum(ratio, jnp.abs(qdot[j]) / qd_max[j])
        scale = 1.0 / jnp.maximum(ratio, 1.0)
        limited = np.asarray(arm.limited) if _checks.is_concrete(arm.limited) else None
        q_next = []
        for j in range(dof):
            qn = q[j] + dt * (qdot[j] * scale)
            if limited is None:
                qn = jnp.where(jnp.asarray(arm.limited)[j], jnp.clip(qn, lower[j], upper[j]),
                               qn)
            elif limited[j]:
                qn = jnp.clip(qn, lower[j], upper[j])
            q_next.append(qn)
    qdot = [(q_next[j] - q[j]) / dt for j in range(dof)]
    # Closed loop: the DMP continues from the velocity the arm really has.
    x_dot = jnp.stack(jacobian_times(ee, qdot), axis=-1)
    q_next, qdot = jnp.stack(q_next, axis=-1), jnp.stack(qdot, axis=-1)
    v = tau * (qdot if joint else x_dot)
    s = state.s * jnp.exp(-dmp.alpha * dt / dmp.tau)
    x_next = x + dt * x_dot  # first-order prediction for the record; FK gives it exactly
    clearance = jnp.min(d, axis=-1)
    if ee_dist is not None:
        clearance = jnp.minimum(clearance, jnp.min(ee_dist, axis=-1))
    # Which link is nearest and to what (a record: integers, no gradient).
    link = jnp.argmin(jax.lax.stop_gradient(d), axis=-1)
    pick = lambda u: jnp.take_along_axis(u, link[..., None], axis=-1)[..., 0]  # noqa: E731
    nearest = jnp.where(pick(near_valid), pick(near_index), -1).astype(jnp.int32)
    near = dict(nearest_link=link.astype(jnp.int32), nearest_obstacle=nearest)
    if orientation is None:
        return ArmState(q_next, v, s), StepRecord(x_next, v, q_next, qdot, field, clearance,
                                                  **near)
    # The orientation DMP continues from the angular velocity the arm really has.
    w_real = jnp.einsum("...kj,...j->...k", jw, qdot)
    quat_next = quat_normalize(quat_multiply(quat_exp(dt * w_real), quat))
    return (ArmState(q_next, v, s, tau * w_real),
            StepRecord(x_next, v, q_next, qdot, field, clearance, quat_next, **near))
