"""The real-time Controller: one Gen3, 40 spheres, whole-arm avoidance, one step a call.

    python -m benchmarks.controller [--quick]

`jaxdmp.Controller.step` as a real-time loop calls it (the command's q_target fed back as
the next measured q; and with measured qd), NumPy in and out, float32, in two process
settings, each in a fresh subprocess (JAX reads the dispatch option when its backend starts):
`jaxdmp.synchronous_dispatch()` (called after building the arm) and JAX's default
asynchronous CPU dispatch. Variants: the default Controller (capsule kernels, the command with
the monitor's distances), `spheres=True` (point-segment kernels), and `spheres=True` without
the distances (`monitor_config=None`). Compile time (the first step) is reported apart; the
latency is the median and 90th percentile over consecutive steps. `Monitor.distances()` (the
monitoring step of benchmarks.table1) is timed in the same process as a yardstick of the
machine's speed at that moment (the CPUs are shared).

Goal (issue 17): step <= 100 us median with synchronous dispatch.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

GOAL_US = 100.0
Q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0], np.float32)
MODES = ("synchronous_dispatch()", "default")
VARIANTS = {
    "default (capsules, distances)": {},
    "spheres=True, distances": {"spheres": True},
    "spheres=True, no distances": {"spheres": True, "monitor_config": None},
}


def _worker(mode: str, quick: bool) -> dict:
    import jaxdmp

    arm = jaxdmp.kinova_gen3_arm()
    if mode == "synchronous_dispatch()":
        jaxdmp.synchronous_dispatch()  # after building the arm: allowed (no backend yet)
    from benchmarks import timing
    from benchmarks.table1 import spheres

    dmp = jaxdmp.dmp_params(dtype=np.float32)
    gains = jaxdmp.gains(dtype=np.float32)
    c, r = spheres(40, seed=40)
    x0 = np.asarray(arm.kinematics(Q0).ee_pose[:3, 3])
    goal = x0 + np.array([0.05, 0.2, -0.15], np.float32)
    mon = jaxdmp.Monitor(arm, capacity=64)
    for i in range(40):
        mon.add_sphere(c[i], r[i])
    mon.update_pose(Q0)

    def monitor_loop():
        mon.update_pose(Q0)
        res = mon.distances()
        np.asarray(res.obstacle_distance)
        np.asarray(res.self_distance)

    rows = []
    variants = dict(list(VARIANTS.items())[:1]) if quick else VARIANTS
    n, runs = (300, 2) if quick else (3000, 3)
    for name, kw in variants.items():
        ctl = jaxdmp.Controller(arm, dmp, gains, capacity=64, dt=0.01, **kw)
        for i in range(40):
            ctl.add_sphere(c[i], r[i])
        ctl.reset(Q0, goal)
        t0 = time.perf_counter()
        cmd = ctl.step(Q0)
        first = time.perf_counter() - t0
        state = {"q": Q0, "qd": np.zeros(7, np.float32)}

        def fed_back(ctl=ctl, state=state):  # the servo reached q_target; no qd
            state["q"] = ctl.step(state["q"]).q_target

        def measured(ctl=ctl, state=state):  # measured q, qd (the last target and rate)
            out = ctl.step(state["q"], state["qd"])
            state["q"], state["qd"] = out.q_target, out.qdot

        times = {}
        for label, call in (("fed back", fed_back), ("measured qd", measured)):
            ctl.reset(Q0, goal)
            state["q"] = Q0
            t = np.concatenate([timing.timed_calls(call, n, 0.0) for _ in range(runs)])
            times[label] = t
        yard = np.concatenate([timing.timed_calls(monitor_loop, n, 0.0) for _ in range(runs)])
        # The shared machine's speed swings: the step against the monitoring step, call by
        # call (a ratio that load hits alike; table1 has the monitoring step's own figures).
        mix = timing.interleaved({"step": fed_back, "monitor": monitor_loop}, n, 0.0)
        t = times["fed back"]
        rows.append({
            "process setting": mode, "variant": name,
            "median us": 1e6 * float(np.median(t)), "p90 us": 1e6 * float(np.percentile(t, 90)),
            "min us": 1e6 * float(np.min(t)),
            "measured qd median us": 1e6 * float(np.median(times["measured qd"])),
            "measured qd p90 us": 1e6 * float(np.percentile(times["measured qd"], 90)),
            "compile s": first - float(np.median(t)),
            "Monitor.distances median us": 1e6 * float(np.median(yard)),
            "step / Monitor.distances (interleaved)": float(np.median(mix["step"])
                                                            / np.median(mix["monitor"])),
            "compiles": ctl._fn._cache_size(),
            "steps": int(t.size), "clearance m": float(cmd.clearance),
            "load average": timing.load_average(),
        })
    return {"rows": rows}


def _run(mode: str, quick: bool) -> list[dict]:
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cmd = [sys.executable, "-m", "benchmarks.controller", "--worker", mode]
    if quick:
        cmd.append("--quick")
    stderr = ""
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, cwd=root)
        stderr = proc.stderr
        line = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")][-1]
        return json.loads(line)["rows"]
    except (subprocess.SubprocessError, IndexError, json.JSONDecodeError) as err:
        return [{"process setting": mode, "error": f"{err!r}: {stderr[-2000:]}"}]


def main(quick: bool = False) -> dict:
    from benchmarks import timing

    rows = []
    for mode in MODES:
        rows += _run(mode, quick)
    sync = next((r for r in rows if r.get("process setting") == MODES[0] and "median us" in r
                 and r["variant"] == next(iter(VARIANTS))), None)
    goal = {"target us": GOAL_US}
    if sync:
        goal["median us (synchronous_dispatch(), default variant)"] = sync["median us"]
        goal["met"] = sync["median us"] <= GOAL_US
    result = {"env": timing.environment(), "rows": rows, "goal_100us": goal}
    print(markdown(result))
    return result


COLUMNS = ["process setting", "variant", "median us", "p90 us", "measured qd median us",
           "measured qd p90 us", "compile s", "Monitor.distances median us",
           "step / Monitor.distances (interleaved)", "compiles"]


def markdown(res: dict) -> str:
    from benchmarks import timing

    out = ["### Controller.step: 1 Gen3, 40 spheres, whole-arm, float32 (fresh subprocess "
           "per process setting)", "", timing.table(res["rows"], COLUMNS), "",
           "fed back: q = the last q_target, qd None; measured qd: q and qd given. "
           "Monitor.distances: the monitoring step alone, same process (a yardstick of the "
           "shared machine's speed at that moment). compiles: signatures of the compiled "
           "step after every variant's loop (1 = none added).", ""]
    g = res["goal_100us"]
    out.append("Goal <= 100 us median with synchronous_dispatch(): " + ", ".join(
        f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}" for k, v in g.items()))
    return "\n".join(out)


if __name__ == "__main__":
    if "--worker" in sys.argv:
        print(json.dumps(_worker(sys.argv[sys.argv.index("--worker") + 1],
                                 "--quick" in sys.argv)))
    else:
        main(quick="--quick" in sys.argv)
