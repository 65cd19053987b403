"""Volumetric (superquadric) potentials of Ginesi et al. as a coupling term of a point DMP.

Ginesi, Meli, Calanca, Dall'Alba, Sansonetto, Fiorini, "Dynamic Movement Primitives:
Volumetric Obstacle Avoidance", ICAR 2019; Ginesi, Meli, Roberti, Sansonetto, Fiorini, "...
Volumetric Obstacle Avoidance Using Dynamic Potential Functions", J. Intell. Robot. Syst. 101,
79 (2021). An obstacle is the n-ellipsoid C(x) <= 0 with the isopotential

    C(x) = sum_j (x_l,j / a_j)^(2n) - 1,     x_l = R^T (x - c)   (body frame),

C = 0 on the surface, n = 1 the ellipsoid, n -> infinity the box with half extents a. Around
it act a static and a dynamic potential,

    U_S(x)    = A exp(-eta C) / C,
    U_D(x, v) = lambda (-cos theta)^beta |v| / C^eta   where cos theta < 0, else 0,
    cos theta = grad C . v / (|grad C| |v|),

and the coupling (the DMP's phi(x, v), added inside the transformation system as
tau v' = K (g - x) - D v + ... + phi) is phi = -grad_x U, U = sum over obstacles of U_S + U_D.
Here phi is the JAX gradient of U (`jax.grad`), not a hand-derived formula: the public NumPy
implementation (github mginesi/dmp_vol_obst, dmp/obstacle_superquadric.py,
`Obstacle_Dynamic.gen_external_force`) drops the factor eta of d(C^-eta)/dC, so its dynamic
force is -grad U_D only for eta = 1: its radial part (along grad C) is 1/eta times the exact
one (twice too strong at eta = 0.5, the value of their JINT demo; half at eta = 2), for any
beta (beta is handled correctly), and its static force is right for every eta.
tests/test_volumetric.py re-implements it and measures the difference.

Obstacles are `jaxdmp.superquadrics.Superquadric`s with equal exponents e1 = e2 = 1/n: Barr's
inside-outside function with e1 = e2 = e is sum_j |x_l,j / a_j|^(2/e), so C = F - 1 with
2n = 2/e. Build them with `n_ellipsoid(center, semi_axes, n, rotation)`; a Superquadric with
e1 != e2 (no single n) or e > 1 (n < 1) is refused. One n for the three axes (dmp_vol_obst
allows one per axis).

Units: x, c, a in metres; v the DMP's velocity variable (tau dx/dt, `jaxdmp.dmp`); phi in
the units of tau v' (m/s^2 at tau = 1 s), so U and A in those times metres, lambda in those of
U per unit of v; eta, beta, n dimensionless.

Numerics: values and gradients (of the coupling too: the rollout's gradients use the Hessian
of U) are finite for finite input and gains (fuzzed: points 1e-6 to 1e3 m from the centres,
semi-axes 1e-4 to 10 m, n up to 100, c_min down to 1e-6, gains 0.05 to 1e3, float32 and
float64; float32 needs |v| < 1e19, whose square must not overflow). How:
- powers as exp(p log(max(|u|, tiny))) and sum_j |u_j|^(2n) as a log-sum-exp S (C = e^S - 1):
  no overflow for far points, large n (n = 10 and beyond) or tiny semi-axes; the centre
  planes (u_j = 0) have finite derivatives. C saturates at e^S_cap - 1 (S_cap = 60 in
  float32, 600 in float64; where U_S < A e^-60), with zero gradient beyond; C^-eta uses the
  unsaturated log C. tiny = 1e-10 (float32) / 1e-20 (float64), relative to the semi-axes.
- the floor: U blows up as C -> 0+ and is undefined inside (C <= 0). Both potentials use

      C_f = C                                where C >= c_min,
      C_f = c_min^2 / (2 c_min - C)          where C <  c_min,

  continuous with its first derivative at c_min, positive everywhere (C_f >= c_min^2 /
  (2 c_min + 1) at the centre, C = -1), and increasing: inside the obstacle U keeps growing
  inwards, and since dC_f/dC = (C_f / c_min)^2 the static push there stays about
  A / c_min^2 |grad C| (the strength at the surface), outwards. Default c_min = `C_MIN` =
  1e-2 (a shell of c_min a / 2 = 1 mm around a sphere of radius a = 0.2 m).
- saturation: the factors exp(-eta C_f) / C_f and C_f^-eta saturate at e^L_cap (L_cap =
  50 in float32, 500 in float64), with zero gradient beyond: reached only on the floor with
  large eta (C_f^-eta > e^50 needs eta log(1 / C_f) > 50: eta > 5.4 at the default c_min's
  smallest C_f ~ 1e-4, or a tiny c_min), where U would leave float32's range.
- the cap: phi is rescaled to |phi| <= max_coupling (default `MAX_COUPLING` = 1e4 in the
  units of tau v', 64 times the default DMP spring's pull at 1 m), direction kept: phi =
  -grad U exactly wherever |grad U| <= max_coupling. Near the floor |grad U| reaches
  A / c_min^2 |grad C|, which one integration step could not resolve.
- |v| = 0: U_D = 0 with zero gradient (double where); v perpendicular to grad C: cos = 0,
  U_D = 0 (for beta < 1 the true gradient is unbounded as cos -> 0-; here (-cos)^beta uses
  max(-cos, tiny)). At the exact centre grad C = 0, cos theta is undefined: U_D = 0.
- masked obstacles (padding) contribute exactly 0 with zero gradients, whatever their fields
  hold (they are replaced by a unit sphere before any arithmetic).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks
from jaxdmp import dmp as _dmp
from jaxdmp.dmp import DMP, DMPState
from jaxdmp.superquadrics import Superquadric, superquadric

__all__ = [
    "A_DEFAULT",
    "BETA_DEFAULT",
    "C_MIN",
    "ETA_DEFAULT",
    "LAM_DEFAULT",
    "MAX_COUPLING",
    "VolumetricGains",
    "coupling",
    "isopotential",
    "n_ellipsoid",
    "potential",
    "rollout",
    "volumetric_gains",
]

# Gains of Ginesi et al. 2021's one-obstacle demo (dmp_vol_obst demos/ginesi_2020/
# demo_one_obst.py: A = 10 with eta = 1; lambda = 10, beta = 2 with eta = 0.5), with one
# eta = 1 for both potentials here.
A_DEFAULT = 10.0
"""Default static potential gain A (Ginesi et al.'s one-obstacle demo)."""
ETA_DEFAULT = 1.0
"""Default exponent eta of both potentials."""
LAM_DEFAULT = 10.0
"""Default dynamic potential gain lambda."""
BETA_DEFAULT = 2.0
"""Default dynamic potential exponent beta."""
C_MIN = 1e-2
"""Default floor of the isopotential C, in (0, 1]."""
MAX_COUPLING = 1e4
"""Default bound on the coupling term's norm (`coupling`, `rollout`)."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class VolumetricGains:
    """Differentiable gains of the volumetric potentials (module docstring); each
    broadcastable to the obstacles' shape (..., O): a scalar, per obstacle (O,), per scene
    (B, 1) or both (B, O).

    Attributes:
        A: static potential's gain, >= 0 (0: no static potential), in the units of U
            (tau v' times metres).
        eta: the decay exponent of both potentials (exp(-eta C), C^-eta), > 0.
        lam: dynamic potential's gain lambda, >= 0 (0: no dynamic potential), in the units
            of U per unit of v (the DMP velocity tau dx/dt).
        beta: the dynamic potential's angular exponent on -cos theta, > 0.
    """

    A: jax.Array
    eta: jax.Array
    lam: jax.Array
    beta: jax.Array


_GAIN_RULES = {"A": "nonnegative", "eta": "positive", "lam": "nonnegative", "beta": "positive"}


def _check_gain_values(name, arr, rule):
    _checks.check_finite(name, arr)
    if rule == "positive":
        _checks.check_positive(name, arr)
    else:
        _checks.check_nonnegative(name, arr)
    return arr


def volumetric_gains(A=A_DEFAULT, eta=ETA_DEFAULT, lam=LAM_DEFAULT, beta=BETA_DEFAULT,
                     dtype=None) -> VolumetricGains:
    """Validated VolumetricGains (defaults: A = 10, eta = 1, lambda = 10, beta = 2).

    A, lam >= 0 (0 switches a potential off), eta, beta > 0, all finite; arrays broadcast
    together. dtype: floating dtype (None: that of the inputs, JAX's default float for
    Python numbers). Raises TypeError for non-numeric input, ValueError for values out of
    range or shapes that do not broadcast."""
    values = {k: _checks.as_array(k, v) for k, v in
              dict(A=A, eta=eta, lam=lam, beta=beta).items()}
    dtype = _checks.as_float_dtype("dtype", dtype)
    if dtype is None:
        dtype = _checks.float_dtype(*values.values())
    arrays = {k: _check_gain_values(k, _checks.as_float_array(k, v, dtype), _GAIN_RULES[k])
              for k, v in values.items()}
    _checks.broadcast_named(*((k, jnp.shape(v)) for k, v in arrays.items()))
    return VolumetricGains(**arrays)


def n_ellipsoid(center, semi_axes, n=1.0, rotation=None) -> Superquadric:
    """Ginesi's n-ellipsoid sum_j (x_l,j / a_j)^(2n) <= 1 as a validated Superquadric with
    exponents e1 = e2 = 1/n; leading dimensions broadcast.

    Args:
        center: (..., 3) m.
        semi_axes: (..., 3) m, > 0.
        n: (...) exponent, >= 1 (1: the ellipsoid; large n: towards the box), finite.
        rotation: (..., 3, 3) world-from-body (default: the world axes).

    Raises:
        TypeError: non-numeric input.
        ValueError: wrong shapes, non-finite values, semi-axes <= 0, n < 1 or a rotation
            that is not one.
    """
    n = _checks.as_array("n", n)
    dtype = _checks.float_dtype(_checks.as_array("center", center),
                                _checks.as_array("semi_axes", semi_axes), n)
    n = _checks.check_finite("n", _checks.as_float_array("n", n, dtype))
    nv = _checks.host_values(n)
    if nv is not None and not np.all(np.asarray(nv) >= 1.0):
        raise ValueError(f"n: expected n >= 1 (Ginesi's exponent 2n >= 2), got "
                         f"{float(np.min(nv))}")
    e = 1.0 / n
    return superquadric(center, semi_axes, jnp.stack([e, e], axis=-1), rotation)


# --------------------------------------------------------------------------- kernels (jit)


def _consts(dtype):
    """(tiny, S_cap) of the dtype (module docstring)."""
    if jnp.dtype(dtype) == jnp.float64:
        return 1e-20, 600.0
    return 1e-10, 60.0


def _log_cap(dtype):
    """L_cap: the potentials' C-factors saturate at e^L_cap (module docstring)."""
    return 500.0 if jnp.dtype(dtype) == jnp.float64 else 50.0


def _log_sum(x, center, rotation, semi, p, tiny):
    """The body-frame u = x_l / a (..., O, 3), log max(|u|, tiny) and S = log sum_j |u_j|^p
    (..., O) (a log-sum-exp: never overflows). x (..., 1, 3) or (..., O, 3)."""
    xl = jnp.einsum("...ji,...j->...i", rotation, x - center)
    u = xl / semi
    lu = jnp.log(jnp.maximum(jnp.abs(u), tiny))
    z = p[..., None] * lu
    m = jax.lax.stop_gradient(jnp.max(z, axis=-1, keepdims=True))
    s = m[..., 0] + jnp.log(jnp.sum(jnp.exp(z - m), axis=-1))
    return u, lu, s


def _isopotential(x, center, rotation, semi, p):
    tiny, s_cap = _consts(x.dtype)
    _, _, s = _log_sum(x, center, rotation, semi, p, tiny)
    return jnp.expm1(jnp.minimum(s, s_cap))


def _floored(s, c_min, s_cap):
    """(C_f, log C_f) from S = log(C + 1) (module docstring: the floor)."""
    s_min = jnp.log1p(c_min)
    above = s >= s_min
    sa = jnp.maximum(s, s_min)
    c_above = jnp.expm1(jnp.minimum(sa, s_cap))
    log_above = sa + jnp.log(-jnp.expm1(-sa))  # log(e^S - 1), unsaturated
    den = 2.0 * c_min - jnp.expm1(jnp.minimum(s, s_min))  # >= c_min
    c_below = c_min * c_min / den
    log_below = 2.0 * jnp.log(c_min) - jnp.log(den)
    return jnp.where(above, c_above, c_below), jnp.where(above, log_above, log_below)


def _sanitise(center, rotation, semi, expo, mask):
    """Masked obstacles replaced by a unit sphere at the origin (no NaN can leak)."""
    m3 = mask[..., None]
    center = jnp.where(m3, center, 0.0)
    rotation = jnp.where(m3[..., None], rotation, jnp.eye(3, dtype=rotation.dtype))
    semi = jnp.where(m3, semi, 1.0)
    p = 2.0 / jnp.where(mask, expo[..., 0], 1.0)  # Ginesi's 2n
    return center, rotation, semi, p


def _potential_terms(x, v, center, rotation, semi, expo, mask, gains, c_min):
    """Per obstacle (U_S, U_D) (..., O), 0 where masked. x, v (..., 3)."""
    dtype = x.dtype
    tiny, s_cap = _consts(dtype)
    center, rotation, semi, p = _sanitise(center, rotation, semi, expo, mask)
    xo, vo = x[..., None, :], v[..., None, :]
    u, lu, s = _log_sum(xo, center, rotation, semi, p, tiny)
    c_f, log_c = _floored(s, c_min, s_cap)
    A, eta, lam, beta = gains.A, gains.eta, gains.lam, gains.beta
    l_cap = _log_cap(dtype)
    u_s = A * jnp.exp(jnp.minimum(-eta * c_f - log_c, l_cap))
    # grad C's direction: (dC/dx_l)_j = p sign(u_j) |u_j|^(p-1) / a_j, scaled by its largest
    # entry in the log domain (cos theta is scale-free, so the scale's gradient may stop).
    q = (p[..., None] - 1.0) * lu - jnp.log(semi)
    q = q - jax.lax.stop_gradient(jnp.max(q, axis=-1, keepdims=True))
    g = jnp.einsum("...ij,...j->...i", rotation, jnp.sign(u) * jnp.exp(q))
    gg = jnp.sum(g * g, axis=-1)
    has_g = gg > 1e-6  # >= 1 wherever grad C is defined (its largest entry is +-1)
    inv_g = jnp.where(has_g, 1.0 / jnp.sqrt(jnp.where(has_g, gg, 1.0)), 0.0)
    vv = jnp.sum(vo * vo, axis=-1)
    has_v = vv > tiny * tiny
    inv_v = jnp.where(has_v, 1.0 / jnp.sqrt(jnp.where(has_v, vv, 1.0)), 0.0)
    speed = vv * inv_v  # |v|, exactly 0 with a zero gradient at v = 0
    cos = jnp.sum(g * vo, axis=-1) * inv_g * inv_v
    approaching = (cos < 0.0) & has_g & has_v
    ang = jnp.where(approaching,
                    jnp.exp(beta * jnp.log(jnp.maximum(jnp.where(approaching, -cos, 1.0),
                                                       tiny))), 0.0)
    u_d = lam * ang * speed * jnp.exp(jnp.minimum(-eta * log_c, l_cap))
    return jnp.where(mask, u_s, 0.0), jnp.where(mask, u_d, 0.0)


def _potential(x, v, center, rotation, semi, expo, mask, gains, c_min):
    u_s, u_d = _potential_terms(x, v, center, rotation, semi, expo, mask, gains, c_min)
    return jnp.sum(u_s + u_d, axis=-1)


def _batch(x, v, center, mask, gains):
    shapes = [x.shape[:-1], v.shape[:-1], center.shape[:-2], mask.shape[:-1]]
    shapes += [jnp.shape(g)[:-1] for g in (gains.A, gains.eta, gains.lam, gains.beta)]
    return jnp.broadcast_shapes(*shapes)


def _coupling(x, v, center, rotation, semi, expo, mask, gains, c_min, max_coupling):
    """-grad_x U (..., 3), capped at max_coupling (module docstring)."""
    batch = _batch(x, v, center, mask, gains)
    x = jnp.broadcast_to(x, (*batch, 3))  # one point per U: the sum's gradient is per point
    grad = jax.grad(lambda y: jnp.sum(
        _potential(y, v, center, rotation, semi, expo, mask, gains, c_min)))(x)
    phi = -grad
    # |phi| by its largest entry (no overflow of the squares), rescaled above the cap.
    # (The scale's gradient may stop: |phi| = s |phi / s| for any s > 0.)
    big = jax.lax.stop_gradient(jnp.max(jnp.abs(phi), axis=-1))
    has = big > 0.0
    sb = jnp.where(has, big, 1.0)
    ss = jnp.where(has, jnp.sum((phi / sb[..., None]) ** 2, axis=-1), 1.0)  # in [1, 3]
    norm = sb * jnp.sqrt(ss)
    over = has & (norm > max_coupling)
    scale = jnp.where(over, max_coupling / jnp.where(over, norm, 1.0), 1.0)
    return phi * scale[..., None]


def _rollout(dmp, x0, goal, v0, center, rotation, semi, expo, mask, gains, dt, c_min,
             max_coupling, steps):
    batch = _dmp.dmp_batch_shape(dmp, x0.shape[:-1], goal.shape[:-1], v0.shape[:-1],
                                 _batch(x0, v0, center, mask, gains))
    init = DMPState(jnp.broadcast_to(x0, (*batch, 3)), jnp.broadcast_to(v0, (*batch, 3)),
                    jnp.ones(batch, x0.dtype))

    def body(state, _):
        phi = _coupling(state.x, state.v, center, rotation, semi, expo, mask, gains, c_min,
                        max_coupling)
        new = _dmp.dmp_step_kernel(dmp, state, goal, x0, dt, phi)
        return new, new

    _, traj = jax.lax.scan(body, init, None, length=steps)
    return traj


_isopotential_jit = jax.jit(_isopotential)
_potential_jit = jax.jit(_potential)
_coupling_jit = jax.jit(_coupling)
_rollout_jit = jax.jit(_rollout, static_argnames="steps")


# ------------------------------------------------------------------------- validation


def _obstacle_arrays(name, obstacles, dtype):
    """The Superquadric's fields as arrays of `dtype`, broadcast to one batch shape (types and
    shapes checked; values by `_check_obstacle_values`). Returns (arrays, batch shape)."""
    if not isinstance(obstacles, Superquadric):
        raise TypeError(f"{name}: expected a jaxdmp Superquadric (see jaxdmp.volumetric."
                        f"n_ellipsoid), got {type(obstacles).__name__}")
    c = _checks.as_float_array(f"{name}.center", obstacles.center, dtype)
    r = _checks.as_float_array(f"{name}.rotation", obstacles.rotation, dtype)
    a = _checks.as_float_array(f"{name}.semi_axes", obstacles.semi_axes, dtype)
    e = _checks.as_float_array(f"{name}.exponents", obstacles.exponents, dtype)
    _checks.check_last_axis(f"{name}.center", c, 3)
    _checks.check_last_axis(f"{name}.semi_axes", a, 3)
    _checks.check_last_axis(f"{name}.exponents", e, 2)
    if r.ndim < 2 or r.shape[-2:] != (3, 3):
        raise ValueError(f"{name}.rotation: expected shape (..., 3, 3), got {tuple(r.shape)}")
    shape = _checks.broadcast_named((f"{name}.center", c.shape[:-1]),
                                    (f"{name}.rotation", r.shape[:-2]),
                                    (f"{name}.semi_axes", a.shape[:-1]),
                                    (f"{name}.exponents", e.shape[:-1]))
    arrays = (jnp.broadcast_to(c, (*shape, 3)), jnp.broadcast_to(r, (*shape, 3, 3)),
              jnp.broadcast_to(a, (*shape, 3)), jnp.broadcast_to(e, (*shape, 2)))
    return arrays, shape


def _check_obstacle_values(name, arrays, mask):
    """Value checks of the obstacles where `mask` (None: all) holds, when concrete: finite
    centres and rotations, rotation matrices, semi-axes > 0, e1 = e2 = 1/n in (0, 1]."""
    host = [_checks.host_values(x) for x in arrays]
    mv = None if mask is None else _checks.host_values(mask)
    if any(h is None for h in host) or (mask is not None and mv is None):
        return
    shape = np.shape(host[0])[:-1]
    if mask is not None:
        shape = np.broadcast_shapes(shape, np.shape(mv))
    sel = np.broadcast_to(True if mask is None else np.asarray(mv), shape)
    tails = ((3,), (3, 3), (3,), (2,))
    hc, hr, ha, he = (np.broadcast_to(np.asarray(h, np.float64), (*shape, *t))[sel]
                      for h, t in zip(host, tails, strict=True))
    if not (np.all(np.isfinite(hc)) and np.all(np.isfinite(hr))):
        raise ValueError(f"{name}: center and rotation must be finite (found NaN or inf)")
    if not (np.all(np.isfinite(ha)) and np.all(ha > 0)):
        raise ValueError(f"{name}.semi_axes: values must be positive and finite (found "
                         f"{float(np.min(ha))})")
    if hr.size:
        err = np.abs(np.swapaxes(hr, -1, -2) @ hr - np.eye(3)).max()
        if err > 1e-4 or np.any(np.linalg.det(hr) < 0):
            raise ValueError(f"{name}.rotation: expected rotation matrices (orthonormal, "
                             f"det +1)")
    if not np.all(np.isfinite(he)) or np.any(he[..., 0] != he[..., 1]):
        raise ValueError(f"{name}.exponents: Ginesi's n-ellipsoid needs equal finite "
                         f"exponents e1 = e2 = 1/n (one n for the three axes)")
    if not np.all((he > 0) & (he <= 1)):
        bad = he[~((he > 0) & (he <= 1))]
        raise ValueError(f"{name}.exponents: expected 1/n in (0, 1], i.e. n >= 1 (found "
                         f"exponent {float(bad[0]):.6g}, n = "
                         f"{(1.0 / float(bad[0])) if bad[0] != 0 else float('inf'):.6g})")


def _mask(mask, shape):
    if mask is None:
        return jnp.ones(shape[-1:], bool)
    mask = mask if isinstance(mask, jax.core.Tracer) else jnp.asarray(mask)
    if mask.dtype != jnp.bool_:
        raise TypeError(f"mask: expected a bool array, got dtype {mask.dtype}")
    if mask.ndim == 0 or mask.shape[-1] != shape[-1]:
        raise ValueError(f"mask: expected shape (..., {shape[-1]}), got {tuple(mask.shape)}")
    return mask


def _gain_arrays(gains, dtype, obstacle_shape):
    if not isinstance(gains, VolumetricGains):
        raise TypeError(f"gains: expected jaxdmp.volumetric.VolumetricGains (see "
                        f"volumetric_gains), got {type(gains).__name__}")
    arrays = {}
    for k, rule in _GAIN_RULES.items():
        arr = _checks.as_float_array(f"gains.{k}", getattr(gains, k), dtype)
        arrays[k] = _check_gain_values(f"gains.{k}", arr, rule)
    _checks.broadcast_named(("(points' batch, O)", obstacle_shape),
                            *((f"gains.{k}", jnp.shape(v)) for k, v in arrays.items()))
    return VolumetricGains(**arrays)


def _point(name, x, dtype):
    x = _checks.check_finite(name, _checks.as_float_array(name, x, dtype))
    _checks.check_last_axis(name, x, 3)
    return x


def _bound(c_min, max_coupling):
    c_min = _checks.as_scalar("c_min", c_min, positive=True, maximum=1.0)
    max_coupling = _checks.as_scalar("max_coupling", max_coupling, positive=True)
    return c_min, max_coupling


def _prepare(x, v, obstacles, mask, gains, xname="x", vname="v", dtype=None):
    if not isinstance(obstacles, Superquadric):
        raise TypeError(f"obstacles: expected a jaxdmp Superquadric (see jaxdmp.volumetric."
                        f"n_ellipsoid), got {type(obstacles).__name__}")
    if dtype is None:
        dtype = _checks.float_dtype(_checks.as_array(xname, x), _checks.as_array(vname, v),
                                    _checks.as_array("obstacles.center", obstacles.center))
    x, v = _point(xname, x, dtype), _point(vname, v, dtype)
    obs, shape = _obstacle_arrays("obstacles", obstacles, dtype)
    if len(shape) == 0:
        raise ValueError("obstacles: expected a batch of obstacles (..., O) (add an axis for "
                         "one obstacle)")
    mask = _mask(mask, shape)
    _check_obstacle_values("obstacles", obs, mask)
    batch = _checks.broadcast_named((xname, x.shape[:-1]), (vname, v.shape[:-1]),
                                    ("obstacles", shape[:-1]), ("mask", mask.shape[:-1]))
    gains = _gain_arrays(gains, dtype, (*batch, shape[-1]))
    return x, v, obs, mask, gains


# ------------------------------------------------------------------------------ public API


def isopotential(x, obstacle: Superquadric) -> jax.Array:
    """Ginesi's isopotential C(x) = sum_j (x_l,j / a_j)^(2n) - 1 (dimensionless; 0 on the
    surface, < 0 inside, -1 at the centre).

    Args:
        x: (..., 3) points, m.
        obstacle: a Superquadric with e1 = e2 = 1/n, n >= 1 (`n_ellipsoid`); its batch
            shape broadcasts with x's.

    Returns:
        (...) C, of x's floating dtype; saturating at e^S_cap - 1 (~1e26 float32, ~4e260
        float64) for points so far that sum_j |u_j|^(2n) would overflow.

    Raises:
        TypeError: bad input types (see `potential`).
        ValueError: bad shapes or values (see `potential`).
    """
    if not isinstance(obstacle, Superquadric):
        raise TypeError(f"obstacle: expected a jaxdmp Superquadric (see jaxdmp.volumetric."
                        f"n_ellipsoid), got {type(obstacle).__name__}")
    dtype = _checks.float_dtype(_checks.as_array("x", x),
                                _checks.as_array("obstacle.center", obstacle.center))
    x = _point("x", x, dtype)
    (c, r, a, e), shape = _obstacle_arrays("obstacle", obstacle, dtype)
    _check_obstacle_values("obstacle", (c, r, a, e), None)
    _checks.broadcast_named(("x", x.shape[:-1]), ("obstacle", shape))
    return _isopotential_jit(x, c, r, a, 2.0 / e[..., 0])


def potential(x, v, obstacles: Superquadric, mask, gains: VolumetricGains, *,
              c_min=C_MIN) -> jax.Array:
    """U(x, v) = sum over unmasked obstacles of U_S + U_D (module docstring), with the floor
    C_f of C (c_min).

    Args:
        x: (..., 3) points, m.
        v: (..., 3) their DMP velocities (tau dx/dt), m/s at tau = 1.
        obstacles: Superquadric of batch shape (..., O) (e1 = e2 = 1/n, n >= 1;
            `n_ellipsoid`), padded to a capacity O.
        mask: bool (..., O), True where an obstacle counts (None: all); masked entries are
            never read (any values).
        gains: VolumetricGains, each broadcastable to (..., O).
        c_min: the floor of C, in (0, 1] (default `C_MIN` = 1e-2).

    Returns:
        (...) U, in the units of tau v' times metres (A's units), of the floating dtype of
        x, v and the obstacles (float32 stays float32); finite, with finite gradients in x,
        v, the obstacles' fields and the gains.

    Raises:
        TypeError: non-numeric input, a non-Superquadric, non-VolumetricGains or a non-bool
            mask.
        ValueError: wrong shapes, non-finite values, semi-axes <= 0, unequal exponents or
            n < 1, a non-rotation, gains out of range (value checks skipped under tracing).
    """
    x, v, (c, r, a, e), mask, gains = _prepare(x, v, obstacles, mask, gains)
    c_min, _ = _bound(c_min, 1.0)
    return _potential_jit(x, v, c, r, a, e, mask, gains, jnp.asarray(c_min, x.dtype))


def coupling(x, v, obstacles: Superquadric, mask, gains: VolumetricGains, *, c_min=C_MIN,
             max_coupling=MAX_COUPLING) -> jax.Array:
    """The coupling phi = -grad_x U(x, v) (..., 3) by automatic differentiation, rescaled to
    |phi| <= max_coupling (the units of tau v'; default `MAX_COUPLING` = 1e4), the term
    added inside the DMP's transformation system (`jaxdmp.dmp.dmp_acceleration`'s coupling).

    Arguments as in `potential`; max_coupling > 0. Returns (..., 3) of the batch shape of
    x, v, the obstacles (without O), the mask and the gains (without O) broadcast together.
    """
    x, v, (c, r, a, e), mask, gains = _prepare(x, v, obstacles, mask, gains)
    c_min, max_coupling = _bound(c_min, max_coupling)
    return _coupling_jit(x, v, c, r, a, e, mask, gains, jnp.asarray(c_min, x.dtype),
                         jnp.asarray(max_coupling, x.dtype))


def rollout(dmp: DMP, x0, goal, obstacles: Superquadric, mask, gains: VolumetricGains,
            steps: int, dt, *, v0=None, c_min=C_MIN, max_coupling=MAX_COUPLING) -> DMPState:
    """A point DMP avoiding volumetric obstacles: `steps` semi-implicit Euler steps (the
    scheme of `jaxdmp.dmp_step`) as one `lax.scan`, with the coupling phi = -grad U of the
    current state added inside the transformation system at every step (Ginesi et al.:
    tau v' = K (g - x) - D v - K (g - x0) s + K f(s) + phi(x, v), tau x' = v).

    Args:
        dmp: a 3-dimensional DMP (`jaxdmp.dmp_params`, `jaxdmp.imitate`), either form.
        x0: (..., 3) start, m (also the hoffmann form's x0).
        goal: (..., 3) fixed goal, m.
        obstacles: as in `coupling` (static obstacles).
        mask: as in `coupling`.
        gains: as in `coupling`.
        steps: number of steps (static int >= 1).
        dt: step, s, > 0.
        v0: (..., 3) initial DMP velocity (default 0).
        c_min: as in `coupling`.
        max_coupling: as in `coupling`.

    Returns:
        A DMPState stacked over time, the states after each step: x, v (steps, ..., 3)
        (positions, m, and DMP velocities tau dx/dt), s (steps, ...). Differentiable with
        respect to the gains (and x0, goal, the obstacles, the DMP's arrays): finite
        gradients.
    """
    steps = _checks.as_int("steps", steps, minimum=1)
    dtype = _checks.float_dtype(_checks.as_float_array("x0", x0),
                                _checks.as_float_array("goal", goal))
    dmp = _dmp.as_dmp(dmp, dtype)
    if dmp.dim != 3:
        raise ValueError(f"dmp: expected a 3-dimensional DMP, got dim = {dmp.dim}")
    x0 = _point("x0", x0, dtype)
    goal = _point("goal", goal, dtype)
    v0 = jnp.zeros_like(x0) if v0 is None else _point("v0", v0, dtype)
    x0, v0, (c, r, a, e), mask, gains = _prepare(x0, v0, obstacles, mask, gains, "x0", "v0",
                                                 dtype)
    c_min, max_coupling = _bound(c_min, max_coupling)
    dt = _checks.as_scalar("dt", dt, positive=True)
    _dmp.check_stable(dmp, dt)
    _dmp.dmp_batch_shape(dmp, ("x0", x0.shape[:-1]), ("goal", goal.shape[:-1]),
                         ("v0", v0.shape[:-1]), ("obstacles", c.shape[:-2]),
                         ("mask", mask.shape[:-1]))
    return _rollout_jit(dmp, x0, goal, v0, c, r, a, e, mask, gains, jnp.asarray(dt, dtype),
                        jnp.asarray(c_min, dtype), jnp.asarray(max_coupling, dtype),
                        steps=steps)
