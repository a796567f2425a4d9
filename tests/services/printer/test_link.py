"""The serial link over a real pty: one owner per port, lines in, bytes out, loss detected."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

from services.printer.link import LinkLost, PortBusy, PortUnavailable, SerialLink
from services.printer.protocol import frame


def test_lines_in_and_loss_detected(simulated_printer):
    printer = simulated_printer(instant=True, link=True, faults="disconnect:3,reconnect-after:5")
    got: list[str] = []
    lost = threading.Event()
    reasons: list[str] = []
    link = SerialLink(printer.path, 250000, on_line=got.append, on_lost=lambda r: (reasons.append(r), lost.set()))
    link.open()
    try:
        deadline = time.monotonic() + 5
        while not any(s.startswith("Cap:MEATPACK") for s in got) and time.monotonic() < deadline:
            link.write(frame(0, "M110 N0") + frame(1, "M115"))  # M110 resets the numbering: safe to repeat
            time.sleep(0.5)  # the reader thread delivers lines as they arrive
        assert "ok" in got and any(s.startswith("FIRMWARE_NAME:") for s in got)
        link.write(frame(2, "M105") + frame(3, "G1 X1"))  # the cable is pulled at line 3
        assert lost.wait(5)
        assert "lost" in reasons[0]
        with pytest.raises(LinkLost):
            link.write(frame(4, "G1 X2"))
    finally:
        link.close()


def test_a_second_process_cannot_open_an_owned_port(simulated_printer):
    printer = simulated_printer(instant=True)
    link = SerialLink(printer.path, 250000, on_line=lambda s: None, on_lost=lambda r: None)
    link.open()
    try:
        code = (
            "import sys\n"
            "from services.printer.link import SerialLink, PortBusy\n"
            f"l = SerialLink({printer.path!r}, 250000, on_line=print, on_lost=print)\n"
            "try:\n    l.open()\nexcept PortBusy as e:\n    print(e); sys.exit(3)\n"
            "sys.exit(0)\n")
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
        assert proc.returncode == 3, proc.stderr
        assert "owned by another process" in proc.stdout
        assert f"pid {__import__('os').getpid()}" in proc.stdout
        with pytest.raises(PortBusy):  # and within one process too
            SerialLink(printer.path, 250000, on_line=print, on_lost=print).open()
    finally:
        link.close()
    again = SerialLink(printer.path, 250000, on_line=lambda s: None, on_lost=lambda r: None)
    again.open()  # released on close
    again.close()


def test_missing_port_is_unavailable(tmp_path):
    with pytest.raises(PortUnavailable, match="cannot open"):
        SerialLink(str(tmp_path / "ttyNONE"), 115200, on_line=print, on_lost=print).open()
