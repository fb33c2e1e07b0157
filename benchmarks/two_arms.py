"""Could Baxter's two arms draw two pens of one picture at once? Measured, not assumed.

Prints three measurements, from the same Pinocchio model and IK the baxter backend uses:
  1. reach: the share of a 9 × 7 grid over the board of robots/baxter.yaml that each arm's pen
     reaches (pen along the board normal), and the same for the board moved sideways to
     where both arms might share it (board centre y from the profile's to the left arm's side);
  2. pens: two pens of one CMYK picture planned as ergoframe.pens plans them and run at the same
     time on one board: how often their tips are closer than a marker-holding gripper is wide;
  3. arms: on the shared board, the closest approach of the two arms' link chains (joint
     origins to pen tip, as segments) when the pens are on the board at the same time.
usage: python benchmarks/two_arms.py [--grid 9x7] [--duration S]
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import cv2
import numpy as np
import yaml

from ergoframe_plugins.backends.arm.board import Board
from ergoframe_plugins.backends.arm.kinematics import MAX_ITER_COLD, ArmModel
from ergoframe_plugins.backends.arm.params import baxter_arm

ROOT = Path(__file__).resolve().parents[1]
GRIPPER_WIDTH = 0.10  # m: Baxter's electric parallel gripper holding a marker, across its fingers (≈ 0.1 m)


def grid(board: Board, nx: int, ny: int) -> np.ndarray:
    xs = (np.arange(nx) + 0.5) / nx * board.size[0]
    ys = (np.arange(ny) + 0.5) / ny * board.size[1]
    return np.array([[x, y] for y in ys for x in xs])


def reach(arm: ArmModel, board: Board, pts: np.ndarray) -> tuple[float, list[np.ndarray | None]]:
    """Share of ``pts`` (canvas) the arm's pen reaches, and the posture at each (None: not)."""
    targets = board.points(pts)
    Q, ok = [], 0
    q = arm.mid.copy()
    for p in targets:
        s = arm.solve(p, board.axis, q, MAX_ITER_COLD)
        if not s.ok:
            s = arm.solve(p, board.axis, arm.mid, MAX_ITER_COLD)
        Q.append(s.q if s.ok else None)
        if s.ok:
            ok += 1
            q = s.q
    return ok / len(pts), Q


def chain(arm: ArmModel, q: np.ndarray) -> np.ndarray:
    """Joint origins s0 … w2, then the pen tip: the arm as a polyline in the base frame."""
    pin = arm.pin
    pin.framesForwardKinematics(arm.model, arm.data, q)
    pts = [arm.data.oMi[j].translation.copy() for j in range(1, arm.model.njoints)]
    return np.array(pts + [arm.data.oMf[arm.tip].translation.copy()])


def seg_dist(p0, p1, q0, q1) -> float:
    """Closest distance between segments p0p1 and q0q1 (sampled finely; exact enough at mm)."""
    s = np.linspace(0, 1, 41)[:, None]
    a = p0 + s * (p1 - p0)
    b = q0 + s * (q1 - q0)
    return float(np.min(np.linalg.norm(a[:, None] - b[None], axis=-1)))


def chain_dist(A: np.ndarray, B: np.ndarray) -> float:
    return min(seg_dist(A[i], A[i + 1], B[j], B[j + 1]) for i in range(len(A) - 1) for j in range(len(B) - 1))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", default="9x7")
    ap.add_argument("--duration", type=float, default=60.0)
    a = ap.parse_args()
    nx, ny = map(int, a.grid.split("x"))
    prof = yaml.safe_load((ROOT / "robots/baxter.yaml").read_text())
    bp = prof["backend"]["params"]
    size = (prof["canvas"]["width"], prof["canvas"]["height"])
    arms = {side: baxter_arm(side, bp["pen_mount"]["offset"][2]) for side in ("right", "left")}

    print("1. reach (share of the board's grid each arm's pen reaches, pen normal to the board)")
    centre = np.array(bp["board"]["center"], float)
    shared = None
    for y in (centre[1], -0.35, 0.0, 0.35, 0.70):
        board = Board.from_center([centre[0], y, centre[2]], bp["board"]["normal"], bp["board"]["up"], size)
        pts = grid(board, nx, ny)
        got = {side: reach(arm, board, pts) for side, arm in arms.items()}
        tag = " (robots/baxter.yaml)" if y == centre[1] else ""
        print(f"   board centre y = {y:+.2f} m{tag}: right {got['right'][0]:.0%}, left {got['left'][0]:.0%}")
        both = np.mean([r is not None and l is not None for r, l in zip(got["right"][1], got["left"][1])])
        if shared is None or both > shared[0]:
            shared = (both, y, board, pts, got)

    both, y, board, pts, got = shared
    print(f"   best shared board: y = {y:+.2f} m, {both:.0%} of it reached by both arms")

    print("2. two pens of one picture on one board at the same time")
    from skimage import data

    from ergoframe.draw import draw
    from ergoframe.run import read_csv

    with tempfile.TemporaryDirectory() as tmp:
        img = Path(tmp) / "astronaut.png"
        cv2.imwrite(str(img), data.astronaut()[..., ::-1])
        canvas = dict(prof, name="two_arms", backend={"name": "canvas"})
        canvas_path = Path(tmp) / "two_arms.yaml"
        canvas_path.write_text(yaml.safe_dump(canvas))
        res = draw(canvas_path, image=img, pens="black,#d62728", duration=a.duration, out=Path(tmp) / "run")
        s = json.loads((res.out / "summary.json").read_text())
        cols = read_csv(res.out / "trajectory.csv")
    pens = s["plan_info"]["pens"]
    xy = np.column_stack([cols["x"], cols["y"]])
    p1, p2 = (xy[p["first"] : p["stop"]] for p in pens)
    n = min(len(p1), len(p2))  # both arms start together; the shorter pen sets the span
    d = np.linalg.norm(p1[:n] - p2[:n], axis=1)
    print(f"   pens {pens[0]['name']} ({pens[0]['share']:.0%} of the time) and {pens[1]['name']} "
          f"({pens[1]['share']:.0%}), {n * s['dt']:.0f} s together on the {size[0]} × {size[1]} m board")
    print(f"   tips closer than {GRIPPER_WIDTH:.2f} m: {np.mean(d < GRIPPER_WIDTH):.0%} of that time; "
          f"closer than 0.05 m: {np.mean(d < 0.05):.0%}; median {np.median(d):.3f} m, minimum {d.min():.4f} m")

    print("3. the arms' link chains on the shared board, both pens on it")
    ok = [i for i in range(len(pts)) if got["right"][1][i] is not None]
    okl = [i for i in range(len(pts)) if got["left"][1][i] is not None]
    dists = []
    for i in ok:
        for j in okl:
            dists.append(chain_dist(chain(arms["right"], got["right"][1][i]), chain(arms["left"], got["left"][1][j])))
    dists = np.array(dists)
    if len(dists):
        print(f"   over {len(dists)} pairs of pen positions: closest {dists.min():.3f} m, median {np.median(dists):.3f} m; "
              f"pairs closer than {GRIPPER_WIDTH:.2f} m (link centrelines; links are thicker): "
              f"{np.mean(dists < GRIPPER_WIDTH):.0%}")
    else:
        print("   no pen position both arms reach")


if __name__ == "__main__":
    main()
