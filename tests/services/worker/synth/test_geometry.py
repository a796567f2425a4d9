"""The key's material map and its walls agree: every wall separates material from empty space,
with its normal pointing out of the material."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.synth import geometry as geo
from services.worker.synth.truth import key_truth


def _solid_at(key, cv, cov, pts: np.ndarray, z: float) -> np.ndarray:
    """Is there material at (x, y) (n, 2) mm and height z? From the coverage maps."""
    b = key.blank
    if b.cut.value == "track" and z > (b.rib_thickness or 0):
        layer = cov["face"]
    else:
        layer = cov["body"]
        if b.cut.value == "track":
            layer = np.maximum(cov["face"], np.minimum(cov["body"], cov["floor"]))
    j = np.round((pts[:, 0] - cv.x0) * cv.scale).astype(int)
    i = np.round((cv.y1 - pts[:, 1]) * cv.scale).astype(int)
    return layer[i, j] > 0.5


@pytest.mark.parametrize("name", ["TRK-A", "TRK-B", "KW1", "DBL-A"])
def test_walls_face_out_of_the_material(blanks, name):
    key = key_truth(blanks[name], np.random.default_rng(0))
    w = geo.walls(key)
    length = np.linalg.norm(w.b - w.a, axis=1)
    keep = length > 0.05  # tiny pieces at arc joins are below the sampling here
    mid = ((w.a + w.b) / 2)[keep]
    n = w.normal[keep]
    z = w.z[keep].mean(axis=1)
    cv = geo.make_canvas(key.blank, 30.0)
    cov = geo.coverages(key, cv)
    for zz in np.unique(np.round(z, 6)):
        sel = np.isclose(z, zz)
        inside = _solid_at(key, cv, cov, mid[sel] - 0.1 * n[sel], zz)
        outside = _solid_at(key, cv, cov, mid[sel] + 0.1 * n[sel], zz)
        assert inside.mean() > 0.97 and (~outside).mean() > 0.97, (name, zz)


def test_groove_is_cut_from_the_face_and_through_beyond_the_division(blanks):
    b = blanks["TRK-B"]
    key = key_truth(b, np.random.default_rng(1))
    cv = geo.make_canvas(b, 40.0)
    cov = geo.coverages(key, cv)
    for x, through in ((b.division - 2.0, False), (b.division + 2.0, True)):
        y = float((key.curves["lower"].fn(np.array([x])) + key.curves["upper"].fn(np.array([x])))[0] / 2)
        j, i = int(round((x - cv.x0) * cv.scale)), int(round((cv.y1 - y) * cv.scale))
        assert cov["face"][i, j] == 0.0
        assert cov["body"][i, j] == (0.0 if through else 1.0)
        assert cov["floor"][i, j] == (0.0 if through else 1.0)


def test_handle_has_its_ring_hole_and_meets_the_blade_at_the_shoulder(blanks):
    b = blanks["KW1"]
    h = geo.handle_shape(b)
    hx, hy, hr = h["hole"]
    assert geo.handle_sdf(b, np.array([hx]), np.array([hy]))[0] < 0
    assert geo.handle_sdf(b, np.array([-0.5]), np.array([0.0]))[0] > 0  # just behind O
    assert geo.handle_sdf(b, np.array([-0.5]), np.array([b.width]))[0] > 0  # just behind Q
