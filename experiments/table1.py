"""Table I: collision monitoring timings (init arm + monitor, add a sphere, update the pose,
distance to obstacles, distance between own links, the whole loop) next to the seed's C++.

A thin wrapper: the measurement lives in `benchmarks/table1.py` (`main(quick)`), shared with
the benchmark suite; this script gives it the experiments' command line and writes
table1.json, table1.md and a bar chart of the single-arm rows.

The headline table ("table_i" in the JSON, first in table1.md) puts the paper's five
operations beside ours on its workload (one Gen3, one sphere), then the loop with 40 spheres.
Every seed figure is a Table I row or a sum of rows, and each row says which: the loop is
update pose + distance to obstacles + distance to own links (2.38 ms), at 40 spheres with the
distance to obstacles 40 times its row, the linear law the paper states (12.5 ms). The paper's
text (4.7 ms, ~200 Hz; ~10 Hz at 40 obstacles) is quoted, not used as a measurement. Medians
over many calls (the machine is shared); minima are in the JSON.
"""

from __future__ import annotations

import os
import time

import numpy as np

from experiments._common import figure, parse_args, report
from jaxdmp.seed import SEED_TABLE_I_S, SEED_TEXT, seed_loop_s

HEADLINE = (("1 arm, 1 sphere", (*SEED_TABLE_I_S, "whole loop")),
            ("1 arm, 40 spheres", ("distance to obstacles", "whole loop")))
COLUMNS = ("scene", "operation", "paper row", "seed us", "front us", "pure us", "seed / front",
           "seed / pure", "seed source")


def main(argv=None) -> dict:
    args = parse_args("table1", __doc__, argv)
    started = time.perf_counter()
    try:
        from benchmarks import table1
    except ImportError as err:
        raise SystemExit(f"experiments.table1: benchmarks/table1.py is not importable ({err}); "
                         "run from the repository root") from err
    res = table1.main(quick=args.quick)
    headline = table_i(res["rows"])
    realtime = realtime_row(res.get("process_settings", []))
    if realtime:
        headline.append(realtime)
    seed = {"table_i_s": SEED_TABLE_I_S,
            "loop_1_sphere_ms": 1e3 * seed_loop_s(1), "loop_40_spheres_ms": 1e3 * seed_loop_s(40),
            "loop": "update pose + n x distance to obstacles + distance to own links (Table I "
                    "rows; the distance to obstacles linear in n, as the paper states)",
            "text_quoted_not_measured": SEED_TEXT}
    figures = []
    for scene in ("1 arm, 1 sphere", "1 arm, 40 spheres"):
        rows = [r for r in res.get("rows", []) if r.get("scene") == scene]
        if rows:
            name = "table1_" + scene.replace("1 arm, ", "").replace(" ", "_") + ".png"
            figures.append(os.path.join(args.out, name))
            _bars(rows, scene, figures[-1])
    with open(os.path.join(args.out, "table1.md"), "w", encoding="utf-8") as f:
        f.write(markdown(headline, res, table1) + "\n")
    data = {"quick": args.quick,
            "timing": "medians over many calls, interleaved (shared, noisy CPUs); minima under "
                      "benchmark.extra; compile times apart",
            "table_i": headline, "seed": seed, "benchmark": res}
    return report("table1", args.out, data, figures, started)


def table_i(rows: list[dict]) -> list[dict]:
    """The headline rows: the paper's five operations and the loop at 1 sphere, the distance
    to obstacles and the loop at 40 (each with the seed figure it uses)."""
    out = []
    for scene, ops in HEADLINE:
        by_op = {r["operation"]: r for r in rows if r.get("scene") == scene}
        out += [{k: by_op[op].get(k) for k in COLUMNS} for op in ops if op in by_op]
    return out


def realtime_row(settings: list[dict]) -> dict | None:
    """The 40-sphere loop as a real-time process runs it: `synchronous_dispatch()`, one call
    repeated (the benchmark's process-settings worker), against the same seed figure."""
    from benchmarks.table1 import seed_figure

    m = next((m for m in settings if m.get("process setting") == "synchronous_dispatch()"
              and "pure whole loop, repeated" in m), None)
    if m is None:
        return None
    seed, paper_row, source = seed_figure("whole loop", 40)
    front, pure = m["front whole loop, repeated"], m["pure whole loop, repeated"]
    return {"scene": "1 arm, 40 spheres", "paper row": paper_row, "seed source": source,
            "operation": "whole loop, synchronous_dispatch(), repeated calls",
            "seed us": 1e6 * seed, "front us": front, "pure us": pure,
            "seed / front": 1e6 * seed / front, "seed / pure": 1e6 * seed / pure}


def markdown(headline: list[dict], res: dict, table1) -> str:
    from benchmarks import timing

    return "\n".join([
        "## Table I: the seed's operations beside jaxdmp (one Gen3, float32, medians)", "",
        timing.table([{k: "-" if v is None else v for k, v in r.items()} for r in headline],
                     list(COLUMNS)), "",
        "seed: the paper's Table I (its C++ on an i5-7200U); front: `jaxdmp.Monitor` (NumPy in "
        "and out); pure: the jitted function, device inputs, `block_until_ready`; ratios > 1: "
        "jaxdmp is faster. The front's 'distance to obstacles' and 'distance between own "
        "links' each run its one distances kernel (both at once). All rows but the last run in "
        "this process with JAX's default asynchronous dispatch (a thread hand-off per call); "
        "the last is the loop in a fresh process with `jaxdmp.synchronous_dispatch()`, one "
        "call repeated, as a real-time loop runs it.", "",
        *table1.seed_notes(), "", table1.markdown(res)])


def _bars(rows, scene, path):
    cols = (("seed us", "seed: Table I rows (C++, i5-7200U)", "0.6"),
            ("front us", "jaxdmp.Monitor", "C0"), ("pure us", "jitted kernel", "C2"))
    fig = figure((9.5, 4.5))
    ax = fig.add_subplot()
    xs = np.arange(len(rows))
    for k, (key, label, color) in enumerate(cols):
        vals = np.array([r.get(key) if isinstance(r.get(key), (int, float)) else np.nan
                         for r in rows], float)
        ax.bar(xs + (k - 1) * 0.27, vals, 0.27, color=color, label=label)
    ax.set_yscale("log")
    ax.set_xticks(xs, [r["operation"] for r in rows], rotation=25, ha="right")
    ax.set_ylabel("time per call [µs]")
    ax.set_title(f"Table I: collision monitoring, {scene} (float32, this machine's CPU)")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.savefig(path, dpi=150)


if __name__ == "__main__":
    main()
