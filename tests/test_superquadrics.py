"""Capsule-superquadric signed distance (`jaxdmp.superquadrics`): ellipsoids against coal's
GJK / EPA (`coal.Ellipsoid`, `coal.Capsule`), general superquadrics against a brute-force
oracle (segment to dense surface samples) and the duality bound, boxy exponents against
`jaxdmp.boxes`, gradients against central differences, NaN-free corners, validation.

All random pairs go through the kernel in one call (one compilation)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import jaxdmp
from jaxdmp import boxes as B
from jaxdmp import superquadrics as S

coal = pytest.importorskip("coal")


def rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def random_pairs(n, rng, exponents):
    a = rng.normal(size=(n, 3)) * 0.6
    b = a + rng.normal(size=(n, 3)) * 0.5
    r = rng.uniform(0.0, 0.2, n)
    c = rng.normal(size=(n, 3)) * 0.3
    rot = np.stack([rotation(rng) for _ in range(n)])
    h = rng.uniform(0.05, 0.5, (n, 3))
    e = np.broadcast_to(np.asarray(exponents, float), (n, 2)).copy()
    return a, b, r, c, rot, h, e


def degenerate_pairs():
    """Zero-length capsules, segments parallel to an axis, flat and needle ellipsoids."""
    eye = np.eye(3)
    rows = [  # a, b, r, c, semi
        ([0.0, 0, 1.0], [0.0, 0, 1.0], 0.1, [0, 0, 0], [0.3, 0.2, 0.5]),
        ([-1.0, 0, 0.7], [1.0, 0, 0.7], 0.05, [0, 0, 0], [0.4, 0.4, 0.3]),
        ([0.2, 0.3, 0.4], [0.2, 0.3, -0.4], 0.0, [0, 0, 0], [0.1, 0.1, 1e-3]),
        ([0.5, 0.5, 0.0], [0.6, 0.4, 0.0], 0.02, [0, 0, 0], [0.02, 0.02, 0.9]),
        ([0.0, 0.0, 0.8], [0.0, 0.0, 1.5], 0.1, [0, 0, 0], [0.3, 0.3, 0.3]),
    ]
    a, b, r, c, h = (np.array([row[i] for row in rows], float) for i in range(5))
    return a, b, r, c, np.broadcast_to(eye, (len(rows), 3, 3)).copy(), h, np.ones((len(rows), 2))


def coal_distance(a, b, r, c, rot, h):
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    req.gjk_tolerance = 1e-12
    req.epa_tolerance = 1e-12
    length = np.linalg.norm(b - a)
    z = (b - a) / length if length > 0 else np.array([0.0, 0, 1])
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    t1, t2 = coal.Transform3s(), coal.Transform3s()
    t1.setTranslation(0.5 * (a + b))
    t1.setRotation(np.stack([x, np.cross(z, x), z], 1))
    t2.setTranslation(c)
    t2.setRotation(rot)
    res = coal.DistanceResult()
    res.clear()
    return coal.distance(coal.Capsule(r, length), t1, coal.Ellipsoid(*h), t2, req, res)


def gauge(x, h, e):
    """F(x)^(e1/2) in the body frame (NumPy), x (..., 3), h (..., 3), e (..., 2)."""
    p, q = 2.0 / e[..., 1], 2.0 / e[..., 0]
    u = np.abs(x) / h
    inner = (u[..., 0] ** p + u[..., 1] ** p) ** (1.0 / p)
    return (inner ** q + u[..., 2] ** q) ** (1.0 / q)


def fibonacci_sphere(m):
    i = np.arange(m) + 0.5
    z = 1 - 2 * i / m
    phi = np.pi * (1 + 5 ** 0.5) * i
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], -1)


def segment_distance(p, a, b):
    """Distance of points p (..., M, 3) to segments a, b (..., 1, 3)."""
    d = b - a
    t = np.clip(np.sum((p - a) * d, -1) / np.maximum(np.sum(d * d, -1), 1e-300), 0, 1)
    return np.linalg.norm(a + t[..., None] * d - p, axis=-1)


@pytest.fixture(scope="module")
def pool():
    """Every random pair of the module's value tests, through the kernel once."""
    rng = np.random.default_rng(11)
    sets = {
        "ellipsoid": random_pairs(200, rng, (1.0, 1.0)),
        "degenerate": degenerate_pairs(),
        "rounded": random_pairs(40, rng, rng.uniform(0.3, 1.9, (40, 2))),
        "boxy": random_pairs(40, rng, (0.1, 0.1)),
        "box limit": random_pairs(60, rng, (0.01, 0.01)),
    }
    names = list(sets)
    sizes = [len(sets[k][0]) for k in names]
    cat = [np.concatenate([sets[k][i] for k in names]) for i in range(7)]
    a, b, r, c, rot, h, e = cat
    sep = S.capsule_superquadric_separation(jaxdmp.Capsule(a, b, r),
                                            S.superquadric(c, h, e, rot))
    out = {}
    start = 0
    for k, size in zip(names, sizes):
        sl = slice(start, start + size)
        out[k] = (tuple(v[sl] for v in cat), jax.tree.map(lambda v, sl=sl: np.asarray(v)[sl], sep))
        start += size
    return out


def test_ellipsoids_against_coal(pool):
    for name in ("ellipsoid", "degenerate"):
        (a, b, r, c, rot, h, e), sep = pool[name]
        d = sep.distance
        ref = np.array([coal_distance(a[i], b[i], r[i], c[i], rot[i], h[i])
                        for i in range(len(a))])
        # A sampled lower bound on the signed distance: max over 20000 directions of (*).
        u = fibonacci_sphere(20000)
        pa = np.einsum("nji,nj->ni", rot, a - c)
        pb = np.einsum("nji,nj->ni", rot, b - c)
        lower = (np.minimum(pa @ u.T, pb @ u.T)
                 - np.linalg.norm(u[None] * h[:, None], axis=-1)).max(-1) - r
        # coal's EPA fails on a few overlapping pairs: -DBL_MAX, or a depth deeper than a
        # direction that separates (below the sampled lower bound).
        ok = (np.abs(ref) < 1e3) & ((ref > 0) | (ref >= lower - 1e-6))
        out, inside = ok & (ref > 0), ok & (ref <= 0)
        if name == "ellipsoid":
            assert out.sum() > 150 and inside.sum() > 5 and ok.sum() >= len(a) - 8
        # Apart: the distance (the issue asks 1e-6; measured 3.6e-9, coal's GJK tolerance:
        # the duality certificate below puts ours within 1e-14 of the truth).
        np.testing.assert_allclose(d[out], ref[out], atol=1e-8)
        assert np.all(d >= lower - 1e-12)  # ours is the best direction found, >= the samples
        # Overlapping: never shallower than coal's EPA translation depth, and equal to it
        # (measured 7e-9) unless the local search of pass B ends in another basin (measured:
        # 1 of 12 valid pairs, 3.4e-4 m deeper).
        assert np.all(d[inside] <= ref[inside] + 1e-7)
        if inside.any():
            same = np.abs(d[inside] - ref[inside]) < 1e-7
            assert same.mean() >= 0.8, (d[inside], ref[inside])


def test_float32_default_against_float64(pool):
    """float32 runs 20 golden steps per level (not 36): on the random ellipsoid and rounded
    pairs, within 2e-5 m of the float64 result (float32 rounding of metre-scale inputs)."""
    for name in ("ellipsoid", "rounded"):
        (a, b, r, c, rot, h, e), sep = pool[name]
        f32 = lambda v: np.asarray(v, np.float32)  # noqa: E731
        d32 = S.capsule_superquadric_separation(
            jaxdmp.Capsule(f32(a), f32(b), f32(r)),
            S.Superquadric(f32(c), f32(rot), f32(h), f32(e))).distance
        assert d32.dtype == np.float32
        np.testing.assert_allclose(np.asarray(d32, np.float64), sep.distance, atol=2e-5)


@pytest.mark.parametrize("name", ["ellipsoid", "degenerate", "rounded", "boxy", "box limit"])
def test_witnesses_and_duality_certificate(pool, name):
    """point_y lies on the surface; apart, its distance to the segment minus r is an upper
    bound on the distance and the reported value a lower bound: their gap bounds the error."""
    (a, b, r, c, rot, h, e), sep = pool[name]
    d, px, py, n = sep
    local = np.einsum("nji,nj->ni", rot, py - c)
    np.testing.assert_allclose(gauge(local, h, e), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)
    upper = segment_distance(py[:, None], a[:, None], b[:, None])[:, 0] - r
    out = d > 1e-9
    gap = upper[out] - d[out]
    assert np.all(gap > -1e-12)
    # Ellipsoids and rounded shapes: certified to rounding. Boxy (e = 0.1, 0.01): the value
    # is exact but the support point moves as |n|^(e/(2-e)): located to ~1e-3 m at e = 0.1
    # with XLA:CPU's AVX2 code, 2.2e-2 m with its AVX-512 code (the same inputs: rounding alone
    # moves it), and not at all at e = 0.01 (measured gap 0.27 m: a surface point only).
    tol = {"ellipsoid": 1e-12, "degenerate": 1e-12, "rounded": 1e-9, "boxy": 5e-2}.get(
        name, np.inf)
    assert gap.max() < tol, (name, gap.max())
    if name in ("ellipsoid", "degenerate", "rounded"):
        np.testing.assert_allclose(np.linalg.norm(py - px, axis=-1)[out], d[out], atol=1e-8)
        axis_gap = segment_distance(px[:, None], a[:, None], b[:, None])[:, 0]
        np.testing.assert_allclose(axis_gap[out], r[out], atol=1e-8)


@pytest.mark.parametrize("name", ["rounded", "boxy"])
def test_superquadrics_against_brute_force(pool, name):
    """Dense surface samples (radial projections of 40000 Fibonacci directions): the sampled
    distance is an upper bound, within the samples' spacing of the true one; ours is a lower
    bound (apart), so the two bracket it."""
    (a, b, r, c, rot, h, e), sep = pool[name]
    u = fibonacci_sphere(40000)
    local = u[None] / gauge(u[None], h[:, None], e[:, None])[..., None]  # (N, M, 3)
    world = np.einsum("nij,nmj->nmi", rot, local) + c[:, None]
    oracle = segment_distance(world, a[:, None], b[:, None]).min(-1) - r
    d = sep.distance
    out = oracle > 0
    assert out.sum() > 10
    # Ours never exceeds the sampled distance (it is the max of lower bounds G(n)) ...
    assert np.all(d[out] <= oracle[out] + 1e-12)
    # ... and is within the sampling error of it: max spacing ~2e-3 rad x 0.5 m semi-axes
    # (boxy: the samples thin out on the rounded edges).
    assert np.max(oracle[out] - d[out]) < (2e-3 if name == "rounded" else 5e-3)
    # Overlapping (oracle <= 0 means an axis point inside): ours is negative too.
    inside = gauge(np.einsum("nji,nj->ni", rot, 0.5 * (a + b) - c), h, e) < 1
    assert np.all(d[inside] < 0)


def barr_surface(h, e, m):
    """Surface points of a superquadric (body frame) by Barr's parametrisation on an
    m x 2m grid of (eta, omega): dense on the edges of boxy shapes."""
    eta = np.linspace(-np.pi / 2, np.pi / 2, m)
    om = np.linspace(-np.pi, np.pi, 2 * m, endpoint=False)
    eta, om = np.meshgrid(eta, om, indexing="ij")
    f = lambda w, p: np.sign(w) * np.abs(w) ** p  # noqa: E731
    return np.stack([h[0] * f(np.cos(eta), e[0]) * f(np.cos(om), e[1]),
                     h[1] * f(np.cos(eta), e[0]) * f(np.sin(om), e[1]),
                     h[2] * f(np.sin(eta), e[0])], -1).reshape(-1, 3)


@pytest.mark.parametrize("name", ["ellipsoid", "rounded"])
def test_superquadrics_against_coal_convex(pool, name):
    """coal's GJK on the convex hull (`coal.Convex.convexHull`) of 120 x 240 surface points:
    the hull lies inside the solid, so coal's distance is an upper bound, within the hull's
    deviation from the surface of the true one; ours is a lower bound (apart): they bracket
    it, and coal's convex route confirms the value and the sign of every separated pair."""
    (a, b, r, c, rot, h, e), sep = pool[name]
    d = sep.distance
    req = coal.DistanceRequest()
    req.gjk_tolerance = 1e-12
    gaps, n = [], 0
    for k in range(min(len(a), 24)):
        if d[k] < 0.01:
            continue  # overlapping or touching: coal's convex depth is another quantity
        pts = coal.StdVec_Vec3s()
        for p in barr_surface(h[k], e[k], 120):
            pts.append(p)
        hull = coal.Convex.convexHull(pts, False, "")
        length = np.linalg.norm(b[k] - a[k])
        z = (b[k] - a[k]) / length if length > 0 else np.array([0.0, 0, 1])
        helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        t1, t2 = coal.Transform3s(), coal.Transform3s()
        t1.setTranslation(0.5 * (a[k] + b[k]))
        t1.setRotation(np.stack([x, np.cross(z, x), z], 1))
        t2.setTranslation(c[k])
        t2.setRotation(rot[k])
        res = coal.DistanceResult()
        ref = coal.distance(coal.Capsule(r[k], length), t1, hull, t2, req, res)
        gaps.append(ref - d[k])
        n += 1
    gaps = np.asarray(gaps)
    assert n >= 8
    assert np.all(gaps >= -1e-9)  # ours never exceeds the inner hull's distance
    assert np.max(gaps) < 2e-3  # the hull's facets deviate from the surface by < 2 mm


def test_small_exponents_approach_the_box(pool):
    """e = 0.01: the superquadric lies inside the box with half extents (a, b, c), within
    the Hausdorff distance H <= (2^(2 - 2/p*) - 1) |(a, b, c)| (Hoelder, twice; p* = 2/(2-e)),
    so its distance lies within H of the box's apart, and its EPA depth (ours) is never
    shallower than the box's deepest-point depth minus H."""
    (a, b, r, c, rot, h, e), sep = pool["box limit"]
    ref = np.asarray(B.capsule_box_separation(jaxdmp.Capsule(a, b, r),
                                              B.box(c, h, rot)).distance)
    p_star = 2.0 / (2.0 - e[:, 0])
    hausdorff = (2.0 ** (2.0 - 2.0 / p_star) - 1.0) * np.linalg.norm(h, axis=-1)
    d = sep.distance
    out = ref > 0
    assert out.sum() > 20 and (~out).sum() > 5
    assert np.all(d[out] >= ref[out] - 1e-12)  # the box contains the superquadric
    assert np.all(d[out] <= ref[out] + hausdorff[out])
    assert np.max(d[out] - ref[out]) < 5e-3
    assert np.all(d[~out] <= ref[~out] + hausdorff[~out])


def test_hand_derived():
    cases = {  # (a, b, r), semi-axes, exponents: distance
        "sphere over the pole": (([0, 0, 1.0], [0, 0, 1.0], 0.1), [0.3, 0.4, 0.5], (1, 1), 0.4),
        "segment along x above": (([-2, 0, 0.8], [2, 0, 0.8], 0.1), [1, 1, 0.5], (0.3, 1.7),
                                  0.2),
        "through the centre": (([-2, 0, 0], [2, 0, 0], 0.05), [0.5, 0.5, 0.5], (1, 1), -0.55),
        "point at the centre, flat": (([0, 0, 0], [0, 0, 0], 0.0), [1, 1, 0.2], (1, 1), -0.2),
        "box-like face": (([0.1, 0.05, 1.0], [0.1, 0.05, 1.0], 0.0), [0.5, 0.5, 0.5],
                          (0.05, 0.05), 0.5),
    }
    a, b, r, h, e, want = (np.array([v[0][0] for v in cases.values()], float),
                           np.array([v[0][1] for v in cases.values()], float),
                           np.array([v[0][2] for v in cases.values()], float),
                           np.array([v[1] for v in cases.values()], float),
                           np.array([v[2] for v in cases.values()], float),
                           np.array([v[3] for v in cases.values()], float))
    d = S.capsule_superquadric_separation(jaxdmp.Capsule(a, b, r),
                                          S.superquadric(np.zeros(3), h, e)).distance
    np.testing.assert_allclose(np.asarray(d), want, atol=1e-9)


def corner_cases(dtype):
    rows = [  # a, b, r, semi, exponents
        ([0.5, 0.5, 0.5], [0.5, 0.5, 0.5], 0.1, [0.3, 0.2, 0.1], [1.0, 1.0]),  # zero length
        ([0.0, 0, 0], [0.0, 0, 0], 0.0, [0.3, 0.2, 0.1], [1.0, 1.0]),  # at the centre
        ([0.0, 0, 0.2], [0.0, 0, -0.2], 0.01, [0.3, 0.3, 1e-6], [1.0, 1.0]),  # flat, crossing
        ([-1.0, 0.1, 0.05], [1.0, 0.1, 0.05], 0.0, [0.3, 0.2, 0.1], [0.1, 0.1]),  # boxy, inside
        ([0.0, 0, 0.1], [0.1, 0, 0.1], 0.0, [0.3, 0.2, 0.1], [0.1, 0.1]),  # on a boxy face
        ([0.3, 0.2, 0.1], [0.4, 0.3, 0.2], 0.0, [0.3, 0.2, 0.1], [0.05, 1.0]),  # at a corner
        ([0.0, 0.0, 0.5], [0.0, 0.0, 0.9], 0.1, [0.3, 0.2, 0.4], [1.99, 1.99]),  # diamond tip
        ([0.2, 0.1, 0.0], [0.2, 0.1, 0.0], 0.0, [0.3, 0.2, 0.1], [1.999999, 0.001]),
        ([0.0, 0.0, -0.05], [0.0, 0.0, 0.05], 0.0, [0.3, 0.2, 0.1], [1.0, 1.0]),  # on the axis
    ]
    return tuple(np.array([row[i] for row in rows], dtype) for i in range(5))


@pytest.mark.default_codegen
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_finite_at_corners(dtype):
    a, b, r, h, e = corner_cases(dtype)
    c = np.zeros_like(a)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=dtype), (len(a), 3, 3))

    def total(a, b, r, c, h, e):
        s = S.capsule_superquadric_separation(jaxdmp.Capsule(a, b, r), S.Superquadric(c, eye, h, e))
        return jnp.sum(s.distance + jnp.sum(s.point_x + s.point_y + s.normal, -1)), s.distance

    (value, dist), grads = jax.value_and_grad(total, argnums=(0, 1, 2, 3, 4, 5), has_aux=True)(
        a, b, r, c, h, e)
    assert np.isfinite(value) and all(np.all(np.isfinite(g)) for g in grads)
    assert dist.dtype == dtype
    assert np.all(np.asarray(dist)[[1, 2, 3, 8]] < 0)  # the inside cases


@pytest.mark.parametrize("exponents", [(1.0, 1.0), (0.6, 1.4)])
def test_gradients_match_central_differences(exponents):
    """Generic pairs, apart and overlapping, w.r.t. the capsule, the centre and the
    semi-axes (check_grads: forward and reverse, float64)."""
    rng = np.random.default_rng(5)
    a, b, r, c, rot, h, e = random_pairs(16, rng, exponents)

    def dist(a, b, r, c, h):
        sq = S.Superquadric(c, rot, h, e)
        return S.capsule_superquadric_separation(jaxdmp.Capsule(a, b, r), sq).distance

    check_grads(dist, (a, b, r, c, h), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-5,
                rtol=1e-5)


@pytest.mark.parametrize("exponents", [(1.0, 1.0), (0.6, 1.4)])
def test_witness_and_normal_gradients_match_central_differences(exponents):
    """The witness points and the normal (what the push and the safety layer's rows read)
    carry the derivative of the true maximiser (the implicit function theorem's Newton step):
    segments whose optimum is an end point, segments beside the body (the optimum on the
    segment's interior, the kink), rotated bodies, and a point moved as one (a = b = x)."""
    rng = np.random.default_rng(3)
    a = np.array([[-0.8, 0.1 * k, 0.5] for k in range(4)] + [[0.5, 0.4, 0.3], [0.6, -0.5, 0.2]])
    b = np.array([[0.9, 0.1 * k + 0.05, 0.5] for k in range(4)]
                 + [[0.7, 0.9, 0.6], [0.2, -0.9, 0.4]])
    n = a.shape[0]
    r = rng.uniform(0.0, 0.1, n)
    c = rng.normal(size=(n, 3)) * 0.02
    rot = np.stack([np.eye(3)] * 2 + [rotation(rng) for _ in range(n - 2)])
    h = rng.uniform(0.1, 0.3, (n, 3))
    e = np.broadcast_to(np.asarray(exponents, float), (n, 2))

    def witnesses(a, b, r, c, h):
        s = S.capsule_superquadric_separation(jaxdmp.Capsule(a, b, r), S.Superquadric(c, rot, h, e))
        return jnp.concatenate([s.point_x, s.point_y, s.normal], axis=-1)

    d = S.capsule_superquadric_separation(jaxdmp.Capsule(a, b, r), S.Superquadric(
        c, rot, h, e)).distance
    assert np.all(np.asarray(d) > 0.01)  # apart: a unique maximiser
    check_grads(witnesses, (a, b, r, c, h), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-5,
                rtol=1e-5)

    def point(x, c, h):  # the steering field's query: a zero-length capsule at x
        s = S.capsule_superquadric_separation(jaxdmp.Capsule(x, x, jnp.zeros(n)),
                                              S.Superquadric(c, rot, h, e))
        return jnp.concatenate([s.point_y, s.normal], axis=-1)

    check_grads(point, (a, c, h), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-5,
                rtol=1e-5)


def test_broadcasting_and_validation():
    caps = jaxdmp.Capsule(np.zeros((4, 1, 3)), np.ones((4, 1, 3)), np.full((4, 1), 0.1))
    sqs = S.ellipsoid(np.zeros((5, 3)) + [2.0, 0, 0], np.full((5, 3), 0.2))
    assert S.capsule_superquadric_separation(caps, sqs, iterations=4).distance.shape == (4, 5)
    good = dict(center=np.zeros(3), semi_axes=np.ones(3), exponents=np.ones(2))
    bad = [
        (dict(semi_axes=np.array([0.1, -0.1, 0.1])), "semi_axes"),
        (dict(semi_axes=np.array([0.1, 0.0, 0.1])), "semi_axes"),
        (dict(exponents=np.array([0.0, 1.0])), "exponents"),
        (dict(exponents=np.array([1.0, 2.0])), "exponents"),
        (dict(exponents=np.ones(3)), "exponents"),
        (dict(center=np.zeros(2)), "center"),
        (dict(center=np.array([0.0, np.nan, 0.0])), "center"),
        (dict(semi_axes=np.array([0.1, np.inf, 0.1])), "semi_axes"),
        (dict(center=np.zeros((4, 3)), semi_axes=np.ones((5, 3))), "batch shape"),
    ]
    for override, match in bad:
        with pytest.raises(ValueError, match=match):
            S.superquadric(**{**good, **override})
    with pytest.raises(ValueError, match="rotation"):
        S.superquadric(**good, rotation=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(TypeError, match="semi_axes"):
        S.ellipsoid(np.zeros(3), "big")
    with pytest.raises(TypeError, match="sq"):
        S.capsule_superquadric_separation(caps, "ellipsoid")
    with pytest.raises(ValueError, match="iterations"):
        S.capsule_superquadric_separation(caps, sqs, iterations=0)
