"""Closed-loop rate with MuJoCo in the loop: one Gen3, `jaxdmp.Controller` + MuJoCo physics.

    python -m benchmarks.mujoco_loop [--quick]

Per control tick: read MuJoCo's q, qd; `Controller.step` (whole-arm avoidance, the default
ControlConfig, float32, capacity 16); MuJoCo Menagerie's Gen3 position servos (plus gravity
compensation) stepped at 2 ms for the tick (`jaxdmp.mujoco.closed_loop`). The loop runs free
(not paced): the achieved rate is what one CPU thread sustains, compared with the control
rate asked for. Seeded held-out scenes of the static family (obstacles on and near the path).
Each dispatch setting runs in its own process (JAX reads it at backend start):
`jaxdmp.synchronous_dispatch()` and JAX's default asynchronous CPU dispatch. Compile time
(the Controller's first step) is reported apart. Needs the `[mujoco]` extra and
../shared/reference/kinova_gen3_official/mjcf/scene.xml.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MJCF = ROOT.parent / "shared/reference/kinova_gen3_official/mjcf/scene.xml"
MODES = {"synchronous_dispatch()": {"JAX_CPU_ENABLE_ASYNC_DISPATCH": "false"},
         "default (async) dispatch": {}}
RATES = (100.0, 500.0)
COLUMNS = ["dispatch", "rate asked Hz", "substeps", "scenes", "ticks", "rate achieved Hz",
           "real-time factor", "controller step median us", "controller step p99 us",
           "physics median us", "ticks in contact", "min MuJoCo distance mm", "compile s"]


def _worker(quick: bool) -> list[dict]:
    import jax
    import numpy as np

    import jaxdmp
    from jaxdmp import mujoco as jm

    arm = jaxdmp.kinova_gen3_arm()
    n_scenes, ticks = (1, 100) if quick else (3, 500)
    sc, info = jaxdmp.scenarios.arm_scenarios(arm, 8, seed=0, split="test", family="static")
    picks = [i for i in range(8) if int(info.n_obstacles[i]) > 0][:n_scenes]
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    ctl = jaxdmp.Controller(arm, dmp, jaxdmp.gains(gamma=1000.0), capacity=16)
    q0 = np.asarray(sc.start[picks[0], 0], np.float32)
    t0 = time.perf_counter()
    ctl.reset(q0, np.asarray(sc.goal[picks[0], 0]))
    ctl.step(q0, np.zeros(7, np.float32), dt=0.01)
    compile_s = time.perf_counter() - t0
    rows = []
    for rate in RATES:
        runs = []
        for i in picks:
            s = jm.scene(arm, MJCF, jax.tree.map(lambda v, i=i: v[i], sc.obstacles))
            runs.append(jm.closed_loop(s, ctl, ticks, rate, q0=np.asarray(sc.start[i, 0]),
                                       goal=np.asarray(sc.goal[i, 0])))
        ctl_s = np.concatenate([r.controller_s for r in runs])
        rows.append({
            "rate asked Hz": rate, "substeps": runs[0].substeps, "scenes": len(runs),
            "ticks": ticks, "rate achieved Hz": float(np.median([r.rate_hz for r in runs])),
            "real-time factor": float(np.median([r.rate_hz for r in runs]) / rate),
            "controller step median us": float(np.median(ctl_s) * 1e6),
            "controller step p99 us": float(np.percentile(ctl_s, 99) * 1e6),
            "physics median us": float(np.median(np.concatenate([r.physics_s for r in runs]))
                                       * 1e6),
            "ticks in contact": int(sum(np.sum(r.contacts > 0) for r in runs)),
            "min MuJoCo distance mm": float(min(r.report.min_mujoco_distance for r in runs)
                                            * 1e3),
            "compile s": compile_s})
    return rows


def main(quick: bool = False) -> dict:
    if not MJCF.is_file():
        raise FileNotFoundError(f"MuJoCo Menagerie's Gen3 model not found at {MJCF}")
    rows = []
    for mode, env in MODES.items():
        cmd = [sys.executable, "-m", "benchmarks.mujoco_loop", "--worker"] + (
            ["--quick"] if quick else [])
        res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT,
                             env={**os.environ, **env}, timeout=3600)
        if res.returncode != 0:
            raise RuntimeError(f"{mode} worker failed: {res.stderr[-2000:]}")
        out = json.loads(res.stdout.strip().splitlines()[-1])
        rows += [{"dispatch": mode, **r} for r in out]
        print(f"{mode}: " + "; ".join(f"{r['rate asked Hz']:g} Hz asked -> "
                                      f"{r['rate achieved Hz']:.0f} Hz" for r in out),
              flush=True)
    return {"rows": rows}


def markdown(res: dict) -> str:
    from benchmarks import timing

    return "\n".join([
        "### Closed loop through MuJoCo: Gen3 Controller (whole arm, 16 slots) + Menagerie's "
        "Gen3 (position servos, 2 ms physics)", "", timing.table(res["rows"], COLUMNS), "",
        "rate achieved: free-running control ticks per second (controller step + physics + "
        "bookkeeping); real-time factor > 1: faster than the rate asked."])


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker:
        print(json.dumps(_worker(a.quick)))
    else:
        r = main(a.quick)
        print(markdown(r))
