"""Capsule distance kernels: ns per pair for links (B, 7) x obstacles (B, 64), B = 1024.

Run: `python -m benchmarks.geometry`. float32; nearest obstacle per link with its separation
(witness points and normal of the winner), against the NumPy vectorised version of the same
algorithm in the same process; every pair's separation with witnesses, as a user writes it
first (`jaxdmp.separation(links[:, :, None], obstacles[:, None, :])`) and as
`pairwise_separation`, beside a naive JAX segment-segment kernel with witnesses (Ericson's
clamped normal equations, no degenerate-case handling, no overflow scaling: the peer a user
would write); compile time apart; and the latency of one pair.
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


def naive_separation(x, y):
    """The naive JAX kernel: (..., 3) arrays, clamped normal equations, witnesses and normal."""
    p1, q1, r1, p2, q2, r2 = x.a, x.b, x.radius, y.a, y.b, y.radius
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = jnp.sum(d1 * d1, -1), jnp.sum(d2 * d2, -1)
    b, c, f = jnp.sum(d1 * d2, -1), jnp.sum(d1 * r, -1), jnp.sum(d2 * r, -1)
    den = a * e - b * b
    s = jnp.clip(jnp.where(den > 1e-12, (b * f - c * e) / jnp.where(den > 1e-12, den, 1.0), 0.0),
                 0.0, 1.0)
    t = jnp.clip((b * s + f) / jnp.maximum(e, 1e-12), 0.0, 1.0)
    s = jnp.clip((b * t - c) / jnp.maximum(a, 1e-12), 0.0, 1.0)
    c1, c2 = p1 + s[..., None] * d1, p2 + t[..., None] * d2
    gap = c2 - c1
    norm = jnp.sqrt(jnp.sum(gap * gap, -1) + 1e-30)
    n = gap / norm[..., None]
    return norm - r1 - r2, c1 + r1[..., None] * n, c2 - r2[..., None] * n, n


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

    # Every pair with witnesses: the public call by broadcasting, pairwise_separation, the
    # naive peer (all (B, L, O) outputs).
    lx = jax.tree.map(lambda v: v[:, :, None], links)
    oy = jax.tree.map(lambda v: v[:, None, :], obstacles)
    all_pairs = {
        "jaxdmp.separation, all pairs (broadcast)": (jaxdmp.separation, (lx, oy)),
        "jaxdmp.geometry.pairwise_separation": (jaxdmp.geometry.pairwise_separation,
                                                (links, obstacles)),
        "naive JAX kernel with witnesses (jit)": (jax.jit(naive_separation), (lx, oy)),
    }
    t_all = {k: timing.compile_and_time(f, *args, repeats=repeats)
             for k, (f, args) in all_pairs.items()}
    exact = jaxdmp.separation(lx, oy).distance
    naive_diff = float(jnp.max(jnp.abs(exact - naive_separation(lx, oy)[0])))

    rows = [
        {"impl": "jaxdmp.nearest (jit)", "ms": t_jax["median_s"] * 1e3,
         "ns_per_pair": t_jax["median_s"] / pairs * 1e9, "compile_s": t_jax["compile_s"]},
        {"impl": "numpy vectorised", "ms": float(np.median(t_np)) * 1e3,
         "ns_per_pair": float(np.median(t_np)) / pairs * 1e9, "compile_s": 0.0},
    ] + [{"impl": k, "ms": t["median_s"] * 1e3, "ns_per_pair": t["median_s"] / pairs * 1e9,
          "compile_s": t["compile_s"]} for k, t in t_all.items()]
    result = {
        "env": timing.environment(),
        "shape": {"B": B, "links": L, "obstacles": O, "pairs": pairs, "dtype": "float32"},
        "rows": rows,
        "speedup_vs_numpy": rows[1]["ms"] / rows[0]["ms"],
        "max_abs_diff_vs_numpy_m": agree,
        "max_abs_diff_naive_vs_exact_m": naive_diff,
        "single_pair_us_jitted": t_single["median_s"] * 1e6,
        "single_pair_us_public_api": float(np.median(t_single_api)) * 1e6,
    }
    print(timing.table(rows, ["impl", "ms", "ns_per_pair", "compile_s"]))
    print(f"speed-up vs numpy: {result['speedup_vs_numpy']:.1f}x; "
          f"max |d_jax - d_numpy| = {agree:.2e} m; naive kernel vs exact {naive_diff:.2e} m")
    print(f"single pair: {result['single_pair_us_jitted']:.1f} us (jitted call), "
          f"{result['single_pair_us_public_api']:.1f} us (public API with validation)")
    return result


if __name__ == "__main__":
    res = main(quick="--quick" in sys.argv)
    if "--json" in sys.argv:
        print(json.dumps(res, indent=2))
