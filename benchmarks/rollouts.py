"""Batched closed-loop rollouts: Gen3 arms with whole-arm monitoring, and Cartesian point DMPs.

    python -m benchmarks.rollouts [--quick]

1. 1024 Gen3 arms x 1000 steps x 16 sphere obstacles, whole-arm avoidance (every link's
   nearest obstacle every step): forward time (goal <= 2 s on the 2-core CPU) and the gradient
   of a scalar loss with respect to gamma and beta (goal <= 4x the forward time); compile times
   apart (ahead-of-time `lower().compile()`, then timed runs).
2. Cartesian point DMPs with 16 obstacles: steps/s (goal >= 1e7), against movement-primitives
   `DMP.open_loop` with `CouplingTermObstacleAvoidance3D` in the same process. Its coupling
   term takes one obstacle; 16 obstacles use a user-level sum of 16 such terms (its API has no
   multi-obstacle term), and 1 obstacle is timed too (the anchor's setting).
3. A breakdown of one arm step (standalone jitted pieces) to show where a step's time goes.

Parts 1 and 2 run once per process setting, each in a fresh subprocess (the CPU device
count is fixed when JAX starts): JAX's default (one CPU device), and `jaxdmp.sharding.cpu_devices()`
(two devices per core) with the scenario batch split over them, as `sharded_rollout` runs
it. `--quick` shrinks every size for a smoke run. float32.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time

import numpy as np

Q0 = np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0], np.float32)
GOALS = {"arm forward s": 2.0, "grad / forward": 4.0, "point steps per s": 1e7}


def arm_scene(jaxdmp, n, n_obs, seed=0, clearance=0.03):
    """n scenes of one Gen3: start near Q0, goal 10-30 cm away, spheres around the path.

    Spheres are resampled until every one clears the arm's links at the start by
    `clearance` (m), so that no scene starts in collision.
    """
    from benchmarks import numpy_reference

    rng = np.random.default_rng(seed)
    arm = jaxdmp.kinova_gen3_arm()
    q = (Q0 + rng.normal(0, 0.15, (n, 1, 7))).astype(np.float32)
    kin = arm.kinematics(q[:, 0])
    x0 = np.asarray(kin.ee_pose[..., :3, 3])[:, None]
    step = rng.normal(0, 1, (n, 1, 3))
    step *= rng.uniform(0.1, 0.3, (n, 1, 1)) / np.linalg.norm(step, axis=-1, keepdims=True)
    goal = (x0 + step).astype(np.float32)
    mid = 0.5 * (x0 + goal)
    c = (mid + rng.uniform(-0.35, 0.35, (n, n_obs, 3))).astype(np.float32)
    r = rng.uniform(0.02, 0.06, (n, n_obs)).astype(np.float32)
    a, b, lr = (np.asarray(v) for v in (kin.capsules.a, kin.capsules.b, kin.capsules.radius))
    for _ in range(50):
        d = numpy_reference.capsule_distance(a[:, :, None], b[:, :, None], lr[:, :, None],
                                             c[:, None], c[:, None], r[:, None]).min(axis=1)
        bad = d < clearance
        if not bad.any():
            break
        c[bad] = (mid + rng.uniform(-0.35, 0.35, (n, n_obs, 3)).astype(np.float32))[bad]
    obs = jaxdmp.obstacles(jaxdmp.sphere(c, r))
    return arm, jaxdmp.scenario(q, goal, obs), goal


def point_scene(jaxdmp, n, n_obs, seed=0):
    """n point DMPs from near 0 to 1 m along x, spheres scattered about the straight path."""
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-0.05, 0.05, (n, 3)).astype(np.float32)
    goal = (x0 + np.array([1.0, 0.0, 0.0], np.float32)).astype(np.float32)
    c = (x0[:, None] + rng.uniform([0.1, -0.15, -0.15], [0.9, 0.15, 0.15], (n, n_obs, 3))
         ).astype(np.float32)
    r = rng.uniform(0.02, 0.05, (n, n_obs)).astype(np.float32)
    obs = jaxdmp.obstacles(jaxdmp.sphere(c, r))
    return jaxdmp.scenario(x0, goal, obs), c


def _run(call, repeats, max_time=120.0):
    """Wall times of `call()` (no warm-up: AOT-compiled), up to `repeats` runs within
    `max_time` s (at least one)."""
    import jax

    times, start = [], time.perf_counter()
    while len(times) < repeats and (not times or time.perf_counter() - start < max_time):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        times.append(time.perf_counter() - t0)
    return np.asarray(times)


def _split_over_devices(tree, batch):
    """The scenario batch split over every device (no-op on one): as `sharded_rollout`."""
    import jax

    from jaxdmp import sharding

    if jax.device_count() == 1:
        return tree
    return sharding.shard_scenarios(tree, sharding.scenario_mesh(), batch)


def arm_rollouts(n_arms, steps, n_obs, quick):
    import jax
    import jax.numpy as jnp

    import jaxdmp
    from jaxdmp.rollout import rollout_kernel

    arm, sc, goal = arm_scene(jaxdmp, n_arms, n_obs)
    sc, goal = _split_over_devices((sc, jnp.asarray(goal)), n_arms)
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann", dtype=jnp.float32)
    gains = jaxdmp.gains(dtype=jnp.float32)
    cfg = jaxdmp.ControlConfig(avoidance="push")
    dt = 0.01

    def forward(g, sc):
        return rollout_kernel(arm, dmp, g, sc, steps, dt, cfg, None, None)

    def loss(gamma, beta, sc):
        g = dataclasses.replace(gains, gamma=gamma, beta=beta)
        tr = rollout_kernel(arm, dmp, g, sc, steps, dt, cfg, None, None)
        reach = jnp.mean(jnp.sum((tr.x[-1] - goal) ** 2, axis=-1))
        hit = jnp.mean(jax.nn.softplus((0.02 - tr.clearance) / 0.01) * 0.01)
        return reach + hit

    from benchmarks import timing

    fwd, fwd_compile = timing.aot_compile(jax.jit(forward), gains, sc)
    grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    grd, grad_compile = timing.aot_compile(grad, gains.gamma, gains.beta, sc)
    # Forward and gradient runs interleaved, so that both see the same machine speed (the
    # shared machine's speed swings between minutes): the ratio is min over min.
    tf, tg = [], []
    for _ in range(3):
        tf.append(_run(lambda: fwd(gains, sc), 1)[0])
        tg.append(_run(lambda: grd(gains.gamma, gains.beta, sc), 1)[0])
    tf, tg = np.asarray(tf), np.asarray(tg)
    tr = fwd(gains, sc)
    (val, (dgamma, dbeta)) = grd(gains.gamma, gains.beta, sc)
    f_s, g_s = float(np.min(tf)), float(np.min(tg))
    clear = np.asarray(tr.clearance)
    return {
        "devices": jax.device_count(),
        "arms": n_arms, "steps": steps, "obstacles": n_obs, "avoidance": "push", "dt s": dt,
        "forward s": f_s, "forward runs": len(tf), "forward compile s": fwd_compile,
        "us per arm-step": 1e6 * f_s / (n_arms * steps),
        "arm-steps per s": n_arms * steps / f_s,
        "grad s": g_s, "grad runs": len(tg), "grad compile s": grad_compile,
        "grad / forward": g_s / f_s,
        "loss": float(val), "d loss / d gamma": float(dgamma), "d loss / d beta": float(dbeta),
        "grad finite": bool(np.isfinite(float(dgamma)) and np.isfinite(float(dbeta))),
        "min clearance m": float(clear.min()),
        "scenes with contact": int(np.sum(clear.min(axis=0) < 0)),
        "goal forward s": GOALS["arm forward s"],
        "met forward (extrapolated to 1024 x 1000)" if quick else "met forward":
            f_s * (1024 * 1000) / (n_arms * steps) <= GOALS["arm forward s"],
        "met grad / forward": g_s / f_s <= GOALS["grad / forward"],
    }


def arm_step_breakdown(n_arms, n_obs, quick):
    """Standalone jitted pieces of one whole-arm control step, against the in-scan step."""
    import jax
    import jax.numpy as jnp

    import jaxdmp
    from benchmarks import timing
    from jaxdmp import control
    from jaxdmp.geometry import nearest_kernel

    arm, sc, goal = arm_scene(jaxdmp, n_arms, n_obs)
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann", dtype=jnp.float32)
    g = jaxdmp.gains(dtype=jnp.float32)
    q = jnp.asarray(sc.start)
    kin = arm.kinematics(q)
    x0 = kin.ee_pose[..., :3, 3]
    goal = jnp.asarray(goal)
    st = control.ArmState(q, jnp.zeros_like(x0), jnp.ones(x0.shape[:-1], jnp.float32))
    caps, mask = control._obstacles_for_arms(sc.obstacles, kin.capsules, True)
    world = control.obstacle_components(jaxdmp.Obstacles(caps, mask), jnp.float32)
    ga = jax.tree.map(lambda v: v[..., None], g)
    split = lambda u: tuple(u[..., i] for i in range(3))  # noqa: E731
    v = jnp.full_like(x0, 0.1)
    fns = {
        "whole step (whole arm, safety layer)": (jax.jit(lambda s: control.arm_step(
            arm, dmp, g, s, goal, x0, sc.obstacles, None, 0.01, jaxdmp.ControlConfig())), (st,)),
        "whole step (whole arm, null-space push)": (jax.jit(lambda s: control.arm_step(
            arm, dmp, g, s, goal, x0, sc.obstacles, None, 0.01,
            jaxdmp.ControlConfig(avoidance="push"))), (st,)),
        "whole step (end effector only)": (jax.jit(lambda s: control.arm_step(
            arm, dmp, g, s, goal, x0, sc.obstacles, None, 0.01,
            jaxdmp.ControlConfig(avoidance="ee"))), (st,)),
        "kinematics: FK + link/EE Jacobians": (jax.jit(lambda q: arm.kinematics(q)), (q,)),
        "FK + capsules only": (jax.jit(lambda q: arm.kinematics(q).capsules), (q,)),
        "links x spheres nearest, sphere kernel (with witnesses)": (jax.jit(
            lambda k: nearest_kernel(k, caps, mask[..., None, :], True)), (kin.capsules,)),
        "links x spheres nearest, capsule kernel (with witnesses)": (jax.jit(
            lambda k: nearest_kernel(k, caps, mask[..., None, :], False)), (kin.capsules,)),
        "EE closest points + steering field (16 obstacles)": (jax.jit(
            lambda x, v: control._field_components(split(x), split(v), world, ga, 0.0)),
            (x0, v)),
    }
    calls = {k: (lambda f=f, a=a: jax.block_until_ready(f(*a))) for k, (f, a) in fns.items()}
    times = timing.interleaved(calls, 3 if quick else 10, 0.1 if quick else 1.0, 60.0)
    rows = [{"piece": k, "ms": 1e3 * float(np.median(t)),
             "us per arm": 1e6 * float(np.median(t)) / n_arms} for k, t in times.items()]
    hlo = timing.hlo_stats(
        fns["whole step (whole arm, null-space push)"][0].lower(st).compile().as_text())
    return rows, hlo


# ------------------------------------------------------------------------ point DMPs


def point_rollouts(n_points, steps, n_obs, quick):
    import jax
    import jax.numpy as jnp

    import jaxdmp
    from benchmarks import timing
    from jaxdmp.rollout import _rollout_jit

    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann", dtype=jnp.float32)
    g = jaxdmp.gains(gamma=jaxdmp.field.GAMMA_PYDMP, beta=jaxdmp.field.BETA_PYDMP,
                     dtype=jnp.float32)
    dt = 0.001
    rows = []
    for n in (n_points, 1):
        sc, _ = point_scene(jaxdmp, n, n_obs)
        if n > 1:
            sc = _split_over_devices(sc, n)
        cfg = jaxdmp.ControlConfig()
        comp, compile_s = timing.aot_compile(_rollout_jit, None, dmp, g, sc, steps, dt, cfg,
                                             None, None)
        t = _run(lambda comp=comp, sc=sc: comp(None, dmp, g, sc, dt, None, None),
                 5 if n > 1 else 20, 60.0)
        best = float(np.min(t))
        tr = comp(None, dmp, g, sc, dt, None, None)
        rows.append({"impl": "jaxdmp.rollout (point, jit)",
                     "devices": jax.device_count() if n > 1 else 1,
                     "points": n, "obstacles": n_obs,
                     "steps": steps, "s": best, "steps per s": n * steps / best,
                     "compile s": compile_s,
                     "hlo": timing.hlo_stats(comp.as_text()),
                     "final error m (median)": float(np.median(np.linalg.norm(
                         np.asarray(tr.x[-1]) - np.asarray(sc.goal), axis=-1)))})
    return rows


class _SumCoupling:
    """movement-primitives has a one-obstacle coupling term; 16 obstacles = the sum of 16."""

    def __init__(self, terms):
        self.terms = terms

    def coupling(self, y, yd):
        cd, cdd = np.zeros_like(y), np.zeros_like(y)
        for t in self.terms:
            a, b = t.coupling(y, yd)
            cd += a
            cdd += b
        return cd, cdd


def movement_primitives_rows(n_obs, quick):
    try:
        from movement_primitives.dmp import DMP, CouplingTermObstacleAvoidance3D
    except ImportError:
        return [{"impl": "movement-primitives", "error": "not installed"}]
    import jaxdmp
    from benchmarks import timing

    sc, c = point_scene(jaxdmp, 1, n_obs)
    x0, goal = np.asarray(sc.start[0], np.float64), np.asarray(sc.goal[0], np.float64)
    rows = []
    for k in (1, n_obs):
        dmp = DMP(n_dims=3, execution_time=1.0, dt=0.001, n_weights_per_dim=20)
        dmp.configure(start_y=x0, goal_y=goal)
        terms = [CouplingTermObstacleAvoidance3D(c[0, i].astype(np.float64), gamma=1000.0,
                                                 beta=20.0 / np.pi) for i in range(k)]
        ct = terms[0] if k == 1 else _SumCoupling(terms)
        run_t = (0.05 if quick else 0.5) if k > 1 else (0.1 if quick else 1.0)
        n_steps = [0]

        def call(dmp=dmp, run_t=run_t, ct=ct, n_steps=n_steps):
            T, _ = dmp.open_loop(run_t=run_t, coupling_term=ct, step_function="euler")
            n_steps[0] = len(T) - 1

        t = timing.timed_calls(call, repeats=1 if k > 1 else 3, min_time=0.0)
        best = float(np.min(t))
        rows.append({"impl": "movement-primitives DMP.open_loop (euler)"
                     + ("" if k == 1 else f", sum of {k} couplings"),
                     "points": 1, "obstacles": k, "steps": n_steps[0], "s": best,
                     "steps per s": n_steps[0] / best})
    return rows


SETTINGS = {
    "one CPU device (JAX default)": None,
    "jaxdmp.sharding.cpu_devices() (2 per core), batch split": "auto",
}


def _setting_rows(quick: bool) -> dict:
    """Parts 1 and 2 in this process (its device count as it is)."""
    from benchmarks import timing

    n_arms, steps = (64, 50) if quick else (1024, 1000)
    n_points, p_steps = (1024, 100) if quick else (8192, 1000)
    n_obs = 16
    arm = arm_rollouts(n_arms, steps, n_obs, quick)
    points = point_rollouts(n_points, p_steps, n_obs, quick)
    mp = movement_primitives_rows(n_obs, quick)
    batched, single = points[0]["steps per s"], points[1]["steps per s"]
    for r in mp:
        if "steps per s" in r:
            r["jaxdmp batched / this"] = batched / r["steps per s"]
            r["jaxdmp 1 point / this"] = single / r["steps per s"]
    mp16 = next((r for r in mp if r.get("obstacles") == n_obs and "steps per s" in r), None)
    return {
        "env": timing.environment(), "arm": arm, "points": points, "movement_primitives": mp,
        "goals": {
            "point steps per s": batched,
            "met point >= 1e7 steps/s": batched >= GOALS["point steps per s"],
            "ratio vs movement-primitives, 16 obstacles":
                batched / mp16["steps per s"] if mp16 else None,
        },
    }


def _worker(setting: str, quick: bool) -> None:
    import jaxdmp

    if SETTINGS[setting] == "auto":
        jaxdmp.sharding.cpu_devices()
    print(json.dumps(_setting_rows(quick), default=float))


def _run_setting(setting: str, quick: bool) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.rollouts", "--worker", setting]
    if quick:
        cmd.append("--quick")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    stderr = ""
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, cwd=root)
        stderr = proc.stderr
        line = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")][-1]
        return {"setting": setting, **json.loads(line)}
    except (subprocess.SubprocessError, IndexError, json.JSONDecodeError) as err:
        return {"setting": setting, "error": f"{err!r}: {stderr[-2000:]}"}


def main(quick: bool = False) -> dict:
    from benchmarks import timing

    n_arms, steps = (64, 50) if quick else (1024, 1000)
    settings = [_run_setting(name, quick) for name in SETTINGS]
    breakdown, step_hlo = arm_step_breakdown(n_arms, 16, quick)
    ok = [r for r in settings if "arm" in r]
    if ok:
        in_scan_ms = 1e3 * ok[0]["arm"]["forward s"] / steps
        breakdown.append({"piece": "in-scan step (forward s / steps), one device",
                          "ms": in_scan_ms, "us per arm": 1e3 * in_scan_ms / n_arms})
    res = {"env": timing.environment(), "settings": settings,
           "arm_step_breakdown": breakdown, "arm_step_hlo": step_hlo, "goals": dict(GOALS)}
    print(markdown(res))
    return res


def markdown(res: dict) -> str:
    from benchmarks import timing

    cols = ["devices", "arms", "steps", "obstacles", "forward s", "forward compile s",
            "us per arm-step", "grad s", "grad compile s", "grad / forward", "grad finite",
            "min clearance m", "scenes with contact"]
    out = ["### Arm rollouts (whole-arm monitoring every step), float32", ""]
    arms, points, errors = [], [], []
    for r in res["settings"]:
        if "error" in r:
            errors.append(f"{r['setting']}: {r['error'][:300]}")
            continue
        arms.append({"setting": r["setting"], **r["arm"]})
        points += [{"setting": r["setting"], **{k: v for k, v in p.items() if k != "hlo"}}
                   for p in r["points"] + r["movement_primitives"]]
    met = sorted({k for a in arms for k in a if k.startswith("met")})
    out += [timing.table(arms, ["setting"] + cols + met), "",
            f"goals: forward <= {GOALS['arm forward s']} s (1024 x 1000), grad <= "
            f"{GOALS['grad / forward']}x forward"]
    for a in arms:
        out.append(f"- {a['setting']}: d loss / d gamma = {a['d loss / d gamma']:.3g}, "
                   f"d loss / d beta = {a['d loss / d beta']:.3g}")
    out += ["", "### One arm step, standalone pieces (same batch, one device)", "",
            timing.table(res["arm_step_breakdown"], ["piece", "ms", "us per arm"]), "",
            "### Point DMPs, 16 obstacles", "",
            timing.table(points, ["setting", "impl", "devices", "points", "obstacles", "steps",
                                  "s", "steps per s", "compile s", "jaxdmp batched / this",
                                  "jaxdmp 1 point / this"]), ""]
    for r in res["settings"]:
        if "goals" in r:
            out.append(f"- {r['setting']}: goal >= 1e7 steps/s: "
                       f"{r['goals']['met point >= 1e7 steps/s']} "
                       f"({r['goals']['point steps per s']:.3g} steps/s)")
    out += [f"- failed: {e}" for e in errors]
    return "\n".join(out)


if __name__ == "__main__":
    if "--worker" in sys.argv:
        _worker(sys.argv[sys.argv.index("--worker") + 1], "--quick" in sys.argv)
    else:
        main(quick="--quick" in sys.argv)
