"""walls.py: the wall's far edge, on a homography made by a known camera."""

import numpy as np
import pytest

from services.worker.vision.edges import apply_h
from services.worker.vision.walls import camera_from_homography, wall_offsets

SIZE = (1600, 1200)


def _camera(tilt_deg: float):
    """K, R, t of a camera tilted about the x axis over a 30 x 9 mm face, and its face homography."""
    f = 1400.0
    K = np.array([[f, 0, (SIZE[0] - 1) / 2], [0, f, (SIZE[1] - 1) / 2], [0, 0, 1.0]])
    a = np.radians(tilt_deg)
    R = np.array([[1, 0, 0], [0, -np.cos(a), np.sin(a)], [0, -np.sin(a), -np.cos(a)]])
    t = np.array([-15.0, 4.5, 80.0])
    H = K @ np.column_stack([R[:, 0], R[:, 1], t])
    return K, R, t, H / H[2, 2]


def test_the_wall_ends_where_the_camera_sees_the_point_below_the_face():
    K, R, t, H = _camera(25.0)
    base = np.array([[5.0, 0.0], [20.0, 9.0]])
    cam = np.column_stack([base, np.full(2, -2.0)]) @ R.T + t
    px = cam @ K.T
    back = apply_h(np.linalg.inv(H), px[:, :2] / px[:, 2:3])
    normal = np.array([[0.0, -1.0], [0.0, 1.0]])
    # the camera is recovered from H up to its noise
    assert wall_offsets(H, SIZE, 2.0, base, normal) == pytest.approx(np.einsum("ij,ij->i", back - base, normal), abs=0.02)


def test_a_given_focal_length_poses_the_camera_exactly_where_the_implied_one_is_not_asked():
    K, R, t, H = _camera(3.0)  # nearly frontal: the focal length H implies is ill-conditioned
    Kf, Rf, tf = camera_from_homography(H, SIZE, focal=K[0, 0])
    assert Kf == pytest.approx(K)
    base = np.array([[5.0, 0.0], [20.0, 9.0]])
    cam = np.column_stack([base, np.full(2, -2.0)]) @ R.T + t
    px = cam @ K.T
    expected = apply_h(np.linalg.inv(H), px[:, :2] / px[:, 2:3])
    normal = np.array([[0.0, -1.0], [0.0, 1.0]])
    got = wall_offsets(H, SIZE, 2.0, base, normal, focal=K[0, 0])
    assert got == pytest.approx(np.einsum("ij,ij->i", expected - base, normal), abs=1e-6)
