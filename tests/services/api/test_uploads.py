"""Bad uploads answer 4xx JSON naming the problem, and leave no job row and no file behind."""

from __future__ import annotations

import io
import json

import httpx
import pytest
from PIL import Image

from services.api.app import create_app
from shared.db.models import Job
from tests.services.api.conftest import make_api, submit, table_count


def assert_nothing_left(api) -> None:  # noqa: ANN001
    assert table_count(api, Job) == 0
    jobs = api.settings.data_dir / "jobs"
    assert not jobs.exists() or not any(jobs.iterdir())


def png(width: int, height: int) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (width, height), (90, 90, 90)).save(buf, format="PNG")
    return buf.getvalue()


@pytest.mark.parametrize(
    ("photo", "status", "words"),
    [
        (b"%PDF-1.4 definitely not a photo", 415, "not a readable image"),
        (b"", 422, "empty"),
        (b"\xff\xd8\xff\xe0" + b"\x00" * 200, 415, "photo"),  # a JPEG header and nothing after
    ],
)
def test_not_an_image(sqlite_api, synthetic, photo, status, words):
    r = submit(sqlite_api, synthetic, photo=photo)
    assert r.status_code == status, r.text
    assert words in r.json()["detail"]
    assert_nothing_left(sqlite_api)


@pytest.mark.parametrize(
    ("annotations", "status", "words"),
    [
        ("{not json", 422, "malformed JSON at line 1"),
        ('["a list"]', 422, "expected a JSON object"),
        ({"blank": "NOPE-9"}, 404, "unknown blank 'NOPE-9'"),
        ({"blank": "TRK-A", "corners": {"O": [1, 2], "P": [3, 4]}}, 422, "missing R, Q"),
        ({"blank": "TRK-A", "corners": {"O": [1, 2], "P": [3, 4], "R": [5, 6], "Q": [7, "x"]}},
         422, "corners.Q"),
        ({"blank": "TRK-A", "colour": "red"}, 422, "colour"),
    ],
)
def test_bad_annotations(sqlite_api, synthetic, annotations, status, words):
    r = submit(sqlite_api, synthetic, annotations=annotations)
    assert r.status_code == status, r.text
    assert words in r.json()["detail"]
    assert_nothing_left(sqlite_api)


def test_bad_uploads_leave_nothing_on_either_database(api, synthetic):
    assert submit(api, synthetic, photo=b"GIF89a? no").status_code == 415
    assert submit(api, synthetic, annotations={"blank": "NOPE-9"}).status_code == 404
    bad = json.loads(json.dumps(synthetic.annotations))
    bad["corners"]["P"] = [-5.0, 1.0]
    assert submit(api, synthetic, annotations=bad).status_code == 422
    assert_nothing_left(api)


def test_a_curve_the_cut_needs_is_missing(api, synthetic):
    ann = json.loads(json.dumps(synthetic.annotations))
    del ann["curves"]["upper"]
    r = submit(api, synthetic, annotations=ann)
    assert r.status_code == 422
    assert "curves.upper is required for blank TRK-A" in r.json()["detail"]
    assert_nothing_left(api)


def test_clicks_outside_the_photo(api, synthetic):
    ann = json.loads(json.dumps(synthetic.annotations))
    ann["corners"]["P"] = [5000.0, 10.0]
    r = submit(api, synthetic, annotations=ann)
    assert r.status_code == 422 and "corners.P" in r.json()["detail"] and "outside the photo" in r.json()["detail"]
    assert_nothing_left(api)


def test_missing_fields_name_the_field(sqlite_api, synthetic):
    r = sqlite_api.client.post("/api/jobs", headers=sqlite_api.h("alice"),
                               data={"annotations": json.dumps(synthetic.annotations)})
    assert r.status_code == 422 and r.json()["detail"] == "photo: Field required"
    r = sqlite_api.client.post("/api/jobs", headers=sqlite_api.h("alice"),
                               files={"photo": ("k.jpg", synthetic.jpeg, "image/jpeg")})
    assert r.status_code == 422 and r.json()["detail"] == "annotations: Field required"
    assert_nothing_left(sqlite_api)


def test_over_the_pixel_limit_is_413(sqlite_settings, synthetic):
    api = make_api(sqlite_settings.model_copy(update={"max_megapixels": 0.2}))
    r = submit(api, synthetic)  # 640 x 480 = 0.31 MP
    assert r.status_code == 413 and "megapixels" in r.json()["detail"]
    assert_nothing_left(api)


def test_over_the_size_limit_is_413_declared_or_streamed(sqlite_settings, synthetic):
    api = make_api(sqlite_settings.model_copy(update={"max_upload_mb": 0.01}))  # ~10 kB
    r = submit(api, synthetic)  # a 35 kB photo: under the body slack, caught by the photo check
    assert r.status_code == 413 and "upload limit" in r.json()["detail"]
    big = png(1, 1) + b"\x00" * (3 * 1024 * 1024)  # over limit + form slack: refused by Content-Length
    r = submit(api, synthetic, photo=big)
    assert r.status_code == 413 and "upload limit" in r.json()["detail"]

    def chunks():  # no Content-Length: counted while it streams
        yield b"--b\r\nContent-Disposition: form-data; name=\"photo\"; filename=\"k.png\"\r\n\r\n"
        for _ in range(40):
            yield b"\x00" * (100 * 1024)

    transport = httpx.ASGITransport(app=create_app(api.settings, db=api.db, maintenance=False))
    import anyio

    async def post():
        async def body():
            for c in chunks():
                yield c

        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            return await c.post("/api/jobs", headers={**api.h("alice"),
                                "Content-Type": "multipart/form-data; boundary=b"}, content=body())

    r = anyio.run(post)
    assert r.status_code == 413 and "upload limit" in r.json()["detail"]
    assert_nothing_left(api)
