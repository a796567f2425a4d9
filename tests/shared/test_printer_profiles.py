"""The printer profile repository on SQLite and Postgres: the seeded default, validated edits."""

from __future__ import annotations

import pytest

from shared.db import open_database
from shared.errors import NotFound, UserError
from shared.printer_profiles import (
    add_profile,
    default_profile,
    get_profile,
    list_profiles,
    parse_assignment,
    set_default,
    update_profile,
)
from shared.schemas.printer_profile import PrinterProfile


def test_the_d300_is_seeded_as_the_default(any_settings):
    db = open_database(any_settings)
    with db.session() as s:
        p = default_profile(s)
        assert p.name == "D300" and get_profile(s, None) == p
    assert (p.nozzle_diameter_mm, p.filament_diameter_mm, p.nozzle_temp_c, p.bed_temp_c) == (0.4, 1.75, 210, 60)
    assert {"bed_x_mm", "print_acceleration_mm_s2", "junction_deviation_mm"} <= set(p.estimates)
    assert "nozzle_diameter_mm" not in p.estimates  # published (the paper)


def test_edits_are_validated_and_stored(any_settings):
    db = open_database(any_settings)
    with db.session() as s:
        update_profile(s, "D300", {"bed_x_mm": 250.0, "retract_length_mm": 1.0})
    with db.session() as s:
        p = get_profile(s, "D300")
        assert p.bed_x_mm == 250 and p.retract_length_mm == 1.0
        assert "bed_x_mm" not in p.estimates
        with pytest.raises(UserError, match="bed_temp_c"):
            update_profile(s, "D300", {"bed_temp_c": -5})
        with pytest.raises(UserError, match="unknown printer profile setting 'speed'"):
            update_profile(s, "D300", {"speed": 5})
        with pytest.raises(NotFound, match="no printer profile named 'X'"):
            update_profile(s, "X", {"bed_x_mm": 200})


def test_a_second_profile_can_become_the_default(any_settings):
    db = open_database(any_settings)
    with db.session() as s:
        add_profile(s, PrinterProfile(name="MK3S", bed_x_mm=250, bed_y_mm=210, max_z_mm=210))
        with pytest.raises(UserError, match="already exists"):
            add_profile(s, PrinterProfile(name="MK3S"))
        set_default(s, "MK3S")
    with db.session() as s:
        assert default_profile(s).name == "MK3S"
        assert [(p.name, d) for p, d in list_profiles(s)] == [("D300", False), ("MK3S", True)]


@pytest.mark.parametrize(
    "text, pair",
    [("bed_x_mm=220", ("bed_x_mm", 220)), ("junction_mode=classic_jerk", ("junction_mode", "classic_jerk")),
     ("start_gcode=G28\\nG1 Z5", ("start_gcode", "G28\nG1 Z5")), ("estimates=[]", ("estimates", []))],
)
def test_command_line_assignments(text, pair):
    assert parse_assignment(text) == pair


@pytest.mark.parametrize("text", ["bed_x_mm", "=3", "name=other", "wat=1"])
def test_bad_assignments(text):
    with pytest.raises(UserError):
        parse_assignment(text)
