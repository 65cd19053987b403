"""Batched rollouts sharded over devices and processes with `jax.sharding`.

A batch of B scenarios is split along a 1-D device mesh whose one axis, "scenarios", runs over
the scenario batch: device i holds scenarios [i B / N, (i + 1) B / N). Everything a scenario
does not own (an unbatched DMP, shared gains, the arm model) is replicated. The rollout is
then the ordinary jitted `jaxdmp.rollout.rollout`; XLA partitions it from the input shardings,
and because scenarios never interact the partitioned program needs no communication at all.

Which leaves are split (the rule `shard_scenarios` and `assemble_scenarios` apply): a leaf is
split along its axis 0 iff it has more axes than the per-scenario ("event") axes of its field
and its axis 0 has the size B of the batch; every other leaf is replicated. Event ranks:

    Scenario: start, goal, goal_velocity 1; obstacle_velocity 2; base 2
    Obstacles: mask 1; capsules a, b 2 (O, 3); radius 1 (O,)
    Capsule (on its own): a, b 1; radius 0
    DMP: K, D, centres, widths 1; weights 2 (dim, n_basis); alpha, tau 0
    Gains and any other array: 0

So `Gains` with a (B,) gamma is split and a scalar one replicated, and a DMP with (3, n_basis)
weights is replicated even when B = 3. A sharding is a placement, not a meaning: a leaf split
that the computation treats as shared still gives the right answer (XLA gathers it), so the
rule only decides where data lives. B must be divisible by the number of devices in the mesh.

Several processes (several machines, or several GPUs with one process each): call
`initialize_distributed` first, in every process, before any other JAX call; then
`global_scenario_mesh()` spans every process's devices, `assemble_scenarios` builds global
arrays from each process's block of scenarios (or `shard_scenarios` from the full batch held
by every process), `sharded_rollout` runs the same program everywhere, and `gather` brings the
global result back to every host as NumPy.
"""

from __future__ import annotations

import dataclasses
import functools
import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jaxdmp import _checks
from jaxdmp.control import ControlConfig, Gains
from jaxdmp.dmp import DMP
from jaxdmp.geometry import Capsule
from jaxdmp.rollout import Scenario, Trajectory, check_rollout_call, check_scenario, rollout
from jaxdmp.world import Obstacles, check_obstacles

__all__ = [
    "SCENARIO_AXIS",
    "cpu_devices",
    "assemble_scenarios",
    "gather",
    "global_scenario_mesh",
    "initialize_distributed",
    "replicate",
    "scenario_batch_size",
    "scenario_mesh",
    "shard_scenarios",
    "sharded_rollout",
]

SCENARIO_AXIS = "scenarios"
"""Name of the mesh axis that the scenario batch is split over."""
_DEFAULT_CONFIG = ControlConfig()

# Per-scenario ("event") axes of each field: a leaf with more axes than these has batch axes.
_EVENT_RANKS = {
    Scenario: dict(start=1, goal=1, goal_velocity=1, obstacle_velocity=2, base=2, obstacles=0),
    Obstacles: dict(capsules=1, mask=1),  # capsules: the obstacle axis O on top of Capsule's
    Capsule: dict(a=1, b=1, radius=0),
    DMP: dict(K=1, D=1, alpha=0, tau=0, weights=2, centres=1, widths=1),
    Gains: dict(gamma=0, beta=0, distance_decay=0, repulsion=0, margin=0, xi=0, d_safe=0,
                d_influence=0),
}


# --------------------------------------------------------------------------- meshes


def _usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def cpu_devices(n: int | None = None) -> int:
    """Makes this process's CPU appear as `n` JAX devices (default: two per usable core).

    On a CPU-only machine JAX has one device, and a batched rollout then runs its many
    small per-step kernels one after another, each on one core or split across cores with a
    barrier per kernel. With several devices, `sharded_rollout` (default mesh: every device)
    gives each device its own slice of the scenario batch and its own stream of kernels,
    with no communication (scenarios never interact). Two devices per core beat one: while
    one stream waits on a kernel launch, the other computes (on the 2-core CI machine, 4
    devices against 2: 1.3x for point DMPs, 1.0-1.1x for Gen3 arms; against one device 1.7-1.9x
    and 1.8x, Gen3 gradients 1.2x; `python -m benchmarks.rollouts`).

    This is JAX's own `jax_num_cpu_devices` option, read when the CPU backend starts: call
    it before the process's first JAX computation. Returns n.

    Raises:
        ValueError: n is not a positive int.
        RuntimeError: the backend already runs with another number of CPU devices.
    """
    if n is None:
        n = 2 * _usable_cores()
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n: expected a positive int, got {n!r}")
    n = int(n)
    if _checks.backend_started():
        have = len(jax.devices("cpu"))
        if have != n:
            raise RuntimeError(
                f"cpu_devices({n}) must run before the first JAX computation of the process "
                f"(the CPU backend already started with {have} device(s)); call it right "
                f"after `import jaxdmp`, or set JAX_NUM_CPU_DEVICES={n} in the environment")
        return n
    jax.config.update("jax_num_cpu_devices", n)
    return n


def scenario_mesh(devices=None) -> Mesh:
    """A 1-D mesh with axis "scenarios" over `devices` (default: every device, all processes).

    Devices are ordered by (process, id) so that each process owns one contiguous block of
    the batch, which `assemble_scenarios` relies on.
    """
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("devices: expected at least one device")
    devices = sorted(devices, key=lambda d: (d.process_index, d.id))
    return Mesh(np.array(devices), (SCENARIO_AXIS,))


def global_scenario_mesh() -> Mesh:
    """The scenario mesh over every device of every process (call `initialize_distributed`
    first when running several processes; with one process this is `scenario_mesh()`)."""
    return scenario_mesh(jax.devices())


def _mesh_or_default(mesh):
    if mesh is None:
        return scenario_mesh()
    if not isinstance(mesh, Mesh) or SCENARIO_AXIS not in mesh.axis_names:
        raise ValueError(f"mesh: expected a jax.sharding.Mesh with an axis {SCENARIO_AXIS!r} "
                         "(see jaxdmp.sharding.scenario_mesh)")
    return mesh


def _n_shards(mesh: Mesh) -> int:
    return int(mesh.shape[SCENARIO_AXIS])


# --------------------------------------------------------------------------- the rule


def _map_fields(tree, fn, extra: int = 0):
    """Applies fn(leaf, event_rank) to every array leaf, with the event rank of its field."""

    def visit(node, rank):
        ranks = _EVENT_RANKS.get(type(node))
        if ranks is None:
            return node if node is None else fn(node, rank)
        changes = {}
        for f in dataclasses.fields(node):
            if f.metadata.get("static", False) or f.name not in ranks:
                continue
            value = getattr(node, f.name)
            sub = ranks[f.name] + rank
            changes[f.name] = (None if value is None else
                               visit(value, sub) if type(value) in _EVENT_RANKS else
                               jax.tree.map(lambda x, r=sub: fn(x, r), value))
        return dataclasses.replace(node, **changes)

    return jax.tree.map(lambda x: visit(x, extra), tree,
                        is_leaf=lambda x: type(x) in _EVENT_RANKS)


def _is_batched(x, rank: int, batch: int, axis: int = 0) -> bool:
    shape = np.shape(x)
    return len(shape) > rank + axis and shape[axis] == batch


def _find_scenario(tree):
    found = [x for x in jax.tree.leaves(tree, is_leaf=lambda x: isinstance(x, Scenario))
             if isinstance(x, Scenario)]
    return found[0] if found else None


def scenario_batch_size(scenario: Scenario, arm: bool | None = None) -> int:
    """Size B of the scenario axis (axis 0): the leading dimension of the broadcast of
    `start`, `goal` and the obstacles' batch shapes.

    `arm`: True when `start` is (B, A, dof) joints (the arm axis A is then not a batch axis),
    False for a free point (B, 3); None guesses from `start.shape[-1] != 3` or a base.
    Raises ValueError when the scenario has no batch axis.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError("scenario: expected jaxdmp.Scenario (see jaxdmp.scenario)")
    if arm is None:
        arm = np.shape(scenario.start)[-1] != 3 or scenario.base is not None
    k = 2 if arm else 1
    lead = np.broadcast_shapes(np.shape(scenario.start)[:-k], np.shape(scenario.goal)[:-k],
                               np.shape(scenario.obstacles.mask)[:-1])
    if not lead:
        raise ValueError("scenario: no batch axis to shard (start is "
                         f"{np.shape(scenario.start)}, goal {np.shape(scenario.goal)}); "
                         "stack the scenarios along a leading axis")
    return int(lead[0])


def _batch_or_infer(tree, batch_size):
    if batch_size is not None:
        return _checks.as_int("batch_size", batch_size, minimum=1)
    sc = _find_scenario(tree)
    if sc is None:
        raise ValueError("batch_size: required when the tree holds no jaxdmp.Scenario")
    return scenario_batch_size(sc)


def _check_divisible(batch: int, mesh: Mesh, what: str = "batch"):
    n = _n_shards(mesh)
    if batch % n:
        raise ValueError(f"{what} of {batch} scenarios does not split evenly over the {n} "
                         f"devices of mesh axis {SCENARIO_AXIS!r}; pad it to a multiple of {n} "
                         "(e.g. repeat the last scenario and drop its results) or use fewer "
                         "devices")


def _spec(x, rank, batch, axis):
    if _is_batched(x, rank, batch, axis):
        return P(*([None] * axis), SCENARIO_AXIS)
    return P()


def _place(x, sharding: NamedSharding):
    """x on `sharding`; a host value held whole by every process (the multi-process case) is
    cut into this process's shards; under a user's jit/grad a constraint does the same."""
    if not _checks.is_concrete(x):
        return jax.lax.with_sharding_constraint(x, sharding)
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        return x if x.sharding == sharding else jax.device_put(x, sharding)
    if sharding.is_fully_addressable:
        return jax.device_put(x, sharding)
    host = np.asarray(x)
    return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])


# --------------------------------------------------------------------------- placing trees


def shard_scenarios(tree, mesh: Mesh | None = None, batch_size: int | None = None, *,
                    axis: int = 0):
    """Places a pytree (Scenario, Gains, DMP, tuples of them, ...) on `mesh`: leaves with a
    batch axis of size B are split over the "scenarios" axis, the rest replicated (see the
    module docstring for the rule).

    Args:
        tree: any pytree; jaxdmp types are split by the event ranks of their fields.
        mesh: a mesh with a "scenarios" axis (default: `scenario_mesh()`, every device).
        batch_size: B; default the batch size of the first Scenario in `tree`.
        axis: the batch axis of the leaves, 0 (1 for time-major inputs such as goal_traj).

    With several processes every process must pass the same full batch (for a batch spread
    over processes use `assemble_scenarios`).

    Returns:
        the same tree with every array a `jax.Array` on `mesh`.
    """
    axis = _checks.as_int("axis", axis, minimum=0, maximum=1)
    mesh = _mesh_or_default(mesh)
    batch = _batch_or_infer(tree, batch_size)
    _check_divisible(batch, mesh)
    return _map_fields(tree, lambda x, r: _place(
        x, NamedSharding(mesh, _spec(x, r, batch, axis))))


def replicate(tree, mesh: Mesh | None = None):
    """Every array leaf of `tree` (e.g. an Arm) copied whole to every device of `mesh`."""
    mesh = _mesh_or_default(mesh)
    rep = NamedSharding(mesh, P())
    return jax.tree.map(lambda x: _place(x, rep), tree)


def assemble_scenarios(local_tree, mesh: Mesh | None = None,
                       local_batch_size: int | None = None, *, axis: int = 0):
    """Global arrays from each process's own block of scenarios.

    Process p passes scenarios [p b, (p + 1) b) of a global batch of B = b * processes (the
    same b everywhere; blocks follow the mesh's device order, which `scenario_mesh` sorts by
    process). Leaves without a batch axis (by the module's rule, with B = b) must be equal in
    every process and are replicated.

    Args:
        local_tree: pytree holding this process's b scenarios on axis `axis`.
        mesh: the global mesh (default `global_scenario_mesh()`).
        local_batch_size: b; default the batch of the first Scenario in `local_tree`.
        axis: the batch axis, 0 (1 for time-major inputs such as goal_traj).

    Returns:
        the tree with global `jax.Array`s: batched leaves with B on `axis`, split over
        "scenarios", the rest replicated.
    """
    mesh = global_scenario_mesh() if mesh is None else _mesh_or_default(mesh)
    local = _batch_or_infer(local_tree, local_batch_size)
    n_local = sum(d.process_index == jax.process_index() for d in mesh.devices.flat)
    if n_local == 0 or _n_shards(mesh) % n_local:
        raise ValueError(f"mesh: this process owns {n_local} of its {_n_shards(mesh)} devices; "
                         "expected the same positive number in every process")
    if local % n_local:
        raise ValueError(f"local batch of {local} scenarios does not split evenly over this "
                         f"process's {n_local} devices")
    total = local * (_n_shards(mesh) // n_local)

    def put(x, rank):
        spec = _spec(x, rank, local, axis)
        if spec == P():
            return _place(x, NamedSharding(mesh, spec))
        host = np.asarray(x)
        shape = (*host.shape[:axis], total, *host.shape[axis + 1:])
        return jax.make_array_from_process_local_data(NamedSharding(mesh, spec), host, shape)

    return _map_fields(local_tree, put)


def gather(tree):
    """The whole value of every (possibly global, sharded) array in `tree` as NumPy, on every
    process (`multihost_utils.process_allgather`; a plain `np.asarray` with one process)."""
    from jax.experimental import multihost_utils

    if jax.process_count() == 1:
        return jax.tree.map(np.asarray, tree)
    return multihost_utils.process_allgather(tree, tiled=True)


# --------------------------------------------------------------------------- rollouts


@functools.partial(jax.jit, static_argnames=("steps", "dt", "config", "mesh", "batch"))
def _sharded_rollout_jit(arm, dmp, g, sc, goal_traj, obstacle_traj, *, steps, dt, config, mesh,
                         batch):
    # Values were checked outside (they may live on other hosts); inside jit `rollout` checks
    # shapes only. The constraint pins the outputs' layout to (steps, B / N per device, ...).
    tr = rollout(dmp, g, sc, steps, dt, arm=arm, config=config, goal_traj=goal_traj,
                 obstacle_traj=obstacle_traj)
    out = NamedSharding(mesh, P(None, SCENARIO_AXIS))
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, out)
                        if _is_batched(x, 0, batch, 1) else x, tr)


def _check_local_values(name, x):
    if _checks.is_concrete(x) and isinstance(x, jax.Array) and not x.is_fully_addressable:
        return  # lives on several hosts: the process that built it checked it
    _checks.check_finite(name, x)


def sharded_rollout(dmp: DMP, gains: Gains, scenario: Scenario, steps: int, dt: float, *,
                    arm=None, config: ControlConfig = _DEFAULT_CONFIG, goal_traj=None,
                    obstacle_traj: Obstacles | None = None,
                    mesh: Mesh | None = None) -> Trajectory:
    """`jaxdmp.rollout.rollout` with the scenario batch split over the devices of `mesh`.

    The arguments are `rollout`'s (the scenario needs a leading batch axis B divisible by the
    number of devices), plus `mesh`. Inputs may be host arrays, single-device arrays, or
    global arrays from `shard_scenarios` / `assemble_scenarios` (then no data moves).

    Args:
        dmp: as `rollout`.
        gains: as `rollout`.
        scenario: as `rollout`, with a leading batch axis B divisible by the device count.
        steps: as `rollout`.
        dt: as `rollout` (concrete: it is compiled into the program).
        arm: as `rollout`.
        config: as `rollout`.
        goal_traj: as `rollout`.
        obstacle_traj: as `rollout`.
        mesh: a mesh with a "scenarios" axis (default: every device of every process).

    Returns:
        Trajectory, time-major (steps, B, ...), each array split along axis 1 over the mesh.
        With several processes its arrays are global; `gather` them to read them.
    """
    steps, dt = check_rollout_call(dmp, gains, scenario, steps, dt, arm, config)
    if not _checks.is_concrete(dt):
        raise TypeError("dt: sharded_rollout compiles dt into the program: pass a concrete "
                        "number, not a traced value")
    check_scenario(scenario, arm, config)  # values only where this process can read them
    if not isinstance(config, ControlConfig):
        raise TypeError(f"config: expected jaxdmp.ControlConfig, got {type(config).__name__}")
    mesh = _mesh_or_default(mesh)
    batch = scenario_batch_size(scenario, arm=arm is not None)
    _check_divisible(batch, mesh)
    if goal_traj is not None:
        _check_local_values("goal_traj", _checks.as_array("goal_traj", goal_traj))
    if obstacle_traj is not None:
        if not isinstance(obstacle_traj, Obstacles):
            raise ValueError(f"obstacle_traj: expected Obstacles with a leading axis of {steps}")
        if all(not _checks.is_concrete(x) or not isinstance(x, jax.Array)
               or x.is_fully_addressable for x in jax.tree.leaves(obstacle_traj)):
            check_obstacles(obstacle_traj, "obstacle_traj")
    dmp, gains, scenario = shard_scenarios((dmp, gains, scenario), mesh, batch)
    goal_traj = shard_scenarios(goal_traj, mesh, batch, axis=1)
    obstacle_traj = shard_scenarios(obstacle_traj, mesh, batch, axis=1)
    arm = replicate(arm, mesh)
    return _sharded_rollout_jit(arm, dmp, gains, scenario, goal_traj, obstacle_traj,
                                steps=int(steps), dt=float(dt), config=config, mesh=mesh,
                                batch=batch)


# --------------------------------------------------------------------------- processes


def initialize_distributed(coordinator_address: str, num_processes: int, process_id: int,
                           local_device_ids=None, cpu_collectives: str | None = "gloo",
                           initialization_timeout: int = 300):
    """Joins this process to a multi-process JAX job (`jax.distributed.initialize`).

    Call it in every process, before any other JAX call (device lists, arrays, jit).

    Args:
        coordinator_address: "host:port" of process 0, reachable from every process.
        num_processes: how many processes take part.
        process_id: this process's rank in [0, num_processes).
        local_device_ids: the local devices this process drives (e.g. one GPU each:
            [local_rank]); None for all of them.
        cpu_collectives: collectives for the CPU backend ("gloo", JAX's default for CPU, or
            "mpi"); None leaves the setting alone. Irrelevant on GPU/TPU (NCCL/ICI).
        initialization_timeout: seconds to wait for every process to connect.

    On a cluster with a scheduler (Slurm, Open MPI, Kubernetes with TPUs), plain
    `jax.distributed.initialize()` finds these values itself.
    """
    if not isinstance(coordinator_address, str):
        raise TypeError(f"coordinator_address: expected 'host:port', got "
                        f"{type(coordinator_address).__name__}")
    num_processes = _checks.as_int("num_processes", num_processes, minimum=1)
    process_id = _checks.as_int("process_id", process_id, minimum=0, maximum=num_processes - 1)
    initialization_timeout = _checks.as_int("initialization_timeout", initialization_timeout,
                                            minimum=1)
    if jax.distributed.is_initialized():
        raise RuntimeError("jax.distributed is already initialized in this process")
    if cpu_collectives is not None:
        jax.config.update("jax_cpu_collectives_implementation", cpu_collectives)
    jax.distributed.initialize(coordinator_address=coordinator_address,
                               num_processes=int(num_processes), process_id=int(process_id),
                               local_device_ids=local_device_ids,
                               initialization_timeout=initialization_timeout)
