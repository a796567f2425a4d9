"""Bitting decode and snap on curves built from the specification, with tracing noise."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from services.worker.bitting.decode import decode_bitting
from services.worker.bitting.snap import cut_centres, flank_slope, macs_violations, snap_to_code
from shared.errors import UserError
from shared.schemas.blank import BlankSpec

SEED = Path(__file__).resolve().parents[4] / "shared" / "seed" / "blanks.json"
BLANKS = {b["name"]: BlankSpec.model_validate(b) for b in json.loads(SEED.read_text())}


def grid(blank: BlankSpec) -> np.ndarray:
    return np.round(np.arange(0, blank.length + 1e-9, 0.02), 6)


def random_code(rng, blank: BlankSpec) -> list[int]:
    b = blank.bitting
    nums = b.depth_numbers
    while True:
        code = [int(rng.choice(nums)) for _ in range(b.cuts)]
        if not macs_violations(b, code):
            return code


@pytest.mark.parametrize("name", ["KW1", "SC1"])
def test_snap_has_roots_at_exact_depths_and_flanks_at_cutter_angle(name):
    blank = BLANKS[name]
    b = blank.bitting
    x = grid(blank)
    code = [b.depth_numbers[-1], b.depth_numbers[-1 - b.macs], b.depth_numbers[2], b.depth_numbers[1], b.depth_numbers[3]]
    y = snap_to_code(blank, code, x)
    depth = dict(zip(b.depth_numbers, b.depths, strict=True))
    for c, n in zip(cut_centres(b), code, strict=True):
        assert y[np.argmin(np.abs(x - c))] == pytest.approx(depth[n], abs=1e-9)
    # A flank of the first (deepest) cut, left of its root, rises at the cutter's half-angle.
    c0 = cut_centres(b)[0] - b.root_flat / 2
    xa, xb = c0 - 0.5, c0 - 0.1
    ya, yb = np.interp([xa, xb], x, y)
    assert (ya - yb) / (xb - xa) == pytest.approx(flank_slope(b), rel=1e-6)
    assert y.max() <= blank.width + 1e-12


@pytest.mark.parametrize("name", ["KW1", "SC1"])
def test_decode_recovers_codes_through_tracing_noise(name):
    blank = BLANKS[name]
    x = grid(blank)
    rng = np.random.default_rng(7)
    for _ in range(40):
        code = random_code(rng, blank)
        clean = snap_to_code(blank, code, x)
        # Correlated tracing error (a smooth wobble, ~0.04 mm) plus white noise and a constant bias.
        wobble = np.convolve(rng.normal(0, 0.15, len(x)), np.ones(25) / 25, mode="same")
        noisy = clean + wobble + rng.normal(0, 0.02, len(x)) + rng.normal(0, 0.03)
        d = decode_bitting(blank, x, noisy)
        assert d.code == code
        assert d.confidence > 0.8
        assert d.macs_ok


def test_decode_is_not_fooled_by_a_glint():
    blank = BLANKS["SC1"]
    x = grid(blank)
    code = [3, 5, 2, 7, 4]
    y = snap_to_code(blank, code, x)
    c = cut_centres(blank.bitting)[2]
    y[np.abs(x - c) < 0.15] += 0.6  # a spike inside cut 3's root
    assert decode_bitting(blank, x, y).code == code


def test_half_way_heights_give_low_confidence():
    blank = BLANKS["KW1"]
    b = blank.bitting
    x = grid(blank)
    code = [2, 3, 4, 3, 2]
    y = snap_to_code(blank, code, x)
    c = cut_centres(b)[1]
    y[np.abs(x - c) <= b.root_flat / 2] -= b.depth_step / 2  # between depth 3 and 4
    d = decode_bitting(blank, x, y)
    assert d.cut_confidence[1] < 0.7
    assert d.confidence < 0.7


def test_macs_is_respected_even_when_the_trace_says_otherwise():
    blank = BLANKS["KW1"]
    b = blank.bitting
    x = grid(blank)
    heights = np.array([b.depths[0], b.depths[5], b.depths[0], b.depths[1], b.depths[1]])
    from services.worker.bitting.snap import cut_profile

    y = cut_profile(x, blank.width, b, heights)  # 1-6-1: impossible with MACS 4
    d = decode_bitting(blank, x, y)
    assert not macs_violations(b, d.code)
    assert d.nearest == [1, 6, 1, 2, 2]
    assert not d.macs_ok
    assert d.notes


def test_a_trace_that_is_not_this_blank_is_not_trusted():
    blank = BLANKS["SC1"]
    x = grid(blank)
    y = 7.0 + 0.8 * np.sin(x * 1.3)  # a wavy track, not cuts
    d = decode_bitting(blank, x, y)
    assert d.confidence < 0.3


def test_bad_inputs_are_user_errors():
    x = grid(BLANKS["KW1"])
    with pytest.raises(UserError, match="no bitting"):
        decode_bitting(BLANKS["TRK-A"], x, x * 0)
    with pytest.raises(UserError, match="expected 5 cuts"):
        snap_to_code(BLANKS["KW1"], [1, 2, 3], x)
    with pytest.raises(UserError, match="not one of"):
        snap_to_code(BLANKS["KW1"], [0, 2, 3, 2, 1], x)
    with pytest.raises(UserError, match="MACS"):
        snap_to_code(BLANKS["KW1"], [1, 7, 1, 2, 2], x)
    with pytest.raises(UserError, match="cover every cut"):
        decode_bitting(BLANKS["KW1"], x[:300], x[:300] * 0 + 8)
