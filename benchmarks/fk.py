"""Forward kinematics of the Kinova Gen3 (all 9 frames), jaxdmp against pytorch-kinematics.

    python -m benchmarks.fk [--repeats R] [--tune-malloc]
    taskset -c 1 python -m benchmarks.fk    # one core each: robust when the machine is shared

Both run in this process, on the same float32 configurations, with their default thread
pools (both are reported). jaxdmp: one jitted call returning the (N, 9, 4, 4) poses, timed to
`block_until_ready`, compile time reported apart. pytorch-kinematics: `forward_kinematics`
with `end_only=False` under `torch.no_grad()` (a dict of 9 Transform3d of (N, 4, 4)). The two
are timed in alternating blocks, so that load from other processes hits both alike; medians
and minima are reported, with the ratios of both. Goals (issue 3): >= 10x at N = 1e5,
<= 15 us for one configuration.

"jaxdmp donated" is the same FK writing into a donated output buffer (`out=` of
`jaxdmp.forward_kinematics`, here under the caller's `jax.jit(..., donate_argnums=1)`): the
steady state of a loop over large batches, without allocating and faulting in a fresh
57.6 MB output each call. pytorch-kinematics has no output-buffer option.

`--tune-malloc` raises glibc's mmap threshold first (mallopt), so that freed large buffers
are reused instead of being returned to the kernel and faulted in again on the next call; both
libraries' outputs (57.6 MB at N = 1e5) then skip the page faults. Reported separately: it is
a property of the process, not of either library.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import timing

SIZES = (1, 1_000, 100_000)
COLUMNS = ["N", "jaxdmp median ms", "jaxdmp min ms", "jaxdmp donated median ms",
           "jaxdmp donated min ms", "pk median ms", "pk min ms", "speed-up (median)",
           "speed-up (min)", "donated speed-up (median)", "donated speed-up (min)",
           "jaxdmp compile s", "max |diff| vs pk", "donated result equal"]


def tune_malloc() -> bool:
    """Keeps freed large blocks in the heap (glibc only); True on success."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    return bool(libc.mallopt(m_mmap_threshold, 1 << 30)) and bool(
        libc.mallopt(m_trim_threshold, 1 << 30))


def _alternating(calls: dict, block: int, rounds: int) -> dict:
    """Runs each call `block` times in a row, library after library, for `rounds` rounds, so
    that both see the same background load; returns name -> array of wall times (s).

    Blocks rather than call-by-call alternation: torch's OpenMP workers keep spinning for a
    while after each call and would slow whatever runs next."""
    for call in calls.values():
        call()
    times = {name: [] for name in calls}
    for _ in range(rounds):
        for name, call in calls.items():
            call()  # settle after the other library
            for _ in range(block):
                t0 = time.perf_counter()
                call()
                times[name].append(time.perf_counter() - t0)
    return {name: np.asarray(t) for name, t in times.items()}


def main(repeats: int = 15, malloc_tuned: bool = False) -> dict:
    import jaxdmp

    chain = jaxdmp.robots.kinova_gen3()
    results = {"env": timing.environment(), "malloc_tuned": malloc_tuned, "rows": []}
    results["env"]["cpus_available"] = (len(os.sched_getaffinity(0))
                                        if hasattr(os, "sched_getaffinity") else os.cpu_count())
    try:
        import pytorch_kinematics as pk
        import torch
    except ImportError:
        pk = torch = None
    if torch is not None:
        pk_chain = pk.build_serial_chain_from_urdf(
            jaxdmp.robots.urdf_text("gen3_7dof.urdf"), "end_effector_link")
        results["env"]["torch_threads"] = torch.get_num_threads()

    fk = jax.jit(lambda q: jaxdmp.forward_kinematics(chain, q))
    fk_into = jax.jit(lambda q, out: jaxdmp.forward_kinematics(chain, q, out=out),
                      donate_argnums=1)
    for n in SIZES:
        q = np.random.default_rng(n).uniform(-np.pi, np.pi, (n, chain.dof)).astype(np.float32)
        qj = jnp.asarray(q)
        t0 = time.perf_counter()
        compiled = fk.lower(qj).compile()
        compile_s = time.perf_counter() - t0
        out = np.asarray(fk(qj))
        buf = [fk(qj)]

        def donated(qj=qj, buf=buf):
            buf[0] = jax.block_until_ready(fk_into(qj, buf[0]))

        calls = {"jaxdmp": lambda qj=qj: jax.block_until_ready(fk(qj)),
                 "jaxdmp donated": donated}
        row = {"N": n, "jaxdmp compile s": compile_s}
        if torch is not None:
            th = torch.from_numpy(q)

            def pk_call(th=th):
                with torch.no_grad():
                    return pk_chain.forward_kinematics(th, end_only=False)

            ref = pk_call()
            row["max |diff| vs pk"] = float(max(
                np.abs(ref[name].get_matrix().numpy() - out[:, i]).max()
                for i, name in enumerate(chain.frame_names)))
            calls["pk"] = pk_call
        block = max(3, repeats // 3) if n >= 100_000 else (20 if n >= 1000 else 200)
        times = _alternating(calls, block, rounds=3)
        del compiled
        for name, t in times.items():
            row[f"{name} median ms"] = 1e3 * float(np.median(t))
            row[f"{name} min ms"] = 1e3 * float(np.min(t))
        if "pk" in times:
            row["speed-up (median)"] = float(np.median(times["pk"]) / np.median(times["jaxdmp"]))
            row["speed-up (min)"] = float(np.min(times["pk"]) / np.min(times["jaxdmp"]))
            row["donated speed-up (median)"] = float(np.median(times["pk"]) / np.median(
                times["jaxdmp donated"]))
            row["donated speed-up (min)"] = float(np.min(times["pk"]) / np.min(
                times["jaxdmp donated"]))
        row["donated result equal"] = bool(np.array_equal(np.asarray(buf[0]), out))
        results["rows"].append(row)

    # One configuration, one jitted call (q of shape (7,)); and the public function, which adds
    # validation on the Python side before the same kernel.
    q1 = jnp.asarray(np.zeros(chain.dof, np.float32))
    fk1 = jax.jit(lambda q: jaxdmp.forward_kinematics(chain, q))
    jitted = timing.timed_calls(lambda: jax.block_until_ready(fk1(q1)), 3000, 0.5)
    public = timing.timed_calls(
        lambda: jax.block_until_ready(jaxdmp.forward_kinematics(chain, q1)), 3000, 0.5)
    results["single"] = {
        "jitted call median us": 1e6 * float(np.median(jitted)),
        "jitted call min us": 1e6 * float(np.min(jitted)),
        "public call median us": 1e6 * float(np.median(public)),
        "public call min us": 1e6 * float(np.min(public)),
    }
    _print(results)
    return results


def _print(results: dict) -> None:
    env = results["env"]
    print(f"# Gen3 FK, all 9 frames, float32 -- {env.get('processor')}, {env.get('cpu_count')} "
          f"CPUs ({env.get('cpus_available')} available to this process), jax {env.get('jax')}, "
          f"torch {env.get('torch', '-')} "
          f"({env.get('torch_threads', '-')} threads), malloc tuned: {results['malloc_tuned']}")
    print(timing.table(results["rows"], COLUMNS))
    s = results["single"]
    print(f"one configuration: jitted call {s['jitted call median us']:.1f} us median "
          f"({s['jitted call min us']:.1f} min); public forward_kinematics "
          f"{s['public call median us']:.1f} us median ({s['public call min us']:.1f} min)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--tune-malloc", action="store_true")
    args = parser.parse_args()
    tuned = tune_malloc() if args.tune_malloc else False
    main(args.repeats, tuned)
