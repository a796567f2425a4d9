"""A user's story: photograph a key, click it, get a printable model as accurate as the clicks.

The photo is synthetic (``keyprint synth``), so the truth is known; the reconstruction runs as
the user runs it (``keyprint reconstruct`` in a subprocess). The deviation bounds follow from
the click noise: sigma = 1 px is 0.022 mm at 45 px/mm; the largest of ~100 clicks is about 3.5
sigma (0.08 mm) and the corners' noise through the homography adds up to about 0.09 mm at the
tip, so 0.25 mm at 45 px/mm leaves a margin without hiding a real error, and the same bound in
pixels is 0.25 * 45 / 18 = 0.63 mm at 18 px/mm.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from services.worker.synth.metrics import curve_deviations

OUTPUTS = {"key.stl", "points.ply", "curves.json", "rectified.png", "overlay.png", "report.json"}
BOUND_MM_PER_PX = 0.25 * 45.0  # the deviation bound times the photo's px/mm: 0.25 mm at 45 px/mm


def keyprint(env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], env=env,
                          capture_output=True, text=True, timeout=300)


def photograph_and_reconstruct(env: dict, tmp: Path, blank: str, seed: int, size: str, tilt: float) -> tuple[dict, dict, Path]:
    shot = tmp / "shot"
    r = keyprint(env, "synth", "--blank", blank, "--seed", str(seed), "--size", size,
                 "--tilt", str(tilt), "-o", str(shot))
    assert r.returncode == 0, r.stderr
    out = tmp / "model"
    r = keyprint(env, "reconstruct", str(shot / "photo.jpg"), str(shot / "annotations.json"), "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert str(out) in r.stdout  # the user is told where the model is
    truth = json.loads((shot / "truth.json").read_text())
    return truth, json.loads((out / "report.json").read_text()), out


def check_model(truth: dict, report: dict, out: Path) -> None:
    assert OUTPUTS <= {p.name for p in out.iterdir()}
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no staging left behind
    mesh = report["mesh"]
    assert mesh["watertight"] is True
    assert abs(mesh["volume_mm3"] - mesh["analytic_volume_mm3"]) <= 0.01 * mesh["analytic_volume_mm3"]
    curves = json.loads((out / "curves.json").read_text())
    assert curves["s"] == 0.02 and len(curves["x"]) == len(truth["x"])
    dev = curve_deviations(curves, truth)
    assert set(dev) == set(truth["curves"])
    bound = BOUND_MM_PER_PX / truth["camera"]["px_per_mm"]
    assert max(dev.values()) <= bound, f"{dev} > {bound:.3f} mm at {truth['camera']['px_per_mm']:.1f} px/mm"


@pytest.mark.slow
def test_a_track_key_photographed_at_12_mp(cli_env, tmp_path: Path):
    truth, report, out = photograph_and_reconstruct(cli_env, tmp_path, "TRK-A", 21, "4000x3000", 25)
    assert truth["cut"] == "track" and report["blank"]["name"] == "TRK-A"
    check_model(truth, report, out)


@pytest.mark.slow
def test_a_pin_tumbler_key_photographed_at_12_mp(cli_env, tmp_path: Path):
    truth, report, out = photograph_and_reconstruct(cli_env, tmp_path, "KW1", 22, "4000x3000", 35)
    assert truth["cut"] == "edge" and set(truth["curves"]) == {"upper"}
    check_model(truth, report, out)


@pytest.mark.slow  # two keyprint processes, each opening the database: about 5 s of CPU
def test_a_double_edge_key_photographed_at_2_mp(cli_env, tmp_path: Path):
    truth, report, out = photograph_and_reconstruct(cli_env, tmp_path, "DBL-A", 23, "1600x1200", 15)
    assert set(truth["curves"]) == {"lower", "upper"}
    check_model(truth, report, out)
