"""Tests of the Hoffmann steering term (jaxdmp.field) against independent references:
an explicit Rodrigues rotation in NumPy, movement_primitives' obstacle coupling terms,
hand-derived corner cases and finite differences."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxdmp import field
from jaxdmp.field import steering_acceleration

GAMMA, BETA = field.GAMMA_PYDMP, field.BETA_PYDMP


# ----------------------------------------------------------------------------- references


def rodrigues_reference(x, v, obs, gamma, beta, decay=0.0):
    """p(x, v) by the seed's recipe: phi by arccos, R by Rodrigues' formula (angle pi/2 about
    unit((o - x) x v)), summed over obstacles. x, v (N, 3); obs (N, O, 3); gamma, beta (N,)."""
    x, v, obs = np.asarray(x), np.asarray(v), np.asarray(obs)
    a = obs - x[:, None, :]
    vb = np.broadcast_to(v[:, None, :], a.shape)
    k = np.cross(a, vb)
    k = k / np.linalg.norm(k, axis=-1, keepdims=True)
    kx = np.zeros((*k.shape[:-1], 3, 3))
    kx[..., 0, 1], kx[..., 0, 2] = -k[..., 2], k[..., 1]
    kx[..., 1, 0], kx[..., 1, 2] = k[..., 2], -k[..., 0]
    kx[..., 2, 0], kx[..., 2, 1] = -k[..., 1], k[..., 0]
    # Rodrigues: R = I + sin(t) [k]x + (1 - cos(t)) [k]x^2 with t = pi/2.
    rot = np.eye(3) + kx + kx @ kx
    cos = np.sum(a * vb, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(vb, axis=-1))
    phi = np.arccos(cos)
    rv = np.einsum("...ij,...j->...i", rot, vb)
    w = phi * np.exp(-np.asarray(beta)[..., None] * phi)
    w = w * np.exp(-np.asarray(decay)[..., None] * np.linalg.norm(a, axis=-1))
    return np.asarray(gamma)[..., None] * np.sum(rv * w[..., None], axis=-2)


def random_configs(rng, n, n_obs, min_sin=1e-2):
    """Random points, velocities and obstacles, re-drawing obstacles too close to a singular
    corner (|sin phi| < min_sin, where arccos loses precision)."""
    x = rng.uniform(-1, 1, (n, 3))
    v = rng.normal(size=(n, 3)) * rng.uniform(0.05, 2.0, (n, 1))
    obs = x[:, None, :] + rng.normal(size=(n, n_obs, 3)) * rng.uniform(0.05, 1.0, (n, n_obs, 1))
    for _ in range(20):
        a = obs - x[:, None, :]
        s = np.linalg.norm(np.cross(a, v[:, None, :]), axis=-1) / (
            np.linalg.norm(a, axis=-1) * np.linalg.norm(v, axis=-1)[:, None])
        bad = s < min_sin
        if not bad.any():
            break
        obs[bad] = x[np.nonzero(bad)[0]] + rng.normal(size=(int(bad.sum()), 3))
    return x, v, obs


# ------------------------------------------------------------------------------- exactness


@pytest.mark.parametrize("n_obs,n", [(5, 4000), (1, 500), (40, 200)])
def test_matches_rodrigues_reference_on_random_configurations(n_obs, n):
    """Up to 32 obstacles the kernel copies the velocity over the obstacles by stacking,
    above it broadcasts: both against the reference."""
    rng = np.random.default_rng(n_obs)
    x, v, obs = random_configs(rng, n, n_obs)
    gamma = rng.uniform(-50, 2000, n)
    beta = rng.uniform(0, 10, n)
    got = np.asarray(steering_acceleration(x, v, obs, gamma, beta))
    ref = rodrigues_reference(x, v, obs, gamma, beta)
    scale = np.maximum(1.0, np.linalg.norm(ref, axis=-1, keepdims=True))
    assert got.shape == (n, 3)
    assert np.max(np.abs(got - ref) / scale) <= 1e-10


@pytest.mark.parametrize("n_obs", [1, 5, 40])
def test_sum_over_obstacles_by_adds_matches_rodrigues_reference(n_obs):
    """The arm step's form of the kernel (`by_adds`: the sum over obstacles as adds up to
    32 obstacles, the reduce above), with a mask, against the reference on the kept ones."""
    from jaxdmp import field

    rng = np.random.default_rng(10 + n_obs)
    x, v, obs = random_configs(rng, 300, n_obs)
    gamma, beta = rng.uniform(-50, 2000, 300), rng.uniform(0, 10, 300)
    mask = rng.uniform(size=(300, n_obs)) < 0.7
    split = lambda a: tuple(jnp.asarray(a[..., i]) for i in range(3))  # noqa: E731
    kernel = jax.jit(lambda *a: field._steering_components(*a, by_adds=True))
    got = np.stack(kernel(split(x), split(v), split(obs), gamma, beta, None, mask), -1)
    ref = np.zeros_like(got)
    for j in range(n_obs):  # masked obstacles contribute nothing
        keep = mask[:, j]
        ref[keep] += rodrigues_reference(x[keep], v[keep], obs[keep, j:j + 1], gamma[keep],
                                         beta[keep])
    scale = np.maximum(1.0, np.linalg.norm(ref, axis=-1, keepdims=True))
    assert np.max(np.abs(got - ref) / scale) <= 1e-10


def test_distance_decay_matches_reference_and_zero_decay_is_exact():
    rng = np.random.default_rng(1)
    x, v, obs = random_configs(rng, 1000, 4)
    k = rng.uniform(0, 5, 1000)
    k[:100] = 0.0
    got = np.asarray(steering_acceleration(x, v, obs, GAMMA, BETA, distance_decay=k))
    ref = rodrigues_reference(x, v, obs, np.full(1000, GAMMA), np.full(1000, BETA), k)
    assert np.max(np.abs(got - ref) / np.maximum(1, np.abs(ref))) <= 1e-10
    # distance_decay = 0 is the published term (to rounding: XLA fuses the two paths
    # differently), whether it is skipped (a concrete 0) or computed (zeros inside an array,
    # or a traced 0).
    plain = np.asarray(steering_acceleration(x, v, obs, GAMMA, BETA))
    np.testing.assert_allclose(got[:100], plain[:100], rtol=1e-12, atol=1e-12)
    traced = jax.jit(lambda k: steering_acceleration(x, v, obs, GAMMA, BETA,
                                                     distance_decay=k))(0.0)
    np.testing.assert_allclose(np.asarray(traced), plain, rtol=1e-12, atol=1e-12)


def test_matches_movement_primitives_3d():
    """movement_primitives' obstacle_avoidance_acceleration_3d (the coupling of its
    CouplingTermObstacleAvoidance3D) is the same published term with the same defaults
    (gamma = 1000, beta = 20/pi), one obstacle per call, with two differences: it adds
    EPSILON = 1e-10 to the arccos denominator (a relative perturbation ~1e-10 here), and it
    is evaluated with the true velocity dy/dt where jaxdmp uses the DMP's v = tau dy/dt; the
    term is linear in |v|, so the two agree for tau = 1 and differ by the factor tau
    otherwise (its DMP also divides the coupling by tau^2, ours by tau: see jaxdmp.dmp)."""
    from movement_primitives.dmp import CouplingTermObstacleAvoidance3D

    rng = np.random.default_rng(2)
    x, v, obs = random_configs(rng, 200, 3, min_sin=0.05)
    got = np.asarray(steering_acceleration(x, v, obs, GAMMA, BETA))
    ref = np.zeros_like(got)
    for n in range(len(x)):
        for o in obs[n]:
            ref[n] += CouplingTermObstacleAvoidance3D(o).coupling(x[n], v[n])[1]
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-7)


def test_matches_movement_primitives_2d_on_both_sides():
    """2D: movement_primitives embeds the plane in 3D and rotates about the true cross
    product, so it has no "+pi/2 always" sign error; both sides must agree with it."""
    from movement_primitives.dmp._coupling_terms import obstacle_avoidance_acceleration_2d

    rng = np.random.default_rng(3)
    y = rng.uniform(-1, 1, (500, 2))
    yd = rng.normal(size=(500, 2))
    o = np.array([0.3, -0.2])
    # Keep away from where its EPSILON and arccos matter: |a||v| >= 0.1, |sin phi| >= 0.05.
    a = o - y
    cross = np.abs(a[:, 0] * yd[:, 1] - a[:, 1] * yd[:, 0])
    prod = np.linalg.norm(a, axis=-1) * np.linalg.norm(yd, axis=-1)
    keep = (prod >= 0.1) & (cross >= 0.05 * prod)
    y, yd = y[keep], yd[keep]
    got = np.asarray(steering_acceleration(y, yd, np.broadcast_to(o, (len(y), 1, 2)), GAMMA,
                                           BETA))
    ref = obstacle_avoidance_acceleration_2d(y, yd, o)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-6)
    # Obstacles on the left (+y side of +x motion) steer to the right and vice versa.
    left = steering_acceleration(np.zeros(2), np.array([1.0, 0]), np.array([[1.0, 0.3]]),
                                 GAMMA, BETA)
    right = steering_acceleration(np.zeros(2), np.array([1.0, 0]), np.array([[1.0, -0.3]]),
                                  GAMMA, BETA)
    assert left[1] < 0 < right[1]
    np.testing.assert_allclose(left, right * np.array([1, -1]), rtol=1e-14)


def test_2d_equals_3d_embedding_and_4d_is_rotation_equivariant():
    rng = np.random.default_rng(4)
    x, v, obs = random_configs(rng, 300, 3)
    x[:, 2] = v[:, 2] = obs[:, :, 2] = 0.0
    p2 = np.asarray(steering_acceleration(x[:, :2], v[:, :2], obs[:, :, :2], GAMMA, BETA))
    p3 = np.asarray(steering_acceleration(x, v, obs, GAMMA, BETA))
    np.testing.assert_allclose(p2, p3[:, :2], rtol=1e-12, atol=1e-10)
    assert np.all(p3[:, 2] == 0)
    # 4D: a 3D configuration embedded by a random rotation Q gives Q times the 3D answer.
    x, v, obs = random_configs(rng, 300, 3)
    q, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    emb = lambda p: np.concatenate([p, np.zeros((*p.shape[:-1], 1))], -1) @ q.T  # noqa: E731
    p4 = np.asarray(steering_acceleration(emb(x), emb(v), emb(obs), GAMMA, BETA))
    ref = emb(rodrigues_reference(x, v, obs, np.full(300, GAMMA), np.full(300, BETA)))
    np.testing.assert_allclose(p4, ref, rtol=1e-9, atol=1e-9)


def test_batch_broadcasting_of_per_scene_gains():
    rng = np.random.default_rng(5)
    x, v, obs = random_configs(rng, 6, 4)
    gamma, beta = rng.uniform(1, 100, 6), rng.uniform(0, 5, 6)
    batched = np.asarray(steering_acceleration(x, v, obs, gamma, beta))
    for n in range(6):
        one = steering_acceleration(x[n], v[n], obs[n], gamma[n], beta[n])
        np.testing.assert_allclose(batched[n], one, rtol=1e-14, atol=1e-14)
    # One point against (2, 6) scenes of gains: output takes the broadcast batch shape.
    out = steering_acceleration(x[0], v[0], obs[0], gamma.reshape(1, 6) * np.ones((2, 1)), BETA)
    assert out.shape == (2, 6, 3)


# ---------------------------------------------------------------------------- corner cases


@jax.jit
def _value_and_grads(x, v, obs, gamma, beta, decay):
    """The term and the gradients of a fixed projection of it w.r.t. every argument."""
    w = jnp.asarray([0.3, -1.1, 0.7], x.dtype)[: x.shape[-1]]

    def fn(*a):
        return jnp.sum(steering_acceleration(*a[:5], distance_decay=a[5]) * w)

    val = steering_acceleration(x, v, obs, gamma, beta, distance_decay=decay)
    return val, jax.grad(fn, argnums=range(6))(x, v, obs, gamma, beta, decay)


def _all_grads(x, v, obs, gamma, beta, decay=0.0):
    dtype = np.asarray(x).dtype
    val, grads = _value_and_grads(x, v, obs, *(jnp.asarray(a, dtype) for a in (gamma, beta,
                                                                               decay)))
    return np.asarray(val), [np.asarray(g) for g in grads]


CORNERS = {
    "v_zero": (np.zeros(3), np.zeros(3), np.array([[0.5, 0.2, 0.0]])),
    "head_on": (np.zeros(3), np.array([1.0, 0, 0]), np.array([[0.4, 0, 0]])),
    "head_on_scaled": (np.ones(3), np.array([0.0, 0.0, -2.5]), np.array([[1.0, 1.0, -3.0]])),
    "behind": (np.zeros(3), np.array([1.0, 0, 0]), np.array([[-0.4, 0, 0]])),
    "at_x": (np.array([0.1, 0.2, 0.3]), np.array([1.0, 0, 0]), np.array([[0.1, 0.2, 0.3]])),
    "at_x_and_v_zero": (np.zeros(3), np.zeros(3), np.zeros((1, 3))),
}


@pytest.mark.default_codegen
@pytest.mark.parametrize("name", sorted(CORNERS))
def test_corners_are_zero_with_finite_gradients(name):
    x, v, obs = CORNERS[name]
    for decay in (0.0, 2.0):
        val, grads = _all_grads(x, v, obs, GAMMA, BETA, decay=decay)
        # Zero up to the rounding of unit(v) (a few ulp of gamma |v|).
        np.testing.assert_allclose(val, np.zeros(3), atol=1e-12 * GAMMA * np.linalg.norm(v))
        for g in grads:
            assert np.all(np.isfinite(g)), name
    # Also float32, where the thresholds differ.
    val, grads = _all_grads(*(a.astype(np.float32) for a in (x, v, obs)), np.float32(GAMMA),
                            np.float32(BETA), decay=np.float32(0.5))
    assert val.dtype == np.float32
    np.testing.assert_allclose(val, np.zeros(3), atol=1e-5 * GAMMA * np.linalg.norm(v))
    assert all(np.all(np.isfinite(g)) for g in grads)


def test_head_on_gradient_is_the_true_derivative():
    """Ahead on the axis the term is smooth: p ~ -gamma |v| a_perp / (a.u) near it, so
    dp/do = -gamma |v| / d (I - u u^T) at distance d along u, and dp/dx = -dp/do."""
    u = np.array([0.0, 0.6, 0.8])
    speed, d, gamma = 1.7, 0.4, 3.0
    x = np.array([0.1, -0.2, 0.3])
    jac_o = jax.jacobian(lambda o: steering_acceleration(x, speed * u, o[None], gamma, 1.3))(
        x + d * u)
    jac_x = jax.jacobian(lambda y: steering_acceleration(y, speed * u, (x + d * u)[None],
                                                         gamma, 1.3))(x)
    expect = -gamma * speed / d * (np.eye(3) - np.outer(u, u))
    np.testing.assert_allclose(jac_o, expect, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(jac_x, -expect, rtol=1e-12, atol=1e-12)
    # Nearby (not exactly on the axis) it is continuous with that derivative.
    eps = 1e-7
    off = x + d * u + eps * np.array([1.0, 0, 0])
    p = steering_acceleration(x, speed * u, off[None], gamma, 1.3)
    np.testing.assert_allclose(p, expect @ (eps * np.array([1.0, 0, 0])), rtol=1e-5, atol=1e-15)


def test_check_grads_away_from_kinks():
    rng = np.random.default_rng(6)
    x, v, obs = random_configs(rng, 8, 3, min_sin=0.1)
    gamma, beta, decay = rng.uniform(1, 5, 8), rng.uniform(0.5, 3, 8), rng.uniform(0, 2, 8)
    fn = jax.jit(lambda x, v, o, g, b, k: steering_acceleration(x, v, o, g, b,
                                                               distance_decay=k))
    args = (x, v, obs, gamma, beta, decay)
    check_grads(fn, args, order=1, modes=["fwd"], atol=1e-5, rtol=1e-5)
    check_grads(fn, args, order=2, modes=["rev"], atol=1e-5, rtol=1e-5)


def test_gradients_wrt_gamma_beta_decay_match_finite_differences():
    rng = np.random.default_rng(7)
    x, v, obs = random_configs(rng, 1, 4)
    x, v, obs = x[0], v[0], obs[0]
    w = rng.normal(size=3)

    def loss(g, b, k):
        return jnp.dot(steering_acceleration(x, v, obs, g, b, distance_decay=k), w)

    point = (35.0, 1.7, 0.8)
    grads = jax.grad(loss, argnums=(0, 1, 2))(*point)
    h = 1e-6
    for i in range(3):
        up, dn = list(point), list(point)
        up[i] += h
        dn[i] -= h
        fd = (loss(*up) - loss(*dn)) / (2 * h)
        np.testing.assert_allclose(grads[i], fd, rtol=1e-7, atol=1e-9)


# --------------------------------------------------------------------------------- masking


def test_masking_equals_dropping_obstacles_with_zero_gradients():
    rng = np.random.default_rng(8)
    x, v, obs = random_configs(rng, 10, 6)
    mask = rng.uniform(size=(10, 6)) < 0.5
    mask[0] = False
    # Masked entries may be anything finite, including degenerate corners.
    obs[1, ~mask[1]] = x[1]
    got = np.asarray(steering_acceleration(x, v, obs, GAMMA, BETA, mask=mask))
    for n in range(10):
        keep = obs[n][mask[n]]
        ref = rodrigues_reference(x[n:n + 1], v[n:n + 1], keep[None], [GAMMA], [BETA])[0]
        np.testing.assert_allclose(got[n], ref, rtol=1e-10, atol=1e-10)
    g = jax.grad(lambda o: jnp.sum(steering_acceleration(x, v, o, GAMMA, BETA, mask=mask)))(obs)
    assert np.all(np.isfinite(g))
    assert np.all(np.asarray(g)[~mask] == 0)
    # A mask broadcast over the batch: (O,) for every scene.
    one = steering_acceleration(x, v, obs, GAMMA, BETA, mask=mask[2])
    ref = rodrigues_reference(x[3:4], v[3:4], obs[3][mask[2]][None], [GAMMA], [BETA])[0]
    np.testing.assert_allclose(one[3], ref, rtol=1e-10, atol=1e-10)


# ------------------------------------------------------------------- dtypes, jit, validation


def test_float32_in_float32_out():
    rng = np.random.default_rng(9)
    x, v, obs = random_configs(rng, 100, 3)
    out32 = steering_acceleration(x.astype(np.float32), v.astype(np.float32),
                                  obs.astype(np.float32), GAMMA, BETA)
    assert out32.dtype == jnp.float32
    out64 = np.asarray(steering_acceleration(x, v, obs, GAMMA, BETA))
    np.testing.assert_allclose(out32, out64, rtol=2e-3, atol=2e-3 * np.abs(out64).max())
    g = jax.grad(lambda g: jnp.sum(steering_acceleration(
        x.astype(np.float32), v.astype(np.float32), obs.astype(np.float32), g, BETA)))(
        jnp.float32(2.0))
    assert g.dtype == jnp.float32


def test_float32_angle_polynomial_on_the_unit_circle():
    """float32 computes phi from sin(phi) and cos(phi) by asin polynomials (no atan2): phi and
    phi / sin(phi) against float64 over [0, pi] (octant joins, ahead, behind included), and
    their derivatives along the circle (d phi / d theta = 1)."""
    from jaxdmp.field import _angle_and_ratio

    theta = np.concatenate([np.linspace(0.0, np.pi - 1e-3, 20001),
                            np.pi / 4 + np.linspace(-1e-6, 1e-6, 101),
                            3 * np.pi / 4 + np.linspace(-1e-6, 1e-6, 101), [1e-7, 1e-4]])

    def f(th):
        s, c = jnp.sin(th), jnp.cos(th)
        yes = jnp.ones_like(th, bool)
        phi, ratio, keep = _angle_and_ratio(s, c, s > 1e-10, yes)
        return phi, ratio, keep

    th32 = jnp.asarray(theta, jnp.float32)
    phi, ratio, keep = jax.jit(f)(th32)
    assert phi.dtype == jnp.float32 and bool(np.all(keep))
    # The reference is exact for the float32 inputs the function sees (their rounding is
    # not its error): atan2 and phi / sin in float64 of the same sin and cos values.
    s32, c32 = (np.asarray(g(th32), np.float64) for g in (jnp.sin, jnp.cos))
    want_phi = np.arctan2(s32, c32)
    np.testing.assert_allclose(phi, want_phi, atol=2.5e-7)
    np.testing.assert_allclose(ratio, np.where(s32 > 0, want_phi / np.where(s32 > 0, s32, 1), 1),
                               rtol=5e-7)
    theta = np.asarray(th32, np.float64)
    dphi, dratio = (jax.jit(jax.vmap(jax.grad(lambda t, i=i: f(t)[i])))(
        jnp.asarray(theta, jnp.float32)) for i in (0, 1))
    np.testing.assert_allclose(dphi, 1.0, atol=2e-5)
    st = np.sin(np.where(theta > 0, theta, 1.0))
    want = np.where(theta > 0, (st - theta * np.cos(theta)) / st ** 2, 0.0)  # d(theta / sin)
    np.testing.assert_allclose(dratio, want, rtol=1e-4, atol=2e-5)
    # Exactly ahead: ratio 1, kept; exactly behind: not kept (undefined direction).
    z = jnp.zeros(2, jnp.float32)
    _, r0, k0 = _angle_and_ratio(z, jnp.asarray([1.0, -1.0], jnp.float32), z > 0, z == 0)
    assert float(r0[0]) == 1.0 and bool(k0[0]) and not bool(k0[1])


def test_usable_inside_jit_vmap_grad():
    rng = np.random.default_rng(10)
    x, v, obs = random_configs(rng, 5, 2)
    direct = np.asarray(steering_acceleration(x, v, obs, 2.0, 1.0))
    jitted = jax.jit(lambda *a: steering_acceleration(*a, 2.0, 1.0))(x, v, obs)
    mapped = jax.vmap(lambda *a: steering_acceleration(*a, 2.0, 1.0))(x, v, obs)
    np.testing.assert_allclose(jitted, direct, rtol=1e-14)
    np.testing.assert_allclose(mapped, direct, rtol=1e-14)
    g = jax.jit(jax.grad(lambda b: jnp.sum(steering_acceleration(x, v, obs, 2.0, b))))(1.0)
    assert np.isfinite(g)


def test_published_constants():
    assert field.GAMMA_PYDMP == 1000.0
    assert field.BETA_PYDMP == 20.0 / math.pi
    assert field.GAMMA_SEED == 35.0


@pytest.mark.parametrize("kwargs, err", [
    (dict(beta=-1.0), ValueError),
    (dict(distance_decay=-0.1), ValueError),
    (dict(gamma=np.nan), ValueError),
    (dict(x=np.array([0.0, np.inf, 0.0])), ValueError),
    (dict(v=np.zeros(2)), ValueError),
    (dict(obstacle_points=np.zeros(3)), ValueError),
    (dict(x=np.zeros(1), v=np.zeros(1), obstacle_points=np.zeros((2, 1))), ValueError),
    (dict(mask=np.ones(2)), TypeError),
    (dict(mask=np.ones(3, bool)), ValueError),
    (dict(gamma=np.ones(4), x=np.zeros((3, 3))), ValueError),
    (dict(x="a"), TypeError),
])
def test_validation(kwargs, err):
    args = dict(x=np.zeros(3), v=np.ones(3), obstacle_points=np.ones((2, 3)), gamma=1.0,
                beta=1.0, mask=None)
    args.update(kwargs)
    with pytest.raises(err):
        steering_acceleration(**args)


def test_negative_gamma_steers_towards():
    p_pos = steering_acceleration(np.zeros(3), np.array([1.0, 0, 0]), np.array([[1, 0.2, 0]]),
                                  10.0, 1.0)
    p_neg = steering_acceleration(np.zeros(3), np.array([1.0, 0, 0]), np.array([[1, 0.2, 0]]),
                                  -10.0, 1.0)
    assert p_pos[1] < 0 < p_neg[1]
