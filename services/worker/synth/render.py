"""Render the key into the photo: soft shadow, side walls, groove floor, face; metallic shading.

Each flat layer (the face at z = thickness, the groove's floor at z = rib_thickness, the shadow
on the table at z = 0) is shaded in its own blade-frame canvas and warped into the image with
that plane's homography, so its edges land exactly where the camera puts them. The vertical
walls (the blade's thickness, seen under tilt; the groove's side wall) are projected quads,
drawn far to near. Compositing is premultiplied-alpha, in float32 BGR [0, 1], inside the key's
bounding box only.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.worker.synth import geometry as geo
from services.worker.synth.camera import Camera, apply_homography, local_scale
from services.worker.synth.truth import KeyTruth
from shared.schemas.blank import BlankSpec, Cut

MAX_CANVAS_PX = 7e6  # the face canvas is capped (its scale is about the image's scale)
CANVAS_SCALE = 0.8  # canvas px per image px at the key's nearest point: the anti-aliased edge
# ramp is then 1.25 px wide in the photo (narrower than its blur) and still centred on the true
# edge, at two thirds of the work of a full-scale canvas
SHADOW_PX_PER_MM = 5.0  # the shadow is soft: a coarse canvas is enough
METALS = {  # BGR albedo of common key metals
    "nickel": (0.70, 0.71, 0.72),
    "brass": (0.36, 0.60, 0.74),
    "steel": (0.60, 0.62, 0.64),
    "bronze": (0.33, 0.47, 0.62),
}
PLASTICS = ((0.08, 0.08, 0.09), (0.55, 0.25, 0.10), (0.10, 0.15, 0.60), (0.15, 0.45, 0.15), (0.1, 0.5, 0.85))


@dataclass(frozen=True)
class Look:
    """How this key looks and how it is lit (all drawn at random per photo)."""

    metal: np.ndarray  # (3,) BGR albedo of the blade
    head: np.ndarray  # (3,) BGR of the handle (metal, or a plastic head)
    head_is_metal: bool
    light: np.ndarray  # (3,) unit vector towards the main light, blade frame
    ambient: float
    sheen: float  # strength of the face's broad specular band
    sheen_angle: float  # radians, direction across the face
    sheen_pos: float  # mm along that direction
    sheen_width: float  # mm
    penumbra_mm: float
    shadow: float  # darkening under the key, 0..1
    groove_dark: float  # the groove's floor relative to the face
    scratches: int
    glare: float  # peak extra brightness of a specular glare spot on the face (0: none)
    glare_at: tuple[float, float]  # mm, blade frame
    glare_radius: float  # mm


def random_look(blank: BlankSpec, rng: np.random.Generator) -> Look:
    metal = np.array(METALS[rng.choice(list(METALS))], np.float32) * rng.uniform(0.85, 1.1)
    head_is_metal = bool(rng.random() < 0.6)
    head = metal * rng.uniform(0.9, 1.05) if head_is_metal else np.array(PLASTICS[rng.integers(len(PLASTICS))], np.float32)
    elev = np.radians(rng.uniform(30, 75))
    az = rng.uniform(0, 2 * np.pi)
    light = np.array([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)])
    span = blank.length + blank.handle.length
    return Look(
        metal=np.clip(metal, 0, 1).astype(np.float32),
        head=np.clip(head, 0, 1).astype(np.float32),
        head_is_metal=head_is_metal,
        light=light,
        ambient=float(rng.uniform(0.35, 0.55)),
        sheen=float(rng.uniform(0.05, 0.45)),
        sheen_angle=float(rng.uniform(0, np.pi)),
        sheen_pos=float(rng.uniform(-0.4, 0.4) * span),
        sheen_width=float(rng.uniform(0.15, 0.5) * span),
        penumbra_mm=float(rng.uniform(0.5, 2.5)),
        shadow=float(rng.uniform(0.25, 0.6)),
        groove_dark=float(rng.uniform(0.45, 0.75)),
        scratches=int(rng.integers(5, 40)),
        glare=float(rng.uniform(0.4, 1.3)) if rng.random() < 0.5 else 0.0,
        glare_at=(float(rng.uniform(-0.3 * blank.handle.length, blank.length)), float(rng.uniform(0, blank.width))),
        glare_radius=float(rng.uniform(1.0, 5.0)),
    )


def _noise(rng: np.random.Generator, shape: tuple[int, int], cells: tuple[int, int]) -> np.ndarray:
    g = rng.standard_normal((max(2, cells[0]), max(2, cells[1]))).astype(np.float32)
    return cv2.resize(g, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def _face_recesses(blank: BlankSpec) -> list[tuple[float, float]]:
    """(y0, y1) mm bands where the blank's profile lies below the face: warding grooves, bevels."""
    if not blank.profile:
        return []
    poly = np.array(blank.profile + [blank.profile[0]], float)
    ys = np.linspace(0, blank.width, 400)
    top = np.full_like(ys, -np.inf)
    for (y0, z0), (y1, z1) in zip(poly[:-1], poly[1:], strict=True):
        if abs(y1 - y0) < 1e-9:
            continue
        u = (ys - y0) / (y1 - y0)
        ok = (u >= 0) & (u <= 1)
        top[ok] = np.maximum(top[ok], z0 + u[ok] * (z1 - z0))
    low = top < blank.thickness - 0.05
    bands, start = [], None
    for y, lo in zip(ys, low, strict=True):
        if lo and start is None:
            start = y
        elif not lo and start is not None:
            bands.append((start, y))
            start = None
    if start is not None:
        bands.append((start, blank.width))
    return bands


def _premultiplied(col: np.ndarray, a: np.ndarray) -> np.ndarray:
    out = np.empty(a.shape + (4,), np.float32)
    np.multiply(col, a[..., None], out=out[..., :3])
    out[..., 3] = a
    return out


def face_canvas(truth: KeyTruth, cv: geo.Canvas, cov: dict, look: Look, rng: np.random.Generator) -> np.ndarray:
    """(ny, nx, 4) float32, premultiplied BGR + alpha of the face (z = thickness)."""
    b = truth.blank
    xs, ys = cv.xs, cv.ys
    shape = (cv.ny, cv.nx)
    ca, sa = np.cos(look.sheen_angle), np.sin(look.sheen_angle)
    band = (xs * np.float32(ca) - np.float32(look.sheen_pos)) + ys * np.float32(sa)
    band *= np.float32(1 / look.sheen_width)
    np.square(band, out=band)
    np.negative(band, out=band)
    np.exp(band, out=band)
    lum = band
    lum *= np.float32(look.sheen)
    lum += np.float32(look.ambient + 0.6 * look.light[2])
    mm = max(1, int(cv.nx / cv.scale))
    lum += 0.035 * _noise(rng, shape, (int(cv.ny / cv.scale * 6), mm // 3))  # brushed along x
    lum += 0.02 * _noise(rng, shape, (int(cv.ny / cv.scale), mm))
    if look.glare > 0:  # a lamp's reflection: saturates the sensor over part of the face
        gx, gy = look.glare_at
        r2 = (xs - np.float32(gx)) ** 2 + (ys - np.float32(gy)) ** 2
        lum += np.float32(look.glare) * np.exp(r2 * np.float32(-0.5 / look.glare_radius**2))
    col = lum[..., None] * look.metal
    hc = geo._cols(cv, -b.handle.length - 1, 0.5)
    handle = geo.cover(geo.handle_sdf(b, xs[:, hc], ys), cv.scale)[..., None]
    hl = lum[:, hc, None]
    head = (hl if look.head_is_metal else (0.55 + 0.25 * hl)) * look.head
    col[:, hc] += handle * (head - col[:, hc])
    bc = geo._cols(cv, -0.5, b.length + 0.5)
    for y0, y1 in _face_recesses(b):  # the keyway's warding, seen on the face as bands
        inb = np.minimum(geo.cover(ys - y0, cv.scale), geo.cover(y1 - ys, cv.scale))
        inb = np.minimum(inb, geo.cover(xs[:, bc] + 0.0, cv.scale))
        shade = 0.72 if 0 < y0 and y1 < b.width else 0.86
        col[:, bc] *= 1 - inb[..., None] * (1 - shade)
    s = cv.scale
    for _ in range(look.scratches):
        x0 = rng.uniform(-b.handle.length if look.head_is_metal else 0.3, b.length)
        y0 = rng.uniform(0, b.width) if x0 > 0 else rng.uniform(b.width / 2 - b.handle.width / 2, b.width / 2 + b.handle.width / 2)
        ang, ln = rng.uniform(-0.6, 0.6), rng.uniform(0.5, 6.0)
        p0 = ((x0 - cv.x0) * s, (cv.y1 - y0) * s)
        p1 = (p0[0] + np.cos(ang) * ln * s, p0[1] + np.sin(ang) * ln * s)
        tone = tuple(float(v) for v in look.metal * rng.uniform(0.6, 1.4))
        cv2.line(col, (int(p0[0]), int(p0[1])), (int(p1[0]), int(p1[1])), tone, 1, cv2.LINE_AA)
    return _premultiplied(col, cov["face"])


def floor_canvas(truth: KeyTruth, cv: geo.Canvas, cov: dict, look: Look, rng: np.random.Generator) -> np.ndarray:
    """(ny, nx, 4) float32 premultiplied: the groove's milled floor at z = rib_thickness, darker,
    with milling marks, occlusion near the walls and the walls' cast shadow."""
    b = truth.blank
    xs, ys = cv.xs, cv.ys
    lo = truth.curves["lower"].fn(xs.ravel()).astype(np.float32)[None, :]
    up = truth.curves["upper"].fn(xs.ravel()).astype(np.float32)[None, :]
    d_lo, d_up = ys - lo, up - ys
    ao = 1 - 0.35 * np.exp(-np.maximum(np.minimum(d_lo, d_up), 0) / 0.35)
    depth = b.thickness - (b.rib_thickness or 0)
    lxy = look.light[:2] / max(look.light[2], 0.2)
    shadow = np.ones_like(ao)
    if lxy[1] < 0:  # light from below (-y): the lower wall shadows the floor above it
        shadow = np.where(d_lo < depth * -lxy[1], 0.55, 1.0).astype(np.float32)
    elif lxy[1] > 0:
        shadow = np.where(d_up < depth * lxy[1], 0.55, 1.0).astype(np.float32)
    shadow = cv2.GaussianBlur(shadow, (0, 0), max(0.5, 0.1 * cv.scale))
    marks = 1 + 0.05 * np.sin(xs * (2 * np.pi / 0.35)) + 0.03 * _noise(rng, (cv.ny, cv.nx), (int(cv.ny / cv.scale * 3), int(cv.nx / cv.scale * 3)))
    lum = (look.ambient + 0.5 * look.light[2]) * look.groove_dark * ao * shadow * marks
    col = lum[..., None] * look.metal
    return _premultiplied(col.astype(np.float32), cov["floor"])


def draw_walls(img: np.ndarray, origin: tuple[int, int], walls: geo.Walls, parts: tuple[int, ...], cam: Camera, look: Look) -> None:
    """Fill the camera-facing walls of ``parts`` into ``img`` (an ROI at ``origin`` px), far first."""
    sel = np.isin(walls.part, parts)
    a, b, n, z, part = walls.a[sel], walls.b[sel], walls.normal[sel], walls.z[sel], walls.part[sel]
    C = cam.centre
    mid = (a + b) / 2
    facing = np.einsum("ij,ij->i", n, C[:2] - mid) > 0
    keep = facing & (z[:, 1] > z[:, 0])
    a, b, n, z, part, mid = a[keep], b[keep], n[keep], z[keep], part[keep], mid[keep]
    if len(a) == 0:
        return
    quads = np.stack([
        np.column_stack([a, z[:, 0]]), np.column_stack([b, z[:, 0]]),
        np.column_stack([b, z[:, 1]]), np.column_stack([a, z[:, 1]]),
    ], axis=1)  # (n, 4, 3)
    uv = cam.project(quads.reshape(-1, 3)).reshape(-1, 4, 2) - np.array(origin, float)
    n3 = np.column_stack([n, np.zeros(len(n))])
    diffuse = np.clip(n3 @ look.light, 0, None)
    mid3 = np.column_stack([mid, z.mean(axis=1)])
    view = C - mid3
    dist = np.linalg.norm(view, axis=1)
    view /= dist[:, None]
    refl = 2 * diffuse[:, None] * n3 - look.light
    spec = np.clip(np.einsum("ij,ij->i", refl, view), 0, None) ** 12
    lum = look.ambient * 0.8 + 0.7 * diffuse + 0.5 * spec
    base = np.where((part == geo.HANDLE)[:, None], look.head, look.metal)
    cols = np.clip(lum[:, None] * base, 0, 1.5)
    order = np.argsort(-dist)
    pts = np.round(uv * 16).astype(np.int32)
    for i in order:
        cv2.fillConvexPoly(img, pts[i], tuple(float(c) for c in cols[i]), cv2.LINE_8, 4)


def _composite(img: np.ndarray, layer: np.ndarray) -> None:
    """img = layer.rgb + img * (1 - layer.alpha), in place (premultiplied alpha)."""
    a = layer[..., 3:4]
    img *= 1 - a
    img += layer[..., :3]


def key_roi(cam: Camera, blank: BlankSpec, pad_px: int = 8) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) px: the key's bounding box in the image."""
    x0, x1, y0, y1 = geo.key_extent(blank)
    pts = np.array([(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (0, blank.thickness)])
    uv = cam.project(pts)
    W, H = cam.size
    return (max(0, int(uv[:, 0].min()) - pad_px), max(0, int(uv[:, 1].min()) - pad_px),
            min(W, int(uv[:, 0].max()) + pad_px + 1), min(H, int(uv[:, 1].max()) + pad_px + 1))


def face_scale(cam: Camera, blank: BlankSpec) -> float:
    """The largest px/mm of the face plane over the key: the canvas must be at least this fine."""
    H = cam.homography(blank.thickness)
    x0, x1, y0, y1 = geo.key_extent(blank)
    return max(local_scale(H, (x, y)) for x in (x0, x1) for y in (y0, y1))


def cast_shadow(truth: KeyTruth, cam: Camera, look: Look, roi: tuple[int, int, int, int]) -> np.ndarray:
    """(h, w) float32 in [0, 1]: how much the key darkens the table inside ``roi``."""
    b = truth.blank
    lxy = look.light[:2] / max(look.light[2], 0.25)
    reach = float(np.linalg.norm(lxy) * b.thickness + 3 * look.penumbra_mm + 2)
    cv = geo.make_canvas(b, SHADOW_PX_PER_MM, pad=reach)
    body = geo.coverages(truth, cv, ("body",))["body"]
    cast = body.copy()
    for z in np.linspace(0, b.thickness, 6)[1:]:
        off = -lxy * z
        M = np.float32([[1, 0, off[0] * cv.scale], [0, 1, -off[1] * cv.scale]])
        cast = np.maximum(cast, cv2.warpAffine(body, M, (cv.nx, cv.ny)))
    soft = cv2.GaussianBlur(cast, (0, 0), look.penumbra_mm * cv.scale)
    contact = cv2.GaussianBlur(body, (0, 0), max(0.6, 0.3 * cv.scale))
    shade = np.maximum(look.shadow * soft, 0.7 * contact).astype(np.float32)
    x0, y0, x1, y1 = roi
    T = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1.0]])
    M = T @ cam.homography(0.0) @ np.linalg.inv(cv.to_canvas)
    return cv2.warpPerspective(shade, M, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR)


def render_key(img: np.ndarray, truth: KeyTruth, cam: Camera, look: Look, rng: np.random.Generator) -> None:
    """Draw the key (with its shadow) into ``img`` (H, W, 3) float32, in place."""
    b = truth.blank
    x0, y0, x1, y1 = key_roi(cam, b, pad_px=int(8 + 0.06 * max(cam.size)))
    roi = img[y0:y1, x0:x1]
    shade = cast_shadow(truth, cam, look, (x0, y0, x1, y1))
    roi *= 1 - shade[..., None]
    scale = CANVAS_SCALE * face_scale(cam, b)
    area = np.prod([e1 - e0 for e0, e1 in np.reshape(geo.key_extent(b), (2, 2))])
    scale = min(scale, float(np.sqrt(MAX_CANVAS_PX / area)))
    cv = geo.make_canvas(b, scale)
    cov = geo.coverages(truth, cv, ("face",))
    walls = geo.walls(truth)
    T = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1.0]])
    inv_c = np.linalg.inv(cv.to_canvas)
    draw_walls(roi, (x0, y0), walls, (geo.BLADE, geo.HANDLE), cam, look)
    if b.cut is Cut.track:
        fcv = geo.Canvas(-0.5, b.width + 0.5, cv.scale, int((b.length + 1) * cv.scale) + 1, int((b.width + 1) * cv.scale) + 1)
        floor = floor_canvas(truth, fcv, geo.coverages(truth, fcv, ("floor",)), look, rng)
        Hr = cam.homography(b.rib_thickness)
        corners = np.array([[-0.5, -0.5], [b.length + 0.5, -0.5], [b.length + 0.5, b.width + 0.5], [-0.5, b.width + 0.5]])
        uv = apply_homography(Hr, corners) - np.array([x0, y0])
        fx0, fy0 = (max(0, int(v) - 2) for v in uv.min(axis=0))
        fx1, fy1 = (int(v) + 3 for v in uv.max(axis=0))
        fx1, fy1 = min(fx1, x1 - x0), min(fy1, y1 - y0)
        Tf = np.array([[1, 0, -fx0], [0, 1, -fy0], [0, 0, 1.0]]) @ T
        M = Tf @ Hr @ np.linalg.inv(fcv.to_canvas)
        _composite(roi[fy0:fy1, fx0:fx1], cv2.warpPerspective(floor, M, (fx1 - fx0, fy1 - fy0), flags=cv2.INTER_LINEAR))
        draw_walls(roi, (x0, y0), walls, (geo.GROOVE,), cam, look)
    face = face_canvas(truth, cv, cov, look, rng)
    M = T @ cam.homography(b.thickness) @ inv_c
    _composite(roi, cv2.warpPerspective(face, M, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR))


__all__ = ["Look", "random_look", "render_key", "apply_homography"]
