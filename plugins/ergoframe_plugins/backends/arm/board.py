"""The drawing board: where the canvas lies in the robot's base frame."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Board"]


@dataclass(frozen=True)
class Board:
    """The drawing board in the robot's base frame.

    ``T`` maps canvas coordinates (x, y, height) to the base frame: its columns are the
    canvas x axis (right, seen from the robot), y axis (up), the board normal (toward the
    robot) and the canvas origin (the bottom-left corner of the drawing area).
    """

    T: np.ndarray
    size: tuple[float, float]

    @classmethod
    def from_center(cls, center, normal, up, size) -> "Board":
        n = np.asarray(normal, float)
        n = n / np.linalg.norm(n)
        u = np.asarray(up, float)
        u = u - n * (u @ n)
        u = u / np.linalg.norm(u)
        r = np.cross(u, n)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2] = r, u, n
        T[:3, 3] = np.asarray(center, float) - 0.5 * size[0] * r - 0.5 * size[1] * u
        return cls(T, (float(size[0]), float(size[1])))

    @property
    def normal(self) -> np.ndarray:
        return self.T[:3, 2]

    @property
    def axis(self) -> np.ndarray:
        """The pen axis: into the board."""
        return -self.T[:3, 2]

    def points(self, xy: np.ndarray, height: float | np.ndarray = 0.0) -> np.ndarray:
        xy = np.atleast_2d(np.asarray(xy, float))
        h = np.broadcast_to(np.asarray(height, float), (len(xy),))
        return self.T[:3, 3] + xy[:, :1] * self.T[:3, 0] + xy[:, 1:2] * self.T[:3, 1] + h[:, None] * self.T[:3, 2]

    def canvas(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Canvas (x, y) and height above the board of base-frame points."""
        d = np.atleast_2d(P) - self.T[:3, 3]
        return d @ self.T[:3, :2], d @ self.T[:3, 2]
