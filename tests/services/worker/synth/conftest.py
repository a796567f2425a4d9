"""The seeded blanks, read from the seed file (the generator's tests need no database)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from shared.schemas.blank import BlankSpec

SEED = Path(__file__).resolve().parents[4] / "shared" / "seed" / "blanks.json"


@pytest.fixture(scope="session")
def blanks() -> dict[str, BlankSpec]:
    return {b["name"]: BlankSpec.model_validate(b) for b in json.loads(SEED.read_text())}
