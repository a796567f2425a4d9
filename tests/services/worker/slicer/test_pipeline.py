"""The built-in slicer's G-code: start and end sequences, layers, extrusion, travel, estimates."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from services.worker.slicer.check import check_gcode
from services.worker.slicer.files import slice_to_file
from services.worker.slicer.gcode_parse import parse_gcode
from services.worker.slicer.motion import estimate_time, parse_duration
from services.worker.slicer.pipeline import SliceOptions, slice_mesh
from shared.errors import UserError


def lines(gcode: str) -> list[str]:
    return gcode.splitlines()


def index(ls: list[str], prefix: str) -> int:
    return next(i for i, ln in enumerate(ls) if ln.startswith(prefix))


def test_start_heats_and_waits_before_homing_and_the_first_extrusion(track_sliced):
    ls = lines(track_sliced.gcode)
    order = [index(ls, c) for c in ("M140 S60", "M104 S210", "M190 S60", "M109 S210", "G28")]
    assert order == sorted(order)
    first_e = next(i for i, ln in enumerate(ls) if re.match(r"G1 X\S+ Y\S+ E", ln))
    assert order[-1] < first_e
    assert "purge" in ls[first_e]


def test_layers_are_marked_counted_and_carry_progress(track_sliced):
    ls = lines(track_sliced.gcode)
    markers = [int(ln.split(":")[1]) for ln in ls if ln.startswith(";LAYER:")]
    assert markers == list(range(23))
    assert f";LAYER_COUNT:{len(markers)}" in ls
    m73 = [ln for ln in ls if ln.startswith("M73")]
    pct = [int(re.search(r"P(\d+)", ln).group(1)) for ln in m73]
    rem = [int(re.search(r"R(\d+)", ln).group(1)) for ln in m73]
    assert pct == sorted(pct) and pct[0] == 0 and pct[-1] == 100
    assert rem == sorted(rem, reverse=True) and rem[-1] == 0


def test_the_fan_starts_on_the_second_layer(track_sliced):
    ls = lines(track_sliced.gcode)
    fan = index(ls, "M106")
    assert index(ls, ";LAYER:1") < fan < index(ls, ";LAYER:2")


def test_the_end_turns_heaters_and_fan_off_parks_and_releases_the_motors(track_sliced):
    ls = lines(track_sliced.gcode)
    tail = ls[index(ls, ";LAYER:22"):]
    for cmd in ("M104 S0", "M140 S0", "M107", "M84"):
        assert any(ln.startswith(cmd) for ln in tail), cmd
    assert index(tail, "M84") > index(tail, "M104 S0")


def test_extrusion_is_width_times_height_times_length_over_the_filament_section(track_sliced, d300):
    p = parse_gcode(track_sliced.gcode)
    area = math.pi * (1.75 / 2) ** 2
    xy = np.linalg.norm(p.end[:, :2] - p.start[:, :2], axis=1)
    for layer, h in ((0, 0.2), (5, 0.1)):
        sel = (p.layer == layer) & (p.de > 0) & (xy > 1.0) & (p.kind == p.kinds.index("Solid infill"))
        width = p.de[sel] * area / (xy[sel] * h)
        np.testing.assert_allclose(width, d300.line_width_mm, rtol=2e-3)  # 3-decimal coordinates


def test_infill_alternates_direction_every_layer(track_sliced):
    p = parse_gcode(track_sliced.gcode)
    solid = p.kinds.index("Solid infill")
    angles = []
    for layer in (3, 4):
        sel = (p.layer == layer) & (p.kind == solid) & (p.de > 0)
        d = p.end[sel, :2] - p.start[sel, :2]
        a = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 180
        angles.append(float(np.median(a)))
    assert sorted(round(a) for a in angles) == [45, 135]


def test_travel_leaving_the_part_retracts(track_sliced, d300):
    ls = lines(track_sliced.gcode)
    retracts = [i for i, ln in enumerate(ls) if re.fullmatch(r"G1 E\S+( F\d+)?", ln)]
    assert len(retracts) > 2 * 23  # at least one retract and one unretract per layer change
    layer1 = ls[index(ls, ";LAYER:1"): index(ls, ";LAYER:2")]
    assert any(re.fullmatch(r"G1 E\S+( F\d+)?", ln) for ln in layer1)


def test_z_hop_lifts_on_retracted_travel(track_mesh, d300):
    r = slice_mesh(track_mesh, d300, SliceOptions(z_hop_mm=0.4))
    ls = lines(r.gcode)
    i = index(ls, ";LAYER:15")  # the groove splits the blade: travel across it retracts
    block = ls[i: index(ls, ";LAYER:16")]
    zs = [float(ln.split("Z")[1].split()[0]) for ln in block if ln.startswith("G1 Z")]
    assert zs[0] == pytest.approx(1.7)
    assert pytest.approx(1.7 + 0.4) in zs[1:] and zs[-1] == pytest.approx(1.7)
    hops = [k for k, ln in enumerate(block) if ln.startswith("G1 Z2.1")]
    within = [k for k in hops if re.fullmatch(r"G1 E\S+( F\d+)?", block[k - 1])]
    assert within, "a travel inside the layer must retract, lift, travel and lower"
    k = within[0]
    assert block[k + 1].startswith("G0 ") and block[k + 2].startswith("G1 Z1.7")


def test_brim_and_no_skirt(track_mesh, d300):
    r = slice_mesh(track_mesh, d300, SliceOptions(skirt_loops=0, brim_width_mm=3.0))
    p = parse_gcode(r.gcode)
    brim = (p.kind == p.kinds.index("Skirt/Brim")) & (p.de > 0)
    assert np.all(p.layer[brim] == 0)
    lo = p.end[brim, :2].min(axis=0)
    part_lo = np.array(r.summary.bounds[0][:2])
    assert np.all(lo > part_lo - 3.0 - 0.3) and np.all(lo < part_lo - 2.0)


def test_header_estimates_in_prusaslicer_and_cura_format_agree_with_the_summary(track_sliced, d300):
    s = track_sliced.summary
    p = parse_gcode(track_sliced.gcode)
    assert parse_duration(p.comments["estimated printing time (normal mode)"]) == pytest.approx(s.time_s, abs=1)
    assert float(p.comments["filament used [mm]"]) == pytest.approx(s.filament_mm, abs=0.01)
    assert float(p.comments["filament used [cm3]"]) == pytest.approx(s.filament_cm3, abs=0.01)
    assert float(p.comments["filament used [g]"]) == pytest.approx(s.filament_g, abs=0.01)
    ls = lines(track_sliced.gcode)
    assert f";TIME:{math.ceil(s.time_s - 0.05)}" in ls or f";TIME:{math.ceil(s.time_s)}" in ls
    assert any(ln.startswith(";Filament used: 0.7") for ln in ls)
    # the header's time is the motion model's time of the very text written
    assert estimate_time(p, d300).total_s == pytest.approx(s.time_s, abs=0.1)
    # the paper printed keys in 12.8-18.3 min; this key at the D300's estimated speeds is close
    assert 10 * 60 < s.time_s < 30 * 60


def test_summary_numbers(track_sliced, track_mesh):
    s = track_sliced.summary
    assert s.layers == 23 and s.backend == "builtin" and s.printer == "D300"
    np.testing.assert_allclose(s.bounds, [[123, 139.5, 0], [177, 160.5, 2.4]], atol=1e-3)
    assert s.filament_g == pytest.approx(s.filament_cm3 * 1.24, rel=1e-3)
    assert s.mesh_volume_cm3 == pytest.approx(track_mesh.volume / 1000, rel=1e-4)
    # the part plus the skirt and purge line
    assert s.mesh_volume_cm3 < s.filament_cm3 < s.mesh_volume_cm3 * 1.1


@pytest.mark.parametrize("mesh_name", ["track_mesh", "edge_mesh"])
def test_the_checker_passes_the_built_in_output(request, mesh_name, d300):
    mesh = request.getfixturevalue(mesh_name)
    r = slice_mesh(mesh, d300)
    report = check_gcode(r.gcode, mesh, d300)
    assert report.ok, report.format()
    assert report.stats["coverage_min"] >= 0.97
    assert abs(report.stats["volume_error"]) < 0.02


def test_sparse_infill_is_solid_at_top_and_bottom(track_mesh, d300):
    r = slice_mesh(track_mesh, d300, SliceOptions(infill_density=0.3))
    p = parse_gcode(r.gcode)
    sparse = p.kind == p.kinds.index("Internal infill")
    layers = set(p.layer[sparse & (p.de > 0)].tolist())
    assert layers and min(layers) >= 4 and max(layers) <= 22 - 5
    report = check_gcode(r.gcode, track_mesh, d300, infill_density=0.3)
    assert report.ok, report.format()
    assert r.summary.filament_cm3 < 0.8 * slice_mesh(track_mesh, d300).summary.filament_cm3


def test_position_and_layer_height_options(track_mesh, d300):
    r = slice_mesh(track_mesh, d300, SliceOptions(position=(80, 60), layer_height_mm=0.2))
    assert r.summary.layers == 12
    np.testing.assert_allclose(np.mean(r.summary.bounds, axis=0)[:2], [80, 60], atol=1e-3)


def test_one_thread_slices_the_same_g_code_as_two(track_mesh, d300, track_sliced):
    """A worker process keeps to its ``worker_threads``; the result must not depend on it."""
    one = slice_mesh(track_mesh, d300, SliceOptions(threads=1))
    assert one.gcode == track_sliced.gcode


def test_slice_to_file_writes_atomically_and_returns_the_summary(track_stl, tmp_path, d300):
    out = tmp_path / "out" / "key.gcode"
    s = slice_to_file(track_stl, out, d300)
    assert out.read_text().startswith("; generated by Keyprint")
    assert s.layers == 23 and s.wall_s > 0
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp file left


def test_a_part_too_big_for_the_bed_is_refused(track_mesh, d300):
    small = d300.model_copy(update={"bed_x_mm": 40.0, "bed_y_mm": 40.0})
    with pytest.raises(UserError, match="does not fit"):
        slice_mesh(track_mesh, small)


def test_unknown_backend(track_stl, tmp_path, d300):
    with pytest.raises(UserError, match="unknown slicer"):
        slice_to_file(track_stl, tmp_path / "k.gcode", d300, backend="cura")
