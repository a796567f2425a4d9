import numpy as np
import pytest

from services.worker.reconstruct.homography import apply_homography, blade_rectangle, fit_homography
from services.worker.reconstruct.rectify import (
    MAX_AUTO_PX_PER_MM,
    RectifiedTooLarge,
    auto_px_per_mm,
    make_layout,
    rectify,
)
from shared.errors import UserError


def test_layout_puts_the_blade_inside_the_margin():
    lay = make_layout(30.0, 8.6, 10.0, margin_mm=2.0)
    assert lay.size == (340, 126)
    to_px = lay.blade_to_pixel()
    corners = apply_homography(to_px, blade_rectangle(30.0, 8.6))
    # O at the bottom-left, 2 mm (20 px) in from the left and bottom borders
    np.testing.assert_allclose(corners[0], [19.5, 105.5], atol=1e-9)  # (w + m) k - 0.5
    np.testing.assert_allclose(corners[2], [319.5, 19.5], atol=1e-9)  # R top-right
    np.testing.assert_allclose(lay.pixel_to_blade() @ to_px, np.eye(3), atol=1e-12)


def test_rectify_samples_the_photo_in_the_blade_frame():
    """A photo whose pixel colour encodes its position: the rectified pixel over blade point
    (x, y) must carry the colour of the photo pixel that T maps to (x, y)."""
    h, w = 600, 800
    yy, xx = np.mgrid[0:h, 0:w]
    photo = np.dstack([xx % 256, yy % 256, (xx // 256) * 64 + (yy // 256)]).astype(np.uint8)
    quad = np.array([[100, 500], [700, 470], [690, 300], [110, 320]], float)
    t = fit_homography(quad, blade_rectangle(30.0, 8.6))
    lay = make_layout(30.0, 8.6, 8.0)
    out = rectify(photo, t, lay)
    assert out.shape == (lay.size[1], lay.size[0], 3)
    rng = np.random.default_rng(0)
    for _ in range(50):
        x, y = rng.uniform([0, 0], [30, 8.6])
        j, i = np.round(apply_homography(lay.blade_to_pixel(), [[x, y]])[0]).astype(int)
        bx, by = apply_homography(lay.pixel_to_blade(), [[j, i]])[0]
        px, py = apply_homography(np.linalg.inv(t), [[bx, by]])[0]
        expect = photo[int(round(py)), int(round(px))].astype(int)
        got = out[i, j].astype(int)
        assert abs(got[0] - expect[0]) <= 2 or abs(got[0] - expect[0]) >= 250  # wraps at 256
        assert abs(got[1] - expect[1]) <= 2 or abs(got[1] - expect[1]) >= 250


def test_auto_resolution_follows_the_photo_within_limits():
    assert auto_px_per_mm(23.44) == 23.4
    assert auto_px_per_mm(180.0) == MAX_AUTO_PX_PER_MM
    assert auto_px_per_mm(0.5) == 4.0


def test_a_huge_resolution_is_refused():
    with pytest.raises(RectifiedTooLarge, match=r"--px-per-mm 1000 would make a 34000 x 12600 px"):
        make_layout(30.0, 8.6, 1000.0)
    with pytest.raises(UserError, match="positive"):
        make_layout(30.0, 8.6, -3.0)
