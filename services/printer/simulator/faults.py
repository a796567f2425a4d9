"""Faults on demand for the simulated printer, parsed from a ``--faults`` SPEC.

SPEC is a comma-separated list of ``name:value`` items:

    corrupt:0.01     replace each received byte with a random other byte with this probability,
                     at most one byte per line, never turning a byte into or out of ``*``, ``;``,
                     CR or LF. What is left is exactly what the XOR checksum and line numbers
                     catch. Left out on purpose: errors that cancel in the XOR, and a lost ``*``
                     in the tail of a line whose ``N`` was flushed, which Marlin would run as an
                     unchecked command; no host can defend against those.
    drop-ok:N        do not send the ok for host line N (repeatable: drop-ok:40,drop-ok:90)
    reset:N | reset:Ts        spontaneous firmware reset at line N or T seconds after boot
    runaway:N | runaway:Ts    thermal runaway on the hotend at line N or T seconds
    disconnect:N | disconnect:Ts   close the port (the USB cable is pulled); it comes back after
                     ``reconnect-after`` seconds (default 0.5) as a fresh pty behind --link
    mute-error:N     line N gets a checksum error with neither Resend nor ok (Repetier-like hosts
                     must recover by their timeout)
    seed:K           random seed for corrupt (default 1)

Line numbers are the host's N of a received line; each line or time fault fires once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from shared.errors import UserError


@dataclass(frozen=True)
class Trigger:
    line: int | None = None
    at_s: float | None = None

    def due(self, line: int | None, t: float) -> bool:
        if self.line is not None:
            return line is not None and line >= self.line
        return self.at_s is not None and t >= self.at_s


@dataclass
class Faults:
    corrupt: float = 0.0
    seed: int = 1
    drop_ok: set[int] = field(default_factory=set)
    mute_error: set[int] = field(default_factory=set)
    reset: Trigger | None = None
    runaway: Trigger | None = None
    disconnect: Trigger | None = None
    reconnect_after_s: float = 0.5


def _trigger(name: str, value: str) -> Trigger:
    try:
        if value.endswith("s"):
            t = float(value[:-1])
            if t < 0:
                raise ValueError
            return Trigger(at_s=t)
        n = int(value)
        if n < 0:
            raise ValueError
        return Trigger(line=n)
    except ValueError:
        raise UserError(f"--faults {name}:{value}: expected a line number or seconds like 2.5s") from None


def parse_faults(spec: str | None) -> Faults:
    """``parse_faults("corrupt:0.01,reset:400")``; raises UserError naming the bad item."""
    f = Faults()
    if not spec:
        return f
    for item in spec.split(","):
        item = item.strip()
        if not item:
            continue
        name, sep, value = item.partition(":")
        name, value = name.strip().lower(), value.strip()
        if not sep or not value:
            raise UserError(f"--faults item {item!r}: expected name:value")
        try:
            if name == "corrupt":
                f.corrupt = float(value)
                if not 0 <= f.corrupt < 1:
                    raise ValueError
            elif name == "seed":
                f.seed = int(value)
            elif name == "drop-ok":
                f.drop_ok.add(int(value))
            elif name == "mute-error":
                f.mute_error.add(int(value))
            elif name == "reconnect-after":
                f.reconnect_after_s = float(value.removesuffix("s"))
            elif name in ("reset", "runaway", "disconnect"):
                setattr(f, name, _trigger(name, value))
            else:
                raise UserError(
                    f"--faults: unknown fault {name!r} (corrupt, drop-ok, reset, runaway, "
                    "disconnect, mute-error, reconnect-after, seed)")
        except ValueError:
            raise UserError(f"--faults item {item!r}: bad value") from None
    return f
