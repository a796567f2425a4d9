"""The photo warped into the blade frame (the paper's Fig. 4c): a top view of the face, to scale.

Layout of ``rectified.png`` at k px/mm with a margin of m mm on every side: pixel column j, row i
(centres at integers) shows the blade point

    x = (j + 0.5) / k - m,        y = w + m - (i + 0.5) / k      (mm)

so the shoulder is on the left, the tip on the right, the upper edge at the top, and the blade's
edges sit m mm inside the image's border. Only these pixels are sampled from the photo (the warp
runs over the output, never the whole photo), with bilinear interpolation.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from shared.errors import UserError

DEFAULT_MARGIN_MM = 2.0
# The automatic resolution follows the photo but never beyond this: finer gains nothing visible
# and only costs time and file size.
MAX_AUTO_PX_PER_MM = 50.0
MIN_AUTO_PX_PER_MM = 4.0
MAX_RECTIFIED_MEGAPIXELS = 40.0


class RectifiedTooLarge(UserError):
    pass


@dataclass(frozen=True)
class RectifiedLayout:
    """Where the blade sits in the rectified image."""

    px_per_mm: float
    margin_mm: float
    length: float  # mm
    width: float  # mm

    @property
    def size(self) -> tuple[int, int]:
        """(columns, rows) px."""
        k = self.px_per_mm
        return (int(np.ceil((self.length + 2 * self.margin_mm) * k)),
                int(np.ceil((self.width + 2 * self.margin_mm) * k)))

    def pixel_to_blade(self) -> np.ndarray:
        """(3, 3) affine map: rectified pixel (j, i) → blade (x, y) mm."""
        k, m = self.px_per_mm, self.margin_mm
        return np.array([[1 / k, 0, 0.5 / k - m], [0, -1 / k, self.width + m - 0.5 / k], [0, 0, 1.0]])

    def blade_to_pixel(self) -> np.ndarray:
        return np.linalg.inv(self.pixel_to_blade())


def auto_px_per_mm(photo_px_per_mm: float) -> float:
    """About the photo's own resolution on the blade, within [MIN, MAX]_AUTO_PX_PER_MM."""
    return float(np.clip(round(photo_px_per_mm, 1), MIN_AUTO_PX_PER_MM, MAX_AUTO_PX_PER_MM))


def make_layout(length: float, width: float, px_per_mm: float,
                margin_mm: float = DEFAULT_MARGIN_MM,
                max_megapixels: float = MAX_RECTIFIED_MEGAPIXELS) -> RectifiedLayout:
    if not (np.isfinite(px_per_mm) and px_per_mm > 0):
        raise UserError(f"px_per_mm must be a positive number, not {px_per_mm}")
    layout = RectifiedLayout(float(px_per_mm), float(margin_mm), float(length), float(width))
    cols, rows = layout.size
    if cols * rows > max_megapixels * 1e6:
        raise RectifiedTooLarge(
            f"--px-per-mm {px_per_mm:g} would make a {cols} x {rows} px rectified image "
            f"({cols * rows / 1e6:.0f} megapixels, limit {max_megapixels:g})"
        )
    return layout


def rectify(image: np.ndarray, photo_to_blade: np.ndarray, layout: RectifiedLayout) -> np.ndarray:
    """The rectified image (rows, cols, channels) uint8 from the photo (h, w, c) and T (px → mm)."""
    rect_to_photo = np.linalg.inv(photo_to_blade) @ layout.pixel_to_blade()
    return cv2.warpPerspective(
        image, rect_to_photo, layout.size,
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0),
    )
