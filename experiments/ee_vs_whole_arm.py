"""New: end-effector-only (the seed's) vs whole-arm avoidance on the same random scenes.

Each scene: a Gen3 from the forward pose q0 to a random reachable goal 0.3-0.55 m away. The
obstacle-free motion is rolled out first; a sphere (3-5 cm) is then placed on the path of a
middle link (half arm 2, forearm or wrist 1: far from the end effector) at the instant it
passes, 0.35-0.65 of the way through the motion (the construction of tests/test_control.py);
scenes whose sphere touches the arm at q0 (clearance < 3 cm) are dropped. The controllers run
on the same scenes with the same (published) steering gains; the end effector has the same
steering term in all, so the difference is the null-space push of every link: margin
0.15 m with the default repulsion 1 m/s, and hand-set 3 and 6 m/s. Collision = the minimum link
clearance over the motion, from the monitor on the recorded joints, is below 0.
"""

from __future__ import annotations

import os
import time

import numpy as np

import jaxdmp
from experiments._common import (
    ARM_DT,
    Q0,
    ee_positions,
    figure,
    parse_args,
    report,
    sphere_obstacles,
)
from jaxdmp.control import ControlConfig

MIDDLE_LINKS = (3, 4, 5)  # half_arm_2, forearm, spherical_wrist_1
REPULSIONS = (1.0, 3.0, 6.0)  # m/s: the default, and two hand-set values


# Headlines (experiments/check.py): collisions in 48 seeded scenes, end effector only and
# whole arm at each repulsion, and goals at the strongest. Counts of a deterministic run:
# exact (a scene flipping is a change to look at).
HEADLINES = {
    "summary.end-effector only.collisions": 0,  # scenes
    "summary.whole arm (1 m/s).collisions": 0,  # scenes
    "summary.whole arm (3 m/s).collisions": 0,  # scenes
    "summary.whole arm (6 m/s).collisions": 0,  # scenes
    "summary.whole arm (6 m/s).goal_reached_within_1cm": 0,  # scenes
}


def _measure(arm, q, obs, goal) -> dict:
    """(B,) minimum link clearance over the motion and final goal error, m."""
    return dict(min_link_clearance_m=link_clearance(arm, q, obs).min(axis=(0, 2)),
                goal_error_m=np.linalg.norm(ee_positions(arm, q[-1, :, 0]) - goal, axis=-1))


def link_clearance(arm, q, obs) -> np.ndarray:
    """(T, B, 1, dof) joints -> (T, B, L) every link's distance to its nearest obstacle, m."""
    res = jaxdmp.monitor(arm, q, obs, config=jaxdmp.MonitorConfig(self_collision=False,
                                                                   arm_arm=False))
    return np.asarray(res.obstacle.separation.distance)[:, :, 0]


def make_scenes(arm, dmp, n: int, steps: int, seed: int = 0):
    """Random goals and link-path spheres; returns dict of arrays, B <= n scenes kept."""
    rng = np.random.default_rng(seed)
    x0 = ee_positions(arm, Q0)
    # More candidates than needed: some goals are not reached, some spheres touch q0.
    m = 3 * n
    direction = rng.normal(size=(m, 3)) * np.array([0.6, 1.0, 0.6])
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    goal = x0 + direction * rng.uniform(0.3, 0.55, (m, 1))
    goal[:, 2] = np.clip(goal[:, 2], 0.15, 0.8)
    empty = sphere_obstacles(np.zeros((m, 1, 3)), np.zeros((m, 1)), mask=np.zeros((m, 1), bool))
    q0 = np.broadcast_to(Q0, (m, 1, 7))
    free = jaxdmp.rollout(dmp, jaxdmp.gains(gamma=jaxdmp.field.GAMMA_PYDMP),
                          jaxdmp.scenario(q0, goal[:, None], empty), steps, ARM_DT, arm=arm,
                          config=ControlConfig(avoidance="ee"))
    reached = np.linalg.norm(ee_positions(arm, free.q[-1, :, 0]) - goal, axis=-1) < 0.01
    # The free motion takes about 1.1 s: place the sphere 0.35-0.65 of the way through it.
    k = rng.integers(int(0.4 / ARM_DT), int(0.7 / ARM_DT), m)
    link = rng.choice(MIDDLE_LINKS, m)
    caps = arm.kinematics(free.q[k, np.arange(m), 0]).capsules  # (m, L)
    centre = 0.5 * (np.asarray(caps.a) + np.asarray(caps.b))[np.arange(m), link]
    radius = rng.uniform(0.03, 0.05, m)
    obs = sphere_obstacles(centre[:, None], radius[:, None])
    start_clear = link_clearance(arm, np.asarray(q0)[None], obs)[0].min(-1)
    keep = np.flatnonzero(reached & (start_clear > 0.03))[:n]
    return dict(goal=goal[keep], centre=centre[keep], radius=radius[keep], link=link[keep],
                t_place=k[keep] * ARM_DT, candidates=m, x0=x0)


def main(argv=None) -> dict:
    args = parse_args("ee_vs_whole_arm", __doc__, argv)
    started = time.perf_counter()
    n, steps = (12, 200) if args.quick else (48, 300)
    arm = jaxdmp.kinova_gen3_arm()
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    sc = make_scenes(arm, dmp, n, steps)
    b = len(sc["goal"])
    obs = sphere_obstacles(sc["centre"][:, None], sc["radius"][:, None])
    scen = jaxdmp.scenario(np.broadcast_to(Q0, (b, 1, 7)), sc["goal"][:, None], obs)
    results = {}
    tr = jaxdmp.rollout(dmp, jaxdmp.gains(gamma=jaxdmp.field.GAMMA_PYDMP), scen, steps, ARM_DT,
                        arm=arm, config=ControlConfig(avoidance="ee"))
    results["end-effector only"] = _measure(arm, tr.q, obs, sc["goal"])
    # Every repulsion in one batch: gains broadcast per scene.
    n_rep = len(REPULSIONS)
    reps = np.repeat(REPULSIONS, b)
    tile = lambda x: np.concatenate([x] * n_rep)  # noqa: E731
    obs_all = sphere_obstacles(tile(sc["centre"])[:, None], tile(sc["radius"])[:, None])
    tr = jaxdmp.rollout(dmp, jaxdmp.gains(gamma=jaxdmp.field.GAMMA_PYDMP, repulsion=reps),
                        jaxdmp.scenario(np.broadcast_to(Q0, (n_rep * b, 1, 7)),
                                        tile(sc["goal"])[:, None], obs_all),
                        steps, ARM_DT, arm=arm, config=ControlConfig(avoidance="push"))
    every = _measure(arm, tr.q, obs_all, tile(sc["goal"]))
    for i, rep in enumerate(REPULSIONS):
        results[f"whole arm ({rep:g} m/s)"] = {k: v[i * b:(i + 1) * b] for k, v in every.items()}

    summary = {}
    for name, r in results.items():
        d, err = r["min_link_clearance_m"], r["goal_error_m"]
        summary[name] = {"collisions": int(np.sum(d < 0)), "scenes": b,
                         "min_link_clearance_m": {"min": d.min(), "median": np.median(d),
                                                  "mean": d.mean()},
                         "goal_reached_within_1cm": int(np.sum(err < 0.01)),
                         "goal_error_m_max": err.max()}
    figs = [os.path.join(args.out, "ee_vs_whole_arm_collisions.png"),
            os.path.join(args.out, "ee_vs_whole_arm_clearance.png")]
    _bar_figure(summary, b, figs[0])
    _paired_figure(results, figs[1])
    data = {"scenes": {"count": b, "candidates": sc["candidates"], "goal_m": sc["goal"],
                       "sphere_centre_m": sc["centre"], "sphere_radius_m": sc["radius"],
                       "link_whose_path_holds_the_sphere": [arm.link_names[i]
                                                            for i in sc["link"]],
                       "gamma": jaxdmp.field.GAMMA_PYDMP, "beta": jaxdmp.field.BETA_PYDMP,
                       "dt_s": ARM_DT, "steps": steps},
            "summary": summary,
            "per_scene_min_link_clearance_m": {k: v["min_link_clearance_m"]
                                               for k, v in results.items()}}
    return report("ee_vs_whole_arm", args.out, data, figs, started)


def _bar_figure(summary, b, path):
    fig = figure((7.0, 4.4))
    ax = fig.add_subplot()
    names = list(summary)
    hits = [summary[k]["collisions"] for k in names]
    reached = [summary[k]["goal_reached_within_1cm"] for k in names]
    xs = np.arange(len(names))
    bars = ax.bar(xs - 0.2, hits, 0.4, color=["C3", "C1", "C0", "C2"][:len(names)],
                  label="scenes with a collision")
    ax.bar(xs + 0.2, reached, 0.4, color="0.7", label="goal reached (< 1 cm)")
    for rect, h in zip(bars, hits):
        ax.text(rect.get_x() + rect.get_width() / 2, h, f"{h}/{b}", ha="center", va="bottom")
    ax.set_xticks(xs, names)
    ax.set_ylabel(f"number of scenes (of {b})")
    ax.set_ylim(0, b * 1.15)
    ax.set_title("End-effector-only vs whole-arm avoidance\n"
                 f"({b} scenes, a sphere on a middle link's path, γ = 1000)")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(True, axis="y", alpha=0.3)
    fig.savefig(path, dpi=150)


def _paired_figure(results: dict, path):
    """Each scene's minimum link clearance under every controller, joined by a grey line."""
    fig = figure((7.5, 4.8))
    ax = fig.add_subplot()
    names = list(results)
    vals = np.stack([results[k]["min_link_clearance_m"] for k in names])  # (C, B)
    xs = np.arange(len(names))
    rng = np.random.default_rng(0)
    jitter = rng.uniform(-0.08, 0.08, vals.shape[1])
    for b in range(vals.shape[1]):
        ax.plot(xs + jitter[b], vals[:, b], color="0.75", linewidth=0.6, zorder=1)
    for c in range(len(names)):
        hit = vals[c] < 0
        ax.scatter(xs[c] + jitter[hit], vals[c, hit], s=18, color="C3", zorder=2,
                   label="collision" if c == 0 else None)
        ax.scatter(xs[c] + jitter[~hit], vals[c, ~hit], s=18, color="C2", zorder=2,
                   label="clear" if c == len(names) - 1 else None)
        ax.hlines(np.median(vals[c]), xs[c] - 0.25, xs[c] + 0.25, color="k", linewidth=2,
                  zorder=3, label="median" if c == 0 else None)
    ax.axhline(0.0, color="r", linestyle="--", linewidth=1, label="contact")
    ax.set_xticks(xs, names)
    ax.set_ylabel("minimum link clearance over the motion [m]")
    ax.set_title("Per scene: minimum link clearance (grey lines join the same scene)")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.savefig(path, dpi=150)


if __name__ == "__main__":
    main()
