"""New: a Gen3 reaching across a table into a shelf, the cell as boxes vs as spheres (issue 21).

The cell (world = the arm's base frame, metres): a table top (4 cm thick) and on it a shelf
open towards the robot: two side walls, a bottom, a middle and a top board and a back wall,
seven oriented boxes (`jaxdmp.obstacles(boxes=...)`, exact capsule-box distances). The hand
starts swung to one side above the table (the forward pose with the first joint turned by
+-0.5 or +-0.7 rad) and reaches seeded goals inside the two compartments (each goal at least
9 cm from every board); the controller is the library's default (the whole-arm safety layer,
`jaxdmp.gains()`).

The same cell as spheres, the way a library without boxes has to model it: each box covered
by one sphere per boundary cell of a grid (the union holds the box, so the spheres are
conservative), the cell size the largest whose clearance error, the largest amount by which
the spheres report a point nearer than the true boxes over 20000 seeded points within 25 cm
of the boards, is within 2 cm, 1 cm and 5 mm (bisection on the cell size). Runs: blind (no
obstacles), the boxes, and each sphere model; contacts are counted against the TRUE boxes
(every link, every step, exact capsule-box distances), goals within 2 cm at the end. The
rollout time per step (one compiled scan for the batch of reaches, compile apart) is the
controller's cost of each obstacle model.

Writes table_shelf.png (the cell and the hand paths, side and top views; the goal and contact
rates per model) and table_shelf.json.
"""

from __future__ import annotations

import itertools
import time

import jax
import numpy as np

import jaxdmp
from experiments._common import ARM_DT, Q0, figure, parse_args, report
from jaxdmp import boxes, metrics

# (centre, half extents), metres. The shelf's opening faces the robot (-x).
TABLE = ((0.55, 0.0, 0.08), (0.32, 0.55, 0.02))
SHELF_X, SHELF_DEPTH, SHELF_Y, SHELF_W = 0.56, 0.26, 0.0, 0.40  # front face, depth, centre, width
BOARD = 0.01  # half thickness of the shelf's boards
Z_BOTTOM, Z_MIDDLE, Z_TOP = 0.10, 0.33, 0.56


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


def cover(cells, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Spheres (K, 3), (K,) covering every box: one per boundary cell of a grid of cells
    at most `size` on a side, radius the cell's half diagonal (the union holds the box)."""
    centres, radii = [], []
    for c, h in cells:
        n = np.maximum(1, np.ceil(2 * h / size)).astype(int)
        step = 2 * h / n
        r = 0.5 * float(np.linalg.norm(step))
        for idx in itertools.product(*(range(k) for k in n)):
            if all(0 < i < k - 1 for i, k in zip(idx, n)):
                continue  # an interior cell: never the nearest to a point outside
            centres.append(c - h + step * (np.asarray(idx) + 0.5))
            radii.append(r)
    return np.asarray(centres), np.asarray(radii)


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
    """Seeded points outside the boxes within 25 cm of them (rejection sampling)."""
    lo = np.min([c - h for c, h in cells], axis=0) - 0.25
    hi = np.max([c + h for c, h in cells], axis=0) + 0.25
    out = []
    while sum(len(o) for o in out) < n:
        p = rng.uniform(lo, hi, (4 * n, 3))
        d = box_sdf(p, cells)
        out.append(p[(d > 0) & (d < 0.25)])
    return np.concatenate(out)[:n]


def clearance_error(cells, centres, radii, pts) -> float:
    """The largest amount by which the spheres report a point nearer than the boxes, m."""
    return float(np.max(box_sdf(pts, cells) - sphere_sdf(pts, centres, radii)))


def sphere_model(cells, target: float, pts) -> dict:
    """The coarsest grid whose clearance error is within `target` (bisection on the size)."""
    lo, hi = 5e-3, 0.2
    for _ in range(12):  # a cell size within 0.3 % of the coarsest that meets the target
        mid = np.sqrt(lo * hi)
        ok = clearance_error(cells, *cover(cells, mid), pts) <= target
        lo, hi = (mid, hi) if ok else (lo, mid)
    c, r = cover(cells, lo)
    return {"cell m": lo, "centres": c, "radii": r, "count": len(r),
            "clearance error m": clearance_error(cells, c, r, pts)}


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
        if box_sdf(g[None], cells)[0] >= 0.09:
            goals.append(g)
    return q0, np.stack(goals)


def true_clearance(arm, q, cells) -> np.ndarray:
    """(T, n) exact signed distance of every link to the true boxes (the judge)."""
    caps = arm.kinematics(q).capsules  # (T, n, L)
    d = [np.asarray(boxes.capsule_box_separation(caps, boxes.box(c, h)).distance)
         for c, h in cells]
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
              "boxes (7)": jaxdmp.obstacles(none, mask=np.zeros(1, bool), boxes=bx)}
    for name, m in models.items():
        worlds[f"{name} ({m['count']})"] = jaxdmp.obstacles(
            jaxdmp.sphere(m["centres"].astype(f32), m["radii"].astype(f32)))
    start_clear = true_clearance(arm, q0[None], cells)[0]
    dmp, gains = jaxdmp.dmp_params(), jaxdmp.gains()
    runs = {}
    for name, obs in worlds.items():
        sc = jaxdmp.scenario(q0[:, None].astype(f32), goals[:, None].astype(f32), obs)
        t0 = time.perf_counter()
        jax.block_until_ready(jaxdmp.rollout(dmp, gains, sc, steps, ARM_DT, arm))
        first = time.perf_counter() - t0  # compile + first run
        t0 = time.perf_counter()
        tr = jax.block_until_ready(jaxdmp.rollout(dmp, gains, sc, steps, ARM_DT, arm))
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
                      "compile + first run s": first, "obstacles": int(np.sum(
                          np.asarray(obs.mask))) + int(np.sum(np.asarray(
                              obs.box_mask)) if obs.box_mask is not None else 0),
                      "hand": np.asarray(tr.x)[:, :, 0]}
        print(f"{name}: contact {runs[name]['contact rate']:.3f}, goals "
              f"{runs[name]['goal rate (2 cm)']:.3f}, min clearance "
              f"{runs[name]['min clearance m'] * 100:.2f} cm, "
              f"{runs[name]['us per arm-step']:.1f} us per arm-step", flush=True)
    figures = [plot(args.out, cells, goals, runs)]
    from benchmarks.timing import commit

    data = {
        "commit": commit(), "version": jaxdmp.__version__,
        "setting": {"boxes (centre, half extents) m": [(c, h) for c, h in cells],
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

    from matplotlib.patches import Rectangle

    fig = figure((13.0, 4.4))
    names = list(runs)
    for j, (ax_i, ax_j, label) in enumerate(((0, 2, "side view (x, z)"),
                                             (0, 1, "top view (x, y)"))):
        ax = fig.add_subplot(1, 3, j + 1)
        for c, h in cells:
            ax.add_patch(Rectangle((c[ax_i] - h[ax_i], c[ax_j] - h[ax_j]), 2 * h[ax_i],
                                   2 * h[ax_j], color="0.6", alpha=0.5))
        for name, color in (("blind", "C3"), ("boxes (7)", "C0")):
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
    ax.set_title("contacts (true boxes) and goals")
    path = os.path.join(out, "table_shelf.png")
    fig.savefig(path, dpi=110)
    return path


if __name__ == "__main__":
    main()
