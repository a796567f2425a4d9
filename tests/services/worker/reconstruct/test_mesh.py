import numpy as np
import pytest
import trimesh

from services.worker.reconstruct.curves import RefinedCurves, refined_grid
from services.worker.reconstruct.mesh import (
    AreaBelow,
    analytic_volume,
    key_mesh,
    mesh_summary,
    stl_bytes,
)
from services.worker.reconstruct.sections import blade_section, point_cloud
from shared.schemas.blank import BlankSpec


def wavy(blank: BlankSpec, length=None) -> RefinedCurves:
    """Curves of the blank's cut that also touch the blade's edges somewhere."""
    x = refined_grid(blank.length)
    w = blank.width
    if blank.cut.value == "track":
        lo = np.clip(0.25 * w + 0.2 * w * np.sin(x / 2.0), 0, w)
        up = np.clip(0.72 * w + 0.2 * w * np.cos(x / 1.7), 0, w)
        lo[:40] = 0.0  # the groove opens at the lower edge near the shoulder
        up[-60:] = w  # and at the upper edge near the tip
        return RefinedCurves(0.02, x, up, lo)
    up = np.clip(w - 0.5 - 2.0 * np.abs(np.sin(x / 1.5)), 0, w)
    up[:30] = w
    lo = np.clip(0.5 + 1.5 * np.abs(np.cos(x / 1.5)), 0, w) if blank.cut.value == "double_edge" else None
    return RefinedCurves(0.02, x, up, lo)


def variants(blanks):
    trk = blanks["TRK-A"]
    kw1 = blanks["KW1"]
    return {
        "track": trk,
        "track+division": blanks["TRK-B"],
        "track+division off grid": trk.model_copy(update={"division": 21.013}),
        "track+profile": trk.model_copy(update={"profile": [(0, 0.4), (0.6, 0), (8.6, 0), (8.6, 2.4), (3.0, 2.4), (2.6, 1.9), (2.2, 2.4), (0, 2.4)]}),
        "edge": kw1.model_copy(update={"profile": None}),
        "edge+profile": kw1,
        "edge+profile SC1": blanks["SC1"],
        "double_edge": blanks["DBL-A"],
        "double_edge+profile": blanks["DBL-A"].model_copy(update={"profile": [(0, 0), (8, 0), (8, 2), (5, 2), (4.5, 1.4), (4, 2), (0, 2)]}),
    }


CASES = ["track", "track+division", "track+division off grid", "track+profile", "edge",
         "edge+profile", "edge+profile SC1", "double_edge", "double_edge+profile"]


@pytest.mark.parametrize("case", CASES)
def test_mesh_is_watertight_with_the_analytic_volume(blanks, case):
    blank = variants(blanks)[case]
    c = wavy(blank)
    mesh = key_mesh(blank, c)
    info = mesh_summary(mesh)
    assert info["watertight"] and info["winding_consistent"]
    tm = mesh.trimesh()
    assert tm.is_volume  # closed, consistently wound, outward normals
    stored = trimesh.load(trimesh.util.wrap_as_stream(stl_bytes(mesh)), file_type="stl")
    assert stored.is_watertight and stored.is_winding_consistent  # the float32 file, as a slicer reads it
    volume = analytic_volume(blank, c.x, c.upper, c.lower)
    np.testing.assert_allclose(info["volume_mm3"], volume, rtol=1e-5)
    np.testing.assert_allclose(tm.bounds[0], [-blank.handle.length, (blank.width - blank.handle.width) / 2, 0], atol=1e-9)
    assert tm.bounds[1][0] == pytest.approx(blank.length)


def test_analytic_volume_of_a_plain_track_matches_the_closed_form(blanks):
    """Without profile a part-1 section is w t - (upper - lower)(t - t_r): linear in the curves,
    so the trapezoid rule over the grid is exact."""
    b = blanks["TRK-B"]
    c = wavy(b)
    d = b.division
    t, tr, w = b.thickness, b.rib_thickness, b.width
    part1 = c.x <= d
    a1 = w * t - (c.upper - c.lower) * (t - tr)
    a2 = w * t - (c.upper - c.lower) * t
    x1, x2 = c.x[part1], c.x[c.x >= d]
    blade = np.trapezoid(a1[part1], x1) + np.trapezoid(a2[c.x >= d], x2)
    handle = b.handle.length * b.handle.width * t
    np.testing.assert_allclose(analytic_volume(b, c.x, c.upper, c.lower), blade + handle, rtol=1e-12)


def test_area_below_is_exact_for_a_polygon():
    import shapely

    poly = blade_section(BlankSpec.model_validate(dict(
        name="P", cut="edge", length=10, width=8, thickness=2, handle={"length": 1, "width": 1},
        profile=[(0, 0.6), (0.5, 0), (2, 0), (2.3, 0.6), (3.1, 0.6), (3.4, 0), (8, 0), (8, 2), (0.5, 2), (0, 1.5)],
    )))
    f = AreaBelow(poly)
    cs = np.linspace(-1, 9, 37)
    expected = [shapely.clip_by_rect(poly, -5, -5, c, 5).area for c in cs]
    np.testing.assert_allclose(f(cs), expected, atol=1e-12)


@pytest.mark.parametrize("case", ["track+division off grid", "edge+profile", "double_edge+profile", "track+profile"])
def test_every_cloud_point_lies_on_the_mesh(blanks, case):
    blank = variants(blanks)[case].model_copy(update={"length": 4.0, "division": None})
    if case.startswith("track+division"):
        blank = blank.model_copy(update={"division": 2.013})
    c = wavy(blank)
    pts = point_cloud(blank, c, spacing=0.1, handle_pitch=1.0).astype(float)
    tm = key_mesh(blank, c).trimesh()
    rng = np.random.default_rng(0)
    sample = pts[rng.choice(len(pts), size=min(len(pts), 4000), replace=False)]
    _, dist, _ = trimesh.proximity.closest_point(tm, sample)
    assert dist.max() < 0.01


def test_stl_is_binary_mm_and_the_same_solid(tmp_path, blanks):
    b = blanks["TRK-A"]
    mesh = key_mesh(b, wavy(b))
    data = stl_bytes(mesh)
    assert len(data) == 84 + 50 * len(mesh.faces)
    (tmp_path / "k.stl").write_bytes(data)
    back = trimesh.load(tmp_path / "k.stl")
    assert back.is_watertight
    np.testing.assert_allclose(back.volume, mesh.trimesh().volume, rtol=1e-5)


def test_summary_agrees_with_trimesh_and_notices_a_hole(blanks):
    from services.worker.reconstruct.mesh import KeyMesh

    b = blanks["TRK-B"]
    mesh = key_mesh(b, wavy(b))
    info, tm = mesh_summary(mesh), mesh.trimesh()
    assert info["watertight"] == tm.is_watertight is True
    np.testing.assert_allclose(info["volume_mm3"], tm.volume, rtol=1e-12)
    np.testing.assert_allclose(info["bounds"], tm.bounds, atol=1e-6)
    holed = KeyMesh(mesh.vertices, mesh.faces[1:])
    assert mesh_summary(holed)["watertight"] is False
    flipped = mesh.faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert mesh_summary(KeyMesh(mesh.vertices, flipped))["winding_consistent"] is False


def test_straight_runs_between_clicks_collapse_but_every_section_stays_on_the_mesh(blanks):
    from services.worker.reconstruct.curves import refine
    from services.worker.reconstruct.mesh import polyline_corners

    b = blanks["TRK-B"].model_copy(update={"length": 6.0, "division": 4.0})
    x = refined_grid(b.length)
    clicks = np.array([0.0, 1.3, 2.2, 3.1, 4.6, 6.0])
    lo = refine(clicks, np.array([1.0, 2.5, 1.5, 2.0, 1.2, 1.8]), x)
    up = refine(clicks, np.array([6.0, 7.5, 6.5, 9.0, 6.2, 7.0]), x)
    up = np.clip(up, 0, b.width)
    keep = polyline_corners(x, lo)
    np.testing.assert_allclose(x[keep], clicks, atol=1e-12)  # only the clicked bends remain
    c = RefinedCurves(0.02, x, up, lo)
    mesh = key_mesh(b, c)
    info = mesh_summary(mesh)
    assert info["watertight"] and info["triangles"] < 600
    np.testing.assert_allclose(info["volume_mm3"], analytic_volume(b, x, up, lo), rtol=1e-9)
    pts = point_cloud(b, c, spacing=0.1, handle_pitch=1.0).astype(float)
    sample = pts[np.random.default_rng(1).choice(len(pts), 4000, replace=False)]
    _, dist, _ = trimesh.proximity.closest_point(mesh.trimesh(), sample)
    assert dist.max() < 0.01
