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
    """The mesh's cross-section at each height (mm) as a (possibly empty) MultiPolygon."""
    heights = np.asarray(heights, dtype=float)
    paths = mesh.section_multiplane(plane_origin=[0, 0, 0], plane_normal=[0, 0, 1], heights=heights)
    out: list[MultiPolygon] = []
    for path in paths:
        if path is None:
            out.append(MultiPolygon())
            continue
        to3d = path.metadata.get("to_3D", np.eye(4)) if hasattr(path, "metadata") else np.eye(4)
        polys = []
        for poly in path.polygons_full:
            if poly is None or poly.is_empty:
                continue
            if not np.allclose(to3d[:2, :2], np.eye(2)) or not np.allclose(to3d[:2, 3], 0):
                poly = shapely.affinity.affine_transform(
                    poly, [to3d[0, 0], to3d[0, 1], to3d[1, 0], to3d[1, 1], to3d[0, 3], to3d[1, 3]]
                )
            polys.append(poly)
        out.append(_clean(polys))
    return out


def _clean(polys: list[Polygon]) -> MultiPolygon:
    if not polys:
        return MultiPolygon()
    geom = shapely.make_valid(shapely.union_all(polys))
    parts = [g for g in getattr(geom, "geoms", [geom]) if isinstance(g, Polygon)]
    parts = [p for p in parts if p.area >= MIN_ISLAND_AREA_MM2]
    return MultiPolygon(parts)
