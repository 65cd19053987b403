"""Table I: collision monitoring timings (init arm + monitor, add a sphere, update the pose,
distance to obstacles, distance between own links, the whole loop) next to the seed's C++.

A thin wrapper: the measurement lives in `benchmarks/table1.py` (`main(quick)`), shared with
the benchmark suite; this script gives it the experiments' command line and writes
table1.json, table1.md and a bar chart of the single-arm rows.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from experiments._common import figure, parse_args, provenance


def main(argv=None) -> dict:
    args = parse_args("table1", __doc__, argv)
    started = time.perf_counter()
    try:
        from benchmarks import table1
    except ImportError as err:
        raise SystemExit(f"experiments.table1: benchmarks/table1.py is not importable ({err}); "
                         "run from the repository root") from err
    res = {"experiment": "table1", **provenance(), **table1.main(quick=args.quick)}
    res["wall_s"] = time.perf_counter() - started
    with open(os.path.join(args.out, "table1.json"), "w", encoding="utf-8") as f:
        json.dump(res, f, indent=2, default=str)
    with open(os.path.join(args.out, "table1.md"), "w", encoding="utf-8") as f:
        f.write(table1.markdown(res) + "\n")
    for scene in ("1 arm, 1 sphere", "1 arm, 40 spheres"):
        rows = [r for r in res.get("rows", []) if r.get("scene") == scene]
        if rows:
            name = "table1_" + scene.replace("1 arm, ", "").replace(" ", "_") + ".png"
            _bars(rows, scene, os.path.join(args.out, name))
    return res


def _bars(rows, scene, path):
    cols = (("seed us", "seed (C++, i5-7200U)", "0.6"), ("front us", "jaxdmp.Monitor", "C0"),
            ("pure us", "jitted kernel", "C2"))
    fig = figure((8.0, 4.5))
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
    ax.legend(fontsize=8, loc="upper right")
    fig.savefig(path, dpi=150)


if __name__ == "__main__":
    main()
