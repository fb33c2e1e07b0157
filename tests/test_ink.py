"""The ink model (ergoframe.ink) and ink-true CFEC: tone of overlapping lines, the pen's width,
pen lifts, feedback from the drawing so far (issue 13)."""
import json

import cv2
import numpy as np
import pytest

from ergoframe import render
from ergoframe.basis import Basis
from ergoframe.draw import draw
from ergoframe.ink import (ComputedObserver, InkGrid, LiftRule, Pen, coverage, fit_budget, footprint_factors,
                           ink_darkness, lift_along, tone, with_ink_metric)
from ergoframe.interfaces import Observer, Plan, Problem
from ergoframe.profile import build, load_profile
from ergoframe.target import Target


# -- the tone model --------------------------------------------------------------------------
def test_tone_and_coverage_are_inverse():
    t = np.linspace(0, 0.99, 50)
    assert np.allclose(tone(coverage(t)), t)
    assert tone(0.0) == 0.0 and np.isclose(tone(1.0), 1 - np.exp(-1))


@pytest.mark.parametrize("px_per_pen", [1.0, 2.0, 2.5, 3.07, 8.0])
def test_a_rendered_line_is_the_pens_width(px_per_pen):
    """drawing.png and the scorecard see the pen's real width, also at the two or three pixels
    per pen drawing.png has (OpenCV alone draws 3 px for a 2 px pen, 5 px for 3 px)."""
    L, px = 0.1, 512
    w = px_per_pen * L / px
    xy = np.array([[0.02, 0.05], [0.08, 0.053]])
    dark = (1 - render.ink(xy, (L, L), w, px) / 255.0).sum() * (L / px) ** 2
    drawn = w * np.hypot(0.06, 0.003) + np.pi * w * w / 4  # the line and its round ends
    assert dark == pytest.approx(drawn, rel=0.05)


@pytest.mark.parametrize("c", [0.3, 1.0, 2.5])
def test_random_lines_darken_as_one_minus_exp_of_coverage(c):
    """Opaque lines (render.ink, as the scorecard draws them) dropped at random with coverage c
    (length × width ÷ area) leave 1 − e^(−c) of the paper dark: saturating, not linear in c."""
    rng = np.random.default_rng(1)
    L, w, px = 0.04, 0.0004, 800  # the pen 8 px wide
    one = render.ink(np.array([[0.01, 0.02], [0.03, 0.02]]), (L, L), w, px)  # one line: its real width
    w_eff = (1 - one / 255.0).sum() * (L / px) ** 2 / 0.02
    inner = slice(px // 4, 3 * px // 4)  # lines start anywhere on the canvas; judge the middle
    seg = 0.004
    n = int(round(c * L * L / (w_eff * seg)))
    xy = []
    for _ in range(n):
        p = rng.uniform(0, L, 2)
        a = rng.uniform(0, np.pi)
        xy += [p, p + seg * np.array([np.cos(a), np.sin(a)])]
    xy = np.array(xy)
    # one stroke per line: a pen-up sample after each
    path = np.repeat(xy, [1, 2] * n, axis=0)
    pd = np.tile([True, True, False], n)
    ink = render.ink(path, (L, L), w, px, pen_down=pd)
    dark = float((1 - ink[inner, inner] / 255.0).mean())
    assert abs(dark - tone(c)) < 0.05, (dark, tone(c))
    if c > 2:
        assert dark < 0.8 * c  # far from linear


def test_grid_keeps_the_ink_of_a_path():
    g = InkGrid((0.1, 0.08), 0.0005)
    t = np.linspace(0, 6, 400)
    xy = np.c_[0.05 + 0.03 * np.cos(t), 0.04 + 0.02 * np.sin(2 * t)]
    g.add(xy, None)
    length = np.hypot(*np.diff(xy, axis=0).T).sum()
    assert np.isclose(g.cov.sum() * g.cell_area, length * 0.0005, rtol=1e-9)
    down = np.ones(len(xy), bool)
    down[100:200] = False  # pen up: no ink along those segments
    h = InkGrid((0.1, 0.08), 0.0005)
    h.add(xy, down)
    inked = np.hypot(*np.diff(xy, axis=0).T)[down[1:] & down[:-1]].sum()
    assert np.isclose(h.cov.sum() * h.cell_area, inked * 0.0005, rtol=1e-9)


def test_footprint_factors():
    b = Basis(50, (0.2, 0.2))
    assert with_ink_metric(Problem(b, np.ones((50, 50)), 1.0, 0.1, np.zeros(2)), 0.0).basis is b
    g = footprint_factors(b, 0.004)
    assert g[0, 0] == 1.0 and np.all(np.diff(g[:20, 0]) < 0) and g.min() > 0
    assert np.all(footprint_factors(b, 0.0002) > 0.99)  # a fine pen is nearly a point
    p = with_ink_metric(Problem(b, np.ones((50, 50)), 1.0, 0.1, np.zeros(2)), 0.004)
    assert np.allclose(p.basis.lam, b.lam * g * g) and np.allclose(p.phik, 1.0 / g)
    assert p.basis is not b and np.array_equal(b.lam, Basis(50, (0.2, 0.2)).lam)  # the original untouched


# -- ink-true CFEC on a small canvas -----------------------------------------------------------
SIZE = (0.05, 0.05)


def _disc_target():
    yy, xx = np.mgrid[0:256, 0:256]
    grey = np.where((xx - 128) ** 2 + (yy - 128) ** 2 < 80 ** 2, 0.3, 1.0)
    grey[100:150, 60:200] = 0.0
    return Target.from_grey(grey, SIZE, "disc")


def _plan(width, observe=None, duration=20.0, target=None):
    prof = load_profile("canvas")
    dyn = build("dynamics", "single_integrator", prof)
    ctl = build("controller", "cfec", prof)
    tgt = target or _disc_target()
    basis = Basis(30, SIZE)
    pb = Problem(basis=basis, phik=tgt.phi_k(basis), duration=duration, dt=0.002,
                 x0=dyn.initial_state(np.array([0.025, 0.025])), target=tgt.density, ink=Pen(width=width))
    pb.observe = observe
    return ctl.plan(pb, dyn), tgt


def _inked_length(plan):
    d = plan.pen_down
    return float(np.hypot(*np.diff(plan.pen, axis=0).T)[d[1:] & d[:-1]].sum())


def _tone_error(dark, tgt, width):
    g = InkGrid(SIZE, width)
    return float(np.abs(dark - 0.85 * g.resample(tgt.density)).mean())


def test_a_pen_twice_as_wide_leaves_less_path_for_the_same_tone():
    thin, tgt = _plan(0.00025)
    wide, _ = _plan(0.0005)
    w = InkGrid(SIZE, 0.00025).shape[1]  # the same grid for both
    d_thin = ink_darkness(thin.pen, thin.pen_down, SIZE, 0.00025, w)
    d_wide = ink_darkness(wide.pen, wide.pen_down, SIZE, 0.0005, w)
    assert _inked_length(wide) < 0.65 * _inked_length(thin)
    assert abs(d_wide.mean() - d_thin.mean()) < 0.03


def test_computed_feedback_reduces_the_ink_error_against_open_loop():
    width = 0.00025
    closed, tgt = _plan(width, ComputedObserver(SIZE, width).observe)
    opened, _ = _plan(width, None)
    err = [_tone_error(ink_darkness(p.pen, p.pen_down, SIZE, width, InkGrid(SIZE, width).shape[1]), tgt, width)
           for p in (closed, opened)]
    assert closed.info["replans"] > 10 and opened.info["replans"] == 0
    assert err[0] < err[1], err


class _FaintPen(Observer):
    """A pen that leaves half the ink the model says: what a camera would see."""

    def __init__(self, width):
        self.model = ComputedObserver(SIZE, width)

    def observe(self, plan, upto):
        return tone(0.5 * coverage(self.model.observe(plan, upto)))


def test_observed_feedback_makes_up_for_a_faint_pen():
    width = 0.00025
    closed, tgt = _plan(width, _FaintPen(width).observe)
    opened, _ = _plan(width, None)
    n = InkGrid(SIZE, width).shape[1]

    def seen(p):  # the faint pen's real ink
        return tone(0.5 * coverage(ink_darkness(p.pen, p.pen_down, SIZE, width, n)))

    assert _tone_error(seen(closed), tgt, width) < 0.7 * _tone_error(seen(opened), tgt, width)
    assert _inked_length(closed) > 1.3 * _inked_length(opened)  # it drew more to make up


def test_observer_is_called_with_the_plan_so_far_and_finishes_it():
    width = 0.00025
    calls = []
    obs = ComputedObserver(SIZE, width)

    def observe(plan, upto):
        calls.append(upto)
        return obs.observe(plan, upto)

    plan, _ = _plan(width, observe, duration=5.0)
    assert calls == sorted(calls) and calls[-1] == len(plan.t)
    final = ink_darkness(plan.pen, plan.pen_down, SIZE, width)
    assert np.allclose(obs.grid.darkness(), final)


# -- through draw ------------------------------------------------------------------------------
def _grey_background_portrait(path):
    """A face on a mid-grey studio background (not removed by the auto contrast step)."""
    g = np.full((400, 320), 0.45)
    cv2.ellipse(g, (160, 140), (95, 70), 0, 180, 360, 0.12, -1)  # hair
    cv2.rectangle(g, (40, 330), (280, 400), 0.2, -1)  # jacket
    cv2.ellipse(g, (160, 200), (80, 105), 0, 0, 360, 0.88, -1)  # face
    for x in (128, 192):
        cv2.ellipse(g, (x, 180), (15, 8), 0, 0, 360, 0.1, -1)  # eyes
    cv2.line(g, (160, 190), (152, 240), 0.35, 4)  # nose
    cv2.ellipse(g, (160, 262), (28, 9), 0, 0, 360, 0.2, -1)  # mouth
    cv2.imwrite(str(path), np.round(g * 255).astype(np.uint8))


STRUCTURE_BOUND = 0.2  # measured 0.26 (ink) against 0.11 (the point pen of main) at 40 s


def test_a_portrait_on_a_mid_grey_background_keeps_its_structure(tmp_path, check_run):
    img = tmp_path / "portrait.png"
    _grey_background_portrait(img)
    res = draw("canvas", image=img, duration=40, out=tmp_path / "run")
    card = res.summary["scorecard"]
    assert card["structure_256"] > STRUCTURE_BOUND, card["structure_256"]
    assert res.summary["ink"] is True and res.summary["feedback"] == "computed"
    assert card["pen_lifts"] > 10
    check_run(res.out)
    old = draw("canvas", image=img, duration=40, ink=False, out=tmp_path / "old").summary["scorecard"]
    assert old["structure_256"] < STRUCTURE_BOUND  # the point pen's scribble does not reach it


def _ink_on_white(run):
    target = cv2.imread(str(run / "target.png"), cv2.IMREAD_GRAYSCALE)
    ink = cv2.imread(str(run / "drawing.png"), cv2.IMREAD_GRAYSCALE)
    white = cv2.resize((target == 255).astype(np.uint8), ink.shape[::-1], interpolation=cv2.INTER_NEAREST)
    summary = json.loads((run / "summary.json").read_text())
    px = 0.002 / (summary["canvas"]["width"] / ink.shape[1])  # 2 mm: a step and the pen's half width
    white = cv2.erode(white, np.ones((2 * round(px) + 1,) * 2, np.uint8)).astype(bool)
    return int((ink[white] < 128).sum()), int(white.sum())


@pytest.mark.parametrize("controller, duration", [("cfec", 20), ("eisac", 20), ("pto", 8)])  # PTO plans slowly
def test_with_lifts_no_ink_falls_where_the_target_is_white(tmp_path, controller, duration):
    """CFEC lifts the pen as it plans; E-iSAC and PTO get the same decision along their path."""
    res = draw("canvas", text="N", controller=controller, duration=duration, out=tmp_path / "ink")
    dark, white = _ink_on_white(res.out)
    assert white > 100_000 and dark == 0
    assert res.summary["scorecard"]["pen_lifts"] > 10
    old = draw("canvas", text="N", controller=controller, duration=duration, ink=False, out=tmp_path / "old")
    assert _ink_on_white(old.out)[0] > 1000  # one continuous stroke crosses the white


def test_fit_contain_margins_get_no_ink(tmp_path):
    img = tmp_path / "wide.png"
    _grey_background_portrait(img)
    wide = cv2.resize(cv2.imread(str(img), 0), (640, 240))
    cv2.imwrite(str(img), wide)  # wider than the canvas: white margins above and below
    res = draw("canvas", image=img, duration=20, fit="contain", out=tmp_path / "run")
    assert _ink_on_white(res.out)[0] == 0


def test_other_controllers_draw_with_the_footprint_and_no_feedback(tmp_path):
    res = draw("canvas", text="N", controller="eisac", duration=2, out=tmp_path / "e")
    assert res.summary["ink"] is True and res.summary["feedback"] == "none"
    assert res.summary["plan_info"]["lifted_after_planning"] is True


def test_eisac_with_lifts_keeps_a_grey_background_portraits_structure(tmp_path):
    """E-iSAC's path, the pen lowered where ink is still owed: the face is no longer crossed by
    the one line (point pen 0.30 → 0.62 on the built-in portrait at the canvas defaults)."""
    img = tmp_path / "portrait.png"
    _grey_background_portrait(img)
    res = draw("canvas", image=img, controller="eisac", duration=40, out=tmp_path / "run")
    card = res.summary["scorecard"]
    assert card["structure_256"] > STRUCTURE_BOUND and card["pen_lifts"] > 10, card
    old = draw("canvas", image=img, controller="eisac", duration=40, ink=False, out=tmp_path / "old")
    assert old.summary["scorecard"]["structure_256"] < STRUCTURE_BOUND


def test_lift_along_follows_the_owed_ink_with_hysteresis_and_the_lift_cost():
    """A path crossing a dark band on white, back and forth: the pen is down on the band only,
    goes up once the band is covered, and a dearer lift draws short gaps through."""
    size = (0.1, 0.1)
    target = np.full((100, 100), 0.02)  # paper with a trace of grey: a gap over it is not white
    target[:, 40:60] = 1.0  # a dark vertical band in the middle
    x = 0.05 + 0.045 * np.sin(np.linspace(0, 40 * np.pi, 8001))  # 20 crossings of the canvas
    y = np.linspace(0.01, 0.09, 8001)
    plan = Plan(t=np.arange(8001) * 0.01, x=np.c_[x, y], u=np.zeros((8001, 2)), pen=np.c_[x, y])
    rule = LiftRule(flatten=0.0)  # tones as they are: fading the trace of grey would make it white
    down = lift_along(plan, target, size, Pen(width=0.0005), rule).pen_down
    on_band = (x > 0.041) & (x < 0.059)
    off_band = (x < 0.039) | (x > 0.061)
    assert not down[off_band].any() and down[on_band].mean() > 0.5
    assert (np.diff(down.astype(int)) == 1).sum() <= 2 * 20 + 1  # no bobbing within a crossing
    dear = lift_along(plan, target, size, Pen(width=0.0005, lift_length=0.5), rule).pen_down
    assert (np.diff(dear.astype(int)) == 1).sum() < (np.diff(down.astype(int)) == 1).sum()


def test_a_short_gap_over_light_target_is_lifted_over_from_through_tone():
    """A dear lift draws a short gap through, but not where the target is lighter than
    ``through_tone``: there a line would be a dark stroke across light paper."""
    size = (0.1, 0.1)
    target = np.full((100, 100), 0.2)  # light grey paper: a gap over it is not white
    target[:, 40:60] = 1.0
    x = 0.05 + 0.045 * np.sin(np.linspace(0, 40 * np.pi, 8001))
    y = np.linspace(0.01, 0.09, 8001)
    plan = Plan(t=np.arange(8001) * 0.01, x=np.c_[x, y], u=np.zeros((8001, 2)), pen=np.c_[x, y])
    pen = Pen(width=0.0005, lift_length=0.5)
    off_band = (x < 0.039) | (x > 0.061)
    through = lift_along(plan, target, size, pen, LiftRule(flatten=0.0)).pen_down
    assert through[off_band].mean() > 0.5  # drawn through the light grey
    lifted = lift_along(plan, target, size, pen, LiftRule(flatten=0.0, through_tone=0.3)).pen_down
    assert not lifted[off_band].any()  # tone asked there ≈ 0.85 · 0.2 < 0.3: lifted over
    kept = lift_along(plan, target, size, pen, LiftRule(flatten=0.0, through_tone=0.1)).pen_down
    assert np.array_equal(kept, through)  # darker than 0.1 all along: drawn through as before


def test_cfec_lifts_over_light_gaps_between_features_with_through_tone():
    """Two dark bars 6 mm apart on light grey, a lift as dear as 5 cm of drawing: with
    through_tone 0 CFEC draws across the grey between them, with 0.3 it lifts."""
    H = W = 200  # 5 × 5 cm canvas, 0.25 mm a pixel
    img = np.full((H, W), 0.85)  # light grey paper
    img[60:140, 70:88] = 0.0
    img[60:140, 112:130] = 0.0
    tgt = Target.from_grey(img, SIZE, "bars", contrast="none")
    prof = load_profile("canvas")
    dyn = build("dynamics", "single_integrator", prof)
    basis = Basis(30, SIZE)

    def grey_ink(through_tone):
        ctl = build("controller", "cfec", prof, {"through_tone": through_tone})
        pb = Problem(basis=basis, phik=tgt.phi_k(basis), duration=20.0, dt=0.002,
                     x0=dyn.initial_state(np.array([0.025, 0.025])), target=tgt.density,
                     ink=Pen(width=0.0005, lift_length=0.05))
        plan = ctl.plan(pb, dyn)
        dark = ink_darkness(plan.pen, plan.pen_down, SIZE, 0.0005, W)
        return float(dark[65:135, 92:108].mean())  # between the bars, 1 mm clear of them

    before, after = grey_ink(0.0), grey_ink(0.3)
    assert before > 0.2 and after < 0.05, (before, after)  # measured 0.47 and 0.0


def test_feedback_errors_are_one_line(run_cli, tmp_path):
    code, out, err = run_cli("draw", "--text", "N", "--duration", "1", "--feedback", "camera",
                             "--out", tmp_path / "c")
    assert code != 0 and "Traceback" not in err
    line = err.strip().splitlines()[-1]
    assert "--feedback" in line and "canvas" in line and "has no camera" in line
    assert not (tmp_path / "c").exists()
    code, out, err = run_cli("draw", "--text", "N", "--duration", "1", "--controller", "eisac",
                             "--feedback", "computed", "--out", tmp_path / "e")
    assert code != 0 and "does not replan" in err and "cfec" in err


def test_reproduce_setting_ignores_the_ink_model(tmp_path):
    """--no-ink gives the paper's controller: one continuous stroke, no replans."""
    res = draw("canvas", text="N", duration=5, ink=False, out=tmp_path / "p")
    assert res.summary["ink"] is False and res.summary["feedback"] == "none"
    assert "replans" not in res.summary["plan_info"] and res.summary["scorecard"]["pen_lifts"] == 0


def test_plotter_gcode_and_svg_carry_the_lifts(tmp_path):
    """The lifts reach the machine: the G-code (run through pygcode, as test_gcode does) draws
    one polyline per planned stroke and the SVG has one path per stroke; no pen-up stretch
    shorter than lift_gap × the plotter's lift length (0.25 × 0.3 s at 4000 mm/min = 5 mm) is
    lifted over unless it crosses white."""
    from ergoframe_plugins.backends.gcode import GcodeBackend
    from test_gcode import run_gcode, svg_strokes

    res = draw("plotter", text="N", duration=10, out=tmp_path / "p")
    s = res.summary
    prof = load_profile("plotter")
    prog = run_gcode((res.out / "drawing.gcode").read_text(), GcodeBackend(**prof.backend.params).params)
    ups = [e for e in prog.pen_events if e[1] == "up"]
    assert s["scorecard"]["pen_lifts"] >= 3
    assert len(prog.strokes()) == s["scorecard"]["strokes"] and len(ups) >= s["scorecard"]["pen_lifts"]
    svg = next(res.out.glob("*.svg"))
    assert len(svg_strokes(svg)[0]) == s["scorecard"]["strokes"]
    assert s["plan_info"]["lift_length_m"] == pytest.approx(0.3 * 0.0667)
    shortest = s["plan_info"]["shortest_lift_m"]
    assert shortest == pytest.approx(s["controller_params"]["lift_gap"] * 0.3 * 0.0667)
    from ergoframe.run import read_csv

    tr = read_csv(res.out / "trajectory.csv")
    xy, down = np.c_[tr["x"], tr["y"]], tr["pen"] > 0.5
    target = cv2.imread(str(res.out / "target.png"), cv2.IMREAD_GRAYSCALE)
    H, W = target.shape
    Lx, Ly = prof.size
    on_white = target[np.clip(((Ly - xy[:, 1]) / Ly * H).astype(int), 0, H - 1),
                      np.clip((xy[:, 0] / Lx * W).astype(int), 0, W - 1)] == 255
    seg = np.r_[0.0, np.hypot(*np.diff(xy, axis=0).T)]
    e = np.flatnonzero(np.diff(np.r_[0, (~down).astype(int), 0]))
    gaps = [(a, b) for a, b in zip(e[::2], e[1::2]) if a > 0 and b < len(down)]  # between two strokes
    assert len(gaps) >= s["scorecard"]["pen_lifts"] >= 3
    short = [(a, b) for a, b in gaps if seg[a:b + 1].sum() < shortest and not on_white[a:b].any()]
    assert not short


def test_a_short_budget_fades_broad_tones_before_the_features():
    """Small features darker than a broad dark field (a photo darker than the time can lay):
    flattening keeps the features near the darkest tone; without it every tone pales alike,
    the features with them. Both fit the budget; a budget that fits changes nothing."""
    H, W = 120, 100
    d = np.tile(0.6 + 0.3 * np.arange(W) / W, (H, 1))  # a broad field, darker to the right
    feature = np.zeros((H, W), bool)
    for r in (20, 55, 90):
        for c in (20, 50, 80):
            feature[r : r + 4, c : c + 4] = True  # nine 4 × 4 features, 1.2 % of the cells
    d[feature] = 1.0
    need = coverage(0.85 * d).sum()
    budget = 0.3 * need
    plain = fit_budget(d, 0.85, budget)
    flat = fit_budget(d, 0.85, budget, flatten=0.03)
    assert plain.sum() <= budget * 1.001 and flat.sum() <= budget * 1.001
    assert tone(flat[feature]).mean() > 0.75  # the features keep most of the darkest tone (0.85)
    assert tone(plain[feature]).mean() < 0.4  # ... which paling alike takes from them
    assert np.allclose(fit_budget(d, 0.85, 2 * need, flatten=0.03), coverage(0.85 * d))
