"""Snap clicked corners and curve points to the photo's edges, with sub-pixel precision.

Corners are not refined one by one (a corner is where the image is least sure of itself): each
of the blade's four boundary lines is traced along its whole length and fitted as a straight
line (RANSAC, then weighted total least squares), and the corners are the lines' intersections.
The long lower edge, the upper edge's uncut runs, the tip and the handle's shoulder give many
hundreds of edge points each, so the corners land far closer than a click can. A tip too faint
for its profiles one by one is found by summing them along candidate lines.

Curves are not refined point by point either: the clicked polyline is right up to the clicks'
own noise and straight between clicks (a flank, a root; dense clicks where it bends), so its
vertices are moved, together, to carry the edge found along each segment (a robust fit with
the clicks' noise as the prior). A spike of clutter, a glint or a shadow beside a few profiles
is outvoted by the rest of its segment; where a segment has no clear edge its vertices move only
with their neighbours and the span is reported as weak.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solveh_banded

from services.worker.vision.edges import (
    SATURATED,
    LineFit,
    apply_h,
    banded_step_edges,
    blur_sigma,
    find_edges,
    fit_line,
    gradient_profiles,
    homography,
    intersect,
    read_profiles,
    to_gray,
)
from services.worker.vision.walls import wall_offsets
from shared.schemas.blank import BlankSpec, Cut

CORNER_NAMES = ("O", "P", "R", "Q")
LINE_OF = {"O": ("lower", "shoulder"), "P": ("lower", "tip"), "R": ("upper", "tip"), "Q": ("upper", "shoulder")}
FAINT_LINES = ("tip",)  # the short end that often barely stands out; the long edges mislead when faint
FAINT_LINE_Z = 12.0  # a boundary found only by summing its profiles must stand this far out
FAINT_MAX_RMS_PX = 1.0  # ... its profiles' own peaks scatter about it at most this much
FAINT_MIN_SNR = 2.1  # ... and it is at least this many noise levels above the background
UNCUT_PX = 3.0  # a bitted edge is uncut where its clicked curve stays this close to it (three clicks sigma)
RUN_MIN_MM = 1.0  # an uncut run at least this long; shorter is the crest between two cuts
TIP_MARGIN_MM = 0.4  # the tip's profiles keep this far from where a curve meets it
TIP_END_MM = 0.15  # ... and this far from the long edges (their corner's blur), but at least
TIP_END_PX = 6.0  # ... this many px: a tip often stands out only over a short clean stretch next to a corner
SEARCH_PX = (6.0, 3.5)  # half-range of the corner line search, first and second pass
WALL_MIN_PX = 1.5  # a wall narrower than this merges with the face edge in the blur
LINE_MIN_SHARE = 0.5  # a boundary line must explain at least half the profiles that saw an edge
LINE_MAX_RMS_PX = 0.35  # ... and fit them this tightly; a mixture of face and wall edges does not
LOOSE_MAX_RMS_PX = 0.6  # a line this loose still places a corner along a trusted one ...
LOOSE_MIN_SHARE = 0.7  # ... when it explains at least this share of the profiles that saw an edge
LOOSE_MAX_REACH = 0.75  # ... and the corner is at most this many support lengths from its centre
CLICK_SIGMA_PX = 1.0  # what a click is assumed to be worth, px
CURVE_CLICK_SIGMA_PX = 1.5  # ... as the prior of a curve's vertices (people rarely click better; weaker lets the photo fix a 2-3 sigma click)
MAX_CORNER_MOVE_PX = 4.0  # a refined corner further than this from its click is not trusted
MAX_PROJECT_MOVE_PX = 2.5  # ... nor a click moved further than this across its one trusted line (2.5 sigma)
CURVE_SEARCH_PX = 4.5  # half-range of a curve profile's search along its segment's normal
CURVE_STEP_PX = 0.5  # spacing of profiles (and of the refined points) along a curve
WEAK_SNR = 5.0  # an edge weaker than this many noise levels is not an edge
FACE_SNR = 2.5  # a curve's face edge may be faint beside its wall: accept it from here, if consistent
END_MM = 0.15  # next to the shoulder and the tip other edges interfere: carry the lines on
CURVE_PASSES = 2  # the second pass looks again along the corrected segments' normals
CURVE_ORIENT_MIN = 0.6  # a curve's profile may be this far off its edge's normal (a click 3 px off)
MERGE_PX = 3.0  # clicks closer than this are one vertex
KINK_CLEAR_PX = 1.5  # no profile this close to a vertex: the blur rounds a kink
EDGE_SIGMA_PX = 0.35  # an edge's position on one profile, px (blur, noise, JPEG)
SNR_CAP = 12.0  # an edge this clear counts fully; a glint cannot outvote a flank
PATH_SIGMA_PX = 0.5  # a milled track's path: how much its curvature may change from click to click (scaled to px)
FIT_GATES_PX = (3.0, 2.0, 1.2)  # the candidates' distance gates, widest first
MIN_SUPPORT = 0.4  # a segment with fewer of its profiles on the fitted line is weak
CLEAR_SNR = 5.0  # ... and one whose edge is fainter than this on average
TRUST_SHARE = 0.6  # a segment whose fitted line explains fewer of its profiles than this ...
TRUST_RMS_PX = 0.5  # ... or explains them this loosely (two edges mixed) may not move a vertex ...
UNTRUSTED_MOVE_PX = CURVE_CLICK_SIGMA_PX  # ... further from its click than the clicks' prior sigma
TRUST_MIN_PROFILES = 5  # a segment with fewer profiles than this cannot be judged either way
MERGED_WALL_PX = 6.0  # a visible wall up to this wide merges with the face edge in the blur: fit both
AGREE_PX = 1.0  # a gradient peak this close to the modelled face edge marks the same edge
RUN_GAP_PX = 20.0  # a line's inliers this far apart along it form separate runs ...
RUN_AGREE_PX = 1.0  # ... and a run this far off its strongest run's own line (beyond that line's error) is another edge
BAND_MM = 0.12  # a shadow or narrow wall band this wide (mm) beside a face edge hides its inner edge from the ridge test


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
    mode: dict[str, str] = field(default_factory=dict)  # "intersection" | "loose" | "projected" | "click"


# Which way (along each boundary line's profile normal) the face lies.
FACE_SIDE = {"lower": +1.0, "upper": -1.0, "tip": -1.0, "shoulder": -1.0}


def line_profiles(blank: BlankSpec, name: str, ds: float, tip_face=None, ppm: float | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Base points (n, 2) mm, a shared unit normal, and the expected length (mm) of one edge.

    ``tip_face``: the (y0, y1) mm bands where the face reaches the tip (from the clicked
    curves): elsewhere the tip's profiles would see a cut's edge or a groove's floor.
    ``ppm``: the photo's scale; with it and ``tip_face`` the tip is searched up to ``TIP_END_MM``
    (at least ``TIP_END_PX``) from the long edges, otherwise from a tenth of the width.
    """
    L, w = blank.length, blank.width
    if name in ("lower", "upper"):
        xs = np.arange(0.3, L - 0.3, ds)
        y = 0.0 if name == "lower" else w
        return np.column_stack([xs, np.full_like(xs, y)]), np.array([0.0, 1.0]), L
    if name == "tip":
        # where the clicked curves say the face reaches the tip, up to the long edges; without
        # them a tenth of the width stays clear (a cut or a double edge's bitting may end there)
        m = 0.1 * w if ppm is None or tip_face is None else max(TIP_END_MM, TIP_END_PX / ppm)
        ys = np.arange(m, w - m, ds)
        if tip_face is not None:
            ys = ys[np.any([(ys >= a) & (ys <= b) for a, b in tip_face], axis=0)] if tip_face else ys[:0]
        return np.column_stack([np.full_like(ys, L), ys]), np.array([1.0, 0.0]), (len(ys) * ds if tip_face is not None else w)
    # shoulder: only where the handle stands proud of the blade, near the blade
    over = (blank.handle.width - w) / 2
    if over < 0.6:
        return np.zeros((0, 2)), np.array([1.0, 0.0]), 0.0
    reach = min(over - 0.2, 3.0)
    lo = np.arange(-reach, -0.3, ds)
    hi = np.arange(w + 0.3, w + reach, ds)
    ys = np.concatenate([lo, hi])
    return np.column_stack([np.zeros_like(ys), ys]), np.array([1.0, 0.0]), 2 * (reach - 0.3)


def trace_line(gray, H, blank, name, ppm, search_px, rng, noise=None, tip_face=None, runs=None) -> tuple[LineFit | None, float | None]:
    """Fit one boundary line; also returns the gradient noise measured (for the next pass).

    ``tip_face``: where the face reaches the tip (see ``line_profiles``); ``runs``: the (x0, x1)
    mm bands where a bitted long edge is uncut (from its clicked curve): elsewhere its profiles
    see a shallow cut's root, which can pull a line carried from a short run to the tip.
    The whole edge's profiles are still read (the gradient's noise is measured over them)."""
    ds = 2.0 / ppm  # a profile every 2 px
    base, nrm, expected = line_profiles(blank, name, ds, tip_face, ppm)
    if len(base) < 4:
        return None, noise
    step = 0.5 / ppm
    hits = find_edges(gray, H, base, np.tile(nrm, (len(base), 1)), search_px / ppm, step, k=4, noise=noise, step_ratio=0.0)
    normals = np.tile(nrm, (len(base), 1))
    wall = wall_offsets(H, (gray.shape[1], gray.shape[0]), blank.thickness, base, normals)
    keep = _not_wall(hits.offset, wall, FACE_SIDE[name], ppm)
    if runs:
        keep &= np.any([(base[:, 0] >= a) & (base[:, 0] <= b) for a, b in runs], axis=0)[:, None]
    hits.strength = np.where(keep, hits.strength, 0.0)
    off, st = hits.facemost(FACE_SIDE[name], WEAK_SNR * hits.noise)
    n = len(off)
    px = apply_h(H, base + np.nan_to_num(off)[:, None] * nrm)
    px[~np.isfinite(off)] = np.nan
    fit = fit_line(px, st, np.arange(n), tol=1.0, rng=rng)
    if fit is not None and name != "shoulder" and not runs:
        # (the shoulder's two runs are the handle's two sides; a bitted edge's uncut runs are
        # crests the cutter may have rounded or slanted, so its runs need not be collinear)
        fit = _one_edge(fit, px, st)
    if fit is not None:
        enough = fit.inliers >= max(12, LINE_MIN_SHARE * fit.candidates)
        supported = enough and fit.spread >= 0.25 * expected * ppm
        fit.ok = supported and fit.rms <= LINE_MAX_RMS_PX
        # a loose line places a corner only within its own support, so on a bitted edge it need
        # only span a quarter of the uncut runs it was traced on, not of the whole blade
        local = sum(min(b, blank.length) - max(a, 0.0) for a, b in runs) if runs else expected
        fit.loose = (enough and fit.spread >= 0.25 * min(local, expected) * ppm and fit.rms <= LOOSE_MAX_RMS_PX
                     and fit.inliers >= LOOSE_MIN_SHARE * fit.candidates)
    if (fit is None or not fit.ok) and name in FAINT_LINES:
        faint = _faint_line(gray, H, base, nrm, ppm, search_px, wall, FACE_SIDE[name])
        if faint is not None and faint.spread >= 0.25 * expected * ppm:
            fit = faint
    return fit, hits.noise


def _one_edge(fit: LineFit, px: np.ndarray, w: np.ndarray) -> LineFit:
    """The line refitted to its strongest run of inliers and the runs that agree with it.

    Where the face edge is clear over one stretch and an edge just outside it (a wall's far edge,
    the shadow's contact) over another, one line through both fits each run within the inlier
    band but is tilted: carried to a corner it misses by the two edges' gap (a track's upper edge:
    2.3 px at its tip). A run's own line shows it; a short run's own slope is too uncertain to
    judge the others, so they stay (its profiles' errors are not independent: a short run's
    scatter understates them, so each counts at least ``EDGE_SIGMA_PX``). ``px`` (n, 2) one candidate per profile, ``w`` (n,) weights.
    The refits draw from their own generator: the corners' other lines see the same draws."""
    rng = np.random.default_rng(len(px))
    d = px @ fit.abc[:2] + fit.abc[2]
    inl = np.flatnonzero(np.isfinite(d) & (np.abs(d) < 1.0) & (w > 0))
    along = px[inl] @ np.array([-fit.abc[1], fit.abc[0]])
    order = inl[np.argsort(along)]
    along = np.sort(along)
    run = np.r_[0, np.cumsum(np.diff(along) > RUN_GAP_PX)]
    if run[-1] == 0:
        return fit
    strongest = int(np.argmax(np.bincount(run, weights=w[order])))
    mine = order[run == strongest]
    own = fit_line(px[mine], w[mine], mine, tol=1.0, rng=rng)
    if own is None:
        return fit
    keep = [mine]
    for r in range(run[-1] + 1):
        if r == strongest:
            continue
        pts = order[run == r]
        off = float(np.median(px[pts] @ own.abc[:2] + own.abc[2]))
        reach = float(np.median(np.abs((px[pts] - own.centre) @ np.array([-own.abc[1], own.abc[0]]))))
        err = max(own.rms, EDGE_SIGMA_PX) * np.sqrt((1.0 + 12.0 * (reach / max(own.spread, 1e-6)) ** 2) / max(own.inliers, 1))
        if abs(off) <= max(RUN_AGREE_PX, 3.0 * err):
            keep.append(pts)
    if len(keep) == run[-1] + 1:
        return fit
    sel = np.concatenate(keep)
    out = fit_line(px[sel], w[sel], sel, tol=1.0, rng=rng) or own
    out.candidates = fit.candidates
    return out


def _faint_line(gray, H, base, nrm, ppm, search_px, wall, face) -> LineFit | None:
    """The straight edge along a boundary when no single profile sees it clearly (low contrast
    against the table, heavy blur): the line, over all profiles at once, along which the
    gradient is strongest (either polarity, so a face brighter than the table in one place and
    darker in another still counts). The sum over a hundred profiles lifts an edge of 2-3 noise
    levels per profile well clear of the noise. None when even the sum does not stand out.
    """
    normals = np.tile(nrm, (len(base), 1))
    t, prof, g, noise = gradient_profiles(gray, H, base, normals, search_px / ppm, 0.5 / ppm)
    a = np.abs(g)
    sat = prof >= SATURATED
    a[sat | np.roll(sat, 2, axis=1) | np.roll(sat, -2, axis=1)] = 0.0
    a[~_not_wall(np.broadcast_to(t, a.shape), wall, face, ppm)] = 0.0
    bg = float(np.median(a))
    along = (base - base[0]) @ np.array([-nrm[1], nrm[0]])
    u = along / along[-1] if abs(along[-1]) > 1e-9 else np.zeros(len(base))
    step = t[1] - t[0]
    reach = search_px - 1.5
    rows = np.arange(len(base))[:, None]

    def score(A, B):
        o = (A[None, :] * (1 - u)[:, None] + B[None, :] * u[:, None]) / ppm
        return read_profiles(a, t, step, o, rows).mean(axis=0)

    best = (0.0, 0.0)
    for grid in (np.arange(-reach, reach + 1e-9, 0.5), np.arange(-0.5, 0.5 + 1e-9, 0.1)):
        A, B = np.meshgrid(best[0] + grid, best[1] + grid, indexing="ij")
        sc = score(A.ravel(), B.ravel())
        k = int(np.argmax(sc))
        best, top = (float(A.ravel()[k]), float(B.ravel()[k])), float(sc[k])
    snr = (top - bg) / noise
    z = snr * np.sqrt(len(base))  # profiles 2 px apart: about independent
    if z < FAINT_LINE_Z or max(abs(best[0]), abs(best[1])) >= reach:
        return None
    ends = apply_h(H, np.array([base[0] + best[0] / ppm * nrm, base[-1] + best[1] / ppm * nrm]))
    d = ends[1] - ends[0]
    nn = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-12)
    # how well the profiles agree on it: each one's gradient peak within 1.5 px of the line
    line = (best[0] * (1 - u) + best[1] * u) / ppm
    near = np.abs(t[None, :] - line[:, None]) <= 1.5 / ppm
    peak = t[np.argmax(np.where(near, a, -1.0), axis=1)] - line
    rms = float(1.4826 * np.median(np.abs(peak)) * ppm)
    return LineFit(abc=np.array([nn[0], nn[1], -nn @ ends[0]]), inliers=len(base), candidates=len(base),
                   rms=max(rms, 0.1), spread=float(np.hypot(*d)), ok=rms <= FAINT_MAX_RMS_PX and snr >= FAINT_MIN_SNR)


def _corner_fit_sigma(fits: dict, c: str, p: np.ndarray) -> float:
    """The standard error (px) of corner ``c`` at ``p`` from its two trusted lines."""
    # distance of the corner from the middle of each line's support, along the line
    return float(np.sqrt(sum(_corner_sigma(fits[ln], p, fits[ln].spread / 2) ** 2 for ln in LINE_OF[c])))


def _within_support(fit: LineFit, p: np.ndarray) -> bool:
    """Whether ``p`` (px, on the line) lies within ``LOOSE_MAX_REACH`` of the line's support
    (its length from the inliers' centre; 0.5 is the support's end)."""
    if fit.centre is None:
        return False
    t = np.array([-fit.abc[1], fit.abc[0]])
    return abs(float((np.asarray(p) - fit.centre) @ t)) <= LOOSE_MAX_REACH * max(fit.spread, 1e-6)


def _corner_sigma(fit: LineFit, corner: np.ndarray, pts_mu_dist: float) -> float:
    n = max(fit.inliers, 1)
    spread = max(fit.spread, 1e-6)
    return float(fit.rms * np.sqrt(1.0 / n + 12.0 * (pts_mu_dist / spread) ** 2 / n))


def _tip_face(blank: BlankSpec, H: np.ndarray, curves: dict | None) -> list[tuple[float, float]] | None:
    """The bands of y (mm) where the face reaches the tip, from the clicked curves (px), with a
    margin for the clicks' noise and the blur; None without curves (the whole tip is searched)."""
    if not curves or any(curves.get(n) is None or len(curves[n]) < 2 for n in blank.cut.curves):
        return None
    inv = np.linalg.inv(H)
    at = {}
    for n in blank.cut.curves:
        mm = apply_h(inv, np.asarray(curves[n], float))
        mm = mm[np.argsort(mm[:, 0])]
        at[n] = float(np.interp(blank.length, mm[:, 0], mm[:, 1]))
    m, w = TIP_MARGIN_MM, blank.width
    if blank.cut is Cut.track:
        bands = [(0.0, at["lower"] - m), (at["upper"] + m, w)]
    elif blank.cut is Cut.double_edge:
        bands = [(at["lower"] + m, at["upper"] - m)]
    else:
        bands = [(0.0, at["upper"] - m)]
    return [(a, b) for a, b in bands if b - a > m]


def _uncut_runs(blank: BlankSpec, H: np.ndarray, curves: dict | None, name: str, ppm: float) -> list[tuple[float, float]] | None:
    """The (x0, x1) mm bands where the long edge ``name`` is not cut, from the clicked curve that
    bits it (px): where that curve stays within ``UNCUT_PX`` (three clicks' sigma) of the edge.
    None for an edge without bitting, or without curves (the whole edge is searched)."""
    bitted = {Cut.edge: ("upper",), Cut.double_edge: ("lower", "upper")}.get(blank.cut, ())
    if name not in bitted or not curves or curves.get(name) is None or len(curves[name]) < 2:
        return None
    mm = apply_h(np.linalg.inv(H), np.asarray(curves[name], float))
    mm = mm[np.argsort(mm[:, 0])]
    xs = np.arange(0.0, blank.length, 0.5 / ppm)
    y_edge = 0.0 if name == "lower" else blank.width
    flat = np.abs(np.interp(xs, mm[:, 0], mm[:, 1]) - y_edge) <= UNCUT_PX / ppm
    # a short run is the crest between two cuts (rounded or slanted by the cutter), not the edge
    runs = [(a, b) for a, b in _spans(xs, flat) if b - a >= RUN_MIN_MM]
    # a curve that never meets the edge (its uncut level lies off it): nothing to go by
    return runs or None


def refine_corners(
    image: np.ndarray, blank: BlankSpec, corners: dict, *, seed: int = 0, curves: dict | None = None
) -> CornerRefinement:
    """Refine the four clicked corners (px) to the intersections of the blade's edge lines.

    ``curves`` (the clicked curves, px, by name) tell where the face reaches the tip; without
    them the whole tip is searched."""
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
            face = _tip_face(blank, H, curves) if name == "tip" else None
            runs = _uncut_runs(blank, H, curves, name, ppm)
            fits[name], noise[name] = trace_line(gray, H, blank, name, ppm, search, rng, noise[name], face, runs)
        nxt = {}
        for c in CORNER_NAMES:
            lines = [fits[n] for n in LINE_OF[c]]
            good = [f for f in lines if f is not None and f.ok]
            click = np.array(clicked[c])
            p, how = None, "click"
            loose = [f for f in lines if f is not None and not f.ok and f.loose]
            if len(good) == 2:
                p, how = intersect(good[0].abc, good[1].abc), "intersection"
            elif len(loose) == 2:  # two loose lines, each at the corner within its own support
                q = intersect(loose[0].abc, loose[1].abc)
                if q is not None and all(_within_support(f, q) for f in loose):
                    p, how = q, "loose"
            elif len(good) == 1:  # on the one trusted line, at the click's position along it
                a, b, cc = good[0].abc
                p, how = click - (a * click[0] + b * click[1] + cc) * np.array([a, b]), "projected"
                # ... or where the other line, consistent but loose, crosses it: far closer than the
                # click along it (development and validation photos, 85 such corners: 0.18 px median
                # against 0.66), but only within its own support: carried past it, its slope error
                # grows (a short uncut run of an upper edge missed the tip's corner by 1-3 px)
                q = intersect(good[0].abc, loose[0].abc) if loose else None
                if q is not None and np.hypot(*(q - click)) <= MAX_CORNER_MOVE_PX and _within_support(loose[0], q):
                    p, how = q, "loose"
            limit = MAX_CORNER_MOVE_PX if how in ("intersection", "loose") else MAX_PROJECT_MOVE_PX
            if p is None or np.hypot(*(p - click)) > limit:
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
        if modes[c] == "loose":  # the loose lines' scatter (they may be biased), not their rms / sqrt(n)
            loose_rms = [f.rms for f in (fits[n] for n in LINE_OF[c]) if f is not None and not f.ok]
            sigma[c] = round(float(np.sqrt(np.sum(np.square(loose_rms)))), 4)
            continue
        sigma[c] = round(_corner_fit_sigma(fits, c, np.array(current[c])), 4)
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


def _vertices(poly_mm: np.ndarray, merge: float = 0.0) -> np.ndarray:
    """The polyline's vertices, with consecutive ones closer than ``merge`` mm replaced by their
    mean: two clicks a pixel or two apart say nothing about the direction between them (the
    clicks' noise does), and a segment that short has no profiles to correct it."""
    v = [np.asarray(p, float) for p in poly_mm]
    groups = [[v[0]]] if v else []
    for p in v[1:]:
        if np.hypot(*(p - np.mean(groups[-1], axis=0))) <= max(merge, 1e-9):
            groups[-1].append(p)
        else:
            groups.append([p])
    out = np.array([np.mean(g, axis=0) for g in groups]) if groups else np.zeros((0, 2))
    # the curve's own ends stay where they were clicked
    if len(groups) > 1 and len(v) > 1:
        if len(groups[0]) > 1:
            out = np.vstack([v[0], out[1:]]) if np.hypot(*(v[0] - out[1])) > max(merge, 1e-9) else out
        if len(groups[-1]) > 1:
            out = np.vstack([out[:-1], v[-1]]) if np.hypot(*(v[-1] - out[-2])) > max(merge, 1e-9) else out
    return out


def _segment_samples(v: np.ndarray, ds: float, clear: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample points every ``ds`` mm along each segment of ``v`` (k, 2), ``clear`` mm (at most a
    quarter of the segment) short of its ends, where the blur rounds a kink.

    Returns points (n, 2), the segment's unit normal (+y side) per point (n, 2), the segment index
    (n,) and the parameter along it (n,) in (0, 1).
    """
    pts, nrm, seg, par = [], [], [], []
    for j in range(len(v) - 1):
        d = v[j + 1] - v[j]
        L = float(np.hypot(*d))
        c = min(clear, 0.25 * L)
        s = np.arange(c, L - c + 1e-12, ds) if L - 2 * c > 0 else np.array([L / 2])
        u = s / L
        pts.append(v[j] + u[:, None] * d)
        n = np.array([-d[1], d[0]]) / L
        nrm.append(np.tile(n, (len(u), 1)))
        seg.append(np.full(len(u), j))
        par.append(u)
    return np.concatenate(pts), np.concatenate(nrm), np.concatenate(seg), np.concatenate(par)


def path_roughness(v_px: np.ndarray) -> np.ndarray:
    """(k - 3, k) linear map from a polyline's vertices (one coordinate, px) to how its
    curvature vector changes from vertex to vertex, scaled to px: zero on a straight line
    whatever the spacing of the vertices, nearly so on an arc (the normal's own turn reads about
    h^3 / R^2 for vertices h apart on a radius R: 0.1-0.3 px for a track's bends).

    One vertex pushed ``e`` px off a smooth, evenly clicked path reads about ``3 e`` on each of
    its two neighbouring rows: the zig-zag of clicks' noise, which a milled path does not have.
    """
    k = len(v_px)
    h = np.maximum(np.hypot(*np.diff(v_px, axis=0).T), 1e-6)  # segment lengths, fixed at the current vertices
    T = np.zeros((k - 1, k))
    T[np.arange(k - 1), np.arange(k - 1)] = -1.0 / h
    T[np.arange(k - 1), np.arange(1, k)] = 1.0 / h
    m = 0.5 * (h[:-1] + h[1:])
    K = (T[1:] - T[:-1]) / m[:, None]  # curvature at the interior vertices
    s = 0.5 * (m[:-1] + m[1:])
    return (K[1:] - K[:-1]) * (s**2)[:, None]


def _fit_vertices(off, snr, seg, par, nrm, k, ppm, usable, inside, gates=FIT_GATES_PX, moved=None, path=None):
    """Per-vertex corrections (k, 2) mm of a polyline from candidate edges along its segments.

    The clicked polyline is right up to the clicks' own noise; between two clicks the edge is
    straight (a flank, a root) or gently curved where the clicks are dense. So the edge is
    modelled as the same polyline with every vertex moved: each profile votes, through its
    segment's two vertices, for the candidate nearest the current model (Tukey-weighted by its
    distance, capped SNR-weighted), and a Gaussian prior of the clicks' sigma keeps every vertex
    where the photo says nothing (and the along-line component on straight runs). A spike, a
    shadow beside a few profiles or a gap cannot bend the line: the rest of the segment outvotes it.
    Returns the corrections, the (n,) residual (px) of each profile's chosen candidate (NaN
    where none is within the last gate) and its SNR (0 where none). ``moved`` (k, 2) mm: how
    far the vertices already are from their clicks (the prior stays centred on the clicks).
    ``path`` (k, 2) mm: the current vertices of a curve known to be smooth (a milled track): the
    change of its curvature from vertex to vertex is then held to ``PATH_SIGMA_PX`` as well, so
    where the photo says little the clicks' zig-zag is averaged out instead of kept.
    """
    n = len(seg)
    offp = off * ppm  # px
    # model offset of profile i: nrm_i . ((1 - u) d_j + u d_{j+1}), over columns [dx_j, dy_j]:
    # each profile touches four unknowns, so the normal equations are built from 4x4 blocks
    coef = np.column_stack([(1 - par) * nrm[:, 0], (1 - par) * nrm[:, 1], par * nrm[:, 0], par * nrm[:, 1]])
    cols = 2 * seg[:, None] + np.arange(4)[None, :]
    rows = np.arange(n)
    d0 = np.zeros(2 * k) if moved is None else np.asarray(moved, float).reshape(-1) * ppm
    # the priors as M0 d = r0: back towards the clicks, and (a track) towards a smooth path
    M0 = (EDGE_SIGMA_PX / CURVE_CLICK_SIGMA_PX) ** 2 * np.eye(2 * k)
    r0 = -M0 @ d0
    half = 3
    if path is not None and k >= 4:
        p = np.asarray(path, float) * ppm
        A = path_roughness(p)
        # A^T A from A's four bands (row r touches vertices r .. r + 3; a dense product is slow here)
        r = np.arange(k - 3)
        C = np.stack([A[r, r + c] for c in range(4)], axis=1)
        idx = r[:, None] + np.arange(4)[None, :]
        AA = np.zeros((k, k))
        np.add.at(AA, (idx[:, :, None], idx[:, None, :]), C[:, :, None] * C[:, None, :])
        AA *= (EDGE_SIGMA_PX / PATH_SIGMA_PX) ** 2
        S = np.zeros((2 * k, 2 * k))
        S[0::2, 0::2] = AA
        S[1::2, 1::2] = AA
        M0 += S
        r0 -= S @ p.reshape(-1)  # the roughness is of the moved path (p + d), not of the correction
        half = 7  # the roughness couples four consecutive vertices
    wsnr = (np.minimum(np.nan_to_num(snr), SNR_CAP) / SNR_CAP) ** 2  # position variance ~ 1 / SNR^2
    d = np.zeros(2 * k)  # px
    resid = np.full(n, np.nan)
    cand = np.where(usable, offp, np.nan)
    def model_of(d):
        return (coef * d[cols]).sum(axis=1)

    for gate in gates:
        for _ in range(2):
            model = model_of(d)
            dist = np.abs(np.nan_to_num(cand, nan=np.inf) - model[:, None])
            j = np.argmin(dist, axis=1)
            r = cand[rows, j] - model
            ok = np.isfinite(r) & (np.abs(np.nan_to_num(r, nan=np.inf)) < gate)
            # a segment moves its vertices only when most of its profiles agree on the edge
            share = np.bincount(seg, weights=ok, minlength=k - 1) / np.maximum(np.bincount(seg, weights=inside, minlength=k - 1), 1)
            ok &= share[seg] >= MIN_SUPPORT
            w = np.where(ok, wsnr[rows, j] * (1 - (np.nan_to_num(r) / gate) ** 2) ** 2, 0.0)
            M = M0.copy()
            np.add.at(M, (cols[:, :, None], cols[:, None, :]), w[:, None, None] * coef[:, :, None] * coef[:, None, :])
            rhs = np.bincount(cols.ravel(), weights=(w * np.where(ok, cand[rows, j], 0.0))[:, None].repeat(4, 1).ravel() * coef.ravel(),
                              minlength=2 * k) + r0
            d = _solve_banded(M, rhs, half)
        resid = np.where(ok, cand[rows, j] - model_of(d), np.nan)
    return d.reshape(k, 2) / ppm, resid, np.where(ok, snr[rows, j], 0.0)


def _solve_banded(M: np.ndarray, rhs: np.ndarray, half: int = 3) -> np.ndarray:
    """Solve ``M d = rhs`` for the symmetric positive definite ``M`` whose entries vanish beyond
    ``half`` off the diagonal (a vertex only meets its neighbours), in O(n)."""
    n = len(M)
    ab = np.zeros((half + 1, n))
    for k in range(half + 1):
        ab[half - k, k:] = np.diagonal(M, k)
    return solveh_banded(ab, rhs)


def snap_polyline(
    gray: np.ndarray, H: np.ndarray, poly_mm: np.ndarray, ppm: float, face: float = -1.0,
    search_px: float | None = None, length: float | None = None,
    size: tuple[int, int] | None = None, wall_depth: float = 0.0, smooth: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Snap a polyline (n, 2) mm, ordered by x, to its face edge (``face``: see face_side).

    Its vertices are moved (``_fit_vertices``) to fit the edge found along its segments' normals;
    within ``END_MM`` of the shoulder (x = 0) and the tip (x = ``length``) other edges interfere,
    so no profile is taken there and the end segments' lines are carried on.
    With the photo's ``size`` (w, h) px and the wall's depth (mm), candidates beyond half the
    predicted width of the visible wall (``walls.wall_offsets``) are not the face edge.
    ``smooth``: the edge is a smooth path (a milled track), not straight runs between kinks.
    Returns the snapped polyline densely (m, 2) mm, a weak mask (m,) (no support nearby: the
    clicked polyline, moved only with its neighbours), the SNR (m,), and the median SNR.
    """
    search_px = CURVE_SEARCH_PX if search_px is None else search_px
    v = _vertices(np.asarray(poly_mm, float), MERGE_PX / ppm)
    if len(v) < 2:
        return v, np.ones(len(v), bool), np.zeros(len(v)), 0.0
    vv = v.copy()
    sigma = None
    for _ in range(CURVE_PASSES):  # the second pass searches along the corrected segments' normals
        base, nrm, seg, par = _segment_samples(vv, CURVE_STEP_PX / ppm, KINK_CLEAR_PX / ppm)
        inside = base[:, 0] >= END_MM
        if length is not None:
            inside &= base[:, 0] <= length - END_MM
        hits = find_edges(gray, H, base, nrm, search_px / ppm, 0.5 / ppm, k=4, orient_min=CURVE_ORIENT_MIN,
                          band=(face, BAND_MM))
        off, st = hits.offset, hits.strength
        snr = st / hits.noise
        usable = (snr >= FACE_SNR) & np.isfinite(off) & inside[:, None]
        usable &= np.abs(np.nan_to_num(off, nan=np.inf)) <= (search_px - 1.5) / ppm  # not the window's rim
        if size is not None and wall_depth > 0:
            wall = wall_offsets(H, size, wall_depth, base, nrm)
            usable &= _not_wall(off, wall, face, ppm)
            band = -face * wall * ppm  # px the wall shows outside the face
            merged = (band >= WALL_MIN_PX) & (band <= MERGED_WALL_PX) & inside
            if merged.any():
                if sigma is None:
                    sigma = blur_sigma(gray, H, base[inside], nrm[inside], search_px / ppm, 0.5 / ppm, ppm)
                mo = np.full(len(base), np.nan)
                if np.isfinite(sigma):
                    mo[merged], _ = banded_step_edges(gray, H, base[merged], nrm[merged], search_px / ppm, 0.5 / ppm,
                                                      face, band[merged], sigma, ppm)
                ok = np.isfinite(mo) & (np.abs(mo) <= (search_px - 1.5) / ppm)
                # where a gradient peak already marks the modelled edge, the peak is the sharper measure;
                # the model's edge counts as strong as the staircase's clearest peak (none: no candidate)
                ok &= ~(usable & (np.abs(np.nan_to_num(off, nan=np.inf) - mo[:, None]) * ppm <= AGREE_PX)).any(axis=1)
                off = np.column_stack([off, mo])
                snr = np.column_stack([snr, np.where(ok, np.nanmax(np.where(usable, snr, np.nan), axis=1, initial=0.0), 0.0)])
                usable = np.column_stack([usable, ok & (snr[:, -1] >= FACE_SNR)])
        corr, resid, chosen_snr = _fit_vertices(off, snr, seg, par, nrm, len(v), ppm, usable, inside, moved=vv - v,
                                                path=vv if smooth else None)
        vv = vv + corr
    if not np.isfinite(resid).any():  # nothing to go by: the clicks as they were
        pts, _ = densify(np.asarray(poly_mm, float), CURVE_STEP_PX / ppm)
        return pts, np.ones(len(pts), bool), np.zeros(len(pts)), 0.0
    vv = _hold_unsupported(v, vv, seg, par, nrm, np.isfinite(resid), inside)
    vv = _limit_untrusted(v, vv, seg, resid, inside, ppm)
    vv = _extend_ends(vv, length)
    # support per segment: the share of its profiles with an edge on the fitted line
    hit = np.isfinite(resid)
    nseg = len(v) - 1
    cnt = np.bincount(seg, weights=inside.astype(float), minlength=nseg)
    good = np.bincount(seg, weights=hit.astype(float), minlength=nseg)
    share = np.where(cnt > 0, good / np.maximum(cnt, 1), np.nan)
    seg_snr = np.bincount(seg, weights=chosen_snr, minlength=nseg)
    mean_snr = seg_snr / np.maximum(good, 1)
    pts, pseg = _resample(vv, CURVE_STEP_PX / ppm)
    # weak: too few of its profiles on the line, or an edge too faint to be sure it is the face's
    # (the line is still followed, but the curve there is only about as good as the clicks);
    # a segment entirely within the ends' zones takes its neighbours' verdict
    clear = np.where(np.isfinite(share), ((share >= MIN_SUPPORT) & (mean_snr >= CLEAR_SNR)).astype(float), np.nan)
    weak = _fill_nan(clear)[pseg] < 0.5
    s = mean_snr[pseg]
    med = float(np.median(s[~weak])) if (~weak).any() else float(np.median(np.nan_to_num(snr[:, 0])))
    return pts, weak, s, med




def _hold_unsupported(v, vv, seg, par, nrm, hit, inside):
    """Vertices next to a segment with no edge evidence, moved only as far as their other
    segment's last profile with evidence says (no extrapolation past the data).

    Such a vertex is fixed by one segment's fitted line carried to its end, where the line's
    slope error and the blur of the kink weigh most (development photos: 2-3.5 px spikes at a
    vertex between a flank with a glint and a short unseen root)."""
    k = len(v)
    nseg = k - 1
    cnt = np.bincount(seg, weights=hit.astype(float), minlength=nseg)
    tot = np.bincount(seg, weights=inside.astype(float), minlength=nseg)
    bare = (cnt == 0) & (tot > 0)
    d = vv - v
    out = vv.copy()
    for j in range(k):
        left, right = j - 1, j  # segments before and after vertex j
        for own, other, first in ((right, left, True), (left, right, False)):
            if not (0 <= own < nseg and 0 <= other < nseg and bare[other] and cnt[own] > 0):
                continue
            idx = np.nonzero((seg == own) & hit)[0]
            i = idx[np.argmin(par[idx])] if first else idx[np.argmax(par[idx])]
            n = nrm[i]
            u = par[i]
            a, b = (j, j + 1) if first else (j - 1, j)
            at_data = n @ ((1 - u) * d[a] + u * d[b])
            at_vertex = n @ d[j]
            if abs(at_vertex) > abs(at_data):  # only ever hold back, never push further
                out[j] = vv[j] + (at_data - at_vertex) * n
    return out


def _limit_untrusted(v, vv, seg, resid, inside, ppm):
    """Vertices next to a segment whose evidence is weak or self-contradictory, moved at most
    ``UNTRUSTED_MOVE_PX`` from their clicks.

    Such a segment (at least ``TRUST_MIN_PROFILES`` profiles, some with an edge, but under
    ``TRUST_SHARE`` of them on its line or their residuals over ``TRUST_RMS_PX`` rms: a face edge
    mixed with a wall or shadow edge) still pulls its vertices as hard as a clean one, since a
    handful of profiles outweighs the clicks' prior; a move beyond the prior's sigma is then as
    likely the wrong edge as a bad click (development photos: 1.8-2.8 px moves the wrong way at
    such vertices were the worst points of the curves that ended worse than their clicks)."""
    nseg = len(v) - 1
    hit = np.isfinite(resid)
    tot = np.bincount(seg, weights=inside.astype(float), minlength=nseg)
    cnt = np.bincount(seg, weights=hit.astype(float), minlength=nseg)
    ss = np.bincount(seg, weights=np.where(hit, np.nan_to_num(resid) ** 2, 0.0), minlength=nseg)
    rms = np.sqrt(ss / np.maximum(cnt, 1))
    share = cnt / np.maximum(tot, 1)
    # a segment without any evidence is _hold_unsupported's: its vertex follows the other segment's data
    untrusted = (tot >= TRUST_MIN_PROFILES) & (cnt > 0) & ((share < TRUST_SHARE) | (rms > TRUST_RMS_PX))
    near = np.zeros(len(v), bool)
    near[:-1] |= untrusted
    near[1:] |= untrusted
    d = vv - v
    move = np.hypot(d[:, 0], d[:, 1]) * ppm
    scale = np.where(near & (move > UNTRUSTED_MOVE_PX), UNTRUSTED_MOVE_PX / np.maximum(move, 1e-12), 1.0)
    return v + d * scale[:, None]


def _fill_nan(v: np.ndarray) -> np.ndarray:
    ok = np.isfinite(v)
    if not ok.any():
        return np.zeros_like(v)
    i = np.arange(len(v))
    return np.interp(i, i[ok], v[ok])


def _extend_ends(v: np.ndarray, length: float | None) -> np.ndarray:
    """Slide the end vertices along their segments to x = 0 and x = ``length`` (the curve runs
    from the shoulder to the tip; a click's error along a shallow end segment is only noise)."""
    v = v.copy()
    for end, nb, x_end in ((0, 1, 0.0), (-1, -2, length)):
        if x_end is None:
            continue
        d = v[end] - v[nb]
        if abs(d[0]) > 1e-9 and abs(d[1] / d[0]) < 1.0:
            v[end] = v[nb] + d * (x_end - v[nb][0]) / d[0]
    return v


def _resample(v: np.ndarray, ds: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``ds`` mm along the polyline ``v`` (vertices included), and their segment."""
    pts, seg = [], []
    for j in range(len(v) - 1):
        L = float(np.hypot(*(v[j + 1] - v[j])))
        u = np.arange(0.0, 1.0, ds / L) if L > ds else np.array([0.0])
        pts.append(v[j] + u[:, None] * (v[j + 1] - v[j]))
        seg.append(np.full(len(u), j))
    pts.append(v[-1:])
    seg.append([len(v) - 2])
    return np.concatenate(pts), np.concatenate(seg).astype(int)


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
                                        size=size, wall_depth=depth, smooth=blank.cut is Cut.track)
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
