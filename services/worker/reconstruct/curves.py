"""Clicked curve points → blade-frame mm → the refined curves on an x grid of step s (eqs 6–9).

The refined grid is x_i = (i - 1) s from 0 to the blade's length (eq 6); when the length is not a
multiple of s the last point is x = length itself, so the curves always end at the tip. Each y is
(eq 7) the y of a sample at exactly that x (the mean when several share it, i.e. a vertical flank)
or the linear interpolation between the samples closest on either side; before the first sample
and after the last the end rules (eqs 8, 9) hold y at the first / last sample.

This stage takes plain arrays (points in px, T), so a later sub-pixel refinement or automatic
detection can feed it directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.worker.reconstruct.homography import apply_homography, homogeneous_w
from shared.errors import UserError
from shared.schemas.blank import BlankSpec, Cut

DEFAULT_STEP_MM = 0.02  # the paper's s
# A clicked point may map this far outside the blade (corner and click noise) before it is refused.
OUTSIDE_TOLERANCE_MM = 0.5


class CurveError(UserError):
    """A traced curve cannot be used."""


class MissingCurve(CurveError):
    pass


class TooFewPoints(CurveError):
    pass


class PointOutsideBlade(CurveError):
    pass


class CurvesCrossed(CurveError):
    pass


@dataclass(frozen=True)
class RefinedCurves:
    """The cut's curves on the refined grid: x (n,) mm; upper / lower (n,) mm or None if unused."""

    step: float
    x: np.ndarray
    upper: np.ndarray | None
    lower: np.ndarray | None

    def as_json(self) -> dict:
        out: dict = {"s": self.step, "x": np.round(self.x, 6).tolist()}
        for name in ("upper", "lower"):
            y = getattr(self, name)
            if y is not None:
                out[name] = np.round(y, 6).tolist()
        return out


def refined_grid(length: float, step: float = DEFAULT_STEP_MM) -> np.ndarray:
    """x_i = (i-1) s, i = 1 .. l/s + 1 (eq 6), ending exactly at ``length``: (n,) mm."""
    if step <= 0:
        raise ValueError("step must be positive")
    k = length / step
    m = int(np.floor(k + 1e-9))
    x = np.arange(m + 1, dtype=float) * step
    if k - m > 1e-9:
        x = np.append(x, length)
    x[-1] = length
    return x


def refine(xs: np.ndarray, ys: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """y on ``grid`` (n,) from samples (m,) in any order by eqs (7)–(9): (n,) mm.

    Samples sharing one x (a vertical flank clicked twice) count as one sample at their mean y.
    Then: an exact hit takes the sample's y; between samples, the linear interpolation of the two
    closest on either side (eq 7); before the first sample y_1 and after the last y_n (eqs 8, 9,
    which the paper states for the first and last refined point; here for every grid point
    beyond the samples' span, the only consistent reading when the clicks stop short).
    """
    xs = np.asarray(xs, float)
    ys = np.asarray(ys, float)
    if len(xs) < 2:
        raise ValueError("refine needs at least two samples")
    ux, inverse, counts = np.unique(xs, return_inverse=True, return_counts=True)
    uy = np.bincount(inverse, weights=ys) / counts
    if len(ux) == 1:
        return np.full(len(grid), uy[0])
    j = np.clip(np.searchsorted(ux, grid, side="right"), 1, len(ux) - 1)  # ux[j-1] <= g < ux[j]
    x0, x1, y0, y1 = ux[j - 1], ux[j], uy[j - 1], uy[j]
    out = y0 + (y1 - y0) * (grid - x0) / (x1 - x0)
    out[grid <= ux[0]] = uy[0]  # eq (8), and eq (7)'s exact hit at the first sample
    out[grid >= ux[-1]] = uy[-1]  # eq (9), and the exact hit at the last sample
    hit = np.searchsorted(ux, grid, side="left")
    ok = hit < len(ux)
    exact = np.zeros(len(grid), bool)
    exact[ok] = ux[hit[ok]] == grid[ok]
    out[exact] = uy[hit[exact]]  # eq (7), first case: no rounding from the interpolation
    return out


def map_points(t: np.ndarray, points_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Photo points (m, 2) px → blade frame (m, 2) mm, and a mask of those beyond the horizon.

    Beyond the horizon means on the other side of it than the blade: the sign of w is compared
    with its sign at the blade's own pre-image (with h33 = 1 it is positive at the photo's origin,
    and a steep view can put the horizon between the origin and the key).
    """
    mm = apply_homography(t, points_px)
    w = homogeneous_w(t, points_px)
    origin = np.linalg.solve(t, np.array([0.0, 0.0, 1.0]))  # the blade's corner O, in the photo
    side = np.sign(homogeneous_w(t, origin[:2] / origin[2])[0]) or 1.0
    return mm, ~np.isfinite(mm).all(axis=1) | (w * side <= 0)


def check_inside(name: str, px: np.ndarray, mm: np.ndarray, beyond: np.ndarray,
                 length: float, width: float, tol: float = OUTSIDE_TOLERANCE_MM) -> None:
    """Refuse the first point (in the order given) that maps outside the blade by more than tol."""
    bad = beyond | (mm[:, 0] < -tol) | (mm[:, 0] > length + tol) | (mm[:, 1] < -tol) | (mm[:, 1] > width + tol)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        where = (
            "beyond the photo's horizon" if beyond[k]
            else f"to ({mm[k, 0]:.2f}, {mm[k, 1]:.2f}) mm"
        )
        raise PointOutsideBlade(
            f"annotations: curves.{name}[{k}] at ({px[k, 0]:g}, {px[k, 1]:g}) px maps {where}, "
            f"outside the blade (x 0..{length:g}, y 0..{width:g} mm, tolerance {tol:g} mm)"
        )


def extract_curves(
    t: np.ndarray,
    clicks: dict[str, np.ndarray | None],
    blank: BlankSpec,
    step: float = DEFAULT_STEP_MM,
    tol: float = OUTSIDE_TOLERANCE_MM,
) -> RefinedCurves:
    """The blank's curves from clicked points {"upper": (m, 2) px, "lower": ...} through T.

    Curves the cut does not use are ignored (the caller warns about them). The refined y are
    clipped to [0, width]: a click within the tolerance past an edge means the cut reaches it.
    """
    grid = refined_grid(blank.length, step)
    refined: dict[str, np.ndarray | None] = {"upper": None, "lower": None}
    for name in blank.cut.curves:
        pts = clicks.get(name)
        if pts is None:
            need = " and ".join(f"'{c}'" for c in blank.cut.curves)
            raise MissingCurve(f"annotations: curves.{name} is missing (a {blank.cut.value} cut needs {need})")
        pts = np.asarray(pts, float).reshape(-1, 2)
        if len(pts) < 2:
            raise TooFewPoints(
                f"annotations: curves.{name} has {len(pts)} point{'s' if len(pts) != 1 else ''}, at least 2 are needed"
            )
        mm, beyond = map_points(t, pts)
        check_inside(name, pts, mm, beyond, blank.length, blank.width, tol)
        # within the tolerance a click may lie past an edge: the cut ends there
        refined[name] = np.clip(refine(mm[:, 0], mm[:, 1], grid), 0.0, blank.width)
    curves = RefinedCurves(step, grid, refined["upper"], refined["lower"])
    check_order(curves, blank)
    return curves


def check_order(curves: RefinedCurves, blank: BlankSpec) -> None:
    """A track's upper curve may touch its lower one but not pass below; an edge cut must leave
    material (upper above the lower edge, or above the lower curve for double_edge)."""
    x, u, lo = curves.x, curves.upper, curves.lower
    if blank.cut is Cut.track:
        bad = np.flatnonzero(u < lo - 1e-9)
        if len(bad):
            i = bad[0]
            raise CurvesCrossed(
                f"annotations: the track's upper curve lies below its lower curve at x = {x[i]:.2f} mm "
                f"(upper {u[i]:.2f} mm, lower {lo[i]:.2f} mm): are the curves swapped?"
            )
        return
    floor = lo if blank.cut is Cut.double_edge else np.zeros_like(u)
    bad = np.flatnonzero(u <= np.maximum(floor, 0.0) + 1e-9)
    if len(bad):
        i = bad[0]
        what = "its lower curve" if blank.cut is Cut.double_edge else "the blade's lower edge"
        raise CurvesCrossed(
            f"annotations: the upper curve reaches {what} at x = {x[i]:.2f} mm, leaving no blade there"
        )
    if blank.cut is Cut.double_edge and np.any(lo >= blank.width):
        i = int(np.flatnonzero(lo >= blank.width)[0])
        raise CurvesCrossed(
            f"annotations: the lower curve reaches the blade's upper edge at x = {x[i]:.2f} mm"
        )
