"""The arithmetic of experiments/monitor_scaling.py (the line and the 1 ms crossing), on
hand-derived cases; its timings are measured by the experiment, never here."""

import math

import pytest

from experiments.monitor_scaling import COUNTS, crossing, line_fit


def test_line_fit_recovers_an_exact_line_over_the_large_counts():
    # t = 30 us + 0.2 us per obstacle, except a launch-bound floor at the small counts (which
    # the fit must leave out: it uses the counts >= 256).
    us = [max(30 + 0.2 * n, 80.0) for n in COUNTS]
    fit = line_fit(COUNTS, us)
    assert fit["counts fitted"] == [256, 1024, 4096]
    assert fit["intercept us"] == pytest.approx(30.0, abs=1e-9)
    assert fit["us per obstacle"] == pytest.approx(0.2, abs=1e-12)
    assert fit["R^2"] == pytest.approx(1.0, abs=1e-12)


def test_line_fit_takes_the_three_largest_when_few_counts_are_large():
    fit = line_fit([1, 64, 1024], [10.0, 20.0, 30.0])
    assert fit["counts fitted"] == [1, 64, 1024]


def test_crossing_interpolates_log_log_between_measured_counts():
    # 500 us at 10 obstacles, 2500 at 100: log-log, 1000 us lies ln 2 / ln 5 of the way, so
    # n = 10 * 10 ** (ln 2 / ln 5) = 26.96.
    fit = line_fit([1, 10, 100], [100.0, 500.0, 2500.0])
    c = crossing([1, 10, 100], [100.0, 500.0, 2500.0], fit)
    assert c["obstacles"] == pytest.approx(10 * 10 ** (math.log(2) / math.log(5)), rel=1e-12)
    assert c["how"].startswith("interpolated")


def test_crossing_extrapolates_on_the_line_when_not_reached():
    us = [30 + 0.2 * n for n in COUNTS]  # 849 us at 4096
    c = crossing(COUNTS, us, line_fit(COUNTS, us))
    assert c["obstacles"] == pytest.approx((1000 - 30) / 0.2, rel=1e-9)  # 4850
    assert c["how"].startswith("extrapolated")


def test_crossing_of_a_flat_line_is_none():
    us = [40.0] * len(COUNTS)
    assert crossing(COUNTS, us, line_fit(COUNTS, us))["obstacles"] is None


def test_crossing_already_above_at_the_first_count():
    assert crossing([1, 4], [1500.0, 3000.0], line_fit([1, 4], [1500.0, 3000.0]))[
        "obstacles"] == 1.0
