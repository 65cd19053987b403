"""jaxdmp: differentiable, batched, jit-compiled collision monitoring and DMP obstacle avoidance.

Public names are re-exported here; each lives in a module of its own (see README).
"""

from jaxdmp import (  # namespaces: jaxdmp.metrics.reached, ...
    boxes,
    metrics,
    point_clouds,
    scene_report,
)
from jaxdmp.arm import (
    Arm,
    ArmKinematics,
    FunctionalArm,
    capsules,
    derive_self_pairs,
    kinova_gen3_arm,
    point_jacobian,
)
from jaxdmp.cache import enable_compilation_cache
from jaxdmp.control import ArmState, ControlConfig, Gains, StepRecord, gains
from jaxdmp.controller import (
    Command,
    Controller,
    ControllerState,
    controller_state,
    controller_step,
)
from jaxdmp.dmp import (
    DMP,
    DMPState,
    dmp_acceleration,
    dmp_params,
    dmp_rollout,
    dmp_step,
    forcing,
    imitate,
    phase,
)
from jaxdmp.field import BETA_PYDMP, GAMMA_PYDMP, GAMMA_SEED, steering_acceleration
from jaxdmp.geometry import (
    NO_CONTACT,
    Capsule,
    Nearest,
    Separation,
    as_capsule,
    nearest,
    pairwise_separation,
    separation,
    sphere,
)
from jaxdmp.kinematics import Chain, forward_kinematics, jacobian
from jaxdmp.monitor import (
    Monitor,
    MonitorConfig,
    MonitorResult,
    Obstacles,
    monitor,
    obstacles,
    synchronous_dispatch,
)
from jaxdmp.robots import kinova_gen3
from jaxdmp.rollout import Scenario, Trajectory, rollout, scenario
from jaxdmp.scenarios import (
    FAMILIES,
    ObstacleSpec,
    ScenarioInfo,
    arm_scenarios,
    point_scenarios,
    sample_arm,
    sample_point,
    split_key,
)
from jaxdmp.sharding import (
    cpu_devices,
    initialize_distributed,
    scenario_mesh,
    shard_scenarios,
    sharded_rollout,
)
from jaxdmp.tuning import (
    Evaluation,
    Losses,
    LossWeights,
    TuneResult,
    evaluate,
    family_gains,
    loss_terms,
    tune,
)
from jaxdmp.urdf import load_urdf

__version__ = "0.1.0"

__all__ = [
    "enable_compilation_cache",
    "BETA_PYDMP",
    "DMP",
    "DMPState",
    "GAMMA_PYDMP",
    "GAMMA_SEED",
    "dmp_acceleration",
    "dmp_params",
    "dmp_rollout",
    "dmp_step",
    "forcing",
    "imitate",
    "phase",
    "steering_acceleration",
    "NO_CONTACT",
    "Capsule",
    "Nearest",
    "Separation",
    "as_capsule",
    "nearest",
    "pairwise_separation",
    "separation",
    "sphere",
    "Chain",
    "forward_kinematics",
    "jacobian",
    "load_urdf",
    "kinova_gen3",
    "Arm",
    "ArmKinematics",
    "FunctionalArm",
    "capsules",
    "derive_self_pairs",
    "kinova_gen3_arm",
    "point_jacobian",
    "ArmState",
    "ControlConfig",
    "Gains",
    "StepRecord",
    "gains",
    "Command",
    "Controller",
    "ControllerState",
    "controller_state",
    "controller_step",
    "Monitor",
    "MonitorConfig",
    "MonitorResult",
    "Obstacles",
    "monitor",
    "obstacles",
    "synchronous_dispatch",
    "Scenario",
    "Trajectory",
    "rollout",
    "scenario",
    "cpu_devices",
    "initialize_distributed",
    "scenario_mesh",
    "shard_scenarios",
    "sharded_rollout",
    "FAMILIES",
    "ObstacleSpec",
    "ScenarioInfo",
    "arm_scenarios",
    "point_scenarios",
    "sample_arm",
    "sample_point",
    "split_key",
    "Evaluation",
    "Losses",
    "LossWeights",
    "TuneResult",
    "evaluate",
    "family_gains",
    "loss_terms",
    "tune",
    "boxes",
    "metrics",
    "point_clouds",
    "scene_report",
]
