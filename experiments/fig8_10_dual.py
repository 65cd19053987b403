"""Figs. 8-10: two Gen3 arms sharing a workspace; clearance between the arms over time.

Arm A stands at the origin facing +x; arm B 0.77 m away (at (0.75, 0.15, 0)) facing it, its
hand reaching under the straight path of A's end effector. Both are one scene of a rollout
with A = 2 arms: each arm's controller treats the other arm's links as obstacles
(`ControlConfig(other_arms=True)`; whole-arm avoidance on).

- Phase 1 (Figs. 8-9): A moves; B is given its own hand position as goal, so its hand stays
  put (its elbow may yield in the null space: the JSON reports how far its joints move). The
  seed's literal set-up, B frozen with its links as static obstacles, is run too (A = 1).
- Phase 2: both move; B's hand rises across A's path.
- Fig. 10: the Cartesian velocities. Clearance between the arms: the monitor's arm-arm
  distances on the recorded joints.

Gains: the shipped tuned gains (jaxdmp/data/tuned_gains.json), the published ones (gamma 1000,
beta 20/pi, repulsion 1 m/s) and no avoidance at all (gamma 0, repulsion 0), per scene.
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
    parse_args,
    report,
    time_to_goal,
    yaw_pose,
)
from jaxdmp import plots
from jaxdmp.control import ControlConfig
from jaxdmp.shipped import load_tuned_gains

BASE_B = yaw_pose(np.pi, [0.75, 0.15, 0.0])
# B's start: its hand 13 cm under the middle of A's straight path (found by a rollout of B
# alone to that point from q0).
Q_B = np.array([0.072, 0.323, 0.049, 2.029, 0.011, 1.085, 0.0])
GOAL_A = np.array([0.35, 0.45, 0.5])
GOAL_B = np.array([0.5, -0.1, 0.55])  # phase 2: B's hand rises across A's path


# Headlines (experiments/check.py): the arm-arm clearance with the shipped gains in both
# phases (the README's 6.8 mm and -3.5 cm), with the published gains, and how far arm B's
# joints move in phase 1. Deterministic float32 rollouts: rounding only.
HEADLINES = {
    "results.phase 1, shipped.min_arm_arm_distance_m": 1e-4,  # m
    "results.phase 2, shipped.min_arm_arm_distance_m": 1e-4,  # m
    "results.phase 1, published.min_arm_arm_distance_m": 1e-4,  # m
    "results.phase 1, shipped.arm_B_max_joint_motion_rad": 1e-3,  # rad
}


def arm_arm_distance(arm, q, bases) -> np.ndarray:
    """(T, B, 2, dof) joints -> (T, B) smallest distance between the two arms' links, m."""
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3), np.float32),
                                           np.zeros(1, np.float32)), np.zeros(1, bool))
    res = jaxdmp.monitor(arm, q, empty, base=bases,
                         config=jaxdmp.MonitorConfig(self_collision=False))
    return np.asarray(res.arm_arm.separation.distance).min(axis=(-1, -2))


def main(argv=None) -> dict:
    args = parse_args("fig8_10_dual", __doc__, argv)
    started = time.perf_counter()
    steps = 200 if args.quick else 300
    arm = jaxdmp.kinova_gen3_arm()
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    bases = np.stack([np.eye(4, dtype=np.float32), BASE_B])
    hand_b = ee_positions(arm, Q_B, BASE_B)
    shipped, source = load_tuned_gains()
    published = dict(gamma=jaxdmp.GAMMA_PYDMP, beta=jaxdmp.BETA_PYDMP, repulsion=1.0)
    none = dict(gamma=0.0, repulsion=0.0)
    # (name, phase, gains): every scene one batch entry; gains broadcast per scene.
    scenes = [("phase 1, shipped", 1, shipped), ("phase 2, shipped", 2, shipped),
              ("phase 1, published", 1, published), ("phase 2, published", 2, published),
              ("phase 1, no avoidance", 1, none), ("phase 2, no avoidance", 2, none)]
    n = len(scenes)
    field = lambda k, d: np.array([s[2].get(k, d) for s in scenes])  # noqa: E731
    g = jaxdmp.gains(gamma=field("gamma", 0.0), beta=field("beta", jaxdmp.BETA_PYDMP),
                     repulsion=field("repulsion", 1.0), margin=field("margin", 0.15))
    goals = np.stack([np.stack([GOAL_A, hand_b if ph == 1 else GOAL_B]) for _, ph, _ in scenes])
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((n, 1, 3), np.float32),
                                           np.zeros((n, 1), np.float32)), np.zeros((n, 1), bool))
    sc = jaxdmp.scenario(np.broadcast_to(np.stack([Q0, Q_B]), (n, 2, 7)), goals, empty,
                         base=np.broadcast_to(bases, (n, 2, 4, 4)))
    tr = jaxdmp.rollout(dmp, g, sc, steps, ARM_DT, arm=arm,
                        config=ControlConfig(avoidance="push", other_arms=True))
    q = np.asarray(tr.q)  # (T, n, 2, 7)
    dist = arm_arm_distance(arm, tr.q, bases)  # (T, n)
    ee = ee_positions(arm, q, bases)  # (T, n, 2, 3)

    # The seed's literal phase 1: B frozen, its 8 link capsules static obstacles of A alone.
    caps_b = arm.kinematics(Q_B, BASE_B).capsules
    frozen = jaxdmp.rollout(dmp, jaxdmp.gains(**shipped),
                            jaxdmp.scenario(Q0[None], GOAL_A[None], jaxdmp.obstacles(caps_b)),
                            steps, ARM_DT, arm=arm, config=ControlConfig(avoidance="push"))
    frozen_d = np.asarray(frozen.clearance)[:, 0]

    results = {}
    for i, (name, _, _) in enumerate(scenes):
        results[name] = {
            "min_arm_arm_distance_m": float(dist[:, i].min()),
            "collision": bool(dist[:, i].min() < 0),
            "arm_A_time_to_goal_s": time_to_goal(ee[:, i, 0], GOAL_A, ARM_DT),
            "arm_A_final_goal_error_m": float(np.linalg.norm(ee[-1, i, 0] - GOAL_A)),
            "arm_B_final_goal_error_m": float(np.linalg.norm(ee[-1, i, 1] - goals[i, 1])),
            "arm_B_max_joint_motion_rad": float(np.abs(q[:, i, 1] - Q_B).max()),
            "arm_B_max_hand_motion_m": float(np.linalg.norm(ee[:, i, 1] - hand_b,
                                                            axis=-1).max()),
        }
    results["phase 1, B frozen (static obstacles), shipped"] = {
        "min_arm_arm_distance_m": float(frozen_d.min()),
        "collision": bool(frozen_d.min() < 0),
        "arm_A_time_to_goal_s": time_to_goal(ee_positions(arm, frozen.q[:, 0]), GOAL_A,
                                             ARM_DT)}

    t = (np.arange(steps) + 1) * ARM_DT
    figs = [os.path.join(args.out, n) for n in ("fig8_two_arms.png", "fig9_one_arm_path.png",
                                                 "fig10_velocity.png", "fig8_10_clearance.png")]
    caps = lambda i, k, a: arm.kinematics(q[k, i, a], bases[a]).capsules  # noqa: E731
    x0a = ee_positions(arm, Q0)
    plots.plot_paths_3d({"arm A end effector": ee[:, 1, 0], "arm B end effector": ee[:, 1, 1]},
                        start=x0a, goal=GOAL_A, views=((25, -65), (90, -90)),
                        arms={"arm A, t = 0": arm.kinematics(Q0).capsules,
                              "arm B, t = 0": caps_b,
                              f"arm A, t = {t[-1]:.1f} s": caps(1, -1, 0),
                              f"arm B, t = {t[-1]:.1f} s": caps(1, -1, 1)},
                        title="Fig. 8: two Gen3 arms sharing a workspace, both moving "
                              "(shipped gains)", figsize=(12.0, 5.8), save=figs[0])
    k_mid = int(np.argmin(dist[:, 0]))
    plots.plot_paths_3d({"arm A end effector": ee[:, 0, 0]}, start=x0a, goal=GOAL_A,
                        views=((25, -65), (0, -90)),
                        arms={"arm A, t = 0": arm.kinematics(Q0).capsules,
                              f"arm A, t = {t[k_mid]:.2f} s (closest)": caps(0, k_mid, 0),
                              f"arm A, t = {t[-1]:.1f} s": caps(0, -1, 0),
                              "arm B (holding its hand still)": caps(0, -1, 1)},
                        title="Fig. 9: arm A's end-effector path past arm B (phase 1)",
                        figsize=(12.0, 5.8), save=figs[1])
    vel = np.asarray(tr.v)  # tau = 1: m/s
    plots.plot_time_series(t, {"phase 1: arm A": vel[:, 0, 0], "phase 2: arm A": vel[:, 1, 0],
                               "phase 2: arm B": vel[:, 1, 1]}, "velocity [m/s]",
                           title="Fig. 10: Cartesian velocities of the end effectors",
                           save=figs[2])
    series = {name: dist[:, i] for i, (name, _, _) in enumerate(scenes)}
    series["phase 1, B frozen (static obstacles), shipped"] = frozen_d
    fig = plots.plot_time_series(t, series, "distance between the arms [m]", safety=0.0,
                                 safety_label="contact", figsize=(10.0, 4.6),
                                 title="Figs. 8-10: clearance between the two arms "
                                       "(all links; phase 1: A moves, phase 2: both)")
    ax = fig.axes[0]
    ax.set_xlim(0.0, min(1.5, t[-1]))
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.savefig(figs[3], dpi=150)
    data = {"scene": {"base_B": BASE_B, "q_A0_rad": Q0, "q_B0_rad": Q_B, "goal_A_m": GOAL_A,
                      "goal_B_phase2_m": GOAL_B, "hand_B_m": hand_b, "dt_s": ARM_DT,
                      "steps": steps, "shipped_gains": shipped, "shipped_source": source,
                      "published_gains": published},
            "results": results}
    return report("fig8_10_dual", args.out, data, figs, started)


if __name__ == "__main__":
    main()
