"""Values computed once: a barrier against XLA:CPU's copying of element-wise producers.

XLA:CPU fuses element-wise operations into the kernels that consume them, and a producer
that feeds several kernels is copied into each of them (the unit normal of a link's nearest
sphere was recomputed up to nine times a step, the steering weight of every obstacle three
times, the cotangent of a link endpoint six times). A division is never copied (XLA counts
it as expensive), so x / 1, with the 1 computed from a runtime value so that it cannot be
folded, is computed once, as one array that its consumers read. Its transpose, ct / 1, is
the same barrier for the cotangent in reverse mode.
"""

from __future__ import annotations

import jax.numpy as jnp


def materialize(x, like=None):
    """x, computed once (see the module docstring); values and derivatives unchanged.

    like: where the 1 comes from (default x). Inside a custom JVP rule, x is a tangent and
    `like` must be a primal, so that the division stays linear in the tangent."""
    ref = x if like is None else like
    return x / jnp.where(jnp.isnan(ref), 2.0, 1.0)
