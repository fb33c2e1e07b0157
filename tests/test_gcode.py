"""The pen-plotter backend: G-code read back with a real interpreter (pygcode, test-only:
it is GPL), SVG read back with svgpathtools, the mapping, the time estimate, bad input."""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pygcode  # test-only (GPL): the package never imports it
import pytest
import svgpathtools
import yaml

from ergoframe.cli import main
from ergoframe.draw import draw
from ergoframe.errors import ErgoframeError, ProfileError
from ergoframe.interfaces import Job, Plan, Problem
from ergoframe.profile import load_profile
from ergoframe.run import RunDir, read_csv
from ergoframe.basis import Basis
from ergoframe.target import Target
from ergoframe_plugins.backends.gcode import GcodeBackend, machine_transform
from ergoframe_plugins.backends.polyline import move_time, polyline_time, simplify

ROUND = 1e-3  # coordinates are written with 3 decimals

# The drawing area (bed minus margins) of each shipped profile, worked out by hand.
SHIPPED = {
    "plotter": dict(box=((10, 200), (10, 287)), paper=(210, 297), dwell="0.15"),
    "marlin_plotter": dict(box=((10, 210), (10, 210)), paper=(220, 220), dwell="50"),
}


# -- reading G-code back ------------------------------------------------------------------
@dataclass
class Move:
    kind: str  # "G0" or "G1"
    start: np.ndarray
    end: np.ndarray
    feed: float
    pen_down: bool
    line: int


@dataclass
class Program:
    moves: list[Move] = field(default_factory=list)
    pen_events: list[tuple[int, str]] = field(default_factory=list)  # (line, "up"/"down")
    dwells: list[str] = field(default_factory=list)
    final_pen_down: bool | None = None
    lines: int = 0

    @property
    def xy_moves(self) -> list[Move]:
        return [m for m in self.moves if np.any(m.start[:2] != m.end[:2])]

    def strokes(self) -> list[np.ndarray]:
        """Pen-down polylines: each starts where the pen went down."""
        out: list[list[np.ndarray]] = []
        for m in self.xy_moves:
            if not m.pen_down:
                continue
            if not out or out[-1][-1] is None or np.any(out[-1][-1] != m.start[:2]):
                out.append([m.start[:2]])
            out[-1].append(m.end[:2])
        return [np.array(s) for s in out]


def run_gcode(text: str, params) -> Program:
    """Interpret the file line by line. Pen state follows the profile's pen commands; every
    other line goes through pygcode's Machine, which tracks position and the modal feed."""
    machine = pygcode.Machine()
    prog = Program()
    pen_down: bool | None = None  # unknown until the program says
    up, down = list(params.pen_up), list(params.pen_down)
    lines = text.splitlines()
    prog.lines = len(lines)
    body_start = lines.index("G90") + 1
    in_footer_from = len(lines) - len(params.footer)
    for i, raw in enumerate(lines):
        line = pygcode.Line(raw)  # every line must parse
        if raw in up or raw in down:
            state = raw in down
            if (state and raw == down[0]) or (not state and raw == up[0]):
                prog.pen_events.append((i, "down" if state else "up"))
            pen_down = state
        if any(isinstance(g, pygcode.GCodeDwell) for g in line.block.gcodes):
            prog.dwells.append(raw.split("P", 1)[1])
        start = np.array([machine.pos.X, machine.pos.Y, machine.pos.Z], float)
        try:
            machine.process_block(line.block)
        except pygcode.exceptions.MachineInvalidState:
            # pygcode's machine knows no M84 and the like: allowed only in the header and
            # footer, and only without motion words.
            assert i < body_start + len(params.header) or i >= in_footer_from, raw
            assert not re.search(r"[XYZ]", raw), raw
            continue
        end = np.array([machine.pos.X, machine.pos.Y, machine.pos.Z], float)
        motion = [g for g in line.block.gcodes if isinstance(g, (pygcode.GCodeRapidMove, pygcode.GCodeLinearMove))]
        if motion:
            kind = "G0" if isinstance(motion[0], pygcode.GCodeRapidMove) else "G1"
            feed = float(machine.mode.feed_rate.word.value)
            prog.moves.append(Move(kind, start, end, feed, bool(pen_down), i))
            assert pen_down is not None or np.all(start[:2] == end[:2]), f"line {i}: a move before any pen command"
    prog.final_pen_down = pen_down
    return prog


def svg_strokes(path: Path):
    paths, _, attrs = svgpathtools.svg2paths2(str(path))
    out = []
    for p in paths:
        pts = [p[0].start] + [seg.end for seg in p]
        out.append(np.array([[z.real, z.imag] for z in pts]))
    return out, attrs


def to_canvas(A, pts):
    Ai = np.linalg.inv(np.asarray(A))
    return pts @ Ai[:2, :2].T + Ai[:2, 2]


def check_program(prog: Program, params, box, summary):
    """The invariants every G-code file must satisfy."""
    (x0, x1), (y0, y1) = box
    eps = 1e-6
    for m in prog.xy_moves:  # every move inside the bed minus margins (Z-only moves stay put)
        assert x0 - eps <= m.end[0] <= x1 + eps and y0 - eps <= m.end[1] <= y1 + eps, f"line {m.line}: {m.end}"
    for m in prog.xy_moves:
        if m.kind == "G0":
            assert not m.pen_down, f"line {m.line}: travel with the pen down"
        else:
            assert m.pen_down, f"line {m.line}: G1 XY move with the pen up"
            assert m.feed == pytest.approx(params.draw_feed), f"line {m.line}: feed {m.feed}"
            assert m.feed > 0
    # The pen is lifted before the first travel and is up at the end.
    first_travel = next(m.line for m in prog.xy_moves if m.kind == "G0")
    assert prog.pen_events and prog.pen_events[0][1] == "up" and prog.pen_events[0][0] < first_travel
    assert prog.final_pen_down is False
    n_strokes = len(prog.strokes())
    assert [e for _, e in prog.pen_events].count("down") == summary["strokes"] >= n_strokes
    assert [e for _, e in prog.pen_events].count("up") == summary["strokes"] + 1
    assert summary["pen_lifts"] == summary["strokes"] - 1
    assert summary["gcode_lines"] == prog.lines


def check_path(prog: Program, planned_machine: np.ndarray, deviation: float) -> float:
    """Each G-code vertex is a planned point (within rounding), in order, from the first to
    the last, and every planned point lies within the deviation of the G-code polyline.
    Returns the worst distance."""
    (stroke,) = prog.strokes()
    j = 0
    for v in stroke:
        d = np.hypot(*(planned_machine[j:] - v).T)
        k = int(np.argmax(d <= ROUND))
        assert d[k] <= ROUND, f"vertex {v} is not a planned point after sample {j}"
        j += k
    assert np.hypot(*(stroke[0] - planned_machine[0])) <= ROUND
    assert np.hypot(*(stroke[-1] - planned_machine[-1])) <= ROUND
    worst = max(_dist_to_polyline(chunk, stroke).max() for chunk in np.array_split(planned_machine, 20))
    assert worst <= deviation + 2 * ROUND, worst
    return float(worst)


# -- end to end ---------------------------------------------------------------------------
@pytest.fixture(scope="module", params=sorted(SHIPPED))
def plotter_run(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / request.param
    # one continuous stroke (the paper's point pen): these tests check the path's G-code vertex by
    # vertex; G-code with the ink model's pen lifts is checked in test_ink.py
    res = draw(request.param, text="N", duration=6, dt=0.002, coefficients=12, ink=False, out=out)
    return request.param, res


def test_gcode_runs_on_a_real_interpreter(plotter_run):
    name, res = plotter_run
    prof = load_profile(name)
    params = GcodeBackend(**prof.backend.params).params
    s = res.summary
    text = (res.out / "drawing.gcode").read_text()
    prog = run_gcode(text, params)
    check_program(prog, params, SHIPPED[name]["box"], s)
    assert s["strokes"] == 1 and s["pen_lifts"] == 0
    assert set(prog.dwells) == {SHIPPED[name]["dwell"]}  # firmware's own dwell unit
    assert text.splitlines()[3:5] == ["G21", "G90"]

    traj = read_csv(res.out / "trajectory.csv")
    planned = np.column_stack([traj["x"], traj["y"]])
    A = np.asarray(s["canvas_to_machine"])
    planned_m = planned @ A[:2, :2].T + A[:2, 2]
    worst = check_path(prog, planned_m, params.max_deviation)
    assert worst > 0.2 * params.max_deviation  # the simplification did use its budget
    (stroke,) = prog.strokes()
    assert s["points_before"] == len(planned) > s["points_after"] == len(stroke)
    assert s["path_mm"] == pytest.approx(np.hypot(*np.diff(stroke, axis=0).T).sum(), rel=1e-9)
    # the estimate: no faster than the feed allows, slower because of the corners
    assert s["path_mm"] / (params.draw_feed / 60) < s["plot_seconds"] < 10 * s["path_mm"] / (params.draw_feed / 60)
    # summary.json holds the affine; every vertex maps back inside the canvas
    saved = json.loads((res.out / "summary.json").read_text())
    assert saved["machine_units"] == "mm" and np.allclose(saved["canvas_to_machine"][2], [0, 0, 1])
    back = to_canvas(A, stroke)
    assert back.min() >= -1e-6 and np.all(back.max(axis=0) <= np.asarray(prof.size) + 1e-6)


def test_svg_reads_back_as_the_same_path(plotter_run):
    name, res = plotter_run
    W, H = SHIPPED[name]["paper"]
    strokes, attrs = svg_strokes(res.out / "drawing.svg")
    assert attrs["viewBox"].split() == ["0", "0", str(W), str(H)]
    assert attrs["width"] == f"{W}mm" and attrs["height"] == f"{H}mm"
    prog = run_gcode((res.out / "drawing.gcode").read_text(),
                     GcodeBackend(**load_profile(name).backend.params).params)
    (g,) = prog.strokes()
    assert len(strokes) == 1 and strokes[0].shape == g.shape
    # both shipped machines: origin bottom-left, X right, Y up, so SVG y = H − Y
    np.testing.assert_allclose(strokes[0], np.column_stack([g[:, 0], H - g[:, 1]]), atol=ROUND)


def test_cli_draw_on_the_plotter_and_a_broken_profile(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    data = yaml.safe_load(Path(load_profile("plotter").source).read_text())
    data["backend"]["params"]["travel_feed"] = -5
    bad.write_text(yaml.safe_dump(data))
    out = tmp_path / "never"
    assert main(["draw", "--robot", str(bad), "--text", "A", "--duration", "1", "--out", str(out), "-q"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "travel_feed" in err and "greater than 0" in err
    assert "Traceback" not in err and not out.exists()
    assert not list(tmp_path.glob(".never*"))


# -- mapping ------------------------------------------------------------------------------
def _params(**over):
    base = dict(bed={"x": 210, "y": 297}, margin=10)
    return GcodeBackend(**{**base, **over}).params


@pytest.mark.parametrize("over, size, corners", [
    # origin front-left, X right, Y up: canvas (0, 0) → (10, 10)
    ({}, (0.19, 0.277), [(10, 10), (200, 287)]),
    # origin top-left with Y pointing down the sheet
    ({"origin": "top-left", "y_axis": "down"}, (0.19, 0.277), [(10, 287), (200, 10)]),
    # homed at the top-right, negative workspace
    ({"origin": "top-right"}, (0.19, 0.277), [(-200, -287), (-10, -10)]),
    # X mirrored: origin bottom-right, +X to the left
    ({"origin": "bottom-right", "x_axis": "left"}, (0.19, 0.277), [(200, 10), (10, 287)]),
    # a landscape machine holding the sheet in portrait: +X up the sheet, +Y to the left
    ({"bed": {"x": 297, "y": 210}, "origin": "bottom-right", "x_axis": "up", "y_axis": "left"},
     (0.19, 0.277), [(10, 200), (287, 10)]),
    # a square canvas keeps its aspect: 190 × 190 mm, centred vertically
    ({}, (0.1, 0.1), [(10, 53.5), (200, 243.5)]),
    # inches: 8.5 × 11 in letter, 0.5 in margin, a 7.5 × 10 in canvas drawn 1:1
    ({"units": "in", "bed": {"x": 8.5, "y": 11}, "margin": 0.5}, (7.5 * 0.0254, 10 * 0.0254),
     [(0.5, 0.5), (8.0, 10.5)]),
])
def test_mapping_honours_origin_flips_and_aspect(over, size, corners):
    A, _ = machine_transform(_params(**over), size)
    got = np.array([A @ [0, 0, 1], A @ [size[0], size[1], 1]])[:, :2]
    np.testing.assert_allclose(got, corners, atol=1e-9)
    assert abs(np.linalg.det(A[:2, :2])) > 0 and np.allclose(A[2], [0, 0, 1])


# -- strokes with pen lifts ---------------------------------------------------------------
def _job(profile, size):
    grey = np.ones((40, 40))
    grey[10:30, 10:30] = 0.0
    target = Target.from_grey(grey, size, "test:square", "none", width_px=64)
    basis = Basis(4, size)
    problem = Problem(basis=basis, phik=target.phi_k(basis), duration=1.0, dt=0.01, x0=np.zeros(2))
    return Job(profile=profile, target=target, problem=problem, controller="none", dynamics=None)


def test_pen_column_gives_strokes_with_lifts(tmp_path):
    prof = load_profile("plotter")
    Lx, Ly = prof.size
    square = np.array([[0.02, 0.02], [0.08, 0.02], [0.08, 0.08], [0.02, 0.08], [0.02, 0.02]])
    line = np.linspace([0.10, 0.20], [0.18, 0.26], 30)  # collinear: simplifies to 2 points
    dot = np.array([[0.15, 0.05]])
    gap = np.array([[0.12, 0.12]])  # a pen-up sample between strokes
    xy = np.vstack([square, gap, line, gap, dot, gap])
    down = np.concatenate([np.ones(5), [0], np.ones(30), [0], [1], [0]]).astype(bool)
    t = np.arange(len(xy)) * 0.01
    plan = Plan(t=t, x=xy, u=np.zeros_like(xy), pen=xy, pen_down=down)
    backend = GcodeBackend(**prof.backend.params)
    with RunDir(tmp_path / "run") as run:
        ex = backend.execute(plan, _job(prof, (Lx, Ly)), run)
    s = ex.summary
    assert s["strokes"] == 3 and s["pen_lifts"] == 2 and s["points_after"] == 5 + 2 + 1
    prog = run_gcode((tmp_path / "run" / "drawing.gcode").read_text(), backend.params)
    check_program(prog, backend.params, SHIPPED["plotter"]["box"], s)
    got = prog.strokes()  # the dot has no draw move: two drawn polylines
    A = np.asarray(s["canvas_to_machine"])
    np.testing.assert_allclose(to_canvas(A, got[0]), square, atol=1e-6)
    np.testing.assert_allclose(to_canvas(A, got[1]), line[[0, -1]], atol=1e-6)
    assert s["path_mm"] == pytest.approx(4 * 60 + np.hypot(80, 60), abs=1e-3)
    svg, _ = svg_strokes(tmp_path / "run" / "drawing.svg")
    assert len(svg) == 3 and len(svg[2]) == 2 and np.all(svg[2][0] == svg[2][1])
    np.testing.assert_allclose(svg[2][0], [10 + 150, 297 - (10 + 50)], atol=ROUND)
    # The same plan with strokes joined across small gaps: one pen-down for all.
    joined = GcodeBackend(**{**prof.backend.params, "join_gap": 500})
    with RunDir(tmp_path / "joined") as run:
        assert joined.execute(plan, _job(prof, (Lx, Ly)), run).summary["pen_lifts"] == 0


def test_pens_are_drawn_in_turn_with_the_dialects_pause_and_never_joined(tmp_path):
    """Two pens in plan_info (as ergoframe.pens writes it): each pen's strokes, then the
    profile's pen_change (placeholders filled) with the pen up; join_gap never joins two pens."""
    prof = load_profile("marlin_plotter")
    a = np.linspace([0.02, 0.02], [0.08, 0.02], 10)
    b = np.linspace([0.08, 0.02], [0.08, 0.09], 10)  # starts where the first pen stopped
    xy = np.vstack([a, b])
    down = np.ones(len(xy), bool)
    down[len(a)] = False
    info = {"pens": [{"name": "black", "color": "#000000", "width": 4e-4, "first": 0, "stop": len(a)},
                     {"name": "red", "color": "#ff0000", "width": 8e-4, "first": len(a), "stop": len(xy)}]}
    plan = Plan(t=np.arange(len(xy)) * 0.01, x=xy, u=np.zeros_like(xy), pen=xy, pen_down=down, info=info)
    params = dict(prof.backend.params, join_gap=500, pen_change=["; load pen {index}: {name} {color}", "M0"])
    backend = GcodeBackend(**params)
    with RunDir(tmp_path / "run") as run:
        s = backend.execute(plan, _job(prof, prof.size), run).summary
    lines = (tmp_path / "run" / "drawing.gcode").read_text().splitlines()
    i = lines.index("; load pen 2: red #ff0000")
    assert lines[i + 1] == "M0" and lines.count("M0") == 1 and s["pen_changes"] == 1
    last_pen = [ln for ln in lines[:i] if ln in params["pen_up"] + params["pen_down"]][-1]
    assert last_pen in params["pen_up"]
    assert s["strokes"] == 2 and s["pen_lifts"] == 1  # not joined across the pens despite join_gap
    assert [(p["name"], p["strokes"]) for p in s["gcode"]["pens"]] == [("black", 1), ("red", 1)]
    # the red pen's first sample is its travel target (pen up): 8 of its 9 segments are drawn
    assert [p["path_mm"] for p in s["gcode"]["pens"]] == pytest.approx([60.0, 70.0 * 8 / 9], abs=1e-3)
    prog = run_gcode("\n".join(lines), backend.params)
    check_program(prog, backend.params, SHIPPED["marlin_plotter"]["box"], s)
    assert len(prog.strokes()) == 2
    layers = svgpathtools.Document(str(tmp_path / "run" / "drawing.svg")).tree.getroot()
    ink = "{http://www.inkscape.org/namespaces/inkscape}"
    got = [(g.get(f"{ink}label"), g.get("stroke"), g.get("stroke-width"))
           for g in layers.iter("{http://www.w3.org/2000/svg}g") if g.get(f"{ink}groupmode") == "layer"]
    assert got == [("1 black", "#000000", "0.4"), ("2 red", "#ff0000", "0.8")]


def test_inch_machine_with_paren_comments_and_y_down(tmp_path):
    """Letter paper in inches, homed at the top-left with +Y down the sheet, LinuxCNC-style
    parenthesis comments: the same invariants hold in its own units."""
    prof = load_profile("plotter")
    params = dict(prof.backend.params, units="in", bed={"x": 8.5, "y": 11}, margin=0.5, origin="top-left",
                  y_axis="down", draw_feed=120, travel_feed=240, acceleration=40, max_deviation=0.004,
                  comment="()", footer=["M2"])
    backend = GcodeBackend(**params)
    rng = np.random.default_rng(0)
    xy = np.clip(np.cumsum(rng.normal(size=(400, 2)) * 0.002, axis=0) + [0.095, 0.13], 0, prof.size)
    plan = Plan(t=np.arange(len(xy)) * 0.01, x=xy, u=np.zeros_like(xy), pen=xy)
    with RunDir(tmp_path / "run") as run:
        s = backend.execute(plan, _job(prof, prof.size), run).summary
    text = (tmp_path / "run" / "drawing.gcode").read_text()
    lines = text.splitlines()
    assert lines[0].startswith("(ergoframe") and "G20" in lines and s["machine_units"] == "in"
    prog = run_gcode(text, backend.params)
    # A 0.19 × 0.277 m canvas inside 7.5 × 10 in: 10 in tall (10 / 0.277 in per metre),
    # centred across; Y counts down from the top edge
    check_program(prog, backend.params, ((0.5, 8.0), (0.5, 10.5)), s)
    A = np.asarray(s["canvas_to_machine"])
    assert A[0, 0] == pytest.approx(10 / 0.277) and A[1, 1] == pytest.approx(-10 / 0.277)
    assert A[0, 2] == pytest.approx(0.5 + (7.5 - 0.19 * 10 / 0.277) / 2) and A[1, 2] == pytest.approx(10.5)
    check_path(prog, xy @ A[:2, :2].T + A[:2, 2], backend.params.max_deviation)
    assert s["path_mm"] == pytest.approx(25.4 * np.hypot(*np.diff(prog.strokes()[0], axis=0).T).sum())


def test_path_off_the_canvas_is_refused(tmp_path):
    prof = load_profile("plotter")
    xy = np.array([[0.01, 0.01], [0.5, 0.01]])  # 0.5 m is off a 0.19 m canvas
    plan = Plan(t=np.array([0, 0.01]), x=xy, u=np.zeros_like(xy), pen=xy)
    with pytest.raises(ErgoframeError, match=r"leaves the canvas at sample 1"):
        with RunDir(tmp_path / "run") as run:
            GcodeBackend(**prof.backend.params).execute(plan, _job(prof, prof.size), run)
    assert not (tmp_path / "run").exists()


# -- simplification and the time estimate -------------------------------------------------
def _dist_to_polyline(pts, poly):
    P, Q = poly[:-1], poly[1:]
    d = Q - P
    L2 = np.maximum((d * d).sum(1), 1e-300)
    s = np.clip(((pts[:, None, :] - P) * d).sum(2) / L2, 0, 1)
    return np.min(np.linalg.norm(pts[:, None, :] - P - s[..., None] * d, axis=2), axis=1)


@pytest.mark.parametrize("closed", [False, True])
def test_simplify_keeps_every_point_within_the_deviation(closed):
    rng = np.random.default_rng(3)
    pts = np.cumsum(rng.normal(size=(3000, 2)) * 0.3, axis=0)
    if closed:  # a path that comes back to its start (OpenCV's approxPolyDP drops that end)
        pts = np.vstack([pts, pts[:1]])
    keep = simplify(pts, 0.1)
    assert keep[0] == 0 and keep[-1] == len(pts) - 1 and np.all(np.diff(keep) > 0)
    assert len(keep) < 0.9 * len(pts)
    assert _dist_to_polyline(pts, pts[keep]).max() <= 0.1 + 1e-12
    # a looser tolerance keeps fewer points
    assert len(simplify(pts, 1.0)) < len(keep)


def test_time_estimate_matches_trapezoids():
    v, a = 50.0, 1000.0
    # cruise reached: accelerate v/a, cruise, brake v/a
    assert move_time(100.0, v, a) == pytest.approx(100 / v + v / a)
    # too short to reach v: a triangle
    assert move_time(1.0, v, a) == pytest.approx(2 * np.sqrt(1.0 / a))
    # a straight line cut into pieces runs through the joints at full speed
    line = np.linspace([0, 0], [100, 0], 201)
    assert polyline_time(line, v, a, 0.01) == pytest.approx(move_time(100.0, v, a))
    # without junction deviation the pen stops at every corner of a square
    sq = np.array([[0, 0], [40, 0], [40, 40], [0, 40], [0, 0]], float)
    assert polyline_time(sq, v, a, 0.0) == pytest.approx(4 * move_time(40.0, v, a))
    # with it, a 90° corner is taken at v² = a δ sin(θ/2)/(1 − sin(θ/2)), so it is faster
    assert polyline_time(sq, v, a, 0.05) < 4 * move_time(40.0, v, a)
    # a reversal always stops
    back = np.array([[0, 0], [40, 0], [0, 0]], float)
    assert polyline_time(back, v, a, 1.0) == pytest.approx(2 * move_time(40.0, v, a))


# -- bad input ----------------------------------------------------------------------------
@pytest.mark.parametrize("over, match", [
    ({"margin": 150}, r"backend\.params\.margin.*leaves no drawing area.*210 × 297"),
    ({"draw_feed": 0}, r"backend\.params\.draw_feed.*greater than 0; got 0"),
    ({"travel_feed": -1}, r"backend\.params\.travel_feed.*greater than 0"),
    ({"pen_lift": ["M5"]}, r"backend\.params\.pen_lift' is not a known field"),
    ({"units": "cm"}, r"backend\.params\.units.*'mm' or 'in'"),
    ({"dwell_unit": "us"}, r"backend\.params\.dwell_unit.*'s' or 'ms'"),
    ({"x_axis": "up", "y_axis": "down"}, r"backend\.params\.y_axis.*perpendicular to x_axis 'up'"),
    ({"pen_down": ["M3 S90\nG0 X0"]}, r"backend\.params\.pen_down\.0.*one line"),
    ({"header": ["G0 X1 " * 20]}, r"backend\.params\.header.*more than max_line 80"),
    ({"pen_up": []}, r"backend\.params\.pen_up.*at least 1"),
    ({"pen_change": ["M0 {pen}"]}, r"backend\.params\.pen_change.*'pen' is not a placeholder; use \{index\}"),
])
def test_bad_plotter_profile_is_a_one_line_error_and_writes_nothing(tmp_path, over, match):
    data = yaml.safe_load(Path(load_profile("plotter").source).read_text())
    data["backend"]["params"].update(over)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data, allow_unicode=True))
    out = tmp_path / "out"
    with pytest.raises(ProfileError, match=match) as info:
        draw(path, text="A", duration=1, out=out)
    assert "\n" not in str(info.value)
    assert not out.exists() and not list(tmp_path.glob(".out*"))


def test_package_never_imports_pygcode():
    """pygcode is GPL: a test-only dependency. No module of ergoframe or its plugins names it."""
    import ergoframe
    import ergoframe_plugins

    roots = [Path(ergoframe.__file__).parent, Path(ergoframe_plugins.__file__).parent]
    pattern = re.compile(r"^\s*(import|from)\s+pygcode", re.M)
    offenders = [p for r in roots for p in r.rglob("*.py") if pattern.search(p.read_text())]
    assert offenders == []
