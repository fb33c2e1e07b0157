"""The baxter_sim backend with the real PyBullet, Pinocchio and Ruckig: the pen body, the ink
the simulated tip leaves, camera and animation, the summary's figures, and its failures."""
from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from ergoframe.basis import Basis
from ergoframe.draw import draw
from ergoframe.errors import PlanningError, PluginError, ProfileError, UsageError
from ergoframe.render import drawing_width_px
from ergoframe.run import read_csv
from ergoframe_plugins.backends.arm import BaxterParams, BaxterPipeline
import dataclasses

from ergoframe_plugins.backends.arm.params import baxter_chain
from ergoframe_plugins.backends.arm_sim import BaxterSimBackend, SimWarning
from ergoframe_plugins.backends.arm_sim import backend as sim_backend
from ergoframe_plugins.backends.arm_sim.ink import InkGrid, ink_likeness
from ergoframe_plugins.backends.arm_sim.urdf import prepared_urdf
from ergoframe_plugins.backends.arm_sim.world import SimWorld

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "robots" / "baxter_sim.yaml"
_CANVAS = yaml.safe_load(PROFILE.read_text())["canvas"]
SIZE = (_CANVAS["width"], _CANVAS["height"])


def profile_with(tmp: Path, name: str = "sim.yaml", **params) -> Path:
    data = yaml.safe_load(PROFILE.read_text())
    # robots/*.yaml say pen_speed until the core rewrites renamed keys (renamed_params); the
    # backend's field is approach_speed. Without the old key this does nothing.
    if "pen_speed" in data["backend"]["params"]:
        data["backend"]["params"]["approach_speed"] = data["backend"]["params"].pop("pen_speed")
    data["backend"]["params"].update(params)
    path = tmp / name
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One short simulated drawing of the letter N, with an animation."""
    tmp = tmp_path_factory.mktemp("baxter_sim")
    prof = profile_with(tmp, frames=6)
    # the core's tones: the profile's fading (flatten, ink_budget) would draw an 8 s N as its outline
    data = yaml.safe_load(prof.read_text())
    data["controllers"].pop("cfec")
    prof.write_text(yaml.safe_dump(data))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = draw(prof, text="N", duration=8.0, coefficients=20, out=tmp / "run")
    return res, [w for w in caught if issubclass(w.category, SimWarning)]


def test_a_simulated_drawing_writes_ink_camera_and_animation(run, check_run):
    res, sim_warnings = run
    s = res.summary
    for name in ("ink.png", "camera.png", "animation.gif", "joints.csv", "trajectory.csv", "report.png"):
        assert (res.out / name).is_file(), name
    from PIL import Image

    with Image.open(res.out / "animation.gif") as gif:
        assert gif.n_frames == 6
    assert s["frames"] == 6
    # The core's metric is the simulated robot's path and recomputes from the files.
    got = check_run(res.out)
    assert abs(got["metric_recomputed"] - s["metric_final"]) <= 0.03 * s["metric_final"]
    assert s["warnings"] == [] and sim_warnings == []


def test_the_simulated_arm_tracks_the_plan_and_keeps_the_pen_on_the_board(run):
    s = run[0].summary
    assert s["physics_rate"] >= 240
    assert s["sim_tracking_rms_mm"] < 1.0 and s["sim_tracking_max_mm"] < 5.0
    assert s["servo_error_max_mm"] < 1.0  # PyBullet's servo against the commanded joints
    assert s["pen_on_board_share"] > 0.97
    # The felt tip is pressed in by about press_depth: a few newtons, below the limit.
    assert 0.5 < s["contact_force_mean_drawing_n"] < s["contact_force_max_n"] < s["contact_force_limit_n"]
    lo, hi = s["tip_height_mm"]["min"], s["tip_height_mm"]["max"]
    assert -1.5 < lo <= hi < 1.0
    assert s["sim_seconds"] > s["duration"] and s["real_time_factor"] > 1.0
    assert s["wall_seconds"] > 0 and np.isclose(s["real_time_factor"], s["sim_seconds"] / s["wall_seconds"])


def test_the_ink_is_where_the_simulated_tip_was(run):
    res, _ = run
    s = res.summary
    ink = cv2.imread(str(res.out / "ink.png"), cv2.IMREAD_GRAYSCALE)
    tr = read_csv(res.out / "trajectory.csv")
    H, W = ink.shape
    assert W == drawing_width_px(SIZE, s["pen_width"])  # drawing.png's resolution
    # Distance of every inked pixel to the simulated path while drawing.
    path = np.full((H, W), 255, np.uint8)
    pts = np.stack([tr["x"] * W / SIZE[0], H - tr["y"] * W / SIZE[0]], 1)
    # the pen-down runs only (the ink model lifts the pen between strokes)
    e = np.flatnonzero(np.diff(np.r_[0, (tr["pen"] > 0.5).astype(int), 0]))
    runs = [np.round(pts[a:b]).astype(np.int32).reshape(-1, 1, 2) for a, b in zip(e[::2], e[1::2])]
    cv2.polylines(path, runs, False, 0, 1)
    dist = cv2.distanceTransform((path > 0).astype(np.uint8), cv2.DIST_L2, 3)
    inked = ink < 128
    assert inked.mean() > 0.5 * s["ink_coverage"] > 0  # about what path length × pen width covers
    half = 0.5 * s["pen_width"] * W / SIZE[0]  # the pen's half-width, pixels
    assert np.percentile(dist[inked], 99.5) < half + 2.0  # within it (+ the tip's touch-down dot)
    # ...and the path is inked along its length (the pen stayed on the board).
    on_path = path == 0
    assert (ink[on_path] < 128).mean() > 0.97
    # The ink's metric, taken as a density, recomputes from ink.png and target.png.
    target = 1.0 - cv2.imread(str(res.out / "target.png"), cv2.IMREAD_GRAYSCALE) / 255.0
    b = Basis(s["coefficients"], SIZE)
    eps = b.metric(b.phi_k(1.0 - ink / 255.0), b.phi_k(target))
    assert abs(eps - s["ink_metric"]) <= 0.03 * s["ink_metric"]
    assert 0.3 < s["ink_likeness"] <= 1.0
    assert abs(ink_likeness(1.0 - ink / 255.0, target) - s["ink_likeness"]) < 0.02


def test_the_camera_image_shows_the_ink_on_the_board(run):
    res, _ = run
    cam = cv2.imread(str(res.out / "camera.png"))
    assert cam.shape == (480, 640, 3)
    b, g, r = (cam[..., i].astype(int) for i in range(3))
    # The marker's blue over the grey board: a fine line covers a fraction of a camera pixel,
    # so it shows as a bluish tint (blue − red = 65 × the covered fraction).
    ink_px = b > r + 12
    assert 300 < ink_px.sum() < 0.3 * ink_px.size
    robot_px = (r > b + 40) & (r > g + 40)  # Baxter's red
    assert robot_px.mean() > 0.02


def test_the_joint_log_has_commanded_and_simulated_joints(run):
    res, _ = run
    cols = read_csv(res.out / "joints.csv")
    assert {"right_s0", "right_s0_sim", "tip_height", "servo_error"} <= set(cols)
    err = np.abs(cols["right_e1"] - cols["right_e1_sim"]).max()
    assert 0 < err < 0.01


def test_the_classic_planner_is_drawn_by_the_simulated_arm_with_its_pen_lifts(tmp_path):
    from ergoframe_plugins.backends.arm.planning import PHASES

    # detail 0: the unsharpened letter gives the stroke planner several strokes in 6 s (2 at detail 2)
    res = draw(profile_with(tmp_path), text="L", controller="classic", duration=6.0, coefficients=20, detail=0,
               out=tmp_path / "run")
    s = res.summary
    # the profile's default dynamics (a pen with inertia) cannot be timed stroke by stroke
    assert s["dynamics"] == "single_integrator"
    n = s["plan_info"]["strokes"]
    assert s["strokes"] == n > 3 and s["pen_lifts"] == s["plan_info"]["pen_lifts"] == n - 1
    j = read_csv(res.out / "joints.csv")
    travel = j["phase"] == PHASES.index("travel")
    lift = yaml.safe_load(PROFILE.read_text())["backend"]["params"]["pen_lift"]
    # across a hop the pen is a lift in front of the plan's plane; the simulated surface is press_depth
    # nearer and the tip lags the hop's rounded corners by up to ~0.5 mm
    assert travel.any() and j["tip_height"][travel].min() > 0.8 * lift
    tr = read_csv(res.out / "trajectory.csv")
    assert np.count_nonzero(np.diff(np.r_[0, tr["pen"].astype(int)]) == 1) == n
    assert s["warnings"] == [] and s["pen_on_board_share"] > 0.97
    card = s["scorecard"]
    assert card["pen_lifts"] == n - 1 and card["robot_seconds"] == s["stream_seconds"] > 6.0
    # the ink is the strokes, not the travel: it looks like the drawing the plan describes
    ink = cv2.imread(str(res.out / "ink.png"), cv2.IMREAD_GRAYSCALE) / 255.0
    drawn = cv2.imread(str(res.out / "drawing.png"), cv2.IMREAD_GRAYSCALE) / 255.0
    assert ink_likeness(1 - ink, 1 - drawn) > 0.9


def test_a_pen_that_misses_the_board_is_reported(tmp_path):
    """The board 3 mm further away than planned: no ink, warnings in summary.json and Python."""
    prof = profile_with(tmp_path, press_depth=-0.003)
    with pytest.warns(SimWarning, match=r"off the board for 100\.0% of the drawing"):
        res = draw(prof, text="N", duration=3.0, coefficients=10, out=tmp_path / "run")
    s = json.loads((res.out / "summary.json").read_text())
    assert s["pen_on_board_share"] == 0.0 and s["ink_metric"] is None
    assert any("off the board" in w for w in s["warnings"])
    assert any("no ink" in w for w in s["warnings"])
    assert (cv2.imread(str(res.out / "ink.png"), cv2.IMREAD_GRAYSCALE) == 255).all()


def test_contact_forces_above_the_limit_are_reported(tmp_path):
    prof = profile_with(tmp_path, max_contact_force=0.5)
    with pytest.warns(SimWarning, match=r"exceeds max_contact_force = 0\.5 N"):
        res = draw(prof, text="N", duration=3.0, coefficients=10, out=tmp_path / "run")
    s = res.summary
    assert s["contact_force_over_limit"] and s["contact_force_max_n"] > 0.5
    assert any("max_contact_force" in w for w in s["warnings"])


def test_an_unreachable_board_fails_in_planning_before_the_simulation(tmp_path, monkeypatch):
    entered = []

    class Spy(SimWorld):
        def __enter__(self):
            entered.append(True)
            return super().__enter__()

    monkeypatch.setattr(sim_backend, "SimWorld", Spy)
    prof = profile_with(tmp_path, board={"center": [1.6, -0.7, 0.25], "normal": [-1, 0, 0], "up": [0, 0, 1]})
    with pytest.raises(PlanningError, match="out of reach of the arm"):
        draw(prof, text="N", duration=2.0, coefficients=10, out=tmp_path / "run")
    assert entered == [] and not (tmp_path / "run").exists()


def test_bad_simulation_parameters_are_one_line_errors(tmp_path, run_cli):
    prof = profile_with(tmp_path, physics_substeps=2)
    code, out, err = run_cli("draw", "--robot", prof, "--text", "N", "--duration", "1", "--out", tmp_path / "r")
    assert code != 0 and "Traceback" not in err
    assert "physics rate" in err and "200 Hz is below 240 Hz" in err and "physics_substeps ≥ 3" in err
    assert len(err.strip().splitlines()) == 1
    with pytest.raises(ProfileError, match="transport"):
        BaxterSimBackend(_where="backend.params", transport={"name": "file"})
    with pytest.raises(ProfileError, match="frames"):
        BaxterSimBackend(_where="backend.params", frames=-1)


def test_the_renamed_pen_speed_is_declared_for_the_core():
    assert BaxterSimBackend.renamed_params == {"pen_speed": "approach_speed"}
    assert BaxterSimBackend(approach_speed=0.04).params.approach_speed == 0.04


def test_gui_without_a_display_is_a_usage_error(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    pipe = BaxterPipeline(BaxterParams())
    be = BaxterSimBackend(gui=True)
    with pytest.raises(UsageError, match=r"gui is true but there is no display"):
        with SimWorld(be.world_config(0.0015), pipe.board(SIZE)):
            pass


def test_pybullet_and_pinocchio_agree_and_the_pen_reaches_past_the_fingers(tmp_path):
    pipe = BaxterPipeline(BaxterParams())
    be = BaxterSimBackend()
    rng = np.random.default_rng(0)
    lo, hi = pipe.limits.lower, pipe.limits.upper
    with SimWorld(be.world_config(0.0015), pipe.board(SIZE)) as w:
        for _ in range(5):
            q = lo + (hi - lo) * rng.uniform(0.2, 0.8, 7)
            w.reset_arm(q)
            tip, axis = pipe.arm.fk(q)
            assert np.linalg.norm(w.tip() - tip) < 1e-6
            assert np.linalg.norm(w.pen_axis() - axis) < 1e-6
    # The fingers' collision boxes end well behind the pen tip along the pen axis: the URDF
    # the world loads, here without merging its fixed links, so each finger is a link.
    q0 = np.array(pipe.p.start_posture)
    tip, axis = pipe.arm.fk(q0)
    p = w.p
    c = p.connect(p.DIRECT)
    try:
        path = tmp_path / "baxter_pen.urdf"
        path.write_text(prepared_urdf(be.params.chain(), be.params.pen_mount.offset, be.params.pen_mount.axis, 0.00075))
        robot = p.loadURDF(str(path), useFixedBase=True, physicsClientId=c)
        joints = {p.getJointInfo(robot, j, physicsClientId=c)[1].decode(): j for j in range(p.getNumJoints(robot, physicsClientId=c))}
        links = {p.getJointInfo(robot, j, physicsClientId=c)[12].decode(): j for j in joints.values()}
        for name, v in zip(pipe.joint_names, q0):
            p.resetJointState(robot, joints[name], float(v), 0.0, physicsClientId=c)
        for finger in ("r_gripper_l_finger_tip", "r_gripper_r_finger_tip"):
            lo_, hi_ = (np.array(v) for v in p.getAABB(robot, links[finger], physicsClientId=c))
            corners = np.array([[x, y, z] for x in (lo_[0], hi_[0]) for y in (lo_[1], hi_[1]) for z in (lo_[2], hi_[2])])
            assert ((tip - corners) @ axis).min() > 0.05
    finally:
        p.disconnect(c)


def test_contacts_tell_the_pen_from_the_gripper_it_is_merged_with():
    """The pen is part of the wrist body in the simulation; a board pushed in until the
    fingers touch it must show the fingers as another part, and the tip's press as the pen's."""
    pipe = BaxterPipeline(BaxterParams())
    be = BaxterSimBackend(board_thickness=0.2)
    q0 = np.array(pipe.p.start_posture)
    tip, axis = pipe.arm.fk(q0)
    # The finger pads start ~115 mm behind the tip, ~10.2 mm off the pen axis: at 114 mm only
    # their edge touches (told from the 9 mm barrel by the distance to the axis); at 117 mm more.
    for depth, gripper_touches in ((0.002, False), (0.05, False), (0.114, True), (0.117, True)):
        # A board whose front face is `depth` behind the tip along the pen, facing the pen.
        board = BaxterPipeline(BaxterParams(board={"center": (tip - depth * axis).tolist(), "normal": (-axis).tolist(),
                                                   "up": [0.0, 0.0, 1.0]})).board(SIZE)
        with SimWorld(be.world_config(0.0015), board) as w:
            w.reset_arm(q0)
            w.step()  # contact forces come from the solver
            force, others = w.contacts()
        assert force > 0.0
        assert others == (["right_wrist (gripper or fingers)"] if gripper_touches else []), (depth, others)


def test_a_board_through_the_body_is_refused_before_the_simulation():
    """The torso, head and other arm are one static base body; PyBullet reports no contacts
    between static bodies, so the world refuses a board that cuts into it when it is built."""
    pipe = BaxterPipeline(BaxterParams(board={"center": [0.05, 0.0, 0.3], "normal": [-1, 0, 0], "up": [0, 0, 1]}))
    with pytest.raises(PlanningError, match=r"board cuts into the robot's fixed base \(for Baxter: torso"):
        with SimWorld(BaxterSimBackend().world_config(0.0015), pipe.board(SIZE)):
            pass


def test_a_missing_urdf_or_mesh_names_the_path_and_the_package(tmp_path):
    ch = baxter_chain("right")
    mount = ((0.0, 0.0, 0.12), (0.0, 0.0, 1.0))
    with pytest.raises(PluginError, match=r"no URDF at .*nothing\.urdf: install example-robot-data"):
        prepared_urdf(dataclasses.replace(ch, urdf=tmp_path / "nothing.urdf"), *mount, 0.001)
    copy = tmp_path / "baxter.urdf"
    shutil.copy(ch.urdf, copy)
    with pytest.raises(PluginError, match=r"names the mesh .*\.DAE, which does not exist: reinstall example-robot-data"):
        prepared_urdf(dataclasses.replace(ch, urdf=copy, share=tmp_path), *mount, 0.001)


def test_ink_is_deposited_only_where_the_tip_touches():
    size = (0.4, 0.3)
    ink = InkGrid(size, 0.002)
    xs = np.linspace(0.05, 0.35, 300)
    for x in xs:
        ink.add((x, 0.15), on=x < 0.2)
    img = ink.flush()
    col = lambda x: int(x / size[0] * ink.W)  # noqa: E731
    row = ink.H // 2
    assert img[row, col(0.1)] < 64 and img[row, col(0.3)] == 255
    assert ink.steps_on == int((xs < 0.2).sum())
    # Line width is the pen's: about 2 mm = 2.5 px at this resolution.
    dark = (img[:, col(0.1)] < 128).sum()
    assert 2 <= dark <= 4


@pytest.mark.parametrize("px_per_pen", [2.0, 2.5, 3.072, 3.2, 3.5, 4.0])  # 3.072, 3.2: the arm profiles'
def test_the_simulated_line_is_the_pens_width(px_per_pen):
    """ink.png's lines are the pen's width (OpenCV alone draws odd widths only: 13 px for a
    pen of 12.3 on a 4× grid, 15 for 12.8)."""
    L, W = 0.1, 512
    w = px_per_pen * L / W
    ink = InkGrid((L, L), w, W)
    for x in np.linspace(0.02, 0.08, 200):
        ink.add((x, 0.05 + 0.05 * (x - 0.02)), on=True)
    dark = ink.density.sum() * (L / W) ** 2
    drawn = w * np.hypot(0.06, 0.003) + np.pi * w * w / 4  # the line and its round ends
    assert dark == pytest.approx(drawn, rel=0.07 if px_per_pen == 2.0 else 0.04)


def _face_likeness(run: Path, n: int = 128, sigma: float = 1.0) -> float:
    """Correlation of ink and target over the portrait's face (below the hairline, between the
    ears) at 128 px across the face: eyes, nose and mouth, which the whole-canvas likeness at
    64 px hardly sees. Box in fractions of the portrait's width and the canvas height."""
    tgt = 1.0 - cv2.imread(str(run / "target.png"), cv2.IMREAD_GRAYSCALE) / 255.0
    ink = 1.0 - cv2.imread(str(run / "ink.png"), cv2.IMREAD_GRAYSCALE) / 255.0
    ink = cv2.resize(ink, (tgt.shape[1], tgt.shape[0]), interpolation=cv2.INTER_AREA)
    cols = np.flatnonzero((tgt > 0.1).mean(axis=0) > 0.05)  # the portrait's columns
    x0, W, H = cols[0], cols[-1] - cols[0], tgt.shape[0]

    def face(img):
        img = img[int(0.4 * H):int(0.85 * H), int(x0 + 0.2 * W):int(x0 + 0.8 * W)]
        h = round(n * img.shape[0] / img.shape[1])
        return cv2.GaussianBlur(cv2.resize(img, (n, h), interpolation=cv2.INTER_AREA), (0, 0), sigma).ravel()

    return float(np.corrcoef(face(ink), face(tgt))[0, 1])


def test_the_default_command_draws_a_face(tmp_path, run_cli, check_run):
    """`ergoframe draw --robot baxter_sim`, nothing else: the portrait in simulated ink, with the
    face's features. The former default (180 s, 1.5 mm marker, a head of hair with no face)
    scored 0.51 on the face likeness; this one (1.5 mm marker, 240 s) 0.80 (the canvas default's
    drawing.png: 0.95)."""
    out = tmp_path / "run"
    code, stdout, err = run_cli("draw", "--robot", "baxter_sim", "--quiet", "--out", out)
    assert code == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["source"] == "sample:portrait" and s["warnings"] == []
    assert s["pen_on_board_share"] > 0.99 and s["ink_likeness"] > 0.9
    assert _face_likeness(out) > 0.7
    got = check_run(out)
    assert abs(got["metric_recomputed"] - s["metric_final"]) <= 0.03 * s["metric_final"]


def test_quiet_prints_only_the_run_directory(tmp_path):
    """With --quiet the stdout is the run directory alone (`RUN=$(ergoframe draw … -q)` works)
    and PyBullet's C++ banner ("pybullet build time: …", written to fd 2 on import) is gone."""
    import subprocess
    import sys

    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "ergoframe", "draw", "--robot", "baxter_sim", "--text", "N",
                        "--duration", "2", "-K", "10", "--quiet", "--out", str(out)],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout == f"{out}\n", r.stdout
    assert "pybullet" not in r.stderr, r.stderr


def test_the_left_arm_tip_agrees_with_pinocchio_too():
    """The pen is merged into <side>_wrist; its fixed offset must hold for either arm."""
    left = dict(arm="left", board={"center": [0.82, 0.70, 0.25], "normal": [-1, 0, 0], "up": [0, 0, 1]},
                start_posture=[1.01, -0.69, -0.56, 2.13, 1.50, -1.13, 0.17])
    pipe = BaxterPipeline(BaxterParams(**left))
    rng = np.random.default_rng(2)
    lo, hi = pipe.limits.lower, pipe.limits.upper
    with SimWorld(BaxterSimBackend(**left).world_config(0.0015), pipe.board(SIZE)) as w:
        for _ in range(3):
            q = lo + (hi - lo) * rng.uniform(0.2, 0.8, 7)
            w.reset_arm(q)
            tip, axis = pipe.arm.fk(q)
            assert np.linalg.norm(w.tip() - tip) < 1e-6 and np.linalg.norm(w.pen_axis() - axis) < 1e-6
