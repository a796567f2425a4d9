"""Automatic corners: find the blade's O, P, R, Q in a photo from the blank alone.

The key is a known planar outline (the blank's blade, L x w mm, on a handle box of the blank's
handle size, centred on the blade's axis) seen through an unknown homography. On a reduced copy
of the photo (longest side ``WORK_SIDE`` px):

1. straight segments (Canny + probabilistic Hough), merged when collinear: the candidates for
   the blade's straight long edge;
2. for each line, each side and each role (lower edge y = 0 or upper edge y = w), the frame's
   handedness fixes which end is the handle (a camera above the face never sees it mirrored), so
   a hypothesis is the line's run ends (shoulder, tip) and the blade's apparent width, scored by
   the outline's support: the mean, capped, normalised gradient across every model edge (blade
   edges, tip, the handle's proud shoulder, bands where the handle's sides and end may lie, as
   the handle's outline varies from key to key), minus the support of
   edges that must *not* be there (the blade's edge continuing past the tip or into the handle);
3. the best few hypotheses are polished as free quadrilaterals (coordinate descent on the eight
   corner coordinates, so perspective is recovered) and the best is kept;
4. at full resolution the corners go through ``refine_corners`` (the clicked-corner refinement)
   repeatedly, so the result is the intersection of sub-pixel edge lines.

Confidence per corner: the refinement's (an intersection of two trusted lines, its sigma; 0.3
for a corner no trusted line passes near), times how clearly the winning outline beats the best
different one (``margin / MARGIN_FULL``, capped at 1).

Status: the outline score is not yet aligned with the truth on the synthetic photos (side walls,
shadows and the varying handle outline outscore the true quadrilateral), so most proposals are
wrong and are flagged by a low confidence; see docs/vision.md and the benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from services.worker.vision import confidence as conf
from services.worker.vision.edges import homography, to_gray
from services.worker.vision.refine import CORNER_NAMES, blade_frame, refine_corners
from shared.schemas.blank import BlankSpec, Cut

WORK_SIDE = 1000  # longest side (px) of the reduced photo the outline is searched in
BAND_STEPS = 5  # sizes tried for the handle's outline (every sample comes in groups of this many)
MIN_BLADE = 0.15  # a blade shorter than this share of the photo's longest side is not sought
MAX_LINES = 30  # longest merged lines tried as the blade's straight edge
TOP_POLISH = 6  # hypotheses (the best of as many lines) polished as free quadrilaterals
REFINE_PASSES = 3  # full-resolution refine_corners passes
FORESHORTEN = np.linspace(0.7, 1.45, 10)  # apparent length:width over the blank's, tried
MARGIN_FULL = 0.5  # relative score margin over a different outline that gives full confidence


@dataclass
class AutoCorners:
    """Proposed corners (photo px) with their confidences and what the search saw."""

    corners: dict[str, tuple[float, float]]
    confidence: dict[str, float]
    score: float
    margin: float
    coarse: dict[str, tuple[float, float]]
    modes: dict[str, str] = field(default_factory=dict)
    sigma_px: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "corners": {n: [round(v, 3) for v in self.corners[n]] for n in CORNER_NAMES},
            "confidence": {n: round(self.confidence[n], 4) for n in CORNER_NAMES},
            "score": round(self.score, 4), "margin": round(self.margin, 4),
            "coarse": {n: [round(v, 2) for v in self.coarse[n]] for n in CORNER_NAMES},
            "modes": dict(self.modes),
            "sigma_px": {n: (None if not np.isfinite(s) else round(s, 4)) for n, s in self.sigma_px.items()},
        }


def outline_model(blank: BlankSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of the key's outline in the blade frame: points (n, 2) mm, unit normals, weights.

    Weights are per sample (a segment's weight spread over its samples); negative weights are
    places where an edge would contradict the outline.
    """
    L, w = blank.length, blank.width
    hl, hw = blank.handle.length, blank.handle.width
    straight = {Cut.track: (1.0, 1.0), Cut.edge: (1.0, 0.35), Cut.double_edge: (0.35, 0.35)}[blank.cut]
    segs = []  # (p0, p1, normal, weight, n)

    def seg(p0, p1, nrm, wt, n=40):
        segs.append((np.array(p0, float), np.array(p1, float), np.array(nrm, float), wt, n))

    seg((0.03 * L, 0), (0.97 * L, 0), (0, 1), straight[0], 30)
    seg((0.03 * L, w), (0.97 * L, w), (0, 1), straight[1], 30)
    seg((L, 0.15 * w), (L, 0.85 * w), (1, 0), 1.0, 12)
    over = (hw - w) / 2
    if over >= 0.6:  # the handle's shape varies; only its proud shoulder next to the blade is sure
        reach = min(over - 0.2, 3.0)
        seg((0, w + 0.3), (0, w + reach), (1, 0), 0.5, 6)
        seg((0, -reach), (0, -0.3), (1, 0), 0.5, 6)
    # the blade's straight edge must stop at the tip and at the shoulder
    seg((L + 0.04 * L, 0), (L + 0.25 * L, 0), (0, 1), -0.5 * straight[0], 10)
    seg((-0.3 * hl, 0), (-0.05 * hl, 0), (0, 1), -0.5 * straight[0], 10)
    pts, nrm, wts = [], [], []
    # the handle's outline varies from key to key: its sides and end are sought in bands (the
    # strongest edge over a range of sizes counts), so only "a wide plate past the shoulder" is assumed
    cy, hy = w / 2, hw / 2
    band = np.linspace(0.8, 1.3, BAND_STEPS)
    xs = np.linspace(-0.75 * hl, -0.25 * hl, 8)
    for sgn in (-1.0, 1.0):
        p = np.array([[x, cy + sgn * hy * k] for x in xs for k in band])
        pts.append(p)
        nrm.append(np.tile([0.0, 1.0], (len(p), 1)))
        wts.append(np.full(len(p), 0.7 / 8))
    ys = np.linspace(cy - 0.35 * hw, cy + 0.35 * hw, 8)
    p = np.array([[-hl * k, y] for y in ys for k in band])
    pts.append(p)
    nrm.append(np.tile([1.0, 0.0], (len(p), 1)))
    wts.append(np.full(len(p), 0.7 / 8))
    for p0, p1, nv, wt, n in segs:
        t = (np.arange(n) + 0.5) / n
        pts.append(np.repeat(p0 + t[:, None] * (p1 - p0), BAND_STEPS, axis=0))
        nrm.append(np.tile(nv, (n * BAND_STEPS, 1)))
        wts.append(np.full(n * BAND_STEPS, wt / n))
    return np.concatenate(pts), np.concatenate(nrm), np.concatenate(wts)


class _Scorer:
    """Outline support of many homographies at once on one reduced photo's gradient."""

    def __init__(self, gx: np.ndarray, gy: np.ndarray, noise: float, blank: BlankSpec):
        self.gx, self.gy, self.noise = gx, gy, noise
        self.h, self.w = gx.shape
        self.pts, self.nrm, wts = outline_model(blank)
        self.wts = wts[::BAND_STEPS]
        self.pts_n = self.pts + 0.05 * self.nrm
        self.total = float(self.wts[self.wts > 0].sum())
        self.ends = np.array([[0.0, blank.width / 2], [blank.length, blank.width / 2]])
        # cap a sample's support at a strong edge of this photo (texture is below it)
        mag = np.hypot(gx, gy)
        self.cap = float(max(np.percentile(mag, 97) / noise, 3.0))

    def _map(self, Hs: np.ndarray, pts: np.ndarray) -> np.ndarray:
        q = np.einsum("mij,nj->mni", Hs[:, :, :2], pts) + Hs[:, None, :, 2]
        return q[..., :2] / q[..., 2:3]

    def score(self, Hs: np.ndarray) -> np.ndarray:
        """(m,) support in 0..1 (share of the capped maximum) of (m, 3, 3) homographies mm → px."""
        a = self._map(Hs, self.pts)
        b = self._map(Hs, self.pts_n)
        d = b - a
        d /= np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
        x, y = a[..., 0], a[..., 1]
        inside = (x >= 0) & (y >= 0) & (x <= self.w - 1) & (y <= self.h - 1)
        xi = np.clip(np.rint(x).astype(np.intp), 0, self.w - 1)
        yi = np.clip(np.rint(y).astype(np.intp), 0, self.h - 1)
        gxs, gys = self.gx[yi, xi], self.gy[yi, xi]
        across = np.abs(gxs * d[..., 0] + gys * d[..., 1])
        along = np.abs(gxs * d[..., 1] - gys * d[..., 0])
        g = np.maximum(across - along, 0.0) / self.noise  # an edge running the model's way
        g = np.where(inside, np.minimum(g, self.cap), 0.0)
        g = g.reshape(len(Hs), -1, BAND_STEPS).max(axis=2)  # a band counts its strongest edge
        sc = (g * self.wts).sum(axis=1) / (self.cap * self.total)
        # an outline too small to be the blade (a blade is at least MIN_BLADE of the photo)
        ln = np.linalg.norm(self._map(Hs, self.ends)[:, 1] - self._map(Hs, self.ends)[:, 0], axis=-1)
        return np.where(ln >= MIN_BLADE * max(self.h, self.w), sc, -1.0)


def _gradients(small: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    blur = cv2.GaussianBlur(small, (0, 0), 1.2)
    gx = cv2.Sobel(blur, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(blur, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    # dilate the magnitude's support one pixel so a hypothesis a pixel off still sees its edge
    mag = np.hypot(gx, gy)
    noise = float(max(np.median(mag), 0.25))
    k = np.ones((3, 3), np.uint8)
    big = cv2.dilate(mag, k)
    take = mag < big
    # where a stronger neighbour exists use its gradient (nearest-maximum spreading)
    gxd = np.where(take, _dilate_signed(gx, mag, k), gx)
    gyd = np.where(take, _dilate_signed(gy, mag, k), gy)
    return gxd.astype(np.float32), gyd.astype(np.float32), noise


def _dilate_signed(g: np.ndarray, mag: np.ndarray, k: np.ndarray) -> np.ndarray:
    """The gradient component of the strongest 3x3 neighbour, per pixel."""
    best = mag.copy()
    out = g.copy()
    h, w = g.shape
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx == 0 and dy == 0:
                continue
            ms = np.zeros_like(mag)
            gs = np.zeros_like(g)
            ys = slice(max(dy, 0), h + min(dy, 0))
            yd = slice(max(-dy, 0), h + min(-dy, 0))
            xs = slice(max(dx, 0), w + min(dx, 0))
            xd = slice(max(-dx, 0), w + min(-dx, 0))
            ms[yd, xd] = mag[ys, xs]
            gs[yd, xd] = g[ys, xs]
            better = ms > best
            best = np.where(better, ms, best)
            out = np.where(better, gs, out)
    return out


def _lines(small: np.ndarray, mag_noise: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Merged straight lines: (p0, p1) end points (px, reduced photo), longest first."""
    u8 = np.clip(cv2.GaussianBlur(small, (0, 0), 1.0), 0, 255).astype(np.uint8)
    hi = float(np.clip(6 * mag_noise * 8, 20, 200))
    edges = cv2.Canny(u8, hi / 2.5, hi, L2gradient=True)
    side = max(small.shape)
    segs = cv2.HoughLinesP(edges, 1, np.pi / 360, threshold=30, minLineLength=int(0.05 * side), maxLineGap=4)
    if segs is None:
        return []
    segs = segs.reshape(-1, 4).astype(float)
    lens = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    order = np.argsort(-lens)
    used = np.zeros(len(segs), bool)
    out = []
    for i in order:
        if used[i]:
            continue
        p0, p1 = segs[i, :2], segs[i, 2:]
        u = (p1 - p0) / lens[i]
        n = np.array([-u[1], u[0]])
        pts = [p0, p1]
        for j in order:
            if used[j] or j == i:
                continue
            q0, q1 = segs[j, :2], segs[j, 2:]
            v = (q1 - q0) / lens[j]
            if abs(u @ v) < np.cos(np.radians(2.0)):
                continue
            if abs((q0 - p0) @ n) < 2.0 and abs((q1 - p0) @ n) < 2.0:
                pts += [q0, q1]
                used[j] = True
        used[i] = True
        pts = np.array(pts)
        t = (pts - p0) @ u
        out.append((p0 + t.min() * u, p0 + t.max() * u))
        if len(out) >= MAX_LINES:
            break
    return out


def _hypotheses(lines, blank: BlankSpec) -> np.ndarray:
    """(m, 4, 2) reduced-photo corners O, P, R, Q of parallelogram outlines along the lines."""
    ratio = blank.length / blank.width
    out, owner = [], []
    for li, (a, b) in enumerate(lines):
        ell = float(np.hypot(*(b - a)))
        for ends in ((a, b), (b, a)):  # which end is the shoulder
            s0, s1 = ends
            x = (s1 - s0) / ell
            # handedness: O, P, R must turn clockwise on screen (y down): cross(x, y) < 0
            y = np.array([x[1], -x[0]])
            if x[0] * y[1] - x[1] * y[0] > 0:
                y = -y
            for role in ("lower", "upper"):
                for d0 in np.linspace(-0.1, 0.1, 3):
                    for d1 in np.linspace(-0.1, 0.1, 3):
                        p0 = s0 + d0 * ell * x
                        p1 = s1 + d1 * ell * x
                        length = ell * (1 - d0 + d1)
                        for k in FORESHORTEN:
                            wpx = length / (ratio * k)
                            if role == "lower":
                                O, P = p0, p1
                                R, Q = p1 + wpx * y, p0 + wpx * y
                            else:
                                Q, R = p0, p1
                                O, P = p0 - wpx * y, p1 - wpx * y
                            out.append((O, P, R, Q))
                            owner.append(li)
    return np.array(out, float).reshape(-1, 4, 2), np.array(owner, int)


def _homs(frame: np.ndarray, quads: np.ndarray) -> np.ndarray:
    return np.array([homography(frame, q) for q in quads])


def _polish(scorer: _Scorer, frame: np.ndarray, quad: np.ndarray, side: float) -> tuple[np.ndarray, float]:
    """Coordinate descent on the eight corner coordinates, all moves of one step scored at once."""
    q = quad.copy()
    best = float(scorer.score(_homs(frame, q[None]))[0])
    for step in (0.01 * side, 0.005 * side, 0.0025 * side, 0.0012 * side, 0.0006 * side):
        for _ in range(6):
            cands = []
            for i in range(4):
                for j in range(2):
                    for s in (-step, step):
                        c = q.copy()
                        c[i, j] += s
                        cands.append(c)
            cands = np.array(cands)
            sc = scorer.score(_homs(frame, cands))
            k = int(np.argmax(sc))
            if sc[k] <= best + 1e-6:
                break
            best, q = float(sc[k]), cands[k]
    return q, best


def _is_different(qa: np.ndarray, qb: np.ndarray, tol: float) -> bool:
    return float(np.max(np.linalg.norm(qa - qb, axis=1))) > tol


def find_corners(image: np.ndarray, blank: BlankSpec, *, refine: bool = True) -> AutoCorners:
    """Propose O, P, R, Q (photo px) for a (h, w[, 3]) photo of a key of ``blank``.

    Raises ``ValueError`` when no straight edge long enough to be a blade is found at all.
    """
    gray = to_gray(image)
    H0, W0 = gray.shape
    f = min(1.0, WORK_SIDE / max(H0, W0))
    small = cv2.resize(gray, (max(1, round(W0 * f)), max(1, round(H0 * f))), interpolation=cv2.INTER_AREA) if f < 1 else gray
    fx, fy = small.shape[1] / W0, small.shape[0] / H0
    gx, gy, noise = _gradients(small)
    lines = _lines(small, noise)
    if not lines:
        raise ValueError("no straight edge in the photo is long enough to be a key's blade")
    frame = blade_frame(blank)
    scorer = _Scorer(gx, gy, noise, blank)
    quads, owner = _hypotheses(lines, blank)
    side = float(max(small.shape))
    scores = np.concatenate([scorer.score(_homs(frame, quads[i:i + 2000])) for i in range(0, len(quads), 2000)])
    order = np.argsort(-scores)
    picked, seen = [], set()
    for i in order:
        if owner[i] in seen:
            continue
        seen.add(owner[i])
        if all(_is_different(quads[i], quads[j], 0.02 * side) for j in picked):
            picked.append(i)
        if len(picked) >= TOP_POLISH:
            break
    polished = [_polish(scorer, frame, quads[i], side) for i in picked]
    polished.sort(key=lambda t: -t[1])
    best_q, best_s = polished[0]
    rival = max((s for q, s in polished[1:] if _is_different(q, best_q, 0.03 * side)), default=0.0)
    margin = (best_s - rival) / max(best_s, 1e-9)
    to_full = lambda p: ((p[0] + 0.5) / fx - 0.5, (p[1] + 0.5) / fy - 0.5)  # noqa: E731
    coarse = {n: tuple(map(float, to_full(best_q[i]))) for i, n in enumerate(CORNER_NAMES)}
    corners = dict(coarse)
    modes = dict.fromkeys(CORNER_NAMES, "coarse")
    sigma = dict.fromkeys(CORNER_NAMES, float("nan"))
    if refine:
        for _ in range(REFINE_PASSES):
            cr = refine_corners(gray, blank, corners)
            moved = max(cr.moved_px.values())
            corners, modes, sigma = cr.corners, cr.mode, cr.sigma_px
            if moved < 0.05:
                break
    m = float(np.clip(margin / MARGIN_FULL, 0.0, 1.0))
    confidence = {}
    for n in CORNER_NAMES:
        base = conf.corner_confidence(modes[n] == "intersection", sigma[n]) if modes[n] == "intersection" else 0.3
        confidence[n] = float(base * m)
    return AutoCorners(corners={n: (float(corners[n][0]), float(corners[n][1])) for n in CORNER_NAMES},
                       confidence=confidence, score=best_s, margin=float(margin), coarse=coarse,
                       modes=dict(modes), sigma_px=dict(sigma))

