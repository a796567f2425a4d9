"""Refinement of clicks on photos rendered by ``scene.py`` (exact truth, sigma = 1 px clicks)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from services.worker.vision.edges import apply_h, find_edges, fit_line, homography, intersect
from services.worker.vision.refine import _one_edge, blade_frame, refine_corners, refine_curve
from shared.schemas.blank import BlankSpec
from tests.services.worker.vision.scene import curve_deviation, render

SEED = Path(__file__).resolve().parents[4] / "shared" / "seed" / "blanks.json"
BLANKS = {b["name"]: BlankSpec.model_validate(b) for b in json.loads(SEED.read_text())}
SIZE, PPM = (1200, 900), 13.5


def corner_error(corners: dict, truth: dict) -> float:
    return max(float(np.hypot(*(np.asarray(corners[k]) - np.asarray(truth[k])))) for k in truth)


def test_subpixel_edge_on_a_blurred_step():
    """A straight blurred step at a known sub-pixel position is found to a few hundredths of a px."""
    img = np.zeros((60, 80), np.float32)
    xx = np.arange(80)[None, :].repeat(60, 0).astype(float)
    edge = 40.37
    img[:] = 50 + 150 / (1 + np.exp(-(xx - edge) / 0.8))  # smooth step, edge at 40.37 px
    H = np.eye(3)
    base = np.column_stack([np.full(20, 38.0), np.linspace(10, 50, 20)])
    nrm = np.tile([1.0, 0.0], (20, 1))
    hits = find_edges(img, H, base, nrm, 6.0, 0.5)
    off, _ = hits.best()
    np.testing.assert_allclose(38.0 + off, edge, atol=0.03)


def test_face_edge_beside_a_shadow_band_is_kept():
    """A 2 px dark band (a contact shadow, a narrow wall) between a face and a table about as
    bright: over 3 px both its edges look like a ridge, so a plain search finds no edge at all.
    Told which side the face is on, the search keeps the band's edge on the face's side (the
    face edge) and drops the other (the band's far side)."""
    xx = np.arange(80)[None, :].repeat(60, 0).astype(float)
    lo_x, hi_x = 40.3, 42.3
    dark = 1 / (1 + np.exp(-(xx - lo_x) / 0.6)) - 1 / (1 + np.exp(-(xx - hi_x) / 0.6))
    img = (150 - 90 * dark).astype(np.float32)
    base = np.column_stack([np.full(20, 41.0), np.linspace(10, 50, 20)])
    nrm = np.tile([1.0, 0.0], (20, 1))
    assert not np.isfinite(find_edges(img, np.eye(3), base, nrm, 6.0, 0.5).offset).any()
    for face, edge in ((-1.0, lo_x), (+1.0, hi_x)):  # the face at -x: the band lies outside it at +x
        hits = find_edges(img, np.eye(3), base, nrm, 6.0, 0.5, band=(face, 3.5))
        found = 41.0 + hits.offset[np.isfinite(hits.offset)]
        assert len(found) == 20 and np.all(np.abs(found - edge) < 0.4)  # the band's other edge, 2 px off, pulls a little


def test_line_fit_ignores_clutter_points():
    rng = np.random.default_rng(1)
    t = np.linspace(0, 300, 150)
    pts = np.column_stack([t, 0.2 * t + 10 + rng.normal(0, 0.15, t.size)])
    clutter = rng.uniform([0, -50], [300, 100], (60, 2))
    allp = np.vstack([pts, clutter])
    pid = np.concatenate([np.arange(150), np.arange(60)])  # clutter shares profiles
    fit = fit_line(allp, np.ones(len(allp)), pid, tol=1.0, rng=rng)
    a, b, c = fit.abc
    assert abs(-a / b - 0.2) < 0.003 and abs(-c / b - 10) < 0.2
    assert intersect(fit.abc, np.array([1.0, 0.0, -100.0])) is not None


@pytest.mark.parametrize("name,seed", [("KW1", 3), ("TRK-A", 4), ("SC1", 5)])
def test_corners_land_far_closer_than_the_clicks(name, seed):
    blank = BLANKS[name]
    sc = render(blank, seed, size=SIZE, ppm=PPM)
    cr = refine_corners(sc.image, blank, sc.clicked_corners)
    assert all(cr.refined.values())
    assert corner_error(cr.corners, sc.corners) < 0.35
    assert corner_error(cr.corners, sc.corners) < 0.5 * corner_error(sc.clicked_corners, sc.corners)
    assert all(0 < s < 0.5 for s in cr.sigma_px.values())


@pytest.mark.parametrize("name,seed", [("KW1", 3), ("TRK-A", 4)])
def test_curves_snap_to_the_edge(name, seed):
    blank = BLANKS[name]
    sc = render(blank, seed, size=SIZE, ppm=PPM)
    cr = refine_corners(sc.image, blank, sc.clicked_corners)
    for cname, clicks in sc.clicks.items():
        raw = curve_deviation(sc.clicked_corners, clicks, blank, sc.x, sc.truth[cname])
        rc = refine_curve(sc.image, blank, cr.corners, cname, clicks)
        ref = curve_deviation(cr.corners, rc.points_px, blank, sc.x, sc.truth[cname])
        assert rc.refined_fraction > 0.9
        assert ref < 0.8 * raw, (cname, raw, ref)
        assert ref < 0.15


def test_no_edge_keeps_the_clicks_and_says_so():
    """On a blank photo nothing can be snapped: corners and curves stay the clicks, all weak."""
    blank = BLANKS["KW1"]
    sc = render(blank, 3, size=SIZE, ppm=PPM)
    flat = np.full_like(sc.image, 128)
    cr = refine_corners(flat, blank, sc.clicked_corners)
    assert not any(cr.refined.values())
    assert cr.corners == cr.clicked
    rc = refine_curve(flat, blank, sc.clicked_corners, "upper", sc.clicks["upper"])
    assert rc.weak.all() and rc.refined_fraction == 0.0
    assert rc.weak_spans_mm
    # the kept points lie on the clicked polyline
    H = homography(blade_frame(blank), np.array([sc.clicked_corners[n] for n in "OPRQ"]))
    mm = apply_h(np.linalg.inv(H), rc.points_px)
    clicks_mm = apply_h(np.linalg.inv(H), sc.clicks["upper"])
    clicks_mm = clicks_mm[np.argsort(clicks_mm[:, 0])]
    np.testing.assert_allclose(mm[:, 1], np.interp(mm[:, 0], clicks_mm[:, 0], clicks_mm[:, 1]), atol=1e-6)


def test_glare_does_not_pull_the_curve():
    """Under a clipped highlight on the blade's middle third the snapped curve stays on the edge
    (or keeps the clicks): it is never pulled further off than the clicks were."""
    blank = BLANKS["TRK-A"]
    sc = render(blank, 6, size=SIZE, ppm=PPM, glare=True)
    cr = refine_corners(sc.image, blank, sc.clicked_corners)
    middle = (sc.x > 0.25 * blank.length) & (sc.x < 0.75 * blank.length)
    for cname, clicks in sc.clicks.items():
        raw = curve_deviation(sc.clicked_corners, clicks, blank, sc.x[middle], sc.truth[cname][middle])
        rc = refine_curve(sc.image, blank, cr.corners, cname, clicks)
        ref = curve_deviation(cr.corners, rc.points_px, blank, sc.x[middle], sc.truth[cname][middle])
        assert ref <= raw + 0.01, (cname, raw, ref)


def test_line_ransac_scores_every_hypothesis_at_once_like_one_at_a_time():
    """The vectorised RANSAC picks the pair the one-hypothesis-per-iteration loop would pick."""
    from services.worker.vision.edges import _one_per_profile, _ransac

    def one_at_a_time(pts, w, pid, tol, pairs):  # noqa: ANN001, ANN202
        best, best_score = None, -1.0
        for i, j in pairs:
            d = pts[j] - pts[i]
            L = np.hypot(*d)
            if pid[i] == pid[j] or L < 1e-6:
                continue
            nrm = np.array([-d[1], d[0]]) / L
            dist = np.abs((pts - pts[i]) @ nrm)
            sel = _one_per_profile(np.where(dist < tol, dist, np.inf), pid, tol)
            score = float((w[sel] * (1.0 - (dist[sel] / tol) ** 2)).sum())
            if score > best_score:
                best_score, best = score, (nrm, -nrm @ pts[i])
        return best

    rng = np.random.default_rng(7)
    for trial in range(60):
        per = int(rng.integers(1, 4))
        pid = np.repeat(np.arange(int(rng.integers(4, 120))), per)
        if trial % 2:
            rng.shuffle(pid)
        t = np.linspace(0, 300, len(pid))
        pts = np.column_stack([t, 0.2 * t]) + rng.normal(0, 0.3, (len(pid), 2))
        wild = rng.random(len(pid)) < 0.3
        pts[wild] += rng.normal(0, 15, (int(wild.sum()), 2))
        pts[1::7] = pts[::7][: len(pts[1::7])]  # coincident points: ties within a profile, empty pairs
        w = rng.random(len(pid)) + 0.1
        pairs = rng.integers(0, len(pid), (150, 2))
        want, got = one_at_a_time(pts, w, pid, 1.0, pairs), _ransac(pts, w, pid, 1.0, pairs)
        assert (want is None) == (got is None)
        if want is not None:  # the same line (a pair drawn both ways ties: its normal's sign may differ)
            sign = np.sign(got[0] @ want[0])
            np.testing.assert_allclose(sign * got[0], want[0], atol=1e-9)
            assert abs(sign * got[1] - want[1]) < 1e-6


def _line_through(p, q, support, rms, ok, loose):
    """A LineFit through photo points ``p`` and ``q`` whose inliers span ``support`` (two points
    on the line, px)."""
    from services.worker.vision.edges import LineFit

    p, q = np.asarray(p, float), np.asarray(q, float)
    d = (q - p) / np.hypot(*(q - p))
    n = np.array([-d[1], d[0]])
    a, b = np.asarray(support[0], float), np.asarray(support[1], float)
    return LineFit(abc=np.array([n[0], n[1], -n @ p]), inliers=90, candidates=100, rms=rms,
                   spread=float(np.hypot(*(b - a))), ok=ok, loose=loose, centre=(a + b) / 2)


@pytest.mark.parametrize("reach", ["within", "beyond"])
def test_corner_from_a_loose_line_only_within_its_support(monkeypatch, reach):
    """A corner with one trusted line lies where a loose but consistent line crosses it (not at
    the click's place along the trusted line), but only where the loose line has data: carried
    past its support its slope error grows, and the click's place along the line stands."""
    import services.worker.vision.refine as refine

    blank = BLANKS["KW1"]
    truth = {"O": (100.0, 300.0), "P": (900.0, 300.0), "R": (900.0, 60.0), "Q": (100.0, 60.0)}
    clicks = {**truth, "R": (900.0, 62.0)}  # R clicked 2 px off along the tip line
    near_r = [(700.0, 60.0), (880.0, 60.0)] if reach == "within" else [(100.0, 60.0), (250.0, 60.0)]
    fits = {
        "lower": _line_through(truth["O"], truth["P"], [truth["O"], truth["P"]], 0.1, True, True),
        "tip": _line_through(truth["P"], truth["R"], [truth["P"], truth["R"]], 0.1, True, True),
        "shoulder": _line_through(truth["O"], truth["Q"], [truth["O"], truth["Q"]], 0.1, True, True),
        "upper": _line_through(truth["Q"], truth["R"], near_r, 0.45, False, True),
    }
    monkeypatch.setattr(refine, "trace_line", lambda gray, H, blank, name, *a, **k: (fits[name], 1.0))
    cr = refine.refine_corners(np.zeros((400, 1000), np.float32), blank, clicks)
    if reach == "within":
        assert cr.mode["R"] == "loose" and np.hypot(*np.subtract(cr.corners["R"], truth["R"])) < 1e-6
        assert cr.sigma_px["R"] == pytest.approx(0.45)  # the loose line's scatter, not rms / sqrt(n)
    else:
        assert cr.mode["R"] == "projected" and cr.corners["R"] == pytest.approx(clicks["R"])
    # Q (the shoulder trusted, the upper edge loose) is the loose intersection only in the
    # layout whose support (next to the shoulder) reaches it
    assert cr.mode["Q"] == ("loose" if reach == "beyond" else "projected")


def test_a_bitted_edge_is_traced_only_along_its_uncut_runs():
    """The upper edge of an edge-cut key is a line only where the clicked curve runs along it: by
    the shoulder and the tip, not in the cuts nor on the short crest between two cuts."""
    from services.worker.vision.refine import _uncut_runs

    blank = BLANKS["KW1"]
    L, w, ppm = blank.length, blank.width, 20.0
    H = np.diag([ppm, -ppm, 1.0])
    H[1, 2] = 400.0
    x = np.array([0.0, 3.0, 3.6, 5.0, 6.4, 6.8, 7.2, 8.6, 10.0, 10.6, 20.0, L])
    y = np.array([w, w, w - 1.0, w - 1.0, w, w, w - 1.2, w - 1.2, w - 1.2, w, w, w])
    y = y + 0.8 / ppm * (-1.0) ** np.arange(len(y))  # clicks a little off, either way
    curves = {"upper": apply_h(H, np.column_stack([x, y]))}
    runs = _uncut_runs(blank, H, curves, "upper", ppm)
    assert len(runs) == 2
    (a0, b0), (a1, b1) = runs
    assert a0 == 0.0 and 3.0 <= b0 < 3.6 and 10.0 < a1 <= 10.6 and b1 > L - 0.1
    assert _uncut_runs(blank, H, curves, "lower", ppm) is None  # the lower edge is not bitted
    assert _uncut_runs(BLANKS["TRK-A"], H, {"upper": curves["upper"], "lower": curves["upper"]}, "upper", ppm) is None
    assert _uncut_runs(blank, H, None, "upper", ppm) is None


def test_a_short_uncut_run_gives_a_loose_line_but_not_a_trusted_one():
    """An edge cut's upper edge uncut only over its first 4 mm: traced on that run alone, its
    line is good within the run (loose: it may place the shoulder's corner there) but too short
    to be trusted as the edge of the whole blade (it would be carried to the tip's corner)."""
    import cv2

    from services.worker.vision.refine import trace_line

    blank = BLANKS["KW1"]
    L, w, ppm = blank.length, blank.width, 20.0
    H = np.array([[ppm, 0.0, 60.0], [0.0, -ppm, 300.0], [0.0, 0.0, 1.0]])
    yy, xx = np.mgrid[0:400, 0:int(L * ppm) + 120].astype(float)
    x, y = (xx - 60.0) / ppm, (300.0 - yy) / ppm
    top = np.where(x <= 4.0, w, w - 2.0)  # beyond 4 mm a deep cut, outside the search
    face = (x >= 0) & (x <= L) & (y >= 0) & (y <= top)
    img = cv2.GaussianBlur(np.where(face, 180.0, 60.0).astype(np.float32), (0, 0), 1.0)
    img += np.random.default_rng(0).normal(0, 2.0, img.shape).astype(np.float32)
    rng = np.random.default_rng(0)
    fit, _ = trace_line(img, H, blank, "upper", ppm, 6.0, rng, runs=[(0.0, 4.0)])
    assert fit is not None and fit.loose and not fit.ok
    edge_px = np.ceil(300.0 - w * ppm) - 0.5  # between the last table row and the first face row
    assert abs(fit.abc @ np.array([60.0 + 2.0 * ppm, edge_px, 1.0])) < 0.1  # on the edge


def test_a_tip_seen_only_next_to_its_corner_is_still_a_line():
    """The face reaches the tip only over its first 1.3 mm above the lower edge (beyond, a cut
    that the table shows through): the tip is searched up to 0.15 mm from the lower edge, so that
    short clean stretch still gives a trusted line on the tip, supported over the whole stretch
    (from a tenth of the width only its last 0.45 mm would be searched)."""
    import cv2

    from services.worker.vision.refine import line_profiles, trace_line

    blank = BLANKS["KW1"]
    L, w, ppm = blank.length, blank.width, 40.0
    H = np.array([[ppm, 0.0, 60.0], [0.0, -ppm, 400.0], [0.0, 0.0, 1.0]])
    yy, xx = np.mgrid[0:460, 0:int(L * ppm) + 120].astype(float)
    x, y = (xx - 60.0) / ppm, (400.0 - yy) / ppm
    face = (x >= 0) & (x <= L) & (y >= 0) & (y <= w)
    table = np.where((x > L) & (y > 1.3), 180.0, 60.0)  # beyond the cut the tip has no contrast
    img = cv2.GaussianBlur(np.where(face, 180.0, table).astype(np.float32), (0, 0), 1.0)
    img += np.random.default_rng(0).normal(0, 2.0, img.shape).astype(np.float32)
    fit, _ = trace_line(img, H, blank, "tip", ppm, 6.0, np.random.default_rng(0), tip_face=[(0.0, 1.3)])
    assert fit is not None and fit.ok
    assert fit.spread >= 0.9 * ppm  # its support runs from next to the corner (0.85 mm from a tenth of the width)
    edge_px = np.floor(60.0 + L * ppm) + 0.5  # between the last face column and the first table column
    assert abs(fit.abc @ np.array([edge_px, 400.0 - 0.5 * ppm, 1.0])) < 0.2  # on the tip
    # without the clicked curves (automatic corners and curves: a double edge's bitting may end at
    # the tip's ends) or the photo's scale, the tip keeps a tenth of the width clear
    for base, _, _ in (line_profiles(blank, "tip", 0.1), line_profiles(blank, "tip", 0.1, None, ppm)):
        assert base[0, 1] >= 0.1 * w - 1e-9 and base[-1, 1] <= 0.9 * w


def _two_runs(gap_px: float, n_far: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One candidate per profile (every 2 px along x): a long run on the face edge (y = 0) and a
    short run ``gap_px`` outside it (y = gap_px) 6 mm further on, both with 0.15 px noise."""
    x = np.r_[np.arange(0.0, 160.0, 2.0), np.arange(500.0, 500.0 + 2 * n_far, 2.0)]
    y = np.r_[np.zeros(80), np.full(n_far, gap_px)] + rng.normal(0.0, 0.15, len(x))
    return np.column_stack([x, y]), np.ones(len(x))


def test_a_line_through_two_edges_keeps_its_strongest_run():
    """A face edge clear over one stretch and an edge 2.5 px outside it over another: one line
    fits both within the inlier band but is tilted; refitted, it follows the stronger run."""
    rng = np.random.default_rng(3)
    px, w = _two_runs(2.5, 20, rng)
    fit = fit_line(px, w, np.arange(len(px)), tol=1.0, rng=rng)
    a, b, c = fit.abc
    assert abs(-(a * 540 + c) / b) > 1.5  # the joint line is pulled out at the far run
    one = _one_edge(fit, px, w)
    a, b, c = one.abc
    assert abs(-(a * 540 + c) / b) < 0.3 and one.inliers == 80
    assert one.candidates == fit.candidates


def test_collinear_runs_keep_the_joint_line():
    """Runs of one straight edge separated by a gap (a groove's opening, a glint) agree: the line
    through all of them is kept as it was."""
    rng = np.random.default_rng(4)
    px, w = _two_runs(0.0, 20, rng)
    fit = fit_line(px, w, np.arange(len(px)), tol=1.0, rng=rng)
    assert _one_edge(fit, px, w) is fit
