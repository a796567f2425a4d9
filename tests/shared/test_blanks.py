"""The key blank database on SQLite and on Postgres: seeds, look-ups, additions, removals."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from pydantic import ValidationError
from sqlalchemy import inspect

from shared.blanks import add_blank, ensure_reference_image, get_blank, list_blanks, remove_blank
from shared.db import open_database
from shared.errors import Conflict, NotFound, UserError
from shared.schemas.blank import BlankSpec, Cut
from shared.seed import SEED_DIR

SEED_NAMES = [b["name"] for b in json.loads((SEED_DIR / "blanks.json").read_text())]


def _spec(**kw) -> BlankSpec:
    base = {
        "name": "TEST-1", "cut": "track", "length": 30.0, "width": 8.6, "thickness": 2.4,
        "rib_thickness": 1.2, "handle": {"length": 24.0, "width": 21.0},
    }
    return BlankSpec.model_validate({**base, **kw})


def test_seeded_blanks_and_reference_images(any_settings):
    db = open_database(any_settings)
    with db.session() as s:
        blanks = list_blanks(s)
        names = [b.name for b in blanks]
        assert sorted(names) == sorted(SEED_NAMES)
        assert sum(b.cut is Cut.track for b in blanks) >= 3
        for b in blanks:
            img = cv2.imread(str(ensure_reference_image(s, any_settings, b.name)))
            assert img is not None and img.shape[0] > 100
            assert b.reference_image == f"blanks/{b.name}.png"


def test_published_pin_tumbler_dimensions(sqlite_settings):
    db = open_database(sqlite_settings)
    with db.session() as s:
        kw1, sc1 = get_blank(s, "KW1"), get_blank(s, "SC1")
    np.testing.assert_allclose(kw1.width, 0.337 * 25.4, atol=0.01)
    np.testing.assert_allclose(sc1.width, 0.335 * 25.4, atol=0.01)
    np.testing.assert_allclose([kw1.thickness, sc1.thickness], 0.080 * 25.4, atol=0.01)
    assert kw1.bitting.macs == 4 and sc1.bitting.macs == 7
    np.testing.assert_allclose(kw1.bitting.first_cut, 0.247 * 25.4, atol=0.01)
    np.testing.assert_allclose(sc1.bitting.spacing, 0.1562 * 25.4, atol=0.01)
    np.testing.assert_allclose(kw1.bitting.depths[0], 0.329 * 25.4, atol=0.01)
    np.testing.assert_allclose(sc1.bitting.depths[-1], 0.200 * 25.4, atol=0.01)
    assert kw1.profile and "profile" in kw1.estimates


def test_migrating_twice_is_a_no_op(any_settings):
    open_database(any_settings)
    db = open_database(any_settings)
    with db.session() as s:
        assert len(list_blanks(s)) == len(SEED_NAMES)
    assert {"blanks", "printer_profiles", "alembic_version"} <= set(inspect(db.engine).get_table_names())


def test_add_and_remove_with_reference_image(any_settings, tmp_path):
    db = open_database(any_settings)
    ok, png = cv2.imencode(".png", np.full((40, 60, 3), 200, np.uint8))
    with db.session() as s:
        added = add_blank(s, any_settings, _spec(), png.tobytes())
        assert added.reference_image == "blanks/TEST-1.png"
        assert (any_settings.data_dir / "blanks" / "TEST-1.png").is_file()
        with pytest.raises(Conflict, match="already exists"):
            add_blank(s, any_settings, _spec())
    with db.session() as s:
        remove_blank(s, any_settings, "TEST-1")
    with db.session() as s, pytest.raises(NotFound, match="known blanks: DBL-A, KW1"):
        get_blank(s, "TEST-1")
    assert not (any_settings.data_dir / "blanks" / "TEST-1.png").exists()


def test_added_blank_without_image_gets_a_rendered_one(sqlite_settings):
    db = open_database(sqlite_settings)
    with db.session() as s:
        added = add_blank(s, sqlite_settings, _spec(name="NOIMG"))
    assert (sqlite_settings.data_dir / added.reference_image).is_file()


def test_corrupt_reference_image_is_refused_and_nothing_stored(sqlite_settings):
    db = open_database(sqlite_settings)
    with db.session() as s, pytest.raises(UserError, match="not a decodable"):
        add_blank(s, sqlite_settings, _spec(name="BAD"), b"not an image")
    with db.session() as s:
        assert "BAD" not in [b.name for b in list_blanks(s)]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"length": -1}, "greater than 0"),
        ({"rib_thickness": 2.4}, "rib_thickness"),
        ({"cut": "dimple"}, "cut"),
        ({"name": "bad name!"}, "name must be"),
        ({"rib_thickness": None}, "needs rib_thickness"),
        ({"division": 31.0}, "division"),
        ({"cut": "edge", "division": 10.0}, "division only applies"),
        ({"profile": [[0, 0], [9.5, 0], [9, 2]]}, "outside the blade"),
        ({"handle": {"length": 0, "width": 3}}, "greater than 0"),
        ({"colour": "red"}, "Extra inputs"),
    ],
)
def test_blank_validation(change, message):
    with pytest.raises(ValidationError, match=message):
        _spec(**change)
