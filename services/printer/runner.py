"""The print runner: owns one printer's serial port and streams one G-code file at a time.

Public API (stable; the printer daemon builds on it)::

    runner = PrintRunner(port: str, baud: int = 115200, mode: "window" | "pingpong" = "window",
                         on_status: Callable[[RunnerStatus], None] | None = None, *,
                         bufsize: int = 4, protocol: ProtocolConfig | None = None,
                         end_script: Sequence[str] = DEFAULT_END_SCRIPT, reconnect: bool = True,
                         status_interval_s: float = 1.0, lock_dir: Path | None = None)
    runner.connect(timeout: float = 15.0) -> None     # LinkError / ConnectTimeout
    runner.start(gcode_path) -> None                   # UserError (bad file), Conflict (busy)
    runner.pause(); runner.resume(); runner.cancel(); runner.emergency_stop()   # any thread
    runner.status() -> RunnerStatus                    # snapshot; on_status gets one >= 1 Hz
    runner.wait(timeout: float | None = None) -> PrintOutcome | None
    runner.close()

``RunnerStatus`` carries ``state: PrinterState``, ``temperatures: Temperatures``,
``progress: PrintProgress | None`` (the shapes of ``shared.schemas.job``, to forward unchanged),
``firmware``, ``capabilities``, ``error``. ``PrintOutcome`` carries ``result`` (completed |
failed | cancelled | interrupted), ``reason``, ``lines_sent``, ``lines_total``, ``resends``,
``elapsed_s`` and ``lines_per_s`` (first file line sent → last acknowledged), temperature
sample statistics and ``end_script`` (what was sent after the end: cancel script or heaters-off).

A firmware reset or a lost link during a print ends it as ``interrupted`` with the reason, never
resumed; the runner then reconnects with backoff (0.5 s doubling to 10 s) and becomes
operational again. One thread (the driver) owns the protocol and blocks on a condition variable
until a line arrives, a control call is made or the protocol's next deadline passes.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from shared.errors import Conflict
from shared.schemas.job import PrinterState, PrintProgress, PrintResult, Temperature, Temperatures

from .gcode_job import GcodeJob, JobLine, job_commands, scan_gcode
from .link import LinkError, LinkLost, SerialLink
from .protocol import (
    Acknowledged,
    Connected,
    FirmwareHalted,
    FirmwareReset,
    HostProtocol,
    JobFinished,
    Mode,
    NotResponding,
    ProtocolConfig,
    ProtocolFailure,
    ResendRequested,
    TemperatureReport,
)

DEFAULT_END_SCRIPT = ("M104 S0", "M140 S0", "M107", "G91", "G1 Z10 F600", "G90", "G28 X Y", "M84")
HEATERS_OFF = ("M104 S0", "M140 S0")


class ConnectTimeout(LinkError):
    """The port opened but the firmware never completed the handshake."""


@dataclass(frozen=True)
class RunnerStatus:
    state: PrinterState
    temperatures: Temperatures
    progress: PrintProgress | None
    firmware: str | None
    capabilities: dict[str, bool]
    error: str | None
    port: str


@dataclass(frozen=True)
class PrintOutcome:
    result: Literal["completed", "failed", "cancelled", "interrupted"]
    reason: str | None
    lines_sent: int
    lines_total: int
    resends: int
    elapsed_s: float
    lines_per_s: float
    temperature_samples: int = 0
    temperature_max_gap_s: float | None = None
    end_script: tuple[str, ...] = ()

    def to_result(self) -> PrintResult:
        return PrintResult(result=self.result, reason=self.reason, elapsed_s=self.elapsed_s)


@dataclass
class _Print:
    job: GcodeJob
    started: float
    first_sent: float | None = None
    last_ack: float | None = None
    lines_sent: int = 0
    bytes_sent: int = 0
    layer: int | None = None
    resends_at_start: int = 0
    cancelling: bool = False
    temp_times: list[float] = field(default_factory=list)


class PrintRunner:
    def __init__(self, port: str, baud: int = 115200, mode: Literal["window", "pingpong"] = "window",
                 on_status: Callable[[RunnerStatus], None] | None = None, *, bufsize: int = 4,
                 protocol: ProtocolConfig | None = None, end_script: Sequence[str] = DEFAULT_END_SCRIPT,
                 reconnect: bool = True, status_interval_s: float = 1.0, lock_dir: Path | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.port = port
        self.baud = baud
        self.on_status = on_status
        self.end_script = tuple(end_script)
        self.reconnect = reconnect
        self.status_interval_s = status_interval_s
        self.lock_dir = lock_dir
        self.clock = clock
        # Quiet time after a Resend: about three Error/Resend/ok replies at this line rate.
        cfg = protocol or ProtocolConfig(resend_quiet_s=round(0.01 + 3 * 64 * 10 / baud, 4))
        self.proto = HostProtocol(replace(cfg, mode=Mode(mode), bufsize=bufsize if protocol is None else cfg.bufsize),
                                  clock=clock)
        self._cond = threading.Condition()
        self._inbox: deque[str] = deque()
        self._controls: deque[tuple[str, object]] = deque()
        self._link: SerialLink | None = None
        self._lost: str | None = None
        self._state = PrinterState.offline
        self._error: str | None = None
        self._temps = Temperatures()
        self._print: _Print | None = None
        self._outcome: PrintOutcome | None = None
        self._done = threading.Event()
        self._done.set()
        self._connected = threading.Event()
        self._closing = False
        self._thread: threading.Thread | None = None
        self._backoff = 0.5
        self._next_attempt = 0.0
        self._next_status = 0.0
        self._estopped = False
        self._reported_state: PrinterState | None = None

    # ---- public API --------------------------------------------------------------------------
    def connect(self, timeout: float = 15.0) -> None:
        """Open the port and wait for the handshake. Raises ``PortBusy``/``PortUnavailable`` from
        the first attempt, ``ConnectTimeout`` if the firmware does not answer in ``timeout`` s."""
        if self._thread is None:
            link = self._open_link()  # errors of the first attempt go to the caller
            with self._cond:
                self._install_link(link)
            self._thread = threading.Thread(target=self._drive, name=f"print-runner {self.port}", daemon=True)
            self._thread.start()
        if not self._connected.wait(timeout):
            raise ConnectTimeout(f"{self.port}: no answer to the handshake (M110/M115) within {timeout:g} s"
                                 + (f"; {self._error}" if self._error else ""))

    def start(self, gcode_path: str | Path) -> None:
        job = scan_gcode(Path(gcode_path))
        with self._cond:
            if self._state is not PrinterState.operational:
                raise Conflict(f"printer is {self._state.value}, not operational: cannot start a print")
            self._done.clear()
            self._outcome = None
            self._controls.append(("start", job))
            self._cond.notify()

    def pause(self) -> None:
        self._control("pause")

    def resume(self) -> None:
        self._control("resume")

    def cancel(self) -> None:
        self._control("cancel")

    def emergency_stop(self) -> None:
        """M112 at once, from the calling thread, ahead of anything queued."""
        link = self._link
        data = b"M112\n"  # unnumbered: Marlin's EMERGENCY_PARSER acts on it as the bytes arrive
        if link is not None:
            try:
                link.write(data)
            except LinkError:
                pass
        self._control("estop")

    def status(self) -> RunnerStatus:
        with self._cond:
            return self._snapshot()

    def wait(self, timeout: float | None = None) -> PrintOutcome | None:
        """The outcome of the current (or last) print, or None if it has not ended in time."""
        if not self._done.wait(timeout):
            return None
        return self._outcome

    def close(self) -> None:
        with self._cond:
            self._closing = True
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(5)
        if self._link is not None:
            self._link.close()
            self._link = None

    # ---- plumbing ----------------------------------------------------------------------------
    def _control(self, name: str) -> None:
        with self._cond:
            self._controls.append((name, None))
            self._cond.notify()

    def _open_link(self) -> SerialLink:
        link = SerialLink(self.port, self.baud, on_line=self._on_line, on_lost=self._on_lost,
                          lock_dir=self.lock_dir)
        link.open()
        return link

    def _install_link(self, link: SerialLink) -> None:
        self._link = link
        self._lost = None
        self._inbox.clear()
        self.proto.connect()
        self._state = PrinterState.connecting

    def _on_line(self, line: str) -> None:
        with self._cond:
            self._inbox.append(line)
            self._cond.notify()

    def _on_lost(self, reason: str) -> None:
        with self._cond:
            self._lost = reason
            self._cond.notify()

    def _snapshot(self) -> RunnerStatus:
        return RunnerStatus(self._state, self._temps.model_copy(deep=True), self._progress(),
                            self.proto.firmware.get("FIRMWARE_NAME"), dict(self.proto.capabilities),
                            self._error, self.port)

    def _progress(self) -> PrintProgress | None:
        p = self._print
        if p is None:
            return None
        job = p.job
        now = self.clock()
        elapsed = now - p.started
        frac = p.bytes_sent / job.bytes_total if job.bytes_total else 0.0
        eta = None
        if job.estimate_s is not None:
            eta = job.estimate_s * (1.0 - frac)
            if frac > 0.1 and p.first_sent is not None:
                pace = (now - p.first_sent) / (job.estimate_s * frac)  # actual vs estimated speed
                eta *= pace
        return PrintProgress(lines_sent=p.lines_sent, lines_total=job.lines_total, bytes_sent=p.bytes_sent,
                             bytes_total=job.bytes_total, percent=round(100.0 * frac, 2), layer=p.layer,
                             layers=job.layers, elapsed_s=round(elapsed, 3),
                             eta_s=None if eta is None else round(max(0.0, eta), 1),
                             resends=self.proto.resends - p.resends_at_start)

    # ---- the driver thread -------------------------------------------------------------------
    def _drive(self) -> None:
        while True:
            with self._cond:
                while not self._closing and not self._inbox and not self._controls and self._lost is None:
                    now = self.clock()
                    deadline = self._next_status
                    d = self.proto.next_deadline() if self._link is not None else None
                    if d is not None:
                        deadline = min(deadline, d)
                    if self._link is None and self.reconnect:
                        deadline = min(deadline, self._next_attempt)
                    if now >= deadline:
                        break
                    self._cond.wait(deadline - now)
                if self._closing:
                    return
                lines = list(self._inbox)
                self._inbox.clear()
                controls = list(self._controls)
                self._controls.clear()
                lost, self._lost = self._lost, None
            try:
                self._step(lines, controls, lost)
            except LinkLost as e:
                self._link_lost(str(e))
            self._maybe_report()

    def _step(self, lines: list[str], controls: list[tuple[str, object]], lost: str | None) -> None:
        if lost is not None and self._link is not None:
            self._link_lost(lost)
        if self._link is None:
            if self.reconnect and self.clock() >= self._next_attempt:
                self._try_reconnect()
            for name, arg in controls:
                self._apply_control(name, arg)
            return
        for line in lines:
            for ev in self.proto.feed(line):
                self._handle(ev)
        for name, arg in controls:
            self._apply_control(name, arg)
        for ev in self.proto.tick():
            self._handle(ev)
        self._pump()

    def _pump(self) -> None:
        link = self._link
        while link is not None:
            data = self.proto.next_to_send()
            if data is None:
                return
            link.write(data)
            cmd = self.proto.last_sent
            p = self._print
            if p is not None and cmd is not None and isinstance(cmd.tag, JobLine):
                tag = cmd.tag
                if p.first_sent is None:
                    p.first_sent = self.clock()
                if tag.index + 1 > p.lines_sent:
                    p.lines_sent, p.bytes_sent = tag.index + 1, tag.byte_end
                    if tag.layer is not None:
                        p.layer = tag.layer

    def _try_reconnect(self) -> None:
        self._state = PrinterState.connecting
        try:
            link = self._open_link()
        except LinkError as e:
            self._state = PrinterState.offline
            self._error = str(e)
            self._next_attempt = self.clock() + self._backoff
            self._backoff = min(10.0, self._backoff * 2)
            return
        self._install_link(link)

    def _link_lost(self, reason: str) -> None:
        if self._link is not None:
            self._link.close()
            self._link = None
        self.proto.disconnect()
        self._connected.clear()
        self._state = PrinterState.offline
        self._error = reason
        self._finish("interrupted", f"{reason} (during the print)", ())
        self._backoff = 0.5
        self._next_attempt = self.clock() + self._backoff

    def _apply_control(self, name: str, arg: object) -> None:
        p = self._print
        if name == "start":
            assert isinstance(arg, GcodeJob)
            if self._state is not PrinterState.operational:
                self._outcome = PrintOutcome("failed", f"printer is {self._state.value}", 0, arg.lines_total,
                                             0, 0.0, 0.0)
                self._done.set()
                return
            self._print = _Print(arg, self.clock(), resends_at_start=self.proto.resends)
            self.proto.start_job(job_commands(arg))
            self._state = PrinterState.printing
            self._error = None
        elif name == "pause" and p is not None and self._state is PrinterState.printing:
            self.proto.pause_job()
            self._state = PrinterState.paused
        elif name == "resume" and p is not None and self._state is PrinterState.paused:
            self.proto.resume_job()
            self._state = PrinterState.printing
        elif name == "cancel" and p is not None and not p.cancelling:
            p.cancelling = True
            self.proto.cancel_job(self.end_script)
            self._state = PrinterState.cancelling
        elif name == "estop":
            self.proto.emergency_stop()
            self._estopped = True
            self._state = PrinterState.error
            self._error = "emergency stop (M112): the printer is halted; reset it to continue"
            self._finish("cancelled", "emergency stop (M112)", ())

    def _handle(self, ev: object) -> None:
        p = self._print
        if isinstance(ev, TemperatureReport):
            r = ev.reading
            tool, bed = r.tool, r.bed
            self._temps = Temperatures(
                tool=Temperature(actual=tool.actual, target=tool.target) if tool else self._temps.tool,
                bed=Temperature(actual=bed.actual, target=bed.target) if bed else self._temps.bed)
            if p is not None:
                p.temp_times.append(self.clock())
        elif isinstance(ev, Acknowledged):
            if p is not None and isinstance(ev.command.tag, JobLine):
                p.last_ack = self.clock()
        elif isinstance(ev, JobFinished):
            if p is not None:
                if p.cancelling:
                    self._finish("cancelled", "cancelled by the operator", self.end_script)
                else:
                    self._finish("completed", None, ())
                self._state = PrinterState.operational
        elif isinstance(ev, Connected):
            self._state = PrinterState.operational
            self._error = None
            self._backoff = 0.5
            self._connected.set()
        elif isinstance(ev, FirmwareReset):
            self._connected.clear()
            self._state = PrinterState.connecting
            self._finish("interrupted", "firmware reset ('start') during the print: the print is lost", ())
        elif isinstance(ev, FirmwareHalted):
            self._state = PrinterState.error
            self._error = f"firmware halted: {ev.reason}"
            sent = self._heaters_off() if p is not None else ()
            self._finish("failed", f"firmware halted: {ev.reason}", sent)
        elif isinstance(ev, ProtocolFailure):
            self._state = PrinterState.error
            self._error = ev.reason
            sent = self._heaters_off() if p is not None else ()
            self._finish("failed", ev.reason, sent)
        elif isinstance(ev, NotResponding):
            reason = f"printer stopped responding ({ev.pokes} pokes unanswered)"
            self._finish("interrupted", reason, ())
            self._link_lost(reason)
        elif isinstance(ev, ResendRequested):
            pass

    def _heaters_off(self) -> tuple[str, ...]:
        """Best effort after a fatal error: the firmware may not listen, but we must try."""
        link = self._link
        if link is None:
            return ()
        for data in self.proto.frame_best_effort(HEATERS_OFF):
            try:
                link.write(data)
            except LinkError:
                return ()
        return HEATERS_OFF

    def _finish(self, result: str, reason: str | None, end_script: Sequence[str]) -> None:
        p = self._print
        if p is None:
            return
        last = self._snapshot()  # the print's final progress, reported once before it is cleared
        self._print = None
        if self.on_status is not None:
            try:
                self.on_status(last)
            except Exception:  # noqa: BLE001  a faulty callback must not kill the driver
                pass
        now = self.clock()
        start = p.first_sent if p.first_sent is not None else now
        end = p.last_ack if (result == "completed" and p.last_ack is not None) else now
        elapsed = max(0.0, end - start)
        # The longest stretch without a temperature, from the first line sent to the end: a
        # max gap of 2.5 s or less means at least 0.4 Hz throughout.
        marks = [start, *[t for t in p.temp_times if t >= start], end]
        gaps = [b - a for a, b in zip(marks, marks[1:], strict=False)]
        self._outcome = PrintOutcome(
            result, reason, p.lines_sent, p.job.lines_total, self.proto.resends - p.resends_at_start,
            round(elapsed, 4), round(p.lines_sent / elapsed, 2) if elapsed > 0 else 0.0,
            temperature_samples=len(p.temp_times),
            temperature_max_gap_s=round(max(gaps), 3) if gaps else None,
            end_script=tuple(end_script))
        self._done.set()
        self._report_now()

    def _report_now(self) -> None:
        self._next_status = 0.0

    def _maybe_report(self) -> None:
        now = self.clock()
        if now < self._next_status and self._state is self._reported_state:
            return
        self._reported_state = self._state
        self._next_status = now + self.status_interval_s
        if self.on_status is not None:
            with self._cond:
                snap = self._snapshot()
            try:
                self.on_status(snap)
            except Exception:  # noqa: BLE001  a faulty callback must not kill the driver
                pass
