"""Per-corner and per-curve confidence in the refined annotations (0..1).

These are heuristics from what the refiner measured, not calibrated probabilities: a corner is
trusted by its two boundary lines' fit (the estimated standard error of the intersection, px); a
curve by the share of it that snapped to a clear edge and by that edge's contrast over noise.
A kept click scores ``KEPT_CLICK`` (as good as a person's click, no better). The benchmark
(``bench/bench_vision.py``) reports how well the low-confidence flag separates the cases outside
the accuracy bounds from those inside.
"""

from __future__ import annotations

import math

KEPT_CLICK = 0.5
PROJECTED = 0.65  # a corner on one trusted line, at the click's place along it
FULLY_SNAPPED = 0.99  # a curve with less of it snapped to a clear edge has kept some clicks
CORNER_SIGMA_OK_PX = 0.15  # a corner this well pinned down scores ~0.9
CURVE_SNR_OK = 12.0  # a curve whose edge stands this far above the noise scores fully on contrast
LOW = 0.6  # below this a person should look (the job waits for confirmation)


def corner_confidence(refined: bool, sigma_px: float) -> float:
    """From the estimated standard error of the refined corner; a corner projected onto one
    trusted line (``sigma_px`` = the click's) scores ``PROJECTED``: exact across that line and
    click-accurate along it, which the development photos show is within the bounds."""
    if not refined or not math.isfinite(sigma_px):
        return KEPT_CLICK
    return round(max(PROJECTED, math.exp(-0.1 * (sigma_px / CORNER_SIGMA_OK_PX) ** 2)), 3)


def curve_confidence(refined_fraction: float, median_snr: float) -> float:
    """Snapped share of the curve times a contrast factor. Where any of it kept the clicks (or
    followed an edge too faint to be sure of), that part is only as good as a click: the curve
    scores at most ``KEPT_CLICK`` (development photos: such spans are where the worst
    deviations are, 2-3 px)."""
    contrast = min(1.0, max(0.0, median_snr / CURVE_SNR_OK))
    c = max(KEPT_CLICK * (1.0 - refined_fraction), refined_fraction * contrast)
    if refined_fraction < FULLY_SNAPPED:
        c = min(c, KEPT_CLICK)
    return round(c, 3)


CURVE_FLOOR_PX = 2.2  # the worst point of a well-refined curve, px (development seeds: up to ~2.3 px)
CORNER_GAIN = 2.0  # a corner's error reaches the far end of the blade about doubled
# The photo confirms the annotations when its worst point is predicted within this many of its
# own pixels. The tolerance is in the photo's pixels, not mm: the flag says "the photo did not
# confirm these clicks", judged against what that photo's scale allows (a 2 MP photo is not
# flagged for being 2 MP; its accuracy in mm is reported beside the flag). A corner on one
# confirmed line (a click's 1 px along it, 4.2 px predicted) passes, as the development photos
# show it should (the error along the line barely moves the curves); a corner whose two lines
# pin it down more loosely than a click does not. Kept clicks flag through their confidence.
REVIEW_TOL_PX = 4.5


def predicted_max_dev_px(corner_sigmas_px: list[float]) -> float:
    """Expected worst deviation of the curve in photo px, from the corners' errors.

    ``corner_sigmas_px``: per corner, NaN or the click's sigma where the click was kept.
    """
    worst = max((s for s in corner_sigmas_px if math.isfinite(s)), default=1.0)
    return CURVE_FLOOR_PX + CORNER_GAIN * worst


def predicted_max_dev_mm(px_per_mm: float, corner_sigmas_px: list[float]) -> float:
    """The same in mm: resolution bounds what any refinement can promise (at 18 px/mm even 3 px
    is 0.17 mm)."""
    return round(predicted_max_dev_px(corner_sigmas_px) / max(px_per_mm, 1e-6), 4)


def needs_review(values: list[float], corner_sigmas_px: list[float]) -> bool:
    """A person looks when any confidence is low or the photo did not pin the corners down."""
    return (bool(values) and overall(values) < LOW) or predicted_max_dev_px(corner_sigmas_px) > REVIEW_TOL_PX


def overall(values: list[float]) -> float:
    return round(min(values), 3) if values else 0.0
