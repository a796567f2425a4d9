"""One layer's extrusion paths from its section: perimeters, gap fill, rectilinear infill, skirt/brim.

Coordinates in mm on the bed. Paths are centrelines; each extrudes a bead of its ``width`` (mm)
and the layer's height, so a region of area A filled edge to edge takes length A / width.
Perimeter k's centreline is the section offset inwards by (k + 1/2) widths, infill lines are
spaced one width apart and end on the innermost perimeter's inner edge (so each bead's rectangle E-model
fills its area exactly; ``overlap`` pushes them a little further in, like PrusaSlicer's infill_overlap), and whatever
the perimeters leave uncovered (thin walls, sharp corners) is gap-filled with beads whose width
is chosen so the gap's area is filled exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

MITRE = {"join_style": "mitre", "mitre_limit": 2.0}
MIN_PATH_MM = 0.05
RESOLUTION_MM = 0.0125  # paths are simplified to this (PrusaSlicer's gcode_resolution)


class Kind(StrEnum):
    """Feature types, spelled as PrusaSlicer's ``;TYPE:`` comments so viewers colour them."""

    external_perimeter = "External perimeter"
    perimeter = "Perimeter"
    gap_fill = "Gap fill"
    solid_infill = "Solid infill"
    sparse_infill = "Internal infill"
    skirt = "Skirt/Brim"


@dataclass(frozen=True)
class ToolPath:
    points: np.ndarray  # (n, 2) mm; a closed loop repeats its first point at the end
    kind: Kind
    width: float  # mm


@dataclass(frozen=True)
class FillSettings:
    line_width: float = 0.45  # mm
    perimeters: int = 2
    infill_density: float = 1.0  # 0..1; 1 = solid everywhere
    angle_deg: float = 45.0  # this layer's infill direction
    overlap: float = 0.0  # infill lines reach this fraction of a width into the perimeters


def polygons(geom: BaseGeometry) -> list[Polygon]:
    if geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon) and not g.is_empty]


def _rings(geom: BaseGeometry) -> list[np.ndarray]:
    out = []
    for p in polygons(geom):
        for ring in (p.exterior, *p.interiors):
            c = np.asarray(ring.coords)
            if len(c) >= 4 and ring.length >= MIN_PATH_MM * 4:
                out.append(c)
    return out


def scan_segments(
    geom: BaseGeometry, angle_deg: float, spacing: float, shrink: float = 0.0
) -> np.ndarray:
    """(k, 2, 2) scanline segments inside ``geom`` at ``angle_deg``, lines ``spacing`` mm apart.

    The first line lies half a spacing inside the region's extent; each segment is shortened by
    ``shrink`` mm at both ends. Vectorised over every (edge, line) pair.
    """
    rings = _rings(geom)
    if not rings:
        return np.zeros((0, 2, 2))
    a = np.deg2rad(angle_deg)
    c, s = np.cos(a), np.sin(a)
    edges = np.concatenate([np.stack([r[:-1], r[1:]], axis=1) for r in rings])  # (m, 2, 2)
    u = edges[..., 0] * c + edges[..., 1] * s  # along the line
    v = -edges[..., 0] * s + edges[..., 1] * c  # across
    vmin, vmax = v.min(), v.max()
    n = int(np.floor((vmax - vmin) / spacing + 1e-9))
    if n < 1:
        ys = np.array([(vmin + vmax) / 2])
    else:
        ys = vmin + spacing * (np.arange(n) + 0.5)
        ys = ys + ((vmax - vmin) - n * spacing) / 2  # centre the pattern in the extent
    v0, v1 = v[:, 0:1], v[:, 1:2]
    crosses = ((v0 <= ys) & (ys < v1)) | ((v1 <= ys) & (ys < v0))  # (m, k) half-open rule
    ei, li = np.nonzero(crosses)
    if len(ei) == 0:
        return np.zeros((0, 2, 2))
    t = (ys[li] - v[ei, 0]) / (v[ei, 1] - v[ei, 0])
    x = u[ei, 0] + t * (u[ei, 1] - u[ei, 0])
    order = np.lexsort((x, li))
    x, li = x[order], li[order]
    x0, x1, line = x[0::2], x[1::2], li[0::2]
    x0, x1 = x0 + shrink, x1 - shrink
    keep = (x1 - x0) > MIN_PATH_MM
    x0, x1, yy = x0[keep], x1[keep], ys[line[keep]]
    pu = np.stack([np.stack([x0, yy], -1), np.stack([x1, yy], -1)], axis=1)  # (k, 2, 2) rotated
    out = np.empty_like(pu)
    out[..., 0] = pu[..., 0] * c - pu[..., 1] * s
    out[..., 1] = pu[..., 0] * s + pu[..., 1] * c
    return out


def order_segments(segs: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segments (k, 2, 2) reordered and flipped greedily, each starting nearest the last end.

    Returns the ordered segments and the final position. A k-d tree of the 2k endpoints answers
    "nearest unused end" by asking for a few neighbours and widening only when all are used.
    """
    k = len(segs)
    if k == 0:
        return segs, start
    if k <= 16:
        return _order_small(segs, start)
    ends = segs.reshape(-1, 2)  # endpoint 2i is segment i's start, 2i+1 its end
    tree = cKDTree(ends)
    used = np.zeros(k, dtype=bool)
    out = np.empty_like(segs)
    pos = np.asarray(start, dtype=float)
    for i in range(k):
        n = 8
        while True:
            _, idx = tree.query(pos, k=min(n, 2 * k))
            idx = np.atleast_1d(idx)
            free = idx[~used[idx // 2]]
            if len(free) or n >= 2 * k:
                break
            n *= 4
        j = int(free[0])
        seg = j // 2
        out[i] = segs[seg] if j % 2 == 0 else segs[seg, ::-1]
        used[seg] = True
        pos = out[i, 1]
    return out, pos


def order_scanlines(
    segs: np.ndarray, angle_deg: float, spacing: float, start: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The same greedy order as ``order_segments`` for scanline segments, found line by line.

    Segments lie on lines ``spacing`` mm apart, so the nearest unused end is searched on the
    lines within r of the current one, doubling r until the best distance found is shorter than
    any line further out could give: exact, and a few Python steps per segment.
    """
    k = len(segs)
    if k <= 16:
        return order_segments(segs, start)
    a = np.deg2rad(angle_deg)
    v = -segs[:, 0, 0] * np.sin(a) + segs[:, 0, 1] * np.cos(a)
    line = np.round((v - v.min()) / spacing).astype(int)
    n_lines = int(line.max()) + 1
    by_line: list[list[int]] = [[] for _ in range(n_lines)]
    for i, li in enumerate(line.tolist()):
        by_line[li].append(i)
    p = segs.reshape(k, 4).tolist()  # x0, y0, x1, y1
    pos = [float(start[0]), float(start[1])]
    v0 = -pos[0] * np.sin(a) + pos[1] * np.cos(a)
    cur = int(np.clip(np.round((v0 - v.min()) / spacing), 0, n_lines - 1))
    order: list[tuple[int, bool]] = []
    left = k
    while left:
        r = 1
        while True:
            best, best_d, flip = -1, float("inf"), False
            for li in range(max(0, cur - r), min(n_lines, cur + r + 1)):
                for i in by_line[li]:
                    x0, y0, x1, y1 = p[i]
                    d0 = (x0 - pos[0]) ** 2 + (y0 - pos[1]) ** 2
                    d1 = (x1 - pos[0]) ** 2 + (y1 - pos[1]) ** 2
                    if d0 < best_d:
                        best, best_d, flip = i, d0, False
                    if d1 < best_d:
                        best, best_d, flip = i, d1, True
            covers_all = cur - r <= 0 and cur + r >= n_lines - 1
            if covers_all or (best >= 0 and best_d <= (r * spacing) ** 2):
                break
            r *= 2
        by_line[line[best]].remove(best)
        order.append((best, flip))
        x0, y0, x1, y1 = p[best]
        pos = [x0, y0] if flip else [x1, y1]
        cur = int(line[best])
        left -= 1
    idx = np.array([i for i, _ in order])
    flips = np.array([f for _, f in order])
    out = segs[idx].copy()
    out[flips] = out[flips][:, ::-1]
    return out, np.array(pos)


def _order_small(segs: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = len(segs)
    out = np.empty_like(segs)
    used = np.zeros(k, dtype=bool)
    pos = np.asarray(start, dtype=float)
    for i in range(k):
        d = np.linalg.norm(segs - pos, axis=2)  # (k, 2)
        d[used] = np.inf
        j = int(np.argmin(d))
        seg, end = divmod(j, 2)
        out[i] = segs[seg] if end == 0 else segs[seg, ::-1]
        used[seg] = True
        pos = out[i, 1]
    return out, pos


def _start_loop_near(ring: np.ndarray, pos: np.ndarray) -> np.ndarray:
    pts = ring[:-1]
    i = int(np.argmin(np.einsum("ij,ij->i", pts - pos, pts - pos)))
    return np.vstack([pts[i:], pts[:i], pts[i : i + 1]])


@dataclass
class IslandPlan:
    loops: list[tuple[int, np.ndarray]]  # (perimeter index, closed ring)
    gaps: list[tuple[np.ndarray, float]]  # (segments (k, 2, 2), width mm)
    inner: BaseGeometry  # the area left for infill


def plan_island(island: Polygon, w: float, perimeters: int) -> IslandPlan:
    """Perimeter loops of one island, the gaps they leave, and the infill area inside them."""
    loops: list[tuple[int, np.ndarray]] = []
    for k in range(perimeters):
        off = island.buffer(-(w / 2 + k * w), **MITRE).simplify(RESOLUTION_MM)
        rings = _rings(off)
        if not rings:
            break
        loops.extend((k, r) for r in rings)
    inner = island.buffer(-perimeters * w, **MITRE)
    inner = shapely.make_valid(inner) if not inner.is_empty else inner
    gaps = []
    eps = 0.1 * w
    min_area = 0.3 * w * w
    band = island.area - (0.0 if inner.is_empty else inner.area)
    beads = w * sum(float(np.sqrt((np.diff(r, axis=0) ** 2).sum(axis=1)).sum()) for _, r in loops)
    if loops and band - beads < min_area:
        # the loops' beads fill the band between the outline and the infill: nothing left to find
        return IslandPlan(loops, gaps, inner)
    if loops:
        covered = shapely.union_all(
            shapely.buffer([shapely.LineString(r) for _, r in loops], w / 2, quad_segs=2)
        )
        left = island.difference(covered)
        if not inner.is_empty:
            left = left.difference(inner)
    else:
        left = island
    for piece in polygons(left):
        if piece.area < min_area:  # slivers along the loops: numerical, nothing to fill
            continue
        for g in polygons(piece.buffer(-eps, **MITRE).buffer(eps, **MITRE)):
            if g.area >= min_area:
                gaps.append(_gap_fill(g, w))
    return IslandPlan(loops, [gp for gp in gaps if len(gp[0])], inner)


def _gap_fill(gap: Polygon, w: float) -> tuple[np.ndarray, float]:
    """Lines along the gap's long axis, with a width that fills its area exactly."""
    rect = np.asarray(gap.minimum_rotated_rectangle.exterior.coords)[:4]
    e1, e2 = rect[1] - rect[0], rect[2] - rect[1]
    along = e1 if np.hypot(*e1) >= np.hypot(*e2) else e2
    angle = float(np.degrees(np.arctan2(along[1], along[0])))
    thick = 2.0 * gap.area / max(gap.length, 1e-9)
    n = max(1, int(np.round(thick / w)))  # a strip t wide and L long has 2A/P = 2tL/2L = t
    spacing = max(thick / n, 0.05)
    segs = scan_segments(gap, angle, spacing)
    length = float(np.sum(np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1))) if len(segs) else 0.0
    width = float(np.clip(gap.area / length, 0.1 * w, 2.0 * w)) if length > 0 else w
    return segs, width


def skirt_brim(
    first: MultiPolygon, w: float, skirt_loops: int, skirt_distance: float, brim_width: float
) -> list[np.ndarray]:
    """Closed rings around the first layer: brim loops touching it, then skirt loops further out."""
    rings: list[np.ndarray] = []
    if first.is_empty:
        return rings
    n_brim = int(np.floor(brim_width / w + 1e-9))
    for k in range(n_brim - 1, -1, -1):
        rings.extend(_rings(first.buffer(w / 2 + k * w)))
    if skirt_loops > 0:
        base = first.convex_hull.buffer(max(skirt_distance, 0.0) + n_brim * w)
        for k in range(skirt_loops - 1, -1, -1):
            ring = _rings(base.buffer(w / 2 + k * w))
            rings[:0] = [r for r in ring[:1]]  # exterior only, printed first
    return rings


def plan_layer(
    section: MultiPolygon,
    fill: FillSettings,
    sparse_mask: BaseGeometry | None,
    start: np.ndarray,
) -> tuple[list[ToolPath], np.ndarray]:
    """Ordered paths for one layer and the nozzle's position after them.

    ``sparse_mask`` is where infill may be sparse (inside the part, away from top and bottom
    skins); None or an empty geometry makes the whole layer solid.
    """
    w = fill.line_width
    pos = np.asarray(start, dtype=float)
    islands = polygons(section)
    paths: list[ToolPath] = []
    remaining = list(range(len(islands)))
    cents = np.array([[p.centroid.x, p.centroid.y] for p in islands]) if islands else np.zeros((0, 2))
    while remaining:
        d = np.linalg.norm(cents[remaining] - pos, axis=1)
        idx = remaining.pop(int(np.argmin(d)))
        plan = plan_island(islands[idx], w, fill.perimeters)
        for k in sorted({k for k, _ in plan.loops}, reverse=True):
            rings = [r for kk, r in plan.loops if kk == k]
            while rings:
                j = int(np.argmin([np.min(np.linalg.norm(r - pos, axis=1)) for r in rings]))
                loop = _start_loop_near(rings.pop(j), pos)
                kind = Kind.external_perimeter if k == 0 else Kind.perimeter
                paths.append(ToolPath(loop, kind, w))
                pos = loop[-1]
        for segs, gw in plan.gaps:
            ordered, pos = order_segments(segs, pos)
            paths.extend(ToolPath(s, Kind.gap_fill, gw) for s in ordered)
        if plan.inner.is_empty:
            continue
        solid, sparse = plan.inner, None
        if fill.infill_density < 0.999 and sparse_mask is not None and not sparse_mask.is_empty:
            sparse = plan.inner.intersection(sparse_mask)
            solid = plan.inner.difference(sparse_mask)
        segs = scan_segments(solid, fill.angle_deg, w, shrink=-fill.overlap * w)
        ordered, pos = order_scanlines(segs, fill.angle_deg, w, pos)
        paths.extend(ToolPath(s, Kind.solid_infill, w) for s in ordered)
        if sparse is not None and not sparse.is_empty:
            spacing = w / fill.infill_density
            segs = scan_segments(sparse, fill.angle_deg, spacing, shrink=-fill.overlap * w)
            ordered, pos = order_scanlines(segs, fill.angle_deg, spacing, pos)
            paths.extend(ToolPath(s, Kind.sparse_infill, w) for s in ordered)
    return paths, pos
