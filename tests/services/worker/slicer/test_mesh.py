"""Loading, validating, orienting and placing the part."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from services.worker.slicer.mesh import (
    largest_face_normal,
    load_stl_bytes,
    orient_mesh,
    place_on_bed,
    validate_mesh,
)
from shared.errors import UserError


def _stl(mesh: trimesh.Trimesh, ascii: bool = False) -> bytes:
    return trimesh.exchange.stl.export_stl_ascii(mesh).encode() if ascii else trimesh.exchange.stl.export_stl(mesh)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_key_in_any_pose_lies_flat_on_its_largest_face(track_mesh, seed):
    rot = trimesh.transformations.random_rotation_matrix(np.random.default_rng(seed).random(3))
    posed = track_mesh.copy()
    posed.apply_transform(rot)
    flat = orient_mesh(posed)
    lo, hi = flat.bounds
    np.testing.assert_allclose(lo, 0.0, atol=1e-6)
    np.testing.assert_allclose(hi, [54.0, 21.0, 2.4], atol=1e-3)  # long axis on X, thickness on Z
    np.testing.assert_allclose(largest_face_normal(flat), [0, 0, -1], atol=1e-6)


def test_largest_face_groups_coplanar_faces_not_single_triangles():
    # a slab 40 x 30 x 5 with a tall thin fin: the fin's side has the largest triangles,
    # but the slab's bottom (many triangles of one plane) has the largest area
    slab = trimesh.creation.box([40, 30, 5])
    fin = trimesh.creation.box([2, 28, 25])
    fin.apply_translation([0, 0, 15])
    part = trimesh.boolean.union([slab, fin], engine="manifold")
    np.testing.assert_allclose(np.abs(largest_face_normal(part)), [0, 0, 1], atol=1e-6)


def test_placement_centres_the_part_or_puts_it_where_asked(track_mesh):
    flat = orient_mesh(track_mesh)
    placed = place_on_bed(flat, (300, 300), 400)
    np.testing.assert_allclose(placed.bounds.mean(axis=0)[:2], [150, 150], atol=1e-6)
    at = place_on_bed(flat, (300, 300), 400, position=(60, 40))
    np.testing.assert_allclose(at.bounds.mean(axis=0)[:2], [60, 40], atol=1e-6)
    assert at.bounds[0, 2] == pytest.approx(0.0)


@pytest.mark.parametrize(
    "bed, position, message",
    [((40, 40), None, "does not fit the build volume"), ((300, 300), (10, 10), "leaves the 300 x 300 mm bed")],
)
def test_a_part_larger_than_the_bed_or_off_it_is_refused(track_mesh, bed, position, message):
    with pytest.raises(UserError, match=message):
        place_on_bed(orient_mesh(track_mesh), bed, 400, position)


@pytest.mark.parametrize(
    "data, message",
    [
        (b"", "empty"),
        (b"hello, I am not a mesh\n" * 10, "not an STL"),
        (b"\0" * 84, "no triangles"),
        (b"\0" * 80 + (5).to_bytes(4, "little") + b"\0" * 100, "size does not match"),
        (b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nendsolid\n", "STL"),
    ],
)
def test_bad_files_are_refused_with_a_message_naming_the_problem(data, message):
    with pytest.raises(UserError, match=message):
        load_stl_bytes(data, "key.stl")


@pytest.mark.parametrize("ascii", [False, True])
def test_binary_and_ascii_stl_load_the_same_solid(track_mesh, ascii):
    loaded = load_stl_bytes(_stl(track_mesh, ascii))
    assert loaded.warnings == ()
    assert loaded.mesh.volume == pytest.approx(track_mesh.volume, rel=1e-5)


def test_a_mesh_with_a_missing_triangle_is_repaired_with_a_warning():
    box = trimesh.creation.box([20, 10, 3])
    holed = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)
    assert not holed.is_watertight
    mesh, warnings = validate_mesh(holed, "key.stl")
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(600.0)
    assert any("repaired" in w for w in warnings)


def test_a_mesh_that_stays_open_is_refused():
    box = trimesh.creation.box([20, 10, 3])
    open_box = trimesh.Trimesh(box.vertices, box.faces[:6], process=False)  # half the box
    with pytest.raises(UserError, match="not watertight"):
        validate_mesh(open_box, "key.stl")


def test_an_inside_out_mesh_is_flipped():
    box = trimesh.creation.box([20, 10, 3])
    inverted = trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False)
    mesh, warnings = validate_mesh(inverted)
    assert mesh.volume == pytest.approx(600.0)
    assert warnings


def test_a_closed_mesh_with_a_non_manifold_edge_is_sliced_as_is():
    # two boxes sharing only an edge: four faces meet there, yet every edge has its reverse
    a = trimesh.creation.box([10, 10, 3])
    b = trimesh.creation.box([10, 10, 3])
    b.apply_translation([10, 10, 0])
    both = trimesh.util.concatenate([a, b])
    both.merge_vertices()
    assert not both.is_watertight
    mesh, warnings = validate_mesh(both, "key.stl")
    assert mesh.volume == pytest.approx(600.0)
    assert any("non-manifold" in w for w in warnings)


def test_faces_with_a_repeated_vertex_are_dropped_silently():
    box = trimesh.creation.box([20, 10, 3])
    faces = np.vstack([box.faces, [[0, 0, 1]]])
    mesh, warnings = validate_mesh(trimesh.Trimesh(box.vertices, faces, process=False))
    assert len(mesh.faces) == 12 and mesh.is_watertight and warnings == ()
