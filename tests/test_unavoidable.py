"""`benchmarks.avoidance.unavoidable`: the scenes no controller can keep contact-free.

The benchmark reports its contact rate also without these scenes, and `experiments.tuning
--compare` drops them from every set, so the oracle is checked on hand-built Gen3 scenes:
a sphere swept through the base (hits a link no joint moves: unavoidable), the same sphere
swept at the height of the forearm (the joints can move the links away: avoidable), a
sphere standing still 1 cm from the base (zero velocity: never touches it), a sweep that
stops 0.3 m short of the base (no contact at all), and a static world (no velocities).
"""

import numpy as np
import pytest

import jaxdmp
from benchmarks.avoidance import unavoidable

Q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0])
STEPS = 100  # 1 s at the benchmark's dt = 0.01 s


@pytest.fixture(scope="module")
def arm():
    return jaxdmp.kinova_gen3_arm()


def _scenes(arm, centres, velocities, radius=0.05):
    """One Gen3 scene per sphere (B,), each with its own velocity (B, 3), m/s."""
    b = len(centres)
    obs = jaxdmp.obstacles(jaxdmp.sphere(np.asarray(centres)[:, None],
                                         np.full((b, 1), radius)))
    ee = np.asarray(arm.kinematics(Q0).ee_pose[:3, 3])
    return jaxdmp.scenario(np.broadcast_to(Q0, (b, 1, 7)), np.broadcast_to(ee, (b, 1, 3)),
                           obs, obstacle_velocity=None if velocities is None else
                           np.asarray(velocities, float)[:, None])


def test_a_sweep_through_the_base_is_unavoidable_and_the_others_are_not(arm):
    # The base capsule: the z axis from 0 to 0.164 m, radius 0.051. A 5 cm sphere moving
    # along +x at 0.5 m/s from x = -0.4 m, at z = 0.08: it reaches the base after ~0.5 s.
    # At z = 0.62 (the forearm's height) it passes links that the joints move.
    # Standing still 1 cm from the base (centre x = -0.111): never touches it.
    # Sweeping from x = -0.9 at 0.5 m/s for 1 s: it stops at x = -0.4, 0.3 m short.
    centres = [[-0.4, 0.0, 0.08], [-0.4, 0.0, 0.62], [-0.111, 0.0, 0.08], [-0.9, 0.0, 0.08]]
    velocities = [[0.5, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]
    got = unavoidable(jaxdmp, arm, _scenes(arm, centres, velocities), STEPS)
    np.testing.assert_array_equal(got, [True, False, False, False])


def test_a_static_world_has_no_unavoidable_scene(arm):
    sc = _scenes(arm, [[-0.05, 0.0, 0.08]], None)  # inside the base, but never moving
    np.testing.assert_array_equal(unavoidable(jaxdmp, arm, sc, STEPS), [False])


def test_safe_summary_by_hand():
    """The benchmark's per-gain-set verdict on hand-written rows: worst = max contact rate and
    min goal rate over the safety layer's rows of that gain set (other controllers and gain
    sets ignored; a set with no reachable goal, None, left out and named)."""
    from benchmarks.avoidance import safe_summary

    def row(scenes, ctrl, gains, contact, avoidable, goal):
        return {"scenes": scenes, "controller": ctrl, "gains": gains, "contact rate": contact,
                "contact rate (avoidable)": avoidable, "goal rate (reachable)": goal}

    rows = [row("one", "safe", "tuned", 0.009, 0.002, 0.986),
            row("two", "safe", "tuned", 0.0, 0.0, 0.95),
            row("fig", "safe", "tuned", None, None, None),  # starts in contact, unreachable
            row("one", "safe", "default", 0.011, 0.004, 0.82),
            row("one", "ee", "tuned", 0.67, 0.66, 1.0)]
    out = safe_summary(rows, {"tuned": None, "default": None})
    t, d = out["tuned"], out["default"]
    assert (t["worst contact rate"], t["worst contact rate (avoidable)"]) == (0.009, 0.002)
    assert t["worst goal rate"] == 0.95 and t["sets without a reachable goal"] == ["fig"]
    assert t["met contact rate"] and t["met goal rate"]  # 0.009 <= 0.01, 0.95 >= 0.95
    assert d["worst contact rate"] == 0.011 and not d["met contact rate"]
    assert d["worst goal rate"] == 0.82 and not d["met goal rate"]
