"""Automatic corners: a proposal is within 3 px of the truth or flagged; a plain key is found."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from services.worker.synth.scene import synthesize
from services.worker.vision import autocorners as ac
from services.worker.vision import bladefind
from services.worker.vision.annotate import improve_annotations
from services.worker.vision.autocorners import find_corners
from services.worker.vision.confidence import LOW
from shared.schemas.annotations import Annotations
from tests.services.worker.reconstruct.conftest import seeded_blanks
from tests.services.worker.vision.scene import render


def _photo(name: str, seed: int, tilt: float):
    blank = seeded_blanks()[name]
    syn = synthesize(blank, seed, (1600, 1200), tilt_deg=tilt)
    return blank, syn, cv2.imdecode(np.frombuffer(syn.jpeg, np.uint8), cv2.IMREAD_COLOR)


def _worst(corners: dict, truth: dict) -> float:
    return max(float(np.hypot(*(np.asarray(corners[k]) - np.asarray(truth[k])))) for k in "OPRQ")


@pytest.mark.parametrize("name,seed,tilt", [("KW1", 4101, 0.0), ("SC1", 4102, 20.0)])
def test_a_proposal_is_accurate_or_flagged(name, seed, tilt):
    blank, syn, image = _photo(name, seed, tilt)
    found = find_corners(image, blank)
    err = _worst(found.corners, syn.truth["corners_px"])
    assert set(found.corners) == {"O", "P", "R", "Q"}
    assert all(0.0 <= c <= 1.0 for c in found.confidence.values())
    assert err <= 3.0 or min(found.confidence.values()) < LOW, (err, found.confidence)


@pytest.mark.parametrize("name,seed", [("KW1", 3), ("TRK-A", 4)])
def test_a_plain_flat_key_is_found_to_a_pixel(name, seed):
    """A flat key (no walls, no shadow) on clutter: found, snapped to its edges, trusted."""
    blank = seeded_blanks()[name]
    sc = render(blank, seed)
    # the test renderer draws the blade frame y-up straight onto y-down pixels, a mirror image
    # of what a camera above the key sees; mirror it back
    image = np.ascontiguousarray(sc.image[:, ::-1])
    w = image.shape[1]
    truth = {k: (w - 1 - x, y) for k, (x, y) in sc.corners.items()}
    found = find_corners(image, blank)
    assert _worst(found.corners, truth) <= 1.0
    assert min(found.confidence.values()) >= LOW


def test_the_fine_stages_run_from_any_outline():
    """``fine_corners`` takes any outline (full-photo px): from one a few px off each corner it
    lands on the flat key's corners; without the refinement it stops at the silhouette."""
    blank = seeded_blanks()["KW1"]
    sc = render(blank, 3)
    image = np.ascontiguousarray(sc.image[:, ::-1])
    w = image.shape[1]
    truth = {k: (w - 1 - x, y) for k, (x, y) in sc.corners.items()}
    true = np.array([truth[k] for k in ac.CORNER_NAMES], float)
    off = true + np.array([[3.0, -2.0], [-2.5, 2.0], [2.0, 3.0], [-3.0, -2.5]])
    got = ac.fine_corners(image, blank, off)
    assert set(got.corners) == set(ac.CORNER_NAMES) == set(got.modes) == set(got.sigma_px)
    assert _worst(got.corners, truth) <= 1.0
    coarse = ac.fine_corners(image, blank, off, refine=False)
    assert coarse.corners == coarse.coarse == got.coarse
    assert set(coarse.modes.values()) == {"coarse"}


def test_every_outline_turns_as_a_camera_above_the_key_sees_it():
    blank = seeded_blanks()["KW1"]
    image = np.ascontiguousarray(render(blank, 3).image[:, ::-1])
    small, _ = bladefind.reduce(image)
    hyps = bladefind.search(small, blank, top=20)
    assert hyps
    for h in hyps:  # O -> P -> R -> Q anticlockwise as drawn y-up: negative cross product on y-down pixels
        d, e = h.quad[1] - h.quad[0], h.quad[3] - h.quad[0]
        assert d[0] * e[1] - d[1] * e[0] < 0


def test_the_strongest_straight_lines_are_the_candidates():
    img = np.full((300, 400), 100, np.float32)
    cv2.rectangle(img, (60, 100), (340, 160), 200, -1)  # a long bright strip: two long edges
    lines = bladefind.candidate_lines(img, max_lines=4)
    assert len(lines) >= 2
    ys = sorted(float(p[1] + (200 - p[0]) * u[1] / u[0]) for p, u in lines[:2] if abs(u[0]) > 0.9)
    assert len(ys) == 2 and abs(ys[0] - 100) < 2 and abs(ys[1] - 160) < 2


def test_a_photo_without_straight_edges_is_refused():
    flat = np.full((600, 800, 3), 128, np.uint8)
    with pytest.raises(ValueError, match="straight edge"):
        find_corners(flat, seeded_blanks()["KW1"])


def test_auto_all_from_the_blank_alone_reports_corners_and_review():
    blank, syn, image = _photo("KW1", 4103, 10.0)
    ann = Annotations(blank="KW1")
    better, rep = improve_annotations(image, ann, blank, auto_corners=True)
    assert rep["auto_corners"]["corners"].keys() == {"O", "P", "R", "Q"}
    assert better.corners is not None and better.curves is not None and better.curves.upper
    low = min(rep["auto_corners"]["confidence"].values())
    assert rep["needs_review"] or low >= LOW
    json.dumps(rep)  # JSON-ready


def test_auto_all_serves_a_track_blank_too():
    blank, _, image = _photo("TRK-A", 4104, 0.0)
    better, rep = improve_annotations(image, Annotations(blank="TRK-A"), blank, auto_corners=True)
    assert rep["auto_corners"]["corners"].keys() == {"O", "P", "R", "Q"}
    assert set(rep["auto"]) == {"lower", "upper"} and better.curves.lower and better.curves.upper
    assert isinstance(rep["needs_review"], bool)
    json.dumps(rep)


def test_a_strip_read_from_its_other_end_or_side_is_the_strip_built_that_way():
    # the search reuses one resampled strip for both tip directions and both sides of its line
    rng = np.random.default_rng(3)
    small = cv2.GaussianBlur(rng.uniform(0, 255, (120, 160, 3)).astype(np.float32), (0, 0), 2.0)
    gray = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
    p0, u = np.array([80.0, 60.0]), np.array([1.0, 0.0])
    n = np.array([0.0, 1.0])
    st = bladefind._Strip(small, gray, p0, u, n, 20, 8.0)
    end = bladefind._flip(st)  # the same columns, counted from the other end
    views = {"end": (end, bladefind._Strip(small, gray, p0, -u, n, 20, 8.0, extent=(end.amin, end.amin + st.A))),
             "side": (bladefind._other_side(st), bladefind._Strip(small, gray, p0, u, -n, 20, 8.0))}
    a0, a1 = np.array([10.0, 40.0, 3.0]), np.array([50.0, 90.0, 150.0])
    b0, b1 = np.array([-12.0, 0.0, 4.0]), np.array([-2.0, 9.0, 18.0])
    for name, (view, built) in views.items():
        assert view.A == built.A, name
        np.testing.assert_allclose(view.box_colour(a0, a1, b0, b1), built.box_colour(a0, a1, b0, b1), atol=0.05, err_msg=name)
        np.testing.assert_allclose(view.col_mean(a0, b0, b1), built.col_mean(a0, b0, b1), atol=0.02, err_msg=name)
        np.testing.assert_allclose(view.row_mean(view.cbw, b0, a0, a1), built.row_mean(built.cbw, b0, a0, a1), atol=0.02,
                                   err_msg=name)
        np.testing.assert_allclose(view.line(), built.line(), atol=0.05, err_msg=name)
        np.testing.assert_allclose(view.to_image(a0, b0), built.to_image(a0, b0), atol=1e-6, err_msg=name)


class _Frontal:
    """A frontal flat blade of the blank's aspect, 990 px long, centred on a 1600x1200 table:
    its true outline O, P, R, Q (``quad``), the pixel grid and the blade's mask, for the tests'
    photos to paint on."""

    def __init__(self, blank, table: float, face: float):
        self.length = 990.0
        self.width = self.length * blank.width / blank.length
        self.cx, self.cy = 799.5, 599.5
        self.x0, self.tip = self.cx - self.length / 2, self.cx + self.length / 2
        self.top = self.cy - self.width / 2
        self.quad = np.array([[self.x0, self.cy + self.width / 2], [self.tip, self.cy + self.width / 2],
                              [self.tip, self.top], [self.x0, self.top]])
        self.ys, self.xs = np.mgrid[0:1200, 0:1600].astype(np.float32)
        self.img = np.full((1200, 1600), table, np.float32)
        self.on = (np.abs(self.xs - self.cx) <= self.length / 2) & (np.abs(self.ys - self.cy) <= self.width / 2)
        self.img[self.on] = face

    def photo(self, noise: float = 2.0) -> np.ndarray:
        """The painted scene as a camera sees it: blurred by 1.2 px, with noise."""
        return cv2.GaussianBlur(self.img, (0, 0), 1.2) + np.random.default_rng(5).normal(0, noise, self.img.shape).astype(np.float32)


def _frontal_blade(blank, groove: str):
    """A frontal flat blade of the blank's aspect, centred on a 1600x1200 table, with a darker
    band on its face that makes straight edges inside it: along the blade next to the upper
    edge (``groove="upper"``, a warding groove) or across it just before the tip (``"tip"``,
    a groove's end). Returns (gray image, true O, P, R, Q, the outline with that line on the band)."""
    f = _Frontal(blank, table=60.0, face=190.0)
    wrong = f.quad.copy()
    if groove == "upper":
        f.img[f.on & (f.ys >= f.top + 0.15 * f.width) & (f.ys <= f.top + 0.25 * f.width)] = 110.0
        wrong[2:, 1] = f.top + 0.25 * f.width  # the upper edge on the band's lower edge
    else:
        f.img[f.on & (f.xs >= f.tip - 0.05 * f.length) & (f.xs <= f.tip - 0.03 * f.length)] = 110.0
        wrong[1:3, 0] = f.tip - 0.03 * f.length  # the tip on the band's edge next to it
    return f.photo(), f.quad, wrong


@pytest.mark.parametrize(("groove", "repair"), [("upper", "_camera_complete"), ("tip", "_camera_ends")])
def test_a_line_on_a_groove_moves_to_where_the_camera_sees_the_blanks_rectangle(groove, repair):
    """An upper edge on a warding groove (the long-edge repair), a tip on a groove's end (the ends')."""
    blank = seeded_blanks()["TRK-A"]
    img, truth, wrong = _frontal_blade(blank, groove)
    m = ac._Blade(blank)
    fixed = getattr(ac, repair)(img, wrong, m, blank.length / blank.width, np.random.default_rng(1))
    assert np.max(np.hypot(*(fixed - truth).T)) < 0.5


@pytest.mark.parametrize("groove", ["upper", "tip"])
def test_an_outline_the_camera_believes_is_kept_beside_a_groove(groove):
    blank = seeded_blanks()["TRK-A"]
    img, truth, _ = _frontal_blade(blank, groove)
    m = ac._Blade(blank)
    ratio = blank.length / blank.width
    assert ac._camera_complete(img, truth, m, ratio, np.random.default_rng(1)) is truth
    assert ac._camera_ends(img, truth, m, ratio, np.random.default_rng(2)) is truth


@pytest.mark.parametrize("name", ["KW1", "SC1"])
def test_a_coded_upper_edge_is_traced_only_where_no_code_cuts_it(name):
    """The straight stretch next to the shoulder ends where the deepest first cut's flank begins."""
    from services.worker.bitting.snap import cut_profile

    blank = seeded_blanks()[name]
    bt = blank.bitting
    m = bladefind.BladeModel(blank)
    u0, u1 = m.upper_uncut
    assert m.upper_span[0] <= u0 < u1 <= m.upper_span[1]
    deepest = np.full(bt.cuts, min(bt.depths))
    x = np.linspace(u0, u1, 50) * blank.length
    assert np.allclose(cut_profile(x, blank.width, bt, deepest), blank.width)
    if u1 > 0.05:  # not at the floor: just beyond it the deepest cut has begun
        past = np.array([u1 * blank.length + 0.1])
        assert cut_profile(past, blank.width, bt, deepest)[0] < blank.width - 0.05


@pytest.mark.parametrize("name", ["KW1", "SC1"])
def test_a_coded_upper_edge_is_uncut_next_to_the_tip_after_a_middle_depth_last_cut(name):
    from services.worker.bitting.snap import cut_profile

    blank = seeded_blanks()[name]
    bt = blank.bitting
    t0, t1 = ac._upper_tip_uncut(blank)
    assert 0.5 < t0 < t1 < 1.0
    heights = np.full(bt.cuts, max(bt.depths))
    heights[-1] = float(np.median(bt.depths))
    x = np.linspace(t0, t1, 50) * blank.length
    assert np.allclose(cut_profile(x, blank.width, bt, heights), blank.width)
    assert ac._upper_tip_uncut(seeded_blanks()["TRK-A"]) is None


def _frontal_coded_blade(blank, band: bool):
    """A frontal flat blade (1600x1200) whose upper edge is straight only next to the shoulder
    and the tip (a notch cut between), optionally with a darker band along it just inside (a
    groove's edge parallel to the upper edge). (gray image, true O, P, R, Q)."""
    f = _Frontal(blank, table=60.0, face=190.0)
    cut = (f.xs > f.x0 + 0.08 * f.length) & (f.xs < f.x0 + 0.8 * f.length) & (f.ys < f.top + 0.35 * f.width)
    f.img[cut] = 60.0
    if band:
        f.img[f.on & ~cut & (f.ys >= f.top + 0.1 * f.width) & (f.ys <= f.top + 0.14 * f.width)] = 120.0
    return f.photo(), f.quad


def _upper_turned(truth: np.ndarray, m, px: float) -> np.ndarray:
    """``truth``'s outline with its upper line turned about the middle of the shoulder's uncut
    stretch, R moved ``px`` into the blade along the tip."""
    at = 0.5 * sum(m.upper_uncut)
    wrong = truth.copy()
    wrong[2] = truth[2] + np.array([0.0, px])
    wrong[3] = truth[3] - np.array([0.0, px * at / (1 - at)])
    return wrong


@pytest.mark.parametrize("band", [False, True])
def test_a_coded_upper_edge_turns_about_its_shoulder_stretch_onto_its_tip_stretch(band):
    """An upper line right next to the shoulder but 12 px off at the tip (its few straight mm
    there fix its place, not its direction) is turned onto the edge's straight stretch at the tip."""
    blank = seeded_blanks()["KW1"]
    img, truth = _frontal_coded_blade(blank, band)
    m = ac._Blade(blank)
    # the line turned about the shoulder stretch's middle: R 12 px into the blade along the tip
    wrong = _upper_turned(truth, m, 12.0)
    turned = ac._upper_pivot(img, wrong, m)
    assert turned is not None
    quad, sigma = turned
    assert np.max(np.hypot(*(quad - truth).T)) < 0.5
    assert 0.0 < sigma < 1.0
    assert ac._upper_pivot(img, truth, ac._Blade(seeded_blanks()["TRK-A"])) is None  # no coded upper edge: no tip stretch


def test_a_tip_whose_groove_runs_out_is_placed_on_the_face_beside_the_groove():
    """Under tilt the tip's wall shows beyond the face; where a track's groove runs out at the tip
    the profiles see only the wall's far edge, the line through most of them. The face edge
    beside the groove, half a wall or more inside the silhouette, is the tip."""
    blank = seeded_blanks()["TRK-A"]
    length = 990.0
    width = length * blank.width / blank.length
    cx, cy, wall = 799.5, 599.5, 20.0
    x0, x1, top, bottom = cx - length / 2, cx + length / 2, cy - width / 2, cy + width / 2
    ys, xs = np.mgrid[0:1200, 0:1600].astype(np.float32)
    img = np.full((1200, 1600), 200.0, np.float32)  # a pale table
    across = (ys >= top) & (ys <= bottom)
    img[across & (xs >= x0) & (xs <= x1 + wall)] = 70.0  # the tip's wall, dark metal in shade
    img[across & (xs >= x0) & (xs <= x1)] = 150.0  # the face
    img[(ys >= top + 0.3 * width) & (ys <= top + 0.75 * width) & (xs >= x0 + 0.5 * length) & (xs <= x1)] = 70.0  # the groove
    img = cv2.GaussianBlur(img, (0, 0), 1.2) + np.random.default_rng(5).normal(0, 2.0, img.shape).astype(np.float32)
    silhouette = {"O": (x0, bottom), "P": (x1 + wall, bottom), "R": (x1 + wall, top), "Q": (x0, top)}
    fit = ac._tip_face(img, silhouette, None, 0.8 * wall, 1.2 * wall + 2, np.random.default_rng(0))
    assert fit is not None and fit.ok
    a, b, c = fit.abc
    for y in (top, bottom):
        assert abs(a * x1 + b * y + c) < 0.5
    # a tip traced on the face already stays
    assert ac._tip_face(img, silhouette, fit, 0.8 * wall, 1.2 * wall + 2, np.random.default_rng(0)) is fit


def _faint_tip_blade(blank):
    """A frontal blade of the blank's aspect whose face is of the table's shade except past a
    groove's end 3 % of the length before the tip (a dark band across the blade): the face's
    tip edge rises 4 grey levels over noise of 1.5. Returns (gray image, true O, P, R, Q, the
    outline with the tip on the band's outer edge)."""
    f = _Frontal(blank, table=130.0, face=134.0)
    f.img[f.on & (f.xs <= f.tip - 0.03 * f.length)] = 60.0
    wrong = f.quad.copy()
    wrong[1:3, 0] = f.tip - 0.03 * f.length
    return f.photo(noise=1.5), f.quad, wrong


def test_a_tip_of_the_tables_shade_is_found_by_summing_its_profiles():
    """No single profile sees the faint tip (the per-profile search finds only the groove's end);
    the sum over the tip's profiles does, and the camera then takes it."""
    blank = seeded_blanks()["TRK-A"]
    img, truth, wrong = _faint_tip_blade(blank)
    m = ac._Blade(blank)
    a, b, _ = ac._segments(wrong, m)["tip"]
    reach = ac.ENDS_REACH * float(np.hypot(*(wrong[1] - wrong[0])))
    x_tip = truth[1, 0]
    found, _ = ac._straight_edges(img, a, b, reach, np.random.default_rng(2), ac.CAMERA_LINES)
    assert all(abs(-(f.abc[1] * 599.5 + f.abc[2]) / f.abc[0] - x_tip) > 3 for f in found)
    faint = ac._faint_edges(img, a, b, reach, ac.ENDS_FAINT)
    assert min(abs(-(abc[1] * 599.5 + abc[2]) / abc[0] - x_tip) for abc in faint) < 0.5
    fixed = ac._camera_ends(img, wrong, m, blank.length / blank.width, np.random.default_rng(2))
    assert np.max(np.hypot(*(fixed - truth).T)) < 0.5


def test_a_face_line_only_an_earlier_pass_fitted_is_kept_where_the_camera_believes_it():
    """Each face pass's camera is another rough guess: one that sees no wall beside the tip leaves
    it on the silhouette (the wall's far edge), where an earlier camera saw the wall and its pass
    found the face's tip inside it. That earlier tip is kept only where the camera fits it far
    better; a right silhouette tip stays beside a wrong earlier one."""
    blank = seeded_blanks()["TRK-A"]
    f = _Frontal(blank, table=60.0, face=190.0)
    gray = np.zeros((1200, 1600), np.float32)  # only its size matters: the camera's centre
    names = ac.CORNER_NAMES
    true = dict(zip(names, map(tuple, f.quad), strict=True))

    def tip_at(x):  # the tip as a x + b y + c = 0
        return np.array([1.0, 0.0, -x])
    wall = f.quad.copy()
    wall[1:3, 0] += 20.0  # the silhouette's tip on the wall's far edge
    sil = dict(zip(names, map(tuple, wall), strict=True))
    kept = ac._face_carried(gray, blank, sil, sil, {}, {"tip": tip_at(f.tip)})
    assert max(np.hypot(*np.subtract(kept[n], true[n])) for n in names) < 1e-6
    # the silhouette's tip right, the earlier pass's on a groove's end inside it: the last stays
    kept = ac._face_carried(gray, blank, true, true, {}, {"tip": tip_at(f.tip - 20.0)})
    assert kept is true
    assert ac._face_carried(gray, blank, sil, sil, {"tip": tip_at(f.tip)}, {"tip": tip_at(f.tip)}) is sil


def test_a_shoulder_on_the_handles_wall_moves_onto_the_handles_face_where_the_camera_believes_it():
    """A camera over the blade sees the wall below the handle's proud edges even at no tilt, and
    where the handle's face edge is as light as the wall only the far edge shows: the shoulder
    moved in by the wall the camera predicts is a candidate the camera judges. The wall is
    beside the handle, so the blade alone (as here) gives no other straight edge there."""
    blank = seeded_blanks()["TRK-C"]
    f = _Frontal(blank, table=60.0, face=190.0)
    img = f.photo()
    m = ac._Blade(blank)
    inside = ac._shoulder_inside_wall(f.quad, blank, img.shape)
    assert inside is not None
    x_in = -(inside[1] * f.cy + inside[2]) / inside[0]
    wall = f.x0 - x_in  # px: the wall shows towards the tip, so the face lies towards the handle
    assert ac.WALL_MIN_PX <= wall < 0.2 * f.width, wall
    wrong = f.quad.copy()
    wrong[[0, 3], 0] += wall  # the shoulder on the wall's far edge
    fixed = ac._camera_ends(img, wrong, m, blank.length / blank.width, np.random.default_rng(2))
    # (the wall is predicted by the wrong outline's camera, which sees the key a little nearer)
    assert np.max(np.hypot(*(fixed - f.quad).T)) < 0.1 * wall
    # a right shoulder stays
    assert ac._camera_ends(img, f.quad, m, blank.length / blank.width, np.random.default_rng(2)) is f.quad


def test_a_doubted_shoulder_alone_on_the_face_outline_is_kept_where_the_camera_believes_it():
    """A shoulder line too few of whose profiles saw an edge on it (the handle's face edge as
    light as its wall on one side) is tried alone on the face outline, as ``find_corners`` does:
    kept on a face outline whose shoulder is on the wall, not beside a right one."""
    blank = seeded_blanks()["TRK-A"]
    f = _Frontal(blank, table=60.0, face=190.0)
    gray = np.zeros((1200, 1600), np.float32)
    names = ac.CORNER_NAMES
    true = dict(zip(names, map(tuple, f.quad), strict=True))
    shoulder = np.array([1.0, 0.0, -f.x0])
    on_wall = f.quad.copy()
    on_wall[[0, 3], 0] += 20.0
    face = dict(zip(names, map(tuple, on_wall), strict=True))
    kept = ac._camera_prefers(gray, blank, face, ac._face_with(face, {"shoulder": shoulder}, blank))
    assert max(np.hypot(*np.subtract(kept[n], true[n])) for n in names) < 1e-6
    wrong = np.array([1.0, 0.0, -(f.x0 + 20.0)])
    assert ac._camera_prefers(gray, blank, true, ac._face_with(true, {"shoulder": wrong}, blank)) is true


def test_a_face_upper_edge_on_a_warding_groove_goes_back_to_the_silhouettes_where_the_camera_believes_it():
    """A face pass that stepped in from an upper edge already on the face onto a warding
    groove's edge inside it leaves an outline no centred camera sees as the blank's: the
    silhouette's upper edge is put back; a believable face outline stays."""
    blank = seeded_blanks()["TRK-A"]
    img, truth, wrong = _frontal_blade(blank, "upper")
    m = ac._Blade(blank)
    ratio = blank.length / blank.width
    def upper(quad):
        return ac._line_through(dict(zip(ac.CORNER_NAMES, quad, strict=True)), "upper")
    fixed = ac._camera_rescue(img, wrong, [upper(wrong), upper(truth)], m, ratio)
    assert np.max(np.hypot(*(fixed - truth).T)) < 0.5
    assert ac._camera_rescue(img, truth, [upper(wrong)], m, ratio) is truth


def test_a_coded_upper_edge_far_off_at_the_tip_is_turned_onto_its_tip_stretch_where_the_camera_believes_it():
    """An upper line right next to the shoulder but 30 px off at the tip, on a face outline the
    camera rejects: turned about the shoulder stretch onto the tip stretch's edge (the
    silhouette's upper edge as wrong)."""
    blank = seeded_blanks()["KW1"]
    img, truth = _frontal_coded_blade(blank, False)
    m = ac._Blade(blank)
    wrong = _upper_turned(truth, m, 30.0)
    fixed = ac._camera_rescue(img, wrong, [ac._line_through(dict(zip(ac.CORNER_NAMES, wrong, strict=True)), "upper")], m,
                              blank.length / blank.width)
    assert np.max(np.hypot(*(fixed - truth).T)) < 0.5


def test_a_turn_of_the_face_upper_edge_that_the_camera_rejects_is_refused():
    """Where the tip stretch shows only an edge 25 px inside the upper edge (a groove's edge
    there), the turn onto it makes an outline no centred camera sees as the blank's: on the
    face outline (``guard``) the turn is refused; the silhouette's repair may still mend it."""
    blank = seeded_blanks()["KW1"]
    m = ac._Blade(blank)
    f = _Frontal(blank, table=60.0, face=190.0)
    f.img[(f.xs > f.x0 + 0.08 * f.length) & (f.xs < f.x0 + 0.8 * f.length) & (f.ys < f.top + 0.35 * f.width)] = 60.0
    f.img[(f.xs >= f.x0 + 0.8 * f.length) & (f.ys < f.top + 25.0)] = 60.0  # the tip stretch's edge inside
    img = f.photo()
    assert ac._upper_pivot(img, f.quad, m) is not None
    assert ac._upper_pivot(img, f.quad, m, guard=True) is None


def test_the_ends_are_judged_by_the_camera_only_where_a_cut_upper_edge_rests_on_fitted_lines():
    """A cut upper edge fitted badly may be what leaves the aspect off: its ends are not moved
    then; a track's upper edge runs the whole blade and does not stop the end repair."""
    blanks = seeded_blanks()
    right = dict.fromkeys(ac.CORNER_NAMES, "intersection")
    doubted = dict(right, R="projected")
    for name in ("KW1", "SC1", "DBL-A"):
        assert ac._ends_judged(blanks[name], right)
        assert not ac._ends_judged(blanks[name], doubted)
        assert not ac._ends_judged(blanks[name], dict(right, Q="loose"))
    assert ac._ends_judged(blanks["TRK-A"], doubted)
