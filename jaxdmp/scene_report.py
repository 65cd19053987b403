"""One's own scenes: their `ScenarioInfo`, and a check before rolling them out.

The generators (`jaxdmp.scenarios`) return a `ScenarioInfo` beside each batch; a user's own
scenes get one from `scenario_info`. `check_scenes` finds the scenes a rollout cannot do
cleanly: a start already in contact (the monitor's exact clearance: obstacles, other arms and
self pairs), a goal inside an obstacle at t = 0, or a goal beyond the arm's reach (farther from
the base than the sum of the chain's rigid offsets on the way to the tool: a bound every pose
obeys, so a goal flagged is certainly out of reach; one inside may still be). It warns, or
raises with `on_problem="raise"`.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxdmp.geometry import Capsule, separation
from jaxdmp.monitor import monitor
from jaxdmp.rollout import Scenario
from jaxdmp.scenarios import ScenarioInfo

__all__ = ["SceneReport", "check_scenes", "reach_bound", "scenario_info"]


def _check_scenario_type(sc):
    if not isinstance(sc, Scenario):
        raise TypeError(f"scenario: expected a jaxdmp.Scenario, got {type(sc).__name__}")


def _ee_start(arm, sc: Scenario):
    """(..., A, 3) the end effectors' start positions (arms), or the start (points)."""
    if arm is None:
        return jnp.asarray(sc.start)
    return arm.kinematics(sc.start, sc.base).ee_pose[..., :3, 3]


def scenario_info(scenario: Scenario, arm=None, family=0) -> ScenarioInfo:
    """A ScenarioInfo for scenes built by hand (what `tune` and `evaluate` gather per-family
    gains by, and what the generators return).

    Args:
        scenario: Scenario with batch (B,) (points: start (B, 3); arms: (B, A, dof)).
        arm: None for free points, or the arm (the length is then the end effector's).
        family: an int for every scene, or (B,) ints (indices into your own gain sets).

    Returns:
        ScenarioInfo: family (B,) int32, length (B,) or (B, A) straight start-goal distance
        (m), n_obstacles (B,) unmasked obstacles, moving (B, A): the arms whose goal is
        more than 1 mm from their start or whose goal moves (None for points).
    """
    _check_scenario_type(scenario)
    goal = jnp.asarray(scenario.goal)
    b = goal.shape[0] if goal.ndim > 1 else 1
    fam = np.asarray(family)
    if fam.dtype.kind not in "iu" or fam.ndim > 1 or (fam.ndim == 1 and fam.shape[0] != b):
        raise TypeError(f"family: expected an int or ({b},) ints, got {fam.dtype} of shape "
                        f"{fam.shape}")
    length = jnp.linalg.norm(goal - _ee_start(arm, scenario), axis=-1)
    mask = jnp.asarray(scenario.obstacles.mask)
    n_obs = jnp.sum(mask, axis=-1).astype(jnp.int32)
    moving = None
    if arm is not None:
        gv = jnp.linalg.norm(jnp.asarray(scenario.goal_velocity), axis=-1)
        moving = (length > 1e-3) | (gv > 0)
    return ScenarioInfo(jnp.broadcast_to(jnp.asarray(fam, jnp.int32), (b,)), length,
                        jnp.broadcast_to(n_obs, (b,)), moving)


def reach_bound(arm) -> float:
    """Upper bound on the tool point's distance from the arm's root frame, m: the sum of the
    rigid offsets of the frames from the root to the end effector, and the tool's (each
    revolute joint turns its offset about an axis through its own origin, so no pose is
    farther; a prismatic joint adds its largest extension). inf if one is unlimited."""
    chain = arm.chain
    origins = np.asarray(chain.origins, np.float64)
    total, f = 0.0, int(arm.ee_frame)
    while f > 0:
        total += float(np.linalg.norm(origins[f, :3, 3]))
        if chain.joint_types[f] == "prismatic":
            j = chain.q_index[f]
            total += max(abs(float(np.asarray(chain.lower)[j])),
                         abs(float(np.asarray(chain.upper)[j])))
        f = chain.parents[f]
    return total + float(np.linalg.norm(np.asarray(arm.tool, np.float64)[:3, 3]))


class SceneReport(NamedTuple):
    """Per scene (B,) of `check_scenes`.

    Attributes:
        start_clearance: (B,) smallest signed distance at the start (every link of every
            arm to obstacles, other arms and self pairs; a free point to the obstacles), m.
        start_contact: (B,) bool, start_clearance < 0.
        goal_in_obstacle: (B,) bool, some arm's goal (at t = 0) lies inside an obstacle.
        goal_out_of_reach: (B,) bool, some arm's goal is farther from its base than
            `reach_bound` (arms only; False for points).
    """

    start_clearance: np.ndarray
    start_contact: np.ndarray
    goal_in_obstacle: np.ndarray
    goal_out_of_reach: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        """(B,) bool: none of the problems."""
        return ~(self.start_contact | self.goal_in_obstacle | self.goal_out_of_reach)


def check_scenes(scenario: Scenario, arm=None, on_problem: str = "warn") -> SceneReport:
    """Scenes that start in contact or whose goal cannot be reached (module docstring).

    Args:
        scenario: Scenario with batch (B,).
        arm: None for free points, or the arm.
        on_problem: "warn" (a RuntimeWarning naming the scenes), "raise" (ValueError) or
            "ignore".
    """
    _check_scenario_type(scenario)
    if on_problem not in ("warn", "raise", "ignore"):
        raise ValueError(f"on_problem: expected 'warn', 'raise' or 'ignore', got {on_problem!r}")
    obs = scenario.obstacles
    caps, mask = obs.capsules, np.asarray(obs.mask)
    goal = np.asarray(scenario.goal, np.float64)
    b = goal.shape[0]
    arms = arm is not None
    # Goal points against the obstacles at t = 0: (B, [A,] O).
    g = goal[..., None, :]
    c = Capsule(*(np.asarray(v, np.float64) for v in (caps.a, caps.b, caps.radius)))
    if arms:
        c = Capsule(c.a[:, None], c.b[:, None], c.radius[:, None])
    pt = Capsule(g, g, np.zeros(g.shape[:-1]))
    d_goal = np.asarray(separation(pt, c).distance)
    m = mask[:, None] if arms else mask
    inside = np.any((d_goal < 0) & m, axis=-1)
    if mask.shape[-1] == 0:
        inside = np.zeros(goal.shape[:-1], bool)
    if arms:
        res = monitor(arm, scenario.start, obs, scenario.base)
        start = np.asarray(res.clearance, np.float64).min(axis=-1)
        base = (np.asarray(arm.base, np.float64) if scenario.base is None
                else np.asarray(scenario.base, np.float64))
        root = np.broadcast_to(base[..., :3, 3], goal.shape)
        far = np.linalg.norm(goal - root, axis=-1) > reach_bound(arm)
        inside, far = inside.any(axis=-1), far.any(axis=-1)
    else:
        x = np.asarray(scenario.start, np.float64)[..., None, :]
        d0 = np.asarray(separation(Capsule(x, x, np.zeros(x.shape[:-1])), c).distance)
        start = np.where(mask, d0, np.inf).min(axis=-1) if mask.shape[-1] else np.full(b, np.inf)
        far = np.zeros(b, bool)
    report = SceneReport(start, start < 0, inside, far)
    problems = {"start in contact": report.start_contact, "goal inside an obstacle": inside,
                "goal out of reach": far}
    found = {k: np.flatnonzero(v).tolist() for k, v in problems.items() if np.any(v)}
    if found and on_problem != "ignore":
        text = "; ".join(f"{k}: scenes {v[:10]}{' ...' if len(v) > 10 else ''}"
                         for k, v in found.items())
        if on_problem == "raise":
            raise ValueError(f"scenario: {text}")
        warnings.warn(f"scenario: {text}", RuntimeWarning, stacklevel=2)
    return report
