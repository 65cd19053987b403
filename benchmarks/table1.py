"""Table I of the seed, timed the same way: one Gen3 with 1 sphere, then 40, then 1024 x 64.

    python -m benchmarks.table1 [--quick]

The seed's operations (init arm and monitor; add a sphere; update pose; distance to obstacles;
distance between own links; the whole loop) through the stateful front `jaxdmp.Monitor` and
through jitted pure functions (the arm closed over, so its arrays are compile-time constants;
device-resident inputs; `block_until_ready`), then batched with `jaxdmp.monitor` for 1024
scenes of one arm and 64 obstacles. float32. Compile times are reported apart.

Goal (issue 4): one arm, 40 obstacles, the whole monitoring step (FK, link-obstacle, self)
<= 50 us per call (> 20 kHz; the seed's Table I rows: 12.5 ms, 80 Hz). "whole loop" is what
the seed's loop computes: FK, per link the nearest obstacle's distance and both witness
points, and the self-pair distances and witness points (`Monitor.distances()`, 7 arrays);
"whole loop + kinematics" also returns the poses and Jacobians (the full `MonitorResult`, 18
arrays). The profile section breaks the call down: the validation of the public function,
NumPy against device inputs, the arm as a jit argument against a constant, the number of
outputs; process settings are measured in subprocesses (XLA flags,
`jaxdmp.synchronous_dispatch()`, one CPU).

Variants of one scene are timed interleaved, call by call (other processes load these CPUs),
and, in the process-settings section, also as a real-time loop runs: one call repeated;
medians are reported, minima kept in the JSON.

The seed's numbers are its Table I rows (one sphere; `jaxdmp.seed.SEED_TABLE_I_S`); its loop is
their sum, update pose + distance to obstacles + distance to own links (2.38 ms), and at 40
spheres the distance to obstacles is 40 x its one-sphere row, the linear law the paper states
(loop 12.5 ms; `jaxdmp.seed.seed_loop_s`). Each row names the figures it uses ("seed source").
The paper's text (4.7 ms, ~200 Hz; ~10 Hz at 40 obstacles) is quoted, not compared with.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from jaxdmp.seed import SEED_TABLE_I_ROWS, SEED_TABLE_I_S, SEED_TEXT, seed_loop_s

OPERATIONS = (*SEED_TABLE_I_S, "whole loop")  # the seed's five operations and their loop
GOAL_S = 50e-6
Q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0], np.float32)

# Subprocess modes: how a real-time process might be set up (see `_worker`).
MODES = {
    "default": {},
    "XLA_FLAGS single-thread eigen": {
        "env": {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"}},
    "synchronous_dispatch()": {"no_async": True},
    "one CPU (affinity)": {"one_cpu": True},
    "synchronous_dispatch() + one CPU": {"no_async": True, "one_cpu": True},
}


def spheres(n, seed=0, batch=()):
    """n spheres around the Gen3's workspace: centres (..., n, 3), radii (..., n), float32."""
    rng = np.random.default_rng(seed)
    c = rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.2], (*batch, n, 3)).astype(np.float32)
    r = rng.uniform(0.03, 0.1, (*batch, n)).astype(np.float32)
    return c, r


def seed_figure(name: str, n_obs: int):
    """(seed seconds, the paper's row name, which of its figures) of one operation at n_obs
    spheres: Table I rows; the distance to obstacles n_obs x its one-sphere row (the paper's
    linear law); the loop = update pose + distance to obstacles + distance to own links."""
    if name == "whole loop":
        return (seed_loop_s(n_obs), "(sum of three rows)",
                f"Table I: Update the arm position + {n_obs} x Distance to obstacle + "
                "Distance to self links" + (" (linear law)" if n_obs > 1 else ""))
    paper, t = SEED_TABLE_I_ROWS[name], SEED_TABLE_I_S[name]
    if name == "distance to obstacles" and n_obs > 1:
        return n_obs * t, paper, f"Table I row x {n_obs} (the paper's linear law)"
    return t, paper, "Table I row" + (" (1 object)" if name == "add a sphere" else "")


def _us(t):
    return 1e6 * float(np.median(t))


def _pure_functions(arm, jax, jnp):
    """Jitted pure functions of (q (..., 1, 7), obstacles, base) with the arm as a constant."""
    from jaxdmp.monitor import MonitorConfig, _monitor, monitor_distances

    cfg = MonitorConfig()
    no_self = MonitorConfig(self_collision=False)
    return {
        "update pose": jax.jit(lambda q, o, b: arm.kinematics(q, b).capsules),
        "distance to obstacles": jax.jit(
            lambda q, o, b: _monitor(arm, q, o, b, no_self).obstacle),
        "distance between own links": jax.jit(
            lambda q, o, b: _monitor(arm, q, o, b, cfg).self_collision),
        "whole loop": jax.jit(lambda q, o, b: monitor_distances(arm, q, o, b, cfg)),
        "whole loop + kinematics": jax.jit(lambda q, o, b: _monitor(arm, q, o, b, cfg)),
        "clearance only": jax.jit(lambda q, o, b: _monitor(arm, q, o, b, cfg).clearance),
    }


def _one_arm(n_obs, quick, jax, jnp, jaxdmp):
    """Seed operations for one arm and n_obs spheres: rows plus compile times."""
    from benchmarks import timing

    arm = jaxdmp.kinova_gen3_arm()
    c, r = spheres(n_obs, seed=n_obs)
    reps, mt = (50, 0.05) if quick else (400, 0.4)

    # Front.
    mon = jaxdmp.Monitor(arm, capacity=64)
    for i in range(n_obs):
        mon.add_sphere(c[i], r[i])
    mon.update_pose(Q0)
    t0 = time.perf_counter()
    mon.query()
    front_compile = time.perf_counter() - t0
    qs = Q0 + np.random.default_rng(1).normal(0, 0.1, (64, 7)).astype(np.float32)
    k = [0]

    def front_update():
        k[0] = (k[0] + 1) % 64
        mon.update_pose(qs[k[0]])

    def front_loop():
        front_update()
        res = mon.distances()
        np.asarray(res.obstacle_distance)
        np.asarray(res.self_distance)

    # add_sphere on a 64-slot monitor holding the scene; the slot is freed again untimed.
    added = jaxdmp.Monitor(arm, capacity=64)
    for i in range(n_obs):
        added.add_sphere(c[i], r[i])
    centre, rad = c[0], float(r[0])
    add_times = []
    for _ in range(60 if quick else 2000):
        t0 = time.perf_counter()
        h = added.add_sphere(centre, rad)
        add_times.append(time.perf_counter() - t0)
        added.remove(h)

    front = timing.interleaved({
        "init arm and monitor": lambda: jaxdmp.Monitor(jaxdmp.kinova_gen3_arm(), capacity=64),
        "update pose": front_update,
        "distance to obstacles": mon.distance_to_objects,
        "distance between own links": mon.distance_between_arm_links,
        "whole loop": front_loop,
    }, reps, mt)
    front["add a sphere"] = np.asarray(add_times)

    # Pure functions, device inputs.
    fns = _pure_functions(arm, jax, jnp)
    q = jnp.asarray(Q0[None])
    obs = jaxdmp.obstacles(jaxdmp.sphere(jnp.asarray(c), jnp.asarray(r)), capacity=64)
    base = jnp.asarray(np.asarray(arm.base, np.float32)[None])
    compile_s = {}
    for name, f in fns.items():
        t0 = time.perf_counter()
        jax.block_until_ready(f(q, obs, base))
        compile_s[name] = time.perf_counter() - t0
    pure = timing.interleaved(
        {name: (lambda f=f: jax.block_until_ready(f(q, obs, base))) for name, f in fns.items()},
        reps, mt)

    rows = []
    for name in OPERATIONS:
        seed, paper_row, source = seed_figure(name, n_obs)
        row = {"scene": f"1 arm, {n_obs} sphere{'s' if n_obs > 1 else ''}", "operation": name,
               "paper row": paper_row, "seed source": source,
               "seed us": seed * 1e6 if seed else None,
               "front us": _us(front[name]),
               "pure us": _us(pure[name]) if name in pure else None}
        if row["pure us"] and seed:
            row["seed / pure"] = seed * 1e6 / row["pure us"]
        if seed:
            row["seed / front"] = seed * 1e6 / row["front us"]
        if name == "whole loop":
            row["front Hz"] = 1e6 / row["front us"]
            row["pure Hz"] = 1e6 / row["pure us"]
        rows.append(row)
    for name in ("whole loop + kinematics", "clearance only"):
        rows.append({"scene": rows[0]["scene"], "operation": name,
                     "pure us": _us(pure[name]), "pure Hz": 1e6 / _us(pure[name])})
    mins = {f"pure {k}": 1e6 * float(np.min(v)) for k, v in pure.items()}
    mins.update({f"front {k}": 1e6 * float(np.min(v)) for k, v in front.items()})
    return rows, {"front first query s": front_compile, "pure compile s": compile_s,
                  "min us": mins}


def _batched(n_arms, n_obs, quick, jax, jnp, jaxdmp):
    """1024 scenes x (1 arm, 64 obstacles): the pure functions and the public `monitor`."""
    from benchmarks import timing

    arm = jaxdmp.kinova_gen3_arm()
    rng = np.random.default_rng(2)
    qn = (Q0 + rng.normal(0, 0.3, (n_arms, 1, 7))).astype(np.float32)
    c, r = spheres(n_obs, seed=3, batch=(n_arms,))
    q = jnp.asarray(qn)
    obs = jaxdmp.obstacles(jaxdmp.sphere(jnp.asarray(c), jnp.asarray(r)))
    obs_np = jaxdmp.obstacles(jaxdmp.sphere(c, r))
    base = jnp.asarray(np.broadcast_to(np.asarray(arm.base, np.float32), (n_arms, 1, 4, 4)))
    fns = _pure_functions(arm, jax, jnp)
    del fns["clearance only"]
    compile_s = {}
    for name, f in fns.items():
        t0 = time.perf_counter()
        jax.block_until_ready(f(q, obs, base))
        compile_s[name] = time.perf_counter() - t0
    calls = {name: (lambda f=f: jax.block_until_ready(f(q, obs, base))) for name, f in fns.items()}
    calls["public jaxdmp.monitor (NumPy in)"] = lambda: jax.block_until_ready(
        jaxdmp.monitor(arm, qn, obs_np))
    times = timing.interleaved(calls, 3 if quick else 15, 0.1 if quick else 1.0, 60.0)
    rows = []
    for name, t in times.items():
        ms = 1e3 * float(np.median(t))
        rows.append({"scene": f"{n_arms} arms x {n_obs} obstacles", "operation": name,
                     "ms per call": ms, "us per arm": 1e3 * ms / n_arms,
                     "arm-steps per s": n_arms / (ms * 1e-3),
                     "pairs per call": n_arms * arm.n_links * n_obs,
                     "ns per link-obstacle pair": 1e6 * ms / (n_arms * arm.n_links * n_obs)})
    return rows, {"compile s": compile_s}


def _profile(quick, jax, jnp, jaxdmp):
    """Where the time of one arm + 40 obstacles goes, in this process."""
    from benchmarks import timing
    from jaxdmp.monitor import MonitorConfig, _monitor, _monitor_jit

    arm = jaxdmp.kinova_gen3_arm()
    c, r = spheres(40, seed=40)
    cfg = MonitorConfig()
    obs_np = jaxdmp.obstacles(jaxdmp.sphere(c, r), capacity=64)
    obs_np = jaxdmp.Obstacles(jax.tree.map(np.asarray, obs_np.capsules),
                              np.asarray(obs_np.mask))
    obs = jax.tree.map(jnp.asarray, obs_np)
    qn = Q0[None]
    bn = np.asarray(arm.base, np.float32)[None]
    q, base = jnp.asarray(qn), jnp.asarray(bn)
    fns = _pure_functions(arm, jax, jnp)
    full, lean = fns["whole loop + kinematics"], fns["whole loop"]
    no_kin = jax.jit(lambda q, o, b: (lambda r: (r.obstacle, r.self_collision, r.clearance))(
        _monitor(arm, q, o, b, cfg)))
    dist = jax.jit(lambda q, o, b: (lambda r: (r.obstacle.separation.distance, r.obstacle.index,
                                               r.self_collision.distance, r.clearance))(
        _monitor(arm, q, o, b, cfg)))
    trivial = jax.jit(lambda q: q + 1)
    from jaxdmp.monitor import check_arm_inputs

    def validation_only():
        check_arm_inputs(arm, qn, None)
        jaxdmp.geometry.as_capsule(obs_np.capsules, "obstacles")

    calls = {
        "public jaxdmp.monitor, NumPy in (validation + arm as jit argument)":
            lambda: jax.block_until_ready(jaxdmp.monitor(arm, qn, obs_np, bn)),
        "validation alone (Python)": validation_only,
        "_monitor_jit(arm, ...), NumPy in": lambda: jax.block_until_ready(
            _monitor_jit(arm, qn, obs_np, bn, cfg)),
        "_monitor_jit(arm, ...), device in": lambda: jax.block_until_ready(
            _monitor_jit(arm, q, obs, base, cfg)),
        "arm constant, NumPy in, full result (18 arrays)": lambda: jax.block_until_ready(
            full(qn, obs_np, bn)),
        "arm constant, device in, full result (18 arrays)": lambda: jax.block_until_ready(
            full(q, obs, base)),
        "arm constant, device in, no kinematics (11 arrays)": lambda: jax.block_until_ready(
            no_kin(q, obs, base)),
        "arm constant, device in, distances + witness points (7 arrays: whole loop)":
            lambda: jax.block_until_ready(lean(q, obs, base)),
        "arm constant, device in, distances + index (4 arrays)":
            lambda: jax.block_until_ready(dist(q, obs, base)),
        "arm constant, device in, clearance only (1 array)": lambda: jax.block_until_ready(
            fns["clearance only"](q, obs, base)),
        "trivial jitted call (q + 1): dispatch floor": lambda: jax.block_until_ready(
            trivial(q)),
    }
    times = timing.interleaved(calls, 50 if quick else 300, 0.1 if quick else 1.0)
    rows = [{"variant": k, "median us": _us(v), "min us": 1e6 * float(np.min(v))}
            for k, v in times.items()]
    hlo = {}
    for name, f, args in [("arm constant, full", full, (q, obs, base)),
                          ("arm constant, lean", lean, (q, obs, base)),
                          ("arm as argument, full", jax.jit(_monitor, static_argnames="config"),
                           (arm, q, obs, base, cfg))]:
        kwargs = {"config": cfg} if name.startswith("arm as") else {}
        a = args[:-1] if kwargs else args
        text = f.lower(*a, **kwargs).compile().as_text()
        hlo[name] = timing.hlo_stats(text)
        hlo[name]["outputs"] = len(jax.tree.leaves(f(*a, **kwargs)))
    return rows, hlo


# ------------------------------------------------------------------ subprocess settings


def _worker(mode: str) -> dict:
    """Runs in a fresh process: a few key timings under one process setting."""
    spec = MODES[mode]
    if spec.get("one_cpu") and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    import jax
    import jax.numpy as jnp

    import jaxdmp

    if spec.get("no_async"):
        jaxdmp.synchronous_dispatch()
    from benchmarks import timing

    quick = "--quick" in sys.argv
    arm = jaxdmp.kinova_gen3_arm()
    c, r = spheres(40, seed=40)
    mon = jaxdmp.Monitor(arm, capacity=64)
    for i in range(40):
        mon.add_sphere(c[i], r[i])
    mon.update_pose(Q0)

    def front_loop():
        mon.update_pose(Q0)
        res = mon.distances()
        np.asarray(res.obstacle_distance)
        np.asarray(res.self_distance)

    fns = _pure_functions(arm, jax, jnp)
    q = jnp.asarray(Q0[None])
    obs = jaxdmp.obstacles(jaxdmp.sphere(jnp.asarray(c), jnp.asarray(r)), capacity=64)
    base = jnp.asarray(np.asarray(arm.base, np.float32)[None])
    calls = {"front whole loop": front_loop}
    for name in ("whole loop", "whole loop + kinematics", "clearance only"):
        calls[f"pure {name}"] = lambda f=fns[name]: jax.block_until_ready(f(q, obs, base))
    times = timing.interleaved(calls, 50 if quick else 300, 0.1 if quick else 1.0)
    out = {k: _us(v) for k, v in times.items()}
    # A real-time loop repeats one call: timed so, in runs of consecutive calls (the
    # interleaved figures above alternate four different calls, which costs each of them
    # its warm caches and predictors).
    for name in ("front whole loop", "pure whole loop"):
        runs = [timing.timed_calls(calls[name], 200 if quick else 2000, 0.05 if quick else 0.3)
                for _ in range(3)]
        out[f"{name}, repeated"] = _us(np.concatenate(runs))
    # Throughput side of the same setting: the batched monitor, 1024 x 64.
    nb = 64 if quick else 1024
    qb = jnp.asarray((Q0 + np.random.default_rng(2).normal(0, 0.3, (nb, 1, 7))).astype(
        np.float32))
    cb, rb = spheres(64, seed=3, batch=(nb,))
    ob = jaxdmp.obstacles(jaxdmp.sphere(jnp.asarray(cb), jnp.asarray(rb)))
    f = fns["whole loop"]
    tb = timing.interleaved({"b": lambda: jax.block_until_ready(f(qb, ob, None))},
                            3 if quick else 10, 0.1 if quick else 0.5)
    out[f"pure whole loop {nb} x 64 (ms)"] = 1e3 * float(np.median(tb["b"]))
    out["cpu_affinity"] = len(os.sched_getaffinity(0))
    return out


def _run_modes(quick: bool) -> list[dict]:
    rows = []
    for mode, spec in MODES.items():
        if quick and mode != "synchronous_dispatch()":  # a smoke run: one subprocess
            continue
        env = dict(os.environ)
        env.update(spec.get("env", {}))
        cmd = [sys.executable, "-m", "benchmarks.table1", "--worker", mode]
        if quick:
            cmd.append("--quick")
        try:
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600,
                                  cwd=os.path.dirname(os.path.dirname(os.path.abspath(
                                      __file__))))
            line = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")][-1]
            rows.append({"process setting": mode, **json.loads(line)})
        except (subprocess.SubprocessError, IndexError, json.JSONDecodeError) as err:
            rows.append({"process setting": mode, "error": repr(err)[:200]})
    return rows


# --------------------------------------------------------------------------- main


def main(quick: bool = False, modes: bool = True) -> dict:
    import jax
    import jax.numpy as jnp

    import jaxdmp
    from benchmarks import timing

    rows, extra = [], {}
    for n in (1, 40):
        r, e = _one_arm(n, quick, jax, jnp, jaxdmp)
        rows += r
        extra[f"1 arm, {n} obstacles"] = e
    nb = 64 if quick else 1024
    brows, bextra = _batched(nb, 64, quick, jax, jnp, jaxdmp)
    extra[f"{nb} x 64"] = bextra
    prof, hlo = _profile(quick, jax, jnp, jaxdmp)
    mode_rows = _run_modes(quick) if modes else []
    loop40 = next(r for r in rows if r["scene"] == "1 arm, 40 spheres"
                  and r["operation"] == "whole loop")
    full40 = next(r for r in rows if r["scene"] == "1 arm, 40 spheres"
                  and r["operation"] == "whole loop + kinematics")
    target = GOAL_S * 1e6
    goal = {
        "target us": target,
        "pure whole loop us (default process)": loop40["pure us"],
        "front whole loop us (default process)": loop40["front us"],
        "pure whole loop + kinematics us (default process)": full40["pure us"],
        "met (default process)": loop40["pure us"] <= target,
    }
    for mode in ("synchronous_dispatch()", "synchronous_dispatch() + one CPU"):
        m = next((m for m in mode_rows if m["process setting"] == mode
                  and "pure whole loop, repeated" in m), None)
        if m:
            for name in ("pure whole loop", "front whole loop"):
                goal[f"{name}, repeated, us ({mode})"] = m[f"{name}, repeated"]
                goal[f"met ({name}, repeated, {mode})"] = m[f"{name}, repeated"] <= target
    result = {"env": timing.environment(), "rows": rows, "batched": brows, "profile": prof,
              "hlo": hlo, "process_settings": mode_rows, "goal_50us": goal, "extra": extra}
    print(markdown(result))
    return result


def seed_notes() -> list[str]:
    """The seed's figures as used here: the arithmetic of its loop and its text, quoted."""
    t = {k: 1e3 * v for k, v in SEED_TABLE_I_S.items()}  # ms
    up, obs, own = t["update pose"], t["distance to obstacles"], t["distance between own links"]
    return [
        "Seed figures: its Table I rows (C++ on an Intel Core i5-7200U, the mean of 100 calls "
        "with one sphere). Its loop (the operations that \"run every loop\", Sec. V.A) from "
        f"those rows: 1 sphere {up:.5f} + {obs:.5f} + {own:.5f} = {1e3 * seed_loop_s(1):.3f} "
        f"ms ({1 / seed_loop_s(1):.0f} Hz); 40 spheres by the linear law the paper states, "
        f"{up:.5f} + 40 x {obs:.5f} + {own:.5f} = {1e3 * seed_loop_s(40):.2f} ms "
        f"({1 / seed_loop_s(40):.0f} Hz).",
        "",
        f"The paper's text, quoted (not a measurement, and not what its rows add up to): "
        f"\"{SEED_TEXT['loop']}\" (its rows: {1e3 * seed_loop_s(1):.2f} ms); "
        f"\"{SEED_TEXT['40 obstacles']}\" (~100 ms; its rows and law: "
        f"{1e3 * seed_loop_s(40):.1f} ms).",
    ]


def markdown(res: dict) -> str:
    from benchmarks import timing

    out = ["### Table I (seed) against jaxdmp, float32 (medians)", "",
           timing.table(res["rows"], ["scene", "operation", "paper row", "seed us", "front us",
                                      "pure us", "seed / front", "seed / pure", "front Hz",
                                      "pure Hz", "seed source"]),
           "", "front: `jaxdmp.Monitor` methods (host state, NumPy in/out); pure: jitted "
           "function, arm closed over, device inputs, `block_until_ready`. 'update pose' pure = "
           "FK + world capsules (what the seed's update pose computes); front = host copy only. "
           "This process runs JAX's default asynchronous dispatch (see the process settings "
           "below for `synchronous_dispatch()`).", "", *seed_notes(), "",
           "", "### Batched", "",
           timing.table(res["batched"], ["scene", "operation", "ms per call", "us per arm",
                                         "arm-steps per s", "ns per link-obstacle pair"]),
           "", "### Profile: 1 arm, 40 obstacles (interleaved, same process)", "",
           timing.table(res["profile"], ["variant", "median us", "min us"]), ""]
    hrows = [{"function": k, **v} for k, v in res["hlo"].items()]
    out += [timing.table(hrows, ["function", "outputs", "entry_fusions", "entry_dots",
                                 "while_loops", "all_fusions"]), ""]
    if res["process_settings"]:
        cols = ["process setting", "cpu_affinity", "front whole loop", "pure whole loop",
                "pure whole loop + kinematics", "pure clearance only",
                "front whole loop, repeated", "pure whole loop, repeated"]
        extra = [k for k in res["process_settings"][0] if k.endswith("(ms)")]
        out += ["### Process settings (fresh subprocess each; us, batched in ms)", "",
                timing.table(res["process_settings"], cols + extra), ""]
    g = res["goal_50us"]
    out += ["Goal, 1 arm + 40 obstacles <= 50 us: " + ", ".join(
        f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}" for k, v in g.items())]
    return "\n".join(out)


if __name__ == "__main__":
    if "--worker" in sys.argv:
        print(json.dumps(_worker(sys.argv[sys.argv.index("--worker") + 1])))
    else:
        res = main(quick="--quick" in sys.argv)
        if "--json" in sys.argv:
            print(json.dumps(res, indent=2, default=str))
