"""Kinematic chains: forward kinematics and geometric Jacobians of any URDF-style chain.

A `Chain` is a tree of frames (serial chains are the common case). Frame 0 is the root (the base
link); every other frame f hangs off `parents[f]` through one joint whose fixed origin
transform `origins[f]` (parent -> frame at q = 0) is followed by the joint motion about/along
the unit `axes[f]`, expressed in the frame itself (URDF conventions). Units: metres, radians.

Speed notes (XLA on CPU; benchmarks/fk.py measures them). XLA fuses producers into every
consumer, duplicating them: a chain written as one unrolled elementwise expression recomputes
the chain's prefix for every output entry (and takes ~15 s to compile), a chain of 4x4 matmuls
becomes many small batched dots. So `chain_fk`
- computes sin/cos once per joint, with a polynomial in float32 (XLA's float32 sin/cos cost
  ~10 ns an element on CPU, `_sincos` ~0.5 ns, within 1.2e-7 of the true value);
- writes each joint's local transform as A0 + cos(q) Ac + sin(q) As + d Ad with per-frame
  constant 4x4 matrices (Rodrigues' formula pre-multiplied by the origin), one uniform step
  for revolute, continuous, prismatic and fixed joints about any axis;
- loops over the frames (`fori_loop`), reading the parent's pose from the output buffer and
  writing the frame's pose into its slot: the loop boundary materialises each frame once, the
  products are broadcast multiply-adds over (..., 4, 4) arrays (vectorised, no dot kernels),
  and the output is written in place rather than stacked. Trees need no special case: the
  parent is read by index. Latency for one configuration is ~2 kernels per frame.
The controller's component form of a serial chain scans over the frames on (...) components
instead (`_fk_components`).
"""

from __future__ import annotations

import collections
import dataclasses
import weakref
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxdmp import _checks
from jaxdmp._fusion import materialize

__all__ = [
    "JOINT_TYPES",
    "Chain",
    "forward_kinematics",
    "jacobian",
]

JOINT_TYPES = ("fixed", "revolute", "continuous", "prismatic")
"""The URDF joint types a Chain supports."""
_ROTARY = ("revolute", "continuous")


def _static():
    return dataclasses.field(metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Chain:
    """A kinematic tree of frames, root first.

    Data (arrays, per frame F or per movable joint dof):
        origins: (F, 4, 4) parent -> frame transform at q = 0 (identity for the root).
        axes: (F, 3) unit joint axis in the frame's own coordinates (zero for fixed frames).
        lower, upper: (dof,) position limits, rad or m; -inf / +inf where `limited` is False.
        limited: (dof,) bool, False for continuous joints and joints without limits.
        velocity: (dof,) velocity limits, rad/s or m/s (inf where the URDF gives none).

    Static (hashable tuples; part of the compiled code):
        frame_names: (F,) link names, root first.
        joint_names: (dof,) movable joint names, in the order of q.
        joint_types: (F,) type of the joint that attaches each frame ('fixed' for the root):
            one of 'fixed', 'revolute', 'continuous', 'prismatic'.
        parents: (F,) parent frame index, -1 for the root; parents[f] < f.
        q_index: (F,) index into q of the frame's joint, -1 for fixed frames.
    """

    origins: jax.Array
    axes: jax.Array
    lower: jax.Array
    upper: jax.Array
    limited: jax.Array
    velocity: jax.Array
    frame_names: tuple[str, ...] = _static()
    joint_names: tuple[str, ...] = _static()
    joint_types: tuple[str, ...] = _static()
    parents: tuple[int, ...] = _static()
    q_index: tuple[int, ...] = _static()

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def n_frames(self) -> int:
        return len(self.frame_names)

    @property
    def is_serial(self) -> bool:
        """True when every frame's parent is the frame before it (a chain, not a tree)."""
        return all(p == f - 1 for f, p in enumerate(self.parents))

    def frame_index(self, frame) -> int:
        """Index of a frame given by name or index; ValueError listing valid names if unknown."""
        if isinstance(frame, str):
            if frame not in self.frame_names:
                raise ValueError(f"unknown frame {frame!r}; valid frames: "
                                 f"{', '.join(self.frame_names)}")
            return self.frame_names.index(frame)
        if isinstance(frame, bool) or not isinstance(frame, int | np.integer):
            raise TypeError(f"frame: expected a frame name or index, got {type(frame).__name__}")
        f = int(frame)
        if not -self.n_frames <= f < self.n_frames:
            raise ValueError(f"frame index {f} out of range for {self.n_frames} frames "
                             f"({', '.join(self.frame_names)})")
        return f % self.n_frames

    def ancestors(self, frame) -> tuple[int, ...]:
        """Frame indices from the root down to `frame` (inclusive)."""
        f = self.frame_index(frame)
        path = []
        while f >= 0:
            path.append(f)
            f = self.parents[f]
        return tuple(reversed(path))

    @classmethod
    def create(cls, frame_names: Sequence[str], parents: Sequence[int],
               joint_types: Sequence[str], origins, axes, joint_names: Sequence[str] | None = None,
               lower=None, upper=None, velocity=None) -> Chain:
        """Builds and validates a Chain.

        Args:
            frame_names: F unique names, root first.
            parents: F parent indices, -1 for the root (only frame 0), else < own index.
            joint_types: F joint types (the root's must be 'fixed').
            origins: (F, 4, 4) parent -> frame transforms at q = 0.
            axes: (F, 3) joint axes in the frame (normalised here; ignored for fixed frames).
            joint_names: dof names of the movable joints in frame order (default: frame names).
            lower: (dof,) lower position limits; NaN or -inf means unlimited. Continuous
                joints are always unlimited. Default: unlimited.
            upper: (dof,) upper position limits, as `lower`.
            velocity: (dof,) velocity limits (default inf).
        """
        frame_names = tuple(str(n) for n in frame_names)
        parents = tuple(int(p) for p in parents)
        joint_types = tuple(str(t) for t in joint_types)
        n = len(frame_names)
        if n == 0:
            raise ValueError("a chain needs at least one frame")
        if len(set(frame_names)) != n:
            raise ValueError(f"frame names must be unique: {frame_names}")
        if len(parents) != n or len(joint_types) != n:
            raise ValueError("frame_names, parents and joint_types must have the same length")
        if parents[0] != -1 or any(not 0 <= p < f for f, p in enumerate(parents) if f > 0):
            raise ValueError(f"parents must be -1 for frame 0 and index an earlier frame "
                             f"otherwise, got {parents}")
        bad = [t for t in joint_types if t not in JOINT_TYPES]
        if bad:
            raise ValueError(f"unsupported joint type(s) {bad}; supported: {JOINT_TYPES}")
        if joint_types[0] != "fixed":
            raise ValueError("the root frame's joint type must be 'fixed'")
        movable = [f for f, t in enumerate(joint_types) if t != "fixed"]
        q_index = tuple(movable.index(f) if f in movable else -1 for f in range(n))
        dof = len(movable)
        joint_names = (tuple(frame_names[f] for f in movable) if joint_names is None
                       else tuple(str(j) for j in joint_names))
        if len(joint_names) != dof:
            raise ValueError(f"expected {dof} joint names, got {len(joint_names)}")

        origins = np.asarray(origins, dtype=np.float64)
        axes = np.asarray(axes, dtype=np.float64)
        if origins.shape != (n, 4, 4) or axes.shape != (n, 3):
            raise ValueError(f"origins must be ({n}, 4, 4) and axes ({n}, 3), got "
                             f"{origins.shape} and {axes.shape}")
        for f in range(n):
            for what, v in (("origin", origins[f]), ("axis", axes[f])):
                if not np.all(np.isfinite(v)):
                    joint = "the root frame" if f == 0 else f"the joint of frame " \
                        f"{frame_names[f]!r}"
                    raise ValueError(f"origins, axes: {what} of {joint} must be finite, got "
                                     f"{v.tolist()}")
        norms = np.linalg.norm(axes, axis=-1)
        for f in movable:
            if norms[f] < 1e-12:
                raise ValueError(f"joint of frame {frame_names[f]!r} has a zero axis")
        axes = np.where((norms > 1e-12)[:, None], axes / np.maximum(norms, 1e-300)[:, None], 0.0)
        axes[[f for f in range(n) if f not in movable]] = 0.0

        def per_joint(x, fill):
            x = np.full(dof, fill, np.float64) if x is None else np.asarray(x, np.float64)
            if x.shape != (dof,):
                raise ValueError(f"limits must have shape ({dof},), got {x.shape}")
            return x

        lo, hi = per_joint(lower, -np.inf), per_joint(upper, np.inf)
        vel = per_joint(velocity, np.inf)
        continuous = np.array([joint_types[f] == "continuous" for f in movable], bool)
        limited = np.isfinite(lo) & np.isfinite(hi) & ~continuous
        if np.any(lo[limited] > hi[limited]):
            raise ValueError(f"lower limits exceed upper limits: {lo} > {hi}")
        lo = np.where(limited, lo, -np.inf)
        hi = np.where(limited, hi, np.inf)
        vel = np.where(np.isnan(vel), np.inf, vel)
        # NumPy arrays (of JAX's default precision): building a model starts no JAX backend,
        # so `jaxdmp.synchronous_dispatch()` may still follow it.
        return cls(
            origins=host_constant(origins), axes=host_constant(axes), lower=host_constant(lo),
            upper=host_constant(hi),
            limited=host_constant(limited), velocity=host_constant(vel),
            frame_names=frame_names, joint_names=joint_names, joint_types=joint_types,
            parents=parents, q_index=q_index,
        )


# ------------------------------------------------------------------ sin/cos (float32, fast)


def _turn_table() -> np.ndarray:
    """(4, 256) float32: for each biased float32 exponent b, frac(2^(b - 150) / (2 pi)) in
    turns, truncated to 48 bits and split into four 12-bit integers n_1..n_4 (the fraction is
    sum_i n_i 2^(-12 i)). 1 / (2 pi) from Machin's formula in 400-bit integer arithmetic."""
    bits = 400
    one = 1 << bits

    def atan_inv(k):  # atan(1 / k) * 2^bits
        total, term, n, sign = 0, one // k, 1, 1
        while term:
            total += sign * (term // n)
            term //= k * k
            n += 2
            sign = -sign
        return total

    two_pi = 2 * (16 * atan_inv(5) - 4 * atan_inv(239))  # 2 pi * 2^bits
    inv = (one << bits) // two_pi  # 2^bits / (2 pi)
    out = np.zeros((4, 256), np.float32)
    for b in range(256):
        frac = (inv << b) % (1 << (bits + 150))  # frac(2^(b - 150) / (2 pi)) * 2^(bits + 150)
        top = frac >> (bits + 150 - 48)
        for i in range(4):
            out[i, b] = (top >> (36 - 12 * i)) & 0xFFF
    return out


_TURNS = _turn_table()
_LARGE_ANGLE = 8192.0  # rad: below, Cody-Waite's products are exact (|j| < 2^13)


def _reduce_large(x):
    """float32 x -> x - 2 pi round(x / 2 pi) in [-pi, pi], exact to ~1e-6 rad for every
    finite x (Payne-Hanek): x = M 2^(b - 150) with a 24-bit integer M, and the fraction of
    x / (2 pi) = M frac(2^(b - 150) / (2 pi)) is a sum of exact products of 12-bit halves of M
    with the 12-bit pieces of a per-exponent table (the table's integer turns drop out)."""
    f32 = np.float32
    bits = jax.lax.bitcast_convert_type(jnp.abs(x), jnp.int32)
    b = bits >> 23
    m = (bits & 0x7FFFFF) | 0x800000
    mh = (m >> 12).astype(jnp.float32)
    ml = (m & 0xFFF).astype(jnp.float32)
    rows = jnp.asarray(_TURNS.T)[b]  # one gather of (..., 4): each gather is a kernel
    n1, n2, n3, n4 = (rows[..., i] for i in range(4))
    wrap = lambda v: v - jnp.round(v)  # noqa: E731  (exact for these products)
    coarse = wrap(wrap(ml * n1 * f32(2.0**-12)) + wrap(mh * n2 * f32(2.0**-12)))
    fine = wrap(ml * n2 * f32(2.0**-24)) + wrap(mh * n3 * f32(2.0**-24))
    tiny = (ml * n3 + mh * n4) * f32(2.0**-36)
    turns = wrap(coarse + (fine + tiny))
    return jnp.where(x < 0, -turns, turns) * f32(2 * np.pi)


@jax.custom_jvp
def _sincos_poly(x):
    """sin and cos of float32 x by Cody-Waite reduction to [-pi/4, pi/4] and Cephes' minimax
    polynomials. Absolute error < 1e-7 for |x| < 8192; larger angles are first reduced to
    [-pi, pi] exactly (`_reduce_large`, within ~1e-6 rad of the float64 reduction), so that
    every finite float32 angle gives sin^2 + cos^2 = 1 (orthonormal poses). The derivative
    rule is the plain (c dx, -s dx): the reduction has derivative 1."""
    f32 = np.float32
    # Select, not lax.cond: a cond here added ~20% to an arm rollout gradient's compile
    # time (95 s vs 77 s, 30 steps, same machine minutes apart).
    x = jnp.where(jnp.abs(x) < f32(_LARGE_ANGLE), x, _reduce_large(x))
    j = jnp.round(x * f32(2 / np.pi))
    r = x - j * f32(1.5703125)  # pi/2 split in three parts: exact products for |j| < 2^13
    r = r - j * f32(4.837512969970703125e-4)
    r = r - j * f32(7.549789948768648e-8)
    r2 = r * r
    s = r + r * r2 * (f32(-1.6666654611e-1) + r2 * (f32(8.3321608736e-3)
                                                   + r2 * f32(-1.9515295891e-4)))
    c = 1 - f32(0.5) * r2 + r2 * r2 * (f32(4.166664568298827e-2) + r2 * (
        f32(-1.388731625493765e-3) + r2 * f32(2.443315711809948e-5)))
    n = j.astype(jnp.int32) & 3
    odd = (n & 1) == 1
    sa, ca = jnp.where(odd, c, s), jnp.where(odd, s, c)
    return jnp.where(n >= 2, -sa, sa), jnp.where((n == 1) | (n == 2), -ca, ca)


@_sincos_poly.defjvp
def _sincos_poly_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos_poly(x)
    return (s, c), (c * dx, -s * dx)


def _sincos(x):
    """(sin x, cos x); the polynomial for float32, XLA's (exact) functions otherwise."""
    if x.dtype == jnp.float32:
        return _sincos_poly(x)
    return jnp.sin(x), jnp.cos(x)


# --------------------------------------------------------------------- kernels (pure, jit)


def _motion_coefficients(chain: Chain, dtype):
    """Per-frame constants (F, 4, 4) each: the frame's pose relative to its parent is
    A0 + cos(th) Ac + sin(th) As + d Ad for a joint angle th (rotary) or displacement d
    (prismatic); fixed frames have th = d = 0.

    With Ro, u the origin rotation and offset and k the unit axis, Rodrigues' formula
    Rot(k, th) = k k^T + cos th (I - k k^T) + sin th [k]x gives the rotation block
    Ro k k^T + cos th Ro (I - k k^T) + sin th Ro [k]x, and the translation is u + d Ro k.

    Computed with NumPy when the chain's arrays are concrete (the usual case: a chain closed
    over or passed to a jitted function is a constant), so that they enter the compiled code
    as literals: XLA does not fold this arithmetic itself, and each of its ~12 small kernels
    costs ~0.5 us a call at one configuration.
    """
    concrete = _checks.is_concrete(chain.origins) and _checks.is_concrete(chain.axes)
    xp = np if concrete else jnp
    ro = xp.asarray(chain.origins)[:, :3, :3].astype(dtype)
    u = xp.asarray(chain.origins)[:, :3, 3].astype(dtype)
    k = xp.asarray(chain.axes).astype(dtype)
    rotary = np.asarray([t in _ROTARY for t in chain.joint_types])[:, None, None]
    kk = k[:, :, None] * k[:, None, :]
    zero = xp.zeros_like(k[:, 0])
    kx = xp.stack([zero, -k[:, 2], k[:, 1], k[:, 2], zero, -k[:, 0], -k[:, 1], k[:, 0], zero],
                  axis=-1).reshape(-1, 3, 3)
    # Tiny 3x3 products written out (einsum would become separate dot kernels).
    mm = lambda a, b: (a[:, :, :, None] * b[:, None, :, :]).sum(axis=2)  # noqa: E731
    eye = np.eye(3, dtype=dtype)
    rot0 = xp.where(rotary, mm(ro, kk), 0)
    rotc = xp.where(rotary, mm(ro, eye - kk), ro)
    rots = xp.where(rotary, mm(ro, kx), 0)
    w = (ro * k[:, None, :]).sum(axis=-1)
    n = chain.n_frames
    col = lambda r, t: xp.concatenate([r, t[:, :, None]], axis=-1)  # noqa: E731
    row = lambda top, last: xp.concatenate([top, xp.broadcast_to(  # noqa: E731
        xp.asarray(last, dtype), (n, 1, 4))], axis=1)
    zeros3 = xp.zeros_like(u)
    out = (row(col(rot0, u), [0, 0, 0, 1]), row(col(rotc, zeros3), [0, 0, 0, 0]),
           row(col(rots, zeros3), [0, 0, 0, 0]), row(col(xp.zeros_like(ro), w), [0, 0, 0, 0]))
    return tuple(jnp.asarray(x, dtype) for x in out)


def _joint_values(chain: Chain, q):
    """cos, sin of each frame's joint angle and its prismatic displacement, each (F, ...),
    from q (..., dof). Fixed frames get (1, 0, 0)."""
    qt = jnp.moveaxis(q, -1, 0)
    zero = jnp.zeros(q.shape[:-1], q.dtype)
    angles = [qt[chain.q_index[f]] if t in _ROTARY else zero
              for f, t in enumerate(chain.joint_types)]
    disp = [qt[chain.q_index[f]] if t == "prismatic" else zero
            for f, t in enumerate(chain.joint_types)]
    s, c = _sincos(jnp.stack(angles))
    return c, s, jnp.stack(disp)


def chain_fk(chain: Chain, q, base, out=None, components: bool = False, unroll: bool = False):
    """q (..., dof), base None or (..., 4, 4) -> (..., F, 4, 4) world poses.

    `components` (static): return the poses' top three rows as nested lists [f][row][col]
    of (...) arrays instead (see `_pose_components`), with derivatives on the components.

    `out`, an array of the result's shape and dtype or None, is the buffer the loop writes
    into (every slot is written before it is read, so its values do not matter): donated by
    the caller, XLA reuses its memory for the result instead of allocating a fresh one
    (stacked results only: with `components` it is not written).

    `unroll` (static, with `components`): the serial chain's scan unrolled in the forward
    pass (one configuration is launch-bound: the loop ran ~30 kernels a frame).

    Derivatives come from the joint twists (`_fk_jvp`), not from differentiating the loop:
    reverse mode through the loop carried the whole pose buffer through every iteration and
    cost ~70x the forward pass (1024 configurations: 21 ms against 0.3 ms); through the twists
    it is a few element-wise passes. Derivatives with respect to the chain's own arrays
    (origins, axes: model constants) are refused with NotImplementedError.
    """

    # Concrete model arrays are closed over (constants: XLA folds them); traced ones (a chain
    # passed into a jitted function) must be arguments, since a custom_jvp rule must not
    # close over tracers.
    closed = _checks.is_concrete(chain.origins) and _checks.is_concrete(chain.axes)
    model = () if closed else (chain.origins, chain.axes)

    def with_model(m):
        return chain if closed else dataclasses.replace(chain, origins=m[0], axes=m[1])

    @jax.custom_jvp
    def fk(q, base, out, m):
        if components:
            return _fk_components(with_model(m), q, base, unroll)
        return _fk_loop(with_model(m), q, base, out)

    def rule(primals, tangents):
        if not all(isinstance(t, jax.custom_derivatives.SymbolicZero) for t in tangents[3]):
            raise NotImplementedError("forward_kinematics: derivatives with respect to the "
                                      "chain's origins or axes are not supported")
        return _fk_jvp(with_model(primals[3]), primals[:3], tangents[:3], components)

    fk.defjvp(rule, symbolic_zeros=True)
    return fk(q, base, out, model)


def _fk_jvp(chain: Chain, primals, tangents, components: bool = False):
    """JVP of the FK: joint j (world axis z through o, from its frame's pose) moves every
    frame below it by the twist dq_j [[z]x, o x z; 0, 0] (rotary) or [[0, z]; 0, 0]
    (prismatic): dT_f = Omega_f T_f with Omega_f the sum of the twists of the joints above f.
    A tangent of the base pose B adds dB P_f, with P_f the poses relative to the base.
    `components`: primals and tangents as `_pose_components` lists (see `chain_fk`)."""
    q, base, out = primals
    dq, dbase, _ = tangents
    zero = jax.custom_derivatives.SymbolicZero
    moving_base = base is not None and not isinstance(dbase, zero)
    if components and moving_base:  # the stacked rule, then split
        poses, d_poses = _fk_jvp(chain, primals, tangents)
        return _pose_components(poses), _pose_components(d_poses)
    if moving_base:
        rel = _fk_loop(chain, q, None, out)
        poses = sum(base[..., None, :, m, None] * rel[..., None, m, :] for m in range(4))
        comps = _pose_components(poses)
    elif components:
        rel, poses, comps = None, None, _fk_components(chain, q, base)
    else:
        rel, poses = None, _fk_loop(chain, q, base, out)
        comps = _pose_components(poses)
    dtype = comps[0][0][0].dtype
    d_comps = [[[jnp.zeros_like(v) for v in row] for row in frame] for frame in comps]
    d_poses = None if components else jnp.zeros_like(poses)
    movable = [f for f in range(chain.n_frames) if chain.q_index[f] >= 0]
    if movable and not isinstance(dq, zero):
        # On (...)-shaped components throughout: a broadcast of dq_j (or of a twist's
        # components) over an axis would transpose, in reverse mode, to a reduce over that
        # axis, and XLA:CPU runs small reduces as slow library calls (~2 ms a step at 1024
        # arms); products of components transpose to fused multiply-adds.
        dq = jnp.broadcast_to(dq, (*comps[0][0][0].shape, chain.dof))
        axes = concrete_or_array(chain.axes, dtype)
        p = lambda f, r, c: comps[f][r][c]  # noqa: E731
        w, u = [], []  # per joint: angular and linear parts of dq_j times its twist
        for f in movable:
            # Computed once, for its products with the twist (gradient -5% when added; within
            # the noise once the step ran on columns).
            dqj = materialize(dq[..., chain.q_index[f]], like=comps[f][0][3])
            z = [linear_combination([p(f, i, k) for k in range(3)], axes[f])
                 for i in range(3)]
            if chain.joint_types[f] in _ROTARY:
                o = [p(f, i, 3) for i in range(3)]
                w.append([dqj * z[i] for i in range(3)])
                u.append([dqj * (o[(i + 1) % 3] * z[(i + 2) % 3] - o[(i + 2) % 3] * z[(i + 1) % 3])
                          for i in range(3)])
            else:
                w.append(None)
                u.append([dqj * z[i] for i in range(3)])
        moved = _ancestor_mask(chain, range(chain.n_frames))  # (F, dof)
        for f in range(chain.n_frames):
            joints = [i for i, g in enumerate(movable) if moved[f, chain.q_index[g]]]
            ws = [w[i] for i in joints if w[i] is not None]
            us = [u[i] for i in joints]
            if not us:
                continue
            uf = [sum(v[i] for v in us) for i in range(3)]
            wf = [sum(v[i] for v in ws) for i in range(3)] if ws else None
            for i in range(3):  # row i of Omega_f T_f: (w x column) for each column, + u
                for c in range(4):
                    e = (wf[(i + 1) % 3] * p(f, (i + 2) % 3, c)
                         - wf[(i + 2) % 3] * p(f, (i + 1) % 3, c)) if wf else None
                    if c == 3:
                        e = uf[i] if e is None else e + uf[i]
                    if e is not None:
                        d_comps[f][i][c] = e
    if components:
        return comps, d_comps
    if movable and not isinstance(dq, zero):
        twist = jnp.stack([jnp.stack([jnp.stack(row, axis=-1) for row in frame], axis=-2)
                           for frame in d_comps], axis=-3)  # (..., F, 3, 4)
        d_poses = jnp.concatenate([twist, jnp.zeros_like(poses[..., 3:, :])], axis=-2)
    if rel is not None:
        d_poses = d_poses + sum(dbase[..., None, :, m, None] * rel[..., None, m, :]
                                for m in range(4))
    return poses, d_poses


def host_constant(x):
    """A concrete model constant as a NumPy array of JAX's default precision (float32 unless
    x64 is enabled, as `jnp.asarray` would make it), without starting a JAX backend."""
    x = np.asarray(x)
    return x.astype(jax.dtypes.canonicalize_dtype(x.dtype), copy=False)


def concrete_or_array(x, dtype=None):
    """x as a NumPy array when concrete (its arithmetic then folds at trace time, and
    `linear_combination` can skip its zeros), else as the traced array."""
    if _checks.is_concrete(x):
        return np.asarray(x) if dtype is None else np.asarray(x, dtype)
    return x if dtype is None else jnp.asarray(x, dtype)


def linear_combination(values, coeffs):
    """sum_k values[k] * coeffs[k] for arrays and scalar coefficients. Concrete zero
    coefficients are skipped and unit ones not multiplied: XLA does not fold x * 0 (the
    Gen3's joint axes are all z, so two of every three terms vanish)."""
    out = None
    for v, c in zip(values, coeffs):
        if isinstance(c, (int, float, np.number)):
            if c == 0:
                continue
            term = v if c == 1 else v * c
        else:
            term = v * c
        out = term if out is None else out + term
    return jnp.zeros_like(values[0]) if out is None else out


def _pose_components(poses):
    """(..., F, 4, 4) poses -> nested lists [f][row][col], rows 0-2 (the last row is
    constant), of (...) arrays.

    The controller works on these: each slice of a stacked array that reverse mode
    differentiates becomes, in the backward pass, a pad of the cotangent to the whole array,
    and XLA:CPU sums dozens of such pads in one kernel that reads every one of them per
    element (a fifth of a controller step's gradient). Cotangents of components are summed
    by fused adds instead."""
    return [[[poses[..., f, r, c] for c in range(4)] for r in range(3)]
            for f in range(poses.shape[-3])]


def _fk_components(chain: Chain, q, base, unroll: bool = False):
    """The forward pass of `chain_fk(..., components=True)`: `_pose_components` lists.

    A serial chain is one `lax.scan` over its frames whose carry is the parent's 12 pose
    components, (...) arrays; each component comes out as an (F, ...) array whose frame
    slices are contiguous. Reading them from `_fk_loop`'s (..., F, 4, 4) buffer instead cost
    a strided slice per component and the buffer's dynamic slice and update per frame (arm
    rollout forward, one device: -5-8% with the scan; its gradient unchanged). The loop
    boundary still materialises each frame once; `unroll` writes the frames out and
    materialises each the same way (else XLA would recompute the prefix per use). Trees use
    `_fk_loop` (a parent is read by index)."""
    if not chain.is_serial:
        return _pose_components(_fk_loop(chain, q, base))
    dtype = q.dtype
    batch = jnp.broadcast_shapes(q.shape[:-1], () if base is None else base.shape[:-2])
    q = jnp.broadcast_to(q, (*batch, chain.dof))
    coeffs = _motion_coefficients(chain, dtype)  # 4 x (F, 4, 4)
    prismatic = "prismatic" in chain.joint_types  # else skip the (all-zero) displacements
    c, s, d = _joint_values(chain, q)  # (F, ...)
    if base is None:
        root = [[jnp.full(batch, float(r == k), dtype) for k in range(4)] for r in range(3)]
    else:
        root = [[jnp.broadcast_to(base[..., r, k], batch) for k in range(4)] for r in range(3)]

    def body(parent, xs):
        cf, sf, df, (a0, ac, a_s, ad) = xs
        # Rows 0-2 of the local transform (row 3 is 0 0 0 1 for every frame).
        local = [[a0[m, k] + cf * ac[m, k] + sf * a_s[m, k] + (df * ad[m, k] if prismatic
                                                                else 0.0)
                  for k in range(4)] for m in range(3)]
        pose = [[sum(parent[r][m] * local[m][k] for m in range(3))
                 + (parent[r][3] if k == 3 else 0.0) for k in range(4)] for r in range(3)]
        return pose, pose

    # 12 outputs, not one stacked (12, ...) array: XLA:CPU emits the 12 products as
    # separate kernels either way, and the stack adds an unfused concatenate per frame.
    if unroll:
        # Each frame's components materialised (the scan's boundary did that): without,
        # XLA fuses the chain's prefix into every consumer (a safe step compiled in 13.8 s
        # instead of 8.4; the push's step ran 150 us instead of 137, one Gen3, float32).
        out, parent = [], root
        for f in range(chain.n_frames):
            parent = [[materialize(v) for v in row] for row in body(parent, (
                c[f], s[f], d[f], tuple(a[f] for a in coeffs)))[0]]
            out.append(parent)
        return out
    _, poses = jax.lax.scan(body, root, (c, s, d, coeffs))  # [r][k] of (F, ...)
    return [[[poses[r][k][f] for k in range(4)] for r in range(3)]
            for f in range(chain.n_frames)]


def _fk_loop(chain: Chain, q, base, out=None):
    """The forward pass of `chain_fk`. One loop iteration per frame: read the parent's pose from
    the output buffer, multiply by the frame's local transform (built inline from cos/sin and
    the per-frame constants, as broadcast multiply-adds over 4x4 matrices: XLA vectorises
    these well), write it into the frame's slot. The loop boundary makes each frame's pose a
    materialised array.
    """
    dtype = q.dtype
    batch = jnp.broadcast_shapes(q.shape[:-1], () if base is None else base.shape[:-2])
    q = jnp.broadcast_to(q, (*batch, chain.dof))
    a0, ac, a_s, ad = _motion_coefficients(chain, dtype)
    c, s, d = _joint_values(chain, q)  # (F, ...)

    prismatic = "prismatic" in chain.joint_types  # else skip the (all-zero) displacements

    def pose(parent, f):
        cf, sf = c[f][..., None], s[f][..., None]
        rows = []  # rows of the local transform, (..., 1, 4)
        for m in range(4):
            row = a0[f, m] + cf * ac[f, m] + sf * a_s[f, m]
            if prismatic:
                row = row + d[f][..., None] * ad[f, m]
            rows.append(row[..., None, :])
        return sum(parent[..., :, m:m + 1] * rows[m] for m in range(4))

    root = jnp.broadcast_to(jnp.eye(4, dtype=dtype) if base is None else base, (*batch, 4, 4))
    if out is None:
        out = jnp.zeros((*batch, chain.n_frames, 4, 4), dtype)
    out = jax.lax.dynamic_update_index_in_dim(out, pose(root, 0), 0, axis=-3)
    if chain.n_frames == 1:
        return out
    parents = jnp.asarray(chain.parents, jnp.int32)

    def body(f, out):
        parent = jax.lax.dynamic_index_in_dim(out, parents[f], axis=-3, keepdims=False)
        return jax.lax.dynamic_update_index_in_dim(out, pose(parent, f), f, axis=-3)

    return jax.lax.fori_loop(1, chain.n_frames, body, out)


def _ancestor_mask(chain: Chain, frames: Sequence[int]) -> np.ndarray:
    """(len(frames), dof) bool: joint j moves frame f (its frame is f or an ancestor of f)."""
    mask = np.zeros((len(frames), chain.dof), bool)
    for i, f in enumerate(frames):
        for a in chain.ancestors(f):
            if chain.q_index[a] >= 0:
                mask[i, chain.q_index[a]] = True
    return mask


def take_static(x, index, axis: int):
    """jnp.take with static indices as slices: a gather's transpose is a scatter-add, the
    slices' transposes are pads that fuse (XLA:CPU)."""
    axis = axis % x.ndim
    index = [int(i) % x.shape[axis] for i in np.asarray(index).reshape(-1)]
    if index and index == list(range(index[0], index[0] + len(index))):
        return jax.lax.slice_in_dim(x, index[0], index[0] + len(index), axis=axis)
    return jnp.stack([jax.lax.index_in_dim(x, i, axis=axis, keepdims=False) for i in index],
                     axis=axis)


def geometric_jacobians(chain: Chain, poses, frames: Sequence[int], points):
    """Geometric Jacobians (..., K, 6, dof) of world points (..., K, 3) fixed on `frames`.

    poses: (..., F, 4, 4) world poses from `chain_fk`. Column j is [z_j x (p - o_j); z_j] for a
    rotary joint, [z_j; 0] for a prismatic one, zero for joints that do not move the frame.
    (The controller takes its point Jacobians as columns: `point_jacobian_columns`.)

    Built point by point on (..., dof) components: the joint axes z_j and origins o_j are
    shared by the K points, and broadcasting them over a K axis would make their cotangents
    reductions over that middle axis in reverse mode (XLA:CPU: ~2 ms each at 1024 arms, the
    largest cost of a controller step's gradient); K explicit terms sum by fused adds.
    """
    movable = np.asarray([f for f in range(chain.n_frames) if chain.q_index[f] >= 0], int)
    dtype = poses.dtype
    points = tuple(points[..., i] for i in range(3))  # (..., K) each
    if movable.size == 0:
        return jnp.zeros((*points[0].shape, 6, 0), dtype)
    axes = concrete_or_array(chain.axes, dtype)  # (F, 3)
    # Written out (no reduce over an axis of 3: XLA:CPU makes that a library call).
    joint_poses = take_static(poses, movable, axis=-3)  # (..., dof, 4, 4)
    z = [sum(joint_poses[..., i, k] * axes[movable, k] for k in range(3)) for i in range(3)]
    origin = [joint_poses[..., i, 3] for i in range(3)]  # (..., dof)
    rotary = np.asarray([chain.joint_types[f] in _ROTARY for f in movable])
    mask = _ancestor_mask(chain, frames)  # (K, dof) static
    # One unstack per component, and each point copied over the joints by stacking: the
    # transposes are a stack and adds. Per-point slices broadcast over the joints would
    # transpose to pads of reduces, which XLA:CPU fuses into the cotangent of every link's
    # endpoints (a reduce loop per element: 13% of the rollout's gradient).
    point = [jax.lax.unstack(points[i], axis=-1) for i in range(3)]
    lead = jnp.broadcast_shapes(point[0][0].shape, origin[0].shape[:-1])
    n_j = int(movable.size)
    copies = lambda v: jnp.stack([jnp.broadcast_to(v, lead)] * n_j, axis=-1)  # noqa: E731
    per_point = []
    for k in range(len(frames)):
        rot, pri = mask[k] & rotary, mask[k] & ~rotary
        lever = [copies(point[i][k]) - origin[i] for i in range(3)]
        rows = []
        for i in range(3):
            row = z[(i + 1) % 3] * lever[(i + 2) % 3] - z[(i + 2) % 3] * lever[(i + 1) % 3]
            row = row * rot.astype(dtype) if not rot.all() else row
            if pri.any():
                row = row + pri.astype(dtype) * z[i]
            rows.append(row)
        rows += [z[i] * rot.astype(dtype) for i in range(3)]
        shape = jnp.broadcast_shapes(*(r.shape for r in rows))
        per_point.append(jnp.stack([jnp.broadcast_to(r, shape) for r in rows], axis=-2))
    shape = jnp.broadcast_shapes(*(x.shape for x in per_point))
    return jnp.stack([jnp.broadcast_to(x, shape) for x in per_point], axis=-3)


def point_jacobian_columns(chain: Chain, comps, frames: Sequence[int], points):
    """The linear rows of `geometric_jacobians` (point Jacobians) as columns of
    component arrays: {dof index j: (row 0, row 1, row 2)}, each (..., K), for the joints
    that move at least one of the K points (the others' columns are zero and left out).

    comps: `_pose_components` (nested lists [f][row][col] of (...)); points: 3-tuple of
    (..., K) on `frames`. With the K points on the minor axis, a controller's products with
    the Jacobians are element-wise: as batched (..., K, 3, dof) matrix products they were
    XLA:CPU's slowest kernels of the arm step (small dots)."""
    axes = concrete_or_array(chain.axes, comps[0][0][0].dtype)
    mask = _ancestor_mask(chain, frames)  # (K, dof) static
    k = len(frames)
    lead = jnp.broadcast_shapes(points[0].shape[:-1], comps[0][0][0].shape)
    # Joint values copied over the K points by stacking (transpose: slices and adds), not
    # broadcast (transpose: a reduce over the minor axis, a slow kernel on XLA:CPU).
    copies = lambda v: jnp.stack([jnp.broadcast_to(v, lead)] * k, axis=-1)  # noqa: E731
    cols = {}
    for f in range(chain.n_frames):
        j = int(chain.q_index[f])
        if j < 0 or not mask[:, j].any():
            continue
        z = [copies(linear_combination(comps[f][i][:3], axes[f])) for i in range(3)]
        if chain.joint_types[f] in _ROTARY:
            lever = [points[i] - copies(comps[f][i][3]) for i in range(3)]
            col = [z[(i + 1) % 3] * lever[(i + 2) % 3] - z[(i + 2) % 3] * lever[(i + 1) % 3]
                   for i in range(3)]
        else:
            col = [jnp.broadcast_to(z[i], jnp.broadcast_shapes(z[i].shape, points[i].shape))
                   for i in range(3)]
        if not mask[:, j].all():
            col = [c * jnp.asarray(mask[:, j], c.dtype) for c in col]
        cols[j] = tuple(col)
    return cols


def _frame_jacobian(chain: Chain, q, frame: int, point, base):
    poses = chain_fk(chain, q, base)
    pose = poses[..., frame, :, :]
    if point is None:
        p = pose[..., :3, 3]
    else:
        p = jnp.sum(pose[..., :3, :3] * point[..., None, :], axis=-1) + pose[..., :3, 3]
    return geometric_jacobians(chain, poses, (frame,), p[..., None, :])[..., 0, :, :]


_fk_jit = jax.jit(chain_fk)
_fk_into_jit = jax.jit(chain_fk, donate_argnums=3)
_jacobian_jit = jax.jit(_frame_jacobian, static_argnums=2)

# Kernels compiled with a model (a Chain, an Arm) as a compile-time constant: XLA then folds
# the per-frame constants (the motion coefficients, gather indices) and the call passes only
# q, which saves ~5-25 us per call for one configuration. Keyed by object identity (fast
# path) and by content (so that equal models built again reuse the compiled code). The cache
# holds the model's arrays, never the model itself.
_BOUND_BY_ID: dict = {}
_BOUND_BY_CONTENT: collections.OrderedDict = collections.OrderedDict()
_BOUND_CONTENT_MAX = 64


def call_bound(kernel, generic, model, *args, static_argnums=(), donate_argnums=()):
    """`generic(model, *args)`, or the same kernel compiled with `model` as a constant when all
    of the model's arrays are concrete (not tracers of a surrounding jit/vmap/grad).

    `static_argnums` and `donate_argnums` index `args` (not counting the model)."""
    key = (id(model), kernel, static_argnums, donate_argnums)
    hit = _BOUND_BY_ID.get(key)
    # The same (frozen) object seen before: its arrays are the same concrete arrays.
    if hit is None or hit[0]() is not model:
        leaves, treedef = jax.tree_util.tree_flatten(model)
        if not all(_checks.is_concrete(x) for x in leaves):
            return generic(model, *args)
        content = (kernel, static_argnums, donate_argnums, treedef,
                   tuple((np.asarray(x).dtype.str, np.shape(x), np.asarray(x).tobytes())
                         for x in leaves))
        fn = _BOUND_BY_CONTENT.get(content)
        if fn is None:
            def bound(*a, _leaves=tuple(leaves), _treedef=treedef):
                return kernel(jax.tree_util.tree_unflatten(_treedef, _leaves), *a)
            fn = jax.jit(bound, static_argnums=static_argnums, donate_argnums=donate_argnums)
            _BOUND_BY_CONTENT[content] = fn
            if len(_BOUND_BY_CONTENT) > _BOUND_CONTENT_MAX:
                _BOUND_BY_CONTENT.popitem(last=False)
        else:
            _BOUND_BY_CONTENT.move_to_end(content)
        ref = weakref.ref(model, lambda _, key=key: _BOUND_BY_ID.pop(key, None))
        hit = _BOUND_BY_ID[key] = (ref, fn)
    return hit[1](*args)


# --------------------------------------------------------------------------- public API


def _check_chain(chain):
    if not isinstance(chain, Chain):
        raise TypeError(f"chain: expected a jaxdmp.kinematics.Chain, got {type(chain).__name__}")


def arrayish(x, name: str = "q"):
    """Python lists and scalars as numpy arrays (so that their dtype can be inferred); a
    TypeError naming `name` for str, None, complex and other non-real input."""
    if isinstance(x, jax.Array | np.ndarray) and x.dtype.kind == "f":
        return x  # the common case, first
    x = _checks.as_array(name, x)
    return np.asarray(x) if isinstance(x, int | float) else x


def fast_float_dtype(*xs):
    """`_checks.float_dtype`, with a fast path for the common case (one canonical float
    dtype): the wrapper's cost matters next to a ~10 us kernel."""
    dtypes = {x.dtype for x in xs}
    if len(dtypes) == 1:
        dt = next(iter(dtypes))
        if dt == np.float32 or (dt == np.float64 and jax.config.jax_enable_x64):
            return dt
    return _checks.float_dtype(*xs)


def as_float(name: str, x, dtype):
    if isinstance(x, jax.Array | np.ndarray) and x.dtype == dtype:
        return x
    return _checks.as_float_array(name, x, dtype)


def _check_finite(name: str, x):
    _checks.check_finite(name, x)


def check_vectors(name: str, x, size: int):
    if x.ndim == 0 or x.shape[-1] != size:
        raise ValueError(f"{name}: last axis must have size {size}, got shape {tuple(x.shape)}")
    _check_finite(name, x)


def check_poses(name: str, x):
    if x.ndim < 2 or x.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected shape (..., 4, 4), got {tuple(x.shape)}")
    _check_finite(name, x)


def prepare(chain: Chain, q, base=None, point=None):
    """Validates (chain, q, base, point) and casts them to one floating dtype (Python side).

    Shapes always, finiteness on concrete values only (safe under jit/vmap/grad). Returns
    (q, base, point) with base/point None when not given. Shared with arm.py.
    """
    _check_chain(chain)
    q = arrayish(q, "q")
    base = None if base is None else arrayish(base, "base")
    point = None if point is None else arrayish(point, "point")
    given = [a for a in (q, base, point) if a is not None]
    dtype = fast_float_dtype(*given)
    q = as_float("q", q, dtype)
    check_vectors("q", q, chain.dof)
    batch = q.shape[:-1]
    if base is not None:
        base = as_float("base", base, dtype)
        check_poses("base", base)
        batch = _checks.broadcast_batch("q and base", batch, base.shape[:-2])
    if point is not None:
        point = as_float("point", point, dtype)
        check_vectors("point", point, 3)
        _checks.broadcast_batch("q, base and point", batch, point.shape[:-1])
    return q, base, point


def forward_kinematics(chain: Chain, q, base=None, out=None) -> jax.Array:
    """World poses of every frame of `chain`.

    Args:
        chain: the kinematic chain.
        q: (..., dof) joint positions, rad (rotary) or m (prismatic), in `chain.joint_names`
            order.
        base: optional (..., 4, 4) world pose of the root frame (default identity); leading
            dimensions broadcast with q's.
        out: optional jax.Array of the result's shape and dtype, donated: its memory is
            reused for the result and the array itself is deleted (JAX buffer donation). For
            loops over large batches, `poses = forward_kinematics(chain, q, out=poses)` skips
            allocating (and faulting in) a fresh output each call: ~10 ms of 30 at N = 1e5
            on the project's CPUs. Ignored (no donation) under a surrounding jit.

    Returns:
        (..., F, 4, 4) homogeneous world <- frame transforms, frames in `chain.frame_names`
        order, in q's floating dtype (float32 stays float32).

    Examples:
        The Gen3 at q = 0 stands straight up: the hand's height is the sum of the URDF's
        joint offsets along the arm, 0.15643 + 0.12838 + 2 x 0.21038 + 0.20843 + 2 x 0.10593
        + 0.061525 = 1.187385 m, and its y the sum of the small side offsets, -0.02485 m. The
        joint frames alternate rpy = +-pi/2 about x, so the hand's rotation is the identity.

        >>> import numpy as np, jaxdmp
        >>> poses = jaxdmp.forward_kinematics(jaxdmp.kinova_gen3_arm().chain, np.zeros(7))
        >>> poses.shape                          # base_link ... end_effector_link
        (9, 4, 4)
        >>> [round(float(v), 3) for v in poses[-1, :3, 3]]
        [0.0, -0.025, 1.187]
        >>> bool(np.allclose(poses[-1, :3, :3], np.eye(3), atol=1e-4))
        True
    """
    q, base, _ = prepare(chain, q, base)
    if out is None:
        return call_bound(chain_fk, _fk_jit, chain, q, base)
    batch = jnp.broadcast_shapes(q.shape[:-1], () if base is None else base.shape[:-2])
    shape = (*batch, chain.n_frames, 4, 4)
    if not isinstance(out, jax.Array) or out.shape != shape or out.dtype != q.dtype:
        raise ValueError(f"out: expected a jax.Array of shape {shape} and dtype {q.dtype}, got "
                         f"{type(out).__name__} {getattr(out, 'shape', None)} "
                         f"{getattr(out, 'dtype', None)}")
    if isinstance(out, jax.core.Tracer):
        return chain_fk(chain, q, base, out)
    return call_bound(chain_fk, _fk_into_jit, chain, q, base, out, donate_argnums=(2,))


def jacobian(chain: Chain, q, frame, point=None, base=None) -> jax.Array:
    """Geometric Jacobian of a frame's origin, or of a point fixed in that frame.

    Args:
        chain: the kinematic chain.
        q: (..., dof) joint positions.
        frame: frame name or index.
        point: optional (..., 3) point in the frame's own coordinates, metres (default: the
            frame origin).
        base: optional (..., 4, 4) world pose of the root frame.

    Returns:
        (..., 6, dof): rows 0-2 map joint velocities to the point's linear velocity (m/s), rows
        3-5 to the frame's angular velocity (rad/s), both in the world (base) frame. Columns of
        joints that do not move the frame are zero.
    """
    _check_chain(chain)
    f = chain.frame_index(frame)
    q, base, point = prepare(chain, q, base, point)
    return call_bound(_frame_jacobian, _jacobian_jit, chain, q, f, point, base,
                      static_argnums=(1,))
