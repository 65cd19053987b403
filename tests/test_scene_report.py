"""One's own scenes: ScenarioInfo by hand, and the pre-rollout check, against hand-built
cases, the NumPy capsule oracle and Kinova's URDF read with the standard XML parser."""

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import jaxdmp
from jaxdmp import scene_report as R
from tests import oracles

URDF = (Path(__file__).resolve().parents[2]
        / "shared/reference/kinova_gen3_official/urdf/GEN3-7DOF-VISION_ARM_URDF_V12.urdf")
Q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0])


@pytest.fixture(scope="module")
def arm():
    return jaxdmp.kinova_gen3_arm()


def test_reach_bound_from_the_urdf(arm):
    """The bound is the sum of the joint origins' offsets from base_link to the end effector
    in Kinova's URDF (the tool point adds nothing without a tool), and no sampled pose of the
    arm reaches beyond it."""
    if not os.path.exists(URDF):
        pytest.skip(f"Kinova's URDF not found at {URDF} (the shared reference files)")
    root = ET.parse(URDF).getroot()
    by_child = {j.find("child").get("link"): j for j in root.findall("joint")}
    link, total = arm.chain.frame_names[arm.ee_frame], 0.0
    while link in by_child:
        j = by_child[link]
        total += np.linalg.norm([float(v) for v in j.find("origin").get("xyz").split()])
        link = j.find("parent").get("link")
    assert R.reach_bound(arm) == pytest.approx(total, rel=1e-9)
    q = np.random.default_rng(0).uniform(-np.pi, np.pi, (20000, 7))
    ee = np.asarray(arm.kinematics(q).ee_pose[..., :3, 3])
    far = np.linalg.norm(ee, axis=-1).max()
    assert far <= R.reach_bound(arm) and far > 0.8 * R.reach_bound(arm)


def test_scenario_info_by_hand(arm):
    ee = np.asarray(arm.kinematics(Q0).ee_pose[:3, 3])
    goals = np.stack([ee + [0.3, 0.0, 0.4], ee])[:, None]  # (2, 1, 3): the second holds
    obs = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((2, 3, 3)), np.full((2, 3), 0.05)),
                           np.array([[True, False, True], [False, False, False]]))
    sc = jaxdmp.scenario(np.broadcast_to(Q0, (2, 1, 7)), goals, obs)
    info = R.scenario_info(sc, arm, family=np.array([2, 0]))
    np.testing.assert_array_equal(info.family, [2, 0])
    np.testing.assert_allclose(np.asarray(info.length)[:, 0], [0.5, 0.0], atol=1e-6)
    np.testing.assert_array_equal(info.n_obstacles, [2, 0])
    np.testing.assert_array_equal(np.asarray(info.moving)[:, 0], [True, False])
    # Accepted by tune / evaluate like a generator's info.
    ev = jaxdmp.tuning.evaluate(jaxdmp.dmp_params(), jaxdmp.gains(), (sc, info), 8, 0.01, arm=arm)
    assert np.isfinite(ev.loss)
    with pytest.raises(TypeError, match="family"):
        R.scenario_info(sc, arm, family=np.array([0.5, 1.0]))


def test_check_scenes_finds_each_problem(arm):
    kin = arm.kinematics(Q0)
    ee = np.asarray(kin.ee_pose[:3, 3])
    fore = np.asarray(0.5 * (kin.capsules.a[4] + kin.capsules.b[4]))
    centres = np.array([[[0.6, 0.6, 1.5]],  # clean
                        [fore],  # the forearm starts inside it
                        [ee + [0.3, 0.0, 0.0]],  # the goal inside it
                        [[0.6, 0.6, 1.5]]])  # the goal 3 m away
    goals = np.array([ee + [0.0, 0.2, 0.0], ee + [0.0, 0.2, 0.0], ee + [0.3, 0.0, 0.01],
                      [3.0, 0.0, 0.5]])[:, None]
    sc = jaxdmp.scenario(np.broadcast_to(Q0, (4, 1, 7)), goals,
                         jaxdmp.obstacles(jaxdmp.sphere(centres, np.full((4, 1), 0.05))))
    with pytest.warns(RuntimeWarning, match="start in contact: scenes \\[1\\]"):
        rep = R.check_scenes(sc, arm)
    np.testing.assert_array_equal(rep.start_contact, [False, True, False, False])
    np.testing.assert_array_equal(rep.goal_in_obstacle, [False, False, True, False])
    np.testing.assert_array_equal(rep.goal_out_of_reach, [False, False, False, True])
    np.testing.assert_array_equal(rep.ok, [True, False, False, False])
    # The start clearance: every link against the sphere, and every self pair, by the oracle.
    caps = kin.capsules
    a, b, r = (np.asarray(v, np.float64) for v in (caps.a, caps.b, caps.radius))
    for k in range(4):
        want = min(oracles.capsule_distance(a[i], b[i], r[i], centres[k, 0], centres[k, 0],
                                            0.05) for i in range(len(r)))
        want = min([want] + [oracles.capsule_distance(a[i], b[i], r[i], a[j], b[j], r[j])
                             for i, j in arm.self_pairs])
        assert rep.start_clearance[k] == pytest.approx(want, abs=1e-6)
    with pytest.raises(ValueError, match="goal out of reach: scenes \\[3\\]"):
        R.check_scenes(sc, arm, on_problem="raise")
    with pytest.raises(ValueError, match="on_problem"):
        R.check_scenes(sc, arm, on_problem="loud")


def test_check_scenes_points():
    start = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    goal = np.array([[0.5, 0.0, 0.0], [2.0, 0.0, 0.0]])
    obs = jaxdmp.obstacles(jaxdmp.sphere(np.array([[[0.5, 0.0, 0.1]], [[1.0, 0.05, 0.0]]]),
                                         np.array([[0.05], [0.1]])))
    rep = R.check_scenes(jaxdmp.scenario(start, goal, obs), on_problem="ignore")
    np.testing.assert_allclose(rep.start_clearance, [np.sqrt(0.25 + 0.01) - 0.05, -0.05],
                               atol=1e-9)
    np.testing.assert_array_equal(rep.goal_in_obstacle, [False, False])
    np.testing.assert_array_equal(rep.start_contact, [False, True])
