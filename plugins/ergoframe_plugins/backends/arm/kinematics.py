"""Arm kinematics with Pinocchio: a URDF's chain of 5 to 7 moving joints and a pen-tip frame.

The model is the profile's URDF (an example-robot-data robot by name, loaded by path: v6 ships
no Python loader; or any URDF file) reduced to the moving joints, every other joint held at
its neutral position. IK: damped least squares on a 5-D task (pen tip on the point, pen axis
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
from ergoframe.interfaces import nearest
from ergoframe.linalg import spd_solve

from .dependencies import require

__all__ = ["ArmModel", "Chain", "ChainError", "chain", "resolve_urdf", "urdf_limits", "pen_tip_placement",
           "base_placement", "IKFailure"]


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
    return require("pinocchio", "Pinocchio", "pin", PluginError, needed_by="the arm backend")


def _hint(name: str, valid: list[str]) -> str:
    h = nearest(name, valid)
    return f" ({h.strip()})" if h else ""


class ChainError(ValueError):
    """A profile's robot description does not fit its URDF (raised inside the profile's
    validation, so the message is reported against the field)."""


def erd_share() -> Path:
    """example-robot-data's share directory (package:// URIs resolve against it)."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise PluginError("the arm backend needs example-robot-data (pip install example-robot-data)") from None
    return Path(dist.locate_file("cmeel.prefix/share"))


def erd_names() -> list[str]:
    """The robot names example-robot-data ships (the stem of each URDF)."""
    robots = erd_share() / "example-robot-data" / "robots"
    return sorted({p.stem for p in robots.glob("*/*/*.urdf")})


@lru_cache(maxsize=None)
def resolve_urdf(spec: str) -> tuple[Path, Path]:
    """(URDF file, directory package:// URIs resolve against) for ``spec``: an
    example-robot-data robot name (``panda``, ``ur5_robot``, ``xarm7``, ``so100``, ``baxter``:
    the URDF file's stem) or a path to a URDF file."""
    share = erd_share()
    p = Path(spec).expanduser()
    if spec.endswith(".urdf") or "/" in spec:
        if not p.is_file():
            raise ChainError(f"no URDF file at {spec}")
        return p.resolve(), share
    robots = share / "example-robot-data" / "robots"
    hits = sorted(robots.glob(f"*/*/{spec}.urdf"))
    if not hits:
        raise ChainError(f"example-robot-data has no robot '{spec}'{_hint(spec, erd_names())}; "
                         "give its name (the URDF's file stem) or a path to a .urdf file")
    return hits[0], share


@lru_cache(maxsize=None)
def _full_model(urdf: str):
    pin = _pin()
    # Kinematics only: no meshes are needed, so package_dirs stays unused here.
    try:
        return pin.buildModelFromUrdf(urdf)
    except Exception as exc:  # Pinocchio's parser raises plain ValueError/RuntimeError
        raise ChainError(f"Pinocchio cannot read {urdf}: {str(exc).strip().splitlines()[0]}") from None


@dataclass(frozen=True)
class Chain:
    """A serial arm in a URDF: the moving joints from the base frame to the tip frame (the
    flange the pen is mounted on); every other joint is held at its neutral position."""

    urdf: Path
    share: Path
    base_frame: str
    tip_frame: str
    joints: tuple[str, ...]

    @property
    def model(self):
        return _full_model(str(self.urdf))


def check_frame(urdf: str, frame: str, what: str) -> None:
    """ChainError unless the URDF has a link called ``frame``."""
    pin = _pin()
    m = _full_model(str(resolve_urdf(urdf)[0]))
    links = [f.name for f in m.frames if f.type == pin.FrameType.BODY]
    if frame not in links:
        raise ChainError(f"the URDF has no link '{frame}' for the {what}{_hint(frame, links)}")


@lru_cache(maxsize=None)
def chain(urdf: str, base_frame: str | None, tip_frame: str, joints: tuple[str, ...]) -> Chain:
    """The checked chain: every joint exists, is a 1-DoF revolute or prismatic joint, lies on
    the path from the base frame to the tip frame, in order from base to tip."""
    pin = _pin()
    path, share = resolve_urdf(urdf)
    m = _full_model(str(path))
    base = base_frame or m.frames[1].name  # the root link
    check_frame(urdf, base, "base_frame")
    check_frame(urdf, tip_frame, "tip_frame")
    tip_joint = m.frames[m.getFrameId(tip_frame, pin.FrameType.BODY)].parentJoint
    base_joint = m.frames[m.getFrameId(base, pin.FrameType.BODY)].parentJoint
    on_path = list(m.supports[tip_joint])[1:]  # universe excluded, base to tip
    names = list(m.names)
    if len(set(joints)) != len(joints):
        raise ChainError(f"joints lists a joint twice: {list(joints)}")
    for j in joints:
        if j not in names:
            raise ChainError(f"the URDF has no joint '{j}'{_hint(j, names[1:])}")
        jm = m.joints[m.getJointId(j)]
        if jm.nq != 1 or jm.nv != 1:
            raise ChainError(f"joint '{j}' is a {jm.shortname()} (nq = {jm.nq}); only 1-DoF revolute or "
                             "prismatic joints with limits can be moving joints")
    chain_names = [names[i] for i in on_path if names[i] in joints or m.joints[i].nq]
    off = [j for j in joints if m.getJointId(j) not in on_path]
    if off:
        raise ChainError(f"joint{'s' if len(off) > 1 else ''} {', '.join(off)} "
                         f"{'are' if len(off) > 1 else 'is'} not on the chain from {base} to {tip_frame} "
                         f"(its joints: {', '.join(chain_names)})")
    if base_joint and base_joint in on_path:
        moving_below = [j for j in joints if m.getJointId(j) <= base_joint and m.getJointId(j) in m.supports[base_joint]]
        if moving_below:
            raise ChainError(f"base_frame {base} is moved by {', '.join(moving_below)}: the base must come "
                             "before every moving joint")
    order = sorted(joints, key=lambda j: on_path.index(m.getJointId(j)))
    if list(joints) != order:
        raise ChainError(f"joints must be listed from the base to the tip: {', '.join(order)}")
    if not 5 <= len(joints) <= 7:
        raise ChainError(f"the pen task needs 5 to 7 moving joints, got {len(joints)} ({', '.join(joints)})")
    ch = Chain(path, share, base, tip_frame, tuple(joints))
    try:
        _reduced(ch)
    except ValueError as exc:  # e.g. a joint and a link of the same name (so100's "gripper")
        raise ChainError(f"Pinocchio cannot hold the other joints of {path.name} fixed: "
                         f"{str(exc).strip().splitlines()[0]}") from None
    return ch


def urdf_limits(ch: Chain) -> dict[str, np.ndarray]:
    """The URDF's position and velocity limits of the moving joints, in the chain's order."""
    m = ch.model
    ids = [m.getJointId(j) for j in ch.joints]
    lo = np.array([m.lowerPositionLimit[m.joints[i].idx_q] for i in ids])
    hi = np.array([m.upperPositionLimit[m.joints[i].idx_q] for i in ids])
    vel = np.array([m.velocityLimit[m.joints[i].idx_v] for i in ids])
    return {"lower": lo, "upper": hi, "velocity": vel}


def _reduced(ch: Chain):
    """The model with every joint but the moving ones locked at its neutral position."""
    pin = _pin()
    full = ch.model
    lock = [full.getJointId(n) for n in full.names[1:] if n not in ch.joints]
    return pin.buildReducedModel(full, lock, pin.neutral(full))


def pen_rotation(axis) -> np.ndarray:
    """The smallest rotation taking z onto ``axis`` (identity for z itself): the pen frame
    in the flange frame, its z the pen axis."""
    z = np.asarray(axis, float) / np.linalg.norm(axis)
    c = float(z[2])
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    v = np.array([-z[1], z[0], 0.0])  # e_z × z
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1 + c)


def pen_tip_placement(ch: Chain, offset, axis) -> np.ndarray:
    """The pen tip's pose (4 × 4, its z the pen axis) in the frame of the last moving joint
    (the child link of that joint): the tip frame's placement times the pen mount."""
    pin = _pin()
    m = _reduced(ch)
    f = m.frames[m.getFrameId(ch.tip_frame, pin.FrameType.BODY)]
    if m.names[f.parentJoint] != ch.joints[-1]:
        raise PluginError(f"{ch.tip_frame} does not hang off {ch.joints[-1]}")
    mount = pin.SE3(pen_rotation(axis), np.asarray(offset, float))
    return (f.placement * mount).homogeneous.copy()


def base_placement(ch: Chain) -> np.ndarray:
    """The base frame in the URDF's root frame (4 × 4), the other joints at neutral."""
    pin = _pin()
    m = _reduced(ch)
    d = m.createData()
    pin.framesForwardKinematics(m, d, pin.neutral(m))
    return d.oMf[m.getFrameId(ch.base_frame, pin.FrameType.BODY)].homogeneous.copy()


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
    kin: tuple | None = None  # (Jacobian, tip position, tip rotation) at q

    @property
    def ok(self) -> bool:
        return self.pos_err < POS_TOL and self.axis_err < AXIS_TOL


class ArmModel:
    """A serial arm (``chain``) with a pen mounted on its tip frame: ``offset`` from the
    flange, along ``axis`` (both in the flange frame). Positions are in the URDF's root frame.

    ``lower``/``upper`` may be narrower than the URDF's; the IK keeps inside them.
    """

    def __init__(self, ch: Chain, offset=(0.0, 0.0, 0.1), axis=(0.0, 0.0, 1.0),
                 lower: np.ndarray | None = None, upper: np.ndarray | None = None):
        pin = _pin()
        self.pin = pin
        self.chain = ch
        model = _reduced(ch)
        fid = model.getFrameId(ch.tip_frame, pin.FrameType.BODY)
        f = model.frames[fid]
        place = pin.SE3(pen_tip_placement(ch, offset, axis))  # in the frame of the last moving joint
        self.tip = model.addFrame(pin.Frame("pen_tip", f.parentJoint, fid, place, pin.FrameType.OP_FRAME))
        self.model, self.data = model, model.createData()
        self.joint_names = tuple(ch.joints)
        self.n = len(ch.joints)
        lim = urdf_limits(ch)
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
              null_gain: float = NULL_GAIN, settle: int = 0, basis: np.ndarray | None = None,
              at: tuple | None = None) -> Solve:
        """Pen tip at ``target`` with the pen axis along unit ``axis``; roll free.

        ``settle`` extra steps after convergence let the null-space pull finish, so a path
        that starts here does not begin with a fast self-motion. ``basis`` is
        ``_plane_basis(axis)`` if the caller has it; ``at`` is a previous :class:`Solve`'s
        ``kin`` when ``q0`` is its ``q`` (the Jacobian and tip pose there, not recomputed).
        """
        pin, model, data, tip, rf = self.pin, self.model, self.data, self.tip, self._rf
        if at is None:
            q = np.minimum(np.maximum(np.asarray(q0, float), self.lower), self.upper)
        else:
            q = q0.copy()  # a previous solve's posture: inside the limits already
        target = np.asarray(target, float)
        axis = np.asarray(axis, float)
        B = _plane_basis(axis) if basis is None else basis
        err = np.empty(2)
        it = 0
        for it in range(max_iter + 1):
            if at is None:
                Jf = pin.computeFrameJacobian(model, data, q, tip, rf)
                M = data.oMf[tip]
                at = (Jf, M.translation.copy(), M.rotation.copy())
            # The step is skipped on the last pass: that pass only measures the error.
            if _dls_step(at[0], at[1], at[2], target, axis, B, q, self.mid, self._wn,
                         self.lower, self.upper, DAMPING, null_gain, POS_TOL, AXIS_TOL,
                         it < max_iter, it < settle, err):
                break
            if it < max_iter:
                at = None  # q has moved
        return Solve(q, float(err[0]), float(err[1]), it, at)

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
        Q = np.empty((len(targets), self.n))
        q = np.asarray(q0, float)
        axis = np.asarray(axis, float)
        B = _plane_basis(axis)
        kin = None  # the last solve's Jacobian and pose at q: the next warm start's first pass
        for i, p in enumerate(targets):
            if i == 0 and not continue_from:
                s = self.solve(p, axis, q, MAX_ITER_COLD, settle=SETTLE, basis=B)
            else:
                s = self.solve(p, axis, q, basis=B, at=kin)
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
            kin = s.kin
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
