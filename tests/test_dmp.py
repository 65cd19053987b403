"""Tests of jaxdmp.dmp against independent references: a hand-written NumPy Euler integration
of the same equations, NumPy evaluations of the forcing term, movement_primitives' DMP, closed
forms (goal-step jumps, the canonical system) and central finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdmp import dmp as D
from jaxdmp.dmp import DMPState, dmp_acceleration, dmp_params, dmp_rollout, forcing, imitate

DT = 0.005


# ----------------------------------------------------------------------------- references


def np_forcing(weights, centres, widths, s):
    """f(s) = s sum_i w_i psi_i / sum_i psi_i, psi_i = exp(-h_i (s - c_i)^2); s (N,)."""
    psi = np.exp(-widths * (np.asarray(s)[:, None] - centres) ** 2)  # (N, n)
    return np.asarray(s)[:, None] * (psi @ weights.T) / psi.sum(-1, keepdims=True)


def np_rollout(p, x0, goal, dt, steps, v0=None, s0=1.0):
    """Semi-implicit Euler, written out in NumPy for one DMP (no batch): goal (dim,) or a
    trajectory (steps, dim)."""
    K, Dd, alpha, tau = (np.asarray(a, float) for a in (p.K, p.D, p.alpha, p.tau))
    w, c, h = (np.asarray(a, float) for a in (p.weights, p.centres, p.widths))
    x = np.array(x0, float)
    v = np.zeros_like(x) if v0 is None else np.array(v0, float)
    s = float(s0)
    goal = np.asarray(goal, float)
    xs = []
    for k in range(steps):
        g = goal[k] if goal.ndim == 2 else goal
        acc = K * (g - x) - Dd * v
        if p.form == "hoffmann":
            acc = acc - K * (g - x0) * s + K * np_forcing(w, c, h, [s])[0]
        v = v + dt * acc / tau
        x = x + dt * v / tau
        s = s * np.exp(-alpha * dt / tau)
        xs.append(x.copy())
    return np.array(xs)


def min_jerk_demo(n_t=201):
    """A curved 3D demonstration over 1 s: minimum-jerk progress m(t) along x, a bump in y."""
    t = np.linspace(0.0, 1.0, n_t)
    m = 10 * t**3 - 15 * t**4 + 6 * t**5
    return np.stack([0.5 * m, 0.2 * np.sin(np.pi * m), 0.1 * m**2], -1)


@pytest.fixture(scope="module")
def learned():
    demo = min_jerk_demo()
    return demo, imitate(demo, DT, n_basis=20, method="least_squares")


# --------------------------------------------------------------------- basis and forcing


def test_phase_is_the_canonical_solution_and_rollout_phase_matches():
    t = np.linspace(0, 3, 7)
    np.testing.assert_allclose(D.phase(t, 4.0, 2.0), np.exp(-2.0 * t), rtol=1e-15)
    p = dmp_params(alpha=3.0, tau=1.5)
    tr = dmp_rollout(p, np.zeros(3), np.ones(3), DT, 100)
    np.testing.assert_allclose(tr.s, np.exp(-3.0 * DT * np.arange(1, 101) / 1.5), rtol=1e-12)


def test_basis_matches_movement_primitives_construction():
    from movement_primitives.dmp import DMP

    for n in (2, 5, 10, 25):
        theirs = DMP(3, execution_time=1.0, n_weights_per_dim=n).forcing_term
        ours = dmp_params(n_basis=n, overlap=0.8, alpha=theirs.alpha_z)
        np.testing.assert_allclose(ours.centres, theirs.centers, rtol=1e-13)
        np.testing.assert_allclose(ours.widths, theirs.widths, rtol=1e-10)
    # The documented closed form: c_i = exp(-alpha i / (n - 1)), psi_i(c_{i+1}) = overlap.
    p = dmp_params(n_basis=7, alpha=2.0, overlap=0.3)
    np.testing.assert_allclose(p.centres, np.exp(-2.0 * np.arange(7) / 6), rtol=1e-15)
    psi_next = np.exp(-p.widths[:-1] * (p.centres[1:] - p.centres[:-1]) ** 2)
    np.testing.assert_allclose(psi_next, 0.3, rtol=1e-12)


def test_forcing_matches_numpy():
    rng = np.random.default_rng(0)
    p = dmp_params(dim=3, n_basis=12, weights=rng.normal(size=(3, 12)))
    s = np.concatenate([[1.0, 0.0], rng.uniform(0, 1, 200)])
    got = np.asarray(forcing(p, s))
    ref = np_forcing(np.asarray(p.weights), np.asarray(p.centres), np.asarray(p.widths), s)
    assert got.shape == (202, 3)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-14)
    # Batched DMPs: weights (B, dim, n) against s (B,).
    wb = rng.normal(size=(4, 3, 12))
    pb = dmp_params(dim=3, n_basis=12, weights=wb)
    got = np.asarray(forcing(pb, s[:4]))
    for b in range(4):
        ref = np_forcing(wb[b], np.asarray(p.centres), np.asarray(p.widths), s[b:b + 1])[0]
        np.testing.assert_allclose(got[b], ref, rtol=1e-12, atol=1e-14)


@pytest.mark.default_codegen
def test_no_nan_at_s_zero_underflowing_basis_and_zero_velocity():
    rng = np.random.default_rng(1)
    p = dmp_params(dim=2, n_basis=5, weights=rng.normal(size=(2, 5)))
    # Widths so narrow that every raw psi_i underflows to 0 between the centres.
    narrow = D.DMP(p.K, p.D, p.alpha, p.tau, p.weights, p.centres, p.widths * 1e9,
                   form="hoffmann", n_basis=5)
    s_mid = 0.5 * (float(p.centres[1]) + float(p.centres[2]))
    assert np.all(np.exp(-np.asarray(narrow.widths) * (s_mid - np.asarray(p.centres)) ** 2)
                  == 0)
    for dmp in (p, narrow):
        for s in (0.0, s_mid, 1.0, 1e-300):
            val = forcing(dmp, s)
            g = jax.grad(lambda d, s: jnp.sum(forcing(d, s)), argnums=(0, 1))(dmp, s)
            assert np.all(np.isfinite(val))
            assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree.leaves(g))
    # The underflowing case falls back to the continuous limit (nearest basis function).
    val = np.asarray(forcing(narrow, s_mid + 1e-6))
    np.testing.assert_allclose(val, (s_mid + 1e-6) * np.asarray(p.weights)[:, 1], rtol=1e-12)
    # A rollout started at rest, at s = 0, at the goal: finite values and gradients.
    end = lambda d: jnp.sum(dmp_rollout(d, jnp.ones(2), jnp.ones(2), DT, 20, s0=0.0).x[-1])  # noqa: E731
    assert np.isfinite(end(narrow))
    assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree.leaves(jax.grad(end)(narrow)))


# ------------------------------------------------------------------------------ dynamics


@pytest.mark.parametrize("form", ["hoffmann", "simplified"])
def test_converges_to_goal_from_several_starts(form):
    rng = np.random.default_rng(2)
    starts = rng.uniform(-1, 1, (6, 3))
    goal = np.array([0.4, -0.3, 0.5])
    weights = 0.3 * rng.normal(size=(3, 20)) if form == "hoffmann" else None
    p = dmp_params(form=form, weights=weights)
    tr = dmp_rollout(p, starts, goal, 0.01, 300)  # 3 s = 3 tau
    err = np.linalg.norm(np.asarray(tr.x[-1]) - goal, axis=-1)
    assert tr.x.shape == (300, 6, 3)
    assert np.all(err < 1e-3), err


@pytest.mark.parametrize("form", ["hoffmann", "simplified"])
def test_rollout_matches_numpy_euler_reference(form):
    rng = np.random.default_rng(3)
    p = dmp_params(form=form, K=np.array([100.0, 150.0, 200.0]), D=np.array([18.0, 25.0, 30.0]),
                   tau=1.3, weights=0.2 * rng.normal(size=(3, 20)))
    x0, goal, v0 = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    got = np.asarray(dmp_rollout(p, x0, goal, DT, 250, v0=v0, s0=0.9).x)
    ref = np_rollout(p, x0, goal, DT, 250, v0=v0, s0=0.9)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)


def test_batched_parameters_broadcast_like_a_loop():
    rng = np.random.default_rng(4)
    K = rng.uniform(50, 200, (4, 1))
    tau = rng.uniform(0.5, 2.0, 4)
    w = 0.2 * rng.normal(size=(4, 3, 20))
    base = dmp_params()
    p = D.DMP(K, 2 * np.sqrt(K), base.alpha, tau, w, base.centres, base.widths)
    x0 = rng.normal(size=(4, 3))
    got = np.asarray(dmp_rollout(p, x0, np.zeros(3), DT, 100).x)
    for b in range(4):
        pb = dmp_params(K=K[b, 0], tau=tau[b], weights=w[b])
        ref = np_rollout(pb, x0[b], np.zeros(3), DT, 100)
        np.testing.assert_allclose(got[:, b], ref, rtol=1e-10, atol=1e-12)
    # vmap over DMPs gives the same.
    mapped = jax.vmap(lambda d, x: dmp_rollout(d, x, jnp.zeros(3), DT, 100).x, out_axes=1)(
        D.DMP(jnp.asarray(K), jnp.asarray(2 * np.sqrt(K)), jnp.broadcast_to(base.alpha, (4,)),
              jnp.asarray(tau), jnp.asarray(w), jnp.broadcast_to(base.centres, (4, 20)),
              jnp.broadcast_to(base.widths, (4, 20))), x0)
    np.testing.assert_allclose(mapped, got, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("form, smooth, with_weights", [
    ("simplified", False, False), ("hoffmann", True, False), ("hoffmann", True, True)])
def test_matches_movement_primitives_open_loop(form, smooth, with_weights):
    """movement_primitives' DMP: tau^2 y'' = alpha_y (beta_y (g - y) - tau y'
    [- beta_y (g - y0) z]) + f_mp(z) + C, the bracket only with smooth_scaling. With
    K = alpha_y beta_y, D = alpha_y, v = tau y', it is our system with f_mp = K f (same
    bases at overlap 0.8); smooth_scaling=True is the hoffmann form, False with zero weights
    the simplified form (False with weights, Ijspeert 2013's form, is not one of ours). Its
    Euler step is our semi-implicit Euler, but evaluates the phase at the end of each step:
    starting at s0 = phase(dt) reproduces it. It also learns weights differently (ridge
    regression on the demo), so only the execution is compared."""
    from movement_primitives.dmp import DMP

    rng = np.random.default_rng(5)
    x0, goal = np.array([0.1, -0.2, 0.3]), np.array([0.6, 0.3, 0.1])
    ref = DMP(3, execution_time=1.0, dt=DT, n_weights_per_dim=10, smooth_scaling=smooth,
              int_dt=DT)
    ref.configure(start_y=x0, goal_y=goal)
    w = 0.3 * rng.normal(size=(3, 10)) if with_weights else None
    p = dmp_params(n_basis=10, form=form, overlap=0.8, alpha=ref.forcing_term.alpha_z,
                   weights=w)
    ref.forcing_term.weights_[:] = np.asarray(p.K * p.weights)
    t, y = ref.open_loop(step_function="euler")
    got = dmp_rollout(p, x0, goal, DT, len(t) - 1, s0=D.phase(DT, p.alpha, p.tau))
    np.testing.assert_allclose(got.x, y[1:], rtol=0, atol=1e-12)


def test_matches_movement_primitives_with_obstacle_coupling():
    """End to end with the steering term as coupling_fn (tau = 1, where its coupling, fed the
    true velocity, equals ours, fed v = tau y'; see test_field)."""
    from movement_primitives.dmp import DMP, CouplingTermObstacleAvoidance3D

    from jaxdmp.field import steering_acceleration

    x0, goal = np.array([0.1, -0.2, 0.3]), np.array([0.6, 0.3, 0.1])
    obstacle = np.array([0.35, 0.08, 0.2])  # just off the straight path
    ref = DMP(3, execution_time=1.0, dt=DT, n_weights_per_dim=10, smooth_scaling=True,
              int_dt=DT)
    ref.configure(start_y=x0, goal_y=goal)
    t, y = ref.open_loop(coupling_term=CouplingTermObstacleAvoidance3D(obstacle, 300.0, 3.0),
                         step_function="euler")
    p = dmp_params(n_basis=10, overlap=0.8, alpha=ref.forcing_term.alpha_z)
    steer = lambda x, v: steering_acceleration(x, v, obstacle[None], 300.0, 3.0)  # noqa: E731
    got = dmp_rollout(p, x0, goal, DT, len(t) - 1, s0=D.phase(DT, p.alpha, p.tau),
                      coupling_fn=steer)
    free = dmp_rollout(p, x0, goal, DT, len(t) - 1, s0=D.phase(DT, p.alpha, p.tau))
    assert np.abs(np.asarray(free.x) - y[1:]).max() > 1e-3  # the coupling matters here
    np.testing.assert_allclose(got.x, y[1:], rtol=0, atol=1e-9)


def test_temporal_scaling():
    rng = np.random.default_rng(6)
    w = 0.3 * rng.normal(size=(3, 20))
    x0, goal = np.zeros(3), np.array([0.5, 0.2, -0.3])
    one = np.asarray(dmp_rollout(dmp_params(weights=w, tau=1.0), x0, goal, 0.01, 150).x)
    # Exact: the scheme depends on dt / tau only, so tau = 2 with 2 dt repeats it.
    two = np.asarray(dmp_rollout(dmp_params(weights=w, tau=2.0), x0, goal, 0.02, 150).x)
    np.testing.assert_allclose(two, one, rtol=1e-12, atol=1e-14)
    # Same dt: the tau = 2 path at time 2t is the tau = 1 path at t, up to the O(dt)
    # discretisation (the tau = 2 run is the finer one: dt / tau halves).
    slow = np.asarray(dmp_rollout(dmp_params(weights=w, tau=2.0), x0, goal, 0.01, 300).x)
    fine = np.asarray(dmp_rollout(dmp_params(weights=w, tau=1.0), x0, goal, 0.005, 300).x)
    np.testing.assert_allclose(slow[1::2], fine[1::2], rtol=0, atol=1e-12)
    gap = np.abs(slow[1::2] - one).max()
    assert 1e-4 < gap < 1e-2  # O(dt) on a 0.6 m motion: a real difference of step sizes


# -------------------------------------------------------------------- goal adaptation


@pytest.mark.parametrize("form", ["hoffmann", "simplified"])
def test_goal_step_jump_in_acceleration_is_exactly_k_dg_one_minus_s(form):
    """Moving g by dg changes tau v' by K dg (1 - s) in the hoffmann form (the -K (g - x0) s
    term cancels the s share of the spring's jump: 0 at the start, s = 1) and by K dg in the
    simplified form. The physical acceleration x'' = v' / tau jumps by that over tau^2."""
    rng = np.random.default_rng(7)
    K = np.array([100.0, 150.0, 200.0])
    tau = 1.7
    p = dmp_params(form=form, K=K, tau=tau, weights=0.3 * rng.normal(size=(3, 20)))
    x0, g = rng.normal(size=3), rng.normal(size=3)
    dg = rng.normal(size=3)
    for s in (1.0, 0.7, 0.2, 0.0):
        state = DMPState(rng.normal(size=3), rng.normal(size=3), np.asarray(s))
        _, before, _ = dmp_acceleration(p, state, g, x0)
        _, after, _ = dmp_acceleration(p, state, g + dg, x0)
        share = (1.0 - s) if form == "hoffmann" else 1.0
        np.testing.assert_allclose(np.asarray(after - before), K * dg * share / tau,
                                   rtol=1e-12, atol=1e-12)
        assert np.all(np.abs(after - before) <= K * np.abs(dg) * share / tau + 1e-12)


def test_goal_trajectory_rollout_moves_goal_mid_motion():
    p_h, p_s = dmp_params(form="hoffmann"), dmp_params(form="simplified")
    x0, g0, g1 = np.zeros(3), np.array([0.5, 0.0, 0.2]), np.array([0.3, 0.4, 0.2])
    steps, k = 300, 60
    goals = np.where(np.arange(steps)[:, None] < k, g0, g1)
    for p in (p_h, p_s):
        tr = dmp_rollout(p, x0, goals, 0.01, steps)
        np.testing.assert_allclose(tr.x, np_rollout(p, x0, goals, 0.01, steps), atol=1e-12)
        assert np.linalg.norm(np.asarray(tr.x[-1]) - g1) < 1e-3
        # The jump of v' at step k, from the trajectory's own velocities, is the closed form
        # (up to the O(dt) change of the state over one step).
        vdot = np.diff(np.concatenate([np.zeros((1, 3)), np.asarray(tr.v)]), axis=0) / 0.01
        jump = vdot[k] - vdot[k - 1]
        share = 1.0 - float(tr.s[k - 1]) if p.form == "hoffmann" else 1.0
        expect = float(p.K) * (g1 - g0) * share
        smooth = vdot[k - 1] - vdot[k - 2]
        np.testing.assert_allclose(jump, expect + smooth, atol=2 * np.abs(smooth).max() + 1e-9)
    # A constant goal trajectory is the fixed goal.
    fixed = dmp_rollout(p_h, x0, g0, 0.01, steps).x
    traj = dmp_rollout(p_h, x0, np.broadcast_to(g0, (steps, 3)), 0.01, steps).x
    np.testing.assert_allclose(traj, fixed, rtol=0, atol=0)


# ---------------------------------------------------------------------------- imitation


def test_imitation_reproduces_demo(learned):
    """Bounds (0.5 m demo, 201 samples at 5 ms, reproduced at the same dt): least squares,
    20 bases: <= 2.5 mm (measured 1.8 mm, all of it the O(dt) Euler error: halving dt halves
    it); LWR needs narrower, more bases: 50 bases at overlap 0.1 <= 3 mm (measured 2.4 mm)."""
    demo, p = learned
    rep = np.asarray(dmp_rollout(p, demo[0], demo[-1], DT, len(demo) - 1).x)
    err = np.abs(rep - demo[1:]).max()
    assert err < 2.5e-3
    half = np.asarray(dmp_rollout(p, demo[0], demo[-1], DT / 2, 2 * (len(demo) - 1)).x)
    err_half = np.abs(half[1::2] - demo[1:]).max()
    assert 1.6 < err / err_half < 2.4
    lwr = imitate(demo, DT, n_basis=50, overlap=0.1, method="lwr")
    rep = np.asarray(dmp_rollout(lwr, demo[0], demo[-1], DT, len(demo) - 1).x)
    assert np.abs(rep - demo[1:]).max() < 3e-3
    assert float(p.tau) == pytest.approx(1.0)


def test_lwr_weights_match_numpy_formula():
    demo = min_jerk_demo(101)
    dt = 0.01
    p = imitate(demo, dt, n_basis=8, overlap=0.5)
    tau = 1.0
    t = np.arange(101) * dt
    s = np.exp(-np.log(100.0) * t / tau)
    xd = np.gradient(demo, dt, axis=0)
    xdd = np.gradient(xd, dt, axis=0)
    K, Dd = D.K_DEFAULT, 2 * np.sqrt(D.K_DEFAULT)
    f = (tau**2 * xdd + Dd * tau * xd) / K - (demo[-1] - demo) + (demo[-1] - demo[0]) * s[:, None]
    c = np.exp(-np.log(100.0) * np.arange(8) / 7)
    h = np.log(2.0) / np.diff(c) ** 2
    h = np.append(h, h[-1])
    psi = np.exp(-h * (s[:, None] - c) ** 2)
    w = ((s[:, None] * psi).T @ f / ((s[:, None] ** 2) * psi).sum(0)[:, None]).T
    np.testing.assert_allclose(p.weights, w, rtol=1e-10, atol=1e-12)


def test_new_start_and_goal_keep_the_shape(learned):
    """Generalisation: the rollout to a new start/goal equals the NumPy reference, and (the
    system being linear) its deviation from the forcing-free motion between the same points
    equals the demo's deviation from its forcing-free motion: the learned shape is kept."""
    demo, p = learned
    x0, goal = np.array([0.2, -0.1, 0.4]), np.array([-0.3, 0.5, 0.0])
    steps = len(demo) - 1
    new = np.asarray(dmp_rollout(p, x0, goal, DT, steps).x)
    np.testing.assert_allclose(new, np_rollout(p, x0, goal, DT, steps), rtol=1e-10,
                               atol=1e-12)
    free = dataclass_replace(p, weights=np.zeros_like(p.weights))
    shape_new = new - np.asarray(dmp_rollout(free, x0, goal, DT, steps).x)
    rep = np.asarray(dmp_rollout(p, demo[0], demo[-1], DT, steps).x)
    shape_demo = rep - np.asarray(dmp_rollout(free, demo[0], demo[-1], DT, steps).x)
    np.testing.assert_allclose(shape_new, shape_demo, rtol=0, atol=1e-12)
    assert np.abs(shape_demo).max() > 0.05  # the forcing term does shape the motion


def dataclass_replace(p, **kw):
    import dataclasses

    return dataclasses.replace(p, **kw)


def test_imitate_batched_demos():
    demo = min_jerk_demo(101)
    both = np.stack([demo, demo[:, ::-1] * 0.7])
    pb = imitate(both, 0.01, n_basis=10)
    assert pb.weights.shape == (2, 3, 10)
    for b in range(2):
        np.testing.assert_allclose(pb.weights[b], imitate(both[b], 0.01, n_basis=10).weights,
                                   rtol=1e-12, atol=1e-14)


# ---------------------------------------------------------------------------- gradients


@pytest.fixture(scope="module")
def end_position():
    x0, goal = jnp.array([0.0, 0.1, -0.1]), jnp.array([0.4, -0.2, 0.3])
    w = jnp.asarray(np.random.default_rng(8).normal(size=3)) * 0.1

    @jax.jit
    def fn(K, weights, tau):
        base = dmp_params(weights=weights)
        p = dataclass_replace(base, K=K, D=2.0 * jnp.sqrt(K), tau=tau)
        return jnp.dot(dmp_rollout(p, x0, goal, 0.01, 60).x[-1], w)

    return fn


def test_rollout_gradients_match_finite_differences(end_position):
    rng = np.random.default_rng(9)
    point = [jnp.asarray(120.0), jnp.asarray(0.3 * rng.normal(size=(3, 20))), jnp.asarray(0.8)]
    grads = jax.grad(end_position, argnums=(0, 1, 2))(*point)
    h = 1e-6
    for i, name in enumerate(("K", "weights", "tau")):
        flat = np.asarray(point[i], float).ravel()
        fd = np.zeros_like(flat)
        for j in range(0, flat.size, max(1, flat.size // 12)):  # a dozen weights suffice
            up, dn = flat.copy(), flat.copy()
            up[j] += h
            dn[j] -= h
            args_up, args_dn = list(point), list(point)
            args_up[i] = up.reshape(np.shape(point[i]))
            args_dn[i] = dn.reshape(np.shape(point[i]))
            fd[j] = (end_position(*args_up) - end_position(*args_dn)) / (2 * h)
            g = np.asarray(grads[i]).ravel()[j]
            np.testing.assert_allclose(g, fd[j], rtol=1e-6, atol=1e-9, err_msg=name)


# ------------------------------------------------------------------ dtypes, validation


def test_float32_in_float32_out():
    p = dmp_params(dtype=jnp.float32, weights=np.ones((3, 20), np.float32))
    tr = dmp_rollout(p, np.zeros(3, np.float32), np.ones(3, np.float32), 0.01, 50)
    assert tr.x.dtype == tr.v.dtype == tr.s.dtype == jnp.float32
    # float64 parameters are cast down to the state's float32, never the reverse.
    p64 = dmp_params(weights=np.ones((3, 20)))
    tr2 = dmp_rollout(p64, np.zeros(3, np.float32), np.ones(3, np.float32), 0.01, 50)
    assert tr2.x.dtype == jnp.float32
    np.testing.assert_allclose(tr2.x, tr.x, rtol=1e-6)
    assert forcing(p64, np.float32(0.5)).dtype == jnp.float32
    assert imitate(min_jerk_demo(51).astype(np.float32), 0.02).weights.dtype == jnp.float32


def test_usable_inside_jit_vmap_grad():
    p = dmp_params()
    f = jax.jit(lambda g: dmp_rollout(p, jnp.zeros(3), g, 0.01, 30).x[-1])
    np.testing.assert_allclose(f(jnp.ones(3)), dmp_rollout(p, np.zeros(3), np.ones(3), 0.01,
                                                           30).x[-1], rtol=1e-14)
    jac = jax.jacobian(lambda g: dmp_rollout(p, jnp.zeros(3), g, 0.01, 30).x[-1])(jnp.ones(3))
    assert jac.shape == (3, 3) and np.all(np.isfinite(jac))
    st = D.dmp_step(p, DMPState(jnp.zeros(3), jnp.zeros(3), jnp.ones(())), jnp.ones(3),
                    jnp.zeros(3), 0.01)
    one_step = dmp_rollout(p, np.zeros(3), np.ones(3), 0.01, 1)
    np.testing.assert_allclose(st.x, one_step.x[0], rtol=1e-14)
    np.testing.assert_allclose(st.v, one_step.v[0], rtol=1e-14)


@pytest.mark.parametrize("call", [
    lambda: dmp_params(form="ijspeert"),
    lambda: dmp_params(n_basis=1),
    lambda: dmp_params(tau=0.0),
    lambda: dmp_params(K=-1.0),
    lambda: dmp_params(overlap=1.5),
    lambda: dmp_params(weights=np.zeros((2, 20))),
    lambda: dmp_rollout(dmp_params(), np.zeros(2), np.ones(2), 0.01, 10),
    lambda: dmp_rollout(dmp_params(), np.zeros(3), np.ones((5, 3)), 0.01, 10),
    lambda: dmp_rollout(dmp_params(), np.zeros(3), np.ones(3), -0.01, 10),
    lambda: dmp_rollout(dmp_params(), np.zeros(3), np.ones(3), 0.01, 0),
    lambda: dmp_rollout(dmp_params(), np.full(3, np.nan), np.ones(3), 0.01, 10),
    lambda: dmp_acceleration(dmp_params(), DMPState(np.zeros(3), np.zeros(3), 1.0),
                             np.ones(3), None),
    lambda: imitate(min_jerk_demo(), DT, form="simplified"),
    lambda: imitate(min_jerk_demo()[:2], DT),
    lambda: imitate(min_jerk_demo(), DT, method="gp"),
])
def test_validation(call):
    with pytest.raises(ValueError):
        call()


def test_type_errors():
    with pytest.raises(TypeError):
        dmp_rollout("dmp", np.zeros(3), np.ones(3), 0.01, 10)
    with pytest.raises(TypeError):
        dmp_acceleration(dmp_params(), (np.zeros(3), np.zeros(3), 1.0), np.ones(3), np.zeros(3))


def test_resuming_a_rollout_equals_one_long_rollout():
    rng = np.random.default_rng(10)
    p = dmp_params(weights=0.3 * rng.normal(size=(3, 20)))
    x0, goal = [0.0, 0.1, 0.2], [0.5, -0.1, 0.3]  # plain lists are accepted
    whole = dmp_rollout(p, x0, goal, 0.01, 120)
    first = dmp_rollout(p, x0, goal, 0.01, 60)
    rest = dmp_rollout(p, first.x[-1], goal, 0.01, 60, v0=first.v[-1], s0=first.s[-1],
                       x_start=x0)
    np.testing.assert_allclose(rest.x, whole.x[60:], rtol=0, atol=1e-14)
    np.testing.assert_allclose(rest.s, whole.s[60:], rtol=1e-14)
