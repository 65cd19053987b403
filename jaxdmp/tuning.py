"""Gradient-based tuning of the controller's gains over distributions of scenarios.

The rollout is one differentiable `lax.scan`, so a smooth loss of its trajectories can be
minimised by gradient descent in the gains (the seed tuned gamma by hand, Fig. 4, and asks the
developer to "fine tune these parameters"). Losses (`loss_terms`, per scenario, dimensionless):

- clearance: the soft minimum (log-sum-exp, temperature `temperature` m) of the signed
  clearance over time (and arms) against the safety `margin`:
  h^2 with h = softplus_T(margin - softmin_T(clearance)) / margin, or h^2 / (1 + h / knee)
  with `clearance_knee` (quadratic up to about `knee` margins below the margin, linear beyond:
  a link deep in an obstacle then weighs like a few shallow contacts, not like hundreds of
  clear scenes); every link (`Trajectory.clearance`, the other arms included) or, with
  `ee_only`, the end-effector point alone.
- goal: pseudo-Huber of the final goal error, sqrt(1 + (|x_T - g_T| / goal_tolerance)^2) - 1.
- path: excess path length, (sum |x_{t+1} - x_t| - S) / max(S, 0.1 m), S = |g_T - x_0|.
- jerk: RMS of the third finite difference of x / dt^3, over `jerk_scale` (m/s^3).
- effort: mean squared second difference of x / dt^2 (point) or first difference of qdot / dt
  (arm), over `effort_scale`^2 (m/s^2 or rad/s^2).

total = sum of weight x term. `tune` optimises log gamma and log beta (positivity by the log
parametrisation), optionally log K, log D, log distance_decay and, for whole-arm avoidance,
log repulsion and log margin, with any optax optimiser, one set per scenario family when
asked (gathered per scene by `ScenarioInfo.family`). The update step is jitted once per call
(fixed batch shapes: no recompiles) and skips non-finite updates (`optax.apply_if_finite`).
`evaluate` gives the loss and the collision rate (scenes whose minimum clearance, every link,
falls below 0) on held-out scenarios.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxdmp import _checks, solids
from jaxdmp.control import ControlConfig, Gains
from jaxdmp.dmp import DMP, as_dmp, check_stable
from jaxdmp.geometry import NO_CONTACT, Capsule, separation_kernel
from jaxdmp.rollout import (
    Scenario,
    Trajectory,
    check_gains,
    check_rollout_call,
    check_scenario,
    rollout_kernel,
    without_empty_world,
)
from jaxdmp.scenarios import split_key

__all__ = [
    "TUNABLE",
    "Evaluation",
    "LossWeights",
    "Losses",
    "TuneResult",
    "clip_by_robust_global_norm",
    "evaluate",
    "family_gains",
    "loss_terms",
    "robust_global_norm",
    "tune",
]

TUNABLE = ("gamma", "beta", "distance_decay", "repulsion", "margin", "xi", "d_safe",
           "d_influence", "K", "D")
"""The names `tune` can optimise: the Gains' fields and the DMP's K and D."""
MIN_STEPS = 4  # the jerk term is a third difference of the positions
PATH_FLOOR = 0.1  # m: the smallest straight distance the excess path length is relative to
DECAY_START = 0.1  # 1/m: where a zero distance_decay starts its log (exp(-0.1 d) > 0.9, d < 1 m)
MAX_NOT_FINITE = 20  # `tune` stops after this many non-finite gradients in a row


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LossWeights:
    """Weights and scales of the loss (data fields: a change does not recompile).

    Attributes:
        clearance, goal, path, jerk, effort: weights of the terms (see module docstring).
        margin: safety margin of the clearance penalty, m.
        temperature: soft-min and soft-hinge temperature, m.
        clearance_knee: hinge (in margins) beyond which the clearance penalty grows
            linearly, h^2 / (1 + h / knee); 0 (the default): quadratic everywhere.
        goal_tolerance: goal error scale, m.
        jerk_scale: m/s^3. effort_scale: m/s^2 (point) or rad/s^2 (arm).
        ee_only: static; penalise the end effector's clearance only (the seed's controller).
    """

    clearance: float = 10.0
    goal: float = 1.0
    path: float = 1.0
    jerk: float = 0.05
    effort: float = 0.0
    margin: float = 0.03
    temperature: float = 0.005
    clearance_knee: float = 0.0
    goal_tolerance: float = 0.02
    jerk_scale: float = 1000.0
    effort_scale: float = 20.0
    ee_only: bool = dataclasses.field(default=False, metadata=dict(static=True))


class Losses(NamedTuple):
    """Per-scenario loss terms (batch shape), dimensionless, and the hard minimum clearance
    (every link; m) that defines a collision."""

    total: jax.Array
    clearance: jax.Array
    goal: jax.Array
    path: jax.Array
    jerk: jax.Array
    effort: jax.Array
    min_clearance: jax.Array


def _safe_norm(v, tiny):
    return jnp.sqrt(jnp.sum(v * v, axis=-1) + tiny * tiny)


def _ee_clearance(tr: Trajectory, sc: Scenario, dt, n_batch_dims):
    """(T, ..., [A]) distance of the end-effector point after each step to the obstacles at
    that time (the scenario's linear obstacle motion)."""
    dtype = tr.x.dtype
    t = (jnp.arange(tr.x.shape[0], dtype=dtype) + 1.0) * dt
    c = sc.obstacles.capsules
    vel = sc.obstacle_velocity
    if vel is None:  # a static world
        vel = jnp.zeros(sc.obstacles.mask.shape + (3,), dtype)
    shift = t.reshape((-1,) + (1,) * vel.ndim) * vel
    caps = Capsule(c.a + shift, c.b + shift, jnp.broadcast_to(c.radius, shift.shape[:-1]))
    x = tr.x  # (T, ..., [A,] 3)
    arms = tr.x.ndim - 2 - n_batch_dims  # 1 with arms
    if arms:
        caps = jax.tree.map(lambda v: jnp.expand_dims(v, 1 + n_batch_dims), caps)
        mask = jnp.expand_dims(sc.obstacles.mask, n_batch_dims)
    else:
        mask = sc.obstacles.mask
    pt = Capsule(x[..., None, :], x[..., None, :], jnp.zeros(x.shape[:-1] + (1,), dtype))
    d = separation_kernel(pt, caps).distance
    d = jnp.min(jnp.where(mask, d, jnp.asarray(NO_CONTACT, dtype)), axis=-1)
    for kind in solids.present(sc.obstacles):  # static solids: the same at every step
        prims, kmask = solids.block(sc.obstacles, kind, dtype)
        if arms:  # an arm axis before the solids' axis
            n = kmask.ndim
            prims = jax.tree.map(lambda v, n=n: jnp.expand_dims(v, n - 1), prims)
            kmask = jnp.expand_dims(kmask, n_batch_dims)
        _, kd = solids.point_closest(kind, x, prims, kmask)
        d = jnp.minimum(d, jnp.min(kd, axis=-1))
    return d


def _loss_terms(tr: Trajectory, sc: Scenario, dt, w: LossWeights) -> Losses:
    dtype = tr.x.dtype
    n_batch = sc.obstacles.mask.ndim - 1
    tiny = 1e-9
    temp = jnp.asarray(w.temperature, dtype)
    margin = jnp.asarray(w.margin, dtype)
    clear_all = tr.clearance  # (T, ..., [A])
    clear = _ee_clearance(tr, sc, dt, n_batch) if w.ee_only else clear_all
    # Soft minimum over time and arms (log-sum-exp: at most temperature * log N below it).
    flat = jnp.moveaxis(clear, 0, -1).reshape(clear.shape[1:1 + n_batch] + (-1,))
    soft_min = -temp * jax.nn.logsumexp(-flat / temp, axis=-1)
    hinge = temp * jax.nn.softplus((margin - soft_min) / temp)
    h = hinge / margin
    knee = jnp.asarray(w.clearance_knee, dtype)
    # 1 / knee, 0 for no knee (where, not a division by zero: its gradient would be NaN).
    inv_knee = jnp.where(knee > 0, 1.0 / jnp.where(knee > 0, knee, 1.0), 0.0)
    clearance = jnp.square(h) / (1.0 + h * inv_knee)
    min_clear = jnp.min(jnp.moveaxis(clear_all, 0, -1).reshape(flat.shape), axis=-1)

    def per_scene(v):  # (..., [A]) -> (...): sum over the arms of a scene
        return v if v.ndim == n_batch else jnp.sum(v, axis=tuple(range(n_batch, v.ndim)))

    x = tr.x
    err = _safe_norm(x[-1] - tr.goal[-1], tiny)
    goal = per_scene(jnp.sqrt(1.0 + jnp.square(err / w.goal_tolerance)) - 1.0)
    steps = _safe_norm(jnp.diff(x, axis=0), tiny)
    straight = _safe_norm(tr.goal[-1] - x[0], tiny)
    # Relative excess; an arm that holds its pose (straight = 0) is scaled by PATH_FLOOR.
    path = per_scene((jnp.sum(steps, axis=0) - straight) / jnp.maximum(straight, PATH_FLOOR))
    d3 = jnp.diff(x, n=3, axis=0) / dt**3
    jerk = per_scene(jnp.sqrt(jnp.mean(jnp.sum(d3 * d3, -1), axis=0) + tiny) / w.jerk_scale)
    if tr.qdot is None:
        acc = jnp.diff(x, n=2, axis=0) / dt**2
    else:
        acc = jnp.diff(tr.qdot, axis=0) / dt
    effort = per_scene(jnp.mean(jnp.sum(acc * acc, -1), axis=0) / w.effort_scale**2)
    total = (w.clearance * clearance + w.goal * goal + w.path * path + w.jerk * jerk
             + w.effort * effort)
    return Losses(total, clearance, goal, path, jerk, effort, min_clear)


def loss_terms(trajectory: Trajectory, scenario: Scenario, dt: float,
               weights: LossWeights = LossWeights()) -> Losses:
    """Per-scenario loss terms of a rollout of `scenario` with step `dt` (s); see module."""
    if not isinstance(trajectory, Trajectory):
        raise TypeError(f"trajectory: expected a jaxdmp.Trajectory, got "
                        f"{type(trajectory).__name__}")
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario: expected a jaxdmp.Scenario, got {type(scenario).__name__}")
    if np.ndim(trajectory.x) < 2 or np.shape(trajectory.x)[0] < MIN_STEPS:
        raise ValueError(f"trajectory: the loss needs at least {MIN_STEPS} steps (jerk is a "
                         f"third difference), got shape {np.shape(trajectory.x)}")
    dt = _checks.as_scalar("dt", dt, positive=True)
    _check_weights(weights)
    return _loss_terms_jit(trajectory, without_empty_world(scenario), dt, weights)


def _check_weights(weights) -> None:
    if not isinstance(weights, LossWeights):
        raise TypeError("weights: expected jaxdmp.tuning.LossWeights, got "
                        f"{type(weights).__name__}")
    for f in dataclasses.fields(LossWeights):
        if f.name == "ee_only":
            continue
        v = _checks.as_scalar(f"weights.{f.name}", getattr(weights, f.name), nonnegative=True)
        if f.name in ("margin", "temperature", "goal_tolerance", "jerk_scale",
                      "effort_scale") and not (isinstance(v, float) and v > 0):
            _checks.as_scalar(f"weights.{f.name}", v, positive=True)


def _check_steps_dt(dmp, gains, sc, steps, dt, arm, config, weights):
    """The checks `evaluate` and `tune` share: the rollout's, and steps >= MIN_STEPS."""
    if _checks.as_int("steps", steps) < MIN_STEPS:
        raise ValueError(f"steps: the loss needs at least {MIN_STEPS} steps (jerk is a third "
                         f"difference), got {steps}")
    if not isinstance(config, ControlConfig):
        raise TypeError(f"config: expected jaxdmp.ControlConfig, got {type(config).__name__}")
    if config.space != "cartesian":
        raise ValueError("config: the tuning loss measures the end effector against a "
                         "Cartesian goal; space='joint' rollouts are not tuned (yet)")
    steps, dt = check_rollout_call(dmp, gains, sc, steps, dt, arm, config)
    _check_weights(weights)
    check_scenario(sc, arm)
    return steps, dt


_loss_terms_jit = jax.jit(_loss_terms)


# ---------------------------------------------------------------------- parametrisation


def family_gains(gains: Gains, family) -> Gains:
    """Per-scene gains (B,) from per-family gains (F,) and the scenes' family index (B,)."""
    return jax.tree.map(lambda v: jnp.take(jnp.asarray(v), jnp.asarray(family), axis=0)
                        if jnp.ndim(v) else v, gains)


def _start_params(gains: Gains, dmp: DMP, names, n_families):
    dtype = jnp.result_type(gains.gamma)
    out = {}
    for n in names:
        v = jnp.asarray(getattr(dmp if n in ("K", "D") else gains, n), dtype)
        if jnp.ndim(v):
            raise ValueError(f"{n}: tune starts from a scalar value, got shape {jnp.shape(v)}")
        if n == "distance_decay":
            v = jnp.maximum(v, DECAY_START)
        if n == "gamma" and bool(v <= 0):
            raise ValueError("gamma: tune needs a positive starting gamma (log parametrisation)")
        out[n] = jnp.full((n_families,), jnp.log(v), dtype)
    return out


def _apply(params, gains: Gains, dmp: DMP, family, arm_dims: int):
    """Gains (B,) and DMP for the scenes of a batch from the log parameters (F,)."""
    vals = {n: jnp.exp(jnp.take(p, family, axis=0)) for n, p in params.items()}
    g = dataclasses.replace(gains, **{n: v for n, v in vals.items() if n not in ("K", "D")})
    if "K" in vals or "D" in vals:
        shape = family.shape + (1,) * (1 + arm_dims)  # against positions (B, [A,] 3)
        k = vals["K"].reshape(shape) if "K" in vals else dmp.K
        if "D" in vals:
            d = vals["D"].reshape(shape)
        else:  # keep the starting damping ratio (critical stays critical)
            d = dmp.D * jnp.sqrt(k / dmp.K)
        dmp = dataclasses.replace(dmp, K=k, D=d)
    return g, dmp


def _readable(params) -> dict[str, np.ndarray]:
    return {n: np.exp(np.asarray(p)) for n, p in params.items()}


# ------------------------------------------------------------------------------ tuning


def robust_global_norm(tree) -> jax.Array:
    """The global L2 norm of every leaf of `tree`, sqrt(sum of squares), computed by
    scaling with the largest magnitude first: `optax.global_norm` squares the entries, which
    overflows float32 above ~1.8e19 (a rollout's gradient reaches 1e23 near contacts) and makes
    `optax.clip_by_global_norm` return exact zeros. Returns inf / NaN when a leaf has one."""
    leaves = [jnp.asarray(v) for v in jax.tree.leaves(tree)]
    if not leaves:
        return jnp.zeros(())
    big = leaves[0].dtype.type(0) + jnp.max(jnp.abs(leaves[0]))
    for v in leaves[1:]:
        big = jnp.maximum(big, jnp.max(jnp.abs(v)))
    ok = jnp.isfinite(big) & (big > 0)
    scale = jnp.where(ok, big, 1.0)
    ssq = sum(jnp.sum(jnp.square(v / scale.astype(v.dtype))) for v in leaves)
    return jnp.where(ok, scale * jnp.sqrt(ssq), big)  # 0 stays 0, inf and NaN propagate


def clip_by_robust_global_norm(max_norm: float) -> optax.GradientTransformation:
    """`optax.clip_by_global_norm` with `robust_global_norm`: updates whose global norm
    exceeds `max_norm` are scaled to it (their direction kept), without overflow in float32."""
    if not (np.isfinite(max_norm) and max_norm > 0):
        raise ValueError(f"max_norm: expected a positive finite number, got {max_norm}")

    def init(params):
        del params
        return optax.EmptyState()

    def update(updates, state, params=None):
        del params
        norm = robust_global_norm(updates)
        over = norm > max_norm
        factor = jnp.where(over, max_norm / jnp.where(over, norm, 1.0), 1.0)
        return jax.tree.map(lambda g: g * factor.astype(g.dtype), updates), state

    return optax.GradientTransformation(init, update)


class TuneResult(NamedTuple):
    """Outcome of `tune`.

    Attributes:
        gains: tuned Gains; tuned arrays have shape (F,) with F = n_families > 1, else ().
            With `held_out`, the gains of the best held-out evaluation.
        dmp: the DMP with tuned K / D (K, D of shape (F, 1) per family), else the input DMP.
        history: dict of (iterations run,) arrays: loss, collision_rate, the loss terms, the
            tuned values (gamma, beta, ...; (iterations, F) per family) before each step,
            seconds per step; grad_norm (the gradient's global norm before clipping, w.r.t.
            the log parameters), skipped (the gradient was not finite: no update),
            zero_update (a finite, non-zero gradient gave an all-zero update: the optimiser
            froze), state_finite (the optimiser state after the step); with `held_out`,
            held_out_loss and held_out_collision_rate after the step (NaN between
            evaluations).
        params: the log parameters, dict name -> (F,) (those of `gains`).
        compile_s: seconds of the first step (tracing + compilation + one step).
        compiles: number of compiled versions of the update step (1: no recompiles).
        best_iteration: the number of steps that led to `gains` (all of them without
            `held_out`; with it, those of the best held-out loss, 0 if the start was best).
        stopped: why the loop ended: "iterations", "early stopping" (no held-out
            improvement for `patience` evaluations), "not finite" (20 non-finite gradients
            in a row, or a non-finite optimiser state).
        held_out_start: with `held_out`, {"loss", "collision_rate"} of the starting gains.
    """

    gains: Gains
    dmp: DMP
    history: dict
    params: dict
    compile_s: float
    compiles: int
    best_iteration: int = 0
    stopped: str = "iterations"
    held_out_start: dict | None = None


def _check_sampled(dmp, gains, steps, dt, config, weights):
    """`tune`'s checks for a sampler (no scenario to look at before tracing)."""
    if _checks.as_int("steps", steps) < MIN_STEPS:
        raise ValueError(f"steps: the loss needs at least {MIN_STEPS} steps (jerk is a third "
                         f"difference), got {steps}")
    steps = int(steps)
    dt = _checks.as_scalar("dt", dt, positive=True)
    as_dmp(dmp, None)
    check_gains(gains)
    check_stable(dmp, dt)
    if not isinstance(config, ControlConfig):
        raise TypeError(f"config: expected jaxdmp.ControlConfig, got {type(config).__name__}")
    _check_weights(weights)
    return steps, dt


def _draw(scenarios, key, batch_size):
    """A mini-batch (Scenario, family) inside the jitted step, fixed shape."""
    if callable(scenarios):
        sc, info = scenarios(key)
        return sc, info.family
    sc, family = scenarios
    n = family.shape[0]
    if batch_size is None or batch_size >= n:
        return sc, family
    idx = jax.random.choice(key, n, (batch_size,), replace=False)
    return jax.tree.map(lambda v: None if v is None else jnp.take(v, idx, axis=0), sc), \
        jnp.take(family, idx)


def _scene_pool(name, scenarios, dmp, gains, steps, dt, arm, config, weights, n_families):
    """(Scenario, family (B,) int32) from what `evaluate` accepts: a Scenario, or
    (Scenario, ScenarioInfo or None); family zeros unless n_families > 1."""
    if isinstance(scenarios, Scenario):
        sc0, info0 = scenarios, None
    elif isinstance(scenarios, tuple) and len(scenarios) == 2:
        sc0, info0 = scenarios
    else:
        raise TypeError(f"{name}: expected a Scenario, (Scenario, ScenarioInfo) or a sampler "
                        f"key -> (Scenario, ScenarioInfo), got {type(scenarios).__name__}")
    if not isinstance(sc0, Scenario):
        raise TypeError(f"{name}: expected a jaxdmp.Scenario, got {type(sc0).__name__}")
    steps, dt = _check_steps_dt(dmp, gains, sc0, steps, dt, arm, config, weights)
    sc0 = without_empty_world(sc0)
    n = sc0.goal.shape[0]
    if n_families > 1:
        if info0 is None:
            raise ValueError(f"{name}: n_families > 1 needs a ScenarioInfo with the family "
                             "of each scene")
        fam = np.asarray(info0.family)
        if fam.size and (fam.max() >= n_families or fam.min() < 0):
            raise ValueError(f"{name}: family indices must lie in [0, {n_families}), got "
                             f"[{fam.min()}, {fam.max()}]")
    else:
        fam = np.zeros(n, np.int32)
    return (sc0, jnp.asarray(fam, jnp.int32)), steps, dt


def _all_finite(tree) -> jax.Array:
    leaves = [v for v in jax.tree.leaves(tree)
              if jnp.issubdtype(jnp.result_type(v), jnp.inexact)]
    out = jnp.array(True)
    for v in leaves:
        out = out & jnp.all(jnp.isfinite(v))
    return out


def tune(dmp: DMP, scenarios, steps: int, dt: float, *, iterations: int = 100, arm=None,
         config: ControlConfig = ControlConfig(), gains: Gains | None = None,
         params: Sequence[str] = ("gamma", "beta"), weights: LossWeights = LossWeights(),
         optimizer: optax.GradientTransformation | None = None, batch_size: int | None = None,
         n_families: int = 1, seed: int = 0, clip_norm: float | None = 1.0,
         window: int | None = None, held_out=None, eval_every: int = 10,
         patience: int | None = None, progress: bool = True) -> TuneResult:
    """Gradient descent on the gains over mini-batches of (training) scenarios.

    Args:
        dmp: the DMP (its K / D are tuned when "K" / "D" are in `params`).
        scenarios: a training pool, as `evaluate` takes it: a Scenario, or (Scenario,
            ScenarioInfo) (e.g. `point_scenarios(..., split="train")`), from which
            `batch_size` scenes are drawn each step; or a traceable sampler key -> (Scenario,
            ScenarioInfo) (e.g. `functools.partial(sample_point, batch=64, family="mixed")`),
            called with a fresh key of the *train* split each step
            (`split_key(seed, "train", "mixed")`).
        steps: rollout length (static).
        dt: rollout step, s.
        iterations: optimisation steps (at most: see `patience`).
        arm: None for free points, or the arm of the scenarios.
        config: ControlConfig (static).
        gains: starting Gains (default `jaxdmp.gains()`: the seed's gamma = 35).
        params: names from TUNABLE to optimise (log parametrised).
        weights: LossWeights.
        optimizer: any optax transformation (default `optax.adam(3e-2)`). It receives the
            gradient clipped to `clip_norm`, and the whole is wrapped in
            `optax.apply_if_finite`: a non-finite gradient is skipped (and counted in
            `history["skipped"]`), never applied.
        batch_size: mini-batch size drawn from a pool (None: the whole pool).
        n_families: number of gain sets; scene b uses set `ScenarioInfo.family[b]`
            (indices must be < n_families; 1: one set for all).
        seed: seeds the mini-batch keys (train split).
        clip_norm: the gradient (w.r.t. the log parameters) is scaled to this global norm
            where it is larger (`clip_by_robust_global_norm`; None: no clipping). Why: near
            contacts and over long horizons the gradient reaches 1e9-1e23, which squared in
            float32 overflows Adam's second moment and freezes every later update at 0.
        window: None, or truncated backpropagation through time: the rollout's state entering
            every `window`-th step is a constant for the gradient (each window's loss terms
            are differentiated through that window only). A remedy for long horizons, whose
            full gradient grows with the horizon and is dominated by chaotic sensitivity.
        held_out: None, or held-out scenes (a Scenario or (Scenario, ScenarioInfo), their
            families as for `scenarios`) evaluated before the first step, after every
            `eval_every`-th and after the last; the returned gains are those of the best
            held-out loss (the starting gains included).
        eval_every: iterations between held-out evaluations.
        patience: None, or stop when `patience` held-out evaluations in a row did not improve
            the best held-out loss (early stopping; needs `held_out`).
        progress: show a tqdm bar.

    Returns:
        TuneResult (warns when updates were skipped or froze).
    """
    from jaxdmp.control import gains as make_gains

    if isinstance(params, str) or not isinstance(params, Sequence):
        raise TypeError(f"params: expected a sequence of names from {TUNABLE}, got "
                        f"{type(params).__name__}")
    unknown = [n for n in params if n not in TUNABLE]
    if unknown or not params:
        raise ValueError(f"params: expected a non-empty subset of {TUNABLE}, got {params}")
    iterations = _checks.as_int("iterations", iterations, minimum=1)
    n_families = _checks.as_int("n_families", n_families, minimum=1)
    seed = _checks.as_int("seed", seed)
    eval_every = _checks.as_int("eval_every", eval_every, minimum=1)
    if batch_size is not None:
        batch_size = _checks.as_int("batch_size", batch_size, minimum=1)
    if window is not None:
        window = _checks.as_int("window", window, minimum=1)
    if patience is not None:
        patience = _checks.as_int("patience", patience, minimum=1)
        if held_out is None:
            raise ValueError("patience: early stopping needs held_out scenes")
    if clip_norm is not None:
        clip_norm = _checks.as_scalar("clip_norm", clip_norm, positive=True)
    if optimizer is not None and not isinstance(optimizer, optax.GradientTransformation):
        raise TypeError(f"optimizer: expected an optax.GradientTransformation, got "
                        f"{type(optimizer).__name__}")
    if not isinstance(dmp, DMP):
        raise TypeError(f"dmp: expected a jaxdmp.DMP, got {type(dmp).__name__}")
    gains = make_gains(dtype=dmp.dtype) if gains is None else gains
    if callable(scenarios) and not isinstance(scenarios, Scenario):
        steps, dt = _check_sampled(dmp, gains, steps, dt, config, weights)
        pool = None
    else:
        pool, steps, dt = _scene_pool("scenarios", scenarios, dmp, gains, steps, dt, arm,
                                      config, weights, n_families)
    held = None
    if held_out is not None:
        held, _, _ = _scene_pool("held_out", held_out, dmp, gains, steps, dt, arm, config,
                                 weights, n_families)
    dtype = dmp.dtype
    gains = jax.tree.map(lambda v: jnp.asarray(v, dtype), gains)
    theta = _start_params(gains, dmp, tuple(params), n_families)
    inner = optimizer or optax.adam(3e-2)
    if clip_norm is not None:
        inner = optax.chain(clip_by_robust_global_norm(clip_norm), inner)
    # Never give up on skipping: a non-finite update is not applied however many come in a
    # row (the loop stops after MAX_NOT_FINITE of them instead).
    opt = optax.apply_if_finite(inner, max_consecutive_errors=2**30)
    state = opt.init(theta)
    multi = n_families > 1
    arm_dims = 0 if arm is None else 1

    # The loss weights, the start gains and the DMP are arguments of the compiled functions,
    # not constants folded into them: another tune call that changes only their values then
    # runs the same program (the persistent compilation cache serves it; as constants, a new
    # margin recompiled a Gen3 safety-layer update for 176 s).
    consts = (weights, gains, dmp)

    def objective(theta, sc, family, consts):
        weights, gains, dmp = consts
        fam = family if multi else jnp.zeros_like(family)
        g, d = _apply(theta, gains, dmp, fam, arm_dims)
        tr = rollout_kernel(arm, d, g, sc, steps, dt, config, None, None, window)
        terms = _loss_terms(tr, sc, dt, weights)
        aux = {k: jnp.mean(v) for k, v in terms._asdict().items() if k != "min_clearance"}
        aux["collision_rate"] = jnp.mean((terms.min_clearance < 0).astype(dtype))
        return jnp.mean(terms.total), aux

    @jax.jit
    def update(theta, state, key, pool, consts):
        sc, family = _draw(scenarios if pool is None else pool, key, batch_size)
        (loss, aux), grads = jax.value_and_grad(objective, has_aux=True)(theta, sc, family,
                                                                         consts)
        updates, state = opt.update(grads, state, theta)
        norm = robust_global_norm(grads)
        finite = jnp.isfinite(norm)
        aux["grad_norm"] = norm
        aux["skipped"] = ~finite
        frozen = jnp.array(True)
        for u in jax.tree.leaves(updates):
            frozen = frozen & jnp.all(u == 0)
        aux["zero_update"] = frozen & finite & (norm > 0)
        aux["state_finite"] = _all_finite(state)
        return optax.apply_updates(theta, updates), state, loss, aux

    @jax.jit
    def evaluate_held(theta, pool, consts):  # the training objective's values (a window
        loss, aux = objective(theta, *pool, consts)  # cuts only gradients)
        return loss, aux["collision_rate"]

    base_key = split_key(seed, "train", "mixed")
    rows: list[dict] = []
    bar = range(iterations)
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(bar, desc="tune", unit="step")
    compile_s = 0.0
    best = (np.inf, theta, 0)  # held-out loss, parameters, iteration
    since_best, not_finite, stopped = 0, 0, "iterations"
    nan = float("nan")

    def held_row(theta, n_steps):
        nonlocal best, since_best
        h_loss, h_rate = (float(v) for v in evaluate_held(theta, held, consts))
        if h_loss < best[0]:
            best, since_best = (h_loss, theta, n_steps), 0
        else:
            since_best += 1
        return {"held_out_loss": h_loss, "held_out_collision_rate": h_rate}

    start_row = None
    if held is not None:
        start_row = held_row(theta, 0)  # the starting gains compete too
    for i in bar:
        values = _readable(theta)
        t0 = time.perf_counter()
        theta, state, loss, aux = update(theta, state, jax.random.fold_in(base_key, i),
                                         pool, consts)
        loss = float(loss)
        dt_step = time.perf_counter() - t0
        if i == 0:
            compile_s = dt_step
        row = {"loss": loss, **{k: (bool(v) if jnp.result_type(v) == jnp.bool_ else float(v))
                                for k, v in aux.items() if k != "total"},
               **{k: v.copy() for k, v in values.items()}, "seconds": dt_step}
        not_finite = not_finite + 1 if row["skipped"] else 0
        if not_finite >= MAX_NOT_FINITE or not row["state_finite"]:
            stopped = "not finite"
        if held is not None:
            due = (i + 1) % eval_every == 0 or i + 1 == iterations or stopped != "iterations"
            row.update(held_row(theta, i + 1) if due else
                       {"held_out_loss": nan, "held_out_collision_rate": nan})
            if patience is not None and since_best >= patience and stopped == "iterations":
                stopped = "early stopping"
        rows.append(row)
        if progress:
            bar.set_postfix(loss=f"{loss:.3f}", collisions=f"{row['collision_rate']:.2f}")
        if stopped != "iterations":
            break
    last = len(rows)
    history = {k: np.stack([np.asarray(r[k]) for r in rows]) for k in rows[0]}
    if not multi:
        history = {k: v.reshape(v.shape[0]) if v.ndim == 2 and v.shape[1] == 1 else v
                   for k, v in history.items()}
    n_skipped, n_frozen = int(np.sum(history["skipped"])), int(np.sum(history["zero_update"]))
    if n_skipped:
        warnings.warn(f"tune: {n_skipped} of {last} updates skipped (non-finite gradient)",
                      RuntimeWarning, stacklevel=2)
    if n_frozen:
        warnings.warn(f"tune: {n_frozen} of {last} finite, non-zero gradients gave an all-zero "
                      "update (the optimiser state over- or underflowed; try clip_norm)",
                      RuntimeWarning, stacklevel=2)
    if stopped == "not finite":
        warnings.warn(f"tune: stopped after {last} steps: "
                      + ("the optimiser state is not finite" if not rows[-1]["state_finite"]
                         else f"{MAX_NOT_FINITE} non-finite gradients in a row"),
                      RuntimeWarning, stacklevel=2)
    best_iteration = last
    if held is not None:
        _, theta, best_iteration = best
    final = _readable(theta)
    squeeze = (lambda v: v[0]) if not multi else (lambda v: v)
    tuned = dataclasses.replace(gains, **{n: jnp.asarray(squeeze(v), dtype)
                                          for n, v in final.items() if n not in ("K", "D")})
    out_dmp = dmp
    if "K" in final or "D" in final:
        k = jnp.asarray(squeeze(final["K"]), dtype) if "K" in final else dmp.K
        d = (jnp.asarray(squeeze(final["D"]), dtype) if "D" in final
             else dmp.D * jnp.sqrt(k / dmp.K))
        if multi:  # (F, 1): per family, against positions (gathered by `evaluate`)
            k = jnp.broadcast_to(k, (n_families,)).reshape(n_families, 1)
            d = jnp.broadcast_to(d, (n_families,)).reshape(n_families, 1)
        out_dmp = dataclasses.replace(dmp, K=k, D=d)
    return TuneResult(tuned, out_dmp, history, {n: np.asarray(p) for n, p in theta.items()},
                      compile_s, int(update._cache_size()), best_iteration, stopped,
                      None if start_row is None else {
                          "loss": start_row["held_out_loss"],
                          "collision_rate": start_row["held_out_collision_rate"]})


# --------------------------------------------------------------------------- evaluation


class Evaluation(NamedTuple):
    """Held-out metrics: mean loss, collision rate (fraction of scenes with minimum
    clearance < 0), the mean of each term, and per-scene minimum clearance (B,) m."""

    loss: float
    collision_rate: float
    terms: dict
    min_clearance: np.ndarray


def _evaluate(arm, dmp, gains, sc, steps, dt, config, weights):
    tr = rollout_kernel(arm, dmp, gains, sc, steps, dt, config, None, None)
    return _loss_terms(tr, sc, dt, weights)


_evaluate_jit = jax.jit(_evaluate, static_argnames=("steps", "config"))


def evaluate(dmp: DMP, gains: Gains, scenarios, steps: int, dt: float, *, arm=None,
             config: ControlConfig = ControlConfig(), weights: LossWeights = LossWeights(),
             family=None) -> Evaluation:
    """Loss and collision rate of `gains` on `scenarios` (a Scenario, or (Scenario, info)).

    The arguments in `jaxdmp.rollout`'s order (dmp, gains, scenarios, steps, dt).

    family: (B,) family indices to gather per-family gains (F,) and K / D (F, 1) per scene
    (e.g. `info.family` with the gains of `tune(..., n_families=F)`); None: gains broadcast.
    """
    sc = scenarios[0] if isinstance(scenarios, tuple) else scenarios
    if not isinstance(sc, Scenario):
        raise TypeError(f"scenarios: expected a jaxdmp.Scenario or (Scenario, ScenarioInfo), "
                        f"got {type(sc).__name__}")
    if isinstance(dmp, Gains) and isinstance(gains, DMP):
        raise TypeError("evaluate(dmp, gains, scenarios, steps, dt): got Gains first and a DMP "
                        "second (the order before jaxdmp 0.2); pass the DMP first, as to rollout")
    if not isinstance(gains, Gains):
        raise TypeError(f"gains: expected jaxdmp.Gains, got {type(gains).__name__}")
    if not isinstance(dmp, DMP):
        raise TypeError(f"dmp: expected a jaxdmp.DMP, got {type(dmp).__name__}")
    if family is not None:
        family = _checks.as_array("family", family)
        if family.dtype.kind not in "iu" or np.ndim(family) != 1:
            raise TypeError(f"family: expected a (B,) int array, got {family.dtype} of shape "
                            f"{tuple(np.shape(family))}")
        n_sets = max([int(np.shape(v)[0]) for v in jax.tree.leaves(gains) if np.ndim(v)] or [1])
        fam = _checks.host_values(family)
        if fam is not None and fam.size and (fam.min() < 0 or fam.max() >= n_sets):
            raise ValueError(f"family: indices must lie in [0, {n_sets}) (the gains' sets), "
                             f"got [{fam.min()}, {fam.max()}]")
        family = jnp.asarray(family, jnp.int32)
        gains = family_gains(gains, family)
        shape = family.shape + (1,) * (1 + (arm is not None))
        dmp = dataclasses.replace(dmp, **{  # per-family K, D: (F, 1), as `tune` returns them
            n: jnp.take(getattr(dmp, n)[:, 0], family).reshape(shape) for n in ("K", "D")
            if jnp.ndim(getattr(dmp, n)) == 2 and jnp.shape(getattr(dmp, n))[1] == 1})
    steps, dt = _check_steps_dt(dmp, gains, sc, steps, dt, arm, config, weights)
    terms = _evaluate_jit(arm, dmp, gains, without_empty_world(sc), steps, dt, config, weights)
    means = {k: float(jnp.mean(v)) for k, v in terms._asdict().items()
             if k not in ("total", "min_clearance")}
    return Evaluation(float(jnp.mean(terms.total)),
                      float(jnp.mean(terms.min_clearance < 0)), means,
                      np.asarray(terms.min_clearance))


def history_curves(history: dict, keys: Sequence[str] = ("loss", "collision_rate", "gamma",
                                                         "beta")) -> dict:
    """The subset of a tuning history to draw with `jaxdmp.plots.plot_curve`."""
    return {k: history[k] for k in keys if k in history}

