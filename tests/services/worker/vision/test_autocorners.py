"""Automatic corners on synthetic photos: a proposal is within 3 px of the truth or flagged."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from services.worker.synth.scene import synthesize
from services.worker.vision.annotate import improve_annotations
from services.worker.vision.autocorners import find_corners, outline_model
from services.worker.vision.confidence import LOW
from shared.schemas.annotations import Annotations
from tests.services.worker.reconstruct.conftest import seeded_blanks


def _photo(name: str, seed: int, tilt: float):
    blank = seeded_blanks()[name]
    syn = synthesize(blank, seed, (1600, 1200), tilt_deg=tilt)
    return blank, syn, cv2.imdecode(np.frombuffer(syn.jpeg, np.uint8), cv2.IMREAD_COLOR)


@pytest.mark.parametrize("name,seed,tilt", [("KW1", 4101, 0.0), ("SC1", 4102, 20.0)])
def test_a_proposal_is_accurate_or_flagged(name, seed, tilt):
    blank, syn, image = _photo(name, seed, tilt)
    found = find_corners(image, blank)
    err = max(float(np.hypot(*(np.array(found.corners[k]) - syn.truth["corners_px"][k]))) for k in "OPRQ")
    assert set(found.corners) == {"O", "P", "R", "Q"}
    assert all(0.0 <= c <= 1.0 for c in found.confidence.values())
    assert err <= 3.0 or min(found.confidence.values()) < LOW, (err, found.confidence)


def test_the_outline_model_has_support_and_vetoes():
    pts, nrm, wts = outline_model(seeded_blanks()["KW1"])
    assert pts.shape == nrm.shape and len(wts) == len(pts)
    assert (wts > 0).any() and (wts < 0).any()
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)


def test_a_photo_without_straight_edges_is_refused():
    flat = np.full((600, 800, 3), 128, np.uint8)
    with pytest.raises(ValueError, match="straight edge"):
        find_corners(flat, seeded_blanks()["KW1"])


def test_auto_all_from_the_blank_alone_reports_corners_and_review():
    blank, syn, image = _photo("KW1", 4103, 10.0)
    ann = Annotations(blank="KW1")
    better, rep = improve_annotations(image, ann, blank, auto_corners=True)
    assert rep["auto_corners"]["corners"].keys() == {"O", "P", "R", "Q"}
    assert better.corners is not None and better.curves is not None and better.curves.upper
    low = min(rep["auto_corners"]["confidence"].values())
    assert rep["needs_review"] or low >= LOW
    json.dumps(rep)  # JSON-ready


def test_auto_all_serves_a_track_blank_too():
    blank, _, image = _photo("TRK-A", 4104, 0.0)
    better, rep = improve_annotations(image, Annotations(blank="TRK-A"), blank, auto_corners=True)
    assert rep["auto_corners"]["corners"].keys() == {"O", "P", "R", "Q"}
    assert set(rep["auto"]) == {"lower", "upper"} and better.curves.lower and better.curves.upper
    assert isinstance(rep["needs_review"], bool)
    json.dumps(rep)
