"""Scaling of the monitor with obstacle count and arm count, against in-process peers.

    python -m benchmarks.scaling [--quick] [--out DIR]

Time per monitoring step (one jitted call, arm closed over, device inputs, float32) against
the obstacle count (1 to 4096) for 1 arm and for 1024 arms, and against the arm count (1 to
8192) at 64 obstacles; link-obstacle and self-collision apart; compile time apart. The cost
must grow linearly in obstacles x links: a least-squares fit t = a + b * pairs over the
throughput-bound sizes gives b (ns per link-obstacle pair), R^2 and the log-log slope between
the two largest sizes (1 = linear).

Peers in the same process, same inputs:
- coal (C++, exact): `coal.ComputeDistance` functors (and `coal.distance`) called per pair from
  Python on Capsule/Sphere objects with transforms. coal capsules are centred on their frame
  and run along its z axis, full length `lz`: a jaxdmp capsule (a, b, r) is
  `coal.Capsule(r, |b - a|)` at (a + b) / 2 with z rotated onto b - a. Agreement is checked on
  a set of pairs. Per-pair loops are capped at a few thousand pairs; larger scenes are
  extrapolated from the per-pair time (marked "extrapolated").
- NumPy vectorised (`benchmarks.numpy_reference.nearest`), capped in size (memory).
- pytorch-kinematics for FK against the arm count.
- movement-primitives for DMP steps with obstacle couplings against the obstacle count.
Each peer row reports its ratio to jaxdmp (> 1: jaxdmp is faster).
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from jaxdmp.seed import seed_loop_s

Q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0], np.float32)
OBSTACLES = (1, 4, 16, 64, 256, 1024, 4096)
ARMS = (1, 8, 64, 512, 1024, 4096, 8192)
COAL_MAX_PAIRS = 3000
NUMPY_MAX_PAIRS = 2_000_000
KERNEL = "link-obstacle nearest, capsules given"  # the function "ns per pair" refers to


def _scene(n_arms, n_obs, seed=0):
    rng = np.random.default_rng(seed)
    q = (Q0 + rng.normal(0, 0.3, (n_arms, 1, 7))).astype(np.float32)
    c = rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.2], (n_arms, n_obs, 3)).astype(np.float32)
    r = rng.uniform(0.03, 0.1, (n_arms, n_obs)).astype(np.float32)
    return q, c, r


def _time(fn, args, quick, max_time=15.0):
    """(compile s, median s, min s) of a jitted fn(*args)."""
    import jax

    from benchmarks import timing

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    t = timing.interleaved({"f": lambda: jax.block_until_ready(fn(*args))},
                           3 if quick else 7, 0.05 if quick else 0.3, max_time)["f"]
    med = float(np.median(t))
    return max(first - med, 0.0), med, float(np.min(t))


def _functions(arm):
    import jax

    from jaxdmp.geometry import nearest_kernel
    from jaxdmp.monitor import MonitorConfig, _monitor

    no_self = MonitorConfig(self_collision=False)
    full = MonitorConfig()
    return {
        "whole monitor (FK, link-obstacle, self)": jax.jit(
            lambda q, o: _monitor(arm, q, o, None, full)),
        "link-obstacle (FK + nearest)": jax.jit(
            lambda q, o: _monitor(arm, q, o, None, no_self).obstacle),
        "self-collision (FK + 21 pairs)": jax.jit(
            lambda q, o: _monitor(arm, q, o, None, full).self_collision),
        # Distances only, capsules given: the pure link-obstacle kernel (what the peers do).
        "link-obstacle nearest, capsules given": jax.jit(
            lambda caps, o: nearest_kernel(caps, o.capsules, o.mask[..., None, :])),
    }


def _inputs(arm, n_arms, n_obs, jnp, jaxdmp):
    q, c, r = _scene(n_arms, n_obs, seed=n_arms * 7919 + n_obs)
    obs = jaxdmp.obstacles(jaxdmp.sphere(jnp.asarray(c), jnp.asarray(r)))
    caps = arm.kinematics(jnp.asarray(q[:, 0])).capsules  # (A, L)
    return jnp.asarray(q), obs, caps, (q, c, r)


# --------------------------------------------------------------------------- coal


def _rotation_z_to(d):
    """A rotation whose z column is the unit vector d (any such one)."""
    z = d / np.linalg.norm(d)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _coal_shape(coal, a, b, r):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    tf = coal.Transform3s()
    length = float(np.linalg.norm(b - a))
    if length < 1e-9:
        tf.setTranslation(a)
        return coal.Sphere(float(r)), tf
    tf.setTranslation(0.5 * (a + b))
    tf.setRotation(_rotation_z_to(b - a))
    return coal.Capsule(float(r), length), tf


def coal_rows(arm, jnp, jaxdmp, quick):
    """Per-pair coal timings, its agreement with jaxdmp, on the 1-arm scenes."""
    try:
        import coal
    except ImportError:
        return {"error": "coal not installed"}
    from benchmarks import timing
    from jaxdmp.geometry import expand_pairs

    q, c, r = _scene(1, 64, seed=5)
    caps = arm.kinematics(jnp.asarray(q[0])).capsules  # (1, L)
    a, b, rr = (np.asarray(v)[0] for v in (caps.a, caps.b, caps.radius))
    links = [_coal_shape(coal, a[i], b[i], rr[i]) for i in range(len(rr))]
    spheres = [_coal_shape(coal, c[0, j], c[0, j], r[0, j]) for j in range(c.shape[1])]
    pairs = [(i, j) for i in range(len(links)) for j in range(len(spheres))]
    n_pairs = min(len(pairs), 200 if quick else COAL_MAX_PAIRS)
    pairs = (pairs * (n_pairs // len(pairs) + 1))[:n_pairs]
    functors = [coal.ComputeDistance(links[i][0], spheres[j][0]) for i, j in pairs]
    req = coal.DistanceRequest()
    res = coal.DistanceResult()

    def functor_loop():
        for f, (i, j) in zip(functors, pairs):
            res.clear()
            f(links[i][1], spheres[j][1], req, res)

    def distance_loop():
        for i, j in pairs:
            res.clear()
            coal.distance(links[i][0], links[i][1], spheres[j][0], spheres[j][1], req, res)

    t = timing.interleaved({"functor": functor_loop, "distance": distance_loop},
                           2 if quick else 5, 0.05 if quick else 0.5)
    # Agreement: every link against the 64 spheres.
    got = []
    for i in range(len(links)):
        for j in range(len(spheres)):
            res.clear()
            got.append(coal.distance(links[i][0], links[i][1], spheres[j][0], spheres[j][1],
                                     req, res))
    got = np.asarray(got).reshape(len(links), len(spheres))
    obs = jaxdmp.sphere(jnp.asarray(c[0]), jnp.asarray(r[0]))
    xe, ye = expand_pairs(jaxdmp.Capsule(caps.a[0], caps.b[0], caps.radius[0]), obs)
    ours = np.asarray(jaxdmp.separation(xe, ye).distance)
    apart = (ours > 1e-3) & (got > 1e-3)
    return {
        "pairs timed": n_pairs,
        "ComputeDistance ns per pair": 1e9 * float(np.median(t["functor"])) / n_pairs,
        "coal.distance ns per pair": 1e9 * float(np.median(t["distance"])) / n_pairs,
        "agreement pairs": int(ours.size),
        "max |d_coal - d_jaxdmp| m (separated pairs)": float(np.max(np.abs(got - ours)[apart]))
        if apart.any() else None,
        "max |d_coal - d_jaxdmp| m (all pairs)": float(np.max(np.abs(got - ours))),
        "separated pairs": int(apart.sum()),
    }


# ------------------------------------------------------------------------- sweeps


def obstacle_sweep(arm, n_arms, obstacle_counts, quick, jax, jnp, jaxdmp, coal_ns):
    fns = _functions(arm)
    rows = []
    for n_obs in obstacle_counts:
        row, _ = _monitor_row(fns, arm, n_arms, n_obs, quick, jnp, jaxdmp)
        if coal_ns:
            pairs, kernel_ms = row["link-obstacle pairs"], row[f"{KERNEL} ms"]
            row["coal per-pair ms (extrapolated)"] = 1e-6 * coal_ns * pairs
            row["coal / jaxdmp"] = row["coal per-pair ms (extrapolated)"] / kernel_ms
        rows.append(row)
    return rows


def _monitor_row(fns, arm, n_arms, n_obs, quick, jnp, jaxdmp):
    """One scene size: every monitor function timed, ns per pair of the kernel, and NumPy's
    nearest on the same capsules when small enough. Returns (row, NumPy joint positions)."""
    from benchmarks import numpy_reference, timing

    q, obs, caps, (qn, c, r) = _inputs(arm, n_arms, n_obs, jnp, jaxdmp)
    pairs = n_arms * arm.n_links * n_obs
    row = {"arms": n_arms, "obstacles": n_obs, "link-obstacle pairs": pairs}
    for name, f in fns.items():
        args = (caps, obs) if "capsules given" in name else (q, obs)
        comp, med, _ = _time(f, args, quick)
        row[f"{name} ms"] = 1e3 * med
        row[f"{name} compile s"] = comp
    row["ns per pair (capsules given)"] = 1e6 * row[f"{KERNEL} ms"] / pairs
    if pairs <= NUMPY_MAX_PAIRS:
        a, b, rr = (np.asarray(v) for v in (caps.a, caps.b, caps.radius))
        t = timing.timed_calls(lambda: numpy_reference.nearest(a, b, rr, c, c, r),
                               repeats=2 if quick else 3, min_time=0.05)
        row["numpy ms"] = 1e3 * float(np.median(t))
        row["numpy / jaxdmp"] = row["numpy ms"] / row[f"{KERNEL} ms"]
    return row, qn


def arm_sweep(arm, arm_counts, n_obs, quick, jax, jnp, jaxdmp):
    import jaxdmp as jd
    from benchmarks import timing

    fns = _functions(arm)
    try:
        import pytorch_kinematics as pk
        import torch

        pk_chain = pk.build_serial_chain_from_urdf(jd.robots.urdf_text("gen3_7dof.urdf"),
                                                   "end_effector_link")
    except ImportError:
        pk = None
    chain = arm.chain
    fk = jax.jit(lambda q: jd.forward_kinematics(chain, q))
    rows = []
    for n in arm_counts:
        row, qn = _monitor_row(fns, arm, n, n_obs, quick, jnp, jaxdmp)
        row["us per arm (whole monitor)"] = 1e3 * row[
            "whole monitor (FK, link-obstacle, self) ms"] / n
        q2 = jnp.asarray(qn[:, 0])
        comp, med, _ = _time(fk, (q2,), quick)
        row["jaxdmp FK ms"] = 1e3 * med
        row["jaxdmp FK compile s"] = comp
        if pk is not None:
            th = torch.from_numpy(np.ascontiguousarray(qn[:, 0]))

            def pk_call(th=th):
                with torch.no_grad():
                    return pk_chain.forward_kinematics(th, end_only=False)

            t = timing.interleaved({"pk": pk_call,
                                    "jx": lambda q2=q2: jax.block_until_ready(fk(q2))},
                                   3 if quick else 7, 0.05 if quick else 0.3)
            row["pk FK ms"] = 1e3 * float(np.median(t["pk"]))
            row["jaxdmp FK ms"] = 1e3 * float(np.median(t["jx"]))
            row["pk / jaxdmp FK"] = row["pk FK ms"] / row["jaxdmp FK ms"]
        rows.append(row)
    return rows


def dmp_rows(obstacle_counts, quick, jax, jnp, jaxdmp):
    """Per-step time of 1 point DMP against movement-primitives, by obstacle count."""
    try:
        from movement_primitives.dmp import DMP, CouplingTermObstacleAvoidance3D
    except ImportError:
        return [{"error": "movement-primitives not installed"}]
    from benchmarks import timing
    from benchmarks.rollouts import _SumCoupling, point_scene
    from jaxdmp.rollout import _rollout_jit

    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann", dtype=jnp.float32)
    g = jaxdmp.gains(gamma=jaxdmp.field.GAMMA_PYDMP, beta=jaxdmp.field.BETA_PYDMP,
                     dtype=jnp.float32)
    cfg = jaxdmp.ControlConfig()
    steps = 100 if quick else 1000
    rows = []
    for k in obstacle_counts:
        sc, c = point_scene(jaxdmp, 1, k, seed=k)
        comp = _rollout_jit.lower(None, dmp, g, sc, steps, 0.001, cfg, None, None).compile()
        t = timing.timed_calls(lambda comp=comp, sc=sc: jax.block_until_ready(
            comp(None, dmp, g, sc, 0.001, None, None)), 5, 0.1)
        ours = float(np.median(t)) / steps
        mp = DMP(n_dims=3, execution_time=1.0, dt=0.001, n_weights_per_dim=20)
        mp.configure(start_y=np.asarray(sc.start[0], np.float64),
                     goal_y=np.asarray(sc.goal[0], np.float64))
        terms = [CouplingTermObstacleAvoidance3D(c[0, i].astype(np.float64)) for i in range(k)]
        ct = terms[0] if k == 1 else _SumCoupling(terms)
        run_t = 0.05 if quick else 0.2
        n_steps = [1]

        def call(mp=mp, run_t=run_t, ct=ct, n_steps=n_steps):
            T, _ = mp.open_loop(run_t=run_t, coupling_term=ct, step_function="euler")
            n_steps[0] = len(T) - 1

        tm = timing.timed_calls(call, repeats=1, min_time=0.0)
        theirs = float(np.min(tm)) / n_steps[0]
        rows.append({"obstacles": k, "jaxdmp us per step (1 point, scan)": 1e6 * ours,
                     "movement-primitives us per step": 1e6 * theirs,
                     "mp / jaxdmp": theirs / ours})
    return rows


# ---------------------------------------------------------------------- analysis


def linear_fit(pairs, ms, min_pairs=1e4):
    """t = a + b * pairs over sizes >= min_pairs: b (ns/pair), a (ms), R^2, and the log-log
    slope between the two largest sizes."""
    x, y = np.asarray(pairs, np.float64), np.asarray(ms, np.float64)
    keep = x >= min_pairs
    if keep.sum() < 3:
        keep = np.argsort(x)[-3:]
    xs, ys = x[keep], y[keep]
    A = np.stack([np.ones_like(xs), xs], axis=1)
    (a, b), *_ = np.linalg.lstsq(A, ys, rcond=None)
    pred = a + b * xs
    r2 = 1.0 - np.sum((ys - pred) ** 2) / max(np.sum((ys - ys.mean()) ** 2), 1e-300)
    order = np.argsort(x)
    i, j = order[-2], order[-1]
    slope = float(np.log(y[j] / y[i]) / np.log(x[j] / x[i]))
    return {"ns per pair (slope b)": 1e6 * float(b), "intercept ms": float(a), "R^2": float(r2),
            "log-log slope (two largest)": slope, "sizes fitted": int(len(xs))}


def _legend_outside(fig, path):
    """Moves the legend below the axes (it hid the seed's reference points) and saves."""
    ax = fig.axes[0]
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2,
              frameon=False)
    fig.savefig(path, dpi=150, bbox_inches="tight")


def obstacle_plot(sweeps: dict, path: str) -> str:
    """Time per step vs obstacle count: one panel per arm count (1 arm beside the seed's
    law; the batch of arms on its own axes: its times are for all arms at once)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    series = (("whole monitor", "whole monitor (FK, link-obstacle, self) ms", "o", "-"),
              ("link-obstacle (FK + nearest)", "link-obstacle (FK + nearest) ms", "s", "--"),
              ("self-collision (FK + 21 pairs)", "self-collision (FK + 21 pairs) ms", "^", ":"))
    fig = Figure(figsize=(6.0 * len(sweeps), 5.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(sweeps), squeeze=False)[0]
    for ax, (key, rows) in zip(axes, sweeps.items()):
        o = np.asarray([r["obstacles"] for r in rows], np.float64)
        n_arms = rows[0]["arms"]
        for i, (label, col, marker, ls) in enumerate(series):
            ax.plot(o, [r[col] for r in rows], marker=marker, ls=ls, color=f"C{i}", ms=5,
                    label=f"jaxdmp: {label}")
        if n_arms == 1:
            with_np = [r for r in rows if "numpy ms" in r]
            ax.plot([r["obstacles"] for r in with_np], [r["numpy ms"] for r in with_np],
                    marker="v", color="C3", ms=5, label="NumPy nearest (link-obstacle)")
            if any("coal per-pair ms (extrapolated)" in r for r in rows):
                ax.plot(o, [r.get("coal per-pair ms (extrapolated)", np.nan) for r in rows],
                        marker="P", color="C4", ms=5,
                        label="coal per pair from Python (link-obstacle)")
            fine = np.geomspace(o.min(), o.max(), 100)
            ax.plot(fine, [1e3 * seed_loop_s(v) for v in fine], color="0.35", lw=2, ls="-.",
                    label="seed: Table I rows, linear law (whole loop)")
            ylabel = "time per monitoring step, one arm [ms]"
        else:
            ylabel = f"time per call, all {n_arms} arms at once [ms]"
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("obstacles (spheres) per arm")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{key}: monitor step vs obstacles (Gen3, float32, CPU)", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2,
                  frameon=False)
    fig.savefig(path, dpi=150)
    return path


def plots(res, out_dir):
    try:
        from jaxdmp import plots as jplots
    except ImportError:
        return []
    paths = []
    os.makedirs(out_dir, exist_ok=True)
    p = os.path.join(out_dir, "scaling_obstacles.png")
    obstacle_plot(res["obstacles"], p)
    paths.append(p)
    rows = res["arms"]
    a = [r["arms"] for r in rows]
    ys = {"whole monitor": (a, [r["whole monitor (FK, link-obstacle, self) ms"] for r in rows]),
          "link-obstacle nearest, capsules given": (
              a, [r["link-obstacle nearest, capsules given ms"] for r in rows]),
          "self-collision": (a, [r["self-collision (FK + 21 pairs) ms"] for r in rows]),
          "jaxdmp FK": (a, [r["jaxdmp FK ms"] for r in rows])}
    if any("pk FK ms" in r for r in rows):
        ys["pytorch-kinematics FK"] = (a, [r.get("pk FK ms", np.nan) for r in rows])
    if any("numpy ms" in r for r in rows):
        ys["NumPy nearest"] = ([r["arms"] for r in rows if "numpy ms" in r],
                               [r["numpy ms"] for r in rows if "numpy ms" in r])
    p = os.path.join(out_dir, "scaling_arms.png")
    n_obs = rows[0]["obstacles"]
    seed = f"seed: 1 arm, {n_obs} obstacles (Table I rows, linear law)"
    fig = jplots.plot_scaling(a, ys, "arms (scenes of one Gen3)", "time per step [ms]",
                              reference_points={seed: (1, 1e3 * seed_loop_s(n_obs))},
                              figsize=(7.0, 6.0),
                              title=f"Monitor step vs arm count ({n_obs} obstacles each)")
    _legend_outside(fig, p)
    paths.append(p)
    return paths


def main(quick: bool = False, out_dir: str | None = None) -> dict:
    import jax
    import jax.numpy as jnp

    import jaxdmp
    from benchmarks import timing

    arm = jaxdmp.kinova_gen3_arm()
    obstacle_counts = (1, 16, 256) if quick else OBSTACLES
    arm_counts = (1, 64, 512) if quick else ARMS
    big = 64 if quick else 1024
    coal = coal_rows(arm, jnp, jaxdmp, quick)
    coal_ns = coal.get("ComputeDistance ns per pair")
    res = {"env": timing.environment(), "coal": coal, "obstacles": {}}
    res["obstacles"]["1 arm"] = obstacle_sweep(arm, 1, obstacle_counts, quick, jax, jnp,
                                               jaxdmp, coal_ns)
    res["obstacles"][f"{big} arms"] = obstacle_sweep(arm, big, obstacle_counts, quick, jax,
                                                     jnp, jaxdmp, coal_ns)
    res["arms"] = arm_sweep(arm, arm_counts, 64, quick, jax, jnp, jaxdmp)
    res["dmp"] = dmp_rows((1, 4, 16), quick, jax, jnp, jaxdmp)
    fits = {}
    for key, rows in res["obstacles"].items():
        pairs = [r["link-obstacle pairs"] for r in rows]
        for col in ("link-obstacle nearest, capsules given ms", "link-obstacle (FK + nearest) ms",
                    "whole monitor (FK, link-obstacle, self) ms"):
            fits[f"{key}, vs obstacles: {col[:-3]}"] = linear_fit(pairs, [r[col] for r in rows])
    pairs = [r["link-obstacle pairs"] for r in res["arms"]]
    for col in ("link-obstacle nearest, capsules given ms",
                "whole monitor (FK, link-obstacle, self) ms"):
        fits[f"vs arms (64 obstacles): {col[:-3]}"] = linear_fit(
            pairs, [r[col] for r in res["arms"]])
    res["fits"] = fits
    res["plots"] = plots(res, out_dir or os.path.join(os.path.dirname(__file__), "results"))
    print(markdown(res))
    return res


def markdown(res: dict) -> str:
    from benchmarks import timing

    out = ["### coal per pair (C++ from Python) and agreement with jaxdmp", ""]
    c = res["coal"]
    out += [timing.table([c], list(c.keys())), ""]
    cols = ["arms", "obstacles", "link-obstacle pairs",
            "whole monitor (FK, link-obstacle, self) ms", "link-obstacle (FK + nearest) ms",
            "self-collision (FK + 21 pairs) ms", "link-obstacle nearest, capsules given ms",
            "ns per pair (capsules given)", "whole monitor (FK, link-obstacle, self) compile s",
            "numpy ms", "numpy / jaxdmp", "coal per-pair ms (extrapolated)", "coal / jaxdmp"]
    for key, rows in res["obstacles"].items():
        out += [f"### {key}: time per step against obstacle count", "",
                timing.table(rows, cols), ""]
    acols = ["arms", "link-obstacle pairs", "whole monitor (FK, link-obstacle, self) ms",
             "us per arm (whole monitor)", "link-obstacle (FK + nearest) ms",
             "self-collision (FK + 21 pairs) ms", "link-obstacle nearest, capsules given ms",
             "ns per pair (capsules given)", "whole monitor (FK, link-obstacle, self) compile s",
             "jaxdmp FK ms", "pk FK ms", "pk / jaxdmp FK", "numpy ms", "numpy / jaxdmp"]
    out += ["### Against arm count (64 obstacles each)", "", timing.table(res["arms"], acols), ""]
    out += ["### Linearity in obstacles x links", "",
            timing.table([{"series": k, **v} for k, v in res["fits"].items()],
                         ["series", "ns per pair (slope b)", "intercept ms", "R^2",
                          "log-log slope (two largest)", "sizes fitted"]), ""]
    if res["dmp"] and "error" not in res["dmp"][0]:
        out += ["### DMP steps with obstacle couplings: 1 DMP, per step", "",
                timing.table(res["dmp"], list(res["dmp"][0].keys())), ""]
    out += [f"Plots: {', '.join(os.path.basename(p) for p in res['plots'])}"]
    return "\n".join(out)


def replot(results_json: str, out_dir: str | None = None) -> list[str]:
    """Redraws the PNGs from a results.json written by `python -m benchmarks`."""
    import json

    with open(results_json) as f:
        res = json.load(f)["benchmarks"]["scaling"]
    return plots(res, out_dir or os.path.dirname(os.path.abspath(results_json)))


if __name__ == "__main__":
    out = sys.argv[sys.argv.index("--out") + 1] if "--out" in sys.argv else None
    if "--replot" in sys.argv:
        print(replot(sys.argv[sys.argv.index("--replot") + 1], out))
    else:
        main(quick="--quick" in sys.argv, out_dir=out)
