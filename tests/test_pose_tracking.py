"""Pose tracking: an orientation DMP beside the position DMP, one 6-D damped least squares
(`Scenario.goal_orientation`, `ControlConfig.orientation_weight`).

References: rotation matrices from pytransform3d, the arm's FK rotation (checked against
pytorch-kinematics in test_kinematics), angles by NumPy (arccos of the trace), the open-loop
orientation DMP of `jaxdmp.orientation` (checked against movement_primitives in
test_orientation), NumPy link-sphere distances, central finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pytransform3d import rotations as pr

import jaxdmp
from jaxdmp import ControlConfig, dmp_params, gains, rollout, scenario
from jaxdmp import orientation as ori

DT = 0.01
Q0 = np.array([[0.0, 0.3, 0.0, 1.8, 0.0, 0.9, 1.57]])


@pytest.fixture(scope="module")
def arm():
    return jaxdmp.kinova_gen3_arm()


@pytest.fixture(scope="module")
def task(arm):
    """A goal 19 cm away and a goal orientation 0.73 rad from the start's."""
    pose = np.asarray(arm.kinematics(Q0).ee_pose[0])
    goal = pose[:3, 3] + np.array([0.05, 0.15, -0.1])
    r_goal = pr.matrix_from_euler([0.4, -0.3, 0.5], 0, 1, 2, True) @ pose[:3, :3]
    return pose, goal, r_goal


def empty_world():
    return jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3)), np.zeros(1)), mask=np.zeros(1, bool))


def angle(r_a, r_b):
    """Rotation angle between matrices (..., 3, 3), NumPy."""
    c = (np.trace(np.swapaxes(r_a, -1, -2) @ r_b, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def test_quaternion_from_matrix_against_pytransform3d():
    rng = np.random.default_rng(0)
    quats = [pr.random_quaternion(rng) for _ in range(200)]
    # Angles near pi and near 0, and the four branches of Shepperd's method.
    quats += [np.array([np.cos(a / 2), *(np.sin(a / 2) * axis)])
              for a in (np.pi, np.pi - 1e-9, 1e-9, 0.0)
              for axis in np.eye(3)]
    mats = np.stack([pr.matrix_from_quaternion(q) for q in quats])
    got = np.asarray(ori.quat_from_matrix(jnp.asarray(mats)))
    ref = np.stack([pr.quaternion_from_matrix(m) for m in mats])
    sign = np.sign(np.sum(got * ref, -1, keepdims=True))
    np.testing.assert_allclose(got, sign * ref, atol=1e-12)
    # Finite gradients at angle pi (the branch switch) and at the identity.
    for m in (mats[-12], np.eye(3)):
        g = jax.jacobian(ori.quat_from_matrix)(jnp.asarray(m))
        assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.parametrize("avoidance", ["ee", "safe"])
def test_the_pose_converges_and_the_orientation_is_free_without_it(arm, task, avoidance):
    pose, goal, r_goal = task
    q_goal = pr.quaternion_from_matrix(r_goal)
    cfg = ControlConfig(avoidance=avoidance)
    free = rollout(dmp_params(), gains(), scenario(Q0, goal[None], empty_world()), 200, DT,
                   arm=arm, config=cfg)
    tracked = rollout(dmp_params(), gains(), scenario(Q0, goal[None], empty_world(),
                                                      goal_orientation=q_goal[None]),
                      200, DT, arm=arm, config=cfg)
    for tr, max_angle in ((free, None), (tracked, 2e-3)):
        end = np.asarray(arm.kinematics(tr.q[-1]).ee_pose[0])
        assert np.linalg.norm(end[:3, 3] - goal) < 1e-3
        a = angle(end[:3, :3], r_goal)
        if max_angle is None:
            assert a > 0.4  # nothing turned the hand toward the goal orientation
        else:
            assert a < max_angle  # measured 2.1e-4 rad after 2 s
    assert free.orientation is None and tracked.orientation.shape == (200, 1, 4)
    # The record's quaternion is the hand's (FK after each step, to first order in dt).
    fk = np.asarray(arm.kinematics(tracked.q[:, 0]).ee_pose[:, :3, :3])
    rec = np.stack([pr.matrix_from_quaternion(q) for q in np.asarray(tracked.orientation[:, 0])])
    assert angle(fk, rec).max() < 2e-3


def test_the_hand_follows_the_orientation_dmp(arm, task):
    """With the DMP inside the arm's speed limits (tau = 2 s), the closed loop realises the
    orientation DMP: the hand within 0.02 rad of the open-loop `orientation_rollout` from the
    same start on a 0.74 rad turn (the 6-D DLS's damping lags it: measured 11.5 mrad at
    the default weight 1, 1.6 mrad at 3, 94 mrad at 0.3)."""
    pose, goal, r_goal = task
    q_goal = pr.quaternion_from_matrix(r_goal)
    p = dmp_params(tau=2.0)
    tr = rollout(p, gains(), scenario(Q0, goal[None], empty_world(),
                                      goal_orientation=q_goal[None]),
                 150, DT, arm=arm, config=ControlConfig(avoidance="ee"))
    q_start = pr.quaternion_from_matrix(pose[:3, :3])
    ref = ori.orientation_rollout(p, q_start, q_goal, DT, 150)
    fk = np.asarray(arm.kinematics(tr.q[:, 0]).ee_pose[:, :3, :3])
    ref_m = np.stack([pr.matrix_from_quaternion(q) for q in np.asarray(ref.q)])
    assert angle(fk, ref_m).max() < 2e-2
    assert angle(fk[-1], r_goal) < angle(pose[:3, :3], r_goal) / 2


def test_pose_tracking_keeps_the_links_out(arm, task):
    """A sphere on the straight path, 4 cm before the goal: the safety layer holds every
    link at d_safe while the orientation is tracked (the links start 6 cm from it)."""
    pose, goal, r_goal = task
    centre = pose[:3, 3] + 0.8 * (goal - pose[:3, 3])
    obs = jaxdmp.obstacles(jaxdmp.sphere(centre[None], np.array([0.03])))
    g = gains()
    tr = rollout(dmp_params(), g, scenario(Q0, goal[None], obs,
                                           goal_orientation=pr.quaternion_from_matrix(
                                               r_goal)[None]),
                 200, DT, arm=arm, config=ControlConfig())
    caps = arm.kinematics(tr.q[:, 0]).capsules
    a, b, r = (np.asarray(u) for u in (caps.a, caps.b, caps.radius))
    d = b - a
    t = np.clip(np.einsum("...i,...i", centre - a, d)
                / np.maximum(np.einsum("...i,...i", d, d), 1e-300), 0.0, 1.0)
    clear = (np.linalg.norm(a + t[..., None] * d - centre, axis=-1) - r - 0.03).min(-1)
    assert clear[0] > 0.05
    assert clear.min() > float(g.d_safe) - 1e-4


def test_gradient_through_the_pose_task(arm, task):
    """d (final orientation error) / d (the orientation DMP's stiffness K),
    through a short rollout, against central differences."""
    pose, goal, r_goal = task
    q_goal = jnp.asarray(pr.quaternion_from_matrix(r_goal))
    sc = scenario(Q0, goal[None], empty_world(), goal_orientation=q_goal[None])
    cfg = ControlConfig(avoidance="ee")

    def loss(k):
        odmp = dmp_params(K=k)
        tr = rollout(dmp_params(), gains(), sc, 12, DT, arm=arm, config=cfg, orientation_dmp=odmp)
        return jnp.sum(ori.quaternion_error(q_goal, tr.orientation[-1, 0]) ** 2)

    k = 156.25
    g = jax.grad(loss)(k)
    h = 1e-3
    fd = (loss(k + h) - loss(k - h)) / (2 * h)
    assert np.isfinite(g) and float(g) < 0  # a stiffer spring turns the hand further
    np.testing.assert_allclose(float(g), float(fd), rtol=1e-5)


def test_pose_tracking_bad_input(arm, task):
    pose, goal, r_goal = task
    obs = empty_world()
    with pytest.raises(ValueError, match="goal_orientation"):
        scenario(Q0, goal[None], obs, goal_orientation=np.zeros((1, 4)))
    with pytest.raises(ValueError, match="goal_orientation"):
        scenario(Q0, goal[None], obs, goal_orientation=np.ones((1, 3)))
    with pytest.raises(ValueError, match="free point"):
        scenario(np.zeros(3), goal, obs, goal_orientation=np.array([1.0, 0, 0, 0]))
    sc = scenario(Q0, goal[None], obs, goal_orientation=np.array([[1.0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="tau"):
        rollout(dmp_params(), gains(), sc, 5, DT, arm=arm, orientation_dmp=dmp_params(tau=2.0))
    with pytest.raises(ValueError, match="dimension 3"):
        rollout(dmp_params(), gains(), sc, 5, DT, arm=arm, orientation_dmp=dmp_params(dim=4))
    with pytest.raises(ValueError, match="no goal_orientation"):
        rollout(dmp_params(), gains(), scenario(Q0, goal[None], obs), 5, DT, arm=arm,
                orientation_dmp=dmp_params())
    with pytest.raises(ValueError, match="orientation_weight"):
        ControlConfig(orientation_weight=0.0)
    joint = scenario(Q0, Q0, obs, goal_orientation=np.array([[1.0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="Cartesian space"):
        rollout(dmp_params(dim=7), gains(), joint, 5, DT, arm=arm,
                config=ControlConfig(space="joint"))


def test_controller_tracks_the_pose_as_the_rollout(arm, task):
    """The Controller fed its own q_target reproduces the pose-tracking rollout step for
    step; set_goal changes the goal orientation; measured rates drive omega = tau J_w qd."""
    pose, goal, r_goal = task
    q_goal = pr.quaternion_from_matrix(r_goal)
    obs = jaxdmp.obstacles(jaxdmp.sphere(np.array([[0.3, 0.3, 0.9]]), np.array([0.05])))
    cfg = ControlConfig()
    tr = rollout(dmp_params(), gains(), scenario(Q0, goal[None], obs,
                                                 goal_orientation=q_goal[None]),
                 30, DT, arm=arm, config=cfg)
    ctl = jaxdmp.Controller(arm, dmp_params(), gains(), capacity=4, config=cfg, dt=DT,
                            dtype=np.float64)
    ctl.add_sphere([0.3, 0.3, 0.9], 0.05)
    ctl.reset(Q0[0], goal, goal_orientation=q_goal)
    q = Q0[0].copy()
    for k in range(30):
        cmd = ctl.step(q)
        np.testing.assert_allclose(cmd.q_target, np.asarray(tr.q[k, 0]), atol=1e-10)
        np.testing.assert_allclose(cmd.orientation, np.asarray(tr.orientation[k, 0]),
                                   atol=1e-10)
        q = cmd.q_target
    ctl.set_goal(goal, goal_orientation=[1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(np.asarray(ctl.state.goal_orientation), [[1.0, 0, 0, 0]])
    # Measured rates: the step from qd equals the step from a state whose v and omega were
    # set by hand to tau J_p(q) qd and tau J_w(q) qd (tau = 1).
    qd = np.linspace(-0.2, 0.3, 7)
    ctl.reset(Q0[0], goal, goal_orientation=q_goal)
    measured = ctl.step(Q0[0], qd)
    jac = np.asarray(arm.kinematics(Q0[0]).ee_jacobian)
    ctl.reset(Q0[0], goal, goal_orientation=q_goal)
    ctl.state = ctl.state._replace(v=jnp.asarray((jac[:3] @ qd)[None]),
                                   omega=jnp.asarray((jac[3:] @ qd)[None]))
    by_hand = ctl.step(Q0[0])
    np.testing.assert_allclose(measured.qdot, by_hand.qdot, atol=1e-12)
    ctl.reset(Q0[0], goal, goal_orientation=q_goal)
    assert np.abs(ctl.step(Q0[0]).qdot - measured.qdot).max() > 1e-3  # qd mattered
    plain = jaxdmp.Controller(arm, dmp_params(), gains(), capacity=2, config=cfg, dt=DT)
    plain.reset(Q0[0], goal)
    with pytest.raises(ValueError, match="starts tracking"):
        plain.set_goal(goal, goal_orientation=q_goal)
    joint = jaxdmp.Controller(arm, dmp_params(dim=7), gains(), capacity=2, dt=DT,
                              config=ControlConfig(space="joint"))
    with pytest.raises(ValueError, match="Cartesian space"):
        joint.reset(Q0[0], Q0[0], goal_orientation=q_goal)
