"""Tests run in float64 by default (exactness and gradient checks); float32 is asked for
explicitly where a test is about float32.

Codegen. The suite is compile-bound (a test's rollouts are a few steps of a few scenes), and
XLA:CPU's default fusion emitters compile a whole-arm rollout's gradient about twice as slowly
as its legacy emitters (12 safe-layer steps, float64: 53-71 s against 28 s; the suite 31 min
against 20), while they run large batches 1.5-2x faster. So the suite runs on the legacy
emitters, set here before JAX starts, and the tests marked `default_codegen` (values and
gradients at the degenerate corners, the speed guards) run a second time on the default
emitters, where users' programs run: `JAXDMP_TEST_CODEGEN=default pytest -m default_codegen`
(`make test` runs both).

Experiments. The tests marked `experiments` (tests/test_experiments.py: every experiment's
`--quick` run, minutes) are left out of the main pass (`-m "not experiments"`) and run as
`make test`'s own pass, `pytest -n 2 -m experiments tests`.
"""

import os
import pathlib

if os.environ.get("JAXDMP_TEST_CODEGEN", "legacy") != "default":
    os.environ["XLA_FLAGS"] = " ".join(
        filter(None, [os.environ.get("XLA_FLAGS", ""), "--xla_cpu_use_fusion_emitters=false"]))

import jax  # noqa: E402

from jaxdmp.cache import enable_compilation_cache  # noqa: E402

jax.config.update("jax_enable_x64", True)
# Compiled executables are shared by the test workers and kept between runs, inside the clone
# (gitignored): a second run of a test compiles nothing. XLA_FLAGS are part of the cache key.
_CACHE = pathlib.Path(__file__).resolve().parents[1] / ".jax_cache"
os.environ.setdefault("JAXDMP_CACHE_DIR", str(_CACHE))  # the CLI's subprocesses too
enable_compilation_cache(_CACHE)
