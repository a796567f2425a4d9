"""Reply parsing, table-driven over strings real firmware prints."""

from __future__ import annotations

import pytest

from services.printer.protocol import ReplyKind, classify, clean, command_code, frame
from services.printer.protocol.framing import checksum, is_long_running
from services.printer.protocol.replies import parse_firmware_info, parse_resend, parse_temperatures


@pytest.mark.parametrize(("line_no", "command", "wire"), [
    (0, "M110 N0", b"N0 M110 N0*125\n"),
    (1, "M115", b"N1 M115*39\n"),
    (71, "G1 X53.289 Y59.444 E0.0123 F1800", b"N71 G1 X53.289 Y59.444 E0.0123 F1800*6\n"),
])
def test_frame(line_no, command, wire):
    assert frame(line_no, command) == wire
    body, cs = wire.rstrip(b"\n").split(b"*")
    assert checksum(body) == int(cs)


@pytest.mark.parametrize(("raw", "wire"), [
    ("G1 X10 Y2 ; move", "G1 X10 Y2"),
    ("  M104 S210  ", "M104 S210"),
    (";LAYER:3", None),
    ("", None),
    ("   \t", None),
    ("M117 Hello;world", "M117 Hello"),
])
def test_clean(raw, wire):
    assert clean(raw) == wire


@pytest.mark.parametrize(("command", "code", "long"), [
    ("G1 X1", "G1", False), ("g01 X1", "G1", False), ("M109 S210", "M109", True),
    ("M190 S60", "M190", True), ("G28", "G28", True), ("G4 P500", "G4", True), ("M400", "M400", True),
    ("G29", "G29", True), ("T0", "T0", False),
])
def test_command_code(command, code, long):
    assert command_code(command) == code
    assert is_long_running(command) is long


@pytest.mark.parametrize(("line", "kind", "line_no", "p", "b"), [
    ("ok", ReplyKind.ok, None, None, None),
    ("ok N10 P15 B3", ReplyKind.ok, 10, 15, 3),  # ADVANCED_OK
    ("ok P15 B3", ReplyKind.ok, None, 15, 3),  # ADVANCED_OK for an unnumbered command
    ("ok 40", ReplyKind.ok, 40, None, None),  # Repetier
    ("Resend: 5", ReplyKind.resend, 5, None, None),  # Marlin
    ("Resend:40", ReplyKind.resend, 40, None, None),  # Repetier, no space
    ("rs 40", ReplyKind.resend, 40, None, None),
    ("rs N40", ReplyKind.resend, 40, None, None),
    ("echo:busy: processing", ReplyKind.busy, None, None, None),
    ("echo:busy: paused for user", ReplyKind.busy, None, None, None),
    ("echo:busy: paused for input", ReplyKind.busy, None, None, None),
    ("busy: processing", ReplyKind.busy, None, None, None),
    ("wait", ReplyKind.wait, None, None, None),
    ("start", ReplyKind.start, None, None, None),
    ("echo:Unknown command: \"G999\"", ReplyKind.echo, None, None, None),
    ("Cap:AUTOREPORT_TEMP:1", ReplyKind.capability, None, None, None),
    ("//action:pause", ReplyKind.other, None, None, None),
])
def test_classify(line, kind, line_no, p, b):
    r = classify(line)
    assert r.kind is kind
    assert r.line_no == line_no
    assert (r.planner_free, r.buffer_free) == (p, b)


@pytest.mark.parametrize(("line", "kind"), [
    ("Error:Line Number is not Last Line Number+1, Last Line: 9", ReplyKind.error_recoverable),
    ("Error:checksum mismatch, Last Line: 9", ReplyKind.error_recoverable),
    ("Error:No Checksum with line number, Last Line: 9", ReplyKind.error_recoverable),
    ("Error:No Line Number with checksum, Last Line: 9", ReplyKind.error_recoverable),
    ("Error: expected line 40 got 41", ReplyKind.error_recoverable),  # Repetier
    ("Error:Checksum mismatch", ReplyKind.error_recoverable),  # Repetier
    ("Error:Printer halted. kill() called!", ReplyKind.error_fatal),
    ("Error:Printer stopped due to errors. Fix the error and use M999 to restart. (Temperature is reset. Set it after restarting)", ReplyKind.error_fatal),
    ("Error:Thermal Runaway, system stopped! Heater_ID: 0", ReplyKind.error_fatal),
    ("Error: Thermal Runaway, system stopped! Heater_ID: bed", ReplyKind.error_fatal),
    ("Error:Heating failed, system stopped! Heater_ID: 0", ReplyKind.error_fatal),
    ("Error:MINTEMP triggered, system stopped! Heater_ID: 0", ReplyKind.error_fatal),
    ("Error:MAXTEMP triggered, system stopped! Heater_ID: bed", ReplyKind.error_fatal),
    ("Error:, system stopped! Heater_ID: 0", ReplyKind.error_fatal),  # the second half of a split line
    ("Error:Some other complaint", ReplyKind.error_other),
])
def test_classify_errors(line, kind):
    assert classify(line).kind is kind


@pytest.mark.parametrize(("line", "tool", "bed", "waiting", "wait_s"), [
    ("ok T:210.00 /210.00 B:60.00 /60.00 @:127 B@:0", (210.0, 210.0), (60.0, 60.0), False, None),
    (" T:210.0 /210.0 B:60.0 /60.0 @:127 B@:0", (210.0, 210.0), (60.0, 60.0), False, None),
    (" T:180.12 /210.00 B:60.00 /60.00 @:127 B@:0 W:?", (180.12, 210.0), (60.0, 60.0), True, None),
    (" T:209.50 /210.00 B:60.00 /60.00 @:64 B@:0 W:7", (209.5, 210.0), (60.0, 60.0), True, 7.0),
    ("T:20.0 /0.0 T0:20.0 /0.0 T1:21.0 /0.0 B:20.0 /0.0 @:0 B@:0", (20.0, 0.0), (20.0, 0.0), False, None),
    ("T0:215.3 /215.0 T1:25.0 /0.0 B:60.1 /60.0", (215.3, 215.0), (60.1, 60.0), False, None),
    ("ok T:22.5 B:21.0", (22.5, None), (21.0, None), False, None),  # old firmware: no targets
])
def test_temperatures(line, tool, bed, waiting, wait_s):
    r = classify(line)
    t = r.temperatures
    assert t is not None
    assert (t.tool.actual, t.tool.target) == tool
    assert (t.bed.actual, t.bed.target) == bed
    assert (t.waiting, t.wait_s) == (waiting, wait_s)


def test_several_tools_are_kept_apart():
    t = parse_temperatures("T0:215.3 /215.0 T1:25.0 /0.0 B:60.1 /60.0 @0:100 @1:0")
    assert t is not None and set(t.heaters) == {"T0", "T1", "B"}
    assert t.heaters["T1"].actual == 25.0


def test_firmware_info():
    info = parse_firmware_info(
        "FIRMWARE_NAME:Marlin 2.1.2.1 (Aug  3 2023 12:00:00) SOURCE_CODE_URL:github.com/MarlinFirmware/Marlin "
        "PROTOCOL_VERSION:1.0 MACHINE_TYPE:Ender-3 V2 EXTRUDER_COUNT:1 UUID:cede2a2f-41a2-4748-9b12-c55c62f367ff")
    assert info["FIRMWARE_NAME"] == "Marlin 2.1.2.1 (Aug  3 2023 12:00:00)"
    assert info["MACHINE_TYPE"] == "Ender-3 V2"
    assert info["EXTRUDER_COUNT"] == "1"
    assert classify("FIRMWARE_NAME:Marlin 2.1 PROTOCOL_VERSION:1.0").kind is ReplyKind.firmware


@pytest.mark.parametrize(("line", "n"), [("Resend: 5", 5), ("Resend:40", 40), ("rs 7", 7), ("ok", None),
                                          ("resend: N12", 12)])
def test_parse_resend(line, n):
    assert parse_resend(line) == n
