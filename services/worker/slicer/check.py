"""Check a G-code file against the part it claims to print, for any slicer's output.

The part is laid down as our slicer lays it (largest planar face on the bed), turned by the
quarter turn that matches the paths' extent, and moved by the median over layers of the offset
between each layer's path bounds and section bounds, so the check needs no hint from the slicer. Then, per layer: every extruded path lies inside the mesh's
section at mid-layer (tolerance half a line width + 0.05 mm), and at 100% infill the beads cover
≥ 97% of the section. Over the file: no move leaves the build volume, the nozzle and the bed are
waited to temperature before the first extrusion, and (at 100% infill) the extruded volume is within
5% of the mesh volume. Skirt, brim and purge lines (before the first layer marker) are not part of the part.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import shapely
import shapely.affinity
import trimesh

from services.worker.slicer.gcode_parse import ParsedGcode, parse_gcode
from services.worker.slicer.layers import sections
from services.worker.slicer.mesh import orient_mesh
from shared.schemas.printer_profile import PrinterProfile

COVERAGE_MIN = 0.97
VOLUME_TOL = 0.05
INSIDE_EXTRA_MM = 0.05
RASTER_MM = 0.02  # coverage raster pitch
SAMPLE_MM = 0.1
TIE_MM = 1e-4  # sections just below and above mid-layer  # spacing of the points checked along each extruded segment
TEMP_TOL_C = 5.0
NOT_PART = ("skirt", "brim", "wipe", "purge", "prime")


@dataclass
class LayerCheck:
    index: int
    z: float
    height: float
    outside_points: int
    max_outside_mm: float
    coverage: float


@dataclass
class CheckReport:
    ok: bool
    failures: list[str]
    layers: list[LayerCheck] = field(default_factory=list)
    stats: dict[str, float] = field(default_factory=dict)

    def format(self) -> str:
        s = self.stats
        head = (
            f"{'PASS' if self.ok else 'FAIL'}: {len(self.layers)} layers, "
            f"coverage min {s.get('coverage_min', 0) * 100:.1f}% "
            f"(mean {s.get('coverage_mean', 0) * 100:.1f}%), "
            f"extruded {s.get('extruded_mm3', 0):.1f} mm3 vs mesh {s.get('mesh_mm3', 0):.1f} mm3 "
            f"({s.get('volume_error', 0) * 100:+.1f}%), paths outside: {int(s.get('outside_points', 0))}"
        )
        return "\n".join([head, *(f"  - {f}" for f in self.failures)])


def _part_moves(parsed: ParsedGcode) -> np.ndarray:
    """Boolean mask (n,) of moves that extrude the part (not skirt/brim/purge)."""
    de = parsed.de
    xy = np.linalg.norm(parsed.end[:, :2] - parsed.start[:, :2], axis=1) > 1e-6
    extruding = (de > 1e-7) & xy
    bad_kinds = [i for i, k in enumerate(parsed.kinds) if any(w in k.lower() for w in NOT_PART)]
    not_part = np.isin(parsed.kind, bad_kinds)
    if np.any(parsed.layer >= 0):
        return extruding & (parsed.layer >= 0) & ~not_part
    return extruding & ~not_part


def _quarter_turn(oriented: trimesh.Trimesh, xy: np.ndarray) -> tuple[trimesh.Trimesh, list[str]]:
    """The oriented mesh turned by the quarter turn whose footprint best matches the paths' extent."""
    g_size = xy.max(axis=0) - xy.min(axis=0)
    best, best_err = oriented, np.inf
    for quarter in range(4):
        a = quarter * np.pi / 2
        r = np.eye(4)
        r[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        b = trimesh.transform_points(oriented.vertices, r)
        err = float(np.abs(np.ptp(b[:, :2], axis=0) - g_size).sum())
        if err < best_err - 1e-6:
            best, best_err = oriented.copy(), err
            best.apply_transform(r)
    notes = [f"the paths' extent differs from the part's by {best_err:.2f} mm"] if best_err > 2.0 else []
    return best, notes


def _layer_offset(secs: list, a: np.ndarray, b: np.ndarray, z_round: np.ndarray, zs: np.ndarray) -> np.ndarray:
    """(2,) the part's shift onto the bed: the median over layers of (path bounds centre − section
    bounds centre), so a few damaged layers cannot move the part under the others."""
    offs = []
    for z, sec in zip(zs, secs, strict=True):
        if sec.is_empty:
            continue
        sel = z_round == z
        pts = np.vstack([a[sel], b[sel]])
        x0, y0, x1, y1 = sec.bounds
        offs.append((pts.min(axis=0) + pts.max(axis=0)) / 2 - [(x0 + x1) / 2, (y0 + y1) / 2])
    return np.median(np.array(offs), axis=0) if offs else np.zeros(2)


def check_gcode(
    gcode: str,
    mesh: trimesh.Trimesh,
    profile: PrinterProfile,
    *,
    infill_density: float = 1.0,
) -> CheckReport:
    """Check ``gcode`` (text) against ``mesh`` (the STL as given) on ``profile``'s printer."""
    parsed = parse_gcode(gcode)
    failures: list[str] = []
    stats: dict[str, float] = {}
    if len(parsed) == 0:
        return CheckReport(False, ["the G-code has no moves"], [], stats)

    # build volume: every position the head is sent to
    pts = np.vstack([parsed.start[:, :3], parsed.end[:, :3]])
    lim = np.array([profile.bed_x_mm, profile.bed_y_mm, profile.max_z_mm])
    out = np.any((pts < -1e-3) | (pts > lim + 1e-3), axis=1)
    if np.any(out):
        p = pts[np.argmax(out)]
        failures.append(
            f"{int(out.sum())} positions outside the {lim[0]:g} x {lim[1]:g} x {lim[2]:g} mm build "
            f"volume, first at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"
        )

    failures += _check_heating(parsed, profile)

    part = _part_moves(parsed)
    if not np.any(part):
        failures.append("no extrusion of the part (no extruding move inside a layer)")
        return CheckReport(False, failures, [], stats)
    a, b = parsed.start[part, :3], parsed.end[part, :3]
    de = parsed.de[part]
    length = np.linalg.norm(b[:, :2] - a[:, :2], axis=1)
    vol = de * profile.filament_area_mm2  # mm³ per move

    oriented, notes = _quarter_turn(orient_mesh(mesh), np.vstack([a[:, :2], b[:, :2]]))
    failures += notes

    # layers by the z they print at; sections at mid-layer, then moved to where the paths are
    z_round = np.round(b[:, 2], 3)
    zs = np.unique(z_round)
    heights = np.diff(np.concatenate([[0.0], zs]))
    # A layer whose middle lies on a flat face (a track's floor) may be sampled on either side
    # of it by a slicer: paths may lie in either section, and must cover the smaller one.
    mid = zs - heights / 2
    below, above = sections(oriented, mid - TIE_MM), sections(oriented, mid + TIE_MM)
    wide = [lo.union(hi) for lo, hi in zip(below, above, strict=True)]
    narrow = [lo.intersection(hi) for lo, hi in zip(below, above, strict=True)]
    dx, dy = _layer_offset(wide, a[:, :2], b[:, :2], z_round, zs)
    secs = [shapely.affinity.translate(sec, dx, dy) for sec in wide]
    cores = [shapely.affinity.translate(sec, dx, dy) for sec in narrow]
    stats["placement_x_mm"], stats["placement_y_mm"] = float(dx), float(dy)
    tol = profile.line_width_mm / 2 + INSIDE_EXTRA_MM
    layers: list[LayerCheck] = []
    for li, (z, h, sec, core) in enumerate(zip(zs, heights, secs, cores, strict=True)):
        sel = z_round == z
        width = vol[sel] / np.maximum(length[sel] * h, 1e-9)
        layers.append(_check_layer(li, float(z), float(h), sec, core, a[sel, :2], b[sel, :2], width, tol))

    outside = sum(lc.outside_points for lc in layers)
    worst = max(layers, key=lambda lc: lc.max_outside_mm)
    if outside:
        bad = [lc.index for lc in layers if lc.outside_points]
        failures.append(
            f"{outside} path points outside the section by more than {tol:.3f} mm in "
            f"{len(bad)} layers (worst {worst.max_outside_mm:.3f} mm in layer {worst.index}, z {worst.z:.2f})"
        )
    cov = np.array([lc.coverage for lc in layers])
    if infill_density >= 0.999:
        low = [lc for lc in layers if lc.coverage < COVERAGE_MIN]
        if low:
            lc = min(low, key=lambda x: x.coverage)
            failures.append(
                f"{len(low)} layers cover less than {COVERAGE_MIN:.0%} of their section "
                f"(worst {lc.coverage:.1%} in layer {lc.index}, z {lc.z:.2f})"
            )
    extruded = float(vol.sum())
    mesh_vol = float(mesh.volume)
    err = extruded / mesh_vol - 1.0
    if infill_density >= 0.999 and abs(err) > VOLUME_TOL:
        failures.append(
            f"extruded volume {extruded:.1f} mm3 is {err:+.1%} off the mesh volume {mesh_vol:.1f} mm3 "
            f"(allowed ±{VOLUME_TOL:.0%})"
        )
    stats.update(
        coverage_min=float(cov.min()),
        coverage_mean=float(cov.mean()),
        extruded_mm3=extruded,
        mesh_mm3=mesh_vol,
        volume_error=err,
        outside_points=float(outside),
        layers=float(len(layers)),
    )
    return CheckReport(not failures, failures, layers, stats)


def _check_heating(parsed: ParsedGcode, profile: PrinterProfile) -> list[str]:
    """The nozzle and the bed must have been waited to temperature before the first extrusion."""
    de = parsed.de
    xy = np.linalg.norm(parsed.end[:, :2] - parsed.start[:, :2], axis=1) > 1e-6
    ext = np.nonzero((de > 1e-7) & xy)[0]
    if len(ext) == 0:
        return []
    first = int(ext[0])
    failures = []
    for heater, want in (("nozzle", profile.first_nozzle_temp), ("bed", profile.first_bed_temp)):
        if heater == "bed" and want <= 0:
            continue
        before = [h for h in parsed.heaters if h.heater == heater and h.move_index <= first]
        waited = [h for h in before if h.wait]
        if not waited:
            failures.append(
                f"the {heater} is not waited to temperature (M{'109' if heater == 'nozzle' else '190'}) "
                f"before the first extrusion (line {int(parsed.line[first])})"
            )
            continue
        last_wait = waited[-1]
        current = before[-1].target_c
        if last_wait.target_c < want - TEMP_TOL_C or current < want - TEMP_TOL_C:
            failures.append(
                f"the {heater} waits for {last_wait.target_c:g} °C, below the profile's {want:g} °C, "
                f"before the first extrusion (line {int(parsed.line[first])})"
            )
    return failures


def _check_layer(
    index: int,
    z: float,
    h: float,
    sec,
    core,
    a: np.ndarray,
    b: np.ndarray,
    width: np.ndarray,
    tol: float,
) -> LayerCheck:
    """Containment by sampled points, coverage by rasterising beads of their E-derived width."""
    seg = b - a
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / SAMPLE_MM)).astype(int)
    rep = np.repeat(np.arange(len(a)), n + 1)
    start = np.cumsum(np.concatenate([[0], n[:-1] + 1]))
    t = (np.arange(rep.size) - np.repeat(start, n + 1)) / np.repeat(n, n + 1)
    samples = a[rep] + seg[rep] * t[:, None]
    if sec.is_empty:
        return LayerCheck(index, z, h, len(samples), float("inf"), 0.0)
    grown = sec.buffer(tol)
    shapely.prepare(grown)
    inside = shapely.contains_xy(grown, samples[:, 0], samples[:, 1])
    outside = int(np.count_nonzero(~inside))
    max_out = 0.0
    if outside:
        far = shapely.points(samples[~inside])
        max_out = float(shapely.distance(sec, far).max())
    cov = _coverage(core, a, b, width) if not core.is_empty else 0.0
    return LayerCheck(index, z, h, outside, max_out, cov)


def _coverage(sec, a: np.ndarray, b: np.ndarray, width: np.ndarray) -> float:
    x0, y0, x1, y1 = sec.bounds
    pad = 1.0
    origin = np.array([x0 - pad, y0 - pad])
    shape = (int(np.ceil((y1 - y0 + 2 * pad) / RASTER_MM)), int(np.ceil((x1 - x0 + 2 * pad) / RASTER_MM)))
    shift = 4  # sub-pixel precision for cv2 drawing
    scale = (1 << shift) / RASTER_MM

    def px(p: np.ndarray) -> np.ndarray:
        return np.round((p - origin) * scale).astype(np.int32)

    area = np.zeros(shape, np.uint8)
    rings = []
    for poly in getattr(sec, "geoms", [sec]):
        rings.append(px(np.asarray(poly.exterior.coords)))
        rings += [px(np.asarray(r.coords)) for r in poly.interiors]
    cv2.fillPoly(area, rings, 1, lineType=cv2.LINE_8, shift=shift)
    beads = np.zeros(shape, np.uint8)
    pa, pb = px(a), px(b)
    thick = np.maximum(1, np.round(width / RASTER_MM)).astype(int)
    for (ax, ay), (bx, by), th in zip(pa.tolist(), pb.tolist(), thick.tolist(), strict=True):
        cv2.line(beads, (ax, ay), (bx, by), 1, thickness=th, lineType=cv2.LINE_8, shift=shift)
    total = int(area.sum())
    if total == 0:
        return 0.0
    return float(np.count_nonzero(area & beads)) / total
