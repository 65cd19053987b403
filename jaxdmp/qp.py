"""A small dense QP solver for batches of tiny problems, differentiable by implicit gradients.

    minimise 1/2 x^T P x + c^T x   subject to   G x <= h,   lower <= x <= upper

for n ~ 7-14 variables and m ~ tens of inequality rows, with leading batch dimensions (one
problem per arm and control step of a rollout: 1024 x 1000 solves).

Algorithm: Mehrotra's predictor-corrector primal-dual interior point with a fixed, static
iteration count. Why this one:
- a fixed number of identical iterations is branch-free (one `fori_loop`, every problem of
  the batch does the same work: no per-problem `while_loop` running to the slowest lane);
- it converges in ~10-15 iterations from a cold start whatever the active set (a dual active
  set method needs one iteration per active-set change, ADMM tens to hundreds of iterations
  and an exact factorisation changes with P and G every control step anyway);
- the slacks and multipliers of every inequality row eliminate analytically, so each
  iteration factors one n x n matrix P + G^T D G + diag (a 7 x 7 Cholesky), reused by the
  predictor and the corrector.
The linear algebra is written out over the small axes (Python loops over the static n and
m, each step one element-wise operation on the whole batch, the batch trailing), with
fusion barriers (`_once`) on every shared intermediate: batched LAPACK calls
(jnp.linalg.cholesky + cho_solve of 1024 x 7 x 7) were 5x slower than these columns, and
without the barriers XLA:CPU copied each Cholesky column into every later consumer (an
iteration took ~19 ms at 1024 problems and compiled for minutes).
Measured (1024 problems, n = 7, m = 16 + box bounds, float32, one CPU device of a shared,
loaded 2-core machine, so only the ratio is solid): qpax 0.1.4 (a JAX PDIP, `vmap` of a
`while_loop`) 353 ms forward, 423 ms gradient (load ~10); this solver, 16 iterations,
107 ms forward (min of 20; median 232 ms), 180 ms gradient w.r.t. c (load 10-17).
On a quiet machine (m = 9): 16 iterations 48 ms at 1024 problems with the batch trailing
(72 ms with it leading), 0.38 ms for one problem, 396 ms at 8192: ~3 us per problem and
iteration, bound by the ~120 kernels' memory traffic (each reads and writes (k, batch)
arrays), not by their launches. Hence two economies: the safety layer runs 8 iterations
(its exact feasibility scaling keeps a truncated solve safe), and only the problems that
need a solve get one: where the unconstrained minimiser -P^-1 c satisfies every row and
bound it is the exact solution (one Cholesky), where a single constraint is active its
projection in P's metric is (`_one_active`: the farthest violated constraint, then a
feasibility check), and the others are gathered into chunks of ceil(N / 4) and iterated
chunk by chunk (`_solve_where_needed`; none when all are solved, so one arm far from
obstacles, or near one, skips the iterations altogether).

Infeasibility (a documented relaxation): every row of G x <= h is elastic,
    G x - e <= h,  e >= 0,  with the cost  penalty * sum(e)
added (an exact L1 penalty: for penalty above the largest multiplier of the objective
normalised by max_j P_jj, the solution is that of the original problem; the normalised
multipliers then satisfy 0 <= z <= penalty). An infeasible
problem thus returns the x that minimises the cost plus penalty times the total violation,
and `relaxed` says so. The box bounds are hard (lower <= upper is required; inside `jit`
an upper bound below its lower one is raised to it); +-inf bounds are absent.
No NaN/inf for finite input: every division is by a quantity kept positive (the
fraction-to-boundary rule and floors), and a problem that has converged stops moving.

Gradients: `jax.custom_vjp` by implicit differentiation of the KKT conditions at the
solution, on the active set (rows with multiplier > slack; bounds likewise; elastic rows
whose penalty is saturated act as the fixed force penalty * g_i): one symmetric KKT solve
by its Schur complement on the active rows (a small ridge keeps linearly dependent active
rows, e.g. duplicated constraints, finite). The iterations are never differentiated.
P must be symmetric positive definite (it is symmetrised; a tiny ridge guards semidefinite
P only against NaN, not against a wrong answer of an unbounded problem).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks

__all__ = ["QPSolution", "solve_qp"]

ITERATIONS = 16
CHUNKS = 4  # the problems that need a solve are solved in chunks of ceil(N / CHUNKS)
PENALTY = 1e4


class QPSolution(NamedTuple):
    """A batch of QP solutions.

    Attributes:
        x: (..., n) the minimiser (differentiable: implicit gradients).
        z: (..., m) multipliers of G x <= h (>= 0; no gradient).
        z_lower, z_upper: (..., n) multipliers of the bounds (no gradient).
        relaxed: (...) bool, the elastic relaxation was used: G x <= h is violated at x by
            more than a tolerance (the problem was infeasible, or a multiplier would exceed
            `penalty`).
        violation: (...) max(0, max_i (G x - h)_i), the violation of the rows at x.
    """

    x: jax.Array
    z: jax.Array
    z_lower: jax.Array
    z_upper: jax.Array
    relaxed: jax.Array
    violation: jax.Array


# ------------------------------------------------------------------ small linear algebra
# Inside the solver the small axes lead and the batch trails: vectors (n, ...), matrices
# (n, n, ...), rows (m, n, ...) (`_to_trailing`). Then every slice of a small axis (a
# column, a row entry) is a contiguous block of the batch and each written-out step below
# is one element-wise operation that vectorises over the batch: at 1024 problems an
# iteration was 1.45x faster than with the batch leading (slices strided by n), at 8192
# the same. The loops over the static small axes are written out in Python. Batched
# LAPACK calls (jnp.linalg.cholesky + cho_solve, 1024 x 7 x 7: 1.44 ms) are 5x slower than
# these columns (0.26 ms), an einsum for P + G^T D G 1.3x slower than the outer products;
# written out fully on scalar components the iteration compiled for minutes (XLA fuses the
# whole graph, copying shared producers into every consumer) or, with barriers, ran as
# ~800 kernels.


def _to_trailing(v, k: int):
    """(..., s_1..s_k) -> (s_1..s_k, ...): the k small trailing axes moved to the front."""
    return jnp.moveaxis(v, tuple(range(-k, 0)), tuple(range(k)))


def _to_leading(v, k: int):
    """Inverse of `_to_trailing`."""
    return jnp.moveaxis(v, tuple(range(k)), tuple(range(-k, 0)))


def _once(x):
    """x computed once, as one array that its consumers read. XLA:CPU copies a cheap
    element-wise producer into every consumer kernel (never a division), so a chain like a
    Cholesky factorisation, each column read by all later ones, is recomputed exponentially
    often (an iteration took 19 ms at 1024 problems and compiled for minutes without these
    barriers). Same as `jaxdmp._fusion.materialize`, repeated so that this module imports
    nothing of jaxdmp but `_checks`."""
    return x / jnp.where(jnp.isnan(x), 2.0, 1.0)


def _sum(x):
    """Sum over the first (small) axis written out: a reduce over a small axis is a slow
    library call on XLA:CPU (DEVELOPERS.md)."""
    out = x[0]
    for i in range(1, x.shape[0]):
        out = out + x[i]
    return out


def _min(x):
    """Min over the first (small) axis, written out (see `_sum`)."""
    out = x[0]
    for i in range(1, x.shape[0]):
        out = jnp.minimum(out, x[i])
    return out


def _all(x):
    """All over the first (small) axis of a bool array, written out (see `_sum`)."""
    out = x[0]
    for i in range(1, x.shape[0]):
        out = out & x[i]
    return out


def _matvec(A, v):
    """A v for A (r, k, ...), v (k, ...): the sum over k written out (no small reduce)."""
    out = A[:, 0] * v[0]
    for k in range(1, A.shape[1]):
        out = out + A[:, k] * v[k]
    return out


def _rmatvec(A, v):
    """A^T v for A (r, k, ...), v (r, ...)."""
    out = A[0] * v[0]
    for i in range(1, A.shape[0]):
        out = out + A[i] * v[i]
    return out


def _chol(M):
    """Lower Cholesky factor of symmetric M (n, n, ...) by columns, pivots floored
    (relative to the diagonal) so that a semidefinite M stays finite.
    Returns (L (n, n, ...), 1 / diag(L) (n, ...))."""
    n = M.shape[0]
    dtype = M.dtype
    eps = float(jnp.finfo(dtype).eps)
    tiny = float(jnp.finfo(dtype).tiny) * 1e6
    idx = np.arange(n).reshape((n,) + (1,) * (M.ndim - 2))
    cols, invs = [], []
    for j in range(n):
        v = M[:, j]
        for k in range(j):
            v = v - cols[k] * cols[k][j]
        piv = jnp.maximum(v[j], eps * jnp.abs(M[j, j]) + tiny)
        inv = jax.lax.rsqrt(piv)
        cols.append(_once(jnp.where(idx >= j, v * inv, 0.0)))
        invs.append(inv)
    return jnp.stack(cols, axis=1), jnp.stack(invs, axis=0)


def _lower_solve(L, inv, b):
    """L^-1 b for `_chol`'s factor L (n, n, ...); b (n, ...) or (n, k, ...) (k right-hand
    sides). Column-oriented forward substitution: one vector operation per column."""
    n = b.shape[0]
    extra = b.ndim - inv.ndim  # the right-hand sides' axes between n and the batch
    col = lambda v: v.reshape(v.shape[:1] + (1,) * extra + v.shape[1:])  # noqa: E731
    r, ys = b, []
    for j in range(n):  # L y = b
        yj = r[j] * col(inv[j:j + 1])[0]
        ys.append(yj)
        r = _once(r - col(L[:, j]) * yj)
    return jnp.stack(ys, axis=0)


def _upper_solve(L, inv, y):
    """L^-T y for `_chol`'s factor L; y (n, ...) (one right-hand side). Column j of L^T is
    row j of L: backward substitution, one vector operation per column."""
    n = y.shape[0]
    r, xs = y, [None] * n
    for j in reversed(range(n)):
        xj = r[j] * inv[j]
        xs[j] = xj
        r = _once(r - L[j] * xj)
    return jnp.stack(xs, axis=0)


def _chol_solve(L, inv, b):
    """M^-1 b for `_chol`'s factor of M; b (n, ...)."""
    return _upper_solve(L, inv, _lower_solve(L, inv, b))


def _outer_sum(G, d):
    """G^T diag(d) G for G (m, n, ...), d (m, ...): a sum of m outer products."""
    out = None
    for k in range(G.shape[0]):
        g = G[k]
        t = g[:, None] * (d[k] * g[None, :])
        out = t if out is None else out + t
    return out


def _eye(n, like):
    """The identity (n, n, 1...) broadcasting against the (n, n, ...) matrix `like`."""
    return jnp.eye(n, dtype=like.dtype).reshape((n, n) + (1,) * (like.ndim - 2))


# ------------------------------------------------------------------ interior point


def _prepare(P, c, G, h, lower, upper):
    """Symmetrised P, the bounds' masks and finite values (+-inf: absent; an upper bound
    below its lower one raised to it). Batch-leading in, batch-trailing out."""
    P = 0.5 * (P + jnp.swapaxes(P, -1, -2))
    hl, hu = jnp.isfinite(lower), jnp.isfinite(upper)
    lb = jnp.where(hl, lower, 0.0)
    ub = jnp.where(hu, upper, 0.0)
    ub = jnp.where(hl & hu, jnp.maximum(ub, lb), ub)
    return (_to_trailing(P, 2), _to_trailing(c, 1), _to_trailing(G, 2), _to_trailing(h, 1),
            *(_to_trailing(v, 1) for v in (lb, ub, hl, hu)))


def _interior_point(P, c, G, h, lb, ub, hl, hu, iterations, penalty):
    """Mehrotra predictor-corrector on the elastic problem (module docstring); arrays
    batch-trailing (P (n, n, ...), c (n, ...), G (m, n, ...), h (m, ...), the bounds and
    their masks (n, ...)). Returns the final iterate (x, w, z, e, y, wu, zu, wl, zl):
    w = h + e - G x the rows' slacks (m, ...), z their multipliers, e the elastic
    violations, y = penalty - z their multipliers; wu = upper - x, wl = x - lower and zu,
    zl the bounds' (n, ...)."""
    n, m = c.shape[0], h.shape[0]
    dtype = c.dtype
    fl, fu = hl.astype(dtype), hu.astype(dtype)
    rho = jnp.asarray(penalty, dtype)
    eps = float(jnp.finfo(dtype).eps)
    tiny = float(jnp.finfo(dtype).tiny) * 1e6
    scale = jnp.maximum(1.0, -_min(-jnp.abs(jnp.concatenate([c, h], axis=0))))
    mu_floor = eps * scale
    count = jnp.maximum(2.0 * m + _sum(jnp.concatenate([fl, fu], axis=0)), 1.0)
    ridge = eps * (1.0 + jnp.abs(jnp.stack([P[i, i] for i in range(n)])))
    eye = _eye(n, P)

    # Start: x = 0 clipped into the box; every complementary product 1 (e y = 1 with
    # y = penalty - 1, so the dual residual of the elastic rows starts at 0).
    x = jnp.where(hl, jnp.maximum(0.0, lb), 0.0)
    x = jnp.where(hu, jnp.minimum(x, ub), x)
    onem = jnp.ones_like(h)
    # Slacks at their values where those exceed 1 (no initial residual there), else 1.
    w0 = jnp.maximum(h - (_matvec(G, x) if m else 0.0), 1.0)
    wu0 = jnp.where(hu, jnp.maximum(ub - x, 1.0), 1.0)
    wl0 = jnp.where(hl, jnp.maximum(x - lb, 1.0), 1.0)
    state = (x, w0, onem, onem / (rho - 1.0), onem * (rho - 1.0), wu0, fu, wl0, fl)

    def body(_, st):
        x, w, z, e, y, wu, zu, wl, zl = st
        rx = _matvec(P, x) + c + zu - zl
        if m:
            rx = rx + _rmatvec(G, z)
        ry = z + y - rho
        rz = (_matvec(G, x) if m else jnp.zeros_like(h)) - e + w - h
        ru = fu * (x + wu - ub)
        rl = fl * (wl - x + lb)
        cwz, cey, cu, cl = w * z, e * y, wu * zu, wl * zl
        mu = _once(_sum(jnp.concatenate([cwz, cey, cu, cl], axis=0)) / count)
        # The rows eliminate: dz = D^-1 (G dx + r) with D = e / y + w / z.
        dinv = _once(y * z / (e * z + w * y))
        bu, bl = fu * zu / wu, fl * zl / wl
        M = P + (_outer_sum(G, dinv) if m else 0.0)
        M = M + eye * (bu + bl + ridge)[None]
        L, inv = _chol(_once(M))

        def direction(r_wz, r_ey, r_u, r_l):
            rr = _once(rz + (r_ey - e * ry) / y - r_wz / z)
            rhs = -rx - fu * (zu * ru - r_u) / wu + fl * (zl * rl - r_l) / wl
            if m:
                rhs = rhs - _rmatvec(G, dinv * rr)
            dx = _chol_solve(L, inv, _once(rhs))
            dz = dinv * ((_matvec(G, dx) if m else 0.0) + rr)
            dw = (-r_wz - w * dz) / z
            dy = -ry - dz
            de = (-r_ey - e * dy) / y
            dwu = fu * (-ru - dx)
            dzu = fu * (-r_u - zu * dwu) / wu
            dwl = fl * (-rl + dx)
            dzl = fl * (-r_l - zl * dwl) / wl
            return tuple(_once(v) for v in (dx, dw, dz, de, dy, dwu, dzu, dwl, dzl))

        def step_length(d):
            vs = jnp.concatenate(st[1:], axis=0)
            dvs = jnp.concatenate(d[1:], axis=0)
            neg = dvs < 0
            ratio = jnp.where(neg, -vs / jnp.where(neg, dvs, -1.0), 1.0)
            return _once(jnp.minimum(1.0, _min(ratio)))

        aff = direction(cwz, cey, cu, cl)
        a = step_length(aff)
        mu_aff = _sum(jnp.concatenate([(w + a * aff[1]) * (z + a * aff[2]),
                                       (e + a * aff[3]) * (y + a * aff[4]),
                                       (wu + a * aff[5]) * (zu + a * aff[6]) * fu,
                                       (wl + a * aff[7]) * (zl + a * aff[8]) * fl], 0)) / count
        sigma = jnp.clip(mu_aff / jnp.maximum(mu, tiny), 0.0, 1.0) ** 3
        t = sigma * mu
        cor = direction(cwz + aff[1] * aff[2] - t, cey + aff[3] * aff[4] - t,
                        cu + fu * (aff[5] * aff[6] - t), cl + fl * (aff[7] * aff[8] - t))
        alpha = jnp.minimum(1.0, 0.995 * step_length(cor))
        # A converged problem stops moving: its next Newton systems are ill-conditioned (in
        # float32 a direction can overflow to inf / NaN there), so it keeps its iterate by a
        # select (a zero step length times a NaN direction would still be NaN), as does any
        # problem whose direction is not finite.
        finite = jnp.isfinite(_sum(jnp.concatenate(cor, axis=0)))
        # One flag per problem, computed once: else every element of every update below
        # re-sums the whole direction (22 of 55 ms of a 1024-arm safe step).
        go = _once(jnp.where((mu > mu_floor) & finite, 1.0, 0.0)) > 0.5
        new = [jnp.where(go, st[0] + alpha * cor[0], st[0])]
        new += [jnp.where(go, jnp.maximum(v + alpha * dv, tiny), v)
                for v, dv in zip(st[1:], cor[1:])]
        # Absent bounds keep their neutral slack 1 and multiplier 0.
        new[5], new[6] = jnp.where(hu, new[5], 1.0), jnp.where(hu, new[6], 0.0)
        new[7], new[8] = jnp.where(hl, new[7], 1.0), jnp.where(hl, new[8], 0.0)
        return tuple(new)

    return jax.lax.fori_loop(0, iterations, body, state)


def _unconstrained(P, c, G, h, lb, ub, hl, hu, penalty):
    """The unconstrained minimiser -P^-1 c of each problem as an iterate of
    `_interior_point` (multipliers 0, slacks at their values, no elastic violation), and
    whether it satisfies every row and bound: there it is the exact solution (P is positive
    definite), with no active set. Arrays batch-trailing, flattened to (..., N). Also returns
    P's Cholesky factor (L, 1 / diag L) for `_one_active`."""
    n = c.shape[0]
    dtype = c.dtype
    eps = float(jnp.finfo(dtype).eps)
    ridge = eps * (1.0 + jnp.abs(jnp.stack([P[i, i] for i in range(n)])))
    L, inv = _chol(P + _eye(n, P) * ridge[None])
    x = -_chol_solve(L, inv, c)
    gx = _matvec(G, x) if h.shape[0] else jnp.zeros_like(h)
    ok = jnp.all(gx <= h, axis=0) & jnp.all((~hl | (x >= lb)) & (~hu | (x <= ub)), axis=0)
    zero_m, zero_n = jnp.zeros_like(h), jnp.zeros_like(c)
    state = (x, h - gx, zero_m, zero_m, zero_m + jnp.asarray(penalty, dtype),
             jnp.where(hu, ub - x, 1.0), zero_n, jnp.where(hl, x - lb, 1.0), zero_n)
    return state, ok, (L, inv)


def _one_active(x0, factor, G, h, lb, ub, hl, hu, penalty):
    """The exact solution where it has a single active constraint, and where it holds.

    Where the unconstrained minimiser x0 violates constraints, the solution with one active
    constraint a.x <= b is x0's projection onto a.x = b in P's metric,
        x = x0 - lam P^-1 a,   lam = (a.x0 - b) / (a^T P^-1 a) > 0,
    and its hyperplane is the farthest, in that metric, of all x0 violates (the solution
    lies on the feasible side of every other one: each is nearer). So the candidate is the
    farthest violated constraint (rows, upper and lower bounds alike); where its projection
    satisfies every constraint (to rounding) and lam stays below the elastic penalty, the
    KKT conditions hold with that one multiplier: it is the solution, exactly. Elsewhere
    (two or more active) the iterations decide. On the safety layer's 1024-arm rollout of
    `benchmarks.rollouts` (100 steps) this path solves 32 % of the arm-steps, leaving 13 %
    to iterate (46 % without it; default gains; shipped gains 26 %, leaving 11 % of 37 %).
    Arrays batch-trailing, flattened (..., N); returns (the iterate as `_unconstrained`'s,
    ok (N,))."""
    L, inv = factor
    n, m = x0.shape[0], h.shape[0]
    dtype = x0.dtype
    eps = float(jnp.finfo(dtype).eps)
    tiny = float(jnp.finfo(dtype).tiny) * 1e6
    # a^T P^-1 a = ||L^-1 a||^2 for every constraint: the rows' (L^-1 G^T: (n, m, N)), the
    # bounds' (P^-1)_jj (the columns of L^-1). Constraint order: the m rows, the n upper
    # bounds, the n lower bounds (absent bounds: never violated).
    eye = jnp.broadcast_to(_eye(n, L), L.shape)
    q_bound = _sum(_lower_solve(L, inv, eye) ** 2)  # (n, N)
    parts_v = [jnp.where(hu, x0 - ub, -1.0), jnp.where(hl, lb - x0, -1.0)]
    parts_q = [q_bound, q_bound]
    if m:
        parts_v.insert(0, _matvec(G, x0) - h)
        parts_q.insert(0, _sum(_lower_solve(L, inv, jnp.swapaxes(G, 0, 1)) ** 2))
    viol, q = _once(jnp.concatenate(parts_v)), _once(jnp.concatenate(parts_q))  # (K, N)
    # The farthest violated constraint (distance viol / sqrt(q)), written out over the small
    # axis (no reduce over it).
    dist = _once(jnp.where(viol > 0, viol * jax.lax.rsqrt(jnp.maximum(q, tiny)), -1.0))
    best, pick = dist[0], jnp.zeros(x0.shape[1:], jnp.int32)
    for i in range(1, dist.shape[0]):
        better = dist[i] > best
        best, pick = jnp.where(better, dist[i], best), jnp.where(better, i, pick)
    pick = jnp.where(best > 0, pick, -1)
    take = lambda v: jnp.take_along_axis(v, jnp.maximum(pick, 0)[None], axis=0)[0]  # noqa: E731
    # Its vector a: a row of G, or +-e_j.
    joint = (pick - m) % n
    sign = jnp.where(pick - m < n, 1.0, -1.0)
    rows_n = np.arange(n).reshape((n,) + (1,) * (x0.ndim - 1))
    a_vec = sign * (rows_n == joint).astype(dtype)
    if m:
        g_pick = jnp.take_along_axis(G, jnp.clip(pick, 0, m - 1)[None, None], axis=0)[0]
        a_vec = jnp.where(pick < m, g_pick, a_vec)
    q_pick = take(q)
    lam = _once(take(viol) / jnp.maximum(q_pick, tiny))
    x = _once(x0 - lam * _chol_solve(L, inv, _once(a_vec)))
    # Every constraint at x, to rounding relative to its terms.
    gx1 = _matvec(G, x) if m else jnp.zeros_like(h)
    tol = 100.0 * eps
    ok = (pick >= 0) & (q_pick > tiny) & (lam <= penalty)
    if m:
        scale_rows = 1.0 + jnp.abs(h) + _matvec(jnp.abs(G), jnp.abs(x))
        ok &= _all(gx1 - h <= tol * scale_rows)
    scale_x = 1.0 + jnp.abs(x)
    ok &= _all(~hu | (x - ub <= tol * (scale_x + jnp.abs(ub))))
    ok &= _all(~hl | (lb - x <= tol * (scale_x + jnp.abs(lb))))
    # The iterate: the chosen constraint's multiplier lam, slack 0 (a floor: the iterations'
    # slacks stay positive); every other multiplier 0 and slack at its value.
    floor = jnp.asarray(tiny, dtype)
    rows_m = np.arange(m).reshape((m,) + (1,) * (x0.ndim - 1))
    z = jnp.where(rows_m == pick, lam, 0.0) if m else jnp.zeros_like(h)
    bound = pick >= m
    zu = jnp.where(bound & (sign > 0) & (rows_n == joint), lam, 0.0)
    zl = jnp.where(bound & (sign < 0) & (rows_n == joint), lam, 0.0)
    wr = jnp.where(z > 0, floor, h - gx1)
    wu = jnp.where(hu, jnp.where(zu > 0, floor, ub - x), 1.0)
    wl = jnp.where(hl, jnp.where(zl > 0, floor, x - lb), 1.0)
    zero_m = jnp.zeros_like(h)
    state = (x, wr, z, zero_m, zero_m + jnp.asarray(penalty, dtype) - z, wu, zu, wl, zl)
    return state, ok


def _flat(v, k: int, n: int):
    """(s_1..s_k, ...) -> (s_1..s_k, n): the batch axes flattened."""
    return v.reshape(v.shape[:k] + (n,))


def _where_needed(fn, need, inputs, init):
    """`init` with `fn` applied on the lanes (last axis, N) where `need` (N,) holds: those
    lanes are gathered into chunks of ceil(N / CHUNKS), `fn(*inputs' chunk)` returns the
    chunk of every `init` array, scattered back; a `while_loop` runs as many chunks as there
    are needed lanes (static shapes; none when no lane needs it)."""
    n = need.shape[0]
    size = -(-n // CHUNKS)
    count = jnp.sum(need)
    lanes_all = jnp.nonzero(need, size=size * CHUNKS, fill_value=n)[0]

    def body(carry):
        i, out = carry
        lanes = jax.lax.dynamic_slice(lanes_all, (i * size,), (size,))
        take = jnp.minimum(lanes, n - 1)
        res = fn(*(jnp.take(v, take, axis=-1) for v in inputs))
        return i + 1, tuple(o.at[..., lanes].set(r, mode="drop") for o, r in zip(out, res))

    return jax.lax.while_loop(lambda carry: carry[0] * size < count, body,
                              (jnp.int32(0), tuple(init)))[1]


def _solve_where_needed(P, c, G, h, lb, ub, hl, hu, iterations, penalty):
    """`_interior_point` run only on the problems that need it (`_where_needed`): where the
    unconstrained minimiser is feasible it is the solution, where one constraint is active
    `_one_active`'s projection is (both exact). A safety layer's arms far from obstacles
    (or at rest) need no solve: 40 % of a 1024-arm rollout's arm-steps needed one over its
    first 3 s, 31 % at 10 s (arms held by their dampers). Same iterate as `_interior_point`
    per problem elsewhere; arrays as there."""
    batch = c.shape[1:]
    n = int(np.prod(batch, dtype=np.int64))
    flat = [_flat(v, k, n) for v, k in
            ((P, 2), (c, 1), (G, 2), (h, 1), (lb, 1), (ub, 1), (hl, 1), (hu, 1))]
    state, ok, factor = _unconstrained(*flat, penalty)
    one, ok1 = _one_active(state[0], factor, *flat[2:], penalty)
    state = tuple(jnp.where(ok1 & ~ok, u, v) for u, v in zip(one, state))
    state = _where_needed(lambda *sub: _interior_point(*sub, iterations, penalty), ~(ok | ok1),
                          flat, state)
    return tuple(v.reshape(v.shape[:-1] + batch) for v in state)


# ------------------------------------------------------------------ implicit gradient


@partial(jax.custom_vjp, nondiff_argnums=(6, 7))
def _qp(P, c, G, h, lower, upper, iterations, penalty):
    return _qp_fwd(P, c, G, h, lower, upper, iterations, penalty)[0]


def _qp_fwd(P, c, G, h, lower, upper, iterations, penalty):
    Pb, cb, Gb, hb, lb, ub, hl, hu = _prepare(P, c, G, h, lower, upper)
    # The objective normalised by its largest curvature (x unchanged, multipliers scaled):
    # the fixed iteration count and the unit starting point then fit any scale of P
    # (P = 0.01 I oscillated between the bounds for 30 iterations unscaled).
    diag = jnp.stack([Pb[i, i] for i in range(Pb.shape[0])])
    scale = jnp.maximum(-_min(-diag), float(jnp.finfo(Pb.dtype).tiny) * 1e6)
    inv = 1.0 / scale
    x, w, z, e, y, wu, zu, wl, zl = _solve_where_needed(Pb * inv, cb * inv, Gb, hb, lb, ub,
                                                        hl, hu, iterations, penalty)
    z, zl, zu, y = (v * scale for v in (z, zl, zu, y))
    out = tuple(_to_leading(v, 1) for v in (x, z, zl, zu, e))
    return out, (Pb, Gb, x, w, z, e, y, wu, zu, wl, zl, hl, hu)


def _qp_bwd(iterations, penalty, res, cts):
    """VJP of x by the implicit function theorem on the active-set KKT system (module
    docstring). K [u; v] = [xbar; 0] with K = [[P, A^T], [A, 0]], A the active rows:
    cbar = -u, hbar_i = v_i, Gbar_i = -(z_i u + v_i x), Pbar = -(u x^T + x u^T) / 2, and
    the active bounds' bars from the residual xbar - P u - A^T v. Bounds that are active
    fix their variables (eliminated); the active rows by their Schur complement.
    Batch-trailing like the iterations (`_prepare`)."""
    P, G, x, w, z, e, y, wu, zu, wl, zl, hl, hu = res
    xbar = _to_trailing(cts[0], 1)
    n, m = x.shape[0], z.shape[0]
    dtype = x.dtype
    eps = float(jnp.finfo(dtype).eps)
    # Active: the multiplier above its slack. An elastic row whose violation e exceeds its
    # multiplier y is saturated (z = penalty: a fixed force, no equality).
    act_u, act_l = hu & (zu > wu), hl & (zl > wl)
    free = jnp.where(act_u | act_l, 0.0, 1.0).astype(dtype)
    act = jnp.where((z > w) & (y > e), 1.0, 0.0).astype(dtype)
    Pt = P * free[:, None] * free[None, :] + _eye(n, P) * (1.0 - free)[None]
    L, inv = _chol(Pt)
    u = _chol_solve(L, inv, xbar * free)
    v = jnp.zeros_like(z)
    if m:
        k = min(m, n)

        def correct(Gt, L, inv, u, act, z):
            if k < m:
                # At most n active rows are linearly independent (fewer with active bounds):
                # the Schur complement of the k = n rows with the largest multipliers among
                # the active ones. A degenerate set (more than n active) has no unique
                # gradient anyway. The written-out factorisation is then k x k whatever m
                # (its code grows as k^3).
                pick = jax.lax.top_k((act * (1.0 + z)).T, k)[1].T  # (k, lanes)
                Gk = jnp.take_along_axis(Gt, jnp.broadcast_to(pick[:, None], (k,) + Gt.shape[1:]),
                                         axis=0)
                ak = jnp.take_along_axis(act, pick, axis=0)
            else:
                Gk, ak = Gt, act
            Y = jnp.stack([_chol_solve(L, inv, Gk[i]) for i in range(k)], axis=0)
            S = None  # Gk Y^T (k, k, ...), summed over n
            for j in range(n):
                t = Gk[:, j][:, None] * Y[:, j][None, :]
                S = t if S is None else S + t
            ridge = (1e3 * eps) * jnp.maximum(1.0, -_min(-jnp.abs(
                jnp.stack([S[i, i] for i in range(k)]))))
            S = S + _eye(k, S) * (1.0 - ak + ridge * ak)[None]
            Ls, invs = _chol(S)
            vk = _chol_solve(Ls, invs, _matvec(Gk, u)) * ak
            u = u - _rmatvec(Y, vk)
            if k == m:
                return vk, u
            rows = jnp.arange(m, dtype=pick.dtype)[:, None]
            v = sum(jnp.where(rows == pick[i], vk[i], 0.0) for i in range(k))  # (m, lanes)
            return v, u

        # Only the problems with an active row need the Schur complement.
        batch = x.shape[1:]
        lanes = int(np.prod(batch, dtype=np.int64))
        Gt = G * act[:, None] * free[None, :]
        args = [_flat(a, k_, lanes) for a, k_ in ((Gt, 2), (L, 2), (inv, 1), (u, 1), (act, 1),
                                                    (z, 1))]
        v, u = _where_needed(correct, jnp.any(args[4] > 0, axis=0), args,
                             (_flat(v, 1, lanes), args[3]))
        v, u = v.reshape(z.shape), u.reshape(x.shape)
    resid = xbar - _matvec(P, u) - (_rmatvec(G, v) if m else 0.0)
    cbar = -u
    Pbar = -0.5 * (u[:, None] * x[None, :] + x[:, None] * u[None, :])
    Gbar = -(z[:, None] * u[None, :] + v[:, None] * x[None, :])
    return (_to_leading(Pbar, 2), _to_leading(cbar, 1), _to_leading(Gbar, 2),
            _to_leading(v, 1), _to_leading(jnp.where(act_l, resid, 0.0), 1),
            _to_leading(jnp.where(act_u, resid, 0.0), 1))


_qp.defvjp(_qp_fwd, _qp_bwd)


def solve_qp_kernel(P, c, G, h, lower, upper, iterations=ITERATIONS, penalty=PENALTY):
    """The solver for callers inside `jit` (the safety layer): arrays P (..., n, n), c
    (..., n), G (..., m, n), h (..., m), lower, upper (..., n) (+-inf: absent), broadcast
    here to one batch shape and dtype. Returns (x, z, z_lower, z_upper, e); x carries the
    implicit gradients to every input, the multipliers and elastic violations e none."""
    dtype = _checks.float_dtype(P, c, G, h, lower, upper)
    n, m = c.shape[-1], h.shape[-1]
    shape = jnp.broadcast_shapes(P.shape[:-2], c.shape[:-1], G.shape[:-2], h.shape[:-1],
                                 lower.shape[:-1], upper.shape[:-1])
    b = lambda v, tail: jnp.broadcast_to(jnp.asarray(v, dtype), (*shape, *tail))  # noqa: E731
    x, z, zl, zu, e = _qp(b(P, (n, n)), b(c, (n,)), b(G, (m, n)), b(h, (m,)),
                          b(lower, (n,)), b(upper, (n,)), int(iterations), float(penalty))
    sg = jax.lax.stop_gradient
    return x, sg(z), sg(zl), sg(zu), sg(e)


def _tolerance(dtype):
    return float(np.sqrt(jnp.finfo(dtype).eps)) * 10.0


@partial(jax.jit, static_argnames=("iterations", "penalty"))
def _solve_stacked(P, c, G, h, lower, upper, iterations, penalty):
    x, z, zl, zu, _ = solve_qp_kernel(P, c, G, h, lower, upper, iterations, penalty)
    if h.shape[-1]:
        sg = jax.lax.stop_gradient
        viol = jnp.maximum(jnp.max(jnp.einsum("...mn,...n->...m", sg(G), sg(x)) - h,
                                   axis=-1), 0.0)
        hs = jnp.max(jnp.abs(h), axis=-1)
    else:
        viol = hs = jnp.zeros(x.shape[:-1], x.dtype)
    relaxed = viol > _tolerance(x.dtype) * (1.0 + hs)
    return QPSolution(x, z, zl, zu, relaxed, jax.lax.stop_gradient(viol))


def solve_qp(P, c, G=None, h=None, lower=None, upper=None, *, iterations: int = ITERATIONS,
             penalty: float = PENALTY) -> QPSolution:
    """Solve a batch of small dense QPs (module docstring for the method and its limits).

        minimise 1/2 x^T P x + c^T x   s.t.   G x <= h,   lower <= x <= upper

    Args:
        P: (..., n, n) symmetric positive definite (symmetrised).
        c: (..., n).
        G: (..., m, n), or None (with h: bounds only).
        h: (..., m), or None (with G).
        lower: (..., n) lower bounds, -inf or None for none; lower <= upper.
        upper: (..., n) upper bounds, +inf or None for none.
        iterations: interior-point iterations (static; 16 reach ~1e-10 in float64 on the
            tests' problems).
        penalty: the elastic relaxation's L1 weight (static), relative to the objective
            normalised by its largest curvature max_j P_jj: exact while every multiplier
            stays below penalty * max_j P_jj.

    Returns:
        QPSolution. `x` is differentiable w.r.t. P, c, G, h, lower, upper (implicit).
    """
    dtype = _checks.float_dtype(*(_checks.as_array(k, v) for k, v in
                                  dict(P=P, c=c, G=G, h=h, lower=lower, upper=upper).items()
                                  if v is not None))
    P = _checks.check_finite("P", _checks.as_float_array("P", P, dtype))
    c = _checks.check_finite("c", _checks.as_float_array("c", c, dtype))
    n = c.shape[-1] if c.ndim else 0
    if n == 0:
        raise ValueError(f"c: expected shape (..., n) with n >= 1, got {tuple(c.shape)}")
    if P.ndim < 2 or P.shape[-2:] != (n, n):
        raise ValueError(f"P: expected shape (..., {n}, {n}), got {tuple(P.shape)}")
    if (G is None) != (h is None):
        raise ValueError("G, h: give both or neither")
    if G is None:
        G = jnp.zeros((0, n), dtype)
        h = jnp.zeros((0,), dtype)
    G = _checks.check_finite("G", _checks.as_float_array("G", G, dtype))
    h = _checks.check_finite("h", _checks.as_float_array("h", h, dtype))
    if G.ndim < 2 or G.shape[-1] != n:
        raise ValueError(f"G: expected shape (..., m, {n}), got {tuple(G.shape)}")
    if h.ndim < 1 or h.shape[-1] != G.shape[-2]:
        raise ValueError(f"h: expected shape (..., {G.shape[-2]}), got {tuple(h.shape)}")
    bounds = []
    for name, v, fill in (("lower", lower, -np.inf), ("upper", upper, np.inf)):
        v = jnp.full((n,), fill, dtype) if v is None else _checks.as_float_array(name, v, dtype)
        _checks.check_last_axis(name, v, n)
        if _checks.is_concrete(v) and bool(np.any(np.isnan(np.asarray(v)))):
            raise ValueError(f"{name}: values must not be NaN")
        bounds.append(v)
    lower, upper = bounds
    if (_checks.is_concrete(lower) and _checks.is_concrete(upper)
            and bool(np.any(np.asarray(lower) > np.asarray(upper)))):
        raise ValueError("lower, upper: lower must be <= upper")
    if iterations < 1:
        raise ValueError(f"iterations: must be >= 1, got {iterations}")
    if not penalty > 0:
        raise ValueError(f"penalty: must be > 0, got {penalty}")
    return _solve_stacked(P, c, G, h, lower, upper, int(iterations), float(penalty))
