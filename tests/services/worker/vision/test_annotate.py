"""improve_annotations end to end, and ``keyprint reconstruct`` with refinement and --snap-to-code."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.worker.bitting.snap import snap_to_code
from services.worker.vision.annotate import improve_annotations
from shared.errors import UserError
from shared.schemas.annotations import Annotations
from shared.schemas.blank import BlankSpec
from tests.conftest import REPO
from tests.services.worker.vision.scene import render

SEED = Path(__file__).resolve().parents[4] / "shared" / "seed" / "blanks.json"
BLANKS = {b["name"]: BlankSpec.model_validate(b) for b in json.loads(SEED.read_text())}
SIZE, PPM = (1200, 900), 13.5


def scene_annotations(blank, sc) -> Annotations:
    return Annotations(
        blank=blank.name,
        corners={k: tuple(map(float, v)) for k, v in sc.clicked_corners.items()},
        curves={k: [tuple(map(float, p)) for p in v] for k, v in sc.clicks.items()},
    )


def test_coded_key_is_refined_decoded_and_snapped():
    blank = BLANKS["SC1"]
    sc = render(blank, 11, size=SIZE, ppm=PPM)
    raw = scene_annotations(blank, sc)
    better, rep = improve_annotations(sc.image, raw, blank, snap_to_code=True)
    assert rep["bitting"]["upper"]["code"] == sc.code
    assert rep["bitting"]["upper"]["confidence"] > 0.8
    assert set(rep["corners"]) == {"O", "P", "R", "Q"}
    assert all(0 <= c["confidence"] <= 1 for c in rep["corners"].values())
    assert rep["raw_clicks"]["x"][0] == 0.0 and len(rep["raw_clicks"]["upper"]) == len(rep["raw_clicks"]["x"])
    assert isinstance(rep["needs_review"], bool)
    # the snapped curve, read back through the refined corners, is the code's exact edge
    from services.worker.reconstruct.pipeline import ReconstructOptions, plan

    p = plan(better, blank, (SIZE[0], SIZE[1]), ReconstructOptions(), {})
    np.testing.assert_allclose(p.curves.upper, snap_to_code(blank, sc.code, p.curves.x), atol=1e-6)


def test_without_refinement_the_clicks_pass_through():
    blank = BLANKS["KW1"]
    sc = render(blank, 12, size=SIZE, ppm=PPM)
    raw = scene_annotations(blank, sc)
    same, rep = improve_annotations(sc.image, raw, blank, refine=False)
    assert same == raw
    assert rep["refine"] is False and "corners" not in rep
    assert rep["bitting"]["upper"]["code"]


def test_snap_to_code_needs_a_bitting():
    blank = BLANKS["TRK-A"]
    sc = render(blank, 13, size=SIZE, ppm=PPM)
    with pytest.raises(UserError, match="no bitting"):
        improve_annotations(sc.image, scene_annotations(blank, sc), blank, snap_to_code=True)


def test_missing_corners_are_the_pipelines_user_error():
    blank = BLANKS["KW1"]
    sc = render(blank, 12, size=SIZE, ppm=PPM)
    bad = scene_annotations(blank, sc).model_copy(update={"corners": None})
    with pytest.raises(UserError):
        improve_annotations(sc.image, bad, blank)


def _run(args, env):
    return subprocess.run([sys.executable, "-m", "services.cli", "reconstruct", *map(str, args)],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=180)


@pytest.mark.slow
def test_cli_refines_by_default_and_reports_it(tmp_path, cli_env):
    blank = BLANKS["KW1"]
    sc = render(blank, 14, size=SIZE, ppm=PPM)
    photo = tmp_path / "photo.png"
    cv2.imwrite(str(photo), sc.image)
    ann = tmp_path / "ann.json"
    ann.write_text(scene_annotations(blank, sc).model_dump_json())
    bf = tmp_path / "blank.json"
    bf.write_text(blank.model_dump_json())
    env = cli_env

    r = _run([photo, ann, "-o", tmp_path / "a", "--blank-file", bf, "--snap-to-code"], env)
    assert r.returncode == 0, r.stderr
    assert "vision:" in r.stdout and "".join(map(str, sc.code)) in r.stdout
    rep = json.loads((tmp_path / "a" / "report.json").read_text())
    assert rep["vision"]["bitting"]["upper"]["code"] == sc.code and rep["vision"]["snap_to_code"]

    r = _run([photo, ann, "-o", tmp_path / "b", "--blank-file", bf, "--no-refine"], env)
    assert r.returncode == 0, r.stderr
    assert "vision" not in json.loads((tmp_path / "b" / "report.json").read_text())

    track = tmp_path / "track.json"
    track.write_text(BLANKS["TRK-A"].model_dump_json())
    r = _run([photo, ann, "-o", tmp_path / "c", "--blank-file", track, "--snap-to-code"], env)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "error" in r.stderr
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize("name,seed", [("SC1", 21), ("KW1", 22)])
def test_auto_curves_find_a_coded_edge_from_the_corners_alone(name, seed):
    blank = BLANKS[name]
    sc = render(blank, seed, size=SIZE, ppm=PPM)
    bare = Annotations(blank=blank.name, corners={k: tuple(map(float, v)) for k, v in sc.clicked_corners.items()})
    found, rep = improve_annotations(sc.image, bare, blank, auto_curves=True)
    assert rep["auto"]["upper"]["code"] == sc.code
    assert rep["bitting"]["upper"]["code"] == sc.code
    assert rep["auto"]["upper"]["confidence"] > 0.5, rep["auto"]
    from tests.services.worker.vision.scene import curve_deviation

    dev = curve_deviation(found.corners.model_dump(), np.array(found.curves.upper), blank, sc.x, sc.truth["upper"])
    assert dev < 0.15


def test_auto_curves_trace_a_track_blank_from_the_corners_alone():
    blank = BLANKS["TRK-A"]
    sc = render(blank, 23, size=SIZE, ppm=PPM)
    bare = Annotations(blank=blank.name, corners={k: tuple(map(float, v)) for k, v in sc.clicked_corners.items()})
    found, rep = improve_annotations(sc.image, bare, blank, auto_curves=True)
    assert set(rep["auto"]) == {"lower", "upper"}
    assert all(a["method"] == "trace" for a in rep["auto"].values())
    assert rep["bitting"] is None
    from tests.services.worker.vision.scene import curve_deviation

    corners = found.corners.model_dump()
    for name in ("lower", "upper"):
        dev = curve_deviation(corners, np.array(getattr(found.curves, name)), blank, sc.x, sc.truth[name])
        assert dev < 0.15, (name, dev)


def test_only_a_blank_too_narrow_to_search_is_refused():
    narrow = BLANKS["TRK-A"].model_copy(update={"width": 0.8})
    with pytest.raises(UserError, match="too narrow"):
        improve_annotations(np.zeros((90, 120, 3), np.uint8), Annotations(blank="TRK-A"), narrow, auto_curves=True)


def test_a_snap_far_from_its_trace_is_measured_in_photo_pixels():
    from services.worker.vision.annotate import TRACE_AGREE_PX, _trace_disagreement

    blank = BLANKS["TRK-A"]
    s = 20.0  # px per mm, a frontal photo
    corners = {"O": (100.0, 50.0), "P": (100.0 + s * blank.length, 50.0),
               "R": (100.0 + s * blank.length, 50.0 + s * blank.width), "Q": (100.0, 50.0 + s * blank.width)}
    x = np.linspace(0.0, blank.length, 200)
    traced = np.column_stack([x, 2.0 + 0.05 * x])
    px = np.column_stack([100.0 + s * x, 50.0 + s * traced[:, 1]])
    assert _trace_disagreement(px, traced, blank, corners) < 0.01  # the same edge
    px[120:126, 1] += 6.0  # the snap jumped 6 px away over a short stretch
    assert _trace_disagreement(px, traced, blank, corners) > TRACE_AGREE_PX


def test_a_trace_at_the_photos_own_resolution_must_agree_with_its_snap_more_closely():
    from services.worker.vision.annotate import (
        TRACE_AGREE_NATIVE_PX,
        TRACE_AGREE_PX,
        _trace_agree_px,
    )
    from services.worker.vision.trace import MAX_TRACE_PPM

    blank = BLANKS["TRK-A"]

    def frontal(s):
        return {"O": (100.0, 50.0), "P": (100.0 + s * blank.length, 50.0),
                "R": (100.0 + s * blank.length, 50.0 + s * blank.width), "Q": (100.0, 50.0 + s * blank.width)}

    assert TRACE_AGREE_NATIVE_PX < TRACE_AGREE_PX
    assert _trace_agree_px(blank, frontal(0.6 * MAX_TRACE_PPM)) == TRACE_AGREE_NATIVE_PX  # a 2 MP photo
    assert _trace_agree_px(blank, frontal(1.5 * MAX_TRACE_PPM)) == TRACE_AGREE_PX  # traced halved


def test_a_curve_is_kept_on_the_blade_and_a_big_move_back_lowers_its_confidence():
    from services.worker.vision.annotate import _keep_inside_blade, _on_blade
    from services.worker.vision.edges import apply_h, homography
    from services.worker.vision.refine import blade_frame, corners_array

    blank = BlankSpec.model_validate(next(b for b in json.loads((REPO / "shared/seed/blanks.json").read_text())
                                          if b["name"] == "DBL-A"))
    # found in mm: a trace's end carried past the tip and over the top edge
    found = np.array([[-0.4, 7.0], [0.0, 7.1], [15.0, 7.5], [blank.length, blank.width + 0.6], [blank.length + 0.3, 9.0]])
    on = _on_blade(found, blank)
    assert (on[:, 0] >= 0).all() and (on[:, 0] <= blank.length).all() and (on[:, 1] <= blank.width).all()
    assert len(on) == 3 and on[-1, 1] == blank.width
    corners = {"O": (400.0, 900.0), "P": (1500.0, 880.0), "R": (1505.0, 600.0), "Q": (395.0, 610.0)}
    H = homography(blade_frame(blank), corners_array(corners))
    snapped = apply_h(H, np.array([[0.0, 7.0], [15.0, blank.width + 0.8], [blank.length, 7.0]]))
    kept, moved = _keep_inside_blade(snapped, blank, corners)
    back = apply_h(np.linalg.inv(H), np.asarray(kept))
    assert back[:, 1].max() <= blank.width + 1e-6 and moved == pytest.approx(0.8, abs=1e-3)
    inside = apply_h(H, np.array([[0.0, 7.0], [blank.length, 7.0]]))
    assert _keep_inside_blade(inside, blank, corners) == ([tuple(map(float, p)) for p in inside], 0.0)


def test_a_found_curves_end_a_rounding_error_short_of_the_shoulder_is_kept_at_it():
    # a track's end carried on to x = 0 can land at x = -1e-16; dropping that point left the curve
    # starting 0.05 mm in, and the pipeline then carried its first y back to x = 0, above the other
    # curve there (the two crossed at the shoulder: a user error for curves nobody clicked)
    from services.worker.vision.annotate import _on_blade

    blank = BlankSpec.model_validate(json.loads((REPO / "shared/seed/blanks.json").read_text())[0])
    edge = np.array([[-1.1e-16, 4.6], [0.05, 4.7], [blank.length / 2, 9.9], [blank.length + 1e-12, 1.0],
                     [blank.length + 0.1, 1.0], [-0.1, 1.0]])
    on = _on_blade(edge, blank)
    assert on[0].tolist() == [0.0, 4.6] and on[-1, 0] == blank.length and len(on) == 4
    assert on[2, 1] == min(9.9, blank.width)
