"""Orientation DMPs on unit quaternions (Ude, Nemec, Petric, Morimoto, ICRA 2014).

The position DMP of `jaxdmp.dmp` with the difference g - x replaced by the rotation vector of
the rotation that takes q to g, and x' = v / tau by the quaternion kinematics. Same `DMP`
dataclass with dim = 3 (the forcing term lives in the tangent space: `dmp_params(dim=3)`, the
same bases, `forcing`), same forms:

- "hoffmann":   tau w' = K e(g, q) - D w - K e(g, q0) s + K f(s) + p
- "simplified": tau w' = K e(g, q) - D w + p        (no s-terms, no forcing term)

with e(g, q) = log(g q^*) (`quaternion_error`), tau q' = 1/2 (0, w) q (quaternion product)
and the canonical system tau s' = -alpha s, s: 1 -> 0.

Conventions:
- Quaternions are (..., 4) arrays, scalar first (w, x, y, z), as pytransform3d and jaxlie;
  q and -q are the same rotation. Inputs need not be unit: every function normalises them
  but `quaternion_multiply` and `quaternion_conjugate` (plain algebra); the zero quaternion
  reads as the identity inside the kernels, and the public DMP functions refuse it.
- `quaternion_log` returns the rotation vector angle * axis (twice the quaternion logarithm),
  angle in [0, pi]: the shortest rotation, so log(q) = log(-q) (at exactly pi both +-pi n
  are the same rotation; the sign follows q's). `quaternion_exp` is its inverse.
- Angular velocities are in the world frame, so they multiply from the left:
  q(t + dt) = exp(dt omega) q(t). The state's w is the *scaled* angular velocity
  tau * omega_world (radians); the physical one is w / tau, rad/s. e(g, q) is in the world
  frame too (it is the rotation vector of R_g R_q^T).
- p is a coupling term in the units of tau w' (added inside the bracket).
- Integration (`orientation_step`): semi-implicit Euler as for positions, w first, then
  q <- exp(dt w / tau) q with the new w (renormalised, so the norm does not drift in
  float32); the phase advanced exactly, s <- s exp(-alpha dt / tau). The rollout's q is
  sign-continuous from q0; compare rotations (or |<q1, q2>|), not components.
- Imitation (`imitate_orientation`): angular velocities by central differences on the
  sphere, w_t = log(q_{t+1} q_{t-1}^*) / (2 dt) (one-sided at the ends; the same scheme as
  `jnp.gradient` for positions and as pytransform3d's `quaternion_gradient`), accelerations
  by `jnp.gradient` of those, then the regression of `jaxdmp.imitate` on
  f_target = (tau^2 omega' + D tau omega) / K - e(g, q_t) + e(g, q0) s_t.

Relation to movement_primitives' CartesianDMP (orientation part): its system is
tau^2 omega' = alpha_y (beta_y e(g, q) - tau omega [- beta_y e(g, q0) s]) + f_mp(s), the
bracket with smooth_scaling=True. With K = alpha_y beta_y, D = alpha_y, w = tau omega it is
ours with f_mp = K f (same bases at overlap 0.8, so weights transfer as w_mp = K w_ours);
smooth_scaling=True is the hoffmann form, False with zero weights the simplified form. Its
Euler step (with int_dt = dt) is ours, but evaluates the phase at the end of each step:
start at s0 = phase(dt) to reproduce it. Its imitation zeroes the last sample's
acceleration (and, unless allow_final_velocity, velocity) and fits by ridge regression; ours
keeps the finite differences there and fits like `jaxdmp.imitate`.

Koutras & Doulgeri (CoRL 2019, PMLR 100, 2020) show that this formulation can oscillate and
deviate from the demonstrated pattern, because it treats e = log(g q^*) like a position
although de/dt is not -omega (it is -J(e) omega, J = I + O(|e|)); they write the DMP on
log(q g^*) itself and recover omega through J. We implement Ude's form: it is the one
movement_primitives and most of the literature use (so it is checked here step by step
against movement_primitives), and it reproduces an imitated demonstration (its targets use
the same error); the difference to theirs grows with the rotation still to go and matters
most when the goal changes mid-motion.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks
from jaxdmp import dmp as _dmp
from jaxdmp.dmp import DMP

__all__ = [
    "OrientationState",
    "imitate_orientation",
    "orientation_acceleration",
    "orientation_rollout",
    "orientation_step",
    "quaternion_conjugate",
    "quaternion_error",
    "quaternion_exp",
    "quaternion_from_matrix",
    "quaternion_log",
    "quaternion_multiply",
    "quaternion_to_matrix",
]

# Below this angle (radians) exp and log use their Taylor series: the closed forms are exact
# there too, but 0/0 at zero and sqrt'(0) in the gradient. The series' first dropped terms
# are at most (1e-3)^6 / 7 relative, far below float64's eps.
_SERIES_BELOW = 1e-3


class OrientationState(NamedTuple):
    """State of a batch of orientation DMPs.

    Attributes:
        q: (..., 4) unit quaternion (w, x, y, z), body to world.
        omega: (..., 3) scaled angular velocity tau * omega_world, radians.
        s: (...) phase, 1 at the start, decaying to 0.
    """

    q: jax.Array
    omega: jax.Array
    s: jax.Array


# --------------------------------------------------------------------------------- kernels


def _split(q):
    return q[..., 0], q[..., 1], q[..., 2], q[..., 3]


def _max_abs(v):
    """max_i |v_i| over the last axis (3 or 4), written out: a reduce over so small an axis
    is a library call on XLA:CPU (see DEVELOPERS.md)."""
    parts = [jnp.abs(v[..., i]) for i in range(v.shape[-1])]
    out = parts[0]
    for part in parts[1:]:
        out = jnp.maximum(out, part)
    return out


def quat_normalize(q):
    """q / |q| (..., 4); the identity for the zero quaternion. Divided first by its largest
    |component| (a constant to autodiff: the scale cancels exactly in q / |q|), so that |q|^2
    neither overflows nor underflows; the double where keeps the zero case's gradient finite."""
    m = jax.lax.stop_gradient(_max_abs(q))[..., None]
    ok = m > 0.0
    w, x, y, z = _split(q / jnp.where(ok, m, 1.0))
    nn = w * w + x * x + y * y + z * z  # in [1, 4] where ok; written out: no reduce kernel
    unit = jnp.stack([w, x, y, z], -1) * jax.lax.rsqrt(jnp.where(ok[..., 0], nn, 1.0))[..., None]
    identity = jnp.zeros_like(q).at[..., 0].set(1.0)
    return jnp.where(ok, unit, identity)


def quat_multiply(p, q):
    """Hamilton product p q of (..., 4) arrays (no normalisation)."""
    pw, px, py, pz = _split(p)
    qw, qx, qy, qz = _split(q)
    return jnp.stack([pw * qw - px * qx - py * qy - pz * qz,
                      pw * qx + px * qw + py * qz - pz * qy,
                      pw * qy - px * qz + py * qw + pz * qx,
                      pw * qz + px * qy - py * qx + pz * qw], -1)


def _conjugate(q):
    return q * jnp.asarray([1.0, -1.0, -1.0, -1.0], q.dtype)


def _log(q):
    """Rotation vector (..., 3) of q (..., 4): angle * axis, angle = 2 atan2(|v|, w) in
    [0, pi] after flipping q to w >= 0 (the shortest rotation)."""
    q = quat_normalize(q)
    q = jnp.where(q[..., :1] < 0.0, -q, q)
    w, x, y, z = _split(q)
    nn = x * x + y * y + z * z
    small = nn < _SERIES_BELOW**2  # then w = sqrt(1 - |v|^2) is 1 to 1e-6
    n = jnp.sqrt(jnp.where(small, 1.0, nn))
    ws = jnp.where(small, w, 1.0)
    r2 = jnp.where(small, nn, 0.0) / ws**2  # (|v| / w)^2
    # 2 atan(r) / |v| = (2 / w) atan(r) / r, r = |v| / w, by its series 1 - r^2/3 + r^4/5.
    series = 2.0 / ws * (1.0 - r2 / 3.0 + r2 * r2 / 5.0)
    factor = jnp.where(small, series, 2.0 * jnp.arctan2(n, w) / n)
    return factor[..., None] * q[..., 1:]


def quat_exp(r):
    """Unit quaternion (..., 4) of the rotation vector r (..., 3): (cos(t/2), sin(t/2) r / t),
    t = |r|."""
    m = jax.lax.stop_gradient(_max_abs(r))
    rx, ry, rz = r[..., 0], r[..., 1], r[..., 2]
    tt = rx * rx + ry * ry + rz * rz
    small = tt < _SERIES_BELOW**2
    # |r| scaled by its largest component (a constant to autodiff), so that a huge r's
    # square does not overflow; 1 where the series is used (no sqrt'(0)).
    ms = jnp.where(small, 1.0, m)
    sx, sy, sz = rx / ms, ry / ms, rz / ms
    t = ms * jnp.sqrt(jnp.where(small, 1.0, sx * sx + sy * sy + sz * sz))
    t2 = jnp.where(small, tt, 0.0)
    w = jnp.where(small, 1.0 - t2 / 8.0 + t2 * t2 / 384.0, jnp.cos(0.5 * t))
    k = jnp.where(small, 0.5 - t2 / 48.0 + t2 * t2 / 3840.0, jnp.sin(0.5 * t) / t)
    return jnp.concatenate([w[..., None], k[..., None] * r], -1)


def _error(goal, q):
    """log(goal q^*) (..., 3), world frame; inputs normalised (no overflow of the product)."""
    return _log(quat_multiply(quat_normalize(goal), _conjugate(quat_normalize(q))))


def _to_matrix(q):
    w, x, y, z = _split(quat_normalize(q))
    rows = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    return jnp.stack([jnp.stack(row, -1) for row in rows], -2)


def quat_from_matrix(R):
    """Unit quaternion (..., 4), w >= 0, of a rotation matrix R (..., 3, 3) (Shepperd's
    method): of the four forms 4w^2 = 1 + tr R, 4x^2 = 1 + 2 R_00 - tr R, ... it takes the
    largest, whose square root is then well away from 0 (the four sum to 4, so the largest is
    >= 1 for any matrix: no guard needed, values and gradients finite). A matrix that is not
    a rotation gives the normalised result of the same formulas."""
    r = [[R[..., i, j] for j in range(3)] for i in range(3)]
    t = [1.0 + r[0][0] + r[1][1] + r[2][2], 1.0 + r[0][0] - r[1][1] - r[2][2],
         1.0 - r[0][0] + r[1][1] - r[2][2], 1.0 - r[0][0] - r[1][1] + r[2][2]]
    a, b, c = r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]  # 4w (x, y, z)
    d, e, f = r[0][1] + r[1][0], r[0][2] + r[2][0], r[1][2] + r[2][1]  # 4xy, 4xz, 4yz
    candidates = [(t[0], a, b, c), (a, t[1], d, e), (b, d, t[2], f), (c, e, f, t[3])]
    num, best = candidates[0], t[0]
    for tk, cand in zip(t[1:], candidates[1:]):
        take = tk > best
        num = tuple(jnp.where(take, ck, nk) for ck, nk in zip(cand, num))
        best = jnp.where(take, tk, best)
    q = jnp.stack(num, -1) * (0.5 * jax.lax.rsqrt(best))[..., None]
    return quat_normalize(jnp.where(q[..., :1] < 0.0, -q, q))


def orientation_acceleration_kernel(dmp: DMP, state: OrientationState, goal, q0, coupling):
    """The kernels' quaternions (q, goal, q0) are unit already: the errors skip `_error`'s
    normalisation of the inputs (`_log` still normalises the product)."""
    q, omega, s = state
    tau_x = jnp.expand_dims(dmp.tau, -1)
    error = lambda a, b: _log(quat_multiply(a, _conjugate(b)))  # noqa: E731
    bracket = dmp.K * error(goal, q) - dmp.D * omega + coupling
    if dmp.form == "hoffmann":
        bracket = bracket + dmp.K * (_dmp.forcing_kernel(dmp, s) - error(goal, q0) * s[..., None])
    return omega / tau_x, bracket / tau_x, -dmp.alpha * s / dmp.tau


def _step(dmp: DMP, state: OrientationState, goal, q0, dt, coupling):
    _, omega_dot, _ = orientation_acceleration_kernel(dmp, state, goal, q0, coupling)
    omega = state.omega + dt * omega_dot
    q = quat_normalize(quat_multiply(quat_exp(dt * omega / jnp.expand_dims(dmp.tau, -1)), state.q))
    s = state.s * jnp.exp(-dmp.alpha * dt / dmp.tau)
    return OrientationState(q, omega, s)


def _rollout(dmp, q0, goal, dt, omega0, s0, q_start, steps, moving, coupling_fn):
    q0, goal, q_start = quat_normalize(q0), quat_normalize(goal), quat_normalize(q_start)
    goal_shape = goal.shape[1:] if moving else goal.shape
    batch = _dmp.dmp_batch_shape(dmp, q0.shape[:-1], goal_shape[:-1], omega0.shape[:-1],
                                 s0.shape, q_start.shape[:-1])
    init = OrientationState(jnp.broadcast_to(q0, (*batch, 4)),
                            jnp.broadcast_to(omega0, (*batch, 3)), jnp.broadcast_to(s0, batch))

    def body(state, g):
        g = goal if g is None else g
        coupling = 0.0 if coupling_fn is None else coupling_fn(state.q, state.omega)
        new = _step(dmp, state, g, q_start, dt, coupling)
        return new, new

    _, traj = jax.lax.scan(body, init, goal if moving else None, length=steps)
    return traj


def _angular_velocity(demo, dt):
    """World-frame angular velocities (..., T, 3), rad/s, of quaternions (..., T, 4) sampled
    every dt: central differences log(q_{t+1} q_{t-1}^*) / (2 dt), one-sided at the ends."""
    later = jnp.concatenate([demo[..., 1:, :], demo[..., -1:, :]], -2)  # q_{t+1}, q_{T-1}
    earlier = jnp.concatenate([demo[..., :1, :], demo[..., :-1, :]], -2)  # q_0, q_{t-1}
    steps = jnp.full(demo.shape[-2], 2.0, demo.dtype).at[0].set(1.0).at[-1].set(1.0)
    return _log(quat_multiply(later, _conjugate(earlier))) / (steps[:, None] * dt)


def _orientation_targets(demo, dt, K, D, alpha):
    """f_target (..., T, 3) and the phases s (..., T) of a (unit) demo (..., T, 4)."""
    n_t = demo.shape[-2]
    tau = (n_t - 1) * dt
    s = jnp.exp(-alpha[..., None] * (jnp.arange(n_t, dtype=demo.dtype) * dt) / tau)
    omega = _angular_velocity(demo, dt)
    omega_dot = jnp.gradient(omega, axis=-2) / dt
    q0, goal = demo[..., :1, :], demo[..., -1:, :]
    f_target = ((tau**2 * omega_dot + D * tau * omega) / K - _error(goal, demo)
                + _error(goal, q0) * s[..., None])
    return f_target, s


def _imitate(demo, dt, K, D, alpha, overlap, regularization, n_basis, method):
    demo = quat_normalize(demo)
    f_target, s = _orientation_targets(demo, dt, K, D, alpha)
    weights, centres, widths = _dmp.fit_weights(f_target, s, alpha, overlap, regularization,
                                                n_basis, method)
    tau = (demo.shape[-2] - 1) * dt
    return DMP(K, D, alpha, tau, weights, centres, widths, form="hoffmann", n_basis=n_basis)


_multiply_jit = jax.jit(quat_multiply)
_log_jit = jax.jit(_log)
_exp_jit = jax.jit(quat_exp)
_error_jit = jax.jit(_error)
_to_matrix_jit = jax.jit(_to_matrix)
_from_matrix_jit = jax.jit(quat_from_matrix)


def _unit_inputs(kernel):
    """`kernel(dmp, state, goal, q0, ...)` on normalised quaternions (the public functions
    accept any non-zero ones)."""
    def fn(dmp, state, goal, q0, *args):
        state = state._replace(q=quat_normalize(state.q))
        return kernel(dmp, state, quat_normalize(goal), quat_normalize(q0), *args)
    return fn


_acceleration_jit = jax.jit(_unit_inputs(orientation_acceleration_kernel))
_step_jit = jax.jit(_unit_inputs(_step))
_rollout_jit = jax.jit(_rollout, static_argnames=("steps", "moving", "coupling_fn"))
_imitate_jit = jax.jit(_imitate, static_argnames=("n_basis", "method"))


# ----------------------------------------------------------------------- validation helpers


def _array(name, x, size, dtype=None):
    """A floating array with last axis `size` (shapes only: usable on tracers)."""
    x = _checks.as_float_array(name, x, dtype)
    return _checks.check_last_axis(name, x, size)


def _quaternion(name, q, dtype):
    """A finite (..., 4) quaternion array of non-zero norm (values checked when concrete)."""
    q = _checks.check_finite(name, _array(name, q, 4, dtype))
    v = _checks.host_values(q)
    if v is not None and np.any(np.max(np.abs(v), axis=-1) == 0):
        raise ValueError(f"{name}: quaternions must have a non-zero norm (found (0, 0, 0, 0))")
    return q


def _vector(name, x, dtype):
    return _checks.check_finite(name, _array(name, x, 3, dtype))


def _as_dmp(dmp, dtype) -> DMP:
    dmp = _dmp.as_dmp(dmp, dtype)
    if dmp.dim != 3:
        raise ValueError(f"dmp: an orientation DMP has dim 3 (rotation vectors), got dim "
                         f"{dmp.dim}; build it with dmp_params(dim=3, ...)")
    return dmp


def _prepare(dmp, state, goal, q0, coupling):
    if not isinstance(state, OrientationState):
        raise TypeError(f"state: expected a jaxdmp OrientationState, got "
                        f"{type(state).__name__}")
    dtype = _checks.float_dtype(_checks.as_float_array("state.q", state.q),
                                _checks.as_float_array("state.omega", state.omega),
                                _checks.as_float_array("goal", goal))
    dmp = _as_dmp(dmp, dtype)
    q = _quaternion("state.q", state.q, dtype)
    omega = _vector("state.omega", state.omega, dtype)
    s = _checks.check_finite("state.s", _checks.as_float_array("state.s", state.s, dtype))
    goal = _quaternion("goal", goal, dtype)
    if q0 is None:
        if dmp.form == "hoffmann":
            raise ValueError("q0: the hoffmann form needs the start orientation q0")
        q0 = jnp.asarray([1.0, 0.0, 0.0, 0.0], dtype)
    q0 = _quaternion("q0", q0, dtype)
    coupling = _checks.check_finite("coupling",
                                    _checks.as_float_array("coupling", coupling, dtype))
    if coupling.ndim:
        _checks.check_last_axis("coupling", coupling, 3)
    _dmp.dmp_batch_shape(dmp, ("state.q", q.shape[:-1]), ("state.omega", omega.shape[:-1]),
                         ("state.s", s.shape), ("goal", goal.shape[:-1]), ("q0", q0.shape[:-1]),
                         ("coupling", coupling.shape[:-1]))
    return dmp, OrientationState(q, omega, s), goal, q0, coupling


# ------------------------------------------------------------------------------ public API


def quaternion_multiply(p, q) -> jax.Array:
    """Hamilton product p q (..., 4), broadcasting: for unit quaternions the rotation q
    followed by p. Bilinear, not normalised (as pytransform3d's `concatenate_quaternions`):
    finite wherever the product's components are representable."""
    p, q = _array("p", p, 4), _array("q", q, 4)
    dtype = _checks.float_dtype(p, q)
    return _multiply_jit(p.astype(dtype), q.astype(dtype))


def quaternion_conjugate(q) -> jax.Array:
    """(w, -x, -y, -z) (..., 4): the inverse rotation of a unit quaternion."""
    return _conjugate(_array("q", q, 4))


def quaternion_log(q) -> jax.Array:
    """Rotation vector angle * axis (..., 3), radians, of the quaternion q (..., 4) (twice
    the quaternion logarithm), angle in [0, pi]: the shortest rotation, the same for q and -q
    (but at exactly pi, w = 0, where +-pi n are one rotation and the sign follows q's).
    q is normalised; the zero quaternion gives 0."""
    return _log_jit(_array("q", q, 4))


def quaternion_exp(r) -> jax.Array:
    """Unit quaternion (cos(t/2), sin(t/2) r / t) (..., 4), t = |r|, of the rotation vector r
    (..., 3), radians (angle * axis): the exponential map, continuous in r (for t > pi it is
    the negative of pytransform3d's, which first wraps the angle into [0, pi])."""
    return _exp_jit(_array("r", r, 3))


def quaternion_error(goal, q) -> jax.Array:
    """log(goal q^*) (..., 3), radians: the rotation vector, in the world frame, of the
    shortest rotation taking q to goal (exp(e) q = +-goal). Broadcasting; inputs normalised."""
    goal, q = _array("goal", goal, 4), _array("q", q, 4)
    dtype = _checks.float_dtype(goal, q)
    return _error_jit(goal.astype(dtype), q.astype(dtype))


def quaternion_to_matrix(q) -> jax.Array:
    """Rotation matrix (..., 3, 3) of the quaternion q (..., 4) (normalised)."""
    return _to_matrix_jit(_array("q", q, 4))


def quaternion_from_matrix(R) -> jax.Array:
    """Unit quaternion (..., 4), scalar first, w >= 0, of a rotation matrix R (..., 3, 3)
    (Shepperd's method: accurate at every angle, incl. pi; NaN-free, gradients too)."""
    R = _checks.as_float_array("R", R)
    _checks.check_shape("R", R, (..., 3, 3))
    return _from_matrix_jit(R)


def orientation_acceleration(dmp: DMP, state: OrientationState, goal, q0, coupling=0.0):
    """Time derivatives of the orientation DMP state.

    Args:
        dmp: a DMP of dim 3 (its arrays are cast to the state's dtype).
        state: OrientationState with q (..., 4), omega (..., 3), s (...).
        goal: (..., 4) goal orientation g.
        q0: (..., 4) start orientation (the hoffmann form's -K e(g, q0) s term); may be None
            for the simplified form.
        coupling: (..., 3) or scalar coupling term p, in the units of tau w'.

    Returns:
        (angular velocity (..., 3) = omega / tau, world frame, rad/s; omega_dot (..., 3) = w',
        the derivative of the scaled angular velocity; sdot (...)). The physical angular
        acceleration is omega_dot / tau.
    """
    return _acceleration_jit(*_prepare(dmp, state, goal, q0, coupling))


def orientation_step(dmp: DMP, state: OrientationState, goal, q0, dt,
                     coupling=0.0) -> OrientationState:
    """One semi-implicit Euler step of length dt (seconds), coupling held fixed over the step:
    w <- w + dt w'(q, w, s); q <- exp(dt w / tau) q (the new w); s <- s exp(-alpha dt / tau).
    Arguments as in `orientation_acceleration`."""
    dmp, state, goal, q0, coupling = _prepare(dmp, state, goal, q0, coupling)
    dt = _checks.as_scalar("dt", dt, positive=True)
    _dmp.check_stable(dmp, dt)
    return _step_jit(dmp, state, goal, q0, jnp.asarray(dt, state.q.dtype), coupling)


def orientation_rollout(dmp: DMP, q0, goal, dt, steps: int, *, omega0=None, s0=None,
                        q_start=None, coupling_fn=None) -> OrientationState:
    """Open-loop rollout of `steps` semi-implicit Euler steps as one `lax.scan`.

    Args:
        dmp: a DMP of dim 3; its batch dims broadcast with those of q0 and goal.
        q0: (..., 4) start orientation (w, x, y, z); also the hoffmann form's q0.
        goal: fixed goal (..., 4), or a goal trajectory (steps, ..., 4), goal[k] acting
            during step k. A goal with one more dimension than q0 is a trajectory.
        dt: step, seconds, > 0.
        steps: number of steps (static).
        omega0: (..., 3) initial scaled angular velocity tau * omega_world; default 0.
        s0: (...) initial phase; default 1.
        q_start: (..., 4) the hoffmann form's q0 when the rollout resumes a motion from a
            later state (q0, omega0, s0); default q0.
        coupling_fn: optional static callable (q, omega) -> p (..., 3) evaluated every step;
            a new callable recompiles, so reuse one.

    Returns:
        OrientationState stacked over time, the states after each step: q (steps, ..., 4)
        (unit, sign-continuous from q0), omega (steps, ..., 3), s (steps, ...); the initial
        state is not included.
    """
    steps = _checks.as_int("steps", steps, minimum=1)
    if coupling_fn is not None and not callable(coupling_fn):
        raise TypeError("coupling_fn: expected a callable (q, omega) -> coupling or None")
    dtype = _checks.float_dtype(_checks.as_float_array("q0", q0),
                                _checks.as_float_array("goal", goal))
    dmp = _as_dmp(dmp, dtype)
    q0 = _quaternion("q0", q0, dtype)
    q_start = q0 if q_start is None else _quaternion("q_start", q_start, dtype)
    goal = _quaternion("goal", goal, dtype)
    moving = goal.ndim == q0.ndim + 1
    if moving and goal.shape[0] != steps:
        raise ValueError(f"goal: a goal trajectory needs {steps} steps on axis 0, "
                         f"got shape {tuple(goal.shape)}")
    omega0 = (jnp.zeros(q0.shape[:-1] + (3,), dtype) if omega0 is None
              else _vector("omega0", omega0, dtype))
    s0 = jnp.ones((), dtype) if s0 is None else _checks.check_finite(
        "s0", _checks.as_float_array("s0", s0, dtype))
    dt = _checks.as_scalar("dt", dt, positive=True)
    _dmp.check_stable(dmp, dt)
    _dmp.dmp_batch_shape(dmp, ("q0", q0.shape[:-1]),
                         ("goal", (goal.shape[1:] if moving else goal.shape)[:-1]),
                         ("omega0", omega0.shape[:-1]), ("s0", s0.shape),
                         ("q_start", q_start.shape[:-1]))
    return _rollout_jit(dmp, q0, goal, jnp.asarray(dt, dtype), omega0, s0, q_start,
                        steps=steps, moving=moving, coupling_fn=coupling_fn)


def imitate_orientation(demo, dt, n_basis: int = _dmp.N_BASIS_DEFAULT, K=_dmp.K_DEFAULT,
                        D=None, alpha=_dmp.ALPHA_DEFAULT, overlap=_dmp.OVERLAP_DEFAULT,
                        method: str = "lwr", regularization=1e-8) -> DMP:
    """Learns an orientation DMP (hoffmann form) from one demonstration.

    f_target(t) = (tau^2 omega_d' + D tau omega_d) / K - e(g, q_d) + e(g, q0) s(t), with q0, g
    the first and last samples, tau the demo's duration, omega_d the world-frame angular
    velocity by central differences on the sphere and omega_d' by `jnp.gradient` (see the
    module docstring); then the regression of `jaxdmp.imitate` ("lwr" or "least_squares").

    Args:
        demo: (..., T, 4) quaternions (w, x, y, z) sampled every dt seconds, T >= 3, non-zero
            (normalised here; signs may flip between samples). Leading dims: a batch of
            demonstrations, learned independently.
        dt: sample spacing, seconds, > 0.
        n_basis: as in `dmp_params`.
        K: as in `dmp_params` (scalar or (3,)).
        D: as in `dmp_params` (scalar or (3,); None: critical).
        alpha: as in `dmp_params`.
        overlap: as in `dmp_params`.
        method: "lwr" or "least_squares".
        regularization: >= 0, least squares only.

    Returns:
        DMP of dim 3 with tau = (T - 1) dt; reproduce with
        `orientation_rollout(dmp, q0, goal, dt, T - 1)` for any new start q0 and goal.
    """
    n_basis = _dmp.check_form("hoffmann", n_basis)
    overlap = _dmp.check_overlap(overlap)
    if method not in ("lwr", "least_squares"):
        raise ValueError(f"method: expected 'lwr' or 'least_squares', got {method!r}")
    regularization = _checks.as_scalar("regularization", regularization, nonnegative=True)
    demo = _quaternion("demo", _checks.as_float_array("demo", demo), None)
    if demo.ndim < 2 or demo.shape[-2] < 3:
        raise ValueError(f"demo: expected shape (..., T >= 3, 4), got {tuple(demo.shape)}")
    dtype = demo.dtype
    dt = jnp.asarray(_checks.as_scalar("dt", dt, positive=True), dtype)
    K = _checks.check_nonnegative("K", _checks.as_float_array("K", K, dtype))
    if _checks.is_concrete(K) and bool(np.any(np.asarray(K) == 0)):
        raise ValueError("K: imitation divides by K; it must be positive")
    D = 2.0 * jnp.sqrt(K) if D is None else _checks.as_float_array("D", D, dtype)
    _checks.check_nonnegative("D", D)
    alpha = _checks.check_nonnegative("alpha", _checks.as_float_array("alpha", alpha, dtype))
    for name, v in (("K", K), ("D", D)):
        if jnp.ndim(v) and jnp.shape(v)[-1] not in (1, 3):
            raise ValueError(f"{name}: last axis must be 1 or 3, got shape "
                             f"{tuple(jnp.shape(v))}")
    return _imitate_jit(demo, dt, K, D, alpha, jnp.asarray(overlap, dtype),
                        jnp.asarray(regularization, dtype), n_basis=n_basis, method=method)

