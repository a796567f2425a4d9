"""Sub-pixel edges along profiles, and robust straight lines through them.

Every search here works in the blade frame (mm) through a homography ``H`` (mm → photo px): a
profile is a short segment across the expected edge, sampled in mm and read from the photo by
bilinear interpolation. That is the rectified blade image's gradient along the normal, without
ever resampling the photo into a rectified raster first (which would blur it once more).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import ndtr

SATURATED = 250.0  # grey level at which a photo's highlights are clipped
STEP_MONOTONE = 0.6  # |I+ - I-| / (|I+ - Ic| + |Ic - I-|): 1 for a clean step, ~0 for a thin line


def to_gray(image: np.ndarray) -> np.ndarray:
    """(h, w) float32 luminance from a (h, w) or (h, w, 3) BGR uint8/float image."""
    if image.ndim == 3:
        image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)
    return np.ascontiguousarray(image, dtype=np.float32)


def apply_h(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(..., 2) points mapped through the 3x3 homography ``H``."""
    p = np.asarray(pts, dtype=float)
    flat = p.reshape(-1, 2)
    q = flat @ H[:, :2].T + H[:, 2]
    return (q[:, :2] / q[:, 2:3]).reshape(p.shape)


def homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """3x3 ``H`` with ``dst ~ H src`` from 4+ correspondences ((n, 2) each), least squares."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if len(src) == 4:
        return cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32)).astype(float)
    H, _ = cv2.findHomography(src, dst, 0)
    return H


def sample(gray: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``gray`` at ``px`` (..., 2) (x, y) photo pixels; outside → edge value."""
    shape = px.shape[:-1]
    flat = px.reshape(-1, 2).astype(np.float32)
    n = len(flat)
    cols = 1024  # remap wants both map sides below 32767
    rows = max(1, -(-n // cols))
    m = np.zeros((rows * cols, 2), np.float32)
    m[:n] = flat
    m = m.reshape(rows, cols, 2)
    v = cv2.remap(gray, m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return v.reshape(-1)[:n].reshape(shape)


@dataclass
class EdgeHits:
    """Up to ``k`` candidate edges on each of ``n`` profiles.

    ``offset`` (n, k) mm along the profile's normal from its base point (NaN where none);
    ``strength`` (n, k) |gradient| in grey levels per mm; ``sign`` (n, k) +1 where the image gets
    brighter along the normal; ``noise``: a robust estimate of the gradient's noise (same unit).
    """

    offset: np.ndarray
    strength: np.ndarray
    sign: np.ndarray
    noise: float

    def best(self) -> tuple[np.ndarray, np.ndarray]:
        """(n,) offset and strength of the strongest candidate per profile."""
        return self.offset[:, 0], self.strength[:, 0]

    def facemost(self, face_sign: float, min_strength: float, rel: float = 0.35) -> tuple[np.ndarray, np.ndarray]:
        """(n,) offset and strength of the candidate furthest towards the key's face.

        Beside a face edge the photo shows the key's side wall (under tilt) and its cast shadow,
        both outside the face: so of the strong candidates (at least ``min_strength`` and ``rel``
        of the profile's strongest) the face edge is the one furthest to the face side
        (``face_sign`` +1: the face lies along +normal). NaN/0 where there is none.
        """
        st = self.strength
        ok = (st >= min_strength) & (st >= rel * st[:, :1]) & np.isfinite(self.offset)
        key = np.where(ok, face_sign * np.nan_to_num(self.offset), -np.inf)
        j = np.argmax(key, axis=1)
        rows = np.arange(len(st))
        any_ok = ok.any(axis=1)
        return np.where(any_ok, self.offset[rows, j], np.nan), np.where(any_ok, st[rows, j], 0.0)


def gradient_profiles(
    gray: np.ndarray, H: np.ndarray, base: np.ndarray, normal: np.ndarray, half_range: float,
    step: float, smooth: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Profiles ``base + t * normal`` (mm) read from the photo: (t (m,), brightness (n, m),
    gradient along the normal (n, m) in grey levels per mm, a robust estimate of its noise).

    ``smooth``: Gaussian sigma (samples) along the profile before the derivative. The noise is
    measured away from each profile's strongest edge (the blur of the edge itself is not noise).
    """
    t = np.arange(-half_range, half_range + step / 2, step)
    pts = base[:, None, :] + t[None, :, None] * normal[:, None, :]
    prof = sample(gray, apply_h(H, pts)).astype(np.float64)
    if smooth > 0:
        r = max(1, int(3 * smooth))
        ker = np.exp(-0.5 * (np.arange(-r, r + 1) / smooth) ** 2)
        ker /= ker.sum()
        padded = np.pad(prof, ((0, 0), (r, r)), mode="edge")
        prof = _conv_rows(padded, ker)
    g = np.gradient(prof, step, axis=1)  # grey levels per mm
    m = g.shape[1]
    far = np.abs(np.arange(m)[None, :] - np.argmax(np.abs(g), axis=1)[:, None]) > 4 + 3 * smooth
    quiet = g[far]
    if quiet.size < 50:
        quiet = g.reshape(-1)
    noise = float(1.4826 * np.median(np.abs(quiet - np.median(quiet))) + 1e-6)
    return t, prof, g, noise


def read_profiles(a: np.ndarray, t: np.ndarray, step: float, offsets: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Profiles ``a`` (n, m; sampled at ``t``, ``step`` apart) read at ``offsets`` by linear
    interpolation, clamped to the profiles' ends; ``rows`` (broadcast with ``offsets``) says
    which profile each offset is on. A line's offsets on every profile, read and averaged, is
    how the faint-line searches sum a line no single profile shows."""
    f = np.clip((offsets - t[0]) / step, 0, len(t) - 1.001)
    i0 = f.astype(int)
    w = f - i0
    return (1 - w) * a[rows, i0] + w * a[rows, i0 + 1]


def find_edges(
    gray: np.ndarray,
    H: np.ndarray,
    base: np.ndarray,
    normal: np.ndarray,
    half_range: float,
    step: float,
    k: int = 3,
    smooth: float = 1.0,
    noise: float | None = None,
    orient_min: float = 0.8,
    step_ratio: float = 6.0,
    band: tuple[float, float] | None = None,
) -> EdgeHits:
    """Candidate edges on profiles ``base + t * normal``, ``|t| <= half_range`` (mm).

    ``base``/``normal`` (n, 2) mm (normals unit length); ``step`` mm between samples (about half a
    photo pixel); ``smooth`` the Gaussian sigma in samples applied along the profile before the
    derivative, which tames sensor noise and JPEG ringing without moving a symmetric edge.
    Sub-sample position from a parabola through the gradient peak and its two neighbours.
    ``noise``: the gradient's noise level if known; otherwise it is estimated from the samples
    away from each profile's strongest edge (the blur of the edge itself is not noise).
    ``orient_min``: a candidate whose 2-D image gradient makes more than acos(orient_min) with
    the profile's direction is an edge crossing the profile (a warding band meeting a flank, a
    scratch), not the one sought; it is dropped. ``step_ratio``: samples either side at which a
    candidate must look like a step (``STEP_MONOTONE``), not a ridge.
    ``band`` (face, width mm): which way along the normal the face lies (+1/-1), and the widest
    band beside the face edge to expect. A shadow or a narrow wall just outside the face makes a
    band of other brightness there, and the face edge (its inner edge) then looks like a ridge
    over ``step_ratio`` samples: such an inner edge, a step over a sample or two, with the band's
    other edge (opposite sign) outside it within the width, is kept and that outer edge dropped.
    """
    n = len(base)
    t, prof, g, est = gradient_profiles(gray, H, base, normal, half_range, step, smooth)
    noise = est if noise is None else noise
    a = np.abs(g)
    m = a.shape[1]
    is_max = np.zeros_like(a, dtype=bool)
    is_max[:, 1:-1] = (a[:, 1:-1] >= a[:, :-2]) & (a[:, 1:-1] > a[:, 2:])
    score = np.where(is_max, a, 0.0)
    order = np.argsort(-score, axis=1)[:, :k]
    rows = np.arange(n)[:, None]
    sc = score[rows, order]
    i = np.clip(order, 1, m - 2)
    y0, y1, y2 = a[rows, i - 1], a[rows, i], a[rows, i + 1]
    den = y0 - 2 * y1 + y2
    frac = np.where(np.abs(den) > 1e-12, 0.5 * (y0 - y2) / np.where(den == 0, 1, den), 0.0)
    frac = np.clip(frac, -0.5, 0.5)
    off = t[i] + frac * step
    valid = sc > 0
    # A step, not a ridge: a scratch or a thin line gives a gradient peak too, but the photo is
    # about as bright on both sides of it. Compare the brightness a few samples either side.
    span = max(2, int(round(step_ratio))) if step_ratio > 0 else 0
    lo_i = np.clip(i - span, 0, m - 1)
    hi_i = np.clip(i + span, 0, m - 1)
    p_lo, p_c, p_hi = prof[rows, lo_i], prof[rows, i], prof[rows, hi_i]
    mono = np.abs(p_hi - p_lo) / np.maximum(np.abs(p_hi - p_c) + np.abs(p_c - p_lo), 1e-9)
    if span:
        wide = mono >= STEP_MONOTONE
        if band is not None:
            face, width = band
            lo2, hi2 = prof[rows, np.clip(i - 2, 0, m - 1)], prof[rows, np.clip(i + 2, 0, m - 1)]
            narrow = valid & (np.abs(hi2 - lo2) >= STEP_MONOTONE * (np.abs(hi2 - p_c) + np.abs(p_c - lo2)))
            sgn = np.sign(g[rows, i])
            out = (off[:, None, :] - off[:, :, None]) * -face  # [r, a, b]: how far b lies outside a
            pair = (narrow[:, :, None] & narrow[:, None, :] & (sgn[:, :, None] != sgn[:, None, :])
                    & (out > 0) & (out <= width))
            rescued = pair & ~wide[:, :, None]  # a fails the wide test only for the band beside it
            valid &= (wide & ~rescued.any(axis=1)) | rescued.any(axis=2)
        else:
            valid &= wide
    # Clipped highlights (glare) carry no edge: the brightness stops at white, so the boundary of
    # a saturated blob is an edge of the glare, not of the key.
    sat_lo = prof[rows, np.clip(i - 2, 0, m - 1)]
    sat_hi = prof[rows, np.clip(i + 2, 0, m - 1)]
    valid &= np.maximum(sat_lo, sat_hi) < SATURATED
    sc = np.where(valid, sc, 0.0)
    if orient_min > 0 and valid.any():
        cand = base[:, None, :] + np.where(valid, off, 0.0)[..., None] * normal[:, None, :]
        cpx = apply_h(H, cand)
        d = apply_h(H, base + 1e-3 * normal) - apply_h(H, base)
        d /= np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]
        ex, ey = np.array([1.0, 0.0]), np.array([0.0, 1.0])
        gx = sample(gray, cpx + ex) - sample(gray, cpx - ex)
        gy = sample(gray, cpx + ey) - sample(gray, cpx - ey)
        gn = np.hypot(gx, gy)
        cos = np.abs(gx * d[:, None, 0] + gy * d[:, None, 1]) / np.maximum(gn, 1e-9)
        valid &= cos >= orient_min
        sc = np.where(valid, sc, 0.0)
        # keep the strongest first after dropping
        order2 = np.argsort(-sc, axis=1)
        sc = np.take_along_axis(sc, order2, 1)
        off = np.take_along_axis(off, order2, 1)
        i = np.take_along_axis(i, order2, 1)
        valid = sc > 0
    return EdgeHits(
        offset=np.where(valid, off, np.nan),
        strength=np.where(valid, sc, 0.0),
        sign=np.where(valid, np.sign(g[rows, i]), 0.0),
        noise=noise,
    )


def _conv_rows(padded: np.ndarray, ker: np.ndarray) -> np.ndarray:
    """Valid 1-D convolution of every row with ``ker`` (odd length), vectorised."""
    r = len(ker) // 2
    m = padded.shape[1] - 2 * r
    out = np.zeros((padded.shape[0], m))
    for j, w in enumerate(ker):
        out += w * padded[:, j : j + m]
    return out


@dataclass
class LineFit:
    """A line ``a x + b y + c = 0`` (``a² + b² = 1``) in photo px, with its support."""

    abc: np.ndarray  # (3,)
    inliers: int
    candidates: int  # profiles that had any candidate
    rms: float  # px, inliers' distance to the line
    spread: float  # px, extent of the inliers along the line
    ok: bool
    loose: bool = False  # fits its profiles' edges consistently but not tightly enough to be trusted alone
    centre: np.ndarray | None = None  # (2,) px, the inliers' weighted mean: where the line is best known


def fit_line(
    pts: np.ndarray,
    weights: np.ndarray,
    profile_id: np.ndarray,
    tol: float,
    rng: np.random.Generator,
    iterations: int = 200,
) -> LineFit | None:
    """RANSAC over candidate edge points (m, 2) px, then weighted total least squares on inliers.

    Each profile contributes at most one inlier (its closest candidate), so a doubled edge or
    clutter beside the true edge cannot vote twice. ``tol`` px is the inlier band.
    """
    good = np.isfinite(pts).all(axis=1) & (weights > 0)
    pts, weights, profile_id = pts[good], weights[good], profile_id[good]
    nprof = len(np.unique(profile_id))
    if nprof < 4:
        return None
    best = _ransac(pts, weights, profile_id, tol, rng.integers(0, len(pts), (iterations, 2)))
    if best is None:
        return None
    nrm, c = best
    for _ in range(3):  # re-fit on inliers, one per profile
        dist = np.abs(pts @ nrm + c)
        sel = _one_per_profile(dist, profile_id, tol)
        if sel.sum() < 3:
            return None
        p, w = pts[sel], weights[sel]
        mu = (p * w[:, None]).sum(0) / w.sum()
        q = (p - mu) * np.sqrt(w)[:, None]
        _, _, vt = np.linalg.svd(q, full_matrices=False)
        nrm = vt[-1]
        c = -nrm @ mu
    dist = pts[sel] @ nrm + c
    along = pts[sel] @ np.array([-nrm[1], nrm[0]])
    return LineFit(
        abc=np.array([nrm[0], nrm[1], c]),
        inliers=int(sel.sum()),
        candidates=nprof,
        rms=float(np.sqrt(np.mean(dist**2))),
        spread=float(along.max() - along.min()),
        ok=True,
        centre=mu,
    )


def _one_per_profile(dist: np.ndarray, pid: np.ndarray, tol: float) -> np.ndarray:
    order = np.lexsort((dist, pid))
    first = np.ones(len(order), dtype=bool)
    first[1:] = pid[order][1:] != pid[order][:-1]
    sel = np.zeros(len(dist), dtype=bool)
    chosen = order[first]
    sel[chosen[dist[chosen] < tol]] = True
    return sel


RANSAC_CELLS = 1 << 21  # hypotheses x points scored at once (16 MB of float64)


def _ransac(pts, w, pid, tol, pairs) -> tuple[np.ndarray, float] | None:  # noqa: ANN001
    """The best line (unit normal, offset) through two of the points, over all ``pairs``.

    Every hypothesis is scored at once: per profile its closest inlier counts, weighted
    ``w * (1 - (d / tol)^2)``; the first best pair wins (the loop this replaces, draw for draw).
    A pair from one profile, or of coincident points, is no hypothesis.
    """
    order = np.argsort(pid, kind="stable")  # profiles contiguous, in the points' own order
    ps, ws, ids = pts[order], w[order], pid[order]
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    lengths = np.diff(np.r_[starts, len(ids)])
    i, j = pairs[:, 0], pairs[:, 1]
    d = pts[j] - pts[i]
    L = np.hypot(d[:, 0], d[:, 1])
    valid = (pid[i] != pid[j]) & (L >= 1e-6)
    if not valid.any():
        return None
    nrm = np.column_stack([-d[:, 1], d[:, 0]]) / np.where(valid, L, 1.0)[:, None]
    off = -np.einsum("hk,hk->h", nrm, pts[i])
    scores = np.full(len(pairs), -np.inf)
    step = max(1, RANSAC_CELLS // max(len(ps), 1))
    for a in range(0, len(pairs), step):
        b = min(a + step, len(pairs))
        dist = np.abs(nrm[a:b] @ ps.T + off[a:b, None])
        dist[dist >= tol] = np.inf
        nearest = np.repeat(np.minimum.reduceat(dist, starts, axis=1), lengths, axis=1)
        first = (dist == nearest) & np.isfinite(dist)
        seen = np.cumsum(first, axis=1)  # the first of equally close points in a profile counts
        before = np.repeat(np.where(starts[None, :] > 0, seen[:, np.maximum(starts - 1, 0)], 0), lengths, axis=1)
        first &= seen - before == 1
        gain = np.where(first, ws * (1.0 - (np.where(first, dist, 0.0) / tol) ** 2), 0.0)
        scores[a:b] = np.where(valid[a:b], gain.sum(axis=1), -np.inf)
    h = int(np.argmax(scores))
    return nrm[h], float(off[h])


def intersect(l1: np.ndarray, l2: np.ndarray) -> np.ndarray | None:
    """(2,) px where two lines ``abc`` meet, or None when nearly parallel."""
    p = np.cross(l1, l2)
    if abs(p[2]) < 1e-9 * max(1.0, np.abs(p[:2]).max()):
        return None
    return p[:2] / p[2]


def blur_sigma(gray: np.ndarray, H: np.ndarray, base: np.ndarray, normal: np.ndarray, half_range: float,
               step: float, ppm: float) -> float:
    """The photo's blur (Gaussian sigma, photo px) near these profiles, from their clearest steps.

    A step of contrast D blurred with sigma s has a peak gradient of D / (s sqrt(2 pi)); walls
    and shadows beside an edge only ever broaden it, so the sharper quarter of the profiles'
    main edges is taken. NaN when too few profiles show a step.
    """
    t, prof, g, noise = gradient_profiles(gray, H, base, normal, half_range, step, smooth=0.0)
    m = prof.shape[1]
    j = np.argmax(np.abs(g), axis=1)
    reach = max(2, int(round(3.0 / (step * ppm))))  # 3 px either side: past the blurred ramp
    rows = np.arange(len(prof))
    lo, hi = np.clip(j - reach, 0, m - 1), np.clip(j + reach, 0, m - 1)
    contrast = np.abs(prof[rows, hi] - prof[rows, lo])
    peak = np.abs(g[rows, j]) / ppm  # grey levels per photo px
    ok = (peak > 8 * noise / ppm) & (j > reach) & (j < m - 1 - reach)
    if ok.sum() < 8:
        return float("nan")
    s = contrast[ok] / (peak[ok] * np.sqrt(2 * np.pi))
    return float(np.percentile(s, 25))


def banded_step_edges(
    gray: np.ndarray, H: np.ndarray, base: np.ndarray, normal: np.ndarray, half_range: float, step: float,
    face: float, band_px: np.ndarray, sigma_px: float, ppm: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The face edge on each profile as a blurred two-step model: face level, then a band (a side
    wall seen under tilt) of ``band_px`` (n,) photo px outside it, then the table, convolved with
    the photo's Gaussian blur ``sigma_px``.

    Where a wall of a few px merges with the face edge in the blur there is often no gradient
    peak at the face edge at all (one broad peak lies between it and the wall's far edge); the
    model puts the face edge where the whole blurred staircase says it is. The three levels are
    fitted per profile and position (linear least squares) in a window around the staircase; the
    position is the best on a quarter-step grid, refined by a parabola. Returns the face edge's
    offset (n,) mm along the normal (NaN at the window's rim) and the fit's residual rms (n,)
    in grey levels.
    """
    t = np.arange(-half_range, half_range + step / 2, step)
    pts = base[:, None, :] + t[None, :, None] * normal[:, None, :]
    prof = sample(gray, apply_h(H, pts)).astype(np.float64)  # (n, m)
    u = -face * t * ppm  # photo px outward from the face (m,)
    w = np.maximum(np.asarray(band_px, float), 0.0)[:, None, None]  # (n, 1, 1)
    e = np.arange(u.min() + 1.0, u.max() - 1.0 + 1e-9, 0.25)  # candidate face-edge positions, px
    s = max(float(sigma_px), 0.3)
    uu = u[None, None, :]
    ee = e[None, :, None]
    inner = ndtr((ee - uu) / s)  # (1, E, m): share of the face
    outer = ndtr((ee + w - uu) / s)  # (n, E, m): share of face + band
    b_face, b_band, b_table = inner, outer - inner, 1.0 - outer
    win = (np.abs(uu - (ee + w / 2)) <= w / 2 + 3 * s + 1.0).astype(float)  # (n, E, m)
    B = [np.broadcast_to(b, win.shape) for b in (b_face, b_band, b_table)]
    P = prof[:, None, :]
    M = np.empty(win.shape[:2] + (3, 3))
    r = np.empty(win.shape[:2] + (3,))
    for a in range(3):
        r[..., a] = (win * B[a] * P).sum(-1)
        for b in range(a, 3):
            M[..., a, b] = M[..., b, a] = (win * B[a] * B[b]).sum(-1)
    M += 1e-6 * np.eye(3)
    lev = np.linalg.solve(M, r[..., None])[..., 0]  # (n, E, 3)
    fit = sum(lev[..., a:a + 1] * B[a] for a in range(3))
    cnt = win.sum(-1)
    sse = (win * (P - fit) ** 2).sum(-1) / np.maximum(cnt - 3, 1)  # (n, E)
    k = np.argmin(sse, axis=1)
    rows = np.arange(len(prof))
    kk = np.clip(k, 1, len(e) - 2)
    y0, y1, y2 = sse[rows, kk - 1], sse[rows, kk], sse[rows, kk + 1]
    den = y0 - 2 * y1 + y2
    frac = np.clip(np.where(den > 1e-12, 0.5 * (y0 - y2) / np.where(den > 1e-12, den, 1.0), 0.0), -0.5, 0.5)
    epx = e[kk] + frac * 0.25
    off = -face * epx / ppm  # back to mm along the normal
    off = np.where((k > 0) & (k < len(e) - 1), off, np.nan)
    return off, np.sqrt(sse[rows, k])
