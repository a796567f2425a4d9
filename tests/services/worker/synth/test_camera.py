"""The camera: its homography agrees with the full projection, the scale and tilt are as asked,
and the whole key is in the frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.worker.synth import camera as cm


@pytest.mark.parametrize("size,target", [((4000, 3000), 45.0), ((1600, 1200), 18.0), ((3000, 4000), 45.0)])
def test_scale_and_framing(blanks, size, target):
    assert cm.target_px_per_mm(size) == pytest.approx(target)
    for name in ("TRK-A", "KW1", "DBL-A"):
        b = blanks[name]
        for seed in range(8):
            cam = cm.random_camera(b, size, np.random.default_rng(seed))
            s = cam.local_scale(b.thickness, (b.length / 2, b.width / 2))
            assert abs(s / target - 1) <= cm.SCALE_JITTER + 1e-6
            uv = cam.project(cm.key_outline_points(b))
            assert uv.min() >= 0 and (uv[:, 0] < size[0]).all() and (uv[:, 1] < size[1]).all()
            assert 0 <= cam.tilt_deg <= 40


def test_homography_is_the_projection_of_the_plane(blanks):
    b = blanks["TRK-B"]
    cam = cm.random_camera(b, (4000, 3000), np.random.default_rng(2), tilt_deg=35)
    rng = np.random.default_rng(0)
    for z in (0.0, b.rib_thickness, b.thickness):
        xy = rng.uniform([-20, -5], [30, 12], (50, 2))
        direct = cam.project(np.column_stack([xy, np.full(50, z)]))
        np.testing.assert_allclose(cm.apply_homography(cam.homography(z), xy), direct, atol=1e-6)
    # the four corners fix the same homography (the pipeline's model of the photo)
    corners = np.array([[0, 0], [b.length, 0], [b.length, b.width], [0, b.width]], np.float32)
    H = cam.homography(b.thickness)
    fitted = cv2.getPerspectiveTransform(corners, cm.apply_homography(H, corners).astype(np.float32))
    np.testing.assert_allclose(fitted / fitted[2, 2], H, rtol=1e-4, atol=1e-6)


def test_tilt_is_the_angle_between_the_optical_axis_and_the_table_normal(blanks):
    b = blanks["SC1"]
    for tilt in (0.0, 13.0, 40.0):
        cam = cm.random_camera(b, (1600, 1200), np.random.default_rng(4), tilt_deg=tilt)
        axis_world = cam.R.T @ np.array([0, 0, 1.0])  # optical axis in the blade frame
        angle = np.degrees(np.arccos(-axis_world[2]))
        assert angle == pytest.approx(tilt, abs=1e-6)
        assert cam.centre[2] > b.thickness  # above the key, looking down


def test_face_is_seen_from_the_front(blanks):
    """+y of the blade frame must look like y up in the photo seen from the face: O, P, R, Q run
    counter-clockwise on screen (y down), i.e. a positive signed area in px coordinates is wrong."""
    b = blanks["TRK-A"]
    cam = cm.random_camera(b, (1600, 1200), np.random.default_rng(9))
    q = cam.project(np.array([[0, 0, b.thickness], [b.length, 0, b.thickness],
                              [b.length, b.width, b.thickness], [0, b.width, b.thickness]]))
    x, y = q[:, 0], q[:, 1]
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert area < 0  # counter-clockwise as a viewer sees it (y down flips the sign)


def test_impossible_framing_is_refused(blanks):
    with pytest.raises(ValueError, match="cannot frame"):
        cm.random_camera(blanks["TRK-A"], (4000, 3000), np.random.default_rng(0), px_per_mm=200)
