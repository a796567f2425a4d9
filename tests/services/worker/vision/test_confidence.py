"""The review flag's inputs: what a corner, a curve and the photo's scale can promise."""

from __future__ import annotations

import math

from services.worker.vision import confidence as conf


def test_a_corner_is_scored_by_how_it_was_found():
    assert conf.corner_confidence(True, 0.05) > 0.95  # two lines, tightly fitted
    assert conf.corner_confidence(True, 1.0) == conf.PROJECTED >= conf.LOW  # one line: not flagged by itself
    assert conf.corner_confidence(False, math.nan) == conf.KEPT_CLICK < conf.LOW  # the click kept


def test_a_curve_that_kept_clicks_is_only_as_good_as_a_click():
    clear = conf.curve_confidence(1.0, 20.0)
    assert clear == 1.0
    assert conf.curve_confidence(0.97, 20.0) <= conf.KEPT_CLICK < conf.LOW
    assert conf.curve_confidence(1.0, 4.0) < conf.LOW  # followed, but too faint to be sure
    assert conf.curve_confidence(0.0, 0.0) == conf.KEPT_CLICK


def test_predicted_deviation_follows_the_photo_scale():
    """At ~45 px/mm a well-refined curve promises ~0.05 mm, at ~18 px/mm ~0.13 mm: the same
    few pixels of the photo."""
    sharp = conf.predicted_max_dev_mm(45.0, [0.1, 0.1, 0.1, 0.1])
    small = conf.predicted_max_dev_mm(18.0, [0.1, 0.1, 0.1, 0.1])
    assert 0.04 < sharp < 0.06 and 0.12 < small < 0.15
    assert conf.predicted_max_dev_mm(45.0, [1.0, 0.1, 0.1, 0.1]) > sharp  # a click kept or projected


def test_review_is_judged_in_the_photos_pixels():
    """A small photo whose corners the lines pinned down is not flagged for its scale (nor for
    a corner on one confirmed line); a corner the photo pinned down worse than a click is
    flagged at any scale, and so is any low confidence (a kept click)."""
    pinned, projected, loose = [0.1, 0.2, 0.1, 0.15], [0.1, 1.0, 0.1, 0.15], [0.1, 1.5, 0.1, 0.15]
    assert not conf.needs_review([0.9, 0.95], pinned)
    assert not conf.needs_review([0.9, conf.PROJECTED], projected)
    assert conf.needs_review([0.9, 0.95], loose)
    assert conf.needs_review([0.9, conf.KEPT_CLICK], pinned)
    assert conf.predicted_max_dev_px(projected) <= conf.REVIEW_TOL_PX < conf.predicted_max_dev_px(loose)
