"""Whole photos: deterministic per seed, decodable at the requested size, noisy and blurred like
a phone's, and with the key's face exactly where the truth's camera puts it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.worker.synth import geometry as geo
from services.worker.synth import render
from services.worker.synth.camera import apply_homography, random_camera
from services.worker.synth.scene import check_size, synthesize
from services.worker.synth.truth import key_truth
from shared.schemas.annotations import parse_annotations

SMALL = (1600, 1200)
TINY = (960, 720)  # where the size does not matter


def _decode(jpeg: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return img


def test_same_seed_same_files_other_seed_other_key(blanks):
    a = synthesize(blanks["KW1"], 5, TINY)
    b = synthesize(blanks["KW1"], 5, TINY)
    c = synthesize(blanks["KW1"], 6, TINY)
    assert a.jpeg == b.jpeg and a.annotations == b.annotations and a.truth == b.truth
    assert a.jpeg != c.jpeg and a.truth["upper"] != c.truth["upper"]


def test_the_key_does_not_depend_on_size_and_the_photo_not_on_click_noise(blanks):
    small = synthesize(blanks["TRK-A"], 8, TINY, tilt_deg=10)
    other = synthesize(blanks["TRK-A"], 8, (640, 480), tilt_deg=10, click_sigma=3.0)
    assert small.truth["upper"] == other.truth["upper"] and small.truth["lower"] == other.truth["lower"]
    noisier = synthesize(blanks["TRK-A"], 8, TINY, tilt_deg=10, click_sigma=3.0)
    assert noisier.jpeg == small.jpeg and noisier.annotations != small.annotations


@pytest.mark.parametrize("name,size", [("TRK-B", SMALL), ("DBL-A", (1200, 1600)), ("SC1", (1024, 768))])
def test_decodable_at_the_requested_size_with_complete_truth(blanks, name, size):
    syn = synthesize(blanks[name], 3, size)
    img = _decode(syn.jpeg)
    assert img.shape == (size[1], size[0], 3)
    ann = parse_annotations(syn.annotations)
    assert ann.blank == name
    t = syn.truth
    assert len(t["x"]) == len(t[t["curves"][0]]) and t["s"] == 0.02
    assert set(t["curves"]) == {"upper"} | ({"lower"} if name != "SC1" else set())
    assert t["camera"]["size"] == list(size)
    H = np.array(t["camera"]["homography_face_mm_to_px"])
    b = blanks[name]
    proj = apply_homography(H, np.array([[0, 0], [b.length, 0], [b.length, b.width], [0, b.width]]))
    np.testing.assert_allclose(proj, [t["corners_px"][k] for k in "OPRQ"], atol=1e-3)
    if name in ("SC1", "DBL-A"):
        assert t["code"] and t["bitting"]["cuts"] == len(t["code"]["upper"])


def test_photo_is_not_clean(blanks):
    """Sensor noise, blur and compression: a flat patch is not flat and an edge is not a step."""
    syn = synthesize(blanks["TRK-C"], 4, SMALL, tilt_deg=0)
    gray = cv2.cvtColor(_decode(syn.jpeg), cv2.COLOR_BGR2GRAY).astype(np.float32)
    hp = gray - cv2.GaussianBlur(gray, (0, 0), 2.0)
    assert np.median(np.abs(hp)) > 0.4  # grey levels of noise everywhere
    gx = np.abs(np.diff(gray, axis=1))
    assert gx.max() < 200  # no perfectly sharp 0 -> 255 steps


def test_face_edges_are_where_the_camera_puts_them(blanks):
    """The face layer, warped exactly as the renderer does, crosses 50% coverage on the true
    edges (lower edge, groove curves, tip) to a small fraction of a pixel."""
    b = blanks["TRK-A"]
    key = key_truth(b, np.random.default_rng(1))
    cam = random_camera(b, SMALL, np.random.default_rng(1), tilt_deg=30)
    Hf = cam.homography(b.thickness)
    cv = geo.make_canvas(b, render.CANVAS_SCALE * render.face_scale(cam, b))
    face = geo.coverages(key, cv, ("face",))["face"]
    img = cv2.warpPerspective(face, Hf @ np.linalg.inv(cv.to_canvas), SMALL, flags=cv2.INTER_LINEAR)
    xs = np.linspace(1.0, b.length - 1.0, 40)

    def sample(xy):
        uv = apply_homography(Hf, xy).astype(np.float32)
        return cv2.remap(img, uv[:, 0:1].copy(), uv[:, 1:2].copy(), cv2.INTER_LINEAR).ravel()

    edges = {
        "lower edge": (np.column_stack([xs, np.zeros_like(xs)]), np.array([0.0, 1.0])),
        "groove lower": (np.column_stack([xs, key.curves["lower"].fn(xs)]), np.array([0.0, -1.0])),
        "groove upper": (np.column_stack([xs, key.curves["upper"].fn(xs)]), np.array([0.0, 1.0])),
    }
    for what, (pts, inward) in edges.items():
        assert np.all(np.abs(sample(pts) - 0.5) < 0.12), what
        assert np.all(sample(pts + 0.15 * inward) > 0.95), what  # 2.7 px inside: solid
        assert np.all(sample(pts - 0.15 * inward) < 0.05), what  # 2.7 px outside: empty


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="too small"):
        check_size((100, 2000))
    with pytest.raises(ValueError, match="megapixels"):
        check_size((20000, 10000))
