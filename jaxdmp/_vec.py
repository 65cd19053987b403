"""Internal: the small vector helpers the kernels share, on component arrays.

The kernels carry 3-vectors as tuples of three (...) arrays (x, y, z apart): XLA on CPU
vectorises such element-wise work far better than (..., 3) arrays (see DEVELOPERS.md).
One copy of each helper serves every module.
"""

import jax
import jax.numpy as jnp

__all__ = ["cross", "dot", "guarded_rsqrt", "split", "stack", "tiny_length"]


def tiny_length(dtype) -> float:
    """Length (metres, or dimensionless for unit vectors) below which a segment, a separation
    vector or any other vector counts as zero.

    Far below any physical scale, yet large enough that 1 / length (and 1 / length^2) cannot
    overflow in gradients.
    """
    return 1e-10 if jnp.finfo(dtype).bits <= 32 else 1e-20


def split(x):
    """(..., 3) -> tuple of three (...) component arrays (XLA vectorises them far better)."""
    return x[..., 0], x[..., 1], x[..., 2]


def stack(c):
    """Tuple of component arrays (...) -> one (..., len(c)) array: `split`'s inverse."""
    return jnp.stack(c, axis=-1)


def dot(u, v):
    """u . v of component tuples (any length: u[0] v[0] + u[1] v[1] + ..., summed in order)."""
    out = u[0] * v[0]
    for i in range(1, len(u)):
        out = out + u[i] * v[i]
    return out


def cross(u, v):
    """u x v of 3-tuples of component arrays."""
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def guarded_rsqrt(x, ok):
    """1 / sqrt(x) where `ok`, else 0; the inner where keeps the gradient finite where not ok
    (x there may be 0)."""
    return jnp.where(ok, jax.lax.rsqrt(jnp.where(ok, x, 1.0)), 0.0)
