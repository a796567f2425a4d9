"""Snap clicked corners and curve points to the photo's edges, with sub-pixel precision.

Corners are not refined one by one (a corner is where the image is least sure of itself): each
of the blade's four boundary lines is traced along its whole length and fitted as a straight
line (RANSAC, then weighted total least squares), and the corners are the lines' intersections.
The long lower edge, the upper edge's uncut runs, the tip and the handle's shoulder give many
hundreds of edge points each, so the corners land far closer than a click can.

Curves are refined point by point along the clicked polyline's normal in the blade frame of the
refined corners; where the edge is too weak (glare, low contrast, blur) or jumps away from its
neighbours (clutter), the click is kept and the span is reported.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from services.worker.vision.edges import (
    LineFit,
    apply_h,
    find_edges,
    fit_line,
    homography,
    intersect,
    to_gray,
)
from services.worker.vision.walls import wall_offsets
from shared.schemas.blank import BlankSpec, Cut

CORNER_NAMES = ("O", "P", "R", "Q")
LINE_OF = {"O": ("lower", "shoulder"), "P": ("lower", "tip"), "R": ("upper", "tip"), "Q": ("upper", "shoulder")}
SEARCH_PX = (6.0, 3.5)  # half-range of the corner line search, first and second pass
WALL_MIN_PX = 1.5  # a wall narrower than this merges with the face edge in the blur
LINE_MIN_SHARE = 0.5  # a boundary line must explain at least half the profiles that saw an edge
LINE_MAX_RMS_PX = 0.35  # ... and fit them this tightly; a mixture of face and wall edges does not
CLICK_SIGMA_PX = 1.0  # what a click is assumed to be worth, px
MAX_CORNER_MOVE_PX = 4.0  # a refined corner further than this from its click is not trusted
CURVE_SEARCH_PX = 4.5  # half-range of a curve point's search along its normal
CURVE_STEP_PX = 0.5  # spacing of refined points along a curve
WEAK_SNR = 5.0  # an edge weaker than this many noise levels is not an edge
FACE_SNR = 4.0  # a curve's face edge may be faint beside its wall: accept it from here, if consistent
FAINT_SNR = 2.5  # ... and anything above this, further in than the chosen edge, vetoes it
WEAK_REL = 0.25  # ... nor one weaker than this fraction of the curve's typical edge
JUMP_PX = 2.0  # a point this far from its neighbours' median offset is clutter
GAP_BRIDGE_MM = 0.8  # weak runs up to this long are bridged from their neighbours
END_MM = 0.3  # next to the shoulder and the tip other edges interfere: carry the offset on


def blade_frame(blank: BlankSpec) -> np.ndarray:
    """(4, 2) mm: O, P, R, Q."""
    L, w = blank.length, blank.width
    return np.array([[0.0, 0.0], [L, 0.0], [L, w], [0.0, w]])


def corners_array(corners: dict) -> np.ndarray:
    return np.array([corners[n] for n in CORNER_NAMES], dtype=float)


def px_per_mm(H: np.ndarray, blank: BlankSpec) -> float:
    """Mean scale of the blade in the photo (px/mm), from its four sides."""
    c = apply_h(H, blade_frame(blank))
    sides = np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)
    return float((sides[0] + sides[2]) / (2 * blank.length) * 0.5 + (sides[1] + sides[3]) / (2 * blank.width) * 0.5)


@dataclass
class LineReport:
    inliers: int
    candidates: int
    rms_px: float
    ok: bool

    @staticmethod
    def of(fit: LineFit | None) -> LineReport:
        if fit is None:
            return LineReport(0, 0, float("nan"), False)
        return LineReport(fit.inliers, fit.candidates, round(fit.rms, 4), fit.ok)


@dataclass
class CornerRefinement:
    """Refined corners (px) with what each rests on.

    ``sigma_px``: the estimated standard error of each refined corner from its two lines' fits
    (NaN where the click was kept); ``refined``: False where the click was kept.
    """

    corners: dict[str, tuple[float, float]]
    clicked: dict[str, tuple[float, float]]
    refined: dict[str, bool]
    moved_px: dict[str, float]
    sigma_px: dict[str, float]
    lines: dict[str, LineReport] = field(default_factory=dict)
    mode: dict[str, str] = field(default_factory=dict)  # "intersection" | "projected" | "click"


# Which way (along each boundary line's profile normal) the face lies.
FACE_SIDE = {"lower": +1.0, "upper": -1.0, "tip": -1.0, "shoulder": -1.0}


def _line_profiles(blank: BlankSpec, name: str, ds: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Base points (n, 2) mm, a shared unit normal, and the expected length (mm) of one edge."""
    L, w = blank.length, blank.width
    if name in ("lower", "upper"):
        xs = np.arange(0.3, L - 0.3, ds)
        y = 0.0 if name == "lower" else w
        return np.column_stack([xs, np.full_like(xs, y)]), np.array([0.0, 1.0]), L
    if name == "tip":
        ys = np.arange(0.1 * w, 0.9 * w, ds)
        return np.column_stack([np.full_like(ys, L), ys]), np.array([1.0, 0.0]), w
    # shoulder: only where the handle stands proud of the blade, near the blade
    over = (blank.handle.width - w) / 2
    if over < 0.6:
        return np.zeros((0, 2)), np.array([1.0, 0.0]), 0.0
    reach = min(over - 0.2, 3.0)
    lo = np.arange(-reach, -0.3, ds)
    hi = np.arange(w + 0.3, w + reach, ds)
    ys = np.concatenate([lo, hi])
    return np.column_stack([np.zeros_like(ys), ys]), np.array([1.0, 0.0]), 2 * (reach - 0.3)


def _trace_line(gray, H, blank, name, ppm, search_px, rng, noise=None) -> tuple[LineFit | None, float | None]:
    """Fit one boundary line; also returns the gradient noise measured (for the next pass)."""
    ds = 2.0 / ppm  # a profile every 2 px
    base, nrm, expected = _line_profiles(blank, name, ds)
    if len(base) < 4:
        return None, noise
    step = 0.5 / ppm
    hits = find_edges(gray, H, base, np.tile(nrm, (len(base), 1)), search_px / ppm, step, k=4, noise=noise, step_ratio=0.0)
    normals = np.tile(nrm, (len(base), 1))
    wall = wall_offsets(H, (gray.shape[1], gray.shape[0]), blank.thickness, base, normals)
    keep = _not_wall(hits.offset, wall, FACE_SIDE[name], ppm)
    hits.strength = np.where(keep, hits.strength, 0.0)
    off, st = hits.facemost(FACE_SIDE[name], WEAK_SNR * hits.noise)
    n = len(off)
    px = apply_h(H, base + np.nan_to_num(off)[:, None] * nrm)
    px[~np.isfinite(off)] = np.nan
    fit = fit_line(px, st, np.arange(n), tol=1.0, rng=rng)
    if fit is not None:
        fit.ok = (fit.inliers >= max(12, LINE_MIN_SHARE * fit.candidates)
                  and fit.spread >= 0.25 * expected * ppm and fit.rms <= LINE_MAX_RMS_PX)
    return fit, hits.noise


def _corner_sigma(fit: LineFit, corner: np.ndarray, pts_mu_dist: float) -> float:
    n = max(fit.inliers, 1)
    spread = max(fit.spread, 1e-6)
    return float(fit.rms * np.sqrt(1.0 / n + 12.0 * (pts_mu_dist / spread) ** 2 / n))


def refine_corners(
    image: np.ndarray, blank: BlankSpec, corners: dict, *, seed: int = 0
) -> CornerRefinement:
    """Refine the four clicked corners (px) to the intersections of the blade's edge lines."""
    gray = to_gray(image)
    clicked = {n: (float(corners[n][0]), float(corners[n][1])) for n in CORNER_NAMES}
    current = dict(clicked)
    rng = np.random.default_rng(seed)
    fits: dict[str, LineFit | None] = {}
    noise: dict[str, float | None] = dict.fromkeys(("lower", "upper", "tip", "shoulder"))
    modes: dict[str, str] = {}
    for search in SEARCH_PX:
        H = homography(blade_frame(blank), corners_array(current))
        ppm = px_per_mm(H, blank)
        for name in noise:
            fits[name], noise[name] = _trace_line(gray, H, blank, name, ppm, search, rng, noise[name])
        nxt = {}
        for c in CORNER_NAMES:
            lines = [fits[n] for n in LINE_OF[c]]
            good = [f for f in lines if f is not None and f.ok]
            click = np.array(clicked[c])
            p, how = None, "click"
            if len(good) == 2:
                p, how = intersect(good[0].abc, good[1].abc), "intersection"
            elif len(good) == 1:  # on the one trusted line, at the click's position along it
                a, b, cc = good[0].abc
                p, how = click - (a * click[0] + b * click[1] + cc) * np.array([a, b]), "projected"
            if p is None or np.hypot(*(p - click)) > MAX_CORNER_MOVE_PX:
                nxt[c], modes[c] = clicked[c], "click"
            else:
                nxt[c], modes[c] = (float(p[0]), float(p[1])), how
        current = nxt
    refined = {c: current[c] != clicked[c] for c in CORNER_NAMES}
    sigma = {}
    for c in CORNER_NAMES:
        if not refined[c]:
            sigma[c] = float("nan")
            continue
        if modes[c] == "projected":
            sigma[c] = CLICK_SIGMA_PX  # along the line the click's own error remains
            continue
        p = np.array(current[c])
        s2 = 0.0
        for ln in LINE_OF[c]:
            fit = fits[ln]
            # distance of the corner from the middle of the line's support, along the line
            s2 += _corner_sigma(fit, p, fit.spread / 2) ** 2
        sigma[c] = round(float(np.sqrt(s2)), 4)
    return CornerRefinement(
        corners=current,
        clicked=clicked,
        refined=refined,
        moved_px={c: round(float(np.hypot(current[c][0] - clicked[c][0], current[c][1] - clicked[c][1])), 3) for c in CORNER_NAMES},
        sigma_px=sigma,
        lines={n: LineReport.of(f) for n, f in fits.items()},
        mode=dict(modes),
    )


@dataclass
class CurveRefinement:
    """A curve snapped to the image: dense points (px) and where the click was kept instead.

    ``points_px`` (m, 2) photo px, ordered shoulder to tip; ``weak`` (m,) True where no usable
    edge was found (the clicked polyline is kept there); ``snr`` (m,) edge strength over noise;
    ``weak_spans_mm``: x ranges (blade frame, mm) of the kept clicks.
    """

    name: str
    points_px: np.ndarray
    weak: np.ndarray
    snr: np.ndarray
    weak_spans_mm: list[tuple[float, float]]
    median_snr: float

    @property
    def refined_fraction(self) -> float:
        return float(1.0 - self.weak.mean()) if len(self.weak) else 0.0


def densify(poly_mm: np.ndarray, ds: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``ds`` mm along a polyline (n, 2) mm, and their unit normals (+y side)."""
    seg = np.diff(poly_mm, axis=0)
    seglen = np.hypot(seg[:, 0], seg[:, 1])
    keep = np.concatenate([[True], seglen > 1e-9])
    poly_mm = poly_mm[keep]
    if len(poly_mm) < 2:
        return poly_mm, np.tile([0.0, 1.0], (len(poly_mm), 1))
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poly_mm, axis=0).T))])
    t = np.unique(np.concatenate([np.arange(0.0, s[-1], ds), [s[-1]]]))
    pts = np.column_stack([np.interp(t, s, poly_mm[:, 0]), np.interp(t, s, poly_mm[:, 1])])
    tan = np.gradient(pts, axis=0)
    r = 3  # smooth the direction over a few samples so a kink gets its bisector
    ker = np.ones(2 * r + 1) / (2 * r + 1)
    tan = np.column_stack([np.convolve(np.pad(tan[:, i], r, mode="edge"), ker, mode="valid") for i in range(2)])
    tan /= np.maximum(np.hypot(tan[:, 0], tan[:, 1]), 1e-12)[:, None]
    nrm = np.column_stack([-tan[:, 1], tan[:, 0]])
    return pts, nrm


def _rolling_median(v: np.ndarray, r: int) -> np.ndarray:
    pad = np.pad(v, r, mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * r + 1)
    with warnings.catch_warnings():  # an all-weak window is NaN on purpose
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(win, axis=1)


def _not_wall(off: np.ndarray, wall: np.ndarray, face: float, ppm: float) -> np.ndarray:
    """(n, k) True where a candidate offset (n, k) mm is not out at the visible wall's far edge.

    ``wall`` (n,) mm along the normal; the wall shows outside the face where ``-face * wall``
    is positive, and a candidate further out than half its width belongs to the wall.
    """
    out_wall = -face * wall  # mm, > 0: visible outside the face
    out_cand = -face * np.nan_to_num(off, nan=0.0)
    visible = out_wall[:, None] > WALL_MIN_PX / ppm
    return ~(visible & (out_cand > 0.5 * out_wall[:, None]))


def face_side(blank: BlankSpec, name: str) -> float:
    """+1 where the key's face lies on the +normal (+y) side of curve ``name``, else -1.

    An edge cut's upper curve has the blade below it; a double-edge lower curve has it above; a
    track's groove lies between its curves, so the face is below the lower and above the upper.
    """
    if blank.cut is Cut.track:
        return -1.0 if name == "lower" else +1.0
    return -1.0 if name == "upper" else +1.0


def snap_polyline(
    gray: np.ndarray, H: np.ndarray, poly_mm: np.ndarray, ppm: float, face: float = -1.0,
    search_px: float | None = None, length: float | None = None,
    size: tuple[int, int] | None = None, wall_depth: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Snap a polyline (n, 2) mm to its face edge along the normals (``face``: see face_side).

    Within ``END_MM`` of the shoulder (x = 0) and the tip (x = ``length``) other edges interfere:
    there the offset from the polyline of the nearest snapped point is carried on.
    With the photo's ``size`` (w, h) px and the wall's depth (mm), candidates beyond half the
    predicted width of the visible wall (``walls.wall_offsets``) are not the face edge.
    Returns the snapped points (m, 2) mm, a weak mask (m,), the SNR (m,), and the median SNR.
    """
    search_px = CURVE_SEARCH_PX if search_px is None else search_px
    base, nrm = densify(poly_mm, CURVE_STEP_PX / ppm)
    inside = base[:, 0] >= END_MM
    if length is not None:
        inside &= base[:, 0] <= length - END_MM
    hits = find_edges(gray, H, base, nrm, search_px / ppm, 0.5 / ppm, k=4)
    off, st = hits.offset.copy(), hits.strength.copy()
    snr = st / hits.noise
    fm_off, fm_st = hits.facemost(face, FACE_SNR * hits.noise)
    if size is not None and wall_depth > 0:
        wall_ok = _not_wall(fm_off[:, None], wall_offsets(H, size, wall_depth, base, nrm), face, ppm)[:, 0]
        fm_st = np.where(wall_ok, fm_st, 0.0)
    best = np.nan_to_num(fm_off)
    strong = fm_st >= FACE_SNR * hits.noise
    typical = float(np.median(fm_st[strong])) if strong.any() else 0.0
    inner = np.abs(np.nan_to_num(off, nan=np.inf)) <= (search_px - 1.5) / ppm  # not a window-edge artefact
    usable = (snr >= FACE_SNR) & (st >= WEAK_REL * typical) & np.isfinite(off) & inner
    # A faint edge further towards the face than a strong one means the strong one is a wall or
    # a shadow seen through a notch: then the face edge is too weak here to say, not the strong one.
    faint_off, _ = hits.facemost(face, FAINT_SNR * hits.noise, rel=0.0)
    outward = -face * (np.nan_to_num(off) - np.nan_to_num(faint_off)[:, None])
    usable &= outward <= 1.0 / ppm
    if size is not None and wall_depth > 0:
        usable &= _not_wall(off, wall_offsets(H, size, wall_depth, base, nrm), face, ppm)
    # Continuity: among usable candidates, take the one closest to the neighbours' consensus.
    r = 12  # samples either side (6 px): long enough to outvote clutter, short enough to bend
    cons = _rolling_median(np.where(strong, best, np.nan), r)
    cons = np.where(np.isfinite(cons), cons, 0.0)
    dist = np.where(usable, np.abs(np.nan_to_num(off) - cons[:, None]), np.inf)
    pick = np.argmin(dist, axis=1)
    rows = np.arange(len(base))
    chosen = off[rows, pick]
    ok = np.isfinite(dist[rows, pick]) & (dist[rows, pick] <= JUMP_PX / ppm) & inside
    final = np.where(ok, np.nan_to_num(chosen), 0.0)
    # Short gaps (a glint, the blur where the curve meets the handle) are bridged by
    # interpolating the neighbours' offsets from the polyline, which keeps the polyline's kinks;
    # long gaps keep the clicks.
    t_along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(base, axis=0).T))])
    bridged = ~ok & (_short_gaps(~ok, t_along, GAP_BRIDGE_MM) | ~inside)
    if ok.sum() >= 2 and bridged.any():
        final[bridged] = np.interp(t_along[bridged], t_along[ok], final[ok])
        ok = ok | bridged
    pts = base + final[:, None] * nrm
    s = np.where(ok, snr[rows, pick], snr[:, 0])
    med = float(np.median(s[ok] if ok.any() else snr[:, 0]))
    return pts, ~ok, s, med


def _short_gaps(mask: np.ndarray, t: np.ndarray, max_len: float) -> np.ndarray:
    """True on runs of ``mask`` shorter than ``max_len`` (in ``t`` units)."""
    out = np.zeros_like(mask)
    i, n = 0, len(mask)
    while i < n:
        if mask[i]:
            j = i
            while j + 1 < n and mask[j + 1]:
                j += 1
            if t[j] - t[i] <= max_len:
                out[i : j + 1] = True
            i = j + 1
        else:
            i += 1
    return out


def _spans(x: np.ndarray, mask: np.ndarray, min_len: float = 0.0) -> list[tuple[float, float]]:
    spans, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        if (not m or i == len(mask) - 1) and start is not None:
            end = i if m else i - 1
            if x[end] - x[start] >= min_len:
                spans.append((round(float(x[start]), 3), round(float(x[end]), 3)))
            start = None
    return spans


def refine_curve(
    image_or_gray: np.ndarray, blank: BlankSpec, corners: dict, name: str, clicks_px: np.ndarray
) -> CurveRefinement:
    """Snap one clicked curve (n, 2) px to the photo's edge, in the frame of ``corners`` (px)."""
    gray = to_gray(image_or_gray) if image_or_gray.dtype != np.float32 or image_or_gray.ndim == 3 else image_or_gray
    H = homography(blade_frame(blank), corners_array(corners))
    ppm = px_per_mm(H, blank)
    mm = apply_h(np.linalg.inv(H), np.asarray(clicks_px, dtype=float))
    mm = mm[np.argsort(mm[:, 0], kind="stable")]
    depth = blank.thickness - blank.rib_thickness if blank.cut is Cut.track else blank.thickness
    size = (gray.shape[1], gray.shape[0])
    pts, weak, snr, med = snap_polyline(gray, H, mm, ppm, face_side(blank, name), length=blank.length,
                                        size=size, wall_depth=depth)
    # Snapping along normals can fold a corner back on itself (x no longer increasing); the
    # pipeline orders points by x, so a fold would become a zig-zag: drop the folded points.
    keep = np.ones(len(pts), dtype=bool)
    if len(pts) > 1:
        prev = np.maximum.accumulate(pts[:, 0])
        keep[1:] = pts[1:, 0] > prev[:-1]
    pts, weak, snr = pts[keep], weak[keep], snr[keep]
    return CurveRefinement(
        name=name,
        points_px=apply_h(H, pts),
        weak=weak,
        snr=snr,
        weak_spans_mm=_spans(pts[:, 0], weak, min_len=0.1),
        median_snr=round(med, 2),
    )
