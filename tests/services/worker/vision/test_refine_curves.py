"""How a clicked curve is snapped: its vertices move to carry the edge along their segments."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from services.worker.vision.refine import (
    UNTRUSTED_MOVE_PX,
    _fit_vertices,
    _hold_unsupported,
    _limit_untrusted,
    _solve_banded,
    _vertices,
    path_roughness,
    refine_corners,
    refine_curve,
)
from shared.schemas.blank import BlankSpec
from tests.services.worker.vision.scene import curve_deviation, render

SEED = Path(__file__).resolve().parents[4] / "shared" / "seed" / "blanks.json"
BLANKS = {b["name"]: BlankSpec.model_validate(b) for b in json.loads(SEED.read_text())}
SIZE, PPM = (1200, 900), 13.5


def _push(sc, name: str, i: int, px: float) -> np.ndarray:
    """The clicks of curve ``name`` with click ``i`` moved ``px`` along the image's y axis."""
    clicks = np.array(sc.clicks[name], float)
    clicks[i, 1] += px
    return clicks


def test_a_click_far_off_the_edge_is_pulled_back_with_its_segments():
    """One click of an exactly clicked cut edge is 2.5 px off (a 2.5-sigma slip): the refined
    curve is back on the edge there, well inside what the click alone would give."""
    blank = BLANKS["KW1"]
    sc = render(blank, 21, size=SIZE, ppm=PPM, click_sigma=0.0)
    clicks = _push(sc, "upper", len(sc.clicks["upper"]) // 2, 2.5)
    raw = curve_deviation(sc.corners, clicks, blank, sc.x, sc.truth["upper"])
    rc = refine_curve(sc.image, blank, sc.corners, "upper", clicks)
    ref = curve_deviation(sc.corners, rc.points_px, blank, sc.x, sc.truth["upper"])
    assert raw > 0.1
    assert ref < 0.3 * raw and ref < 0.05, (raw, ref)


def test_clicks_a_pixel_apart_do_not_make_a_spike():
    """Two clicks a pixel apart with their noise in opposite directions would zig-zag; they
    become one vertex, and the curve is as good as when that click was made once, exactly."""
    blank = BLANKS["TRK-A"]
    sc = render(blank, 22, size=SIZE, ppm=PPM, click_sigma=0.0)
    exact = np.array(sc.clicks["lower"], float)
    i = len(exact) // 2
    twin = exact[i] + (exact[i + 1] - exact[i]) / np.hypot(*(exact[i + 1] - exact[i]))  # 1 px on
    pair = np.array([exact[i] + [0.0, 1.5], twin + [0.0, -1.5]])
    clicks = np.vstack([exact[:i], pair, exact[i + 1:]])
    raw = curve_deviation(sc.corners, clicks, blank, sc.x, sc.truth["lower"])
    once = refine_curve(sc.image, blank, sc.corners, "lower", exact)
    rc = refine_curve(sc.image, blank, sc.corners, "lower", clicks)
    ref = curve_deviation(sc.corners, rc.points_px, blank, sc.x, sc.truth["lower"])
    ref_once = curve_deviation(sc.corners, once.points_px, blank, sc.x, sc.truth["lower"])
    assert raw > 0.1
    assert ref < ref_once + 0.01 and ref < 0.6 * raw, (raw, ref, ref_once)


def test_close_vertices_merge_and_the_ends_stay():
    v = np.array([[0.0, 0.0], [1.0, 0.0], [1.05, 0.02], [2.0, 0.0], [2.02, 0.0]])
    out = _vertices(v, merge=0.1)
    np.testing.assert_allclose(out[0], v[0])
    np.testing.assert_allclose(out[1], [1.025, 0.01])
    assert len(out) == 3 and out[-1][0] > 2.0


def test_banded_solve_matches_the_dense_one():
    rng = np.random.default_rng(0)
    n = 40
    M = np.zeros((n, n))
    for _ in range(200):  # sums of 4x4 blocks on the diagonal, as the vertex fit builds them
        j = 2 * rng.integers(0, n // 2 - 1)
        a = rng.normal(size=4)
        M[j:j + 4, j:j + 4] += np.outer(a, a)
    M += 0.1 * np.eye(n)
    b = rng.normal(size=n)
    np.testing.assert_allclose(_solve_banded(M, b), np.linalg.solve(M, b), rtol=1e-8, atol=1e-10)


def test_a_faint_blade_still_gives_corners():
    """A photo whose key barely stands out of the table (under half the usual contrast, more
    noise): the tip is too faint for its profiles one by one, but the line summed along them is
    found, so every corner is still an intersection of two lines, closer than the clicks."""
    blank = BLANKS["KW1"]
    sc = render(blank, 23, size=SIZE, ppm=PPM)
    img = sc.image.astype(np.float32)
    mean = img.mean()
    rng = np.random.default_rng(5)
    faint = np.clip(mean + 0.45 * (img - mean) + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
    cr = refine_corners(faint, blank, sc.clicked_corners, curves=sc.clicks)
    assert set(cr.mode.values()) == {"intersection"}
    err = max(float(np.hypot(*(np.asarray(cr.corners[k]) - sc.corners[k]))) for k in sc.corners)
    err0 = max(float(np.hypot(*(np.asarray(sc.clicked_corners[k]) - sc.corners[k]))) for k in sc.corners)
    assert err < 0.6 and err < 0.5 * err0, (err, err0)


def test_a_vertex_beside_an_unseen_segment_is_not_extrapolated():
    """Three vertices; the first segment saw its edge (its model rises from 0 to 1 px up to
    its last profile at u = 0.8, so the line carried on says 1.25 px at the vertex), the second
    saw nothing: the shared vertex is held at what the last profile with evidence says."""
    v = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    d = np.array([[0.0, 0.0], [0.0, 1.25], [0.0, 0.0]])
    par = np.array([0.2, 0.5, 0.8, 0.2, 0.5, 0.8])
    seg = np.array([0, 0, 0, 1, 1, 1])
    nrm = np.tile([0.0, 1.0], (6, 1))
    hit = np.array([True, True, True, False, False, False])
    held = _hold_unsupported(v, v + d, seg, par, nrm, hit, np.ones(6, bool))
    assert np.allclose(held[1], [1.0, 1.0]) and np.allclose(held[[0, 2]], v[[0, 2]])
    # with evidence on both sides nothing changes
    kept = _hold_unsupported(v, v + d, seg, par, nrm, np.ones(6, bool), np.ones(6, bool))
    assert np.allclose(kept, v + d)


def test_a_vertex_beside_a_contradictory_segment_moves_at_most_a_click():
    """Three vertices, 1 px per mm, 10 profiles per segment. The first segment's profiles agree
    (residuals 0.1 px); the second's scatter by 0.8 px rms (two edges mixed): the vertices it
    touches move at most ``UNTRUSTED_MOVE_PX`` from their clicks, the first vertex freely; with
    a clean second segment nothing is limited, and a segment that saw nothing is left alone."""
    v = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    d = np.array([[0.0, 2.0], [0.0, 3.0], [0.0, -2.5]])
    seg = np.repeat([0, 1], 10)
    inside = np.ones(20, bool)
    resid = np.concatenate([np.full(10, 0.1), np.tile([0.8, -0.8], 5)])
    out = _limit_untrusted(v, v + d, seg, resid, inside, 1.0)
    assert np.allclose(out[0], v[0] + d[0])
    assert np.allclose(np.hypot(*(out[1:] - v[1:]).T), UNTRUSTED_MOVE_PX)
    assert np.allclose(np.sign(out[1:, 1]), np.sign(d[1:, 1]))  # limited, not turned back
    clean = _limit_untrusted(v, v + d, seg, np.full(20, 0.1), inside, 1.0)
    assert np.allclose(clean, v + d)
    unseen = _limit_untrusted(v, v + d, seg, np.where(seg == 1, np.nan, 0.1), inside, 1.0)
    assert np.allclose(unseen, v + d)


def test_path_roughness_is_zero_on_lines_and_circles_and_reads_a_zigzag():
    """Unevenly spaced vertices on a straight line are smooth, on an arc nearly so (the normal's
    turn along the arc reads about h^3 / R^2: 0.2 px for clicks 20-40 px apart on a 400 px
    radius); one vertex 1 px off an evenly clicked line reads about 3 px beside it."""
    rng = np.random.default_rng(3)
    s = np.cumsum(rng.uniform(20.0, 40.0, 12))
    line = np.column_stack([s, 0.5 * s + 7.0])
    assert np.abs(path_roughness(line) @ line).max() < 1e-9
    ang = s / 400.0
    arc = 400.0 * np.column_stack([np.cos(ang), np.sin(ang)])
    assert np.abs(path_roughness(arc) @ arc).max() < 0.3
    even = np.column_stack([np.arange(8) * 30.0, np.zeros(8)])
    even[4, 1] = 1.0
    rows = (path_roughness(even) @ even)[:, 1]
    assert 2.5 < np.abs(rows).max() < 3.5 and np.abs(rows[[0, 4]]).max() < 1.5


def test_a_smooth_path_averages_out_the_clicks_where_the_photo_says_nothing():
    """A track's clicks (1 px noise) on an arc, and no edge seen anywhere: without the path
    prior the vertices stay at the clicks; with it the clicks' zig-zag is mostly gone."""
    rng = np.random.default_rng(4)
    k, r = 14, 300.0
    ang = np.linspace(0.0, 1.2, k)
    true = r * np.column_stack([np.cos(ang), np.sin(ang)])
    clicks = true + rng.normal(0.0, 1.0, true.shape)
    seg = np.repeat(np.arange(k - 1), 3)
    par = np.tile([0.25, 0.5, 0.75], k - 1)
    d = np.diff(clicks, axis=0)
    nrm = np.repeat(np.column_stack([-d[:, 1], d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None], 3, axis=0)
    off = np.full((len(seg), 2), np.nan)
    none = np.zeros_like(off, dtype=bool)
    inside = np.ones(len(seg), bool)

    def rms(v):
        return float(np.sqrt(np.mean((np.hypot(v[:, 0], v[:, 1]) - r) ** 2)))

    kept, _, _ = _fit_vertices(off, np.zeros_like(off), seg, par, nrm, k, 1.0, none, inside)
    smooth, _, _ = _fit_vertices(off, np.zeros_like(off), seg, par, nrm, k, 1.0, none, inside, path=clicks)
    assert np.allclose(kept, 0.0)
    assert rms(clicks + smooth) < 0.6 * rms(clicks), (rms(clicks), rms(clicks + smooth))
