"""The benchmark's case list: every seeded blank, tilts 0-40, both sizes, and a hold-out."""

from __future__ import annotations

import pytest

from services.worker.synth.cases import SynthCase, benchmark_cases, synthesize_case


def test_cases_cover_blanks_tilts_and_sizes(blanks):
    cases = benchmark_cases()
    assert len(cases) >= 40
    assert {c.blank for c in cases} == set(blanks)
    assert min(c.tilt_deg for c in cases) == 0 and max(c.tilt_deg for c in cases) == 40
    assert {c.size for c in cases} == {(4000, 3000), (1600, 1200)}
    assert all(c.click_sigma == 1.0 for c in cases)
    assert len({c.name for c in cases}) == len(cases)
    # the same key at both sizes
    by_key = {(c.blank, c.tilt_deg): set() for c in cases}
    for c in cases:
        by_key[(c.blank, c.tilt_deg)].add(c.seed)
    assert all(len(s) == 1 for s in by_key.values())


def test_new_seeds_are_disjoint_from_development_seeds():
    dev = {c.seed for c in benchmark_cases()}
    new = {c.seed for c in benchmark_cases(new_seeds=True)}
    assert dev.isdisjoint(new) and len(new) == len(dev)


def test_a_case_makes_its_photo(blanks):
    case = SynthCase("SC1", 77, (640, 480), 13.0, 0.5)
    syn = synthesize_case(case, blanks["SC1"])
    assert syn.truth["seed"] == 77 and syn.truth["camera"]["size"] == [640, 480]
    assert syn.truth["camera"]["tilt_deg"] == pytest.approx(13.0) and syn.truth["clicks"]["sigma_px"] == 0.5
    with pytest.raises(ValueError, match="blank"):
        synthesize_case(case, blanks["KW1"])
