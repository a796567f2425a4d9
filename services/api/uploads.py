"""Upload checks: the body size while it streams, the photo by decoding, the annotations against the blank.

Everything here runs before a job row or a file exists, so a refused upload leaves nothing behind.
``BodyLimit`` is a pure ASGI middleware: it refuses a declared ``Content-Length`` over the limit at
once and counts the bytes of a chunked body as they arrive, answering 413 as soon as they pass the
limit (the multipart parser spools files to disk, but we would still accept unbounded bodies).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from fastapi import UploadFile
from sqlalchemy.orm import Session

from shared.blanks import get_blank
from shared.errors import UserError
from shared.schemas.annotations import CORNER_NAMES, Annotations, parse_annotations
from shared.schemas.blank import BlankSpec

MB = 1024 * 1024
FORM_SLACK = 1 * MB  # the annotations field and multipart boundaries, beyond the photo itself
FORMAT_SUFFIX = {"JPEG": "jpg", "PNG": "png", "TIFF": "tif", "BMP": "bmp", "WEBP": "webp"}


class UnsupportedMediaType(UserError):
    status_code = 415


class PayloadTooLarge(UserError):
    status_code = 413


@dataclass(frozen=True)
class CheckedPhoto:
    data: bytes
    suffix: str  # "jpg", "png", ... from the decoded format, never from the file name
    width: int
    height: int


class BodyLimit:
    """ASGI middleware: 413 for a request body over ``limit_bytes`` on the given POST paths."""

    def __init__(self, app, limit_bytes: int, paths: tuple[str, ...]):  # noqa: ANN001
        self.app = app
        self.limit = limit_bytes
        self.paths = paths

    async def __call__(self, scope, receive, send):  # noqa: ANN001
        if scope["type"] != "http" or scope["method"] != "POST" or scope["path"] not in self.paths:
            await self.app(scope, receive, send)
            return
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            await self._refuse(send, int(declared))
            return
        seen = 0
        exceeded = False
        started = False

        async def counting_receive():
            nonlocal seen, exceeded
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    exceeded = True
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message):
            nonlocal started
            if exceeded:
                return  # whatever the app answers to the cut-off body, the client gets our 413
            started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, guarded_send)
        except Exception:
            if not exceeded:
                raise
        if exceeded and not started:
            await self._refuse(send, seen)

    async def _refuse(self, send, size: int) -> None:  # noqa: ANN001
        body = json.dumps(
            {"detail": f"request body is over the upload limit of {self.limit / MB:.1f} MB "
                       f"(at least {size / MB:.1f} MB sent)"}
        ).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})


def read_upload_sync(upload: UploadFile, max_bytes: int, what: str) -> bytes:
    """The upload's bytes, refusing more than ``max_bytes`` (read from the spool in 1 MB chunks)."""
    chunks, total = [], 0
    upload.file.seek(0)
    while chunk := upload.file.read(MB):
        total += len(chunk)
        if total > max_bytes:
            raise PayloadTooLarge(f"{what} is over the upload limit of {max_bytes / MB:g} MB")
        chunks.append(chunk)
    data = b"".join(chunks)
    if not data:
        raise UserError(f"{what}: the file is empty")
    return data


def check_photo(data: bytes, max_megapixels: float) -> CheckedPhoto:
    """Decode the photo fully (type by content, pixel limit from the header first)."""
    from services.worker.reconstruct.photo import PhotoTooLarge, load_photo, photo_info

    try:
        info = photo_info(data, max_megapixels)
    except PhotoTooLarge as e:
        raise PayloadTooLarge(str(e)) from None
    except UserError as e:
        raise UnsupportedMediaType(str(e)) from None
    suffix = FORMAT_SUFFIX.get(info.format.upper())
    if suffix is None:
        raise UnsupportedMediaType(
            f"photo is {info.format}; expected one of {', '.join(FORMAT_SUFFIX)}"
        )
    load_photo(data, max_megapixels)  # raises a UserError naming the problem if it does not decode
    return CheckedPhoto(data=data, suffix=suffix, width=info.width, height=info.height)


def check_annotations(session: Session, text: str | dict, photo: CheckedPhoto | None = None) -> tuple[Annotations, BlankSpec]:
    """Parse the annotations, find the blank (404 if unknown), check what its cut needs."""
    annotations = parse_annotations(text)
    blank = get_blank(session, annotations.blank)
    check_needs(annotations, blank, photo)
    return annotations, blank


def check_needs(annotations: Annotations, blank: BlankSpec, photo: CheckedPhoto | None) -> None:
    """What every reconstruction needs before a worker sees it, so a hopeless job is never queued.

    Annotations may leave out the curves (automatic curves) or the corners and the curves
    (automatic corners too) when the blank allows it: the vision core's ``auto_modes`` decides,
    and refuses a blank it cannot serve with a message naming it. The pipeline's own stricter
    checks (e.g. corner geometry) still fail the job with their message.
    """
    from services.worker.vision.annotate import auto_modes

    corners = annotations.corners
    if corners is not None:
        given = [n for n in CORNER_NAMES if getattr(corners, n) is not None]
        if 0 < len(given) < 4:
            missing = ", ".join(n for n in CORNER_NAMES if n not in given)
            raise UserError(f"annotations: corners: give all four corners or none (missing {missing})")
    auto_curves, _auto_corners = auto_modes(annotations, blank)
    curves = annotations.curves
    if curves is not None and not auto_curves:  # clicked curves must be the ones the cut needs
        for name in blank.cut.curves:
            if not getattr(curves, name):
                raise UserError(
                    f"annotations: curves.{name} is required for blank {blank.name} "
                    f"(a {blank.cut.value} cut needs {' and '.join(blank.cut.curves)})"
                )
        for name in ("upper", "lower"):
            pts = getattr(curves, name)
            if pts is not None and len(pts) < 2:
                raise UserError(f"annotations: curves.{name} needs at least 2 points, got {len(pts)}")
    if photo is not None:
        for name, point in _points(annotations):
            x, y = point
            if not (0 <= x <= photo.width and 0 <= y <= photo.height):
                raise UserError(
                    f"annotations: {name} ({x:g}, {y:g}) is outside the photo "
                    f"({photo.width} x {photo.height} px)"
                )


def _points(a: Annotations):
    if a.corners is not None:
        for name in ("O", "P", "R", "Q"):
            p = getattr(a.corners, name)
            if p is not None:
                yield f"corners.{name}", p
    if a.curves is not None:
        for name in ("upper", "lower"):
            for i, p in enumerate(getattr(a.curves, name) or []):
                yield f"curves.{name}[{i}]", p
