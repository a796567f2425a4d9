"""A pinhole camera looking at a key that lies flat on a table, and the homographies it implies.

World = the blade frame (mm): the key's back face lies on the table z = 0, the photographed face
is z = thickness. Camera frame as in OpenCV: x right, y down, z forward; image pixels with the
centre of the top-left pixel at (0, 0).

The pose is drawn like a hand-held shot: a random in-plane rotation (any angle), a tilt of the
optical axis away from the table's normal (towards a random azimuth), a focal length of a phone
camera (horizontal field of view 45-70 degrees) and a distance chosen so that the blade's centre
is imaged at the requested scale (px per mm, the square root of the local area scale). Lens
distortion is not modelled: the pipeline models the photo as a homography of the face plane, and
phones undistort in camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.schemas.blank import BlankSpec

FOV_DEG = (45.0, 70.0)  # horizontal field of view of the simulated lens
PX_PER_MM_AT_4000 = 45.0  # target scale for a 4000-px-wide (12 MP) photo; scales with size
SCALE_JITTER = 0.06  # relative spread of the achieved scale around the target
EDGE_MARGIN_FRAC = 0.03  # the whole key stays this far (of the image's short side) from the border


@dataclass(frozen=True)
class Camera:
    """Intrinsics ``K`` (3, 3), pose ``R`` (3, 3) and ``t`` (3,) mm: X_cam = R X_world + t."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]  # (width, height) px
    tilt_deg: float
    rotation_deg: float
    azimuth_deg: float

    @property
    def centre(self) -> np.ndarray:
        """The camera's centre in the blade frame (mm)."""
        return -self.R.T @ self.t

    def project(self, pts: np.ndarray) -> np.ndarray:
        """(n, 3) world mm -> (n, 2) image px."""
        cam = pts @ self.R.T + self.t
        uvw = cam @ self.K.T
        return uvw[:, :2] / uvw[:, 2:3]

    def homography(self, z: float) -> np.ndarray:
        """(3, 3) H mapping (x, y, 1) on the plane z (mm) to image px (homogeneous), H[2,2] = 1."""
        H = self.K @ np.column_stack([self.R[:, 0], self.R[:, 1], self.R[:, 2] * z + self.t])
        return H / H[2, 2]

    def local_scale(self, z: float, xy: tuple[float, float]) -> float:
        """px per mm at a point of plane z: sqrt(|det J|) of the homography there."""
        return local_scale(self.homography(z), xy)


def local_scale(H: np.ndarray, xy: tuple[float, float]) -> float:
    x, y = xy
    p = H @ np.array([x, y, 1.0])
    w = p[2]
    J = (H[:2, :2] * w - np.outer(p[:2], H[2, :2])) / w**2
    return float(np.sqrt(abs(np.linalg.det(J))))


def apply_homography(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(n, 2) -> (n, 2)."""
    xy = np.asarray(xy, float)
    p = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    return p[:, :2] / p[:, 2:3]


def target_px_per_mm(size: tuple[int, int]) -> float:
    """About 45 px/mm at 4000x3000 and 18 px/mm at 1600x1200 (the same framing, any sensor)."""
    w, h = size
    return PX_PER_MM_AT_4000 * min(max(w, h) / 4000.0, min(w, h) / 3000.0)


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def key_outline_points(blank: BlankSpec) -> np.ndarray:
    """(8, 3) mm: corners of the key's bounding box (handle and blade, both faces)."""
    hl, hw, w, t = blank.handle.length, blank.handle.width, blank.width, blank.thickness
    y0, y1 = min(0.0, w / 2 - hw / 2), max(w, w / 2 + hw / 2)
    pts = [(x, y, z) for x in (-hl, blank.length) for y in (y0, y1) for z in (0.0, t)]
    return np.array(pts, float)


def random_camera(
    blank: BlankSpec,
    size: tuple[int, int],
    rng: np.random.Generator,
    *,
    tilt_deg: float | None = None,
    max_tilt_deg: float = 40.0,
    px_per_mm: float | None = None,
) -> Camera:
    """A hand-held pose in which the whole key is in the frame at about the target scale.

    ``tilt_deg`` fixes the tilt (the benchmark sweeps it); otherwise it is uniform in
    [0, max_tilt_deg]. Raises ``ValueError`` if the key cannot be framed (image too narrow).
    """
    W, H = size
    scale = (px_per_mm or target_px_per_mm(size)) * (1 + rng.uniform(-SCALE_JITTER, SCALE_JITTER))
    tilt = np.radians(rng.uniform(0, max_tilt_deg) if tilt_deg is None else tilt_deg)
    fov = np.radians(rng.uniform(*FOV_DEG))
    f = (W / 2) / np.tan(fov / 2)
    K = np.array([[f, 0, W / 2 - 0.5 + rng.uniform(-0.01, 0.01) * W],
                  [0, f, H / 2 - 0.5 + rng.uniform(-0.01, 0.01) * H], [0, 0, 1.0]])
    centre_w = np.array([(blank.length - blank.handle.length) / 2, blank.width / 2, blank.thickness])
    corners = key_outline_points(blank)
    margin = EDGE_MARGIN_FRAC * min(W, H)
    for _attempt in range(200):
        rot = rng.uniform(0, 2 * np.pi)
        az = rng.uniform(0, 2 * np.pi)
        # Looking straight down: camera x = world x, camera y = -world y, camera z = -world z.
        R0 = np.diag([1.0, -1.0, -1.0])
        R_roll = _rot(np.array([0, 0, 1.0]), rot)  # spin the key in the image
        R_tilt = _rot(np.array([np.cos(az), np.sin(az), 0.0]), tilt)  # then tip the camera
        R = R_tilt @ R_roll @ R0
        # Put the key's centre somewhere in the middle part of the frame.
        u0 = W / 2 + rng.uniform(-0.12, 0.12) * W
        v0 = H / 2 + rng.uniform(-0.12, 0.12) * H
        ray = np.linalg.solve(K, np.array([u0, v0, 1.0]))
        dist = f / scale
        for _ in range(4):  # distance so that the scale at the blade's centre is as wanted
            t = ray / ray[2] * dist - R @ centre_w
            cam = Camera(K, R, t, (W, H), float(np.degrees(tilt)), float(np.degrees(rot)), float(np.degrees(az)))
            blade_mid = (blank.length / 2, blank.width / 2)
            dist *= cam.local_scale(blank.thickness, blade_mid) / scale
        t = ray / ray[2] * dist - R @ centre_w
        cam = Camera(K, R, t, (W, H), float(np.degrees(tilt)), float(np.degrees(rot)), float(np.degrees(az)))
        uv = cam.project(corners)
        depth = (corners @ R.T + t)[:, 2]
        if depth.min() <= 1.0:
            continue
        if uv[:, 0].min() >= margin and uv[:, 0].max() <= W - 1 - margin and \
                uv[:, 1].min() >= margin and uv[:, 1].max() <= H - 1 - margin:
            return cam
    raise ValueError(f"cannot frame blank {blank.name} in a {W}x{H} photo at {scale:.1f} px/mm")
