"""New (moving obstacles with the arm, eq. 6): spheres crossing a Gen3's workspace.

Each scene: a Gen3 from q0 to a goal 0.3-0.55 m away, and two spheres moving in straight lines
at 0.1-0.4 m/s (`Scenario.obstacle_velocity`):
- a "path" sphere (3-6 cm) crossing the straight hand path at 30-70 % of its length, at
  t_c 0.1-0.8 s, perpendicular to the path;
- a "link" sphere (4-6 cm) crossing the middle of a link (half arm 1, half arm 2, forearm or
  spherical wrist 1) where that link rests at the goal (the end pose of the motion without
  avoidance), at t_c 0.8-1.8 s, perpendicular to the link: it comes for an arm that holds
  still at its goal.
Drawn scenes are kept when both spheres start >= 3 cm from the arm, the swept spheres stay
>= 2 cm from the base and the shoulder (links no joint moves away: an unavoidable contact),
and at the end of the horizon (3 s) both have left the goal and the arm's rest pose (so
every goal is reachable once they have passed). The fixed case (the figure over time): q0 to
x0 + (-0.10, 0.40, 0.10) m; a 5 cm sphere at 0.3 m/s through the middle of the straight path
at 0.25 s, a 6 cm sphere at 0.2 m/s from the front through the forearm of the rest pose at 1.2 s.

The seed's eq. 6 (`_common.SEED_SETTING`: end-effector-only, no joint speed limits) steers
the hand by the spheres' positions at each step; the safety layer's dampers also take their
velocities (a sphere that approaches makes the links retreat: the damper bounds the closing
speed of link and sphere together). Controllers: `_common.CONTROLLERS`. Measured, exact, on
the recorded joints against the spheres where they are after each step (`jaxdmp.metrics.
link_clearance`): contact (< 0) per sphere, the smallest clearance, goal reached (within 1 cm
over the last 0.5 s), time to goal.
"""

from __future__ import annotations

import os
import time

import numpy as np

import jaxdmp
from experiments import _common as common
from jaxdmp import metrics, plots

LINKS = (2, 3, 4, 5)  # half_arm_1, half_arm_2, forearm, spherical_wrist_1
HORIZON_S = 3.0  # the scenes are drawn for it (the spheres have left by then)
FIXED_GOAL = np.array([-0.10, 0.40, 0.10])  # m, from the start hand
# (radius m, speed m/s, crossing time s, where): the fixed case's spheres.
FIXED_SPHERES = ((0.05, 0.3, 0.25, "path"), (0.06, 0.2, 1.2, "link"))
SPHERES = ("path", "link")
SHOWN = (common.CONTROLLERS[1][0], common.CONTROLLERS[4][0])  # the snapshot figure's rows
INSTANTS = (0.0, 0.2, 1.0, 1.3, 2.5)  # s, the snapshot figure's columns


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perpendicular(axis, rng_dir):
    """Unit vectors (..., 3) perpendicular to `axis`, from the raw directions `rng_dir`."""
    axis = _unit(axis)
    d = rng_dir - np.sum(rng_dir * axis, -1, keepdims=True) * axis
    return _unit(d)


def rest_pose(arm, q0, goal, steps: int):
    """(B, 7) the joints where the motion without avoidance (the seed's eq. 6, gamma 0, no
    obstacles) ends: the rest pose the link spheres come for."""
    b = q0.shape[0]
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((b, 1, 3), np.float32),
                                           np.zeros((b, 1), np.float32)), np.zeros((b, 1), bool))
    sc = jaxdmp.scenario(q0[:, None], goal[:, None], empty)
    rows = [r for r in common.controller_rows(("seed",)) if r[2]["gamma"] == 0.0]
    tr = next(iter(common.rollout_rows(arm, sc, steps, rows).values()))
    return tr.q[-1, :, 0]


def spheres(arm, q0, goal, q_rest, radius, speed, t_c, along, link, dirs):
    """Sphere centres at t = 0 (B, 2, 3) and velocities (B, 2, 3): the path sphere through
    the straight hand path at `along` at t_c[:, 0], the link sphere through the middle of
    link `link` of the rest pose at t_c[:, 1]; dirs (B, 2, 3) raw directions made
    perpendicular to the path and to the link."""
    x0 = common.ee_positions(arm, q0)
    p_path = x0 + along[:, None] * (goal - x0)
    caps = arm.kinematics(q_rest).capsules
    i = np.arange(q0.shape[0])
    la, lb = np.asarray(caps.a)[i, link], np.asarray(caps.b)[i, link]
    p_link = 0.5 * (la + lb)
    v = speed[..., None] * np.stack([_perpendicular(goal - x0, dirs[:, 0]),
                                     _perpendicular(lb - la, dirs[:, 1])], 1)
    cross = np.stack([p_path, p_link], 1)
    return (cross - t_c[..., None] * v).astype(np.float32), v.astype(np.float32)


def _sphere_clearance(arm, q, centre, radius) -> np.ndarray:
    """(B, 2): each sphere's distance to the arm at joints q (B, 7), m."""
    obs = jaxdmp.obstacles(jaxdmp.sphere(centre, radius))
    res = jaxdmp.monitor(arm, q[:, None], obs, config=jaxdmp.MonitorConfig(
        self_collision=False, arm_arm=False, all_pairs=True))
    return np.asarray(res.all_obstacles.distance)[:, 0].min(axis=-2)


def _checks(arm, q0, q_rest, goal, centre, vel, radius) -> np.ndarray:
    """(B,) the scenes whose spheres meet the module docstring's conditions."""
    start = _sphere_clearance(arm, q0, centre, radius).min(-1) >= 0.03
    end_c = centre + HORIZON_S * vel
    end = _sphere_clearance(arm, q_rest, end_c.astype(np.float32), radius).min(-1) >= 0.01
    end &= (np.linalg.norm(end_c - goal[:, None], axis=-1) - radius).min(-1) >= 0.05
    # The swept spheres against the base and the shoulder at q0.
    kin = arm.kinematics(q0).capsules
    fixed = jaxdmp.Capsule(np.asarray(kin.a)[:, :2], np.asarray(kin.b)[:, :2],
                           np.asarray(kin.radius)[:, :2])
    swept = jaxdmp.Capsule(centre, end_c.astype(np.float32), radius)
    sep = np.asarray(jaxdmp.geometry.pairwise_separation(fixed, swept).distance)  # (B, 2, 2)
    return start & end & (sep.min(axis=(-1, -2)) >= 0.02)


def scenes(arm, n: int, seed: int, steps: int):
    """The fixed case (scene 0) and n family scenes (module docstring): q0 (1 + n, 7),
    goals (1 + n, 3), sphere centres at t = 0 (1 + n, 2, 3), velocities (1 + n, 2, 3), radii
    (1 + n, 2), and the family's drawn parameters. One rollout finds every rest pose."""
    rng = np.random.default_rng(seed)
    m = 4 * n  # candidates: some spheres start on the arm or sweep the base
    q0 = (np.asarray(common.Q0) + rng.uniform(-0.15, 0.15, (m, 7)) * [2, 1, 1, 1, 1, 1, 0])
    q0 = np.concatenate([np.asarray(common.Q0)[None], q0]).astype(np.float32)
    x0 = common.ee_positions(arm, q0)
    direction = _unit(rng.normal(size=(m, 3)) * [0.6, 1.0, 0.6])
    goal = x0[1:] + direction * rng.uniform(0.3, 0.55, (m, 1))
    goal[:, 2] = np.clip(goal[:, 2], 0.15, 0.8)
    goal = np.concatenate([x0[:1] + FIXED_GOAL, goal]).astype(np.float32)
    q_rest = rest_pose(arm, q0, goal, steps)
    (r1, s1, t1, _), (r2, s2, t2, _) = FIXED_SPHERES
    radius = np.concatenate([[[r1, r2]], np.stack([rng.uniform(0.03, 0.06, m),
                                                   rng.uniform(0.04, 0.06, m)], 1)])
    speed = np.concatenate([[[s1, s2]], rng.uniform(0.1, 0.4, (m, 2))])
    t_c = np.concatenate([[[t1, t2]], np.stack([rng.uniform(0.1, 0.8, m),
                                                rng.uniform(0.8, 1.8, m)], 1)])
    along = np.concatenate([[0.5], rng.uniform(0.3, 0.7, m)])
    link = np.concatenate([[4], rng.choice(LINKS, m)])  # the fixed case: the forearm
    # The fixed case's spheres: one rising through the path, one from the front to the forearm.
    dirs = np.concatenate([[[[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]], rng.normal(size=(m, 2, 3))])
    centre, vel = spheres(arm, q0, goal, q_rest, radius, speed, t_c, along, link, dirs)
    radius = radius.astype(np.float32)
    reached = np.linalg.norm(common.ee_positions(arm, q_rest) - goal, axis=-1) < 0.01
    good = reached & _checks(arm, q0, q_rest, goal, centre, vel, radius)
    if not good[0]:
        raise RuntimeError("the fixed case does not meet the conditions")
    keep = 1 + np.flatnonzero(good[1:])[:n]
    if keep.size < n:
        raise RuntimeError(f"only {keep.size} of {m} scenes meet the conditions")
    keep = np.concatenate([[0], keep])
    params = dict(speed_m_s=speed[keep[1:]], crossing_time_s=t_c[keep[1:]],
                  radius_m=radius[keep[1:]], path_fraction=along[keep[1:]],
                  link=[arm.link_names[i] for i in link[keep[1:]]])
    return q0[keep], goal[keep], centre[keep], vel[keep], radius[keep], params


def main(argv=None) -> dict:
    args = common.parse_args("moving_obstacles", __doc__, argv)
    started = time.perf_counter()
    steps, n = (150, 4) if args.quick else (int(round(HORIZON_S / common.ARM_DT)), 32)
    arm = jaxdmp.kinova_gen3_arm()
    q0, goal, centre, vel, radius, params = scenes(arm, n, seed=22,
                                                   steps=int(round(HORIZON_S / common.ARM_DT)))
    b = q0.shape[0]
    sc = jaxdmp.scenario(q0[:, None], goal[:, None], jaxdmp.obstacles(
        jaxdmp.sphere(centre, radius)), obstacle_velocity=vel)
    rows = common.controller_rows()
    trs = common.rollout_rows(arm, sc, steps, rows)
    fam = np.arange(1, b)

    stats = {}
    for label, _, _ in rows:
        tr = trs[label]
        lc = metrics.link_clearance(arm, tr, sc, common.ARM_DT)
        per_sphere = np.asarray(lc.min_distance)[:, 0].min(axis=-2)  # (B, 2)
        gm = common.goal_metrics(arm, tr.q, goal[:, None])
        stats[label] = {"per_sphere": per_sphere, "goals": gm,
                        "series": np.asarray(lc.nearest_distance)[:, :, 0]}
    ok = np.zeros(b, bool)  # reachable: some run reaches the goal without contact
    for st in stats.values():
        ok |= st["goals"]["reached"][:, 0] & (st["per_sphere"].min(-1) >= 0)
    results = {}
    for label, group, gains in rows:
        st = stats[label]
        ps, reached = st["per_sphere"], st["goals"]["reached"][:, 0]
        ttg = st["goals"]["time_to_goal_s"][:, 0]
        results[label] = {
            "group": group, "gains": gains,
            "fixed": {"min_clearance_m": {s: float(ps[0, k]) for k, s in enumerate(SPHERES)},
                      "contact": bool(ps[0].min() < 0), "reached": bool(reached[0]),
                      "time_to_goal_s": ttg[0],
                      "final_error_m": float(st["goals"]["final_error_m"][0, 0])},
            "family": {"scenes": int(fam.size), "reachable": int(ok[fam].sum()),
                       "contact_rate": float(np.mean(ps[fam].min(-1) < 0)),
                       "contact_rate_by_sphere": {s: float(np.mean(ps[fam, k] < 0))
                                                  for k, s in enumerate(SPHERES)},
                       "min_clearance_m": float(ps[fam].min()),
                       "median_min_clearance_m": float(np.median(ps[fam].min(-1))),
                       "goal_rate": float(reached[fam].mean()),
                       "goal_rate_reachable": float(reached[fam][ok[fam]].mean())
                       if ok[fam].any() else None,
                       "median_time_to_goal_s": float(np.nanmedian(ttg[fam]))
                       if reached[fam].any() else None},
        }

    t = np.arange(1, steps + 1) * common.ARM_DT
    figs = [os.path.join(args.out, f) for f in ("moving_obstacles_snapshots.png",
                                                "moving_obstacles_clearance.png",
                                                "moving_obstacles_family.png")]
    _snapshots(arm, trs, q0[0], goal[0], centre[0], vel[0], radius[0], t, figs[0])

    labels = [label for label, _, _ in rows]
    common.distance_goal_figure(t, {la: stats[la]["series"][:, 0] for la in labels},
                         {la: stats[la]["goals"]["error_m"][:, 0, 0] for la in labels}, figs[1],
                         ylabel="arm's clearance to the spheres [cm]",
                         titles=("fixed case: clearance over time (every link)",
                                 "fixed case: goal error"),
                         marks=[(t_c, f"{where} sphere\n crosses")
                                for _, _, t_c, where in FIXED_SPHERES])

    fig = common.figure((13.0, 4.8))
    common.rate_bars(fig.add_subplot(1, 3, 1), labels,
              {f"{s} sphere": [results[la]["family"]["contact_rate_by_sphere"][s]
                               for la in labels] for s in SPHERES},
              f"scenes with contact, by sphere ({fam.size} scenes)")
    common.rate_bars(fig.add_subplot(1, 3, 2), labels,
              {"goal reached": [results[la]["family"]["goal_rate"] for la in labels]},
              "goals reached")
    ax = fig.add_subplot(1, 3, 3)
    common.per_scene_strip(ax, labels, {f"{s} sphere": [stats[la]["per_sphere"][fam, k]
                                                 for la in labels]
                                 for k, s in enumerate(SPHERES)},
                    "smallest clearance per scene and sphere [cm]", "per scene")
    h, lab = ax.get_legend_handles_labels()
    fig.legend(h, lab, loc="outside upper center", ncol=3, fontsize=8)
    fig.savefig(figs[2], dpi=150)

    data = {"setting": {"seed": common.SEED_SETTING, "dt_s": common.ARM_DT, "steps": steps,
                        "fixed_goal_m": goal[0], "fixed_q0_rad": q0[0],
                        "fixed_spheres": [dict(radius_m=r, speed_m_s=s, crossing_time_s=tc,
                                               through=w) for r, s, tc, w in FIXED_SPHERES],
                        "fixed_sphere_centres_t0_m": centre[0], "fixed_sphere_velocity_m_s": vel[0],
                        "family_scenes": n, "family_seed": 22, "family_params": params},
            "results": results}
    return common.report("moving_obstacles", args.out, data, figs, started)


def _snapshots(arm, trs, q0, goal, centre, vel, radius, t, path):
    """The fixed case over time: the shown controllers (rows) at INSTANTS (columns)."""
    from matplotlib.lines import Line2D

    fig = common.figure((3.4 * len(INSTANTS), 3.6 * len(SHOWN) + 0.6))
    x0 = common.ee_positions(arm, q0)
    for r, label in enumerate(SHOWN):
        q = np.concatenate([q0[None], trs[label].q[:, 0, 0]])  # (T + 1, 7), t = 0 first
        ee = common.ee_positions(arm, q)
        for c, when in enumerate(INSTANTS):
            k = min(int(round(when / common.ARM_DT)), q.shape[0] - 1)
            ax = fig.add_subplot(len(SHOWN), len(INSTANTS), r * len(INSTANTS) + c + 1,
                                 projection="3d")
            now = centre + k * common.ARM_DT * vel
            for s in range(centre.shape[0]):  # the spheres first (under the paths)
                xs, ys, zs = plots.capsule_surface(now[s], now[s], radius[s])
                ax.plot_surface(xs, ys, zs, color=f"C{s}", alpha=0.3, linewidth=0)
                seg = np.stack([centre[s], centre[s] + t[-1] * vel[s]])
                ax.plot(*seg.T, color=f"C{s}", linewidth=0.8, linestyle=":")
                ax.quiver(*now[s], *(0.25 * vel[s]), color=f"C{s}", linewidth=1.2,
                          arrow_length_ratio=0.4)
            plots.plot_arm_3d(ax, arm.kinematics(q[k]).capsules, "0.25", linewidth=4.0)
            ax.plot(*ee[:k + 1].T, color="C3", linewidth=1.6)
            common.mark_start_goal(ax, x0, goal)
            common.frame_3d(ax, ((-0.15, 0.75), (-0.3, 0.6), (0.0, 0.9)), (20, -120))
            ax.set_title(f"{label}\nt = {k * common.ARM_DT:.2f} s", fontsize=8)
    fig.legend(handles=[
        Line2D([], [], color="0.25", linewidth=4, label="arm at the instant"),
        Line2D([], [], color="C3", linewidth=1.6, label="hand path so far"),
        Line2D([], [], color="C0", linewidth=6, alpha=0.4, label="path sphere (arrow: velocity)"),
        Line2D([], [], color="C1", linewidth=6, alpha=0.4, label="link sphere (arrow: velocity)"),
        Line2D([], [], color="k", marker="o", linestyle="", label="start"),
        Line2D([], [], color="#27ae60", marker="*", markersize=12, linestyle="",
               markeredgecolor="k", label="goal")], loc="outside lower center", ncol=6,
        fontsize=8)
    fig.suptitle("Moving obstacles (fixed case): the arm and the spheres at five instants "
                 "(dotted: each sphere's whole line of motion)", fontsize=10)
    fig.savefig(path, dpi=130)


if __name__ == "__main__":
    main()
