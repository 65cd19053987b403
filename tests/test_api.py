"""The top level's shape (issue 19): ~30 names a script writes first, the rest in namespaces;
former top-level names resolve with a DeprecationWarning naming their new home."""

import importlib
import inspect
import warnings

import pytest

import jaxdmp

# What the top level holds, written out by hand (the reference the module is checked against).
TOP = {
    "enable_compilation_cache", "synchronous_dispatch",
    "DMP", "dmp_params", "dmp_step", "dmp_rollout", "imitate", "steering_acceleration",
    "Capsule", "sphere", "separation", "nearest",
    "forward_kinematics", "jacobian", "load_urdf", "Arm", "kinova_gen3_arm",
    "Gains", "gains", "ControlConfig", "Controller", "Command", "controller_step",
    "Monitor", "MonitorConfig", "Obstacles", "obstacles", "monitor",
    "Scenario", "Trajectory", "rollout", "scenario",
}


def test_top_level_is_the_short_list():
    assert set(jaxdmp.__all__) == TOP and len(jaxdmp.__all__) == len(TOP) <= 32
    # Nothing public defined at the top level beyond __all__ and the namespaces (no drift
    # between the imports and the list).
    defined = {n for n, v in vars(jaxdmp).items() if not n.startswith("_")
               and not inspect.ismodule(v) and n != "annotations"}
    assert defined == TOP
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in jaxdmp.__all__:
            assert getattr(jaxdmp, name) is not None
    assert set(dir(jaxdmp)) >= TOP | set(jaxdmp._NAMESPACES)


@pytest.mark.parametrize("name", sorted(jaxdmp._NAMESPACES))
def test_namespaces_are_modules_with_their_lists(name):
    mod = getattr(jaxdmp, name)
    assert inspect.ismodule(mod) and mod.__name__ == f"jaxdmp.{name}"
    for member in getattr(mod, "__all__", ()):
        assert hasattr(mod, member), f"jaxdmp.{name}.__all__ names a missing {member}"


@pytest.mark.parametrize("name", sorted(jaxdmp._MOVED))
def test_former_names_warn_and_resolve_to_their_new_home(name):
    home = importlib.import_module(f"jaxdmp.{jaxdmp._MOVED[name]}")
    assert name in home.__all__  # documented where it now lives
    with pytest.warns(DeprecationWarning, match=rf"jaxdmp\.{name} is now "
                                                rf"jaxdmp\.{jaxdmp._MOVED[name]}\.{name}"):
        obj = getattr(jaxdmp, name)
    assert obj is getattr(home, name)


def test_extras_load_on_first_use_and_unknown_names_fail():
    for name in ("viz", "plots", "mujoco"):
        assert getattr(jaxdmp, name).__name__ == f"jaxdmp.{name}"
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        jaxdmp.nonexistent  # noqa: B018
