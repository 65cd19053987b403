"""Tests run in float64 by default (exactness and gradient checks); float32 is asked for
explicitly where a test is about float32."""

import os
import pathlib

import jax

from jaxdmp.cache import enable_compilation_cache

jax.config.update("jax_enable_x64", True)
# Compiled executables are shared by the test workers and kept between runs, inside the clone
# (gitignored): a second run of a test compiles nothing.
_CACHE = pathlib.Path(__file__).resolve().parents[1] / ".jax_cache"
os.environ.setdefault("JAXDMP_CACHE_DIR", str(_CACHE))  # the CLI's subprocesses too
enable_compilation_cache(_CACHE)
