"""Find a coded key's cut edge without clicks: the bitting specification as the curve model.

An edge cut by a code machine can only be one of finitely many shapes: the code's. Between two
neighbouring cut centres the edge depends only on those two cuts' depths, so a dynamic programme
over the cuts finds the code whose edge the photo supports best (the sum, over points every pixel
along x, of the face-edge strength found within a pixel or two of the model's edge, in noise
units and capped so one glint cannot outvote a flank), with MACS as a hard constraint. The
winning code's edge is then snapped to the photo like a clicked polyline (``refine``), so the
result is the traced edge, and the code is decoded from it as usual.

Every other curve (a track's, a double edge's, an edge without a code) is traced as the best
path through the rectified blade (``trace``, ``trace_curves``), constrained by the cut type.
"""

from __future__ import annotations

import numpy as np

from services.worker.bitting.snap import cut_centres, cut_profile, flank_slope
from services.worker.vision.edges import find_edges, homography
from services.worker.vision.refine import blade_frame, corners_array, face_side, px_per_mm
from services.worker.vision.trace import (
    MAX_TRACE_PPM,
    WARDING_PX,
    edge_search,
    parallax,
    warding_lines,
)
from services.worker.vision.trace import SUPPORT_CAP as TRACE_CAP
from shared.errors import UserError
from shared.schemas.blank import BlankSpec, Cut

SUPPORT_CAP = 10.0  # SNR units: beyond this an edge is simply "there"
SEARCH_PX = 3.0  # how far off the model's edge its support is looked for
MARGIN_FULL = 0.5  # a code beating every one-cut change by this much support per sample scores 1


def _model_normals(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    t = np.column_stack([np.gradient(x), np.gradient(y)])
    t /= np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-12)[:, None]
    return np.column_stack([-t[:, 1], t[:, 0]])


def _support(gray, H, size, blank, x, y, face, ppm, noise) -> tuple[np.ndarray, float]:
    """(n,) capped SNR of the face edge near each model point (x, y) mm; and the noise used."""
    base = np.column_stack([x, y])
    nrm = _model_normals(x, y)
    hits = find_edges(gray, H, base, nrm, SEARCH_PX / ppm, 0.5 / ppm, k=3, noise=noise, step_ratio=3.0)
    st = hits.strength.copy()
    wall = parallax(H, size, blank.thickness, base, nrm)
    out_wall = -face * wall
    out_cand = -face * np.nan_to_num(hits.offset)
    st[(out_wall[:, None] > 1.5 / ppm) & (out_cand > 0.5 * out_wall[:, None])] = 0.0
    # A flat stretch on a warding line is supported by the warding, whatever the cut does there.
    flat = np.abs(np.gradient(y, x)) <= 0.3 if len(x) > 1 else np.ones(len(x), bool)
    hit_y = y[:, None] + np.nan_to_num(hits.offset) * nrm[:, 1:2]
    for yw in warding_lines(blank):
        st[flat[:, None] & (np.abs(hit_y - yw) <= WARDING_PX / ppm)] = 0.0
    return np.minimum(st.max(axis=1) / hits.noise, SUPPORT_CAP), hits.noise


def find_code_edge(
    gray: np.ndarray, blank: BlankSpec, corners: dict, name: str = "upper"
) -> tuple[list[int], np.ndarray, dict]:
    """The best-supported code for curve ``name``: (code, (n, 2) mm model edge on a 0.02 grid, info).

    ``info``: ``support`` (median capped SNR along the winning edge, 0..SUPPORT_CAP) and
    ``cut_margin`` (per cut, the support per sample by which the code beats its best one-cut
    change), ``confidence`` 0..1.
    """
    if blank.bitting is None or blank.cut is Cut.track:
        raise UserError(
            f"automatic curves need a blank with a bitting specification; {blank.name} "
            f"({blank.cut.value}) has none: click its curves"
        )
    b = blank.bitting
    H = homography(blade_frame(blank), corners_array(corners))
    ppm = px_per_mm(H, blank)
    size = (gray.shape[1], gray.shape[0])
    face = face_side(blank, name)
    mirror = name == "lower"
    centres = cut_centres(b)
    depths = np.asarray(b.depths, float)
    nums = list(b.depth_numbers)
    nd, nc = len(depths), b.cuts
    half, slope, w = b.root_flat / 2, flank_slope(b), blank.width
    dx = 1.0 / ppm
    # The gradient's noise, measured once on wide profiles (a short one is all edge blur).
    noise = gradient_noise(gray, H, blank, ppm)

    def support(xs, ys):
        nonlocal noise
        yy = w - ys if mirror else ys
        s, noise = _support(gray, H, size, blank, xs, yy, face, ppm, noise)
        return s

    def score(xs, ys):
        return float(support(xs, ys).sum())

    def one(xs, d, c):
        return np.minimum(w, d + slope * np.clip(np.abs(xs - c) - half, 0, None))

    x_lo = np.arange(0.3, centres[0], dx)
    x_hi = np.arange(centres[-1], blank.length - 0.3, dx)
    start = np.array([score(x_lo, one(x_lo, d, centres[0])) for d in depths])
    end = np.array([score(x_hi, one(x_hi, d, centres[-1])) for d in depths])
    pair = np.zeros((nc - 1, nd, nd))
    seg_n = []
    for k in range(nc - 1):
        # Every pair's edge is, at each x, one of: cut k's branch, cut k+1's branch, the top.
        # So the support of 2 * depths + 1 branches gives every pair's score.
        xs = np.arange(centres[k], centres[k + 1], dx)
        seg_n.append(len(xs))
        left = np.array([one(xs, d, centres[k]) for d in depths])  # (nd, n)
        right = np.array([one(xs, d, centres[k + 1]) for d in depths])
        s_left = np.array([support(xs, np.minimum(row, w - 1e-6)) for row in left])
        s_right = np.array([support(xs, np.minimum(row, w - 1e-6)) for row in right])
        s_top = support(xs, np.full_like(xs, w))
        for i in range(nd):
            for j in range(nd):
                a, bb = left[i], right[j]
                sel = np.where(a <= bb, s_left[i], s_right[j])
                sel = np.where(np.minimum(a, bb) >= w, s_top, sel)
                pair[k, i, j] = float(sel.sum())
    allowed = np.abs(np.subtract.outer(nums, nums)) <= b.macs
    pair = np.where(allowed[None], pair, -1e18)
    # forward/backward max-sum for the code and per-cut min-marginals
    fwd = np.zeros((nc, nd))
    fwd[0] = start
    for k in range(nc - 1):
        fwd[k + 1] = (fwd[k][:, None] + pair[k]).max(axis=0)
    bwd = np.zeros((nc, nd))
    bwd[-1] = end
    for k in range(nc - 2, -1, -1):
        bwd[k] = (pair[k] + bwd[k + 1][None, :]).max(axis=1)
    marg = fwd + bwd  # (nc, nd): best total with cut k at depth d
    idx = [int(np.argmax(marg[k])) for k in range(nc)]
    # a consistent path: back-track from the best end
    path = [int(np.argmax(fwd[-1] + end))]
    for k in range(nc - 2, -1, -1):
        path.append(int(np.argmax(fwd[k] + pair[k][:, path[-1]])))
    path.reverse()
    idx = path
    code = [nums[i] for i in idx]
    x = np.round(np.arange(0, blank.length + 1e-9, 0.02), 6)
    y = cut_profile(x, w, b, depths[idx])
    if mirror:
        y = w - y
    margins = []
    for k in range(nc):
        alt = np.delete(marg[k], idx[k])
        n_k = (seg_n[k - 1] if k > 0 else len(x_lo)) + (seg_n[k] if k < nc - 1 else len(x_hi))
        margins.append(float((marg[k, idx[k]] - alt.max()) / max(n_k, 1)) if len(alt) else 0.0)
    best_support = float(marg[0, idx[0]] / (len(x_lo) + sum(seg_n) + len(x_hi)))
    conf = float(np.clip(min(margins) / MARGIN_FULL, 0, 1) * np.clip(best_support / (0.5 * SUPPORT_CAP), 0, 1))
    info = {"code": code, "support": round(best_support, 3), "cut_margin": [round(m, 3) for m in margins],
            "confidence": round(conf, 3)}
    return code, np.column_stack([x, y]), info


# --- curves without a code: traced ---------------------------------------------------------------

TRACE_MARGIN_FULL = 4.0  # SNR units: a path beating every clearly different one by this much scores 1
EDGE_TOL_MM = 0.15  # the corners' own uncertainty: a curve may reach this far past the blade's edge
CUT_MIN_FRAC = 0.25  # an uncoded edge cut leaves at least this much of the blade's width
TRACK_MARGIN_MM = 0.35  # a groove keeps at least this much face to the blade's edges (and the walls)
GROOVE_MIN_MM = 0.3  # a groove is at least this wide (no cutter is narrower)
WEAK_RUN_MM, WEAK_RUN_SNR = 0.4, 6.0  # a stretch this long must average this support to be trusted
END_MM, END_PX = 0.25, 8.0  # the shoulder's and the tip's edges reach this far into the trace
INNER_GAP_COLS = 2  # raster columns of gap bridged in a run of inner edge
INNER_EDGE_FACTOR = 0.5  # a curve with a clear edge just inside it over INNER_EDGE_MM: below the review threshold
INNER_EDGE_MM = 0.25  # ... (a weak face edge against a bright wall is seen in runs of a few tenths of a mm)
# Where the two passes (walls at the path's step, then at the traced curve's slope) put the path over
# PASSES_APART_PX apart for PASSES_APART_MM, the path's place rests on the walls' model, which the
# camera from four corners knows only roughly: below the review threshold (two own validation sets +
# development seeds, 184 uncoded photos: 2 of the 5 curves outside the bounds not flagged otherwise
# part so, over 0.35-0.9 mm; 3 of 35 photos within the bounds and not flagged otherwise)
PASSES_APART_PX, PASSES_APART_MM, PASSES_APART_FACTOR = 1.0, 0.35, 0.5
# A curve's ends known to about this (px) score fully; from 3.3 px apart (less with any other doubt)
# they score below the review threshold: an end is then off by about the spread as often as not (own
# validation set + development seeds: unflagged ends outside the bounds had spreads of 3.2-3.9 px and
# were 2.6-3.5 px off; curves within the bounds, 3.2 px at most)
END_SPREAD_OK_PX = 2.0
WEB_MM = 0.2  # a double edge's two cuts stay this far from the blade's middle
# A track's groove is a smooth cutter path. Where its path collects less than BRIDGE_SNR on average
# over BRIDGE_WIN_MM the photo shows no edge there (the face against a table of its own shade beyond
# a division, a clutter mark, the groove's start), and the path only wanders after noise: the cutter
# path is carried across such a gap from the well-supported path either side (its value and slope
# over BRIDGE_ANCHOR_MM), over at most BRIDGE_MAX_MM; at an end, over at most END_BRIDGE_MAX_MM. A
# stretch shorter than the window is the noise of a real edge, not a gap.
BRIDGE_SNR, BRIDGE_WIN_MM = 4.0, 0.2
BRIDGE_ANCHOR_MM = 1.0
BRIDGE_MAX_MM, END_BRIDGE_MAX_MM = 4.0, 1.0
# At a track's division the groove goes through: the floor ends in a wall across the groove, whose
# corner (shifted by the parallax) crosses the curve, and beyond it the table shows through. The path
# there can follow that corner instead of the groove's edge, which the cutter runs through smoothly.
# Where the traced path within DIVISION_ZONE_MM of the division departs by over DIVISION_APART_PX from
# the cubic fitted to it over DIVISION_ANCHOR_MM either side, its place there rests on nothing the
# model can check: below the review threshold (own validation set + development seeds, 32 curves of
# the divided blank: the curves within the bounds departed by 1.2 px at most, the unflagged curve
# outside them by 6.5 px there, 0.3 mm of the path 4 px inwards along the floor's end)
DIVISION_ZONE_MM, DIVISION_ANCHOR_MM, DIVISION_APART_PX, DIVISION_FACTOR = 0.4, 1.0, 2.5, 0.5


def curve_band(blank: BlankSpec, name: str) -> tuple[float, float]:
    """The y range (mm) curve ``name`` can occupy for the blank's cut type.

    An edge cut's upper curve lies between the deepest cut (the code's deepest root, or a
    quarter of the width without a code) and the full width; a double edge's two curves each
    keep to their half; a track's curves lie inside the blade, off its outer edges.
    """
    w = blank.width
    if blank.cut is Cut.track:
        return TRACK_MARGIN_MM, w - TRACK_MARGIN_MM
    b = blank.bitting
    if blank.cut is Cut.edge:
        low = min(b.depths) - 0.3 if b is not None else CUT_MIN_FRAC * w
        return max(low, 0.1 * w), w + EDGE_TOL_MM
    deepest = (w - min(b.depths) + 0.3) if b is not None else 0.5 * w - WEB_MM
    deepest = min(deepest, 0.5 * w - WEB_MM)
    return (w - deepest, w + EDGE_TOL_MM) if name == "upper" else (-EDGE_TOL_MM, deepest)


def wall_depth(blank: BlankSpec) -> float:
    """Height (mm) of the wall under a curve: a groove's depth, or the blade's thickness."""
    return blank.thickness - blank.rib_thickness if blank.cut is Cut.track else blank.thickness


def _trace_all(gray, H, ppm, blank: BlankSpec, x_range: tuple[float, float], split: float | None,
               bgr: np.ndarray | None = None) -> dict:
    """The curves, name -> Trace, with one polarity for the whole key. Beyond ``split`` (a
    track's division) the groove goes through: its walls are the blade's whole thickness and
    what shows through it is the table, so either polarity counts there.

    A track's second pass denies support to a point with a clear parallel edge inside it
    (``edge_search``'s ``inner_rule``): its wall's two edges, face | wall and wall | floor, are of
    the same metal and light, and the inner one is the face's. (A double edge's far edge is against
    the table, of any shade; an edge cut's is the code's or the table's.)"""
    track = blank.cut is Cut.track
    searches = {n: edge_search(gray, H, ppm, blank, curve_band(blank, n), face_side(blank, n),
                               wall_depth(blank), x_range, split, blank.thickness, open_tip=track, inner_rule=track,
                               bgr=bgr)
                for n in blank.cut.curves}
    # The walls depend on the edge's slope, which a path's step (0 or 1 row per column on a
    # flank of slope 0.6) does not give: traced once with the walls at the step, then again
    # with them at each traced curve's own slope (a path on a wall's far edge has the face
    # edge's slope too: the far edge is the face edge's translated copy).
    first = _solve_all(searches, blank)
    second = _solve_all({n: es.at_slope(first[n].y) for n, es in searches.items()}, blank)
    for n, t in second.items():
        t.first_pass = first[n].y
        t.coarse = t.y
    if ppm > MAX_TRACE_PPM:
        # A sharp photo was traced at half its resolution, where a narrow wall's two edges merge:
        # each path is traced again at full resolution in a ribbon along it (``trace.CORRIDOR_PX``).
        # Its support, margins and flags stay the halved trace's: only its place changes.
        for n, t in second.items():
            fine = edge_search(gray, H, ppm, blank, curve_band(blank, n), face_side(blank, n), wall_depth(blank),
                               x_range, split, blank.thickness, open_tip=blank.cut is Cut.track, near=(t.x, t.y),
                               bgr=bgr)
            pol = t.polarities if t.polarities is not None else np.full(len(t.x), t.polarity)
            pol = np.where(np.interp(fine.raster.x, t.x, pol) >= 0, 1.0, -1.0)
            t.y = np.interp(t.x, fine.raster.x, fine.solve_near(pol))
    return second


def _solve_all(searches: dict, blank: BlankSpec) -> dict:
    """``_trace_all``'s paths for prepared searches (name -> EdgeSearch)."""
    if blank.cut is not Cut.track:  # against the table, whose shade may change behind the key
        out = {n: es.solve_switching() for n, es in searches.items()}
        for n, t in out.items():
            t.inner = searches[n].inner_edge(t.y)
        return out
    # The groove's two edges must not cross, nor run into the wall that shows under the other:
    # trace one freely and the other beyond it, both ways round and with either polarity; keep
    # the one whose free curve also stays clear of the other's wall, then the best supported.
    lo, up = searches["lower"], searches["upper"]

    def orders(pol) -> list:
        out = []
        yl, sl, _ = lo.path(pol)
        bu = up.bias_between(below=lo.wall_edge(yl) + GROOVE_MIN_MM)
        yu, su, _ = up.path(pol, bu)
        clash = float(np.mean(yl > up.wall_edge(yu) - GROOVE_MIN_MM))
        out.append(((clash > 0.02, -(sl + su)), pol, None, bu))
        yu, su, _ = up.path(pol)
        bl = lo.bias_between(above=up.wall_edge(yu) - GROOVE_MIN_MM)
        yl, sl, _ = lo.path(pol, bl)
        clash = float(np.mean(yu < lo.wall_edge(yl) + GROOVE_MIN_MM))
        out.append(((clash > 0.02, -(sl + su)), pol, bl, None))
        return out

    options = orders(1.0) + orders(-1.0)
    _, pol, bl, bu = min(options, key=lambda o: o[0])
    out = {"lower": lo.solve(pol, bl), "upper": up.solve(pol, bu)}
    for n, t in out.items():
        t.inner = searches[n].inner_edge(t.y)
    return out


def _close(flags: np.ndarray, gap: int) -> np.ndarray:
    """A boolean run with gaps of up to ``gap`` entries filled (a morphological closing)."""
    if len(flags) <= 2 * gap:
        return flags.astype(bool)
    ker = np.ones(2 * gap + 1)
    closed = np.convolve(flags.astype(float), ker, mode="same") > 0
    return ~(np.convolve((~closed).astype(float), ker, mode="same") > 0)


def _longest_run(flags: np.ndarray) -> int:
    """The length (entries) of the longest run of True."""
    edges = np.diff(np.concatenate([[0], flags.astype(int), [0]]))
    return int(np.max(np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1), initial=0))


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the runs of True."""
    e = np.diff(np.concatenate([[0], flags.astype(int), [0]]))
    return list(zip(np.flatnonzero(e == 1), np.flatnonzero(e == -1), strict=True))


def _anchor(x: np.ndarray, y: np.ndarray, sel: np.ndarray, at: float) -> tuple[float, float] | None:
    """(y, dy/dx) at ``at`` of the parabola fitted to the path's points ``sel``, or None if too few."""
    if sel.sum() < 6:
        return None
    p = np.polyfit(x[sel] - at, y[sel], 2)
    return float(p[2]), float(p[1])


def bridge_gaps(x: np.ndarray, y: np.ndarray, support: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """A track's path with its unsupported stretches replaced by the smooth cutter path.

    Inside, a gap (mean support below ``BRIDGE_SNR`` over ``BRIDGE_WIN_MM``) of at most
    ``BRIDGE_MAX_MM`` between well-supported path is a cubic Hermite curve from the value and slope
    of the path's parabola over ``BRIDGE_ANCHOR_MM`` either side; a gap at an end, of at most
    ``END_BRIDGE_MAX_MM``, is dropped (the ends are carried on from the path that remains).
    Returns x, y and the total length (mm) bridged or dropped.
    """
    if len(x) < 8:
        return x, y, 0.0
    step = float(np.median(np.diff(x)))
    n = max(1, int(round(BRIDGE_WIN_MM / max(step, 1e-9))))
    mean = np.convolve(np.pad(np.clip(support, 0, None), (n // 2, n - 1 - n // 2), mode="edge"),
                       np.ones(n) / n, mode="valid")
    weak = mean < BRIDGE_SNR
    y = y.copy()
    drop = np.zeros(len(x), bool)
    done = 0.0
    for i0, i1 in _runs(weak):
        length = (i1 - i0) * step
        if length < BRIDGE_WIN_MM:
            continue
        if i0 == 0 or i1 == len(x):
            if length <= END_BRIDGE_MAX_MM and (~weak).sum() >= 6:
                drop[i0:i1] = True
                done += length
            continue
        if length > BRIDGE_MAX_MM:
            continue
        xa, xb = x[i0 - 1], x[i1]
        left = _anchor(x, y, ~weak & (x <= xa) & (x >= xa - BRIDGE_ANCHOR_MM), xa)
        right = _anchor(x, y, ~weak & (x >= xb) & (x <= xb + BRIDGE_ANCHOR_MM), xb)
        if left is None or right is None:
            continue
        h = xb - xa
        t = (x[i0:i1] - xa) / h
        h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
        h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
        y[i0:i1] = h00 * left[0] + h10 * h * left[1] + h01 * right[0] + h11 * h * right[1]
        done += length
    return x[~drop], y[~drop], round(float(done), 3)


def division_departure(x: np.ndarray, y: np.ndarray, at: float) -> float:
    """How far (mm) a path y(x) departs, within ``DIVISION_ZONE_MM`` of x = ``at``, from the smooth
    cutter path across it: the cubic fitted to the path over ``DIVISION_ANCHOR_MM`` either side of
    that zone (0 where too little path lies either side to fit it)."""
    d = np.abs(x - at)
    zone = d <= DIVISION_ZONE_MM
    side = (d > DIVISION_ZONE_MM) & (d <= DIVISION_ZONE_MM + DIVISION_ANCHOR_MM)
    if not zone.any() or (side & (x < at)).sum() < 4 or (side & (x > at)).sum() < 4:
        return 0.0
    p = np.polyfit(x[side] - at, y[side], 3)
    return float(np.max(np.abs(y[zone] - np.polyval(p, x[zone] - at))))


END_PICK_PX = 1.0  # a carried end is supported by an edge found within this far of it (photo px)
END_PICK_CLEAR_PX = 1.5  # ... not within this far of the end itself, where the tip's or the handle's edge crosses
END_PICK_GAIN = 2.0  # another carried end replaces the parabola only with this much more support (SNR)


def gradient_noise(gray: np.ndarray, H: np.ndarray, blank: BlankSpec, ppm: float, every_px: float = 4.0) -> float:
    """The photo's gradient noise on the blade, measured once on wide profiles (a short one is all
    edge blur), one every ``every_px`` photo px along the blade."""
    xs0 = np.arange(0.5, blank.length - 0.5, every_px / ppm)
    probe = np.column_stack([xs0, np.full_like(xs0, 0.5 * blank.width)])
    return find_edges(gray, H, probe, np.tile([0.0, 1.0], (len(xs0), 1)), 0.25 * blank.width, 0.5 / ppm).noise


def _best_end(gray, H, ppm, noise, at, xe, cands) -> int:
    """Which carried end (of ``cands``, y over ``xe`` mm; the first the default) the photo's edge supports.

    A track's groove still bends at its ends, and how much the last traced stretch cannot say: a
    parabola over 1 mm overshoots where the groove turns within the end zone, a shorter one
    where the trace wobbles. The edge itself is still there up to a pixel or two from the tip's
    (or the handle's) edge, only too short to trace: the mean capped SNR of an edge within
    ``END_PICK_PX`` of each candidate decides, and another candidate wins only by ``END_PICK_GAIN``.
    """
    sel = np.abs(xe - at) >= END_PICK_CLEAR_PX / ppm
    if sel.sum() < 2:
        return 0
    score = []
    for ye in cands:
        base = np.column_stack([xe[sel], ye[sel]])
        hits = find_edges(gray, H, base, _model_normals(xe[sel], ye[sel]), SEARCH_PX / ppm, 0.5 / ppm,
                          k=3, noise=noise, step_ratio=3.0)
        near = np.abs(np.nan_to_num(hits.offset, nan=np.inf)) <= END_PICK_PX / ppm
        st = np.where(near, np.nan_to_num(hits.strength), 0.0).max(axis=1)
        score.append(float(np.mean(np.minimum(st / hits.noise, TRACE_CAP))))
    best = int(np.argmax(score))
    return best if score[best] >= score[0] + END_PICK_GAIN else 0


def _extend_to_ends(x: np.ndarray, y: np.ndarray, length: float, ds: float, smooth: bool,
                    pick=None) -> tuple[np.ndarray, np.ndarray, float]:
    """Carry a traced curve on to x = 0 and x = length from its last stretches traced.

    An edge cut is straight pieces (flanks and roots): a line fitted over the last ``ds``. A
    track's groove is a smooth path of a rotating cutter and still bends there (``smooth``): a
    parabola fitted over the last ``2 ds`` (the line missed a track's tip by 2-5 px on the
    development photos). Also returns how far (mm) the parabola and the line part at the ends:
    what the photo cannot tell there, the extrapolation's own uncertainty (0 for a line).
    ``pick(end, xe, candidates) -> index``: which of the carried ends to take (the parabola over
    ``2 ds``, over ``ds``, the line), e.g. the one the photo's edge in the end zone supports; by
    default the parabola over ``2 ds``.
    """
    xs, ys = [x], [y]
    step = float(np.median(np.diff(x))) if len(x) > 1 else 0.0
    spread = 0.0
    for end in (0.0, length):
        last = x[0] if end == 0.0 else x[-1]
        dist = np.abs(x - last)
        near = dist <= ds
        if abs(end - last) < 1e-9 or near.sum() < 2:
            continue
        line = np.polyfit(x[near], y[near], 1)
        wide = dist <= 2 * ds
        model = np.polyfit(x[wide], y[wide], 2) if smooth and wide.sum() >= 6 else line
        n = max(1, int(np.ceil(abs(end - last) / max(step, 1e-9))))
        xe = last + (end - last) * np.arange(1, n + 1) / n
        ye = np.polyval(model, xe)
        spread = max(spread, float(abs(ye[-1] - np.polyval(line, end))))
        if pick is not None and model is not line:
            short = np.polyfit(x[near], y[near], 2) if near.sum() >= 6 else line
            cands = [ye, np.polyval(short, xe), np.polyval(line, xe)]
            ye = cands[pick(end, xe, cands)]
        if end == 0.0:
            xs.insert(0, xe[::-1])
            ys.insert(0, ye[::-1])
        else:
            xs.append(xe)
            ys.append(ye)
    return np.concatenate(xs), np.concatenate(ys), spread


def trace_curves(gray: np.ndarray, blank: BlankSpec, corners: dict,
                 coarse: dict | None = None, bgr: np.ndarray | None = None) -> dict[str, tuple[np.ndarray, dict]]:
    """Every curve of ``blank`` traced without a code: name -> ((n, 2) mm edge, info).

    All the curves of a key share one polarity (the face is brighter, or darker, than what lies
    beyond every edge of it: the table, or a groove's floor), except across a track's division
    (beyond it the groove shows the table, not its floor); a track's lower curve lies below its
    upper one. Next to the shoulder and the tip the handle's and the tip's edges cross the
    curve: it is traced from ``END_MM`` inside and carried on to the ends along its slope.
    ``info``: ``support`` (mean capped SNR along the path), ``margin`` (the 5th percentile over
    x of the lead, SNR units, of the best path over any path clearly off it there),
    ``confidence`` 0..1, ``polarity`` (per section). ``coarse``: a dict to fill with each curve's
    halved-raster trace (n, 2) mm (the curve itself on a photo traced at full resolution).
    ``bgr``: the photo in colour (BGR), for face edges seen in colour only (``trace.edge_search``).
    """
    H = homography(blade_frame(blank), corners_array(corners))
    ppm = px_per_mm(H, blank)
    end = max(END_MM, END_PX / ppm)
    split = None
    if blank.cut is Cut.track and blank.division is not None and end < blank.division < blank.length - end:
        split = blank.division
    sections = [_trace_all(gray, H, ppm, blank, (end, blank.length - end), split, bgr)]
    # (for the ends' choice a profile every 16 px is enough: 20 ms per 12 MP photo, not 75)
    noise = gradient_noise(gray, H, blank, ppm, 16.0) if blank.cut is Cut.track else 0.0
    out = {}
    for n in blank.cut.curves:
        parts = [sec[n] for sec in sections]
        x = np.concatenate([t.x for t in parts])
        y = np.concatenate([t.y for t in parts])
        sup = np.concatenate([t.support for t in parts])
        mar = np.concatenate([t.margin for t in parts])
        # The longest stretch with a clear edge just inside the path: there the path may be a
        # wall's far edge and the face's edge the one inside it (the wall's predicted width off).
        # a weak face edge against a wall shows in most columns, not all: gaps of a few columns
        # (noise, a scratch) do not end its run
        step_mm = float(np.median(np.diff(parts[0].x)))
        inner_mm = _longest_run(_close(np.concatenate([t.inner for t in parts]), INNER_GAP_COLS)) * step_mm
        # the flags are the halved trace's (what they were measured on), its place the full-resolution one's
        yc = np.concatenate([t.coarse if t.coarse is not None else t.y for t in parts])
        apart = np.concatenate([np.abs(yc0 - t.first_pass) if t.first_pass is not None else np.zeros(len(t.y))
                                for yc0, t in zip(np.split(yc, np.cumsum([len(t.y) for t in parts])[:-1]), parts,
                                                  strict=True)]) * ppm > PASSES_APART_PX
        apart_mm = _longest_run(_close(apart, INNER_GAP_COLS)) * step_mm
        # the traced path's departure from the smooth cutter path at a track's division
        division_px = division_departure(x, yc, split) * ppm if split is not None else 0.0
        keep = np.concatenate([[True], np.diff(x) > 1e-9])
        x, sup_k = x[keep], sup[keep]
        bridged = 0.0
        xc = x
        if blank.cut is Cut.track:
            xc, yc, _ = bridge_gaps(x, yc[keep], sup_k)
            x, y, bridged = bridge_gaps(x, y[keep], sup_k)
        else:
            yc, y = yc[keep], y[keep]
        chosen = {}
        if blank.cut is Cut.track:
            def pick(at, xe, cands, chosen=chosen):
                chosen[at] = _best_end(gray, H, ppm, noise, at, xe, cands)
                return chosen[at]
        else:
            pick = None
        x, y, _ = _extend_to_ends(x, y, blank.length, 2 * end, blank.cut is Cut.track, pick)
        # the halved trace's ends go the same way (its spread, the flag, stays the parabola's)
        xc, yc, spread = _extend_to_ends(xc, yc, blank.length, 2 * end, blank.cut is Cut.track,
                                         (lambda at, xe, cands, c=chosen: c.get(at, 0)) if chosen else None)
        if coarse is not None:
            coarse[n] = np.column_stack([xc, yc])
        margin = float(np.percentile(mar, 5))
        support = float(np.mean(sup))
        # The weakest stretch: a path can cross a short gap in the edge on its neighbours' word,
        # not a long one (and the ends are carried on from the last stretches traced).
        win = max(1, int(round(WEAK_RUN_MM / max(float(np.median(np.diff(parts[0].x))), 1e-9))))
        weakest = float(np.min(np.convolve(np.clip(sup, 0, None), np.ones(win) / win, mode="valid"))) \
            if len(sup) >= win else float(np.mean(sup))
        conf = float(np.clip(margin / TRACE_MARGIN_FULL, 0, 1) * np.clip(support / (0.5 * TRACE_CAP), 0, 1)
                     * np.clip(weakest / WEAK_RUN_SNR, 0, 1)
                     * np.clip(END_SPREAD_OK_PX / max(spread * ppm, 1e-9), 0, 1)
                     * (INNER_EDGE_FACTOR if inner_mm >= INNER_EDGE_MM else 1.0)
                     * (PASSES_APART_FACTOR if apart_mm >= PASSES_APART_MM else 1.0)
                     * (DIVISION_FACTOR if division_px > DIVISION_APART_PX else 1.0))
        out[n] = (np.column_stack([x, y]), {
            "method": "trace", "support": round(support, 3), "weakest": round(weakest, 3),
            "margin": round(margin, 3), "end_spread_px": round(spread * ppm, 2), "inner_edge_mm": round(inner_mm, 3),
            "passes_apart_mm": round(apart_mm, 3), "division_px": round(division_px, 2), "bridged_mm": bridged, "polarity": [int(t.polarity) for t in parts],
            "confidence": round(conf, 3),
        })
    if blank.cut is Cut.track:
        lo, up = out["lower"][0], out["upper"][0]
        lo[:, 1] = np.minimum(lo[:, 1], np.interp(lo[:, 0], up[:, 0], up[:, 1]))
    return out
