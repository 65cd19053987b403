"""Fig. 5: the steering field's magnitude |p| along the path of a Gen3 with several obstacles.

Four spheres lie near the straight path of the end effector, alternately on either side.
The seed's setting first: its eq. 6 (the simplified DMP, tau = 1, K = 156.25, D = 25), the
field at the end effector only, no joint speed limits; gamma = 35 (the paper's Fig. 4 value;
Fig. 5 states none) and beta = 1 (the paper leaves beta open; at 20/pi gamma = 35 does not
steer clear in fig4_gamma's search). The rollout records the total steering term p applied at
each step; each obstacle's own share is recomputed from the recorded states with
`jaxdmp.steering_acceleration`, and the instants at which the end effector passes each
obstacle (closest approach) are marked. The seed's observations: |p| grows while the end
effector approaches an obstacle and falls after it passes (the angle between the velocity and
the obstacle becomes large), and "the direction of the potential field effect is not uniform
between small steps": the angle between successive steps' p is measured.
Beside it, the library's extension on the same scene: the Hoffmann DMP with the shipped gains
and the whole-arm safety layer (`jaxdmp.shipped`).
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
    sphere_obstacles,
    time_to_goal,
)
from jaxdmp import plots
from jaxdmp.control import ControlConfig
from jaxdmp.shipped import shipped_dmp, shipped_gains

GAMMA, BETA = SEED_GAINS["gamma"], SEED_GAINS["beta"]  # the seed's setting (docstring)
# Headline numbers (`experiments.check`): JSON path -> absolute tolerance (deterministic
# rollouts, float32 summation order only): times in s (one step), fields in m/s^2, m.
HEADLINES = {
    "peak_time_s": 0.011,
    "peak_field_m_s2": 1e-3,
    "ee_min_clearance_m": 1e-4,
    "library.arm_min_clearance_m": 1e-4,
}


def turn_angles(p) -> np.ndarray:
    """(T, 3) field -> (T - 1,) angle between successive steps' p, rad (0 where either is 0)."""
    a, b = p[:-1], p[1:]
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    ok = (na > 0) & (nb > 0)
    cos = np.einsum("tk,tk->t", a, b) / np.where(ok, na * nb, 1.0)
    return np.where(ok, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)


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
    x0, goal, centres, radii = scene(arm)
    gamma, beta = GAMMA, BETA
    obs = sphere_obstacles(centres, radii)
    sc = jaxdmp.scenario(Q0[None], goal[None], obs)
    # The seed's setting at the chosen beta, and at the published 20/pi beside it.
    seed = {b: _seed_run(arm, sc, x0, centres, radii, gamma, b, steps)
            for b in (beta, jaxdmp.field.BETA_PYDMP)}
    tr, field, mag, each, dist, passes, x_before = (seed[beta][k] for k in (
        "tr", "field", "mag", "each", "dist", "passes", "x_before"))
    q = np.asarray(tr.q[:, 0])
    lib = jaxdmp.rollout(shipped_dmp(), shipped_gains(), sc, steps, ARM_DT, arm=arm,
                         config=ControlConfig(avoidance="safe"))
    lib_field = np.asarray(lib.field[:, 0])
    lib_x = ee_positions(arm, np.asarray(lib.q[:, 0]))
    t = np.arange(steps) * ARM_DT
    recon_err = float(np.max(np.abs(each.sum(1) - field)))
    turn = turn_angles(field)
    lib_turn = turn_angles(lib_field)

    figs = [os.path.join(args.out, f) for f in ("fig5_field.png", "fig5_path.png",
                                                 "fig5_library.png")]
    _field_figure(t, seed, figs[0])
    fig = plots.plot_paths_3d({"end-effector path, seed's setting": x_before,
                               "end-effector path, library (shipped gains, safety layer)":
                               lib_x}, (centres, radii), goal=goal,
                              start=x0, views=((20, -40), (90, -90)),
                              title="Fig. 5 scene: four obstacles along the path (numbered)")
    for ax in fig.axes:
        for k, (c, r) in enumerate(zip(centres, radii)):
            ax.text(c[0], c[1], c[2] + 1.2 * r, str(k + 1), fontsize=11, weight="bold",
                    ha="center", zorder=10)
    fig.savefig(figs[1], dpi=150)
    _library_figure(t, mag, np.linalg.norm(lib_field, axis=-1), turn, lib_turn, figs[2])
    x_end = ee_positions(arm, q[-1])
    ee_clear = (np.linalg.norm(x_before[:, None] - centres, axis=-1) - radii).min()
    lib_clear = np.asarray(lib.clearance)[:, 0]
    data = {"scene": {"goal_m": goal, "sphere_centres_m": centres, "sphere_radii_m": radii,
                      "dt_s": ARM_DT, "steps": steps},
            "seed_setting": {"dmp": "eq. 6 (form='simplified'), tau 1", "K": K_SEED,
                             "D": 2.0 * np.sqrt(K_SEED), "gamma": gamma, "beta": beta,
                             "avoidance": "end effector only", "joint_speed_limits": None},
            "beta_20_over_pi": {  # the published beta beside the chosen one
                "pass_times_s": seed[jaxdmp.field.BETA_PYDMP]["passes"],
                "per_obstacle_peak_time_s": t[np.argmax(np.linalg.norm(
                    seed[jaxdmp.field.BETA_PYDMP]["each"], axis=-1), axis=0)],
                "peak_field_m_s2": float(seed[jaxdmp.field.BETA_PYDMP]["mag"].max()),
                "ee_min_clearance_m": float((np.linalg.norm(
                    seed[jaxdmp.field.BETA_PYDMP]["x_before"][:, None] - centres, axis=-1)
                    - radii).min())},
            "pass_times_s": passes,
            "peak_field_m_s2": float(mag.max()), "peak_time_s": float(t[np.argmax(mag)]),
            "per_obstacle_peak_time_s": t[np.argmax(np.linalg.norm(each, axis=-1), axis=0)],
            "field_at_pass_m_s2": [float(np.linalg.norm(each[np.argmin(dist[:, k]), k]))
                                   for k in range(len(radii))],
            "per_obstacle_sum_matches_applied_field_max_abs_err": recon_err,
            "field_turn_between_steps_rad": {
                "median": float(np.median(turn[mag[1:] > 0])) if np.any(mag[1:] > 0) else 0.0,
                "max": float(turn.max())},
            "ee_min_clearance_m": float(ee_clear),
            "arm_min_clearance_m": float(np.min(tr.clearance)),
            "collision": bool(np.min(tr.clearance) < 0),
            "time_to_goal_s": time_to_goal(ee_positions(arm, q), goal, ARM_DT),
            "final_goal_error_m": float(np.linalg.norm(x_end - goal)),
            "library": {"controller": "Hoffmann DMP, shipped gains, safety layer",
                        "peak_field_m_s2": float(np.linalg.norm(lib_field, axis=-1).max()),
                        "field_turn_between_steps_max_rad": float(lib_turn.max()),
                        "arm_min_clearance_m": float(lib_clear.min()),
                        "collision": bool(lib_clear.min() < 0),
                        "time_to_goal_s": time_to_goal(lib_x, goal, ARM_DT)}}
    return report("fig5_field", args.out, data, figs, started)


def _seed_run(arm, sc, x0, centres, radii, gamma, beta, steps) -> dict:
    """The seed's setting at (gamma, beta): the rollout, the applied field (T, 3), its
    magnitude, each obstacle's share (T, O, 3) recomputed from the recorded states, the
    distances (T, O) and the passing instants (O,)."""
    tr = jaxdmp.rollout(seed_dmp(K_SEED, (1,)), jaxdmp.gains(gamma=gamma, beta=beta), sc,
                        steps, ARM_DT, arm=no_speed_limits(arm),
                        config=ControlConfig(avoidance="ee"))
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
    return {"tr": tr, "field": field, "mag": np.linalg.norm(field, axis=-1), "each": each,
            "dist": dist, "passes": t[np.argmin(dist, axis=0)], "x_before": x_before,
            "gamma": gamma, "beta": beta}


def _field_figure(t, seed, path):
    """|p| and each obstacle's share over time, one panel per beta; the passing instants."""
    fig = figure((12.0, 4.4))
    for k, run in enumerate(seed.values()):
        ax = fig.add_subplot(1, len(seed), k + 1)
        ax.plot(t, run["mag"], color="k", linewidth=2, label="|p| total (applied)")
        for o in range(run["each"].shape[1]):
            ax.plot(t, np.linalg.norm(run["each"][:, o], axis=-1), color=f"C{o}",
                    linestyle=("-", "--", ":", "-.")[o], label=f"|p| from obstacle {o + 1}")
        t_max = min(t[-1], 1.5)
        for o, tp in enumerate(run["passes"]):
            if tp < t_max:
                ax.axvline(tp, color=f"C{o}", linestyle=":", linewidth=1.0)
                ax.text(tp, 0.98, f" passes {o + 1}", rotation=90, va="top", ha="right",
                        fontsize=7, color=f"C{o}", transform=ax.get_xaxis_transform())
        ax.set_xlim(0, t_max)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("steering term |p| [m/s²]")
        ax.set_title(f"γ = {run['gamma']:g}, β = {run['beta']:.3g}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle("Fig. 5 (seed's setting: eq. 6, end effector only): the steering field along "
                 "the path", fontsize=10)
    fig.savefig(path, dpi=150)


def _library_figure(t, mag, lib_mag, turn, lib_turn, path):
    """|p| and the step-to-step turn of p, seed's setting and library side by side."""
    fig = figure((12.0, 4.0))
    for k, (title, series) in enumerate((
            ("steering term |p| [m/s²]", {"seed's setting": mag, "library": lib_mag}),
            ("angle between successive steps' p [rad]",
             {"seed's setting": turn, "library": lib_turn}))):
        ax = fig.add_subplot(1, 2, k + 1)
        for i, (label, y) in enumerate(series.items()):
            ax.plot(t[:len(y)], y, color=f"C{i}", linestyle=("-", "--")[i],
                    marker="os"[i], markevery=(5 * i, 12), markersize=3, label=label)
        ax.set_xlim(0, min(t[-1], 1.5))
        ax.set_xlabel("time [s]")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 5 scene: the seed's setting (eq. 6, γ = 35, β = 1) and the library "
                 "(shipped gains, safety layer)", fontsize=10)
    fig.savefig(path, dpi=150)


if __name__ == "__main__":
    main()
