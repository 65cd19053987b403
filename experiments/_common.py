"""Shared helpers of the experiment scripts: arguments, scenes, measures, JSON output."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time

import jax.numpy as jnp
import numpy as np

import jaxdmp

__all__ = ["ARM_DT", "Q0", "dump_json", "ee_positions", "figure", "to_json", "parse_args", "report",
           "K_SEED", "SEED_GAINS", "seed_arm", "seed_dmp", "sphere_obstacles", "time_to_goal",
           "yaw_pose"]

ARM_DT = 0.01  # control step of the arm experiments, s (the seed's monitoring loop: 2.38 ms, Table I)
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


def seed_arm(arm):
    """The arm of the seed's kinematic simulator: no joint speed limits (position limits kept,
    the simulated arm cannot pass them either)."""
    chain = dataclasses.replace(arm.chain, velocity=jnp.full_like(arm.chain.velocity, jnp.inf))
    return dataclasses.replace(arm, chain=chain)


K_SEED = 156.25  # the seed's eq. 6 leaves K and D open: the library's default, D = 2 sqrt(K)
# The seed's figures state gamma = 35 (Fig. 4) and no beta: beta = 1, where gamma = 35 steers
# the end effector clear in fig4_gamma's (gamma, beta) search (at the published 20/pi it
# does not). The seed-setting runs of Figs. 5-10 use these.
SEED_GAINS = {"gamma": jaxdmp.GAMMA_SEED, "beta": 1.0}


def seed_dmp(K=K_SEED, shape=()):
    """The seed's eq. 6 (`form="simplified"`, tau = 1) in 3-D, K broadcast to the DMP's batch
    `shape` (scenes, or (scenes, arms) for arms), D = 2 sqrt(K) (critical)."""
    k = np.broadcast_to(np.asarray(K, np.float64), shape)
    return jaxdmp.dmp_params(dim=3, form="simplified",
                             K=np.broadcast_to(k[..., None], k.shape + (3,)))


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


def report(name: str, out: str, data: dict, figures, started: float) -> dict:
    """Writes NAME.json next to the figures and prints where everything went."""
    data = {"experiment": name, **data, "figures": [os.path.basename(f) for f in figures],
            "wall_s": time.perf_counter() - started}
    path = dump_json(os.path.join(out, f"{name}.json"), data)
    print(to_json({k: v for k, v in data.items() if k not in ("figures", "scene")}))
    for f in (*figures, path):
        print(f"wrote {f}", file=sys.stderr)
    return data
