"""The slicer's file edge: read an STL, slice it with a backend, write the G-code atomically."""

from __future__ import annotations

import time
from pathlib import Path

from services.worker.slicer.mesh import load_stl_bytes
from services.worker.slicer.pipeline import SliceOptions, SliceResult, SliceSummary, slice_mesh
from shared.errors import UserError
from shared.files import atomic_write_text
from shared.schemas.printer_profile import PrinterProfile

BACKENDS = ("builtin", "prusaslicer")


def read_stl(stl: Path):  # -> LoadedMesh
    """The validated (repaired) mesh of an STL file, UserError naming the file otherwise."""
    stl = Path(stl)
    try:
        data = stl.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{stl}: no such file") from None
    except IsADirectoryError:
        raise UserError(f"{stl}: is a directory, not an STL file") from None
    except OSError as e:
        raise UserError(f"{stl}: {e.strerror}") from None
    return load_stl_bytes(data, stl.name)


def slice_stl(
    stl: Path, profile: PrinterProfile, options: SliceOptions | None = None, backend: str = "builtin"
) -> SliceResult:
    """Slice an STL file in memory with ``backend`` ("builtin" | "prusaslicer")."""
    if backend not in BACKENDS:
        raise UserError(f"unknown slicer {backend!r} (choose {' or '.join(BACKENDS)})")
    t0 = time.perf_counter()
    loaded = read_stl(stl)
    if backend == "prusaslicer":
        from services.worker.slicer.prusa import slice_with_prusaslicer

        result = slice_with_prusaslicer(loaded.mesh, profile, options)
    else:
        result = slice_mesh(loaded.mesh, profile, options)
    if loaded.warnings:
        result.summary.warnings[:0] = list(loaded.warnings)
    result.summary.wall_s = round(time.perf_counter() - t0, 3)  # reading the STL included
    return result


def slice_to_file(
    stl: Path,
    gcode_out: Path,
    profile: PrinterProfile,
    options: SliceOptions | None = None,
    backend: str = "builtin",
) -> SliceSummary:
    """Slice ``stl`` and write ``gcode_out`` atomically (a reader never sees half a file)."""
    result = slice_stl(stl, profile, options, backend)
    atomic_write_text(Path(gcode_out), result.gcode)
    return result.summary
