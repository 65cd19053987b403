"""meshcat views: capsule arms, obstacles, goal and trails; rollout animations; HTML export.

Everything here works on host arrays (NumPy or JAX, converted to float64 NumPy) and imports
meshcat lazily, so `import jaxdmp.viz` costs nothing without the `jaxdmp[views]` extra.

meshcat 0.3.2 has no capsule primitive. A capsule is drawn as a node whose local frame puts the
segment on the +Y axis centred at the origin (meshcat's cylinder convention); under it sit a
cylinder of height |b - a| and two spheres at (0, -h/2, 0) and (0, +h/2, 0). Placing a capsule
is then a single rigid transform (`capsule_pose`), which is all an animation needs to move a link
of fixed length and radius. Primitives are used rather than a triangle mesh because they render
reliably in `static_html()` pages and keep the exported page small.

Scene layout under `path` (default "jaxdmp"): `arms/<i>/<j>` for link j of arm i,
`obstacles/<k>`, `goal`, `trails/<i>`. Units are metres (meshcat's world is Z-up).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator, Sequence

import numpy as np

from jaxdmp.superquadrics import surface_mesh

__all__ = [
    "ARM_COLORS",
    "GOAL_COLOR",
    "OBSTACLE_COLOR",
    "TRAIL_COLOR",
    "animate_rollout",
    "capsule_pose",
    "draw_boxes",
    "draw_superquadrics",
    "draw_capsules",
    "export_html",
    "meshcat_visualizer",
    "set_camera",
    "show_scene",
]

# Colours as 0xRRGGBB, one per group; arms cycle through ARM_COLORS.
ARM_COLORS = (0xE67E22, 0x8E44AD, 0x16A085, 0xF1C40F)  # orange, purple, teal, yellow
"""Arm colours, 0xRRGGBB; arms cycle through them."""
OBSTACLE_COLOR = 0xC0392B  # red
"""Obstacle colour, 0xRRGGBB."""
GOAL_COLOR = 0x27AE60  # green
"""Goal colour, 0xRRGGBB."""
TRAIL_COLOR = 0x111111  # near black
"""End-effector trail colour, 0xRRGGBB."""

# Segments shorter than this (metres) are spheres: no cylinder, identity rotation.
_TINY = 1e-12
# Link lengths may drift by this much over a rollout (float32 kinematics) and still be drawn
# as one rigid capsule: metres, plus a relative part.
_LENGTH_ATOL, _LENGTH_RTOL = 1e-4, 1e-3

_EXTRA_HINT = "install the optional views extra: pip install 'jaxdmp[views]'"


def _meshcat():
    """The meshcat modules, or an ImportError that names the extra."""
    try:
        import meshcat
        import meshcat.animation
        import meshcat.geometry
    except ImportError as err:
        raise ImportError(f"jaxdmp.viz needs meshcat; {_EXTRA_HINT}") from err
    return meshcat


# ------------------------------------------------------------------------- array helpers


def as_capsule_np(c, name: str = "capsules"):
    """(a, b, radius) as float64 NumPy arrays broadcast to batch shape (...), (..., 3).

    Accepts a `jaxdmp.Capsule` (or anything with `a`, `b`, `radius`) of NumPy or JAX arrays.
    """
    try:
        a, b, r = np.asarray(c.a, np.float64), np.asarray(c.b, np.float64), np.asarray(
            c.radius, np.float64)
    except AttributeError as err:
        raise TypeError(f"{name}: expected a jaxdmp.Capsule, got {type(c).__name__}") from err
    if a.shape[-1:] != (3,) or b.shape[-1:] != (3,):
        raise ValueError(f"{name}: a and b need a last axis of 3, got {a.shape} and {b.shape}")
    try:
        shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1], r.shape)
    except ValueError as err:
        raise ValueError(f"{name}: batch shapes {a.shape[:-1]}, {b.shape[:-1]}, {r.shape} "
                         "do not broadcast") from err
    a, b, r = (np.broadcast_to(a, (*shape, 3)), np.broadcast_to(b, (*shape, 3)),
               np.broadcast_to(r, shape))
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(np.isfinite(r))):
        raise ValueError(f"{name}: values must be finite")
    if np.any(r < 0):
        raise ValueError(f"{name}: radius must be >= 0")
    return a, b, r


def _points_np(x, name: str, ndim: int | None = None) -> np.ndarray:
    x = np.asarray(x, np.float64)
    if x.shape[-1:] != (3,) or (ndim is not None and x.ndim != ndim):
        want = f"{ndim}-d " if ndim is not None else ""
        raise ValueError(f"{name}: expected a {want}array with last axis 3, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: values must be finite")
    return x


def capsule_pose(a, b) -> np.ndarray:
    """Rigid transforms (..., 4, 4) placing meshcat's capsule frame on segments a -> b.

    The capsule frame has its segment on +Y, centred at the origin: the transform maps
    (0, -h/2, 0) to `a` and (0, +h/2, 0) to `b`, h = |b - a|. The rotation is the smallest one
    taking +Y onto b - a (Rodrigues), a half turn about X when b - a points exactly along -Y,
    and the identity for zero-length segments (spheres).

    Args:
        a: (..., 3) first segment endpoints, metres.
        b: (..., 3) second segment endpoints, metres.
    Returns:
        (..., 4, 4) float64 homogeneous transforms (world <- capsule frame).
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    a, b = np.broadcast_arrays(a, b)
    d = b - a
    h = np.linalg.norm(d, axis=-1)
    short = h <= _TINY
    u = d / np.where(short, 1.0, h)[..., None]
    u = np.where(short[..., None], [0.0, 1.0, 0.0], u)
    # Rodrigues for y -> u: R = c I + [k]x + (1 - c) n n^T with k = y x u = (u_z, 0, -u_x),
    # c = u_y, n = k / |k|. Written with n rather than k k^T / (1 + c): 1 + c cancels near -Y,
    # while n stays exact for any |k| > 0. At u = -Y exactly (|k| = 0) n falls back to X: a
    # half turn about X.
    c = u[..., 1]
    k = np.stack([u[..., 2], np.zeros_like(c), -u[..., 0]], axis=-1)
    kn = np.linalg.norm(k, axis=-1)
    n = np.where((kn > 0)[..., None], k / np.where(kn > 0, kn, 1.0)[..., None], [1.0, 0.0, 0.0])
    kx = np.zeros((*c.shape, 3, 3))
    kx[..., 0, 1], kx[..., 0, 2] = -k[..., 2], k[..., 1]
    kx[..., 1, 0], kx[..., 1, 2] = k[..., 2], -k[..., 0]
    kx[..., 2, 0], kx[..., 2, 1] = -k[..., 1], k[..., 0]
    rot = (c[..., None, None] * np.eye(3) + kx
           + (1.0 - c)[..., None, None] * n[..., :, None] * n[..., None, :])
    pose = np.zeros((*c.shape, 4, 4))
    pose[..., :3, :3] = rot
    pose[..., :3, 3] = 0.5 * (a + b)
    pose[..., 3, 3] = 1.0
    return pose


# --------------------------------------------------------------------------- drawing


def _material(color: int, opacity: float):
    mg = _meshcat().geometry
    return mg.MeshLambertMaterial(color=int(color), opacity=float(opacity))


def _set_capsule_shape(node, length: float, radius: float, color: int, opacity: float):
    """Cylinder + two spheres in the capsule frame of `node` (one sphere for a point)."""
    mg = _meshcat().geometry
    mat = _material(color, opacity)
    if length > _TINY:
        node["cylinder"].set_object(mg.Cylinder(length, radius), mat)
        for name, y in (("end_a", -0.5 * length), ("end_b", 0.5 * length)):
            node[name].set_object(mg.Sphere(radius), mat)
            tf = np.eye(4)
            tf[1, 3] = y
            node[name].set_transform(tf)
    else:
        node["end_a"].set_object(mg.Sphere(radius), mat)


def draw_capsules(vis, capsules, path: str, color: int = ARM_COLORS[0], *,
                  opacity: float = 1.0, mask=None) -> list[str]:
    """Draws capsules under `vis[path]/<i>` (i over the flattened batch).

    Args:
        vis: a `meshcat.Visualizer`.
        capsules: Capsule with any batch shape (...), metres.
        path: meshcat path (relative to `vis`) of the group.
        color: 0xRRGGBB.
        opacity: in (0, 1]; below 1 the material is transparent.
        mask: optional bool (...) array; False entries are not drawn.
    Returns:
        The node names (relative to `vis[path]`) that were drawn, in flattened order.
    """
    a, b, r = as_capsule_np(capsules)
    a, b, r = a.reshape(-1, 3), b.reshape(-1, 3), r.reshape(-1)
    keep = np.ones(r.shape, bool) if mask is None else np.broadcast_to(
        np.asarray(mask, bool), np.shape(capsules.radius)).reshape(-1)
    poses = capsule_pose(a, b)
    lengths = np.linalg.norm(b - a, axis=-1)
    group = vis[path]
    names = []
    for i in np.flatnonzero(keep):
        node = group[str(i)]
        _set_capsule_shape(node, lengths[i], r[i], color, opacity)
        node.set_transform(poses[i])
        names.append(str(i))
    return names


def draw_boxes(vis, boxes, path: str, color: int = 0x888888, *, opacity: float = 1.0,
               mask=None) -> list[str]:
    """Draws oriented boxes (`jaxdmp.boxes.Box`, any batch shape) under `vis[path]/<i>`.

    Args:
        vis: a `meshcat.Visualizer`.
        boxes: Box (...), metres.
        path: meshcat path.
        color: 0xRRGGBB.
        opacity: in (0, 1].
        mask: optional bool (...); False: not drawn.
    Returns:
        The node names drawn, in flattened order.
    """
    mg = _meshcat().geometry
    h = np.asarray(boxes.half_extents, np.float64).reshape(-1, 3)
    return _draw_posed(vis, boxes, path, color, opacity, mask, (h,), "boxes",
                       lambda i: mg.Box(2.0 * np.maximum(h[i], _TINY)))


def _draw_posed(vis, solid, path, color, opacity, mask, shape, what, geometry) -> list[str]:
    """Draws posed solids (a `center` (..., 3) and `rotation` (..., 3, 3)) under
    `vis[path]/<i>`: `geometry(i)` is solid i's meshcat geometry in its body frame; `shape`
    holds the per-solid shape arrays, checked finite with the pose."""
    c = np.asarray(solid.center, np.float64).reshape(-1, 3)
    rot = np.asarray(solid.rotation, np.float64).reshape(-1, 3, 3)
    if not all(np.all(np.isfinite(v)) for v in (c, rot, *shape)):
        raise ValueError(f"{what}: non-finite values")
    keep = np.ones(c.shape[0], bool) if mask is None else np.broadcast_to(
        np.asarray(mask, bool), np.shape(solid.center)[:-1]).reshape(-1)
    names = []
    for i in np.flatnonzero(keep):
        node = vis[path][str(i)]
        node.set_object(geometry(i), _material(color, opacity))
        tf = np.eye(4)
        tf[:3, :3], tf[:3, 3] = rot[i], c[i]
        node.set_transform(tf)
        names.append(str(i))
    return names


def draw_superquadrics(vis, sq, path: str, color: int = 0x888888, *, opacity: float = 1.0,
                       mask=None) -> list[str]:
    """Draws superquadrics (`jaxdmp.superquadrics.Superquadric`, any batch shape) as surface
    meshes under `vis[path]/<i>`.

    Args:
        vis: a `meshcat.Visualizer`.
        sq: Superquadric (...), metres.
        path: meshcat path.
        color: 0xRRGGBB.
        opacity: in (0, 1].
        mask: optional bool (...); False: not drawn.
    Returns:
        The node names drawn, in flattened order.
    """
    mg = _meshcat().geometry
    h = np.asarray(sq.semi_axes, np.float64).reshape(-1, 3)
    e = np.asarray(sq.exponents, np.float64).reshape(-1, 2)

    def mesh(i):
        verts, faces = surface_mesh(np.maximum(h[i], _TINY), np.clip(e[i], 0.01, 1.99))
        return mg.TriangularMeshGeometry(verts, faces)

    return _draw_posed(vis, sq, path, color, opacity, mask, (h, e), "superquadrics", mesh)


def _arm_list(arm_capsules) -> list:
    """Arms as a list of Capsules of batch (L,): a Capsule (L,) / (A, L) or a sequence."""
    if arm_capsules is None:
        return []
    if isinstance(arm_capsules, Sequence):
        return list(arm_capsules)
    nd = np.ndim(arm_capsules.radius)
    if nd <= 1:
        return [arm_capsules]
    if nd == 2:
        return [arm_capsules[i] for i in range(np.shape(arm_capsules.radius)[0])]
    raise ValueError("arm_capsules: expected batch (L,) or (A, L), got "
                     f"{np.shape(arm_capsules.radius)}")


def _draw_line(vis, path: str, points: np.ndarray, color: int) -> None:
    mg = _meshcat().geometry
    # PointsGeometry wants (3, N) float32.
    geom = mg.PointsGeometry(np.ascontiguousarray(points.T, np.float32))
    vis[path].set_object(mg.Line(geom, mg.LineBasicMaterial(color=int(color), linewidth=2.0)))


def show_scene(vis, arm_capsules=None, obstacles=None, goal=None, trail=None, *,
               obstacle_mask=None, path: str = "jaxdmp", goal_radius: float = 0.03,
               obstacle_opacity: float = 0.6, arm_colors: Sequence[int] = ARM_COLORS,
               clear: bool = True, boxes=None, box_mask=None, superquadrics=None,
               superquadric_mask=None) -> None:
    """Draws a static scene: arms, obstacles, goal and end-effector trail(s).

    Args:
        vis: a `meshcat.Visualizer`.
        arm_capsules: Capsule (L,) for one arm, (A, L) for several, or a list of Capsules (L_i,).
        obstacles: Capsule (O,) (spheres are zero-length capsules), metres.
        goal: (3,) goal position, metres; drawn as a sphere of `goal_radius`.
        trail: (T, 3) path, or (A, T, 3) / a list of (T_i, 3), one per arm; drawn as lines.
        obstacle_mask: optional bool (O,); False obstacles are not drawn.
        path: meshcat path of the scene; with `clear` it is deleted first.
        boxes: optional Box (B,) obstacles (`Obstacles.boxes`), drawn under
            `<path>/boxes/<k>`.
        box_mask: optional bool (B,) mask of `boxes`.
        superquadrics: optional Superquadric (S,) obstacles (`Obstacles.superquadrics`),
            drawn under `<path>/superquadrics/<k>`.
        superquadric_mask: optional bool (S,) mask of `superquadrics`.
    """
    _meshcat()
    if clear:
        vis[path].delete()
    for i, arm in enumerate(_arm_list(arm_capsules)):
        draw_capsules(vis, arm, f"{path}/arms/{i}", arm_colors[i % len(arm_colors)])
    if obstacles is not None:
        draw_capsules(vis, obstacles, f"{path}/obstacles", OBSTACLE_COLOR,
                      opacity=obstacle_opacity, mask=obstacle_mask)
    if boxes is not None:
        draw_boxes(vis, boxes, f"{path}/boxes", OBSTACLE_COLOR, opacity=obstacle_opacity,
                   mask=box_mask)
    if superquadrics is not None:
        draw_superquadrics(vis, superquadrics, f"{path}/superquadrics", OBSTACLE_COLOR,
                           opacity=obstacle_opacity, mask=superquadric_mask)
    if goal is not None:
        _draw_goal(vis, f"{path}/goal", _points_np(goal, "goal", 1), goal_radius)
    if trail is not None:
        for i, tr in enumerate(_trail_list(trail)):
            _draw_line(vis, f"{path}/trails/{i}", _points_np(tr, "trail", 2), TRAIL_COLOR)


def _trail_list(trail) -> list:
    """A (T, 3) trail, an (A, T, 3) stack or a list of (T_i, 3) arrays, as a list."""
    if isinstance(trail, (list, tuple)) and all(np.ndim(x) == 2 for x in trail):
        return list(trail)
    nd = np.ndim(trail)
    if nd == 2:
        return [trail]
    if nd == 3:
        return list(np.asarray(trail))
    raise ValueError(f"trail: expected (T, 3), (A, T, 3) or a list of (T, 3), got ndim {nd}")


def _draw_goal(vis, path: str, goal: np.ndarray, radius: float) -> None:
    mg = _meshcat().geometry
    vis[path].set_object(mg.Sphere(radius), _material(GOAL_COLOR, 1.0))
    tf = np.eye(4)
    tf[:3, 3] = goal
    vis[path].set_transform(tf)


def _check_rigid(name: str, a, b, r) -> None:
    """Lengths and radii must be constant over the leading (time) axis: only poses animate."""
    length = np.linalg.norm(b - a, axis=-1)
    drift = np.ptp(length, axis=0)
    tol = _LENGTH_ATOL + _LENGTH_RTOL * np.max(length, axis=0)
    if np.any(drift > tol):
        raise ValueError(f"{name}: capsule lengths change over time by up to "
                         f"{float(np.max(drift)):.3g} m; an animation moves rigid capsules only")
    if np.any(np.ptp(r, axis=0) > 1e-9 + 1e-6 * np.max(r, axis=0)):
        raise ValueError(f"{name}: capsule radii must be constant over time")


def animate_rollout(vis, link_capsules, obstacles=None, goal=None, ee_trail=None, *,
                    fps: float = 30.0, obstacle_mask=None, path: str = "jaxdmp",
                    goal_radius: float = 0.03, obstacle_opacity: float = 0.6,
                    arm_colors: Sequence[int] = ARM_COLORS, play: bool = True,
                    repetitions: int = 1) -> None:
    """Draws the first frame of a rollout and animates it with `meshcat.animation`.

    Each capsule is drawn once (its shape from frame 0) and then only its transform is keyed per
    frame, so link and obstacle capsules must keep their length and radius over time.

    Args:
        vis: a `meshcat.Visualizer`.
        link_capsules: Capsule (T, L) for one arm or (T, A, L) for several, metres.
        obstacles: Capsule (O,) for static obstacles or (T, O) for moving ones.
        goal: (3,) fixed or (T, 3) moving goal, metres.
        ee_trail: (T, 3) end-effector path, or (T, A, 3) one per arm; drawn whole, as lines.
        fps: frames per second of playback (one rollout step per frame).
        obstacle_mask: optional bool (O,); False obstacles are not drawn.
        play: passed to `set_animation`.
        repetitions: passed to `set_animation`.
    """
    mc = _meshcat()
    la, lb, lr = as_capsule_np(link_capsules, "link_capsules")
    if lr.ndim == 2:
        la, lb, lr = la[:, None], lb[:, None], lr[:, None]
    if lr.ndim != 3:
        raise ValueError(f"link_capsules: expected batch (T, L) or (T, A, L), got {lr.shape}")
    n_t, n_arms = lr.shape[:2]
    _check_rigid("link_capsules", la, lb, lr)

    oa = ob = None
    if obstacles is not None:
        oa, ob, orad = as_capsule_np(obstacles, "obstacles")
        if orad.ndim == 1:
            oa, ob, orad = (np.broadcast_to(x, (n_t, *x.shape)) for x in (oa, ob, orad))
        if orad.ndim != 2 or orad.shape[0] != n_t:
            raise ValueError(f"obstacles: expected batch (O,) or (T={n_t}, O), got {orad.shape}")
        _check_rigid("obstacles", oa, ob, orad)
    goals = None
    if goal is not None:
        goals = _points_np(goal, "goal")
        goals = np.broadcast_to(goals, (n_t, 3)) if goals.ndim == 1 else goals
        if goals.shape != (n_t, 3):
            raise ValueError(f"goal: expected (3,) or (T={n_t}, 3), got {goals.shape}")
    trails = None
    if ee_trail is not None:
        tr = _points_np(ee_trail, "ee_trail")
        trails = [tr] if tr.ndim == 2 else [tr[:, i] for i in range(tr.shape[1])]

    show_scene(vis, [_FrameCapsule(la[0, i], lb[0, i], lr[0, i]) for i in range(n_arms)],
               None if oa is None else _FrameCapsule(oa[0], ob[0], orad[0]),
               None if goals is None else goals[0], trails, obstacle_mask=obstacle_mask,
               path=path, goal_radius=goal_radius, obstacle_opacity=obstacle_opacity,
               arm_colors=arm_colors)

    anim = mc.animation.Animation(default_framerate=fps)
    link_poses = capsule_pose(la, lb)  # (T, A, L, 4, 4)
    obs_poses = None if oa is None else capsule_pose(oa, ob)
    keep = (None if oa is None else np.ones(oa.shape[1], bool) if obstacle_mask is None
            else np.broadcast_to(np.asarray(obstacle_mask, bool), (oa.shape[1],)))
    for t in range(n_t):
        with anim.at_frame(vis, t) as frame:
            for i in range(n_arms):
                for j in range(lr.shape[2]):
                    frame[f"{path}/arms/{i}/{j}"].set_transform(link_poses[t, i, j])
            if obs_poses is not None:
                for k in np.flatnonzero(keep):
                    frame[f"{path}/obstacles/{k}"].set_transform(obs_poses[t, k])
            if goals is not None:
                tf = np.eye(4)
                tf[:3, 3] = goals[t]
                frame[f"{path}/goal"].set_transform(tf)
    vis.set_animation(anim, play=play, repetitions=repetitions)


class _FrameCapsule:
    """A capsule slice as plain arrays (avoids building JAX arrays for one frame)."""

    def __init__(self, a, b, radius):
        self.a, self.b, self.radius = a, b, radius


def set_camera(vis, position) -> None:
    """Moves the default camera to world `position` (3,), metres; it keeps looking at the origin.

    meshcat's camera lives in a Y-up frame rotated +90 degrees about X, so world (x, y, z) is
    (x, z, -y) there.
    """
    p = _points_np(position, "position", 1)
    vis["/Cameras/default/rotated/<object>"].set_property(
        "position", [float(p[0]), float(p[2]), float(-p[1])])


def export_html(vis, path: str | os.PathLike) -> str:
    """Writes the self-contained page `vis.static_html()` to `path`; returns the path."""
    html = vis.static_html()
    path = os.fspath(path)
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    with open(path, "w", encoding="utf-8") as f:
        f.write(html)
    return path


@contextlib.contextmanager
def meshcat_visualizer(quiet: bool = True) -> Iterator:
    """A `meshcat.Visualizer()` whose zmq server subprocess is always killed on exit.

    Never call `vis.wait()` on it (later calls hang). With `quiet`, meshcat's start-up banner
    (the viewer URL, also available as `vis.url()`) is not printed.
    """
    mc = _meshcat()
    with open(os.devnull, "w") as devnull, contextlib.redirect_stdout(
            devnull if quiet else sys.stdout):
        vis = mc.Visualizer()
    try:
        yield vis
    finally:
        window = vis.window
        with contextlib.suppress(Exception):
            window.zmq_socket.close(linger=0)
        proc = getattr(window, "server_proc", None)
        if proc is not None:
            proc.kill()
            try:
                proc.wait(timeout=10)
            finally:
                for stream in (proc.stdout, proc.stderr):
                    if stream is not None:
                        stream.close()
