"""Regression guard for CI: fails only on a large slowdown, measured as a ratio against the
NumPy reference in the same process on the same input (never in seconds: the CPUs are shared).

Measured here (2 shared cores, float32): jaxdmp.nearest on links (64, 7) x obstacles (64, 64)
is ~9x faster than benchmarks.numpy_reference.nearest; Gen3 FK on 1024 configurations ~3.7x
faster than benchmarks.numpy_reference.fk. The thresholds (2x and 1.5x) sit well below, so
noise does not trip them; a kernel that lost most of its speed does. A failing ratio is
measured up to twice more before the test fails.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdmp
from benchmarks import geometry, numpy_reference, timing

# Speed is the codegen's: measured on XLA:CPU's default emitters, where users run (conftest).
pytestmark = pytest.mark.default_codegen

NEAREST_MIN_SPEEDUP = 2.0
FK_MIN_SPEEDUP = 1.5


def _ratio(ours, reference, tries=3):
    """Fastest reference time / fastest jaxdmp time, interleaved; the best of `tries`.

    Minima, not medians: the suite runs on two xdist workers, and a compile on the other
    worker stalls XLA's two-thread kernels far more than NumPy's one thread; the fastest call
    of each is the one that ran undisturbed."""
    best = 0.0
    for _ in range(tries):
        t = timing.interleaved({"ours": ours, "ref": reference}, repeats=15, min_time=0.25,
                               max_time=5.0)
        best = max(best, float(np.min(t["ref"]) / np.min(t["ours"])))
        if best >= 4.0:
            break
    return best


@pytest.fixture(scope="module")
def nearest_case():
    a, b, r, c, rc = geometry.scene(B=64, L=7, O=64, dtype=np.float32)
    links = jaxdmp.Capsule(jnp.asarray(a), jnp.asarray(b), jnp.asarray(r))
    obstacles = jaxdmp.sphere(jnp.asarray(c), jnp.asarray(rc))
    fn = jax.jit(lambda x, y: jaxdmp.nearest(x, y))
    return fn, links, obstacles, (a, b, r, c, rc)


def test_nearest_not_much_slower_than_numpy(nearest_case):
    fn, links, obstacles, (a, b, r, c, rc) = nearest_case
    got = fn(links, obstacles)
    assert got.separation.distance.dtype == jnp.float32
    idx, d = numpy_reference.nearest(a, b, r, c, c, rc)
    np.testing.assert_allclose(np.asarray(got.separation.distance), d, atol=1e-4)
    ratio = _ratio(lambda: jax.block_until_ready(fn(links, obstacles)),
                   lambda: numpy_reference.nearest(a, b, r, c, c, rc))
    assert ratio >= NEAREST_MIN_SPEEDUP, (
        f"jaxdmp.nearest is only {ratio:.2f}x faster than NumPy on (64, 7) x (64, 64) "
        f"(expected >= {NEAREST_MIN_SPEEDUP}x; ~9x measured when written)")


def test_fk_not_much_slower_than_numpy():
    chain = jaxdmp.robots.kinova_gen3()
    q = np.random.default_rng(0).uniform(-3, 3, (1024, chain.dof)).astype(np.float32)
    qj = jnp.asarray(q)
    fn = jax.jit(lambda q: jaxdmp.forward_kinematics(chain, q))
    got = np.asarray(fn(qj))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, numpy_reference.fk(chain, q), atol=2e-5)
    ratio = _ratio(lambda: jax.block_until_ready(fn(qj)), lambda: numpy_reference.fk(chain, q))
    assert ratio >= FK_MIN_SPEEDUP, (
        f"jaxdmp FK is only {ratio:.2f}x faster than NumPy on 1024 Gen3 configurations "
        f"(expected >= {FK_MIN_SPEEDUP}x; ~3.7x measured when written)")
