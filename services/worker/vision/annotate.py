"""Improve a person's annotations from the photo itself, before the reconstruction runs.

``improve_annotations`` refines the corners and the curves (``refine``), decodes the bitting of
coded blanks, and optionally replaces the traced edge by the decoded code's exact geometry
(``snap_to_code``). It returns new ``Annotations`` for the pipeline and a JSON-ready report with
the raw-click curves beside the refined ones, the confidences and the decoded code. The pipeline
itself is untouched: the improved annotations are ordinary clicks (dense ones).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from services.worker.bitting.decode import decode_bitting
from services.worker.bitting.snap import snap_to_code as snap_curve
from services.worker.reconstruct.pipeline import ReconstructOptions, plan
from services.worker.vision import confidence as conf
from services.worker.vision.edges import apply_h, homography, to_gray
from services.worker.vision.refine import (
    CORNER_NAMES,
    blade_frame,
    corners_array,
    px_per_mm,
    refine_corners,
    refine_curve,
)
from services.worker.vision.trace import MAX_TRACE_PPM
from shared.errors import UserError
from shared.files import atomic_write_text
from shared.schemas.annotations import Annotations
from shared.schemas.blank import BlankSpec, Cut


def _grid_curves(annotations: Annotations, blank: BlankSpec, size: tuple[int, int]):
    """The pipeline's own view of some annotations: its plan (validation, homography, curves)."""
    return plan(annotations, blank, size, ReconstructOptions(), {})


def _curves_json(p, blank: BlankSpec) -> dict:
    out = {"x": np.round(p.curves.x, 4).tolist()}
    for n in blank.cut.curves:
        out[n] = np.round(getattr(p.curves, n), 4).tolist()
    return out


def decode_code(blank: BlankSpec, p) -> dict | None:
    """The bitting decode of the planned curves, per bitted curve, or None for uncoded blanks."""
    if blank.bitting is None or blank.cut is Cut.track:
        return None
    out = {"upper": decode_bitting(blank, p.curves.x, p.curves.upper).to_dict()}
    if blank.cut is Cut.double_edge:
        out["lower"] = decode_bitting(blank, p.curves.x, blank.width - p.curves.lower).to_dict()
    return out


def _auto_curves(gray: np.ndarray, annotations: Annotations, blank: BlankSpec, cr,
                 image: np.ndarray | None = None) -> tuple[Annotations, dict, dict]:
    """Annotations whose curves are found in the photo (in the refined corners).

    A coded edge (a blank with a bitting specification) is the best-supported code's edge; every
    other curve (tracks, uncoded edges) is traced as the best path through the rectified blade.
    Either is then snapped to the photo by the refinement, like clicks; ``cr`` is the corners'
    refinement (``refine_corners``), shared with the refinement step. Also returns the found
    edges (name -> (n, 2) mm in the refined corners: a code's on the 0.02 mm grid, for
    ``_prefer_code``; a traced one, for ``_trace_disagreement``). ``image``: the photo itself, whose
    colour the trace also sees (a face edge of the table's brightness but not its colour).
    """
    from services.worker.vision.autocurves import find_code_edge, trace_curves

    H = homography(blade_frame(blank), corners_array(cr.corners))
    curves, info, coarse = {}, {}, {}
    if blank.bitting is not None and blank.cut is not Cut.track:
        found = {}
        for name in blank.cut.curves:
            _, edge_mm, meta = find_code_edge(gray, blank, cr.corners, name)
            found[name] = (edge_mm, {"method": "code", **meta})
    else:
        found = trace_curves(gray, blank, cr.corners, coarse, image if image is not None and image.ndim == 3 else None)
    # a found curve lies on the blade (a trace's ends carried along its slope may leave it)
    found = {n: (_on_blade(mm, blank), meta) for n, (mm, meta) in found.items()}
    # a traced curve is checked against its snap as the halved trace was (what the check was measured on)
    models = {n: _on_blade(coarse[n], blank) if n in coarse else mm for n, (mm, meta) in found.items()}
    for name, (edge_mm, meta) in found.items():
        curves[name] = [tuple(map(float, p)) for p in apply_h(H, edge_mm)]
        info[name] = meta
    # the curves were found in the refined corners' frame: they go with those corners (with the
    # clicked or proposed ones, a corner the refinement moved far would put them off the blade)
    corners = {n: cr.corners[n] for n in CORNER_NAMES}
    return Annotations(blank=annotations.blank, corners=corners, curves=curves), info, models


def _prefer_code(snapped_px: np.ndarray, model_mm: np.ndarray, blank: BlankSpec, corners: dict) -> tuple[list, float]:
    """A coded edge: the code's exact edge where the photo agrees with it, the photo's elsewhere.

    A code machine cuts the code's exact shape, so where the snapped edge lies within the snap's
    own noise (``AGREE_PX``) of the code's edge the code's is the better estimate of it; where
    the photo shows the edge clearly elsewhere over a stretch (wear, a hand-filed key, a cut
    the code search got wrong) the photo wins there. Returns the points (px) and the length
    (mm) over which the photo overrode the code.
    """

    H = homography(blade_frame(blank), corners_array(corners))
    ppm = px_per_mm(H, blank)
    mm = apply_h(np.linalg.inv(H), np.asarray(snapped_px, float))
    mm = mm[np.argsort(mm[:, 0], kind="stable")]
    x, ym = model_mm[:, 0], model_mm[:, 1]
    ys = np.interp(x, mm[:, 0], mm[:, 1])
    off = np.abs(ys - ym) > AGREE_PX / ppm
    # only runs long enough to be an edge, not the snap's noise at a kink
    keep = np.zeros_like(off)
    i = 0
    while i < len(off):
        if off[i]:
            j = i
            while j + 1 < len(off) and off[j + 1]:
                j += 1
            if x[j] - x[i] >= OVERRIDE_MM:
                keep[i:j + 1] = True
            i = j + 1
        else:
            i += 1
    y = np.where(keep, ys, ym)
    step = float(np.median(np.diff(x))) if len(x) > 1 else 0.0
    return [tuple(map(float, p)) for p in apply_h(H, np.column_stack([x, y]))], round(float(keep.sum() * step), 3)


AGREE_PX = 4.0  # the snap's own noise on a coded edge (px): closer than this, the code's edge stands
OVERRIDE_MM = 0.5  # the photo overrides the code only over a stretch at least this long


def _trace_disagreement(snapped_px: np.ndarray, traced_mm: np.ndarray, blank: BlankSpec, corners: dict) -> float:
    """The largest distance (photo px, across the blade) between a traced curve and its snap.

    The trace and the snap are two measurements of the same edge from the same photo (a path
    through the rectified blade, then each point's own edge search along the normal): where
    they part by ``TRACE_AGREE_PX`` at least one of them is off by over half of it, more than
    either promises, and nothing in the photo says which."""
    H = homography(blade_frame(blank), corners_array(corners))
    mm = apply_h(np.linalg.inv(H), np.asarray(snapped_px, float))
    mm = mm[np.argsort(mm[:, 0], kind="stable")]
    x = traced_mm[:, 0]
    inside = (x >= mm[0, 0]) & (x <= mm[-1, 0])
    if not inside.any():
        return 0.0
    d = np.abs(np.interp(x[inside], mm[:, 0], mm[:, 1]) - traced_mm[inside, 1])
    return round(float(d.max() * px_per_mm(H, blank)), 2)


# a traced curve and its snap farther apart than this: one of them is off by over 1.75 px, most of the
# ~2.2 px a curve may be off (own validation set + development seeds: curves outside the bounds parted
# by 3.8-4.2 px unflagged; unflagged curves within them by 3.1 px at most). That is for a trace on the
# halved photo (a sharp one, trace.MAX_TRACE_PPM); a trace at the photo's own resolution is twice as
# fine in photo px, and there good curves part from their snap by 1.9 px at most and a miss whose
# trace and snap sit together on a wall merged with the face edge by 2.4 (development + validation,
# 64 track and double-edge photos: no curve within the bounds newly flagged)
TRACE_AGREE_PX = 3.5
TRACE_AGREE_NATIVE_PX = 2.0


def _trace_agree_px(blank: BlankSpec, corners: dict) -> float:
    """How far a traced curve and its snap may part: closer where the trace was not halved."""
    ppm = px_per_mm(homography(blade_frame(blank), corners_array(corners)), blank)
    return TRACE_AGREE_PX if ppm > MAX_TRACE_PPM else TRACE_AGREE_NATIVE_PX


def _on_blade(edge_mm: np.ndarray, blank: BlankSpec) -> np.ndarray:
    """Blade-frame points (n, 2) mm within the blade: x in 0..length, y clamped to 0..width."""
    p = np.asarray(edge_mm, float)
    # an end carried on to x = 0 may land a rounding error short of it: that point is the end's
    p = p[(p[:, 0] >= -1e-9) & (p[:, 0] <= blank.length + 1e-9)]
    return np.column_stack([np.clip(p[:, 0], 0.0, blank.length), np.clip(p[:, 1], 0.0, blank.width)])


def _keep_inside_blade(points_px: np.ndarray, blank: BlankSpec, corners: dict) -> tuple[list, float]:
    """A refined curve kept on the blade: y clamped to 0..width, points beyond the ends dropped.

    A curve lies on the blade by definition; a snap that pulled part of it off (onto a wall or
    the table beyond the edge, or through corners proposed wrongly) must not turn a job into a
    user error for a point the person never placed. Returns the points and how far (mm) the
    worst was moved back: beyond the pipeline's own tolerance a person should look.
    """
    from services.worker.reconstruct.curves import OUTSIDE_TOLERANCE_MM

    H = homography(blade_frame(blank), corners_array(corners))
    mm = apply_h(np.linalg.inv(H), points_px)
    keep = np.isfinite(mm).all(axis=1) & (mm[:, 0] >= -OUTSIDE_TOLERANCE_MM) & (mm[:, 0] <= blank.length + OUTSIDE_TOLERANCE_MM)
    if keep.sum() < 2:
        return [tuple(map(float, p)) for p in points_px], 0.0
    mm = mm[keep]
    y = np.clip(mm[:, 1], 0.0, blank.width)
    moved = float(np.max(np.abs(y - mm[:, 1]), initial=0.0))
    if moved == 0.0 and keep.all():
        return [tuple(map(float, p)) for p in points_px], 0.0
    back = apply_h(H, np.column_stack([mm[:, 0], y]))
    return [tuple(map(float, p)) for p in back], round(moved, 4)


def _keep_track_order(curves: dict, blank: BlankSpec, corners: dict) -> dict:
    """A track's found curves with the lower never above the upper (snapping each curve on its
    own can cross them by a pixel where the groove is narrow): both on the union of their x."""

    H = homography(blade_frame(blank), corners_array(corners))
    Hi = np.linalg.inv(H)
    lo = apply_h(Hi, np.asarray(curves["lower"], float))
    up = apply_h(Hi, np.asarray(curves["upper"], float))
    lo, up = lo[np.argsort(lo[:, 0], kind="stable")], up[np.argsort(up[:, 0], kind="stable")]
    x = np.union1d(lo[:, 0], up[:, 0])
    yl, yu = np.interp(x, lo[:, 0], lo[:, 1]), np.interp(x, up[:, 0], up[:, 1])
    yl = np.minimum(yl, yu)
    return {**curves, "lower": [tuple(map(float, p)) for p in apply_h(H, np.column_stack([x, yl]))],
            "upper": [tuple(map(float, p)) for p in apply_h(H, np.column_stack([x, yu]))]}


def _auto_corners(image: np.ndarray, annotations: Annotations, blank: BlankSpec) -> tuple[Annotations, dict]:
    """Annotations with proposed corners (``autocorners.find_corners``) and the proposal's report."""
    from services.worker.vision.autocorners import find_corners

    try:
        found = find_corners(image, blank)
    except ValueError as e:
        raise UserError(f"automatic corners: {e}; click the corners O, P, R, Q") from None
    return Annotations(blank=annotations.blank, corners=found.corners, curves=annotations.curves), found.to_dict()


def auto_modes(annotations: Annotations, blank: BlankSpec) -> tuple[bool, bool]:
    """(auto_curves, auto_corners) that some annotations ask for, or ``UserError`` if unsupported.

    Annotations without curves ask for automatic curves; without corners, for automatic corners
    (and curves). The one place that decides which blanks the automatic modes can serve: the CLI,
    the API's upload check and the worker all ask it.
    """
    corners = annotations.corners.model_dump() if annotations.corners is not None else {}
    given = [k for k, v in corners.items() if v is not None]
    curves = annotations.curves.model_dump() if annotations.curves is not None else {}
    has_curves = any(v for v in curves.values())
    auto_corners = not given
    if auto_corners and has_curves:
        raise UserError("annotations: curves were given without the corners O, P, R, Q they are measured in")
    auto_curves = auto_corners or not has_curves
    if auto_curves:
        refuse_unsupported(blank, "annotations without corners" if auto_corners else "annotations without curves")
    return auto_curves, auto_corners


def refuse_unsupported(blank: BlankSpec, asked: str) -> None:
    """``UserError`` when the curves of ``blank`` cannot be found automatically.

    Every cut type can be (a code's edge for coded blanks, a traced path otherwise), so this
    refuses only a blank too narrow to hold its curves' search bands: nothing seeded or sane.
    """
    from services.worker.vision.autocurves import curve_band

    for name in blank.cut.curves:
        lo, hi = curve_band(blank, name)
        if hi - lo <= 0.2:
            raise UserError(f"{asked}: blank {blank.name} ({blank.cut.value}, {blank.width:g} mm wide) is too "
                            f"narrow to search for its {name} curve automatically; click its curves")


def improve_annotations(
    image: np.ndarray,
    annotations: Annotations,
    blank: BlankSpec,
    *,
    refine: bool = True,
    snap_to_code: bool = False,
    auto_curves: bool = False,
    auto_corners: bool = False,
) -> tuple[Annotations, dict]:
    """(improved annotations, report) for a decoded photo (h, w, 3) uint8.

    ``auto_curves``: find the cut's curves without clicks (``autocurves``: a coded blank's
    best-supported code, any other curve traced); the annotations then need only the blank and
    the corners. ``auto_corners``: propose the corners too (``autocorners``; implies
    ``auto_curves``): the annotations need only the blank.

    Bad annotations raise the pipeline's own ``UserError`` (they are validated first). With
    ``snap_to_code`` a blank without bitting, or a code that breaks MACS, is a ``UserError``.
    """
    t0 = time.perf_counter()
    size = (image.shape[1], image.shape[0])
    if auto_corners:
        auto_curves = True
    if auto_curves:
        refuse_unsupported(blank, "--auto all" if auto_corners else "--auto curves")
    report: dict = {"refine": refine or auto_curves, "snap_to_code": snap_to_code, "auto_curves": auto_curves,
                    "auto_corners": auto_corners}
    if auto_corners:
        annotations, report["auto_corners"] = _auto_corners(image, annotations, blank)
    if auto_curves:
        if annotations.corners is None or any(v is None for v in annotations.corners.model_dump().values()):
            raise UserError("automatic curves need the four corners O, P, R, Q (or ask for automatic corners too)")
        gray = to_gray(image)
        auto_cr = refine_corners(gray, blank, annotations.corners.model_dump())
        annotations, report["auto"], models = _auto_curves(gray, annotations, blank, auto_cr, image)
        refine = True
    raw_plan = _grid_curves(annotations, blank, size)  # validates the (person's) annotations
    current = annotations
    if refine:
        if not auto_curves:
            gray = to_gray(image)
        corners = current.corners.model_dump()
        cr = auto_cr if auto_curves else refine_corners(
            gray, blank, corners, curves=current.curves.model_dump() if current.curves else None)
        new_curves = {}
        curve_info = {}
        for name in blank.cut.curves:
            clicks = np.asarray(getattr(current.curves, name), float)
            rc = refine_curve(gray, blank, cr.corners, name, clicks)
            new_curves[name] = [tuple(map(float, p)) for p in rc.points_px]
            curve_info[name] = {
                "refined_fraction": round(rc.refined_fraction, 4),
                "weak_spans_mm": rc.weak_spans_mm,
                "median_snr": rc.median_snr,
                "confidence": conf.curve_confidence(rc.refined_fraction, rc.median_snr),
            }
        if auto_curves and blank.cut is Cut.track:
            new_curves = _keep_track_order(new_curves, blank, cr.corners)
        agree_px = _trace_agree_px(blank, cr.corners) if auto_curves else TRACE_AGREE_PX
        for name, model in (models if auto_curves else {}).items():
            a = report["auto"][name]
            if a["method"] == "trace":
                d = _trace_disagreement(np.asarray(new_curves[name]), model, blank, cr.corners)
                a["snap_vs_trace_px"] = d
                if d > agree_px:  # two measurements of the edge disagree: a person should look
                    a["confidence"] = round(min(a["confidence"], conf.LOW / 2), 3)
                continue
            new_curves[name], over = _prefer_code(np.asarray(new_curves[name]), model, blank, cr.corners)
            a["photo_overrides_code_mm"] = over
            if over > 0:  # the key is not its code's exact shape somewhere: a person should look
                a["confidence"] = round(min(a["confidence"], conf.LOW / 2), 3)
        for name in blank.cut.curves:
            new_curves[name], moved = _keep_inside_blade(np.asarray(new_curves[name]), blank, cr.corners)
            curve_info[name]["moved_onto_blade_mm"] = moved
            if moved > 0.5:  # the snap left the blade: a person should look
                curve_info[name]["confidence"] = round(min(curve_info[name]["confidence"], conf.LOW / 2), 3)
        current = Annotations(
            blank=annotations.blank,
            corners={n: cr.corners[n] for n in CORNER_NAMES},
            curves=new_curves,
        )
        report["corners"] = {
            n: {
                "clicked": list(cr.clicked[n]),
                "refined": list(cr.corners[n]),
                "snapped": cr.refined[n],
                "moved_px": cr.moved_px[n],
                "sigma_px": None if not np.isfinite(cr.sigma_px[n]) else cr.sigma_px[n],
                "confidence": conf.corner_confidence(cr.refined[n], cr.sigma_px[n]),
            }
            for n in CORNER_NAMES
        }
        report["lines"] = {k: v.__dict__ for k, v in cr.lines.items()}
        report["curves"] = curve_info
    ref_plan = _grid_curves(current, blank, size) if refine else raw_plan
    report["raw_clicks"] = _curves_json(raw_plan, blank)
    if refine:
        for name in blank.cut.curves:
            d = np.abs(getattr(ref_plan.curves, name) - getattr(raw_plan.curves, name))
            report["curves"][name]["max_change_from_clicks_mm"] = round(float(d.max()), 4)
    code = decode_code(blank, ref_plan)
    report["bitting"] = code
    if snap_to_code:
        if code is None:
            raise UserError(f"--snap-to-code: blank {blank.name} has no bitting specification")
        to_px = np.linalg.inv(ref_plan.homography)
        x = ref_plan.curves.x
        curves = current.curves.model_dump()
        for name, dec in code.items():
            y = snap_curve(blank, dec["code"], x)
            if name == "lower":
                y = blank.width - y
            curves[name] = [tuple(map(float, p)) for p in apply_h(to_px, np.column_stack([x, y]))]
        current = Annotations(blank=current.blank, corners=current.corners, curves=curves)
    values = []
    if refine:
        values += [c["confidence"] for c in report["corners"].values()]
        values += [c["confidence"] for c in report["curves"].values()]
    if code is not None:
        values += [c["confidence"] for c in code.values()]
    if auto_curves:
        values += [a["confidence"] for a in report["auto"].values()]
    if auto_corners:
        values += list(report["auto_corners"]["confidence"].values())
    report["confidence"] = conf.overall(values) if values else None
    sig = [c["sigma_px"] if c["sigma_px"] is not None else 1.0 for c in report["corners"].values()] if refine else [1.0]
    report["predicted_max_deviation_mm"] = conf.predicted_max_dev_mm(ref_plan.photo_px_per_mm, sig)
    report["needs_review"] = conf.needs_review(values, sig)
    report["seconds"] = round(time.perf_counter() - t0, 4)
    return current, report


def merge_into_report(outdir: Path, vision: dict) -> dict:
    """Add the vision block to OUTDIR/report.json (replaced atomically); returns the report."""
    path = Path(outdir) / "report.json"
    report = json.loads(path.read_text(encoding="utf-8"))
    report["vision"] = vision
    atomic_write_text(path, json.dumps(report, indent=2) + "\n")
    return report


def summary_line(vision: dict) -> str:
    """One line for the CLI: what the vision step did and how sure it is."""
    parts = []
    if vision.get("refine"):
        moved = max(c["moved_px"] for c in vision["corners"].values())
        snapped = [n for n, c in vision["curves"].items() if c["refined_fraction"] > 0]
        parts.append(f"refined corners (moved up to {moved:.1f} px) and {', '.join(snapped) or 'no'} curve(s)")
    for name, dec in (vision.get("bitting") or {}).items():
        parts.append(f"{name} code {dec['code_string']} (confidence {dec['confidence']:.2f})")
    if vision.get("auto_corners"):
        low = min(vision["auto_corners"]["confidence"].values())
        parts.append(f"corners found without clicks (confidence {low:.2f})")
    for name, a in (vision.get("auto") or {}).items():
        parts.append(f"{name} found without clicks (confidence {a['confidence']:.2f})")
    if vision.get("snap_to_code"):
        parts.append("edge rebuilt from the code")
    if vision.get("confidence") is not None:
        parts.append(f"confidence {vision['confidence']:.2f}" + (", NEEDS REVIEW" if vision["needs_review"] else ""))
    return "vision: " + "; ".join(parts)
