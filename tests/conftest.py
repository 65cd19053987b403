"""Tests run in float64 by default (exactness and gradient checks); float32 is asked for
explicitly where a test is about float32."""

import jax

jax.config.update("jax_enable_x64", True)
