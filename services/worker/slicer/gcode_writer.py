"""Marlin 2 G-code text from ordered layer paths, with the estimate header farm software reads.

Extrusion is absolute (M82): each move adds E = width × layer height × length × multiplier /
filament cross-section (mm of filament). Travels that leave the layer's material retract (and
lift, when the profile has a Z-hop); so does every layer change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from services.worker.slicer.toolpaths import Kind, ToolPath
from shared.schemas.printer_profile import PrinterProfile

SPEED_OF = {
    Kind.external_perimeter: "external_perimeter_speed_mm_s",
    Kind.perimeter: "perimeter_speed_mm_s",
    Kind.gap_fill: "gap_fill_speed_mm_s",
    Kind.solid_infill: "infill_speed_mm_s",
    Kind.sparse_infill: "infill_speed_mm_s",
    Kind.skirt: "perimeter_speed_mm_s",
}


@dataclass(frozen=True)
class Layer:
    index: int
    z: float  # top, mm
    height: float  # mm
    paths: list[ToolPath]
    region: BaseGeometry  # the layer's material (travel inside it needs no retraction)


def _feed(profile: PrinterProfile, kind: Kind, first: bool) -> float:
    return profile.first_layer_speed_mm_s if first else float(getattr(profile, SPEED_OF[kind]))


def layer_slowdown(layer: Layer, profile: PrinterProfile) -> float:
    """Factor (≤ 1) for this layer's print speeds so it lasts ``min_layer_time_s`` (cooling)."""
    if profile.min_layer_time_s <= 0:
        return 1.0
    t_print = 0.0
    for p in layer.paths:
        seg = np.linalg.norm(np.diff(p.points, axis=0), axis=1).sum()
        t_print += seg / _feed(profile, p.kind, layer.index == 0)
    if t_print <= 0 or t_print >= profile.min_layer_time_s:
        return 1.0
    return t_print / profile.min_layer_time_s


class GcodeWriter:
    """Accumulates G-code lines; tracks position, absolute E and retraction state."""

    def __init__(self, profile: PrinterProfile):
        self.p = profile
        self.lines: list[str] = []
        self.e = 0.0
        self.pos = np.array([np.nan, np.nan])
        self.z = 0.0
        self.f: float | None = None
        self.retracted = False
        self.k_e = profile.extrusion_multiplier / profile.filament_area_mm2

    def emit(self, *lines: str) -> None:
        self.lines.extend(lines)

    def _f(self, mm_s: float) -> str:
        f = round(mm_s * 60.0)
        if f == self.f:
            return ""
        self.f = f
        return f" F{f}"

    def retract(self) -> None:
        if self.retracted or self.p.retract_length_mm <= 0:
            return
        self.e -= self.p.retract_length_mm
        self.emit(f"G1 E{self.e:.5f}{self._f(self.p.retract_speed_mm_s)}")
        self.retracted = True

    def unretract(self) -> None:
        if not self.retracted:
            return
        self.e += self.p.retract_length_mm
        self.emit(f"G1 E{self.e:.5f}{self._f(self.p.retract_speed_mm_s)}")
        self.retracted = False

    def move_z(self, z: float) -> None:
        self.emit(f"G1 Z{z:.3f}{self._f(self.p.z_speed_mm_s)}")
        self.z = z

    def travel(self, to: np.ndarray, retract: bool) -> None:
        if retract:
            self.retract()
            if self.p.z_hop_mm > 0:
                self.move_z(self.z + self.p.z_hop_mm)
                self.z -= self.p.z_hop_mm
        self.emit(f"G0 X{to[0]:.3f} Y{to[1]:.3f}{self._f(self.p.travel_speed_mm_s)}")
        if retract and self.p.z_hop_mm > 0:
            self.move_z(self.z)
        self.pos = np.asarray(to, dtype=float)

    def extrude(self, pts: np.ndarray, width: float, height: float, feed: float) -> None:
        """G1 moves along pts[1:] from pts[0] (where the nozzle already is)."""
        self.unretract()
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        e = self.e + np.cumsum(seg) * (width * height * self.k_e)
        f = self._f(feed)
        xs, ys = pts[1:, 0], pts[1:, 1]
        out = [f"G1 X{x:.3f} Y{y:.3f} E{ee:.5f}" for x, y, ee in zip(xs, ys, e, strict=True)]
        if out and f:
            out[0] += f
        self.lines.extend(out)
        self.e = float(e[-1]) if len(e) else self.e
        self.pos = pts[-1]


def write_body(layers: list[Layer], profile: PrinterProfile) -> list[str]:
    """The start G-code, every layer, and the end G-code, as lines (no header, no M73 yet)."""
    w = GcodeWriter(profile)
    w.emit("M82 ; absolute extrusion", "G90", "G21")
    w.emit(*profile.render_gcode(profile.start_gcode).splitlines())
    w.emit("G92 E0", "M107")
    w.e = 0.0
    for layer in layers:
        first = layer.index == 0
        w.emit(";LAYER_CHANGE", f";Z:{layer.z:.3f}", f";HEIGHT:{layer.height:.3f}", f";LAYER:{layer.index}")
        if layer.index == 1 and profile.fan_speed_percent > 0:
            w.emit(f"M106 S{round(2.55 * profile.fan_speed_percent)}")
        if not layer.paths:
            continue
        w.retract()
        w.move_z(layer.z)
        slow = layer_slowdown(layer, profile)
        starts = np.array([p.points[0] for p in layer.paths])
        ends = np.array([p.points[-1] for p in layer.paths])
        prev = np.vstack([[w.pos if np.all(np.isfinite(w.pos)) else starts[0]], ends[:-1]])
        hop = np.linalg.norm(starts - prev, axis=1)
        needs = hop > profile.retract_min_travel_mm
        cand = np.nonzero(needs)[0]
        crossing = np.zeros(len(starts), dtype=bool)
        if len(cand):
            lines = shapely.linestrings(np.stack([prev[cand], starts[cand]], axis=1))
            inside = shapely.covers(layer.region, lines)
            crossing[cand] = ~inside
        kind = None
        for i, path in enumerate(layer.paths):
            if path.kind != kind:
                kind = path.kind
                w.emit(f";TYPE:{kind.value}")
            if i == 0 or hop[i] > 1e-4:
                w.travel(path.points[0], retract=bool(crossing[i]))
            feed = _feed(profile, path.kind, first)
            if slow < 1.0:
                feed = max(feed * slow, min(profile.min_print_speed_mm_s, feed))
            w.extrude(path.points, path.width, layer.height, feed)
    w.retract()
    w.emit(*profile.render_gcode(profile.end_gcode).splitlines())
    return w.lines


def header_lines(
    *,
    time_s: float,
    filament_mm: float,
    profile: PrinterProfile,
    layer_count: int,
    layer_height: float,
    bounds: list[list[float]],
    backend: str,
    time_text: str,
) -> list[str]:
    """PrusaSlicer's and CuraEngine's estimate comments, so farm software can read ours."""
    cm3 = filament_mm * profile.filament_area_mm2 / 1000.0
    grams = cm3 * profile.filament_density_g_cm3
    (x0, y0, z0), (x1, y1, z1) = bounds
    return [
        f"; generated by Keyprint ({backend} slicer) for printer profile {profile.name}",
        ";FLAVOR:Marlin",
        f";TIME:{int(math.ceil(time_s))}",
        f";Filament used: {filament_mm / 1000.0:.5f}m",
        f";Layer height: {layer_height:g}",
        f";MINX:{x0:.3f}",
        f";MINY:{y0:.3f}",
        f";MINZ:{z0:.3f}",
        f";MAXX:{x1:.3f}",
        f";MAXY:{y1:.3f}",
        f";MAXZ:{z1:.3f}",
        f";LAYER_COUNT:{layer_count}",
        f"; estimated printing time (normal mode) = {time_text}",
        f"; filament used [mm] = {filament_mm:.2f}",
        f"; filament used [cm3] = {cm3:.2f}",
        f"; filament used [g] = {grams:.2f}",
        f"; filament_diameter = {profile.filament_diameter_mm:g}",
        f"; nozzle_diameter = {profile.nozzle_diameter_mm:g}",
    ]
