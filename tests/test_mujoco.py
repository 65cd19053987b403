"""jaxdmp.mujoco against MuJoCo Menagerie's Gen3 (Kinova's meshes): FK agreement, the capsule
model conservative against MuJoCo's mesh distances on replayed rollouts, a no-avoidance
baseline that collides in MuJoCo, and the Controller driving MuJoCo's servos."""

from pathlib import Path

import jax
import numpy as np
import pytest

import jaxdmp

mujoco = pytest.importorskip("mujoco", reason="jaxdmp.mujoco needs the [mujoco] extra")
MJCF = Path(__file__).resolve().parents[2] / "shared/reference/kinova_gen3_official/mjcf/scene.xml"
pytestmark = pytest.mark.skipif(
    not MJCF.is_file(), reason=f"MuJoCo Menagerie's Gen3 model not found at {MJCF} (the shared "
                               "reference directory beside the repository)")

from jaxdmp import mujoco as jm  # noqa: E402

TOL = 2e-4  # m: the capsule fit's tolerance against the meshes
STEPS, DT = 150, 0.01


@pytest.fixture(scope="module")
def arm():
    return jaxdmp.kinova_gen3_arm()


@pytest.fixture(scope="module")
def scenes(arm):
    sc, info = jaxdmp.scenarios.arm_scenarios(arm, 4, seed=0, family="static")
    keep = [i for i in range(4) if int(info.n_obstacles[i]) > 0]
    assert len(keep) >= 3
    return sc, keep


@pytest.fixture(scope="module")
def rollouts(arm, scenes):
    # One compiled rollout: the scenes twice, end-effector avoidance (gamma = 1000) and the
    # no-avoidance baseline (gamma = 0), both without the whole-arm term.
    sc, _ = scenes
    n = sc.start.shape[0]
    twice = jax.tree.map(lambda v: np.concatenate([v, v]), sc)
    gamma = np.repeat([1000.0, 0.0], n)
    tr = jaxdmp.rollout(jaxdmp.dmp_params(dim=3, form="hoffmann"), jaxdmp.gains(gamma=gamma),
                        twice, STEPS, DT, arm=arm, config=jaxdmp.ControlConfig(avoidance="ee"))
    q = np.asarray(tr.q)
    return {"avoid": q[:, :n], "none": q[:, n:]}


@pytest.fixture(scope="module")
def replays(arm, scenes, rollouts):
    sc, keep = scenes
    out = {}
    for i in keep:
        s = jm.scene(arm, MJCF, jax.tree.map(lambda v, i=i: v[i], sc.obstacles))
        out[i] = s, {k: jm.replay(s, q[:, i]) for k, q in rollouts.items()}
    return out


def test_fk_agrees_with_mujoco(arm):
    s = jm.scene(arm, MJCF, None, check_configurations=16, seed=5)
    assert s.fk_position_error <= 1e-5 and s.fk_rotation_error <= 3e-5
    # The same check done here, on other configurations, straight from MuJoCo's data.
    m, d = s.model, mujoco.MjData(s.model)
    qs = np.asarray(jaxdmp.arm.sample_configurations(arm, 32, seed=11, dtype=np.float64))
    lib = np.asarray(arm.link_poses(qs))
    ids = [m.body(n).id for n in arm.link_names]
    for q, poses in zip(qs, lib):
        d.qpos[:7] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.xpos[ids], poses[:, :3, 3], atol=1e-5)
        np.testing.assert_allclose(d.xmat[ids].reshape(-1, 3, 3), poses[:, :3, :3], atol=3e-5)
    assert s.link_names == arm.link_names and all(len(g) == 1 for g in s.link_geoms)


def test_mujoco_distance_never_below_library_clearance(replays):
    closest = np.inf
    for s, reps in replays.values():
        for rep in reps.values():
            lib = np.minimum(rep.library_distance, s.distmax)
            assert np.all(rep.mujoco_distance >= lib - TOL), rep.worst_gap
            # MuJoCo sees a contact only where the library reports one on the same link.
            assert np.all(rep.library_distance[rep.contact_links] < TOL)
            closest = min(closest, float(np.min(np.abs(rep.mujoco_distance))))
    assert closest < 0.02  # the obstacles come close: not a vacuous comparison at distmax


def test_no_avoidance_baseline_collides_in_mujoco(replays):
    hits = [reps["none"].first_contact is not None and reps["none"].contacts.sum() > 0
            for _, reps in replays.values()]
    assert sum(hits) >= 2, hits
    for _, reps in replays.values():
        rep = reps["none"]
        if rep.first_contact is not None:  # the library saw that contact as well
            assert np.min(rep.library_distance[rep.first_contact]) < 0


def _segment_point(a, b, p):
    d = b - a
    return a + np.clip((p - a) @ d / (d @ d), 0.0, 1.0) * d


def test_obstacle_geoms_are_the_given_capsules(arm):
    # MuJoCo's capsule-sphere distance between two obstacle geoms against the closed form,
    # as built and after the capsule turned and grew (the per-step path of replay).
    a, b, p = np.array([0.5, -0.3, 0.4]), np.array([0.6, -0.1, 0.7]), np.array([0.9, 0.2, 0.5])
    caps = jaxdmp.Capsule(np.stack([a, p]), np.stack([b, p]), np.array([0.04, 0.03]))
    s = jm.scene(arm, MJCF, caps)
    m, d = s.model, mujoco.MjData(s.model)
    for a1, b1 in ((a, b), (np.array([0.7, 0.3, 0.2]), np.array([0.4, -0.2, 0.9]))):
        jm._set_obstacles(s, m, d, np.stack([a1, p]), np.stack([b1, p]), np.ones(2, bool))
        mujoco.mj_forward(m, d)
        got = mujoco.mj_geomDistance(m, d, s.obstacle_geoms[0], s.obstacle_geoms[1], 2.0, None)
        want = np.linalg.norm(p - _segment_point(a1, b1, p)) - 0.07
        assert got == pytest.approx(want, abs=1e-6)


def test_base_pose_moves_the_model(arm):
    base = np.eye(4)
    base[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    base[:3, 3] = [0.3, -0.2, 0.1]
    s = jm.scene(jaxdmp.kinova_gen3_arm(base=base), MJCF, None)
    assert s.fk_position_error <= 1e-5 and s.fk_rotation_error <= 3e-5


def test_moving_obstacle_distance_is_linear(arm):
    # A sphere moved along the outward normal at the closest point of a (convex) link hull:
    # its distance grows by exactly speed * t.
    q = np.asarray(jaxdmp.scenarios.GEN3_NOMINAL, np.float64)
    ee = np.asarray(arm.kinematics(q).ee_pose[:3, 3])
    centre = ee + np.array([0.0, 0.0, -0.12])
    s0 = jm.scene(arm, MJCF, jaxdmp.sphere(centre[None], np.array([0.03])))
    d = mujoco.MjData(s0.model)
    d.qpos[:7] = q
    mujoco.mj_forward(s0.model, d)
    link = int(np.argmin([mujoco.mj_geomDistance(s0.model, d, g[0], s0.obstacle_geoms[0], 1.0,
                                                 None) for g in s0.link_geoms]))
    fromto = np.zeros(6)
    d0 = mujoco.mj_geomDistance(s0.model, d, s0.link_geoms[link][0], s0.obstacle_geoms[0], 1.0,
                                fromto)
    assert 0 < d0 < 0.1
    normal = (fromto[3:] - fromto[:3]) / np.linalg.norm(fromto[3:] - fromto[:3])
    speed, steps, dt = 0.2, 20, 0.01
    rep = jm.replay(s0, np.broadcast_to(q, (steps, 7)), obstacle_velocity=speed * normal[None],
                    dt=dt)
    np.testing.assert_allclose(rep.mujoco_distance[:, link], d0 + speed * dt * np.arange(steps),
                               atol=2e-5)
    assert np.all(rep.mujoco_distance >= rep.library_distance - TOL)


# ----------------------------------------------------------- boxes and superquadrics


def _rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.fixture(scope="module")
def solid_world():
    """A probe sphere (capsule slot 0), a turned box, a turned ellipsoid and a turned rounded
    box (exponents 0.5, 0.4: a surface mesh in MuJoCo)."""
    from jaxdmp import boxes, superquadrics

    bx = boxes.box(np.array([[0.5, 0.2, 0.3]]), np.array([[0.05, 0.08, 0.1]]),
                   _rotation(1)[None])
    sq = superquadrics.superquadric(
        np.array([[0.4, -0.3, 0.4], [0.2, 0.4, 0.6]]),
        np.array([[0.06, 0.04, 0.08], [0.05, 0.07, 0.04]]),
        np.array([[1.0, 1.0], [0.5, 0.4]]), np.stack([_rotation(2), _rotation(3)]))
    probe = jaxdmp.sphere(np.array([[-0.4, -0.4, 0.3]]), np.array([0.05]))
    return jaxdmp.obstacles(probe, boxes=bx, superquadrics=sq), bx, sq


def test_solid_geoms_are_the_given_boxes_and_superquadrics(arm, solid_world):
    """MuJoCo's distance from a probe sphere to the box and to the ellipsoid equals coal's (the
    geoms are placed and turned as given); to the rounded box's mesh it is at least the exact
    distance (the hull lies inside) and within 0.2 mm of it (the library's float64 solver,
    checked against coal's convex hulls in test_superquadrics)."""
    coal = pytest.importorskip("coal")
    from jaxdmp.superquadrics import capsule_superquadric_separation

    world, bx, sq = solid_world
    s = jm.scene(arm, MJCF, world)
    assert len(s.solid_geoms) == 3 and s.fk_position_error <= 1e-5
    types = s.model.geom_type[list(s.solid_geoms)]
    assert list(types) == [mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                           mujoco.mjtGeom.mjGEOM_MESH]
    m, d = s.model, mujoco.MjData(s.model)
    req = coal.DistanceRequest()
    req.gjk_tolerance = 1e-12

    def coal_sphere(p, shape, c, rot):
        t1, t2 = coal.Transform3s(), coal.Transform3s()
        t1.setTranslation(p)
        t2.setTranslation(np.asarray(c, np.float64))
        t2.setRotation(np.asarray(rot, np.float64))
        return coal.distance(coal.Sphere(0.05), t1, shape, t2, req, coal.DistanceResult())

    rng = np.random.default_rng(4)
    for p in rng.uniform([-0.1, -0.6, 0.0], [0.8, 0.6, 0.9], (12, 3)):
        jm._set_obstacles(s, m, d, p[None], p[None], np.ones(1, bool))
        mujoco.mj_forward(m, d)
        got = [mujoco.mj_geomDistance(m, d, s.obstacle_geoms[0], g, 2.0, None)
               for g in s.solid_geoms]
        box_ref = coal_sphere(p, coal.Box(*(2 * np.asarray(bx.half_extents[0], np.float64))),
                              bx.center[0], bx.rotation[0])
        ell_ref = coal_sphere(p, coal.Ellipsoid(*np.asarray(sq.semi_axes[0], np.float64)),
                              sq.center[0], sq.rotation[0])
        assert got[0] == pytest.approx(box_ref, abs=1e-6)
        assert got[1] == pytest.approx(ell_ref, abs=1e-6)
        rounded = jax.tree.map(lambda v: v[1], sq)
        exact = float(capsule_superquadric_separation(jaxdmp.sphere(p, 0.05), rounded).distance)
        assert exact - 1e-7 <= got[2] <= exact + 2e-4


def test_replay_with_solids_is_conservative_and_can_fail(arm, solid_world):
    """A sweep of the arm through the solids: MuJoCo sees contacts (the check can fail) and,
    at every step, its mesh distance is at least the library's (capsules against the exact
    solids) less the fit's tolerance."""
    world, _, _ = solid_world
    s = jm.scene(arm, MJCF, world)
    q0 = np.asarray(jaxdmp.scenarios.GEN3_NOMINAL, np.float64)
    q = np.linspace(q0, q0 + np.array([1.5, 0.5, 0.0, 0.3, 0.0, 0.5, 0.0]), 60)
    rep = jm.replay(s, q)
    assert rep.contacts.sum() > 0 and rep.min_library_distance < 0
    assert rep.worst_gap >= -TOL
    assert np.all(rep.mujoco_distance >= rep.library_distance - TOL)


def test_obstacles_split_into_mocap_capsules_and_static_solids():
    from jaxdmp import superquadrics

    sq = superquadrics.ellipsoid(np.array([[0.5, 0.0, 0.2], [0.1, 0.1, 0.1]]),
                                 np.full((2, 3), 0.1))
    world = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3)), np.array([0.1])),
                             superquadrics=sq, superquadric_mask=np.array([False, True]))
    a, _, r, mask = jm._obstacle_arrays(world)
    assert a.shape == (1, 3) and mask.all() and r[0] == 0.1
    kept, found = jm._solid_arrays(world)
    assert len(found) == 1 and found[0][0].name == "superquadric"
    np.testing.assert_allclose(found[0][1][0], [0.1, 0.1, 0.1])  # the present one's centre
    assert np.asarray(kept.superquadric_mask).tolist() == [True]
    assert jm._solid_arrays(jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3)), 0.1))) == (None, [])


def test_closed_loop_gives_the_controller_the_solids(arm, scenes):
    """closed_loop adds the scene's box to the Controller for the run and removes it after
    (superquadrics take the same path): a blind controller (gamma = 0, end effector only)
    drives the arm into it, MuJoCo counts those contacts, and the controller's clearance at
    each tick's measured q is the library's distance to the same box (the report, one tick
    later)."""
    from jaxdmp import boxes

    sc, _ = scenes
    q0, goal = np.asarray(sc.start[0, 0]), np.asarray(sc.goal[0, 0])
    mid = 0.5 * (np.asarray(arm.kinematics(q0).ee_pose[:3, 3]) + goal)
    world = jaxdmp.obstacles(None, boxes=boxes.box(
        (mid + [0.0, 0.0, -0.12])[None], np.array([[0.06, 0.06, 0.04]]), _rotation(5)[None]))
    s = jm.scene(arm, MJCF, world)
    ctl = jaxdmp.Controller(arm, jaxdmp.dmp_params(dim=3, form="hoffmann"),
                            jaxdmp.gains(gamma=0.0), capacity=8,
                            config=jaxdmp.ControlConfig(avoidance="ee"))
    res = jm.closed_loop(s, ctl, 60, 100.0, q0=q0, goal=goal)
    assert res.contacts.sum() > 0 and res.first_contact is not None
    np.testing.assert_allclose(res.clearance[1:], np.min(res.report.library_distance[:-1], -1),
                               atol=1e-6)
    assert not np.any(np.asarray(ctl.obstacles.box_mask))


@pytest.fixture(scope="module")
def loop(arm, scenes):
    if not hasattr(jaxdmp, "Controller"):
        pytest.skip("jaxdmp.Controller not available")
    sc, _ = scenes
    i = 0
    q0, goal = np.asarray(sc.start[i, 0]), np.asarray(sc.goal[i, 0])
    # One sphere well away from the motion (the run is contact-free; the obstacle sync runs).
    far = jaxdmp.sphere(np.array([[-0.4, -0.4, 0.3]]), np.array([0.05]))
    s = jm.scene(arm, MJCF, far)
    # End-effector avoidance only: the whole-arm step takes far longer to compile.
    ctl = jaxdmp.Controller(arm, jaxdmp.dmp_params(dim=3, form="hoffmann"),
                            jaxdmp.gains(gamma=1000.0), capacity=8,
                            config=jaxdmp.ControlConfig(avoidance="ee"))
    runs = {servo: jm.closed_loop(s, ctl, 100, 100.0, q0=q0, goal=goal, servo=servo)
            for servo in (True, False)}
    return arm, ctl, q0, goal, runs


def test_closed_loop_servos_track_the_controller(loop):
    arm, ctl, q0, goal, runs = loop
    for servo, res in runs.items():
        assert res.q.shape == (100, 7) and res.substeps == 5
        assert res.contacts.sum() == 0 and res.first_contact is None
        # Position servos: within 0.01 rad of the commanded trajectory; velocity servos (a
        # first-order lag behind the commanded rate): within 10 % of the fastest command.
        bound = 0.01 if servo else 0.1 * np.max(np.abs(res.qdot))
        assert np.max(res.tracking_error) < bound, servo
        # MuJoCo's end effector follows the controller's DMP target and heads to the goal.
        ee = np.asarray(arm.kinematics(res.q).ee_pose[:, :3, 3])
        assert np.max(np.linalg.norm(ee - res.x, axis=-1)) < 0.02
        x0 = np.asarray(arm.kinematics(q0).ee_pose[:3, 3])
        assert np.linalg.norm(ee[-1] - goal) < 0.5 * np.linalg.norm(x0 - goal)
        assert np.all(res.report.mujoco_distance >= res.report.library_distance - TOL)
        assert res.rate_hz > 0 and np.all(res.controller_s > 0) and np.all(res.physics_s > 0)
    assert not np.any(np.asarray(ctl.obstacles.mask))  # the run's obstacles were removed


def test_reference_feedback_runs_the_controllers_own_loop(loop):
    """feedback="reference": the controller is fed the servos' reference, so its commands are
    those of the same controller stepped on its own targets without MuJoCo (q <- q_target),
    while MuJoCo's arm tracks them (position servos) and stays contact-free."""
    arm, ctl, q0, goal, _ = loop
    far = jaxdmp.sphere(np.array([[-0.4, -0.4, 0.3]]), np.array([0.05]))
    s = jm.scene(arm, MJCF, far)
    res = jm.closed_loop(s, ctl, 60, 100.0, q0=q0, goal=goal, feedback="reference")
    ctl.reset(q0, goal)
    q, targets = q0, []
    handle = ctl.add_sphere(np.array([-0.4, -0.4, 0.3]), 0.05)
    for _ in range(60):
        q = np.asarray(ctl.step(q, None, dt=0.01).q_target)
        targets.append(q)
    ctl.remove(handle)
    np.testing.assert_allclose(res.q_target, np.asarray(targets), atol=1e-5)
    assert res.contacts.sum() == 0 and np.max(res.tracking_error) < 0.01
    with pytest.raises(ValueError, match="feedback"):
        jm.closed_loop(s, ctl, 5, 100.0, q0=q0, goal=goal, feedback="x")
    with pytest.raises(ValueError, match="position servos"):
        jm.closed_loop(s, ctl, 5, 100.0, q0=q0, goal=goal, servo=False, feedback="reference")


def test_errors(arm):
    with pytest.raises(ValueError, match="link_bodies"):
        jm.scene(arm, MJCF, None, link_bodies={"bracelet_link": "no_such_body"})
    with pytest.raises(TypeError, match="obstacles"):
        jm.scene(arm, MJCF, np.zeros((2, 3)))
    s = jm.scene(arm, MJCF, None)
    with pytest.raises(ValueError, match="trajectory"):
        jm.replay(s, np.zeros((5, 6)))
    with pytest.raises(ValueError, match="rate_hz"):
        jm.closed_loop(s, object(), 10, 1000.0, q0=np.zeros(7), goal=np.zeros(3))
    with pytest.raises(ValueError, match="servo"):
        jm.closed_loop(s, object(), 10, 100.0, q0=np.zeros(7), goal=np.zeros(3), servo="x")
