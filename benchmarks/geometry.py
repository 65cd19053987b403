"""Capsule distance kernels: ns per pair for links (B, 7) x obstacles (B, 64), B = 1024.

Run: `python -m benchmarks.geometry`. float32; nearest obstacle per link with its separation
(witness points and normal of the winner), against the NumPy vectorised version of the same
algorithm in the same process; compile time apart; and the latency of one pair.
"""

from __future__ import annotations

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

import jaxdmp
from benchmarks import numpy_reference, timing


def scene(B=1024, L=7, O=64, seed=0, dtype=np.float32):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (B, L, 3)).astype(dtype)
    b = (a + rng.normal(0, 0.2, (B, L, 3))).astype(dtype)
    r = np.full((B, L), 0.05, dtype)
    c = rng.uniform(-1, 1, (B, O, 3)).astype(dtype)
    rc = rng.uniform(0.02, 0.2, (B, O)).astype(dtype)
    return a, b, r, c, rc


def main(B=1024, L=7, O=64, quick=False) -> dict:
    a, b, r, c, rc = scene(B, L, O)
    links = jaxdmp.Capsule(jnp.asarray(a), jnp.asarray(b), jnp.asarray(r))
    obstacles = jaxdmp.sphere(jnp.asarray(c), jnp.asarray(rc))
    pairs = B * L * O
    repeats = 5 if quick else 20

    nearest = jax.jit(lambda x, y: jaxdmp.nearest(x, y))
    t_jax = timing.compile_and_time(nearest, links, obstacles, repeats=repeats)

    def numpy_nearest():
        return numpy_reference.nearest(a, b, r, c, c, rc)

    t_np = timing.timed_calls(numpy_nearest, repeats=3 if quick else 5)

    # Agreement of the two (same algorithm, float32 each).
    got = nearest(links, obstacles)
    idx_np, d_np = numpy_nearest()
    agree = float(np.max(np.abs(np.asarray(got.separation.distance) - d_np)))

    # One pair, one jitted call (what a real-time loop over one arm pays per query).
    x1 = jaxdmp.Capsule(jnp.zeros(3, jnp.float32), jnp.ones(3, jnp.float32),
                        jnp.float32(0.05))
    y1 = jaxdmp.sphere(jnp.full(3, 2.0, jnp.float32), jnp.float32(0.1))
    single = jax.jit(lambda x, y: jaxdmp.separation(x, y))
    t_single = timing.compile_and_time(single, x1, y1, repeats=200)
    t_single_api = timing.timed_calls(lambda: jax.block_until_ready(jaxdmp.separation(x1, y1)),
                                      repeats=200)

    rows = [
        {"impl": "jaxdmp.nearest (jit)", "ms": t_jax["median_s"] * 1e3,
         "ns_per_pair": t_jax["median_s"] / pairs * 1e9, "compile_s": t_jax["compile_s"]},
        {"impl": "numpy vectorised", "ms": float(np.median(t_np)) * 1e3,
         "ns_per_pair": float(np.median(t_np)) / pairs * 1e9, "compile_s": 0.0},
    ]
    result = {
        "env": timing.environment(),
        "shape": {"B": B, "links": L, "obstacles": O, "pairs": pairs, "dtype": "float32"},
        "rows": rows,
        "speedup_vs_numpy": rows[1]["ms"] / rows[0]["ms"],
        "max_abs_diff_vs_numpy_m": agree,
        "single_pair_us_jitted": t_single["median_s"] * 1e6,
        "single_pair_us_public_api": float(np.median(t_single_api)) * 1e6,
    }
    print(timing.table(rows, ["impl", "ms", "ns_per_pair", "compile_s"]))
    print(f"speed-up vs numpy: {result['speedup_vs_numpy']:.1f}x; "
          f"max |d_jax - d_numpy| = {agree:.2e} m")
    print(f"single pair: {result['single_pair_us_jitted']:.1f} us (jitted call), "
          f"{result['single_pair_us_public_api']:.1f} us (public API with validation)")
    return result


if __name__ == "__main__":
    res = main(quick="--quick" in sys.argv)
    if "--json" in sys.argv:
        print(json.dumps(res, indent=2))
