"""What the phone does to the light: lens blur (with a depth-of-field falloff), sensor noise
(signal-dependent luminance noise, coarser chroma noise) and JPEG compression.

Blur and noise are drawn per photo; sizes are in pixels of the photo being made, so a 1600x1200
photo is as sharp per pixel as a 4000x3000 one (the sensor, not the lens, limits it).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Optics:
    blur_px: float  # Gaussian sigma at the focus
    dof_blur_px: float  # sigma far from the focus plane
    dof_angle: float  # radians: the direction in the image along which focus falls off
    dof_reach: float  # fraction of the image diagonal over which focus is lost
    noise_gain: float  # variance per unit of signal (signal in [0, 1])
    noise_floor: float  # variance at black
    chroma: float  # chroma noise sigma relative to luminance noise
    jpeg_quality: int


def random_optics(size: tuple[int, int], rng: np.random.Generator, jpeg_quality: int | None = None) -> Optics:
    W, _ = size
    k = W / 4000.0
    blur = max(0.5, rng.uniform(0.6, 1.5) * k)
    return Optics(
        blur_px=float(blur),
        dof_blur_px=float(blur * rng.uniform(1.5, 3.0)),
        dof_angle=float(rng.uniform(0, 2 * np.pi)),
        dof_reach=float(rng.uniform(0.5, 1.2)),
        noise_gain=float(rng.uniform(0.8e-4, 3.0e-4)),
        noise_floor=float(rng.uniform(1e-5, 5e-5)),
        chroma=float(rng.uniform(0.3, 0.7)),
        jpeg_quality=int(jpeg_quality if jpeg_quality is not None else rng.integers(80, 96)),
    )


def expose(img: np.ndarray, optics: Optics, focus_px: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) float32 scene in [0, 1] -> (H, W, 3) uint8 sensor image (before JPEG).

    Works in 8 bits after the first step (a fraction of a level of rounding before the noise
    does not matter) so that every full-size pass is a multithreaded OpenCV call.
    """
    H, W = img.shape[:2]
    cv2.threshold(img, 0, 0, cv2.THRESH_TOZERO, dst=img)
    u8 = cv2.convertScaleAbs(img, alpha=255.0)
    sharp = cv2.GaussianBlur(u8, (0, 0), optics.blur_px)
    # depth of field: blend towards a softer image away from the focus, along one direction
    half = cv2.resize(sharp, (W // 2, H // 2), interpolation=cv2.INTER_AREA)
    extra = np.sqrt(max(optics.dof_blur_px**2 - optics.blur_px**2, 0.01)) / 2
    soft = cv2.resize(cv2.GaussianBlur(half, (0, 0), extra), (W, H), interpolation=cv2.INTER_LINEAR)
    h, w = max(4, H // 16), max(4, W // 16)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    d = ((xx * 16 - focus_px[0]) * np.cos(optics.dof_angle) + (yy * 16 - focus_px[1]) * np.sin(optics.dof_angle))
    wgt = np.clip(np.abs(d) / (optics.dof_reach * np.hypot(W, H)), 0, 1) ** 2
    wgt = cv2.resize(wgt.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)
    blended = cv2.blendLinear(soft, sharp, wgt, 1.0 - wgt)
    # sensor noise: luminance noise whose variance grows with the signal, coarser chroma noise
    y, cr, cb = cv2.split(cv2.cvtColor(blended, cv2.COLOR_BGR2YCrCb))
    lut = (255.0 * np.sqrt(np.arange(256) / 255.0 * optics.noise_gain + optics.noise_floor)).astype(np.float32)
    sd = cv2.LUT(y, lut.reshape(1, 256))
    noise = np.empty((H, W), np.float32)
    cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
    cv2.randn(noise, 0.0, 1.0)
    cv2.multiply(noise, sd, dst=noise)
    y = cv2.add(y, noise, dtype=cv2.CV_8U)
    c_sd = float(255.0 * np.sqrt(optics.noise_gain * 0.4 + optics.noise_floor) * optics.chroma)
    small = np.empty((max(2, H // 2), max(2, W // 2)), np.float32)
    chans = []
    for ch in (cr, cb):
        cv2.randn(small, 0.0, c_sd)
        chans.append(cv2.add(ch, cv2.resize(small, (W, H), interpolation=cv2.INTER_LINEAR), dtype=cv2.CV_8U))
    return cv2.cvtColor(cv2.merge([y, *chans]), cv2.COLOR_YCrCb2BGR)


def encode_jpeg(img: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV only fails on invalid arrays
        raise ValueError("could not encode JPEG")
    return buf.tobytes()
