"""A small grid image of a few layers' extrusion paths, from any parsed G-code (OpenCV, BGR)."""

from __future__ import annotations

import cv2
import numpy as np

from services.worker.slicer.gcode_parse import ParsedGcode

TILE_PX = 360
COLOURS = {  # BGR, by feature type (PrusaSlicer's names)
    "external perimeter": (0, 140, 255),
    "perimeter": (0, 215, 255),
    "gap fill": (255, 255, 255),
    "solid infill": (200, 60, 160),
    "internal infill": (60, 60, 200),
    "skirt/brim": (120, 200, 0),
}
DEFAULT_COLOUR = (180, 180, 180)


def choose_layers(layer_ids: np.ndarray, count: int) -> list[int]:
    """Up to ``count`` layers spread from the first to the last."""
    ids = np.unique(layer_ids[layer_ids >= 0])
    if len(ids) <= count:
        return ids.tolist()
    return ids[np.round(np.linspace(0, len(ids) - 1, count)).astype(int)].tolist()


def render_preview(parsed: ParsedGcode, count: int = 6, columns: int = 3) -> np.ndarray:
    """(H, W, 3) uint8 image: one tile per chosen layer, all at the same scale, labelled."""
    de = parsed.de
    xy = np.linalg.norm(parsed.end[:, :2] - parsed.start[:, :2], axis=1) > 0
    ext = (de > 0) & xy & (parsed.layer >= 0)
    chosen = choose_layers(parsed.layer[ext], count)
    rows = max(1, int(np.ceil(len(chosen) / columns)))
    img = np.full((rows * TILE_PX, columns * TILE_PX, 3), 24, np.uint8)
    if not chosen:
        cv2.putText(img, "no extrusion", (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 1)
        return img
    pts = np.vstack([parsed.start[ext, :2], parsed.end[ext, :2]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    margin = 24
    scale = (TILE_PX - 2 * margin) / max(float((hi - lo).max()), 1e-6)
    for t, layer in enumerate(chosen):
        oy, ox = (t // columns) * TILE_PX, (t % columns) * TILE_PX
        sel = ext & (parsed.layer == layer)
        a = (parsed.start[sel, :2] - lo) * scale
        b = (parsed.end[sel, :2] - lo) * scale
        kinds = parsed.kind[sel]
        for ki in np.unique(kinds):
            name = parsed.kinds[ki].lower() if ki >= 0 else ""
            colour = COLOURS.get(name, DEFAULT_COLOUR)
            m = kinds == ki
            p0 = np.column_stack([ox + margin + a[m, 0], oy + TILE_PX - margin - a[m, 1]])
            p1 = np.column_stack([ox + margin + b[m, 0], oy + TILE_PX - margin - b[m, 1]])
            lines = np.stack([p0, p1], axis=1).round().astype(np.int32)
            cv2.polylines(img, list(lines), False, colour, 1, cv2.LINE_AA)
        z = parsed.layer_z.get(int(layer), float(parsed.end[sel, 2].max()))
        cv2.putText(img, f"layer {layer}  z {z:.2f} mm", (ox + 8, oy + 18),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def preview_png(parsed: ParsedGcode, count: int = 6) -> bytes:
    ok, buf = cv2.imencode(".png", render_preview(parsed, count))
    if not ok:  # pragma: no cover - OpenCV always encodes a uint8 BGR image
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
