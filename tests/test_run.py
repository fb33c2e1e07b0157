"""ergoframe.run: the run directory's models, its shipped schema, the writer and the reader;
errors in Python parameters on the library side and in flags on the CLI side."""
from __future__ import annotations

import inspect
import json
import re
import shutil
import sys
from pathlib import Path

import pytest

from ergoframe.draw import draw
from ergoframe.errors import ErgoframeError, InputError, OutputError, UsageError
from ergoframe.run import CONTRACT, SCHEMA_PATH, SCHEMA_VERSION, Run, RunDir, Settings, Summary, summary_schema

# Every key summary.json had before it had a schema: other tools read them, so they stay.
KEYS_BEFORE = ("robot", "profile", "backend", "controller", "dynamics", "source", "duration", "dt",
               "coefficients", "canvas", "pen_width", "seed", "metric_final", "metric_uniform", "likeness",
               "path_length_m", "ink_coverage", "ink_fraction", "plan_seconds", "samples", "controller_params",
               "dynamics_params", "plan_info", "ergoframe_version", "python")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return draw("canvas", text="N", duration=2, coefficients=10, out=tmp_path_factory.mktemp("r") / "run").out


@pytest.fixture
def broken(run_dir, tmp_path):
    """A copy of the run whose summary.json a test edits."""
    run = tmp_path / "broken"
    shutil.copytree(run_dir, run)

    def edit(change):
        s = json.loads((run / "summary.json").read_text())
        change(s)
        (run / "summary.json").write_text(json.dumps(s))
        return run

    return edit


# -- the schema --------------------------------------------------------------------------------
def test_shipped_schema_is_the_generated_one():
    shipped = json.loads(SCHEMA_PATH.read_text())
    assert shipped == summary_schema(), \
        "ergoframe/summary.schema.json is stale: python -c 'from ergoframe.run import write_schema; write_schema()'"


def test_shipped_schema_is_package_data():
    import tomllib

    data = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    assert SCHEMA_PATH.name in data["tool"]["setuptools"]["package-data"]["ergoframe"]


def test_a_real_run_validates_against_the_shipped_schema(run_dir):
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(SCHEMA_PATH.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    summary = json.loads((run_dir / "summary.json").read_text())
    jsonschema.validate(summary, schema, cls=jsonschema.Draft202012Validator)
    bad = {**summary, "coefficients": 0}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema, cls=jsonschema.Draft202012Validator)


def test_every_key_states_its_unit():
    schema = summary_schema()
    props = dict(schema["properties"])
    props.update({f"canvas.{k}": v for k, v in schema["$defs"]["CanvasSize"]["properties"].items()})
    props.update({f"scorecard.{k}": v for k, v in schema["$defs"]["Scorecard"]["properties"].items()})
    for key, prop in props.items():
        assert re.search(r" \[[^\]]+\]$", prop.get("description", "")), f"{key}: no unit in {prop!r}"
    assert "Unit-suffix rule" in schema["description"]


def test_summary_keeps_every_key_and_gains_schema_version(run_dir):
    s = json.loads((run_dir / "summary.json").read_text())
    assert set(KEYS_BEFORE) <= set(s)
    assert s["schema_version"] == SCHEMA_VERSION
    assert set(KEYS_BEFORE) | {"schema_version"} <= set(summary_schema()["required"])


def test_summary_carries_the_scorecard_against_the_original(run_dir):
    from ergoframe.score import read_run, scorecard
    from ergoframe.target import render_text

    card = json.loads((run_dir / "summary.json").read_text())["scorecard"]
    assert card["target"] == "text:N" and card["coefficients"] == 10 and card["robot_seconds"] == pytest.approx(2.0)
    # the same numbers as scoring the run directory afterwards against the image the user gave
    again = scorecard(read_run(run_dir), render_text("N", aspect=0.18 / 0.2), coefficients=10)
    for key in ("metric", "ssim_64", "structure_256", "pen_down_length_m", "ink_fraction"):
        assert card[key] == pytest.approx(again[key], rel=1e-3, abs=1e-6), key
    # the ink model lifts the pen (issue 13): strokes, one lift between each two
    card = Run.open(run_dir).summary.scorecard
    assert card.strokes >= 1 and card.pen_lifts == card.strokes - 1


def test_backend_keys_are_kept(tmp_path):
    res = draw("plotter", text="N", duration=2, coefficients=10, out=tmp_path / "g")
    run = Run.open(res.out)
    assert run.summary.model_extra["gcode"]["dialect"] == "grbl"
    assert res.summary["strokes"] == run.summary.model_extra["strokes"]


# -- the reader --------------------------------------------------------------------------------
def test_open_reads_the_run_through_the_model(run_dir):
    run = Run.open(run_dir)
    assert isinstance(run.summary, Summary)
    assert run.summary.controller == "cfec" and run.size == (0.18, 0.2)
    assert run.settings == Settings(controller="cfec", dynamics=run.summary.dynamics, duration=2.0,
                                    dt=run.summary.dt, coefficients=10, seed=0, ink=True, feedback="computed", detail=2.0,
                                    controller_params=run.summary.controller_params)
    tr = run.trajectory()
    # the ink model's pen lifts: trajectory.csv carries the pen column
    assert tr.xy.shape == (run.summary.samples, 2) and tr.pen_down is not None and len(tr.pen_down) == len(tr.t)
    t, eps = run.metric()
    assert eps[-1] == pytest.approx(run.summary.metric_final, rel=1e-6)
    assert run.density().shape[1] == 512


def test_a_run_written_before_the_schema_opens(broken):
    run = Run.open(broken(lambda s: s.pop("schema_version")))
    assert run.summary.schema_version == 0


@pytest.mark.parametrize("change, field", [
    (lambda s: s.update(coefficients=500), "'coefficients' must be a whole number between 1 and 200; got 500"),
    (lambda s: s.update(coefficients=0), "'coefficients' must be a whole number between 1 and 200"),
    (lambda s: s.update(coefficients=20.5), "'coefficients' must be a whole number between 1 and 200; got 20.5"),
    (lambda s: s.update(dynamics_params=[1, 2]), "field 'dynamics_params' Input should be a valid dictionary"),
    (lambda s: s.update(seed="abc"), "field 'seed' must be a whole number between 0 and"),
    (lambda s: s.update(seed=True), "field 'seed' must be a whole number"),
    (lambda s: s.update(duration="60"), "field 'duration' must be a number of seconds > 0 and ≤ 86400; got '60'"),
    (lambda s: s.update(duration=-1), "field 'duration' must be a number of seconds > 0 and ≤ 86400; got -1"),
    (lambda s: s.update(dt=5.0), "dt (5 s) must not exceed duration (2 s)"),
    (lambda s: s.update(dt=1e-9), "field 'dt' must be a number of seconds between 1e-05 and 10"),
    (lambda s: s.update(dt=1e-5, duration=86_400), "at most 5,000,000 are allowed"),
    (lambda s: s["canvas"].update(width=-1), "field 'canvas.width' must be a number of metres between 1e-06 and 1000"),
    (lambda s: s.update(canvas=[1, 2]), "field 'canvas' Input should be a valid dictionary"),
    (lambda s: s.pop("metric_final"), "missing field 'metric_final'"),
    (lambda s: s.update(schema_version=SCHEMA_VERSION + 1), "is newer than this ergoframe reads"),
    (lambda s: s.update(robot=7), "field 'robot' Input should be a valid string"),
])
def test_open_rejects_a_bad_summary_with_one_line(broken, change, field):
    run = broken(change)
    with pytest.raises(InputError) as info:
        Run.open(run)
    msg = str(info.value)
    assert msg.startswith(f"{run / 'summary.json'}: ") and field in msg and "\n" not in msg, msg


@pytest.mark.parametrize("text, words", [
    ('{"metric_final": NaN}', "not valid JSON (NaN is not a JSON number"),
    ('{"duration": Infinity}', "not valid JSON (Infinity is not a JSON number"),
    ('{"plan_info": {"x": [1, 1e400]}}', "field 'plan_info.x.1' is not a finite number"),
    ('[1, 2]', "must be a JSON object"),
    ('{', "not valid JSON"),
])
def test_open_rejects_non_finite_and_non_json(run_dir, tmp_path, text, words):
    run = tmp_path / "r"
    shutil.copytree(run_dir, run)
    (run / "summary.json").write_text(text)
    with pytest.raises(InputError, match=re.escape(words)):
        Run.open(run)


def test_open_rejects_an_oversized_summary(run_dir, tmp_path):
    run = tmp_path / "r"
    shutil.copytree(run_dir, run)
    with open(run / "summary.json", "a") as f:
        f.write(" " * (17 * 2**20))
    with pytest.raises(InputError, match=r"summary.json: 17,8\d\d,\d\d\d bytes; a summary.json is at most"):
        Run.open(run)


@pytest.mark.parametrize("name", CONTRACT)
def test_open_names_a_missing_file(run_dir, tmp_path, name):
    run = tmp_path / "r"
    shutil.copytree(run_dir, run)
    (run / name).unlink()
    with pytest.raises(InputError, match=rf"r: no {re.escape(name)}, so this is not a complete ergoframe run"):
        Run.open(run)
    with pytest.raises(InputError, match="no such run directory"):
        Run.open(tmp_path / "nothing")


# -- errors: parameters in the library, flags on the command line ----------------------------
@pytest.mark.parametrize("kwargs, python, flags", [
    (dict(duration=-1), "duration must be a number of seconds > 0 and ≤ 86400. Got -1 instead.",
     ["--duration", "-1"]),
    (dict(duration=float("inf")), "duration must be a number of seconds > 0 and ≤ 86400. Got inf instead.",
     ["--duration", "inf"]),
    (dict(dt=0), "dt must be a number of seconds between 1e-05 and 10. Got 0 instead.", ["--dt", "0"]),
    (dict(dt=2, duration=1), "dt (2 s) must not exceed duration (1 s)", ["--dt", "2", "--duration", "1"]),
    (dict(coefficients=0), "coefficients must be a whole number between 1 and 200. Got 0 instead.",
     ["--coefficients", "0"]),
    (dict(seed=-1), "seed must be a whole number between 0 and", ["--seed", "-1"]),
    (dict(text=" "), "text is empty; give at least one character", ["--text", " "]),
    (dict(sample="portrat"), "sample: no sample named 'portrat'", ["--sample", "portrat"]),
])
def test_errors_name_the_python_parameter_and_the_cli_the_flag(tmp_path, run_cli, kwargs, python, flags):
    from ergoframe.cli import FLAGS

    with pytest.raises(UsageError) as info:
        draw("canvas", out=tmp_path / "o", **{"duration": 1, **kwargs})
    msg = str(info.value)
    assert msg.startswith(python) and "--" not in msg, msg
    argv = ["draw", *flags] + ([] if "--duration" in flags else ["--duration", "1"])
    code, _, err = run_cli(*argv, "--out", tmp_path / "o")
    assert code == 2 and err == f"ergoframe: error: {info.value.render(FLAGS)}\n", err
    for name in info.value.params:
        assert f"--{name}" in err
    assert not (tmp_path / "o").exists()


def test_two_sources_and_a_bad_out_in_both_terms(tmp_path, run_cli):
    with pytest.raises(UsageError, match=r"^choose one source, not image and text$"):
        draw("canvas", image="x.png", text="N")
    (tmp_path / "file").write_text("mine")
    with pytest.raises(OutputError, match=rf"^out {re.escape(str(tmp_path / 'file'))}: exists and is not"):
        draw("canvas", text="N", duration=1, out=tmp_path / "file")
    code, _, err = run_cli("draw", "--text", "N", "--duration", "1", "--out", tmp_path / "file")
    assert code == 1 and err.startswith(f"ergoframe: error: --out {tmp_path / 'file'}: exists and is not"), err


def test_reproduce_duration_in_both_terms(tmp_path, run_cli):
    from ergoframe.reproduce import reproduce

    with pytest.raises(UsageError, match=r"^duration must be a number of seconds > 0. Got 0 instead.$"):
        reproduce(tmp_path / "r", duration=0)
    code, _, err = run_cli("reproduce", "--duration", "0", "--out", tmp_path / "r")
    assert code == 2 and "error: --duration must be a number of seconds > 0" in err, err


def test_every_flag_in_the_table_exists_and_every_draw_parameter_has_one():
    from ergoframe.cli import FLAGS, build_parser

    ap = build_parser()
    subs = next(a for a in ap._actions if a.dest == "command").choices
    options = {o for p in subs.values() for a in p._actions for o in a.option_strings}
    assert {f for f in FLAGS.values() if f.startswith("--")} <= options
    params = set(inspect.signature(draw).parameters) - {"progress"}
    assert params <= set(FLAGS), params - set(FLAGS)


def test_render_and_params():
    from ergoframe.errors import param

    exc = UsageError(f"{param('dt')} must not exceed {param('duration')}; the dt of the plan")
    assert str(exc) == "dt must not exceed duration; the dt of the plan"
    assert exc.render({"dt": "--dt", "duration": "--duration"}) == "--dt must not exceed --duration; the dt of the plan"
    assert exc.params == ("dt", "duration")
    assert isinstance(exc, ErgoframeError) and str(ErgoframeError("plain")) == "plain"


# -- backend flags -----------------------------------------------------------------------------
def test_a_backend_declares_its_flags(run_cli, monkeypatch):
    import ergoframe.draw
    from ergoframe_plugins.backends.arm_sim import ArmSimBackend

    assert set(ArmSimBackend.cli_params) <= set(ArmSimBackend.Params.model_fields)
    code, out, _ = run_cli("draw", "--robot", "baxter_sim", "--help")
    assert code == 0 and "--gui" in out and "--frames N" in out and "arm_sim:" in out
    code, out, _ = run_cli("draw", "--help")
    assert code == 0 and "--gui" not in out and "--frames" not in out

    seen = {}

    def fake_draw(robot, **kw):
        seen.update(robot=robot, **kw)
        raise UsageError("stop here")

    monkeypatch.setattr(sys.modules["ergoframe.draw"], "draw", fake_draw)  # the module, not the function
    code, _, err = run_cli("draw", "--robot", "baxter_sim", "--gui", "--frames", "5", "--backend-param",
                           "gravity=false")
    assert code == 2 and "stop here" in err
    assert seen["backend_params"] == {"gravity": False, "gui": True, "frames": 5}
    code, _, err = run_cli("draw", "--robot", "baxter_sim", "--frames", "many")
    assert code == 2 and "--frames must be a whole number" in err

    # the canvas backend declares none: --gui is not an option there, --backend-param still is
    code, _, err = run_cli("draw", "--gui")
    assert code == 2 and "unrecognized arguments: --gui" in err and len(err.strip().splitlines()) == 1



# -- the run directory never eats a user's files (issue 17) -----------------------------------
def test_out_never_replaces_a_directory_with_other_files(run_dir, tmp_path, run_cli):
    mine = tmp_path / "mine"
    shutil.copytree(run_dir, mine)
    (mine / "notes.txt").write_text("my notes")
    for extra in ([], ["--overwrite"]):
        code, _, err = run_cli("draw", "--text", "N", "--duration", "1", "--out", mine, "--quiet", *extra)
        assert code == 1 and len(err.strip().splitlines()) == 1, err
        assert f"--out {mine}: holds 'notes.txt', which is not a file of the run there" in err
    assert (mine / "notes.txt").read_text() == "my notes"
    assert json.loads((mine / "summary.json").read_text()) == json.loads((run_dir / "summary.json").read_text())
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_an_earlier_run_is_replaced_only_with_overwrite(tmp_path, run_cli):
    out = tmp_path / "run"
    first = draw("canvas", text="N", duration=1, coefficients=5, out=out).summary
    assert first["files"] == sorted(CONTRACT)
    with pytest.raises(OutputError, match=r"holds an earlier run; choose a new path, or set overwrite to replace"):
        draw("canvas", text="N", duration=2, coefficients=5, out=out)
    code, _, err = run_cli("draw", "--text", "N", "--duration", "2", "--out", out)
    assert code == 1 and "or set --overwrite to replace it" in err, err
    assert json.loads((out / "summary.json").read_text())["duration"] == 1
    again = draw("canvas", text="N", duration=2, coefficients=5, out=out, overwrite=True)
    assert again.out == out and json.loads((out / "summary.json").read_text())["duration"] == 2
    # a backend's own files are the run's too: a plotter run is replaceable as a whole
    g = tmp_path / "g"
    draw("plotter", text="N", duration=1, coefficients=5, out=g)
    assert {"drawing.gcode", "drawing.svg"} <= set(json.loads((g / "summary.json").read_text())["files"])
    draw("plotter", text="N", duration=1, coefficients=5, out=g, overwrite=True)
    # an empty directory the user made is simply used
    (tmp_path / "empty").mkdir()
    assert draw("canvas", text="N", duration=1, coefficients=5, out=tmp_path / "empty").out == tmp_path / "empty"


def test_default_run_names_are_unique(tmp_path, monkeypatch):
    import ergoframe.draw

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys.modules["ergoframe.draw"].time, "strftime", lambda fmt: "20250101-120000")  # the same second
    a = draw("canvas", text="N", duration=1, coefficients=5)
    b = draw("canvas", text="N", duration=1, coefficients=5)
    assert a.out != b.out and b.out.name == f"{a.out.name}-2"
    assert sorted(p.name for p in (tmp_path / "ergoframe-runs").iterdir()) == [a.out.name, b.out.name]
    assert (a.out / "summary.json").is_file() and (b.out / "summary.json").is_file()


def test_reproduce_out_that_is_a_file_is_one_line(tmp_path, run_cli):
    (tmp_path / "f").write_text("mine")
    code, _, err = run_cli("reproduce", "--out", tmp_path / "f", "--quiet")
    assert code == 1 and err == f"ergoframe: error: --out {tmp_path / 'f'}: exists and is not a directory\n"
    assert (tmp_path / "f").read_text() == "mine"


@pytest.mark.parametrize("where", ["csv", "figure"])
def test_a_full_disk_is_one_line_and_leaves_nothing(tmp_path, run_cli, monkeypatch, where):
    import errno

    import ergoframe.render

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    if where == "csv":
        monkeypatch.setattr(Path, "write_bytes", full)
    else:
        monkeypatch.setattr(ergoframe.render, "report", full)
    out = tmp_path / "run"
    with pytest.raises(OutputError, match=rf"^out {re.escape(str(out))}: cannot write \S+ \(No space left on device\)$"):
        draw("canvas", text="N", duration=1, coefficients=5, out=out)
    code, _, err = run_cli("draw", "--text", "N", "--duration", "1", "-K", "5", "--out", out)
    assert code == 1 and err.startswith(f"ergoframe: error: --out {out}: cannot write") and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []
