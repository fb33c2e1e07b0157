"""The generic arm backends with the real Pinocchio, Ruckig and PyBullet: every arm profile
drawn in simulation and its joints.csv replayed through an independent Pinocchio model; the
redundancy resolution of 6- and 7-joint arms; a profile whose facts do not fit its URDF is a
one-line error naming the field; `ergoframe place`."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ergoframe.profile import load_profile

ROOT = Path(__file__).resolve().parents[1]
ARMS = ("panda_sim", "ur5_sim", "xarm7_sim", "so101_sim")


def cli(*args, timeout=300):
    r = subprocess.run([sys.executable, "-m", "ergoframe", *args], capture_output=True, text=True, timeout=timeout)
    return r.returncode, r.stdout, r.stderr


def _independent_fk(params):
    """The pen tip from a Pinocchio model built here from the URDF file (not the backend's
    reduced model): the other joints at neutral, the pen mount composed by hand."""
    import pinocchio as pin

    from ergoframe_plugins.backends.arm.kinematics import resolve_urdf

    urdf, _ = resolve_urdf(params.urdf)
    m = pin.buildModelFromUrdf(str(urdf))
    d = m.createData()
    fid = m.getFrameId(params.tip_frame, pin.FrameType.BODY)
    idx = [m.joints[m.getJointId(j)].idx_q for j in params.joints]
    off = np.asarray(params.pen_mount.offset)

    def fk(q):
        full = pin.neutral(m)
        full[idx] = q
        pin.framesForwardKinematics(m, d, full)
        M = d.oMf[fid]
        return M.rotation @ off + M.translation

    lo = m.lowerPositionLimit[idx]
    hi = m.upperPositionLimit[idx]
    return fk, lo, hi


@pytest.fixture(scope="module", params=ARMS)
def arm_run(request, tmp_path_factory):
    """A short real drawing with the profile; the plan the backend was given is kept (the
    backend's real execute runs, wrapped only to record its argument)."""
    from ergoframe.draw import draw
    from ergoframe_plugins.backends.arm_sim import ArmSimBackend

    out = tmp_path_factory.mktemp(request.param) / "run"
    seen = {}
    original = ArmSimBackend.execute

    def execute(self, plan, job, run_dir):
        seen["plan"] = plan
        return original(self, plan, job, run_dir)

    ArmSimBackend.execute = execute
    try:
        draw(request.param, text="N", duration=3, coefficients=6, out=out)
    finally:
        ArmSimBackend.execute = original
    return request.param, out, seen["plan"]


def _distance_to_polyline(P, path):
    a, b = path[:-1], path[1:]
    ab = b - a
    u = np.clip(np.einsum("kij,ij->ki", P[:, None, :] - a, ab) / np.maximum((ab * ab).sum(1), 1e-18), 0, 1)
    return np.linalg.norm(a + u[..., None] * ab - P[:, None, :], axis=2).min(axis=1)


def test_every_arm_draws_and_its_joints_replay_within_limits_and_on_the_plan(arm_run):
    """joints.csv through independent FK: within the URDF's position limits and the profile's
    velocity limits, and the commanded tip on the board plane and the planned path within 1 mm
    while drawing."""
    import json

    from ergoframe.profile import build

    robot, out, plan = arm_run
    prof = load_profile(robot)
    params = build("backend", prof.backend.name, prof).params
    fk, lo, hi = _independent_fk(params)
    cols = np.genfromtxt(out / "joints.csv", delimiter=",", names=True)
    Q = np.stack([cols[j] for j in params.joints], 1)
    assert (Q >= lo - 1e-9).all() and (Q <= hi + 1e-9).all(), "a commanded joint left the URDF's limits"
    vel = params.limits_arrays()[2]
    qd = np.abs(np.diff(Q, axis=0)) / np.diff(cols["t"])[:, None]
    assert (qd <= vel * 1.001).all(), f"velocity over the profile's limit: {(qd / vel).max():.3f}×"
    T = np.asarray(json.loads((out / "summary.json").read_text())["board_pose"])
    draw_ticks = cols["phase"] == 2  # PHASES.index("draw")
    P = np.array([fk(q) for q in Q[draw_ticks]])
    d = P - T[:3, 3]
    xy, height = np.c_[d @ T[:3, 0], d @ T[:3, 1]], d @ T[:3, 2]
    assert np.abs(height).max() < 1e-3, f"the commanded tip leaves the board plane by {np.abs(height).max() * 1e3:.2f} mm"
    dist = _distance_to_polyline(xy, np.asarray(plan.pen, float))
    assert dist.max() < 1e-3, f"the tip is {dist.max() * 1e3:.2f} mm off the plan"
    assert (out / "camera.png").exists() and (out / "ink.png").exists()


def test_the_run_contract_holds_for_every_arm(arm_run):
    _, out, _ = arm_run
    r = subprocess.run([sys.executable, "/work/shared/tools/check_run.py", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize("robot", ["panda_sim", "ur5_sim"])
def test_redundancy_goes_to_the_null_space_pull_and_leaves_the_task_exact(robot):
    """6 and 7 joints: the IK meets the 5-D task to tolerance with and without the null-space
    pull, and the pull ends nearer mid-range (range-normalised)."""
    from ergoframe.profile import build
    from ergoframe_plugins.backends.arm.pipeline import ArmPipeline

    prof = load_profile(robot)
    pipe = ArmPipeline(build("backend", prof.backend.name, prof).params)
    arm = pipe.arm
    board = pipe.board(prof.size)
    rng = np.random.default_rng(1)
    points = board.points(rng.random((5, 2)) * np.asarray(prof.size))
    seeds = pipe.start + 0.1 * rng.standard_normal((5, arm.n))
    dist = {}
    for gain in (0.0, 0.05):
        dist[gain] = []
        for p, q0 in zip(points, seeds):
            s = arm.solve(p, board.axis, q0, 300, null_gain=gain, settle=250 if gain else 0)
            assert s.ok, (s.pos_err, s.axis_err)
            tip, axis = arm.fk(s.q)
            assert np.linalg.norm(tip - p) < 2e-5 and axis @ board.axis > 1 - 1e-6
            dist[gain].append(float(np.sum(arm._wn * (s.q - arm.mid) ** 2)))
    with_pull, without = np.array(dist[0.05]), np.array(dist[0.0])
    assert (with_pull <= without + 1e-6).all() and with_pull.sum() < without.sum() - 1e-3, dist


def _hostile(tmp_path, edit):
    prof = yaml.safe_load((ROOT / "robots" / "panda_sim.yaml").read_text())
    edit(prof["backend"]["params"])
    prof["name"] = "hostile_arm"
    path = tmp_path / "hostile_arm.yaml"
    path.write_text(yaml.safe_dump(prof))
    return cli("draw", "--robot", str(path), "--text", "N", "--duration", "2", "-K", "4", "--out", str(tmp_path / "r"))


@pytest.mark.parametrize("edit, field, words", [
    (lambda p: p.update(tip_frame="panda_hand_tpc"), "tip_frame", "no link 'panda_hand_tpc'"),
    (lambda p: p.update(base_frame="floor"), "base_frame", "no link 'floor'"),
    # was a KeyError traceback: the posture's check asked for the chain of a frame that had failed
    (lambda p: p.update(base_frame="floor", start_posture=[0.0, -0.8, 0.0, -2.4, 0.0, 1.6, 0.8]), "base_frame",
     "no link 'floor'"),
    (lambda p: p.update(joints=p["joints"][:6] + ["panda_joint8"]), "joints", "no joint 'panda_joint8'"),
    (lambda p: p.update(joints=p["joints"][:4]), "joints", "5 to 7 moving joints"),
    (lambda p: p.update(joints=list(reversed(p["joints"]))), "joints", "from the base to the tip"),
    (lambda p: p.update(max_jerk=[100.0] * 6), "max_jerk", "needs 7 values"),
    (lambda p: p.update(urdf="pandas"), "urdf", "no robot 'pandas'"),
])
def test_a_profile_that_does_not_fit_its_urdf_is_one_line_naming_the_field(tmp_path, edit, field, words):
    code, _, err = _hostile(tmp_path, edit)
    lines = err.strip().splitlines()
    assert code != 0 and len(lines) == 1 and "Traceback" not in err, err
    assert f"backend.params.{field}" in lines[0] and words in lines[0], lines[0]
    assert not (tmp_path / "r").exists()


def test_a_board_out_of_reach_is_refused_before_anything_moves(tmp_path):
    code, _, err = _hostile(tmp_path, lambda p: p["board"].update(center=[1.6, 0.0, 0.0]))
    lines = err.strip().splitlines()
    assert code != 0 and len(lines) == 1 and "out of reach" in lines[0] and "board" in lines[0], err
    assert not (tmp_path / "r").exists()


def test_place_prints_a_reachable_board_and_refuses_when_there_is_none(tmp_path):
    code, out, err = cli("place", "--robot", "so101_sim")
    assert code == 0, err
    excerpt = yaml.safe_load(out)
    centre = excerpt["backend"]["params"]["board"]["center"]
    assert len(centre) == 3 and excerpt["canvas"]["width"] > 0
    # The printed board, pasted into the profile, draws.
    prof = yaml.safe_load((ROOT / "robots" / "so101_sim.yaml").read_text())
    prof["name"] = "placed"
    prof["backend"]["params"]["board"] = excerpt["backend"]["params"]["board"]
    prof["canvas"] = excerpt["canvas"]
    path = tmp_path / "placed.yaml"
    path.write_text(yaml.safe_dump(prof))
    code, _, err = cli("draw", "--robot", str(path), "--text", "N", "--duration", "3", "-K", "4", "--quiet",
                       "--out", str(tmp_path / "r"))
    assert code == 0, err
    # A board facing away from the robot (its normal pointing down, the robot above it) and
    # demanded with margins no arm has: refused in one line.
    code, _, err = cli("place", "--robot", "so101_sim", "--margin", "0.45")
    assert code == 1 and len(err.strip().splitlines()) == 1 and "no board" in err, err


def test_the_old_baxter_backend_names_still_draw_with_one_deprecation_line(tmp_path):
    """A profile written for the release before: backend `baxter` with `arm` and `pen_length`."""
    prof = {"name": "old_baxter", "backend": {"name": "baxter", "params": {
        "arm": "right", "pen_length": 0.12, "board": {"center": [0.82, -0.70, 0.25], "normal": [-1, 0, 0], "up": [0, 0, 1]},
        "start_posture": [-1.01, -0.69, 0.56, 2.13, -1.50, -1.13, -0.17]}},
        "canvas": {"width": 0.4, "height": 0.3}, "pen": {"width": 0.003, "speed": 0.2}}
    path = tmp_path / "old_baxter.yaml"
    path.write_text(yaml.safe_dump(prof))
    code, _, err = cli("draw", "--robot", str(path), "--text", "N", "--duration", "2", "-K", "4", "--quiet",
                       "--out", str(tmp_path / "r"))
    assert code == 0, err
    warn = [ln for ln in err.splitlines() if "deprecated" in ln]
    assert len(warn) == 1 and "backend 'baxter'" in warn[0] and "'arm'" in warn[0], err
    summary = yaml.safe_load((tmp_path / "r" / "summary.json").read_text())
    assert summary["joints"][0] == "right_s0" and summary["backend"] == "baxter"


def test_place_on_a_robot_that_is_no_arm_says_so_in_one_line():
    code, _, err = cli("place", "--robot", "canvas")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "cannot search a board placement" in err, err


def test_the_camera_observer_works_on_another_arm(tmp_path):
    """--feedback camera's observer on a 5-joint arm with a chosen camera view: the rectified
    picture after the whole plan agrees with the simulated ink."""
    import cv2

    from ergoframe.basis import Basis
    from ergoframe.interfaces import Job, Plan, Problem
    from ergoframe.profile import build
    from ergoframe.run import RunDir
    from ergoframe.target import Target, render_text

    prof = load_profile("so101_sim")
    Lx, Ly = prof.size
    s = np.linspace(0, 1, 300)
    xy = np.c_[Lx * (0.3 + 0.4 * s), Ly * (0.3 + 0.4 * np.sin(3 * np.pi * s) ** 2)]  # one wavy stroke
    t = np.arange(len(xy)) * 0.01
    target = Target.from_grey(render_text("N", aspect=Lx / Ly), prof.size, "text:N", "auto")
    basis = Basis(6, prof.size)
    dyn = build("dynamics", "single_integrator", prof)
    job = Job(profile=prof, target=target, problem=Problem(basis=basis, phik=target.phi_k(basis), duration=t[-1],
                                                           dt=0.01, x0=xy[0].copy()),
              controller="test", dynamics=dyn)
    plan = Plan(t=t, x=xy.copy(), u=np.zeros_like(xy), pen=xy, pen_down=None)
    backend = build("backend", prof.backend.name, prof)
    job.observer = obs = backend.observer(job, None)
    half = obs.observe(plan, len(t) // 2)
    seen = obs.observe(plan, len(t))
    assert 0 < half.sum() < seen.sum()
    with RunDir(tmp_path / "run") as run:
        backend.execute(plan, job, run)
    ink = 1.0 - cv2.imread(str(tmp_path / "run" / "ink.png"), cv2.IMREAD_GRAYSCALE) / 255.0
    ref = cv2.resize(ink, seen.shape[::-1], interpolation=cv2.INTER_AREA)
    a, b = (cv2.GaussianBlur(x.astype(np.float32), (0, 0), 1.0) for x in (seen, ref))
    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.9


_CONCURRENT_IMPORT = """
import threading, time
from concurrent.futures import ThreadPoolExecutor
from ergoframe.errors import PluginError
from ergoframe_plugins.backends.arm.dependencies import require
def one(i):
    time.sleep(0.03 * i)  # the others ask while the first is still importing
    return hasattr(require("pinocchio", "Pinocchio", "pin", PluginError), "buildModelFromUrdf")
with ThreadPoolExecutor(8) as ex:
    print(sum(ex.map(one, range(8))))
"""


def test_threads_that_ask_for_pinocchio_while_it_imports_get_all_of_it():
    """A fresh interpreter, eight threads asking one after another (as a sweep's threads load arm
    profiles): was 'Pinocchio cannot read baxter.urdf: partially initialized module ...' for
    1–3 of the 8, since a module is in sys.modules from the moment its import starts."""
    r = subprocess.run([sys.executable, "-c", _CONCURRENT_IMPORT], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["8"], r.stdout
