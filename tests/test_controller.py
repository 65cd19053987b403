"""The real-time Controller and controller_step.

References: `rollout` (the batched scan; it shares only `control.arm_step` and the FK with
the controller: its own state carry, goal motion, x0 and phase), `jaxdmp.jacobian` (the
Gen3's geometric Jacobian from the chain, not the controller's component FK), the Controller
itself one robot at a time against the batched pure step, and JAX's own compilation events.
float64 throughout (conftest).
"""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdmp
from jaxdmp.monitor import MonitorConfig

Q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0])
DT, STEPS = 0.01, 20
CENTRES = np.array([[0.45, 0.12, 0.55], [0.35, -0.18, 0.35], [0.15, 0.25, 0.75],
                    [0.55, 0.05, 0.15], [-0.2, 0.3, 0.5], [0.6, -0.25, 0.6]])
RADII = np.array([0.05, 0.04, 0.06, 0.03, 0.05, 0.04])


@pytest.fixture(scope="module")
def model():
    arm = jaxdmp.kinova_gen3_arm()
    rng = np.random.default_rng(3)
    dmp = jaxdmp.dmp_params(n_basis=6, weights=rng.normal(0, 0.05, (3, 6)), tau=0.8,
                            dtype=np.float64)
    gains = jaxdmp.gains(dtype=np.float64)
    x0 = np.asarray(arm.kinematics(Q0).ee_pose[:3, 3])
    return arm, dmp, gains, x0 + np.array([0.05, 0.2, -0.15])


@pytest.fixture(scope="module")
def ctl(model):
    arm, dmp, gains, _ = model
    c = jaxdmp.Controller(arm, dmp, gains, capacity=16, dtype=np.float64, dt=DT)
    for centre, r in zip(CENTRES, RADII):
        c.add_sphere(centre, r)
    return c


def test_steps_fed_their_own_state_equal_rollout(model, ctl):
    """q = the last q_target, qd None: the rollout's trajectory, moving goal, whole arm."""
    arm, dmp, gains, goal = model
    gv = np.array([0.1, -0.05, 0.02])
    obs = jaxdmp.obstacles(jaxdmp.sphere(CENTRES, RADII))
    sc = jaxdmp.scenario(Q0[None], goal[None], obs, goal_velocity=gv[None])
    # remat off: no gradient here, and the rollout then calls arm_step without the prelude.
    traj = jaxdmp.rollout(dmp, gains, sc, STEPS, DT, arm=arm,
                          config=jaxdmp.ControlConfig(remat=False))
    ctl.reset(Q0, goal, goal_velocity=gv)
    q = Q0
    for i in range(STEPS):
        cmd = ctl.step(q)
        q = cmd.q_target
        np.testing.assert_allclose(cmd.q_target, traj.q[i, 0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(cmd.x, traj.x[i, 0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(cmd.qdot, traj.qdot[i, 0], rtol=0, atol=1e-8)
        np.testing.assert_allclose(cmd.clearance, traj.clearance[i, 0], rtol=0, atol=1e-10)
    assert isinstance(cmd.q_target, np.ndarray) and cmd.q_target.shape == (7,)
    assert float(np.min(traj.clearance)) < gains.margin  # the whole-arm term acted
    assert np.linalg.norm(traj.q[-1, 0] - Q0) > 0.05  # the arm moved


def test_moving_obstacle_with_velocity_equals_rollout(model):
    """An obstacle moved every step and given its velocity (`move(..., velocity=)`): the
    rollout's linear obstacle motion (Scenario.obstacle_velocity), step for step; the
    safety layer's dampers count the velocity (the same run without it differs)."""
    arm, dmp, gains, goal = model
    x0 = np.asarray(arm.kinematics(Q0).ee_pose[:3, 3])
    centre = x0 + np.array([0.0, 0.12, 0.0])  # beside the hand, approaching it
    vel = np.array([0.0, -0.4, 0.0])
    obs = jaxdmp.obstacles(jaxdmp.sphere(centre[None], np.array([0.04])), capacity=4)
    sc = jaxdmp.scenario(Q0[None], goal[None], obs, obstacle_velocity=np.pad(
        vel[None], ((0, 3), (0, 0))))
    traj = jaxdmp.rollout(dmp, gains, sc, STEPS, DT, arm=arm,
                          config=jaxdmp.ControlConfig(remat=False))
    c = jaxdmp.Controller(arm, dmp, gains, capacity=4, dtype=np.float64, dt=DT,
                          monitor_config=None)
    h = c.add_sphere(centre, 0.04, velocity=vel)
    c.reset(Q0, goal)
    q = Q0
    for i in range(STEPS):
        c.move(h, centre + i * DT * vel)
        cmd = c.step(q)
        q = cmd.q_target
        np.testing.assert_allclose(cmd.q_target, traj.q[i, 0], rtol=0, atol=1e-10)
    c.reset(Q0, goal)
    c.move(h, centre, velocity=np.zeros(3))
    static = c.step(Q0)
    assert np.max(np.abs(static.qdot - traj.qdot[0, 0])) > 1e-4


def test_measured_qd_drives_v(model, ctl):
    """The step with measured qd equals the step whose carried v is tau J(q) qd, J from
    `jaxdmp.jacobian` of the chain (the end effector is end_effector_link's origin)."""
    arm, dmp, gains, goal = model
    rng = np.random.default_rng(0)
    q = Q0 + rng.normal(0, 0.05, 7)
    qd = rng.normal(0, 0.3, 7)
    jac = np.asarray(jaxdmp.jacobian(arm.chain, q, "end_effector_link"))[:3]
    v_ref = float(dmp.tau) * jac @ qd
    ctl.reset(Q0, goal)
    measured = ctl.step(q, qd)
    ctl.reset(Q0, goal)
    ctl.state = ctl.state._replace(v=v_ref[None])
    carried = ctl.step(q)
    for name in ("qdot", "q_target", "x", "v", "field", "clearance"):
        np.testing.assert_allclose(getattr(measured, name), getattr(carried, name), rtol=0,
                                   atol=1e-10, err_msg=name)
    ctl.reset(Q0, goal)
    still = ctl.step(q)  # v = 0 carried: the test can tell the difference
    assert np.max(np.abs(still.qdot - measured.qdot)) > 1e-3


def test_batch_of_robots_equals_each_robot(model, ctl):
    """controller_step on (B, 1, dof) robots with their own scenes = the Controller per robot."""
    arm, dmp, gains, goal = model
    rng = np.random.default_rng(1)
    n, n_obs = 3, 4
    q0 = Q0 + rng.normal(0, 0.1, (n, 1, 7))
    goals = goal + rng.normal(0, 0.05, (n, 1, 3))
    centres = CENTRES[:n_obs] + rng.normal(0, 0.03, (n, n_obs, 3))
    radii = RADII[:n_obs] * rng.uniform(0.8, 1.2, (n, n_obs))
    q1, q2 = (q0 + rng.normal(0, 0.02, (n, 1, 7)) for _ in range(2))
    qd1, qd2 = (rng.normal(0, 0.2, (n, 1, 7)) for _ in range(2))
    obs = jaxdmp.obstacles(jaxdmp.sphere(centres, radii))
    state = jaxdmp.controller.controller_state(arm, dmp, q0, goals)
    step = lambda st, q, qd, dt: jaxdmp.controller_step(  # noqa: E731
        arm, dmp, gains, st, q, qd, goals, None, obs, dt, monitor_config=None)
    state, _ = step(state, q1, qd1, DT)
    state, cmd = step(state, q2, qd2, 0.5 * DT)
    assert cmd.distances is None
    for h in list(np.flatnonzero(ctl.monitor._mask)):
        ctl.remove(int(h))
    handles = [ctl.add_sphere(c, r) for c, r in zip(centres[0], radii[0])]
    for b in range(n):
        for h, c in zip(handles, centres[b]):
            ctl.move(h, c)
        for h in handles:  # radii change: remove and add (slots are reused)
            ctl.remove(h)
        handles = [ctl.add_sphere(c, r) for c, r in zip(centres[b], radii[b])]
        ctl.reset(q0[b, 0], goals[b, 0])
        ctl.step(q1[b, 0], qd1[b, 0])
        one = ctl.step(q2[b, 0], qd2[b, 0], dt=0.5 * DT)
        for name in ("qdot", "q_target", "x", "v", "field", "clearance"):
            np.testing.assert_allclose(getattr(one, name), np.asarray(getattr(cmd, name))[b, 0],
                                       rtol=0, atol=1e-10, err_msg=name)
    for h in handles:
        ctl.remove(h)
    for centre, r in zip(CENTRES, RADII):  # the module's scene again
        ctl.add_sphere(centre, r)


def test_distances_and_clearance_against_enumeration(model, ctl):
    """Command.distances and clearance at the measured q, against the oracle's capsule
    distances of the world link capsules (FK tested in test_kinematics)."""
    from tests import oracles

    arm, dmp, gains, goal = model
    q = Q0 + 0.1
    ctl.reset(Q0, goal)
    cmd = ctl.step(q)
    kin = arm.kinematics(q)
    a, b, r = (np.asarray(v) for v in (kin.capsules.a, kin.capsules.b, kin.capsules.radius))
    d = np.array([[oracles.capsule_distance(a[k], b[k], r[k], c, c, rc)
                   for c, rc in zip(CENTRES, RADII)] for k in range(arm.n_links)])
    np.testing.assert_allclose(cmd.distances.obstacle_distance, d.min(axis=1), atol=1e-10)
    pairs = [oracles.capsule_distance(a[i], b[i], r[i], a[j], b[j], r[j])
             for i, j in arm.self_pairs]
    np.testing.assert_allclose(cmd.distances.self_distance, pairs, atol=1e-10)
    x = np.asarray(kin.ee_pose[:3, 3])
    ee = np.linalg.norm(CENTRES - x, axis=1) - RADII
    np.testing.assert_allclose(cmd.clearance, min(d.min(), ee.min()), atol=1e-10)
    np.testing.assert_allclose(cmd.distances.clearance, min(d.min(), min(pairs)), atol=1e-10)


def test_no_recompile_across_scenes_goals_dt(model, ctl):
    arm, dmp, gains, goal = model
    ctl.reset(Q0, goal)
    ctl.step(Q0)
    ctl.step(Q0, np.zeros(7))
    compiles = []

    def listen(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        rng = np.random.default_rng(2)
        h = ctl.add_sphere([0.3, 0.3, 0.3], 0.05)
        ctl.add_capsule([0.6, -0.3, 0.2], [0.6, 0.3, 0.2], 0.03)
        for k in range(4):
            ctl.set_goal(goal + rng.normal(0, 0.05, 3), goal_velocity=rng.normal(0, 0.1, 3))
            ctl.move(h, rng.uniform(-0.5, 0.5, 3))
            q = Q0 + rng.normal(0, 0.05, 7)
            ctl.step(q, dt=DT * (1 + 0.5 * k))
            ctl.step(q, rng.normal(0, 0.1, 7), dt=0.002)
        ctl.remove(h)
        ctl.reset(Q0 + 0.1, goal - 0.05)
        ctl.step(Q0 + 0.1)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert compiles == []
    assert ctl._fn._cache_size() == 1


def test_bad_input_names_the_argument(model, ctl):
    arm, dmp, gains, goal = model
    ctl.reset(Q0, goal)
    with pytest.raises(ValueError, match="q: expected shape"):
        ctl.step(np.zeros(6))
    with pytest.raises(ValueError, match="q: values must be finite"):
        ctl.step(np.full(7, np.nan))
    with pytest.raises(ValueError, match="qd: expected shape"):
        ctl.step(Q0, np.zeros((1, 7)))
    with pytest.raises(ValueError, match="dt"):
        ctl.step(Q0, dt=-0.01)
    with pytest.raises(ValueError, match="dt = 5.0 s is too large"):
        ctl.step(Q0, dt=5.0)
    with pytest.raises(KeyError, match="no obstacle with handle 99"):
        ctl.move(99, [0.0, 0.0, 0.0])
    with pytest.raises(KeyError, match="handle 99"):
        ctl.remove(99)
    with pytest.raises(ValueError, match="goal: expected shape"):
        ctl.set_goal([0.1, 0.2])
    state = jaxdmp.controller.controller_state(arm, dmp, Q0[None], goal[None])
    obs = jaxdmp.obstacles(jaxdmp.sphere(CENTRES, RADII))
    with pytest.raises(ValueError, match="q: last axis must have size 7"):
        jaxdmp.controller_step(arm, dmp, gains, state, np.zeros((1, 6)), None, goal[None],
                               None, obs, DT)
    with pytest.raises(ValueError, match="q: values must be finite"):
        jaxdmp.controller_step(arm, dmp, gains, state, np.full((1, 7), np.nan), None,
                               goal[None], None, obs, DT)
    with pytest.raises(ValueError, match="dt"):
        jaxdmp.controller_step(arm, dmp, gains, state, Q0[None], None, goal[None], None, obs,
                               0.0)
    with pytest.raises(TypeError, match="state"):
        jaxdmp.controller_step(arm, dmp, gains, (1, 2), Q0[None], None, goal[None], None, obs,
                               DT)
    fresh = jaxdmp.Controller(arm, dmp, gains, capacity=2, spheres=True, dt=DT)
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(Q0)
    with pytest.raises(ValueError, match="spheres=True"):
        fresh.add_capsule([0.0, 0.0, 0.0], [0.1, 0.0, 0.0], 0.05)
    assert MonitorConfig() == ctl.monitor.config


def test_synchronous_dispatch_after_building_the_arm():
    """In a fresh process: allowed after kinova_gen3_arm() (no backend yet), in effect (a
    large computation is complete when its call returns), refused after a JAX array."""
    code = ("import jax, jaxdmp; from jaxdmp import _checks; "
            "arm = jaxdmp.kinova_gen3_arm(); started = _checks.backend_started(); "
            "jaxdmp.synchronous_dispatch(); "
            "m = jax.numpy.ones((600, 600)); f = jax.jit(lambda a: (a @ a) @ a); "
            "f(m).block_until_ready(); r = f(m); "
            "print(started, jax.config.read('jax_cpu_enable_async_dispatch'), r.is_ready(), "
            "arm.kinematics([0.0] * 7).ee_pose.shape)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=180, check=True).stdout
    assert out.split() == ["False", "False", "True", "(4,", "4)"]
    code = ("import jaxdmp; arm = jaxdmp.kinova_gen3_arm(); jaxdmp.gains(); "
            "jaxdmp.synchronous_dispatch()")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=180)
    assert res.returncode != 0 and "creating a JAX array counts" in res.stderr


def test_float32_stays_float32(model):
    arm, _, _, goal = model
    dmp32 = jaxdmp.dmp_params(dtype=np.float32)
    state = jaxdmp.controller.controller_state(arm, dmp32, Q0[None].astype(np.float32),
                                    goal[None].astype(np.float32))
    assert state.x0.dtype == jnp.float32 and state.s.dtype == jnp.float32


def test_accel_max_bounds_the_command_change(model):
    """ControlConfig(accel_max=a): every command is within a dt of the previous one per
    joint, or between it and rest (a stop is never refused); the first step starts from rest
    (the state's qdot at reset), where the unbounded controller jumps. Hand-derived boxes for
    `safety._rate_bounds`: the previous command +- the change, widened to keep 0, the
    position-limit dampers' box where they demand more."""
    from jaxdmp.safety import _rate_bounds

    lb, ub = np.full(4, -1.2), np.full(4, 1.2)
    lo, hi = _rate_bounds(lb, ub, np.array([0.0, 1.0, -1.0, 0.05]), 0.1)
    np.testing.assert_allclose(lo, [-0.1, 0.0, -1.1, -0.05], atol=1e-15)
    np.testing.assert_allclose(hi, [0.1, 1.1, 0.0, 0.15], atol=1e-15)
    lo, hi = _rate_bounds(np.array([0.6]), np.array([1.2]), np.array([-0.5]), 0.1)  # recovery
    np.testing.assert_allclose([lo[0], hi[0]], [0.6, 1.2])

    arm, dmp, gains, goal = model
    a = 5.0
    ctls = [jaxdmp.Controller(arm, dmp, gains, capacity=8, dtype=np.float64, dt=DT,
                              config=jaxdmp.ControlConfig(accel_max=v)) for v in (a, None)]
    for c in ctls:
        for centre, r in zip(CENTRES, RADII):
            c.add_sphere(centre, r)
        c.reset(Q0, goal)
    assert np.max(np.abs(ctls[1].step(Q0).qdot)) > 2 * a * DT  # unbounded: a jump from rest
    q, prev = Q0, np.zeros(7)
    for _ in range(STEPS):
        cmd = ctls[0].step(q)
        change = cmd.qdot - prev
        toward_rest = (cmd.qdot * prev >= 0) & (np.abs(cmd.qdot) <= np.abs(prev))
        assert np.all((np.abs(change) <= a * DT + 1e-9) | toward_rest), change
        prev, q = cmd.qdot, cmd.q_target
    assert np.linalg.norm(q - Q0) > 0.01  # it moved
    with pytest.raises(ValueError, match="accel_max"):
        jaxdmp.ControlConfig(accel_max=0.0)


def test_a_camera_frame_of_spheres_in_one_call(model, ctl):
    """`add_obstacles` takes a voxelised point cloud in one call and `remove` takes its
    handles back: the distances follow (oracle enumeration over the buffer's spheres and
    capsules), nothing recompiles while it fits."""
    from jaxdmp import point_clouds
    from tests import oracles

    arm, dmp, gains, goal = model
    ctl.reset(Q0, goal)
    ctl.step(Q0)
    kin = arm.kinematics(Q0)
    fore = np.asarray(0.5 * (kin.capsules.a[4] + kin.capsules.b[4]))
    cloud = fore + np.random.default_rng(5).uniform(-0.04, 0.04, (200, 3)) + [0.0, 0.0, 0.12]
    frame = point_clouds.voxel_spheres(cloud, 0.05, capacity=8).obstacles
    free = int(np.count_nonzero(~ctl.monitor._mask))
    n = int(np.count_nonzero(np.asarray(frame.mask)))
    assert 0 < n <= free  # the test's premise: no growth, so no recompile

    def expected():
        obs = ctl.obstacles
        on = np.asarray(obs.mask)
        a, b, r = (np.asarray(v) for v in (kin.capsules.a, kin.capsules.b,
                                          kin.capsules.radius))
        oa, ob, orad = (np.asarray(v)[on] for v in (obs.capsules.a, obs.capsules.b,
                                                    obs.capsules.radius))
        return np.array([min(oracles.capsule_distance(a[k], b[k], r[k], oa[j], ob[j], orad[j])
                             for j in range(len(orad))) for k in range(arm.n_links)])

    before = expected()
    cache = ctl._fn._cache_size()
    handles = ctl.add_obstacles(frame)
    assert handles.shape == (n,)
    cmd = ctl.step(Q0)
    np.testing.assert_allclose(cmd.distances.obstacle_distance, expected(), atol=1e-10)
    assert cmd.distances.obstacle_distance[4] < before[4]  # the cloud is nearest the forearm
    ctl.remove(handles)
    cmd = ctl.step(Q0)
    np.testing.assert_allclose(cmd.distances.obstacle_distance, before, atol=1e-10)
    assert ctl._fn._cache_size() == cache
    with pytest.raises(KeyError, match="handle"):
        ctl.remove(handles)  # already removed
