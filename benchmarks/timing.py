"""Timing helpers shared by the benchmarks: warm-up, block_until_ready, compile time apart."""

from __future__ import annotations

import os
import platform
import time

import jax
import numpy as np


def compile_and_time(fn, *args, repeats: int = 20, min_time: float = 0.2):
    """Times a jitted `fn(*args)`.

    Returns dict(compile_s, median_s, min_s): compile time is the first call (lowering,
    compilation and one run) minus a steady-state run; the steady state is the median over at
    least `repeats` calls and `min_time` seconds, each synchronised with block_until_ready.
    """
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    times = timed_calls(lambda: jax.block_until_ready(fn(*args)), repeats, min_time)
    med = float(np.median(times))
    return {"compile_s": max(first - med, 0.0), "median_s": med, "min_s": float(np.min(times))}


def aot_compile(jitted, *args, **kwargs):
    """Lowers and compiles a jitted function ahead of time: (compiled, compile seconds)."""
    t0 = time.perf_counter()
    compiled = jitted.lower(*args, **kwargs).compile()
    return compiled, time.perf_counter() - t0


def timed_calls(call, repeats: int = 20, min_time: float = 0.2):
    """Wall times of `call()` (after one warm-up call), at least `repeats` and `min_time` s."""
    call()
    times, start = [], time.perf_counter()
    while len(times) < repeats or time.perf_counter() - start < min_time:
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
        if len(times) > 10000:
            break
    return np.asarray(times)


def environment() -> dict:
    """CPU, versions, precision and threads: the header of every benchmark report."""
    info = {
        "platform": platform.platform(),
        "processor": _cpu_name(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "x64": bool(jax.config.jax_enable_x64),
        "float_precision": "float64" if jax.config.jax_enable_x64 else "float32",
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "jax_cpu_async_dispatch": bool(jax.config.values.get("jax_cpu_enable_async_dispatch",
                                                            True)),
        "load_average": load_average(),
        "commit": commit(),
    }
    try:
        import torch

        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
    except ImportError:
        pass
    return info


def commit() -> str | None:
    """The git commit the measured code came from ("+ changes" when the jaxdmp, benchmarks
    or experiments code differs from it; their results/ aside); None outside a git
    checkout."""
    import subprocess

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "jaxdmp", "benchmarks",
                                "experiments", ":(exclude)benchmarks/results",
                                ":(exclude)experiments/results"], cwd=root,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + (" + changes" if dirty else "")


def load_average() -> list[float]:
    """1, 5 and 15 minute load averages (other processes share the CPUs: read figures with it)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return []


def interleaved(calls: dict, repeats: int = 20, min_time: float = 0.2,
                max_time: float = 30.0) -> dict:
    """Times several calls alternately, call by call, so that load from other processes hits
    them alike. One warm-up call each; then rounds until every call has `repeats` samples and
    `min_time` s have passed (or `max_time` s, whichever first). Returns name -> wall times (s).
    """
    for call in calls.values():
        call()
    times = {name: [] for name in calls}
    start = time.perf_counter()
    while True:
        for name, call in calls.items():
            t0 = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - t0)
        n = min(len(t) for t in times.values())
        elapsed = time.perf_counter() - start
        if (n >= repeats and elapsed >= min_time) or elapsed >= max_time or n >= 20000:
            break
    return {name: np.asarray(t) for name, t in times.items()}


def stats(times) -> dict:
    """median and min (s) of an array of wall times."""
    t = np.asarray(times)
    return {"median_s": float(np.median(t)), "min_s": float(np.min(t)), "n": int(t.size)}


def hlo_stats(compiled_text: str) -> dict:
    """Counts in a compiled HLO module: fusions and dots at the top level (each is a thunk that
    the CPU runtime launches), while loops, and a few transcendental ops anywhere."""
    entry = compiled_text[compiled_text.find("ENTRY"):]
    out = {"entry_fusions": entry.count(" fusion("), "entry_dots": entry.count(" dot("),
           "while_loops": compiled_text.count(" while("),
           "all_fusions": compiled_text.count(" fusion(")}
    for op in ("atan2", "exponential", "sine", "cosine", "rsqrt", "sqrt", "divide"):
        out[op] = compiled_text.count(f" {op}(")
    return out


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def table(rows: list[dict], columns: list[str]) -> str:
    """A markdown table of `rows` restricted to `columns`."""
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    out = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        out.append("| " + " | ".join(fmt(r.get(c, "")) for c in columns) + " |")
    return "\n".join(out)
