"""The projectivity T between photo pixels and the blade frame (the paper's eqs 1–5).

T maps a photo point (x, y) px to blade-frame (u, v) mm: [u, v, 1] ~ T [x, y, 1], with
T = [[A, B, C], [D, E, F], [G, H, 1]]. Each correspondence gives the two linear equations (4), (5)
in the eight unknowns; four give the 8 x 8 system of the paper, more are solved by least squares.
Both sides are first translated and scaled to unit size (Hartley's normalisation) so the system
stays well conditioned for 4000 px photos against 30 mm blades; T is denormalised afterwards.

Pixel convention: the centre of the top-left pixel is (0, 0), x to the right, y down (OpenCV's).
"""

from __future__ import annotations

import itertools

import numpy as np

from shared.errors import UserError
from shared.schemas.annotations import CORNER_NAMES, Corners

# Below this many px² the blade covers too few pixels for a key to be traced from it
# (a 30 mm blade at 1 px/mm is already 260 px²; a real photo gives 50 000 px² or more).
MIN_CORNER_AREA_PX2 = 400.0
# A corner closer than this to the line through two others makes the quadrilateral degenerate.
MIN_CORNER_HEIGHT_PX = 2.0


class CornerError(UserError):
    """The blade's corners cannot define a projectivity."""


class MissingCorner(CornerError):
    pass


class DegenerateCorners(CornerError):
    pass


class CollinearCorners(DegenerateCorners):
    pass


class SelfIntersectingCorners(DegenerateCorners):
    pass


class NonConvexCorners(DegenerateCorners):
    pass


class TinyCorners(DegenerateCorners):
    pass


def _normaliser(points: np.ndarray) -> np.ndarray:
    """(3, 3) similarity taking ``points`` (n, 2) to centroid 0, mean distance sqrt(2)."""
    centre = points.mean(axis=0)
    scale = np.sqrt(((points - centre) ** 2).sum(axis=1)).mean()
    if not np.isfinite(scale) or scale <= 0:
        raise DegenerateCorners("the correspondences all lie on one point")
    k = np.sqrt(2.0) / scale
    return np.array([[k, 0, -k * centre[0]], [0, k, -k * centre[1]], [0, 0, 1.0]])


def _apply(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    h = points @ m[:, :2].T + m[:, 2]
    return h[:, :2] / h[:, 2:3]


def paper_system(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's linear system M h = b, eqs (4) and (5) for every pair: M (2n, 8), b (2n,).

    Unknowns h = (A, B, C, D, E, F, G, H); src (x, y), dst (u, v).
    """
    x, y = src[:, 0], src[:, 1]
    u, v = dst[:, 0], dst[:, 1]
    one, zero = np.ones_like(x), np.zeros_like(x)
    rows_u = np.stack([x, y, one, zero, zero, zero, -x * u, -y * u], axis=1)  # eq (4)
    rows_v = np.stack([zero, zero, zero, x, y, one, -x * v, -y * v], axis=1)  # eq (5)
    m = np.empty((2 * len(x), 8))
    m[0::2], m[1::2] = rows_u, rows_v
    b = np.empty(2 * len(x))
    b[0::2], b[1::2] = u, v
    return m, b


def fit_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """T (3, 3) with T[2, 2] = 1 mapping src (n, 2) onto dst (n, 2), n >= 4.

    Exactly determined for n = 4 (the paper's eight equations), least squares for n > 4.
    """
    src = np.asarray(src, float).reshape(-1, 2)
    dst = np.asarray(dst, float).reshape(-1, 2)
    if len(src) != len(dst) or len(src) < 4:
        raise ValueError("fit_homography needs the same number (>= 4) of src and dst points")
    ns, nd = _normaliser(src), _normaliser(dst)
    m, b = paper_system(_apply(ns, src), _apply(nd, dst))
    if len(src) == 4:
        try:
            h = np.linalg.solve(m, b)
        except np.linalg.LinAlgError:
            raise DegenerateCorners("the corners do not determine a projectivity (singular system)") from None
    else:
        h, *_ = np.linalg.lstsq(m, b, rcond=None)
    t_norm = np.append(h, 1.0).reshape(3, 3)
    t = np.linalg.inv(nd) @ t_norm @ ns
    if not np.all(np.isfinite(t)) or abs(t[2, 2]) < 1e-15:
        raise DegenerateCorners("the corners do not determine a projectivity")
    return t / t[2, 2]


def apply_homography(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map points (n, 2) through T (3, 3): (n, 2). Points on T's line at infinity give inf."""
    points = np.asarray(points, float).reshape(-1, 2)
    h = points @ t[:, :2].T + t[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :2] / h[:, 2:3]


def homogeneous_w(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The third homogeneous coordinate of T p (n,): its sign tells which side of the horizon p is."""
    points = np.asarray(points, float).reshape(-1, 2)
    return points @ t[2, :2] + t[2, 2]


def blade_rectangle(length: float, width: float) -> np.ndarray:
    """O, P, R, Q in the blade frame (4, 2) mm."""
    return np.array([[0.0, 0.0], [length, 0.0], [length, width], [0.0, width]])


def corner_array(corners: Corners | None) -> np.ndarray:
    """O, P, R, Q as (4, 2) px, or ``MissingCorner`` naming the absent ones."""
    values = {n: getattr(corners, n) if corners is not None else None for n in CORNER_NAMES}
    missing = [n for n, v in values.items() if v is None]
    if missing:
        names = ", ".join(missing)
        raise MissingCorner(
            f"annotations: corner{'s' if len(missing) > 1 else ''} {names} missing "
            "(the four corners O, P, R, Q of the blade are needed)"
        )
    return np.array([values[n] for n in CORNER_NAMES], float)


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _segments_cross(p1, p2, p3, p4) -> bool:
    d1, d2 = _cross(p3, p4, p1), _cross(p3, p4, p2)
    d3, d4 = _cross(p1, p2, p3), _cross(p1, p2, p4)
    return d1 * d2 < 0 and d3 * d4 < 0


def signed_area(quad: np.ndarray) -> float:
    """Shoelace area (px²) of a polygon (n, 2); negative when O, P, R, Q run as on a face-up photo."""
    x, y = quad[:, 0], quad[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def validate_corners(quad: np.ndarray) -> None:
    """Refuse corners O, P, R, Q (4, 2) px that cannot be the image of a rectangle.

    The perspective image of a rectangle in front of the camera is a convex quadrilateral, so
    anything else is a labelling mistake; the message names it.
    """
    for i, j in itertools.combinations(range(4), 2):
        if np.hypot(*(quad[i] - quad[j])) < MIN_CORNER_HEIGHT_PX:
            a, b = CORNER_NAMES[i], CORNER_NAMES[j]
            raise DegenerateCorners(f"corners {a} and {b} coincide ({quad[i].tolist()} px)")
    for tri in itertools.combinations(range(4), 3):
        p = quad[list(tri)]
        sides = [np.hypot(*(p[k] - p[(k + 1) % 3])) for k in range(3)]
        height = abs(_cross(p[0], p[1], p[2])) / max(sides)
        if height < MIN_CORNER_HEIGHT_PX:
            names = ", ".join(CORNER_NAMES[k] for k in tri)
            raise CollinearCorners(f"corners {names} are collinear (within {MIN_CORNER_HEIGHT_PX:g} px)")
    o, p, r, q = quad
    if _segments_cross(o, p, r, q) or _segments_cross(p, r, q, o):
        raise SelfIntersectingCorners(
            "corners form a self-intersecting quadrilateral: give them in the order "
            "O (shoulder, lower edge), P (tip, lower edge), R (tip, upper edge), Q (shoulder, upper edge)"
        )
    turns = [_cross(quad[k], quad[(k + 1) % 4], quad[(k + 2) % 4]) for k in range(4)]
    if not (all(s > 0 for s in turns) or all(s < 0 for s in turns)):
        raise NonConvexCorners(
            "corners form a non-convex quadrilateral, which no photo of a rectangular blade can show"
        )
    area = abs(signed_area(quad))
    if area < MIN_CORNER_AREA_PX2:
        raise TinyCorners(
            f"corners enclose only {area:.0f} px² (at least {MIN_CORNER_AREA_PX2:g} px² needed): "
            "the blade is too small in the photo"
        )


def photo_to_blade(corners: Corners | None, length: float, width: float) -> np.ndarray:
    """T (3, 3) from the validated corners: photo px → blade-frame mm."""
    quad = corner_array(corners)
    validate_corners(quad)
    return fit_homography(quad, blade_rectangle(length, width))


def is_mirrored(quad: np.ndarray) -> bool:
    """True when O, P, R, Q run the way a mirror image (or swapped O/Q, P/R labels) would.

    Seen from +z (the photographed face) with x to the right, y runs up, so on a y-down photo
    O → P → R → Q has a negative shoelace area.
    """
    return signed_area(quad) > 0


def pixels_per_mm(quad: np.ndarray, length: float, width: float) -> float:
    """The photo's mean resolution on the blade (px/mm): sqrt(corner area px² / blade area mm²)."""
    return float(np.sqrt(abs(signed_area(quad)) / (length * width)))
