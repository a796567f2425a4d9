"""The G-code checker catches what an operator must not print."""

from __future__ import annotations

import re

import pytest

from services.worker.slicer.check import check_gcode


def _layer_span(ls: list[str], n: int) -> tuple[int, int]:
    a = ls.index(f";LAYER:{n}")
    b = ls.index(f";LAYER:{n + 1}")
    return a, b


def _shift_x(line: str, dx: float) -> str:
    return re.sub(r"X(-?[\d.]+)", lambda m: f"X{float(m.group(1)) + dx:.3f}", line)


@pytest.fixture(scope="module")
def good(track_sliced):
    return track_sliced.gcode


def test_the_untouched_file_passes_with_a_short_report(good, track_mesh, d300):
    report = check_gcode(good, track_mesh, d300)
    assert report.ok
    assert report.format().startswith("PASS: 23 layers")
    assert len(report.format().splitlines()) == 1


def test_paths_moved_off_the_part_fail(good, track_mesh, d300):
    ls = good.splitlines()
    a, b = _layer_span(ls, 10)
    ls[a:b] = [_shift_x(ln, 1.0) if ln.startswith(("G1 X", "G0 X")) else ln for ln in ls[a:b]]
    report = check_gcode("\n".join(ls), track_mesh, d300)
    assert not report.ok
    assert any("outside the section" in f and "layer 10" in f for f in report.failures), report.failures


def test_missing_infill_fails_coverage(good, track_mesh, d300):
    ls = good.splitlines()
    a, b = _layer_span(ls, 5)
    start = ls.index(";TYPE:Solid infill", a)
    body, k = [], 0
    for ln in ls[start:b]:
        m = re.match(r"G1 X(\S+) Y(\S+) E(\S+)", ln)
        if m:
            k += 1
            if k % 2:  # every other infill line becomes a travel; G92 keeps the later E right
                body += [f"G0 X{m.group(1)} Y{m.group(2)}", f"G92 E{m.group(3)}"]
                continue
        body.append(ln)
    ls[start:b] = body
    report = check_gcode("\n".join(ls), track_mesh, d300)
    assert any("cover less than 97%" in f and "layer 5" in f for f in report.failures), report.failures


def test_under_extrusion_fails_the_volume_check(good, track_mesh, d300):
    scaled = re.sub(r"E(-?[\d.]+)", lambda m: f"E{float(m.group(1)) * 0.9:.5f}", good)
    report = check_gcode(scaled, track_mesh, d300)
    assert any("extruded volume" in f and "-10" in f for f in report.failures), report.failures


def test_extruding_before_the_bed_is_waited_for_fails(good, track_mesh, d300):
    no_wait = good.replace("M190 S60\n", "")
    report = check_gcode(no_wait, track_mesh, d300)
    assert any("bed is not waited" in f for f in report.failures), report.failures
    cold = good.replace("M109 S210\n", "M109 S150\n")
    report = check_gcode(cold, track_mesh, d300)
    assert any("nozzle waits for 150" in f for f in report.failures), report.failures


def test_a_move_outside_the_build_volume_fails(good, track_mesh, d300):
    bad = good.replace(";LAYER:3\n", ";LAYER:3\nG0 X320 Y10\n", 1)
    report = check_gcode(bad, track_mesh, d300)
    assert any("outside the 300 x 300 x 400 mm build volume" in f for f in report.failures), report.failures


def test_the_wrong_part_fails(good, edge_mesh, d300):
    report = check_gcode(good, edge_mesh, d300)
    assert not report.ok


def test_a_file_with_no_moves_fails(track_mesh, d300):
    report = check_gcode("; nothing here\nM104 S0\n", track_mesh, d300)
    assert not report.ok and report.failures == ["the G-code has no moves"]
