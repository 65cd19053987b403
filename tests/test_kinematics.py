"""Forward kinematics and Jacobians against pytorch-kinematics, numpy 4x4 chains written from
the joint table of kinova_gen3.md, hand-derived poses and autodiff of the FK."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import jaxdmp
from jaxdmp import kinematics as kin
from jaxdmp.robots import urdf_text
from tests.oracles import gen3_fk, rx, rz, trans

torch = pytest.importorskip("torch")
pk = pytest.importorskip("pytorch_kinematics")

FRAMES = ("base_link", "shoulder_link", "half_arm_1_link", "half_arm_2_link", "forearm_link",
          "spherical_wrist_1_link", "spherical_wrist_2_link", "bracelet_link",
          "end_effector_link")

@pytest.fixture(scope="module")
def chain():
    return jaxdmp.robots.kinova_gen3()


@pytest.fixture(scope="module")
def pk_chain():
    return pk.build_serial_chain_from_urdf(urdf_text("gen3_7dof.urdf"),
                                           "end_effector_link").to(dtype=torch.float64)


def pk_fk(pk_chain, q):
    out = pk_chain.forward_kinematics(torch.tensor(np.asarray(q, np.float64)), end_only=False)
    return np.stack([out[name].get_matrix().numpy() for name in FRAMES], axis=-3)


@pytest.fixture(scope="module")
def fk64(chain):
    return jax.jit(lambda q: jaxdmp.forward_kinematics(chain, q))


def random_q(n, seed=0, scale=3.5):
    return np.random.default_rng(seed).uniform(-scale, scale, (n, 7))


def test_chain_metadata(chain):
    assert chain.frame_names == FRAMES
    assert chain.dof == 7 and chain.n_frames == 9 and chain.is_serial
    assert chain.joint_names == tuple(f"joint_{i}" for i in range(1, 8))
    assert chain.joint_types[0] == "fixed" and chain.joint_types[-1] == "fixed"
    assert chain.q_index == (-1, 0, 1, 2, 3, 4, 5, 6, -1)
    assert chain.parents == tuple(range(-1, 8))
    np.testing.assert_array_equal(chain.limited, [False, True, False, True, False, True, False])
    np.testing.assert_allclose(chain.upper[np.asarray(chain.limited)], [2.24, 2.57, 2.09])
    np.testing.assert_allclose(chain.lower[np.asarray(chain.limited)], [-2.24, -2.57, -2.09])
    assert np.all(np.isinf(np.asarray(chain.upper)[~np.asarray(chain.limited)]))
    np.testing.assert_allclose(chain.velocity, [1.3963] * 4 + [1.2218] * 3)


@pytest.mark.parametrize("n", [5, 300])  # the unrolled and the loop kernel
def test_fk_matches_pytorch_kinematics_and_table(chain, pk_chain, fk64, n):
    q = random_q(n, seed=n)
    ours = np.asarray(fk64(q))
    assert ours.shape == (n, 9, 4, 4) and ours.dtype == np.float64
    # pytorch-kinematics keeps its origins in float32: agreement to ~2e-7.
    np.testing.assert_allclose(ours, pk_fk(pk_chain, q), atol=1e-6, rtol=0)
    ref = gen3_fk(q[:5])
    np.testing.assert_allclose(ours[:5], ref, atol=1e-12, rtol=0)


def test_hand_computed_poses(chain, fk64):
    # q = 0: the z offsets add up to 1.187385 m, the y offsets to -0.02486 m; the literal
    # 3.1416 / 1.5708 leave ~7.3e-6 off-diagonal terms.
    t0 = np.asarray(fk64(np.zeros(7)))
    np.testing.assert_allclose(t0[-1, :3, 3], [0.0, -0.02486, 1.187385], atol=2e-5)
    np.testing.assert_allclose(t0[-1, :3, :3], np.eye(3), atol=1e-5)
    # Joint 1 turns everything about the world axis Rx(3.1416) z ~ -z through the origin:
    # at q1 = pi/2 the end effector at (0, -0.02486) moves to (-0.02486, 0).
    q = np.zeros(7)
    q[0] = np.pi / 2
    np.testing.assert_allclose(np.asarray(fk64(q))[-1, :3, 3], [-0.02486, 0.0, 1.187385],
                               atol=5e-5)
    # Joint 2 turns about the world +y axis through (0, -0.005375, 0.28481): at q2 = pi/2 the
    # arm lies along +x, 0.902575 m from the joint.
    q = np.zeros(7)
    q[1] = np.pi / 2
    np.testing.assert_allclose(np.asarray(fk64(q))[-1, :3, 3], [0.902575, -0.02486, 0.28481],
                               atol=5e-5)
    # Joint 4 turns about +y through the elbow at z = 0.70557: at q4 = -pi/2 the forearm and
    # wrist (0.48189 m) point along -x.
    q = np.zeros(7)
    q[3] = -np.pi / 2
    np.testing.assert_allclose(np.asarray(fk64(q))[-1, :3, 3], [-0.481815, -0.02486, 0.70557],
                               atol=5e-5)


def autodiff_jacobians(chain):
    """q (dof,) -> (F, 6, dof) by forward-mode autodiff of the FK: linear rows from the
    origins, angular column j from vee(dR/dq_j R^T)."""
    def jac(q):
        fk = lambda x: kin.chain_fk(chain, x, None)  # noqa: E731
        rot = fk(q)[:, :3, :3]
        jv = jax.jacfwd(lambda x: fk(x)[:, :3, 3])(q)
        drot = jax.jacfwd(lambda x: fk(x)[:, :3, :3])(q)  # (F, 3, 3, dof)
        omega = jnp.einsum("fikj,flk->filj", drot, rot)
        jw = jnp.stack([omega[:, 2, 1], omega[:, 0, 2], omega[:, 1, 0]], axis=1)
        return jnp.concatenate([jv, jw], axis=1)
    return jax.jit(jax.vmap(jac))


def test_jacobian_matches_autodiff_and_pytorch_kinematics(chain, pk_chain):
    q = random_q(6, seed=3)
    jac = np.asarray(jaxdmp.jacobian(chain, q, "end_effector_link"))
    assert jac.shape == (6, 6, 7)
    np.testing.assert_allclose(jac, pk_chain.jacobian(torch.tensor(q)).numpy(), atol=1e-6)
    reference = np.asarray(autodiff_jacobians(chain)(jnp.asarray(q)))  # (6, F, 6, dof)
    np.testing.assert_allclose(jac, reference[:, -1], atol=1e-12)
    poses = jaxdmp.forward_kinematics(chain, q)
    every = jax.jit(lambda p: kin.geometric_jacobians(chain, p, tuple(range(9)),
                                                      p[..., :3, 3]))(poses)
    np.testing.assert_allclose(every, reference, atol=1e-12)
    # Joints below a frame do not move it.
    j = np.asarray(jaxdmp.jacobian(chain, q, "half_arm_1_link"))
    np.testing.assert_allclose(j, reference[:, 2], atol=1e-12)
    assert np.all(j[..., 2:] == 0) and np.all(np.abs(j[..., :2]).sum(axis=(-1, -2)) > 0)


def test_point_jacobian_matches_autodiff(chain):
    q = jnp.asarray(random_q(3, seed=4))
    point = jnp.asarray([[0.01, -0.2, 0.03], [0.0, 0.0, 0.1], [-0.05, 0.02, 0.0]])
    jac = jaxdmp.jacobian(chain, q, "forearm_link", point=point)
    def world(x, p):
        t = kin.chain_fk(chain, x, None)[4]
        return t[:3, :3] @ p + t[:3, 3]

    np.testing.assert_allclose(jac[:, :3], jax.jit(jax.vmap(jax.jacfwd(world)))(q, point),
                               atol=1e-12)
    # The angular rows do not depend on the point.
    np.testing.assert_allclose(jac[:, 3:], jaxdmp.jacobian(chain, q, 4)[:, 3:], atol=1e-15)


def test_base_pose_and_broadcasting(chain, fk64):
    rng = np.random.default_rng(5)
    q = random_q(4, seed=5)
    bases = np.stack([trans(rng.normal(size=3)) @ rz(rng.normal()) @ rx(rng.normal())
                      for _ in range(3)])
    out = np.asarray(jaxdmp.forward_kinematics(chain, q[None], bases[:, None]))  # (3, 4, 9, 4, 4)
    assert out.shape == (3, 4, 9, 4, 4)
    np.testing.assert_allclose(out, bases[:, None, None] @ np.asarray(fk64(q))[None],
                               atol=1e-12)
    # The loop kernel (large batch) with a base pose.
    qb = random_q(200, seed=6)
    out = np.asarray(jaxdmp.forward_kinematics(chain, qb, bases[0]))
    np.testing.assert_allclose(out, bases[0] @ np.asarray(fk64(qb)), atol=1e-12)
    # Jacobians with a base: rotated by the base rotation.
    j0 = np.asarray(jaxdmp.jacobian(chain, q, -1))
    jb = np.asarray(jaxdmp.jacobian(chain, q, -1, base=bases[1]))
    r = bases[1, :3, :3]
    np.testing.assert_allclose(jb[:, :3], r @ j0[:, :3], atol=1e-12)
    np.testing.assert_allclose(jb[:, 3:], r @ j0[:, 3:], atol=1e-12)
    # Unbatched input gives unbatched output.
    assert jaxdmp.forward_kinematics(chain, q[0]).shape == (9, 4, 4)
    assert jaxdmp.jacobian(chain, q[0], 3).shape == (6, 7)


@pytest.mark.parametrize("n", [3, 200])
def test_float32_stays_float32(chain, fk64, n):
    q = random_q(n, seed=7)
    out = jaxdmp.forward_kinematics(chain, q.astype(np.float32))
    assert out.dtype == jnp.float32
    np.testing.assert_allclose(out, fk64(q), atol=2e-6)
    jac = jaxdmp.jacobian(chain, q.astype(np.float32), "bracelet_link")
    assert jac.dtype == jnp.float32


def test_fk_into_a_donated_buffer(chain, pk_chain):
    """`out=`: the result lands in the donated buffer (same memory, old array deleted) and
    equals pytorch-kinematics whatever the buffer held; under a user's jit with
    donate_argnums too; bad buffers are refused."""
    q = random_q(50, seed=3)
    want = pk_fk(pk_chain, q)
    buf = jnp.full((50, 9, 4, 4), 7.5)  # garbage: every slot must be overwritten
    ptr = buf.unsafe_buffer_pointer()
    got = jaxdmp.forward_kinematics(chain, q, out=buf)
    assert buf.is_deleted() and got.unsafe_buffer_pointer() == ptr
    np.testing.assert_allclose(got, want, atol=1e-6, rtol=0)
    step = jax.jit(lambda q, out: jaxdmp.forward_kinematics(chain, q, out=out),
                   donate_argnums=1)
    again = step(jnp.asarray(q), jnp.full((50, 9, 4, 4), -3.0))
    np.testing.assert_allclose(again, want, atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="out: expected a jax.Array of shape"):
        jaxdmp.forward_kinematics(chain, q, out=jnp.zeros((49, 9, 4, 4)))
    with pytest.raises(ValueError, match="dtype float64"):
        jaxdmp.forward_kinematics(chain, q, out=jnp.zeros((50, 9, 4, 4), jnp.float32))
    with pytest.raises(ValueError, match="jax.Array"):
        jaxdmp.forward_kinematics(chain, q, out=np.zeros((50, 9, 4, 4)))


def test_sincos_float32_accuracy():
    x = np.concatenate([np.linspace(-20, 20, 100001), np.random.default_rng(8).uniform(
        -8000, 8000, 100000)]).astype(np.float32)
    s, c = kin._sincos(jnp.asarray(x))
    assert s.dtype == jnp.float32
    np.testing.assert_allclose(s, np.sin(x.astype(np.float64)), atol=1.2e-7, rtol=0)
    np.testing.assert_allclose(c, np.cos(x.astype(np.float64)), atol=1.2e-7, rtol=0)
    ds = jax.grad(lambda v: kin._sincos(v)[0])(jnp.float32(0.3))
    assert abs(float(ds) - np.cos(0.3)) < 1e-7


def test_jit_vmap_grad(chain, fk64):
    q = jnp.asarray(random_q(5, seed=9))
    batched = fk64(q)
    np.testing.assert_allclose(jax.vmap(lambda x: jaxdmp.forward_kinematics(chain, x))(q),
                               batched, atol=1e-14)
    np.testing.assert_allclose(jax.vmap(lambda x: jaxdmp.jacobian(chain, x, 8))(q),
                               jaxdmp.jacobian(chain, q, 8), atol=1e-14)
    # Gradient of the end-effector height is the z row of the Jacobian.
    g = jax.grad(lambda x: jaxdmp.forward_kinematics(chain, x)[-1, 2, 3])(q[0])
    np.testing.assert_allclose(g, jaxdmp.jacobian(chain, q[0], 8)[2], atol=1e-12)
    # ... also through the loop kernel (batch > unroll threshold), in float32 too.
    qb = jnp.asarray(random_q(100, seed=10))
    for dtype, tol in ((jnp.float64, 1e-12), (jnp.float32, 2e-5)):
        g = jax.grad(lambda x: jaxdmp.forward_kinematics(chain, x)[:, -1, 2, 3].sum())(
            qb.astype(dtype))
        assert g.dtype == dtype
        np.testing.assert_allclose(g, jaxdmp.jacobian(chain, qb, 8)[:, 2], atol=tol)


def test_tree_chain_and_prismatic_joint():
    # root -> a (revolute about a skewed axis) -> b (prismatic); root -> c (revolute about x).
    origins = np.stack([np.eye(4), trans([0, 0, 0.3]) @ rx(0.2), trans([0.1, 0, 0]),
                        trans([0, 0.2, 0]) @ rz(0.4)])
    axes = np.array([[0, 0, 0], [1.0, 2.0, 2.0], [0, 1, 0], [1, 0, 0]])
    tree = jaxdmp.kinematics.Chain.create(["root", "a", "b", "c"], [-1, 0, 1, 0],
                               ["fixed", "revolute", "prismatic", "continuous"], origins, axes,
                               lower=[-1, 0, np.nan], upper=[1, 0.5, np.nan])
    assert not tree.is_serial and tree.dof == 3
    np.testing.assert_array_equal(tree.limited, [True, True, False])
    np.testing.assert_allclose(np.linalg.norm(tree.axes[1]), 1.0)
    q = np.array([0.7, 0.25, -1.1])

    def rot(axis, a):  # Rodrigues, numpy
        k = np.asarray(axis, float) / np.linalg.norm(axis)
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        t = np.eye(4)
        t[:3, :3] = np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx
        return t

    ta = origins[1] @ rot(axes[1], q[0])
    tb = ta @ origins[2] @ trans(np.array([0, 1, 0]) * q[1])
    tc = origins[3] @ rot(axes[3], q[2])
    out = np.asarray(jaxdmp.forward_kinematics(tree, q))
    np.testing.assert_allclose(out, np.stack([np.eye(4), ta, tb, tc]), atol=1e-12)
    jb = np.asarray(jaxdmp.jacobian(tree, q, "b"))
    assert np.all(jb[:, 2] == 0)  # joint of c does not move b
    np.testing.assert_allclose(jb[3:, 1], 0.0)  # a prismatic joint adds no angular velocity
    fk_b = lambda x: kin.chain_fk(tree, x, None)[2, :3, 3]  # noqa: E731
    np.testing.assert_allclose(jb[:3], jax.jit(jax.jacfwd(fk_b))(jnp.asarray(q)), atol=1e-12)
    # The FK's derivative rule (joint twists) against finite differences, forward and reverse
    # mode, second order too, in q and in a base pose.
    base = trans([0.3, -0.1, 0.2]) @ rx(0.3) @ rz(-0.5)
    # jitted: one compilation per derivative order and mode (eager runs one dispatch per op).
    check_grads(jax.jit(lambda x, b: kin.chain_fk(tree, x, b)), (jnp.asarray(q),
                              jnp.asarray(base)), order=2, modes=("fwd", "rev"), eps=1e-5)
    check_grads(jax.jit(lambda x: kin.chain_fk(tree, x, None)), (jnp.asarray(q),), order=2,
                              modes=("fwd", "rev"), eps=1e-5)
    # A chain passed into jit (traced arrays) differentiates in q alike; in the chain's own
    # arrays it is refused rather than silently zero.
    traced = jax.jit(jax.grad(lambda t, x: kin.chain_fk(t, x, None)[2, 0, 3], argnums=1))(
        tree, jnp.asarray(q))
    np.testing.assert_allclose(traced, jb[0], atol=1e-12)
    with pytest.raises(NotImplementedError, match="origins or axes"):
        jax.grad(lambda o: kin.chain_fk(dataclasses.replace(tree, origins=o), jnp.asarray(q),
                                        None)[2, 0, 3])(tree.origins)


def test_fk_components_and_their_derivatives(chain):
    """`chain_fk(..., components=True)` (the controller's FK): the stacked poses' rows 0-2 as
    (...) arrays; its derivative rule against finite differences (fwd and rev, second order,
    in q and in a moving base pose); point Jacobian columns from components against jacfwd."""
    q = jnp.asarray(random_q(3, seed=21))
    base = jnp.asarray(trans([0.3, -0.1, 0.2]) @ rx(0.3) @ rz(-0.5))
    poses = np.asarray(kin.chain_fk(chain, q, base))
    comps = kin.chain_fk(chain, q, base, components=True)
    assert len(comps) == chain.n_frames and all(len(f) == 3 and len(f[0]) == 4 for f in comps)
    got = np.stack([np.stack([np.stack(row, -1) for row in f], -2) for f in comps], -3)
    np.testing.assert_allclose(got, poses[..., :3, :], atol=1e-14)

    def flat(x, b):
        out = kin.chain_fk(chain, x, b, components=True)
        return jnp.stack([v for f in out for row in f for v in row], -1)

    check_grads(jax.jit(lambda x: flat(x, None)), (q[0],), order=2, modes=("fwd", "rev"),
                eps=1e-5)
    check_grads(jax.jit(flat), (q[0], base), order=1, modes=("fwd", "rev"), eps=1e-5)
    # Point Jacobians from components, as the controller builds them, against jacfwd.
    frames = (3, 5, 8)
    local = jnp.asarray([[0.01, -0.02, 0.03], [0.0, 0.05, -0.01], [0.02, 0.0, 0.1]])

    def points(x):  # (3 frames, 3)
        t = kin.chain_fk(chain, x, base)[np.asarray(frames)]
        return jnp.einsum("kij,kj->ki", t[:, :3, :3], local) + t[:, :3, 3]

    p = jax.vmap(points)(q)
    cols = kin.point_jacobian_columns(chain, comps, frames, tuple(p[..., i] for i in range(3)))
    want = np.asarray(jax.vmap(jax.jacfwd(points))(q))  # (3, K, 3, dof)
    for j in range(chain.dof):  # columns left out must be zero
        got = np.stack(cols[j], -1) if j in cols else np.zeros(want.shape[:-2] + (3,))
        np.testing.assert_allclose(got, want[..., :, j], atol=1e-12, err_msg=f"column {j}")


def test_errors(chain):
    with pytest.raises(ValueError, match="last axis must have size 7"):
        jaxdmp.forward_kinematics(chain, np.zeros(6))
    with pytest.raises(ValueError, match="finite"):
        jaxdmp.forward_kinematics(chain, np.full(7, np.nan))
    with pytest.raises(ValueError, match="finite"):
        jaxdmp.jacobian(chain, np.array([np.inf] + [0.0] * 6), 3)
    with pytest.raises(ValueError, match="unknown frame 'hand'.*bracelet_link"):
        jaxdmp.jacobian(chain, np.zeros(7), "hand")
    with pytest.raises(ValueError, match="out of range"):
        jaxdmp.jacobian(chain, np.zeros(7), 9)
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 4\)"):
        jaxdmp.forward_kinematics(chain, np.zeros(7), base=np.eye(3))
    with pytest.raises(ValueError, match="do not broadcast"):
        jaxdmp.forward_kinematics(chain, np.zeros((3, 7)), base=np.tile(np.eye(4), (2, 1, 1)))
    with pytest.raises(TypeError, match="Chain"):
        jaxdmp.forward_kinematics("gen3", np.zeros(7))
    with pytest.raises(ValueError, match="parents"):
        jaxdmp.kinematics.Chain.create(["a", "b"], [-1, 1], ["fixed", "revolute"],
                                       np.stack([np.eye(4)] * 2), np.zeros((2, 3)))
    # Inside jit, values are not checked (tracers), shapes still are.
    f = jax.jit(lambda q: jaxdmp.forward_kinematics(chain, q))
    assert bool(jnp.isnan(f(jnp.full(7, jnp.nan))).any())


def test_component_fk_scan_and_tree_paths_against_hand_built_poses():
    """`chain_fk(..., components=True)`: the scan over frames (serial chains: skewed axes, a
    prismatic joint, a fixed tip, with and without a base pose) and the loop (trees) against
    poses composed by hand with Rodrigues' formula; derivatives by finite differences."""
    def rot(axis, a):
        k = np.asarray(axis, float) / np.linalg.norm(axis)
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        t = np.eye(4)
        t[:3, :3] = np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx
        return t

    origins = np.stack([np.eye(4), trans([0, 0, 0.3]) @ rx(0.2), trans([0.1, 0, 0]) @ rz(0.3),
                        trans([0, 0.2, 0.05]) @ rx(-0.4), trans([0.0, 0.0, 0.12])])
    axes = np.array([[0, 0, 0], [1.0, 2.0, 2.0], [0, 1, 0], [0.3, -0.2, 1.0], [0, 0, 0]])
    types = ["fixed", "revolute", "prismatic", "continuous", "fixed"]
    serial = jaxdmp.kinematics.Chain.create(["r", "a", "b", "c", "tip"], [-1, 0, 1, 2, 3], types,
                                 origins, axes, lower=[-1, 0, np.nan], upper=[1, 0.5, np.nan])
    tree = jaxdmp.kinematics.Chain.create(["r", "a", "b", "c", "tip"], [-1, 0, 1, 0, 3], types,
                               origins, axes, lower=[-1, 0, np.nan], upper=[1, 0.5, np.nan])
    assert serial.is_serial and not tree.is_serial
    qs = np.array([[0.7, 0.25, -1.1], [-0.3, 0.1, 2.0]])
    base = trans([0.3, -0.1, 0.2]) @ rx(0.3) @ rz(-0.5)
    for chain, parents in ((serial, [-1, 0, 1, 2, 3]), (tree, [-1, 0, 1, 0, 3])):
        for b in (None, base):
            want = []
            for q in qs:
                local = [origins[0], origins[1] @ rot(axes[1], q[0]),
                         origins[2] @ trans(np.array([0, 1.0, 0]) * q[1]),
                         origins[3] @ rot(axes[3], q[2]), origins[4]]
                poses = []
                for f, p in enumerate(parents):
                    parent = (np.eye(4) if b is None else b) if p < 0 else poses[p]
                    poses.append(parent @ local[f])
                want.append(np.stack(poses))
            comps = kin.chain_fk(chain, jnp.asarray(qs), None if b is None else jnp.asarray(b),
                                 components=True)
            got = np.stack([np.stack([np.stack(row, -1) for row in f], -2) for f in comps], -3)
            np.testing.assert_allclose(got, np.stack(want)[..., :3, :], atol=1e-12)

        def flat(x, chain=chain):
            return jnp.stack([v for f in kin.chain_fk(chain, x, jnp.asarray(base), components=True)
                              for row in f for v in row], -1)

        check_grads(jax.jit(flat), (jnp.asarray(qs[0]),), order=2, modes=("fwd", "rev"),
                    eps=1e-5)
