"""Sharded rollouts give the single-device result, really split over devices and processes.

The device count is fixed when JAX starts, and this process already started it with one
device, so the sharded runs happen in subprocesses (tests/_sharding_worker.py) with forced
host devices; the references are computed here, on this process's single device.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdmp
from jaxdmp import sharding
from jaxdmp.control import gains
from jaxdmp.rollout import rollout, scenario
from jaxdmp.world import obstacles

WORKER = Path(__file__).with_name("_sharding_worker.py")
STEPS, DT = 30, 0.01  # as in the worker
B, O = 8, 5
FIELDS = ("x", "v", "field", "clearance", "goal")


def _inputs():
    rng = np.random.default_rng(7)
    x0 = rng.uniform(-0.1, 0.1, (B, 3))
    goal = rng.uniform(0.6, 0.9, (B, 3))
    # Obstacles near the straight path, so the steering term is active.
    s = rng.uniform(0.2, 0.8, (B, O, 1))
    centres = x0[:, None] + s * (goal - x0)[:, None] + rng.normal(0, 0.03, (B, O, 3))
    mask = rng.uniform(size=(B, O)) < 0.8
    return dict(
        x0=x0, goal=goal, goal_velocity=rng.normal(0, 0.05, (B, 3)), centres=centres,
        radii=rng.uniform(0.02, 0.06, (B, O)), mask=mask, capacity=np.array(8),
        gamma=rng.uniform(20.0, 40.0, (B,)), n_basis=np.array(10),
        q0=rng.uniform(-0.5, 0.5, (4, 1, 7)), arm_goal=rng.uniform(0.3, 0.5, (4, 1, 3)),
        arm_centres=rng.uniform(0.2, 0.6, (4, 3, 3)), arm_radii=np.full((4, 3), 0.05),
        arm_steps=np.array(5),
        # a goal that circles (float32 run): exercises the time-major goal_traj input
        goal_traj=goal + 0.05 * np.sin(np.arange(STEPS) * DT * 20.0)[:, None, None],
    )


INPUTS = _inputs()


def _problem(dtype):
    c = {k: np.asarray(INPUTS[k], dtype) for k in ("x0", "goal", "goal_velocity", "centres",
                                                   "radii", "gamma")}
    obs = obstacles(jaxdmp.sphere(c["centres"], c["radii"]), mask=INPUTS["mask"], capacity=8)
    sc = scenario(c["x0"], c["goal"], obs, goal_velocity=c["goal_velocity"])
    dmp = jaxdmp.dmp_params(dim=3, n_basis=10, form="simplified", dtype=dtype)
    return dmp, gains(gamma=c["gamma"], dtype=dtype), sc


def _loss(gamma, K, sc, run):
    d = jaxdmp.dmp_params(dim=3, n_basis=10, K=K, form="simplified", dtype=np.float64)
    tr = run(d, gains(gamma=gamma), sc, STEPS, DT)
    return ((tr.x[-1] - tr.goal[-1]) ** 2).sum() + 0.1 * tr.clearance.min(axis=0).sum(), tr


def _reference():
    """Single-device results (this process has one device): float32 and float64 rollouts, the
    tuning gradient, the arm rollout."""
    assert jax.device_count() == 1
    tr = rollout(*_problem(np.float32), STEPS, DT,
                 goal_traj=np.asarray(INPUTS["goal_traj"], np.float32))
    out = {"float32": {k: np.asarray(getattr(tr, k)) for k in FIELDS}}
    dmp, g, sc = _problem(np.float64)
    step = jax.jit(jax.value_and_grad(lambda a, b: _loss(a, b, sc, rollout), argnums=(0, 1),
                                      has_aux=True))
    (_, tr), grads = step(g.gamma, dmp.K)
    out["float64"] = {k: np.asarray(getattr(tr, k)) for k in FIELDS}
    out["grad"] = [np.asarray(v) for v in grads]
    obs = obstacles(jaxdmp.sphere(INPUTS["arm_centres"], INPUTS["arm_radii"]))
    sc = scenario(INPUTS["q0"], INPUTS["arm_goal"], obs)
    d = jaxdmp.dmp_params(dim=3, n_basis=10, form="simplified", dtype=np.float64)
    tr = rollout(d, gains(), sc, int(INPUTS["arm_steps"]), DT, arm=jaxdmp.kinova_gen3_arm())
    out["arm_q"], out["arm_x"] = np.asarray(tr.q), np.asarray(tr.x)
    return out


def _env(n_devices):
    """The worker's environment; n_devices None: the worker sets its own device count."""
    env = dict(os.environ)
    if n_devices is not None:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                            f" --xla_force_host_platform_device_count={n_devices}").strip()
    env["JAX_PLATFORMS"] = "cpu"
    env.pop("JAX_ENABLE_X64", None)
    return env


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


class _Job:
    """A worker subprocess; its output goes to files (a full pipe would block it)."""

    def __init__(self, tmp, name, args, n_devices):
        self.out = tmp / f"{name}.npz"
        self.log = tmp / f"{name}.log"
        with open(self.log, "w") as log:
            self.proc = subprocess.Popen([sys.executable, str(WORKER), *args[:2], str(self.out),
                                          *map(str, args[2:])], env=_env(n_devices),
                                         stdout=log, stderr=subprocess.STDOUT)

    def result(self, deadline):
        try:
            self.proc.wait(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.returncode != 0:
            return f"exit {self.proc.returncode}:\n{self.log.read_text()[-4000:]}"
        with np.load(self.out) as f:
            return dict(f)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Starts every worker at once, computes the references meanwhile (2 cores: compiling
    here overlaps compiling there), then collects the workers' results (or their logs)."""
    tmp = tmp_path_factory.mktemp("sharding")
    np.savez(tmp / "in.npz", **INPUTS)
    inp, port = tmp / "in.npz", _free_port()
    # The devices worker asks for its 4 devices itself, with jaxdmp.sharding.cpu_devices(4).
    jobs = {"devices": _Job(tmp, "devices", ["devices", inp], None)}
    for p in range(2):
        jobs[f"host{p}"] = _Job(tmp, f"host{p}", ["multihost", inp, port, 2, p], 2)
    try:
        ref = _reference()
    finally:
        deadline = time.monotonic() + 240
        results = {k: job.result(deadline) for k, job in jobs.items()}
    return ref, results


def _ok(result):
    assert isinstance(result, dict), result
    return result


@pytest.mark.parametrize("dtype,tol", [("float32", 1e-6), ("float64", 1e-12)])
def test_sharded_rollout_matches_one_device(runs, dtype, tol):
    ref, results = runs
    r = _ok(results["devices"])
    assert r["device_count"] == 4
    assert r[f"{dtype}_dtype"] == dtype  # float32 stays float32 under sharding
    for k in FIELDS:
        got, want = r[f"{dtype}_{k}"], ref[dtype][k]
        assert got.shape == want.shape
        # metres; the clearance also carries NO_CONTACT-sized entries, hence rtol too
        np.testing.assert_allclose(got, want, rtol=tol, atol=tol, err_msg=k)
        # really split: every output is spread over the 4 devices, B / 4 scenarios each
        assert r[f"{dtype}_{k}_devices"] == 4, k
        assert tuple(r[f"{dtype}_{k}_shard_shape"]) == (STEPS, B // 4, *want.shape[2:]), k


def test_gradient_through_sharded_rollout(runs):
    ref, results = runs
    r = _ok(results["devices"])
    want_gamma, want_k = ref["grad"]
    assert np.abs(want_gamma).max() > 0  # the obstacles matter, the gradient is not trivial
    np.testing.assert_allclose(r["grad_gamma"], want_gamma, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(r["grad_K"], want_k, rtol=1e-9, atol=1e-12)
    # the per-scenario gradient stays split like the per-scenario gains
    assert r["grad_gamma_devices"] == 4
    assert r["grad_gamma_spec"] == str(sharding.P(sharding.SCENARIO_AXIS))


def test_sharded_arm_rollout(runs):
    ref, results = runs
    r = _ok(results["devices"])
    assert r["arm_q_devices"] == 4
    np.testing.assert_allclose(r["arm_q"], ref["arm_q"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(r["arm_x"], ref["arm_x"], rtol=1e-12, atol=1e-12)


def test_two_processes_on_localhost(runs):
    ref, results = runs
    want = ref["float32"]
    for p in range(2):  # every process sees the whole global result
        r = _ok(results[f"host{p}"])
        assert (r["process_count"], r["global_devices"], r["local_devices"]) == (2, 4, 2)
        assert r["mesh_size"] == 4
        assert r["start_spec"] == str(sharding.P(sharding.SCENARIO_AXIS))
        assert r["goal_traj_spec"] == str(sharding.P(None, sharding.SCENARIO_AXIS))
        assert tuple(r["x_global_shape"]) == (STEPS, B, 3)
        assert tuple(r["x_shard_shape"]) == (STEPS, B // 4, 3) and r["x_local_shards"] == 2
        for k in FIELDS:
            np.testing.assert_allclose(r[k], want[k], rtol=1e-6, atol=1e-6, err_msg=k)
            np.testing.assert_allclose(r[f"whole_{k}"], want[k], rtol=1e-6, atol=1e-6,
                                       err_msg=k)


# ----------------------------------------------------------------- in this process (1 device)


def test_rule_splits_batched_leaves_only():
    dmp, g, sc = _problem(np.float32)
    mesh = sharding.scenario_mesh()
    d2, g2, sc2 = sharding.shard_scenarios((dmp, g, sc), mesh)
    spec = sharding.P(sharding.SCENARIO_AXIS)
    assert g2.gamma.sharding.spec == spec and g2.beta.sharding.spec == sharding.P()
    assert sc2.start.sharding.spec == spec and sc2.obstacles.capsules.radius.sharding.spec == spec
    assert all(x.sharding.spec == sharding.P() for x in jax.tree.leaves(d2))
    # (3, n_basis) weights are per-DMP, not per-scenario, even when B == 3
    small = scenario(np.zeros((3, 3)), np.ones((3, 3)),
                     obstacles(jaxdmp.sphere(jnp.zeros((3, 2, 3)), 0.1)))
    d3, sc3 = sharding.shard_scenarios((dmp, small), mesh)
    assert d3.weights.sharding.spec == sharding.P() and sc3.goal.sharding.spec == spec
    # time-major inputs (steps, B, ...) split along axis 1
    gt = sharding.shard_scenarios(np.zeros((STEPS, B, 3)), mesh, B, axis=1)
    assert gt.sharding.spec == sharding.P(None, sharding.SCENARIO_AXIS)


def test_cpu_devices_refuses_once_started():
    assert jax.device_count() == 1  # this process started with one CPU device
    assert sharding.cpu_devices(1) == 1  # the count it already has: nothing to do
    with pytest.raises(RuntimeError, match="before the first JAX computation"):
        sharding.cpu_devices(3)
    for bad in (0, -2, 2.0, True, "4"):
        with pytest.raises(ValueError, match="positive int"):
            sharding.cpu_devices(bad)


def test_errors():
    dmp, g, sc = _problem(np.float32)
    fake = jax.sharding.Mesh(np.array(jax.devices() * 3), (sharding.SCENARIO_AXIS,))
    with pytest.raises(ValueError, match="does not split evenly"):
        sharding.shard_scenarios(sc, fake)
    with pytest.raises(ValueError, match="batch_size: required"):
        sharding.shard_scenarios(g, sharding.scenario_mesh())
    one = scenario(np.zeros(3), np.ones(3), obstacles(jaxdmp.sphere(jnp.zeros((2, 3)), 0.1)))
    with pytest.raises(ValueError, match="no batch axis"):
        sharding.sharded_rollout(dmp, g, one, 3, DT)
    with pytest.raises(ValueError, match="mesh"):
        sharding.sharded_rollout(dmp, g, sc, 3, DT, mesh=jax.sharding.Mesh(
            np.array(jax.devices()), ("batch",)))
    with pytest.raises(ValueError, match="process_id"):
        sharding.initialize_distributed("localhost:1", 2, 2)
