import numpy as np
import pytest
import shapely
import trimesh

from services.worker.reconstruct.curves import RefinedCurves, refined_grid
from services.worker.reconstruct.sections import (
    blade_points,
    blade_section,
    handle_points,
    ply_bytes,
    point_cloud,
    section_regions,
)
from shared.schemas.blank import BlankSpec


def track_blank(**kw) -> BlankSpec:
    base = dict(name="T", cut="track", length=4.0, width=8.0, thickness=2.0, rib_thickness=0.8,
                handle={"length": 3.0, "width": 12.0})
    base.update(kw)
    return BlankSpec.model_validate(base)


def straight(blank, lower, upper, step=0.02):
    x = refined_grid(blank.length, step)
    lo = None if lower is None else np.full_like(x, lower)
    up = None if upper is None else np.full_like(x, upper)
    return RefinedCurves(step, x, up, lo)


def on_segment(pts, a, b, tol=1e-5):
    """Mask of points (n, 2) on the segment a-b in (y, z)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    s = np.clip(((pts - a) @ d) / max(d @ d, 1e-300), 0, 1)
    return np.linalg.norm(pts - (a + s[:, None] * d), axis=1) < tol


def test_track_part1_sections_lie_on_edges_A_to_H():
    b = track_blank()
    w, t, tr, lo, up = 8.0, 2.0, 0.8, 2.5, 5.5
    pts = blade_points(b, straight(b, lo, up), spacing=0.05).astype(float)
    blade = pts[:, 1:]
    edges = {  # eq (10a)-(10h)
        "A": ((0, 0), (0, t)), "B": ((0, t), (lo, t)), "C": ((lo, t), (lo, tr)),
        "D": ((lo, tr), (up, tr)), "E": ((up, tr), (up, t)), "F": ((up, t), (w, t)),
        "G": ((w, t), (w, 0)), "H": ((w, 0), (0, 0)),
    }
    masks = {k: on_segment(blade, *v, tol=2e-6) for k, v in edges.items()}
    assert np.logical_or.reduce(list(masks.values())).all()  # every point on some edge
    sec = blade[np.isclose(pts[:, 0], 1.0)]  # one section
    for name, (a, bb) in edges.items():
        on = sec[on_segment(sec, a, bb, tol=2e-6)]
        length = np.hypot(*np.subtract(bb, a))
        assert len(on) >= length / 0.05, name  # sampled at intervals <= spacing
        for corner in (a, bb):
            assert np.min(np.linalg.norm(on - corner, axis=1)) < 1e-5, (name, corner)


def test_track_part2_sections_are_two_rectangles_through_the_thickness():
    b = track_blank(division=2.0)
    lo, up = 2.5, 5.5
    pts = blade_points(b, straight(b, lo, up), spacing=0.05).astype(float)
    sec = pts[np.isclose(pts[:, 0], 3.0)][:, 1:]
    assert not np.any((sec[:, 0] > lo + 1e-6) & (sec[:, 0] < up - 1e-6))  # the rib is gone
    assert on_segment(sec, (lo, 0), (lo, 2.0)).sum() >= 40  # edge I, whole thickness
    assert on_segment(sec, (up, 0), (up, 2.0)).sum() >= 40  # edge K
    before = pts[np.isclose(pts[:, 0], 1.0)][:, 1:]
    assert on_segment(before, (lo, 0.8), (up, 0.8)).sum() >= 60  # part 1 still has the rib


def test_division_between_grid_points_gets_its_own_sections():
    b = track_blank(division=2.011)
    pts = blade_points(b, straight(b, 2.5, 5.5))
    at = pts[np.isclose(pts[:, 0], 2.011, atol=1e-6)][:, 1:].astype(float)
    assert on_segment(at, (2.5, 0.8), (5.5, 0.8)).any()  # part 1's rib top
    assert on_segment(at, (2.5, 0.0), (2.5, 0.8)).any()  # part 2's wall below it


def test_curves_at_the_edges_open_the_section_without_phantom_edges():
    b = track_blank()
    pts = blade_points(b, straight(b, 0.0, 8.0)).astype(float)
    sec = pts[np.isclose(pts[:, 0], 1.0)][:, 1:]
    # the groove spans the whole width: only the rib remains, a 8 x 0.8 rectangle
    np.testing.assert_allclose([sec[:, 0].min(), sec[:, 0].max(), sec[:, 1].max()], [0, 8, 0.8], atol=1e-6)


@pytest.mark.parametrize("cut, lower, upper, box", [
    ("edge", None, 6.0, (0, 6.0)),
    ("double_edge", 1.5, 6.0, (1.5, 6.0)),
])
def test_edge_sections_are_the_material_between_the_curves(cut, lower, upper, box):
    b = BlankSpec.model_validate(dict(name="E", cut=cut, length=3.0, width=8.0, thickness=2.0,
                                      handle={"length": 3.0, "width": 12.0}))
    pts = blade_points(b, straight(b, lower, upper)).astype(float)
    sec = pts[np.isclose(pts[:, 0], 1.5)][:, 1:]
    np.testing.assert_allclose([sec[:, 0].min(), sec[:, 0].max()], box, atol=1e-6)
    np.testing.assert_allclose([sec[:, 1].min(), sec[:, 1].max()], (0, 2.0), atol=1e-6)


def test_profile_sections_follow_profile_and_cut(blanks):
    kw1 = blanks["KW1"]
    curves = straight(kw1, None, 6.0)
    prof = blade_section(kw1)
    regions, xs = section_regions(kw1, curves.x, curves.upper, None)
    expected = shapely.intersection(prof, shapely.box(-1, -1, 6.0, 5))
    assert shapely.equals_exact(shapely.normalize(regions[10]), shapely.normalize(expected), 1e-9)
    pts = blade_points(kw1, curves).astype(float)
    sec = pts[np.isclose(pts[:, 0], curves.x[10])][:, 1:]
    d = shapely.distance(expected.boundary, shapely.points(sec))
    assert d.max() < 1e-5
    assert sec[:, 0].max() == pytest.approx(6.0, abs=1e-5)


def test_cloud_is_blade_then_handle():
    b = track_blank()
    c = straight(b, 2.5, 5.5)
    pts = point_cloud(b, c, 0.05, 0.5)
    assert len(pts) == len(blade_points(b, c, 0.05)) + len(handle_points(b, 0.05, 0.5))
    assert pts.dtype == np.float32 and pts[:, 0].min() == -3.0 and pts[:, 0].max() == 4.0


def test_handle_is_a_cuboid_of_sections():
    b = track_blank()
    h = handle_points(b, 0.1, 0.5)
    np.testing.assert_allclose(h.min(axis=0), [-3.0, -2.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(h.max(axis=0), [0.0, 10.0, 2.0], atol=1e-6)
    assert len(np.unique(h[:, 0])) == 7


def test_ply_is_binary_and_readable(tmp_path):
    pts = np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32)
    data = ply_bytes(pts)
    assert b"format binary_little_endian 1.0" in data[:200]
    (tmp_path / "p.ply").write_bytes(data)
    cloud = trimesh.load(tmp_path / "p.ply")
    np.testing.assert_array_equal(np.asarray(cloud.vertices, np.float32), pts)


def test_a_self_intersecting_profile_is_refused():
    from services.worker.reconstruct.sections import InvalidProfile

    bow_tie = track_blank(profile=[(0, 0), (8, 2), (8, 0), (0, 2)])
    with pytest.raises(InvalidProfile, match="the profile is not a simple polygon \\(Self-intersection"):
        blade_section(bow_tie)
