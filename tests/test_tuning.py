"""Scenario generators and gradient tuning of the gains.

References: brute-force NumPy distances and line geometry for the generators; central finite
differences (float64) for the gradients through the rollout; the seed's gamma = 35 and the
published gamma = 1000, beta = 20/pi as the baselines the tuned gains must beat on held-out
scenes that tuning never saw.
"""

import dataclasses
import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdmp
from jaxdmp import scenarios as S
from jaxdmp import tuning as T
from jaxdmp.control import ControlConfig, gains
from jaxdmp.field import BETA_PYDMP, GAMMA_PYDMP, GAMMA_SEED
from tests import oracles

F32 = jnp.float32
# Spheres of radius 2-12 cm on and near 0.5-1.5 m straight paths (the published gains fail
# about 15 % of them); none exactly on the line (that is the term's unstable equilibrium).
SPHERES = S.ObstacleSpec(capacity=4, capsule=0.0, on_line=0.0)
STEPS, DT = 300, 0.005
# Spheres and bars, some exactly on the line, all three families (one compiled generator).
FIELD = S.ObstacleSpec(capacity=6, n_obstacles=(2, 5), on_line=0.3, offset=(0.0, 1.0))


def segment_distance(p, a, b):
    """NumPy: distance from points p (..., 3) to segments a-b (..., 3)."""
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-30), 0, 1)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


# ------------------------------------------------------------------------ scenarios


def spheres(seed, split):  # the batch and spec of the tuning fixture: one compile
    return S.point_scenarios(256, seed=seed, split=split, spec=SPHERES, dtype=F32)


@pytest.fixture(scope="module")
def field():
    return S.point_scenarios(256, seed=1, split="test", family="mixed", spec=FIELD, dtype=F32)


def test_splits_are_deterministic_and_disjoint():
    a, _ = spheres(3, "train")
    b, _ = spheres(3, "train")
    c, _ = spheres(3, "test")
    np.testing.assert_array_equal(a.start, b.start)
    np.testing.assert_array_equal(a.obstacles.capsules.a, b.obstacles.capsules.a)
    # No held-out start equals any training start of this seed or of the neighbouring seeds.
    train = np.concatenate([np.asarray(spheres(s, "train")[0].start) for s in (2, 3, 4)])
    gap = np.linalg.norm(np.asarray(c.start)[:, None] - train[None], axis=-1)
    assert gap.min() > 1e-4
    with pytest.raises(ValueError, match="split"):
        S.split_key(0, "validation")


def test_point_field_geometry(field):
    spec = FIELD
    sc, info = field
    x0, goal = np.asarray(sc.start, float), np.asarray(sc.goal, float)
    length = np.linalg.norm(goal - x0, axis=-1)
    assert np.all((length >= 0.5 - 1e-6) & (length <= 1.5 + 1e-6))
    np.testing.assert_allclose(info.length, length, rtol=1e-5)
    caps = sc.obstacles.capsules
    a, b, r = (np.asarray(v, float) for v in (caps.a, caps.b, caps.radius))
    mask = np.asarray(sc.obstacles.mask)
    assert mask.shape == (256, 6) and np.all(mask.sum(-1) == np.asarray(info.n_obstacles))
    assert np.all(mask.sum(-1) <= 5)
    # Start and goal are clear of every present obstacle by keep_clear (at t = 0).
    for p in (x0, goal):
        d = segment_distance(p[:, None], a, b) - r
        assert np.all(d[mask] > spec.keep_clear - 1e-6)
    # Static obstacles sit on or near the line: the axis (a sphere's centre) within
    # offset_max radii (exactly on it for the on_line ones), their middle between the ends.
    static = np.asarray(info.family) != S.FAMILIES.index("crossing")
    mask = mask & static[:, None]
    centre = 0.5 * (a + b)
    line = segment_distance(centre, x0[:, None], goal[:, None])
    assert np.all(line[mask] <= r[mask] * spec.offset[1] + 1e-5)
    assert np.mean(line[mask] < 1e-6) > 0.15
    bar = np.linalg.norm(b - a, axis=-1) > 0
    u = (goal - x0) / length[:, None]
    ax = (b - a) / np.maximum(np.linalg.norm(b - a, axis=-1, keepdims=True), 1e-12)
    assert np.all(np.abs(np.sum(ax * u[:, None], -1))[bar & mask] < 1e-5)  # bars across


def test_moving_families(field):
    sc, info = field
    fam = np.asarray(info.family)
    assert set(np.unique(fam)) == {0, 1, 2}
    ov = np.linalg.norm(np.asarray(sc.obstacle_velocity), axis=-1)
    gv = np.linalg.norm(np.asarray(sc.goal_velocity), axis=-1)
    crossing, moving_goal = fam == S.FAMILIES.index("crossing"), fam == S.FAMILIES.index(
        "moving_goal")
    spec = FIELD
    assert np.all((ov[crossing] >= spec.speed[0] - 1e-6) & (ov[crossing] <= spec.speed[1]))
    assert np.all(ov[~crossing] == 0)
    assert np.all((gv[moving_goal] >= spec.goal_speed[0] - 1e-6)
                  & (gv[moving_goal] <= spec.goal_speed[1] + 1e-6))
    assert np.all(gv[~moving_goal] == 0)
    # Crossing obstacles move perpendicular to the line and pass through it (at the time the
    # nominal DMP gets there), starting away from it.
    x0, goal = np.asarray(sc.start), np.asarray(sc.goal)
    u = (goal - x0) / np.linalg.norm(goal - x0, axis=-1, keepdims=True)
    v = np.asarray(sc.obstacle_velocity)[crossing]
    assert np.all(np.abs(np.sum(v * u[crossing][:, None], -1)) < 1e-5)
    c0 = 0.5 * np.asarray(sc.obstacles.capsules.a + sc.obstacles.capsules.b)[crossing]
    t = np.linspace(0, 1.5, 151)[:, None, None, None]
    rel = c0 + t * v - x0[crossing][:, None]
    perp = rel - np.sum(rel * u[crossing][:, None], -1, keepdims=True) * u[crossing][:, None]
    dist = np.linalg.norm(perp, axis=-1)  # (T, Bc, O)
    m = np.asarray(sc.obstacles.mask)[crossing]
    assert np.all((dist.min(0) <= 0.005)[m])
    assert np.all((dist[0] > 0.01)[m])


def test_dual_arm_scenes_start_clear():
    arm = jaxdmp.kinova_gen3_arm()
    sc, info = S.arm_scenarios(arm, 4, seed=0, split="test", n_arms=2, moving="both",
                               dtype=F32)
    assert sc.start.shape == (4, 2, 7) and sc.goal.shape == (4, 2, 3)
    assert sc.base.shape == (4, 2, 4, 4) and np.all(np.asarray(info.moving))
    np.testing.assert_allclose(np.asarray(sc.base)[:, :, 1, 3], [[-0.3, 0.3]] * 4, atol=1e-6)
    caps = arm.kinematics(sc.start, sc.base).capsules  # (B, A, L)
    la, lb, lr = (np.asarray(v, float) for v in (caps.a, caps.b, caps.radius))
    oa, ob, orad = (np.asarray(v, float) for v in (sc.obstacles.capsules.a,
                                                   sc.obstacles.capsules.b,
                                                   sc.obstacles.capsules.radius))
    mask = np.asarray(sc.obstacles.mask)
    # Brute force: sample points along each link segment against every obstacle segment.
    s = np.linspace(0, 1, 41)[:, None]
    for i in range(4):
        pts = (la[i].reshape(-1, 1, 3) + s * (lb[i] - la[i]).reshape(-1, 1, 3))  # (AL, S, 3)
        for j in np.flatnonzero(mask[i]):
            d = segment_distance(pts, oa[i, j], ob[i, j]) - lr[i].reshape(-1, 1) - orad[i, j]
            assert d.min() > 0.02 - 1e-3


def test_four_arm_cells():
    """4-arm cells: bases on the corners of a 0.8 m square, every hand reaching sideways
    towards the cell's middle line (y = 0) by `reach`, obstacles clear of every arm, and no
    two arms in contact at the start (brute force on sampled link axes)."""
    arm = jaxdmp.kinova_gen3_arm()
    sc, info = S.arm_scenarios(arm, 32, seed=2026, split="test", n_arms=4, moving="both",
                               dtype=F32)
    assert sc.start.shape == (32, 4, 7) and sc.base.shape == (32, 4, 4, 4)
    np.testing.assert_allclose(np.asarray(sc.base)[0, :, :2, 3],
                               [[-0.4, -0.4], [-0.4, 0.4], [0.4, -0.4], [0.4, 0.4]], atol=1e-6)
    caps = arm.kinematics(sc.start, sc.base).capsules  # (B, A, L)
    la, lb, lr = (np.asarray(v, float) for v in (caps.a, caps.b, caps.radius))
    n_links = lr.shape[-1]
    for i, j in itertools.combinations(range(4), 2):  # every link pair of every arm pair
        li, lj = np.meshgrid(np.arange(n_links), np.arange(n_links), indexing="ij")
        li, lj = li.ravel(), lj.ravel()
        d = [oracles.capsule_distances(la[b, i, li], lb[b, i, li], lr[b, i, li],
                                       la[b, j, lj], lb[b, j, lj], lr[b, j, lj]).min()
             for b in range(len(lr))]
        assert min(d) > 0.0, (i, j, min(d))
    x0 = np.asarray(arm.kinematics(sc.start, sc.base).ee_pose[..., :3, 3])
    dy = np.asarray(sc.goal)[..., 1] - x0[..., 1]
    assert np.all(dy[:, 0::2] >= 0.3 - 1e-6) and np.all(dy[:, 1::2] <= -0.3 + 1e-6)
    assert np.all(np.abs(dy) <= 0.45 + 1e-6) and np.all(np.asarray(info.moving))
    with pytest.raises(ValueError, match="n_arms"):
        S.arm_scenarios(arm, 4, n_arms=3)


# ------------------------------------------------------------------------------ losses


@pytest.mark.parametrize("arms", [0, 2])
def test_end_effector_clearance_matches_brute_force(arms):
    """The EE-only clearance of the loss: the point after step t against the obstacles moved
    to time (t + 1) dt, masked ones ignored; free point (T, B) and two arms (T, B, A)."""
    rng = np.random.default_rng(7)
    n_t, n_b, n_o, dt = 6, 3, 3, 0.1
    lead = (n_t, n_b, arms) if arms else (n_t, n_b)
    x = rng.normal(size=(*lead, 3))
    a, b = rng.normal(size=(n_b, n_o, 3)), rng.normal(size=(n_b, n_o, 3))
    b[:, 0] = a[:, 0]  # a sphere
    r = rng.uniform(0.05, 0.2, (n_b, n_o))
    mask = np.ones((n_b, n_o), bool)
    mask[1, 2] = False
    vel = rng.normal(size=(n_b, n_o, 3))
    start = np.zeros((n_b, arms, 7)) if arms else np.zeros((n_b, 3))
    sc = jaxdmp.scenario(start, np.zeros((n_b, arms, 3)) if arms else np.zeros((n_b, 3)),
                         jaxdmp.obstacles(jaxdmp.Capsule(a, b, r), mask),
                         obstacle_velocity=vel)
    zeros = np.zeros_like(x)
    tr = jaxdmp.Trajectory(x, zeros, None, None, zeros, np.zeros(lead), zeros)
    got = np.asarray(jax.jit(T._ee_clearance, static_argnums=3)(tr, sc, dt, 1))
    want = np.full(lead, np.inf)
    for t in range(n_t):
        shift = vel * (t + 1) * dt
        for i in range(n_b):
            for j in np.flatnonzero(mask[i]):
                p = x[t, i]
                d = segment_distance(p, a[i, j] + shift[i, j], b[i, j] + shift[i, j]) - r[i, j]
                want[t, i] = np.minimum(want[t, i], d)
    np.testing.assert_allclose(got, want, atol=1e-12)


# ----------------------------------------------------------------------------- tuning


@pytest.fixture(scope="module")
def tuned():
    """Tune gamma and beta from the published gains on training scenes (float32), evaluate
    the seed's, the published and the tuned gains on held-out scenes: one compile each."""
    dmp = jaxdmp.dmp_params(dim=3, dtype=F32)
    train = S.point_scenarios(256, seed=0, split="train", spec=SPHERES, dtype=F32)
    test = S.point_scenarios(256, seed=0, split="test", spec=SPHERES, dtype=F32)
    start = gains(gamma=GAMMA_PYDMP, beta=BETA_PYDMP, dtype=F32)
    res = T.tune(dmp, train, STEPS, DT, iterations=40, gains=start, batch_size=32,
                 progress=False)
    rows = {
        "seed (gamma 35)": T.evaluate(dmp, gains(gamma=GAMMA_SEED, dtype=F32), test, STEPS, DT),
        "published (1000, 20/pi)": T.evaluate(dmp, start, test, STEPS, DT),
        "tuned": T.evaluate(res.dmp, res.gains, test, STEPS, DT),
    }
    return res, rows


def test_tuned_gains_beat_seed_and_published_on_held_out(tuned):
    res, rows = tuned
    print(f"\nheld-out point scenes (256, spheres r 2-12 cm on/near 0.5-1.5 m paths); tuned "
          f"gamma = {float(res.gains.gamma):.1f}, beta = {float(res.gains.beta):.3f}")
    print(f"{'gains':26s} {'collision rate':>15s} {'loss':>9s} {'min clearance q05 [m]':>22s}")
    for name, ev in rows.items():
        print(f"{name:26s} {ev.collision_rate:15.3f} {ev.loss:9.3f} "
              f"{np.quantile(ev.min_clearance, 0.05):22.4f}")
    tuned_ev = rows["tuned"]
    for name in ("seed (gamma 35)", "published (1000, 20/pi)"):
        assert tuned_ev.collision_rate < rows[name].collision_rate, name
        assert tuned_ev.loss < rows[name].loss, name
    assert rows["published (1000, 20/pi)"].collision_rate > 0.05  # the motivation holds
    assert res.compiles == 1  # one compiled update step for every iteration


def test_loss_decreases_on_average(tuned):
    res, _ = tuned
    loss = res.history["loss"]
    assert loss.shape == (40,) and np.all(np.isfinite(loss))
    windows = loss.reshape(4, 10).mean(axis=1)
    print("\nwindowed mean training loss:", np.round(windows, 3))
    assert windows[-1] < 0.5 * windows[0]
    # Monotone on average: no window exceeds the previous one by more than mini-batch noise.
    assert np.all(windows[1:] <= windows[:-1] * 1.3 + 0.05)
    assert res.history["gamma"].shape == (40,) and res.history["gamma"][0] == pytest.approx(
        GAMMA_PYDMP, rel=1e-5)


def test_per_family_gains_and_sampler(field):
    """A traceable sampler drawing 'mixed' scenes inside the step, one gain set per family."""
    sampler = functools.partial(S.sample_point, batch=8, family="mixed", spec=SPHERES,
                                dtype=F32)
    dmp = jaxdmp.dmp_params(dim=3, dtype=F32)
    res = T.tune(dmp, sampler, 40, 0.02, iterations=3, gains=gains(gamma=500.0, dtype=F32),
                 params=("gamma", "beta", "K"), n_families=3, progress=False)
    assert res.gains.gamma.shape == (3,) and res.dmp.K.shape == (3, 1)
    assert res.history["gamma"].shape == (3, 3) and res.compiles == 1
    test, info = field
    ev = T.evaluate(res.dmp, res.gains, (test, info), 40, 0.02, family=info.family)
    # Gathered per scene, the gains equal those of each scene's family.
    per_scene = T.family_gains(res.gains, info.family)
    np.testing.assert_array_equal(per_scene.gamma, np.asarray(res.gains.gamma)[info.family])
    assert np.isfinite(ev.loss) and 0.0 <= ev.collision_rate <= 1.0


# -------------------------------------------------------------------------- gradients


def central_differences(f, x, h):
    out = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        out.append((f(x + e) - f(x - e)) / (2 * h))
    return np.array(out)


def test_point_gradients_match_finite_differences():
    spec = dataclasses.replace(SPHERES, offset=(0.3, 1.0), n_obstacles=(1, 2))
    sc, _ = S.point_scenarios(4, seed=5, split="test", spec=spec, dtype=jnp.float64)
    dmp = jaxdmp.dmp_params(dim=3, dtype=jnp.float64)
    w = T.LossWeights(margin=0.1)

    def loss(theta):  # log gamma, log beta, K through the public functions
        g = gains(gamma=jnp.exp(theta[0]), beta=jnp.exp(theta[1]), dtype=jnp.float64)
        d = dataclasses.replace(dmp, K=theta[2], D=2.0 * jnp.sqrt(theta[2]))
        tr = jaxdmp.rollout(d, g, sc, 120, 0.01)
        return jnp.mean(T.loss_terms(tr, sc, 0.01, w).total)

    f = jax.jit(jax.value_and_grad(loss))
    theta = np.array([np.log(800.0), np.log(5.0), 140.0])
    value, grad = f(theta)
    fd = central_differences(lambda t: float(f(t)[0]), theta, 1e-5)
    print("\npoint: loss", float(value), "grad", np.asarray(grad), "central FD", fd)
    assert np.all(np.abs(np.asarray(grad)) > 1e-6)
    np.testing.assert_allclose(grad, fd, rtol=2e-5, atol=1e-9)


def test_clearance_knee_against_the_hand_derived_penalty():
    """The clearance term on trajectories of constant clearance c (temperature 1e-7 m: the
    soft minimum and hinge are the hard ones, less temperature ln T): h = max(margin - c, 0) /
    margin, h^2 without a knee, h^2 / (1 + h / knee) with one; its slope in c is bounded by
    2 / margin (knee 1: a link deep in an obstacle no longer dominates), and never NaN."""
    spec = dataclasses.replace(SPHERES, n_obstacles=(1, 2))
    sc, _ = S.point_scenarios(6, seed=3, split="test", spec=spec, dtype=jnp.float64)
    dmp = jaxdmp.dmp_params(dim=3, dtype=jnp.float64)
    tr = jaxdmp.rollout(dmp, gains(dtype=jnp.float64), sc, 8, 0.01)
    c = np.array([0.05, 0.01, 0.0, -0.02, -0.05, -1.0])  # m, one per scene
    margin = 0.01

    def term(c, knee):
        t = tr._replace(clearance=jnp.broadcast_to(c, tr.clearance.shape))
        w = T.LossWeights(margin=margin, temperature=1e-7, clearance_knee=knee)
        return T.loss_terms(t, sc, 0.01, w).clearance

    # The soft minimum of T equal values c is c - temperature ln T.
    h = np.maximum(margin - (c - 1e-7 * np.log(tr.clearance.shape[0])), 0.0) / margin
    np.testing.assert_allclose(term(jnp.asarray(c), 0.0), h**2, rtol=1e-5, atol=1e-6)
    for knee in (1.0, 4.0):
        np.testing.assert_allclose(term(jnp.asarray(c), knee), h**2 / (1 + h / knee),
                                   rtol=1e-5, atol=1e-6)
    slope = jax.jacfwd(lambda c: term(c, 1.0))(jnp.asarray(c))
    slope = np.diag(np.asarray(slope))
    # d/dc [h^2 / (1 + h)] = -(2h + h^2) / (1 + h)^2 / margin: hand-derived, in (-2/margin, 0]
    np.testing.assert_allclose(slope, -(2 * h + h**2) / (1 + h) ** 2 / margin, rtol=1e-5,
                               atol=1e-3)
    assert np.all(np.isfinite(slope)) and np.all(slope >= -2 / margin)
    quad = np.diag(np.asarray(jax.jacfwd(lambda c: term(c, 0.0))(jnp.asarray(c))))
    assert np.all(np.isfinite(quad)) and quad[-1] < -2e4  # quadratic: 2 h / margin at 1 m deep


def test_arm_gradients_match_finite_differences():
    """Whole-arm avoidance of a Gen3: one scene, 20 steps, an obstacle near the forearm and one
    near the end-effector path (repulsion and steering both act)."""
    arm = jaxdmp.kinova_gen3_arm()
    q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0])
    kin = arm.kinematics(q0)
    x0 = np.asarray(kin.ee_pose[:3, 3])
    goal = x0 + np.array([-0.1, 0.35, 0.1])
    fore = np.asarray(0.5 * (kin.capsules.a[4] + kin.capsules.b[4]))
    centres = np.stack([fore + np.array([0.0, 0.12, 0.0]),
                        x0 + 0.15 * (goal - x0) + np.array([0.0, 0.02, -0.06])])
    obs = jaxdmp.obstacles(jaxdmp.sphere(centres[None], np.array([[0.04, 0.03]])))
    sc = jaxdmp.scenario(q0[None, None], goal[None, None], obs)
    dmp = jaxdmp.dmp_params(dim=3, dtype=jnp.float64)
    w = T.LossWeights(margin=0.15)
    cfg = ControlConfig(avoidance="push")

    def loss(theta):  # log gamma, log beta, K, log repulsion
        g = gains(gamma=jnp.exp(theta[0]), beta=jnp.exp(theta[1]), repulsion=jnp.exp(theta[3]),
                  dtype=jnp.float64)
        d = dataclasses.replace(dmp, K=theta[2], D=2.0 * jnp.sqrt(theta[2]))
        tr = jaxdmp.rollout(d, g, sc, 20, 0.01, arm=arm, config=cfg)
        terms = T.loss_terms(tr, sc, 0.01, w)
        return jnp.mean(terms.total), terms.min_clearance

    f = jax.jit(jax.value_and_grad(loss, has_aux=True))
    theta = np.array([np.log(1000.0), np.log(BETA_PYDMP), 156.25, 0.0])
    (value, min_clear), grad = f(theta)
    assert float(min_clear[0]) < 0.15  # the clearance penalty is active
    fd = central_differences(lambda t: float(f(t)[0][0]), theta, 1e-5)
    print("\narm: loss", float(value), "grad", np.asarray(grad), "central FD", fd)
    assert np.all(np.abs(np.asarray(grad)) > 1e-8)
    np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-9)


# ------------------------------------------------------------ tuning that says what it did


def test_robust_clipping_against_float64_reference():
    """Gradients of 1e23 in float32 (a rollout near contact): optax's own clip squares them,
    overflows and returns zeros; the robust clip returns g / |g| * max_norm, as NumPy in
    float64 computes it, and Adam behind it keeps moving."""
    g = {"a": jnp.array([3e23, -4e23], F32), "b": jnp.array([1e22], F32)}
    ref = {k: np.asarray(v, np.float64) for k, v in g.items()}
    norm = np.sqrt(sum(np.sum(v * v) for v in ref.values()))
    assert float(T.robust_global_norm(g)) == pytest.approx(norm, rel=1e-6)
    clipped, _ = T.clip_by_robust_global_norm(2.0).update(g, optax_empty())
    for k in g:
        np.testing.assert_allclose(np.asarray(clipped[k]), 2.0 * ref[k] / norm, rtol=1e-6)
    small = {"a": jnp.array([0.3, -0.4], F32)}  # under the norm: unchanged
    np.testing.assert_array_equal(
        T.clip_by_robust_global_norm(2.0).update(small, optax_empty())[0]["a"], small["a"])
    assert float(T.robust_global_norm({"a": jnp.zeros(3, F32)})) == 0.0
    assert np.isinf(float(T.robust_global_norm({"a": jnp.array([1.0, np.inf], F32)})))
    import optax

    plain = optax.adam(1e-2)
    ours = optax.chain(T.clip_by_robust_global_norm(1.0), optax.adam(1e-2))
    params = {"a": jnp.zeros(2, F32), "b": jnp.zeros(1, F32)}
    for opt, moves in ((plain, False), (ours, True)):
        state = opt.init(params)
        for _ in range(3):
            upd, state = opt.update(g, state, params)
        leaves = np.concatenate([np.asarray(v) for v in jax.tree.leaves(upd)])
        assert np.all(np.isfinite(leaves))
        # Adam's first steps move each entry by ~lr against the sign of its gradient.
        assert np.any(leaves != 0) == moves, opt


def optax_empty():
    import optax

    return optax.EmptyState()


@pytest.fixture(scope="module")
def small_pool():
    """32 point scenes, 60 steps: a short rollout to exercise tune's bookkeeping."""
    return (S.point_scenarios(32, seed=4, split="train", spec=SPHERES, dtype=F32),
            S.point_scenarios(16, seed=4, split="test", spec=SPHERES, dtype=F32))


def test_tune_reports_frozen_and_non_finite_state(small_pool):
    import optax

    train, _ = small_pool
    dmp = jaxdmp.dmp_params(dim=3, dtype=F32)
    start = gains(gamma=500.0, dtype=F32)
    # An optimiser that outputs zeros for a finite gradient: the freeze the history must show.
    with pytest.warns(RuntimeWarning, match="all-zero update"):
        res = T.tune(dmp, train[0], 60, 0.02, iterations=3, gains=start, progress=False,
                     optimizer=optax.scale(0.0))
    assert res.history["zero_update"].tolist() == [True] * 3
    assert np.all(res.history["grad_norm"] > 0) and not np.any(res.history["skipped"])
    assert float(res.gains.gamma) == pytest.approx(500.0, rel=1e-6)  # nothing moved

    def overflowing():  # a state that turns infinite at the first update
        def init(p):
            return jnp.ones((), F32)

        def update(u, s, p=None):
            return u, s * jnp.asarray(np.inf, F32)

        return optax.GradientTransformation(init, update)

    with pytest.warns(RuntimeWarning, match="optimiser state is not finite"):
        res = T.tune(dmp, train, 60, 0.02, iterations=5, gains=start, progress=False,
                     optimizer=overflowing())
    assert res.stopped == "not finite" and len(res.history["loss"]) == 1


def test_new_weights_and_start_gains_reuse_the_compiled_update(small_pool):
    """The loss weights, the start gains and the DMP are arguments of tune's compiled step,
    not constants: a second tune that changes only their values is served by the persistent
    compilation cache (the suite's, tests/conftest.py; JAX's own cache events: a miss would
    mean a recompile)."""
    from jax._src import monitoring

    train, _ = small_pool
    dmp = jaxdmp.dmp_params(dim=3, dtype=F32)
    events = []
    listener = lambda name, **kw: events.append(name)  # noqa: E731
    old = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # store everything
    monitoring.register_event_listener(listener)
    try:
        T.tune(dmp, train, 30, 0.01, iterations=2, batch_size=8, progress=False,
               weights=T.LossWeights(margin=0.03))
        events.clear()
        res = T.tune(jaxdmp.dmp_params(dim=3, K=100.0, dtype=F32), train, 30, 0.01,
                     gains=gains(gamma=100.0, dtype=F32), iterations=2, batch_size=8,
                     progress=False, weights=T.LossWeights(margin=0.02, goal=3.0))
    finally:
        monitoring.unregister_event_listener(listener)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", old)
    assert "/jax/compilation_cache/cache_hits" in events
    assert "/jax/compilation_cache/cache_misses" not in events
    assert np.isfinite(res.history["loss"]).all()


def test_early_stopping_returns_the_best_held_out_gains(small_pool):
    """Gradient *ascent* makes every held-out evaluation worse than the start: with patience
    2 the loop stops after two evaluations and returns the starting gains."""
    import optax

    train, test = small_pool
    dmp = jaxdmp.dmp_params(dim=3, dtype=F32)
    start = gains(gamma=200.0, beta=2.0, dtype=F32)
    res = T.tune(dmp, train, 60, 0.02, iterations=30, gains=start, progress=False,
                 optimizer=optax.sgd(-0.3), held_out=test, eval_every=2, patience=2)
    assert res.stopped == "early stopping" and len(res.history["loss"]) == 4
    assert res.best_iteration == 0
    assert float(res.gains.gamma) == pytest.approx(200.0, rel=1e-6)
    h = res.history["held_out_loss"]
    assert np.isnan(h[0]) and np.isnan(h[2]) and np.all(np.isfinite(h[[1, 3]]))
    start_eval = T.evaluate(dmp, start, test, 60, 0.02)
    assert res.held_out_start["loss"] == pytest.approx(start_eval.loss, rel=1e-5)
    assert np.all(h[[1, 3]] > start_eval.loss)


def test_truncated_backpropagation_matches_resumed_finite_differences():
    """window = w: the gradient of the final position through the last window only. The
    reference: the rollout's state at the last cut, resumed by `dmp_rollout` (an independent
    integrator) with K +- h, central differences; and without a window, the full gradient."""
    from jaxdmp.rollout import rollout_kernel

    f64 = jnp.float64
    dmp = jaxdmp.dmp_params(dim=3, dtype=f64)
    start, goal = np.array([0.1, -0.2, 0.3]), np.array([0.6, 0.4, 0.1])
    sc = jaxdmp.scenario(start[None], goal[None], jaxdmp.obstacles(
        jaxdmp.sphere(np.zeros((1, 1, 3)), np.zeros((1, 1))), np.zeros((1, 1), bool)))
    steps, dt, w = 50, 0.01, 20  # cuts before steps 20 and 40: the last window is 10 steps
    weight = np.array([1.0, -2.0, 0.5])

    def final(k, window):
        d = dataclasses.replace(dmp, K=k)  # D fixed: K alone enters the steps
        tr = rollout_kernel(None, d, gains(dtype=f64), sc, steps, dt, ControlConfig(), None, None,
                            window)
        return jnp.sum(tr.x[-1, 0] * weight), tr

    k0 = float(dmp.K)
    tr = final(k0, None)[1]
    grad_w = float(jax.jit(jax.grad(lambda k: final(k, w)[0]))(k0))
    grad_full = float(jax.jit(jax.grad(lambda k: final(k, None)[0]))(k0))
    cut = 40  # the state entering step 40 is the one after step 39
    s_cut = float(np.exp(-float(dmp.alpha) * cut * dt / float(dmp.tau)))

    def resumed(k, n, x, v, s):
        d = dataclasses.replace(dmp, K=k)
        out = jaxdmp.dmp_rollout(d, x, goal, dt, n, v0=v, s0=s, x_start=start)
        return float(np.sum(np.asarray(out.x[-1]) * weight))

    h = 1e-4
    x_c, v_c = np.asarray(tr.x[cut - 1, 0]), np.asarray(tr.v[cut - 1, 0])
    fd_w = (resumed(k0 + h, steps - cut, x_c, v_c, s_cut)
            - resumed(k0 - h, steps - cut, x_c, v_c, s_cut)) / (2 * h)
    fd_full = (resumed(k0 + h, steps, start, np.zeros(3), 1.0)
               - resumed(k0 - h, steps, start, np.zeros(3), 1.0)) / (2 * h)
    print(f"\ntruncated {grad_w:.6e} (resumed FD {fd_w:.6e}); full {grad_full:.6e} "
          f"(FD {fd_full:.6e})")
    assert grad_w == pytest.approx(fd_w, rel=1e-6)
    assert grad_full == pytest.approx(fd_full, rel=1e-6)
    assert abs(grad_w - grad_full) > 1e-3 * abs(grad_full)  # the truncation is real
    # The forward values do not change.
    np.testing.assert_array_equal(final(k0, w)[1].x, tr.x)
