"""The `jaxdmp` command line (also `python -m jaxdmp`).

    jaxdmp demo [--out DIR] [--quick] [--no-html]   the main job (README's first command)
    jaxdmp bench [--quick] [--out DIR]               the benchmarks (source checkout)
    jaxdmp tune [--steps N] [--out DIR] [--arm]      gradient tuning of the gains
    jaxdmp experiment NAME [--out DIR] [--quick]     one script of experiments/
    jaxdmp experiment all [--out DIR] [--quick]      every one, each into DIR/NAME
    jaxdmp interactive [--html FILE] [--steps N]     type goals, the arm goes there

JAX, matplotlib and meshcat are imported inside the commands, so `--help` is instant. Bad
arguments exit with status 2 and a message (argparse); failures of a command exit with 1.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

from jaxdmp.shipped import load_tuned_gains, shipped_dmp, shipped_gains

__all__ = ["EXPERIMENTS", "SEED_TABLE_I_S", "build_parser", "main", "run_experiment",
           "run_experiments", "seed_loop_s"]

EXPERIMENTS = {
    "fig4_gamma": "Fig. 4: gamma = 0 / 35 in the seed's setting (eq. 6), a gamma / beta / K search",
    "fig5_field": "Fig. 5: steering field magnitude along a path past several obstacles",
    "fig6_7_paths": "Figs. 6-7: path through an obstacle field (views) and velocities",
    "fig8_10_dual": "Figs. 8-10: two Gen3 arms sharing a workspace, clearance between them",
    "ee_vs_whole_arm": "new: end-effector-only vs whole-arm avoidance on random scenes",
    "dead_ahead": "new: a sphere dead ahead (no local minima?): stalls, contacts, field flips",
    "moving_goal": "new: a jumping/moving goal and a moving obstacle, hoffmann vs simplified",
    "tuning": "new: tuned vs hand-set gains (the tuning engineer's script)",
    "tuning_convergence": "new: Gen3 tuning, raw vs clipped gradients, held-out curves",
    "shipped_gains": "new: the shipped gains, chosen on validation scenes of five Gen3 families",
    "table1": "Table I: collision monitoring timings (benchmarks/table1.py)",
    "monitor_scaling": "new: one arm's monitoring step vs obstacle count, beside the seed's law",
    "depth_camera": "new: a rendered depth image as voxel spheres; contacts with the true shapes",
    "table_shelf": "new: a reach across a table into a shelf, as boxes vs as covering spheres",
    "table_shelf_mujoco": "new: the table-and-shelf reaches closed-loop through MuJoCo",
    "four_arms": "new (V.C): a 4-arm Gen3 cell, hands' paths crossing; seed vs safety layer",
    "self_collision": "new (V.D): a reach into the arm's own links; seed vs self dampers",
    "moving_obstacles": "new: spheres crossing the Gen3's path and links; seed vs safety layer",
}
Q0 = (0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0)  # Gen3 start pose, rad: the hand forward
DT = 0.01  # control step, s
# The seed's Table I (its C++ library on an Intel Core i5-7200U, the mean of 100 calls with one
# sphere), seconds, under our names; SEED_TABLE_I_ROWS gives the paper's row names.
SEED_TABLE_I_S = {
    "init arm and monitor": 0.00103831,
    "add a sphere": 0.00000276,
    "update pose": 0.00012871,
    "distance to obstacles": 0.00026022,
    "distance between own links": 0.00199209,
}
SEED_TABLE_I_ROWS = {
    "init arm and monitor": "Init arm and monitor",
    "add a sphere": "Init and add object",
    "update pose": "Update the arm position",
    "distance to obstacles": "Distance to obstacle",
    "distance between own links": "Distance to self links",
}
# The paper's text about its loop rate (Sec. V.A), quoted: it is not what its rows add up to
# (2.38 ms for one sphere, 12.5 ms for 40 by its linear law; see `seed_loop_s`).
SEED_TEXT = {
    "loop": "The final core loop time for the collision monitoring library is a little over "
            "4.7 milliseconds, which would give a update rate of ~200Hz",
    "40 obstacles": "This means that with 40 obstacles the software will be restricted to "
                    "~10Hz",
}


def seed_loop_s(n_obstacles: int = 1) -> float:
    """The seed's monitoring loop for `n_obstacles` spheres from its Table I rows, seconds.

    The loop (the paper's Sec. V.A: the operations that "run every loop") is update pose +
    distance to obstacles + distance to own links; the distance to obstacles was timed with one
    sphere and, by the paper's text, grows linearly in the obstacle count. So
    0.12871 + n x 0.26022 + 1.99209 ms: 2.381 ms for 1 sphere, 12.53 ms for 40.
    """
    t = SEED_TABLE_I_S
    return (t["update pose"] + n_obstacles * t["distance to obstacles"]
            + t["distance between own links"])


# The demo world, metres: five spheres around the path and a bar under it (the Figs. 6-7
# field), a sphere rising through the workspace at 0.4 m/s, and a goal that slides for 1 s.
_SPHERES = ((0.552, 0.137, 0.378, 0.04), (0.419, 0.184, 0.326, 0.04),
            (0.440, 0.304, 0.408, 0.05), (0.351, 0.376, 0.361, 0.035),
            (0.312, 0.500, 0.437, 0.04))
_BAR = ((0.251, 0.173, 0.255), (0.508, 0.327, 0.255), 0.03)
_RISING = ((0.35, 0.30, 0.05), 0.04, (0.0, 0.0, 0.4))  # centre, radius, velocity m/s
_GOAL0, _GOAL_SHIFT, _GOAL_T = (0.20, 0.55, 0.45), (0.05, 0.05, 0.12), (0.3, 1.3)


# ------------------------------------------------------------------------- gains


def _find_repo_root() -> Path | None:
    """The source checkout holding experiments/ and benchmarks/ (cwd or above the package)."""
    for cand in (Path.cwd(), Path(__file__).resolve().parent.parent):
        if (cand / "experiments" / "__init__.py").exists() or (cand / "benchmarks").is_dir():
            return cand
    return None


def _import_from_checkout(module: str):
    """Imports `module` (e.g. "experiments.fig4_gamma") from the source checkout."""
    root = _find_repo_root()
    if root is not None and str(root) not in sys.path:
        sys.path.insert(0, str(root))
    return importlib.import_module(module)


# ------------------------------------------------------------------------- demo


def demo_world(steps: int, dt: float = DT):
    """The demo's world: (q0 (7,), goal trajectory (steps, 3), obstacles Capsule (O,),
    obstacle velocities (O, 3)); the last obstacle is the rising sphere."""
    import numpy as np

    import jaxdmp

    t = np.arange(steps) * dt
    ramp = np.clip((t - _GOAL_T[0]) / (_GOAL_T[1] - _GOAL_T[0]), 0.0, 1.0)
    goal = np.asarray(_GOAL0) + ramp[:, None] * np.asarray(_GOAL_SHIFT)
    sph = np.asarray(_SPHERES)
    a = np.concatenate([sph[:, :3], [_BAR[0]], [_RISING[0]]])
    b = np.concatenate([sph[:, :3], [_BAR[1]], [_RISING[0]]])
    r = np.concatenate([sph[:, 3], [_BAR[2], _RISING[1]]])
    vel = np.zeros((len(r), 3))
    vel[-1] = _RISING[2]
    caps = jaxdmp.Capsule(a.astype(np.float32), b.astype(np.float32), r.astype(np.float32))
    return np.asarray(Q0), goal, caps, vel


def _moved(caps, vel, times):
    """Capsules (T, O) of obstacles translating at vel (O, 3) at `times` (T,)."""
    import numpy as np

    import jaxdmp

    shift = np.asarray(times)[:, None, None] * vel[None]
    return jaxdmp.Capsule(np.asarray(caps.a)[None] + shift, np.asarray(caps.b)[None] + shift,
                          np.broadcast_to(np.asarray(caps.radius), shift.shape[:2]))


def _time_to_goal(x, goal, dt, tol=0.01):
    import numpy as np

    err = np.linalg.norm(x - goal, axis=-1)
    if err[-1] >= tol:
        return None
    out = np.flatnonzero(err >= tol)
    return float((out[-1] + 2 if out.size else 1) * dt)


def _monitor_rate(arm, caps, q_path, calls: int) -> float:
    """Calls per second of the stateful single-arm Monitor: update_pose + distances (links to
    obstacles and between own links in one call: the seed's loop), 1 / the median call."""
    import numpy as np

    import jaxdmp

    mon = jaxdmp.Monitor(arm, capacity=8)
    for a, b, r in zip(np.asarray(caps.a), np.asarray(caps.b), np.asarray(caps.radius)):
        mon.add_capsule(a, b, float(r))
    mon.update_pose(q_path[0])
    mon.distance_to_objects()  # compile
    times = np.empty(calls)
    for k in range(calls):  # a real-time loop: one call after another (median: shared CPUs)
        t0 = time.perf_counter()
        mon.update_pose(q_path[k % len(q_path)])
        mon.distance_to_objects()
        times[k] = time.perf_counter() - t0
    return float(1.0 / np.median(times))


def _demo(args) -> int:
    from tqdm import tqdm

    bar = tqdm(total=6, desc="jaxdmp demo", unit="phase", file=sys.stderr)
    bar.set_postfix_str("importing JAX")
    import jax
    import numpy as np

    import jaxdmp
    from jaxdmp import plots
    from jaxdmp.control import ControlConfig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    steps, batch = (200, 4) if args.quick else (300, 16)
    # The Gen3 with its vision module (the library's conservative default capsules), driven
    # by the default controller: the seed's DMP + steering field at the end effector, and
    # the whole-arm safety layer (velocity dampers, jaxdmp.safety) keeping every link out.
    arm = jaxdmp.kinova_gen3_arm()
    dmp = shipped_dmp(dim=3)  # the shipped gains were chosen with this DMP stiffness
    values, source = load_tuned_gains()
    gains = jaxdmp.gains(**values)
    q0, goal, caps, vel = demo_world(steps)
    bar.update()

    # Scene 0 is the demo; the others perturb its goal and obstacles (the loop-rate batch).
    bar.set_postfix_str(f"rollout of {batch} scenes x {steps} steps (compiling)")
    rng = np.random.default_rng(0)
    goal_b = goal[:, None] + np.concatenate([np.zeros((2, 3)), rng.normal(0, 0.03, (batch - 2,
                                                                                   3))])[None]
    jit_o = np.concatenate([np.zeros((2, 1, 3)), rng.normal(0, 0.01, (batch - 2, 1, 3))])
    obs = jaxdmp.obstacles(jaxdmp.Capsule(np.asarray(caps.a)[None] + jit_o,
                                          np.asarray(caps.b)[None] + jit_o,
                                          np.broadcast_to(caps.radius, (batch, len(vel)))))
    sc = jaxdmp.scenario(np.broadcast_to(q0, (batch, 1, 7)), goal_b[0][:, None], obs,
                         obstacle_velocity=np.broadcast_to(vel, (batch, *vel.shape)))
    config = ControlConfig()
    traj = goal_b[:, :, None]  # (T, B, A=1, 3)
    run = lambda: jaxdmp.rollout(dmp, gains, sc, steps, DT, arm=arm, config=config,  # noqa: E731
                                 goal_traj=traj)
    t0 = time.perf_counter()
    tr = jax.block_until_ready(run())
    compile_s = time.perf_counter() - t0
    # The demo scene without any avoidance (gamma = 0, end-effector only), for contrast.
    first = jax.tree.map(lambda u: u[:1], sc)
    tr_off = jaxdmp.rollout(dmp, jaxdmp.gains(gamma=0.0), first, steps, DT, arm=arm,
                            config=ControlConfig(avoidance="ee"), goal_traj=traj[:, :1])
    bar.update()
    bar.set_postfix_str("timing the warm rollout and the monitor")
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(run())
        walls.append(time.perf_counter() - t0)
    wall = float(np.median(walls))
    q = np.asarray(tr.q[:, 0, 0])  # (T, 7) the demo scene
    mon_hz = _monitor_rate(arm, caps, q, 50 if args.quick else 200)
    n_obs = len(np.asarray(caps.radius))  # what the monitor holds (the seed's loop's workload)
    bar.update()

    bar.set_postfix_str("measuring the demo scene")
    t = (np.arange(steps) + 1) * DT  # q[k] is the state after step k
    ee = np.asarray(arm.kinematics(q).ee_pose[:, :3, 3])
    moving = _moved(caps, vel, t)  # the world at those instants
    res = jaxdmp.monitor(arm, q[:, None], jaxdmp.obstacles(moving),
                         config=jaxdmp.MonitorConfig(arm_arm=False))
    clear_obs = np.asarray(res.obstacle.separation.distance)[:, 0].min(-1)  # links-obstacles
    clear_self = np.asarray(res.self_collision.distance)[:, 0].min(-1)
    clear_rising = np.asarray(jaxdmp.geometry.pairwise_separation(
        arm.kinematics(q).capsules, jaxdmp.Capsule(moving.a[:, -1:], moving.b[:, -1:],
                                                   moving.radius[:, -1:])).distance).min((1, 2))
    err = np.linalg.norm(ee - goal, axis=-1)
    batch_clear = np.asarray(tr.clearance).min(axis=0)[:, 0]
    clear_off = np.asarray(tr_off.clearance)[:, 0, 0]  # the demo without avoidance
    ttg = _time_to_goal(ee, goal, DT)
    summary = {
        "scene": "Gen3 (7 DOF, vision module), 6 static obstacles + 1 moving sphere, goal "
                 "sliding 0.14 m "
                 f"between t = {_GOAL_T[0]} and {_GOAL_T[1]} s, whole-arm safety layer",
        "gains": values, "gains_source": source, "dmp_K": float(np.asarray(dmp.K).ravel()[0]),
        "steps": steps, "dt_s": DT,
        "min_clearance_m": float(clear_obs.min()),
        "min_clearance_to_moving_sphere_m": float(clear_rising.min()),
        "min_self_clearance_m": float(clear_self.min()),
        "collisions": int(np.sum(clear_obs < 0)),
        "time_to_goal_s": ttg,
        "final_goal_error_m": float(err[-1]),
        "loop_rate_steps_per_s": batch * steps / wall,
        "loop_rate_hz_per_scene": steps / wall,
        "batch_scenes": batch, "batch_rollout_s": wall, "compile_s": compile_s,
        "batch_collisions": int(np.sum(batch_clear < 0)),
        "without_avoidance": {"min_clearance_m": float(clear_off.min()),
                              "collisions": int(np.sum(clear_off < 0))},
        "monitor_rate_hz": mon_hz,
        # The seed's loop on the same workload (one arm, the demo's obstacles), from its
        # Table I rows (see `seed_loop_s`); the paper's text says 4.7 ms (~200 Hz) for one.
        "seed_loop_obstacles": n_obs,
        "seed_loop_ms": 1e3 * seed_loop_s(n_obs),
        "seed_loop_hz": 1.0 / seed_loop_s(n_obs),
        "seed_loop_source": f"Table I rows: update pose 0.129 + {n_obs} x distance to obstacle "
                            "0.260 + distance to self links 1.992 ms (the distance to obstacles "
                            "linear in their number, as the paper states)",
        "monitor_vs_seed_loop": mon_hz * seed_loop_s(n_obs),
        "device": str(jax.devices()[0]),
    }
    bar.update()

    bar.set_postfix_str("figures")
    k_close = int(np.argmin(clear_rising))
    static = jaxdmp.Capsule(*(np.concatenate([np.asarray(v)[:-1], np.asarray(w)[k_close, -1:]])
                              for v, w in ((caps.a, moving.a), (caps.b, moving.b),
                                           (caps.radius, moving.radius))))
    files = [out / "demo_path.png", out / "demo_clearance.png", out / "demo_velocity.png",
             out / "demo_goal.png"]
    fig = plots.plot_paths_3d({"end-effector path": ee, "goal (moving)": goal}, static,
                              start=np.asarray(arm.kinematics(q0).ee_pose[:3, 3]),
                              goal=goal[-1], views=((25, -40), (90, -90)),
                              arms={"Gen3 at the end": arm.kinematics(q[-1]).capsules},
                              title=f"jaxdmp demo: Gen3 through obstacles to a moving goal "
                                    f"(rising sphere drawn at t = {t[k_close]:.2f} s)")
    fig.savefig(files[0], dpi=130)
    plots.plot_time_series(t, {"whole arm to any obstacle": clear_obs,
                               "whole arm to the rising sphere": clear_rising},
                           "clearance [m]", safety={"contact": 0.0,
                                                    "d_safe": values.get("d_safe", 0.02)},
                           title="jaxdmp demo: clearance of the Gen3 links", save=files[1])
    vel_ee = np.asarray(tr.v[:, 0, 0])
    plots.plot_time_series(t, {"end-effector velocity": vel_ee}, "velocity [m/s]",
                           title="jaxdmp demo: Cartesian velocity of the end effector",
                           save=files[2])
    plots.plot_time_series(t, {"distance to the current goal": err}, "distance [m]",
                           safety=0.01, safety_label="1 cm", logy=True,
                           title="jaxdmp demo: goal error (the goal moves 0.3-1.3 s)",
                           save=files[3])
    bar.update()

    if not args.no_html:
        bar.set_postfix_str("HTML animation")
        files.append(_demo_html(arm, q, moving, goal, ee, out / "demo.html"))
    bar.update()
    bar.close()
    files += _write_summary(summary, out)
    print(_summary_table(summary))
    print(f"\nwrote {len(files)} files to {out.resolve()}:")
    for f in files:
        print(f"  {Path(f).name}")
    return 0


def _demo_html(arm, q, moving, goal, ee, path) -> str:
    """An animation (about 100 frames, real time) as a self-contained HTML page."""
    import numpy as np

    import jaxdmp
    from jaxdmp import viz

    every = max(1, len(q) // 100)
    idx = np.arange(0, len(q), every)
    links = arm.kinematics(q[idx]).capsules
    links = jaxdmp.Capsule(np.asarray(links.a), np.asarray(links.b), np.asarray(links.radius))
    obs = jaxdmp.Capsule(moving.a[idx], moving.b[idx], moving.radius[idx])
    with viz.meshcat_visualizer() as vis:
        viz.animate_rollout(vis, links, obs, goal[idx], ee[idx], fps=1.0 / (every * DT),
                            goal_radius=0.025)
        viz.set_camera(vis, [1.0, -0.9, 0.9])
        return viz.export_html(vis, path)


def _write_summary(summary: dict, out: Path) -> list[Path]:
    js, md = out / "summary.json", out / "summary.md"
    js.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    md.write_text("# jaxdmp demo\n\n" + _summary_table(summary) + "\n", encoding="utf-8")
    return [js, md]


def _fmt(v, unit="", digits=3):
    if v is None:
        return "not reached"
    if isinstance(v, float):
        return f"{v:.{digits}f}{unit}" if abs(v) < 1e4 else f"{v:,.0f}{unit}"
    return f"{v}{unit}"


def _summary_table(s: dict) -> str:
    g = s["gains"]
    rows = [
        ("scene", s["scene"]),
        ("gains", ", ".join(f"{k} {v:g}" for k, v in g.items())
         + (f", DMP K {s['dmp_K']:g}" if "dmp_K" in s else "") + f" ({s['gains_source'][:40]}"
         + ("..." if len(s["gains_source"]) > 40 else "") + ")"),
        ("min clearance, links to obstacles", _fmt(s["min_clearance_m"], " m")),
        ("min clearance to the moving sphere", _fmt(s["min_clearance_to_moving_sphere_m"],
                                                    " m")),
        ("min self clearance (link pairs)", _fmt(s["min_self_clearance_m"], " m")),
        ("collisions (steps with clearance < 0)", _fmt(s["collisions"])),
        ("without avoidance (gamma = 0, no push): min clearance, collisions",
         f"{_fmt(s['without_avoidance']['min_clearance_m'], ' m')}, "
         f"{s['without_avoidance']['collisions']} steps"),
        ("time to goal (within 1 cm, stays)", _fmt(s["time_to_goal_s"], " s", 2)),
        ("final goal error", _fmt(s["final_goal_error_m"], " m", 4)),
        (f"collisions in the batch (the demo + {s['batch_scenes'] - 1} perturbed scenes)",
         _fmt(s["batch_collisions"])),
        (f"loop rate, batched rollout ({s['batch_scenes']} scenes)",
         _fmt(s["loop_rate_steps_per_s"], " control steps/s", 0)),
        ("loop rate per scene in that batch", _fmt(s["loop_rate_hz_per_scene"], " Hz", 0)),
        ("single-arm monitor (update pose + distances)", _fmt(s["monitor_rate_hz"], " Hz", 0)),
        (f"seed's monitoring loop, {s['seed_loop_obstacles']} obstacles (Table I rows)",
         f"{_fmt(s['seed_loop_hz'], ' Hz', 0)} ({_fmt(s['seed_loop_ms'], ' ms', 2)})"),
        ("single-arm monitor / seed's loop", _fmt(s["monitor_vs_seed_loop"], "x", 1)),
        ("rollout compile time", _fmt(s["compile_s"], " s", 1)),
        ("device", s["device"]),
    ]
    width = max(len(k) for k, _ in rows)
    lines = [f"| {'quantity':<{width}} | value |", f"|{'-' * (width + 2)}|-------|"]
    lines += [f"| {k:<{width}} | {v} |" for k, v in rows]
    return "\n".join(lines)


# ------------------------------------------------------------------------- bench, tune


def _call_main(fn, argv: list[str]):
    """Calls a script's `main`, with argv when it takes an argument, else via sys.argv."""
    try:
        takes = bool(inspect.signature(fn).parameters)
    except (TypeError, ValueError):
        takes = False
    if takes:
        return fn(argv)
    saved = sys.argv
    sys.argv = [getattr(fn, "__module__", "main"), *argv]
    try:
        return fn()
    finally:
        sys.argv = saved


def _bench(args) -> int:
    try:
        mod = _import_from_checkout("benchmarks.__main__")
    except ModuleNotFoundError as err:
        root = _find_repo_root()
        where = (f"this checkout ({root}) has no benchmarks/__main__.py yet" if root and
                 (root / "benchmarks").is_dir() else "the benchmarks live in the source "
                 "checkout (benchmarks/), not in the installed package: run `jaxdmp bench` "
                 "from the repository root")
        print(f"jaxdmp bench: the benchmarks are not importable ({err}); {where}.",
              file=sys.stderr)
        return 1
    argv = (["--quick"] if args.quick else []) + (["--out", args.out] if args.out else [])
    rc = _call_main(mod.main, argv)
    return rc if isinstance(rc, int) else 0


def _tune(args) -> int:
    try:  # the full study of the source checkout, when there is one
        script = _import_from_checkout("experiments.tuning")
    except ModuleNotFoundError:
        script = None
    if script is not None and hasattr(script, "main"):
        argv = ["--out", args.out] + (["--steps", str(args.steps)] if args.steps else [])
        argv += (["--arm"] if args.arm else []) + (["--quick"] if args.quick else [])
        _call_main(script.main, argv)
        print(f"\nwrote the tuning results to {Path(args.out).resolve()} (copy its "
              "tuned_gains.json to jaxdmp/data/tuned_gains.json to ship the gains)")
        return 0
    return _tune_builtin(args)


def _tune_builtin(args) -> int:
    """`jaxdmp.tuning.tune` on the library's scenario generators (no source checkout)."""
    try:
        from jaxdmp import tuning
    except ImportError as err:
        print(f"jaxdmp tune: jaxdmp.tuning is not available ({err})", file=sys.stderr)
        return 1
    import numpy as np

    import jaxdmp
    from jaxdmp import plots, scenarios
    from jaxdmp.control import ControlConfig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    arm = jaxdmp.kinova_gen3_arm() if args.arm else None
    if arm is None:
        steps, dt, batch = 300, 0.005, 64
        train = scenarios.point_scenarios(batch, split="train")
        held = scenarios.point_scenarios(batch, split="test")
        params = ("gamma", "beta")
    else:
        steps, dt, batch = 200, DT, 16
        train = scenarios.arm_scenarios(arm, batch, split="train")
        held = scenarios.arm_scenarios(arm, batch, split="test")
        params = ("gamma", "beta", "repulsion", "margin")
    start = jaxdmp.gains(gamma=jaxdmp.field.GAMMA_PYDMP)
    config = ControlConfig(avoidance="push")
    before = tuning.evaluate(dmp, start, held, steps, dt, arm=arm, config=config)
    iterations = args.steps or (10 if args.quick else 50)
    # Held-out evaluation every tenth of the run, early stopping after three without progress:
    # the gains kept are the best held-out ones (the start included).
    res = tuning.tune(dmp, train, steps, dt, iterations=iterations, arm=arm, config=config,
                      gains=start, params=params, held_out=held,
                      eval_every=max(1, iterations // 10), patience=3)
    after = tuning.evaluate(dmp, res.gains, held, steps, dt, arm=arm, config=config)
    tuned = {k: float(np.asarray(getattr(res.gains, k))) for k in
             ("gamma", "beta", "distance_decay", "repulsion", "margin")}
    record = {"source": f"jaxdmp tune --steps {iterations}{' --arm' if args.arm else ''} "
                        f"({'Gen3' if args.arm else 'free-point'} scenarios, held-out loss "
                        f"{before.loss:.4g} -> {after.loss:.4g}, best after "
                        f"{res.best_iteration} steps, stopped: {res.stopped})",
              "gains": tuned, "config": {"avoidance": "push"},
              "held_out": {"before": {"loss": before.loss,
                                      "collision_rate": before.collision_rate},
                           "after": {"loss": after.loss, "collision_rate": after.collision_rate}}}
    (out / "tuned_gains.json").write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    plots.plot_curve(tuning.history_curves(res.history, ("loss", "collision_rate", "grad_norm",
                                                         "gamma", "beta")),
                     units={"gamma": "", "beta": "1/rad"}, logy=("grad_norm",),
                     title="jaxdmp tune: training history", save=out / "tuning_curve.png")
    print(json.dumps(record, indent=2))
    print(f"\nwrote tuned_gains.json and tuning_curve.png to {out.resolve()} (copy the JSON to "
          "jaxdmp/data/tuned_gains.json to ship it)")
    return 0


def run_experiment(name: str, out: str | None = None, quick: bool = False) -> int:
    """Runs experiments/NAME.py's `main(["--out", out, ("--quick")])` in this process (out
    default out/experiments/NAME); 0 when it returned (a script's main returns its data), 1
    when the script is not importable. Exceptions of the script propagate."""
    try:
        mod = _import_from_checkout(f"experiments.{name}")
    except ModuleNotFoundError as err:
        if not (err.name or "").startswith("experiments"):
            raise  # the script imports something missing: its own failure, not ours
        print(f"jaxdmp experiment {name}: not importable ({err}). The experiments live in "
              "the source checkout (experiments/): run from the repository root.",
              file=sys.stderr)
        return 1
    argv = ["--out", out or os.path.join("out", "experiments", name)]
    argv += ["--quick"] if quick else []
    rc = _call_main(mod.main, argv)
    return rc if isinstance(rc, int) else 0


def _experiment_process(name: str, out: str, quick: bool) -> int:
    """`jaxdmp experiment NAME` in a child process (its own memory and JAX state: one that
    crashes or is killed does not stop the others); its return code."""
    cmd = [sys.executable, "-m", "jaxdmp", "experiment", name, "--out", out]
    return subprocess.run(cmd + (["--quick"] if quick else [])).returncode


def run_experiments(names, out_root: str, quick: bool = False, run=None
                    ) -> list[tuple[str, int, float]]:
    """Runs each experiment NAME into out_root/NAME, one after another, past failures:
    [(name, return code, wall s)]. `run(name, out, quick) -> int` runs one (default: a
    child process `jaxdmp experiment NAME`)."""
    run = run or _experiment_process
    rows = []
    for k, name in enumerate(names):
        print(f"== experiment {k + 1}/{len(names)}: {name}", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        rc = run(name, os.path.join(out_root, name), quick)
        rows.append((name, int(rc), time.perf_counter() - t0))
        print(f"== {name}: {'ok' if rc == 0 else f'FAILED (return code {rc})'}, "
              f"{rows[-1][2]:.0f} s", file=sys.stderr, flush=True)
    return rows


def experiments_table(rows) -> str:
    """The summary of `run_experiments`: name, return code, wall s (a Markdown table)."""
    width = max([len("experiment"), *(len(n) for n, _, _ in rows)])
    lines = [f"| {'experiment':<{width}} | return code | wall s |",
             f"|{'-' * (width + 2)}|-------------|--------|"]
    lines += [f"| {n:<{width}} | {rc:>11} | {w:>6.0f} |" for n, rc, w in rows]
    failed = [n for n, rc, _ in rows if rc != 0]
    total = sum(w for _, _, w in rows)
    lines.append(f"\n{len(rows) - len(failed)} of {len(rows)} ran, {total:.0f} s"
                 + (f"; failed: {', '.join(failed)}" if failed else ""))
    return "\n".join(lines)


def _experiment(args) -> int:
    if args.name != "all":
        return run_experiment(args.name, args.out, args.quick)
    root = args.out or os.path.join("out", "experiments")
    rows = run_experiments(list(EXPERIMENTS), root, args.quick)
    print(experiments_table(rows))
    return 0 if all(rc == 0 for _, rc, _ in rows) else 1


# ------------------------------------------------------------------------- interactive


def _parse_goal(line: str):
    """(x, y, z) floats, "quit", or an error message."""
    text = line.strip()
    if text.lower() in ("q", "quit", "exit"):
        return "quit"
    parts = text.replace(",", " ").split()
    try:
        xyz = tuple(float(p) for p in parts)
    except ValueError:
        xyz = ()
    if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz):
        return f"error: expected three numbers 'x y z' in metres (or q to quit), got {text!r}"
    if math.dist(xyz, (0.0, 0.0, 0.28)) > 0.95:  # Gen3 shoulder at 0.28 m, reach ~0.9 m
        return f"error: goal {xyz} is out of the Gen3's reach (> 0.95 m from the shoulder)"
    return xyz


def _xyz(v) -> str:
    """A vector as '(0.390, 0.091, 0.510)'."""
    return "(" + ", ".join(f"{float(c):.3f}" for c in v) + ")"


def _interactive(args) -> int:
    import numpy as np

    import jaxdmp
    from jaxdmp.control import ControlConfig

    arm = jaxdmp.kinova_gen3_arm(camera=False)  # the demo's arm (see `_demo`)
    dmp = shipped_dmp(dim=3)
    gains = shipped_gains()
    _, _, caps, vel = demo_world(2)
    static = jaxdmp.Capsule(caps.a[:-1], caps.b[:-1], caps.radius[:-1])  # no moving sphere
    obs = jaxdmp.obstacles(static)
    q = np.asarray(Q0, np.float32)
    vis_cm = None
    if not args.no_view:
        try:
            from jaxdmp import viz

            vis_cm = viz.meshcat_visualizer()
            vis = vis_cm.__enter__()
            print(f"meshcat view: {vis.url()}", flush=True)
            ee0 = np.asarray(arm.kinematics(q).ee_pose[:3, 3])
            viz.show_scene(vis, arm.kinematics(q).capsules, static, goal=ee0)
            viz.set_camera(vis, [1.4, -1.1, 1.0])
            if args.html:
                print(f"HTML view: {viz.export_html(vis, args.html)}", flush=True)
        except ImportError as err:
            print(f"no view ({err}); continuing in text only", file=sys.stderr)
            vis_cm = None
    config = ControlConfig(avoidance="push")

    def step(qq, g):  # the rollout's kernel is jitted: one compile for every motion
        return jaxdmp.rollout(dmp, gains, jaxdmp.scenario(qq[None], g[None], obs), args.steps,
                              DT, arm=arm, config=config)
    print(f"Gen3 at q = {_xyz(q)} rad, end effector at "
          f"{_xyz(arm.kinematics(q).ee_pose[:3, 3])} m; "
          f"{len(np.asarray(static.radius))} obstacles. Type a goal 'x y z' (m), q to quit.",
          flush=True)
    try:
        while True:
            try:
                line = input("goal x y z> ")
            except EOFError:
                print()
                break
            goal = _parse_goal(line)
            if goal == "quit":
                break
            if isinstance(goal, str):
                print(goal, flush=True)
                continue
            g = np.asarray(goal, np.float32)
            tr = step(q, g)
            qs = np.asarray(tr.q[:, 0])
            ee = np.asarray(arm.kinematics(qs).ee_pose[:, :3, 3])
            clear = float(np.min(tr.clearance))
            q = qs[-1]
            ttg = _time_to_goal(ee, g, DT)
            print(f"reached {_xyz(ee[-1])} m (error "
                  f"{np.linalg.norm(ee[-1] - g):.4f} m, time to goal "
                  f"{_fmt(ttg, ' s', 2)}), min clearance {clear:.4f} m"
                  f"{'' if clear >= 0 else ' COLLISION'}", flush=True)
            if vis_cm is not None:
                from jaxdmp import viz

                links = arm.kinematics(qs).capsules
                viz.animate_rollout(vis, jaxdmp.Capsule(np.asarray(links.a), np.asarray(
                    links.b), np.asarray(links.radius)), static, g, ee, fps=1.0 / DT,
                    goal_radius=0.025)
                if args.html:
                    viz.export_html(vis, args.html)
    finally:
        if vis_cm is not None:
            vis_cm.__exit__(None, None, None)
    return 0


# ------------------------------------------------------------------------- parser


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxdmp", description="Differentiable, batched collision monitoring and DMP "
        "obstacle avoidance for robot arms (JAX).",
        epilog="Run `jaxdmp COMMAND --help` for a command's options. "
               "Start with: jaxdmp demo --out out/demo")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("demo", help="the main job: a Gen3 through obstacles to a moving goal",
                       description="A Kinova Gen3 moves through static and moving obstacles to a "
                       "goal that moves, with the shipped tuned gains and whole-arm avoidance. "
                       "Writes figures (path, clearance, velocities, goal error), an HTML "
                       "animation and a summary table (summary.json, summary.md) to --out.")
    p.add_argument("--out", default=os.path.join("out", "demo"),
                   help="output folder (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="shorter motion, smaller batch")
    p.add_argument("--no-html", action="store_true",
                   help="skip the meshcat HTML animation (no meshcat server)")
    p.set_defaults(func=_demo)

    p = sub.add_parser("bench", help="run the benchmarks (python -m benchmarks)",
                       description="Runs the benchmarks of the source checkout (benchmarks/); "
                       "they are not part of the installed package.")
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    p.add_argument("--out", default=None, help="output folder for the benchmark results")
    p.set_defaults(func=_bench)

    p = sub.add_parser("tune", help="gradient-tune the gains (jaxdmp.tuning.tune)",
                       description="Gradient descent (jaxdmp.tuning.tune) on the steering gains "
                       "over training scenarios, checked on held-out ones; writes "
                       "tuned_gains.json (the shipped jaxdmp/data/tuned_gains.json reads that "
                       "format) and tuning_curve.png. In a source checkout this runs "
                       "experiments/tuning.py (tuned vs hand-set gains); without one, a built-in "
                       "loop on the library's scenario generators.")
    p.add_argument("--steps", type=_positive_int, default=None,
                   help="optimisation steps (default: the script's; built-in loop: 50, "
                        "10 with --quick)")
    p.add_argument("--out", default=os.path.join("out", "tune"),
                   help="output folder (default: %(default)s)")
    p.add_argument("--arm", action="store_true",
                   help="tune on Gen3 arm scenarios (gamma, beta, repulsion, margin; slower) "
                        "instead of free points (gamma, beta)")
    p.add_argument("--quick", action="store_true", help="fewer steps, smaller batches")
    p.set_defaults(func=_tune)

    names = "\n".join(f"  {k:<16} {v}" for k, v in EXPERIMENTS.items())
    p = sub.add_parser("experiment", help="run one experiment of experiments/, or all",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Runs experiments/NAME.py (source checkout), writing PNG "
                       "figures and NAME.json. `all` runs every one below, each into "
                       "DIR/NAME (default out/experiments/NAME) in its own process, past "
                       "failures, prints a summary and exits 1 if any failed."
                       f"\n\nexperiments:\n{names}")
    p.add_argument("name", metavar="NAME", choices=[*EXPERIMENTS, "all"],
                   help="one of: " + ", ".join(EXPERIMENTS) + "; or all")
    p.add_argument("--out", default=None, help="output folder (default: out/experiments/NAME; "
                   "for all, the folder holding one per experiment, default out/experiments)")
    p.add_argument("--quick", action="store_true", help="smaller batches, shorter horizons")
    p.set_defaults(func=_experiment)

    p = sub.add_parser("interactive", help="type goals, the arm goes there",
                       description="The seed's terminal interface: at the prompt 'goal x y z> ' "
                       "type a goal in metres; the Gen3 moves there from where it is (a closed-"
                       "loop rollout avoiding the demo's static obstacles) and the reached "
                       "position and clearance are printed; a meshcat view (its URL is printed) "
                       "and the --html page are updated. 'q' or end of input quits.")
    p.add_argument("--html", default=None, metavar="FILE",
                   help="rewrite this self-contained HTML page after every motion")
    p.add_argument("--steps", type=_positive_int, default=200,
                   help=f"control steps per motion, {DT} s each (default: %(default)s)")
    p.add_argument("--no-view", action="store_true",
                   help="no meshcat server and no HTML (text only)")
    p.set_defaults(func=_interactive)
    return parser


def main(argv=None) -> int:
    """Entry point of the `jaxdmp` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "no_view", False) and args.html:
        parser.error("--html needs the meshcat view: drop --no-view")
    if not os.environ.get("JAXDMP_NO_CACHE"):
        # A second run compiles nothing (JAXDMP_CACHE_DIR moves the cache, JAXDMP_NO_CACHE=1
        # turns it off).
        from jaxdmp.cache import enable_compilation_cache
        enable_compilation_cache()
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
