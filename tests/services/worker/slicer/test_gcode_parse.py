"""The G-code reader, table-driven over the dialects slicers and hosts write."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.slicer.gcode_parse import parse_gcode


@pytest.mark.parametrize(
    "gcode, xs, es",
    [
        ("G1 X10\nG1 X5", [10, 5], [0, 0]),
        ("G91\nG1 X10\nG1 X5\nG90\nG1 X0", [10, 15, 0], [0, 0, 0]),
        ("M83\nG1 X1 E0.5\nG1 X2 E0.5", [1, 2], [0.5, 1.0]),
        ("M82\nG1 X1 E1\nG92 E0\nG1 X2 E1", [1, 2], [1, 2]),
        ("G1 X1 E2\nG1 E1.5\nG1 E2\nG1 X2 E3", [1, 1, 1, 2], [2, 1.5, 2, 3]),
        ("N3 G1 X5*57\nN4 G1 X6 ; comment*9", [5, 6], [0, 0]),
        ("G0 X1 Y1\nG28\nG1 X2", [1, 2], [0, 0]),  # homing is not a planned move
        ("g1 x3 f600", [3], [0]),
    ],
)
def test_positions_and_cumulative_filament(gcode, xs, es):
    p = parse_gcode(gcode)
    np.testing.assert_allclose(p.end[:, 0], xs)
    np.testing.assert_allclose(p.end[:, 3], es)


def test_feed_rates_are_modal_and_in_mm_per_s():
    p = parse_gcode("G1 X1 F1200\nG1 X2\nG0 X3 F6000")
    np.testing.assert_allclose(p.feed, [20, 20, 100])


def test_heaters_and_waits_are_recorded_with_their_move_index():
    p = parse_gcode("M140 S60\nM104 S210\nM190 S60\nM109 R205\nG1 X1 E1")
    assert [(h.heater, h.target_c, h.wait, h.move_index) for h in p.heaters] == [
        ("bed", 60, False, 0), ("nozzle", 210, False, 0), ("bed", 60, True, 0), ("nozzle", 205, True, 0)
    ]
    assert p.barrier[0]


def test_cura_and_prusaslicer_layer_markers():
    cura = parse_gcode(";LAYER_COUNT:2\n;LAYER:0\nG1 Z0.2\n;TYPE:WALL-OUTER\nG1 X1 E1\n;LAYER:1\nG1 Z0.3\nG1 X2 E2")
    assert cura.layer.tolist() == [0, 0, 1, 1]
    assert cura.kinds == ["WALL-OUTER"]
    prusa = parse_gcode(
        "G1 X9 E1\n;LAYER_CHANGE\n;Z:0.2\n;HEIGHT:0.2\nG1 Z0.2\n;TYPE:Perimeter\nG1 X1 E2\n"
        ";LAYER_CHANGE\n;Z:0.3\nG1 Z0.3\nG1 X2 E3\n"
    )
    assert prusa.layer.tolist() == [-1, 0, 0, 1, 1]
    assert prusa.layer_z == {0: 0.2, 1: 0.3}


def test_header_comments_and_planner_limits():
    p = parse_gcode(
        "; estimated printing time (normal mode) = 20m 46s\n; filament used [mm] = 719.62\n"
        "M201 X1000 Y1000\nM203 X200\nM204 P800 R1200 T1500\nM205 X10 Y10 J0.02\nG1 X1"
    )
    assert p.comments["estimated printing time (normal mode)"] == "20m 46s"
    assert p.comments["filament used [mm]"] == "719.62"
    limits = {k: v for _, k, v in p.limits}
    assert limits == {
        "max_acceleration_x_mm_s2": 1000, "max_acceleration_y_mm_s2": 1000, "max_feedrate_x_mm_s": 200,
        "print_acceleration_mm_s2": 800, "retract_acceleration_mm_s2": 1200,
        "travel_acceleration_mm_s2": 1500, "jerk_xy_mm_s": 10, "junction_deviation_mm": 0.02,
    }


def test_a_continuation_starts_where_the_previous_part_ended():
    p = parse_gcode("G91\nG1 Z10\nG90", initial=(5, 6, 2.4, 100), at_rest=False)
    np.testing.assert_allclose(p.end[0, :3], [5, 6, 12.4])
    assert not p.barrier[0]
