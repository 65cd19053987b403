"""NEO (Haviland & Corke 2021) on the Gen3: the peer of jaxdmp's whole-arm safety layer.

    python -m benchmarks.neo [--scenes 8] [--steps 400] [--damper paper|rtb] [--gain 0.5]

NEO ("NEO: A Novel Expeditious Optimisation Algorithm for Reactive Motion Control of
Manipulators", RA-L 2021) through roboticstoolbox-python (rtb), as its example
`examples/neo.py` runs it, headless (no Swift): every step one QP over x = [qd; slack]
(7 joint velocities, 6 end-effector slack terms), solved by quadprog through qpsolvers:

    min  1/2 x^T Q x + c^T x,  Q = diag(lambda I_7, I_6 / e),  c = [-J_m; 0]
    s.t. [J_e  I_6] x = v                    (v = p_servo(Te, Tep, gain), EE frame)
         joint-limit dampers                 (robot.joint_velocity_damper(ps, pi))
         n^T J_p qd <= xi (d - ds) / (di - ds)   per link within di of each obstacle
         -qd_max <= qd <= qd_max, -10 <= slack <= 10

with e the example's error measure (the summed |translation| plus |rpy| x pi/180 of
Te^-1 Tep), J_m the manipulability Jacobian (rtb `jacobm`), and the integration kinematic:
q += qd dt. The parameters are the example's: lambda = 0.01, gain = 0.5, p_servo threshold
0.05, joint dampers ps = 0.05 rad, pi = 0.9 rad, collision dampers di = 0.3 m,
ds = 0.05 m, xi = 1.0, slack bounds 10.

Choices for this benchmark (the example drives a Panda to a pose and stops on arrival):
- The goal is an end-effector POSITION (jaxdmp's scenes): the goal pose Tep keeps the
  start's orientation, with the goal position.
- The loop runs a fixed number of steps, also after arrival; the slack weight 1/e is capped
  at 1/E_FLOOR (e floored at 1e-4) so the QP stays well conditioned at the goal.
- A QP that fails (infeasible; qpsolvers returns None) commands qd = 0 for that step and is
  counted in `qp_failures`.
- The Gen3's joints 1, 3, 5, 7 (from 1) are continuous (no URDF limits; rtb gives them +-pi): they
  get no joint-limit damper, like jaxdmp's model.
- Obstacles are checked against the links shoulder_link ... bracelet_link (the base cannot
  move: a damper row on it would have no joint to act with), each link's collision geometry
  being the URDF's collision mesh (Kinova's STL, a coal BVH model loaded with trimesh).
- The collision damper (`damper="paper"`, the default) is the paper's: the normal n from
  the link's closest point to the obstacle's, and J_p the world-frame translational Jacobian
  of that closest point on the link, from rtb's `jacob0` and coal's witness points. rtb
  1.5.0's own `Robot.link_collision_damper` (`damper="rtb"`, verbatim) dots the world-frame
  normal with `jacobe` of the link's collision-shape origin, i.e. a Jacobian in the link's
  own frame at another point: on the Gen3 its predicted d_dot is off by up to several
  times (tests/test_neo.py measures the paper's rows against finite differences of rtb's
  own distance).

Contact is judged by jaxdmp's conservative capsule model (`clearance_of`, the capsules of
`jaxdmp.kinova_gen3_arm()`, which enclose these meshes), not by NEO's meshes, so every
controller is measured with the same yardstick. World frame = the Gen3 base frame. Units:
metres, seconds, radians.
"""

from __future__ import annotations

import argparse
import functools
import io
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OFFICIAL = ROOT.parent / "shared/reference/kinova_gen3_official"
# jaxdmp.kinova_gen3_arm() is the 7-DOF Gen3 with the vision module on the bracelet.
URDF = OFFICIAL / "urdf/GEN3-7DOF-VISION_ARM_URDF_V12.urdf"
_MESH_PACKAGE = "package://kortex_description/arms/gen3/7dof/meshes/"

# NEO's parameters (examples/neo.py; the paper's di, ds, xi).
XI, D_S, D_I = 1.0, 0.05, 0.3  # collision damper gain, stopping and influence distances, m
LAMBDA = 0.01  # joint-velocity weight in Q
GAIN = 0.5  # p_servo gain, 1/s
THRESHOLD = 0.05  # p_servo arrival threshold (reported, the loop goes on)
JOINT_PS, JOINT_PI = 0.05, 0.9  # joint-limit damper stopping / influence angles, rad
SLACK_MAX = 10.0
E_FLOOR = 1e-4  # the slack weight 1/e is capped at 1/E_FLOOR (not in the example: see above)
DAMPERS = ("paper", "rtb")

HOLD_S = 0.5  # goal reached: EE within GOAL_TOL of the goal over the last 0.5 s
GOAL_TOL = 0.01


def available() -> str | None:
    """None if NEO can run here, else the reason (the import error or the missing file)."""
    try:
        import coal  # noqa: F401
        import qpsolvers
        import quadprog  # noqa: F401
        import roboticstoolbox  # noqa: F401
        import spatialgeometry  # noqa: F401
        import trimesh  # noqa: F401
    except Exception as e:  # an ImportError, or a broken binary extension
        return f"{type(e).__name__}: {e} (pip install -e '.[bench]')"
    if "quadprog" not in qpsolvers.available_solvers:
        return "qpsolvers does not find quadprog (pip install 'qpsolvers[quadprog]')"
    if not URDF.is_file():
        return f"Kinova's Gen3 URDF not found at {URDF} (the shared reference directory)"
    return None


class _Gen3:
    """The rtb Gen3 from Kinova's URDF (meshes from the shared reference folder)."""

    def __init__(self):
        import roboticstoolbox as rtb
        from roboticstoolbox.models.URDF.URDFRobot import URDF_file

        # rtb resolves package:// against its own data (which has no kortex_description);
        # point the meshes at the reference folder instead.
        text = URDF.read_text().replace(_MESH_PACKAGE, f"file://{OFFICIAL / 'meshes'}/")
        elinks, name, _ = URDF_file(io.StringIO(text))
        robot = rtb.Robot(elinks, name=name)
        self.robot = robot
        self.ee = robot.link_dict["end_effector_link"]
        self.start = robot.link_dict["shoulder_link"]
        self.end = robot.link_dict["bracelet_link"]
        names = ["shoulder_link", "half_arm_1_link", "half_arm_2_link", "forearm_link",
                 "spherical_wrist_1_link", "spherical_wrist_2_link", "bracelet_link"]
        self.links = [robot.link_dict[n] for n in names]
        joints = [link for link in robot.links if link.isjoint]
        self.n = len(joints)
        self.qd_max = np.array([link.qdlim for link in joints], float)
        # Continuous joints (no <limit lower/upper> in the URDF): rtb gives them +-pi.
        kinds = {j.find("child").get("link"): j.get("type")
                 for j in ET.fromstring(text).iter("joint")}
        self.limited = np.array([kinds[link.name] != "continuous" for link in joints])

    def set_q(self, q) -> None:
        """Places every link and its collision shapes at q (what Swift's step does)."""
        self.robot.q = q
        self.robot._update_link_tf(q)
        self.robot.update()


@functools.cache
def _gen3() -> _Gen3:
    return _Gen3()


def _obstacle_shapes(centres, radii, ends=None) -> list:
    """spatialgeometry collision shapes: a Sphere per obstacle, a capsule where ends differ."""
    import coal
    import spatialgeometry as sg

    class Capsule(sg.Sphere):
        """A capsule obstacle (coal.Capsule along the local z axis, centred)."""

        def __init__(self, radius, length, **kwargs):
            super().__init__(radius, **kwargs)
            self.length = float(length)

        def _init_coal(self):
            self.co = coal.CollisionObject(coal.Capsule(self.radius, self.length))
            self._cinit = True

    shapes = []
    for i in range(len(radii)):
        a = centres[i]
        b = a if ends is None else ends[i]
        axis = b - a
        length = float(np.linalg.norm(axis))
        pose = np.eye(4)
        pose[:3, 3] = 0.5 * (a + b)
        if length < 1e-12:
            s = sg.Sphere(radius=float(radii[i]), pose=pose)
        else:
            z = axis / length
            x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
            x /= np.linalg.norm(x)
            pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
            s = Capsule(float(radii[i]), length, pose=pose)
        s.update()
        shapes.append(s)
    return shapes


def _paper_damper(model: _Gen3, shape, q, di, ds, xi):
    """The paper's collision damper rows (k, n) and bounds (k,): per link within di of the
    shape, n^T J_p qd <= xi (d - ds) / (di - ds), n the unit vector from the link's closest
    point to the shape's and J_p the world-frame translational Jacobian of that point."""
    rows, bounds = [], []
    for link in model.links:
        for col in link.collision:
            d, p_link, p_obs = col.closest_point(shape, di)
            if d is None:
                continue
            gap = p_obs - p_link
            if abs(d) > 1e-9:
                normal = gap / d  # d < 0 (penetration): coal's points swap sides, so does d
            else:  # touching: towards the shape's centre
                c = shape._wT[:3, 3] - p_link
                normal = c / max(np.linalg.norm(c), 1e-12)
            jac = model.robot.jacob0(q, end=link)  # (6, j) at the link frame's origin
            r = p_link - model.robot.fkine(q, end=link).A[:3, 3]
            jp = jac[:3] - np.cross(r, jac[3:].T).T  # v_p = v_o + w x r
            row = np.zeros(model.n)
            row[:jp.shape[1]] = normal @ jp
            rows.append(row)
            bounds.append(xi * (d - ds) / (di - ds) + normal @ np.asarray(shape.v)[:3])
    if not rows:
        return None, None
    return np.asarray(rows), np.asarray(bounds)


def neo_step(model: _Gen3, q, tep, shapes, *, xi=XI, d_s=D_S, d_i=D_I, gain=GAIN,
             damper: str = "paper"):
    """One NEO step at q (7,): (qd (7,) rad/s or None if the QP failed, arrived, the
    damper rows (k, 7) and bounds (k,) or None). Places the robot at q first."""
    import qpsolvers
    import roboticstoolbox as rtb
    from spatialmath import base as smb

    robot, n = model.robot, model.n
    model.set_q(q)
    te = robot.fkine(q, end=model.ee).A
    etep = np.linalg.inv(te) @ tep
    e = np.sum(np.abs(np.r_[etep[:3, 3], smb.tr2rpy(etep, check=False) * np.pi / 180]))
    v, arrived = rtb.p_servo(te, tep, gain, THRESHOLD)
    big = np.eye(n + 6)
    big[:n, :n] *= LAMBDA
    big[n:, n:] = np.eye(6) / max(e, E_FLOOR)
    a_eq = np.c_[robot.jacobe(q, end=model.ee), np.eye(6)]
    b_eq = v.reshape(6)
    a_in = np.zeros((n + 6, n + 6))
    b_in = np.zeros(n + 6)
    a_in[:n, :n], b_in[:n] = robot.joint_velocity_damper(q=q, ps=JOINT_PS, pi=JOINT_PI, n=n)
    a_in[:n][~model.limited] = 0.0  # continuous joints: no limit
    b_in[:n][~model.limited] = 0.0
    c_rows, c_bounds = [], []
    for shape in shapes:
        if damper == "paper":
            rows, bounds = _paper_damper(model, shape, q, d_i, d_s, xi)
        else:
            rows, bounds = robot.link_collision_damper(shape, q, d_i, d_s, xi,
                                                       end=model.end, start=model.start)
        if rows is not None and bounds is not None:
            c_rows.append(np.atleast_2d(rows))
            c_bounds.append(np.atleast_1d(bounds))
    rows = np.concatenate(c_rows) if c_rows else np.zeros((0, n))
    bounds = np.concatenate(c_bounds) if c_bounds else np.zeros(0)
    a_in = np.r_[a_in, np.c_[rows, np.zeros((len(rows), 6))]]
    b_in = np.r_[b_in, bounds]
    c = np.r_[-robot.jacobm(q, end=model.ee).reshape(n), np.zeros(6)]
    ub = np.r_[model.qd_max, SLACK_MAX * np.ones(6)]
    x = qpsolvers.solve_qp(big, c, a_in, b_in, a_eq, b_eq, lb=-ub, ub=ub, solver="quadprog")
    qd = None if x is None else np.asarray(x[:n])
    return qd, bool(arrived), rows, bounds


def _check_scene(q0, goal, centres, radii, ends, steps, dt):
    q0 = np.asarray(q0, np.float64)
    goal = np.asarray(goal, np.float64)
    centres = np.asarray(centres, np.float64).reshape(-1, 3) if np.size(centres) else \
        np.zeros((0, 3))
    radii = np.asarray(radii, np.float64).reshape(-1)
    if q0.shape != (7,):
        raise ValueError(f"q0: expected shape (7,), got {q0.shape}")
    if goal.shape != (3,):
        raise ValueError(f"goal: expected shape (3,), got {goal.shape}")
    if centres.shape[0] != radii.shape[0]:
        raise ValueError(f"centres, radii: {centres.shape[0]} centres but {radii.shape[0]} "
                         "radii")
    if ends is not None:
        ends = np.asarray(ends, np.float64).reshape(-1, 3)
        if ends.shape != centres.shape:
            raise ValueError(f"ends: expected shape {centres.shape}, got {ends.shape}")
    for name, x in (("q0", q0), ("goal", goal), ("centres", centres), ("radii", radii)):
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name}: must be finite")
    if np.any(radii < 0):
        raise ValueError("radii: must be >= 0")
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps: expected an int >= 1, got {steps}")
    if not dt > 0:
        raise ValueError(f"dt: expected > 0, got {dt}")
    return q0, goal, centres, radii, ends


def run_neo(q0, goal, centres, radii, steps: int, dt: float, *, xi: float = XI,
            d_s: float = D_S, d_i: float = D_I, gain: float = GAIN, damper: str = "paper",
            ends=None) -> dict:
    """NEO on one Gen3 scene, kinematically integrated (q += qd dt), headless.

    Args:
        q0: (7,) start configuration, rad. goal: (3,) end-effector goal position, m, in the
            Gen3 base frame (the goal orientation is the start's).
        centres: (O, 3) sphere centres, m (O may be 0); radii: (O,) m.
        steps: number of steps; dt: step, s.
        xi, d_s, d_i: collision damper gain, stopping and influence distances (m); NEO's
            example values 1.0, 0.05, 0.3. gain: p_servo gain, 1/s (0.5).
        damper: "paper" (default) or "rtb" (rtb 1.5.0's `link_collision_damper` verbatim);
            see the module docstring.
        ends: optional (O, 3) second endpoints: obstacle i is the capsule centres[i] ..
            ends[i] (a sphere where they coincide).

    Returns:
        dict: q (steps + 1, 7) joint trajectory, rad; seconds_per_step (mean wall time of one
        NEO step: placing the links, dampers, QP, integration; setup excluded);
        qp_failures (steps whose QP failed, qd = 0 there); arrived_step (first step at which
        p_servo reported arrival, None if never); damper.
    """
    if damper not in DAMPERS:
        raise ValueError(f"damper: expected one of {DAMPERS}, got {damper!r}")
    for name, v in (("xi", xi), ("d_s", d_s), ("gain", gain)):
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name}: expected > 0, got {v}")
    if not d_i > d_s:
        raise ValueError(f"d_i: expected > d_s ({d_s}), got {d_i}")
    q0, goal, centres, radii, ends = _check_scene(q0, goal, centres, radii, ends, steps, dt)
    why = available()
    if why is not None:
        raise RuntimeError(f"NEO is not available: {why}")
    model = _gen3()
    shapes = _obstacle_shapes(centres, radii, ends)
    tep = model.robot.fkine(q0, end=model.ee).A.copy()
    tep[:3, 3] = goal
    q = np.empty((steps + 1, model.n))
    q[0] = q0
    failures, arrived_step = 0, None
    t0 = time.perf_counter()
    for k in range(steps):
        qd, arrived, _, _ = neo_step(model, q[k], tep, shapes, xi=xi, d_s=d_s, d_i=d_i,
                                     gain=gain, damper=damper)
        if qd is None:
            failures += 1
            qd = np.zeros(model.n)
        if arrived and arrived_step is None:
            arrived_step = k
        q[k + 1] = q[k] + qd * dt
    seconds = (time.perf_counter() - t0) / steps
    return {"q": q, "seconds_per_step": seconds, "qp_failures": failures,
            "arrived_step": arrived_step, "damper": damper}


# --- jaxdmp's yardstick ---------------------------------------------------------------


@functools.cache
def _arm():
    import jaxdmp

    return jaxdmp.kinova_gen3_arm()


def _dtype():
    import jax

    return np.float64 if jax.config.jax_enable_x64 else np.float32


def clearance_of(q_traj, centres, radii, ends=None) -> np.ndarray:
    """(T,) smallest signed distance, m, from any link capsule of `jaxdmp.kinova_gen3_arm()`
    to the obstacles at each configuration of q_traj (T, 7) rad (`jaxdmp.monitor`, no self
    pairs); centres (O, 3) m, radii (O,) m, optional ends (O, 3) for capsule obstacles.
    `jaxdmp.geometry.NO_CONTACT` where O = 0. float32 unless JAX runs x64."""
    import jaxdmp

    dt = _dtype()
    q = np.asarray(q_traj, dt)
    if q.ndim != 2 or q.shape[-1] != 7:
        raise ValueError(f"q_traj: expected shape (T, 7), got {q.shape}")
    a = np.asarray(centres, dt).reshape(-1, 3)
    b = a if ends is None else np.asarray(ends, dt).reshape(-1, 3)
    r = np.asarray(radii, dt).reshape(-1)
    if a.shape[0] != r.shape[0] or b.shape != a.shape:
        raise ValueError(f"centres, radii, ends: shapes {a.shape}, {r.shape}, {b.shape} do "
                         "not match")
    cap = 8 * max(1, -(-len(r) // 8))  # a few padded capacities: a few compiled monitors
    obs = jaxdmp.obstacles(jaxdmp.Capsule(a, b, r), capacity=cap)
    res = jaxdmp.monitor(_arm(), q[:, None, :], obs,
                         config=jaxdmp.MonitorConfig(self_collision=False, arm_arm=False))
    return np.asarray(res.clearance[:, 0], np.float64)


def ee_positions(q_traj) -> np.ndarray:
    """(T, 3) end-effector positions, m, of q_traj (T, 7) by jaxdmp's FK (Gen3 base frame)."""
    q = np.asarray(q_traj, _dtype())
    if q.ndim != 2 or q.shape[-1] != 7:
        raise ValueError(f"q_traj: expected shape (T, 7), got {q.shape}")
    return np.asarray(_arm().kinematics(q).ee_pose[..., :3, 3], np.float64)


def judge(q_traj, goal, centres, radii, dt, ends=None) -> dict:
    """contact (clearance < 0 at any step), min clearance m, reached (EE within 1 cm of the
    goal over the last 0.5 s), time to goal s (the first time after which it stays)."""
    clear = clearance_of(q_traj, centres, radii, ends)
    err = np.linalg.norm(ee_positions(q_traj)[1:] - np.asarray(goal, np.float64), axis=-1)
    near = err < GOAL_TOL
    hold = min(len(near), int(round(HOLD_S / dt)))
    reached = bool(near[-hold:].all())
    stays = np.flip(np.cumprod(np.flip(near))).astype(bool)
    first = int(stays.argmax()) if stays.any() else len(near)
    return {"contact": bool(clear.min() < 0), "min clearance": float(clear.min()),
            "reached": reached, "time to goal": dt * (first + 1) if reached else np.nan,
            "final error": float(err[-1])}


def scenes(n_scenes: int = 8, seed: int = 2026):
    """The first n one-arm held-out static scenes: [(q0, goal, centres, radii, ends)]
    (present obstacles only; ends == centres for spheres), float64."""
    import jaxdmp

    sc, _ = jaxdmp.scenarios.arm_scenarios(_arm(), n_scenes, seed=seed, split="test",
                                           family="static", dtype=np.float32)
    caps, mask = sc.obstacles.capsules, np.asarray(sc.obstacles.mask)
    start, goal = np.asarray(sc.start, np.float64), np.asarray(sc.goal, np.float64)
    a, b, r = (np.asarray(x, np.float64) for x in (caps.a, caps.b, caps.radius))
    return [(start[i, 0], goal[i, 0], a[i][mask[i]], r[i][mask[i]], b[i][mask[i]])
            for i in range(n_scenes)]


def main(n_scenes: int = 8, steps: int = 400, dt: float = 0.01, seed: int = 2026,
         damper: str = "paper", gain: float = GAIN, verbose: bool = True) -> dict:
    """NEO on the first n held-out static one-arm scenes (`arm_scenarios(..., split="test",
    family="static")`, capsule bars included as capsules), judged by jaxdmp's capsules.
    Prints a markdown table row; returns the figures and the per-scene results."""
    why = available()
    if why is not None:
        raise RuntimeError(f"NEO is not available: {why}")
    per = []
    for q0, goal, c, r, b in scenes(n_scenes, seed):
        res = run_neo(q0, goal, c, r, steps, dt, damper=damper, gain=gain, ends=b)
        m = judge(res["q"], goal, c, r, dt, b)
        m.update(seconds_per_step=res["seconds_per_step"], qp_failures=res["qp_failures"],
                 obstacles=len(r))
        per.append(m)
    times = [m["time to goal"] for m in per if m["reached"]]
    out = {"scenes": n_scenes, "steps": steps, "dt s": dt, "seed": seed, "damper": damper,
           "gain": gain,
           "contact rate": float(np.mean([m["contact"] for m in per])),
           "goal rate": float(np.mean([m["reached"] for m in per])),
           "median time to goal s": float(np.median(times)) if times else None,
           "us per step": 1e6 * float(np.median([m["seconds_per_step"] for m in per])),
           "min clearance m": float(min(m["min clearance"] for m in per)),
           "scenes with QP failures": int(sum(m["qp_failures"] > 0 for m in per)),
           "per scene": per}
    if verbose:
        cols = ["scenes", "contact rate", "goal rate", "median time to goal s", "us per step",
                "min clearance m", "scenes with QP failures"]
        fmt = lambda v: "-" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v))  # noqa: E731
        print(f"NEO ({damper} damper, p_servo gain {gain}), {steps} steps of {dt} s, "
              f"seed {seed}")
        print("| " + " | ".join(cols) + " |")
        print("|" + "---|" * len(cols))
        print("| " + " | ".join(fmt(out[k]) for k in cols) + " |")
    return out


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=8)
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--dt", type=float, default=0.01)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--damper", choices=DAMPERS, default="paper")
    p.add_argument("--gain", type=float, default=GAIN, help="p_servo gain (NEO's 0.5)")
    a = p.parse_args()
    main(a.scenes, a.steps, a.dt, a.seed, a.damper, a.gain)
