"""``keyprint slice``, ``keyprint gcode check`` and ``keyprint printers profile`` as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
import trimesh

from tests.services.worker.slicer.keys import track_key


def keyprint(env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args], env=env, capture_output=True, text=True, timeout=180
    )


def _one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.fixture(scope="module")
def key_stl(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("key") / "key.stl"
    track_key().export(path)
    return path


@pytest.mark.slow
def test_slice_then_check_with_the_builtin_slicer(cli_env, key_stl, tmp_path):
    out, png, summary = tmp_path / "key.gcode", tmp_path / "layers.png", tmp_path / "summary.json"
    proc = keyprint(cli_env, "slice", str(key_stl), "-o", str(out), "--preview", str(png), "--summary", str(summary))
    assert proc.returncode == 0, proc.stderr
    assert "layers        23 at 0.1 mm" in proc.stdout and "print time" in proc.stdout
    s = json.loads(summary.read_text())
    assert {"layers", "time_s", "filament_mm", "filament_cm3", "filament_g", "bounds", "backend",
            "wall_s", "warnings"} <= set(s)
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] >= 360 and img.shape[1] >= 360 * 3
    check = keyprint(cli_env, "gcode", "check", str(out), str(key_stl))
    assert check.returncode == 0, check.stdout + check.stderr
    assert check.stdout.startswith("PASS")


@pytest.mark.slow
def test_slice_with_prusaslicer_and_json_summary(cli_env, key_stl, tmp_path):
    out = tmp_path / "key.gcode"
    proc = keyprint(cli_env, "slice", str(key_stl), "-o", str(out), "--slicer", "prusaslicer", "--json")
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["backend"] == "prusaslicer" and s["layers"] == 23 and s["time_s"] > 0
    check = keyprint(cli_env, "gcode", "check", str(out), str(key_stl), "--json")
    assert check.returncode == 0 and json.loads(check.stdout)["ok"], check.stdout


@pytest.mark.slow
def test_a_failed_check_exits_1_listing_the_failures(cli_env, key_stl, tmp_path):
    out = tmp_path / "key.gcode"
    assert keyprint(cli_env, "slice", str(key_stl), "-o", str(out)).returncode == 0
    out.write_text(out.read_text().replace("M190 S60\n", ""))
    check = keyprint(cli_env, "gcode", "check", str(out), str(key_stl))
    assert check.returncode == 1
    assert check.stdout.startswith("FAIL") and "bed is not waited" in check.stdout


@pytest.mark.parametrize(
    "content, needle",
    [(b"", "empty"), (b"definitely not a mesh " * 20, "not an STL"), (None, "no such file")],
)
def test_bad_stl_files_exit_2_with_one_line(cli_env, tmp_path, content, needle):
    stl = tmp_path / "bad.stl"
    if content is not None:
        stl.write_bytes(content)
    _one_line_error(keyprint(cli_env, "slice", str(stl), "-o", str(tmp_path / "k.gcode")), needle)
    assert not (tmp_path / "k.gcode").exists()


def test_a_part_larger_than_the_bed_exits_2(cli_env, tmp_path):
    big = tmp_path / "big.stl"
    trimesh.creation.box([350, 20, 5]).export(big)
    _one_line_error(keyprint(cli_env, "slice", str(big), "-o", str(tmp_path / "k.gcode")), "does not fit")


@pytest.mark.slow
def test_an_open_mesh_is_repaired_with_a_warning_or_refused(cli_env, tmp_path):
    box = trimesh.creation.box([20, 10, 3])
    holed = tmp_path / "holed.stl"
    trimesh.Trimesh(box.vertices, box.faces[1:], process=False).export(holed)
    proc = keyprint(cli_env, "slice", str(holed), "-o", str(tmp_path / "k.gcode"))
    assert proc.returncode == 0, proc.stderr
    assert "warning: holed.stl: the mesh was not watertight; repaired" in proc.stdout
    half = tmp_path / "half.stl"
    trimesh.Trimesh(box.vertices, box.faces[:6], process=False).export(half)
    _one_line_error(keyprint(cli_env, "slice", str(half), "-o", str(tmp_path / "h.gcode")), "not watertight")


@pytest.mark.slow
def test_bad_options_exit_2(cli_env, key_stl, tmp_path):
    out = str(tmp_path / "k.gcode")
    _one_line_error(keyprint(cli_env, "slice", str(key_stl), "-o", out, "--layer-height", "0"), "layer_height_mm")
    _one_line_error(keyprint(cli_env, "slice", str(key_stl), "-o", out, "--printer", "X9"), "no printer profile named 'X9'")
    _one_line_error(keyprint(cli_env, "slice", str(key_stl), "-o", out, "--position", "5,5"), "leaves the")


@pytest.mark.slow
def test_profiles_show_set_and_refuse_bad_edits(cli_env):
    shown = keyprint(cli_env, "printers", "profile", "show")
    assert shown.returncode == 0, shown.stderr
    d300 = json.loads(shown.stdout)
    assert d300["name"] == "D300" and d300["nozzle_diameter_mm"] == 0.4 and "bed_x_mm" in d300["estimates"]
    ok = keyprint(cli_env, "printers", "profile", "set", "D300", "bed_x_mm=220", "z_hop_mm=0.3")
    assert ok.returncode == 0, ok.stderr
    after = json.loads(keyprint(cli_env, "printers", "profile", "show", "D300").stdout)
    assert after["bed_x_mm"] == 220 and after["z_hop_mm"] == 0.3
    assert "bed_x_mm" not in after["estimates"]  # a measured value is no longer an estimate
    _one_line_error(keyprint(cli_env, "printers", "profile", "set", "D300", "colour=red"), "unknown", "colour")
    _one_line_error(keyprint(cli_env, "printers", "profile", "set", "D300", "nozzle_temp_c=900"), "nozzle_temp_c")
    _one_line_error(keyprint(cli_env, "printers", "profile", "set", "D300", "bed_x_mm=wide"), "bed_x_mm")
    _one_line_error(keyprint(cli_env, "printers", "profile", "set", "D300", "novalue"), "key=value")
    _one_line_error(keyprint(cli_env, "printers", "profile", "set", "K1", "bed_x_mm=200"), "no printer profile")
    listed = keyprint(cli_env, "printers", "profile", "list")
    assert listed.stdout.startswith("D300") and "(default) 220 x 300 x 400 mm" in listed.stdout


@pytest.mark.slow
def test_estimate_any_gcode(cli_env, key_stl, tmp_path):
    out = tmp_path / "key.gcode"
    assert keyprint(cli_env, "slice", str(key_stl), "-o", str(out)).returncode == 0
    proc = keyprint(cli_env, "gcode", "estimate", str(out))
    assert proc.returncode == 0 and "junction_deviation" in proc.stdout
