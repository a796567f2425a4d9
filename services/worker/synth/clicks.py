"""Human-like annotation: where a person clicks along a curve, and how far off they are.

A person clicks every corner of a cut (the kinks of a bitting edge), densely where a curve bends
and sparsely on straight runs, from the shoulder to the tip (or back). Every click and corner is
off by Gaussian noise of ``sigma`` px in each image coordinate.
"""

from __future__ import annotations

import numpy as np

from services.worker.synth.camera import Camera
from services.worker.synth.truth import CutCurve, KeyTruth

CHORD_TOL_MM = 0.008  # a person keeps the polyline this close to the curve between clicks
MIN_SPACING_MM = 0.25
MAX_SPACING_MM = (1.8, 3.5)  # on straight runs; drawn per curve (people differ)
KINK_CLEARANCE_MM = 0.15  # no extra click this close to a corner that is clicked anyway
REVERSE_PROB = 0.25  # some people click from the tip to the shoulder


def click_xs(curve: CutCurve, length: float, rng: np.random.Generator) -> np.ndarray:
    """(k,) mm, increasing: where along x a person clicks this curve (noise-free)."""
    fine = np.linspace(0, length, int(length / 0.01) + 1)
    y = curve.fn(fine)
    d2 = np.abs(np.gradient(np.gradient(y, fine), fine))
    if len(curve.vertices):  # kinks are clicked exactly; do not let them inflate the density
        near = np.min(np.abs(fine[:, None] - curve.vertices[None, :]), axis=1) < 0.05
        d2[near] = 0.0
    h_max = rng.uniform(*MAX_SPACING_MM)
    xs = [0.0]
    while True:
        x = xs[-1]
        window = (fine >= x) & (fine <= x + h_max)
        k = float(d2[window].max()) if window.any() else 0.0
        h = h_max if k < 1e-9 else float(np.clip(np.sqrt(8 * CHORD_TOL_MM / k), MIN_SPACING_MM, h_max))
        x += h * rng.uniform(0.6, 1.0)
        if x >= length - MIN_SPACING_MM:
            break
        xs.append(x)
    xs = np.array(xs)
    kinks = curve.vertices
    if len(kinks):
        far = np.min(np.abs(xs[:, None] - kinks[None, :]), axis=1) > KINK_CLEARANCE_MM
        xs = np.concatenate([xs[far], kinks])
    return np.unique(np.concatenate([xs, [0.0, length]]))


def noisy(uv: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    return uv + rng.normal(0.0, sigma, uv.shape) if sigma > 0 else uv.copy()


def corner_points(truth: KeyTruth) -> dict[str, tuple[float, float]]:
    """The blade's four corners in the blade frame (mm)."""
    b = truth.blank
    return {"O": (0.0, 0.0), "P": (b.length, 0.0), "R": (b.length, b.width), "Q": (0.0, b.width)}


def project_face(cam: Camera, truth: KeyTruth, xy: np.ndarray) -> np.ndarray:
    """(n, 2) face-plane mm -> (n, 2) px."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    return cam.project(np.column_stack([xy, np.full(len(xy), truth.blank.thickness)]))


def annotate(truth: KeyTruth, cam: Camera, sigma: float, rng: np.random.Generator) -> tuple[dict, dict]:
    """(annotations, stats): the annotations JSON (photo px) a person would produce, and what
    the clicks were (counts, noise-free px corners) for truth.json."""
    corners_true = {k: project_face(cam, truth, v)[0] for k, v in corner_points(truth).items()}
    corners = {k: [round(float(c), 3) for c in noisy(v[None], sigma, rng)[0]] for k, v in corners_true.items()}
    curves, counts = {}, {}
    for name in sorted(truth.curves):
        c = truth.curves[name]
        xs = click_xs(c, truth.blank.length, rng)
        uv = noisy(project_face(cam, truth, np.column_stack([xs, c.fn(xs)])), sigma, rng)
        if rng.random() < REVERSE_PROB:
            uv = uv[::-1]
        curves[name] = [[round(float(u), 3), round(float(v), 3)] for u, v in uv]
        counts[name] = len(xs)
    annotations = {"blank": truth.blank.name, "corners": corners, "curves": curves}
    stats = {
        "sigma_px": sigma,
        "counts": counts,
        "corners_px": {k: [round(float(c), 4) for c in v] for k, v in corners_true.items()},
    }
    return annotations, stats
