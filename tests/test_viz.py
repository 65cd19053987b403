"""meshcat views: capsule transform maths, animation keys, server teardown, and a real
headless-browser render of the exported static HTML."""

import os
import pathlib
import shutil
import signal
import subprocess
import sys

import matplotlib.colors as mcolors
import matplotlib.image as mimage
import numpy as np
import pytest

from jaxdmp.geometry import Capsule
from jaxdmp.viz import (
    ARM_COLORS,
    GOAL_COLOR,
    OBSTACLE_COLOR,
    animate_rollout,
    capsule_pose,
    draw_capsules,
    export_html,
    meshcat_visualizer,
    set_camera,
    show_scene,
)

# ------------------------------------------------------------------ capsule transform maths


def _check_pose(a, b):
    pose = capsule_pose(a, b)
    h = np.linalg.norm(b - a, axis=-1)
    ends = np.zeros((*h.shape, 2, 4))
    ends[..., 0, 1], ends[..., 1, 1] = -0.5 * h, 0.5 * h
    ends[..., 3] = 1.0
    mapped = np.einsum("...ij,...kj->...ki", pose, ends)[..., :3]
    np.testing.assert_allclose(mapped[..., 0, :], a, atol=1e-12)
    np.testing.assert_allclose(mapped[..., 1, :], b, atol=1e-12)
    rot = pose[..., :3, :3]
    eye = np.broadcast_to(np.eye(3), rot.shape)
    np.testing.assert_allclose(np.swapaxes(rot, -1, -2) @ rot, eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_array_equal(pose[..., 3, :], np.broadcast_to([0, 0, 0, 1.0],
                                                                   pose[..., 3, :].shape))


def test_capsule_pose_random_segments():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 7, 3))
    b = a + rng.normal(size=(5, 7, 3)) * rng.uniform(0.01, 2.0, size=(5, 7, 1))
    _check_pose(a, b)


@pytest.mark.parametrize("direction", [
    [0, 1, 0], [0, -1, 0], [1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1],
    [1e-13, -1, 0], [0, -1, 1e-7], [3e-5, -1, -2e-5],
])
def test_capsule_pose_axis_aligned(direction):
    a = np.array([0.3, -0.2, 0.5])
    for length in (0.7, 1e-3):
        _check_pose(a, a + length * np.asarray(direction, float) / np.linalg.norm(direction))


def test_capsule_pose_zero_length_is_translation():
    a = np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0]])
    pose = capsule_pose(a, a)
    np.testing.assert_array_equal(pose[:, :3, :3], np.broadcast_to(np.eye(3), (2, 3, 3)))
    np.testing.assert_array_equal(pose[:, :3, 3], a)


def test_capsule_pose_is_minimal_rotation():
    # The rotation taking +Y onto u about the axis Y x u: vectors along that axis are fixed.
    rng = np.random.default_rng(1)
    u = rng.normal(size=(20, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    rot = capsule_pose(np.zeros_like(u), u)[:, :3, :3]
    axis = np.cross([0.0, 1.0, 0.0], u)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", rot, axis), axis, atol=1e-12)


# -------------------------------------------------------------------------------- scenes


def _arm(base=(0.0, 0.0, 0.0), reach=0.4):
    base = np.asarray(base, float)
    joints = base + np.array([[0, 0, 0], [0, 0, 0.4], [0, 0, 0.8], [reach, 0, 0.8]])
    return Capsule(joints[:-1], joints[1:], np.array([0.07, 0.06, 0.05]))


def _obstacles():
    return Capsule(np.array([[0.35, 0.3, 0.3], [-0.25, -0.3, 0.5], [0.4, -0.3, 0.2]]),
                   np.array([[0.35, 0.3, 0.3], [-0.25, 0.25, 0.5], [0.4, -0.3, 0.2]]),
                   np.array([0.12, 0.08, 0.1]))


def _rollout(n_t=12):
    """Link capsules (T, L) of a planar arm turning about z: rigid links, moving joints."""
    ang = np.linspace(0.0, np.pi / 2, n_t)
    rot = np.stack([np.stack([np.cos(ang), -np.sin(ang), 0 * ang], -1),
                    np.stack([np.sin(ang), np.cos(ang), 0 * ang], -1),
                    np.stack([0 * ang, 0 * ang, 0 * ang + 1], -1)], -2)  # (T, 3, 3)
    arm = _arm()
    a = np.einsum("tij,lj->tli", rot, arm.a)
    b = np.einsum("tij,lj->tli", rot, arm.b)
    return Capsule(a, b, np.broadcast_to(arm.radius, (n_t, 3))), b[:, -1]


@pytest.fixture(scope="module")
def vis():
    with meshcat_visualizer() as v:
        yield v
    assert v.window.server_proc.poll() is not None


def test_visualizer_server_is_killed_even_on_error():
    with pytest.raises(RuntimeError, match="boom"), meshcat_visualizer() as v:
        proc = v.window.server_proc
        assert proc.poll() is None
        raise RuntimeError("boom")
    assert proc.poll() is not None
    with pytest.raises(ProcessLookupError):
        os.kill(proc.pid, 0)  # reaped, not a zombie


def test_missing_meshcat_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "meshcat", None)
    with pytest.raises(ImportError, match=r"jaxdmp\[views\]"), meshcat_visualizer():
        pass


def test_draw_capsules_mask_and_export(vis, tmp_path):
    obs = _obstacles()
    names = draw_capsules(vis, obs, "t_mask", OBSTACLE_COLOR, mask=np.array([True, False, True]))
    assert names == ["0", "2"]
    path = export_html(vis, tmp_path / "sub" / "scene.html")
    assert os.path.getsize(path) > 100_000  # the viewer's JavaScript is inlined
    with open(path, encoding="utf-8") as f:
        html = f.read()
    assert "MeshCat.Viewer" in html and "<script src" not in html
    vis["t_mask"].delete()


def test_animation_keys_reconstruct_link_endpoints(vis, monkeypatch):
    caps, ee = _rollout()
    captured = {}
    monkeypatch.setattr(type(vis), "set_animation",
                        lambda self, anim, **kw: captured.update(anim=anim, kw=kw))
    goal = np.stack([np.linspace(0.3, 0.5, 12), np.zeros(12), np.full(12, 0.6)], -1)
    animate_rollout(vis, caps, _obstacles(), goal, ee, fps=10, path="t_anim", play=False)
    anim = captured["anim"].lower()
    clips = {c["path"]: c["clip"] for c in anim}
    assert captured["kw"] == {"play": False, "repetitions": 1}
    h = np.linalg.norm(caps.b - caps.a, axis=-1)[0]
    for j in range(3):
        clip = clips[f"/meshcat/t_anim/arms/0/{j}"]
        assert clip["fps"] == 10
        tracks = {tr["name"]: tr["keys"] for tr in clip["tracks"]}
        pos = np.array([k["value"] for k in tracks[".position"]])
        quat = np.array([k["value"] for k in tracks[".quaternion"]])  # three.js: x, y, z, w
        assert [k["time"] for k in tracks[".position"]] == list(range(12))
        x, y, z, w = quat.T
        # Column 1 of the rotation matrix of a unit quaternion (the image of +Y).
        ry = np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], -1)
        np.testing.assert_allclose(pos - 0.5 * h[j] * ry, caps.a[:, j], atol=1e-9)
        np.testing.assert_allclose(pos + 0.5 * h[j] * ry, caps.b[:, j], atol=1e-9)
    goal_pos = {tr["name"]: tr["keys"] for tr in clips["/meshcat/t_anim/goal"]["tracks"]}
    np.testing.assert_allclose([k["value"] for k in goal_pos[".position"]], goal)
    assert "/meshcat/t_anim/obstacles/0" in clips
    vis["t_anim"].delete()


def test_animation_rejects_stretching_links(vis):
    caps, _ = _rollout()
    stretched = Capsule(caps.a, caps.b * np.linspace(1.0, 1.5, 12)[:, None, None], caps.radius)
    with pytest.raises(ValueError, match="lengths change"):
        animate_rollout(vis, stretched)


# ------------------------------------------------------------------ real headless browser

# --virtual-time-budget makes the capture deterministic (the page, animation included, has run
# 3 s of virtual time); --timeout bounds the real time should virtual time stall, which
# Chromium rarely does on pages that render every frame; a stalled run is retried.
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
                  "--enable-unsafe-swiftshader", "--hide-scrollbars", "--no-first-run",
                  "--mute-audio", "--window-size=800,600", "--virtual-time-budget=3000",
                  "--timeout=10000"]


def _run_chromium(exe, args, log, timeout):
    """Runs chromium in a session of its own; True when it exited in time."""
    with open(log, "ab") as err:
        proc = subprocess.Popen([exe, *args], stdout=subprocess.DEVNULL, stderr=err,
                                start_new_session=True)
        try:
            proc.wait(timeout=timeout)
            return True
        except subprocess.TimeoutExpired:
            return False
        finally:
            # Chromium's helpers share its session: take down that group, and only it.
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()


def _screenshot(html_path, tmp_path, attempts=3):
    html_path = pathlib.Path(html_path)
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    assert exe, "chromium is missing: `make browser` (or apt-get install -y chromium)"
    png, log = tmp_path / "shot.png", tmp_path / "chromium.log"
    for i in range(attempts):
        png.unlink(missing_ok=True)
        args = [*CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / f'profile{i}'}",
                f"--screenshot={png}", html_path.as_uri()]
        if _run_chromium(exe, args, log, timeout=30) and png.exists():
            break
    assert png.exists(), f"no screenshot; chromium log:\n{log.read_text()[-2000:]}"
    return mimage.imread(png)[..., :3]


def _hue_pixels(img, color: int, width=0.03):
    """Pixels whose hue is that of `color` (0xRRGGBB), saturated and not dark."""
    rgb = np.array([(color >> 16) & 255, (color >> 8) & 255, color & 255]) / 255.0
    hue = mcolors.rgb_to_hsv(rgb)[0]
    hsv = mcolors.rgb_to_hsv(img)
    dh = np.abs((hsv[..., 0] - hue + 0.5) % 1.0 - 0.5)
    return int(np.sum((dh < width) & (hsv[..., 1] > 0.35) & (hsv[..., 2] > 0.15)))


def _assert_rendered(img, arms=1):
    n = img.shape[0] * img.shape[1]
    assert img.std() > 0.05
    assert len(np.unique((img * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 200
    for i in range(arms):
        assert _hue_pixels(img, ARM_COLORS[i]) > 0.005 * n, f"arm {i} not visible"
    assert _hue_pixels(img, OBSTACLE_COLOR) > 0.005 * n, "obstacles not visible"
    assert _hue_pixels(img, GOAL_COLOR) > 100, "goal not visible"


def test_static_html_renders_in_headless_chromium(vis, tmp_path):
    trail = np.stack([np.linspace(0.4, 0.5, 20), np.linspace(0, -0.2, 20), np.full(20, 0.8)], 1)
    show_scene(vis, [_arm(), _arm(base=(0.0, 0.8, 0.0))], _obstacles(),
               goal=np.array([0.5, -0.2, 0.6]), trail=trail, goal_radius=0.06)
    set_camera(vis, [1.3, 1.1, 1.0])
    html = export_html(vis, tmp_path / "scene.html")
    _assert_rendered(_screenshot(html, tmp_path), arms=2)


def test_boxes_render_in_headless_chromium(vis, tmp_path):
    """Box obstacles alone (no capsule obstacles): the obstacle colour is on the page."""
    from jaxdmp.boxes import box

    table = box(np.array([[0.6, 0.0, 0.2], [0.0, 0.6, 0.5]]),
                np.array([[0.3, 0.4, 0.02], [0.1, 0.1, 0.25]]))
    show_scene(vis, _arm(), None, goal=np.array([0.5, -0.2, 0.6]), goal_radius=0.06,
               boxes=table, box_mask=np.array([True, True]))
    set_camera(vis, [1.3, 1.1, 1.0])
    html = export_html(vis, tmp_path / "boxes.html")
    _assert_rendered(_screenshot(html, tmp_path))


def test_superquadric_mesh_lies_on_the_surface():
    """Every vertex of the drawn mesh satisfies Barr's inside-outside function F = 1, and
    the triangles index the vertices (a closed fan at each pole)."""
    from jaxdmp.superquadrics import surface_mesh

    for semi, e in (((0.3, 0.2, 0.1), (1.0, 1.0)), ((0.1, 0.05, 0.2), (0.3, 1.6))):
        verts, faces = surface_mesh(semi, e, 12)
        a, b, c = semi
        inner = np.abs(verts[:, 0] / a) ** (2 / e[1]) + np.abs(verts[:, 1] / b) ** (2 / e[1])
        f = inner ** (e[1] / e[0]) + np.abs(verts[:, 2] / c) ** (2 / e[0])
        np.testing.assert_allclose(f, 1.0, atol=1e-9)
        assert faces.min() == 0 and faces.max() == len(verts) - 1
        # Each edge of a closed surface is shared by exactly two triangles.
        edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]),
                        axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        assert np.all(counts == 2)
        # Wound counter-clockwise from outside: the signed volume is positive.
        v = verts[faces]
        assert np.sum(np.linalg.det(v)) / 6.0 > 0
    # The ellipsoid's mesh volume converges to 4/3 pi a b c from below (inscribed).
    verts, faces = surface_mesh((0.3, 0.2, 0.1), (1.0, 1.0), 60)
    vol = np.sum(np.linalg.det(verts[faces])) / 6.0
    assert 0.995 * (4 / 3) * np.pi * 0.006 < vol < (4 / 3) * np.pi * 0.006


def test_superquadrics_render_in_headless_chromium(vis, tmp_path):
    """Superquadric obstacles alone: the obstacle colour is on the page."""
    from jaxdmp.superquadrics import superquadric

    sq = superquadric(np.array([[0.6, 0.0, 0.3], [0.0, 0.6, 0.5]]),
                      np.array([[0.2, 0.3, 0.1], [0.1, 0.1, 0.25]]),
                      np.array([[1.0, 1.0], [0.4, 0.4]]))
    show_scene(vis, _arm(), None, goal=np.array([0.5, -0.2, 0.6]), goal_radius=0.06,
               superquadrics=sq, superquadric_mask=np.array([True, True]))
    set_camera(vis, [1.3, 1.1, 1.0])
    html = export_html(vis, tmp_path / "superquadrics.html")
    _assert_rendered(_screenshot(html, tmp_path))


def test_animation_html_renders_in_headless_chromium(tmp_path):
    caps, ee = _rollout()
    # A visualizer of its own: the animation stays on the scene root until replaced.
    with meshcat_visualizer() as v:
        animate_rollout(v, caps, _obstacles(), np.array([0.0, 0.5, 0.6]), ee, fps=10,
                        goal_radius=0.06)
        set_camera(v, [1.3, 1.1, 1.0])
        html = export_html(v, tmp_path / "anim.html")
    # The page plays the 1.2 s clip within the 3 s virtual-time budget: the arm is drawn
    # wherever the clip leaves it.
    _assert_rendered(_screenshot(html, tmp_path))


def test_blank_page_fails_the_render_check(tmp_path):
    # The check itself must be able to fail: an empty meshcat scene has no capsule colours.
    with meshcat_visualizer() as v:
        export_html(v, tmp_path / "empty.html")
    img = _screenshot(tmp_path / "empty.html", tmp_path)
    with pytest.raises(AssertionError):
        _assert_rendered(img)
