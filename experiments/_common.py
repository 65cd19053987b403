"""Shared helpers of the experiment scripts: arguments, scenes, measures, JSON output."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

import jaxdmp

__all__ = ["ARM_DT", "Q0", "dump_json", "ee_positions", "figure", "provenance", "result_json",
           "to_json", "parse_args", "report", "sphere_obstacles", "time_to_goal", "yaw_pose"]

ARM_DT = 0.01  # control step of the arm experiments, s (the seed's loop ran at ~100-200 Hz)
Q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0])  # a Gen3 pose with the hand forward, rad
GOAL_TOL = 0.01  # m: "at the goal" for the time to goal


def parse_args(name: str, doc: str | None, argv=None) -> argparse.Namespace:
    """`--out DIR` (default out/experiments/NAME) and `--quick`."""
    parser = argparse.ArgumentParser(prog=f"python -m experiments.{name}",
                                     description=(doc or "").strip().splitlines()[0])
    parser.add_argument("--out", default=os.path.join("out", "experiments", name),
                        help="output folder for the PNG figures and the JSON (default: "
                             "%(default)s)")
    parser.add_argument("--quick", action="store_true",
                        help="smaller batches and shorter horizons (a smoke run)")
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    return args


def sphere_obstacles(centres, radii, mask=None, capacity=None) -> jaxdmp.Obstacles:
    """Spheres (..., O, 3), (..., O) as Obstacles (float32 unless x64 is on)."""
    c = np.asarray(centres, np.float32)
    return jaxdmp.obstacles(jaxdmp.sphere(c, np.asarray(radii, np.float32)), mask,
                            capacity=capacity)


def yaw_pose(yaw: float, xyz) -> np.ndarray:
    """A (4, 4) base pose: rotation by `yaw` rad about z, then the translation `xyz` (m)."""
    c, s = math.cos(yaw), math.sin(yaw)
    pose = np.eye(4, dtype=np.float32)
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:3, 3] = xyz
    return pose


def ee_positions(arm, q, base=None) -> np.ndarray:
    """Exact end-effector positions (..., 3) of joint positions q (..., dof), m."""
    return np.asarray(arm.kinematics(q, base).ee_pose[..., :3, 3])


def time_to_goal(x, goal, dt: float, tol: float = GOAL_TOL) -> float | None:
    """Seconds until the path x (T, 3) enters, and stays within, `tol` of goal ((T, 3) or (3,)).

    None when it is not within `tol` at the end.
    """
    err = np.linalg.norm(np.asarray(x) - np.asarray(goal), axis=-1)
    if err[-1] >= tol:
        return None
    outside = np.flatnonzero(err >= tol)
    return float((outside[-1] + 2 if outside.size else 1) * dt)


def figure(figsize=(6.5, 4.2)):
    """A matplotlib Figure on an Agg canvas (no pyplot state), for plots jaxdmp.plots lacks."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray) or hasattr(x, "__array__"):
        return _plain(np.asarray(x).tolist()) if np.ndim(x) else _plain(np.asarray(x).item())
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else round(float(x), 6)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def to_json(data, indent: int = 0) -> str:
    """Indented JSON with lists of numbers on one line (NumPy allowed; NaN/inf -> null)."""
    data = _plain(data)
    pad, inner = " " * indent, " " * (indent + 2)
    if isinstance(data, dict) and data:
        items = [f"{inner}{json.dumps(k)}: {to_json(v, indent + 2)}" for k, v in data.items()]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}"
    if isinstance(data, list) and any(isinstance(v, (dict, list)) for v in data) and not all(
            isinstance(v, list) and not any(isinstance(w, (dict, list)) for w in v)
            for v in data):
        return "[\n" + ",\n".join(inner + to_json(v, indent + 2) for v in data) + f"\n{pad}]"
    return json.dumps(data)


def dump_json(path: str, data: dict) -> str:
    """Writes `data` as JSON (see `to_json`); returns the path."""
    with open(path, "w", encoding="utf-8") as f:
        f.write(to_json(data) + "\n")
    return path


def provenance() -> dict:
    """What a result came from: {"commit": the git commit ("<sha> + changes" when the jaxdmp,
    benchmarks or experiments code differs from it; "unknown" outside a git checkout),
    "version": jaxdmp.__version__}."""
    from benchmarks.timing import commit

    return {"commit": commit() or "unknown", "version": jaxdmp.__version__}


def result_json(name: str) -> str:
    """The file name of experiment NAME's JSON: NAME.json, or the module's `RESULT_JSON` where
    it writes another (tuning_convergence writes convergence.json)."""
    import importlib

    return getattr(importlib.import_module(f"experiments.{name}"), "RESULT_JSON", f"{name}.json")


def report(name: str, out: str, data: dict, figures, started: float, stem: str | None = None,
           echo: bool = True) -> dict:
    """Writes STEM.json (default NAME.json) next to the figures and prints where everything
    went (and the numbers, unless `echo` is False). The JSON starts with the experiment's name
    and its `provenance()` (commit, library version): `data` need not carry them (a "commit"
    or "version" of its own would replace them)."""
    data = {"experiment": name, **provenance(), **data,
            "figures": [os.path.basename(f) for f in figures],
            "wall_s": time.perf_counter() - started}
    path = dump_json(os.path.join(out, f"{stem or name}.json"), data)
    if echo:
        print(to_json({k: v for k, v in data.items() if k not in ("figures", "scene")}))
    for f in (*figures, path):
        print(f"wrote {f}", file=sys.stderr)
    return data
