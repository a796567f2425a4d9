"""``keyprint demo`` (what ``make run`` does), run as a user would, with a fast simulated printer.

The fast printer runs its motion 400x real time on a 250000-baud line: at the D300's 115200 the
example's 10,000 lines take half a minute on the wire alone.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.harness import REPO, free_port


@pytest.mark.slow
def test_the_demo_prints_the_example_key_and_says_where_everything_is(cli_env, tmp_path):
    port = free_port()
    r = subprocess.run(
        [sys.executable, "-m", "services.cli", "demo", "--port", str(port), "--time-scale", "400",
         "--sim-baud", "250000", "--exit-when-done", "--timeout", "240"],
        capture_output=True, text=True, env=cli_env, cwd=REPO, timeout=300,
    )
    out = r.stdout
    assert r.returncode == 0, f"{out[-2000:]}\n{r.stderr[-2000:]}"
    assert "submitted job" in out and "approving as operator" in out
    assert "completed: printed in" in out
    if "held for review" in out:  # the example's corners are kept clicks today (see docs/vision.md)
        assert "confirming the suggestion as operator" in out and "confidence" in out
    for stage in ("reconstructing", "slicing", "printing"):
        assert stage in out, f"the demo shows the {stage} stage"
    assert "hotend" in out and "°C" in out, "temperatures are shown while printing"
    data = cli_env["KEYPRINT_DATA_DIR"]
    for name in ("key.stl", "key.gcode", "overlay.png", "report.json"):
        assert name in out
    assert f"{data}/jobs/" in out or "/jobs/" in out
    assert f"http://127.0.0.1:{port}/" in out
    job_dirs = list((tmp_path / "cli-data" / "jobs").iterdir())
    assert len(job_dirs) == 1 and (job_dirs[0] / "key.gcode").stat().st_size > 0


def test_the_demo_refuses_a_busy_port(cli_env, tmp_path):
    import socket

    photo, ann = tmp_path / "p.jpg", tmp_path / "a.json"
    photo.write_bytes(b"\xff\xd8\xff")
    ann.write_text('{"blank": "KW1"}')
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--port", str(port),
                            "--photo", str(photo), "--annotations", str(ann)],
                           capture_output=True, text=True, env=cli_env, cwd=REPO, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"keyprint: error: port {port} on 127.0.0.1 is in use: is a keyprint server already running?"
    ]


def test_the_demo_names_a_missing_example(cli_env, tmp_path):
    r = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--port", str(free_port()),
                        "--photo", str(tmp_path / "none.jpg")],
                       capture_output=True, text=True, env=cli_env, cwd=REPO, timeout=60)
    assert r.returncode == 2 and f"{tmp_path / 'none.jpg'} is missing" in r.stderr


@pytest.mark.parametrize("args", [("--time-scale", "0"), ("--sim-baud", "-1")])
def test_the_demo_refuses_a_printer_that_cannot_run(cli_env, args):
    r = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--port", str(free_port()), *args],
                       capture_output=True, text=True, env=cli_env, cwd=REPO, timeout=60)
    assert r.returncode == 2 and "must be positive" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
