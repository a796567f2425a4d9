"""A printer's slicing and motion settings: what the slicers and the time estimate need to know.

Units are in the field names (``_mm``, ``_mm_s`` = mm/s, ``_mm_s2`` = mm/s², ``_c`` = °C, ``_s``
= seconds). Values nobody has published for a printer are listed in ``estimates``: they are
reasonable guesses (Marlin 2 defaults or typical for the class of machine), editable with
``keyprint printers profile set``.
"""

from __future__ import annotations

import math
import re
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")

DEFAULT_START_GCODE = "\n".join(
    [
        "M140 S{bed_temp}",
        "M104 S{nozzle_temp}",
        "M190 S{bed_temp}",
        "M109 S{nozzle_temp}",
        "G28",
        "G92 E0",
        "G1 Z2.0 F600",
        "G1 X5 Y20 Z0.3 F6000",
        "G1 X5 Y{purge_y} E12 F1200 ; purge line",
        "G1 X5.4 Y{purge_y} F1200",
        "G1 X5.4 Y20 E24 F1200",
        "G92 E0",
        "G1 Z2.0 F600",
    ]
)
DEFAULT_END_GCODE = "\n".join(
    [
        "M104 S0 ; nozzle heater off",
        "M140 S0 ; bed heater off",
        "M107 ; fan off",
        "G91",
        "G1 E-2 F2400",
        "G1 Z10 F600",
        "G90",
        "G1 X0 Y{bed_y} F6000 ; park",
        "M84 ; motors off",
    ]
)


class PrinterProfile(BaseModel):
    """One printer (machine, nozzle, filament) as the slicers see it. Lengths in mm."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    name: str
    description: str = ""
    firmware: Literal["marlin2"] = "marlin2"

    # machine
    bed_x_mm: float = Field(default=300.0, gt=10, le=2000, description="build plate width (X)")
    bed_y_mm: float = Field(default=300.0, gt=10, le=2000, description="build plate depth (Y)")
    max_z_mm: float = Field(default=400.0, gt=1, le=2000, description="maximum print height")
    nozzle_diameter_mm: float = Field(default=0.4, gt=0.05, le=2.0)

    # filament
    filament_diameter_mm: float = Field(default=1.75, gt=0.5, le=3.5)
    filament_density_g_cm3: float = Field(default=1.24, gt=0.5, le=3.0, description="PLA 1.24")
    nozzle_temp_c: float = Field(default=210.0, ge=150, le=320)
    bed_temp_c: float = Field(default=60.0, ge=0, le=130)
    first_layer_nozzle_temp_c: float | None = Field(default=None, ge=150, le=320)
    first_layer_bed_temp_c: float | None = Field(default=None, ge=0, le=130)

    # extrusion
    line_width_mm: float = Field(default=0.45, gt=0.1, le=2.0, description="extrusion width")
    extrusion_multiplier: float = Field(default=1.0, gt=0.5, le=1.5)

    # speeds (mm/s)
    perimeter_speed_mm_s: float = Field(default=40.0, gt=0, le=500)
    external_perimeter_speed_mm_s: float = Field(default=30.0, gt=0, le=500)
    infill_speed_mm_s: float = Field(default=60.0, gt=0, le=500, description="solid infill too")
    gap_fill_speed_mm_s: float = Field(default=30.0, gt=0, le=500)
    first_layer_speed_mm_s: float = Field(default=20.0, gt=0, le=500)
    travel_speed_mm_s: float = Field(default=120.0, gt=0, le=1000)
    z_speed_mm_s: float = Field(default=5.0, gt=0, le=100, description="Z moves (layer change, hop)")
    min_layer_time_s: float = Field(
        default=5.0, ge=0, le=120, description="slow a layer down to last at least this long"
    )
    min_print_speed_mm_s: float = Field(default=10.0, gt=0, le=100)

    # motion limits (Marlin's planner: M201/M203/M204/M205)
    print_acceleration_mm_s2: float = Field(default=500.0, gt=0, le=50000, description="M204 P")
    travel_acceleration_mm_s2: float = Field(default=1000.0, gt=0, le=50000, description="M204 T")
    retract_acceleration_mm_s2: float = Field(default=1000.0, gt=0, le=50000, description="M204 R")
    max_acceleration_x_mm_s2: float = Field(default=3000.0, gt=0, le=100000, description="M201 X")
    max_acceleration_y_mm_s2: float = Field(default=3000.0, gt=0, le=100000, description="M201 Y")
    max_acceleration_z_mm_s2: float = Field(default=100.0, gt=0, le=100000, description="M201 Z")
    max_acceleration_e_mm_s2: float = Field(default=10000.0, gt=0, le=100000, description="M201 E")
    max_feedrate_x_mm_s: float = Field(default=300.0, gt=0, le=2000, description="M203 X")
    max_feedrate_y_mm_s: float = Field(default=300.0, gt=0, le=2000, description="M203 Y")
    max_feedrate_z_mm_s: float = Field(default=5.0, gt=0, le=500, description="M203 Z")
    max_feedrate_e_mm_s: float = Field(default=25.0, gt=0, le=500, description="M203 E")
    junction_mode: Literal["junction_deviation", "classic_jerk"] = "junction_deviation"
    junction_deviation_mm: float = Field(default=0.013, gt=0, le=1.0, description="M205 J")
    jerk_xy_mm_s: float = Field(
        default=8.0, gt=0, le=100, description="M205 X/Y (classic jerk; PrusaSlicer's estimate)"
    )
    jerk_z_mm_s: float = Field(default=0.4, gt=0, le=100, description="M205 Z")
    jerk_e_mm_s: float = Field(default=5.0, gt=0, le=100, description="M205 E")
    planner_blocks: int = Field(default=16, ge=1, le=128, description="BLOCK_BUFFER_SIZE")
    minimum_planner_speed_mm_s: float = Field(default=0.05, ge=0, le=10)

    # retraction
    retract_length_mm: float = Field(default=5.0, ge=0, le=20)
    retract_speed_mm_s: float = Field(default=40.0, gt=0, le=200)
    retract_min_travel_mm: float = Field(
        default=1.0, ge=0, le=50, description="shorter travels are not retracted"
    )
    z_hop_mm: float = Field(default=0.0, ge=0, le=5, description="lift on retracted travel (0: off)")

    # cooling
    fan_speed_percent: float = Field(default=100.0, ge=0, le=100, description="from layer 2 on")

    start_gcode: str = Field(
        default=DEFAULT_START_GCODE,
        description="placeholders {bed_temp} {nozzle_temp} {bed_x} {bed_y} {max_z} {purge_y}",
    )
    end_gcode: str = Field(default=DEFAULT_END_GCODE)

    estimates: list[str] = Field(
        default_factory=list, description="names of fields whose values are not published"
    )

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not NAME_RE.match(v):
            raise ValueError("name: letters, digits, '.', '_' or '-', at most 64 characters")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> PrinterProfile:
        if self.line_width_mm < self.nozzle_diameter_mm * 0.8:
            raise ValueError("line_width_mm must be at least 0.8 x nozzle_diameter_mm")
        unknown = set(self.estimates) - set(type(self).model_fields)
        if unknown:
            raise ValueError(f"estimates: unknown fields {sorted(unknown)}")
        return self

    @property
    def filament_area_mm2(self) -> float:
        return math.pi * (self.filament_diameter_mm / 2.0) ** 2

    @property
    def first_nozzle_temp(self) -> float:
        return self.first_layer_nozzle_temp_c or self.nozzle_temp_c

    @property
    def first_bed_temp(self) -> float:
        return (
            self.first_layer_bed_temp_c
            if self.first_layer_bed_temp_c is not None
            else self.bed_temp_c
        )

    def render_gcode(self, template: str) -> str:
        """Fill a start/end template's placeholders with this profile's values."""
        values = {
            "bed_temp": f"{self.first_bed_temp:g}",
            "nozzle_temp": f"{self.first_nozzle_temp:g}",
            "bed_x": f"{self.bed_x_mm:g}",
            "bed_y": f"{self.bed_y_mm:g}",
            "max_z": f"{self.max_z_mm:g}",
            "purge_y": f"{min(120.0, self.bed_y_mm - 10.0):g}",  # a 100 mm purge line, or what fits
        }
        out = template
        for k, v in values.items():
            out = out.replace("{" + k + "}", v)
        return out


EDITABLE_FIELDS = tuple(f for f in PrinterProfile.model_fields if f != "name")
