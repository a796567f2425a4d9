"""PrusaSlicer as the second backend: same part, same settings, same checks.

These run PrusaSlicer for real. When ``prusa-slicer`` is not installed they FAIL (the backend
raises a UserError naming the package): the comparison is only meaningful when it really ran.
"""

from __future__ import annotations

import pytest

from services.worker.slicer.check import check_gcode
from services.worker.slicer.files import slice_to_file
from services.worker.slicer.gcode_parse import parse_gcode
from services.worker.slicer.motion import estimate_time
from services.worker.slicer.pipeline import SliceOptions
from services.worker.slicer.prusa import find_prusaslicer, prusa_config, slice_with_prusaslicer
from shared.errors import UserError


@pytest.fixture(scope="module")
def prusa_sliced(d300, track_mesh):
    find_prusaslicer()  # fails the tests, with the reason, when PrusaSlicer is missing
    return slice_with_prusaslicer(track_mesh, d300)


def test_prusaslicer_output_passes_the_checker(prusa_sliced, track_mesh, d300):
    report = check_gcode(prusa_sliced.gcode, track_mesh, d300)
    assert report.ok, report.format()


def test_prusaslicer_gets_our_start_gcode_temperatures_and_layers(prusa_sliced):
    text = prusa_sliced.gcode
    p = parse_gcode(text)
    first_ext = int(next(i for i in range(len(p)) if p.de[i] > 0))
    waits = {(h.heater, h.target_c) for h in p.heaters if h.wait and h.move_index <= first_ext}
    assert {("nozzle", 210.0), ("bed", 60.0)} <= waits
    assert "purge line" in text
    assert prusa_sliced.summary.layers == 23
    assert sorted(set(p.layer_z.values()))[:2] == [0.2, 0.3]


def test_summaries_agree_between_backends(prusa_sliced, track_sliced, d300):
    ours, theirs = track_sliced.summary, prusa_sliced.summary
    assert theirs.backend == "prusaslicer" and theirs.time_s > 0
    assert abs(ours.time_s / theirs.time_s - 1) < 0.15
    assert abs(ours.filament_cm3 / theirs.filament_cm3 - 1) < 0.05
    assert theirs.bounds == ours.bounds


def test_our_motion_model_reproduces_prusaslicer_s_own_estimate(prusa_sliced, d300):
    # PrusaSlicer's estimator plans with classic jerk; so does ours when asked
    ours = estimate_time(parse_gcode(prusa_sliced.gcode), d300, "classic_jerk").total_s
    assert ours == pytest.approx(prusa_sliced.summary.time_s, rel=0.05)


def test_the_config_carries_every_shared_setting(d300):
    cfg = prusa_config(d300, SliceOptions(layer_height_mm=0.15, perimeters=3, brim_width_mm=2))
    assert cfg["fill_density"] == "100%" and cfg["fill_pattern"] == "rectilinear"
    assert cfg["layer_height"] == "0.15" and cfg["first_layer_height"] == "0.2"
    assert cfg["perimeters"] == "3" and cfg["brim_width"] == "2"
    assert cfg["first_layer_temperature"] == "210" and cfg["first_layer_bed_temperature"] == "60"
    assert cfg["bed_shape"] == "0x0,300x0,300x300,0x300" and cfg["max_print_height"] == "400"
    assert "M190 S60\\nM109 S210" in cfg["start_gcode"]
    assert cfg["gcode_flavor"] == "marlin2" and cfg["use_relative_e_distances"] == "0"


def test_a_missing_prusaslicer_is_a_clear_user_error(monkeypatch, track_stl, tmp_path, d300):
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(UserError, match="PrusaSlicer is not installed.*prusa-slicer"):
        slice_to_file(track_stl, tmp_path / "k.gcode", d300, backend="prusaslicer")
