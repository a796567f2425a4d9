"""The ``keyprint`` command line: one module per command group, registered here.

Each module in ``COMMAND_MODULES`` has ``register(subparsers)``, which adds its parsers with
``set_defaults(func=handler)``; a handler takes the parsed args and returns the exit code.
A ``UserError`` anywhere becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from shared.errors import UserError

COMMAND_MODULES = [
    "services.cli.blanks",
    "services.cli.slicing",
    "services.cli.reconstruct",
    "services.cli.synth",
    "services.cli.daemon",
    "services.cli.demo",
    "services.cli.service",
    "services.cli.printlink",
]


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage mistake on one line (exit 2), like every other user error."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="keyprint",
        description="Keyprint: duplicate a mechanical key from one photograph (reconstruct, slice, print).",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as e:
        print(f"keyprint: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("keyprint: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
