"""Superquadrics (ellipsoids, rounded boxes) as obstacles: the superquadric block of
`jaxdmp.obstacles`, the monitor, the steering field, the push and the safety layer's rows, the
clearance metrics and the tuning loss, the Monitor / Controller buffers.

References: coal's capsule-ellipsoid, capsule-box and capsule-sphere distances (the monitor's
per-link nearest obstacle and every pair, and the judge of contact for the avoidance claims,
on the forward kinematics' link capsules at every step); the sphere path itself for an
ellipsoid with equal semi-axes (it is that sphere: the field, the push, the safety layer's
rows and the point DMP must then give the sphere scene's trajectory, and the sphere path is
checked against coal and NumPy elsewhere); NumPy for a point's distance to a sphere; central
differences for the gradient; the batched rollout for the Controller; JAX's compilation
cache for "no recompile". float64 (conftest).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdmp
from jaxdmp.boxes import box
from jaxdmp.superquadrics import Superquadric, ellipsoid, superquadric

coal = pytest.importorskip("coal")
from tests.test_box_obstacles import coal_sphere_distance  # noqa: E402
from tests.test_boxes import coal_distance as coal_box_distance  # noqa: E402
from tests.test_boxes import rotation  # noqa: E402
from tests.test_superquadrics import coal_distance as coal_ellipsoid_distance  # noqa: E402

Q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0])
DT = 0.01
# The solver against coal's GJK, float64 (tests/test_superquadrics: 3.6e-9). Coal is the looser
# of the two: at one q of the safety layer's reach it is 1.38e-7 below the true distance, which a
# brute-force minimisation over the ellipsoid's surface and the segment (scipy Nelder-Mead, 27
# starts) puts within 4e-17 of ours; which q it meets depends on XLA:CPU's vector ISA (AVX-512
# vs AVX2 code moves the trajectory at rounding level).
TOL = 3e-7


def link_ellipsoid_distances(arm, q, sq: Superquadric):
    """(T, L, S) coal distances of the arm's link capsules at q (T, dof) to ellipsoids."""
    caps = arm.kinematics(np.asarray(q)).capsules
    a, b, r = (np.asarray(v) for v in (caps.a, caps.b, caps.radius))
    c, rot, h = (np.asarray(v) for v in (sq.center, sq.rotation, sq.semi_axes))
    return np.array([[[coal_ellipsoid_distance(a[t, i], b[t, i], r[t, i], c[k], rot[k], h[k])
                       for k in range(c.shape[0])] for i in range(a.shape[1])]
                     for t in range(a.shape[0])])


@pytest.fixture(scope="module")
def arm():
    return jaxdmp.kinova_gen3_arm()


@pytest.fixture(scope="module")
def reach(arm):
    x0 = np.asarray(arm.kinematics(Q0).ee_pose[:3, 3])
    return x0, x0 + np.array([0.05, 0.4, -0.1])


def no_capsules():
    return jaxdmp.sphere(np.zeros((1, 3)), np.zeros(1))


# ------------------------------------------------------------------ the obstacle set


def test_obstacles_superquadric_block_pads_and_validates():
    sq = ellipsoid(np.array([[0.5, 0.0, 0.2], [0.0, 0.5, 0.3]]),
                   np.array([[0.1, 0.2, 0.05], [0.1, 0.1, 0.1]]))
    obs = jaxdmp.obstacles(superquadrics=sq, superquadric_capacity=4)
    assert obs.capacity == 0 and obs.superquadric_capacity == 4 and obs.box_capacity == 0
    np.testing.assert_array_equal(obs.superquadric_mask, [True, True, False, False])
    # Padding slots are valid shapes (unit spheres at the origin), masked out.
    np.testing.assert_array_equal(obs.superquadrics.semi_axes[2:], np.ones((2, 3)))
    np.testing.assert_array_equal(obs.superquadrics.exponents[2:], np.ones((2, 2)))
    mixed = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3)), np.ones(1) * 0.1),
                             boxes=box(np.zeros((1, 3)), np.ones((1, 3)) * 0.1),
                             superquadrics=sq, superquadric_mask=np.array([True, False]))
    assert (mixed.capacity, mixed.box_capacity, mixed.superquadric_capacity) == (1, 1, 2)
    with pytest.raises(ValueError, match="superquadric_mask, superquadric_capacity: given "
                                         "without superquadrics"):
        jaxdmp.obstacles(no_capsules(), superquadric_capacity=2)
    with pytest.raises(ValueError, match="superquadric_capacity: 1 is below the 2"):
        jaxdmp.obstacles(superquadrics=sq, superquadric_capacity=1)
    with pytest.raises(ValueError, match="need a superquadric axis"):
        jaxdmp.obstacles(superquadrics=ellipsoid(np.zeros(3), np.ones(3)))
    with pytest.raises(TypeError, match="expected a jaxdmp Superquadric"):
        jaxdmp.obstacles(superquadrics=box(np.zeros((1, 3)), np.ones((1, 3))))
    bad = Superquadric(sq.center, sq.rotation, sq.semi_axes.at[0, 1].set(-0.1), sq.exponents)
    with pytest.raises(ValueError, match="semi_axes: expected values > 0"):
        jaxdmp.obstacles(superquadrics=bad)
    bad = Superquadric(sq.center, sq.rotation, sq.semi_axes, sq.exponents.at[1, 0].set(2.0))
    with pytest.raises(ValueError, match=r"exponents: expected values in \(0, 2\)"):
        jaxdmp.obstacles(superquadrics=bad)
    bad = Superquadric(sq.center.at[0, 0].set(np.nan), sq.rotation, sq.semi_axes,
                       sq.exponents)
    with pytest.raises(ValueError, match="finite"):
        jaxdmp.obstacles(superquadrics=bad)
    with pytest.raises(ValueError, match="superquadric_mask"):
        jaxdmp.obstacles(superquadrics=sq, superquadric_mask=np.ones(3, bool))


# ------------------------------------------------------------------ the monitor


def test_monitor_nearest_and_all_pairs_against_coal(arm):
    """Per link the nearest of a sphere, a box and two rotated ellipsoids, its index (the
    capsules, the boxes, then the superquadrics) and every pair: coal's distances, on
    separated pairs (float64)."""
    rng = np.random.default_rng(5)
    sph_c, sph_r = np.array([[0.1, 0.35, 0.9]]), np.array([0.06])
    b_c, b_rot, b_h = np.array([0.2, -0.45, 0.4]), rotation(rng), np.array([0.04, 0.2, 0.1])
    e_c = np.array([[0.55, 0.1, 0.45], [-0.3, 0.25, 0.7]])
    e_rot = np.stack([rotation(rng) for _ in range(2)])
    e_h = np.array([[0.12, 0.05, 0.03], [0.1, 0.15, 0.08]])
    obs = jaxdmp.obstacles(jaxdmp.sphere(sph_c, sph_r), boxes=box(b_c[None], b_h[None],
                                                                  b_rot[None]),
                           superquadrics=ellipsoid(e_c, e_h, e_rot), superquadric_capacity=3)
    qs = Q0 + rng.normal(0, 0.35, (6, 7))
    res = jaxdmp.monitor(arm, qs[:, None], obs, config=jaxdmp.MonitorConfig(all_pairs=True))
    caps = arm.kinematics(qs).capsules
    a, b, r = (np.asarray(v) for v in (caps.a, caps.b, caps.radius))
    n_checked = 0
    for t in range(qs.shape[0]):
        for i in range(a.shape[1]):
            ref = [coal_sphere_distance(a[t, i], b[t, i], r[t, i], sph_c[0], sph_r[0]),
                   coal_box_distance(a[t, i], b[t, i], r[t, i], b_c, b_rot, b_h)]
            ref += [coal_ellipsoid_distance(a[t, i], b[t, i], r[t, i], e_c[k], e_rot[k],
                                            e_h[k]) for k in range(2)]
            got = np.asarray(res.all_obstacles.distance[t, 0, i])
            assert got.shape == (5,) and got[4] == jaxdmp.geometry.NO_CONTACT  # padded slot
            if min(ref) <= 1e-6:
                continue  # coal's penetration depth is another quantity (test_superquadrics)
            n_checked += 1
            np.testing.assert_allclose(got[:4], ref, rtol=0, atol=TOL)
            assert int(res.obstacle.index[t, 0, i]) == int(np.argmin(ref))
            sep = res.obstacle.separation
            np.testing.assert_allclose(float(sep.distance[t, 0, i]), min(ref), rtol=0,
                                       atol=TOL)
            np.testing.assert_allclose(np.linalg.norm(sep.point_y[t, 0, i]
                                                      - sep.point_x[t, 0, i]), min(ref),
                                       rtol=0, atol=1e-6)
    assert n_checked > 30
    assert set(np.unique(np.asarray(res.obstacle.index))) >= {2, 3}  # ellipsoids were nearest


def test_monitor_superquadric_buffer_never_recompiles_within_capacity(arm):
    mon = jaxdmp.Monitor(arm, capacity=1, superquadric_capacity=2, dtype=np.float64)
    mon.update_pose(Q0)
    h = mon.add_superquadric([0.55, 0.0, 0.4], [0.1, 0.1, 0.05])
    d1 = mon.distance_to_objects()
    size = mon._distances_fn._cache_size()
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    mon.move_superquadric(h, [0.6, 0.1, 0.45], rot)
    h2 = mon.add_superquadric([0.0, 0.5, 0.5], [0.05, 0.08, 0.3])
    mon.remove_superquadric(h)
    d2 = mon.distance_to_objects()
    assert mon._distances_fn._cache_size() == size
    caps = arm.kinematics(Q0).capsules
    a, b, r = (np.asarray(v) for v in (caps.a, caps.b, caps.radius))
    ref = np.array([coal_ellipsoid_distance(a[i], b[i], r[i], np.array([0.0, 0.5, 0.5]),
                                            np.eye(3), np.array([0.05, 0.08, 0.3]))
                    for i in range(a.shape[0])])
    np.testing.assert_allclose(d2[0], ref, rtol=0, atol=TOL)
    assert not np.allclose(d1, d2)
    assert h2 == 1
    h3 = mon.add_superquadric([0.3, 0.3, 0.3], [0.01, 0.01, 0.01], (0.3, 0.5))  # reuses h
    assert h3 == h and mon.superquadric_capacity == 2
    mon.add_superquadric([0.3, -0.3, 0.3], [0.01, 0.01, 0.01])  # full: the block doubles
    assert mon.superquadric_capacity == 4 and mon.box_capacity == 0
    with pytest.raises(KeyError, match="no superquadric with handle 7"):
        mon.move_superquadric(7, [0, 0, 0])
    with pytest.raises(ValueError, match="semi_axes: expected values > 0"):
        mon.add_superquadric([0, 0, 0], [0.1, 0.0, 0.1])
    with pytest.raises(ValueError, match=r"exponents: expected values in \(0, 2\)"):
        mon.add_superquadric([0, 0, 0], [0.1, 0.1, 0.1], (0.0, 1.0))
    with pytest.raises(ValueError, match="rotation matrix"):
        mon.add_superquadric([0, 0, 0], [0.1, 0.1, 0.1], rotation=2 * np.eye(3))
    with pytest.raises(ValueError, match="finite"):
        mon.add_superquadric([0, np.inf, 0], [0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="add its superquadrics with add_superquadric"):
        mon.add_obstacles(jaxdmp.obstacles(no_capsules(), superquadrics=ellipsoid(
            np.array([[0.5, 0.0, 0.2]]), np.array([[0.1, 0.1, 0.1]]))))


# ------------------------------------------------------------------ the closed loop


def spheres(reach):
    """Two spheres near the reach's straight path, and the same as ellipsoids with equal
    semi-axes (behind a masked-out capsule block: index = 1 + k)."""
    x0, goal = reach
    mid = 0.5 * (x0 + goal)
    c = np.array([mid + [0.03, 0.0, -0.02], mid + [-0.2, 0.1, 0.1]])
    r = np.array([0.06, 0.05])
    return jaxdmp.obstacles(jaxdmp.sphere(c, r)), jaxdmp.obstacles(
        no_capsules(), mask=np.zeros(1, bool),
        superquadrics=ellipsoid(c, np.stack([r] * 3, -1), np.stack(
            [rotation(np.random.default_rng(k)) for k in range(2)])))


@pytest.mark.parametrize("avoidance", ["push", "safe"])
def test_round_ellipsoid_reproduces_the_sphere_scene(arm, reach, avoidance):
    """The field, the nearest link-solid pairs and their rows are the sphere path's: an
    ellipsoid with equal semi-axes (any rotation) gives the sphere scene's trajectory, to the
    solver's accuracy."""
    x0, goal = reach
    as_spheres, as_ellipsoids = spheres(reach)
    dmp = jaxdmp.dmp_params(dtype=np.float64)
    g = jaxdmp.gains(gamma=500.0, dtype=np.float64)
    cfg = jaxdmp.ControlConfig(avoidance=avoidance, qp_iterations=30)
    t1, t2 = (jaxdmp.rollout(dmp, g, jaxdmp.scenario(Q0[None], goal[None], obs), 90, DT,
                             arm=arm, config=cfg) for obs in (as_spheres, as_ellipsoids))
    np.testing.assert_allclose(t2.q, t1.q, rtol=0, atol=1e-7)
    np.testing.assert_allclose(t2.clearance, t1.clearance, rtol=0, atol=1e-8)
    np.testing.assert_allclose(t2.field, t1.field, rtol=0, atol=1e-5)
    assert float(np.max(np.abs(t1.field))) > 1.0  # the field acted
    assert float(np.min(t1.clearance)) < 0.1  # the spheres were near
    np.testing.assert_array_equal(np.asarray(t2.nearest_obstacle),
                                  np.asarray(t1.nearest_obstacle) + 1)


def test_round_ellipsoid_reproduces_the_sphere_scene_point_dmp(reach):
    x0, goal = reach
    as_spheres, as_ellipsoids = spheres(reach)
    dmp = jaxdmp.dmp_params(dtype=np.float64)
    g = jaxdmp.gains(gamma=500.0, dtype=np.float64)
    t1, t2 = (jaxdmp.rollout(dmp, g, jaxdmp.scenario(x0, goal, obs), 200, 0.005)
              for obs in (as_spheres, as_ellipsoids))
    np.testing.assert_allclose(t2.x, t1.x, rtol=0, atol=1e-8)
    np.testing.assert_allclose(t2.clearance, t1.clearance, rtol=0, atol=1e-8)
    assert float(np.max(np.abs(t1.field))) > 1.0


@pytest.fixture(scope="module")
def slab(reach):
    """A flat ellipsoid (semi-axes 9 x 2.5 x 13 cm) across the reach; coal judges contact."""
    x0, goal = reach
    return ellipsoid((0.5 * (x0 + goal) + [0.0, 0.0, -0.05])[None],
                     np.array([[0.09, 0.025, 0.13]]))


def test_safety_layer_keeps_every_link_off_an_ellipsoid(arm, reach, slab):
    x0, goal = reach
    dmp = jaxdmp.dmp_params(dtype=np.float64)
    g = jaxdmp.gains(dtype=np.float64)
    sc = jaxdmp.scenario(Q0[None], goal[None], jaxdmp.obstacles(
        no_capsules(), mask=np.zeros(1, bool), superquadrics=slab))
    out = {}
    for av in ("ee", "safe"):
        tr = jaxdmp.rollout(dmp, g, sc, 120, DT, arm=arm,
                            config=jaxdmp.ControlConfig(avoidance=av))
        d = link_ellipsoid_distances(arm, tr.q[:, 0], slab)
        out[av] = d.min()
        # The trajectory's clearance (at the q each step starts from) is coal's, every link
        # (where apart: in contact coal's EPA depth is another quantity).
        ref = d[:-1].min(axis=(1, 2))
        apart = ref > 1e-6
        assert apart.sum() > 20
        np.testing.assert_allclose(np.asarray(tr.clearance[1:, 0])[apart], ref[apart],
                                   rtol=0, atol=TOL)
        # The per-link metric too (the minimum over the steps; links that stayed apart).
        lc = jaxdmp.metrics.link_clearance(arm, tr, sc, DT)
        ref_links = d.min(axis=0)[:, 0]
        kept = ref_links > 1e-6
        assert kept.sum() >= 5
        np.testing.assert_allclose(np.asarray(lc.min_distance)[0, kept, 1], ref_links[kept],
                                   rtol=0, atol=TOL)
    assert out["ee"] < -0.02  # the end effector alone goes through the ellipsoid
    assert out["safe"] >= g.d_safe - 0.003  # every link holds d_safe (to a step's motion)


def test_controller_with_a_superquadric_equals_rollout(arm, reach, slab):
    x0, goal = reach
    dmp = jaxdmp.dmp_params(dtype=np.float64)
    g = jaxdmp.gains(dtype=np.float64)
    steps = 40
    sc = jaxdmp.scenario(Q0[None], goal[None], jaxdmp.obstacles(
        no_capsules(), mask=np.zeros(1, bool), superquadrics=slab, superquadric_capacity=2))
    tr = jaxdmp.rollout(dmp, g, sc, steps, DT, arm=arm,
                        config=jaxdmp.ControlConfig(remat=False))
    ctl = jaxdmp.Controller(arm, dmp, g, capacity=1, superquadric_capacity=2,
                            dtype=np.float64, dt=DT)
    far = ctl.add_superquadric([3.0, 3.0, 3.0], [0.1, 0.1, 0.1], (0.5, 0.5))
    ctl.add_superquadric(np.asarray(slab.center[0]), np.asarray(slab.semi_axes[0]))
    ctl.remove_superquadric(far)  # a free slot, as the scenario's padding
    ctl.reset(Q0, goal)
    q = Q0
    for i in range(steps):
        cmd = ctl.step(q)
        q = cmd.q_target
        np.testing.assert_allclose(cmd.q_target, tr.q[i, 0], rtol=0, atol=1e-9)
    assert ctl._fn._cache_size() == 1
    moved = jnp.asarray(slab.center[0]) + jnp.asarray([0.0, 0.0, 0.03])
    ctl.move_superquadric(1, np.asarray(moved))
    cmd = ctl.step(q)
    assert ctl._fn._cache_size() == 1  # moving a superquadric does not recompile
    # The command's distances (at the measured q) are coal's against the moved ellipsoid.
    d = link_ellipsoid_distances(arm, q[None], Superquadric(
        moved[None], slab.rotation, slab.semi_axes, slab.exponents))[0, :, 0]
    np.testing.assert_allclose(cmd.distances.obstacle_distance, d, rtol=0, atol=TOL)
    assert float(np.min(tr.clearance)) < 0.1


def test_gradient_through_a_superquadric_scene_is_finite_and_matches_differences(arm, reach):
    """d loss / d log gamma through the push beside a rounded box (exponents 0.5): central
    differences (the kernel's derivative is the envelope theorem's, the solve stopped)."""
    x0, goal = reach
    dmp = jaxdmp.dmp_params(dtype=np.float64)
    rounded = superquadric((0.5 * (x0 + goal) + [0.14, 0.0, -0.05])[None],
                           np.array([[0.08, 0.03, 0.12]]), np.array([[0.5, 0.5]]))
    sc = jaxdmp.scenario(Q0[None], goal[None], jaxdmp.obstacles(
        no_capsules(), mask=np.zeros(1, bool), superquadrics=rounded))
    cfg = jaxdmp.ControlConfig(avoidance="push")

    def loss(log_gamma):
        g = jaxdmp.gains(gamma=jnp.exp(log_gamma), repulsion=3.0, dtype=np.float64)
        tr = jaxdmp.rollout(dmp, g, sc, 60, DT, arm=arm, config=cfg)
        return jnp.sum(jax.nn.softplus((0.05 - tr.clearance) / 0.01)) + jnp.sum(
            (tr.x[-1] - goal) ** 2), jnp.min(tr.clearance)

    lg = np.log(300.0)
    (val, clear), grad = jax.jit(jax.value_and_grad(loss, has_aux=True))(lg)
    assert np.isfinite(val) and np.isfinite(grad) and grad != 0.0
    assert 0.0 < float(clear) < 0.05  # near the solid, never in it
    f = jax.jit(lambda v: loss(v)[0])
    eps = 1e-5
    fd = (f(lg + eps) - f(lg - eps)) / (2 * eps)
    np.testing.assert_allclose(grad, fd, rtol=1e-5)


def test_end_effector_clearance_of_the_loss_counts_superquadrics(reach):
    """`LossWeights(ee_only=True)` measures the end-effector point against the superquadrics
    (a round one: NumPy's |x - c| - r)."""
    from jaxdmp.tuning import _ee_clearance

    x0, goal = reach
    c = 0.5 * (x0 + goal) + np.array([0.0, 0.0, -0.03])
    sc = jaxdmp.scenario(x0, goal, jaxdmp.obstacles(
        jaxdmp.sphere(np.array([[3.0, 0.0, 0.0]]), np.array([0.1])),
        superquadrics=ellipsoid(c[None], np.full((1, 3), 0.05)), superquadric_capacity=2))
    tr = jaxdmp.rollout(jaxdmp.dmp_params(dtype=np.float64), jaxdmp.gains(
        dtype=np.float64), sc, 150, 0.005)
    x = np.asarray(tr.x)
    ref = np.minimum(np.linalg.norm(x - c, axis=-1) - 0.05,
                     np.linalg.norm(x - [3.0, 0.0, 0.0], axis=-1) - 0.1)
    assert ref.min() < 0.02  # the point passes close to the ellipsoid
    np.testing.assert_allclose(_ee_clearance(tr, sc, 0.005, 0), ref, rtol=0, atol=1e-8)


def test_float32_obstacle_solve_against_float64():
    """The obstacles' float32 superquadric solve (`solids.ITERATIONS`, 12 golden steps) and
    its 8-step selection against the float64 36-step value on random pairs: apart within
    5e-5 m (selection 3e-3 m), and never above it by more than float32 rounding (a lower
    bound errs towards contact)."""
    from jaxdmp import solids
    from tests.test_superquadrics import random_pairs

    rng = np.random.default_rng(2)
    sets = [random_pairs(300, rng, e) for e in ((1.0, 1.0), (0.5, 0.5), (1.5, 0.7))]
    a, b, r, c, rot, h, e = (np.concatenate([s[i] for s in sets]) for i in range(7))
    ref = np.asarray(jaxdmp.superquadrics.capsule_superquadric_separation(
        jaxdmp.Capsule(a, b, r), superquadric(c, h, e, rot), iterations=36).distance)
    f32 = [jnp.asarray(v, jnp.float32) for v in (a, b, r, c, rot, h, e)]
    full = np.asarray(jax.jit(solids.SUPERQUADRIC.separation)(*f32).distance, np.float64)
    select = np.asarray(jax.jit(solids.SUPERQUADRIC.selection)(*f32), np.float64)
    apart = ref > 0
    assert apart.sum() > 300
    assert np.max(np.abs(full - ref)[apart]) < 5e-5
    assert np.max(np.abs(select - ref)[apart]) < 3e-3
    assert np.max((full - ref)[apart]) < 1e-6
    assert np.all(np.isfinite(full)) and np.all(np.isfinite(select))


def test_moving_superquadric_drift_equals_the_moving_sphere(arm, reach):
    """A round ellipsoid moving along a trajectory (`rollout(obstacle_traj=...)`) gives the
    moving sphere's trajectory: the safety layer's drift n . v counts the solid's centre
    velocity as it counts the capsule's (forward differences of the trajectory); and the
    Controller, told the ellipsoid's position and velocity each step, gives the rollout's."""
    x0, goal = reach
    steps = 40
    dmp = jaxdmp.dmp_params(dtype=np.float64)
    g = jaxdmp.gains(dtype=np.float64)
    mid = 0.5 * (x0 + goal)
    vel = np.array([0.0, -0.6, 0.0])
    centres = (mid + [0.0, 0.25, 0.0])[None] + DT * np.arange(steps)[:, None] * vel  # (T, 3)
    radius = 0.05
    sph = jaxdmp.Obstacles(jaxdmp.Capsule(centres[:, None], centres[:, None],
                                          np.full((steps, 1), radius)),
                           np.ones((steps, 1), bool), spheres=True)
    round_ = jaxdmp.Obstacles(
        jaxdmp.Capsule(np.zeros((steps, 1, 3)), np.zeros((steps, 1, 3)), np.zeros((steps, 1))),
        np.zeros((steps, 1), bool), spheres=True,
        superquadrics=Superquadric(centres[:, None], np.broadcast_to(np.eye(3), (steps, 1, 3, 3)),
                                   np.full((steps, 1, 3), radius), np.ones((steps, 1, 2))),
        superquadric_mask=np.ones((steps, 1), bool))
    cfg = jaxdmp.ControlConfig(remat=False)
    runs = []
    for traj in (sph, round_):
        sc = jaxdmp.scenario(Q0[None], goal[None], jax.tree.map(lambda v: v[0], traj))
        runs.append(jaxdmp.rollout(dmp, g, sc, steps, DT, arm=arm, config=cfg,
                                   obstacle_traj=traj))
    t_sph, t_sq = runs
    np.testing.assert_allclose(t_sq.q, t_sph.q, rtol=0, atol=1e-7)
    assert float(np.min(t_sph.clearance)) < 0.1  # the sphere came near the links
    # The Controller with the moving ellipsoid (its centre and velocity set every step).
    ctl = jaxdmp.Controller(arm, dmp, g, capacity=1, superquadric_capacity=1,
                            dtype=np.float64, dt=DT)
    h = ctl.add_superquadric(centres[0], np.full(3, radius), velocity=vel)
    ctl.reset(Q0, goal)
    q = Q0
    for i in range(steps):
        ctl.move_superquadric(h, centres[i])
        q = ctl.step(q).q_target
        np.testing.assert_allclose(q, t_sq.q[i, 0], rtol=0, atol=1e-9)
    assert ctl._fn._cache_size() == 1
