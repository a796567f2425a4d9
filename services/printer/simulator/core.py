"""A Marlin 2.x printer as a pure-ish state machine on a clock: bytes in, reply bytes out.

    sim = MarlinCore(SimConfig(baud=115200), now=t)
    sim.receive(data, t)        # bytes the host wrote; they reach the UART at the 8N1 rate
    sim.step(t)                 # run everything due by t
    out = sim.take_output(t)    # reply bytes whose transmission has finished by t
    sim.next_wakeup()           # when step must run again (None: only when bytes arrive)

It behaves like Marlin where a host can tell: a 128-byte receive buffer that loses bytes when
full, BUFSIZE command slots read only while one is free, line-number/checksum checks with
Marlin's own error texts (the receive buffer is flushed, then ``Resend:`` and ``ok``), ``ok``
or ADVANCED_OK after a command is processed, a 16-block planner that delays the ``ok`` of a move
while full, ``echo:busy: processing`` every 2 s while a command blocks, heating waits that report
``W:``, M155 auto-report, M112 through the emergency parser, and the faults of ``faults.py``.
Each command runs as a generator that yields what it waits for. The shell (``pty.py``) owns I/O.
"""

from __future__ import annotations

import random
import re
from collections import deque
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Literal

from .faults import Faults
from .physics import Heater, Kinematics

Wait = tuple  # ("until", t) | ("planner_room",) | ("planner_empty",) | ("user",)
MAX_CMD_SIZE = 96
FIRMWARE_LINE = (
    "FIRMWARE_NAME:Marlin 2.1.2.1 (keyprint simulator) SOURCE_CODE_URL:github.com/MarlinFirmware/Marlin "
    "PROTOCOL_VERSION:1.0 MACHINE_TYPE:Keyprint D300 KINEMATICS:Cartesian EXTRUDER_COUNT:1 "
    "UUID:cede2a2f-41a2-4748-9b12-c55c62f367ff"
)
_WORD = re.compile(r"([A-Z])\s*(-?\d*\.?\d+)")
_STRUCTURAL = frozenset(b"*;\n\r")  # corruption never creates or destroys these (faults.py)


@dataclass
class SimConfig:
    baud: int = 115200  # 0: no line-rate emulation
    bufsize: int = 4
    planner_blocks: int = 16
    rx_buffer: int = 128
    advanced_ok: bool = False
    time_scale: float = 1.0
    instant: bool = False
    dialect: Literal["marlin", "repetier"] = "marlin"
    keepalive_s: float = 2.0
    ok_after_resend: bool = True
    autoreport_temp: bool = True
    emergency_parser: bool = True
    faults: Faults = field(default_factory=Faults)


@dataclass
class _Cmd:
    text: str
    line_no: int | None


class MarlinCore:
    def __init__(self, config: SimConfig, now: float, log: Callable[[str], None] | None = None):
        self.config = config
        self._log = log
        self._bt = 10.0 / config.baud if config.baud else 0.0  # seconds per byte at 8N1
        self._rng = random.Random(config.faults.seed)
        self._boot_t = now
        self._tx: deque[tuple[float, bytes]] = deque()
        self._tx_free_at = now
        self._wire = bytearray()
        self._wire_t = now
        self._now = now
        self._full_since_last_step = False
        self.killed = False
        self.disconnect_requested = False
        self.executed = 0
        self.hotend = Heater("T", max_c=300.0, tau_s=55.0)
        self.bed = Heater("B", max_c=130.0, tau_s=150.0)
        self._thermal_t = now
        self._fired: set[str] = set()
        self._boot(now, banner=True)

    # ---- boot / reset ----------------------------------------------------------------------
    def _boot(self, now: float, banner: bool) -> None:
        self._rx = bytearray()
        self._line = bytearray()
        self._comment = False
        self._line_corrupted = False
        self._emerg_tail = b""
        self._queue: deque[_Cmd] = deque()
        self._exec: Generator[Wait, None, None] | None = None
        self._waiting: Wait | None = None
        self._busy_next: float | None = None
        self._planner: deque[float] = deque()  # block durations; the head one is running
        self._head_end = now
        self._last_n = 0
        self._autoreport_s = 0.0
        self._autoreport_next = 0.0
        self._keepalive_s = self.config.keepalive_s
        self._ignore_until_resend: int | None = None  # Repetier: skip lines until the wanted one
        self._wait_next = now + 1.0
        self._user_wait = False
        self.kin = Kinematics()
        self.hotend.target = self.bed.target = 0.0
        self._boot_t = now
        if banner:
            self._now = now
            for line in ("start", "echo:Marlin 2.1.2.1", "echo: Last Updated: 2023-08-03 | Author: (keyprint, simulator)",
                         "echo:Compiled: Aug  3 2023", "echo: Free Memory: 3287  PlannerBufferBytes: 1232"):
                self._out(line)

    def reset(self, now: float) -> None:
        """A reboot (power cycle, DTR, watchdog): everything but the heaters' temperatures is lost."""
        self.killed = False
        self._wire.clear()
        self._boot(now, banner=True)

    # ---- wire ------------------------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> None:
        if not self._wire:
            self._wire_t = now + self._bt
        self._wire.extend(data)

    def _deliver(self, now: float, drain: bool = True) -> None:
        """Move the bytes that have finished arriving by ``now`` into the receive buffer.

        The firmware drains the buffer whenever a command slot is free, so bytes are only lost
        when the buffer is full *and* every slot is taken (a long move or heat-up blocks)."""
        if not self._wire:
            return
        if self._bt == 0:
            k = len(self._wire)
        elif now + 1e-9 < self._wire_t:
            return
        else:
            k = min(len(self._wire), int((now - self._wire_t) / self._bt + 1e-6) + 1)
        while k > 0:
            room = self.config.rx_buffer - len(self._rx)
            if room <= 0 and drain:
                self._drain(now)
                room = self.config.rx_buffer - len(self._rx)
            take = k if room <= 0 else min(k, room)
            chunk = bytes(self._wire[:take])
            del self._wire[:take]
            self._wire_t += take * self._bt
            k -= take
            if room <= 0 or self.killed:
                continue  # the receive buffer is full: these bytes are lost
            self._ingest(chunk)

    def _drain(self, now: float) -> None:
        for _ in range(10000):
            progressed = self._read_rx()
            progressed |= self._advance_planner(now)
            progressed |= self._execute(now)
            if self.killed or self.disconnect_requested or not progressed:
                return

    def _ingest(self, chunk: bytes) -> None:
        if self.config.emergency_parser:
            scan = self._emerg_tail + chunk
            if b"M112" in scan:
                self._kill("Printer halted. kill() called!")
                return
            if b"M108" in scan:
                self._user_wait = False
            self._emerg_tail = scan[-3:]
        p = self.config.faults.corrupt
        if p:
            out = bytearray()
            for b in chunk:
                if b == 10:
                    self._line_corrupted = False
                elif b != 42 and not self._line_corrupted and self._rng.random() < p:
                    self._line_corrupted = True
                    b = self._noise(b)
                out.append(b)
            chunk = bytes(out)
        self._rx.extend(chunk)

    def _noise(self, b: int) -> int:
        """Another byte, never one that turns a fragment into an unchecked command (see faults)."""
        while True:
            c = self._rng.randrange(256)
            if c != b and c not in _STRUCTURAL:
                return c

    def _out(self, line: str) -> None:
        data = line.encode() + b"\n"
        start = max(self._now, self._tx_free_at)
        self._tx_free_at = start + len(data) * self._bt
        self._tx.append((self._tx_free_at, data))

    def take_output(self, now: float) -> bytes:
        out = bytearray()
        while self._tx and self._tx[0][0] <= now + 1e-9:
            out += self._tx.popleft()[1]
        return bytes(out)

    # ---- the main loop -----------------------------------------------------------------------
    def step(self, now: float) -> None:
        self._now = now
        self._thermal(now)
        self._faults_by_time(now)
        if self.killed or self.disconnect_requested:
            self._deliver(now)
            return
        # Nothing happened in the firmware since the last step (every event is a wakeup), so
        # if every slot was taken then, the bytes that arrived since found it unable to read.
        first = not self._full_since_last_step
        for _ in range(10000):
            pending = len(self._wire)
            self._deliver(now, drain=first)
            first = True
            self._drain(now)
            if self.killed or self.disconnect_requested or len(self._wire) == pending:
                break
        self._periodic(now)
        self._full_since_last_step = len(self._queue) >= self.config.bufsize

    def _thermal(self, now: float) -> None:
        dt = (now - self._thermal_t) * self.config.time_scale
        self._thermal_t = now
        for h in (self.hotend, self.bed):
            if self.config.instant:
                h.settle()
            else:
                h.step(dt)

    def _faults_by_time(self, now: float) -> None:
        t = now - self._boot_t
        f = self.config.faults
        for name in ("reset", "runaway", "disconnect"):
            trig = getattr(f, name)
            if trig is not None and trig.at_s is not None and name not in self._fired and trig.due(None, t):
                self._fire(name, now)

    def _fire(self, name: str, now: float) -> None:
        self._fired.add(name)
        if name == "reset":
            self.reset(now)
        elif name == "runaway":
            self.hotend.broken = True
            self.hotend.actual -= 25.0
            self._out("Error:Thermal Runaway, system stopped! Heater_ID: 0")
            self._kill("Printer halted. kill() called!")
        elif name == "disconnect":
            self.disconnect_requested = True

    def _kill(self, message: str) -> None:
        self._out(f"Error:{message}")
        self.killed = True
        self.hotend.target = self.bed.target = 0.0
        self._queue.clear()
        self._exec = None
        self._rx.clear()

    def _periodic(self, now: float) -> None:
        if self.killed:
            return
        if self._autoreport_s and now >= self._autoreport_next:
            self._autoreport_next = now + self._autoreport_s
            self._out(" " + self.temperature_line())
        if self._exec is not None and self._busy_next is not None and now >= self._busy_next:
            self._busy_next = now + self._keepalive_s
            self._out("echo:busy: paused for user" if self._user_wait else "echo:busy: processing")
        if self.config.dialect == "repetier" and not self._queue and not self._wire and not self._rx:
            if now >= self._wait_next:
                self._wait_next = now + 1.0
                self._out("wait")
        else:
            self._wait_next = now + 1.0

    def next_wakeup(self) -> float | None:
        cands: list[float] = []
        if self._tx:
            cands.append(self._tx[0][0])
        if self.killed:
            return min(cands) if cands else None
        if self._wire and len(self._queue) < self.config.bufsize:
            i = self._wire.find(b"\n")
            cands.append(self._wire_t + (i if i >= 0 else len(self._wire) - 1) * self._bt)
        if self._planner:
            cands.append(self._head_end)
        w = self._waiting
        if w is not None and w[0] == "until":
            cands.append(w[1])
        if self._exec is not None and self._busy_next is not None:
            cands.append(self._busy_next)
        if self._autoreport_s:
            cands.append(self._autoreport_next)
        if self.config.dialect == "repetier":
            cands.append(self._wait_next)
        f = self.config.faults
        for name in ("reset", "runaway", "disconnect"):
            trig = getattr(f, name)
            if trig is not None and trig.at_s is not None and name not in self._fired:
                cands.append(self._boot_t + trig.at_s)
        return min(cands) if cands else None

    # ---- reading lines -----------------------------------------------------------------------
    def _read_rx(self) -> bool:
        progressed = False
        while self._rx and len(self._queue) < self.config.bufsize and not self.killed:
            c = self._rx.pop(0)
            progressed = True
            if c in (10, 13):
                line = self._line.decode("latin-1").strip()
                self._line.clear()
                self._comment = False
                if line:
                    self._accept_line(line)
                continue
            if c == ord(";"):
                self._comment = True
            if not self._comment and len(self._line) < MAX_CMD_SIZE - 1:
                self._line.append(c)
        return progressed

    def _line_error(self, marlin_text: str, repetier_text: str) -> None:
        if self.config.dialect == "repetier":
            self._out(f"Error:{repetier_text}")
            self._out(f"Resend:{self._last_n + 1}")
            self._out("ok")
            self._ignore_until_resend = self._last_n + 1
            return
        self._out(f"Error:{marlin_text}{self._last_n}")
        self._rx.clear()  # Marlin flushes its receive buffer: lines behind the bad one are lost
        self._out(f"Resend: {self._last_n + 1}")
        if self.config.ok_after_resend:
            self._out("ok")

    def _accept_line(self, line: str) -> None:
        n: int | None = None
        if line.startswith("N"):
            m = re.match(r"N\s*(-?\d+)\s*", line)
            n = int(m.group(1)) if m else -1
            star = line.rfind("*")
            if self._ignore_until_resend is not None and n != self._ignore_until_resend and "M110" not in line:
                return  # Repetier ignores what was on the wire behind a bad line
            if n in self.config.faults.mute_error:
                self.config.faults.mute_error.discard(n)
                self._out(f"Error:checksum mismatch, Last Line: {self._last_n}")
                return
            if n != self._last_n + 1 and "M110" not in line:
                return self._line_error("Line Number is not Last Line Number+1, Last Line: ",
                                        f"expected line {self._last_n + 1} got {n}")
            if star < 0:
                return self._line_error("No Checksum with line number, Last Line: ", "Missing checksum")
            cs = 0
            for b in line[:star].encode("latin-1"):
                cs ^= b
            try:
                ok = int(line[star + 1:].strip()) == cs
            except ValueError:
                ok = False
            if not ok:
                return self._line_error("checksum mismatch, Last Line: ", "Checksum mismatch")
            self._last_n = n
            self._ignore_until_resend = None
            text = line[m.end() if m else 0:star].strip()
        elif "*" in line:
            return self._line_error("No Line Number with checksum, Last Line: ", "Missing line number")
        else:
            text = line
        self._queue.append(_Cmd(text, n))
        self._line_faults(n)

    def _line_faults(self, n: int | None) -> None:
        f = self.config.faults
        for name in ("runaway", "reset", "disconnect"):
            trig = getattr(f, name)
            if trig is not None and trig.line is not None and name not in self._fired and trig.due(n, 0):
                self._fire(name, self._now)

    # ---- planner and execution -----------------------------------------------------------------
    def _advance_planner(self, now: float) -> bool:
        progressed = False
        while self._planner and self._head_end <= now + 1e-9:
            self._planner.popleft()
            progressed = True
            if self._planner:
                self._head_end += self._planner[0]
        return progressed

    def _add_block(self, seconds: float) -> None:
        if seconds <= 0:
            return
        if not self._planner:
            self._head_end = self._now + seconds
        self._planner.append(seconds)

    def _satisfied(self, w: Wait) -> bool:
        kind = w[0]
        if kind == "until":
            return self._now + 1e-9 >= w[1]
        if kind == "planner_room":
            return len(self._planner) < self.config.planner_blocks
        if kind == "planner_empty":
            return not self._planner
        if kind == "user":
            return not self._user_wait
        raise AssertionError(kind)

    def _execute(self, now: float) -> bool:
        progressed = False
        while not self.killed:
            if self._exec is None:
                if not self._queue:
                    return progressed
                cmd = self._queue[0]
                self.executed += 1
                if self._log is not None and is_known(cmd.text):
                    self._log(cmd.text)
                self._exec = self._run(cmd)
                self._waiting = None
                self._busy_next = now + self._keepalive_s
                progressed = True
            if self._waiting is not None and not self._satisfied(self._waiting):
                return progressed
            try:
                self._waiting = next(self._exec)
                progressed = True
                if self._waiting is not None and not self._satisfied(self._waiting):
                    return progressed
            except StopIteration:
                self._exec = None
                self._waiting = None
                self._busy_next = None
                if self.killed or not self._queue:
                    return True
                self._send_ok(self._queue[0])
                self._queue.popleft()
                progressed = True
        return progressed

    def _send_ok(self, cmd: _Cmd) -> None:
        if cmd.line_no is not None and cmd.line_no in self.config.faults.drop_ok:
            self.config.faults.drop_ok.discard(cmd.line_no)
            return
        if cmd.text.upper().startswith("M105"):
            return  # M105 printed its own "ok T:..."
        if self.config.dialect == "repetier":
            self._out(f"ok {cmd.line_no}" if cmd.line_no is not None else "ok")
        elif self.config.advanced_ok:
            n = f" N{cmd.line_no}" if cmd.line_no is not None else ""
            free_blocks = self.config.planner_blocks - len(self._planner)
            self._out(f"ok{n} P{free_blocks} B{self.config.bufsize - len(self._queue)}")
        else:
            self._out("ok")

    def temperature_line(self) -> str:
        h, b = self.hotend, self.bed
        return f"T:{h.actual:.2f} /{h.target:.2f} B:{b.actual:.2f} /{b.target:.2f} @:{h.pwm} B@:{b.pwm}"

    def _run(self, cmd: _Cmd) -> Generator[Wait, None, None]:
        return run_command(self, cmd)


from .commands import is_known, run_command  # noqa: E402  (the handlers need this module's names)
