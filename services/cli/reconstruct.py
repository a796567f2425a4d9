"""``keyprint reconstruct PHOTO ANNOTATIONS -o OUTDIR``: one photo → key.stl and its companions."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.cli.inputs import read_json_file
from shared.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reconstruct",
        help="reconstruct a key from a photo and its annotations",
        description="Reconstruct a key from one photo and its annotations (corners O, P, R, Q and "
        "the cut's curves, in photo pixels): writes key.stl, points.ply, curves.json, "
        "rectified.png, overlay.png and report.json into OUTDIR, all or nothing.",
    )
    p.add_argument("photo", type=Path, help="the photo (JPEG, PNG, ...)")
    p.add_argument("annotations", type=Path, help="the annotations JSON (see docs/annotations.md)")
    p.add_argument("-o", "--outdir", type=Path, required=True, help="where the outputs go")
    p.add_argument("--px-per-mm", type=float, default=None,
                   help="resolution of rectified.png (default: the photo's own on the blade, at most 50)")
    p.add_argument("--blank-file", type=Path, default=None,
                   help="use this blank JSON instead of looking the annotations' blank up in the database")
    p.add_argument("--no-refine", action="store_true",
                   help="use the clicks as they are (default: snap corners and curves to the photo's edges)")
    p.add_argument("--auto", choices=["curves", "all"], default=None,
                   help="curves: find the cut's curves without clicks, for any blank (a coded blank's "
                   "best-supported code, otherwise a traced edge; the annotations need only the blank "
                   "and the corners); all: find the corners too (only the blank)")
    p.add_argument("--snap-to-code", action="store_true",
                   help="rebuild a coded blank's edge from its decoded bitting at the exact depths")
    p.set_defaults(func=cmd_reconstruct)


def read_blank_file(path: Path):
    """A BlankSpec from a blank JSON file, every problem a UserError naming the field."""
    from shared.schemas.blank import blank_from_data

    return blank_from_data(read_json_file(path, "blank file"), f"blank file {str(path)!r}")


def cmd_reconstruct(args: argparse.Namespace) -> int:
    # heavy imports here, so other keyprint commands start fast
    from services.worker.reconstruct.pipeline import ReconstructOptions, reconstruct_to_dir
    from shared.config import get_settings
    from shared.schemas.annotations import parse_annotations

    settings = get_settings()
    if not args.photo.exists():
        raise UserError(f"photo {str(args.photo)!r}: no such file")
    annotations = parse_annotations(read_json_file(args.annotations, "annotations"))
    if args.blank_file is not None:
        blank = read_blank_file(args.blank_file)
    else:
        from shared.blanks import get_blank
        from shared.db import open_database

        with open_database(settings).session() as s:
            blank = get_blank(s, annotations.blank)
    if args.outdir.exists() and not args.outdir.is_dir():
        raise UserError(f"output directory {str(args.outdir)!r} exists and is not a directory")
    options = ReconstructOptions(px_per_mm=args.px_per_mm, max_megapixels=settings.max_megapixels)
    vision = image = None
    photo = args.photo
    if not args.no_refine or args.snap_to_code or args.auto:  # issue 7: services/worker/vision/
        from services.worker.reconstruct.photo import load_photo, read_photo_bytes
        from services.worker.vision.annotate import improve_annotations

        photo = read_photo_bytes(args.photo)
        image = load_photo(photo, settings.max_megapixels)  # decoded once, for both steps
        annotations, vision = improve_annotations(
            image, annotations, blank, refine=not args.no_refine,
            snap_to_code=args.snap_to_code, auto_curves=args.auto in ("curves", "all"),
            auto_corners=args.auto == "all")
    try:
        report = reconstruct_to_dir(photo, annotations, blank, args.outdir, options, image=image,
                                    report_extra=None if vision is None else {"vision": vision})
    except OSError as e:  # the photo's own read errors are UserErrors already: this is OUTDIR
        raise UserError(f"cannot write to {str(args.outdir)!r}: {e.strerror or e}") from None
    mesh = report["mesh"]
    for w in report["warnings"]:
        print(f"keyprint: warning: {w}", file=sys.stderr)
    print(f"wrote {', '.join(report['outputs'])} to {args.outdir}")
    print(
        f"{blank.name} ({blank.cut.value}): {report['curves']['points']} sections at "
        f"{report['curves']['s']:g} mm, {report['point_cloud']['points']} points, "
        f"{mesh['triangles']} triangles, {'watertight' if mesh['watertight'] else 'NOT watertight'}, "
        f"volume {mesh['volume_mm3']:.1f} mm³ (analytic {mesh['analytic_volume_mm3']:.1f}), "
        f"{report['photo_px_per_mm']:.1f} px/mm on the photo, {report['timings_s']['total']:.2f} s"
    )
    if vision is not None:
        from services.worker.vision.annotate import summary_line

        print(summary_line(vision))
    return 0
