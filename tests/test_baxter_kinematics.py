"""Baxter kinematics, reachability and profile validation, on the real URDF with Pinocchio."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from ergoframe.errors import ErgoframeError, PlanningError, ProfileError, UnknownPluginError
from ergoframe.profile import load_profile
from ergoframe_plugins.backends.arm import BaxterBackend, BaxterParams, BaxterPipeline
from ergoframe_plugins.backends.arm.kinematics import urdf_limits
from ergoframe_plugins.backends.arm.params import baxter_arm, baxter_chain
from ergoframe_plugins.backends.arm.planning import pen_lift_segment
from ergoframe_plugins.backends.arm.stream import Streamer
from ergoframe_plugins.backends.arm.timing import TimeLaw

SIZE = (0.4, 0.3)


@pytest.fixture(scope="module")
def pipe():
    return BaxterPipeline(BaxterParams())


def test_urdf_limits_are_the_design_facts():
    lim = urdf_limits(baxter_chain("right"))
    np.testing.assert_allclose(lim["lower"][[0, 1, 3, 5]], [-1.70168, -2.147, -0.05, -1.570796], atol=1e-5)
    np.testing.assert_allclose(lim["upper"][[1, 3, 5]], [1.047, 2.618, 2.094], atol=1e-5)
    np.testing.assert_allclose(lim["velocity"], [1.5] * 4 + [4.0] * 3)


def test_pen_tip_is_pen_length_past_the_gripper():
    a, b = baxter_arm("right", 0.0), baxter_arm("right", 0.15)
    q = np.array([0.3, -0.5, 0.2, 1.2, -0.4, 0.9, 0.1])
    pa, za = a.fk(q)
    pb, zb = b.fk(q)
    np.testing.assert_allclose(pb - pa, 0.15 * za, atol=1e-12)
    np.testing.assert_allclose(za, zb)


def test_ik_reaches_a_grid_over_the_board_with_the_pen_normal(pipe):
    board = pipe.board(SIZE)
    gx, gy = np.meshgrid(np.linspace(0, SIZE[0], 9), np.linspace(0, SIZE[1], 7))
    xy = np.c_[gx.ravel(), gy.ravel()]
    # Grid points are far apart: each is solved to its settled (null-space converged) posture.
    Q, q = [], np.array(pipe.p.start_posture)
    for p in board.points(xy):
        s = pipe.arm.solve(p, board.axis, q, 300, settle=250)
        assert s.ok, (p, s)
        Q.append(q := s.q)
    Q = np.array(Q)
    P, Z = pipe.arm.fk_many(Q)
    assert np.linalg.norm(P - board.points(xy), axis=1).max() < 2e-5
    assert (Z @ board.axis).min() > np.cos(2e-4)
    assert pipe.arm.margins(Q).min() > 0.05  # no joint at a limit anywhere on the board


def test_left_arm_mirrors_the_right():
    right, left = baxter_arm("right", 0.1), baxter_arm("left", 0.1)
    q = np.array([0.2, -0.4, 0.1, 1.0, 0.3, 0.8, -0.2])
    pr, _ = right.fk(q)
    pl, _ = left.fk(q * np.array([-1, 1, -1, 1, -1, 1, -1]))
    np.testing.assert_allclose(pl, pr * np.array([1, -1, 1]), atol=2e-3)


def test_unreachable_board_names_the_canvas_point_and_the_fix():
    p = BaxterParams(board={"center": (1.6, -0.6, 0.25), "normal": (-1, 0, 0), "up": (0, 0, 1)})
    t = np.linspace(0, 1, 101)
    xy = np.c_[0.2 + 0.1 * t, 0.15 + 0 * t]
    with pytest.raises(PlanningError, match=r"canvas point \(0\.200, 0\.150\) m .*out of reach.*board"):
        BaxterPipeline(p).solve(t, xy, SIZE)


def test_joint_jump_is_reported_with_the_joint(pipe):
    # A canvas far larger than the arm's workspace: the IK either fails or flips posture.
    t = np.linspace(0, 4, 401)
    xy = np.c_[np.linspace(0, 1.6, 401), np.full(401, 0.6)]
    with pytest.raises(PlanningError, match=r"(right_\w\w|out of reach)"):
        pipe.solve(t, xy, (1.6, 1.2))


@pytest.mark.parametrize("params, match", [
    ({"max_acceleration": [1, 2, 3]}, r"backend\.params\.max_acceleration.*7 values"),
    ({"max_jerk": [1, 1, 1, -1, 1, 1, 1]}, r"max_jerk.*e1 = -1"),
    ({"start_posture": (0, 0, 0, 3.0, 0, 0, 0)}, r"start_posture.*right_e1 = 3 rad is outside"),
    ({"board": {"up": (-1, 0, 0)}}, r"board.*perpendicular"),
    ({"max_velocity": [2.0] * 7}, r"max_velocity.*narrow.*1\.5"),
    ({"position_limits": [[-3, 3]] * 7}, r"position_limits.*right_s0"),
    ({"control_rate": 2}, r"control_rate"),
    ({"arm": "middle"}, r"arm"),
    ({"pen_length": 0}, r"pen_length"),
    ({"colour": "red"}, r"colour.*not a known field"),
])
def test_bad_parameters_fail_at_construction_naming_the_field(params, match):
    with pytest.raises(ProfileError, match=match):
        BaxterBackend(_where="backend.params", **params)


def test_unknown_transport_lists_the_valid_ones():
    with pytest.raises(UnknownPluginError, match=r"unknown transport 'udpp'.*file, ros, udp.*Did you mean 'udp'"):
        BaxterBackend(transport={"name": "udpp"})


def test_the_speed_of_lifts_and_approaches_is_approach_speed():
    """Renamed from pen_speed (the drawing speed's name, docs/glossary.md); the core rewrites
    the old key in a profile with a deprecation message, from renamed_params."""
    assert BaxterBackend.renamed_params == {"pen_speed": "approach_speed"}
    assert "pen_speed" not in BaxterParams.model_fields
    assert BaxterBackend(approach_speed=0.04).params.approach_speed == 0.04


def test_the_shipped_profile_builds():
    prof = load_profile("baxter")
    be = BaxterBackend(_where="backend.params", **prof.backend.params)
    assert be.params.joints[0] == "right_s0" and prof.size == (0.4, 0.3)
    assert 0.002 <= prof.pen.width <= 0.003


def raster(rows: int, duration: float = 20.0, dt: float = 0.01):
    """A serpentine over the board, row by row: it ends far from where it began, so the
    warm-started IK has drifted along the arm's self-motion by its last point."""
    t = np.arange(0, duration + dt / 2, dt)
    u = t / duration * rows
    r = np.minimum(np.floor(u), rows - 1)
    f = u - r
    x = 0.02 + 0.18 * (1 - np.cos(np.pi * np.where(r % 2 == 0, f, 1 - f)))
    return t, np.c_[x, 0.02 + 0.26 * r / (rows - 1)]


def test_pen_lift_continues_from_the_drifted_drawing_posture(pipe):
    # Was: "pen lift: joint right_w0 jumps 0.318 rad": the lift's first IK solve was settled
    # to the null-space posture instead of continuing from the drawing's last one.
    t, xy = raster(rows=5)
    motion = pipe.solve(t, xy, SIZE)
    seg = {s.phase: s for s in motion.segments}
    q_end = seg["draw"].q[-1]
    end = pipe.arm.fk(q_end)[0]
    settled = pipe.arm.solve(end, motion.board.axis, q_end, 300, settle=250)
    assert settled.ok and np.abs(settled.q - q_end).max() > pipe.p.max_joint_step  # the case that flipped

    lifts = [seg["pen_up"].q,
             pen_lift_segment(pipe.arm, motion.board, pipe.limits, q_end, pipe.p.pen_lift, pipe.p.approach_speed,
                              pipe.dt).q]  # the safe-stop lift uses the same IK
    for Q in lifts:
        np.testing.assert_array_equal(Q[0], q_end)
        assert np.abs(np.diff(Q, axis=0)).sum(axis=0).max() < pipe.p.max_joint_step  # no self-motion jump
        P, Z = pipe.arm.fk_many(Q)
        cxy, height = motion.board.canvas(P)
        assert np.abs(cxy - cxy[0]).max() < 1e-4 and abs(height[-1] - pipe.p.pen_lift) < 1e-4  # straight off
        assert (Z @ motion.board.axis).min() > np.cos(2e-4)
    down = seg["pen_down"].q
    np.testing.assert_array_equal(down[-1], seg["draw"].q[0])
    assert np.abs(np.diff(down, axis=0)).sum(axis=0).max() < pipe.p.max_joint_step


def test_a_warm_solve_that_stalls_is_finished_without_flipping(pipe):
    # Was: "the drawing: joint right_s1 jumps 0.301 rad" at the raster's top-left corner: far
    # from mid-range the damped null-space pull held the residual just above tolerance, and
    # the cold-seed retry found the other posture.
    t, xy = raster(rows=6)
    motion = pipe.solve(t, xy, SIZE)
    Q = motion.segments[2].q
    assert motion.segments[2].phase == "draw" and pipe.arm.margins(Q).min() > 0.05


@pytest.mark.parametrize("module, call, match", [
    ("ruckig", lambda: Streamer(BaxterPipeline(BaxterParams()).limits, 0.01, 0.02), r"needs Ruckig \(pip install ruckig\)"),
    ("toppra", lambda: TimeLaw(np.zeros((3, 7)), 0.1, None), r"needs toppra \(pip install toppra\)"),
    ("pinocchio", lambda: baxter_arm("right"), r"needs Pinocchio \(pip install pin\)"),
])
def test_a_missing_dependency_says_what_to_install(monkeypatch, module, call, match):
    monkeypatch.setitem(sys.modules, module, None)  # `import module` now fails
    with pytest.raises(ErgoframeError, match=r"the arm backend " + match):
        call()
