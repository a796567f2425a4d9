"""``keyprint slice``, ``keyprint gcode check`` and ``keyprint printers profile show|set|list``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pydantic import ValidationError

from shared.config import get_settings
from shared.db import open_database
from shared.errors import UserError
from shared.files import atomic_write_bytes


def _position(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y in mm, got {text!r}") from None
    return x, y


def _percent(text: str) -> float:
    try:
        v = float(text.rstrip("%"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a percentage, got {text!r}") from None
    if not 0 < v <= 100:
        raise argparse.ArgumentTypeError(f"infill must be in (0, 100] %, got {text!r}")
    return v / 100.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("slice", help="slice a key STL into Marlin G-code, with estimates")
    p.add_argument("stl", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True, help="the G-code file to write")
    p.add_argument("--printer", help="printer profile name (default: the default profile)")
    p.add_argument("--slicer", choices=("builtin", "prusaslicer"), default="builtin")
    p.add_argument("--layer-height", type=float, metavar="MM", default=0.1)
    p.add_argument("--first-layer-height", type=float, metavar="MM", default=0.2)
    p.add_argument("--perimeters", type=int, default=2)
    p.add_argument("--infill", type=_percent, metavar="PCT", default=1.0, help="default 100")
    p.add_argument("--skirt", type=int, metavar="LOOPS", default=1)
    p.add_argument("--brim", type=float, metavar="MM", default=0.0, help="brim width")
    p.add_argument("--z-hop", type=float, metavar="MM", help="lift on retracted travel")
    p.add_argument("--position", type=_position, metavar="X,Y", help="part centre on the bed (mm)")
    p.add_argument("--preview", type=Path, metavar="PNG", help="write a grid image of a few layers")
    p.add_argument("--summary", type=Path, metavar="JSON", help="also write the summary to a file")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_slice)

    g = sub.add_parser("gcode", help="G-code tools")
    gs = g.add_subparsers(dest="gcode_command", required=True, parser_class=type(g))
    chk = gs.add_parser("check", help="check G-code against its STL (exit 1 when a check fails)")
    chk.add_argument("gcode", type=Path)
    chk.add_argument("stl", type=Path)
    chk.add_argument("--printer", help="printer profile name (default: the default profile)")
    chk.add_argument("--infill", type=_percent, metavar="PCT", default=1.0,
                     help="the infill the file was sliced with; coverage is checked at 100")
    chk.add_argument("--json", action="store_true")
    chk.set_defaults(func=cmd_check)
    est = gs.add_parser("estimate", help="Marlin motion-model print time of any G-code file")
    est.add_argument("gcode", type=Path)
    est.add_argument("--printer", help="printer profile name (default: the default profile)")
    est.add_argument("--classic-jerk", action="store_true", help="plan with classic jerk")
    est.set_defaults(func=cmd_estimate)

    pr = sub.add_parser("printers", help="printer profiles")
    ps = pr.add_subparsers(dest="printers_command", required=True, parser_class=type(pr))
    prof = ps.add_parser("profile", help="show, list or edit printer profiles")
    pps = prof.add_subparsers(dest="profile_command", required=True, parser_class=type(pr))
    show = pps.add_parser("show", help="show a profile as JSON (default: the default profile)")
    show.add_argument("name", nargs="?")
    show.set_defaults(func=cmd_profile_show)
    ls = pps.add_parser("list", help="list the profiles")
    ls.set_defaults(func=cmd_profile_list)
    st = pps.add_parser("set", help="change settings: NAME key=value ... (validated)")
    st.add_argument("name")
    st.add_argument("assignments", nargs="+", metavar="key=value")
    st.set_defaults(func=cmd_profile_set)


def _profile(name: str | None):
    from shared.printer_profiles import get_profile

    db = open_database(get_settings())
    with db.session() as s:
        return get_profile(s, name)


def _read_text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except OSError as e:
        raise UserError(f"{path}: {e.strerror}") from None
    if b"\0" in data[:4096]:
        raise UserError(f"{path}: not a G-code text file")
    return data.decode("utf-8", errors="replace")


def cmd_slice(args: argparse.Namespace) -> int:
    from services.worker.slicer.files import slice_stl
    from services.worker.slicer.pipeline import SliceOptions
    from shared.files import atomic_write_text

    try:
        options = SliceOptions(
            layer_height_mm=args.layer_height,
            first_layer_height_mm=args.first_layer_height,
            perimeters=args.perimeters,
            infill_density=args.infill,
            skirt_loops=args.skirt,
            brim_width_mm=args.brim,
            z_hop_mm=args.z_hop,
            position=args.position,
        )
    except ValidationError as e:
        err = e.errors()[0]
        raise UserError(f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}") from None
    profile = _profile(args.printer)
    result = slice_stl(args.stl, profile, options, args.slicer)
    atomic_write_text(args.output, result.gcode)
    summary = result.summary
    if args.preview:
        from services.worker.slicer.gcode_parse import parse_gcode
        from services.worker.slicer.preview import preview_png

        atomic_write_bytes(args.preview, preview_png(parse_gcode(result.gcode)))
    if args.summary:
        atomic_write_bytes(args.summary, summary.model_dump_json(indent=2).encode())
    if args.json:
        print(summary.model_dump_json(indent=2))
        return 0
    (x0, y0, z0), (x1, y1, z1) = summary.bounds
    print(f"wrote {args.output} ({summary.backend} slicer, printer {summary.printer})")
    print(f"  layers        {summary.layers} at {summary.layer_height_mm:g} mm")
    print(f"  print time    {summary.time_text} ({summary.time_s:.0f} s)")
    print(f"  filament      {summary.filament_mm:.0f} mm, {summary.filament_cm3:.2f} cm3, {summary.filament_g:.2f} g")
    print(f"  part on bed   x {x0:.1f}..{x1:.1f}  y {y0:.1f}..{y1:.1f}  z {z0:.1f}..{z1:.1f} mm")
    print(f"  sliced in     {summary.wall_s:.2f} s")
    for w in summary.warnings:
        print(f"  warning: {w}")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from services.worker.slicer.check import check_gcode
    from services.worker.slicer.files import read_stl

    text = _read_text(args.gcode)
    loaded = read_stl(args.stl)
    report = check_gcode(text, loaded.mesh, _profile(args.printer), infill_density=args.infill)
    if args.json:
        print(json.dumps({"ok": report.ok, "failures": report.failures, "stats": report.stats}, indent=2))
    else:
        print(report.format())
    return 0 if report.ok else 1


def cmd_estimate(args: argparse.Namespace) -> int:
    from services.worker.slicer.gcode_parse import parse_gcode
    from services.worker.slicer.motion import estimate_time, format_duration

    parsed = parse_gcode(_read_text(args.gcode))
    est = estimate_time(parsed, _profile(args.printer), "classic_jerk" if args.classic_jerk else None)
    print(f"{format_duration(est.total_s)} ({est.total_s:.1f} s, {est.junction_mode}, {len(parsed)} moves)")
    return 0


def cmd_profile_show(args: argparse.Namespace) -> int:
    print(_profile(args.name).model_dump_json(indent=2))
    return 0


def cmd_profile_list(args: argparse.Namespace) -> int:
    from shared.printer_profiles import list_profiles

    db = open_database(get_settings())
    with db.session() as s:
        rows = list_profiles(s)
    for p, default in rows:
        print(f"{p.name:<16} {'(default) ' if default else ''}{p.bed_x_mm:g} x {p.bed_y_mm:g} x "
              f"{p.max_z_mm:g} mm, nozzle {p.nozzle_diameter_mm:g} mm, {p.nozzle_temp_c:g}/{p.bed_temp_c:g} °C")
    return 0


def cmd_profile_set(args: argparse.Namespace) -> int:
    from shared.printer_profiles import parse_assignment, update_profile

    changes = dict(parse_assignment(a) for a in args.assignments)
    db = open_database(get_settings())
    with db.session() as s:
        profile = update_profile(s, args.name, changes)
    for k in changes:
        print(f"{profile.name}: {k} = {json.dumps(getattr(profile, k))}")
    return 0
