"""New: choosing the gains the library ships, on validation scenes of every Gen3 family.

`experiments.tuning --arm --compare` tunes one gain set per family (static obstacles,
crossing obstacles, moving goal) and each beats every hand-set gain on its own family; the
library ships one set, and multi-arm cells were never tuned on. This script scores the
candidates (the library defaults, the 16 hand-set gains of `experiments.tuning.HAND_GRID`,
the three per-family tuned sets of `--from`, and the library defaults at the tuned DMP
stiffnesses) with the default controller (the whole-arm safety layer) on *validation*
scenes of five families: one arm with static obstacles, crossing obstacles and a moving goal
(256 each), dual-arm cells (64) and 4-arm cells with every arm moving (32), drawn from
split "train" with seed 1000 (`experiments.tuning`'s validation key chain; the benchmark's
held-out scenes are split "test", seed 2026, and are never seen here). Judged as
`benchmarks.avoidance` judges: 400 steps of 0.01 s, float32; contact = any link below 0
clearance at any step (scenes whose contact no controller can avoid, and scenes that start
in contact, left out); goal = every end effector within 1 cm of its goal over the last
0.5 s; per family, the goal rate is over the scenes some candidate reaches without contact.

The rule (`rank`): safety first, as far as these scenes can tell candidates apart: the
candidates whose contact scenes are not significantly more than those of the candidate with
the fewest (paired on the same scenes, all families pooled: a one-sided exact sign test on
the scenes where exactly one of the two touches, 5 %) come first, ordered by the highest
worst-family goal rate, then the highest mean goal rate, then the shortest mean of the
families' median times to goal; the others follow, fewest contacts first. (Contacts alone
ranked first, a candidate 3 contact scenes of 856 ahead of others, none of them significant,
would win while reaching no goal in the 4-arm cells.) Writes
shipped_gains.json (every candidate's figures and the choice) and shipped_gains.png;
`--write` also writes the choice to jaxdmp/data/tuned_gains.json (what
`jaxdmp.shipped.shipped_gains()` / `shipped_dmp()`, the demo and the benchmark's "tuned"
rows load).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

import jaxdmp
from benchmarks.avoidance import DT, scene_metrics, unavoidable
from experiments._common import dump_json, figure, report
from experiments.tuning import (
    HAND_GRID,
    VALIDATION_SEED_OFFSET,
    check_disjoint,
    gains_record,
    stiffer,
)
from jaxdmp import scenarios as S

FROM = os.path.join("experiments", "results", "tuning_arm", "tuned_vs_hand_knee_k.json")
SHIP = os.path.join("jaxdmp", "data", "tuned_gains.json")
FAMILIES = ("static", "crossing", "moving_goal", "dual-arm", "4-arm")
RULE = ("candidates whose contact scenes are not significantly more than the fewest "
        "candidate's (paired, pooled over families, one-sided exact sign test on the "
        "discordant scenes, 5 %) first, by worst-family goal rate, mean goal rate, mean median "
        "time to goal; then the others, fewest contacts first")


# Headlines (experiments/check.py): the chosen set and its scores in the families the README
# cites (crossing contacts, the 4-arm and dual-arm goal rates). Seeded scenes, deterministic
# rollouts: the name and counts exact (a rate's tolerance is below one scene, 1/60).
HEADLINES = {
    "chosen": 0,  # a name: exact
    "scores.tuned moving_goal.crossing.contacts": 0,  # scenes
    "scores.tuned moving_goal.dual-arm.goal_rate": 0.01,  # fraction of reachable scenes
    "scores.tuned moving_goal.4-arm.goal_rate": 0.01,  # fraction of reachable scenes
}


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m experiments.shipped_gains",
                                description=__doc__.strip().splitlines()[0])
    p.add_argument("--out", default=os.path.join("out", "experiments", "shipped_gains"))
    p.add_argument("--quick", action="store_true", help="few scenes, short horizon")
    p.add_argument("--from", dest="source", default=FROM,
                   help="tuned_vs_hand JSON whose per-family tuned gains are candidates "
                        "(default: %(default)s)")
    p.add_argument("--write", action="store_true", help=f"write the choice to {SHIP}")
    return p.parse_args(argv)


def candidates(source: str) -> dict:
    """{name: (gains keywords of jaxdmp.gains, K or None, why)}."""
    import json

    with open(source, encoding="utf-8") as f:
        tuned = json.load(f)
    out = {"library default": ({}, None, "jaxdmp.gains() and dmp_params() defaults")}
    for k, (v, why) in HAND_GRID.items():
        out[k] = ({a: b for a, b in v.items() if a != "K"}, v.get("K"), why)
    for fam, r in tuned["families"].items():
        g = dict(r["tuned_gains"])
        K = g.pop("K")
        out[f"tuned {fam}"] = (g, K, f"tuned on the {fam} family ({os.path.basename(source)}, "
                                     f"commit {tuned['commit'][:7]})")
        out[f"default at K {K:.0f}"] = ({}, K, f"library default gains, the DMP stiffness "
                                               f"tuned on {fam}")
    return out


def scene_sets(arm, quick: bool) -> dict:
    """{family: Scenario} of validation scenes (module docstring)."""
    n1, n2, n4 = (8, 4, 2) if quick else (256, 64, 32)
    seed = VALIDATION_SEED_OFFSET
    kw = dict(seed=seed, split="train", dtype=np.float32)
    sets = {fam: S.arm_scenarios(arm, n1, family=fam, **kw)
            for fam in ("static", "crossing", "moving_goal")}
    sets["dual-arm"] = S.arm_scenarios(arm, n2, family="static", n_arms=2, **kw)
    sets["4-arm"] = S.arm_scenarios(arm, n4, family="static", n_arms=4, moving="both", **kw)
    held_out = {"benchmark": jaxdmp.scenarios.arm_scenarios(arm, n1, seed=2026, split="test",
                                                  family="mixed", dtype=np.float32)}
    check_disjoint({**{k: v for k, v in sets.items() if k in ("static", "crossing",
                                                                "moving_goal")}, **held_out})
    return {k: v[0] for k, v in sets.items()}


def sign_test(more: int, fewer: int) -> float:
    """One-sided exact sign test: P(X >= more) for X ~ Binomial(more + fewer, 1/2), the
    chance that a candidate touches in `more` scenes where the reference does not (and the
    reference in `fewer` where it does not) if both were equally safe."""
    n = more + fewer
    return sum(math.comb(n, k) for k in range(more, n + 1)) / 2.0 ** n


def rank(scores: dict, contacts: dict, level: float = 0.05) -> list:
    """Candidate names, best first (module docstring).

    scores: {name: {family: {"goal_rate": float, "time_to_goal": float or None}}};
    contacts: {name: (N,) bool, every judged scene of every family, the same order for all}.
    """
    total = {n: int(np.sum(c)) for n, c in contacts.items()}
    ref = min(total, key=total.get)
    r = np.asarray(contacts[ref], bool)

    def as_safe(name):
        x = np.asarray(contacts[name], bool)
        return sign_test(int(np.sum(x & ~r)), int(np.sum(r & ~x))) >= level

    def goals(name):
        fams = scores[name].values()
        rates = [f["goal_rate"] for f in fams]
        times = [f["time_to_goal"] if f["time_to_goal"] is not None else np.inf for f in fams]
        return (-min(rates), -float(np.mean(rates)), float(np.mean(times)))
    return sorted(scores, key=lambda n: (not as_safe(n), 0 if as_safe(n) else total[n],
                                         *goals(n)))


def score(arm, cands: dict, sets: dict, steps: int) -> dict:
    """Per candidate and family: contacts, goal rate over the reachable scenes, median time to
    goal, minimum clearance; and per candidate the (N,) contacts of every judged scene."""
    base = jaxdmp.dmp_params(dim=3, dtype=np.float32)
    fixed = {fam: unavoidable(jaxdmp, arm, sc, steps) for fam, sc in sets.items()}
    raw = {}
    for name, (g, K, _) in cands.items():
        gains = jaxdmp.gains(**g, dtype=np.float32)
        dmp = stiffer(base, K)
        raw[name] = {fam: scene_metrics(arm, jaxdmp.rollout(dmp, gains, sc, steps, DT, arm=arm),
                                        sc, steps) for fam, sc in sets.items()}
        print(f"scored {name}", file=sys.stderr, flush=True)
    out = {name: {} for name in cands}
    contacts = {name: [] for name in cands}
    for fam in sets:
        reachable = np.zeros(len(fixed[fam]), bool)
        for name in cands:
            m = raw[name][fam]
            reachable |= m["reached"] & ~m["contact"]
        for name in cands:
            m = raw[name][fam]
            judged = ~fixed[fam] & ~m["start contact"]  # the same scenes for every candidate
            contacts[name].append(m["contact"][judged])
            out[name][fam] = {
                "contacts": int(m["contact"][judged].sum()), "judged": int(judged.sum()),
                "reachable": int(reachable.sum()),
                "goal_rate": float((m["reached"] & reachable).sum() / max(reachable.sum(), 1)),
                "time_to_goal": float(np.nanmedian(m["time to goal"]))
                if m["reached"].any() else None,
                "min_clearance_m": float(np.min(m["min clearance"]))}
    return out, {name: np.concatenate(c) for name, c in contacts.items()}


def _plot(scores: dict, order: list, path: str) -> str:
    fig = figure((7.5, 0.32 * len(order) + 1.6))
    ax = fig.add_subplot()
    rates = np.array([[scores[n][f]["goal_rate"] for f in FAMILIES] for n in order])
    im = ax.imshow(rates, vmin=0.5, vmax=1.0, cmap="viridis", aspect="auto")
    for i, n in enumerate(order):
        for j, f in enumerate(FAMILIES):
            c = scores[n][f]["contacts"]
            ax.text(j, i, f"{rates[i, j]:.2f}" + (f" ({c})" if c else ""), ha="center",
                    va="center", fontsize=7, color="w" if rates[i, j] < 0.8 else "k")
    ax.set_xticks(range(len(FAMILIES)), FAMILIES)
    ax.set_yticks(range(len(order)), [("> " if i == 0 else "") + n for i, n in enumerate(order)])
    ax.set_title("goal rate on validation scenes (contact scenes in brackets), best first")
    fig.colorbar(im, ax=ax, label="goal rate (reachable scenes)")
    fig.savefig(path, dpi=120)
    return path


def main(argv=None) -> dict:
    args = parse(argv)
    started = time.perf_counter()
    os.makedirs(args.out, exist_ok=True)
    arm = jaxdmp.kinova_gen3_arm()
    steps = 250 if args.quick else 400
    cands = candidates(args.source)
    if args.quick:  # a smoke run: the defaults, one hand-set and one tuned set
        cands = {k: v for i, (k, v) in enumerate(cands.items()) if i in (0, 1, len(cands) - 2)}
    sets = scene_sets(arm, args.quick)
    scores, contacts = score(arm, cands, sets, steps)
    order = rank(scores, contacts)
    fewest = min(contacts, key=lambda n: int(contacts[n].sum()))
    tests = {n: sign_test(int(np.sum(contacts[n] & ~contacts[fewest])),
                          int(np.sum(contacts[fewest] & ~contacts[n]))) for n in cands}
    best = order[0]
    g, K, why = cands[best]
    chosen = jaxdmp.gains(**g)
    record = gains_record(chosen, stiffer(jaxdmp.dmp_params(dim=3), K))
    data = {"setting": {
        "steps": steps, "dt": DT, "controller": "ControlConfig() (avoidance='safe')",
        "scenes": {f: int(np.asarray(sc.goal).shape[0]) for f, sc in sets.items()},
        "seed": VALIDATION_SEED_OFFSET, "split": "train",
        "rule": RULE, "candidates_from": args.source},
        "candidates": {k: {"gains": gains_record(jaxdmp.gains(**v[0]),
                                                 stiffer(jaxdmp.dmp_params(dim=3), v[1])),
                           "why": v[2]} for k, v in cands.items()},
        "scores": scores, "fewest_contacts": fewest,
        "sign_test_p_vs_fewest": tests,
        "contact_scenes": {n: np.flatnonzero(c).tolist() for n, c in contacts.items()},
        "order": order, "chosen": best}
    fig = _plot(scores, order, os.path.join(args.out, "shipped_gains.png"))
    data = report("shipped_gains", args.out, data, [fig], started, echo=False)
    rev = data["commit"]
    print(f"{'candidate':24s} " + " ".join(f"{f:>16s}" for f in FAMILIES))
    for n in order:
        print(f"{n:24s} " + " ".join(
            f"{scores[n][f]['goal_rate']:8.3f} ({scores[n][f]['contacts']:2d}/"
            f"{scores[n][f]['judged']:3d})" for f in FAMILIES) + f"  p {tests[n]:.3f}")
    print(f"chosen: {best} {record}")
    if args.write:
        ship = {"source": f"experiments/shipped_gains.py at {rev[:7]}: {best} ({why}); the "
                          "best of the candidates on validation scenes of five Gen3 families "
                          "(see experiments/results/shipped_gains)",
                "gains": {k: record[k] for k in ("gamma", "beta", "xi", "d_safe",
                                                 "d_influence")},
                "dmp": {"K": record["K"], "D": "2 sqrt(K), critically damped"},
                "config": {"avoidance": "safe"},
                "validation": scores[best],
                "units": {"gamma": "tau v' per (m/s)", "beta": "1/rad", "xi": "m/s",
                          "d_safe": "m", "d_influence": "m", "K": "1/s^2"}}
        dump_json(SHIP, ship)
        print(f"wrote {SHIP}", file=sys.stderr)
    return data


if __name__ == "__main__":
    main()
