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

from services.worker.slicer.gcode_parse import ParsedGcode, concat_parsed, parse_gcode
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
    if profile.min_layer_time_s <= 0 or not layer.paths:
        return 1.0
    first = layer.index == 0
    pts = np.concatenate([p.points for p in layer.paths])
    counts = np.array([len(p.points) for p in layer.paths])
    feeds = np.array([_feed(profile, p.kind, first) for p in layer.paths])
    seg = np.sqrt((np.diff(pts, axis=0) ** 2).sum(axis=1))
    last = np.cumsum(counts)[:-1] - 1  # the jump from one path's end to the next one's start
    seg[last] = 0.0
    owner = np.repeat(np.arange(len(counts)), counts)[1:]
    t_print = float(np.sum(seg / feeds[owner]))
    if t_print <= 0 or t_print >= profile.min_layer_time_s:
        return 1.0
    return t_print / profile.min_layer_time_s


KIND_LIST = list(Kind)


class GcodeWriter:
    """Accumulates G-code lines and, for each motion line, the machine state after it.

    The recorded states make the body's moves without parsing the text back: row =
    (x, y, z, e, feed mm/s, line, layer, kind index).
    """

    def __init__(self, profile: PrinterProfile, start: tuple[float, float, float]):
        self.p = profile
        self.lines: list[str] = []
        self.e = 0.0
        self.x, self.y, self.z = start
        self.f: float | None = None
        self.feed = profile.travel_speed_mm_s
        self.retracted = False
        self.layer = -1
        self.kind = -1
        self.k_e = profile.extrusion_multiplier / profile.filament_area_mm2
        self.rows: list[np.ndarray] = []
        self.start = start

    def emit(self, *lines: str) -> None:
        self.lines.extend(lines)

    def _f(self, mm_s: float) -> str:
        self.feed = mm_s
        f = round(mm_s * 60.0)
        if f == self.f:
            return ""
        self.f = f
        return f" F{f}"

    def _record(self) -> None:
        self.rows.append(np.array([[self.x, self.y, self.z, self.e, self.feed, len(self.lines),
                                    self.layer, self.kind]]))

    def retract(self) -> None:
        if self.retracted or self.p.retract_length_mm <= 0:
            return
        self.e -= self.p.retract_length_mm
        self.emit(f"G1 E{self.e:.5f}{self._f(self.p.retract_speed_mm_s)}")
        self._record()
        self.retracted = True

    def unretract(self) -> None:
        if not self.retracted:
            return
        self.e += self.p.retract_length_mm
        self.emit(f"G1 E{self.e:.5f}{self._f(self.p.retract_speed_mm_s)}")
        self._record()
        self.retracted = False

    def move_z(self, z: float) -> None:
        if abs(z - self.z) < 1e-9:
            return
        self.emit(f"G1 Z{z:.3f}{self._f(self.p.z_speed_mm_s)}")
        self.z = z
        self._record()

    def travel(self, to: np.ndarray, retract: bool) -> None:
        z = self.z
        if retract:
            self.retract()
            if self.p.z_hop_mm > 0:
                self.move_z(z + self.p.z_hop_mm)
        self.x, self.y = float(to[0]), float(to[1])
        self.emit(f"G0 X{self.x:.3f} Y{self.y:.3f}{self._f(self.p.travel_speed_mm_s)}")
        self._record()
        if retract and self.p.z_hop_mm > 0:
            self.move_z(z)

    def extrude(self, pts: np.ndarray, width: float, height: float, feed: float) -> None:
        """G1 moves along pts[1:] from pts[0] (where the nozzle already is)."""
        self.unretract()
        d = np.diff(pts, axis=0)
        seg2 = (d * d).sum(axis=1)
        if np.any(seg2 < 1e-6):  # drop repeated points: they would be zero-length moves
            keep = np.concatenate([[True], seg2 >= 1e-6])
            pts = pts[keep]
            d = np.diff(pts, axis=0)
        e = self.e + np.cumsum(np.sqrt((d * d).sum(axis=1))) * (width * height * self.k_e)
        f = self._f(feed)
        xs, ys = pts[1:, 0].tolist(), pts[1:, 1].tolist()
        first = len(self.lines) + 1
        out = [f"G1 X{x:.3f} Y{y:.3f} E{ee:.5f}" for x, y, ee in zip(xs, ys, e.tolist(), strict=True)]
        if out and f:
            out[0] += f
        self.lines.extend(out)
        k = len(out)
        if k:
            rows = np.empty((k, 8))
            rows[:, 0:2] = pts[1:]
            rows[:, 2] = self.z
            rows[:, 3] = e
            rows[:, 4] = feed
            rows[:, 5] = np.arange(first, first + k)
            rows[:, 6] = self.layer
            rows[:, 7] = self.kind
            self.rows.append(rows)
            self.e = float(e[-1])
            self.x, self.y = xs[-1], ys[-1]

    def segments(self, seg: np.ndarray, width: float, height: float, feed: float) -> None:
        """Many single lines (k, 2, 2) at once: travel to each start (no retraction), extrude."""
        self.unretract()
        k = len(seg)
        d = seg[:, 1] - seg[:, 0]
        e = self.e + np.cumsum(np.sqrt((d * d).sum(axis=1))) * (width * height * self.k_e)
        prev = np.vstack([[[self.x, self.y]], seg[:-1, 1]])
        moved = np.any(np.abs(seg[:, 0] - prev) > 5e-4, axis=1)
        ft, fp = round(self.p.travel_speed_mm_s * 60), round(feed * 60)
        # row layout: each segment is [travel if moved] + extrude
        per = 1 + moved.astype(int)
        ext_at = np.cumsum(per) - 1
        trav_at = ext_at[moved] - 1
        m = k + int(moved.sum())
        e_before = np.concatenate([[self.e], e[:-1]])
        rows = np.empty((m, 8))
        rows[trav_at, 0:2] = seg[moved, 0]
        rows[trav_at, 3] = e_before[moved]
        rows[trav_at, 4] = ft / 60.0
        rows[ext_at, 0:2] = seg[:, 1]
        rows[ext_at, 3] = e
        rows[ext_at, 4] = fp / 60.0
        rows[:, 2] = self.z
        rows[:, 5] = len(self.lines) + 1 + np.arange(m)
        rows[:, 6] = self.layer
        rows[:, 7] = self.kind
        out = np.empty(m, dtype=object)
        sx, sy = seg[moved, 0, 0].tolist(), seg[moved, 0, 1].tolist()
        out[trav_at] = [f"G0 X{x:.3f} Y{y:.3f} F{ft}" for x, y in zip(sx, sy, strict=True)]
        ex, ey = seg[:, 1, 0].tolist(), seg[:, 1, 1].tolist()
        out[ext_at] = [f"G1 X{x:.3f} Y{y:.3f} E{ee:.5f} F{fp}"
                       for x, y, ee in zip(ex, ey, e.tolist(), strict=True)]
        self.lines.extend(out.tolist())
        self.rows.append(rows)
        self.f, self.feed = fp, fp / 60.0
        self.e = float(e[-1]) if k else self.e
        self.x, self.y = float(seg[-1, 1, 0]), float(seg[-1, 1, 1])

    def parsed(self) -> ParsedGcode:
        """The recorded moves as a ``ParsedGcode`` (cumulative E from 0, lines from 1)."""
        rows = np.vstack(self.rows) if self.rows else np.zeros((0, 8))
        rows[:, 0:3] = np.round(rows[:, 0:3], 3)  # what the firmware reads
        rows[:, 3] = np.round(rows[:, 3], 5)
        n = len(rows)
        end = rows[:, 0:4].copy()
        start = np.empty_like(end)
        if n:
            start[0] = [*self.start, 0.0]
            start[1:] = end[:-1]
        layer_z = {}
        for li, z in zip(rows[:, 6].astype(int), rows[:, 2], strict=True):
            if li >= 0:
                layer_z.setdefault(int(li), float(z))
        return ParsedGcode(
            start=start, end=end, feed=rows[:, 4].copy(), line=rows[:, 5].astype(np.int64),
            layer=rows[:, 6].astype(np.int64), kind=rows[:, 7].astype(np.int64),
            kinds=[k.value for k in KIND_LIST], barrier=np.zeros(n, dtype=bool), heaters=[],
            limits=[], dwell_s=0.0, layer_z=layer_z, comments={},
        )


def write_body(layers: list[Layer], profile: PrinterProfile) -> tuple[list[str], ParsedGcode]:
    """The start G-code, every layer and the end G-code as lines (no header, no M73 yet), and
    their moves (parsed for the custom start/end G-code, recorded for the layers)."""
    start_text = "\n".join(
        ["M82 ; absolute extrusion", "G90", "G21", *profile.render_gcode(profile.start_gcode).splitlines(),
         "G92 E0", "M107"]
    )
    start_lines = start_text.split("\n")
    start_parsed = parse_gcode(start_text)
    p0 = start_parsed.end[-1, :3] if len(start_parsed) else np.zeros(3)
    w = GcodeWriter(profile, (float(p0[0]), float(p0[1]), float(p0[2])))
    for layer in layers:
        first = layer.index == 0
        w.layer = layer.index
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
        prev = np.vstack([[[w.x, w.y]], ends[:-1]])
        hop = np.linalg.norm(starts - prev, axis=1)
        cand = np.nonzero(hop > profile.retract_min_travel_mm)[0]
        crossing = np.zeros(len(starts), dtype=bool)
        if len(cand):
            lines = shapely.linestrings(np.stack([prev[cand], starts[cand]], axis=1))
            crossing[cand] = ~shapely.covers(layer.region, lines)
        kind = None
        paths = layer.paths
        n = len(paths)
        single = np.array([len(p.points) == 2 for p in paths]) & ~crossing
        i = 0
        while i < n:
            path = paths[i]
            if path.kind != kind:
                kind = path.kind
                w.kind = KIND_LIST.index(kind)
                w.emit(f";TYPE:{kind.value}")
            feed = _feed(profile, path.kind, first)
            if slow < 1.0:
                feed = max(feed * slow, min(profile.min_print_speed_mm_s, feed))
            j = i
            while (j < n and single[j] and paths[j].kind == kind and paths[j].width == path.width
                   and (j > 0 or i > 0)):
                j += 1
            if j - i >= 2:
                w.segments(np.stack([p.points for p in paths[i:j]]), path.width, layer.height, feed)
                i = j
                continue
            if i == 0 or hop[i] > 1e-4:
                w.travel(path.points[0], retract=bool(crossing[i]))
            w.extrude(path.points, path.width, layer.height, feed)
            i += 1
    w.retract()
    body = w.parsed()
    end_text = profile.render_gcode(profile.end_gcode)
    end_parsed = parse_gcode(end_text, initial=(w.x, w.y, w.z, w.e), feed_mm_s=w.feed, at_rest=False)
    lines = start_lines + w.lines + end_text.splitlines()
    parsed = concat_parsed(
        [(start_parsed, 0), (body, len(start_lines)), (end_parsed, len(start_lines) + len(w.lines))]
    )
    return lines, parsed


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
