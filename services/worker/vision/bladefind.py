"""Coarse search for a key's blade in a reduced photo, from the blank's proportions alone.

A key lying on a table shows its blade as a strip with one long straight edge (the lower edge;
the upper one too where it is uncut) that starts at a wider plate (the handle, proud of the
blade on both sides: the shoulder) and ends in a short straight edge across it (the tip). Each
long straight line of the photo (Hough) is a candidate for one of the blade's long edges. For
each line and each side of it the photo is resampled into a *strip* aligned with the line, so
that a blade hypothesis is an axis-aligned box there: the lower edge on row 0 from the shoulder
``a0`` to the tip ``a1``, the blade ``w`` rows wide. Every term of the score is a box sum, read
from integral images, so millions of (a0, a1, w) are scored exhaustively per strip:

- the long edge is there along the blade and stops at the tip and at the shoulder;
- the tip is an edge across the strip; the shoulder is an edge across it *outside* the blade
  (the handle's proud sides), on both sides;
- the opposite long edge is there (all along for a track key, near the shoulder where a cut
  key is uncut);
- the blade's material differs from what lies beside its lower edge and beyond its tip (the
  table), while the handle's material lies beyond the shoulder on both sides of the edge;
- a track key's groove runs along the middle of its blade: edges there (a ruler's end coming
  out from under another object has a perfect tip, a track's is broken by the groove's
  opening, but the ruler is plain inside).

A blade cut on both edges has no long straight edge (only the lands between its cuts lie on
its edge lines), so its candidate lines also come from the photo at half the search's size,
where the cuts average out, fitted again to the lands in the search's photo; its score counts
both edges' uncut stretches next to the shoulder.

The length:width of the box is the blank's, within a band that allows for perspective. The
handedness of the photo (a camera above the key never sees it mirrored) fixes, for each tip
direction, whether the line is the lower or the upper edge, so the box maps to O, P, R, Q.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.worker.bitting.snap import flank_slope
from shared.schemas.blank import BlankSpec, Cut

WORK_SIDE = 320  # longest side (px) of the reduced photo
MAX_LINES = 24  # strongest Hough lines (after suppression of near-duplicates) tried as long edges
BLADE_SPAN = (0.2, 0.7)  # a blade's length as a share of the photo's longest side (the key fills the photo)
RATIO_BAND = np.linspace(0.72, 1.4, 7)  # apparent length:width over the blank's (perspective)
COARSE_LINES = 8  # extra candidate lines for a blade cut on both edges, from the photo at half the search's size
COARSE_SNAP = 0.03  # of the photo's side: how far from such a line its lands' line is sought
COARSE_TURN_DEG = 3.0  # ... and how far turned
BOTH_EDGES = 1.0  # weight of a double-edge blade's two uncut edge stretches (as a straight lower edge's)
GROOVE = 1.0  # weight of a track blade's groove inside its outline (as the tip's edge, 0.8)
GROOVE_PX = 5.0  # edge rows across the middle of a track blade (px per WORK_SIDE px of the photo's side) that count as its groove's two walls
PRUNE = 120  # (a0, a1) pairs per strip kept for the full score
CONTRAST_GREY = 30.0  # a colour difference (grey levels, Euclidean in BGR) that counts fully
SIZE_PRIOR = 0.3  # a larger outline explains more of the photo (small boxes fit any clutter)
END_TOLERANT = 0.5  # share of a rescored outline's score read with its ends as tolerant as the search's
REFIT_REACH = 0.25  # of the blade's width: how far from a hypothesis' edge the rescore seeks its line
REFIT_TURN_DEG = 2.0  # ... and how far turned
REFIT_MIN = 0.15  # of the blade's length: the least run of edge pixels the refit line must hold
REFIT_ACROSS_DEG = 25.0  # how far an edge pixel's gradient may turn from the edge's normal and still vote


@dataclass
class BladeHypothesis:
    """A blade outline in the reduced photo: corners O, P, R, Q (px), its score and the parts."""

    quad: np.ndarray
    score: float
    parts: dict
    shoulder: np.ndarray  # (2,) px: where the blade's long edge the search ran along starts
    tip: np.ndarray  # (2,) px: ... and ends
    inward: np.ndarray  # (2,) unit: from that edge into the blade
    width: float  # px


def reduce(image: np.ndarray, side: int = WORK_SIDE) -> tuple[np.ndarray, float]:
    """(reduced BGR float32 image, factor reduced/original)."""
    h, w = image.shape[:2]
    f = min(1.0, side / max(h, w))
    img = image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if f < 1.0:
        img = cv2.resize(img, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)
    return img.astype(np.float32), f


def _edge_map(gray: np.ndarray) -> np.ndarray:
    """Canny edges (uint8) with thresholds relative to the photo's median gradient."""
    u8 = np.clip(cv2.GaussianBlur(gray, (0, 0), 1.0), 0, 255).astype(np.uint8)
    med = float(np.median(cv2.magnitude(cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1))))
    hi = float(np.clip(4.0 * med, 30, 200))
    return cv2.Canny(u8, hi / 2.5, hi, L2gradient=True)


def candidate_lines(gray: np.ndarray, max_lines: int = MAX_LINES, edges: np.ndarray | None = None
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
    """The strongest straight lines (a point on each, unit direction), strongest first.

    Standard Hough accumulates collinear runs, so a blade edge interrupted by cuts (a
    double-edge key is straight only near its shoulder and its tip) still votes as one line.
    """
    edges = _edge_map(gray) if edges is None else edges
    side = max(gray.shape)
    lines = cv2.HoughLines(edges, 1, np.pi / 360, threshold=max(20, int(0.04 * side)))
    if lines is None:
        return []
    out, kept = [], []
    for rho, theta in lines[:, 0, :]:
        dup = False
        for r2, t2 in kept:
            dt = abs(theta - t2)
            if dt < np.radians(2.5) and abs(rho - r2) < 5:
                dup = True
            elif abs(dt - np.pi) < np.radians(2.5) and abs(rho + r2) < 5:
                dup = True
            if dup:
                break
        if dup:
            continue
        kept.append((rho, theta))
        n = np.array([np.cos(theta), np.sin(theta)])
        out.append((rho * n, np.array([-n[1], n[0]])))
        if len(out) >= max_lines:
            break
    return out


class _Strip:
    """The photo resampled along one line: column a along ``u``, row b across (``n``: into the
    blade), row ``B`` on the line; integral images of the edge and colour channels."""

    def __init__(self, small: np.ndarray, gray: np.ndarray, p0: np.ndarray, u: np.ndarray, n: np.ndarray,
                 B: int, cap: float, extent: tuple[float, float] | None = None):
        h, w = gray.shape
        if extent is None:  # the line's extent inside the photo
            ts = []
            for k, lim in ((0, w - 1), (1, h - 1)):
                if abs(u[k]) > 1e-9:
                    ts += [(0 - p0[k]) / u[k], (lim - p0[k]) / u[k]]
            ts = np.array(ts)
            pts = p0 + ts[:, None] * u
            ok = (pts[:, 0] >= -1) & (pts[:, 0] <= w) & (pts[:, 1] >= -1) & (pts[:, 1] <= h)
            ts = ts[ok]
            extent = (float(ts.min()), float(ts.max())) if len(ts) else (0.0, 2.0)
        self.amin = float(extent[0])
        A = int(max(extent[1] - extent[0], 2))
        self.A, self.B = A, B
        self.side = float(max(h, w))
        self.p0, self.u, self.n = p0, u, n
        self.mirror = False  # read from the other end (``_flip``): column a is column A - a here
        self.across = False  # read across the other way (``_other_side``): row b is row -b here
        M = np.array([[u[0], n[0], p0[0] + self.amin * u[0] - B * n[0]],
                      [u[1], n[1], p0[1] + self.amin * u[1] - B * n[1]]], np.float32)
        size = (A, 2 * B + 1)
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        g = cv2.warpAffine(gray, M, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
        col = cv2.warpAffine(small, M, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
        inside = cv2.warpAffine(np.ones(gray.shape, np.uint8), M, size, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        ga = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8.0)
        gb = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8.0)
        # an edge running the model's way: across-gradient minus along-gradient, capped
        d = cv2.absdiff(gb, 0.0) - cv2.absdiff(ga, 0.0)
        d *= 1.0 / cap
        eb, ea = np.clip(d, 0, 1), np.clip(-d, 0, 1)
        if not inside.all():
            out = inside == 0
            eb[out] = 0
            ea[out] = 0
        eb = cv2.dilate(eb, np.ones((3, 1), np.uint8))  # +-1 row
        self._ea = ea  # undilated: ``_tolerant`` reads the ends again with another tolerance
        ea = cv2.dilate(ea, np.ones((1, 3), np.uint8))  # +-1 column
        eb_wide = cv2.dilate(eb, np.ones((5, 1), np.uint8))  # the far edge under perspective
        # cumulative sums from integral images (one pass each): along rows, along columns
        ib = cv2.integral(eb, sdepth=cv2.CV_64F)
        self.eb_box = ib[..., None]  # (2B+2, A+1, 1): box sums of the edges along
        self.cb = ib[1:] - ib[:-1]  # (2B+1, A+1)
        ibw = cv2.integral(eb_wide, sdepth=cv2.CV_64F)
        self.cbw = ibw[1:] - ibw[:-1]
        ia = cv2.integral(ea, sdepth=cv2.CV_64F)
        self.ca = ia[:, 1:] - ia[:, :-1]  # (2B+2, A)
        self.col = cv2.integral(col, sdepth=cv2.CV_64F)  # (2B+2, A+1, 3)
        self.colsq = cv2.integral(col * col, sdepth=cv2.CV_64F)

    def line(self) -> np.ndarray:
        """(A + 1,) cumulative edge support along the line itself (row 0)."""
        c = self.cb[self.B]
        return c[-1] - c[::-1] if self.mirror else c

    def row_mean(self, cum: np.ndarray, b: np.ndarray, a0: np.ndarray, a1: np.ndarray) -> np.ndarray:
        b = np.clip(np.rint(b).astype(np.intp) + self.B, 0, 2 * self.B)
        if self.across:
            b = 2 * self.B - b
        a0 = np.clip(np.rint(a0).astype(np.intp), 0, self.A)
        a1 = np.clip(np.rint(a1).astype(np.intp), 0, self.A)
        i0, i1 = (self.A - a1, self.A - a0) if self.mirror else (a0, a1)
        return (cum[b, i1] - cum[b, i0]) / np.maximum(a1 - a0, 1)

    def col_mean(self, a: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
        a = np.clip(np.rint(a).astype(np.intp), 0, self.A - 1)
        if self.mirror:
            a = self.A - 1 - a
        b0 = np.clip(np.rint(b0).astype(np.intp) + self.B, 0, 2 * self.B + 1)
        b1 = np.clip(np.rint(b1).astype(np.intp) + self.B, 0, 2 * self.B + 1)
        j0, j1 = (2 * self.B + 1 - b1, 2 * self.B + 1 - b0) if self.across else (b0, b1)
        return (self.ca[j1, a] - self.ca[j0, a]) / np.maximum(b1 - b0, 1)

    def box_colour(self, a0, a1, b0, b1) -> np.ndarray:
        """(m, 3) mean colour of boxes [a0, a1) x [b0, b1) (strip px; b relative to the line)."""
        return self._box(self.col, a0, a1, b0, b1)

    def _box(self, c, a0, a1, b0, b1) -> np.ndarray:
        a0 = np.clip(np.rint(a0).astype(np.intp), 0, self.A - 1)
        a1 = np.clip(np.rint(a1).astype(np.intp), 0, self.A)
        b0 = np.clip(np.rint(b0).astype(np.intp) + self.B, 0, 2 * self.B)
        b1 = np.clip(np.rint(b1).astype(np.intp) + self.B, 0, 2 * self.B + 1)
        a1 = np.maximum(a1, a0 + 1)
        b1 = np.maximum(b1, b0 + 1)
        i0, i1 = (self.A - a1, self.A - a0) if self.mirror else (a0, a1)
        j0, j1 = (2 * self.B + 1 - b1, 2 * self.B + 1 - b0) if self.across else (b0, b1)
        s = c[j1, i1] - c[j0, i1] - c[j1, i0] + c[j0, i0]
        return s / ((a1 - a0) * (b1 - b0))[:, None]

    def to_image(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self.p0 + (self.amin + np.asarray(a, float))[..., None] * self.u + np.asarray(b, float)[..., None] * self.n


def _tolerant(s: _Strip, cols: int) -> _Strip:
    """The same strip with its edges across it (a tip's, a shoulder's) read within ``cols``
    columns instead of one: a view sharing every other integral."""
    f = object.__new__(_Strip)
    f.__dict__.update(s.__dict__)
    ia = cv2.integral(cv2.dilate(s._ea, np.ones((1, 2 * cols + 1), np.uint8)), sdepth=cv2.CV_64F)
    f.ca = ia[:, 1:] - ia[:, :-1]
    return f


def _flip(s: _Strip) -> _Strip:
    """The same strip read from its other end (the tip on the other side): a view, no copy."""
    f = object.__new__(_Strip)
    f.__dict__.update(s.__dict__)
    f.u = -s.u
    f.amin = -(s.amin + s.A - 1)
    f.mirror = not s.mirror
    return f


def _other_side(s: _Strip) -> _Strip:
    """The same strip with the blade on the line's other side (``n`` reversed): a view, no copy.

    The resampled pixels are the same points (row b there is row -b here), and every edge
    term is symmetric across the strip, so nothing needs computing again.
    """
    f = object.__new__(_Strip)
    f.__dict__.update(s.__dict__)
    f.n = -s.n
    f.across = not s.across
    return f


def _differ(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """0..1: how clearly two mean colours (m, 3) differ."""
    return 1.0 - np.exp(-np.linalg.norm(p - q, axis=1) / CONTRAST_GREY)


class BladeModel:
    """The blank's proportions as used by the score."""

    def __init__(self, blank: BlankSpec):
        self.ratio = blank.length / blank.width
        self.over = max((blank.handle.width - blank.width) / 2, 0.0) / blank.width  # proud shoulder, of w
        self.cut = blank.cut
        self.handle_len = blank.handle.length / blank.width
        self.handle_wid = blank.handle.width / blank.width
        if blank.cut is Cut.track:
            self.upper_span = (0.05, 0.95)  # of the length from the shoulder: the whole upper edge
        elif blank.bitting is not None:
            first = max(blank.bitting.first_cut - 0.5 * blank.bitting.spacing, 0.5)
            self.upper_span = (0.03, min(0.9 * first / blank.length, 0.5))
        else:
            self.upper_span = (0.03, 0.12)
        self.upper_uncut = self.upper_span  # where the upper edge is straight on any key of this blank
        if blank.bitting is not None and blank.cut is not Cut.track:
            # the deepest first cut leaves the edge half its root flat, then its flank, before its centre
            bt = blank.bitting
            uncut = bt.first_cut - 0.5 * bt.root_flat - (blank.width - min(bt.depths)) / flank_slope(bt)
            self.upper_uncut = (0.03, float(np.clip(uncut / blank.length, 0.05, self.upper_span[1])))
        # the lower edge: straight all along unless it is cut too
        self.lower_straight = blank.cut is not Cut.double_edge


def score_strip(s: _Strip, m: BladeModel, lmin: float, lmax: float, keep: int = 8,
                tips: tuple[float, float] | None = None, step: float = 2.0,
                ratios: np.ndarray = RATIO_BAND) -> list[tuple[float, float, float, float, dict]]:
    """Best (score, a0, a1, w, parts) boxes of one strip, tip towards +a (within ``tips``)."""
    A = s.A
    line = s.line()  # cumulative support on the line itself
    lo_t, hi_t = tips if tips is not None else (2, A - 1)
    a1 = np.arange(max(lo_t, 2), min(hi_t, A - 1), step, dtype=float)
    ln = np.arange(lmin, min(lmax, A), step, dtype=float)
    if len(a1) == 0 or len(ln) == 0:
        return []
    A1, LN = np.meshgrid(a1, ln, indexing="ij")
    A0 = A1 - LN
    ok = A0 >= 0
    A1, LN, A0 = A1[ok], LN[ok], A0[ok]
    if len(A1) == 0:
        return []

    def seg(x0, x1):
        i0 = np.clip(np.rint(x0).astype(np.intp), 0, A)
        i1 = np.clip(np.rint(x1).astype(np.intp), 0, A)
        return (line[i1] - line[i0]) / np.maximum(i1 - i0, 1), i1 > i0

    # the long edge must run the blade's whole length: its weakest third counts
    thirds = [seg(A0 + (0.03 + 0.313 * j) * LN, A0 + (0.03 + 0.313 * (j + 1)) * LN)[0] for j in range(3)]
    on = np.minimum.reduce(thirds) if m.lower_straight else np.mean(thirds, axis=0)
    past_tip, v1 = seg(A1 + 0.04 * LN, A1 + 0.3 * LN)
    into_handle, v0 = seg(A0 - 0.3 * LN, A0 - 0.04 * LN)
    w0 = LN / m.ratio
    tip = s.col_mean(A1, 0.15 * w0, 0.75 * w0)
    pre = on - 0.6 * np.where(v1, past_tip, 0) - 0.6 * np.where(v0, into_handle, 0) + 0.8 * tip
    # the PRUNE best, in score order (a partial sort: the full one was a third of the pre-score)
    order = np.argpartition(-pre, PRUNE - 1)[:PRUNE] if len(pre) > PRUNE else np.arange(len(pre))
    order = order[np.argsort(-pre[order], kind="stable")]
    A0, A1, LN = A0[order], A1[order], LN[order]
    on, past_tip, into_handle = on[order], np.where(v1, past_tip, 0)[order], np.where(v0, into_handle, 0)[order]
    k = len(A0)
    R = ratios
    A0 = np.repeat(A0, len(R))
    A1 = np.repeat(A1, len(R))
    LN = np.repeat(LN, len(R))
    on, past_tip, into_handle = (np.repeat(v, len(R)) for v in (on, past_tip, into_handle))
    W = LN / (m.ratio * np.tile(R, k))
    tip = s.col_mean(A1, 0.15 * W, 0.75 * W)
    ov = m.over * W
    sh_lo = s.col_mean(A0, -0.85 * ov, -0.15 * ov)
    sh_hi = s.col_mean(A0, W + 0.15 * ov, W + 0.85 * ov)
    u0, u1 = m.upper_span
    upper = s.row_mean(s.cbw, W, A0 + u0 * LN, A0 + u1 * LN)
    # a blade cut on both edges is straight on both only where uncut, next to the shoulder:
    # there, the weaker of its two edges counts (a one-edged strip of clutter has no second)
    both = np.minimum(seg(A0 + u0 * LN, A0 + u1 * LN)[0], upper) if not m.lower_straight else 0.0
    # regions: the blade's lower band, the table below it, the table beyond the tip, the handle
    # on both sides past the shoulder and the table beside the blade there, the handle's plate
    lo, hi = A0 + 0.08 * LN, A1 - 0.08 * LN
    hl = m.handle_len * W
    hw = m.handle_wid * W
    sa, sb = A0 + max(u0, 0.05) * LN, A0 + max(u1, 0.15) * LN
    boxes = [(lo, hi, 0.08 * W, 0.25 * W),  # inner (its variance too)
             (A0 - 0.65 * hl, A0 - 0.1 * hl, 0.5 * W - 0.3 * hw, 0.5 * W + 0.3 * hw),  # core (variance too)
             (lo, hi, -0.25 * W, -0.08 * W),  # below
             (A1 - 0.4 * W, A1 - 0.08 * W, 0.1 * W, 0.4 * W),  # near the tip
             (A1 + 0.08 * W, A1 + 0.4 * W, 0.1 * W, 0.5 * W),  # beyond it
             (A0 - 0.8 * ov, A0 - 0.2 * ov, -0.5 * ov, -0.12 * ov),  # handle, lower side
             (A0 - 0.8 * ov, A0 - 0.2 * ov, W + 0.12 * ov, W + 0.5 * ov),  # handle, upper side
             (A0 + 0.2 * ov, A0 + 0.8 * ov, -0.5 * ov, -0.12 * ov),  # table beside the blade, lower
             (A0 + 0.2 * ov, A0 + 0.8 * ov, W + 0.12 * ov, W + 0.5 * ov),  # ... upper
             (sa, sb, 0.75 * W, 0.94 * W),  # under the uncut upper edge
             (sa, sb, 1.06 * W, 1.25 * W)]  # above it
    # one batched lookup for every box (the per-call overhead dominated the search)
    mus = s.box_colour(*(np.concatenate(v) for v in zip(*boxes, strict=True))).reshape(len(boxes), -1, 3)
    sq = s._box(s.colsq, *(np.concatenate(v) for v in zip(*boxes[:2], strict=True))).reshape(2, -1, 3)
    var = np.maximum(sq.sum(axis=2) - (mus[:2] ** 2).sum(axis=2), 0.0)
    inner, core, below, near_tip, beyond, h_lo, h_hi, s_lo, s_hi, under_top, above_top = mus
    v_in, v_core = var
    handle_reg = np.exp(-np.sqrt(v_core) / CONTRAST_GREY) * np.minimum(_differ(core, below), _differ(core, beyond))
    # above the upper edge where it is uncut lies the table, not more blade
    c_above = _differ(under_top, above_top)
    c_below = _differ(inner, below)
    c_tip = _differ(near_tip, beyond)
    shoulder_reg = np.minimum(_differ(h_lo, s_lo), _differ(h_hi, s_hi)) * (1 - _differ(h_lo, h_hi))
    flat = np.exp(-np.sqrt(v_in) / CONTRAST_GREY)
    # a track's groove runs along the middle of its blade: its two walls are edges there, which
    # the end of a ruler or a paper's corner (plain, with a perfect tip) lacks
    if m.cut is Cut.track:
        rows = s._box(s.eb_box, lo, hi, 0.25 * W, 0.75 * W)[:, 0] * 0.5 * W  # edge rows across it
        groove = np.minimum(rows / (GROOVE_PX * s.side / WORK_SIDE), 1.0)
    else:
        groove = np.zeros_like(W)
    lw = 1.0 if m.lower_straight else 0.5
    score = (lw * on + 0.8 * tip + 0.5 * (sh_lo + sh_hi) + 0.5 * upper
             + 0.6 * c_below + 0.6 * c_above + 0.6 * c_tip + 1.0 * shoulder_reg + 0.3 * flat + 1.0 * handle_reg
             + GROOVE * groove + BOTH_EDGES * both - 0.6 * lw * past_tip - 0.6 * lw * into_handle + SIZE_PRIOR * LN / s.side)
    best = np.argsort(-score)[:keep]
    out = []
    for i in best:
        parts = {"line": float(on[i]), "tip": float(tip[i]), "shoulder": float(0.5 * (sh_lo[i] + sh_hi[i])),
                 "upper": float(upper[i]), "c_below": float(c_below[i]), "c_above": float(c_above[i]), "c_tip": float(c_tip[i]),
                 "handle": float(handle_reg[i]), "shoulder_region": float(shoulder_reg[i]), "past_tip": float(past_tip[i]), "into_handle": float(into_handle[i]),
                 "groove": float(groove[i])}
        out.append((float(score[i]), float(A0[i]), float(A1[i]), float(W[i]), parts))
    return out


def _quad(s: _Strip, a0: float, a1: float, w: float) -> np.ndarray:
    """O, P, R, Q (reduced px) of the box; which long edge the line is follows from handedness."""
    lo0, lo1 = s.to_image(a0, 0.0), s.to_image(a1, 0.0)
    hi1, hi0 = s.to_image(a1, w), s.to_image(a0, w)
    d, e = lo1 - lo0, hi0 - lo0
    if d[0] * e[1] - d[1] * e[0] < 0:  # the line is the lower edge: O P R Q turn as a photo shows them
        return np.array([lo0, lo1, hi1, hi0])
    return np.array([hi0, hi1, lo1, lo0])  # the line is the upper edge


def _hypothesis(strip: _Strip, sc: float, a0: float, a1: float, w: float, parts: dict) -> BladeHypothesis:
    return BladeHypothesis(_quad(strip, a0, a1, w), sc, parts, strip.to_image(a0, 0.0), strip.to_image(a1, 0.0),
                           strip.n.copy(), w)


def _grey_cap(small: np.ndarray) -> tuple[np.ndarray, float]:
    """(smoothed grey, edge cap): an edge as strong as the photo's 95th percentile counts fully."""
    gray = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
    gray = cv2.GaussianBlur(gray, (0, 0), 0.8)
    mag = cv2.magnitude(cv2.Sobel(gray, cv2.CV_32F, 1, 0) / 8, cv2.Sobel(gray, cv2.CV_32F, 0, 1) / 8)
    return gray, float(max(np.percentile(mag, 95), 4.0))


def context(small: np.ndarray, blank: BlankSpec) -> tuple:
    """(smoothed grey, edge cap, model, edge pixels) of a photo to rescore in.

    The edge pixels (x, y, gradient direction and contrast, for ``refit_edge``) only for a blade cut on both edges,
    else None.
    """
    gray, cap = _grey_cap(small)
    m = BladeModel(blank)
    if m.lower_straight:
        return gray, cap, m, None
    ys, xs = np.nonzero(_edge_map(gray))
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0)[ys, xs] / 8
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1)[ys, xs] / 8
    g = np.maximum(np.hypot(gx, gy), 1e-6)
    return gray, cap, m, (xs.astype(np.float32), ys.astype(np.float32), gx / g, gy / g, np.minimum(g / cap, 1.0))


def refit_edge(pix: tuple[np.ndarray, ...], s0: np.ndarray, t0: np.ndarray, w: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """(shoulder, tip) moved onto the strongest collinear run of edge pixels near the edge s0-t0.

    A line found in a photo 2.5 times smaller is up to a pixel and a degree off there, several
    pixels here: enough for the box along it to miss the edge it stands for and lose to a
    worse-placed outline whose line happens to be right. Between the shoulder and the tip, within
    ``REFIT_REACH`` of the width and ``REFIT_TURN_DEG`` of turn, the offset and angle holding the
    most edge pixels (a Hough vote; on a cut edge the lands, since the roots lie at many depths)
    is fitted by least squares to its own pixels. A pixel votes by its contrast (the blade's
    outline against the table outvotes faint lines on its face), and only if its gradient is
    across the edge (not a cut's flank). Too few pixels there: the edge is kept.
    """
    xs, ys, gx, gy, wt = pix
    ln = float(np.hypot(*(t0 - s0)))
    u = (t0 - s0) / max(ln, 1e-9)
    n = np.array([-u[1], u[0]])
    reach = max(REFIT_REACH * w, 3.0)
    dx, dy = xs - s0[0], ys - s0[1]
    a = dx * u[0] + dy * u[1]
    b = dx * n[0] + dy * n[1]
    keep = (a > 0.03 * ln) & (a < 0.97 * ln) & (np.abs(b) <= reach + 0.5 * ln * np.tan(np.radians(REFIT_TURN_DEG)))
    keep[keep] = np.abs(gx[keep] * n[0] + gy[keep] * n[1]) >= np.cos(np.radians(REFIT_ACROSS_DEG))
    a, b, wt = a[keep] / ln, b[keep], wt[keep]
    if len(a) < REFIT_MIN * ln:
        return s0, t0
    # the line b = off + slope * (a - 0.5) (a as a share of the length): a vote in 1 px bins
    slopes = np.tan(np.radians(np.linspace(-REFIT_TURN_DEG, REFIT_TURN_DEG, 41))) * ln
    nb = int(2 * reach) + 1
    off = b[None, :] - slopes[:, None] * (a[None, :] - 0.5)
    idx = np.rint(off + reach).astype(np.intp)
    ok = (idx >= 0) & (idx < nb)
    votes = np.bincount((np.arange(len(slopes))[:, None] * nb + idx)[ok], np.broadcast_to(wt, idx.shape)[ok],
                        minlength=len(slopes) * nb)
    k = int(np.argmax(votes))
    if votes[k] < 0.5 * REFIT_MIN * ln:
        return s0, t0
    slope, o = slopes[k // nb], k % nb - reach
    near = np.abs(b - o - slope * (a - 0.5)) <= 1.5
    if near.sum() < 8:
        return s0, t0
    sl, ic = np.polyfit(a[near] - 0.5, b[near], 1)  # least squares on the run's own pixels
    return s0 + (ic - 0.5 * sl) * n, t0 + (ic + 0.5 * sl) * n


def rescore(small: np.ndarray, blank: BlankSpec, h: BladeHypothesis, scale: float,
            ctx: tuple | None = None) -> BladeHypothesis:
    """The best outline near ``h`` (found in a photo ``scale`` times smaller) in ``small``.

    The strip is rebuilt along the hypothesis' own edge at this resolution and the box searched
    in a window around it, one pixel at a time, so the tip, the shoulder and the width move to
    where this resolution puts them. ``ctx``: ``context(small, blank)``, computed once for many.
    """
    gray, cap, m, pix = ctx if ctx is not None else context(small, blank)
    s0 = (h.shoulder + 0.5) * scale - 0.5
    t0 = (h.tip + 0.5) * scale - 0.5
    w = h.width * scale
    if not m.lower_straight:  # only a cut edge's line comes from its short lands: refit it here
        s0, t0 = refit_edge(pix, s0, t0, w)
    ln = float(np.hypot(*(t0 - s0)))
    u = (t0 - s0) / ln
    hl = m.handle_len * w
    pad = 0.25 * ln
    B = int(w * (1 + m.over) * 1.2 + 6)
    st = _Strip(small, gray, s0, u, h.inward, B, cap, extent=(-hl - pad, ln + pad))
    a1 = ln + hl + pad  # the tip's column in the strip
    k = ln / (m.ratio * w)
    ratios = np.unique(np.concatenate([np.linspace(0.9, 1.1, 5) * k, RATIO_BAND]))
    found = score_strip(st, m, 0.88 * ln, 1.12 * ln, keep=1, tips=(a1 - 0.08 * ln, a1 + 0.08 * ln), step=1.0,
                        ratios=ratios)
    if not found:
        return h
    sc, a0, a1, wb, parts = found[0]
    # where the box is, at this resolution's pixel; how good it is, also as the search saw it:
    # read along single columns here, a tip or shoulder skewed by perspective or a line a degree
    # off misses most of its edge, where a crisp clutter's end (a ruler's, a paper's) does not
    cols = int(round(scale))
    if cols > 1:
        ln1 = a1 - a0
        again = score_strip(_tolerant(st, cols), m, ln1, ln1 + 0.5, keep=1, tips=(a1, a1 + 0.5), step=1.0,
                            ratios=np.array([ln1 / (m.ratio * wb)]))
        if again:
            sc = (1 - END_TOLERANT) * sc + END_TOLERANT * again[0][0]
    return _hypothesis(st, sc, a0, a1, wb, parts)


def _same_line(p: np.ndarray, u: np.ndarray, q: np.ndarray, v: np.ndarray, deg: float, px: float) -> bool:
    """Whether the line through p along u is the line through q along v, within ``deg`` of
    turn and ``px`` across v (lines as a point and a unit direction)."""
    return abs(float(u @ v)) > np.cos(np.radians(deg)) and abs(float((p - q) @ np.array([-v[1], v[0]]))) < px


def _cut_edge_lines(small: np.ndarray, gray: np.ndarray, known: list, edges: np.ndarray | None = None
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Candidate long edges of a blade cut on both edges, which has no long straight edge.

    Only the lands between its cuts lie on the blade's edge line: too little of it for the
    Hough vote among a photo's straight objects. In the photo at half the search's size,
    slightly blurred, the cuts average out and each cut edge is one straight edge (at the
    cuts' mean depth). Each such line new to ``known`` is fitted again in the search's photo
    to the edges within a band around it: the longest collinear run there is the lands' line
    (the cuts' roots lie at several depths). ``edges``: ``_edge_map(gray)``, if already made.
    """
    half, _ = reduce(small, max(small.shape[:2]) // 2)
    g2 = cv2.GaussianBlur(cv2.cvtColor(half, cv2.COLOR_BGR2GRAY), (0, 0), 1.0)
    side = max(gray.shape)
    reach = max(COARSE_SNAP * side, 1.0)
    edges = _edge_map(gray) if edges is None else edges
    ys, xs = np.nonzero(edges)
    out = []
    for p0, u in candidate_lines(g2, COARSE_LINES + len(known)):
        p0 = (p0 + 0.5) * 2.0 - 0.5  # half-size px to search px (pixel centres)
        n = np.array([-u[1], u[0]])
        if any(_same_line(p0, u, q, v, 2.5, 5.0) for q, v in known + out):
            continue
        band = np.abs((xs - p0[0]) * n[0] + (ys - p0[1]) * n[1]) <= reach
        sub = np.zeros_like(edges)
        sub[ys[band], xs[band]] = 255
        fits = cv2.HoughLines(sub, 1, np.pi / 360, threshold=max(8, int(0.02 * side)))
        for rho, theta in (fits[:, 0, :] if fits is not None else []):
            m = np.array([np.cos(theta), np.sin(theta)])
            if abs(float(m @ n)) > np.cos(np.radians(COARSE_TURN_DEG)):
                near = band & (np.abs(xs * m[0] + ys * m[1] - rho) <= 1.5)
                if near.sum() >= 8:  # the lands' own pixels, fitted to a fraction of a degree
                    vx, vy, x0, y0 = cv2.fitLine(np.column_stack([xs[near], ys[near]]).astype(np.float32),
                                                 cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
                    p0, u = np.array([x0, y0], float), np.array([vx, vy], float)
                else:
                    p0, u = rho * m, np.array([-m[1], m[0]])
                break
        if any(_same_line(p0, u, q, v, 1.0, 2.0) for q, v in out):
            continue  # two coarse lines fitted to the same lands
        out.append((p0, u))
        if len(out) >= COARSE_LINES:
            break
    return out


def search(small: np.ndarray, blank: BlankSpec, top: int = 8) -> list[BladeHypothesis]:
    """The best blade outlines in a reduced BGR photo, best first (distinct outlines only)."""
    gray, cap = _grey_cap(small)
    m = BladeModel(blank)
    side = max(gray.shape)
    lmin, lmax = BLADE_SPAN[0] * side, BLADE_SPAN[1] * side
    wmax = lmax / (m.ratio * RATIO_BAND[0])
    B = int(min(wmax * (1 + m.over) + 4, side))
    edges = _edge_map(gray)  # one Canny serves the Hough lines and the cut edges' refit
    lines = candidate_lines(gray, edges=edges)
    if not m.lower_straight:
        lines += _cut_edge_lines(small, gray, lines, edges)
    found = []
    for p0, u in lines:
        st = _Strip(small, gray, p0, u, np.array([-u[1], u[0]]), B, cap)
        for side in (st, _other_side(st)):
            for strip in (side, _flip(side)):
                for sc, a0, a1, w, parts in score_strip(strip, m, lmin, lmax, keep=3):
                    found.append(_hypothesis(strip, sc, a0, a1, w, parts))
    found.sort(key=lambda h: -h.score)
    out: list[BladeHypothesis] = []
    for h in found:
        tol = 0.05 * np.linalg.norm(h.quad[1] - h.quad[0])
        if all(np.max(np.linalg.norm(h.quad - o.quad, axis=1)) > tol for o in out):
            out.append(h)
        if len(out) >= top:
            break
    return out
