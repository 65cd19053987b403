"""JAX's persistent compilation cache, one call away.

XLA compiles every new shape of a rollout, a monitor or a tuning step; on a small CPU that
costs seconds to minutes (an arm rollout's gradient: minutes). The persistent cache stores
each compiled executable on disk, so a second process that traces the same computation
loads it instead of compiling it again. The command line turns it on by default; scripts
call `enable_compilation_cache()` once, before their first compiled call.
"""

from __future__ import annotations

import os

import jax

__all__ = ["default_cache_dir", "enable_compilation_cache"]


def default_cache_dir() -> str:
    """`$JAXDMP_CACHE_DIR`, else `$XDG_CACHE_HOME/jaxdmp/xla`, else `~/.cache/jaxdmp/xla`."""
    if os.environ.get("JAXDMP_CACHE_DIR"):
        return os.environ["JAXDMP_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxdmp", "xla")


def enable_compilation_cache(path: str | os.PathLike | None = None,
                             min_compile_time: float = 0.5) -> str:
    """Turns on JAX's persistent compilation cache for this process.

    Args:
        path: cache folder (created if missing); default `default_cache_dir()`.
        min_compile_time: only computations that took at least this long to compile
            (seconds) are stored; the many tiny kernels of argument handling are not worth
            a file each.

    Returns:
        The cache folder in use.

    Raises:
        TypeError: path is not a string or path-like.
        ValueError: min_compile_time is negative or not finite.
    """
    if path is None:
        path = default_cache_dir()
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path: expected a folder path, got {type(path).__name__}")
    if not (isinstance(min_compile_time, (int, float)) and 0 <= min_compile_time < float("inf")):
        raise ValueError(f"min_compile_time: expected seconds >= 0, got {min_compile_time!r}")
    path = os.fspath(path)
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
