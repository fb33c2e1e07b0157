"""`ergoframe sweep` on a real Dask cluster: a 2-worker LocalCluster of processes, a worker
killed by its PID, resuming, and grid files refused before anything runs."""
import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest

distributed = pytest.importorskip("distributed")
import psutil  # noqa: E402  (a dependency of distributed)

from ergoframe.draw import draw  # noqa: E402
from ergoframe.run import Run  # noqa: E402
from ergoframe.sweep import load_grid, local_cluster, run_sweep  # noqa: E402

pytestmark = pytest.mark.timeout(180)

# Short drawings: a point takes about a second, so the whole file takes seconds, not minutes.
FIXED = "fixed:\n  robot: canvas\n  sample: letter\n  duration: {duration}\n  dt: 0.01\n  coefficients: 8\n"


@pytest.fixture(scope="module")
def cluster():
    """Two worker processes, one thread each; after the tests, none of their processes is left."""
    from dask.distributed import Client

    lc = local_cluster(2, dashboard_address=":0")  # as `ergoframe sweep` starts one
    client = Client(lc)
    # the workers and whatever they started (not multiprocessing's resource tracker: it is this
    # process's, and stays with it)
    pids = set(client.run(os.getpid).values()) | {
        p.pid for p in psutil.Process().children(recursive=True) if "resource_tracker" not in " ".join(p.cmdline())}
    yield lc, client
    client.close()
    lc.close()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(psutil.pid_exists(p) and psutil.Process(p).status() != "zombie"
                                             for p in pids):
        time.sleep(0.2)
    alive = [p for p in pids if psutil.pid_exists(p) and psutil.Process(p).status() != "zombie"]
    assert not alive, f"processes left after the cluster closed: {[psutil.Process(p).cmdline() for p in alive]}"


def _grid(tmp_path, body, duration=1.0):
    path = tmp_path / "grid.yaml"
    path.write_text(FIXED.format(duration=duration) + body)
    return path


def _index(out):
    with open(out / "index.csv", newline="") as f:
        return list(csv.DictReader(f))


def _stamps(out):
    """Each point's record and run directory as (mtime_ns, inode): changed iff rewritten."""
    got = {}
    for rec in (out / "points").glob("*.json"):
        run = out / "runs" / rec.stem
        got[rec.stem] = (rec.stat().st_mtime_ns, run.stat().st_ino if run.exists() else None)
    return got


def test_a_grid_runs_on_two_workers_and_a_second_invocation_does_no_work(tmp_path, cluster, run_cli):
    lc, client = cluster
    grid = _grid(tmp_path, "  dynamics: double_integrator\naxes:\n  seed: [0, 1]\n  pen.width: [0.00025, 0.0005]\n"
                 "  controller: [cfec, classic]\n")
    points = load_grid(grid)
    assert len(points) == 8
    out = tmp_path / "sweep"
    res = run_sweep(points, out, scheduler=lc.scheduler_address)
    assert res.ran == 8
    # classic cannot drive the double integrator: those two points fail, with draw's own one-line
    # error, and the other six are drawn
    assert sorted(res.failed) == sorted(p.name for p in points if p.values["controller"] == "classic")
    for why in res.failed.values():
        assert "cannot drive dynamics 'double_integrator'" in why and "\n" not in why
    rows = _index(out)
    assert [r["point"] for r in rows] == [p.name for p in points]
    pids = set()
    for p, row in zip(points, rows):
        rec = json.loads((out / "points" / f"{p.name}.json").read_text())
        if row["status"] == "failed":
            assert row["error"] == rec["error"] and not (out / "runs" / p.name).exists()
            continue
        assert row["status"] == "done" and row["error"] == ""
        pids.add(rec["worker_pid"])
        s = Run.open(out / row["run"]).summary  # an ordinary, complete run directory
        # every axis reached the run: draw options and the profile field alike
        assert (s.seed, s.pen_width, s.dynamics, s.controller) == \
            (p.values["seed"], p.values["pen.width"], "double_integrator", p.values["controller"])
        # the index holds the run's own numbers, scorecard included
        assert float(row["metric_final"]) == s.metric_final and float(row["ssim_64"]) == s.scorecard.ssim_64
        assert float(row["plan_seconds"]) == s.plan_seconds
    assert pids == set(client.run(os.getpid).values())  # both workers drew points

    import pyarrow.parquet as pq

    table = pq.read_table(out / "index.parquet").to_pylist()
    assert [r["point"] for r in table] == [r["point"] for r in rows]
    assert [r["metric_final"] for r in table] == [float(r["metric_final"]) if r["metric_final"] else None
                                                  for r in rows]
    from PIL import Image

    with Image.open(out / "contact_sheet.png") as im:
        assert im.width >= 3 * 200 and im.height >= 3 * 200  # 8 tiles: 3 × 3

    # the same code path as `ergoframe draw`: the same settings drawn directly give the same path
    p = next(p for p in points if p.values == {"seed": 1, "pen.width": 0.0005, "controller": "cfec"})
    direct = draw(str(out / "profiles" / p.profile_file), sample="letter", duration=1.0, dt=0.01,
                  coefficients=8, controller="cfec", dynamics="double_integrator", seed=1, out=tmp_path / "direct")
    assert (direct.out / "trajectory.csv").read_bytes() == (out / "runs" / p.name / "trajectory.csv").read_bytes()

    before, index_before = _stamps(out), (out / "index.csv").read_text()
    code, said, err = run_cli("sweep", grid, "--out", out, "--scheduler", lc.scheduler_address)
    assert code == 1 and err == ""  # four points failed (recorded), so the exit status says so
    assert "all 8 points are finished already" in said and "(0 run now)" in said
    assert _stamps(out) == before  # nothing drawn again, no record rewritten
    assert (out / "index.csv").read_text() == index_before.replace(",True,", ",False,")


def test_a_worker_killed_mid_sweep_loses_no_point(tmp_path, cluster):
    lc, client = cluster
    grid = _grid(tmp_path, "axes:\n  seed: [0, 1, 2, 3, 4]\n", duration=2.0)
    points = load_grid(grid)
    out = tmp_path / "sweep"
    killed = {}

    def progress(event, data):
        if event != "point" or killed:
            return
        # a worker that is drawing a point right now: kill it (SIGKILL, no clean-up)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            busy = client.run(lambda dask_worker: (os.getpid(), dask_worker.state.executing_count))
            pid = next((pid for pid, n in busy.values() if n), None)
            if pid is not None:
                killed["pid"] = pid
                killed["done_before"] = _stamps(out)
                os.kill(pid, signal.SIGKILL)
                return
            time.sleep(0.05)

    res = run_sweep(points, out, scheduler=lc.scheduler_address, progress=progress)
    assert killed, "no worker was busy to kill"
    assert not res.failed and len(res.records) == len(points) == 5  # nothing lost
    for p in points:
        Run.open(out / "runs" / p.name)
        rec = json.loads((out / "points" / f"{p.name}.json").read_text())
        assert rec["status"] == "done" and rec["digest"] == p.digest
        assert rec["worker_pid"] != killed["pid"] or p.name in killed["done_before"]
    after = _stamps(out)
    for name, stamp in killed["done_before"].items():  # nothing finished was done twice
        assert after[name] == stamp
    # what the killed worker was writing is gone: no half-written run, no stale lock
    assert sorted(os.listdir(out / "runs")) == sorted(p.name for p in points)
    client.wait_for_workers(2, timeout=60)  # the nanny restarted it, for the tests after this one


BAD = {
    "durration": ("axes:\n  durration: [1, 2]\n", "'durration' is neither an option of draw", "Did you mean 'duration'?"),
    "pen.widht": ("axes:\n  pen.widht: [0.001]\n", "'pen.widht' is not a known field", "Did you mean 'width'?"),
    "plugin field": ("axes:\n  controllers.cfec.velocity_gian: [1.0]\n", "controllers.cfec.velocity_gian", "Did you mean 'velocity_gain'?"),
    "empty": ("axes:\n  seed: []\n", "axis 'seed' is empty", ""),
    "no axes": ("axes: {}\n", "'axes' is empty", ""),
    "not a list": ("axes:\n  seed: 3\n", "axis 'seed' must be a list of values", "'fixed'"),
    "wrong type": ("axes:\n  seed: [1, one]\n", "seed must be a whole number", "'one'"),
    "profile type": ("axes:\n  pen.width: [0.001, wide]\n", "pen.width", "'wide'"),
    "unknown plugin": ("axes:\n  controller: [cfec, cfex]\n", "no installed controller 'cfex'", "Did you mean 'cfec'?"),
    "missing image": ("axes:\n  seed: [0]\nfixed: {image: nope.png}\n", "nope.png", "no such image file"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_grid_is_a_one_line_error_before_anything_runs(tmp_path, run_cli, case):
    body, said, hint = BAD[case]
    if body.startswith("axes:\n  seed: [0]\nfixed"):
        (tmp_path / "grid.yaml").write_text(body)
        grid = tmp_path / "grid.yaml"
    else:
        grid = _grid(tmp_path, body)
    out = tmp_path / "sweep"
    # an address where no scheduler listens: reaching it would be a different error
    code, stdout, err = run_cli("sweep", grid, "--out", out, "--scheduler", "tcp://127.0.0.1:9")
    assert code == 2, err
    assert err.startswith(f"ergoframe: error: {grid}") and err.count("\n") == 1, err
    assert said in err and hint in err, err
    assert not out.exists()  # nothing ran, nothing was written


def test_draw_does_not_import_dask_sweep_without_it_says_how_to_install_it_and_reproduce_runs_here(tmp_path):
    """One interpreter (its start-up is most of the cost): draw, then, with Dask made unimportable,
    sweep (refused in one line) and reproduce (its cells drawn in this process)."""
    grid = _grid(tmp_path, "axes:\n  seed: [0]\n")
    paper = tmp_path / "tiny.yaml"
    paper.write_text("robot: canvas\nduration: 1\nimages: {E: {text: E}}\ncontrollers: [cfec]\n"
                     "dynamics: [single_integrator]\nsnapshots: [1]\n")
    code = ("import sys\n"
            "from ergoframe.cli import main\n"
            f"main(['draw', '--sample', 'letter', '--duration', '0.2', '--dt', '0.01', '-K', '4', '-q', "
            f"'--out', {str(tmp_path / 'run')!r}])\n"
            "assert not any(m.split('.')[0] in ('dask', 'distributed') for m in sys.modules), 'draw imported dask'\n"
            "for m in ('dask', 'distributed'): sys.modules[m] = None  # as if not installed\n"
            f"print('sweep exit', main(['sweep', {str(grid)!r}, '--out', {str(tmp_path / 'sweep')!r}]), flush=True)\n"
            f"print('reproduce exit', main(['reproduce', '--grid', {str(paper)!r}, '--out', {str(tmp_path / 'paper')!r}]))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stderr == 'ergoframe: error: sweeps run on Dask distributed, which is not installed: ' \
                       'pip install "ergoframe[sweep]"\n'
    assert "sweep exit 1" in p.stdout and not (tmp_path / "sweep").exists()
    assert "reproduce exit 0" in p.stdout, p.stdout
    assert "1 of 1 points to run, on this process, one point after another (Dask is not installed)" in p.stdout
    assert "E-cfec-single_integrator: ε = " in p.stdout and "dashboard" not in p.stdout
    assert "| E | single_integrator |" in (tmp_path / "paper" / "table.md").read_text()
