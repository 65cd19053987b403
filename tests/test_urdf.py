"""URDF loading: chain selection, joint conventions and error cases, checked against
pytorch-kinematics and against numpy 4x4 chains built from the test's own joint tables."""

import pathlib

import numpy as np
import pytest

import jaxdmp
from jaxdmp.robots import urdf_text

torch = pytest.importorskip("torch")
pk = pytest.importorskip("pytorch_kinematics")

ROBOTS = pathlib.Path(jaxdmp.__file__).parent / "robots"


def rpy_matrix(r, p, y):
    """URDF fixed-axis roll-pitch-yaw: Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def pose(xyz=(0, 0, 0), rpy=(0, 0, 0)):
    t = np.eye(4)
    t[:3, :3] = rpy_matrix(*rpy)
    t[:3, 3] = xyz
    return t


def axis_motion(kind, axis, value):
    t = np.eye(4)
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    if kind == "prismatic":
        t[:3, 3] = k * value
    elif kind in ("revolute", "continuous"):
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        t[:3, :3] = np.eye(3) + np.sin(value) * kx + (1 - np.cos(value)) * kx @ kx
    return t


def urdf(joints, links=None, name="test"):
    """joints: (name, type, parent, child, xyz, rpy, axis or None, limit dict or None)."""
    names = links or sorted({j[2] for j in joints} | {j[3] for j in joints})
    out = [f'<robot name="{name}">'] + [f'  <link name="{n}"/>' for n in names]
    for jn, kind, parent, child, xyz, rpy, axis, limit in joints:
        out.append(f'  <joint name="{jn}" type="{kind}">')
        if xyz is not None:
            out.append(f'    <origin xyz="{" ".join(map(str, xyz))}" '
                       f'rpy="{" ".join(map(str, rpy))}"/>')
        out.append(f'    <parent link="{parent}"/><child link="{child}"/>')
        if axis is not None:
            out.append(f'    <axis xyz="{" ".join(map(str, axis))}"/>')
        if limit is not None:
            attrs = " ".join(f'{k}="{v}"' for k, v in limit.items())
            out.append(f"    <limit {attrs}/>")
        out.append("  </joint>")
    return "\n".join(out + ["</robot>"])


MIXED = [
    ("j1", "revolute", "base", "l1", (0.1, 0, 0.2), (0.3, -0.2, 0.5), (0, 1, 1),
     {"lower": -1, "upper": 1.5, "velocity": 2, "effort": 1}),
    ("j2", "prismatic", "l1", "l2", (0, 0.05, 0.1), (0, 0, 0), (2, 0, 0),
     {"lower": 0, "upper": 0.4, "velocity": 0.5, "effort": 1}),
    ("j3", "fixed", "l2", "l3", (0.0, 0, 0.3), (1.0, 0.5, -0.3), None, None),
    ("j4", "continuous", "l3", "l4", (0.02, 0, 0), (0, 0.7, 0), (0.3, -0.4, 0.5),
     {"lower": -1, "upper": 1, "velocity": 3, "effort": 1}),
    ("j5", "revolute", "l4", "tip", None, None, (0, 0, 1), None),  # no origin, no limit
]


def reference_fk(joints, q):
    """Numpy chain for a serial list of joint tuples (as in `urdf`), all frames."""
    poses, t, i = [np.eye(4)], np.eye(4), 0
    for _, kind, _, _, xyz, rpy, axis, _ in joints:
        t = t @ (np.eye(4) if xyz is None else pose(xyz, rpy))
        if kind != "fixed":
            t = t @ axis_motion(kind, axis if axis is not None else (1, 0, 0), q[i])
            i += 1
        poses.append(t)
    return np.stack(poses)


def test_gen3_files_load_from_path_string_bytes():
    path = ROBOTS / "gen3_7dof.urdf"
    text = path.read_text()
    a = jaxdmp.load_urdf(path)
    b = jaxdmp.load_urdf(str(path))
    c = jaxdmp.load_urdf(text)
    d = jaxdmp.load_urdf(text.encode())
    for other in (b, c, d):
        assert other.frame_names == a.frame_names
        np.testing.assert_array_equal(other.origins, a.origins)
    assert a.frame_names[0] == "base_link" and a.frame_names[-1] == "end_effector_link"


def test_kinova_gen3_cached_and_both_variants_match_pytorch_kinematics():
    assert jaxdmp.robots.kinova_gen3() is jaxdmp.robots.kinova_gen3(7)
    six = jaxdmp.robots.kinova_gen3(6)
    assert six.dof == 6 and six.n_frames == 8 and six.frame_names[2] == "bicep_link"
    np.testing.assert_array_equal(six.limited, [False, True, True, False, True, False])
    np.testing.assert_allclose(np.asarray(six.upper)[np.asarray(six.limited)], [2.24, 2.57, 2.09])
    for dof, chain in ((7, jaxdmp.robots.kinova_gen3()), (6, six)):
        ref = pk.build_serial_chain_from_urdf(urdf_text(f"gen3_{dof}dof.urdf"),
                                              "end_effector_link").to(dtype=torch.float64)
        q = np.random.default_rng(dof).uniform(-3, 3, (16, dof))
        out = ref.forward_kinematics(torch.tensor(q), end_only=False)
        expected = np.stack([out[n].get_matrix().numpy() for n in chain.frame_names], axis=-3)
        np.testing.assert_allclose(jaxdmp.forward_kinematics(chain, q), expected, atol=1e-6)
    with pytest.raises(ValueError, match="dof"):
        jaxdmp.robots.kinova_gen3(5)


def test_mixed_joints_match_numpy_reference_and_pytorch_kinematics():
    xml = urdf(MIXED)
    chain = jaxdmp.load_urdf(xml)
    assert chain.frame_names == ("base", "l1", "l2", "l3", "l4", "tip")
    assert chain.joint_names == ("j1", "j2", "j4", "j5")
    assert chain.joint_types == ("fixed", "revolute", "prismatic", "fixed", "continuous",
                                 "revolute")
    # Continuous: no limits even though the file has some; revolute without <limit>: none.
    np.testing.assert_array_equal(chain.limited, [True, True, False, False])
    np.testing.assert_allclose(np.asarray(chain.lower)[:2], [-1, 0])
    np.testing.assert_allclose(np.asarray(chain.upper)[:2], [1.5, 0.4])
    assert np.isinf(np.asarray(chain.lower)[2:]).all()
    assert np.isinf(np.asarray(chain.upper)[2:]).all()
    np.testing.assert_allclose(chain.velocity, [2, 0.5, 3, np.inf])
    np.testing.assert_allclose(np.linalg.norm(np.asarray(chain.axes)[[1, 2, 4, 5]], axis=-1), 1.0)
    q = np.random.default_rng(1).uniform(-2, 2, (8, 4))
    ours = np.asarray(jaxdmp.forward_kinematics(chain, q))
    ref = np.stack([reference_fk(MIXED, qi) for qi in q])
    np.testing.assert_allclose(ours, ref, atol=1e-12)
    pk_chain = pk.build_serial_chain_from_urdf(xml, "tip").to(dtype=torch.float64)
    out = pk_chain.forward_kinematics(torch.tensor(q), end_only=False)
    for i, name in enumerate(chain.frame_names):
        np.testing.assert_allclose(ours[:, i], out[name].get_matrix().numpy(), atol=1e-6)
    np.testing.assert_allclose(jaxdmp.jacobian(chain, q, "tip"),
                               pk_chain.jacobian(torch.tensor(q)).numpy(), atol=1e-6)


def test_missing_axis_defaults_to_x():
    joints = [("j", "revolute", "a", "b", (0, 0, 0.1), (0, 0, 0), None,
               {"lower": -1, "upper": 1, "velocity": 1, "effort": 1}),
              ("k", "fixed", "b", "c", (0, 0.2, 0), (0, 0, 0), None, None)]
    chain = jaxdmp.load_urdf(urdf(joints))
    np.testing.assert_allclose(chain.axes[1], [1, 0, 0])
    out = np.asarray(jaxdmp.forward_kinematics(chain, [0.5]))
    np.testing.assert_allclose(out, reference_fk(joints, [0.5]), atol=1e-12)
    # Rotating about x moves the (0, 0.2, 0) offset into the y-z plane.
    np.testing.assert_allclose(out[-1, :3, 3], [0, 0.2 * np.cos(0.5), 0.1 + 0.2 * np.sin(0.5)],
                               atol=1e-12)


TREE = [
    ("j1", "revolute", "base", "torso", (0, 0, 0.1), (0, 0, 0), (0, 0, 1), None),
    ("j2", "revolute", "torso", "left", (0, 0.1, 0), (0, 0, 0), (1, 0, 0), None),
    ("j3", "revolute", "left", "left_hand", (0, 0.2, 0), (0, 0, 0), (1, 0, 0), None),
    ("j4", "revolute", "torso", "right", (0, -0.1, 0), (0, 0, 0), (1, 0, 0), None),
    ("j5", "floating", "base", "camera", (1, 0, 0), (0, 0, 0), None, None),
]


def test_chain_selection_in_a_tree():
    xml = urdf(TREE)
    with pytest.raises(ValueError, match="branches.*camera.*left_hand.*right.*tip_link"):
        jaxdmp.load_urdf(xml)
    left = jaxdmp.load_urdf(xml, tip_link="left_hand")
    assert left.frame_names == ("base", "torso", "left", "left_hand")
    assert left.joint_names == ("j1", "j2", "j3")
    sub = jaxdmp.load_urdf(xml, tip_link="left_hand", root_link="torso")
    assert sub.frame_names == ("torso", "left", "left_hand") and sub.dof == 2
    np.testing.assert_allclose(jaxdmp.forward_kinematics(sub, [0.3, 0.2])[-1],
                               reference_fk(TREE[1:3], [0.3, 0.2])[-1], atol=1e-12)
    # The root's own frame is the chain's origin: a single-frame chain is allowed.
    assert jaxdmp.load_urdf(xml, tip_link="torso", root_link="torso").frame_names == ("torso",)
    with pytest.raises(ValueError, match="'right' is not below root_link 'left'"):
        jaxdmp.load_urdf(xml, tip_link="right", root_link="left")
    with pytest.raises(ValueError, match="unknown tip_link 'hand'.*valid links: base, camera"):
        jaxdmp.load_urdf(xml, tip_link="hand")
    with pytest.raises(ValueError, match="unknown root_link 'world'"):
        jaxdmp.load_urdf(xml, tip_link="left", root_link="world")
    # A floating joint is rejected only when it is on the chain.
    with pytest.raises(ValueError, match="unsupported type 'floating'"):
        jaxdmp.load_urdf(xml, tip_link="camera")
    planar = TREE[:1] + [("p", "planar", "torso", "left", None, None, (0, 0, 1), None)]
    with pytest.raises(ValueError, match="unsupported type 'planar'"):
        jaxdmp.load_urdf(urdf(planar))


def test_malformed_and_inconsistent_files():
    with pytest.raises(ValueError, match="malformed URDF XML"):
        jaxdmp.load_urdf('<robot name="x"><link name="a"></robot>')
    with pytest.raises(ValueError, match="expected <robot>"):
        jaxdmp.load_urdf('<sdf version="1.6"/>')
    with pytest.raises(FileNotFoundError, match="path_or_xml.*not found"):
        jaxdmp.load_urdf("/no/such/file.urdf")
    with pytest.raises(TypeError):
        jaxdmp.load_urdf(42)
    with pytest.raises(ValueError, match="has no <parent"):
        jaxdmp.load_urdf('<robot name="x"><link name="a"/><link name="b"/>'
                         '<joint name="j" type="fixed"><child link="b"/></joint></robot>')
    with pytest.raises(ValueError, match="unknown link 'c'"):
        jaxdmp.load_urdf(urdf([("j", "fixed", "a", "c", None, None, None, None)],
                              links=["a", "b"]))
    with pytest.raises(ValueError, match="malformed URDF"):
        jaxdmp.load_urdf(urdf([("j", "revolute", "a", "b", ("x", 0, 0), (0, 0, 0), (0, 0, 1),
                                None)]))
    with pytest.raises(ValueError, match="zero axis"):
        jaxdmp.load_urdf(urdf([("j", "revolute", "a", "b", None, None, (0, 0, 0), None)]))
    with pytest.raises(ValueError, match="lower limit"):
        jaxdmp.load_urdf(urdf([("j", "revolute", "a", "b", None, None, (0, 0, 1),
                                {"lower": 1, "upper": -1, "velocity": 1, "effort": 1})]))


def test_loops_and_two_parents():
    two_parents = [("j1", "fixed", "a", "c", None, None, None, None),
                   ("j2", "fixed", "b", "c", None, None, None, None)]
    with pytest.raises(ValueError, match="'c' has two parents"):
        jaxdmp.load_urdf(urdf(two_parents))
    cycle = [("j1", "fixed", "a", "b", None, None, None, None),
             ("j2", "fixed", "b", "a", None, None, None, None)]
    with pytest.raises(ValueError, match="no root link"):
        jaxdmp.load_urdf(urdf(cycle))
    # A cycle detached from the root is found when walking up from a tip inside it.
    detached = [("j0", "fixed", "r", "s", None, None, None, None)] + [
        ("j1", "fixed", "a", "b", None, None, None, None),
        ("j2", "fixed", "b", "a", None, None, None, None)]
    with pytest.raises(ValueError, match="closed kinematic loop|not below"):
        jaxdmp.load_urdf(urdf(detached), tip_link="b", root_link="r")
    with pytest.raises(ValueError, match="several root links"):
        jaxdmp.load_urdf(urdf([("j", "fixed", "a", "b", None, None, None, None)],
                              links=["a", "b", "z"]))
