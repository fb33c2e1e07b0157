"""Where the simulated camera looks from, when the profile does not say."""
from __future__ import annotations

import numpy as np

__all__ = ["camera_view", "CAMERA_PROBE"]

CAMERA_PROBE = (96, 72)  # px: the candidate views are compared at this size


def camera_view(pipe, cam, board, world=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(eye, target, up) in the root frame: the profile's, or, where it gives none, the view
    of the board from in front of it, at a distance that fits the board into ~70 % of the
    field of view, leaning toward whichever side (toward the robot's base, away from it, to
    either side, or none) shows most of the board past the arm in its start posture, where
    it is when camera.png is taken (rendered small in ``world``; without one: toward the base)."""
    up = pipe.to_root(cam.up, True)
    Lx, Ly = board.size
    centre = board.points(np.array([[Lx / 2, Ly / 2]]))[0]
    target = pipe.to_root(cam.target) if cam.target is not None else centre
    if cam.eye is not None:
        return pipe.to_root(cam.eye), target, up
    d = 0.5 * max(Lx, Ly * cam.width / cam.height) / np.tan(np.radians(cam.fov) / 2) / 0.7
    r, u, n = board.T[:3, 0], board.T[:3, 1], board.T[:3, 2]
    if abs(up @ n) > 0.95:  # a table-top board seen from above: the canvas's up is the picture's up
        up = u
    toward = pipe.base[:3, 3] - centre
    toward = toward - n * (toward @ n)  # in the board's plane
    toward = toward / np.linalg.norm(toward) if np.linalg.norm(toward) > 1e-6 else -u
    side = np.cross(n, toward)
    eyes = [centre + d * v / np.linalg.norm(v)
            for v in (n + 0.6 * toward, n + 0.6 * side, n - 0.6 * side, n - 0.6 * toward, n)]
    if world is None:
        return eyes[0], target, up
    world.reset_arm(pipe.start)
    w, h = CAMERA_PROBE

    def seen(eye) -> int:
        view, proj = world.matrices(eye, target, up, cam.fov, w, h)
        return int((world.render(w, h, view, proj)[1] == world.board).sum())

    return max(eyes, key=seen), target, up
