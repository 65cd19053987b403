"""Figs. 8-10: two Gen3 arms sharing a workspace, in the seed's setting first.

Arm A stands at the origin facing +x; arm B 0.77 m away (at (0.75, 0.15, 0)) facing it, its
hand 13 cm under the straight path of A's end effector.

The seed's setting (Sec. IV-C): "the pose of the second arm remained constant during the
movement of the first arm": B is frozen and its 8 link capsules are static obstacles of A
(Sec. V-B: "adding the links of the opposite manipulator as obstacles represented by
capsules"). A runs the seed's eq. 6 (the simplified DMP, tau = 1, K = 156.25, D = 25) with
the steering field at the end effector only and no joint speed limits (the seed's kinematic
simulator). gamma = 35 (the paper's); beta is left open by the paper: 20/pi (the published
value) and 1 (where gamma = 35 steers clear in fig4_gamma's search); gamma = 0 as the
baseline. The seed measured only the end effector ("not all collision between the two arms
can be avoided"): both the end effector's and every link's clearance to B are reported.

Beside it, the library's extensions on the same cell, the shipped gains and DMP
(`jaxdmp.shipped`) with the whole-arm safety layer:
- B frozen (static obstacles), as in the seed;
- both arms controlled in one scene (A = 2 arms), each treating the other's links as moving
  obstacles: phase 1, B's goal is its own hand (it may yield with its joints: the JSON says
  how far); phase 2, both move, B's hand rising across A's path.
Clearance between the arms: the monitor's arm-arm distances on the recorded joints.
"""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

import jaxdmp
from experiments._common import (
    ARM_DT,
    K_SEED,
    Q0,
    SEED_GAINS,
    ee_positions,
    figure,
    no_speed_limits,
    parse_args,
    report,
    seed_dmp,
    time_to_goal,
    yaw_pose,
)
from jaxdmp import plots
from jaxdmp.control import ControlConfig
from jaxdmp.shipped import shipped_dmp, shipped_gains

BASE_B = yaw_pose(np.pi, [0.75, 0.15, 0.0])
# B's start: its hand 13 cm under the middle of A's straight path (found by a rollout of B
# alone to that point from q0).
Q_B = np.array([0.072, 0.323, 0.049, 2.029, 0.011, 1.085, 0.0])
GOAL_A = np.array([0.35, 0.45, 0.5])
GOAL_B = np.array([0.5, -0.1, 0.55])  # phase 2: B's hand rises across A's path
# The seed's setting: (label, gamma, beta).
SEED_CASES = (("γ = 0", 0.0, jaxdmp.field.BETA_PYDMP),
              ("γ = 35, β = 20/π", jaxdmp.field.GAMMA_SEED, jaxdmp.field.BETA_PYDMP),
              ("γ = 35, β = 1", SEED_GAINS["gamma"], SEED_GAINS["beta"]))
# Headline numbers (`experiments.check`): JSON path -> absolute tolerance, m (deterministic
# rollouts; float32 summation order only).
HEADLINES = {
    "seed_setting.cases.1.ee_min_clearance_m": 1e-4,
    "seed_setting.cases.2.ee_min_clearance_m": 1e-4,
    "seed_setting.cases.2.arm_min_clearance_m": 1e-4,
    "library.b_frozen.arm_min_clearance_m": 1e-4,
    "library.phase_2.min_arm_arm_distance_m": 1e-4,
}


def arm_arm_distance(arm, q, bases) -> np.ndarray:
    """(T, B, 2, dof) joints -> (T, B) smallest distance between the two arms' links, m."""
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3), np.float32),
                                           np.zeros(1, np.float32)), np.zeros(1, bool))
    res = jaxdmp.monitor(arm, q, empty, base=bases,
                         config=jaxdmp.MonitorConfig(self_collision=False))
    return np.asarray(res.arm_arm.separation.distance).min(axis=(-1, -2))


def point_capsule_distance(x, caps) -> np.ndarray:
    """(..., 3) points -> (...) smallest distance to the capsules' surfaces (L,), m."""
    a, b, r = (np.asarray(v, np.float64) for v in (caps.a, caps.b, caps.radius))
    ab = b - a
    t = np.clip(np.einsum("...lk,lk->...l", x[..., None, :] - a, ab)
                / np.maximum(np.einsum("lk,lk->l", ab, ab), 1e-300), 0.0, 1.0)
    near = a + t[..., None] * ab
    return (np.linalg.norm(x[..., None, :] - near, axis=-1) - r).min(axis=-1)


def _batched(gains, n):
    """Gains with every field broadcast to (n,) (one entry per scene)."""
    return jaxdmp.gains(**{f.name: np.broadcast_to(np.asarray(getattr(gains, f.name)), (n,))
                           for f in dataclasses.fields(gains)})


def main(argv=None) -> dict:
    args = parse_args("fig8_10_dual", __doc__, argv)
    started = time.perf_counter()
    steps = 200 if args.quick else 300
    arm = jaxdmp.kinova_gen3_arm()
    bases = np.stack([np.eye(4, dtype=np.float32), BASE_B])
    hand_b = ee_positions(arm, Q_B, BASE_B)
    caps_b = arm.kinematics(Q_B, BASE_B).capsules  # B's constant pose
    x0a = ee_positions(arm, Q0)
    t = (np.arange(steps) + 1) * ARM_DT

    # 1. The seed's setting: B frozen as 8 static capsules, A alone, eq. 6, end effector only.
    n = len(SEED_CASES)
    frozen = jaxdmp.obstacles(capsules_per_scene(caps_b, n))
    sc = jaxdmp.scenario(np.broadcast_to(Q0, (n, 1, 7)), np.broadcast_to(GOAL_A, (n, 1, 3)),
                         frozen)
    g = jaxdmp.gains(gamma=np.array([c[1] for c in SEED_CASES]),
                     beta=np.array([c[2] for c in SEED_CASES]))
    tr = jaxdmp.rollout(seed_dmp(K_SEED, (n, 1)), g, sc, steps, ARM_DT, arm=no_speed_limits(arm),
                        config=ControlConfig(avoidance="ee", other_arms=False))
    q_seed = np.asarray(tr.q)[:, :, 0]  # (T, n, 7)
    ee_seed = ee_positions(arm, q_seed)  # (T, n, 3)
    ee_clear = point_capsule_distance(ee_seed, caps_b)  # (T, n)
    arm_clear = np.asarray(tr.clearance)[:, :, 0]  # every link of A to B's capsules
    cases = []
    for i, (label, gamma, beta) in enumerate(SEED_CASES):
        cases.append({"case": label, "gamma": gamma, "beta": beta,
                      "ee_min_clearance_m": float(ee_clear[:, i].min()),
                      "ee_contact": bool(ee_clear[:, i].min() < 0),
                      "arm_min_clearance_m": float(arm_clear[:, i].min()),
                      "arm_contact": bool(arm_clear[:, i].min() < 0),
                      "time_to_goal_s": time_to_goal(ee_seed[:, i], GOAL_A, ARM_DT)})

    # 2. The library: shipped gains and DMP, the safety layer. B frozen (static obstacles) ...
    gains, dmp = shipped_gains(), shipped_dmp()
    safe = ControlConfig(avoidance="safe")
    fz = jaxdmp.rollout(dmp, _batched(gains, 1),
                        jaxdmp.scenario(Q0[None, None], GOAL_A[None, None],
                                        jaxdmp.obstacles(capsules_per_scene(caps_b, 1))),
                        steps, ARM_DT, arm=arm, config=safe)
    fz_clear = np.asarray(fz.clearance)[:, 0, 0]
    fz_ee = ee_positions(arm, fz.q[:, 0, 0])
    # ... and both arms controlled, phases 1 and 2 as two scenes.
    goals = np.stack([np.stack([GOAL_A, hand_b]), np.stack([GOAL_A, GOAL_B])])
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((2, 1, 3), np.float32),
                                           np.zeros((2, 1), np.float32)), np.zeros((2, 1), bool))
    sc2 = jaxdmp.scenario(np.broadcast_to(np.stack([Q0, Q_B]), (2, 2, 7)), goals, empty,
                          base=np.broadcast_to(bases, (2, 2, 4, 4)))
    tr2 = jaxdmp.rollout(dmp, _batched(gains, 2), sc2, steps, ARM_DT, arm=arm,
                         config=dataclasses.replace(safe, other_arms=True))
    q2 = np.asarray(tr2.q)  # (T, 2, 2, 7)
    dist2 = arm_arm_distance(arm, tr2.q, bases)  # (T, 2)
    ee2 = ee_positions(arm, q2, bases)  # (T, 2, 2, 3)
    library = {"b_frozen": {"arm_min_clearance_m": float(fz_clear.min()),
                            "arm_contact": bool(fz_clear.min() < 0),
                            "time_to_goal_s": time_to_goal(fz_ee, GOAL_A, ARM_DT)}}
    for i, key in enumerate(("phase_1", "phase_2")):
        library[key] = {
            "min_arm_arm_distance_m": float(dist2[:, i].min()),
            "contact": bool(dist2[:, i].min() < 0),
            "arm_A_time_to_goal_s": time_to_goal(ee2[:, i, 0], GOAL_A, ARM_DT),
            "arm_B_time_to_goal_s": time_to_goal(ee2[:, i, 1], goals[i, 1], ARM_DT),
            "arm_B_max_joint_motion_rad": float(np.abs(q2[:, i, 1] - Q_B).max()),
            "arm_B_max_hand_motion_m": float(np.linalg.norm(ee2[:, i, 1] - hand_b,
                                                            axis=-1).max())}

    figs = [os.path.join(args.out, f) for f in ("fig8_two_arms.png", "fig9_one_arm_path.png",
                                                 "fig10_velocity.png", "fig8_10_clearance.png")]
    caps_a = lambda q: arm.kinematics(q).capsules  # noqa: E731
    caps2 = lambda k, i, a: arm.kinematics(q2[k, i, a], bases[a]).capsules  # noqa: E731
    plots.plot_paths_3d({"arm A end effector": ee2[:, 1, 0], "arm B end effector": ee2[:, 1, 1]},
                        start=x0a, goal=GOAL_A, views=((25, -65), (90, -90)),
                        arms={"arm A, t = 0": caps_a(Q0), "arm B, t = 0": caps_b,
                              f"arm A, t = {t[-1]:.1f} s": caps2(-1, 1, 0),
                              f"arm B, t = {t[-1]:.1f} s": caps2(-1, 1, 1)},
                        title="Fig. 8 (library): two Gen3 arms sharing a workspace, both "
                              "moving (shipped gains, safety layer)",
                        figsize=(12.0, 5.8), save=figs[0])
    pick = 2  # gamma 35, beta 1: the seed case that steers its end effector clear
    k_close = int(np.argmin(arm_clear[:, pick]))
    # gamma = 0 is not drawn: its path lies under gamma = 35, beta = 20/pi (the gap stated).
    gap = float(np.linalg.norm(ee_seed[:, 0] - ee_seed[:, 1], axis=-1).max())
    plots.plot_paths_3d({f"arm A end effector, {c[0]}": ee_seed[:, i]
                         for i, c in enumerate(SEED_CASES) if i > 0},
                        start=x0a, goal=GOAL_A, views=((25, -65), (0, -90)),
                        arms={"arm A, t = 0": caps_a(Q0),
                              f"arm A, t = {t[k_close]:.2f} s ({SEED_CASES[pick][0]}: its links "
                              f"nearest B)": caps_a(q_seed[k_close, pick]),
                              "arm B (constant pose: static obstacles)": caps_b},
                        title="Fig. 9 (seed's setting: eq. 6, end effector only): arm A's path "
                              f"past arm B (γ = 0, not drawn, within {gap * 1000:.0f} mm of "
                              "γ = 35, β = 20/π)", figsize=(12.0, 5.8), save=figs[1])
    vel = {f"seed's setting, {SEED_CASES[pick][0]}: arm A": np.asarray(tr.v)[:, pick, 0],
           "library, phase 1: arm A": np.asarray(tr2.v)[:, 0, 0],
           "library, phase 2: arm A": np.asarray(tr2.v)[:, 1, 0],
           "library, phase 2: arm B": np.asarray(tr2.v)[:, 1, 1]}
    tau = float(np.asarray(dmp.tau).ravel()[0])  # v is tau dx/dt
    vel = {k: v / (tau if k.startswith("library") else 1.0) for k, v in vel.items()}
    plots.plot_time_series(t, vel, "velocity [m/s]",
                           title="Fig. 10: Cartesian velocities of the end effectors",
                           save=figs[2])
    _clearance_figure(t, SEED_CASES, ee_clear, arm_clear,
                      {"B frozen: every link of A to B": fz_clear,
                       "phase 1: arm to arm": dist2[:, 0],
                       "phase 2: arm to arm": dist2[:, 1]}, figs[3])
    data = {"scene": {"base_B": BASE_B, "q_A0_rad": Q0, "q_B0_rad": Q_B, "goal_A_m": GOAL_A,
                      "goal_B_phase2_m": GOAL_B, "hand_B_m": hand_b, "dt_s": ARM_DT,
                      "steps": steps},
            "seed_setting": {"dmp": "eq. 6 (form='simplified'), tau 1", "K": K_SEED,
                             "D": 2.0 * np.sqrt(K_SEED), "avoidance": "end effector only",
                             "joint_speed_limits": None,
                             "arm_B": "frozen: its link capsules static obstacles",
                             "max_gap_gamma_0_vs_35_beta_20_over_pi_m": gap,
                             "cases": cases},
            "library": {"gains": {f.name: np.asarray(getattr(gains, f.name))
                                  for f in dataclasses.fields(gains)},
                        "K": float(np.asarray(dmp.K).ravel()[0]), **library}}
    return report("fig8_10_dual", args.out, data, figs, started)


def _clearance_figure(t, cases, ee_clear, arm_clear, library, path):
    """Small multiples: the seed's end-effector and whole-arm clearance, then the library's;
    markers offset per line, so that lines that coincide stay visible."""
    fig = figure((13.0, 4.2))
    panels = (("seed's setting: end effector of A to B",
               {c[0]: ee_clear[:, i] for i, c in enumerate(cases)}),
              ("seed's setting: every link of A to B",
               {c[0]: arm_clear[:, i] for i, c in enumerate(cases)}),
              ("library (shipped gains, safety layer)", library))
    for k, (title, series) in enumerate(panels):
        ax = fig.add_subplot(1, 3, k + 1)
        for i, (label, y) in enumerate(series.items()):
            ax.plot(t, y, color=f"C{i}", linestyle=("-", "--", ":")[i % 3], marker="os^"[i % 3],
                    markevery=(4 * i, 15), markersize=4, label=label)
        ax.axhline(0.0, color="r", linewidth=1, label="contact")
        ax.set_xlim(0.0, min(2.0, t[-1]))
        ax.set_xlabel("time [s]")
        ax.set_ylabel("clearance [m]")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2))
    fig.suptitle("Figs. 8-10: clearance between the arms", fontsize=10)
    fig.savefig(path, dpi=150)


def capsules_per_scene(caps, n):
    """Capsules (L,) -> (n, L): one copy per scene."""
    return jaxdmp.Capsule(*(np.broadcast_to(np.asarray(v), (n, *np.shape(v)))
                            for v in (caps.a, caps.b, caps.radius)))


if __name__ == "__main__":
    main()
