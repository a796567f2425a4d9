"""The key as a watertight, manifold triangle mesh, and its volume by integration.

The mesh is built by exact CSG (manifold3d) from the same pieces the sections describe: the
blade's cross-section (profile or w x t rectangle) extruded along x over [0, length]; for an edge
cut intersected with the region under the upper curve (and above the lower one), for a track with
the groove between the curves removed from t_r up (and through the whole thickness beyond the
division); then the handle cuboid is added. The curves are polylines through the refined points,
so every section of the point cloud lies on the mesh (up to float rounding).

``analytic_volume`` integrates the sections' area along x without the mesh: each section's area is
exact (the boundary integral -∮ z dy of the blade section, clipped at the curves), and between grid
points the curves are linear, so Simpson's rule is exact except on the few segments where a curve
crosses a profile vertex (a relative error below 1e-6).
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as mf
import numpy as np
import shapely
from shapely.geometry import Polygon

from services.worker.reconstruct.curves import RefinedCurves
from services.worker.reconstruct.sections import CUT_REACH_MM, blade_section, grid_with_division
from shared.schemas.blank import BlankSpec, Cut

# (y, z, x) → (x, y, z): a rotation (det +1) turning an extrusion along z into one along x
_ALONG_X = [[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]


@dataclass(frozen=True)
class KeyMesh:
    vertices: np.ndarray  # (n, 3) float64 mm
    faces: np.ndarray  # (m, 3) int

    def trimesh(self):
        """As a ``trimesh.Trimesh`` (imported here: trimesh takes a second to import)."""
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def _cross_section(poly: Polygon) -> mf.CrossSection:
    rings = [np.asarray(poly.exterior.coords)[:-1]]
    rings += [np.asarray(r.coords)[:-1] for r in poly.interiors]
    return mf.CrossSection(rings, mf.FillRule.EvenOdd)


COLLINEAR_TOL_MM = 1e-9


def polyline_corners(x: np.ndarray, y: np.ndarray, tol: float = COLLINEAR_TOL_MM) -> np.ndarray:
    """Mask (n,) of the vertices of the polyline (x, y) that are not on the line through their
    neighbours (within tol mm): the ends and the bends.

    Refined clicks are piecewise linear between the clicked x, so most of the 0.02 mm grid lies on
    straight runs; dropping those vertices leaves the same polyline (every section still lies on
    the mesh) with a few dozen vertices instead of thousands, which makes the CSG ~10x faster.
    """
    keep = np.ones(len(x), bool)
    if len(x) > 2:
        ax, ay = x[2:] - x[:-2], y[2:] - y[:-2]
        bx, by = x[1:-1] - x[:-2], y[1:-1] - y[:-2]
        dist = np.abs(ax * by - ay * bx) / np.hypot(ax, ay)
        keep[1:-1] = dist > tol
    return keep


def _curve(x: np.ndarray, y: np.ndarray, keep_x: float | None = None) -> np.ndarray:
    keep = polyline_corners(x, y)
    if keep_x is not None:
        keep |= x == keep_x
    return np.column_stack([x[keep], y[keep]])


def _band(x: np.ndarray, lower: np.ndarray, upper: np.ndarray, x_start: float,
          keep_x: float | None = None) -> mf.CrossSection:
    """The (x, y) region between two curves on grid x, held constant past the tip by CUT_REACH_MM.

    ``keep_x`` keeps that grid vertex even on a straight run: two bands that meet there (the
    track's groove and its through-cut beyond the division) then share the vertex exactly, where
    a point merely near a segment would leave CSG slivers of 1e-9 mm that the STL's float32
    coordinates collapse into non-manifold edges.
    """
    xl = np.concatenate([[x_start], x, [x[-1] + CUT_REACH_MM]])
    lo = np.concatenate([[lower[0]], lower, [lower[-1]]])
    up = np.concatenate([[upper[0]], upper, [upper[-1]]])
    ring = np.concatenate([_curve(xl, lo, keep_x), _curve(xl, up, keep_x)[::-1]])
    return mf.CrossSection([ring], mf.FillRule.Positive)


def _slab(region: mf.CrossSection, z0: float, z1: float) -> mf.Manifold:
    return region.extrude(z1 - z0).translate([0.0, 0.0, z0])


def build_key(blank: BlankSpec, curves: RefinedCurves) -> mf.Manifold:
    """The whole key (blade + handle) as a manifold solid, mm, blade frame."""
    x, u, lo = grid_with_division(curves, blank)
    t, w = blank.thickness, blank.width
    blade = _cross_section(blade_section(blank)).extrude(blank.length).transform(_ALONG_X)
    if blank.cut is Cut.edge:
        floor = np.full_like(u, -CUT_REACH_MM)
        blade = blade ^ _slab(_band(x, floor, u, -CUT_REACH_MM), -CUT_REACH_MM, t + CUT_REACH_MM)
    elif blank.cut is Cut.double_edge:
        blade = blade ^ _slab(_band(x, lo, u, -CUT_REACH_MM), -CUT_REACH_MM, t + CUT_REACH_MM)
    else:
        k = None
        if blank.division is not None:
            k = int(np.flatnonzero(np.isclose(x, blank.division, rtol=0, atol=1e-9))[0])
        groove = _band(x, lo, u, -CUT_REACH_MM, None if k is None else x[k])
        blade = blade - _slab(groove, blank.rib_thickness, t + CUT_REACH_MM)
        if k is not None:
            blade = blade - _slab(_band(x[k:], lo[k:], u[k:], x[k]), -CUT_REACH_MM, t + CUT_REACH_MM)
    hl, hw = blank.handle.length, blank.handle.width
    handle = mf.Manifold.cube([hl, hw, t]).translate([-hl, (w - hw) / 2, 0.0])
    return blade + handle


def _as_stored(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mesh a reader of the binary STL sees: float32 vertices merged where they coincide."""
    q = vertices.astype("<f4")
    uniq, inverse = np.unique(q, axis=0, return_inverse=True)
    return uniq.astype(float), inverse.reshape(-1)[faces]


def _closed_two_manifold(faces: np.ndarray, n_vertices: int) -> bool:
    if len(faces) == 0 or np.any((faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2])
                                 | (faces[:, 0] == faces[:, 2])):
        return False
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).astype(np.int64)
    keys = e.min(axis=1) * np.int64(n_vertices) + e.max(axis=1)
    return bool(np.all(np.unique(keys, return_counts=True)[1] == 2))


def key_mesh(blank: BlankSpec, curves: RefinedCurves) -> KeyMesh:
    """The key's triangle mesh (float64 vertices, shared between faces: watertight as built).

    Checked as the STL will store it (float32): a CSG sliver that those coordinates would collapse
    into degenerate triangles and edges shared by four faces is a bug to fix where the pieces are
    built (see ``_band``'s ``keep_x``), not a file to hand to a slicer.
    """
    solid = build_key(blank, curves)
    if solid.status() != mf.Error.NoError:  # pragma: no cover - manifold3d guarantees this
        raise RuntimeError(f"manifold3d failed to build the key: {solid.status()}")
    m = solid.to_mesh64()
    v = np.asarray(m.vert_properties, float)[:, :3]
    f = np.asarray(m.tri_verts, np.int64)
    sv, sf = _as_stored(v, f)
    if not _closed_two_manifold(sf, len(sv)):
        raise RuntimeError(f"the {blank.name} key's mesh is not watertight in float32 STL coordinates")
    return KeyMesh(v, f)


def stl_bytes(mesh: KeyMesh) -> bytes:
    """Binary STL (mm) with per-face normals."""
    tri = mesh.vertices[mesh.faces].astype("<f4")  # (m, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
    rec = np.zeros(len(tri), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["n"], rec["v"] = n, tri
    header = b"keyprint key, mm, blade frame".ljust(80, b" ")
    return header + np.uint32(len(tri)).tobytes() + rec.tobytes()


# --- the volume by integration -------------------------------------------------------------


def _rings(geom) -> list[np.ndarray]:
    """Oriented rings (exterior CCW, holes CW) of a (multi)polygon in (y, z)."""
    out = []
    for poly in shapely.get_parts(shapely.orient_polygons(geom)):
        if poly.geom_type != "Polygon" or poly.is_empty:
            continue
        out.append(np.asarray(poly.exterior.coords))
        out += [np.asarray(r.coords) for r in poly.interiors]
    return out


class AreaBelow:
    """F(c) = area of a polygon's part with y <= c (mm²), vectorised over c.

    From Green's theorem, area = -∮ z dy; the clipped region's extra boundary lies on y = c, where
    dy = 0, so F(c) is the same integral over the polygon's edges restricted to y <= c: exact.
    """

    def __init__(self, geom) -> None:
        rings = _rings(geom)
        if rings:
            segs = np.concatenate([np.stack([r[:-1], r[1:]], axis=1) for r in rings])
        else:
            segs = np.zeros((0, 2, 2))
        (y1, z1), (y2, z2) = segs[:, 0].T, segs[:, 1].T
        keep = y1 != y2  # edges along z have dy = 0
        y1, z1, y2, z2 = y1[keep], z1[keep], y2[keep], z2[keep]
        self.sign = np.sign(y2 - y1)
        self.a = np.minimum(y1, y2)
        self.b = np.maximum(y1, y2)
        self.slope = (z2 - z1) / (y2 - y1)
        self.z_at_a = np.where(y1 < y2, z1, z2)

    def __call__(self, c: np.ndarray) -> np.ndarray:
        c = np.asarray(c, float)[..., None]
        m = np.clip(c, self.a, self.b) - self.a  # (…, edges) clipped run along y
        integral = self.z_at_a * m + 0.5 * self.slope * m * m
        return -(self.sign * integral).sum(axis=-1)


def section_areas(blank: BlankSpec, upper: np.ndarray | None, lower: np.ndarray | None,
                  part2: np.ndarray | None = None) -> np.ndarray:
    """Each section's area (n,) mm² from the curves' values there (part2: beyond the division)."""
    base = blade_section(blank)
    below = AreaBelow(base)
    if blank.cut is Cut.edge:
        return below(upper)
    if blank.cut is Cut.double_edge:
        return below(upper) - below(lower)
    hi = blank.thickness + CUT_REACH_MM
    above_rib = AreaBelow(shapely.clip_by_rect(base, -CUT_REACH_MM, blank.rib_thickness, blank.width + CUT_REACH_MM, hi))
    area = base.area - (above_rib(upper) - above_rib(lower))
    if part2 is not None and part2.any():
        area = np.where(part2, base.area - (below(upper) - below(lower)), area)
    return area


def analytic_volume(blank: BlankSpec, x: np.ndarray, upper: np.ndarray | None,
                    lower: np.ndarray | None) -> float:
    """The key's volume (mm³) from the refined curves and the blank, independent of any mesh.

    ∫ section area dx over the blade (Simpson per grid segment, the curves linear in between,
    split at the division) plus the handle cuboid.
    """
    curves = RefinedCurves(0.0, np.asarray(x, float),
                           None if upper is None else np.asarray(upper, float),
                           None if lower is None else np.asarray(lower, float))
    xg, u, lo = grid_with_division(curves, blank)
    mid = lambda v: None if v is None else 0.5 * (v[:-1] + v[1:])  # noqa: E731
    d = blank.division
    left_part2 = None if d is None else xg[:-1] >= d - 1e-9  # a segment's part is its left end's
    a0 = section_areas(blank, None if u is None else u[:-1], None if lo is None else lo[:-1], left_part2)
    am = section_areas(blank, mid(u), mid(lo), left_part2)
    a1 = section_areas(blank, None if u is None else u[1:], None if lo is None else lo[1:], left_part2)
    blade = float(np.sum(np.diff(xg) * (a0 + 4 * am + a1) / 6))
    handle = blank.handle.length * blank.handle.width * blank.thickness
    return blade + handle


def mesh_summary(mesh: KeyMesh) -> dict:
    """watertight, winding, volume (mm³), bounds (mm), triangle count: what the report states.

    Watertight as trimesh defines it (every edge shared by exactly two faces); the winding is
    consistent when no directed edge occurs twice; the volume is the divergence theorem's sum of
    signed tetrahedra, positive for outward normals. The topology is judged on the file as written
    (float32 vertices, merged where they coincide), the volume and bounds on the float64 solid.
    """
    sv, sf = _as_stored(mesh.vertices, mesh.faces)
    directed = sf[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).astype(np.int64)
    n = np.int64(len(sv))
    directed_keys = directed[:, 0] * n + directed[:, 1]
    undirected_keys = directed.min(axis=1) * n + directed.max(axis=1)
    _, counts = np.unique(undirected_keys, return_counts=True)
    v, f = mesh.vertices, mesh.faces
    tri = v[f]
    volume = float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)
    return {
        "watertight": bool(len(f) > 0 and np.all(counts == 2)),
        "winding_consistent": bool(len(np.unique(directed_keys)) == len(directed_keys)),
        "volume_mm3": volume,
        "bounds": np.round(np.stack([v.min(axis=0), v.max(axis=0)]), 6).tolist(),
        "triangles": int(len(f)),
    }
