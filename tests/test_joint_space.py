"""Joint-space DMPs on an arm (`ControlConfig(space="joint")`): the DMP drives q directly.

References: a NumPy semi-implicit Euler integration of the Hoffmann DMP written out here, a
minimum-jerk joint demonstration, NumPy point-segment distances from the arm's capsules (the
link-obstacle clearance), the Gen3's joint limits, and the rollout for the Controller."""

import numpy as np
import pytest

import jaxdmp
from jaxdmp import ControlConfig, dmp_params, gains, imitate, rollout, scenario

DT = 0.01
Q0 = np.array([[0.0, 0.3, 0.0, 1.8, 0.0, 0.9, 1.57]])
QG = np.array([[0.9, 0.7, 0.2, 1.3, 0.1, 1.0, 1.2]])


@pytest.fixture(scope="module")
def arm():
    return jaxdmp.kinova_gen3_arm()


def empty_world():
    return jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3)), np.zeros(1)), mask=np.zeros(1, bool))


def np_hoffmann(p, x0, goal, dt, steps):
    """Semi-implicit Euler of tau v' = K (g - x) - D v - K (g - x0) s + K f(s), tau x' = v,
    s <- s exp(-alpha dt / tau), for one DMP, in NumPy."""
    K, D, alpha, tau = (float(np.asarray(a)) for a in (p.K, p.D, p.alpha, p.tau))
    x0, goal = np.asarray(x0, float), np.asarray(goal, float)
    w, c, h = (np.asarray(a, float) for a in (p.weights, p.centres, p.widths))
    x, v, s = x0.copy(), np.zeros_like(x0), 1.0
    out = []
    for _ in range(steps):
        psi = np.exp(-h * (s - c) ** 2)
        f = s * (w @ psi) / psi.sum()
        vdot = (K * (goal - x) - D * v - K * (goal - x0) * s + K * f) / tau
        v = v + dt * vdot
        x = x + dt * v / tau
        s *= np.exp(-alpha * dt / tau)
        out.append(x.copy())
    return np.array(out)


def min_jerk(q0, q1, n):
    t = np.linspace(0.0, 1.0, n)[:, None]
    return q0 + (q1 - q0) * (10 * t**3 - 15 * t**4 + 6 * t**5)


def link_clearance(arm, q, centre, radius):
    """min over links of |segment - centre| - r_link - r, NumPy, per configuration (T,)."""
    caps = arm.kinematics(q).capsules
    a, b, r = (np.asarray(u, float) for u in (caps.a, caps.b, caps.radius))
    d = b - a
    t = np.clip(np.einsum("...i,...i", centre - a, d)
                / np.maximum(np.einsum("...i,...i", d, d), 1e-300), 0.0, 1.0)
    gap = np.linalg.norm(a + t[..., None] * d - centre, axis=-1)
    return (gap - r - radius).min(-1)


def test_joint_dmp_is_the_dmp_on_q(arm):
    """Without obstacles and inside every limit, the arm's joints follow the DMP exactly."""
    rng = np.random.default_rng(3)
    p = dmp_params(dim=7, n_basis=8, weights=0.05 * rng.normal(size=(7, 8)), tau=2.0)
    steps = 80
    tr = rollout(p, gains(), scenario(Q0, QG, empty_world()), steps, DT, arm=arm,
                 config=ControlConfig(space="joint", avoidance="ee"))
    ref = np_hoffmann(p, Q0[0], QG[0], DT, steps)
    # The reference stays inside the velocity limits, so nothing scales the command.
    assert np.abs(np.diff(ref, axis=0) / DT).max() < float(np.min(arm.qd_max))
    np.testing.assert_allclose(np.asarray(tr.q[:, 0]), ref, rtol=0, atol=1e-12)
    # v is the scaled velocity tau dq/dt (tau = 2 s).
    np.testing.assert_allclose(np.asarray(tr.v[:, 0]),
                               2.0 * np.diff(np.concatenate([Q0, ref]), axis=0) / DT, atol=1e-9)
    assert tr.v.shape == (steps, 1, 7) and tr.goal.shape == (steps, 1, 7)
    # x is the end effector: FK of q (the record's first-order prediction, O(dt^2) per step).
    fk = np.asarray(arm.kinematics(tr.q[:, 0]).ee_pose[..., :3, 3])
    assert np.abs(np.asarray(tr.x[:, 0]) - fk).max() < 2e-3


def test_joint_dmp_against_movement_primitives(arm):
    """movement_primitives' DMP with 7 dimensions, open loop (Euler at int_dt = dt), is the
    arm's joint trajectory in the seed's simplified form (no phase terms: movement_primitives'
    end-of-step phase does not enter), to rounding. K = alpha_y beta_y, D = alpha_y."""
    from movement_primitives.dmp import DMP

    ref = DMP(7, execution_time=2.0, dt=DT, n_weights_per_dim=10, smooth_scaling=False,
              int_dt=DT)
    goal = Q0 + 0.3 * (QG - Q0)  # the simplified form starts fast: inside qd_max
    ref.configure(start_y=Q0[0], goal_y=goal[0])
    t, y = ref.open_loop(step_function="euler")
    assert np.abs(np.diff(y, axis=0) / DT).max() < float(np.min(arm.qd_max))
    alpha_y, beta_y = float(np.mean(ref.alpha_y)), float(np.mean(ref.beta_y))
    p = dmp_params(dim=7, form="simplified", K=alpha_y * beta_y, D=alpha_y, tau=2.0)
    tr = rollout(p, gains(), scenario(Q0, goal, empty_world()), len(t) - 1, DT, arm=arm,
                 config=ControlConfig(space="joint", avoidance="ee"))
    np.testing.assert_allclose(np.asarray(tr.q[:, 0]), y[1:], rtol=0, atol=1e-12)


def test_joint_imitation_reproduces_the_demonstration(arm):
    """A joint-space minimum-jerk demonstration (2 s, 201 samples: its peak speed, 0.84
    rad/s, inside the Gen3's limits), imitated with 40 bases and replayed on the arm: the
    joints are the learned DMP's (the NumPy integration, 1e-12) and within 10 mrad of the
    demonstration on a 0.9 rad motion (measured 7.2 mrad; the basis's approximation error:
    20 bases 22 mrad, 80 bases 3.1 mrad, unchanged by halving dt)."""
    demo = min_jerk(Q0[0], QG[0], 201)
    p = imitate(demo, DT, n_basis=40)
    assert p.dim == 7
    tr = rollout(p, gains(), scenario(demo[:1], demo[-1:], empty_world()), 200, DT, arm=arm,
                 config=ControlConfig(space="joint", avoidance="ee"))
    q = np.asarray(tr.q[:, 0])
    np.testing.assert_allclose(q, np_hoffmann(p, demo[0], demo[-1], DT, 200), atol=1e-12)
    assert np.abs(q - demo[1:]).max() < 1e-2


@pytest.fixture(scope="module")
def blocked(arm):
    """A sphere on the end effector's path of the unobstructed joint motion."""
    p = dmp_params(dim=7)
    free = rollout(p, gains(), scenario(Q0, QG, empty_world()), 300, DT, arm=arm,
                   config=ControlConfig(space="joint", avoidance="ee"))
    centre = np.asarray(free.x[120, 0])
    return p, centre, 0.05


@pytest.mark.parametrize("avoidance", ["ee", "push", "safe"])
def test_joint_space_avoidance_keeps_links_out(arm, blocked, avoidance):
    p, centre, radius = blocked
    obs = jaxdmp.obstacles(jaxdmp.sphere(centre[None], np.array([radius])))
    g = gains()
    tr = rollout(p, g, scenario(Q0, QG, obs), 300, DT, arm=arm,
                 config=ControlConfig(space="joint", avoidance=avoidance))
    q = np.asarray(tr.q[:, 0])
    clear = link_clearance(arm, q, centre, radius)
    assert np.all(np.isfinite(q))
    if avoidance == "ee":  # nothing avoids in joint space: the links go through the sphere
        assert clear.min() < -0.05
    elif avoidance == "push":  # a soft push, out of contact on this scene
        assert clear.min() > 0.0
    else:  # the dampers stop every link at d_safe
        assert clear.min() > float(g.d_safe) - 1e-4
    # The recorded clearance is the links' (before each step) on this sphere-only scene.
    np.testing.assert_allclose(np.asarray(tr.clearance[1:, 0]), clear[:-1], atol=1e-9)
    lo, hi = np.asarray(arm.q_lower), np.asarray(arm.q_upper)
    lim = np.asarray(arm.limited)
    assert np.all((q[:, lim] >= lo[lim] - 1e-9) & (q[:, lim] <= hi[lim] + 1e-9))


@pytest.mark.parametrize("avoidance", ["push", "safe"])
def test_joint_limits_hold_against_an_overshooting_dmp(arm, avoidance):
    """Forcing weights that drive joint 2 (joint index 1, limit +-2.24 rad) past its upper
    limit on the way to a goal just inside it: clamped ("push") or stopped by the
    position-limit damper ("safe"), never beyond."""
    j = 1
    hi = float(np.asarray(arm.q_upper)[j])
    q0, qg = Q0.copy(), Q0.copy()
    q0[0, j], qg[0, j] = hi - 0.3, hi - 0.02
    w = np.zeros((7, 8))
    w[j] = 2.0  # f(s) K: a large push beyond the goal early in the motion
    p = dmp_params(dim=7, n_basis=8, weights=w)
    free = np_hoffmann(p, q0[0], qg[0], DT, 200)
    assert free[:, j].max() > hi + 0.1  # the unconstrained DMP crosses the limit
    tr = rollout(p, gains(), scenario(q0, qg, empty_world()), 200, DT, arm=arm,
                 config=ControlConfig(space="joint", avoidance=avoidance))
    q = np.asarray(tr.q[:, 0, j])
    assert q.max() <= hi + 1e-9
    assert np.abs(np.asarray(tr.qdot[:, 0])).max(0).max() <= float(np.max(arm.qd_max)) + 1e-9


def test_controller_in_joint_space_equals_rollout(arm, blocked):
    p, centre, radius = blocked
    obs = jaxdmp.obstacles(jaxdmp.sphere(centre[None], np.array([radius])))
    cfg = ControlConfig(space="joint")
    tr = rollout(p, gains(), scenario(Q0, QG, obs), 40, DT, arm=arm, config=cfg)
    ctl = jaxdmp.Controller(arm, p, gains(), capacity=4, config=cfg, dt=DT, dtype=np.float64)
    ctl.add_sphere(centre, radius)
    ctl.reset(Q0[0], QG[0])
    q = Q0[0].copy()
    for k in range(40):
        cmd = ctl.step(q)
        np.testing.assert_allclose(cmd.q_target, np.asarray(tr.q[k, 0]), atol=1e-12)
        q = cmd.q_target
    # Measured rates drive the DMP's velocity: v = tau qd.
    qd = np.linspace(-0.2, 0.3, 7)
    ctl.reset(Q0[0], QG[0])
    ctl.step(Q0[0], qd)
    state = ctl.state
    assert state.v.shape == (1, 7) and state.x0.shape == (1, 7)
    # The step started from v = tau qd (tau = 1): at s = 1 and q = x0 the spring and the
    # Hoffmann term cancel (K (g - x) - K (g - x0) s = 0; no weights), so tau v' = -D v.
    D = 25.0
    np.testing.assert_allclose(np.asarray(state.v[0]), qd - DT * D * qd, atol=1e-12)


def test_joint_space_bad_input(arm):
    obs = empty_world()
    p7, p3 = dmp_params(dim=7), dmp_params(dim=3)
    joint = ControlConfig(space="joint")
    with pytest.raises(ValueError, match="dimension 7"):
        rollout(p3, gains(), scenario(Q0, QG, obs), 5, DT, arm=arm, config=joint)
    with pytest.raises(ValueError, match="space='joint'"):
        rollout(p7, gains(), scenario(Q0, QG[:, :3], obs), 5, DT, arm=arm)
    with pytest.raises(ValueError, match="needs an arm"):
        rollout(p7, gains(), scenario(np.zeros(3), np.ones(3), obs), 5, DT, arm=None, config=joint)
    far = QG.copy()
    far[0, 1] = 3.0  # joint 2's limit is 2.24 rad
    with pytest.raises(ValueError, match="joint 1 of the joint-space goal"):
        rollout(p7, gains(), scenario(Q0, far, obs), 5, DT, arm=arm, config=joint)
    with pytest.raises(ValueError, match="goal: last axis"):
        rollout(p7, gains(), scenario(Q0, QG[:, :6], obs), 5, DT, arm=arm, config=joint)
    with pytest.raises(ValueError, match="space"):
        ControlConfig(space="task")
    with pytest.raises(ValueError, match="dimension 7"):
        jaxdmp.Controller(arm, p3, gains(), config=joint)
    ctl = jaxdmp.Controller(arm, p7, gains(), capacity=2, config=joint, dt=DT)
    with pytest.raises(ValueError, match="goal"):
        ctl.reset(Q0[0], QG[0, :3])
    with pytest.raises(ValueError, match="joint-space goal"):
        ctl.reset(Q0[0], far[0])
    with pytest.raises(ValueError, match="space='joint'"):
        jaxdmp.tuning.evaluate(p7, gains(), scenario(Q0, QG, obs), 10, DT, arm=arm, config=joint)
