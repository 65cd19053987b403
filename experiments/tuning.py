"""New: gradient tuning of the steering gains over scenario distributions, held-out check.

The seed tuned gamma by hand (Fig. 4: 0 vs 35) and says the performance "is dependent on the
parameters"; here gamma and beta (and the distance weight; for the arm the whole-arm repulsion
and margin) are tuned by Adam through the differentiable rollout, on fresh mini-batches of
*training* scenes every step, then compared on *held-out* scenes with the seed's gamma = 35 and
the published gamma = 1000, beta = 20/pi. Free point: spheres and capsule bars (radii 2-12 cm)
on and near 0.5-1.5 m straight paths, Hoffmann DMP (K = 156.25, tau = 1 s), dt = 5 ms, 1.5 s;
`--family mixed` adds crossing obstacles and moving goals, one gain set per family.
`--arm`: the Gen3 with whole-arm avoidance, obstacles on the end-effector path and near links.

Writes tuning_curve.png (loss, collision rate and gains per step), before_after_paths.png (a
held-out scene the published gains hit, before and after tuning) and tuned_gains.json (the
gains and the held-out metrics of every gain set), and prints the table.

`--arm --compare`: tuned vs a grid of hand-set gains, per family (static, crossing,
moving_goal), on the Gen3 with the library's default controller (the whole-arm safety layer,
`avoidance="safe"`). Per family: every gain of `HAND_GRID` is evaluated on a training pool
(seed `--seed`, split "train"); the best of them (training loss) is the start of `tune` (gamma,
beta, xi, d_influence and the DMP's K, D following critically, by Adam on mini-batches of that
pool), with early stopping on a
validation set (split "train", seed `--seed` + VALIDATION_SEED_OFFSET: another hash chain, no
scene in common); then every hand-set gain and the tuned gains are scored on the held-out
test scenes (split "test") only: loss (the tuning objective), collision rate, goal rate and
minimum clearance. Writes tuned_vs_hand.json and tuned_vs_hand.png. `--margin M` and
`--goal-weight W` (and `--temperature T`) set `LossWeights(margin=M, goal=W, temperature=T)`
for tuning and for every score (default: the library's `LossWeights()`, margin 3 cm, goal 1,
temperature 5 mm); `--tag NAME` writes
tuned_vs_hand_NAME.json / .png instead. `--train-scenes`, `--validation-scenes` and `--batch`
size the pools and the mini-batch; `--starts K` tunes from each of the K best hand-set gains
on the training pool and keeps the run of the lowest validation loss (a multi-start: with one
start, a training pool that ranks the hand-set gains unlike the test scenes starts tuning in
the wrong basin). Scenes whose contact no controller can avoid (an obstacle moving on its own
into a link no joint moves, `benchmarks.avoidance.unavoidable`) are dropped from every set:
their quadratic clearance penalty would rank the gains by how deep they sink there.
`--clearance-knee K` makes that penalty linear beyond K margins of depth
(`LossWeights.clearance_knee`), so that the few avoidable scenes where a crossing obstacle
catches a link weigh like a few contacts, not like hundreds of clear scenes; `--lr` sets
Adam's step on the log gains (default 0.03).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import time

import jax
import numpy as np
import optax

import jaxdmp
from benchmarks.avoidance import unavoidable
from experiments._common import figure, report, to_json
from jaxdmp import metrics as M
from jaxdmp import plots
from jaxdmp import scenarios as S
from jaxdmp import tuning as T
from jaxdmp.control import ControlConfig

# The JSON of the default run (`--compare` writes tuned_vs_hand[_TAG].json; its committed
# results are in experiments/results/tuning_arm/, from flags the check does not replay).
RESULT_JSON = "tuned_gains.json"


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m experiments.tuning",
                                description=__doc__.strip().splitlines()[0])
    p.add_argument("--out", default=os.path.join("out", "experiments", "tuning"),
                   help="output folder (default: %(default)s)")
    p.add_argument("--iterations", type=int, default=None,
                   help="optimisation iterations (default 200; 40 with --quick; arm 80 / 20)")
    p.add_argument("--quick", action="store_true", help="fewer steps, smaller batches")
    p.add_argument("--arm", action="store_true", help="the Gen3 with whole-arm avoidance")
    p.add_argument("--family", default="static", choices=(*S.FAMILIES, "mixed"),
                   help="scenario family; 'mixed' tunes one gain set per family")
    p.add_argument("--init", default="published", choices=("published", "seed", "hand"),
                   help="starting gains (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of both splits")
    p.add_argument("--compare", action="store_true",
                   help="with --arm: tuned vs the grid of hand-set gains per family (safety "
                        "layer; default iterations 40, 8 with --quick)")
    p.add_argument("--families", nargs="+", default=list(S.FAMILIES), choices=S.FAMILIES,
                   help="--compare: the families to run (default: all)")
    p.add_argument("--test-scenes", type=int, default=None,
                   help="--compare: held-out test scenes per family (default 256; 16 quick)")
    p.add_argument("--margin", type=float, default=None,
                   help="--compare: LossWeights.margin, m, of tuning and scoring (default: "
                        f"the library's, {T.LossWeights().margin:g})")
    p.add_argument("--goal-weight", type=float, default=None,
                   help="--compare: LossWeights.goal of tuning and scoring (default: the "
                        f"library's, {T.LossWeights().goal:g})")
    p.add_argument("--temperature", type=float, default=None,
                   help="--compare: LossWeights.temperature (soft-min and soft-hinge), m "
                        f"(default: the library's, {T.LossWeights().temperature:g})")
    p.add_argument("--clearance-knee", type=float, default=None,
                   help="LossWeights.clearance_knee: the clearance penalty grows linearly "
                        "beyond this many margins of depth (default: the library's, 0 = "
                        "quadratic)")
    p.add_argument("--lr", type=float, default=None,
                   help="--compare: Adam's learning rate on the log gains (default 0.03)")
    p.add_argument("--train-scenes", type=int, default=None,
                   help="--compare: training pool per family (default 64; 16 quick)")
    p.add_argument("--validation-scenes", type=int, default=None,
                   help="--compare: validation set per family (default 64; 8 quick)")
    p.add_argument("--batch", type=int, default=None,
                   help="--compare: tuning mini-batch (default 16; 4 quick)")
    p.add_argument("--starts", type=int, default=1,
                   help="--compare: tune from the K best hand-set gains on the training pool "
                        "and keep the run of the lowest validation loss (default 1)")
    p.add_argument("--tag", default=None,
                   help="--compare: write tuned_vs_hand_TAG.json / .png (default: no suffix)")
    args = p.parse_args(argv)
    if args.compare and not args.arm:
        p.error("--compare needs --arm (the per-family comparison is on the Gen3)")
    compare_only = (args.margin, args.goal_weight, args.temperature, args.tag,
                    args.train_scenes, args.validation_scenes, args.batch)
    if not args.compare and (any(v is not None for v in compare_only) or args.starts != 1):
        p.error("--margin, --goal-weight, --temperature, --tag, --train-scenes, "
                "--validation-scenes, --batch and --starts are options of --arm --compare")
    for name in ("train_scenes", "validation_scenes", "batch", "starts", "test_scenes"):
        v = getattr(args, name)
        if v is not None and v < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1, got {v}")
    if args.margin is not None and not args.margin > 0:
        p.error(f"--margin must be positive, got {args.margin}")
    if args.temperature is not None and not args.temperature > 0:
        p.error(f"--temperature must be positive, got {args.temperature}")
    if args.goal_weight is not None and not args.goal_weight >= 0:
        p.error(f"--goal-weight must be non-negative, got {args.goal_weight}")
    if args.tag is not None and not all(c.isalnum() or c in "-_." for c in args.tag):
        p.error(f"--tag: letters, digits, '-', '_' and '.' only, got {args.tag!r}")
    os.makedirs(args.out, exist_ok=True)
    return args


def setting(args):
    """Sizes and the sampler / held-out set of the run."""
    quick = args.quick
    if args.arm:
        arm = jaxdmp.kinova_gen3_arm()
        cfg = dict(steps=150, dt=0.01, batch=8 if quick else 16, test=32 if quick else 128,
                   iterations=args.iterations or (20 if quick else 80),
                   params=("gamma", "beta", "repulsion", "margin"))
        sampler = functools.partial(S.sample_arm, arm=arm, batch=cfg["batch"],
                                    family=args.family)
        test = S.arm_scenarios(arm, cfg["test"], seed=args.seed, split="test",
                               family=args.family)
        return arm, cfg, sampler, test
    cfg = dict(steps=300, dt=0.005, batch=32 if quick else 64, test=256 if quick else 1024,
               iterations=args.iterations or (40 if quick else 200),
               params=("gamma", "beta", "distance_decay"))
    sampler = functools.partial(S.sample_point, batch=cfg["batch"], family=args.family)
    test = S.point_scenarios(cfg["test"], seed=args.seed, split="test", family=args.family)
    return None, cfg, sampler, test


def gains_json(g: jaxdmp.Gains, keys=("gamma", "beta", "distance_decay", "repulsion",
                                        "margin")) -> dict:
    return {k: np.asarray(getattr(g, k)).tolist() for k in keys}


def gains_record(g: jaxdmp.Gains, dmp: jaxdmp.DMP) -> dict:
    """The compared gains (GAIN_KEYS) and the DMP's K, as floats."""
    return {**gains_json(g, GAIN_KEYS), "K": float(np.asarray(dmp.K))}


def stiffer(dmp: jaxdmp.DMP, K=None) -> jaxdmp.DMP:
    """The DMP with spring constant K and D = 2 sqrt(K) (critically damped); unchanged for
    None."""
    if K is None:
        return dmp
    dtype = np.asarray(dmp.K).dtype
    return dataclasses.replace(dmp, K=np.asarray(K, dtype), D=np.asarray(2.0 * np.sqrt(K), dtype))


def main(argv=None) -> dict:
    args = parse(argv)
    if not os.environ.get("JAXDMP_NO_CACHE"):  # the CLI's convention: JAXDMP_CACHE_DIR moves it
        jaxdmp.enable_compilation_cache()
    if args.compare:
        return compare(args)
    started = time.perf_counter()
    arm, cfg, sampler, (test, info) = setting(args)
    multi = args.family == "mixed"
    n_fam = len(S.FAMILIES) if multi else 1
    dmp = jaxdmp.dmp_params(dim=3)
    config = ControlConfig(avoidance="push")
    baselines = {"seed": jaxdmp.gains(gamma=jaxdmp.field.GAMMA_SEED),
                 "published": jaxdmp.gains(gamma=jaxdmp.field.GAMMA_PYDMP),
                 # The best hand-set arm gains found by trial (experiments/README.md).
                 "hand": jaxdmp.gains(gamma=500.0, beta=4.0, repulsion=3.0, margin=0.15)}
    t0 = time.perf_counter()
    res = T.tune(dmp, sampler, cfg["steps"], cfg["dt"], iterations=cfg["iterations"], arm=arm,
                 config=config, gains=baselines[args.init], params=cfg["params"],
                 n_families=n_fam, seed=args.seed)
    tune_s = time.perf_counter() - t0

    ev_kw = dict(arm=arm, config=config)
    rows, trajs = {}, {}
    t0 = time.perf_counter()
    for name, g in baselines.items():
        rows[name] = T.evaluate(dmp, g, test, cfg["steps"], cfg["dt"], **ev_kw)
    rows["tuned"] = T.evaluate(res.dmp, res.gains, test, cfg["steps"], cfg["dt"],
                               family=info.family if multi else None, **ev_kw)
    eval_s = time.perf_counter() - t0
    g_tuned = T.family_gains(res.gains, info.family) if multi else res.gains
    for name, g in (*baselines.items(), ("tuned", g_tuned)):
        trajs[name] = jaxdmp.rollout(dmp, g, test, cfg["steps"], cfg["dt"], arm=arm,
                                     config=config)

    # Table.
    what = "Gen3, whole-arm" if arm is not None else "free point"
    print(f"\nheld-out: {cfg['test']} {what} scenes, family {args.family}, "
          f"{cfg['steps']} steps of {cfg['dt'] * 1e3:g} ms; tuned on {cfg['iterations']} "
          f"mini-batches of {cfg['batch']} training scenes")
    print(f"{'gains':10s} {'collision rate':>15s} {'loss':>9s} {'clearance':>10s} "
          f"{'goal':>8s} {'path':>8s} {'jerk':>8s}  gamma / beta")
    for name, ev in rows.items():
        g = res.gains if name == "tuned" else baselines[name]
        t = ev.terms
        gb = " / ".join(", ".join(f"{v:.4g}" for v in np.atleast_1d(np.asarray(x, float)))
                        for x in (g.gamma, g.beta))
        print(f"{name:10s} {ev.collision_rate:15.3f} {ev.loss:9.3f} {t['clearance']:10.3f} "
              f"{t['goal']:8.3f} {t['path']:8.3f} {t['jerk']:8.3f}  {gb}")
    print(f"tune {tune_s:.1f} s (first step, with compilation, {res.compile_s:.1f} s; "
          f"{res.compiles} compiled step), held-out evaluation {eval_s:.1f} s")

    # Figures.
    hist = res.history
    n_avg = min(10, len(hist["loss"]))
    running = np.convolve(hist["loss"], np.ones(n_avg) / n_avg, mode="valid")
    curves = {"loss": hist["loss"],
              f"loss, mean of {n_avg} steps": np.concatenate([np.full(n_avg - 1, np.nan),
                                                              running]),
              "collision rate": hist["collision_rate"]}
    for k in cfg["params"]:
        curves[k] = hist[k]
    units = {"gamma": "1/s", "beta": "1/rad", "distance_decay": "1/m", "repulsion": "m/s",
             "margin": "m", "collision rate": "fraction"}
    curve = os.path.join(args.out, "tuning_curve.png")
    plots.plot_curve(curves, xlabel="optimisation step (Adam, lr 3e-2)", units=units,
                     logy=("loss", f"loss, mean of {n_avg} steps"),
                     title=f"tuning on training mini-batches ({what}, {args.family})",
                     save=curve)
    clear = {k: np.asarray(tr.clearance).reshape(cfg["steps"], cfg["test"], -1).min(axis=(0, 2))
             for k, tr in trajs.items()}
    # A held-out scene the published gains hit and the tuned avoid, with the fewest obstacles
    # (the clearest picture), the deepest published penetration among those.
    hit = np.flatnonzero((clear["published"] < 0) & (clear["tuned"] > 0.01))
    if not hit.size:
        hit = np.flatnonzero((clear["published"] < 0) & (clear["tuned"] > 0))
    if hit.size:
        n_obs = np.asarray(info.n_obstacles)[hit]
        hit = hit[n_obs == n_obs.min()]
        idx = int(hit[np.argmin(clear["published"][hit])])
    else:
        idx = int(np.argmin(clear["published"]))
    ee = lambda tr: np.asarray(tr.x[:, idx]).reshape(cfg["steps"], -1, 3)[:, 0]  # noqa: E731
    paths = {f"{k} (min clearance {clear[k][idx] * 100:.1f} cm)": ee(tr)
             for k, tr in trajs.items()}
    caps = test.obstacles.capsules[idx]
    arms = None
    start = np.asarray(test.start[idx]) if arm is None else ee(trajs["seed"])[0]
    if arm is not None:
        arms = {"arm at start": arm.kinematics(test.start[idx, 0]).capsules}
    before = os.path.join(args.out, "before_after_paths.png")
    plots.plot_paths_3d(paths, caps, goal=np.asarray(test.goal[idx]).reshape(-1, 3)[0],
                        start=start, obstacle_mask=np.asarray(test.obstacles.mask[idx]),
                        arms=arms, views=((25, -60), (89, -90)), figsize=(13.0, 6.0),
                        title=f"held-out scene {idx}: published vs tuned gains "
                              f"(obstacles at t = 0)", save=before)

    data = {
        "setting": {"what": what, "family": args.family, "init": args.init,
                    "seed": args.seed, **{k: v for k, v in cfg.items()}},
        "gains": {"tuned": gains_json(res.gains),
                  **{k: gains_json(g) for k, g in baselines.items()}},
        "families": list(S.FAMILIES) if multi else [args.family],
        "held_out": {k: {"collision_rate": ev.collision_rate, "loss": ev.loss, **ev.terms}
                     for k, ev in rows.items()},
        "timing_s": {"tune": tune_s, "first_step": res.compile_s, "evaluate": eval_s,
                     "total": time.perf_counter() - started},
        "final_training_loss": float(np.mean(hist["loss"][-10:])),
    }
    if "K" in res.params:
        data["gains"]["tuned"]["K"] = np.asarray(res.dmp.K).tolist()
    print(to_json(data["held_out"]))
    return report("tuning", args.out, data, [curve, before],
                  started, stem=RESULT_JSON.removesuffix(".json"), echo=False)


# ------------------------------------------------------------------ --arm --compare


# The hand-set gains a careful user of the safety layer would try, and why. Fields left out
# keep the library defaults (`jaxdmp.gains()`: xi 0.5 m/s, d_safe 0.02 m, d_influence
# 0.15 m; repulsion / margin / distance_decay are the push's and the point's, unused by "safe").
# d_safe is the safety specification (how close a link may come), so it is fixed, not tuned.
# The gamma / beta that jaxdmp/data/tuned_gains.json shipped when these comparisons were run
# (tuned for the null-space push by tune_demo.py), frozen here so that the grid, and the
# committed tuned_vs_hand results, do not change when the shipped file does.
_SHIPPED = {"gamma": 504.98529052734375, "beta": 3.959476947784424}
HAND_GRID = {
    "seed": (dict(gamma=jaxdmp.field.GAMMA_SEED), "the seed's Fig. 4 gamma = 35, beta = 20/pi"),
    "published": (dict(gamma=jaxdmp.field.GAMMA_PYDMP), "the published gamma = 1000, beta = 20/pi"),
    "shipped": (dict(_SHIPPED), "gamma / beta shipped in jaxdmp/data/tuned_gains.json until "
                                "experiments.shipped_gains (tuned for the push), safety-layer "
                                "defaults"),
    # gamma x beta: the seed's, two in between, the published; beta = 20/pi (a narrow
    # steering cone) and 2 (a wide one: the field acts on obstacles further off the heading).
    "g150 b6.4": (dict(gamma=150.0), "gamma between the seed's and the shipped"),
    "g500 b6.4": (dict(gamma=500.0), "the shipped gamma with the published beta"),
    "g35 b2": (dict(gamma=35.0, beta=2.0), "the seed's gamma, a wide steering cone"),
    "g150 b2": (dict(gamma=150.0, beta=2.0), "gamma x beta grid"),
    "g500 b2": (dict(gamma=500.0, beta=2.0), "gamma x beta grid"),
    "g1000 b2": (dict(gamma=1000.0, beta=2.0), "the published gamma, a wide cone"),
    # The safety layer's two knobs either way, on the shipped gamma / beta.
    "xi 0.25": (dict(_SHIPPED, xi=0.25), "more cautious dampers (half the approach speed)"),
    "xi 1.0": (dict(_SHIPPED, xi=1.0), "more permissive dampers (twice the approach speed)"),
    "d_inf 0.10": (dict(_SHIPPED, d_influence=0.10), "dampers act later (10 cm)"),
    "d_inf 0.25": (dict(_SHIPPED, d_influence=0.25), "dampers act earlier (25 cm)"),
    # What a careful user tries next: the better side of each knob pushed further, and both.
    "xi 0.125": (dict(_SHIPPED, xi=0.125), "a quarter of the default approach speed"),
    "xi 0.25 d_inf 0.25": (dict(_SHIPPED, xi=0.25, d_influence=0.25),
                           "both cautious settings together"),
    # The DMP's own stiffness (K, with D = 2 sqrt(K): critically damped), which tuning tunes.
    "K 300": (dict(_SHIPPED, K=300.0), "a stiffer DMP (K 300 instead of 156), shipped gains"),
}
# The steering gains, the dampers' two knobs and the DMP's stiffness (D follows: critical).
COMPARE_PARAMS = ("gamma", "beta", "xi", "d_influence", "K")
GAIN_KEYS = ("gamma", "beta", "xi", "d_safe", "d_influence")
VALIDATION_SEED_OFFSET = 1000  # validation = split "train" of seed + this (another key chain)
GOAL_TOLERANCE = 0.02  # m: a scene reached its goal when the final goal error is below this
NO_OBSTACLE_SEEN = 1e3  # m: a minimum clearance above this is the no-obstacle sentinel


def compare_setting(args) -> dict:
    """Sizes of the comparison (full, or --quick: a smoke run)."""
    quick = args.quick
    return dict(steps=40 if quick else 150, dt=0.01,
                batch=args.batch or (4 if quick else 16),
                train=args.train_scenes or (16 if quick else 64),
                validation=args.validation_scenes or (8 if quick else 64),
                starts=args.starts,
                test=args.test_scenes or (16 if quick else 256),
                iterations=args.iterations or (8 if quick else 40), eval_every=2 if quick else 5,
                patience=4, lr=args.lr or 3e-2, goal_tolerance=GOAL_TOLERANCE)


def compare_weights(args) -> T.LossWeights:
    """The loss of tuning and of every score: the library's, with --margin / --goal-weight /
    --temperature."""
    over = {k: v for k, v in (("margin", args.margin), ("goal", args.goal_weight),
                              ("temperature", args.temperature),
                              ("clearance_knee", args.clearance_knee)) if v is not None}
    return dataclasses.replace(T.LossWeights(), **over)


def check_disjoint(sets: dict) -> None:
    """No scene (start configuration and goal) of one set appears in another."""
    keys = {}
    for name, (sc, _) in sets.items():
        rows = np.concatenate([np.asarray(sc.start).reshape(sc.goal.shape[0], -1),
                               np.asarray(sc.goal).reshape(sc.goal.shape[0], -1)], axis=1)
        keys[name] = {r.tobytes() for r in rows}
    names = list(keys)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if keys[a] & keys[b]:
                raise RuntimeError(f"scene sets {a} and {b} share {len(keys[a] & keys[b])} "
                                   "scenes")


def _test_metrics(g, dmp, test, cfg, arm, config, weights) -> dict:
    """`evaluate` on the test scenes (loss, collision rate, clearance) and the goal rate
    (`metrics.reached`) and per-scene loss of the same rollout."""
    sc = test[0]
    ev = T.evaluate(dmp, g, sc, cfg["steps"], cfg["dt"], arm=arm, config=config,
                    weights=weights)
    tr = jaxdmp.rollout(dmp, g, sc, cfg["steps"], cfg["dt"], arm=arm, config=config)
    per_scene = np.asarray(T.loss_terms(tr, sc, cfg["dt"], weights).total)
    if not np.isclose(per_scene.mean(), ev.loss, rtol=1e-3, atol=1e-4):
        raise RuntimeError(f"the rollout's loss {per_scene.mean()} is not evaluate's {ev.loss}")
    goal = np.asarray(M.reached(tr, tolerance=cfg["goal_tolerance"]))
    clear = np.asarray(ev.min_clearance)
    seen = clear < NO_OBSTACLE_SEEN  # scenes whose obstacles were all masked out have none
    return {"loss": ev.loss, "collision_rate": ev.collision_rate,
            "goal_rate": float(goal.mean()),
            "goal_rate_5cm": float(np.mean(np.asarray(M.reached(tr, tolerance=0.05)))),
            "final_goal_error_mean_m": float(np.mean(np.asarray(M.goal_error(tr))[-1])),
            "min_clearance_mean_m": float(clear[seen].mean()) if seen.any() else None,
            "min_clearance_worst_m": float(clear.min()),
            "scenes_without_obstacles": int(np.sum(~seen)),
            "colliding_scenes": np.flatnonzero(clear < 0), "terms": ev.terms,
            "per_scene_loss": per_scene}


def _paired(a: np.ndarray, b: np.ndarray) -> dict:
    """Mean per-scene loss difference a - b on the same scenes and its standard error."""
    d = np.asarray(a) - np.asarray(b)
    return {"mean": float(d.mean()), "se": float(d.std(ddof=1) / np.sqrt(d.size)),
            "fraction_lower": float(np.mean(d < 0))}


def _verdict(rows: dict) -> dict:
    """Does "tuned" beat every hand-set gain on the test loss, collision and goal rates?"""
    t = rows["tuned"]
    hand = {k: v for k, v in rows.items() if k != "tuned"}
    out = {}
    for key, better in (("loss", np.less), ("collision_rate", np.less),
                        ("goal_rate", np.greater)):
        not_beaten = [k for k, v in hand.items() if not better(t[key], v[key])]
        worse = [k for k, v in hand.items() if better(v[key], t[key])]
        out[key] = {"beats_every_hand_set": not not_beaten,
                    "at_least_ties_every_hand_set": not worse,
                    "hand_sets_not_beaten": not_beaten, "hand_sets_better": worse,
                    "best_hand_set": (min if better is np.less else max)(
                        hand, key=lambda k: hand[k][key]),
                    }
    return out


def _plot_compare(results: dict, n_test: int, path: str) -> str:
    fams = list(results)
    cols = (("loss", "held-out loss (tuning objective)"), ("collision_rate", "collision rate"),
            ("goal_rate", f"goal rate (final error < {GOAL_TOLERANCE * 100:g} cm)"))
    fig = figure((15.0, 5.0 * len(fams)))
    for i, fam in enumerate(fams):
        rows = results[fam]["test"]
        names = list(rows)
        start = results[fam]["start"]
        colors = ["C3" if n == "tuned" else "C1" if n == start else "C0" for n in names]
        for j, (key, label) in enumerate(cols):
            ax = fig.add_subplot(len(fams), len(cols), i * len(cols) + j + 1)
            vals = [rows[n][key] for n in names]
            ax.barh(np.arange(len(names)), vals, color=colors)
            ax.set_yticks(np.arange(len(names)), names if j == 0 else [""] * len(names),
                          fontsize=8)
            ax.invert_yaxis()
            ax.set_xlabel(label)
            ax.set_xlim(0.0, max(vals) * 1.15 if max(vals) > 0 else 0.05)
            for y, v in enumerate(vals):
                ax.text(v, y, f" {v:.3g}", va="center", fontsize=7)
            ax.grid(True, axis="x", alpha=0.3)
            if j == 1:
                ax.set_title(f"{fam}: {n_test} held-out test scenes "
                             f"(orange: the start of the kept tuning run; red: tuned)",
                             fontsize=10)
    fig.savefig(path, dpi=110)
    return path


def compare(args) -> dict:
    """Tuned vs every hand-set gain of HAND_GRID, per family, on held-out test scenes."""
    started = time.perf_counter()
    cfg = compare_setting(args)
    arm = jaxdmp.kinova_gen3_arm()
    dmp = jaxdmp.dmp_params(dim=3)
    config = ControlConfig()  # the library's default: the whole-arm safety layer
    assert config.avoidance == "safe"
    weights = compare_weights(args)
    stem = "tuned_vs_hand" + (f"_{args.tag}" if args.tag else "")
    print(f"loss weights (tuning and scoring): {dataclasses.asdict(weights)}", flush=True)
    grid = {k: jaxdmp.gains(**{a: b for a, b in v.items() if a != "K"})
            for k, (v, _) in HAND_GRID.items()}
    dmps = {k: stiffer(dmp, v.get("K")) for k, (v, _) in HAND_GRID.items()}
    steps, dt = cfg["steps"], cfg["dt"]
    results, timing = {}, {}
    for fam in args.families:
        t_fam = time.perf_counter()
        sets = {"train": S.arm_scenarios(arm, cfg["train"], seed=args.seed, split="train",
                                         family=fam),
                "validation": S.arm_scenarios(arm, cfg["validation"],
                                              seed=args.seed + VALIDATION_SEED_OFFSET,
                                              split="train", family=fam),
                "test": S.arm_scenarios(arm, cfg["test"], seed=args.seed, split="test",
                                        family=fam)}
        check_disjoint(sets)
        # Scenes whose contact no controller can avoid (an obstacle moving on its own into a
        # link no joint moves: `benchmarks.avoidance.unavoidable`) are dropped from every
        # set: no gain changes them, and their quadratic clearance penalty (a link 3 cm deep
        # costs ~180, a typical scene ~1) outweighs the rest of a 256-scene pool, so the
        # training pool ranked the hand-set gains by how deep they sink where none escapes.
        dropped = {}
        for name, (sc, info) in sets.items():
            bad = unavoidable(jaxdmp, arm, sc, steps)
            dropped[name] = np.flatnonzero(bad)
            if bad.any():
                keep = np.flatnonzero(~bad)
                sets[name] = jax.tree.map(lambda u, keep=keep: u[keep], (sc, info))
        # 1. The hand-set gains ranked by their loss on the training pool: tuning starts from
        # the best (or the `starts` best).
        train_loss = {k: T.evaluate(dmps[k], g, sets["train"], steps, dt, arm=arm,
                                    config=config, weights=weights).loss
                      for k, g in grid.items()}
        ranked = sorted(train_loss, key=train_loss.get)
        print(f"[{fam}] training losses: " + ", ".join(f"{k} {v:.3f}" for k, v in
                                                        train_loss.items())
              + f"; tuning from {', '.join(ranked[:cfg['starts']])}", flush=True)
        # 2. Tune on mini-batches of the training pool, early stopping on validation, from
        # each of the `starts` best hand-set gains; the run of the lowest validation loss
        # (its start included) is kept.
        t0 = time.perf_counter()
        runs = {}
        for name in ranked[:cfg["starts"]]:
            r = T.tune(dmps[name], sets["train"], steps, dt, iterations=cfg["iterations"], arm=arm,
                       config=config, gains=grid[name], params=COMPARE_PARAMS,
                       weights=weights, optimizer=optax.adam(cfg["lr"]),
                       batch_size=cfg["batch"], seed=args.seed, held_out=sets["validation"],
                       eval_every=cfg["eval_every"], patience=cfg["patience"],
                       progress=False)
            val = np.asarray(r.history["held_out_loss"], float)
            best = min(r.held_out_start["loss"], float(np.nanmin(val)) if np.isfinite(
                val).any() else np.inf)
            runs[name] = (r, best)
            print(f"[{fam}] from {name}: {len(r.history['loss'])} steps (first step "
                  f"{r.compile_s:.0f} s), stopped: {r.stopped}, best after "
                  f"{r.best_iteration}; validation {r.held_out_start['loss']:.3f} -> "
                  f"{best:.3f}", flush=True)
        start = min(runs, key=lambda k: runs[k][1])
        res = runs[start][0]
        tune_s = time.perf_counter() - t0
        hist = res.history
        val = np.asarray(hist["held_out_loss"])
        # 3. Every gain set on the held-out test scenes only.
        t0 = time.perf_counter()
        dmps["tuned"] = res.dmp
        rows = {k: _test_metrics(g, dmps[k], sets["test"], cfg, arm, config, weights)
                for k, g in (*grid.items(), ("tuned", res.gains))}
        eval_s = time.perf_counter() - t0
        best_test = min((k for k in rows if k != "tuned"), key=lambda k: rows[k]["loss"])
        results[fam] = {
            "train_loss": train_loss, "start": start,
            "unavoidable_scenes_dropped": dropped,
            "starts": {k: {"best_validation_loss": b, "best_iteration": r.best_iteration,
                           "stopped": r.stopped,
                           "tuned_gains": gains_record(r.gains, r.dmp)}
                       for k, (r, b) in runs.items()},
            "tuned_gains": gains_record(res.gains, res.dmp),
            "tuning": {"iterations_run": len(hist["loss"]), "best_iteration":
                       res.best_iteration, "stopped": res.stopped,
                       "validation_loss_start": res.held_out_start["loss"],
                       "validation_collision_rate_start": res.held_out_start["collision_rate"],
                       "validation_loss": val, "validation_collision_rate":
                       np.asarray(hist["held_out_collision_rate"]),
                       "training_loss": np.asarray(hist["loss"]),
                       "grad_norm": np.asarray(hist["grad_norm"]),
                       "skipped": int(np.sum(hist["skipped"])),
                       **{k: np.asarray(hist[k]) for k in COMPARE_PARAMS}},
            "test": {k: {kk: vv for kk, vv in v.items() if kk != "per_scene_loss"}
                     for k, v in rows.items()},
            "paired_loss_difference": {
                f"tuned - {start} (start)": _paired(rows["tuned"]["per_scene_loss"],
                                                    rows[start]["per_scene_loss"]),
                f"tuned - {best_test} (best hand-set on test)": _paired(
                    rows["tuned"]["per_scene_loss"], rows[best_test]["per_scene_loss"])},
            "test_obstacles_per_scene_mean": float(np.mean(sets["test"][1].n_obstacles)),
        }
        verdict = _verdict(results[fam]["test"])
        diff = _paired(rows["tuned"]["per_scene_loss"], rows[best_test]["per_scene_loss"])
        verdict["loss"]["beats_best_hand_set_by_2_se"] = diff["mean"] + 2 * diff["se"] < 0
        verdict["tuned_is_start"] = res.best_iteration == 0  # no validation improvement
        results[fam]["verdict"] = verdict
        timing[fam] = {"tune_s": tune_s, "first_step_s": res.compile_s, "test_eval_s": eval_s,
                       "total_s": time.perf_counter() - t_fam}
        _print_family(fam, results[fam], grid, dmps)

    fig = _plot_compare(results, cfg["test"], os.path.join(args.out, f"{stem}.png"))
    data = {
        "setting": {"arm": "Kinova Gen3", "controller": "ControlConfig() (avoidance='safe', "
                    "the whole-arm safety layer, library defaults)",
                    "self_rows": config.self_rows, "obstacle_rows": config.obstacle_rows,
                    "qp_iterations": config.qp_iterations, **cfg,
                    "horizon_s": steps * dt, "tuned_params": list(COMPARE_PARAMS),
                    "optimizer": f"adam({cfg['lr']:g}), tune's default clipping to norm 1",
                    "loss_weights": dataclasses.asdict(weights),
                    "loss_weights_options": {"margin": args.margin,
                                             "goal_weight": args.goal_weight,
                                             "temperature": args.temperature,
                                             "clearance_knee": args.clearance_knee,
                                             "tag": args.tag,
                                             "note": "None: the library's LossWeights() "
                                                     "default; the same weights tune and "
                                                     "score (train, validation, test)"},
                    "selection": f"tuning starts from each of the {cfg['starts']} hand-set "
                                 "gains with the lowest loss on the training pool; each "
                                 "tune returns the gains of its best validation loss (its "
                                 "start included), and the run of the lowest validation loss "
                                 "is kept",
                    "unavoidable": "scenes where an obstacle moving on its own touches a link "
                                   "no joint moves (benchmarks.avoidance.unavoidable) are "
                                   "dropped from the training, validation and test sets",
                    "collision": "a scene whose minimum clearance (every link, every step) is "
                                 "below 0",
                    "goal": f"final end-effector goal error below {GOAL_TOLERANCE} m "
                            "(jaxdmp.metrics.reached)"},
        "seeds": {"train": {"seed": args.seed, "split": "train"},
                  "validation": {"seed": args.seed + VALIDATION_SEED_OFFSET, "split": "train"},
                  "test": {"seed": args.seed, "split": "test"},
                  "mini_batches": f"tune(seed={args.seed}) draws from the training pool",
                  "note": "the keys are split_key(seed, split, family): distinct hash chains; "
                          "the script also checks that no scene is shared"},
        "grid": {k: {"gains": gains_record(grid[k], dmps[k]), "why": why}
                 for k, (_, why) in HAND_GRID.items()},
        "families": results,
        "timing_s": {**timing, "total": time.perf_counter() - started},
    }
    return report("tuning", args.out, data, [fig], started, stem=stem, echo=False)


def _print_family(fam: str, r: dict, grid: dict, dmps: dict) -> None:
    print(f"\n== {fam}: held-out test scenes; tuning started from {r['start']} (the kept "
          f"run's start) ==")
    print(f"{'gains':18s} {'gamma':>7s} {'beta':>6s} {'xi':>5s} {'d_inf':>6s} {'K':>6s} "
          f"{'train loss':>10s} {'test loss':>10s} {'collision':>9s} {'goal':>6s} "
          f"{'clear mean':>10s} {'clear min':>9s}  (clearance: over scenes with obstacles)")
    for k, v in r["test"].items():
        g = r["tuned_gains"] if k == "tuned" else gains_record(grid[k], dmps[k])
        gv = [g[n] for n in ("gamma", "beta", "xi", "d_influence", "K")]
        tl = r["train_loss"].get(k, float("nan"))
        print(f"{k:18s} {gv[0]:7.1f} {gv[1]:6.2f} {gv[2]:5.2f} {gv[3]:6.3f} {gv[4]:6.1f} "
              f"{tl:10.3f} "
              f"{v['loss']:10.3f} {v['collision_rate']:9.3f} {v['goal_rate']:6.3f} "
              f"{(v['min_clearance_mean_m'] or np.nan) * 100:8.2f}cm "
              f"{v['min_clearance_worst_m'] * 100:7.2f}cm")
    for k, v in r["paired_loss_difference"].items():
        print(f"  {k}: {v['mean']:+.4f} +- {v['se']:.4f} (SE), lower on "
              f"{v['fraction_lower'] * 100:.0f} % of scenes")
    if r["verdict"]["tuned_is_start"]:
        print(f"  tuning did not improve the validation loss: tuned = {r['start']}")
    for k, v in r["verdict"].items():
        if k == "tuned_is_start":
            continue
        state = ("beats every hand-set gain" if v["beats_every_hand_set"] else
                 "ties the best hand-set gain" if v["at_least_ties_every_hand_set"] else
                 f"is beaten by {', '.join(v['hand_sets_better'])}")
        if k == "loss" and v["beats_every_hand_set"] and not v["beats_best_hand_set_by_2_se"]:
            state += ", within 2 SE of the best (paired)"
        print(f"  {k}: tuned {state} (best hand-set: {v['best_hand_set']})")


if __name__ == "__main__":
    main()
