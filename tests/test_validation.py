"""Issue 16: one validation layer for every public entry point.

The table: (call, bad input) -> the exception type and the argument name its message must
contain. Almost every row raises at the Python boundary, before anything is compiled. Then
the value tests for the inputs that must give a correct result rather than an error: empty
obstacle sets (no contact), 0-d arrays as scalars, float32 FK at huge angles (against the
float64 reduction of the angle), far-apart spheres (against float64 NumPy).
"""

from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdmp
from jaxdmp import _checks, scenarios, sharding, tuning
from jaxdmp.control import Gains
from jaxdmp.dmp import DMPState
from jaxdmp.geometry import NO_CONTACT, Capsule
from jaxdmp.monitor import MonitorConfig
from jaxdmp.robots import urdf_text
from jaxdmp.rollout import Scenario

DT = 0.01
DMP = jaxdmp.dmp_params()
DMP_S = jaxdmp.dmp_params(form="simplified")
G = jaxdmp.gains()
CHAIN = jaxdmp.robots.kinova_gen3()
ARM = jaxdmp.kinova_gen3_arm()


def _obstacles(batch):
    """One 5 cm sphere per scene of a (batch,) set, 2 m away."""
    return jaxdmp.obstacles(jaxdmp.sphere(np.full((batch, 1, 3), 2.0), np.full((batch, 1), 0.05)))


Q = np.zeros((1, 7))
CAP = jaxdmp.sphere(np.zeros(3), 0.1)
SET2 = jaxdmp.sphere(np.zeros((2, 3)), np.full(2, 0.1))
OBS = jaxdmp.obstacles(jaxdmp.sphere(np.array([[0.5, 0.0, 0.3], [0.0, 0.5, 0.3]]),
                                     np.array([0.05, 0.05])))
SC = jaxdmp.scenario(np.zeros((2, 3)), np.tile([0.5, 0.2, 0.1], (2, 1)),
                     jaxdmp.obstacles(jaxdmp.sphere(np.array([[0.25, 0.1, 0.05]] * 2)[:, None],
                                                    np.full((2, 1), 0.05))))
DEMO = np.stack([np.linspace(0.0, 1.0, 50)] * 3, axis=-1) ** 2
NAN_URDF = ('<robot name="r"><link name="a"/><link name="b"/><joint name="j1" '
            'type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 nan 0"/>'
            '<axis xyz="0 0 1"/></joint></robot>')


def _monitor(capacity=2):
    mon = jaxdmp.Monitor(ARM, capacity=capacity)
    mon.add_sphere([0.5, 0.0, 0.3], 0.05)
    return mon


def _state():
    return DMPState(np.zeros(3), np.zeros(3), 1.0)


def _hand_scenario(**changes):
    """A Scenario built without `jaxdmp.scenario` (so without its checks)."""
    return dataclasses.replace(SC, **changes)


def _nan_chain():
    origins = np.stack([np.eye(4), np.eye(4)])
    origins[1, 0, 3] = np.nan
    return jaxdmp.kinematics.Chain.create(["a", "b"], [-1, 0], ["fixed", "revolute"], origins,
                               np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))


T, V, K = TypeError, ValueError, KeyError
ROWS = [
    # ---------------------------------------------------------------- geometry
    ("sphere-center-str", lambda: jaxdmp.sphere("abc", 0.1), T, "center"),
    ("sphere-center-none", lambda: jaxdmp.sphere(None, 0.1), T, "center"),
    ("sphere-center-complex", lambda: jaxdmp.sphere(np.zeros(3) + 1j, 0.1), T, "center"),
    ("sphere-center-shape", lambda: jaxdmp.sphere(np.zeros(2), 0.1), V, "center"),
    ("sphere-center-nan", lambda: jaxdmp.sphere([np.nan, 0, 0], 0.1), V, "center"),
    ("sphere-radius-neg", lambda: jaxdmp.sphere(np.zeros(3), -0.1), V, "radius"),
    ("sphere-radius-nan", lambda: jaxdmp.sphere(np.zeros(3), np.nan), V, "radius"),
    ("sphere-radius-str", lambda: jaxdmp.sphere(np.zeros(3), "r"), T, "radius"),
    ("sphere-batches", lambda: jaxdmp.sphere(np.zeros((2, 3)), np.ones(3)), V,
     "center.*radius"),
    ("as_capsule-type", lambda: jaxdmp.geometry.as_capsule("x"), T, "capsule"),
    ("separation-y-type", lambda: jaxdmp.separation(CAP, "y"), T, "y"),
    ("separation-x-inf", lambda: jaxdmp.separation(Capsule(np.zeros(3), np.full(3, np.inf),
                                                           0.1), CAP), V, "x.b"),
    ("separation-y-radius", lambda: jaxdmp.separation(CAP, Capsule(np.zeros(3), np.zeros(3),
                                                                   -1.0)), V, "y.radius"),
    ("separation-x-a-shape", lambda: jaxdmp.separation(Capsule(np.zeros(2), np.zeros(3), 0.1),
                                                       CAP), V, "x.a"),
    ("separation-x-a-none", lambda: jaxdmp.separation(Capsule(None, np.zeros(3), 0.1), CAP),
     T, "x.a"),
    ("separation-batches", lambda: jaxdmp.separation(
        jaxdmp.sphere(np.zeros((4, 3)), 0.1), jaxdmp.sphere(np.zeros((5, 3)), 0.1)), V,
     "x batch.*y batch"),
    ("pairwise-no-set", lambda: jaxdmp.geometry.pairwise_separation(CAP, SET2), V, "x"),
    ("nearest-mask-dtype", lambda: jaxdmp.nearest(SET2, SET2, np.ones((2, 2))), T, "mask"),
    ("nearest-mask-shape", lambda: jaxdmp.nearest(SET2, SET2, np.ones((3, 2), bool)), V,
     "mask"),
    ("nearest-y-nan", lambda: jaxdmp.nearest(SET2, jaxdmp.Capsule(np.full((2, 3), np.nan),
                                                                  np.zeros((2, 3)), 0.1)),
     V, "y.a"),
    # ---------------------------------------------------------------- kinematics, URDF
    ("fk-q-str", lambda: jaxdmp.forward_kinematics(CHAIN, "abc"), T, "q"),
    ("fk-q-none", lambda: jaxdmp.forward_kinematics(CHAIN, None), T, "q"),
    ("fk-q-complex", lambda: jaxdmp.forward_kinematics(CHAIN, np.zeros(7) + 1j), T, "q"),
    ("fk-q-shape", lambda: jaxdmp.forward_kinematics(CHAIN, np.zeros(6)), V, "q"),
    ("fk-q-nan", lambda: jaxdmp.forward_kinematics(CHAIN, np.full(7, np.nan)), V, "q"),
    ("fk-q-inf", lambda: jaxdmp.forward_kinematics(CHAIN, np.full(7, np.inf)), V, "q"),
    ("fk-base-shape", lambda: jaxdmp.forward_kinematics(CHAIN, np.zeros(7), np.eye(3)), V,
     "base"),
    ("fk-base-str", lambda: jaxdmp.forward_kinematics(CHAIN, np.zeros(7), "eye"), T, "base"),
    ("fk-base-batch", lambda: jaxdmp.forward_kinematics(CHAIN, np.zeros((2, 7)),
                                                        np.tile(np.eye(4), (3, 1, 1))), V,
     "base"),
    ("fk-chain-type", lambda: jaxdmp.forward_kinematics("gen3", np.zeros(7)), T, "chain"),
    ("fk-out", lambda: jaxdmp.forward_kinematics(CHAIN, np.zeros(7), out=np.zeros(3)), V,
     "out"),
    ("jacobian-frame-name", lambda: jaxdmp.jacobian(CHAIN, np.zeros(7), "nope"), V, "frame"),
    ("jacobian-frame-float", lambda: jaxdmp.jacobian(CHAIN, np.zeros(7), 1.5), T, "frame"),
    ("jacobian-point", lambda: jaxdmp.jacobian(CHAIN, np.zeros(7), 3, point=np.zeros(2)), V,
     "point"),
    ("chain-nan-origin", _nan_chain, V, "origin of the joint of frame 'b'"),
    ("urdf-missing", lambda: jaxdmp.load_urdf("/no/such/robot.urdf"), FileNotFoundError,
     "path_or_xml"),
    ("urdf-type", lambda: jaxdmp.load_urdf(123), T, "path_or_xml"),
    ("urdf-nan-origin", lambda: jaxdmp.load_urdf(NAN_URDF), V, "joint 'j1': origin"),
    ("urdf-tip-type", lambda: jaxdmp.load_urdf(urdf_text("gen3_7dof.urdf"), tip_link=3), T,
     "tip_link"),
    ("gen3-dof", lambda: jaxdmp.robots.kinova_gen3(5), V, "dof"),
    ("gen3-dof-float", lambda: jaxdmp.robots.kinova_gen3(7.0), T, "dof"),
    ("gen3-arm-camera", lambda: jaxdmp.kinova_gen3_arm(camera="yes"), T, "camera"),
    ("gen3-arm-base", lambda: jaxdmp.kinova_gen3_arm(base=np.eye(3)), V, "base"),
    ("arm-q-str", lambda: ARM.kinematics("q"), T, "q"),
    ("arm-base-str", lambda: ARM.kinematics(np.zeros(7), "b"), T, "base"),
    # ---------------------------------------------------------------- DMP
    ("dmp_params-dim0", lambda: jaxdmp.dmp_params(dim=0), V, "dim"),
    ("dmp_params-dim-neg", lambda: jaxdmp.dmp_params(dim=-1), V, "dim"),
    ("dmp_params-dim-float", lambda: jaxdmp.dmp_params(dim=2.5), T, "dim"),
    ("dmp_params-dim-str", lambda: jaxdmp.dmp_params(dim="3"), T, "dim"),
    ("dmp_params-n_basis", lambda: jaxdmp.dmp_params(n_basis=1), V, "n_basis"),
    ("dmp_params-n_basis-float", lambda: jaxdmp.dmp_params(n_basis=5.0), T, "n_basis"),
    ("dmp_params-K-neg", lambda: jaxdmp.dmp_params(K=-1.0), V, "K"),
    ("dmp_params-K-nan", lambda: jaxdmp.dmp_params(K=np.nan), V, "K"),
    ("dmp_params-K-str", lambda: jaxdmp.dmp_params(K="a"), T, "K"),
    ("dmp_params-K-shape", lambda: jaxdmp.dmp_params(K=np.ones(4)), V, "K"),
    ("dmp_params-D-neg", lambda: jaxdmp.dmp_params(D=-1.0), V, "D"),
    ("dmp_params-tau-zero", lambda: jaxdmp.dmp_params(tau=0.0), V, "tau"),
    ("dmp_params-tau-inf", lambda: jaxdmp.dmp_params(tau=np.inf), V, "tau"),
    ("dmp_params-alpha-neg", lambda: jaxdmp.dmp_params(alpha=-1.0), V, "alpha"),
    ("dmp_params-overlap", lambda: jaxdmp.dmp_params(overlap=1.5), V, "overlap"),
    ("dmp_params-overlap-none", lambda: jaxdmp.dmp_params(overlap=None), T, "overlap"),
    ("dmp_params-form-type", lambda: jaxdmp.dmp_params(form=3), T, "form"),
    ("dmp_params-form", lambda: jaxdmp.dmp_params(form="ijspeert"), V, "form"),
    ("dmp_params-weights", lambda: jaxdmp.dmp_params(weights=np.zeros((2, 20))), V,
     "weights"),
    ("dmp_params-dtype", lambda: jaxdmp.dmp_params(dtype=np.int32), T, "dtype"),
    ("dmp_rollout-dt-unstable", lambda: jaxdmp.dmp_rollout(DMP, np.zeros(3), np.ones(3), 0.2,
                                                           10), V, "dt"),
    ("dmp_rollout-dt-zero", lambda: jaxdmp.dmp_rollout(DMP, np.zeros(3), np.ones(3), 0.0, 10),
     V, "dt"),
    ("dmp_rollout-dt-nan", lambda: jaxdmp.dmp_rollout(DMP, np.zeros(3), np.ones(3), np.nan,
                                                      10), V, "dt"),
    ("dmp_rollout-dt-str", lambda: jaxdmp.dmp_rollout(DMP, np.zeros(3), np.ones(3), "0.01",
                                                      10), T, "dt"),
    ("dmp_rollout-dt-shape", lambda: jaxdmp.dmp_rollout(DMP, np.zeros(3), np.ones(3),
                                                        np.full(2, DT), 10), V, "dt"),
    ("dmp_rollout-dt-bool", lambda: jaxdmp.dmp_rollout(DMP, np.zeros(3), np.ones(3), True, 10),
     T, "dt"),
    ("dmp_rollout-steps-zero", lambda: jaxdmp.dmp_rollout(DMP, np.zeros(3), np.ones(3), DT, 0),
     V, "steps"),
    ("dmp_rollout-steps-float", lambda: jaxdmp.dmp_rollout(DMP, np.zeros(3), np.ones(3), DT,
                                                           10.0), T, "steps"),
    ("dmp_rollout-batches", lambda: jaxdmp.dmp_rollout(DMP, np.zeros((4, 3)), np.ones((5, 3)),
                                                       DT, 10), V, "x0 batch.*goal batch"),
    ("dmp_rollout-x0-nan", lambda: jaxdmp.dmp_rollout(DMP, np.full(3, np.nan), np.ones(3), DT,
                                                      10), V, "x0"),
    ("dmp_rollout-x0-dim", lambda: jaxdmp.dmp_rollout(DMP, np.zeros(2), np.ones(2), DT, 10), V,
     "x0"),
    ("dmp_rollout-v0-batch", lambda: jaxdmp.dmp_rollout(DMP, np.zeros((4, 3)), np.ones(3), DT,
                                                        10, v0=np.zeros((5, 3))), V, "v0"),
    ("dmp_rollout-coupling", lambda: jaxdmp.dmp_rollout(DMP, np.zeros(3), np.ones(3), DT, 10,
                                                        coupling_fn=3), T, "coupling_fn"),
    ("dmp_rollout-dmp", lambda: jaxdmp.dmp_rollout("dmp", np.zeros(3), np.ones(3), DT, 10), T,
     "dmp"),
    ("dmp_step-dt-unstable", lambda: jaxdmp.dmp_step(DMP, _state(), np.ones(3), np.zeros(3),
                                                     0.2), V, "dt"),
    ("dmp_step-dt-neg", lambda: jaxdmp.dmp_step(DMP, _state(), np.ones(3), np.zeros(3), -DT),
     V, "dt"),
    ("dmp_step-state", lambda: jaxdmp.dmp_step(DMP, (np.zeros(3),) * 3, np.ones(3),
                                               np.zeros(3), DT), T, "state"),
    ("dmp_acceleration-goal", lambda: jaxdmp.dmp.dmp_acceleration(DMP, _state(), "g", np.zeros(3)),
     T, "goal"),
    ("dmp_acceleration-x0", lambda: jaxdmp.dmp.dmp_acceleration(DMP, _state(), np.ones(3), None),
     V, "x0"),
    ("dmp_acceleration-coupling", lambda: jaxdmp.dmp.dmp_acceleration(
        DMP, _state(), np.ones(3), np.zeros(3), np.zeros(2)), V, "coupling"),
    ("forcing-s-nan", lambda: jaxdmp.dmp.forcing(DMP, np.nan), V, "s"),
    ("phase-tau", lambda: jaxdmp.dmp.phase(0.5, tau=0.0), V, "tau"),
    ("phase-t-str", lambda: jaxdmp.dmp.phase("t"), T, "t"),
    ("imitate-dt-zero", lambda: jaxdmp.imitate(DEMO, 0.0), V, "dt"),
    ("imitate-dt-neg", lambda: jaxdmp.imitate(DEMO, -DT), V, "dt"),
    ("imitate-demo-short", lambda: jaxdmp.imitate(DEMO[:2], DT), V, "demo"),
    ("imitate-demo-nan", lambda: jaxdmp.imitate(np.full((5, 3), np.nan), DT), V, "demo"),
    ("imitate-method", lambda: jaxdmp.imitate(DEMO, DT, method="gp"), V, "method"),
    ("imitate-K-zero", lambda: jaxdmp.imitate(DEMO, DT, K=0.0), V, "K"),
    ("imitate-regularization", lambda: jaxdmp.imitate(DEMO, DT, regularization=-1.0), V,
     "regularization"),
    ("imitate-form", lambda: jaxdmp.imitate(DEMO, DT, form="simplified"), V, "form"),
    # ---------------------------------------------------------------- gains
    ("gains-beta-neg", lambda: jaxdmp.gains(beta=-1.0), V, "beta"),
    ("gains-margin-zero", lambda: jaxdmp.gains(margin=0.0), V, "margin"),
    ("gains-gamma-nan", lambda: jaxdmp.gains(gamma=np.nan), V, "gamma"),
    ("gains-gamma-str", lambda: jaxdmp.gains(gamma="a"), T, "gamma"),
    ("gains-gamma-complex", lambda: jaxdmp.gains(gamma=1j), T, "gamma"),
    ("gains-repulsion-none", lambda: jaxdmp.gains(repulsion=None), T, "repulsion"),
    ("gains-dtype", lambda: jaxdmp.gains(dtype=np.int32), T, "dtype"),
    ("gains-batches", lambda: jaxdmp.gains(gamma=np.ones(3), beta=np.ones(4)), V,
     "gamma batch.*beta batch"),
    # ---------------------------------------------------------------- obstacles, monitor
    ("obstacles-capacity-float", lambda: jaxdmp.obstacles(SET2, capacity=4.0), T, "capacity"),
    ("obstacles-capacity-neg", lambda: jaxdmp.obstacles(SET2, capacity=-1), V, "capacity"),
    ("obstacles-capacity-small", lambda: jaxdmp.obstacles(SET2, capacity=1), V, "capacity"),
    ("obstacles-mask-dtype", lambda: jaxdmp.obstacles(SET2, mask=np.ones(2)), T, "mask"),
    ("obstacles-mask-shape", lambda: jaxdmp.obstacles(SET2, mask=np.ones(3, bool)), V, "mask"),
    ("obstacles-single", lambda: jaxdmp.obstacles(CAP), V, "capsules"),
    ("obstacles-type", lambda: jaxdmp.obstacles("x"), T, "capsules"),
    ("monitor-obstacles-type", lambda: jaxdmp.monitor(ARM, Q, "obs"), T, "obstacles"),
    ("monitor-q-no-arm-axis", lambda: jaxdmp.monitor(ARM, np.zeros(7), OBS), V, "q"),
    ("monitor-q-shape", lambda: jaxdmp.monitor(ARM, np.zeros((1, 6)), OBS), V, "q"),
    ("monitor-q-nan", lambda: jaxdmp.monitor(ARM, np.full((1, 7), np.nan), OBS), V, "q"),
    ("monitor-q-str", lambda: jaxdmp.monitor(ARM, "q", OBS), T, "q"),
    ("monitor-config-type", lambda: jaxdmp.monitor(ARM, Q, OBS, config="all"), T, "config"),
    ("monitor-config-links", lambda: jaxdmp.monitor(ARM, Q, OBS,
                                                    config=MonitorConfig(links=(99,))), V,
     "config.links"),
    ("monitor-arm-type", lambda: jaxdmp.monitor("gen3", Q, OBS), T, "arm"),
    ("monitor-base-shape", lambda: jaxdmp.monitor(ARM, Q, OBS, base=np.eye(3)), V, "base"),
    ("monitor-obstacle-nan", lambda: jaxdmp.monitor(ARM, Q, jaxdmp.Obstacles(
        Capsule(np.full((1, 3), np.nan), np.zeros((1, 3)), np.ones(1)), np.ones(1, bool))), V,
     "obstacles.capsules.a"),
    ("Monitor-capacity-float", lambda: jaxdmp.Monitor(ARM, capacity=2.5), T, "capacity"),
    ("Monitor-capacity-neg", lambda: jaxdmp.Monitor(ARM, capacity=-1), V, "capacity"),
    ("Monitor-n_arms", lambda: jaxdmp.Monitor(ARM, n_arms=0), V, "n_arms"),
    ("Monitor-dtype", lambda: jaxdmp.Monitor(ARM, dtype=np.int32), T, "dtype"),
    ("Monitor-bases", lambda: jaxdmp.Monitor(ARM, bases=np.eye(3)), V, "bases"),
    ("Monitor-arm", lambda: jaxdmp.Monitor("gen3"), T, "arm"),
    ("Monitor-add_sphere-radius-str", lambda: _monitor().add_sphere([0, 0, 0], "a"), T,
     "radius"),
    ("Monitor-add_sphere-radius-neg", lambda: _monitor().add_sphere([0, 0, 0], -1.0), V,
     "radius"),
    ("Monitor-add_sphere-center-shape", lambda: _monitor().add_sphere([0, 0], 0.1), V,
     "center"),
    ("Monitor-add_sphere-center-nan", lambda: _monitor().add_sphere([np.nan, 0, 0], 0.1), V,
     "center"),
    ("Monitor-add_capsule-b-none", lambda: _monitor().add_capsule([0, 0, 0], None, 0.1), T,
     "b"),
    ("Monitor-add_capsule-radius-inf", lambda: _monitor().add_capsule([0, 0, 0], [0, 0, 1],
                                                                      np.inf), V, "radius"),
    ("Monitor-move-unknown", lambda: _monitor().move(1, [0, 0, 0]), K, "handle"),
    ("Monitor-move-str", lambda: _monitor().move("h", [0, 0, 0]), T, "handle"),
    ("Monitor-move-a-nan", lambda: _monitor().move(0, [np.nan, 0, 0]), V, "a"),
    ("Monitor-remove-float", lambda: _monitor().remove(0.0), T, "handle"),
    ("Monitor-update_pose-q", lambda: _monitor().update_pose(np.zeros(6)), V, "q"),
    ("Monitor-update_pose-arm", lambda: _monitor().update_pose(np.zeros(7), arm=3), V, "arm"),
    ("Monitor-set_base-pose", lambda: _monitor().set_base(np.eye(3)), V, "pose"),
    # ---------------------------------------------------------------- scenario, rollout
    ("scenario-start-nan", lambda: jaxdmp.scenario(np.full(3, np.nan), np.ones(3), OBS), V,
     "start"),
    ("scenario-goal-shape", lambda: jaxdmp.scenario(np.zeros(3), np.ones(2), OBS), V, "goal"),
    ("scenario-goal-str", lambda: jaxdmp.scenario(np.zeros(3), "g", OBS), T, "goal"),
    ("scenario-obstacles", lambda: jaxdmp.scenario(np.zeros(3), np.ones(3), "obs"), T,
     "obstacles"),
    ("scenario-goal_velocity", lambda: jaxdmp.scenario(np.zeros(3), np.ones(3), OBS,
                                                       goal_velocity=np.ones(2)), V,
     "goal_velocity"),
    ("scenario-obstacle_velocity", lambda: jaxdmp.scenario(np.zeros(3), np.ones(3), OBS,
                                                           obstacle_velocity=np.ones((3, 3))),
     V, "obstacle_velocity"),
    ("scenario-base", lambda: jaxdmp.scenario(np.zeros((1, 7)), np.ones((1, 3)), OBS,
                                              base=np.eye(3)), V, "base"),
    ("rollout-steps-zero", lambda: jaxdmp.rollout(DMP, G, SC, 0, DT), V, "steps"),
    ("rollout-steps-float", lambda: jaxdmp.rollout(DMP, G, SC, 2.0, DT), T, "steps"),
    ("rollout-steps-none", lambda: jaxdmp.rollout(DMP, G, SC, None, DT), T, "steps"),
    ("rollout-dt-zero", lambda: jaxdmp.rollout(DMP, G, SC, 10, 0.0), V, "dt"),
    ("rollout-dt-nan", lambda: jaxdmp.rollout(DMP, G, SC, 10, np.nan), V, "dt"),
    ("rollout-dt-neg", lambda: jaxdmp.rollout(DMP, G, SC, 10, -DT), V, "dt"),
    ("rollout-dt-unstable", lambda: jaxdmp.rollout(DMP, G, SC, 10, 1.0), V, "dt"),
    ("rollout-dt-str", lambda: jaxdmp.rollout(DMP, G, SC, 10, "0.01"), T, "dt"),
    ("rollout-dt-shape", lambda: jaxdmp.rollout(DMP, G, SC, 10, np.full(2, DT)), V, "dt"),
    ("rollout-gains-type", lambda: jaxdmp.rollout(DMP, 35.0, SC, 10, DT), T, "gains"),
    ("rollout-gains-nan", lambda: jaxdmp.rollout(DMP, dataclasses.replace(G, gamma=np.nan), SC,
                                                 10, DT), V, "gains.gamma"),
    ("rollout-dmp-type", lambda: jaxdmp.rollout("dmp", G, SC, 10, DT), T, "dmp"),
    ("rollout-dmp-dim", lambda: jaxdmp.rollout(jaxdmp.dmp_params(dim=2), G, SC, 10, DT), V,
     "dmp"),
    ("rollout-scenario-type", lambda: jaxdmp.rollout(DMP, G, "sc", 10, DT), T, "scenario"),
    ("rollout-config-type", lambda: jaxdmp.rollout(DMP, G, SC, 10, DT, config="x"), T,
     "config"),
    ("rollout-goal_traj", lambda: jaxdmp.rollout(DMP, G, SC, 10, DT,
                                                 goal_traj=np.zeros((9, 3))), V, "goal_traj"),
    ("rollout-hand-batches", lambda: jaxdmp.rollout(DMP, G, _hand_scenario(
        start=np.zeros((4, 3)), goal=np.ones((5, 3)), goal_velocity=np.zeros((5, 3))), 10, DT),
     V, "scenario.start batch.*scenario.goal batch"),
    ("rollout-hand-goal-nan", lambda: jaxdmp.rollout(DMP, G, _hand_scenario(
        goal=np.full((2, 3), np.nan)), 10, DT), V, "scenario.goal"),
    ("rollout-arm-q", lambda: jaxdmp.rollout(DMP, G, SC, 10, DT, arm=ARM), V, "q"),
    # A (B, 3) goal beside B scenes of one arm (B, 1, 7): before, B x B rollouts ran silently.
    ("rollout-arm-goal-arms", lambda: jaxdmp.rollout(DMP, G, jaxdmp.scenario(
        np.zeros((3, 1, 7)), np.ones((3, 3)), _obstacles(3)), 10, DT, arm=ARM), V,
     r"scenario.goal: expected \(\.\.\., A, 3\) with the start's A = 1"),
    # A (B, 7) start is one scene of B arms: obstacles batched (B,) failed inside the step.
    ("rollout-arm-start-batch", lambda: jaxdmp.rollout(DMP, G, jaxdmp.scenario(
        np.zeros((3, 7)), np.ones((3, 3)), _obstacles(3)), 10, DT, arm=ARM), V,
     r"scenario.obstacles batch shape \(3,\) adds scenes the start lacks"),
    # ---------------------------------------------------------------- tuning
    ("evaluate-dt-zero", lambda: tuning.evaluate(DMP, G, SC, 10, 0.0), V, "dt"),
    ("evaluate-dt-nan", lambda: tuning.evaluate(DMP, G, SC, 10, np.nan), V, "dt"),
    ("evaluate-dt-large", lambda: tuning.evaluate(DMP, G, SC, 10, 1.0), V, "dt"),
    ("evaluate-dt-neg", lambda: tuning.evaluate(DMP, G, SC, 10, -DT), V, "dt"),
    ("evaluate-steps-3", lambda: tuning.evaluate(DMP, G, SC, 3, DT), V, "steps"),
    ("evaluate-steps-0", lambda: tuning.evaluate(DMP, G, SC, 0, DT), V, "steps"),
    ("evaluate-gains", lambda: tuning.evaluate(DMP, "g", SC, 10, DT), T, "gains"),
    ("evaluate-old-order", lambda: tuning.evaluate(G, DMP, SC, 10, DT), T, "Gains first"),
    ("rollout-arm-positional", lambda: jaxdmp.rollout(DMP, G, SC, 10, DT, ARM), T, "positional"),
    ("evaluate-scenarios", lambda: tuning.evaluate(DMP, G, "sc", 10, DT), T, "scenarios"),
    ("evaluate-weights", lambda: tuning.evaluate(DMP, G, SC, 10, DT, weights="w"), T,
     "weights"),
    ("evaluate-weights-margin", lambda: tuning.evaluate(
        DMP, G, SC, 10, DT, weights=tuning.LossWeights(margin=0.0)), V, "weights.margin"),
    ("evaluate-family-float", lambda: tuning.evaluate(DMP, G, SC, 10, DT,
                                                      family=np.zeros(2)), T, "family"),
    ("evaluate-family-range", lambda: tuning.evaluate(DMP, G, SC, 10, DT,
                                                      family=np.array([0, 3])), V, "family"),
    ("tune-dt-zero", lambda: tuning.tune(DMP, (SC, _info()), 10, 0.0, progress=False), V,
     "dt"),
    ("tune-dt-nan", lambda: tuning.tune(DMP, (SC, _info()), 10, np.nan, progress=False), V,
     "dt"),
    ("tune-steps-0", lambda: tuning.tune(DMP, (SC, _info()), 0, DT, progress=False), V,
     "steps"),
    ("tune-iterations", lambda: tuning.tune(DMP, (SC, _info()), 10, DT, iterations=0,
                                            progress=False), V, "iterations"),
    ("tune-params", lambda: tuning.tune(DMP, (SC, _info()), 10, DT, params=("nope",),
                                        progress=False), V, "params"),
    ("tune-params-str", lambda: tuning.tune(DMP, (SC, _info()), 10, DT, params="gamma",
                                            progress=False), T, "params"),
    ("tune-batch_size", lambda: tuning.tune(DMP, (SC, _info()), 10, DT, batch_size=0,
                                            progress=False), V, "batch_size"),
    ("tune-n_families", lambda: tuning.tune(DMP, (SC, _info()), 10, DT, n_families=1.5,
                                            progress=False), T, "n_families"),
    ("tune-scenarios", lambda: tuning.tune(DMP, "pool", 10, DT, progress=False), T,
     "scenarios"),
    ("tune-window", lambda: tuning.tune(DMP, SC, 10, DT, window=0, progress=False), V,
     "window"),
    ("tune-clip_norm", lambda: tuning.tune(DMP, SC, 10, DT, clip_norm=-1.0, progress=False), V,
     "clip_norm"),
    ("tune-patience-alone", lambda: tuning.tune(DMP, SC, 10, DT, patience=3, progress=False),
     V, "patience"),
    ("tune-held_out", lambda: tuning.tune(DMP, SC, 10, DT, held_out="test", progress=False),
     T, "held_out"),
    ("tune-families-no-info", lambda: tuning.tune(DMP, SC, 10, DT, n_families=2,
                                                  progress=False), V, "n_families"),
    ("tune-sampler-dt", lambda: tuning.tune(DMP, lambda key: None, 10, 0.0, progress=False), V,
     "dt"),
    ("loss_terms-trajectory", lambda: tuning.loss_terms("tr", SC, DT), T, "trajectory"),
    # ---------------------------------------------------------------- scenario generators
    ("point_scenarios-batch-zero", lambda: scenarios.point_scenarios(0), V, "batch"),
    ("point_scenarios-batch-float", lambda: scenarios.point_scenarios(2.0), T, "batch"),
    ("point_scenarios-split", lambda: scenarios.point_scenarios(2, split="val"), V, "split"),
    ("point_scenarios-family", lambda: scenarios.point_scenarios(2, family="x"), V, "family"),
    ("point_scenarios-seed", lambda: scenarios.point_scenarios(2, seed=1.5), T, "seed"),
    ("point_scenarios-length", lambda: scenarios.point_scenarios(2, length=(1.0, 0.5)), V,
     "length"),
    ("point_scenarios-box", lambda: scenarios.point_scenarios(2, box=np.nan), V, "box"),
    ("point_scenarios-dtype", lambda: scenarios.point_scenarios(2, dtype=np.int32), T, "dtype"),
    ("point_scenarios-spec", lambda: scenarios.point_scenarios(2, spec="s"), T, "spec"),
    ("ObstacleSpec-capacity", lambda: scenarios.ObstacleSpec(capacity=0), V, "capacity"),
    ("ObstacleSpec-capacity-float", lambda: scenarios.ObstacleSpec(capacity=2.0), T, "capacity"),
    ("ObstacleSpec-on_line", lambda: scenarios.ObstacleSpec(on_line=2.0), V, "on_line"),
    ("ObstacleSpec-radius", lambda: scenarios.ObstacleSpec(radius=(0.1, np.nan)), V, "radius"),
    ("ObstacleSpec-tau", lambda: scenarios.ObstacleSpec(tau=0.0), V, "tau"),
    ("arm_scenarios-n_arms", lambda: scenarios.arm_scenarios(ARM, 2, n_arms=3), V, "n_arms"),
    ("arm_scenarios-q_nominal", lambda: scenarios.arm_scenarios(ARM, 2, q_nominal=(0.0,) * 6), V,
     "q_nominal"),
    ("arm_scenarios-arm", lambda: scenarios.arm_scenarios("gen3", 2), T, "arm"),
    ("arm_scenarios-link_obstacles", lambda: scenarios.arm_scenarios(ARM, 2, link_obstacles=-0.1),
     V, "link_obstacles"),
    ("split_key-split-type", lambda: scenarios.split_key(0, split=1), T, "split"),
    # ---------------------------------------------------------------- sharding
    ("sharded_rollout-dt", lambda: sharding.sharded_rollout(DMP, G, SC, 10, 0.0), V, "dt"),
    ("sharded_rollout-steps", lambda: sharding.sharded_rollout(DMP, G, SC, 0, DT), V, "steps"),
    ("sharded_rollout-config", lambda: sharding.sharded_rollout(DMP, G, SC, 10, DT, config=1), T,
     "config"),
    ("shard_scenarios-batch_size", lambda: sharding.shard_scenarios(SC, batch_size=0), V,
     "batch_size"),
    ("shard_scenarios-axis", lambda: sharding.shard_scenarios(SC, axis=2), V, "axis"),
    ("initialize_distributed-num", lambda: sharding.initialize_distributed("h:1", 0, 0), V,
     "num_processes"),
    ("initialize_distributed-id", lambda: sharding.initialize_distributed("h:1", 2, 1.0), T,
     "process_id"),
    ("initialize_distributed-address", lambda: sharding.initialize_distributed(None, 1, 0), T,
     "coordinator_address"),
]


def _info():
    return scenarios.ScenarioInfo(np.zeros(2, np.int32), np.ones(2), np.ones(2, np.int32))


@pytest.mark.parametrize("call, error, name", [pytest.param(c, e, n, id=i)
                                               for i, c, e, n in ROWS])
def test_bad_input_raises_naming_the_argument(call, error, name):
    with pytest.raises(error) as info:
        call()
    # Exactly the documented type (a KeyError or FileNotFoundError, not some ValueError).
    assert type(info.value) is error, repr(info.value)
    assert re.search(name, str(info.value)), f"{name!r} not in {info.value!s}"


def test_the_table_is_large_and_covers_every_public_entry_point():
    assert len(ROWS) >= 100
    ids = " ".join(r[0] for r in ROWS)
    for entry in ("sphere", "as_capsule", "separation", "pairwise", "nearest", "fk",
                  "jacobian", "chain", "urdf", "gen3", "dmp_params", "dmp_rollout",
                  "dmp_step", "dmp_acceleration", "forcing", "phase", "imitate", "gains",
                  "obstacles", "monitor", "Monitor", "scenario", "rollout", "evaluate",
                  "tune", "loss_terms", "point_scenarios", "arm_scenarios", "ObstacleSpec",
                  "split_key", "sharded_rollout", "shard_scenarios", "initialize_distributed"):
        assert entry in ids, entry


# ---------------------------------------------------------------------- the helpers


def test_scalar_and_int_helpers_accept_0d_arrays_and_refuse_the_rest():
    for v in (0.01, np.float32(0.01), np.array(0.01), jnp.float32(0.01), jnp.asarray(0.01), 1):
        assert _checks.as_scalar("dt", v, positive=True) == pytest.approx(0.01 if v != 1 else 1,
                                                                         rel=1e-6)
    for v in (50, np.int64(50), np.array(50), jnp.int32(50)):
        assert _checks.as_int("steps", v, minimum=1) == 50
    with pytest.raises(TypeError, match="steps"):
        _checks.as_int("steps", 50.0)
    with pytest.raises(TypeError, match="steps"):
        _checks.as_int("steps", True)
    with pytest.raises(ValueError, match="steps"):
        _checks.as_int("steps", np.array([1, 2]))
    with pytest.raises(TypeError, match="steps"):
        jax.jit(lambda n: _checks.as_int("steps", n))(3)
    # A traced dt is returned unchecked (inside the user's jit), not refused.
    out = jax.jit(lambda d: _checks.as_scalar("dt", d, positive=True) * 2)(0.5)
    assert float(out) == 1.0
    with pytest.raises(ValueError, match=r"q: expected shape \(\.\.\., 7\)"):
        _checks.check_shape("q", np.zeros((2, 6)), (..., 7))
    _checks.check_shape("q", np.zeros((2, 5, 7)), (..., None, 7))
    assert _checks.broadcast_named(("a", (4, 1)), ("b", (3,))) == (4, 3)


# ---------------------------------------------------------------------- correct results


def _brute_force_self_clearance(arm, q):
    """Minimum over the arm's self pairs of the exact capsule separations (geometry kernel,
    pair by pair): the no-obstacle clearance of one arm."""
    caps = jaxdmp.arm.capsules(arm, q)
    return min(float(jaxdmp.separation(caps[..., i], caps[..., j]).distance[0])
               for i, j in arm.self_pairs)


def test_empty_obstacle_sets_mean_no_contact():
    x = jaxdmp.sphere(np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]), np.array([0.1, 0.2]))
    empty = jaxdmp.sphere(np.zeros((0, 3)), np.zeros(0))
    near = jaxdmp.nearest(x, empty)
    np.testing.assert_array_equal(near.separation.distance, [NO_CONTACT, NO_CONTACT])
    np.testing.assert_array_equal(near.valid, [False, False])
    assert jaxdmp.geometry.pairwise_separation(x, empty).distance.shape == (2, 0)

    obs0 = jaxdmp.obstacles(empty)
    assert obs0.capacity == 0
    q = np.array([[0.1, 0.5, -0.2, 1.4, 0.3, 0.7, 0.0]])
    res = jaxdmp.monitor(ARM, q, obs0, config=MonitorConfig(all_pairs=True))
    np.testing.assert_array_equal(res.obstacle.separation.distance, NO_CONTACT)
    assert not np.any(res.obstacle.valid)
    assert res.all_obstacles.distance.shape == (1, ARM.n_links, 0)
    # The clearance is then the self-collision clearance, brute force pair by pair.
    np.testing.assert_allclose(res.clearance[0], _brute_force_self_clearance(ARM, q),
                               atol=1e-12)


def test_monitor_grows_from_capacity_zero():
    mon = jaxdmp.Monitor(ARM, capacity=0, dtype=np.float64)
    q = np.array([0.1, 0.5, -0.2, 1.4, 0.3, 0.7, 0.0])
    mon.update_pose(q)
    np.testing.assert_array_equal(mon.distance_to_objects(), NO_CONTACT)
    centre = np.array([0.45, 0.05, 0.35])
    h = mon.add_sphere(centre, 0.04)
    assert h == 0 and mon.capacity == 1
    caps = jaxdmp.arm.capsules(ARM, q[None])
    ref = [float(jaxdmp.separation(caps[0, k], jaxdmp.sphere(centre, 0.04)).distance)
           for k in range(ARM.n_links)]
    np.testing.assert_allclose(mon.distance_to_objects()[0], ref, atol=1e-9)
    assert mon.add_sphere([0.0, 0.0, 2.0], 0.1) == 1 and mon.capacity == 2


def _spring_damper(x0, goal, K, D, dt, steps):
    """Seed eq. 6 without obstacles (tau = 1), semi-implicit Euler, in NumPy."""
    x, v, xs = np.array(x0, float), np.zeros(3), []
    for _ in range(steps):
        v = v + dt * (K * (goal - x) - D * v)
        x = x + dt * v
        xs.append(x.copy())
    return np.array(xs)


@pytest.fixture(scope="module")
def empty_world():
    obs0 = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((0, 3)), np.zeros(0)))
    x0, goal = np.array([0.1, -0.2, 0.3]), np.array([0.6, 0.3, 0.1])
    return jaxdmp.scenario(x0, goal, obs0), x0, goal


def test_point_rollout_with_no_obstacles_is_the_plain_dmp(empty_world):
    sc, x0, goal = empty_world
    tr = jaxdmp.rollout(DMP_S, G, sc, 40, DT)
    np.testing.assert_array_equal(tr.clearance, NO_CONTACT)
    np.testing.assert_array_equal(tr.field, 0.0)
    ref = _spring_damper(x0, goal, float(DMP_S.K), float(DMP_S.D), DT, 40)
    np.testing.assert_allclose(tr.x, ref, rtol=0, atol=1e-12)
    # evaluate and tune on an empty world: finite losses, no collision.
    ev = tuning.evaluate(DMP_S, G, (_batch(sc), None), 8, DT)
    assert np.isfinite(ev.loss) and ev.collision_rate == 0.0


def _batch(sc):
    return jax.tree.map(lambda v: None if v is None else np.asarray(v)[None], sc)


def test_arm_rollout_with_no_obstacles():
    obs0 = jaxdmp.obstacles(jaxdmp.sphere(np.zeros((0, 3)), np.zeros(0)))
    q0 = np.array([[0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0]])
    goal = np.array([[0.5, 0.1, 0.4]])
    tr = jaxdmp.rollout(DMP, G, jaxdmp.scenario(q0, goal, obs0), 3, DT, arm=ARM)
    assert np.all(np.isfinite(tr.q))
    np.testing.assert_array_equal(tr.clearance, NO_CONTACT)  # one arm: no obstacle at all


def test_zero_d_dt_and_steps_give_the_float_trajectory(empty_world):
    sc, x0, goal = empty_world
    ref = jaxdmp.rollout(DMP_S, G, sc, 20, 0.01)
    for dt in (np.array(0.01), jnp.asarray(0.01), np.float64(0.01)):
        tr = jaxdmp.rollout(DMP_S, G, sc, jnp.int32(20), dt)
        np.testing.assert_array_equal(tr.x, ref.x)
    d_ref = jaxdmp.dmp_rollout(DMP, x0, goal, 0.01, 20).x
    np.testing.assert_array_equal(jaxdmp.dmp_rollout(DMP, x0, goal, np.array(0.01),
                                                     np.int64(20)).x, d_ref)
    # float32 throughout, with a float32 0-d dt: the float dt's trajectory.
    sc32 = jaxdmp.scenario(x0.astype(np.float32), goal.astype(np.float32), sc.obstacles)
    dmp32 = jaxdmp.dmp_params(form="simplified", dtype=np.float32)
    g32 = jaxdmp.gains(dtype=np.float32)
    a = jaxdmp.rollout(dmp32, g32, sc32, 20, 0.01).x
    b = jaxdmp.rollout(dmp32, g32, sc32, 20, jnp.float32(0.01)).x
    assert a.dtype == jnp.float32
    np.testing.assert_array_equal(a, b)


def _reduced(q):
    """The float32 angles reduced to (-pi, pi] in float64 (np.remainder of the exact float32
    value; float64's 2 pi is good to ~1e-6 rad at |q| = 1e10)."""
    r = np.remainder(np.asarray(q, np.float32).astype(np.float64), 2 * np.pi)
    return np.where(r > np.pi, r - 2 * np.pi, r)


def _orthonormal_error(poses):
    rot = np.asarray(poses, np.float64)[..., :3, :3]
    return np.abs(np.einsum("...ij,...kj->...ik", rot, rot) - np.eye(3)).max()


def test_float32_fk_at_huge_angles_equals_fk_at_the_reduced_angle():
    q = np.array([1e10, -1e10, 3.3e9, 1e10, 7.7e9, -2e10, 1e10], np.float32)
    poses = jaxdmp.forward_kinematics(CHAIN, jnp.asarray(q))
    assert poses.dtype == jnp.float32 and np.all(np.isfinite(poses))
    assert _orthonormal_error(poses) < 1e-6
    ref = jaxdmp.forward_kinematics(CHAIN, jnp.asarray(_reduced(q), jnp.float32))
    np.testing.assert_allclose(poses, ref, atol=2e-5)
    # The reference in float64 too: the angles themselves agree to float32 tolerance.
    ref64 = jaxdmp.forward_kinematics(CHAIN, jnp.asarray(_reduced(q), jnp.float64))
    np.testing.assert_allclose(poses, ref64, atol=2e-5)
    # The reduction has derivative 1: the Jacobian at q is the one at the reduced angle.
    grad = jax.jacfwd(lambda x: jaxdmp.forward_kinematics(CHAIN, x)[-1, :3, 3])
    np.testing.assert_allclose(grad(jnp.asarray(q)),
                               grad(jnp.asarray(_reduced(q), jnp.float32)), atol=1e-4)


def test_float32_fk_stays_orthonormal_for_any_angle():
    rng = np.random.default_rng(16)
    q = (np.sign(rng.normal(size=(400, 7))) * 10.0 ** rng.uniform(-3, 38.5, (400, 7)))
    q = q.astype(np.float32)
    assert np.all(np.isfinite(q))
    poses = jaxdmp.forward_kinematics(CHAIN, jnp.asarray(q))
    assert np.all(np.isfinite(poses)) and _orthonormal_error(poses) < 2e-6
    # Against the float64 FK at the float64-reduced angles where float64's own reduction is
    # good to ~1e-6 rad (|q| < 1e10); everywhere, the sin and cos against XLA's float32 sin
    # and cos (a full range reduction, ~10x slower than the polynomial).
    small = np.all(np.abs(q) < 1e10, axis=-1)
    ref = jaxdmp.forward_kinematics(CHAIN, jnp.asarray(_reduced(q[small]), jnp.float64))
    np.testing.assert_allclose(poses[small], ref, atol=3e-5)
    from jaxdmp.kinematics import _sincos_poly

    s, c = _sincos_poly(jnp.asarray(q.ravel()))
    np.testing.assert_allclose(s, jnp.sin(jnp.asarray(q.ravel())), atol=2e-6)
    np.testing.assert_allclose(c, jnp.cos(jnp.asarray(q.ravel())), atol=2e-6)


def test_far_spheres_give_a_finite_distance_and_the_right_normal():
    rng = np.random.default_rng(3)
    f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    for scale in (1e20, 1e30, 1e37, 1e-30):
        a = rng.normal(size=(8, 3)) * scale
        b = rng.normal(size=(8, 3)) * scale
        ra = np.abs(rng.normal(size=8)) * scale * 0.01
        rb = np.abs(rng.normal(size=8)) * scale * 0.01
        sep = jaxdmp.separation(jaxdmp.sphere(f32(a), f32(ra)), jaxdmp.sphere(f32(b), f32(rb)))
        a64, b64 = (np.asarray(f32(v), np.float64) for v in (a, b))
        gap = b64 - a64
        dist = np.linalg.norm(gap, axis=-1)
        ref_d = dist - np.asarray(f32(ra), np.float64) - np.asarray(f32(rb), np.float64)
        assert sep.distance.dtype == jnp.float32 and np.all(np.isfinite(sep.distance))
        np.testing.assert_allclose(sep.distance, ref_d, rtol=1e-5)
        np.testing.assert_allclose(sep.normal, gap / dist[:, None], atol=1e-6)
        np.testing.assert_allclose(sep.point_y, b64 - np.asarray(f32(rb))[:, None]
                                   * gap / dist[:, None], rtol=1e-5, atol=scale * 1e-6)
    # Capsules far away, pairwise: against a float64 NumPy point-segment distance.
    far = 1e20
    x = jaxdmp.Capsule(f32([[0.0, 0.0, 0.0]]), f32([[far, 0.0, 0.0]]), f32([1.0]))
    y = jaxdmp.sphere(f32([[0.5 * far, 2 * far, 0.0]]), f32([0.0]))
    sep = jaxdmp.geometry.pairwise_separation(x, y)
    np.testing.assert_allclose(sep.distance[0, 0], 2 * far - 1.0, rtol=1e-6)
    np.testing.assert_allclose(sep.normal[0, 0], [0.0, 1.0, 0.0], atol=1e-6)


def test_scaling_leaves_ordinary_separations_bit_identical():
    """The power-of-two scaling is exact: at ordinary magnitudes (float64) the public
    separation equals the raw, unscaled kernel (to a few ulps: XLA may fuse the scaled
    products differently)."""
    from jaxdmp.geometry import _prepare, separation_kernel

    rng = np.random.default_rng(0)
    x = Capsule(rng.normal(size=(64, 3)), rng.normal(size=(64, 3)), np.abs(rng.normal(size=64)))
    y = Capsule(rng.normal(size=(64, 3)), rng.normal(size=(64, 3)), np.abs(rng.normal(size=64)))
    raw = jax.jit(lambda x, y: separation_kernel(*_prepare(x, y)))(x, y)
    pub = jaxdmp.separation(x, y)
    np.testing.assert_allclose(pub.distance, raw.distance, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(pub.normal, raw.normal, rtol=1e-12, atol=1e-12)


def test_gains_class_fields_checked_when_built_by_hand():
    bad = Gains(*(np.float64(v) for v in (35.0, np.inf, 0.0, 1.0, 0.15, 0.5, 0.02, 0.15)))
    with pytest.raises(ValueError, match="gains.beta"):
        jaxdmp.rollout(DMP, bad, SC, 10, DT)


def test_scenario_type_is_checked_by_sharding_helpers():
    with pytest.raises(TypeError, match="scenario"):
        sharding.scenario_batch_size("sc")
    assert isinstance(SC, Scenario)
