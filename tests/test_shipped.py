"""The shipped gains (`jaxdmp.shipped`) and the rule that chose them
(`experiments.shipped_gains.rank`)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

import jaxdmp
from jaxdmp import shipped

DATA = Path(jaxdmp.__file__).parent / "data" / "tuned_gains.json"


def test_shipped_gains_and_dmp_are_the_files_values():
    # The file read here with json alone, independently of jaxdmp.shipped.
    data = json.loads(DATA.read_text(encoding="utf-8"))
    g = shipped.shipped_gains(dtype=np.float64)
    for k, v in data["gains"].items():
        assert float(getattr(g, k)) == pytest.approx(v, rel=1e-12), k
    assert float(g.d_influence) > float(g.d_safe) >= 0.0
    dmp = shipped.shipped_dmp(dtype=np.float64)
    K = data["dmp"]["K"]
    assert np.asarray(dmp.K) == pytest.approx(K, rel=1e-12)
    assert np.asarray(dmp.D) == pytest.approx(2.0 * math.sqrt(K), rel=1e-12)  # critical
    assert np.asarray(dmp.K).shape[-1:] in ((), (1,), (3,))
    # Other keywords pass through; an explicit K replaces the file's (D critical for it).
    own = shipped.shipped_dmp(dim=7, K=100.0, tau=2.0, dtype=np.float64)
    assert np.asarray(own.K) == pytest.approx(100.0)
    assert np.asarray(own.D) == pytest.approx(20.0)
    assert np.asarray(own.tau) == pytest.approx(2.0)


def test_sign_test_against_hand_counts():
    from experiments.shipped_gains import sign_test

    # P(X >= k), X ~ Binomial(n, 1/2), counted by hand.
    assert sign_test(0, 0) == 1.0
    assert sign_test(4, 0) == 1 / 16
    assert sign_test(5, 0) == 1 / 32
    assert sign_test(3, 1) == (4 + 1) / 16
    assert sign_test(0, 3) == 1.0
    assert sign_test(2, 2) == (6 + 4 + 1) / 16


def test_rank_is_safety_first_within_noise_then_goal_rate():
    from experiments.shipped_gains import rank

    def fam(rate, t=1.0):
        return {"goal_rate": rate, "time_to_goal": t}

    n = 40
    def hits(*idx):
        c = np.zeros(n, bool)
        c[list(idx)] = True
        return c

    contacts = {
        "R": hits(0),                    # the fewest contacts: the reference
        "A": hits(0, 1, 2, 3, 4),        # 4 more than R, none fewer: p = 1/16 -> as safe
        "B": hits(1, 2, 3, 4, 5),        # 5 more, 1 fewer: p = 7/64 -> as safe
        "C": hits(0, 1, 2, 3, 4, 5),     # 5 more, none fewer: p = 1/32 -> less safe
        "D": hits(0, 1, 2, 3, 4, 5, 6),  # 6 more: p = 1/64 -> less safe, after C
        "E": hits(0),                    # R's contacts, R's worst rate, slower
    }
    scores = {
        "R": {"x": fam(0.9), "y": fam(0.2)},
        "A": {"x": fam(0.9), "y": fam(0.8)},   # worst 0.8
        "B": {"x": fam(1.0), "y": fam(0.8)},   # worst 0.8, mean higher -> before A
        "C": {"x": fam(1.0), "y": fam(1.0)},   # best goals, but significantly less safe
        "D": {"x": fam(1.0), "y": fam(1.0)},
        "E": {"x": fam(0.9), "y": fam(0.2, None)},
    }
    assert rank(scores, contacts) == ["B", "A", "R", "E", "C", "D"]
