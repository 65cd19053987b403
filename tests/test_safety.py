"""jaxdmp.safety: the dampers' guarantee on hand-built cases, recovery from inside an obstacle
and from outside a joint limit, the task metric against its closed form, gradients of a
rollout through the QP against central differences, no NaN on degenerate rows."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdmp.safety import (
    DamperGains,
    damper_gains,
    distance_rows,
    safe_velocity,
    safe_velocity_kernel,
)

XI, DS, DI = 0.5, 0.02, 0.15
R = 0.1  # sphere radius, centre at the origin
QD = 2.0


def _point_rows(p):
    """A point robot (q = p, J = I): distance to the sphere, and its row from the kernel
    convention (normal from the point towards the obstacle)."""
    dist = jnp.sqrt(jnp.sum(p * p, -1)) - R
    normal = tuple(-p[..., i:i + 1] / (dist + R)[..., None] for i in range(3))
    eye = {j: tuple(jnp.full_like(normal[0], float(i == j)) for i in range(3))
           for j in range(3)}
    return distance_rows(normal, eye, 3), dist[..., None]


def _point_rollout(p0, v_nom, g, dt, steps):
    lim = jnp.zeros(3, bool)
    qd = jnp.full(3, QD, p0.dtype)

    def step(p, _):
        rows, d = _point_rows(p)
        qdot, relaxed = safe_velocity_kernel(v_nom, None, rows, d, jnp.ones(d.shape, bool), p,
                                             -qd, qd, lim, qd, g, 0.01, 16, 1e4)
        return p + dt * qdot, (d[..., 0], qdot, relaxed)

    return jax.lax.scan(step, p0, None, length=steps)


_rollout = jax.jit(_point_rollout, static_argnums=(3, 4))


def _phi(r):
    return r + 10.0 * max(r - 1.0, 0.0) ** 2


@pytest.fixture(scope="module")
def gains():
    return damper_gains(xi=XI, d_safe=DS, d_influence=DI)


def test_head_on_stops_at_d_safe(gains):
    """Driven straight at the sphere at 1 m/s: the distance follows the damper's Euler
    recurrence d' = -min(1, xi phi(r)) exactly (the QP keeps the bound whenever the nominal
    exceeds it), decays to d_s and never goes below."""
    dt, steps = 1e-3, 2500
    p0 = jnp.array([[0.6, 0.0, 0.0]])
    _, (d, qdot, relaxed) = _rollout(p0, jnp.array([[-1.0, 0.0, 0.0]]), gains, dt, steps)
    d = np.asarray(d)[:, 0]
    ref = [0.5]
    for _ in range(steps - 1):
        r = (ref[-1] - DS) / (DI - DS)
        ref.append(ref[-1] - dt * min(1.0, XI * _phi(r)))
    np.testing.assert_allclose(d, ref, atol=1e-9)
    assert d.min() >= DS and d[-1] - DS < 1e-4
    assert not np.asarray(relaxed).any()


def test_oblique_slides_without_going_below(gains):
    """An off-centre approach: the normal component is removed, the point slides around the
    sphere (the tangential part of the command stays), never below d_s."""
    dt, steps = 1e-3, 1500
    p0 = jnp.array([[0.6, 0.06, 0.0], [0.6, -0.02, 0.01]])
    v = jnp.array([[-1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    pend, (d, qdot, _) = _rollout(p0, v, gains, dt, steps)
    d = np.asarray(d)
    assert d.min() >= DS * (1 - 1e-6)
    assert np.abs(np.asarray(qdot)).max() <= QD + 1e-9
    assert np.all(np.asarray(pend)[:, 0] < -0.05)  # it went around the sphere


def test_start_inside_moves_out_within_limits(gains):
    """Start 5 cm deep, the nominal pushing further in: the distance rises monotonically at
    the demanded rate xi |r| (inside the velocity bounds) towards d_s."""
    dt, steps = 1e-3, 3000
    p0 = jnp.array([[0.05, 0.0, 0.0]])
    _, (d, qdot, relaxed) = _rollout(p0, jnp.array([[-1.0, 0.0, 0.0]]), gains, dt, steps)
    d = np.asarray(d)[:, 0]
    assert d[0] == pytest.approx(-0.05)
    assert np.all(np.diff(d) > 0)
    assert np.abs(np.asarray(qdot)).max() <= QD + 1e-9
    assert DS - d[-1] < 1e-4 and d[-1] < DS
    speed0 = float(np.asarray(qdot)[0, 0, 0])  # moving in +x, out of the sphere
    assert speed0 == pytest.approx(-XI * (-0.05 - DS) / (DI - DS), rel=1e-6)
    assert not np.asarray(relaxed).any()


def test_planar_two_link_arm_stops_at_d_safe(gains):
    """A planar 2-link arm (joints about z, links 0.5 m; link 2 a capsule of radius 3 cm)
    swept by its shoulder into a sphere: the witness point moves along link 2, its
    Jacobian z x (c - o_j) by hand. The clearance never goes below d_s (up to the Euler
    integration's second-order error of a rotation, 1e-5 m at dt = 1 ms)."""
    link, rad = 0.5, 0.03
    centre = jnp.array([0.55, 0.45, 0.0])
    sphere_r = 0.08
    dt, steps = 1e-3, 2000
    qd = jnp.array([1.5, 1.5])

    def geometry(q):
        elbow = link * jnp.array([jnp.cos(q[0]), jnp.sin(q[0]), 0.0])
        tip = elbow + link * jnp.array([jnp.cos(q[0] + q[1]), jnp.sin(q[0] + q[1]), 0.0])
        axis = tip - elbow
        s = jnp.clip(jnp.dot(centre - elbow, axis) / jnp.dot(axis, axis), 0.0, 1.0)
        c = elbow + s * axis
        gap = centre - c
        dist = jnp.linalg.norm(gap) - rad - sphere_r
        n = gap / jnp.linalg.norm(gap)
        w = c + rad * n  # witness point on the capsule surface
        z = jnp.array([0.0, 0.0, 1.0])
        cols = {0: tuple(jnp.cross(z, w)[i][None] for i in range(3)),
                1: tuple(jnp.cross(z, w - elbow)[i][None] for i in range(3))}
        return dist, distance_rows(tuple(n[i][None] for i in range(3)), cols, 2)

    @jax.jit
    def run(q0):
        def step(q, _):
            d, rows = geometry(q)
            qdot, _ = safe_velocity_kernel(jnp.array([0.8, 0.0]), None, rows, d[None],
                                           jnp.ones(1, bool), q, -qd, qd, jnp.zeros(2, bool), qd,
                                           gains, 0.01, 16, 1e4)
            return q + dt * qdot, d
        return jax.lax.scan(step, q0, None, length=steps)

    _, d = run(jnp.array([0.0, 0.0]))
    d = np.asarray(d)
    assert d[0] > DI  # starts outside the influence zone
    assert d.min() >= DS - 1e-5
    assert d[-1] - DS < 2e-3  # pressed against the damper, not stopped far away


def test_joint_limit_start_outside_recovers_within_qd_max(gains):
    """joint 0 = 3.0 with upper limit 2.24 and the nominal pushing further out: it returns
    at qd_max / 2 (the cap) until the damper's own bound xi_q (2.24 - q - q_s) / (q_i - q_s)
    exceeds -qd_max / 2 (at q_b), then decays along it towards 2.24 - q_s: it is back
    inside at t = (3 - q_b) / 0.7 + ln((q_b - 2.22) / 0.02) (q_i - q_s) / xi_q (hand-
    derived), never faster than qd_max, and stays inside afterwards."""
    dt, steps = 1e-2, 300
    qd = jnp.array([1.4, 1.4, 1.4])
    lo, hi = jnp.array([-2.24, -2.0, -2.0]), jnp.array([2.24, 2.0, 2.0])

    @jax.jit
    def run(q0):
        def step(q, _):
            qdot, _ = safe_velocity_kernel(jnp.array([1.0, 0.0, 0.0]), None, None, None, None, q,
                                           lo, hi, jnp.ones(3, bool), qd, gains, 0.01, 16, 1e4)
            return q + dt * qdot, (q, qdot)
        return jax.lax.scan(step, q0, None, length=steps)

    _, (q, qdot) = run(jnp.array([3.0, 0.0, 0.0]))
    q, qdot = np.asarray(q)[:, 0], np.asarray(qdot)[:, 0]
    assert np.abs(qdot).max() <= 1.4 + 1e-9
    assert qdot[0] == pytest.approx(-0.7, abs=1e-7)
    inside = np.nonzero(q <= 2.24)[0]
    q_b = 2.22 + 0.7 * 0.28 / 1.0
    t_in = (3.0 - q_b) / 0.7 + np.log((q_b - 2.22) / 0.02) * 0.28 / 1.0
    assert inside.size and abs(inside[0] * dt - t_in) <= 2 * dt
    assert np.all(q[inside[0]:] <= 2.24 + 1e-9)
    assert 2.24 - q[-1] < 0.03  # settles near the limit minus q_safe (the nominal pushes)


def test_task_metric_closed_form():
    """dof 2, q = p, task = the x coordinate (J = [1, 0]), one damper row a = (1, 1) / sqrt 2
    demanding a.qdot >= b: the solution is nominal + lam M^-1 a with M = J^T J + w I =
    diag(1 + w, w), lam fixing a.qdot = b: the cheap redundant y absorbs the change."""
    w, b = 0.05, 0.3
    a = np.array([1.0, 1.0]) / np.sqrt(2.0)
    nominal = np.array([0.2, -0.4])
    g = damper_gains(xi=1.0, d_safe=0.0, d_influence=1.0)
    # bound = xi * phi(r) with r = d: a . qdot >= -d, so d = -b asks a.qdot >= b.
    qdot, relaxed = safe_velocity(nominal, np.zeros(2), -np.ones(2), np.ones(2),
                                  np.full(2, 5.0), g, rows=a[None], distance=[-b],
                                  jac=np.array([[1.0, 0.0]]), joint_weight=w,
                                  limited=[False, False])
    minv_a = a / np.array([1.0 + w, w])
    lam = (b - a @ nominal) / (a @ minv_a)
    np.testing.assert_allclose(np.asarray(qdot), nominal + lam * minv_a, atol=1e-8)
    assert not bool(relaxed)


@pytest.mark.slow
def test_rollout_gradients_central_differences():
    """d/d(xi, d_s, d_i, p0) of a rollout loss through 40 QP steps (dt 0.01 s, the damper
    active for most of them), float64."""
    v = jnp.array([[-0.8, 0.05, 0.0]])

    def loss(xi, ds, di, p0):
        g = DamperGains(xi, ds, di, jnp.array(1.0), jnp.array(0.02), jnp.array(0.3))
        pend, (d, _, _) = _point_rollout(p0, v, g, 0.01, 40)
        return jnp.sum(d) + 3.0 * pend[0, 0] + pend[0, 1], d

    args = (jnp.array(XI), jnp.array(DS), jnp.array(DI), jnp.array([[0.3, 0.03, 0.01]]))
    f = jax.jit(lambda *a: loss(*a)[0])
    grads, d = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3), has_aux=True))(*args)
    assert (np.asarray(d) < DI).sum() > 15  # the dampers act
    step = 1e-5
    for k in range(4):
        shape = np.shape(args[k])
        for idx in np.ndindex(*shape):
            e = np.zeros(shape)
            e[idx] = step
            plus = [a + (e if i == k else 0.0) for i, a in enumerate(args)]
            minus = [a - (e if i == k else 0.0) for i, a in enumerate(args)]
            fd = (float(f(*plus)) - float(f(*minus))) / (2 * step)
            np.testing.assert_allclose(float(np.asarray(grads[k])[idx]), fd, rtol=1e-5,
                                       atol=1e-7, err_msg=f"argument {k} {idx}")


@pytest.mark.default_codegen
def test_degenerate_rows_no_nan():
    """Zero rows (a zero Jacobian; coincident witness points give no direction), parallel
    duplicates, d exactly d_s, d < 0 with a zero row (cannot move out: the demand is capped
    at what the bounds allow, 0), a masked row and an infinite distance: finite values
    and gradients."""
    g = damper_gains(xi=XI, d_safe=DS, d_influence=DI)
    rows = np.zeros((6, 3))
    rows[1] = rows[2] = [0.0, 1.0, 0.0]
    rows[3] = [1.0, 0.0, 0.0]
    rows[4] = [-1.0, 0.0, 0.0]
    dist = np.array([-0.05, DS, DS, -0.01, -0.01, np.inf])
    valid = np.array([True, True, True, True, True, False])
    qd = np.full(3, 1.0)
    args = (jnp.array([0.5, -0.9, 0.2]), jnp.asarray(rows), jnp.asarray(dist))

    def f(nom, rows, dist, xi):
        gg = DamperGains(xi, g.d_safe, g.d_influence, g.xi_joint, g.q_safe, g.q_influence)
        qdot, relaxed = safe_velocity_kernel(nom, None, rows, dist, jnp.asarray(valid),
                                             jnp.zeros(3), -qd, qd, jnp.zeros(3, bool), qd, gg,
                                             0.01, 16, 1e4)
        return qdot, relaxed

    qdot, relaxed = jax.jit(f)(*args, g.xi)
    assert np.all(np.isfinite(np.asarray(qdot)))
    # Rows 3 and 4 (opposite, both demanding |qdot_0| >= b = xi (d_s - d) / (d_i - d_s))
    # conflict: relaxed. Their total violation is 2 b on [-b, b], so the relaxation picks
    # the point of [-b, b] nearest the nominal 0.5: qdot_0 = b.
    assert bool(relaxed)
    b = XI * (DS + 0.01) / (DI - DS)
    # (to 1e-3: relaxed problems converge more slowly in the 16 iterations)
    assert float(qdot[0]) == pytest.approx(b, abs=1e-3)
    np.testing.assert_allclose(np.asarray(qdot)[2], 0.2, atol=1e-3)
    assert float(qdot[1]) >= -1e-9  # the duplicated rows at d_s: no approach
    grads = jax.grad(lambda *a: jnp.sum(f(*a)[0] ** 2), argnums=(0, 1, 2, 3))(*args, g.xi)
    for gr in grads:
        assert np.all(np.isfinite(np.asarray(gr)))
    # A zero Jacobian at d < 0 alone: nothing to do, the nominal within bounds passes.
    q1, r1 = jax.jit(f)(args[0], jnp.zeros((6, 3)), jnp.full(6, -0.05), g.xi)
    np.testing.assert_allclose(np.asarray(q1), [0.5, -0.9, 0.2], atol=1e-7)
    assert not bool(r1)


def test_bad_input_names_argument():
    g = damper_gains()
    with pytest.raises(ValueError, match="q_lower"):
        safe_velocity(np.zeros(3), np.zeros(3), np.zeros(2), np.ones(3), np.ones(3), g)
    with pytest.raises(ValueError, match="rows"):
        safe_velocity(np.zeros(3), np.zeros(3), -np.ones(3), np.ones(3), np.ones(3), g,
                      rows=np.zeros((2, 4)), distance=np.zeros(2))
    with pytest.raises(ValueError, match="d_influence"):
        damper_gains(d_safe=0.2, d_influence=0.1)
