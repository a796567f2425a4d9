"""The photo with what the pipeline understood drawn on it: corners, clicks and refined curves.

Drawn on a copy shrunk by the smallest whole factor n that brings its long side to at most
``max_side`` px (default 1600; a 4000 x 3000 photo becomes 1334 x 1000 at n = 3): a 12 MP photo's
full-size PNG takes about a second to encode while a checking view needs no more, and averaging
whole n x n blocks (INTER_AREA at an integer factor) is several times faster than a fractional
resize. The drawing coordinates are scaled with it.
"""

from __future__ import annotations

import cv2
import numpy as np

from shared.schemas.annotations import CORNER_NAMES

DEFAULT_MAX_SIDE = 1600
COLORS = {  # BGR
    "outline": (0, 215, 255),
    "upper": (60, 60, 255),
    "lower": (255, 160, 40),
    "corner": (0, 255, 0),
}


def overlay_factor(shape: tuple[int, ...], max_side: int = DEFAULT_MAX_SIDE) -> int:
    """The whole shrink factor n >= 1 for an image of shape (h, w, ...)."""
    return max(1, -(-max(shape[0], shape[1]) // max_side))


def draw_overlay(
    image: np.ndarray,
    corners_px: np.ndarray,
    clicks: dict[str, np.ndarray],
    refined_px: dict[str, np.ndarray],
    max_side: int = DEFAULT_MAX_SIDE,
) -> np.ndarray:
    """A BGR copy (≤ max_side px) with the blade outline O-P-R-Q, the corners labelled, the
    refined curves as lines and the clicked points as dots. All inputs in photo px: corners (4, 2),
    clicks / refined {name: (m, 2)}."""
    n = overlay_factor(image.shape, max_side)
    if n > 1:
        h, w = image.shape[:2]
        canvas = cv2.resize(image[: h - h % n, : w - w % n], None, fx=1 / n, fy=1 / n,
                            interpolation=cv2.INTER_AREA)
        k = 1.0 / n
    else:
        canvas, k = image.copy(), 1.0
    if canvas.ndim == 2:
        canvas = cv2.cvtColor(canvas, cv2.COLOR_GRAY2BGR)
    side = max(canvas.shape[:2])
    thick = max(1, round(side / 800))
    shift = 4  # sub-pixel drawing: coordinates in 1/16 px

    def fixed(pts: np.ndarray) -> np.ndarray:
        pts = np.asarray(pts, float) * k
        pts = pts[np.isfinite(pts).all(axis=1)]
        return np.round(pts * (1 << shift)).astype(np.int32)

    cv2.polylines(canvas, [fixed(corners_px)], True, COLORS["outline"], thick, cv2.LINE_AA, shift)
    for name, pts in refined_px.items():
        line = fixed(pts)
        if len(line) > 1:
            # 0.02 mm steps are below a canvas pixel: drop vertices within 1/4 px of the line
            # (anti-aliased thick polylines cost per vertex)
            line = cv2.approxPolyDP(line.reshape(-1, 1, 2), 0.25 * (1 << shift), False)
            cv2.polylines(canvas, [line], False, COLORS[name], thick, cv2.LINE_AA, shift)
    r = max(2, 2 * thick)
    for name, pts in clicks.items():
        for p in fixed(pts):
            cv2.circle(canvas, (int(p[0]), int(p[1])), r << shift, COLORS[name], -1, cv2.LINE_AA, shift)
    font_scale = max(0.5, side / 1600)
    for label, p in zip(CORNER_NAMES, fixed(corners_px), strict=False):
        c = (int(p[0]), int(p[1]))
        cv2.circle(canvas, c, (3 * r) << shift, COLORS["corner"], thick, cv2.LINE_AA, shift)
        org = (int(p[0] >> shift) + 3 * r + 2, int(p[1] >> shift) - 3 * r - 2)
        cv2.putText(canvas, label, org, cv2.FONT_HERSHEY_SIMPLEX, font_scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
        cv2.putText(canvas, label, org, cv2.FONT_HERSHEY_SIMPLEX, font_scale, COLORS["corner"], thick, cv2.LINE_AA)
    return canvas
