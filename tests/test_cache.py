"""The persistent compilation cache: a second process compiles nothing it compiled before.

Reference: JAX's own monitoring events (a cache hit is counted by JAX, not by jaxdmp), in two
fresh processes sharing one cache folder.
"""

import json
import os
import subprocess
import sys

import pytest

from jaxdmp.cache import enable_compilation_cache

SCRIPT = r"""
import json, sys
import jax
from jax import monitoring
hits = []
monitoring.register_event_listener(
    lambda name, **kw: hits.append(name) if name.endswith("cache_hits") else None)
import jaxdmp
jaxdmp.enable_compilation_cache(sys.argv[1], min_compile_time=0.0)
dmp = jaxdmp.dmp_params(dim=3)
obs = jaxdmp.obstacles(jaxdmp.sphere([[0.5, 0.05, 0.0]], [0.1]))
sc = jaxdmp.scenario([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], obs)
tr = jaxdmp.rollout(dmp, jaxdmp.gains(), sc, 20, 0.01)
print(json.dumps({"hits": len(hits), "x": float(tr.x[-1, 0])}))
"""


def _run(path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAXDMP_")}
    res = subprocess.run([sys.executable, "-c", SCRIPT, str(path)], capture_output=True,
                         text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_second_process_hits_the_cache(tmp_path):
    first = _run(tmp_path)
    assert first["hits"] == 0
    assert any(tmp_path.iterdir())  # executables were written
    second = _run(tmp_path)
    assert second["hits"] >= 1
    assert second["x"] == first["x"]  # the cached executable computes the same


def test_bad_arguments(tmp_path):
    with pytest.raises(TypeError, match="path"):
        enable_compilation_cache(3)
    with pytest.raises(ValueError, match="min_compile_time"):
        enable_compilation_cache(tmp_path, min_compile_time=-1.0)
