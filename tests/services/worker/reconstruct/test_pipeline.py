import json

import cv2
import numpy as np
import pytest
import trimesh

from services.worker.reconstruct import pipeline
from services.worker.reconstruct.homography import apply_homography
from services.worker.reconstruct.pipeline import (
    OUTPUT_FILES,
    ReconstructOptions,
    reconstruct,
    reconstruct_to_dir,
)
from shared.errors import UserError
from tests.services.worker.reconstruct.drawn import draw_photo


def jpeg(image) -> bytes:
    return cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()


@pytest.mark.parametrize("name", ["TRK-A", "TRK-B", "KW1", "DBL-A"])
def test_reconstruct_recovers_the_drawn_curves(blanks, name):
    blank = blanks[name]
    d = draw_photo(blank, seed=3)
    rec = reconstruct(d.image, d.annotations, blank)
    x = rec.curves.x
    for curve in blank.cut.curves:
        clicked = np.asarray(getattr(d.annotations.curves, curve))
        mm = apply_homography(np.linalg.inv(d.blade_to_photo), clicked)
        mm = mm[np.argsort(mm[:, 0])]  # the clicks come shuffled
        # exact clicks: the chain photo → mm → grid is the linear interpolation of the truth
        expect = np.clip(np.interp(x, mm[:, 0], mm[:, 1]), 0, blank.width)
        np.testing.assert_allclose(getattr(rec.curves, curve), expect, atol=1e-6)
        # and, 60 clicks over the blade, within 0.1 mm of the drawn curve itself
        assert np.abs(getattr(rec.curves, curve) - d.truth[curve](x)).max() < 0.1
    assert rec.mesh_info["watertight"]
    np.testing.assert_allclose(rec.mesh_info["volume_mm3"], rec.analytic_volume_mm3, rtol=1e-6)
    assert rec.warnings == []
    assert set(rec.timings) >= {"homography", "curves", "rectify", "sections", "mesh", "volume", "overlay"}


def test_rectified_image_shows_the_blade_to_scale(blanks):
    blank = blanks["KW1"]
    d = draw_photo(blank)
    rec = reconstruct(d.image, d.annotations, blank, ReconstructOptions(px_per_mm=10.0))
    img = rec.rectified
    k, m = 10.0, 2.0
    assert img.shape[:2] == (int(np.ceil((blank.width + 2 * m) * k)), int(np.ceil((blank.length + 2 * m) * k)))
    row_lower_edge = int((blank.width + m) * k - 0.5)
    blade_row = img[row_lower_edge - 5, int(m * k) + 5: int((m + blank.length) * k) - 5]
    assert blade_row.mean() > 170  # the bright blade just above its lower edge
    assert img[row_lower_edge + 8, 100].mean() < 130  # background below it


def test_outputs_are_written_and_consistent(tmp_path, blanks):
    blank = blanks["TRK-B"]
    d = draw_photo(blank)
    out = tmp_path / "out"
    report = reconstruct_to_dir(jpeg(d.image), d.annotations, blank, out)
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk == json.loads(json.dumps(report))
    assert report["blank"]["name"] == "TRK-B" and report["px_per_mm"] > 0
    assert report["mesh"]["watertight"] is True
    np.testing.assert_allclose(report["mesh"]["volume_mm3"], report["mesh"]["analytic_volume_mm3"], rtol=1e-6)
    assert {"decode", "homography", "curves", "rectify", "sections", "mesh", "overlay", "total"} <= set(report["timings_s"])
    curves = json.loads((out / "curves.json").read_text())
    assert curves["s"] == 0.02 and set(curves) == {"s", "x", "upper", "lower"}
    assert curves["x"][0] == 0 and curves["x"][-1] == blank.length
    stl = trimesh.load(out / "key.stl")
    assert stl.is_watertight
    np.testing.assert_allclose(stl.volume, report["mesh"]["volume_mm3"], rtol=1e-5)
    np.testing.assert_allclose(stl.bounds, report["mesh"]["bounds"], atol=1e-5)
    cloud = trimesh.load(out / "points.ply")
    assert len(cloud.vertices) == report["point_cloud"]["points"]
    for png in ("rectified.png", "overlay.png"):
        img = cv2.imread(str(out / png))
        assert img is not None and img.ndim == 3
    assert cv2.imread(str(out / "rectified.png")).shape[1::-1] == tuple(report["rectified"]["size"])


def test_edge_curves_json_leaves_out_the_unused_curve_and_warns(tmp_path, blanks):
    blank = blanks["KW1"]
    d = draw_photo(blank)
    ann = d.annotations.model_copy(update={"curves": d.annotations.curves.model_copy(
        update={"lower": [[10.0, 10.0], [20.0, 20.0]]})})
    report = reconstruct_to_dir(jpeg(d.image), ann, blank, tmp_path)
    assert "lower" not in json.loads((tmp_path / "curves.json").read_text())
    assert any("curves.lower ignored" in w for w in report["warnings"])


def test_a_photo_path_works_and_mirrored_labels_warn(tmp_path, blanks):
    blank = blanks["TRK-A"]
    d = draw_photo(blank)
    (tmp_path / "p.png").write_bytes(cv2.imencode(".png", d.image)[1].tobytes())
    c = d.annotations.corners
    swapped = d.annotations.model_copy(update={"corners": c.model_copy(update={"O": c.Q, "Q": c.O, "P": c.R, "R": c.P})})
    # the mirrored frame flips every curve: the track's lower curve becomes the upper one
    cv = d.annotations.curves
    swapped = swapped.model_copy(update={"curves": cv.model_copy(update={"upper": cv.lower, "lower": cv.upper})})
    report = reconstruct_to_dir(tmp_path / "p.png", swapped, blank, tmp_path / "out")
    assert any("mirror image" in w for w in report["warnings"])


def existing(outdir):
    return sorted(p.name for p in outdir.iterdir()) if outdir.exists() else []


def test_failure_while_writing_leaves_no_file_of_the_run(tmp_path, blanks, monkeypatch):
    blank = blanks["KW1"]
    d = draw_photo(blank)
    out = tmp_path / "out"
    out.mkdir()
    (out / "key.stl").write_bytes(b"an earlier run")

    def broken_report(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(pipeline, "build_report", broken_report)
    with pytest.raises(RuntimeError, match="disk full"):
        reconstruct_to_dir(jpeg(d.image), d.annotations, blank, out)
    assert existing(out) == ["key.stl"]  # no staging dir, no new file
    assert (out / "key.stl").read_bytes() == b"an earlier run"


def test_failure_in_the_pixel_thread_leaves_nothing(tmp_path, blanks, monkeypatch):
    blank = blanks["KW1"]
    d = draw_photo(blank)

    def broken_png(*a, **k):
        raise RuntimeError("encoder crashed")

    monkeypatch.setattr(pipeline, "_png", broken_png)
    with pytest.raises(RuntimeError, match="encoder crashed"):
        reconstruct_to_dir(jpeg(d.image), d.annotations, blank, tmp_path / "out")
    assert existing(tmp_path / "out") == []


def test_bad_input_fails_before_anything_is_created(tmp_path, blanks):
    blank = blanks["TRK-A"]
    d = draw_photo(blank)
    bad = d.annotations.model_copy(update={"curves": d.annotations.curves.model_copy(update={"lower": [[1.0, 2.0]]})})
    with pytest.raises(UserError, match="curves.lower has 1 point"):
        reconstruct_to_dir(jpeg(d.image), bad, blank, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    data = jpeg(d.image)
    with pytest.raises(UserError, match="corrupt or truncated"):
        reconstruct_to_dir(data[: len(data) // 2], d.annotations, blank, tmp_path / "out")
    assert existing(tmp_path / "out") == []


def test_options_are_validated():
    with pytest.raises(UserError, match="step_mm must lie in"):
        ReconstructOptions(step_mm=0)
    with pytest.raises(UserError, match="px_per_mm must be a positive number"):
        ReconstructOptions(px_per_mm=-1)


def test_too_fine_a_cloud_is_refused_before_it_is_built(blanks):
    blank = blanks["TRK-A"]
    d = draw_photo(blank)
    with pytest.raises(UserError, match="would have about \\d+ million points"):
        reconstruct(d.image, d.annotations, blank, ReconstructOptions(step_mm=0.001, point_spacing_mm=0.005))


def test_exif_orientation_is_reported(tmp_path, blanks):
    import io

    from PIL import Image

    blank = blanks["KW1"]
    d = draw_photo(blank)
    exif = Image.Exif()
    exif[0x0112] = 8
    buf = io.BytesIO()
    Image.fromarray(d.image[:, :, ::-1]).save(buf, "JPEG", exif=exif, quality=95)
    report = reconstruct_to_dir(buf.getvalue(), d.annotations, blank, tmp_path)
    assert report["photo"]["exif_orientation"] == 8
    assert any("EXIF orientation is 8" in w for w in report["warnings"])
    assert report["mesh"]["watertight"]  # the stored pixels were used, unrotated


def test_a_callers_block_is_written_with_the_report(tmp_path, blanks):
    blank = blanks["KW1"]
    d = draw_photo(blank)
    report = reconstruct_to_dir(jpeg(d.image), d.annotations, blank, tmp_path, report_extra={"vision": {"refine": True}})
    assert report["vision"] == {"refine": True}
    assert json.loads((tmp_path / "report.json").read_text())["vision"] == {"refine": True}


def test_one_thread_writes_the_same_files_as_two(tmp_path, blanks):
    """A Celery worker runs the stages in sequence (threads=1); the outputs must not change."""
    blank = blanks["TRK-B"]
    photo = jpeg(draw_photo(blank).image)
    annotations = draw_photo(blank).annotations
    reconstruct_to_dir(photo, annotations, blank, tmp_path / "two", ReconstructOptions(threads=2))
    reconstruct_to_dir(photo, annotations, blank, tmp_path / "one", ReconstructOptions(threads=1))
    for name in OUTPUT_FILES:
        if name != "report.json":  # timings differ
            assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes(), name


def test_one_thread_still_leaves_nothing_on_a_pixel_failure(tmp_path, blanks, monkeypatch):
    blank = blanks["KW1"]
    d = draw_photo(blank)
    monkeypatch.setattr(pipeline, "_png", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("encoder crashed")))
    with pytest.raises(RuntimeError, match="encoder crashed"):
        reconstruct_to_dir(jpeg(d.image), d.annotations, blank, tmp_path / "out", ReconstructOptions(threads=1))
    assert existing(tmp_path / "out") == []


def test_a_photo_decoded_by_the_caller_is_not_decoded_again_and_gives_the_same_files(tmp_path, blanks, monkeypatch):
    from services.worker.reconstruct import photo as photo_mod

    blank = blanks["KW1"]
    d = draw_photo(blank)
    data = jpeg(d.image)
    reconstruct_to_dir(data, d.annotations, blank, tmp_path / "own")
    image = photo_mod.load_photo(data)
    monkeypatch.setattr(pipeline, "decode_photo", lambda *a: pytest.fail("decoded twice"))
    reconstruct_to_dir(data, d.annotations, blank, tmp_path / "given", image=image)
    for name in OUTPUT_FILES:
        if name != "report.json":  # timings differ
            assert (tmp_path / "own" / name).read_bytes() == (tmp_path / "given" / name).read_bytes(), name
    with pytest.raises(ValueError, match="is not the photo's"):
        reconstruct_to_dir(data, d.annotations, blank, tmp_path / "wrong", image=image[:-1])
    assert not (tmp_path / "wrong").exists()
