"""``keyprint blanks list | show NAME | add FILE.json | remove NAME``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from services.cli.inputs import read_json_file
from shared.blanks import add_blank, get_blank, list_blanks, remove_blank
from shared.config import get_settings
from shared.db import open_database
from shared.errors import UserError
from shared.schemas.blank import BlankSpec, blank_from_data


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("blanks", help="the key blank database")
    bs = p.add_subparsers(dest="blanks_command", required=True, parser_class=type(p))
    ls = bs.add_parser("list", help="list the blanks")
    ls.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ls.set_defaults(func=cmd_list)
    show = bs.add_parser("show", help="show one blank as JSON")
    show.add_argument("name")
    show.set_defaults(func=cmd_show)
    add = bs.add_parser("add", help="add a blank from its JSON file")
    add.add_argument("file", type=Path)
    add.set_defaults(func=cmd_add)
    rm = bs.add_parser("remove", help="remove a blank")
    rm.add_argument("name")
    rm.set_defaults(func=cmd_remove)


def cmd_list(args: argparse.Namespace) -> int:
    db = open_database(get_settings())
    with db.session() as s:
        blanks = list_blanks(s)
    if args.json:
        print(json.dumps([b.model_dump(mode="json") for b in blanks], indent=2))
        return 0
    print(f"{'NAME':<10} {'CUT':<12} {'LENGTH':>7} {'WIDTH':>6} {'THICK':>6} {'RIB':>5}  MANUFACTURER")
    for b in blanks:
        rib = f"{b.rib_thickness:.2f}" if b.rib_thickness else "-"
        print(
            f"{b.name:<10} {b.cut.value:<12} {b.length:>7.2f} {b.width:>6.2f} "
            f"{b.thickness:>6.2f} {rib:>5}  {b.manufacturer or ''}"
        )
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    db = open_database(get_settings())
    with db.session() as s:
        print(json.dumps(get_blank(s, args.name).model_dump(mode="json"), indent=2))
    return 0


def load_blank_file(path: Path) -> tuple[BlankSpec, Path | None]:
    """The blank JSON and its reference image's path (relative paths are beside the JSON file)."""
    spec = blank_from_data(read_json_file(path, "blank file"), str(path))
    image = None
    if spec.reference_image:
        image = Path(spec.reference_image)
        if not image.is_absolute():
            image = path.parent / image
        if not image.is_file():
            raise UserError(f"{path}: reference_image {spec.reference_image!r} does not exist")
    return spec, image


def cmd_add(args: argparse.Namespace) -> int:
    spec, image = load_blank_file(args.file)
    settings = get_settings()
    db = open_database(settings)
    with db.session() as s:
        added = add_blank(s, settings, spec, image)
    print(f"added blank {added.name} ({added.cut.value}); reference image {added.reference_image}")
    return 0


def cmd_remove(args: argparse.Namespace) -> int:
    settings = get_settings()
    db = open_database(settings)
    with db.session() as s:
        remove_blank(s, settings, args.name)
    print(f"removed blank {args.name}")
    return 0
