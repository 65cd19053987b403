"""Input validation at the Python boundary.

Every public function validates its arguments here before entering jitted code, so that bad
input fails with a message naming the argument instead of becoming a NaN later. Shape and dtype
checks always run (they are static under `jit`); value checks (finite, non-negative) run only on
concrete arrays, never on tracers, so validation does not break `jit`, `vmap` or `grad`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "as_array",
    "as_float_array",
    "check_finite",
    "check_last_axis",
    "check_nonnegative",
    "float_dtype",
    "is_concrete",
]


def is_concrete(x) -> bool:
    """True when `x` holds values we can inspect here: not a tracer inside jit/vmap/grad, and
    not an array spread over other processes (multi-host sharding)."""
    if isinstance(x, jax.core.Tracer):
        return False
    return not (isinstance(x, jax.Array) and not x.is_fully_addressable)


def float_dtype(*xs):
    """The floating dtype a computation over `xs` should use.

    Floating arrays keep their precision (float32 in, float32 out; float64 stays float64 when
    x64 is enabled); Python numbers and weakly typed values never promote an array, and
    integer-only input falls back to JAX's default float.
    """
    dt = jnp.result_type(*xs)
    if not jnp.issubdtype(dt, jnp.floating):
        return jnp.dtype(jnp.result_type(float))
    return jnp.dtype(dt)


def as_array(name: str, x):
    """`x` as an array (JAX arrays and tracers unchanged, the rest through NumPy), with a clear
    error for non-numeric input. No device work: validation stays cheap in real-time loops."""
    if isinstance(x, (jax.Array, np.ndarray)):
        arr = x
    elif isinstance(x, (int, float)) and not isinstance(x, bool):
        return x  # weakly typed: keeps the dtype of the arrays it meets
    else:
        try:
            arr = np.asarray(x)
        except (TypeError, ValueError) as err:
            raise TypeError(f"{name}: expected a numeric array, got {type(x).__name__}") from err
    kind = arr.dtype
    if not (jnp.issubdtype(kind, jnp.floating) or jnp.issubdtype(kind, jnp.integer)
            or jnp.issubdtype(kind, jnp.bool_)):
        raise TypeError(f"{name}: expected a real numeric array, got dtype {kind}")
    if isinstance(arr, np.ndarray) and arr.dtype == np.float64 and not jax.config.jax_enable_x64:
        arr = arr.astype(np.float32)  # what JAX would do anyway, without its warning
    return arr


def as_float_array(name: str, x, dtype=None):
    """Converts `x` to a floating JAX array, with a clear error for non-numeric input."""
    arr = as_array(name, x)
    if dtype is None:
        dtype = float_dtype(arr)
    return jnp.asarray(arr, dtype)


def check_last_axis(name: str, x, size: int):
    """Raises ValueError unless `x.shape[-1] == size`."""
    if np.ndim(x) == 0 or np.shape(x)[-1] != size:
        raise ValueError(f"{name}: last axis must have size {size}, got shape {tuple(x.shape)}")
    return x


def check_finite(name: str, x):
    """Raises ValueError when a concrete `x` holds NaN or inf. Tracers pass unchecked."""
    if is_concrete(x) and not bool(np.all(np.isfinite(np.asarray(x)))):
        raise ValueError(f"{name}: values must be finite (found NaN or inf)")
    return x


def check_nonnegative(name: str, x):
    """Raises ValueError when a concrete `x` holds negative or non-finite values."""
    check_finite(name, x)
    if is_concrete(x) and bool(np.any(np.asarray(x) < 0)):
        raise ValueError(f"{name}: values must be non-negative (found {float(np.min(x))})")
    return x


def broadcast_batch(name: str, *shapes):
    """The broadcast of leading batch shapes, with an error naming `name` when they clash."""
    try:
        return np.broadcast_shapes(*shapes)
    except ValueError as err:
        shown = list(map(tuple, shapes))
        raise ValueError(f"{name}: batch shapes {shown} do not broadcast") from err


def backend_started() -> bool:
    """True once JAX has started a backend (process-level options are then fixed)."""
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # private API moved: assume not started
        return False
