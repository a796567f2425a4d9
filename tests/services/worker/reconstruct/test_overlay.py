import numpy as np

from services.worker.reconstruct.overlay import COLORS, draw_overlay, overlay_factor


def test_large_photos_shrink_by_a_whole_factor():
    assert overlay_factor((3000, 4000, 3)) == 3
    assert overlay_factor((1200, 1600, 3)) == 1
    assert overlay_factor((1201, 1601, 3)) == 2


def test_corners_and_curves_are_drawn_where_they_are():
    photo = np.full((3000, 4000, 3), 40, np.uint8)
    quad = np.array([[600, 2100], [3400, 2000], [3400, 1100], [600, 1200]], float)
    upper = np.column_stack([np.linspace(600, 3400, 200), np.full(200, 1500.0)])
    out = draw_overlay(photo, quad, {"upper": upper[::20]}, {"upper": upper})
    assert out.shape == (1000, 1333, 3)
    assert photo.max() == 40  # the photo itself is untouched
    b, g, r = out[500, 666]  # on the upper curve, scaled by 1/3
    assert (b, g, r) != (40, 40, 40) and r > 150
    assert tuple(out[400, 800]) == (40, 40, 40)  # away from every line
    assert (out[700, 200] == COLORS["corner"]).all() or out[700, 200, 1] > 150  # corner O's ring
