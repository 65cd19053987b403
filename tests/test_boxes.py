"""Capsule-box signed distance (`jaxdmp.boxes`): against coal (separated pairs, exact to
rounding; penetrating pairs: coal's EPA translation depth is the deeper bound, and the signs
agree), a dense brute-force search of the box's signed distance along the axis (no grid point
beats it), hand-derived cases, and central differences; NaN-free at the corners."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import jaxdmp
from jaxdmp import boxes as B

coal = pytest.importorskip("coal")
RNG = np.random.default_rng(7)


def rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def random_pairs(n, rng=RNG):
    a = rng.normal(size=(n, 3)) * 0.6
    b = a + rng.normal(size=(n, 3)) * 0.5
    r = rng.uniform(0.0, 0.2, n)
    c = rng.normal(size=(n, 3)) * 0.3
    rot = np.stack([rotation(rng) for _ in range(n)])
    h = rng.uniform(0.05, 0.5, (n, 3))
    return a, b, r, c, rot, h


def coal_distance(a, b, r, c, rot, h):
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    req.gjk_tolerance = 1e-12
    req.epa_tolerance = 1e-12
    length = np.linalg.norm(b - a)
    z = (b - a) / length
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    t1, t2 = coal.Transform3s(), coal.Transform3s()
    t1.setTranslation(0.5 * (a + b))
    t1.setRotation(np.stack([x, np.cross(z, x), z], 1))
    t2.setTranslation(c)
    t2.setRotation(rot)
    return coal.distance(coal.Capsule(r, length), t1, coal.Box(*(2 * h)), t2, req,
                         coal.DistanceResult())


def brute_force(a, b, r, c, rot, h, n=20001):
    """Min over a dense grid of t of the box's exact SDF at the axis point, minus r."""
    t = np.linspace(0.0, 1.0, n)
    p = np.einsum("...ji,...j->...i", rot, a - c)
    d = np.einsum("...ji,...j->...i", rot, b - a)
    x = p[..., None, :] + t[:, None] * d[..., None, :]
    q = np.abs(x) - h[..., None, :]
    sdf = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    return sdf.min(-1) - r


def sep_of(a, b, r, c, rot, h):
    return B.capsule_box_separation(jaxdmp.Capsule(a, b, r), B.box(c, h, rot))


def test_against_coal_and_brute_force():
    a, b, r, c, rot, h = random_pairs(300)
    sep = sep_of(a, b, r, c, rot, h)
    d = np.asarray(sep.distance)
    ref = np.array([coal_distance(*(v[i] for v in (a, b, r, c, rot, h))) for i in range(300)])
    out = ref > 0
    assert out.sum() > 100 and (~out).sum() > 10  # both regimes are exercised
    np.testing.assert_allclose(d[out], ref[out], atol=1e-9)
    # Penetration: the depth of the capsule's deepest axis point (plus r), never deeper than
    # the translation that separates the shapes (coal's EPA).
    assert np.all(d[~out] < 0) and np.all(d[~out] >= ref[~out] - 1e-9)
    bf = brute_force(a, b, r, c, rot, h)
    # No grid point beats it; the grid misses the minimum by at most ~|b - a| / 2 / 20000.
    assert np.all(d <= bf + 1e-12) and np.all(bf - d < 1e-4)
    # Witnesses: |point_y - point_x| = |distance|; point_y on the box's surface; the normal is
    # a unit vector along point_y - point_x (when apart).
    px, py, n = (np.asarray(v) for v in (sep.point_x, sep.point_y, sep.normal))
    np.testing.assert_allclose(np.linalg.norm(py - px, axis=-1), np.abs(d), atol=1e-12)
    local = np.einsum("nji,nj->ni", rot, py - c)
    q = np.abs(local) - h
    sdf_y = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    np.testing.assert_allclose(sdf_y, 0.0, atol=1e-12)
    from tests import oracles

    axis_gap = np.array([float(oracles.point_segment(px[i], a[i], b[i])[1]) for i in range(300)])
    # Apart, the gap is perpendicular to the axis at an interior optimum: point_x lies on the
    # capsule's surface. (Inside, it is the deepest axis point's sphere point along -n.)
    np.testing.assert_allclose(axis_gap[out], r[out], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose((py - px)[out], d[out, None] * n[out], atol=1e-9)


def test_hand_derived():
    unit = np.eye(3)
    h = np.array([0.5, 0.5, 0.5])
    cases = {  # (a, b, r) against the unit cube at the origin: distance
        "sphere over a face": (([0, 0, 1.0], [0, 0, 1.0], 0.1), 0.4),
        "sphere over an edge": (([1.0, 1.0, 0.0], [1.0, 1.0, 0.0], 0.0), np.sqrt(0.5)),
        "sphere over a corner": (([1.0, 1.0, 1.0], [1.0, 1.0, 1.0], 0.0), np.sqrt(0.75)),
        "segment parallel to a face": (([-2, 0, 0.8], [2, 0, 0.8], 0.1), 0.2),
        "segment across an edge": (([1.5, 0.0, 0.6], [0.0, 1.5, 0.6], 0.0),
                                   np.hypot(0.25 * np.sqrt(2) * 1.0, 0.1)),
        "segment through the centre": (([-2, 0, 0], [2, 0, 0], 0.05), -0.55),
        "zero-length at the centre": (([0, 0, 0], [0, 0, 0], 0.0), -0.5),
        "on a face": (([0, -2, 0.5], [0, 2, 0.5], 0.0), 0.0),
    }
    for name, ((a, b, r), want) in cases.items():
        sep = sep_of(np.array(a, float), np.array(b, float), np.array(r), np.zeros(3), unit, h)
        assert float(sep.distance) == pytest.approx(want, abs=1e-12), name


def corners():
    """Degenerate pairs: every value and gradient must be finite."""
    eye = np.eye(3)
    h = np.array([0.3, 0.2, 0.1])
    return {
        "zero-length capsule": (np.zeros(3) + 0.5, np.zeros(3) + 0.5, 0.1, h),
        "coincident centres": (np.zeros(3), np.zeros(3), 0.0, h),
        "point box": (np.array([0.1, 0, 0]), np.array([0.4, 0.1, 0]), 0.05, np.zeros(3)),
        "flat box": (np.array([0.0, 0, 0.2]), np.array([0.0, 0, -0.2]), 0.01,
                     np.array([0.3, 0.3, 0.0])),
        "on an edge": (np.array([-1.0, 0.2, 0.1]), np.array([1.0, 0.2, 0.1]), 0.0, h),
        "through a corner": (np.array([0.0, -0.1, -0.2]), np.array([0.6, 0.5, 0.4]), 0.0, h),
        "touching a face": (np.array([0.0, 0.0, 0.2]), np.array([0.1, 0.0, 0.2]), 0.1, h),
        "parallel to an axis inside": (np.array([0.0, 0.0, -0.05]), np.array([0.0, 0.0, 0.05]),
                                       0.0, h),
    }, eye


@pytest.mark.default_codegen
@pytest.mark.parametrize("name", list(corners()[0]))
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_finite_at_corners(name, dtype):
    cases, eye = corners()
    a, b, r, h = (np.asarray(v, dtype) for v in cases[name])

    def total(a, b, r, c, h):
        s = B.capsule_box_separation(jaxdmp.Capsule(a, b, r), B.Box(c, jnp.asarray(eye, dtype),
                                                                     h))
        return s.distance + jnp.sum(s.point_x) + jnp.sum(s.point_y) + jnp.sum(s.normal)

    args = (a, b, r, np.zeros(3, dtype), h)
    value = total(*args)
    grads = jax.grad(total, argnums=(0, 1, 2, 3, 4))(*args)
    assert np.isfinite(value) and all(np.all(np.isfinite(g)) for g in grads), name
    assert value.dtype == dtype


def test_gradients_match_central_differences():
    """Generic pairs, apart and penetrating, w.r.t. the capsule, the box centre and its
    half extents (check_grads: forward and reverse, float64)."""
    rng = np.random.default_rng(3)
    a, b, r, c, rot, h = random_pairs(24, rng)

    def dist(a, b, r, c, h):
        return B.capsule_box_separation(jaxdmp.Capsule(a, b, r), B.Box(c, rot, h)).distance

    check_grads(dist, (a, b, r, c, h), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-5,
                rtol=1e-5)


def test_broadcasting_and_validation():
    caps = jaxdmp.Capsule(np.zeros((4, 1, 3)), np.ones((4, 1, 3)), np.full((4, 1), 0.1))
    boxes = B.box(np.zeros((5, 3)) + [2.0, 0, 0], np.full((5, 3), 0.2))
    assert B.capsule_box_separation(caps, boxes).distance.shape == (4, 5)
    with pytest.raises(ValueError, match="half_extents"):
        B.box(np.zeros(3), np.array([0.1, -0.1, 0.1]))
    with pytest.raises(ValueError, match="rotation"):
        B.box(np.zeros(3), np.ones(3), np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="center"):
        B.box(np.array([0.0, np.nan, 0.0]), np.ones(3))
    with pytest.raises(TypeError, match="box"):
        B.capsule_box_separation(caps, "box")


def test_sorting_network_sorts_every_input():
    """The 0-1 principle: a comparator network that sorts all 2^8 binary inputs sorts every
    input; and random keys against NumPy's sort."""
    import itertools

    bins = np.array(list(itertools.product([0.0, 1.0], repeat=8)))
    np.testing.assert_array_equal(B._sort8(jnp.asarray(bins)), np.sort(bins, -1))
    keys = RNG.normal(size=(500, 8))
    np.testing.assert_array_equal(B._sort8(jnp.asarray(keys)), np.sort(keys, -1))
