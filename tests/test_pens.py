"""Several pens, one picture (ergoframe.pens): the separations, the joined run (contract,
checker), the plotter files read back with real parsers (svgpathtools' SVG tree, pygcode,
vpype's SVG reader) and the colour preview."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pygcode  # test-only (GPL)
import pytest
import svgpathtools
import vpype as vp
import yaml

from ergoframe.draw import draw
from ergoframe.errors import IncompatibleError, ProfileError, UsageError
from ergoframe.export import export
from ergoframe.pens import Pen, PALETTES, resolve_pens, separate, stacked_fraction
from ergoframe.profile import load_profile
from ergoframe.run import Run, read_csv

INK = "{http://www.inkscape.org/namespaces/inkscape}"
SVG = "{http://www.w3.org/2000/svg}"
CMYK = [Pen(n, c, 4e-4) for n, c in PALETTES["cmyk"]]


@pytest.fixture(scope="module")
def colour_png(tmp_path_factory) -> Path:
    """A colour photograph (scikit-image's astronaut, shipped in its wheel), 256 px."""
    from skimage import data

    path = tmp_path_factory.mktemp("img") / "astronaut.png"
    rgb = cv2.resize(data.astronaut(), (256, 256), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(path), rgb[..., ::-1])
    return path


@pytest.fixture(scope="module")
def cmyk_run(colour_png, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "cmyk"
    draw("plotter", image=colour_png, pens="cmyk", duration=12, coefficients=24, out=out)
    return out


# -- separations ----------------------------------------------------------------------------
def _patch(rgb) -> np.ndarray:
    return np.ones((2, 2, 3)) * np.asarray(rgb, float)


def test_gcr_puts_grey_in_black_and_colours_in_their_inks():
    grey = separate(_patch([0.5, 0.5, 0.5]), CMYK, "gcr")[0, 0]
    assert grey == pytest.approx([0, 0, 0, 0.5])
    red = separate(_patch([1, 0, 0]), CMYK, "gcr")[0, 0]  # red = magenta + yellow
    assert red == pytest.approx([0, 1, 1, 0])
    dark_red = separate(_patch([0.6, 0.2, 0.2]), CMYK, "gcr")[0, 0]  # black takes the grey part
    assert dark_red == pytest.approx([0, 0.4, 0.4, 0.4])
    # what the pens lay is what the picture lacks, channel by channel
    absorbed = dark_red @ np.array([p.absorption for p in CMYK])
    assert absorbed == pytest.approx(1 - np.array([0.6, 0.2, 0.2]))


def test_naive_separation_piles_every_pen_on_dark_places():
    naive = separate(_patch([0.2, 0.2, 0.2]), CMYK, "naive")[0, 0]
    assert (naive > 0.5).all()  # all four pens on one dark grey spot
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 1, (32, 32, 3))
    gcr, nv = separate(img, CMYK, "gcr"), separate(img, CMYK, "naive")
    assert stacked_fraction(gcr) < stacked_fraction(nv)
    assert gcr.sum() < nv.sum()  # less ink for the same picture


def test_a_palette_of_any_colours_is_separated_darkest_first():
    pens = [Pen("red", "#ff0000", 4e-4), Pen("black", "#000000", 4e-4)]
    a = separate(_patch([1.0, 0.0, 0.0]), pens)[0, 0]
    assert a == pytest.approx([1.0, 0.0])
    b = separate(_patch([0.3, 0.3, 0.3]), pens)[0, 0]
    assert b == pytest.approx([0.0, 0.7])
    # a real red ink absorbs some red light too; black darkening red first does not stop it
    real = [Pen("black", "#000000", 4e-4), Pen("red", "#d62728", 4e-4)]
    orange = np.array([0.9, 0.4, 0.2])
    k, r = separate(_patch(orange), real)[0, 0]
    assert k == pytest.approx(0.1) and r > 0.5
    laid = 1 - (k * real[0].absorption + r * real[1].absorption)
    # green as the picture has it, red light a little darker (red ink's weak absorption);
    # blue too light: two pens without yellow cannot make orange
    assert laid[1] == pytest.approx(orange[1]) and orange[0] - 0.1 < laid[0] < orange[0]


def test_pen_specs_and_their_errors(tmp_path):
    prof = load_profile("plotter")
    assert [p.name for p in resolve_pens("cmyk", prof)] == ["cyan", "magenta", "yellow", "black"]
    two = resolve_pens("black, #d62728", prof)
    assert [(p.name, p.color, p.width) for p in two] == [("black", "#000000", 4e-4), ("pen2", "#d62728", 4e-4)]
    for bad, said in (("cmky", "'cmky' is not a colour or palette"), ("red,,blue", "not a list of pens"),
                      ("white", "leaves no visible ink"), ("profile", "has no pens: list")):
        with pytest.raises(UsageError, match=said):
            resolve_pens(bad, prof)
    # a palette in the profile, checked when the profile loads
    data = yaml.safe_load((Path(prof.source)).read_text())
    data["pens"] = [{"name": "sepia", "color": "#704214", "width": 0.0008}, {"name": "ink", "color": "navy"}]
    good = tmp_path / "palette.yaml"
    good.write_text(yaml.safe_dump(data))
    pens = resolve_pens("profile", load_profile(good))
    assert [(p.name, p.color, p.width) for p in pens] == [("sepia", "#704214", 8e-4), ("ink", "#000080", 4e-4)]
    data["pens"][1]["color"] = "notacolour"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(ProfileError, match=r"pens\.1\.color.*not a colour"):
        load_profile(bad)


def test_a_backend_that_cannot_change_pens_is_refused_before_planning(colour_png, tmp_path):
    with pytest.raises(IncompatibleError, match="backend 'arm' cannot change pens.*Backends that can: .*gcode"):
        draw("baxter", image=colour_png, pens="cmyk", duration=2, out=tmp_path / "r")
    assert not (tmp_path / "r").exists()


# -- the joined run -------------------------------------------------------------------------
def test_a_cmyk_run_keeps_the_contract_and_the_checker_agrees(cmyk_run, check_run):
    run = Run.open(cmyk_run)
    s = json.loads((cmyk_run / "summary.json").read_text())
    pens = s["plan_info"]["pens"]
    assert [p["name"] for p in pens] == s["pens"]["drawn"] and len(pens) >= 3
    # contiguous sample ranges, in drawing order, covering the trajectory
    cols = read_csv(cmyk_run / "trajectory.csv")
    assert [p["first"] for p in pens] == [0] + [p["stop"] for p in pens[:-1]]
    assert pens[-1]["stop"] == len(cols["t"])
    for i, p in enumerate(pens):
        assert (cols["pen_index"][p["first"] : p["stop"]] == i).all()
        if i:  # the move to the next pen's start is travel
            assert cols["pen"][p["first"]] == 0
    assert np.all(np.diff(cols["t"]) > 0)
    # time ∝ the ink each pen lays; the shares add up
    assert sum(p["share"] for p in pens) == pytest.approx(1.0)
    # the independent checker recomputes ε of the whole path against target.png
    chk = check_run(cmyk_run)
    assert chk["metric_recomputed"] == pytest.approx(s["metric_final"], rel=1e-6)
    # the checker's ε is the whole path's time average, pen-up travel included, while the ink
    # model plans the ink: so a looser bound than a point pen's, still far from a uniform path
    assert chk["metric_recomputed"] < 0.3 * chk["metric_uniform"]
    assert run.trajectory().pen_down is not None
    # GCR lays less ink on top of other pens' than the naive split would
    assert s["pens"]["stacked_ink"]["gcr"] < s["pens"]["stacked_ink"]["naive"]


def _layers(svg: Path):
    """Top-level Inkscape layers: (label, stroke, stroke-width, number of paths, paths)."""
    doc = svgpathtools.Document(str(svg))
    out = []
    for g in doc.tree.getroot().iter(f"{SVG}g"):
        if g.get(f"{INK}groupmode") == "layer":
            paths = [svgpathtools.parse_path(p.get("d")) for p in g.iter(f"{SVG}path")]
            out.append((g.get(f"{INK}label"), g.get("stroke"), float(g.get("stroke-width")), paths))
    return out


def test_the_svg_has_one_coloured_layer_per_pen_and_vpype_reads_it(cmyk_run):
    s = json.loads((cmyk_run / "summary.json").read_text())
    pens = s["plan_info"]["pens"]
    layers = _layers(cmyk_run / "drawing.svg")
    assert [(lab, col) for lab, col, *_ in layers] == [(f"{i + 1} {p['name']}", p["color"]) for i, p in enumerate(pens)]
    assert all(w == pytest.approx(0.4) for _, _, w, _ in layers)
    for (_, _, _, paths), per in zip(layers, s["gcode"]["pens"]):
        assert len(paths) == per["strokes"]
        assert sum(p.length() for p in paths) == pytest.approx(per["path_mm"], rel=1e-3)
    doc = vp.read_multilayer_svg(str(cmyk_run / "drawing.svg"), quantization=0.1)
    assert sorted(doc.layers) == list(range(1, len(pens) + 1))
    mm = vp.convert_length("mm")
    assert np.allclose(np.array(doc.page_size) / mm, [210, 297])
    for lid, p in zip(sorted(doc.layers), pens):
        lc = doc.layers[lid]
        assert lc.property(vp.METADATA_FIELD_COLOR) == vp.Color(p["color"])
        assert lc.length() / mm == pytest.approx(s["gcode"]["pens"][lid - 1]["path_mm"], rel=1e-3)


def test_the_gcode_pauses_with_the_pen_up_before_each_new_pen(cmyk_run):
    s = json.loads((cmyk_run / "summary.json").read_text())
    lines = (cmyk_run / "drawing.gcode").read_text().splitlines()
    params = load_profile("plotter").backend.params
    pen_down = None
    pauses = []
    for i, raw in enumerate(lines):
        line = pygcode.Line(raw)  # every line parses
        if raw in params["pen_up"] or raw in params["pen_down"]:
            pen_down = raw in params["pen_down"]
        if any(isinstance(g, pygcode.GCodePauseProgram) for g in line.block.gcodes):
            assert pen_down is False, f"line {i}: a pause with the pen down"
            pauses.append(i)
    assert len(pauses) == s["pen_changes"] == len(s["pens"]["drawn"]) - 1
    # between two pauses: the strokes of one pen, announced in a comment
    for k, i in enumerate(pauses):
        assert lines[i - 1].startswith(f"; pen {k + 2} of {len(s['pens']['drawn'])}: {s['pens']['drawn'][k + 1]}")


def test_the_preview_shows_each_pen_in_its_colour(cmyk_run):
    s = json.loads((cmyk_run / "summary.json").read_text())
    img = cv2.imread(str(cmyk_run / "drawing_pens.png"))[..., ::-1].astype(int)
    grey_png = cv2.imread(str(cmyk_run / "drawing.png"), cv2.IMREAD_GRAYSCALE)
    assert img.shape[:2] == grey_png.shape
    for p in s["plan_info"]["pens"]:
        rgb = np.array([int(p["color"][i : i + 2], 16) for i in (1, 3, 5)])
        close = np.abs(img - rgb).max(axis=-1) < 40
        assert close.sum() > 100, f"no pixel shows {p['name']}'s ink"
    # ink where the grey drawing has ink, paper elsewhere
    inked = img.min(axis=-1) < 128
    assert np.mean(inked[grey_png > 250]) < 0.01


def test_exporting_a_pen_run_to_marlin_keeps_its_layers_and_pauses(cmyk_run, tmp_path, check_run):
    out = export(cmyk_run, "marlin_plotter", out=tmp_path / "m")
    s = json.loads((out / "summary.json").read_text())
    assert [p["name"] for p in s["gcode"]["pens"]] == json.loads((cmyk_run / "summary.json").read_text())["pens"]["drawn"]
    text = (out / "drawing.gcode").read_text()
    assert sum(any(isinstance(g, pygcode.GCodePauseProgram) for g in pygcode.Line(r).block.gcodes)
               for r in text.splitlines()) == s["pen_changes"]
    check_run(out)


def test_exporting_a_pen_run_to_an_arm_is_one_line_naming_the_pens(cmyk_run, tmp_path, run_cli):
    drawn = json.loads((cmyk_run / "summary.json").read_text())["pens"]["drawn"]
    code, _, err = run_cli("export", str(cmyk_run), "--robot", "baxter", "--out", str(tmp_path / "b"))
    assert code == 2 and err.count("\n") == 1, err
    assert f"drawn with {len(drawn)} pens ({', '.join(drawn)})" in err and "backend 'arm'" in err
    assert "Backends that can: " in err and "gcode" in err
    assert not (tmp_path / "b").exists()


def test_drawn_overlap_is_lower_with_gcr_than_naive(colour_png, tmp_path):
    got = {}
    for method in ("gcr", "naive"):
        res = draw("canvas", image=colour_png, pens="cmyk", separation=method, duration=6, coefficients=20,
                   out=tmp_path / method)
        got[method] = res.summary["pens"]["drawn_overlap"]
        assert res.summary["pens"]["separation"] == method
    assert got["gcr"] < got["naive"]


def test_the_cli_draws_pens_with_a_stroke_planner_and_names_its_flags(colour_png, tmp_path, run_cli, check_run):
    code, out, err = run_cli("draw", "--robot", "plotter", "--image", colour_png, "--pens", "cmyk", "--controller",
                             "classic", "--duration", 6, "-K", 16, "--out", tmp_path / "r", "-q")
    assert code == 0, err
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    inked = [p for p in s["gcode"]["pens"] if p["strokes"]]  # a pen with a sliver of time may draw nothing
    assert s["controller"] == "classic" and s["pen_changes"] == len(inked) - 1 >= 2
    assert s["pen_lifts"] > s["pen_changes"]  # the planner's own lifts, within each pen
    check_run(tmp_path / "r")
    code, out, err = run_cli("draw", "--image", colour_png, "--pens", "cmky", "--out", tmp_path / "bad")
    assert code == 2 and err.count("\n") == 1 and "--pens: 'cmky' is not a colour or palette" in err
    assert not (tmp_path / "bad").exists()


def test_hostile_pen_lists_and_a_blank_picture_are_one_line_errors(tmp_path):
    prof = load_profile("plotter")
    t0 = __import__("time").perf_counter()
    with pytest.raises(UsageError, match="more than 16 pens"):
        resolve_pens("red," * 1_000_000, prof)
    assert __import__("time").perf_counter() - t0 < 1.0  # refused before a million colours are parsed
    white = tmp_path / "white.png"
    cv2.imwrite(str(white), np.full((40, 40, 3), 255, np.uint8))
    with pytest.raises(UsageError, match=r"white\.png: the image is blank") as info:
        draw("plotter", image=white, pens="cmyk", duration=1, out=tmp_path / "r")
    assert "\n" not in str(info.value) and not (tmp_path / "r").exists()
