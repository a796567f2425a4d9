"""PrusaSlicer as a second backend: the same part, profile and options, sliced by ``prusa-slicer``.

The part is oriented and placed by our code (largest face down, centred or at a position) and
handed over with ``--dont-arrange``, so both backends print the same part at the same place.
The config carries every setting the built-in slicer uses: 100% rectilinear solid infill, the
perimeters, layer heights, temperatures including the first layer's (otherwise PrusaSlicer may
extrude before the bed is awaited), the bed shape, our start/end G-code and the machine limits.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import trimesh

from services.worker.slicer.gcode_parse import parse_gcode
from services.worker.slicer.motion import estimate_time, format_duration, parse_duration
from services.worker.slicer.pipeline import (
    SliceOptions,
    SliceResult,
    SliceSummary,
    _skirt_margin,
    filament_used_mm,
    prepare_part,
)
from shared.errors import UserError
from shared.schemas.printer_profile import PrinterProfile

EXECUTABLE = "prusa-slicer"


def find_prusaslicer() -> str:
    """The ``prusa-slicer`` executable's path; UserError naming the package when it is missing."""
    exe = shutil.which(EXECUTABLE)
    if exe is None:
        raise UserError(
            "PrusaSlicer is not installed (no 'prusa-slicer' on PATH): install the Debian package "
            "prusa-slicer, or use --slicer builtin"
        )
    return exe


def _gcode_value(text: str) -> str:
    """An ini value holding multi-line G-code (PrusaSlicer reads ``\\n`` escapes)."""
    return text.replace("\\", "\\\\").replace("\n", "\\n")


def prusa_config(profile: PrinterProfile, options: SliceOptions) -> dict[str, str]:
    """PrusaSlicer 2.5 ini keys for ``profile`` and ``options`` (mm, mm/s, mm/s², °C)."""
    p, o = profile, options
    bx, by = p.bed_x_mm, p.bed_y_mm
    infill = f"{round(o.infill_density * 100)}%"
    cfg = {
        "gcode_flavor": "marlin2",
        "bed_shape": f"0x0,{bx:g}x0,{bx:g}x{by:g},0x{by:g}",
        "max_print_height": f"{p.max_z_mm:g}",
        "nozzle_diameter": f"{p.nozzle_diameter_mm:g}",
        "filament_diameter": f"{p.filament_diameter_mm:g}",
        "filament_density": f"{p.filament_density_g_cm3:g}",
        "extrusion_multiplier": f"{p.extrusion_multiplier:g}",
        "temperature": f"{p.nozzle_temp_c:g}",
        "first_layer_temperature": f"{p.first_nozzle_temp:g}",
        "bed_temperature": f"{p.bed_temp_c:g}",
        "first_layer_bed_temperature": f"{p.first_bed_temp:g}",
        "layer_height": f"{o.layer_height_mm:g}",
        "first_layer_height": f"{o.first_layer_height_mm:g}",
        "perimeters": str(o.perimeters),
        "top_solid_layers": str(o.top_solid_layers),
        "bottom_solid_layers": str(o.bottom_solid_layers),
        "fill_density": infill,
        "fill_pattern": "rectilinear",
        "top_fill_pattern": "rectilinear",
        "bottom_fill_pattern": "rectilinear",
        "fill_angle": f"{o.infill_angle_deg:g}",
        "infill_overlap": f"{o.infill_overlap * 100:g}%",
        "extrusion_width": f"{p.line_width_mm:g}",
        "first_layer_extrusion_width": f"{p.line_width_mm:g}",
        "perimeter_extrusion_width": f"{p.line_width_mm:g}",
        "external_perimeter_extrusion_width": f"{p.line_width_mm:g}",
        "infill_extrusion_width": f"{p.line_width_mm:g}",
        "solid_infill_extrusion_width": f"{p.line_width_mm:g}",
        "top_infill_extrusion_width": f"{p.line_width_mm:g}",
        "perimeter_speed": f"{p.perimeter_speed_mm_s:g}",
        "small_perimeter_speed": f"{p.perimeter_speed_mm_s:g}",
        "external_perimeter_speed": f"{p.external_perimeter_speed_mm_s:g}",
        "infill_speed": f"{p.infill_speed_mm_s:g}",
        "solid_infill_speed": f"{p.infill_speed_mm_s:g}",
        "top_solid_infill_speed": f"{p.infill_speed_mm_s:g}",
        "gap_fill_speed": f"{p.gap_fill_speed_mm_s:g}",
        "bridge_speed": f"{p.perimeter_speed_mm_s:g}",
        "first_layer_speed": f"{p.first_layer_speed_mm_s:g}",
        "travel_speed": f"{p.travel_speed_mm_s:g}",
        "travel_speed_z": f"{p.z_speed_mm_s:g}",
        "retract_length": f"{p.retract_length_mm:g}",
        "retract_speed": f"{p.retract_speed_mm_s:g}",
        "deretract_speed": f"{p.retract_speed_mm_s:g}",
        "retract_before_travel": f"{p.retract_min_travel_mm:g}",
        "retract_lift": f"{(o.z_hop_mm if o.z_hop_mm is not None else p.z_hop_mm):g}",
        "retract_layer_change": "1",
        "wipe": "0",
        "use_relative_e_distances": "0",
        "skirts": str(o.skirt_loops),
        "skirt_distance": f"{o.skirt_distance_mm:g}",
        "skirt_height": "1",
        "min_skirt_length": "0",
        "brim_width": f"{o.brim_width_mm:g}",
        "brim_separation": "0",
        "cooling": "1",
        "fan_always_on": "1",
        "min_fan_speed": f"{p.fan_speed_percent:g}",
        "max_fan_speed": f"{p.fan_speed_percent:g}",
        "disable_fan_first_layers": "1",
        "slowdown_below_layer_time": f"{p.min_layer_time_s:g}",
        "fan_below_layer_time": "60",
        "min_print_speed": f"{p.min_print_speed_mm_s:g}",
        "machine_limits_usage": "emit_to_gcode",
        "machine_max_acceleration_extruding": f"{p.print_acceleration_mm_s2:g}",
        "machine_max_acceleration_retracting": f"{p.retract_acceleration_mm_s2:g}",
        "machine_max_acceleration_travel": f"{p.travel_acceleration_mm_s2:g}",
        "machine_max_acceleration_x": f"{p.max_acceleration_x_mm_s2:g}",
        "machine_max_acceleration_y": f"{p.max_acceleration_y_mm_s2:g}",
        "machine_max_acceleration_z": f"{p.max_acceleration_z_mm_s2:g}",
        "machine_max_acceleration_e": f"{p.max_acceleration_e_mm_s2:g}",
        "machine_max_feedrate_x": f"{p.max_feedrate_x_mm_s:g}",
        "machine_max_feedrate_y": f"{p.max_feedrate_y_mm_s:g}",
        "machine_max_feedrate_z": f"{p.max_feedrate_z_mm_s:g}",
        "machine_max_feedrate_e": f"{p.max_feedrate_e_mm_s:g}",
        "machine_max_jerk_x": f"{p.jerk_xy_mm_s:g}",
        "machine_max_jerk_y": f"{p.jerk_xy_mm_s:g}",
        "machine_max_jerk_z": f"{p.jerk_z_mm_s:g}",
        "machine_max_jerk_e": f"{p.jerk_e_mm_s:g}",
        "machine_min_extruding_rate": "0",
        "machine_min_travel_rate": "0",
        "default_acceleration": f"{p.print_acceleration_mm_s2:g}",
        "perimeter_acceleration": "0",
        "infill_acceleration": "0",
        "bridge_acceleration": "0",
        "first_layer_acceleration": "0",
        "avoid_crossing_perimeters": "0",
        "only_retract_when_crossing_perimeters": "1",
        "thin_walls": "1",
        "ensure_vertical_shell_thickness": "1",
        "gcode_comments": "0",
        "before_layer_gcode": ";LAYER:[layer_num]",
        "start_gcode": _gcode_value(p.render_gcode(p.start_gcode)),
        "end_gcode": _gcode_value(p.render_gcode(p.end_gcode)),
        "output_filename_format": "out.gcode",
    }
    return cfg


def write_config(path: Path, cfg: dict[str, str]) -> None:
    path.write_text("".join(f"{k} = {v}\n" for k, v in cfg.items()), encoding="utf-8")


def run_prusaslicer(stl: Path, ini: Path, out: Path, timeout_s: float) -> None:
    """Run PrusaSlicer headless; UserError with its last message on failure or timeout."""
    exe = find_prusaslicer()
    cmd = [exe, "--export-gcode", "--load", str(ini), "--dont-arrange", "-o", str(out), str(stl)]
    env = {**os.environ, "LC_ALL": "C"}
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
    except subprocess.TimeoutExpired:
        raise UserError(f"PrusaSlicer did not finish within {timeout_s:g} s") from None
    if proc.returncode != 0 or not out.is_file():
        msg = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip() and "[trace]" not in ln]
        last = msg[-1].strip() if msg else f"exit code {proc.returncode}"
        raise UserError(f"PrusaSlicer failed: {last[:300]}")


def slice_with_prusaslicer(
    mesh: trimesh.Trimesh, profile: PrinterProfile, options: SliceOptions | None = None
) -> SliceResult:
    """Slice ``mesh`` with PrusaSlicer; its own estimates (and our motion model's) in the summary."""
    t0 = time.perf_counter()
    options = options or SliceOptions()
    find_prusaslicer()
    placed, warnings = prepare_part(mesh, profile, options, _skirt_margin(profile, options))
    with tempfile.TemporaryDirectory(prefix="keyprint-prusa-") as tmp:
        d = Path(tmp)
        placed.export(d / "part.stl")
        write_config(d / "config.ini", prusa_config(profile, options))
        run_prusaslicer(d / "part.stl", d / "config.ini", d / "out.gcode", options.timeout_s)
        gcode = (d / "out.gcode").read_text(encoding="utf-8", errors="replace")
    parsed = parse_gcode(gcode)
    c = parsed.comments
    own_time = parse_duration(c.get("estimated printing time (normal mode)", ""))
    motion = estimate_time(parsed, profile).total_s
    time_s = own_time if own_time is not None else motion
    if own_time is None:
        warnings.append("PrusaSlicer wrote no time estimate; using the motion model's")
    try:
        filament = float(c["filament used [mm]"])
    except (KeyError, ValueError):
        filament = filament_used_mm(parsed)
    cm3 = filament * profile.filament_area_mm2 / 1000.0
    layers = max((int(v) for v in parsed.layer if v >= 0), default=-1) + 1
    bounds = [[round(float(v), 3) for v in placed.bounds[0]], [round(float(v), 3) for v in placed.bounds[1]]]
    summary = SliceSummary(
        backend="prusaslicer",
        printer=profile.name,
        layers=layers,
        layer_height_mm=options.layer_height_mm,
        time_s=round(time_s, 1),
        time_text=format_duration(time_s),
        filament_mm=round(filament, 2),
        filament_cm3=round(cm3, 4),
        filament_g=round(cm3 * profile.filament_density_g_cm3, 3),
        bounds=bounds,
        mesh_volume_cm3=round(float(placed.volume) / 1000.0, 4),
        wall_s=round(time.perf_counter() - t0, 3),
        motion_model_time_s=round(motion, 1),
        warnings=warnings + parsed.notes,
    )
    return SliceResult(gcode, summary, placed, [])
