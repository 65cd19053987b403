"""Avoidance quality on held-out scenes: seed EE-only, null-space push, whole-arm safety layer.

    python -m benchmarks.avoidance [--quick] [--neo N]

Held-out Gen3 scenes (`arm_scenarios(..., split="test")`, never seen by the tuning, which
draws split="train"): one-arm scenes of every family (static, crossing obstacles, moving
goal; `family="mixed"`), dual-arm cells (the other arm's links are obstacles too), 4-arm
cells with every arm moving towards the cell's middle, and the
scenes of experiments fig4_gamma, fig6_7_paths and fig8_10_dual (both phases). Each runs
through `jaxdmp.rollout` with every controller (`ControlConfig(avoidance=...)`: "ee", the
seed's end-effector-only avoidance; "push", the null-space push; "safe", the velocity-damper
QP) and two gain sets (the defaults, `jaxdmp.gains()` and `dmp_params()`; the shipped gains
and DMP stiffness, `jaxdmp.shipped`, chosen by experiments/shipped_gains.py on validation
scenes), float32, dt = 0.01 s, kinematic integration.

Per run and scene:
- contact: any link of any arm below 0 clearance (the capsule model, the other arms' links
  included) at any step; the rate is over the scenes that start contact-free (a scene that
  starts in contact, e.g. fig6_7's first sphere against the vision bracelet, is counted
  apart, with whether the controller took it deeper);
- goal reached: every arm's end effector within 1 cm of its goal (the moving goal where it
  moves) over the last 0.5 s of the horizon; time to goal: the first time after which it
  stays there; path length: the end effector's path over the straight start-goal distance;
- unavoidable: an obstacle, moving on its own, touches a link no joint moves (the base, the
  Gen3's shoulder on joint 1's axis); the contact rate is also given without those scenes;
- a scene counts as reachable without contact if any of the compared runs (any controller,
  any gains, NEO where it ran) reaches its goal without contact; the goal rate is over those.
With `--neo N` the first N one-arm static scenes also run through NEO (benchmarks/neo.py,
roboticstoolbox-python; judged by the same capsule model). The cost section times, in one
process, 1024 Gen3 x 1000 steps x 16 spheres (forward) with the push and with the safety
layer, the safety layer's gradient, and one arm's step jitted.

Goals (issue 18): contact rate <= 1 % (goal 0); goal rate >= 95 % of the reachable scenes;
forward <= 2.5x the push's; gradient <= 5x its own forward; one arm, one step <= 150 us.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

DT = 0.01
HOLD_S = 0.5  # the goal must hold over the horizon's last 0.5 s
GOAL_TOL = 0.01
CONTROLLERS = ("ee", "push", "safe")
GOALS = {"contact rate": 0.01, "goal rate": 0.95, "forward / push": 2.5, "grad / forward": 5.0,
         "one step us": 150.0}


def _experiment_scenes(jaxdmp, arm):
    """(name, Scenario) of the experiments' scenes, float32."""
    from experiments import fig4_gamma, fig6_7_paths, fig8_10_dual

    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    out = []
    _, goal, centres, radii = fig4_gamma.scene(arm)
    obs = jaxdmp.obstacles(jaxdmp.sphere(f32(centres)[None], f32(radii)[None]))
    out.append(("fig4_gamma", jaxdmp.scenario(f32(fig4_gamma.Q0)[None, None],
                                              f32(goal)[None, None], obs)))
    _, goal, caps = fig6_7_paths.scene(arm)
    caps = jaxdmp.Capsule(caps.a[None], caps.b[None], caps.radius[None])
    out.append(("fig6_7_paths", jaxdmp.scenario(f32(fig6_7_paths.Q0)[None, None],
                                                f32(goal)[None, None], jaxdmp.obstacles(caps))))
    d = fig8_10_dual
    bases = np.stack([np.eye(4), d.BASE_B]).astype(np.float32)
    hand_b = np.asarray(arm.kinematics(f32(d.Q_B), bases[1]).ee_pose[:3, 3])
    goals = np.stack([np.stack([d.GOAL_A, hand_b]), np.stack([d.GOAL_A, d.GOAL_B])])
    empty = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((2, 1, 3), np.float32),
                                           np.zeros((2, 1), np.float32)), np.zeros((2, 1), bool))
    out.append(("fig8_10_dual (phases 1, 2)", jaxdmp.scenario(
        np.broadcast_to(f32(np.stack([d.Q0, d.Q_B])), (2, 2, 7)), f32(goals), empty,
        base=np.broadcast_to(bases, (2, 2, 4, 4)))))
    return out


def scene_sets(jaxdmp, arm, quick: bool, seed: int = 2026):
    """(name, Scenario) of every scene set (module docstring)."""
    n1, n2, n4 = (24, 8, 4) if quick else (448, 64, 32)
    one, _ = jaxdmp.scenarios.arm_scenarios(arm, n1, seed=seed, split="test", family="mixed",
                                  dtype=np.float32)
    two, _ = jaxdmp.scenarios.arm_scenarios(arm, n2, seed=seed, split="test", family="static",
                                  n_arms=2, dtype=np.float32)
    four, _ = jaxdmp.scenarios.arm_scenarios(arm, n4, seed=seed, split="test", family="static",
                                   n_arms=4, moving="both", dtype=np.float32)
    return [("one arm (static, crossing, moving goal)", one), ("dual-arm cells", two),
            ("4-arm cells (all moving)", four), *_experiment_scenes(jaxdmp, arm)]


def _goal_at(sc, steps):
    """(T, B, A, 3) goal after each step (the scenario's linear goal motion)."""
    goal = np.asarray(sc.goal, np.float64)
    t = DT * np.arange(1, steps + 1).reshape(-1, *([1] * goal.ndim))
    gv = 0.0 if sc.goal_velocity is None else np.asarray(sc.goal_velocity, np.float64)
    return goal[None] + t * gv


def unavoidable(jaxdmp, arm, sc, steps) -> np.ndarray:
    """(B,) scenes where an obstacle, moving on its own, touches a link that no joint moves
    (the base and the Gen3's shoulder, a capsule 7 mm off joint 1's axis): no controller can
    avoid that contact. The static links: capsules that move less than 2 cm under a random
    change of every joint by up to 0.5 rad."""
    q = np.asarray(sc.start, np.float64)
    k0 = arm.kinematics(q, sc.base).capsules
    k1 = arm.kinematics(q + np.random.default_rng(0).uniform(-0.5, 0.5, q.shape),
                        sc.base).capsules
    moves = np.maximum(np.abs(np.asarray(k0.a) - np.asarray(k1.a)).max(axis=(0, 1, 3)),
                       np.abs(np.asarray(k0.b) - np.asarray(k1.b)).max(axis=(0, 1, 3)))
    fixed = moves < 0.02  # the shoulder capsule sits 7 mm off joint 1's axis
    b = q.shape[0]
    if sc.obstacle_velocity is None or not fixed.any():
        return np.zeros(b, bool)
    caps, mask = sc.obstacles.capsules, np.asarray(sc.obstacles.mask)
    ov = np.asarray(sc.obstacle_velocity, np.float64)  # (B, O, 3)
    links = jaxdmp.Capsule(*(np.asarray(v, np.float64)[:, :, fixed] for v in (k0.a, k0.b,
                                                                              k0.radius)))
    links = jaxdmp.Capsule(links.a.reshape(b, -1, 3), links.b.reshape(b, -1, 3),
                           links.radius.reshape(b, -1))
    hit = np.zeros(b, bool)
    for t in DT * np.arange(steps + 1):
        moved = jaxdmp.Capsule(np.asarray(caps.a) + t * ov, np.asarray(caps.b) + t * ov,
                               np.asarray(caps.radius))
        d = np.asarray(jaxdmp.geometry.pairwise_separation(links, moved).distance)  # (B, Lf, O)
        hit |= np.any((d < 0) & mask[:, None, :], axis=(1, 2))
    return hit


def scene_metrics(arm, tr, sc, steps) -> dict:
    """Per scene (B,): contact, min clearance, reached, time to goal, path ratio
    (`jaxdmp.metrics`, the moving goals judged where they are at the end of each step)."""
    from jaxdmp import metrics

    clear = np.asarray(tr.clearance, np.float64)  # (T, B, A)
    b = clear.shape[1]
    min_clear = np.asarray(metrics.min_clearance(tr), np.float64)
    goal = _goal_at(sc, steps)
    reached = np.asarray(metrics.reached(tr, GOAL_TOL, int(round(HOLD_S / DT)), goal))
    x_start = np.asarray(arm.kinematics(sc.start, sc.base).ee_pose[..., :3, 3], np.float64)
    start = clear[0].reshape(b, -1).min(-1)
    return {"contact": min_clear < 0, "start contact": start < 0,
            "deeper": min_clear < np.minimum(start, 0.0) - 1e-4,
            "min clearance": min_clear, "reached": reached,
            "time to goal": np.where(reached, np.asarray(
                metrics.time_to_goal(tr, DT, GOAL_TOL, goal)), np.nan),
            "path ratio": np.asarray(metrics.path_ratio(tr._replace(
                goal=np.broadcast_to(np.asarray(sc.goal), tr.goal.shape)), x_start))}


def run_sets(jaxdmp, arm, sets, steps, gain_sets):
    """Rollouts of every (set, controller, gains): {(set, ctrl, gains): metrics}, timings;
    and per set the unavoidable scenes. gain_sets: {name: (Gains, DMP)}."""
    out, seconds, fixed = {}, {}, {}
    for name, sc in sets:
        fixed[name] = unavoidable(jaxdmp, arm, sc, steps)
        for ctrl in CONTROLLERS:
            cfg = jaxdmp.ControlConfig(avoidance=ctrl)
            for gname, (g, dmp) in gain_sets.items():
                t = time.perf_counter()
                tr = jaxdmp.rollout(dmp, g, sc, steps, DT, arm=arm, config=cfg)
                tr.x.block_until_ready()
                seconds[(name, ctrl, gname)] = time.perf_counter() - t
                out[(name, ctrl, gname)] = scene_metrics(arm, tr, sc, steps)
    return out, seconds, fixed


def summary(results, sets, fixed, neo=None) -> list[dict]:
    rows = []
    for name, _ in sets:
        runs = {k: v for k, v in results.items() if k[0] == name}
        ok = np.zeros_like(next(iter(runs.values()))["reached"])
        for m in runs.values():
            ok |= m["reached"] & ~m["contact"]
        if neo is not None and name.startswith("one arm"):
            k = len(neo["reached"])
            ok[:k] |= neo["reached"] & ~neo["contact"]
        for (_, ctrl, gname), m in runs.items():
            reach = m["reached"] & ok
            free = ~m["start contact"]
            avoidable = free & ~fixed[name]
            rows.append({
                "scenes": name, "controller": ctrl, "gains": gname, "n": int(ok.size),
                "start in contact": int(m["start contact"].sum()),
                "unavoidable": int(fixed[name].sum()),
                "contact rate": float(np.mean(m["contact"][free])) if free.any() else None,
                "contact rate (avoidable)": float(np.mean(m["contact"][avoidable]))
                if avoidable.any() else None,
                "deeper than the start": int((m["deeper"] & ~free).sum()),
                "min clearance m": float(np.min(m["min clearance"])),
                "reachable": int(ok.sum()),
                "goal rate (reachable)": float(reach.sum() / ok.sum()) if ok.any() else None,
                "median time to goal s": float(np.nanmedian(m["time to goal"]))
                if np.any(m["reached"]) else None,
                "median path / straight": float(np.median(m["path ratio"])),
            })
    return rows


def cost(jaxdmp, quick: bool) -> dict:
    """1024 Gen3 x 1000 steps x 16 spheres: push and safety-layer forward, the safety
    layer's gradient (w.r.t. gamma and xi), one arm's step; one process, interleaved."""
    import jax
    import jax.numpy as jnp

    from benchmarks import timing
    from benchmarks.rollouts import arm_scene
    from jaxdmp import control
    from jaxdmp.rollout import rollout_kernel

    n, steps = (64, 100) if quick else (1024, 1000)
    arm, sc, goal = arm_scene(jaxdmp, n, 16)
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann", dtype=jnp.float32)
    gains = jaxdmp.gains(dtype=jnp.float32)
    goal = jnp.asarray(goal)
    cfgs = {c: jaxdmp.ControlConfig(avoidance=c) for c in ("push", "safe")}

    def forward(g, sc, cfg):
        return rollout_kernel(arm, dmp, g, sc, steps, DT, cfg, None, None).clearance

    def loss(gamma, xi, sc):
        g = dataclasses.replace(gains, gamma=gamma, xi=xi)
        tr = rollout_kernel(arm, dmp, g, sc, steps, DT, cfgs["safe"], None, None)
        return (jnp.mean(jnp.sum((tr.x[-1] - goal) ** 2, axis=-1))
                + jnp.mean(jax.nn.softplus((0.03 - tr.clearance) / 0.01) * 0.01))

    res = {"arms": n, "steps": steps, "obstacles": 16}
    fns = {}
    for c, cfg in cfgs.items():
        t = time.perf_counter()
        fns[c] = jax.jit(lambda g, s, cfg=cfg: forward(g, s, cfg)).lower(gains, sc).compile()
        res[f"{c} forward compile s"] = time.perf_counter() - t
    t = time.perf_counter()
    grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1))).lower(
        gains.gamma, gains.xi, sc).compile()
    res["safe grad compile s"] = time.perf_counter() - t
    times = {"push": [], "safe": [], "grad": []}
    for rep in range(2):  # interleaved: both see the same machine speed
        for c in ("push", "safe"):
            t = time.perf_counter()
            fns[c](gains, sc).block_until_ready()
            times[c].append(time.perf_counter() - t)
        if rep == 0 or quick:
            t = time.perf_counter()
            jax.block_until_ready(grad(gains.gamma, gains.xi, sc))
            times["grad"].append(time.perf_counter() - t)
    for k, v in times.items():
        res[f"{k} s"] = float(np.min(v))
    val, (dg, dxi) = grad(gains.gamma, gains.xi, sc)
    res["grad finite"] = bool(np.isfinite(float(dg)) and np.isfinite(float(dxi)))
    res["safe / push forward"] = res["safe s"] / res["push s"]
    res["grad / safe forward"] = res["grad s"] / res["safe s"]

    # One arm, one step, jitted (16 spheres).
    one = jax.tree.map(lambda u: u[:1], sc)
    q = jnp.asarray(one.start)
    x0 = arm.kinematics(q).ee_pose[..., :3, 3]
    st = control.ArmState(q, jnp.zeros_like(x0), jnp.ones(x0.shape[:-1], jnp.float32))
    for c, cfg in cfgs.items():
        f = jax.jit(lambda s, cfg=cfg: control.arm_step(arm, dmp, gains, s, goal[:1], x0,
                                                        one.obstacles, None, DT, cfg))
        res[f"one arm step {c} us"] = 1e6 * timing.compile_and_time(f, st, repeats=200)[
            "median_s"]
    res["met forward / push"] = res["safe / push forward"] <= GOALS["forward / push"]
    res["met grad / forward"] = res["grad / safe forward"] <= GOALS["grad / forward"]
    res["met one step"] = res["one arm step safe us"] <= GOALS["one step us"]
    return res


ACCEL_MAX = 10.0  # rad/s^2, the MuJoCo row with a bounded command change


def mujoco_contacts(jaxdmp, arm, quick: bool, seed: int = 2026) -> dict:
    """Closed loop through MuJoCo Menagerie's Gen3 (Kinova's meshes, position servos,
    gravity compensation, 2 ms physics) at 100 Hz: per controller, the held-out static
    scenes (with obstacles) in which MuJoCo reports any contact between the arm and an
    obstacle, and the goal reached (1 cm, by MuJoCo's own end-effector site's FK twin)."""
    from benchmarks.mujoco_loop import MJCF

    if not MJCF.is_file():
        return {"error": f"MuJoCo Menagerie's Gen3 model not found at {MJCF}"}
    try:
        from jaxdmp import mujoco as jm
    except ImportError as err:
        return {"error": repr(err)}
    import jax

    n, ticks = (4, 150) if quick else (24, 400)
    sc, info = jaxdmp.scenarios.arm_scenarios(arm, 4 * n, seed=seed, split="test", family="static",
                                    dtype=np.float32)
    picks = [i for i in range(4 * n) if int(info.n_obstacles[i]) > 0][:n]
    dmp = jaxdmp.dmp_params(dtype=np.float32)
    rows = []
    # Each controller fed MuJoCo's measured state; the safety layer also fed the servos'
    # reference (`closed_loop(feedback="reference")`: its dampers bound the commanded
    # trajectory, which the arm tracks from behind).
    # And the safety layer with its command's change bounded (`ControlConfig.accel_max`,
    # rad/s^2): the servos chatter where the command jumps.
    runs = ([(ctrl, "measured") for ctrl in CONTROLLERS] + [("safe", "reference")]
            + [(f"safe, accel_max {ACCEL_MAX:g}", "measured")])
    ctls = {}
    for ctrl, feedback in runs:
        if ctrl not in ctls:
            cfg = (jaxdmp.ControlConfig(avoidance=ctrl) if ctrl in CONTROLLERS else
                   jaxdmp.ControlConfig(avoidance="safe", accel_max=ACCEL_MAX))
            ctls[ctrl] = jaxdmp.Controller(arm, dmp, jaxdmp.gains(dtype=np.float32),
                                           capacity=16, config=cfg)
        ctl = ctls[ctrl]
        contact, reached, min_d = [], [], []
        for i in picks:
            s = jm.scene(arm, MJCF, jax.tree.map(lambda v, i=i: v[i], sc.obstacles))
            goal = np.asarray(sc.goal[i, 0])
            r = jm.closed_loop(s, ctl, ticks, 100.0, q0=np.asarray(sc.start[i, 0]), goal=goal,
                               feedback=feedback)
            contact.append(bool(np.any(r.contacts > 0)))
            min_d.append(float(r.report.min_mujoco_distance))
            q = np.asarray(r.q, np.float32)
            ee = np.asarray(arm.kinematics(q).ee_pose[..., :3, 3])
            hold = int(round(HOLD_S * 100.0))
            reached.append(bool((np.linalg.norm(ee[-hold:] - goal, axis=-1) < GOAL_TOL).all()))
        rows.append({"controller": ctrl, "fed": feedback, "scenes": len(picks), "ticks": ticks,
                     "MuJoCo contact rate": float(np.mean(contact)),
                     "min MuJoCo distance mm": 1e3 * min(min_d),
                     "goal rate": float(np.mean(reached))})
    return {"rows": rows}


def main(quick: bool = False, neo: int = 0, with_cost: bool = True) -> dict:
    import jaxdmp
    from benchmarks import timing
    from jaxdmp.shipped import shipped_dmp, shipped_gains

    arm = jaxdmp.kinova_gen3_arm()
    steps = 250 if quick else 400
    sets = scene_sets(jaxdmp, arm, quick)
    # The shipped gains come with the DMP stiffness they were chosen with.
    gain_sets = {"default": (jaxdmp.gains(dtype=np.float32), jaxdmp.dmp_params(dtype=np.float32)),
                 "tuned": (shipped_gains(dtype=np.float32), shipped_dmp(dtype=np.float32))}
    t0 = time.perf_counter()
    results, seconds, fixed = run_sets(jaxdmp, arm, sets, steps, gain_sets)
    neo_res = None
    if neo:
        neo_res = _neo(jaxdmp, arm, sets[0][1], neo, steps)
    rows = summary(results, sets, fixed, neo_res)
    out = {"environment": timing.environment(), "steps": steps, "dt s": DT, "rows": rows,
           "rollout seconds": {" / ".join(k): v for k, v in seconds.items()},
           "seconds": time.perf_counter() - t0, "goals": GOALS}
    if neo_res is not None:
        out["neo"] = {k: v for k, v in neo_res.items() if k not in ("reached", "contact")}
    out["safety layer"] = safe_summary(rows, gain_sets)
    out["mujoco"] = mujoco_contacts(jaxdmp, arm, quick)
    if with_cost:
        out["cost"] = cost(jaxdmp, quick)
    return out


def safe_summary(rows, gain_sets) -> dict:
    """Per gain set, the safety layer's worst contact rates and goal rate over the scene sets
    (sets where no run reached the goal without contact have no goal rate), against GOALS."""
    out = {}
    for gname in gain_sets:
        safe = [r for r in rows if r["controller"] == "safe" and r["gains"] == gname]
        def worst(key, pick, safe=safe):
            return pick(r[key] for r in safe if r[key] is not None)
        res = {"worst contact rate": worst("contact rate", max),
               "worst contact rate (avoidable)": worst("contact rate (avoidable)", max),
               "worst goal rate": worst("goal rate (reachable)", min),
               "sets without a reachable goal": [r["scenes"] for r in safe
                                                 if r["goal rate (reachable)"] is None]}
        res["met contact rate"] = res["worst contact rate"] <= GOALS["contact rate"]
        res["met goal rate"] = res["worst goal rate"] >= GOALS["goal rate"]
        out[gname] = res
    return out


def _neo(jaxdmp, arm, sc, n, steps):
    """NEO (benchmarks/neo.py, the paper's damper) on the first n one-arm scenes, at its
    example's servo gain 0.5 and at 2.0 (0.5 reaches few goals within the horizon); judged
    by the same capsule model and goal rule. Crossing obstacles are taken static, at their
    start positions (NEO's example knows no obstacle velocity)."""
    from benchmarks import neo

    why = neo.available()
    if why is not None:
        return {"error": why, "reached": np.zeros(0, bool), "contact": np.zeros(0, bool)}
    starts = np.asarray(sc.start)[:n, 0]
    goals = np.asarray(sc.goal)[:n, 0]
    caps, mask = sc.obstacles.capsules, np.asarray(sc.obstacles.mask)[:n]
    out = {"scenes": n}
    best_reached = np.zeros(n, bool)
    best_contact = np.ones(n, bool)
    hold = int(round(HOLD_S / DT))
    for gain in (0.5, 2.0):
        reached, contact, per_step, fails = [], [], [], 0
        for i in range(n):
            c = np.asarray(caps.a)[i][mask[i]]
            e = np.asarray(caps.b)[i][mask[i]]
            r = np.asarray(caps.radius)[i][mask[i]]
            res = neo.run_neo(starts[i], goals[i], c, r, steps, DT, gain=gain, ends=e)
            q = res["q"]
            clear = neo.clearance_of(q, c, r, ends=e)
            err = np.linalg.norm(neo.ee_positions(q)[1:] - goals[i], axis=-1)
            reached.append(bool((err[-hold:] < GOAL_TOL).all()))
            contact.append(bool(clear.min() < 0))
            per_step.append(res["seconds_per_step"])
            fails += int(res.get("qp_failures", 0) > 0)
        reached, contact = np.asarray(reached), np.asarray(contact)
        best_reached |= reached & ~contact
        best_contact &= contact
        out[f"gain {gain}"] = {"contact rate": float(np.mean(contact)),
                               "goal rate": float(np.mean(reached)),
                               "us per step": 1e6 * float(np.median(per_step)),
                               "scenes with QP failures": fails}
    out["reached"], out["contact"] = best_reached, np.zeros(n, bool)
    return out


def markdown(res: dict) -> str:
    from benchmarks import timing

    cols = ["scenes", "controller", "gains", "n", "start in contact", "unavoidable",
            "contact rate", "contact rate (avoidable)", "deeper than the start",
            "min clearance m",
            "reachable", "goal rate (reachable)", "median time to goal s",
            "median path / straight"]
    md = [f"### Avoidance on held-out scenes ({res['steps']} steps of {res['dt s']} s, "
          "float32, capsule model)", "", timing.table(res["rows"], cols), ""]
    for gname, v in res["safety layer"].items():
        none = v["sets without a reachable goal"]
        md.append(f"safety layer, {gname} gains: worst contact rate {v['worst contact rate']:.3f} "
                  f"({v['worst contact rate (avoidable)']:.3f} where avoidable) (goal <= "
                  f"{GOALS['contact rate']}: {'met' if v['met contact rate'] else 'not met'}), "
                  f"worst goal rate {v['worst goal rate']:.3f} (goal >= {GOALS['goal rate']}: "
                  f"{'met' if v['met goal rate'] else 'not met'})"
                  + (f"; no run reached the goal without contact in: {', '.join(none)}"
                     if none else "") + "  ")
    if "neo" in res:
        md += ["", "NEO (roboticstoolbox-python): " + ", ".join(
            f"{k} {v}" for k, v in res["neo"].items())]
    if "rows" in res.get("mujoco", {}):
        md += ["", "### Closed loop through MuJoCo (Menagerie's Gen3, Kinova's meshes, 100 Hz)",
               "", timing.table(res["mujoco"]["rows"], list(res["mujoco"]["rows"][0]))]
    elif "mujoco" in res:
        md += ["", f"MuJoCo: {res['mujoco'].get('error')}"]
    if "cost" in res:
        md += ["", "### Cost (one process, one CPU device)", "",
               timing.table([res["cost"]], list(res["cost"]))]
    return "\n".join(md)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--neo", type=int, default=0, help="scenes through NEO (slow)")
    p.add_argument("--no-cost", action="store_true")
    a = p.parse_args()
    r = main(a.quick, a.neo, not a.no_cost)
    print(markdown(r))
