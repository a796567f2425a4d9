import io
import struct
import time
import zlib

import cv2
import numpy as np
import pytest
from PIL import Image

from services.worker.reconstruct.photo import PhotoError, PhotoTooLarge, load_photo, photo_info


def _jpeg(w=64, h=48) -> bytes:
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2] = (255, 0, 0)  # blue left half (BGR)
    return cv2.imencode(".jpg", img)[1].tobytes()


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _png_header_only(w: int, h: int) -> bytes:
    """A PNG claiming w x h px whose pixel data is a few bytes: a decompression bomb's shape."""
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    body = _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(b"\0" * 64)) + _chunk(b"IEND", b"")
    return b"\x89PNG\r\n\x1a\n" + body


def test_decodes_bytes_and_paths_as_bgr(tmp_path):
    data = _jpeg()
    img = load_photo(data)
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8
    assert img[10, 5, 0] > 200 and img[10, 5, 2] < 50  # blue stays in channel 0
    path = tmp_path / "p.jpg"
    path.write_bytes(data)
    np.testing.assert_array_equal(load_photo(path), img)


def test_png_with_alpha_and_grayscale_become_bgr():
    rgba = np.zeros((5, 7, 4), np.uint8)
    assert load_photo(cv2.imencode(".png", rgba)[1].tobytes()).shape == (5, 7, 3)
    gray = np.zeros((5, 7), np.uint16)
    assert load_photo(cv2.imencode(".png", gray)[1].tobytes()).shape == (5, 7, 3)


def test_exif_orientation_is_ignored():
    """Annotations are in stored pixels: a photo tagged 'rotate 90°' must not be rotated."""
    buf = io.BytesIO()
    exif = Image.Exif()
    exif[0x0112] = 6
    Image.new("RGB", (80, 20), (10, 200, 10)).save(buf, "JPEG", exif=exif)
    data = buf.getvalue()
    assert photo_info(data).exif_orientation == 6
    assert load_photo(data).shape == (20, 80, 3)


@pytest.mark.parametrize(
    "data, message",
    [
        (b"", "empty"),
        (b"this is not an image at all", "not a readable image"),
        (b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n", "not a readable image"),
    ],
)
def test_refuses_non_images(data, message):
    with pytest.raises(PhotoError, match=message):
        load_photo(data)


def test_refuses_truncated_jpeg():
    data = _jpeg(640, 480)
    with pytest.raises(PhotoError, match="corrupt or truncated|not a readable"):
        load_photo(data[: len(data) // 3])


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(PhotoError, match="No such file"):
        load_photo(tmp_path / "absent.jpg")
    with pytest.raises(PhotoError, match="directory"):
        load_photo(tmp_path)


def test_decompression_bomb_is_refused_from_the_header_alone():
    bomb = _png_header_only(20_000, 10_000)  # 200 MP claimed in 33 bytes
    t0 = time.perf_counter()
    with pytest.raises(PhotoTooLarge, match=r"200.0 megapixels\), over the limit of 100 megapixels"):
        load_photo(bomb)
    assert time.perf_counter() - t0 < 0.5  # nothing was decoded or allocated


def test_size_is_named_when_over_our_limit_but_within_pillows():
    with pytest.raises(PhotoTooLarge, match=r"12000 x 10000 px \(120.0 megapixels\), over the limit of 100"):
        load_photo(_png_header_only(12_000, 10_000))


def test_limit_is_a_parameter():
    data = _jpeg(1000, 1000)
    assert load_photo(data, max_megapixels=1.0).shape == (1000, 1000, 3)
    with pytest.raises(PhotoTooLarge, match="over the limit of 0.5 megapixels"):
        load_photo(data, max_megapixels=0.5)


def test_beyond_pillows_own_bomb_limit_is_still_a_user_error():
    with pytest.raises(PhotoTooLarge):
        load_photo(_png_header_only(60_000, 60_000))
