"""Parse any Marlin-flavoured G-code into moves (numpy arrays) and the events between them.

Understands G0/G1 (G2/G3 as chords, with a note), G4, G28, G90/G91, M82/M83, G92, the heater
commands (M104/M109/M140/M190), fans, the planner's limit commands (M201/M203/M204/M205), and
the layer and feature comments of PrusaSlicer (``;LAYER_CHANGE``, ``;Z:``, ``;TYPE:``) and
CuraEngine (``;LAYER:n``, ``;TYPE:``). Lengths mm, feed rates mm/s, E in mm of filament.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

WAIT_COMMANDS = {"M109", "M190", "M400", "G28", "G29", "M116"}


@dataclass(frozen=True)
class HeaterEvent:
    move_index: int  # number of moves before it
    line: int  # 1-based line number
    heater: str  # "nozzle" | "bed"
    target_c: float
    wait: bool  # M109/M190 block until the target is reached


@dataclass
class ParsedGcode:
    start: np.ndarray  # (n, 4) x, y, z, e position before each move (e: cumulative filament)
    end: np.ndarray  # (n, 4) after
    feed: np.ndarray  # (n,) mm/s requested
    line: np.ndarray  # (n,) 1-based source line
    layer: np.ndarray  # (n,) layer index from markers, -1 before the first
    kind: np.ndarray  # (n,) index into ``kinds`` (feature type), -1 unknown
    kinds: list[str]
    barrier: np.ndarray  # (n,) bool: the machine is at rest before this move (after a wait)
    heaters: list[HeaterEvent]
    limits: list[tuple[int, str, float]]  # (move index, profile field, value) from M201-M205
    dwell_s: float
    layer_z: dict[int, float]  # layer index -> its top z (from markers or the first move in it)
    comments: dict[str, str]  # "; key = value" comment lines (PrusaSlicer's estimates and config)
    notes: list[str] = field(default_factory=list)

    @property
    def de(self) -> np.ndarray:
        return self.end[:, 3] - self.start[:, 3]

    def __len__(self) -> int:
        return len(self.feed)


_M204 = {"P": "print_acceleration_mm_s2", "T": "travel_acceleration_mm_s2", "R": "retract_acceleration_mm_s2"}
_M201 = {"X": "max_acceleration_x_mm_s2", "Y": "max_acceleration_y_mm_s2",
         "Z": "max_acceleration_z_mm_s2", "E": "max_acceleration_e_mm_s2"}
_M203 = {"X": "max_feedrate_x_mm_s", "Y": "max_feedrate_y_mm_s", "Z": "max_feedrate_z_mm_s",
         "E": "max_feedrate_e_mm_s"}
_M205 = {"X": "jerk_xy_mm_s", "Z": "jerk_z_mm_s", "E": "jerk_e_mm_s", "J": "junction_deviation_mm"}


def _words(code: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for tok in code.split()[1:]:
        if len(tok) > 1:
            try:
                out[tok[0].upper()] = float(tok[1:])
            except ValueError:
                continue
    return out


def parse_gcode(
    text: str,
    initial: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    e_absolute: bool = True,
    feed_mm_s: float = 25.0,
    at_rest: bool = True,
) -> ParsedGcode:
    """All moves of a G-code text, in order, with positions in absolute machine coordinates.

    ``initial`` is the machine's x, y, z and E before the first line (E as the file would write
    it); the cumulative filament in ``start``/``end`` starts at 0.
    """
    pos = [float(v) for v in initial]  # x y z, e as written (absolute or not)
    e_total = 0.0
    rel_xyz = False
    rel_e = not e_absolute
    m83 = not e_absolute
    feed = feed_mm_s  # mm/s until the file sets one
    layer = -1
    kinds: list[str] = []
    kind = -1
    barrier_next = at_rest
    starts: list[tuple[float, float, float, float]] = []
    ends: list[tuple[float, float, float, float]] = []
    feeds: list[float] = []
    lines: list[int] = []
    layers: list[int] = []
    kind_of: list[int] = []
    barriers: list[bool] = []
    heaters: list[HeaterEvent] = []
    limits: list[tuple[int, str, float]] = []
    comments: dict[str, str] = {}
    notes: list[str] = []
    layer_z: dict[int, float] = {}
    dwell = 0.0
    pending_z: float | None = None
    arcs = 0

    for no, raw in enumerate(text.splitlines(), start=1):
        code, _, comment = raw.partition(";")
        code = code.partition("*")[0].strip()  # a host log's checksum
        if comment:
            c = comment.strip()
            if c.startswith("LAYER:"):
                try:
                    layer = int(c[6:].strip())
                except ValueError:
                    pass
                else:
                    if pending_z is not None:
                        layer_z.setdefault(layer, pending_z)
            elif c == "LAYER_CHANGE":  # PrusaSlicer: counts layers when there are no ;LAYER:n
                layer += 1
                pending_z = None
            elif c.startswith("Z:"):
                try:
                    pending_z = float(c[2:])
                except ValueError:
                    pending_z = None
                else:
                    if layer >= 0:
                        layer_z[layer] = pending_z
            elif c.startswith("TYPE:"):
                name = c[5:].strip()
                if name not in kinds:
                    kinds.append(name)
                kind = kinds.index(name)
            elif " = " in c:
                k, _, v = c.partition(" = ")
                comments.setdefault(k.strip(), v.strip())
        if not code:
            continue
        head = code.split(None, 1)[0].upper()
        if head[0] == "N" and " " in code:  # line numbers from a host log
            code = code.split(None, 1)[1]
            head = code.split(None, 1)[0].upper()
        if head in ("G0", "G1", "G00", "G01", "G2", "G3", "G02", "G03"):
            w = _words(code)
            if head in ("G2", "G3", "G02", "G03"):
                arcs += 1
            if "F" in w and w["F"] > 0:
                feed = w["F"] / 60.0
            new = list(pos)
            for i, ax in enumerate("XYZ"):
                if ax in w:
                    new[i] = pos[i] + w[ax] if rel_xyz else w[ax]
            de = 0.0
            if "E" in w:
                de = w["E"] if rel_e else w["E"] - pos[3]
                new[3] = pos[3] + de if rel_e else w["E"]
            if new[:3] == pos[:3] and de == 0.0:
                pos = new
                continue
            starts.append((pos[0], pos[1], pos[2], e_total))
            e_total += de
            ends.append((new[0], new[1], new[2], e_total))
            feeds.append(feed)
            lines.append(no)
            layers.append(layer)
            kind_of.append(kind)
            barriers.append(barrier_next)
            barrier_next = False
            if layer >= 0 and layer not in layer_z and de > 0 and new[:2] != pos[:2]:
                layer_z[layer] = new[2]
            pos = new
        elif head == "G4":
            w = _words(code)
            dwell += w.get("S", 0.0) + w.get("P", 0.0) / 1000.0
            barrier_next = True
        elif head == "G28":
            axes = [i for i, ax in enumerate("XYZ") if ax in code.upper()[3:]] or [0, 1, 2]
            for i in axes:
                pos[i] = 0.0
            barrier_next = True
        elif head == "G90":
            rel_xyz, rel_e = False, m83
        elif head == "G91":
            rel_xyz, rel_e = True, True
        elif head == "M82":
            rel_e, m83 = False, False
        elif head == "M83":
            rel_e, m83 = True, True
        elif head == "G92":
            w = _words(code)
            if not w:
                w = {"X": 0.0, "Y": 0.0, "Z": 0.0, "E": 0.0}
            for i, ax in enumerate("XYZE"):
                if ax in w:
                    pos[i] = w[ax]
        elif head in ("M104", "M109", "M140", "M190"):
            w = _words(code)
            target = w.get("S", w.get("R"))
            if target is not None:
                heater = "nozzle" if head in ("M104", "M109") else "bed"
                heaters.append(HeaterEvent(len(feeds), no, heater, target, head in ("M109", "M190")))
            if head in WAIT_COMMANDS:
                barrier_next = True
        elif head in WAIT_COMMANDS:
            barrier_next = True
        elif head == "M204":
            w = _words(code)
            if "S" in w:
                limits.append((len(feeds), _M204["P"], w["S"]))
                limits.append((len(feeds), _M204["T"], w["S"]))
            for k, name in _M204.items():
                if k in w:
                    limits.append((len(feeds), name, w[k]))
        elif head in ("M201", "M203", "M205"):
            table = {"M201": _M201, "M203": _M203, "M205": _M205}[head]
            w = _words(code)
            for k, name in table.items():
                if k in w and w[k] > 0:
                    limits.append((len(feeds), name, w[k]))
            if head == "M205" and "Y" in w and "X" not in w:
                limits.append((len(feeds), "jerk_xy_mm_s", w["Y"]))
    if arcs:
        notes.append(f"{arcs} arc moves (G2/G3) were read as straight chords")
    n = len(feeds)
    return ParsedGcode(
        start=np.array(starts, dtype=float).reshape(n, 4),
        end=np.array(ends, dtype=float).reshape(n, 4),
        feed=np.array(feeds, dtype=float),
        line=np.array(lines, dtype=np.int64),
        layer=np.array(layers, dtype=np.int64),
        kind=np.array(kind_of, dtype=np.int64),
        kinds=kinds,
        barrier=np.array(barriers, dtype=bool),
        heaters=heaters,
        limits=limits,
        dwell_s=dwell,
        layer_z=layer_z,
        comments=comments,
        notes=notes,
    )


def concat_parsed(parts: list[tuple[ParsedGcode, int]]) -> ParsedGcode:
    """Parts of one file (each with the number of lines before it) as one ``ParsedGcode``.

    Each part's cumulative filament continues from the previous part's last value.
    """
    kinds: list[str] = []
    starts, ends, feeds, lines, layers, kind_of, barriers = [], [], [], [], [], [], []
    heaters: list[HeaterEvent] = []
    limits: list[tuple[int, str, float]] = []
    comments: dict[str, str] = {}
    notes: list[str] = []
    layer_z: dict[int, float] = {}
    dwell, e_off, n_moves = 0.0, 0.0, 0
    for part, line_off in parts:
        remap = np.array([_index(kinds, k) for k in part.kinds] + [-1], dtype=np.int64)
        off = np.array([0.0, 0.0, 0.0, e_off])
        starts.append(part.start + off)
        ends.append(part.end + off)
        feeds.append(part.feed)
        lines.append(part.line + line_off)
        layers.append(part.layer)
        kind_of.append(remap[part.kind])
        barriers.append(part.barrier)
        heaters += [HeaterEvent(h.move_index + n_moves, h.line + line_off, h.heater, h.target_c, h.wait)
                    for h in part.heaters]
        limits += [(i + n_moves, k, v) for i, k, v in part.limits]
        dwell += part.dwell_s
        layer_z.update(part.layer_z)
        for k, v in part.comments.items():
            comments.setdefault(k, v)
        notes += part.notes
        if len(part):
            e_off = float(part.end[-1, 3] + e_off)
        n_moves += len(part)
    return ParsedGcode(
        start=np.concatenate(starts), end=np.concatenate(ends), feed=np.concatenate(feeds),
        line=np.concatenate(lines), layer=np.concatenate(layers), kind=np.concatenate(kind_of),
        kinds=kinds, barrier=np.concatenate(barriers), heaters=heaters, limits=limits,
        dwell_s=dwell, layer_z=layer_z, comments=comments, notes=notes,
    )


def _index(items: list[str], item: str) -> int:
    if item not in items:
        items.append(item)
    return items.index(item)
