"""Key/table segmentation: the blade's long edges from its silhouette, not from a groove."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.worker.vision import keymask
from services.worker.vision.bladefind import BladeModel
from tests.services.worker.reconstruct.conftest import seeded_blanks


def _drawn_key(rng, blank, px_mm=6.0, origin=(120.0, 140.0)):
    """A top view: checked table, blade and handle in one metal colour, a dark groove along
    the blade's middle; returns (image, true O, P, R, Q)."""
    L, W = blank.length * px_mm, blank.width * px_mm
    hl, hw = blank.handle.length * px_mm, blank.handle.width * px_mm
    h, w = int(origin[1] + hw + 80), int(origin[0] + hl + L + 120)
    yy, xx = np.mgrid[:h, :w]
    img = np.where(((xx // 23 + yy // 23) % 2)[..., None] == 0, (60, 40, 150), (40, 25, 90)).astype(np.float32)
    x0, y0 = origin[0] + hl, origin[1] + (hw - W) / 2
    metal = (170, 175, 180)
    cv2.rectangle(img, (int(origin[0]), int(origin[1])), (int(x0), int(origin[1] + hw)), metal, -1)
    cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + L), int(y0 + W)), metal, -1)
    cv2.rectangle(img, (int(x0 + 0.05 * L), int(y0 + 0.35 * W)), (int(x0 + 0.97 * L), int(y0 + 0.6 * W)), (45, 45, 50), -1)
    img += rng.normal(0, 4, img.shape)
    # a camera above the key sees O, P, R, Q turn this way (y down): lower edge at y0 + W
    O, P, R, Q = (np.array(p, float) for p in ((x0, y0 + W), (x0 + L, y0 + W), (x0 + L, y0), (x0, y0)))
    return np.clip(img, 0, 255).astype(np.uint8), np.array([O, P, R, Q])


@pytest.mark.parametrize("inside", [0.6, 0.3])
def test_an_outline_snapped_to_a_groove_gets_the_blades_silhouette_back(inside):
    blank = seeded_blanks()["TRK-A"]
    img, truth = _drawn_key(np.random.default_rng(3), blank)
    O, P, R, Q = truth
    up = (Q - O) / np.linalg.norm(Q - O)
    W = float(np.linalg.norm(Q - O))
    snapped = np.array([O + inside * W * up, P + inside * W * up, R, Q])  # the lower edge snapped inside the blade
    found = keymask.blade_edges(img, snapped, BladeModel(blank))
    assert found is not None
    b_low, b_up, clear_low, clear_up = found
    assert min(clear_low, clear_up) > 0.5
    fixed = keymask.with_edges(snapped, b_low, b_up)
    assert np.max(np.linalg.norm(fixed - truth, axis=1)) < 0.04 * W


def test_an_object_of_the_keys_colour_beside_one_edge_leaves_the_other_edges_drop_clear():
    # a metal-coloured wedge against the lower edge (the key's share beyond it falls gradually):
    # that edge's drop is unclear, but the upper edge, snapped to the groove, still comes back
    blank = seeded_blanks()["TRK-A"]
    img, truth = _drawn_key(np.random.default_rng(3), blank)
    O, P, R, Q = truth
    W = float(np.linalg.norm(Q - O))
    up = (Q - O) / W
    wedge = np.array([O + 0.05 * (P - O), P - 0.05 * (P - O), P - 0.05 * (P - O) - 0.8 * W * up])
    cv2.fillPoly(img, [wedge.astype(np.int32)], (170, 175, 180))
    snapped = np.array([O, P, P + 0.6 * W * up, O + 0.6 * W * up])
    b_low, b_up, clear_low, clear_up = keymask.blade_edges(img, snapped, BladeModel(blank))
    assert clear_low < 0.3 < 0.5 < clear_up
    fixed = keymask.with_edges(snapped, None, b_up)
    assert np.max(np.linalg.norm(fixed - truth, axis=1)) < 0.04 * W


def test_with_edges_moves_each_corner_along_its_own_short_edge():
    quad = np.array([[0.0, 10.0], [100.0, 12.0], [98.0, -20.0], [2.0, -18.0]])
    out = keymask.with_edges(quad, 0.0, 14.0)
    assert np.allclose(out[:2], quad[:2])
    kept = keymask.with_edges(quad, None, 14.0)  # an edge given as None stays
    assert np.allclose(kept, out)
    assert np.allclose(keymask.with_edges(quad, 3.0, None)[2:], quad[2:])
    for lo, hi in ((0, 3), (1, 2)):  # Q stays on the line O-Q, R on P-R
        d, e = quad[hi] - quad[lo], out[hi] - quad[lo]
        assert abs(d[0] * e[1] - d[1] * e[0]) < 1e-6


def test_the_camera_check_knows_the_blanks_rectangle_from_a_narrower_one():
    from services.worker.vision import camera_check
    from services.worker.vision.edges import apply_h

    # a pinhole camera 30 degrees off the table's normal, tilted about an axis 35 degrees from
    # the blade (the general case: when the tilt's axis is along a side, the photo shows two
    # sides parallel, and a longer lens explains a narrower rectangle too)
    f, size = 3000.0, (4000, 3000)
    K = np.array([[f, 0, 1999.5], [0, f, 1499.5], [0, 0, 1]])
    a, b = np.radians(30), np.radians(35)
    axis = np.array([np.cos(b), np.sin(b), 0.0])
    R = cv2.Rodrigues(a * axis)[0]
    t = np.array([-15.0, -4.0, 120.0])
    H = K @ np.column_stack([R[:, 0], R[:, 1], t])
    rect = np.array([[0, 0], [30, 0], [30, 8], [0, 8]], float)
    quad = apply_h(H, rect)
    right = camera_check.camera_fit(quad, size, 30 / 8)
    assert right.ratio_err < 0.005 and right.skew < 0.005
    assert camera_check.camera_trust(right) > 0.9
    narrow = quad.copy()  # the upper edge snapped to a groove 30 % inside the blade
    narrow[2:] = quad[[1, 0]] + 0.7 * (quad[2:] - quad[[1, 0]])
    wrong = camera_check.camera_fit(narrow, size, 30 / 8)
    assert camera_check.camera_trust(wrong) < 0.1
