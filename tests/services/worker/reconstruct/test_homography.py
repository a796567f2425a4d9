import cv2
import numpy as np
import pytest

from services.worker.reconstruct.homography import (
    MIN_CORNER_AREA_PX2,
    CollinearCorners,
    DegenerateCorners,
    MissingCorner,
    NonConvexCorners,
    SelfIntersectingCorners,
    TinyCorners,
    apply_homography,
    blade_rectangle,
    fit_homography,
    is_mirrored,
    paper_system,
    photo_to_blade,
    pixels_per_mm,
    validate_corners,
)
from shared.errors import UserError
from shared.schemas.annotations import Corners

QUAD = np.array([[812.3, 2210.9], [3390.4, 1985.2], [3321.7, 1240.8], [760.1, 1391.5]])


def random_quads(n, seed=0):
    rng = np.random.default_rng(seed)
    base = np.array([[500, 2200], [3500, 2000], [3400, 1200], [600, 1300]], float)
    for _ in range(n):
        yield base + rng.normal(0, 150, base.shape)


@pytest.mark.parametrize("quad", list(random_quads(10)))
def test_four_points_match_opencv(quad):
    dst = blade_rectangle(30.0, 8.6)
    t = fit_homography(quad, dst)
    ref = cv2.getPerspectiveTransform(quad.astype(np.float32), dst.astype(np.float32))
    np.testing.assert_allclose(t, ref / ref[2, 2], rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(apply_homography(t, quad), dst, atol=1e-9)


def test_eight_equations_are_the_papers():
    """M h = b holds for the exact T's unknowns, row by row as eqs (4) and (5)."""
    dst = blade_rectangle(30.0, 8.6)
    t = fit_homography(QUAD, dst)
    m, b = paper_system(QUAD, dst)
    assert m.shape == (8, 8)
    np.testing.assert_allclose(m @ t.ravel()[:8], b, atol=1e-7)
    x, y = QUAD[0]
    u = dst[0, 0]
    np.testing.assert_array_equal(m[0], [x, y, 1, 0, 0, 0, -x * u, -y * u])


def test_least_squares_recovers_exact_t_from_many_points():
    t_true = cv2.getPerspectiveTransform(QUAD.astype(np.float32), blade_rectangle(30, 8.6).astype(np.float32))
    rng = np.random.default_rng(1)
    src = rng.uniform([700, 1200], [3400, 2200], (40, 2))
    dst = apply_homography(t_true, src)
    np.testing.assert_allclose(fit_homography(src, dst), t_true / t_true[2, 2], rtol=1e-7, atol=1e-12)


def test_least_squares_with_noise_matches_opencv_least_squares():
    t_true = cv2.getPerspectiveTransform(QUAD.astype(np.float32), blade_rectangle(30, 8.6).astype(np.float32))
    rng = np.random.default_rng(2)
    src = rng.uniform([700, 1200], [3400, 2200], (30, 2))
    dst = apply_homography(t_true, src) + rng.normal(0, 0.01, (30, 2))
    ours = fit_homography(src, dst)
    ref, _ = cv2.findHomography(src, dst, 0)
    probe = rng.uniform([700, 1200], [3400, 2200], (200, 2))
    # both minimise an algebraic error, in differently normalised coordinates: they agree far
    # inside the noise (0.01 mm)
    np.testing.assert_allclose(apply_homography(ours, probe), apply_homography(ref, probe), atol=2e-3)
    resid = np.abs(apply_homography(ours, src) - dst).max()
    assert resid < 0.05


def test_photo_to_blade_and_resolution():
    corners = Corners(O=tuple(QUAD[0]), P=tuple(QUAD[1]), R=tuple(QUAD[2]), Q=tuple(QUAD[3]))
    t = photo_to_blade(corners, 30.0, 8.6)
    np.testing.assert_allclose(apply_homography(t, QUAD), blade_rectangle(30, 8.6), atol=1e-9)
    assert 80 < pixels_per_mm(QUAD, 30.0, 8.6) < 95
    assert not is_mirrored(QUAD)
    assert is_mirrored(QUAD[[3, 2, 1, 0]])


@pytest.mark.parametrize("absent", ["O", "P", "R", "Q"])
def test_missing_corner_is_named(absent):
    values = dict(zip("OPRQ", map(tuple, QUAD), strict=True))
    values[absent] = None
    with pytest.raises(MissingCorner, match=f"corner {absent} missing"):
        photo_to_blade(Corners(**values), 30, 8.6)
    with pytest.raises(MissingCorner, match="corners O, P, R, Q missing"):
        photo_to_blade(None, 30, 8.6)


@pytest.mark.parametrize(
    "quad, error, message",
    [
        ([[0, 0], [100, 0], [200, 0], [0, 50]], CollinearCorners, "O, P, R are collinear"),
        ([[0, 0], [100, 100], [200, 200], [300, 300]], CollinearCorners, "collinear"),
        ([[0, 0], [0, 0.5], [100, 50], [0, 50]], DegenerateCorners, "O and P coincide"),
        ([[0, 100], [300, 100], [0, 0], [300, 0]], SelfIntersectingCorners, "self-intersecting"),
        ([[0, 100], [300, 100], [100, 80], [0, 0]], NonConvexCorners, "non-convex"),
        ([[0, 10], [30, 10], [30, 0], [0, 0]], TinyCorners, f"only 300 px² \\(at least {MIN_CORNER_AREA_PX2:g} px²"),
    ],
)
def test_degenerate_corners_are_named(quad, error, message):
    with pytest.raises(error, match=message) as e:
        validate_corners(np.array(quad, float))
    assert isinstance(e.value, UserError)


def test_a_valid_small_quadrilateral_passes():
    validate_corners(np.array([[0, 30], [100, 30], [100, 0], [0, 0]], float))
