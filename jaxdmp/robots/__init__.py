"""Robot descriptions shipped with jaxdmp, loaded by the same `load_urdf` as users' files.

`gen3_7dof.urdf` and `gen3_6dof.urdf` are the project's own kinematic descriptions of the
Kinova Gen3, written from the joint tables of Kinova's public ROS description (see the comment
at the top of each file).
"""

from __future__ import annotations

import functools
from importlib import resources

import jax

from jaxdmp import _checks
from jaxdmp.kinematics import Chain
from jaxdmp.urdf import load_urdf

__all__ = [
    "GEN3_BRACELET_CAMERA",
    "GEN3_CAPSULES",
    "GEN3_SELF_PAIRS",
    "GEN3_URDFS",
    "kinova_gen3",
    "urdf_text",
]

GEN3_URDFS = {7: "gen3_7dof.urdf", 6: "gen3_6dof.urdf"}
"""dof -> the file name of the shipped Gen3 URDF."""


def urdf_text(name: str) -> str:
    """The text of a URDF shipped in `jaxdmp.robots` (e.g. 'gen3_7dof.urdf')."""
    return resources.files(__name__).joinpath(name).read_text()


@functools.cache
def _gen3(dof: int, x64: bool) -> Chain:
    # Keyed on x64 too: the chain's arrays take the default float precision at load time.
    return load_urdf(urdf_text(GEN3_URDFS[dof]))


def kinova_gen3(dof: int = 7) -> Chain:
    """The Kinova Gen3 chain, base_link ... end_effector_link (9 frames for 7 DOF, 8 for 6).

    Joint limits are the noetic ones (joints 2/4/6 of the 7-DOF arm +-2.24/+-2.57/+-2.09 rad;
    the others continuous). Cached: repeated calls return the same object.
    """
    dof = _checks.as_int("dof", dof)
    if dof not in GEN3_URDFS:
        raise ValueError(f"dof: must be one of {sorted(GEN3_URDFS)}, got {dof!r}")
    return _gen3(dof, bool(jax.config.jax_enable_x64))


# Capsules of the 7-DOF links, in each link's frame (p1, p2, radius), metres: fitted to
# Kinova's published link meshes (../shared/reference/kinova_gen3.md).
_GEN3_7DOF = (
    ("base_link", (-0.0043, 0.0, 0.0), (-0.0043, 0.0, 0.1638), 0.0508),
    ("shoulder_link", (0.0, -0.0069, -0.0171), (0.0, -0.0069, -0.1295), 0.0530),
    ("half_arm_1_link", (0.0, -0.2209, -0.0050), (0.0, 0.0028, -0.0206), 0.0475),
    ("half_arm_2_link", (0.0, -0.0041, -0.0215), (0.0, -0.0041, -0.2159), 0.0517),
    ("forearm_link", (0.0, -0.1894, -0.0072), (0.0, 0.0033, -0.0202), 0.0473),
    ("spherical_wrist_1_link", (0.0, -0.0096, -0.1070), (0.0, -0.0096, -0.0144), 0.0446),
    ("spherical_wrist_2_link", (0.0, -0.1091, 0.0027), (0.0, -0.0002, -0.0223), 0.0388),
    ("bracelet_link", (0.0, -0.0010, -0.0201), (0.0, -0.0010, -0.0644), 0.0385),
)
# The bracelet with Kinova's vision module (bracelet_with_vision_link): the default of
# `kinova_gen3_arm` (camera=True). It encloses both bracelet meshes; the table's own bracelet
# row encloses only the plain one (the vision module sticks out of it by up to 42.7 mm).
# tests/test_gen3_meshes.py checks every mesh vertex against these capsules.
GEN3_BRACELET_CAMERA = ((0.0, -0.0246, -0.0253), (0.0, -0.0246, -0.0644), 0.0621)
"""Capsule (p1, p2, radius), metres, of the bracelet with Kinova's vision module."""

# The 6-DOF arm has no published capsule table. Base, shoulder and bracelet are the same parts
# in the same frames as on the 7-DOF arm and keep its capsules; the other links get the segment
# from their own joint (the frame origin) to their child joint's origin (the xyz of the next
# joint in the 6-DOF table), with the radius of the 7-DOF link that carries the same actuator.
_GEN3_6DOF = (
    _GEN3_7DOF[0],
    _GEN3_7DOF[1],
    ("bicep_link", (0.0, 0.0, 0.0), (0.0, -0.41, 0.0), 0.0475),
    ("forearm_link", (0.0, 0.0, 0.0), (0.0, 0.20843, -0.006375), 0.0473),
    ("spherical_wrist_1_link", (0.0, 0.0, 0.0), (0.0, -0.00017505, -0.10593), 0.0446),
    ("spherical_wrist_2_link", (0.0, 0.0, 0.0), (0.0, 0.10593, -0.00017505), 0.0388),
    _GEN3_7DOF[7],
)

# Self-collision link pairs (indices into the capsule tables), found with
# jaxdmp.arm.derive_self_pairs(arm, n_samples=20000, seed=0) and re-derived by tests/test_arm.py:
# every non-adjacent pair, because with these capsules no non-adjacent pair overlaps at every
# configuration within the limits (with or without the camera). Some pairs are never far
# apart, though: base_link / half_arm_1_link (bicep_link on the 6-DOF arm) stay within 2.7 cm
# of each other (they touch at 1-2 % of configurations, near the joint-2 limits), and with the
# camera capsule spherical_wrist_1_link / bracelet_link within 3 cm; a monitor whose influence
# distance exceeds that sees them always active.
_GEN3_7DOF_PAIRS = (
    (0, 2), (0, 3), (0, 4), (0, 5), (0, 6), (0, 7), (1, 3), (1, 4), (1, 5), (1, 6), (1, 7),
    (2, 4), (2, 5), (2, 6), (2, 7), (3, 5), (3, 6), (3, 7), (4, 6), (4, 7), (5, 7),
)
_GEN3_6DOF_PAIRS = (
    (0, 2), (0, 3), (0, 4), (0, 5), (0, 6), (1, 3), (1, 4), (1, 5), (1, 6), (2, 4), (2, 5),
    (2, 6), (3, 5), (3, 6), (4, 6),
)
GEN3_CAPSULES = {7: _GEN3_7DOF, 6: _GEN3_6DOF}
"""dof -> the Gen3's link capsules: (link name, p1, p2, radius), metres, link frames."""
GEN3_SELF_PAIRS = {7: _GEN3_7DOF_PAIRS, 6: _GEN3_6DOF_PAIRS}
"""dof -> the Gen3's self-collision pairs of link indices."""
