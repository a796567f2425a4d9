"""What a person marks on the photo: the blank, the blade's four corners, the cut curves.

Photo pixel coordinates: x to the right, y down, origin at the top-left of the image as stored.
Corners and curves may be missing for the automatic modes; the pipeline checks what the blank's
cut needs.
"""

from __future__ import annotations

import json
import math

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from shared.errors import UserError

Point = tuple[float, float]
CORNER_NAMES = ("O", "P", "R", "Q")


class Corners(BaseModel):
    model_config = ConfigDict(extra="forbid")
    O: Point | None = None  # shoulder, lower edge
    P: Point | None = None  # tip, lower edge
    R: Point | None = None  # tip, upper edge
    Q: Point | None = None  # shoulder, upper edge


class Curves(BaseModel):
    model_config = ConfigDict(extra="forbid")
    upper: list[Point] | None = None
    lower: list[Point] | None = None


class Annotations(BaseModel):
    model_config = ConfigDict(extra="forbid")
    blank: str = Field(min_length=1)
    corners: Corners | None = None
    curves: Curves | None = None

    @field_validator("corners", "curves", mode="after")
    @classmethod
    def _finite(cls, v):
        if v is None:
            return v
        for name, pts in v.model_dump().items():
            if pts is None:
                continue
            seq = [pts] if name in CORNER_NAMES else pts
            for p in seq:
                if not all(math.isfinite(c) for c in p):
                    raise ValueError(f"{name}: coordinates must be finite numbers")
        return v


def _where(loc: tuple) -> str:
    return ".".join(str(p) for p in loc) or "(top level)"


def parse_annotations(text: str | bytes | dict) -> Annotations:
    """Parse and validate; every failure is a ``UserError`` saying where."""
    if isinstance(text, dict):
        data = text
    else:
        try:
            data = json.loads(text)
        except UnicodeDecodeError as e:
            raise UserError(f"annotations: not UTF-8 text ({e.reason} at byte {e.start})") from None
        except json.JSONDecodeError as e:
            raise UserError(
                f"annotations: malformed JSON at line {e.lineno}, column {e.colno}: {e.msg}"
            ) from None
    if not isinstance(data, dict):
        raise UserError("annotations: expected a JSON object with 'blank', 'corners', 'curves'")
    try:
        return Annotations.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        raise UserError(f"annotations: {_where(err['loc'])}: {err['msg']}") from None
