"""The scorecard: it must tell a drawing's own source from another image, a real drawing from
a blank page or a uniform scribble, and read every kind of drawing file (or say which line is
wrong)."""
from __future__ import annotations

import json
from importlib import resources

import numpy as np
import pytest

from ergoframe import score as S
from ergoframe.basis import Basis
from ergoframe.errors import InputError
from ergoframe.interfaces import Problem
from ergoframe.target import Target, load_sample, render_text
from ergoframe_plugins.controllers.cfec import CFEC
from ergoframe_plugins.dynamics.integrators import SingleIntegrator
from ergoframe_plugins.planners.classic import Classic

SIZE = (0.18, 0.20)
PEN = 0.00025
# the perceptual numbers: larger is better for these, smaller for the metric ones
HIGHER = ("ssim_64", "tone_correlation_64", "structure_256")
LOWER = ("metric", "metric_ratio")


def _plan(controller, grey, duration=40.0, dt=0.004, K=30, speed=0.75):
    tgt = Target.from_grey(grey, SIZE, "test")
    b = Basis(K, SIZE)
    dyn = SingleIntegrator(pen_speed=speed)
    pb = Problem(basis=b, phik=tgt.phi_k(b), duration=duration, dt=dt,
                 x0=dyn.initial_state(np.array([0.09, 0.1])), target=tgt.density)
    plan = controller.plan(pb, dyn)
    return S.Drawing.from_path(plan.t, plan.pen, plan.pen_down, SIZE, PEN, source=controller.name)


@pytest.fixture(scope="module")
def letters():
    aspect = SIZE[0] / SIZE[1]
    return {c: render_text(c, aspect=aspect) for c in "NL"}


@pytest.fixture(scope="module")
def drawings(letters):
    """A drawing of N and of L by CFEC (an ergodic scribble) and by classic (outlines and fill)."""
    return {(name, c): _plan(ctl, letters[c]) for c in "NL" for name, ctl in (("cfec", CFEC()), ("classic", Classic()))}


@pytest.fixture(scope="module")
def portrait_drawing():
    return _plan(Classic(), load_sample("portrait"), duration=60.0)


def _better(a: dict, b: dict) -> list[str]:
    """The scorecard numbers on which a is not better than b."""
    return [k for k in HIGHER if not a[k] > b[k]] + [k for k in LOWER if not a[k] < b[k]]


def test_coefficients_are_basis_phi_k():
    b = Basis(20, SIZE)
    d = np.random.default_rng(0).random((60, 54))
    assert np.allclose(S._coefficients(d, b.grid_tables(54, 60)), b.phi_k(d), rtol=1e-10, atol=1e-12)


def test_tone_ssim_is_scikit_images():
    from skimage.metrics import structural_similarity

    rng = np.random.default_rng(1)
    a = rng.random((71, 64))
    b = np.clip(0.5 * a + 0.4 * rng.random(a.shape), 0, 1)
    ref = structural_similarity(a, b, data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
    assert S.tone_ssim(a, b) == pytest.approx(ref, rel=1e-9)


def test_own_source_beats_another_image(portrait_drawing):
    own = S.scorecard(portrait_drawing, load_sample("portrait"))
    other = S.scorecard(portrait_drawing, load_sample("landscape"))
    assert not _better(own, other), f"not better against its own source on {_better(own, other)}"


@pytest.mark.parametrize("planner", ["cfec", "classic"])
def test_a_drawing_of_N_is_closer_to_N_than_to_L(drawings, letters, planner):
    for drawn, other in (("N", "L"), ("L", "N")):
        d = drawings[(planner, drawn)]
        own, wrong = S.scorecard(d, letters[drawn]), S.scorecard(d, letters[other])
        assert not _better(own, wrong), f"{planner}'s {drawn} is not closer to {drawn} on {_better(own, wrong)}"


def test_blank_page_and_uniform_scribble_score_worse(drawings, letters, portrait_drawing):
    blank = S.Drawing(size=SIZE, pen_width=PEN, strokes=[])
    # a lawn-mower scribble over the whole canvas, as much line as the real drawing
    real = drawings[("cfec", "N")]
    length = real.lengths()["pen_down_length_m"]
    rows = int(length / SIZE[0])
    ys = np.linspace(0.002, SIZE[1] - 0.002, rows)
    xs = np.where(np.arange(rows) % 2 == 0, 0.002, SIZE[0] - 0.002)
    zig = np.column_stack([np.column_stack([xs, SIZE[0] - xs]).ravel(), np.repeat(ys, 2)])
    scribble = S.Drawing(size=SIZE, pen_width=PEN, strokes=[zig])
    for image, good in ((letters["N"], [real, drawings[("classic", "N")]]), (load_sample("portrait"), [portrait_drawing])):
        for fake in (blank, scribble):
            f = S.scorecard(fake, image)
            for g in good:
                c = S.scorecard(g, image)
                assert not _better(c, f), f"{g.source} is not better than a {'blank page' if fake is blank else 'scribble'} on {_better(c, f)}"


def test_ink_measures(drawings):
    d = drawings[("classic", "N")]
    c = S.scorecard(d, render_text("N", aspect=SIZE[0] / SIZE[1]))
    assert c["strokes"] == len([s for s in d.strokes if len(s)]) and c["pen_lifts"] == c["strokes"] - 1
    assert c["ink_coverage"] == pytest.approx(c["pen_down_length_m"] * PEN / (SIZE[0] * SIZE[1]))
    assert c["total_length_m"] == pytest.approx(c["pen_down_length_m"] + c["pen_up_length_m"])
    assert 0 < c["ink_fraction"] < 1
    assert S.scorecard(d, render_text("N"), robot_seconds=lambda dr: 12.5)["robot_seconds"] == 12.5


def test_json_line_and_figure(drawings, letters, tmp_path):
    sc = S.score(drawings[("cfec", "N")], letters["N"])
    line = sc.json_line()
    assert "\n" not in line and json.loads(line)["metric"] == pytest.approx(sc.card["metric"])
    assert json.loads(S.json_line({"a": float("nan"), "b": np.float32(1.5)})) == {"a": None, "b": 1.5}
    sc.figure(tmp_path / "f.png", "N")
    assert (tmp_path / "f.png").stat().st_size > 10_000


# -- files ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def plotter_run(tmp_path_factory):
    from ergoframe.draw import draw

    out = tmp_path_factory.mktemp("runs") / "plot"
    draw("plotter", sample="portrait", duration=30, out=out)
    return out


def test_run_svg_gcode_and_png_of_one_drawing_score_alike(plotter_run):
    from ergoframe.profile import load_profile

    portrait = load_sample("portrait")
    prof = load_profile("plotter")
    run = S.scorecard(S.read_run(plotter_run), portrait)
    gcode = S.scorecard(S.read_gcode(plotter_run / "drawing.gcode", profile="plotter"), portrait)
    # the SVG's page is the A4 sheet; the canvas sits inside the 10 mm margins
    m = prof.backend.params["margin"]
    svg = S.scorecard(S.read_svg(plotter_run / "drawing.svg", frame=(m, m, 210 - 2 * m, 297 - 2 * m)), portrait)
    by_profile = S.read_svg(plotter_run / "drawing.svg", profile="plotter")
    assert by_profile.size == pytest.approx(prof.size)
    assert S.scorecard(by_profile, portrait)["metric"] == pytest.approx(svg["metric"], rel=1e-6)
    png = S.scorecard(S.read_drawing(plotter_run / "drawing.png", size=prof.size), portrait)
    assert run["robot_seconds"] > 30  # the plotter's estimate, not the plan's duration
    for other in (gcode, svg, png):
        assert other["metric"] == pytest.approx(run["metric"], rel=0.1)
        assert other["ssim_64"] == pytest.approx(run["ssim_64"], abs=0.03)
        assert other["structure_256"] == pytest.approx(run["structure_256"], abs=0.05)
    assert gcode["pen_down_length_m"] == pytest.approx(run["pen_down_length_m"], rel=0.01)
    assert svg["pen_down_length_m"] == pytest.approx(run["pen_down_length_m"], rel=0.01)


SVG_OK = """<?xml version="1.0"?>
<svg xmlns="http://www.w3.org/2000/svg" width="100mm" height="50mm" viewBox="0 0 100 50">
  <g transform="translate(10,0)" stroke="black" stroke-width="0.5" fill="none">
    <path d="M0,10 L20,10 L20,30"/>
    <polyline points="30,40 40,40"/>
    <line x1="50" y1="5" x2="60" y2="5"/>
  </g>
  <defs><path d="M0,0 L100,50"/></defs>
  <path d="M0,0 L100,50" style="display:none"/>
</svg>
"""


def test_svg_strokes_units_and_transforms(tmp_path):
    f = tmp_path / "ok.svg"
    f.write_text(SVG_OK)
    d = S.read_svg(f)
    assert d.size == pytest.approx((0.1, 0.05))
    assert d.pen_width == pytest.approx(0.0005)
    assert len(d.strokes) == 3
    # (10 + 0, 10) in SVG user units (mm, y down) is (0.010, 0.040) m on the canvas (y up)
    assert d.strokes[0][0] == pytest.approx([0.010, 0.040])
    assert d.lengths()["pen_down_length_m"] == pytest.approx(0.040 + 0.010 + 0.010)


@pytest.mark.parametrize("text, line", [
    (SVG_OK.replace("<polyline points=\"30,40 40,40\"/>", "<polyline points=\"30,40 40,40\">"), 7),  # </g> closes nothing open
    (SVG_OK.replace("M0,10 L20,10 L20,30", "M0,10 L20,x10"), 4),
    (SVG_OK.replace("<polyline points=\"30,40 40,40\"/>", "<polyline points=\"30,40 40\"/>"), 5),
    ("<html><body/></html>", 1),
], ids=["unclosed element", "bad path data", "odd points", "not svg"])
def test_malformed_svg_names_the_file_and_line(tmp_path, text, line):
    f = tmp_path / "bad.svg"
    f.write_text(text)
    with pytest.raises(InputError) as e:
        S.read_drawing(f)
    msg = str(e.value)
    assert str(f) in msg and f"line {line}:" in msg and "\n" not in msg


SERVO = """; a square and a dash
G21
G90
M5
G0 X10 Y10 F6000
M3 S90
G4 P0.15
G1 X20 Y10 F3000
G1 X20 Y20
M5
G0 X30 Y30
M3 S90
G1 X40 Y30
M5
M2
"""
ZPEN = SERVO.replace("M5", "G0 Z3 F1200").replace("M3 S90", "G1 Z0 F600").replace("M2", "M84")


@pytest.mark.parametrize("text", [SERVO, ZPEN, SERVO.replace("G21", "G20").replace("X10 Y10", "X10 Y10")])
def test_gcode_pen_dialects(tmp_path, text):
    f = tmp_path / "d.gcode"
    f.write_text(text)
    d = S.read_gcode(f, frame=(0, 0, 100, 100))
    assert len(d.strokes) == 2
    mm = 25.4 if "G20" in text else 1.0
    assert d.lengths()["pen_down_length_m"] == pytest.approx((20 + 10) * mm * 1e-3)
    assert d.strokes[0][0] == pytest.approx([0.010 * mm, 0.010 * mm])


def test_gcode_of_a_profile_uses_its_pen_lines_and_canvas(plotter_run):
    d = S.read_gcode(plotter_run / "drawing.gcode", profile="plotter")
    assert d.size == pytest.approx((0.19, 0.277))
    lo = np.min([s.min(axis=0) for s in d.strokes], axis=0)
    hi = np.max([s.max(axis=0) for s in d.strokes], axis=0)
    assert (lo >= -1e-6).all() and (hi <= np.array(d.size) + 1e-6).all()


@pytest.mark.parametrize("bad, line", [("G1 X1.0 Yabc", 5), ("G1 X1 (never closed", 5), ("G1 X1..2", 5),
                                        ("G2 X1 Y1 I1 J0", 5), ("hello", 5)])
def test_malformed_gcode_names_the_file_and_line(tmp_path, bad, line):
    lines = SERVO.splitlines()
    lines.insert(4, bad)
    f = tmp_path / "bad.gcode"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        S.read_drawing(f)
    msg = str(e.value)
    assert str(f) in msg and f"line {line}:" in msg and "\n" not in msg


def test_raster_paper_is_made_white(tmp_path):
    import cv2

    g = np.full((200, 180), 200, np.uint8)  # grey paper
    g[80:120, 60:120] = 20
    cv2.imwrite(str(tmp_path / "scan.png"), g)
    d = S.read_raster(tmp_path / "scan.png", size=SIZE)
    assert d.raster.max() == pytest.approx(1.0) and d.raster.min() < 0.15
    assert S.scorecard(d, g.astype(float) / 255)["ink_fraction"] == pytest.approx(40 * 60 / (200 * 180), rel=0.1)


def test_gallery_ships_varied_free_images_with_sources():
    from ergoframe import gallery
    from ergoframe.target import load_image

    entries = gallery.entries()
    assert len(entries) >= 10
    sources = (gallery.path(entries[0]["name"]).parent / "SOURCES.md").read_text()
    for e in entries:
        g = load_image(gallery.path(e["name"]))
        assert max(g.shape) <= 640 and g.std() > 0.05, e["name"]
        assert any(w in e["licence"] for w in ("public domain", "CC0", "no third-party")), e["name"]
        assert f"`{e['file']}`" in sources and e["licence"] in sources
    kinds = " ".join(e["kind"] for e in entries)
    for word in ("portrait", "busy", "grey", "dark", "animal", "objects", "night", "landscape", "line drawing", "text"):
        assert word in kinds, word


# -- the command line (subprocess, real files) ----------------------------------------------------
def _cli(*args, cwd=None):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "ergoframe.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd)


def test_cli_scores_a_run_an_svg_and_gcode_with_one_json_line(plotter_run, tmp_path):
    from importlib import resources

    portrait = resources.files("ergoframe.samples") / "portrait.png"
    summary = json.loads((plotter_run / "summary.json").read_text())
    cards = {}
    for name, extra in (("run", ["--figure", tmp_path / "f.png"]), ("drawing.svg", ["--robot", "plotter"]),
                        ("drawing.gcode", ["--robot", "plotter"])):
        path = plotter_run if name == "run" else plotter_run / name
        r = _cli("score", path, "--target", portrait, "--json", *extra)
        assert r.returncode == 0, r.stderr
        assert len(r.stdout.splitlines()) == 1
        cards[name] = json.loads(r.stdout)
    assert (tmp_path / "f.png").stat().st_size > 10_000
    # the run directory scores as its own summary says
    assert cards["run"]["metric"] == pytest.approx(summary["scorecard"]["metric"], rel=1e-3)
    assert cards["run"]["robot_seconds"] == pytest.approx(summary["plot_seconds"])
    # the plotter's estimate of the G-code it wrote, read back through the profile
    assert cards["drawing.gcode"]["robot_seconds"] == pytest.approx(summary["plot_seconds"], rel=0.01)
    for name in ("drawing.svg", "drawing.gcode"):
        assert cards[name]["ssim_64"] == pytest.approx(cards["run"]["ssim_64"], abs=0.03)


@pytest.mark.parametrize("suffix, text, line", [
    (".svg", SVG_OK.replace("M0,10 L20,10 L20,30", "M0,10 L20,x10"), 4),
    (".gcode", SERVO.replace("G1 X20 Y20", "G1 X20 Y2O"), 9),
])
def test_cli_malformed_file_is_one_line_naming_file_and_line(tmp_path, suffix, text, line):
    f = tmp_path / f"bad{suffix}"
    f.write_text(text)
    r = _cli("score", f, "--target", tmp_path / "unused.png")
    assert r.returncode == 1 and r.stdout == ""
    assert len(r.stderr.splitlines()) == 1 and str(f) in r.stderr and f"line {line}:" in r.stderr, r.stderr


def test_cli_compare_writes_figure_and_tables(tmp_path):
    out = tmp_path / "cmp"
    r = _cli("compare", "portrait", "--planners", "cfec,classic", "--duration", "10", "-K", "20", "--out", out)
    assert r.returncode == 0, r.stderr
    rows = {row["planner"]: row for row in json.loads((out / "compare.json").read_text())}
    assert set(rows) == {"cfec", "classic"}
    for row in rows.values():
        for key in ("metric", "ssim_64", "structure_256", "plan_seconds", "strokes", "pen_lifts", "robot_seconds"):
            assert row[key] is not None, key
        assert row["robot_seconds"] == pytest.approx(10.0)  # the canvas: the drawing time itself
    # both lift the pen (cfec since the ink model, issue 13)
    for name in ("cfec", "classic"):
        assert rows[name]["pen_lifts"] == rows[name]["strokes"] - 1 > 10
    md = (out / "compare.md").read_text()
    assert "| classic |" in md and "| cfec |" in md and "| classic |" in r.stdout
    assert (out / "compare.png").stat().st_size > 30_000
    again = _cli("compare", "portrait", "--planners", "cfec", "--out", out)
    assert again.returncode == 1 and "--overwrite" in again.stderr and len(again.stderr.splitlines()) == 1
