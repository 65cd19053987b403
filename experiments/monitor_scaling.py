"""One Gen3's monitoring step against the obstacle count, beside the seed's linear law.

The step is the loop `benchmarks/table1.py` times ("whole loop", `Monitor.distances()`): FK,
per link the nearest obstacle's signed distance and witness points, the self-pair distances
and witness points, and the clearance, for ONE arm and n spheres, n = 1, 4, 16, ..., 4096
(each count its own capacity: no padding). Two callers of the same compiled kernel, timed
interleaved call by call:
- "jitted": the kernel on device-resident inputs, `block_until_ready`;
- "Monitor": the stateful front, `update_pose(q)` (a new pose each call) + `distances()` with
  the distances copied to NumPy (what a control loop does).
One warm-up call each; the first call (compilation) is reported apart. Each dispatch setting
runs in a fresh subprocess (JAX reads it once, at backend start): `synchronous_dispatch()`
(inline, what a real-time loop should use) and JAX's default asynchronous dispatch (a thread
hand-off per call). The machine is shared and noisy: each count and caller is timed in blocks
of consecutive calls (as a loop repeats one call), the blocks round robin over 10 rounds so
that the drifting load hits all counts alike; medians over 1000 calls each (--quick: 3 x 20),
quartiles and minima in the JSON.

The seed's law: its Table I rows (C++, i5-7200U, one sphere) with the distance to obstacles
linear in the count, as the paper states: t(n) = 0.12871 + n x 0.26022 + 1.99209 ms
(`jaxdmp.seed.seed_loop_s`; 2.38 ms at 1, 12.5 ms at 40). Reported: the ratio seed / ours per
count, a least-squares line t = a + b n over the largest counts (ours per obstacle against the
seed's 260 us), where ours is still launch-bound (within 1.5x of its 1-obstacle time), and
the count where ours crosses 1 ms (interpolated between measured counts, or extrapolated on
that line, marked so). --quick: counts 1, 64, 1024 and the synchronous setting only.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

import jaxdmp
from experiments._common import figure, parse_args, report
from jaxdmp.seed import SEED_TABLE_I_S, SEED_TEXT, seed_loop_s

COUNTS = (1, 4, 16, 64, 256, 1024, 4096)
QUICK_COUNTS = (1, 64, 1024)
MODES = {"synchronous_dispatch()": True, "default (asynchronous) dispatch": False}
CALLERS = ("jitted", "Monitor")
FLAT = 1.5  # "launch-bound": within this factor of the 1-obstacle time
FIT_FROM = 256  # the line is fitted over counts >= this (throughput-bound); else the last 3
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def measure(counts, quick: bool, synchronous: bool) -> dict:
    """Runs in a fresh process: per count, the two callers' wall times (us) and first calls."""
    arm = jaxdmp.kinova_gen3_arm()
    if synchronous:
        jaxdmp.synchronous_dispatch()  # before the first JAX array of this process
    import jax
    import jax.numpy as jnp

    from benchmarks import timing
    from benchmarks.table1 import Q0, spheres

    rounds, block = (3, 20) if quick else (10, 100)
    qs = Q0 + np.random.default_rng(1).normal(0, 0.1, (64, 7)).astype(np.float32)
    q = jnp.asarray(Q0[None])
    calls, first = {}, {}
    for n in counts:
        c, r = spheres(n, seed=n)
        mon = jaxdmp.Monitor(arm, capacity=n)
        mon.add_obstacles(jaxdmp.obstacles(jaxdmp.sphere(c, r)))
        mon.update_pose(Q0)
        t0 = time.perf_counter()
        np.asarray(mon.distances().obstacle_distance)
        first[n] = time.perf_counter() - t0
        # The front's own compiled kernel on device inputs: "jitted" and "Monitor" differ only
        # in the host work around the call.
        kernel = mon._distances_fn
        obs, base = mon._device_state()
        k = [0]

        def front(mon=mon, k=k):
            k[0] = (k[0] + 1) % len(qs)
            mon.update_pose(qs[k[0]])
            res = mon.distances()
            np.asarray(res.obstacle_distance)
            np.asarray(res.self_distance)

        calls[(n, "jitted")] = lambda kernel=kernel, obs=obs, base=base: jax.block_until_ready(
            kernel(q, obs, base))
        calls[(n, "Monitor")] = front
    # A real-time loop repeats one call (warm caches and predictors), so each (count, caller)
    # is timed as a block of consecutive calls; the blocks go round robin over several rounds,
    # so that the load of the other processes on these shared CPUs, which drifts over
    # seconds, hits all counts alike. timed_calls' warm-up call opens each block untimed.
    times = {key: [] for key in calls}
    for _ in range(rounds):
        for key, call in calls.items():
            times[key].append(timing.timed_calls(call, block, 0.0))
    times = {key: np.concatenate(t) for key, t in times.items()}
    rows = []
    for n in counts:
        row = {"obstacles": n, "first call s": first[n]}
        for name in CALLERS:
            us = 1e6 * times[(n, name)]
            row[name] = {"median us": float(np.median(us)), "q25 us": float(np.percentile(us, 25)),
                         "q75 us": float(np.percentile(us, 75)), "min us": float(us.min()),
                         "calls": int(us.size)}
        rows.append(row)
    env = timing.environment()
    return {"rows": rows, "async_dispatch": env["jax_cpu_async_dispatch"],
            "load_average": env["load_average"]}


def _run(counts, quick, synchronous) -> dict:
    """`measure` in a fresh subprocess (the dispatch setting is per process)."""
    code = ("import json; from experiments.monitor_scaling import measure; "
            f"print('RESULT' + json.dumps(measure({tuple(counts)!r}, {quick!r}, "
            f"{synchronous!r})))")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [ROOT, *filter(None, [os.environ.get("PYTHONPATH")])])}
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=1800)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")]
    if proc.returncode or not lines:
        raise RuntimeError(f"monitor_scaling worker failed ({proc.returncode}):\n"
                           f"{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT"):])


def line_fit(n, us) -> dict:
    """t = a + b n (least squares) over counts >= FIT_FROM (at least the three largest)."""
    n, us = np.asarray(n, np.float64), np.asarray(us, np.float64)
    keep = n >= FIT_FROM
    if keep.sum() < 3:
        keep = np.isin(np.arange(n.size), np.argsort(n)[-3:])
    A = np.stack([np.ones(keep.sum()), n[keep]], axis=1)
    (a, b), *_ = np.linalg.lstsq(A, us[keep], rcond=None)
    pred = a + b * n[keep]
    ss = np.sum((us[keep] - us[keep].mean()) ** 2)
    return {"intercept us": float(a), "us per obstacle": float(b),
            "R^2": float(1.0 - np.sum((us[keep] - pred) ** 2) / ss) if ss > 0 else None,
            "counts fitted": [int(v) for v in n[keep]]}


def crossing(n, us, fit, level_us: float = 1000.0) -> dict:
    """The count where the time reaches `level_us`: log-log interpolation between the measured
    counts that bracket it, else extrapolated on the fitted line (None when it never does)."""
    n, us = np.asarray(n, np.float64), np.asarray(us, np.float64)
    above = np.flatnonzero(us >= level_us)
    if above.size and above[0] == 0:
        return {"obstacles": float(n[0]), "how": "at or above already at the smallest count"}
    if above.size:
        i = above[0]
        w = np.log(level_us / us[i - 1]) / np.log(us[i] / us[i - 1])
        return {"obstacles": float(np.exp(np.log(n[i - 1]) + w * np.log(n[i] / n[i - 1]))),
                "how": "interpolated between measured counts (log-log)"}
    a, b = fit["intercept us"], fit["us per obstacle"]
    if b * n.max() <= 1e-9 * abs(a):  # flat to rounding (or falling)
        return {"obstacles": None, "how": "the fitted line does not grow"}
    return {"obstacles": float((level_us - a) / b),
            "how": f"extrapolated on the line fitted over {fit['counts fitted']}"}


def analyse(counts, results: dict) -> dict:
    """Per setting and caller: medians, the seed's law, the ratio, the fit, the crossings."""
    seed_us = [1e6 * seed_loop_s(n) for n in counts]
    out = {}
    for mode, res in results.items():
        for caller in CALLERS:
            med = [r[caller]["median us"] for r in res["rows"]]
            fit = line_fit(counts, med)
            flat = [n for n, t in zip(counts, med) if t <= FLAT * med[0]]
            out[f"{caller}, {mode}"] = {
                "median us": med,
                "q25 us": [r[caller]["q25 us"] for r in res["rows"]],
                "q75 us": [r[caller]["q75 us"] for r in res["rows"]],
                "min us": [r[caller]["min us"] for r in res["rows"]],
                "calls": [r[caller]["calls"] for r in res["rows"]],
                "seed law / ours": [s / t for s, t in zip(seed_us, med)],
                "fit": fit,
                "seed per obstacle / ours": 1e6 * SEED_TABLE_I_S["distance to obstacles"]
                / fit["us per obstacle"] if fit["us per obstacle"] > 0 else None,
                "launch-bound up to (obstacles)": max(flat),
                "crosses 1 ms": crossing(counts, med, fit),
                "first call s (compile, one kernel for both callers)": [
                    r["first call s"] for r in res["rows"]],
            }
    return out


def plot(counts, series: dict, path: str) -> str:
    """Time per step (left) and the seed's law / ours (right), log-log, one arm."""
    n = np.asarray(counts, np.float64)
    fine = np.geomspace(1, max(counts), 200)
    seed_fine = 1e6 * np.array([seed_loop_s(v) for v in fine])
    fig = figure((11.0, 5.8))
    ax, axr = fig.subplots(1, 2)
    ax.plot(fine, seed_fine, color="0.35", lw=2.0, ls="--",
            label="seed: Table I rows, linear law\n0.129 + n x 0.260 + 1.992 ms")
    ax.scatter([1, 40], [4.7e3, 1e5], marker="D", s=45, facecolor="none", edgecolor="k",
               zorder=4, label="seed's text (not a measurement):\n"
                               "'4.7 ms' (1 obstacle), '~10 Hz' (40)")
    ax.axhline(1e3, color="0.6", lw=0.8, ls=":")
    ax.text(1.1, 1.1e3, "1 ms", fontsize=8, color="0.4", va="bottom")
    styles = {"jitted": ("o", "-"), "Monitor": ("s", "-.")}
    for i, (name, s) in enumerate(series.items()):
        caller = name.split(",")[0]
        marker, ls = styles[caller]
        sync = "synchronous_dispatch()" in name  # async: hollow markers
        color = f"C{i}"
        med = np.asarray(s["median us"])
        # Offsets of a few percent in x keep the four curves' markers apart where they meet.
        x = n * (1.0 + 0.06 * (i - 1.5))
        ax.errorbar(x, med, yerr=[med - np.asarray(s["q25 us"]), np.asarray(s["q75 us"]) - med],
                    marker=marker, ls=ls, color=color, ms=5, capsize=2,
                    mfc=color if sync else "white", label=f"ours: {name}")
        axr.plot(x, s["seed law / ours"], marker=marker, ls=ls, color=color, ms=5,
                 mfc=color if sync else "white", label=f"{name}")
    for a in (ax, axr):
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xlabel("obstacles (spheres), one Gen3 arm (our markers offset a few % in x)")
        a.grid(True, which="both", alpha=0.3)
    ax.set_ylabel("time per monitoring step [µs] (median, quartile bars)")
    ax.set_title("One arm: the whole monitoring step vs obstacle count")
    axr.axhline(1.0, color="0.6", lw=0.8, ls=":")
    axr.set_ylabel("seed's law / ours (> 1: ours faster)")
    axr.set_title("Speed-up over the seed's Table I law, same workload")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2,
              frameon=False)
    axr.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2,
               frameon=False)
    fig.savefig(path, dpi=150)
    return path


def main(argv=None) -> dict:
    args = parse_args("monitor_scaling", __doc__, argv)
    started = time.perf_counter()
    from benchmarks.timing import commit

    counts = QUICK_COUNTS if args.quick else COUNTS
    modes = {k: v for k, v in MODES.items() if v or not args.quick}
    results = {mode: _run(counts, args.quick, sync) for mode, sync in modes.items()}
    for mode, sync in modes.items():
        if results[mode]["async_dispatch"] == sync:  # the worker did not get the setting
            raise RuntimeError(f"monitor_scaling: {mode}: the worker ran with async dispatch "
                               f"{results[mode]['async_dispatch']}")
    series = analyse(counts, results)
    fig = plot(counts, series, os.path.join(args.out, "monitor_scaling.png"))
    seed_us = [1e6 * seed_loop_s(n) for n in counts]
    data = {
        "commit": commit(), "version": jaxdmp.__version__, "quick": args.quick,
        "setting": {"arm": "one Kinova Gen3 (8 link capsules, 21 self pairs), float32, CPU",
                    "step": "Monitor.distances(): FK, nearest obstacle per link with witness "
                            "points, self pairs with witness points, clearance",
                    "obstacles": "random spheres (r 3-10 cm) in the workspace, capacity = count",
                    "timing": "medians over many interleaved calls (shared, noisy CPUs), "
                              "quartiles and minima kept; first call (compile) apart",
                    "load_average": {m: r["load_average"] for m, r in results.items()}},
        "obstacles": list(counts),
        "seed": {"law": "0.12871 + n x 0.26022 + 1.99209 ms (Table I: update pose + n x "
                        "distance to obstacle + distance to self links; linear in n as the "
                        "paper states)", "law us": seed_us,
                 "per obstacle us": 1e6 * SEED_TABLE_I_S["distance to obstacles"],
                 "at 0 obstacles us": 1e6 * seed_loop_s(0),
                 "crosses 1 ms": "never: its loop is 2.12 ms with no obstacle",
                 "text_quoted_not_measured": SEED_TEXT},
        "series": series,
    }
    return report("monitor_scaling", args.out, data, [fig], started)


if __name__ == "__main__":
    main()
