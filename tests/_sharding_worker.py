"""Subprocess half of tests/test_sharding.py (needs its own device count, so its own process).

    python tests/_sharding_worker.py devices IN.npz OUT.npz
        four CPU devices (`jaxdmp.sharding.cpu_devices(4)` first thing): sharded rollouts in float32
        (with a goal trajectory) and float64 (with a gradient, under jit), a small arm case.
    python tests/_sharding_worker.py multihost IN.npz OUT.npz PORT N_PROCESSES PROCESS_ID
        one of N processes on localhost: global mesh, sharded rollout on the global batch from
        each process's block and from the full batch, gathered to every host.

Inputs come from the test (IN.npz, float64); results go back as OUT.npz; the test compares
them with its own single-device reference.
"""

from __future__ import annotations

import sys

import jax
import numpy as np

STEPS, DT = 30, 0.01


def _problem(inp, dtype, lo=0, hi=None):
    import jaxdmp
    from jaxdmp.control import gains
    from jaxdmp.rollout import scenario
    from jaxdmp.world import obstacles

    sl = slice(lo, hi)
    cast = {k: np.asarray(inp[k][sl], dtype) for k in ("x0", "goal", "goal_velocity", "centres",
                                                        "radii", "gamma")}
    obs = obstacles(jaxdmp.sphere(cast["centres"], cast["radii"]), mask=inp["mask"][sl],
                    capacity=int(inp["capacity"]))
    sc = scenario(cast["x0"], cast["goal"], obs, goal_velocity=cast["goal_velocity"])
    dmp = jaxdmp.dmp_params(dim=3, n_basis=int(inp["n_basis"]), form="simplified", dtype=dtype)
    return dmp, gains(gamma=cast["gamma"], dtype=dtype), sc


def _sharding_info(tr, prefix, out):
    for name in ("x", "v", "field", "clearance", "goal"):
        a = getattr(tr, name)
        out[f"{prefix}{name}"] = np.asarray(a)
        out[f"{prefix}{name}_devices"] = len({s.device for s in a.addressable_shards})
        out[f"{prefix}{name}_shard_shape"] = np.array(a.sharding.shard_shape(a.shape))


def devices(inp, out_path):
    import jaxdmp
    from jaxdmp import sharding

    assert sharding.cpu_devices(4) == 4  # before any JAX computation: this process's count
    jax.config.update("jax_enable_x64", True)
    from jaxdmp.control import gains
    from jaxdmp.rollout import scenario
    from jaxdmp.world import obstacles

    out = {"device_count": jax.device_count()}
    mesh = sharding.scenario_mesh()
    # float32 with a time-major goal_traj (steps, B, 3), split along its axis 1
    goal_traj = np.asarray(inp["goal_traj"], np.float32)
    tr = sharding.sharded_rollout(*_problem(inp, np.float32), STEPS, DT, goal_traj=goal_traj,
                                  mesh=mesh)
    _sharding_info(tr, "float32_", out)
    out["float32_dtype"] = str(tr.x.dtype)

    # float64, as a tuning step would run it: inside the user's jit, the value and gradient of
    # a loss through the sharded rollout, with respect to per-scenario gains (split) and the
    # shared DMP stiffness (replicated).
    dmp, g, sc = _problem(inp, np.float64)

    def loss(gamma, K):
        d = jaxdmp.dmp_params(dim=3, n_basis=dmp.n_basis, K=K, form="simplified",
                              dtype=np.float64)
        tr = sharding.sharded_rollout(d, gains(gamma=gamma), sc, STEPS, DT, mesh=mesh)
        return ((tr.x[-1] - tr.goal[-1]) ** 2).sum() + 0.1 * tr.clearance.min(axis=0).sum(), tr

    step = jax.jit(jax.value_and_grad(loss, argnums=(0, 1), has_aux=True))
    (_, tr), (dg, dk) = step(g.gamma, dmp.K)
    _sharding_info(tr, "float64_", out)
    out["float64_dtype"] = str(tr.x.dtype)
    out["grad_gamma"], out["grad_K"] = np.asarray(dg), np.asarray(dk)
    out["grad_gamma_devices"] = len({s.device for s in dg.addressable_shards})
    out["grad_gamma_spec"] = str(dg.sharding.spec)

    # One small arm case (4 scenes of one Gen3 each), float64.
    arm = jaxdmp.kinova_gen3_arm()
    obs = obstacles(jaxdmp.sphere(inp["arm_centres"], inp["arm_radii"]))
    sc = scenario(inp["q0"], inp["arm_goal"], obs)
    d = jaxdmp.dmp_params(dim=3, n_basis=int(inp["n_basis"]), form="simplified",
                          dtype=np.float64)
    tr = sharding.sharded_rollout(d, gains(), sc, int(inp["arm_steps"]), DT, arm=arm,
                                  mesh=mesh)
    out["arm_q"], out["arm_x"] = np.asarray(tr.q), np.asarray(tr.x)
    out["arm_q_devices"] = len({s.device for s in tr.q.addressable_shards})
    np.savez(out_path, **out)


def multihost(inp, out_path, port, n_proc, pid):
    from jaxdmp import sharding

    sharding.initialize_distributed(f"localhost:{port}", n_proc, pid, initialization_timeout=60)
    mesh = sharding.global_scenario_mesh()
    b = inp["x0"].shape[0]
    block = b // n_proc
    lo, hi = pid * block, (pid + 1) * block
    local = _problem(inp, np.float32, lo, hi)
    dmp, g, sc = sharding.assemble_scenarios(local, mesh)
    goal_traj = np.asarray(inp["goal_traj"], np.float32)
    local_traj = sharding.assemble_scenarios(goal_traj[:, lo:hi], mesh, block, axis=1)
    tr = sharding.sharded_rollout(dmp, g, sc, STEPS, DT, goal_traj=local_traj, mesh=mesh)
    # the other way in: every process holds the whole batch
    whole = sharding.sharded_rollout(*_problem(inp, np.float32), STEPS, DT, goal_traj=goal_traj,
                                     mesh=mesh)
    got, got_whole = sharding.gather((tr, whole))
    out = {
        "process_count": jax.process_count(),
        "global_devices": jax.device_count(),
        "local_devices": jax.local_device_count(),
        "mesh_size": mesh.size,
        "x_shard_shape": np.array(tr.x.sharding.shard_shape(tr.x.shape)),
        "x_local_shards": len(tr.x.addressable_shards),
        "x_global_shape": np.array(tr.x.shape),
        "start_spec": str(sc.start.sharding.spec),
        "goal_traj_spec": str(local_traj.sharding.spec),
    }
    for name in ("x", "v", "field", "clearance", "goal"):
        out[name] = getattr(got, name)
        out[f"whole_{name}"] = getattr(got_whole, name)
    np.savez(out_path, **out)
    jax.distributed.shutdown()


if __name__ == "__main__":
    mode, inp_path, out_path = sys.argv[1:4]
    with np.load(inp_path) as f:
        data = dict(f)
    if mode == "devices":
        devices(data, out_path)
    elif mode == "multihost":
        multihost(data, out_path, *map(int, sys.argv[4:7]))
    else:
        raise SystemExit(f"unknown mode {mode!r}")
