"""Key-like test parts built with manifold3d: watertight, with the features a real key has.

``track_key``: a 30 × 8.6 × 2.4 mm blade with a wavy groove milled 1.2 mm deep into its face and a
24 × 21 mm handle with a ring hole. ``edge_key``: a blade with V cuts in its upper edge.
"""

from __future__ import annotations

import numpy as np
import trimesh
from manifold3d import CrossSection, Manifold


def _to_trimesh(m: Manifold) -> trimesh.Trimesh:
    mesh = m.to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts))


def _handle(thickness: float) -> Manifold:
    handle = Manifold.cube([24.0, 21.0, thickness]).translate([-24.0, 4.3 - 10.5, 0])
    hole = Manifold.cylinder(thickness + 2, 2.5, 2.5, 48).translate([-19.0, 4.3, -1])
    return handle - hole


def track_key(length: float = 30.0, width: float = 8.6, thickness: float = 2.4) -> trimesh.Trimesh:
    blade = Manifold.cube([length, width, thickness])
    x = np.linspace(1.5, length + 1.0, 120)
    centre = width / 2 + 1.6 * np.sin(x / 3.2)
    lower = np.column_stack([x, centre - 1.0])
    upper = np.column_stack([x[::-1], centre[::-1] + 1.0])
    groove = CrossSection([np.vstack([lower, upper]).tolist()]).extrude(thickness)
    groove = groove.translate([0, 0, thickness / 2])  # milled from the face down to half depth
    key = (blade - groove) + _handle(thickness)
    return _to_trimesh(key)


def edge_key(length: float = 28.0, width: float = 8.0, thickness: float = 2.2) -> trimesh.Trimesh:
    pts = [(0.0, 0.0), (length - 3, 0.0), (length, 2.0), (length, width - 2.5)]
    cuts = np.linspace(length - 4.0, 4.0, 5)
    depths = [1.2, 2.4, 0.8, 2.0, 1.6]
    for cx, d in zip(cuts, depths, strict=True):
        pts += [(cx + 1.6, width), (cx + 0.4, width - d), (cx - 0.4, width - d), (cx - 1.6, width)]
    pts += [(0.0, width)]
    blade = CrossSection([pts]).extrude(thickness)
    return _to_trimesh(blade + _handle(thickness).translate([0, width / 2 - 4.3, 0]))
