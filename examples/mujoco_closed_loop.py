"""The Gen3 driven through MuJoCo by jaxdmp's real-time Controller (headless).

    python examples/mujoco_closed_loop.py [--scene 1] [--ticks 300] [--rate 100] [--servo position]

Needs the `[mujoco]` extra and MuJoCo Menagerie's Gen3 model (Kinova's meshes) at
../shared/reference/kinova_gen3_official/mjcf/scene.xml beside the repository (or --mjcf).
One seeded scene of `jaxdmp.scenarios.arm_scenarios`: the library's kinematic rollout replayed
in MuJoCo, then the Controller in the loop with MuJoCo's servos; prints contacts, the smallest
distances (MuJoCo's meshes against the library's capsules) and the loop rate.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jaxdmp

jaxdmp.synchronous_dispatch()  # before any JAX computation: the lowest step latency

import jax  # noqa: E402
import numpy as np  # noqa: E402

from jaxdmp import mujoco as jm  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MJCF = ROOT.parent / "shared/reference/kinova_gen3_official/mjcf/scene.xml"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mjcf", default=str(MJCF), help="MuJoCo model of the Gen3")
    p.add_argument("--scene", type=int, default=1, help="scene index (seed 0, family static)")
    p.add_argument("--ticks", type=int, default=300, help="control ticks")
    p.add_argument("--rate", type=float, default=100.0, help="control rate, Hz")
    p.add_argument("--servo", default="position", choices=("position", "target", "velocity"))
    p.add_argument("--gamma", type=float, default=1000.0, help="steering gain")
    args = p.parse_args(argv)
    if not Path(args.mjcf).is_file():
        print(f"no MuJoCo model at {args.mjcf} (pass --mjcf)", file=sys.stderr)
        return 1

    arm = jaxdmp.kinova_gen3_arm()  # capsules enclosing Kinova's meshes (vision bracelet)
    sc, info = jaxdmp.scenarios.arm_scenarios(arm, args.scene + 1, seed=0, family="static")
    i = args.scene
    obs = jax.tree.map(lambda v: v[i], sc.obstacles)
    q0, goal = np.asarray(sc.start[i, 0]), np.asarray(sc.goal[i, 0])
    s = jm.scene(arm, args.mjcf, obs)
    print(f"scene {i}: {int(info.n_obstacles[i])} obstacles; FK against MuJoCo: "
          f"{s.fk_position_error:.2e} m, {s.fk_rotation_error:.2e} rad")

    dmp = jaxdmp.dmp_params(dim=3, form="hoffmann")
    gains = jaxdmp.gains(gamma=args.gamma)
    one = jax.tree.map(lambda v: v[i:i + 1], sc)
    tr = jaxdmp.rollout(dmp, gains, one, args.ticks, 1.0 / args.rate, arm=arm)
    rep = jm.replay(s, tr.q[:, 0])
    print(f"kinematic rollout replayed: {int(rep.contacts.sum())} MuJoCo contacts "
          f"(first at step {rep.first_contact}); min distance MuJoCo "
          f"{rep.min_mujoco_distance * 1e3:.1f} mm, library {rep.min_library_distance * 1e3:.1f}"
          f" mm; MuJoCo - library >= {rep.worst_gap * 1e3:.3f} mm")

    ctl = jaxdmp.Controller(arm, dmp, gains, capacity=16)
    res = jm.closed_loop(s, ctl, args.ticks, args.rate, q0=q0, goal=goal, servo=args.servo)
    ee = np.asarray(arm.kinematics(res.q[-1]).ee_pose[:3, 3])
    print(f"closed loop ({args.servo} servos, {args.rate:g} Hz, {res.substeps} physics steps a "
          f"tick): {int(np.sum(res.contacts > 0))} ticks in contact (first {res.first_contact})"
          f"; min distance MuJoCo {res.report.min_mujoco_distance * 1e3:.1f} mm, library "
          f"{res.report.min_library_distance * 1e3:.1f} mm; tracking error <= "
          f"{res.tracking_error.max():.4f}; goal error {np.linalg.norm(ee - goal) * 1e3:.1f} mm")
    print(f"rate {res.rate_hz:.0f} Hz achieved (controller step median "
          f"{np.median(res.controller_s) * 1e6:.0f} us, physics median "
          f"{np.median(res.physics_s) * 1e6:.0f} us a tick)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
