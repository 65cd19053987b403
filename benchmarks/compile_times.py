"""Compile time against run time: the first call of each entry point in a fresh process.

    python -m benchmarks.compile_times [--quick] [--only NAME ...]

Issue 19's workloads, each in its own subprocess (a fresh interpreter: nothing compiled yet,
JAX's persistent compilation cache off), float32, the library's defaults (the arm rollout's
controller is the safety layer): the arm rollout of 64 Gen3 scenes x 300 steps (forward, and
its gradient w.r.t. gamma), the point rollout (64 points x 300 steps), the monitor (one
Gen3, 40 spheres), `tune`'s first step (16 arm scenes x 100 steps) and the `Controller`'s
first step. Per workload: the first call (tracing + lowering + compilation + one run), the
lowering and the XLA compilation apart (`jit(f).lower(...).compile()` in the same process
before the call), and the steady-state run time (median of repeated calls). The goals are the
issue's (quiet machine).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

GOALS_S = {"arm forward": 5.0, "arm gradient": 20.0, "point rollout": 2.0, "monitor": 2.0,
           "tune first step": 25.0}


def _workload(name: str, quick: bool):
    """(function, args) of one workload; imports inside (the subprocess times them)."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxdmp
    from jaxdmp import scenarios

    f32 = jnp.float32
    steps = 30 if quick else 300
    if name in ("arm forward", "arm gradient"):
        arm = jaxdmp.kinova_gen3_arm()
        sc, _ = scenarios.arm_scenarios(arm, 64, seed=0, split="test", family="static",
                                        dtype=np.float32)
        dmp, g = jaxdmp.dmp_params(dtype=f32), jaxdmp.gains(dtype=f32)
        if name == "arm forward":
            return jax.jit(lambda g: jaxdmp.rollout(dmp, g, sc, steps, 0.01, arm=arm).q[-1]), (g,)

        def loss(gamma):
            tr = jaxdmp.rollout(dmp, dataclasses.replace(g, gamma=gamma), sc, steps, 0.01, arm=arm)
            return jnp.mean(jnp.sum((tr.x[-1] - sc.goal) ** 2, axis=-1))
        return jax.jit(jax.grad(loss)), (g.gamma,)
    if name == "point rollout":
        sc, _ = scenarios.point_scenarios(64, seed=0, split="test", dtype=np.float32)
        dmp, g = jaxdmp.dmp_params(dtype=f32), jaxdmp.gains(dtype=f32)
        return jax.jit(lambda g: jaxdmp.rollout(dmp, g, sc, steps, 0.01).x[-1]), (g,)
    if name == "monitor":
        arm = jaxdmp.kinova_gen3_arm()
        rng = np.random.default_rng(0)
        obs = jaxdmp.obstacles(jaxdmp.sphere(rng.uniform(-0.6, 0.6, (40, 3)).astype(np.float32),
                                             np.full(40, 0.05, np.float32)))
        q = np.zeros((1, 7), np.float32)
        return jax.jit(lambda q: jaxdmp.monitor(arm, q, obs).clearance), (q,)
    if name == "tune first step":
        arm = jaxdmp.kinova_gen3_arm()
        pool = scenarios.arm_scenarios(arm, 16, seed=0, split="train", dtype=np.float32)
        dmp = jaxdmp.dmp_params(dtype=f32)
        return (lambda: jaxdmp.tuning.tune(dmp, pool, 10 if quick else 100, 0.01, iterations=1,
                                           arm=arm, progress=False)), ()
    if name == "Controller step":
        arm = jaxdmp.kinova_gen3_arm()
        ctl = jaxdmp.Controller(arm, jaxdmp.dmp_params(dtype=f32), jaxdmp.gains(dtype=f32),
                                capacity=64, dt=0.01)
        q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0], np.float32)
        ctl.reset(q0, np.array([0.45, 0.15, 0.35], np.float32))
        return (lambda: ctl.step(q0)), ()
    raise ValueError(name)


def measure(name: str, quick: bool) -> dict:
    """In this (fresh) process: first call, lowering and compilation apart, steady state."""
    import jax
    import numpy as np

    t0 = time.perf_counter()
    fn, args = _workload(name, quick)
    setup = time.perf_counter() - t0
    row = {"workload": name, "setup s": setup}
    if hasattr(fn, "lower"):
        t = time.perf_counter()
        lowered = fn.lower(*args)
        row["lower s"] = time.perf_counter() - t
        t = time.perf_counter()
        lowered.compile()
        row["XLA compile s"] = time.perf_counter() - t
        jax.clear_caches()  # the first call below traces and compiles again, as a user's does
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    row["first call s"] = time.perf_counter() - t
    goal = GOALS_S.get(name)
    row["goal s"] = goal
    if name == "tune first step":
        # Each call of `tune` builds and compiles its step again (no steady state to subtract):
        # the goal is on the first call itself.
        row["met"] = bool(row["first call s"] <= goal)
        return row
    runs = []
    for _ in range(3 if name == "arm gradient" else 10):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t)
    row["run s"] = float(np.median(runs))
    row["first call - run s"] = row["first call s"] - row["run s"]
    row["met"] = None if goal is None else bool(row["first call - run s"] <= goal)
    return row


def main(quick: bool = False, only=None) -> dict:
    names = [n for n in ("arm forward", "arm gradient", "point rollout", "monitor",
                         "tune first step", "Controller step") if not only or n in only]
    env = dict(os.environ, JAX_ENABLE_COMPILATION_CACHE="false", JAX_PLATFORMS="cpu")
    env.pop("JAXDMP_CACHE_DIR", None)
    rows = []
    for name in names:
        cmd = [sys.executable, "-m", "benchmarks.compile_times", "--one", name]
        cmd += ["--quick"] if quick else []
        out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800)
        if out.returncode:
            rows.append({"workload": name, "error": out.stderr.strip().splitlines()[-1:]})
            continue
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(rows[-1], file=sys.stderr, flush=True)
    return {"rows": rows, "quick": quick}


def markdown(res: dict) -> str:
    from benchmarks import timing

    cols = ["workload", "first call s", "lower s", "XLA compile s", "run s",
            "first call - run s", "goal s", "met"]
    return "\n".join([
        "### First call in a fresh process (no persistent cache), float32", "",
        timing.table(res["rows"], cols), "",
        "first call: tracing, lowering, XLA compilation and one run; lower / XLA compile: "
        "the same function lowered and compiled apart first (then the caches cleared); "
        "run: the steady state (median). Goals (issue 19): arm rollout 64 x 300 forward "
        "<= 5 s, its gradient <= 20 s, point rollout <= 2 s, monitor <= 2 s, tune's first "
        "step <= 25 s (first call - run; for tune, whose every call compiles its step "
        "again, the first call). With `jaxdmp.enable_compilation_cache()` (the CLI's "
        "default) a second process compiles none of them."])


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--only", nargs="+", default=None)
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.one:
        print(json.dumps(measure(a.one, a.quick)))
    else:
        res = main(a.quick, a.only)
        print(markdown(res))
