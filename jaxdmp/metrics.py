"""Metrics of rollouts: goal reaching, time to goal, path length, clearance and contacts.

Functions of a `Trajectory` (time-major: (T, ..., [A,] 3) with the arm axis A for arms), so
one call serves one scene or a batch; they are plain `jax.numpy` (usable under `jit`). Per
scene means over the arms of a scene: a scene has reached its goal when every arm has; its
clearance is the smallest of its arms'. Definitions:

- goal error: |x_t - g_t| after each step t, with g_t the goal the DMP followed during the step
  (`Trajectory.goal`: a moving or filtered goal is judged where it was);
- reached: the goal error stays below `tolerance` over the last `hold` steps;
- time to goal: dt (k + 1) for the first step k after which the goal error stays below
  `tolerance` to the end (NaN when it never does);
- path length: sum of |x_{t+1} - x_t|, from `start` (the position before the first step) when
  given; path ratio: path length over the straight distance from the start to the final goal
  (both summed over the arms of a scene);
- clearance: `Trajectory.clearance`, the smallest signed distance of any link (every obstacle
  and the other arms' links; for a free point the point) before each step, m; contact: a step
  with clearance < 0.

Which link and which obstacle are nearest at each step, and every link's minimum distance to
every obstacle: `link_clearance` (exact, from the joint trajectory, through the monitor; the
controller's hot loop records only the clearance).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxdmp import solids
from jaxdmp.geometry import Capsule
from jaxdmp.monitor import MonitorConfig, monitor
from jaxdmp.rollout import Trajectory

__all__ = ["LinkClearance", "contact_steps", "goal_error", "link_clearance", "min_clearance",
           "path_length", "path_ratio", "reached", "time_to_goal"]


def _check(tr) -> Trajectory:
    if not isinstance(tr, Trajectory):
        raise TypeError(f"trajectory: expected a jaxdmp.Trajectory, got {type(tr).__name__}")
    return tr


def _arms(tr: Trajectory) -> int:
    """1 when the trajectory has an arm axis (an arm rollout), else 0."""
    return 0 if tr.q is None else 1


def _per_scene(v, tr: Trajectory, reduce):
    return reduce(v, axis=-1) if _arms(tr) else v


def goal_error(tr: Trajectory, goal=None) -> jax.Array:
    """(T, ..., [A]) distance of the controlled point to the goal after each step, m.
    goal: None (the goal the DMP followed during each step, `Trajectory.goal`), or
    (T, ..., [A,] 3) the goal to judge each step's end position against (e.g. a moving goal
    where it is at the end of the step)."""
    tr = _check(tr)
    d = tr.x - (tr.goal if goal is None else jnp.asarray(goal, tr.x.dtype))
    return jnp.sqrt(jnp.sum(d * d, axis=-1))


def _stays(near):
    """(T, ...) bool: the condition holds at this step and every later one."""
    return jnp.flip(jnp.cumprod(jnp.flip(near, 0).astype(jnp.int32), axis=0), 0).astype(bool)


def reached(tr: Trajectory, tolerance: float = 0.01, hold: int = 1, goal=None) -> jax.Array:
    """(...) bool per scene: every arm's goal error below `tolerance` (m) over the last
    `hold` steps (goal: as for `goal_error`)."""
    if int(hold) < 1:
        raise ValueError(f"hold: expected at least 1 step, got {hold}")
    near = _per_scene(goal_error(tr, goal), tr, jnp.max) < tolerance  # (T, ...)
    return jnp.all(near[-int(hold):], axis=0)


def time_to_goal(tr: Trajectory, dt: float, tolerance: float = 0.01, goal=None) -> jax.Array:
    """(...) s per scene: dt (k + 1) for the first step k from which every arm's goal error
    stays below `tolerance` (m); NaN when it never settles (goal: as for `goal_error`)."""
    stays = _stays(_per_scene(goal_error(tr, goal), tr, jnp.max) < tolerance)
    first = jnp.argmax(stays, axis=0)
    return jnp.where(jnp.any(stays, axis=0), dt * (first + 1.0), jnp.nan)


def path_length(tr: Trajectory, start=None) -> jax.Array:
    """(..., [A]) length of the controlled point's path, m; from `start` ((..., [A,] 3), the
    position before the first step) when given, else from the first recorded position."""
    x = _check(tr).x
    if start is not None:
        x = jnp.concatenate([jnp.broadcast_to(jnp.asarray(start, x.dtype), x.shape[1:])[None],
                             x], axis=0)
    d = jnp.diff(x, axis=0)
    return jnp.sum(jnp.sqrt(jnp.sum(d * d, axis=-1)), axis=0)


def path_ratio(tr: Trajectory, start, floor: float = 1e-3) -> jax.Array:
    """(...) per scene: the path length from `start` ((..., [A,] 3)) over the straight
    distance from `start` to the final goal, summed over the arms of a scene (an arm that
    holds its pose adds little to either; at least `floor` m below): 1 is a straight line."""
    start = jnp.asarray(start, tr.x.dtype)
    straight = jnp.sqrt(jnp.sum((tr.goal[-1] - start) ** 2, axis=-1))
    path = path_length(tr, start)
    return _per_scene(path, tr, jnp.sum) / jnp.maximum(_per_scene(straight, tr, jnp.sum),
                                                       floor)


def min_clearance(tr: Trajectory) -> jax.Array:
    """(...) per scene: the smallest clearance over the steps and arms, m (< 0: contact)."""
    c = jnp.min(_check(tr).clearance, axis=0)
    return _per_scene(c, tr, jnp.min)


def contact_steps(tr: Trajectory) -> jax.Array:
    """(..., [A]) int: the number of steps each arm (or point) spent in contact."""
    return jnp.sum(_check(tr).clearance < 0, axis=0)


class LinkClearance(NamedTuple):
    """Per link and obstacle, from a rollout's joint trajectory (`link_clearance`).

    Attributes:
        min_distance: (..., A, L, O) the smallest signed distance of each link to each
            obstacle over the steps, m (NO_CONTACT for a masked-out obstacle).
        contact_steps: (..., A, L, O) int, steps with that link inside that obstacle.
        nearest_link: (T, ..., A) int, after each step the link nearest to any obstacle.
        nearest_obstacle: (T, ..., A) int, the obstacle it is nearest to.
        nearest_distance: (T, ..., A) their signed distance, m.
    """

    min_distance: jax.Array
    contact_steps: jax.Array
    nearest_link: jax.Array
    nearest_obstacle: jax.Array
    nearest_distance: jax.Array


def link_clearance(arm, tr: Trajectory, scenario, dt: float) -> LinkClearance:
    """Which link is nearest which obstacle, and each pair's minimum distance, after every step
    of an arm rollout (the obstacles where the scenario's linear motion has them then, at
    t = (k + 1) dt after step k). The exact capsule kernels, through `jaxdmp.monitor`
    (every link against every obstacle; the other arms and self pairs are not obstacles here).

    Args:
        arm: the rollout's Arm.
        tr: its Trajectory (T, ..., A, dof joints).
        scenario: the Scenario it ran.
        dt: its step, s.
    """
    tr = _check(tr)
    if tr.q is None:
        raise ValueError("trajectory: link_clearance needs an arm rollout (q is None)")
    obs = scenario.obstacles
    c = obs.capsules
    steps = tr.q.shape[0]
    if scenario.obstacle_velocity is None:
        shift = jnp.zeros((1,) + tuple(jnp.shape(c.a)), tr.q.dtype)
    else:
        t = dt * jnp.arange(1, steps + 1, dtype=tr.q.dtype)
        shift = t.reshape((-1,) + (1,) * jnp.ndim(c.a)) * scenario.obstacle_velocity
    moved = dataclasses.replace(
        obs, capsules=Capsule(c.a + shift, c.b + shift,
                              jnp.broadcast_to(c.radius, shift.shape[:-1])),
        mask=jnp.broadcast_to(obs.mask, shift.shape[:-1]))
    for kind in solids.KINDS:  # static solids, the same at every step
        if getattr(obs, kind.plural) is not None:
            moved = dataclasses.replace(moved, **{
                kind.plural: jax.tree.map(lambda v: jnp.expand_dims(v, 0),
                                          getattr(obs, kind.plural)),
                kind.mask_field: getattr(obs, kind.mask_field)[None]})
    base = scenario.base
    res = monitor(arm, tr.q, moved, None if base is None else base[None],
                  MonitorConfig(self_collision=False, arm_arm=False, all_pairs=True))
    d = res.all_obstacles.distance  # (T, ..., A, L, O)
    flat = d.reshape(d.shape[:-2] + (-1,))
    best = jnp.argmin(flat, axis=-1)
    n_obs = d.shape[-1]
    return LinkClearance(jnp.min(d, axis=0), jnp.sum(d < 0, axis=0), best // n_obs,
                         best % n_obs, jnp.min(flat, axis=-1))
