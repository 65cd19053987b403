"""Rollouts: the control step as one `lax.scan` over time for a batch of scenarios.

A Scenario holds what the world does (start, goal and its motion, obstacles and their
motion); Gains and the DMP hold what the controller does. Both are pytrees, so a rollout is
differentiable with respect to every array in them (gamma, beta, K, D, forcing weights, the
obstacles' positions, ...) and batched over any leading dimensions.

Arrays come back time-major, (steps, ...), as `lax.scan` stacks them.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks, solids
from jaxdmp._vec import split, stack
from jaxdmp.arm import Arm
from jaxdmp.control import (
    ArmState,
    ControlConfig,
    Gains,
    arm_step,
    fk_and_sphere_selection,
    obstacle_components,
    point_step_components,
)
from jaxdmp.dmp import DMP, as_dmp, check_stable
from jaxdmp.geometry import Capsule
from jaxdmp.monitor import check_arm_inputs
from jaxdmp.orientation import quat_from_matrix
from jaxdmp.world import Obstacles, check_obstacles, nonempty_obstacles

__all__ = ["Scenario", "Trajectory", "rollout", "scenario"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Scenario:
    """One world per batch entry.

    Attributes:
        start: (..., A, dof) initial joint positions of A arms, rad; or (..., 3) the start of a
            free Cartesian point, m.
        goal: (..., A, 3) (arms) or (..., 3) (point) goal at t = 0, m; in joint space
            (`ControlConfig.space`) (..., A, dof), rad.
        goal_velocity: same shape as goal, m/s: the goal moves as g(t) = goal + t * velocity.
        obstacles: Obstacles (..., O).
        obstacle_velocity: (..., O, 3), m/s: every obstacle translates at this velocity; None
            for a static world (the fast path: obstacle terms are computed once, not per
            step).
        base: (..., A, 4, 4) base poses of the arms, or None for each arm's own.
        goal_orientation: None (the end effector's orientation is free), or (..., A, 4)
            unit quaternions (w, x, y, z), world frame: the pose is tracked (an orientation
            DMP beside the position DMP, one 6-D damped least squares;
            `ControlConfig.orientation_weight`).
    """

    start: jax.Array
    goal: jax.Array
    goal_velocity: jax.Array
    obstacles: Obstacles
    obstacle_velocity: jax.Array | None
    base: jax.Array | None = None
    goal_orientation: jax.Array | None = None


def scenario(start, goal, obstacles: Obstacles, goal_velocity=None, obstacle_velocity=None,
             base=None, goal_orientation=None) -> Scenario:
    """A validated Scenario; the goal velocity defaults to zero, the obstacle velocity to None
    (a static world).

    Args:
        start: (..., A, dof) joint positions (arms) or (..., 3) a free point's start, m.
        goal: (..., [A,] 3) goal at t = 0, m; or, for a joint-space DMP
            (`ControlConfig(space="joint")`), (..., A, dof) joint positions, rad.
        obstacles: Obstacles (..., O) (O = 0: an empty world).
        goal_velocity: optional, goal's shape, m/s.
        obstacle_velocity: optional (..., O, 3), m/s.
        base: optional (..., A, 4, 4) arm base poses.
        goal_orientation: optional (..., A, 4) quaternions (w, x, y, z) of the end
            effectors' goal orientation (normalised here): the pose is tracked.
    """
    check_obstacles(obstacles)
    dtype = _checks.float_dtype(_checks.as_array("start", start), _checks.as_array("goal", goal))
    start = _checks.check_finite("start", _checks.as_float_array("start", start, dtype))
    goal = _checks.check_finite("goal", _checks.as_float_array("goal", goal, dtype))
    if start.ndim == 0:
        raise ValueError("start: expected (..., 3) or (..., A, dof), got a scalar")
    if not (start.ndim >= 2 and goal.ndim >= 1 and goal.shape[-1] == start.shape[-1]):
        _checks.check_last_axis("goal", goal, 3)  # else a joint-space goal (..., A, dof)
    gv = jnp.zeros_like(goal) if goal_velocity is None else _checks.check_finite(
        "goal_velocity", _checks.as_float_array("goal_velocity", goal_velocity, dtype))
    if np.shape(gv) != np.shape(goal):
        raise ValueError(f"goal_velocity: expected shape {np.shape(goal)}, got {np.shape(gv)}")
    n_obs = obstacles.mask.shape[-1]
    ov = None  # a static world: the rollout keeps the obstacles out of the time loop
    if obstacle_velocity is not None:
        ov = _checks.check_finite("obstacle_velocity", _checks.as_float_array(
            "obstacle_velocity", obstacle_velocity, dtype))
        if np.ndim(ov) < 2 or np.shape(ov)[-2:] != (n_obs, 3):
            raise ValueError(f"obstacle_velocity: expected (..., {n_obs}, 3), got "
                             f"{np.shape(ov)}")
    if base is not None:
        base = _checks.check_finite("base", _checks.as_float_array("base", base, dtype))
        _checks.check_shape("base", base, (..., 4, 4))
    if goal_orientation is not None:
        if start.ndim < 2:
            raise ValueError("goal_orientation: needs an arm's start (..., A, dof); a free "
                             "point has no orientation")
        goal_orientation = _checks.unit_quaternion("goal_orientation", goal_orientation, dtype)
    return Scenario(start, goal, gv, obstacles, ov, base, goal_orientation)


class Trajectory(NamedTuple):
    """A rollout, time-major.

    Attributes:
        x: (T, ..., [A,] 3) controlled point (end effector) after each step, m.
        v: (T, ..., [A,] 3) scaled DMP velocity (tau dx/dt), m; in joint space
            (`ControlConfig.space`) (T, ..., A, dof), tau dq/dt, rad.
        q, qdot: (T, ..., A, dof) joints and joint rates (None for a free point).
        field: (T, ..., [A,] 3) steering term applied at each step.
        clearance: (T, ..., [A]) smallest signed distance to any obstacle before each step
            (every link and the other arms for an arm; the point otherwise), m.
        goal: (T, ..., [A,] 3) the goal the DMP followed during each step (after the goal
            filter, if one is configured), m; in joint space (T, ..., A, dof), rad.
        orientation: None, or where the pose is tracked (`Scenario.goal_orientation`)
            (T, ..., A, 4): the end effector's unit quaternion (w, x, y, z) after each step.
        nearest_link: (T, ..., A) int32, the link nearest to an obstacle or another arm
            before each step (None for a point).
        nearest_obstacle: (T, ..., [A]) int32, what it (or the point) was nearest to: an
            obstacle index in [0, O), O + a L + l for link l of arm a, -1 for nothing.
    """

    x: jax.Array
    v: jax.Array
    q: jax.Array | None
    qdot: jax.Array | None
    field: jax.Array
    clearance: jax.Array
    goal: jax.Array
    orientation: jax.Array | None = None
    nearest_link: jax.Array | None = None
    nearest_obstacle: jax.Array | None = None


def _moved(obs: Obstacles, velocity, t) -> Obstacles:
    shift = velocity * t
    c = obs.capsules
    return dataclasses.replace(obs, capsules=Capsule(c.a + shift, c.b + shift, c.radius))


def _truncated(carry, cut):
    """The scan carry, a constant for reverse mode where `cut` (truncated backpropagation);
    unchanged where cut is None."""
    if cut is None:
        return carry
    return jax.tree.map(lambda c: jnp.where(cut, jax.lax.stop_gradient(c), c), carry)


def _phase0(dmp: DMP, dtype):
    """The initial phase s = 1 at the shape of tau and alpha alone: the phase depends on
    nothing else, so the forcing term's basis functions are evaluated once per step for the
    batch, not once per scene (with a scalar tau: 1 instead of 8192 times)."""
    return jnp.ones(jnp.broadcast_shapes(jnp.shape(dmp.tau), jnp.shape(dmp.alpha)), dtype)


def rollout_kernel(arm, dmp: DMP, g: Gains, sc: Scenario, steps: int, dt, config: ControlConfig,
                   goal_traj, obstacle_traj, window: int | None = None, odmp: DMP | None = None):
    """The rollout (`rollout`'s docstring). window: None, or (static) truncated
    backpropagation: the state entering every step k * window (k >= 1) is a constant for the
    gradient, so each window's loss terms are differentiated through that window only (the
    forward values are unchanged)."""
    dtype = sc.goal.dtype
    obs = dataclasses.replace(sc.obstacles, capsules=jax.tree.map(
        lambda v: jnp.asarray(v, dtype), sc.obstacles.capsules))
    times = jnp.arange(steps, dtype=dtype) * dt
    ov_traj = None
    if obstacle_traj is not None and arm is not None:
        # The obstacles' velocities for the safety layer: forward differences of the capsule
        # midpoints and the solids' centres (a translation; the last step repeats the one
        # before it), in obstacle index order.
        mid = [0.5 * (obstacle_traj.capsules.a + obstacle_traj.capsules.b)]
        mid += [getattr(obstacle_traj, k.plural).center for k in solids.present(obstacle_traj)]
        lead = jnp.broadcast_shapes(*(m.shape[:-2] for m in mid))
        mid = jnp.concatenate([jnp.broadcast_to(m, (*lead, *m.shape[-2:])) for m in mid], -2)
        step_v = jnp.diff(mid, axis=0) / dt
        ov_traj = jnp.concatenate([step_v, step_v[-1:]], axis=0) if steps > 1 \
            else jnp.zeros_like(mid)
    xs = {"t": times, "goal": goal_traj, "obs": obstacle_traj, "ov": ov_traj,
          "cut": None if window is None else ((jnp.arange(steps) % window == 0)
                                             & (jnp.arange(steps) > 0))}
    keep = jnp.exp(-config.goal_filter * dt) if config.goal_filter > 0 else 0.0
    if arm is None:
        return _point_rollout(dmp, g, sc, obs, xs, steps, dt, config, keep)

    # The DMP's start: the end effector at the start, or (joint space) the joints.
    pose0 = None if config.space == "joint" else arm.kinematics(sc.start, sc.base).ee_pose
    x0 = sc.start if pose0 is None else pose0[..., :3, 3]
    dim = x0.shape[-1]
    lead = jnp.broadcast_shapes(x0.shape[:-1], sc.goal.shape[:-1], jnp.shape(dmp.tau))
    orientation = None
    omega0 = None
    if sc.goal_orientation is not None:  # the pose is tracked: goal and start orientations
        lead = jnp.broadcast_shapes(lead, sc.goal_orientation.shape[:-1])
        start_o = quat_from_matrix(pose0[..., :3, :3])
        orientation = tuple(jnp.broadcast_to(u, (*lead, 4)) for u in (
            jnp.asarray(sc.goal_orientation, dtype), start_o))
        omega0 = jnp.zeros((*lead, 3), dtype)
    init = ArmState(jnp.broadcast_to(sc.start, (*lead, sc.start.shape[-1])),
                    jnp.zeros((*lead, dim), dtype), _phase0(dmp, dtype), omega0)
    x0 = jnp.broadcast_to(x0, (*lead, dim))
    goal0 = sc.goal if goal_traj is None else goal_traj[0]

    def body(carry, inp):
        state, g_f = _truncated(carry, inp["cut"])
        t = inp["t"]
        goal = sc.goal + t * sc.goal_velocity if inp["goal"] is None else inp["goal"]
        # Exact step of the first-order goal filter (keep = 0: the goal itself).
        goal = keep * g_f + (1.0 - keep) * goal
        ov = inp["ov"]
        if inp["obs"] is not None:
            world = inp["obs"]
        elif sc.obstacle_velocity is None:
            world = obs  # loop-invariant: XLA hoists everything that depends only on it
        else:
            world = _moved(obs, sc.obstacle_velocity, t)
            ov = sc.obstacle_velocity
        if remat_split:
            step = jax.checkpoint(lambda st, gl, wd, pre, ov: arm_step(
                arm, dmp, g, st, gl, x0, wd, sc.base, dt, config, pre, ov,
                orientation=orientation, odmp=odmp), prevent_cse=False)
            new, rec = step(state, goal, world,
                            fk_and_sphere_selection(arm, state.q, world, sc.base, config), ov)
        else:
            new, rec = arm_step(arm, dmp, g, state, goal, x0, world, sc.base, dt, config,
                                obstacle_velocity=ov, orientation=orientation, odmp=odmp)
        return (new, goal), (rec, jnp.broadcast_to(goal, rec.v.shape))

    # With remat, the FK and the nearest-sphere selection stay outside the recomputed part
    # of the step: its inputs (saved per step) carry their results, so the backward pass
    # recomputes neither (the FK's own derivative rule keeps what it needs; gradient -5%).
    remat_split = config.remat and isinstance(arm, Arm)
    if config.remat and not remat_split:
        # prevent_cse=False: safe inside scan (JAX docs), and it keeps the forward pass free
        # of the optimisation barriers that made it 1.5x slower.
        body = jax.checkpoint(body, prevent_cse=False)
    _, (rec, goals) = jax.lax.scan(body, (init, jnp.broadcast_to(goal0, init.v.shape)), xs,
                                   length=steps)
    return Trajectory(rec.x, rec.v, rec.q, rec.qdot, rec.field, rec.clearance, goals,
                      rec.orientation, rec.nearest_link, rec.nearest_obstacle)


def _point_rollout(dmp, g, sc, obs, xs, steps, dt, config, keep):
    """The free-point rollout, carried as component arrays (x, y, z apart): XLA on CPU runs
    (..., 3)-shaped element-wise work several times slower; outputs are stacked once."""
    dtype = sc.goal.dtype
    lead = jnp.broadcast_shapes(sc.start.shape[:-1], sc.goal.shape[:-1], jnp.shape(dmp.tau))
    split_lead = lambda v: tuple(jnp.broadcast_to(v, (*lead, 3))[..., i] for i in range(3))  # noqa: E731
    x0 = split_lead(sc.start)
    zeros = tuple(jnp.zeros(lead, dtype) for _ in range(3))
    init = (x0, zeros, _phase0(dmp, dtype))
    goal0 = split_lead(sc.goal if xs["goal"] is None else xs["goal"][0])
    world0 = obstacle_components(obs, dtype)  # static: computed once, outside the loop
    vel = None if sc.obstacle_velocity is None else split(sc.obstacle_velocity)
    gvel = split_lead(sc.goal_velocity)
    goal_c = split_lead(sc.goal)

    def body(carry, inp):
        state, g_f = _truncated(carry, inp["cut"])
        t = inp["t"]
        goal = (tuple(goal_c[i] + t * gvel[i] for i in range(3)) if inp["goal"] is None
                else split_lead(inp["goal"]))
        goal = tuple(keep * g_f[i] + (1.0 - keep) * goal[i] for i in range(3))
        if inp["obs"] is not None:
            world = obstacle_components(inp["obs"], dtype)
        elif vel is None:
            world = world0
        else:
            a, d, inv_dd, r, mask, blocks = world0
            world = (tuple(a[i] + t * vel[i] for i in range(3)), d, inv_dd, r, mask, blocks)
        x, v, s, (field, clear, near) = point_step_components(dmp, g, state, goal, x0, world,
                                                              dt, config)
        return ((x, v, s), goal), (x, v, field, clear, goal, near)

    if config.remat:
        # prevent_cse=False: safe inside scan (JAX docs), and it keeps the forward pass free
        # of the optimisation barriers that made it 1.5x slower.
        body = jax.checkpoint(body, prevent_cse=False)
    _, (x, v, field, clear, goals, near) = jax.lax.scan(body, (init, goal0), xs, length=steps)
    return Trajectory(stack(x), stack(v), None, None, stack(field), clear, stack(goals),
                      nearest_obstacle=near)



_rollout_jit = jax.jit(rollout_kernel, static_argnames=("steps", "config", "window"))


def orientation_dmp_for(dmp: DMP, odmp, tracked: bool, arm, config) -> DMP | None:
    """The orientation DMP of a rollout that tracks the pose (None otherwise): `odmp`, or
    the position DMP's gains and basis with zero forcing weights (a spring-damper in the
    rotation's tangent space). Checked: dim 3, Cartesian space, the position DMP's tau and
    alpha (one phase drives both). `tracked`: a goal orientation is given."""
    if not tracked:
        if odmp is not None:
            raise ValueError("orientation_dmp: given, but there is no goal_orientation")
        return None
    if arm is None or _joint(arm, config):
        raise ValueError("goal_orientation: the pose is tracked for an arm in Cartesian "
                         "space (a joint-space DMP sets the orientation itself)")
    if odmp is None:
        return dataclasses.replace(dmp, weights=jnp.zeros_like(dmp.weights))
    if not isinstance(odmp, DMP) or odmp.dim != 3:
        raise ValueError("orientation_dmp: expected a jaxdmp.DMP of dimension 3 (see "
                         "jaxdmp.orientation)")
    as_dmp(odmp, None)
    for name in ("tau", "alpha"):
        a, b = getattr(dmp, name), getattr(odmp, name)
        if _checks.is_concrete(a) and _checks.is_concrete(b) and not np.allclose(
                np.asarray(a), np.asarray(b), rtol=1e-6, atol=0.0):
            raise ValueError(f"orientation_dmp: its {name} must be the position DMP's (one "
                             f"phase drives both)")
    return odmp


def check_gains(g) -> None:
    if not isinstance(g, Gains):
        raise TypeError(f"gains: expected jaxdmp.Gains (see jaxdmp.gains), got "
                        f"{type(g).__name__}")
    for f in dataclasses.fields(Gains):
        _checks.check_finite(f"gains.{f.name}", _checks.as_array(f"gains.{f.name}",
                                                                 getattr(g, f.name)))


def _joint(arm, config) -> bool:
    """A rollout of an arm in joint space (`ControlConfig.space`)."""
    return arm is not None and getattr(config, "space", "cartesian") == "joint"


def _dmp_dim(arm, config) -> int:
    """The DMP's dimension a rollout of `arm` under `config` needs: 3 (a point, or an end
    effector), or the arm's dof in joint space."""
    return int(arm.dof) if _joint(arm, config) else 3


def check_dmp_dimension(dmp: DMP, arm, config) -> bool:
    """The DMP's dimension against `config.space`: 3 (a point, or an end effector), or the
    arm's dof in joint space (which needs an arm). Returns whether it is joint space. Shared
    by the rollouts and the controller."""
    if isinstance(config, ControlConfig) and config.space == "joint" and arm is None:
        raise ValueError("config: space='joint' needs an arm (a free point is Cartesian)")
    dim = _dmp_dim(arm, config)
    if dmp.dim != dim:
        where = ("joint space: the arm's dof" if _joint(arm, config) else "a Cartesian "
                 "point or end effector; ControlConfig(space='joint') drives an arm's joints")
        raise ValueError(f"dmp: expected a DMP of dimension {dim} ({where}), got dim = "
                         f"{dmp.dim}")
    return _joint(arm, config)


def check_rollout_call(dmp, gains, scenario, steps, dt, arm=None, config=None):
    """The argument checks every rollout entry point makes first (`rollout`,
    `sharding.sharded_rollout`, `tuning.evaluate`, `tuning.tune`): types, steps, dt, the
    DMP's dimension (3, or the arm's dof in joint space) and the integration's stability.
    Returns (steps as an int, dt as a float or a tracer)."""
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario: expected jaxdmp.Scenario (see jaxdmp.scenario), got "
                        f"{type(scenario).__name__}")
    steps = _checks.as_int("steps", steps, minimum=1)
    dt = _checks.as_scalar("dt", dt, positive=True)
    if not isinstance(dmp, DMP):
        raise TypeError(f"dmp: expected a jaxdmp.DMP (see jaxdmp.dmp_params), got "
                        f"{type(dmp).__name__}")
    as_dmp(dmp, None)  # its fields' shapes and values
    check_dmp_dimension(dmp, arm, config)
    check_gains(gains)
    check_stable(dmp, dt)
    return steps, dt


def check_scenario(sc: Scenario, arm, config=None) -> None:
    """A Scenario's fields, also when it was built by hand (not through `scenario`); in
    joint space (`config.space`) the goal is (..., A, dof) within the position limits."""
    check_obstacles(sc.obstacles, "scenario.obstacles")
    start = _checks.as_array("scenario.start", sc.start)
    goal = _checks.as_array("scenario.goal", sc.goal)
    if arm is None:
        _checks.check_last_axis("scenario.start", start, 3)
    else:
        check_arm_inputs(arm, start, sc.base)
    joint = _joint(arm, config)
    _checks.check_last_axis("scenario.goal", goal, arm.dof if joint else 3)
    lead = (("scenario.start", np.shape(start)[:-1]), ("scenario.goal", np.shape(goal)[:-1]))
    _checks.check_finite("scenario.start", start)
    _checks.check_finite("scenario.goal", goal)
    if joint:
        _checks.check_joint_goal("scenario.goal", arm, goal)
    gv = _checks.check_finite("scenario.goal_velocity", _checks.as_array(
        "scenario.goal_velocity", sc.goal_velocity))
    if np.shape(gv) != np.shape(goal):
        raise ValueError(f"scenario.goal_velocity: expected the goal's shape {np.shape(goal)}, "
                         f"got {np.shape(gv)}")
    if sc.goal_orientation is not None:
        _checks.unit_quaternion("scenario.goal_orientation", sc.goal_orientation,
                         _checks.float_dtype(goal))
    n_obs = np.shape(sc.obstacles.mask)[-1]
    if sc.obstacle_velocity is not None:
        ov = _checks.check_finite("scenario.obstacle_velocity", _checks.as_array(
            "scenario.obstacle_velocity", sc.obstacle_velocity))
        _checks.check_shape("scenario.obstacle_velocity", ov, (..., n_obs, 3))
    _checks.broadcast_named(*lead)
    if arm is not None:
        _check_arm_axes(np.shape(start), np.shape(goal), np.shape(sc.obstacles.mask)[:-1])


def _check_arm_axes(start, goal, obstacles_batch) -> None:
    """The scene batch and the arm axis, as the user meant them: start (..., A, dof) carries
    the scenes' batch (...) and the arms A; the goal (..., A, k) must name the same A (a
    (B, 3) goal beside a (B, 1, dof) start broadcast to B x B rollouts before), and the
    obstacles may not add batch axes the start lacks (a (B, dof) start is one scene of B arms:
    with obstacles batched (B,) it failed deep inside the step)."""
    n_arms = start[-2]
    if len(goal) >= 2 and goal[-2] not in (1, n_arms):  # (k,) and (..., 1, k) are shared
        raise ValueError(
            f"scenario.goal: expected (..., A, {goal[-1]}) with the start's A = {n_arms} arms "
            f"(scenario.start {start}), got {goal}"
            + (f"; for {goal[0]} scenes of one arm: start (B, 1, dof), goal (B, 1, "
               f"{goal[-1]})" if len(goal) == 2 and n_arms == 1 else ""))
    batch = start[:-2]
    # (The goal and the base may add scenes: the step broadcasts them.)
    full = _checks.broadcast_named(("scenario.start", batch),
                                   ("scenario.obstacles", obstacles_batch))
    if tuple(full) != tuple(batch):
        raise ValueError(
            f"scenario.obstacles batch shape {tuple(obstacles_batch)} adds scenes the start "
            f"lacks: scenario.start "
            f"{start} is (..., A, dof) with batch {tuple(batch)} and A = {n_arms} arms; for "
            f"{tuple(full)} scenes of {n_arms} arm(s) give the start that batch "
            f"(np.broadcast_to(start, {(*full, n_arms, start[-1])}))"
            + (f", for {n_arms} scenes of one arm shape ({n_arms}, 1, {start[-1]})"
               if n_arms > 1 and not batch else ""))


def without_empty_world(sc: Scenario) -> Scenario:
    """An empty obstacle set (O = 0) as one masked-out stand-in: the kernels select the
    nearest obstacle, and "every obstacle masked out" is the no-contact case they handle."""
    if np.shape(sc.obstacles.mask)[-1] > 0:
        return sc
    ov = sc.obstacle_velocity
    if ov is not None:
        ov = np.zeros((*np.shape(ov)[:-2], 1, 3), _checks.float_dtype(ov))
    return dataclasses.replace(sc, obstacles=nonempty_obstacles(sc.obstacles), obstacle_velocity=ov)


def rollout(dmp: DMP, gains: Gains, scenario: Scenario, steps: int, dt: float, *, arm=None,
            config: ControlConfig = ControlConfig(), goal_traj=None,
            obstacle_traj: Obstacles | None = None, orientation_dmp: DMP | None = None
            ) -> Trajectory:
    """Closed-loop rollout of a batch of scenarios, one `lax.scan` over `steps` steps.

    Args:
        dmp: the end-effector DMP (`jaxdmp.dmp_params` or `jaxdmp.imitate`), dim 3, or
            with `config.space == "joint"` the joints' (dim = the arm's dof); its arrays
            broadcast against the batch (per-scenario K, tau, weights...).
        gains: Gains (gamma, beta, ...), broadcast against the batch.
        scenario: Scenario; `start` is (..., A, dof) with an arm, (..., 3) without.
        steps: number of control steps (static).
        dt: step, s.
        arm: an Arm-like model, or None for a free Cartesian point.
        config: ControlConfig (static).
        goal_traj: optional (steps, ..., [A,] 3) goal per step ((steps, ..., A, dof) in
            joint space), overriding the scenario's linear goal motion.
        obstacle_traj: optional Obstacles with a leading steps axis, overriding the linear
            obstacle motion: capsules, boxes and superquadrics, each at its pose of the step
            (the safety layer's dampers take each obstacle's velocity from the forward
            differences of its midpoint or centre).
        orientation_dmp: where the scenario has a `goal_orientation`, the end effector's
            orientation DMP (dim 3; `jaxdmp.orientation.imitate_orientation`, or
            `dmp_params` with the position DMP's tau and alpha); None: the position DMP's
            gains without forcing.

    Returns:
        Trajectory (time-major).
    """
    if not isinstance(config, ControlConfig):
        raise TypeError(f"config: expected jaxdmp.ControlConfig, got {type(config).__name__}")
    steps, dt = check_rollout_call(dmp, gains, scenario, steps, dt, arm, config)
    check_scenario(scenario, arm, config)
    if goal_traj is not None:
        goal_traj = _checks.check_finite("goal_traj", _checks.as_float_array(
            "goal_traj", goal_traj, _checks.float_dtype(scenario.goal)))
        dim = dmp.dim
        if goal_traj.ndim < 2 or goal_traj.shape[0] != steps or goal_traj.shape[-1] != dim:
            raise ValueError(f"goal_traj: expected ({steps}, ..., {dim}), got "
                             f"{goal_traj.shape}")
        if _joint(arm, config):
            _checks.check_joint_goal("goal_traj", arm, goal_traj)
    if obstacle_traj is not None:
        if not isinstance(obstacle_traj, Obstacles) or np.ndim(obstacle_traj.mask) < 2 \
                or np.shape(obstacle_traj.mask)[0] != steps:
            raise ValueError(f"obstacle_traj: expected Obstacles with a leading axis of {steps}")
        check_obstacles(obstacle_traj, "obstacle_traj")
        obstacle_traj = nonempty_obstacles(obstacle_traj)
    odmp = orientation_dmp_for(dmp, orientation_dmp, scenario.goal_orientation is not None,
                               arm, config)
    return _rollout_jit(arm, dmp, gains, without_empty_world(scenario), steps, dt, config,
                        goal_traj, obstacle_traj, odmp=odmp)
