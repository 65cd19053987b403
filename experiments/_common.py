"""Shared helpers of the experiment scripts: arguments, scenes, measures, JSON output."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time

import jax
import numpy as np

import jaxdmp

__all__ = ["ARM_DT", "CONTROLLERS", "HOLD_S", "K_SEED", "Q0", "SEED_GAINS", "SEED_SETTING",
           "controller_rows", "distance_goal_figure", "dump_json", "ee_positions", "figure",
           "frame_3d", "goal_metrics", "mark_start_goal", "no_speed_limits", "per_scene_strip",
           "provenance", "rate_bars", "result_json", "rollout_rows", "seed_dmp", "short_label",
           "to_json", "parse_args", "report", "sphere_obstacles", "time_to_goal", "yaw_pose"]

ARM_DT = 0.01  # control step of the arm experiments, s (the seed's monitoring loop: 2.38 ms)
Q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0])  # a Gen3 pose with the hand forward, rad
GOAL_TOL = 0.01  # m: "at the goal" for the time to goal
HOLD_S = 0.5  # s: a goal is reached when the hand stays within GOAL_TOL over the last 0.5 s

# The seed's controller as closely as the paper allows, and the library's extensions beside it.
# Seed (Sec. II.B, III): eq. 6, the simplified DMP v' = K (g - x) - D v + p (tau = 1: verbatim),
# end-effector-only avoidance (`ControlConfig(avoidance="ee")`: the hand steers by the field of
# every obstacle's closest point; the other links follow the damped least squares), a
# kinematic simulator q <- q + qdot dt with no joint speed limits (`no_speed_limits`; the
# Gen3's position limits stay: the rollout clamps them). What the paper leaves open, chosen:
# K = 156.25 and D = 2 sqrt(K) = 25 (critical damping; the library's default DMP, as in the
# other experiments), beta = 20 / pi (Hoffmann et al.'s published value), dt = 0.01 s (its loop
# ran at ~100-200 Hz), the hand a point (ee_radius 0: the steering term uses only the angle to
# the closest point). gamma: 35 (its Fig. 4) and 1000 (Hoffmann et al.'s published value).
SEED_SETTING = {"dmp": "simplified (eq. 6), K 156.25, D 25, tau 1 s", "avoidance": "ee",
                "joint_speed_limits": None, "beta": 20.0 / math.pi, "dt_s": ARM_DT,
                "gammas": [35.0, 1000.0]}
# (label, group, gains): the groups are the controllers (`rollout_rows`): "seed" the seed's
# setting above; "seed_safe" the same DMP and gains under the whole-arm safety layer
# (`avoidance="safe"`, the Gen3's speed limits, the library's damper defaults); "shipped" the
# safety layer with the shipped gains and DMP (`jaxdmp.shipped`, Hoffmann form, K 1083).
CONTROLLERS = (
    ("no avoidance (eq. 6, gamma 0)", "seed", {"gamma": 0.0}),
    ("seed: eq. 6, EE only, gamma 35", "seed", {"gamma": 35.0}),
    ("seed: eq. 6, EE only, gamma 1000", "seed", {"gamma": 1000.0}),
    ("eq. 6 + safety layer, gamma 35", "seed_safe", {"gamma": 35.0}),
    ("safety layer, shipped gains", "shipped", None),
)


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


K_SEED = 156.25  # the seed's eq. 6 leaves K and D open: the library's default, D = 2 sqrt(K)
# The seed's figures state gamma = 35 (Fig. 4) and no beta: beta = 1, where gamma = 35 steers
# the end effector clear in fig4_gamma's (gamma, beta) search (at the published 20/pi it
# does not). The seed-setting runs of Figs. 5-10 use these; the use-case experiments
# (`SEED_SETTING`: four_arms, self_collision, moving_obstacles) run beta 20/pi at gamma 35 and
# at 1000 instead, and say so.
SEED_GAINS = {"gamma": jaxdmp.field.GAMMA_SEED, "beta": 1.0}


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


def no_speed_limits(arm):
    """The arm with no joint speed limits (qd_max = inf): the seed's simulator integrates the
    commanded joint velocity as it is; position limits unchanged."""
    chain = arm.chain
    return dataclasses.replace(arm, chain=dataclasses.replace(
        chain, velocity=np.full(np.shape(chain.velocity), np.inf, np.asarray(
            chain.velocity).dtype)))


def controller_rows(groups=None) -> list[tuple[str, str, dict]]:
    """`CONTROLLERS` with the shipped gains filled in (only the given groups, if any)."""
    shipped = jaxdmp.shipped.load_tuned_gains()[0]
    return [(label, group, dict(shipped if gains is None else gains))
            for label, group, gains in CONTROLLERS if groups is None or group in groups]


def _group_setting(arm, group: str, config: dict, dtype=None):
    """(arm, DMP, ControlConfig) of a controller group (`CONTROLLERS`)."""
    seed_dmp = jaxdmp.dmp_params(3, form="simplified", dtype=dtype)
    if group == "seed":
        return no_speed_limits(arm), seed_dmp, jaxdmp.ControlConfig(avoidance="ee", **config)
    if group == "seed_safe":
        return arm, seed_dmp, jaxdmp.ControlConfig(avoidance="safe", **config)
    if group == "shipped":
        return arm, jaxdmp.shipped.shipped_dmp(dtype=dtype), jaxdmp.ControlConfig(
            avoidance="safe", **config)
    raise ValueError(f"group: expected one of seed, seed_safe, shipped, got {group!r}")


def rollout_rows(arm, sc, steps: int, rows, dt: float = ARM_DT, **config) -> dict:
    """{label: Trajectory (NumPy)} of every controller row on the same B scenes `sc`.

    The rows of a group share one rollout (and one compiled function): the scenes tiled
    once per row, each row's gains broadcast over its B scenes (`jaxdmp.gains` defaults where
    a row names none). `config`: further `ControlConfig` fields for every group.
    """
    defaults = {f.name: float(np.asarray(getattr(jaxdmp.gains(), f.name)))
                for f in dataclasses.fields(jaxdmp.Gains)}
    b = int(np.shape(sc.start)[0])
    dtype = np.asarray(sc.goal).dtype  # the scenes' precision for the gains and the DMP too
    out = {}
    for group in dict.fromkeys(g for _, g, _ in rows):
        mine = [(label, gains) for label, g, gains in rows if g == group]
        g_arm, dmp, cfg = _group_setting(arm, group, config, dtype)
        n = len(mine)
        tiled = jax.tree.map(lambda v, n=n: np.concatenate([np.asarray(v)] * n), sc)
        gains = jaxdmp.gains(**{k: np.repeat([{**defaults, **g}[k] for _, g in mine], b)
                                for k in defaults}, dtype=dtype)
        tr = jaxdmp.rollout(dmp, gains, tiled, steps, dt, arm=g_arm, config=cfg)
        tr = jax.tree.map(np.asarray, tr)
        for i, (label, _) in enumerate(mine):
            out[label] = jax.tree.map(lambda v, i=i: v[:, i * b:(i + 1) * b], tr)
    return out


def goal_metrics(arm, q, goal, base=None, dt: float = ARM_DT, hold_s: float = HOLD_S) -> dict:
    """Per arm, from the recorded joints q (T, ..., dof) and the goal ((T, ..., 3) or (..., 3)),
    by exact FK: final goal error (m), reached (within GOAL_TOL over the last `hold_s`) and
    the time to goal (s, `time_to_goal`'s definition; NaN where not reached), each (...)."""
    from jaxdmp import metrics

    x = ee_positions(arm, q, base)
    goal = np.broadcast_to(np.asarray(goal, x.dtype), x.shape)
    err = np.linalg.norm(x - goal, axis=-1)  # (T, ...)
    # The arm axis folded into the scenes: a free-point view, one "scene" per arm.
    point = jaxdmp.Trajectory(x=x, v=x, q=None, qdot=None, field=x, clearance=err, goal=goal)
    hold = max(1, int(round(hold_s / dt)))
    reached = np.asarray(metrics.reached(point, GOAL_TOL, hold))
    ttg = np.asarray(metrics.time_to_goal(point, dt, GOAL_TOL))
    return {"final_error_m": err[-1], "reached": reached,
            "time_to_goal_s": np.where(reached, ttg, np.nan), "error_m": err}


def figure(figsize=(6.5, 4.2)):
    """A matplotlib Figure on an Agg canvas (no pyplot state), for plots jaxdmp.plots lacks."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


_STYLES = ("-", "--", "-.", ":", "-", "--", "-.")
_MARKERS = "os^dvP*"


def short_label(label: str) -> str:
    """A `CONTROLLERS` label short enough for a tick."""
    for long, short in (("seed: eq. 6, EE only, ", "seed, "),
                        ("eq. 6 + safety layer, ", "eq. 6 + safe, "),
                        ("safety layer without self dampers, ", "safe, no self rows, "),
                        ("safety layer, ", "safe, ")):
        label = label.replace(long, short)
    return label


def distance_goal_figure(t, distance: dict, error: dict, path: str, *, ylabel: str,
                         titles: tuple[str, str], levels=((0.0, "contact", "r", "--"),),
                         marks=(), xlim=None):
    """Two panels over time for one scene: a distance per controller (cm; `distance` label ->
    (T,) m, with horizontal `levels` (m, label, colour, style)) and its goal error (log;
    `error` label -> (T,) m, the same labels). Each controller its colour, line style and
    markers at offset steps (no line hides another); `marks`: (time s, text) vertical lines;
    t: (T,) s (the errors may be one step shorter: after each step). Writes the PNG to
    `path`."""
    fig = figure((12.0, 4.8))
    ax, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    every = max(1, len(t) // 10)
    for j, label in enumerate(distance):
        kw = dict(color=f"C{j}", linestyle=_STYLES[j % 7], marker=_MARKERS[j % 7],
                  markevery=(j * max(1, every // 7), every), markersize=4, label=label)
        ax.plot(t, np.asarray(distance[label]) * 100, **kw)
        err = np.asarray(error[label])  # may lack t = 0 (the error after each step)
        ax2.semilogy(t[len(t) - len(err):], np.maximum(err, 1e-6), **kw)
    for value, text, colour, style in levels:
        ax.axhline(value * 100, color=colour, linestyle=style, linewidth=1.0, label=text)
    for when, text in marks:
        for a in (ax, ax2):
            a.axvline(when, color="0.6", linewidth=0.8)
        ax.text(when, 1.0, f" {text}", transform=ax.get_xaxis_transform(), fontsize=7,
                va="top", color="0.3")
    ax2.axhline(GOAL_TOL, color="0.3", linestyle="--", linewidth=1.0,
                label=f"{GOAL_TOL * 100:g} cm (goal)")
    for a, yl, title in ((ax, ylabel, titles[0]), (ax2, "goal error [m]", titles[1])):
        a.set_xlabel("time [s]")
        a.set_ylabel(yl)
        a.set_title(title, fontsize=10)
        a.grid(True, alpha=0.3)
        if xlim is not None:
            a.set_xlim(*xlim)
    h, lab = ax.get_legend_handles_labels()
    h2, lab2 = ax2.get_legend_handles_labels()
    fig.legend(h + h2[-1:], lab + lab2[-1:], loc="outside lower center", ncol=3, fontsize=8)
    fig.savefig(path, dpi=150)
    return path


def frame_3d(ax, limits, view) -> None:
    """A 3D axes at `limits` ((x0, x1), (y0, y1), (z0, z1)) m on an equal metric scale, seen
    from `view` (elev, azim) deg, labelled in metres; the tick labels of an axis that points
    at the viewer (top view: z; side view along y: y) hidden."""
    (x0, x1), (y0, y1), (z0, z1) = limits
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_zlim(z0, z1)
    ax.set_box_aspect((x1 - x0, y1 - y0, z1 - z0))
    elev, azim = view
    ax.view_init(elev=elev, azim=azim)
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)
    ax.set_zlabel("z [m]", fontsize=8)
    if abs(elev) >= 85:
        ax.set_zticklabels([])
        ax.set_zlabel("")
    elif abs(elev) < 10 and abs(azim % 180 - 90) < 10:
        ax.set_yticklabels([])
        ax.set_ylabel("")


def mark_start_goal(ax, start, goal, colour=None) -> None:
    """The start (a dot) and the goal (a star) of a hand, (3,) m each: black and green, or
    both in `colour` with black edges (several arms)."""
    ax.scatter(*start, color=colour or "k", marker="o", s=34, edgecolor="k", depthshade=False)
    ax.scatter(*goal, color=colour or "#27ae60", marker="*", s=150, edgecolor="k",
               depthshade=False)


def rate_bars(ax, labels, series: dict, title: str) -> None:
    """Grouped bars of rates in [0, 1]: one group per controller (`labels`), one bar per
    `series` entry (name -> values per label), each bar labelled with its value (zeros show);
    a single series takes each controller's colour."""
    x = np.arange(len(labels))
    width = 0.8 / len(series)
    for k, (name, values) in enumerate(series.items()):
        colour = [f"C{j}" for j in range(len(labels))] if len(series) == 1 else f"C{k}"
        bars = ax.bar(x + (k - 0.5 * (len(series) - 1)) * width, values, 0.95 * width,
                      color=colour, label=name)
        ax.bar_label(bars, fmt="%.2f", fontsize=6, padding=1)
    ax.set_xticks(x, [short_label(la) for la in labels], rotation=35, ha="right", fontsize=8)
    ax.set_ylim(0, 1.12)
    ax.set_title(title, fontsize=10)
    ax.grid(True, axis="y", alpha=0.3)


def per_scene_strip(ax, labels, series: dict, ylabel: str, title: str) -> None:
    """Per-scene values (cm) beside each other: for every controller (`labels`) and `series`
    entry (name -> list of (n,) m arrays, one per label) a column of dots, spread sideways;
    the contact line at 0."""
    width = 0.7 / len(series)
    for k, (name, per_label) in enumerate(series.items()):
        for j, v in enumerate(per_label):
            v = np.asarray(v) * 100
            off = (k - 0.5 * (len(series) - 1)) * width
            ax.scatter(j + off + np.linspace(-0.3, 0.3, v.size) * width, v, s=10,
                       color=f"C{k}" if len(series) > 1 else f"C{j}", alpha=0.75,
                       label=name if j == 0 else None)
    ax.axhline(0.0, color="r", linestyle="--", linewidth=1.0, label="contact")
    ax.set_xticks(np.arange(len(labels)), [short_label(la) for la in labels], rotation=35,
                  ha="right", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, axis="y", alpha=0.3)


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
