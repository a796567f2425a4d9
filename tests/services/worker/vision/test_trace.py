"""trace.py's building blocks against their definitions."""

from __future__ import annotations

import cv2
import numpy as np

import services.worker.vision.trace as trace
from services.worker.vision.autocurves import curve_band
from services.worker.vision.edges import apply_h
from services.worker.vision.refine import face_side
from services.worker.vision.trace import (
    INNER_RATIO,
    INNER_SNR,
    SUPPORT_CAP,
    WALL_MIN_PX,
    _inner_copy,
    _window_max,
    edge_search,
    parallax,
)
from services.worker.vision.walls import PRIOR_FOCAL_FRAC, camera_from_homography, wall_offsets
from tests.services.worker.reconstruct.conftest import seeded_blanks


def _inner_copy_by_definition(a, crest, noise, lo_j, hi_j, inward, rows):
    C, R = a.shape
    found = np.zeros((C, R), bool)
    for c in range(C):
        for r in range(rows.start, rows.stop):
            best = 0.0
            for j in range(max(1, lo_j[c]), min(hi_j[c], R - 1) + 1):
                s = r + int(inward) * j
                if 0 <= s < R and crest[c, s] and a[c, s] >= INNER_SNR * noise:
                    best = max(best, float(a[c, s]))
            found[c, r] = best > 0 and best >= INNER_RATIO * a[c, r]
    return found


def test_the_inner_edge_search_is_the_strongest_clear_edge_lo_to_hi_rows_inside():
    # one running max per reach, not a pass per row of reach: the same answer
    rng = np.random.default_rng(5)
    for _ in range(60):
        C, R = int(rng.integers(1, 12)), int(rng.integers(3, 30))
        a = rng.exponential(3.0, (C, R)).astype(np.float32)
        crest = rng.random((C, R)) < 0.4
        lo = rng.integers(0, 5, C)
        hi = lo + rng.integers(-1, 20, C)
        inward = float(rng.choice([-1.0, 1.0]))
        rows = slice(int(rng.integers(0, R // 2 + 1)), int(rng.integers(R // 2 + 1, R + 1)))
        np.testing.assert_array_equal(_inner_copy(a, crest, 1.0, lo, hi, inward, rows),
                                      _inner_copy_by_definition(a, crest, 1.0, lo, hi, inward, rows))


def _window_max_by_definition(a, lo, hi, rows):
    C, R = a.shape
    out = np.zeros((C, rows.stop - rows.start), np.float32)
    for c in range(C):
        for i, r in enumerate(range(rows.start, rows.stop)):
            vals = [a[c, r + s] for s in range(lo[c], hi[c] + 1) if 0 <= r + s < R]
            out[c, i] = max(vals, default=0.0)
    return out


def test_the_far_edges_window_is_the_largest_value_lo_to_hi_rows_off():
    rng = np.random.default_rng(7)
    for _ in range(60):
        C, R = int(rng.integers(1, 12)), int(rng.integers(3, 30))
        a = rng.exponential(3.0, (C, R)).astype(np.float32)
        lo = rng.integers(-12, 12, C)
        hi = lo + rng.integers(-1, 8, C)
        rows = slice(int(rng.integers(0, R // 2 + 1)), int(rng.integers(R // 2 + 1, R + 1)))
        np.testing.assert_array_equal(_window_max(a, lo, hi, rows), _window_max_by_definition(a, lo, hi, rows))


def test_a_nearly_frontal_cameras_walls_do_not_rest_on_its_ill_conditioned_focal_length():
    # a frontal camera at the prior focal length, the key off the optical axis: its corners with
    # 0.2 px of noise give a homography whose own focal length can come out several times too long
    w, h = 4000, 3000
    f = PRIOR_FOCAL_FRAC * w
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    R = np.diag([1.0, -1.0, -1.0])
    T = np.array([8.0, -6.0, 80.0])
    H = K @ np.column_stack([R[:, 0], R[:, 1], T])
    mm = np.array([[0, 0], [30, 0], [30, 8.6], [0, 8.6]], float)
    base = np.column_stack([np.linspace(0, 30, 7), np.full(7, 4.0)])
    nrm = np.tile([0.0, 1.0], (7, 1))
    uvw = (np.column_stack([base, np.full(7, -1.2)]) @ R.T + T) @ K.T
    true = np.einsum("ij,ij->i", apply_h(np.linalg.inv(H), uvw[:, :2] / uvw[:, 2:3]) - base, nrm)
    ill = 0
    for seed in range(200):
        noisy = apply_h(H, mm) + np.random.default_rng(seed).normal(0, 0.2, (4, 2))
        Hn = cv2.getPerspectiveTransform(mm.astype(np.float32), noisy.astype(np.float32))
        if abs(camera_from_homography(Hn, (w, h))[0][0, 0] / f - 1) > 0.5:
            ill += 1
            assert np.abs(wall_offsets(Hn, (w, h), 1.2, base, nrm) - true).max() > 0.08  # half the parallax lost
        assert np.abs(parallax(Hn, (w, h), 1.2, base, nrm) - true).max() < 0.05  # of 0.15 mm
    assert ill >= 3


def test_a_lone_edge_is_not_credited_as_its_own_walls_far_edge(monkeypatch):
    # a double edge's upper edge, one step and no wall drawn, seen 4 degrees off frontal: the wall
    # predicted under it is under 2 rows wide, and the far edge's window must not hold the edge itself
    b = seeded_blanks()["DBL-A"]
    w, h, f = 1600, 1200, 1500.0
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    a = np.radians(4.0)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]) @ np.diag([1.0, -1.0, -1.0])
    H = K @ np.column_stack([R[:, 0], R[:, 1], [-15.0, 4.0, 75.0]])
    ys, xs = np.mgrid[0:h, 0:w]
    mm = apply_h(np.linalg.inv(H), np.column_stack([xs.ravel(), ys.ravel()]).astype(float)).reshape(h, w, 2)
    face = (mm[..., 0] > -3) & (mm[..., 0] < b.length) & (mm[..., 1] > 0) & (mm[..., 1] < 6.0)
    img = cv2.GaussianBlur(np.where(face, 150.0, 60.0).astype(np.float32), (0, 0), 1.0)
    img += np.random.default_rng(0).normal(0, 2, img.shape).astype(np.float32)
    ppm = float(np.hypot(*(apply_h(H, np.array([[1.0, 3.0]])) - apply_h(H, np.array([[0.0, 3.0]])))[0]))

    def best_flat_support():
        es = edge_search(img, H, ppm, b, curve_band(b, "upper"), face_side(b, "upper"), b.thickness)
        c, k = len(es.raster.x) // 2, len(es.shifts) // 2
        wall_rows = es.out * es.wall[c, 1] / (es.raster.y[1] - es.raster.y[0])
        assert WALL_MIN_PX < wall_rows < 2.0  # visible (photo px = raster rows here), and narrow
        return float(es.S[1.0][k, c].max())

    assert best_flat_support() <= SUPPORT_CAP + 1e-6
    monkeypatch.setattr(trace, "FAR_GAP_ROWS", 0)  # the window reaching the path: the edge counted twice
    assert best_flat_support() > 1.5 * SUPPORT_CAP


def _frontal_track_photo(face_bgr, table_bgr, edge_y=5.0):
    """A TRK-B's blade seen frontally at ~16 px/mm (walls hidden there): the face above y = ``edge_y`` mm, what lies
    below it (the table through the groove) in another colour, blurred and noisy like a photo."""
    b = seeded_blanks()["TRK-B"]
    w, h, f = 1600, 1200, 1500.0
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    H = K @ np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [-24.0, 5.0, 95.0]])  # looking straight at x = 24-29 mm
    ys, xs = np.mgrid[0:h, 0:w]
    mm = apply_h(np.linalg.inv(H), np.column_stack([xs.ravel(), ys.ravel()]).astype(float)).reshape(h, w, 2)
    face = (mm[..., 1] > edge_y)[..., None]
    img = np.where(face, np.array(face_bgr, np.float32), np.array(table_bgr, np.float32))
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    img += np.random.default_rng(1).normal(0, 2, img.shape).astype(np.float32)
    img = np.clip(img, 0, 255).astype(np.uint8)
    ppm = float(np.hypot(*(apply_h(H, np.array([[1.0, 3.0]])) - apply_h(H, np.array([[0.0, 3.0]])))[0]))
    return b, img, H, ppm


def _edge_support(b, img, H, ppm, bgr, x_mm, edge_y=5.0):
    """The best support of a flat path on the edge at ``x_mm`` (beyond the division: through)."""
    es = edge_search(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32), H, ppm, b, curve_band(b, "upper"),
                     face_side(b, "upper"), b.thickness - b.rib_thickness, split_x=b.division,
                     depth_beyond=b.thickness, bgr=bgr)
    es = es.at_slope(np.full(len(es.raster.x), edge_y))  # the second pass, walls at the edge's slope
    c = int(np.argmin(np.abs(es.raster.x - x_mm)))
    near = np.abs(es.raster.y - edge_y) <= 1.0 / es.raster.ppm
    k = len(es.shifts) // 2
    return max(float(es.S[p][k, c, near].max()) for p in (1.0, -1.0))


def test_a_face_edge_of_the_tables_brightness_but_not_its_colour_is_seen_in_colour():
    # beyond a track's division the face (BGR 66, 97, 128: grey 102.7) against the table (95, 100,
    # 110: grey 102.4), as in a development photo: no grey edge, a clear colour one
    b, img, H, ppm = _frontal_track_photo((66, 97, 128), (95, 100, 110))
    grey_only = _edge_support(b, img, H, ppm, None, 29.0)
    coloured = _edge_support(b, img, H, ppm, img, 29.0)
    assert grey_only < 3.0
    assert coloured >= 6.0
    # before the division the groove's floor lies there, not the table: colour is not looked at
    assert _edge_support(b, img, H, ppm, img, 25.0) < 3.0


def test_a_grey_photo_is_traced_as_before():
    # a photo with no colour (B = G = R) has flat chroma: the supports are the grey ones, exactly
    b, img, H, ppm = _frontal_track_photo((150, 150, 150), (70, 70, 70))
    img[..., 1] = img[..., 2] = img[..., 0]
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    assert trace.chroma(gray) is None
    args = (gray, H, ppm, b, curve_band(b, "upper"), face_side(b, "upper"), b.thickness - b.rib_thickness)
    plain = edge_search(*args, split_x=b.division, depth_beyond=b.thickness)
    tinted = edge_search(*args, split_x=b.division, depth_beyond=b.thickness, bgr=img)
    assert tinted.raster.colour is None
    for pol in (1.0, -1.0):
        assert np.array_equal(plain.S[pol], tinted.S[pol])
        assert np.array_equal(plain.at_slope(np.full(len(plain.raster.x), 5.0)).S[pol],
                              tinted.at_slope(np.full(len(tinted.raster.x), 5.0)).S[pol])
