"""Clicks: on the projected truth (within the noise), dense at bends, sparse on straight runs,
at every corner of a bitting edge, and valid annotations."""

from __future__ import annotations

import numpy as np

from services.worker.synth import clicks as ck
from services.worker.synth.camera import apply_homography, random_camera
from services.worker.synth.truth import key_truth
from shared.schemas.annotations import parse_annotations


def _setup(blanks, name, seed=0, tilt=25.0):
    b = blanks[name]
    key = key_truth(b, np.random.default_rng(seed))
    cam = random_camera(b, (4000, 3000), np.random.default_rng(seed), tilt_deg=tilt)
    return b, key, cam


def test_noise_free_clicks_lie_on_the_projected_truth(blanks):
    for name in ("TRK-B", "KW1", "DBL-A"):
        b, key, cam = _setup(blanks, name)
        ann, stats = ck.annotate(key, cam, 0.0, np.random.default_rng(1))
        parse_annotations(ann)  # the pipeline's format
        Hinv = np.linalg.inv(cam.homography(b.thickness))
        for cname, pts in ann["curves"].items():
            xy = apply_homography(Hinv, np.array(pts))
            np.testing.assert_allclose(xy[:, 1], key.curves[cname].fn(xy[:, 0]), atol=1e-3)
        for k, (x, y) in ck.corner_points(key).items():
            np.testing.assert_allclose(ann["corners"][k], cam.project(np.array([[x, y, b.thickness]]))[0], atol=1e-3)
            np.testing.assert_allclose(stats["corners_px"][k], ann["corners"][k], atol=1e-3)


def test_click_noise_has_the_requested_sigma(blanks):
    b, key, cam = _setup(blanks, "TRK-A")
    resid = []
    for seed in range(60):
        ann, stats = ck.annotate(key, cam, 1.0, np.random.default_rng(seed))
        for k in "OPRQ":
            resid.append(np.subtract(ann["corners"][k], stats["corners_px"][k]))
    resid = np.array(resid)
    assert abs(resid.mean()) < 0.1
    assert 0.9 < resid.std() < 1.1


def test_dense_at_bends_sparse_on_straight_runs(blanks):
    b, key, cam = _setup(blanks, "TRK-C", seed=3)
    c = key.curves["upper"]
    xs = ck.click_xs(c, b.length, np.random.default_rng(0))
    assert xs[0] == 0 and xs[-1] == b.length and np.all(np.diff(xs) > 0)
    fine = np.linspace(0, b.length, 3001)
    d2 = np.abs(np.gradient(np.gradient(c.fn(fine), fine), fine))
    mids = (xs[:-1] + xs[1:]) / 2
    gaps = np.diff(xs)
    bend = np.interp(mids, fine, d2)
    assert np.median(gaps[bend > np.median(bend)]) < np.median(gaps[bend <= np.median(bend)])
    # between clicks the polyline stays close to the curve (the clicks' own noise dominates)
    assert np.max(np.abs(np.interp(fine, xs, c.fn(xs)) - c.fn(fine))) < 0.03


def test_every_corner_of_a_bitting_edge_is_clicked(blanks):
    b, key, cam = _setup(blanks, "SC1", seed=2)
    c = key.curves["upper"]
    xs = ck.click_xs(c, b.length, np.random.default_rng(0))
    for v in c.vertices:
        assert np.min(np.abs(xs - v)) < 1e-9
    straight = np.diff(np.concatenate([[0.0], c.vertices, [b.length]]))
    assert len(xs) < len(c.vertices) + 2 + np.sum(np.ceil(straight / ck.MAX_SPACING_MM[0])) + 1
    # a polyline through the noise-free clicks is the edge itself
    fine = np.linspace(0, b.length, 5001)
    assert np.max(np.abs(np.interp(fine, xs, c.fn(xs)) - c.fn(fine))) < 1e-6


def test_some_curves_are_clicked_from_the_tip(blanks):
    b, key, cam = _setup(blanks, "TRK-A")
    Hinv = np.linalg.inv(cam.homography(b.thickness))
    directions = set()
    for seed in range(20):
        ann, _ = ck.annotate(key, cam, 0.0, np.random.default_rng(seed))
        x = apply_homography(Hinv, np.array(ann["curves"]["lower"]))[:, 0]
        directions.add(bool(x[0] < x[-1]))
    assert directions == {True, False}
