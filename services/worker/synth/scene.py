"""One synthetic photograph: the key, the camera, the picture, the clicks and the truth.

Pure (no disk): ``synthesize`` returns the JPEG bytes and the two JSON documents. Every random
choice comes from its own stream of the seed (key, camera, look, table, optics, clicks), so the
same seed gives the same key at every size and the same photo whatever the click noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.worker.synth import background, clicks, optics, render
from services.worker.synth.camera import Camera, local_scale, random_camera, target_px_per_mm
from services.worker.synth.truth import GRID_STEP_MM, KeyTruth, key_truth
from shared.schemas.blank import BlankSpec

GENERATOR_VERSION = 1
MIN_SIZE = (320, 240)
MAX_PIXELS = 100e6
STREAMS = ("key", "camera", "look", "table", "optics", "clicks")


@dataclass(frozen=True)
class Synthetic:
    jpeg: bytes
    annotations: dict
    truth: dict
    camera: Camera
    key: KeyTruth


def check_size(size: tuple[int, int]) -> None:
    w, h = size
    if w < MIN_SIZE[0] or h < MIN_SIZE[1] or min(w, h) < min(MIN_SIZE):
        raise ValueError(f"photo size {w}x{h} is too small (at least {MIN_SIZE[0]}x{MIN_SIZE[1]})")
    if w * h > MAX_PIXELS:
        raise ValueError(f"photo size {w}x{h} is over {MAX_PIXELS / 1e6:.0f} megapixels")


def _rngs(seed: int) -> dict[str, np.random.Generator]:
    children = np.random.SeedSequence(int(seed)).spawn(len(STREAMS))
    return {name: np.random.default_rng(s) for name, s in zip(STREAMS, children, strict=True)}


def _r(a, nd=6):
    return np.round(np.asarray(a, float), nd).tolist()


def synthesize(
    blank: BlankSpec,
    seed: int,
    size: tuple[int, int] = (4000, 3000),
    *,
    tilt_deg: float | None = None,
    click_sigma: float = 1.0,
    jpeg_quality: int | None = None,
) -> Synthetic:
    """Make the photo of a random key of ``blank``; raises ``ValueError`` on impossible requests."""
    check_size(size)
    rng = _rngs(seed)
    key = key_truth(blank, rng["key"])
    cam = random_camera(blank, size, rng["camera"], tilt_deg=tilt_deg)
    look = render.random_look(blank, rng["look"])
    W, H = size
    img = background.table_texture(size, rng["table"])
    background.draw_clutter(img, rng["table"])
    background.draw_specks(img, rng["table"])
    render.render_key(img, key, cam, look, rng["look"])
    img *= background.illumination(size, rng["table"])
    opt = optics.random_optics(size, rng["optics"], jpeg_quality)
    focus = cam.project(np.array([[blank.length / 2, blank.width / 2, blank.thickness]]))[0]
    jpeg = optics.encode_jpeg(optics.expose(img, opt, (float(focus[0]), float(focus[1])), rng["optics"]), opt.jpeg_quality)
    annotations, click_stats = clicks.annotate(key, cam, click_sigma, rng["clicks"])
    Hf = cam.homography(blank.thickness)
    scales = [local_scale(Hf, (x, y)) for x in (0, blank.length) for y in (0, blank.width)]
    mid = local_scale(Hf, (blank.length / 2, blank.width / 2))
    truth = {
        "generator": f"keyprint synth {GENERATOR_VERSION}",
        "seed": int(seed),
        "blank": blank.name,
        "cut": blank.cut.value,
        "curves": sorted(key.curves),
        "s": GRID_STEP_MM,
        "x": _r(key.x),
        **{name: _r(key.on_grid(name)) for name in sorted(key.curves)},
        "code": key.code,
        "bitting": key.bitting.model_dump() if key.bitting else None,
        "corners_px": click_stats["corners_px"],
        "clicks": {"sigma_px": click_sigma, "counts": click_stats["counts"]},
        "camera": {
            "size": [W, H],
            "K": _r(cam.K, 4),
            "R": _r(cam.R, 9),
            "rvec": _r(cv2.Rodrigues(cam.R)[0].ravel(), 9),
            "t_mm": _r(cam.t, 6),
            "tilt_deg": round(cam.tilt_deg, 4),
            "rotation_deg": round(cam.rotation_deg, 4),
            "azimuth_deg": round(cam.azimuth_deg, 4),
            "distance_mm": round(float(np.linalg.norm(cam.centre - np.array([blank.length / 2, blank.width / 2, blank.thickness]))), 3),
            "homography_face_mm_to_px": _r(Hf, 12),
            "px_per_mm": round(mid, 4),
            "px_per_mm_range": [round(min(scales), 4), round(max(scales), 4)],
            "target_px_per_mm": round(target_px_per_mm(size), 4),
            "pixel_convention": "centre of the top-left pixel at (0, 0)",
        },
        "render": {
            "metal": _r(look.metal, 4), "head_is_metal": look.head_is_metal,
            "light": _r(look.light, 4), "glare": round(look.glare, 3), "blur_px": round(opt.blur_px, 3),
            "dof_blur_px": round(opt.dof_blur_px, 3), "noise_gain": opt.noise_gain,
            "jpeg_quality": opt.jpeg_quality,
        },
    }
    return Synthetic(jpeg=jpeg, annotations=annotations, truth=truth, camera=cam, key=key)
