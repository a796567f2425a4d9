"""Automatic corners: find the blade's O, P, R, Q in a photo from the blank alone.

Four stages, coarse to fine, each on the resolution its question needs:

1. **Search** (``bladefind.search``, photo reduced to ``bladefind.WORK_SIDE`` px): blade
   outlines along the photo's long straight lines, scored exhaustively by the blank's
   proportions (a strip of the blade's length:width that ends in a tip and starts at a handle
   proud of it on both sides, with the blade's material unlike the table beside it and beyond
   its tip).
2. **Rescore** (``bladefind.rescore``, ``MID_SIDE`` px): the best few outlines searched again
   pixel by pixel around themselves; the best one's lead over the best different one is the
   ``margin``.
3. **Silhouette** (``keymask``, on the ``MID_SIDE`` photo): a GrabCut key/table segmentation
   seeded by the best outline moves its long edges to where the key's material ends (an edge
   snapped to a groove's wall comes back to the blade's own), each only where the key's share
   drops clearly there.
4. **Fine** (photo reduced to at most ``FINE_SIDE`` px): each boundary line (lower and upper
   edge, tip, the handle's proud shoulder) is traced across its length and fitted as a
   straight line, keeping the outermost strong one (inside its outline a key has straight
   edges too: a groove's walls, warding grooves), so the outline lands on the key's
   silhouette; then, from the camera the outline implies (``walls``), each line is re-traced
   over the predicted side wall keeping the face's edge (``refine``'s line tracer; a line only
   an earlier pass's camera let it trace is kept where the camera believes it), and
   ``refine_corners`` polishes (``improve_annotations`` refines the proposal again on the full
   photo).

A coded upper edge is straight for a few mm next to the shoulder (its place) and again where
the last cut has risen back before the tip: it is turned about the first stretch onto the
second (its direction), after the silhouette trace and again once the face pass has placed
the tip. Where a track's groove runs out at the tip, the tip's face edge is taken beside the
groove, not the wall's far edge that the groove's profiles see.

The camera (``camera_check``) repairs one line twice: a silhouette outline no centred camera
sees as the blank's rectangle gets each of its lines searched again over a wide band (the
others kept) and takes the photo's straight edge with which the camera believes it (a lower
edge on a shadow, a tip on a groove's end); a face outline whose aspect is still ~1 % off gets
its tip and shoulder tried against the straight edges just beside them (a handle wall's far
edge, a groove's end), kept only where the camera fits clearly better. A face outline the
camera does not believe at all gets its upper edge tried back on the silhouette's (a face pass
stepped in onto a warding groove's edge) and, for a coded edge, turned onto the tip stretch's
faint edges; the upper edge's turn on the face outline is refused where the camera rejects it.

Confidence per corner: the corner refinement's (an intersection of two trusted lines, its
sigma), times ``margin / MARGIN_FULL`` (capped at 1): only a clear winner is trusted; halved
when a centred camera sees the outline square but with another aspect than the blank's
(``camera_check``; its fit is reported under ``camera``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from services.worker.bitting.snap import flank_slope
from services.worker.vision import bladefind, camera_check, keymask
from services.worker.vision import confidence as conf
from services.worker.vision import refine as rf
from services.worker.vision.edges import (
    apply_h,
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

CORNER_NAMES = rf.CORNER_NAMES
MID_SIDE = 800  # longest side (px) of the photo the outlines are rescored on
VERIFY_TOP = 8  # coarse outlines rescored
WIDE_SEARCH = (0.2, 0.05)  # half-range of the full-resolution line search, of the blade's width
OUTER_LINES = 3  # straight edges sought near each boundary line (the outermost strong one is kept)
RANSAC_ITER = 60
MAX_TURN_DEG = 10.0  # a boundary line found further than this from the outline's direction is another edge
SHOULDER_REACH = 0.35  # of the handle's overhang: the straight part of a shoulder beside the blade
FACE_PASSES = 3  # face passes from the silhouette, each with the camera of the previous face
WALL_REACH = 0.7  # of the blade's thickness: the widest wall the face pass reaches over (tilt ~35 deg)
WALL_MAX = 1.0  # of the blade's thickness: the widest wall believed (tilt 45 deg)
WALL_MIN_PX = 1.5  # a wall narrower than this needs no face pass (it merges with the face edge)
TIP_FACE_SHARE = 0.25  # of the tip's profiles: the face beside a groove's run-out must still explain this many
FINE_SIDE = 2000  # longest side (px) the silhouette and the face pass are traced on
REFINE_PASSES = 1  # refine_corners passes at most (on the photo reduced to FINE_SIDE)
WIDTH_CLEAR = 0.3  # the silhouette's key share must drop this much at a long edge for the edge to be believed
ASPECT_BAD = 0.04  # |log| aspect error of a square outline that no 3 px corner error makes (4 % of a 75 px wide blade)
ASPECT_VETO = 0.5  # the trust left to such an outline (below confidence.LOW)
MARGIN_FULL = 0.25  # relative lead of the score over a different outline that gives full confidence
CAMERA_OK = 1.0  # camera cost (aspect and squareness errors in units of camera_check's tolerances) of a believable outline
CAMERA_REACH = 0.6  # of the blade's width: how far a line is searched again when the camera rejects the outline
CAMERA_LINES = 5  # straight edges sought near each line on that search
CAMERA_SUPPORT = 0.35  # share of its profiles a candidate line must explain
ENDS_COST = 0.02  # camera cost above which the face outline's ends are searched again (aspect ~0.8 % off)
ENDS_REACH = 0.04  # of the blade's length: how far beside each end that search reaches
ENDS_GAIN = 0.25  # share of the camera cost a new end must leave to be kept
ENDS_FAINT = 6  # summed-profile (faint) lines tried beside the tip on that search
FAINT_Z = 5.0  # how far above the noise such a line's summed gradient must stand (only a candidate: the camera judges)
TIP_CLEAR = 0.1  # of the width: how far from the tip a coded upper edge's profiles stay (the blurred corner)
UPPER_TIP_MIN = 0.02  # of the length: the shortest uncut stretch next to the tip worth tracing
PIVOT_REACH = 0.15  # of the width: how far the tip stretch's profiles search beside the upper line
PIVOT_MIN_PROFILES = 6  # profiles (2 px apart) the tip stretch must hold
PIVOT_SUPPORT = 0.5  # share of them the turned line must pass within 1 px of an edge on
PIVOT_SNR = rf.FACE_SNR  # noise levels an edge on them needs (an upper edge against a table of its shade is faint)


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
    camera: dict = field(default_factory=dict)  # the outline's implied aspect under the best camera

    def to_dict(self) -> dict:
        return {
            "corners": {n: [round(v, 3) for v in self.corners[n]] for n in CORNER_NAMES},
            "confidence": {n: round(self.confidence[n], 4) for n in CORNER_NAMES},
            "score": round(self.score, 4), "margin": round(self.margin, 4),
            "coarse": {n: [round(v, 2) for v in self.coarse[n]] for n in CORNER_NAMES},
            "modes": dict(self.modes),
            "sigma_px": {n: (None if not np.isfinite(s) else round(s, 4)) for n, s in self.sigma_px.items()},
            "camera": {k: round(v, 4) for k, v in self.camera.items()},
        }


@dataclass
class _Edge:
    abc: np.ndarray | None
    support: float  # share of the profiles whose edge lies on the fitted line


def _straight_edges(gray: np.ndarray, p: np.ndarray, q: np.ndarray, search: float, rng, count: int,
                    step: float = 2.0, skip: tuple[float, float] | None = None) -> tuple[list, int]:
    """Up to ``count`` straight edges near the segment p → q (px of ``gray``) within ``search`` px:
    the strongest, then the strongest of what is left, ...; (line fits, number of profiles)."""
    d = q - p
    ln = float(np.hypot(*d))
    if ln < 4:
        return [], 0
    u = d / ln
    nrm = np.array([-u[1], u[0]])
    t = np.arange(0.5 * step, ln, step)
    if skip is not None:  # a stretch (share of p → q) where this line has no evidence
        t = t[(t < skip[0] * ln) | (t > skip[1] * ln)]
    base = p + t[:, None] * u
    hits = find_edges(gray, np.eye(3), base, np.tile(nrm, (len(base), 1)), search, 0.5, k=4)
    pts = (base[:, None, :] + np.nan_to_num(hits.offset)[..., None] * nrm).reshape(-1, 2)
    w = np.where(np.isfinite(hits.offset) & (hits.strength >= 4 * hits.noise), hits.strength, 0.0).reshape(-1)
    pid = np.repeat(np.arange(len(base)), hits.offset.shape[1])
    found = []
    for _ in range(count):
        fit = fit_line(pts, w, pid, tol=1.0, rng=rng, iterations=RANSAC_ITER)
        if fit is None:
            break
        near = np.abs(pts @ fit.abc[:2] + fit.abc[2]) < 3.0
        w = np.where(near, 0.0, w)
        if abs(float(fit.abc[:2] @ u)) <= np.sin(np.radians(MAX_TURN_DEG)):
            found.append(fit)  # a line turned far from the outline's is another edge (a groove's end)
    return found, len(base)


def _faint_edges(gray: np.ndarray, p: np.ndarray, q: np.ndarray, search: float, count: int,
                 step: float = 2.0) -> list[np.ndarray]:
    """Up to ``count`` straight edges near the segment p → q (px of ``gray``) within ``search`` px
    that no single profile sees clearly (a tip of the table's shade): the lines along which the
    gradient summed over all profiles peaks (either polarity), strongest first, each standing
    ``FAINT_Z`` over the noise and 3 px or more from a stronger one; lines a x + b y + c = 0."""
    d = q - p
    ln = float(np.hypot(*d))
    if ln < 4 or search < 2:
        return []
    u = d / ln
    nrm = np.array([-u[1], u[0]])
    base = p + np.arange(0.5 * step, ln, step)[:, None] * u
    t, _, g, noise = gradient_profiles(gray, np.eye(3), base, np.tile(nrm, (len(base), 1)), search, 0.5)
    a = np.abs(g)  # grey levels per px
    bg = float(np.median(a))
    s = (base - p) @ u / ln  # where each profile lies along the segment, 0..1
    reach = search - 1.5
    off = np.arange(-reach, reach + 1e-9, 1.0)  # the line's offset at the segment's middle
    turn = np.arange(-1, 1 + 1e-9, 0.25) * np.tan(np.radians(MAX_TURN_DEG)) * ln  # offset change p → q
    o = off[:, None, None] + turn[None, :, None] * (s - 0.5)[None, None, :]
    score = read_profiles(a, t, 0.5, o, np.arange(len(base))[None, None, :]).mean(axis=2)
    k_turn = np.argmax(score, axis=1)
    best = score[np.arange(len(off)), k_turn]
    z = (best - bg) / noise * np.sqrt(len(base))  # profiles 2 px apart: about independent
    peak = np.r_[False, (best[1:-1] >= best[:-2]) & (best[1:-1] >= best[2:]), False] & (z >= FAINT_Z)
    lines, kept = [], []
    for k in np.argsort(-np.where(peak, best, -np.inf))[:int(peak.sum())]:
        if any(abs(off[k] - x) < 3.0 for x in kept):
            continue
        kept.append(off[k])
        mid = p + 0.5 * d + off[k] * nrm
        dirn = d + turn[k_turn[k]] * nrm
        n = np.array([-dirn[1], dirn[0]]) / float(np.hypot(*dirn))
        lines.append(np.array([n[0], n[1], -n @ mid]))
        if len(lines) == count:
            break
    return lines


def _trace(gray: np.ndarray, p: np.ndarray, q: np.ndarray, search: float, rng, outward: np.ndarray | None = None,
           step: float = 2.0, skip: tuple[float, float] | None = None) -> _Edge:
    """Fit the straight edge near the segment p → q (px of ``gray``), searching ``search`` px.

    With ``outward`` (a unit vector away from the key), of the straight edges found (the
    strongest, then the strongest of what is left, ...) the outermost one with at least half
    the strongest's support is kept: inside its outline a key has straight edges too (a
    groove's walls and ends, warding grooves), outside it only the table, its shadow and clutter.
    """
    found, n = _straight_edges(gray, p, q, search, rng, OUTER_LINES if outward is not None else 1,
                               step=step, skip=skip)
    if not found:
        return _Edge(None, 0.0)
    best = found[0]
    if outward is not None:
        mid = p + 0.5 * (q - p)
        strong = [f for f in found if f.inliers >= 0.5 * found[0].inliers]

        def out_offset(f):  # where the line crosses the normal through the middle, outwards
            a, b, c = f.abc
            den = a * outward[0] + b * outward[1]
            return -(a * mid[0] + b * mid[1] + c) / den if abs(den) > 1e-6 else -np.inf
        best = max(strong, key=out_offset)
    return _Edge(best.abc, best.inliers / n)


class _Blade(bladefind.BladeModel):
    """The blank's proportions, and where a coded upper edge is uncut next to the tip."""

    def __init__(self, blank: BlankSpec):
        super().__init__(blank)
        self.blank = blank
        self.upper_tip = _upper_tip_uncut(blank)


def _upper_wall_px(quad: np.ndarray, m: _Blade, shape: tuple[int, ...]) -> float:
    """The widest side wall (px) the outline's camera sees outside its upper edge (< 0: hidden)."""
    blank = m.blank
    H = homography(rf.blade_frame(blank), quad)
    base, nrm, _ = rf.line_profiles(blank, "upper", 1.0)
    wall = -rf.FACE_SIDE["upper"] * wall_offsets(H, (shape[1], shape[0]), blank.thickness, base, np.tile(nrm, (len(base), 1)))
    return float(np.max(wall)) * rf.px_per_mm(H, blank)


def _upper_tip_uncut(blank: BlankSpec) -> tuple[float, float] | None:
    """(from, to), shares of the length: the stretch next to the tip where a code machine leaves
    the upper edge at full height (the last cut's flank has risen back before the tip) for a
    last cut of the middle depth; None for a blank without a coded upper edge or without room.
    Deeper last cuts reach into it on their flank, which is no straight line along the edge."""
    bt = blank.bitting
    if bt is None or blank.cut is Cut.track or blank.cut is Cut.double_edge:
        return None
    last = bt.first_cut + (bt.cuts - 1) * bt.spacing
    root = float(np.median(bt.depths))
    full = last + 0.5 * bt.root_flat + max(blank.width - root, 0.0) / flank_slope(bt)
    t0, t1 = full / blank.length, 1.0 - TIP_CLEAR * blank.width / blank.length
    return (t0, t1) if t1 - t0 >= UPPER_TIP_MIN else None


def _segments(quad: np.ndarray, m: bladefind.BladeModel) -> dict[str, tuple]:
    """Where each boundary line's evidence lies on an outline O, P, R, Q (px)."""
    O, P, R, Q = quad
    up = Q - O
    w = float(np.hypot(*up))
    e = up / max(w, 1e-9)
    ov = m.over * w
    u0, u1 = m.upper_uncut  # a cut edge is straight only where it is uncut, next to the shoulder
    segs = {"lower": (O, P, None) if m.lower_straight else (O + u0 * (P - O), O + u1 * (P - O), None),
            "upper": (Q + u0 * (R - Q), Q + u1 * (R - Q), None),
            "tip": (P + 0.1 * (R - P), R - 0.1 * (R - P), None)}
    if ov > 2:
        # one line through the handle's proud edges either side of the blade, only next to it
        # (further out a handle's outline rounds off)
        a, b = O - SHOULDER_REACH * ov * e, Q + SHOULDER_REACH * ov * e
        span = float(np.hypot(*(b - a)))
        segs["shoulder"] = (a, b, ((SHOULDER_REACH - 0.04) * ov / span, 1 - (SHOULDER_REACH - 0.04) * ov / span))
    return segs


def _outwards(quad: np.ndarray) -> dict[str, np.ndarray]:
    """Unit vectors away from the key across each boundary line of an outline O, P, R, Q."""
    O, P, R, Q = quad

    def unit(v):
        return v / max(float(np.hypot(*v)), 1e-9)
    along, across = unit(P - O), unit(Q - O)
    return {"lower": -across, "upper": across, "tip": along, "shoulder": -along}


WEIGHTS = {"lower": 1.0, "upper": 0.5, "tip": 1.0, "shoulder": 1.0}


def _verify(gray: np.ndarray, quad: np.ndarray, m: bladefind.BladeModel, rng,
            searches: tuple[float, ...]) -> tuple[np.ndarray, float, dict]:
    """Trace the outline's lines, move it to their intersections; (quad, support 0..1, per line)."""
    q = quad.copy()
    per = {}
    for search in searches:
        out = _outwards(q) if search == searches[0] else {}
        edges = {k: _trace(gray, a, b, search, rng, out.get(k), skip=sk) for k, (a, b, sk) in _segments(q, m).items()}
        per = {k: e.support for k, e in edges.items()}
        lines = {k: (edges[k].abc if k in edges else None) for k in ("lower", "upper", "tip", "shoulder")}
        new = q.copy()
        for i, (a, b) in enumerate((("lower", "shoulder"), ("lower", "tip"), ("upper", "tip"), ("upper", "shoulder"))):
            if lines[a] is None or lines[b] is None:
                continue
            p = intersect(lines[a], lines[b])
            if p is not None and np.hypot(*(p - q[i])) < 2.5 * search:
                new[i] = p
        q = new
    wsum = sum(WEIGHTS[k] for k in per)
    support = sum(WEIGHTS[k] * min(v / 0.8, 1.0) for k, v in per.items()) / max(wsum, 1e-9)
    return q, float(support), per


SIDES = ("lower", "upper", "tip", "shoulder")
CORNER_LINES = (("lower", "shoulder"), ("lower", "tip"), ("upper", "tip"), ("upper", "shoulder"))  # O, P, R, Q


def _outlines_with(lines: dict, name: str, cands, quad: np.ndarray, w: float) -> list[np.ndarray]:
    """The outlines (4, 2) px made of ``lines`` with line ``name`` replaced by each candidate
    (a, b, c); none for a candidate that crosses another line (a corner moved further than
    twice the width ``w`` from ``quad``'s)."""
    outlines = []
    for abc in cands:
        trial = dict(lines, **{name: abc})
        pts = [intersect(trial[x], trial[y]) for x, y in CORNER_LINES]
        if any(p is None for p in pts):
            continue
        new = np.array(pts, float)
        if np.max(np.hypot(*(new - quad).T)) <= 2 * w:
            outlines.append(new)
    return outlines


def _camera_lines(gray: np.ndarray, quad: np.ndarray, cost: float, m: bladefind.BladeModel, ratio: float, rng,
                  names: tuple[str, ...], reach: float, faint: tuple[str, ...] = (),
                  extra: dict | None = None) -> tuple[np.ndarray, float]:
    """Of ``quad`` (camera cost ``cost``) and the outlines made by replacing one of its lines
    ``names`` with a straight edge of the photo within ``reach`` px of it (for the lines
    ``faint`` also the edges only the summed profiles show; ``extra``: more candidate lines by
    name), the one a centred camera fits best: (outline, camera cost)."""
    size = (gray.shape[1], gray.shape[0])
    best_cost = cost
    w = float(np.hypot(*(quad[3] - quad[0])))
    lines = {k: _line_through(dict(zip(CORNER_NAMES, quad, strict=True)), k) for k in SIDES}
    best = quad
    for name, (a, b, sk) in _segments(quad, m).items():
        if name not in names:
            continue
        found, n = _straight_edges(gray, a, b, reach, rng, CAMERA_LINES, skip=sk)
        cands = [f.abc for f in found if f.inliers >= CAMERA_SUPPORT * n]
        if name in faint:
            cands += _faint_edges(gray, a, b, reach, ENDS_FAINT)
        cands += (extra or {}).get(name, [])
        outlines = _outlines_with(lines, name, cands, quad, w)
        if outlines:
            costs = camera_check.camera_costs(np.array(outlines), size, ratio)
            k = int(np.argmin(costs))
            if costs[k] < best_cost:
                best, best_cost = outlines[k], float(costs[k])
    return best, best_cost


def _camera_complete(gray: np.ndarray, quad: np.ndarray, m: bladefind.BladeModel, ratio: float, rng) -> np.ndarray:
    """An outline no centred camera sees as the blank's rectangle usually has one line on another
    edge (an upper edge on a warding groove or a cut, a tip on a groove's end, a lower edge on a
    shadow): keep three lines, find the photo's straight edges over a wide band around the
    fourth, and take the one with which some lens sees the blank's aspect, square. An outline
    the camera already believes, or one no single edge repairs, is kept."""
    cost = float(camera_check.camera_costs(quad[None], (gray.shape[1], gray.shape[0]), ratio)[0])
    if cost <= CAMERA_OK:
        return quad
    w = float(np.hypot(*(quad[3] - quad[0])))
    new, new_cost = _camera_lines(gray, quad, cost, m, ratio, rng, SIDES, CAMERA_REACH * w)
    return new if new_cost <= CAMERA_OK else quad


def _ends_judged(blank: BlankSpec, modes: dict) -> bool:
    """Whether the camera can tell an end's error from the outline's: a cut upper edge is fitted
    over a few mm, and where its corners do not both rest on two well-fitted lines its
    direction may be what leaves the aspect ~1 % off, which the end repair would read as a
    wrong end (development and validation from the true outline: 4 of 4 such ends moved
    5-17 px off, none onto the truth)."""
    cut_upper = blank.cut is Cut.double_edge or (blank.bitting is not None and blank.cut is not Cut.track)
    return not cut_upper or all(modes.get(c) == "intersection" for c in ("R", "Q"))


def _camera_ends(gray: np.ndarray, quad: np.ndarray, m: _Blade, ratio: float, rng) -> np.ndarray:
    """A tip or shoulder a few % of the length off (a groove's end, a handle's wall's far edge)
    leaves the outline's aspect about 1 % off the blank's, which a centred camera fitted to a
    right outline does not show: where it does, try the straight edges just beside the ends and
    keep one with which the camera fits clearly better."""
    cost = float(camera_check.camera_costs(quad[None], (gray.shape[1], gray.shape[0]), ratio)[0])
    if cost <= ENDS_COST:
        return quad
    ln = float(np.hypot(*(quad[1] - quad[0])))
    inside = _shoulder_inside_wall(quad, m.blank, gray.shape)
    extra = {} if inside is None else {"shoulder": [inside]}
    new, new_cost = _camera_lines(gray, quad, cost, m, ratio, rng, ("tip", "shoulder"), ENDS_REACH * ln, faint=("tip",),
                                  extra=extra)
    return new if new_cost <= ENDS_GAIN * cost else quad


def _upper_turns(gray: np.ndarray, quad: np.ndarray, m: _Blade) -> list[np.ndarray]:
    """A coded upper edge's lines through its shoulder stretch's middle (the pivot) onto each
    edge the tip stretch's summed profiles show (``_faint_edges``; a x + b y + c = 0): where no
    line is seen on most of that stretch's profiles one by one (a tip stretch of the table's
    shade) ``_upper_pivot`` keeps the upper line's direction from the few mm next to the
    shoulder, and these are the candidates the camera can still judge."""
    tip = m.upper_tip
    if tip is None:
        return []
    O, P, R, Q = quad
    d = R - Q
    ln, w = float(np.hypot(*d)), float(np.hypot(*(Q - O)))
    if ln < 20 or w < 5:
        return []
    nrm = np.array([-d[1], d[0]]) / ln
    pivot = Q + 0.5 * (m.upper_uncut[0] + m.upper_uncut[1]) * d
    a, b = Q + tip[0] * d, Q + tip[1] * d
    mid = 0.5 * (a + b)
    out = []
    for abc in _faint_edges(gray, a, b, PIVOT_REACH * w, ENDS_FAINT):
        den = float(abc[:2] @ nrm)
        if abs(den) < 1e-6:
            continue
        x = mid - (float(abc[:2] @ mid) + float(abc[2])) / den * nrm  # where it crosses the stretch's middle normal
        out.append(_line_through({"Q": pivot, "R": x}, "upper"))
    return out


def _camera_rescue(gray: np.ndarray, quad: np.ndarray, uppers: list[np.ndarray], m: _Blade, ratio: float) -> np.ndarray:
    """A face outline no centred camera sees as the blank's rectangle (cost above ``CAMERA_OK``)
    with its upper line replaced by one of the silhouette's ``uppers`` (a x + b y + c = 0: the
    final silhouette's, where a face pass stepped in onto a warding groove's edge 30 px inside an
    upper edge already on the face; the traced one, where the silhouette's turn was one the
    camera rejected) or, for a coded upper edge, by a turn onto its tip stretch's edges
    (``_upper_turns``): the one the camera believes, kept only where it cuts the cost to
    ``ENDS_GAIN``; else ``quad``."""
    size = (gray.shape[1], gray.shape[0])
    cost = float(camera_check.camera_costs(quad[None], size, ratio)[0])
    if cost <= CAMERA_OK:
        return quad
    w = float(np.hypot(*(quad[3] - quad[0])))
    lines = {k: _line_through(dict(zip(CORNER_NAMES, quad, strict=True)), k) for k in SIDES}
    # only the upper edge: the other lines' silhouette is the camera repair's choice already,
    # which a wrong tip can fool with a wrong lower edge that the face pass then mended
    outlines = _outlines_with(lines, "upper", list(uppers) + _upper_turns(gray, quad, m), quad, w)
    if not outlines:
        return quad
    costs = camera_check.camera_costs(np.array(outlines), size, ratio)
    k = int(np.argmin(costs))
    return outlines[k] if costs[k] <= CAMERA_OK and costs[k] <= ENDS_GAIN * cost else quad


def _shoulder_inside_wall(quad: np.ndarray, blank: BlankSpec, shape: tuple[int, ...]) -> np.ndarray | None:
    """The outline's shoulder line moved onto the handle's face, were it on the far edge of the
    handle's wall the outline's camera predicts (a x + b y + c = 0; None where no wall shows).

    A camera over the blade sees the wall below the handle's proud edges even at no tilt; where
    the face edge beside it is as light as the wall, only the far edge is an edge on that side,
    and no line through the photo's edges is the face's."""
    H = homography(rf.blade_frame(blank), quad)
    base, nrm, _ = rf.line_profiles(blank, "shoulder", 1.0)
    if len(base) == 0:
        return None
    # mm towards the tip (the profiles' normal): where the wall's far edge shows beside the face
    wall = float(np.mean(wall_offsets(H, (shape[1], shape[0]), blank.thickness, base, np.tile(nrm, (len(base), 1)))))
    if -rf.FACE_SIDE["shoulder"] * wall * rf.px_per_mm(H, blank) < WALL_MIN_PX:
        return None
    p, q = apply_h(H, np.array([[-wall, 0.0], [-wall, blank.width]]))
    return _line_through({"O": p, "Q": q}, "shoulder")


def _turn_rejected(gray: np.ndarray, quad: np.ndarray, turned: np.ndarray, ratio: float) -> bool:
    """Whether a centred camera believes the outline ``turned`` less than ``quad`` and not at all."""
    costs = camera_check.camera_costs(np.array([quad, turned]), (gray.shape[1], gray.shape[0]), ratio)
    return bool(costs[1] > max(costs[0], CAMERA_OK))


def _upper_pivot(gray: np.ndarray, quad: np.ndarray, m: _Blade, guard: bool = False) -> tuple[np.ndarray, float] | None:
    """A coded upper edge turned about its shoulder stretch onto its uncut stretch at the tip.

    Next to the shoulder a coded edge is straight for a few mm only, so the upper line fitted
    there knows its place but hardly its direction: carried to the tip its error grows ~20-fold.
    Next to the tip the edge has risen back to full height (``_upper_tip_uncut``). Of the lines
    through the shoulder stretch's middle (the pivot), the one most of the tip stretch's profiles
    see an edge on is the upper edge: a groove or a wall's far edge beside it runs parallel, not
    through the pivot, and a deeper last cut's flank is no straight line. (outline with R and Q
    on that line, the new R's standard error px) or None where the tip stretch does not agree
    or, with ``guard``, where the turned outline is one a centred camera believes less than the
    old and not at all (cost above ``CAMERA_OK``).
    """
    tip = m.upper_tip
    if tip is None:
        return None
    O, P, R, Q = quad
    d = R - Q
    ln = float(np.hypot(*d))
    w = float(np.hypot(*(Q - O)))
    if ln < 20 or w < 5:
        return None
    u = d / ln
    nrm = np.array([-u[1], u[0]])
    if (Q - O) @ nrm < 0:
        nrm = -nrm  # outwards, away from the blade
    pivot = Q + 0.5 * (m.upper_uncut[0] + m.upper_uncut[1]) * d
    s = np.arange(tip[0] * ln, tip[1] * ln, 2.0)
    if len(s) < PIVOT_MIN_PROFILES:
        return None
    base = Q + s[:, None] * u
    hits = find_edges(gray, np.eye(3), base, np.tile(nrm, (len(base), 1)), PIVOT_REACH * w, 0.5, k=4)
    off = hits.offset
    # a faint edge counts: only one that most profiles see on one line through the pivot wins
    good = np.isfinite(off) & (hits.strength >= PIVOT_SNR * hits.noise)
    if not good.any():
        return None
    lever = s - float((pivot - Q) @ u)  # px from the pivot along the line
    slope = np.where(good, np.nan_to_num(off) / lever[:, None], np.nan)  # the turn that puts each candidate on the line
    cand = slope[good]
    resid = np.abs(np.nan_to_num(off)[None] - cand[:, None, None] * lever[None, :, None])  # (cand, profile, k)
    near = good[None] & (resid <= 1.0)
    support = near.any(axis=2).sum(axis=1)
    strong = support >= max(PIVOT_SUPPORT * len(s), 0.5 * support.max())
    if not strong.any():
        return None
    # beside the face edge the photo may show the side wall's far edge (outside it, where the
    # camera sees the wall) or a groove (inside it): the same rule as the face pass's
    outer = cand * np.sign(lever.mean())  # px outwards at the stretch
    wall = _upper_wall_px(quad, m, gray.shape)
    j = int(np.argmin(np.where(strong, outer, np.inf)) if wall >= WALL_MIN_PX else np.argmax(np.where(strong, outer, -np.inf)))
    # each profile's candidate closest to that turn, then the least-squares turn through the pivot
    pick = np.argmin(np.where(near[j], resid[j], np.inf), axis=1)
    use = near[j].any(axis=1)
    o = np.nan_to_num(off)[np.arange(len(s)), pick][use]
    lv = lever[use]
    k = float(np.sum(lv * o) / np.sum(lv * lv))
    rms = float(np.sqrt(np.mean((o - k * lv) ** 2)))
    e = u + k * nrm
    e = e / np.hypot(*e)
    line = np.array([-e[1], e[0], 0.0])
    line[2] = -line[:2] @ pivot
    tip_line = _line_through(dict(zip(CORNER_NAMES, quad, strict=True)), "tip")
    sh_line = _line_through(dict(zip(CORNER_NAMES, quad, strict=True)), "shoulder")
    r, q = intersect(line, tip_line), intersect(line, sh_line)
    if r is None or q is None:
        return None
    out = quad.copy()
    out[2], out[3] = r, q
    # (``guard``) a line through the pivot that a groove or a wall's far edge parallel to the
    # edge explains over the short tip stretch is turned by a degree or two: carried to R it
    # misses by a groove's width, and a centred camera sees a trapezoid no tilt makes (cost
    # 5 -> 24 on a tilted SC1); a right turn makes the outline more like the blank's rectangle.
    # Not on the silhouette: the camera repair that follows it may mend a worse turn
    if guard and _turn_rejected(gray, quad, out, m.ratio):
        return None
    # at R the turn's error, carried from the stretch's middle to R
    sigma = rms / np.sqrt(len(o)) * float(np.hypot(1.0, (ln - float((pivot - Q) @ u)) / max(float(np.mean(np.abs(lv))), 1e-9)))
    return out, sigma


def _turn_upper(gray: np.ndarray, face: dict, sigma: dict, m: _Blade, f_fine: float) -> tuple[dict, dict]:
    """``face`` (px of ``gray``) with R and Q on the turned upper edge where ``_upper_pivot``
    finds it; R's sigma (full-photo px, ``f_fine`` reduced/full) grows by the turn's error."""
    turned = _upper_pivot(gray, rf.corners_array(face), m, guard=True)
    if turned is None:
        return face, sigma
    quad, s_r = turned
    face = dict(face, R=(float(quad[2, 0]), float(quad[2, 1])), Q=(float(quad[3, 0]), float(quad[3, 1])))
    return face, dict(sigma, R=float(np.hypot(sigma["R"], s_r / f_fine)))


def _to_scale(quad: np.ndarray, f_from: float, f_to: float) -> np.ndarray:
    """Reduced-photo px at factor ``f_from`` → px at factor ``f_to`` (pixel centres)."""
    return (quad + 0.5) / f_from * f_to - 0.5


def _reduce(image: np.ndarray, side: int) -> tuple[np.ndarray, float]:
    """(photo reduced to at most ``side`` px, factor reduced/original)."""
    h, w = image.shape[:2]
    f = min(1.0, side / max(h, w))
    if f >= 1.0:
        return image, 1.0
    return cv2.resize(image, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA), f


def _scale_corners(corners: dict, f_from: float, f_to: float) -> dict:
    q = _to_scale(np.array([corners[n] for n in CORNER_NAMES], float), f_from, f_to)
    return {n: (float(q[i, 0]), float(q[i, 1])) for i, n in enumerate(CORNER_NAMES)}


def _face_pass(gray: np.ndarray, blank: BlankSpec, corners: dict, rng,
               camera_from: dict | None = None) -> tuple[dict, dict]:
    """Move the outline from the silhouette to the face edges (full resolution, wall-aware).

    Only lines beside which the camera sees a side wall move: their search, centred on the
    silhouette ``corners``, reaches just over the predicted wall (``refine``'s tracer keeps the
    face's edge, not the wall's far one), so it cannot walk on inwards to edges inside the face.
    The camera (hence the wall) comes from ``camera_from`` (a better face outline) if given.
    (corners, the face lines fitted well, those fitted but too few of whose profiles saw an edge
    on them: a x + b y + c = 0 by name).
    """
    cur = {k: np.asarray(v, float) for k, v in corners.items()}
    size = (gray.shape[1], gray.shape[0])
    H = homography(rf.blade_frame(blank), rf.corners_array(cur))
    Hc = H if camera_from is None else homography(rf.blade_frame(blank), rf.corners_array(camera_from))
    ppm = rf.px_per_mm(H, blank)
    fits, moved = {}, {}
    for name in ("lower", "upper", "tip", "shoulder"):
        base, nrm, _ = rf.line_profiles(blank, name, 1.0)
        fits[name], moved[name] = None, False
        if len(base) == 0:
            continue
        wall = -rf.FACE_SIDE[name] * wall_offsets(Hc, size, blank.thickness, base, np.tile(nrm, (len(base), 1)))
        wall_px = float(np.max(wall)) * ppm  # > 0: the wall shows outside the face
        if wall_px < WALL_MIN_PX:
            continue
        # the camera of a silhouette outline is rough: reach at least over the widest wall a
        # blade this thick shows at a hand-held tilt
        # and never over a wall wider than the blade is thick (a camera tilted past 45 deg: the
        # outline's camera is wrong, and the tip's faint-line search grows with the reach squared)
        reach = min(max(wall_px, WALL_REACH * blank.thickness * ppm), WALL_MAX * blank.thickness * ppm) + 2.0
        fits[name] = rf.trace_line(gray, H, blank, name, ppm, reach, rng)[0]
        if name == "tip":
            fits[name] = _tip_face(gray, cur, fits[name], wall_px, reach, rng)
        moved[name] = True
    good = {n: f.abc for n, f in fits.items() if moved[n] and f is not None and f.ok}
    unsure = {n: f.abc for n, f in fits.items() if moved[n] and f is not None and not f.ok}
    return _face_outline(cur, good, blank.width * ppm), good, unsure


def _face_outline(corners: dict, lines: dict, width_px: float) -> dict:
    """The silhouette ``corners`` with each corner moved to where its face ``lines`` meet (a line
    not among them stays where the silhouette put it); a corner that would move half the
    blade's width ``width_px`` or more stays (the lines crossed elsewhere)."""
    cur = {k: np.asarray(v, float) for k, v in corners.items()}
    nxt = {}
    for c in CORNER_NAMES:
        names = rf.LINE_OF[c]
        if not any(n in lines for n in names):
            nxt[c] = cur[c]
            continue
        p = intersect(*(lines.get(n, _line_through(cur, n)) for n in names))
        nxt[c] = p if p is not None and np.hypot(*(p - cur[c])) < 0.5 * width_px else cur[c]
    return {k: (float(v[0]), float(v[1])) for k, v in nxt.items()}


def _face_with(sil: dict, lines: dict, blank: BlankSpec) -> dict:
    """The outline ``sil`` with its corners moved onto the face ``lines`` (a x + b y + c = 0 by
    name; ``_face_outline``, with the blade's width from ``sil``'s own camera)."""
    H = homography(rf.blade_frame(blank), rf.corners_array(sil))
    return _face_outline(sil, lines, blank.width * rf.px_per_mm(H, blank))


def _camera_prefers(gray: np.ndarray, blank: BlankSpec, face: dict, other: dict) -> dict:
    """``other`` where it cuts the centred camera's cost of ``face`` to ``ENDS_GAIN`` (the end
    repair's rule), else ``face``: a candidate must clearly beat what the passes found."""
    costs = camera_check.camera_costs(np.array([rf.corners_array(face), rf.corners_array(other)]),
                                      (gray.shape[1], gray.shape[0]), blank.length / blank.width)
    return other if costs[1] <= ENDS_GAIN * costs[0] else face


def _face_carried(gray: np.ndarray, blank: BlankSpec, sil: dict, face: dict, last: dict, seen: dict) -> dict:
    """The last face pass's outline ``face`` (its well-fitted lines ``last``), or the silhouette
    ``sil`` with the face lines also only an earlier pass fitted (``seen``: the latest of each),
    whichever the camera believes: each pass's camera is another rough guess, and one that sees
    no wall beside a line leaves it on the silhouette, where an earlier camera saw the wall and
    the line found the face edge inside it. Kept only where it cuts the camera cost to
    ``ENDS_GAIN`` (the last pass's camera may rightly have seen no wall there)."""
    if not set(seen) - set(last):
        return face
    return _camera_prefers(gray, blank, face, _face_with(sil, seen, blank))


def _tip_face(gray: np.ndarray, cur: dict, fit, wall_px: float, reach: float, rng):
    """The tip's face edge where the face reaches the tip only beside a groove (a track key).

    Profile by profile the face edge is the one furthest inside, but where a groove runs out
    at the tip there is no face: the profiles there see only the wall's far edge, and the line
    through most profiles is that far edge. Of the straight edges across the whole tip, the
    outermost one at least half the predicted wall inside the silhouette ``cur`` that explains a
    quarter of the profiles is the face's (the far edge, seen on every profile, explains more); ``fit`` (the tracer's) is kept when it already
    lies inside like that, or when there is no such edge."""
    P, R = (np.asarray(cur[k], float) for k in ("P", "R"))
    O = np.asarray(cur["O"], float)
    out = (P - O) / max(float(np.hypot(*(P - O))), 1e-9)
    a, b = P + 0.1 * (R - P), R - 0.1 * (R - P)
    mid = 0.5 * (a + b)

    def offset(abc):  # where the line crosses the tip's middle normal, outwards (px)
        den = float(abc[:2] @ out)
        return -(float(abc[:2] @ mid) + float(abc[2])) / den if abs(den) > 1e-6 else np.inf
    if fit is not None and fit.ok and offset(fit.abc) <= -0.5 * wall_px:
        return fit
    found, n = _straight_edges(gray, a, b, reach, rng, OUTER_LINES)
    if not found:
        return fit
    inside = [f for f in found if f.inliers >= TIP_FACE_SHARE * n and -reach <= offset(f.abc) <= -0.5 * wall_px]
    if not inside:
        return fit
    best = max(inside, key=lambda f: offset(f.abc))
    return replace(best, ok=True)


def _line_through(corners: dict, name: str) -> np.ndarray:
    """The current outline's boundary line ``name`` as a x + b y + c = 0."""
    ends = {"lower": ("O", "P"), "upper": ("Q", "R"), "tip": ("P", "R"), "shoulder": ("O", "Q")}[name]
    p, q = (np.asarray(corners[k], float) for k in ends)
    d = q - p
    n = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-9)
    return np.array([n[0], n[1], -n @ p])


@dataclass
class FineCorners:
    """The fine stages' result from one outline (full-photo px): the silhouette outline they
    started the face from (``coarse``), the final corners, their modes and sigmas."""

    corners: dict[str, tuple[float, float]]
    coarse: dict[str, tuple[float, float]]
    modes: dict[str, str]
    sigma_px: dict[str, float]


def _polished(gray: np.ndarray, blank: BlankSpec, quad: np.ndarray, f_fine: float) -> tuple[dict, dict, dict]:
    """``refine_corners`` from a repaired outline ``quad`` (4, 2) on the reduced photo: its
    corners, modes and sigmas (in the full photo's px)."""
    cr = rf.refine_corners(gray, blank, dict(zip(CORNER_NAMES, map(tuple, quad), strict=True)))
    return cr.corners, cr.mode, {n: v / f_fine for n, v in cr.sigma_px.items()}


def fine_corners(image: np.ndarray, blank: BlankSpec, quad: np.ndarray, *, refine: bool = True) -> FineCorners:
    """The fine stages (silhouette, camera repair, face passes, polish, the upper edge's turn
    and the ends' repair) from any outline O, P, R, Q ``quad`` (full-photo px) of a (h, w[, 3])
    photo of a key of ``blank``."""
    fine_img, f_fine = _reduce(image, FINE_SIDE)
    return _fine(to_gray(fine_img), f_fine, blank, _to_scale(np.asarray(quad, float), 1.0, f_fine), refine=refine)


def _fine(fine_gray: np.ndarray, f_fine: float, blank: BlankSpec, quad_fine: np.ndarray, *,
          refine: bool = True) -> FineCorners:
    """``fine_corners`` on the photo already reduced to at most ``FINE_SIDE`` px (factor
    ``f_fine`` reduced/full), from an outline in its px."""
    m = _Blade(blank)
    rng = np.random.default_rng(0)
    wpx = float(np.hypot(*(quad_fine[3] - quad_fine[0])))
    quad_fine, _, _ = _verify(fine_gray, quad_fine, m, rng, searches=tuple(k * wpx for k in WIDE_SEARCH))
    turned = _upper_pivot(fine_gray, quad_fine, m)
    uppers = []  # the silhouette's upper lines the face's rescue may try
    if turned is not None:
        if _turn_rejected(fine_gray, quad_fine, turned[0], m.ratio):
            # the camera repair below may mend a worse turn; if not, the traced line stays a candidate
            uppers.append(_line_through(dict(zip(CORNER_NAMES, quad_fine, strict=True)), "upper"))
        quad_fine = turned[0]
    # its own random draws: an outline the camera believes is traced exactly as before
    quad_fine = _camera_complete(fine_gray, quad_fine, m, blank.length / blank.width, np.random.default_rng(1))
    quad_full = _to_scale(quad_fine, f_fine, 1.0)
    coarse = {n: (float(quad_full[i, 0]), float(quad_full[i, 1])) for i, n in enumerate(CORNER_NAMES)}
    modes = dict.fromkeys(CORNER_NAMES, "coarse")
    sigma = dict.fromkeys(CORNER_NAMES, float("nan"))
    if not refine:
        return FineCorners(dict(coarse), coarse, modes, sigma)
    sil = _scale_corners(coarse, 1.0, f_fine)
    face, good, unsure = _face_pass(fine_gray, blank, sil, rng)
    seen, doubted = dict(good), dict(unsure)
    for _ in range(FACE_PASSES - 1):  # the camera of a silhouette is rough: ask the face's
        nxt, good, unsure = _face_pass(fine_gray, blank, sil, rng, camera_from=face)
        seen.update(good)
        doubted.update(unsure)
        step = max(float(np.hypot(*(np.subtract(nxt[c], face[c])))) for c in CORNER_NAMES)
        face = nxt
        if step < 0.05:  # the camera no longer changes the face: another pass would repeat it
            break
    face = _face_carried(fine_gray, blank, sil, face, good, seen)
    # a line no pass fitted well, whose profiles too seldom saw an edge on it (a handle's
    # face edge as light as its wall on one side), is only a candidate: each alone on the
    # face outline, kept where the camera believes it as above
    for name, line in doubted.items():
        if name not in seen:
            face = _camera_prefers(fine_gray, blank, face, _face_with(face, {name: line}, blank))
    # polished on at most FINE_SIDE px: its lines are fitted to a few hundredths of a pixel
    # there, well inside the proposal's 3 px, and a person's or the pipeline's own
    # refinement (``improve_annotations`` refines the proposal on the full photo) follows
    for _ in range(REFINE_PASSES):
        cr = rf.refine_corners(fine_gray, blank, face)
        face, modes = cr.corners, cr.mode
        sigma = {n: v / f_fine for n, v in cr.sigma_px.items()}  # in the full photo's px
        if max(cr.moved_px.values()) < 0.05 * f_fine:
            break
    # a coded upper edge's direction from both its uncut stretches, now that the tip is
    # placed (and before the camera judges the ends: a wrong R reads as a wrong end)
    face, sigma = _turn_upper(fine_gray, face, sigma, m, f_fine)
    quad_face = rf.corners_array(face)
    uppers.append(_line_through(sil, "upper"))
    rescued = _camera_rescue(fine_gray, quad_face, uppers, m, blank.length / blank.width)
    if rescued is not quad_face:
        face, modes, sigma = _polished(fine_gray, blank, rescued, f_fine)
    # its own random draws, like the silhouette's repair
    quad_face = rf.corners_array(face)
    ends = quad_face
    if _ends_judged(blank, modes):
        ends = _camera_ends(fine_gray, quad_face, m, blank.length / blank.width, np.random.default_rng(2))
    if ends is not quad_face:
        face, modes, sigma = _polished(fine_gray, blank, ends, f_fine)
        face, sigma = _turn_upper(fine_gray, face, sigma, m, f_fine)
    return FineCorners(_scale_corners(face, f_fine, 1.0), coarse, dict(modes), sigma)


def find_corners(image: np.ndarray, blank: BlankSpec, *, refine: bool = True) -> AutoCorners:
    """Propose O, P, R, Q (photo px) for a (h, w[, 3]) photo of a key of ``blank``: the coarse
    outline (search, rescore, silhouette by segmentation), then ``fine_corners`` from it.

    Raises ``ValueError`` when no straight edge long enough to be a blade is found at all.
    """
    # each reduction from the one above it (12 MP to 2000 px is an exact halving; one area
    # resampling of the full photo per scale cost as much as the rest of a stage)
    fine_img, f_fine = _reduce(image, FINE_SIDE)
    fine_gray = to_gray(fine_img)
    mid, f = bladefind.reduce(fine_img, MID_SIDE)
    f_mid = f_fine * f
    small, f = bladefind.reduce(mid, bladefind.WORK_SIDE)
    f_small = f_mid * f
    hyps = bladefind.search(small, blank, top=VERIFY_TOP)
    if not hyps:
        raise ValueError("no straight edge in the photo is long enough to be a key's blade")
    m = _Blade(blank)
    ctx = bladefind.context(mid, blank)
    fine = sorted((bladefind.rescore(mid, blank, h, f_mid / f_small, ctx) for h in hyps), key=lambda h: -h.score)
    top = fine[0]
    tol = 0.05 * np.hypot(*(top.quad[1] - top.quad[0]))
    rival = max((h.score for h in fine[1:] if np.max(np.linalg.norm(h.quad - top.quad, axis=1)) > tol), default=0.0)
    margin = (top.score - rival) / max(abs(top.score), 1e-9)
    top_quad = top.quad
    edges = keymask.blade_edges(mid, top_quad, m)
    if edges is not None:  # each long edge moved only where the key's material clearly ends there
        b_low, b_up, c_low, c_up = edges
        top_quad = keymask.with_edges(top_quad, b_low if c_low >= WIDTH_CLEAR else None,
                                      b_up if c_up >= WIDTH_CLEAR else None)
    # the silhouette, the face pass and the polish on at most FINE_SIDE px: a line fit there is
    # already sub-pixel
    res = _fine(fine_gray, f_fine, blank, _to_scale(top_quad, f_mid, f_fine), refine=refine)
    corners, coarse, modes, sigma = res.corners, res.coarse, res.modes, res.sigma_px
    # trusted only as far as the outline clearly beats every different one and each corner
    # rests on two fitted edge lines
    trust = float(np.clip(margin / MARGIN_FULL, 0, 1))
    # and, when a centred camera sees the outline's sides square (so it can measure its
    # aspect), the aspect is the blank's: a width snapped to a face's inner edge is square but
    # too narrow. (A view no centred camera makes, a cropped photo's or the tests' own
    # renderer's, says nothing either way.)
    cam = camera_check.camera_fit(np.array([corners[n] for n in CORNER_NAMES], float), (image.shape[1], image.shape[0]),
                                  blank.length / blank.width)
    if cam is not None and cam.skew < camera_check.SKEW_TOL and cam.ratio_err > ASPECT_BAD:
        trust *= ASPECT_VETO
    confidence = {}
    for n in CORNER_NAMES:
        base = conf.corner_confidence(True, sigma[n]) if modes[n] == "intersection" else 0.3
        confidence[n] = float(base * trust)
    return AutoCorners(corners={n: (float(corners[n][0]), float(corners[n][1])) for n in CORNER_NAMES},
                       confidence=confidence, score=float(top.score), margin=float(margin), coarse=coarse,
                       modes=dict(modes), sigma_px=dict(sigma),
                       camera={} if cam is None else {"ratio": cam.ratio, "ratio_err": cam.ratio_err, "skew": cam.skew,
                                                      "f": cam.f})
