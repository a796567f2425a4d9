"""Fixtures for the printer link: simulated Marlin printers on real ptys, and G-code files."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from services.printer.simulator import SimConfig, SimulatedPrinter, parse_faults


def write_gcode(path: Path, moves: int = 1000, layers: int = 5, estimate: str = "2m 30s") -> list[str]:
    """A realistic Marlin print: heat-up header, ``;LAYER:n`` markers, short G1 moves with E.

    Returns the commands as they go on the wire (comments stripped), for comparison with logs.
    """
    lines = ["; generated for the printer-link tests", f"; estimated printing time (normal mode) = {estimate}",
             "M140 S60", "M104 S210", "M190 S60", "M109 S210", "G28", "G90", "M83", "G92 E0"]
    per = max(1, moves // layers)
    for layer in range(layers):
        lines += [f";LAYER:{layer}", f"G1 Z{0.2 * (layer + 1):.2f} F600"]
        for i in range(per):
            a = 2 * math.pi * i / per
            lines.append(f"G1 X{50 + 10 * math.cos(a):.3f} Y{50 + 10 * math.sin(a):.3f} E0.0123 F1800 ; perimeter")
    lines += ["M104 S0", "M140 S0", "M107", "M84"]
    path.write_text("\n".join(lines) + "\n")
    return [ln.split(";")[0].strip() for ln in lines if ln.split(";")[0].strip()]


@pytest.fixture
def gcode_file(tmp_path: Path) -> tuple[Path, list[str]]:
    path = tmp_path / "part.gcode"
    return path, write_gcode(path)


@pytest.fixture
def simulated_printer(tmp_path: Path):
    """``start(faults="", link=False, **SimConfig fields) -> SimulatedPrinter`` (stopped after)."""
    started: list[SimulatedPrinter] = []

    def start(faults: str = "", link: bool = False, log: bool = True, **kw) -> SimulatedPrinter:
        kw.setdefault("baud", 250000)
        config = SimConfig(faults=parse_faults(faults), **kw)
        n = len(started)
        printer = SimulatedPrinter(config, link=tmp_path / f"printer{n}" if link else None,
                                   log_path=tmp_path / f"printer{n}.log" if log else None)
        printer.start()
        started.append(printer)
        return printer

    yield start
    for p in started:
        p.stop()


HOST_COMMANDS = {"M110 N0", "M115", "M155 S2", "M105"}


def executed(printer: SimulatedPrinter) -> list[str]:
    """The simulator's log without the host's own handshake and temperature commands."""
    assert printer._log_file is not None
    printer._log_file.flush()
    text = Path(printer._log_file.name).read_text()
    return [c for c in text.splitlines() if c not in HOST_COMMANDS]
