"""Closed-loop control and rollouts: free points and Gen3 arms.

References: an independent NumPy integration of the point system with Rodrigues steering,
hand-derived facts (straight-line DMP paths, limits), brute-force distances (tests/oracles),
and the contrast between end-effector-only and whole-arm avoidance on the same scene.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdmp
from jaxdmp.control import ControlConfig, gains
from jaxdmp.field import BETA_PYDMP, GAMMA_PYDMP
from jaxdmp.rollout import rollout, rollout_kernel, scenario
from jaxdmp.world import obstacles
from tests import oracles
from tests.test_field import rodrigues_reference

RNG = np.random.default_rng(3)
DT = 0.005


def sphere_obstacles(centres, radii, mask=None):
    return obstacles(jaxdmp.sphere(np.asarray(centres, float), np.asarray(radii, float)), mask)


# ------------------------------------------------------------------ free Cartesian point


def numpy_point_rollout(x0, goal, centres, radii, K, D, gamma, beta, steps, dt, ends=None):
    """Seed eq. 6 (simplified form, tau = 1) with the Rodrigues steering term of the closest
    surface points of sphere obstacles (capsules from `centres` to `ends` if given).
    The steering term, perpendicular to v, turns v by the angle dt |p| / |v| about v x p (a
    Rodrigues rotation matrix here), the turn capped at pi minus the turn-weighted mean of
    the obstacles' angles phi_i to v (for one obstacle: never past pointing away from it);
    then semi-implicit Euler for the spring-damper on the turned velocity. Written
    independently of jaxdmp."""
    x, v = np.array(x0, float), np.zeros(3)
    ends = centres if ends is None else ends
    xs = []
    for _ in range(steps):
        axis = ends - centres
        t = np.array([np.clip(np.dot(x - c, d) / np.dot(d, d), 0, 1) if np.dot(d, d) > 0
                      else 0.0 for c, d in zip(centres, axis)])
        on_axis = centres + t[:, None] * axis
        away = x - on_axis
        closest = on_axis + radii[:, None] * away / np.linalg.norm(away, axis=-1, keepdims=True)
        turned = v
        speed = np.linalg.norm(v)
        if speed > 0:
            terms, angles, phis = [], [], []
            for o in closest:  # one obstacle at a time: its term, its turn, its angle
                p_i = rodrigues_reference(x[None], v[None], o[None, None], np.array([gamma]),
                                          np.array([beta]))[0]
                a = o - x
                phis.append(np.arccos(np.clip(a @ v / (np.linalg.norm(a) * speed), -1, 1)))
                terms.append(p_i), angles.append(dt * np.linalg.norm(p_i) / speed)
            p = np.sum(terms, axis=0)
            total = dt * np.linalg.norm(p) / speed
            if sum(angles) > 0:
                mean = np.dot(angles, phis) / sum(angles)
                bound = np.pi - mean if gamma >= 0 else mean
                if total > bound:
                    p = p * bound / total
            if np.linalg.norm(p) > 0:
                k = np.cross(v, p)
                k /= np.linalg.norm(k)
                kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
                angle = dt * np.linalg.norm(p) / speed
                rot = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
                turned = rot @ v
        v = turned + dt * (K * (goal - x) - D * turned)
        x = x + dt * v
        xs.append(x.copy())
    return np.array(xs)


def test_steering_integration_is_stable_for_large_gains():
    """gamma = 1000, beta = 1, dt = 0.01 s: an explicit Euler step of the steering term grows
    |v| without bound (inf in ~75 steps); the exact rotation keeps everything finite."""
    dmp = jaxdmp.dmp_params(dim=3, form="simplified")
    obs = sphere_obstacles([[0.5, 0.02, 0.0], [0.3, -0.1, 0.05]], [0.05, 0.05])
    tr = rollout(dmp, gains(gamma=1000.0, beta=1.0), scenario(np.zeros(3), [1.0, 0, 0], obs),
                 300, 0.01)
    assert np.all(np.isfinite(np.asarray(tr.x))) and np.all(np.isfinite(np.asarray(tr.v)))
    assert np.max(np.linalg.norm(np.asarray(tr.v), axis=-1)) < 10.0


def test_steering_sweep_stays_within_the_dmp_energy_bound():
    """Issue 16: over a seeded sweep of gains (gamma 1 ... 1e4, beta 0 ... 10, a third with
    beta = 0) and obstacle sets (1, 5, 27 spheres around the path) x 5000 steps of dt = 0.01,
    no value is NaN and |v| never exceeds the DMP's own bound. Hand-derived bound: with
    E = |v|^2 / 2 + K |y|^2 / 2, y = x - g + (g - x0) s (the moving attractor of the Hoffmann
    form, no forcing), tau E' = -D |v|^2 - K alpha s y . (g - x0) and the steering term does no
    work (it is perpendicular to v), so sqrt(E) <= |g - x0| sqrt(K / 2) from rest, i.e.
    |v| <= sqrt(K) |g - x0|. Before the rotation bound and the splitting, gamma = 1000,
    beta = 0 sent 1721 of 2000 scenes past 10 m with |v| ~ 1e11."""
    rng = np.random.default_rng(16)
    B, K = 128, 156.25
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann", K=K, dtype=np.float32)
    for n_obs in (1, 5, 27):
        x0 = rng.uniform(-1, 1, (B, 3)).astype(np.float32)
        goal = rng.uniform(-1, 1, (B, 3)).astype(np.float32)
        lam = rng.uniform(0, 1, (B, n_obs, 1))
        centres = x0[:, None] + lam * (goal - x0)[:, None] + rng.normal(0, 0.1, (B, n_obs, 3))
        radii = rng.uniform(0.02, 0.2, (B, n_obs))
        obs = obstacles(jaxdmp.sphere(centres.astype(np.float32), radii.astype(np.float32)))
        gamma = (10 ** rng.uniform(0, 4, B)).astype(np.float32)
        beta = rng.uniform(0, 10, B).astype(np.float32)
        beta[::3] = 0.0
        tr = rollout(dmp, gains(gamma=gamma, beta=beta), scenario(x0, goal, obs), 5000, 0.01)
        x, v = np.asarray(tr.x), np.asarray(tr.v)
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(v))
        bound = np.sqrt(K) * np.linalg.norm(goal - x0, axis=-1)
        assert np.all(np.linalg.norm(v, axis=-1).max(axis=0) <= 1.01 * bound)
        # And every scene still ends at its goal.
        assert np.linalg.norm(x[-1] - goal, axis=-1).max() < 1e-3


def test_one_step_never_turns_past_pointing_away():
    """A sphere ahead and gamma = 1e5: the published term would turn v by ~30 rad in one
    step; the step turns it exactly to the direction pointing away from the obstacle's
    closest point (phi = pi), and with gamma = -1e5 straight at it (phi = 0)."""
    x0, goal = np.zeros(3), np.array([1.0, 0.0, 0.0])
    obs = sphere_obstacles([[0.3, 0.08, 0.0]], [0.05])
    dmp = jaxdmp.dmp_params(dim=3, form="simplified", K=100.0)
    state = jaxdmp.dmp.DMPState(np.zeros(3), np.array([0.5, 0.0, 0.0]), np.ones(()))
    closest = np.array([0.3, 0.08, 0.0]) - 0.05 * np.array([0.3, 0.08, 0.0]) / np.hypot(0.3, 0.08)
    for gamma, want in ((1e5, -closest), (-1e5, closest)):
        from jaxdmp.control import point_step
        new, rec = point_step(dmp, gains(gamma=gamma, beta=0.0), state, goal, x0, obs, 0.01,
                              ControlConfig())
        # Undo the spring-damper part of the step to see the turned velocity.
        turned = (np.asarray(new.v) - 0.01 * 100.0 * goal) / (1 - 0.01 * 20.0)
        unit = lambda u: u / np.linalg.norm(u)  # noqa: E731
        np.testing.assert_allclose(unit(turned), unit(want), atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(turned), 0.5, rtol=1e-12)


def test_point_rollout_matches_independent_numpy_integration():
    x0, goal = np.zeros(3), np.array([1.0, 0.0, 0.0])
    centres = np.array([[0.5, 0.05, 0.02], [0.7, -0.2, 0.1]])
    radii = np.array([0.1, 0.05])
    dmp = jaxdmp.dmp_params(dim=3, form="simplified", K=100.0)
    g = gains(gamma=GAMMA_PYDMP, beta=BETA_PYDMP)
    tr = rollout(dmp, g, scenario(x0, goal, sphere_obstacles(centres, radii)), 200, DT)
    # The first step starts at v = 0, where the steering term is 0 in both.
    want = numpy_point_rollout(x0, goal, centres, radii, 100.0, 20.0, GAMMA_PYDMP, BETA_PYDMP,
                               200, DT)
    np.testing.assert_allclose(tr.x, want, atol=1e-9)
    # gamma = 3e4, beta = 0, dt = 0.02: the turn bound is active.
    tr = rollout(dmp, gains(gamma=3e4, beta=0.0), scenario(x0, goal, sphere_obstacles(
        centres, radii)), 200, 0.02)
    want = numpy_point_rollout(x0, goal, centres, radii, 100.0, 20.0, 3e4, 0.0, 200, 0.02)
    np.testing.assert_allclose(tr.x, want, atol=1e-8)


def test_point_rollout_capsules_and_a_start_inside_match_numpy():
    """Capsule obstacles (one across the path, one around the start: from inside, the closest
    surface point lies ahead of the gap), float64, against the NumPy integration."""
    x0, goal = np.array([0.02, 0.01, 0.0]), np.array([1.0, 0.1, 0.0])
    a = np.array([[0.5, -0.3, 0.05], [-0.1, 0.0, -0.05]])
    b = np.array([[0.55, 0.3, 0.0], [0.1, 0.05, 0.05]])
    radii = np.array([0.05, 0.08])
    dmp = jaxdmp.dmp_params(dim=3, form="simplified", K=100.0)
    g = gains(gamma=GAMMA_PYDMP, beta=BETA_PYDMP)
    obs = obstacles(jaxdmp.Capsule(a, b, radii))
    tr = rollout(dmp, g, scenario(x0, goal, obs), 200, DT)
    want = numpy_point_rollout(x0, goal, a, radii, 100.0, 20.0, GAMMA_PYDMP, BETA_PYDMP, 200,
                               DT, ends=b)
    np.testing.assert_allclose(tr.x, want, atol=1e-9)
    assert float(tr.clearance[0]) < 0  # the start was inside


def random_rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.fixture(scope="module")
def point_batch():
    """One compiled point rollout reused by several tests: B scenarios with a sphere on the
    straight path (paths 1-1.5 m, radii 3-6 cm, 1-2.5 cm off the line: slightly off, since
    exactly head-on is the term's unstable equilibrium, tested for finiteness separately),
    each moved by a random rigid motion (the field is rotation-equivariant)."""
    B = 64
    length = RNG.uniform(1.0, 1.5, B)
    off = RNG.uniform(0.01, 0.025, B)
    radius = RNG.uniform(0.03, 0.06, B)
    frac = RNG.uniform(0.4, 0.6, B)
    rot = np.stack([random_rotation(RNG) for _ in range(B)])
    shift = RNG.uniform(-0.5, 0.5, (B, 3))
    move = lambda p: np.einsum("bij,bj->bi", rot, p) + shift  # noqa: E731
    x0 = move(np.zeros((B, 3)))
    goal = move(np.stack([length, 0 * length, 0 * length], -1))
    centre = move(np.stack([frac * length, off, 0 * length], -1))
    obs = sphere_obstacles(centre[:, None], radius[:, None])
    free = sphere_obstacles(centre[:, None], radius[:, None], mask=np.zeros((B, 1), bool))
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    run = lambda o, gamma: rollout(dmp, gains(gamma=gamma), scenario(x0, goal, o), 400, DT)  # noqa: E731
    return dict(x0=x0, goal=goal, centre=centre, radius=radius, run=run, obs=obs, free=free)


def test_point_converges_without_obstacles(point_batch):
    tr = point_batch["run"](point_batch["free"], GAMMA_PYDMP)
    err = np.linalg.norm(np.asarray(tr.x[-1]) - point_batch["goal"], axis=-1)
    assert err.max() < 1e-3


def test_gamma_zero_is_the_obstacle_free_path(point_batch):
    with_obs = point_batch["run"](point_batch["obs"], 0.0)
    without = point_batch["run"](point_batch["free"], 0.0)
    np.testing.assert_array_equal(with_obs.x, without.x)
    np.testing.assert_array_equal(with_obs.field, 0.0)
    # Hand-derived: from rest, the DMP without forcing moves on the straight line x0 -> g.
    x0, g = point_batch["x0"], point_batch["goal"]
    rel = np.asarray(without.x) - x0
    line = (g - x0) / np.linalg.norm(g - x0, axis=-1, keepdims=True)
    perp = rel - np.sum(rel * line, -1, keepdims=True) * line
    assert np.abs(perp).max() < 1e-12


def test_steering_avoids_the_sphere_it_would_hit(point_batch):
    c, r = point_batch["centre"], point_batch["radius"]

    def min_clearance(tr):  # brute force over the path, independent of the rollout's own
        d = np.linalg.norm(np.asarray(tr.x) - c[None], axis=-1) - r[None]
        return d.min(axis=0)

    hit = min_clearance(point_batch["run"](point_batch["obs"], 0.0))
    avoided_tr = point_batch["run"](point_batch["obs"], GAMMA_PYDMP)
    avoided = min_clearance(avoided_tr)
    assert np.all(hit < -0.005)
    assert np.all(avoided > 0.0), avoided.min()
    err = np.linalg.norm(np.asarray(avoided_tr.x[-1]) - point_batch["goal"], axis=-1)
    assert err.max() < 1e-3
    # The recorded clearance is the distance before each step to the (static) sphere.
    x_before = np.concatenate([point_batch["x0"][None], np.asarray(avoided_tr.x[:-1])])
    want = np.linalg.norm(x_before - c[None], axis=-1) - r[None]
    np.testing.assert_allclose(avoided_tr.clearance, want, atol=1e-12)


def test_moving_goal_and_moving_obstacle_point():
    x0, goal = np.zeros(3), np.array([0.8, 0.0, 0.0])
    steps = 600
    t = np.arange(steps) * DT
    goal_traj = goal + np.minimum(t, 1.0)[:, None] * np.array([0.0, 0.3, 0.1])
    obs = sphere_obstacles([[0.4, 0.6, 0.0]], [0.05])
    vel = np.array([[0.0, -0.4, 0.0]])
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    tr = rollout(dmp, gains(gamma=GAMMA_PYDMP), scenario(x0, goal, obs, obstacle_velocity=vel),
                 steps, DT, goal_traj=goal_traj)
    assert np.linalg.norm(np.asarray(tr.x[-1]) - goal_traj[-1]) < 1e-3
    np.testing.assert_allclose(tr.goal, goal_traj)
    # Clearance against the moving sphere, recomputed by hand.
    x_before = np.concatenate([x0[None], np.asarray(tr.x[:-1])])
    centre = np.array([0.4, 0.6, 0.0]) + t[:, None] * vel[0]
    np.testing.assert_allclose(tr.clearance, np.linalg.norm(x_before - centre, axis=-1) - 0.05,
                               atol=1e-12)


@pytest.mark.default_codegen
def test_thousands_of_random_point_scenarios_are_finite():
    """Obstacles on the exact straight line (head-on), at the start, at the goal, overlapping:
    values and gradients (gamma, beta, K) stay finite."""
    B, O = 2048, 4
    x0 = RNG.uniform(-1, 1, (B, 3))
    goal = RNG.uniform(-1, 1, (B, 3))
    kind = RNG.integers(0, 4, (B, O))
    lam = RNG.random((B, O, 1))
    centres = np.where(kind[..., None] == 0, x0[:, None] + lam * (goal - x0)[:, None],  # head-on
                       np.where(kind[..., None] == 1, x0[:, None],  # at the start
                                np.where(kind[..., None] == 2, goal[:, None],  # at the goal
                                         RNG.uniform(-1, 1, (B, O, 3)))))
    radii = RNG.uniform(0.0, 0.2, (B, O))
    obs = sphere_obstacles(centres, radii)
    sc = scenario(x0, goal, obs)

    def loss(gamma, beta, K):
        dmp = jaxdmp.dmp_params(dim=3, form="hoffmann", K=K)
        tr = rollout_kernel(None, dmp, gains(gamma=gamma, beta=beta), sc, 60, DT,
                                     ControlConfig(), None, None)
        return jnp.sum(tr.x) + jnp.sum(tr.clearance) + jnp.sum(tr.field), tr

    (val, tr), grads = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2), has_aux=True))(
        GAMMA_PYDMP, BETA_PYDMP, 100.0)
    for arr in (val, tr.x, tr.v, tr.field, tr.clearance, *grads):
        assert np.all(np.isfinite(np.asarray(arr)))


# ------------------------------------------------------------------ Gen3 arm


@pytest.fixture(scope="module")
def arm():
    return jaxdmp.kinova_gen3_arm()


Q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0])
ARM_STEPS, ARM_DT = 250, 0.01


@pytest.fixture(scope="module")
def arm_scenes(arm):
    """Four scenes in one batch, rolled out end-effector-only and whole-arm (two compiles).

    0: static goal, no obstacle; 1: a goal that moves for 1 s then stops; 2: a sphere placed
    where link 4 (forearm) passes when the arm moves obstacle-free, far from the end-effector
    path; 3: a singular start (arm stretched upright) with a goal near the workspace boundary.
    """
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    x0 = np.asarray(arm.kinematics(jnp.asarray(Q0)).ee_pose[:3, 3])
    goal = x0 + np.array([-0.1, 0.35, 0.1])
    empty = sphere_obstacles([[0.0, 0.0, 0.0]], [0.0], mask=np.zeros(1, bool))
    free = rollout(dmp, gains(), scenario(Q0[None], goal[None], empty), ARM_STEPS, ARM_DT,
                   arm=arm, config=ControlConfig(avoidance="ee"))
    caps = arm.kinematics(free.q[ARM_STEPS // 2, 0]).capsules
    centre = np.asarray(caps.a[4] + caps.b[4]) / 2  # the forearm mid-point at mid-motion

    t = np.arange(ARM_STEPS) * ARM_DT
    goals = np.stack([
        np.broadcast_to(goal, (ARM_STEPS, 3)),
        goal + np.minimum(t, 1.0)[:, None] * np.array([0.0, -0.2, 0.05]),
        np.broadcast_to(goal, (ARM_STEPS, 3)),
        np.broadcast_to([0.3, 0.1, 1.0], (ARM_STEPS, 3)),
    ], axis=1)[:, :, None, :]  # (T, B, A=1, 3)
    q0 = np.stack([Q0, Q0, Q0, np.zeros(7)])[:, None, :]
    mask = np.array([[False], [False], [True], [False]])
    obs = sphere_obstacles(np.broadcast_to(centre, (4, 1, 3)), np.full((4, 1), 0.04), mask)
    sc = scenario(q0, goals[0], obs)
    out = {}
    for whole in (False, True):
        out[whole] = rollout(dmp, gains(), sc, ARM_STEPS, ARM_DT, arm=arm,
                             config=ControlConfig(avoidance="push" if whole else "ee"),
                             goal_traj=goals)
    return dict(out=out, goals=goals, centre=centre, x0=x0, sc=sc, dmp=dmp)


def test_arm_steering_bounded_for_extreme_gains(arm, arm_scenes):
    """Issue 16 for the arm: gamma = 1e4, beta = 0 (the same compiled rollout as the
    fixture's, new gains only): finite joints within the velocity limits, and the per-step
    turn of the end-effector DMP's velocity never exceeds pi (it is bounded by the obstacle's
    own pi - phi)."""
    tr = rollout(arm_scenes["dmp"], gains(gamma=1e4, beta=0.0), arm_scenes["sc"], ARM_STEPS,
                 ARM_DT, arm=arm, config=ControlConfig(avoidance="push"),
                 goal_traj=arm_scenes["goals"])
    q, qd, v = np.asarray(tr.q), np.asarray(tr.qdot), np.asarray(tr.v)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(v))
    assert np.max(np.abs(qd) / np.asarray(arm.qd_max)) <= 1.0 + 1e-9
    # Scene 0 has no obstacle: the gains change nothing there.
    np.testing.assert_array_equal(q[:, 0], np.asarray(arm_scenes["out"][True].q)[:, 0])


def test_arm_reaches_static_and_moving_goals(arm, arm_scenes):
    for whole, tr in arm_scenes["out"].items():
        ee = np.asarray(arm.kinematics(tr.q[-1]).ee_pose[..., :3, 3])  # exact FK of final q
        err = np.linalg.norm(ee - arm_scenes["goals"][-1], axis=-1)[:, 0]
        assert err[0] < 1e-3 and err[1] < 1e-3, (whole, err)
        assert err[2] < 1e-3, (whole, err)  # also with the obstacle next to the forearm


def test_whole_arm_avoidance_keeps_links_clear(arm, arm_scenes):
    """Scene 2: end-effector-only avoidance lets the forearm hit the sphere; whole-arm
    avoidance keeps every link clear. Checked by brute force on the final link capsules."""
    centre = arm_scenes["centre"]

    def min_link_clearance(tr):
        caps = arm.kinematics(tr.q[:, 2, 0]).capsules
        a, b, r = (np.asarray(v) for v in (caps.a, caps.b, caps.radius))
        return min(oracles.capsule_distance(a[k, i], b[k, i], r[k, i], centre, centre, 0.04)
                   for k in range(0, ARM_STEPS, 5) for i in range(arm.n_links))

    ee_only = min_link_clearance(arm_scenes["out"][False])
    whole = min_link_clearance(arm_scenes["out"][True])
    assert ee_only < -0.02, ee_only
    assert whole > 0.0, whole
    assert float(arm_scenes["out"][True].clearance[:, 2].min()) > 0.0


@pytest.mark.default_codegen
def test_arm_long_horizon_extreme_gains_stay_finite(arm):
    """Issue 16, the arm over 5000 steps (float32, the default precision): gamma 1e3 / 1e4,
    beta 0 / 0.4, spheres around the end-effector path, whole-arm avoidance. Joints, rates
    and the DMP velocity stay finite, the rates within the joint velocity limits, and the
    DMP velocity within what those limits allow the end effector (tau sum_j |J_j| qd_max_j,
    with the lever arms bounded by the arm's reach, 1.5 m)."""
    rng = np.random.default_rng(18)
    B, steps = 4, 5000
    q0 = np.broadcast_to(Q0.astype(np.float32), (B, 1, 7))
    x0 = np.asarray(arm.kinematics(jnp.asarray(Q0, jnp.float32)).ee_pose[:3, 3])
    goal = (x0 + rng.uniform(-0.3, 0.3, (B, 3))).astype(np.float32)
    lam = rng.uniform(0.2, 0.8, (B, 3, 1))
    centres = x0 + lam * (goal - x0)[:, None] + rng.normal(0, 0.03, (B, 3, 3))
    obs = obstacles(jaxdmp.sphere(centres.astype(np.float32), np.full((B, 3), 0.04, np.float32)))
    g = gains(gamma=np.array([1e3, 1e4, 1e3, 1e4], np.float32),
              beta=np.array([0.0, 0.0, 0.4, 0.4], np.float32))
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann", dtype=np.float32)
    tr = rollout(dmp, g, scenario(q0, goal[:, None], obs), steps, ARM_DT, arm=arm,
                 config=ControlConfig(avoidance="push"))
    q, qd, v = np.asarray(tr.q), np.asarray(tr.qdot), np.asarray(tr.v)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(v))
    qd_max = np.asarray(arm.qd_max)
    assert np.max(np.abs(qd) / qd_max) <= 1.0 + 1e-5
    assert np.linalg.norm(v, axis=-1).max() <= 1.5 * qd_max.sum()


@pytest.mark.default_codegen
def test_arm_limits_and_singular_start(arm, arm_scenes):
    qd_max = np.asarray(arm.qd_max)
    lo, hi, lim = (np.asarray(v) for v in (arm.q_lower, arm.q_upper, arm.limited))
    for tr in arm_scenes["out"].values():
        q, qd = np.asarray(tr.q), np.asarray(tr.qdot)
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd))
        assert np.max(np.abs(qd) / qd_max) <= 1.0 + 1e-9  # velocity limits, uniform scaling
        assert np.all(q[..., lim] >= lo[lim] - 1e-12) and np.all(q[..., lim] <= hi[lim] + 1e-12)
        # The singular start (scene 3) moves off the singularity towards its goal.
        ee = np.asarray(arm.kinematics(tr.q[-1, 3]).ee_pose[..., :3, 3])
        start = np.asarray(arm.kinematics(jnp.zeros(7)).ee_pose[:3, 3])
        goal = arm_scenes["goals"][-1, 3, 0]
        assert np.linalg.norm(ee - goal) < 0.5 * np.linalg.norm(start - goal)


def test_gamma_zero_arm_ee_only_ignores_obstacles(arm):
    """With gamma = 0 and end-effector-only avoidance the obstacles change nothing."""
    x0 = np.asarray(arm.kinematics(jnp.asarray(Q0)).ee_pose[:3, 3])
    goal = x0 + np.array([0.0, 0.2, 0.0])
    obs = sphere_obstacles([[x0[0], x0[1] + 0.1, x0[2]]], [0.05])
    free = sphere_obstacles([[x0[0], x0[1] + 0.1, x0[2]]], [0.05], mask=np.zeros(1, bool))
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    cfg = ControlConfig(avoidance="ee")
    a = rollout(dmp, gains(gamma=0.0), scenario(Q0[None], goal[None], obs), 50, ARM_DT, arm=arm,
                config=cfg)
    b = rollout(dmp, gains(gamma=0.0), scenario(Q0[None], goal[None], free), 50, ARM_DT,
                arm=arm, config=cfg)
    np.testing.assert_array_equal(a.q, b.q)


def test_sphere_fast_path_and_remat_split_match_the_plain_capsule_scan(arm):
    """Three ways to run one whole-arm rollout agree, trajectory and gradients with respect to
    the gains and the obstacles' centres (float64):
    - sphere obstacles (`Obstacles.spheres`, set by `obstacles`): the point-segment kernels,
      with remat (the default: FK and the nearest-sphere selection outside the recomputed part
      of each step, `control.fk_and_sphere_selection`);
    - the same spheres as general capsules: the capsule kernels (checked against the oracle in
      test_geometry), with remat;
    - capsules without remat: the scan differentiates the plain step.
    Three gradient compilations cover both equivalences (was six in two tests)."""
    rng = np.random.default_rng(5)
    q0 = (Q0 + rng.normal(0, 0.1, (3, 1, 7)))
    x0 = np.asarray(arm.kinematics(jnp.asarray(q0)).ee_pose[..., :3, 3])
    centres = x0[:, :, None, :] + rng.uniform(-0.25, 0.25, (3, 1, 4, 3))
    obs = obstacles(jaxdmp.sphere(centres[:, 0], np.full((3, 4), 0.05)))
    assert obs.spheres
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")

    def loss(theta, c, spheres, remat):
        o = dataclasses.replace(obs, spheres=spheres,
                                capsules=jaxdmp.Capsule(c, c, obs.capsules.radius))
        g = dataclasses.replace(gains(), gamma=theta[0], beta=theta[1])
        tr = rollout_kernel(arm, dmp, g, scenario(q0, x0 + 0.1, o), 12, ARM_DT,
                            ControlConfig(avoidance="push", remat=remat), None, None)
        return (jnp.sum(tr.x[-1] ** 2) + jnp.sum(tr.q[-1] ** 2)
                + jnp.sum(jax.nn.softplus(-tr.clearance / 0.01))), tr

    args = (jnp.asarray([35.0, 6.0]), jnp.asarray(obs.capsules.a))
    runs = {key: jax.jit(jax.value_and_grad(
        lambda t, c, key=key: loss(t, c, *key), argnums=(0, 1), has_aux=True))(*args)
        for key in ((True, True), (False, True), (False, False))}
    # (spheres, remat) vs (capsules, remat): the kernels; (capsules, remat) vs (capsules, plain).
    for (ref, other, atol, rtol) in (((True, True), (False, True), 1e-10, 1e-7),
                                     ((False, True), (False, False), 1e-12, 1e-9)):
        (v1, t1), g1 = runs[ref]
        (v2, t2), g2 = runs[other]
        for f in ("q", "x", "clearance", "field"):
            np.testing.assert_allclose(getattr(t1, f), getattr(t2, f), atol=atol,
                                       err_msg=f"{f} {ref} {other}")
        np.testing.assert_allclose(v1, v2, rtol=rtol)
        for a, b in zip(g1, g2):
            assert np.all(np.isfinite(a)) and float(np.abs(a).max()) > 0
            np.testing.assert_allclose(a, b, rtol=rtol, atol=atol)


def test_bad_rollout_input(arm):
    dmp = jaxdmp.dmp_params(dim=3)
    obs = sphere_obstacles([[0.0, 0.0, 0.0]], [0.1])
    sc = scenario(np.zeros(3), np.ones(3), obs)
    with pytest.raises(ValueError, match="steps"):
        rollout(dmp, gains(), sc, 0, DT)
    with pytest.raises(ValueError, match="dt"):
        rollout(dmp, gains(), sc, 10, -1.0)
    with pytest.raises(ValueError, match="too large for these gains"):
        rollout(jaxdmp.dmp_params(dim=3, K=1e6), gains(), sc, 10, 0.01)
    with pytest.raises(TypeError, match="gains"):
        rollout(dmp, 35.0, sc, 10, DT)
    with pytest.raises(ValueError, match="q: last axis"):
        rollout(dmp, gains(), sc, 10, DT, arm=arm)
    with pytest.raises(ValueError, match="goal_traj"):
        rollout(dmp, gains(), sc, 10, DT, goal_traj=np.zeros((9, 3)))
    with pytest.raises(ValueError, match="beta"):
        gains(beta=-1.0)
    with pytest.raises(ValueError, match="margin"):
        gains(margin=0.0)
    with pytest.raises(ValueError, match="goal: values must be finite"):
        scenario(np.zeros(3), np.array([np.nan, 0, 0]), obs)


def test_goal_filter_removes_the_acceleration_jump():
    """A goal that jumps mid-motion: the unfiltered Hoffmann form jumps in acceleration by
    K |dg| (1 - s) / tau (hand-derived); with the goal filter the acceleration is continuous."""
    steps, k0 = 200, 100
    goal_traj = np.tile([0.6, 0.0, 0.0], (steps, 1))
    goal_traj[k0:] += [0.0, 0.2, 0.0]
    empty = sphere_obstacles([[5.0, 5.0, 5.0]], [0.1], mask=np.zeros(1, bool))
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    sc = scenario(np.zeros(3), goal_traj[0], empty)
    jumps = {}
    for rate in (0.0, 20.0):
        tr = rollout(dmp, gains(), sc, steps, DT, goal_traj=goal_traj,
                     config=ControlConfig(goal_filter=rate))
        acc = np.diff(np.asarray(tr.v), axis=0) / DT  # acc[k] = v' during step k + 1
        jumps[rate] = np.linalg.norm(acc[k0 - 1] - acc[k0 - 2])
    # Hand-derived: the step's goal change is dg unfiltered and dg (1 - exp(-alpha dt))
    # filtered (which vanishes as dt -> 0: continuous in continuous time).
    s = float(np.exp(-np.log(100.0) * k0 * DT))
    jump = 156.25 * 0.2 * (1 - s)
    assert abs(jumps[0.0] - jump) < 0.05 * jump
    assert abs(jumps[20.0] - jump * (1 - np.exp(-20.0 * DT))) < 0.05 * jump * 20.0 * DT
    assert jumps[20.0] < 0.1 * jumps[0.0]


def test_damped_least_squares_against_numpy_including_singular_and_summed():
    """`_dls` on Jacobian columns (the damping added inside the adjugate solve, missing
    columns as zeros, the per-link sum by adds) against NumPy's
    J^T (J J^T + lambda^2 I)^-1 xdot, on random, rank-deficient and zero Jacobians, and
    summed over a link axis; `jacobian_times` (J q) against NumPy; gradients by finite
    differences."""
    from jax.test_util import check_grads

    from jaxdmp.control import _dls, jacobian_times

    rng = np.random.default_rng(4)
    jac = rng.normal(size=(6, 5, 3, 7))
    jac[0, 0] = 0.0  # zero Jacobian (a link at the base)
    jac[1, 2, 2] = jac[1, 2, 0]  # rank 2
    jac[2, 1, :, 3:] = 0.0  # joints that do not move the point
    jac[..., 6] = 0.0  # a column left out of the columns below
    xdot = rng.normal(size=(6, 5, 3))
    lam = 0.05
    ref = np.einsum("...in,...i->...n", jac,
                    np.linalg.solve(jac @ np.swapaxes(jac, -1, -2) + lam**2 * np.eye(3),
                                    xdot[..., None])[..., 0])

    def cols_of(j):
        return {n: tuple(j[..., i, n] for i in range(3)) for n in range(6)}

    def dls(j, x, summed=False):
        return jnp.stack(_dls(cols_of(j), tuple(x[..., i] for i in range(3)), lam, 7,
                              sum_links=summed), axis=-1)

    got = np.asarray(jax.jit(dls)(jac, xdot))
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(got[0, 0], 0.0)
    summed = np.asarray(jax.jit(lambda j, x: dls(j, x, True))(jac, xdot))
    np.testing.assert_allclose(summed, ref.sum(axis=-2), rtol=1e-10, atol=1e-12)
    qd = rng.normal(size=(6, 5, 7))
    jq = jnp.stack(jacobian_times(cols_of(jnp.asarray(jac)), [qd[..., n] for n in range(7)]), -1)
    np.testing.assert_allclose(jq, np.einsum("...in,...n->...i", jac, qd), rtol=1e-12)
    check_grads(lambda j, x: dls(j, x, True), (jnp.asarray(jac[:2]), jnp.asarray(xdot[:2])),
                order=1, modes=("fwd", "rev"), eps=1e-6)
