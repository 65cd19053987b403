"""Arm collision models and the Arm interface: capsules against numpy transforms of the table
in kinova_gen3.md, Jacobians against autodiff, FunctionalArm against Arm, self-collision pairs
re-derived by sampling."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdmp
from jaxdmp import arm as arm_mod
from jaxdmp import kinematics as kin

# kinova_gen3.md, capsule table (link frame, p1, p2, radius).
TABLE = (
    ((-0.0043, 0, 0), (-0.0043, 0, 0.1638), 0.0508),
    ((0, -0.0069, -0.0171), (0, -0.0069, -0.1295), 0.0530),
    ((0, -0.2209, -0.0050), (0, 0.0028, -0.0206), 0.0475),
    ((0, -0.0041, -0.0215), (0, -0.0041, -0.2159), 0.0517),
    ((0, -0.1894, -0.0072), (0, 0.0033, -0.0202), 0.0473),
    ((0, -0.0096, -0.1070), (0, -0.0096, -0.0144), 0.0446),
    ((0, -0.1091, 0.0027), (0, -0.0002, -0.0223), 0.0388),
    ((0, -0.0010, -0.0201), (0, -0.0010, -0.0644), 0.0385),
)
# The same table's bracelet with the camera (vision) module: the default arm's last row.
TABLE_CAMERA = (*TABLE[:-1], ((0, -0.0246, -0.0253), (0, -0.0246, -0.0644), 0.0621))


@pytest.fixture(scope="module")
def gen3():
    return jaxdmp.kinova_gen3_arm()


@pytest.fixture(scope="module")
def functional(gen3):
    chain, frames = gen3.chain, np.asarray(gen3.link_frames)
    return jaxdmp.arm.FunctionalArm.create(
        lambda q: kin.chain_fk(chain, q, None)[frames],
        gen3.local_capsules, gen3.q_lower, gen3.q_upper, qd_max=gen3.qd_max,
        ee_pose_fn=lambda q: kin.chain_fk(chain, q, None)[gen3.ee_frame] @ gen3.tool,
        link_names=gen3.link_names, self_pairs=gen3.self_pairs)


def random_q(n, seed=0):
    return np.random.default_rng(seed).uniform(-2.0, 2.0, (n, 7))


def test_gen3_arm_metadata(gen3):
    assert gen3.dof == 7 and gen3.n_links == 8
    assert gen3.link_names == jaxdmp.robots.kinova_gen3().frame_names[:8]
    assert gen3.ee_frame == 8
    np.testing.assert_array_equal(gen3.limited, jaxdmp.robots.kinova_gen3().limited)
    np.testing.assert_allclose(gen3.qd_max, [1.3963] * 4 + [1.2218] * 3)
    adjacent = {(i, i + 1) for i in range(7)}
    assert not adjacent & set(gen3.self_pairs)
    assert len(gen3.self_pairs) == 28 - 7
    six = jaxdmp.kinova_gen3_arm(dof=6)
    assert six.n_links == 7 and six.dof == 6 and len(six.self_pairs) == 21 - 6
    cam = jaxdmp.kinova_gen3_arm(camera=True)
    assert float(cam.local_capsules.radius[-1]) == pytest.approx(0.0621)


@pytest.mark.parametrize("camera", [None, True, False])
def test_capsules_match_table_and_fk(gen3, camera):
    q = random_q(4, seed=1)
    base = np.eye(4)
    base[:3, 3] = [0.5, -0.2, 0.1]
    arm = (jaxdmp.kinova_gen3_arm(base=base) if camera is None
           else jaxdmp.kinova_gen3_arm(base=base, camera=camera))
    caps = jaxdmp.arm.capsules(arm, q)
    assert caps.batch_shape == (4, 8)
    poses = np.asarray(jaxdmp.forward_kinematics(jaxdmp.robots.kinova_gen3(), q, base))
    for i, (p1, p2, r) in enumerate(TABLE if camera is False else TABLE_CAMERA):
        for end, p in ((caps.a, p1), (caps.b, p2)):
            expected = poses[:, i, :3, :3] @ np.asarray(p, float) + poses[:, i, :3, 3]
            np.testing.assert_allclose(end[:, i], expected, atol=1e-12)
        np.testing.assert_allclose(caps.radius[:, i], r)
    kinematics = arm.kinematics(q)
    np.testing.assert_allclose(kinematics.capsules.a, caps.a, atol=1e-14)
    np.testing.assert_allclose(kinematics.link_poses, poses[:, :8], atol=1e-14)


@jax.jit
@jax.vmap
def autodiff_link_jacobians(q):
    """(8, 6, 7) by forward-mode autodiff of the Gen3 FK (links 0-7)."""
    chain = jaxdmp.robots.kinova_gen3()
    fk = lambda x: kin.chain_fk(chain, x, None)[:8]  # noqa: E731
    rot = fk(q)[:, :3, :3]
    jv = jax.jacfwd(lambda x: fk(x)[:, :3, 3])(q)
    omega = jnp.einsum("fikj,flk->filj", jax.jacfwd(lambda x: fk(x)[:, :3, :3])(q), rot)
    jw = jnp.stack([omega[:, 2, 1], omega[:, 0, 2], omega[:, 1, 0]], axis=1)
    return jnp.concatenate([jv, jw], axis=1)


def test_link_and_ee_jacobians_match_autodiff(gen3):
    arm = jaxdmp.kinova_gen3_arm(tool=0.12)
    q = jnp.asarray(random_q(3, seed=2))
    k = arm.kinematics(q)
    assert k.link_jacobians.shape == (3, 8, 6, 7) and k.ee_jacobian.shape == (3, 6, 7)
    np.testing.assert_allclose(k.link_jacobians, autodiff_link_jacobians(q), atol=1e-12)
    np.testing.assert_allclose(k.ee_jacobian,
                               jaxdmp.jacobian(arm.chain, q, "end_effector_link",
                                               point=[0, 0, 0.12]), atol=1e-14)
    ee0 = np.asarray(jaxdmp.forward_kinematics(arm.chain, q))[:, -1]
    np.testing.assert_allclose(k.ee_pose[:, :3, 3], ee0[:, :3, 3] + 0.12 * ee0[:, :3, 2],
                               atol=1e-14)


def test_point_jacobian_matches_autodiff(gen3):
    q = jnp.asarray(random_q(2, seed=3))
    k = gen3.kinematics(q)
    local = jnp.asarray([[0.01, -0.1, -0.02], [0.0, 0.03, 0.05], [0.02, 0.0, -0.1]])
    links = jnp.asarray([[3, 6, 0], [7, 2, 4]])
    frames = np.asarray(gen3.link_frames)

    def world(x, link):  # (3, 3): the three local points on links[b] at x
        t = kin.chain_fk(gen3.chain, x, None)[frames][link]  # (3, 4, 4)
        return jnp.einsum("kij,kj->ki", t[:, :3, :3], local) + t[:, :3, 3]

    points = jax.jit(jax.vmap(world))(q, links)  # (2, 3, 3)
    expected = jax.jit(jax.vmap(jax.jacfwd(world)))(q, links)  # (2, 3, 3, 7)
    jac = jaxdmp.arm.point_jacobian(k, links, points)  # (2, 3) points -> (2, 3, 3, 7)
    assert jac.shape == (2, 3, 3, 7)
    np.testing.assert_allclose(jac, expected, atol=1e-12)
    # One point per configuration: link (...,), point (..., 3).
    one = jaxdmp.arm.point_jacobian(k, links[:, 0], points[:, 0])
    np.testing.assert_allclose(one, jac[:, 0], atol=1e-15)
    # At a link origin the point Jacobian is the link's linear Jacobian.
    np.testing.assert_allclose(jaxdmp.arm.point_jacobian(k, 5, k.link_poses[:, 5, :3, 3]),
                               k.link_jacobians[:, 5, :3], atol=1e-15)
    with pytest.raises(ValueError, match="indices"):
        jaxdmp.arm.point_jacobian(k, 8, points[:, 0])
    with pytest.raises(TypeError, match="integer"):
        jaxdmp.arm.point_jacobian(k, 1.0, points[:, 0])


def dense(cols, shape):
    """{j: 3-tuple of (...)} -> (..., 3, dof), zeros for the columns left out."""
    out = np.zeros(shape)
    for j, col in cols.items():
        for i in range(3):
            out[..., i, j] = np.broadcast_to(np.asarray(col[i]), shape[:-2])
    return out


def test_controller_point_jacobians_match_autodiff(gen3, functional):
    """The controller's point Jacobians (columns from the joint axes for an Arm, from
    shifted link Jacobians for a FunctionalArm; all links or chosen ones) against jacfwd of
    the points fixed on their links; its component kinematics (tool point, EE Jacobian
    columns, capsules; with a tool offset, and with the arm traced under jit) against the
    arm's stacked kinematics.
    Columns left out must be zero in the reference."""
    q = jnp.asarray(random_q(2, seed=5))
    base = np.eye(4)
    base[:3, 3] = [0.2, -0.1, 0.3]
    frames = np.asarray(gen3.link_frames)
    local = jnp.asarray(np.random.default_rng(6).uniform(-0.05, 0.05, (gen3.n_links, 3)))

    def world(x):  # (L, 3): one local point on each link at x
        t = kin.chain_fk(gen3.chain, x, jnp.asarray(base))[frames]
        return jnp.einsum("kij,kj->ki", t[:, :3, :3], local) + t[:, :3, 3]

    points = jax.vmap(world)(q)
    expected = jax.vmap(jax.jacfwd(world))(q)  # (2, L, 3, 7)
    tooled = jaxdmp.kinova_gen3_arm(tool=[0.01, -0.02, 0.12])  # the tool point path
    traced_tool = jax.jit(lambda a: arm_mod.controller_kinematics(a, q, base).x)(tooled)
    np.testing.assert_allclose(jnp.stack(traced_tool, -1),
                               tooled.kinematics(q, base).ee_pose[..., :3, 3], atol=1e-12)
    for model in (gen3, functional, tooled):
        ck = arm_mod.controller_kinematics(model, q, base)
        full = model.kinematics(q, base)  # checked against pytorch-kinematics elsewhere
        np.testing.assert_allclose(dense(ck.ee_columns, full.ee_jacobian[..., :3, :].shape),
                                   full.ee_jacobian[..., :3, :], atol=1e-12)
        np.testing.assert_allclose(jnp.stack(ck.x, -1), full.ee_pose[..., :3, 3], atol=1e-12)
        for name in ("a", "b"):
            np.testing.assert_allclose(jnp.stack(getattr(ck, name), -1),
                                       getattr(full.capsules, name), atol=1e-12)
        np.testing.assert_allclose(ck.radius, full.capsules.radius, atol=0)
        comps = tuple(points[..., i] for i in range(3))  # component form, as the step uses
        cols = ck.point_columns(comps)
        np.testing.assert_allclose(dense(cols, expected.shape), expected, atol=1e-12)
        # Points on chosen links (`links=`, as the self-collision rows use it): repeated,
        # out of order, point k on link links[k].
        links = (5, 1, 1, 3, 0, 6)
        picked = tuple(c[..., np.asarray(links)] for c in comps)
        want = expected[:, np.asarray(links)]
        np.testing.assert_allclose(dense(ck.point_columns(picked, links), want.shape), want,
                                   atol=1e-12, err_msg=f"links= {type(model).__name__}")


def test_functional_arm_matches_arm(gen3, functional):
    q = random_q(3, seed=4)
    base = np.eye(4)
    base[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    base[:3, 3] = [1.0, 0.5, 0.0]
    for b in (None, base):
        a, f = gen3.kinematics(q, b), functional.kinematics(q, b)
        for name in ("link_poses", "link_jacobians", "ee_pose", "ee_jacobian"):
            np.testing.assert_allclose(getattr(f, name), getattr(a, name), atol=1e-12,
                                       err_msg=name)
        np.testing.assert_allclose(f.capsules.b, a.capsules.b, atol=1e-12)
    for attr in ("dof", "n_links", "self_pairs", "link_names"):
        assert getattr(functional, attr) == getattr(gen3, attr)
    for attr in ("q_lower", "q_upper", "limited", "qd_max"):
        np.testing.assert_array_equal(getattr(functional, attr), getattr(gen3, attr))
    np.testing.assert_allclose(jaxdmp.arm.capsules(functional, q).a, jaxdmp.arm.capsules(gen3, q).a,
                               atol=1e-12)


def test_batched_bases_float32_and_transforms(gen3):
    q = random_q(5, seed=5).astype(np.float32)
    bases = np.tile(np.eye(4), (2, 1, 1, 1)).astype(np.float32)
    bases[1, 0, :3, 3] = [0.0, 1.0, 0.0]
    k = gen3.kinematics(q[None], bases)  # (2, 5)
    assert k.link_poses.shape == (2, 5, 8, 4, 4) and k.link_poses.dtype == jnp.float32
    assert k.capsules.a.dtype == jnp.float32 and k.ee_jacobian.dtype == jnp.float32
    np.testing.assert_allclose(k.capsules.a[1] - k.capsules.a[0],
                               np.broadcast_to([0.0, 1.0, 0.0], (5, 8, 3)), atol=1e-6)
    # jit, vmap and grad through the interface.
    f = jax.jit(lambda x: gen3.kinematics(x).ee_pose)
    np.testing.assert_allclose(jax.vmap(f)(jnp.asarray(q, jnp.float64)),
                               gen3.kinematics(jnp.asarray(q, jnp.float64)).ee_pose, atol=1e-12)
    g = jax.grad(lambda x: gen3.kinematics(x).ee_pose[2, 3])(jnp.asarray(q[0], jnp.float64))
    np.testing.assert_allclose(g, gen3.kinematics(jnp.asarray(q[0], jnp.float64)).ee_jacobian[2],
                               atol=1e-12)


def test_errors(gen3):
    with pytest.raises(ValueError, match="size 7"):
        gen3.kinematics(np.zeros(6))
    with pytest.raises(ValueError, match="finite"):
        gen3.kinematics(np.full(7, np.nan))
    with pytest.raises(ValueError, match="unknown frame"):
        jaxdmp.Arm.create(gen3.chain, ["nope"], jaxdmp.sphere(np.zeros((1, 3)), np.ones(1)))
    with pytest.raises(ValueError, match="batch shape"):
        jaxdmp.Arm.create(gen3.chain, ["base_link"], gen3.local_capsules)
    with pytest.raises(ValueError, match="self pair"):
        jaxdmp.Arm.create(gen3.chain, gen3.link_names, gen3.local_capsules, self_pairs=[(0, 9)])


@pytest.mark.parametrize("dof,camera", [(7, False), (7, True), (6, False), (6, True)])
def test_self_pairs_rederived_by_sampling(dof, camera):
    arm = jaxdmp.kinova_gen3_arm(dof=dof, camera=camera)
    # Another seed than the one the stored lists came from.
    assert jaxdmp.arm.derive_self_pairs(arm, n_samples=4000, seed=123) == arm.self_pairs


def test_always_overlapping_pairs_are_dropped(gen3):
    # A fat capsule on the shoulder covers half_arm_1 and the base at every configuration.
    radius = np.asarray(gen3.local_capsules.radius).copy()
    radius[1] = 0.4
    caps = jaxdmp.Capsule(gen3.local_capsules.a, gen3.local_capsules.b, jnp.asarray(radius))
    fat = jaxdmp.Arm.create(gen3.chain, gen3.link_names, caps)
    assert fat.self_pairs == arm_mod._all_pairs(fat)
    pairs = jaxdmp.arm.derive_self_pairs(fat, n_samples=2000)
    dropped = set(fat.self_pairs) - set(pairs)
    assert (1, 3) in dropped and all(1 in p for p in dropped)
    assert jaxdmp.arm.derive_self_pairs(gen3, n_samples=2000, margin=0.03) != gen3.self_pairs
