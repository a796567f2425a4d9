import numpy as np
import pytest

from services.worker.reconstruct.curves import (
    CurvesCrossed,
    MissingCurve,
    PointOutsideBlade,
    TooFewPoints,
    extract_curves,
    refine,
    refined_grid,
)
from services.worker.reconstruct.homography import apply_homography, blade_rectangle, fit_homography

QUAD = np.array([[812.3, 2210.9], [3390.4, 1985.2], [3321.7, 1240.8], [760.1, 1391.5]])


def test_grid_runs_from_zero_to_the_length_in_steps_of_s():
    x = refined_grid(30.0, 0.02)
    assert len(x) == 30.0 / 0.02 + 1  # eq (6): i = 1 .. l/s + 1
    assert x[0] == 0.0 and x[-1] == 30.0
    np.testing.assert_allclose(np.diff(x), 0.02, rtol=1e-9)


def test_grid_ends_at_the_tip_when_the_length_is_no_multiple_of_s():
    x = refined_grid(28.575, 0.02)
    assert x[-1] == 28.575 and x[-2] == pytest.approx(28.56)
    assert np.all(np.diff(x) > 0) and np.all(np.diff(x) <= 0.02 + 1e-12)


GRID = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])


def test_exact_hits_take_the_sample():
    y = refine(np.array([0.5, 1.5, 2.5]), np.array([1.0, 3.0, 2.0]), GRID)
    assert y[1] == 1.0 and y[3] == 3.0 and y[5] == 2.0


def test_between_samples_linear_interpolation_of_the_closest_on_either_side():
    y = refine(np.array([0.5, 1.5, 2.5]), np.array([1.0, 3.0, 2.0]), GRID)
    assert y[2] == pytest.approx(2.0)  # halfway between (0.5, 1) and (1.5, 3)
    assert y[4] == pytest.approx(2.5)


def test_first_point_end_rule_when_every_sample_lies_beyond_it():
    """Eq (8), first case: y_r1 = y_1 when x_r1 <= every x_m."""
    y = refine(np.array([0.7, 2.0]), np.array([4.0, 6.0]), GRID)
    assert y[0] == 4.0 and y[1] == 4.0  # 0.0 and 0.5 both lie before the first click


def test_first_point_end_rule_when_a_sample_lies_before_it():
    """Eq (8), second case: a click left of the shoulder brackets x = 0: interpolate."""
    y = refine(np.array([-0.2, 0.8, 2.0]), np.array([1.0, 2.0, 2.0]), GRID)
    assert y[0] == pytest.approx(1.2)


def test_last_point_end_rules():
    """Eq (9): y_n when every sample lies before the tip, else interpolate across it."""
    y = refine(np.array([0.0, 2.2]), np.array([1.0, 3.2]), GRID)
    assert y[-1] == 3.2 and y[-2] == 3.2
    y = refine(np.array([0.0, 2.0, 3.4]), np.array([1.0, 1.0, 3.0]), GRID)
    assert y[-1] == pytest.approx(1.0 + 2.0 * 1.0 / 1.4)


def test_order_of_clicks_does_not_matter_and_shared_x_take_their_mean():
    xs, ys = np.array([2.5, 0.5, 1.5]), np.array([2.0, 1.0, 3.0])
    np.testing.assert_array_equal(refine(xs, ys, GRID), refine(xs[::-1], ys[::-1], GRID))
    y = refine(np.array([0.0, 1.0, 1.0, 3.0]), np.array([0.0, 2.0, 4.0, 3.0]), GRID)
    assert y[2] == 3.0


class Blank:
    """The few fields extract_curves reads."""

    def __init__(self, cut, length=30.0, width=8.6):
        from shared.schemas.blank import Cut

        self.cut, self.length, self.width = Cut(cut), length, width


def _t():
    return fit_homography(QUAD, blade_rectangle(30.0, 8.6))


def _px(mm):
    return apply_homography(np.linalg.inv(_t()), np.asarray(mm, float))


def test_extract_maps_clicks_to_mm_and_refines():
    lower = np.array([[0.0, 2.0], [10.0, 3.0], [30.0, 2.5]])
    upper = np.array([[0.0, 6.0], [15.0, 7.0], [30.0, 6.5]])
    c = extract_curves(_t(), {"lower": _px(lower), "upper": _px(upper)}, Blank("track"))
    assert len(c.x) == 1501
    np.testing.assert_allclose(c.lower, np.interp(c.x, lower[:, 0], lower[:, 1]), atol=1e-9)
    np.testing.assert_allclose(c.upper, np.interp(c.x, upper[:, 0], upper[:, 1]), atol=1e-9)
    out = c.as_json()
    assert out["s"] == 0.02 and len(out["x"]) == len(out["upper"]) == len(out["lower"])


def test_edge_uses_only_upper():
    c = extract_curves(_t(), {"upper": _px([[0, 8], [30, 7]]), "lower": None}, Blank("edge"))
    assert c.lower is None and "lower" not in c.as_json()


@pytest.mark.parametrize(
    "cut, clicks, error, message",
    [
        ("edge", {"lower": [[0, 1], [30, 1]]}, MissingCurve, "curves.upper is missing \\(a edge cut needs 'upper'\\)"),
        ("track", {"upper": [[0, 6], [30, 6]]}, MissingCurve, "curves.lower is missing"),
        ("double_edge", {"upper": [[0, 6], [30, 6]]}, MissingCurve, "curves.lower is missing"),
        ("edge", {"upper": [[10, 6]]}, TooFewPoints, "curves.upper has 1 point, at least 2"),
        ("track", {"upper": [[0, 6], [30, 6]], "lower": []}, TooFewPoints, "curves.lower has 0 points"),
        ("edge", {"upper": [[0, 6], [12, 9.3], [30, 6]]}, PointOutsideBlade, r"curves.upper\[1\] at .* maps to \(12.00, 9.30\) mm, outside"),
        ("edge", {"upper": [[-0.8, 6], [30, 6]]}, PointOutsideBlade, r"curves.upper\[0\]"),
        ("track", {"upper": [[0, 6], [30, 6]], "lower": [[0, 2], [14, 6.4], [30, 2]]}, CurvesCrossed, "upper curve lies below its lower curve at x = 12.7\\d mm"),
        ("edge", {"upper": [[0, 6], [15, 0.0], [30, 6]]}, CurvesCrossed, "reaches the blade's lower edge at x = 15.00 mm"),
        ("double_edge", {"upper": [[0, 6], [30, 6]], "lower": [[0, 2], [20, 6], [30, 2]]}, CurvesCrossed, "reaches its lower curve at x = 20.00"),
    ],
)
def test_bad_curves_are_named(cut, clicks, error, message):
    px = {k: (_px(v) if len(v) else np.empty((0, 2))) for k, v in clicks.items()}
    with pytest.raises(error, match=message):
        extract_curves(_t(), px, Blank(cut))


def test_points_within_the_tolerance_are_kept_and_clipped_to_the_blade():
    c = extract_curves(_t(), {"upper": _px([[-0.3, 8.9], [30.3, 7.0]])}, Blank("edge"))
    assert c.upper.max() <= 8.6 and c.upper[0] == pytest.approx(8.6)


def test_a_point_beyond_the_horizon_is_outside():
    t = _t()
    # a photo point on the far side of T's horizon (w = G x + H y + 1 < 0) maps to a finite
    # but meaningless place: at x = 0, y = -1/H - 500 sign(H) gives w = -1 - 500 |H|
    h = t[2, 1]
    far = np.array([[0.0, -1 / h - 500 * np.sign(h)]])
    pts = np.vstack([_px([[0, 6], [30, 6]]), far])
    with pytest.raises(PointOutsideBlade, match=r"curves.upper\[2\]"):
        extract_curves(t, {"upper": pts}, Blank("edge"))


def test_a_steep_view_whose_horizon_passes_between_the_photo_origin_and_the_key_keeps_its_clicks():
    # O, P, R, Q of a strongly foreshortened blade: with h33 = 1, w is positive at the photo's
    # origin and negative on the whole blade, which is still on the near side of the horizon
    quad = np.array([[2174.47, 1212.52], [1004.04, 447.24], [957.08, 601.40], [2014.79, 1540.39]])
    t = fit_homography(quad, blade_rectangle(32.0, 9.0))
    assert t[2, 2] == pytest.approx(1.0) and (quad @ t[2, :2] + 1.0 < 0).all()
    clicks = apply_homography(np.linalg.inv(t), np.array([[0.0, 6.0], [16.0, 5.0], [32.0, 6.0]]))
    c = extract_curves(t, {"upper": clicks}, Blank("edge", length=32.0, width=9.0))
    assert c.upper[0] == pytest.approx(6.0) and c.upper[-1] == pytest.approx(6.0)
    behind = np.array([[0.0, 0.0]])  # the photo's origin is on the horizon's other side
    with pytest.raises(PointOutsideBlade, match="beyond the photo's horizon"):
        extract_curves(t, {"upper": np.vstack([clicks, behind])}, Blank("edge", length=32.0, width=9.0))
