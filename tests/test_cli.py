"""`ergoframe draw` and `ergoframe list`: the run-directory contract and bad input."""
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CONTRACT = ["summary.json", "trajectory.csv", "target.png", "metric.csv", "drawing.png", "report.png"]


def _metric_at(run, t):
    m = np.loadtxt(run / "metric.csv", delimiter=",", skiprows=1)
    return float(np.interp(t, m[:, 0], m[:, 1]))


@pytest.fixture(scope="module")
def runs_N(tmp_path_factory):
    """The letter N, 60 s, CFEC on both integrators (the quality criteria of the foundation)."""
    from ergoframe.cli import main

    base = tmp_path_factory.mktemp("N")
    out = {}
    for dyn in ("single_integrator", "double_integrator"):
        assert main(["draw", "--text", "N", "--duration", "60", "--dynamics", dyn,
                     "--out", str(base / dyn), "--quiet"]) == 0
        out[dyn] = base / dyn
    return out


@pytest.mark.parametrize("dyn", ["single_integrator", "double_integrator"])
def test_run_directory_contract(runs_N, dyn, check_run):
    run = runs_N[dyn]
    assert sorted(p.name for p in run.iterdir()) == sorted(CONTRACT)
    s = json.loads((run / "summary.json").read_text())
    for key in ("robot", "controller", "dynamics", "duration", "dt", "coefficients", "canvas",
                "metric_final", "plan_seconds"):
        assert key in s
    assert s["controller"] == "cfec" and s["dynamics"] == dyn and s["duration"] == 60
    head = (run / "trajectory.csv").read_text().splitlines()[0]
    assert head.startswith("t,x,y")
    assert (run / "metric.csv").read_text().startswith("t,metric\n")
    tgt = cv2.imread(str(run / "target.png"), cv2.IMREAD_GRAYSCALE)
    assert tgt.shape[1] / tgt.shape[0] == pytest.approx(s["canvas"]["width"] / s["canvas"]["height"], rel=0.01)
    # recomputed from the files alone by the independent checker
    chk = check_run(run)
    assert chk["inside_canvas"]
    assert chk["metric_recomputed"] == pytest.approx(s["metric_final"], rel=0.03)
    assert chk["likeness_target"] > 0.95


@pytest.mark.parametrize("dyn", ["single_integrator", "double_integrator"])
def test_letter_N_converges(runs_N, dyn):
    run = runs_N[dyn]
    s = json.loads((run / "summary.json").read_text())
    assert s["metric_final"] < 0.05 * _metric_at(run, 1.0)
    assert s["metric_final"] < 0.01 * s["metric_uniform"]


def test_letter_N_drawing_is_an_N(runs_N):
    """The ink of drawing.png lies on the letter: dense on its strokes, sparse beside them."""
    from ergoframe.target import render_text

    run = runs_N["single_integrator"]
    ink = cv2.imread(str(run / "drawing.png"), cv2.IMREAD_GRAYSCALE) < 128
    H, W = ink.shape
    letter = cv2.resize(render_text("N", aspect=W / H, height_px=H), (W, H)) < 0.5
    inside = ink[letter].mean()
    # the notches of the N (between the diagonal and the uprights) must stay mostly white
    ring = cv2.dilate(letter.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    hull = cv2.dilate(letter.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=1).astype(bool)
    ys, xs = np.nonzero(letter)
    box = np.zeros_like(letter)
    box[ys.min():ys.max(), xs.min():xs.max()] = True
    notches = box & ~ring
    assert inside > 0.35  # lines at the pen's width: 60 s inks ~0.45 of the strokes (0.6 with the old, too wide lines)
    assert ink[notches].mean() < 0.5 * inside
    assert ink[~box & ~hull].mean() < 0.1


def test_default_draw_is_the_portrait(tmp_path, monkeypatch, run_cli, check_run):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli("draw")
    assert code == 0, err
    runs = list((tmp_path / "ergoframe-runs").iterdir())
    assert len(runs) == 1 and str(runs[0].name) in out
    s = json.loads((runs[0] / "summary.json").read_text())
    assert s["source"] == "sample:portrait" and s["robot"] == "canvas"
    assert 0.3 <= s["ink_coverage"] <= 0.8
    chk = check_run(runs[0])
    assert chk["metric_recomputed"] == pytest.approx(s["metric_final"], rel=0.03)
    assert chk["likeness_target"] > 0.95


def test_list_shows_every_kind_with_its_package(run_cli):
    code, out, _ = run_cli("list")
    assert code == 0
    for word in ("controllers:", "dynamics:", "backends:", "robots:", "cfec", "single_integrator",
                 "double_integrator", "damped_spring", "canvas"):
        assert word in out
    assert "cfec                 ergoframe" in out


# -- bad input ---------------------------------------------------------------------------------
def _bad_inputs(tmp_path):
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "corrupt.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 50)
    cv2.imwrite(str(tmp_path / "white.png"), np.full((40, 40), 255, np.uint8))
    (tmp_path / "a_file").write_text("in the way")
    canvas = (ROOT / "robots" / "canvas.yaml").read_text()
    (tmp_path / "wrongtype.yaml").write_text(canvas.replace("duration: 120", "duration: soon"))
    (tmp_path / "negative.yaml").write_text(canvas.replace("speed: 0.75}", "speed: -2}"))
    (tmp_path / "unknownkey.yaml").write_text(canvas + "colour: red\n")
    (tmp_path / "notyaml.yaml").write_text("name: [unclosed\n")
    (tmp_path / "stall.yaml").write_text(canvas + "controllers: {cfec: {pen_up_weight: 0}}\n")  # a blank drawing
    (tmp_path / "shortcap.yaml").write_text(canvas.replace("duration: 120", "duration: 120\n  max_duration: 60"))
    return [
        # (arguments, exit code, words the message must contain)
        (["--image", tmp_path / "missing.png"], 1, ["missing.png", "no such image file"]),
        (["--image", tmp_path / "corrupt.png"], 1, ["corrupt.png", "not a readable image"]),
        (["--image", tmp_path / "empty.png"], 1, ["empty.png", "0 bytes"]),
        (["--image", tmp_path / "white.png"], 1, ["white.png", "blank"]),
        (["--controller", "nope"], 2, ["unknown controller 'nope'", "cfec"]),
        (["--dynamics", "single_integrater"], 2, ["unknown dynamics", "Did you mean 'single_integrator'"]),
        (["--robot", "baxtr_unknown"], 2, ["unknown robot 'baxtr_unknown'", "canvas"]),
        (["--robot", tmp_path / "wrongtype.yaml"], 1, ["wrongtype.yaml", "'draw.duration'", "'soon'"]),
        (["--robot", tmp_path / "negative.yaml"], 1, ["'pen.speed'", "greater than or equal to 0.000001", "-2"]),
        (["--robot", tmp_path / "unknownkey.yaml"], 1, ["unknownkey.yaml", "'colour'", "not a known field"]),
        (["--robot", tmp_path / "notyaml.yaml"], 1, ["notyaml.yaml", "not valid YAML"]),
        (["--robot", tmp_path / "stall.yaml"], 1, ["pen_up_weight", "greater than 0", "0"]),
        (["--robot", tmp_path / "shortcap.yaml"], 1, ["shortcap.yaml", "max_duration (60 s)", "duration (120 s)"]),
        (["--robot", tmp_path / "nofile.yaml"], 1, ["nofile.yaml", "no such robot profile"]),
        (["--duration", "0"], 2, ["--duration", "> 0", "Got 0"]),
        (["--duration", "-5"], 2, ["--duration", "> 0"]),
        (["--duration", "abc"], 2, ["--duration must be a number", "'abc'"]),
        (["--coefficients", "0"], 2, ["--coefficients", "between 1 and 200", "Got 0"]),
        (["--coefficients", "100000"], 2, ["--coefficients", "between 1 and 200"]),
        (["--dt", "0"], 2, ["--dt", "between 1e-05 and 10"]),
        (["--sample", "portrat"], 2, ["no sample named 'portrat'", "Did you mean 'portrait'"]),
        (["--text", " "], 2, ["--text", "empty"]),
        (["--dynamics", "damped_spring"], 2, ["cannot drive dynamics 'damped_spring'", "Controllers that can"]),
        (["--out", tmp_path / "a_file" / "run"], 1, ["cannot write there"]),
    ]


def test_bad_input_gives_one_line_and_leaves_nothing(tmp_path, run_cli):
    for args, code, words in _bad_inputs(tmp_path):
        out_dir = tmp_path / "out"
        extra = [] if "--out" in args else ["--out", out_dir]
        extra += [] if "--duration" in args else ["--duration", "1"]
        got, out, err = run_cli("draw", *args, *extra, "--quiet")
        lines = err.strip().splitlines()
        assert got == code, (args, err)
        assert len(lines) == 1, (args, err)
        assert "Traceback" not in err
        for w in words:
            assert w in lines[0], (args, lines[0])
        assert not out_dir.exists(), args
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")], args


def test_console_script_reports_errors_without_traceback(tmp_path):
    exe = Path(sys.executable).with_name("ergoframe")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "ergoframe.cli"]
    r = subprocess.run([*cmd, "draw", "--image", str(tmp_path / "nope.png"), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 1
    assert r.stderr.strip() == f"ergoframe: error: {tmp_path / 'nope.png'}: no such image file"


def test_huge_image_is_downsampled_in_bounded_memory(tmp_path):
    big = tmp_path / "huge.png"
    img = np.full((15000, 20000), 255, np.uint8)
    cv2.rectangle(img, (5000, 4000), (15000, 11000), 0, -1)
    cv2.imwrite(str(big), img)
    del img
    code = textwrap.dedent(f"""
        import re, resource, sys
        from ergoframe.cli import main
        rc = main(["draw", "--image", {str(big)!r}, "--duration", "3", "--out", {str(tmp_path / 'run')!r}, "--quiet"])
        # VmHWM is this program's own peak; ru_maxrss would also count the forked parent's pages
        try:
            kib = int(re.search(r"VmHWM:[ \t]+([0-9]+)", open("/proc/self/status").read()).group(1))
        except OSError:
            kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print(rc, kib)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    rc, kib = map(int, r.stdout.split()[-2:])
    assert rc == 0
    assert kib < 1024 * 1024, kib  # under 1 GiB peak
    tgt = cv2.imread(str(tmp_path / "run" / "target.png"), cv2.IMREAD_GRAYSCALE)
    assert tgt.shape[1] <= 1024
    # the dark rectangle sits in the middle of the target
    h, w = tgt.shape
    assert tgt[h // 2, w // 2] < 50 and tgt[5, 5] > 200


def _recompute_metric(run: Path) -> float:
    """ε from trajectory.csv and target.png with the formulas of docs/design.md §2, written out here
    without ergoframe's basis module."""
    s = json.loads((run / "summary.json").read_text())
    Lx, Ly, K = s["canvas"]["width"], s["canvas"]["height"], s["coefficients"]
    tr = np.loadtxt(run / "trajectory.csv", delimiter=",", skiprows=1)
    x, y = tr[:, 1], tr[:, 2]
    d = 1.0 - cv2.imread(str(run / "target.png"), cv2.IMREAD_GRAYSCALE) / 255.0
    H, W = d.shape
    px = (np.arange(W) + 0.5) * Lx / W
    py = Ly - (np.arange(H) + 0.5) * Ly / H
    eps = 0.0
    for kx in range(K):
        for ky in range(K):
            hk = np.sqrt(Lx * Ly * (0.5 if kx else 1.0) * (0.5 if ky else 1.0))
            phik = np.sum(d * np.outer(np.cos(ky * np.pi * py / Ly), np.cos(kx * np.pi * px / Lx))) / d.sum() / hk
            ck = np.mean(np.cos(kx * np.pi * x / Lx) * np.cos(ky * np.pi * y / Ly)) / hk
            eps += (1 + kx * kx + ky * ky) ** -1.5 * (ck - phik) ** 2
    return eps


def test_metric_final_recomputes_from_the_files(runs_N):
    run = runs_N["double_integrator"]
    s = json.loads((run / "summary.json").read_text())
    assert _recompute_metric(run) == pytest.approx(s["metric_final"], rel=0.03)


def test_python_m_ergoframe_and_a_closed_pipe(tmp_path):
    """`python -m ergoframe` is the command; a reader that has gone (`| head`) gets no traceback,
    only a one-line exit status 1 (the output was cut short)."""
    import os
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "ergoframe", "list"], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.startswith("controllers:")
    read, write = os.pipe()
    os.close(read)  # the reader is gone before the first write
    try:
        r = subprocess.run([sys.executable, "-m", "ergoframe", "list"], stdout=write, stderr=subprocess.PIPE,
                           text=True, cwd=tmp_path)
    finally:
        os.close(write)
    assert r.returncode == 1 and "Traceback" not in r.stderr and "Exception" not in r.stderr, r.stderr
