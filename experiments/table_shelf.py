"""New: a Gen3 reaching across a table into a shelf, the cell as boxes and superquadrics vs as
spheres (issue 21).

The cell (world = the arm's base frame, metres): a table top (4 cm thick) and on it a shelf
open towards the robot: two side walls, a bottom, a middle and a top board and a back wall,
seven oriented boxes (`jaxdmp.obstacles(boxes=...)`, exact capsule-box distances); on the
table in front of the shelf's side walls a vase (an ellipsoid, 4 x 4 x 7 cm semi-axes) and a
carton (a rounded box, exponents 0.5, 5 x 3.5 x 5 cm), two superquadrics
(`superquadrics=...`, the fixed-iteration solver). The hand starts swung to one side above
the table (the forward pose with the first joint turned by +-0.5 or +-0.7 rad) and reaches
seeded goals inside the two compartments (each goal at least 9 cm from every solid); the
controller is the library's default (the whole-arm safety layer, `jaxdmp.gains()`).

The same cell as spheres, the way a library without boxes has to model it: each solid covered
by one sphere per grid cell that meets its boundary (the union holds the solid, so the
spheres are conservative), the cell size the largest whose clearance error (the largest
amount by which the spheres report a point nearer than the true solids, over 20000 seeded
points within 25 cm of them) is within 2 cm, 1 cm and 5 mm (bisection on the cell size).
Runs: blind (no obstacles), the boxes alone (the superquadrics ignored), the boxes and
superquadrics, and each sphere model; contacts are counted against the TRUE solids (every
link, every step, exact capsule-box distances and the superquadric solver, checked against
coal), goals within 2 cm at the end. The rollout time per step (one compiled scan for the
batch of reaches, compile apart) is the controller's cost of each obstacle model.

Writes table_shelf.png (the cell and the hand paths, side and top views; the goal and contact
rates per model) and table_shelf.json.
"""

from __future__ import annotations

import time

import jax
import numpy as np

import jaxdmp
from experiments._common import ARM_DT, Q0, figure, parse_args, report
from jaxdmp import boxes, metrics, superquadrics

# (centre, half extents), metres. The shelf's opening faces the robot (-x).
TABLE = ((0.55, 0.0, 0.08), (0.32, 0.55, 0.02))
SHELF_X, SHELF_DEPTH, SHELF_Y, SHELF_W = 0.56, 0.26, 0.0, 0.40  # front face, depth, centre, width
BOARD = 0.01  # half thickness of the shelf's boards
Z_BOTTOM, Z_MIDDLE, Z_TOP = 0.10, 0.33, 0.56
# (centre, semi-axes, exponents): standing on the table in front of the shelf's sides.
SOLIDS = (((0.47, 0.14, 0.17), (0.04, 0.04, 0.07), (1.0, 1.0)),  # a vase: an ellipsoid
          ((0.47, -0.14, 0.15), (0.05, 0.035, 0.05), (0.5, 0.5)))  # a carton: a rounded box


# Headlines (experiments/check.py): spheres a cover needs for 2 cm and 1 cm (the README's 1137
# and 6474), contacts with the boxes alone (12 of 32), contacts and goals with the boxes and
# superquadrics (none, 26 of 32). Deterministic: counts exact (a rate's tolerance is below
# one reach, 1/32).
HEADLINES = {
    "sphere models.spheres, error <= 2 cm.count": 0,  # spheres
    "sphere models.spheres, error <= 1 cm.count": 0,  # spheres
    "runs.boxes alone (7).contact rate": 0.01,  # fraction of 32 reaches
    "runs.boxes + superquadrics (7 + 2).contact rate": 0.01,  # fraction of 32 reaches
    "runs.boxes + superquadrics (7 + 2).goal rate (2 cm)": 0.01,  # fraction of 32 reaches
}


def cell() -> list[tuple[np.ndarray, np.ndarray]]:
    """The seven boxes (centre, half extents) of the table and the shelf."""
    cx, hx = SHELF_X + SHELF_DEPTH / 2, SHELF_DEPTH / 2
    hy = SHELF_W / 2
    out = [TABLE]
    for z in (Z_BOTTOM + BOARD, Z_MIDDLE, Z_TOP):  # bottom, middle, top boards
        out.append(((cx, SHELF_Y, z), (hx, hy, BOARD)))
    zc, hz = 0.5 * (Z_BOTTOM + Z_TOP), 0.5 * (Z_TOP - Z_BOTTOM)
    for y in (SHELF_Y - hy - BOARD, SHELF_Y + hy + BOARD):  # side walls
        out.append(((cx, y, zc), (hx, BOARD, hz + BOARD)))
    out.append(((SHELF_X + SHELF_DEPTH + BOARD, SHELF_Y, zc), (BOARD, hy + 2 * BOARD,
                                                               hz + BOARD)))  # back wall
    return [(np.asarray(c, float), np.asarray(h, float)) for c, h in out]


def box_sdf(pts, cells) -> np.ndarray:
    """(N,) exact signed distance of points to the union of axis-aligned boxes."""
    d = []
    for c, h in cells:
        q = np.abs(pts - c) - h
        d.append(np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0))
    return np.min(d, axis=0)


def solids_array():
    """The superquadrics as one Superquadric (S,), float32."""
    f32 = np.float32
    return superquadrics.superquadric(*(np.array([s[i] for s in SOLIDS], f32)
                                        for i in range(3)))


CHUNK = 8192  # points per call of the solver: one compiled shape for every query


def superquadric_sdf(pts, which=None) -> np.ndarray:
    """(N,) signed distance of points to the union of the superquadrics (or one of them),
    by the library's solver (checked against coal: tests/test_superquadrics.py)."""
    sq = solids_array()
    p = np.asarray(pts, np.float32)
    out = []
    for i in range(0, len(p), CHUNK):
        part = p[i:i + CHUNK]
        pad = np.zeros((CHUNK, 3), np.float32)
        pad[:len(part)] = part
        out.append(np.asarray(_point_sq(pad, sq))[:len(part)])
    d = np.concatenate(out) if out else np.zeros((0, len(SOLIDS)))
    return d[:, which] if which is not None else np.min(d, axis=-1)


@jax.jit
def _point_sq(p, sq):
    """(CHUNK, S) signed distances of points (CHUNK, 3) to each superquadric."""
    p = p[:, None]
    return superquadrics.capsule_superquadric_separation(
        jaxdmp.Capsule(p, p, jax.numpy.zeros(p.shape[:-1], p.dtype)), sq).distance


def true_sdf(pts, cells) -> np.ndarray:
    """(N,) signed distance of points to the whole cell: boxes and superquadrics."""
    return np.minimum(box_sdf(pts, cells), superquadric_sdf(pts))


def cover_box(c, h, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Spheres covering one box: one per boundary cell of a grid of cells at most `size` on
    a side, radius the cell's half diagonal (the union holds the box)."""
    n = np.maximum(1, np.ceil(2 * h / size)).astype(int)
    step = 2 * h / n
    grid = np.stack(np.meshgrid(*(np.arange(m) for m in n), indexing="ij"), -1).reshape(-1, 3)
    interior = np.all((grid > 0) & (grid < n - 1), axis=-1)  # never nearest to a point outside
    centres = c - h + step * (grid[~interior] + 0.5)
    return centres, np.full(len(centres), 0.5 * float(np.linalg.norm(step)))


def cover_superquadric(k: int, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Spheres covering superquadric k: one per cell of a grid over its bounding box (cells
    at most `size` on a side) that meets its surface, radius the cell's half diagonal (every
    surface point lies in such a cell, so the union holds the solid)."""
    c, h = (np.asarray(v, float) for v in SOLIDS[k][:2])
    n = np.maximum(1, np.ceil(2 * h / size)).astype(int)
    step = 2 * h / n
    r = 0.5 * float(np.linalg.norm(step))
    grid = np.stack(np.meshgrid(*(np.arange(m) for m in n), indexing="ij"), -1).reshape(-1, 3)
    mid = c - h + step * (grid + 0.5)
    keep = np.abs(superquadric_sdf(mid, k)) <= r  # the cell's ball meets the surface
    return mid[keep], np.full(int(keep.sum()), r)


def sphere_sdf(pts, centres, radii, chunk=64) -> np.ndarray:
    """(N,) signed distance of points to the union of spheres (chunked: (chunk, K) at once)."""
    out = np.empty(len(pts))
    cc = np.sum(centres * centres, axis=-1)
    for i in range(0, len(pts), chunk):
        p = pts[i:i + chunk]
        sq = np.sum(p * p, -1)[:, None] - 2.0 * p @ centres.T + cc[None]
        out[i:i + chunk] = np.min(np.sqrt(np.maximum(sq, 0.0)) - radii[None], axis=1)
    return out


def probe_points(cells, n, rng) -> np.ndarray:
    """Seeded points outside the solids within 25 cm of them (rejection sampling)."""
    lo = np.min([c - h for c, h in cells], axis=0) - 0.25
    hi = np.max([c + h for c, h in cells], axis=0) + 0.25
    out = []
    while sum(len(o) for o in out) < n:
        p = rng.uniform(lo, hi, (4 * n, 3))
        d = true_sdf(p, cells)
        out.append(p[(d > 0) & (d < 0.25)])
    return np.concatenate(out)[:n]


def clearance_error(true_d, centres, radii, pts) -> float:
    """The largest amount by which the spheres report a point nearer than the solids, m
    (true_d: the points' true signed distances)."""
    return float(np.max(true_d - sphere_sdf(pts, centres, radii)))


def sphere_model(cells, target: float, pts) -> dict:
    """Each solid covered by the coarsest grid whose clearance error against that solid is
    within `target` (bisection on its cell size): then the union's error is within it too
    (the spheres nearest a point over-report its distance to their own solid by <= target,
    which is >= its distance to the union)."""
    parts = [(lambda size, c=c, h=h: cover_box(c, h, size), box_sdf(pts, [(c, h)]))
             for c, h in cells]
    parts += [(lambda size, k=k: cover_superquadric(k, size), superquadric_sdf(pts, k))
              for k in range(len(SOLIDS))]
    centres, radii, sizes = [], [], []
    for make, true_d in parts:
        lo, hi = 2e-3, 0.2
        for _ in range(12):  # a cell size within 0.4 % of the coarsest that meets the target
            mid = np.sqrt(lo * hi)
            ok = clearance_error(true_d, *make(mid), pts) <= target
            lo, hi = (mid, hi) if ok else (lo, mid)
        c, r = make(lo)
        centres.append(c)
        radii.append(r)
        sizes.append(lo)
    c, r = np.concatenate(centres), np.concatenate(radii)
    return {"cell m per solid": sizes, "centres": c, "radii": r, "count": len(r),
            "clearance error m": clearance_error(true_sdf(pts, cells), c, r, pts)}


def starts_and_goals(arm, n, rng):
    """Starts: the forward pose with joint 1 turned by +-0.5 / +-0.7 rad; goals: seeded in
    the two compartments, >= 9 cm from every board (the point's exact distance)."""
    turns = np.array([0.5, -0.5, 0.7, -0.7])
    q0 = np.repeat(np.asarray(Q0)[None], n, 0)
    q0[:, 0] = turns[np.arange(n) % 4]
    cells = cell()
    goals = []
    while len(goals) < n:
        g = np.array([rng.uniform(SHELF_X + 0.05, SHELF_X + SHELF_DEPTH - 0.09),
                      rng.uniform(SHELF_Y - SHELF_W / 2 + 0.09, SHELF_Y + SHELF_W / 2 - 0.09),
                      rng.uniform(Z_BOTTOM + 0.1, Z_TOP - 0.1)])
        if true_sdf(g[None], cells)[0] >= 0.09:
            goals.append(g)
    return q0, np.stack(goals)


def true_clearance(arm, q, cells) -> np.ndarray:
    """(T, n) exact signed distance of every link to the true solids (the judge)."""
    caps = arm.kinematics(q).capsules  # (T, n, L)
    d = [np.asarray(boxes.capsule_box_separation(caps, boxes.box(c, h)).distance)
         for c, h in cells]
    sq = solids_array()
    for k in range(len(SOLIDS)):
        d.append(np.asarray(superquadrics.capsule_superquadric_separation(
            caps, jax.tree.map(lambda v, k=k: v[k], sq)).distance))
    return np.min(np.stack(d), axis=(0, -1))


def main(argv=None) -> dict:
    args = parse_args("table_shelf", __doc__, argv)
    started = time.perf_counter()
    rng = np.random.default_rng(0)
    arm = jaxdmp.kinova_gen3_arm()
    cells = cell()
    n = 8 if args.quick else 32
    steps = 150 if args.quick else 300
    q0, goals = starts_and_goals(arm, n, rng)
    pts = probe_points(cells, 4000 if args.quick else 20000, rng)
    targets = (0.02, 0.01) if args.quick else (0.02, 0.01, 0.005)
    models = {f"spheres, error <= {t * 100:g} cm": sphere_model(cells, t, pts)
              for t in targets}
    f32 = np.float32
    bx = boxes.box(np.stack([c for c, _ in cells]).astype(f32),
                   np.stack([h for _, h in cells]).astype(f32))
    none = jaxdmp.sphere(np.zeros((1, 3), f32), np.zeros(1, f32))
    worlds = {"blind": jaxdmp.obstacles(none, mask=np.zeros(1, bool)),
              "boxes alone (7)": jaxdmp.obstacles(none, mask=np.zeros(1, bool), boxes=bx),
              "boxes + superquadrics (7 + 2)": jaxdmp.obstacles(
                  none, mask=np.zeros(1, bool), boxes=bx, superquadrics=solids_array())}
    for name, m in models.items():
        worlds[f"{name} ({m['count']})"] = jaxdmp.obstacles(
            jaxdmp.sphere(m["centres"].astype(f32), m["radii"].astype(f32)))
    start_clear = true_clearance(arm, q0[None], cells)[0]
    dmp, gains = jaxdmp.dmp_params(), jaxdmp.gains()
    runs = {}
    for name, obs in worlds.items():
        sc = jaxdmp.scenario(q0[:, None].astype(f32), goals[:, None].astype(f32), obs)
        t0 = time.perf_counter()
        jax.block_until_ready(jaxdmp.rollout(dmp, gains, sc, steps, ARM_DT, arm=arm))
        first = time.perf_counter() - t0  # compile + first run
        t0 = time.perf_counter()
        tr = jax.block_until_ready(jaxdmp.rollout(dmp, gains, sc, steps, ARM_DT, arm=arm))
        run = time.perf_counter() - t0
        clear = true_clearance(arm, np.asarray(tr.q)[:, :, 0], cells)  # (T, n)
        reached = np.asarray(metrics.reached(tr, 0.02))
        runs[name] = {"contact rate": float(np.mean(clear.min(0) < 0)),
                      "goal rate (2 cm)": float(np.mean(reached)),
                      "min clearance m": float(clear.min()),
                      "min clearance per scene m": clear.min(0),
                      "final goal error mean m": float(np.mean(np.asarray(
                          metrics.goal_error(tr))[-1])),
                      "us per arm-step": 1e6 * run / (steps * n),
                      "compile + first run s": first, "obstacles": int(sum(
                          np.sum(np.asarray(m)) for m in (obs.mask, obs.box_mask,
                                                          obs.superquadric_mask)
                          if m is not None)),
                      "hand": np.asarray(tr.x)[:, :, 0]}
        print(f"{name}: contact {runs[name]['contact rate']:.3f}, goals "
              f"{runs[name]['goal rate (2 cm)']:.3f}, min clearance "
              f"{runs[name]['min clearance m'] * 100:.2f} cm, "
              f"{runs[name]['us per arm-step']:.1f} us per arm-step", flush=True)
    figures = [plot(args.out, cells, goals, runs)]
    data = {
        "setting": {"boxes (centre, half extents) m": [(c, h) for c, h in cells],
                    "superquadrics (centre, semi-axes m, exponents)": SOLIDS,
                    "scenes": n, "steps": steps, "dt": ARM_DT,
                    "starts": "Q0 with joint 1 at +-0.5 / +-0.7 rad",
                    "controller": "ControlConfig() (the safety layer), jaxdmp.gains()",
                    "start clearance min m": float(start_clear.min()),
                    "probe points": len(pts), "float": "float32"},
        "sphere models": {k: {kk: vv for kk, vv in v.items() if kk not in ("centres", "radii")}
                          for k, v in models.items()},
        "runs": {k: {kk: vv for kk, vv in v.items() if kk != "hand"} for k, v in runs.items()},
    }
    return report("table_shelf", args.out, data, figures, started)


def plot(out, cells, goals, runs) -> str:
    import os

    from matplotlib.patches import Ellipse, Rectangle

    fig = figure((13.0, 4.4))
    names = list(runs)
    for j, (ax_i, ax_j, label) in enumerate(((0, 2, "side view (x, z)"),
                                             (0, 1, "top view (x, y)"))):
        ax = fig.add_subplot(1, 3, j + 1)
        for c, h in cells:
            ax.add_patch(Rectangle((c[ax_i] - h[ax_i], c[ax_j] - h[ax_j]), 2 * h[ax_i],
                                   2 * h[ax_j], color="0.6", alpha=0.5))
        for c, h, _ in SOLIDS:
            ax.add_patch(Ellipse((c[ax_i], c[ax_j]), 2 * h[ax_i], 2 * h[ax_j], color="0.45",
                                 alpha=0.5))
        for name, color in (("blind", "C3"), ("boxes + superquadrics (7 + 2)", "C0")):
            hand = runs[name]["hand"]
            for k in range(hand.shape[1]):
                ax.plot(hand[:, k, ax_i], hand[:, k, ax_j], color=color, lw=0.7,
                        label=name if k == 0 else None)
        ax.scatter(goals[:, ax_i], goals[:, ax_j], marker="x", c="k", s=14, label="goals")
        ax.set_xlabel("xyz"[ax_i] + " (m)")
        ax.set_ylabel("xyz"[ax_j] + " (m)")
        ax.set_aspect("equal")
        ax.set_title(label)
        ax.legend(fontsize=7)
    ax = fig.add_subplot(1, 3, 3)
    y = np.arange(len(names))
    ax.barh(y - 0.2, [runs[k]["contact rate"] for k in names], 0.4, label="contact rate")
    ax.barh(y + 0.2, [runs[k]["goal rate (2 cm)"] for k in names], 0.4, label="goal rate")
    ax.set_yticks(y, names, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(0, 1.05)
    ax.legend(fontsize=7)
    ax.set_title("contacts (true solids) and goals")
    path = os.path.join(out, "table_shelf.png")
    fig.savefig(path, dpi=110)
    return path


if __name__ == "__main__":
    main()
