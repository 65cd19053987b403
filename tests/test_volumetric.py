"""Ginesi et al.'s volumetric potentials (`jaxdmp.volumetric`) against independent
references: a straightforward NumPy evaluation of the formulas (C, U_S, U_D), central
differences of that NumPy U, the paper's gradient derived by hand (NumPy), a transcription of
the public NumPy implementation's hand-derived force (github mginesi/dmp_vol_obst,
dmp/obstacle_superquadric.py) and a NumPy semi-implicit Euler loop of the DMP; plus the
NaN-free corners and the validation at the boundary.

float64 throughout (tests/conftest.py enables x64) unless a test is about float32."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxdmp import volumetric as V
from jaxdmp.dmp import dmp_params, dmp_rollout
from jaxdmp.superquadrics import Superquadric

BIG = 1e30  # a cap that never binds: the tests of phi = -grad U


# ----------------------------------------------------------------------- NumPy references


def rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def np_local(x, c, rot, a):
    """u = R^T (x - c) / a for points x (..., 3) and one obstacle."""
    return np.einsum("ji,...j->...i", rot, x - c) / a


def np_isopotential(x, c, rot, a, n):
    """C = sum_j |u_j|^(2n) - 1 (plain powers)."""
    return np.sum(np.abs(np_local(x, c, rot, a)) ** (2 * n), axis=-1) - 1.0


def np_grad_c(x, c, rot, a, n):
    u = np_local(x, c, rot, a)
    gl = 2 * n * np.sign(u) * np.abs(u) ** (2 * n - 1) / a
    return np.einsum("ij,...j->...i", rot, gl)


def np_potential(x, v, obstacles, gains):
    """U = sum_o A exp(-eta C) / C + lam (-cos)^beta |v| / C^eta [cos < 0], no floor (the
    callers keep C > c_min). obstacles: list of (c, rot, a, n); gains (A, eta, lam, beta),
    scalars or per point (N,)."""
    A, eta, lam, beta = (np.asarray(g, float) for g in gains)
    total = 0.0
    for c, rot, a, n in obstacles:
        C = np_isopotential(x, c, rot, a, n)
        g = np_grad_c(x, c, rot, a, n)
        speed = np.linalg.norm(v, axis=-1)
        cos = np.sum(g * v, -1) / (np.linalg.norm(g, axis=-1) * speed)
        neg = np.where(cos < 0, -cos, 0.0)
        total = total + A * np.exp(-eta * C) / C + lam * neg ** beta * speed / C ** eta
    return total


def np_coupling(x, v, obstacles, gains):
    """-grad_x U by the chain rule, derived by hand from the paper's formulas (general eta,
    beta, rotated obstacles): the closed form the NumPy rollout loop uses. x, v (3,)."""
    A, eta, lam, beta = gains
    phi = np.zeros(3)
    for c, rot, a, n in obstacles:
        p = 2.0 * n
        u = np_local(x, c, rot, a)
        C = np.sum(np.abs(u) ** p) - 1.0
        g = rot @ (p * np.sign(u) * np.abs(u) ** (p - 1) / a)
        H = rot @ np.diag(p * (p - 1) * np.abs(u) ** (p - 2) / a**2) @ rot.T
        grad = -A * np.exp(-eta * C) * (eta / C + 1.0 / C**2) * g
        sv, sg = np.linalg.norm(v), np.linalg.norm(g)
        if sv > 0 and g @ v < 0:
            cos = g @ v / (sg * sv)
            dcos = H @ v / (sg * sv) - (g @ v) * (H @ g) / (sg**3 * sv)
            grad = grad + lam * sv * (-beta * (-cos) ** (beta - 1) * C**-eta * dcos
                                      - eta * (-cos) ** beta * C ** (-eta - 1) * g)
        phi -= grad
    return phi


def dmp_vol_obst_force(x, v, center, axis, coeffs, A, eta, lmbda, beta):
    """The force of dmp_vol_obst (github mginesi/dmp_vol_obst, HEAD 441d9c5), re-implemented
    from reading dmp/obstacle_superquadric.py: `Obstacle_Static.gen_external_force(x)` plus
    `Obstacle_Dynamic.gen_external_force(x, v)` for one axis-aligned obstacle (their code has
    no rotation), both with the same eta. With d = x - c, grad C_j = 2n d_j^(2n-1) / a_j^(2n)
    and H = diag(2n (2n-1) d^(2n-2) / a^(2n)) (their compute_grad_isopot,
    compute_nabla_dot_prod = H v, compute_nabla_norm = H grad C / |grad C|), their formulas:

        static:  phi_S = A exp(-eta C) (eta / C + 1 / C^2) grad C
        dynamic: phi_D = -lmbda |v| (-cos)^(beta-1) C^(-eta) (-beta grad cos + cos / C grad C)
                 with grad cos = (H v |grad C| - (grad C . v) H grad C / |grad C|)
                 / (|v| |grad C|^2); phi_D = 0 where theta < pi / 2, and no phi_D for
                 |v| < 1e-15.

    The exact -grad U_D has eta cos / C grad C in the bracket: theirs lacks the factor eta.
    Plain powers of d as in their code (integer n only: a real 2n - 1 of a negative d is
    NaN there)."""
    p = 2.0 * coeffs
    d = x - center
    C = np.sum((d / axis) ** p) - 1.0
    grad_c = p * d ** (p - 1) / axis**p
    force = A * np.exp(-eta * C) * (eta / C + 1.0 / C**2) * grad_c
    speed = np.linalg.norm(v)
    if speed < 1e-15:
        return force
    hess = p * (p - 1) * d ** (p - 2) / axis**p  # the diagonal of H
    norm_g = np.linalg.norm(grad_c)
    cos = grad_c @ v / (speed * norm_g)
    if np.nan_to_num(np.arccos(cos)) < np.pi / 2:
        return force
    grad_norm_g = hess * grad_c / norm_g
    grad_cos = (hess * v * norm_g - (grad_c @ v) * grad_norm_g) / (speed * norm_g**2)
    return force - lmbda * speed * (-cos) ** (beta - 1) * C**-eta * (
        -beta * grad_cos + cos / C * grad_c)


def dmp_vol_obst_dynamic_potential(x, v, center, axis, coeffs, lmbda, beta):
    """Their `Obstacle_Dynamic.compute_potential(x, v)` (same file): lmbda (-cos)^beta |v| /
    isopot, i.e. C^1 whatever eta (0 where theta < pi / 2). x, v (N, 3)."""
    C = np.sum(((x - center) / axis) ** (2 * coeffs), axis=-1) - 1
    g = 2.0 * coeffs * (x - center) ** (2.0 * coeffs - 1.0) / axis ** (2.0 * coeffs)
    cos = np.sum(g * v, -1) / np.linalg.norm(v, axis=-1) / np.linalg.norm(g, axis=-1)
    return np.where(cos < 0, lmbda * np.abs(cos) ** beta * np.linalg.norm(v, axis=-1) / C, 0.0)


def central_differences(f, x, h=1e-6):
    """-grad f by central differences, x (N, 3), f vectorised over points."""
    out = np.zeros_like(x)
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        out[:, i] = -(f(x + e) - f(x - e)) / (2 * h)
    return out


def as_superquadric(obstacles, batch=()):
    """A list of (c, rot, a, n) as a Superquadric of batch shape (*batch, O)."""
    c, r, a, n = (np.stack([o[i] for o in obstacles]) for i in range(4))
    n = np.broadcast_to(np.asarray(n, float), (len(obstacles),))
    sq = V.n_ellipsoid(c, a, n, r)
    return jax.tree.map(lambda f: jnp.broadcast_to(f, (*batch, *f.shape)), sq)


def random_obstacles(rng, ns):
    return [(rng.normal(size=3) * 0.3, rotation(rng), rng.uniform(0.15, 0.4, 3), float(n))
            for n in ns]


def outside_points(rng, obstacles, m, c_lo=0.3, c_hi=6.0, v_cos=0.05):
    """m points with C > c_lo for every obstacle, C < c_hi for one at least (and < 200 for
    all), and velocities with |cos theta| > v_cos for each obstacle (away from the floor
    and from the beta < 1 kink)."""
    xs, vs = [], []
    for _ in range(200000):
        if len(xs) == m:
            return np.array(xs), np.array(vs)
        x = rng.normal(size=3) * 0.8
        v = rng.normal(size=3)
        Cs, coss = [], []
        for c, rot, a, n in obstacles:
            g = np_grad_c(x, c, rot, a, n)
            Cs.append(float(np_isopotential(x, c, rot, a, n)))
            coss.append(abs(g @ v) / np.linalg.norm(g) / np.linalg.norm(v))
        if min(Cs) > c_lo and min(Cs) < c_hi and max(Cs) < 200 and min(coss) > v_cos:
            xs.append(x)
            vs.append(v)
    raise AssertionError("outside_points: too few points found")


# ------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def scene():
    """Three rotated obstacles (n = 1, 2, 5) and points around them, outside the floor."""
    rng = np.random.default_rng(0)
    obstacles = random_obstacles(rng, (1, 2, 5))
    x, v = outside_points(rng, obstacles, 6)
    return obstacles, x, v


GAIN_GRID = list(itertools.product((1.0, 2.0, 0.5), (1.0, 2.0, 0.5)))  # (eta, beta)


def grid_gains(A=1.5, lam=0.7):
    """(eta, beta) over GAIN_GRID as per-scene gains (9, 1, 1): scenes x points x O."""
    eta = np.array([e for e, _ in GAIN_GRID])[:, None, None]
    beta = np.array([b for _, b in GAIN_GRID])[:, None, None]
    return V.volumetric_gains(np.full((9, 1, 1), A), eta, np.full((9, 1, 1), lam), beta)


# --------------------------------------------------------------------------------- values


def test_isopotential_matches_numpy():
    rng = np.random.default_rng(1)
    obstacles = random_obstacles(rng, (1, 1.5, 2, 5, 10))
    x = rng.normal(size=(7, 1, 3)) * 0.6
    C = V.isopotential(x, as_superquadric(obstacles))
    ref = np.stack([np_isopotential(x[:, 0], *o) for o in obstacles], axis=-1)
    assert C.shape == (7, 5) and C.dtype == jnp.float64
    np.testing.assert_allclose(np.asarray(C), ref, rtol=1e-12, atol=1e-12)
    # The surface, the centre and a point on a centre plane.
    c, rot, a, n = obstacles[1]
    pts = np.array([c + rot @ np.array([a[0], 0, 0]), c, c + rot @ np.array([0.1, 0, 0])])
    C = V.isopotential(pts, jax.tree.map(lambda f: f[0], as_superquadric([obstacles[1]])))
    np.testing.assert_allclose(np.asarray(C), [0.0, -1.0, (0.1 / a[0]) ** 3 - 1.0],
                               rtol=1e-12, atol=1e-14)


def test_potential_matches_numpy(scene):
    """U over the (eta, beta) grid, three obstacles plus a masked one holding garbage (zero
    semi-axes, NaN centre, unequal exponents): masked entries contribute exactly 0."""
    obstacles, x, v = scene
    sq = as_superquadric(obstacles)
    garbage = Superquadric(np.array([[np.nan, 0, 0]]), np.zeros((1, 3, 3)), np.zeros((1, 3)),
                           np.array([[0.0, 5.0]]))
    padded = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), sq, garbage)
    mask = np.array([True, True, True, False])
    gains = grid_gains()
    U = V.potential(x[None], v[None], padded, mask, gains)  # (9, 6)
    assert U.shape == (9, len(x))
    for k, (eta, beta) in enumerate(GAIN_GRID):
        ref = np_potential(x, v, obstacles, (1.5, eta, 0.7, beta))
        np.testing.assert_allclose(np.asarray(U[k]), ref, rtol=1e-12)
    # The static and the dynamic parts separately (A = 0, lam = 0 switch them off).
    for A, lam in ((2.0, 0.0), (0.0, 3.0)):
        U = V.potential(x, v, sq, None, V.volumetric_gains(A, 0.5, lam, 2.0))
        np.testing.assert_allclose(np.asarray(U), np_potential(x, v, obstacles,
                                                               (A, 0.5, lam, 2.0)), rtol=1e-12)


def test_floor_values():
    """Below c_min, C_f = c_min^2 / (2 c_min - C): U_S = A exp(-eta C_f) / C_f inside, at the
    centre and on the surface; continuous at C = c_min."""
    c_min, A, eta = 0.05, 2.0, 0.7
    sq = V.n_ellipsoid(np.zeros((1, 3)), np.array([[0.3, 0.2, 0.4]]), 2.0)
    xs = np.array([[0.0, 0, 0], [0.3, 0, 0], [0.15, 0.1, 0.0]])
    C = np_isopotential(xs, np.zeros(3), np.eye(3), np.array([0.3, 0.2, 0.4]), 2.0)
    cf = c_min**2 / (2 * c_min - C)
    U = V.potential(xs, np.zeros(3), sq, None, V.volumetric_gains(A, eta, 1.0, 1.0),
                    c_min=c_min)
    np.testing.assert_allclose(np.asarray(U), A * np.exp(-eta * cf) / cf, rtol=1e-12)
    # Continuity at the floor: C = c_min +- 1e-9 along the x axis.
    r = 0.3 * (1 + c_min + np.array([-1e-9, 1e-9])) ** 0.25
    pts = np.stack([r, 0 * r, 0 * r], -1)
    U = np.asarray(V.potential(pts, np.zeros(3), sq, None, V.volumetric_gains(A, eta, 1.0, 1.0),
                               c_min=c_min))
    np.testing.assert_allclose(U[0], U[1], rtol=1e-6)
    np.testing.assert_allclose(U[1], A * np.exp(-eta * c_min) / c_min, rtol=1e-6)


# ------------------------------------------------------------------------------ gradients


def test_coupling_matches_central_differences(scene):
    """phi = -grad U against central differences of the NumPy U, for eta, beta in
    {1, 2, 0.5} (all nine pairs), n = 1, 2, 5, rotated obstacles."""
    obstacles, x, v = scene
    phi = V.coupling(x[None], v[None], as_superquadric(obstacles), None, grid_gains(),
                     max_coupling=BIG)
    assert phi.shape == (9, len(x), 3)
    for k, (eta, beta) in enumerate(GAIN_GRID):
        gains = (1.5, eta, 0.7, beta)
        fd = central_differences(lambda y: np_potential(y, v, obstacles, gains), x)  # noqa: B023
        scale = np.max(np.abs(fd))
        np.testing.assert_allclose(np.asarray(phi[k]), fd, rtol=1e-6, atol=1e-7 * scale)
        # and the hand-derived closed form (used by the rollout reference) agrees with both
        ref = np.stack([np_coupling(x[i], v[i], obstacles, gains) for i in range(len(x))])
        np.testing.assert_allclose(np.asarray(phi[k]), ref, rtol=1e-10, atol=1e-12 * scale)


def test_dmp_vol_obst_gradient_right_for_eta_one_wrong_otherwise():
    """dmp_vol_obst's hand-derived force (transcribed above) equals our -grad U for eta = 1
    (any beta: 1, 2, 0.5) and differs for eta != 1 by exactly
        (their - exact) = (1 - eta) lam |v| (-cos)^beta C^(-eta-1) grad C
    (the missing factor eta: the radial part of their dynamic force, along grad C, is 1/eta
    times the exact eta lam |v| (-cos)^beta C^(-eta-1) grad C; the angular part, with beta,
    is exact), while ours agrees with central differences. Their static force is exact for
    every eta. Their own dynamic potential uses C^1 whatever eta, so for eta != 1 their
    force is not minus the gradient of it either. Axis-aligned obstacles with integer n
    (what their code supports)."""
    rng = np.random.default_rng(3)
    A, lam = 1.5, 0.7
    cases = []
    for n in (1, 2):
        ob = (rng.normal(size=3) * 0.2, np.eye(3), rng.uniform(0.2, 0.4, 3), float(n))
        xs, vs = outside_points(rng, [ob], 8, c_lo=0.2, c_hi=3.0)
        approach = np.einsum("ij,ij->i", np_grad_c(xs, *ob), vs) < 0
        vs[~approach] *= -1.0  # every velocity towards the obstacle: U_D is active
        cases.append((ob, xs, vs))
    worst = {}
    for (ob, xs, vs), (eta, beta) in itertools.product(cases, GAIN_GRID):
        c, rot, a, n = ob
        gains = (A, eta, lam, beta)
        ours = np.asarray(V.coupling(xs, vs, as_superquadric([ob]), None,
                                     V.volumetric_gains(*gains), max_coupling=BIG))
        fd = central_differences(lambda y: np_potential(y, vs, [ob], gains), xs)  # noqa: B023
        np.testing.assert_allclose(ours, fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())
        theirs = np.stack([dmp_vol_obst_force(xs[i], vs[i], c, a, np.full(3, n), *gains)
                           for i in range(len(xs))])
        static = np.stack([dmp_vol_obst_force(xs[i], np.zeros(3), c, a, np.full(3, n), *gains)
                           for i in range(len(xs))])
        ours_static = np.asarray(V.coupling(xs, vs, as_superquadric([ob]), None,
                                            V.volumetric_gains(A, eta, 0.0, beta),
                                            max_coupling=BIG))
        np.testing.assert_allclose(static, ours_static, rtol=1e-10)  # static: right for all eta
        C = np_isopotential(xs, *ob)
        gC = np_grad_c(xs, *ob)
        cos = np.einsum("ij,ij->i", gC, vs) / np.linalg.norm(gC, axis=-1) / np.linalg.norm(
            vs, axis=-1)
        missing = ((1 - eta) * lam * np.linalg.norm(vs, axis=-1) * (-cos) ** beta
                   * C ** (-eta - 1))[:, None] * gC
        np.testing.assert_allclose(theirs - ours, missing, rtol=1e-8,
                                   atol=1e-10 * np.abs(ours).max())
        dyn = ours - ours_static
        rel = np.linalg.norm(theirs - ours, axis=-1) / np.linalg.norm(dyn, axis=-1)
        worst[(eta, beta)] = max(worst.get((eta, beta), 0.0), float(rel.max()))
        their_fd = central_differences(lambda y: dmp_vol_obst_dynamic_potential(  # noqa: B023
            y, vs, c, a, np.full(3, n), lam, beta), xs)  # noqa: B023
        their_dyn = theirs - static
        if eta == 1.0:
            np.testing.assert_allclose(theirs, ours, rtol=1e-10, atol=1e-12 * np.abs(ours).max())
            np.testing.assert_allclose(their_dyn, their_fd, rtol=1e-6,
                                       atol=1e-7 * np.abs(their_fd).max())
        else:
            assert rel.max() > 0.1  # a visible error of the dynamic force
            assert np.abs(their_dyn - their_fd).max() > 0.1 * np.abs(their_fd).max()
    # The error relative to the exact dynamic force, worst over the points: none for eta = 1;
    # measured 0.53-0.57 for eta = 2 (their radial part halved) and 1.02-1.13 for eta = 0.5
    # (doubled), whatever beta.
    for (eta, _beta), rel in worst.items():
        assert (rel < 1e-9) if eta == 1.0 else (rel > 0.5 * abs(1 - eta) / eta)


@pytest.fixture(scope="module")
def grad_scene():
    """One call's worth of points for check_grads: the scene's obstacles with gains that
    vary per point (float64)."""
    rng = np.random.default_rng(4)
    obstacles = random_obstacles(rng, (1, 2, 5))
    x, v = outside_points(rng, obstacles, 4)
    return obstacles, x, v


def test_check_grads_of_coupling(grad_scene):
    """The coupling's derivative w.r.t. x (the Hessian of U the rollout's gradients use)
    against central differences (jax.test_util.check_grads, order 1, reverse mode)."""
    obstacles, x, v = grad_scene
    sq = as_superquadric(obstacles)
    gains = V.volumetric_gains(1.5, 0.5, 0.7, 2.0)
    f = lambda y: V.coupling(y, v, sq, None, gains, max_coupling=BIG)  # noqa: E731
    check_grads(f, (x,), order=1, modes=("rev",), eps=1e-6, atol=1e-5, rtol=1e-5)
    g = lambda A, eta, lam, beta: V.coupling(  # noqa: E731
        x, v, sq, None, V.VolumetricGains(A, eta, lam, beta), max_coupling=BIG)
    check_grads(g, tuple(jnp.asarray(s) for s in (1.5, 0.5, 0.7, 2.0)), order=1,
                modes=("rev",), eps=1e-6, atol=1e-5, rtol=1e-5)


def test_cap_rescales_the_coupling(grad_scene):
    """|phi| <= max_coupling, direction kept; phi unchanged below the cap."""
    obstacles, x, v = grad_scene
    sq = as_superquadric(obstacles)
    gains = V.volumetric_gains(1.5, 0.5, 0.7, 2.0)
    free = np.asarray(V.coupling(x, v, sq, None, gains, max_coupling=BIG))
    norms = np.linalg.norm(free, axis=-1)
    cap = float(np.median(norms))
    capped = np.asarray(V.coupling(x, v, sq, None, gains, max_coupling=cap))
    scale = np.minimum(1.0, cap / norms)
    np.testing.assert_allclose(capped, free * scale[:, None], rtol=1e-12)


# -------------------------------------------------------------------------------- corners


def corner_points(dtype):
    """(x, v) pairs at the degenerate places of one obstacle (centre 0, semi-axes (0.3, 0.2,
    0.4), axis-aligned) and the obstacle set: the centre, the surface, inside, on a centre
    plane, v = 0, v perpendicular to grad C, far away."""
    a = np.array([0.3, 0.2, 0.4])
    x = np.array([[0, 0, 0], [0.3, 0, 0], [0.1, 0.05, 0.1], [0.0, 0.3, 0.0], [0.5, 0.1, 0.2],
                  [0.5, 0, 0], [0.5, 0.0, 0.0], [0.3, 0, 0], [40.0, -30.0, 25.0],
                  [0.0, 0.0, 0.4 * (1 + 1e-3) ** 0.1]], dtype)
    v = np.array([[1, 0, 0], [-1, 0, 0], [0.3, -0.2, 0.1], [0, -1, 0], [0, 0, 0],
                  [0, 1, 0], [-1e-30, 0, 0], [0, 0, 1], [-3.0, 2.0, -1.0], [0, 0, -1]], dtype)
    return a, x, v


@pytest.mark.default_codegen
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_finite_at_corners(dtype):
    """Values and gradients (w.r.t. x, v, the gains and the obstacles' fields) of U and of
    phi finite at the corners, for n = 1, 10 and 100, tiny semi-axes, a masked obstacle full
    of NaN, the default floor and a tiny one."""
    a, x, v = corner_points(dtype)
    c = np.zeros((4, 3), dtype)
    semi = np.stack([a, a, a, np.full(3, 1e-4)]).astype(dtype)
    n = np.array([1.0, 10.0, 100.0, 10.0], dtype)
    sq = V.n_ellipsoid(c, semi, n)
    bad = Superquadric(*(jnp.full((1, *np.shape(f)[1:]), np.nan, dtype) for f in
                         (sq.center, sq.rotation, sq.semi_axes, sq.exponents)))
    sq = jax.tree.map(lambda p, q: jnp.concatenate([p, q]), sq, bad)
    mask = np.array([True, True, True, True, False])
    gains = V.volumetric_gains(10.0, 0.5, 10.0, 0.5, dtype=dtype)
    for c_min in (V.C_MIN, 1e-6):
        def total(x, v, g, sq, c_min=c_min):
            U = V.potential(x[:, None], v[:, None], sq, mask, g, c_min=c_min)
            phi = V.coupling(x[:, None], v[:, None], sq, mask, g, c_min=c_min)
            return jnp.sum(U) + jnp.sum(phi), (U, phi)

        (val, (U, phi)), grads = jax.value_and_grad(total, argnums=(0, 1, 2, 3),
                                                    has_aux=True)(
            jnp.asarray(x), jnp.asarray(v), gains, sq)
        assert U.dtype == dtype and phi.dtype == dtype
        leaves = [val, U, phi, *jax.tree.leaves(grads)]
        assert all(bool(jnp.all(jnp.isfinite(t))) for t in leaves), c_min
        assert bool(jnp.all(jnp.linalg.norm(phi, axis=-1) <= V.MAX_COUPLING * 1.0001))
    # v = 0: no dynamic potential (only the static part remains), and the isopotential
    # saturates instead of overflowing far away with n = 100.
    U0 = V.potential(x[4], np.zeros(3, dtype), sq, mask, V.volumetric_gains(0.0, 0.5, 10.0,
                                                                            0.5, dtype=dtype))
    assert float(U0) == 0.0
    C = V.isopotential(x[8], V.n_ellipsoid(np.zeros(3, dtype), a.astype(dtype), 100.0))
    assert bool(jnp.isfinite(C)) and float(C) > 1e20


def test_zero_velocity_and_perpendicular_velocity():
    """At v = 0 and with v perpendicular to grad C, U_D = 0 and the gradient w.r.t. v is
    finite (0 at v = 0 for beta > 1)."""
    sq = V.n_ellipsoid(np.zeros((1, 3)), np.array([[0.3, 0.2, 0.4]]), 2.0)
    gains = V.volumetric_gains(0.0, 1.0, 5.0, 2.0)
    x = np.array([[0.5, 0.0, 0.0], [0.5, 0.0, 0.0]])
    v = np.array([[0.0, 0, 0], [0.0, 1, 0]])
    U, dv = jax.value_and_grad(lambda v: jnp.sum(V.potential(x, v, sq, None, gains)))(
        jnp.asarray(v))
    assert float(U) == 0.0
    np.testing.assert_array_equal(np.asarray(dv), 0.0)


# -------------------------------------------------------------------------------- rollout


def numpy_rollout(dmp, x0, goal, obstacles, gains, steps, dt):
    """Semi-implicit Euler of the hoffmann DMP with the hand-derived NumPy coupling:
    v += dt (K (g - x) - D v - K (g - x0) s + K f(s) + phi(x, v)) / tau; x += dt v / tau;
    s *= exp(-alpha dt / tau). Also returns the smallest C met and the largest |phi|."""
    K, D, tau, alpha = (float(np.asarray(getattr(dmp, k))) for k in ("K", "D", "tau", "alpha"))
    w, cen, h = (np.asarray(getattr(dmp, k)) for k in ("weights", "centres", "widths"))
    x, v, s = np.array(x0, float), np.zeros(3), 1.0
    xs, vs, c_low, phi_high = [], [], np.inf, 0.0
    for _ in range(steps):
        for ob in obstacles:
            c_low = min(c_low, float(np_isopotential(x, *ob)))
        phi = np_coupling(x, v, obstacles, gains)
        phi_high = max(phi_high, float(np.linalg.norm(phi)))
        psi = np.exp(-h * (s - cen) ** 2)
        f = s * (w @ psi) / psi.sum()
        bracket = K * (goal - x) - D * v - K * (goal - x0) * s + K * f + phi
        v = v + dt * bracket / tau
        x = x + dt * v / tau
        s = s * np.exp(-alpha * dt / tau)
        xs.append(x)
        vs.append(v)
    return np.array(xs), np.array(vs), c_low, phi_high


SPHERE = (np.array([0.5, 0.03, 0.0]), np.eye(3), np.full(3, 0.2), 1.0)


def test_rollout_matches_numpy_loop():
    """A hoffmann DMP with random weights past a rotated n = 2 obstacle and a sphere (and a
    masked padding entry), against the NumPy loop (float64)."""
    rng = np.random.default_rng(7)
    dmp = dmp_params(3, n_basis=6, weights=rng.normal(size=(3, 6)) * 0.2, dtype=np.float64)
    ob2 = (np.array([0.3, -0.25, 0.1]), rotation(rng), np.array([0.15, 0.1, 0.2]), 2.0)
    obstacles = [SPHERE, ob2]
    sq = as_superquadric(obstacles + [SPHERE])
    mask = np.array([True, True, False])
    gains = (V.A_DEFAULT, 0.5, V.LAM_DEFAULT, 1.5)
    x0, goal = np.zeros(3), np.array([1.0, 0.0, 0.1])
    steps, dt = 80, 0.01
    traj = V.rollout(dmp, x0, goal, sq, mask, V.volumetric_gains(*gains), steps, dt)
    xs, vs, c_low, phi_high = numpy_rollout(dmp, x0, goal, obstacles, gains, steps, dt)
    assert c_low > V.C_MIN and phi_high < V.MAX_COUPLING  # the exact formulas throughout
    assert phi_high > 10.0  # and the obstacles mattered
    assert traj.x.shape == (steps, 3) and traj.v.shape == (steps, 3) and traj.s.shape == (steps,)
    np.testing.assert_allclose(np.asarray(traj.x), xs, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(traj.v), vs, rtol=0, atol=1e-9)


@pytest.fixture(scope="module")
def avoidance():
    dmp = dmp_params(3, dtype=np.float64)
    sq = as_superquadric([SPHERE])
    return dmp, sq, np.zeros(3), np.array([1.0, 0.0, 0.0]), 150, 0.01


def test_rollout_avoids_a_sphere_on_the_path(avoidance):
    """The straight path (no coupling) enters the sphere; with the default gains every step
    stays outside (C > 0) and the motion still ends at the goal."""
    dmp, sq, x0, goal, steps, dt = avoidance
    C_of = lambda x: np_isopotential(np.asarray(x), *SPHERE)  # noqa: E731
    free = dmp_rollout(dmp, x0, goal, dt, steps)
    assert C_of(free.x).min() < -0.9
    traj = V.rollout(dmp, x0, goal, sq, None, V.volumetric_gains(), steps, dt)
    C = C_of(traj.x)
    assert C.min() > 0.5  # well outside, never near the floor
    assert np.linalg.norm(np.asarray(traj.x[-1]) - goal) < 5e-3
    assert np.abs(np.asarray(traj.x[:, 1])).max() > 0.2  # it went around


def test_rollout_gradient_wrt_gains(avoidance):
    """A loss through the rollout (path length past the obstacle plus clearance) has finite,
    non-zero gradients w.r.t. A, eta, lam and beta, matching central differences."""
    dmp, sq, x0, goal, _, dt = avoidance
    steps = 60

    def loss(A, eta, lam, beta):
        traj = V.rollout(dmp, x0, goal, sq, None, V.VolumetricGains(A, eta, lam, beta),
                         steps, dt)
        return jnp.sum(traj.x[:, 1] ** 2) + 0.1 * jnp.sum(traj.v ** 2) * dt

    args = tuple(jnp.asarray(s) for s in (V.A_DEFAULT, 1.5, V.LAM_DEFAULT, 2.0))
    grads = jax.grad(loss, argnums=(0, 1, 2, 3))(*args)
    assert all(np.isfinite(float(g)) and float(g) != 0.0 for g in grads)
    check_grads(loss, args, order=1, modes=("rev",), eps=1e-6, atol=1e-5, rtol=1e-4)


# ------------------------------------------------------------------------- dtype, shapes


def test_float32_default_and_broadcasting(scene):
    """float32 in, float32 out, close to float64; points (4, 1, 3) against per-scene
    obstacles (4, O)."""
    obstacles, x, v = scene
    sq64 = as_superquadric(obstacles)
    sq32 = jax.tree.map(lambda f: jnp.asarray(f, jnp.float32), sq64)
    g32 = V.volumetric_gains(1.5, 0.5, 0.7, 2.0, dtype=np.float32)
    phi32 = V.coupling(x.astype(np.float32), v.astype(np.float32), sq32, None, g32)
    phi64 = V.coupling(x, v, sq64, None, V.volumetric_gains(1.5, 0.5, 0.7, 2.0))
    assert phi32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(phi32, np.float64), np.asarray(phi64), rtol=2e-3,
                               atol=2e-4 * float(jnp.abs(phi64).max()))
    sq4 = as_superquadric(obstacles, batch=(4,))
    mask = np.ones((4, 3), bool)
    mask[1, 0] = False
    U = V.potential(x[:4, None], v[:4, None], sq4, mask, V.volumetric_gains())
    assert U.shape == (4, 4)
    phi = V.coupling(x[:4, None], v[:4, None], sq4, mask, V.volumetric_gains())
    assert phi.shape == (4, 4, 3)
    ref = np_potential(x[:4], v[:4], obstacles[1:], (V.A_DEFAULT, 1.0, V.LAM_DEFAULT, 2.0))
    np.testing.assert_allclose(np.asarray(U[:, 1]), ref, rtol=1e-12)


# ----------------------------------------------------------------------------- validation


def test_validation_at_the_boundary(scene):
    obstacles, x, v = scene
    sq = as_superquadric(obstacles)
    g = V.volumetric_gains()
    good = dict(center=np.zeros(3), semi_axes=np.ones(3))
    for override, match in [
        (dict(semi_axes=np.array([0.1, -0.1, 0.1])), "semi_axes"),
        (dict(semi_axes=np.array([0.1, 0.0, 0.1])), "semi_axes"),
        (dict(n=0.5), "n >= 1"),
        (dict(n=np.nan), "n"),
        (dict(center=np.zeros(2)), "center"),
    ]:
        with pytest.raises(ValueError, match=match):
            V.n_ellipsoid(**{**good, **override})
    with pytest.raises(TypeError, match="semi_axes"):
        V.n_ellipsoid(np.zeros(3), "big")
    bad_x = x.copy()
    bad_x[0, 1] = np.nan
    with pytest.raises(ValueError, match="x"):
        V.coupling(bad_x, v, sq, None, g)
    with pytest.raises(ValueError, match="v"):
        V.potential(x, np.full_like(v, np.inf), sq, None, g)
    with pytest.raises(ValueError, match="x"):
        V.coupling(x[:, :2], v, sq, None, g)
    with pytest.raises(ValueError, match="mask"):
        V.coupling(x, v, sq, np.ones(2, bool), g)
    with pytest.raises(TypeError, match="mask"):
        V.coupling(x, v, sq, np.ones(3), g)
    with pytest.raises(ValueError, match="batch shape"):
        V.coupling(x, v[:2], sq, None, g)
    with pytest.raises(ValueError, match="batch of obstacles"):
        V.coupling(x, v, jax.tree.map(lambda f: f[0], sq), None, g)
    # A Superquadric outside Ginesi's family: unequal exponents, n < 1, zero semi-axes.
    for field, value, match in [("exponents", [[0.5, 0.3]], "e1 = e2"),
                                ("exponents", [[1.5, 1.5]], "n >= 1"),
                                ("semi_axes", [[0.2, 0.0, 0.2]], "semi_axes")]:
        one = jax.tree.map(lambda f: f[:1], sq)
        bad = Superquadric(**{**{k: getattr(one, k) for k in
                                 ("center", "rotation", "semi_axes", "exponents")},
                              field: jnp.asarray(value, jnp.float64)})
        with pytest.raises(ValueError, match=match):
            V.coupling(x, v, bad, None, g)
        with pytest.raises(ValueError, match=match):
            V.isopotential(x[:, None], bad)
    with pytest.raises(TypeError, match="obstacles"):
        V.coupling(x, v, "sphere", None, g)
    with pytest.raises(TypeError, match="gains"):
        V.coupling(x, v, sq, None, (1.0, 1.0, 1.0, 1.0))
    for kwargs, match in [(dict(A=-1.0), "A"), (dict(eta=0.0), "eta"), (dict(lam=np.inf), "lam"),
                          (dict(beta=-2.0), "beta"), (dict(A=np.ones(2), eta=np.ones(3)),
                                                     "broadcast")]:
        with pytest.raises(ValueError, match=match):
            V.volumetric_gains(**kwargs)
    with pytest.raises(ValueError, match="c_min"):
        V.coupling(x, v, sq, None, g, c_min=0.0)
    with pytest.raises(ValueError, match="max_coupling"):
        V.coupling(x, v, sq, None, g, max_coupling=-1.0)
    dmp = dmp_params(3, dtype=np.float64)
    with pytest.raises(ValueError, match="3-dimensional"):
        V.rollout(dmp_params(2, dtype=np.float64), np.zeros(2), np.ones(2), sq, None, g, 5,
                  0.01)
    with pytest.raises(ValueError, match="dt"):
        V.rollout(dmp, np.zeros(3), np.ones(3), sq, None, g, 5, 1.0)
    with pytest.raises(ValueError, match="steps"):
        V.rollout(dmp, np.zeros(3), np.ones(3), sq, None, g, 0, 0.01)
    with pytest.raises(ValueError, match="x0"):
        V.rollout(dmp, np.array([0.0, np.nan, 0.0]), np.ones(3), sq, None, g, 5, 0.01)
