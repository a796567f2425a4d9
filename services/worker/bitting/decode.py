"""Read a key code from a traced upper curve, for blanks with a bitting specification.

The code is found by fitting the manufacturer's cut geometry (``snap.cut_profile``) to the whole
traced edge, not by reading single points: between two neighbouring cut centres the edge depends
only on those two cuts' depths, so a dynamic programme over the cuts finds the code whose edge
is closest to the trace, with MACS as a hard constraint on every transition. The fit uses a
robust (Huber) residual, so a glint or a stray click cannot flip a depth.

Confidence per cut is the posterior of the chosen depth against the others, given the root height
measured on the part of the root flat the decoded code leaves flat, and a height uncertainty of a
sixth of a depth step (or the measured scatter, if larger). A poor overall fit (the trace does not
look like this blank's cuts at all) lowers every confidence.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from services.worker.bitting.snap import cut_centres, cut_profile, flank_slope, macs_violations
from shared.errors import UserError
from shared.schemas.blank import BlankSpec

HUBER_MM = 0.05  # residuals beyond this count linearly: a glint or a stray click is not a depth
FLAT_INSET_MM = 0.08  # ignore this much of each end of a flat: blur rounds the corners
FIT_RMS_OK_MM = 0.12  # a trace fitting the decoded code this well is trusted fully
FIT_RMS_BAD_MM = 0.40  # at this rms misfit the code is worthless


@dataclass
class BittingDecode:
    """The decoded code and how sure we are of it.

    ``code``: depth numbers per cut, shoulder to tip; ``heights``: the measured root heights (mm
    above the lower edge); ``cut_confidence``: 0..1 per cut; ``confidence``: 0..1 for the whole
    code; ``fit_rms``/``fit_max``: the trace's deviation from the decoded code's edge (mm) over the
    cut span; ``nearest``: the depth nearest each measured height, ignoring MACS (differs from
    ``code`` only where MACS forced a choice).
    """

    code: list[int]
    heights: list[float]
    cut_confidence: list[float]
    confidence: float
    fit_rms: float
    fit_max: float
    nearest: list[int]
    macs_ok: bool = True
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["code_string"] = "".join(str(n) for n in self.code)
        return d


def _huber(r: np.ndarray, k: float = HUBER_MM) -> np.ndarray:
    a = np.abs(r)
    return np.where(a <= k, 0.5 * a * a, k * (a - 0.5 * k))


def _pair_profile(x, width, centres, half, slope, hk, hk1, k):
    """The edge between centres k and k+1 given only those two cuts' root heights."""
    a = hk + slope * np.clip(np.abs(x - centres[k]) - half, 0.0, None)
    b = hk1 + slope * np.clip(np.abs(x - centres[k + 1]) - half, 0.0, None)
    return np.minimum(width, np.minimum(a, b))


def decode_bitting(blank: BlankSpec, x: np.ndarray, upper: np.ndarray) -> BittingDecode:
    """Decode ``upper`` (n,) mm, sampled at ``x`` (n,) mm in the blade frame, into a code."""
    if blank.bitting is None:
        raise UserError(f"blank {blank.name} has no bitting specification to decode")
    x = np.asarray(x, dtype=float)
    y = np.asarray(upper, dtype=float)
    if x.shape != y.shape or x.ndim != 1 or len(x) < 2:
        raise UserError("bitting decode: x and upper must be equal-length 1-D arrays")
    b = blank.bitting
    centres = cut_centres(b)
    half = b.root_flat / 2.0
    slope = flank_slope(b)
    depths = np.asarray(b.depths, dtype=float)
    numbers = list(b.depth_numbers)
    nd, nc = len(depths), b.cuts
    if x[0] > centres[0] - half or x[-1] < centres[-1] + half:
        raise UserError("bitting decode: the traced curve does not cover every cut")

    # Unary costs for the two ends (shoulder side of cut 1, tip side of the last cut).
    lo = (x >= 0) & (x < centres[0])
    hi = x >= centres[-1]
    start = np.array(
        [_huber(y[lo] - np.minimum(blank.width, d + slope * np.clip(centres[0] - x[lo] - half, 0, None))).sum() for d in depths]
    )
    end = np.array(
        [_huber(y[hi] - np.minimum(blank.width, d + slope * np.clip(x[hi] - centres[-1] - half, 0, None))).sum() for d in depths]
    )
    # Pair costs between neighbouring centres: (nc-1, nd, nd).
    pair = np.zeros((nc - 1, nd, nd))
    for k in range(nc - 1):
        seg = (x >= centres[k]) & (x < centres[k + 1])
        xs, ys = x[seg], y[seg]
        for i, di in enumerate(depths):
            for j, dj in enumerate(depths):
                pair[k, i, j] = _huber(ys - _pair_profile(xs, blank.width, centres, half, slope, di, dj, k)).sum()
    allowed = np.abs(np.subtract.outer(np.asarray(numbers), np.asarray(numbers))) <= b.macs
    big = 1e18
    pair = np.where(allowed[None], pair, big)

    # Viterbi, forward then back-track.
    cost = start.copy()
    back = np.zeros((nc, nd), dtype=int)
    for k in range(nc - 1):
        tot = cost[:, None] + pair[k]
        back[k + 1] = np.argmin(tot, axis=0)
        cost = tot.min(axis=0)
    cost = cost + end
    idx = [int(np.argmin(cost))]
    for k in range(nc - 1, 0, -1):
        idx.append(int(back[k][idx[-1]]))
    idx.reverse()
    code = [numbers[i] for i in idx]
    heights_model = depths[idx]

    # Measure each root on the part of its flat the decoded code leaves flat.
    model = cut_profile(x, blank.width, b, heights_model)
    measured, conf, nearest = [], [], []
    sigma_floor = b.depth_step / 6.0
    for k in range(nc):
        flat = (np.abs(model - heights_model[k]) < 1e-9) & (np.abs(x - centres[k]) <= half)
        xs = x[flat]
        if len(xs):
            flat &= (x >= xs.min() + FLAT_INSET_MM) & (x <= xs.max() - FLAT_INSET_MM)
        if flat.sum() < 2:
            flat = np.abs(x - centres[k]) <= max(0.05, half * 0.3)
        h = float(np.median(y[flat]))
        scatter = float(1.4826 * np.median(np.abs(y[flat] - h)))
        sigma = max(sigma_floor, scatter)
        post = np.exp(-0.5 * ((h - depths) / sigma) ** 2)
        post /= post.sum()
        measured.append(h)
        conf.append(float(post[idx[k]]))
        nearest.append(numbers[int(np.argmin(np.abs(h - depths)))])

    span = (x >= centres[0] - b.spacing / 2) & (x <= centres[-1] + b.spacing / 2)
    resid = y[span] - model[span]
    fit_rms = float(np.sqrt(np.mean(resid**2)))
    fit_max = float(np.max(np.abs(resid)))
    fit_factor = float(np.clip((FIT_RMS_BAD_MM - fit_rms) / (FIT_RMS_BAD_MM - FIT_RMS_OK_MM), 0.0, 1.0))
    notes = []
    if nearest != code:
        notes.append("MACS overrode the nearest depth on cuts " + ", ".join(
            str(k + 1) for k in range(nc) if nearest[k] != code[k]))
    if fit_factor < 1.0:
        notes.append(f"the trace departs from the decoded cuts (rms {fit_rms:.3f} mm)")
    cut_conf = [min(c, fit_factor) for c in conf]
    return BittingDecode(
        code=code,
        heights=[round(h, 4) for h in measured],
        cut_confidence=[round(c, 4) for c in cut_conf],
        confidence=round(float(np.prod(conf)) * fit_factor, 4),
        fit_rms=round(fit_rms, 4),
        fit_max=round(fit_max, 4),
        nearest=nearest,
        macs_ok=not macs_violations(b, nearest),
        notes=notes,
    )
