"""Rebuild an edge key's upper curve from a bitting code at the manufacturer's exact geometry.

A cut is what the cutter leaves: a flat root ``root_flat`` mm wide at the depth's height, and two
straight flanks rising at half the cutter's included angle from the vertical. The key's edge is
the lowest of all cuts and the blank's top (y = width): each cut removes material, and a deep cut
next to a shallow one eats into the shallow one's flat, just as on a real code machine.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from shared.errors import UserError
from shared.schemas.blank import Bitting, BlankSpec


def cut_centres(bitting: Bitting) -> np.ndarray:
    """(cuts,) mm from the shoulder: cut k (0-based) at ``first_cut + k*spacing``."""
    return bitting.first_cut + bitting.spacing * np.arange(bitting.cuts, dtype=float)


def flank_slope(bitting: Bitting) -> float:
    """dy/dx of a flank (mm/mm): a cutter of included angle A has flanks A/2 from the vertical."""
    return 1.0 / math.tan(math.radians(bitting.cut_angle) / 2.0)


def depth_heights(bitting: Bitting, code: Sequence[int]) -> np.ndarray:
    """(cuts,) mm: the root height above the lower edge of each cut of ``code`` (depth numbers)."""
    if len(code) != bitting.cuts:
        raise UserError(f"bitting code {list(code)}: expected {bitting.cuts} cuts, got {len(code)}")
    lookup = dict(zip(bitting.depth_numbers, bitting.depths, strict=True))
    out = []
    for k, n in enumerate(code):
        if n not in lookup:
            raise UserError(
                f"bitting code {list(code)}: cut {k + 1} has depth {n}, "
                f"not one of {bitting.depth_numbers}"
            )
        out.append(lookup[n])
    return np.asarray(out, dtype=float)


def macs_violations(bitting: Bitting, code: Sequence[int]) -> list[int]:
    """0-based indices k where cuts k and k+1 differ by more than MACS depth numbers."""
    return [k for k in range(len(code) - 1) if abs(code[k] - code[k + 1]) > bitting.macs]


def cut_profile(x: np.ndarray, width: float, bitting: Bitting, heights: np.ndarray) -> np.ndarray:
    """(n,) mm: the upper edge at ``x`` (n,) mm for cuts whose roots sit at ``heights`` (cuts,)."""
    x = np.asarray(x, dtype=float)
    centres = cut_centres(bitting)
    half = bitting.root_flat / 2.0
    slope = flank_slope(bitting)
    dist = np.abs(x[:, None] - centres[None, :]) - half  # (n, cuts), mm beyond each root's flat
    each = heights[None, :] + slope * np.clip(dist, 0.0, None)
    return np.minimum(width, each.min(axis=1))


def snap_to_code(
    blank: BlankSpec, code: Sequence[int], x: np.ndarray, *, check_macs: bool = True
) -> np.ndarray:
    """(n,) mm: the upper curve of ``blank`` cut to ``code`` on the grid ``x`` (n,) mm.

    Raises ``UserError`` when the blank has no bitting, the code does not fit it, or (with
    ``check_macs``) two adjacent cuts differ by more than MACS: such a key cannot be cut.
    """
    if blank.bitting is None:
        raise UserError(f"blank {blank.name} has no bitting specification to snap to")
    bitting = blank.bitting
    heights = depth_heights(bitting, code)
    if check_macs and (bad := macs_violations(bitting, code)):
        k = bad[0]
        raise UserError(
            f"bitting code {list(code)}: cuts {k + 1} and {k + 2} differ by more than "
            f"MACS {bitting.macs}"
        )
    return cut_profile(x, blank.width, bitting, heights)
