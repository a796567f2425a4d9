"""The slicer: key.stl → Marlin 2 G-code with estimates; a pure library (plain data in, text out).

Public API (for the Celery worker and the CLI):
``slice_to_file(stl, gcode_out, profile, options=None, backend="builtin") -> SliceSummary``,
``slice_mesh(mesh, profile, options=None) -> SliceResult`` (built-in, no I/O),
``check_gcode(gcode_text, mesh, profile) -> CheckReport``, ``parse_gcode(text)`` and
``estimate_time(parsed, profile)`` (Marlin's motion model, for any G-code).
"""

from services.worker.slicer.check import CheckReport, check_gcode
from services.worker.slicer.files import read_stl, slice_stl, slice_to_file
from services.worker.slicer.gcode_parse import ParsedGcode, parse_gcode
from services.worker.slicer.motion import MotionEstimate, estimate_time
from services.worker.slicer.pipeline import SliceOptions, SliceResult, SliceSummary, slice_mesh

__all__ = [
    "CheckReport",
    "check_gcode",
    "read_stl",
    "slice_stl",
    "slice_to_file",
    "MotionEstimate",
    "ParsedGcode",
    "SliceOptions",
    "SliceResult",
    "SliceSummary",
    "estimate_time",
    "parse_gcode",
    "slice_mesh",
]
