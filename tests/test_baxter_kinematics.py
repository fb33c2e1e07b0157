"""Baxter kinematics, reachability and profile validation, on the real URDF with Pinocchio."""
from __future__ import annotations

import numpy as np
import pytest

from ergoframe.errors import PlanningError, ProfileError, UnknownPluginError
from ergoframe.profile import load_profile
from ergoframe_plugins.backends.baxter import BaxterBackend, BaxterParams, BaxterPipeline
from ergoframe_plugins.backends.baxter.kinematics import ArmModel, urdf_limits

SIZE = (0.4, 0.3)


@pytest.fixture(scope="module")
def pipe():
    return BaxterPipeline(BaxterParams())


def test_urdf_limits_are_the_design_facts():
    lim = urdf_limits("right")
    np.testing.assert_allclose(lim["lower"][[0, 1, 3, 5]], [-1.70168, -2.147, -0.05, -1.570796], atol=1e-5)
    np.testing.assert_allclose(lim["upper"][[1, 3, 5]], [1.047, 2.618, 2.094], atol=1e-5)
    np.testing.assert_allclose(lim["velocity"], [1.5] * 4 + [4.0] * 3)


def test_pen_tip_is_pen_length_past_the_gripper():
    a, b = ArmModel("right", 0.0), ArmModel("right", 0.15)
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
    right, left = ArmModel("right", 0.1), ArmModel("left", 0.1)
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
    ({"start_posture": (0, 0, 0, 3.0, 0, 0, 0)}, r"start_posture right_e1 = 3 rad is outside"),
    ({"board": {"up": (-1, 0, 0)}}, r"board.*perpendicular"),
    ({"max_velocity": [2.0] * 7}, r"max_velocity .*narrow.*1\.5"),
    ({"position_limits": [[-3, 3]] * 7}, r"position_limits for right_s0"),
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


def test_the_shipped_profile_builds():
    prof = load_profile("baxter")
    be = BaxterBackend(_where="backend.params", **prof.backend.params)
    assert be.params.arm == "right" and prof.size == (0.4, 0.3)
    assert 0.002 <= prof.pen.width <= 0.003
