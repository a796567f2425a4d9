"""A simple drawn photo of a blade for end-to-end tests: a projected key on a plain background.

Not a realistic photo (that is ``services/worker/synth``); just enough pixels to run the pipeline,
with corners and clicks known exactly from the projection.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.worker.reconstruct.homography import apply_homography, fit_homography
from shared.schemas.annotations import Annotations
from shared.schemas.blank import BlankSpec, Cut


@dataclass
class DrawnPhoto:
    image: np.ndarray  # (h, w, 3) uint8
    annotations: Annotations
    blade_to_photo: np.ndarray  # (3, 3)
    truth: dict[str, callable]  # curve name → y(x) mm


def truth_curves(blank: BlankSpec) -> dict:
    w = blank.width
    if blank.cut is Cut.track:
        return {
            "lower": lambda x: 0.25 * w + 0.12 * w * np.sin(x / 3.0),
            "upper": lambda x: 0.70 * w + 0.10 * w * np.cos(x / 2.5),
        }
    up = lambda x: w - 0.8 - 1.6 * np.sin(x / 2.0) ** 2  # noqa: E731
    if blank.cut is Cut.edge:
        return {"upper": up}
    return {"upper": up, "lower": lambda x: 0.8 + 1.2 * np.cos(x / 2.0) ** 2}


def draw_photo(blank: BlankSpec, size: tuple[int, int] = (1600, 1200), tilt: float = 0.15,
               clicks: int = 60, seed: int = 0) -> DrawnPhoto:
    """A blade seen in perspective: the blade covers about 70% of the photo's width."""
    wpx, hpx = size
    L, W = blank.length, blank.width
    k = 0.7 * wpx / L
    cx, cy = wpx / 2, hpx / 2
    # image corners of O, P, R, Q (y down, upper edge up): a keystone by `tilt`
    o = (cx - L * k / 2, cy + W * k / 2)
    p = (cx + L * k / 2 * (1 - tilt), cy + W * k / 2 * (1 - tilt))
    r = (cx + L * k / 2 * (1 - tilt), cy - W * k / 2 * (1 - tilt))
    q = (cx - L * k / 2, cy - W * k / 2)
    photo_quad = np.array([o, p, r, q])
    h = fit_homography(np.array([[0, 0], [L, 0], [L, W], [0, W]], float), photo_quad)
    rng = np.random.default_rng(seed)
    image = np.full((hpx, wpx, 3), 90, np.uint8)
    image += rng.integers(0, 20, image.shape, dtype=np.uint8)
    truth = truth_curves(blank)
    xs = np.linspace(0, L, 800)

    def poly(pts_mm):
        return np.round(apply_homography(h, pts_mm) * 16).astype(np.int32)

    body = np.array([[0, 0], [L, 0], [L, W], [0, W]], float)
    if blank.cut is Cut.edge:
        body = np.concatenate([[[0, 0], [L, 0]], np.column_stack([xs[::-1], truth["upper"](xs[::-1])])])
    elif blank.cut is Cut.double_edge:
        body = np.concatenate([np.column_stack([xs, truth["lower"](xs)]),
                               np.column_stack([xs[::-1], truth["upper"](xs[::-1])])])
    cv2.fillPoly(image, [poly(body)], (200, 200, 205), cv2.LINE_AA, 4)
    if blank.cut is Cut.track:
        groove = np.concatenate([np.column_stack([xs, truth["lower"](xs)]),
                                 np.column_stack([xs[::-1], truth["upper"](xs[::-1])])])
        cv2.fillPoly(image, [poly(groove)], (120, 120, 125), cv2.LINE_AA, 4)
    curves = {}
    for name, f in truth.items():
        # evenly spread clicks with a little jitter, in a shuffled order
        cx_mm = np.linspace(0.0, L, clicks)
        cx_mm[1:-1] += rng.uniform(-0.2, 0.2, clicks - 2) * (L / clicks)
        cx_mm = rng.permutation(cx_mm)
        curves[name] = apply_homography(h, np.column_stack([cx_mm, f(cx_mm)])).tolist()
    ann = Annotations.model_validate({
        "blank": blank.name,
        "corners": dict(zip("OPRQ", photo_quad.tolist(), strict=True)),
        "curves": curves,
    })
    return DrawnPhoto(image, ann, h, truth)
