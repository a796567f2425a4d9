"""Photo + annotations + blank → key.stl and its companions: the stages run in order, timed.

``reconstruct`` is pure (arrays in, arrays out); ``reconstruct_to_dir`` decodes the photo, runs it,
encodes every output and moves them into OUTDIR together (``shared.files.staged_outputs``), so a
failure at any point leaves no file of this run behind. Every check on the input (corners, curves,
resolution) runs before the first expensive stage, so bad input is refused quickly.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from concurrent.futures import Executor
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from pathlib import Path

import cv2
import numpy as np

from services.worker.reconstruct import curves as curves_mod
from services.worker.reconstruct import homography as hg
from services.worker.reconstruct import mesh as mesh_mod
from services.worker.reconstruct import overlay as overlay_mod
from services.worker.reconstruct import rectify as rectify_mod
from services.worker.reconstruct import sections as sections_mod
from services.worker.reconstruct.photo import PhotoInfo, decode_photo, photo_info, read_photo_bytes
from services.worker.threads import executor
from shared.errors import UserError
from shared.files import staged_outputs
from shared.schemas.annotations import Annotations
from shared.schemas.blank import BlankSpec

MAX_CLOUD_POINTS = 30_000_000  # ~360 MB of float32: beyond it the options ask for too fine a cloud
OUTPUT_FILES = ("key.stl", "points.ply", "curves.json", "rectified.png", "overlay.png", "report.json")


@dataclass(frozen=True)
class ReconstructOptions:
    """Knobs of a run (mm, px). The defaults are the CLI's; Celery workers run with
    ``threads=Settings.worker_threads`` (1), so that worker processes, not threads, use the cores."""

    px_per_mm: float | None = None  # rectified.png resolution; None: the photo's own, capped
    step_mm: float = curves_mod.DEFAULT_STEP_MM  # the paper's s
    point_spacing_mm: float = sections_mod.DEFAULT_POINT_SPACING_MM  # along each section
    handle_pitch_mm: float = sections_mod.DEFAULT_HANDLE_PITCH_MM  # between handle sections
    margin_mm: float = rectify_mod.DEFAULT_MARGIN_MM  # around the blade in rectified.png
    outside_tolerance_mm: float = curves_mod.OUTSIDE_TOLERANCE_MM
    max_megapixels: float = 100.0  # photo size limit, checked from the header
    overlay_max_side: int = overlay_mod.DEFAULT_MAX_SIDE  # px
    png_compression: int = 1  # zlib level 0-9: 1 is ~5x faster than the default 3 on photos
    threads: int = 2  # 1: the stages run in sequence (a worker process that must keep to one core)

    def __post_init__(self) -> None:
        bounds = {
            "step_mm": (0.001, 1.0), "point_spacing_mm": (0.005, 5.0), "handle_pitch_mm": (0.01, 50.0),
            "margin_mm": (0.0, 50.0), "outside_tolerance_mm": (0.0, 10.0), "max_megapixels": (0.01, 1e4),
            "overlay_max_side": (16, 100_000), "png_compression": (0, 9), "threads": (1, 64),
        }
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "px_per_mm":
                if v is not None and not (np.isfinite(v) and v > 0):
                    raise UserError(f"px_per_mm must be a positive number, not {v}")
                continue
            lo, hi = bounds[f.name]
            if not (np.isfinite(v) and lo <= v <= hi):
                raise UserError(f"{f.name} must lie in [{lo:g}, {hi:g}], not {v}")


@dataclass
class Reconstruction:
    """Everything a run computed, in memory (mm, blade frame; px in the photo)."""

    blank: BlankSpec
    homography: np.ndarray  # (3, 3) photo px → blade mm
    corners_px: np.ndarray  # (4, 2) O, P, R, Q
    photo_px_per_mm: float  # the photo's resolution on the blade
    layout: rectify_mod.RectifiedLayout
    rectified: np.ndarray  # (rows, cols, 3) uint8 BGR
    overlay: np.ndarray  # (h', w', 3) uint8 BGR, scaled copy of the photo
    curves: curves_mod.RefinedCurves
    points: np.ndarray  # (n, 3) mm
    mesh: mesh_mod.KeyMesh
    mesh_info: dict
    analytic_volume_mm3: float
    timings: dict[str, float] = field(default_factory=dict)  # stage → seconds
    warnings: list[str] = field(default_factory=list)


@contextmanager
def _timed(timings: dict[str, float], stage: str) -> Iterator[None]:
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - t0


def _clicks(annotations: Annotations) -> dict[str, np.ndarray | None]:
    c = annotations.curves
    out: dict[str, np.ndarray | None] = {"upper": None, "lower": None}
    if c is not None:
        for name in out:
            pts = getattr(c, name)
            out[name] = None if pts is None else np.asarray(pts, float).reshape(-1, 2)
    return out


@dataclass
class Plan:
    """What the annotations and the blank determine, before any pixel is looked at."""

    homography: np.ndarray  # (3, 3) photo px → blade mm
    corners_px: np.ndarray  # (4, 2)
    photo_px_per_mm: float
    layout: rectify_mod.RectifiedLayout
    clicks: dict[str, np.ndarray | None]  # px
    curves: curves_mod.RefinedCurves
    warnings: list[str]


def plan(annotations: Annotations, blank: BlankSpec, photo_size: tuple[int, int],
         options: ReconstructOptions, timings: dict[str, float]) -> Plan:
    """Validate the corners and curves and fix the rectified layout; photo_size (w, h) px.

    Every check on the user's input is here, so a bad request fails in milliseconds.
    """
    warnings: list[str] = []
    if annotations.blank != blank.name:
        warnings.append(f"the annotations name blank {annotations.blank!r}; reconstructed with {blank.name!r}")
    with _timed(timings, "homography"):
        quad = hg.corner_array(annotations.corners)
        hg.validate_corners(quad)
        t = hg.fit_homography(quad, hg.blade_rectangle(blank.length, blank.width))
        photo_k = hg.pixels_per_mm(quad, blank.length, blank.width)
        if hg.is_mirrored(quad):
            warnings.append(
                "corners run O → P → R → Q the way a mirror image does: either O/Q and P/R are "
                "swapped or the photo is mirrored, and the key will be the mirror image"
            )
        w, h = photo_size
        outside = [n for n, p in zip(hg.CORNER_NAMES, quad, strict=True)
                   if not (-0.5 <= p[0] <= w - 0.5 and -0.5 <= p[1] <= h - 0.5)]
        if outside:
            warnings.append(f"corner{'s' if len(outside) > 1 else ''} {', '.join(outside)} outside the photo")
    sections_mod.blade_section(blank)  # a broken profile is bad input: refuse it here, not later
    clicks = _clicks(annotations)
    with _timed(timings, "curves"):
        curves = curves_mod.extract_curves(t, clicks, blank, options.step_mm, options.outside_tolerance_mm)
        for n, v in clicks.items():
            if v is not None and n not in blank.cut.curves:
                warnings.append(f"curves.{n} ignored: a {blank.cut.value} cut uses only {', '.join(blank.cut.curves)}")
    sections = len(curves.x) + 1 + blank.handle.length / options.handle_pitch_mm
    perimeter = 2 * (max(blank.width, blank.handle.width) + 2 * blank.thickness)
    estimate = sections * perimeter / options.point_spacing_mm
    if estimate > MAX_CLOUD_POINTS:
        raise UserError(
            f"the point cloud would have about {estimate / 1e6:.0f} million points (limit "
            f"{MAX_CLOUD_POINTS / 1e6:.0f} million): use a coarser step_mm or point_spacing_mm"
        )
    k = options.px_per_mm if options.px_per_mm is not None else rectify_mod.auto_px_per_mm(photo_k)
    layout = rectify_mod.make_layout(blank.length, blank.width, k, options.margin_mm)
    return Plan(t, quad, photo_k, layout, clicks, curves, warnings)


def render_rectified(image: np.ndarray, p: Plan) -> np.ndarray:
    """(rows, cols, 3) uint8 BGR: the photo in the blade frame."""
    return rectify_mod.rectify(image, p.homography, p.layout)


def render_overlay(image: np.ndarray, p: Plan, blank: BlankSpec, options: ReconstructOptions) -> np.ndarray:
    """(h', w', 3) uint8 BGR: the shrunk photo with corners, clicks and the refined curves."""
    t_inv = np.linalg.inv(p.homography)
    refined_px = {
        n: hg.apply_homography(t_inv, np.column_stack([p.curves.x, getattr(p.curves, n)]))
        for n in blank.cut.curves
    }
    shown = {n: v for n, v in p.clicks.items() if v is not None}
    return overlay_mod.draw_overlay(image, p.corners_px, shown, refined_px, options.overlay_max_side)


def build_solid(p: Plan, blank: BlankSpec, options: ReconstructOptions, timings: dict[str, float]
                ) -> tuple[np.ndarray, mesh_mod.KeyMesh, dict, float, list[str]]:
    """points (n, 3) mm, the mesh, its summary, the analytic volume (mm³) and warnings."""
    with _timed(timings, "sections"):
        points = sections_mod.point_cloud(blank, p.curves, options.point_spacing_mm, options.handle_pitch_mm)
    with _timed(timings, "mesh"):
        key = mesh_mod.key_mesh(blank, p.curves)
        info = mesh_mod.mesh_summary(key)
    with _timed(timings, "volume"):
        volume = mesh_mod.analytic_volume(blank, p.curves.x, p.curves.upper, p.curves.lower)
    warnings = []
    if not info["watertight"]:  # pragma: no cover - the CSG guarantees it; say so if it ever fails
        warnings.append("the mesh is not watertight")
    rel = abs(info["volume_mm3"] - volume) / volume
    if rel > 1e-3:  # pragma: no cover - same
        warnings.append(f"the mesh volume differs from the analytic volume by {100 * rel:.2f}%")
    return points, key, info, volume, warnings


def reconstruct(image: np.ndarray, annotations: Annotations, blank: BlankSpec,
                options: ReconstructOptions | None = None) -> Reconstruction:
    """Run every stage on a decoded photo (h, w, 3) uint8, in memory; ``UserError`` for bad input."""
    opt = options or ReconstructOptions()
    timings: dict[str, float] = {}
    p = plan(annotations, blank, (image.shape[1], image.shape[0]), opt, timings)
    with _timed(timings, "rectify"):
        rectified = render_rectified(image, p)
    with _timed(timings, "overlay"):
        overlay = render_overlay(image, p, blank, opt)
    points, key, info, volume, warnings = build_solid(p, blank, opt, timings)
    return Reconstruction(blank, p.homography, p.corners_px, p.photo_px_per_mm, p.layout, rectified,
                          overlay, p.curves, points, key, info, volume, timings, p.warnings + warnings)


def _png(image: np.ndarray, level: int) -> bytes:
    # Photographic pixels rarely repeat, so LZ77 matching costs time and gains little: Huffman
    # coding of rows under the cheap "sub" filter is ~2.5x faster than zlib level 1 with adaptive
    # filters, for a file ~15% smaller (measured on a 1334 x 1000 overlay of a 12 MP photo).
    params = [cv2.IMWRITE_PNG_COMPRESSION, level,
              cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
              cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
    ok, buf = cv2.imencode(".png", image, params)
    if not ok:  # pragma: no cover - encoding a uint8 BGR array cannot fail short of memory
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def build_report(blank: BlankSpec, p: Plan, n_points: int, mesh_info: dict, analytic_volume: float,
                 info: PhotoInfo | None, timings: dict[str, float], warnings: list[str]) -> dict:
    """report.json: what was reconstructed, how well, and how long each stage took."""
    lay = p.layout
    mesh = dict(mesh_info)
    mesh["analytic_volume_mm3"] = analytic_volume
    mesh["volume_rel_diff"] = abs(mesh["volume_mm3"] - analytic_volume) / analytic_volume
    return {
        "blank": blank.model_dump(mode="json"),
        "px_per_mm": lay.px_per_mm,
        "photo": None if info is None else {
            "width": info.width, "height": info.height, "format": info.format,
            "exif_orientation": info.exif_orientation,
        },
        "photo_px_per_mm": round(p.photo_px_per_mm, 3),
        "rectified": {
            "px_per_mm": lay.px_per_mm, "margin_mm": lay.margin_mm, "size": list(lay.size),
            "pixel_to_blade": "x = (j + 0.5)/k - margin, y = width + margin - (i + 0.5)/k",
        },
        "homography": np.round(p.homography, 12).tolist(),
        "curves": {"s": p.curves.step, "points": len(p.curves.x), "used": list(blank.cut.curves)},
        "point_cloud": {"points": int(n_points)},
        "mesh": mesh,
        "timings_s": {k: round(v, 4) for k, v in timings.items()},
        "warnings": list(warnings),
        "outputs": list(OUTPUT_FILES),
    }


def reconstruct_to_dir(photo: Path | bytes, annotations: Annotations, blank: BlankSpec,
                       outdir: Path, options: ReconstructOptions | None = None, *,
                       report_extra: dict | None = None, image: np.ndarray | None = None) -> dict:
    """Decode, reconstruct and write key.stl, points.ply, curves.json, rectified.png,
    overlay.png and report.json into ``outdir`` all together; returns the report.

    ``report_extra`` (JSON-serialisable) is merged into report.json's top level, so a caller's
    own block (e.g. the vision step's) is written in the same all-or-nothing set. ``image``: the
    photo already decoded (the vision step needs its pixels first), so it is not decoded twice.

    The photo's header is checked first, then the annotations; nothing is created in ``outdir``
    unless every stage succeeded. The pixel work (decode, then the rectified image and the overlay
    side by side, each encoded as PNG) runs in worker threads while this one builds the solid,
    which needs no pixels: all of it is mostly C code that releases the GIL (libjpeg, OpenCV,
    GEOS, manifold3d), so on two cores the stages overlap.
    """
    opt = options or ReconstructOptions()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    data = read_photo_bytes(photo)
    with _timed(timings, "header"):
        info = photo_info(data, opt.max_megapixels)
    if image is not None and image.shape[:2] != (info.height, info.width):
        raise ValueError(f"decoded image {image.shape[1]}x{image.shape[0]} is not the photo's {info.width}x{info.height}")
    p = plan(annotations, blank, (info.width, info.height), opt, timings)
    rect_times: dict[str, float] = {}
    overlay_times: dict[str, float] = {}

    def overlay_png(image: np.ndarray) -> bytes:
        with _timed(overlay_times, "overlay"):
            overlay = render_overlay(image, p, blank, opt)
        with _timed(overlay_times, "encode_overlay_png"):
            return _png(overlay, opt.png_compression)

    def pixel_work(pool: Executor) -> dict[str, bytes]:
        with _timed(rect_times, "decode"):
            pixels = decode_photo(data, info) if image is None else image
        overlay = pool.submit(overlay_png, pixels)  # on the second core, beside the rectification
        try:
            with _timed(rect_times, "rectify"):
                rectified = render_rectified(pixels, p)
            with _timed(rect_times, "encode_rectified_png"):
                rect_png = _png(rectified, opt.png_compression)
        finally:
            overlay_bytes = overlay.result()
        return {"rectified.png": rect_png, "overlay.png": overlay_bytes}

    with executor(min(opt.threads, 2), "keyprint-pixels") as pool:
        pixels = pool.submit(pixel_work, pool)
        try:
            points, key, info_mesh, volume, more = build_solid(p, blank, opt, timings)
            with _timed(timings, "encode_solid"):
                blobs = {
                    "key.stl": mesh_mod.stl_bytes(key),
                    "points.ply": sections_mod.ply_bytes(points),
                    "curves.json": json.dumps(p.curves.as_json()).encode(),
                }
        finally:
            images = pixels.result()  # a photo error (corrupt pixels) is raised here
    blobs.update(images)
    timings.update(rect_times)
    timings.update(overlay_times)
    warnings = p.warnings + more
    if info.exif_orientation != 1:
        warnings.append(
            f"the photo's EXIF orientation is {info.exif_orientation}: a viewer shows it rotated or "
            "flipped, but annotations are read in stored-pixel coordinates"
        )
    with staged_outputs(Path(outdir)) as stage:
        with _timed(timings, "write"):
            for name, blob in blobs.items():
                (stage / name).write_bytes(blob)
        timings["total"] = time.perf_counter() - t_start
        report = build_report(blank, p, len(points), info_mesh, volume, info, timings, warnings)
        report.update(report_extra or {})
        (stage / "report.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return report
