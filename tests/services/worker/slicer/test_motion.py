"""Marlin's planner model against hand-computed trapezoids, junctions and look-ahead."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.worker.slicer.gcode_parse import parse_gcode
from services.worker.slicer.motion import (
    estimate_time,
    format_duration,
    parse_duration,
    trapezoid_time,
)


@pytest.fixture
def profile(d300):
    return d300.model_copy(update={
        "minimum_planner_speed_mm_s": 0.0, "travel_acceleration_mm_s2": 1000.0,
        "print_acceleration_mm_s2": 500.0, "junction_deviation_mm": 0.013, "jerk_xy_mm_s": 8.0,
        "planner_blocks": 16, "max_feedrate_x_mm_s": 300.0, "max_feedrate_y_mm_s": 300.0,
    })


def t(gcode: str, profile, mode=None) -> float:
    return estimate_time(parse_gcode(gcode), profile, mode).total_s


def test_a_long_move_accelerates_cruises_and_brakes(profile):
    # 100 mm at 100 mm/s, 1000 mm/s²: 0.1 s up, 0.1 s down, 90 mm at speed
    assert t("G1 X100 F6000", profile) == pytest.approx(1.1, abs=1e-6)


def test_a_short_move_is_a_triangle(profile):
    assert t("G1 X4 F6000", profile) == pytest.approx(2 * math.sqrt(1000 * 4) / 1000, abs=1e-6)


def test_a_straight_line_in_pieces_takes_as_long_as_in_one(profile):
    assert t("G1 X50 F6000\nG1 X100", profile) == pytest.approx(1.1, abs=1e-6)


def test_extruding_moves_use_the_print_acceleration(profile):
    # 100 mm at 50 mm/s, 500 mm/s²: 0.1 s up, 0.1 s down, 95 mm at speed
    assert t("G1 X100 E5 F3000", profile) == pytest.approx(0.2 + 95 / 50, abs=1e-6)


def test_junction_deviation_limits_a_right_angle(profile):
    a, jd, v = 1000.0, 0.013, 100.0
    s = math.sqrt(0.5)
    vj = math.sqrt(a * jd * s / (1 - s))
    leg = trapezoid_time(np.array([50.0]), np.array([0.0]), np.array([vj]), np.array([v]), np.array([a]))[0]
    assert t("G1 X50 F6000\nG1 Y50", profile) == pytest.approx(2 * leg, abs=1e-6)


def test_classic_jerk_limits_a_right_angle_to_the_jerk(profile):
    a, v, j = 1000.0, 100.0, 8.0
    # from rest a block may start at the jerk speed; at the corner X stops and Y starts: 8 mm/s
    leg = trapezoid_time(np.array([50.0]), np.array([j]), np.array([j]), np.array([v]), np.array([a]))[0]
    assert t("G1 X50 F6000\nG1 Y50", profile, "classic_jerk") == pytest.approx(2 * leg, abs=1e-6)


def test_a_reversal_stops(profile):
    assert t("G1 X50 F6000\nG1 X0", profile) == pytest.approx(2 * t("G1 X50 F6000", profile), abs=1e-6)


def test_the_planner_cannot_plan_past_its_buffer(profile):
    tiny = "\n".join(f"G1 X{0.1 * (i + 1):.1f} F6000" for i in range(200))  # 20 mm in 0.1 mm steps
    one = t("G1 X20 F6000", profile)
    short_buffer = t(tiny, profile)
    long_buffer = t(tiny, profile.model_copy(update={"planner_blocks": 128}))
    assert short_buffer > one * 1.2  # 16 blocks = 1.6 mm: it never gets near 100 mm/s
    assert long_buffer == pytest.approx(one, rel=1e-3)


def test_the_file_s_own_limits_override_the_profile(profile):
    # travel at 500 mm/s²: 0.2 s and 10 mm up and down, 80 mm at 100 mm/s
    assert t("M204 T500\nG1 X100 F6000", profile) == pytest.approx(0.4 + 80 / 100, abs=1e-6)
    # X capped at 50 mm/s: 0.05 s and 1.25 mm up and down, 97.5 mm at 50 mm/s
    assert t("M203 X50\nG1 X100 F6000", profile) == pytest.approx(0.1 + 97.5 / 50, abs=1e-6)


def test_dwells_count_and_heating_waits_stop_the_machine(profile):
    assert t("G1 X100 F6000\nG4 P500", profile) == pytest.approx(1.6, abs=1e-6)
    split = t("G1 X50 F6000\nM109 S200\nG1 X100", profile)
    assert split == pytest.approx(2 * t("G1 X50 F6000", profile), abs=1e-6)


def test_retraction_is_an_e_only_move_at_the_retract_limits(profile):
    # 5 mm of filament asked at 40 mm/s, but M203 E caps it at 25 mm/s; 1000 mm/s² (M204 R):
    # 0.025 s and 0.3125 mm up and down, 4.375 mm at 25 mm/s
    assert t("G1 E-5 F2400", profile) == pytest.approx(0.05 + 4.375 / 25, abs=1e-6)
    fast = profile.model_copy(update={"max_feedrate_e_mm_s": 100.0})
    assert t("G1 E-5 F2400", fast) == pytest.approx(0.08 + 3.4 / 40, abs=1e-6)


@pytest.mark.parametrize(
    "seconds, text", [(0, "0s"), (59.6, "1m 0s"), (872, "14m 32s"), (3723, "1h 2m 3s"), (90061, "1d 1h 1m 1s")]
)
def test_durations_in_prusaslicer_s_format(seconds, text):
    assert format_duration(seconds) == text
    assert parse_duration(text) == pytest.approx(round(seconds))


def test_unparseable_durations_are_none():
    assert parse_duration("soon") is None
    assert parse_duration("") is None
