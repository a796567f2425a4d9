"""A small photo renderer for the vision tests: a flat key seen through a homography, on clutter.

Independent of ``keyprint synth`` on purpose, so these tests exercise the vision code on a
second, differently made kind of image: every photo pixel near the key is sampled 3x3 in the
blade frame (exact coverage, no rasteriser bias), composited over random shapes and an uneven
light, then blurred, noised and JPEG-compressed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.worker.bitting.snap import cut_profile, depth_heights
from services.worker.vision.edges import apply_h, homography
from shared.schemas.blank import BlankSpec, Cut


@dataclass
class Scene:
    image: np.ndarray  # (h, w, 3) uint8 BGR
    H: np.ndarray  # true mm -> px
    corners: dict  # true, px
    x: np.ndarray  # grid, mm
    truth: dict  # name -> (n,) mm on x
    code: list | None
    clicks: dict  # noisy curve clicks, px
    clicked_corners: dict  # noisy corners, px


def _random_code(rng, b):
    while True:
        code = [int(rng.choice(b.depth_numbers)) for _ in range(b.cuts)]
        if all(abs(p - q) <= b.macs for p, q in zip(code, code[1:], strict=False)):
            return code


def _track(rng, blank):
    w = blank.width
    ph = rng.uniform(0, 6, 4)

    def lower(x):
        return w * 0.3 + 0.6 * np.sin(x / 3.1 + ph[0]) + 0.3 * np.sin(x / 1.7 + ph[1])

    def upper(x):
        return lower(x) + w * 0.36 + 0.4 * np.sin(x / 4.3 + ph[2])

    return {"lower": lower, "upper": upper}


def render(
    blank: BlankSpec,
    seed: int,
    size=(1600, 1200),
    ppm: float = 18.0,
    click_sigma: float = 1.0,
    blur: float = 1.0,
    glare: bool = False,
) -> Scene:
    rng = np.random.default_rng(seed)
    W, Hh = size
    L, w = blank.length, blank.width
    hw, hl = blank.handle.width, blank.handle.length
    x = np.round(np.arange(0, L + 1e-9, 0.02), 6)
    code = None
    if blank.cut is Cut.track:
        fns = _track(rng, blank)
    else:
        code = _random_code(rng, blank.bitting)
        heights = depth_heights(blank.bitting, code)

        fine = np.linspace(-1.0, L + 1.0, int((L + 2.0) / 0.001) + 1)
        table = cut_profile(fine, w, blank.bitting, heights)  # piecewise linear: 1 um table is exact enough

        def edge(xx, fine=fine, table=table):
            return np.interp(np.asarray(xx, float), fine, table)

        fns = {"upper": edge}
    truth = {k: f(x) for k, f in fns.items()}

    # A random projective view of the blade.
    ang = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    frame = np.array([[0, 0], [L, 0], [L, w], [0, w]], float)
    centre = np.array([W / 2, Hh / 2]) + rng.uniform(-0.05, 0.05, 2) * np.array([W, Hh])
    img_pts = (frame - [L / 2 - hl / 3, w / 2]) * ppm @ rot.T + centre
    img_pts += rng.normal(0, 0.04 * L * ppm, (4, 2))  # perspective
    Hm = homography(frame, img_pts)

    # Exact coverage: every photo pixel near the key sampled 3x3 in the blade frame.
    bb = apply_h(Hm, np.array([[-hl, w / 2 - hw / 2], [L, w / 2 - hw / 2], [L, w / 2 + hw / 2], [-hl, w / 2 + hw / 2]]))
    xa, ya = np.floor(bb.min(0)).astype(int) - 3
    xb, yb = np.ceil(bb.max(0)).astype(int) + 3
    xa, ya, xb, yb = max(xa, 0), max(ya, 0), min(xb, W), min(yb, Hh)
    key_mask = np.zeros((Hh, W), np.float32)
    key_shade = np.zeros((Hh, W), np.float32)
    gy, gx = np.mgrid[ya:yb, xa:xb].astype(np.float64)
    Hi = np.linalg.inv(Hm)
    cov = np.zeros(gx.shape)
    tone = np.zeros(gx.shape)
    for dy in (-1 / 3, 0, 1 / 3):
        for dx in (-1 / 3, 0, 1 / 3):
            mm = apply_h(Hi, np.stack([gx + dx, gy + dy], axis=-1))
            mx, my = mm[..., 0], mm[..., 1]
            cx = np.clip(mx, 0, L)
            handle = (mx >= -hl) & (mx < 0) & (np.abs(my - w / 2) <= hw / 2)
            top = fns["upper"](cx) if blank.cut is not Cut.track else w
            blade = (mx >= 0) & (mx <= L) & (my >= 0) & (my <= top)
            inside = handle | blade
            t = 200 + 20 * np.sin(mx / 9 + 1.3) * np.cos(my / 11)
            if blank.cut is Cut.track:
                groove = blade & (my >= fns["lower"](cx)) & (my <= fns["upper"](cx))
                t = t - 70 * groove
            cov += inside / 9
            tone += np.where(inside, t, 0) / 9
    key_mask[ya:yb, xa:xb] = cov
    key_shade[ya:yb, xa:xb] = np.where(cov > 0, tone / np.maximum(cov, 1e-9), 0)

    # Clutter and uneven light.
    bg = np.full((Hh, W), 90, np.float32)
    for _ in range(40):
        c = tuple(int(v) for v in rng.uniform(0, [W, Hh]))
        col = float(rng.uniform(20, 150))
        if rng.random() < 0.5:
            cv2.circle(bg, c, int(rng.uniform(10, W / 10)), col, -1)
        else:
            d = rng.uniform(-W / 4, W / 4, 2)
            cv2.line(bg, c, (int(c[0] + d[0]), int(c[1] + d[1])), col, int(rng.uniform(2, 30)))
    gy, gx = np.mgrid[0:Hh, 0:W]
    light = 0.75 + 0.35 * (gx / W) * np.cos(gy / Hh * 2 + rng.uniform(0, 3))
    img = (bg * (1 - key_mask) + key_shade * key_mask) * light
    if glare:
        gc = apply_h(Hm, np.array([[L * rng.uniform(0.3, 0.7), w * 0.5]]))[0]
        img += 120 * np.exp(-(((gx - gc[0]) ** 2 + (gy - gc[1]) ** 2) / (2 * (ppm * 1.2) ** 2)))
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img = img + rng.normal(0, 3.0, img.shape)
    img = np.clip(img, 0, 255).astype(np.uint8)
    tint = np.stack([img * 0.95, img, img * 1.03], axis=-1).clip(0, 255).astype(np.uint8)
    _, enc = cv2.imencode(".jpg", tint, [cv2.IMWRITE_JPEG_QUALITY, 90])
    image = cv2.imdecode(enc, cv2.IMREAD_COLOR)

    names = ("O", "P", "R", "Q")
    corners = {n: tuple(p) for n, p in zip(names, img_pts, strict=True)}
    clicked_corners = {n: tuple(np.array(p) + rng.normal(0, click_sigma, 2)) for n, p in corners.items()}
    clicks = {}
    for name, yv in truth.items():
        if blank.cut is Cut.track:
            xs = np.sort(np.concatenate([[0.0, L], rng.uniform(0, L, int(L / 0.4))]))
        else:
            kinks = x[1:-1][np.abs(np.diff(yv, 2)) > 1e-6]
            kinks = kinks[np.concatenate([[True], np.diff(kinks) > 0.05])] if len(kinks) else kinks
            xs = np.sort(np.concatenate([[0.0, L], kinks, rng.uniform(0, L, 6)]))
        pts = np.column_stack([xs, fns[name](xs)])
        clicks[name] = apply_h(Hm, pts) + rng.normal(0, click_sigma, (len(xs), 2))
    return Scene(image, Hm, corners, x, truth, code, clicks, clicked_corners)


def curve_deviation(corners: dict, curve_px: np.ndarray, blank: BlankSpec, x: np.ndarray, truth: np.ndarray) -> float:
    """Max |y - truth| (mm) on the grid, the pipeline's way: corners -> H, points -> mm -> interp."""
    frame = np.array([[0, 0], [blank.length, 0], [blank.length, blank.width], [0, blank.width]], float)
    Hm = homography(frame, np.array([corners[n] for n in ("O", "P", "R", "Q")], float))
    mm = apply_h(np.linalg.inv(Hm), np.asarray(curve_px, float))
    mm = mm[np.argsort(mm[:, 0], kind="stable")]
    y = np.interp(x, mm[:, 0], mm[:, 1])
    return float(np.max(np.abs(y - truth)))
