"""New: a goal that jumps and then moves during the motion, with a moving obstacle, for the
Hoffmann et al. (2009) DMP and the seed's simplified form (eq. 6).

A free point (the end effector as the DMP sees it) starts at rest at the origin towards a goal
0.8 m away. At t = 0.3 s the goal jumps 0.32 m sideways and up, then slides at 0.2 m/s for
1 s; a 4.5 cm sphere crosses the Hoffmann path at 0.5 m/s (with gamma = 0 it would hit).
Same gains (K = 156.25, D = 25, published steering gamma = 1000, beta = 20/pi), tau = 1 s.
The Hoffmann form's -K (g - x0) s term makes the acceleration continuous at the start (0 at
t = 0, whatever the goal) and scales an acceleration jump caused by a goal jump by (1 - s);
the simplified form jumps by the full K |dg| (and starts with K |g - x0|).
"""

from __future__ import annotations

import os
import time

import numpy as np

import jaxdmp
from experiments._common import parse_args, report, sphere_obstacles
from jaxdmp import plots

DT = 0.005  # s
T_JUMP, JUMP = 0.3, np.array([0.0, 0.3, 0.1])  # s, m
GOAL_SPEED, SLIDE = np.array([0.0, -0.2, 0.0]), 1.0  # m/s, s
OBSTACLE_START, OBSTACLE_VEL, OBSTACLE_R = np.array([0.56, 0.36, 0.045]), np.array(
    [0.0, -0.5, 0.0]), 0.05


# Headlines (experiments/check.py): the acceleration at the start (Hoffmann none, simplified
# K (g - x0)) and at the goal jump, and the clearance to the moving sphere. Deterministic:
# rounding only.
HEADLINES = {
    "forms.hoffmann.acceleration_at_start_m_s2": 0.01,  # m/s^2
    "forms.simplified.acceleration_at_start_m_s2": 0.01,  # m/s^2
    "forms.hoffmann.acceleration_jump_at_goal_jump_m_s2": 0.01,  # m/s^2
    "forms.hoffmann.min_clearance_to_moving_sphere_m": 1e-4,  # m
}


def goal_trajectory(t) -> np.ndarray:
    """(T, 3) goal at the times t (T,), m."""
    g0 = np.array([0.8, 0.0, 0.0])
    after = t >= T_JUMP
    slide = np.clip(t - T_JUMP, 0.0, SLIDE)[:, None] * GOAL_SPEED
    return g0 + after[:, None] * (JUMP + slide)


def main(argv=None) -> dict:
    args = parse_args("moving_goal", __doc__, argv)
    started = time.perf_counter()
    steps = 400 if args.quick else 600
    t = np.arange(steps) * DT
    goals = goal_trajectory(t)
    # Two scenes per form: the published gamma, and gamma = 0 (no avoidance) for reference.
    obs = sphere_obstacles(np.broadcast_to(OBSTACLE_START, (2, 1, 3)), np.full((2, 1), OBSTACLE_R))
    sc = jaxdmp.scenario(np.zeros((2, 3)), np.broadcast_to(goals[0], (2, 3)), obs,
                         obstacle_velocity=np.broadcast_to(OBSTACLE_VEL, (2, 1, 3)))
    gammas = np.array([jaxdmp.field.GAMMA_PYDMP, 0.0])
    goals2 = np.broadcast_to(goals[:, None], (steps, 2, 3))
    k_jump = int(round(T_JUMP / DT))
    out, series_err, series_acc, paths = {}, {}, {}, {}
    for form in ("hoffmann", "simplified"):
        dmp = jaxdmp.dmp_params(dim=3, form=form)
        tr = jaxdmp.rollout(dmp, jaxdmp.gains(gamma=gammas), sc, steps, DT, goal_traj=goals2)
        x, v = np.asarray(tr.x[:, 0]), np.asarray(tr.v[:, 0])  # tau = 1: v in m/s
        clear = np.asarray(tr.clearance).min(axis=0)  # (2,): gamma 1000, gamma 0
        acc = np.diff(np.concatenate([np.zeros((1, 3)), v]), axis=0) / DT  # applied in step k
        err = np.linalg.norm(x - goals, axis=-1)
        s_jump = float(np.exp(-float(dmp.alpha) * T_JUMP))
        settle = np.flatnonzero(err >= 0.01)
        out[form] = {
            "acceleration_at_start_m_s2": float(np.linalg.norm(acc[0])),
            "acceleration_jump_at_goal_jump_m_s2": float(np.linalg.norm(acc[k_jump]
                                                                        - acc[k_jump - 1])),
            "expected_jump_m_s2": float(156.25 * np.linalg.norm(JUMP)
                                        * ((1.0 - s_jump) if form == "hoffmann" else 1.0)),
            "peak_acceleration_m_s2": float(np.linalg.norm(acc, axis=-1).max()),
            "peak_speed_m_s": float(np.linalg.norm(v, axis=-1).max()),
            "min_clearance_to_moving_sphere_m": float(clear[0]),
            "collision": bool(clear[0] < 0),
            "gamma0_min_clearance_to_moving_sphere_m": float(clear[1]),
            "final_goal_error_m": float(err[-1]),
            "time_within_1cm_of_goal_s": (float((settle[-1] + 1) * DT) if settle.size
                                          and settle[-1] + 1 < steps else None),
        }
        series_err[form] = err
        series_acc[form] = np.linalg.norm(acc, axis=-1)
        paths[f"{form} path"] = x

    figs = [os.path.join(args.out, n) for n in ("moving_goal_error.png",
                                                 "moving_goal_acceleration.png",
                                                 "moving_goal_paths.png")]
    marks = {"goal jumps": T_JUMP, "goal stops": T_JUMP + SLIDE}
    fig = plots.plot_time_series(t, series_err, "distance to the current goal [m]",
                                 title="Moving goal: goal error over time")
    _mark(fig.axes[0], marks)
    fig.savefig(figs[0], dpi=150)
    fig = plots.plot_time_series(t, series_acc, "acceleration |a| [m/s²]",
                                 title="Moving goal: acceleration magnitude")
    _mark(fig.axes[0], marks)
    fig.axes[0].text(0.98, 0.55, "at t = 0: hoffmann 0, simplified K |g - x0|\n"
                     "at the goal jump: hoffmann K |dg| (1 - s), simplified K |dg|",
                     transform=fig.axes[0].transAxes, ha="right", fontsize=8,
                     bbox=dict(facecolor="white", edgecolor="0.8"))
    fig.axes[0].set_xlim(-0.02, min(t[-1], 2.0))
    fig.savefig(figs[1], dpi=150)
    k_close = int(np.argmin(np.linalg.norm(
        paths["hoffmann path"] - (OBSTACLE_START + t[:, None] * OBSTACLE_VEL), axis=-1)))
    centre = OBSTACLE_START + t[k_close] * OBSTACLE_VEL
    paths["goal (moving)"] = goals
    near = t <= 1.0  # the sphere's track while it crosses
    paths["sphere centre (moving)"] = OBSTACLE_START + t[near, None] * OBSTACLE_VEL
    fig = plots.plot_paths_3d(paths, (centre[None], np.array([OBSTACLE_R])), start=np.zeros(3),
                              goal=goals[-1], views=((90, -90), (25, -60)),
                              title=f"Moving goal and a moving sphere (drawn at t = "
                                    f"{t[k_close]:.2f} s, closest to the hoffmann path)")
    fig.savefig(figs[2], dpi=150)
    data = {"scene": {"dt_s": DT, "steps": steps, "goal_jump_time_s": T_JUMP,
                      "goal_jump_m": JUMP, "goal_speed_m_s": GOAL_SPEED, "slide_s": SLIDE,
                      "sphere_start_m": OBSTACLE_START, "sphere_velocity_m_s": OBSTACLE_VEL,
                      "sphere_radius_m": OBSTACLE_R, "K": 156.25, "D": 25.0,
                      "gamma": jaxdmp.field.GAMMA_PYDMP},
            "forms": out}
    return report("moving_goal", args.out, data, figs, started)


def _mark(ax, marks: dict):
    for name, tm in marks.items():
        ax.axvline(tm, color="0.4", linestyle=":", linewidth=1.2)
        ax.text(tm, ax.get_ylim()[1], f" {name}", rotation=90, va="top", ha="right",
                fontsize=8, color="0.3")


if __name__ == "__main__":
    main()
