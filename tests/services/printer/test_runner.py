"""The print runner against the simulated Marlin over a real pty: a user's stories."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from services.printer.runner import PrintRunner, RunnerStatus
from shared.errors import Conflict, UserError
from shared.schemas.job import PrinterState

from .conftest import executed, write_gcode


def wait_for(predicate, timeout: float = 10.0, what: str = "condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = predicate()
        if v:
            return v
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def runners():
    made: list[PrintRunner] = []

    def make(port: str, **kw) -> PrintRunner:
        kw.setdefault("baud", 250000)
        r = PrintRunner(port, **kw)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


@pytest.mark.parametrize("mode", ["window", "pingpong"])
def test_a_print_completes_and_runs_every_line_once(simulated_printer, runners, gcode_file, mode):
    path, commands = gcode_file
    printer = simulated_printer(instant=True)
    statuses: list[RunnerStatus] = []
    runner = runners(printer.path, mode=mode, on_status=statuses.append)
    runner.connect(5)
    st = runner.status()
    assert st.state is PrinterState.operational
    assert st.firmware and st.firmware.startswith("Marlin 2.1")
    assert st.capabilities["AUTOREPORT_TEMP"] and st.capabilities["EMERGENCY_PARSER"]
    runner.start(path)
    outcome = runner.wait(30)
    assert outcome is not None and outcome.result == "completed", outcome
    assert outcome.lines_sent == outcome.lines_total == len(commands)
    assert outcome.resends == 0 and outcome.lines_per_s > 0
    assert executed(printer) == commands
    assert runner.status().state is PrinterState.operational
    done = [s for s in statuses if s.progress is not None]
    assert done[-1].progress.percent == 100.0 and done[-1].progress.layers == 5


def test_status_reports_progress_layers_eta_and_temperatures(simulated_printer, runners, tmp_path):
    path = tmp_path / "slow.gcode"
    write_gcode(path, moves=400, layers=4, estimate="10m 0s")
    printer = simulated_printer(time_scale=40.0)  # heat-ups of about 2 s, moves about 0.1 s
    statuses: list[RunnerStatus] = []
    lock = threading.Lock()

    def on_status(s: RunnerStatus) -> None:
        with lock:
            statuses.append((time.monotonic(), s))

    runner = runners(printer.path, on_status=on_status)
    runner.connect(5)
    runner.start(path)
    outcome = runner.wait(60)
    assert outcome is not None and outcome.result == "completed", outcome
    printing = [(t, s) for t, s in statuses if s.state is PrinterState.printing]
    assert len(printing) >= 3
    gaps = [b[0] - a[0] for a, b in zip(printing, printing[1:], strict=False)]
    assert max(gaps) <= 1.2  # at least once a second
    heating = [s for _, s in printing if s.temperatures.tool.target == 210.0]
    assert heating and any(s.temperatures.tool.actual < 200 for s in heating)  # seen rising
    layers = [s.progress.layer for _, s in printing if s.progress.layer]
    assert layers == sorted(layers) and layers[-1] in (3, 4)
    with_eta = [s.progress for _, s in printing if s.progress.eta_s is not None]
    assert with_eta and with_eta[0].eta_s > with_eta[-1].eta_s
    assert outcome.temperature_max_gap_s <= 2.5


@pytest.mark.slow
def test_temperatures_keep_arriving_during_a_long_stream(simulated_printer, runners, tmp_path):
    path = tmp_path / "long.gcode"
    write_gcode(path, moves=3000, layers=10)
    printer = simulated_printer(instant=True, baud=250000, log=False)
    runner = runners(printer.path)
    runner.connect(5)
    runner.start(path)
    outcome = runner.wait(60)
    assert outcome is not None and outcome.result == "completed"
    assert outcome.elapsed_s > 3
    assert outcome.temperature_samples >= 2
    assert outcome.temperature_max_gap_s is not None and outcome.temperature_max_gap_s <= 2.5  # >= 0.4 Hz


@pytest.mark.slow
def test_without_autoreport_temperatures_are_polled(simulated_printer, runners, tmp_path):
    path = tmp_path / "p.gcode"
    write_gcode(path, moves=1400)
    printer = simulated_printer(instant=True, autoreport_temp=False, baud=115200)
    runner = runners(printer.path, baud=115200)
    runner.connect(5)
    assert runner.status().capabilities["AUTOREPORT_TEMP"] is False
    runner.start(path)
    outcome = runner.wait(60)
    assert outcome is not None and outcome.result == "completed"
    assert outcome.temperature_max_gap_s <= 2.5
    log = Path(printer._log_file.name).read_text().splitlines()
    assert log.count("M105") >= 2


def test_thermal_runaway_fails_the_print_and_heaters_off_is_attempted(simulated_printer, runners, gcode_file):
    path, _ = gcode_file
    printer = simulated_printer(instant=True, faults="runaway:300")
    runner = runners(printer.path)
    runner.connect(5)
    runner.start(path)
    outcome = runner.wait(30)
    assert outcome is not None and outcome.result == "failed"
    assert "Thermal Runaway" in outcome.reason
    assert outcome.end_script == ("M104 S0", "M140 S0")
    st = runner.status()
    assert st.state is PrinterState.error and "Thermal Runaway" in st.error
    with pytest.raises(Conflict):
        runner.start(path)


def test_firmware_reset_mid_print_interrupts_then_operational(simulated_printer, runners, gcode_file):
    path, commands = gcode_file
    printer = simulated_printer(instant=True, faults="reset:400")
    runner = runners(printer.path)
    runner.connect(5)
    runner.start(path)
    outcome = runner.wait(30)
    assert outcome is not None and outcome.result == "interrupted"
    assert "reset" in outcome.reason
    assert outcome.lines_sent < len(commands)
    wait_for(lambda: runner.status().state is PrinterState.operational, what="operational after the reset")
    runner.start(path)  # a new print, from the start: never a silent resume
    assert runner.wait(30).result == "completed"


def test_disconnect_mid_print_interrupts_then_reconnects(simulated_printer, runners, gcode_file):
    path, commands = gcode_file
    printer = simulated_printer(instant=True, faults="disconnect:400,reconnect-after:0.3", link=True)
    runner = runners(printer.path)
    runner.connect(5)
    runner.start(path)
    outcome = runner.wait(30)
    assert outcome is not None and outcome.result == "interrupted"
    assert "lost" in outcome.reason
    wait_for(lambda: runner.status().state is PrinterState.operational, timeout=15,
             what="reconnected and operational")
    assert printer.disconnects == 1
    runner.start(path)
    assert runner.wait(30).result == "completed"


def test_pause_resume(simulated_printer, runners, tmp_path):
    path = tmp_path / "p.gcode"
    commands = write_gcode(path, moves=600)
    printer = simulated_printer(time_scale=60.0)
    runner = runners(printer.path)
    runner.connect(5)
    runner.start(path)
    wait_for(lambda: (runner.status().progress or None) and runner.status().progress.lines_sent > 100,
             timeout=30, what="100 lines sent")
    runner.pause()
    wait_for(lambda: runner.status().state is PrinterState.paused, what="paused")
    time.sleep(0.2)
    sent = runner.status().progress.lines_sent
    time.sleep(0.4)
    assert runner.status().progress.lines_sent == sent  # nothing fed while paused
    assert runner.wait(0) is None
    runner.resume()
    outcome = runner.wait(60)
    assert outcome is not None and outcome.result == "completed"
    assert executed(printer) == commands


def test_cancel_runs_the_end_script(simulated_printer, runners, tmp_path):
    path = tmp_path / "p.gcode"
    commands = write_gcode(path, moves=600)
    printer = simulated_printer(time_scale=60.0)
    runner = runners(printer.path)
    runner.connect(5)
    runner.start(path)
    wait_for(lambda: (runner.status().progress or None) and runner.status().progress.lines_sent > 50,
             timeout=30, what="50 lines sent")
    threading.Thread(target=runner.cancel).start()  # from another thread
    outcome = runner.wait(30)
    assert outcome is not None and outcome.result == "cancelled"
    log = executed(printer)
    assert log[-8:] == ["M104 S0", "M140 S0", "M107", "G91", "G1 Z10 F600", "G90", "G28 X Y", "M84"]
    body = log[:-8]
    assert body == commands[: len(body)] and len(body) < len(commands)  # a prefix, in order
    assert runner.status().state is PrinterState.operational


def test_emergency_stop(simulated_printer, runners, tmp_path):
    path = tmp_path / "p.gcode"
    write_gcode(path, moves=600)
    printer = simulated_printer(time_scale=5.0)
    runner = runners(printer.path)
    runner.connect(5)
    runner.start(path)
    wait_for(lambda: runner.status().state is PrinterState.printing, what="printing")
    time.sleep(0.2)  # heating: M190 is waiting
    runner.emergency_stop()
    outcome = runner.wait(10)
    assert outcome is not None and outcome.result == "cancelled" and "M112" in outcome.reason
    wait_for(lambda: printer.core.killed, timeout=5, what="the firmware killed")
    assert runner.status().state is PrinterState.error


def test_repetier_dialect_over_the_pty(simulated_printer, runners, tmp_path):
    path = tmp_path / "p.gcode"
    commands = write_gcode(path, moves=500)
    printer = simulated_printer(instant=True, dialect="repetier", faults="corrupt:0.003,seed:4")
    runner = runners(printer.path)
    runner.connect(5)
    runner.start(path)
    outcome = runner.wait(60)
    assert outcome is not None and outcome.result == "completed", outcome
    assert executed(printer) == commands


def test_bad_gcode_is_a_user_error(simulated_printer, runners, tmp_path):
    printer = simulated_printer(instant=True)
    runner = runners(printer.path)
    runner.connect(5)
    with pytest.raises(UserError, match="no such G-code file"):
        runner.start(tmp_path / "missing.gcode")
    empty = tmp_path / "empty.gcode"
    empty.write_text("; nothing\n\n")
    with pytest.raises(UserError, match="no G-code commands"):
        runner.start(empty)
    long = tmp_path / "long.gcode"
    long.write_text("M117 " + "x" * 120 + "\n")
    with pytest.raises(UserError, match="longer than"):
        runner.start(long)


@pytest.mark.slow
def test_sliced_key_with_one_percent_of_bytes_corrupted(simulated_printer, runners, tmp_path):
    """The built-in slicer's G-code for a key, 1% of received bytes corrupted (a third of the
    lines hit): every command is executed exactly once, in file order."""
    from services.worker.slicer.pipeline import SliceOptions, slice_mesh
    from shared.schemas.printer_profile import PrinterProfile
    from tests.services.worker.slicer.keys import track_key

    options = SliceOptions(layer_height_mm=0.4, first_layer_height_mm=0.4, skirt_loops=0, infill_density=0.3,
                           top_solid_layers=1, bottom_solid_layers=1)  # fewer lines: the test stays short
    result = slice_mesh(track_key(length=22.0), PrinterProfile(name="d300"), options)
    path = tmp_path / "key.gcode"
    path.write_text(result.gcode)
    commands = [c.split(";")[0].strip() for c in result.gcode.splitlines() if c.split(";")[0].strip()]
    assert len(commands) > 1500 and any(c.startswith("M109") for c in commands)
    printer = simulated_printer(instant=True, faults="corrupt:0.01,seed:2")
    runner = runners(printer.path)
    runner.connect(5)
    runner.start(path)
    outcome = runner.wait(240)
    assert outcome is not None and outcome.result == "completed", outcome
    assert outcome.resends > 100
    assert executed(printer) == commands
