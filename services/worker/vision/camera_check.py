"""Is an outline O, P, R, Q a rectangle of the blank's proportions seen by a plausible camera?

A quadrilateral in the photo fixes a plane homography H (unit square → photo px). For a pinhole
camera with square pixels, its principal point near the photo's centre and focal length f, the
columns g1, g2 of K(f)^-1 H are the rectangle's sides in camera space: they must be orthogonal,
and |g1| / |g2| is the rectangle's length:width. So an outline is the blank's rectangle seen by
some camera when, for a focal length a phone or camera has, its sides are square in space and
its aspect is the blank's. (When the photo shows a pair of sides parallel, squareness holds for
every f and only the aspect decides; f then matters, hence the range of real lenses.) A
blade's outline whose width snapped to a groove or a face's inner edge, or that is some other
object's, implies another aspect, or sides no camera sees as square: a check that no edge or
colour term gives, since a wrong outline is usually made of real edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

F_RANGE = (0.4, 2.0)  # focal lengths of real lenses, of the photo's long side (ultra-wide .. 3x tele)
F_STEPS = 40
RATIO_TOL = 0.04  # |log| aspect error at which the trust falls to 1/e (a 3 px width error on ~75 px)
SKEW_TOL = 0.02  # |cos| at which it falls to 1/e (the sides ~1 degree from square in space)


@dataclass
class CameraFit:
    ratio: float  # implied length:width of the outline, under the best f
    ratio_err: float  # |log(implied / blank's)| there
    skew: float  # |cos| of the angle between the sides in camera space there (0: square)
    f: float  # the focal length (of the photo's long side) that fits the blank best


def _lens_fits(quads: np.ndarray, size: tuple[int, int], ratio: float):
    """Per outline (n, 4, 2) px and lens (F_STEPS focal lengths of the long side ``fs``): the
    implied length:width, its |log| error from ``ratio``, the sides' |cos| in camera space and
    the cost (aspect error / RATIO_TOL)² + (skew / SKEW_TOL)² (inf where degenerate)."""
    src = np.float32([[0, 0], [1, 0], [1, 1], [0, 1]])
    Hs = np.full((len(quads), 3, 3), np.nan)
    for i, q in enumerate(quads):
        try:
            Hs[i] = cv2.getPerspectiveTransform(src, np.float32(q))
        except cv2.error:
            continue
    cx, cy = (size[0] - 1) / 2, (size[1] - 1) / 2
    fs = np.geomspace(*F_RANGE, F_STEPS) * float(max(size))
    # K(f)^-1 H: rows 0 and 1 are (h - c h2) / f, row 2 is h2; its first two columns are the sides
    h0, h1, h2 = Hs[:, 0, None, :2], Hs[:, 1, None, :2], Hs[:, 2, None, :2]  # (n, 1, 2)
    g = np.stack([(h0 - cx * h2) / fs[None, :, None], (h1 - cy * h2) / fs[None, :, None],
                  np.broadcast_to(h2, h0.shape[:1] + (len(fs), 2))], axis=-1)  # (n, f, column, xyz)
    n1, n2 = np.linalg.norm(g[:, :, 0], axis=-1), np.linalg.norm(g[:, :, 1], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        implied = n1 / n2
        c = np.abs(np.sum(g[:, :, 0] * g[:, :, 1], axis=-1)) / (n1 * n2)
        e = np.abs(np.log(implied / ratio))
        cost = (e / RATIO_TOL) ** 2 + (c / SKEW_TOL) ** 2
    return fs / float(max(size)), implied, e, c, np.where(np.isfinite(cost), cost, np.inf)


def camera_fit(quad: np.ndarray, size: tuple[int, int], ratio: float) -> CameraFit | None:
    """The outline's aspect and squareness under the lens that fits ``ratio`` (the blank's
    length:width) best; ``size`` (w, h) px; None if degenerate."""
    f, implied, e, c, cost = _lens_fits(np.asarray(quad, float)[None], size, ratio)
    k = int(np.argmin(cost[0]))
    if not np.isfinite(cost[0, k]):
        return None
    return CameraFit(ratio=float(implied[0, k]), ratio_err=float(e[0, k]), skew=float(c[0, k]), f=float(f[k]))


def camera_trust(fit: CameraFit | None) -> float:
    """0..1: how well the outline fits the blank under some camera (1: exactly)."""
    if fit is None:
        return 0.0
    return float(np.exp(-(fit.ratio_err / RATIO_TOL) ** 2 - (fit.skew / SKEW_TOL) ** 2))


def camera_costs(quads: np.ndarray, size: tuple[int, int], ratio: float) -> np.ndarray:
    """Per outline (n, 4, 2) px, ``camera_fit``'s cost under its best lens (0: the blank's
    rectangle exactly; inf: degenerate), for searching the outlines a camera allows."""
    return _lens_fits(np.asarray(quads, float), size, ratio)[4].min(axis=1)
