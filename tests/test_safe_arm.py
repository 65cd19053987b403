"""The whole-arm safety layer in the Gen3's closed loop (`ControlConfig(avoidance="safe")`).

References: hand-derived guarantees of the velocity dampers (no link below d_s on scenes where
the end-effector-only controller collides, so the check can fail; a start outside a joint
limit recovers within qd_max; a start inside an obstacle moves out, never deeper; two arms
sharing the damper stay apart; the arm's own non-adjacent links stay apart), brute-force
capsule distances (tests/oracles) of the rollout's joint trajectories, and central finite
differences of a rollout's gradient through the QP (float64).
"""

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdmp
from jaxdmp.control import ControlConfig, gains
from jaxdmp.rollout import rollout, rollout_kernel, scenario
from jaxdmp.scenarios import GEN3_NOMINAL
from tests import oracles

DT = 0.01
STEPS = 150
D_SAFE = 0.02
TOL = 2e-4  # m: the kinematic integration's second-order error over a step
SELF_GOALS = np.array([[0.05, 0.0, 0.2], [-0.1, 0.0, 0.5]])  # inside / behind the arm


@pytest.fixture(scope="module")
def arm():
    return jaxdmp.kinova_gen3_arm()


def _link_capsules(arm, q, base=None):
    """(T, L, 3), (T, L, 3), (T, L) link capsules of joint trajectories q (T, dof)."""
    kin = arm.kinematics(np.atleast_2d(np.asarray(q, np.float64)), base)
    return tuple(np.asarray(v, np.float64) for v in (kin.capsules.a, kin.capsules.b,
                                                      kin.capsules.radius))


def _brute_clearance(arm, q, centres, radii, mask):
    """Smallest signed distance of the Gen3's link capsules to the spheres per step (T,), by
    the enumeration oracle, every link against every sphere."""
    a, b, r = _link_capsules(arm, q)
    t = a.shape[0]
    out = np.full(t, np.inf)
    for i in range(a.shape[1]):
        for k in np.flatnonzero(mask):
            c = np.broadcast_to(centres[k], (t, 3))
            out = np.minimum(out, oracles.capsule_distances(
                a[:, i], b[:, i], r[:, i], c, c, np.full(t, radii[k])))
    return out


@pytest.fixture(scope="module")
def scenes(arm):
    """8 held-out scenes + a start outside joint_2's limit + a start inside an obstacle,
    one batch (one compile per controller), float64. The scenes' obstacles become spheres
    at their `a` ends (bars included), for the rollout and the oracle alike."""
    held, _ = jaxdmp.scenarios.arm_scenarios(arm, 8, seed=11, split="test", family="static")
    start = np.asarray(held.start, np.float64).copy()
    goal = np.asarray(held.goal, np.float64).copy()
    caps = held.obstacles.capsules
    a = np.asarray(caps.a, np.float64).copy()
    r = np.asarray(caps.radius, np.float64).copy()
    mask = np.asarray(held.obstacles.mask).copy()
    o = a.shape[1]
    q_nom = np.asarray(GEN3_NOMINAL)
    x_nom = np.asarray(arm.kinematics(q_nom).ee_pose[:3, 3])
    # 8: joint_2 (index 1) at 3.0 rad, its limit 2.24 rad; no obstacles.
    q_out = q_nom.copy()
    q_out[1] = 3.0
    # 9: a sphere through half_arm_2_link (link 3) at the start: clearance -2 cm.
    kin = arm.kinematics(q_nom)
    la, lb = np.asarray(kin.capsules.a[3]), np.asarray(kin.capsules.b[3])
    axis = (lb - la) / np.linalg.norm(lb - la)
    side = np.cross(axis, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    extra_a = np.zeros((4, o, 3))
    extra_r = np.zeros((4, o))
    extra_m = np.zeros((4, o), bool)
    extra_a[1, 0] = 0.5 * (la + lb) + (float(kin.capsules.radius[3]) + 0.01) * side
    extra_r[1, 0], extra_m[1, 0] = 0.03, True
    # 10, 11: no obstacles, goals that fold the arm onto itself (the bracelet into the
    # shoulder, into half_arm_1): self-collision only.
    start = np.concatenate([start, q_out[None, None], q_nom[None, None], q_nom[None, None],
                            q_nom[None, None]])
    goal = np.concatenate([goal, x_nom[None, None] + [[[0.0, 0.1, 0.05]]],
                           x_nom[None, None] + [[[0.05, -0.1, 0.1]]],
                           [[SELF_GOALS[0]]], [[SELF_GOALS[1]]]])
    a = np.concatenate([a, extra_a])
    r = np.concatenate([r, extra_r])
    mask = np.concatenate([mask, extra_m])
    obs = jaxdmp.obstacles(jaxdmp.sphere(a, r), mask)
    return scenario(start, goal, obs), a, r, mask


@pytest.fixture(scope="module")
def runs(arm, scenes):
    sc = scenes[0]
    dmp = jaxdmp.dmp_params()
    return {c: rollout(dmp, gains(), sc, STEPS, DT, arm=arm, config=ControlConfig(avoidance=c))
            for c in ("ee", "safe")}


def test_no_link_below_d_safe_where_ee_only_collides(arm, scenes, runs):
    """Every step of the held-out scenes: the brute-force clearance of the safe rollout's
    joints stays >= d_s - 0.2 mm; the seed's end-effector-only controller collides in some of
    the same scenes (the check can fail)."""
    _, a, r, mask = scenes
    q_safe, q_ee = np.asarray(runs["safe"].q)[:, :8, 0], np.asarray(runs["ee"].q)[:, :8, 0]
    worst_safe, worst_ee = [], []
    for i in range(8):
        worst_safe.append(_brute_clearance(arm, q_safe[:, i], a[i], r[i], mask[i]).min())
        worst_ee.append(_brute_clearance(arm, q_ee[:, i], a[i], r[i], mask[i]).min())
    assert min(worst_safe) >= D_SAFE - TOL, worst_safe
    assert min(worst_ee) < 0.0, worst_ee
    # The rollout's own clearance record agrees with the oracle at the start.
    start = [_brute_clearance(arm, np.asarray(scenes[0].start)[i, 0], a[i], r[i],
                              mask[i])[0] for i in range(8)]
    start = np.asarray(start)
    rec = np.asarray(runs["safe"].clearance)[0, :8, 0]
    some = np.isfinite(start)  # scenes whose obstacles were all masked out: NO_CONTACT
    assert some.sum() >= 4
    np.testing.assert_allclose(rec[some], start[some], atol=1e-9)
    assert np.all(rec[~some] >= 1e5)


def test_outside_joint_limit_recovers_within_qd_max(arm, runs):
    """joint_2 starts 0.76 rad beyond its limit: every commanded rate stays within qd_max
    (the clamp of the other controllers snaps it back in one step, at ~76 rad/s); the joint
    moves monotonically back and is inside its limit at the end."""
    qd_max = np.asarray(arm.qd_max)
    qdot = np.asarray(runs["safe"].qdot)[:, 8, 0]
    assert np.all(np.abs(qdot) <= qd_max * (1 + 1e-9))
    q1 = np.concatenate([[3.0], np.asarray(runs["safe"].q)[:, 8, 0, 1]])
    assert np.all(np.diff(q1) <= 1e-12)
    upper = float(np.asarray(arm.q_upper)[1])
    assert q1[-1] <= upper
    # while outside, the box demands at least half of qd_max inwards (the damper's cap on
    # the bound) and allows no more than qd_max:
    outside = q1[:-1] > upper
    rate = -np.diff(q1)[outside] / DT
    assert outside.sum() >= 5
    assert np.all(rate >= 0.5 * qd_max[1] * (1 - 1e-9)), rate.min()
    assert np.all(rate <= qd_max[1] * (1 + 1e-9)), rate.max()
    ee_q = np.asarray(runs["ee"].q)[0, 8, 0, 1]
    assert ee_q <= upper + 1e-12  # the clamp (the behaviour this replaces)


def test_inside_obstacle_moves_out_never_deeper(arm, scenes, runs):
    """A sphere through half_arm_2_link at the start: the clearance never decreases while below
    d_s, and the arm is out of contact within the horizon, with no NaN."""
    _, a, r, mask = scenes
    q = np.asarray(runs["safe"].q)[:, 9, 0]
    clear = np.concatenate([_brute_clearance(arm, GEN3_NOMINAL, a[9], r[9],
                                             mask[9]),
                            _brute_clearance(arm, q, a[9], r[9], mask[9])])
    assert clear[0] < 0
    assert np.all(np.isfinite(q))
    below = clear[:-1] < D_SAFE
    assert np.all(np.diff(clear)[below] >= -1e-9), np.diff(clear)[below].min()
    assert clear[-1] > 0


def _brute_self_clearance(arm, q):
    """Smallest signed distance over the arm's self pairs per step (T,), by the
    enumeration oracle."""
    a, b, r = _link_capsules(arm, q)
    return np.min([oracles.capsule_distances(a[:, i], b[:, i], r[:, i], a[:, j], b[:, j],
                                             r[:, j]) for i, j in arm.self_pairs], axis=0)


def test_self_collision_dampers_keep_the_arm_off_itself(arm, runs):
    """Goals that fold the Gen3 onto itself (no obstacles): the safety layer's self dampers
    keep every non-adjacent link pair >= ControlConfig.self_safe - 0.2 mm apart at every
    step, while the end-effector-only controller drives the bracelet into the shoulder (the
    check can fail); the reachable goal behind the arm is reached."""
    self_safe = ControlConfig().self_safe
    safe_q, ee_q = np.asarray(runs["safe"].q), np.asarray(runs["ee"].q)
    for i in (10, 11):
        assert _brute_self_clearance(arm, safe_q[:, i, 0]).min() >= self_safe - TOL
    assert _brute_self_clearance(arm, ee_q[:, 10, 0]).min() < -0.01
    # The start is clear of itself (the dampers act from a safe start).
    assert _brute_self_clearance(arm, np.asarray(GEN3_NOMINAL)[None])[0] > 0.02
    x = np.asarray(runs["safe"].x)[-1, 11, 0]
    assert np.linalg.norm(x - SELF_GOALS[1]) < 0.01


def _arm_pair_clearance(arm, q, bases):
    """Smallest distance between the two arms' link capsules over joint trajectories q
    (T, 2, dof), by exact enumeration of every link pair."""
    a1, b1, r1 = _link_capsules(arm, q[:, 0], bases[0])
    a2, b2, r2 = _link_capsules(arm, q[:, 1], bases[1])
    return min(float(oracles.capsule_distances(a1[:, i], b1[:, i], r1[:, i], a2[:, j],
                                               b2[:, j], r2[:, j]).min())
               for i in range(a1.shape[1]) for j in range(a2.shape[1]))


def test_two_arms_share_the_damper(arm):
    """fig8_10's phase 2: arm B's hand rises across arm A's path. With the safety layer the
    two arms' links never touch (brute force over the link pairs) and stay well apart; each
    arm takes half the damper's closing speed (the pair's sum stays within it).

    Each link's damper acts on its nearest link of the other arm; a pair that is not yet the
    nearest can close freely, so where the nearest switches between neighbouring links a
    step can end below d_s by up to dt times that pair's closing speed (here < 5 mm): the
    assertion is half of d_s, against the no-avoidance contact."""
    from experiments import fig8_10_dual as d

    bases = np.stack([np.eye(4), d.BASE_B])
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3)), np.zeros(1)), np.zeros(1, bool))
    sc = scenario(np.stack([d.Q0, d.Q_B]), np.stack([d.GOAL_A, d.GOAL_B]), empty, base=bases)
    def worst(avoidance, g):
        tr = rollout(jaxdmp.dmp_params(), g, sc, STEPS, DT, arm=arm,
                     config=ControlConfig(avoidance=avoidance))
        return _arm_pair_clearance(arm, np.asarray(tr.q), bases)

    assert worst("ee", gains(gamma=0.0)) < 0.0
    assert worst("safe", gains()) >= 0.5 * D_SAFE


def test_link_between_two_links_of_another_arm(arm):
    """fig8_10's phase 1 (arm A moves past arm B, whose hand holds still) with a stiff DMP
    (K 1083, the shipped stiffness): A's bracelet passes between B's wrist and bracelet.
    With one damper row against the other arm (its nearest link) the nearest alternates
    between those two links step by step and the bracelet closes on whichever is second,
    into contact; with a row for the next nearest link too (`obstacle_rows=2`, the default)
    every link pair stays at d_s (brute force over every link pair, exact enumeration)."""
    from experiments import fig8_10_dual as d

    bases = np.stack([np.eye(4), d.BASE_B])
    hand_b = np.asarray(arm.kinematics(d.Q_B, bases[1]).ee_pose[:3, 3])
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3)), np.zeros(1)), np.zeros(1, bool))
    sc = scenario(np.stack([d.Q0, d.Q_B]), np.stack([d.GOAL_A, hand_b]), empty, base=bases)
    stiff = jaxdmp.dmp_params(K=1083.0)

    def worst(rows):
        tr = rollout(stiff, gains(), sc, 120, DT, arm=arm,
                     config=ControlConfig(obstacle_rows=rows))
        return _arm_pair_clearance(arm, np.asarray(tr.q), bases)

    assert worst(1) < 0.0
    assert worst(2) >= D_SAFE - 1e-3


def test_link_between_an_obstacle_and_another_arm(arm):
    """A held-out dual-arm cell (seed 2026, scene 29 of 64) where arm A's wrist passes between
    a sphere and arm B's links, both gaps closing: each link has a damper for its nearest
    obstacle and one for its nearest link of the other arm (with one row for the nearer of
    the two, the other gap closed to 0.4 mm), so every gap stays above half of d_s (brute
    force: every link against the sphere and every link pair, exact enumeration), where
    the end-effector-only controller touches."""
    sc, _ = jaxdmp.scenarios.arm_scenarios(arm, 64, seed=2026, split="test", family="static",
                                 n_arms=2)
    one = jax.tree.map(lambda v: v[29:30], sc)
    caps, mask = one.obstacles.capsules, np.asarray(one.obstacles.mask)[0]
    oa, ob, orad = (np.asarray(v, float)[0][mask] for v in (caps.a, caps.b, caps.radius))
    bases = np.asarray(one.base, float)[0]

    def worst(avoidance, g):
        tr = rollout(jaxdmp.dmp_params(), g, one, 200, DT, arm=arm,
                     config=ControlConfig(avoidance=avoidance))
        q = np.asarray(tr.q, float)[:, 0]  # (T, 2, 7)
        links = [_link_capsules(arm, q[:, k], bases[k]) for k in range(2)]
        out, t = np.inf, len(q)
        for a, b, r in links:  # every link against every obstacle
            for i, j in itertools.product(range(a.shape[1]), range(len(orad))):
                out = min(out, float(oracles.capsule_distances(
                    a[:, i], b[:, i], r[:, i], np.broadcast_to(oa[j], (t, 3)),
                    np.broadcast_to(ob[j], (t, 3)), np.full(t, orad[j])).min()))
        (a1, b1, r1), (a2, b2, r2) = links
        for i, j in itertools.product(range(a1.shape[1]), range(a2.shape[1])):
            out = min(out, float(oracles.capsule_distances(
                a1[:, i], b1[:, i], r1[:, i], a2[:, j], b2[:, j], r2[:, j]).min()))
        return out

    assert worst("ee", gains()) < 0.0
    assert worst("safe", gains()) >= 0.5 * D_SAFE


def test_link_between_two_obstacles(arm):
    """A held-out one-arm scene (seed 2026, static family, scene 177 of 256) where the
    forearm and the first wrist link pass between two spheres: each link has a damper for its
    nearest obstacle and one for the next nearest (`ControlConfig.obstacle_rows`; with the
    nearest only, the nearest alternated step by step and the links went 1 cm into a sphere),
    so every link stays at d_s (brute force: every link against every obstacle, exact
    enumeration at every step)."""
    sc, _ = jaxdmp.scenarios.arm_scenarios(arm, 256, seed=2026, split="test", family="static")
    one = jax.tree.map(lambda v: v[177:178], sc)
    caps, mask = one.obstacles.capsules, np.asarray(one.obstacles.mask)[0]
    oa, ob, orad = (np.asarray(v, float)[0][mask] for v in (caps.a, caps.b, caps.radius))

    def worst(rows):
        tr = rollout(jaxdmp.dmp_params(), gains(), one, 300, DT, arm=arm,
                     config=ControlConfig(avoidance="safe", obstacle_rows=rows))
        a, b, r = _link_capsules(arm, np.asarray(tr.q, float)[:, 0, 0])
        t = len(a)
        return min(float(oracles.capsule_distances(
            a[:, i], b[:, i], r[:, i], np.broadcast_to(oa[j], (t, 3)),
            np.broadcast_to(ob[j], (t, 3)), np.full(t, orad[j])).min())
            for i, j in itertools.product(range(a.shape[1]), range(len(orad))))

    assert len(orad) >= 2
    assert worst(1) < 0.0
    assert worst(2) >= D_SAFE - 1e-4


def test_per_scene_gains_with_self_dampers(arm):
    """Gains given per scene, (B,), with the self-collision dampers on: one step of two folded
    Gen3s (the bracelet 1.7 cm from the shoulder, moving at 0.5 m/s towards a goal inside the
    arm) with d_safe 2 and 6 cm: each scene's step equals that of the batch run with its
    d_safe for both scenes, and the two differ (without obstacles d_safe acts only through
    the self dampers' influence distance, d_influence - d_safe + self_safe). (The self
    rows' distances, (B, A, k), were shifted by a (B, 1) d_safe: a shape error for B != A,
    and scenes mixed where B == A.)"""
    from jaxdmp.control import ArmState, arm_step

    q = np.array(GEN3_NOMINAL)
    q[1], q[3] = 1.0, 2.4
    q0 = np.broadcast_to(q, (2, 1, 7))
    x0 = np.asarray(arm.kinematics(q0).ee_pose[..., :3, 3])
    goal = np.broadcast_to(SELF_GOALS[0], (2, 1, 3))
    v0 = 0.5 * (goal - x0) / np.linalg.norm(goal - x0, axis=-1, keepdims=True)
    obs = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((2, 1, 3)), np.zeros((2, 1))),
                           np.zeros((2, 1), bool))
    state = ArmState(q0, v0, np.ones((2, 1)))
    step = jax.jit(lambda g: arm_step(arm, jaxdmp.dmp_params(), g, state, goal, x0, obs, None,
                                      DT, ControlConfig(avoidance="safe"))[0].q)
    d_safe = np.array([0.02, 0.06])
    batched = np.asarray(step(gains(d_safe=d_safe)))
    for i in range(2):
        alone = np.asarray(step(gains(d_safe=np.full(2, d_safe[i]))))
        np.testing.assert_allclose(batched[i], alone[i], atol=1e-12)
    assert np.abs(batched[0] - batched[1]).max() > 1e-5


def test_rollout_gradient_through_the_qp_central_differences(arm):
    """d loss / d (gamma, xi, d_safe) of a short Gen3 rollout whose dampers are active
    (a sphere 5 cm from half_arm_2_link), float64, against central differences."""
    q0 = np.asarray(GEN3_NOMINAL)
    kin = arm.kinematics(q0)
    x0 = np.asarray(kin.ee_pose[:3, 3])
    mid = 0.5 * (np.asarray(kin.capsules.a[3]) + np.asarray(kin.capsules.b[3]))
    centre = mid + np.array([0.0, float(kin.capsules.radius[3]) + 0.08, 0.0])
    obs = jaxdmp.obstacles(jaxdmp.sphere(np.stack([centre, x0 + [0.05, 0.1, 0.0]]),
                                         np.array([0.03, 0.03])))
    sc = scenario(q0[None], (x0 + [0.0, 0.2, 0.05])[None], obs)
    dmp = jaxdmp.dmp_params()
    base = gains()
    # No self rows: this scene's arm stays far from itself, and they would quadruple the
    # gradient's compile time (test_self_rows_gradient checks their derivatives).
    cfg = ControlConfig(avoidance="safe", remat=False, self_rows=0)

    def loss(p):
        g = dataclasses.replace(base, gamma=p[0], xi=p[1], d_safe=p[2])
        tr = rollout_kernel(arm, dmp, g, sc, 12, DT, cfg, None, None)
        return jnp.sum(tr.q[-1] ** 2) + jnp.sum(tr.x[-1] * jnp.array([1.0, 2.0, 3.0]))

    p = jnp.array([35.0, 0.3, 0.03])
    f = jax.jit(loss)
    g = np.asarray(jax.jit(jax.grad(loss))(p))
    h = np.array([1e-4, 1e-6, 1e-6])
    fd = np.array([(f(p.at[i].add(h[i])) - f(p.at[i].add(-h[i]))) / (2 * h[i])
                   for i in range(3)])
    assert np.all(np.isfinite(g))
    assert abs(fd[1]) > 1e-4  # the dampers are active: xi matters
    np.testing.assert_allclose(g, fd, rtol=2e-4, atol=1e-8)


def test_self_rows_gradient_central_differences(arm):
    """The self-collision dampers' distances and rows (`control._self_rows`) w.r.t. q, float64,
    against central differences, at a folded configuration whose nearest pairs are apart;
    the rows against finite differences of the pairs' distances along random joint rates
    (d_dot = a . qdot, by the enumeration oracle)."""
    from jaxdmp.arm import controller_kinematics
    from jaxdmp.control import _self_rows

    q0 = np.asarray(GEN3_NOMINAL) + np.array([0.3, 0.9, -0.4, 1.6, 0.5, 1.2, 0.2])
    pairs = arm.self_pairs
    w = np.random.default_rng(3).normal(size=(len(pairs), 8))

    def f(q, k):
        d, rows = _self_rows(controller_kinematics(arm, q, None), pairs, 7, k)
        return d, rows

    def loss(q):
        d, rows = f(q, len(pairs))
        return jnp.sum(w[:, 0] * d) + jnp.sum(w[:, 1:] * rows)

    d, rows = (np.asarray(v) for v in jax.jit(f, static_argnums=1)(jnp.asarray(q0), len(pairs)))
    a, b, r = _link_capsules(arm, q0)
    ref = np.array([oracles.capsule_distance(a[0, i], b[0, i], r[0, i], a[0, j], b[0, j],
                                             r[0, j]) for i, j in pairs])
    np.testing.assert_allclose(d, ref, atol=1e-9)
    for qdot in np.random.default_rng(4).normal(size=(3, 7)):
        h = 1e-6
        ahead = _link_capsules(arm, q0 + h * qdot)
        behind = _link_capsules(arm, q0 - h * qdot)
        dd = [(oracles.capsule_distance(*(v[0, i] for v in ahead[:2]), ahead[2][0, i],
                                        *(v[0, j] for v in ahead[:2]), ahead[2][0, j])
               - oracles.capsule_distance(*(v[0, i] for v in behind[:2]), behind[2][0, i],
                                          *(v[0, j] for v in behind[:2]), behind[2][0, j]))
              / (2 * h) for i, j in pairs]
        np.testing.assert_allclose(rows @ qdot, dd, atol=1e-6)
    g = np.asarray(jax.jit(jax.grad(loss))(jnp.asarray(q0)))
    lj = jax.jit(loss)  # one compilation for the 14 evaluations (eager: one dispatch per op)
    fd = np.array([(lj(q0 + 1e-6 * e) - lj(q0 - 1e-6 * e)) / 2e-6 for e in np.eye(7)])
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)
    # The k nearest: the smallest distances, with their rows.
    d4, rows4 = (np.asarray(v) for v in jax.jit(f, static_argnums=1)(jnp.asarray(q0), 4))
    order = np.argsort(ref)[:4]
    np.testing.assert_allclose(np.sort(d4), ref[order], atol=1e-9)
    np.testing.assert_allclose(rows4[np.argsort(d4)], rows[order], atol=1e-12)
