"""The photo with what the pipeline understood drawn on it: corners, clicks and refined curves.

Drawn on a copy scaled down to at most ``max_side`` px (default 2000) on its long side: a 12 MP
photo's full-size PNG takes about a second to encode, while a checking view needs no more; the
drawing coordinates are scaled with it.
"""

from __future__ import annotations

import cv2
import numpy as np

from shared.schemas.annotations import CORNER_NAMES

DEFAULT_MAX_SIDE = 2000
COLORS = {  # BGR
    "outline": (0, 215, 255),
    "upper": (60, 60, 255),
    "lower": (255, 160, 40),
    "corner": (0, 255, 0),
}


def overlay_scale(shape: tuple[int, ...], max_side: int = DEFAULT_MAX_SIDE) -> float:
    return min(1.0, max_side / max(shape[0], shape[1]))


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
    k = overlay_scale(image.shape, max_side)
    if k < 1.0:
        size = (max(1, round(image.shape[1] * k)), max(1, round(image.shape[0] * k)))
        canvas = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    else:
        canvas = image.copy()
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
        if len(pts) > 1:
            cv2.polylines(canvas, [fixed(pts)], False, COLORS[name], thick, cv2.LINE_AA, shift)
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
