"""Compile time against run time for XLA:CPU's two code generators, in one process.

XLA:CPU's default fusion emitters and its legacy emitters (`xla_cpu_use_fusion_emitters=False`,
passed per function as `jax.jit(..., compiler_options=...)`) compile the same HLO. The test
suite is compile-bound and runs on the legacy emitters (tests/conftest.py); the library keeps
the default. This measures why: first-call compile time and steady run time of the Gen3
rollouts (safe layer forward, null-space push forward and gradient) and of one arm's safe
step, both generators interleaved on the same machine state.

    python -m benchmarks.codegen [--quick]
"""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np

OPTIONS = {"default (fusion emitters)": None,
           "legacy emitters": {"xla_cpu_use_fusion_emitters": False}}


def main(quick: bool = False) -> dict:
    import jax
    import jax.numpy as jnp

    import jaxdmp
    from benchmarks import timing
    from benchmarks.rollouts import arm_scene
    from jaxdmp import control
    from jaxdmp.rollout import rollout_kernel

    n_arms, steps = (32, 50) if quick else (256, 200)
    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann", dtype=jnp.float32)
    gains = jaxdmp.gains(dtype=jnp.float32)
    arm, sc, goal = arm_scene(jaxdmp, n_arms, 16)
    goal = jnp.asarray(goal)

    def forward(avoidance):
        cfg = jaxdmp.ControlConfig(avoidance=avoidance)
        return lambda g, sc: rollout_kernel(arm, dmp, g, sc, steps, 0.01, cfg, None, None).clearance

    push = jaxdmp.ControlConfig(avoidance="push")

    def push_grad(gamma, sc):
        def loss(gamma):
            g = dataclasses.replace(gains, gamma=gamma)
            tr = rollout_kernel(arm, dmp, g, sc, steps, 0.01, push, None, None)
            return (jnp.mean(jnp.sum((tr.x[-1] - goal) ** 2, -1))
                    + jnp.mean(jax.nn.softplus((0.02 - tr.clearance) / 0.01)))
        return jax.grad(loss)(gamma)

    arm1, sc1, goal1 = arm_scene(jaxdmp, 1, 40)
    q = jnp.asarray(sc1.start)
    x0 = arm1.kinematics(q).ee_pose[..., :3, 3]
    state = control.ArmState(q, jnp.zeros_like(x0), jnp.ones(x0.shape[:-1], jnp.float32))
    goal1 = jnp.asarray(goal1)

    def one_step(s):
        return control.arm_step(arm1, dmp, gains, s, goal1, x0, sc1.obstacles, None, 0.01,
                                jaxdmp.ControlConfig())

    work = {
        f"safe forward, {n_arms} x {steps}": (forward("safe"), (gains, sc)),
        f"push forward, {n_arms} x {steps}": (forward("push"), (gains, sc)),
        f"push gradient (d loss / d gamma), {n_arms} x {steps}": (push_grad, (gains.gamma, sc)),
        "one arm, one safe step, 40 spheres": (one_step, (state,)),
    }
    rows = []
    for name, (fn, args) in work.items():
        compiled, compile_s = {}, {}
        for opt, flags in OPTIONS.items():
            jitted = jax.jit(fn, compiler_options=flags) if flags else jax.jit(fn)
            compiled[opt], compile_s[opt] = timing.aot_compile(jitted, *args)
        single = name.startswith("one arm")
        calls = {opt: (lambda c=c, a=args: jax.block_until_ready(c(*a)))
                 for opt, c in compiled.items()}
        times = timing.interleaved(calls, 200 if single else 3, 0.5 if single else 0.0, 120.0)
        for opt in OPTIONS:
            t = np.asarray(times[opt])
            rows.append({"work": name, "codegen": opt, "compile s": compile_s[opt],
                         "run ms": 1e3 * float(np.median(t) if single else np.min(t))})
    base = {r["work"]: r for r in rows if r["codegen"] == "default (fusion emitters)"}
    for r in rows:
        b = base[r["work"]]
        r["compile / default"] = r["compile s"] / b["compile s"]
        r["run / default"] = r["run ms"] / b["run ms"]
    return {"env": timing.environment(), "rows": rows, "arms": n_arms, "steps": steps}


def markdown(res: dict) -> str:
    from benchmarks import timing

    return "\n".join([
        "### XLA:CPU code generators: compile time against run time (float32, one process)", "",
        timing.table(res["rows"], ["work", "codegen", "compile s", "run ms",
                                   "compile / default", "run / default"]), "",
        "compile: first lowering + compilation of each function, one generator after the "
        "other; run: the two compiled functions called interleaved (batched: min of 3; one "
        "arm: median of 200). The suite is compile-bound and takes the legacy emitters "
        "(tests/conftest.py); the library keeps the default."])


if __name__ == "__main__":
    out = main(quick="--quick" in sys.argv)
    print(markdown(out))
    print(json.dumps(out["rows"], default=float))
