"""The scene construction and controller plumbing of experiments four_arms, self_collision and
moving_obstacles.

References: hand-derived geometry (the pinwheel's chords, a line's closest approach to an axis,
a sphere timed through a point), the library's own rollout for the experiments' hand-written
seed loop and their row tiling (another code path: `jaxdmp.rollout` per row, scalar gains).
"""

import numpy as np
import pytest

import jaxdmp
from experiments import _common, four_arms, moving_obstacles, self_collision

STEPS = 15


@pytest.fixture(scope="module")
def arm():
    return jaxdmp.kinova_gen3_arm()


def _plan_cross(p, r, q, s):
    """Intersection parameters (t, u) of the plan lines p + t r and q + u s (2-D)."""
    m = np.array([r, -s]).T
    return np.linalg.solve(m, q - p)


def test_pinwheel_chords(arm):
    """The fixed cell without its rises (dz = 0): in plan each hand's straight chord lies d
    from the cell's centre, crosses both neighbours' chords inside both segments, d from
    each chord's middle (one on either side), and runs antiparallel to the opposite arm's;
    the start hands are the first's turned by quarter turns about the centre."""
    theta, d = four_arms.FIXED["theta"], four_arms.FIXED["d"]
    bases, q0, goals, _ = four_arms.pinwheel(arm, [theta], [d], [(0.0,) * 4])
    starts = _common.ee_positions(arm, q0[0], bases[0])[:, :2].astype(np.float64)
    ends = goals[0, :, :2].astype(np.float64)
    half = np.linalg.norm(ends - starts, axis=-1) / 2
    for k in range(4):
        p, r = starts[k], ends[k] - starts[k]
        # The distance of the chord's line from the centre (the origin).
        assert abs(abs(p[0] * r[1] - p[1] * r[0]) / np.linalg.norm(r) - d) < 2e-4
        nxt = (k + 1) % 4
        t, u = _plan_cross(p, r, starts[nxt], ends[nxt] - starts[nxt])
        assert 0 < t < 1 and 0 < u < 1
        # d from the middles: (t - 1/2) 2 half = +-d, the two of opposite sign.
        off_k, off_n = (t - 0.5) * 2 * half[k], (u - 0.5) * 2 * half[nxt]
        np.testing.assert_allclose(sorted([off_k, off_n]), [-d, d], atol=2e-4)
        opp = ends[(k + 2) % 4] - starts[(k + 2) % 4]
        np.testing.assert_allclose(np.dot(r, opp) / (np.linalg.norm(r) * np.linalg.norm(opp)),
                                   -1.0, atol=1e-6)
        turn = np.array([[0.0, -1.0], [1.0, 0.0]])
        np.testing.assert_allclose(starts[nxt], turn @ starts[k], atol=2e-5)


def test_axis_approach():
    """The segment (0.5, 0, 0.3) -> (-0.5, 0.1, 0.3) passes 0.05 / sqrt(1.01) m from the z
    axis (|p x r| / |r| in plan), at 0.3 m height; a segment that stops short of the axis is
    nearest at its end."""
    dist, height = self_collision.axis_approach(np.array([0.5, 0.0, 0.3]),
                                                np.array([-0.5, 0.1, 0.3]))
    np.testing.assert_allclose(dist, 0.05 / np.sqrt(1.01), rtol=1e-12)
    np.testing.assert_allclose(height, 0.3)
    dist, height = self_collision.axis_approach(np.array([0.5, 0.0, 0.2]),
                                                np.array([0.3, 0.0, 0.4]))
    np.testing.assert_allclose([dist, height], [0.3, 0.4])


def test_field_links(arm):
    """The Gen3's bracelet is paired with every link but itself and spherical wrist 2."""
    names = [arm.link_names[i] for i in self_collision.field_links(arm)]
    assert names == ["base_link", "shoulder_link", "half_arm_1_link", "half_arm_2_link",
                     "forearm_link", "spherical_wrist_1_link"]


def test_spheres_timed_through_their_points(arm):
    """Each sphere is at its crossing point at its crossing time (the path sphere on the
    straight hand path at the drawn fraction, the link sphere at the link's middle), moves at
    its speed, perpendicular to the path and to the link."""
    rng = np.random.default_rng(0)
    q0 = (np.asarray(_common.Q0) + rng.uniform(-0.2, 0.2, (3, 7))).astype(np.float32)
    goal = (_common.ee_positions(arm, q0) + [[0.1, 0.3, 0.1]]).astype(np.float32)
    q_rest = (q0 + 0.3).astype(np.float32)
    speed, t_c = rng.uniform(0.1, 0.4, (3, 2)), rng.uniform(0.1, 1.8, (3, 2))
    along, link = rng.uniform(0.3, 0.7, 3), np.array([2, 4, 5])
    centre, vel = moving_obstacles.spheres(arm, q0, goal, q_rest, np.full((3, 2), 0.05), speed,
                                           t_c, along, link, rng.normal(size=(3, 2, 3)))
    x0 = _common.ee_positions(arm, q0)
    caps = arm.kinematics(q_rest).capsules
    la, lb = (np.asarray(v)[np.arange(3), link] for v in (caps.a, caps.b))
    at = centre + t_c[..., None] * vel
    np.testing.assert_allclose(at[:, 0], x0 + along[:, None] * (goal - x0), atol=1e-5)
    np.testing.assert_allclose(at[:, 1], 0.5 * (la + lb), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(vel, axis=-1), speed, rtol=1e-5)
    np.testing.assert_allclose(np.sum(vel[:, 0] * (goal - x0), -1), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.sum(vel[:, 1] * (lb - la), -1), 0.0, atol=1e-6)


def test_seed_loop_and_rows_against_the_rollout(arm):
    """The seed's setting three ways on one scene (a reach behind the arm): `rollout_rows`
    (two rows tiled in one batch) equals `jaxdmp.rollout` per row (simplified DMP,
    end-effector-only, no speed limits, scalar gains); with gamma 0 the experiments' own
    loop (`seed_self_rollout`, the arm's links as the hand's obstacles) equals it too, its
    steering term zero. Without speed limits the arm runs above the Gen3's (> 1.4 rad/s)."""
    free = _common.no_speed_limits(arm)
    assert np.all(np.isinf(np.asarray(free.qd_max)))
    np.testing.assert_array_equal(np.asarray(free.q_lower), np.asarray(arm.q_lower))
    q0 = np.asarray(_common.Q0, np.float32)[None, None]
    goal = self_collision.GOAL.astype(np.float32)[None, None]
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 1, 3), np.float32),
                                           np.zeros((1, 1), np.float32)), np.zeros((1, 1), bool))
    sc = jaxdmp.scenario(q0, goal, empty)
    rows = [("a", "seed", {"gamma": 0.0}), ("b", "seed", {"gamma": 35.0})]
    tiled = _common.rollout_rows(arm, sc, STEPS, rows)
    cfg = jaxdmp.ControlConfig(avoidance="ee")
    dmp = jaxdmp.dmp_params(3, form="simplified", dtype=np.float32)
    for label, _, g in rows:
        alone = jaxdmp.rollout(dmp, jaxdmp.gains(**g, dtype=np.float32), sc, STEPS,
                               _common.ARM_DT, arm=free, config=cfg)
        np.testing.assert_allclose(tiled[label].q, np.asarray(alone.q), atol=1e-6)
    own = self_collision.seed_self_rollout(arm, {"gamma": 0.0}, q0, goal, STEPS)
    np.testing.assert_allclose(own["q"], tiled["a"].q, atol=1e-5)
    assert np.all(own["field"] == 0.0)
    assert np.abs(own["qdot"]).max() > 1.5
