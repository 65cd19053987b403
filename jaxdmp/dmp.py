"""Dynamic movement primitives (Hoffmann et al. 2009) and the seed's simplified form.

One system, two static configurations (`DMP.form`):

- "hoffmann" (Hoffmann, Pastor, Park, Schaal, ICRA 2009):
      tau v' = K (g - x) - D v - K (g - x0) s + K f(s) + p
- "simplified" (the seed's eq. 6: no s-terms, no forcing term; tau = 1 gives it verbatim):
      tau v' = K (g - x) - D v + p

with, in both, tau x' = v and the canonical system tau s' = -alpha s (s: 1 -> 0), and

      f(s) = sum_i w_i psi_i(s) s / sum_i psi_i(s),   psi_i(s) = exp(-h_i (s - c_i)^2).

Conventions:
- x, g, x0 in metres (or any unit: the system is linear); t, tau, dt in seconds.
- v is the *scaled* velocity: v = tau dx/dt. The physical acceleration is v' / tau.
- p is a coupling acceleration in the units of tau v' (added inside the bracket), e.g. the
  steering term `jaxdmp.field.steering_acceleration(x, v, ...)`, evaluated with the scaled v.
- Temporal scaling: the trajectory of a DMP with tau' = c tau is the same path traced in c
  times the time (x_{c tau}(c t) = x_tau(t)).
- Integration (`dmp_step`): semi-implicit (symplectic) Euler, v first, then x with the new
  v; the phase is advanced exactly, s <- s exp(-alpha dt / tau) (no drift, never negative).
  This is the scheme of movement_primitives' Euler step (which evaluates the phase at the end
  of the step; start at s0 = phase(dt) to reproduce it exactly).

Default gains follow movement_primitives: K = 25 * 6.25 = 156.25 with critical damping
D = 2 sqrt(K) = 25, and alpha = ln(100), so that the phase is 1 % at t = tau.
Basis functions (`dmp_params`, `imitate`): centres evenly spaced in time over [0, tau],
c_i = exp(-alpha i / (n - 1)); widths from the neighbour spacing, h_i = ln(1/overlap) /
(c_{i+1} - c_i)^2, so that psi_i(c_{i+1}) = overlap (default 1/2), the last width repeating
the previous one. This is movement_primitives' construction (it uses overlap 0.8): with the
same overlap the bases coincide and weights transfer as w_theirs = K w_ours.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks

__all__ = [
    "ALPHA_DEFAULT",
    "DMP",
    "DMPState",
    "DMP_FORMS",
    "K_DEFAULT",
    "N_BASIS_DEFAULT",
    "OVERLAP_DEFAULT",
    "dmp_acceleration",
    "dmp_params",
    "dmp_rollout",
    "dmp_step",
    "forcing",
    "imitate",
    "phase",
]

DMP_FORMS = ("hoffmann", "simplified")
"""The DMP forms: Hoffmann et al. 2009, and the seed's simplified eq. 6."""
K_DEFAULT = 156.25  # movement_primitives' alpha_y * beta_y = 25 * 6.25; 2 sqrt(K) = 25
"""Default spring constant K (movement_primitives' 25 * 6.25; critical D = 25)."""
ALPHA_DEFAULT = math.log(100.0)  # s(tau) = 0.01
"""Default canonical decay alpha = ln(100): the phase is 1 % at t = tau."""
OVERLAP_DEFAULT = 0.5  # psi_i(c_{i+1}) = 1/2
"""Default overlap: a basis function's value at its neighbour's centre."""
N_BASIS_DEFAULT = 20
"""Default number of basis functions of the forcing term."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DMP:
    """Parameters of a DMP. Build with `dmp_params` or `imitate`.

    Attributes:
        K: spring constant, dimensionless (time enters through tau: with tau = 1 s it acts as
            a stiffness in 1/s^2); broadcastable to positions (..., dim): a scalar, per
            dimension (dim,), or per scene (B, 1) / (B, dim).
        D: damping, dimensionless, same shapes as K (critical: 2 sqrt(K)).
        alpha: canonical-system decay, dimensionless, broadcastable to the batch shape (...).
        tau: temporal scale, seconds, > 0, broadcastable to the batch shape (...).
        weights: (..., dim, n_basis) forcing-term weights, metres (f enters as K f).
        centres: (..., n_basis) basis centres in phase.
        widths: (..., n_basis) basis widths h_i >= 0.
        form: static, "hoffmann" or "simplified" (the latter ignores the forcing term).
        n_basis: static number of basis functions.
    """

    K: jax.Array
    D: jax.Array
    alpha: jax.Array
    tau: jax.Array
    weights: jax.Array
    centres: jax.Array
    widths: jax.Array
    form: str = dataclasses.field(default="hoffmann", metadata=dict(static=True))
    n_basis: int = dataclasses.field(default=N_BASIS_DEFAULT, metadata=dict(static=True))

    @property
    def dim(self) -> int:
        return int(jnp.shape(self.weights)[-2])

    @property
    def dtype(self):
        return jnp.result_type(self.weights)


class DMPState(NamedTuple):
    """State of a batch of DMPs.

    Attributes:
        x: (..., dim) position, metres.
        v: (..., dim) scaled velocity tau dx/dt, metres.
        s: (...) phase, 1 at the start, decaying to 0.
    """

    x: jax.Array
    v: jax.Array
    s: jax.Array


# ----------------------------------------------------------------------- validation helpers


def _basis(n_basis: int, alpha, overlap, dtype):
    """Centres c_i = exp(-alpha i / (n - 1)) and widths ln(1/overlap) / (c_{i+1} - c_i)^2."""
    i = jnp.arange(n_basis, dtype=dtype)
    centres = jnp.exp(-jnp.asarray(alpha, dtype)[..., None] * i / (n_basis - 1))
    gaps = centres[..., :-1] - centres[..., 1:]
    widths = -jnp.log(jnp.asarray(overlap, dtype))[..., None] / gaps**2
    widths = jnp.concatenate([widths, widths[..., -1:]], axis=-1)
    return centres, widths


def check_form(form, n_basis) -> int:
    if not isinstance(form, str):
        raise TypeError(f"form: expected one of {DMP_FORMS}, got {type(form).__name__}")
    if form not in DMP_FORMS:
        raise ValueError(f"form: expected one of {DMP_FORMS}, got {form!r}")
    return _checks.as_int("n_basis", n_basis, minimum=2)


_check_positive = _checks.check_positive


def check_stable(dmp: DMP, dt) -> None:
    """Semi-implicit Euler of the spring-damper needs dt sqrt(K) / tau and dt D / tau well
    below 2; refuses steps past 1 with a clear message instead of an overflow later (every
    entry point that integrates: `dmp_step`, `dmp_rollout`, `rollout`, `tuning.evaluate`,
    `tuning.tune`). Checked when dt and the gains are concrete."""
    arrays = (dmp.K, dmp.D, dmp.tau)
    if not all(_checks.is_concrete(a) for a in (*arrays, dt)):
        return
    k, d, tau = (np.asarray(_checks.host_values(a), np.float64) for a in arrays)
    dt = float(np.max(np.asarray(_checks.host_values(dt), np.float64)))
    if min(k.size, d.size, tau.size) == 0:
        return
    tau_min = float(np.min(tau))
    worst = dt * max(float(np.max(np.sqrt(np.maximum(k, 0.0)))), float(np.max(d))) / tau_min
    if not worst < 1.0:
        raise ValueError(f"dt = {dt} s is too large for these gains: dt * max(sqrt(K), D) / tau"
                         f" = {worst:.3g} must be < 1 for a stable integration; use a smaller dt")


def _as_dtype(dtype):
    """A floating dtype (None: JAX's default float), with a clear error otherwise."""
    dt = _checks.as_float_dtype("dtype", dtype)
    return jnp.dtype(jnp.result_type(float)) if dt is None else dt


def as_dmp(dmp, dtype) -> DMP:
    """Validates a DMP and casts its arrays to `dtype` (the dtype of the state)."""
    if not isinstance(dmp, DMP):
        raise TypeError(f"dmp: expected a jaxdmp.DMP, got {type(dmp).__name__}")
    check_form(dmp.form, dmp.n_basis)
    f = {k.name: _checks.as_float_array(f"dmp.{k.name}", getattr(dmp, k.name), dtype)
         for k in dataclasses.fields(DMP) if k.name not in ("form", "n_basis")}
    if f["weights"].ndim < 2 or f["weights"].shape[-1] != dmp.n_basis \
            or f["weights"].shape[-2] < 1:
        raise ValueError(f"dmp.weights: expected shape (..., dim >= 1, {dmp.n_basis}), "
                         f"got {tuple(f['weights'].shape)}")
    for name in ("centres", "widths"):
        _checks.check_last_axis(f"dmp.{name}", f[name], dmp.n_basis)
    for name in ("K", "D", "alpha", "widths"):
        _checks.check_nonnegative(f"dmp.{name}", f[name])
    for name in ("weights", "centres"):
        _checks.check_finite(f"dmp.{name}", f[name])
    _check_positive("dmp.tau", f["tau"])
    return DMP(**f, form=dmp.form, n_basis=dmp.n_basis)


def check_overlap(overlap) -> float:
    overlap = _checks.as_scalar("overlap", overlap)
    if not 0.0 < overlap < 1.0:
        raise ValueError(f"overlap: expected a value in (0, 1), got {overlap}")
    return overlap


def dmp_batch_shape(dmp: DMP, *shapes) -> tuple[int, ...]:
    """Broadcast batch shape of a DMP's arrays and of state-like shapes: `shapes` are batch
    shapes, or (name, batch shape) pairs so that a clash names both arguments."""
    lead = lambda a, k: tuple(jnp.shape(a))[: max(0, jnp.ndim(a) - k)]  # noqa: E731
    named = [("dmp.K", lead(dmp.K, 1)), ("dmp.D", lead(dmp.D, 1)),
             ("dmp.alpha", jnp.shape(dmp.alpha)), ("dmp.tau", jnp.shape(dmp.tau)),
             ("dmp.weights", lead(dmp.weights, 2)), ("dmp.centres", lead(dmp.centres, 1)),
             ("dmp.widths", lead(dmp.widths, 1))]
    named += [s if isinstance(s, tuple) and len(s) == 2 and isinstance(s[0], str)
              else ("state", s) for s in shapes]
    return tuple(_checks.broadcast_named(*named))


def _position(name, x, dim, dtype):
    x = _checks.as_float_array(name, x, dtype)
    _checks.check_last_axis(name, x, dim)
    _checks.check_finite(name, x)
    return x


# --------------------------------------------------------------------------------- kernels


def forcing_kernel(dmp: DMP, s):
    """f(s) (..., dim). Normalised RBFs as a softmax of -h (s - c)^2: the shift by the largest
    exponent leaves psi_i / sum psi unchanged and keeps the denominator >= 1, so the division
    can never be 0/0 (where every psi_i underflows the shifted form is the continuous limit:
    the weight of the nearest basis function)."""
    logits = -dmp.widths * (s[..., None] - dmp.centres) ** 2
    logits = logits - jax.lax.stop_gradient(jnp.max(logits, axis=-1, keepdims=True))
    psi = jnp.exp(logits)
    act = psi / jnp.sum(psi, axis=-1, keepdims=True)
    return s[..., None] * jnp.sum(dmp.weights * act[..., None, :], axis=-1)


def dmp_acceleration_kernel(dmp: DMP, state: DMPState, goal, x0, coupling):
    x, v, s = state
    tau_x = jnp.expand_dims(dmp.tau, -1)
    bracket = dmp.K * (goal - x) - dmp.D * v + coupling
    if dmp.form == "hoffmann":
        bracket = bracket + dmp.K * (forcing_kernel(dmp, s) - (goal - x0) * s[..., None])
    return v / tau_x, bracket / tau_x, -dmp.alpha * s / dmp.tau


def dmp_step_kernel(dmp: DMP, state: DMPState, goal, x0, dt, coupling):
    _, vdot, _ = dmp_acceleration_kernel(dmp, state, goal, x0, coupling)
    v = state.v + dt * vdot
    x = state.x + dt * v / jnp.expand_dims(dmp.tau, -1)
    s = state.s * jnp.exp(-dmp.alpha * dt / dmp.tau)
    return DMPState(x, v, s)


def _rollout(dmp, x0, goal, dt, v0, s0, x_start, steps, moving, coupling_fn):
    goal_shape = goal.shape[1:] if moving else goal.shape
    batch = dmp_batch_shape(dmp, x0.shape[:-1], goal_shape[:-1], v0.shape[:-1], s0.shape,
                            x_start.shape[:-1])
    dim = x0.shape[-1]
    init = DMPState(jnp.broadcast_to(x0, (*batch, dim)), jnp.broadcast_to(v0, (*batch, dim)),
                    jnp.broadcast_to(s0, batch))

    def body(state, g):
        g = goal if g is None else g
        coupling = 0.0 if coupling_fn is None else coupling_fn(state.x, state.v)
        new = dmp_step_kernel(dmp, state, g, x_start, dt, coupling)
        return new, new

    _, traj = jax.lax.scan(body, init, goal if moving else None, length=steps)
    return traj


def _imitate(demo, dt, K, D, alpha, overlap, regularization, n_basis, form, method):
    dtype = demo.dtype
    n_t = demo.shape[-2]
    tau = (n_t - 1) * dt
    t = jnp.arange(n_t, dtype=dtype) * dt
    s = jnp.exp(-alpha[..., None] * t / tau)  # (..., T)
    xd = jnp.gradient(demo, axis=-2) / dt
    xdd = jnp.gradient(xd, axis=-2) / dt
    x0, goal = demo[..., :1, :], demo[..., -1:, :]
    f_target = ((tau**2 * xdd + D * tau * xd) / K - (goal - demo)
                + (goal - x0) * s[..., None])  # (..., T, dim)
    weights, centres, widths = fit_weights(f_target, s, alpha, overlap, regularization,
                                           n_basis, method)
    return DMP(K, D, alpha, tau, weights, centres, widths, form=form, n_basis=n_basis)


def fit_weights(f_target, s, alpha, overlap, regularization, n_basis, method):
    """Forcing-term weights (..., dim, n_basis) fitted to targets f_target (..., T, dim) at
    phases s (..., T), with the basis (centres, widths) of `_basis`; see `imitate` for the
    two methods. Shared by `imitate` and `jaxdmp.orientation.imitate_orientation`."""
    dtype = f_target.dtype
    centres, widths = _basis(n_basis, alpha, overlap, dtype)
    logits = -widths[..., None, :] * (s[..., None] - centres[..., None, :]) ** 2  # (.., T, n)
    if method == "lwr":
        # Per-basis rescaling by its largest value over the demo: cancels in the ratio
        # below and keeps psi from underflowing for narrow bases.
        logits = logits - jax.lax.stop_gradient(jnp.max(logits, axis=-2, keepdims=True))
        psi = jnp.exp(logits)
        num = jnp.einsum("...tn,...td->...dn", s[..., None] * psi, f_target)
        den = jnp.sum(s[..., None] ** 2 * psi, axis=-2)[..., None, :]  # (..., 1, n)
        ok = den > 0.0
        weights = jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)
    else:
        # Global least squares on the features s psi_i / sum psi (the forcing term's own
        # form), ridge-regularised relative to the mean feature energy.
        logits = logits - jax.lax.stop_gradient(jnp.max(logits, axis=-1, keepdims=True))
        psi = jnp.exp(logits)
        phi = s[..., None] * psi / jnp.sum(psi, axis=-1, keepdims=True)  # (..., T, n)
        gram = jnp.einsum("...tn,...tm->...nm", phi, phi)
        ridge = regularization * jnp.mean(jnp.diagonal(gram, axis1=-2, axis2=-1), axis=-1)
        gram = gram + ridge[..., None, None] * jnp.eye(n_basis, dtype=dtype)
        rhs = jnp.einsum("...tn,...td->...nd", phi, f_target)
        weights = jnp.swapaxes(jnp.linalg.solve(gram, rhs), -1, -2)
    return weights, centres, widths


_forcing_jit = jax.jit(forcing_kernel)
_acceleration_jit = jax.jit(dmp_acceleration_kernel)
_step_jit = jax.jit(dmp_step_kernel)
_rollout_jit = jax.jit(_rollout, static_argnames=("steps", "moving", "coupling_fn"))
_imitate_jit = jax.jit(_imitate, static_argnames=("n_basis", "form", "method"))


# ------------------------------------------------------------------------------ public API


def dmp_params(dim: int = 3, n_basis: int = N_BASIS_DEFAULT, K=K_DEFAULT, D=None,
               alpha=ALPHA_DEFAULT, tau=1.0, form: str = "hoffmann", weights=None,
               overlap=OVERLAP_DEFAULT, dtype=None) -> DMP:
    """A DMP with the default basis (see module docstring).

    Args:
        dim: number of position dimensions.
        n_basis: number of basis functions, >= 2.
        K: spring constant >= 0 (scalar, (dim,), or per scene broadcastable to (..., dim)).
        D: damping >= 0; None for critical damping 2 sqrt(K).
        alpha: canonical decay >= 0.
        tau: temporal scale, seconds, > 0.
        form: "hoffmann" or "simplified".
        weights: (..., dim, n_basis) forcing weights, metres; None for zeros.
        overlap: in (0, 1), value of psi_i at the neighbouring centre.
        dtype: floating dtype of the arrays; None for JAX's default float.

    Examples:
        The defaults: K = 156.25, critically damped (D = 2 sqrt(K) = 25), no forcing.

        >>> import jaxdmp
        >>> dmp = jaxdmp.dmp_params(dim=2)
        >>> float(dmp.K), float(dmp.D), dmp.weights.shape
        (156.25, 25.0, (2, 20))
    """
    dim = _checks.as_int("dim", dim, minimum=1)
    n_basis = check_form(form, n_basis)
    overlap = check_overlap(overlap)
    dtype = _as_dtype(dtype)
    K = _checks.check_nonnegative("K", _checks.as_float_array("K", K, dtype))
    D = 2.0 * jnp.sqrt(K) if D is None else _checks.as_float_array("D", D, dtype)
    _checks.check_nonnegative("D", D)
    alpha = _checks.check_nonnegative("alpha", _checks.as_float_array("alpha", alpha, dtype))
    tau = _check_positive("tau", _checks.as_float_array("tau", tau, dtype))
    _checks.broadcast_named(("K", jnp.shape(K)[:-1]), ("D", jnp.shape(D)[:-1]),
                            ("alpha", jnp.shape(alpha)), ("tau", jnp.shape(tau)))
    for name, v in (("K", K), ("D", D)):
        if jnp.ndim(v) and jnp.shape(v)[-1] not in (1, dim):
            raise ValueError(f"{name}: last axis must be 1 or dim = {dim}, got shape "
                             f"{tuple(jnp.shape(v))}")
    if weights is None:
        weights = jnp.zeros((dim, n_basis), dtype)
    weights = _checks.as_float_array("weights", weights, dtype)
    if weights.ndim < 2 or weights.shape[-2:] != (dim, n_basis):
        raise ValueError(f"weights: expected shape (..., {dim}, {n_basis}), "
                         f"got {tuple(weights.shape)}")
    centres, widths = _basis(n_basis, alpha, overlap, dtype)
    return as_dmp(DMP(K, D, alpha, tau, weights, centres, widths, form=form, n_basis=n_basis),
                  dtype)


def phase(t, alpha=ALPHA_DEFAULT, tau=1.0):
    """Canonical system s(t) = exp(-alpha t / tau), the solution of tau s' = -alpha s, s(0) = 1.
    t, tau in seconds; broadcasting."""
    t, alpha, tau = (_checks.as_array(n, v) for n, v in (("t", t), ("alpha", alpha),
                                                           ("tau", tau)))
    dtype = _checks.float_dtype(t, alpha, tau)
    t = _checks.check_finite("t", _checks.as_float_array("t", t, dtype))
    alpha = _checks.check_nonnegative("alpha", _checks.as_float_array("alpha", alpha, dtype))
    tau = _check_positive("tau", _checks.as_float_array("tau", tau, dtype))
    _checks.broadcast_named(("t", t.shape), ("alpha", alpha.shape), ("tau", tau.shape))
    return jnp.exp(-alpha * t / tau)


def forcing(dmp: DMP, s) -> jax.Array:
    """Forcing term f(s) (..., dim) at phase s (...), metres (it enters as K f(s)).

    Computed for either form (the simplified form does not use it)."""
    s = _checks.check_finite("s", _checks.as_float_array("s", s))
    return _forcing_jit(as_dmp(dmp, s.dtype), s)


def _prepare(dmp, state, goal, x0, coupling):
    if not isinstance(state, DMPState):
        raise TypeError(f"state: expected a jaxdmp.dmp.DMPState, got {type(state).__name__}")
    dtype = _checks.float_dtype(_checks.as_float_array("state.x", state.x),
                                _checks.as_float_array("state.v", state.v),
                                _checks.as_float_array("goal", goal))
    dmp = as_dmp(dmp, dtype)
    dim = dmp.dim
    x = _position("state.x", state.x, dim, dtype)
    v = _position("state.v", state.v, dim, dtype)
    s = _checks.check_finite("state.s", _checks.as_float_array("state.s", state.s, dtype))
    goal = _position("goal", goal, dim, dtype)
    if x0 is None:
        if dmp.form == "hoffmann":
            raise ValueError("x0: the hoffmann form needs the start position x0")
        x0 = jnp.zeros((dim,), dtype)
    x0 = _position("x0", x0, dim, dtype)
    coupling = _checks.check_finite("coupling",
                                    _checks.as_float_array("coupling", coupling, dtype))
    if coupling.ndim:
        _checks.check_last_axis("coupling", coupling, dim)
    dmp_batch_shape(dmp, ("state.x", x.shape[:-1]), ("state.v", v.shape[:-1]),
                    ("state.s", s.shape), ("goal", goal.shape[:-1]), ("x0", x0.shape[:-1]),
                    ("coupling", coupling.shape[:-1]))
    return dmp, DMPState(x, v, s), goal, x0, coupling


def dmp_acceleration(dmp: DMP, state: DMPState, goal, x0, coupling=0.0):
    """Time derivatives (xdot, vdot, sdot) of the DMP state.

    Args:
        dmp: a DMP (its arrays are cast to the state's dtype).
        state: DMPState with x, v (..., dim), s (...).
        goal: (..., dim) goal g, metres.
        x0: (..., dim) start position (the hoffmann form's -K (g - x0) s term); may be None
            for the simplified form.
        coupling: (..., dim) or scalar coupling term p, in the units of tau v' (e.g. the
            steering term evaluated with the scaled velocity state.v).

    Returns:
        (xdot (..., dim) = v / tau, vdot (..., dim) = v', sdot (...)). The physical
        acceleration is vdot / tau.
    """
    return _acceleration_jit(*_prepare(dmp, state, goal, x0, coupling))


def dmp_step(dmp: DMP, state: DMPState, goal, x0, dt, coupling=0.0) -> DMPState:
    """One semi-implicit Euler step of length dt (seconds), coupling held fixed over the step:
    v <- v + dt v'(x, v, s); x <- x + dt v / tau (the new v); s <- s exp(-alpha dt / tau)."""
    dmp, state, goal, x0, coupling = _prepare(dmp, state, goal, x0, coupling)
    dt = _checks.as_scalar("dt", dt, positive=True)
    check_stable(dmp, dt)
    return _step_jit(dmp, state, goal, x0, jnp.asarray(dt, state.x.dtype), coupling)


def dmp_rollout(dmp: DMP, x0, goal, dt, steps: int, *, v0=None, s0=None, x_start=None,
                coupling_fn=None) -> DMPState:
    """Open-loop rollout of `steps` semi-implicit Euler steps as one `lax.scan`.

    Args:
        dmp: a DMP; its batch dims broadcast with those of x0 and goal.
        x0: (..., dim) start position, metres; also the hoffmann form's x0.
        goal: fixed goal (..., dim), or a goal trajectory (steps, ..., dim), goal[k] acting
            during step k (real-time goal adaptation). A goal with one more dimension than
            x0 is a trajectory (broadcast x0 to the batch shape to disambiguate).
        dt: step, seconds, > 0.
        steps: number of steps (static).
        v0: (..., dim) initial scaled velocity; default 0.
        s0: (...) initial phase; default 1.
        x_start: (..., dim) the hoffmann form's start x0 when the rollout resumes a motion
            from a later state (x0, v0, s0); default x0.
        coupling_fn: optional static callable (x, v) -> p (..., dim) evaluated every step
            (e.g. a closure over `jaxdmp.field` with fixed obstacles); a new callable
            recompiles, so reuse one.

    Returns:
        DMPState stacked over time, the states after each step: x, v (steps, ..., dim),
        s (steps, ...); the initial state is not included.

    Examples:
        A DMP without forcing from (0, 0) to (1, 2) m, 300 steps of 0.01 s (3 tau). At s = 1
        the spring K (g - x0) and the start term -K (g - x0) s cancel, so the first step does
        not move; by t = 3 tau (s = 1e-6) the critically damped spring has settled on the goal.

        >>> import numpy as np, jaxdmp
        >>> tr = jaxdmp.dmp_rollout(jaxdmp.dmp_params(dim=2), np.array([0.0, 0.0]),
        ...                         np.array([1.0, 2.0]), 0.01, 300)
        >>> tr.x.shape
        (300, 2)
        >>> tr.x[0].tolist()
        [0.0, 0.0]
        >>> [round(float(v), 3) for v in tr.x[-1]]
        [1.0, 2.0]
    """
    steps = _checks.as_int("steps", steps, minimum=1)
    if coupling_fn is not None and not callable(coupling_fn):
        raise TypeError("coupling_fn: expected a callable (x, v) -> coupling or None")
    dtype = _checks.float_dtype(_checks.as_float_array("x0", x0),
                                _checks.as_float_array("goal", goal))
    dmp = as_dmp(dmp, dtype)
    dim = dmp.dim
    x0 = _position("x0", x0, dim, dtype)
    x_start = x0 if x_start is None else _position("x_start", x_start, dim, dtype)
    goal = _position("goal", goal, dim, dtype)
    moving = goal.ndim == x0.ndim + 1
    if moving and goal.shape[0] != steps:
        raise ValueError(f"goal: a goal trajectory needs {steps} steps on axis 0, "
                         f"got shape {tuple(goal.shape)}")
    v0 = jnp.zeros_like(x0) if v0 is None else _position("v0", v0, dim, dtype)
    s0 = jnp.ones((), dtype) if s0 is None else _checks.check_finite(
        "s0", _checks.as_float_array("s0", s0, dtype))
    dt = _checks.as_scalar("dt", dt, positive=True)
    check_stable(dmp, dt)
    dt = jnp.asarray(dt, dtype)
    dmp_batch_shape(dmp, ("x0", x0.shape[:-1]),
                    ("goal", (goal.shape[1:] if moving else goal.shape)[:-1]),
                    ("v0", v0.shape[:-1]), ("s0", s0.shape), ("x_start", x_start.shape[:-1]))
    return _rollout_jit(dmp, x0, goal, dt, v0, s0, x_start, steps=int(steps), moving=moving,
                        coupling_fn=coupling_fn)


def imitate(demo, dt, n_basis: int = N_BASIS_DEFAULT, K=K_DEFAULT, D=None,
            alpha=ALPHA_DEFAULT, form: str = "hoffmann", overlap=OVERLAP_DEFAULT,
            method: str = "lwr", regularization=1e-8) -> DMP:
    """Learns the forcing term from one demonstration by locally weighted regression.

    f_target(t) = (tau^2 x_d'' + D tau x_d') / K - (g - x_d) + (g - x0) s(t), with x0, g the
    first and last samples, tau the demo's duration, x_d' and x_d'' by central finite
    differences (one-sided at the ends); then, with method "lwr" (locally weighted
    regression, Schaal & Atkeson), per dimension and basis function
    w_i = sum_t s psi_i f_target / sum_t s^2 psi_i (0 where the denominator vanishes);
    with method "least_squares", the weights minimising sum_t |f(s_t) - f_target(t)|^2
    (ridge `regularization` times the mean feature energy). LWR fits each basis alone and
    blurs the target where bases overlap; least squares fits the forcing term as a whole
    (what movement_primitives does), better for few, wide basis functions.

    Args:
        demo: (..., T, dim) positions sampled every dt seconds, T >= 3 (leading dims: a batch
            of demonstrations, learned independently).
        dt: sample spacing, seconds, > 0.
        n_basis: as in `dmp_params`.
        K: as in `dmp_params` (scalar or (dim,)).
        D: as in `dmp_params` (scalar or (dim,); None: critical).
        alpha: as in `dmp_params`.
        overlap: as in `dmp_params`.
        form: must be "hoffmann" (the simplified form has no forcing term to learn).
        method: "lwr" or "least_squares".
        regularization: >= 0, least squares only.

    Returns:
        DMP with tau = (T - 1) dt; reproduce with `dmp_rollout(dmp, x0, goal, dt, T - 1)` for
        any new start x0 and goal.
    """
    n_basis = check_form(form, n_basis)
    if form != "hoffmann":
        raise ValueError("form: imitate needs 'hoffmann' (the simplified form has no forcing "
                         "term to learn)")
    overlap = check_overlap(overlap)
    if method not in ("lwr", "least_squares"):
        raise ValueError(f"method: expected 'lwr' or 'least_squares', got {method!r}")
    regularization = _checks.as_scalar("regularization", regularization, nonnegative=True)
    demo = _checks.check_finite("demo", _checks.as_float_array("demo", demo))
    if demo.ndim < 2 or demo.shape[-2] < 3 or demo.shape[-1] < 1:
        raise ValueError(f"demo: expected shape (..., T >= 3, dim >= 1), got "
                         f"{tuple(demo.shape)}")
    dtype = demo.dtype
    dt = jnp.asarray(_checks.as_scalar("dt", dt, positive=True), dtype)
    K = _checks.check_nonnegative("K", _checks.as_float_array("K", K, dtype))
    if _checks.is_concrete(K) and bool(np.any(np.asarray(K) == 0)):
        raise ValueError("K: imitation divides by K; it must be positive")
    D = 2.0 * jnp.sqrt(K) if D is None else _checks.as_float_array("D", D, dtype)
    _checks.check_nonnegative("D", D)
    alpha = _checks.check_nonnegative("alpha", _checks.as_float_array("alpha", alpha, dtype))
    return _imitate_jit(demo, dt, K, D, alpha, jnp.asarray(overlap, dtype),
                        jnp.asarray(regularization, dtype), n_basis=n_basis, form=form,
                        method=method)
