"""Pen plotters: G-code for a firmware dialect given as data, and a vpype-compatible SVG.

The profile's ``canvas`` (metres) is fitted onto the bed inside the margins, keeping its
aspect ratio and centred; ``origin`` and the directions of +X and +Y on the paper say where
machine coordinates put it. Each stroke (one for an ergodic path; pen-down runs when the
plan has ``pen_down``) is simplified within ``max_deviation``, then sent as one pen-down,
G1 moves, one pen-up. All lengths are in the machine's ``units``, feeds in units per minute,
dwell times in the firmware's own unit (GRBL/LinuxCNC ``G4 P`` seconds, Marlin milliseconds).

Paper frame: as a person looking at the sheet sees it, u right, v up, from its bottom-left.

Several pens (``plan.info['pens']``, ergoframe.pens): each pen's strokes in turn; before every
pen after the first, the pen is lifted and ``pen_change`` is sent, M0 by default — a program
pause in GRBL (resume with cycle start, ``~``) and in Marlin (resume from the LCD or with M108;
``M0 <message>`` shows the message on the LCD). Marlin's M600 is not used: it is a filament
change, which moves the extruder, not a pen holder. The SVG has one Inkscape layer per pen.
"""
from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from ergoframe import __version__
from ergoframe.errors import PlanningError
from ergoframe.interfaces import Backend, Execution

from ergoframe.pens import pen_ranges

from .plotter_svg import svg_document
from .polyline import move_time, polyline_time, simplify, strokes

__all__ = ["GcodeBackend", "Params", "machine_transform"]

MM_PER_UNIT = {"mm": 1.0, "in": 25.4}
_DIRS = {"right": (1.0, 0.0), "left": (-1.0, 0.0), "up": (0.0, 1.0), "down": (0.0, -1.0)}
Direction = Literal["right", "left", "up", "down"]
Corner = Literal["bottom-left", "bottom-right", "top-left", "top-right"]


def _gcode_line(line: str) -> str:
    if not line.strip():
        raise ValueError("a G-code line must not be empty")
    if any(c in line for c in "\r\n") or not line.isascii() or not line.isprintable():
        raise ValueError("a G-code line must be one line of printable ASCII")
    return line.strip()


Line = Annotated[str, AfterValidator(_gcode_line)]


class Bed(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x: float = Field(gt=0, description="travel along the machine's X axis, machine units")
    y: float = Field(gt=0, description="travel along the machine's Y axis, machine units")


class Params(BaseModel):
    """A plotter and its firmware's dialect."""

    model_config = ConfigDict(extra="forbid")

    dialect: str = Field("grbl", description="label written into the files and summary.json")
    units: Literal["mm", "in"] = Field("mm", description="G21 (mm) or G20 (inches); every length below")
    bed: Bed = Field(default_factory=lambda: Bed(x=210.0, y=297.0))
    origin: Corner = Field("bottom-left", description="corner of the paper at machine X0 Y0")
    x_axis: Direction = Field("right", description="where +X points on the paper")
    y_axis: Direction = Field("up", description="where +Y points on the paper")
    margin: float = Field(10.0, ge=0, description="blank border on every side of the bed")
    draw_feed: float = Field(3000.0, gt=0, description="pen-down feed rate, units/min")
    travel_feed: float = Field(6000.0, gt=0, description="pen-up feed rate, units/min")
    acceleration: float = Field(1000.0, gt=0, description="for the time estimate, units/s²")
    junction_deviation: float = Field(0.01, ge=0, description="cornering (GRBL $11), units")
    max_line: int = Field(80, ge=20, description="longest line the firmware buffers (GRBL: 80)")
    pen_up: list[Line] = Field(default_factory=lambda: ["M5"], min_length=1)
    pen_down: list[Line] = Field(default_factory=lambda: ["M3 S90"], min_length=1)
    pen_up_dwell: float = Field(0.15, ge=0, description="G4 P after lifting, in dwell_unit")
    pen_down_dwell: float = Field(0.15, ge=0, description="G4 P after lowering, in dwell_unit")
    dwell_unit: Literal["s", "ms"] = Field("s", description="what the firmware's G4 P counts")
    pen_move_seconds: float = Field(0.0, ge=0, description="pen motion outside the dwell (Z pens), s")
    header: list[Line] = Field(default_factory=list, description="after G21/G20 and G90")
    footer: list[Line] = Field(default_factory=list, description="after the last pen-up")
    pen_change: list[Line] = Field(default_factory=lambda: ["M0"], min_length=1,
                                   description="sent (pen up) before each pen after the first; {index}, "
                                               "{name}, {color} are the next pen's")
    comment: Literal[";", "()"] = Field(";", description="comment syntax the firmware accepts")
    max_deviation: float = Field(0.1, ge=0, description="simplification tolerance, units")
    join_gap: float = Field(0.0, ge=0, description="strokes closer than this are drawn without a lift")
    decimals: int = Field(3, ge=0, le=6, description="digits after the point in coordinates")

    @field_validator("y_axis")
    @classmethod
    def _perpendicular(cls, v: str, info: ValidationInfo) -> str:
        x = info.data.get("x_axis")
        if x is not None and np.dot(_DIRS[x], _DIRS[v]) != 0:
            raise ValueError(f"must be perpendicular to x_axis '{x}' (x_axis left/right needs y_axis "
                             "up/down and the other way round)")
        return v

    @field_validator("margin")
    @classmethod
    def _fits(cls, v: float, info: ValidationInfo) -> float:
        bed = info.data.get("bed")
        if bed is not None and 2 * v >= min(bed.x, bed.y):
            raise ValueError(f"leaves no drawing area: 2 × {v:g} is not less than the bed's "
                             f"{bed.x:g} × {bed.y:g}")
        return v

    @field_validator("header", "footer", "pen_up", "pen_down")
    @classmethod
    def _short(cls, v: list[str], info: ValidationInfo) -> list[str]:
        limit = info.data.get("max_line", 80)
        for line in v:
            if len(line) > limit:
                raise ValueError(f"line {line[:20]!r}... is {len(line)} characters, more than max_line {limit}")
        return v

    @field_validator("pen_change")
    @classmethod
    def _placeholders(cls, v: list[str]) -> list[str]:
        for line in v:
            try:
                line.format(index=1, name="pen", color="#000000")
            except (KeyError, IndexError, ValueError) as exc:
                raise ValueError(f"line {line[:20]!r}: {exc!s} is not a placeholder; use {{index}}, {{name}} "
                                 "or {color}") from None
        return v

    @property
    def paper(self) -> tuple[float, float]:
        """The bed's width and height as seen on the paper, machine units."""
        horizontal = self.x_axis in ("right", "left")
        return (self.bed.x, self.bed.y) if horizontal else (self.bed.y, self.bed.x)


def machine_transform(p: Params, size: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(canvas → machine, canvas → paper) as 3×3 affines, metres to machine units.

    The canvas is scaled uniformly to fill the bed inside the margins and centred there."""
    W, H = p.paper
    Lx, Ly = size
    s = min((W - 2 * p.margin) / Lx, (H - 2 * p.margin) / Ly)
    u0 = p.margin + ((W - 2 * p.margin) - s * Lx) / 2
    v0 = p.margin + ((H - 2 * p.margin) - s * Ly) / 2
    to_paper = np.array([[s, 0, u0], [0, s, v0], [0, 0, 1.0]])
    corner = np.array([W if "right" in p.origin else 0.0, H if "top" in p.origin else 0.0])
    R = np.array([_DIRS[p.x_axis], _DIRS[p.y_axis]])  # rows: +X and +Y on the paper
    to_machine = np.eye(3)
    to_machine[:2, :2] = R
    to_machine[:2, 2] = -R @ corner
    return to_machine @ to_paper, to_paper


def _apply(A: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return xy @ A[:2, :2].T + A[:2, 2]


class _Writer:
    """Accumulates G-code lines with the dialect's number and comment formats."""

    def __init__(self, p: Params):
        self.p, self.lines = p, []

    def num(self, v: float, decimals: int | None = None) -> str:
        d = self.p.decimals if decimals is None else decimals
        s = f"{v:.{d}f}"
        if "." in s:
            s = s.rstrip("0").rstrip(".")
        return "0" if s in ("-0", "") else s

    def comment(self, text: str) -> None:
        text = "".join(c for c in text if c.isascii() and c.isprintable() and c not in "();")
        text = text[: self.p.max_line - 4]
        self.lines.append(f"; {text}" if self.p.comment == ";" else f"({text})")

    def pen(self, commands: list[str], dwell: float) -> None:
        self.lines += commands
        if dwell > 0:
            self.lines.append(f"G4 P{self.num(dwell, 3)}")


class GcodeBackend(Backend):
    """G-code and SVG for a pen plotter; the drawing is the planned pen path."""

    name = "gcode"
    Params = Params
    pen_changes = True  # draws plans of several pens (ergoframe.pens)

    def execute(self, plan, job, run_dir) -> Execution:
        p: Params = self.params
        size = job.size
        A, to_paper = machine_transform(p, size)
        pens = self._pens(plan, job)
        polys, owner, before = self._toolpath(plan, size, A, pens)
        stats = self._estimate(polys)
        lines = self._program(polys, owner, pens, job, stats)
        stats["lines"] = len(lines)
        run_dir.write_bytes("drawing.gcode", ("\n".join(lines) + "\n").encode("ascii"))
        run_dir.write_bytes("drawing.svg", self._svg(polys, owner, pens, A, to_paper, job))
        summary = self._summary(polys, owner, pens, stats, before, A, to_paper, size)
        return Execution(t=plan.t, xy=plan.pen, pen_down=plan.pen_down, summary=summary,
                         seconds=stats["plot_seconds"])

    def estimate_seconds(self, strokes, size) -> float:
        """The plot time of pen-down polylines (canvas metres), prepared as execute prepares a
        plan's strokes (joined, simplified, rounded)."""
        p: Params = self.params
        A, _ = machine_transform(p, size)
        polys = self._join([_apply(A, np.asarray(q, float)) for q in strokes if len(q)])
        polys = [self._dedupe(np.round(q[simplify(q, p.max_deviation)], p.decimals)) for q in polys]
        return self._estimate(polys)["plot_seconds"]

    @staticmethod
    def _pens(plan, job) -> list[dict[str, Any]]:
        """The plan's pens with their sample ranges; one black pen of the profile's width when
        the plan has none."""
        try:
            pens = pen_ranges(plan.info, len(plan.t))
        except (ValueError, KeyError, TypeError) as exc:
            raise PlanningError(f"gcode: {exc}") from None
        return pens or [{"name": "ergoframe", "color": "#000000", "width": job.pen_width,
                         "first": 0, "stop": len(plan.t)}]

    def _toolpath(self, plan, size, A: np.ndarray, pens) -> tuple[list[np.ndarray], list[int], int]:
        """The strokes in machine units, simplified and rounded as the machine gets them; the
        pen each belongs to; and how many points they had before simplification."""
        p: Params = self.params
        pen = np.asarray(plan.pen, dtype=float)
        pen = self._inside(pen, size, plan.t)
        pts = _apply(A, pen)
        down = None if plan.pen_down is None else np.asarray(plan.pen_down, bool)
        polys, owner = [], []
        for i, r in enumerate(pens):  # strokes are joined only within one pen
            a0, b0 = r["first"], r["stop"]
            runs = strokes(None if down is None else down[a0:b0], b0 - a0)
            mine = self._join([pts[a0 + a : a0 + b] for a, b in runs])
            polys += mine
            owner += [i] * len(mine)
        before = sum(len(q) for q in polys)
        polys = [q[simplify(q, p.max_deviation)] for q in polys]
        # What the machine gets is what is estimated and drawn in the SVG: rounded vertices.
        polys = [self._dedupe(np.round(q, p.decimals)) for q in polys]
        return polys, owner, int(before)

    def _svg(self, polys: list[np.ndarray], owner: list[int], pens, A: np.ndarray, to_paper: np.ndarray,
             job) -> bytes:
        p: Params = self.params
        unit_mm = MM_PER_UNIT[p.units]
        machine_to_paper = to_paper @ np.linalg.inv(A)
        W, H = p.paper
        layers = [(r["name"], r["color"], float(r["width"]) * 1000.0, []) for r in pens]
        for q, i in zip(polys, owner):
            uv = _apply(machine_to_paper, q) * unit_mm
            layers[i][3].append(np.column_stack([uv[:, 0], H * unit_mm - uv[:, 1]]))
        title = f"ergoframe {__version__}: {job.target.source} on {job.profile.name}"
        return svg_document(layers, (W * unit_mm, H * unit_mm), title, decimals=max(3, p.decimals))

    def _summary(self, polys: list[np.ndarray], owner: list[int], pens, stats: dict, before: int,
                 A: np.ndarray, to_paper: np.ndarray, size) -> dict[str, Any]:
        p: Params = self.params
        unit_mm = MM_PER_UNIT[p.units]
        scale_mm = to_paper[0, 0] * unit_mm / 1000.0  # paper mm per canvas mm
        per_pen = []
        for i, r in enumerate(pens):
            mine = [q for q, o in zip(polys, owner) if o == i]
            length = sum(float(np.hypot(*np.diff(q, axis=0).T).sum()) for q in mine)
            per_pen.append({"name": r["name"], "color": r["color"], "strokes": len(mine),
                            "path_mm": length * unit_mm})
        # canvas metres → paper millimetres (u right, v up from the sheet's bottom-left)
        canvas_to_paper_mm = to_paper * np.array([[unit_mm], [unit_mm], [1.0]])
        return {
            "plot_seconds": stats["plot_seconds"],
            "path_mm": stats["path"] * unit_mm,
            "travel_mm": stats["travel"] * unit_mm,
            "strokes": len(polys),
            "pen_lifts": max(0, len(polys) - 1),
            "pen_changes": max(0, len(set(owner)) - 1),
            "gcode_lines": stats["lines"],
            "points_before": before,
            "points_after": int(sum(len(q) for q in polys)),
            "canvas_to_machine": np.round(A, 9).tolist(),  # 999.9999999999999 → 1000
            "machine_units": p.units,
            "paper_mm": [p.paper[0] * unit_mm, p.paper[1] * unit_mm],
            "canvas_to_paper_mm": np.round(canvas_to_paper_mm, 9).tolist(),
            "gcode": {
                "dialect": p.dialect,
                "files": ["drawing.gcode", "drawing.svg"],
                "bed": {"x": p.bed.x, "y": p.bed.y},
                "margin": p.margin,
                "drawing_size_mm": [size[0] * 1000 * scale_mm, size[1] * 1000 * scale_mm],
                "canvas_scale": scale_mm,
                "max_deviation": p.max_deviation,
                "draw_seconds": stats["draw_seconds"],
                "travel_seconds": stats["travel_seconds"],
                "pen_seconds": stats["pen_seconds"],
                "pens": per_pen,
                "pen_change": p.pen_change,
                "estimate": "look-ahead trapezoids with GRBL junction deviation; starts at X0 Y0",
            },
        }

    # -- steps ----------------------------------------------------------------------------
    @staticmethod
    def _inside(pen: np.ndarray, size, t) -> np.ndarray:
        """The plan should stay on the canvas; round-off is clipped, anything more refused
        because it would drive the pen off the paper."""
        L = np.asarray(size, dtype=float)
        tol = 1e-6 * L.max()
        bad = (pen < -tol) | (pen > L + tol)
        if bad.any():
            i = int(np.argmax(bad.any(axis=1)))
            raise PlanningError(f"gcode: the pen path leaves the canvas at sample {i} (t = {t[i]:.3f} s, "
                                f"x, y = {pen[i, 0]:.4g}, {pen[i, 1]:.4g} m; canvas {L[0]:g} × {L[1]:g} m)")
        return np.clip(pen, 0.0, L)

    def _join(self, polys: list[np.ndarray]) -> list[np.ndarray]:
        gap = self.params.join_gap
        if gap <= 0 or len(polys) < 2:
            return polys
        out = [polys[0]]
        for q in polys[1:]:
            if np.hypot(*(q[0] - out[-1][-1])) <= gap:
                out[-1] = np.vstack([out[-1], q])
            else:
                out.append(q)
        return out

    @staticmethod
    def _dedupe(q: np.ndarray) -> np.ndarray:
        """Drop vertices that rounding made equal to the one before (zero-length moves)."""
        keep = np.concatenate([[True], np.any(np.diff(q, axis=0) != 0, axis=1)])
        return q[keep]

    def _estimate(self, polys: list[np.ndarray]) -> dict[str, float]:
        """Seconds of drawing, travel and pen moves (and lengths, machine units) for the strokes,
        from the machine origin (a pen change's pause, a person's time, is not counted)."""
        p = self.params
        dwell_s = 1.0 if p.dwell_unit == "s" else 1e-3
        draw_v, travel_v = p.draw_feed / 60.0, p.travel_feed / 60.0
        draw_s = travel_s = path = travel = 0.0
        here = np.zeros(2)  # assumed start: the machine origin
        for q in polys:
            d = float(np.hypot(*(q[0] - here)))
            travel += d
            travel_s += move_time(d, travel_v, p.acceleration)
            seg = np.diff(q, axis=0)
            path += float(np.hypot(seg[:, 0], seg[:, 1]).sum())
            draw_s += polyline_time(q, draw_v, p.acceleration, p.junction_deviation)
            here = q[-1]
        pen_s = (len(polys) * (p.pen_down_dwell * dwell_s + p.pen_move_seconds)
                 + (len(polys) + 1) * (p.pen_up_dwell * dwell_s + p.pen_move_seconds))
        total = draw_s + travel_s + pen_s
        return dict(plot_seconds=total, draw_seconds=draw_s, travel_seconds=travel_s, pen_seconds=pen_s,
                    path=path, travel=travel)

    def _program(self, polys: list[np.ndarray], owner: list[int], pens, job, stats: dict[str, float]) -> list[str]:
        """The G-code lines; the estimate (``stats``) goes into the header comment."""
        p = self.params
        path, total = stats["path"], stats["plot_seconds"]
        w = _Writer(p)
        n = w.num
        w.comment(f"ergoframe {__version__}, {p.dialect} dialect, {p.units}")
        w.comment(f"robot {job.profile.name}, source {job.target.source}")
        plural = "s" if len(polys) != 1 else ""
        w.comment(f"{len(polys)} stroke{plural}, {path * MM_PER_UNIT[p.units] / 1000:.2f} m drawn, "
                  f"about {total / 60:.1f} min")
        w.lines += ["G21" if p.units == "mm" else "G20", "G90", *p.header]
        w.pen(p.pen_up, p.pen_up_dwell)  # lift before the first travel
        travel_f, draw_f = n(p.travel_feed, 1), n(p.draw_feed, 1)
        current = None
        for q, i in zip(polys, owner):
            if len(pens) > 1 and i != current:
                r = pens[i]
                w.comment(f"pen {i + 1} of {len(pens)}: {r['name']} {r['color']}, "
                          f"{float(r['width']) * 1000:g} mm")
                if current is not None:  # the first pen is in the holder when the file starts; pen is up
                    w.lines += [c.format(index=i + 1, name=r["name"], color=r["color"]) for c in p.pen_change]
                current = i
            # F on every travel and on the first draw move: Marlin runs G0 at the modal feed,
            # and a pen command (G1 Z… F…) may have changed it.
            w.lines.append(f"G0 X{n(q[0, 0])} Y{n(q[0, 1])} F{travel_f}")
            w.pen(p.pen_down, p.pen_down_dwell)
            w.lines += [f"G1 X{n(x)} Y{n(y)}" for x, y in q[1:]]
            if len(q) > 1:
                w.lines[len(w.lines) - (len(q) - 1)] += f" F{draw_f}"
            w.pen(p.pen_up, p.pen_up_dwell)
        w.lines += p.footer
        too_long = [line for line in w.lines if len(line) > p.max_line]
        if too_long:
            raise PlanningError(f"gcode: a line is {len(too_long[0])} characters, more than max_line "
                                f"{p.max_line}: {too_long[0][:40]!r}; lower decimals")
        return w.lines
