"""The printer daemon: one process per printer, owning its serial port and talking to the job API.

It registers its printer, then loops on one thread: claim the next queued job (1 Hz while idle),
fetch its G-code, stream it with the print runner, report state, temperatures and progress at
2 Hz, apply the operator's commands that come back in each reply (so they take effect within a
second), and deliver the print's result. The print itself never waits for the API: if the API
goes away mid-print the printer keeps printing, reports resume when the API is back, and the
result is held until it has been delivered. A lost printer or API is retried with backoff; the
printer stays registered and reports ``offline`` or ``error`` meanwhile. A print cut off by a
disconnect or firmware reset ends ``interrupted`` with the runner's reason; it is never resumed.

The runner is anything with the ``Runner`` shape below (``services.printer.runner.PrintRunner``
in production); the daemon only drives it, so the loop can be tested against a real API and a
simulated printer on a pty.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from services.printer.apiclient import ApiRejected, ApiUnavailable, Backoff, PrinterApi
from shared.schemas.job import (
    PrinterCommand,
    PrinterState,
    PrinterStatusReport,
    PrintProgress,
    PrintResult,
    Temperatures,
)

log = logging.getLogger("keyprint.printer.daemon")

RESULTS = ("completed", "failed", "cancelled", "interrupted")


class Runner(Protocol):
    """What the daemon needs of a print runner (``PrintRunner``)."""

    def connect(self) -> Any: ...
    def wait(self, timeout: float | None = None) -> Any: ...
    def start(self, gcode: Path) -> Any: ...
    def pause(self) -> Any: ...
    def resume(self) -> Any: ...
    def cancel(self) -> Any: ...
    def emergency_stop(self) -> Any: ...
    def status(self) -> Any: ...
    def close(self) -> Any: ...


@dataclass
class DaemonConfig:
    printer: str
    port: str
    baud: int = 115200
    spool_dir: Path = Path("./spool")  # where claimed G-code is kept while it prints
    claim_interval_s: float = 1.0
    report_interval_s: float = 0.5
    handshake_timeout_s: float = 15.0  # an open port whose firmware never answers M110/M115
    heartbeat: Path | None = None  # touched on every loop pass, for a container healthcheck
    printer_backoff: Backoff = field(default_factory=lambda: Backoff(base=0.5, cap=15.0))
    api_backoff: Backoff = field(default_factory=lambda: Backoff(base=0.5, cap=10.0))


@dataclass
class _Print:
    job_id: str
    gcode: Path
    started: float  # time.monotonic()


@dataclass
class _PendingResult:
    job_id: str
    result: PrintResult
    final_progress: PrintProgress | None = None  # a completed print's 100 %, reported before the result
    attempts: int = 0
    next_try: float = 0.0


@dataclass
class _Retry:
    """When to try something again after it failed ``failures`` times in a row."""

    backoff: Backoff
    failures: int = 0
    next_try: float = 0.0

    def failed(self, now: float) -> float:
        delay = self.backoff.delay(self.failures)
        self.failures += 1
        self.next_try = now + delay
        return delay

    def succeeded(self) -> None:
        self.failures = 0
        self.next_try = 0.0

    def due(self, now: float) -> bool:
        return now >= self.next_try


class PrinterDaemon:
    """Drives one printer for the job API. ``run()`` blocks until ``stop()`` (from any thread)."""

    def __init__(
        self,
        api: PrinterApi,
        config: DaemonConfig,
        runner_factory: Callable[[], Runner],
        *,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.api = api
        self.cfg = config
        self._new_runner = runner_factory
        self._clock = clock
        self._stop = threading.Event()
        self._runner: Runner | None = None
        self._handshaking: Runner | None = None  # opened, waiting for the firmware's handshake
        self._handshake_deadline = 0.0
        self._last_progress: PrintProgress | None = None
        self._registered = False
        self._print: _Print | None = None
        self._pending: _PendingResult | None = None
        self._printer_error: str | None = None
        self._firmware: str | None = None
        self._register_retry = _Retry(config.api_backoff)
        self._connect_retry = _Retry(config.printer_backoff)
        self._api_retry = _Retry(config.api_backoff)
        self._next_claim = 0.0
        self._next_report = 0.0
        self.api_reachable = False
        self.prints_finished = 0

    # -- lifecycle --------------------------------------------------------------------------

    def stop(self) -> None:
        self._stop.set()

    @property
    def registered(self) -> bool:
        return self._registered

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def run(self) -> None:
        log.info("printer daemon for %s on %s at %s", self.cfg.printer, self.cfg.port, self.api.base_url)
        self.cfg.spool_dir.mkdir(parents=True, exist_ok=True)
        try:
            while not self._stop.is_set():
                self.step()
                if self.cfg.heartbeat is not None:
                    self.cfg.heartbeat.touch()
                self._stop.wait(self._sleep_time())
        finally:
            self._shutdown()

    def step(self) -> None:
        """One pass of the loop; each part runs only when it is due."""
        now = self._clock()
        if not self._registered and self._register_retry.due(now):
            self._register(now)
        self._watch_printer(now)
        if self._pending is not None and now >= self._pending.next_try:
            self._deliver_result(now)
        if self._registered and now >= self._next_report:
            self._next_report = now + self.cfg.report_interval_s
            self._report(now)
        if self._can_claim() and now >= self._next_claim and self._api_retry.due(now):
            self._next_claim = now + self.cfg.claim_interval_s
            self._claim(now)

    def _sleep_time(self) -> float:
        now = self._clock()
        deadlines = [self._next_report, self._next_claim if self._can_claim() else now + 1.0]
        if self._pending is not None:
            deadlines.append(self._pending.next_try)
        if self._runner is None:
            deadlines.append(now + 0.1 if self._handshaking is not None else self._connect_retry.next_try)
        if not self._registered:
            deadlines.append(self._register_retry.next_try)
        if self._print is not None:
            deadlines.append(now + 0.1)  # notice the end of a print promptly
        return max(0.02, min(min(deadlines) - now, 0.5))

    def _shutdown(self) -> None:
        """Stopped mid-print: stop the printer safely (cancel runs the end script) and say why."""
        if self._handshaking is not None:
            self._close(self._handshaking)
            self._handshaking = None
        if self._print is not None and self._runner is not None:
            log.warning("stopping during the print of job %s: cancelling it on the printer", self._print.job_id)
            try:
                self._runner.cancel()
                deadline = self._clock() + 15.0  # the end script: heaters off, park
                while self._runner.wait(0.25) is None and self._clock() < deadline:
                    self._report(self._clock())  # stay alive for the API's staleness rule
            except Exception as e:  # the printer may already be gone
                log.warning("cancel on shutdown failed: %s", e)
            self._finish(
                PrintResult(
                    result="interrupted",
                    reason="printer daemon was stopped during the print",
                    elapsed_s=self._clock() - self._print.started,
                )
            )
        deadline = self._clock() + 5.0
        while self._pending is not None and self._clock() < deadline:
            self._deliver_result(self._clock())
            if self._pending is not None:
                time.sleep(0.2)
        if self._registered:
            try:
                self.api.report_status(
                    self.cfg.printer,
                    PrinterStatusReport(state=PrinterState.offline, error="printer daemon stopped"),
                )
            except Exception:
                pass
        self._close_runner()

    # -- the printer ------------------------------------------------------------------------

    def _watch_printer(self, now: float) -> None:
        """Notice the end of a print, and a printer that needs a fresh connection.

        The runner reconnects by itself after a lost link (state ``offline``/``connecting``), so
        the daemon leaves it alone then. A halted firmware (``error``: a fatal error or an
        emergency stop) only recovers by a reset, which reopening the port does on Marlin boards
        (DTR), so an idle printer in ``error`` gets a new connection after a backoff.
        """
        if self._runner is None:
            if (self._handshaking is not None or self._connect_retry.due(now)) and not self._stop.is_set():
                self._connect(now)
            return
        if self._print is not None:
            outcome = _result_of(self._runner)
            if outcome is not None:
                if outcome.elapsed_s is None:
                    outcome.elapsed_s = now - self._print.started
                self._finish(outcome)
        st = self._status()
        if self._print is None and st is not None and st.state is PrinterState.error:
            self._printer_error = st.error or "printer error"
            delay = self._connect_retry.failed(now)
            log.warning("printer halted (%s); reconnecting in %.1f s", self._printer_error, delay)
            self._close_runner()

    def _connect(self, now: float) -> None:
        """Open the port (errors at once) and wait for the handshake without blocking the loop.

        The handshake is awaited in slices of the loop, so the daemon keeps reporting
        ``connecting`` and a stop request is honoured while a silent firmware is being tried.
        """
        runner = self._handshaking
        try:
            if runner is None:
                runner = self._new_runner()
                self._handshaking = runner
                self._handshake_deadline = now + self.cfg.handshake_timeout_s
            runner.connect(timeout=0.05)
        except Exception as e:
            if _is_handshake_timeout(e) and now < self._handshake_deadline:
                return  # the firmware may still be booting: try again on the next pass
            self._printer_error = f"cannot connect to the printer on {self.cfg.port}: {_describe(e)}"
            delay = self._connect_retry.failed(now)
            log.warning("%s; retrying in %.1f s", self._printer_error, delay)
            self._handshaking = None
            try:
                runner.close()
            except Exception:
                pass
            return
        self._handshaking = None
        self._runner = runner
        self._connect_retry.succeeded()
        self._printer_error = None
        st = self._status()
        if st is not None and st.firmware:
            self._firmware = st.firmware
        log.info("printer %s connected on %s (%s)", self.cfg.printer, self.cfg.port, self._firmware or "firmware unknown")

    def _close_runner(self) -> None:
        if self._runner is not None:
            self._close(self._runner)
            self._runner = None

    @staticmethod
    def _close(runner: Runner) -> None:
        try:
            runner.close()
        except Exception as e:
            log.debug("closing the runner: %s", e)

    def _status(self) -> _Status | None:
        if self._runner is None:
            return None
        try:
            return _Status.of(self._runner.status())
        except Exception as e:
            return _Status(state=PrinterState.error, error=f"printer status unavailable: {_describe(e)}")

    # -- the API ----------------------------------------------------------------------------

    def _register(self, now: float) -> None:
        try:
            self.api.register(self.cfg.printer, self.cfg.port, self.cfg.baud, self._firmware)
        except (ApiUnavailable, ApiRejected) as e:
            delay = self._register_retry.failed(now)
            self.api_reachable = not isinstance(e, ApiUnavailable)
            log.warning("cannot register printer %s: %s; retrying in %.1f s", self.cfg.printer, e, delay)
            return
        self._registered = True
        self.api_reachable = True
        self._register_retry.succeeded()
        log.info("registered printer %s", self.cfg.printer)

    def _report(self, now: float) -> None:
        report = self._status_report()
        try:
            reply = self.api.report_status(self.cfg.printer, report)
        except ApiUnavailable as e:
            if self.api_reachable:
                log.warning("API unreachable: %s (the printer carries on)", e)
            self.api_reachable = False
            self._api_retry.failed(now)
            return
        except ApiRejected as e:
            if e.status_code == 404 and self._print is None:
                log.warning("the API no longer knows printer %s; registering again", self.cfg.printer)
                self._registered = False
            else:
                log.warning("status report rejected: %s", e)
            return
        if not self.api_reachable:
            log.info("API reachable again")
        self.api_reachable = True
        self._api_retry.succeeded()
        for command in reply.commands:
            self._obey(command)

    def _status_report(self) -> PrinterStatusReport:
        st = self._status()
        if st is None:
            state = PrinterState.connecting if self._connect_retry.failures == 0 else PrinterState.offline
            return PrinterStatusReport(
                state=state, firmware=self._firmware, error=self._printer_error
            )
        job_id = self._print.job_id if self._print is not None else None
        state = st.state
        if self._print is None and state in (PrinterState.printing, PrinterState.paused):
            state = PrinterState.operational  # a print that ended but whose runner state lags
        progress = st.progress if job_id is not None else None
        if progress is not None:
            self._last_progress = progress
        return PrinterStatusReport(
            state=state,
            temperatures=st.temperatures,
            job_id=job_id,
            progress=progress,
            firmware=st.firmware or self._firmware,
            error=st.error,
        )

    def _obey(self, command: PrinterCommand) -> None:
        runner = self._runner
        log.info("operator command: %s", command.value)
        try:
            if command is PrinterCommand.emergency_stop:
                if runner is not None:
                    runner.emergency_stop()
                return
            if runner is None or self._print is None:
                log.info("ignoring %s: nothing is printing", command.value)
                return
            if command is PrinterCommand.pause:
                runner.pause()
            elif command is PrinterCommand.resume:
                runner.resume()
            elif command is PrinterCommand.cancel:
                runner.cancel()
        except Exception as e:
            log.warning("%s failed: %s", command.value, _describe(e))

    def _can_claim(self) -> bool:
        if not self._registered or self._print is not None or self._pending is not None:
            return False
        if self._stop.is_set() or self._runner is None:
            return False
        st = self._status()
        return st is not None and st.state is PrinterState.operational

    def _claim(self, now: float) -> None:
        try:
            claim = self.api.claim(self.cfg.printer)
        except ApiUnavailable as e:
            self._api_retry.failed(now)
            self.api_reachable = False
            log.warning("claim failed: %s", e)
            return
        except ApiRejected as e:
            log.warning("claim rejected: %s", e)
            if e.status_code == 404:
                self._registered = False
            elif e.status_code == 409:
                # The API has a job on this printer that we are not printing (a claim whose reply
                # was lost, or a print of a previous daemon): registering again ends it
                # ``interrupted`` and frees the printer, rather than leaving it stuck forever.
                self._registered = False
                self._register_retry.succeeded()
            return
        self.api_reachable = True
        if claim is None:
            return
        job_id = claim.job.id
        gcode = self.cfg.spool_dir / f"{job_id}.gcode"
        started = self._clock()
        self._print = _Print(job_id=job_id, gcode=gcode, started=started)
        log.info("claimed job %s", job_id)
        try:
            # a few seconds of retries (below the API's staleness limit): the API may be restarting
            size = self.api.download(claim.gcode_url, gcode, retries=5)
        except ApiUnavailable as e:
            # nothing was printed and the cause is transient: interrupted (retryable), not failed
            self._finish(PrintResult(result="interrupted", reason=f"could not fetch the G-code: {e}", elapsed_s=0.0))
            return
        except ApiRejected as e:
            self._finish(PrintResult(result="failed", reason=f"could not fetch the G-code: {e}", elapsed_s=0.0))
            return
        if size == 0:
            self._finish(PrintResult(result="failed", reason="the job's G-code is empty", elapsed_s=0.0))
            return
        try:
            assert self._runner is not None
            self._runner.start(gcode)
        except Exception as e:
            self._finish(
                PrintResult(result="failed", reason=f"the printer refused the print: {_describe(e)}", elapsed_s=0.0)
            )
            return
        self._print.started = self._clock()
        self._next_report = 0.0  # tell the API at once that the print runs
        log.info("printing job %s (%d bytes of G-code)", job_id, size)

    def _finish(self, result: PrintResult) -> None:
        assert self._print is not None
        log.info("job %s ended %s%s", self._print.job_id, result.result, f": {result.reason}" if result.reason else "")
        final = None
        last = self._last_progress
        if result.result == "completed" and last is not None:
            # every line was acknowledged: the job's record should end at 100 %, not at the last 2 Hz sample
            final = last.model_copy(update={
                "lines_sent": last.lines_total, "bytes_sent": last.bytes_total, "percent": 100.0,
                "layer": last.layers or last.layer, "eta_s": 0.0,
                "elapsed_s": result.elapsed_s if result.elapsed_s is not None else last.elapsed_s,
            })
        self._last_progress = None
        self._pending = _PendingResult(job_id=self._print.job_id, result=result, final_progress=final)
        self._print.gcode.unlink(missing_ok=True)
        self._print = None
        self.prints_finished += 1
        self._deliver_result(self._clock())

    def _deliver_result(self, now: float) -> None:
        p = self._pending
        if p is None:
            return
        try:
            if p.final_progress is not None:
                st = self._status()
                try:
                    self.api.report_status(self.cfg.printer, PrinterStatusReport(
                        state=PrinterState.printing,  # the print's last report; the next one says idle
                        temperatures=st.temperatures if st is not None else Temperatures(),
                        job_id=p.job_id, progress=p.final_progress,
                        firmware=self._firmware))
                except ApiRejected as e:
                    log.warning("final progress of job %s refused: %s", p.job_id, e)
                p.final_progress = None
            self.api.post_result(p.job_id, p.result)
        except ApiUnavailable as e:
            p.attempts += 1
            p.next_try = now + self.cfg.api_backoff.delay(min(p.attempts, 8))
            log.warning("cannot deliver the result of job %s yet: %s", p.job_id, e)
            return
        except ApiRejected as e:
            # e.g. 409: the API already ended the job (it went stale while we were away)
            log.warning("the API refused the result of job %s: %s", p.job_id, e)
        self._pending = None
        self._next_claim = now + self.cfg.claim_interval_s  # let the bed be seen clear before the next


@dataclass
class _Status:
    """The runner's status reduced to what a report carries."""

    state: PrinterState
    temperatures: Temperatures = field(default_factory=Temperatures)
    progress: PrintProgress | None = None
    firmware: str | None = None
    error: str | None = None

    @classmethod
    def of(cls, raw: Any) -> _Status:
        get = raw.get if isinstance(raw, dict) else (lambda k, d=None: getattr(raw, k, d))
        state = get("state")
        state = PrinterState(state.value if hasattr(state, "value") else state)
        temps = get("temperatures") or Temperatures()
        if not isinstance(temps, Temperatures):
            temps = Temperatures.model_validate(temps if isinstance(temps, dict) else temps.model_dump())
        prog = get("progress")
        if prog is not None and not isinstance(prog, PrintProgress):
            prog = PrintProgress.model_validate(prog if isinstance(prog, dict) else prog.model_dump())
        fw = get("firmware")
        if fw is not None and not isinstance(fw, str):
            fw = getattr(fw, "name", None) or str(fw)
        return cls(state=state, temperatures=temps, progress=prog, firmware=fw, error=get("error"))


def print_runner_factory(port: str, baud: int = 115200, mode: str = "window") -> Callable[[], Runner]:
    """New ``PrintRunner`` connections to ``port`` (imported here: the runner owns pyserial)."""
    from services.printer.runner import PrintRunner

    def make() -> Runner:
        return PrintRunner(port, baud, mode)

    return make


def _result_of(runner: Any) -> PrintResult | None:
    """The runner's finished print as a ``PrintResult``, or None while it runs (or none ran)."""
    if runner is None:
        return None
    outcome = runner.wait(0)
    if outcome is None:
        return None
    get = outcome.get if isinstance(outcome, dict) else (lambda k, d=None: getattr(outcome, k, d))
    result = get("result")
    result = getattr(result, "value", result)
    if result not in RESULTS:
        return None
    return PrintResult(result=result, reason=get("reason"), elapsed_s=get("elapsed_s"))


def _is_handshake_timeout(e: BaseException) -> bool:
    """The runner's ``ConnectTimeout``: the port is open but the firmware has not answered yet."""
    return type(e).__name__ == "ConnectTimeout"


def _describe(e: BaseException) -> str:
    return str(e) or type(e).__name__
