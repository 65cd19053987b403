"""Tests of jaxdmp.orientation against independent references: pytransform3d's quaternion
functions, movement_primitives' CartesianDMP (its orientation part: open loop, coupling,
imitation targets and learned forcing), closed-form corners and check_grads."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import pytransform3d.batch_rotations as pbr
import pytransform3d.rotations as pr
from jax.test_util import check_grads

from jaxdmp.dmp import K_DEFAULT, dmp_params, forcing, phase
from jaxdmp.orientation import (
    OrientationState,
    _orientation_targets,
    imitate_orientation,
    orientation_acceleration,
    orientation_rollout,
    orientation_step,
    quaternion_conjugate,
    quaternion_error,
    quaternion_exp,
    quaternion_from_matrix,
    quaternion_log,
    quaternion_multiply,
    quaternion_to_matrix,
)

DT = 0.005
Q0 = pr.quaternion_from_compact_axis_angle([0.3, -0.2, 0.5])
GOAL = pr.quaternion_from_compact_axis_angle([-0.4, 1.0, 0.2])


# ----------------------------------------------------------------------------- references


def np_angle(q1, q2):
    """Angle (radians) of the rotation between unit quaternions (..., 4), from pytransform3d's
    product: 2 atan2(|imag|, |real|) of q1 q2^* (sign-blind: q and -q are the same)."""
    q1, q2 = np.broadcast_arrays(np.asarray(q1, float), np.asarray(q2, float))
    d = pbr.batch_concatenate_quaternions(q1, pbr.batch_q_conj(q2))
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def pr_log(q):
    return np.array([pr.compact_axis_angle_from_quaternion(x) for x in np.reshape(q, (-1, 4))])


def random_quaternions(rng, n):
    """Random rotations with angles spread over [0, pi], incl. near 0 and near pi."""
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = np.concatenate([[1e-12, 1e-8, 1e-5, 9.99e-4, 1.001e-3, 1e-2],
                             np.pi - np.array([1e-9, 1e-6, 1e-3]),
                             rng.uniform(0, np.pi, n - 9)])
    return np.array([pr.quaternion_from_compact_axis_angle(a * u) for a, u in zip(angles, axes)])


def min_jerk_demo(n_t=201):
    """A curved orientation demonstration over 1 s, rest to rest: q(t) = exp(r(t)) q_s with
    r(t) sweeping one axis at minimum-jerk speed m(t) and bulging along another (1.36 rad
    from start to goal)."""
    t = np.linspace(0.0, 1.0, n_t)
    m = 10 * t**3 - 15 * t**4 + 6 * t**5
    r = (m[:, None] * np.array([0.2, 1.2, -0.6])
         + 0.4 * np.sin(np.pi * m)[:, None] * np.array([1.0, 0.0, 0.3]))
    return np.array([pr.concatenate_quaternions(pr.quaternion_from_compact_axis_angle(a), Q0)
                     for a in r])


def mp_cartesian(n_basis, smooth, **kw):
    from movement_primitives.dmp import CartesianDMP

    ref = CartesianDMP(execution_time=1.0, dt=DT, n_weights_per_dim=n_basis, int_dt=DT,
                       smooth_scaling=smooth, **kw)
    ref.configure(start_y=np.r_[0.0, 0.0, 0.0, Q0], goal_y=np.r_[0.0, 0.0, 0.0, GOAL])
    return ref


def mp_open_loop(ref, **kw):
    """movement_primitives' open loop, orientation part, with its Python quaternion step
    (the Cython one agrees with it to ~1e-13)."""
    t, y = ref.open_loop(step_function="euler", quaternion_step_function="python", **kw)
    return t, y[:, 3:]


# ---------------------------------------------------------------------- quaternion maths


def test_multiply_conjugate_matrix_match_pytransform3d():
    rng = np.random.default_rng(0)
    p, q = rng.normal(size=(50, 4)), rng.normal(size=(50, 4))  # not unit: the raw product
    ref = np.array([pr.concatenate_quaternions(a, b) for a, b in zip(p, q)])
    np.testing.assert_allclose(quaternion_multiply(p, q), ref, rtol=0, atol=1e-14)
    # Broadcasting: one p against a batch.
    np.testing.assert_allclose(quaternion_multiply(p[0], q),
                               [pr.concatenate_quaternions(p[0], b) for b in q], atol=1e-14)
    np.testing.assert_allclose(quaternion_conjugate(q), [pr.q_conj(b) for b in q], atol=0)
    np.testing.assert_allclose(quaternion_to_matrix(3.0 * q),
                               [pr.matrix_from_quaternion(b) for b in q], atol=1e-14)


def test_log_matches_pytransform3d_and_is_sign_blind():
    rng = np.random.default_rng(1)
    q = random_quaternions(rng, 60)
    ref = pr_log(q)
    for sign in (1.0, -1.0, 2.5, -0.01):  # q and -q, and non-unit inputs
        np.testing.assert_allclose(quaternion_log(sign * q), ref, rtol=1e-12, atol=1e-15)
    # Exactly pi (w = 0): +-pi n are the same rotation; the sign follows q's.
    half = np.array([0.0, 0.6, 0.0, 0.8])
    np.testing.assert_allclose(quaternion_log(half), np.pi * half[1:], atol=1e-15)
    np.testing.assert_allclose(quaternion_log(-half), -np.pi * half[1:], atol=1e-15)
    np.testing.assert_allclose(quaternion_log([1.0, 0, 0, 0]), 0.0, atol=0)
    np.testing.assert_allclose(quaternion_log(np.zeros(4)), 0.0, atol=0)  # read as identity


def test_exp_matches_pytransform3d_and_inverts_log():
    rng = np.random.default_rng(2)
    u = rng.normal(size=(40, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    angles = np.concatenate([[0.0, 1e-12, 1e-6, 9.99e-4, 1.001e-3, np.pi - 1e-6],
                             rng.uniform(0, np.pi, 34)])
    r = angles[:, None] * u
    ref = np.array([pr.quaternion_from_compact_axis_angle(a) for a in r])
    got = np.asarray(quaternion_exp(r))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(got, axis=-1), 1.0, atol=1e-15)
    np.testing.assert_allclose(quaternion_log(got), r, rtol=1e-12, atol=1e-15)
    # Past pi the exponential stays continuous; pytransform3d wraps the angle first, so the
    # two agree as rotations (up to sign).
    big = 4.0 * u
    ref = np.array([pr.quaternion_from_compact_axis_angle(a) for a in big])
    np.testing.assert_allclose(quaternion_exp(big), -ref, atol=1e-15)


def test_from_matrix_matches_pytransform3d_and_inverts_to_matrix():
    rng = np.random.default_rng(9)
    q = random_quaternions(rng, 40)  # incl. angles near 0 and within 1e-9 of pi
    R = np.array([pr.matrix_from_quaternion(x) for x in q])
    got = np.asarray(quaternion_from_matrix(R))
    ref = np.array([pr.quaternion_from_matrix(m) for m in R])
    assert np.all(got[:, 0] >= 0)
    np.testing.assert_allclose(got * np.sign(got[:, :1] * ref[:, :1] + 1e-300), ref, atol=1e-7)
    assert np.all(np_angle(got, q) < 1e-7)  # sign-blind (w = 0 at pi); 1e-7: near-pi rounding
    np.testing.assert_allclose(quaternion_to_matrix(got), R, atol=1e-14)
    # Exactly pi about each axis and the identity: the closed forms.
    for k, m in enumerate([np.diag([1.0, 1, 1]), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]),
                           np.diag([-1.0, -1, 1])]):
        np.testing.assert_allclose(quaternion_from_matrix(m), np.eye(4)[k], atol=0)
    check_grads(quaternion_from_matrix, (R[10:12],), order=1, modes=("rev",), atol=1e-6)


def test_error_matches_pytransform3d_and_takes_q_to_goal():
    rng = np.random.default_rng(3)
    g, q = random_quaternions(rng, 30), rng.permutation(random_quaternions(rng, 30))
    ref = pr_log([pr.concatenate_quaternions(a, pr.q_conj(b)) for a, b in zip(g, q)])
    e = np.asarray(quaternion_error(g, q))
    np.testing.assert_allclose(e, ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(quaternion_error(-2.0 * g, 0.5 * q), ref, rtol=1e-12, atol=1e-14)
    moved = pbr.batch_concatenate_quaternions(
        np.array([pr.quaternion_from_compact_axis_angle(a) for a in e]), q)
    assert np.all(np_angle(moved, g) < 1e-7)  # exp(e) q = +-g (1e-7: near-pi rounding)
    np.testing.assert_allclose(quaternion_error(g, -g), 0.0, atol=1e-15)  # antipodal


# ----------------------------------------------------------------------------- gradients


@pytest.mark.default_codegen
def test_values_and_gradients_finite_at_the_corners():
    quats = [np.array(v, float) for v in (
        [1, 0, 0, 0], [-1, 0, 0, 0], [0, 1, 0, 0], [0, 0.6, 0, -0.8], [0, 0, 0, 0],
        [1e-200, 0, 0, 0], [1e200, -1e200, 0, 0], [1, 1e-9, 0, 0], [1e-9, 1, 0, 0])]
    vecs = [np.array(v, float) for v in (
        [0, 0, 0], [1e-300, 0, 0], [np.pi, 0, 0], [0, 2 * np.pi, 0], [1e200, 1e200, 0],
        [1e-4, 0, 0])]
    identity = jnp.array([1.0, 0, 0, 0])

    # Every function at once: one compile for values, one for Jacobians. (Not
    # quaternion_multiply: a plain bilinear product, it overflows with its inputs' product.)
    def all_ops(q, r):
        return jnp.concatenate([
            quaternion_log(q), quaternion_to_matrix(q).ravel(), quaternion_error(q, q),
            quaternion_error(q, -q), quaternion_error(q, identity), quaternion_error(identity, q),
            quaternion_exp(r),
            quaternion_log(quaternion_exp(r))])

    quats = np.stack(quats)
    vecs = np.stack([vecs[i % len(vecs)] for i in range(len(quats))])
    values = jax.jit(jax.vmap(all_ops))(quats, vecs)
    mats = np.stack([np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, -1, 1]), np.zeros((3, 3)),
                     np.full((3, 3), 1e200), pr.matrix_from_quaternion([1e-9, 0.6, 0, 0.8])])
    for out in (quaternion_from_matrix(mats), jax.vmap(jax.jacobian(quaternion_from_matrix))(mats)):
        assert np.all(np.isfinite(out))
    jac_q, jac_r = jax.jit(jax.vmap(jax.jacrev(all_ops, argnums=(0, 1))))(quats, vecs)
    for name, out in (("values", values), ("d/dq", jac_q), ("d/dr", jac_r)):
        bad = ~np.isfinite(np.asarray(out)).reshape(len(quats), -1).all(-1)
        assert not bad.any(), (name, quats[bad], vecs[bad])
    # At the identity the derivatives are the closed forms: d log / d(x, y, z) = 2 I,
    # d exp / d r = (0; I / 2).
    np.testing.assert_allclose(jax.jacobian(quaternion_log)(jnp.array([1.0, 0, 0, 0]))[:, 1:],
                               2 * np.eye(3), atol=1e-15)
    np.testing.assert_allclose(jax.jacobian(quaternion_exp)(jnp.zeros(3)),
                               np.vstack([np.zeros(3), 0.5 * np.eye(3)]), atol=1e-15)
    # A rollout that starts at its goal (every error exactly zero), or at -goal: finite
    # gradients with respect to start and goal.
    p = dmp_params(dim=3, n_basis=5, weights=0.1 * np.ones((3, 5)))
    for start in (GOAL, -GOAL):
        end = lambda q0, g: jnp.sum(orientation_rollout(p, q0, g, 0.01, 5).q[-1])  # noqa: E731
        grads = jax.grad(end, argnums=(0, 1))(jnp.asarray(start), jnp.asarray(GOAL))
        assert all(np.all(np.isfinite(g)) for g in grads)


def test_check_grads_at_generic_points():
    rng = np.random.default_rng(4)
    q, p = rng.normal(size=(2, 4)), rng.normal(size=(2, 4))
    r = rng.normal(size=(2, 3))

    def all_ops(p, q, r):  # one check for the five functions: one compile per mode
        return jnp.concatenate([quaternion_log(q), quaternion_exp(r), quaternion_multiply(p, q),
                                quaternion_error(p, q), quaternion_to_matrix(q)[..., 0]], -1)

    check_grads(all_ops, (p, q, r), order=1, modes=("rev",), atol=1e-6, rtol=1e-6)
    # Small rotations, where log and exp switch to their series.
    check_grads(quaternion_log, (np.array([1.0, 3e-4, -2e-4, 1e-4]),), order=1,
                modes=("rev",), atol=1e-6)
    check_grads(quaternion_exp, (np.array([3e-4, -2e-4, 1e-4]),), order=1, modes=("rev",),
                atol=1e-6)
    dmp = dmp_params(dim=3, n_basis=5, weights=0.2 * rng.normal(size=(3, 5)))
    end = lambda g, w0: orientation_rollout(dmp, Q0, g, 0.01, 10, omega0=w0).q[-1]  # noqa: E731
    check_grads(end, (jnp.asarray(GOAL), jnp.asarray(rng.normal(size=3))), order=1,
                modes=("rev",), atol=1e-6, rtol=1e-6)


# ---------------------------------------------------------------- movement_primitives


@pytest.mark.parametrize("form, smooth, with_weights", [
    ("simplified", False, False), ("hoffmann", True, False), ("hoffmann", True, True)])
def test_matches_movement_primitives_open_loop(form, smooth, with_weights):
    """movement_primitives' CartesianDMP, orientation part: tau^2 omega' = alpha_y (beta_y
    log(g q^*) - tau omega [- beta_y log(g q0^*) z]) + f_mp(z), q <- exp(dt omega) q (left
    multiplication, world frame). With K = alpha_y beta_y, D = alpha_y and our scaled
    w = tau omega it is our system with f_mp = K f (same bases at overlap 0.8);
    smooth_scaling=True is the hoffmann form. With int_dt = dt its Euler step is ours but
    evaluates the phase at the end of each step: s0 = phase(dt) reproduces it. No convention
    differs: the trajectories agree to rounding (measured <= 1.5e-15; the bound leaves room
    for other BLAS/CPU orders)."""
    rng = np.random.default_rng(5)
    ref = mp_cartesian(10, smooth)
    w = 0.3 * rng.normal(size=(3, 10)) if with_weights else None
    p = dmp_params(dim=3, n_basis=10, form=form, overlap=0.8,
                   alpha=ref.forcing_term_rot.alpha_z, weights=w)
    ref.forcing_term_rot.weights_[:] = np.asarray(p.K * p.weights)
    t, y = mp_open_loop(ref)
    got = orientation_rollout(p, Q0, GOAL, DT, len(t) - 1, s0=phase(DT, p.alpha, p.tau))
    np.testing.assert_allclose(got.q, y[1:], rtol=0, atol=1e-12)
    # The scaled angular velocity, from the reference's own quaternions: the last step's
    # rotation is exp(dt w / tau).
    last = pr.compact_axis_angle_from_quaternion(
        pr.concatenate_quaternions(y[-1], pr.q_conj(y[-2])))
    np.testing.assert_allclose(np.asarray(got.omega[-1]) * DT / float(p.tau), last, atol=1e-12)


def test_matches_movement_primitives_with_a_coupling_term():
    """A constant coupling acceleration c: movement_primitives adds it as cdd to tau^2
    omega'; ours enters the bracket of tau w', the same c (tau w' = tau^2 omega')."""
    c = np.array([3.0, -2.0, 1.5])

    class Constant:
        def coupling(self, y, yd):
            return np.zeros(3), c.copy()

    ref = mp_cartesian(10, True)
    t, y = mp_open_loop(ref, coupling_term=Constant())
    p = dmp_params(dim=3, n_basis=10, overlap=0.8, alpha=ref.forcing_term_rot.alpha_z)
    got = orientation_rollout(p, Q0, GOAL, DT, len(t) - 1, s0=phase(DT, p.alpha, p.tau),
                              coupling_fn=lambda q, w: jnp.asarray(c))
    free = orientation_rollout(p, Q0, GOAL, DT, len(t) - 1, s0=phase(DT, p.alpha, p.tau))
    assert np_angle(free.q, y[1:]).max() > 1e-2  # the coupling matters
    np.testing.assert_allclose(got.q, y[1:], rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------- imitation


@pytest.fixture(scope="module")
def learned():
    demo = min_jerk_demo()
    p = imitate_orientation(demo, DT, n_basis=10, overlap=0.8, method="least_squares",
                            regularization=0.0)
    return demo, p


def test_imitation_targets_and_forcing_match_movement_primitives(learned):
    """movement_primitives' targets (`determine_forces_quaternion`, smooth_scaling, final
    velocity allowed) are K times ours on every sample but the last, where it sets the
    acceleration to 0 (ours keeps the one-sided difference): measured 4e-12 on targets of
    77. Its ridge regression at coefficient 0 on its own targets is our least squares (its
    weights to 1e-10 relative, through `jaxdmp.dmp.fit_weights`); the learned forcing terms
    differ only through that last target: K f_ours vs f_mp along the demo, measured 1.1e-2
    (1.4e-4 relative)."""
    from movement_primitives.dmp._cartesian_dmp import determine_forces_quaternion

    from jaxdmp.dmp import fit_weights

    demo, p = learned
    t = np.arange(len(demo)) * DT
    K, D, alpha = K_DEFAULT, 2 * np.sqrt(K_DEFAULT), np.log(100.0)
    F = determine_forces_quaternion(t, demo, np.full(3, D), np.full(3, K / D), alpha,
                                    True, True)[0]
    f, s = jax.jit(_orientation_targets)(jnp.asarray(demo), DT, K, D, jnp.asarray(alpha))
    np.testing.assert_allclose(K * np.asarray(f)[:-1], F[:-1], rtol=0, atol=1e-10)
    ref = mp_cartesian(10, True)
    ref.imitate(t, np.hstack([np.zeros((len(demo), 3)), demo]), allow_final_velocity=True)
    w_mp = ref.forcing_term_rot.weights_
    fit = jax.jit(fit_weights, static_argnames=("n_basis", "method"))
    w_on_mp_targets, _, _ = fit(jnp.asarray(F / K), s, jnp.asarray(alpha), jnp.asarray(0.8),
                                jnp.asarray(0.0), n_basis=10, method="least_squares")
    np.testing.assert_allclose(K * np.asarray(w_on_mp_targets), w_mp, rtol=1e-8,
                               atol=1e-8 * np.abs(w_mp).max())
    f_mp = ref.forcing_term_rot.forcing_term(np.asarray(s)).T
    f_ours = K * np.asarray(forcing(p, s))
    assert np.abs(f_ours - f_mp).max() < 2e-3 * np.abs(f_mp).max()


def test_imitation_reproduces_demo(learned):
    """Bounds (1.36 rad demo, 201 samples at 5 ms, reproduced at the same dt): least squares,
    10 bases: <= 5 mrad (measured 3.8), all of it the O(dt) Euler error (halving dt halves
    it); LWR, 50 bases at overlap 0.1: <= 6 mrad (measured 5.0). movement_primitives'
    own rollout of its imitation is 16 mrad off: its end-of-step phase lags the forcing term
    by one step; ours started at s0 = phase(dt) shows the same lag (its 16 mrad within
    1 mrad)."""
    demo, p = learned
    steps = len(demo) - 1
    err = np_angle(orientation_rollout(p, demo[0], demo[-1], DT, steps).q, demo[1:]).max()
    assert err < 5e-3
    half = orientation_rollout(p, demo[0], demo[-1], DT / 2, 2 * steps).q[1::2]
    assert 1.6 < err / np_angle(half, demo[1:]).max() < 2.4
    lwr = imitate_orientation(demo, DT, n_basis=50, overlap=0.1)
    assert np_angle(orientation_rollout(lwr, demo[0], demo[-1], DT, steps).q,
                    demo[1:]).max() < 6e-3
    ref = mp_cartesian(10, True)
    t = np.arange(len(demo)) * DT
    ref.imitate(t, np.hstack([np.zeros((len(demo), 3)), demo]), allow_final_velocity=True)
    _, y = mp_open_loop(ref)
    err_mp = np_angle(y[1:len(demo)], demo[1:]).max()
    lagged = orientation_rollout(p, demo[0], demo[-1], DT, steps, s0=phase(DT, p.alpha, p.tau))
    err_lagged = np_angle(lagged.q, demo[1:]).max()
    assert err_mp > 3 * err and abs(err_lagged - err_mp) < 1e-3


def test_imitation_ignores_quaternion_signs_and_batches():
    demo = min_jerk_demo(101)
    flipped = demo * np.where(np.arange(101) % 3 == 0, -1.0, 1.0)[:, None] * 2.0
    both = np.stack([demo, flipped, demo[::-1]])
    pb = imitate_orientation(both, 0.01, n_basis=8)
    assert pb.weights.shape == (3, 3, 8)
    one = imitate_orientation(demo, 0.01, n_basis=8)
    np.testing.assert_allclose(pb.weights[0], one.weights, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(pb.weights[1], one.weights, rtol=1e-9, atol=1e-9)
    rev = imitate_orientation(demo[::-1], 0.01, n_basis=8)
    np.testing.assert_allclose(pb.weights[2], rev.weights, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------ dynamics


@pytest.mark.parametrize("form", ["hoffmann", "simplified"])
def test_converges_to_goal_and_stays_unit(form):
    """From six starts (three within 1e-3 rad of pi from the goal) in 3 tau: measured final
    angles 8.5e-6 rad (hoffmann, its forcing term still 1 % on at t = tau) and 6e-12
    (simplified); |q| - 1 <= 2.2e-16 throughout."""
    rng = np.random.default_rng(6)
    starts = random_quaternions(rng, 12)[6:]  # incl. three at nearly pi from the identity
    goal = np.array([1.0, 0.0, 0.0, 0.0])
    weights = 0.2 * rng.normal(size=(3, 20)) if form == "hoffmann" else None
    p = dmp_params(dim=3, form=form, weights=weights)
    tr = orientation_rollout(p, starts, goal, 0.01, 300)  # 3 s = 3 tau
    assert tr.q.shape == (300, 6, 4) and tr.omega.shape == (300, 6, 3)
    assert np.all(np_angle(tr.q[-1], goal) < (1e-4 if form == "hoffmann" else 1e-9))
    np.testing.assert_allclose(np.linalg.norm(tr.q, axis=-1), 1.0, atol=1e-14)


def test_batch_of_goals_equals_one_by_one_and_inputs_are_normalised():
    rng = np.random.default_rng(7)
    goals = random_quaternions(rng, 14)[9:]  # 5 goals
    p = dmp_params(dim=3, n_basis=10, weights=0.3 * rng.normal(size=(3, 10)))
    starts = np.tile(Q0, (5, 1))  # a goal with one more axis than q0 would be a trajectory
    batch = orientation_rollout(p, starts, goals, 0.01, 50)
    assert batch.q.shape == (50, 5, 4) and batch.s.shape == (50, 5)
    for b in range(5):
        one = orientation_rollout(p, Q0, goals[b], 0.01, 50)
        np.testing.assert_allclose(batch.q[:, b], one.q, rtol=0, atol=1e-14)
        np.testing.assert_allclose(batch.omega[:, b], one.omega, rtol=0, atol=1e-13)
    # Scaled inputs and a goal of either sign give the same motion.
    scaled = orientation_rollout(p, 3.0 * starts, -0.2 * goals, 0.01, 50)
    np.testing.assert_allclose(scaled.q, batch.q, rtol=0, atol=1e-14)


def test_step_acceleration_resume_and_moving_goal_agree_with_rollout():
    rng = np.random.default_rng(8)
    p = dmp_params(dim=3, n_basis=10, tau=1.3, weights=0.3 * rng.normal(size=(3, 10)))
    w0 = rng.normal(size=3)
    whole = orientation_rollout(p, Q0, GOAL, 0.01, 40, omega0=w0)
    st = orientation_step(p, OrientationState(Q0, w0, np.asarray(1.0)), GOAL, Q0, 0.01)
    np.testing.assert_allclose(st.q, whole.q[0], atol=1e-15)
    np.testing.assert_allclose(st.omega, whole.omega[0], atol=1e-13)
    # orientation_acceleration's closed form, the bracket from pytransform3d's error.
    e = pr.compact_axis_angle_from_quaternion(pr.concatenate_quaternions(GOAL, pr.q_conj(Q0)))
    f = np.asarray(forcing(p, 1.0))
    expect = (K_DEFAULT * e - 25.0 * w0 + K_DEFAULT * (f - e)) / 1.3
    ang, wdot, sdot = orientation_acceleration(p, OrientationState(Q0, w0, 1.0), GOAL, Q0)
    np.testing.assert_allclose(wdot, expect, rtol=1e-12)
    np.testing.assert_allclose(ang, w0 / 1.3, rtol=1e-15)
    rest = orientation_rollout(p, whole.q[19], GOAL, 0.01, 20, omega0=whole.omega[19],
                               s0=whole.s[19], q_start=Q0)
    np.testing.assert_allclose(rest.q, whole.q[20:], atol=1e-14)
    goals = np.broadcast_to(GOAL, (40, 4))
    moving = orientation_rollout(p, Q0, goals, 0.01, 40, omega0=w0)
    np.testing.assert_allclose(moving.q, whole.q, atol=0)


# ------------------------------------------------------------------ dtypes, validation


def test_float32_in_float32_out():
    p = dmp_params(dim=3, dtype=jnp.float32)
    tr = orientation_rollout(p, Q0.astype(np.float32), GOAL.astype(np.float32), 0.01, 300)
    assert tr.q.dtype == tr.omega.dtype == tr.s.dtype == jnp.float32
    assert np.abs(np.linalg.norm(np.asarray(tr.q), axis=-1) - 1.0).max() < 1e-6
    # Against the float64 rollout: measured 9.6e-7 rad apart, |q| - 1 <= 1.1e-7.
    tr64 = orientation_rollout(dmp_params(dim=3), Q0, GOAL, 0.01, 300)
    assert np_angle(np.asarray(tr.q, np.float64), tr64.q).max() < 1e-5
    assert quaternion_log(Q0.astype(np.float32)).dtype == jnp.float32
    demo = min_jerk_demo(51).astype(np.float32)
    assert imitate_orientation(demo, 0.02).weights.dtype == jnp.float32


@pytest.mark.parametrize("call", [
    lambda: orientation_rollout(dmp_params(dim=3), Q0[:3], GOAL, 0.01, 10),
    lambda: orientation_rollout(dmp_params(dim=3), Q0, np.full(4, np.nan), 0.01, 10),
    lambda: orientation_rollout(dmp_params(dim=3), np.zeros(4), GOAL, 0.01, 10),
    lambda: orientation_rollout(dmp_params(dim=2), Q0, GOAL, 0.01, 10),
    lambda: orientation_rollout(dmp_params(dim=3), Q0, GOAL, -0.01, 10),
    lambda: orientation_rollout(dmp_params(dim=3), Q0, np.tile(GOAL, (5, 1)), 0.01, 10),
    lambda: orientation_rollout(dmp_params(dim=3), np.tile(Q0, (3, 1)), np.tile(GOAL, (4, 1)),
                                0.01, 10),
    lambda: orientation_rollout(dmp_params(dim=3), Q0, GOAL, 0.01, 10, omega0=np.zeros(4)),
    lambda: orientation_step(dmp_params(dim=3), OrientationState(Q0, np.zeros(3), 1.0), GOAL,
                             None, 0.01),
    lambda: orientation_acceleration(dmp_params(dim=4), OrientationState(Q0, np.zeros(3), 1.0),
                                     GOAL, Q0),
    lambda: imitate_orientation(min_jerk_demo()[:, :3], DT),
    lambda: imitate_orientation(min_jerk_demo()[:2], DT),
    lambda: imitate_orientation(np.vstack([min_jerk_demo(10), np.zeros((1, 4))]), DT),
    lambda: imitate_orientation(min_jerk_demo(10), DT, method="gp"),
    lambda: imitate_orientation(min_jerk_demo(10), DT, K=0.0),
    lambda: quaternion_log(np.ones(3)),
    lambda: quaternion_exp(np.ones(4)),
])
def test_validation(call):
    with pytest.raises(ValueError):
        call()


def test_type_errors():
    with pytest.raises(TypeError):
        orientation_rollout("dmp", Q0, GOAL, 0.01, 10)
    with pytest.raises(TypeError):
        orientation_step(dmp_params(dim=3), (Q0, np.zeros(3), 1.0), GOAL, Q0, 0.01)
    with pytest.raises(TypeError):
        quaternion_log(None)


def test_usable_inside_jit():
    p = dmp_params(dim=3, n_basis=10)
    f = jax.jit(lambda g: orientation_rollout(p, jnp.asarray(Q0), g, 0.01, 50).q[-1])
    np.testing.assert_allclose(f(jnp.asarray(GOAL)),
                               orientation_rollout(p, Q0, GOAL, 0.01, 50).q[-1], atol=1e-15)
