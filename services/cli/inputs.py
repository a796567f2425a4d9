"""Reading the files a user names on the command line: every problem one UserError naming the file."""

from __future__ import annotations

import json
from pathlib import Path

from shared.errors import UserError


def read_json_file(path: Path, what: str) -> object:
    try:
        text = path.read_text(encoding="utf-8")
    except IsADirectoryError:
        raise UserError(f"{what} {str(path)!r} is a directory") from None
    except OSError as e:
        raise UserError(f"{what} {str(path)!r}: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise UserError(f"{what} {str(path)!r}: not UTF-8 text") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise UserError(
            f"{what} {str(path)!r}: malformed JSON at line {e.lineno}, column {e.colno}: {e.msg}"
        ) from None
