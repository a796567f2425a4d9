"""``keyprint synth`` as a user runs it: a subprocess writing photo, annotations and truth."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.cli import main
from shared.schemas.annotations import parse_annotations


def keyprint(env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], env=env,
                          capture_output=True, text=True, timeout=120)


def test_writes_the_three_files(cli_env, tmp_path: Path):
    out = tmp_path / "case"
    r = keyprint(cli_env, "synth", "--blank", "SC1", "--seed", "12", "--size", "1600x1200",
                 "--tilt", "20", "--click-sigma", "0.5", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["annotations.json", "photo.jpg", "truth.json"]
    img = cv2.imdecode(np.fromfile(out / "photo.jpg", np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (1200, 1600, 3)
    ann = parse_annotations((out / "annotations.json").read_text())
    truth = json.loads((out / "truth.json").read_text())
    assert ann.blank == "SC1" and truth["blank"] == "SC1"
    assert truth["camera"]["tilt_deg"] == pytest.approx(20.0)
    assert truth["clicks"]["sigma_px"] == 0.5
    assert len(truth["code"]["upper"]) == 5
    assert "code" in r.stdout and str(out) in r.stdout


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_unknown_blank_lists_the_known_ones(cli_env, tmp_path: Path):
    r = keyprint(cli_env, "synth", "--blank", "NOPE", "--seed", "1", "-o", str(tmp_path / "x"))
    assert r.returncode == 2
    assert "NOPE" in _one_line(r.stderr) and "TRK-A" in r.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("args,needle", [
    (["--size", "4000by3000"], "--size"),
    (["--size", "100x80"], "too small"),
    (["--size", "20000x10000"], "megapixels"),
    (["--tilt", "75"], "--tilt"),
    (["--click-sigma", "-1"], "--click-sigma"),
    (["--jpeg-quality", "0"], "--jpeg-quality"),
    (["--width", "1600"], "--height"),
])
def test_bad_input_is_one_line_and_exit_2(args, needle, tmp_path: Path, capsys):
    """Checked before the database is opened or anything is drawn."""
    code = main(["synth", "--blank", "TRK-A", "--seed", "1", "-o", str(tmp_path / "o"), *args])
    assert code == 2
    assert needle in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


def test_a_seed_must_be_a_number(tmp_path: Path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["synth", "--blank", "TRK-A", "--seed", "x", "-o", str(tmp_path / "o")])
    assert exc.value.code == 2
    assert "--seed" in _one_line(capsys.readouterr().err)
