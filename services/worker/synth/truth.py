"""The true cut curves of a synthetic key, on the pipeline's x grid (mm, blade frame).

A ``track`` key gets two smooth random curves (the groove's lower and upper edge) with a minimum
groove width and margins to the blade's edges; an ``edge`` / ``double_edge`` key gets a random
bitting code (MACS respected) cut with the manufacturer's exact geometry: every cut a V of the
cutter's included angle, with a root flat of ``root_flat`` centred on the cut position. The
curves are also given as exact callables, so clicks can be placed anywhere, not only on the grid.

There is no tip taper: the blade frame puts R at (length, width), a corner a person must be able
to see and click, so the upper edge returns to full height before the tip.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import PchipInterpolator

from shared.schemas.blank import Bitting, BlankSpec, Cut

GRID_STEP_MM = 0.02  # the pipeline's refined-point interval s (paper eq. 6)

# Track geometry (the paper's keys have no published dimensions; these are plausible).
TRACK_MARGIN_FRAC = 0.10  # groove edge to blade edge, as a fraction of the width ...
TRACK_MARGIN_MIN_MM = 0.8  # ... but at least this
TRACK_MIN_GROOVE_FRAC = 0.28  # narrowest groove (vertical), as a fraction of the width
TRACK_MAX_GROOVE_FRAC = 0.50
TRACK_KNOT_SPACING_MM = (2.4, 4.2)  # a bend every few mm: a real test of the interpolation
TRACK_MAX_SLOPE = 1.6
TRACK_MIN_SWING_MM = 0.5  # the least a bend moves the edge, where the blade leaves room  # |dy/dx| between knots; a milled groove does not turn on the spot


@dataclass(frozen=True)
class CutCurve:
    """One traced curve: ``y(x)`` in mm, exact, vectorised; ``vertices`` are its sharp corners."""

    fn: Callable[[np.ndarray], np.ndarray]
    vertices: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (k,) x of kinks, mm


@dataclass(frozen=True)
class KeyTruth:
    """What the synthetic key really is: its curves (exact and on the grid) and its code."""

    blank: BlankSpec
    x: np.ndarray  # (n,) grid, mm, 0 .. length step GRID_STEP_MM
    curves: dict[str, CutCurve]  # by name ("upper", "lower"): only the curves the cut uses
    code: dict[str, list[int]] | None  # bitting depth numbers per curve, cut 1 at the shoulder
    bitting: Bitting | None  # the specification the code was cut with

    def on_grid(self, name: str) -> np.ndarray:
        return self.curves[name].fn(self.x)


def grid(length: float, step: float = GRID_STEP_MM) -> np.ndarray:
    """The refined x grid of paper eq. (6): 0, s, 2s, ... up to ``length`` (included)."""
    n = int(round(length / step))
    x = np.arange(n + 1, dtype=float) * step
    if x[-1] < length - 1e-9:
        x = np.append(x, length)
    x[-1] = min(x[-1], length)
    return x


# --- track -----------------------------------------------------------------------------------



def track_curves(blank: BlankSpec, rng: np.random.Generator) -> dict[str, CutCurve]:
    """Two smooth random groove edges: ``lower + gmin <= upper``, both inside the margins.

    The lower edge and the groove's width are monotone-cubic (PCHIP) through random knots; PCHIP
    never overshoots its knots, so the margins and the minimum width hold everywhere, not just
    at the knots.
    """
    w, length = blank.width, blank.length
    margin = max(TRACK_MARGIN_MIN_MM, TRACK_MARGIN_FRAC * w)
    gmin, gmax = TRACK_MIN_GROOVE_FRAC * w, TRACK_MAX_GROOVE_FRAC * w
    gmax = min(gmax, w - 2 * margin - 0.5)
    if gmax <= gmin:
        raise ValueError(f"blank {blank.name}: too narrow ({w} mm) for a synthetic track")
    lo_min, lo_max = margin, w - margin - gmax
    xs = [0.0]
    while xs[-1] < length:
        xs.append(xs[-1] + rng.uniform(*TRACK_KNOT_SPACING_MM))
    xs[-1] = max(xs[-1], length + 0.5)  # the last knot just beyond the tip
    xs = np.array(xs)
    # The lower edge zig-zags (a wave, like the paper's keys): each knot turns back from the last.
    lower = [rng.uniform(lo_min, lo_max)]
    direction = 1.0 if rng.random() < 0.5 else -1.0
    for h in np.diff(xs):
        room = (lo_max - lower[-1]) if direction > 0 else (lower[-1] - lo_min)
        if room < TRACK_MIN_SWING_MM:
            direction = -direction
            room = (lo_max - lower[-1]) if direction > 0 else (lower[-1] - lo_min)
        swing = rng.uniform(min(TRACK_MIN_SWING_MM, room), max(min(room, TRACK_MAX_SLOPE * h), 1e-9))
        lower.append(lower[-1] + direction * swing)
        direction = -direction
    width = [rng.uniform(gmin, gmax)]
    for h in np.diff(xs):
        step = 0.5 * TRACK_MAX_SLOPE * h  # the groove breathes more slowly than it wanders
        width.append(rng.uniform(max(gmin, width[-1] - step), min(gmax, width[-1] + step)))
    lower, width = np.array(lower), np.array(width)
    lo = PchipInterpolator(xs, lower)
    wd = PchipInterpolator(xs, width)
    return {
        "lower": CutCurve(fn=lambda x: np.asarray(lo(np.asarray(x, float)), float)),
        "upper": CutCurve(fn=lambda x: np.asarray(lo(np.asarray(x, float)) + wd(np.asarray(x, float)), float)),
    }


# --- bitting -----------------------------------------------------------------------------------


def derived_bitting(blank: BlankSpec) -> Bitting:
    """A plausible bitting for a blank without a specification (e.g. a generic double-edge).

    Cut depths go from 5% to 28% of the width into the edge, so a double-edge blade keeps at
    least 44% of its width as a web; spacing and first cut follow the blade's length.
    """
    length, w = blank.length, blank.width
    first = max(0.18 * length, 3.0)
    usable = 0.80 * length - first  # the last cut's flanks must rise back before the tip
    cuts = int(np.clip(round(usable / 3.6) + 1, 3, 8))
    spacing = usable / (cuts - 1)
    steps = 6
    shallow, deep = 0.05 * w, 0.28 * w
    depths = [w - shallow - i * (deep - shallow) / (steps - 1) for i in range(steps)]
    return Bitting(
        cuts=cuts,
        first_cut=round(first, 3),
        spacing=round(spacing, 3),
        depth_numbers=list(range(1, steps + 1)),
        depths=[round(d, 3) for d in depths],
        depth_step=round((deep - shallow) / (steps - 1), 3),
        macs=3,
        root_flat=round(min(0.9, 0.25 * spacing), 3),
        cut_angle=90.0,
        source="derived by keyprint synth from the blank's dimensions (no published bitting)",
    )


def random_code(bitting: Bitting, rng: np.random.Generator) -> list[int]:
    """A code drawn uniformly cut by cut, each cut within MACS of the one before."""
    nums = list(bitting.depth_numbers)
    code = [int(rng.choice(nums))]
    for _ in range(bitting.cuts - 1):
        allowed = [n for n in nums if abs(n - code[-1]) <= bitting.macs]
        code.append(int(rng.choice(allowed)))
    return code


def root_heights(bitting: Bitting, code: list[int]) -> np.ndarray:
    """(cuts,) mm above the lower edge of each cut's root, from the depth numbers."""
    lookup = dict(zip(bitting.depth_numbers, bitting.depths, strict=True))
    return np.array([lookup[n] for n in code], float)


def cut_centres(bitting: Bitting) -> np.ndarray:
    return bitting.first_cut + bitting.spacing * np.arange(bitting.cuts)


def bitting_curve(blank: BlankSpec, bitting: Bitting, code: list[int], *, mirrored: bool = False) -> CutCurve:
    """The edge a V cutter leaves: ``min(width, min_k root_k + slope * max(0, |x - c_k| - flat/2))``.

    ``mirrored`` gives the lower edge of a double-edge key: the same cuts measured up from y = 0.
    Vertices (the kinks a person clicks) are found exactly from the piecewise-linear pieces.
    """
    w = blank.width
    centres = cut_centres(bitting)
    roots = root_heights(bitting, code)
    half = bitting.root_flat / 2
    slope = 1.0 / np.tan(np.radians(bitting.cut_angle / 2))

    def upper(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        v = roots[:, None] + slope * np.maximum(0.0, np.abs(x[None, :] - centres[:, None]) - half)
        return np.minimum(w, v.min(axis=0)).reshape(x.shape)

    fn = (lambda x: w - upper(x)) if mirrored else upper
    # Candidate kinks: every piece's breakpoints, where a flank reaches full height or another
    # cut's root flat, and where two cuts' flanks cross; the slope test below keeps the real ones.
    cand = [centres - half, centres + half]
    levels = np.append(roots, w)
    for k in range(len(centres)):
        rise = np.maximum(levels - roots[k], 0) / slope
        cand += [centres[k] - half - rise, centres[k] + half + rise]
        for j in range(k + 1, len(centres)):
            a = roots[k] - slope * (centres[k] + half)  # right flank of k: y = a + slope x
            b = roots[j] + slope * (centres[j] - half)  # left flank of j: y = b - slope x
            cand.append(np.array([(b - a) / (2 * slope)]))
    cand = np.concatenate(cand)
    cand = cand[(cand > 0) & (cand < blank.length)]
    # keep only true kinks: where the slope to the left differs from the slope to the right
    eps = 1e-4
    fx = upper
    left = (fx(cand) - fx(cand - eps)) / eps
    right = (fx(cand + eps) - fx(cand)) / eps
    kinks = np.unique(np.round(cand[np.abs(right - left) > 1e-3], 6))
    return CutCurve(fn=fn, vertices=kinks)


def key_truth(blank: BlankSpec, rng: np.random.Generator) -> KeyTruth:
    """Draw the key: curves for the blank's cut, and the code if it is a bitted key."""
    x = grid(blank.length)
    if blank.cut is Cut.track:
        return KeyTruth(blank, x, track_curves(blank, rng), None, None)
    bitting = blank.bitting or derived_bitting(blank)
    code = {"upper": random_code(bitting, rng)}
    curves = {"upper": bitting_curve(blank, bitting, code["upper"])}
    if blank.cut is Cut.double_edge:
        code["lower"] = random_code(bitting, rng)
        curves["lower"] = bitting_curve(blank, bitting, code["lower"], mirrored=True)
    return KeyTruth(blank, x, curves, code, bitting)


def macs_ok(bitting: Bitting, code: list[int]) -> bool:
    return all(abs(a - b) <= bitting.macs for a, b in zip(code, code[1:], strict=False))
