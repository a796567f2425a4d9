"""Fixtures: the D300 profile as seeded, and key-like parts as meshes and STL files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import trimesh

from shared.schemas.printer_profile import PrinterProfile
from shared.seed import SEED_DIR
from tests.services.worker.slicer.keys import edge_key, track_key


@pytest.fixture(scope="session")
def d300() -> PrinterProfile:
    return PrinterProfile.model_validate(json.loads((SEED_DIR / "printer_profiles.json").read_text())[0])


@pytest.fixture(scope="session")
def track_mesh() -> trimesh.Trimesh:
    return track_key()


@pytest.fixture(scope="session")
def edge_mesh() -> trimesh.Trimesh:
    return edge_key()


@pytest.fixture
def track_stl(tmp_path: Path, track_mesh: trimesh.Trimesh) -> Path:
    path = tmp_path / "key.stl"
    track_mesh.export(path)
    return path


@pytest.fixture(scope="session")
def track_sliced(d300, track_mesh):
    """The built-in slicer's result for the track key at the default options (sliced once)."""
    from services.worker.slicer.pipeline import slice_mesh

    return slice_mesh(track_mesh, d300)
