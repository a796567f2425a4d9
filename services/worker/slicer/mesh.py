"""The part before slicing: load and validate an STL, lay its largest planar face down, place it.

Orientation is the paper's finding: a key printed on the face of largest area (its flat side)
prints fastest and strongest. All lengths in mm.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import trimesh

from shared.errors import UserError

NORMAL_DECIMALS = 3  # normals equal to 1e-3 count as the same plane orientation
OFFSET_TOL_MM = 0.01  # planes closer than this count as one plane


@dataclass(frozen=True)
class LoadedMesh:
    mesh: trimesh.Trimesh
    warnings: tuple[str, ...]


def load_stl_bytes(data: bytes, name: str = "model.stl") -> LoadedMesh:
    """Parse and validate an STL (binary or ASCII): a non-empty, watertight solid.

    A mesh with small defects (duplicate or degenerate faces, holes trimesh can fill,
    inconsistent winding) is repaired with a warning; one that stays open is refused.
    """
    if not data:
        raise UserError(f"{name}: the file is empty")
    head = data[:512].lstrip().lower()
    is_ascii = head.startswith(b"solid") and b"facet" in data[:4096].lower()
    if not is_ascii:
        if len(data) < 84:
            raise UserError(f"{name}: not an STL file (too short for a binary STL)")
        n = int.from_bytes(data[80:84], "little")
        if 84 + 50 * n != len(data):
            raise UserError(f"{name}: not an STL file (binary size does not match its triangle count)")
        if n == 0:
            raise UserError(f"{name}: the STL has no triangles")
    try:
        mesh = trimesh.load(io.BytesIO(data), file_type="stl", force="mesh", process=True)
    except Exception as e:  # trimesh raises many types on garbage
        raise UserError(f"{name}: not a readable STL ({type(e).__name__})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise UserError(f"{name}: the STL has no triangles")
    if not np.all(np.isfinite(mesh.vertices)):
        raise UserError(f"{name}: the STL has non-finite vertex coordinates")
    return LoadedMesh(*validate_mesh(mesh, name))


def validate_mesh(mesh: trimesh.Trimesh, name: str = "mesh") -> tuple[trimesh.Trimesh, tuple[str, ...]]:
    """The mesh repaired into a watertight solid, and what was repaired; UserError if it cannot be."""
    warnings: list[str] = []
    if len(mesh.faces) == 0:
        raise UserError(f"{name}: the mesh has no triangles")
    if float(np.ptp(mesh.vertices, axis=0).min()) <= 1e-6:
        raise UserError(f"{name}: the mesh is flat (no volume)")
    f = mesh.faces
    collapsed = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    if np.any(collapsed):  # a face with a repeated vertex covers nothing and bounds nothing
        mesh = mesh.copy()
        mesh.update_faces(~collapsed)
    if not mesh.is_watertight and is_closed_surface(mesh):
        # e.g. a float32 STL where two nearly coincident vertices became one: an edge with four
        # faces. Every edge is still matched by its reverse, so sections are closed: slice as is.
        warnings.append(f"{name}: the mesh has non-manifold edges but is closed; sliced as is")
    elif not mesh.is_watertight or not mesh.is_winding_consistent:
        mesh = mesh.copy()
        mesh.update_faces(mesh.nondegenerate_faces())
        mesh.update_faces(mesh.unique_faces())
        mesh.remove_unreferenced_vertices()
        mesh.merge_vertices()
        trimesh.repair.fill_holes(mesh)
        trimesh.repair.fix_winding(mesh)
        if not mesh.is_watertight:
            raise UserError(
                f"{name}: the mesh is not watertight and could not be repaired "
                f"({len(mesh.faces)} faces, open edges remain)"
            )
        warnings.append(f"{name}: the mesh was not watertight; repaired (holes filled, winding fixed)")
    if mesh.volume < 0:
        mesh = mesh.copy()
        mesh.invert()
        warnings.append(f"{name}: the mesh was inside out; normals flipped")
    if mesh.volume <= 1e-6:
        raise UserError(f"{name}: the mesh encloses no volume")
    return mesh, tuple(warnings)


def is_closed_surface(mesh: trimesh.Trimesh) -> bool:
    """Every directed edge a→b is matched by as many b→a: no boundary, consistent winding."""
    e = mesh.edges  # (3m, 2) directed
    sign = np.where(e[:, 0] < e[:, 1], 1, -1)
    _, inverse = np.unique(np.sort(e, axis=1), axis=0, return_inverse=True)
    return bool(np.all(np.bincount(inverse.ravel(), weights=sign) == 0))


def largest_face_normal(mesh: trimesh.Trimesh) -> np.ndarray:
    """(3,) unit normal of the planar region of largest area (coplanar faces grouped).

    Faces are grouped by (rounded normal, plane offset); ties go to the lowest plane along it.
    """
    normals = np.round(mesh.face_normals, NORMAL_DECIMALS)
    offsets = np.round(np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles[:, 0]) / OFFSET_TOL_MM)
    keys = np.column_stack([normals, offsets])
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    area = np.bincount(inverse.ravel(), weights=mesh.area_faces, minlength=len(uniq))
    best = int(np.argmax(area))
    members = inverse.ravel() == best
    n = np.average(mesh.face_normals[members], axis=0, weights=mesh.area_faces[members])
    return n / np.linalg.norm(n)


def _rotation_to(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking unit vector a onto unit vector b."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1 + 1e-12:  # opposite: half a turn about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def orientation_transform(mesh: trimesh.Trimesh) -> np.ndarray:
    """(4, 4) rigid transform: largest planar face onto z = 0 facing down, footprint's long axis on X.

    The in-plane turn makes the result independent of how the STL was posed: the footprint's
    minimum-area rectangle gets its long side along +X (keys lie along X, as in the blade frame).
    Translation puts the bounding box's minimum corner at the origin.
    """
    rot = _rotation_to(largest_face_normal(mesh), np.array([0.0, 0.0, -1.0]))
    pts = mesh.vertices @ rot.T
    angle = _long_axis_angle(pts[:, :2])
    ca, sa = np.cos(-angle), np.sin(-angle)
    rz = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1.0]])
    rot = rz @ rot
    pts = mesh.vertices @ rot.T
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = -pts.min(axis=0)
    return m


def _long_axis_angle(xy: np.ndarray) -> float:
    """Angle (rad) of the long side of the minimum-area rectangle around points xy (n, 2)."""
    from scipy.spatial import ConvexHull

    try:
        hull = xy[ConvexHull(xy).vertices]
    except Exception:  # degenerate footprint: fall back to principal axis
        hull = xy
    edges = np.roll(hull, -1, axis=0) - hull
    angles = np.unique(np.round(np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2), 9))
    c, s = np.cos(angles), np.sin(angles)
    # rotate hull by -angle for each candidate: (k, n)
    u = hull[:, 0][None] * c[:, None] + hull[:, 1][None] * s[:, None]
    v = -hull[:, 0][None] * s[:, None] + hull[:, 1][None] * c[:, None]
    w, h = np.ptp(u, axis=1), np.ptp(v, axis=1)
    k = int(np.argmin(w * h + 1e-9 * np.arange(len(angles))))
    angle = float(angles[k])
    if h[k] > w[k] + 1e-9:
        angle += np.pi / 2
    return angle


def orient_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """A copy laid on its largest planar face, min corner at the origin."""
    out = mesh.copy()
    out.apply_transform(orientation_transform(mesh))
    return out


def place_on_bed(
    oriented: trimesh.Trimesh,
    bed_xy: tuple[float, float],
    max_z: float,
    position: tuple[float, float] | None = None,
    margin: float = 0.0,
) -> trimesh.Trimesh:
    """A copy with its bounding box centred on ``position`` (default: the bed's centre), z min 0.

    Raises UserError when the part (plus ``margin`` mm around it, e.g. a skirt) leaves the bed.
    """
    lo, hi = oriented.bounds
    size = hi - lo
    cx, cy = position if position is not None else (bed_xy[0] / 2.0, bed_xy[1] / 2.0)
    if size[0] + 2 * margin > bed_xy[0] or size[1] + 2 * margin > bed_xy[1] or size[2] > max_z:
        raise UserError(
            f"the part ({size[0]:.1f} x {size[1]:.1f} x {size[2]:.1f} mm) does not fit the build "
            f"volume ({bed_xy[0]:g} x {bed_xy[1]:g} x {max_z:g} mm)"
        )
    shift = np.array([cx - (lo[0] + hi[0]) / 2, cy - (lo[1] + hi[1]) / 2, -lo[2]])
    new_lo, new_hi = lo + shift, hi + shift
    if (
        new_lo[0] - margin < 0
        or new_lo[1] - margin < 0
        or new_hi[0] + margin > bed_xy[0]
        or new_hi[1] + margin > bed_xy[1]
    ):
        raise UserError(
            f"the part placed at ({cx:g}, {cy:g}) leaves the {bed_xy[0]:g} x {bed_xy[1]:g} mm bed"
        )
    out = oriented.copy()
    out.apply_translation(shift)
    return out
