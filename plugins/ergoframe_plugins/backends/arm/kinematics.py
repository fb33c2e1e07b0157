"""Baxter arm kinematics with Pinocchio: the chosen arm's seven joints and a pen-tip frame.

The model is example-robot-data's ``baxter.urdf`` (loaded by path; v6 ships no Python loader)
reduced to one arm. IK: damped least squares on a 5-D task (pen tip on the point, pen axis
along a given direction, roll about the pen left free) with a null-space pull toward a
mid-range posture, warm-started along the path (docs/design.md, Baxter: the 5-D pen task).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import metadata
from pathlib import Path

import numpy as np

import numba

from ergoframe.errors import PlanningError, PluginError
from ergoframe.linalg import spd_solve

from .dependencies import require

__all__ = ["JOINTS", "ArmModel", "urdf_path", "urdf_limits", "IKFailure"]

JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
_URDF = "example-robot-data/robots/baxter_description/urdf/baxter.urdf"

# IK settings: tolerances far below the pen width, iterations enough for a cold start.
POS_TOL = 1e-5  # m
AXIS_TOL = 1e-4  # rad
DAMPING = 1e-3
NULL_GAIN = 0.05  # fraction of the way to mid-range per iteration, inside the null space
MAX_ITER_WARM = 30
MAX_ITER_COLD = 300
SETTLE = 250  # null-space steps at a path's first point (0.95^250 ≈ 3e-6 of the way left)


def _plane_basis(axis: np.ndarray) -> np.ndarray:
    """Two unit vectors spanning the plane normal to ``axis``: the constrained rotations."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    b1 = ref - axis * (ref @ axis)
    b1 /= np.linalg.norm(b1)
    b2 = np.array([axis[1] * b1[2] - axis[2] * b1[1], axis[2] * b1[0] - axis[0] * b1[2],
                   axis[0] * b1[1] - axis[1] * b1[0]])
    return np.stack([b1, b2])


@numba.njit(cache=True)
def _dls_step(Jf, pos, R, target, axis, B, q, mid, wn, lower, upper, damping, null_gain,
              pos_tol, axis_tol, do_step, force, err):
    """One damped-least-squares step of the 5-D task, in place on ``q``; True if converged.

    Rows: the tip position (3) and the pen-axis rotation about the two directions normal
    to the axis (2). Null space: a pull toward mid-range, projected with N = I − J⁺J.
    """
    e = np.empty(5)
    for i in range(3):
        e[i] = target[i] - pos[i]
    z0, z1, z2 = R[0, 2], R[1, 2], R[2, 2]
    r0 = z1 * axis[2] - z2 * axis[1]  # z × axis: rotation bringing the pen onto the axis
    r1 = z2 * axis[0] - z0 * axis[2]
    r2 = z0 * axis[1] - z1 * axis[0]
    for i in range(2):
        e[3 + i] = B[i, 0] * r0 + B[i, 1] * r1 + B[i, 2] * r2
    pe = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    ae = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    if z0 * axis[0] + z1 * axis[1] + z2 * axis[2] < 0.0:
        ae = math.pi
    err[0] = pe
    err[1] = ae
    if pe < pos_tol and ae < axis_tol and not force:
        return True
    if not do_step:
        return False
    n = q.shape[0]
    J = np.empty((5, n))
    for j in range(n):
        J[0, j] = Jf[0, j]
        J[1, j] = Jf[1, j]
        J[2, j] = Jf[2, j]
        for i in range(2):
            J[3 + i, j] = B[i, 0] * Jf[3, j] + B[i, 1] * Jf[4, j] + B[i, 2] * Jf[5, j]
    # Plain loops: numba's matrix products and Cholesky would pull in SciPy's BLAS/LAPACK.
    g = np.empty(n)
    for j in range(n):
        g[j] = null_gain * (mid[j] - q[j]) * wn[j]
    A = np.empty((5, 5))
    rhs = np.empty(5)
    for a in range(5):
        s = e[a]
        for j in range(n):
            s -= J[a, j] * g[j]
        rhs[a] = s
        for b in range(a + 1):
            s = 0.0
            for j in range(n):
                s += J[a, j] * J[b, j]
            A[a, b] = s
            A[b, a] = s
        A[a, a] += damping * damping
    # dq = J⁺ e + (I − J⁺ J) g, with J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹
    y = spd_solve(A, rhs)
    for j in range(n):
        s = g[j]
        for a in range(5):
            s += J[a, j] * y[a]
        q[j] = min(max(q[j] + s, lower[j]), upper[j])
    return False


def _pin():
    # PluginError: at plugin load the plugin is listed as broken, with this reason.
    return require("pinocchio", "Pinocchio", "pin", PluginError)


def urdf_path() -> tuple[Path, Path]:
    """(baxter.urdf, the share directory package:// URIs resolve against)."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise PluginError("the baxter backend needs example-robot-data (pip install example-robot-data)") from None
    share = Path(dist.locate_file("cmeel.prefix/share"))
    urdf = share / _URDF
    if not urdf.is_file():
        raise PluginError(f"example-robot-data {dist.version} has no Baxter URDF at {urdf}")
    return urdf, share


@lru_cache(maxsize=None)
def _full_model():
    pin = _pin()
    urdf, _ = urdf_path()
    # Kinematics only: no meshes are needed, so package_dirs stays unused here.
    return pin.buildModelFromUrdf(str(urdf))


def pen_tip_placement(side: str, pen_length: float) -> np.ndarray:
    """The pen tip's pose (4 × 4, tip z = pen axis) in the ``<side>_wrist`` link frame, the
    frame of joint ``<side>_w2``: ``pen_length`` past ``<side>_gripper`` along its z."""
    pin = _pin()
    m = _full_model()
    g = m.frames[m.getFrameId(f"{side}_gripper")]
    if m.names[g.parentJoint] != f"{side}_w2":
        raise PluginError(f"the Baxter URDF's {side}_gripper does not hang off {side}_w2")
    return (g.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, pen_length]))).homogeneous.copy()


def urdf_limits(side: str) -> dict[str, np.ndarray]:
    """The URDF's position and velocity limits of one arm's seven joints, in JOINTS order."""
    m = _full_model()
    ids = [m.getJointId(f"{side}_{j}") for j in JOINTS]
    lo = np.array([m.lowerPositionLimit[m.joints[i].idx_q] for i in ids])
    hi = np.array([m.upperPositionLimit[m.joints[i].idx_q] for i in ids])
    vel = np.array([m.velocityLimit[m.joints[i].idx_v] for i in ids])
    return {"lower": lo, "upper": hi, "velocity": vel}


class IKFailure(PlanningError):
    """One target could not be solved; carries the sample index and the residual."""

    def __init__(self, msg: str, index: int = -1, residual_m: float = float("nan"), joint: str | None = None):
        super().__init__(msg)
        self.index, self.residual_m, self.joint = index, residual_m, joint


@dataclass
class Solve:
    q: np.ndarray
    pos_err: float
    axis_err: float
    iterations: int

    @property
    def ok(self) -> bool:
        return self.pos_err < POS_TOL and self.axis_err < AXIS_TOL


class ArmModel:
    """One Baxter arm: seven joints, a pen ``pen_length`` past ``<side>_gripper`` along its z.

    ``lower``/``upper`` may be narrower than the URDF's; the IK keeps inside them.
    """

    def __init__(self, side: str = "right", pen_length: float = 0.1,
                 lower: np.ndarray | None = None, upper: np.ndarray | None = None):
        pin = _pin()
        self.pin = pin
        self.side = side
        full = _full_model()
        arm = [f"{side}_{j}" for j in JOINTS]
        lock = [full.getJointId(n) for n in full.names[1:] if n not in arm]
        model = pin.buildReducedModel(full, lock, pin.neutral(full))
        grip = model.getFrameId(f"{side}_gripper")
        g = model.frames[grip]
        place = pin.SE3(pen_tip_placement(side, pen_length))  # in the frame of joint <side>_w2
        self.tip = model.addFrame(pin.Frame("pen_tip", g.parentJoint, grip, place, pin.FrameType.OP_FRAME))
        self.model, self.data = model, model.createData()
        self.joint_names = tuple(arm)
        lim = urdf_limits(side)
        self.lower = lim["lower"].copy() if lower is None else np.asarray(lower, float)
        self.upper = lim["upper"].copy() if upper is None else np.asarray(upper, float)
        self.mid = 0.5 * (self.lower + self.upper)
        w = 1.0 / (self.upper - self.lower) ** 2  # null-space pull, range-normalised
        self._wn = w / w.max()
        self._rf = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    # -- forward kinematics ----------------------------------------------------------------
    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pen tip position and pen axis (tip z) in the base frame."""
        pin = self.pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        M = self.data.oMf[self.tip]
        return M.translation.copy(), M.rotation[:, 2].copy()

    def fk_many(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        P = np.empty((len(Q), 3))
        Z = np.empty((len(Q), 3))
        for i, q in enumerate(Q):
            P[i], Z[i] = self.fk(q)
        return P, Z

    # -- inverse kinematics ----------------------------------------------------------------
    def solve(self, target: np.ndarray, axis: np.ndarray, q0: np.ndarray, max_iter: int = MAX_ITER_WARM,
              null_gain: float = NULL_GAIN, settle: int = 0) -> Solve:
        """Pen tip at ``target`` with the pen axis along unit ``axis``; roll free.

        ``settle`` extra steps after convergence let the null-space pull finish, so a path
        that starts here does not begin with a fast self-motion.
        """
        pin, model, data, tip, rf = self.pin, self.model, self.data, self.tip, self._rf
        q = np.minimum(np.maximum(np.asarray(q0, float), self.lower), self.upper)
        target = np.asarray(target, float)
        axis = np.asarray(axis, float)
        B = _plane_basis(axis)
        err = np.empty(2)
        it = 0
        for it in range(max_iter + 1):
            Jf = pin.computeFrameJacobian(model, data, q, tip, rf)
            M = data.oMf[tip]
            # The step is skipped on the last pass: that pass only measures the error.
            if _dls_step(Jf, M.translation, M.rotation, target, axis, B, q, self.mid, self._wn,
                         self.lower, self.upper, DAMPING, null_gain, POS_TOL, AXIS_TOL,
                         it < max_iter, it < settle, err):
                break
        return Solve(q, float(err[0]), float(err[1]), it)

    def solve_path(self, targets: np.ndarray, axis: np.ndarray, q0: np.ndarray,
                   seeds: list[np.ndarray] | None = None, continue_from: bool = False) -> np.ndarray:
        """IK along a path, each solve warm-started from the previous one. The first target
        is solved cold from ``q0`` and settled to the null-space posture (then tried from
        ``seeds``); a later failure is retried cold before it is reported as an :class:`IKFailure`.

        ``continue_from=True``: ``q0`` is the posture the arm is in, at the first target (a
        pen lift or approach joining a drawing). The first solve is then warm, not settled:
        a long drawing drifts along the arm's self-motion, and settling would pull it back
        to mid-range in one go, a posture jump between the first two samples.
        """
        Q = np.empty((len(targets), 7))
        q = np.asarray(q0, float)
        for i, p in enumerate(targets):
            if i == 0 and not continue_from:
                s = self.solve(p, axis, q, MAX_ITER_COLD, settle=SETTLE)
            else:
                s = self.solve(p, axis, q)
            if not s.ok:  # keep going from where the warm start got to, then try cold seeds
                # Without the null-space pull: far from mid-range its damped projection leaks
                # into the task and can hold the residual just above POS_TOL; a cold seed
                # would then flip the posture.
                s = self.solve(p, axis, s.q, MAX_ITER_COLD, null_gain=0.0)
            for seed in ([] if s.ok else list(seeds or []) + [self.mid]):
                s2 = self.solve(p, axis, seed, MAX_ITER_COLD)
                if s2.ok or s2.pos_err < s.pos_err:
                    s = s2
                if s.ok:
                    break
            if not s.ok:
                raise self._failure(i, s)
            Q[i] = q = s.q
        return Q

    def _failure(self, i: int, s: Solve) -> IKFailure:
        at_lo = np.isclose(s.q, self.lower, atol=1e-6)
        at_hi = np.isclose(s.q, self.upper, atol=1e-6)
        joint = None
        if at_lo.any() or at_hi.any():
            j = int(np.argmax(at_lo | at_hi))
            joint = f"{self.joint_names[j]} at its {'lower' if at_lo[j] else 'upper'} limit " \
                    f"{(self.lower if at_lo[j] else self.upper)[j]:+.3f} rad"
        return IKFailure("unreachable", index=i, residual_m=s.pos_err, joint=joint)

    def margins(self, Q: np.ndarray) -> np.ndarray:
        """Per-joint smallest distance (rad) to the position limits over the samples."""
        Q = np.atleast_2d(Q)
        return np.minimum(Q - self.lower, self.upper - Q).min(axis=0)
