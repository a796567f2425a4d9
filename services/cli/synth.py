"""``keyprint synth --blank NAME --seed N [--size WxH] [--tilt DEG] [--click-sigma PX] -o DIR``.

Writes a synthetic photograph of a random key of the blank (``photo.jpg``), the annotations a
person would click on it (``annotations.json``) and the truth (``truth.json``), all or nothing.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from shared.blanks import get_blank
from shared.config import get_settings
from shared.db import open_database
from shared.errors import UserError
from shared.files import staged_outputs

SIZE_RE = re.compile(r"^\s*(\d{1,6})\s*[xX]\s*(\d{1,6})\s*$")
MAX_TILT_DEG = 60.0
MAX_CLICK_SIGMA_PX = 50.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="make a synthetic key photo with its annotations and truth")
    p.add_argument("--blank", required=True, help="blank name (see `keyprint blanks list`)")
    p.add_argument("--seed", required=True, type=int, help="random seed: the same seed, the same key")
    p.add_argument("--size", default="4000x3000", help="photo size WIDTHxHEIGHT px (default 4000x3000)")
    p.add_argument("--width", type=int, default=None, help="photo width px (with --height, instead of --size)")
    p.add_argument("--height", type=int, default=None, help="photo height px (with --width)")
    p.add_argument("--tilt", type=float, default=None, help="camera tilt in degrees (default: random 0-40)")
    p.add_argument("--click-sigma", type=float, default=1.0, help="click noise, px per coordinate (default 1)")
    p.add_argument("--jpeg-quality", type=int, default=None, help="1-100 (default: random 80-95)")
    p.add_argument("-o", "--outdir", required=True, type=Path, help="output directory")
    p.set_defaults(func=cmd_synth)


def parse_size(text: str) -> tuple[int, int]:
    m = SIZE_RE.match(text)
    if not m:
        raise UserError(f"--size {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 4000x3000")
    return int(m.group(1)), int(m.group(2))


def cmd_synth(args: argparse.Namespace) -> int:
    from services.worker.synth.scene import check_size, synthesize

    size = parse_size(args.size)
    if (args.width is None) != (args.height is None):
        raise UserError("--width and --height go together (or use --size WIDTHxHEIGHT)")
    if args.width is not None:
        size = (args.width, args.height)
    try:
        check_size(size)
    except ValueError as e:
        raise UserError(f"--size: {e}") from None
    if args.tilt is not None and not (0.0 <= args.tilt <= MAX_TILT_DEG):
        raise UserError(f"--tilt {args.tilt:g}: must be between 0 and {MAX_TILT_DEG:g} degrees")
    if not (0.0 <= args.click_sigma <= MAX_CLICK_SIGMA_PX):
        raise UserError(f"--click-sigma {args.click_sigma:g}: must be between 0 and {MAX_CLICK_SIGMA_PX:g} px")
    if args.jpeg_quality is not None and not (1 <= args.jpeg_quality <= 100):
        raise UserError(f"--jpeg-quality {args.jpeg_quality}: must be between 1 and 100")
    if args.seed < 0:
        raise UserError(f"--seed {args.seed}: must be a non-negative integer")
    db = open_database(get_settings())
    with db.session() as s:
        blank = get_blank(s, args.blank)
    try:
        syn = synthesize(
            blank, args.seed, size, tilt_deg=args.tilt, click_sigma=args.click_sigma,
            jpeg_quality=args.jpeg_quality,
        )
    except ValueError as e:
        raise UserError(str(e)) from None
    if args.outdir.exists() and not args.outdir.is_dir():
        raise UserError(f"-o {args.outdir}: exists and is not a directory")
    with staged_outputs(args.outdir) as stage:
        (stage / "photo.jpg").write_bytes(syn.jpeg)
        (stage / "annotations.json").write_text(json.dumps(syn.annotations, indent=1) + "\n")
        (stage / "truth.json").write_text(json.dumps(syn.truth) + "\n")
    cam = syn.truth["camera"]
    code = f", code {syn.truth['code']}" if syn.truth["code"] else ""
    print(
        f"wrote {args.outdir}/photo.jpg ({size[0]}x{size[1]}, {cam['px_per_mm']:.1f} px/mm, "
        f"tilt {cam['tilt_deg']:.1f} deg{code}), annotations.json, truth.json"
    )
    return 0
