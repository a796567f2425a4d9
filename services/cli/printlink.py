"""``keyprint print FILE.gcode --port PORT`` and ``keyprint simulate-printer``.

``print`` exits 0 when the print completed and 1 when it did not (the reason on stderr); with
``--json`` the last stdout line is ``{"result", "reason", "lines_sent", "resends", "elapsed_s",
"lines_per_s", ...}``. ``simulate-printer`` prints the port path as its first stdout line and
runs until SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from dataclasses import asdict
from pathlib import Path

from shared.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("print", help="stream a G-code file to a Marlin printer")
    p.add_argument("file", type=Path)
    p.add_argument("--port", required=True, help="device path, pty or URL (rfc2217://host:port)")
    p.add_argument("--baud", type=int, default=115200)
    p.add_argument("--mode", choices=("window", "pingpong"), default="window")
    p.add_argument("--bufsize", type=int, default=4, help="the firmware's BUFSIZE (window size)")
    p.add_argument("--connect-timeout", type=float, default=15.0, help="seconds")
    p.add_argument("--json", action="store_true", help="last stdout line: the outcome as JSON")
    p.set_defaults(func=cmd_print)

    s = sub.add_parser("simulate-printer", help="a simulated Marlin 2.x printer on a pty")
    s.add_argument("--baud", type=int, default=115200, help="8N1 line rate emulated both ways (0: none)")
    s.add_argument("--bufsize", type=int, default=4, help="command buffer slots (BUFSIZE)")
    s.add_argument("--planner", type=int, default=16, help="planner blocks (BLOCK_BUFFER_SIZE)")
    s.add_argument("--rx-buffer", type=int, default=128, help="receive buffer bytes")
    s.add_argument("--advanced-ok", action="store_true", help="reply ok N<n> P<planner> B<buffer>")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--time-scale", type=float, default=1.0, help="heating and motion run X times faster")
    g.add_argument("--instant", action="store_true", help="no motion or heating time at all")
    s.add_argument("--dialect", choices=("marlin", "repetier"), default="marlin",
                   help="repetier: 'Error:expected line 40 got 41', 'Resend:40', 'ok 40', 'wait'")
    s.add_argument("--faults", default=None, help="e.g. corrupt:0.01,reset:400,runaway:2.5s (docs/printer-link.md)")
    s.add_argument("--no-autoreport", action="store_true", help="report Cap:AUTOREPORT_TEMP:0")
    s.add_argument("--no-ok-after-resend", action="store_true", help="send Resend without an ok")
    s.add_argument("--link", type=Path, default=None, help="symlink to the pty (survives disconnect faults)")
    s.add_argument("--log", type=Path, default=None, help="append every executed command, one a line")
    s.set_defaults(func=cmd_simulate)


# ---- print ------------------------------------------------------------------------------------
def _bar(status) -> str:
    p = status.progress
    t = status.temperatures
    temps = f"T {t.tool.actual or 0:.0f}/{t.tool.target or 0:.0f} B {t.bed.actual or 0:.0f}/{t.bed.target or 0:.0f}"
    if p is None:
        return f"{status.state.value:<11} {temps}"
    width = 30
    filled = int(width * p.percent / 100)
    layer = f" layer {p.layer}/{p.layers}" if p.layer else ""
    eta = f" ETA {int(p.eta_s // 60)}m{int(p.eta_s % 60):02d}s" if p.eta_s is not None else ""
    return (f"{status.state.value:<11} [{'#' * filled}{'-' * (width - filled)}] {p.percent:5.1f}% "
            f"{p.lines_sent}/{p.lines_total} lines{layer} {temps}{eta} resends {p.resends}")


def cmd_print(args: argparse.Namespace) -> int:
    from services.printer.link import LinkError
    from services.printer.runner import PrintRunner

    if args.baud <= 0:
        raise UserError(f"--baud {args.baud}: must be positive")
    if args.bufsize < 1:
        raise UserError(f"--bufsize {args.bufsize}: must be at least 1")
    from services.printer.gcode_job import scan_gcode

    scan_gcode(args.file)  # bad file: exit 2 before touching the printer
    tty = sys.stderr.isatty()
    lock = threading.Lock()

    def show(status) -> None:
        if tty:
            with lock:
                sys.stderr.write("\r" + _bar(status)[:200] + "\x1b[K")
                sys.stderr.flush()

    runner = PrintRunner(args.port, args.baud, args.mode, on_status=show, bufsize=args.bufsize,
                         reconnect=False)
    try:
        try:
            runner.connect(args.connect_timeout)
        except LinkError as e:
            print(f"keyprint: print failed: {e}", file=sys.stderr)
            if args.json:
                print(json.dumps({"result": "failed", "reason": str(e), "lines_sent": 0, "resends": 0,
                                  "elapsed_s": 0.0, "lines_per_s": 0.0}))
            return 1
        runner.start(args.file)
        try:
            outcome = runner.wait()
        except KeyboardInterrupt:
            print("\nkeyprint: cancelling (Ctrl-C again for an emergency stop)", file=sys.stderr)
            try:
                runner.cancel()
                outcome = runner.wait()
            except KeyboardInterrupt:
                runner.emergency_stop()
                outcome = runner.wait(10)
    finally:
        runner.close()
    if tty:
        sys.stderr.write("\n")
    assert outcome is not None
    summary = asdict(outcome)
    summary["end_script"] = list(outcome.end_script)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{outcome.result}: {outcome.lines_sent}/{outcome.lines_total} lines in {outcome.elapsed_s:.1f} s "
              f"({outcome.lines_per_s:.0f} lines/s), {outcome.resends} resends")
    if outcome.result != "completed":
        print(f"keyprint: print {outcome.result}: {outcome.reason}", file=sys.stderr)
        return 1
    return 0


# ---- simulate-printer -------------------------------------------------------------------------
def cmd_simulate(args: argparse.Namespace) -> int:
    from services.printer.simulator import SimConfig, SimulatedPrinter, parse_faults

    if args.baud < 0:
        raise UserError(f"--baud {args.baud}: must be 0 (no emulation) or positive")
    if args.bufsize < 1 or args.planner < 1 or args.rx_buffer < 8:
        raise UserError("--bufsize and --planner must be >= 1 and --rx-buffer >= 8")
    if args.time_scale <= 0:
        raise UserError(f"--time-scale {args.time_scale}: must be positive")
    config = SimConfig(baud=args.baud, bufsize=args.bufsize, planner_blocks=args.planner,
                       rx_buffer=args.rx_buffer, advanced_ok=args.advanced_ok,
                       time_scale=args.time_scale, instant=args.instant, dialect=args.dialect,
                       ok_after_resend=not args.no_ok_after_resend,
                       autoreport_temp=not args.no_autoreport, faults=parse_faults(args.faults))
    printer = SimulatedPrinter(config, link=args.link, log_path=args.log)
    path = printer.open()
    print(path, flush=True)

    def _stop(signum, frame) -> None:
        printer.request_stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        printer.run()
    finally:
        printer.stop()
    return 0
