"""New (seed V.C, more than two arms): a 4-arm Gen3 cell whose hands' paths cross in the middle.

The cell ("pinwheel"): four Gen3 bases on the corners of a square, each turned to face the
cell's centre; arm k starts at the forward pose q0 with joint 1 at -theta and its hand goes
straight to where joint 1 at +theta would put it, raised by dz_k. Each hand's chord passes
d from the centre, so every arm's path crosses both neighbours' (at +-d along them, ~sqrt(2) d
apart in plan when both are half way) and runs antiparallel to the opposite arm's 2 d away:
without avoidance the hands meet. The fixed scene: theta 0.5 rad, d 5 cm, dz (0, 8, 2, 10) cm
(bases 0.75 m apart). The family (rates): theta 0.4-0.6 rad, d 0-10 cm, dz -6..12 cm per arm,
base yaw +-0.1 rad, joints 2-6 of q0 +-0.15 rad, either turning sense; a cell is kept when the
arms are >= 3 cm apart at the start and at the goal configurations. Beside it, the library's
4-arm cells of benchmarks/avoidance.py (`arm_scenarios(n_arms=4, moving="both")`, the held-out
split; their obstacles left out: arms only).

As the seed's V.B/V.C put it, every arm's controller treats the other arms' links as obstacles
(`ControlConfig(other_arms=True)`): in the seed's setting (`_common.SEED_SETTING`: eq. 6,
end-effector-only, no joint speed limits) they enter the hand's steering field; with the safety
layer they are damper rows of every link (each arm takes half of a pair's closing speed).
Controllers: `_common.CONTROLLERS` (no avoidance, the seed's with gamma 35 and 1000, eq. 6 under
the safety layer, the safety layer with the shipped gains). Measured on the recorded joints:
the smallest arm-arm distance over time (the monitor's arm-arm separations, every link of every
pair of arms), contact (< 0), goals reached (every hand within 1 cm over the last 0.5 s) and
time to goal.
"""

from __future__ import annotations

import os
import time

import numpy as np

import jaxdmp
from experiments import _common as common
from jaxdmp import plots

N_ARMS = 4
FIXED = dict(theta=0.5, d=0.05, dz=(0.0, 0.08, 0.02, 0.10))  # rad, m, m per arm
CLEAR_AT_REST = 0.03  # m: a family cell's arms this far apart at the start and goal poses
ARM_COLOURS = ("C0", "C1", "C2", "C3")
# The cell figure's columns: no avoidance, the seed's gamma 35, the shipped safety layer.
SHOWN = tuple(common.CONTROLLERS[i][0] for i in (0, 1, 4))


def _yaw_poses(yaw, xy) -> np.ndarray:
    """(..., 4, 4) base poses: rotation by yaw (...) rad about z, then (xy, 0) (..., 2) m."""
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.zeros((*np.shape(yaw), 4, 4))
    pose[..., 0, 0], pose[..., 0, 1], pose[..., 1, 0], pose[..., 1, 1] = c, -s, s, c
    pose[..., 2, 2] = pose[..., 3, 3] = 1.0
    pose[..., :2, 3] = xy
    return pose


def pinwheel(arm, theta, d, dz, yaw_jitter=0.0, spread=0.0, turn=1.0):
    """Pinwheel cells (module docstring), batched over B cells.

    Args:
        theta: (B,) joint-1 half turn, rad; d: (B,) chord offset from the centre, m;
        dz: (B, 4) goal height over the start height per arm, m; yaw_jitter: (B, 4) rad;
        spread: (B, 4, 7) added to q0 (joint 1 excepted), rad; turn: (B,) +1 or -1.
    Returns:
        bases (B, 4, 4, 4), start joints (B, 4, 7) rad, goals (B, 4, 3) m, and the goal
        configurations before the rise dz (B, 4, 7) rad.
    """
    theta, d, turn = (np.asarray(v, np.float64) for v in (theta, d, turn))
    b = theta.shape[0]
    hand = common.ee_positions(arm, np.asarray(common.Q0, np.float32)).astype(np.float64)
    r, ang0 = np.hypot(hand[0], hand[1]), np.arctan2(hand[1], hand[0])
    # Base k sits d + r cos(theta) from the centre, towards it along u_k; it faces the
    # centre less the angle of q0's hand, so that its hand's chord is perpendicular to u_k.
    u = np.pi / 4 + np.arange(N_ARMS) * np.pi / 2
    dist = (d + r * np.cos(theta))[:, None]
    xy = -dist[..., None] * np.stack([np.cos(u), np.sin(u)], -1)
    bases = _yaw_poses(u - ang0 + np.broadcast_to(yaw_jitter, (b, N_ARMS)), xy)
    q = np.broadcast_to(np.asarray(common.Q0) + np.broadcast_to(spread, (b, N_ARMS, 7)),
                        (b, N_ARMS, 7)).copy()
    q_start, q_goal = q.copy(), q.copy()
    q_start[..., 0] = -(turn * theta)[:, None]
    q_goal[..., 0] = (turn * theta)[:, None]
    goals = common.ee_positions(arm, q_goal.astype(np.float32), bases.astype(np.float32))
    goals = goals + np.stack([np.zeros((b, N_ARMS)), np.zeros((b, N_ARMS)),
                              np.broadcast_to(dz, (b, N_ARMS))], -1)
    f32 = lambda v: np.asarray(v, np.float32)  # noqa: E731
    return f32(bases), f32(q_start), f32(goals), f32(q_goal)


def arm_arm_distance(arm, q, bases) -> np.ndarray:
    """(T, B, A, dof) joints, (B, A, 4, 4) bases -> (T, B) smallest distance between links of
    two different arms, m (the monitor's arm-arm separations)."""
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3), np.float32),
                                           np.zeros(1, np.float32)), np.zeros(1, bool))
    res = jaxdmp.monitor(arm, q, empty, base=bases,
                         config=jaxdmp.MonitorConfig(self_collision=False))
    return np.asarray(res.arm_arm.separation.distance).min(axis=(-1, -2))


def family(arm, n: int, seed: int):
    """n pinwheel cells drawn from `seed` (module docstring): bases, starts, goals, and the
    drawn parameters."""
    rng = np.random.default_rng(seed)
    m = 3 * n  # candidates: some start or end with two arms close
    theta, d = rng.uniform(0.4, 0.6, m), rng.uniform(0.0, 0.10, m)
    dz = rng.uniform(-0.06, 0.12, (m, N_ARMS))
    yaw = rng.uniform(-0.1, 0.1, (m, N_ARMS))
    spread = rng.uniform(-0.15, 0.15, (m, N_ARMS, 7))
    spread[..., 0] = 0.0
    turn = np.where(rng.random(m) < 0.5, 1.0, -1.0)
    bases, q0, goals, q_goal = pinwheel(arm, theta, d, dz, yaw, spread, turn)
    rest = np.minimum(arm_arm_distance(arm, q0[None], bases)[0],
                      arm_arm_distance(arm, q_goal[None], bases)[0])
    keep = np.flatnonzero(rest >= CLEAR_AT_REST)[:n]
    if keep.size < n:
        raise RuntimeError(f"only {keep.size} of {m} pinwheel cells clear at rest")
    params = dict(theta_rad=theta[keep], d_m=d[keep], dz_m=dz[keep], yaw_jitter_rad=yaw[keep],
                  turn=turn[keep])
    return bases[keep], q0[keep], goals[keep], params


def library_cells(arm, n: int, seed: int):
    """The benchmark's 4-arm cells (held-out split), every arm moving; obstacles dropped."""
    spec = jaxdmp.scenarios.ARM_OBSTACLES
    sc, _ = jaxdmp.scenarios.arm_scenarios(arm, n, seed=seed, split="test", family="static",
                                 spec=spec, n_arms=N_ARMS, moving="both", dtype=np.float32)
    return np.asarray(sc.base), np.asarray(sc.start), np.asarray(sc.goal)


def _summary(dist, goals_m, sel) -> dict:
    """Rates over the scenes `sel` (indices) of one controller."""
    reached = goals_m["reached"][sel]  # (n, 4)
    cell_ok = reached.all(axis=-1)
    ttg = goals_m["time_to_goal_s"][sel]
    dmin = dist[:, sel].min(axis=0)
    return {"cells": int(sel.size), "contact_rate": float(np.mean(dmin < 0)),
            "min_arm_arm_m": float(dmin.min()), "median_min_arm_arm_m": float(np.median(dmin)),
            "arm_goal_rate": float(reached.mean()), "cell_goal_rate": float(cell_ok.mean()),
            "median_arm_time_to_goal_s": float(np.nanmedian(ttg)) if reached.any() else None}


def _draw_cell(fig, arm, axes_spec, title, q, ee, bases, goals, k_at):
    """One controller's fixed cell in 3D axes: the arms at step k_at of q (T + 1, 4, dof),
    the hand paths ee (T + 1, 4, 3) from their starts (dots) to the goals (stars)."""
    for pos, (elev, azim) in axes_spec:
        ax = fig.add_subplot(*pos, projection="3d")
        for a in range(N_ARMS):
            col = ARM_COLOURS[a]
            plots.plot_arm_3d(ax, arm.kinematics(q[k_at, a], bases[a]).capsules, col,
                              linewidth=4.0)
            ax.plot(*ee[:, a].T, color=col, linewidth=1.4, linestyle=":")
            common.mark_start_goal(ax, ee[0, a], goals[a], col)
        common.frame_3d(ax, ((-0.65, 0.65), (-0.65, 0.65), (0.0, 0.8)), (elev, azim))
        ax.set_title(f"{title}\n(elev {elev:g}°, azim {azim:g}°)", fontsize=9)


def _cell_legend(fig):
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=c, linewidth=4, label=f"arm {a}")
               for a, c in enumerate(ARM_COLOURS)]
    handles += [Line2D([], [], color="0.4", linestyle=":", label="hand path (whole run)"),
                Line2D([], [], color="0.4", marker="o", linestyle="", markeredgecolor="k",
                       label="hand at the start"),
                Line2D([], [], color="0.4", marker="*", markersize=12, linestyle="",
                       markeredgecolor="k", label="goal")]
    fig.legend(handles=handles, loc="outside right upper", fontsize=8)


def main(argv=None) -> dict:
    args = common.parse_args("four_arms", __doc__, argv)
    started = time.perf_counter()
    steps, n_pin, n_lib = (150, 3, 2) if args.quick else (300, 24, 16)
    arm = jaxdmp.kinova_gen3_arm()

    fb, fq, fg, _ = pinwheel(arm, [FIXED["theta"]], [FIXED["d"]], [FIXED["dz"]])
    pb, pq, pg, params = family(arm, n_pin, seed=22)
    lb, lq, lg = library_cells(arm, n_lib, seed=2026)
    bases, q0, goals = (np.concatenate(v) for v in ((fb, pb, lb), (fq, pq, lq), (fg, pg, lg)))
    b = q0.shape[0]
    sets = {"fixed": np.arange(1), "pinwheel": 1 + np.arange(n_pin),
            "library": 1 + n_pin + np.arange(n_lib)}
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((b, 1, 3), np.float32),
                                           np.zeros((b, 1), np.float32)), np.zeros((b, 1), bool))
    sc = jaxdmp.scenario(q0, goals, empty, base=bases)
    rows = common.controller_rows()
    trs = common.rollout_rows(arm, sc, steps, rows, other_arms=True)
    start_dist = arm_arm_distance(arm, q0[None], bases)[0]

    results, series, per_row = {}, {}, {}
    for label, group, gains in rows:
        q = trs[label].q  # (T, B, 4, 7)
        dist = np.concatenate([start_dist[None], arm_arm_distance(arm, q, bases)])  # (T+1, B)
        gm = common.goal_metrics(arm, q, goals[None], bases)
        per_row[label] = (q, dist, gm)
        fixed_ttg = gm["time_to_goal_s"][0]
        results[label] = {
            "group": group, "gains": gains,
            "fixed": {"min_arm_arm_m": float(dist[:, 0].min()),
                      "t_min_s": float(np.argmin(dist[:, 0]) * common.ARM_DT),
                      "contact": bool(dist[:, 0].min() < 0),
                      "arms_reached": int(gm["reached"][0].sum()),
                      "arm_time_to_goal_s": fixed_ttg,
                      "arm_final_error_m": gm["final_error_m"][0],
                      "max_joint_speed_rad_s": float(np.abs(trs[label].qdot[:, 0]).max())},
            "pinwheel": _summary(dist, gm, sets["pinwheel"]),
            "library": _summary(dist, gm, sets["library"]),
            "max_joint_speed_rad_s": float(np.abs(trs[label].qdot).max()),
        }
        series[label] = dist[:, 0]

    t = np.arange(steps + 1) * common.ARM_DT
    figs = [os.path.join(args.out, f) for f in ("four_arms_cell.png", "four_arms_clearance.png",
                                                "four_arms_family.png")]
    # The fixed cell: each shown controller at the instant of its smallest arm-arm distance.
    fig = common.figure((15.0, 9.5))
    for i, label in enumerate(SHOWN):
        q, dist, _ = per_row[label]
        k = int(np.argmin(dist[:, 0]))
        q_all = np.concatenate([q0[None, 0], q[:, 0]])  # (T+1, 4, 7), t = 0 first
        ee = common.ee_positions(arm, q_all, bases[0])
        _draw_cell(fig, arm, [((2, 3, i + 1), (90, -90)), ((2, 3, i + 4), (25, -50))],
                   f"{label}\nat t = {t[k]:.2f} s: arm-arm {dist[k, 0] * 100:+.1f} cm",
                   q_all, ee, bases[0], goals[0], k)
    _cell_legend(fig)
    fig.suptitle("4-arm cell (fixed scene): arms drawn at the instant of their smallest "
                 "arm-arm distance; top view and perspective")
    fig.savefig(figs[0], dpi=130)

    names = [label for label, _, _ in rows]
    common.distance_goal_figure(t, series, {n: per_row[n][2]["error_m"][:, 0].max(axis=-1)
                                     for n in names}, figs[1],
                         ylabel="smallest arm-arm distance [cm]",
                         titles=("fixed cell: arm-arm clearance over time",
                                 "fixed cell: goal error of the slowest arm"),
                         xlim=(0, min(2.0, t[-1])))

    fig = common.figure((12.0, 4.8))
    for c, (key, title) in enumerate((("contact_rate", "cells with arm-arm contact"),
                                      ("cell_goal_rate", "cells with every goal reached"))):
        common.rate_bars(fig.add_subplot(1, 3, c + 1), names,
                  {f"{fam} cells (n = {sets[fam].size})": [results[n][fam][key] for n in names]
                   for fam in ("pinwheel", "library")}, title)
    ax = fig.add_subplot(1, 3, 3)
    common.per_scene_strip(ax, names, {f"{fam} cells": [per_row[n][1][:, sets[fam]].min(axis=0)
                                                 for n in names]
                                for fam in ("pinwheel", "library")},
                    "smallest arm-arm distance [cm]", "per cell")
    h, lab = ax.get_legend_handles_labels()
    fig.legend(h, lab, loc="outside upper center", ncol=3, fontsize=8)
    fig.savefig(figs[2], dpi=150)

    data = {"setting": {"seed": common.SEED_SETTING, "dt_s": common.ARM_DT, "steps": steps,
                        "other_arms_as_obstacles": True, "fixed_cell": FIXED,
                        "fixed_bases": fb[0], "fixed_q0_rad": fq[0], "fixed_goals_m": fg[0],
                        "pinwheel_cells": n_pin, "pinwheel_seed": 22, "pinwheel_params": params,
                        "library_cells": n_lib, "library_seed": 2026,
                        "start_arm_arm_m": {k: float(start_dist[v].min())
                                            for k, v in sets.items()}},
            "results": results}
    return common.report("four_arms", args.out, data, figs, started)


if __name__ == "__main__":
    main()
