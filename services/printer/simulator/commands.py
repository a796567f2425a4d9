"""G/M-code handlers of the simulated Marlin, as generators run by ``MarlinCore``.

A handler yields what it waits for (``("until", t)``, ``("planner_room",)``,
``("planner_empty",)``, ``("user",)``) and returns when the command is done; the core then
sends the ``ok``. Times are real seconds: simulated durations are divided by the time scale.
"""

from __future__ import annotations

import re
from collections.abc import Generator
from typing import Any

from .core import FIRMWARE_LINE  # noqa: F401  (re-exported for tests)

_WORD = re.compile(r"([A-Za-z])\s*(-?\d*\.?\d+)")
CAPABILITIES = (
    ("SERIAL_XON_XOFF", 0), ("BINARY_FILE_TRANSFER", 0), ("EEPROM", 1), ("VOLUMETRIC", 1),
    ("AUTOREPORT_POS", 0), ("AUTOREPORT_TEMP", None), ("PROGRESS", 0), ("PRINT_JOB", 1),
    ("AUTOLEVEL", 0), ("RUNOUT", 0), ("Z_PROBE", 0), ("LEVELING_DATA", 0), ("BUILD_PERCENT", 0),
    ("SOFTWARE_POWER", 0), ("TOGGLE_LIGHTS", 0), ("CASE_LIGHT_BRIGHTNESS", 0),
    ("EMERGENCY_PARSER", None), ("HOST_ACTION_COMMANDS", 0), ("PROMPT_SUPPORT", 0),
    ("SDCARD", 0), ("REPEAT", 0), ("SD_WRITE", 0), ("AUTOREPORT_SD_STATUS", 0),
    ("LONG_FILENAME", 0), ("THERMAL_PROTECTION", 1), ("MOTION_MODES", 0), ("ARCS", 1),
    ("BABYSTEPPING", 0), ("CHAMBER_TEMPERATURE", 0), ("COOLER_TEMPERATURE", 0), ("MEATPACK", 0),
)
INSTANT = frozenset({
    "G21", "G90", "G91", "G92", "M17", "M18", "M84", "M82", "M83", "M106", "M107", "M117", "M73",
    "M75", "M76", "M77", "M201", "M203", "M204", "M205", "M220", "M221", "M302", "M500", "M501",
    "M503", "M900", "M999", "T0", "M108", "M410", "M104", "M140", "M155", "M113", "M110", "M115",
    "M105", "M114", "M851", "M420", "G80", "M862", "M907",
})
TEMP_RESIDENCY_S = 10.0  # Marlin TEMP_RESIDENCY_TIME / TEMP_BED_RESIDENCY_TIME
TEMP_WINDOW_C = 1.0
HOMING_S = 3.0


_CODE = re.compile(r"^\s*([GMTgmt])\s*(\d+)")


def words(text: str) -> tuple[str, dict[str, float]]:
    """``"G1 X10 Y-2.5 F1200"`` → ``("G1", {"X": 10.0, "Y": -2.5, "F": 1200.0})``.

    Like Marlin's parser the command letter must come first: ``"6 G0 X1"`` (a fragment of a
    flushed line) is an unknown command, not a move."""
    m = _CODE.match(text)
    if m is None:
        return "", {}
    code = f"{m.group(1).upper()}{int(m.group(2))}"
    return code, {k.upper(): float(v) for k, v in _WORD.findall(text[m.end():])}


HANDLED = frozenset({"G0", "G1", "G2", "G3", "G28", "G4", "M400", "M0", "M1", "M109", "M190", "M112"}) | INSTANT


def is_known(text: str) -> bool:
    """Would Marlin run this, or answer ``Unknown command`` (a fragment such as ``6`` left of a
    flushed line, which is why the ``--log`` records only known commands)?"""
    return words(text)[0] in HANDLED


def run_command(sim: Any, cmd: Any) -> Generator[tuple, None, None]:
    code, w = words(cmd.text)
    scale = sim.config.time_scale
    instant = sim.config.instant
    if code in ("G0", "G1", "G2", "G3"):
        seconds = sim.kin.move(w)
        if code in ("G2", "G3"):
            seconds *= 1.3  # an arc is longer than its chord
        if not instant:
            while len(sim._planner) >= sim.config.planner_blocks:
                yield ("planner_room",)
            sim._add_block(seconds / scale)
        return
    if code == "G28":
        if not instant:
            yield ("planner_empty",)
            yield ("until", sim._now + HOMING_S / scale)
        sim.kin.set_position({"X": 0.0, "Y": 0.0, "Z": 0.0})
        return
    if code == "G4":
        seconds = w.get("S", 0.0) + w.get("P", 0.0) / 1000.0
        if not instant:
            yield ("planner_empty",)
            if seconds > 0:
                yield ("until", sim._now + seconds / scale)
        return
    if code == "M400":
        if not instant:
            yield ("planner_empty",)
        return
    if code in ("M0", "M1"):
        sim._user_wait = True
        yield ("user",)
        return
    if code in ("M109", "M190"):
        heater = sim.hotend if code == "M109" else sim.bed
        target = w.get("S", w.get("R"))
        if target is not None:
            heater.target = target
        if instant:
            heater.settle()
            return
        cooling_too = "R" in w
        yield from _wait_for_heater(sim, heater, cooling_too)
        return
    if code == "M104":
        if "S" in w:
            sim.hotend.target = w["S"]
        return
    if code == "M140":
        if "S" in w:
            sim.bed.target = w["S"]
        return
    if code == "M105":
        sim._out("ok " + sim.temperature_line())
        return
    if code == "M155":
        sim._autoreport_s = w.get("S", 0.0)
        sim._autoreport_next = sim._now + sim._autoreport_s
        return
    if code == "M113":
        sim._keepalive_s = max(0.5, w.get("S", 2.0))
        return
    if code == "M110":
        sim._last_n = int(w.get("N", 0))
        return
    if code == "M114":
        k = sim.kin
        sim._out(f"X:{k.x:.2f} Y:{k.y:.2f} Z:{k.z:.2f} E:{k.e:.2f} Count X:0 Y:0 Z:0")
        return
    if code == "M115":
        sim._out(FIRMWARE_LINE)
        for name, value in CAPABILITIES:
            if value is None:
                value = int(sim.config.autoreport_temp if name == "AUTOREPORT_TEMP" else sim.config.emergency_parser)
            sim._out(f"Cap:{name}:{value}")
        return
    if code == "M112":
        sim._kill("Printer halted. kill() called!")
        return
    if code in ("G90", "G91"):
        sim.kin.relative = code == "G91"
        return
    if code in ("M82", "M83"):
        sim.kin.relative_e = code == "M83"
        return
    if code == "G92":
        sim.kin.set_position(w)
        return
    if code == "M204":
        sim.kin.accel = w.get("S", w.get("P", sim.kin.accel))
        return
    if code in INSTANT:
        return
    sim._out(f'echo:Unknown command: "{cmd.text}"')
    return
    yield  # pragma: no cover  (makes this a generator)


def _wait_for_heater(sim: Any, heater: Any, cooling_too: bool) -> Generator[tuple, None, None]:
    """M109/M190: a temperature report with ``W:`` every second until within the window for the
    residency time (simulated seconds). ``M109 S`` waits only when heating, ``R`` also cooling."""
    if heater.target <= 0 or (not cooling_too and heater.actual >= heater.target - TEMP_WINDOW_C):
        return
    scale = sim.config.time_scale
    tick = min(1.0, max(0.01, 0.25 / scale))
    next_report = sim._now
    settled_at: float | None = None
    while True:
        if sim.killed:
            return
        near = abs(heater.actual - heater.target) <= TEMP_WINDOW_C
        if near and settled_at is None:
            settled_at = sim._now
        left = None if settled_at is None else TEMP_RESIDENCY_S - (sim._now - settled_at) * scale
        if left is not None and left <= 0:
            return
        if sim._now + 1e-9 >= next_report:  # the same tolerance as the core's "until"
            next_report = sim._now + 1.0
            sim._out(" " + sim.temperature_line() + " W:" + ("?" if left is None else str(int(left + 0.999))))
        sim._busy_next = None  # Marlin's temperature reports are the keepalive during waits
        yield ("until", min(next_report, sim._now + tick))
