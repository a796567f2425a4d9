"""The photo's blur, and the face edge of a blurred face-wall-table staircase (``edges.py``)."""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from services.worker.vision.edges import banded_step_edges, blur_sigma, find_edges

SIGMA = 1.3  # px, the photo's blur


def _staircase(face_x: float, wall_px: float, levels=(200.0, 120.0, 60.0), sigma=SIGMA, noise=0.0, seed=0):
    """(60, 80) image: the face (x < face_x), a wall ``wall_px`` wide, then the table, blurred."""
    xx = np.arange(80)[None, :].repeat(60, 0).astype(float)
    f, w, t = levels
    img = t + (f - w) * ndtr((face_x - xx) / sigma) + (w - t) * ndtr((face_x + wall_px - xx) / sigma)
    img = img + np.random.default_rng(seed).normal(0, noise, img.shape)
    return img.astype(np.float32)


def _profiles(n=20, x0=41.0):
    return np.column_stack([np.full(n, x0), np.linspace(10, 50, n)]), np.tile([1.0, 0.0], (n, 1))


def test_blur_is_measured_from_the_steps_it_spreads():
    img = _staircase(40.3, 0.0, levels=(200.0, 60.0, 60.0), noise=1.0)
    base, nrm = _profiles()
    assert abs(blur_sigma(img, np.eye(3), base, nrm, 6.0, 0.5, 1.0) - SIGMA) < 0.2


def test_face_edge_beside_a_merged_wall_is_where_the_staircase_says():
    """A 3 px wall between the face and the table merges with the face edge in a 1.3 px blur:
    the gradient peak lies between the face edge and the wall's far edge, over 1 px out; the
    two-step model, told the wall's width, puts the face edge within a few tenths of a px."""
    face_x, wall = 40.3, 3.0
    img = _staircase(face_x, wall, levels=(200.0, 160.0, 60.0), noise=1.0)
    base, nrm = _profiles()
    peak = 41.0 + find_edges(img, np.eye(3), base, nrm, 4.5, 0.5, k=1).offset[:, 0]
    assert np.nanmedian(peak - face_x) > 1.0  # the peak is pulled out towards the wall
    # the face at -x (face = -1 along the +x normal): the wall lies outside it at +x
    off, rms = banded_step_edges(img, np.eye(3), base, nrm, 4.5, 0.5, -1.0, np.full(20, wall), SIGMA, 1.0)
    assert np.all(np.abs(41.0 + off - face_x) < 0.3)
    assert np.all(rms < 3.0)  # the model explains the profile down to its noise


def test_without_a_wall_the_model_is_the_plain_step():
    img = _staircase(40.3, 0.0, levels=(200.0, 60.0, 60.0), noise=1.0)
    base, nrm = _profiles()
    off, _ = banded_step_edges(img, np.eye(3), base, nrm, 4.5, 0.5, -1.0, np.zeros(20), SIGMA, 1.0)
    assert np.all(np.abs(41.0 + off - 40.3) < 0.15)
