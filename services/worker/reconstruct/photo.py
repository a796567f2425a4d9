"""Decode a photo upload, refusing what is not an image or is too large before decoding it.

Annotations are in stored-pixel coordinates, so the EXIF orientation is deliberately ignored: the
array is the pixels as stored in the file.
"""

from __future__ import annotations

import io
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

from shared.errors import UserError

EXIF_ORIENTATION_TAG = 0x0112


class PhotoError(UserError):
    """The photo cannot be used: unreadable, not an image, or too large."""


class PhotoTooLarge(PhotoError):
    status_code = 413


@dataclass(frozen=True)
class PhotoInfo:
    """What the file's header says, read without decoding the pixels."""

    width: int  # px, as stored
    height: int  # px, as stored
    format: str  # Pillow's format name, e.g. "JPEG", "PNG"
    exif_orientation: int  # 1 = as stored; 2..8 = a viewer would flip/rotate it

    @property
    def megapixels(self) -> float:
        return self.width * self.height / 1e6


def read_photo_bytes(source: Path | bytes) -> bytes:
    if isinstance(source, (bytes, bytearray, memoryview)):
        data = bytes(source)
    else:
        try:
            data = Path(source).read_bytes()
        except IsADirectoryError:
            raise PhotoError(f"photo {str(source)!r} is a directory, not an image file") from None
        except OSError as e:
            raise PhotoError(f"photo {str(source)!r}: {e.strerror or e}") from None
    if not data:
        raise PhotoError("photo: the file is empty")
    return data


def photo_info(data: bytes, max_megapixels: float = 100) -> PhotoInfo:
    """The header's dimensions, refusing non-images and more than ``max_megapixels``.

    Only the header is parsed, so a decompression bomb (a tiny file claiming 50 000 x 50 000 px)
    is refused in microseconds, before any pixel memory is allocated.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        try:
            with Image.open(io.BytesIO(data)) as im:
                width, height = im.size
                fmt = im.format or "unknown"
                try:
                    orientation = int(im.getexif().get(EXIF_ORIENTATION_TAG, 1))
                except Exception:  # a corrupt EXIF block does not make the pixels unusable
                    orientation = 1
        except Image.DecompressionBombError as e:  # beyond Pillow's own limit (~179 MP)
            found = re.search(r"\((\d+) pixels\)", str(e))
            size = f" ({int(found.group(1)) / 1e6:.1f} megapixels)" if found else ""
            raise PhotoTooLarge(
                f"photo is too large{size}, over the limit of {max_megapixels:g} megapixels"
            ) from None
        except UnidentifiedImageError:
            raise PhotoError("photo is not a readable image (expected JPEG, PNG, TIFF, BMP or WebP)") from None
        except (OSError, ValueError, SyntaxError) as e:
            raise PhotoError(f"photo is not a readable image: {e}") from None
    if width <= 0 or height <= 0:
        raise PhotoError(f"photo has no pixels ({width} x {height})")
    info = PhotoInfo(width, height, fmt, orientation)
    if info.megapixels > max_megapixels:
        raise PhotoTooLarge(
            f"photo is {width} x {height} px ({info.megapixels:.1f} megapixels), "
            f"over the limit of {max_megapixels:g} megapixels"
        )
    return info


def decode_photo(data: bytes, info: PhotoInfo) -> np.ndarray:
    """(h, w, 3) uint8 BGR, pixels as stored (EXIF orientation ignored)."""
    flags = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if image is None:
        raise PhotoError(f"photo ({info.format}) could not be decoded: the file is corrupt or truncated")
    if image.shape[:2] != (info.height, info.width):
        raise PhotoError(
            f"photo decodes to {image.shape[1]} x {image.shape[0]} px but its header says "
            f"{info.width} x {info.height}: the file is corrupt"
        )
    return image


def load_photo(source: Path | bytes, max_megapixels: float = 100) -> np.ndarray:
    """Decode a photo file or upload: (h, w, 3) uint8 BGR, pixels as stored.

    Raises ``PhotoError`` (a ``UserError``) for an unreadable or non-image file and
    ``PhotoTooLarge`` for more than ``max_megapixels``, checked from the header before decoding.
    """
    data = read_photo_bytes(source)
    return decode_photo(data, photo_info(data, max_megapixels))


def load_photo_with_info(source: Path | bytes, max_megapixels: float = 100) -> tuple[np.ndarray, PhotoInfo]:
    """``load_photo`` plus the header facts (for the report's warnings, e.g. EXIF orientation)."""
    data = read_photo_bytes(source)
    info = photo_info(data, max_megapixels)
    return decode_photo(data, info), info
