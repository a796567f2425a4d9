"""Run the benchmarks under bench/ and write their tables into docs/benchmarks.md.

Each ``bench/bench_*.py`` is run as its own process and prints one Markdown section on stdout
(starting with a ``## `` heading). The section replaces the one between that script's markers in
docs/benchmarks.md, so one benchmark can be rerun on its own:

    .venv/bin/python bench/run.py                   # all of them
    .venv/bin/python bench/run.py bench_slicer      # just one
"""

from __future__ import annotations

import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "benchmarks.md"
HEADER = """# Benchmarks

Written by `make bench` (`bench/run.py`); each section comes from one `bench/bench_*.py` script and
can be rerun alone with `.venv/bin/python bench/run.py bench_NAME`. The machines are shared and
noisy: figures are medians, and speed targets are ratios to a baseline measured in the same run.
"""


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}:start -->", f"<!-- {name}:end -->"


def _splice(doc: str, name: str, body: str) -> str:
    start, end = _markers(name)
    block = f"{start}\n{body.strip()}\n{end}"
    pattern = re.compile(re.escape(start) + ".*?" + re.escape(end), re.S)
    if pattern.search(doc):
        return pattern.sub(lambda _m: block, doc)
    return doc.rstrip() + "\n\n" + block + "\n"


def main(argv: list[str]) -> int:
    scripts = sorted((ROOT / "bench").glob("bench_*.py"))
    if argv:
        wanted = {a.removesuffix(".py") for a in argv}
        scripts = [s for s in scripts if s.stem in wanted]
        missing = wanted - {s.stem for s in scripts}
        if missing:
            print(f"bench: no such benchmark: {', '.join(sorted(missing))}", file=sys.stderr)
            return 2
    failed = []
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for script in scripts:
        t0 = time.monotonic()
        print(f"== {script.stem}", flush=True)
        proc = subprocess.run(
            [sys.executable, str(script)], cwd=ROOT, env=env, capture_output=True, text=True
        )
        sys.stderr.write(proc.stderr[-4000:])
        if proc.returncode != 0 or "## " not in proc.stdout:
            failed.append(script.stem)
            print(f"   failed (exit {proc.returncode})", flush=True)
            continue
        stamp = (
            f"\n\n_Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on "
            f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
            f"took {time.monotonic() - t0:.0f} s._"
        )
        # read the document again now: another benchmark may have written its section meanwhile
        doc = DOC.read_text() if DOC.exists() else HEADER
        DOC.parent.mkdir(exist_ok=True)
        DOC.write_text(_splice(doc, script.stem, proc.stdout + stamp))
        print(proc.stdout, flush=True)
    if failed:
        print(f"bench: failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
