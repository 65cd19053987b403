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
    }
    try:
        import torch

        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
    except ImportError:
        pass
    return info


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
