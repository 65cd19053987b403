"""Fig. 4: the same scene with gamma = 0 and the seed's gamma = 35, in the seed's setting first.

The seed's setting (Sec. II-B, IV): its eq. 6, v' = K (g - x) - D v + p(x, v) (the simplified
DMP, no phase terms, tau = 1), the steering term p at the end effector only, a kinematic
simulator with no joint speed limits. The paper states gamma = 0 and 35 and nothing else:
K, D and beta are left open. Chosen here: K = 156.25 and D = 25 (critical, 2 sqrt(K); the
library's default DMP), beta = 20 / pi (the published value, `jaxdmp.field.BETA_PYDMP`), control
step 0.01 s, the end effector as a point (the seed measures the distance from its capsule
model; the point is its limit). Those choices are then searched: a heat map of the
end-effector point's minimum clearance over (gamma, beta), and one over (K, beta) at
gamma = 35, for the free point (the seed's view of the end effector) and the Gen3 with
end-effector-only avoidance (its joints follow by damped least squares).

Scene: a Gen3 moves its end effector from a forward pose to a goal up and to the left; a 6 cm
sphere sits 2 cm off the straight path half way, two more spheres beside it.

Beside it, on the same scene, the library's extensions: the Hoffmann DMP with whole-arm
avoidance by the safety layer (`ControlConfig(avoidance="safe")`), with the library's
default gains (gamma = 35) and with the shipped gains and DMP (`jaxdmp.shipped`): the
clearance of every link, not only of the end-effector point.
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

# The paper's two gammas at the chosen beta, and gamma = 35 at the beta the search finds
# clear (below): (gamma, beta).
# Headline numbers (`experiments.check`): JSON path -> absolute tolerance, m. Seeded-free,
# deterministic rollouts: only float32 summation order differs between runs (~1e-6 m).
HEADLINES = {
    "seed_setting.cases.0.free_point_min_clearance_m": 1e-4,
    "seed_setting.cases.1.free_point_min_clearance_m": 1e-4,
    "seed_setting.cases.2.free_point_min_clearance_m": 1e-4,
    "seed_setting.cases.1.gen3_ee_point_min_clearance_m": 1e-4,
    "library.shipped.arm_min_clearance_m": 1e-4,
}
SEED_CASES = ((0.0, jaxdmp.field.BETA_PYDMP), (jaxdmp.field.GAMMA_SEED, jaxdmp.field.BETA_PYDMP),
              (jaxdmp.field.GAMMA_SEED, 1.0))
GAMMA_GRID = (0.0, 5.0, 10.0, 20.0, 35.0, 50.0, 100.0, 200.0, 500.0, 1000.0)
BETA_GRID = (0.5, 1.0, 2.0, 3.0, 20.0 / np.pi, 10.0)
K_GRID = (25.0, 50.0, 100.0, 156.25, 300.0, 600.0, 1000.0)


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


def _run(arm, dmp, gains, x0, goal, centres, radii, steps, config=None):
    """One batched rollout of the scene (batch from the gains / DMP), the free point when arm
    is None. Returns (end-effector paths (T, n, 3), min link clearance (n,) or None)."""
    n = np.broadcast_shapes(np.shape(gains.gamma), np.shape(gains.beta),
                            np.shape(dmp.K)[:1])[0]
    obs = sphere_obstacles(np.broadcast_to(centres, (n, 3, 3)), np.broadcast_to(radii, (n, 3)))
    if arm is None:
        sc = jaxdmp.scenario(np.broadcast_to(x0, (n, 3)), np.broadcast_to(goal, (n, 3)), obs)
        return np.asarray(jaxdmp.rollout(dmp, gains, sc, steps, ARM_DT).x), None
    sc = jaxdmp.scenario(np.broadcast_to(Q0, (n, 1, 7)), np.broadcast_to(goal, (n, 1, 3)), obs)
    tr = jaxdmp.rollout(dmp, gains, sc, steps, ARM_DT, arm=arm, config=config)
    return (ee_positions(arm, tr.q[:, :, 0]),
            np.asarray(tr.clearance)[:, :, 0].min(axis=0))


def main(argv=None) -> dict:
    args = parse_args("fig4_gamma", __doc__, argv)
    started = time.perf_counter()
    steps = 150 if args.quick else 300
    arm = jaxdmp.kinova_gen3_arm()
    sarm = no_speed_limits(arm)
    ee_only = ControlConfig(avoidance="ee")
    x0, goal, centres, radii = scene(arm)
    gammas = np.array(GAMMA_GRID if not args.quick else (0.0, 35.0, 1000.0))
    betas = np.array(BETA_GRID if not args.quick else (1.0, 20.0 / np.pi))
    ks = np.array(K_GRID if not args.quick else (50.0, 156.25))
    beta0 = jaxdmp.field.BETA_PYDMP

    # 1. The seed's setting at gamma = 0 and 35 (beta 20/pi, K 156.25), and gamma 35 at beta 1:
    # the free point and the Gen3 with end-effector-only avoidance, no speed limits.
    n_cases = len(SEED_CASES)
    g2 = jaxdmp.gains(gamma=np.array([g for g, _ in SEED_CASES]),
                      beta=np.array([b for _, b in SEED_CASES]))
    px2, _ = _run(None, seed_dmp(K_SEED, (n_cases,)), g2, x0, goal, centres, radii, steps)
    ax2, arm_clear2 = _run(sarm, seed_dmp(K_SEED, (n_cases, 1)), g2, x0, goal, centres, radii,
                           steps, ee_only)
    labels = [f"γ = {g:g}, β = {b:.3g}" for g, b in SEED_CASES]
    seed = []
    for i in range(n_cases):
        pc = float(point_clearance(px2[:, i:i + 1], centres, radii)[0])
        ac = float(point_clearance(ax2[:, i:i + 1], centres, radii)[0])
        seed.append({
            "gamma": SEED_CASES[i][0], "beta": SEED_CASES[i][1],
            "free_point_min_clearance_m": pc, "free_point_steers_clear": pc >= 0,
            "free_point_time_to_goal_s": time_to_goal(px2[:, i], goal, ARM_DT),
            "gen3_ee_point_min_clearance_m": ac, "gen3_ee_steers_clear": ac >= 0,
            "gen3_arm_min_clearance_m": float(arm_clear2[i]),
            "gen3_time_to_goal_s": time_to_goal(ax2[:, i], goal, ARM_DT)})

    # 2. The open parameters searched: (gamma, beta) at K 156.25, (K, beta) at gamma 35.
    G, B = (v.ravel() for v in np.meshgrid(gammas, betas, indexing="ij"))
    gb = jaxdmp.gains(gamma=G, beta=B)
    heat_gb = {}
    for name, a, cfg in (("free_point", None, None), ("gen3_ee_only", sarm, ee_only)):
        shape = (G.size,) + (1,) * (a is not None)  # (scenes[, arms])
        x, _ = _run(a, seed_dmp(K_SEED, shape), gb, x0, goal, centres, radii, steps, cfg)
        heat_gb[name] = point_clearance(x, centres, radii).reshape(gammas.size, betas.size)
    Kg, Bk = (v.ravel() for v in np.meshgrid(ks, betas, indexing="ij"))
    kb = jaxdmp.gains(gamma=jaxdmp.field.GAMMA_SEED, beta=Bk)
    heat_kb = {}
    for name, a, cfg in (("free_point", None, None), ("gen3_ee_only", sarm, ee_only)):
        shape = (Kg.size,) + (1,) * (a is not None)
        x, _ = _run(a, seed_dmp(Kg.reshape(shape), shape), kb, x0, goal, centres, radii, steps,
                    cfg)
        heat_kb[name] = point_clearance(x, centres, radii).reshape(ks.size, betas.size)

    # 3. The library's extensions on the same scene: Hoffmann DMP, the safety layer, the
    # library defaults (gamma 35) and the shipped gains with their DMP.
    ext = {}
    ext_paths = {}
    for key, name, dmp, gains in (
            ("defaults", "library defaults, safety layer", jaxdmp.dmp_params(dim=3),
             jaxdmp.gains()),
            ("shipped", "shipped gains, safety layer", jaxdmp.shipped.shipped_dmp(),
             jaxdmp.shipped.shipped_gains())):
        gains = jaxdmp.gains(**{f.name: np.asarray(getattr(gains, f.name))[None]
                                for f in dataclasses.fields(gains)})
        x, arm_clear = _run(arm, dmp, gains, x0, goal, centres, radii, steps,
                            ControlConfig(avoidance="safe"))
        ext_paths[name] = x[:, 0]
        ext[key] = {"controller": name, "gamma": float(gains.gamma[0]),
                    "beta": float(gains.beta[0]),
                     "K": float(np.asarray(dmp.K).ravel()[0]),
                     "ee_point_min_clearance_m": float(point_clearance(x, centres, radii)[0]),
                     "arm_min_clearance_m": float(arm_clear[0]),
                     "arm_contact": bool(arm_clear[0] < 0),
                     "time_to_goal_s": time_to_goal(x[:, 0], goal, ARM_DT)}

    figs = [os.path.join(args.out, n) for n in
            ("fig4_seed_paths.png", "fig4_seed_heatmaps.png", "fig4_library.png")]
    _paths_figure({label: px2[:, i] for i, label in enumerate(labels)},
                  {label: ax2[:, i] for i, label in enumerate(labels)},
                  x0, goal, centres, radii, figs[0])
    _heatmaps_figure(gammas, betas, ks, heat_gb, heat_kb, figs[1])
    plots.plot_paths_3d({**{f"seed setting, {label}": ax2[:, i]
                            for i, label in enumerate(labels)}, **ext_paths},
                        (centres, radii), goal=goal, start=x0, views=((20, -40), (90, -90)),
                        title="Fig. 4 scene: Gen3 end-effector paths, the seed's setting and the "
                              "library's safety layer", save=figs[2])
    data = {"scene": {"start_q_rad": Q0, "start_ee_m": x0, "goal_m": goal,
                      "sphere_centres_m": centres, "sphere_radii_m": radii,
                      "dt_s": ARM_DT, "steps": steps},
            "seed_setting": {"dmp": "eq. 6 (form='simplified'), tau 1", "K": K_SEED,
                             "D": 2.0 * np.sqrt(K_SEED), "beta": beta0,
                             "avoidance": "end effector only", "joint_speed_limits": None,
                             "cases": seed},
            "search": {"gamma": gammas, "beta": betas, "K": ks,
                       "gamma_beta_min_clearance_m": heat_gb,
                       "K_beta_min_clearance_m_at_gamma_35": heat_kb},
            "library": ext}
    return report("fig4_gamma", args.out, data, figs, started)


def _paths_figure(point_paths, arm_paths, x0, goal, centres, radii, path):
    """Small multiples: free point and Gen3 (rows) seen from above and from the side
    (columns); each gamma its own colour and marker, so the gamma = 0 path cannot hide."""
    fig = figure((11.0, 6.5))
    straight = goal - x0
    side = np.cross(straight, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    up = np.cross(side, straight / np.linalg.norm(straight))
    along = straight / np.linalg.norm(straight)
    for r, (title, paths) in enumerate((("free point", point_paths),
                                        ("Gen3, end-effector-only avoidance", arm_paths))):
        for c, (axis, name) in enumerate(((side, "sideways"), (up, "upwards"))):
            ax = fig.add_subplot(2, 2, 2 * r + c + 1)
            t = np.linspace(0, 2 * np.pi, 90)
            third = up if axis is side else side
            for o, rad in zip(centres, radii):  # sections by the plane, under the paths
                u, w, off = (o - x0) @ along, (o - x0) @ axis, (o - x0) @ third
                if abs(off) < rad:
                    cut = np.sqrt(rad * rad - off * off)
                    ax.fill(u + cut * np.cos(t), w + cut * np.sin(t), color="0.75", zorder=0)
            for i, (label, p) in enumerate(paths.items()):
                rel = p - x0
                ax.plot(rel @ along, rel @ axis, color=f"C{i}", marker="os^"[i % 3],
                        markevery=(3 * i, 12), markersize=4, linestyle=("-", "--", ":")[i % 3],
                        label=label)
            ax.plot(0, 0, "k^", label="start")
            ax.plot(straight @ along, 0, "k*", markersize=10, label="goal")
            ax.set_aspect("equal")
            ax.set_xlabel("along the straight line to the goal [m]")
            ax.set_ylabel(f"{name} from it [m]")
            ax.set_title(f"{title}: {name}", fontsize=9)
            ax.grid(alpha=0.3)
            if r == 0 and c == 1:
                ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.suptitle("Fig. 4, the seed's setting (eq. 6, K = 156.25, no speed limits); the spheres "
                 "cut by each panel's plane through the straight line", fontsize=10)
    fig.savefig(path, dpi=150)


def _heatmaps_figure(gammas, betas, ks, heat_gb, heat_kb, path):
    fig = figure((12.0, 8.0))
    lim = max(float(np.max(np.abs(v))) for v in (*heat_gb.values(), *heat_kb.values()))
    panels = [(heat_gb[n], gammas, "γ", f"{n.replace('_', ' ')}: K = 156.25")
              for n in heat_gb] + [(heat_kb[n], ks, "K (D = 2√K)", f"{n.replace('_', ' ')}: γ = 35")
                                   for n in heat_kb]
    for k, (h, ys, ylabel, title) in enumerate(panels):
        ax = fig.add_subplot(2, 2, k + 1)
        im = ax.imshow(h * 100, origin="lower", cmap="RdBu", vmin=-lim * 100, vmax=lim * 100,
                       aspect="auto")
        for i in range(h.shape[0]):
            for j in range(h.shape[1]):
                ax.text(j, i, f"{h[i, j] * 100:.1f}", ha="center", va="center", fontsize=7,
                        color="w" if abs(h[i, j]) > 0.6 * lim else "k")
        ax.set_xticks(range(len(betas)), [f"{b:.2g}" for b in betas])
        ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
        ax.set_xlabel("β")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}\nmin clearance of the end-effector point [cm]", fontsize=9)
        fig.colorbar(im, ax=ax, label="cm (< 0: through the sphere)")
    fig.suptitle("Fig. 4 scene, seed's setting: where the steering field keeps the end effector "
                 "out of the spheres", fontsize=10)
    fig.savefig(path, dpi=150)


if __name__ == "__main__":
    main()
