"""Property tests (hypothesis) of the geometry and kinematics invariants over batch shapes.

Each property is checked against an independent reference in tests/oracles.py: capsule
distances by exact enumeration in extended precision, the Gen3 forward kinematics as a NumPy
product of the joint transforms of kinova_gen3.md's table. Everything runs in float64
(tests/conftest.py).

Speed and reproducibility: compile time dominates, so batch shapes come from a small fixed set
(each shape compiles once; the jitted entry points are reused across examples) while values
are drawn freely. Examples are derandomized (a fixed sequence, no example database), so a run
in CI sees exactly the examples seen here.
"""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import jaxdmp
from jaxdmp.geometry import NO_CONTACT, pairwise_separation
from jaxdmp.robots import kinova_gen3
from tests import oracles

PROPS = settings(max_examples=25, deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
TOL = 1e-9  # metres: float64 kernels against the extended-precision oracle

# ------------------------------------------------------------------------------ geometry

# Coordinates (m) from a coarse grid or anywhere in [-1, 1]: the grid makes coincident
# endpoints, parallel and collinear segments, touching and crossing shapes common.
GRID = (-1.0, -0.5, 0.0, 0.5, 1.0)
COORD = st.one_of(st.sampled_from(GRID), st.floats(-1.0, 1.0, allow_subnormal=False))
RADIUS = st.one_of(st.sampled_from((0.0, 0.25, 0.5)),
                   st.floats(0.0, 0.5, allow_subnormal=False))

# Batch shapes of x and y that broadcast (one compile each, both argument orders).
SEPARATION_SHAPES = (((3, 1), (1, 4)), ((), (2, 3)), ((2, 3), ()), ((4,), (4,)),
                     ((2, 1, 3), (3,)))
# (x lead, N), (y lead, M) of the set functions; x lead and y lead broadcast.
SET_SHAPES = (((2,), 3, (), 4), ((), 3, (2,), 5), ((2, 1), 2, (3,), 3))


@st.composite
def capsule_arrays(draw, shape):
    """(a (*shape, 3), b (*shape, 3), radius shape) with some zero-length capsules."""
    a = draw(hnp.arrays(np.float64, (*shape, 3), elements=COORD))
    b = draw(hnp.arrays(np.float64, (*shape, 3), elements=COORD))
    r = draw(hnp.arrays(np.float64, shape, elements=RADIUS))
    point = draw(hnp.arrays(np.bool_, shape))
    return a, np.where(point[..., None], a, b), r


def as_capsule(arrays):
    return jaxdmp.Capsule(*(jnp.asarray(v) for v in arrays))


def broadcast_pairs(x, y, shape):
    """The two capsule triples broadcast to `shape` and flattened: (n, 3), (n, 3), (n,) each."""
    out = []
    for a, b, r in (x, y):
        out.append((np.broadcast_to(a, (*shape, 3)).reshape(-1, 3),
                    np.broadcast_to(b, (*shape, 3)).reshape(-1, 3),
                    np.broadcast_to(r, shape).reshape(-1)))
    return out


def check_separation(sep, x, y, shape):
    """Separation `sep` of capsule triples x, y (NumPy) against the oracle, per element:
    the broadcast shape, the distance, witness points on the two surfaces, point_y - point_x
    = distance * normal with a unit normal, all finite."""
    d = np.asarray(sep.distance)
    px, py, n = (np.asarray(v) for v in (sep.point_x, sep.point_y, sep.normal))
    assert d.shape == shape and px.shape == py.shape == n.shape == (*shape, 3)
    assert all(np.all(np.isfinite(v)) for v in (d, px, py, n))
    (a1, b1, r1), (a2, b2, r2) = broadcast_pairs(x, y, shape)
    np.testing.assert_allclose(d.reshape(-1), oracles.capsule_distances(a1, b1, r1, a2, b2, r2),
                               rtol=0, atol=TOL)
    px, py, n = px.reshape(-1, 3), py.reshape(-1, 3), n.reshape(-1, 3)
    # A witness point lies on its capsule's surface: at its radius from the segment.
    on_x = [float(oracles.point_segment(p, a, b)[1]) for p, a, b in zip(px, a1, b1)]
    on_y = [float(oracles.point_segment(p, a, b)[1]) for p, a, b in zip(py, a2, b2)]
    np.testing.assert_allclose(on_x, r1, rtol=0, atol=TOL)
    np.testing.assert_allclose(on_y, r2, rtol=0, atol=TOL)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(py - px, d.reshape(-1, 1) * n, rtol=0, atol=TOL)
    return d


@st.composite
def separation_case(draw):
    sx, sy = draw(st.sampled_from(SEPARATION_SHAPES))
    return sx, sy, draw(capsule_arrays(sx)), draw(capsule_arrays(sy))


@PROPS
@given(separation_case(),
       hnp.arrays(np.float64, 3, elements=st.floats(-np.pi, np.pi)),
       hnp.arrays(np.float64, 3, elements=st.floats(-5.0, 5.0)))
def test_separation_broadcasts_matches_oracle_symmetric_and_rigid_invariant(case, euler, shift):
    sx, sy, x, y = case
    shape = np.broadcast_shapes(sx, sy)
    d = check_separation(jaxdmp.separation(as_capsule(x), as_capsule(y)), x, y, shape)
    # Swapping the arguments: the same distances (and the witness checks, roles swapped).
    d_swap = check_separation(jaxdmp.separation(as_capsule(y), as_capsule(x)), y, x, shape)
    np.testing.assert_allclose(d_swap, d, rtol=0, atol=TOL)
    # A rigid motion of both shapes leaves every distance as it was (z-x-z Euler angles:
    # every rotation).
    rot = (oracles.rz(euler[0]) @ oracles.rx(euler[1]) @ oracles.rz(euler[2]))[:3, :3]
    moved = [(a @ rot.T + shift, b @ rot.T + shift, r) for a, b, r in (x, y)]
    d_moved = check_separation(jaxdmp.separation(*map(as_capsule, moved)), *moved, shape)
    np.testing.assert_allclose(d_moved, d, rtol=0, atol=TOL)


def test_spheres_are_zero_length_capsules():
    # `sphere` against the oracle's capsule with a == b, broadcast (3, 1) x (1, 4).
    rng = np.random.default_rng(3)
    c1, c2 = rng.uniform(-1, 1, (3, 1, 3)), rng.uniform(-1, 1, (1, 4, 3))
    r1, r2 = rng.uniform(0, 0.5, (3, 1)), rng.uniform(0, 0.5, (1, 4))
    sep = jaxdmp.separation(jaxdmp.sphere(c1, r1), jaxdmp.sphere(c2, r2))
    d = check_separation(sep, (c1, c1, r1), (c2, c2, r2), (3, 4))
    # Two spheres: |c1 - c2| - r1 - r2, by hand.
    np.testing.assert_allclose(d, np.linalg.norm(c1 - c2, axis=-1) - r1 - r2, atol=1e-12)


# Pair constructions (per element of a (2, 6) batch, one of each in every row): the corners
# where kernels break.
GENERAL, COINCIDENT, PARALLEL, TOUCHING, CROSSING, ON_AXIS = range(6)
KINDS = np.broadcast_to(np.arange(6), (2, 6))


def degenerate_pairs(x, y, s, lam):
    """y rebuilt from x (all (2, 6) batches) per `KINDS`: GENERAL keeps y, moved 3 m along
    the world x axis; COINCIDENT y = x; PARALLEL y = x's axis scaled by lam (maybe reversed),
    offset by y's own a; TOUCHING y's segment starts at distance r1 + r2 from x's axis point
    at s, perpendicular to that axis, and points away; CROSSING y's axis passes through that
    axis point; ON_AXIS y is a point on x's axis."""
    (a1, b1, r1), (a2, b2, r2) = x, y
    d1 = b1 - a1
    p = a1 + s[..., None] * d1
    # A unit perpendicular of d1 (any unit vector for a zero-length x).
    perp = np.cross(d1, np.array([0.3, -0.5, 0.8]))
    norm = np.linalg.norm(perp, axis=-1, keepdims=True)
    perp = np.where(norm > 1e-6, perp / np.maximum(norm, 1e-300), np.array([0.0, 0.0, 1.0]))
    k = KINDS[..., None]
    ya = np.select([k == GENERAL, k == COINCIDENT, k == PARALLEL, k == TOUCHING,
                    k == CROSSING, k == ON_AXIS],
                   [a2 + [3.0, 0.0, 0.0], a1, a2, p + (r1 + r2)[..., None] * perp,
                    p - (b2 - a2), p])
    yb = np.select([k == GENERAL, k == COINCIDENT, k == PARALLEL, k == TOUCHING,
                    k == CROSSING, k == ON_AXIS],
                   [b2 + [3.0, 0.0, 0.0], b1, a2 + lam[..., None] * d1, ya + 0.3 * perp,
                    p + (b2 - a2), p])
    yr = np.where(KINDS == COINCIDENT, r1, r2)
    return ya, yb, yr


def _loss(x, y, w):
    """A scalar of every output of the separation, so that all their gradients are read."""
    sep = jaxdmp.separation(x, y)
    return (jnp.sum(sep.distance) + jnp.sum(w[0] * sep.point_x) + jnp.sum(w[1] * sep.point_y)
            + jnp.sum(w[2] * sep.normal))


_grad_all = jax.jit(jax.grad(_loss, argnums=(0, 1)))
_grad_distance = jax.jit(jax.grad(lambda x, y: jnp.sum(jaxdmp.separation(x, y).distance),
                                  argnums=(0, 1)))


def oracle_gradient(x, y, h=1e-6):
    """Differences of the oracle distance in each of the 14 inputs of every pair of the
    (2, 6) batches x, y: (central, forward, backward), each a list of arrays shaped like
    (a1, b1, r1, a2, b2, r2), and the distance between the axes (2, 6)."""
    fields = [np.array(v, np.float64).reshape(KINDS.size, -1) for v in (*x, *y)]

    def dist(k):
        a1, b1, r1, a2, b2, r2 = (f[k] for f in fields)
        return oracles.capsule_distance(a1, b1, r1[0], a2, b2, r2[0])

    central, fwd, bwd = ([np.zeros_like(f) for f in fields] for _ in range(3))
    a1, b1, _, a2, b2, _ = fields
    gap = np.array([float(oracles.segment_segment(a1[k], b1[k], a2[k], b2[k])[0])
                    for k in range(KINDS.size)]).reshape(KINDS.shape)
    for k in range(KINDS.size):
        d0 = dist(k)
        for f, c, fw, bw in zip(fields, central, fwd, bwd):
            for j in range(f.shape[1]):
                v = f[k, j]
                f[k, j] = v + h
                dp = dist(k)
                f[k, j] = v - h
                dm = dist(k)
                f[k, j] = v
                c[k, j], fw[k, j], bw[k, j] = (dp - dm) / (2 * h), (dp - d0) / h, (d0 - dm) / h
    shapes = [np.shape(v) for v in (*x, *y)]
    return (*([g.reshape(sh) for g, sh in zip(o, shapes)] for o in (central, fwd, bwd)), gap)


def test_degenerate_pairs_finite_values_and_gradients():
    compared = []

    @PROPS
    @given(capsule_arrays((2, 6)), capsule_arrays((2, 6)),
           hnp.arrays(np.float64, (2, 6), elements=st.floats(0.0, 1.0)),
           hnp.arrays(np.float64, (2, 6), elements=st.sampled_from((1.0, -1.0, 0.5, -2.0))),
           hnp.arrays(np.float64, (3, 2, 6, 3), elements=st.floats(-1.0, 1.0)))
    def run(x, y, s, lam, w):
        y = degenerate_pairs(x, y, s, lam)
        d = check_separation(jaxdmp.separation(as_capsule(x), as_capsule(y)), x, y, (2, 6))
        # Coincident and crossing pairs overlap by the sum of their radii.
        for kind in (COINCIDENT, CROSSING, ON_AXIS):
            np.testing.assert_allclose(d[KINDS == kind], -(x[2] + y[2])[KINDS == kind],
                                       atol=TOL)
        np.testing.assert_allclose(d[KINDS == TOUCHING], 0.0, atol=TOL)
        gx, gy = _grad_all(as_capsule(x), as_capsule(y), jnp.asarray(w))
        grads = [np.asarray(g) for g in (gx.a, gx.b, gx.radius, gy.a, gy.b, gy.radius)]
        assert all(np.all(np.isfinite(g)) for g in grads)
        # The distance's partial derivatives against the oracle's central differences where
        # they exist: the one-sided differences agree (else several closest pairs pull
        # differently: a zero-length or a parallel segment) and the axes do not meet (there
        # |gap| is a cone, and any subgradient will do; the kernel takes its fallback normal).
        gx, gy = _grad_distance(as_capsule(x), as_capsule(y))
        grads = [np.asarray(g) for g in (gx.a, gx.b, gx.radius, gy.a, gy.b, gy.radius)]
        central, fwd, bwd, gap = oracle_gradient(x, y)
        apart = gap > 1e-4
        for g, c, f, b in zip(grads, central, fwd, bwd):
            smooth = (np.abs(f - b) < 1e-5) & apart.reshape(apart.shape + (1,) * (g.ndim - 2))
            np.testing.assert_allclose(g[smooth], c[smooth], rtol=0, atol=1e-5)
            compared.append(int(np.sum(smooth)))

    run()
    # Not vacuous: on average over the 25 examples, more than two pairs' worth (2 x 14) of
    # derivatives per example were smooth and compared (the general and touching pairs are,
    # but where a segment has zero length).
    assert sum(compared) > 25 * 2 * 14


@st.composite
def set_case(draw, spheres):
    lx, n, ly, m = draw(st.sampled_from(SET_SHAPES))
    x = draw(capsule_arrays((*lx, n)))
    y = draw(capsule_arrays((*ly, m)))
    if spheres:
        y = (y[0], y[0], y[2])
    lead = np.broadcast_shapes(lx, ly)
    mask = draw(hnp.arrays(np.bool_, (*lead, n, m)))
    return x, y, lead, n, m, mask


def all_pairs(x, y):
    """Capsule triples x (..., N), y (..., M) -> x (..., N, 1), y (..., 1, M)."""
    return ((x[0][..., :, None, :], x[1][..., :, None, :], x[2][..., :, None]),
            (y[0][..., None, :, :], y[1][..., None, :, :], y[2][..., None, :]))


@PROPS
@given(set_case(spheres=False))
def test_pairwise_separation_matches_oracle(case):
    x, y, lead, n, m, _ = case
    xe, ye = all_pairs(x, y)
    check_separation(pairwise_separation(as_capsule(x), as_capsule(y)), xe, ye, (*lead, n, m))


def check_nearest(res, x, y, lead, n, m, mask):
    """`nearest` against the oracle's all-pairs distances: per x capsule the minimum over the
    valid y, NO_CONTACT where none is; the index names a valid pair at that minimum."""
    shape = (*lead, n)
    xe, ye = all_pairs(x, y)
    (a1, b1, r1), (a2, b2, r2) = broadcast_pairs(xe, ye, (*shape, m))
    ref = oracles.capsule_distances(a1, b1, r1, a2, b2, r2).reshape(*shape, m)
    ref = np.where(mask, ref, np.inf)
    best = ref.min(axis=-1)
    index, valid = np.asarray(res.index), np.asarray(res.valid)
    assert index.shape == valid.shape == shape
    np.testing.assert_array_equal(valid, np.isfinite(best))
    d = np.asarray(res.separation.distance)
    np.testing.assert_allclose(d, np.where(valid, best, NO_CONTACT), rtol=0, atol=TOL)
    picked = np.take_along_axis(ref, index[..., None], axis=-1)[..., 0]
    np.testing.assert_allclose(picked[valid], best[valid], rtol=0, atol=TOL)
    # The winners' separations: the witness checks against the capsule that `index` names.
    ya, yb = (np.broadcast_to(v, (*shape, m, 3)) for v in ye[:2])
    yr = np.broadcast_to(ye[2], (*shape, m))
    win = (np.take_along_axis(ya, index[..., None, None], axis=-2)[..., 0, :],
           np.take_along_axis(yb, index[..., None, None], axis=-2)[..., 0, :],
           np.take_along_axis(yr, index[..., None], axis=-1)[..., 0])
    xs = (np.broadcast_to(x[0], (*shape, 3)), np.broadcast_to(x[1], (*shape, 3)),
          np.broadcast_to(x[2], shape))
    sep = jax.tree.map(lambda v: np.asarray(v)[valid], res.separation)
    check_separation(sep, tuple(v[valid] for v in xs), tuple(v[valid] for v in win),
                     (int(valid.sum()),))


@PROPS
@given(st.one_of(set_case(spheres=False), set_case(spheres=True)))
def test_nearest_matches_oracle(case):
    x, y, lead, n, m, mask = case
    res = jaxdmp.nearest(as_capsule(x), as_capsule(y), mask)
    check_nearest(res, x, y, lead, n, m, mask)


# ---------------------------------------------------------------------------- kinematics

Q_SHAPES = ((), (4,), (2, 3))
ANGLE = st.floats(-2 * np.pi, 2 * np.pi)


def q_arrays():
    return st.sampled_from(Q_SHAPES).flatmap(
        lambda s: hnp.arrays(np.float64, (*s, 7), elements=ANGLE))


CHAIN = kinova_gen3()


def test_chain_joint_types_are_the_tables():
    movable = [t for t in CHAIN.joint_types if t != "fixed"]
    assert movable == [kind for _, _, kind in oracles.GEN3_TABLE[:-1]]


@PROPS
@given(q_arrays())
def test_forward_kinematics_matches_the_joint_table(q):
    poses = np.asarray(jaxdmp.forward_kinematics(CHAIN, q))
    assert poses.shape == (*q.shape[:-1], 9, 4, 4) and poses.dtype == np.float64
    np.testing.assert_allclose(poses, oracles.gen3_fk(q), rtol=0, atol=1e-12)
    rot = poses[..., :3, :3]
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3),
                               rot.shape), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(poses[..., 3, :], np.broadcast_to([0, 0, 0, 1.0],
                                                                     poses[..., 3, :].shape))


@PROPS
@given(q_arrays(), st.sampled_from(oracles.GEN3_CONTINUOUS),
       st.sampled_from((-2, -1, 1, 3)))
def test_forward_kinematics_periodic_in_continuous_joints(q, joint, turns):
    shifted = q.copy()
    shifted[..., joint] += 2 * np.pi * turns
    np.testing.assert_allclose(np.asarray(jaxdmp.forward_kinematics(CHAIN, shifted)),
                               np.asarray(jaxdmp.forward_kinematics(CHAIN, q)),
                               rtol=0, atol=1e-11)


def oracle_jacobian(q, frame, point, h=1e-6):
    """(..., 6, 7) from central differences of the oracle's FK: the linear velocity of
    `point` (in the frame's coordinates) and the angular velocity vee(dR R^T), world frame."""
    def world_point(t):
        return t[..., :3, :3] @ point + t[..., :3, 3]

    rot_t = np.swapaxes(oracles.gen3_fk(q)[..., frame, :3, :3], -1, -2)
    cols = []
    for j in range(7):
        step = np.zeros(7)
        step[j] = h
        tp, tm = (oracles.gen3_fk(q + sign * step)[..., frame, :, :] for sign in (1, -1))
        lin = (world_point(tp) - world_point(tm)) / (2 * h)
        w = (tp[..., :3, :3] - tm[..., :3, :3]) / (2 * h) @ rot_t
        ang = 0.5 * np.stack([w[..., 2, 1] - w[..., 1, 2], w[..., 0, 2] - w[..., 2, 0],
                              w[..., 1, 0] - w[..., 0, 1]], axis=-1)
        cols.append(np.concatenate([lin, ang], axis=-1))
    return np.stack(cols, axis=-1)


@PROPS
@given(q_arrays(), hnp.arrays(np.float64, 3, elements=st.floats(-0.2, 0.2)))
def test_jacobian_against_finite_differences_of_the_table(q, point):
    ee = np.asarray(jaxdmp.jacobian(CHAIN, q, "end_effector_link"))
    assert ee.shape == (*q.shape[:-1], 6, 7)
    np.testing.assert_allclose(ee, oracle_jacobian(q, 8, np.zeros(3)), rtol=0, atol=1e-8)
    # A point fixed in the forearm: joints 5-7 do not move it.
    fa = np.asarray(jaxdmp.jacobian(CHAIN, q, "forearm_link", point))
    np.testing.assert_allclose(fa, oracle_jacobian(q, 4, point), rtol=0, atol=1e-8)
    np.testing.assert_array_equal(fa[..., 4:], 0.0)
