"""Camera check: a centred camera sees the blank's rectangle with its aspect and square sides."""

from __future__ import annotations

import numpy as np

from services.worker.vision import camera_check as cc

SIZE = (1600, 1200)


def _cost(quad: np.ndarray, ratio: float) -> float:
    fit = cc.camera_fit(quad, SIZE, ratio)
    return (fit.ratio_err / cc.RATIO_TOL) ** 2 + (fit.skew / cc.SKEW_TOL) ** 2


def test_costs_are_the_fits_costs_for_many_outlines_at_once():
    rng = np.random.default_rng(0)
    quads = np.array([[[300, 400], [1300, 430], [1290, 730], [310, 700]]], float) + rng.normal(0, 25, (40, 4, 2))
    costs = cc.camera_costs(quads, SIZE, 3.3)
    assert np.allclose(costs, [_cost(q, 3.3) for q in quads], rtol=1e-9, atol=1e-12)


def test_a_frontal_rectangle_of_the_blanks_aspect_costs_nothing_and_a_narrow_one_much():
    def rect(length, width):
        c = np.array([(SIZE[0] - 1) / 2, (SIZE[1] - 1) / 2])
        return c + np.array([[-length, -width], [length, -width], [length, width], [-length, width]]) / 2
    costs = cc.camera_costs(np.array([rect(990, 300), rect(990, 240)]), SIZE, 3.3)
    assert costs[0] < 1e-6
    assert costs[1] > 10  # a width snapped 20 % inside: no lens makes that the blank's aspect


def test_a_collapsed_outline_is_never_a_rectangle():
    flat = np.array([[[0, 0], [10, 0], [20, 0], [30, 0]]], float)
    assert cc.camera_costs(flat, SIZE, 3.0)[0] > 100
