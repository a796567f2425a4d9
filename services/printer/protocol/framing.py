"""Line framing for the Marlin host protocol: ``N<n> <command>*<checksum>\\n``.

Marlin checks every numbered line: N must be the last N + 1 (except on a line holding M110) and
the checksum is the XOR of every byte before ``*``, the ``N<n> `` prefix included, in decimal.
Comments (``;`` to the end of the line) and blank lines never go on the wire.
"""

from __future__ import annotations

import re

MAX_CMD_SIZE = 96  # Marlin's MAX_CMD_SIZE: a longer line is truncated and fails its checksum

# Commands that may legitimately keep the firmware silent (apart from busy/temperature chatter)
# for a long time: heating waits, homing, probing, dwell, waiting for the planner.
LONG_RUNNING = frozenset(
    {"G28", "G29", "G30", "G32", "G33", "G34", "G4", "G76", "M109", "M190", "M191", "M116",
     "M400", "M303", "M600", "M0", "M1", "M226", "M48"}
)

_CODE = re.compile(r"^\s*([GMT])0*(\d+)", re.I)


def checksum(data: bytes) -> int:
    """XOR of every byte: ``checksum(b"N0 M110 N0") == 125``."""
    c = 0
    for b in data:
        c ^= b
    return c


def frame(line_no: int, command: str) -> bytes:
    """``frame(1, "M115") == b"N1 M115*39\\n"``: the bytes written for numbered line ``line_no``."""
    body = f"N{line_no} {command}".encode()
    return body + b"*" + str(checksum(body)).encode() + b"\n"


def clean(raw: str) -> str | None:
    """A file line as it goes on the wire: comment and surrounding whitespace stripped, or None.

    ``clean("G1 X10 ; move") == "G1 X10"``; ``clean("; LAYER:3") is None``.
    """
    i = raw.find(";")
    text = (raw if i < 0 else raw[:i]).strip()
    return text or None


def command_code(command: str) -> str | None:
    """The normalised G/M/T code of a command: ``command_code("g01 X1") == "G1"``."""
    m = _CODE.match(command)
    return f"{m.group(1).upper()}{int(m.group(2))}" if m else None


def is_long_running(command: str) -> bool:
    return command_code(command) in LONG_RUNNING
