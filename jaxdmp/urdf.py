"""URDF loading: the serial chain from a root link to a tip link of any URDF, as a `Chain`.

Parsing uses `yourdfpy` (maintained, numpy-only). pytorch-kinematics' front end was not used
because importing it imports torch, and the core of jaxdmp stays torch-free; pytorch-kinematics
serves the tests as the independent forward-kinematics reference instead. yourdfpy imports
trimesh and takes ~1 s to import, so it is imported lazily, and meshes are never loaded.

URDF conventions handled here: a joint's `<origin>` (default identity) is the parent -> child
transform at q = 0, rpy as fixed-axis roll, pitch, yaw (R = Rz(y) Ry(p) Rx(r)); `<axis>`
defaults to (1, 0, 0) and is normalised; continuous joints have no position limits whatever
the file says; a revolute or prismatic joint without `<limit>` (or without lower/upper) is
treated as unlimited rather than given the (0, 0) range of the URDF defaults.
"""

from __future__ import annotations

import io
import os

import numpy as np

from jaxdmp.kinematics import JOINT_TYPES, Chain

__all__ = ["load_urdf"]


def _read_xml(path_or_xml) -> bytes:
    if isinstance(path_or_xml, bytes):
        return path_or_xml
    if isinstance(path_or_xml, os.PathLike):
        path_or_xml = os.fspath(path_or_xml)
    if not isinstance(path_or_xml, str):
        raise TypeError(f"path_or_xml: expected a path or an XML string, got "
                        f"{type(path_or_xml).__name__}")
    if path_or_xml.lstrip().startswith("<"):
        return path_or_xml.encode()
    if not os.path.isfile(path_or_xml):
        raise FileNotFoundError(f"path_or_xml: URDF file not found: {path_or_xml!r} (pass a "
                                "path or an XML string)")
    with open(path_or_xml, "rb") as fh:
        return fh.read()


def _parse(xml: bytes):
    """The yourdfpy Robot of a URDF document, with clear errors for malformed input."""
    import yourdfpy
    from lxml import etree  # yourdfpy's own XML dependency

    try:
        root = etree.fromstring(xml, parser=etree.XMLParser(remove_blank_text=True))
    except etree.XMLSyntaxError as err:
        raise ValueError(f"malformed URDF XML: {err}") from err
    if root.tag != "robot":
        raise ValueError(f"not a URDF: the root element is <{root.tag}>, expected <robot>")
    for kind in ("link", "joint"):
        for el in root.findall(kind):
            if not el.get("name"):
                raise ValueError(f"malformed URDF: a <{kind}> without a name")
    for el in root.findall("joint"):
        for tag in ("parent", "child"):
            sub = el.find(tag)
            if sub is None or not sub.get("link"):
                raise ValueError(f"malformed URDF: joint {el.get('name')!r} has no "
                                 f"<{tag} link=...>")
    try:
        urdf = yourdfpy.URDF.load(io.BytesIO(xml), build_scene_graph=False,
                                  build_collision_scene_graph=False, load_meshes=False,
                                  load_collision_meshes=False)
    except (ValueError, KeyError, AttributeError, TypeError, IndexError) as err:
        raise ValueError(f"malformed URDF: {type(err).__name__}: {err}") from err
    return urdf.robot


def _unknown(kind: str, name: str, valid) -> ValueError:
    return ValueError(f"unknown {kind} {name!r}; valid links: {', '.join(valid)}")


def load_urdf(path_or_xml, tip_link: str | None = None, root_link: str | None = None) -> Chain:
    """The serial chain from `root_link` to `tip_link` of a URDF.

    Args:
        path_or_xml: a file path (str or os.PathLike) or the URDF document itself (str starting
            with '<', or bytes).
        tip_link: the last frame of the chain; default: the only leaf below the root (error
            if the tree branches).
        root_link: the first frame (the base); default: the URDF's root link.

    Returns:
        Chain whose frames are the links from root to tip (root first) and whose q holds the
        movable joints on that path in order. Limits come from `<limit>`; continuous joints
        and joints without limits are unlimited (`limited` False, +-inf bounds).

    Raises:
        FileNotFoundError: a path that is not a file.
        TypeError: a link name that is not a str.
        ValueError: malformed XML, a non-finite joint origin or axis, unknown link names, a
            tip that is not below the root, a closed loop or a link with two parents,
            several root links, a branching tree without `tip_link`, or unsupported joints
            (floating, planar, mimic) on the chain.
    """
    for name, value in (("tip_link", tip_link), ("root_link", root_link)):
        if value is not None and not isinstance(value, str):
            raise TypeError(f"{name}: expected a link name (str) or None, got "
                            f"{type(value).__name__}")
    robot = _parse(_read_xml(path_or_xml))
    links = [link.name for link in robot.links]
    if len(set(links)) != len(links):
        raise ValueError("malformed URDF: duplicate link names")
    joints = {}
    parent_joint = {}
    for j in robot.joints:
        if j.name in joints:
            raise ValueError(f"malformed URDF: duplicate joint name {j.name!r}")
        joints[j.name] = j
        for end in (j.parent, j.child):
            if end not in links:
                raise ValueError(f"malformed URDF: joint {j.name!r} refers to unknown link "
                                 f"{end!r}")
        if j.child in parent_joint:
            raise ValueError(f"link {j.child!r} has two parents (joints "
                             f"{parent_joint[j.child].name!r} and {j.name!r}): closed kinematic "
                             "loops are not supported")
        parent_joint[j.child] = j
    children: dict[str, list[str]] = {name: [] for name in links}
    for j in robot.joints:
        children[j.parent].append(j.child)

    roots = [name for name in links if name not in parent_joint]
    if root_link is None:
        if not roots:
            raise ValueError("URDF has no root link: every link has a parent (a closed loop)")
        if len(roots) > 1:
            raise ValueError(f"URDF has several root links ({', '.join(roots)}); "
                             "pass root_link")
        root_link = roots[0]
    elif root_link not in links:
        raise _unknown("root_link", root_link, links)

    if tip_link is None:
        leaves, stack, seen = [], [root_link], set()
        while stack:
            name = stack.pop()
            if name in seen:
                raise ValueError(f"closed kinematic loop through link {name!r}")
            seen.add(name)
            stack.extend(children[name])
            if not children[name]:
                leaves.append(name)
        if len(leaves) != 1:
            raise ValueError(f"the tree below {root_link!r} branches into leaves "
                             f"{', '.join(sorted(leaves))}; pass tip_link")
        tip_link = leaves[0]
    elif tip_link not in links:
        raise _unknown("tip_link", tip_link, links)

    # Walk up from the tip to the root.
    path, name, seen = [tip_link], tip_link, {tip_link}
    while name != root_link:
        if name not in parent_joint:
            raise ValueError(f"tip_link {tip_link!r} is not below root_link {root_link!r}")
        name = parent_joint[name].parent
        if name in seen:
            raise ValueError(f"closed kinematic loop through link {name!r}")
        seen.add(name)
        path.append(name)
    path.reverse()

    origins = [np.eye(4)]
    axes = [np.zeros(3)]
    types = ["fixed"]
    joint_names, lower, upper, velocity = [], [], [], []
    for link in path[1:]:
        j = parent_joint[link]
        if j.type not in JOINT_TYPES:
            raise ValueError(f"joint {j.name!r} has unsupported type {j.type!r} "
                             f"(supported: {', '.join(JOINT_TYPES)})")
        if j.mimic is not None and j.type != "fixed":
            raise ValueError(f"joint {j.name!r} is a mimic joint, which is not supported")
        origin = np.eye(4) if j.origin is None else np.asarray(j.origin, np.float64)
        if origin.shape != (4, 4) or not np.all(np.isfinite(origin)):
            raise ValueError(f"joint {j.name!r}: origin must be finite (xyz and rpy), got "
                             f"{origin.tolist()}")
        axis = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), np.float64)
        if axis.shape != (3,) or not np.all(np.isfinite(axis)):
            raise ValueError(f"joint {j.name!r}: axis must be three finite numbers")
        if j.type != "fixed":
            if np.linalg.norm(axis) < 1e-12:
                raise ValueError(f"joint {j.name!r} has a zero axis")
            lim = j.limit
            lo = None if lim is None else lim.lower
            hi = None if lim is None else lim.upper
            vel = None if lim is None else lim.velocity
            ok = j.type != "continuous" and lo is not None and hi is not None
            if ok and lo > hi:
                raise ValueError(f"joint {j.name!r}: lower limit {lo} exceeds upper {hi}")
            lower.append(lo if ok else -np.inf)
            upper.append(hi if ok else np.inf)
            velocity.append(np.inf if vel is None else vel)
            joint_names.append(j.name)
        origins.append(origin)
        axes.append(axis)
        types.append(j.type)

    return Chain.create(path, list(range(-1, len(path) - 1)), types, np.stack(origins),
                        np.stack(axes), joint_names, lower, upper, velocity)
