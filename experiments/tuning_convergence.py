"""New: does gradient tuning of the Gen3 converge? The unclipped run against the default.

The setting a user tried first (issue 20): `tune` on the Gen3 with whole-arm avoidance
(`--avoidance push`, the null-space push the report used; `safe` for the safety layer),
32-scene mini-batches of 300 steps of 0.01 s from the static family, gamma, beta, repulsion
and margin by Adam (lr 3e-2), 40 iterations, from the hand-set gains (gamma 500, beta 4,
repulsion 3 m/s, margin 0.15 m). Two runs on the same mini-batches: `clip_norm=None` (Adam
on the raw gradient: what `tune` did before) and the default (the gradient scaled to norm 1 by
`tuning.clip_by_robust_global_norm`). Both are evaluated on 64 held-out scenes every 5
iterations. Reports per run: the gradient norms, skipped and all-zero updates, the last
iteration at which any tuned value changed, and the held-out loss and collision rate.

    python -m experiments.tuning_convergence --out out/experiments/tuning_convergence [--quick]

Writes convergence.json and convergence.png.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import numpy as np
import optax

import jaxdmp
from experiments._common import report
from jaxdmp import scenarios as S
from jaxdmp import tuning as T
from jaxdmp.control import ControlConfig

RESULT_JSON = "convergence.json"  # (not NAME.json: the committed results' name)
HAND = dict(gamma=500.0, beta=4.0, repulsion=3.0, margin=0.15)
PARAMS = ("gamma", "beta", "repulsion", "margin")


# Headlines (experiments/check.py): the clipped run's held-out collision rate at iterations
# 5 and 20 (the README's 0.42 and 0.30) and the raw run's from 25 (0.375). Seeded batches,
# deterministic: a rate's tolerance is below one scene of 64.
HEADLINES = {
    "runs.clipped (default).held_out_collision_rate.4": 0.01,  # fraction of 64 scenes
    "runs.clipped (default).held_out_collision_rate.19": 0.01,  # fraction of 64 scenes
    "runs.unclipped (before).held_out_collision_rate.24": 0.01,  # fraction of 64 scenes
}


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m experiments.tuning_convergence",
                                description=__doc__.strip().splitlines()[0])
    p.add_argument("--out", default=os.path.join("out", "experiments", "tuning_convergence"))
    p.add_argument("--quick", action="store_true", help="4 iterations of 4 scenes, 40 steps")
    p.add_argument("--avoidance", default="push", choices=("push", "safe"))
    p.add_argument("--iterations", type=int, default=None)
    return p.parse_args(argv)


def last_change(values: np.ndarray) -> int:
    """The last iteration (1-based step count) after which a tuned value still changed."""
    moved = np.flatnonzero(np.any(np.diff(values, axis=0) != 0, axis=1))
    return int(moved[-1] + 1) if moved.size else 0


def main(argv=None) -> dict:
    args = parse(argv)
    os.makedirs(args.out, exist_ok=True)
    started = time.perf_counter()
    arm = jaxdmp.kinova_gen3_arm()
    batch, held_n, steps = (4, 8, 40) if args.quick else (32, 64, 300)
    iterations = args.iterations or (4 if args.quick else 40)
    every = 2 if args.quick else 5
    pool = S.arm_scenarios(arm, 256 if not args.quick else 16, seed=3, split="train",
                           family="static")
    held = S.arm_scenarios(arm, held_n, seed=3, split="test", family="static")
    dmp = jaxdmp.dmp_params(dim=3)
    config = ControlConfig(avoidance=args.avoidance)
    start = jaxdmp.gains(**HAND)
    runs = {}
    for name, clip in (("unclipped (before)", None), ("clipped (default)", 1.0)):
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = T.tune(dmp, pool, steps, 0.01, iterations=iterations, arm=arm, config=config,
                         gains=start, params=PARAMS, optimizer=optax.adam(3e-2),
                         batch_size=batch, seed=0, clip_norm=clip, held_out=held,
                         eval_every=every, progress=False)
        h = res.history
        values = np.stack([h[k] for k in PARAMS], axis=1)
        runs[name] = {
            "seconds": time.perf_counter() - t0, "compile_s": res.compile_s,
            "grad_norm": h["grad_norm"].tolist(), "skipped": int(np.sum(h["skipped"])),
            "zero_updates": int(np.sum(h["zero_update"])),
            "last_change": last_change(values),
            "values": {k: h[k].tolist() for k in PARAMS},
            "training_loss": h["loss"].tolist(),
            "held_out_loss": h["held_out_loss"].tolist(),
            "held_out_collision_rate": h["held_out_collision_rate"].tolist(),
            "held_out_start": res.held_out_start,
            "best_iteration": res.best_iteration,
            "tuned": {k: float(np.asarray(getattr(res.gains, k))) for k in PARAMS},
            "warnings": [str(w.message) for w in caught],
        }
        r = runs[name]
        print(f"{name}: grad norm {np.nanmin(h['grad_norm']):.3g}..{np.nanmax(h['grad_norm']):.3g}"
              f", skipped {r['skipped']}, zero updates {r['zero_updates']}, values last "
              f"changed after step {r['last_change']} of {iterations}; held-out loss "
              f"{r['held_out_start']['loss']:.3f} -> best {np.nanmin(h['held_out_loss']):.3f}"
              f" (collision rate {r['held_out_start']['collision_rate']:.3f} -> "
              f"{np.nanmin(h['held_out_collision_rate']):.3f}); {r['seconds']:.0f} s",
              flush=True)
    data = {"setting": {"arm": "Gen3", "avoidance": args.avoidance, "family": "static",
                        "batch": batch, "steps": steps, "dt": 0.01, "iterations": iterations,
                        "held_out": held_n, "eval_every": every, "params": list(PARAMS),
                        "start": HAND, "optimizer": "adam(3e-2)"},
            "runs": runs, "seconds": time.perf_counter() - started}
    figure = os.path.join(args.out, "convergence.png")
    plot(runs, iterations, every, figure)
    return report("tuning_convergence", args.out, data, [figure], started,
                  stem=RESULT_JSON.removesuffix(".json"), echo=False)


def plot(runs, iterations, every, save):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 4, figsize=(17, 3.8))
    steps = np.arange(1, iterations + 1)
    for (name, r), marker in zip(runs.items(), ("o", "s"), strict=True):
        n = len(r["grad_norm"])
        ax[0].semilogy(steps[:n], np.maximum(r["grad_norm"], 1e-12), marker=marker, ms=3,
                       label=name)
        g = np.asarray(r["values"]["gamma"])
        ax[1].plot(steps[:n], g, marker=marker, ms=3, label=name)
        for k, axis in (("held_out_loss", ax[2]), ("held_out_collision_rate", ax[3])):
            v = np.asarray(r[k], float)
            at = np.flatnonzero(np.isfinite(v))
            start = r["held_out_start"]["loss" if k == "held_out_loss" else "collision_rate"]
            axis.plot(np.concatenate([[0], steps[at]]), np.concatenate([[start], v[at]]),
                      marker=marker, ms=4, label=name)
    ax[0].set(title="gradient norm (before clipping)", xlabel="iteration")
    ax[1].set(title="gamma (before each step)", xlabel="iteration")
    ax[2].set(title=f"held-out loss (every {every})", xlabel="iteration")
    ax[3].set(title="held-out collision rate", xlabel="iteration", ylabel="fraction")
    ax[3].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    fig.savefig(save, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
