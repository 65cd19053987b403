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
    "as_float_array",
    "check_finite",
    "check_last_axis",
    "check_nonnegative",
    "float_dtype",
    "is_concrete",
]


def is_concrete(x) -> bool:
    """True when `x` holds values we can inspect (not a tracer inside jit/vmap/grad)."""
    return not isinstance(x, jax.core.Tracer)


def float_dtype(*xs):
    """The floating dtype a computation over `xs` should use.

    Floating inputs keep their precision (float32 in, float32 out; float64 stays float64 when
    x64 is enabled); integer or Python-number inputs fall back to JAX's default float.
    """
    floats = [x for x in xs if jnp.issubdtype(jnp.result_type(x), jnp.floating)]
    if not floats:
        return jnp.result_type(float)
    return jnp.result_type(*floats)


def as_float_array(name: str, x, dtype=None):
    """Converts `x` to a floating JAX array, with a clear error for non-numeric input."""
    if isinstance(x, jax.core.Tracer):
        arr = x
    else:
        try:
            arr = jnp.asarray(x)
        except (TypeError, ValueError) as err:
            raise TypeError(f"{name}: expected a numeric array, got {type(x).__name__}") from err
    kind = jnp.result_type(arr)
    if not (jnp.issubdtype(kind, jnp.floating) or jnp.issubdtype(kind, jnp.integer)
            or jnp.issubdtype(kind, jnp.bool_)):
        raise TypeError(f"{name}: expected a real numeric array, got dtype {kind}")
    if dtype is None:
        dtype = float_dtype(arr)
    return arr.astype(dtype) if arr.dtype != dtype else arr


def check_last_axis(name: str, x, size: int):
    """Raises ValueError unless `x.shape[-1] == size`."""
    if x.ndim == 0 or x.shape[-1] != size:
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
        raise ValueError(f"{name}: batch shapes {list(map(tuple, shapes))} do not broadcast") from err
