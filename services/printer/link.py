"""The serial link: one open port through pyserial's ``serial_for_url``, owned by one process.

``SerialLink`` opens a device path, a pty or a URL (``rfc2217://host:port``, ``socket://``),
takes two locks so that a second process gets a clear ``PortBusy`` instead of a garbled print —
pyserial's ``exclusive=True`` (``flock`` on the device, which also works on a pty) and a lock
file naming the owner's pid (which also covers URLs) — and runs a reader thread that hands
each received line to a callback, so reading never blocks writing. Reconnecting is the
runner's job: a link object is one connection.

Errors: ``LinkError`` ⊃ ``PortBusy`` (another process owns it), ``PortUnavailable`` (cannot
open), ``LinkLost`` (read/write failed after opening).
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

import serial

from shared.errors import KeyprintError


class LinkError(KeyprintError):
    """The serial link failed."""


class PortBusy(LinkError):
    """Another process owns the port."""


class PortUnavailable(LinkError):
    """The port cannot be opened (missing, permissions, refused)."""


class LinkLost(LinkError):
    """The port went away after it was opened (cable pulled, printer off, pty closed)."""


def _is_url(port: str) -> bool:
    return "://" in port


class SerialLink:
    def __init__(self, port: str, baud: int, on_line: Callable[[str], None],
                 on_lost: Callable[[str], None], lock_dir: Path | None = None):
        self.port = port
        self.baud = baud
        self._on_line = on_line
        self._on_lost = on_lost
        self._lock_dir = Path(lock_dir or tempfile.gettempdir())
        self._serial: serial.SerialBase | None = None
        self._lock_fd: int | None = None
        self._write_lock = threading.Lock()
        self._reader: threading.Thread | None = None
        self._closing = threading.Event()
        self.bytes_written = 0

    # ---- ownership ---------------------------------------------------------------------------
    def _lock_path(self) -> Path:
        target = self.port if _is_url(self.port) else os.path.realpath(self.port)
        digest = hashlib.sha1(target.encode()).hexdigest()[:12]
        return self._lock_dir / f"keyprint-port-{digest}.lock"

    def _take_lock_file(self) -> None:
        path = self._lock_path()
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                owner = os.read(fd, 64).decode().strip() or "?"
            finally:
                os.close(fd)
            raise PortBusy(f"{self.port} is owned by another process (pid {owner}); "
                           "one process drives a printer at a time") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._lock_fd = fd

    def _release_lock_file(self) -> None:
        if self._lock_fd is not None:
            try:
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
                os.close(self._lock_fd)
            except OSError:
                pass
            self._lock_fd = None

    # ---- open / close ------------------------------------------------------------------------
    def open(self) -> None:
        self._take_lock_file()
        kwargs = {} if _is_url(self.port) else {"exclusive": True}
        try:
            ser = serial.serial_for_url(self.port, self.baud, timeout=0.25,
                                        write_timeout=5.0, **kwargs)
        except serial.SerialException as e:
            self._release_lock_file()
            text = str(e)
            if "exclusively lock" in text:
                raise PortBusy(f"{self.port} is owned by another process (its lock is taken)") from None
            raise PortUnavailable(f"cannot open {self.port}: {text}") from None
        except (OSError, ValueError) as e:
            self._release_lock_file()
            raise PortUnavailable(f"cannot open {self.port}: {e}") from None
        try:
            ser.reset_input_buffer()  # stale bytes from before we owned the port
        except (serial.SerialException, OSError):
            pass
        self._serial = ser
        self._closing.clear()
        self._reader = threading.Thread(target=self._read_loop, name=f"serial-reader {self.port}",
                                        daemon=True)
        self._reader.start()

    @property
    def is_open(self) -> bool:
        return self._serial is not None and not self._closing.is_set()

    def close(self) -> None:
        self._closing.set()
        ser, self._serial = self._serial, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(2)
        self._release_lock_file()

    # ---- I/O ---------------------------------------------------------------------------------
    def write(self, data: bytes) -> None:
        """Write all of ``data`` (thread-safe: the emergency stop may come from any thread)."""
        ser = self._serial
        if ser is None:
            raise LinkLost(f"{self.port} is not open")
        with self._write_lock:
            try:
                ser.write(data)
            except (serial.SerialException, OSError) as e:
                raise LinkLost(f"write to {self.port} failed: {e}") from None
        self.bytes_written += len(data)

    def _read_loop(self) -> None:
        buf = bytearray()
        ser = self._serial
        reason = "closed"
        try:
            while not self._closing.is_set() and ser is not None:
                chunk = ser.read(ser.in_waiting or 1)
                if not chunk:
                    continue
                buf += chunk
                while True:
                    i = buf.find(b"\n")
                    if i < 0:
                        break
                    line = bytes(buf[:i]).rstrip(b"\r").decode("utf-8", errors="replace")
                    del buf[: i + 1]
                    if line.strip():
                        self._on_line(line)
                if len(buf) > 4096:
                    buf.clear()  # no newline in 4 KB: noise, not a reply
        except (serial.SerialException, OSError, TypeError, AttributeError) as e:
            reason = f"serial link lost: {e}"
        if not self._closing.is_set():
            self._on_lost(reason)
