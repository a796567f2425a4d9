"""The table the key lies on: a textured surface with clutter, and the uneven light over it.

Everything here is in image space, float32 BGR in [0, 1]. Textures are made at a quarter of the
resolution and scaled up (they are smooth); clutter is drawn at full resolution so its edges are
as sharp as the key's and compete with them for an edge finder: coins, pens, paper with printed
lines, screws, a ruler, text.
"""

from __future__ import annotations

import cv2
import numpy as np

TABLES = ("wood", "paper", "desk", "cloth")


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cells: int) -> np.ndarray:
    """(h, w) float32 smooth noise in about [-1, 1], ``cells`` features across the long side."""
    h, w = shape
    gh = max(2, int(round(cells * h / max(h, w))))
    gw = max(2, int(round(cells * w / max(h, w))))
    g = rng.standard_normal((gh, gw)).astype(np.float32)
    return cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)


def table_texture(size: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """(h, w, 3) float32 albedo of the table surface."""
    W, H = size
    h, w = max(8, H // 4), max(8, W // 4)
    kind = TABLES[int(rng.integers(len(TABLES)))]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if kind == "wood":
        ang = rng.uniform(0, np.pi)
        u = (xx * np.cos(ang) + yy * np.sin(ang)) / max(h, w)
        v = (-xx * np.sin(ang) + yy * np.cos(ang)) / max(h, w)
        warp = _smooth_noise(rng, (h, w), 6) * 0.04 + _smooth_noise(rng, (h, w), 25) * 0.006
        grain = np.sin((v + warp) * rng.uniform(60, 140) * np.pi) * 0.5 + 0.5
        fine = _smooth_noise(rng, (h, w), 180) * 0.04
        base = np.array([rng.uniform(0.18, 0.35), rng.uniform(0.35, 0.5), rng.uniform(0.5, 0.7)], np.float32)
        lum = 0.75 + 0.25 * grain ** 3 + fine + 0.05 * np.sin(u * 9)
        img = lum[..., None] * base
    elif kind == "paper":
        base = np.array([rng.uniform(0.75, 0.9)] * 3, np.float32) * rng.uniform(0.95, 1.05, 3).astype(np.float32)
        lum = 1.0 + _smooth_noise(rng, (h, w), 300) * 0.015 + _smooth_noise(rng, (h, w), 8) * 0.03
        img = lum[..., None] * base
    elif kind == "desk":
        base = np.array([rng.uniform(0.12, 0.4)] * 3, np.float32) * rng.uniform(0.9, 1.1, 3).astype(np.float32)
        lum = 1.0 + _smooth_noise(rng, (h, w), 250) * 0.06 + _smooth_noise(rng, (h, w), 5) * 0.05
        img = lum[..., None] * base
    else:  # cloth: a woven check, slightly wavy
        period = rng.uniform(20, 60)
        wav = _smooth_noise(rng, (h, w), 5) * 4
        c = (np.sin((xx + wav) / period * np.pi) > 0) ^ (np.sin((yy + wav) / period * np.pi) > 0)
        c1 = rng.uniform(0.2, 0.8, 3).astype(np.float32)
        c2 = c1 * rng.uniform(0.5, 0.8)
        weave = 1 + 0.05 * np.sin(xx * 1.7) * np.sin(yy * 1.7)
        img = np.where(c[..., None], c1, c2) * weave[..., None]
    # clip before scaling up: linear interpolation stays inside [0, 1] (and is 16x cheaper)
    return cv2.resize(np.clip(img, 0, 1).astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)


def _metal(rng) -> tuple[float, float, float]:
    v = rng.uniform(0.45, 0.85)
    tint = rng.uniform(0.85, 1.05, 3)
    return tuple(float(c) for c in np.clip(v * tint, 0, 1))


def draw_clutter(img: np.ndarray, rng: np.random.Generator) -> None:
    """Draw a random handful of desk objects into ``img`` (h, w, 3) float32, in place; some end up
    under or right beside the key, as they would on a real desk."""
    H, W = img.shape[:2]
    s = W / 4000.0  # object sizes follow the image's scale
    n = int(rng.integers(8, 20))
    for _ in range(n):
        kind = rng.choice(["coin", "pen", "paper", "screw", "ruler", "text", "band"])
        cx, cy = rng.uniform(0, W), rng.uniform(0, H)
        col = _metal(rng)
        if kind == "coin":
            r = rng.uniform(180, 320) * s
            cv2.circle(img, (int(cx), int(cy)), int(r), col, -1, cv2.LINE_AA)
            cv2.circle(img, (int(cx), int(cy)), int(r * 0.88), tuple(c * 0.8 for c in col), max(1, int(6 * s)), cv2.LINE_AA)
            cv2.circle(img, (int(cx - r * 0.3), int(cy - r * 0.3)), int(r * 0.35), tuple(min(1, c * 1.2) for c in col), -1, cv2.LINE_AA)
        elif kind == "pen":
            ang = rng.uniform(0, np.pi)
            length = rng.uniform(800, 2200) * s
            d = np.array([np.cos(ang), np.sin(ang)]) * length / 2
            c = tuple(float(v) for v in rng.uniform(0.05, 0.8, 3))
            p0, p1 = (int(cx - d[0]), int(cy - d[1])), (int(cx + d[0]), int(cy + d[1]))
            cv2.line(img, p0, p1, c, max(2, int(rng.uniform(50, 110) * s)), cv2.LINE_AA)
            cv2.line(img, p0, p1, tuple(min(1.0, v * 1.6) for v in c), max(1, int(10 * s)), cv2.LINE_AA)
        elif kind == "paper":
            wp, hp = rng.uniform(600, 1600) * s, rng.uniform(400, 1200) * s
            rect = cv2.boxPoints(((cx, cy), (wp, hp), rng.uniform(0, 180)))
            cv2.fillPoly(img, [rect.astype(np.int32)], (float(rng.uniform(0.8, 0.95)),) * 3, cv2.LINE_AA)
            for k in range(int(rng.integers(3, 12))):
                a = rect[0] + (rect[1] - rect[0]) * 0.1 + (rect[3] - rect[0]) * (0.1 + 0.07 * k)
                b = a + (rect[1] - rect[0]) * rng.uniform(0.3, 0.8)
                if 0.1 + 0.07 * k < 0.92:
                    cv2.line(img, tuple(a.astype(int)), tuple(b.astype(int)), (0.15, 0.15, 0.2), max(1, int(8 * s)), cv2.LINE_AA)
        elif kind == "screw":
            r = rng.uniform(60, 140) * s
            hexa = np.array([[cx + r * np.cos(a), cy + r * np.sin(a)] for a in np.linspace(0, 2 * np.pi, 7)[:-1] + rng.uniform(0, 1)])
            cv2.fillPoly(img, [hexa.astype(np.int32)], col, cv2.LINE_AA)
            cv2.circle(img, (int(cx), int(cy)), int(r * 0.5), tuple(c * 0.5 for c in col), -1, cv2.LINE_AA)
        elif kind == "ruler":
            ang = rng.uniform(0, np.pi)
            length, width = rng.uniform(1500, 3500) * s, rng.uniform(150, 260) * s
            rect = cv2.boxPoints(((cx, cy), (length, width), np.degrees(ang)))
            cv2.fillPoly(img, [rect.astype(np.int32)], (0.85, 0.88, 0.9), cv2.LINE_AA)
            a, b = rect[1], rect[2]
            e = (rect[0] - rect[1]) / np.linalg.norm(rect[0] - rect[1])
            for k in range(int(np.linalg.norm(b - a) / (18 * s))):
                p = a + (b - a) * k / max(1, np.linalg.norm(b - a) / (18 * s))
                tick = (0.25 if k % 10 == 0 else 0.12 if k % 5 == 0 else 0.07) * width
                cv2.line(img, tuple(p.astype(int)), tuple((p + e * tick).astype(int)), (0.1, 0.1, 0.1), max(1, int(3 * s)), cv2.LINE_AA)
        elif kind == "text":
            txt = "".join(rng.choice(list("ABCDEFGHKLMNPRSTUVWXYZ0123456789 -/")) for _ in range(int(rng.integers(4, 14))))
            _text(img, txt, (int(cx), int(cy)), rng.uniform(2, 6) * s, rng.uniform(0, 0.4, 3), max(1, int(rng.uniform(4, 14) * s)))
        else:  # rubber band
            axes = (int(rng.uniform(150, 400) * s), int(rng.uniform(80, 300) * s))
            cv2.ellipse(img, (int(cx), int(cy)), axes, rng.uniform(0, 180), 0, 360, tuple(float(v) for v in rng.uniform(0.1, 0.9, 3)), max(2, int(14 * s)), cv2.LINE_AA)


def draw_specks(img: np.ndarray, rng: np.random.Generator) -> None:
    """Dust, crumbs and stains: small dark and light dots anywhere (also next to the key)."""
    H, W = img.shape[:2]
    s = W / 4000.0
    for _ in range(int(rng.integers(40, 200))):
        r = max(1, int(rng.uniform(1.5, 7) * s))
        tone = float(rng.uniform(0.0, 0.3) if rng.random() < 0.6 else rng.uniform(0.7, 1.0))
        cv2.circle(img, (int(rng.uniform(0, W)), int(rng.uniform(0, H))), r, (tone, tone, tone), -1, cv2.LINE_AA)


def _text(img: np.ndarray, txt: str, org: tuple[int, int], scale: float, colour, thick: int) -> None:
    """putText for float images: draw the glyphs into an 8-bit mask, then blend the colour in."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    (tw, th), base = cv2.getTextSize(txt, font, scale, thick)
    H, W = img.shape[:2]
    x0, y0 = max(0, org[0]), max(0, org[1] - th - thick)
    x1, y1 = min(W, org[0] + tw + thick), min(H, org[1] + base + thick)
    if x1 <= x0 or y1 <= y0:
        return
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.putText(mask, txt, (org[0] - x0, org[1] - y0), font, scale, 255, thick, cv2.LINE_AA)
    a = (mask.astype(np.float32) / 255.0)[..., None]
    roi = img[y0:y1, x0:x1]
    roi += a * (np.asarray(colour, np.float32) - roi)


def illumination(size: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """(h, w, 3) float32 multiplicative light: a lamp's falloff, a gradient, vignetting, a tint."""
    W, H = size
    h, w = max(8, H // 8), max(8, W // 8)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    lx, ly = rng.uniform(-0.3, 1.3) * w, rng.uniform(-0.3, 1.3) * h
    r2 = ((xx - lx) ** 2 + (yy - ly) ** 2) / float(max(h, w)) ** 2
    lamp = 1.0 / (1.0 + rng.uniform(0.8, 3.0) * r2)
    ang = rng.uniform(0, 2 * np.pi)
    grad = 1 + rng.uniform(0, 0.25) * ((xx / w - 0.5) * np.cos(ang) + (yy / h - 0.5) * np.sin(ang))
    vig = 1 - rng.uniform(0.1, 0.35) * (((xx / w - 0.5) ** 2 + (yy / h - 0.5) ** 2) * 2)
    lum = lamp * grad * vig
    lum = lum / np.percentile(lum, 90) * rng.uniform(0.85, 1.1)
    tint = np.array([rng.uniform(0.85, 1.1), 1.0, rng.uniform(0.85, 1.15)], np.float32)  # B, G, R
    field = lum[..., None].astype(np.float32) * tint
    return cv2.resize(field, (W, H), interpolation=cv2.INTER_LINEAR)
