"""Coarse blade search: a blade cut on both edges, which has no long straight edge, is searched;
a track blade's groove counts for its outline."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.worker.vision import bladefind
from tests.services.worker.reconstruct.conftest import seeded_blanks


def _cut_edge(rng, ppm: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, depth) px of one cut edge of a wafer-style 8 x 30 mm blade: uncut next to the
    shoulder and the tip, V cuts with 45 degree flanks every 2.5 mm between, of random depths
    up to 28 % of its width."""
    x = np.linspace(0.0, 30.0, 601)
    centres = np.arange(5.5, 24.0, 2.5)
    depths = rng.uniform(0.4, 2.24, len(centres))
    depth = np.max(np.clip(depths[:, None] - np.abs(x[None, :] - centres[:, None]), 0, None), axis=0)
    return x * ppm, depth * ppm


def _double_edge_photo(seed: int, clutter: int = 14) -> tuple[np.ndarray, float, float, float]:
    """A 320x240 photo: a handle and a blade cut on both edges (uncut edge lines y0 and y1, the
    blade from x0 along +x), among long bright and dark bars; (BGR float32, y0, y1, x0)."""
    rng = np.random.default_rng(seed)
    img = np.full((240, 320, 3), 90, np.float32)
    for _ in range(clutter):  # long straight objects: many more votes than the blade's lands
        c = rng.uniform([0, 0], [320, 240])
        d = rng.uniform(-1, 1, 2)
        d = d / np.hypot(*d) * rng.uniform(120, 300)
        col = float(rng.choice([30.0, 170.0]))
        cv2.line(img, tuple(int(v) for v in c - d / 2), tuple(int(v) for v in c + d / 2), (col,) * 3, int(rng.uniform(2, 5)))
    ppm = 3.75  # DBL-A's 8 x 30 mm blade, 30 x 112 px
    y0, y1, x0 = 110.0, 140.0, 120.0
    blade = (200.0, 200.0, 200.0)
    cv2.rectangle(img, (int(x0) - 90, 125 - 41), (int(x0), 125 + 41), blade, -1)  # the handle, proud on both sides
    xu, du = _cut_edge(rng, ppm)
    xl, dl = _cut_edge(rng, ppm)
    outline = np.concatenate([np.column_stack([x0 + xu, y0 + du]), np.column_stack([x0 + xl, y1 - dl])[::-1]])
    cv2.fillPoly(img, [np.round(outline * 16).astype(np.int32)], blade, lineType=cv2.LINE_AA, shift=4)
    img = cv2.GaussianBlur(img, (0, 0), 0.7) + np.random.default_rng(seed + 1).normal(0, 2.0, img.shape).astype(np.float32)
    return img, y0, y1, x0


def _on(lines, y: float, tol_px: float = 1.5, tol_deg: float = 1.5) -> bool:
    """Whether a line runs along the horizontal y (within the tolerances) over the blade."""
    for p, u in lines:
        if abs(u[0]) < np.cos(np.radians(tol_deg)):
            continue
        if all(abs(p[1] + (x - p[0]) * u[1] / u[0] - y) <= tol_px for x in (130.0, 220.0)):
            return True
    return False


@pytest.mark.parametrize("seed", [1, 2])
def test_a_double_edge_blades_uncut_edge_is_a_candidate_line(seed):
    """Among long bars the Hough vote of the search's photo has no line along the blade; the
    lines from the half-size photo, fitted to the lands, run along its uncut edge."""
    blank = seeded_blanks()["DBL-A"]
    small, y0, y1, _ = _double_edge_photo(seed)
    gray, _, _, _ = bladefind.context(small, blank)
    known = bladefind.candidate_lines(gray)
    extra = bladefind._cut_edge_lines(small, gray, known)
    assert len(extra) <= bladefind.COARSE_LINES
    assert _on(extra, y0 - 0.5) or _on(extra, y1 + 0.5)


def test_only_a_blade_cut_on_both_edges_lacks_a_straight_lower_edge():
    assert not bladefind.BladeModel(seeded_blanks()["DBL-A"]).lower_straight
    for name in ("KW1", "SC1", "TRK-A"):
        assert bladefind.BladeModel(seeded_blanks()[name]).lower_straight


@pytest.mark.parametrize("seed", [1, 2])
def test_a_double_edge_blade_is_found_among_straight_clutter(seed):
    blank = seeded_blanks()["DBL-A"]
    small, y0, y1, x0 = _double_edge_photo(seed)
    best = bladefind.search(small, blank, top=8)[0]
    truth = np.array([[x0, y1], [x0 + 112, y1], [x0 + 112, y0], [x0, y0]])
    assert float(np.max(np.hypot(*(best.quad - truth).T))) < 4


@pytest.mark.parametrize("seed", [1, 2])
def test_the_rescore_refits_a_cut_edge_line_to_its_lands(seed):
    """A cut blade's line from the search is a few pixels and near a degree off at the rescore's
    size; it is moved onto the uncut edge (the lands), not onto a cut root or a bar."""
    blank = seeded_blanks()["DBL-A"]
    small, y0, y1, x0 = _double_edge_photo(seed)
    k = 2.5
    mid = cv2.resize(small, None, fx=k, fy=k, interpolation=cv2.INTER_LINEAR)
    pix = bladefind.context(mid, blank)[3]
    for y, off in ((y0 - 0.5, 5.0), (y1 + 0.5, -5.0)):
        ye = (y + 0.5) * k - 0.5
        s0 = np.array([(x0 + 0.5) * k - 0.5, ye + off])  # from the shoulder to the tip
        t0 = np.array([(x0 + 112.5) * k - 0.5, ye + off - 0.6 * off])  # 3 px over 280: 0.6 degrees
        s1, t1 = bladefind.refit_edge(pix, s0, t0, 30 * k)
        assert abs(s1[1] - ye) < 1.0 and abs(t1[1] - ye) < 1.0
        assert abs((s1 - s0) @ (t0 - s0)) < 1e-6 * np.hypot(*(t0 - s0)) ** 2 + 0.5  # moved across only


def test_a_refit_without_edge_pixels_keeps_the_edge():
    pix = tuple(np.zeros(0, np.float32) for _ in range(5))
    s0, t0 = np.array([10.0, 20.0]), np.array([300.0, 40.0])
    s1, t1 = bladefind.refit_edge(pix, s0, t0, 60.0)
    assert s1 is s0 and t1 is t0


def test_a_straight_edged_blanks_rescore_context_has_no_edge_pixels():
    """Only a cut edge's line needs refitting: a straight edge's Hough line already runs on it."""
    small, _, _, _ = _double_edge_photo(1)
    assert bladefind.context(small, seeded_blanks()["KW1"])[3] is None


def _track_photo(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A 320x240 photo: a handle and a TRK-A blade (8.6 x 30 mm at 3.75 px/mm, 32 x 112 px) with
    a wavy groove along its middle, and below it a ruler's end as long and wide as
    the blade coming out from under a plate, its tip perfect; (BGR float32, the blade's O, P, R, Q)."""
    rng = np.random.default_rng(seed)
    img = np.full((240, 320, 3), 70, np.float32)
    x0, y0, y1 = 110.0, 24.0, 56.0  # the blade from x0 along +x, between rows y0 (upper) and y1 (lower)
    cv2.rectangle(img, (20, 0), (int(x0), 80), (175, 175, 175), -1)  # the handle, proud on both sides
    cv2.rectangle(img, (int(x0), int(y0)), (int(x0) + 112, int(y1)), (175, 175, 175), -1)
    x = np.arange(x0 + 4, x0 + 114)  # the groove runs out at the tip, breaking the tip's edge
    mid = 40 + 4 * np.sin((x - x0) / 9.0)
    pts = np.concatenate([np.column_stack([x, mid - 7]), np.column_stack([x, mid + 7])[::-1]])
    cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], (95, 95, 95), lineType=cv2.LINE_AA, shift=4)
    cv2.rectangle(img, (100, 150), (212, 182), (215, 215, 215), -1)  # the ruler's end ...
    cv2.rectangle(img, (0, 150), (100, 182), (215, 215, 215), -1)
    cv2.circle(img, (80, 166), 45, (150, 150, 150), -1)  # ... from under a coin
    img = cv2.GaussianBlur(img, (0, 0), 0.7) + rng.normal(0, 2.0, img.shape).astype(np.float32)
    return img, np.array([[x0, y1], [x0 + 112, y1], [x0 + 112, y0], [x0, y0]])


def test_a_track_blades_groove_counts_and_a_plain_strip_has_none():
    """A track key's groove is edges along the middle of its blade: they count for a track blank's
    outline there, not for the plain ruler's end beside it, and not for a blank of another cut."""
    small, truth = _track_photo(1)
    found = bladefind.search(small, seeded_blanks()["TRK-A"], top=8)
    best = found[0]
    assert float(np.max(np.hypot(*(best.quad - truth).T))) < 4
    assert best.parts["groove"] > 0.8
    plain = [h for h in found if h.quad[:, 1].min() > 120]  # outlines on the ruler's end
    assert plain and all(h.parts["groove"] < 0.2 for h in plain)
    assert bladefind.search(small, seeded_blanks()["KW1"], top=1)[0].parts["groove"] == 0.0


def _end_strip(skew: float) -> bladefind._Strip:
    """A strip along y = 100 of an 800 px photo whose bright box above the line ends in an edge
    across it at x = 400, skewed by ``skew`` (px along per px across, as perspective shows a tip)."""
    img = np.full((240, 800, 3), 60, np.float32)
    poly = np.array([[100, 100], [400, 100], [400 + skew * 60, 40], [100, 40]], np.float32)
    cv2.fillPoly(img, [np.round(poly * 16).astype(np.int32)], (200, 200, 200), lineType=cv2.LINE_AA, shift=4)
    gray, cap = bladefind._grey_cap(img)
    return bladefind._Strip(img, gray, np.array([0.0, 100.0]), np.array([1.0, 0.0]), np.array([0.0, -1.0]), 80, cap)


def test_a_rescored_end_read_tolerantly_keeps_a_skewed_tip_and_a_square_one_alike():
    # along single columns a tip skewed by perspective shows little of its edge at 800 px; read
    # within the columns the search's pixel spans there, most of it (a square tip: all, either way)
    a, b0, b1 = np.array([400.0]), np.array([0.15 * 60]), np.array([0.75 * 60])
    square, skewed = _end_strip(0.0), _end_strip(0.12)
    one = float(skewed.col_mean(a, b0, b1)[0])
    tol = float(bladefind._tolerant(skewed, 2).col_mean(a, b0, b1)[0])
    assert tol > 1.5 * one
    assert float(bladefind._tolerant(square, 2).col_mean(a, b0, b1)[0]) == pytest.approx(
        float(square.col_mean(a, b0, b1)[0]), abs=0.05)
    # the view shares every other integral: the edges along it read the same
    assert np.array_equal(bladefind._tolerant(skewed, 2).line(), skewed.line())
