"""A G-code file as a print job: a quick scan (totals, layers, estimate) and the command stream.

Layers come from CuraEngine-style ``;LAYER:n`` comments (reported 1-based from the first one
seen) or, when there are none, PrusaSlicer's ``;LAYER_CHANGE``. The estimate comes from
``; estimated printing time (normal mode) = 1h 2m 3s`` (PrusaSlicer and our slicer) or
``;TIME:3723`` (Cura). Bytes are of the file, so percent matches what an operator sees.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from shared.errors import UserError

from .protocol import Command, clean
from .protocol.framing import MAX_CMD_SIZE

_ESTIMATE = re.compile(r";\s*estimated printing time(?: \(normal mode\))?\s*=\s*(.+)", re.I)
_CURA_TIME = re.compile(r";TIME:(\d+(?:\.\d+)?)\s*$")
_LAYER = re.compile(r";\s*LAYER:(-?\d+)\s*$")
_DURATION_PART = re.compile(r"(\d+(?:\.\d+)?)\s*([dhms])")
MAX_COMMAND_CHARS = MAX_CMD_SIZE - len("N9999999 ") - len("*255") - 1


@dataclass(frozen=True)
class JobLine:
    """Where a command sits in the file: its index among commands, the file offset after it."""

    index: int  # 0-based among commands
    byte_end: int
    layer: int | None


@dataclass(frozen=True)
class GcodeJob:
    path: Path
    lines_total: int  # commands (comments and blank lines excluded)
    bytes_total: int
    layers: int | None
    estimate_s: float | None


def parse_duration(text: str) -> float | None:
    """``"1d 2h 3m 4s"`` → 93784.0; None if nothing parses."""
    parts = _DURATION_PART.findall(text)
    if not parts:
        return None
    unit = {"d": 86400.0, "h": 3600.0, "m": 60.0, "s": 1.0}
    return sum(float(v) * unit[u] for v, u in parts)


def _layer_marker(raw: str) -> tuple[str, int] | None:
    s = raw.strip()
    if not s.startswith(";"):
        return None
    m = _LAYER.match(s)
    if m:
        return ("n", int(m.group(1)))
    if s.upper() == ";LAYER_CHANGE":
        return ("change", 0)
    return None


def scan_gcode(path: Path) -> GcodeJob:
    """Read the file once: count commands and layers, find the estimate, reject unsendable lines."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such G-code file")
    lines = 0
    estimate: float | None = None
    layer_numbers: set[int] = set()
    changes = 0
    with path.open("rb") as f:
        for i, raw_b in enumerate(f, 1):
            raw = raw_b.decode("utf-8", errors="replace")
            if raw.lstrip().startswith(";"):
                if estimate is None:
                    m = _ESTIMATE.match(raw.strip()) or _CURA_TIME.match(raw.strip())
                    if m:
                        estimate = parse_duration(m.group(1)) if m.re is _ESTIMATE else float(m.group(1))
                marker = _layer_marker(raw)
                if marker:
                    if marker[0] == "n":
                        layer_numbers.add(marker[1])
                    else:
                        changes += 1
                continue
            cmd = clean(raw)
            if cmd is None:
                continue
            if len(cmd.encode()) > MAX_COMMAND_CHARS:
                raise UserError(f"{path}:{i}: command longer than {MAX_COMMAND_CHARS} characters "
                                f"(Marlin's MAX_CMD_SIZE is {MAX_CMD_SIZE})")
            if "*" in cmd:
                raise UserError(f"{path}:{i}: the file carries its own checksum ('*'); send plain G-code")
            lines += 1
        size = f.tell()
    if lines == 0:
        raise UserError(f"{path}: no G-code commands in the file")
    layers = len(layer_numbers) if layer_numbers else (changes or None)
    return GcodeJob(path, lines, size, layers, estimate)


def job_commands(job: GcodeJob) -> Iterator[Command]:
    """The commands of the file in order, each tagged with its ``JobLine``."""
    use_numbers: bool | None = None
    base: int | None = None
    layer: int | None = None
    changes = 0
    index = 0
    offset = 0
    with job.path.open("rb") as f:
        for raw_b in f:
            offset += len(raw_b)
            raw = raw_b.decode("utf-8", errors="replace")
            marker = _layer_marker(raw)
            if marker:
                if marker[0] == "n":
                    use_numbers = True
                    base = marker[1] if base is None else min(base, marker[1])
                    layer = marker[1] - base + 1
                elif not use_numbers:
                    changes += 1
                    layer = changes
                continue
            cmd = clean(raw)
            if cmd is None:
                continue
            yield Command(cmd, tag=JobLine(index, offset, layer), kind="job")
            index += 1
