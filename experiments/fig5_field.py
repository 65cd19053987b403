"""Fig. 5: the steering field's magnitude |p| along the path of a Gen3 with several obstacles.

Four spheres lie near the straight path of the end effector, alternately on either side. The
rollout records the total steering term p applied at each step; each obstacle's own share is
recomputed from the recorded states with `jaxdmp.steering_acceleration`, and the instants at
which the end effector passes each obstacle (closest approach) are marked. The seed's
observation: |p| grows while the end effector approaches an obstacle and falls after it passes
(the angle between the velocity and the obstacle becomes large).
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
    sphere_obstacles,
    time_to_goal,
)
from jaxdmp import plots
from jaxdmp.control import ControlConfig

# Headlines (experiments/check.py): the field's peak, the arm's closest approach, the time to
# the goal. Deterministic float32 rollout: rounding only (0.1 mm, 0.01 m/s^2 of a ~20 m/s^2
# peak, the same 10 ms step).
HEADLINES = {
    "peak_field_m_s2": 0.01,  # m/s^2
    "arm_min_clearance_m": 1e-4,  # m
    "time_to_goal_s": 0.005,  # s (half a control step: the same step)
}


def scene(arm):
    """Start EE, goal (3,), sphere centres (4, 3) and radii (4,), metres."""
    x0 = ee_positions(arm, Q0)
    goal = np.array([0.25, 0.5, 0.6])
    d = (goal - x0) / np.linalg.norm(goal - x0)
    up = np.cross(np.cross(d, [0.0, 0.0, 1.0]), d)
    up /= np.linalg.norm(up)
    side = np.cross(d, up)
    fracs = np.array([0.2, 0.4, 0.6, 0.8])
    offsets = np.array([0.08 * side, -0.08 * up, 0.08 * side, -0.08 * up])
    centres = x0 + fracs[:, None] * (goal - x0) + offsets
    return x0, goal, centres, np.array([0.04, 0.045, 0.04, 0.045])


def main(argv=None) -> dict:
    args = parse_args("fig5_field", __doc__, argv)
    started = time.perf_counter()
    steps = 200 if args.quick else 300
    arm = jaxdmp.kinova_gen3_arm()
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    x0, goal, centres, radii = scene(arm)
    gamma, beta = jaxdmp.GAMMA_PYDMP, jaxdmp.BETA_PYDMP
    obs = sphere_obstacles(centres, radii)
    tr = jaxdmp.rollout(dmp, jaxdmp.gains(gamma=gamma, beta=beta),
                        jaxdmp.scenario(Q0[None], goal[None], obs), steps, ARM_DT, arm=arm,
                        config=ControlConfig(avoidance="push"))
    q = np.asarray(tr.q[:, 0])
    field = np.asarray(tr.field[:, 0])  # (T, 3) the term applied at step t
    # The state each step started from: p(t) was evaluated there.
    x_before = ee_positions(arm, np.concatenate([Q0[None], q[:-1]]))
    v_before = np.concatenate([np.zeros((1, 3)), np.asarray(tr.v[:-1, 0])])
    away = x_before[:, None] - centres  # (T, O, 3)
    dist = np.linalg.norm(away, axis=-1)
    closest = centres + radii[:, None] * away / dist[..., None]
    each = np.stack([np.asarray(jaxdmp.steering_acceleration(
        x_before, v_before, closest[:, k:k + 1], gamma, beta)) for k in range(len(radii))], 1)
    t = np.arange(steps) * ARM_DT
    mag = np.linalg.norm(field, axis=-1)
    passes = t[np.argmin(dist, axis=0)]
    recon_err = float(np.max(np.abs(each.sum(1) - field)))

    figs = [os.path.join(args.out, "fig5_field.png"), os.path.join(args.out, "fig5_path.png")]
    series = {"|p| total (applied)": mag}
    series.update({f"|p| from obstacle {k + 1}": np.linalg.norm(each[:, k], axis=-1)
                   for k in range(len(radii))})
    fig = plots.plot_time_series(
        t, series, "steering term |p| [m/s²]",
        title=f"Fig. 5: steering field magnitude along the path (γ = {gamma:g}, β = 20/π)")
    ax = fig.axes[0]
    for k, tp in enumerate(passes):
        ax.axvline(tp, color=f"C{k + 1}", linestyle=":", linewidth=1.2)
        ax.text(tp, ax.get_ylim()[1], f" passes {k + 1}", rotation=90, va="top", ha="right",
                fontsize=7, color=f"C{k + 1}")
    ax.set_xlim(0, min(t[-1], 1.5))
    fig.savefig(figs[0], dpi=150)
    fig = plots.plot_paths_3d({"end-effector path": x_before}, (centres, radii), goal=goal,
                              start=x0, views=((20, -40), (90, -90)),
                              title="Fig. 5 scene: four obstacles along the path (numbered)")
    for ax in fig.axes:
        for k, (c, r) in enumerate(zip(centres, radii)):
            ax.text(c[0], c[1], c[2] + 1.2 * r, str(k + 1), fontsize=11, weight="bold",
                    ha="center", zorder=10)
    fig.savefig(figs[1], dpi=150)
    x_end = ee_positions(arm, q[-1])
    data = {"scene": {"goal_m": goal, "sphere_centres_m": centres, "sphere_radii_m": radii,
                      "gamma": gamma, "beta": beta, "dt_s": ARM_DT, "steps": steps},
            "pass_times_s": passes,
            "peak_field_m_s2": float(mag.max()), "peak_time_s": float(t[np.argmax(mag)]),
            "per_obstacle_peak_time_s": t[np.argmax(np.linalg.norm(each, axis=-1), axis=0)],
            "field_at_pass_m_s2": [float(np.linalg.norm(each[np.argmin(dist[:, k]), k]))
                                   for k in range(len(radii))],
            "per_obstacle_sum_matches_applied_field_max_abs_err": recon_err,
            "arm_min_clearance_m": float(np.min(tr.clearance)),
            "collision": bool(np.min(tr.clearance) < 0),
            "time_to_goal_s": time_to_goal(ee_positions(arm, q), goal, ARM_DT),
            "final_goal_error_m": float(np.linalg.norm(x_end - goal))}
    return report("fig5_field", args.out, data, figs, started)


if __name__ == "__main__":
    main()
