"""The deviation metric: exact on known offsets, over the cut's curves only, strict on gaps."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.synth.metrics import corner_errors_px, curve_deviations, max_curve_deviation


def _truth():
    x = np.round(np.arange(0, 1501) * 0.02, 6)
    return {"curves": ["lower", "upper"], "x": x.tolist(), "lower": (2 + np.sin(x)).tolist(),
            "upper": (6 + np.cos(x)).tolist(), "corners_px": {"O": [10.0, 20.0]}}


def test_zero_for_the_truth_and_exact_for_an_offset():
    t = _truth()
    same = {"s": 0.02, "x": t["x"], "lower": t["lower"], "upper": t["upper"]}
    assert max_curve_deviation(same, t) == 0.0
    bumped = dict(same, upper=list(np.array(t["upper"]) + np.where(np.arange(1501) == 700, 0.3, 0.01)))
    assert curve_deviations(bumped, t) == pytest.approx({"lower": 0.0, "upper": 0.3})
    assert max_curve_deviation(bumped, t) == pytest.approx(0.3)


def test_only_the_cuts_curves_count():
    t = _truth()
    t["curves"] = ["upper"]
    rec = {"s": 0.02, "x": t["x"], "upper": t["upper"]}  # an edge key's curves.json has no lower
    assert max_curve_deviation(rec, t) == 0.0


def test_missing_or_ragged_curves_are_errors():
    t = _truth()
    with pytest.raises(ValueError, match="lower"):
        max_curve_deviation({"x": t["x"], "upper": t["upper"]}, t)
    with pytest.raises(ValueError, match="values"):
        max_curve_deviation({"x": t["x"], "upper": t["upper"], "lower": t["lower"][:-1]}, t)


def test_another_grid_is_interpolated():
    t = _truth()
    x = np.linspace(0, 30, 301)
    rec = {"x": x.tolist(), "lower": (2 + np.sin(x)).tolist(), "upper": (6 + np.cos(x)).tolist()}
    assert max_curve_deviation(rec, t) < 0.0015  # chord error of a 0.1 mm polyline of sin


def test_corner_errors():
    assert corner_errors_px({"O": [13.0, 24.0]}, _truth()) == {"O": 5.0}
