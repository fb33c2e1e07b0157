"""The ``arm`` backend: a planned canvas path → a solved, timed, jerk-limited joint stream for
any serial arm of 5 to 7 moving joints described by its profile (docs/arms.md).

The pipeline (pipeline.py) solves, streams and evaluates; this backend puts each command on
the wire through its transport and writes what the run leaves: joints.csv and the summary.
"""
from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ergoframe import registry
from ergoframe.errors import PlanningError, deprecated
from ergoframe.interfaces import Backend, Execution

from .params import ArmParams, BaxterParams
from .pipeline import ArmPipeline, motion_summary
from .planning import PHASES, Motion, _check_clearance, _joint_move
from .timing import parametrize
from .stream import StopRequest, StreamResult, StreamStopped, stop_on_signals

__all__ = ["ArmBackend", "BaxterBackend"]


class ArmBackend(Backend):
    """A serial arm drawing on a board, every robot fact from the profile: see docs/arms.md."""

    name = "arm"
    Params = ArmParams
    renamed_params: ClassVar[dict[str, str]] = {"pen_speed": "approach_speed"}  # old → new

    def __init__(self, _where: str = "", **params: Any):
        super().__init__(_where, **params)
        tp = self.params.transport
        cls = registry.load("transport", tp.name)
        self.transport = cls(_where=f"{_where}.transport.params" if _where else "transport.params", **tp.params)

    def pipeline(self) -> ArmPipeline:
        return ArmPipeline(self.params)

    @classmethod
    def conformance_params(cls, kind: str, params) -> dict | None:
        """Backend-parameter overrides for the conformance suite: ``unreachable`` (a board far
        out of reach), ``paced`` (streaming at the robot's pace, so a signal lands mid-stream)."""
        if kind == "unreachable":
            board = params.board.model_dump()
            board["center"] = [10.0 * (1.0 + abs(c)) for c in board["center"]]
            return {"board": board}
        if kind == "paced":
            return {"transport": {"name": "file", "params": {"realtime": True}}}
        return None

    def conformance_limits(self, run_dir) -> list[str]:
        """What in a run's joints.csv breaks this profile's limits (position, and velocity from
        the commanded positions' differences); empty when nothing does."""
        from ergoframe.run import read_csv  # noqa: PLC0415

        cols = read_csv(run_dir / "joints.csv")
        lo, hi, vel = self.params.limits_arrays()[:3]
        Q = np.stack([cols[j] for j in self.params.joints], 1)
        qd = np.abs(np.diff(Q, axis=0)) / np.diff(cols["t"])[:, None]
        bad = []
        for i, j in enumerate(self.params.joints):
            if Q[:, i].min() < lo[i] - 1e-9 or Q[:, i].max() > hi[i] + 1e-9:
                bad.append(f"{j} leaves [{lo[i]:.3f}, {hi[i]:.3f}]: {Q[:, i].min():.3f} … {Q[:, i].max():.3f}")
            if qd[:, i].max() > vel[i] * 1.001:
                bad.append(f"{j} moves at {qd[:, i].max():.3f} rad/s, over its {vel[i]:g}")
        return bad

    def place(self, size: tuple[float, float], **options: float) -> str:
        """A board this arm reaches everywhere with margin, as a profile excerpt (place.py)."""
        from .place import excerpt, place  # noqa: PLC0415 - only `ergoframe place` needs it

        return excerpt(place(self.params, size, **options))

    def execute(self, plan, job, run_dir):
        pipe = self.pipeline()
        t, xy = np.asarray(plan.t, float), np.asarray(plan.pen, float)
        motion = pipe.solve(t, xy, job.size, plan.pen_down)  # everything is solved before anything moves
        res = self._stream(pipe, motion, run_dir)
        ev = pipe.evaluate(res, motion, t, xy)
        _write_joints(run_dir, pipe.joint_names, res)
        t_draw = ev["t"] - ev["t"][0]
        return Execution(t=t_draw, xy=ev["xy"], columns={"plan_t": ev["s"], "height": ev["height"]},
                         pen_down=None if ev["pen"].all() else ev["pen"],
                         summary=self._summary(motion, ev, res), seconds=float(res.t[-1]))

    def _stream(self, pipe: ArmPipeline, motion: Motion, run_dir) -> StreamResult:
        """Every command through the transport; StreamStopped (no run written) after a safe stop."""
        tr = self.transport
        names = pipe.joint_names
        stop = StopRequest()

        def send(k, tk, q, qd, qdd, phase):
            fault = tr.fault()
            if fault is not None and not stop.is_set():  # e.g. the middleware went away: brake, lift
                stop.set(f"transport failure ({fault})")
            tr.send({"seq": k, "time": round(tk, 6), "mode": "position", "names": names,
                     "positions": q.tolist(), "velocities": qd.tolist(), "accelerations": qdd.tolist(),
                     "phase": PHASES[phase]})

        try:
            tr.open(names, self.params.control_rate, run_dir)
            current = tr.prepare(motion.segments[0].q[0].tolist())
            if current is not None:  # the robot is elsewhere: move to the start posture first
                _approach_from(pipe, motion, np.asarray(current, float))
            with stop_on_signals(stop):
                res = pipe.stream(motion, send=send, stop=stop, realtime=tr.paced)
        finally:
            tr.close()
        if res.stopped:
            failed = len(res.transport_errors)
            if failed:  # only what the transport took can have moved the arm
                done = (f"{len(res.t) - failed} of {len(res.t)} commands were sent without an error, so the braking "
                        "and the pen lift may not have reached the arm (a robot that gets no commands holds its "
                        "last position)")
            else:
                done = f"the arm decelerated to standstill and lifted the pen; {len(res.t)} commands sent"
            raise StreamStopped(f"stopped by {res.stopped} at t = {res.t[res.stop_tick]:.2f} s of the stream: "
                                f"{done}; no run directory written", res.stopped, res)
        return res

    def _summary(self, motion: Motion, ev: dict[str, Any], res: StreamResult) -> dict[str, Any]:
        return {
            "arm": self.params.robot_label,
            "joints": list(self.params.joints),
            "control_rate": self.params.control_rate,
            "tracking_rms_mm": ev["tracking_rms_mm"],
            "tracking_max_mm": ev["tracking_max_mm"],
            "timing_rms_mm": ev["timing_rms_mm"],
            "timing_max_mm": ev["timing_max_mm"],
            "pen_height_max_mm": ev["pen_height_max_mm"],
            "limit_usage": ev["limit_usage"],
            **motion_summary(motion, ev, res),
            "board_pose_note": "maps canvas (x, y, height above the board) to the base frame",
            "phases": list(PHASES),
            "transport": self.transport.summary(),
        }


class BaxterBackend(ArmBackend):
    """The ``baxter`` backend of earlier releases: the arm backend with Baxter's facts filled in
    from ``arm`` and ``pen_length``. Deprecated: use ``backend: {name: arm}`` (robots/baxter.yaml)."""

    name = "baxter"
    Params = BaxterParams
    alias_of = "arm"  # the conformance suite checks the backend it stands for

    def __init__(self, _where: str = "", **params: Any):
        deprecated("backend 'baxter' is deprecated: use backend 'arm' with the Baxter facts of robots/baxter.yaml "
                   "(the old name is accepted until the next release)")
        super().__init__(_where, **params)


def _approach_from(pipe: ArmPipeline, motion: Motion, q0: np.ndarray) -> None:
    """Put a joint-space move from ``q0`` (where the transport found the arm) to the motion's
    start in front of the motion, timed within the limits and checked like the planned
    approach (inside the position limits, the pen clear of the board)."""
    lim, names = pipe.limits, pipe.joint_names
    bad = [f"{names[j]} = {q0[j]:.3f} rad (limits [{lim.lower[j]:.3f}, {lim.upper[j]:.3f}])"
           for j in range(len(q0)) if not lim.lower[j] <= q0[j] <= lim.upper[j]]
    if bad:
        raise PlanningError(f"the arm is outside its position limits, so no approach to the start posture is "
                            f"planned: {', '.join(bad)}; move it inside them first")
    Q, h = _joint_move(q0, motion.segments[0].q[0], lim, pipe.dt)
    _check_clearance(pipe.arm, motion.board, Q, "approach from where the arm is", pipe.p.pen_lift)
    seg = parametrize(Q, h, lim, pipe.dt, "approach")
    motion.segments.insert(0, seg)
    secs = motion.info.setdefault("phase_seconds", {})
    secs["approach"] = secs.get("approach", 0.0) + (len(seg) - 1) * pipe.dt


def _write_joints(run_dir, names: list[str], res: StreamResult) -> None:
    """joints.csv: t, the joint positions, velocities, accelerations, the phase index."""
    cols = {"t": res.t}
    for j, n in enumerate(names):
        cols[n] = res.q[:, j]
    for j, n in enumerate(names):
        cols[f"{n}_vel"] = res.qd[:, j]
    for j, n in enumerate(names):
        cols[f"{n}_acc"] = res.qdd[:, j]
    cols["phase"] = res.phase.astype(float)
    run_dir.write_csv("joints.csv", cols)
