"""The true curves respect the blank: margins and groove width for tracks, exact cut geometry
and MACS for bitted keys."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.synth import truth as tr
from shared.schemas.blank import Cut

TRACKS = ("TRK-A", "TRK-B", "TRK-C")
BITTED = ("KW1", "SC1")


def test_grid_is_the_pipelines_x_grid(blanks):
    x = tr.grid(blanks["KW1"].length)  # 28.575: not a multiple of 0.02
    assert x[0] == 0 and x[-1] == pytest.approx(28.575)
    np.testing.assert_allclose(np.diff(x)[:-1], 0.02, atol=1e-9)
    assert len(tr.grid(30.0)) == 1501


@pytest.mark.parametrize("name", TRACKS)
def test_track_curves_keep_margins_and_groove_width(blanks, name):
    b = blanks[name]
    margin = max(tr.TRACK_MARGIN_MIN_MM, tr.TRACK_MARGIN_FRAC * b.width)
    fine = np.linspace(0, b.length, 20001)
    for seed in range(40):
        key = tr.key_truth(b, np.random.default_rng(seed))
        lo, up = key.curves["lower"].fn(fine), key.curves["upper"].fn(fine)
        assert lo.min() >= margin - 1e-9
        assert up.max() <= b.width - margin + 1e-9
        assert (up - lo).min() >= tr.TRACK_MIN_GROOVE_FRAC * b.width - 1e-9
        assert key.code is None


@pytest.mark.parametrize("name", TRACKS)
def test_track_curves_bend_often(blanks, name):
    """A real test of interpolation: several turns of direction along each curve."""
    b = blanks[name]
    fine = np.linspace(0, b.length, 3001)
    for seed in range(10):
        key = tr.key_truth(b, np.random.default_rng(seed))
        for c in key.curves.values():
            slope = np.diff(c.fn(fine))
            turns = np.count_nonzero(np.diff(np.sign(slope[np.abs(slope) > 1e-6])) != 0)
            assert turns >= 3
            assert np.ptp(c.fn(fine)) > 0.8  # mm of travel, not a ripple


@pytest.mark.parametrize("name", BITTED)
def test_bitting_roots_flats_and_flanks(blanks, name):
    b = blanks[name]
    bit = b.bitting
    slope = 1 / np.tan(np.radians(bit.cut_angle / 2))
    for seed in range(25):
        key = tr.key_truth(b, np.random.default_rng(seed))
        code = key.code["upper"]
        assert len(code) == bit.cuts and set(code) <= set(bit.depth_numbers)
        assert tr.macs_ok(bit, code)
        f = key.curves["upper"].fn
        roots = tr.root_heights(bit, code)
        centres = tr.cut_centres(bit)
        # the centre of every cut is at its root unless a deeper neighbour's flank cuts it
        at = f(centres)
        assert np.all(at <= roots + 1e-9)
        lonely = [k for k in range(bit.cuts) if all(
            roots[j] + slope * max(0, abs(centres[j] - centres[k]) - bit.root_flat / 2) >= roots[k] - 1e-9
            for j in range(bit.cuts))]
        np.testing.assert_allclose(at[lonely], roots[lonely], atol=1e-9)
        x = np.linspace(0, b.length, 30001)
        y = f(x)
        assert y.max() <= b.width + 1e-9 and y.min() >= min(bit.depths) - 1e-9
        # every piece is flat or at the cutter's flank slope
        s = np.abs(np.diff(y) / np.diff(x))
        kinked = np.zeros_like(s, bool)
        for v in key.curves["upper"].vertices:
            kinked |= (x[:-1] <= v + 1e-3) & (x[1:] >= v - 1e-3)
        free = s[~kinked]
        assert np.all((free < 1e-6) | (np.abs(free - slope) < 1e-6))
        # the edge is back at full height at the shoulder and the tip: O-Q and P-R are corners
        assert f(np.array([0.0, b.length])) == pytest.approx([b.width, b.width])


def test_macs_is_respected_by_every_code(blanks):
    bit = blanks["KW1"].bitting.model_copy(update={"macs": 1})
    rng = np.random.default_rng(3)
    for _ in range(300):
        code = tr.random_code(bit, rng)
        assert all(abs(a - b) <= 1 for a, b in zip(code, code[1:], strict=False))
    full = blanks["SC1"].bitting
    seen = {d for _ in range(400) for d in tr.random_code(full, rng)}
    assert seen == set(full.depth_numbers)  # every depth is reachable


def test_vertices_are_the_kinks(blanks):
    b = blanks["SC1"]
    key = tr.key_truth(b, np.random.default_rng(5))
    c = key.curves["upper"]
    eps = 1e-4
    for v in c.vertices:
        left = (c.fn(np.array([v])) - c.fn(np.array([v - eps]))) / eps
        right = (c.fn(np.array([v + eps])) - c.fn(np.array([v]))) / eps
        assert abs(right - left)[0] > 1e-3
    # between vertices the curve is straight
    pts = np.concatenate([[0.0], c.vertices, [b.length]])
    for a, z in zip(pts[:-1], pts[1:], strict=True):
        xs = np.linspace(a, z, 7)
        ys = c.fn(xs)
        np.testing.assert_allclose(ys, np.interp(xs, [a, z], [ys[0], ys[-1]]), atol=1e-9)


def test_double_edge_gets_both_edges_and_a_web(blanks):
    b = blanks["DBL-A"]
    assert b.cut is Cut.double_edge and b.bitting is None
    bit = tr.derived_bitting(b)
    assert bit.first_cut + (bit.cuts - 1) * bit.spacing < b.length
    x = np.linspace(0, b.length, 5001)
    for seed in range(20):
        key = tr.key_truth(b, np.random.default_rng(seed))
        assert set(key.curves) == {"lower", "upper"}
        assert set(key.code) == {"lower", "upper"}
        lo, up = key.curves["lower"].fn(x), key.curves["upper"].fn(x)
        assert lo.min() >= 0 and up.max() <= b.width
        assert (up - lo).min() >= 0.4 * b.width
        assert lo[0] == 0 and lo[-1] == 0 and up[0] == b.width and up[-1] == b.width


def test_edge_blank_uses_only_the_upper_curve(blanks):
    key = tr.key_truth(blanks["KW1"], np.random.default_rng(0))
    assert set(key.curves) == {"upper"} and key.bitting == blanks["KW1"].bitting
