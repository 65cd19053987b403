"""New: a sphere dead ahead: does the steering field stall, or steer into the obstacle?

The seed (Sec. I) credits the DMP with Hoffmann et al.'s steering field with overcoming "the
local minimum problem, that is typically inherent with potential fields". The critical case
is an obstacle on the straight start-goal line: there the steering direction (perpendicular
to v, away from the obstacle's side) is undefined, and `jaxdmp.field` returns 0 (the term's
unstable equilibrium). This experiment measures what happens on and near that line.

Scene family (seeded and paired: every offset reuses the same base draws, so a change with
the offset is the offset's doing):
- Free point: start in [-0.25, 0.25]^3 m, a random direction, a straight distance L of
  0.5-1.5 m; a sphere of radius 3-10 cm centred at 0.3-0.7 of the way, moved off the line by
  a lateral offset in OFFSETS (0 to 5 cm) in a random perpendicular direction. Offset 0
  twice: in the random orientation (on the line to float32 rounding, ~1e-8 m), and
  axis-aligned (start, goal and centre on the x axis: every lateral component exactly 0, the
  bitwise-symmetric case).
- Gen3: start and goal from `jaxdmp.scenarios.arm_scenarios` (test split; its one sphere, 2-6 cm,
  exactly on the end effector's straight path at 0.35-0.65 of the way, clear of the arm at
  the start and the goal), then moved off the path by the same offsets (scenes kept where
  every offset stays 2 cm clear of the arm at the start and 7 cm of the goal).

Controllers (dt = 10 ms, horizon 5 s; beta = 20/pi; gamma = 35, the seed's Fig. 4, and 1000,
the published default, per scene):
- the seed's eq. 6 for a free point (`dmp_params(form="simplified")`: K = 156.25, D = 25,
  tau = 1, the library's defaults; float32, and float64 to see the role of rounding), and
  beside it the Hoffmann DMP (`form="hoffmann"`, no forcing) with the same field;
- the Gen3 with the seed's end-effector-only controller (`avoidance="ee"`, eq. 6, no joint
  speed limits, as the seed's kinematic simulator; position limits clamped), and with the
  library's safety layer (`avoidance="safe"`: velocity dampers hold every link at d_safe =
  2 cm), same DMP and gains; an obstacle-free run of every arm scene as the baseline.

Measures per scene: reached = within 1 cm of the goal at the end of the horizon; stall = not
reached; stopped far = slower than 1 cm/s for 0.3 s or more while over 2 cm from the goal
(a halt that may end); time to goal (entering and staying within 1 cm); minimum clearance
(the point's or end effector's path as the polyline between its samples, against the
sphere; the arm: every link, as the controller measured it before each step) and contact
(< 0); the angle between successive steering accelerations, max and median, over the steps
where both are nonzero and over those where both exceed 1 % of the scene's largest (and its
max over those whose step between them stays outside the sphere).
"""

from __future__ import annotations

import dataclasses
import os
import time
import warnings

import jax
import numpy as np

import jaxdmp
from experiments._common import (
    ARM_DT,
    GOAL_TOL,
    ee_positions,
    figure,
    parse_args,
    report,
    sphere_obstacles,
)
from experiments.ee_vs_whole_arm import link_clearance
from jaxdmp.control import ControlConfig
from jaxdmp.dmp import K_DEFAULT

OFFSETS = (0.0, 1e-6, 1e-5, 1e-4, 1e-3, 3e-3, 1e-2, 2e-2, 5e-2)  # lateral offsets, m
GAMMAS = (jaxdmp.field.GAMMA_SEED, jaxdmp.field.GAMMA_PYDMP)
HORIZON = 5.0  # s
STOP_SPEED, STOP_TIME, STOP_FAR = 0.01, 0.3, 0.02  # m/s, s, m: "stopped far from the goal"
SIGNIFICANT = 0.01  # a field counts for the direction change above this share of its max
ARM_KEEP_START, ARM_KEEP_GOAL = 0.02, 0.07  # m: the builder's keep_clear, and + 5 cm at goal
PATH_OFFSETS = (0.0, 1e-5, 1e-3, 1e-2, 5e-2)  # the offsets drawn in the path figures, m
TRACE_OFFSETS = (0.0, 1e-4, 1e-2)  # and in the direction-change figure


def _label(off: float) -> str:
    if off == 0:
        return "0"
    for unit, scale in (("cm", 1e-2), ("mm", 1e-3), ("µm", 1e-6)):
        if off >= scale:
            return f"{off / scale:g} {unit}"
    return f"{off:g} m"


GROUPS = ("0 (axis-aligned)",) + tuple(_label(o) for o in OFFSETS)  # the point family's


# ------------------------------------------------------------------------------ scenes


def _rotations(rng, n):
    """(n, 3, 3) uniform random rotations (QR of Gaussian matrices, signs fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=-2, axis2=-1))[:, None, :]
    q[:, :, 0] *= np.sign(np.linalg.det(q))[:, None]
    return q


def point_family(n: int, seed: int) -> dict:
    """n base draws, each at every offset of GROUPS (group-major): x0, goal, centre, u (the
    line's direction), e (the offset's direction) (S, 3), radius, offset (S,), group (S,)
    int; S = n len(GROUPS). Metres."""
    rng = np.random.default_rng(seed)
    length = rng.uniform(0.5, 1.5, n)
    frac = rng.uniform(0.3, 0.7, n)
    radius = rng.uniform(0.03, 0.10, n)
    rot = _rotations(rng, n)
    x0 = rng.uniform(-0.25, 0.25, (n, 3))
    theta = rng.uniform(0.0, 2.0 * np.pi, n)[:, None]
    u, e = rot[:, :, 0], np.cos(theta) * rot[:, :, 1] + np.sin(theta) * rot[:, :, 2]
    axis_u, axis_e = np.eye(3)[0], np.cos(theta) * np.eye(3)[1] + np.sin(theta) * np.eye(3)[2]
    parts = {k: [] for k in ("x0", "goal", "centre", "u", "e", "radius", "offset", "group")}
    for g, off in enumerate((0.0, *OFFSETS)):
        axis = g == 0
        start = np.zeros((n, 3)) if axis else x0
        uu = np.broadcast_to(axis_u, (n, 3)) if axis else u
        # Axis-aligned: every y and z exactly 0 (also after the cast to float32).
        centre = start + (frac * length)[:, None] * uu + off * (axis_e if axis else e)
        for k, v in (("x0", start), ("goal", start + length[:, None] * uu), ("centre", centre),
                     ("u", uu), ("e", axis_e if axis else e), ("radius", radius),
                     ("offset", np.full(n, off)), ("group", np.full(n, g))):
            parts[k].append(v)
    out = {k: np.concatenate(v) for k, v in parts.items()}
    out.update(length=np.tile(length, len(GROUPS)), frac=np.tile(frac, len(GROUPS)))
    return out


def arm_family(arm, n: int, seed: int, steps: int) -> dict:
    """n Gen3 base scenes, each at every offset of OFFSETS (offset-major): q0 (S, 7), x0,
    goal, centre, u (the straight line's direction), e (the offset's direction) (S, 3),
    radius, offset (S,), group (S,) int index into OFFSETS; plus `candidates` (scenes
    drawn), `kept`, and the straight line's largest distance from the obstacle-free path.

    Start, goal, radius and place along the way from `jaxdmp.scenarios.arm_scenarios`; the sphere is
    then centred on the end effector's obstacle-free path (the seed's controller), where
    that path has come the builder's fraction of the way, and moved by the offset
    perpendicular to the path there: dead ahead of the end effector (the straight line is
    not its path: damped least squares bends it by centimetres)."""
    spec = dataclasses.replace(jaxdmp.scenarios.ARM_OBSTACLES, capacity=1, n_obstacles=(1, 1),
                               on_line=1.0, line_jitter=0.0, capsule=0.0)
    m = 4 * n
    sc, _ = jaxdmp.scenarios.arm_scenarios(arm, m, seed=seed, split="test", spec=spec,
                                 link_obstacles=0.0)
    q0, goal = np.asarray(sc.start)[:, 0], np.asarray(sc.goal)[:, 0]
    x0 = ee_positions(arm, q0)
    radius = np.asarray(sc.obstacles.capsules.radius)[:, 0]
    length = np.linalg.norm(goal - x0, axis=-1)
    u = (goal - x0) / length[:, None]
    frac = np.sum((np.asarray(sc.obstacles.capsules.a)[:, 0] - x0) * u, -1) / length
    empty = sphere_obstacles(np.zeros((m, 1, 3)), np.zeros((m, 1)), mask=np.zeros((m, 1), bool))
    free = jaxdmp.rollout(jaxdmp.dmp_params(dim=3, form="simplified"),
                          jaxdmp.gains(gamma=GAMMAS[0]),
                          jaxdmp.scenario(q0[:, None], goal[:, None], empty), steps, ARM_DT,
                          arm=_free_arm(arm), config=ControlConfig(avoidance="ee"))
    q_end = np.asarray(free.q)[-1, :, 0]
    path = np.concatenate([x0[None], ee_positions(arm, np.asarray(free.q)[:, :, 0])])
    k = np.argmin(np.abs(np.sum((path - x0) * u, -1) - frac * length), axis=0)
    k = np.clip(k, 1, path.shape[0] - 2)
    cols = np.arange(m)
    centre0 = path[k, cols]
    tangent = path[k + 1, cols] - path[k - 1, cols]
    tangent /= np.linalg.norm(tangent, axis=-1, keepdims=True)
    side = np.random.default_rng(seed).normal(size=(m, 3))
    side -= np.sum(side * tangent, -1, keepdims=True) * tangent
    e = side / np.linalg.norm(side, axis=-1, keepdims=True)
    n_off = len(OFFSETS)
    centres = centre0[None] + np.asarray(OFFSETS)[:, None, None] * e[None]  # (K, m, 3)
    # At every offset: clear of the arm at the start and at the end of the obstacle-free
    # motion (the builder's keep_clear), and the goal clear of the sphere by a wrist's room.
    spheres = sphere_obstacles(centres[:, :, None],
                               np.broadcast_to(radius, (n_off, m))[..., None])
    clear = [link_clearance(arm, np.broadcast_to(q[None, :, None], (n_off, m, 1, 7)),
                            spheres).min(axis=(0, 2)) for q in (q0, q_end)]
    goal_clear = (np.linalg.norm(centres - goal, axis=-1) - radius).min(axis=0)
    reached = np.linalg.norm(path[-1] - goal, axis=-1) < GOAL_TOL
    ok = reached & (np.minimum(*clear) > ARM_KEEP_START) & (goal_clear > ARM_KEEP_GOAL)
    keep = np.flatnonzero(ok)[:n]
    rel = path[:, keep] - x0[keep]
    off_line = np.linalg.norm(_lateral(rel, u[keep]), axis=-1).max(axis=0)
    rep = lambda v: np.concatenate([v[keep]] * n_off)  # noqa: E731
    return dict(q0=rep(q0), x0=rep(x0), goal=rep(goal), u=rep(u), e=rep(e),
                centre=centres[:, keep].reshape(-1, 3), radius=rep(radius),
                offset=np.repeat(OFFSETS, len(keep)),
                group=np.repeat(np.arange(n_off), len(keep)), candidates=m, kept=len(keep),
                path_off_line_m=off_line)


# ----------------------------------------------------------------------------- measures


def _longest_run(flags):
    """(T, B) bool -> (B,) the longest run of consecutive True along T."""
    count = np.cumsum(flags, axis=0)
    reset = np.maximum.accumulate(np.where(flags, 0, count), axis=0)
    return (count - reset).max(axis=0)


def _nan_stat(fn, a, axis=0):
    """fn (np.nanmax, np.nanmedian...) along axis; NaN where a column is all NaN, silently."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return fn(a, axis=axis)


def segment_clearance(path, centre, radius):
    """(T + 1, B, 3) path (start first) -> (T, B) smallest distance of each segment between
    successive samples to the spheres (B, 3), (B,) minus their radii, m (NumPy, float64):
    a step of several cm can cross a sphere between two samples outside it."""
    p = np.asarray(path, np.float64)
    a, d = p[:-1], np.diff(p, axis=0)
    dd = np.sum(d * d, -1)
    t = np.clip(np.sum((centre - a) * d, -1) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * d - centre, axis=-1) - radius


def direction_change(field):
    """(T, B, 3) steering terms -> (T - 1, B) angle between successive ones, degrees, NaN
    where either is zero; and the same, NaN where either is below SIGNIFICANT x the scene's
    largest."""
    f = np.asarray(field, np.float64)
    norm = np.linalg.norm(f, axis=-1)
    both = (norm[:-1] > 0) & (norm[1:] > 0)
    cos = np.sum(f[:-1] * f[1:], -1) / np.where(both, norm[:-1] * norm[1:], 1.0)
    angle = np.where(both, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))), np.nan)
    big = SIGNIFICANT * norm.max(axis=0)
    sig = both & (norm[:-1] >= big) & (norm[1:] >= big)
    return angle, np.where(sig, angle, np.nan)


def measures(x, field, start, goal, centre, radius, dt) -> dict:
    """Per scene (B,) measures of paths x (T, B, 3) (after each step) with their steering
    terms field (T, B, 3), from start (B, 3) to goal (B, 3), sphere centre (B, 3), radius
    (B,); see the module docstring."""
    path = np.concatenate([np.asarray(start, np.float64)[None], np.asarray(x, np.float64)])
    err = np.linalg.norm(path - goal, axis=-1)  # (T + 1, B)
    reached = err[-1] < GOAL_TOL
    outside = err >= GOAL_TOL
    last_out = path.shape[0] - 1 - np.argmax(outside[::-1], axis=0)
    speed = np.linalg.norm(np.diff(path, axis=0), axis=-1) / dt  # (T, B)
    slow = (speed < STOP_SPEED) & (err[1:] > STOP_FAR)
    angle, sig = direction_change(field)
    # Field k is evaluated at path[k] (before step k), k + 1 at path[k + 1]: the turn between
    # them with segment k clear of the sphere.
    seg = segment_clearance(path, centre, radius)
    sig_out = np.where(seg[:-1] > 0, sig, np.nan)
    return dict(reached=reached, stall=~reached,
                stopped_far=_longest_run(slow) * dt >= STOP_TIME,
                time_to_goal_s=np.where(reached, (last_out + 1) * dt, np.nan),
                final_error_m=err[-1], min_clearance_m=seg.min(axis=0),
                turn_max_deg=_nan_stat(np.nanmax, angle),
                turn_median_deg=_nan_stat(np.nanmedian, angle),
                turn_max_significant_deg=_nan_stat(np.nanmax, sig),
                turn_median_significant_deg=_nan_stat(np.nanmedian, sig),
                turn_max_significant_outside_deg=_nan_stat(np.nanmax, sig_out),
                turns=angle)


def summarise(m: dict, groups, labels) -> dict:
    """Per group: counts and rates of stalls, stops and contacts; clearance, time to goal and
    direction-change statistics (m from `measures`, groups (B,) int)."""
    out = {}
    contact = m.get("contact", m["min_clearance_m"] < 0)
    for g, label in enumerate(labels):
        sel = groups == g
        if not sel.any():
            continue
        n = int(sel.sum())
        ttg = m["time_to_goal_s"][sel]
        row = {"scenes": n, "stalls": int(m["stall"][sel].sum()),
               "stall_rate": float(m["stall"][sel].mean()),
               "stopped_far": int(m["stopped_far"][sel].sum()),
               "contacts": int(contact[sel].sum()), "contact_rate": float(contact[sel].mean()),
               "min_clearance_m": {"min": m["min_clearance_m"][sel].min(),
                                   "median": np.median(m["min_clearance_m"][sel])},
               "time_to_goal_s_median": _nan_stat(np.nanmedian, ttg),
               "turn_deg": {"max": _nan_stat(np.nanmax, m["turn_max_deg"][sel]),
                            "median": _nan_stat(np.nanmedian, m["turn_median_deg"][sel])},
               "turn_significant_deg": {
                   "max": _nan_stat(np.nanmax, m["turn_max_significant_deg"][sel]),
                   "median": _nan_stat(np.nanmedian, m["turn_median_significant_deg"][sel]),
                   "max_outside_sphere": _nan_stat(
                       np.nanmax, m["turn_max_significant_outside_deg"][sel])}}
        for k in ("ee_point_min_clearance_m",):
            if k in m:
                row["ee_point_contacts"] = int((m[k][sel] < 0).sum())
                row["ee_point_contact_rate"] = float((m[k][sel] < 0).mean())
                row[k] = {"min": m[k][sel].min(), "median": np.median(m[k][sel])}
        out[label] = row
    return out


# ----------------------------------------------------------------------------- rollouts


def _tile(v, k):
    return np.concatenate([v] * k)


def run_points(fam, form, steps, dtype=np.float32):
    """Every scene of the point family at every gamma (gamma-major), one rollout; returns
    (measures, Trajectory x and field as NumPy arrays (T, G S, 3))."""
    k = len(GAMMAS)
    cast = lambda v: np.asarray(_tile(v, k), dtype)  # noqa: E731
    obs = jaxdmp.obstacles(jaxdmp.sphere(cast(fam["centre"])[:, None],
                                         cast(fam["radius"])[:, None]))
    dmp = jaxdmp.dmp_params(dim=3, form=form, dtype=dtype)
    g = jaxdmp.gains(gamma=np.repeat(GAMMAS, len(fam["radius"])).astype(dtype), dtype=dtype)
    tr = jaxdmp.rollout(dmp, g, jaxdmp.scenario(cast(fam["x0"]), cast(fam["goal"]), obs), steps,
                        ARM_DT)
    x, f = np.asarray(tr.x), np.asarray(tr.field)
    return measures(x, f, _tile(fam["x0"], k), _tile(fam["goal"], k), _tile(fam["centre"], k),
                    _tile(fam["radius"], k), ARM_DT), x, f


def run_arm(arm, fam, config, steps):
    """Every arm scene at every gamma (gamma-major), then each base scene without its sphere
    (the baseline); returns (measures of the scenes, of the baselines, EE paths (T, B, 3),
    fields (T, B, 3))."""
    k = len(GAMMAS)
    s, n = len(fam["radius"]), fam["kept"]
    base = slice(0, n)  # offset 0's rows are the n base scenes
    q0 = np.concatenate([_tile(fam["q0"], k), fam["q0"][base]])
    goal = np.concatenate([_tile(fam["goal"], k), fam["goal"][base]])
    centre = np.concatenate([_tile(fam["centre"], k), fam["centre"][base]])
    radius = np.concatenate([_tile(fam["radius"], k), fam["radius"][base]])
    mask = np.arange(k * s + n) < k * s
    obs = sphere_obstacles(centre[:, None], radius[:, None], mask=mask[:, None])
    gamma = np.concatenate([np.repeat(GAMMAS, s), np.full(n, GAMMAS[0])])
    dmp = jaxdmp.dmp_params(dim=3, form="simplified")
    tr = jaxdmp.rollout(dmp, jaxdmp.gains(gamma=gamma), jaxdmp.scenario(
        q0[:, None], goal[:, None], obs), steps, ARM_DT, arm=arm, config=config)
    x = ee_positions(arm, np.asarray(tr.q)[:, :, 0])
    f = np.asarray(tr.field)[:, :, 0]
    x0 = np.concatenate([_tile(fam["x0"], k), fam["x0"][base]])
    m = measures(x, f, x0, goal, centre, radius, ARM_DT)
    m["ee_point_min_clearance_m"] = m["min_clearance_m"]
    m["min_clearance_m"] = np.asarray(tr.clearance)[:, :, 0].min(axis=0)  # every link
    m["contact"] = m["min_clearance_m"] < 0
    scenes = {key: v[: k * s] for key, v in m.items() if key != "turns"}
    scenes["turns"] = m["turns"][:, : k * s]
    baseline = {key: v[k * s:] for key, v in m.items() if key != "turns"}
    return scenes, baseline, x, f


def _split_gammas(m: dict, s: int) -> dict:
    """{gamma label: measures of its s scenes} from gamma-major measures."""
    out = {}
    for i, gam in enumerate(GAMMAS):
        rows = slice(i * s, (i + 1) * s)
        out[f"γ = {gam:g}"] = {k: (v[:, rows] if k == "turns" else v[rows]) for k, v in m.items()}
    return out


def _free_arm(arm):
    """The Gen3 without joint speed limits (the seed's kinematic simulator)."""
    return dataclasses.replace(arm, chain=dataclasses.replace(
        arm.chain, velocity=np.full(arm.dof, np.inf, np.asarray(arm.qd_max).dtype)))


# ------------------------------------------------------------------------------- main


def main(argv=None) -> dict:
    args = parse_args("dead_ahead", __doc__, argv)
    started = time.perf_counter()
    n_point, n_arm = (2, 1) if args.quick else (32, 16)
    steps = int(round((2.5 if args.quick else HORIZON) / ARM_DT))
    seed = 0

    # Free points: eq. 6 (float32, float64) and the Hoffmann DMP.
    pf = point_family(n_point, seed)
    s = len(pf["radius"])
    point_runs = {}
    for name, form, dtype in (("point, eq. 6", "simplified", np.float32),
                              ("point, Hoffmann", "hoffmann", np.float32),
                              ("point, eq. 6, float64", "simplified", np.float64)):
        if dtype == np.float64:
            with jax.enable_x64(True):
                m, x, f = run_points(pf, form, steps, dtype)
        else:
            m, x, f = run_points(pf, form, steps, dtype)
        point_runs[name] = dict(m=m, x=x, f=f)
    # Exactly symmetric: the same rollout again, and the lateral parts of field and path.
    _, x2, f2 = run_points(pf, "simplified", steps)
    sym = _symmetric_report(pf, point_runs["point, eq. 6"], x2, f2)

    # Gen3: end effector only (no speed limits), and the safety layer.
    arm = jaxdmp.kinova_gen3_arm()
    af = arm_family(arm, n_arm, seed, steps)
    s_arm = len(af["radius"])
    arm_runs = {}
    for name, model, config in (("Gen3, EE only (seed)", _free_arm(arm),
                                 ControlConfig(avoidance="ee")),
                                ("Gen3, safety layer", arm, ControlConfig(avoidance="safe"))):
        m, base, x, f = run_arm(model, af, config, steps)
        arm_runs[name] = dict(m=m, baseline=base, x=x, f=f)

    arm_labels = tuple(_label(o) for o in OFFSETS)
    summary = {}
    for name, r in point_runs.items():
        for gl, m in _split_gammas(r["m"], s).items():
            summary[f"{name}, {gl}"] = summarise(m, pf["group"], GROUPS)
    for name, r in arm_runs.items():
        for gl, m in _split_gammas(r["m"], s_arm).items():
            summary[f"{name}, {gl}"] = summarise(m, af["group"], arm_labels)
    baselines = {name: {"scenes": af["kept"], "reached": int(r["baseline"]["reached"].sum()),
                        "stopped_far": int(r["baseline"]["stopped_far"].sum()),
                        "time_to_goal_s_median": _nan_stat(np.nanmedian,
                                                           r["baseline"]["time_to_goal_s"])}
                 for name, r in arm_runs.items()}
    totals = {name: {"scenes": int(sum(v["scenes"] for v in rows.values())),
                     "stalls": int(sum(v["stalls"] for v in rows.values())),
                     "contacts": int(sum(v["contacts"] for v in rows.values())),
                     "stopped_far": int(sum(v["stopped_far"] for v in rows.values()))}
              for name, rows in summary.items()}
    for row in totals.values():
        row["stall_rate"] = row["stalls"] / row["scenes"]
        row["contact_rate"] = row["contacts"] / row["scenes"]

    figs = [os.path.join(args.out, f) for f in (
        "dead_ahead_point_paths.png", "dead_ahead_arm_paths.png", "dead_ahead_rates.png",
        "dead_ahead_direction.png")]
    _point_paths_figure(pf, point_runs, n_point, s, figs[0])
    _arm_paths_figure(af, arm_runs, s_arm, figs[1])
    _rates_figure(summary, figs[2])
    _direction_figure(pf, af, point_runs, arm_runs, n_point, s, s_arm, figs[3])
    data = {"setting": {
                "dt_s": ARM_DT, "steps": steps, "horizon_s": steps * ARM_DT, "seed": seed,
                "gammas": GAMMAS, "beta": jaxdmp.field.BETA_PYDMP, "K": K_DEFAULT,
                "D": 2.0 * np.sqrt(K_DEFAULT),
                "tau": 1.0, "offsets_m": OFFSETS, "goal_tol_m": GOAL_TOL,
                "stall": "not within goal_tol_m of the goal at the end of the horizon",
                "stopped_far": f"slower than {STOP_SPEED} m/s for >= {STOP_TIME} s while over "
                               f"{STOP_FAR} m from the goal",
                "contact": "point / EE: polyline path inside the sphere; arm: any link's "
                           "clearance (before each step) < 0",
                "point_scenes_per_offset": n_point, "arm_scenes_per_offset": af["kept"],
                "arm_candidates_drawn": af["candidates"],
                "arm_ee_only": "avoidance='ee', simplified DMP, no joint speed limits",
                "arm_safe": "avoidance='safe' (d_safe 2 cm, xi 0.5 m/s, d_influence 15 cm), "
                            "simplified DMP, joint speed limits"},
            "symmetric_case": sym,
            "arm_obstacle_free": {**baselines,
                                  "ee_path_max_distance_from_straight_line_m": {
                                      "median": np.median(af["path_off_line_m"]),
                                      "max": af["path_off_line_m"].max()}},
            "totals": totals,
            "by_offset": summary}
    return report("dead_ahead", args.out, data, figs, started)


def _lateral(v, u):
    """The part of vectors v (..., 3) perpendicular to the unit directions u (..., 3)."""
    return v - np.sum(v * u, -1, keepdims=True) * u


def _symmetric_report(pf, run, x2, f2) -> dict:
    """What the library returns at the exactly symmetric (axis-aligned) and nearly symmetric
    (offset 0, random orientation) scenes of the eq. 6 point: the field's lateral part, the
    path's, and whether a second identical rollout is bitwise the same."""
    out = {}
    for g, name in ((0, "axis-aligned (bitwise symmetric)"), (1, "random orientation")):
        cols = np.flatnonzero(np.tile(pf["group"] == g, len(GAMMAS)))
        u = _tile(pf["u"], len(GAMMAS))[cols]
        f = np.asarray(run["f"][:, cols], np.float64)
        rel = np.asarray(run["x"][:, cols], np.float64) - _tile(pf["x0"], len(GAMMAS))[cols]
        # As text: the JSON's numbers keep 6 decimals, these can be 1e-20.
        sci = lambda v: f"{float(v.max()):.3g}"  # noqa: E731
        out[name] = {"field_finite": bool(np.isfinite(f).all()),
                     "max_field_norm": sci(np.linalg.norm(f, axis=-1)),
                     "max_field_lateral_norm": sci(np.linalg.norm(_lateral(f, u), axis=-1)),
                     "max_path_lateral_m": sci(np.linalg.norm(_lateral(rel, u), axis=-1)),
                     "second_run_bitwise_equal": bool(np.array_equal(run["x"][:, cols],
                                                                     x2[:, cols])
                                                      and np.array_equal(run["f"][:, cols],
                                                                         f2[:, cols]))}
    return out


# ------------------------------------------------------------------------------ figures


def _frame(x, x0, u, e):
    """Points (..., 3) in the line's frame: (along u, along e', along u x e'), m, with e' the
    part of e perpendicular to u (normalised)."""
    e = _lateral(e, u)
    e = e / np.linalg.norm(e)
    rel = np.asarray(x, np.float64) - x0
    return rel @ u, rel @ e, rel @ np.cross(u, e)


def _obstacle_patch(ax, along, lateral, radius):
    from matplotlib.patches import Ellipse

    # The sphere's outline in the projection; the axes' scales differ, so an ellipse in data
    # units draws the true outline.
    ax.add_patch(Ellipse((along, lateral), 2 * radius, 2 * radius, color="0.75", alpha=0.6,
                         zorder=0, linewidth=0))


def _finish_panel(ax, length, title, ylabel=None):
    ax.plot(0.0, 0.0, "g^", markersize=7, zorder=3, label="start")
    ax.plot(length, 0.0, "r*", markersize=10, zorder=3, label="goal")
    ax.set_title(title, fontsize=8)
    ax.set_xlabel("along the line [m]", fontsize=8)
    if ylabel:
        ax.set_ylabel(ylabel, fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, alpha=0.3)


def _legend_below(fig, ax, ncol):
    from matplotlib.patches import Patch

    handles, labels = ax.get_legend_handles_labels()
    handles.append(Patch(color="0.75", alpha=0.6))
    labels.append("sphere (outline in the projection)")
    fig.legend(handles, labels, loc="outside lower center", ncol=ncol, fontsize=8)


def _point_paths_figure(pf, runs, n, s, path):
    """One base scene at several offsets (columns), eq. 6 and Hoffmann (rows), both gammas.
    Offset 0: the distance from the line (the scene is symmetric about the line, so that is
    exact whichever way the point leaves it); else the component towards the offset."""
    groups = [0] + [1 + OFFSETS.index(o) for o in PATH_OFFSETS]
    forms = ("point, eq. 6", "point, Hoffmann")
    fig = figure((3.0 * len(groups), 5.8))
    axes = fig.subplots(len(forms), len(groups), squeeze=False)
    styles = (dict(color="C0", linestyle="-", marker="o", markevery=25, markersize=3.5),
              dict(color="C1", linestyle="--", marker="s", markevery=(12, 25), markersize=3.5))
    for r, form in enumerate(forms):
        for c, g in enumerate(groups):
            ax = axes[r, c]
            i = g * n  # base draw 0 at this offset
            x0, u, e = pf["x0"][i], pf["u"][i], pf["e"][i]
            centred = pf["offset"][i] == 0
            for k, gam in enumerate(GAMMAS):
                a, lat, out = _frame(runs[form]["x"][:, k * s + i], x0, u, e)
                y = np.hypot(lat, out) if centred else lat
                ax.plot(np.r_[0.0, a], np.r_[0.0, y], linewidth=1.2, label=f"γ = {gam:g}",
                        zorder=2, **styles[k])
            _obstacle_patch(ax, pf["frac"][i] * pf["length"][i], pf["offset"][i],
                            pf["radius"][i])
            _finish_panel(ax, pf["length"][i], f"{form.split(', ')[1]}, offset {GROUPS[g]}",
                          "distance from the line [m]" if centred else
                          "towards the offset [m]" if c == 2 else None)
    _legend_below(fig, axes[0, 0], 5)
    fig.suptitle("Free point, a sphere dead ahead: paths in the plane of the line and the "
                 "offset (β = 20/π; the same scene in every panel)", fontsize=10)
    fig.savefig(path, dpi=150)


def _arm_paths_figure(af, runs, s, path):
    """The end effector of one Gen3 scene at several offsets, projected on the plane of the
    straight line and the offset (top) and on the plane perpendicular to it (bottom):
    EE-only and safety layer, both gammas, and the obstacle-free path."""
    n = af["kept"]
    cols = [OFFSETS.index(o) for o in PATH_OFFSETS]
    fig = figure((3.0 * len(cols), 6.0))
    axes = fig.subplots(2, len(cols), squeeze=False)
    styles = {("Gen3, EE only (seed)", 0): dict(color="C0", linestyle="-", marker="o"),
              ("Gen3, EE only (seed)", 1): dict(color="C1", linestyle="--", marker="s"),
              ("Gen3, safety layer", 0): dict(color="C2", linestyle="-", marker="^"),
              ("Gen3, safety layer", 1): dict(color="C3", linestyle="--", marker="v")}
    free = runs["Gen3, EE only (seed)"]["x"][:, len(GAMMAS) * s]  # base scene 0, no sphere
    for c, g in enumerate(cols):
        i = g * n  # base scene 0 at this offset
        x0, u, e = af["x0"][i], af["u"][i], af["e"][i]
        centre = _frame(af["centre"][i], x0, u, e)
        free_frame = _frame(free, x0, u, e)
        for row in (0, 1):
            ax = axes[row, c]
            ax.plot(np.r_[0.0, free_frame[0]], np.r_[0.0, free_frame[1 + row]], color="0.4",
                    linewidth=0.9, linestyle=":", label="no sphere (EE only)", zorder=1)
            for (name, k), st in styles.items():
                fr = _frame(runs[name]["x"][:, k * s + i], x0, u, e)
                ax.plot(np.r_[0.0, fr[0]], np.r_[0.0, fr[1 + row]], linewidth=1.1,
                        markevery=(8 * (k + 1), 40), markersize=3.5, zorder=2,
                        label=f"{name.split(', ')[1]}, γ = {GAMMAS[k]:g}", **st)
            _obstacle_patch(ax, centre[0], centre[1 + row], af["radius"][i])
            _finish_panel(ax, float(np.linalg.norm(af["goal"][i] - x0)),
                          f"offset {_label(OFFSETS[g])}" + ("" if row == 0 else
                                                           ", seen from the side"),
                          ("towards the offset [m]", "perpendicular to both [m]")[row]
                          if c == 0 else None)
    _legend_below(fig, axes[0, 0], 4)
    fig.suptitle("Gen3 end effector, a sphere dead ahead on its path (eq. 6, β = 20/π; the "
                 "same scene in every panel; frame: the straight start-goal line)",
                 fontsize=10)
    fig.savefig(path, dpi=150)


def _rates_figure(summary, path):
    """Contact rate, stall rate and median minimum clearance vs offset; points left, arm
    right (solid: any link; dotted, hollow: the end-effector point alone)."""
    fig = figure((12.0, 8.4))
    axes = fig.subplots(3, 2, sharex="col", squeeze=False)
    keys = (("contact_rate", "contact rate"), ("stall_rate", "stall rate (not within 1 cm)"),
            (("min_clearance_m", "median"), "median min clearance [m]"))
    ee_keys = {0: "ee_point_contact_rate", 2: ("ee_point_min_clearance_m", "median")}
    markers = "os^vDP*X"
    value = lambda row, key: row[key[0]][key[1]] if isinstance(key, tuple) else row[key]  # noqa: E731
    for col, prefix in enumerate(("point", "Gen3")):
        names = [k for k in summary if k.startswith(prefix)]
        for j, name in enumerate(names):
            labels = list(summary[name])
            xs = np.arange(len(labels)) + 0.06 * (j - (len(names) - 1) / 2)  # no hidden marker
            rows = [summary[name][lab] for lab in labels]
            for r, (key, ylabel) in enumerate(keys):
                ax = axes[r, col]
                ax.plot(xs, [value(row, key) for row in rows], marker=markers[j % len(markers)],
                        linewidth=1.0, markersize=5, color=f"C{j}",
                        label=name + (", any link" if col else ""))
                if col and r in ee_keys:
                    ax.plot(xs, [value(row, ee_keys[r]) for row in rows], linestyle=":",
                            marker=markers[j % len(markers)], markerfacecolor="none",
                            linewidth=1.0, markersize=5, color=f"C{j}",
                            label=name + ", end-effector point")
                ax.set_ylabel(ylabel, fontsize=8)
                ax.grid(True, alpha=0.3)
            axes[2, col].axhline(0.0, color="r", linestyle="--", linewidth=0.8)
            axes[2, col].set_xticks(np.arange(len(labels)), labels, rotation=30, fontsize=7)
        axes[2, col].set_xlabel("lateral offset of the sphere's centre from " + (
            "the straight line", "the end effector's obstacle-free path")[col])
        for r in range(2):
            axes[r, col].set_ylim(-0.05, 1.05)
        axes[0, col].legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.02), ncol=2)
    fig.suptitle("A sphere dead ahead: contacts and stalls vs lateral offset (each marker "
                 "a rate over the scenes at that offset)", fontsize=10)
    fig.savefig(path, dpi=150)


def _direction_figure(pf, af, point_runs, arm_runs, n_point, s, s_arm, path):
    """Angle between successive steering accelerations over time (top) and |p| (bottom) for
    a few offsets: the eq. 6 point (both gammas, base draw 0) and the Gen3 end effector with
    the safety layer (gamma = 35, base scene 0). Shaded: the steps the point spends inside
    the sphere, or crosses it between two samples (its closest surface point then jumps, and
    so does p's direction)."""
    cases = [("0 (axis-aligned)", 0, None)] + [
        (_label(o), 1 + OFFSETS.index(o), OFFSETS.index(o)) for o in TRACE_OFFSETS]
    fig = figure((3.2 * len(cases), 5.6))
    axes = fig.subplots(2, len(cases), sharex=True, squeeze=False)
    run = point_runs["point, eq. 6"]
    t = np.arange(run["f"].shape[0]) * ARM_DT  # field k acts in step k, from t = k dt
    for c, (label, g, ga) in enumerate(cases):
        i = g * n_point
        series = [(f"point, γ = {gam:g}", run["f"][:, k * s + i],
                   np.concatenate([pf["x0"][i][None], run["x"][:-1, k * s + i]]),
                   pf["centre"][i], pf["radius"][i], f"C{k}", "os"[k])
                  for k, gam in enumerate(GAMMAS)]
        if ga is not None:
            j = ga * af["kept"]
            arm = arm_runs["Gen3, safety layer"]
            series.append((f"Gen3 end effector, safety layer, γ = {GAMMAS[0]:g}", arm["f"][:, j],
                           np.concatenate([af["x0"][j][None], arm["x"][:-1, j]]),
                           af["centre"][j], af["radius"][j], "C2", "^"))
        for name, f, x, centre, radius, color, marker in series:
            angle, _ = direction_change(f[:, None])
            axes[0, c].plot(t[1:], angle[:, 0], color=color, marker=marker, markersize=2.5,
                            linewidth=0.6, label=name, zorder=2)
            norm = np.linalg.norm(np.asarray(f, np.float64), axis=-1)
            axes[1, c].plot(t, np.where(norm > 0, norm, np.nan), color=color, linewidth=1.0,
                            label=name, zorder=2)
            inside = segment_clearance(np.concatenate([x, x[-1:]]), centre, radius) < 0
            for r in range(2):
                axes[r, c].fill_between(t, 0, 1, where=inside, color=color, alpha=0.15,
                                        transform=axes[r, c].get_xaxis_transform(), zorder=0,
                                        linewidth=0)
        axes[0, c].set_title(f"offset {label}", fontsize=9)
        axes[0, c].set_ylim(-5, 185)
        axes[1, c].set_yscale("log")
        axes[1, c].set_xlabel("time [s]")
        axes[1, c].set_xlim(0, min(2.0, t[-1]))
        for r in range(2):
            axes[r, c].grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("turn of p between steps [deg]")
    axes[1, 0].set_ylabel("|p| [m/s²] (0 not drawn)")
    from matplotlib.patches import Patch

    handles, labels = axes[0, -1].get_legend_handles_labels()
    handles.append(Patch(color="C0", alpha=0.15))
    labels.append("shaded: inside the sphere (the line's colour)")
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle("Direction of the steering term from step to step (eq. 6, β = 20/π)",
                 fontsize=10)
    fig.savefig(path, dpi=150)


if __name__ == "__main__":
    main()
