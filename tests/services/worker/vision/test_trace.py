"""trace.py's building blocks against their definitions."""

from __future__ import annotations

import numpy as np

from services.worker.vision.trace import INNER_RATIO, INNER_SNR, _inner_copy


def _inner_copy_by_definition(a, crest, noise, lo_j, hi_j, inward, rows):
    C, R = a.shape
    found = np.zeros((C, R), bool)
    for c in range(C):
        for r in range(rows.start, rows.stop):
            best = 0.0
            for j in range(max(1, lo_j[c]), min(hi_j[c], R - 1) + 1):
                s = r + int(inward) * j
                if 0 <= s < R and crest[c, s] and a[c, s] >= INNER_SNR * noise:
                    best = max(best, float(a[c, s]))
            found[c, r] = best > 0 and best >= INNER_RATIO * a[c, r]
    return found


def test_the_inner_edge_search_is_the_strongest_clear_edge_lo_to_hi_rows_inside():
    # one running max per reach, not a pass per row of reach: the same answer
    rng = np.random.default_rng(5)
    for _ in range(60):
        C, R = int(rng.integers(1, 12)), int(rng.integers(3, 30))
        a = rng.exponential(3.0, (C, R)).astype(np.float32)
        crest = rng.random((C, R)) < 0.4
        lo = rng.integers(0, 5, C)
        hi = lo + rng.integers(-1, 20, C)
        inward = float(rng.choice([-1.0, 1.0]))
        rows = slice(int(rng.integers(0, R // 2 + 1)), int(rng.integers(R // 2 + 1, R + 1)))
        np.testing.assert_array_equal(_inner_copy(a, crest, 1.0, lo, hi, inward, rows),
                                      _inner_copy_by_definition(a, crest, 1.0, lo, hi, inward, rows))
