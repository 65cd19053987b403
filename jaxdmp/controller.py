"""Real-time control: one closed-loop step at a time, driven by the measured joint state.

`controller_step` is the pure, jitted one-step form of the rollout's controller
(`control.arm_step`): the arm may lag the command, so every step starts from the measured
joints q (the DMP's x is FK(q)) and, when given, the measured rates qd (its v is
tau J(q) qd); without qd the controller carries its own v, so feeding the command's
`q_target` back as q reproduces `rollout` step for step. The obstacles, the goal and dt are
traced arguments: a new scene, goal or step never recompiles.

`Controller` is the thin stateful front beside `Monitor` (it holds one and shares its
fixed-capacity obstacle buffer): `reset`, `set_goal`, `add_sphere` / `move` / `remove`,
`step(q, qd, dt) -> Command` in host NumPy arrays, one compiled call a step.
Shapes: a batch of scenes (...), A arms per scene (they share the scene's obstacles and,
with `ControlConfig.other_arms`, avoid each other), dof joints, L links. Units: m, rad, s.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks, solids
from jaxdmp.arm import Arm, ArmKinematics, controller_fk, controller_kinematics
from jaxdmp.control import ArmState, ControlConfig, Gains, arm_step, jacobian_times
from jaxdmp.dmp import DMP
from jaxdmp.geometry import Capsule
from jaxdmp.monitor import Distances, Monitor, MonitorConfig, check_arm_inputs, monitor_distances
from jaxdmp.orientation import quat_from_matrix
from jaxdmp.rollout import check_dmp_dimension, orientation_dmp_for
from jaxdmp.world import Obstacles, check_obstacles

__all__ = ["Command", "Controller", "ControllerState", "controller_state", "controller_step"]


class ControllerState(NamedTuple):
    """What the controller carries from one step to the next (a pytree).

    Attributes:
        s: (..., A) DMP phase (1 at reset).
        x0: (..., A, 3) DMP start: the end effector at reset, m.
        v: (..., A, 3) the DMP's scaled velocity tau dx/dt after the last step, m; the next
            step uses it when no measured qd is given.
        goal: (..., A, 3) the goal the DMP followed in the last step (after the goal filter,
            `ControlConfig.goal_filter`, which starts from it), m. In joint space
            (`ControlConfig.space`) x0, v and goal are (..., A, dof): the joints at reset,
            tau dq/dt and the joint goal, rad.
        t: (..., A) seconds since the goal was set (reset or `set_goal`): the goal moves as
            goal + t * goal_velocity.
        qdot: (..., A, dof) the last step's joint velocity command (0 at reset), rad/s: the
            reference of `ControlConfig.accel_max`.
        omega: None (the orientation is free), or where the pose is tracked (..., A, 3) the
            orientation DMP's scaled angular velocity tau omega after the last step, rad.
        orientation0: None, or (..., A, 4) the orientation DMP's start: the end effector's
            unit quaternion (w, x, y, z) at reset.
        goal_orientation: None, or (..., A, 4) the goal orientation (unit quaternions).
    """

    s: jax.Array
    x0: jax.Array
    v: jax.Array
    goal: jax.Array
    t: jax.Array
    qdot: jax.Array
    omega: jax.Array | None = None
    orientation0: jax.Array | None = None
    goal_orientation: jax.Array | None = None


class Command(NamedTuple):
    """One step's command and measurements; shapes (..., A, ...) (the front drops A for
    one arm).

    Attributes:
        qdot: (..., A, dof) joint velocity command, rad/s (m/s prismatic): within the joint
            velocity limits, and such that q + qdot dt stays within the position limits.
        q_target: (..., A, dof) the integrated joint target q + qdot dt for position servos,
            rad.
        x: (..., A, 3) the end effector the command leads to, x + dt v / tau, m.
        v: (..., A, 3) the DMP's scaled velocity after the step, tau J(q) qdot, m; in joint
            space (..., A, dof), tau qdot, rad.
        field: (..., A, 3) the steering term applied in the step.
        clearance: (..., A) smallest signed distance of every link and the end effector to
            the obstacles (and to the other arms' links) at q, m.
        distances: `monitor.Distances` at q: per link its nearest obstacle's distance and
            witness points, the self-collision pairs, the monitor's clearance; None when the
            monitor is off (`monitor_config=None`).
        orientation: None, or where the pose is tracked (..., A, 4) the end effector's unit
            quaternion the command leads to (first-order, as x).
    """

    qdot: jax.Array
    q_target: jax.Array
    x: jax.Array
    v: jax.Array
    field: jax.Array
    clearance: jax.Array
    distances: Distances | None
    orientation: jax.Array | None = None


# --------------------------------------------------------------------------- pure step


def _state(arm, dmp: DMP, q0, goal, base, joint=False, goal_orientation=None
           ) -> ControllerState:
    dtype = q0.dtype
    # The DMP's start: the end effector, or (joint space) the joints themselves.
    x0 = q0 if joint else jnp.stack(controller_kinematics(arm, q0, base).x, axis=-1)
    lead = jnp.broadcast_shapes(x0.shape[:-1], goal.shape[:-1], jnp.shape(dmp.tau),
                                jnp.shape(dmp.alpha))
    if goal_orientation is not None:
        lead = jnp.broadcast_shapes(lead, goal_orientation.shape[:-1])
    vec = lambda u: jnp.broadcast_to(jnp.asarray(u, dtype), (*lead, x0.shape[-1]))  # noqa: E731
    qdot = jnp.zeros((*lead, q0.shape[-1]), dtype)
    pose = () if goal_orientation is None else (
        jnp.zeros((*lead, 3), dtype),
        jnp.broadcast_to(quat_from_matrix(arm.kinematics(q0, base).ee_pose[..., :3, :3]),
                         (*lead, 4)),
        jnp.broadcast_to(jnp.asarray(goal_orientation, dtype), (*lead, 4)))
    return ControllerState(jnp.ones(lead, dtype), vec(x0), vec(0.0), vec(goal),
                           jnp.zeros(lead, dtype), qdot, *pose)


def _step(arm, dmp: DMP, g: Gains, state: ControllerState, q, qd, goal, goal_velocity,
          obs: Obstacles, dt, config: ControlConfig, base, mconfig, measured=None,
          unroll=False, obstacle_velocity=None, odmp: DMP | None = None):
    """The step. `measured` (front only): a traced bool, qd is used where True (one compiled
    function for calls with and without qd). `unroll` (static): the FK's loop over frames
    unrolled (`kinematics.chain_fk`): one robot's step is launch-bound, and the loop ran ~30
    kernels a frame (-15% a step, about twice the compile time)."""
    dtype = q.dtype
    comps = controller_fk(arm, q, base, unroll) if isinstance(arm, Arm) else None
    kin = controller_kinematics(arm, q, base, comps)  # arm_step's own: XLA computes it once
    v, omega = state.v, state.omega
    tracked = state.goal_orientation is not None
    if qd is not None and tracked:  # the measured angular velocity: tau J_w(q) qd
        jw = arm.kinematics(q, base).ee_jacobian[..., 3:, :]
        tau = jnp.broadcast_to(jnp.asarray(dmp.tau, dtype), state.s.shape)[..., None]
        w_meas = tau * jnp.einsum("...kj,...j->...k", jw, qd)
        omega = w_meas if measured is None else jnp.where(measured, w_meas, omega)
    if qd is not None:
        # The DMP's measured velocity: tau J(q) qd, or (joint space) tau qd.
        jqd = qd if config.space == "joint" else jnp.stack(
            jacobian_times(kin.ee_columns, [qd[..., j] for j in range(arm.dof)]), -1)
        tau = jnp.broadcast_to(jnp.asarray(dmp.tau, dtype), state.s.shape)[..., None]
        v_meas = tau * jqd
        v = v_meas if measured is None else jnp.where(measured, v_meas, v)
    goal = jnp.asarray(goal, dtype)
    if goal_velocity is not None:
        goal = goal + state.t[..., None] * jnp.asarray(goal_velocity, dtype)
    if config.goal_filter > 0:  # exact step of g_f' = alpha_g (g - g_f), as the rollout's
        keep = jnp.exp(-config.goal_filter * dt)
        goal = keep * state.goal + (1.0 - keep) * goal
    new, rec = arm_step(arm, dmp, g, ArmState(q, v, state.s, omega), goal, state.x0, obs, base,
                        dt, config, None if comps is None else (comps, None), obstacle_velocity,
                        state.qdot, orientation=(state.goal_orientation, state.orientation0)
                        if tracked else None, odmp=odmp)
    dist = None if mconfig is None else monitor_distances(_Known(arm, kin.capsules), q, obs, base,
                                                    mconfig)
    shape = new.v.shape
    out = ControllerState(new.s, jnp.broadcast_to(state.x0, shape), new.v,
                          jnp.broadcast_to(goal, shape), state.t + dt, rec.qdot, new.omega,
                          state.orientation0, state.goal_orientation)
    return out, Command(rec.qdot, rec.q, rec.x, rec.v, rec.field, rec.clearance, dist,
                        rec.orientation)


class _Known:
    """The arm interface of `monitor.monitor_distances` at capsules computed already (the monitor's
    maths on the step's own FK: one FK a step, not two)."""

    def __init__(self, arm, capsules: Capsule):
        self.self_pairs, self._capsules = arm.self_pairs, capsules

    def kinematics(self, q, base=None) -> ArmKinematics:
        return ArmKinematics(None, None, self._capsules, None, None)


_state_jit = jax.jit(_state, static_argnames=("joint",))
_step_jit = jax.jit(_step, static_argnames=("config", "mconfig"))


def _check_dt(dt):
    if _checks.is_concrete(dt) and not (np.ndim(dt) == 0 and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: expected a positive finite number of seconds, got {dt!r}")


def controller_state(arm, dmp: DMP, q0, goal, base=None,
                     config: ControlConfig = ControlConfig(),
                     goal_orientation=None) -> ControllerState:
    """The state at the start of a motion: phase 1, x0 = FK(q0) (joint space: q0), v = 0,
    goal, t = 0.

    q0: (..., A, dof) joints, rad; goal (..., A, 3), m (joint space, `config.space`:
    (..., A, dof), rad, within the position limits); base None or (..., A, 4, 4);
    goal_orientation: None, or (..., A, 4) quaternions (w, x, y, z): the pose is tracked
    (an orientation DMP from the end effector's orientation at q0; see `rollout`)."""
    q0, base = check_arm_inputs(arm, q0, base)
    dtype = _checks.float_dtype(q0)
    q0 = _checks.as_float_array("q0", q0, dtype)
    goal = _checks.check_finite("goal", _checks.as_float_array("goal", goal, dtype))
    joint = _check_space(arm, dmp, config)
    _checks.check_last_axis("goal", goal, arm.dof if joint else 3)
    if joint:
        _checks.check_joint_goal("goal", arm, goal)
    if goal_orientation is not None:
        orientation_dmp_for(dmp, None, True, arm, config)  # Cartesian space only
        goal_orientation = _checks.unit_quaternion("goal_orientation", goal_orientation, dtype)
    return _state_jit(arm, dmp, q0, goal, base, joint, goal_orientation)


def _check_space(arm, dmp, config) -> bool:
    """Types, and the DMP's dimension against `config.space` (`rollout.check_dmp_dimension`);
    returns whether the controller runs in joint space."""
    if not isinstance(config, ControlConfig):
        raise TypeError("config: expected jaxdmp.ControlConfig")
    if not isinstance(dmp, DMP):
        raise TypeError(f"dmp: expected a jaxdmp.DMP, got {type(dmp).__name__}")
    return check_dmp_dimension(dmp, arm, config)


def controller_step(arm, dmp: DMP, gains: Gains, state: ControllerState, q, qd, goal,
                    goal_velocity, obstacles: Obstacles, dt,
                    config: ControlConfig = ControlConfig(), base=None,
                    monitor_config: MonitorConfig | None = MonitorConfig(),
                    obstacle_velocity=None, orientation_dmp: DMP | None = None):
    """One real-time control step from the measured joints (pure, jitted; see the module).

    Args:
        arm: Arm-like model.
        dmp: the end-effector DMP (dim 3).
        gains: Gains.
        state: ControllerState (`controller_state` at the start).
        q: (..., A, dof) measured joint positions, rad (m prismatic): x = FK(q).
        qd: (..., A, dof) measured joint rates, rad/s: the DMP's v = tau J(q) qd; or None:
            the controller's own v (state.v).
        goal: (..., A, 3) the goal when it was set, m.
        goal_velocity: (..., A, 3) the goal's velocity, m/s, or None (static goal): the DMP
            follows goal + state.t * goal_velocity (through the goal filter, if configured).
        obstacles: Obstacles (..., O).
        dt: step, s (traced: a new dt never recompiles).
        config: ControlConfig (static).
        base: None or (..., A, 4, 4) base poses.
        monitor_config: MonitorConfig of the command's `distances` (static), None for none.
        obstacle_velocity: None (obstacles static), or (..., O, 3) each obstacle's
            translation velocity, m/s: the safety layer's dampers count it (an approaching
            obstacle makes the links retreat); (..., O + B + S, 3): every obstacle index,
            the solids' centre velocities after the capsules'.
        orientation_dmp: where the state tracks the pose (`controller_state(...,
            goal_orientation=...)`), the orientation DMP (as `rollout`'s); None: the
            position DMP's gains without forcing. Measured qd then also drives its
            angular velocity, tau J_w(q) qd.

    Returns:
        (ControllerState after the step, Command).
    """
    if not isinstance(state, ControllerState):
        raise TypeError("state: expected jaxdmp.controller.ControllerState (see controller_state)")
    if not isinstance(gains, Gains):
        raise TypeError("gains: expected jaxdmp.Gains (see jaxdmp.gains)")
    joint = _check_space(arm, dmp, config)
    check_obstacles(obstacles)
    q, base = check_arm_inputs(arm, q, base)
    dtype = _checks.float_dtype(q)
    if qd is not None:
        qd = _checks.check_finite("qd", _checks.as_float_array("qd", qd, dtype))
        if qd.shape != np.shape(q):
            raise ValueError(f"qd: expected the shape of q {np.shape(q)}, got {qd.shape}")
    for name, x in (("goal", goal), ("goal_velocity", goal_velocity)):
        if x is not None:
            _checks.check_last_axis(name, _checks.check_finite(name, _checks.as_array(name, x)),
                                    arm.dof if joint else 3)
    if joint:
        _checks.check_joint_goal("goal", arm, goal)
    _check_dt(dt)
    if obstacle_velocity is not None:
        obstacle_velocity = _checks.check_finite("obstacle_velocity", _checks.as_float_array(
            "obstacle_velocity", obstacle_velocity, dtype))
        n_obs = np.shape(obstacles.mask)[-1]
        n_all = n_obs + solids.total_capacity(obstacles)
        if np.shape(obstacle_velocity)[-2:] not in ((n_obs, 3), (n_all, 3)):
            raise ValueError(f"obstacle_velocity: expected shape (..., {n_obs}, 3) (the "
                             f"capsules) or (..., {n_all}, 3) (every obstacle index), got "
                             f"{tuple(np.shape(obstacle_velocity))}")
    odmp = orientation_dmp_for(dmp, orientation_dmp, state.goal_orientation is not None, arm,
                               config)
    return _step_jit(arm, dmp, gains, state, jnp.asarray(q, dtype), qd, goal, goal_velocity,
                     obstacles, dt, config, base, monitor_config,
                     obstacle_velocity=obstacle_velocity, odmp=odmp)


# --------------------------------------------------------------------------- front


def _front(arm, dmp, g, packed, state, goal, goal_velocity, obs, base, ov, *, config,
           mconfig, squeeze, odmp=None):
    """The front's compiled step: q, qd, dt and the qd flag in one (A, 2 dof + 2) array (one
    transfer), the command's arrays out (the arm axis dropped for one arm)."""
    dof = arm.dof
    q, qd = packed[:, :dof], packed[:, dof:2 * dof]
    dt, measured = packed[0, 2 * dof], packed[0, 2 * dof + 1] > 0
    new, cmd = _step(arm, dmp, g, state, q, qd, goal, goal_velocity, obs, dt, config, base,
                     mconfig, measured, unroll=True, obstacle_velocity=ov, odmp=odmp)
    if squeeze:
        cmd = jax.tree.map(lambda u: u[0], cmd)
    return new, cmd


def _front_packed(*args, **kwargs):
    """`_front` with its outputs packed: the state less x0 (an input, unchanged) and the
    command as one flat array, copied to the host once and split there (every returned
    array costs ~1.5 us a call; 5 instead of 18)."""
    new, cmd = _front(*args, **kwargs)
    flat = jnp.concatenate([u.reshape(-1) for u in jax.tree.leaves(cmd)])
    return (new.s, new.v, new.goal, new.t, new.qdot, new.omega), flat


class Controller:
    """A stateful real-time front for one arm (or A arms sharing a scene).

    Holds the controller's state on the device and a `Monitor` whose fixed-capacity obstacle
    buffer it shares (add / move / remove never recompile; the capacity doubles, with one
    recompile, when exceeded). One compiled step per (arm, capacity, config): a new scene,
    goal, dt or obstacle set never recompiles. `step` returns host NumPy arrays. For the
    lowest latency call `jaxdmp.synchronous_dispatch()` first (see there).

    Args:
        arm: the model (a compile-time constant).
        dmp: the end-effector DMP (a compile-time constant).
        gains: the Gains (compile-time constants).
        capacity: obstacle slots.
        config: ControlConfig.
        n_arms: as `Monitor`.
        bases: as `Monitor`.
        box_capacity: box slots (`add_box`; 0: the block is added, with one recompile, by
            the first box).
        superquadric_capacity: superquadric slots (`add_superquadric`; 0 as for boxes).
        monitor_config: what `Command.distances` holds (a MonitorConfig), None for nothing
            (a cheaper step).
        spheres: every obstacle is a sphere (`add_capsule` then refuses a != b): the link
            distances use the point-segment kernels (faster).
        dt: default step, s, for `step`.
        dtype: float32 (default) or float64.

    Example:
        ```python
        ctl = Controller(jaxdmp.kinova_gen3_arm(), dmp, jaxdmp.gains(), dt=0.01)
        ctl.add_sphere([0.4, 0.0, 0.5], 0.05)
        ctl.reset(q0, goal)
        cmd = ctl.step(q_measured, qd_measured)   # cmd.q_target -> position servos
        ```
    """

    def __init__(self, arm, dmp: DMP, gains: Gains, capacity: int = 64,
                 config: ControlConfig = ControlConfig(), n_arms: int = 1, bases=None,
                 monitor_config: MonitorConfig | None = MonitorConfig(), spheres: bool = False,
                 dt: float | None = None, dtype=np.float32,
                 orientation_dmp: DMP | None = None, box_capacity: int = 0,
                 superquadric_capacity: int = 0):
        self._joint = _check_space(arm, dmp, config)
        if not isinstance(gains, Gains):
            raise TypeError("gains: expected jaxdmp.Gains (see jaxdmp.gains)")
        self.arm, self.config, self.spheres = arm, config, bool(spheres)
        self.dtype = np.dtype(dtype)
        cast = lambda t: jax.tree.map(lambda u: np.asarray(u, self.dtype)  # noqa: E731
                                      if np.issubdtype(np.asarray(u).dtype, np.floating)
                                      else np.asarray(u), t)
        self.dmp, self.gains = cast(dmp), cast(gains)
        self.monitor = Monitor(arm, capacity, n_arms, bases, monitor_config or MonitorConfig(),
                               self.dtype, box_capacity, superquadric_capacity)
        self.n_arms, self._squeeze = n_arms, n_arms == 1
        self._q_shape = (arm.dof,) if self._squeeze else (n_arms, arm.dof)
        self._dim = arm.dof if self._joint else 3  # the DMP's (and the goal's) dimension
        self._goal_shape = (self._dim,) if self._squeeze else (n_arms, self._dim)
        self.dt = None if dt is None else self._valid_dt(dt)
        # The largest stable dt (`dmp.check_stable`), computed once.
        k, d, tau = (np.asarray(a, np.float64) for a in (dmp.K, dmp.D, dmp.tau))
        self._dt_max = float(np.min(tau)) / max(float(np.max(np.sqrt(np.maximum(k, 0.0)))),
                                                float(np.max(d)), 1e-300)
        # The orientation DMP of a reset with a goal orientation (`rollout`'s default: the
        # position DMP's gains without forcing), a compile-time constant as the DMP.
        odmp = None if self._joint and orientation_dmp is None else orientation_dmp_for(
            dmp, orientation_dmp, True, arm, config)  # (refuses one in joint space)
        self._odmp = None if odmp is None else cast(odmp)
        front = functools.partial(_front, arm, self.dmp, self.gains, config=config,
                                  mconfig=monitor_config, squeeze=self._squeeze,
                                  odmp=self._odmp)
        self._shapes = functools.partial(jax.eval_shape, front)
        self._fn = jax.jit(functools.partial(_front_packed, *front.args, **front.keywords))
        self._layout = None  # the command's (treedef, [(start, stop, shape)]), at first step
        self._state_fn = jax.jit(functools.partial(_state, arm, self.dmp, joint=self._joint))
        self._state = self._goal = self._goal_velocity = None
        self._obs_key = self._obs = None
        self._ov = np.zeros((self.monitor.capacity, 3), self.dtype)  # obstacle velocities
        self._solid_ov = {}  # kind -> (K, 3) the solids' centre velocities
        self._ov_dev = None

    # ------------------------------------------------------------ obstacles (the Monitor's)
    @property
    def capacity(self) -> int:
        return self.monitor.capacity

    @property
    def obstacles(self) -> Obstacles:
        return self.monitor.obstacles

    def add_capsule(self, a, b, radius, velocity=None) -> int:
        """Adds a capsule obstacle (endpoints (3,), radius, m; optionally its translation
        velocity (3,), m/s, default 0); returns its handle."""
        if self.spheres and not np.array_equal(np.asarray(a), np.asarray(b)):
            raise ValueError("a, b: this Controller was built with spheres=True; a capsule "
                             "needs a == b")
        v = self._velocity_arg(velocity)
        handle = self.monitor.add_capsule(a, b, radius)
        self._set_velocity(handle, v)
        return handle

    def add_sphere(self, center, radius, velocity=None) -> int:
        """Adds a sphere obstacle (optionally moving at `velocity` (3,), m/s); returns its
        handle."""
        v = self._velocity_arg(velocity)
        handle = self.monitor.add_sphere(center, radius)
        self._set_velocity(handle, v)
        return handle

    def move(self, handle: int, a, b=None, velocity=None):
        """Moves obstacle `handle` to endpoints (a, b) (a sphere: centre a); `velocity` (3,),
        m/s: its translation velocity from now on (None: unchanged). The safety layer's
        dampers count an obstacle's velocity: a tracked obstacle that approaches makes the
        links retreat before it is close."""
        if self.spheres and b is not None and not np.array_equal(np.asarray(a), np.asarray(b)):
            raise ValueError("a, b: this Controller was built with spheres=True; a == b")
        v = None if velocity is None else self._velocity_arg(velocity)
        self.monitor.move(handle, a, b)
        if v is not None:
            self._set_velocity(handle, v)

    def add_obstacles(self, obstacles: Obstacles, velocity=None) -> np.ndarray:
        """Adds every unmasked capsule of an (O,) Obstacles set (e.g. a camera frame's
        `point_clouds.voxel_spheres(...).obstacles`; with spheres=True, spheres only), all
        moving at `velocity` (3,), m/s (default 0); returns their handles (K,)."""
        if self.spheres and not np.array_equal(np.asarray(obstacles.capsules.a),
                                               np.asarray(obstacles.capsules.b)):
            raise ValueError("obstacles: this Controller was built with spheres=True; every "
                             "capsule needs a == b")
        v = self._velocity_arg(velocity)
        handles = self.monitor.add_obstacles(obstacles)
        self._set_velocity(handles, v)
        return handles

    def remove(self, handle):
        """Removes obstacle `handle` (or an array of handles)."""
        self.monitor.remove(handle)
        self._set_velocity(handle, np.zeros(3, self.dtype))

    def add_box(self, center, half_extents, rotation=None, velocity=None) -> int:
        """Adds an oriented box (`Monitor.add_box`), optionally moving at `velocity` (3,),
        m/s (its centre's; the safety layer's dampers count it); returns its box handle."""
        v = self._velocity_arg(velocity)
        handle = self.monitor.add_box(center, half_extents, rotation)
        self._set_solid_velocity(solids.BOX, handle, v)
        return handle

    def move_box(self, handle: int, center, rotation=None, velocity=None):
        """Moves box `handle` (`Monitor.move_box`); `velocity` (3,): its centre's velocity
        from now on (None: unchanged)."""
        v = None if velocity is None else self._velocity_arg(velocity)
        self.monitor.move_box(handle, center, rotation)
        if v is not None:
            self._set_solid_velocity(solids.BOX, handle, v)

    def remove_box(self, handle: int):
        """Removes box `handle`."""
        self.monitor.remove_box(handle)
        self._set_solid_velocity(solids.BOX, handle, np.zeros(3, self.dtype))

    def add_superquadric(self, center, semi_axes, exponents=(1.0, 1.0), rotation=None,
                         velocity=None) -> int:
        """Adds a superquadric (an ellipsoid by default, `Monitor.add_superquadric`),
        optionally moving at `velocity` (3,), m/s; returns its superquadric handle."""
        v = self._velocity_arg(velocity)
        handle = self.monitor.add_superquadric(center, semi_axes, exponents, rotation)
        self._set_solid_velocity(solids.SUPERQUADRIC, handle, v)
        return handle

    def move_superquadric(self, handle: int, center, rotation=None, velocity=None):
        """Moves superquadric `handle` (`Monitor.move_superquadric`); `velocity` as
        `move_box`'s."""
        v = None if velocity is None else self._velocity_arg(velocity)
        self.monitor.move_superquadric(handle, center, rotation)
        if v is not None:
            self._set_solid_velocity(solids.SUPERQUADRIC, handle, v)

    def remove_superquadric(self, handle: int):
        """Removes superquadric `handle`."""
        self.monitor.remove_superquadric(handle)
        self._set_solid_velocity(solids.SUPERQUADRIC, handle, np.zeros(3, self.dtype))

    def _set_solid_velocity(self, kind, handle, v):
        cap = self.monitor._solids[kind][-1].shape[0]
        old = self._solid_ov.get(kind, np.zeros((0, 3), self.dtype))
        if old.shape[0] < cap:
            old = np.concatenate([old, np.zeros((cap - old.shape[0], 3), self.dtype)])
        old[handle] = v
        self._solid_ov[kind] = old
        self._ov_dev = None

    def _velocity_arg(self, velocity):
        if velocity is None:
            return np.zeros(3, self.dtype)
        return self._vector("velocity", velocity, (3,))

    def _grow_velocities(self):
        """The velocity buffer at the monitor's capacity (it doubles when exceeded)."""
        cap = self.monitor.capacity
        if self._ov.shape[0] < cap:
            self._ov = np.concatenate([self._ov, np.zeros((cap - self._ov.shape[0], 3),
                                                          self.dtype)])
            self._ov_dev = None

    def _set_velocity(self, handle, v):
        self._grow_velocities()
        self._ov[handle] = v
        self._ov_dev = None  # uploaded at the next step

    def set_base(self, pose, arm: int = 0):
        """Sets the (4, 4) base pose of arm `arm`."""
        self.monitor.set_base(pose, arm)

    def _world(self):
        dev = self.monitor._device_state()  # uploaded once per change of the buffer
        if dev is not self._obs_key:
            obs, base = dev
            self._obs_key = dev
            self._obs = (dataclasses.replace(obs, spheres=self.spheres), base)
        self._grow_velocities()
        if self._ov_dev is None:
            ov = self._ov
            moving = [k for k, v in self._solid_ov.items() if np.any(v)]
            if moving:  # every obstacle index: the capsules', then each solid block's
                obs = self._obs[0]
                parts = [ov]
                for kind in solids.KINDS:
                    cap = solids.capacity(obs, kind)
                    v = self._solid_ov.get(kind, np.zeros((0, 3), self.dtype))[:cap]
                    parts.append(np.concatenate([v, np.zeros((cap - v.shape[0], 3),
                                                             self.dtype)]))
                ov = np.concatenate(parts)
            self._ov_dev = jax.device_put(ov)
        return (*self._obs, self._ov_dev)

    # ------------------------------------------------------------ state
    def _vector(self, name, x, shape):
        x = np.asarray(_checks.as_array(name, x), self.dtype)
        if x.shape != shape:
            raise ValueError(f"{name}: expected shape {shape}, got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name}: values must be finite (found NaN or inf)")
        return x

    def _valid_dt(self, dt):
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            raise ValueError(f"dt: expected a positive finite number of seconds, got {dt!r}") \
                from None
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: expected a positive finite number of seconds, got {dt!r}")
        return dt

    def _goal_arg(self, name, goal):
        goal = self._vector(name, goal, self._goal_shape).reshape(self.n_arms, self._dim)
        if self._joint:
            _checks.check_joint_goal(name, self.arm, goal)
        return goal

    def reset(self, q0, goal, goal_velocity=None, goal_orientation=None):
        """Starts a motion at joints q0 ((dof,) or (A, dof), rad) toward goal ((3,) or
        (A, 3), m; in joint space (dof,) or (A, dof), rad): phase 1, x0 = FK(q0) (joint
        space: q0), v = 0. goal_orientation: None (the orientation is free), or (4,) /
        (A, 4) quaternions (w, x, y, z): the pose is tracked until the next reset (one more
        compile, the first time)."""
        q0 = self._vector("q0", q0, self._q_shape).reshape(self.n_arms, self.arm.dof)
        goal = self._goal_arg("goal", goal)
        go = None if goal_orientation is None else self._orientation_arg(goal_orientation)
        base = self._world()[1]
        self._state = self._state_fn(q0, goal, base, goal_orientation=go)
        self.set_goal(goal if not self._squeeze else goal[0], goal_velocity)

    def _orientation_arg(self, goal_orientation):
        if self._joint:
            raise ValueError("goal_orientation: the pose is tracked in Cartesian space (a "
                             "joint-space DMP sets the orientation itself)")
        shape = (4,) if self._squeeze else (self.n_arms, 4)
        go = self._vector("goal_orientation", goal_orientation, shape).reshape(self.n_arms, 4)
        return np.asarray(_checks.unit_quaternion("goal_orientation", go, self.dtype))

    def set_goal(self, goal, goal_velocity=None, goal_orientation=None):
        """A new goal (m), moving at goal_velocity (m/s, default 0) from now on. The phase and
        x0 are kept (goal switching); the goal filter, if configured, starts from the goal
        followed so far. goal_orientation: a new goal orientation where the pose is tracked
        (since `reset`), None to keep it."""
        if self._state is None:
            raise RuntimeError("call reset(q0, goal) before set_goal")
        if goal_orientation is not None:
            if self._state.goal_orientation is None:
                raise ValueError("goal_orientation: reset(q0, goal, goal_orientation=...) "
                                 "starts tracking the pose")
            self._state = self._state._replace(goal_orientation=jax.device_put(
                self._orientation_arg(goal_orientation)))
        goal = self._goal_arg("goal", goal)
        gv = (np.zeros_like(goal) if goal_velocity is None else self._vector(
            "goal_velocity", goal_velocity, self._goal_shape).reshape(self.n_arms, self._dim))
        self._goal, self._goal_velocity = jax.device_put((goal, gv))
        # Device arrays throughout: a NumPy leaf would be another signature of the step.
        self._state = self._state._replace(t=jax.device_put(
            np.zeros(np.shape(self._state.t), self.dtype)))

    @property
    def state(self) -> ControllerState | None:
        """The controller's state ((A, ...) arrays), None before `reset`. Assignable (to
        restore a saved state; shapes and dtype as `reset` makes them)."""
        return self._state

    @state.setter
    def state(self, state: ControllerState):
        if self._state is None:
            raise RuntimeError("call reset(q0, goal) before setting the state")
        if not isinstance(state, ControllerState):
            raise TypeError("state: expected jaxdmp.controller.ControllerState")
        for name, new, old in zip(state._fields, state, self._state):
            if new is None or old is None:  # the pose fields: tracked or not, as at reset
                if (new is None) != (old is None):
                    raise ValueError(f"state.{name}: expected "
                                     f"{'None' if old is None else 'an array'} (the pose is "
                                     f"tracked or not as at reset)")
                continue
            kind = np.dtype(getattr(new, "dtype", np.asarray(new).dtype))
            if np.shape(new) != np.shape(old) or kind != self.dtype:
                raise ValueError(f"state.{name}: expected {self.dtype} {np.shape(old)}, got "
                                 f"{kind} {np.shape(new)}")
        self._state = jax.device_put(state)

    # ------------------------------------------------------------ step
    def step(self, q, qd=None, dt=None) -> Command:
        """One control step from the measured joints q ((dof,) or (A, dof), rad) and
        optionally rates qd (same shape, rad/s); dt, s (default: the constructor's).
        Returns the Command as host NumPy arrays."""
        if self._state is None:
            raise RuntimeError("call reset(q0, goal) before step")
        dof, shape = self.arm.dof, self._q_shape
        dt = self.dt if dt is None else self._valid_dt(dt)
        if dt is None:
            raise ValueError("dt: no step given (pass dt, or dt= to the Controller)")
        if not dt < self._dt_max:
            raise ValueError(f"dt = {dt} s is too large for this DMP: dt * max(sqrt(K), D) / "
                             f"tau must be < 1 (dt < {self._dt_max:.4g} s)")
        packed = np.empty((self.n_arms, 2 * dof + 2), self.dtype)
        packed[:, :dof] = self._vector("q", q, shape)
        packed[:, dof:2 * dof] = 0.0 if qd is None else self._vector("qd", qd, shape)
        packed[:, 2 * dof] = dt
        packed[:, 2 * dof + 1] = qd is not None
        obs, base, ov = self._world()
        args = (packed, self._state, self._goal, self._goal_velocity, obs, base, ov)
        if self._layout is None:
            self._layout = _layout(self._shapes(*args)[1])
        (s, v, goal, t, qdot, omega), flat = self._fn(*args)
        self._state = self._state._replace(s=s, v=v, goal=goal, t=t, qdot=qdot, omega=omega)
        treedef, parts = self._layout
        flat = np.array(flat)  # a copy (~0.3 us): writable arrays, independent of the device
        return jax.tree.unflatten(treedef, [flat[i:j].reshape(shape) for i, j, shape in parts])


def _layout(cmd_shapes):
    """(treedef, [(start, stop, shape)]) of the command's leaves in `_front_packed`'s flat
    array."""
    leaves, treedef = jax.tree.flatten(cmd_shapes)
    parts, start = [], 0
    for leaf in leaves:
        size = int(np.prod(leaf.shape))
        parts.append((start, start + size, leaf.shape))
        start += size
    return treedef, parts
