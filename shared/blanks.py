"""The key blank database: look-ups, additions, removals and reference images.

Reference images live under ``DATA_DIR/blanks/``; the database holds their path relative to the
data dir, as the paper's database held the JPEG's path. A blank without a photograph gets one
rendered from its dimensions, with O, P, R, Q marked.
"""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from shared.config import Settings
from shared.db.models import Blank
from shared.errors import Conflict, NotFound, UserError
from shared.files import atomic_write_bytes as _atomic_write
from shared.schemas.blank import BlankSpec, Handle

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def row_values(spec: BlankSpec) -> dict:
    """Column values for a blank (without id and timestamps)."""
    return {
        "name": spec.name,
        "cut": spec.cut.value,
        "length": spec.length,
        "width": spec.width,
        "thickness": spec.thickness,
        "rib_thickness": spec.rib_thickness,
        "handle_length": spec.handle.length,
        "handle_width": spec.handle.width,
        "division": spec.division,
        "profile": [list(p) for p in spec.profile] if spec.profile else None,
        "bitting": spec.bitting.model_dump() if spec.bitting else None,
        "reference_image": spec.reference_image,
        "manufacturer": spec.manufacturer,
        "notes": spec.notes,
        "estimates": list(spec.estimates),
    }


def spec_from_row(row: Blank) -> BlankSpec:
    return BlankSpec(
        name=row.name,
        cut=row.cut,
        length=row.length,
        width=row.width,
        thickness=row.thickness,
        rib_thickness=row.rib_thickness,
        handle=Handle(length=row.handle_length, width=row.handle_width),
        division=row.division,
        profile=[tuple(p) for p in row.profile] if row.profile else None,
        bitting=row.bitting,
        reference_image=row.reference_image,
        manufacturer=row.manufacturer,
        notes=row.notes,
        estimates=row.estimates or [],
    )


def list_blanks(session: Session) -> list[BlankSpec]:
    return [spec_from_row(r) for r in session.scalars(select(Blank).order_by(Blank.name))]


def known_names(session: Session) -> list[str]:
    return list(session.scalars(select(Blank.name).order_by(Blank.name)))


def get_blank(session: Session, name: str) -> BlankSpec:
    row = session.scalar(select(Blank).where(Blank.name == name))
    if row is None:
        known = ", ".join(known_names(session)) or "(none)"
        raise NotFound(f"unknown blank {name!r}; known blanks: {known}")
    return spec_from_row(row)


def add_blank(
    session: Session,
    settings: Settings,
    spec: BlankSpec,
    image: bytes | Path | None = None,
) -> BlankSpec:
    """Store a new blank; its reference image (bytes or a file) is copied into the data dir.

    The image is decoded first, so a corrupt one is refused before anything is written.
    """
    if session.scalar(select(Blank.id).where(Blank.name == spec.name)) is not None:
        raise Conflict(f"a blank named {spec.name!r} already exists")
    data = None
    if isinstance(image, Path):
        try:
            data = image.read_bytes()
        except OSError as e:
            raise UserError(f"reference image {str(image)!r}: {e.strerror}") from None
    elif image is not None:
        data = image
    if data is not None:
        suffix = _check_image(data)
        rel = f"blanks/{spec.name}{suffix}"
        _atomic_write(settings.data_dir / rel, data)
        spec = spec.model_copy(update={"reference_image": rel})
    else:
        spec = spec.model_copy(update={"reference_image": None})
    session.add(Blank(**row_values(spec)))
    session.flush()
    ensure_reference_image(session, settings, spec.name)
    return get_blank(session, spec.name)


def remove_blank(session: Session, settings: Settings, name: str) -> None:
    row = session.scalar(select(Blank).where(Blank.name == name))
    if row is None:
        get_blank(session, name)  # raises with the list of known names
        return
    path = reference_image_file(settings, row.reference_image)
    session.delete(row)
    session.flush()
    if path is not None and path.is_file() and settings.data_dir in path.parents:
        path.unlink(missing_ok=True)


def reference_image_file(settings: Settings, ref: str | None) -> Path | None:
    if not ref:
        return None
    p = Path(ref)
    return p if p.is_absolute() else settings.data_dir / p


def ensure_reference_image(session: Session, settings: Settings, name: str) -> Path:
    """The reference image's file, rendered from the dimensions when none exists."""
    row = session.scalar(select(Blank).where(Blank.name == name))
    if row is None:
        raise NotFound(f"unknown blank {name!r}")
    path = reference_image_file(settings, row.reference_image)
    if path is not None and path.is_file():
        return path
    from shared.blank_images import encode_png, render_reference_image

    rel = f"blanks/{row.name}.png"
    _atomic_write(settings.data_dir / rel, encode_png(render_reference_image(spec_from_row(row))))
    row.reference_image = rel
    session.flush()
    return settings.data_dir / rel


def ensure_all_reference_images(session: Session, settings: Settings) -> None:
    for name in known_names(session):
        ensure_reference_image(session, settings, name)


def _check_image(data: bytes) -> str:
    import cv2
    import numpy as np

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if img is None:
        raise UserError("reference image: not a decodable PNG or JPEG image")
    return ".png" if data[:8] == b"\x89PNG\r\n\x1a\n" else ".jpg"


__all__ = [
    "add_blank",
    "ensure_reference_image",
    "get_blank",
    "list_blanks",
    "remove_blank",
    "row_values",
    "spec_from_row",
]
