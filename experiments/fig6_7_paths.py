"""Figs. 6-7: a Gen3 end-effector path through an obstacle field, from several views, and the
Cartesian velocities the controller generates (components over time and arrows along the path).

The field: five spheres around the straight path and a horizontal bar (a capsule) under it.
Published gains (gamma = 1000, beta = 20/pi), whole-arm avoidance on. The velocity is the end
effector's real Cartesian velocity J(q) qdot after the joint limits (tau = 1 s, so the DMP's
scaled velocity is in m/s).
"""

from __future__ import annotations

import os
import time

import numpy as np

import jaxdmp
from experiments._common import ARM_DT, Q0, ee_positions, parse_args, report, time_to_goal
from jaxdmp import plots
from jaxdmp.control import ControlConfig

# Headlines (experiments/check.py): closest approach, path length, steps at the joint speed
# limit, time to the goal. Deterministic float32 rollout: rounding only.
HEADLINES = {
    "arm_min_clearance_m": 1e-4,  # m
    "path_length_m": 1e-4,  # m
    "steps_at_joint_speed_limit": 0,  # steps (a count: exact)
    "time_to_goal_s": 0.005,  # s (half a control step: the same step)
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
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    x0, goal, caps = scene(arm)
    obs = jaxdmp.obstacles(caps)
    tr = jaxdmp.rollout(dmp, jaxdmp.gains(gamma=jaxdmp.GAMMA_PYDMP),
                        jaxdmp.scenario(Q0[None], goal[None], obs), steps, ARM_DT, arm=arm,
                        config=ControlConfig(avoidance="push"))
    q = np.asarray(tr.q[:, 0])
    x = np.concatenate([x0[None], ee_positions(arm, q)])  # (T + 1, 3) exact FK
    vel = np.concatenate([np.zeros((1, 3)), np.asarray(tr.v[:, 0])])  # tau = 1: m/s
    t = np.arange(steps + 1) * ARM_DT
    # Per-link clearance from the monitor on the recorded joints (obstacles only).
    mon = jaxdmp.monitor(arm, tr.q, obs, config=jaxdmp.MonitorConfig(self_collision=False,
                                                                      arm_arm=False))
    link_d = np.asarray(mon.obstacle.separation.distance)[:, 0]  # (T, L)

    figs = [os.path.join(args.out, n) for n in ("fig6_paths.png", "fig7_velocity.png",
                                                 "fig7_quiver.png", "fig6_7_clearance.png")]
    fig = plots.plot_paths_3d({"end-effector path": x}, caps, goal=goal, start=x0,
                              views=((25, -40), (90, -90), (0, -90)),
                              title="Fig. 6: end-effector path through an obstacle field "
                                    "(perspective, top, front)", figsize=(16.0, 5.8))
    fig.axes[0].set_box_aspect((1.0, 1.0, 1.0), zoom=0.88)  # room for the z label
    fig.savefig(figs[0], dpi=150)
    # Steps where a joint runs at its speed limit (the controller scales qdot uniformly).
    limited = np.max(np.abs(np.asarray(tr.qdot[:, 0])) / np.asarray(arm.qd_max), -1) > 0.999
    fig = plots.plot_time_series(t, {"end-effector velocity": vel}, "velocity [m/s]",
                                 title="Fig. 7: Cartesian velocity of the end effector")
    ax = fig.axes[0]
    for k in np.flatnonzero(limited):
        ax.axvspan(t[k], t[k + 1], color="0.85", linewidth=0, zorder=0)
    ax.plot([], [], color="0.85", linewidth=6, label="a joint at its speed limit")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_xlim(0.0, min(t[-1], 2.0))
    fig.savefig(figs[1], dpi=150)
    fig = plots.plot_velocity_quiver(x, vel, obstacles=caps, goal=goal, start=x0, every=8,
                                     scale=0.12, view=(90, -90),
                                     title="Fig. 7: velocity vectors along the path (top view)")
    fig.axes[0].set_zticklabels([])  # z points at the viewer: its ticks pile up
    fig.axes[0].set_zlabel("")
    fig.savefig(figs[2], dpi=150)
    plots.plot_time_series(t[1:], {"hand (wrist 2 + bracelet)": link_d[:, -2:].min(-1),
                                   "rest of the arm (links 0-5)": link_d[:, :-2].min(-1)},
                           "clearance [m]", safety=0.0, safety_label="contact",
                           title="Figs. 6-7 scene: clearance to the obstacle field",
                           save=figs[3])
    speed = np.linalg.norm(vel, axis=-1)
    data = {"scene": {"goal_m": goal, "obstacle_a_m": caps.a, "obstacle_b_m": caps.b,
                      "obstacle_radius_m": caps.radius, "gamma": jaxdmp.GAMMA_PYDMP,
                      "beta": jaxdmp.BETA_PYDMP, "dt_s": ARM_DT, "steps": steps},
            "arm_min_clearance_m": float(link_d.min()),
            "rollout_min_clearance_m": float(np.min(tr.clearance)),
            "collision": bool(link_d.min() < 0),
            "closest_link": arm.link_names[int(np.argmin(link_d.min(0)))],
            "peak_speed_m_s": float(speed.max()), "peak_speed_time_s": float(t[speed.argmax()]),
            "steps_at_joint_speed_limit": int(limited.sum()),
            "path_length_m": float(np.sum(np.linalg.norm(np.diff(x, axis=0), axis=-1))),
            "straight_line_m": float(np.linalg.norm(goal - x0)),
            "time_to_goal_s": time_to_goal(x, goal, ARM_DT),
            "final_goal_error_m": float(np.linalg.norm(x[-1] - goal))}
    return report("fig6_7_paths", args.out, data, figs, started)


if __name__ == "__main__":
    main()
