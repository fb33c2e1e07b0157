"""`vpype ergoframe`: the plug-in run by the real vpype command line (a subprocess, as a
user types it), its output read back with vpype's SVG reader and pygcode."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pygcode  # test-only (GPL)
import pytest
import vpype as vp

from ergoframe.run import read_csv

MM = vp.convert_length("mm")


def vpype(*args, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vpype_cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def _path_mm(run: Path, pens) -> list[float]:
    """Pen-down length of each pen's samples in trajectory.csv, on the paper (mm)."""
    s = json.loads((run / "summary.json").read_text())
    cols = read_csv(run / "trajectory.csv")
    scale = s["gcode"]["canvas_scale"] if "gcode" in s else 1.0
    xy = np.column_stack([cols["x"], cols["y"]]) * 1000 * scale
    down = cols["pen"] > 0.5
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1) * (down[1:] & down[:-1])
    return [float(seg[p["first"] : p["stop"] - 1].sum()) for p in pens]


@pytest.fixture(scope="module")
def colour_png(tmp_path_factory) -> Path:
    from skimage import data

    path = tmp_path_factory.mktemp("img") / "chelsea.png"
    cv2.imwrite(str(path), data.chelsea()[..., ::-1])
    return path


@pytest.fixture(scope="module")
def pipeline(colour_png, tmp_path_factory):
    """vpype ergoframe --pens cmyk … linesimplify layout a4 write out.svg, keeping the run."""
    work = tmp_path_factory.mktemp("vp")
    res = vpype("ergoframe", "--pens", "cmyk", "-d", 10, "-K", 24, "--run-dir", "run", colour_png,
                "linesimplify", "-t", "0.05mm", "layout", "a4", "write", "out.svg", cwd=work)
    assert res.returncode == 0, res.stderr
    return work


def test_vpype_ergoframe_makes_layers_of_pens_on_the_profiles_page(pipeline, check_run):
    run = pipeline / "run"
    s = json.loads((run / "summary.json").read_text())
    pens = s["plan_info"]["pens"]
    doc = vp.read_multilayer_svg(str(pipeline / "out.svg"), quantization=0.05)
    assert np.allclose(np.array(doc.page_size) / MM, [210, 297], atol=1e-6)  # layout a4
    assert sorted(doc.layers) == list(range(1, len(pens) + 1))
    for lid, p, want in zip(sorted(doc.layers), pens, _path_mm(run, pens)):
        lc = doc.layers[lid]
        assert lc.property(vp.METADATA_FIELD_NAME) == p["name"]
        assert lc.property(vp.METADATA_FIELD_COLOR) == vp.Color(p["color"])
        assert lc.property(vp.METADATA_FIELD_PEN_WIDTH) / MM == pytest.approx(p["width"] * 1000, rel=1e-3)
        # the executed path, simplified within 0.05 mm: a hair shorter, never longer
        assert 0.99 * want <= lc.length() / MM <= want * (1 + 1e-6)
    # layout a4 centres the drawing; the profile's own sheet is A4 too, so it stays put
    (x0, y0, x1, y1) = doc.bounds()
    assert 10 * MM - 1 <= x0 and x1 <= 200 * MM + 1 and 10 * MM - 1 <= y0 and y1 <= 287 * MM + 1
    check_run(run)


def test_vpype_gwrite_of_an_ergoframe_drawing_pauses_between_layers(colour_png, tmp_path):
    cfg = tmp_path / "plotter.toml"
    cfg.write_text('[gwrite.pens]\ndocument_start = "G21\\nG90\\n"\nsegment_first = "G0 X{x:.3f} Y{y:.3f}\\nM3 S90\\n"\n'
                   'segment = "G1 X{x:.3f} Y{y:.3f}\\n"\nline_end = "M5\\n"\nlayer_join = "M0\\n"\n'
                   'unit = "mm"\ninvert_y = true\n')
    # --detail 0: in 4 s the sharpened picture's red is not worth a stroke, and the test needs two pens
    res = vpype("-c", cfg, "ergoframe", "--pens", "black,red", "-d", 4, "-K", 16, "--detail", 0, "--run-dir", "run",
                colour_png,
                "linesort", "gwrite", "-p", "pens", "out.gcode", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    machine = pygcode.Machine()
    pauses, moves, down = 0, 0, False
    for raw in (tmp_path / "out.gcode").read_text().splitlines():
        line = pygcode.Line(raw)
        pauses += any(isinstance(g, pygcode.GCodePauseProgram) for g in line.block.gcodes)
        down = {"M3 S90": True, "M5": False}.get(raw, down)
        machine.process_block(line.block)
        moves += raw.startswith("G1")
        if raw.startswith("G1"):  # every drawing move on the sheet
            assert 0 <= machine.pos.X <= 210 and 0 <= machine.pos.Y <= 297
            assert down
    assert pauses == len(s["pens"]["drawn"]) - 1 == 1
    assert moves > 100


def test_one_pen_and_the_canvas_profile(colour_png, tmp_path):
    res = vpype("ergoframe", "-r", "canvas", "-d", 3, "-K", 12, "--run-dir", "run", colour_png, "write", "o.svg",
                cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    doc = vp.read_multilayer_svg(str(tmp_path / "o.svg"), quantization=0.05)
    # no plotter sheet: the page is the canvas, 1:1
    assert np.allclose(np.array(doc.page_size) / MM, [s["canvas"]["width"] * 1000, s["canvas"]["height"] * 1000])
    assert list(doc.layers) == [1]
    assert doc.layers[1].length() / MM == pytest.approx(s["path_length_m"] * 1000, rel=1e-6)


@pytest.mark.parametrize("args, said", [
    (["--robot", "nosuch"], "Error: ergoframe: unknown robot 'nosuch'"),
    (["--pens", "cyan,notacolour"], "Error: ergoframe: --pens: 'notacolour' is not a colour"),
    (["--robot", "baxter", "--pens", "cmyk"], "Error: ergoframe: backend 'arm' cannot change pens"),
    (["--duration", "-1"], "Error: Invalid value for '-d' / '--duration'"),
])
def test_bad_input_is_one_line_from_vpype(colour_png, tmp_path, args, said):
    res = vpype("ergoframe", *args, colour_png, "write", "x.svg", cwd=tmp_path)
    assert res.returncode != 0
    assert "Traceback" not in res.stderr
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("Error:")]
    assert len(errors) == 1 and errors[0].startswith(said), res.stderr
    assert not (tmp_path / "x.svg").exists()
