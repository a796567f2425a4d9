"""A key blank in its JSON form: the fixed dimensions the photo cannot give (the paper's database).

All lengths in mm, in the blade frame: origin O at the shoulder on the blade's lower edge, +x
towards the tip, +y towards the upper edge, +z out of the photographed face (face z = thickness,
back z = 0).
"""

from __future__ import annotations

import re
from enum import Enum

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from shared.errors import UserError

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


class Cut(str, Enum):
    track = "track"  # a groove milled into the face: lower and upper curve (the paper's keys)
    edge = "edge"  # pin-tumbler: bitting cut into the upper edge
    double_edge = "double_edge"  # bitting on both edges

    @property
    def curves(self) -> tuple[str, ...]:
        """The curves this cut is traced by."""
        return ("upper",) if self is Cut.edge else ("lower", "upper")


class Handle(BaseModel):
    model_config = ConfigDict(extra="forbid")
    length: float = Field(gt=0, description="mm along -x from the shoulder")
    width: float = Field(gt=0, description="mm, centred on the blade's width")


class Bitting(BaseModel):
    """A manufacturer's bitting specification, for decoding a traced edge into a key code.

    ``depths[i]`` is the height (mm above the blade's lower edge, y) of the root of a cut of depth
    number ``depth_numbers[i]``; cut k (1-based) is centred at ``first_cut + (k-1)*spacing``.
    """

    model_config = ConfigDict(extra="forbid")
    cuts: int = Field(ge=1, le=12)
    first_cut: float = Field(gt=0, description="mm from the shoulder to the first cut's centre")
    spacing: float = Field(gt=0, description="mm between cut centres")
    depth_numbers: list[int]
    depths: list[float] = Field(description="mm, root height above the lower edge, per depth number")
    depth_step: float = Field(gt=0, description="mm between adjacent depths")
    macs: int = Field(ge=1, description="maximum adjacent cut specification (depth numbers)")
    root_flat: float = Field(ge=0, description="mm, width of a cut's flat bottom")
    cut_angle: float = Field(gt=0, lt=180, description="degrees, included angle of the cutter")
    source: str | None = None

    @model_validator(mode="after")
    def _consistent(self) -> Bitting:
        if len(self.depth_numbers) != len(self.depths) or len(self.depths) < 2:
            raise ValueError("bitting: depth_numbers and depths must have the same length (>= 2)")
        return self


class BlankSpec(BaseModel):
    """The blank JSON of the CLI and the API."""

    model_config = ConfigDict(extra="forbid")

    name: str
    cut: Cut
    length: float = Field(gt=0, le=200, description="mm, shoulder to tip")
    width: float = Field(gt=0, le=100, description="mm, blade height (lower to upper edge)")
    thickness: float = Field(gt=0, le=50, description="mm")
    rib_thickness: float | None = Field(
        default=None, gt=0, description="mm, material left under a track (track cut)"
    )
    handle: Handle
    division: float | None = Field(
        default=None, gt=0, description="mm; beyond it a track goes through the whole thickness"
    )
    profile: list[tuple[float, float]] | None = Field(
        default=None, description="blade cross-section polygon, (y, z) mm: the keyway's warding"
    )
    bitting: Bitting | None = None
    reference_image: str | None = None
    manufacturer: str | None = None
    notes: str | None = None
    estimates: list[str] = Field(
        default_factory=list, description="names of the fields whose values are estimates"
    )

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not NAME_RE.match(v):
            raise ValueError(
                "name must be 1-64 characters of letters, digits, '.', '_' or '-', "
                "starting with a letter or digit"
            )
        return v

    @model_validator(mode="after")
    def _geometry(self) -> BlankSpec:
        if self.cut is Cut.track and self.rib_thickness is None:
            raise ValueError("a track blank needs rib_thickness")
        if self.rib_thickness is not None and self.rib_thickness >= self.thickness:
            raise ValueError(
                f"rib_thickness ({self.rib_thickness}) must be less than thickness ({self.thickness})"
            )
        if self.division is not None:
            if self.cut is not Cut.track:
                raise ValueError("division only applies to track blanks")
            if self.division >= self.length:
                raise ValueError(f"division ({self.division}) must lie inside the blade (< length {self.length})")
        if self.profile is not None:
            if len(self.profile) < 3:
                raise ValueError("profile needs at least 3 (y, z) points")
            for y, z in self.profile:
                if not (-1e-6 <= y <= self.width + 1e-6 and -1e-6 <= z <= self.thickness + 1e-6):
                    raise ValueError(
                        f"profile point ({y}, {z}) lies outside the blade's width x thickness"
                    )
        if self.bitting is not None:
            b = self.bitting
            last = b.first_cut + (b.cuts - 1) * b.spacing
            if last >= self.length:
                raise ValueError(f"bitting: the last cut ({last:.2f} mm) lies beyond the blade")
            if max(b.depths) > self.width or min(b.depths) <= 0:
                raise ValueError("bitting: depths must lie inside the blade's width")
        return self


def blank_from_data(data: object, source: str) -> BlankSpec:
    """Validate a blank's JSON data; a problem is a ``UserError`` naming ``source`` and the field."""
    try:
        return BlankSpec.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "(top level)"
        raise UserError(f"{source}: {where}: {err['msg']}") from None
