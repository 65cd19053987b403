"""New: the table-and-shelf reaches driven closed-loop through MuJoCo on Kinova's meshes.

The cell of `experiments.table_shelf` (seven boxes, a vase and a carton) as MuJoCo geoms
(`jaxdmp.mujoco.scene`: boxes, an ellipsoid, the carton's surface mesh) beside MuJoCo
Menagerie's Gen3 (Kinova's meshes, collided as convex hulls): its position servos (plus
gravity compensation) track a `jaxdmp.Controller` at 100 Hz, fed MuJoCo's measured q and qd
(`jaxdmp.mujoco.closed_loop`). The controller is the default one (the whole-arm safety
layer, `jaxdmp.gains()`) holding the same boxes and superquadrics, as shipped and with the
command's change bounded (`ControlConfig(accel_max=10)`, rad/s^2, against the servos'
chatter on a jump of the command); beside them the same controller blind (no obstacles),
so that the check can fail. The reaches are the first N of
table_shelf's seeded 32 (same starts and goals). Per reach: MuJoCo's arm-obstacle contacts
at every physics step, its smallest link distance (`mj_geomDistance`), the library's
clearance (link capsules against the exact solids) at the tick ends, and the end effector's
final distance to the goal (MuJoCo's q; within 2 cm counts as reached).

Needs the `[mujoco]` extra and ../shared/reference/kinova_gen3_official/mjcf/scene.xml.
Writes table_shelf_mujoco.png (per reach: MuJoCo's smallest distance, blind and avoiding) and
table_shelf_mujoco.json.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import jaxdmp
from experiments._common import ARM_DT, figure, parse_args, report
from experiments.table_shelf import cell, solids_array, starts_and_goals
from jaxdmp import boxes

MJCF = (Path(__file__).resolve().parents[2]
        / "shared/reference/kinova_gen3_official/mjcf/scene.xml")
RATE_HZ = 1.0 / ARM_DT
ACCEL_MAX = 10.0  # rad/s^2: the bound on the command's change the README advises for servos


# Headlines (experiments/check.py): MuJoCo's contact and goal rates of the 8 reaches, blind,
# with the default controller (1 of 8 touches, 7 of 8 goals) and with accel_max (none, all).
# MuJoCo's stepping is deterministic: a rate's tolerance is below one reach (1/8).
HEADLINES = {
    "runs.blind.contact rate (MuJoCo)": 0.01,  # fraction of 8 reaches
    "runs.boxes + superquadrics (7 + 2).contact rate (MuJoCo)": 0.01,  # fraction
    "runs.boxes + superquadrics (7 + 2).goal rate (2 cm, MuJoCo's q)": 0.01,  # fraction
    "runs.boxes + superquadrics, accel_max 10.contact rate (MuJoCo)": 0.01,  # fraction
    "runs.boxes + superquadrics, accel_max 10.goal rate (2 cm, MuJoCo's q)": 0.01,  # fraction
}


def main(argv=None) -> dict:
    args = parse_args("table_shelf_mujoco", __doc__, argv)
    if not MJCF.is_file():
        raise FileNotFoundError(f"MuJoCo Menagerie's Gen3 model not found at {MJCF}")
    from jaxdmp import mujoco as jm

    started = time.perf_counter()
    arm = jaxdmp.kinova_gen3_arm()
    cells = cell()
    # table_shelf's rng draws its starts and goals first: the same 32 reaches.
    q0, goals = starts_and_goals(arm, 32, np.random.default_rng(0))
    n = 3 if args.quick else 8
    steps = 150 if args.quick else 300
    f32 = np.float32
    bx = boxes.box(np.stack([c for c, _ in cells]).astype(f32),
                   np.stack([h for _, h in cells]).astype(f32))
    world = jaxdmp.obstacles(None, boxes=bx, superquadrics=solids_array())
    sc = jm.scene(arm, MJCF, world)
    dmp, gains = jaxdmp.dmp_params(), jaxdmp.gains()
    runs = {}
    variants = (("blind", False, jaxdmp.ControlConfig()),
                ("boxes + superquadrics (7 + 2)", True, jaxdmp.ControlConfig()),
                ("boxes + superquadrics, accel_max 10", True,
                 jaxdmp.ControlConfig(accel_max=ACCEL_MAX)))
    for name, add, config in variants:
        ctl = jaxdmp.Controller(arm, dmp, gains, capacity=8, box_capacity=8,
                                superquadric_capacity=2, dt=ARM_DT, config=config)
        per = []
        for i in range(n):
            t0 = time.perf_counter()
            res = jm.closed_loop(sc, ctl, steps, RATE_HZ, q0=q0[i], goal=goals[i],
                                 add_obstacles=add, warmup=(i == 0))
            ee = np.asarray(arm.kinematics(res.q[-1]).ee_pose[:3, 3])
            per.append({"contacts": int(res.contacts.sum()), "first contact tick":
                        res.first_contact,
                        "min MuJoCo distance m": res.report.min_mujoco_distance,
                        "min library clearance m": res.report.min_library_distance,
                        "worst MuJoCo - library m": res.report.worst_gap,
                        "final goal error m": float(np.linalg.norm(ee - goals[i])),
                        "controller step median ms": 1e3 * float(np.median(res.controller_s)),
                        "wall s": time.perf_counter() - t0})
            print(f"{name}, reach {i}: {per[-1]['contacts']} contacts, MuJoCo min "
                  f"{per[-1]['min MuJoCo distance m'] * 100:.2f} cm, library min "
                  f"{per[-1]['min library clearance m'] * 100:.2f} cm, goal error "
                  f"{per[-1]['final goal error m'] * 100:.1f} cm", flush=True)
        runs[name] = {
            "contact rate (MuJoCo)": float(np.mean([p["contacts"] > 0 for p in per])),
            "goal rate (2 cm, MuJoCo's q)": float(np.mean([p["final goal error m"] < 0.02
                                                           for p in per])),
            "min MuJoCo distance m": min(p["min MuJoCo distance m"] for p in per),
            "worst MuJoCo - library m": min(p["worst MuJoCo - library m"] for p in per),
            "reaches": per}
    figures = [plot(args.out, runs)]
    data = {"setting": {"reaches": n, "of": "table_shelf's 32 (the first)", "steps": steps,
                        "rate Hz": RATE_HZ, "servos": "Menagerie's position servos, velocity "
                        "feed-forward (closed_loop servo=True), measured q and qd fed back",
                        "controller": "Controller(ControlConfig(), jaxdmp.gains()); "
                        f"accel_max {ACCEL_MAX} rad/s^2 where named",
                        "FK agreement m, rad": (sc.fk_position_error, sc.fk_rotation_error),
                        "MuJoCo geoms": "7 boxes, 1 ellipsoid, 1 surface mesh (the carton)"},
            "runs": runs}
    return report("table_shelf_mujoco", args.out, data, figures, started)


def plot(out, runs) -> str:
    import os

    fig = figure((7.5, 3.6))
    ax = fig.add_subplot(1, 1, 1)
    for k, (name, run) in enumerate(runs.items()):
        d = [100 * p["min MuJoCo distance m"] for p in run["reaches"]]
        ax.bar(np.arange(len(d)) + 0.27 * (k - 1), d, 0.27, label=name)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("reach")
    ax.set_ylabel("smallest MuJoCo link distance (cm)")
    ax.set_title("table and shelf in MuJoCo (Kinova's meshes), 100 Hz servos")
    ax.legend(fontsize=7)
    path = os.path.join(out, "table_shelf_mujoco.png")
    fig.savefig(path, dpi=110)
    return path


if __name__ == "__main__":
    main()
