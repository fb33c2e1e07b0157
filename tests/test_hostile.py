"""Hostile input: what a careless or malicious user did to ergoframe (issue 17), as tests.

Nothing lost, nothing hangs, no traceback: every case ends with an exit code, one line on
stderr that names the problem, and nothing half-written left behind. A case that could eat
memory, spin or block runs the real CLI in a subprocess with a memory limit (RLIMIT_AS) and a
timeout; the rest run the CLI in-process. Numbered as in the issue.
"""
from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
MEMORY = 2 << 30  # bytes of address space a risky case may use
FAST = ("--duration", "1", "-K", "5")  # a drawing that plans in well under a second


# -- helpers ------------------------------------------------------------------------------
def _limits(fsize: int | None = None):
    def apply():
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))
        if fsize is not None:  # a full disk, as the kernel reports a quota: EFBIG on write
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
    return apply


def _command(*args) -> list[str]:
    return [sys.executable, "-m", "ergoframe", *map(str, args)]


def cli(*args, cwd: Path, timeout: float = 30, fsize: int | None = None) -> tuple[int, str, str]:
    """The real CLI in a subprocess, bounded in memory and time."""
    try:
        p = subprocess.run(_command(*args), cwd=cwd, capture_output=True, text=True, timeout=timeout,
                           preexec_fn=_limits(fsize))
    except subprocess.TimeoutExpired:
        pytest.fail(f"'ergoframe {' '.join(map(str, args))[:200]}' ran for more than {timeout} s")
    return p.returncode, p.stdout, p.stderr


def started(*args, cwd: Path) -> subprocess.Popen:
    """The CLI started as from a terminal: a hangup at its default (a suite run under nohup
    would hand it on ignored, and ergoframe rightly keeps ignoring it then)."""
    limits = _limits()

    def apply():
        limits()
        signal.signal(signal.SIGHUP, signal.SIG_DFL)
    return subprocess.Popen(_command(*args), cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=apply)


def one_line(err: str, *words: str) -> str:
    """The one error line (deprecation warnings aside), with every word in it."""
    assert "Traceback" not in err, err[-3000:]
    lines = [ln for ln in err.splitlines() if not ln.startswith("ergoframe: warning:")]
    assert len(lines) == 1, err[-3000:]
    line = lines[0]
    assert line.startswith("ergoframe: ") and len(line) < 500, line[:1000]
    for w in words:
        assert w in line, line
    return line


def leftovers(where: Path) -> list[str]:
    """Anything half-written: temporary run directories, temporary files, writer locks."""
    return [str(p) for p in where.rglob("*")
            if p.name.endswith((".partial", ".old", ".tmp", ".lock")) or ".tmp." in p.name]


def profile(tmp_path: Path, name: str = "hostile.yaml", base: str | None = None, **sections) -> Path:
    """A small canvas profile (or an installed one, ``base``) with ``sections`` merged in."""
    if base is None:
        data = {"name": "hostile", "backend": {"name": "canvas"}, "canvas": {"width": 0.2, "height": 0.2},
                "pen": {"width": 0.001}, "draw": {"duration": 1, "dt": 0.01, "coefficients": 5}}
    else:
        data = yaml.safe_load((ROOT / "robots" / f"{base}.yaml").read_text())
    for path, value in sections.items():
        node = data
        *head, last = path.split("__")
        for part in head:
            node = node.setdefault(part, {})
        node[last] = value
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def png_header(path: Path, width: int, height: int) -> Path:
    """A PNG whose header says width × height (grey, 8 bit), with one row of pixel data: what
    a reader sees first of a huge image, without writing gigabytes."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * (width + 1)))
                     + chunk(b"IEND", b""))
    return path


def alias_bomb(depth: int) -> str:
    """A YAML flow value of a few hundred bytes that expands to 9^depth strings."""
    levels = ['&a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, depth):
        levels.append(f"&a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]")
    return "[" + ", ".join(levels) + "]"


@pytest.fixture(scope="module")
def a_run(tmp_path_factory) -> Path:
    """A finished canvas run to export (and tamper with copies of)."""
    from ergoframe.cli import main

    out = tmp_path_factory.mktemp("hostile") / "run"
    assert main(["draw", "--text", "N", *FAST, "--out", str(out), "--quiet"]) == 0
    # Exported once, so compiled kernels are cached before a case limits what may be written.
    assert main(["export", str(out), "--robot", "plotter", "--out", str(out.with_name("exported")), "--quiet"]) == 0
    return out


def tampered(a_run: Path, tmp_path: Path, **changes) -> Path:
    run = tmp_path / "tampered"
    shutil.copytree(a_run, run)
    summary = json.loads((run / "summary.json").read_text())
    summary.update(changes)
    (run / "summary.json").write_text(json.dumps(summary))
    return run


# -- 1. --out never deletes what the user made ------------------------------------------------
@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
@pytest.mark.parametrize("where", ["proj", "."])
def test_out_never_replaces_a_directory_holding_user_files(tmp_path, run_cli, monkeypatch, where, overwrite):
    proj = tmp_path / "proj"
    (proj / "src").mkdir(parents=True)
    (proj / "summary.json").write_text("{}")
    (proj / "src" / "main.c").write_text("code")
    mode = proj.stat().st_mode
    monkeypatch.chdir(proj if where == "." else tmp_path)
    code, _, err = run_cli("draw", "--text", "N", *FAST, "--out", where, *overwrite)
    assert code == 1
    one_line(err, "--out")
    assert (proj / "src" / "main.c").read_text() == "code" and proj.stat().st_mode == mode
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_an_earlier_run_the_user_added_a_file_to_is_kept(a_run, tmp_path, run_cli, overwrite):
    run = tampered(a_run, tmp_path)
    (run / "notes.txt").write_text("mine")
    code, _, err = run_cli("draw", "--text", "N", *FAST, "--out", run, *overwrite)
    assert code == 1
    one_line(err, "--out", "notes.txt")
    assert (run / "notes.txt").read_text() == "mine" and (run / "summary.json").is_file()


def test_overwrite_keeps_a_users_sibling_and_the_umask(tmp_path, run_cli):
    (tmp_path / ".run.old").mkdir()
    (tmp_path / ".run.old" / "mine.txt").write_text("mine")
    old = os.umask(0o027)
    try:
        assert run_cli("draw", "--text", "N", *FAST, "--out", tmp_path / "run")[0] == 0
        assert run_cli("draw", "--text", "N", *FAST, "--out", tmp_path / "run", "--overwrite")[0] == 0
    finally:
        os.umask(old)
    assert (tmp_path / ".run.old" / "mine.txt").read_text() == "mine"
    assert (tmp_path / "run").stat().st_mode & 0o777 == 0o750
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.old", "run"]


def test_a_fifo_named_summary_json_in_out_does_not_block(tmp_path):
    (tmp_path / "proj").mkdir()
    os.mkfifo(tmp_path / "proj" / "summary.json")
    code, _, err = cli("draw", "--text", "N", *FAST, "--out", tmp_path / "proj", cwd=tmp_path, timeout=20)
    assert code == 1
    one_line(err, "--out", "not an ergoframe run")
    assert [p.name for p in (tmp_path / "proj").iterdir()] == ["summary.json"]


# -- 2. concurrent runs ----------------------------------------------------------------------
def test_two_runs_started_together_get_two_directories(tmp_path):
    procs = [started("draw", "--text", "N", *FAST, "--quiet", cwd=tmp_path) for _ in range(2)]
    outs = [p.communicate(timeout=60) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    runs = sorted((tmp_path / "ergoframe-runs").iterdir())
    assert len(runs) == 2 and all((r / "summary.json").is_file() for r in runs)
    assert {Path(o.strip()).name for o, _ in outs} == {r.name for r in runs}


def test_a_second_writer_to_the_same_out_is_refused(tmp_path):
    procs = [started("draw", "--text", "N", *FAST, "--quiet", "--out", tmp_path / "run", cwd=tmp_path)
             for _ in range(2)]
    outs = [p.communicate(timeout=60) for p in procs]
    codes = [p.returncode for p in procs]
    assert sorted(codes) == [0, 1], outs
    one_line(outs[codes.index(1)][1], f"--out {tmp_path / 'run'}")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == summary["files"]
    assert leftovers(tmp_path) == []


# -- 3 and 5. numbers: finite and physically sensible, checked when the profile loads ----------
@pytest.mark.parametrize("speed", [1e308, float("inf"), 1e9])
def test_a_pen_speed_of_1e308_is_refused_at_load_not_spun_on(tmp_path, speed):
    # Main spun in the compiled reflection loop for more than ten minutes, ignoring SIGINT.
    p = profile(tmp_path, dynamics__single_integrator={"max_speed": speed})
    code, _, err = cli("draw", "--robot", p, "--text", "N", "--out", tmp_path / "run", cwd=tmp_path, timeout=20)
    assert code == 1
    one_line(err, str(p), "single_integrator")
    assert not (tmp_path / "run").exists() and leftovers(tmp_path) == []


def test_sigint_stops_a_long_plan_within_a_second(tmp_path):
    # The fastest pen a profile may state, on a long fine plan. A regression guard: main met it
    # on this, but not on the spinning speeds above (it ignored SIGINT there).
    p = profile(tmp_path, dynamics__single_integrator={"pen_speed": 10.0}, draw__duration=300, draw__dt=0.001)
    # A short run first, so numba's first compile (a fresh machine has no cache) is not what
    # the signal lands in: this test measures how fast a *plan* stops.
    code, _, err = cli("draw", "--robot", p, "--text", "N", "-K", "10", "--duration", "1", "--no-ink", "--out",
                       tmp_path / "warm", cwd=tmp_path, timeout=120)
    assert code == 0, err
    shutil.rmtree(tmp_path / "warm")
    # --no-ink: the point pen's kernel takes seconds on this plan; the ink model's plans the same
    # 300 s in under one, so the signal would land after planning, not in it
    proc = started("draw", "--robot", p, "--text", "N", "-K", "10", "--no-ink", "--out", tmp_path / "run",
                   cwd=tmp_path)
    try:
        time.sleep(3.0)  # imported, profile loaded: planning
        assert proc.poll() is None, proc.communicate()
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        seconds = time.monotonic() - t0
    finally:
        proc.kill()
    assert proc.returncode == 130 and seconds < 1.0, (seconds, err[-2000:])
    one_line(err, "interrupted")
    assert not (tmp_path / "run").exists() and leftovers(tmp_path) == []


def test_a_sigint_swallowed_inside_a_callback_still_stops_the_plan(tmp_path, run_cli, monkeypatch):
    # Seen once: SIGINT during numba's first compile of E-iSAC's kernel landed in llvmlite's
    # object-cache callback, which printed the KeyboardInterrupt and went on; the plan ran to
    # its end and the run was written. The next progress call of the plan must stop it.
    import ergoframe.cli as cli_module

    def swallowing_draw(robot, progress=None, **kw):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)  # the handler runs here
        except KeyboardInterrupt:
            pass  # what the C callback did
        progress(0.5)
        raise AssertionError("the plan went on after SIGINT")

    monkeypatch.setattr(sys.modules["ergoframe.draw"], "draw", swallowing_draw)
    code, _, err = run_cli("draw", "--text", "N", *FAST, "--out", tmp_path / "run")
    assert code == 130 and cli_module._received == [signal.SIGINT]
    one_line(err, "interrupted")


@pytest.mark.parametrize("field, value", [
    ("pen__speed", 1e308),
    ("canvas__width", 1e308), ("canvas__width", float("inf")), ("canvas__width", 1e-308),
    ("pen__width", 1e308), ("pen__width", float("inf")), ("pen__width", 1e-308),
    ("draw__duration", 1e308),
])
def test_a_number_out_of_range_names_the_file_and_field(tmp_path, run_cli, field, value):
    p = profile(tmp_path, **{field: value})
    code, _, err = run_cli("draw", "--robot", p, "--text", "N", "--out", tmp_path / "run")
    assert code == 1
    line = one_line(err, str(p), field.replace("__", "."))
    if field == "draw__duration":  # the profile's number, not the flags the user did not give
        assert "draw.duration" in line and "--duration" not in line and "--dt" not in line
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("param", ["max_acceleration=[1e308, 1e308, 1e308, 1e308, 1e308, 1e308, 1e308]",
                                   "max_acceleration=[1.0e8, 1.0e8, 1.0e8, 1.0e8, 1.0e8, 1.0e8, 1.0e8]",
                                   "board={center: [1e308, 0, 0]}"])
def test_a_baxter_number_out_of_range_is_refused_before_planning(tmp_path, param):
    # Main: a MemoryError traceback (max_acceleration), "misses it by nan mm" (board centre).
    code, _, err = cli("draw", "--robot", "baxter", "--text", "N", *FAST, "--backend-param", param,
                       "--out", tmp_path / "run", cwd=tmp_path)
    assert code == 1
    one_line(err, "--backend-param", param.split("=")[0])
    assert "nan" not in err and not (tmp_path / "run").exists()


# -- 4. unbounded memory ---------------------------------------------------------------------
def test_a_yaml_alias_bomb_in_a_profile_does_not_expand(tmp_path):
    p = tmp_path / "bomb.yaml"
    p.write_text("name: bomb\nbackend: {name: canvas}\npen: {width: 0.001}\n"
                 f"canvas: {{width: {alias_bomb(9)}, height: 0.2}}\n")
    assert p.stat().st_size < 1000
    code, _, err = cli("draw", "--robot", p, "--text", "N", *FAST, cwd=tmp_path)
    assert code == 1
    one_line(err, str(p), "canvas.width", "alias")


def test_a_yaml_alias_bomb_in_a_backend_param_does_not_expand(tmp_path):
    code, _, err = cli("draw", "--robot", "plotter", "--text", "N", *FAST, "--backend-param",
                       f"header={alias_bomb(9)}", cwd=tmp_path)
    assert code == 2
    one_line(err, "--backend-param header", "alias")


def test_a_50_mb_profile_is_refused_before_it_is_parsed(tmp_path):
    # Main: 9 GB and still parsing after 400 s.
    p = tmp_path / "big.yaml"
    with open(p, "w") as f:
        f.write("name: big\nbackend: {name: canvas}\ncanvas: {width: 0.2, height: 0.2}\npen: {width: 0.001}\n"
                "dynamics: {single_integrator: {flow: [")
        f.write("1, " * (50 * 2**20 // 3))
        f.write("1]}}\n")
    t0 = time.perf_counter()
    code, _, err = cli("draw", "--robot", p, "--text", "N", *FAST, cwd=tmp_path, timeout=20)
    assert code == 1 and time.perf_counter() - t0 < 15
    one_line(err, str(p), "bytes")


def test_export_with_a_billion_coefficients_is_refused(a_run, tmp_path):
    # Main: 6 GB in 12 s; draw caps K at 200, export did not.
    run = tampered(a_run, tmp_path, coefficients=10**9)
    code, _, err = cli("export", run, "--robot", "plotter", "--out", tmp_path / "out", cwd=tmp_path)
    assert code == 1
    one_line(err, "summary.json", "coefficients")
    assert not (tmp_path / "out").exists()


def test_50000_characters_of_text_are_refused_in_bounded_memory(tmp_path):
    # Main: 6.7 GB.
    code, _, err = cli("draw", "--text", "W" * 50_000, *FAST, "--out", tmp_path / "run", cwd=tmp_path)
    assert code == 2
    one_line(err, "--text", "50,000 characters")
    assert not (tmp_path / "run").exists()


def test_messages_quote_a_short_prefix_of_a_long_value(tmp_path, run_cli):
    code, _, err = run_cli("draw", "--robot", "plotter", "--text", "N", *FAST, "--backend-param",
                           "margin=" + "x" * 20_000)
    assert code == 1
    assert len(one_line(err, "--backend-param", "margin")) < 300


# -- 5. one line, not a traceback ------------------------------------------------------------
@pytest.mark.parametrize("command", ["draw", "export"])
def test_a_full_disk_is_one_line_and_leaves_nothing(a_run, tmp_path, command):
    out = tmp_path / "out" / "run"
    out.parent.mkdir()
    args = (["draw", "--text", "N", *FAST] if command == "draw" else ["export", a_run, "--robot", "plotter"])
    code, _, err = cli(*args, "--out", out, cwd=tmp_path, fsize=16 * 1024)
    assert code == 1
    one_line(err, f"--out {out}", "cannot write")
    assert list(out.parent.iterdir()) == []


def test_an_image_over_2_30_pixels_is_one_line(tmp_path, run_cli):
    img = png_header(tmp_path / "huge.png", 40_000, 40_000)
    code, _, err = run_cli("draw", "--image", img, *FAST, "--out", tmp_path / "run")
    assert code == 1
    one_line(err, str(img), "pixels")
    assert not (tmp_path / "run").exists()


def test_an_exported_target_png_over_2_30_pixels_is_one_line(a_run, tmp_path, run_cli):
    run = tampered(a_run, tmp_path)
    png_header(run / "target.png", 40_000, 40_000)
    code, _, err = run_cli("export", run, "--robot", "plotter", "--out", tmp_path / "out")
    assert code == 1
    one_line(err, "target.png", "pixels")
    assert not (tmp_path / "out").exists()


def test_text_of_only_line_breaks_is_a_usage_error(tmp_path, run_cli):
    code, _, err = run_cli("draw", "--text", "\\n\\n\\n", *FAST, "--out", tmp_path / "run")
    assert code == 2
    one_line(err, "--text")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("change, field", [
    ({"dynamics_params": [1, 2]}, "dynamics_params"),
    ({"seed": "abc"}, "seed"),
    ({"coefficients": -5}, "coefficients"),
    ({"coefficients": 0}, "coefficients"),  # main "succeeded" with metric 0
    ({"canvas": {"width": 1e308, "height": 1e308}}, "canvas"),  # main put every move at one point
])
def test_export_of_a_tampered_summary_is_refused(a_run, tmp_path, run_cli, change, field):
    run = tampered(a_run, tmp_path, **change)
    code, _, err = run_cli("export", run, "--robot", "plotter", "--out", tmp_path / "out")
    assert code == 1
    one_line(err, str(run / "summary.json"), field)
    assert not (tmp_path / "out").exists()


def test_export_of_a_tampered_trajectory_time_is_refused(a_run, tmp_path, run_cli):
    run = tampered(a_run, tmp_path)
    rows = (run / "trajectory.csv").read_text().splitlines()
    rows[-1] = ",".join(["1e308", *rows[-1].split(",")[1:]])
    (run / "trajectory.csv").write_text("\n".join(rows) + "\n")
    code, _, err = run_cli("export", run, "--robot", "plotter", "--out", tmp_path / "out")
    assert code == 1
    one_line(err, str(run / "trajectory.csv"), "1e+308 s")
    assert not (tmp_path / "out").exists()


def test_reproduce_out_an_existing_file_is_one_line(tmp_path, run_cli):
    (tmp_path / "f").write_text("mine")
    code, _, err = run_cli("reproduce", "--out", tmp_path / "f", "--quiet")
    assert code == 1
    one_line(err, "--out", "not a directory")
    assert (tmp_path / "f").read_text() == "mine"


# -- 6. wrong results reported as success ----------------------------------------------------
def test_a_truncated_jpeg_is_refused_naming_the_file(tmp_path, run_cli):
    import cv2

    grey = np.tile(np.linspace(0, 255, 300, dtype=np.uint8), (400, 1))
    ok, enc = cv2.imencode(".jpg", grey)
    img = tmp_path / "half.jpg"
    img.write_bytes(enc.tobytes()[: len(enc) // 2])
    code, _, err = run_cli("draw", "--image", img, *FAST, "--out", tmp_path / "run")
    assert code == 1
    one_line(err, str(img), "truncated")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("text, named", [("hi 😀", "U+1F600"), ("中文", "U+4E2D"), ("a\x07b", "U+0007"),
                                         ("tab\there", "U+0009")])
def test_characters_the_font_lacks_are_refused_by_name(tmp_path, run_cli, text, named):
    code, _, err = run_cli("draw", "--text", text, *FAST, "--out", tmp_path / "run")
    assert code == 2
    one_line(err, "--text", named)
    assert not (tmp_path / "run").exists()


# -- 7. records kept on a stop ---------------------------------------------------------------
def _when(cond, timeout=60.0) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return True
        time.sleep(0.005)
    return False


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_stopped_baxter_stream_keeps_the_commands_sent(tmp_path, sig):
    # Paced like a robot (realtime), so the stream is still running when the signal comes.
    out = tmp_path / "run"
    p = started("draw", "--robot", "baxter", "--text", "N", "--duration", "5", "-K", "5", "--backend-param",
                "transport={name: file, params: {realtime: true}}", "--out", out, cwd=tmp_path)
    try:
        assert _when(lambda: list(tmp_path.glob(".run.*.partial/.commands.jsonl.partial"))), p.communicate()
        time.sleep(0.5)
        p.send_signal(sig)
        _, err = p.communicate(timeout=30)
    finally:
        p.kill()
    assert p.returncode == 128 + sig
    kept = tmp_path / "run.commands.jsonl"
    line = one_line(err, f"stopped by {signal.Signals(sig).name}", str(kept))
    messages = [json.loads(m) for m in kept.read_text().splitlines()]
    assert f"{len(messages)} commands sent" in line
    assert [m["seq"] for m in messages] == list(range(len(messages))) and messages[-1]["phase"] != "draw"
    assert not out.exists() and leftovers(tmp_path) == []


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_while_writing_leaves_no_partial_directory(tmp_path, sig):
    p = started("draw", "--text", "N", "--duration", "20", "-K", "10", "--out", tmp_path / "run", cwd=tmp_path)
    try:
        assert _when(lambda: any(x.name.endswith(".partial") for x in tmp_path.iterdir())), p.communicate()
        p.send_signal(sig)
        _, err = p.communicate(timeout=30)
    finally:
        p.kill()
    assert p.returncode == 128 + sig, err
    one_line(err, f"stopped by {signal.Signals(sig).name}")
    assert list(tmp_path.iterdir()) == []


# -- 8. messages that mislead ----------------------------------------------------------------
def test_udp_with_no_listener_does_not_claim_the_arm_stopped(tmp_path):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code, _, err = cli("draw", "--robot", "baxter", "--text", "N", *FAST, "--backend-param",
                       f"transport={{name: udp, params: {{port: {port}}}}}", "--out", tmp_path / "run", cwd=tmp_path)
    assert code == 1
    line = one_line(err, "transport failure", f"127.0.0.1:{port}", "may not have reached the arm")
    assert "decelerated" not in line and "lifted the pen" not in line
    assert not (tmp_path / "run").exists() and leftovers(tmp_path) == []


def test_a_directory_as_image_says_so(tmp_path, run_cli):
    code, _, err = run_cli("draw", "--image", tmp_path, *FAST, "--out", tmp_path / "run")
    assert code == 1
    assert "no such" not in one_line(err, str(tmp_path), "directory")


def test_a_fifo_as_image_says_so_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.png"
    os.mkfifo(fifo)
    code, _, err = cli("draw", "--image", fifo, *FAST, "--out", tmp_path / "run", cwd=tmp_path, timeout=20)
    assert code == 1
    assert "no such" not in one_line(err, str(fifo), "FIFO")


def test_a_backend_param_error_names_the_option_not_the_profile(tmp_path, run_cli):
    # The bed is what was overridden; the profile's margin is where the problem shows.
    code, _, err = run_cli("draw", "--robot", "plotter", "--text", "N", *FAST, "--backend-param", "bed={x: 10, y: 10}")
    assert code == 1
    line = one_line(err, "--backend-param")
    assert "plotter.yaml" not in line


def test_check_of_an_unknown_robot_is_a_usage_error(run_cli):
    code, out, err = run_cli("check", "robot:nonexistent")
    assert code == 2 and out == ""
    one_line(err, "nonexistent")
