"""The point controller's steering term with a sphere exactly dead ahead (the symmetric
configuration of experiments/dead_ahead.py), against hand-derived values.

tests/test_field.py covers `steering_acceleration` at a point obstacle exactly ahead; the
controller steers from a volumetric obstacle's closest surface point instead (its projection
and inside / outside branches, `control._field_components`), and that path is what these
tests hold at the symmetric configuration."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdmp
from jaxdmp.control import ControlConfig, point_step

GAMMA, BETA = jaxdmp.field.GAMMA_SEED, jaxdmp.field.BETA_PYDMP
SPEED, DIST, RADIUS = 0.8, 0.4, 0.1  # |v| (m), centre distance ahead (m), sphere radius (m)


@jax.jit
def _field(centre, x, v):
    """The steering term the point step applies, sphere `centre` (3,) of RADIUS, at x, v."""
    dmp = jaxdmp.dmp_params(dim=3, form="simplified")
    obs = jaxdmp.obstacles(jaxdmp.sphere(centre[None], jnp.asarray([RADIUS])))
    state = jaxdmp.dmp.DMPState(x, v, jnp.ones(()))
    _, rec = point_step(dmp, jaxdmp.gains(gamma=GAMMA, beta=BETA), state, x + 2.0 * v, x, obs,
                        0.01, ControlConfig())
    return rec.field


_jacobians = jax.jit(jax.jacobian(_field, argnums=(0, 1)))


def _rotation(seed):
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


@pytest.mark.parametrize("frame", ["axis-aligned", "rotated"])
def test_sphere_dead_ahead_zero_field_and_hand_derived_jacobian(frame):
    """Sphere centre c = x + L u + eps e (e perpendicular to u = v / |v|), radius r < L: the
    closest surface point lies on the ray from x to c, so phi = atan(eps / L) and
    p = -gamma |v| e phi exp(-beta phi) = -gamma |v| (eps / L) e + O(eps^2). At eps = 0:
    p = 0, dp/dc = -gamma |v| / L (I - u u^T) (the centre's distance L, not the surface's:
    r and beta drop out) and dp/dx = -dp/dc. Float64. Axis-aligned, every lateral component
    is exactly 0 (the exactly-ahead branch); rotated, rounding leaves a ~1e-16 lateral part
    (the generic branch): both must give the same value and derivative."""
    rot = np.eye(3) if frame == "axis-aligned" else _rotation(4)
    u = rot[:, 0]
    x = rot @ np.array([0.3, 0.0, 0.0])  # on the axis through the origin along u
    centre = x + DIST * u
    p = np.asarray(_field(centre, x, SPEED * u))
    jac_c, jac_x = (np.asarray(j) for j in _jacobians(centre, x, SPEED * u))
    want = -GAMMA * SPEED / DIST * (np.eye(3) - np.outer(u, u))
    assert np.all(np.isfinite(jac_c)) and np.all(np.isfinite(jac_x))
    np.testing.assert_allclose(p, 0.0, atol=1e-12 * GAMMA * SPEED)
    if frame == "axis-aligned":
        assert np.all(p == 0.0)
    np.testing.assert_allclose(jac_c, want, rtol=0, atol=1e-12 * np.abs(want).max())
    np.testing.assert_allclose(jac_x, -want, rtol=0, atol=1e-12 * np.abs(want).max())
    # Just off the axis: the exact value -gamma |v| e phi exp(-beta phi) (continuity at the
    # branch).
    for eps in (1e-7, 1e-3):
        phi = np.arctan(eps / DIST)
        np.testing.assert_allclose(
            np.asarray(_field(centre + eps * rot[:, 1], x, SPEED * u)),
            -GAMMA * SPEED * phi * np.exp(-BETA * phi) * rot[:, 1], rtol=1e-9, atol=1e-15)


def test_float32_rollout_through_a_centred_sphere_stays_on_its_axis():
    """Start, goal and sphere on the x axis, float32 (the library's default): every lateral
    (y, z) component of the path and of the field is exactly 0 at every step, so the point
    runs straight through the sphere (hand-derived: the straight line from x0 to g); what
    remains of the field, along v, is rounding (|p| <= 1e-6 gamma |v|)."""
    f32 = np.float32
    dmp = jaxdmp.dmp_params(dim=3, form="simplified", dtype=f32)
    obs = jaxdmp.obstacles(jaxdmp.sphere(np.array([[0.45, 0.0, 0.0]], f32),
                                         np.array([0.08], f32)))
    tr = jaxdmp.rollout(dmp, jaxdmp.gains(gamma=GAMMA, dtype=f32),
                        jaxdmp.scenario(np.zeros(3, f32), np.array([1.0, 0.0, 0.0], f32), obs),
                        120, 0.01)
    x, field, v = (np.asarray(a) for a in (tr.x, tr.field, tr.v))
    assert x.dtype == np.float32
    assert np.all(x[:, 1:] == 0.0) and np.all(field[:, 1:] == 0.0)
    assert np.all(np.abs(field[:, 0]) <= 1e-6 * GAMMA * np.abs(v[:, 0]).max())
    # Straight through: a sample within 2 cm of the centre (steps are ~5 cm at full speed).
    assert np.abs(x[:, 0] - 0.45).min() < 0.02
    assert abs(float(x[-1, 0]) - 1.0) < 1e-3


@pytest.mark.parametrize("beta", [BETA, 0.0])
def test_float32_turn_bound_never_reverses_the_term_behind(beta):
    """An obstacle almost exactly behind (pi - phi in [1e-6, 1e-3]), float32, as after a
    straight pass through or past a sphere: the step's turn bound may only shrink the term
    (a factor in [0, 1]), never reverse it. Reference: the published term in float64,
    -gamma |v| unit(a_perp) phi exp(-beta phi) at the closest surface point (beta = 20/pi:
    ~1e-6, far below the bound; beta = 0: the bound is active). A rounding of the bound's
    mean angle past pi once gave |p| up to 375 m/s^2, reversed, in half of these states."""
    rng = np.random.default_rng(5)
    n = 2048
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    w = rng.normal(size=(n, 3))
    w -= np.sum(w * u, -1, keepdims=True) * u
    w /= np.linalg.norm(w, axis=-1, keepdims=True)
    delta = 10 ** rng.uniform(-6, -3, n)  # pi - phi
    gap, radius, speed = rng.uniform(0.1, 0.5, n), rng.uniform(0.02, 0.08, n), rng.uniform(
        0.5, 4.0, n)
    x = rng.uniform(-0.5, 0.5, (n, 3)).astype(np.float32)
    towards = -np.cos(delta)[:, None] * u + np.sin(delta)[:, None] * w  # x -> the centre
    centre = (x + (gap + radius)[:, None] * towards).astype(np.float32)
    v = (speed[:, None] * u).astype(np.float32)
    f32 = np.float32
    obs = jaxdmp.obstacles(jaxdmp.sphere(centre[:, None], radius[:, None].astype(f32)))
    state = jaxdmp.dmp.DMPState(x, v, np.ones(n, f32))
    _, rec = point_step(jaxdmp.dmp_params(dim=3, form="simplified", dtype=f32),
                        jaxdmp.gains(gamma=GAMMA, beta=beta, dtype=f32), state, x + u, x, obs,
                        0.01, ControlConfig())
    p = np.asarray(rec.field, np.float64)
    # The reference from the float32 inputs, in float64.
    xd, vd, cd = (np.asarray(a, np.float64) for a in (x, v, centre))
    a = cd - xd
    a *= (1.0 - radius / np.linalg.norm(a, axis=-1))[:, None]  # to the closest surface point
    ud = vd / np.linalg.norm(vd, axis=-1, keepdims=True)
    perp = a - np.sum(a * ud, -1, keepdims=True) * ud
    phi = np.arctan2(np.linalg.norm(perp, axis=-1), np.sum(a * ud, -1))
    ref = (-GAMMA * np.linalg.norm(vd, axis=-1) * phi * np.exp(-beta * phi))[:, None] * (
        perp / np.linalg.norm(perp, axis=-1, keepdims=True))
    size, ref_size = np.linalg.norm(p, axis=-1), np.linalg.norm(ref, axis=-1)
    assert np.all(size <= 1.001 * ref_size + 1e-9)
    # Same direction wherever the step applies anything (float32 resolves the direction of
    # a_perp to ~1e-7 / sin(phi) rad).
    cos = np.sum(p * ref, -1) / np.maximum(size * ref_size, 1e-300)
    assert np.all(cos[size > 0] > 0.5)
