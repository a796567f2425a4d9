"""Layer heights, sections, and the paths of one layer."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import trimesh
from shapely.geometry import MultiPolygon, Polygon, box

from services.worker.slicer.layers import plan_layers, sections
from services.worker.slicer.toolpaths import (
    FillSettings,
    Kind,
    plan_island,
    plan_layer,
    scan_segments,
)

W = 0.45


@pytest.mark.parametrize(
    "height, layers, top",
    [(2.4, 23, 2.4), (2.2, 21, 2.2), (2.44, 23, 2.4), (0.2, 1, 0.2), (0.05, 1, 0.2), (1.0, 9, 1.0)],
)
def test_first_layer_then_even_layers_to_the_nearest_layer_of_the_top(height, layers, top):
    plan = plan_layers(height, 0.1, 0.2)
    assert len(plan) == layers
    assert plan.h[0] == 0.2 and np.all(plan.h[1:] == 0.1)
    assert plan.z[-1] == pytest.approx(top)
    np.testing.assert_allclose(plan.mid[0], 0.1)


def test_sections_match_trimesh_and_keep_holes(track_mesh):
    mesh = track_mesh.copy()
    mesh.apply_translation(-mesh.bounds[0])
    heights = np.array([0.1, 1.0, 1.25, 2.35])
    ours = sections(mesh, heights)
    ref = mesh.section_multiplane([0, 0, 0], [0, 0, 1], heights)
    for sec, r in zip(ours, ref, strict=True):
        want = shapely.union_all(r.polygons_full)
        assert sec.area == pytest.approx(want.area, abs=0.1)
        assert shapely.hausdorff_distance(sec, want) < 0.01  # simplified by 5 µm at most
    assert len(ours[0].geoms[0].interiors) == 1  # the handle's ring hole
    assert ours[3].area < ours[0].area - 20  # the groove removes material above half depth


def test_sections_outside_the_part_are_empty():
    cube = trimesh.creation.box([10, 10, 2])
    cube.apply_translation([5, 5, 1])
    assert all(s.is_empty for s in sections(cube, np.array([-1.0, 2.5])))


def test_scanlines_are_one_width_apart_and_fill_the_region_exactly():
    square = box(0, 0, 9, 9)
    segs = scan_segments(square, 0.0, W)
    assert len(segs) == 20  # 9 / 0.45
    ys = np.sort(segs[:, 0, 1])
    np.testing.assert_allclose(np.diff(ys), W)
    length = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1).sum()
    assert length * W == pytest.approx(81.0)


def test_scanlines_at_45_degrees_skip_holes():
    ring = box(0, 0, 10, 10).difference(box(3, 3, 7, 7))
    segs = scan_segments(ring, 45.0, W)
    mids = shapely.points((segs[:, 0] + segs[:, 1]) / 2)
    assert not np.any(shapely.within(mids, box(3.01, 3.01, 6.99, 6.99)))
    d = segs[:, 1] - segs[:, 0]
    np.testing.assert_allclose(np.abs(d[:, 0]), np.abs(d[:, 1]), atol=1e-9)
    length = np.linalg.norm(d, axis=1).sum()
    assert length * W == pytest.approx(ring.area, rel=0.02)


def test_two_perimeters_then_infill_inside_them():
    plan = plan_island(box(0, 0, 20, 10), W, 2)
    assert sorted({k for k, _ in plan.loops}) == [0, 1]
    outer = Polygon([(x, y) for x, y in next(r for k, r in plan.loops if k == 0)])
    assert outer.area == pytest.approx((20 - W) * (10 - W), rel=1e-6)
    assert plan.inner.area == pytest.approx((20 - 4 * W) * (10 - 4 * W), rel=1e-6)
    assert plan.gaps == []


def test_a_wall_too_thin_for_two_perimeters_is_gap_filled_to_its_area():
    wall = box(0, 0, 30, 1.2)  # 2 perimeters take 0.9 mm, 0.3 mm is left in the middle
    plan = plan_island(wall, W, 2)
    assert plan.gaps, "the gap between the perimeters must be filled"
    assert plan.inner.is_empty
    loops_len = sum(np.linalg.norm(np.diff(r, axis=0), axis=1).sum() for _, r in plan.loops)
    gap_area = sum(np.linalg.norm(s[:, 1] - s[:, 0], axis=1).sum() * gw for s, gw in plan.gaps)
    assert loops_len * W + gap_area == pytest.approx(wall.area, rel=0.03)


@pytest.mark.parametrize("angle", [45.0, 135.0])
def test_a_layer_is_perimeters_inside_out_then_infill_in_its_direction(angle):
    sec = MultiPolygon([box(0, 0, 20, 10), box(30, 0, 40, 10)])
    paths, _ = plan_layer(sec, FillSettings(W, 2, 1.0, angle), None, np.zeros(2))
    kinds = [p.kind for p in paths]
    first_island = kinds[: kinds.index(Kind.solid_infill)]
    assert first_island == [Kind.perimeter, Kind.external_perimeter]
    infill = [p for p in paths if p.kind is Kind.solid_infill]
    d = np.array([p.points[1] - p.points[0] for p in infill])
    got = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 180
    np.testing.assert_allclose(got, angle % 180, atol=1e-6)
    area = sum(np.linalg.norm(np.diff(p.points, axis=0), axis=1).sum() * p.width for p in paths)
    assert area == pytest.approx(sec.area, rel=0.01)
