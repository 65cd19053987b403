"""Table I of the seed, timed the same way: one Gen3 with 1 sphere, then 40, then 1024 x 64.

    python -m benchmarks.table1 [--quick]

The seed's operations (init arm and monitor; add a sphere; update pose; distance to obstacles;
distance between own links; the whole loop) through the stateful front `jaxdmp.Monitor` and
through jitted pure functions (the arm closed over, so its arrays are compile-time constants;
device-resident inputs; `block_until_ready`), then batched with `jaxdmp.monitor` for 1024
scenes of one arm and 64 obstacles. float32. Compile times are reported apart.

Goal (issue 4): one arm, 40 obstacles, the whole monitoring step (FK, link-obstacle, self)
<= 50 us per call (> 20 kHz; the seed: ~10 Hz). "whole loop" is what the seed's loop computes:
FK, per link the nearest obstacle's distance and both witness points, and the self-pair
distances and witness points (`Monitor.distances()`, 7 arrays); "whole loop + kinematics" also
returns the poses and Jacobians (the full `MonitorResult`, 18 arrays). The profile section
breaks the call down: the validation of the public function, NumPy against device inputs, the
arm as a jit argument against a constant, the number of outputs; process settings are
measured in subprocesses (XLA flags, `jaxdmp.synchronous_dispatch()`, one CPU).

Variants of one scene are timed interleaved, call by call (other processes load these CPUs),
and, in the process-settings section, also as a real-time loop runs: one call repeated;
medians are reported, minima kept in the JSON.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

# Seed Table I (C++, i5-7200U), seconds. The 40-obstacle loop rate is from the seed's text.
SEED_S = {
    "init arm and monitor": 1.03831e-3,
    "add a sphere": 2.76e-6,
    "update pose": 128.71e-6,
    "distance to obstacles": 260.22e-6,
    "distance between own links": 1.99209e-3,
    "whole loop": 4.7e-3,
}
SEED_LOOP_40_S = 0.1  # ~10 Hz at 40 obstacles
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
    for name in SEED_S:
        seed = SEED_S[name] if (n_obs == 1 or name not in ("whole loop", "distance to obstacles")
                                ) else None
        if name == "whole loop" and n_obs == 40:
            seed = SEED_LOOP_40_S
        row = {"scene": f"1 arm, {n_obs} sphere{'s' if n_obs > 1 else ''}", "operation": name,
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
        if quick and mode not in ("default", "synchronous_dispatch()",
                                  "synchronous_dispatch() + one CPU"):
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


def markdown(res: dict) -> str:
    from benchmarks import timing

    out = ["### Table I (seed) against jaxdmp, float32", "",
           timing.table(res["rows"], ["scene", "operation", "seed us", "front us", "pure us",
                                      "seed / front", "seed / pure", "front Hz", "pure Hz"]),
           "", "front: `jaxdmp.Monitor` methods (host state, NumPy in/out); pure: jitted "
           "function, arm closed over, device inputs, `block_until_ready`. 'update pose' pure = "
           "FK + world capsules (what the seed's update pose computes); front = host copy only.",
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
