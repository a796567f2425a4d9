"""Automatic curves without a code: the traced path through the rectified blade, for every cut."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from services.worker.synth.scene import synthesize
from services.worker.vision.annotate import improve_annotations
from services.worker.vision.autocurves import (
    BRIDGE_MAX_MM,
    BRIDGE_SNR,
    BRIDGE_WIN_MM,
    _best_end,
    _extend_to_ends,
    bridge_gaps,
    curve_band,
    division_departure,
    gradient_noise,
    trace_curves,
    wall_depth,
)
from services.worker.vision.confidence import LOW
from services.worker.vision.edges import homography, to_gray
from services.worker.vision.refine import blade_frame, corners_array, face_side, px_per_mm
from services.worker.vision.trace import CORRIDOR_PX, edge_search, ribbon, warding_lines
from shared.schemas.annotations import Annotations
from shared.schemas.blank import Cut
from tests.services.worker.reconstruct.conftest import seeded_blanks
from tests.services.worker.vision.scene import curve_deviation, render

BLANKS = seeded_blanks()
SIZE, PPM = (1200, 900), 13.5


def _traced_error_px(found: dict, scene, blank, ppm: float) -> dict:
    out = {}
    for name, (mm, _) in found.items():
        truth = np.interp(mm[:, 0], scene.x, scene.truth[name])
        out[name] = float(np.max(np.abs(mm[:, 1] - truth)) * ppm)
    return out


def test_warding_lines_are_the_breaks_of_the_profiles_top():
    assert warding_lines(BLANKS["KW1"]).tolist() == [0.5, 5.1, 5.4, 6.2, 6.5]
    assert len(warding_lines(BLANKS["DBL-A"])) == 0  # no profile: a plain face


def test_search_bands_follow_the_cut_type():
    kw1, dbl, trk = BLANKS["KW1"], BLANKS["DBL-A"], BLANKS["TRK-A"]
    lo, hi = curve_band(kw1, "upper")
    assert lo < min(kw1.bitting.depths) and hi > kw1.width  # deepest root .. full width
    up, low = curve_band(dbl, "upper"), curve_band(dbl, "lower")
    assert low[0] < 0 < low[1] < dbl.width / 2 < up[0] < dbl.width < up[1]  # each edge keeps its half
    a, b = curve_band(trk, "lower")
    assert 0 < a < b < trk.width and curve_band(trk, "upper") == (a, b)  # off the blade's edges


def test_a_tracks_ends_follow_its_bend_an_edge_cuts_its_straight_piece():
    # traced from 0.25 to 9.75 mm on a 0.04 mm raster; the ends carried on to 0 and 10
    x = np.arange(0.25, 9.75 + 1e-9, 0.04)
    bend = 2.0 + 0.3 * (x - 5.0) ** 2 / 25.0 * 4  # a groove still bending at the tip
    xs, ys, spread = _extend_to_ends(x, bend, 10.0, 0.5, smooth=True)
    assert xs[0] == 0.0 and xs[-1] == 10.0 and np.all(np.diff(xs) > 0)
    truth = 2.0 + 0.3 * (xs - 5.0) ** 2 / 25.0 * 4
    assert np.max(np.abs(ys - truth)) < 1e-6  # a parabola's own ends, exactly
    assert spread > 0.004  # the line would have missed by that much: the ends' own uncertainty
    flank = np.where(x < 5.0, 3.0, 3.0 + 1.5 * (x - 5.0))  # a root, then a straight flank
    xs, ys, spread = _extend_to_ends(x, flank, 10.0, 0.5, smooth=False)
    assert abs(ys[-1] - (3.0 + 1.5 * 5.0)) < 1e-6 and abs(ys[0] - 3.0) < 1e-6 and spread == 0.0


def _turning_tip_photo(ppm: float, seed: int = 5):
    """A photo of a groove edge that runs down at slope 0.6 and turns flat 0.2 mm before the tip
    (x = 10 mm), where the tip's edge crosses it: face 150 above, groove 60 below, table 20 past the tip."""
    pad = 40
    H = np.array([[ppm, 0.0, pad], [0.0, ppm, pad], [0.0, 0.0, 1.0]])
    yy, xx = np.mgrid[0:int(6 * ppm) + 2 * pad, 0:int(10 * ppm) + 2 * pad]
    xm, ym = (xx - pad) / ppm, (yy - pad) / ppm
    img = np.where(ym >= _turning(xm), 150.0, 60.0)
    img = np.where(xm > 10.0, 20.0, img).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), 1.0) + np.random.default_rng(seed).normal(0, 2.0, img.shape).astype(np.float32)
    return img, H


def _turning(x):
    # slope -0.6 up to 9.2 mm, then turning (slope -0.6 (1 - u)^2) to flat at 9.8 mm
    u = np.clip((x - 9.2) / 0.6, 0, 1)
    return 3.0 - 0.6 * (x - 9.2) * (x < 9.2) - 0.36 * (u - u ** 2 + u ** 3 / 3)


def test_a_tracks_carried_end_is_the_one_the_photos_edge_in_the_end_zone_supports():
    ppm = 18.0
    img, H = _turning_tip_photo(ppm)
    blank = BLANKS["TRK-A"]
    noise = gradient_noise(img, H, blank, ppm)
    xe = np.linspace(9.56, 10.0, 9)
    truth = _turning(xe)
    off = 3.0 / ppm
    # the edge decides: of carried ends 3 px off, on the edge, and 5 px off, the one on it
    assert _best_end(img, H, ppm, noise, 10.0, xe, [truth - off, truth, truth + 5 * off / 3]) == 1
    # another end as good as the default does not replace it
    assert _best_end(img, H, ppm, noise, 10.0, xe, [truth, truth + 0.2 / ppm, truth - off]) == 0
    # a trace to 0.44 mm of the tip carried on: the 1 mm parabola overshoots the turn, the photo picks better
    x = np.arange(0.44, 10.0 - 0.44 + 1e-9, 1 / ppm)
    y = _turning(x)
    xs, ys, spread = _extend_to_ends(x, y, 10.0, 0.88, smooth=True)
    xp, yp, spread_p = _extend_to_ends(x, y, 10.0, 0.88, smooth=True,
                                       pick=lambda at, xx, cands: _best_end(img, H, ppm, noise, at, xx, cands))
    tip = xs > 10.0 - 0.44
    assert np.allclose(xs, xp) and spread_p == spread  # the flag's spread stays the parabola's
    err, err_p = (np.max(np.abs(v[tip] - _turning(xs[tip]))) * ppm for v in (ys, yp))
    assert err > 2.0 and err_p < 0.5 * err


def _wave(x):
    return 4.0 + 0.8 * np.sin(x / 1.5)  # a smooth cutter path (radius of curvature >= 2.8 mm)


def test_a_tracks_path_is_carried_across_a_stretch_without_an_edge_by_the_cutter_path():
    x = np.arange(0.25, 15.75 + 1e-9, 0.04)
    truth = _wave(x)
    sup = np.full(len(x), 10.0)
    gap = (x > 6.0) & (x < 8.5)  # no edge in the photo: the path wandered 0.3 mm after noise
    sup[gap] = 1.0
    y = np.where(gap, truth - 0.3 * np.sin(np.pi * (x - 6.0) / 2.5), truth)
    xs, ys, done = bridge_gaps(x, y, sup)
    assert np.array_equal(xs, x)
    assert abs(done - 2.5) < 0.1
    assert np.max(np.abs(ys - truth)) < 0.01  # the cutter's own path, to a hundredth of a mm
    assert np.array_equal(ys[~gap], y[~gap])  # the supported path is not touched


def test_only_gaps_longer_than_noise_and_shorter_than_the_cutters_reach_are_bridged():
    x = np.arange(0.25, 15.75 + 1e-9, 0.04)
    y = _wave(x) + 0.05 * (np.arange(len(x)) % 2)  # a path with its own per-column jitter
    sup = np.full(len(x), 10.0)
    short = (x > 3.0) & (x < 3.0 + 0.5 * BRIDGE_WIN_MM)  # a weak column or two: an edge's noise
    sup[short] = 0.0
    long_ = (x > 6.0) & (x < 6.0 + BRIDGE_MAX_MM + 1.0)  # too long to know where the cutter went
    sup[long_] = 0.5 * BRIDGE_SNR
    xs, ys, done = bridge_gaps(x, y, sup)
    assert done == 0.0 and np.array_equal(ys, y)


def test_a_weak_end_of_a_tracks_path_is_dropped_for_the_ends_to_be_carried_on():
    x = np.arange(0.25, 15.75 + 1e-9, 0.04)
    y = _wave(x)
    sup = np.full(len(x), 10.0)
    sup[x > 15.2] = 0.0  # the face against a table of its own shade near the tip
    xs, ys, done = bridge_gaps(x, y, sup)
    # (within a column of where it starts: the support is averaged over BRIDGE_WIN_MM)
    assert 15.15 < xs[-1] < 15.25 and abs(done - 0.54) < 0.06 and np.array_equal(ys, y[: len(xs)])


@pytest.mark.parametrize("seed", [31, 32])
def test_a_track_is_traced_to_the_pixel_from_the_corners(seed):
    blank = BLANKS["TRK-A"]
    sc = render(blank, seed, size=SIZE, ppm=PPM)
    found = trace_curves(to_gray(sc.image), blank, sc.corners)
    assert set(found) == {"lower", "upper"}
    H = homography(blade_frame(blank), corners_array(sc.corners))
    err = _traced_error_px(found, sc, blank, px_per_mm(H, blank))
    assert max(err.values()) < 3.0, err
    for _, info in found.values():
        assert info["method"] == "trace" and info["confidence"] > 0.5, info
    lower, upper = found["lower"][0], found["upper"][0]
    assert np.all(np.interp(lower[:, 0], upper[:, 0], upper[:, 1]) >= lower[:, 1])  # never crossed
    assert lower[0, 0] == 0.0 and lower[-1, 0] == blank.length  # carried on to both ends


def test_an_uncoded_edge_is_traced_like_a_coded_one_is_decoded():
    coded = BLANKS["KW1"]
    blank = coded.model_copy(update={"bitting": None})
    sc = render(coded, 33, size=SIZE, ppm=PPM)
    found = trace_curves(to_gray(sc.image), blank, sc.corners)
    H = homography(blade_frame(blank), corners_array(sc.corners))
    err = _traced_error_px(found, sc, blank, px_per_mm(H, blank))
    assert err["upper"] < 3.0, err


def test_a_photo_without_the_key_gives_a_low_confidence():
    blank = BLANKS["TRK-A"]
    sc = render(blank, 35, size=SIZE, ppm=PPM)
    flat = np.full_like(sc.image, 128)
    found = trace_curves(to_gray(flat), blank, sc.corners)
    assert all(info["confidence"] < LOW for _, info in found.values())


@pytest.mark.parametrize("name,seed,tilt", [("TRK-C", 4201, 12.0), ("DBL-A", 4202, 20.0)])
def test_auto_curves_for_uncoded_blanks_are_accurate_or_flagged(name, seed, tilt):
    blank = BLANKS[name]
    syn = synthesize(blank, seed, (1600, 1200), tilt_deg=tilt)
    image = cv2.imdecode(np.frombuffer(syn.jpeg, np.uint8), cv2.IMREAD_COLOR)
    bare = Annotations(blank=name, corners=syn.annotations["corners"])
    better, rep = improve_annotations(image, bare, blank, auto_curves=True)
    assert set(rep["auto"]) == set(blank.cut.curves)
    assert all(a["method"] == "trace" and 0 <= a["confidence"] <= 1 for a in rep["auto"].values())
    json.dumps(rep)
    corners = better.corners.model_dump()
    x = np.asarray(syn.truth["x"])
    dev = max(curve_deviation(corners, np.array(getattr(better.curves, n)), blank, x, np.asarray(syn.truth[n]))
              for n in blank.cut.curves)
    assert dev <= 0.12 or rep["needs_review"], dev  # within the 1600x1200 bound, or a person looks


def test_a_double_edge_keeps_each_curve_on_its_own_edge():
    blank = BLANKS["DBL-A"]
    assert blank.cut is Cut.double_edge and blank.bitting is None
    syn = synthesize(blank, 4203, (1600, 1200), tilt_deg=5.0)
    image = cv2.imdecode(np.frombuffer(syn.jpeg, np.uint8), cv2.IMREAD_COLOR)
    found = trace_curves(to_gray(image), blank, syn.truth["corners_px"])
    assert np.all(found["lower"][0][:, 1] < blank.width / 2) and np.all(found["upper"][0][:, 1] > blank.width / 2)


def test_a_tilted_double_edge_is_found_on_its_face_not_on_its_walls_far_edge():
    # 17 degrees of tilt at 12 MP: the flanks facing the camera show their wall up to ~20 px
    # wide, its far edge against the table the strongest edge there (0.6 mm off the face), the
    # face's own edge faint against the wall. The far edge confirms a face edge; it does not
    # make one, so the curves land on the face (the corners as clicked, sigma 1 px).
    blank = BLANKS["DBL-A"]
    syn = synthesize(blank, 3000301, (4000, 3000), tilt_deg=17.0)
    image = cv2.imdecode(np.frombuffer(syn.jpeg, np.uint8), cv2.IMREAD_COLOR)
    better, rep = improve_annotations(image, Annotations(blank="DBL-A", corners=syn.annotations["corners"]),
                                      blank, auto_curves=True)
    corners = better.corners.model_dump()
    x = np.asarray(syn.truth["x"])
    dev = max(curve_deviation(corners, np.array(getattr(better.curves, n)), blank, x, np.asarray(syn.truth[n]))
              for n in blank.cut.curves)
    assert dev < 0.1, dev


def _fabricated_traces(monkeypatch, first_shift_px, bend_px: float = 0.0, blank: str = "DBL-A", shape_px=None):
    """trace_curves on a flat photo with _trace_all replaced: every curve a straight path of full
    support and margin, the first pass ``first_shift_px`` (C,) -> px away from it, the last
    1 mm before the tip's end zone bent by ``bend_px`` (a parabola), plus ``shape_px`` (C,) -> px
    (towards +y) if given."""
    from services.worker.vision import autocurves
    from services.worker.vision.trace import Trace

    blank = BLANKS[blank]
    corners = {"O": (100.0, 100.0), "P": (100.0 + 20 * blank.length, 100.0),
               "R": (100.0 + 20 * blank.length, 100.0 + 20 * blank.width), "Q": (100.0, 100.0 + 20 * blank.width)}

    def fake(gray, H, ppm, blank, x_range, split, bgr=None):
        x = np.arange(x_range[0], x_range[1], 1.0 / ppm)
        out = {}
        for n in blank.cut.curves:
            y = np.full(len(x), 0.7 * blank.width if n == "upper" else 0.3 * blank.width)
            y = y + bend_px / ppm * np.clip((x - (x[-1] - 1.0)) / 1.0, 0, None) ** 2
            if shape_px is not None:
                y = y + shape_px(x) / ppm
            t = Trace(x, y, np.full(len(x), 10.0), np.full(len(x), 20.0), 1.0, 10.0 * len(x),
                      inner=np.zeros(len(x), bool))
            t.first_pass = y + first_shift_px(x) / ppm
            out[n] = t
        return out

    monkeypatch.setattr(autocurves, "_trace_all", fake)
    return trace_curves(np.zeros((900, 1400), np.float32), blank, corners)


def test_two_passes_apart_over_a_stretch_put_a_curve_below_the_review_threshold(monkeypatch):
    agree = _fabricated_traces(monkeypatch, lambda x: np.full(len(x), 0.5))
    assert all(meta["confidence"] >= LOW and meta["passes_apart_mm"] == 0 for _, meta in agree.values())
    # 1.5 px apart over 0.5 mm: where the path lies rests on the walls' model there
    apart = _fabricated_traces(monkeypatch, lambda x: np.where(np.abs(x - 10.0) < 0.25, 1.5, 0.0))
    assert all(meta["confidence"] < LOW and meta["passes_apart_mm"] >= 0.45 for _, meta in apart.values())
    # a lone column apart is noise, not a stretch
    lone = _fabricated_traces(monkeypatch, lambda x: np.where(np.abs(x - 10.0) < 0.03, 3.0, 0.0))
    assert all(meta["confidence"] >= LOW for _, meta in lone.values())


def test_ends_the_photo_cannot_pin_to_3_5_px_score_below_the_review_threshold(monkeypatch):
    # a track's ends follow the parabola; where it parts from the line by 3.3 px or more, they are unsure
    gentle = _fabricated_traces(monkeypatch, lambda x: np.zeros(len(x)), bend_px=4.0, blank="TRK-A")
    assert all(meta["end_spread_px"] < 2.0 and meta["confidence"] >= LOW for _, meta in gentle.values())
    bent = _fabricated_traces(monkeypatch, lambda x: np.zeros(len(x)), bend_px=9.0, blank="TRK-A")  # ~3.8 px
    assert all(3.4 < meta["end_spread_px"] < 4.2 and meta["confidence"] < LOW for _, meta in bent.values())


def test_a_path_following_the_floors_end_at_a_division_scores_below_the_review_threshold(monkeypatch):
    x = np.arange(20.0, 32.0, 0.025)
    # a cutter path across it (radius of curvature down to 2.8 mm): the fit is within 0.5 px at 45 px/mm
    assert division_departure(x, _wave(x), 26.0) < 0.01
    bump = np.where(np.abs(x - 26.15) <= 0.15, 0.2, 0.0)
    assert abs(division_departure(x, _wave(x) + bump, 26.0) - 0.2) < 0.02
    assert division_departure(x, _wave(x) + bump, 20.2) == 0.0  # no path on one side to fit

    def notch(at):  # 4 px towards +y over 0.3 mm (the lower curve: into its face; the upper: outwards)
        return lambda x: np.where(np.abs(x - at) <= 0.15, 4.0, 0.0)

    smooth = _fabricated_traces(monkeypatch, lambda x: np.zeros(len(x)), blank="TRK-B",
                                shape_px=lambda x: 3.0 * np.sin(x / 1.5))
    assert all(meta["division_px"] < 0.5 and meta["confidence"] >= LOW for _, meta in smooth.values())
    at_division = _fabricated_traces(monkeypatch, lambda x: np.zeros(len(x)), blank="TRK-B", shape_px=notch(26.15))
    assert all(3.5 < meta["division_px"] < 4.5 and meta["confidence"] < LOW for _, meta in at_division.values())
    elsewhere = _fabricated_traces(monkeypatch, lambda x: np.zeros(len(x)), blank="TRK-B", shape_px=notch(15.0))
    assert all(meta["division_px"] == 0.0 for _, meta in elsewhere.values())


def _narrow_wall_photo(blank, ppm: float, wall_px: float, seed: int = 3):
    """A sharp photo of a track's upper curve y = 5 + 0.25 sin(x / 2) mm over a visible wall
    ``wall_px`` wide (face 150 above, wall 100, groove floor 50), blurred by 1 px, with noise."""
    pad = 60
    H = np.array([[ppm, 0.0, pad], [0.0, ppm, pad], [0.0, 0.0, 1.0]])
    yy, xx = np.mgrid[0:int(blank.width * ppm) + 2 * pad, 0:int(blank.length * ppm) + 2 * pad]
    xm, ym = (xx - pad) / ppm, (yy - pad) / ppm
    edge = 5.0 + 0.25 * np.sin(xm / 2)
    img = np.where(ym >= edge, 150.0, np.where(ym >= edge - wall_px / ppm, 100.0, 50.0)).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), 1.0) + np.random.default_rng(seed).normal(0, 2.0, img.shape).astype(np.float32)
    return img, H


def test_a_ribbon_along_a_path_measures_the_blade_frames_gradient():
    blank = BLANKS["TRK-A"]
    img, H = _narrow_wall_photo(blank, 45.0, 0.0)
    x = np.arange(2.0, 20.0, 1 / 45.0)
    centre = 5.0 + 0.25 * np.sin(x / 2) + 1.0 / 45.0  # a pixel off the edge
    ras = ribbon(img, H, 45.0, x, centre, (-8 / 45.0, 8 / 45.0), 2.0)
    slope = 0.125 * np.cos(x / 2)
    a = np.abs(ras.gy - slope[:, None] * ras.gx)  # across the edge
    peak = ras.y[np.argmax(a, axis=1)] * 45.0
    assert np.median(np.abs(peak + 1.0)) <= 0.5  # the edge where it is, in the ribbon's rows
    c = np.arange(len(x)), np.argmax(a, axis=1)
    # the blade frame's gradient is normal to the edge, gx = -slope gy (the ribbon's own derivative
    # along its sheared columns is about 0 here: it follows the edge)
    gx, gys = ras.gx[c], ras.gy[c] * slope
    assert abs(np.sum(gx * gys) / np.sum(gys * gys) + 1.0) < 0.15


def test_a_sharp_photos_path_is_placed_again_on_the_face_edge_not_a_narrow_walls_far_edge():
    """A wall 4 px wide under a track's upper curve: on the halved raster its two alike edges
    (face | wall, wall | floor) blur into one crest between them. Along that path, at full
    resolution, the search takes the face edge, the inner of the two."""
    blank, ppm = BLANKS["TRK-A"], 45.0
    img, H = _narrow_wall_photo(blank, ppm, 4.0)
    x = np.arange(1.0, blank.length - 1.0, 0.05)
    true = 5.0 + 0.25 * np.sin(x / 2)
    for off_px in (-2.0, -4.0, 1.0):  # between the edges, on the far edge, just inside the face
        es = edge_search(img, H, ppm, blank, curve_band(blank, "upper"), face_side(blank, "upper"),
                         wall_depth(blank), (1.0, blank.length - 1.0), near=(x, true + off_px / ppm))
        y = es.solve_near(np.ones(len(es.raster.x)))
        err = (y - np.interp(es.raster.x, x, true)) * ppm
        assert np.max(np.abs(err)) < 1.5 and np.median(np.abs(err)) < 0.35, off_px  # the far edge is 4 px out
        assert np.max(np.abs(y - np.interp(es.raster.x, x, true + off_px / ppm))) * ppm <= CORRIDOR_PX + 1e-6


def test_a_tracks_second_pass_takes_the_inner_of_a_walls_two_alike_edges_at_2_mp():
    """A 2 MP photo is traced at its own resolution, without a ribbon: a groove wall 4 px wide
    under a track's upper curve shows two alike edges (face | wall, wall | floor). With the inner
    rule the second pass takes the face's, the inner one; without it, it may settle on the far one."""
    blank, ppm = BLANKS["TRK-A"], 18.0
    img, H = _narrow_wall_photo(blank, ppm, 4.0)
    errs = {}
    for rule in (False, True):
        es = edge_search(img, H, ppm, blank, curve_band(blank, "upper"), face_side(blank, "upper"),
                         wall_depth(blank), (1.0, blank.length - 1.0), inner_rule=rule)
        first = es.solve(1.0)
        second = es.at_slope(first.y).solve(1.0)
        errs[rule] = (second.y - (5.0 + 0.25 * np.sin(es.raster.x / 2))) * ppm
    assert np.max(np.abs(errs[True])) < 1.5 and np.median(np.abs(errs[True])) < 0.5
    assert np.median(errs[False]) < -2.0  # the far edge, 4 px out (below the upper curve)
