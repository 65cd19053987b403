"""jaxdmp: differentiable, batched, jit-compiled collision monitoring and DMP obstacle avoidance.

The top level holds what a script writes first (~30 names: DMPs, capsule distances, FK, the arm,
the controller, the monitor, rollouts); everything else lives in its module's namespace,
imported with the package: `jaxdmp.scenarios` (seeded scene families), `jaxdmp.tuning`
(gradient tuning of the gains), `jaxdmp.sharding` (rollouts over devices and hosts),
`jaxdmp.geometry`, `jaxdmp.kinematics`, `jaxdmp.dmp`, `jaxdmp.field`, `jaxdmp.safety`,
`jaxdmp.metrics`, the other shapes (`jaxdmp.boxes`, `jaxdmp.superquadrics`,
`jaxdmp.point_clouds`, `jaxdmp.volumetric`), ... The modules of the optional extras
(`jaxdmp.mujoco`, `jaxdmp.viz`, `jaxdmp.plots`) load on first use. Names that used to live at
the top level still resolve there, with a DeprecationWarning naming their new home.
"""

from __future__ import annotations

import importlib
import warnings

# Namespaces (`jaxdmp.scenarios.arm_scenarios`, `jaxdmp.tuning.tune`, ...): redundant aliases
# mark them as re-exports.
from jaxdmp import arm as arm
from jaxdmp import boxes as boxes
from jaxdmp import control as control
from jaxdmp import controller as controller
from jaxdmp import dmp as dmp
from jaxdmp import field as field
from jaxdmp import geometry as geometry
from jaxdmp import kinematics as kinematics
from jaxdmp import metrics as metrics
from jaxdmp import orientation as orientation
from jaxdmp import point_clouds as point_clouds
from jaxdmp import qp as qp
from jaxdmp import robots as robots
from jaxdmp import safety as safety
from jaxdmp import scenarios as scenarios
from jaxdmp import scene_report as scene_report
from jaxdmp import seed as seed
from jaxdmp import sharding as sharding
from jaxdmp import shipped as shipped
from jaxdmp import superquadrics as superquadrics
from jaxdmp import tuning as tuning
from jaxdmp import urdf as urdf
from jaxdmp import volumetric as volumetric
from jaxdmp import world as world
from jaxdmp.arm import Arm, kinova_gen3_arm
from jaxdmp.cache import enable_compilation_cache
from jaxdmp.control import ControlConfig, Gains, gains
from jaxdmp.controller import Command, Controller, controller_step
from jaxdmp.dmp import DMP, dmp_params, dmp_rollout, dmp_step, imitate
from jaxdmp.field import steering_acceleration
from jaxdmp.geometry import Capsule, nearest, separation, sphere
from jaxdmp.kinematics import forward_kinematics, jacobian
from jaxdmp.monitor import Monitor, MonitorConfig, monitor, synchronous_dispatch
from jaxdmp.rollout import Scenario, Trajectory, rollout, scenario
from jaxdmp.urdf import load_urdf
from jaxdmp.world import Obstacles, obstacles

__version__ = "0.2.0"

# The one list of the top level (static, so that IDEs and the API reference read it;
# tests/test_api.py checks it against what this module defines).
__all__ = [
    # set-up
    "enable_compilation_cache", "synchronous_dispatch",
    # DMPs and the steering field
    "DMP", "dmp_params", "dmp_step", "dmp_rollout", "imitate", "steering_acceleration",
    # distances
    "Capsule", "sphere", "separation", "nearest",
    # kinematics and arms
    "forward_kinematics", "jacobian", "load_urdf", "Arm", "kinova_gen3_arm",
    # closed loop
    "Gains", "gains", "ControlConfig", "Controller", "Command", "controller_step",
    # monitoring
    "Monitor", "MonitorConfig", "Obstacles", "obstacles", "monitor",
    # batched rollouts
    "Scenario", "Trajectory", "rollout", "scenario",
]

# (`jaxdmp.monitor` and `jaxdmp.rollout` are the functions, which shadow their modules'
# attributes, so `import jaxdmp.rollout as R` binds the function too; the modules:
# `importlib.import_module("jaxdmp.rollout")`.)
_NAMESPACES = (
    "arm",
    "boxes",
    "control",
    "controller",
    "dmp",
    "field",
    "geometry",
    "kinematics",
    "metrics",
    "orientation",
    "point_clouds",
    "qp",
    "robots",
    "safety",
    "scenarios",
    "seed",
    "scene_report",
    "sharding",
    "shipped",
    "superquadrics",
    "tuning",
    "urdf",
    "volumetric",
    "world",
)
_EXTRAS = {"mujoco": "mujoco", "viz": "views", "plots": "views"}  # module -> pip extra

# Former top-level names -> the module that holds them (resolved with a DeprecationWarning).
_MOVED = {
    **dict.fromkeys(("BETA_PYDMP", "GAMMA_PYDMP", "GAMMA_SEED"), "field"),
    **dict.fromkeys(("DMPState", "dmp_acceleration", "forcing", "phase"), "dmp"),
    **dict.fromkeys(("NO_CONTACT", "Nearest", "Separation", "as_capsule",
                     "pairwise_separation"), "geometry"),
    "Chain": "kinematics",
    "kinova_gen3": "robots",
    **dict.fromkeys(("ArmKinematics", "FunctionalArm", "capsules", "derive_self_pairs",
                     "point_jacobian"), "arm"),
    **dict.fromkeys(("ArmState", "StepRecord"), "control"),
    **dict.fromkeys(("ControllerState", "controller_state"), "controller"),
    "MonitorResult": "monitor",
    **dict.fromkeys(("cpu_devices", "initialize_distributed", "scenario_mesh",
                     "shard_scenarios", "sharded_rollout"), "sharding"),
    **dict.fromkeys(("FAMILIES", "ObstacleSpec", "ScenarioInfo", "arm_scenarios",
                     "point_scenarios", "sample_arm", "sample_point", "split_key"), "scenarios"),
    **dict.fromkeys(("Evaluation", "Losses", "LossWeights", "TuneResult", "evaluate",
                     "family_gains", "loss_terms", "tune"), "tuning"),
}


def __getattr__(name: str):
    """The optional-extra modules on first use; former top-level names, with a warning."""
    if name in _EXTRAS:
        try:
            return importlib.import_module(f"jaxdmp.{name}")
        except ImportError as err:
            raise ImportError(f"jaxdmp.{name} needs the [{_EXTRAS[name]}] extra: pip install "
                              f"'jaxdmp[{_EXTRAS[name]}]' ({err})") from err
    if name in _MOVED:
        home = _MOVED[name]
        warnings.warn(f"jaxdmp.{name} is now jaxdmp.{home}.{name}", DeprecationWarning,
                      stacklevel=2)
        return getattr(importlib.import_module(f"jaxdmp.{home}"), name)
    raise AttributeError(f"module 'jaxdmp' has no attribute {name!r}")


def __dir__():
    return sorted({*__all__, *_NAMESPACES, *_EXTRAS, "__version__"})
