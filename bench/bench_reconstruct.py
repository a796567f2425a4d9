"""Reconstruction accuracy and speed on synthetic photos (issue 2, section 6).

Every case is a synthetic photo (``services.worker.synth``) of a random key of a seeded blank,
annotated with sigma = 1 px of noise on every corner and click. Each is reconstructed in-process
with ``reconstruct_to_dir`` (all outputs written) and scored by its maximum curve deviation from
the truth (mm, over the x grid and the cut's curves). The speed baseline is decoding the same
JPEG (``cv2.imdecode`` of the file's bytes), timed right after each reconstruction.

Prints one Markdown section (bench/run.py splices it into docs/benchmarks.md).
"""

from __future__ import annotations

import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.worker.reconstruct.pipeline import reconstruct_to_dir  # noqa: E402
from services.worker.synth.cases import TILTS_DEG, SynthCase, benchmark_cases, synthesize_case  # noqa: E402
from services.worker.synth.metrics import max_curve_deviation  # noqa: E402
from shared.blanks import get_blank  # noqa: E402
from shared.config import Settings  # noqa: E402
from shared.db import open_database  # noqa: E402
from shared.schemas.annotations import parse_annotations  # noqa: E402

P95_TARGET_MM = {(4000, 3000): 0.16, (1600, 1200): 0.40}
VOLUME_TOL = 0.01
TIME_TARGET_S = 1.5
DECODE_RATIO_TARGET = 6.0
DECODE_REPEATS = 3


def _verdict(ok: bool) -> str:
    return "pass" if ok else "**FAIL**"


def run_case(case: SynthCase, blank, work: Path) -> dict:
    d = work / case.name
    t0, c0 = time.perf_counter(), time.process_time()
    syn = synthesize_case(case, blank)
    synth_s, synth_cpu = time.perf_counter() - t0, time.process_time() - c0
    d.mkdir(parents=True)
    photo = d / "photo.jpg"
    photo.write_bytes(syn.jpeg)
    annotations = parse_annotations(json.dumps(syn.annotations))
    out = d / "out"
    t0 = time.perf_counter()
    report = reconstruct_to_dir(photo, annotations, blank, out)
    seconds = time.perf_counter() - t0
    data = photo.read_bytes()
    decode = []
    for _ in range(DECODE_REPEATS):
        t0 = time.perf_counter()
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        decode.append(time.perf_counter() - t0)
        assert img is not None
    curves = json.loads((out / "curves.json").read_text())
    mesh = report["mesh"]
    return {
        "case": case,
        "dev_mm": max_curve_deviation(curves, syn.truth),
        "px_per_mm": syn.truth["camera"]["px_per_mm"],
        "watertight": bool(mesh["watertight"]),
        "volume_rel": abs(mesh["volume_mm3"] - mesh["analytic_volume_mm3"]) / mesh["analytic_volume_mm3"],
        "seconds": seconds,
        "decode_s": statistics.median(decode),
        "synth_s": synth_s,
        "synth_cpu_s": synth_cpu,
        "outputs": sorted(p.name for p in out.iterdir()),
    }


def main() -> int:
    cases = benchmark_cases()
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-reconstruct-") as tmp:
        work = Path(tmp)
        db = open_database(Settings(data_dir=work / "data"))
        with db.session() as s:
            blanks = {name: get_blank(s, name) for name in sorted({c.blank for c in cases})}
        for case in cases:
            results.append(run_case(case, blanks[case.blank], work))
            r = results[-1]
            print(f"{case.name}: {r['dev_mm']:.3f} mm, {r['seconds']:.2f} s", file=sys.stderr, flush=True)
    sizes = sorted({c.size for c in cases}, reverse=True)
    lines = [
        "## Reconstruction accuracy on synthetic photos",
        "",
        f"{len(cases)} synthetic photos (`bench/bench_reconstruct.py`, cases from "
        "`services.worker.synth.cases.benchmark_cases()`): every seeded blank "
        f"({', '.join(sorted(blanks))}), tilts {', '.join(f'{t:g}' for t in TILTS_DEG)} degrees, "
        f"at {' and '.join(f'{w}x{h}' for w, h in sizes)}; sigma = 1 px of noise on every corner "
        "and click. Deviation: each case's maximum |y - y_true| (mm) over the 0.02 mm x grid and "
        "the cut's curves (raw clicks, the paper's method).",
        "",
        "| photo | cases | px/mm (median) | median (mm) | p95 (mm) | max (mm) | target p95 | result |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for size in sizes:
        rs = [r for r in results if r["case"].size == size]
        dev = np.array([r["dev_mm"] for r in rs])
        p95 = float(np.percentile(dev, 95))
        target = P95_TARGET_MM.get(size)
        verdict = _verdict(p95 <= target) if target else "-"
        lines.append(
            f"| {size[0]}x{size[1]} | {len(rs)} | {statistics.median(r['px_per_mm'] for r in rs):.1f} | "
            f"{np.median(dev):.3f} | {p95:.3f} | {dev.max():.3f} | "
            f"{'<= ' + format(target, '.2f') if target else '-'} | {verdict} |"
        )
    lines += ["", "| blank | " + " | ".join(f"median / max at {w}x{h} (mm)" for w, h in sizes) + " |",
              "| --- |" + " --- |" * len(sizes)]
    for name in sorted(blanks):
        cells = []
        for size in sizes:
            dev = [r["dev_mm"] for r in results if r["case"].size == size and r["case"].blank == name]
            cells.append(f"{np.median(dev):.3f} / {max(dev):.3f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    watertight = sum(r["watertight"] for r in results) / len(results)
    worst_vol = max(r["volume_rel"] for r in results)
    big = [r for r in results if r["case"].size == (4000, 3000)]
    t_med = statistics.median(r["seconds"] for r in big)
    d_med = statistics.median(r["decode_s"] for r in big)
    ratio = t_med / d_med
    complete = all(len(r["outputs"]) >= 6 for r in results)
    lines += [
        "",
        "| check | measured | target | result |",
        "| --- | --- | --- | --- |",
        f"| mesh watertight | {watertight:.0%} of {len(results)} | 100% | {_verdict(watertight == 1.0)} |",
        f"| worst \\|volume - analytic\\| / analytic | {worst_vol:.2e} | <= 1% | {_verdict(worst_vol <= VOLUME_TOL)} |",
        f"| all outputs written | {'yes' if complete else 'no'} | every case | {_verdict(complete)} |",
        f"| reconstruct, 12 MP, all outputs written (median of {len(big)}) | {t_med:.2f} s | <= {TIME_TARGET_S} s | {_verdict(t_med <= TIME_TARGET_S)} |",
        f"| ... relative to decoding the same JPEG (median {d_med * 1000:.0f} ms) | {ratio:.1f}x | <= {DECODE_RATIO_TARGET:g}x | {_verdict(ratio <= DECODE_RATIO_TARGET)} |",
        f"| making one 12 MP synthetic photo (`synthesize`, median wall / CPU time of both cores) | "
        f"{statistics.median(r['synth_s'] for r in big):.2f} s / {statistics.median(r['synth_cpu_s'] for r in big):.2f} s | about 1-2 s | - |",
    ]
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
