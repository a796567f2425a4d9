"""The simulated printer's I/O shell: a pty whose master side is driven by ``MarlinCore``.

    printer = SimulatedPrinter(SimConfig(instant=True), link=tmp / "printer")
    port = printer.start()          # a thread; ``port`` is the path a host opens
    ...
    printer.stop()

The shell keeps its own descriptor of the pty's slave side open, so the master never sees a
hang-up while no host is connected (the board stays powered when the host closes the port).
A ``disconnect`` fault closes the pty as an unplugged cable does; a fresh one appears after
``reconnect_after_s`` behind the same ``link`` symlink (like ``/dev/serial/by-id/...``).
"""

from __future__ import annotations

import errno
import os
import select
import threading
import time
import tty
from pathlib import Path

from .core import MarlinCore, SimConfig

MAX_PENDING = 64 * 1024


class SimulatedPrinter:
    def __init__(self, config: SimConfig, link: Path | None = None, log_path: Path | None = None,
                 clock=time.monotonic):
        self.config = config
        self.link = Path(link) if link else None
        self.clock = clock
        self._log_file = open(log_path, "a", buffering=1, encoding="utf-8") if log_path else None  # noqa: SIM115
        self.core = MarlinCore(config, clock(), log=self._log if self._log_file else None)
        self._master = self._slave = -1
        self.slave_path = ""
        self._stop_r, self._stop_w = os.pipe()
        self._stopped = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending = bytearray()
        self.disconnects = 0

    def _log(self, command: str) -> None:
        assert self._log_file is not None
        self._log_file.write(command + "\n")

    @property
    def path(self) -> str:
        return str(self.link) if self.link else self.slave_path

    def open(self) -> str:
        """Create the pty (and point ``link`` at it); returns the path hosts open."""
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.slave_path = os.ttyname(self._slave)
        if self.link:
            tmp = self.link.with_name(self.link.name + ".tmp")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(self.slave_path)
            os.replace(tmp, self.link)
        return self.path

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = -1

    def start(self) -> str:
        path = self.open()
        self._thread = threading.Thread(target=self.run, name="simulated-printer", daemon=True)
        self._thread.start()
        return path

    def request_stop(self) -> None:
        """Ask ``run`` to return (safe from a signal handler)."""
        self._stopped.set()
        try:
            os.write(self._stop_w, b"x")
        except OSError:
            pass

    def stop(self) -> None:
        self.request_stop()
        if self._thread is not None:
            self._thread.join(5)
        self._close_pty()
        if self.link:
            self.link.unlink(missing_ok=True)
        if self._log_file:
            self._log_file.close()
            self._log_file = None
        for fd in (self._stop_r, self._stop_w):
            try:
                os.close(fd)
            except OSError:
                pass

    def run(self) -> None:
        """The event loop: sleep in select() until bytes arrive or the core's next wakeup."""
        if self._master < 0:
            self.open()
        core = self.core
        while not self._stopped.is_set():
            now = self.clock()
            core.step(now)
            self._pending += core.take_output(now)
            if len(self._pending) > MAX_PENDING:
                del self._pending[: len(self._pending) - MAX_PENDING]
            self._flush()
            if core.disconnect_requested:
                self._unplug()
                continue
            wake = core.next_wakeup()
            timeout = 0.5 if wake is None else min(0.5, max(0.0, wake - self.clock()))
            if 0.0 < timeout < 0.0003:
                continue  # due within a few bytes' time: a sleep would cost a scheduler round trip
            wlist = [self._master] if self._pending else []
            try:
                r, _, _ = select.select([self._master, self._stop_r], wlist, [], timeout)
            except (OSError, ValueError):
                break
            if self._master in r:
                try:
                    data = os.read(self._master, 65536)
                except OSError as e:
                    if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                        continue
                    data = b""
                if data:
                    core.receive(data, self.clock())

    def _flush(self) -> None:
        while self._pending:
            try:
                n = os.write(self._master, self._pending)
            except OSError as e:
                if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    return
                self._pending.clear()
                return
            del self._pending[:n]

    def _unplug(self) -> None:
        self.disconnects += 1
        self._close_pty()
        self._pending.clear()
        if self._stopped.wait(self.config.faults.reconnect_after_s):
            return
        self.open()
        self.core.disconnect_requested = False
        self.core.reset(self.clock())  # plugging USB back in resets the board (DTR)
