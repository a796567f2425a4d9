"""The host side of the Marlin protocol as a pure state machine: lines in, bytes out, no I/O.

    proto = HostProtocol(ProtocolConfig(mode=Mode.window), clock=time.monotonic)
    proto.connect()
    data = proto.next_to_send()        # bytes to write, or None while out of credits
    events = proto.feed("ok")          # one received line -> events
    events = proto.tick()              # timeouts and temperature polls (call by next_deadline())

Correctness rests on Marlin's line numbers: every command goes out numbered and checksummed, and
Marlin only executes line N right after N - 1, so re-sending a line is always safe and the host's
job is liveness (never stall) and efficiency (keep the command buffer full, few wasted resends).

Flow control by credits: each transmission waits for one ``ok``. Ping-pong keeps one line in
flight; window mode keeps up to the firmware's BUFSIZE (4 by default, or max ADVANCED_OK B + 1).

Resends. On an error Marlin prints ``Error:…``, flushes its receive buffer, then ``Resend: m``
and ``ok``; every line (or fragment of a line) still on the wire behind the bad one brings the
same three lines again. So the ``ok`` right after a Resend belongs to a rejected transmission,
never to a command, and is not counted (unless this firmware has shown it sends no such ok:
then a missing one is simulated instead). On ``Resend: m`` every transmission from m on is
void; the host waits until each of them has brought its Resend or the line has been quiet for
``resend_quiet_s`` (a copy sent into that junk would be flushed with it, which is how resend
storms start), sends m alone, and reopens the window once m is acknowledged. Only Resends that answer the
host's own copy count towards ``max_resends_per_line``.

Timeouts. No reply for ``reply_timeout_s`` (``long_timeout_s`` while M109, G28, M400… is out;
busy and temperature lines count as replies): all credits are returned and a *numbered* M105
is sent as a poke; its number makes Marlin either run it (nothing was lost) or answer with a
Resend that says exactly where it stands. During a resend the poke is line m itself.
``max_pokes`` pokes without an answer: ``NotResponding``.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from .events import (
    Acknowledged,
    Connected,
    Event,
    FirmwareHalted,
    FirmwareReset,
    JobFinished,
    Message,
    NotResponding,
    ProtocolFailure,
    ResendRequested,
    TemperatureReport,
)
from .framing import frame, is_long_running
from .replies import Reply, ReplyKind, classify


class Mode(StrEnum):
    window = "window"
    pingpong = "pingpong"


class Phase(StrEnum):
    offline = "offline"
    handshake = "handshake"  # M110 N0 until an ok, then M115
    ready = "ready"
    halted = "halted"  # fatal firmware error, emergency stop, give-up: nothing more is sent


@dataclass(frozen=True)
class ProtocolConfig:
    mode: Mode = Mode.window
    bufsize: int = 4  # the firmware's command buffer until ADVANCED_OK reports its B
    history: int = 256  # numbered lines kept for resends (>= the window)
    reply_timeout_s: float = 6.0
    long_timeout_s: float = 300.0  # while M109/M190/G28/G29/M400/G4... is out and nothing arrives
    max_pokes: int = 5
    max_resends_per_line: int = 10
    hello_interval_s: float = 1.0
    poll_interval_s: float = 2.0  # M105 when the firmware cannot auto-report
    autoreport_s: int = 2  # M155 S2 when Cap:AUTOREPORT_TEMP:1
    resend_quiet_s: float = 0.03  # silence that shows the junk behind a bad line has drained
    resend_sends_ok: bool | None = None  # None: learn it from the firmware


@dataclass
class Command:
    text: str
    tag: Any = None  # opaque to the protocol; the runner tags job lines with their file position
    kind: str = "host"  # "job" | "host" | "poll" | "end"


class HostProtocol:
    def __init__(self, config: ProtocolConfig | None = None, clock: Callable[[], float] = time.monotonic):
        self.config = config or ProtocolConfig()
        self.clock = clock
        self.phase = Phase.offline
        self.firmware: dict[str, str] = {}
        self.capabilities: dict[str, bool] = {}
        self.window = self.config.bufsize
        self.resends = 0  # lines transmitted again
        self.last_sent: Command | None = None
        self.last_error: str | None = None
        self._reset_link_state()
        self._job: Iterator[Command] | None = None
        self._job_peek: Command | None = None
        self._job_done = True
        self._job_paused = False

    # ---- lifecycle -------------------------------------------------------------------------
    def _reset_link_state(self) -> None:
        self._next_line = 0
        self._history: dict[int, tuple[Command, bytes]] = {}
        self._send_from: int | None = None
        self._outstanding: deque[int] = deque()  # line numbers awaiting an ok, in send order
        self._priority: deque[Command] = deque()
        self._recover: int | None = None  # line m while recovering from a Resend
        self._recover_sent = False  # our copy of m is on the wire
        self._junk = 0  # transmissions behind the bad line that may still bring a Resend
        self._after_resend = False  # the previous line received was a Resend
        self._resend_sends_ok = self.config.resend_sends_ok
        self._resend_counts: dict[int, int] = {}
        self._last_rx = self.clock()
        self._pokes = 0
        self._hello_at: float | None = None
        self._m115_line: int | None = None
        self._identified = False
        self._next_poll = 0.0
        self._max_b: int | None = None

    def connect(self) -> None:
        """Start (or restart) the handshake: ``N0 M110 N0`` until an ok, then M115."""
        self._reset_link_state()
        self.phase = Phase.handshake
        self.firmware, self.capabilities = {}, {}
        self.window = self.config.bufsize

    def disconnect(self) -> None:
        self.phase = Phase.offline
        self._drop_job()

    # ---- the job -----------------------------------------------------------------------------
    def start_job(self, commands: Iterable[Command]) -> None:
        if self.phase is not Phase.ready:
            raise RuntimeError(f"cannot start a job while {self.phase.value}")
        self._job = iter(commands)
        self._job_peek = None
        self._job_done = False
        self._job_paused = False

    @property
    def job_active(self) -> bool:
        return not self._job_done

    def pause_job(self) -> None:
        self._job_paused = True

    def resume_job(self) -> None:
        self._job_paused = False

    def cancel_job(self, end_script: Iterable[str]) -> None:
        """Stop feeding the file; queue the end script. Lines already numbered still go out
        (Marlin waits for them in order), then the end script, then JobFinished."""
        self._job = iter(Command(c, kind="end") for c in end_script)
        self._job_peek = None
        self._job_paused = False

    def _drop_job(self) -> None:
        self._job, self._job_done, self._job_paused, self._job_peek = None, True, False, None

    def enqueue(self, command: str, kind: str = "host") -> None:
        """A host command (sent before further job lines)."""
        self._priority.append(Command(command, kind=kind))

    def emergency_stop(self) -> bytes:
        """Bytes to write at once, outside the protocol: with EMERGENCY_PARSER Marlin acts on
        M112 as it arrives, even with its queue full. Nothing else is sent afterwards."""
        self.phase = Phase.halted
        self._drop_job()
        return b"M112\n"

    def frame_best_effort(self, commands: Iterable[str]) -> list[bytes]:
        """Lines for a printer the protocol has given up on (heaters off after a fatal error or
        the resend limit): unnumbered, because Marlin runs a line without N whatever line number
        it is waiting for. The caller writes them once and expects nothing back."""
        return [c.encode() + b"\n" for c in commands]

    # ---- sending ---------------------------------------------------------------------------
    @property
    def in_flight(self) -> int:
        return len(self._outstanding)

    def _credit_limit(self) -> int:
        if self.phase is Phase.handshake or self.config.mode is Mode.pingpong:
            return 1
        return self.window

    def next_to_send(self) -> bytes | None:
        """The next line to write, or None (no credit, nothing to send, offline or halted)."""
        now = self.clock()
        if self.phase is Phase.handshake:
            if self._hello_at is None or (self._outstanding and now >= self._last_rx + self.config.hello_interval_s):
                return self._send_hello(now)  # first hello, or no answer: (re)start from M110
            if self._outstanding or self._m115_line is None or self._m115_line < self._next_line:
                return None
            cmd = Command("M115")
            n = self._next_line
            self._next_line += 1
            data = frame(n, cmd.text)
            self._history[n] = (cmd, data)
            return self._transmit(n, cmd, data, now)
        if self.phase is not Phase.ready:
            return None
        if self._recover is not None:
            if self._recover_sent:
                return None
            waiting_ok = self._after_resend and self._resend_sends_ok is not False
            if self._junk > 0 or waiting_ok:
                if now < self._last_rx + self.config.resend_quiet_s:
                    return None
                self._after_resend = False  # no ok after this Resend: carry on as if it came
            m = self._recover
            self._recover_sent = True
            cmd, data = self._history[m]
            self.resends += 1
            self._send_from = m + 1 if m + 1 < self._next_line else None
            return self._transmit(m, cmd, data, now)
        if len(self._outstanding) >= self._credit_limit():
            return None
        if self._send_from is not None:
            n = self._send_from
            self._send_from = n + 1 if n + 1 < self._next_line else None
            cmd, data = self._history[n]
            self.resends += 1
            return self._transmit(n, cmd, data, now)
        cmd = self._next_command()
        if cmd is None:
            return None
        n = self._next_line
        self._next_line += 1
        data = frame(n, cmd.text)
        self._history[n] = (cmd, data)
        self._history.pop(n - self.config.history, None)
        return self._transmit(n, cmd, data, now)

    def _transmit(self, n: int, cmd: Command, data: bytes, now: float) -> bytes:
        if not self._outstanding:
            self._last_rx = now  # the reply clock starts when something is outstanding
        self._outstanding.append(n)
        self.last_sent = cmd
        return data

    def _send_hello(self, now: float) -> bytes:
        self._hello_at = now
        self._m115_line = None
        self._outstanding.clear()
        self._last_rx = now
        self._next_line = 1
        self._history.clear()
        cmd = Command("M110 N0")
        data = frame(0, cmd.text)
        self._history[0] = (cmd, data)
        self._outstanding.append(0)
        self.last_sent = cmd
        return data

    def _next_command(self) -> Command | None:
        if self._priority:
            return self._priority.popleft()
        if self._job is None or self._job_paused:
            return None
        if self._job_peek is not None:
            cmd, self._job_peek = self._job_peek, None
            return cmd
        cmd = next(self._job, None)
        if cmd is None:
            self._job = None
        return cmd

    # ---- receiving ---------------------------------------------------------------------------
    def feed(self, line: str) -> list[Event]:
        """One received line (without line ending) → the events it causes."""
        now = self.clock()
        reply = classify(line)
        # Auto-reported temperatures arrive whatever happens to the commands: they prove the
        # printer alive only while a long-running command (an M109 wait...) is out.
        if reply.kind is not ReplyKind.temperature or self._timeout() == self.config.long_timeout_s:
            self._last_rx = now
            self._pokes = 0
        events: list[Event] = []
        if self._after_resend:
            self._after_resend = False
            if reply.kind is ReplyKind.ok and self._resend_sends_ok is not False:
                self._resend_sends_ok = True
                if reply.temperatures is not None:
                    events.append(TemperatureReport(reply.temperatures))
                return events  # the ok of a rejected transmission: no credit, no ack
            if reply.kind is not ReplyKind.ok and self._resend_sends_ok is None:
                self._resend_sends_ok = False  # this firmware sends Resend without an ok
        handler = _HANDLERS.get(reply.kind)
        if handler is not None:
            handler(self, reply, events, now)
        return events

    def _on_ok_reply(self, r: Reply, events: list[Event], now: float) -> None:
        if r.temperatures is not None:
            events.append(TemperatureReport(r.temperatures))
        if r.buffer_free is not None:
            self._max_b = max(self._max_b or 0, r.buffer_free)
            if self.config.mode is Mode.window:
                self.window = max(1, self._max_b + 1)
        self._on_ok(r, events, now)

    def _on_ok(self, r: Reply | None, events: list[Event], now: float) -> None:
        if self.phase is Phase.handshake:
            self._advance_handshake(events)
            return
        if not self._outstanding:
            return  # an ok we did not ask for (e.g. a late one after a timeout): no credit owed
        n = self._outstanding.popleft()
        entry = self._history.get(n)
        cmd = entry[0] if entry else None
        if cmd is not None and cmd.kind in ("job", "end"):
            events.append(Acknowledged(n, cmd))
        if self._recover is not None and self._recover_sent and n >= self._recover:
            self._recover = None  # m is through: reopen the window
            self._recover_sent = False
        self._check_job_done(events, now)

    def _advance_handshake(self, events: list[Event]) -> None:
        """oks during the handshake are matched by content, not counted: a board that boots
        while we say hello answers one hello or two, and only the ok after the M115 report
        (or after "Unknown command" from firmware without M115) ends the handshake."""
        if self._m115_line is None:
            self._outstanding.clear()
            self._m115_line = self._next_line  # the hello was answered: identify with M115 next
            self._identified = False
            return
        if self._m115_line >= self._next_line or not self._identified:
            return  # a second hello's ok
        self._outstanding.clear()
        self.phase = Phase.ready
        if self.capabilities.get("AUTOREPORT_TEMP"):
            self._priority.append(Command(f"M155 S{self.config.autoreport_s}"))
        self._next_poll = self.clock()
        events.append(Connected(self.firmware.get("FIRMWARE_NAME"), dict(self.capabilities)))

    def _on_resend(self, r: Reply, events: list[Event], now: float) -> None:
        m = r.line_no
        assert m is not None
        self._after_resend = True
        if self.phase is Phase.handshake:
            self._hello_at = None  # start the handshake again from M110
            self._m115_line = None
            return
        if m >= self._next_line:
            # Marlin holds every line we numbered: what it rejected was a duplicate (a copy sent
            # after a timeout). Forget that transmission; any resend in progress is over.
            if self._outstanding:
                self._outstanding.pop()
            self._recover, self._recover_sent, self._send_from = None, False, None
            return
        if m not in self._history:
            self.phase = Phase.halted
            events.append(ProtocolFailure(
                f"firmware asked to resend line {m}, history holds "
                f"{min(self._history, default=0)}..{self._next_line - 1}"))
            return
        # Every transmission from m on is void: rejected (its ok follows the Resend) or flushed.
        later = sum(1 for n in self._outstanding if n >= m)
        self._outstanding = deque(n for n in self._outstanding if n < m)
        if not later and self._recover is not None and m > self._recover and self._recover_sent and self._outstanding:
            self._outstanding.pop()  # Marlin already had our copy of the old m: a duplicate, rejected
        if self._recover == m and not self._recover_sent:
            self._junk -= 1  # a line that was on the wire behind the bad one
            return
        count = self._resend_counts.get(m, 0) + 1
        self._resend_counts[m] = count
        if count > self.config.max_resends_per_line:
            self.phase = Phase.halted
            events.append(ProtocolFailure(
                f"line {m} was requested {count} times (resend limit {self.config.max_resends_per_line}); "
                f"last error: {self.last_error or 'none'}"))
            return
        events.append(ResendRequested(m, count))
        self._recover, self._recover_sent = m, False
        self._junk = max(0, later - 1)  # all but the rejected one; none: resend at once
        self._send_from = None

    def _on_start(self, r: Reply, events: list[Event], now: float) -> None:
        if self.phase is Phase.handshake:
            self._hello_at = None  # resend the hello at once
            self._m115_line = None
            return
        if self.phase in (Phase.ready, Phase.halted):
            had_job = self.job_active
            self._drop_job()
            events.append(FirmwareReset(had_job))
            self.connect()  # a reset printer is a new printer: handshake again

    def _on_fatal(self, r: Reply, events: list[Event], now: float) -> None:
        self.last_error = r.text
        if self.phase is Phase.halted:
            return
        self.phase = Phase.halted
        events.append(FirmwareHalted(r.text))

    def _on_recoverable(self, r: Reply, events: list[Event], now: float) -> None:
        self.last_error = r.text

    def _on_other_error(self, r: Reply, events: list[Event], now: float) -> None:
        self.last_error = r.text
        events.append(Message(f"Error:{r.text}"))

    def _on_wait(self, r: Reply, events: list[Event], now: float) -> None:
        # "wait": the command buffer is empty. Anything we believe outstanding was lost: poke.
        if self.phase is Phase.ready and self._outstanding:
            self._poke(now)

    def _on_temperature(self, r: Reply, events: list[Event], now: float) -> None:
        assert r.temperatures is not None
        events.append(TemperatureReport(r.temperatures))

    def _on_firmware(self, r: Reply, events: list[Event], now: float) -> None:
        self.firmware = dict(r.info)
        self._identified = True

    def _on_capability(self, r: Reply, events: list[Event], now: float) -> None:
        assert r.capability is not None
        self.capabilities[r.capability[0]] = r.capability[1]

    def _on_echo(self, r: Reply, events: list[Event], now: float) -> None:
        if self.phase is Phase.handshake and "M115" in r.text:
            self._identified = True  # "Unknown command: M115": old firmware, no report
        if r.text:
            events.append(Message(r.text))

    # ---- time ------------------------------------------------------------------------------
    def next_deadline(self) -> float | None:
        """When ``tick`` must next run (clock seconds), or None."""
        c = self.config
        if self.phase is Phase.handshake:
            return self._last_rx + c.hello_interval_s if self._outstanding else None
        if self.phase is not Phase.ready:
            return None
        deadlines = []
        if self._recover is not None and not self._recover_sent and (
                self._junk > 0 or (self._after_resend and self._resend_sends_ok is not False)):
            deadlines.append(self._last_rx + c.resend_quiet_s)
        if self._outstanding:
            deadlines.append(self._last_rx + self._timeout())
        if not self.capabilities.get("AUTOREPORT_TEMP"):
            deadlines.append(self._next_poll)
        return min(deadlines) if deadlines else None

    def _timeout(self) -> float:
        for n in self._outstanding:
            entry = self._history.get(n)
            if entry and is_long_running(entry[0].text):
                return self.config.long_timeout_s
        return self.config.reply_timeout_s

    def tick(self) -> list[Event]:
        now = self.clock()
        events: list[Event] = []
        c = self.config
        if self.phase is Phase.handshake:
            return events  # retries happen in next_to_send
        if self.phase is not Phase.ready:
            return events
        if self._outstanding and now >= self._last_rx + self._timeout():
            self._pokes += 1
            if self._pokes > c.max_pokes:
                self.phase = Phase.halted
                events.append(NotResponding(self._pokes - 1, self.last_error))
                return events
            self._poke(now)
        if not self.capabilities.get("AUTOREPORT_TEMP") and now >= self._next_poll:
            self._next_poll = now + c.poll_interval_s
            if not any(p.kind == "poll" for p in self._priority):
                self._priority.append(Command("M105", kind="poll"))
        self._check_job_done(events, now)
        return events

    def _poke(self, now: float) -> None:
        self._outstanding.clear()
        self._last_rx = now
        if self._recover is not None:
            self._recover_sent = False  # our copy of m was lost: send it again
        else:
            self._priority.appendleft(Command("M105", kind="poke"))

    def _check_job_done(self, events: list[Event], now: float) -> None:
        if self._job_done or self._send_from is not None or self._recover is not None:
            return
        if self._job is not None:
            if self._job_paused or self._job_peek is not None:
                return
            self._job_peek = next(self._job, None)  # is the file exhausted?
            if self._job_peek is not None:
                return
            self._job = None
        for n in self._outstanding:
            entry = self._history.get(n)
            if entry and entry[0].kind in ("job", "end"):
                return
        self._job_done = True
        events.append(JobFinished())


_HANDLERS: dict[ReplyKind, Callable[[HostProtocol, Reply, list[Event], float], None]] = {
    ReplyKind.ok: HostProtocol._on_ok_reply,
    ReplyKind.resend: HostProtocol._on_resend,
    ReplyKind.start: HostProtocol._on_start,
    ReplyKind.error_fatal: HostProtocol._on_fatal,
    ReplyKind.error_recoverable: HostProtocol._on_recoverable,
    ReplyKind.error_other: HostProtocol._on_other_error,
    ReplyKind.wait: HostProtocol._on_wait,
    ReplyKind.temperature: HostProtocol._on_temperature,
    ReplyKind.firmware: HostProtocol._on_firmware,
    ReplyKind.capability: HostProtocol._on_capability,
    ReplyKind.echo: HostProtocol._on_echo,
}
