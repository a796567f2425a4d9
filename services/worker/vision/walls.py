"""Where the key's side walls show beside its face edges, from the camera implied by the corners.

Under tilt (and off the optical axis even without it) a photo shows the key's vertical walls
beside the face: the bitting flanks, the blade's sides, the groove's wall. The wall's far edge
(against the table, or the groove floor) is often the strongest edge near the face edge, and
it lies outside the face by the wall's projected width. The face-plane homography ``H`` (mm →
px) fixes the camera's pose once its focal length is known, and the focal length follows from
``H`` itself (the two columns of ``K⁻¹H`` are orthogonal and of equal length), with the
principal point at the image's centre and square pixels; where that is ill-conditioned (a
nearly frontal view) a phone-like field of view is assumed. Projecting a face edge's copy at
the back (z = face - thickness) then gives where the wall ends.
"""

from __future__ import annotations

import numpy as np

from services.worker.vision.edges import apply_h

PRIOR_FOCAL_FRAC = 0.95  # focal length / image width of a typical phone main camera (~55 deg)


def camera_from_homography(
    H: np.ndarray, size: tuple[int, int], focal: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K (3,3), R (3,3), T (3,)) with ``px ~ K (R [x, y, 0] + T)`` for face-plane mm (x, y).

    ``focal`` (px) poses the camera at that focal length instead of the one ``H`` implies (for a
    nearly frontal view, where that one is ill-conditioned)."""
    w, h = size
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    Hc = np.array([[1, 0, -c[0]], [0, 1, -c[1]], [0, 0, 1.0]]) @ H
    f = _implied_focal(Hc, w) if focal is None else float(focal)
    Kc = np.diag([f, f, 1.0])
    M = np.linalg.inv(Kc) @ Hc
    lam = 2.0 / (np.linalg.norm(M[:, 0]) + np.linalg.norm(M[:, 1]))
    if M[2, 2] * lam < 0:
        lam = -lam
    r1, r2, t = lam * M[:, 0], lam * M[:, 1], lam * M[:, 2]
    r3 = np.cross(r1, r2)
    u, _, vt = np.linalg.svd(np.column_stack([r1, r2, r3]))
    R = u @ vt
    if -(R.T @ t)[2] < 0:  # the camera must sit on the face's side (+z)
        R[:, 2] = -R[:, 2]
    K = np.array([[f, 0, c[0]], [0, f, c[1]], [0, 0, 1.0]])
    return K, R, t


def _implied_focal(Hc: np.ndarray, w: int) -> float:
    """The focal length (px) that makes the columns of ``K⁻¹ Hc`` orthogonal and alike (``Hc``: the
    homography about the image's centre), or a phone's where neither condition is usable."""
    a1, b1, c1 = Hc[:, 0]
    a2, b2, c2 = Hc[:, 1]
    cands = []
    d1 = c1 * c2
    if abs(d1) > 1e-12:
        cands.append((abs(d1), -(a1 * a2 + b1 * b2) / d1))
    d2 = c1 * c1 - c2 * c2
    if abs(d2) > 1e-12:
        cands.append((abs(d2), -(a1 * a1 + b1 * b1 - a2 * a2 - b2 * b2) / d2))
    for _, f2 in sorted(cands, reverse=True):
        if f2 > 0 and 0.4 * w <= np.sqrt(f2) <= 4.0 * w:
            return float(np.sqrt(f2))
    return PRIOR_FOCAL_FRAC * w


def wall_offsets(
    H: np.ndarray, size: tuple[int, int], thickness: float, base: np.ndarray, normal: np.ndarray,
    focal: float | None = None,
) -> np.ndarray:
    """(n,) mm along each profile's normal: where the wall below the face edge at ``base`` ends.

    ``base``/``normal`` (n, 2) face-plane mm. The back copy of each point (``thickness`` below)
    is projected into the photo and mapped back onto the face plane; its offset along the
    normal is where the wall's far edge appears (0 where the wall is hidden behind the face is
    not distinguished: the sign tells the side). ``focal`` as for ``camera_from_homography``.
    """
    K, R, t = camera_from_homography(H, size, focal)
    pts = np.column_stack([base, np.full(len(base), -thickness)])
    cam = pts @ R.T + t
    uvw = cam @ K.T
    px = uvw[:, :2] / uvw[:, 2:3]
    back = apply_h(np.linalg.inv(H), px)
    return np.einsum("ij,ij->i", back - base, normal)
