"""ergoframe.export: an existing run re-executed on another robot without planning again."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from ergoframe.basis import Basis
from ergoframe.draw import draw
from ergoframe.errors import InputError, ProfileError, UsageError
from ergoframe.export import export
from ergoframe.profile import load_profile
from ergoframe.run import CONTRACT, RunDir, read_csv, uniform_path
from ergoframe_plugins.backends.gcode import GcodeBackend

try:
    from test_gcode import SHIPPED, check_path, check_program, run_gcode, svg_strokes
except ImportError:  # tests/ imported as a package
    from tests.test_gcode import SHIPPED, check_path, check_program, run_gcode, svg_strokes


@pytest.fixture(scope="module")
def canvas_run(tmp_path_factory):
    """A small drawing on the ideal canvas (18 × 20 cm)."""
    out = tmp_path_factory.mktemp("runs") / "letter"
    # one continuous stroke (the point pen): the export is checked vertex by vertex as one polyline
    return draw("canvas", text="E", duration=6, dt=0.002, coefficients=12, ink=False, out=out).out


def _xy(run: Path) -> np.ndarray:
    tr = read_csv(run / "trajectory.csv")
    return np.column_stack([tr["x"], tr["y"]])


def _recomputed_metric(run: Path) -> float:
    """ε from the files alone (the run contract): trajectory.csv, target.png and summary.json."""
    s = json.loads((run / "summary.json").read_text())
    tr = read_csv(run / "trajectory.csv")
    density = 1.0 - cv2.imread(str(run / "target.png"), cv2.IMREAD_GRAYSCALE) / 255.0
    basis = Basis(s["coefficients"], (s["canvas"]["width"], s["canvas"]["height"]))
    xy = uniform_path(tr["t"], np.column_stack([tr["x"], tr["y"]]))
    return basis.metric(basis.c_k(xy), basis.phi_k(density))


@pytest.mark.parametrize("robot", sorted(SHIPPED))
def test_export_to_a_plotter_gives_valid_gcode_of_the_same_path(canvas_run, tmp_path, robot):
    out = export(canvas_run, robot, out=tmp_path / robot)
    assert out == (tmp_path / robot).absolute()
    for name in (*CONTRACT, "drawing.gcode", "drawing.svg"):
        assert (out / name).is_file(), name
    s = json.loads((out / "summary.json").read_text())
    orig = json.loads((canvas_run / "summary.json").read_text())
    assert s["robot"] == robot and s["backend"] == "gcode" and s["exported_from"] == str(canvas_run)
    assert s["controller"] == orig["controller"] and s["plan_seconds"] == orig["plan_seconds"]
    # scored against the original (the text read again), timed by the plotter's estimate
    assert s["scorecard"]["target"] == "text:E" and s["scorecard"]["robot_seconds"] == s["plot_seconds"]

    # The path is the run's, fitted onto this robot's canvas by a uniform scale.
    size = load_profile(robot).size
    k = min(size[0] / orig["canvas"]["width"], size[1] / orig["canvas"]["height"])
    assert s["export_scale"] == pytest.approx(k)
    np.testing.assert_allclose(_xy(out), _xy(canvas_run) * k + s["export_offset_m"], atol=1e-8)
    assert s["metric_final"] == pytest.approx(_recomputed_metric(out), rel=0.02)

    params = GcodeBackend(**load_profile(robot).backend.params).params
    prog = run_gcode((out / "drawing.gcode").read_text(), params)
    check_program(prog, params, SHIPPED[robot]["box"], s)
    A = np.asarray(s["canvas_to_machine"])
    check_path(prog, _xy(out) @ A[:2, :2].T + A[:2, 2], params.max_deviation)
    svg, _ = svg_strokes(out / "drawing.svg")
    assert len(svg) == 1 and len(svg[0]) == s["points_after"]


def test_export_to_the_same_canvas_keeps_path_and_metric(canvas_run, tmp_path):
    # marlin_plotter's canvas is the canvas profile's 18 × 20 cm: nothing is rescaled
    out = export(canvas_run, "marlin_plotter", out=tmp_path / "m")
    s = json.loads((out / "summary.json").read_text())
    orig = json.loads((canvas_run / "summary.json").read_text())
    assert s["export_scale"] == 1.0
    np.testing.assert_allclose(_xy(out), _xy(canvas_run), atol=1e-9)
    assert s["metric_final"] == pytest.approx(orig["metric_final"], rel=1e-6)
    assert np.array_equal(cv2.imread(str(out / "target.png")), cv2.imread(str(canvas_run / "target.png")))


def test_default_out_is_beside_the_run(canvas_run, tmp_path):
    run = tmp_path / "r"
    shutil.copytree(canvas_run, run)
    out = export(run, "plotter")
    assert out == tmp_path / "r-plotter" and (out / "drawing.gcode").is_file()


def test_pen_column_is_kept(canvas_run, tmp_path):
    run = tmp_path / "lifted"
    shutil.copytree(canvas_run, run)
    tr = read_csv(run / "trajectory.csv")
    n = len(tr["t"])
    pen = np.ones(n)
    pen[n // 3 : n // 3 + 10] = 0  # one lift in the middle
    tr = {k: tr[k] for k in ("t", "x", "y")}
    with RunDir(tmp_path / "scratch") as rd:
        rd.write_csv("trajectory.csv", {**tr, "pen": pen})
    shutil.copy(tmp_path / "scratch" / "trajectory.csv", run / "trajectory.csv")
    out = export(run, "plotter", out=tmp_path / "lifted-out")
    s = json.loads((out / "summary.json").read_text())
    assert s["strokes"] == 2 and s["pen_lifts"] == 1
    assert np.array_equal(read_csv(out / "trajectory.csv")["pen"], pen)
    params = GcodeBackend(**load_profile("plotter").backend.params).params
    prog = run_gcode((out / "drawing.gcode").read_text(), params)
    check_program(prog, params, SHIPPED["plotter"]["box"], s)
    assert len(prog.strokes()) == 2
    assert len(svg_strokes(out / "drawing.svg")[0]) == 2


# -- bad input: a clear one-line error, nothing written -------------------------------------
def _copy_without(canvas_run, tmp_path, name):
    run = tmp_path / "broken"
    shutil.copytree(canvas_run, run)
    (run / name).unlink()
    return run


@pytest.mark.parametrize("missing", ["trajectory.csv", "summary.json", "target.png"])
def test_incomplete_run_dir(canvas_run, tmp_path, missing):
    run = _copy_without(canvas_run, tmp_path, missing)
    with pytest.raises(InputError, match=rf"broken: no {missing}, so this is not a complete ergoframe run"):
        export(run, "plotter", out=tmp_path / "out")
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".out*"))


def _edit_summary(run: Path, change) -> None:
    s = json.loads((run / "summary.json").read_text())
    change(s)
    (run / "summary.json").write_text(json.dumps(s))


@pytest.mark.parametrize("edit, error, match", [
    (lambda run: (run / "trajectory.csv").write_text("t,x,y\n0,0.1,0.1\n"), InputError, r"1 sample\(s\)"),
    (lambda run: (run / "trajectory.csv").write_text("t,x\n0,0.1\n1,0.2\n"), InputError, r"missing column\(s\) y"),
    (lambda run: (run / "trajectory.csv").write_text("t,x,y\n0,0.1,0.1\n1,abc,0.1\n"), InputError,
     r"not a numeric CSV"),
    (lambda run: (run / "trajectory.csv").write_text("t,x,y\n0,0.1,0.1\n1,nan,0.1\n"), InputError,
     r"column x has non-finite"),
    (lambda run: (run / "trajectory.csv").write_text("t,x,y\n0,0.1,0.1\n1,0.9,0.1\n"), InputError,
     r"sample 1 \(0.9, 0.1\) m lies outside the run's 0.18 × 0.2 m canvas"),
    (lambda run: (run / "summary.json").write_text("{"), InputError, r"summary.json: not valid JSON"),
    (lambda run: _edit_summary(run, lambda s: s["canvas"].pop("height")), InputError,
     r"summary.json: missing field 'canvas.height'"),
    (lambda run: _edit_summary(run, lambda s: s.update(coefficients=500)), InputError,
     r"summary.json: field 'coefficients' must be a whole number between 1 and 200; got 500"),
    (lambda run: (run / "target.png").write_bytes(b"not a png"), InputError, r"target.png: not a readable image"),
])
def test_bad_run_files(canvas_run, tmp_path, edit, error, match):
    run = tmp_path / "broken"
    shutil.copytree(canvas_run, run)
    edit(run)
    with pytest.raises(error, match=match) as info:
        export(run, "plotter", out=tmp_path / "out")
    assert "\n" not in str(info.value)
    assert not (tmp_path / "out").exists()


def test_no_such_run_and_out_is_the_run(canvas_run, tmp_path):
    with pytest.raises(InputError, match=r"no such run directory"):
        export(tmp_path / "nope", "plotter")
    with pytest.raises(UsageError, match=r"^out .*: is the run being exported"):
        export(canvas_run, "plotter", out=canvas_run)


def test_bad_profile_names_the_file(canvas_run, tmp_path):
    data = yaml.safe_load(Path(load_profile("plotter").source).read_text())
    data["backend"]["params"]["margin"] = 200
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(data, allow_unicode=True))
    with pytest.raises(ProfileError, match=rf"{path}: 'backend.params.margin'.*no drawing area"):
        export(canvas_run, path, out=tmp_path / "out")
    assert not (tmp_path / "out").exists()
    with pytest.raises(UsageError, match=r"unknown robot 'plotterr'.*Did you mean 'plotter'"):
        export(canvas_run, "plotterr", out=tmp_path / "out")
