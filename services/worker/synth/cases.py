"""The accuracy benchmark's cases: every seeded blank, tilts 0-40 degrees, 12 MP and 2 MP.

The same list serves the reconstruction benchmark (raw clicks) and the later refinement and
automatic-extraction benchmarks, so their figures are on the same photos. ``new_seeds=True``
gives a disjoint set of seeds that were never looked at during development: the honest
hold-out for methods tuned on the development seeds.
"""

from __future__ import annotations

from dataclasses import dataclass

from services.worker.synth.scene import Synthetic, synthesize
from shared.schemas.blank import BlankSpec

BLANKS = ("TRK-A", "TRK-B", "TRK-C", "KW1", "SC1", "DBL-A")
TILTS_DEG = (0.0, 13.0, 27.0, 40.0)
SIZES = ((4000, 3000), (1600, 1200))
DEV_SEED_BASE = 1000
NEW_SEED_BASE = 7_000_000  # never used while developing or tuning anything


@dataclass(frozen=True)
class SynthCase:
    blank: str
    seed: int
    size: tuple[int, int]
    tilt_deg: float
    click_sigma: float = 1.0

    @property
    def name(self) -> str:
        return f"{self.blank}-s{self.seed}-{self.size[0]}x{self.size[1]}-t{self.tilt_deg:g}"


def benchmark_cases(
    new_seeds: bool = False,
    blanks: tuple[str, ...] = BLANKS,
    sizes: tuple[tuple[int, int], ...] = SIZES,
    tilts: tuple[float, ...] = TILTS_DEG,
    click_sigma: float = 1.0,
) -> list[SynthCase]:
    """One case per (size, blank, tilt); the same key (seed) at every size."""
    base = NEW_SEED_BASE if new_seeds else DEV_SEED_BASE
    cases = []
    for size in sizes:
        for i, blank in enumerate(blanks):
            for j, tilt in enumerate(tilts):
                cases.append(SynthCase(blank, base + 100 * i + j, tuple(size), float(tilt), click_sigma))
    return cases


def synthesize_case(case: SynthCase, blank: BlankSpec) -> Synthetic:
    """The case's photo, annotations and truth (``blank`` must be the case's blank)."""
    if blank.name != case.blank:
        raise ValueError(f"case {case.name} is for blank {case.blank}, not {blank.name}")
    return synthesize(blank, case.seed, case.size, tilt_deg=case.tilt_deg, click_sigma=case.click_sigma)
