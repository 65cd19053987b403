"""Oriented boxes as obstacles: the box block of `jaxdmp.obstacles`, the monitor, the steering
field, the push and the safety layer's rows, the Monitor / Controller buffers.

References: coal's capsule-box and capsule-sphere distances (the monitor's per-link nearest
obstacle and every pair); the capsule path itself for a box that is a segment (half extents
(L / 2, 0, 0) is the zero-radius capsule of length L: the field, the push, the safety layer's
rows and the point DMP must then give the capsule scene's trajectory, and the capsule path is
checked against coal and NumPy elsewhere); coal on the forward kinematics' link capsules for
the avoidance claims (every link, every step); the batched rollout for the Controller; JAX's
compilation cache for "no recompile". float64 (conftest).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdmp
from jaxdmp.boxes import Box, box

coal = pytest.importorskip("coal")
from tests.test_boxes import coal_distance, rotation  # noqa: E402

Q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0])
DT = 0.01


def coal_sphere_distance(a, b, r, c, rs):
    """coal's capsule-sphere distance (the capsule along z of its own frame)."""
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    length = np.linalg.norm(b - a)
    t1, t2 = coal.Transform3s(), coal.Transform3s()
    z = (b - a) / length
    x = np.cross(z, [1.0, 0, 0]) if abs(z[0]) < 0.9 else np.cross(z, [0, 1.0, 0])
    x /= np.linalg.norm(x)
    t1.setRotation(np.stack([x, np.cross(z, x), z], axis=1))
    t1.setTranslation(0.5 * (a + b))
    t2.setTranslation(c)
    return coal.distance(coal.Capsule(r, length), t1, coal.Sphere(rs), t2, req,
                         coal.DistanceResult())


def link_box_distances(arm, q, bx: Box):
    """(T, L, B) coal distances of the arm's link capsules at q (T, dof) to the boxes."""
    caps = arm.kinematics(np.asarray(q)).capsules
    a, b, r = (np.asarray(v) for v in (caps.a, caps.b, caps.radius))
    c, rot, h = (np.asarray(v) for v in (bx.center, bx.rotation, bx.half_extents))
    return np.array([[[coal_distance(a[t, i], b[t, i], r[t, i], c[k], rot[k], h[k])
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


def test_obstacles_box_block_pads_and_validates():
    bx = box(np.array([[0.5, 0.0, 0.3], [0.2, 0.4, 0.5]]), np.array([[0.2, 0.3, 0.02]] * 2))
    obs = jaxdmp.obstacles(boxes=bx, box_capacity=5)
    assert obs.capacity == 0 and obs.box_capacity == 5
    np.testing.assert_array_equal(obs.box_mask, [True, True, False, False, False])
    np.testing.assert_array_equal(np.asarray(obs.boxes.rotation[2:]), np.broadcast_to(
        np.eye(3), (3, 3, 3)))  # padding: unit rotations at the origin, zero extents
    np.testing.assert_array_equal(np.asarray(obs.boxes.half_extents[2:]), 0.0)
    both = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3)), np.ones(1) * 0.1), boxes=bx,
                            box_mask=np.array([True, False]))
    assert both.capacity == 1 and both.box_capacity == 2
    assert both.spheres  # the capsule block keeps its own kernels
    with pytest.raises(ValueError, match="box_mask, box_capacity: given without boxes"):
        jaxdmp.obstacles(no_capsules(), box_mask=np.ones(2, bool))
    with pytest.raises(TypeError, match="give capsules, boxes, superquadrics"):
        jaxdmp.obstacles()
    with pytest.raises(ValueError, match="box_capacity: 1 is below the 2 boxes"):
        jaxdmp.obstacles(boxes=bx, box_capacity=1)
    with pytest.raises(ValueError, match="need a box axis"):
        jaxdmp.obstacles(boxes=jax.tree.map(lambda v: v[0], bx))
    with pytest.raises(ValueError, match="half_extents: expected values >= 0"):
        jaxdmp.obstacles(boxes=Box(bx.center, bx.rotation, -bx.half_extents))
    with pytest.raises(ValueError, match="rotation matrix"):
        jaxdmp.obstacles(boxes=Box(bx.center, 2.0 * bx.rotation, bx.half_extents))
    with pytest.raises(ValueError, match="non-finite|finite"):
        jaxdmp.obstacles(boxes=Box(bx.center.at[0, 0].set(np.nan), bx.rotation,
                                   bx.half_extents))
    with pytest.raises(TypeError, match="expected a jaxdmp Box"):
        jaxdmp.obstacles(boxes=(bx.center, bx.half_extents))
    with pytest.raises(ValueError, match="box_mask"):
        jaxdmp.obstacles(boxes=bx, box_mask=np.ones(3, bool))


# ------------------------------------------------------------------ the monitor


def test_monitor_nearest_and_all_pairs_against_coal(arm):
    """Per link the nearest of a sphere and three rotated boxes, its index (the capsules,
    then the boxes) and every pair: coal's distances, on separated pairs (float64)."""
    rng = np.random.default_rng(11)
    centres = np.array([[0.55, 0.1, 0.45], [0.2, -0.45, 0.4], [-0.3, 0.25, 0.7]])
    rots = np.stack([rotation(rng) for _ in range(3)])
    half = np.array([[0.12, 0.05, 0.02], [0.04, 0.2, 0.1], [0.1, 0.1, 0.1]])
    bx = box(centres, half, rots)
    sph_c, sph_r = np.array([[0.1, 0.35, 0.9]]), np.array([0.06])
    qs = Q0 + rng.normal(0, 0.35, (6, 7))
    res = jaxdmp.monitor(arm, qs[:, None], jaxdmp.obstacles(
        jaxdmp.sphere(sph_c, sph_r), boxes=bx, box_capacity=4),
        config=jaxdmp.MonitorConfig(all_pairs=True))
    caps = arm.kinematics(qs).capsules
    a, b, r = (np.asarray(v) for v in (caps.a, caps.b, caps.radius))
    n_checked = 0
    for t in range(qs.shape[0]):
        for i in range(a.shape[1]):
            ref = [coal_sphere_distance(a[t, i], b[t, i], r[t, i], sph_c[0], sph_r[0])]
            ref += [coal_distance(a[t, i], b[t, i], r[t, i], centres[k], rots[k], half[k])
                    for k in range(3)]
            got = np.asarray(res.all_obstacles.distance[t, 0, i])
            assert got.shape == (5,) and got[4] == jaxdmp.geometry.NO_CONTACT  # padded box
            if min(ref) <= 1e-6:
                continue  # coal's penetration depth is a different quantity (test_boxes)
            n_checked += 1
            np.testing.assert_allclose(got[:4], ref, rtol=0, atol=1e-9)
            assert int(res.obstacle.index[t, 0, i]) == int(np.argmin(ref))
            np.testing.assert_allclose(float(res.obstacle.separation.distance[t, 0, i]),
                                       min(ref), rtol=0, atol=1e-9)
            sep = res.obstacle.separation
            np.testing.assert_allclose(np.linalg.norm(sep.point_y[t, 0, i]
                                                      - sep.point_x[t, 0, i]), min(ref),
                                       rtol=0, atol=1e-9)
    assert n_checked > 30
    clear = np.min(np.asarray(res.obstacle.separation.distance), axis=-1)
    assert np.all(np.asarray(res.clearance) <= clear + 1e-12)


def test_monitor_box_buffer_never_recompiles_within_capacity(arm):
    mon = jaxdmp.Monitor(arm, capacity=2, box_capacity=2, dtype=np.float64)
    mon.update_pose(Q0)
    h = mon.add_box([0.55, 0.0, 0.4], [0.1, 0.1, 0.05])
    d1 = mon.distance_to_objects()
    size = mon._distances_fn._cache_size()
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    mon.move_box(h, [0.6, 0.1, 0.45], rot)
    h2 = mon.add_box([0.0, 0.5, 0.5], [0.05, 0.05, 0.3])
    mon.remove_box(h)
    d2 = mon.distance_to_objects()
    assert mon._distances_fn._cache_size() == size
    caps = arm.kinematics(Q0).capsules
    a, b, r = (np.asarray(v) for v in (caps.a, caps.b, caps.radius))
    ref = np.array([coal_distance(a[i], b[i], r[i], np.array([0.0, 0.5, 0.5]), np.eye(3),
                                  np.array([0.05, 0.05, 0.3])) for i in range(a.shape[0])])
    np.testing.assert_allclose(d2[0], ref, rtol=0, atol=1e-9)
    assert not np.allclose(d1, d2)
    h3 = mon.add_box([0.3, 0.3, 0.3], [0.01, 0.01, 0.01])  # reuses the removed slot
    assert h3 == h and mon.box_capacity == 2
    mon.add_box([0.3, -0.3, 0.3], [0.01, 0.01, 0.01])  # full: the block doubles
    assert mon.box_capacity == 4
    with pytest.raises(KeyError, match="no box with handle 7"):
        mon.move_box(7, [0, 0, 0])
    with pytest.raises(ValueError, match="half_extents: expected values >= 0"):
        mon.add_box([0, 0, 0], [0.1, -0.1, 0.1])
    with pytest.raises(ValueError, match="rotation matrix"):
        mon.add_box([0, 0, 0], [0.1, 0.1, 0.1], 2 * np.eye(3))
    with pytest.raises(ValueError, match="finite"):
        mon.add_box([0, np.inf, 0], [0.1, 0.1, 0.1])
    assert h2 == 1
    # A set with boxes is refused by add_obstacles (capsules only), never half-added.
    with pytest.raises(ValueError, match="add its boxes with add_box"):
        mon.add_obstacles(jaxdmp.obstacles(no_capsules(), boxes=box(
            np.array([[0.5, 0.0, 0.2]]), np.array([[0.1, 0.1, 0.1]]))))


# ------------------------------------------------------------------ the closed loop


def segments(reach):
    """Two zero-radius segments near the reach's straight path, and the same as flat boxes
    (half extents (L / 2, 0, 0) along the segment's axis)."""
    x0, goal = reach
    mid = 0.5 * (x0 + goal)
    a = np.array([mid + [0.03, 0.0, -0.15], mid + [-0.2, 0.1, 0.1]])
    b = np.array([mid + [0.03, 0.0, 0.15], mid + [0.2, 0.12, 0.1]])
    axis = b - a
    length = np.linalg.norm(axis, axis=-1)
    rots = []
    for u in axis / length[:, None]:
        t = np.cross(u, [1.0, 0, 0])
        t /= np.linalg.norm(t)
        rots.append(np.stack([u, t, np.cross(u, t)], axis=1))
    flat = box(0.5 * (a + b), np.stack([length / 2, np.zeros(2), np.zeros(2)], -1),
               np.stack(rots))
    return jaxdmp.obstacles(jaxdmp.Capsule(a, b, np.zeros(2))), jaxdmp.obstacles(
        no_capsules(), mask=np.zeros(1, bool), boxes=flat)


@pytest.mark.parametrize("avoidance", ["push", "safe"])
def test_segment_box_reproduces_the_capsule_scene(arm, reach, avoidance):
    """The field, the nearest link-box pairs and their rows are the capsule path's: a box
    that is a segment gives the zero-radius capsule scene's trajectory (the safety layer at
    30 QP iterations: its 8-iteration truncation differs by the inert rows of the empty
    capsule block, 1.6e-4 rad over the reach)."""
    x0, goal = reach
    as_caps, as_boxes = segments(reach)
    dmp = jaxdmp.dmp_params(dtype=np.float64)
    g = jaxdmp.gains(gamma=500.0, dtype=np.float64)
    cfg = jaxdmp.ControlConfig(avoidance=avoidance, qp_iterations=30)
    t1, t2 = (jaxdmp.rollout(dmp, g, jaxdmp.scenario(Q0[None], goal[None], obs), 90, DT,
                             arm=arm, config=cfg) for obs in (as_caps, as_boxes))
    np.testing.assert_allclose(t2.q, t1.q, rtol=0, atol=1e-7)
    np.testing.assert_allclose(t2.clearance, t1.clearance, rtol=0, atol=1e-8)
    np.testing.assert_allclose(t2.field, t1.field, rtol=0, atol=1e-6)
    assert float(np.max(np.abs(t1.field))) > 1.0  # the field acted
    assert float(np.min(t1.clearance)) < 0.1  # the segments were near
    # Box k is obstacle O + k (O = 1: the masked stand-in of the empty capsule block).
    np.testing.assert_array_equal(np.asarray(t2.nearest_obstacle),
                                  np.asarray(t1.nearest_obstacle) + 1)


def test_segment_box_reproduces_the_capsule_scene_point_dmp(reach):
    x0, goal = reach
    as_caps, as_boxes = segments(reach)
    dmp = jaxdmp.dmp_params(dtype=np.float64)
    g = jaxdmp.gains(gamma=500.0, dtype=np.float64)
    t1, t2 = (jaxdmp.rollout(dmp, g, jaxdmp.scenario(x0, goal, obs), 200, 0.005)
              for obs in (as_caps, as_boxes))
    np.testing.assert_allclose(t2.x, t1.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(t2.clearance, t1.clearance, rtol=0, atol=1e-12)
    assert float(np.max(np.abs(t1.field))) > 1.0


@pytest.fixture(scope="module")
def wall(reach):
    """A 16 x 4 x 24 cm wall across the reach (coal is the judge of contact)."""
    x0, goal = reach
    return box((0.5 * (x0 + goal) + [0.0, 0.0, -0.05])[None], np.array([[0.08, 0.02, 0.12]]))


def test_safety_layer_keeps_every_link_off_a_box(arm, reach, wall):
    x0, goal = reach
    dmp = jaxdmp.dmp_params(dtype=np.float64)
    g = jaxdmp.gains(dtype=np.float64)
    sc = jaxdmp.scenario(Q0[None], goal[None], jaxdmp.obstacles(
        no_capsules(), mask=np.zeros(1, bool), boxes=wall))
    out = {}
    for av in ("ee", "safe"):
        tr = jaxdmp.rollout(dmp, g, sc, 120, DT, arm=arm,
                            config=jaxdmp.ControlConfig(avoidance=av))
        d = link_box_distances(arm, tr.q[:, 0], wall)
        out[av] = d.min()
        # The trajectory's clearance (at the q each step starts from) is coal's, every link
        # (where apart: in contact coal's EPA depth is another quantity, see test_boxes).
        ref = d[:-1].min(axis=(1, 2))
        apart = ref > 1e-6
        assert apart.sum() > 20
        np.testing.assert_allclose(np.asarray(tr.clearance[1:, 0])[apart], ref[apart],
                                   rtol=0, atol=1e-9)
    assert out["ee"] < -0.02  # the end effector alone goes through the wall
    assert out["safe"] >= g.d_safe - 0.003  # every link holds d_safe (to a step's motion)


def test_controller_with_a_box_equals_rollout(arm, reach, wall):
    x0, goal = reach
    dmp = jaxdmp.dmp_params(dtype=np.float64)
    g = jaxdmp.gains(dtype=np.float64)
    steps = 40
    sc = jaxdmp.scenario(Q0[None], goal[None], jaxdmp.obstacles(
        no_capsules(), mask=np.zeros(1, bool), boxes=wall, box_capacity=2))
    tr = jaxdmp.rollout(dmp, g, sc, steps, DT, arm=arm,
                        config=jaxdmp.ControlConfig(remat=False))
    ctl = jaxdmp.Controller(arm, dmp, g, capacity=1, box_capacity=2, dtype=np.float64, dt=DT)
    far = ctl.add_box([3.0, 3.0, 3.0], [0.1, 0.1, 0.1])
    ctl.add_box(np.asarray(wall.center[0]), np.asarray(wall.half_extents[0]))
    ctl.remove_box(far)  # a free slot, as the scenario's padding
    ctl.reset(Q0, goal)
    q = Q0
    for i in range(steps):
        cmd = ctl.step(q)
        q = cmd.q_target
        np.testing.assert_allclose(cmd.q_target, tr.q[i, 0], rtol=0, atol=1e-9)
    assert ctl._fn._cache_size() == 1
    moved = Box(wall.center + jnp.asarray([0.0, 0.0, 0.03]), wall.rotation, wall.half_extents)
    ctl.move_box(1, np.asarray(moved.center[0]))
    cmd = ctl.step(q)
    assert ctl._fn._cache_size() == 1  # moving a box does not recompile
    # The command's distances (at the measured q) are coal's against the moved box.
    d = link_box_distances(arm, q[None], moved)[0, :, 0]
    np.testing.assert_allclose(cmd.distances.obstacle_distance, d, rtol=0, atol=1e-9)
    assert float(np.min(tr.clearance)) < 0.1


def test_gradient_through_a_box_scene_is_finite_and_matches_differences(arm, reach, wall):
    """d loss / d log gamma through the push beside a box (the links pass at 1.6 cm): central
    differences. (Pushed into a thin box, a link's nearest face flips where it crosses the
    box's medial plane: the push reverses and the trajectory jumps, as for any signed
    distance inside a solid.)"""
    x0, goal = reach
    dmp = jaxdmp.dmp_params(dtype=np.float64)
    beside = Box(wall.center + jnp.asarray([0.14, 0.0, 0.0]), wall.rotation, wall.half_extents)
    sc = jaxdmp.scenario(Q0[None], goal[None], jaxdmp.obstacles(
        no_capsules(), mask=np.zeros(1, bool), boxes=beside))
    cfg = jaxdmp.ControlConfig(avoidance="push")

    def loss(log_gamma):
        g = jaxdmp.gains(gamma=jnp.exp(log_gamma), repulsion=3.0, dtype=np.float64)
        tr = jaxdmp.rollout(dmp, g, sc, 60, DT, arm=arm, config=cfg)
        return jnp.sum(jax.nn.softplus((0.05 - tr.clearance) / 0.01)) + jnp.sum(
            (tr.x[-1] - goal) ** 2), jnp.min(tr.clearance)

    lg = np.log(300.0)
    (val, clear), grad = jax.jit(jax.value_and_grad(loss, has_aux=True))(lg)
    assert np.isfinite(val) and np.isfinite(grad) and grad != 0.0
    assert 0.0 < float(clear) < 0.05  # near the box, never in it
    f = jax.jit(lambda v: loss(v)[0])
    eps = 1e-5
    fd = (f(lg + eps) - f(lg - eps)) / (2 * eps)
    np.testing.assert_allclose(grad, fd, rtol=1e-6)


def box_sdf(x, bx: Box):
    """NumPy signed distance of points x (..., 3) to each box (B,): (..., B)."""
    c, rot, h = (np.asarray(v) for v in (bx.center, bx.rotation, bx.half_extents))
    local = np.einsum("bji,...bj->...bi", rot, np.asarray(x)[..., None, :] - c)
    q = np.abs(local) - h
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)


def test_end_effector_clearance_of_the_loss_counts_boxes(reach, wall):
    """`LossWeights(ee_only=True)` measures the end-effector point against the boxes too
    (a point DMP's trajectory, and the same points as one arm's)."""
    from types import SimpleNamespace

    from jaxdmp.tuning import _ee_clearance

    x0, goal = reach
    sc = jaxdmp.scenario(x0, goal, jaxdmp.obstacles(
        jaxdmp.sphere(np.array([[3.0, 0.0, 0.0]]), np.array([0.1])), boxes=wall,
        box_capacity=2))
    tr = jaxdmp.rollout(jaxdmp.dmp_params(dtype=np.float64), jaxdmp.gains(
        dtype=np.float64), sc, 150, 0.005)
    x = np.asarray(tr.x)
    ref = np.minimum(box_sdf(x, wall)[..., 0], np.linalg.norm(x - [3.0, 0.0, 0.0], axis=-1)
                     - 0.1)
    assert ref.min() < 0.01  # the point passes close to (or into) the wall
    np.testing.assert_allclose(_ee_clearance(tr, sc, 0.005, 0), ref, rtol=0, atol=1e-12)
    arm_like = SimpleNamespace(x=jnp.asarray(x)[:, None, :])  # (T, A = 1, 3)
    np.testing.assert_allclose(_ee_clearance(arm_like, sc, 0.005, 0)[:, 0], ref, rtol=0,
                               atol=1e-12)
