"""The Gen3 capsules against Kinova's own link meshes (the manufacturer's geometry).

Independent reference: Kinova's official URDFs and binary STL meshes in
../shared/reference/kinova_gen3_official (read here with NumPy), each vertex placed in its
link's frame by the URDF's visual origin, and its distance to the link's capsule axis by brute
force (point-segment in NumPy).
"""

import math
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import jaxdmp

OFFICIAL = Path(__file__).resolve().parents[2] / "shared/reference/kinova_gen3_official"
URDFS = {True: "GEN3-7DOF-VISION_ARM_URDF_V12.urdf",
         False: "GEN3-7DOF-NOVISION_FOR_URDF_ARM_V12.urdf"}
TOL = 2e-4  # m: the tolerance (the fitted capsules cover the meshes to 0.06 mm)

pytestmark = pytest.mark.skipif(
    not (OFFICIAL / "meshes").is_dir(),
    reason=f"Kinova's official Gen3 meshes not found at {OFFICIAL} (the shared reference "
           "directory beside the repository)")


def read_stl(path: Path) -> np.ndarray:
    """(3 n, 3) float64 vertices of a binary STL (80-byte header, count, 50-byte records)."""
    data = path.read_bytes()
    (n,) = struct.unpack("<I", data[80:84])
    assert len(data) == 84 + 50 * n, f"{path.name} is not a binary STL"
    rec = np.frombuffer(data, np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)),
                                        ("attr", "<u2")]), count=n, offset=84)
    return rec["v"].reshape(-1, 3).astype(np.float64)


def rpy_matrix(r, p, y):
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), \
        math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def link_meshes(camera: bool) -> dict:
    """{link name: (n, 3) mesh vertices in the link's frame} from Kinova's URDF (the visual
    mesh, which is also the collision mesh there, placed by the visual origin)."""
    root = ET.parse(OFFICIAL / "urdf" / URDFS[camera]).getroot()
    out = {}
    for link in root.iter("link"):
        visual = link.find("visual")
        if visual is None or visual.find("geometry/mesh") is None:
            continue
        name = Path(visual.find("geometry/mesh").get("filename")).name
        origin = visual.find("origin")
        xyz = np.fromstring(origin.get("xyz", "0 0 0"), sep=" ") if origin is not None \
            else np.zeros(3)
        rpy = np.fromstring(origin.get("rpy", "0 0 0"), sep=" ") if origin is not None \
            else np.zeros(3)
        out[link.get("name")] = read_stl(OFFICIAL / "meshes" / name) @ rpy_matrix(*rpy).T + xyz
    return out


def excess(vertices, a, b, r) -> float:
    """Largest distance (m) by which a vertex lies outside the capsule (a, b, r)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = b - a
    t = np.clip((vertices - a) @ d / (d @ d), 0.0, 1.0) if d @ d > 0 else 0.0
    return float(np.max(np.linalg.norm(vertices - (a + np.multiply.outer(t, d)), axis=-1)) - r)


@pytest.fixture(scope="module")
def meshes():
    return {cam: link_meshes(cam) for cam in (True, False)}


def test_vision_bracelet_is_the_default():
    default, vision = jaxdmp.kinova_gen3_arm(), jaxdmp.kinova_gen3_arm(camera=True)
    np.testing.assert_array_equal(default.local_capsules.radius, vision.local_capsules.radius)
    np.testing.assert_array_equal(default.local_capsules.a, vision.local_capsules.a)


@pytest.mark.parametrize("camera", [True, False])
def test_every_mesh_vertex_inside_its_capsule(meshes, camera):
    arm = jaxdmp.kinova_gen3_arm(camera=camera)
    caps = arm.local_capsules
    by_link = meshes[camera]
    assert set(by_link) == set(arm.link_names)  # every meshed link has a capsule, and back
    out = {name: excess(by_link[name], caps.a[i], caps.b[i], float(caps.radius[i]))
           for i, name in enumerate(arm.link_names)}
    bad = {k: f"{1e3 * v:.3f} mm" for k, v in out.items() if v > TOL}
    assert not bad, f"mesh vertices outside their capsule: {bad}"
    # A meaningful fit, not a huge capsule: each one touches its mesh to within 1 mm.
    assert all(v > -1e-3 for v in out.values()), out


def test_slim_bracelet_misses_the_vision_module(meshes):
    # The check can fail: the no-vision capsule against the vision bracelet's mesh.
    slim = jaxdmp.kinova_gen3_arm(camera=False).local_capsules
    v = meshes[True]["bracelet_link"]
    assert excess(v, slim.a[-1], slim.b[-1], float(slim.radius[-1])) > 0.04
