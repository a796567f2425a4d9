"""Streaming throughput of the print runner on the simulated Marlin (``--instant``): lines per
second and the fraction of the line-rate limit, window vs ping-pong, at 115200 and 250000 baud.

The limit is what the wire allows: baud / 10 bytes per second (8N1) over the mean framed line
length (``N<n> <cmd>*<cs>\\n``). The simulator runs as its own process (``keyprint
simulate-printer``), the runner in this one, as in production. Medians of REPEATS runs.
"""

from __future__ import annotations

import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.printer.gcode_job import job_commands, scan_gcode  # noqa: E402
from services.printer.protocol import frame  # noqa: E402
from services.printer.runner import PrintRunner  # noqa: E402

REPEATS = 3
MOVES = 2000
TARGET = 0.90


def write_gcode(path: Path) -> None:
    lines = ["; estimated printing time (normal mode) = 5m 0s", "M140 S60", "M104 S210", "M190 S60",
             "M109 S210", "G28", "G90", "M83", "G92 E0"]
    layers = 10
    for layer in range(layers):
        lines += [f";LAYER:{layer}", f"G1 Z{0.2 * (layer + 1):.2f} F600"]
        for i in range(MOVES // layers):  # short perimeter segments, as a key's curves slice to
            a = 2 * math.pi * i / (MOVES // layers)
            lines.append(f"G1 X{50 + 10 * math.cos(a):.3f} Y{50 + 10 * math.sin(a):.3f} E0.0123")
    lines += ["M104 S0", "M140 S0", "M84"]
    path.write_text("\n".join(lines) + "\n")


def mean_framed_length(path: Path, first_line_no: int = 3) -> float:
    job = scan_gcode(path)
    sizes = [len(frame(first_line_no + i, c.text)) for i, c in enumerate(job_commands(job))]
    return sum(sizes) / len(sizes)


def run_once(path: Path, baud: int, mode: str) -> dict:
    sim = subprocess.Popen([sys.executable, "-m", "services.cli", "simulate-printer", "--instant",
                            "--baud", str(baud)], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        port = sim.stdout.readline().strip()
        runner = PrintRunner(port, baud, mode, reconnect=False)
        try:
            runner.connect(20)
            runner.start(path)
            outcome = runner.wait(600)
        finally:
            runner.close()
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.wait(10)
    assert outcome is not None and outcome.result == "completed", outcome
    return {"lines_per_s": outcome.lines_per_s, "resends": outcome.resends,
            "temp_hz": outcome.temperature_samples / outcome.elapsed_s,
            "max_gap": outcome.temperature_max_gap_s or 0.0}


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.gcode"
        write_gcode(path)
        mean_len = mean_framed_length(path)
        rows = []
        for baud in (115200, 250000):
            limit = baud / 10 / mean_len
            for mode in ("window", "pingpong"):
                runs = [run_once(path, baud, mode) for _ in range(REPEATS)]
                lps = statistics.median(r["lines_per_s"] for r in runs)
                best = max(r["lines_per_s"] for r in runs)
                rows.append((baud, mode, lps, lps / limit, limit, best / limit, max(r["max_gap"] for r in runs),
                             statistics.median(r["temp_hz"] for r in runs), sum(r["resends"] for r in runs)))
    out = ["## Serial streaming (print runner → simulated Marlin, `--instant`)", "",
           f"`bench/bench_serial.py`: {MOVES + 14} G-code lines (short G1 segments with E), mean framed "
           f"line {mean_len:.1f} bytes; the simulator (BUFSIZE 4, 128-byte receive buffer, 8N1 line "
           f"rate emulated both ways) runs as its own process. Median of {REPEATS} runs per row; "
           "the limit is baud ÷ 10 bytes/s over the mean framed line. Target: window ≥ "
           f"{TARGET:.0%} of the limit; temperatures ≥ 0.4 Hz throughout, i.e. no stretch of the print "
           "(first line sent to last acknowledged) longer than 2.5 s without a reading.", "",
           "| baud | mode | lines/s | limit lines/s | of limit (median) | best run | longest temp. gap s | min. temp. rate Hz | resends |",
           "| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for baud, mode, lps, frac, limit, best, gap, _hz, resends in rows:
        mark = " ✅" if mode == "window" and frac >= TARGET else (" ❌" if mode == "window" else "")
        out.append(f"| {baud} | {mode} | {lps:.0f} | {limit:.0f} | {frac:.1%}{mark} | {best:.1%} | {gap:.2f} | {1 / gap if gap else 0:.2f} | {resends} |")
    win = {b: f for b, m, _, f, *_ in rows if m == "window"}
    pp = {b: f for b, m, _, f, *_ in rows if m == "pingpong"}
    load = os.getloadavg()[0]
    out += ["", f"Load average during the run: {load:.1f} on {os.cpu_count()} cores (the machine is shared: "
            "a busy host or simulator process shows up as a lower fraction).",
            "", "Window over ping-pong: " + ", ".join(f"{win[b] / pp[b]:.2f}× at {b}" for b in win) + "."]
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
