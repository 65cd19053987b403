"""The `jaxdmp` command line (also `python -m jaxdmp`).

    jaxdmp demo [--out DIR] [--quick] [--no-html]   the main job (README's first command)
    jaxdmp bench [--quick] [--out DIR]               the benchmarks (source checkout)
    jaxdmp tune [--iterations N] [--out DIR] [--arm] gradient tuning of the gains
    jaxdmp experiment NAME [--out DIR] [--quick]     one script of experiments/
    jaxdmp experiment all [--out DIR] [--quick]      every one, each into DIR/NAME
    jaxdmp interactive [--html FILE] [--steps N]     type goals, the arm goes there

JAX, matplotlib and meshcat are imported inside the commands, so `--help` is instant. Bad
arguments exit with status 2 and a message (argparse); failures of a command exit with 1.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from jaxdmp import demo

__all__ = ["EXPERIMENTS", "build_parser", "main", "run_experiment", "run_experiments"]

EXPERIMENTS = {
    "fig4_gamma": "Fig. 4: gamma = 0 / 35 in the seed's setting (eq. 6), a gamma / beta / K search",
    "fig5_field": "Fig. 5: steering field magnitude along a path past several obstacles",
    "fig6_7_paths": "Figs. 6-7: path through an obstacle field (views) and velocities",
    "fig8_10_dual": "Figs. 8-10: two Gen3 arms sharing a workspace, clearance between them",
    "ee_vs_whole_arm": "new: end-effector-only vs whole-arm avoidance on random scenes",
    "dead_ahead": "new: a sphere dead ahead (no local minima?): stalls, contacts, field flips",
    "moving_goal": "new: a jumping/moving goal and a moving obstacle, hoffmann vs simplified",
    "tuning": "new: tuned vs hand-set gains (the tuning engineer's script)",
    "tuning_convergence": "new: Gen3 tuning, raw vs clipped gradients, held-out curves",
    "shipped_gains": "new: the shipped gains, chosen on validation scenes of five Gen3 families",
    "table1": "Table I: collision monitoring timings (benchmarks/table1.py)",
    "monitor_scaling": "new: one arm's monitoring step vs obstacle count, beside the seed's law",
    "depth_camera": "new: a rendered depth image as voxel spheres; contacts with the true shapes",
    "table_shelf": "new: a reach across a table into a shelf, as boxes vs as covering spheres",
    "table_shelf_mujoco": "new: the table-and-shelf reaches closed-loop through MuJoCo",
    "four_arms": "new (V.C): a 4-arm Gen3 cell, hands' paths crossing; seed vs safety layer",
    "self_collision": "new (V.D): a reach into the arm's own links; seed vs self dampers",
    "moving_obstacles": "new: spheres crossing the Gen3's path and links; seed vs safety layer",
}
# ------------------------------------------------------------------------- gains


def _find_repo_root() -> Path | None:
    """The source checkout holding experiments/ and benchmarks/ (cwd or above the package)."""
    for cand in (Path.cwd(), Path(__file__).resolve().parent.parent):
        if (cand / "experiments" / "__init__.py").exists() or (cand / "benchmarks").is_dir():
            return cand
    return None


def _import_from_checkout(module: str):
    """Imports `module` (e.g. "experiments.fig4_gamma") from the source checkout."""
    root = _find_repo_root()
    if root is not None and str(root) not in sys.path:
        sys.path.insert(0, str(root))
    return importlib.import_module(module)


# ------------------------------------------------------------------------- bench, tune


def _call_main(fn, argv: list[str]):
    """Calls a script's `main`, with argv when it takes an argument, else via sys.argv."""
    try:
        takes = bool(inspect.signature(fn).parameters)
    except (TypeError, ValueError):
        takes = False
    if takes:
        return fn(argv)
    saved = sys.argv
    sys.argv = [getattr(fn, "__module__", "main"), *argv]
    try:
        return fn()
    finally:
        sys.argv = saved


def _bench(args) -> int:
    try:
        mod = _import_from_checkout("benchmarks.__main__")
    except ModuleNotFoundError as err:
        root = _find_repo_root()
        where = (f"this checkout ({root}) has no benchmarks/__main__.py yet" if root and
                 (root / "benchmarks").is_dir() else "the benchmarks live in the source "
                 "checkout (benchmarks/), not in the installed package: run `jaxdmp bench` "
                 "from the repository root")
        print(f"jaxdmp bench: the benchmarks are not importable ({err}); {where}.",
              file=sys.stderr)
        return 1
    argv = (["--quick"] if args.quick else []) + (["--out", args.out] if args.out else [])
    rc = _call_main(mod.main, argv)
    return rc if isinstance(rc, int) else 0


def _tune(args) -> int:
    try:  # the full study of the source checkout, when there is one
        script = _import_from_checkout("experiments.tuning")
    except ModuleNotFoundError:
        script = None
    if script is not None and hasattr(script, "main"):
        argv = ["--out", args.out] + (["--iterations", str(args.iterations)]
                                       if args.iterations else [])
        argv += (["--arm"] if args.arm else []) + (["--quick"] if args.quick else [])
        _call_main(script.main, argv)
        print(f"\nwrote the tuning results to {Path(args.out).resolve()} (copy its "
              "tuned_gains.json to jaxdmp/data/tuned_gains.json to ship the gains)")
        return 0
    return _tune_builtin(args)


def _tune_builtin(args) -> int:
    """`jaxdmp.tuning.tune` on the library's scenario generators (no source checkout)."""
    try:
        from jaxdmp import tuning
    except ImportError as err:
        print(f"jaxdmp tune: jaxdmp.tuning is not available ({err})", file=sys.stderr)
        return 1
    import numpy as np

    import jaxdmp
    from jaxdmp import plots, scenarios
    from jaxdmp.control import ControlConfig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    arm = jaxdmp.kinova_gen3_arm() if args.arm else None
    if arm is None:
        steps, dt, batch = 300, 0.005, 64
        train = scenarios.point_scenarios(batch, split="train")
        held = scenarios.point_scenarios(batch, split="test")
        params = ("gamma", "beta")
    else:
        steps, dt, batch = 200, demo.DT, 16
        train = scenarios.arm_scenarios(arm, batch, split="train")
        held = scenarios.arm_scenarios(arm, batch, split="test")
        params = ("gamma", "beta", "repulsion", "margin")
    start = jaxdmp.gains(gamma=jaxdmp.field.GAMMA_PYDMP)
    config = ControlConfig(avoidance="push")
    before = tuning.evaluate(dmp, start, held, steps, dt, arm=arm, config=config)
    iterations = args.iterations or (10 if args.quick else 50)
    # Held-out evaluation every tenth of the run, early stopping after three without progress:
    # the gains kept are the best held-out ones (the start included).
    res = tuning.tune(dmp, train, steps, dt, iterations=iterations, arm=arm, config=config,
                      gains=start, params=params, held_out=held,
                      eval_every=max(1, iterations // 10), patience=3)
    after = tuning.evaluate(dmp, res.gains, held, steps, dt, arm=arm, config=config)
    tuned = {k: float(np.asarray(getattr(res.gains, k))) for k in
             ("gamma", "beta", "distance_decay", "repulsion", "margin")}
    record = {"source": f"jaxdmp tune --iterations {iterations}{' --arm' if args.arm else ''} "
                        f"({'Gen3' if args.arm else 'free-point'} scenarios, held-out loss "
                        f"{before.loss:.4g} -> {after.loss:.4g}, best after "
                        f"{res.best_iteration} steps, stopped: {res.stopped})",
              "gains": tuned, "config": {"avoidance": "push"},
              "held_out": {"before": {"loss": before.loss,
                                      "collision_rate": before.collision_rate},
                           "after": {"loss": after.loss, "collision_rate": after.collision_rate}}}
    (out / "tuned_gains.json").write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    plots.plot_curve(tuning.history_curves(res.history, ("loss", "collision_rate", "grad_norm",
                                                         "gamma", "beta")),
                     units={"gamma": "", "beta": "1/rad"}, logy=("grad_norm",),
                     title="jaxdmp tune: training history", save=out / "tuning_curve.png")
    print(json.dumps(record, indent=2))
    print(f"\nwrote tuned_gains.json and tuning_curve.png to {out.resolve()} (copy the JSON to "
          "jaxdmp/data/tuned_gains.json to ship it)")
    return 0


def run_experiment(name: str, out: str | None = None, quick: bool = False) -> int:
    """Runs experiments/NAME.py's `main(["--out", out, ("--quick")])` in this process (out
    default out/experiments/NAME); 0 when it returned (a script's main returns its data), 1
    when the script is not importable. Exceptions of the script propagate."""
    try:
        mod = _import_from_checkout(f"experiments.{name}")
    except ModuleNotFoundError as err:
        if not (err.name or "").startswith("experiments"):
            raise  # the script imports something missing: its own failure, not ours
        print(f"jaxdmp experiment {name}: not importable ({err}). The experiments live in "
              "the source checkout (experiments/): run from the repository root.",
              file=sys.stderr)
        return 1
    argv = ["--out", out or os.path.join("out", "experiments", name)]
    argv += ["--quick"] if quick else []
    rc = _call_main(mod.main, argv)
    return rc if isinstance(rc, int) else 0


def _experiment_process(name: str, out: str, quick: bool) -> int:
    """`jaxdmp experiment NAME` in a child process (its own memory and JAX state: one that
    crashes or is killed does not stop the others); its return code."""
    cmd = [sys.executable, "-m", "jaxdmp", "experiment", name, "--out", out]
    return subprocess.run(cmd + (["--quick"] if quick else [])).returncode


def run_experiments(names, out_root: str, quick: bool = False, run=None
                    ) -> list[tuple[str, int, float]]:
    """Runs each experiment NAME into out_root/NAME, one after another, past failures:
    [(name, return code, wall s)]. `run(name, out, quick) -> int` runs one (default: a
    child process `jaxdmp experiment NAME`)."""
    run = run or _experiment_process
    rows = []
    for k, name in enumerate(names):
        print(f"== experiment {k + 1}/{len(names)}: {name}", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        rc = run(name, os.path.join(out_root, name), quick)
        rows.append((name, int(rc), time.perf_counter() - t0))
        print(f"== {name}: {'ok' if rc == 0 else f'FAILED (return code {rc})'}, "
              f"{rows[-1][2]:.0f} s", file=sys.stderr, flush=True)
    return rows


def experiments_table(rows) -> str:
    """The summary of `run_experiments`: name, return code, wall s (a Markdown table)."""
    width = max([len("experiment"), *(len(n) for n, _, _ in rows)])
    lines = [f"| {'experiment':<{width}} | return code | wall s |",
             f"|{'-' * (width + 2)}|-------------|--------|"]
    lines += [f"| {n:<{width}} | {rc:>11} | {w:>6.0f} |" for n, rc, w in rows]
    failed = [n for n, rc, _ in rows if rc != 0]
    total = sum(w for _, _, w in rows)
    lines.append(f"\n{len(rows) - len(failed)} of {len(rows)} ran, {total:.0f} s"
                 + (f"; failed: {', '.join(failed)}" if failed else ""))
    return "\n".join(lines)


def _experiment(args) -> int:
    if args.name != "all":
        return run_experiment(args.name, args.out, args.quick)
    root = args.out or os.path.join("out", "experiments")
    rows = run_experiments(list(EXPERIMENTS), root, args.quick)
    print(experiments_table(rows))
    return 0 if all(rc == 0 for _, rc, _ in rows) else 1


# ------------------------------------------------------------------------- parser


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxdmp", description="Differentiable, batched collision monitoring and DMP "
        "obstacle avoidance for robot arms (JAX).",
        epilog="Run `jaxdmp COMMAND --help` for a command's options. "
               "Start with: jaxdmp demo --out out/demo")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("demo", help="the main job: a Gen3 through obstacles to a moving goal",
                       description="A Kinova Gen3 moves through static and moving obstacles to a "
                       "goal that moves, with the shipped tuned gains and whole-arm avoidance. "
                       "Writes figures (path, clearance, velocities, goal error), an HTML "
                       "animation and a summary table (summary.json, summary.md) to --out.")
    p.add_argument("--out", default=os.path.join("out", "demo"),
                   help="output folder (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="shorter motion, smaller batch")
    p.add_argument("--no-html", action="store_true",
                   help="skip the meshcat HTML animation (no meshcat server)")
    p.set_defaults(func=demo.run)

    p = sub.add_parser("bench", help="run the benchmarks (python -m benchmarks)",
                       description="Runs the benchmarks of the source checkout (benchmarks/); "
                       "they are not part of the installed package.")
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    p.add_argument("--out", default=None, help="output folder for the benchmark results")
    p.set_defaults(func=_bench)

    p = sub.add_parser("tune", help="gradient-tune the gains (jaxdmp.tuning.tune)",
                       description="Gradient descent (jaxdmp.tuning.tune) on the steering gains "
                       "over training scenarios, checked on held-out ones; writes "
                       "tuned_gains.json (the shipped jaxdmp/data/tuned_gains.json reads that "
                       "format) and tuning_curve.png. In a source checkout this runs "
                       "experiments/tuning.py (tuned vs hand-set gains); without one, a built-in "
                       "loop on the library's scenario generators.")
    p.add_argument("--iterations", type=_positive_int, default=None,
                   help="optimisation steps (default: the script's; built-in loop: 50, "
                        "10 with --quick; a rollout's steps are `steps` in the API)")
    p.add_argument("--out", default=os.path.join("out", "tune"),
                   help="output folder (default: %(default)s)")
    p.add_argument("--arm", action="store_true",
                   help="tune on Gen3 arm scenarios (gamma, beta, repulsion, margin; slower) "
                        "instead of free points (gamma, beta)")
    p.add_argument("--quick", action="store_true", help="fewer steps, smaller batches")
    p.set_defaults(func=_tune)

    names = "\n".join(f"  {k:<16} {v}" for k, v in EXPERIMENTS.items())
    p = sub.add_parser("experiment", help="run one experiment of experiments/, or all",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Runs experiments/NAME.py (source checkout), writing PNG "
                       "figures and NAME.json. `all` runs every one below, each into "
                       "DIR/NAME (default out/experiments/NAME) in its own process, past "
                       "failures, prints a summary and exits 1 if any failed."
                       f"\n\nexperiments:\n{names}")
    p.add_argument("name", metavar="NAME", choices=[*EXPERIMENTS, "all"],
                   help="one of: " + ", ".join(EXPERIMENTS) + "; or all")
    p.add_argument("--out", default=None, help="output folder (default: out/experiments/NAME; "
                   "for all, the folder holding one per experiment, default out/experiments)")
    p.add_argument("--quick", action="store_true", help="smaller batches, shorter horizons")
    p.set_defaults(func=_experiment)

    p = sub.add_parser("interactive", help="type goals, the arm goes there",
                       description="The seed's terminal interface: at the prompt 'goal x y z> ' "
                       "type a goal in metres; the Gen3 moves there from where it is (a closed-"
                       "loop rollout avoiding the demo's static obstacles) and the reached "
                       "position and clearance are printed; a meshcat view (its URL is printed) "
                       "and the --html page are updated. 'q' or end of input quits.")
    p.add_argument("--html", default=None, metavar="FILE",
                   help="rewrite this self-contained HTML page after every motion")
    p.add_argument("--steps", type=_positive_int, default=200,
                   help=f"control steps per motion, {demo.DT} s each (default: %(default)s)")
    p.add_argument("--no-view", action="store_true",
                   help="no meshcat server and no HTML (text only)")
    p.set_defaults(func=demo.interactive)
    return parser


def main(argv=None) -> int:
    """Entry point of the `jaxdmp` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "no_view", False) and args.html:
        parser.error("--html needs the meshcat view: drop --no-view")
    if not os.environ.get("JAXDMP_NO_CACHE"):
        # A second run compiles nothing (JAXDMP_CACHE_DIR moves the cache, JAXDMP_NO_CACHE=1
        # turns it off).
        from jaxdmp.cache import enable_compilation_cache
        enable_compilation_cache()
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
