"""The point cloud: the key's cross-sections at every refined x (the paper's eqs 10a–10l).

A section is a polygon in the (y, z) plane at one x. Without a profile the blade's section is the
rectangle [0, w] x [0, t] and the cut removes, at each x:
- ``track``, part 1 (x < division, or everywhere without one): [lower, upper] x [t_r, t], leaving
  the U-shaped section of edges A–H (eqs 10a–10h: A y=0; B z=t up to the lower curve; C y=lower
  and E y=upper from t_r to t; D z=t_r between the curves; F z=t beyond the upper curve; G y=w;
  H z=0);
- ``track``, part 2 (x >= division): [lower, upper] x [0, t], leaving two rectangles (edges I–L:
  I y=lower and K y=upper through the whole thickness, with their tops and bottoms);
- ``edge``: (upper, w] through the thickness, leaving [0, upper] x [0, t];
- ``double_edge``: also [0, lower), leaving [lower, upper] x [0, t].
With a ``profile`` the blade's section is that polygon instead, and each section is the profile
minus (or intersected with) the same cut region, so the cloud follows the warding grooves.
Curves that reach a blade edge simply open the section there (no edge of zero width is sampled).

Each section's boundary is sampled at equal intervals no longer than ``spacing`` mm (the paper's
"equal interval points"), corners included. The handle is a cuboid: its rectangular sections are
sampled the same way every ``handle_pitch`` mm from x = -handle.length to x = 0.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from services.worker.reconstruct.curves import RefinedCurves
from shared.errors import UserError
from shared.schemas.blank import BlankSpec, Cut

DEFAULT_POINT_SPACING_MM = 0.1
DEFAULT_HANDLE_PITCH_MM = 0.5
CUT_REACH_MM = 1.0  # mm: how far cut regions reach past the blade, so no cut face is flush with one


class InvalidProfile(UserError):
    pass


def blade_section(blank: BlankSpec) -> Polygon:
    """The uncut blade's cross-section in (y, z) mm: the profile, or the w x t rectangle; CCW.

    A profile that is not a simple polygon (its edges cross) has no inside to extrude: refused.
    """
    if blank.profile:
        poly = Polygon(blank.profile)
        if not poly.is_valid or poly.area <= 0:
            reason = "zero area" if poly.is_valid else shapely.is_valid_reason(poly)
            raise InvalidProfile(f"blank {blank.name!r}: the profile is not a simple polygon ({reason})")
    else:
        poly = shapely.box(0.0, 0.0, blank.width, blank.thickness)
    return orient(poly, 1.0)


def grid_with_division(curves: RefinedCurves, blank: BlankSpec) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The refined grid with x = division inserted when it falls between grid points."""
    x, u, lo = curves.x, curves.upper, curves.lower
    d = blank.division
    if d is None or np.any(np.isclose(x, d, rtol=0, atol=1e-9)):
        return x, u, lo
    k = int(np.searchsorted(x, d))
    xi = np.insert(x, k, d)
    ui = None if u is None else np.insert(u, k, np.interp(d, x, u))
    li = None if lo is None else np.insert(lo, k, np.interp(d, x, lo))
    return xi, ui, li


def section_regions(blank: BlankSpec, x: np.ndarray, upper: np.ndarray | None,
                    lower: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Shapely polygons (k,) of the sections and their x (k,) mm.

    At x = division both the part-1 and the part-2 section are given: the step between them is
    a face of the key, and both outlines lie on it.
    """
    base = blade_section(blank)
    t = blank.thickness
    lo_z, hi_z = -CUT_REACH_MM, t + CUT_REACH_MM
    if blank.cut is Cut.edge:
        keep = shapely.box(-CUT_REACH_MM, lo_z, upper, hi_z)
        return shapely.intersection(base, keep), x
    if blank.cut is Cut.double_edge:
        keep = shapely.box(lower, lo_z, upper, hi_z)
        return shapely.intersection(base, keep), x
    d = blank.division
    part2 = np.zeros(len(x), bool) if d is None else x >= d - 1e-9
    groove_floor = np.where(part2, lo_z, blank.rib_thickness)
    regions = shapely.difference(base, shapely.box(lower, groove_floor, upper, hi_z))
    xs = x
    if d is not None:
        at_d = np.flatnonzero(np.isclose(x, d, rtol=0, atol=1e-9))
        extra = shapely.difference(
            base, shapely.box(lower[at_d], blank.rib_thickness, upper[at_d], hi_z)
        )
        regions = np.concatenate([regions, extra])
        xs = np.concatenate([x, x[at_d]])
    return regions, xs


def sample_boundaries(regions: np.ndarray, xs: np.ndarray, spacing: float) -> np.ndarray:
    """Points (n, 3) float32 mm at equal intervals <= spacing along every ring of every section."""
    rings, owner = shapely.get_parts(shapely.boundary(regions), return_index=True)
    if len(rings) == 0:
        return np.empty((0, 3), np.float32)
    yz, ring = shapely.get_coordinates(shapely.segmentize(rings, spacing), return_index=True)
    # each ring's coordinates are contiguous and its closing point repeats its first: drop it
    keep = np.empty(len(ring), bool)
    np.not_equal(ring[1:], ring[:-1], out=keep[:-1])
    keep[-1] = True
    np.logical_not(keep, out=keep)
    yz, ring = yz[keep], ring[keep]
    out = np.empty((len(yz), 3), np.float32)
    out[:, 0] = xs[owner][ring]
    out[:, 1:] = yz
    return out


def handle_points(blank: BlankSpec, spacing: float, pitch: float) -> np.ndarray:
    """The handle cuboid's rectangular sections, every ``pitch`` mm over [-length, 0]: (n, 3) mm."""
    hl, hw, w, t = blank.handle.length, blank.handle.width, blank.width, blank.thickness
    y0 = (w - hw) / 2
    rect = shapely.segmentize(shapely.box(y0, 0.0, y0 + hw, t).exterior, spacing)
    yz = shapely.get_coordinates(rect)[:-1]
    n = max(int(np.ceil(hl / pitch - 1e-9)), 1)
    hx = np.linspace(-hl, 0.0, n + 1)
    out = np.empty((len(hx) * len(yz), 3), np.float32)
    out[:, 0] = np.repeat(hx, len(yz))
    out[:, 1:] = np.tile(yz, (len(hx), 1))
    return out


def blade_points(blank: BlankSpec, curves: RefinedCurves,
                 spacing: float = DEFAULT_POINT_SPACING_MM) -> np.ndarray:
    """The blade's sections at every refined x (and at the division): (n, 3) float32 mm."""
    x, u, lo = grid_with_division(curves, blank)
    regions, xs = section_regions(blank, x, u, lo)
    return sample_boundaries(regions, xs, spacing)


def point_cloud(blank: BlankSpec, curves: RefinedCurves,
                spacing: float = DEFAULT_POINT_SPACING_MM,
                handle_pitch: float = DEFAULT_HANDLE_PITCH_MM) -> np.ndarray:
    """The key's point cloud (n, 3) float32 mm: blade sections at every refined x, then the handle.

    float32 (what points.ply stores) keeps 1e-5 mm over a key's size at half the memory traffic.
    """
    return np.concatenate([blade_points(blank, curves, spacing), handle_points(blank, spacing, handle_pitch)])


def ply_bytes(points: np.ndarray) -> bytes:
    """A binary little-endian PLY of vertices (n, 3) as float32."""
    pts = np.ascontiguousarray(points, dtype="<f4")
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment keyprint point cloud, mm, blade frame\n"
        f"element vertex {len(pts)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    return header.encode("ascii") + pts.tobytes()
