"""Refinement of clicks and bitting decode on synthetic photos (issue 7).

The cases are the reconstruction benchmark's (``benchmark_cases()``, development seeds) plus the
same grid on seeds never used in development (``benchmark_cases(new_seeds=True)``), reported
separately: the hold-out is the honest figure. Every case has sigma = 1 px of noise on every click
and corner. For each, the pipeline's own curve stage (``plan``) turns the raw clicks and the
refined annotations into curves on the 0.02 mm grid, scored against the truth; raw and refined
are measured on the same photos in the same run. Bitting decode is scored on the edge-cut cases
of blanks with a bitting specification, at 1600x1200.

Prints one Markdown section (bench/run.py splices it into docs/benchmarks.md).
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.worker.reconstruct.pipeline import ReconstructOptions, plan  # noqa: E402
from services.worker.synth.cases import benchmark_cases  # noqa: E402
from services.worker.synth.metrics import corner_errors_px, max_curve_deviation  # noqa: E402
from services.worker.synth.scene import synthesize  # noqa: E402
from services.worker.vision.annotate import improve_annotations  # noqa: E402
from services.worker.vision.autocorners import find_corners  # noqa: E402
from services.worker.vision.confidence import LOW  # noqa: E402
from shared.errors import UserError  # noqa: E402
from shared.schemas.annotations import Annotations, parse_annotations  # noqa: E402
from shared.schemas.blank import BlankSpec, Cut  # noqa: E402

BOUND_MM = {(4000, 3000): 0.05, (1600, 1200): 0.12}
RATIO_TARGET = 3.0
HOLDOUT_TILTS = (6.0, 33.0)
DECODE_TARGET = 0.98
SEED_FILE = ROOT / "shared" / "seed" / "blanks.json"


def _blanks() -> dict[str, BlankSpec]:
    return {b["name"]: BlankSpec.model_validate(b) for b in json.loads(SEED_FILE.read_text())}


def _dev(ann, blank, size, truth) -> float:
    p = plan(ann, blank, size, ReconstructOptions(), {})
    cj = {"x": p.curves.x.tolist(), **{n: getattr(p.curves, n).tolist() for n in blank.cut.curves}}
    return max_curve_deviation(cj, truth)


def _auto_kind(blank: BlankSpec) -> str:
    """How automatic curves find this blank's curves: the kinds the benchmark reports apart."""
    if blank.cut is Cut.track:
        return "track"
    if blank.bitting is not None and blank.cut is Cut.edge:
        return "coded edge"
    return "double edge" if blank.cut is Cut.double_edge else "uncoded edge"


def _auto_rows(results: dict) -> list[str]:
    """Automatic curves per kind of blank and per seed set: within the bounds, and flagged."""
    rows = []
    for key, label in (("new", "hold-out"), ("dev", "development")):
        for kind in ("track", "double edge", "uncoded edge", "coded edge"):
            rs = [r for r in results[key] if r.get("auto_kind") == kind]
            if not rs:
                continue
            inside = sum(r["auto_mm"] <= BOUND_MM[r["case"].size] for r in rs)
            flag = sum(r["auto_review"] for r in rs if r["auto_mm"] > BOUND_MM[r["case"].size])
            med = statistics.median(r["auto_mm"] for r in rs)
            rows.append(
                f"| automatic curves, {kind} ({label} seeds, both sizes) within the bounds | {inside} of {len(rs)} "
                f"(median max deviation {med:.3f} mm; outside flagged {flag} of {len(rs) - inside}) | >= 90%, all "
                f"outside flagged | {'pass' if inside >= 0.9 * len(rs) and flag == len(rs) - inside else '**FAIL**'} |")
    return rows


def _auto_corner_case(out: dict, image, syn, blank: BlankSpec, case) -> None:
    """Automatic corners on one photo: the worst corner's error (px) and whether it was flagged."""
    t0 = time.perf_counter()
    try:
        found = find_corners(image, blank)
    except ValueError:
        out["ac_px"], out["ac_flagged"], out["ac_s"] = float("inf"), True, time.perf_counter() - t0
        return
    out["ac_s"] = time.perf_counter() - t0
    out["ac_px"] = max(corner_errors_px({k: list(v) for k, v in found.corners.items()}, syn.truth).values())
    out["ac_flagged"] = min(found.confidence.values()) < LOW
    if blank.bitting is not None and blank.cut is Cut.edge and case.size == (4000, 3000):
        t0 = time.perf_counter()
        auto, arep = improve_annotations(image, Annotations(blank=blank.name), blank, auto_corners=True)
        out["all_s"] = time.perf_counter() - t0
        out["all_mm"] = _dev(auto, blank, case.size, syn.truth)
        out["all_review"] = arep["needs_review"]


def run_case(case, blank: BlankSpec, auto_corners: bool = False) -> dict:
    syn = synthesize(blank, case.seed, case.size, tilt_deg=case.tilt_deg, click_sigma=case.click_sigma)
    t0 = time.perf_counter()
    image = cv2.imdecode(np.frombuffer(syn.jpeg, np.uint8), cv2.IMREAD_COLOR)
    decode_s = time.perf_counter() - t0
    raw = parse_annotations(json.dumps(syn.annotations))
    t0 = time.perf_counter()
    better, rep = improve_annotations(image, raw, blank)
    vision_s = time.perf_counter() - t0
    out = {
        "case": case,
        "raw_mm": _dev(raw, blank, case.size, syn.truth),
        "refined_mm": _dev(better, blank, case.size, syn.truth),
        "corner_raw_px": max(corner_errors_px(syn.annotations["corners"], syn.truth).values()),
        "corner_ref_px": max(corner_errors_px(better.corners.model_dump(), syn.truth).values()),
        "needs_review": rep["needs_review"],
        "confidence": rep["confidence"],
        "vision_s": vision_s,
        "decode_s": decode_s,
        "code_ok": None,
    }
    if rep["bitting"] is not None and blank.cut is Cut.edge:
        out["code_ok"] = rep["bitting"]["upper"]["code"] == syn.truth["code"]["upper"]
    # automatic curves (every blank): the corners as clicked, no curve clicks at all
    bare = Annotations(blank=blank.name, corners=syn.annotations["corners"])
    t0 = time.perf_counter()
    out["auto_kind"] = _auto_kind(blank)
    try:
        auto, arep = improve_annotations(image, bare, blank, auto_curves=True)
        out["auto_mm"] = _dev(auto, blank, case.size, syn.truth)
        out["auto_review"] = arep["needs_review"]
    except UserError:  # the found curves refused by the pipeline: outside, and not flagged
        out["auto_mm"], out["auto_review"] = float("inf"), False
    out["auto_s"] = time.perf_counter() - t0
    if auto_corners:
        _auto_corner_case(out, image, syn, blank, case)
    return out


def _table(results: list[dict], title: str) -> list[str]:
    lines = [f"**{title}** ({len(results)} cases)", "",
             "| photo | raw median / p95 (mm) | refined median / p95 (mm) | target p95 | raw p95 / refined p95 | corners raw → refined, median (px) | result |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for size in sorted({r["case"].size for r in results}, reverse=True):
        rs = [r for r in results if r["case"].size == size]
        raw = np.array([r["raw_mm"] for r in rs])
        ref = np.array([r["refined_mm"] for r in rs])
        p95r, p95f = np.percentile(raw, 95), np.percentile(ref, 95)
        ratio = p95r / p95f
        bound = BOUND_MM[size]
        ok = p95f <= bound and ratio >= RATIO_TARGET
        cr = statistics.median(r["corner_raw_px"] for r in rs)
        cf = statistics.median(r["corner_ref_px"] for r in rs)
        lines.append(
            f"| {size[0]}x{size[1]} | {np.median(raw):.3f} / {p95r:.3f} | {np.median(ref):.3f} / {p95f:.3f} | "
            f"<= {bound:.2f}, >= {RATIO_TARGET:g}x better | {ratio:.2f}x | {cr:.2f} → {cf:.2f} | {'pass' if ok else '**FAIL**'} |"
        )
    lines.append("")
    return lines


def main() -> int:
    blanks = _blanks()
    dev = benchmark_cases()
    new = benchmark_cases(new_seeds=True, tilts=HOLDOUT_TILTS)  # half the grid: the 6-minute budget
    results = {"dev": [], "new": []}
    for key, cases in (("dev", dev), ("new", new)):
        for case in cases:
            r = run_case(case, blanks[case.blank], auto_corners=key == "new")
            results[key].append(r)
            print(f"{key} {case.name}: raw {r['raw_mm']:.3f} refined {r['refined_mm']:.3f} mm, "
                  f"corners {r['corner_raw_px']:.2f} -> {r['corner_ref_px']:.2f} px, {r['vision_s']:.2f} s",
                  file=sys.stderr, flush=True)
    every = results["dev"] + results["new"]
    lines = [
        "## Vision: refinement of clicks and bitting decode",
        "",
        "`bench/bench_vision.py`: the reconstruction benchmark's synthetic photos (development seeds) "
        "and the same grid on seeds never used in development (hold-out), sigma = 1 px on every "
        "click and corner. Deviation: each case's maximum |y - y_true| (mm) over the 0.02 mm grid "
        "and the cut's curves, through the pipeline's own curve stage; raw clicks and refined "
        "annotations on the same photos, in the same run.",
        "",
    ]
    lines += _table(results["new"], "Hold-out seeds (never used in development)")
    lines += _table(results["dev"], "Development seeds (the reconstruction benchmark's)")
    # Flags: of the refined cases outside the bounds, how many were flagged for review.
    outside = [r for r in every if r["refined_mm"] > BOUND_MM[r["case"].size]]
    flagged = sum(r["needs_review"] for r in outside)
    inside = [r for r in every if r["refined_mm"] <= BOUND_MM[r["case"].size]]
    false_flags = sum(r["needs_review"] for r in inside)
    worse = sum(r["refined_mm"] > r["raw_mm"] for r in every)
    codes = [r for r in every if r["code_ok"] is not None and r["case"].size == (1600, 1200)]
    code_rate = sum(r["code_ok"] for r in codes) / len(codes) if codes else float("nan")
    codes_big = [r for r in every if r["code_ok"] is not None and r["case"].size == (4000, 3000)]
    code_rate_big = sum(r["code_ok"] for r in codes_big) / len(codes_big) if codes_big else float("nan")
    autos = [r for r in every if r.get("auto_kind") == "coded edge"]
    auto_in = sum(r["auto_mm"] <= BOUND_MM[r["case"].size] for r in autos)
    auto_flag = sum(r["auto_review"] for r in autos if r["auto_mm"] > BOUND_MM[r["case"].size])
    big = [r for r in every if r["case"].size == (4000, 3000)]
    t_med = statistics.median(r["vision_s"] for r in big)
    lines += [
        "| check | measured | target | result |",
        "| --- | --- | --- | --- |",
        f"| refined cases outside the bounds flagged for review | {flagged} of {len(outside)} | all | {'pass' if flagged == len(outside) else '**FAIL**'} |",
        f"| refined cases inside the bounds flagged anyway | {false_flags} of {len(inside)} | few | - |",
        f"| cases where refinement made the curve worse than the raw clicks | {worse} of {len(every)} | none | {'pass' if worse == 0 else '**FAIL**'} |",
        f"| bitting decode exact, edge cuts (KW1, SC1), 1600x1200 | {code_rate:.0%} of {len(codes)} | >= {DECODE_TARGET:.0%} | {'pass' if code_rate >= DECODE_TARGET else '**FAIL**'} |",
        f"| bitting decode exact, edge cuts, 4000x3000 | {code_rate_big:.0%} of {len(codes_big)} | - | - |",
        f"| refinement + decode per 12 MP photo (median, decoded image in memory) | {t_med:.2f} s | - | - |",
        f"| automatic curves (`--auto curves`, coded edge cuts only) within the bounds | {auto_in} of {len(autos)} | >= 90% | {'pass' if autos and auto_in >= 0.9 * len(autos) else '**FAIL**'} |",
        f"| ... automatic curves outside the bounds flagged for review | {auto_flag} of {len(autos) - auto_in} | all | {'pass' if auto_flag == len(autos) - auto_in else '**FAIL**'} |",
        f"| ... automatic curves, median time per photo (both sizes) | {statistics.median(r['auto_s'] for r in autos) if autos else float('nan'):.2f} s | - | - |",
    ]
    lines += _auto_rows(results)
    all_autos = [r for r in every if "auto_mm" in r]
    all_in = sum(r["auto_mm"] <= BOUND_MM[r["case"].size] for r in all_autos)
    all_flag = sum(r["auto_review"] for r in all_autos if r["auto_mm"] > BOUND_MM[r["case"].size])
    big_auto = [r["auto_s"] for r in all_autos if r["case"].size == (4000, 3000)]
    lines += [
        f"| automatic curves, every blank (both seed sets, both sizes) within the bounds | {all_in} of {len(all_autos)} "
        f"(outside flagged {all_flag} of {len(all_autos) - all_in}) | >= 90%, all outside flagged | "
        f"{'pass' if all_in >= 0.9 * len(all_autos) and all_flag == len(all_autos) - all_in else '**FAIL**'} |",
        f"| ... automatic curves + refinement + decode per 12 MP photo, every blank (median) | "
        f"{statistics.median(big_auto):.2f} s | - | - |" if big_auto else "",
    ]
    acs = [r for r in every if "ac_px" in r]
    ac_in = sum(r["ac_px"] <= 3.0 for r in acs)
    ac_out_flag = sum(r["ac_flagged"] for r in acs if r["ac_px"] > 3.0)
    ac_in_flag = sum(r["ac_flagged"] for r in acs if r["ac_px"] <= 3.0)
    ac_big = [r["ac_s"] for r in acs if r["case"].size == (4000, 3000)]
    alls = [r for r in acs if "all_s" in r]
    lines += [
        f"| automatic corners (hold-out seeds, both sizes) within 3 px of the truth | {ac_in} of {len(acs)} "
        f"(median worst-corner error {statistics.median(r['ac_px'] for r in acs):.1f} px) | >= 90% | "
        f"{'pass' if acs and ac_in >= 0.9 * len(acs) else '**FAIL**'} |",
        f"| ... automatic corners outside 3 px flagged for review | {ac_out_flag} of {len(acs) - ac_in} | all | "
        f"{'pass' if ac_out_flag == len(acs) - ac_in else '**FAIL**'} |",
        f"| ... automatic corners within 3 px flagged anyway | {ac_in_flag} of {ac_in} | few | - |",
        f"| ... automatic corners, median time per 12 MP photo | {statistics.median(ac_big):.2f} s | - | - |" if ac_big else "",
        f"| `--auto all` (corners + curves + refinement + decode) per 12 MP photo, coded edge cuts, median | "
        f"{statistics.median(r['all_s'] for r in alls):.2f} s ({len(alls)} photos; curve within bounds "
        f"{sum(r['all_mm'] <= BOUND_MM[r['case'].size] for r in alls)}, flagged {sum(r['all_review'] for r in alls)}) | <= 2 s | "
        f"{'pass' if statistics.median(r['all_s'] for r in alls) <= 2.0 else '**FAIL**'} |" if alls else "",
    ]
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
