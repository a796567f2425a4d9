"""Print time from Marlin 2's motion planner, for any parsed G-code (ours, PrusaSlicer's, Cura's).

Marlin turns each move into a block with a trapezoidal speed profile: it accelerates at the
block's acceleration (M204 P when extruding, T when travelling, R for E-only moves, each capped
per axis by M201), cruises at the requested feed rate (capped per axis by M203), and decelerates
into the next block's entry speed. That entry speed is capped at the junction by junction
deviation (M205 J: v² = a·δ·sin(θ/2) / (1 - sin(θ/2)), with JD_HANDLE_SMALL_SEGMENTS' v² ≤ a·L/θ
for blocks under 1 mm) or by classic jerk (M205 X/Y/Z/E: no axis may change speed by more than
its jerk), and by what the look-ahead can reach: a backward pass (every block must be able to
stop by the end of the planner's buffer, BLOCK_BUFFER_SIZE blocks ahead) and a forward pass
(no block can enter faster than it can accelerate to from the previous one). Dwells (G4) add
their time; heating waits (M109/M190) are not counted, as slicers do not count them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.worker.slicer.gcode_parse import ParsedGcode
from shared.schemas.printer_profile import PrinterProfile

LIMIT_FIELDS = (
    "print_acceleration_mm_s2",
    "travel_acceleration_mm_s2",
    "retract_acceleration_mm_s2",
    "max_acceleration_x_mm_s2",
    "max_acceleration_y_mm_s2",
    "max_acceleration_z_mm_s2",
    "max_acceleration_e_mm_s2",
    "max_feedrate_x_mm_s",
    "max_feedrate_y_mm_s",
    "max_feedrate_z_mm_s",
    "max_feedrate_e_mm_s",
    "jerk_xy_mm_s",
    "jerk_z_mm_s",
    "jerk_e_mm_s",
    "junction_deviation_mm",
)


@dataclass(frozen=True)
class MotionEstimate:
    total_s: float  # motion + dwells, seconds
    move_s: np.ndarray  # (n,) seconds per parsed move (0 for zero-length moves)
    dwell_s: float
    junction_mode: str

    def cumulative_at(self, move_index: int) -> float:
        """Seconds elapsed before move ``move_index`` starts (dwells spread evenly)."""
        return float(np.sum(self.move_s[:move_index]))


def _limit_arrays(parsed: ParsedGcode, profile: PrinterProfile, n: int) -> dict[str, np.ndarray]:
    """Each planner limit per move: the profile's value, overridden by M201-M205 in the file."""
    out = {f: np.full(n, float(getattr(profile, f))) for f in LIMIT_FIELDS}
    for idx, name, value in parsed.limits:  # in file order: later commands win from their move on
        if name in out and idx < n:
            out[name][idx:] = value
    return out


def estimate_time(
    parsed: ParsedGcode, profile: PrinterProfile, junction_mode: str | None = None
) -> MotionEstimate:
    """Marlin's time for every move of ``parsed`` on the printer ``profile`` describes.

    ``junction_mode`` overrides the profile's ("junction_deviation" | "classic_jerk"); a file that
    sets M205 J is planned with junction deviation unless told otherwise.
    """
    mode = junction_mode or profile.junction_mode
    n = len(parsed)
    if n == 0:
        return MotionEstimate(parsed.dwell_s, np.zeros(0), parsed.dwell_s, mode)
    lim = _limit_arrays(parsed, profile, n)
    d = parsed.end - parsed.start  # (n, 4)
    lxyz = np.linalg.norm(d[:, :3], axis=1)
    e_only = lxyz < 1e-9
    length = np.where(e_only, np.abs(d[:, 3]), lxyz)
    moving = length > 1e-9
    idx = np.nonzero(moving)[0]
    move_s = np.zeros(n)
    if len(idx) == 0:
        return MotionEstimate(parsed.dwell_s, move_s, parsed.dwell_s, mode)

    d, L = d[idx], length[idx]
    lim = {k: v[idx] for k, v in lim.items()}
    u = d / L[:, None]  # per-axis mm per mm of block length (E-only blocks: e = ±1)
    au = np.abs(u)
    maxf = np.stack([lim["max_feedrate_x_mm_s"], lim["max_feedrate_y_mm_s"],
                     lim["max_feedrate_z_mm_s"], lim["max_feedrate_e_mm_s"]], axis=1)
    maxa = np.stack([lim["max_acceleration_x_mm_s2"], lim["max_acceleration_y_mm_s2"],
                     lim["max_acceleration_z_mm_s2"], lim["max_acceleration_e_mm_s2"]], axis=1)
    with np.errstate(divide="ignore"):
        v_nom = np.minimum(parsed.feed[idx], np.min(np.where(au > 0, maxf / au, np.inf), axis=1))
        e_only_b = e_only[idx]
        extruding = (d[:, 3] > 0) & ~e_only_b
        acc = np.where(e_only_b, lim["retract_acceleration_mm_s2"],
                       np.where(extruding, lim["print_acceleration_mm_s2"],
                                lim["travel_acceleration_mm_s2"]))
        acc = np.minimum(acc, np.min(np.where(au > 0, maxa / au, np.inf), axis=1))
    v_min = float(profile.minimum_planner_speed_mm_s)

    # --- junction limits (entry speed of block i, from block i-1) ---
    if mode == "classic_jerk":
        jerk = np.stack([lim["jerk_xy_mm_s"], lim["jerk_xy_mm_s"], lim["jerk_z_mm_s"],
                         lim["jerk_e_mm_s"]], axis=1)
        with np.errstate(divide="ignore"):
            safe = np.minimum(v_nom, np.min(np.where(au > 0, jerk / au, np.inf), axis=1))
        v_prev = np.concatenate([[0.0], v_nom[:-1]])
        vj = np.minimum(v_nom, v_prev)  # Marlin starts from the smaller nominal speed
        u_prev = np.vstack([np.zeros((1, 4)), u[:-1]])
        ve, vx = u_prev * vj[:, None], u * vj[:, None]  # exit of previous, entry of this, per axis
        same = (ve * vx) >= 0
        jump = np.where(same, np.abs(ve - vx), np.maximum(np.abs(ve), np.abs(vx)))
        with np.errstate(divide="ignore", invalid="ignore"):
            factor = np.min(np.where(jump > jerk, jerk / jump, 1.0), axis=1)
        v_junc = np.maximum(vj * factor, safe)
        rest_speed = safe
    else:
        jd = lim["junction_deviation_mm"]
        uj = u / np.linalg.norm(u, axis=1, keepdims=True)  # Marlin normalises xyz+e
        cos_t = -np.einsum("ij,ij->i", np.vstack([uj[:1], uj[:-1]]), uj)
        cos_t = np.clip(cos_t, -1.0, 1.0)
        sin_half = np.sqrt(0.5 * (1.0 - cos_t))
        with np.errstate(divide="ignore", invalid="ignore"):
            v2 = acc * jd * sin_half / (1.0 - sin_half)
            theta = np.arccos(-cos_t)  # turning angle
            small = (L < 1.0) & (theta > 1e-9)
            v2 = np.where(small, np.minimum(v2, acc * L / np.where(theta > 0, theta, 1)), v2)
        v2 = np.where(cos_t < -0.999999, np.inf, np.where(cos_t > 0.999999, v_min**2, v2))
        v_prev = np.concatenate([[0.0], v_nom[:-1]])
        v_junc = np.minimum(np.sqrt(v2), np.minimum(v_nom, v_prev))
        rest_speed = np.full(len(idx), v_min)

    barrier = parsed.barrier[idx].copy()
    barrier[0] = True
    entry_max = np.where(barrier, np.minimum(rest_speed, v_nom), np.maximum(v_junc, v_min))
    entry_max = np.minimum(entry_max, v_nom)

    # the planner must be able to stop within the blocks it can see
    blocks = int(profile.planner_blocks)
    aL = 2.0 * acc * L
    c = np.concatenate([[0.0], np.cumsum(aL)])
    k = len(L)
    ahead = np.minimum(np.arange(k) + blocks, k)
    entry_max = np.minimum(entry_max, np.sqrt(c[ahead] - c[:k] + v_min**2))

    # backward then forward pass (sequential by nature; plain floats are fastest here)
    em = entry_max.tolist()
    a2L = aL.tolist()
    bar = barrier.tolist()
    rest = np.minimum(rest_speed, v_nom).tolist()
    exit_last = rest[-1]
    nxt = exit_last
    for i in range(k - 1, -1, -1):
        lim_i = (nxt * nxt + a2L[i]) ** 0.5
        if em[i] > lim_i:
            em[i] = lim_i
        nxt = em[i]
        if bar[i] and i > 0:  # a wait follows block i-1: it must end at rest
            nxt = rest[i - 1]
    entry = em
    for i in range(k - 1):
        if bar[i + 1]:
            continue
        lim_n = (entry[i] * entry[i] + a2L[i]) ** 0.5
        if entry[i + 1] > lim_n:
            entry[i + 1] = lim_n
    v0 = np.array(entry)
    v1 = np.empty(k)
    v1[:-1] = v0[1:]
    v1[-1] = exit_last
    # a block followed by a wait ends at rest
    wait_after = np.zeros(k, dtype=bool)
    wait_after[:-1] = barrier[1:]
    v1 = np.where(wait_after, np.minimum(rest_speed, v_nom), v1)
    v1 = np.minimum(v1, np.sqrt(v0**2 + aL))
    move_s[idx] = trapezoid_time(L, v0, v1, v_nom, acc)
    total = float(np.sum(move_s)) + parsed.dwell_s
    return MotionEstimate(total, move_s, parsed.dwell_s, mode)


def trapezoid_time(
    length: np.ndarray, v0: np.ndarray, v1: np.ndarray, v_nom: np.ndarray, acc: np.ndarray
) -> np.ndarray:
    """Seconds for blocks of ``length`` mm entered at v0, left at v1 (mm/s), cruise v_nom, accel acc.

    When the block is too short to reach v_nom the profile is a triangle with the peak speed
    v_p² = (2·a·L + v0² + v1²) / 2.
    """
    v_nom = np.maximum(v_nom, np.maximum(v0, v1))
    d_acc = (v_nom**2 - v0**2) / (2 * acc)
    d_dec = (v_nom**2 - v1**2) / (2 * acc)
    cruise = length - d_acc - d_dec
    trap = cruise >= 0
    vp = np.sqrt(np.maximum((2 * acc * length + v0**2 + v1**2) / 2, np.maximum(v0, v1) ** 2))
    t_trap = (v_nom - v0) / acc + (v_nom - v1) / acc + np.maximum(cruise, 0) / np.maximum(v_nom, 1e-9)
    t_tri = (vp - v0) / acc + (vp - v1) / acc
    return np.where(trap, t_trap, t_tri)


def format_duration(seconds: float) -> str:
    """PrusaSlicer's form: ``1d 2h 3m 4s``, leading zero units left out."""
    s = int(round(seconds))
    d, s = divmod(s, 86400)
    h, s = divmod(s, 3600)
    m, s = divmod(s, 60)
    parts = [f"{d}d"] if d else []
    if d or h:
        parts.append(f"{h}h")
    if d or h or m:
        parts.append(f"{m}m")
    parts.append(f"{s}s")
    return " ".join(parts)


def parse_duration(text: str) -> float | None:
    """Seconds from ``1h 2m 3s`` (PrusaSlicer's header); None when it does not parse."""
    total, found = 0.0, False
    for tok in text.split():
        unit = tok[-1:]
        try:
            value = float(tok[:-1])
        except ValueError:
            return None
        mult = {"d": 86400, "h": 3600, "m": 60, "s": 1}.get(unit)
        if mult is None:
            return None
        total += value * mult
        found = True
    return total if found else None
