"""The documentation builds and runs: the mkdocs site (API reference from the docstrings)
builds with warnings as errors, its API pages hold the documented names, the docstrings'
`>>>` examples give the outputs they state (derived by hand in each docstring), in float32
(the default users get) and float64, and the site's quick start runs as written."""

import doctest
import importlib
import re
import subprocess
import sys
from pathlib import Path

import jax
import pytest

ROOT = Path(__file__).resolve().parents[1]

# Modules whose public functions carry `>>>` examples (the most used entry points).
DOCTEST_MODULES = ("jaxdmp.geometry", "jaxdmp.dmp", "jaxdmp.kinematics", "jaxdmp.world")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    try:
        import mkdocs  # noqa: F401
        import mkdocstrings  # noqa: F401
    except ImportError as e:
        pytest.fail(f"the docs build needs the docs extra: pip install -e '.[docs]' ({e})")
    out = tmp_path_factory.mktemp("site")
    run = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d",
                          str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, f"mkdocs build --strict failed:\n{run.stdout}\n{run.stderr}"
    return out


def _page(site, name):
    return (site / name / "index.html").read_text(encoding="utf-8")


def _ids(html):
    return set(re.findall(r'id="([\w.]+)"', html))


def test_api_pages_hold_the_documented_names(site):
    assert {"jaxdmp.geometry.separation", "jaxdmp.geometry.sphere",
            "jaxdmp.geometry.Capsule"} <= _ids(_page(site, "api/geometry"))
    assert {"jaxdmp.controller.Controller", "jaxdmp.controller.Controller.step",
            "jaxdmp.controller.Controller.reset"} <= _ids(_page(site, "api/controller"))
    assert {"jaxdmp.kinematics.forward_kinematics",
            "jaxdmp.kinematics.Chain"} <= _ids(_page(site, "api/kinematics"))
    top = _page(site, "api")
    assert {"jaxdmp.separation", "jaxdmp.kinova_gen3_arm", "jaxdmp.Controller"} <= _ids(top)
    # A docstring's text reaches the page (the Args table of `separation`).
    assert "Capsule with a batch shape broadcastable" in _page(site, "api/geometry")
    # The optional-extra modules are documented too (static analysis: no import needed).
    assert "jaxdmp.viz.animate_rollout" in _ids(_page(site, "api/viz"))
    assert "jaxdmp.mujoco.closed_loop" in _ids(_page(site, "api/mujoco"))


def test_user_pages_are_built(site):
    text = _page(site, "performance")
    assert "python -m benchmarks.profile" in text
    for name in ("tuning", "joint_space", "orientation", "shapes"):
        assert (site / name / "index.html").is_file(), name


@pytest.mark.parametrize("x64", [False, True], ids=["float32", "float64"])
@pytest.mark.parametrize("name", DOCTEST_MODULES)
def test_docstring_examples(name, x64):
    module = importlib.import_module(name)
    with jax.enable_x64(x64):
        result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE,
                                 verbose=False, report=True)
    assert result.attempted > 0, f"{name} has no docstring examples"
    assert result.failed == 0, f"{result.failed} of {name}'s examples failed (output above)"


def test_docs_quick_start_runs(capsys):
    text = (ROOT / "docs" / "index.md").read_text(encoding="utf-8")
    blocks = re.findall(r"<!-- snippet: quickstart[^>]*-->\s*```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1, "docs/index.md: one quick-start snippet expected"
    exec(compile(blocks[0], "docs/index.md:quickstart", "exec"), {})
    out = capsys.readouterr().out.split()
    assert out[0] == "0.5"  # the two spheres 1 m apart, radius 0.25 m each
