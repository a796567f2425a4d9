"""Trace a face edge along the blade without clicks: an optimal path through the rectified blade.

The blade is resampled from the photo into a raster in the blade frame (a column and a row every
photo pixel, or every other one on a sharp photo, through the homography of the corners), and
the edge is the path y(x), one row per column, that collects the most face-edge support: the
gradient across the path (projected on the normal of the path's own slope), towards the face
with one polarity, in noise units and capped, minus a small price per row of slope. A dynamic
programme over the columns finds it exactly; forward and backward passes give, at every
column, the best path forced through any other row, so the *margin* of the chosen path over
the best clearly different one says how ambiguous the photo is there.

A sharp photo is traced on a halved raster, then again at full resolution in a narrow ribbon
along that path (``ribbon``, ``edge_search``'s ``near``): there a narrow wall's two edges are apart.

Three things the photo shows beside a face edge are handled by the model, not by luck:
- the key's side wall (under tilt): its far edge lies outside the face by the wall's projected
  width (``walls.wall_offsets``); a path on an edge of its own is credited with the crest of
  the edge found one wall's width outwards, so the face edge (face + wall's far edge) beats the
  wall's far edge (far edge + table), and a path on the bare face a wall's width inside the
  only edge there gets nothing (the far edge confirms a face edge, it does not make one); and,
  at full resolution (for a track's groove, on any raster), a path with a clear parallel edge
  inside it, up to about a wall's width away, is on the far edge itself, the inner one being the
  face's: it gets nothing (``_inner_copy``);
- the warding grooves of the blank's profile draw straight lines along x on the face: a flat
  path on one of them is not credited (a cut's root cannot be told from a warding line there);
- the blade's outer edges, and the other curve: the caller gives the band of y the curve can
  occupy for its cut type.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.worker.vision.edges import STEP_MONOTONE, apply_h
from services.worker.vision.walls import PRIOR_FOCAL_FRAC, camera_from_homography, wall_offsets
from shared.schemas.blank import BlankSpec

COLOUR_MIN_NOISE = 0.05  # grey levels per px: a chroma channel flatter than this carries no colour (a grey photo)
SUPPORT_CAP = 10.0  # SNR units: beyond this an edge is simply "there" (a glint cannot outvote a flank)
MAX_SLOPE = 2.0  # |dy/dx| the path may take (a row per column each): a 53-degree cutter's flank
STEEP_TAN = float(np.tan(np.arctan(MAX_SLOPE) + np.radians(12)))  # an edge steeper than the path can go (12 degrees of slack) is not this curve
SLOPE_PRICE = 0.35  # SNR units per row of rise per column: a mild preference for straight
MAX_TRACE_PPM = 30.0  # a sharper photo is traced at half its resolution (then snapped at full)
MAX_PARALLAX = np.tan(np.radians(60))  # the wall's far edge is at most this many depths away
WALL_MIN_PX = 1.5  # a wall narrower than this merges with the face edge in the blur
WALL_BONUS = 1.0  # credit for the wall's far edge, relative to the face edge's own
WARDING_PX = 1.25  # a flat path this close (px) to a warding line gets no support from it
WARDING_MAX_SLOPE = 0.3  # ... "flat": the line is straight along x
STEP_SPAN_PX = 3  # raster px either side at which a crest must look like a step
SWITCH_PRICE = 15.0  # SNR units for the path's polarity to change (the background behind it)
INNER_PX = (2, 4)  # raster rows inside a path where a wall's near edge would lie (a narrow wall)
INNER_SNR = 5.0  # ... and how clear an edge there must be to count
OUTLINE_CLEAR_PX = 3.0  # raster px from the blade's outer edges where no inner edge is looked for
INNER_WALL_TOL = 0.3  # ... or about one predicted wall's width inside (its share of error), where wider
SLOPE_SMOOTH_MM = 0.3  # a traced curve's slope, for its walls, is averaged over this much x
# The wall's far edge is credited within FAR_PX rows of where the camera puts it, but never within
# FAR_GAP_ROWS of the path: a narrow predicted wall's window (a wall of 2 rows, +-2) held the path's own
# crest, so any clear edge was credited twice and a wall's far edge (development TRK-A-s1000 at
# 1600x1200, 4 px outside a faint face edge) outscored the face edge credited with it.
FAR_PX, FAR_GAP_ROWS = 2, 2
NEAR_MIN_SNR = 2.5  # a path's own edge at least this clear is confirmed by the wall's far edge
MARGIN_AWAY_PX = 2.5  # an alternative path counts as different where it is this far from the best
# On the halved raster of a sharp photo a visible wall a few pixels wide merges with the face edge:
# their two crests, a row or two apart, blur into one between them, and the path takes it (off by
# half the wall). The path is traced again at the photo's full resolution within CORRIDOR_PX of it
# (a wall of up to twice that: the halved path lies between its two edges), in a ribbon along it.
CORRIDOR_PX = 6.0
RIBBON_RISE = 1  # rows per column a path in the ribbon may rise against the traced path's (smoothed) slope
# A wall's far edge is the face edge's translated copy, always outwards of it: a path with a clear
# parallel step edge inside it (INNER_SNR, and INNER_RATIO of the path's own: the two edges part the
# wall's shade from the face's and from the floor's, of the same metal under the same light, so they
# are alike in contrast, where a scratch on the face is much fainter), at most the predicted wall plus
# WALL_ERR_FRAC of the parallax's whole length away (the camera from four corners misjudges the
# parallax by that much: 3 rows predicted where the far edge is 10 away, at 13 degrees of tilt), is
# on the far edge, and gets no support there. Applied in the full-resolution ribbon (on the halved
# raster the two crests of a narrow wall are one), and for a track's curves also in the traced
# raster's second pass (``edge_search``'s ``inner_rule``): a groove wall's far edge is wall against
# the groove's floor, the face's own metal, so the two edges are alike wherever the wall shows. A
# double edge's far edge is wall against the table, of any shade: there the rule lost a curve on
# our check seeds (docs/vision.md, round 5).
INNER_RATIO = 0.5
WALL_ERR_FRAC = 0.5
# A camera from four corners that implies less tilt than this has an ill-conditioned focal length (the
# homography's perspective terms are within the corners' noise): on the development and validation
# photos at 0 degrees it came out 0.8-4.8 times the truth (from 13 degrees, 0.8-1.2 times), and a
# focal length four times too long predicts a quarter of the walls' parallax, so a groove wall 15 px
# wide was traced on its far edge. Such a view is posed at the walls' prior focal length instead.
NEAR_FRONTAL_DEG = 5.0


def parallax(H: np.ndarray, size: tuple[int, int], depth: float, base: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """``walls.wall_offsets`` (n,) mm, but for a nearly frontal view (``NEAR_FRONTAL_DEG``) with the
    camera posed from ``H`` at the walls' prior focal length instead of the ill-conditioned one."""
    _, R, _ = camera_from_homography(H, size)
    if np.degrees(np.arccos(min(1.0, abs(float(R[2, 2]))))) >= NEAR_FRONTAL_DEG:
        return wall_offsets(H, size, depth, base, normal)
    return wall_offsets(H, size, depth, base, normal, focal=PRIOR_FOCAL_FRAC * size[0])


@dataclass
class Trace:
    """A traced edge: ``x``, ``y`` (n,) mm in the blade frame, one point per raster column.

    ``support`` (n,) capped SNR collected at each column; ``margin`` (n,) by how much (SNR units,
    summed over the path) the best path beats the best one forced at least ``MARGIN_AWAY_PX``
    away at that column; ``polarity`` +1 where the face is brighter than what lies beyond it
    (for a path that may switch, the one it keeps most).
    """

    x: np.ndarray
    y: np.ndarray
    support: np.ndarray
    margin: np.ndarray
    polarity: float
    score: float
    inner: np.ndarray | None = None  # (n,) bool: ``EdgeSearch.inner_edge`` along the path
    polarities: np.ndarray | None = None  # (n,) +-1 per column, for a path that may switch
    first_pass: np.ndarray | None = None  # (n,) mm: y of the first pass's path (walls at the step), if two
    coarse: np.ndarray | None = None  # (n,) mm: y of the halved raster's path, if traced again at full resolution


def warding_lines(blank: BlankSpec) -> np.ndarray:
    """y (mm) of the lines the profile's warding draws on the face: breaks of its top surface."""
    if not blank.profile:
        return np.zeros(0)
    poly = np.array(list(blank.profile) + [blank.profile[0]], float)
    ys = poly[:-1, 0]
    top = np.full(len(ys), -np.inf)
    for (y0, z0), (y1, z1) in zip(poly[:-1], poly[1:], strict=True):
        if abs(y1 - y0) < 1e-9:
            continue
        u = (ys - y0) / (y1 - y0)
        ok = (u >= -1e-9) & (u <= 1 + 1e-9)
        top[ok] = np.maximum(top[ok], z0 + u[ok] * (z1 - z0))
    z = poly[:-1, 1]
    on_top = (z >= top - 1e-6) & (ys > 1e-6) & (ys < blank.width - 1e-6)
    return np.unique(np.round(ys[on_top], 6))


@dataclass
class Raster:
    """The rectified blade: gradients (columns x rows) of the photo sampled in the blade frame."""

    x: np.ndarray  # (C,) mm
    y: np.ndarray  # (R,) mm, increasing
    gx: np.ndarray  # (C, R) grey levels per mm
    gy: np.ndarray
    noise: float  # robust gradient noise, same unit
    ppm: float  # raster px per mm (the photo's, or half of it on a reduced photo)
    step: np.ndarray  # (C, R) bool: the photo looks like a step here, not a thin line (a scratch)
    centre: np.ndarray | None = None  # (C,) mm: a ribbon's path; its rows are then ``y`` off it
    colour: Colour | None = None  # the photo's chroma on the same grid (None: a grey photo)


@dataclass
class Colour:
    """The chroma of a raster along its colour axis (``colour_axis``): gradients and noise as Raster's."""

    gx: np.ndarray  # (C, R) axis units per mm
    gy: np.ndarray
    noise: float
    step: np.ndarray  # (C, R) bool, as Raster.step


def chroma(image: np.ndarray) -> np.ndarray | None:
    """(h, w, 2) float32 chroma (Cr, Cb of YCrCb: colour without luminance) of a BGR photo, or
    None for a grey one (a single channel)."""
    if image.ndim != 3:
        return None
    img = image if image.dtype == np.uint8 else np.asarray(image, np.float32)  # (cvtColor: no float64)
    ycc = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2YCrCb)
    return np.ascontiguousarray(ycc[..., 1:], dtype=np.float32)


def _chroma_box(bgr: np.ndarray, pts: np.ndarray, pad: int = 8) -> tuple[np.ndarray | None, np.ndarray]:
    """The chroma of the photo's box around points ``pts`` (n, 2) px (padded), and the box's
    corner (x, y) px: converting only what a raster samples (the whole 12 MP photo takes 0.3 s)."""
    c0 = np.maximum(np.floor(pts.min(axis=0)).astype(int) - pad, 0)
    c1 = np.minimum(np.ceil(pts.max(axis=0)).astype(int) + pad, [bgr.shape[1], bgr.shape[0]])
    c1 = np.maximum(c1, c0 + 1)
    return chroma(bgr[c0[1]:c1[1], c0[0]:c1[0]]), c0


def _shift(c0: np.ndarray) -> np.ndarray:
    """The 3x3 map from photo px to px of a box cornered at ``c0``."""
    return np.array([[1.0, 0, -c0[0]], [0, 1.0, -c0[1]], [0, 0, 1.0]])


def colour_axis(planes: np.ndarray, d: float) -> np.ndarray | None:
    """The colour axis of rectified, smoothed chroma ``planes`` (C, R, 2) (``d`` mm per row):
    each channel in units of its own gradient noise, the direction of their largest joint
    gradient across the rows (the structure tensor's first eigenvector; in a blade frame mostly
    the key against the table). Returns the weights (2,) of the channels in the one image along
    it, or None when the chroma is flat (a grey photo: no colour edge to see)."""
    g = [np.gradient(planes[..., i], d, axis=1) for i in range(2)]
    n = np.array([_noise(gi) for gi in g])
    if np.any(n * d < COLOUR_MIN_NOISE):
        return None
    w = [gi / ni for gi, ni in zip(g, n, strict=True)]
    T = np.array([[np.sum(w[i] * w[j]) for j in range(2)] for i in range(2)])
    _, vec = np.linalg.eigh(T)
    return vec[:, -1] / n


def _colour(planes: np.ndarray | None, d: float, axis: np.ndarray | None = None) -> Colour | None:
    """The Colour of rectified, smoothed chroma ``planes`` (C, R, 2) along ``axis`` (its own by default)."""
    if planes is None:
        return None
    if axis is None:
        axis = colour_axis(planes, d)
        if axis is None:
            return None
    q = np.ascontiguousarray(planes @ axis.astype(np.float32))
    gy = np.gradient(q, d, axis=1)
    gx = np.gradient(q, d, axis=0) if q.shape[0] > 1 else np.zeros_like(q)
    return Colour(gx, gy, _noise(gy), _step_edges(q))


def _blade_grid(H: np.ndarray, ppm: float, x0: float, x1: float, y0: float, y1: float):
    """A blade-frame grid a pixel apart: (d mm per px, xs, ys, M), M mapping grid (j, i) to
    photo px (for ``cv2.warpPerspective`` with ``WARP_INVERSE_MAP``)."""
    d = 1.0 / ppm
    xs = np.arange(x0, x1 + 1e-9, d)
    ys = np.arange(y0, y1 + 1e-9, d)
    return d, xs, ys, H @ np.array([[d, 0.0, xs[0]], [0.0, d, ys[0]], [0.0, 0.0, 1.0]])


def _grid_chroma(bgr: np.ndarray, H: np.ndarray, M: np.ndarray, xs: np.ndarray, ys: np.ndarray,
                 x1: float, y1: float) -> np.ndarray | None:
    """The photo's chroma on the grid (``_blade_grid`` over x0..x1, y0..y1 mm) as (C, R, 2),
    smoothed as the grey raster, converting only the photo's box the band covers; None for a
    grey photo."""
    x0, y0 = xs[0], ys[0]
    planes, c0 = _chroma_box(bgr, apply_h(H, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])))
    if planes is None:
        return None
    pl = cv2.warpPerspective(planes, _shift(c0) @ M, (len(xs), len(ys)), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_REPLICATE).transpose(1, 0, 2).astype(np.float32)
    return cv2.GaussianBlur(pl, (0, 0), sigmaX=0.8, sigmaY=0.8)


def _step_edges(img: np.ndarray) -> np.ndarray:
    """(C, R) bool: brighter on one side than on the other a few rows away, monotonically: an
    edge, not a scratch or a thin line, whose crest is as bright on both sides (as edges.find_edges)."""
    k = STEP_SPAN_PX
    pad = np.pad(img, ((0, 0), (k, k)), mode="edge")
    lo, hi = pad[:, :-2 * k], pad[:, 2 * k:]
    return np.abs(hi - lo) >= STEP_MONOTONE * (np.abs(hi - img) + np.abs(img - lo))


def ribbon(gray: np.ndarray, H: np.ndarray, ppm: float, x: np.ndarray, centre: np.ndarray,
           span: tuple[float, float], noise: float, bgr: np.ndarray | None = None,
           colour: tuple[np.ndarray, float] | None = None) -> Raster:
    """The photo at its full resolution in a ribbon along a path ``centre`` (C,) mm at ``x``: row i
    of column j is the blade point (x[j], centre[j] + y[i]), y from ``span[0]`` to ``span[1]`` mm
    (a pixel apart, 0 among them). Its gradients are the blade frame's (the ribbon is sheared along the path's slope);
    ``noise`` is the full-resolution gradient noise (a ribbon along an edge is mostly edge);
    ``bgr`` the photo in colour, and ``colour`` its full-resolution axis and noise (``full_colour``)."""
    d = 1.0 / ppm
    offs = np.arange(np.ceil(span[0] / d - 1e-9), np.floor(span[1] / d + 1e-9) + 1) * d
    pts = np.column_stack([np.repeat(x, len(offs)), (centre[:, None] + offs[None, :]).ravel()])
    px = apply_h(H, pts).reshape(len(x), len(offs), 2).astype(np.float32)
    img = cv2.remap(np.asarray(gray, np.float32), px[..., 0], px[..., 1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    img = cv2.GaussianBlur(img, (0, 0), sigmaX=0.8, sigmaY=0.8)
    gy = np.gradient(img, d, axis=1)
    along = np.gradient(img, d, axis=0) if len(x) > 1 else np.zeros_like(img)
    slope = np.gradient(centre, x) if len(x) > 1 else np.zeros(len(x))
    gx = along - slope[:, None] * gy  # d/dx at fixed y = d/dx along the ribbon - the path's slope x d/dy
    col = None
    planes, c0 = (None, None) if bgr is None or colour is None else _chroma_box(bgr, px.reshape(-1, 2))
    if planes is not None:
        pl = cv2.remap(planes, px[..., 0] - np.float32(c0[0]), px[..., 1] - np.float32(c0[1]), cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE)
        c = _colour(cv2.GaussianBlur(pl, (0, 0), sigmaX=0.8, sigmaY=0.8), d, colour[0])
        col = Colour(c.gx - slope[:, None] * c.gy, c.gy, colour[1], c.step)
    return Raster(x, offs, gx, gy, noise, ppm, _step_edges(img), centre, col)


def rectify(gray: np.ndarray, H: np.ndarray, ppm: float, x0: float, x1: float, y0: float, y1: float,
            bgr: np.ndarray | None = None) -> Raster:
    """Sample the photo on a blade-frame grid, a pixel apart both ways, smoothed by ~1 px.
    ``bgr``: the photo in colour (as ``gray``), whose chroma is sampled too (``Raster.colour``).

    A photo sharper than ``MAX_TRACE_PPM`` is first halved (a Gaussian pyramid step, so nothing
    aliases): a path a pixel off is snapped to the edge afterwards anyway, and the halved raster
    is a quarter of the work.
    """
    if ppm > MAX_TRACE_PPM:
        corners = apply_h(H, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))
        pad = 8
        c0 = np.maximum(np.floor(corners.min(axis=0)).astype(int) - pad, 0)
        c1 = np.minimum(np.ceil(corners.max(axis=0)).astype(int) + pad, [gray.shape[1], gray.shape[0]])
        crop = np.ascontiguousarray(gray[c0[1]:c1[1], c0[0]:c1[0]])
        small = cv2.pyrDown(crop)
        small_bgr = None if bgr is None else cv2.pyrDown(np.ascontiguousarray(bgr[c0[1]:c1[1], c0[0]:c1[0]]))
        # pyrDown: small pixel (i, j) is the 5-tap mean centred on crop pixel (2i, 2j)
        T = np.array([[0.5, 0, -0.5 * c0[0]], [0, 0.5, -0.5 * c0[1]], [0, 0, 1.0]])
        return rectify(small, T @ H, 0.5 * ppm, x0, x1, y0, y1, small_bgr)
    # raster pixel (j, i) is blade point (xs[j], ys[i]); one warp samples them all (bilinear,
    # edge values outside, as edges.sample: the same interpolation without a per-point map)
    d, xs, ys, M = _blade_grid(H, ppm, x0, x1, y0, y1)
    img = cv2.warpPerspective(gray, M, (len(xs), len(ys)), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REPLICATE).T.astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), sigmaX=0.8, sigmaY=0.8)
    gx = np.gradient(img, d, axis=0)
    gy = np.gradient(img, d, axis=1)
    # A scratch or a thin line also has a gradient crest, but the photo is about as bright on
    # both sides of it: compare the brightness a few pixels either side (as edges.find_edges).
    colour = None if bgr is None else _colour(_grid_chroma(bgr, H, M, xs, ys, x1, y1), d)
    return Raster(xs, ys, gx, gy, _noise(gy), ppm, _step_edges(img), colour=colour)


def _noise(gy: np.ndarray) -> float:
    """The robust noise of a raster's gradient (most of a blade is flat)."""
    return float(1.4826 * np.median(np.abs(gy - np.median(gy))) + 1e-6)


def full_noise(gray: np.ndarray, H: np.ndarray, ppm: float, x0: float, x1: float, y0: float, y1: float) -> float:
    """The gradient noise at the photo's full resolution over a blade-frame band (a ribbon along an
    edge is mostly edge and cannot tell it), sampled and smoothed as ``rectify`` does."""
    d, xs, ys, M = _blade_grid(H, ppm, x0, x1, y0, y1)
    img = cv2.warpPerspective(gray, M, (len(xs), len(ys)), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), sigmaX=0.8, sigmaY=0.8)
    return _noise(np.gradient(img, d, axis=0))


def full_colour(bgr: np.ndarray | None, H: np.ndarray, ppm: float, x0: float, x1: float, y0: float,
                y1: float) -> tuple[np.ndarray, float] | None:
    """The colour axis and its gradient noise at the photo's full resolution over a blade-frame
    band (for a ribbon, as ``full_noise``), or None for a grey photo."""
    if bgr is None:
        return None
    d, xs, ys, M = _blade_grid(H, ppm, x0, x1, y0, y1)
    pl = _grid_chroma(bgr, H, M, xs, ys, x1, y1)
    if pl is None:
        return None
    axis = colour_axis(pl, d)
    if axis is None:
        return None
    return axis, _colour(pl, d, axis).noise


def _smooth_slope(y: np.ndarray, x: np.ndarray, ppm: float) -> np.ndarray:
    """dy/dx (n,) of a traced curve, averaged over ``SLOPE_SMOOTH_MM`` (its steps are rows)."""
    n = max(1, int(round(SLOPE_SMOOTH_MM * ppm)))
    m = np.gradient(y, x) if len(y) > 1 else np.zeros(len(y))
    if len(m) > n:
        m = np.convolve(np.pad(m, (n // 2, n - 1 - n // 2), mode="edge"), np.ones(n) / n, mode="valid")
    return m


@dataclass
class EdgeSearch:
    """One curve's search: the raster and its supports for both polarities, ready to solve."""

    raster: Raster
    shifts: np.ndarray  # (2K+1,) rows per column a path may rise
    S: dict  # polarity -> (2K+1, C, R) support of a path through (c, r) arriving with each slope
    wall: np.ndarray  # (C, 2) mm: the parallax (dx, dy) of the wall's far edge, per column
    out: float  # +1: beyond the face is +y
    split: int | None = None  # first column beyond ``split_x`` (edge_search), or None
    A: np.ndarray | None = None  # (2K+1, C, R) |gradient| across a path of each slope
    outline: tuple[float, ...] = ()  # y (mm) of the blade's own straight edges: not a wall's near edge
    build: object = None  # slope (C,) or None -> (S, A): the supports rebuilt with the walls at that slope

    def at_slope(self, y: np.ndarray) -> EdgeSearch:
        """The same search with every column's wall at the slope of a traced curve y (C,) mm,
        smoothed over ``SLOPE_SMOOTH_MM``, instead of at the path's step."""
        S, A = self.build(np.clip(_smooth_slope(y, self.raster.x, self.raster.ppm), -MAX_SLOPE, MAX_SLOPE))
        return EdgeSearch(self.raster, self.shifts, S, self.wall, self.out, self.split, A, self.outline, self.build)

    def wall_edge(self, y: np.ndarray) -> np.ndarray:
        """(C,) mm: how far beyond a path y (C,) the visible wall below it ends (the path where hidden)."""
        m = np.gradient(y, self.raster.x) if len(y) > 1 else np.zeros_like(y)
        shift = self.wall[:, 1] - m * self.wall[:, 0]
        return y + self.out * np.maximum(self.out * shift, 0.0)

    def bias_between(self, below: np.ndarray | None = None, above: np.ndarray | None = None) -> np.ndarray:
        """(C, R) bias forbidding rows not above ``below`` / not below ``above`` (y per column, mm)."""
        y = self.raster.y[None, :]
        ok = np.ones((len(self.raster.x), len(self.raster.y)), bool)
        if below is not None:
            ok &= y > below[:, None]
        if above is not None:
            ok &= y < above[:, None]
        return np.where(ok, 0.0, -1e3).astype(np.float32)

    def path(self, pol, bias: np.ndarray | None = None) -> tuple[np.ndarray, float, np.ndarray]:
        """The best path's y (C,) mm, its score and its support per column (no margins)."""
        rows, sup, _, score = _solve(self.S[pol], self.shifts, bias, margins=False, cache=self._cache(pol, bias))
        return self.raster.y[rows], score, sup

    def _cache(self, pol, bias) -> dict:
        """Where the forward pass of this polarity and bias is kept (a path, then its solve)."""
        key = (float(pol), id(bias))
        if not hasattr(self, "_forwards"):
            self._forwards = {}
        return self._forwards.setdefault(key, {"bias": bias})

    def solve(self, pol: float, bias: np.ndarray | None = None) -> Trace:
        rows, sup, margin, score = _solve(self.S[pol], self.shifts, bias, cache=self._cache(pol, bias))
        return Trace(self.raster.x, self._subrow(rows), sup, margin, pol, score)

    def solve_switching(self) -> Trace:
        """The best path when the polarity may change along it (at ``SWITCH_PRICE``): the edge of
        a key against a table whose shade changes behind it (a white card, a dark cloth)."""
        R = len(self.raster.y)
        K = len(self.shifts) // 2
        gap = np.full((len(self.shifts), len(self.raster.x), K + 1), -1e3, np.float32)
        S2 = np.concatenate([self.S[1.0], gap, self.S[-1.0]], axis=2)
        rows, sup, margin, score = _solve(S2, self.shifts, None, layer=R)
        pol = np.where(rows < R, 1.0, -1.0)
        phys = np.where(rows < R, rows, rows - R - (K + 1))
        pmain = float(np.sign(np.sum(pol)) or 1.0)
        return Trace(self.raster.x, self._subrow(phys), sup, margin, pmain, score, polarities=pol)

    def solve_near(self, polarity: np.ndarray) -> np.ndarray:
        """y (C,) mm of the best path of a ribbon's search (``edge_search``'s ``near``), with
        the polarity (C,) +-1 per column of the path it follows."""
        inside = np.flatnonzero(np.abs(self.raster.y) <= CORRIDOR_PX / self.raster.ppm + 1e-9)
        r0, r1 = int(inside[0]), int(inside[-1]) + 1  # the corridor: no path beyond it
        S = np.where((polarity > 0)[None, :, None], self.S[1.0][:, :, r0:r1], self.S[-1.0][:, :, r0:r1])
        rows, _, _, _ = _solve(S, self.shifts, None, margins=False)
        return self._subrow(rows + r0)

    def inner_edge(self, y: np.ndarray) -> np.ndarray:
        """(C,) bool: a clear step edge lies ``INNER_PX`` rows inside a path y (C,) mm, towards
        the face, at the path's slope. Inside a face edge lies the face, so such an edge says
        the path may be the far edge of a wall whose near edge is the face's (diagnostic: the
        path itself is chosen without it)."""
        if self.A is None:
            return np.zeros(len(y), bool)
        d = self.raster.y[1] - self.raster.y[0]
        R = self.A.shape[2]
        rows = np.clip(np.round((y - self.raster.y[0]) / d).astype(int), 0, R - 1)
        m = np.gradient(rows.astype(float)) if len(rows) > 1 else np.zeros(len(rows))
        k = np.clip(np.round(m).astype(int) + len(self.shifts) // 2, 0, len(self.shifts) - 1)
        c = np.arange(len(rows))
        inward = int(-self.out)
        found = np.zeros(len(rows), bool)
        # The wall the camera predicts under the path, in rows: if the path is that wall's far
        # edge, the face's edge lies about one wall's width inside (the camera is rough: +-25 %).
        wr = np.maximum(self.out * (self.wall[:, 1] - m * self.wall[:, 0]), 0.0) / d  # square raster: m is dy/dx
        lo_j = np.where(wr >= INNER_PX[1], np.floor(wr * (1 - INNER_WALL_TOL)), INNER_PX[0])
        hi_j = np.where(wr >= INNER_PX[1], np.ceil(wr * (1 + INNER_WALL_TOL)), INNER_PX[1])
        for j in range(INNER_PX[0], int(max(INNER_PX[1], np.max(hi_j, initial=0))) + 1):
            r = rows + inward * j
            ok = (r >= 1) & (r < R - 1) & (((j >= lo_j) & (j <= hi_j)) | (j <= INNER_PX[1]))
            r = np.clip(r, 1, R - 2)
            for yo in self.outline:  # the blade's outer edge a wall's width inside is no wall's
                ok &= np.abs(self.raster.y[r] - yo) > OUTLINE_CLEAR_PX / self.raster.ppm
            a0, a1, a2 = self.A[k, c, r - 1], self.A[k, c, r], self.A[k, c, r + 1]
            crest = (a1 >= a0) & (a1 >= a2) & self.raster.step[c, r]
            found |= ok & crest & (a1 / self.raster.noise >= INNER_SNR)
        return found

    def _subrow(self, rows: np.ndarray) -> np.ndarray:
        """y (C,) mm of a path with each row moved to its gradient crest's sub-row position."""
        centre = self.raster.centre if self.raster.centre is not None else 0.0
        y = self.raster.y[rows] + centre
        if self.A is None or len(rows) < 3:
            return y
        R = self.A.shape[2]
        m = np.gradient(rows.astype(float))  # rows per column: the path's slope
        k = np.clip(np.round(m).astype(int) + len(self.shifts) // 2, 0, len(self.shifts) - 1)
        c = np.arange(len(rows))
        r = np.clip(rows, 1, R - 2)
        a0, a1, a2 = self.A[k, c, r - 1], self.A[k, c, r], self.A[k, c, r + 1]
        den = a0 - 2 * a1 + a2
        frac = np.where(den < -1e-9, 0.5 * (a0 - a2) / np.where(den < -1e-9, den, -1.0), 0.0)
        frac = np.clip(frac, -0.5, 0.5)
        d = self.raster.y[1] - self.raster.y[0]
        y = self.raster.y[r] + frac * d + centre
        # a lone column off its neighbours (a noise crest beside a faint edge) is not the edge:
        # a 3-point median removes it and leaves every monotone run, and so every flank, as it is
        y[1:-1] = np.median(np.stack([y[:-2], y[1:-1], y[2:]]), axis=0)
        return y


def edge_search(
    gray: np.ndarray,
    H: np.ndarray,
    ppm: float,
    blank: BlankSpec,
    band: tuple[float, float],
    face: float,
    wall_depth: float,
    x_range: tuple[float, float] | None = None,
    split_x: float | None = None,
    depth_beyond: float | None = None,
    open_tip: bool = False,
    near: tuple[np.ndarray, np.ndarray] | None = None,
    inner_rule: bool = False,
    bgr: np.ndarray | None = None,
) -> EdgeSearch:
    """Prepare the search for a face edge y(x) within ``band`` (y0, y1) mm.

    ``split_x``: beyond it the walls are ``depth_beyond`` high and either polarity counts (a
    track's division, where the groove goes through and shows the table). ``open_tip``: the
    curve runs out of the blade's tip (a groove): there its floor's end, shifted by the
    parallax, uncovers the table, so near the tip either polarity counts too.

    ``face`` +1 where the key's face lies above the curve (+y), -1 below; ``wall_depth`` mm: the
    height of the wall under the curve (blade thickness, or a groove's depth). The support is
    computed for both polarities (face brighter than what lies beyond it, +1, or darker, -1).

    ``near`` (x, y) mm: a path found on the halved raster of a sharp photo; the search is then at
    the photo's full resolution in a ribbon along it, the path kept within ``CORRIDOR_PX`` of it,
    with the walls at its slope (``EdgeSearch.solve_near``).

    ``inner_rule``: the supports rebuilt at a traced curve's slope (``EdgeSearch.at_slope``) deny a
    point with a clear parallel edge inside it (``_inner_copy``) on this raster too, as a ribbon's
    always do: for a curve whose wall's far edge looks like its face edge (a track's groove).

    ``bgr``: the photo in colour (None: a grey photo, or not looked at). Where the table shows
    through (beyond ``split_x``, the open tip) the face's edge against it may be of the table's
    brightness but not its colour, and have no grey edge: there, where no wall shows under the
    path even with the camera's error, the colour edge across it (``colour_axis``, in its own
    noise units) supports the path as a grey one would. Where a wall shows, the colour step is
    the wall's far edge against the table (the face and its wall are one metal), not the face's
    edge. (Counted wherever the wall is hidden, also off the through stretches, it gained two
    double edges at 27 degrees but lost a 40-degree track and took a 40-degree double edge's
    path onto its walls' far edges, 0.22 -> 1.70 mm.)
    """
    x0, x1 = x_range if x_range is not None else (0.0, blank.length)
    size = (gray.shape[1], gray.shape[0])
    if split_x is None and not open_tip:
        bgr = None  # the colour counts only where the table shows through: nothing to sample it for
    # The wall's far edge, per column, as a displacement of the curve (mm): the parallax of depth.
    xc = np.linspace(x0, x1, 24)
    mid = np.column_stack([xc, np.full_like(xc, 0.5 * (band[0] + band[1]))])
    xc = np.unique(np.concatenate([xc, [split_x - 1e-6, split_x]] if split_x is not None else [xc]))
    mid = np.column_stack([xc, np.full_like(xc, 0.5 * (band[0] + band[1]))])
    beyond = (xc >= split_x) if split_x is not None and depth_beyond is not None else np.zeros(len(xc), bool)
    dxw, dyw = np.zeros(len(xc)), np.zeros(len(xc))
    for sel, depth in ((~beyond, wall_depth), (beyond, depth_beyond)):
        if sel.any():
            dxw[sel] = parallax(H, size, depth, mid[sel], np.tile([1.0, 0.0], (int(sel.sum()), 1)))
            dyw[sel] = parallax(H, size, depth, mid[sel], np.tile([0.0, 1.0], (int(sel.sum()), 1)))
    # No usable photo of a key is taken at more than ~60 degrees of tilt: a camera estimate that
    # implies more (a nearly frontal view's ill-conditioned focal length) is capped there.
    depths = np.where(beyond, depth_beyond if depth_beyond is not None else wall_depth, wall_depth)
    norm = np.hypot(dxw, dyw)
    cap = np.minimum(1.0, MAX_PARALLAX * depths / np.maximum(norm, 1e-9))
    dxw, dyw = dxw * cap, dyw * cap
    out = -face  # the outward direction along y
    reach = float(np.max(np.abs(dxw) * MAX_SLOPE + np.abs(dyw))) + 3.0 / ppm
    lo = band[0] - (reach if out < 0 else 0.0) - 4.0 / ppm
    hi = band[1] + (reach if out > 0 else 0.0) + 4.0 / ppm
    slope0 = None
    if near is None:
        ras = rectify(gray, H, ppm, x0, x1, lo, hi, bgr)
        yabs = ras.y[None, :]
    else:
        xs = np.arange(x0, x1 + 1e-9, 1.0 / ppm)
        centre = np.interp(xs, near[0], near[1])
        slope0 = np.clip(_smooth_slope(centre, xs, ppm), -MAX_SLOPE, MAX_SLOPE)
        # the rows the support looks at: outwards the wall's far edge at the path's slope; inwards a
        # face edge inside a far edge, up to the wall's width and the camera's error (``_inner_copy``)
        wall0 = float(np.max(np.abs(np.interp(xs, xc, dyw) - slope0 * np.interp(xs, xc, dxw))))
        outwards = CORRIDOR_PX / ppm + wall0 + 4.0 / ppm
        inwards = CORRIDOR_PX / ppm + wall0 + WALL_ERR_FRAC * float(np.max(norm)) + 4.0 / ppm
        span = (-outwards, inwards) if out < 0 else (-inwards, outwards)
        ras = ribbon(gray, H, ppm, xs, centre, span, full_noise(gray, H, ppm, x0, x1, lo, hi), bgr,
                     full_colour(bgr, H, ppm, x0, x1, lo, hi))
        yabs = centre[:, None] + ras.y[None, :]
    C, R = ras.gx.shape
    d = 1.0 / ras.ppm
    # the path's own slope in the blade frame, per column, for a path taking each shift (a ribbon's
    # rows follow its centre path: a shift there is a rise relative to it)
    base_slope = np.zeros((C, 1)) if slope0 is None else slope0[:, None]
    # the rows a path may take (all, or a ribbon's corridor)
    path_rows = slice(0, R) if near is None else slice(*np.flatnonzero(np.abs(ras.y) <= CORRIDOR_PX / ppm)[[0, -1]] + [0, 1])
    Dx, Dy = np.interp(ras.x, xc, dxw), np.interp(ras.x, xc, dyw)
    # beyond the split the table shows through the groove: its shade against the face is anything
    through = ras.x >= split_x if split_x is not None else np.zeros(len(ras.x), bool)
    if open_tip:
        through |= ras.x >= blank.length - abs(dxw[-1]) - 0.3
    in_band = (yabs >= band[0]) & (yabs <= band[1])
    near_ward = np.zeros(yabs.shape, bool)
    for yw in warding_lines(blank):
        near_ward |= np.abs(yabs - yw) <= WARDING_PX / ppm
    # rows where a face edge can lie inside a path (a far edge): in the band, off the blade's outline
    inner_ok = np.broadcast_to(in_band, (C, R)).copy()
    for yo in (0.0, blank.width):
        inner_ok &= np.abs(yabs - yo) > OUTLINE_CLEAR_PX / ras.ppm
    if near is not None:  # the path itself stays in the corridor
        in_band = in_band & (np.abs(ras.y) <= CORRIDOR_PX / ppm)[None, :]
    # a ribbon's rows follow the traced path's slope: a path there only departs from it gently
    K = int(np.floor(MAX_SLOPE + 1e-9)) if near is None else RIBBON_RISE
    shifts = np.arange(-K, K + 1)
    steep_ok = np.abs(ras.gx) <= STEEP_TAN * np.abs(ras.gy)
    col = ras.colour
    cs = int(np.argmax(through)) if through.any() else C  # the through columns: x beyond a threshold
    if col is not None:
        col_along = (np.abs(col.gx) <= STEEP_TAN * np.abs(col.gy)) & col.step

    def build(slope: np.ndarray | None) -> tuple[dict, np.ndarray]:
        """The supports S (per polarity) and |gradient| A, walls at the step's or ``slope`` (C,)."""
        S = {1.0: np.full((len(shifts), C, R), -1e3, np.float32), -1.0: np.full((len(shifts), C, R), -1e3, np.float32)}
        A = np.empty((len(shifts), C, R), np.float32)
        rs = path_rows  # a path's support is only needed where it may go; the rest of a ribbon is context
        along = (steep_ok & ras.step)[:, rs]
        for k, rise in enumerate(shifts.astype(float)):
            m = rise + base_slope  # (C, 1)
            gn = (ras.gy - m * ras.gx) / np.sqrt(1 + m * m)  # gradient along the path's +y normal
            a = np.abs(gn)
            A[k] = a
            # Only the crest of the gradient across the path supports it: capped support would
            # otherwise be a plateau as wide as the edge's blur, and the path could sit anywhere on it.
            crest = np.zeros_like(a, bool)
            crest[:, 1:-1] = (a[:, 1:-1] >= a[:, :-2]) & (a[:, 1:-1] >= a[:, 2:])
            # ... and only an edge running along the path: one crossing it at a slant (the floor's
            # end at a groove's tip, a warding band meeting a flank) is not this curve.
            toward = np.where(crest[:, rs] & along, face * gn[:, rs] / ras.noise, 0.0)  # > 0: brighter towards the face
            # The wall's far edge: its position follows from an estimated camera, so it is credited
            # anywhere within a pixel or two of where it is expected. Only its crest counts (its
            # blurred flank would credit the far edge itself, a wall's width out, with its own
            # strength), and it only confirms an edge the path is on: a path on the bare face, a
            # wall's width inside the one edge there is, gets nothing from it.
            far = np.where(crest & ras.step, np.minimum(a / ras.noise, SUPPORT_CAP), 0.0).astype(np.float32)
            # mm along y where the wall's far edge lies, at the edge's slope: the path's step, or the
            # traced curve's own smoothed slope (``slope``, a second pass: a flank of slope 0.6
            # is steps of 0 and 1, at which the wall would be hidden, then twice as wide as it is)
            wall = Dy - (m[:, 0] if slope is None else slope) * Dx
            visible = out * wall > WALL_MIN_PX / ppm
            # within FAR_PX rows of where it is expected, but never nearer than FAR_GAP_ROWS (the path's own crest)
            ws = np.round(wall / d).astype(int)
            lo_far = np.where(out > 0, np.maximum(ws - FAR_PX, FAR_GAP_ROWS), ws - FAR_PX)
            hi_far = np.where(out > 0, ws + FAR_PX, np.minimum(ws + FAR_PX, -FAR_GAP_ROWS))
            bonus = WALL_BONUS * np.where(visible[:, None], _window_max(far, lo_far, hi_far, rs), 0.0)
            tinted = None
            if col is not None and cs < C:
                # the colour edge across the path, as the grey one (its crest, a step along the path),
                # only where the table shows through (the columns from ``cs`` on), and where the wall
                # stays hidden even with the camera's error (beside a wall, the colour step is the
                # wall's far edge against the table)
                t = slice(cs, C)
                ca = np.abs(col.gy[t] - m[t] * col.gx[t]) / np.sqrt(1 + m[t] * m[t])
                ccrest = np.zeros_like(ca, bool)
                ccrest[:, 1:-1] = (ca[:, 1:-1] >= ca[:, :-2]) & (ca[:, 1:-1] >= ca[:, 2:])
                hidden = (out * wall + WALL_ERR_FRAC * np.hypot(Dx, Dy) <= WALL_MIN_PX / ppm)[t]
                tinted = np.zeros((C, rs.stop - rs.start), np.float32)
                tinted[t] = np.where(ccrest[:, rs] & col_along[t, rs] & hidden[:, None],
                                     np.minimum(ca[:, rs] / col.noise, SUPPORT_CAP), 0.0)
                # where the colour edge is the clearer, the path's sub-row place is its crest's
                # (|gradient| A in grey units: the colour edge's SNR times the grey noise)
                wins = hidden[:, None] & (ca / col.noise > a[t] / ras.noise)
                A[k][t] = np.where(wins, ca * (ras.noise / col.noise), a[t])
            shadowed = None
            if slope is not None and (near is not None or inner_rule):
                reach = np.maximum(np.ceil((np.abs(wall) + WALL_ERR_FRAC * np.hypot(Dx, Dy)) / d), INNER_PX[1])
                flat_ward = (np.abs(m) <= WARDING_MAX_SLOPE) & near_ward
                shadowed = _inner_copy(a, crest & ras.step & inner_ok & ~flat_ward,
                                       ras.noise, np.full(C, INNER_PX[0]), reach.astype(int), -out, rs)[:, rs]
            for pol in (1.0, -1.0):
                # Where the wall shows, the face edge is against the wall, whose shade is anything.
                s = np.where((visible | through)[:, None], np.abs(toward), np.clip(pol * toward, 0, None))
                s = np.minimum(s, SUPPORT_CAP)
                if tinted is not None:
                    s = np.maximum(s, tinted)
                s = s + np.where(s >= NEAR_MIN_SNR, bonus, 0.0)
                if shadowed is not None:
                    s = np.where(shadowed, 0.0, s)
                s = np.where((np.abs(m) <= WARDING_MAX_SLOPE) & near_ward[:, rs], 0.0, s)
                S[pol][k][:, rs] = np.where(in_band[:, rs], s, -1e3)
        return S, A

    S, A = build(slope0)
    split = int(np.searchsorted(ras.x, split_x)) if split_x is not None else None
    # the blade's straight outer edges, except the one this curve is cut into
    outline = tuple(yo for yo in (0.0, blank.width) if not band[0] <= yo <= band[1])
    return EdgeSearch(ras, shifts, S, np.column_stack([Dx, Dy]), out, split, A, outline, build)


def _window_max(a: np.ndarray, lo: np.ndarray, hi: np.ndarray, rows: slice) -> np.ndarray:
    """(C, len(rows)): for each raster point (c, r), r in ``rows``, the largest of a[c, r + lo[c]]
    .. a[c, r + hi[c]] (0 beyond the raster, and where lo > hi); lo, hi (C,) int row offsets."""
    C, R = a.shape
    out = np.zeros((C, rows.stop - rows.start), np.float32)
    pad = int(max(np.max(np.abs(lo), initial=0), np.max(np.abs(hi), initial=0)))
    padded = np.pad(np.asarray(a, np.float32), ((0, 0), (pad, pad)))
    r = np.arange(rows.start, rows.stop)
    for l, h in {(int(u), int(v)) for u, v in zip(lo, hi, strict=True) if u <= v}:
        cols = np.flatnonzero((lo == l) & (hi == h))
        # a running max over rows q .. q + n - 1 of the padded raster (one dilation, anchored at its start)
        n = h - l + 1
        run = cv2.dilate(padded[cols], np.ones((1, n), np.uint8), anchor=(0, 0),
                         borderType=cv2.BORDER_CONSTANT, borderValue=0)
        out[cols] = run[:, r + pad + l]
    return out


def _inner_copy(a: np.ndarray, crest: np.ndarray, noise: float, lo_j: np.ndarray, hi_j: np.ndarray,
                inward: float, rows: slice | None = None) -> np.ndarray:
    """(C, R) bool: a clear step edge (``crest``) lies ``lo_j`` to ``hi_j`` (C,) rows inside each
    raster point, towards the face (``inward`` +1: +y), at least ``INNER_SNR`` and
    ``INNER_RATIO`` of the point's own edge: the point is then at most a wall's far edge, the
    inner one its face edge. (The two edges part the wall's shade from the face's and from the
    floor's, of the same metal and light: alike in contrast. A scratch on the face is much fainter.)
    Only the points in ``rows`` (the rows a path may take; all by default) are judged."""
    C, R = a.shape
    r0, r1 = (0, R) if rows is None else (rows.start, rows.stop)
    strong = np.where(crest & (a >= INNER_SNR * noise), a, 0.0).astype(np.float32)
    inner = np.zeros((C, r1 - r0), np.float32)
    lo = np.maximum(np.asarray(lo_j, int), 1)
    hi = np.minimum(np.asarray(hi_j, int), R - 1)
    # per run of columns with one (lo, hi): the strongest edge lo..hi rows inwards is a running max
    # over hi - lo + 1 rows (one dilation) of the raster shifted lo rows: a pass over the raster,
    # however far the wall reaches
    for l, h in {(int(u), int(v)) for u, v in zip(lo, hi, strict=True) if u <= v}:
        cols = np.flatnonzero((lo == l) & (hi == h))
        src = strong[cols]
        shifted = np.zeros_like(src)
        if inward > 0:
            shifted[:, :R - l] = src[:, l:]
        else:
            shifted[:, l:] = src[:, :R - l]
        n = h - l + 1
        kernel = np.ones((1, n), np.uint8)
        # inwards +1: rows r .. r + n - 1 of the shifted raster; -1: r - n + 1 .. r
        run = cv2.dilate(shifted, kernel, anchor=(0 if inward > 0 else n - 1, 0),
                         borderType=cv2.BORDER_CONSTANT, borderValue=0)
        inner[cols] = run[:, r0:r1]
    found = np.zeros((C, R), bool)
    found[:, r0:r1] = (inner > 0) & (inner >= INNER_RATIO * a[:, r0:r1])
    return found


def _forward(S: np.ndarray, shifts: np.ndarray, bias: np.ndarray | None,
             layer: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Forward max-sum over columns: best total arriving at (c, r), the slope index taken, and
    (with two polarity layers stacked, ``layer`` rows each plus a gap) where the path switched."""
    nk, C, R = S.shape
    price = (SLOPE_PRICE * np.abs(shifts)).astype(np.float32)[:, None]
    K = int(np.max(np.abs(shifts)))
    neg = np.float32(-1e9)
    F = np.empty((C, R), np.float32)
    arg = np.zeros((C, R), np.int8)
    sw = np.zeros((C, R), bool) if layer is not None else None
    F[0] = S[K, 0] + (bias[0] if bias is not None else 0)  # the first column: as if arriving flat
    pad = np.full(R + 2 * K, neg, np.float32)
    take = K - shifts[:, None] + np.arange(R)[None, :]  # arriving at r with shift d: from r - d
    rows = np.arange(R)
    mirror = _mirror(R, layer) if layer is not None else None
    for c in range(1, C):
        prev = F[c - 1]
        if mirror is not None:
            alt = prev[mirror] - SWITCH_PRICE
            sw[c] = alt > prev
            prev = np.maximum(prev, alt)
        pad[K:K + R] = prev if bias is None else prev + bias[c]
        cand = pad[take] - price + S[:, c, :]
        j = np.argmax(cand, axis=0)
        arg[c] = j
        F[c] = cand[j, rows]
    return F, arg, sw


def _mirror(R: int, layer: int) -> np.ndarray:
    """For stacked layers (rows 0..layer-1, a gap, then the other layer): each row's twin."""
    gap = R - 2 * layer
    m = np.arange(R)
    m[:layer] = np.arange(layer) + layer + gap
    m[layer + gap:] = np.arange(layer)
    m[layer:layer + gap] = np.arange(layer, layer + gap)
    return m


def _backtrack(S, shifts, F, arg, bias, sw=None, mirror=None) -> tuple[np.ndarray, np.ndarray]:
    """The best path's rows (C,) and the support it collected at each column (C,)."""
    C = S.shape[1]
    K = int(np.max(np.abs(shifts)))
    r = int(np.argmax(F[-1]))
    path = np.empty(C, int)
    sup = np.empty(C, np.float32)
    for c in range(C - 1, -1, -1):
        path[c] = r
        k = int(arg[c, r]) if c > 0 else K
        sup[c] = S[k, c, r] + (bias[c, r] if bias is not None else 0)
        r = r - int(shifts[k])
        if c > 0 and sw is not None and sw[c, r]:
            r = int(mirror[r])
    return path, sup


def _solve(S: np.ndarray, shifts: np.ndarray, bias: np.ndarray | None, margins: bool = True,
           layer: int | None = None, cache: dict | None = None):
    """Max-sum path over columns: (rows (C,), support along it (C,), margin per column (C,) or
    None, score). ``bias`` (C, R) is added to every slope's support (-1e3: forbidden). With
    ``layer``, S holds two polarity layers stacked (see ``_mirror``) and the path may switch
    between them at ``SWITCH_PRICE``; the rows returned are then the stacked ones. ``cache``: a
    dict keeping the forward pass for a later call with the same S and bias."""
    nk, C, R = S.shape
    price = (SLOPE_PRICE * np.abs(shifts)).astype(np.float32)
    K = int(np.max(np.abs(shifts)))
    neg = np.float32(-1e9)
    if cache is not None and "forward" in cache:
        F, arg, sw = cache["forward"]
    else:
        F, arg, sw = _forward(S, shifts, bias, layer)
        if cache is not None:
            cache["forward"] = (F, arg, sw)
    mirror = _mirror(R, layer) if layer is not None else None
    path, sup = _backtrack(S, shifts, F, arg, bias, sw, mirror)
    score = float(F[-1].max())
    if not margins:
        return path, sup, None, score
    # backward: the best continuation from (c, r) to the last column
    B = np.zeros((C, R), np.float32)
    padk = np.full((nk, R + 2 * K), neg, np.float32)
    ks = np.arange(nk)[:, None]
    take = K + shifts[:, None] + np.arange(R)[None, :]  # row r + d, for each slope
    for c in range(C - 2, -1, -1):
        padk[:, K:K + R] = S[:, c + 1, :] + B[c + 1][None, :] + (bias[c + 1][None, :] if bias is not None else 0)
        b = (padk[ks, take] - price[:, None]).max(axis=0)
        B[c] = b if mirror is None else np.maximum(b, b[mirror] - SWITCH_PRICE)
    total = F + B  # best path through (c, r)
    phys = np.arange(R) if layer is None else np.where(np.arange(R) < layer, np.arange(R), np.arange(R) - (R - layer))
    p = phys[path]
    away = np.abs(phys[None, :] - p[:, None]) >= MARGIN_AWAY_PX
    alt = np.where(away, total, neg).max(axis=1)
    margin = np.maximum(score - alt, 0.0)
    return path, sup, margin, score
