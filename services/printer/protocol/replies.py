"""Classify one line received from the firmware into a typed ``Reply``.

Small pure functions, each table-tested over strings real firmware prints (Marlin 2.x, older
Marlin builds, Repetier-style texts). Nothing here keeps state: ``host.HostProtocol`` does.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from enum import StrEnum


class ReplyKind(StrEnum):
    ok = "ok"
    resend = "resend"
    busy = "busy"  # "echo:busy: processing" / "paused for user" / "paused for input"
    wait = "wait"  # NO_TIMEOUTS builds and Repetier: the command buffer is empty
    start = "start"  # boot banner: the firmware has reset
    error_recoverable = "error_recoverable"  # line number / checksum: a resend follows
    error_fatal = "error_fatal"  # the firmware has stopped
    error_other = "error_other"
    temperature = "temperature"  # auto-report or M109/M190 wait report (no "ok")
    firmware = "firmware"  # the M115 FIRMWARE_NAME line
    capability = "capability"  # "Cap:NAME:0|1"
    echo = "echo"
    other = "other"


@dataclass(frozen=True)
class Heater:
    actual: float
    target: float | None = None


@dataclass(frozen=True)
class TemperatureReading:
    """One report: heaters by name (``T``, ``T0``, ``T1``, ``B``, ``C`` …), °C.

    ``wait`` is the ``W:`` field of an M109/M190 report: seconds left of the residency time, or
    ``None`` when it is ``?`` (not yet within the window) or absent (``waiting`` tells which).
    """

    heaters: dict[str, Heater]
    waiting: bool = False
    wait_s: float | None = None

    @property
    def tool(self) -> Heater | None:
        return self.heaters.get("T") or self.heaters.get("T0")

    @property
    def bed(self) -> Heater | None:
        return self.heaters.get("B")


@dataclass(frozen=True)
class Reply:
    kind: ReplyKind
    text: str
    line_no: int | None = None  # N of ADVANCED_OK / Repetier "ok 40", or the Resend line
    planner_free: int | None = None  # ADVANCED_OK P
    buffer_free: int | None = None  # ADVANCED_OK B
    temperatures: TemperatureReading | None = None
    info: dict[str, str] = field(default_factory=dict)  # M115 fields
    capability: tuple[str, bool] | None = None


_NUM = r"-?\d+(?:\.\d+)?"
_HEATER = re.compile(rf"(?<![\w@])([TBCPRA]\d*):\s*({_NUM})(?:\s*/\s*({_NUM}))?")
_WAIT = re.compile(r"\bW:\s*(\?|\d+(?:\.\d+)?)")
_OK = re.compile(r"^ok\b(?:\s+N?(\d+)\b)?(?:.*?\bP(\d+)\b)?(?:.*?\bB(\d+)\b)?", re.I)
_RESEND = re.compile(r"^(?:resend|rs)\b[\s:]*N?[\s:]*(\d+)", re.I)
_FIELD = re.compile(r"([A-Z][A-Z_0-9]*):(.*?)(?=\s+[A-Z][A-Z_0-9]*:|$)")
_CAP = re.compile(r"^Cap:([A-Za-z_0-9]+):\s*([01])\s*$")

# Lowercase fragments, quoted from firmware. Fatal: the firmware has stopped executing.
FATAL_FRAGMENTS = (
    "kill() called",  # "Error:Printer halted. kill() called!"
    "printer halted",
    "printer stopped due to errors",  # "Error:Printer stopped due to errors. Fix the error and use M999 to restart..."
    "thermal runaway",  # "Error:Thermal Runaway, system stopped! Heater_ID: 0"
    "heating failed",  # "Error:Heating failed, system stopped! Heater_ID: 0"
    "mintemp",  # "Error:MINTEMP triggered, system stopped! Heater_ID: 0"
    "maxtemp",  # "Error:MAXTEMP triggered, system stopped! Heater_ID: bed"
    "system stopped",  # the second half when a thermal error is split over two lines
    "emergency stop",
)
# Recoverable: a line was rejected and (normally) a Resend follows.
RECOVERABLE_FRAGMENTS = (
    "line number is not last line number",  # "Error:Line Number is not Last Line Number+1, Last Line: 9"
    "checksum mismatch",  # "Error:checksum mismatch, Last Line: 9" / Repetier "Error:Checksum mismatch"
    "no checksum with line number",  # "Error:No Checksum with line number, Last Line: 9"
    "no line number with checksum",  # "Error:No Line Number with checksum, Last Line: 9"
    "expected line",  # Repetier: "Error:expected line 40 got 41"
    "missing checksum",
    "wrong checksum",
    "format error",  # Repetier "Error:Format error"
)


def parse_temperatures(line: str) -> TemperatureReading | None:
    """``" T:210.00 /210.00 B:60.00 /60.00 @:127 B@:0"`` → heaters T and B; None if no heater."""
    heaters = {m.group(1): Heater(float(m.group(2)), float(m.group(3)) if m.group(3) else None)
               for m in _HEATER.finditer(line)}
    if not heaters:
        return None
    w = _WAIT.search(line)
    if w is None:
        return TemperatureReading(heaters)
    return TemperatureReading(heaters, waiting=True, wait_s=None if w.group(1) == "?" else float(w.group(1)))


def parse_ok(line: str) -> Reply | None:
    """``"ok"``, ``"ok N10 P15 B3"`` (ADVANCED_OK), ``"ok 40"`` (Repetier), ``"ok T:210.0 /210.0 …"``."""
    m = _OK.match(line)
    if m is None:
        return None
    rest = line[2:]
    temps = parse_temperatures(rest) if ":" in rest else None
    return Reply(
        ReplyKind.ok, line,
        line_no=int(m.group(1)) if m.group(1) else None,
        planner_free=int(m.group(2)) if m.group(2) and temps is None else None,
        buffer_free=int(m.group(3)) if m.group(3) and temps is None else None,
        temperatures=temps,
    )


def parse_resend(line: str) -> int | None:
    """``"Resend: 40"``, ``"Resend:40"``, ``"rs 40"``, ``"rs N40"`` → 40."""
    m = _RESEND.match(line)
    return int(m.group(1)) if m else None


def classify_error(text: str) -> ReplyKind:
    """The text after ``Error:`` → fatal, recoverable or other."""
    low = text.lower()
    if any(f in low for f in FATAL_FRAGMENTS):
        return ReplyKind.error_fatal
    if any(f in low for f in RECOVERABLE_FRAGMENTS):
        return ReplyKind.error_recoverable
    return ReplyKind.error_other


def parse_firmware_info(line: str) -> dict[str, str]:
    """The M115 line → ``{"FIRMWARE_NAME": "Marlin 2.1.2.1 (…)", "PROTOCOL_VERSION": "1.0", …}``."""
    return {k: v.strip() for k, v in _FIELD.findall(line.strip())}


def parse_capability(line: str) -> tuple[str, bool] | None:
    """``"Cap:AUTOREPORT_TEMP:1"`` → ``("AUTOREPORT_TEMP", True)``."""
    m = _CAP.match(line.strip())
    return (m.group(1).upper(), m.group(2) == "1") if m else None


def classify(line: str) -> Reply:
    """One received line (without its line ending) → a ``Reply``."""
    s = line.strip()
    low = s.lower()
    if low.startswith("ok"):
        r = parse_ok(s)
        if r is not None:
            return r
    n = parse_resend(s)
    if n is not None:
        return Reply(ReplyKind.resend, s, line_no=n)
    if low.startswith(("echo:busy:", "busy:")):
        return Reply(ReplyKind.busy, s)
    if low == "wait":
        return Reply(ReplyKind.wait, s)
    if low == "start":
        return Reply(ReplyKind.start, s)
    if low.startswith(("error:", "!!", "fatal:")):
        text = s.split(":", 1)[1].strip() if ":" in s else s[2:].strip()
        return Reply(classify_error(text), text)
    if "FIRMWARE_NAME:" in s:
        return Reply(ReplyKind.firmware, s, info=parse_firmware_info(s))
    cap = parse_capability(s)
    if cap is not None:
        return Reply(ReplyKind.capability, s, capability=cap)
    if low.startswith("echo:"):
        return Reply(ReplyKind.echo, s[5:].strip())
    temps = parse_temperatures(s) if re.match(r"^(?:[TBC]\d*:)", s) else None
    if temps is not None:
        return Reply(ReplyKind.temperature, s, temperatures=temps)
    return Reply(ReplyKind.other, s)
