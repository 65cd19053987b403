"""Figs. 6-7: a Gen3 end-effector path through an obstacle field, from several views, and the
Cartesian velocities the controller generates (components over time and arrows along the path).

The field: five spheres around the straight path and a horizontal bar (a capsule) under it.
The seed's setting first: its eq. 6 (the simplified DMP, tau = 1, K = 156.25, D = 25), the
field at the end effector only, no joint speed limits (the seed's kinematic simulator);
gamma = 35 (the paper's Fig. 4 value; Figs. 6-7 state none) and beta = 1 (left open by the
paper; at 20/pi gamma = 35 does not steer clear in fig4_gamma's search). Beside it, the
library's extension on the same field: the Hoffmann DMP with the shipped gains and the
whole-arm safety layer (`jaxdmp.shipped`), the Gen3's joint speed limits on. The velocity is
the end effector's real Cartesian velocity J(q) qdot (the DMP's scaled velocity over tau).
"""

from __future__ import annotations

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
)
from jaxdmp import plots
from jaxdmp.control import ControlConfig
from jaxdmp.shipped import shipped_dmp, shipped_gains

GAMMA, BETA = SEED_GAINS["gamma"], SEED_GAINS["beta"]  # the seed's setting (docstring)
# Headline numbers (`experiments.check`): JSON path -> absolute tolerance, m (deterministic
# rollouts, float32 summation order only).
HEADLINES = {
    "seed_setting.ee_min_clearance_m": 1e-4,
    "seed_setting.arm_min_clearance_m": 1e-4,
    "library.arm_min_clearance_m": 1e-4,
}


def scene(arm):
    """Start EE, goal (3,), and the obstacle field as a Capsule (6,) (spheres: a == b)."""
    x0 = ee_positions(arm, Q0)
    goal = np.array([0.2, 0.55, 0.45])
    d = (goal - x0) / np.linalg.norm(goal - x0)
    up = np.cross(np.cross(d, [0.0, 0.0, 1.0]), d)
    up /= np.linalg.norm(up)
    side = np.cross(d, up)
    line = lambda f: x0 + f * (goal - x0)  # noqa: E731
    a = np.array([line(0.15) + 0.07 * side, line(0.35) - 0.07 * up, line(0.5) + 0.08 * side,
                  line(0.65) - 0.06 * up + 0.04 * side, line(0.85) + 0.07 * side,
                  line(0.45) - 0.15 * up - 0.15 * side])
    b = a.copy()
    b[-1] = a[-1] + 0.3 * side  # the bar under the path
    radius = np.array([0.04, 0.04, 0.05, 0.035, 0.04, 0.03])
    return x0, goal, jaxdmp.Capsule(a.astype(np.float32), b.astype(np.float32),
                                    radius.astype(np.float32))


def main(argv=None) -> dict:
    args = parse_args("fig6_7_paths", __doc__, argv)
    started = time.perf_counter()
    steps = 200 if args.quick else 300
    arm = jaxdmp.kinova_gen3_arm()
    x0, goal, caps = scene(arm)
    obs = jaxdmp.obstacles(caps)
    sc = jaxdmp.scenario(Q0[None], goal[None], obs)
    runs = {}
    for name, dmp, gains, a, cfg in (
            ("seed", seed_dmp(K_SEED, (1,)), jaxdmp.gains(gamma=GAMMA, beta=BETA),
             no_speed_limits(arm), ControlConfig(avoidance="ee")),
            ("library", shipped_dmp(), shipped_gains(), arm, ControlConfig(avoidance="safe"))):
        tr = jaxdmp.rollout(dmp, gains, sc, steps, ARM_DT, arm=a, config=cfg)
        q = np.asarray(tr.q[:, 0])
        tau = float(np.asarray(dmp.tau).ravel()[0])
        # Per-link clearance from the monitor on the recorded joints (obstacles only).
        mon = jaxdmp.monitor(arm, tr.q, obs, config=jaxdmp.MonitorConfig(
            self_collision=False, arm_arm=False))
        runs[name] = {"q": q, "qdot": np.asarray(tr.qdot[:, 0]),
                      "x": np.concatenate([x0[None], ee_positions(arm, q)]),  # (T + 1, 3)
                      "vel": np.concatenate([np.zeros((1, 3)), np.asarray(tr.v[:, 0]) / tau]),
                      "link_d": np.asarray(mon.obstacle.separation.distance)[:, 0]}  # (T, L)
    t = np.arange(steps + 1) * ARM_DT
    x, vel = runs["seed"]["x"], runs["seed"]["vel"]

    figs = [os.path.join(args.out, n) for n in ("fig6_paths.png", "fig7_velocity.png",
                                                 "fig7_quiver.png", "fig6_7_clearance.png")]
    fig = plots.plot_paths_3d({"seed's setting (eq. 6, end effector only)": x,
                               "library (shipped gains, safety layer)": runs["library"]["x"]},
                              caps, goal=goal, start=x0,
                              views=((25, -40), (90, -90), (0, -90)),
                              title="Fig. 6: end-effector path through an obstacle field "
                                    "(perspective, top, front)", figsize=(16.0, 5.8))
    fig.axes[0].set_box_aspect((1.0, 1.0, 1.0), zoom=0.88)  # room for the z label
    fig.savefig(figs[0], dpi=150)
    # The library's steps where a joint runs at its speed limit (the seed's have none).
    limited = np.max(np.abs(runs["library"]["qdot"]) / np.asarray(arm.qd_max), -1) > 0.999
    fig = plots.plot_time_series(t, {"seed's setting": vel, "library": runs["library"]["vel"]},
                                 "velocity [m/s]",
                                 title="Fig. 7: Cartesian velocity of the end effector")
    for ax in fig.axes:
        for k in np.flatnonzero(limited):
            ax.axvspan(t[k], t[k + 1], color="0.85", linewidth=0, zorder=0)
        ax.set_xlim(0.0, min(t[-1], 2.0))
    fig.axes[0].plot([], [], color="0.85", linewidth=6, label="library: a joint at its limit")
    fig.axes[0].legend(fontsize=8, loc="lower right")  # empty there: the motion has ended
    fig.savefig(figs[1], dpi=150)
    fig = plots.plot_velocity_quiver(x, vel, obstacles=caps, goal=goal, start=x0, every=8,
                                     scale=0.12, view=(90, -90),
                                     title="Fig. 7 (seed's setting): velocity vectors along "
                                           "the path (top view)")
    fig.axes[0].set_zticklabels([])  # z points at the viewer: its ticks pile up
    fig.axes[0].set_zlabel("")
    fig.savefig(figs[2], dpi=150)
    _clearance_figure(t[1:], runs, figs[3])
    data = {"scene": {"goal_m": goal, "obstacle_a_m": caps.a, "obstacle_b_m": caps.b,
                      "obstacle_radius_m": caps.radius, "dt_s": ARM_DT, "steps": steps},
            "seed_setting": {"dmp": "eq. 6 (form='simplified'), tau 1", "K": K_SEED,
                             "D": 2.0 * np.sqrt(K_SEED), "gamma": GAMMA, "beta": BETA,
                             "avoidance": "end effector only", "joint_speed_limits": None,
                             **_measures(arm, runs["seed"], caps, goal, x0)},
            "library": {"controller": "Hoffmann DMP, shipped gains, safety layer",
                        "steps_at_joint_speed_limit": int(limited.sum()),
                        **_measures(arm, runs["library"], caps, goal, x0)}}
    return report("fig6_7_paths", args.out, data, figs, started)


def _measures(arm, run, caps, goal, x0) -> dict:
    """The numbers of one run: clearances (end-effector point, every link), speed, path."""
    x, vel, link_d = run["x"], run["vel"], run["link_d"]
    ab = np.asarray(caps.b, np.float64) - np.asarray(caps.a, np.float64)
    rel = x[:, None] - np.asarray(caps.a, np.float64)
    s = np.clip(np.einsum("tok,ok->to", rel, ab) / np.maximum(np.einsum("ok,ok->o", ab, ab),
                                                               1e-300), 0.0, 1.0)
    ee_d = np.linalg.norm(rel - s[..., None] * ab, axis=-1) - np.asarray(caps.radius)
    speed = np.linalg.norm(vel, axis=-1)
    return {"ee_min_clearance_m": float(ee_d.min()),
            "arm_min_clearance_m": float(link_d.min()),
            "collision": bool(link_d.min() < 0),
            "start_clearance_m": float(link_d[0].min()),
            "closest_link": arm.link_names[int(np.argmin(link_d.min(0)))],
            "peak_speed_m_s": float(speed.max()),
            "path_length_m": float(np.sum(np.linalg.norm(np.diff(x, axis=0), axis=-1))),
            "straight_line_m": float(np.linalg.norm(goal - x0)),
            "time_to_goal_s": time_to_goal(x, goal, ARM_DT),
            "final_goal_error_m": float(np.linalg.norm(x[-1] - goal))}


def _clearance_figure(t, runs, path):
    """Hand and rest-of-arm clearance, one panel per controller."""
    fig = figure((11.0, 4.0))
    for k, (name, title) in enumerate((("seed", "seed's setting (eq. 6, end effector only)"),
                                       ("library", "library (shipped gains, safety layer)"))):
        d = runs[name]["link_d"]
        ax = fig.add_subplot(1, 2, k + 1)
        for i, (label, y) in enumerate((("hand (wrist 2 + bracelet)", d[:, -2:].min(-1)),
                                        ("rest of the arm (links 0-5)", d[:, :-2].min(-1)))):
            ax.plot(t, y, color=f"C{i}", linestyle=("-", "--")[i], marker="os"[i],
                    markevery=(6 * i, 15), markersize=3, label=label)
        ax.axhline(0.0, color="r", linewidth=1, label="contact")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("clearance [m]")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Figs. 6-7 scene: clearance to the obstacle field", fontsize=10)
    fig.savefig(path, dpi=150)


if __name__ == "__main__":
    main()
