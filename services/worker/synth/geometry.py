"""Where the key's material is, as anti-aliased coverage maps and as wall segments.

Coverage maps are evaluated on a regular blade-frame grid (a "canvas": x to the right, y up,
``scale`` px per mm) from exact signed distances, so an edge sits where the truth puts it to a
small fraction of a pixel. Intersections and unions are min and max of coverages (the 0.5 level
set stays exact). Walls are the vertical faces of the key, as (x, y) segments with an outward
normal and a z range, for the renderer to project.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.worker.synth.truth import KeyTruth
from shared.schemas.blank import BlankSpec, Cut

WALL_STEP_MM = 0.08  # curve walls are split into segments this long (in x)
HOLE_FRAC = 0.13  # key-ring hole radius, of the handle's width
FLOOR_OVERLAP_MM = 0.15  # the groove's floor reaches this far under the face: no seams


@dataclass(frozen=True)
class Canvas:
    """A blade-frame raster: pixel (col j, row i) <-> x = x0 + j / scale, y = y1 - i / scale."""

    x0: float
    y1: float
    scale: float  # px per mm
    nx: int
    ny: int

    @property
    def xs(self) -> np.ndarray:
        return (self.x0 + np.arange(self.nx, dtype=np.float32) / self.scale)[None, :]

    @property
    def ys(self) -> np.ndarray:
        return (self.y1 - np.arange(self.ny, dtype=np.float32) / self.scale)[:, None]

    @property
    def to_canvas(self) -> np.ndarray:
        """(3, 3) affine: blade mm -> canvas px."""
        s = self.scale
        return np.array([[s, 0, -self.x0 * s], [0, -s, self.y1 * s], [0, 0, 1.0]])


def key_extent(blank: BlankSpec, pad: float = 1.0) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) mm enclosing the whole key plus ``pad``."""
    hw, w = blank.handle.width, blank.width
    y0 = min(0.0, w / 2 - hw / 2) - pad
    y1 = max(w, w / 2 + hw / 2) + pad
    return -blank.handle.length - pad, blank.length + pad, y0, y1


def make_canvas(blank: BlankSpec, scale: float, pad: float = 1.0) -> Canvas:
    x0, x1, y0, y1 = key_extent(blank, pad)
    return Canvas(x0, y1, scale, int(np.ceil((x1 - x0) * scale)) + 1, int(np.ceil((y1 - y0) * scale)) + 1)


def cover(d: np.ndarray, scale: float) -> np.ndarray:
    """Coverage of a pixel whose centre is ``d`` mm inside an edge (signed distance)."""
    out = np.multiply(d, np.float32(scale), dtype=np.float32)
    out += np.float32(0.5)
    return np.clip(out, 0.0, 1.0, out=out)


def handle_shape(blank: BlankSpec) -> dict:
    hl, hw, w = blank.handle.length, blank.handle.width, blank.width
    r = float(min(0.25 * min(hl, hw), max(0.3, 0.8 * (hw - w) / 2)))
    hole_r = HOLE_FRAC * hw
    return {
        "cx": -hl / 2, "cy": w / 2, "hx": hl / 2, "hy": hw / 2, "r": r,
        "hole": (-hl + max(hole_r * 1.8, 0.2 * hl), w / 2, hole_r),
    }


def handle_sdf(blank: BlankSpec, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Signed distance (mm, positive inside) of the handle: a rounded box with a ring hole."""
    h = handle_shape(blank)
    qx = np.abs(xs - h["cx"]) - (h["hx"] - h["r"])
    qy = np.abs(ys - h["cy"]) - (h["hy"] - h["r"])
    out = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0) - h["r"]
    hx, hy, hr = h["hole"]
    hole = np.hypot(xs - hx, ys - hy) - hr
    return np.minimum(-out, hole)


def _curve_sdf(fn, xs: np.ndarray, ys: np.ndarray, below: bool) -> np.ndarray:
    """Approximate signed distance to y = fn(x): vertical gap over sqrt(1 + slope^2)."""
    x = xs.ravel().astype(float)
    y = fn(x)
    slope = np.gradient(y, x) if len(x) > 1 else np.zeros_like(y)
    norm = np.sqrt(1 + slope**2).astype(np.float32)[None, :]
    yv = y.astype(np.float32)[None, :]
    return ((yv - ys) if below else (ys - yv)) / norm


def _cols(cv: Canvas, x0: float, x1: float) -> slice:
    """The canvas columns covering x0..x1 mm."""
    j0 = int(np.clip(np.floor((x0 - cv.x0) * cv.scale), 0, cv.nx))
    j1 = int(np.clip(np.ceil((x1 - cv.x0) * cv.scale) + 1, 0, cv.nx))
    return slice(j0, j1)


def coverages(truth: KeyTruth, cv: Canvas, layers: tuple[str, ...] = ("face", "body", "floor")) -> dict[str, np.ndarray]:
    """(ny, nx) float32 coverages of the wanted ``layers``: ``face`` (material at z = thickness),
    ``body`` (material at z = 0: the silhouette that casts the shadow), ``floor`` (the groove's
    floor at z = rib, track only, reaching a little under the face so no seam shows)."""
    b = truth.blank
    s = cv.scale
    xs, ys = cv.xs, cv.ys
    solid = np.zeros((cv.ny, cv.nx), np.float32)
    hc = _cols(cv, -b.handle.length - 1, 0.5)
    solid[:, hc] = cover(handle_sdf(b, xs[:, hc], ys), s)
    bc = _cols(cv, -1.0, b.length + 1.0)
    bx = xs[:, bc]
    blade = np.minimum(np.minimum(cover(b.length - bx, s), cover(bx + 1.0, s)),
                       np.minimum(cover(ys, s), cover(b.width - ys, s)))
    if b.cut is not Cut.track:
        blade = np.minimum(blade, cover(_curve_sdf(truth.curves["upper"].fn, bx, ys, True), s))
        if b.cut is Cut.double_edge:
            blade = np.minimum(blade, cover(_curve_sdf(truth.curves["lower"].fn, bx, ys, False), s))
    np.maximum(solid[:, bc], blade, out=solid[:, bc])
    out = {}
    if b.cut is not Cut.track:
        return {k: solid for k in layers if k != "floor"}
    lo, up = truth.curves["lower"].fn, truth.curves["upper"].fn
    d_lo, d_up = _curve_sdf(lo, bx, ys, False), _curve_sdf(up, bx, ys, True)
    groove = np.minimum(np.minimum(cover(d_lo, s), cover(d_up, s)), np.minimum(cover(bx, s), cover(b.length + 1.0 - bx, s)))
    if "face" in layers:
        face = solid.copy()
        np.minimum(face[:, bc], 1 - groove, out=face[:, bc])
        out["face"] = face
    if "body" in layers:
        body = solid
        if b.division is not None:
            body = solid.copy()
            through = np.minimum(groove, cover(bx - b.division, s))
            np.minimum(body[:, bc], 1 - through, out=body[:, bc])
        out["body"] = body
    if "floor" in layers:
        floor = np.zeros_like(solid)
        f = np.minimum(cover(d_lo + FLOOR_OVERLAP_MM, s), cover(d_up + FLOOR_OVERLAP_MM, s))
        f = np.minimum(f, np.minimum(cover(bx + FLOOR_OVERLAP_MM, s), cover(b.length - bx, s)))
        if b.division is not None:
            f = np.minimum(f, cover(b.division - bx, s))
        floor[:, bc] = f
        out["floor"] = floor
    return out


@dataclass(frozen=True)
class Walls:
    """Vertical faces: segment ends ``a``, ``b`` (n, 2) mm, outward normals (n, 2), z ranges (n, 2)."""

    a: np.ndarray
    b: np.ndarray
    normal: np.ndarray
    z: np.ndarray
    part: np.ndarray  # (n,) int: BLADE, GROOVE (drawn after the floor, before the face), HANDLE


BLADE, GROOVE, HANDLE = 0, 1, 2


def _polyline_walls(pts: np.ndarray, z0: float, z1: float, material_left: bool, part: int) -> list:
    a, b = pts[:-1], pts[1:]
    d = b - a
    n = np.column_stack([d[:, 1], -d[:, 0]])  # right-hand normal of the direction of travel
    if material_left is False:
        n = -n
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    z = np.tile([z0, z1], (len(a), 1))
    return [a, b, n, z, np.full(len(a), part)]


def walls(truth: KeyTruth) -> Walls:
    """Every vertical face of the key, outward normals pointing into empty space."""
    b = truth.blank
    t, w, length = b.thickness, b.width, b.length
    parts = []
    xs = np.append(np.arange(0.0, length, WALL_STEP_MM), length)
    # handle outline: sample the rounded box and walk it counter-clockwise (material on the left)
    h = handle_shape(b)
    ang = np.linspace(0, 2 * np.pi, 161)
    cx, cy, hx, hy, r = h["cx"], h["cy"], h["hx"], h["hy"], h["r"]
    pts = []
    for (sx, sy, a0) in ((1, 1, 0.0), (-1, 1, np.pi / 2), (-1, -1, np.pi), (1, -1, 1.5 * np.pi)):
        th = np.linspace(a0, a0 + np.pi / 2, 12)
        pts.append(np.column_stack([cx + sx * (hx - r) + r * np.cos(th), cy + sy * (hy - r) + r * np.sin(th)]))
    loop = np.vstack(pts + [pts[0][:1]])
    # counter-clockwise in (x, y): the material is on the left, so the outward normal is on the right
    parts.append(_polyline_walls(loop, 0.0, t, material_left=True, part=HANDLE))
    hx_, hy_, hr = h["hole"]
    hole = np.column_stack([hx_ + hr * np.cos(ang), hy_ + hr * np.sin(ang)])[::-1]  # clockwise
    parts.append(_polyline_walls(hole, 0.0, t, material_left=True, part=HANDLE))
    # blade: lower edge (left to right, material on the left = above), tip, upper edge (right to left)
    if b.cut is Cut.double_edge:
        lower = np.column_stack([xs, truth.curves["lower"].fn(xs)])
    else:
        lower = np.column_stack([xs, np.zeros_like(xs)])
    if b.cut in (Cut.edge, Cut.double_edge):
        upper = np.column_stack([xs, truth.curves["upper"].fn(xs)])
    else:
        upper = np.column_stack([xs, np.full_like(xs, w)])
    parts.append(_polyline_walls(lower, 0.0, t, material_left=True, part=BLADE))
    parts.append(_polyline_walls(upper[::-1], 0.0, t, material_left=True, part=BLADE))
    if b.cut is Cut.track:
        lo = truth.curves["lower"].fn(xs)
        up = truth.curves["upper"].fn(xs)
        div = b.division if b.division is not None else np.inf
        for ys_, left in ((lo, False), (up, True)):
            seg = np.column_stack([xs, ys_])
            rib = np.where(xs[:-1] >= div, 0.0, b.rib_thickness)
            p = _polyline_walls(seg, 0.0, t, material_left=left, part=GROOVE)
            p[3] = np.column_stack([rib, np.full(len(rib), t)])
            parts.append(p)
        # tip: below the groove, the floor's end, above the groove
        lo_e, up_e = float(lo[-1]), float(up[-1])
        tip_floor = 0.0 if b.division is not None else b.rib_thickness
        for y0_, y1_, z1 in ((0.0, lo_e, t), (lo_e, up_e, tip_floor), (up_e, w, t)):
            if z1 > 0:
                parts.append(_polyline_walls(np.array([[length, y0_], [length, y1_]]), 0.0, z1, True, BLADE))
        # the groove's end at the shoulder, and the step down at the division line
        parts.append(_polyline_walls(np.array([[0.0, float(lo[0])], [0.0, float(up[0])]]), b.rib_thickness, t, True, GROOVE))
        if b.division is not None:
            yl, yu = float(truth.curves["lower"].fn(np.array([b.division]))[0]), float(truth.curves["upper"].fn(np.array([b.division]))[0])
            parts.append(_polyline_walls(np.array([[b.division, yl], [b.division, yu]]), 0.0, b.rib_thickness, True, GROOVE))
    else:
        parts.append(_polyline_walls(np.array([[length, float(lower[-1, 1])], [length, float(upper[-1, 1])]]), 0.0, t, True, BLADE))
    a, bb, n, z, part = (np.concatenate([p[i] for p in parts]) for i in range(5))
    return Walls(a, bb, n, z, part.astype(int))
