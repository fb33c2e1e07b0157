"""The PyBullet world: the profile's arm with the pen of urdf.py, and a board.

The pen tip's contact is made compliant (``tip_stiffness``), as a felt tip is. The board is
a static box whose front face lies ``press_depth`` in front of the plane the planner drew on,
so position control presses the tip into it by about that much. Collisions: robot links
against the board only (self-collision off, as on the real arm's planner); the finger boxes
end ~5 mm past the gripper, ~115 mm behind the pen tip (measured). PyBullet merges every
fixed link of the welded URDF into its parent, so the pen is part of the last moving link
(Baxter's ``<side>_wrist``) and the robot has one link per moving joint (Baxter: seven links: each physics step costs ~24 µs instead of ~180 µs
(Featherstone's cost grows with the links and motors)). The tip is the wrist frame times the
URDF's fixed offset to the pen tip. The merged base (Baxter's torso, head, other arm) is static, and
PyBullet makes no contacts between two static bodies, so a board that cuts into it is
refused when the world is built.
"""
from __future__ import annotations

import os
import sys
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ergoframe.errors import PlanningError, PluginError, UsageError

from ..arm.board import Board
from ..arm.dependencies import require
from ..arm.kinematics import Chain, pen_tip_placement
from .urdf import PEN_BODY_RADIUS, pen_length, prepared_urdf

__all__ = ["SimWorld", "WorldConfig", "crop_projection", "pybullet_module", "project"]

# A wrist contact is the pen's within this of its barrel (the finger pads start ~10.2 mm off
# the pen axis, the barrel's surface is at 9 mm) and from 2 mm past the tip to the gripper.
PEN_CONTACT_TOLERANCE = 0.0005
PEN_TIP_TOLERANCE = 0.002


def pybullet_module():
    with _quiet(sys.stderr):  # "pybullet build time: …", printed by its C++ side on import
        # PluginError: at plugin load the plugin is listed as broken, with this reason.
        return require("pybullet", "PyBullet", "pybullet", PluginError, needed_by="the arm_sim backend")


@contextmanager
def _quiet(stream=None):
    """PyBullet's C++ side writes straight to the file descriptors (a banner on stderr at
    import, a warning per link without inertia on stdout at load): send them to /dev/null."""
    stream = sys.stdout if stream is None else stream
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):  # captured stream without a descriptor
        yield
        return
    stream.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


@dataclass(frozen=True)
class WorldConfig:
    chain: Chain
    pen_offset: tuple[float, float, float]
    pen_axis: tuple[float, float, float]
    pen_radius: float
    physics_dt: float
    solver_iterations: int
    position_gain: float
    velocity_gain: float
    tip_stiffness: float
    tip_damping: float
    press_depth: float
    board_margin: float
    board_thickness: float
    gravity: bool = True
    gui: bool = False


class SimWorld:
    """A connected PyBullet world; use as a context manager so the connection is closed."""

    def __init__(self, cfg: WorldConfig, board: Board):
        self.cfg = cfg
        self.plan_board = board
        self.p = pybullet_module()
        self.client = -1

    # -- set-up ------------------------------------------------------------------------------
    def __enter__(self) -> "SimWorld":
        p, cfg = self.p, self.cfg
        if cfg.gui:
            if sys.platform.startswith("linux") and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
                raise UsageError("backend.params.gui is true but there is no display ($DISPLAY is unset); "
                                 "set gui: false to simulate headless")
            self.client = p.connect(p.GUI)
        else:
            self.client = p.connect(p.DIRECT)
        if self.client < 0:
            raise PluginError("PyBullet could not start a physics server")
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def close(self) -> None:
        if self.client >= 0:
            try:
                self.p.disconnect(physicsClientId=self.client)
            except Exception:  # already gone (GUI window closed by the user)
                pass
            self.client = -1

    def _build(self) -> None:
        p, cfg, c = self.p, self.cfg, self.client
        p.setTimeStep(cfg.physics_dt, physicsClientId=c)
        p.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations, physicsClientId=c)
        p.setGravity(0.0, 0.0, -9.81 if cfg.gravity else 0.0, physicsClientId=c)
        self._load_robot()
        self._tune_joints_and_tip()
        self._make_board()
        if p.getClosestPoints(self.robot, self.board, 0.0, linkIndexA=-1, physicsClientId=c):
            raise PlanningError("the board cuts into the robot's fixed base (for Baxter: torso, head or the other "
                                "arm): move backend.params.board.center away from the robot")

    def _load_robot(self) -> None:
        """The robot with the pen, fixed links merged; the arm's joint indices, the tip's offset
        in the wrist frame, the motors' force limits."""
        p, cfg, c = self.p, self.cfg, self.client
        text = prepared_urdf(cfg.chain, cfg.pen_offset, cfg.pen_axis, cfg.pen_radius)
        with tempfile.TemporaryDirectory(prefix="ergoframe-arm-sim-") as tmp:
            path = Path(tmp) / "robot_pen.urdf"
            path.write_text(text)
            with _quiet():
                self.robot = p.loadURDF(str(path), useFixedBase=True, flags=p.URDF_MERGE_FIXED_LINKS,
                                        physicsClientId=c)
        names = {p.getJointInfo(self.robot, j, physicsClientId=c)[1].decode(): j
                 for j in range(p.getNumJoints(self.robot, physicsClientId=c))}
        self.arm = [names[j] for j in cfg.chain.joints]
        self.pen_link = self.arm[-1]  # the wrist body, the pen merged into it
        T = pen_tip_placement(cfg.chain, cfg.pen_offset, cfg.pen_axis)
        self._tip_offset = tuple(float(v) for v in T[:3, 3])
        self._tip_axis = tuple(float(v) for v in T[:3, 2])
        self._pen_reach = pen_length(cfg.pen_offset, cfg.pen_axis)
        # A URDF without an effort limit (0) would give a motor that cannot move: 100 N·m then.
        self.max_force = [p.getJointInfo(self.robot, j, physicsClientId=c)[10] or 100.0 for j in self.arm]
        n = len(self.arm)
        self._kp, self._kd = [cfg.position_gain] * n, [cfg.velocity_gain] * n

    def _tune_joints_and_tip(self) -> None:
        p, cfg, c = self.p, self.cfg, self.client
        # The joint damping of the URDF is the real arm's; the motors are a servo loop, so
        # PyBullet's default extra damping is off.
        for j in self.arm:
            p.changeDynamics(self.robot, j, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        p.changeDynamics(self.robot, self.pen_link, contactStiffness=cfg.tip_stiffness,
                         contactDamping=cfg.tip_damping, lateralFriction=0.2, physicsClientId=c)

    def _make_board(self) -> None:
        p, cfg, c = self.p, self.cfg, self.client
        T = self.plan_board.T
        Lx, Ly = self.plan_board.size
        R = T[:3, :3]
        n = T[:3, 2]
        # The simulated surface: press_depth in front of the planned plane (toward the robot).
        self.surface_offset = cfg.press_depth
        centre = T[:3, 3] + R @ np.array([Lx / 2, Ly / 2, 0.0]) + n * (cfg.press_depth - cfg.board_thickness / 2)
        half = [Lx / 2 + cfg.board_margin, Ly / 2 + cfg.board_margin, cfg.board_thickness / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.97, 0.97, 0.97, 1], physicsClientId=c)
        quat = _quat_from_matrix(R)
        self.board = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                                       basePosition=centre.tolist(), baseOrientation=quat, physicsClientId=c)
        p.changeDynamics(self.board, -1, lateralFriction=0.2, physicsClientId=c)

    # -- running -----------------------------------------------------------------------------
    def reset_arm(self, q: np.ndarray) -> None:
        for j, v in zip(self.arm, q):
            self.p.resetJointState(self.robot, j, float(v), 0.0, physicsClientId=self.client)
        self.command(q, np.zeros(len(self.arm)))

    def command(self, q, qd) -> None:
        """Position-control set-point (q, q̇) for the arm's moving joints (sequences of floats;
        lists are passed as they are: this runs every physics step)."""
        self.p.setJointMotorControlArray(
            self.robot, self.arm, self.p.POSITION_CONTROL,
            targetPositions=q if type(q) is list else [float(v) for v in q],
            targetVelocities=qd if type(qd) is list else [float(v) for v in qd],
            positionGains=self._kp, velocityGains=self._kd, forces=self.max_force, physicsClientId=self.client)

    def step(self) -> None:
        self.p.stepSimulation(physicsClientId=self.client)

    def joints(self) -> tuple[np.ndarray, np.ndarray]:
        st = self.p.getJointStates(self.robot, self.arm, physicsClientId=self.client)
        return np.array([s[0] for s in st]), np.array([s[1] for s in st])

    def tip(self) -> np.ndarray:
        """The pen tip in the base frame."""
        return np.array(self.tip_and_axis()[0])

    def pen_axis(self) -> np.ndarray:
        """The pen's axis (from the gripper toward the tip) in the base frame."""
        return np.array(self.tip_and_axis()[1])

    def tip_and_axis(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(tip, pen axis) in the base frame as plain floats: this runs every physics step,
        where numpy's per-call overhead would cost more than the arithmetic."""
        ls = self.p.getLinkState(self.robot, self.pen_link, computeForwardKinematics=True,
                                 physicsClientId=self.client)
        (px, py, pz), R = ls[4], self.p.getMatrixFromQuaternion(ls[5])
        ox, oy, oz = self._tip_offset
        ax, ay, az = self._tip_axis
        return ((px + R[0] * ox + R[1] * oy + R[2] * oz, py + R[3] * ox + R[4] * oy + R[5] * oz,
                 pz + R[6] * ox + R[7] * oy + R[8] * oz),
                (R[0] * ax + R[1] * ay + R[2] * az, R[3] * ax + R[4] * ay + R[5] * az,
                 R[6] * ax + R[7] * ay + R[8] * az))

    def contacts(self, at=None) -> tuple[float, list[str]]:
        """(normal force of the pen on the board, N; names of other robot parts touching it).

        The pen shares the wrist body with the gripper, so a wrist contact counts as the pen's
        only where it lies on the pen: between the tip and the gripper, on the barrel.
        ``at``: the current ``tip_and_axis()``, if the caller has it.
        """
        pts = self.p.getContactPoints(self.robot, self.board, physicsClientId=self.client)
        if not pts:
            return 0.0, []
        force, others = 0.0, set()
        (tx, ty, tz), (ax, ay, az) = at if at is not None else self.tip_and_axis()
        reach, radius = self._pen_reach, PEN_BODY_RADIUS + PEN_CONTACT_TOLERANCE
        for pt in pts:
            if pt[3] == self.pen_link:
                vx, vy, vz = pt[5][0] - tx, pt[5][1] - ty, pt[5][2] - tz
                back = -(vx * ax + vy * ay + vz * az)  # distance behind the tip along the pen
                rx, ry, rz = vx + back * ax, vy + back * ay, vz + back * az
                if -PEN_TIP_TOLERANCE <= back <= reach and rx * rx + ry * ry + rz * rz <= radius * radius:
                    force += pt[9]
                    continue
                others.add(f"{self.link_name(pt[3])} (gripper or fingers)")
            else:
                others.add(self.link_name(pt[3]))
        return force, sorted(others)

    def link_name(self, link: int) -> str:
        if link < 0:
            return "base (the robot's fixed links)"
        return self.p.getJointInfo(self.robot, link, physicsClientId=self.client)[12].decode()

    # -- camera ------------------------------------------------------------------------------
    def matrices(self, eye, target, up, fov: float, width: int, height: int):
        p = self.p
        view = p.computeViewMatrix(list(eye), list(target), list(up), physicsClientId=self.client)
        proj = p.computeProjectionMatrixFOV(fov, width / height, 0.05, 6.0, physicsClientId=self.client)
        return view, proj

    def hide_unseen_base(self, width: int, height: int, view, proj) -> bool:
        """Stop drawing the robot's static base (torso, head, other arm) in this camera's
        renders when none of it is in the picture: it never moves, and TinyRenderer spends
        ~40 % of a frame on its meshes. Checked with the arm hidden, so nothing it covers now
        can show later. True if hidden. Not in the GUI, where it would vanish from the window."""
        p, c = self.p, self.client
        if self.cfg.gui:
            return False
        shapes = p.getVisualShapeData(self.robot, physicsClientId=c)
        arm = _shape_indices(shapes, lambda link: link >= 0)
        for link, k, _ in arm:
            p.changeVisualShape(self.robot, link, shapeIndex=k, rgbaColor=[1, 1, 1, 0], physicsClientId=c)
        try:
            _, _, _, _, seg = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER, shadow=0,
                                               flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
                                               physicsClientId=c)
        finally:
            for link, k, rgba in arm:
                p.changeVisualShape(self.robot, link, shapeIndex=k, rgbaColor=list(rgba), physicsClientId=c)
        # With link indices the base's pixels hold the robot's id alone (link -1 + 1 = 0).
        if (np.asarray(seg) == self.robot).any():
            return False
        for link, k, _ in _shape_indices(shapes, lambda link: link < 0):
            p.changeVisualShape(self.robot, link, shapeIndex=k, rgbaColor=[1, 1, 1, 0], physicsClientId=c)
        return True

    def render(self, width: int, height: int, view, proj) -> tuple[np.ndarray, np.ndarray]:
        """(RGB uint8 image, segmentation mask of body ids) with the headless TinyRenderer."""
        p = self.p
        _, _, rgba, _, seg = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER,
                                              lightDirection=[-0.6, 0.3, 1.0], shadow=0,
                                              physicsClientId=self.client)
        rgb = np.asarray(rgba, np.uint8).reshape(height, width, 4)[..., :3]
        return rgb.copy(), np.asarray(seg).reshape(height, width)


def crop_projection(proj, width: int, height: int, box: tuple[int, int, int, int]) -> list[float]:
    """The projection that renders only pixels ``box`` = (u0, v0, u1, v1) of a width × height
    image under ``proj``, pixel for pixel the same (a camera's region-of-interest readout):
    TinyRenderer's time grows with the pixels it fills."""
    u0, v0, u1, v1 = box
    sx, sy = (u1 - u0) / width, (v1 - v0) / height
    cx, cy = (u0 + u1) / width - 1.0, 1.0 - (v0 + v1) / height
    S = np.array([[1 / sx, 0, 0, -cx / sx], [0, 1 / sy, 0, -cy / sy], [0, 0, 1, 0], [0, 0, 0, 1]])
    P = S @ np.asarray(proj, float).reshape(4, 4).T
    return P.T.ravel().tolist()


def project(points: np.ndarray, view, proj, width: int, height: int) -> np.ndarray:
    """Pixel coordinates (u right, v down) of base-frame points under PyBullet's matrices."""
    V = np.asarray(view, float).reshape(4, 4).T  # PyBullet's matrices are column-major
    P = np.asarray(proj, float).reshape(4, 4).T
    X = np.c_[np.atleast_2d(points), np.ones(len(np.atleast_2d(points)))]
    clip = (P @ V @ X.T).T
    ndc = clip[:, :3] / clip[:, 3:4]
    return np.c_[(ndc[:, 0] + 1) * 0.5 * width, (1 - ndc[:, 1]) * 0.5 * height]


def _shape_indices(shapes, which) -> list[tuple[int, int, tuple]]:
    """(link, shape index within the link, rgba) of getVisualShapeData's rows for the links
    ``which`` accepts (changeVisualShape numbers a link's shapes in that order)."""
    seen: dict[int, int] = {}
    out = []
    for row in shapes:
        link = row[1]
        k = seen.get(link, 0)
        seen[link] = k + 1
        if which(link):
            out.append((link, k, tuple(row[7])))
    return out


def _quat_from_matrix(R: np.ndarray) -> list[float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method, the largest pivot)."""
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, (R[k, j] - R[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
    return [float(v) for v in q]
