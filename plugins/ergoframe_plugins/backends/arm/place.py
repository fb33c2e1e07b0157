"""Finding a board the arm reaches everywhere, with margin: ``ergoframe place --robot PROFILE``.

The board keeps the profile's orientation (its normal and up: a wall or a table) and the
canvas's aspect; its centre is searched over a grid of the arm's workspace and its size over
a descending ladder of scales. A candidate passes when every point of a grid over the
canvas, on the board and ``pen_lift`` above it, is solved by the same IK the drawing uses,
continuously from its neighbour, with every joint at least ``margin`` of its range from a
limit and the task manipulability (√det(J Jᵀ) of the 5-D pen task) at least
``manipulability`` times the arm's median over its workspace. The board must leave the
robot's base in front of it and beside it (not over or under the robot). The largest
passing size wins; among equals, the centre with the largest smallest margin.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ergoframe.errors import PlanningError

from .board import Board
from .kinematics import ArmModel, _plane_basis
from .params import ArmParams
from .pipeline import ArmPipeline

__all__ = ["Placement", "place", "excerpt"]

SCALES = (2.0, 1.6, 1.3, 1.0, 0.8, 0.64, 0.5, 0.4, 0.32, 0.25)
GRID = 5  # canvas points per side checked
WORKSPACE_SAMPLES = 400
BASE_CLEARANCE = 0.1  # m: the board keeps this far from the robot's base, seen along its normal
FLIP = 1.0  # rad between neighbouring grid points: the arm changed posture, not followed the board


@dataclass
class Placement:
    center: np.ndarray  # base frame
    normal: np.ndarray
    up: np.ndarray
    size: tuple[float, float]
    margin: float  # smallest joint-limit distance, share of the range
    manipulability: float  # smallest, relative to the workspace median
    candidates: int


def task_manipulability(arm: ArmModel, q: np.ndarray, axis: np.ndarray) -> float:
    """√det(J Jᵀ) of the 5-D pen task at q (position rows and the two tilt rows)."""
    pin = arm.pin
    J = pin.computeFrameJacobian(arm.model, arm.data, q, arm.tip, arm._rf)
    B = _plane_basis(np.asarray(axis, float))
    T = np.vstack([J[:3], B @ J[3:]])
    return float(np.sqrt(max(np.linalg.det(T @ T.T), 0.0)))


def _check(arm: ArmModel, board: Board, lift: float, q0: np.ndarray, max_step: float,
           margin: float, m_min: float) -> tuple[float, float] | None:
    """(smallest range share to a limit, smallest manipulability) over the canvas grid, or None."""
    Lx, Ly = board.size
    xs, ys = np.linspace(0, Lx, GRID), np.linspace(0, Ly, GRID)
    rng = arm.upper - arm.lower
    worst_m, worst_k = np.inf, np.inf
    q = q0
    for h in (0.0, lift):
        for i, y in enumerate(ys):
            row = xs if i % 2 == 0 else xs[::-1]  # a boustrophedon: each point next to the last
            for x in row:
                p = board.points(np.array([[x, y]]), h)[0]
                s = arm.solve(p, board.axis, q, 100)
                if not s.ok or np.abs(s.q - q).max() > FLIP:
                    return None
                q = s.q
                share = float(np.min(np.minimum(q - arm.lower, arm.upper - q) / rng))
                man = task_manipulability(arm, q, board.axis)
                if share < margin or man < m_min:
                    return None
                worst_m, worst_k = min(worst_m, share), min(worst_k, man)
    return worst_m, worst_k


def _clear_of_base(board: Board, base: np.ndarray, clearance: float = BASE_CLEARANCE) -> bool:
    """The robot stands on the pen's side of the board and not over or under it: its base
    lies in front of the board plane and, seen along the normal, ``clearance`` off the board."""
    xy, h = board.canvas(base)
    (x, y), Lx, Ly = xy[0], *board.size
    outside = x < -clearance or x > Lx + clearance or y < -clearance or y > Ly + clearance
    return bool(h[0] >= 0.0 and outside)


def place(params: ArmParams, size: tuple[float, float], *, margin: float = 0.05, manipulability: float = 0.3,
          seed: int = 0) -> Placement:
    """The largest board (the canvas's aspect, the profile's orientation) the arm reaches
    everywhere with ``margin`` (share of each joint's range) and ``manipulability`` (of the
    workspace median); PlanningError when no candidate passes."""
    pipe = ArmPipeline(params)
    arm = pipe.arm
    b = params.board
    n = pipe.to_root(b.normal, True)
    n = n / np.linalg.norm(n)
    rng = np.random.default_rng(seed)
    Q = arm.lower + rng.random((WORKSPACE_SAMPLES, arm.n)) * (arm.upper - arm.lower)
    P, _ = arm.fk_many(Q)
    m_ref = float(np.median([task_manipulability(arm, q, -n) for q in Q[:100]]))
    lo, hi = np.percentile(P, 5, axis=0), np.percentile(P, 95, axis=0)
    axes = [np.linspace(lo[i], hi[i], 7) for i in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    # Nearest the shoulder first: the reach is best there, and ties go to it.
    centres = centres[np.argsort(np.linalg.norm(centres - pipe.base[:3, 3], axis=1))]
    up = pipe.to_root(b.up, True)
    # Centres the pen reaches at all (cold IK from mid-range), with their posture.
    seeds = []
    for c in centres:
        s = arm.solve(c, -n, arm.mid, 200)
        if s.ok:
            seeds.append((c, s.q))
    if not seeds:
        raise PlanningError(f"no board facing {tuple(np.round(b.normal, 3))} is reachable anywhere in the "
                            f"workspace of {params.robot_label}: change backend.params.board.normal/up "
                            "(a wall board or a table-top one) or the pen mount")
    for scale in SCALES:
        sz = (size[0] * scale, size[1] * scale)
        best = None
        for c, q in seeds:
            board = Board.from_center(c, n, up, sz)
            if not _clear_of_base(board, pipe.base[:3, 3]):
                continue
            got = _check(arm, board, params.pen_lift, q, params.max_joint_step, margin, manipulability * m_ref)
            if got is not None and (best is None or got[0] > best[1][0]):
                best = (c, got)
        if best is not None:
            c, (mg, mn) = best
            inv = np.linalg.inv(pipe.base)
            return Placement(center=inv[:3, :3] @ c + inv[:3, 3], normal=np.asarray(b.normal, float),
                             up=np.asarray(b.up, float), size=sz, margin=mg, manipulability=mn / m_ref,
                             candidates=len(seeds))
    raise PlanningError(f"no board of the canvas's aspect ({size[0]:g} × {size[1]:g} m at scales "
                        f"{SCALES[-1]:g}–{SCALES[0]:g}) facing {tuple(np.round(b.normal, 3))} is reachable everywhere "
                        f"by {params.robot_label} with {margin:.0%} joint-range margin and "
                        f"{manipulability:g}× median manipulability: try another board orientation or pen mount")


def excerpt(pl: Placement) -> str:
    """The placement as the lines of a profile to paste."""
    def v(a):
        return "[" + ", ".join(f"{x:.3f}" for x in a) + "]"
    return "\n".join([
        f"# found by ergoframe place: every point {pl.margin:.0%}+ of each joint's range from a limit, "
        f"task manipulability ≥ {pl.manipulability:.2f}× the workspace median ({pl.candidates} centres tried)",
        "backend:",
        "  params:",
        "    board:",
        f"      center: {v(pl.center)}",
        f"      normal: {v(pl.normal)}",
        f"      up: {v(pl.up)}",
        f"canvas: {{width: {pl.size[0]:.3f}, height: {pl.size[1]:.3f}}}",
    ])
