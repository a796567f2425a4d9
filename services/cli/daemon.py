"""``keyprint printer-daemon``: run one printer for the job API (the printer host's only process).

    keyprint printer-daemon --api URL --token T --printer NAME --port PORT [--baud B] [--mode window|pingpong]
    keyprint printer-daemon --api URL --token T --printer NAME --simulate [--sim-time-scale X | --sim-instant]

The token may also come from ``--token-file`` or the ``KEYPRINT_PRINTER_TOKEN`` environment
variable (so it stays out of ``ps``). ``--simulate`` starts ``keyprint simulate-printer`` as a
child and drives the pty it opens: the compose ``sim`` profile and tests use it.
SIGTERM or Ctrl-C stops the daemon; a print in progress is cancelled on the printer (heaters off)
and reported ``interrupted``.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

from shared.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("printer-daemon", help="drive one printer for the job API")
    p.add_argument("--api", required=True, metavar="URL", help="the job API, e.g. http://farm:8000")
    p.add_argument("--token", help="a printer-role API token (default $KEYPRINT_PRINTER_TOKEN)")
    p.add_argument("--token-file", type=Path, help="read the token from this file")
    p.add_argument("--printer", required=True, metavar="NAME", help="the printer's name in the API")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", help="serial port: a device, a pty, or a pyserial URL (rfc2217://...)")
    where.add_argument("--simulate", action="store_true", help="start a simulated Marlin printer and use it")
    p.add_argument("--baud", type=int, default=115200)
    p.add_argument("--mode", choices=("window", "pingpong"), default="window", help="serial flow control")
    p.add_argument("--spool", type=Path, help="where claimed G-code is kept (default a temporary dir)")
    p.add_argument("--heartbeat", type=Path, help="touch this file on every loop pass (container healthcheck)")
    p.add_argument("--sim-time-scale", type=float, default=10.0, help="with --simulate: motion time divisor")
    p.add_argument("--sim-instant", action="store_true", help="with --simulate: no motion time at all")
    p.add_argument("--sim-log", type=Path, help="with --simulate: the simulator's command log")
    p.add_argument("--sim-faults", help="with --simulate: the simulator's --faults SPEC")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    p.set_defaults(func=cmd_printer_daemon)


def read_token(token: str | None, token_file: Path | None) -> str:
    if token_file is not None:
        try:
            token = token_file.read_text().strip()
        except OSError as e:
            raise UserError(f"cannot read the token file {token_file}: {e.strerror}") from e
    token = token or os.environ.get("KEYPRINT_PRINTER_TOKEN", "").strip()
    if not token:
        raise UserError("no printer token: pass --token, --token-file or set KEYPRINT_PRINTER_TOKEN")
    return token


@dataclass
class Simulator:
    """A ``keyprint simulate-printer`` child process and the pty it opened."""

    process: subprocess.Popen
    port: str

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def spawn_simulator(sim_args: list[str], *, startup_timeout_s: float = 20.0) -> Simulator:
    """Start the simulated printer; its first stdout line is its pty path."""
    cmd = [sys.executable, "-m", "services.cli", "simulate-printer", *sim_args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=None, text=True, bufsize=1)
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(startup_timeout_s)
    port = line[0].strip() if line else ""
    if not port:
        proc.kill()
        proc.wait()
        raise UserError(f"the simulated printer did not start (exit {proc.returncode}): {' '.join(cmd)}")
    # keep draining its stdout so it can never block on a full pipe
    threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
    return Simulator(process=proc, port=port)


def simulator_args(args: argparse.Namespace) -> list[str]:
    out = ["--baud", str(args.baud)]
    out += ["--instant"] if args.sim_instant else ["--time-scale", str(args.sim_time_scale)]
    if args.sim_log:
        out += ["--log", str(args.sim_log)]
    if args.sim_faults:
        out += ["--faults", args.sim_faults]
    return out


def cmd_printer_daemon(args: argparse.Namespace) -> int:
    import tempfile

    from services.printer.apiclient import PrinterApi
    from services.printer.daemon import DaemonConfig, PrinterDaemon, print_runner_factory

    logging.basicConfig(
        level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr
    )
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per request at 2 Hz is noise
    token = read_token(args.token, args.token_file)
    if args.baud <= 0:
        raise UserError(f"--baud must be positive, not {args.baud}")
    try:
        api = PrinterApi(args.api, token)
    except ValueError as e:
        raise UserError(str(e)) from e
    sim = spawn_simulator(simulator_args(args)) if args.simulate else None
    port = sim.port if sim else args.port
    spool_tmp = None
    if args.spool is None:
        spool_tmp = tempfile.TemporaryDirectory(prefix=f"keyprint-spool-{args.printer}-")
    spool = args.spool or Path(spool_tmp.name)
    cfg = DaemonConfig(printer=args.printer, port=port, baud=args.baud, spool_dir=spool, heartbeat=args.heartbeat)
    daemon = PrinterDaemon(api, cfg, print_runner_factory(port, args.baud, args.mode))

    def _stop(signum, frame):  # noqa: ARG001 - signal handler signature
        daemon.stop()

    previous = {s: signal.signal(s, _stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        daemon.run()
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        api.close()
        if sim:
            sim.stop()
        if spool_tmp:
            spool_tmp.cleanup()
    return 0
