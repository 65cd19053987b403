"""jaxdmp: differentiable, batched, jit-compiled collision monitoring and DMP obstacle avoidance.

Public names are re-exported here; each lives in a module of its own (see README).
"""

from jaxdmp.geometry import (
    NO_CONTACT,
    Capsule,
    Nearest,
    Separation,
    as_capsule,
    nearest,
    pairwise_separation,
    separation,
    sphere,
)

__version__ = "0.1.0"

__all__ = [
    "NO_CONTACT",
    "Capsule",
    "Nearest",
    "Separation",
    "as_capsule",
    "nearest",
    "pairwise_separation",
    "separation",
    "sphere",
]
