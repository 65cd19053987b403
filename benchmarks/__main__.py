"""One entry point for the benchmark suite.

    python -m benchmarks [--quick] [--out DIR] [--only NAME ...]

Runs geometry, boxes, fk, table1, controller, rollouts, codegen, compile_times, scaling,
mujoco_loop and avoidance (or the ones named with --only), in this order, in this process
(table1, controller, compile_times and mujoco_loop start subprocesses of their own), and writes
into DIR
(default benchmarks/results/):
    results.json  every figure, with the environment header (CPU, versions, float precision,
                  threads, load average) per benchmark and for the run;
    results.md    the markdown tables;
    *.png         the scaling plots.
`--quick` shrinks every size (a smoke run of a couple of minutes). A benchmark that fails is
recorded with its error and the others still run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback

NAMES = ("geometry", "boxes", "fk", "table1", "controller", "rollouts", "codegen", "compile_times",
         "scaling", "mujoco_loop", "avoidance")


def _geometry(quick, out):
    from benchmarks import geometry, timing

    res = geometry.main(quick=quick)
    md = ["### Capsule distances: links (B, 7) x obstacles (B, 64), B = 1024", "",
          timing.table(res["rows"], ["impl", "ms", "ns_per_pair", "compile_s"]), "",
          f"speed-up vs NumPy: {res['speedup_vs_numpy']:.1f}x; max |d_jax - d_numpy| = "
          f"{res['max_abs_diff_vs_numpy_m']:.2e} m; single pair "
          f"{res['single_pair_us_jitted']:.1f} us jitted, "
          f"{res['single_pair_us_public_api']:.1f} us public API"]
    return res, "\n".join(md)


def _boxes(quick, out):
    from benchmarks import boxes, timing

    res = boxes.main(quick=quick)
    md = [f"### Capsule-box signed distance: all pairs of links (B, 7) x boxes (B, 16), "
          f"{res['pairs']} pairs", "",
          timing.table(res["rows"], ["impl", "ms", "ns_per_pair", "compile_s"])]
    if "speed-up vs coal" in res:
        md += ["", f"speed-up vs coal called per pair: {res['speed-up vs coal']:.0f}x; on "
               f"{res['coal pairs']} pairs, max |d - coal| where apart "
               f"{res['max |d - coal| apart (float32) m']:.1e} m (float32 against float64), "
               f"sign agreement {res['sign agreement']:.3f}"]
    pc = res.get("point cloud")
    if pc:
        md += ["", f"Point cloud, one Gen3 (8 links) against {pc['points']} points: exact "
               f"nearest point per link {pc['nearest point per link, direct ms']:.2f} ms "
               f"(goal <= 2 ms), the monitor's whole step (FK + nearest point per link) "
               f"{pc['monitor step (FK + nearest point per link) ms']:.2f} ms; voxel "
               f"reduction to 2 cm spheres "
               f"{pc['voxel reduction (2 cm, capacity 4096) ms']:.1f} ms a frame; links "
               f"against those spheres {pc['links against the voxel spheres ms']:.3f} ms"]
        md += ["", f"Peers, same points and links: NumPy brute force (float64) "
               f"{pc['NumPy brute force (float64) ms']:.1f} ms a step (ours equal to "
               f"{pc['max |ours - brute force| m']:.1e} m in float32)"
               + ("" if "coal octree (1 cm) per step ms" not in pc else
                  f"; coal's octree of 1 cm cells {pc['coal octree (1 cm) per step ms']:.2f} ms "
                  f"a step (one coal.distance per link from Python; built in "
                  f"{pc['coal octree build s']:.2f} s; to the cells, "
                  f"{pc['max |coal octree - brute force| m'] * 1e3:.1f} mm from the exact "
                  f"distance)")]
    ell = res.get("ellipsoids")
    if ell:
        md += ["", f"### Capsule-ellipsoid / superquadric signed distance: all pairs, "
               f"{ell['pairs']} pairs", "",
               timing.table(ell["rows"], ["impl", "ms", "ns_per_pair", "compile_s"]), "",
               f"on {ell['coal pairs']} pairs, max |d - coal| where apart "
               f"{ell['max |d - coal| apart (float32) m']:.2g} m (float32 against float64), "
               f"sign agreement {ell['sign agreement']:.3f}"]
    mix = res.get("mixed sets")
    if mix:
        md += ["", f"### Controller cost with mixed obstacle sets: Gen3 rollout, safety layer, "
               f"{mix['arms']} arms x {mix['steps']} steps", "",
               timing.table(mix["rows"], ["obstacles", "ms", "us_per_arm_step", "compile_s"])]
    return res, "\n".join(md)


def _fk(quick, out):
    from benchmarks import fk, timing

    res = fk.main(repeats=3 if quick else 15)
    s = res["single"]
    md = ["### Gen3 FK (9 frames), jaxdmp against pytorch-kinematics", "",
          timing.table(res["rows"], fk.COLUMNS), "",
          "donated: the same FK writing into a donated output buffer (`out=`), as a loop over "
          "large batches runs it; pytorch-kinematics has no output-buffer option.", "",
          f"one configuration: jitted {s['jitted call median us']:.1f} us, public "
          f"{s['public call median us']:.1f} us (medians)"]
    return res, "\n".join(md)


def _table1(quick, out):
    from benchmarks import table1

    res = table1.main(quick=quick)
    return res, table1.markdown(res)


def _controller(quick, out):
    from benchmarks import controller

    res = controller.main(quick=quick)
    return res, controller.markdown(res)


def _rollouts(quick, out):
    from benchmarks import rollouts

    res = rollouts.main(quick=quick)
    return res, rollouts.markdown(res)


def _codegen(quick, out):
    from benchmarks import codegen

    res = codegen.main(quick=quick)
    return res, codegen.markdown(res)


def _compile_times(quick, out):
    from benchmarks import compile_times

    res = compile_times.main(quick=quick)
    return res, compile_times.markdown(res)


def _scaling(quick, out):
    from benchmarks import scaling

    res = scaling.main(quick=quick, out_dir=out)
    return res, scaling.markdown(res)


def _mujoco_loop(quick, out):
    from benchmarks import mujoco_loop

    res = mujoco_loop.main(quick=quick)
    return res, mujoco_loop.markdown(res)


def _avoidance(quick, out):
    from benchmarks import avoidance

    res = avoidance.main(quick=quick, neo=4 if quick else 8)
    return res, avoidance.markdown(res)


RUNNERS = {"geometry": _geometry, "boxes": _boxes, "fk": _fk, "table1": _table1,
           "controller": _controller,
           "rollouts": _rollouts, "codegen": _codegen,
           "compile_times": _compile_times, "scaling": _scaling,
           "mujoco_loop": _mujoco_loop, "avoidance": _avoidance}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"),
                        help="output folder (default: benchmarks/results/)")
    parser.add_argument("--only", nargs="+", choices=NAMES, metavar="NAME",
                        help=f"run only these ({', '.join(NAMES)})")
    args = parser.parse_args(argv)
    names = [n for n in NAMES if not args.only or n in args.only]
    os.makedirs(args.out, exist_ok=True)

    from benchmarks import timing

    env = timing.environment()
    results = {"env": env, "quick": args.quick, "started": time.strftime("%Y-%m-%d %H:%M:%S"),
               "benchmarks": {}}
    path = os.path.join(args.out, "results.json")
    if args.only and os.path.exists(path):
        # --only refreshes the named benchmarks and keeps the others of an earlier run.
        with open(path) as f:
            old = json.load(f)
        if old.get("quick") == args.quick:
            results["benchmarks"] = old.get("benchmarks", {})
    failed = []
    for name in names:
        print(f"\n===== {name} =====", flush=True)
        t0 = time.perf_counter()
        try:
            res, text = RUNNERS[name](args.quick, args.out)
            res["wall_s"] = time.perf_counter() - t0
            res["commit"] = env["commit"]
            res["markdown"] = (f"## {name} ({res['wall_s']:.0f} s, load average after "
                               f"{timing.load_average()}, commit {env['commit']})"
                               f"\n\n{text}\n")
            results["benchmarks"][name] = res
        except Exception as err:  # keep the others running; record what failed
            failed.append(name)
            results["benchmarks"][name] = {"error": repr(err),
                                           "traceback": traceback.format_exc(),
                                           "markdown": f"## {name}\n\nFAILED: `{err!r}`\n"}
            traceback.print_exc()
        # Write after every benchmark, so a long run leaves partial results behind.
        _write(results, args.out)
    results["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    _write(results, args.out)
    print(f"\nwrote {args.out}/results.json, results.md"
          + (f"; FAILED: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


def _write(results, out):
    env = results["env"]
    md = ["# jaxdmp benchmarks" + (" (quick sizes)" if results["quick"] else ""), "",
          f"{env['processor']}, {env['cpu_count']} CPUs (affinity {env['cpu_affinity']}), "
          f"jax {env['jax']} ({env['jax_backend']}), numpy {env['numpy']}, torch "
          f"{env.get('torch', '-')} ({env.get('torch_threads', '-')} threads), "
          f"{env['float_precision']}, XLA_FLAGS='{env['xla_flags']}'; load average at start "
          f"{env['load_average']} (the CPUs are shared: absolute times are noisy, ratios "
          "measured in the same run are the figures to read). Each section has its own "
          "environment header in results.json; each heading names the commit it measured "
          "(sections kept from an earlier `--only` run keep theirs).", ""]
    md += [results["benchmarks"][n]["markdown"] for n in NAMES
           if n in results["benchmarks"] and "markdown" in results["benchmarks"][n]]
    with open(os.path.join(out, "results.json"), "w") as f:
        json.dump(results, f, indent=1, default=_jsonable)
    with open(os.path.join(out, "results.md"), "w") as f:
        f.write("\n".join(md) + "\n")


def _jsonable(x):
    try:
        import numpy as np

        if isinstance(x, np.generic):
            return x.item()
        if isinstance(x, np.ndarray):
            return x.tolist()
    except ImportError:
        pass
    return str(x)


if __name__ == "__main__":
    sys.exit(main())
