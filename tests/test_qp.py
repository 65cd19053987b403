"""jaxdmp.qp against quadprog (Goldfarb-Idnani, an independent dual active-set solver), KKT
residuals, hand-derived relaxations, and central finite differences of the implicit
gradients. One problem shape (B, 7, 16) throughout, so that one compilation serves."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdmp.qp import solve_qp

quadprog = pytest.importorskip("quadprog")

B, N, M = 24, 7, 16


def _instances(seed, tight=True):
    """Random strictly convex QPs with a known feasible point: rows through or near it
    (many active at the solution: the unconstrained minimiser is pushed far outside by a
    large c), box bounds around it."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(B, N, N))
    P = A @ A.transpose(0, 2, 1) + 0.5 * np.eye(N)
    xs = rng.normal(size=(B, N))
    G = rng.normal(size=(B, M, N))
    slack = rng.uniform(0.01, 1.0, (B, M)) * np.where(rng.random((B, M)) < (0.5 if tight
                                                                            else 0.0), 0.1, 1.0)
    h = np.einsum("bij,bj->bi", G, xs) + slack
    c = rng.normal(size=(B, N)) * 10.0
    lo = xs - rng.uniform(0.2, 2.0, (B, N))
    hi = xs + rng.uniform(0.2, 2.0, (B, N))
    return P, c, G, h, lo, hi


def _reference(P, c, G, h, lo, hi):
    """quadprog per problem: min 1/2 x'Px - a'x s.t. C'x >= b."""
    out = []
    for b in range(P.shape[0]):
        rows, rhs = [-G[b]], [-h[b]]
        for j in range(N):
            e = np.eye(N)[j]
            if np.isfinite(lo[b, j]):
                rows.append(e[None]), rhs.append([lo[b, j]])
            if np.isfinite(hi[b, j]):
                rows.append(-e[None]), rhs.append([-hi[b, j]])
        C = np.vstack(rows).T
        out.append(quadprog.solve_qp(P[b], -c[b], C, np.concatenate(rhs), 0)[0])
    return np.stack(out)


def _kkt(sol, P, c, G, h, lo, hi):
    x, z = np.asarray(sol.x), np.asarray(sol.z)
    zl, zu = np.asarray(sol.z_lower), np.asarray(sol.z_upper)
    stat = np.einsum("bij,bj->bi", P, x) + c + np.einsum("bij,bi->bj", G, z) + zu - zl
    prim = np.maximum(np.einsum("bij,bj->bi", G, x) - h, 0.0)
    slack = h - np.einsum("bij,bj->bi", G, x)
    comp = np.abs(z * slack)
    lo_s = np.where(np.isfinite(lo), x - lo, 1.0)
    hi_s = np.where(np.isfinite(hi), hi - x, 1.0)
    return (np.abs(stat).max(), prim.max(), comp.max(),
            max(np.abs(zl * lo_s).max(), np.abs(zu * hi_s).max()),
            min(z.min(), zl.min(), zu.min()))


@pytest.mark.parametrize("seed", [0, 1])
def test_against_quadprog_many_active(seed):
    data = _instances(seed)
    sol = solve_qp(*data)
    ref = _reference(*data)
    assert sol.x.dtype == jnp.float64
    np.testing.assert_allclose(np.asarray(sol.x), ref, atol=1e-6)
    # The unconstrained minimisers are infeasible: several rows active per problem.
    unc = -np.linalg.solve(data[0], data[1][..., None])[..., 0]
    assert (np.einsum("bij,bj->bi", data[2], unc) > data[3]).any(axis=-1).all()
    n_active = (np.asarray(sol.z) > 1e-6).sum(axis=-1)
    assert n_active.mean() >= 2.0
    stat, prim, comp, bcomp, zmin = _kkt(sol, *data)
    scale = 1.0 + np.abs(data[1]).max()  # |c| ~ 30: the multipliers' scale
    # The iterations stop once complementarity reaches rounding level (iterating on makes
    # the Newton systems singular); the dual residual left then is ~1e-8 relative on the
    # worst problem (x agrees with quadprog to ~1e-10 above).
    assert stat < 3e-8 * scale and prim < 1e-8 and comp < 1e-8 * scale, (stat, prim, comp)
    assert bcomp < 1e-8 * scale and zmin >= 0.0, (bcomp, zmin)
    assert not np.asarray(sol.relaxed).any()


@pytest.mark.default_codegen
def test_degenerate_rows_and_bounds_only():
    P, c, G, h, lo, hi = _instances(3)
    G, h = G.copy(), h.copy()
    # Problem 0: parallel duplicates of row 0 (and a scaled copy); problem 1: zero rows;
    # problem 2: bounds only (every row zero with h > 0); problem 3: no bounds at all.
    G[0, 1], h[0, 1] = G[0, 0], h[0, 0]
    G[0, 2], h[0, 2] = 3.0 * G[0, 0], 3.0 * h[0, 0]
    G[1, 5:], h[1, 5:] = 0.0, 0.5
    G[2], h[2] = 0.0, 1.0
    lo, hi = lo.copy(), hi.copy()
    lo[3], hi[3] = -np.inf, np.inf
    sol = solve_qp(P, c, G, h, lo, hi)
    keep = [np.ones(M, bool) for _ in range(B)]
    keep[0][1:3] = False
    keep[1][5:] = False
    ref = []
    for b in range(B):
        k = keep[b]
        if b == 2:  # bounds only
            ref.append(_reference(P[b:b + 1], c[b:b + 1], np.zeros((1, 0, N)),
                                  np.zeros((1, 0)), lo[b:b + 1], hi[b:b + 1])[0])
            continue
        ref.append(_reference(P[b:b + 1], c[b:b + 1], G[b:b + 1][:, k], h[b:b + 1][:, k],
                              lo[b:b + 1], hi[b:b + 1])[0])
    np.testing.assert_allclose(np.asarray(sol.x), np.stack(ref), atol=1e-6)
    # And the same bounds-only problems without G at all.
    only = solve_qp(P[:1], c[:1], lower=lo[:1], upper=hi[:1])
    np.testing.assert_allclose(np.asarray(only.x), _reference(
        P[:1], c[:1], np.zeros((1, 0, N)), np.zeros((1, 0)), lo[:1], hi[:1]), atol=1e-6)


@pytest.mark.default_codegen
def test_infeasible_is_relaxed_finite():
    """Hand-derived: min 1/2 |x|^2 s.t. x_0 <= -1 and x_0 >= 1 (both rows, every other row
    harmless). Elastic: 1/2 x_0^2 + penalty (max(0, x_0 + 1) + max(0, 1 - x_0)) is
    1/2 x_0^2 + 2 penalty on [-1, 1]: x = 0, relaxed, violation 1."""
    P = np.broadcast_to(np.eye(N), (B, N, N))
    c = np.zeros((B, N))
    G = np.zeros((B, M, N))
    h = np.ones((B, M))
    G[:, 0, 0], h[:, 0] = 1.0, -1.0
    G[:, 1, 0], h[:, 1] = -1.0, -1.0
    sol = solve_qp(P, c, G, h, -10 * np.ones((B, N)), 10 * np.ones((B, N)))
    assert np.all(np.isfinite(np.asarray(sol.x)))
    np.testing.assert_allclose(np.asarray(sol.x), 0.0, atol=1e-6)
    assert np.asarray(sol.relaxed).all()
    np.testing.assert_allclose(np.asarray(sol.violation), 1.0, atol=1e-6)
    g = jax.grad(lambda cc: solve_qp(P, cc, G, h, -10 * np.ones((B, N)),
                                     10 * np.ones((B, N))).x.sum())(jnp.asarray(c))
    assert np.all(np.isfinite(np.asarray(g)))


def test_float32_stays_float32():
    data = [v.astype(np.float32) for v in _instances(4, tight=False)]
    sol = solve_qp(*data)
    assert sol.x.dtype == jnp.float32
    ref = _reference(*[v.astype(np.float64) for v in data])
    assert np.all(np.isfinite(np.asarray(sol.x)))
    err = np.abs(np.asarray(sol.x) - ref).max(axis=-1)
    assert np.median(err) < 1e-4 and err.max() < 1e-2


@pytest.fixture(scope="module")
def grad_case():
    P, c, G, h, lo, hi = _instances(5)
    wts = np.random.default_rng(9).normal(size=(B, N))
    sol = solve_qp(P, c, G, h, lo, hi)
    # Finite differences need strict complementarity: keep the problems where every row
    # and bound is clearly active (multiplier) or clearly inactive (slack).
    x, z = np.asarray(sol.x), np.asarray(sol.z)
    slack = h - np.einsum("bij,bj->bi", G, x)
    gap_rows = np.maximum(z, slack).min(axis=-1)
    gap_b = np.minimum(np.maximum(np.asarray(sol.z_lower), x - lo),
                       np.maximum(np.asarray(sol.z_upper), hi - x)).min(axis=-1)
    good = (gap_rows > 1e-2) & (gap_b > 1e-2)
    assert good.sum() >= B // 4

    def loss(P, c, G, h, lo, hi):
        return jnp.sum(solve_qp(P, c, G, h, lo, hi).x * wts, axis=-1)

    grads = jax.grad(lambda *a: loss(*a).sum(), argnums=tuple(range(6)))(
        *map(jnp.asarray, (P, c, G, h, lo, hi)))
    return (P, c, G, h, lo, hi), loss, grads, good


@pytest.mark.parametrize("arg,entries", [
    (1, [(j,) for j in range(N)]),                      # c
    (3, [(i,) for i in range(M)]),                      # h
    (4, [(j,) for j in range(N)]),                      # lower
    (5, [(j,) for j in range(N)]),                      # upper
    (0, [(0, 0), (1, 2), (3, 5), (6, 6)]),              # P (symmetric perturbation)
    (2, [(0, 0), (2, 3), (5, 6), (9, 1), (15, 4)]),     # G
])
def test_gradients_central_differences(grad_case, arg, entries):
    data, loss, grads, good = grad_case
    # x is piecewise affine in c, h and the bounds (central differences exact within a
    # piece) and smooth in P, G: a step well above the solver's ~1e-11 error.
    step = 1e-4
    for idx in entries:
        plus = [np.array(v, copy=True) for v in data]
        minus = [np.array(v, copy=True) for v in data]
        if arg == 0 and idx[0] != idx[1]:  # P stays symmetric: perturb both entries
            for k in (idx, idx[::-1]):
                plus[0][(slice(None), *k)] += step
                minus[0][(slice(None), *k)] -= step
            analytic = grads[0][(slice(None), *idx)] + grads[0][(slice(None), *idx[::-1])]
        else:
            plus[arg][(slice(None), *idx)] += step
            minus[arg][(slice(None), *idx)] -= step
            analytic = grads[arg][(slice(None), *idx)]
        fd = (np.asarray(loss(*plus)) - np.asarray(loss(*minus))) / (2 * step)
        np.testing.assert_allclose(np.asarray(analytic)[good], fd[good], rtol=1e-5,
                                   atol=1e-6, err_msg=f"argument {arg} entry {idx}")


def test_bad_input_names_argument():
    P, c, G, h, lo, hi = _instances(0)
    with pytest.raises(ValueError, match="P"):
        solve_qp(P[..., :3], c, G, h)
    with pytest.raises(ValueError, match="h"):
        solve_qp(P, c, G, h[..., :3])
    with pytest.raises(ValueError, match="lower"):
        solve_qp(P, c, G, h, hi, lo)
    with pytest.raises(ValueError, match="c"):
        solve_qp(P, np.where(np.ones_like(c, bool), np.nan, c), G, h)


@pytest.mark.default_codegen
def test_float32_converged_problems_stay_finite():
    """4096 float32 problems shaped like the safety layer's (metric J^T J + 0.01 I, a few
    rows near the nominal, velocity bounds), run far past convergence (40 iterations): the
    Newton systems of converged problems are ill-conditioned in float32, and their
    directions overflowed (7 of these problems returned NaN before converged problems kept
    their iterate by a select). Every x is finite and matches quadprog."""
    rng = np.random.default_rng(0)
    b, n, m = 4096, 7, 8
    jac = rng.normal(size=(b, 3, n)) * 0.3
    P = np.einsum("bki,bkj->bij", jac, jac) + 0.01 * np.eye(n)
    c = -np.einsum("bij,bj->bi", P, rng.normal(size=(b, n)) * 0.8)
    G = rng.normal(size=(b, m, n)) * 0.3 * (rng.random((b, m, 1)) < 0.7)
    h = rng.uniform(0.0, 0.3, (b, m)) * np.where(rng.random((b, m)) < 0.5, 0.1, 1.0)
    lo, hi = np.full((b, n), -1.3), np.full((b, n), 1.3)
    data = [v.astype(np.float32) for v in (P, c, G, h, lo, hi)]
    for iterations in (40, 16):
        x = np.asarray(solve_qp(*data, iterations=iterations).x)
        assert np.all(np.isfinite(x)), iterations
    # Against quadprog (float64) by the objective and the rows (the metric's 0.01 null-space
    # weight leaves x itself ill-determined in float32 along those directions).
    k = 512
    ref = _reference_n(P, c, G, h, lo, hi, k)
    f = lambda v: 0.5 * np.einsum("bi,bij,bj->b", v, P[:k], v) + np.sum(c[:k] * v, -1)  # noqa: E731
    gap = (f(x[:k].astype(np.float64)) - f(ref)) / (1.0 + np.abs(f(ref)))
    viol = np.max(np.einsum("bij,bj->bi", G[:k], x[:k]) - h[:k], axis=-1)
    # float32 with 16 fixed iterations: a rare problem stops short of the optimum (the
    # worst 1e-3 of its objective), none violates a row.
    assert np.quantile(np.abs(gap), 0.99) < 1e-4 and np.abs(gap).max() < 1e-2, gap
    assert viol.max() < 1e-4, viol.max()


def _reference_n(P, c, G, h, lo, hi, k):
    """quadprog on the first k problems (any n)."""
    n = P.shape[-1]
    out = []
    for b in range(k):
        C = np.vstack([-G[b], np.eye(n), -np.eye(n)]).T
        rhs = np.concatenate([-h[b], lo[b], -hi[b]])
        out.append(quadprog.solve_qp(P[b], -c[b], C, rhs, 0)[0])
    return np.stack(out)


def test_only_infeasible_problems_are_iterated_in_chunks():
    """A (5, 8) batch mixing problems whose unconstrained minimiser is feasible (returned
    as is: exactly -P^-1 c) with ones that need the iterations (gathered into chunks of
    ceil(40 / 4) = 10 and solved over several chunks): every x against quadprog, gradients
    against central differences on both kinds; an all-feasible batch runs no chunk."""
    P, c, G, h, lo, hi = _instances(7)
    rng = np.random.default_rng(11)
    P, c, G, h, lo, hi = (np.concatenate([v, v[:16]]) for v in (P, c, G, h, lo, hi))
    unc = -np.linalg.solve(P, c[..., None])[..., 0]
    loose = rng.random(len(P)) < 0.3  # rows and bounds moved beyond the minimiser
    h = np.where(loose[:, None], np.maximum(h, np.einsum("bij,bj->bi", G, unc) + 0.5), h)
    lo = np.where(loose[:, None], np.minimum(lo, unc - 0.5), lo)
    hi = np.where(loose[:, None], np.maximum(hi, unc + 0.5), hi)
    need = ~loose
    assert need.sum() > 20 and loose.sum() >= 5  # several chunks of 10, and skipped lanes
    shape = lambda v: v.reshape(5, 8, *v.shape[1:])  # noqa: E731
    sol = solve_qp(*map(shape, (P, c, G, h, lo, hi)))
    x = np.asarray(sol.x).reshape(40, N)
    np.testing.assert_allclose(x, _reference_n(P, c, G, h, lo, hi, 40), atol=1e-6)
    np.testing.assert_allclose(x[loose], unc[loose], rtol=1e-12, atol=1e-12)
    assert np.all(np.asarray(sol.z).reshape(40, M)[loose] == 0.0)

    wts = rng.normal(size=(40, N))

    def loss(c, h):
        return jnp.sum(solve_qp(*map(shape, (P, c, G, h, lo, hi))).x.reshape(40, N) * wts)

    gc, gh = jax.grad(loss, argnums=(0, 1))(jnp.asarray(c), jnp.asarray(h))
    step = 1e-5
    for j in (0, 3, 6):
        e = np.zeros_like(c)
        e[:, j] = step
        fd = [(float(loss(c + e * (np.arange(40) == b)[:, None], h))
               - float(loss(c - e * (np.arange(40) == b)[:, None], h))) / (2 * step)
              for b in (int(np.flatnonzero(loose)[0]), int(np.flatnonzero(need)[0]))]
        np.testing.assert_allclose(np.asarray(gc)[[np.flatnonzero(loose)[0],
                                                   np.flatnonzero(need)[0]], j], fd,
                                   rtol=1e-5, atol=1e-7)
    assert np.all(np.asarray(gh)[loose] == 0.0)  # no active row: no gradient to h

    free = solve_qp(P[loose], c[loose], G[loose], h[loose], lo[loose], hi[loose])
    np.testing.assert_allclose(np.asarray(free.x), unc[loose], rtol=1e-12, atol=1e-12)


def _one_active_instances(seed):
    """B problems whose solution has exactly one active constraint, built by hand around the
    unconstrained minimiser x_u = -P^-1 c: kind 0, one row violated; kind 1, an upper bound
    violated; kind 2, a lower bound; kind 3, two parallel rows violated, the farther one
    active (its projection satisfies the nearer). Every other constraint is 1 beyond the
    solution x* (the projection in P's metric, computed here in NumPy), so x* is the
    solution: KKT with one multiplier lam = viol / (a^T P^-1 a) > 0."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(B, N, N))
    P = A @ A.transpose(0, 2, 1) + 0.5 * np.eye(N)
    c = rng.normal(size=(B, N))
    xu = -np.linalg.solve(P, c[..., None])[..., 0]
    G = rng.normal(size=(B, M, N))
    kind = np.arange(B) % 4
    a = np.zeros((B, N))
    b = np.zeros(B)
    xs, lam = np.zeros((B, N)), np.zeros(B)
    h = np.zeros((B, M))
    lo, hi = np.full((B, N), -np.inf), np.full((B, N), np.inf)
    for i in range(B):
        j = i % N
        if kind[i] in (0, 3):
            a[i] = G[i, 0]
            b[i] = a[i] @ xu[i] - rng.uniform(0.2, 1.0)
        else:
            a[i] = np.eye(N)[j] * (1.0 if kind[i] == 1 else -1.0)
            b[i] = a[i] @ xu[i] - rng.uniform(0.2, 1.0)
        u = np.linalg.solve(P[i], a[i])
        lam[i] = (a[i] @ xu[i] - b[i]) / (a[i] @ u)
        xs[i] = xu[i] - lam[i] * u
        h[i] = G[i] @ xs[i] + 1.0
        lo[i], hi[i] = xs[i] - 1.0, xs[i] + 1.0
        if kind[i] in (0, 3):
            h[i, 0] = b[i]
        if kind[i] == 3:  # a parallel row, violated by x_u, nearer: satisfied at x*
            G[i, 1] = G[i, 0]
            h[i, 1] = 0.5 * (b[i] + a[i] @ xu[i])
        if kind[i] == 1:
            hi[i, j] = b[i]
        if kind[i] == 2:
            lo[i, j] = -b[i]
    return (P, c, G, h, lo, hi), xs, lam, kind


def test_one_active_constraint_exact_without_iterations():
    """Where one constraint is active the solution is the projection of the unconstrained
    minimiser (`jaxdmp.qp._one_active`): exact to rounding even with a single interior-point
    iteration (which alone is far from converged on these problems), with the hand-derived
    multiplier; quadprog agrees; the implicit gradient matches central differences."""
    (P, c, G, h, lo, hi), xs, lam, kind = _one_active_instances(21)
    sol = solve_qp(P, c, G, h, lo, hi, iterations=1)
    np.testing.assert_allclose(np.asarray(sol.x), xs, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(_reference(P, c, G, h, lo, hi), xs, rtol=1e-8, atol=1e-8)
    z, zl, zu = (np.asarray(v) for v in (sol.z, sol.z_lower, sol.z_upper))
    got = np.where(kind == 1, zu.max(-1), np.where(kind == 2, zl.max(-1), z[:, 0]))
    np.testing.assert_allclose(got, lam, rtol=1e-9)
    assert np.all(z[kind == 3, 1] == 0.0) and not np.any(np.asarray(sol.relaxed))
    # A generic instance set needs the iterations: one is not enough there (the check can
    # fail), so the exactness above is the one-active path's.
    many = _instances(22)
    far = np.abs(np.asarray(solve_qp(*many, iterations=1).x) - _reference(*many)).max()
    assert far > 1e-3

    wts = np.random.default_rng(23).normal(size=(B, N))

    def loss(c, h):
        return jnp.sum(solve_qp(P, c, G, h, lo, hi, iterations=1).x * wts)

    gc, gh = jax.grad(loss, argnums=(0, 1))(jnp.asarray(c), jnp.asarray(h))
    step = 1e-6
    for i in (0, 1, 2, 3):
        for j in (0, 4):
            e = np.zeros_like(c)
            e[i, j] = step
            fd = (float(loss(c + e, h)) - float(loss(c - e, h))) / (2 * step)
            np.testing.assert_allclose(float(gc[i, j]), fd, rtol=1e-6, atol=1e-8)
        e = np.zeros_like(h)
        e[i, 0] = step
        fd = (float(loss(c, h + e)) - float(loss(c, h - e))) / (2 * step)
        np.testing.assert_allclose(float(gh[i, 0]), fd, rtol=1e-6, atol=1e-8)
