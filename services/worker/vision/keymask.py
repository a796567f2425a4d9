"""Key/table segmentation around a blade outline, and the blade's width from the silhouette.

The coarse search (``bladefind``) finds a blade's lower edge, shoulder and tip well, but its
width often snaps to a long straight edge *inside* the blade (a track's groove, a warding
groove): by edges and box colours alone a groove's edge looks like an upper edge. A per-pixel
segmentation settles it: GrabCut (colour mixtures, so a checked or textured table is still one
class) seeded from what the outline is sure of (the blade's band next to its lower edge is key,
the table below that edge and far beyond any plausible width is not) labels every pixel, and
the blade's width is where the key's material ends across the blade, measured where the upper
edge is uncut.

Everything runs in a strip resampled along the lower edge (column a along it from the shoulder,
row b across into the blade), so the seeds are boxes.
"""

from __future__ import annotations

import cv2
import numpy as np

from services.worker.vision.bladefind import RATIO_BAND, BladeModel

ITERATIONS = 3  # GrabCut iterations (the seeds are many; more barely move the labels)
MAX_STRIP_PX = 260  # longest side (px) of the strip GrabCut runs on (speed; an edge to ~1 % of the width)


def _frame(quad: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """(origin O, unit along O→P, unit across into the blade, length, width) of an outline."""
    O, P, R, Q = quad
    L = float(np.hypot(*(P - O)))
    u = (P - O) / max(L, 1e-9)
    n = np.array([-u[1], u[0]])
    if (Q - O) @ n < 0:
        n = -n
    w = 0.5 * float((Q - O) @ n + (R - P) @ n)
    return O, u, n, L, w


def blade_edges(image: np.ndarray, quad: np.ndarray, m: BladeModel) -> tuple[float, float, float, float] | None:
    """(lower edge's offset, upper edge's offset, their clarities 0..1) across the outline's lower
    edge, or None.

    Offsets are px along the normal from O→P into the blade (the outline itself is (0, width));
    an edge's clarity is how sharply the key's share falls there (each edge its own: where the
    table beside one edge has the key's colours, the other's drop is still clear). ``image``: BGR
    (0..255) in the outline's px; ``quad``: O, P, R, Q there. Either long edge of the outline
    may have snapped to an edge inside the blade (a groove), so both are searched, each as far
    as the blank's length:width under the search's perspective band allows.
    """
    O, u, n, L, w0 = _frame(quad)
    if L < 8 or w0 <= 0:
        return None
    wmax = max(L / (m.ratio * RATIO_BAND[0]), 1.1 * w0)
    spare = max(wmax - w0, 0.1 * w0)  # how far out either edge may lie
    hl = m.handle_len * w0
    a_lo, a_hi = -0.7 * hl, L + 0.35 * wmax
    b_lo, b_hi = -spare - 0.5 * wmax, w0 + spare + 0.5 * wmax
    s = min(1.0, MAX_STRIP_PX / max(a_hi - a_lo, b_hi - b_lo))  # strip px per image px
    A, B = int(np.ceil((a_hi - a_lo) * s)), int(np.ceil((b_hi - b_lo) * s))
    # strip (x, y) → image: O + (x / s + a_lo) u + (y / s + b_lo) n
    M = np.array([[u[0] / s, n[0] / s, O[0] + a_lo * u[0] + b_lo * n[0]],
                  [u[1] / s, n[1] / s, O[1] + a_lo * u[1] + b_lo * n[1]]], np.float32)
    src = np.clip(image, 0, 255).astype(np.uint8)
    strip = cv2.warpAffine(src, M, (A, B), flags=cv2.INTER_AREA | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REFLECT)
    inside = cv2.warpAffine(np.full(src.shape[:2], 255, np.uint8), M, (A, B),
                            flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderValue=0) > 0

    def col(a):
        return int(np.clip(round((a - a_lo) * s), 0, A))

    def row(b):
        return int(np.clip(round((b - b_lo) * s), 0, B))

    mask = np.full((B, A), cv2.GC_PR_BGD, np.uint8)
    ov = m.over * w0
    # probably key (GrabCut's rectangle: its colours are learnt from everything that may be
    # key, the table's only from what cannot be): the widest blade either edge allows, and the
    # handle behind the shoulder
    mask[row(-spare):row(w0 + spare), col(0):col(L)] = cv2.GC_PR_FGD
    mask[row(-ov):row(w0 + ov), col(-hl):col(0)] = cv2.GC_PR_FGD
    # surely table: beyond the widest plausible blade on either side along it, beyond the
    # tip, and the strip's border
    gap = 0.1 * w0
    lo_a = col(0.15 * L)
    mask[:row(-spare - gap), lo_a:] = cv2.GC_BGD
    mask[row(w0 + spare + gap):, lo_a:] = cv2.GC_BGD
    mask[:, col(L + 0.25 * w0):] = cv2.GC_BGD
    mask[:2, :] = mask[-2:, :] = cv2.GC_BGD
    mask[:, :2] = mask[:, -2:] = cv2.GC_BGD
    mask[~inside] = cv2.GC_BGD
    # surely key: the middle of the outline along the blade (an outline snapped to a groove
    # still has one of the key's own edges on one side, so its middle is the key's material)
    mask[row(0.3 * w0):row(0.7 * w0), col(0.15 * L):col(0.85 * L)] = cv2.GC_FGD
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)  # GrabCut's colour mixtures start from k-means on OpenCV's shared RNG
    try:
        cv2.grabCut(strip, mask, None, bgd, fgd, ITERATIONS, cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return None
    fg = (mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)
    u0, u1 = m.upper_span
    c0, c1 = col(max(u0, 0.03) * L), col(max(u1, 0.08) * L)
    l0, l1 = (col(0.1 * L), col(0.9 * L)) if m.lower_straight else (c0, c1)
    if c1 <= c0 or l1 <= l0:
        return None
    mid = row(0.5 * w0)
    up = fg[:, c0:c1].mean(axis=1) - 0.5  # share of key per row, where the upper edge is uncut
    lo = fg[:, l0:l1].mean(axis=1) - 0.5
    r_lo, r_hi = row(-spare), row(w0 + spare)
    if mid - r_lo < 3 or r_hi - mid < 3:
        return None
    gain_up = np.cumsum(up[mid:r_hi])
    k_up = mid + int(np.argmax(gain_up)) + 1  # first row past the key
    gain_lo = np.cumsum(lo[r_lo:mid][::-1])
    k_lo = mid - int(np.argmax(gain_lo)) - 1  # last row of the key
    b_up = k_up / s + b_lo
    b_low = k_lo / s + b_lo

    def clear(prof, inner, outer):  # how sharply the key's share falls across an edge
        ins, out = prof[max(inner[0], 0):inner[1]], prof[max(outer[0], 0):outer[1]]
        if len(ins) == 0 or len(out) == 0:
            return 0.0
        return float(np.clip(ins.mean() - out.mean(), 0, 1))
    c_up = clear(up, (k_up - 5, k_up), (k_up, k_up + 5))
    c_low = clear(lo, (k_lo, k_lo + 5), (k_lo - 5, k_lo))
    return float(b_low), float(b_up), c_low, c_up


def with_edges(quad: np.ndarray, b_low: float | None, b_up: float | None) -> np.ndarray:
    """The outline with its long edges moved to offsets ``b_low``, ``b_up`` across O→P (px),
    each corner along its own short edge (so the shoulder and tip lines keep their directions);
    an edge given as None stays where it is."""
    _, _, n, _, _ = _frame(quad)
    out = quad.copy()
    for lo_i, hi_i in ((0, 3), (1, 2)):
        d = quad[hi_i] - quad[lo_i]
        k = float(d @ n)
        e = d / k if k > 1e-6 else n
        if b_low is not None:
            out[lo_i] = quad[lo_i] + b_low * e
        if b_up is not None:
            out[hi_i] = quad[lo_i] + b_up * e
    return out
