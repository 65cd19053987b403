"""Validation in MuJoCo: the library's arm and obstacles replayed and driven in a MuJoCo model.

An optional module (extra `[mujoco]`, the `mujoco` package); `import jaxdmp` never imports it.
MuJoCo is the independent check of the library's capsule world: it collides the link meshes
(as their convex hulls) of a model such as MuJoCo Menagerie's Kinova Gen3
(`../shared/reference/kinova_gen3_official/mjcf/scene.xml`, Kinova's own meshes).

- `scene(arm, mjcf_path, obstacles)`: the model plus the obstacles as mocap geoms (spheres,
  capsules; they can move) and static geoms (boxes; ellipsoids; other superquadrics as
  surface meshes, which MuJoCo collides as their convex hulls: inside the solid, so MuJoCo's
  distance to one is at least the exact one), the library's links mapped to bodies, and the
  measured agreement of the library's FK with MuJoCo's body poses.
- `replay(scene, trajectory)`: per step MuJoCo's arm-obstacle contacts and `mj_geomDistance`
  per link, beside the library's per-link distance (capsule model, `jaxdmp.monitor`).
- `closed_loop(scene, controller, steps, rate_hz)`: MuJoCo's servos plus gravity compensation
  track a `jaxdmp.Controller` fed with MuJoCo's measured q, qd at every control tick.

MuJoCo skips contacts between two bodies fixed to the world, so a link welded to it (the
Gen3's base_link) reports no contact with a (mocap) obstacle; its distance is still measured
(`Report.penetrating` counts negative distances on every link). Units: m, rad, s.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Mapping, Sequence

import jax
import mujoco
import numpy as np

from jaxdmp import solids
from jaxdmp.geometry import Capsule
from jaxdmp.monitor import MonitorConfig, monitor
from jaxdmp.superquadrics import surface_mesh
from jaxdmp.world import Obstacles
from jaxdmp.world import obstacles as _obstacle_set

__all__ = ["ClosedLoopResult", "Report", "Scene", "closed_loop", "replay", "scene"]

_PARK = 1e3  # m: where a masked-out obstacle waits
_CAPSULE, _SPHERE = mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_SPHERE
_BOX, _ELLIPSOID, _MESH = (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                           mujoco.mjtGeom.mjGEOM_MESH)
MESH_RINGS = 24  # a non-elliptic superquadric's surface mesh: `surface_mesh(..., m)`


@dataclasses.dataclass
class Scene:
    """A MuJoCo model of an arm and one scene's obstacles (build it with `scene`).

    Attributes:
        model, data: the compiled `mujoco.MjModel` and an `MjData` of it (at rest, q = 0).
        arm: the library's arm; link_names: its (L,) links.
        link_bodies: (L,) MuJoCo body id per link (-1: not in the model); link_geoms: per
            link its collision geom ids.
        qpos_index, dof_index, actuators: (dof,) the arm's joints in qpos / qvel, and the
            actuator of each (-1: none).
        obstacles: Capsule (O,) as given (float64 NumPy); mask: (O,) bool, present ones (only
            those have geoms); obstacle_geoms, obstacle_mocap: (O,) ids (-1: none).
        fk_position_error, fk_rotation_error: largest difference (m, rad) between the
            library's link poses and MuJoCo's body poses at the checked configurations.
        distmax: m, the range of the distance queries (farther: reported as distmax).
        solids: None, or the present boxes and superquadrics (static world geoms) as an
            Obstacles without capsules (`jaxdmp.obstacles` of them); solid_geoms: their geom
            ids, boxes first, in the order of their blocks.
    """

    model: object
    data: object
    arm: object
    link_names: tuple
    link_bodies: np.ndarray
    link_geoms: tuple
    qpos_index: np.ndarray
    dof_index: np.ndarray
    actuators: np.ndarray
    obstacles: Capsule
    mask: np.ndarray
    obstacle_geoms: np.ndarray
    obstacle_mocap: np.ndarray
    fk_position_error: float
    fk_rotation_error: float
    distmax: float
    solids: Obstacles | None = None
    solid_geoms: tuple = ()


def _dtype():
    return np.float64 if jax.config.jax_enable_x64 else np.float32


def _obstacle_arrays(obstacles):
    """(a (O, 3), b (O, 3), r (O,), mask (O,)) float64 NumPy from Obstacles, Capsule or None:
    the capsule block (the solids: `_solid_arrays`)."""
    if obstacles is None:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool)
    if isinstance(obstacles, Obstacles):
        caps, mask = obstacles.capsules, np.asarray(obstacles.mask)
    elif isinstance(obstacles, Capsule):
        caps, mask = obstacles, None
    else:
        raise TypeError("obstacles: expected jaxdmp.Obstacles, a Capsule (O,) or None, got "
                        f"{type(obstacles).__name__}")
    a, b = np.asarray(caps.a, np.float64), np.asarray(caps.b, np.float64)
    if a.ndim != 2 or a.shape[-1] != 3 or b.shape != a.shape:
        raise ValueError(f"obstacles: expected one scene's obstacles, (O, 3) endpoints, got "
                         f"{a.shape}; pick a scene of a batch first")
    r = np.broadcast_to(np.asarray(caps.radius, np.float64), a.shape[:-1])
    mask = np.ones(len(r), bool) if mask is None else np.broadcast_to(mask, r.shape)
    if not (np.all(np.isfinite(a[mask])) and np.all(np.isfinite(b[mask]))
            and np.all(r[mask] >= 0)):
        raise ValueError("obstacles: endpoints must be finite and radii non-negative")
    return a, b, r, np.asarray(mask, bool)


def _solid_arrays(obstacles):
    """The present boxes and superquadrics of one scene's Obstacles: (an Obstacles holding
    them alone, or None; [(kind, fields as float64 NumPy)] in block order)."""
    if not isinstance(obstacles, Obstacles) or not solids.present(obstacles):
        return None, []
    keep, found = {}, []
    for kind in solids.present(obstacles):
        prims = getattr(obstacles, kind.plural)
        mask = np.asarray(getattr(obstacles, kind.mask_field), bool)
        if mask.ndim != 1:
            raise ValueError(f"obstacles: expected one scene's {kind.plural}, shape (K,), got "
                             f"{mask.shape}; pick a scene of a batch first")
        fields = [np.asarray(v, np.float64)[mask] for v in kind.fields(prims)]
        if not all(np.all(np.isfinite(v)) for v in fields):
            raise ValueError(f"obstacles: {kind.plural} must be finite")
        if len(fields[0]):
            keep[kind.plural] = kind.cls(*fields)
            found += [(kind, tuple(v[i] for v in fields)) for i in range(len(fields[0]))]
    if not found:
        return None, []
    return _obstacle_set(None, **keep), found


def _add_solid(spec, name, kind, fields):
    """A static world geom for one box or superquadric (`_solid_arrays` fields)."""
    center, rotation, *shape = fields
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation).ravel())
    rgba = [0.9, 0.3, 0.2, 0.6]
    if kind is solids.BOX:
        return spec.worldbody.add_geom(name=name, type=_BOX, size=shape[0], pos=center,
                                       quat=quat, rgba=rgba)
    semi, expo = shape
    if np.allclose(expo, 1.0):
        return spec.worldbody.add_geom(name=name, type=_ELLIPSOID, size=semi, pos=center,
                                       quat=quat, rgba=rgba)
    verts, faces = surface_mesh(semi, expo, MESH_RINGS)
    spec.add_mesh(name=name, uservert=verts.ravel(), userface=faces.astype(np.int32).ravel())
    return spec.worldbody.add_geom(name=name, type=_MESH, meshname=name, pos=center,
                                   quat=quat, rgba=rgba)


def _obstacle_pose(a, b):
    """(centre (3,), quaternion (w, x, y, z) turning +z onto b - a, half length) of a-b."""
    d = b - a
    half = 0.5 * float(np.linalg.norm(d))
    u = d / (2 * half) if half > 0 else np.array([0.0, 0.0, 1.0])
    q = np.array([1.0 + u[2], -u[1], u[0], 0.0]) if u[2] > -1 + 1e-12 else np.eye(4)[1]
    return 0.5 * (a + b), q / np.linalg.norm(q), half


def _pose_error(lib, xpos, xmat):
    """(position, rotation) errors between (..., 4, 4) poses and MuJoCo's xpos, xmat."""
    dp = np.linalg.norm(lib[..., :3, 3] - xpos, axis=-1)
    # ||R1 - R2||_F = 2 sqrt(2) sin(theta / 2): the rotation angle without arccos.
    fro = np.linalg.norm(lib[..., :3, :3] - xmat.reshape(*xmat.shape[:-1], 3, 3), axis=(-2, -1))
    return float(np.max(dp)), float(np.max(2 * np.arcsin(np.minimum(fro / (2 * np.sqrt(2)), 1))))


def scene(arm, mjcf_path, obstacles=None, link_bodies: Mapping | Sequence | None = None,
          exclude=(("base_link", "shoulder_link"),), joints: Sequence[str] | None = None,
          gravity_compensation: bool = True, distmax: float = 1.0,
          check_configurations: int = 8, seed: int = 0) -> Scene:
    """A MuJoCo model of `arm` (from `mjcf_path`) with `obstacles` as mocap geoms.

    Args:
        arm: the library's arm (`jaxdmp.kinova_gen3_arm()`, any Arm or FunctionalArm); its
            base pose places the model's root link.
        mjcf_path: the MuJoCo model (MJCF) of the same robot, loaded with `mujoco.MjSpec`.
        obstacles: one scene's obstacles: jaxdmp.Obstacles (O,) (masked entries get no geom),
            a Capsule (O,), or None. Each capsule becomes a mocap body with a sphere (a == b)
            or a capsule geom, which `replay` and `closed_loop` move; each present box and
            superquadric a static world geom (a box, an ellipsoid where both exponents are
            1, else a `MESH_RINGS` surface mesh).
        link_bodies: body per library link, {link name: body name or None} or a sequence of
            L names (None: not in the model). Default: the body of the link's name.
        exclude: (body, body) name pairs whose contacts MuJoCo skips (the Gen3's base_link
            and shoulder_link hulls overlap at every pose).
        joints: the model's joint names for q, in order (default: the arm's joint names
            where the model has them all, else the model's first `arm.dof` joints).
        gravity_compensation: `gravcomp` = 1 on the arm's bodies (for `closed_loop`).
        distmax: m, the range of the distance queries.
        check_configurations: random configurations (plus q = 0) of the FK check.
        seed: the seed of those random configurations.
    """
    spec = mujoco.MjSpec.from_file(str(mjcf_path))
    names = tuple(arm.link_names)
    if link_bodies is None:
        bnames = tuple(n if spec.body(n) is not None else None for n in names)
    elif isinstance(link_bodies, Mapping):
        bnames = tuple(link_bodies.get(n, n) for n in names)
    else:
        bnames = tuple(link_bodies)
    if len(bnames) != len(names):
        raise ValueError(f"link_bodies: expected {len(names)} entries, got {len(bnames)}")
    for n in bnames:
        if n is not None and spec.body(n) is None:
            raise ValueError(f"link_bodies: no body {n!r} in {mjcf_path}")
    if all(n is None for n in bnames):
        raise ValueError(f"link_bodies: none of the links {names} is a body of {mjcf_path}")
    for b1, b2 in exclude:
        spec.add_exclude(bodyname1=b1, bodyname2=b2)
    for n in bnames:
        if n is not None and gravity_compensation:
            spec.body(n).gravcomp = 1.0
    base = np.asarray(arm.base, np.float64)
    if not np.allclose(base, np.eye(4)):
        root, quat = spec.body(next(n for n in bnames if n is not None)), np.zeros(4)
        mujoco.mju_mat2Quat(quat, base[:3, :3].ravel())
        root.pos, root.quat = base[:3, 3], quat
    a, b, r, mask = _obstacle_arrays(obstacles)
    solid_world, solid_list = _solid_arrays(obstacles)
    solid_names = [f"jaxdmp_{kind.name}_{i}" for i, (kind, _) in enumerate(solid_list)]
    for name, (kind, fields) in zip(solid_names, solid_list):
        _add_solid(spec, name, kind, fields)
    for k in np.flatnonzero(mask):
        centre, quat, half = _obstacle_pose(a[k], b[k])
        body = spec.worldbody.add_body(name=f"jaxdmp_obstacle_{k}", mocap=True, pos=centre,
                                       quat=quat)
        body.add_geom(name=f"jaxdmp_obstacle_{k}", type=_CAPSULE if half > 0 else _SPHERE,
                      size=[max(r[k], 1e-9), half, 0], rgba=[0.9, 0.3, 0.2, 0.6])
    model = spec.compile()
    data = mujoco.MjData(model)

    bodies = np.array([-1 if n is None else model.body(n).id for n in bnames])
    collides = (model.geom_contype | model.geom_conaffinity) > 0
    link_geoms = tuple(() if i < 0 else tuple(int(g) for g in np.flatnonzero(
        (model.geom_bodyid == i) & collides)) for i in bodies)
    if joints is None:
        own = tuple(getattr(getattr(arm, "chain", None), "joint_names", ()))
        have = [model.joint(i).name for i in range(model.njnt)]
        joints = own if own and all(j in have for j in own) else have[:arm.dof]
    if len(joints) != arm.dof:
        raise ValueError(f"joints: the arm has {arm.dof} joints, the model maps {len(joints)}")
    jid = np.array([model.joint(j).id for j in joints])
    act = np.full(arm.dof, -1)
    for i in range(model.nu):
        hit = np.flatnonzero(jid == model.actuator_trnid[i, 0])
        if model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT and hit.size:
            act[hit[0]] = i
    ogeom, omocap = np.full(len(r), -1), np.full(len(r), -1)
    for k in np.flatnonzero(mask):
        ogeom[k] = model.geom(f"jaxdmp_obstacle_{k}").id
        omocap[k] = model.body_mocapid[model.body(f"jaxdmp_obstacle_{k}").id]

    # FK agreement at q = 0 and at random configurations within the limits.
    lo = np.where(np.asarray(arm.limited), np.asarray(arm.q_lower, np.float64), -np.pi)
    hi = np.where(np.asarray(arm.limited), np.asarray(arm.q_upper, np.float64), np.pi)
    qs = np.concatenate([np.zeros((1, arm.dof)), np.random.default_rng(seed).uniform(
        lo, hi, (int(check_configurations), arm.dof))])
    on = bodies >= 0
    lib = np.asarray(arm.link_poses(qs.astype(_dtype())), np.float64)[:, on]  # (n, L', 4, 4)
    xpos, xmat = np.zeros((len(qs), on.sum(), 3)), np.zeros((len(qs), on.sum(), 9))
    for i, q in enumerate(qs):
        data.qpos[model.jnt_qposadr[jid]] = q
        mujoco.mj_kinematics(model, data)
        xpos[i], xmat[i] = data.xpos[bodies[on]], data.xmat[bodies[on]]
    dp, dr = _pose_error(lib, xpos, xmat)
    mujoco.mj_resetData(model, data)
    return Scene(model, data, arm, names, bodies, link_geoms, model.jnt_qposadr[jid].copy(),
                 model.jnt_dofadr[jid].copy(), act, Capsule(a, b, r), mask, ogeom, omocap,
                 dp, dr, float(distmax), solid_world,
                 tuple(int(model.geom(n).id) for n in solid_names))


# ------------------------------------------------------------------------------- replay


@dataclasses.dataclass
class Report:
    """MuJoCo beside the library along a trajectory (T steps, L links).

    Attributes:
        mujoco_distance: (T, L) per link the smallest `mj_geomDistance` over its geoms and the
            obstacles, m (at most distmax; NaN for links not in the model).
        library_distance: (T, L) per link the library's signed distance to its nearest
            obstacle (capsule model, `jaxdmp.monitor`), m (inf: no obstacle).
        contacts: (T,) MuJoCo's arm-obstacle contacts with penetration (dist < 0).
        contact_links: (T, L) bool: the link is in such a contact.
        penetrating: (T,) links whose MuJoCo distance is negative (base links included).
        first_contact: first step with a contact or a penetrating link; None: none.
        min_mujoco_distance, min_library_distance: over steps and links, m.
        worst_gap: min over steps and links of mujoco_distance - min(library_distance,
            distmax), m: >= 0 (to the fit's tolerance) when the capsules enclose the meshes.
    """

    mujoco_distance: np.ndarray
    library_distance: np.ndarray
    contacts: np.ndarray
    contact_links: np.ndarray
    penetrating: np.ndarray
    first_contact: int | None
    min_mujoco_distance: float
    min_library_distance: float
    worst_gap: float


def _set_obstacles(sc: Scene, model, data, a, b, mask):
    """Moves the mocap obstacles to endpoints a, b (O, 3); masked ones are parked far away.
    A capsule may turn and change length (the model's geom size follows)."""
    for k in np.flatnonzero(sc.mask):
        m, g = sc.obstacle_mocap[k], sc.obstacle_geoms[k]
        if not mask[k]:
            data.mocap_pos[m] = _PARK * (1.0 + k)
            continue
        centre, quat, half = _obstacle_pose(a[k], b[k])
        if (half > 0) != (model.geom_type[g] == _CAPSULE):
            raise ValueError(f"obstacles: obstacle {k} cannot turn from a sphere into a "
                             "capsule or back")
        if half > 0 and half != model.geom_size[g, 1]:
            rad = model.geom_size[g, 0]
            model.geom_size[g, 1], model.geom_rbound[g] = half, rad + half
            model.geom_aabb[g] = (0, 0, 0, rad, rad, rad + half)
        data.mocap_pos[m], data.mocap_quat[m] = centre, quat


def _contacts(sc: Scene, data, present):
    """(links in contact (L,) bool, count) of MuJoCo's arm-obstacle contacts with dist < 0."""
    links = np.zeros(len(sc.link_names), bool)
    if data.ncon == 0 or not present:
        return links, 0
    geom = data.contact.geom[: data.ncon]
    hit = (data.contact.dist[: data.ncon] < 0) & np.isin(geom, present).any(axis=1)
    on_link = [hit & np.isin(geom, gs).any(axis=1) for gs in sc.link_geoms]
    for i, h in enumerate(on_link):
        links[i] = bool(np.any(h))
    return links, int(np.sum(np.any(on_link, axis=0)))


def _measure(sc: Scene, model, data, mask):
    """(per-link distance (L,), links in contact (L,), contact count) at the current state."""
    present = [int(sc.obstacle_geoms[k]) for k in np.flatnonzero(sc.mask & mask)]
    present += list(sc.solid_geoms)
    dist = np.full(len(sc.link_names), np.nan)
    for i, geoms in enumerate(sc.link_geoms):
        if geoms:
            dist[i] = min((mujoco.mj_geomDistance(model, data, g, o, sc.distmax, None)
                           for g in geoms for o in present), default=sc.distmax)
    return dist, *_contacts(sc, data, present)


def _obstacle_steps(sc: Scene, steps: int, obstacles, obstacle_velocity, dt):
    """Per-step obstacle endpoints a, b (T, O, 3) and mask (T, O)."""
    a, b, r, mask = sc.obstacles.a, sc.obstacles.b, sc.obstacles.radius, sc.mask
    if obstacles is not None:
        if not isinstance(obstacles, Obstacles) or np.shape(obstacles.mask) != (steps, len(r)):
            raise ValueError(f"obstacles: expected Obstacles of shape ({steps}, {len(r)})")
        mt = np.asarray(obstacles.mask) & mask
        rt = np.broadcast_to(np.asarray(obstacles.capsules.radius), mt.shape)
        if not np.allclose(rt[mt], np.broadcast_to(r, mt.shape)[mt]):
            raise ValueError("obstacles: the radii must stay those of the scene")
        return (np.asarray(obstacles.capsules.a, np.float64),
                np.asarray(obstacles.capsules.b, np.float64), mt)
    shift = np.zeros((steps, 1, 1))
    if obstacle_velocity is not None:
        vel = np.asarray(obstacle_velocity, np.float64)
        if vel.shape != a.shape:
            raise ValueError(f"obstacle_velocity: expected shape {a.shape}, got {vel.shape}")
        if dt is None:
            raise ValueError("dt: needed with obstacle_velocity")
        shift = np.arange(steps)[:, None, None] * dt * vel
    return a + shift, b + shift, np.broadcast_to(mask, (steps, len(r)))


def _library_distance(sc: Scene, q, a, b, mask):
    """(T, L) the library's per-link distance to the nearest obstacle (capsule model): the
    capsules of each step and the static solids."""
    if not np.any(mask) and sc.solids is None:
        return np.full((len(q), len(sc.link_names)), np.inf)
    # Steps padded to a multiple of 256 and obstacles to one of 8 (masked): one compiled
    # monitor serves most replays.
    (steps, n), dt = mask.shape, _dtype()
    pt, po = -steps % 256, -n % 8
    pad = lambda v, *rest: np.pad(v, [(0, pt), (0, po), *rest]).astype(  # noqa: E731
        v.dtype if v.dtype == bool else dt)
    r = np.broadcast_to(np.asarray(sc.obstacles.radius), mask.shape)
    obs = Obstacles(Capsule(pad(a, (0, 0)), pad(b, (0, 0)), pad(r)), pad(np.asarray(mask)))
    if sc.solids is not None:  # static: one block broadcast over the steps
        obs = dataclasses.replace(obs, **{f: jax.tree.map(lambda v: np.asarray(v).astype(
            v.dtype if v.dtype == bool else dt), getattr(sc.solids, f))
            for kind in solids.present(sc.solids) for f in (kind.plural, kind.mask_field)})
    qp = np.pad(q, [(0, pt), (0, 0)], mode="edge").astype(dt)
    res = monitor(sc.arm, qp[:, None, :], obs,
                  config=MonitorConfig(self_collision=False, arm_arm=False))
    d = np.asarray(res.obstacle.separation.distance[:steps, 0, :], np.float64)
    if sc.solids is not None:
        return d
    return np.where(np.any(mask, axis=-1, keepdims=True), d, np.inf)


def replay(sc: Scene, trajectory, obstacles: Obstacles | None = None, obstacle_velocity=None,
           dt: float | None = None) -> Report:
    """Replays joint positions in MuJoCo (`mj_forward` per step): contacts and distances
    beside the library's at the same q and obstacle poses.

    Args:
        sc: a Scene.
        trajectory: (T, dof) joint positions, rad, or a `jaxdmp.Trajectory` of one scene
            (q of shape (T, dof) or (T, 1, dof)).
        obstacles: optional Obstacles (T, O): the scene's obstacles at each step (same radii).
        obstacle_velocity: optional (O, 3) m/s with dt (s): the obstacles translate by
            step * dt * velocity (the library's `Scenario.obstacle_velocity`).
    """
    q = np.asarray(getattr(trajectory, "q", trajectory), np.float64)
    if q.ndim == 3 and q.shape[1] == 1:
        q = q[:, 0]
    if q.ndim != 2 or q.shape[1] != sc.arm.dof or not np.all(np.isfinite(q)):
        raise ValueError(f"trajectory: expected finite (T, {sc.arm.dof}) joint positions, got "
                         f"shape {q.shape}")
    steps, n_links = q.shape[0], len(sc.link_names)
    a, b, mask = _obstacle_steps(sc, steps, obstacles, obstacle_velocity, dt)
    model = copy.deepcopy(sc.model)  # obstacle geoms may be resized
    data = mujoco.MjData(model)
    mj, links = np.empty((steps, n_links)), np.zeros((steps, n_links), bool)
    contacts = np.zeros(steps, int)
    for t in range(steps):
        data.qpos[sc.qpos_index] = q[t]
        _set_obstacles(sc, model, data, a[t], b[t], mask[t])
        mujoco.mj_forward(model, data)
        mj[t], links[t], contacts[t] = _measure(sc, model, data, mask[t])
    lib = _library_distance(sc, q, a, b, mask)
    pen = np.sum(np.nan_to_num(mj, nan=np.inf) < 0, axis=-1)
    bad = np.flatnonzero((contacts > 0) | (pen > 0))
    gap = mj - np.minimum(lib, sc.distmax)
    ok = np.isfinite(gap)
    return Report(mj, lib, contacts, links, pen, int(bad[0]) if bad.size else None,
                  float(np.nanmin(mj)) if np.isfinite(mj).any() else float("nan"),
                  float(np.min(lib)), float(np.min(gap[ok])) if ok.any() else float("inf"))


# -------------------------------------------------------------------------- closed loop


@dataclasses.dataclass
class ClosedLoopResult:
    """A closed-loop run through MuJoCo (T control ticks).

    Attributes:
        t: (T,) time at the end of each tick, s.
        q, qd: (T, dof) MuJoCo's joint positions / rates at the end of each tick.
        q_target, qdot: (T, dof) the controller's commands of each tick.
        x: (T, 3) the controller's end-effector target of each tick (Command.x), m.
        clearance: (T,) the controller's clearance at the measured q of each tick, m.
        tracking_error: (T,) max over joints of the servos' error at the end of the tick:
            |q - reference| ("position"), |q - q_target| ("target"), rad; |qd - qdot|
            ("velocity"), rad/s.
        contacts: (T,) most arm-obstacle contacts (dist < 0) at a physics substep of the
            tick; first_contact: the first tick with one (None: none).
        report: `Report` of the tick-end states (MuJoCo and library distances per link).
        controller_s, physics_s: (T,) wall time of `controller.step` and of the substeps, s.
        rate_hz: control ticks per second of wall time achieved (everything included).
        substeps: physics steps per tick.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_target: np.ndarray
    qdot: np.ndarray
    x: np.ndarray
    clearance: np.ndarray
    tracking_error: np.ndarray
    contacts: np.ndarray
    first_contact: int | None
    report: Report
    controller_s: np.ndarray
    physics_s: np.ndarray
    rate_hz: float
    substeps: int


def _velocity_servos(model, actuators):
    """A copy of `model` whose joint position servos (kp, kv) are velocity servos of gain kv:
    force = kv (ctrl - qdot), ctrl in rad/s."""
    model = copy.deepcopy(model)
    for i in actuators[actuators >= 0]:
        kv = -model.actuator_biasprm[i, 2]
        if not kv > 0:
            raise ValueError(f"servo: actuator {i} has no velocity gain (kv) to reuse")
        model.actuator_gainprm[i, 0] = kv
        model.actuator_biasprm[i, :3] = (0.0, 0.0, -kv)
        model.actuator_ctrllimited[i] = 0
    return model


def closed_loop(sc: Scene, controller, steps: int, rate_hz: float, *, q0, goal,
                goal_velocity=None, servo: bool | str = True, measured_rates: bool = True,
                obstacle_velocity=None, add_obstacles: bool = True,
                warmup: bool = True, feedback: str = "measured") -> ClosedLoopResult:
    """Drives the MuJoCo model with a controller at `rate_hz` (free-running, not paced).

    Per tick: read MuJoCo's q, qd of the arm; `cmd = controller.step(q, qd, dt=1 /
    rate_hz)`; set the actuators' controls; `mj_step` round(1 / (rate_hz * timestep))
    times. Gravity is compensated by the bodies' `gravcomp` (`scene`); obstacle contacts
    push the arm. `servo` picks the controls:

    - True / "position": the position servos (Menagerie's Gen3: kp 2000 / 500, kv 100 / 50)
      track the commanded joint trajectory, a reference integrated from the commands,
      r += qdot dt, with the damping term's velocity feed-forward: ctrl = r + (kv / kp) qdot,
      so force = kp (r - q) + kv (qdot - qd). Anti-windup: r stays within 2 dt qd_max of
      the measured q (an arm held by a contact does not wind the reference up).
    - "target": ctrl = `cmd.q_target` (q + qdot dt from the measured q). With these soft
      servos (kv / kp = 50 ms against a 10 ms tick at 100 Hz) the arm then moves at a
      fraction of the commanded speed: force = kp qdot dt - kv qd, so qd -> kp dt / kv qdot.
    - False / "velocity": velocity servos of gain kv track `cmd.qdot`.

    Args:
        sc: a Scene.
        controller: a `jaxdmp.Controller`, or anything with its `reset(q0, goal,
            goal_velocity)`, `step(q, qd, dt) -> Command` (`q_target`, `qdot`, `x`,
            `clearance`) and `add_sphere` / `add_capsule` / `move` / `remove`.
        steps: control ticks.
        rate_hz: control rate, Hz.
        q0: (dof,) start, rad (MuJoCo starts there at rest).
        goal: (3,) m.
        goal_velocity: (3,) m/s or None.
        measured_rates: pass MuJoCo's qd to the controller (False: q only).
        feedback: what the controller is fed: "measured" (MuJoCo's q, and qd per
            `measured_rates`), or "reference" (position servos only): the servos' reference
            r with qd = None, so the controller runs its own kinematic closed loop, its
            dampers bound the commanded trajectory, and the arm tracks it (lagging behind it
            along the path); the anti-windup still keeps r within 2 dt qd_max of MuJoCo's q.
        obstacle_velocity: (O, 3) m/s: the scene's obstacles translate, in MuJoCo and in the
            controller alike.
        add_obstacles: add the scene's obstacles to the controller for the run (removed
            after it; boxes and superquadrics by its `add_box` / `add_superquadric`); False:
            it holds them already.
        warmup: one step (which compiles the controller's step) and a reset before the run.
    """
    if not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps: expected an int >= 1, got {steps!r}")
    if not (np.isscalar(rate_hz) and np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz: expected a positive number, got {rate_hz!r}")
    dt = 1.0 / float(rate_hz)
    substeps = round(dt / sc.model.opt.timestep)
    if substeps < 1:
        raise ValueError(f"rate_hz = {rate_hz} is above the model's physics rate "
                         f"{1 / sc.model.opt.timestep:g} Hz")
    mode = {True: "position", False: "velocity"}.get(servo, servo)
    if mode not in ("position", "target", "velocity"):
        raise ValueError(f"servo: expected True, False, 'position', 'target' or 'velocity', "
                         f"got {servo!r}")
    if feedback not in ("measured", "reference"):
        raise ValueError(f"feedback: expected 'measured' or 'reference', got {feedback!r}")
    if feedback == "reference" and mode != "position":
        raise ValueError("feedback='reference' needs the position servos (servo=True)")
    if np.any(sc.actuators < 0):
        raise ValueError(f"sc: the model has no actuator on arm joints "
                         f"{np.flatnonzero(sc.actuators < 0).tolist()}")
    q0 = np.asarray(q0, np.float64)
    if q0.shape != (sc.arm.dof,) or not np.all(np.isfinite(q0)):
        raise ValueError(f"q0: expected finite ({sc.arm.dof},) joints, got shape {q0.shape}")
    a, b, mask = _obstacle_steps(sc, steps + 1, None, obstacle_velocity, dt)
    model = copy.deepcopy(_velocity_servos(sc.model, sc.actuators) if mode == "velocity"
                          else sc.model)
    data = mujoco.MjData(model)
    qi, di, act = sc.qpos_index, sc.dof_index, sc.actuators
    lead = -model.actuator_biasprm[act, 2] / model.actuator_gainprm[act, 0]  # kv / kp, s
    slack = 2 * dt * np.minimum(np.asarray(sc.arm.qd_max, np.float64), 10.0)  # rad
    present = [int(sc.obstacle_geoms[k]) for k in np.flatnonzero(sc.mask)]
    present += list(sc.solid_geoms)
    r = np.asarray(sc.obstacles.radius)
    handles, solid_handles = [], []
    if add_obstacles:
        for k in np.flatnonzero(sc.mask):
            handles.append((k, controller.add_sphere(a[0, k], r[k]) if np.array_equal(
                a[0, k], b[0, k]) else controller.add_capsule(a[0, k], b[0, k], r[k])))
        for kind, (c, rot, *shape) in _solid_arrays(sc.solids)[1]:
            if kind is solids.BOX:
                solid_handles.append((controller.remove_box, controller.add_box(
                    c, shape[0], rotation=rot)))
            else:
                solid_handles.append((controller.remove_superquadric, controller.add_superquadric(
                    c, shape[0], shape[1], rotation=rot)))

    def start():
        mujoco.mj_resetData(model, data)
        data.qpos[qi] = q0
        data.ctrl[act] = 0.0 if mode == "velocity" else q0
        _set_obstacles(sc, model, data, a[0], b[0], mask[0])
        mujoco.mj_forward(model, data)
        controller.reset(q0, goal, goal_velocity)

    dof = sc.arm.dof
    rec = {k: np.zeros((steps, dof)) for k in ("q", "qd", "q_target", "qdot", "ref")}
    x, clear, contacts = np.zeros((steps, 3)), np.zeros(steps), np.zeros(steps, int)
    t_ctl, t_phys = np.zeros(steps), np.zeros(steps)
    try:
        start()
        if warmup:
            controller.step(q0, np.zeros(dof) if measured_rates else None, dt=dt)
            start()
        ref = q0.copy()
        loop0 = time.perf_counter()
        for k in range(steps):
            q, qd = data.qpos[qi].copy(), data.qvel[di].copy()
            t0 = time.perf_counter()
            if feedback == "reference":
                cmd = controller.step(ref, None, dt=dt)
            else:
                cmd = controller.step(q, qd if measured_rates else None, dt=dt)
            t1 = time.perf_counter()
            if mode == "position":
                ref = np.clip(ref + dt * cmd.qdot, q - slack, q + slack)
                data.ctrl[act] = ref + lead * cmd.qdot
            else:
                data.ctrl[act] = cmd.q_target if mode == "target" else cmd.qdot
            if obstacle_velocity is not None:  # the obstacles at the end of this tick
                _set_obstacles(sc, model, data, a[k + 1], b[k + 1], mask[k + 1])
                for i, h in handles:
                    controller.move(h, a[k + 1, i], b[k + 1, i])
            for _ in range(substeps):
                mujoco.mj_step(model, data)
                contacts[k] = max(contacts[k], _contacts(sc, data, present)[1])
            t_ctl[k], t_phys[k] = t1 - t0, time.perf_counter() - t1
            rec["q"][k], rec["qd"][k] = data.qpos[qi], data.qvel[di]
            rec["q_target"][k], rec["qdot"][k] = cmd.q_target, cmd.qdot
            rec["ref"][k] = ref if mode == "position" else cmd.q_target
            x[k], clear[k] = cmd.x, np.min(cmd.clearance)
        wall = time.perf_counter() - loop0
    finally:
        for _, h in handles:
            controller.remove(h)
        for remove, h in solid_handles:
            remove(h)
    tracking = np.max(np.abs(rec["qd"] - rec["qdot"] if mode == "velocity"
                             else rec["q"] - rec["ref"]), axis=-1)
    obs = Obstacles(Capsule(a[1:], b[1:], np.broadcast_to(r, mask[1:].shape)), mask[1:])
    hit = np.flatnonzero(contacts > 0)
    return ClosedLoopResult(dt * np.arange(1, steps + 1), rec["q"], rec["qd"], rec["q_target"],
                            rec["qdot"], x, clear, tracking, contacts,
                            int(hit[0]) if hit.size else None, replay(sc, rec["q"], obs),
                            t_ctl, t_phys, steps / wall, substeps)
