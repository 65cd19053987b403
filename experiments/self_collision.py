"""New (seed V.D, self collision): a Gen3 reach whose straight hand path runs into its own arm.

The fixed motion: from the forward pose q0 (hand at (0.54, -0.02, 0.37) m) to a goal close
behind the arm, (-0.14, -0.01, 0.36) m, 14 cm behind joint 1's axis at shoulder height: the
straight line passes 1.3 cm from the axis, over the shoulder, so the hand (the bracelet
capsule, 6.2 cm) runs into the shoulder and the upper arm, and at the goal the hand sits
beside the upper arm. The family
(rates): q0 + uniform noise (joint 1 +-0.3 rad, joints 2-6 +-0.2 rad), goals close behind the
arm (azimuth 150-220 deg, 8-22 cm from joint 1's axis, 0.2-0.45 m high), kept when the start
is > 2 cm clear of itself.

The seed's way (V.D): "adding each link of the robot as an obstacle represented by a capsule"
of the end effector's field. jaxdmp's rollout has no such option (its own links are the self
pairs of the monitor and of the safety layer's dampers), so `seed_self_rollout` runs the
library's control step (`jaxdmp.control.arm_step`) in a scan whose obstacles, at every step,
are the arm's own link capsules at the current joints: every link the bracelet is paired
with in `arm.self_pairs` (base, shoulder, half arm 1 and 2, forearm, spherical wrist 1; not
the bracelet itself nor wrist 2, which hold the hand). The seed's setting otherwise
(`_common.SEED_SETTING`: eq. 6, end-effector-only, no joint speed limits), gamma 0 / 35 /
1000. The library's way: the safety layer's self-collision dampers (`ControlConfig.self_rows`,
default 4: the four nearest self pairs each step, each stopped at `self_safe` = 5 mm), with the
eq. 6 DMP and gamma 35, and with the shipped gains; and, as the contrast, the shipped safety
layer without self dampers (self_rows 0: its joint-limit dampers alone keep the elbow off its
limit, which on reaches farther behind, e.g. (-0.3, 0.05, 0.3), already keeps the hand clear).
Measured on the recorded joints by the monitor's self pairs (exact capsule distances): the
smallest self distance over time (over every non-adjacent pair; the Gen3's base / half arm 1
pair never parts by more than 2.3 cm, so the hand's own pairs, bracelet or wrist 2 against the
rest, are given too), self contact (< 0), goal reached (within 1 cm over the last 0.5 s; a
goal counts as reachable where some run reaches it without self contact), time to goal, peak
joint speed.
"""

from __future__ import annotations

import functools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxdmp
from experiments import _common as common
from jaxdmp import plots
from jaxdmp.control import ArmState, ControlConfig, arm_step
from jaxdmp.world import Obstacles

GOAL = np.array([-0.14, -0.01, 0.36])  # m: close behind the arm, beside the upper arm
HAND = (6, 7)  # spherical_wrist_2, bracelet
NO_SELF = "safety layer without self dampers, shipped gains"


def field_links(arm) -> tuple[int, ...]:
    """The links the bracelet (the last link) can meet: its partners in `arm.self_pairs`."""
    last = arm.n_links - 1
    return tuple(sorted(i for i, j in arm.self_pairs if j == last))


@functools.partial(jax.jit, static_argnames=("steps", "links"))
def _seed_self_scan(arm, dmp, g, q0, goal, dt, steps: int, links: tuple[int, ...]):
    config = ControlConfig(avoidance="ee", other_arms=False)
    x0 = arm.kinematics(q0).ee_pose[..., :3, 3]
    init = ArmState(q0, jnp.zeros_like(x0), jnp.ones(q0.shape[:-1], q0.dtype))
    idx = np.asarray(links)

    def body(state, _):
        # This step's obstacles: the arm's own link capsules where the joints are now.
        c = arm.kinematics(state.q).capsules  # (B, 1, L)
        own = jaxdmp.Capsule(c.a[:, 0, idx], c.b[:, 0, idx], c.radius[:, 0, idx])
        obs = Obstacles(own, jnp.ones(own.radius.shape, bool))
        state, rec = arm_step(arm, dmp, g, state, goal, x0, obs, None, dt, config)
        return state, (state.q, rec.qdot, rec.field)

    return jax.lax.scan(body, init, None, length=steps)[1]


def seed_self_rollout(arm, gains: dict, q0, goal, steps: int, dt: float = common.ARM_DT) -> dict:
    """The seed's V.D on B scenes of one arm: eq. 6, end-effector-only, no speed limits, the
    arm's own links (`field_links`) as the hand's obstacles each step.

    Args:
        gains: `jaxdmp.gains` keywords, each a scalar or (B,).
        q0: (B, 1, dof) start joints, rad; goal: (B, 1, 3) m.
    Returns:
        {"q": (T, B, 1, dof) rad, "qdot": (T, B, 1, dof) rad/s, "field": (T, B, 1, 3)}.
    """
    f32 = jnp.float32  # the experiments' precision, whether or not x64 is on
    q, qdot, field = _seed_self_scan(
        common.no_speed_limits(arm), jaxdmp.dmp_params(3, form="simplified", dtype=f32),
        jaxdmp.gains(**gains, dtype=f32), jnp.asarray(q0, f32), jnp.asarray(goal, f32), dt,
        steps, field_links(arm))
    return {"q": np.asarray(q), "qdot": np.asarray(qdot), "field": np.asarray(field)}


def self_distances(arm, q) -> np.ndarray:
    """(T, B, dof) joints -> (T, B, P) distances of the arm's self pairs, m (the monitor)."""
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((1, 3), np.float32),
                                           np.zeros(1, np.float32)), np.zeros(1, bool))
    res = jaxdmp.monitor(arm, q, empty, config=jaxdmp.MonitorConfig(arm_arm=False))
    return np.asarray(res.self_collision.distance)


def family(arm, n: int, seed: int):
    """n reaches (module docstring): starts (n, 7) rad, goals (n, 3) m, and the straight
    paths' closest approach to joint 1's axis (n,) m."""
    rng = np.random.default_rng(seed)
    m = 2 * n
    q0 = np.asarray(common.Q0) + rng.uniform(-0.2, 0.2, (m, 7)) * [1.5, 1, 1, 1, 1, 1, 0]
    phi, rho = rng.uniform(np.radians(150), np.radians(220), m), rng.uniform(0.08, 0.22, m)
    goals = np.stack([rho * np.cos(phi), rho * np.sin(phi), rng.uniform(0.2, 0.45, m)], -1)
    x0 = common.ee_positions(arm, q0.astype(np.float32)).astype(np.float64)
    approach, _ = axis_approach(x0, goals)
    start_self = self_distances(arm, q0[None].astype(np.float32))[0].min(axis=-1)
    keep = np.flatnonzero(start_self > 0.02)[:n]
    if keep.size < n:
        raise RuntimeError(f"only {keep.size} of {m} starts clear of themselves")
    return q0[keep].astype(np.float32), goals[keep].astype(np.float32), approach[keep]


def axis_approach(x0, goal):
    """Closest approach (...,) of the segment x0 -> goal ((..., 3) m) to joint 1's axis (the
    world z axis) in plan, m, and the height there, m."""
    d = goal - x0
    t = np.clip(-np.sum(x0[..., :2] * d[..., :2], -1) / np.sum(d[..., :2] ** 2, -1), 0, 1)
    p = x0 + t[..., None] * d
    return np.hypot(p[..., 0], p[..., 1]), p[..., 2]


def _stats(arm, q, qdot, goal, pairs_hand) -> dict:
    """q, qdot (T, B, 1, dof), goal (B, 1, 3): the self distances over time (T, B) (all
    pairs, the hand's), the nearest pair (B,), goals ((B, 1) each), peak joint speed (B,)."""
    sd = self_distances(arm, q[:, :, 0])  # (T, B, P)
    gm = common.goal_metrics(arm, q, goal)
    return {"self": sd.min(axis=-1), "hand": sd[..., pairs_hand].min(axis=-1),
            "pair": np.argmin(sd.min(axis=0), axis=-1), "goals": gm,
            "max_qd": np.abs(qdot).max(axis=(0, -2, -1))}


def main(argv=None) -> dict:
    args = common.parse_args("self_collision", __doc__, argv)
    started = time.perf_counter()
    steps, n = (150, 4) if args.quick else (300, 32)
    arm = jaxdmp.kinova_gen3_arm()
    fq, fg, fa = family(arm, n, seed=22)
    q0 = np.concatenate([np.asarray(common.Q0, np.float32)[None], fq])  # (B, 7); scene 0 fixed
    goals = np.concatenate([GOAL[None].astype(np.float32), fg])
    approach = np.concatenate([axis_approach(common.ee_positions(arm, q0[0]), GOAL)[0][None], fa])
    b = q0.shape[0]
    pairs = arm.self_pairs
    hand_pairs = [k for k, (i, j) in enumerate(pairs) if j in HAND or i in HAND]
    start_self = self_distances(arm, q0[None])[0]  # (B, P)

    rows = common.controller_rows()
    seed_rows = [r for r in rows if r[1] == "seed"]
    lib_rows = [r for r in rows if r[1] != "seed"]
    shipped = next(r for r in rows if r[1] == "shipped")
    runs = {}
    # The seed's rows: one scan, the gains per scene (rows tiled along the batch).
    k = len(seed_rows)
    tiled = {"gamma": np.repeat([g["gamma"] for _, _, g in seed_rows], b)}
    out = seed_self_rollout(arm, tiled, np.tile(q0, (k, 1))[:, None],
                            np.tile(goals, (k, 1))[:, None], steps)
    for i, (label, _, _) in enumerate(seed_rows):
        runs[label] = {key: v[:, i * b:(i + 1) * b] for key, v in out.items()}
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((b, 1, 3), np.float32),
                                           np.zeros((b, 1), np.float32)), np.zeros((b, 1), bool))
    sc = jaxdmp.scenario(q0[:, None], goals[:, None], empty)
    for label, tr in common.rollout_rows(arm, sc, steps, lib_rows).items():
        runs[label] = {"q": tr.q, "qdot": tr.qdot, "field": tr.field}
    no_self = common.rollout_rows(arm, sc, steps, [shipped], self_rows=0)[shipped[0]]
    runs[NO_SELF] = {"q": no_self.q, "qdot": no_self.qdot, "field": no_self.field}
    labels = list(runs)
    groups = {label: group for label, group, _ in rows} | {NO_SELF: "shipped, self_rows 0"}

    stats, results = {}, {}
    for label, run in runs.items():
        st = _stats(arm, run["q"], run["qdot"], goals[:, None], hand_pairs)
        st["self"] = np.concatenate([start_self.min(-1)[None], st["self"]])
        st["hand"] = np.concatenate([start_self[:, hand_pairs].min(-1)[None], st["hand"]])
        stats[label] = st
    # Reachable: some run reaches the goal with no self contact.
    ok = np.zeros(b, bool)
    for st in stats.values():
        ok |= st["goals"]["reached"][:, 0] & (st["self"].min(0) >= 0)
    fam = np.arange(1, b)
    for label, st in stats.items():
        smin, hmin = st["self"].min(0), st["hand"].min(0)
        reached = st["goals"]["reached"][:, 0]
        ttg = st["goals"]["time_to_goal_s"][:, 0]
        results[label] = {
            "group": groups[label],
            "fixed": {"min_self_m": float(smin[0]), "min_hand_self_m": float(hmin[0]),
                      "t_min_s": float(np.argmin(st["self"][:, 0]) * common.ARM_DT),
                      "nearest_pair": [arm.link_names[i] for i in pairs[int(st["pair"][0])]],
                      "self_contact": bool(smin[0] < 0), "reached": bool(reached[0]),
                      "time_to_goal_s": ttg[0],
                      "final_error_m": float(st["goals"]["final_error_m"][0, 0]),
                      "max_joint_speed_rad_s": float(st["max_qd"][0])},
            "family": {"scenes": int(fam.size), "reachable": int(ok[fam].sum()),
                       "self_contact_rate": float(np.mean(smin[fam] < 0)),
                       "min_self_m": float(smin[fam].min()),
                       "median_min_hand_self_m": float(np.median(hmin[fam])),
                       "goal_rate": float(reached[fam].mean()),
                       "goal_rate_reachable": float(reached[fam][ok[fam]].mean())
                       if ok[fam].any() else None,
                       "median_time_to_goal_s": float(np.nanmedian(ttg[fam]))
                       if reached[fam].any() else None,
                       "median_max_joint_speed_rad_s": float(np.median(st["max_qd"][fam]))},
        }

    t = np.arange(steps + 1) * common.ARM_DT
    figs = [os.path.join(args.out, f) for f in ("self_collision_motion.png",
                                                "self_collision_distance.png",
                                                "self_collision_family.png")]
    shown = (common.CONTROLLERS[0][0], common.CONTROLLERS[2][0], common.CONTROLLERS[4][0], NO_SELF)
    fig = common.figure((17.0, 8.5))
    x_start = common.ee_positions(arm, q0[0])
    for c, label in enumerate(shown):
        q_all = np.concatenate([q0[None, 0], runs[label]["q"][:, 0, 0]])  # (T + 1, 7)
        ee = common.ee_positions(arm, q_all)
        k_min = int(np.argmin(stats[label]["self"][:, 0]))
        for r, (elev, azim) in enumerate(((4, -90), (90, -90))):
            ax = fig.add_subplot(2, len(shown), r * len(shown) + c + 1, projection="3d")
            plots.plot_arm_3d(ax, arm.kinematics(q_all[0]).capsules, "0.7", linewidth=4.0)
            plots.plot_arm_3d(ax, arm.kinematics(q_all[k_min]).capsules, "C0", linewidth=5.0,
                              surface=True, alpha=0.15)
            ax.plot(*np.stack([x_start, GOAL]).T, color="0.4", linestyle="--", linewidth=1.0)
            ax.plot(*ee.T, color="C3", linewidth=1.8)
            common.mark_start_goal(ax, x_start, GOAL)
            common.frame_3d(ax, ((-0.35, 0.65), (-0.5, 0.5), (0.0, 1.0)), (elev, azim))
            d = stats[label]["self"][k_min, 0]
            ax.set_title(f"{label}\nat t = {t[k_min]:.2f} s: self {d * 100:+.1f} cm "
                         f"({'side' if elev < 85 else 'top'} view)", fontsize=8)
    from matplotlib.lines import Line2D

    fig.legend(handles=[
        Line2D([], [], color="0.7", linewidth=4, label="arm at t = 0"),
        Line2D([], [], color="C0", linewidth=5, label="arm at its smallest self distance"),
        Line2D([], [], color="C3", linewidth=1.8, label="hand path"),
        Line2D([], [], color="0.4", linestyle="--", label="straight line start-goal"),
        Line2D([], [], color="k", marker="o", linestyle="", label="start"),
        Line2D([], [], color="#27ae60", marker="*", markersize=12, linestyle="",
               markeredgecolor="k", label="goal")], loc="outside lower center", ncol=6,
        fontsize=9)
    fig.suptitle("Self collision (fixed reach behind the arm): the arm at its smallest self "
                 "distance")
    fig.savefig(figs[0], dpi=130)

    common.distance_goal_figure(t, {la: stats[la]["self"][:, 0] for la in labels},
                         {la: stats[la]["goals"]["error_m"][:, 0, 0] for la in labels}, figs[1],
                         ylabel="smallest self distance [cm]",
                         titles=("fixed reach: the arm's distance to itself",
                                 "fixed reach: goal error"),
                         levels=((0.0, "self contact", "r", "--"),
                                 (ControlConfig().self_safe, "self_safe (5 mm)", "0.5", ":")),
                         xlim=(0, min(2.0, t[-1])))

    fig = common.figure((13.0, 4.8))
    for c, (key, title) in enumerate((("self_contact_rate", "reaches with self contact"),
                                      ("goal_rate", "goals reached"))):
        common.rate_bars(fig.add_subplot(1, 3, c + 1), labels,
                  {key: [results[la]["family"][key] for la in labels]},
                  f"{title} ({fam.size} reaches)")
    common.per_scene_strip(fig.add_subplot(1, 3, 3), labels,
                    {"reaches": [stats[la]["self"][:, fam].min(0) for la in labels]},
                    "smallest self distance per reach [cm]", "per reach")
    fig.savefig(figs[2], dpi=150)

    data = {"setting": {"seed": common.SEED_SETTING, "dt_s": common.ARM_DT, "steps": steps,
                        "field_links": [arm.link_names[i] for i in field_links(arm)],
                        "self_rows": ControlConfig().self_rows,
                        "self_safe_m": ControlConfig().self_safe,
                        "fixed_goal_m": GOAL, "fixed_q0_rad": common.Q0,
                        "fixed_axis_approach_m": float(approach[0]), "family_reaches": n,
                        "family_seed": 22, "family_axis_approach_m": approach[1:],
                        "start_min_self_m": float(start_self.min())},
            "results": results}
    return common.report("self_collision", args.out, data, figs, started)


if __name__ == "__main__":
    main()
