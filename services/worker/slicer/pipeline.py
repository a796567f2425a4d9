"""The built-in slicer end to end: mesh → oriented, placed part → layers → paths → G-code + estimates."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import shapely
import trimesh
from pydantic import BaseModel, ConfigDict, Field

from services.worker.slicer.gcode_parse import ParsedGcode
from services.worker.slicer.gcode_writer import Layer, header_lines, write_body
from services.worker.slicer.layers import plan_layers, sections
from services.worker.slicer.mesh import orient_mesh, place_on_bed, validate_mesh
from services.worker.slicer.motion import estimate_time, format_duration
from services.worker.slicer.toolpaths import FillSettings, Kind, ToolPath, plan_layer, skirt_brim
from services.worker.threads import executor
from shared.errors import UserError
from shared.schemas.printer_profile import PrinterProfile


class SliceOptions(BaseModel):
    """What to slice and how; the printer's own values come from its ``PrinterProfile``."""

    model_config = ConfigDict(extra="forbid")

    layer_height_mm: float = Field(default=0.1, ge=0.04, le=0.6)
    first_layer_height_mm: float = Field(default=0.2, ge=0.05, le=0.6)
    perimeters: int = Field(default=2, ge=1, le=10)
    infill_density: float = Field(default=1.0, gt=0, le=1.0, description="1.0 = 100% (solid)")
    infill_angle_deg: float = Field(default=45.0, description="alternates ±90° every layer")
    infill_overlap: float = Field(
        default=0.0, ge=0, le=0.5, description="fraction of a line width infill reaches into perimeters"
    )
    top_solid_layers: int = Field(default=5, ge=0, le=50)
    bottom_solid_layers: int = Field(default=4, ge=0, le=50)
    skirt_loops: int = Field(default=1, ge=0, le=10)
    skirt_distance_mm: float = Field(default=3.0, ge=0, le=50)
    brim_width_mm: float = Field(default=0.0, ge=0, le=30)
    position: tuple[float, float] | None = Field(default=None, description="part centre on the bed, mm")
    z_hop_mm: float | None = Field(default=None, ge=0, le=5, description="overrides the profile's")
    timeout_s: float = Field(default=300.0, gt=0, description="PrusaSlicer backend time limit")
    threads: int = Field(
        default=2, ge=1, le=64,
        description="threads for sectioning and planning (GEOS releases the GIL); a worker process "
        "passes its ``worker_threads`` so processes, not threads, share out the cores",
    )


class SliceSummary(BaseModel):
    """The numbers a job records for a sliced part (JSON: the CLI's and the API's summary)."""

    backend: str
    printer: str
    layers: int
    layer_height_mm: float
    time_s: float  # estimated print time (motion model, or PrusaSlicer's own for that backend)
    time_text: str
    filament_mm: float
    filament_cm3: float
    filament_g: float
    bounds: list[list[float]]  # [[xmin, ymin, zmin], [xmax, ymax, zmax]] of the part on the bed, mm
    mesh_volume_cm3: float
    wall_s: float  # slicing wall time
    motion_model_time_s: float | None = None  # our Marlin estimate of the written G-code
    warnings: list[str] = Field(default_factory=list)


@dataclass
class SliceResult:
    gcode: str
    summary: SliceSummary
    placed: trimesh.Trimesh  # the part as printed (oriented, on the bed)
    layers: list[Layer] = field(default_factory=list)


def prepare_part(
    mesh: trimesh.Trimesh, profile: PrinterProfile, options: SliceOptions, margin: float = 0.0
) -> tuple[trimesh.Trimesh, list[str]]:
    """Repair, lay the largest face down, and place on the bed (UserError if it does not fit)."""
    solid, warnings = validate_mesh(mesh, "model")
    oriented = orient_mesh(solid)
    placed = place_on_bed(
        oriented, (profile.bed_x_mm, profile.bed_y_mm), profile.max_z_mm, options.position, margin
    )
    return placed, list(warnings)


def _skirt_margin(profile: PrinterProfile, options: SliceOptions) -> float:
    w = profile.line_width_mm
    m = options.brim_width_mm
    if options.skirt_loops:
        m += options.skirt_distance_mm + options.skirt_loops * w
    return m


def _sparse_masks(secs: list, options: SliceOptions) -> list:
    """Per layer, where infill may be sparse: inside every layer within the skin range."""
    if options.infill_density >= 0.999:
        return [None] * len(secs)
    n = len(secs)
    out = []
    for i in range(n):
        lo, hi = i - options.bottom_solid_layers, i + options.top_solid_layers
        if lo < 0 or hi >= n:
            out.append(None)
            continue
        out.append(shapely.intersection_all(secs[lo : hi + 1]))
    return out


def finish_gcode(body: list[str], parsed: ParsedGcode, total_s: float, move_s: np.ndarray) -> list[str]:
    """Body lines with ``M73 P<%> R<min>`` after each layer marker (and at start and end)."""
    cum = np.concatenate([[0.0], np.cumsum(move_s)])
    out: list[str] = []
    total = max(total_s, 1e-9)
    started = False
    for no, line in enumerate(body, start=1):
        if line.startswith(";LAYER:"):
            k = int(np.searchsorted(parsed.line, no))
            elapsed = float(cum[k])
            if not started:
                out.append(f"M73 P0 R{math.ceil(total / 60)}")
                started = True
            out.append(line)
            out.append(f"M73 P{int(100 * elapsed / total)} R{math.ceil((total - elapsed) / 60)}")
            continue
        out.append(line)
    out.append("M73 P100 R0")
    return out


def section_key(sec, mask) -> bytes:
    """A canonical byte string of a section (1 µm grid) and its sparse mask, for the plan cache."""
    def canon(g) -> bytes:
        return b"" if g is None else shapely.normalize(shapely.set_precision(g, 1e-3)).wkb

    return canon(sec) + b"|" + canon(mask)


def filament_used_mm(parsed: ParsedGcode) -> float:
    """Filament pushed through the nozzle by extruding moves (retractions and their undo cancel)."""
    de = parsed.de
    xy = np.linalg.norm(parsed.end[:, :2] - parsed.start[:, :2], axis=1) > 0
    return float(np.sum(de[(de > 0) & xy]))


def slice_mesh(
    mesh: trimesh.Trimesh, profile: PrinterProfile, options: SliceOptions | None = None
) -> SliceResult:
    """Slice a key (any watertight part) for ``profile``: G-code text, summary and the layers."""
    t0 = time.perf_counter()
    options = options or SliceOptions()
    if options.z_hop_mm is not None:
        profile = profile.model_copy(update={"z_hop_mm": options.z_hop_mm})
    placed, warnings = prepare_part(mesh, profile, options, _skirt_margin(profile, options))
    w = profile.line_width_mm
    height = float(placed.bounds[1, 2])
    if height < options.first_layer_height_mm * 0.5:
        raise UserError(f"the part is {height:.3f} mm thin: less than half a first layer")
    plan = plan_layers(height, options.layer_height_mm, options.first_layer_height_mm)
    threads = options.threads
    with executor(threads, "keyprint-slice") as pool:
        parts = pool.map(lambda zs: sections(placed, zs), np.array_split(plan.mid, threads))
        secs = [sec for part in parts for sec in part]
    if not any(not s.is_empty for s in secs):
        raise UserError("the part has no printable cross-section")
    masks = _sparse_masks(secs, options)
    # A prismatic part repeats its section: plan each (section, direction) once, in ``threads``
    # threads (GEOS releases the GIL). Every plan starts from the part's front-left corner, so a plan
    # does not depend on the layer before it.
    start = np.asarray(placed.bounds[0][:2], dtype=float)
    fills, keys, todo = [], [], {}
    for i, sec in enumerate(secs):
        angle = options.infill_angle_deg + (90.0 if i % 2 else 0.0)
        fills.append(FillSettings(w, options.perimeters, options.infill_density, angle, options.infill_overlap))
        keys.append((section_key(sec, masks[i]), angle % 180.0))
        todo.setdefault(keys[-1], i)
    with executor(threads, "keyprint-slice") as pool:
        planned = dict(zip(todo, pool.map(lambda i: plan_layer(secs[i], fills[i], masks[i], start),
                                          todo.values()), strict=True))
    regions: dict[bytes, object] = {}
    layers: list[Layer] = []
    pos = start
    for i, sec in enumerate(secs):
        paths: list[ToolPath] = []
        if i == 0 and (options.skirt_loops or options.brim_width_mm):
            for ring in skirt_brim(sec, w, options.skirt_loops, options.skirt_distance_mm, options.brim_width_mm):
                j = int(np.argmin(np.linalg.norm(ring[:-1] - pos, axis=1)))
                loop = np.vstack([ring[j:-1], ring[:j], ring[j : j + 1]])
                paths.append(ToolPath(loop, Kind.skirt, w))
                pos = loop[-1]
        paths.extend(planned[keys[i]][0])
        if keys[i][0] not in regions:
            regions[keys[i][0]] = sec.buffer(w / 2)
        layers.append(Layer(i, float(plan.z[i]), float(plan.h[i]), paths, regions[keys[i][0]]))
    if not any(layer.paths for layer in layers):
        raise UserError("the part is too thin to print with this nozzle (no paths in any layer)")

    body, parsed = write_body(layers, profile)
    est = estimate_time(parsed, profile)
    lines = finish_gcode(body, parsed, est.total_s, est.move_s)
    filament = filament_used_mm(parsed)
    bounds = [[round(float(v), 3) for v in placed.bounds[0]], [round(float(v), 3) for v in placed.bounds[1]]]
    time_s = round(est.total_s, 1)  # one figure in the header and the summary (a reader compares them)
    header = header_lines(
        time_s=time_s,
        filament_mm=filament,
        profile=profile,
        layer_count=len(layers),
        layer_height=options.layer_height_mm,
        bounds=bounds,
        backend="builtin",
        time_text=format_duration(time_s),
    )
    gcode = "\n".join(header + lines) + "\n"
    cm3 = filament * profile.filament_area_mm2 / 1000.0
    summary = SliceSummary(
        backend="builtin",
        printer=profile.name,
        layers=len(layers),
        layer_height_mm=options.layer_height_mm,
        time_s=time_s,
        time_text=format_duration(time_s),
        filament_mm=round(filament, 2),
        filament_cm3=round(cm3, 4),
        filament_g=round(cm3 * profile.filament_density_g_cm3, 3),
        bounds=bounds,
        mesh_volume_cm3=round(float(placed.volume) / 1000.0, 4),
        wall_s=round(time.perf_counter() - t0, 3),
        motion_model_time_s=time_s,
        warnings=warnings,
    )
    return SliceResult(gcode, summary, placed, layers)
