"""The Hoffmann et al. (2009) steering term for DMP obstacle avoidance.

    p(x, v) = gamma * sum_i R_i v phi_i exp(-beta phi_i)            (seed eqs. 4-5)

phi_i is the angle between the velocity v and a_i = o_i - x (the vector to obstacle point i);
R_i rotates by pi/2 about a_i x v. No rotation matrix is built: R_i v = -|v| unit(a_perp_i)
with a_perp_i the component of a_i perpendicular to v, so

    p(x, v) = -gamma |v| sum_i unit(a_perp_i) phi_i exp(-beta phi_i) [exp(-k |a_i|)]

in any dimension >= 2, phi_i = atan2(|a_perp_i|, a_i . unit(v)) (not arccos: finite gradients
at phi = 0 and pi). The term steers v away from the side the obstacle is on, in 2D too (no
fixed "+pi/2" rotation, whose sign is wrong for obstacles on one side).

Units: x, obstacle points in metres; v is the DMP's velocity variable (for a DMP with
tau x' = v it is tau times the time derivative of x); the result has the units of
tau v' in the DMP, i.e. it is the coupling term `p` added inside the transformation system.

Corner cases (all finite, values and gradients, by "double where"):
- v = 0: p = 0 (the term is proportional to |v|).
- obstacle exactly ahead (a parallel to v): p = 0, and the gradient is the true one: the
  product unit(a_perp) phi = a_perp * (phi / |a_perp|) is smooth there, and phi / |a_perp| is
  evaluated by its limit 1 / cos(phi) -> 1 (on the unit sphere) when |a_perp| vanishes. This
  is an unstable equilibrium: a perfectly symmetric set-up is never steered.
- obstacle exactly behind (a antiparallel to v) or exactly at x: the steering direction is
  undefined (a genuine discontinuity); the contribution is 0.
- masked obstacles contribute exactly 0 and get zero gradients.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks
from jaxdmp._fusion import materialize
from jaxdmp._vec import dot, guarded_rsqrt, tiny_length

__all__ = [
    "BETA_PYDMP",
    "GAMMA_PYDMP",
    "GAMMA_SEED",
    "steering_acceleration",
]

# Published defaults: gamma = 1000, beta = 20 / pi in a widely used Python DMP library
# (movement_primitives' CouplingTermObstacleAvoidance2D/3D); the seed used gamma = 35 (Fig. 4).
GAMMA_PYDMP = 1000.0
"""Steering gain gamma of movement_primitives' obstacle coupling term (its default)."""
BETA_PYDMP = 20.0 / math.pi
"""Steering angle decay beta, 1/rad, of movement_primitives' coupling term (20 / pi)."""
GAMMA_SEED = 35.0
"""Steering gain gamma of the seed paper (its Fig. 4)."""


# asin(t) / t on t in [0, sin(pi / 4)] as a polynomial in t^2 (Chebyshev fit, |asin error|
# < 4e-8 rad): with unit vectors, sin(phi) and cos(phi) are known, so phi needs no division
# (XLA's CPU atan2 is a scalar libm call, ~27 ns; an octant-reduced atan polynomial needs a
# divide and a second one for phi / sin(phi): this form is ~25% faster per obstacle pair).
_ASIN_COEFFS = (1.0, 0.16666892170906067, 0.07490423321723938, 0.046169232577085495,
                0.01870657503604889, 0.06918448954820633, -0.0800391286611557,
                0.10348153114318848)


def _angle_and_ratio(sin_phi, cos_phi, has_r, valid):
    """phi in [0, pi] from sin(phi) >= 0 and cos(phi) of unit vectors, phi / sin(phi), and
    where the steering term is defined. has_r: sin(phi) resolvable; valid: v and a exist.

    phi / sin(phi) is direct where sin(phi) is resolvable; its limit ahead (a smooth
    function there, so the gradient stays exact); undefined (0) behind or at x.
    float32: asin polynomials by octant (no atan2, no division ahead); float64: atan2."""
    s = jnp.where(valid, sin_phi, 1.0)
    c = jnp.where(valid, cos_phi, 0.0)
    dtype = jnp.result_type(s)
    if dtype == jnp.float32:
        ahead = c >= s  # phi <= pi / 4: phi = asin(s), phi / s = asin(s) / s
        behind = c <= -s  # phi >= 3 pi / 4: phi = pi - asin(s)
        t = jnp.where(ahead | behind, s, c)  # |t| <= sin(pi / 4)
        u = t * t
        p = jnp.asarray(_ASIN_COEFFS[-1], dtype)
        for k in _ASIN_COEFFS[-2::-1]:
            p = p * u + jnp.asarray(k, dtype)
        arc = t * p
        phi = jnp.where(ahead, arc, jnp.where(behind, jnp.asarray(np.pi, dtype) - arc,
                                              jnp.asarray(np.pi / 2, dtype) - arc))
        ratio = jnp.where(ahead, p, phi / jnp.where(has_r & ~ahead, s, 1.0))
        return phi, ratio, valid & (has_r | (ahead & (c > 0.0)))
    phi = jnp.arctan2(s, c)
    ahead = valid & ~has_r & (c > 0.0)
    ratio = jnp.where(has_r & valid, phi / jnp.where(has_r, s, 1.0),
                      jnp.where(ahead, 1.0 / jnp.where(ahead, c, 1.0), 0.0))
    return phi, ratio, valid & (has_r | ahead)


_COPY_LIMIT = 32  # obstacle capacities up to this copy per-point values by stacking (see use)


def _steering(x, v, obstacle_points, gamma, beta, decay, mask):
    """Kernel. x, v (..., n); obstacle_points (..., O, n); gamma, beta, decay (...);
    decay may be None (no distance weight); mask (..., O) bool or None. Returns (..., n)."""
    n = x.shape[-1]
    p = _steering_components(tuple(x[..., i] for i in range(n)),
                             tuple(v[..., i] for i in range(n)),
                             tuple(obstacle_points[..., i] for i in range(n)),
                             gamma, beta, decay, mask)
    return jnp.stack(p, axis=-1)


def _steering_components(x, v, pts, gamma, beta, decay, mask, by_adds=False):
    """The kernel on component arrays (XLA on CPU vectorises these far better than (..., 3)
    arrays): x, v tuples of n arrays (...); pts a tuple of n arrays (..., O); gamma, beta,
    decay (...) or scalars (decay may be None); mask (..., O) or None; `by_adds` as in
    `steering_toward`. Returns a tuple of n arrays (...)."""
    n = len(x)
    tiny = tiny_length(jnp.result_type(x[0]))
    a = tuple(pts[i] - x[i][..., None] for i in range(n))
    aa = dot(a, a)
    has_a = aa > tiny * tiny
    inv_dist = guarded_rsqrt(aa, has_a)
    ah = tuple(c * inv_dist for c in a)  # unit(a); phi and the direction are scale-free
    return steering_toward(v, ah, aa * inv_dist, has_a, gamma, beta, decay, mask, by_adds)


def steering_toward(v, ah, dist, has_a, gamma, beta, decay, mask, by_adds=False,
                    turn=None):
    """The kernel from the unit directions `ah` (n-tuple of (..., O)) from x to the obstacle
    points, their distances `dist` (..., O) and `has_a` (False where a point is at x), for
    callers that already have them (the point DMP gets them from its closest-point
    projection without a second normalisation). v: n-tuple of (...).

    `by_adds` (static): the sum over the obstacles as adds of their terms (capacities up to
    `_COPY_LIMIT`) instead of one reduce. XLA:CPU runs the reduce as a library call, which
    the batched arm step (1024 arms) feels (forward -5% with adds), while the point
    rollout (8192 points) ran 25-33% slower with adds: callers choose. With `by_adds`, the
    per-obstacle weight is also computed once for the n sums (`materialize`; the point
    rollout ran 5% slower with it).

    `turn`: None (the published term), or dt / tau (...) of the integration step that will
    apply the term as a rotation of v (see `_bound_turn`): the term is then limited so that
    the step never turns v past the direction pointing away from the obstacles."""
    n = len(v)
    tiny = tiny_length(jnp.result_type(v[0]))
    tiny_sq = tiny * tiny
    vs = tuple(c[..., None] for c in v)
    vv = dot(vs, vs)
    has_v = vv > tiny_sq
    inv_speed = guarded_rsqrt(vv, has_v)
    speed = vv * inv_speed  # |v|, exactly 0 (zero gradient) when v = 0
    u = tuple(c * inv_speed for c in vs)
    n_o = ah[0].shape[-1]
    if 0 < n_o <= _COPY_LIMIT:
        # The direction copied over the obstacles by stacking, not broadcast: in reverse mode
        # a broadcast's transpose is a reduce over the obstacles (on XLA:CPU a library call
        # per use, ~0.1 ms each at 1024 arms), a stack's is slices and fused adds.
        shape = jnp.broadcast_shapes(u[0].shape[:-1], ah[0].shape[:-1])
        u = tuple(jnp.stack([jnp.broadcast_to(c[..., 0], shape)] * n_o, axis=-1) for c in u)

    cos_phi = dot(ah, u)
    perp = tuple(ah[i] - cos_phi * u[i] for i in range(n))  # a_perp / |a|, length sin(phi)
    rr = dot(perp, perp)
    has_r = rr > tiny_sq
    sin_phi = jnp.where(has_r, jnp.sqrt(jnp.where(has_r, rr, 1.0)), 0.0)
    phi, ratio, keep = _angle_and_ratio(sin_phi, cos_phi, has_r, has_a & has_v)
    exponent = jnp.expand_dims(beta, -1) * phi
    if decay is not None:  # None: a concrete 0; else one exp serves both weights
        exponent = exponent + jnp.expand_dims(decay, -1) * dist
    weight = ratio * jnp.exp(-exponent)
    if mask is not None:
        keep = keep & mask
    weight = jnp.where(keep, weight, 0.0)
    if by_adds:  # read by the n sums: computed once (the arm step: forward -10%)
        weight = materialize(weight)
    scale = -gamma * speed[..., 0]
    terms = [perp[i] * weight for i in range(n)]
    if turn is not None:
        # The turn bound needs sum_i sin_i w_i and sum_i sin_i w_i phi_i. The first rides
        # along v in the n sums (perp_i has no component along v), so the bound costs one
        # sum over the obstacles, not two (each sum re-evaluates the per-obstacle chain).
        share = sin_phi * weight  # theta_i / (|gamma| dt / tau): obstacle i's turn
        terms = [terms[i] + u[i] * share for i in range(n)]
        terms.append(share * phi)
    if by_adds and 0 < n_o <= _COPY_LIMIT:
        sums = [sum(jax.lax.unstack(t, axis=-1)) for t in terms]
    else:
        sums = [jnp.sum(t, axis=-1) for t in terms]
    if turn is not None:
        u0 = tuple(c[..., 0] * inv_speed[..., 0] for c in vs)
        sums = _bound_turn(sums[:n], sums[n], u0, gamma, turn)
    return tuple(scale * sums[i] for i in range(n))


def _bound_turn(sums, weighted, u, gamma, turn):
    """The summed steering term limited to what one integration step may apply.

    The rollout applies the term as a rotation of v by dt |p| / (tau |v|); obstacle i alone
    turns v by theta_i = |gamma| (dt / tau) phi_i exp(...) (= |gamma| turn sin_i w_i), away
    from the obstacle for gamma >= 0 (towards it for gamma < 0). Past phi_i = pi (pointing
    away) the term reverses: a larger step overshoots, the next one turns v back, and v flips
    every step (issue 16: turns of ~172 degrees a step). In the continuous system phi_i rises
    monotonically to pi and stops there. The step's turn is therefore limited to pi minus the
    theta-weighted mean angle of the obstacles (for gamma < 0: the mean angle itself): for
    one obstacle exactly pi - phi, the exact solution's own bound; for several on one side,
    no more than their mean allows (without it 27 of them could turn v by 27 pi / 2). The
    published term, unchanged, wherever the step stays within the bound.

    sums: n-tuple (...) of sum_i (perp_i + u sin_i) w_i (|perp_i| = sin_i, perp_i . u = 0);
    weighted = sum_i sin_i w_i phi_i; u the unit velocity (n-tuple of (...)); gamma,
    turn = dt / tau (...). Returns sum_i perp_i w_i, scaled where the bound is active."""
    tiny = tiny_length(jnp.result_type(sums[0]))
    total = dot(sums, u)  # sum_i sin_i w_i
    sums = [sums[i] - total * u[i] for i in range(len(sums))]
    has = total > tiny
    # The mean of angles in [0, pi], clipped back into it: `total` carries the rounding of
    # perp_i . u (~1e-7 in float32, not 0), which for an obstacle almost exactly behind
    # (sin_i ~1e-5) moved the mean past pi by up to ~0.3 rad; the negative bound then scaled
    # the term by a large negative factor (a reversed turn of up to that angle a step: the
    # float32 point, 2195 of 4096 random states with pi - phi in [1e-6, 1e-3], |p| up to 375
    # instead of < 1e-6; tests/test_dead_ahead.py).
    mean = jnp.clip(jnp.where(has, weighted / jnp.where(has, total, 1.0), 0.0), 0.0, jnp.pi)
    bound = jnp.where(gamma >= 0, jnp.pi - mean, mean)
    ss = dot(sums, sums)
    moving = ss > tiny * tiny
    norm = jnp.where(moving, jnp.sqrt(jnp.where(moving, ss, 1.0)), 0.0)
    turned = jnp.abs(gamma) * turn * norm  # the step's total turn, rad
    over = turned > bound
    factor = jnp.where(over, bound / jnp.where(over, turned, 1.0), 1.0)
    return [c * factor for c in sums]


_steering_jit = jax.jit(_steering)


def steering_acceleration(x, v, obstacle_points, gamma, beta, mask=None, distance_decay=0.0):
    """The Hoffmann steering term p(x, v), summed over obstacle points.

    Args:
        x: (..., n) controlled point, metres; n >= 2 (3 for the arm, 2 for planar plots).
        v: (..., n) its DMP velocity variable (tau * dx/dt for a DMP with tau x' = v).
        obstacle_points: (..., O, n) obstacle points, metres: centres of point obstacles, or
            the closest points of volumetric obstacles (from the distance kernel).
        gamma: gain, scalar or array broadcastable to the batch shape (...); differentiable.
            Any finite value: a negative gamma steers towards the points (kept legal so that
            gradient-based tuning is not fenced in at 0).
        beta: angular decay, 1/radian, >= 0, scalar or broadcastable to (...); differentiable.
        mask: optional bool (..., O), True where an obstacle counts (padded obstacle sets).
            Masked obstacles contribute exactly 0 with zero gradients.
        distance_decay: k >= 0, 1/metre, scalar or broadcastable to (...): extra smooth weight
            exp(-k |o - x|) per obstacle (the published term does not decay with distance).
            The default 0 is the published term (the weight is skipped).

    Returns:
        (..., n) the acceleration term p, in the units of tau v' (see module docstring), of
        the floating dtype of x, v and obstacle_points (float32 stays float32).

    Raises:
        TypeError: non-numeric input or a non-bool mask.
        ValueError: mismatched last axes, n < 2, shapes that do not broadcast, non-finite
            values, beta < 0 or distance_decay < 0 (value checks skipped under tracing).
    """
    dtype = _checks.float_dtype(x, v, obstacle_points)
    x = _checks.as_float_array("x", x, dtype)
    v = _checks.as_float_array("v", v, dtype)
    pts = _checks.as_float_array("obstacle_points", obstacle_points, dtype)
    gamma = _checks.as_float_array("gamma", gamma, dtype)
    beta = _checks.as_float_array("beta", beta, dtype)
    decay = _checks.as_float_array("distance_decay", distance_decay, dtype)
    if x.ndim == 0 or x.shape[-1] < 2:
        raise ValueError(f"x: last axis must have size >= 2, got shape {tuple(x.shape)}")
    n = x.shape[-1]
    _checks.check_last_axis("v", v, n)
    _checks.check_last_axis("obstacle_points", pts, n)
    if pts.ndim < 2:
        raise ValueError(f"obstacle_points: expected shape (..., O, {n}), got {tuple(pts.shape)}")
    n_obstacles = pts.shape[-2]
    shapes = [x.shape[:-1], v.shape[:-1], pts.shape[:-2], gamma.shape, beta.shape, decay.shape]
    if mask is not None:
        mask = mask if isinstance(mask, jax.core.Tracer) else jnp.asarray(mask)
        if mask.dtype != jnp.bool_:
            raise TypeError(f"mask: expected a bool array, got dtype {mask.dtype}")
        if mask.ndim == 0 or mask.shape[-1] not in (1, n_obstacles):
            raise ValueError(f"mask: expected shape (..., {n_obstacles}), got {tuple(mask.shape)}")
        shapes.append(mask.shape[:-1])
    _checks.broadcast_batch("steering_acceleration", *shapes)
    for name, arr in (("x", x), ("v", v), ("obstacle_points", pts), ("gamma", gamma)):
        _checks.check_finite(name, arr)
    _checks.check_nonnegative("beta", beta)
    _checks.check_nonnegative("distance_decay", decay)
    if _checks.is_concrete(decay) and not bool(np.any(np.asarray(decay))):
        decay = None  # the published term; skips an exp per obstacle
    # The kernel broadcasts every argument against the others (no copies here).
    return _steering_jit(x, v, pts, gamma, beta, decay, mask)
