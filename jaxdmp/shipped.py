"""The gains the library ships: `jaxdmp/data/tuned_gains.json`, for the default controller.

    gains = jaxdmp.shipped.shipped_gains()    # jaxdmp.Gains (gamma, beta and the dampers)
    dmp = jaxdmp.shipped.shipped_dmp()        # the DMP stiffness they were chosen with

The file is written by `python -m experiments.shipped_gains --write` (the gain set, among the
per-family tuned gains and the hand-set grid of `experiments.tuning --arm --compare`, that
collides least and reaches the most goals on validation scenes of every Gen3 family: one
arm, crossing obstacles, moving goals, dual-arm and 4-arm cells). Its "gains" are keyword
arguments of `jaxdmp.gains` (the ones it lacks keep their defaults); its "dmp" holds the
spring constant K (1/s^2) of the Hoffmann DMP, D = 2 sqrt(K) (critically damped).
"""

from __future__ import annotations

import json
from importlib import resources

__all__ = ["GAIN_KEYS", "load_tuned_gains", "shipped_K", "shipped_dmp", "shipped_gains"]

# The keyword arguments of `jaxdmp.gains` a shipped file may set.
GAIN_KEYS = ("gamma", "beta", "distance_decay", "repulsion", "margin", "xi", "d_safe",
             "d_influence")
"""The keyword arguments of `jaxdmp.gains` that a shipped gains file may set."""


def _data() -> tuple[dict, str]:
    path = resources.files("jaxdmp") / "data" / "tuned_gains.json"
    return json.loads(path.read_text(encoding="utf-8")), str(path)


def load_tuned_gains() -> tuple[dict, str]:
    """The shipped gains: (values dict of `jaxdmp.gains` keywords, source text).

    The gains sit under "gains" (or at the top level, or under "gains" -> "tuned": the
    tuned_gains.json that `experiments/tuning.py` writes).
    """
    data, path = _data()
    values = data.get("gains", data)
    if isinstance(values.get("tuned"), dict):  # experiments/tuning.py's tuned_gains.json
        values = values["tuned"]
    gains = {k: float(values[k]) for k in GAIN_KEYS if k in values}
    if "gamma" not in gains:
        raise ValueError(f"{path}: no 'gamma' in the tuned gains")
    source = data.get("source") or data.get("setting", {}).get("what", "unknown")
    return gains, str(source)


def shipped_gains(dtype=None):
    """`jaxdmp.Gains` of the shipped file (see `load_tuned_gains`)."""
    from jaxdmp.control import gains

    return gains(**load_tuned_gains()[0], dtype=dtype)


def shipped_K() -> float | None:
    """The shipped DMP spring constant K, 1/s^2; None where the file names none."""
    dmp = _data()[0].get("dmp") or {}
    return float(dmp["K"]) if "K" in dmp else None


def shipped_dmp(dim: int = 3, dtype=None, **kwargs):
    """`jaxdmp.dmp_params(dim, K=K)` with the shipped K and D = 2 sqrt(K) (the library's
    default K where the file names none); other keywords go to `dmp_params` unchanged, and
    an explicit K (or D) replaces the file's."""
    from jaxdmp.dmp import dmp_params

    K = shipped_K()
    if K is not None and "K" not in kwargs:
        kwargs = {"K": K, **kwargs}  # D None: dmp_params damps critically, 2 sqrt(K)
    return dmp_params(dim=dim, dtype=dtype, **kwargs)
