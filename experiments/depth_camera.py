"""New: a synthetic depth camera: render primitives, back-project, avoid (issue 21).

A tabletop cell in front of a Gen3: a table top (a box), a tall box and a ball on it. A
pinhole depth camera (120 x 90 pixels, 60 degrees horizontal field of view, 2 mm Gaussian
depth noise) looks at the table from the front right; its depth image is rendered by exact
ray casting of the primitives (ray-sphere roots, ray-box slabs), back-projected through the
intrinsics to a point cloud, and reduced to one covering sphere per occupied 3 cm voxel
(`jaxdmp.point_clouds.voxel_spheres`): the obstacle set of the whole-arm safety layer.
The arm reaches from its forward pose to seeded goals above the table behind the objects (the
straight line from the hand passes within 3 cm of the ball or the tall box; each goal at least
10 cm from every primitive: the voxel spheres reach up to 2.6 cm beyond a surface and the
dampers stop 2 cm before them), once blind (no obstacles), once with the camera's spheres,
and once with the space 9 cm behind every return filled too (the occluded "shadow" treated as
occupied: one camera never sees the faces turned away from it). Contacts are counted against
the TRUE primitives (exact capsule-sphere and capsule-box distances of every link at every
step), so the measure is independent of the perception: what the camera does not see the arm
may still hit.

Writes depth_camera.png (the depth image, a top view with the spheres and the hand's paths,
the per-scene minimum clearance blind and with the camera) and depth_camera.json.
"""

from __future__ import annotations

import os
import time

import numpy as np

import jaxdmp
from experiments._common import ARM_DT, Q0, figure, parse_args, report
from jaxdmp import boxes, metrics, point_clouds

# The cell, metres: table top, a tall box and a ball (world frame = the arm's base frame).
TABLE = dict(center=(0.55, 0.0, 0.05), half=(0.25, 0.45, 0.05))
TALL = dict(center=(0.5, -0.18, 0.22), half=(0.05, 0.06, 0.12))
BALL = dict(center=(0.48, 0.17, 0.19), radius=0.07)
CAMERA = dict(eye=(1.25, -0.55, 0.75), target=(0.5, 0.0, 0.15), width=120, height=90,
              hfov_deg=60.0, noise=0.002)
VOXEL = 0.03
SHADOW = 0.09  # m of the space behind each return filled as occupied (the "shadow" run)


# Headlines (experiments/check.py): the camera's voxel spheres, and contact and goal rates of
# 24 seeded reaches with the camera and with its shadow filled (the README's 1 of 24, 23 of
# 24, 17 of 24). Seeded noise, deterministic rollouts: counts exact (a rate's tolerance is
# below one scene, 1/24).
HEADLINES = {
    "camera.spheres": 0,  # spheres
    "runs.camera.contact rate": 0.01,  # fraction of 24 reaches
    "runs.camera.goal rate (2 cm, held 0.1 s)": 0.01,  # fraction of 24 reaches
    "runs.camera + shadow.contact rate": 0.01,  # fraction of 24 reaches
    "runs.camera + shadow.goal rate (2 cm, held 0.1 s)": 0.01,  # fraction of 24 reaches
}


def _boxes():
    return [(np.asarray(b["center"], float), np.asarray(b["half"], float)) for b in (TABLE,
                                                                                      TALL)]


def camera_rays(cam):
    """Pixel ray directions (H, W, 3) (world, unit), the camera frame's forward axis and the
    intrinsics (fx, cx, cy): a pinhole looking from eye at target, z up."""
    eye, target = np.asarray(cam["eye"], float), np.asarray(cam["target"], float)
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    w, h = cam["width"], cam["height"]
    fx = 0.5 * w / np.tan(np.radians(cam["hfov_deg"]) / 2)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    d = fwd + ((u - cx) / fx)[..., None] * right + ((v - cy) / fx)[..., None] * down
    return d / np.linalg.norm(d, axis=-1, keepdims=True), (fwd, right, down), (fx, cx, cy)


def ray_cast(eye, dirs):
    """Distance along each ray (...,) to the nearest primitive (inf: no hit): exact roots."""
    t_best = np.full(dirs.shape[:-1], np.inf)
    c, r = np.asarray(BALL["center"]), BALL["radius"]
    oc = eye - c
    b = dirs @ oc
    disc = b * b - (oc @ oc - r * r)
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    t_best = np.where((disc >= 0) & (t > 0), np.minimum(t_best, t), t_best)
    for centre, half in _boxes():  # axis-aligned slabs
        with np.errstate(divide="ignore", invalid="ignore"):
            lo = (centre - half - eye) / dirs
            hi = (centre + half - eye) / dirs
        t_near = np.nanmax(np.minimum(lo, hi), axis=-1)
        t_far = np.nanmin(np.maximum(lo, hi), axis=-1)
        hit = (t_near <= t_far) & (t_near > 0)
        t_best = np.where(hit, np.minimum(t_best, t_near), t_best)
    return t_best


def render_and_back_project(cam, rng):
    """The depth image (H, W) (z along the optical axis, m; nan: no return) with noise, and
    its back-projected cloud (N, 3), world frame."""
    dirs, (fwd, right, down), (fx, cx, cy) = camera_rays(cam)
    eye = np.asarray(cam["eye"], float)
    t = ray_cast(eye, dirs)
    z = t * (dirs @ fwd)  # a depth camera reports z, not the range along the ray
    z = np.where(np.isfinite(z), z + rng.normal(0.0, cam["noise"], z.shape), np.nan)
    h, w = z.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    ok = np.isfinite(z)
    xc, yc = (u[ok] - cx) * z[ok] / fx, (v[ok] - cy) * z[ok] / fx  # camera frame
    pts = eye + z[ok, None] * fwd + xc[:, None] * right + yc[:, None] * down
    return z, pts


def surface_distance(pts):
    """Unsigned distance (N,) of points to the nearest primitive surface (sphere: |p - c| - r;
    boxes: their signed distance functions), m: the ray caster's check."""
    d = [np.abs(np.linalg.norm(pts - BALL["center"], axis=-1) - BALL["radius"])]
    for centre, half in _boxes():
        q = np.abs(pts - centre) - half
        sdf = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)
        d.append(np.abs(sdf))
    return np.min(np.stack(d), axis=0)


def with_shadow(cloud, eye, depth_m, step):
    """The cloud plus points every `step` along each ray behind its return, up to depth_m:
    the occluded space right behind a seen surface, treated as occupied (a single camera
    never sees the faces turned away from it)."""
    d = cloud - eye
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    k = np.arange(1, int(np.ceil(depth_m / step)) + 1) * step
    return np.concatenate([cloud, (cloud[:, None] + k[None, :, None] * d[:, None]).reshape(
        -1, 3)])


def true_clearance(arm, q):
    """Exact signed distance (T, B) of the arm's links to the true primitives, m."""
    caps = arm.kinematics(q).capsules  # (T, B, L)
    ball = jaxdmp.sphere(np.asarray(BALL["center"]), BALL["radius"])
    d = [np.asarray(jaxdmp.separation(caps, ball).distance)]
    for centre, half in _boxes():
        bx = boxes.box(center=centre, half_extents=half)
        d.append(np.asarray(boxes.capsule_box_separation(caps, bx).distance))
    return np.min(np.stack(d), axis=(0, -1))


def goals(arm, n, rng):
    """Seeded goals above the table, each >= 10 cm from every primitive (a point's exact
    distance), within the arm's comfortable reach, and behind an object: the straight line
    from the start's hand passes within 3 cm of the ball or the tall box (or through them)."""
    x0 = np.asarray(arm.kinematics(np.asarray(Q0)).ee_pose[:3, 3])
    out = []
    while len(out) < n:
        g = np.array([rng.uniform(0.3, 0.75), rng.uniform(-0.4, 0.4), rng.uniform(0.12, 0.4)])
        line = x0 + np.linspace(0.0, 1.0, 200)[:, None] * (g - x0)
        if (surface_distance(g[None])[0] >= 0.10 and inside_or_near(g[None], 0.10)[0] == 0
                and np.linalg.norm(g[:2]) < 0.75 and inside_or_near(line, 0.03, table=False)
                .any()):
            out.append(g)
    return np.stack(out)


def inside_or_near(pts, margin, table=True):
    """(N,) bool: points inside, or within `margin` of, the ball or a box (the table too,
    unless table=False), by the signed distance functions."""
    near = np.linalg.norm(pts - BALL["center"], axis=-1) - BALL["radius"] < margin
    for k, (centre, half) in enumerate(_boxes()):
        if k == 0 and not table:
            continue
        q = np.abs(pts - centre) - half
        sdf = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)
        near |= sdf < margin
    return near


def main(argv=None) -> dict:
    args = parse_args("depth_camera", __doc__, argv)
    started = time.perf_counter()
    rng = np.random.default_rng(0)
    arm = jaxdmp.kinova_gen3_arm()
    exact = render_and_back_project({**CAMERA, "noise": 0.0}, rng)[1]
    depth, cloud = render_and_back_project(CAMERA, rng)
    spheres = point_clouds.voxel_spheres(cloud.astype(np.float32), VOXEL, capacity=4096)
    shadow = point_clouds.voxel_spheres(
        with_shadow(cloud, np.asarray(CAMERA["eye"]), SHADOW, VOXEL / 2).astype(np.float32),
        VOXEL, capacity=4096)
    n = 6 if args.quick else 24
    steps = 150 if args.quick else 300
    g = goals(arm, n, rng).astype(np.float32)
    start = np.broadcast_to(np.asarray(Q0, np.float32), (n, 1, 7))
    dmp, gains = jaxdmp.dmp_params(), jaxdmp.gains()
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3), np.float32),
                                           np.zeros(1, np.float32)), mask=np.zeros(1, bool))
    runs = {}
    for name, obs in (("blind", empty), ("camera", spheres.obstacles),
                      ("camera + shadow", shadow.obstacles)):
        sc = jaxdmp.scenario(start, g[:, None], obs)
        t0 = time.perf_counter()
        tr = jaxdmp.rollout(dmp, gains, sc, steps, ARM_DT, arm=arm)
        q = np.asarray(tr.q)  # (T, n, 1, 7)
        wall = time.perf_counter() - t0
        clear = true_clearance(arm, q[:, :, 0])  # (T, n)
        reached = np.asarray(metrics.reached(tr, 0.02, hold=10))  # (n,): all arms
        runs[name] = {"min clearance per scene m": clear.min(0), "contact": clear.min(0) < 0,
                      "contact rate": float(np.mean(clear.min(0) < 0)),
                      "goal rate (2 cm, held 0.1 s)": float(np.mean(reached)),
                      "min clearance m": float(clear.min()), "rollout s": wall,
                      "hand": np.asarray(tr.x)[:, :, 0]}
    start_clear = float(true_clearance(arm, start[None, :1, 0])[0, 0])
    figures = [plot(args.out, depth, spheres, g, runs)]
    data = {
        "setting": {"camera": CAMERA, "voxel m": VOXEL, "table": TABLE, "tall box": TALL,
                    "ball": BALL, "scenes": n, "steps": steps, "dt": ARM_DT,
                    "controller": "ControlConfig() (the safety layer), jaxdmp.gains()",
                    "start clearance m": start_clear},
        "camera": {"pixels with a return": int(np.isfinite(depth).sum()),
                   "noiseless points off the surfaces, max m": float(surface_distance(
                       exact).max()),
                   "points": len(cloud), "spheres": int(spheres.count),
                   "spheres with the shadow": int(shadow.count), "shadow m": SHADOW,
                   "cover bound m": VOXEL * np.sqrt(3) / 2},
        "runs": {k: {kk: vv for kk, vv in v.items() if kk != "hand"} for k, v in runs.items()},
    }
    return report("depth_camera", args.out, data, figures, started)


def plot(out, depth, spheres, g, runs):
    fig = figure((12, 3.8))
    ax = fig.add_subplot(1, 3, 1)
    im = ax.imshow(depth, cmap="viridis")
    fig.colorbar(im, ax=ax, label="depth z, m")
    ax.set_title("rendered depth (2 mm noise)")
    ax.set_axis_off()
    ax = fig.add_subplot(1, 3, 2)
    c = np.asarray(spheres.obstacles.capsules.a)[np.asarray(spheres.obstacles.mask)]
    ax.scatter(c[:, 0], c[:, 1], s=4, c="0.6", label=f"{len(c)} voxel spheres")
    for name, style in (("blind", "r-"), ("camera", "b-"), ("camera + shadow", "g-")):
        for k, path in enumerate(np.moveaxis(runs[name]["hand"], 0, 1)):
            ax.plot(path[:, 0], path[:, 1], style, lw=0.7, label=name if k == 0 else None)
    ax.scatter(g[:, 0], g[:, 1], marker="x", c="k", s=14, label="goals")
    ax.set_aspect("equal")
    ax.set_xlabel("x, m")
    ax.set_ylabel("y, m")
    ax.set_title("top view: the hand's paths")
    ax.legend(fontsize=7, loc="upper left")
    ax = fig.add_subplot(1, 3, 3)
    k = np.arange(len(g))
    for dx, name, colour in ((-0.27, "blind", "r"), (0.0, "camera", "b"),
                             (0.27, "camera + shadow", "g")):
        ax.bar(k + dx, 100 * runs[name]["min clearance per scene m"], 0.27, color=colour,
               label=f"{name}: contact {100 * runs[name]['contact rate']:.0f} %")
    ax.axhline(0.0, c="k", lw=0.8)
    ax.set_xlabel("scene")
    ax.set_ylabel("min link clearance to the true primitives, cm")
    ax.legend(fontsize=8)
    path = os.path.join(out, "depth_camera.png")
    fig.savefig(path, dpi=130)
    return path


if __name__ == "__main__":
    main()
