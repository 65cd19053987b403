"""The headline demo (`jaxdmp demo`, the README's first command) and `jaxdmp interactive`: the
demo world (the Figs. 6-7 spheres and bar, a rising sphere, a sliding goal), the Gen3 driven
through it by the shipped gains and the safety layer, the summary and the views.
JAX, matplotlib and meshcat are imported inside the functions."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from jaxdmp.seed import seed_loop_s
from jaxdmp.shipped import load_tuned_gains, shipped_dmp, shipped_gains

__all__ = ["DT", "Q0", "demo_world", "interactive", "run"]

Q0 = (0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0)  # Gen3 start pose, rad: the hand forward
DT = 0.01  # control step, s

# The demo world, metres: five spheres around the path and a bar under it (the Figs. 6-7
# field), a sphere rising through the workspace at 0.4 m/s, and a goal that slides for 1 s.
_SPHERES = ((0.552, 0.137, 0.378, 0.04), (0.419, 0.184, 0.326, 0.04),
            (0.440, 0.304, 0.408, 0.05), (0.351, 0.376, 0.361, 0.035),
            (0.312, 0.500, 0.437, 0.04))
_BAR = ((0.251, 0.173, 0.255), (0.508, 0.327, 0.255), 0.03)
_RISING = ((0.35, 0.30, 0.05), 0.04, (0.0, 0.0, 0.4))  # centre, radius, velocity m/s
_GOAL0, _GOAL_SHIFT, _GOAL_T = (0.20, 0.55, 0.45), (0.05, 0.05, 0.12), (0.3, 1.3)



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


def run(args) -> int:
    """`jaxdmp demo`: the headline job (argparse namespace: out, quick, no_html)."""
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


def interactive(args) -> int:
    """`jaxdmp interactive`: type goals, the arm goes there (argparse namespace)."""
    import numpy as np

    import jaxdmp
    from jaxdmp.control import ControlConfig

    arm = jaxdmp.kinova_gen3_arm(camera=False)  # the demo's arm (see `run`)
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


