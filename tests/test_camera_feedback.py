"""``--feedback camera`` on baxter_sim, with the real PyBullet, Pinocchio and Ruckig: the plan
carried out a piece at a time on one simulation, the camera image rectified into canvas
coordinates, and what the run reports is what the camera watched."""
from __future__ import annotations

import inspect
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from ergoframe.basis import Basis
from ergoframe.draw import draw
from ergoframe.errors import PlanningError
from ergoframe.interfaces import Job, Observer, Plan, Problem
from ergoframe.profile import build, load_profile
from ergoframe.run import RunDir, read_csv
from ergoframe.target import Target, render_text
from ergoframe_plugins.backends.arm.planning import PHASES
from ergoframe_plugins.backends.arm_sim.camera import CameraObserver

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "robots" / "baxter_sim.yaml"
DT = 0.01
SPEED = 0.12  # m/s along the test pattern


def _segment(a, b) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / (SPEED * DT))) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def pattern(size) -> tuple[np.ndarray, np.ndarray]:
    """A known drawing: a square (one stroke), a pen-up travel, a bar near the top-left of the
    canvas (a second stroke): not symmetric, so a flipped rectification would show."""
    Lx, Ly = size
    x0, x1, y0, y1 = 0.3 * Lx, 0.7 * Lx, 0.25 * Ly, 0.6 * Ly
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
    square = np.vstack([_segment(a, b)[(0 if i == 0 else 1):] for i, (a, b) in enumerate(zip(corners, corners[1:]))])
    travel = _segment(square[-1], (0.15 * Lx, 0.85 * Ly))[1:-1]
    bar = _segment((0.15 * Lx, 0.85 * Ly), (0.5 * Lx, 0.85 * Ly))
    xy = np.vstack([square, travel, bar])
    down = np.r_[np.ones(len(square), bool), np.zeros(len(travel), bool), np.ones(len(bar), bool)]
    return xy, down


def make_job(**backend_params):
    prof = load_profile("baxter_sim")
    size = prof.size
    target = Target.from_grey(render_text("N", aspect=size[0] / size[1]), size, "text:N", "auto")
    basis = Basis(10, size)
    xy, down = pattern(size)
    t = np.arange(len(xy)) * DT
    dyn = build("dynamics", "single_integrator", prof)
    problem = Problem(basis=basis, phik=target.phi_k(basis), duration=t[-1], dt=DT, x0=np.r_[xy[0]])
    job = Job(profile=prof, target=target, problem=problem, controller="test pattern", dynamics=dyn)
    plan = Plan(t=t, x=xy.copy(), u=np.zeros_like(xy), pen=xy, pen_down=down)
    backend = build("backend", "baxter_sim", prof, backend_params or None)
    return backend, job, plan


def execute(backend, job, plan, out: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with RunDir(out) as run:
            ex = backend.execute(plan, job, run)
    return ex


def ink_of(run: Path) -> np.ndarray:
    return 1.0 - cv2.imread(str(run / "ink.png"), cv2.IMREAD_GRAYSCALE) / 255.0


@pytest.fixture(scope="module")
def watched(tmp_path_factory):
    """The pattern drawn once in one go and once observed in pieces (a boundary inside each
    stroke, one inside the pen-up travel, one at the end of the square), then finished."""
    tmp = tmp_path_factory.mktemp("camera")
    backend, job, plan = make_job()
    execute(backend, job, plan, tmp / "once")
    backend, job, plan = make_job(frames=4)
    job.observer = obs = backend.observer(job, None)
    n_square = int(np.argmin(plan.pen_down))
    n_bar = len(plan.t) - int(np.argmax(plan.pen_down[::-1] == 0))
    cuts = [n_square // 3, n_square, (n_square + n_bar) // 2, (n_bar + len(plan.t)) // 2, len(plan.t)]
    seen = [obs.observe(plan, c) for c in cuts]
    ink_before = obs.sim.ink.density.copy()
    ticks_before = sum(len(r.t) for r in obs.results)
    ex = execute(backend, job, plan, tmp / "pieces")
    return {"tmp": tmp, "obs": obs, "plan": plan, "seen": seen, "cuts": cuts, "ex": ex,
            "ink_before": ink_before, "ticks_before": ticks_before}


def test_the_backend_offers_a_camera_and_the_observer_is_one():
    backend, job, _ = make_job()
    obs = backend.observer(job, None)
    assert isinstance(obs, Observer) and isinstance(obs, CameraObserver)
    assert obs.world is None  # nothing is built until the first observation


def test_the_rectified_camera_shows_the_simulated_ink(watched):
    """What the camera sees, rectified into canvas coordinates, agrees with the ink the
    simulated tip left (ink.png), area-averaged to the rectified resolution."""
    d = watched["seen"][-1]
    ink = ink_of(watched["tmp"] / "pieces")
    H, W = d.shape
    assert 0.0 <= d.min() and d.max() <= 1.0 and np.isfinite(d).all()
    assert abs(W / H - ink.shape[1] / ink.shape[0]) < 0.02  # the canvas's aspect
    ref = cv2.resize(ink, (W, H), interpolation=cv2.INTER_AREA)
    assert np.corrcoef(d.ravel(), ref.ravel())[0, 1] > 0.9
    # The camera's two resamplings (ink → image → canvas) spread a line over about a pixel:
    # compared after a 1 px blur, ink misplaced by 2 px gives 0.63 and 0.6 × the mean.
    a, b = (cv2.GaussianBlur(x.astype(np.float32), (0, 0), 1.0) for x in (d, ref))
    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.98
    assert np.abs(a - b).mean() < 0.25 * b.mean()
    assert abs(d.sum() / ref.sum() - 1.0) < 0.1  # the same amount of ink
    # Where the pattern is: the bar near the top-left (row 0 is the canvas's top), the square below.
    rows = d.mean(axis=1)
    bar_row = 0.15 * H
    assert abs(int(np.argmax(rows[: H // 3])) - bar_row) <= 1.5
    cols = d[H // 3:].mean(axis=0)  # below the bar: the square's two vertical sides
    left, right = int(np.argmax(cols[: W // 2])), W // 2 + int(np.argmax(cols[W // 2:]))
    assert abs(left - 0.3 * W) <= 1.5 and abs(right - 0.7 * W) <= 1.5


def test_each_observation_sees_the_ink_so_far(watched):
    """Darkness only grows as the pen draws on; the first observation holds part of the square
    only, the one after the travel no more than the one before it."""
    s = [x.sum() for x in watched["seen"]]
    assert 0 < s[0] < 0.6 * s[1]
    assert abs(s[2] - s[1]) < 0.05 * s[1]  # the travel leaves no ink
    assert s[3] > s[2] and s[4] > s[3]
    assert len(watched["obs"].observe_ms) == len(watched["cuts"])


def test_observing_in_pieces_leaves_the_same_ink_as_one_execution(watched):
    a, b = ink_of(watched["tmp"] / "once"), ink_of(watched["tmp"] / "pieces")
    assert a.shape == b.shape
    assert np.abs(a - b).mean() < 0.05 * a.mean()
    small = [cv2.resize(x, (64, round(64 * x.shape[0] / x.shape[1])), interpolation=cv2.INTER_AREA) for x in (a, b)]
    assert np.corrcoef(small[0].ravel(), small[1].ravel())[0, 1] > 0.99
    s = watched["ex"].summary
    assert s["strokes"] == 2 and s["pen_lifts"] == 1
    assert s["warnings"] == []
    assert s["sim_tracking_rms_mm"] < 1.0 and s["pen_on_board_share"] > 0.97


def test_execute_after_observation_does_not_redraw(watched):
    """The whole plan was observed: execute only lifts the pen and returns, on the same
    simulation, and writes the ink the camera watched."""
    obs, plan = watched["obs"], watched["plan"]
    after = ink_of(watched["tmp"] / "pieces")
    # New ink only where the pen lifts off the last sample drawn (the tip touches for its
    # first millimetre up): within 1 mm of it.
    changed = np.argwhere(np.abs(after - watched["ink_before"]) > 1e-6)
    H, W = after.shape
    size = obs.job.size
    last = plan.pen[np.flatnonzero(plan.pen_down)[-1]]
    px = np.array([last[0] / size[0] * W, (1 - last[1] / size[1]) * H])
    if len(changed):
        dist_mm = np.hypot(changed[:, 1] + 0.5 - px[0], changed[:, 0] + 0.5 - px[1]) * size[0] / W * 1e3
        assert dist_mm.max() < 1.0, dist_mm.max()
    joints = read_csv(watched["tmp"] / "pieces" / "joints.csv")
    phase = joints["phase"].astype(int)
    # One approach at the start, one return at the end: nothing was drawn twice.
    for name in ("approach", "return"):
        ticks = np.flatnonzero(phase == PHASES.index(name))
        assert len(ticks) and np.all(np.diff(ticks) == 1), name
    last = len(obs.results[-1].t)
    assert len(phase) == watched["ticks_before"] + last
    assert set(phase[-last:]) <= {PHASES.index("pen_up"), PHASES.index("return")}
    # animation.gif: what the camera read, at 4 of the observations
    from PIL import Image

    with Image.open(watched["tmp"] / "pieces" / "animation.gif") as gif:
        assert gif.n_frames == 4 and gif.size == obs.last_picture.shape[1::-1]
    cf = watched["ex"].summary["camera_feedback"]
    assert cf["observations"] == len(watched["cuts"]) and cf["pieces"] == len(obs.results)
    assert obs.world is None  # the simulation is closed once the run is written


def test_a_plan_that_rewrites_what_is_drawn_is_refused(tmp_path):
    backend, job, plan = make_job()
    obs = backend.observer(job, None)
    obs.observe(plan, 40)
    changed = Plan(t=plan.t, x=plan.x, u=plan.u, pen=plan.pen.copy(), pen_down=plan.pen_down)
    changed.pen[10] += 0.01
    with pytest.raises(PlanningError, match="already drawn"):
        obs.observe(changed, 80)
    obs.close()


def test_an_unreachable_canvas_is_refused_before_anything_moves(tmp_path):
    backend, job, plan = make_job(board={"center": [1.6, -0.7, 0.25], "normal": [-1, 0, 0], "up": [0, 0, 1]})
    obs = backend.observer(job, None)
    with pytest.raises(PlanningError, match="out of reach of the arm") as exc:
        obs.observe(plan, 50)
    assert "\n" not in str(exc.value) and "camera feedback replans anywhere on the canvas" in str(exc.value)
    assert obs.world is None


def test_a_camera_that_does_not_see_the_whole_area_is_refused():
    backend, job, plan = make_job(camera={"eye": [0.05, -1.15, 0.62], "target": [0.74, -0.66, 0.25], "fov": 12})
    obs = backend.observer(job, None)
    with pytest.raises(PlanningError, match="not wholly in the camera's picture") as exc:
        obs.observe(plan, 50)
    assert "\n" not in str(exc.value)
    assert obs.world is None and obs.chunks.done == 0  # nothing moved, the world is closed


# -- the controller's feedback (the core's --feedback, from the ink branch) -----------------
HAS_FEEDBACK = "feedback" in inspect.signature(draw).parameters


def tone_error(run: Path, darkest: float, n: int = 64, sigma: float = 1.5) -> float:
    """Mean |ink's darkness − the tone the controller aims at| (darkest × the target's density),
    both from the run's files, area-averaged to ``n`` px wide and blurred by ``sigma`` px (the
    scale of ink_likeness)."""
    ink, target = ink_of(run), 1.0 - cv2.imread(str(run / "target.png"), cv2.IMREAD_GRAYSCALE) / 255.0
    H = round(n * ink.shape[0] / ink.shape[1])

    def small(a):
        return cv2.GaussianBlur(cv2.resize(a, (n, H), interpolation=cv2.INTER_AREA), (0, 0), sigma)

    return float(np.abs(small(ink) - darkest * small(target)).mean())


@pytest.mark.skipif(not HAS_FEEDBACK, reason="needs the core's --feedback option (the ink branch's draw.py)")
def test_camera_feedback_reduces_the_inks_error_against_open_loop(tmp_path):
    """The same drawing, the same drawing time, open loop and replanned from the camera: the
    ink's tone error against the target (ink.png against the target's tones at the
    controller's darkest, both from the run's files) is lower with the camera.

    The simulated pen leaves a line half as wide as the profile says (a worn or lightly
    pressed marker): the open-loop plan counts ink that is not on the board, and lifts the
    pen over regions it believes done; the camera sees them light and keeps drawing there.
    A 10 × 12 cm canvas and a 3 mm marker, so 20 s of drawing lays about the ink the target
    asks for (on the default sheet it would take minutes). Lifts cost nothing here, so where
    the pen goes down follows the belief of the ink; with a lift of Baxter's 3 cm (1.2 s) the pen stays
    down through most gaps and the camera's gain shrinks to a few per cent (docs/baxter.md)."""
    data = yaml.safe_load(PROFILE.read_text())
    data["canvas"] = {"width": 0.10, "height": 0.12}
    data["pen"]["width"] = 0.003
    data["pen"]["lift_seconds"] = 0.0
    data["backend"]["params"]["ink_width"] = 0.5 * data["pen"]["width"]
    prof = tmp_path / "worn_marker.yaml"
    prof.write_text(yaml.safe_dump(data))
    err, laid = {}, {}
    for fb in ("none", "camera"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = draw(prof, text="N", duration=20.0, coefficients=20, feedback=fb, out=tmp_path / fb)
        s = res.summary
        assert s["feedback"] == fb and s["duration"] == 20.0 and s["warnings"] == []
        err[fb] = tone_error(res.out, s["controller_params"]["darkest"])
        laid[fb] = float(ink_of(res.out).mean())
    assert s["camera_feedback"]["observations"] >= 20  # every replan period of 1 s, and the end
    assert laid["camera"] > laid["none"], laid  # it saw the ink missing and drew it
    assert err["camera"] < 0.95 * err["none"], err
