"""Collision monitor against brute-force enumeration over the same world capsules."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdmp
from jaxdmp.monitor import Monitor, MonitorConfig, _monitor, monitor
from jaxdmp.world import Obstacles, obstacles
from tests import oracles

RNG = np.random.default_rng(7)


@pytest.fixture(scope="module")
def arm():
    return jaxdmp.kinova_gen3_arm()


def random_q(arm, shape):
    lo = np.where(np.asarray(arm.limited), np.asarray(arm.q_lower), -np.pi)
    hi = np.where(np.asarray(arm.limited), np.asarray(arm.q_upper), np.pi)
    return RNG.uniform(lo, hi, (*shape, arm.dof))


def random_obstacles(shape, capacity, frac=0.7):
    c = RNG.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 1.2], (*shape, capacity, 3))
    b = c + RNG.normal(0, 0.1, c.shape) * (RNG.random((*shape, capacity, 1)) < 0.5)
    r = RNG.uniform(0.02, 0.12, (*shape, capacity))
    mask = RNG.random((*shape, capacity)) < frac
    return jaxdmp.Capsule(c, b, r), mask


def world_capsules(arm, q, base=None):
    """World link capsules as NumPy (the FK is tested on its own in test_kinematics)."""
    caps = arm.kinematics(jnp.asarray(q), base).capsules
    return np.asarray(caps.a), np.asarray(caps.b), np.asarray(caps.radius)


def oracle_d(c1, i, c2, j):
    return oracles.capsule_distance(c1[0][i], c1[1][i], c1[2][i], c2[0][j], c2[1][j], c2[2][j])


def test_link_obstacle_nearest_and_self_collision(arm):
    B, O = 4, 12
    q = random_q(arm, (B, 1))
    caps, mask = random_obstacles((B,), O)
    mask[1] = False  # a scene without obstacles
    res = monitor(arm, q, obstacles(caps, mask), config=MonitorConfig(all_pairs=True))
    L = arm.n_links
    assert res.obstacle.separation.distance.shape == (B, 1, L)
    ob = (np.asarray(caps.a), np.asarray(caps.b), np.asarray(caps.radius))
    for bi in range(B):
        link = tuple(v[0, 0] for v in world_capsules(arm, q[bi:bi + 1]))
        obs_b = tuple(v[bi] for v in ob)
        self_d = []
        for k in range(L):
            d = np.array([oracle_d(link, k, obs_b, j) if mask[bi, j] else np.inf
                          for j in range(O)])
            got = res.obstacle
            if np.isfinite(d).any():
                assert int(got.index[bi, 0, k]) == int(np.argmin(d))
                assert abs(float(got.separation.distance[bi, 0, k]) - d.min()) < 1e-10
            else:
                assert not bool(got.valid[bi, 0, k])
                assert float(got.separation.distance[bi, 0, k]) == jaxdmp.geometry.NO_CONTACT
            allp = np.asarray(res.all_obstacles.distance[bi, 0, k])
            np.testing.assert_allclose(
                allp, np.where(np.isfinite(d), d, jaxdmp.geometry.NO_CONTACT), atol=1e-10)
        for p, (i, j) in enumerate(arm.self_pairs):
            want = oracle_d(link, i, link, j)
            self_d.append(want)
            assert abs(float(res.self_collision.distance[bi, 0, p]) - want) < 1e-10
        want_clear = min(min(self_d), min(
            (oracle_d(link, k, obs_b, j) for k in range(L) for j in range(O) if mask[bi, j]),
            default=np.inf))
        assert abs(float(res.clearance[bi, 0]) - want_clear) < 1e-10


def test_arm_arm_distances_two_bases(arm):
    """Dual arm: every link of one arm against every link of the other, no re-packing."""
    B, A = 3, 2
    q = random_q(arm, (B, A))
    base = np.tile(np.eye(4), (B, A, 1, 1))
    base[:, 1, :3, 3] = [0.0, 0.6, 0.0]  # second Gen3 60 cm to the side
    caps, mask = random_obstacles((B,), 4, frac=0.0)  # no obstacles: arm-arm only
    res = monitor(arm, q, obstacles(caps, mask), base=base)
    L = arm.n_links
    world = world_capsules(arm, q, jnp.asarray(base))
    for bi in range(B):
        for a in range(A):
            other = 1 - a
            me = tuple(v[bi, a] for v in world)
            them = tuple(v[bi, other] for v in world)
            for k in range(L):
                d = np.array([oracle_d(me, k, them, j) for j in range(L)])
                got = res.arm_arm
                assert int(got.index[bi, a, k]) == other * L + int(np.argmin(d))
                assert abs(float(got.separation.distance[bi, a, k]) - d.min()) < 1e-10


def test_end_effector_query_is_a_subset(arm):
    q = random_q(arm, (5, 1))
    caps, mask = random_obstacles((5,), 8)
    obs = obstacles(caps, mask)
    full = monitor(arm, q, obs)
    last = arm.n_links - 1
    ee = monitor(arm, q, obs, config=MonitorConfig(links=(last,), self_collision=False))
    np.testing.assert_allclose(ee.obstacle.separation.distance[..., 0],
                               full.obstacle.separation.distance[..., last], atol=1e-12)
    assert ee.self_collision is None


def test_obstacles_broadcast_against_scene_batch(arm):
    """One obstacle set shared by a (2, 3) batch of single-arm scenes."""
    q = random_q(arm, (2, 3, 1))
    caps, mask = random_obstacles((), 6)
    res = monitor(arm, q, obstacles(caps, mask))
    assert res.obstacle.index.shape == (2, 3, 1, arm.n_links)
    one = monitor(arm, q[1, 2], obstacles(caps, mask))
    np.testing.assert_allclose(res.obstacle.separation.distance[1, 2],
                               one.obstacle.separation.distance, atol=1e-12)


def test_padding_and_masks_do_not_recompile(arm):
    mon = Monitor(arm, capacity=8, dtype=np.float64)
    q = random_q(arm, (1,))[0]
    mon.update_pose(q)
    h = mon.add_sphere([0.3, 0.0, 0.5], 0.05)
    d0 = mon.distance_to_objects()
    size = mon._distances_fn._cache_size()
    h2 = mon.add_capsule([0.0, 0.4, 0.3], [0.1, 0.4, 0.6], 0.03)
    mon.distance_to_objects()  # the device copy of the buffer must follow every change
    mon.move(h, [0.35, 0.05, 0.45])
    mon.remove(h2)
    mon.update_pose(q + 0.1)
    d1 = mon.distance_to_objects()
    mon.distance_between_arm_links()
    assert mon._distances_fn._cache_size() == size == 1
    assert d0.shape == d1.shape == (1, arm.n_links)
    # Values: against brute force for the final state (one sphere).
    link = tuple(v[0] for v in world_capsules(arm, (q + 0.1)[None]))
    c = np.array([0.35, 0.05, 0.45])
    for k in range(arm.n_links):
        want = oracles.capsule_distance(link[0][k], link[1][k], link[2][k], c, c, 0.05)
        assert abs(d1[0, k] - want) < 1e-10


def test_monitor_set_base_moves_the_arm(arm):
    """A base pose set after a query reaches the next query (the device copy is refreshed),
    and equals the monitor run on an arm built at that base (brute force on its capsules)."""
    mon = Monitor(arm, capacity=4, dtype=np.float64)
    c = np.array([0.45, 0.1, 0.4])
    mon.add_sphere(c, 0.05)
    q = random_q(arm, (1,))[0]
    mon.update_pose(q)
    mon.distance_to_objects()
    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.2, 0.05]
    mon.set_base(pose)
    d = mon.distance_to_objects()
    link = tuple(v[0] for v in world_capsules(jaxdmp.kinova_gen3_arm(base=pose), q[None]))
    for k in range(arm.n_links):
        want = oracles.capsule_distance(link[0][k], link[1][k], link[2][k], c, c, 0.05)
        assert abs(d[0, k] - want) < 1e-10
    with pytest.raises(ValueError, match="finite"):
        mon.move(0, [np.nan, 0.0, 0.0])


def test_obstacles_know_when_they_are_spheres():
    c = RNG.uniform(-1, 1, (3, 4, 3))
    spheres = obstacles(jaxdmp.sphere(c, np.full((3, 4), 0.1)), capacity=6)  # padded too
    assert spheres.spheres and spheres.capacity == 6
    caps = obstacles(jaxdmp.Capsule(c, c + [0.0, 0.0, 0.2], np.full((3, 4), 0.1)))
    assert not caps.spheres
    seen = []  # under jit the values are not known: no claim is made
    jax.jit(lambda a: seen.append(obstacles(jaxdmp.Capsule(a, a, 0.1)).spheres) or a)(c)
    assert seen == [False]
    # A flag that lies is refused at the boundary.
    liar = Obstacles(caps.capsules, caps.mask, spheres=True)
    goal = np.zeros((3, 3))
    with pytest.raises(ValueError, match="spheres=True"):
        jaxdmp.scenario(np.zeros((3, 3)), goal, liar)
    # The flag is static pytree metadata: it survives tree maps and jit boundaries.
    assert jax.tree.map(lambda v: v, spheres).spheres
    assert jax.jit(lambda o: o)(spheres).spheres


def test_synchronous_dispatch():
    """Refused once the backend runs (this process), effective in a fresh one."""
    import subprocess
    import sys

    jnp.zeros(1).block_until_ready()  # this process's backend runs
    with pytest.raises(RuntimeError, match="before the first JAX computation"):
        jaxdmp.synchronous_dispatch()
    code = ("import jaxdmp, jax; jaxdmp.synchronous_dispatch(); "
            "m = jaxdmp.Monitor(jaxdmp.kinova_gen3_arm(), capacity=2); "
            "m.add_sphere([0.4, 0.0, 0.5], 0.05); d = m.distance_to_objects(); "
            "print(jax.config.read('jax_cpu_enable_async_dispatch'), d.shape)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert out.split() == ["False", "(1,", "8)"]


def test_monitor_grows_capacity(arm):
    mon = Monitor(arm, capacity=2, dtype=np.float64)
    for i in range(5):
        mon.add_sphere([0.5, 0.1 * i, 0.5], 0.02)
    assert mon.capacity == 8
    d = mon.distance_to_objects()
    link = tuple(v[0] for v in world_capsules(arm, np.zeros((1, arm.dof))))
    k = arm.n_links - 1
    want = min(oracles.capsule_distance(link[0][k], link[1][k], link[2][k],
                                        np.array([0.5, 0.1 * i, 0.5]),
                                        np.array([0.5, 0.1 * i, 0.5]), 0.02) for i in range(5))
    assert abs(d[0, k] - want) < 1e-10


def test_jit_grad_through_monitor(arm):
    """Clearance is differentiable in q and in the obstacle positions."""
    caps, mask = random_obstacles((), 6, frac=1.0)
    q = jnp.asarray(random_q(arm, (1,)))

    @jax.jit
    def f(q, c):
        obs = Obstacles(jaxdmp.Capsule(c, c, caps.radius), jnp.asarray(mask))
        return jnp.sum(_monitor(arm, q, obs, None, MonitorConfig()).obstacle
                       .separation.distance)

    gq, gc = jax.jit(jax.grad(f, argnums=(0, 1)))(q, jnp.asarray(caps.a))
    assert np.all(np.isfinite(gq)) and np.all(np.isfinite(gc))
    eps = 1e-6
    for j in range(arm.dof):
        dq = jnp.zeros_like(q).at[0, j].set(eps)
        fd = (f(q + dq, jnp.asarray(caps.a)) - f(q - dq, jnp.asarray(caps.a))) / (2 * eps)
        assert abs(float(fd) - float(gq[0, j])) < 1e-5


def test_bad_input(arm):
    caps, mask = random_obstacles((), 4)
    obs = obstacles(caps, mask)
    with pytest.raises(ValueError, match="q: last axis must have size 7"):
        monitor(arm, np.zeros((1, 6)), obs)
    with pytest.raises(ValueError, match="arm axis"):
        monitor(arm, np.zeros(7), obs)
    with pytest.raises(ValueError, match="q: values must be finite"):
        monitor(arm, np.full((1, 7), np.nan), obs)
    with pytest.raises(TypeError, match="obstacles"):
        monitor(arm, np.zeros((1, 7)), caps)
    with pytest.raises(ValueError, match="config.links"):
        monitor(arm, np.zeros((1, 7)), obs, config=MonitorConfig(links=(99,)))
    with pytest.raises(ValueError, match="base"):
        monitor(arm, np.zeros((1, 7)), obs, base=np.eye(3))
    with pytest.raises(ValueError, match="radius"):
        obstacles(jaxdmp.Capsule(np.zeros((2, 3)), np.zeros((2, 3)), np.array([0.1, -0.1])))
    with pytest.raises(ValueError, match="capacity"):
        obstacles(caps, mask, capacity=2)
    mon = Monitor(arm, capacity=2)
    with pytest.raises(KeyError):
        mon.remove(0)
    with pytest.raises(ValueError, match="radius"):
        mon.add_sphere([0, 0, 0], -1.0)
    with pytest.raises(ValueError, match="q"):
        mon.update_pose(np.zeros(3))


def test_monitor_adds_and_removes_a_set_at_once(arm):
    """`add_obstacles` (a padded set; masked entries skipped) grows the buffer as needed;
    distances against the oracle; `remove` of the handle array restores the empty world."""
    mon = Monitor(arm, capacity=2, dtype=np.float64)
    q = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0])
    mon.update_pose(q)
    rng = np.random.default_rng(8)
    c = rng.uniform([0.2, -0.4, 0.1], [0.7, 0.4, 0.8], (6, 3))
    r = rng.uniform(0.02, 0.06, 6)
    keep = np.array([True, True, False, True, True, True])
    h = mon.add_obstacles(jaxdmp.obstacles(jaxdmp.sphere(c, r), keep))
    assert h.shape == (5,) and mon.capacity == 8
    kin = arm.kinematics(q)
    a, b, rr = (np.asarray(v) for v in (kin.capsules.a, kin.capsules.b, kin.capsules.radius))
    want = [min(oracles.capsule_distance(a[k], b[k], rr[k], c[j], c[j], r[j])
                for j in np.flatnonzero(keep)) for k in range(arm.n_links)]
    np.testing.assert_allclose(mon.distance_to_objects()[0], want, atol=1e-10)
    mon.remove(h)
    assert not mon.obstacles.mask.any()
    with pytest.raises(KeyError, match="handle"):
        mon.remove(h[:1])
    with pytest.raises(ValueError, match="one set"):
        mon.add_obstacles(jaxdmp.obstacles(jaxdmp.sphere(c[None], r[None])))
