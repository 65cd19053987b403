"""Capsule/sphere signed distances against the enumeration oracle (tests/oracles.py)."""

import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import jaxdmp
from jaxdmp import Capsule
from tests import oracles

RNG = np.random.default_rng(20261214)


def random_capsules(n, rng=RNG, zero_frac=0.0, scale=1.0):
    a = rng.uniform(-1, 1, (n, 3)) * scale
    b = a + rng.normal(0, 0.5, (n, 3)) * scale
    if zero_frac:
        pt = rng.random(n) < zero_frac
        b[pt] = a[pt]
    r = rng.uniform(0, 0.3, n) * scale
    return a, b, r


def check_against_oracle(a1, b1, r1, a2, b2, r2, tol, dtype=np.float64):
    x = Capsule(*(jnp.asarray(v, dtype) for v in (a1, b1, r1)))
    y = Capsule(*(jnp.asarray(v, dtype) for v in (a2, b2, r2)))
    sep = jaxdmp.separation(x, y)
    assert sep.distance.dtype == dtype
    want = oracles.capsule_distances(a1, b1, r1, a2, b2, r2)
    err = np.abs(np.asarray(sep.distance, np.float64) - want)
    assert np.all(err <= tol), f"max excess {np.max(err - tol)} at {np.argmax(err - tol)}"
    tol = np.max(tol)
    # Witness points: on the surfaces, and |py - px| == |distance|.
    px, py = np.asarray(sep.point_x, np.float64), np.asarray(sep.point_y, np.float64)
    gap = np.linalg.norm(py - px, axis=-1)
    np.testing.assert_allclose(gap, np.abs(want), atol=10 * tol)
    for p, a, b, r in ((px, a1, b1, r1), (py, a2, b2, r2)):
        on = np.array([float(oracles.point_segment(pi, ai, bi)[1]) for pi, ai, bi in zip(p, a, b)])
        np.testing.assert_allclose(on, r, atol=10 * tol)
    n = np.asarray(sep.normal, np.float64)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=10 * tol)
    return sep


# ------------------------------------------------------------------------ exactness


def test_random_pairs_float64():
    a1, b1, r1 = random_capsules(3000)
    a2, b2, r2 = random_capsules(3000)
    check_against_oracle(a1, b1, r1, a2, b2, r2, tol=1e-10)


def test_random_pairs_with_spheres_float64():
    a1, b1, r1 = random_capsules(2000, zero_frac=0.3)
    a2, b2, r2 = random_capsules(2000, zero_frac=0.3)
    check_against_oracle(a1, b1, r1, a2, b2, r2, tol=1e-10)


def test_random_pairs_float32():
    a1, b1, r1 = random_capsules(3000, zero_frac=0.2)
    a2, b2, r2 = random_capsules(3000, zero_frac=0.2)
    # Round the inputs to float32 first so the oracle sees the same shapes.
    f = lambda v: v.astype(np.float32).astype(np.float64)  # noqa: E731
    check_against_oracle(*map(f, (a1, b1, r1, a2, b2, r2)), tol=1e-5, dtype=np.float32)


def test_dense_search_agrees_with_enumeration():
    """The enumeration oracle itself, checked by brute force on a subset."""
    a1, b1, _ = random_capsules(30)
    a2, b2, _ = random_capsules(30)
    for i in range(30):
        exact = float(oracles.segment_segment(a1[i], b1[i], a2[i], b2[i])[0])
        dense = oracles.dense_segment_distance(a1[i], b1[i], a2[i], b2[i])
        assert abs(exact - dense) < 1e-9


def degenerate_families(rng=RNG):
    """Named lists of (a1, b1, r1, a2, b2, r2) for every degenerate case of the issue."""
    fam = {}

    def unit(v):
        return v / np.linalg.norm(v)

    def rows(n, make):
        return [make() for _ in range(n)]

    p = lambda: rng.uniform(-1, 1, 3)  # noqa: E731
    r = lambda: rng.uniform(0, 0.3)  # noqa: E731
    fam["both zero-length"] = rows(200, lambda: (q := p(), q, r(), w := p(), w, r()))
    fam["first zero-length"] = rows(200, lambda: (q := p(), q, r(), p(), p(), r()))
    fam["second zero-length"] = rows(200, lambda: (p(), p(), r(), q := p(), q, r()))

    def parallel(sign, offset_scale):
        a = p()
        d = rng.normal(0, 0.6, 3)
        off = np.cross(d, rng.normal(size=3))
        off = off / np.linalg.norm(off) * offset_scale * rng.uniform(0, 1)
        shift = d * rng.uniform(-1.5, 1.5)
        a2 = a + off + shift
        return a, a + d, r(), a2, a2 + sign * d * rng.uniform(0.2, 2), r()

    fam["parallel"] = rows(300, lambda: parallel(1, 0.8))
    fam["anti-parallel"] = rows(300, lambda: parallel(-1, 0.8))
    fam["collinear overlapping/disjoint"] = rows(300, lambda: parallel(1, 0.0))
    fam["collinear anti"] = rows(300, lambda: parallel(-1, 0.0))

    def crossing():
        c = p()
        d1, d2 = unit(rng.normal(size=3)), unit(rng.normal(size=3))
        l1, l2 = rng.uniform(0.1, 1, 2)
        u, v = rng.uniform(0, 1, 2)
        x = (c - u * l1 * d1, c + (1 - u) * l1 * d1, r())
        return (*x, c - v * l2 * d2, c + (1 - v) * l2 * d2, r())

    fam["crossing axes"] = rows(300, crossing)

    def coincident():
        c, rr = p(), r()
        return c, c, rr, c, c, r()

    fam["coincident centres"] = rows(50, coincident)

    def identical():
        a, b, rr = p(), p(), r()
        return a, b, rr, a, b, rr

    fam["identical capsules"] = rows(50, identical)

    def touching():
        a, b = p(), p()
        s = rng.uniform(0, 1)
        q = a + s * (b - a)
        n = np.cross(b - a, rng.normal(size=3))
        n = n / np.linalg.norm(n)
        r1, r2 = r(), r()
        c = q + n * (r1 + r2)
        return a, b, r1, c, c, r2

    fam["touching"] = rows(200, touching)

    def deep():
        a, b, r1, c, _, r2 = touching()
        return a, b, r1 + 0.5, c, c + rng.normal(0, 0.01, 3), r2 + 0.5

    fam["deep penetration"] = rows(200, deep)

    def near_parallel():
        a = p()
        d = unit(rng.normal(size=3))
        tilt = unit(np.cross(d, rng.normal(size=3)))
        ang = 10 ** rng.uniform(-4, -1)
        d2 = np.cos(ang) * d + np.sin(ang) * tilt
        a2 = a + 0.3 * d + tilt * rng.uniform(-0.05, 0.05)
        return a, a + d, r(), a2 - 0.5 * d2, a2 + 0.5 * d2, r()

    fam["near-parallel (1e-4..1e-1 rad)"] = rows(300, near_parallel)
    return fam


@pytest.mark.default_codegen
@pytest.mark.parametrize("name", list(degenerate_families().keys()))
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_degenerate_families(name, dtype):
    rows = degenerate_families(np.random.default_rng(zlib.crc32(name.encode())))[name]
    cols = [np.array(c, np.float64) for c in zip(*rows)]
    if dtype == np.float32:
        cols = [c.astype(np.float32).astype(np.float64) for c in cols]
    tol = 1e-10 if dtype == np.float64 else 1e-5
    if name.startswith("near-parallel"):
        # Nearly parallel crossing axes are ill-conditioned for the normal equations: the error
        # bound grows as ~12 eps / angle (documented in geometry.py). Per-row bound.
        d1, d2 = cols[1] - cols[0], cols[4] - cols[3]
        cos = np.abs(np.sum(d1 * d2, -1)) / np.linalg.norm(d1, axis=-1) / np.linalg.norm(d2,
                                                                                     axis=-1)
        angle = np.arccos(np.clip(cos, 0.0, 1.0))
        tol = tol + 16 * np.finfo(dtype).eps / np.maximum(angle, 1e-300)
    check_against_oracle(*cols, tol=tol, dtype=dtype)


def test_hand_derived_cases():
    cases = [
        # (x, y, distance): sphere-sphere, sphere-capsule, crossing capsules, parallel offset.
        (Capsule([0.0, 0, 0], [0.0, 0, 0], 0.5), Capsule([3.0, 4, 0], [3.0, 4, 0], 1.0), 3.5),
        (Capsule([0.0, 0, 0], [2.0, 0, 0], 0.1), Capsule([1.0, 1, 0], [1.0, 1, 0], 0.2), 0.7),
        (Capsule([0.0, 0, 0], [2.0, 0, 0], 0.1), Capsule([3.0, 1, 0], [3.0, 1, 0], 0.2),
         np.sqrt(2) - 0.3),
        (Capsule([-1.0, 0, 0], [1.0, 0, 0], 0.1), Capsule([0.0, -1, 1], [0.0, 1, 1], 0.1), 0.8),
        (Capsule([-1.0, 0, 0], [1.0, 0, 0], 0.2), Capsule([0.0, -1, 0], [0.0, 1, 0], 0.3), -0.5),
        (Capsule([0.0, 0, 0], [1.0, 0, 0], 0.0), Capsule([0.5, 0, 2], [3.0, 0, 2], 0.0), 2.0),
        (Capsule([0.0, 0, 0], [1.0, 0, 0], 0.0), Capsule([3.0, 0, 0], [2.0, 0, 0], 0.5), 0.5),
    ]
    for x, y, want in cases:
        sep = jaxdmp.separation(x, y)
        assert abs(float(sep.distance) - want) < 1e-14


# ------------------------------------------------------------------------ properties


def caps(a, b, r):
    return Capsule(jnp.asarray(a), jnp.asarray(b), jnp.asarray(r))


def test_symmetry_swap():
    a1, b1, r1 = random_capsules(1000, zero_frac=0.2)
    a2, b2, r2 = random_capsules(1000, zero_frac=0.2)
    x, y = caps(a1, b1, r1), caps(a2, b2, r2)
    s_xy, s_yx = jaxdmp.separation(x, y), jaxdmp.separation(y, x)
    np.testing.assert_allclose(s_xy.distance, s_yx.distance, atol=1e-12)
    np.testing.assert_allclose(s_xy.point_x, s_yx.point_y, atol=1e-9)
    np.testing.assert_allclose(s_xy.normal, -s_yx.normal, atol=1e-9)


def random_rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_rigid_motion_invariance():
    a1, b1, r1 = random_capsules(1000, zero_frac=0.2)
    a2, b2, r2 = random_capsules(1000, zero_frac=0.2)
    R, t = random_rotation(RNG), RNG.normal(size=3)
    move = lambda v: v @ R.T + t  # noqa: E731
    base = jaxdmp.separation(caps(a1, b1, r1), caps(a2, b2, r2))
    moved = jaxdmp.separation(caps(move(a1), move(b1), r1), caps(move(a2), move(b2), r2))
    np.testing.assert_allclose(moved.distance, base.distance, atol=1e-12)
    np.testing.assert_allclose(moved.point_x, move(np.asarray(base.point_x)), atol=1e-9)


def test_pose_transform_matches_rigid_motion():
    a, b, r = random_capsules(50)
    R, t = random_rotation(RNG), RNG.normal(size=3)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    moved = caps(a, b, r).transform(jnp.asarray(T))
    np.testing.assert_allclose(moved.a, a @ R.T + t, atol=1e-12)
    np.testing.assert_allclose(moved.b, b @ R.T + t, atol=1e-12)


def test_monotone_in_radius():
    a1, b1, r1 = random_capsules(500)
    a2, b2, r2 = random_capsules(500)
    d0 = jaxdmp.separation(caps(a1, b1, r1), caps(a2, b2, r2)).distance
    d1 = jaxdmp.separation(caps(a1, b1, r1 + 0.1), caps(a2, b2, r2)).distance
    np.testing.assert_allclose(d0 - d1, 0.1, atol=1e-12)


def test_broadcasting_leading_dims():
    a, b, r = random_capsules(7)
    c, _, rs = random_capsules(5)
    x = caps(a, b, r)[None, :]  # (1, 7)
    y = jaxdmp.sphere(jnp.asarray(c)[:, None, :], jnp.asarray(rs)[:, None])  # (5, 1)
    sep = jaxdmp.separation(x, y)
    assert sep.distance.shape == (5, 7) and sep.point_x.shape == (5, 7, 3)
    want = np.array([[oracles.capsule_distance(a[j], b[j], r[j], c[i], c[i], rs[i])
                      for j in range(7)] for i in range(5)])
    np.testing.assert_allclose(sep.distance, want, atol=1e-12)


# ------------------------------------------------------------------------ reductions


def test_pairwise_against_oracle():
    a1, b1, r1 = random_capsules(12, zero_frac=0.3)
    a2, b2, r2 = random_capsules(9, zero_frac=0.3)
    sep = jaxdmp.geometry.pairwise_separation(caps(a1, b1, r1), caps(a2, b2, r2))
    assert sep.distance.shape == (12, 9)
    want = np.array([[oracles.capsule_distance(a1[i], b1[i], r1[i], a2[j], b2[j], r2[j])
                      for j in range(9)] for i in range(12)])
    np.testing.assert_allclose(sep.distance, want, atol=1e-12)


def nearest_kernel(spheres):
    """The jitted nearest kernel with its sphere path forced on or off (the public `nearest`
    picks it from concrete input)."""
    from jaxdmp.geometry import _nearest_jit

    return lambda x, y, mask=None: _nearest_jit(x, y, mask, spheres)


def links_and_spheres(B, N, M, p_valid, zero_link):
    """B scenes of N random links (link `zero_link` of scene 0 of zero length) and M
    spheres, with a random mask (each sphere valid with probability p_valid)."""
    a1, b1, r1 = (v.reshape(B, N, *v.shape[1:]) for v in random_capsules(B * N))
    a1[0, zero_link] = b1[0, zero_link]
    c, _, rs = random_capsules(B * M)
    return a1, b1, r1, c.reshape(B, M, 3), rs.reshape(B, M), RNG.random((B, M)) < p_valid


@pytest.mark.parametrize("spheres", [True, False], ids=["sphere-kernel", "capsule-kernel"])
def test_nearest_with_mask_against_brute_force(spheres):
    B, N, M = 3, 7, 16
    a1, b1, r1, c, rs, mask = links_and_spheres(B, N, M, 0.6, zero_link=0)
    mask[2] = False  # a scene with no valid obstacle
    near = nearest_kernel(spheres)(caps(a1, b1, r1), jaxdmp.sphere(c, rs), mask[:, None, :])
    for bi in range(B):
        for i in range(N):
            d = np.array([oracles.capsule_distance(a1[bi, i], b1[bi, i], r1[bi, i],
                                                   c[bi, j], c[bi, j], rs[bi, j])
                          for j in range(M)])
            d = np.where(mask[bi], d, np.inf)
            if np.isfinite(d).any():
                assert near.valid[bi, i]
                assert int(near.index[bi, i]) == int(np.argmin(d))
                assert abs(float(near.separation.distance[bi, i]) - d.min()) < 1e-12
            else:
                assert not near.valid[bi, i]
                assert float(near.separation.distance[bi, i]) == jaxdmp.geometry.NO_CONTACT
    assert np.all(np.isfinite(near.separation.point_x))


@pytest.mark.parametrize("spheres", [True, False], ids=["sphere-kernel", "capsule-kernel"])
def test_nearest_gradient_flows_through_winner(spheres):
    a1, b1, r1 = random_capsules(4)
    c, _, rs = random_capsules(6)
    kernel = nearest_kernel(spheres)

    def total(c):
        return jnp.sum(kernel(caps(a1, b1, r1), jaxdmp.sphere(c, rs)).separation.distance)

    g = jax.grad(total)(jnp.asarray(c))
    eps = 1e-6
    for j in range(6):
        for k in range(3):
            dc = np.zeros_like(c)
            dc[j, k] = eps
            fd = (total(jnp.asarray(c + dc)) - total(jnp.asarray(c - dc))) / (2 * eps)
            assert abs(float(fd) - float(g[j, k])) < 1e-6


@pytest.mark.parametrize("spheres", [True, False], ids=["sphere-kernel", "capsule-kernel"])
def test_nearest_components_from_component_endpoints(spheres):
    """The controller's form: x's endpoints passed as component arrays (x_parts). Distances
    and witnesses against the brute-force oracle; gradients in the endpoint components by
    finite differences (fwd and rev, float64)."""
    from jaxdmp.geometry import nearest_components

    B, N, M = 2, 5, 9
    a1, b1, r1, c, rs, mask = links_and_spheres(B, N, M, 0.7, zero_link=1)
    mask[:, 0] = True
    obs = jaxdmp.sphere(c, rs)
    split = lambda v: tuple(jnp.asarray(v[..., i]) for i in range(3))  # noqa: E731

    def run(pa, pb):
        x = Capsule(jnp.stack(pa, -1), jnp.stack(pb, -1), jnp.asarray(r1))
        return nearest_components(x, obs, jnp.asarray(mask)[:, None, :], spheres, (pa, pb))

    index, valid, (d, px, py, n) = jax.jit(run)(split(a1), split(b1))
    assert np.all(np.asarray(valid))
    for bi in range(B):
        for i in range(N):
            dist = np.array([oracles.capsule_distance(a1[bi, i], b1[bi, i], r1[bi, i],
                                                      c[bi, j], c[bi, j], rs[bi, j])
                             for j in range(M)])
            j = int(np.argmin(np.where(mask[bi], dist, np.inf)))
            assert int(index[bi, i]) == j
            assert abs(float(d[bi, i]) - dist[j]) < 1e-12
            wx = np.array([float(v[bi, i]) for v in px])  # on x's surface, toward y
            wy = np.array([float(v[bi, i]) for v in py])
            assert abs(np.linalg.norm(wy - wx) - abs(dist[j])) < 1e-9
            assert abs(np.linalg.norm(wy - c[bi, j]) - rs[bi, j]) < 1e-9

    def loss(pa, pb):
        _, _, (d, px, _, n) = run(pa, pb)
        return jnp.sum(d) + sum(jnp.sum(v * w) for v, w in zip(px, n))

    # Not at the zero-length link: its distance has only directional derivatives in b - a.
    a1[0, 1] -= 0.1
    check_grads(loss, (split(a1), split(b1)), order=1, modes=("fwd", "rev"), eps=1e-6)


def sphere_corner_scenes():
    """Links against sphere centres placed on their corners: on the axis (interior, at an
    end, beyond an end), on a zero-length link, coincident, and in general position."""
    a = np.array([[0.0, 0.0, 0.0]] * 6 + [[0.3, -0.2, 0.5]] * 2)
    b = np.array([[1.0, 0.0, 0.0]] * 6 + [[0.3, -0.2, 0.5], [0.9, 0.4, 0.1]])
    c = np.array([[0.4, 0.0, 0.0], [0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [0.5, 0.2, -0.1],
                  [1.0, 0.0, 0.0], [0.5, 1e-13, 0.0], [0.3, -0.2, 0.5], [0.2, 0.9, 0.3]])
    return a, b, np.full(8, 0.05), c, np.full(8, 0.1)


@pytest.mark.default_codegen
def test_sphere_kernel_matches_capsule_kernel_at_corners():
    """The sphere path gives the general kernel's values, witnesses, fallback normals and
    gradients on every corner (the general kernel is checked against the oracle above)."""
    a, b, r, c, rc = sphere_corner_scenes()
    x, y = caps(a[:, None], b[:, None], r[:, None]), jaxdmp.sphere(c[:, None], rc[:, None])
    got, want = nearest_kernel(True)(x, y), nearest_kernel(False)(x, y)
    for f in ("distance", "point_x", "point_y", "normal"):
        np.testing.assert_allclose(getattr(got.separation, f), getattr(want.separation, f),
                                   atol=1e-12, err_msg=f)
    want_d = [oracles.capsule_distance(a[i], b[i], r[i], c[i], c[i], rc[i]) for i in range(8)]
    np.testing.assert_allclose(got.separation.distance[:, 0], want_d, atol=1e-12)

    def loss(kernel, a, b, c):
        s = kernel(caps(a[:, None], b[:, None], r[:, None]),
                   jaxdmp.sphere(c[:, None], rc[:, None])).separation
        return jnp.sum(s.distance) + jnp.sum(s.point_x * 0.3) + jnp.sum(s.point_y * 0.7)

    args = tuple(jnp.asarray(v) for v in (a, b, c))
    g1 = jax.grad(lambda *p: loss(nearest_kernel(True), *p), argnums=(0, 1, 2))(*args)
    g2 = jax.grad(lambda *p: loss(nearest_kernel(False), *p), argnums=(0, 1, 2))(*args)
    for u, v in zip(g1, g2):
        assert np.all(np.isfinite(u))
        # 1e-13 m off the axis the normal's derivative is ~1e13 (true): relative tolerance.
        np.testing.assert_allclose(u, v, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(v).max()))


def test_sphere_kernel_gradients_match_finite_differences():
    # Its own seed: drawn from the shared RNG, the draws depended on which tests ran before it
    # in the same worker, and one order put a pair at a kink of the nearest choice.
    rng = np.random.default_rng(414)
    a1, b1, r1 = random_capsules(5, rng)
    c, _, rs = random_capsules(5, rng)
    kernel = nearest_kernel(True)

    def f(a1, b1, c):
        s = kernel(caps(a1[:, None], b1[:, None], r1[:, None]),
                   jaxdmp.sphere(c[:, None], rs[:, None])).separation
        return s.distance, s.point_x, s.normal

    check_grads(f, tuple(jnp.asarray(v) for v in (a1, b1, c)), order=1, modes=("fwd", "rev"),
                atol=1e-6, rtol=1e-6)


def test_public_nearest_uses_the_sphere_kernel_for_spheres(monkeypatch):
    from jaxdmp import geometry

    seen = []
    real = geometry._nearest_jit
    monkeypatch.setattr(geometry, "_nearest_jit", lambda *a: seen.append(a[3]) or real(*a))
    a1, b1, r1 = random_capsules(3)
    c, d, rs = random_capsules(4)
    jaxdmp.nearest(caps(a1, b1, r1), jaxdmp.sphere(c, rs))
    jaxdmp.nearest(caps(a1, b1, r1), caps(c, d, rs))
    assert seen == [True, False]


# ------------------------------------------------------------------------ gradients


def flat_distance(params):
    a1, b1, r1, a2, b2, r2 = params
    return jaxdmp.separation(Capsule(a1, b1, r1), Capsule(a2, b2, r2)).distance


def test_check_grads_random():
    a1, b1, r1 = random_capsules(64)
    a2, b2, r2 = random_capsules(64)
    args = tuple(jnp.asarray(v) for v in (a1, b1, r1, a2, b2, r2))
    check_grads(lambda *p: flat_distance(p), args, order=1, modes=("fwd", "rev"),
                atol=1e-6, rtol=1e-6, eps=1e-7)


def test_check_grads_spheres():
    """A zero-length capsule has a kink in its two endpoints taken apart (the closest end
    switches), so spheres are differentiated through their centre."""
    c1, _, r1 = random_capsules(64)
    a2, b2, r2 = random_capsules(64, zero_frac=0.5)

    is_sphere = jnp.asarray(np.all(a2 == b2, -1))[:, None]

    def f(c1, r1, a2, r2):
        b = jnp.where(is_sphere, a2, b2)  # spheres of y stay spheres when a2 is perturbed
        return jaxdmp.separation(Capsule(c1, c1, r1), Capsule(a2, b, r2)).distance

    check_grads(f, tuple(jnp.asarray(v) for v in (c1, r1, a2, r2)), order=1,
                modes=("fwd", "rev"), atol=1e-6, rtol=1e-6, eps=1e-7)


def test_witness_point_gradients_match_finite_differences():
    """Witness points move with (s, t): their derivatives are kept (the field needs them)."""
    c1, _, r1 = random_capsules(32)
    a2, b2, r2 = random_capsules(32)
    c3, _, r3 = random_capsules(32)

    @jax.jit
    def witness(c1, a2, c3):
        point_capsule = jaxdmp.separation(Capsule(c1, c1, r1), Capsule(a2, b2, r2))
        point_point = jaxdmp.separation(Capsule(c1, c1, r1), Capsule(c3, c3, r3))
        return jnp.concatenate([point_capsule.point_x, point_capsule.point_y,
                                point_point.point_x, point_point.point_y], axis=-1)

    check_grads(witness, tuple(jnp.asarray(v) for v in (c1, a2, c3)), order=1,
                modes=("fwd", "rev"), atol=1e-5, rtol=1e-5, eps=1e-7)


def corner_cases():
    z = np.zeros(3)
    ex, ey = np.array([1.0, 0, 0]), np.array([0.0, 1, 0])
    return {
        "coincident spheres": (z, z, 0.1, z, z, 0.2),
        "identical capsules": (z, ex, 0.1, z, ex, 0.1),
        "crossing axes": (-ex, ex, 0.1, -ey, ey, 0.1),
        "parallel overlapping": (z, ex, 0.1, 0.5 * ey, 0.5 * ey + 2 * ex, 0.1),
        "collinear overlapping": (z, ex, 0.1, 0.5 * ex, 1.5 * ex, 0.1),
        "touching spheres": (z, z, 0.5, ex, ex, 0.5),
        "point on segment": (z, 2 * ex, 0.0, ex, ex, 0.0),
        "zero radii, zero length, same point": (z, z, 0.0, z, z, 0.0),
    }


@pytest.mark.default_codegen
@pytest.mark.parametrize("name", list(corner_cases().keys()))
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_gradients_finite_at_corners(name, dtype):
    args = tuple(jnp.asarray(v, dtype) for v in corner_cases()[name])

    def outputs(*p):
        sep = jaxdmp.separation(Capsule(*p[:3]), Capsule(*p[3:]))
        return sep.distance + jnp.sum(sep.point_x + sep.point_y + sep.normal)

    vals = jax.jit(outputs)(*args)
    grads_rev = jax.jit(jax.grad(outputs, argnums=tuple(range(6))))(*args)
    grads_fwd = jax.jit(jax.jacfwd(outputs, argnums=tuple(range(6))))(*args)
    for g in (vals, *grads_rev, *grads_fwd):
        assert np.all(np.isfinite(np.asarray(g)))
    d = float(jaxdmp.separation(Capsule(*args[:3]), Capsule(*args[3:])).distance)
    want = oracles.capsule_distance(*corner_cases()[name])
    assert abs(d - want) < (1e-12 if dtype == np.float64 else 1e-6)


def test_distance_gradient_is_unit_normal_away_from_contact():
    """d distance / d (sphere centre) is the unit normal: a hand-derived identity."""
    a1, b1, r1 = random_capsules(50)
    c, _, rs = random_capsules(50)
    g = jax.grad(lambda c: jnp.sum(jaxdmp.separation(caps(a1, b1, r1),
                                                     jaxdmp.sphere(c, rs)).distance))(
        jnp.asarray(c))
    sep = jaxdmp.separation(caps(a1, b1, r1), jaxdmp.sphere(jnp.asarray(c), rs))
    np.testing.assert_allclose(g, sep.normal, atol=1e-12)


def test_jit_vmap_grad_compose():
    a1, b1, r1 = random_capsules(8)
    a2, b2, r2 = random_capsules(8)
    f = jax.jit(jax.vmap(lambda a, b, r, c, d, s: jaxdmp.separation(
        Capsule(a, b, r), Capsule(c, d, s)).distance))
    out = f(*(jnp.asarray(v) for v in (a1, b1, r1, a2, b2, r2)))
    np.testing.assert_allclose(out, oracles.capsule_distances(a1, b1, r1, a2, b2, r2),
                               atol=1e-12)


# ------------------------------------------------------------------------ dtypes and errors


def test_float32_in_float32_out():
    x = Capsule(jnp.zeros(3, jnp.float32), jnp.ones(3, jnp.float32), jnp.float32(0.1))
    y = jaxdmp.sphere(jnp.ones(3, jnp.float32) * 2, 0.1)  # Python radius must not promote
    sep = jaxdmp.separation(x, y)
    for v in sep:
        assert v.dtype == jnp.float32
    # Hand-derived: the closest axis point is the end (1, 1, 1), sqrt(3) from the centre.
    np.testing.assert_allclose(sep.distance, np.sqrt(3.0) - 0.2, rtol=1e-6)
    np.testing.assert_allclose(sep.point_x, 1.0 + 0.1 / np.sqrt(3.0), rtol=1e-6)
    near = jaxdmp.nearest(x[None], y[None])
    assert near.separation.distance.dtype == jnp.float32
    np.testing.assert_allclose(near.separation.distance, [np.sqrt(3.0) - 0.2], rtol=1e-6)


@pytest.mark.parametrize(
    "x, y, err, match",
    [
        (Capsule(np.zeros(2), np.zeros(2), 0.1), Capsule(np.zeros(3), np.zeros(3), 0.1),
         ValueError, "x.a: last axis must have size 3"),
        (Capsule(np.zeros(3), np.zeros(3), -0.1), Capsule(np.zeros(3), np.zeros(3), 0.1),
         ValueError, "x.radius: values must be non-negative"),
        (Capsule(np.zeros(3), np.zeros(3), 0.1), Capsule(np.zeros(3), np.zeros(3), np.nan),
         ValueError, "y.radius: values must be finite"),
        (Capsule(np.zeros(3), np.array([np.inf, 0, 0]), 0.1),
         Capsule(np.zeros(3), np.zeros(3), 0.1), ValueError, "x.b: values must be finite"),
        (Capsule(np.zeros((4, 3)), np.zeros((5, 3)), 0.1),
         Capsule(np.zeros(3), np.zeros(3), 0.1), ValueError, "do not broadcast"),
        (Capsule(np.zeros((4, 3)), np.zeros((4, 3)), np.zeros(4)),
         Capsule(np.zeros((5, 3)), np.zeros((5, 3)), np.zeros(5)), ValueError, "broadcast"),
        (Capsule(["a", "b", "c"], np.zeros(3), 0.1), Capsule(np.zeros(3), np.zeros(3), 0.1),
         TypeError, "x.a"),
        ("not a capsule", Capsule(np.zeros(3), np.zeros(3), 0.1), TypeError, "x: expected"),
    ],
)
def test_bad_input_raises(x, y, err, match):
    with pytest.raises(err, match=match):
        jaxdmp.separation(x, y)


def test_bad_mask_raises():
    x = Capsule(np.zeros((7, 3)), np.ones((7, 3)), np.full(7, 0.1))
    y = jaxdmp.sphere(np.zeros((16, 3)), np.full(16, 0.1))
    with pytest.raises(TypeError, match="mask"):
        jaxdmp.nearest(x, y, mask=np.ones(16))
    with pytest.raises(ValueError, match="mask"):
        jaxdmp.nearest(x, y, mask=np.ones(15, bool))
    with pytest.raises(ValueError, match="set axis"):
        jaxdmp.nearest(x[0], y)


def test_validation_skips_tracers():
    """Inside jit the value checks must not run (and must not fail)."""
    x = Capsule(jnp.zeros(3), jnp.ones(3), jnp.asarray(0.1))
    f = jax.jit(lambda r: jaxdmp.separation(x, jaxdmp.sphere(jnp.full(3, 2.0), r)).distance)
    assert abs(float(f(0.5)) - (np.sqrt(3.0) - 0.6)) < 1e-12
    g = jax.grad(lambda r: jaxdmp.separation(x, jaxdmp.sphere(jnp.full(3, 2.0), r)).distance)
    assert float(g(0.5)) == -1.0


def test_sphere_separation_jvp_second_order_and_radii():
    """The sphere separation's written-out JVP (`_sphere_separation_components`): first
    derivatives in every input, radii included, by finite differences (fwd and rev,
    float64); second derivatives against autodiff of the plain formula (projection onto the
    clamped axis, normalised offset); general positions and clamped ends."""
    from jaxdmp.geometry import _sphere_separation_components

    rng = np.random.default_rng(11)
    p1, q1 = rng.normal(size=(2, 3, 6))
    c = rng.normal(size=(3, 6))
    c[:, 0] = p1[:, 0] - 0.7 * (q1[:, 0] - p1[:, 0])  # beyond the first end: s = 0
    c[:, 1] = q1[:, 1] + 0.4 * (q1[:, 1] - p1[:, 1]) + 0.2  # beyond the second end
    r1, r2 = rng.uniform(0.01, 0.2, (2, 6))
    args = tuple(jnp.asarray(v) for v in (p1, q1, r1, c, r2))

    def f(p1, q1, r1, c, r2):
        d, px, py, n = _sphere_separation_components(tuple(p1), tuple(q1), r1, tuple(c), r2)
        return d, jnp.stack(px), jnp.stack(py), jnp.stack(n)

    def plain(p1, q1, r1, c, r2):
        d1 = q1 - p1
        s = jnp.clip(jnp.sum((c - p1) * d1, 0) / jnp.sum(d1 * d1, 0), 0.0, 1.0)
        axis = p1 + s * d1
        gap = jnp.linalg.norm(c - axis, axis=0)
        n = (c - axis) / gap
        return gap - r1 - r2, axis + r1 * n, c - r2 * n, n

    check_grads(f, args, order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6, eps=1e-6)
    weights = [jnp.asarray(rng.normal(size=np.shape(v))) for v in f(*args)]

    def scalar(fn, *a):
        return sum(jnp.sum(w * o) for w, o in zip(weights, fn(*a)))

    for got, want in zip(jax.hessian(lambda *a: scalar(f, *a), argnums=(0, 1, 3))(*args),
                         jax.hessian(lambda *a: scalar(plain, *a), argnums=(0, 1, 3))(*args)):
        for g, w in zip(got, want):
            np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-9)


def test_perpendicular_unit_against_numpy():
    """`_perpendicular_unit(d)` (the fallback normal of a point on an axis) against NumPy:
    d x e_x normalised where |d0| <= max(|d1|, |d2|), else d x e_y; +z for zero and tiny
    axes (below the rounding floor); derivatives by finite differences where it is smooth."""
    from jaxdmp._vec import tiny_length
    from jaxdmp.geometry import _perpendicular_unit

    rng = np.random.default_rng(12)
    d = rng.normal(size=(3, 400)) * rng.choice([1.0, 1e-4], size=(1, 400))
    d[:, :10] = 0.0
    d[:, 10:20] *= 1e-22  # below the tiny length
    d[1:, 20:30] = 0.0  # along x: crossed with e_y
    d[0, 30:40] = d[1, 30:40]  # |d0| = |d1|: crossed with e_x
    tiny = tiny_length(jnp.float64) ** 2
    got = np.asarray(_perpendicular_unit(tuple(jnp.asarray(v) for v in d), tiny))
    use_x = np.abs(d[0]) <= np.maximum(np.abs(d[1]), np.abs(d[2]))
    helper = np.where(use_x, [[1.0], [0.0], [0.0]], [[0.0], [1.0], [0.0]])
    want = np.cross(d.T, helper.T).T
    with np.errstate(invalid="ignore"):
        want = want / np.linalg.norm(want, axis=0)
    want[:, :20] = [[0.0], [0.0], [1.0]]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.sum(got * d, axis=0), 0.0, atol=1e-12)
    check_grads(lambda v: jnp.stack(_perpendicular_unit(tuple(v), tiny)),
                (jnp.asarray(rng.normal(size=(3, 20))),), order=1, modes=("fwd", "rev"),
                eps=1e-6)


@pytest.mark.parametrize("m", [1, 5, 16, 4096, 5001])
def test_argmin_tournament_carries_the_payload(m):
    """`argmin_last(d, payload)` against jnp.argmin and take_along_axis: ties keep the lower
    index, rows of inf (no candidate) give index 0, odd sizes are padded; from 4096 entries
    on the chunked path (a chunk length's multiple, and one padded)."""
    from jaxdmp.geometry import CHUNKED_ARGMIN, argmin_last

    assert (m >= CHUNKED_ARGMIN) == (m in (4096, 5001))
    rng = np.random.default_rng(m)
    d = rng.integers(0, 4 if m < 100 else 4000, size=(7, 3, m)).astype(float)  # many ties
    d[0, 0] = np.inf
    pay = tuple(rng.normal(size=(7, 3, m)) for _ in range(2))
    idx, dmin, got = jax.jit(argmin_last)(jnp.asarray(d), tuple(map(jnp.asarray, pay)))
    want = np.argmin(d, axis=-1)
    np.testing.assert_array_equal(idx, want)
    np.testing.assert_array_equal(dmin, np.min(d, axis=-1))
    for g, p in zip(got, pay):
        np.testing.assert_array_equal(g, np.take_along_axis(p, want[..., None], -1)[..., 0])
    idx2, dmin2 = argmin_last(jnp.asarray(d))
    np.testing.assert_array_equal(idx2, want)


def test_materialize_is_the_identity_with_its_derivatives():
    """`_fusion.materialize`: the same values (NaN stays NaN, inf stays inf) and derivatives
    (first and second order, fwd and rev), with `like` a primal inside a JVP rule too."""
    from jaxdmp._fusion import materialize

    x = jnp.asarray([0.0, -1.5, 2.0, 1e30, -1e-30])
    np.testing.assert_array_equal(materialize(x), x)
    special = materialize(jnp.asarray([np.nan, np.inf, -np.inf]))
    assert np.isnan(special[0]) and special[1] == np.inf and special[2] == -np.inf
    check_grads(lambda v: materialize(jnp.sin(v)) * v, (x[:3],), order=2, modes=("fwd", "rev"))

    @jax.custom_jvp
    def cube(v):
        return v**3

    cube.defjvp(lambda p, t: (p[0] ** 3, materialize(3.0 * p[0] ** 2 * t[0], like=p[0])))
    check_grads(cube, (x[:3],), order=1, modes=("fwd", "rev"))
