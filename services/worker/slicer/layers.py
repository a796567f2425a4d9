"""Layer heights and the part's cross-section at each layer, as shapely polygons (mm).

A layer is sampled at the middle of its height, as PrusaSlicer does, so a flat top face at the
layer's upper boundary never makes a degenerate section.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
import shapely.affinity
import trimesh
from shapely.geometry import MultiPolygon, Polygon

MIN_ISLAND_AREA_MM2 = 0.01
SECTION_TOLERANCE_MM = 0.005


@dataclass(frozen=True)
class LayerPlan:
    """Layer tops ``z`` (n,) and heights ``h`` (n,), mm; layer i spans [z_i - h_i, z_i]."""

    z: np.ndarray
    h: np.ndarray

    @property
    def mid(self) -> np.ndarray:
        return self.z - self.h / 2.0

    def __len__(self) -> int:
        return len(self.z)


def plan_layers(height: float, layer_height: float, first_layer_height: float) -> LayerPlan:
    """Layer tops for a part of ``height`` mm: the first layer, then even layers to the top.

    The last layer's top is the part's height rounded to the nearest layer (as slicers do), so a
    2.4 mm key at 0.2 + 0.1 mm gets 23 layers ending exactly at 2.4 mm.
    """
    if height <= first_layer_height * 0.5:
        return LayerPlan(np.array([first_layer_height]), np.array([first_layer_height]))
    rest = max(0, int(np.round((height - first_layer_height) / layer_height)))
    z = first_layer_height + layer_height * np.arange(rest + 1)
    h = np.full(len(z), layer_height)
    h[0] = first_layer_height
    return LayerPlan(np.round(z, 6), h)


def sections(mesh: trimesh.Trimesh, heights: np.ndarray) -> list[MultiPolygon]:
    """The mesh's cross-section at each height (mm) as a (possibly empty) MultiPolygon.

    Vectorised over triangles: each triangle spanning a height gives one segment; GEOS
    polygonizes the segments into faces, and a face is material when a ray from a point inside it
    crosses the section's segments an odd number of times.
    """
    heights = np.asarray(heights, dtype=float)
    tri = mesh.triangles  # (m, 3, 3)
    tz = tri[:, :, 2]
    zmin, zmax = tz.min(axis=1), tz.max(axis=1)
    order = np.argsort(zmin)
    zmin_sorted = zmin[order]
    out: list[MultiPolygon] = []
    for z in heights:
        if np.any(np.abs(tz - z) < 1e-9):
            z = z + 1e-7  # a vertex on the plane would give a degenerate segment
        cand = order[: np.searchsorted(zmin_sorted, z)]
        cand = cand[zmax[cand] > z]
        if len(cand) == 0:
            out.append(MultiPolygon())
            continue
        segs = _triangle_segments(tri[cand], z)
        out.append(_faces_to_material(segs))
    return out


def _triangle_segments(tri: np.ndarray, z: float) -> np.ndarray:
    """(k, 2, 2) xy segments where the plane at z cuts triangles (k, 3, 3) that span it."""
    a = tri
    b = np.roll(tri, -1, axis=1)  # edges v0v1, v1v2, v2v0
    cross = (a[:, :, 2] > z) != (b[:, :, 2] > z)  # exactly two edges per spanning triangle
    # interpolate from each edge's lower end, so the two triangles sharing an edge compute
    # bit-identical points and GEOS sees the segments joined
    swap = (a[:, :, 2] > b[:, :, 2])[:, :, None]
    lo, hi = np.where(swap, b, a), np.where(swap, a, b)
    dz = hi[:, :, 2] - lo[:, :, 2]
    t = np.where(cross, (z - lo[:, :, 2]) / np.where(cross, dz, 1.0), 0.0)
    pts = lo[:, :, :2] + (hi[:, :, :2] - lo[:, :, :2]) * t[:, :, None]  # (k, 3, 2)
    idx = np.argsort(~cross, axis=1, kind="stable")[:, :2]  # the two crossing edges
    rows = np.arange(len(tri))[:, None]
    return pts[rows, idx]


def _faces_to_material(segs: np.ndarray) -> MultiPolygon:
    lines = shapely.linestrings(segs)
    faces = [g for g in shapely.get_parts(shapely.polygonize(lines)) if g.area > 0]
    if not faces:
        return MultiPolygon()
    reps = np.array([[p.x, p.y] for p in shapely.point_on_surface(faces)])  # (f, 2)
    (x0, y0), (x1, y1) = segs[:, 0].T, segs[:, 1].T
    py = reps[:, 1:2]
    spans = (y0 > py) != (y1 > py)  # (f, k)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
    hits = np.count_nonzero(spans & (xc > reps[:, 0:1]), axis=1)
    return _clean([f for f, h in zip(faces, hits, strict=True) if h % 2 == 1])


def _clean(polys: list[Polygon]) -> MultiPolygon:
    if not polys:
        return MultiPolygon()
    # simplifying drops the collinear points a wall's triangulation leaves at z-dependent places,
    # so equal sections of a prismatic part come out equal (and cost fewer path points)
    geom = shapely.make_valid(shapely.union_all(polys).simplify(SECTION_TOLERANCE_MM))
    parts = [g for g in getattr(geom, "geoms", [geom]) if isinstance(g, Polygon)]
    parts = [p for p in parts if p.area >= MIN_ISLAND_AREA_MM2]
    return MultiPolygon(parts)
