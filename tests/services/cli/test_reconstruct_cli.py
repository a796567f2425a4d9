"""``keyprint reconstruct`` as a user runs it: a subprocess, its exit code, its stdout and stderr."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import cv2
import pytest
import trimesh

from tests.conftest import REPO
from tests.services.worker.reconstruct.conftest import seeded_blanks
from tests.services.worker.reconstruct.drawn import draw_photo

OUTPUTS = {"key.stl", "points.ply", "curves.json", "rectified.png", "overlay.png", "report.json"}


def run(args: list, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", "reconstruct", *map(str, args)],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=120,
    )


@pytest.fixture
def case(tmp_path: Path) -> dict:
    """A drawn TRK-A photo, its annotations and its blank file, all valid."""
    blank = seeded_blanks()["TRK-A"]
    d = draw_photo(blank, size=(480, 360))
    photo = tmp_path / "photo.jpg"
    photo.write_bytes(cv2.imencode(".jpg", d.image)[1].tobytes())
    ann = json.loads(d.annotations.model_dump_json())
    blank_file = tmp_path / "blank.json"
    blank_file.write_text(blank.model_dump_json())
    return {"dir": tmp_path, "photo": photo, "ann": ann, "blank_file": blank_file, "out": tmp_path / "out"}


def write_ann(case: dict, ann: dict | str) -> Path:
    p = case["dir"] / "ann.json"
    p.write_text(ann if isinstance(ann, str) else json.dumps(ann))
    return p


def assert_refused(result: subprocess.CompletedProcess, *needles: str, out: Path) -> None:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("keyprint: error: ")
    assert "Traceback" not in result.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    assert not out.exists() or not any(out.iterdir()), list(out.iterdir())


@pytest.mark.slow
def test_reconstructs_with_the_blank_from_the_database(case, cli_env):
    r = run([case["photo"], write_ann(case, case["ann"]), "-o", case["out"]], cli_env)
    assert r.returncode == 0, r.stderr
    assert f"to {case['out']}" in r.stdout and "TRK-A (track)" in r.stdout and "watertight" in r.stdout
    assert {p.name for p in case["out"].iterdir()} == OUTPUTS
    assert trimesh.load(case["out"] / "key.stl").is_watertight
    report = json.loads((case["out"] / "report.json").read_text())
    assert report["blank"]["name"] == "TRK-A"


def test_blank_file_and_px_per_mm(case, cli_env):
    blank = json.loads(case["blank_file"].read_text())
    blank["name"] = "MY-TRACK"
    case["blank_file"].write_text(json.dumps(blank))
    r = run([case["photo"], write_ann(case, case["ann"]), "-o", case["out"], "--blank-file",
             case["blank_file"], "--px-per-mm", "12.5"], cli_env)
    assert r.returncode == 0, r.stderr
    report = json.loads((case["out"] / "report.json").read_text())
    assert report["px_per_mm"] == 12.5 and report["blank"]["name"] == "MY-TRACK"
    assert "keyprint: warning: the annotations name blank 'TRK-A'" in r.stderr


def _bomb_png() -> bytes:
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", 12_000, 10_000, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


def _set(ann: dict, path: str, value) -> dict:
    ann = json.loads(json.dumps(ann))
    *parents, last = path.split(".")
    node = ann
    for p in parents:
        node = node[p]
    if value is _DELETE:
        del node[last]
    else:
        node[last] = value
    return ann


_DELETE = object()


def _corners(case, o, p, r, q):
    return _set(case["ann"], "corners", {"O": o, "P": p, "R": r, "Q": q})


BAD_ANNOTATIONS = {
    "unknown blank": (lambda c: _set(c["ann"], "blank", "NOPE"), ["unknown blank 'NOPE'", "known blanks: ", "KW1", "TRK-A"]),
    "missing corner": (lambda c: _set(c["ann"], "corners.R", _DELETE), ["corner R missing"]),
    "collinear corners": (lambda c: _corners(c, [0, 0], [100, 0], [200, 0], [0, 50]), ["collinear"]),
    "self-intersecting corners": (lambda c: _corners(c, [0, 100], [300, 100], [0, 0], [300, 0]), ["self-intersecting"]),
    "tiny corners": (lambda c: _corners(c, [0, 10], [30, 10], [30, 0], [0, 0]), ["only 300 px²"]),
    "curve with one point": (lambda c: _set(c["ann"], "curves.lower", [[100.0, 200.0]]), ["curves.lower has 1 point"]),
    "missing curve": (lambda c: _set(c["ann"], "curves.upper", _DELETE), ["curves.upper is missing"]),
    "point outside the blade": (lambda c: _set(c["ann"], "curves.upper", c["ann"]["curves"]["upper"] + [[5.0, 5.0]]), ["curves.upper[", "outside the blade"]),
    "upper below lower": (lambda c: _set(_set(c["ann"], "curves.upper", c["ann"]["curves"]["lower"]), "curves.lower", c["ann"]["curves"]["upper"]), ["upper curve lies below its lower curve at x ="]),
    "wrong type in annotations": (lambda c: _set(c["ann"], "corners.O", "here"), ["annotations: corners.O"]),
    "unknown field in annotations": (lambda c: _set(c["ann"], "corner", {}), ["annotations: corner"]),
}


@pytest.mark.parametrize("name", list(BAD_ANNOTATIONS))
def test_bad_annotations_are_refused(case, cli_env, name):
    make, needles = BAD_ANNOTATIONS[name]
    # the blank file spares a database per test; the unknown blank needs the database's list
    blank = [] if name == "unknown blank" else ["--blank-file", case["blank_file"]]
    r = run([case["photo"], write_ann(case, make(case)), "-o", case["out"], *blank], cli_env)
    assert_refused(r, *needles, out=case["out"])


def test_malformed_annotations_json_says_where(case, cli_env):
    r = run([case["photo"], write_ann(case, '{"blank": "TRK-A",\n  "corners": {"O": [1, 2],,}}'), "-o", case["out"],
             "--blank-file", case["blank_file"]], cli_env)
    assert_refused(r, "malformed JSON at line 2, column 27", out=case["out"])


def test_missing_annotations_file(case, cli_env):
    r = run([case["photo"], case["dir"] / "absent.json", "-o", case["out"], "--blank-file", case["blank_file"]], cli_env)
    assert_refused(r, "annotations", "absent.json", "No such file", out=case["out"])


BAD_PHOTOS = {
    "not an image": (b"hello, I am a text file\n", ["photo is not a readable image"]),
    "empty": (b"", ["photo: the file is empty"]),
    "over 100 megapixels": (_bomb_png(), ["12000 x 10000 px (120.0 megapixels), over the limit of 100 megapixels"]),
}


@pytest.mark.parametrize("name", list(BAD_PHOTOS))
def test_bad_photos_are_refused(case, cli_env, name):
    data, needles = BAD_PHOTOS[name]
    bad = case["dir"] / "bad.png"
    bad.write_bytes(data)
    r = run([bad, write_ann(case, case["ann"]), "-o", case["out"], "--blank-file", case["blank_file"]], cli_env)
    assert_refused(r, *needles, out=case["out"])


def test_truncated_photo_is_refused(case, cli_env):
    data = case["photo"].read_bytes()
    bad = case["dir"] / "cut.jpg"
    bad.write_bytes(data[: len(data) // 2])
    r = run([bad, write_ann(case, case["ann"]), "-o", case["out"], "--blank-file", case["blank_file"]], cli_env)
    assert_refused(r, "photo", "corrupt or truncated", out=case["out"])


def test_missing_photo(case, cli_env):
    r = run([case["dir"] / "absent.jpg", write_ann(case, case["ann"]), "-o", case["out"], "--blank-file", case["blank_file"]], cli_env)
    assert_refused(r, "absent.jpg", "no such file", out=case["out"])


def test_megapixel_limit_comes_from_the_settings(case, cli_env):
    env = dict(cli_env, KEYPRINT_MAX_MEGAPIXELS="0.1")
    r = run([case["photo"], write_ann(case, case["ann"]), "-o", case["out"], "--blank-file", case["blank_file"]], env)
    assert_refused(r, "over the limit of 0.1 megapixels", out=case["out"])


@pytest.mark.parametrize("value, needle", [("0", "px_per_mm must be a positive number"),
                                           ("5000", "--px-per-mm 5000 would make a")])
def test_bad_px_per_mm(case, cli_env, value, needle):
    r = run([case["photo"], write_ann(case, case["ann"]), "-o", case["out"], "--blank-file",
             case["blank_file"], "--px-per-mm", value], cli_env)
    assert_refused(r, needle, out=case["out"])


def test_bad_blank_file(case, cli_env):
    blank = json.loads(case["blank_file"].read_text())
    blank["rib_thickness"] = 9.0
    case["blank_file"].write_text(json.dumps(blank))
    r = run([case["photo"], write_ann(case, case["ann"]), "-o", case["out"], "--blank-file", case["blank_file"]], cli_env)
    assert_refused(r, "blank file", "rib_thickness (9.0) must be less than thickness", out=case["out"])


def test_outdir_that_is_a_file(case, cli_env):
    case["out"].write_text("not a directory")
    r = run([case["photo"], write_ann(case, case["ann"]), "-o", case["out"], "--blank-file", case["blank_file"]], cli_env)
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "exists and is not a directory" in r.stderr and "Traceback" not in r.stderr
    assert case["out"].read_text() == "not a directory"


@pytest.mark.slow
def test_earlier_outputs_survive_a_failed_run(case, cli_env):
    assert run([case["photo"], write_ann(case, case["ann"]), "-o", case["out"], "--blank-file", case["blank_file"]], cli_env).returncode == 0
    before = {p.name: p.read_bytes() for p in case["out"].iterdir()}
    r = run([case["photo"], write_ann(case, _set(case["ann"], "corners.O", _DELETE)), "-o", case["out"],
             "--blank-file", case["blank_file"]], cli_env)
    assert r.returncode == 2
    assert {p.name: p.read_bytes() for p in case["out"].iterdir()} == before


def test_auto_curves_trace_a_track_blank(case, cli_env):
    ann = write_ann(case, {"blank": "TRK-A", "corners": case["ann"]["corners"]})
    r = run([case["photo"], ann, "-o", case["out"], "--blank-file", case["blank_file"], "--auto", "curves"], cli_env)
    assert r.returncode == 0, r.stderr
    assert "lower found without clicks" in r.stdout and "upper found without clicks" in r.stdout
    vision = json.loads((case["out"] / "report.json").read_text())["vision"]
    assert {a["method"] for a in vision["auto"].values()} == {"trace"}
