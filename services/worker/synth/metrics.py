"""How far a reconstruction's curves are from the truth (mm, blade frame).

The deviation is vertical (in y, at the same x), taken over the whole x grid and over every
curve the blank's cut uses: the figure the paper reports (0.26 mm) and the benchmark's targets.
"""

from __future__ import annotations

import numpy as np


def curve_deviations(curves_json: dict, truth: dict) -> dict[str, float]:
    """Per curve, max |y_reconstructed - y_true| (mm) over the truth's x grid.

    ``curves_json`` is the pipeline's curves.json (``{"s", "x", "upper", "lower"}``); ``truth`` is
    truth.json. A curve the cut uses but the reconstruction lacks is an error (ValueError); a
    reconstruction on another x grid is interpolated onto the truth's.
    """
    xt = np.asarray(truth["x"], float)
    xr = np.asarray(curves_json["x"], float)
    if len(xr) < 2:
        raise ValueError("curves.json: fewer than 2 x values")
    out = {}
    for name in truth["curves"]:
        if curves_json.get(name) is None:
            raise ValueError(f"curves.json has no {name!r} curve, which this cut uses")
        yr = np.asarray(curves_json[name], float)
        if yr.shape != xr.shape:
            raise ValueError(f"curves.json: {name!r} has {len(yr)} values for {len(xr)} x values")
        yt = np.asarray(truth[name], float)
        if len(xr) == len(xt) and np.allclose(xr, xt, atol=1e-6):
            y = yr
        else:
            y = np.interp(xt, xr, yr)
        out[name] = float(np.max(np.abs(y - yt)))
    return out


def max_curve_deviation(curves_json: dict, truth: dict) -> float:
    """The case's figure: the largest deviation (mm) over the grid and over the cut's curves."""
    return max(curve_deviations(curves_json, truth).values())


def corner_errors_px(corners: dict, truth: dict) -> dict[str, float]:
    """Per corner, the distance (px) from ``corners`` ({"O": [x, y], ...}) to the true corners."""
    true = truth["corners_px"]
    return {k: float(np.hypot(*(np.asarray(corners[k], float) - np.asarray(true[k], float)))) for k in true}
