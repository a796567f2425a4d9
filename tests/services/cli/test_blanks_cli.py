"""``keyprint blanks`` as a user runs it: a subprocess, on SQLite and on Postgres."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest


def keyprint(env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args],
        env=env, capture_output=True, text=True, timeout=120,
    )


@pytest.fixture(params=["sqlite", "postgres"])
def env(request, cli_env):
    if request.param == "postgres":
        cli_env["KEYPRINT_DATABASE_URL"] = request.getfixturevalue("pg_url")
    return cli_env


def _one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for n in needles:
        assert n in lines[0]


def test_list_show_add_remove(env, tmp_path: Path):
    listed = keyprint(env, "blanks", "list")
    assert listed.returncode == 0, listed.stderr
    for name in ("TRK-A", "TRK-B", "TRK-C", "KW1", "SC1"):
        assert name in listed.stdout

    shown = json.loads(keyprint(env, "blanks", "show", "SC1").stdout)
    assert shown["cut"] == "edge" and shown["bitting"]["macs"] == 7

    cv2.imwrite(str(tmp_path / "ref.jpg"), np.full((50, 80, 3), 128, np.uint8))
    (tmp_path / "new.json").write_text(json.dumps({
        "name": "TRK-Z", "cut": "track", "length": 31.0, "width": 8.8, "thickness": 2.4,
        "rib_thickness": 1.1, "handle": {"length": 24.0, "width": 21.0}, "division": 27.0,
        "reference_image": "ref.jpg", "manufacturer": "test", "notes": "added by a test",
    }))
    added = keyprint(env, "blanks", "add", str(tmp_path / "new.json"))
    assert added.returncode == 0, added.stderr
    as_json = json.loads(keyprint(env, "blanks", "list", "--json").stdout)
    z = next(b for b in as_json if b["name"] == "TRK-Z")
    assert z["division"] == 27.0 and z["reference_image"] == "blanks/TRK-Z.jpg"
    assert (Path(env["KEYPRINT_DATA_DIR"]) / "blanks" / "TRK-Z.jpg").is_file()

    _one_line_error(keyprint(env, "blanks", "add", str(tmp_path / "new.json")), "already exists")
    assert keyprint(env, "blanks", "remove", "TRK-Z").returncode == 0
    _one_line_error(keyprint(env, "blanks", "show", "TRK-Z"), "unknown blank 'TRK-Z'", "KW1")


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ('{"name": "X", "cut": "track",', "malformed JSON at line 1"),
        ('{"name": "X", "cut": "track", "length": 30, "width": 8, "thickness": 2,'
         ' "rib_thickness": 3, "handle": {"length": 20, "width": 20}}', "rib_thickness"),
        ('{"name": "X", "cut": "spiral", "length": 30, "width": 8, "thickness": 2,'
         ' "handle": {"length": 20, "width": 20}}', "cut"),
        ('{"name": "X", "cut": "edge", "length": 0, "width": 8, "thickness": 2,'
         ' "handle": {"length": 20, "width": 20}}', "length"),
        ('[1, 2]', "Input should be"),
    ],
)
def test_add_refuses_bad_files(cli_env, tmp_path: Path, content: str, needle: str):
    f = tmp_path / "bad.json"
    f.write_text(content)
    _one_line_error(keyprint(cli_env, "blanks", "add", str(f)), needle)


def test_add_missing_file_and_missing_image(cli_env, tmp_path: Path):
    _one_line_error(keyprint(cli_env, "blanks", "add", str(tmp_path / "nope.json")), "No such file")
    f = tmp_path / "b.json"
    f.write_text(json.dumps({"name": "E1", "cut": "edge", "length": 28, "width": 8.5,
                             "thickness": 2, "handle": {"length": 20, "width": 20},
                             "reference_image": "missing.png"}))
    _one_line_error(keyprint(cli_env, "blanks", "add", str(f)), "missing.png")


def test_usage_errors_are_one_line(cli_env):
    _one_line_error(keyprint(cli_env, "blanks"), "required")
    _one_line_error(keyprint(cli_env, "blanks", "frobnicate"), "invalid choice")
