"""``/api/blanks``: the key blank database (reading needs any token, adding an operator)."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, File, Form, UploadFile
from fastapi.responses import FileResponse

from services.api.deps import CurrentToken, Operator, SessionDep, SettingsDep
from services.api.uploads import MB, read_upload_sync
from shared.blanks import add_blank, ensure_reference_image, get_blank, list_blanks
from shared.errors import UserError
from shared.schemas.blank import BlankSpec, blank_from_data

router = APIRouter(prefix="/api/blanks", tags=["blanks"])


@router.get("", response_model=list[BlankSpec])
def get_blanks(session: SessionDep, who: CurrentToken) -> list[BlankSpec]:
    return list_blanks(session)


def parse_blank(text: str) -> BlankSpec:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise UserError(f"blank: malformed JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    if not isinstance(data, dict):
        raise UserError("blank: expected a JSON object")
    return blank_from_data(data, "blank")


@router.post("", status_code=201, response_model=BlankSpec, summary="Add a blank (operator)")
def post_blank(
    session: SessionDep,
    settings: SettingsDep,
    who: Operator,
    blank: Annotated[str, Form(description="the blank JSON")],
    reference_image: Annotated[UploadFile | None, File(description="PNG or JPEG photo of the blank")] = None,
) -> BlankSpec:
    spec = parse_blank(blank)
    image = None
    if reference_image is not None and (reference_image.filename or reference_image.size):
        image = read_upload_sync(reference_image, int(settings.max_upload_mb * MB), "reference_image")
    added = add_blank(session, settings, spec, image)
    from shared.jobs import audit

    audit(session, who.name, "blank:add", detail=spec.name)
    session.commit()
    return added


@router.get("/{name}", response_model=BlankSpec)
def get_one(name: str, session: SessionDep, who: CurrentToken) -> BlankSpec:
    return get_blank(session, name)


@router.get("/{name}/reference-image", response_class=FileResponse,
            responses={200: {"content": {"image/png": {}, "image/jpeg": {}}}})
def get_reference_image(name: str, session: SessionDep, settings: SettingsDep, who: CurrentToken) -> FileResponse:
    path = ensure_reference_image(session, settings, name)
    session.commit()
    media = "image/png" if path.suffix.lower() == ".png" else "image/jpeg"
    return FileResponse(path, media_type=media)
