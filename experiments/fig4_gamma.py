"""Fig. 4: the same scene with gamma = 0, the seed's gamma = 35 and the published gamma = 1000.

A Gen3 moves its end effector from a forward pose to a goal up and to the left; a 6 cm sphere
sits 2 cm off the straight path half way, two more spheres beside it. Every gamma is a batch
entry of one rollout (gains broadcast per scene). Whole-arm avoidance is on, so the links
other than the hand are pushed clear; the end effector's path is the steering term's doing.
Also: the same scene for a free point (the seed's view of the end effector as a point) and a
sweep of gamma showing the clearance of the end-effector point and of the whole arm.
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
    time_to_goal,
)
from jaxdmp import plots
from jaxdmp.control import ControlConfig

GAMMAS = (0.0, jaxdmp.GAMMA_SEED, jaxdmp.GAMMA_PYDMP)
SWEEP = (0.0, 10.0, 35.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 3000.0, 5000.0, 10000.0)


# Headlines (experiments/check.py): the closest approach of the end effector at gamma = 0,
# 35 (the seed's) and 1000 (published), and of the whole arm at 1000. A seeded, deterministic
# float32 rollout: 0.1 mm allows for rounding (XLA builds, CPUs) and is far below the cm the
# figure is about.
HEADLINES = {
    "gamma.0.ee_point_min_clearance_m": 1e-4,  # m
    "gamma.35.ee_point_min_clearance_m": 1e-4,  # m
    "gamma.1000.ee_point_min_clearance_m": 1e-4,  # m
    "gamma.1000.arm_min_clearance_m": 1e-4,  # m
}


def scene(arm):
    """Start q0, goal (3,), sphere centres (3, 3) and radii (3,), metres."""
    x0 = ee_positions(arm, Q0)
    goal = x0 + np.array([-0.15, 0.5, 0.15])
    d = (goal - x0) / np.linalg.norm(goal - x0)
    up = np.cross(np.cross(d, [0.0, 0.0, 1.0]), d)
    up /= np.linalg.norm(up)
    side = np.cross(d, up)
    centres = np.array([x0 + 0.5 * (goal - x0) + 0.02 * up,
                        x0 + 0.25 * (goal - x0) - 0.12 * up + 0.10 * side,
                        x0 + 0.8 * (goal - x0) + 0.12 * side])
    return x0, goal, centres, np.array([0.06, 0.04, 0.05])


def point_clearance(x, centres, radii):
    """(T, B, 3) paths -> (B,) smallest distance of the point to the spheres' surfaces, m."""
    return (np.linalg.norm(x[:, :, None] - centres, axis=-1) - radii).min(axis=(0, 2))


def main(argv=None) -> dict:
    args = parse_args("fig4_gamma", __doc__, argv)
    started = time.perf_counter()
    steps = 200 if args.quick else 300
    arm = jaxdmp.kinova_gen3_arm()
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    x0, goal, centres, radii = scene(arm)
    gammas = np.array(SWEEP if not args.quick else (0.0, 35.0, 1000.0, 3000.0))
    n = len(gammas)
    obs = sphere_obstacles(np.broadcast_to(centres, (n, 3, 3)), np.broadcast_to(radii, (n, 3)))
    sc = jaxdmp.scenario(np.broadcast_to(Q0, (n, 1, 7)), np.broadcast_to(goal, (n, 1, 3)), obs)
    tr = jaxdmp.rollout(dmp, jaxdmp.gains(gamma=gammas), sc, steps, ARM_DT, arm=arm,
                        config=ControlConfig(avoidance="push"))
    x = ee_positions(arm, tr.q[:, :, 0])  # (T, n, 3) exact FK
    ee_clear = point_clearance(x, centres, radii)
    arm_clear = np.asarray(tr.clearance)[:, :, 0].min(axis=0)

    # The free point: the same spheres, x0 and goal.
    pobs = sphere_obstacles(np.broadcast_to(centres, (n, 3, 3)), np.broadcast_to(radii, (n, 3)))
    ptr = jaxdmp.rollout(dmp, jaxdmp.gains(gamma=gammas),
                         jaxdmp.scenario(np.broadcast_to(x0, (n, 3)),
                                         np.broadcast_to(goal, (n, 3)), pobs), steps, ARM_DT)
    px = np.asarray(ptr.x)
    p_clear = point_clearance(px, centres, radii)

    pick = [int(np.flatnonzero(gammas == g)[0]) for g in GAMMAS]
    per_gamma = {}
    for i in pick:
        per_gamma[f"{gammas[i]:g}"] = {
            "ee_point_min_clearance_m": ee_clear[i],
            "arm_min_clearance_m": arm_clear[i],
            "arm_collision": bool(arm_clear[i] < 0),
            "ee_point_collision": bool(ee_clear[i] < 0),
            "time_to_goal_s": time_to_goal(x[:, i], goal, ARM_DT),
            "free_point_min_clearance_m": p_clear[i],
            "free_point_collision": bool(p_clear[i] < 0),
            "free_point_time_to_goal_s": time_to_goal(px[:, i], goal, ARM_DT),
        }

    figs = []
    spheres = (centres, radii)
    label = lambda g: f"γ = {g:g}"  # noqa: E731
    figs.append(os.path.join(args.out, "fig4_gamma_arm.png"))
    plots.plot_paths_3d({label(gammas[i]): x[:, i] for i in pick}, spheres, goal=goal,
                        start=x0, views=((20, -40), (90, -90)),
                        title="Fig. 4: Gen3 end-effector path for different γ "
                              "(β = 20/π, whole-arm avoidance)", save=figs[-1])
    figs.append(os.path.join(args.out, "fig4_gamma_point.png"))
    plots.plot_paths_3d({label(gammas[i]): px[:, i] for i in pick}, spheres, goal=goal,
                        start=x0, views=((20, -40), (90, -90)),
                        title="Fig. 4 (free point): path for different γ (β = 20/π)",
                        save=figs[-1])
    figs.append(os.path.join(args.out, "fig4_gamma_sweep.png"))
    _sweep_figure(gammas, ee_clear, arm_clear, p_clear, figs[-1])
    data = {"scene": {"start_q_rad": Q0, "start_ee_m": x0, "goal_m": goal,
                      "sphere_centres_m": centres, "sphere_radii_m": radii,
                      "dt_s": ARM_DT, "steps": steps, "beta": jaxdmp.BETA_PYDMP},
            "gamma": per_gamma,
            "sweep": {"gamma": gammas, "ee_point_min_clearance_m": ee_clear,
                      "arm_min_clearance_m": arm_clear,
                      "free_point_min_clearance_m": p_clear}}
    return report("fig4_gamma", args.out, data, figs, started)


def _sweep_figure(gammas, ee_clear, arm_clear, p_clear, path):
    fig = figure()
    ax = fig.add_subplot()
    g = np.maximum(gammas, 1.0)  # gamma = 0 drawn at 1 on the log axis
    ax.plot(g, arm_clear, "o-", label="Gen3: whole arm (all links)")
    ax.plot(g, ee_clear, "s-", label="Gen3: end-effector point")
    ax.plot(g, p_clear, "^--", label="free point")
    ax.axhline(0.0, color="r", linestyle="--", linewidth=1.2, label="contact")
    for ref, name in ((jaxdmp.GAMMA_SEED, "seed 35"), (jaxdmp.GAMMA_PYDMP, "published 1000")):
        ax.axvline(ref, color="0.5", linestyle=":", linewidth=1)
        ax.text(ref, ax.get_ylim()[1], name, rotation=90, va="top", ha="right", fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("steering gain γ (γ = 0 drawn at 1)")
    ax.set_ylabel("minimum clearance over the motion [m]")
    ax.set_title("Fig. 4 scene: clearance vs γ (β = 20/π)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.savefig(path, dpi=150)


if __name__ == "__main__":
    main()
