"""``keyprint simulate-printer`` and ``keyprint print`` as a user runs them: real processes, a real pty."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.services.printer.conftest import write_gcode

PY = [sys.executable, "-m", "services.cli"]


@pytest.fixture
def simulator(tmp_path: Path):
    procs: list[subprocess.Popen] = []

    def start(*args: str) -> tuple[subprocess.Popen, str]:
        proc = subprocess.Popen([*PY, "simulate-printer", *args], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        procs.append(proc)
        port = proc.stdout.readline().strip()  # the first line: the port's path
        assert port, proc.stderr.read()
        return proc, port

    yield start
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.mark.slow  # two processes start (a few seconds on a busy machine)
def test_print_completes_with_json_outcome(simulator, tmp_path):
    gcode = tmp_path / "part.gcode"
    commands = write_gcode(gcode, moves=800)
    log = tmp_path / "sim.log"
    sim, port = simulator("--instant", "--baud", "250000", "--log", str(log))
    assert port.startswith("/dev/pts/")
    proc = subprocess.run([*PY, "print", str(gcode), "--port", port, "--baud", "250000", "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    outcome = json.loads(proc.stdout.strip().splitlines()[-1])
    assert outcome["result"] == "completed"
    assert outcome["lines_sent"] == len(commands)
    assert outcome["resends"] == 0 and outcome["elapsed_s"] > 0 and outcome["lines_per_s"] > 0
    sim.send_signal(signal.SIGTERM)
    assert sim.wait(10) == 0
    ran = [c for c in log.read_text().splitlines() if c not in {"M110 N0", "M115", "M155 S2", "M105"}]
    assert ran == commands


@pytest.mark.slow  # two processes start (a few seconds on a busy machine)
def test_failed_print_exits_1_with_the_reason(simulator, tmp_path):
    gcode = tmp_path / "part.gcode"
    write_gcode(gcode, moves=800)
    _, port = simulator("--instant", "--faults", "runaway:200", "--link", str(tmp_path / "printer"))
    proc = subprocess.run([*PY, "print", str(gcode), "--port", str(tmp_path / "printer"), "--mode", "pingpong",
                           "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "Thermal Runaway" in proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1])["result"] == "failed"


def test_a_port_owned_by_another_process(simulator, tmp_path):
    from services.printer.link import SerialLink

    gcode = tmp_path / "part.gcode"
    write_gcode(gcode, moves=100)
    _, port = simulator("--instant")
    owner = SerialLink(port, 115200, on_line=lambda s: None, on_lost=lambda r: None)
    owner.open()  # this test process owns the printer
    try:
        proc = subprocess.run([*PY, "print", str(gcode), "--port", port], capture_output=True, text=True,
                              timeout=60)
    finally:
        owner.close()
    assert proc.returncode == 1
    assert f"owned by another process (pid {os.getpid()})" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(("args", "message"), [
    (["print", "missing.gcode", "--port", "/dev/null"], "no such G-code file"),
    (["simulate-printer", "--faults", "explode:1"], "unknown fault"),
    (["simulate-printer", "--faults", "corrupt:7"], "bad value"),
    (["simulate-printer", "--time-scale", "0"], "must be positive"),
])
def test_bad_input_is_one_line_and_exit_2(args, message, tmp_path):
    proc = subprocess.run([*PY, *args], capture_output=True, text=True, timeout=60, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])})
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
