"""Tunes the gains the demo ships, on the demo's own scenario family.

The family is the `jaxdmp demo` world perturbed: every obstacle jittered (2 cm), the rising
sphere's position (4 cm) and speed (+-25 %), the goal (3 cm) and the start pose (0.05 rad).
Training and held-out scenes come from disjoint keys. Gains start from the best hand-set ones
(gamma 500, beta 4, repulsion 3 m/s, margin 0.15 m) and gamma, beta, repulsion and margin are
tuned by Adam through the whole-arm Gen3 rollout. Writes `tuned_gains.json` in the format
`jaxdmp/data/tuned_gains.json` ships (copy it there to ship it), with the held-out figures.

    python -m experiments.tune_demo --out out/experiments/tune_demo [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

import jaxdmp
from jaxdmp import demo
from jaxdmp import scenarios as S
from jaxdmp import tuning as T
from jaxdmp.control import ControlConfig

HAND = dict(gamma=500.0, beta=4.0, distance_decay=0.0, repulsion=3.0, margin=0.15)
STEPS, DT = 200, demo.DT


def demo_sampler(batch: int):
    """key -> (Scenario, ScenarioInfo): perturbed demo worlds (traceable, fixed shapes)."""
    q0, goal, caps, vel = demo.demo_world(STEPS)
    a, b, r = (jnp.asarray(v, jnp.float32) for v in (caps.a, caps.b, caps.radius))
    n_obs = r.shape[0]
    goal_end = jnp.asarray(goal[-1], jnp.float32)  # the sliding goal's end (tuning proxy)

    def sample(key):
        k = jax.random.split(key, 5)
        jit = 0.02 * jax.random.normal(k[0], (batch, n_obs, 3))
        jit = jit.at[:, -1, :2].multiply(2.0)  # the rising sphere moves more
        speed = 1.0 + 0.25 * jax.random.uniform(k[1], (batch, 1, 1), minval=-1.0, maxval=1.0)
        v = jnp.broadcast_to(jnp.asarray(vel, jnp.float32), (batch, n_obs, 3)) * speed
        g = goal_end + 0.03 * jax.random.normal(k[2], (batch, 3))
        q = jnp.asarray(q0, jnp.float32) + 0.05 * jax.random.normal(k[3], (batch, 7))
        caps_b = jaxdmp.Capsule(a + jit, b + jit, jnp.broadcast_to(r, (batch, n_obs)))
        obs = jaxdmp.Obstacles(caps_b, jnp.ones((batch, n_obs), bool))
        sc = jaxdmp.Scenario(q[:, None], g[:, None], jnp.zeros((batch, 1, 3)), obs, v, None)
        info = S.ScenarioInfo(jnp.zeros(batch, jnp.int32),
                              jnp.linalg.norm(g - goal[0], axis=-1)[:, None],
                              jnp.full(batch, n_obs), jnp.ones((batch, 1), bool))
        return sc, info

    return sample


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/experiments/tune_demo")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--iterations", type=int, default=None, help="optimisation steps")
    p.add_argument("--batch", type=int, default=32, help="training scenes per step")
    p.add_argument("--lr", type=float, default=1e-2, help="Adam learning rate")
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    iterations = args.iterations or (10 if args.quick else 150)
    batch, test_n = (4, 8) if args.quick else (args.batch, 128)

    arm = jaxdmp.kinova_gen3_arm()
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    config = ControlConfig(avoidance="push")
    start = jaxdmp.gains(**HAND, dtype=jnp.float32)
    # tune() draws its mini-batch keys from the train chain of split_key; held-out scenes
    # come from the test chain, which never meets it.
    test = demo_sampler(test_n)(S.split_key(0, "test", "static"))
    t0 = time.perf_counter()
    res = T.tune(dmp, demo_sampler(batch), STEPS, DT, iterations=iterations, arm=arm,
                 config=config, gains=start, params=("gamma", "beta", "repulsion", "margin"),
                 optimizer=optax.adam(args.lr), seed=0, progress=not args.quick)
    tune_s = time.perf_counter() - t0
    rows = {}
    for name, g in (("published", jaxdmp.gains(gamma=jaxdmp.field.GAMMA_PYDMP)), ("hand", start),
                    ("tuned", res.gains)):
        ev = T.evaluate(dmp, g, test, STEPS, DT, arm=arm, config=config)
        rows[name] = {"collision_rate": float(ev.collision_rate), "loss": float(ev.loss),
                      "min_clearance_m": float(np.min(np.asarray(ev.min_clearance)))}
    tuned = {k: float(np.asarray(getattr(res.gains, k))) for k in HAND}
    for name, row in rows.items():
        print(f"{name:10s} collision rate {row['collision_rate']:.3f}  loss {row['loss']:.3f}"
              f"  worst clearance {row['min_clearance_m']:+.3f} m")
    print("tuned gains:", tuned, f"({tune_s:.1f} s)")
    record = {
        "source": (f"gradient-tuned by experiments/tune_demo.py ({iterations} Adam steps, "
                   f"mini-batches of {batch} perturbed demo worlds, Gen3 whole-arm, "
                   f"{STEPS} steps of {DT} s, Adam lr {args.lr}) from the hand-set gains "
                   f"{HAND}; held-out "
                   f"({test_n} scenes): " + "; ".join(
                       f"{k} collision rate {v['collision_rate']:.3f}, loss {v['loss']:.3f}"
                       for k, v in rows.items())),
        "gains": tuned,
        "config": {"avoidance": "push"},
        "held_out": rows,
        "units": {"gamma": "tau v' per (m/s)", "beta": "1/rad", "distance_decay": "1/m",
                  "repulsion": "m/s", "margin": "m"},
    }
    with open(os.path.join(args.out, "tuned_gains.json"), "w") as f:
        json.dump(record, f, indent=2)
    print("wrote", os.path.join(args.out, "tuned_gains.json"))
    return record


if __name__ == "__main__":
    main()
