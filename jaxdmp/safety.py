"""Whole-arm safety layer: velocity dampers solved as a small QP per arm and step.

Given a nominal joint velocity (the seed's command: DMP + steering at the end effector,
mapped by damped least squares), return the joint velocity closest to it that keeps every
link out of the obstacles (Faverjon & Tournassoud 1987; Kanehiro et al. 2008; the
inequality constraints of NEO, Haviland & Corke 2021). For each distance d of a link to its
nearest obstacle (or of a self / arm-arm pair), with d_dot = a . qdot its rate
(a = n^T J_p, n the unit separation direction from the obstacle to the link, J_p the
witness point's 3 x dof Jacobian; `distance_rows` builds a from the kernels' outputs),

    a . qdot >= -xi * phi(r),    r = (d - d_s) / (d_i - d_s),

phi(r) = r for r <= 1 (the damper: the approach speed falls linearly to 0 at d = d_s, so
an exact integration of the command never goes below d_s), and beyond the influence
distance d_i the bound relaxes smoothly, phi(r) = r + 10 (r - 1)^2 (C1: no jump of the
solution when a link enters the influence zone, unlike a masked row; at
d = d_i + (d_i - d_s) the admissible approach speed is already 11 xi). xi is in m/s: the
approach speed allowed at d = d_i.

Inside (d < d_s, even d < 0) the bound demands a positive d_dot = -xi r (move out, never
deeper), and an approaching obstacle (the `drift` of a moving one) a retreat; either demand
is capped at 90 % of what the velocity bounds allow along a
(0.9 sum_j max(a_j lb_j, a_j ub_j)), so that every row alone stays strictly feasible. (A cap
of 50 % let crossing obstacles at 0.15 m/s overtake a retreating arm in 4 of 445 held-out
one-arm scenes, 90 % in 2, with the same goals reached.)
Rows that conflict (a link squeezed between two obstacles) make the QP infeasible: the
solver's elastic relaxation (`jaxdmp.qp`) then returns the least-violating velocity and
`relaxed` says so; it never returns NaN.

Joint position limits are dampers on the bounds:
    qdot_j >= max(-qd_max_j, -xi_q (q_j - lower_j - q_s) / (q_i - q_s)),
    qdot_j <= min( qd_max_j,  xi_q (upper_j - q_j - q_s) / (q_i - q_s)),
each capped at +-qd_max_j / 2 towards the inside, so that a start outside a limit recovers
within the velocity limits (at least qd_max / 2 inwards, at most qd_max) and the box never
empties. Unlimited joints: +-qd_max.

Objective (chosen): the nominal's own task metric,
    minimise (qdot - qdot_nom)^T (J^T J + w I) (qdot - qdot_nom),
J the end-effector Jacobian. Unconstrained, the solution is the nominal itself (far from
obstacles the layer changes nothing); when a damper bites, a deviation that leaves the
end effector's velocity unchanged (null space) costs only w, one that changes it costs
|J dq|^2 + w: the redundancy is used first, the task yields only when it must. The task is
in the objective, not a constraint, so it needs no slack variable: the QP's feasibility
rests on the dampers and the bounds alone (above). Without J (jac=None) the metric is w I:
the joint-space closest velocity (the classical safety filter).

The solver runs a fixed number of interior-point iterations; its small residual is then
removed exactly: where qdot = 0 is feasible (the arm in the safe set), the solution is scaled
toward 0 until every row and bound holds (`_toward_zero`; the feasible set is convex), so a
link never closes faster than its damper allows, whatever the iteration count.

Gains (`DamperGains`) are differentiable arrays; gradients reach them, the nominal, the
rows, the distances and q through the QP's implicit gradients.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks
from jaxdmp.qp import ITERATIONS, PENALTY, solve_qp_kernel

__all__ = ["DamperGains", "damper_gains", "distance_rows", "safe_velocity"]

BEYOND = 10.0  # curvature of phi beyond the influence distance (module docstring)
PHI_MAX = 1e3  # phi is capped here: rows far away (or masked) are inert, not huge
REACH_FRACTION = 0.9  # a row demands at most this fraction of what the box allows along it


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DamperGains:
    """Differentiable gains of the velocity dampers; each broadcastable to the batch (...).

    Attributes:
        xi: approach speed allowed at the influence distance, m/s (> 0).
        d_safe: distance the dampers stop at, m (d_s; may be 0).
        d_influence: influence distance, m (d_i > d_s).
        xi_joint: joint speed allowed at the joint influence distance, rad/s (> 0).
        q_safe: joint distance to a position limit the dampers stop at, rad.
        q_influence: joint influence distance, rad (> q_safe).
    """

    xi: jax.Array
    d_safe: jax.Array
    d_influence: jax.Array
    xi_joint: jax.Array
    q_safe: jax.Array
    q_influence: jax.Array


def damper_gains(xi=0.5, d_safe=0.02, d_influence=0.15, xi_joint=1.0, q_safe=0.02,
                 q_influence=0.3, dtype=None) -> DamperGains:
    """`DamperGains` with defaults: links stop 2 cm from obstacles, dampers act within 15 cm
    (today's whole-arm margin), 0.5 m/s at 15 cm (the DMP's typical end-effector speed);
    joints stop 0.02 rad inside their limits, dampers act within 0.3 rad, 1 rad/s there
    (below the Gen3's qd_max of 1.22-1.40 rad/s)."""
    values = dict(xi=xi, d_safe=d_safe, d_influence=d_influence, xi_joint=xi_joint,
                  q_safe=q_safe, q_influence=q_influence)
    dtype = dtype or _checks.float_dtype(*[_checks.as_array(k, v) for k, v in values.items()])
    arrays = {k: _checks.check_nonnegative(k, _checks.as_float_array(k, v, dtype))
              for k, v in values.items()}
    for k in ("xi", "xi_joint"):
        if _checks.is_concrete(arrays[k]) and bool(np.any(np.asarray(arrays[k]) <= 0)):
            raise ValueError(f"{k}: must be > 0")
    for hi, lo in (("d_influence", "d_safe"), ("q_influence", "q_safe")):
        a, b = arrays[hi], arrays[lo]
        if _checks.is_concrete(a) and _checks.is_concrete(b) and bool(
                np.any(np.asarray(a) <= np.asarray(b))):
            raise ValueError(f"{hi}: must be > {lo}")
    return DamperGains(**arrays)


def distance_rows(normal, columns, dof: int, other_columns=None):
    """d_dot = a . qdot rows from the exact kernels' outputs, as (..., K, dof).

    normal: 3-tuple of (..., K) arrays, the unit normal from the link (its witness point)
        towards the obstacle (the convention of `jaxdmp.geometry`).
    columns: the witness points' linear Jacobians as columns {j: 3-tuple of (..., K)}
        (`ControlKinematics.point_columns(c)`); missing joints are zero.
    other_columns: for a pair whose other side moves with the same joints (self-collision),
        the Jacobian columns of the other witness point: d_dot = -n^T (J_1 - J_2) qdot.
    """
    zero = jnp.zeros_like(normal[0])
    rows = []
    for j in range(dof):
        col = columns.get(j)
        v = zero if col is None else -(normal[0] * col[0] + normal[1] * col[1]
                                       + normal[2] * col[2])
        if other_columns is not None and j in other_columns:
            o = other_columns[j]
            v = v + (normal[0] * o[0] + normal[1] * o[1] + normal[2] * o[2])
        rows.append(v)
    return jnp.stack(rows, axis=-1)


def _row_sum(a):
    """(..., K, dof) -> (..., K), the sum over the dof written out: a reduce over a small
    minor axis is a slow library kernel on XLA:CPU (3 of 36 ms of a 1024-arm safe step)."""
    out = a[..., 0]
    for j in range(1, a.shape[-1]):
        out = out + a[..., j]
    return out


def _phi(r):
    """The damper's bound shape (module docstring): r below 1, then r + 10 (r - 1)^2,
    capped at PHI_MAX."""
    over = jnp.maximum(r - 1.0, 0.0)
    return jnp.minimum(r + BEYOND * over * over, PHI_MAX)


def _joint_bounds(q, lower, upper, limited, qd_max, g: DamperGains):
    """Velocity bounds (..., dof) with the position-limit dampers folded in."""
    span = g.q_influence - g.q_safe
    lo_damp = -g.xi_joint * (q - lower - g.q_safe) / span
    hi_damp = g.xi_joint * (upper - q - g.q_safe) / span
    half = 0.5 * qd_max
    lb = jnp.where(limited, jnp.minimum(jnp.maximum(-qd_max, lo_damp), half), -qd_max)
    ub = jnp.where(limited, jnp.maximum(jnp.minimum(qd_max, hi_damp), -half), qd_max)
    # Both caps can only cross for a joint range below q_s + q_i: keep the box non-empty.
    mid = 0.5 * (lb + ub)
    crossed = lb > ub
    return jnp.where(crossed, mid, lb), jnp.where(crossed, mid, ub)


def _rate_bounds(lb, ub, qdot_prev, max_change):
    """The velocity box (..., dof) narrowed to qdot_prev +- max_change (rad/s), widened to
    keep 0: a stop is always admissible, so wherever the dampers admit rest they stay
    feasible. Where the position-limit dampers demand more (a recovery from outside a
    limit), the box is theirs."""
    lo = jnp.maximum(lb, jnp.minimum(qdot_prev - max_change, 0.0))
    hi = jnp.minimum(ub, jnp.maximum(qdot_prev + max_change, 0.0))
    bad = lo > hi
    return jnp.where(bad, lb, lo), jnp.where(bad, ub, hi)


def safe_velocity_kernel(qdot_nom, jac, rows, distance, valid, q, lower, upper, limited, qd_max,
                         g: DamperGains, joint_weight, iterations, penalty, drift=None, rate=None):
    """`safe_velocity` without validation (for callers inside jit). Arrays as documented
    there, already of one dtype; returns (qdot, relaxed). `drift`: None or (..., K), the
    distances' rates from the obstacles' own motion, m/s (d_dot = a . qdot + drift).
    `rate`: None or (qdot_prev (..., dof), max_change): `_rate_bounds`."""
    dtype = qdot_nom.dtype
    dof = qdot_nom.shape[-1]
    gj = jax.tree.map(lambda v: jnp.asarray(v, dtype)[..., None], g)  # per joint / row
    lb, ub = _joint_bounds(q, lower, upper, limited, qd_max, gj)
    if rate is not None:
        lb, ub = _rate_bounds(lb, ub, jnp.asarray(rate[0], dtype), rate[1])
    w = jnp.asarray(joint_weight, dtype)
    if jac is None:
        metric = w * jnp.eye(dof, dtype=dtype)
    else:
        metric = (jnp.einsum("...ki,...kj->...ij", jac, jac)
                  + w * jnp.eye(dof, dtype=dtype))
    cost = -jnp.einsum("...ij,...j->...i", metric, qdot_nom)
    if rows is None:
        G = jnp.zeros((*qdot_nom.shape[:-1], 0, dof), dtype)
        h = jnp.zeros((*qdot_nom.shape[:-1], 0), dtype)
    else:
        ok = valid & jnp.isfinite(distance)
        d = jnp.where(ok, distance, gj.d_influence)  # double where: no inf in a gradient
        r = (d - gj.d_safe) / (gj.d_influence - gj.d_safe)
        bound = gj.xi * _phi(r)  # a . qdot >= -bound
        if drift is not None:  # a . qdot + drift >= -xi phi
            bound = bound + jnp.where(ok, drift, 0.0)
        # What the velocity box allows along a: demand at most 90 % of it (module docstring).
        reach = _row_sum(jnp.maximum(rows * lb[..., None, :], rows * ub[..., None, :]))
        bound = jnp.maximum(bound, -REACH_FRACTION * reach)
        G = jnp.where(ok[..., None], -rows, 0.0)
        h = jnp.where(ok, bound, jnp.asarray(PHI_MAX, dtype))
    x, _, _, _, e = solve_qp_kernel(metric, cost, G, h, lb, ub, iterations, penalty)
    tol = float(np.sqrt(jnp.finfo(dtype).eps)) * 10.0
    relaxed = (jnp.max(e, axis=-1) > tol) if e.shape[-1] else jnp.zeros(x.shape[:-1], bool)
    return _toward_zero(x, G, h, lb, ub), relaxed


def _toward_zero(x, G, h, lb, ub):
    """x scaled by the largest t in [0, 1] that satisfies G (t x) <= h and lb <= t x <= ub,
    where qdot = 0 is feasible (every h >= 0, lb <= 0 <= ub: the arm is in the safe set).

    The feasible set is convex and holds 0, so t x stays feasible; the solver's residual
    (a fixed iteration count leaves ~1e-6 relative) then never lets a link close faster than
    its damper allows, and t = 1 wherever x is already feasible. Where 0 is infeasible (a
    start inside d_s or outside a joint limit) x is returned as solved (it moves out)."""
    ok = jnp.all(lb <= 0, axis=-1) & jnp.all(ub >= 0, axis=-1)
    t = jnp.ones(x.shape[:-1], x.dtype)
    if h.shape[-1]:
        ok &= jnp.all(h >= 0, axis=-1)
        gx = _row_sum(G * x[..., None, :])
        over = gx > h  # then gx > h >= 0 where ok: a positive denominator
        t = jnp.minimum(t, jnp.min(jnp.where(over, h / jnp.where(over, gx, 1.0), 1.0), -1))
    hi, lo = x > ub, x < lb
    t = jnp.minimum(t, jnp.min(jnp.where(hi, ub / jnp.where(hi, x, 1.0), 1.0), -1))
    t = jnp.minimum(t, jnp.min(jnp.where(lo, lb / jnp.where(lo, x, -1.0), 1.0), -1))
    return x * jnp.where(ok, jnp.clip(t, 0.0, 1.0), 1.0)[..., None]


def safe_velocity(qdot_nominal, q, q_lower, q_upper, qd_max, gains: DamperGains, rows=None,
                  distance=None, valid=None, jac=None, limited=None, joint_weight=0.01,
                  iterations: int = ITERATIONS, penalty: float = PENALTY):
    """The joint velocity closest to the nominal that satisfies every damper (module
    docstring).

    Args:
        qdot_nominal: (..., dof) nominal joint velocity, rad/s.
        q: (..., dof) joint positions, rad.
        q_lower: (..., dof) lower position limits, rad (used where `limited`).
        q_upper: (..., dof) upper position limits, rad (used where `limited`).
        qd_max: (..., dof) velocity limits, rad/s (> 0, finite).
        gains: DamperGains, each broadcastable to (...).
        rows: (..., K, dof) d_dot = a . qdot rows (`distance_rows`), m/rad; or None.
        distance: (..., K) signed distances, m (NaN / inf rows are ignored).
        valid: (..., K) bool, rows to use (default all).
        jac: (..., 3, dof) end-effector Jacobian for the task metric, or None (joint space).
        limited: (..., dof) bool, joints with position limits (default all).
        joint_weight: w of the metric J^T J + w I (static float, > 0).
        iterations: the QP solver's (`jaxdmp.qp.solve_qp`).
        penalty: the QP solver's (`jaxdmp.qp.solve_qp`).

    Returns:
        (qdot (..., dof) rad/s, relaxed (...) bool: the dampers conflicted and were
        relaxed, see `jaxdmp.qp`).
    """
    arrays = dict(qdot_nominal=qdot_nominal, q=q, q_lower=q_lower, q_upper=q_upper,
                  qd_max=qd_max, rows=rows, distance=distance, jac=jac)
    dtype = _checks.float_dtype(*(_checks.as_array(k, v) for k, v in arrays.items()
                                  if v is not None))
    qdot_nominal = _checks.check_finite(
        "qdot_nominal", _checks.as_float_array("qdot_nominal", qdot_nominal, dtype))
    dof = qdot_nominal.shape[-1] if qdot_nominal.ndim else 0
    if dof == 0:
        raise ValueError("qdot_nominal: expected shape (..., dof) with dof >= 1")
    conv = {}
    for k in ("q", "q_lower", "q_upper", "qd_max"):
        conv[k] = _checks.check_last_axis(k, _checks.check_finite(
            k, _checks.as_float_array(k, arrays[k], dtype)), dof)
    if _checks.is_concrete(conv["qd_max"]) and bool(np.any(np.asarray(conv["qd_max"]) <= 0)):
        raise ValueError("qd_max: must be > 0")
    if (rows is None) != (distance is None):
        raise ValueError("rows, distance: give both or neither")
    if rows is not None:
        rows = _checks.check_finite("rows", _checks.as_float_array("rows", rows, dtype))
        if rows.ndim < 2 or rows.shape[-1] != dof:
            raise ValueError(f"rows: expected shape (..., K, {dof}), got {tuple(rows.shape)}")
        distance = _checks.as_float_array("distance", distance, dtype)
        if distance.ndim < 1 or distance.shape[-1] != rows.shape[-2]:
            raise ValueError(f"distance: expected shape (..., {rows.shape[-2]}), got "
                             f"{tuple(distance.shape)}")
        valid = (jnp.ones(distance.shape, bool) if valid is None
                 else jnp.asarray(valid, bool))
    if jac is not None:
        jac = _checks.check_finite("jac", _checks.as_float_array("jac", jac, dtype))
        if jac.ndim < 2 or jac.shape[-1] != dof:
            raise ValueError(f"jac: expected shape (..., k, {dof}), got {tuple(jac.shape)}")
    limited = jnp.ones((dof,), bool) if limited is None else jnp.asarray(limited, bool)
    if not joint_weight > 0:
        raise ValueError(f"joint_weight: must be > 0, got {joint_weight}")
    gains = jax.tree.map(lambda v: jnp.asarray(v, dtype), gains)
    return _safe_velocity_jit(qdot_nominal, jac, rows, distance, valid, conv["q"],
                              conv["q_lower"], conv["q_upper"], limited, conv["qd_max"],
                              gains, float(joint_weight), int(iterations), float(penalty))


_safe_velocity_jit = jax.jit(safe_velocity_kernel, static_argnums=(11, 12, 13))
