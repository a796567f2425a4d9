"""Built-in slicer against PrusaSlicer on reconstructed keys (issue 3, benchmark).

Each key is a synthetic photo of a random key of a seeded blank (``services.worker.synth``),
reconstructed into ``key.stl`` with ``reconstruct_to_dir`` exactly as a job would. Both backends
slice the same STL with the same D300 profile and options (0.1 mm layers after a 0.2 mm first
layer, 2 perimeters, 100% rectilinear infill, one skirt loop), in this one run:

- wall time: ``slice_to_file`` in-process (what the Celery worker calls: STL read, slicing,
  estimates, atomic write), median of RUNS; against the same call with the PrusaSlicer backend
  and against the bare ``prusa-slicer`` process on the prepared STL and config (its own work only);
- estimated print time: ours (Marlin motion model, junction deviation) against PrusaSlicer's own
  header estimate; and, as a cross-check of the motion model, our model (classic jerk, which is
  what PrusaSlicer's estimator plans with) re-estimating PrusaSlicer's own G-code;
- extruded volume of the part (skirt and purge excluded, from the G-code checker) of both
  backends against each other and against the mesh volume; and the checker's verdict on both.

Prints one Markdown section (bench/run.py splices it into docs/benchmarks.md).
"""

from __future__ import annotations

import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.worker.reconstruct.pipeline import reconstruct_to_dir  # noqa: E402
from services.worker.slicer.check import check_gcode  # noqa: E402
from services.worker.slicer.files import read_stl, slice_to_file  # noqa: E402
from services.worker.slicer.gcode_parse import parse_gcode  # noqa: E402
from services.worker.slicer.motion import estimate_time  # noqa: E402
from services.worker.slicer.pipeline import SliceOptions, _skirt_margin, prepare_part  # noqa: E402
from services.worker.slicer.prusa import prusa_config, run_prusaslicer, write_config  # noqa: E402
from services.worker.synth.scene import synthesize  # noqa: E402
from shared.blanks import get_blank  # noqa: E402
from shared.config import Settings  # noqa: E402
from shared.db import open_database  # noqa: E402
from shared.schemas.annotations import parse_annotations  # noqa: E402
from shared.schemas.printer_profile import PrinterProfile  # noqa: E402
from shared.seed import SEED_DIR  # noqa: E402

KEYS = [("TRK-A", 11), ("TRK-B", 12), ("TRK-C", 13), ("KW1", 14), ("SC1", 15), ("DBL-A", 16)]
RUNS = 5
WALL_RATIO_TARGET = 0.5
TIME_TOL = 0.15
VOLUME_TOL = 0.05
PHOTO_SIZE = (2000, 1500)


def _verdict(ok: bool) -> str:
    return "pass" if ok else "**FAIL**"


def _wall(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def make_key(name: str, seed: int, settings: Settings, work: Path) -> Path:
    db = open_database(settings)
    with db.session() as s:
        blank = get_blank(s, name)
    syn = synthesize(blank, seed, PHOTO_SIZE)
    d = work / name
    d.mkdir(parents=True)
    (d / "photo.jpg").write_bytes(syn.jpeg)
    reconstruct_to_dir(d / "photo.jpg", parse_annotations(json.dumps(syn.annotations)), blank, d / "out")
    return d / "out" / "key.stl"


def bench_key(name: str, stl: Path, profile: PrinterProfile, options: SliceOptions, work: Path) -> dict:
    d = stl.parent
    ours_g, prusa_g = d / "builtin.gcode", d / "prusa.gcode"
    ours = slice_to_file(stl, ours_g, profile, options)  # warm-up, and the numbers
    theirs = slice_to_file(stl, prusa_g, profile, options, backend="prusaslicer")
    # the bare PrusaSlicer process on the same placed part and config
    mesh = read_stl(stl).mesh
    placed, _ = prepare_part(mesh, profile, options, _skirt_margin(profile, options))
    placed.export(d / "placed.stl")
    write_config(d / "config.ini", prusa_config(profile, options))
    # interleaved, so both see the same load on a shared machine
    walls: dict[str, list[float]] = {"ours": [], "backend": [], "exe": []}
    for _ in range(RUNS):
        walls["ours"].append(_wall(lambda: slice_to_file(stl, ours_g, profile, options)))
        walls["exe"].append(
            _wall(lambda: run_prusaslicer(d / "placed.stl", d / "config.ini", d / "bare.gcode", 600))
        )
        walls["backend"].append(
            _wall(lambda: slice_to_file(stl, prusa_g, profile, options, backend="prusaslicer"))
        )
    wall_ours, wall_exe, wall_backend = (statistics.median(walls[k]) for k in ("ours", "exe", "backend"))
    prusa_text = prusa_g.read_text()
    motion_on_prusa = estimate_time(parse_gcode(prusa_text), profile, "classic_jerk").total_s
    ours_classic = estimate_time(parse_gcode(ours_g.read_text()), profile, "classic_jerk").total_s
    check_ours = check_gcode(ours_g.read_text(), mesh, profile)
    check_prusa = check_gcode(prusa_text, mesh, profile)
    return {
        "name": name,
        "triangles": len(mesh.faces),
        "layers": ours.layers,
        "wall_ours": wall_ours,
        "wall_backend": wall_backend,
        "wall_exe": wall_exe,
        "time_ours": ours.time_s,
        "time_prusa": theirs.time_s,
        "motion_on_prusa": motion_on_prusa,
        "ours_classic": ours_classic,
        "vol_mesh": float(mesh.volume),
        "vol_ours": check_ours.stats["extruded_mm3"],
        "vol_prusa": check_prusa.stats["extruded_mm3"],
        "check_ours": check_ours,
        "check_prusa": check_prusa,
    }


def main() -> int:
    profile = PrinterProfile.model_validate(json.loads((SEED_DIR / "printer_profiles.json").read_text())[0])
    options = SliceOptions()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-slicer-") as tmp:
        work = Path(tmp)
        settings = Settings(data_dir=work / "data")
        for name, seed in KEYS:
            try:
                stl = make_key(name, seed, settings, work)
            except Exception as e:  # a blank the reconstruction cannot build is reported, not hidden
                print(f"bench_slicer: {name}: reconstruction failed: {e}", file=sys.stderr)
                continue
            rows.append(bench_key(name, stl, profile, options, work))
    if len({r["name"] for r in rows}) < 3:
        print("bench_slicer: fewer than 3 keys could be built", file=sys.stderr)
        return 1

    out = ["## Slicer: built-in vs PrusaSlicer", ""]
    out.append(
        f"D300 profile, {options.layer_height_mm:g} mm layers ({options.first_layer_height_mm:g} mm first), "
        f"{options.perimeters} perimeters, 100% rectilinear infill, 1 skirt loop; keys reconstructed from "
        f"synthetic {PHOTO_SIZE[0]}x{PHOTO_SIZE[1]} photos. Wall times are medians of {RUNS} interleaved runs in this "
        "process; \"PrusaSlicer\" is the bare `prusa-slicer` process on the same placed STL and config "
        "(the backend call adds our STL export and parsing). The built-in estimate plans with junction "
        "deviation 0.013 mm, as the D300 profile says its Marlin 2 does; PrusaSlicer 2.5's estimator "
        "only knows classic jerk (8 mm/s here), so the table also gives our model in classic-jerk mode, "
        "on our G-code and on PrusaSlicer's."
    )
    out.append("")
    out.append("| key | triangles | layers | built-in s | PrusaSlicer s (backend) | ratio | est. built-in | est. PrusaSlicer | Δ | built-in, classic jerk | our model on PrusaSlicer's G-code | vol built-in / mesh | vol PrusaSlicer / mesh | built-in / PrusaSlicer | checker built-in | checker PrusaSlicer |")
    out.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|")
    ok_wall = ok_time = ok_vol = ok_check = True
    ratios = []
    for r in rows:
        ratio = r["wall_ours"] / r["wall_exe"]
        ratios.append(ratio)
        dt = r["time_ours"] / r["time_prusa"] - 1
        cross = r["motion_on_prusa"] / r["time_prusa"] - 1
        vo, vp = r["vol_ours"] / r["vol_mesh"] - 1, r["vol_prusa"] / r["vol_mesh"] - 1
        vv = r["vol_ours"] / r["vol_prusa"] - 1
        ok_time &= abs(dt) <= TIME_TOL
        ok_vol &= max(abs(vo), abs(vp), abs(vv)) <= VOLUME_TOL
        ok_check &= r["check_ours"].ok and r["check_prusa"].ok
        out.append(
            f"| {r['name']} | {r['triangles']} | {r['layers']} | {r['wall_ours']:.2f} | "
            f"{r['wall_exe']:.2f} ({r['wall_backend']:.2f}) | {ratio:.2f} | {r['time_ours'] / 60:.1f} min | "
            f"{r['time_prusa'] / 60:.1f} min | {dt:+.1%} | {r['ours_classic'] / 60:.1f} min "
            f"({r['ours_classic'] / r['time_prusa'] - 1:+.1%}) | {r['motion_on_prusa'] / 60:.1f} min ({cross:+.1%}) | "
            f"{vo:+.1%} | {vp:+.1%} | {vv:+.1%} | {'pass' if r['check_ours'].ok else 'FAIL'} | "
            f"{'pass' if r['check_prusa'].ok else 'FAIL'} |"
        )
    ok_wall = statistics.median(ratios) <= WALL_RATIO_TARGET and max(ratios) <= WALL_RATIO_TARGET
    out.append("")
    out.append("| target | measured | verdict |")
    out.append("|---|---|---|")
    out.append(
        f"| wall time built-in ÷ PrusaSlicer ≤ {WALL_RATIO_TARGET} on every key | median "
        f"{statistics.median(ratios):.2f}, worst {max(ratios):.2f} | {_verdict(ok_wall)} |"
    )
    worst_dt = max(abs(r["time_ours"] / r["time_prusa"] - 1) for r in rows)
    out.append(f"| estimated print time within {TIME_TOL:.0%} of PrusaSlicer's | worst {worst_dt:.1%} | {_verdict(ok_time)} |")
    worst_v = max(
        max(abs(r["vol_ours"] / r["vol_mesh"] - 1), abs(r["vol_prusa"] / r["vol_mesh"] - 1),
            abs(r["vol_ours"] / r["vol_prusa"] - 1))
        for r in rows
    )
    out.append(f"| extruded volumes within {VOLUME_TOL:.0%} of each other and of the mesh | worst {worst_v:.1%} | {_verdict(ok_vol)} |")
    out.append(f"| both outputs pass `keyprint gcode check` | {sum(r['check_ours'].ok + r['check_prusa'].ok for r in rows)} of {2 * len(rows)} | {_verdict(ok_check)} |")
    for r in rows:
        for who in ("check_ours", "check_prusa"):
            if not r[who].ok:
                out.append(f"\n{r['name']} {who}: " + "; ".join(r[who].failures))
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
