"""Render a blank's reference image from its dimensions (for blanks with no photograph).

The drawing shows the key from its photographed face, handle on the left, with the blade corners
O, P, R, Q marked where a person must click them, and the dimensions written out.
"""

from __future__ import annotations

import cv2
import numpy as np

from shared.schemas.blank import BlankSpec, Cut

PX_PER_MM = 12.0
MARGIN_MM = 6.0


def render_reference_image(spec: BlankSpec, px_per_mm: float = PX_PER_MM) -> np.ndarray:
    """(h, w, 3) uint8 BGR drawing of the blank."""
    hl, hw = spec.handle.length, spec.handle.width
    total_w = MARGIN_MM * 2 + hl + spec.length
    total_h = MARGIN_MM * 2 + max(hw, spec.width) + 10.0
    w, h = int(total_w * px_per_mm), int(total_h * px_per_mm)
    img = np.full((h, w, 3), 245, np.uint8)
    cy = MARGIN_MM + max(hw, spec.width) / 2  # blade centre line, mm from the top

    def px(x_mm: float, y_mm: float) -> tuple[int, int]:
        """Blade frame (mm) to image pixels: y up in the frame, down in the image."""
        return (
            int(round((MARGIN_MM + hl + x_mm) * px_per_mm)),
            int(round((cy + spec.width / 2 - y_mm) * px_per_mm)),
        )

    metal = (170, 180, 190)
    edge = (60, 60, 60)
    y0 = spec.width / 2 - hw / 2
    handle = np.array([px(-hl, y0), px(0, y0), px(0, y0 + hw), px(-hl, y0 + hw)], np.int32)
    cv2.fillPoly(img, [handle], metal, cv2.LINE_AA)
    cv2.polylines(img, [handle], True, edge, 2, cv2.LINE_AA)
    cv2.circle(img, px(-hl * 0.7, spec.width / 2), int(min(hl, hw) * 0.12 * px_per_mm), (245,) * 3, -1, cv2.LINE_AA)
    blade = np.array(
        [px(0, 0), px(spec.length, 0), px(spec.length, spec.width), px(0, spec.width)], np.int32
    )
    cv2.fillPoly(img, [blade], metal, cv2.LINE_AA)
    if spec.cut is Cut.track:
        lo, hi = spec.width * 0.3, spec.width * 0.7
        groove = np.array([px(0, lo), px(spec.length, lo), px(spec.length, hi), px(0, hi)], np.int32)
        cv2.fillPoly(img, [groove], (140, 150, 160), cv2.LINE_AA)
        if spec.division is not None:
            cv2.line(img, px(spec.division, 0), px(spec.division, spec.width), (90, 90, 200), 1, cv2.LINE_AA)
    cv2.polylines(img, [blade], True, edge, 2, cv2.LINE_AA)
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = px_per_mm / 16
    for label, (x, y), (dx, dy) in (
        ("O", (0, 0), (-1.6, 2.4)),
        ("P", (spec.length, 0), (0.6, 2.4)),
        ("R", (spec.length, spec.width), (0.6, -0.8)),
        ("Q", (0, spec.width), (-1.6, -0.8)),
    ):
        cv2.circle(img, px(x, y), max(3, int(px_per_mm * 0.4)), (40, 40, 220), -1, cv2.LINE_AA)
        cv2.putText(img, label, px(x + dx, y - dy), font, scale * 1.6, (40, 40, 220), 2, cv2.LINE_AA)
    text = (
        f"{spec.name}  {spec.cut.value}  l={spec.length:g} w={spec.width:g} t={spec.thickness:g}"
        + (f" tr={spec.rib_thickness:g}" if spec.rib_thickness else "")
        + " mm"
    )
    cv2.putText(img, text, (int(MARGIN_MM * px_per_mm), h - int(3 * px_per_mm)), font, scale * 1.2, (30, 30, 30), 1, cv2.LINE_AA)
    return img


def encode_png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV only fails on invalid arrays
        raise ValueError("could not encode PNG")
    return buf.tobytes()
