"""Ruckig streaming of a solved reference at the control rate, with a safe stop.

Ruckig is given the reference's full state (position, velocity, acceleration) a short
look-ahead ahead, with that look-ahead as the minimum duration, so it arrives on time and
never leaves the jerk, acceleration and velocity limits. It re-plans every tick up to
200 Hz and every 5 ms above (commands in between are sampled from its trajectory), so
1 kHz costs little more planning than 200 Hz. SIGINT, SIGTERM or a
failing transport switch Ruckig to its velocity interface with a zero target: the arm
decelerates to standstill within the limits, then the pen is lifted off the board.
"""
from __future__ import annotations

import math
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ergoframe.errors import ErgoframeError
from ergoframe.run import STOP_SIGNALS

from .dependencies import require
from .planning import PHASES
from .timing import Limits, Segment

__all__ = ["StreamResult", "Streamer", "StopRequest", "StreamStopped", "stop_on_signals"]

_STOP_TICKS_MAX = 100_000  # a braking that takes longer than this is a bug, not a stop
_LATE_TICKS = 3  # a re-plan Ruckig fails on is tried again this many ticks later at most


class StopRequest:
    """A thread-safe stop flag carrying the reason (a signal name, a transport error)."""

    def __init__(self):
        self._event = threading.Event()
        self.reason: str | None = None

    def set(self, reason: str) -> None:
        if not self._event.is_set():
            self.reason = reason
            self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()


class StreamStopped(ErgoframeError):
    """The stream was stopped safely (signal or transport failure); no run is written."""

    def __init__(self, msg: str, reason: str, result: StreamResult | None = None):
        super().__init__(msg)
        self.reason, self.result = reason, result
        # Shell convention for a process ended by a signal: 128 + its number.
        sig = getattr(signal, reason, None) if reason.startswith("SIG") else None
        self.exit_code = 128 + int(sig) if sig is not None else 1


@contextmanager
def stop_on_signals(stop: StopRequest, signals=STOP_SIGNALS):
    """While streaming, every stop signal (SIGINT, SIGTERM, SIGHUP, …) requests a safe stop —
    brake, lift the pen — instead of ending the process; one the caller ignores (SIGHUP under
    nohup) stays ignored.

    Handlers can only be installed from the main thread; elsewhere the caller's own
    StopRequest is the only way to stop. Previous handlers are restored afterwards.
    """
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    old = {}

    def handler(signum, frame):
        stop.set(signal.Signals(signum).name)

    for s in signals:
        if signal.getsignal(s) is not signal.SIG_IGN:
            old[s] = signal.signal(s, handler)
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@dataclass
class StreamResult:
    """Every command sent, one row per control tick (t, q, qd, qdd, jerk, phase index,
    the reference's path parameter s)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    jerk: np.ndarray
    phase: np.ndarray
    s: np.ndarray
    stopped: str | None = None
    stop_tick: int | None = None
    transport_errors: list[str] = field(default_factory=list)
    late_replans: int = 0  # re-plans Ruckig's solver failed on, solved a tick or more later

    def phase_mask(self, name: str) -> np.ndarray:
        return self.phase == PHASES.index(name)


class Streamer:
    """Streams references through Ruckig at period ``dt``; ``lookahead`` in seconds.

    Ruckig re-plans toward the reference every ``replan`` seconds (at least every tick
    below 1 / replan Hz) and every tick's command is sampled from its current jerk-limited
    trajectory, so at 1 kHz the commands are as fine as the rate while the planning work
    stays that of 200 Hz.
    """

    def __init__(self, limits: Limits, dt: float, lookahead: float, replan: float = 0.005):
        self.rk = require("ruckig", "Ruckig", "ruckig", ErgoframeError)
        self.limits = limits
        self.dof = len(limits.lower)
        self.dt = float(dt)
        self.L = max(1, int(round(lookahead / dt)))
        self.m = max(1, min(self.L, int(round(replan / dt))))
        self.late_replans = 0  # of the current run (_update)

    def _input(self):
        rk, lim = self.rk, self.limits
        inp = rk.InputParameter(len(lim.lower))
        inp.max_velocity = lim.velocity
        inp.max_acceleration = lim.acceleration
        inp.max_jerk = lim.jerk
        inp.min_position = lim.lower
        inp.max_position = lim.upper
        return inp

    def run(self, ref: dict[str, np.ndarray], send: Callable[[int, float, np.ndarray, np.ndarray, np.ndarray, int],
                                                             None] | None = None,
            stop: StopRequest | None = None, lift: Callable[[np.ndarray], Segment] | None = None,
            realtime: bool = False) -> StreamResult:
        """Follow ``ref`` (keys q, qd, qdd, phase, s at the control rate, at rest at both
        ends). ``send(tick, t, q, qd, qdd, phase)`` delivers each command; if it raises,
        that is a transport failure and the arm is stopped. ``lift(q)`` gives the pen
        lift from a standstill posture."""
        rk = self.rk
        stop = stop or StopRequest()
        self.late_replans = 0
        n = len(self.limits.lower)
        otg = rk.Ruckig(n, self.dt)
        inp = self._input()
        out = rk.OutputParameter(n)
        cols = _Columns(self.dt, n, len(ref["q"]) + 64)
        errors: list[str] = []
        pace = _Pacer(self.dt) if realtime else None

        def deliver(k: int, phase: int) -> None:
            if pace is not None and k > 0:
                pace.wait()
            if send is not None:
                try:
                    send(k, k * self.dt, *(a.copy() for a in cols.last()), phase)
                except Exception as exc:  # any failure of the transport stops the arm
                    errors.append(f"{type(exc).__name__}: {exc}")
                    stop.set(f"transport failure ({type(exc).__name__}: {exc})")

        # Tick 0 is the reference's first (rest) state.
        q0 = np.asarray(ref["q"][0], float)
        cols.add(q0.tolist(), [0.0] * n, [0.0] * n)
        inp.current_position = q0
        inp.current_velocity = np.zeros(n)
        inp.current_acceleration = np.zeros(n)
        deliver(0, int(ref["phase"][0]))
        if pace is not None:
            pace.start()
        n_ref = self._track(otg, inp, out, ref["q"], ref["qd"], ref["qdd"], cols, deliver, ref["phase"], stop)
        phase = list(np.asarray(ref["phase"])[np.minimum(np.arange(n_ref), len(ref["q"]) - 1)])
        s = list(np.asarray(ref["s"], float)[np.minimum(np.arange(n_ref), len(ref["q"]) - 1)])
        stop_tick = None
        if stop.is_set():
            stop_tick = len(cols) - 1
            phase += [PHASES.index("stop")] * self._brake(otg, inp, out, cols, deliver)
            if lift is not None:
                ph, ticks = self._lift(lift(cols.last()[0].copy()), out, cols, deliver)
                phase += [ph] * ticks
            s += [np.nan] * (len(cols) - len(s))  # no reference after the stop
        t = np.arange(len(cols)) * self.dt
        q, qd, qdd, jk = cols.arrays()
        return StreamResult(t=t, q=q, qd=qd, qdd=qdd, jerk=jk, phase=np.asarray(phase, int), s=np.asarray(s, float),
                            stopped=stop.reason, stop_tick=stop_tick, transport_errors=errors,
                            late_replans=self.late_replans)

    def _brake(self, otg, inp, out, cols: "_Columns", deliver) -> int:
        """From the last command to standstill: velocity interface, zero target, the full
        limits. Returns the ticks it took."""
        rk = self.rk
        _set_current(inp, cols)
        inp.control_interface = rk.ControlInterface.Velocity
        inp.target_velocity = np.zeros(self.dof)
        inp.target_acceleration = np.zeros(self.dof)
        inp.minimum_duration = None
        ph = PHASES.index("stop")
        n0 = len(cols)
        for _ in range(_STOP_TICKS_MAX):
            res = otg.update(inp, out)
            cols.add(out.new_position, out.new_velocity, out.new_acceleration)
            deliver(len(cols) - 1, ph)
            out.pass_to_input(inp)
            if res == rk.Result.Finished:
                break
        return len(cols) - n0

    def _lift(self, seg: Segment, out, cols: "_Columns", deliver) -> tuple[int, int]:
        """The pen lift ``seg`` from the standstill, followed like a reference by a fresh Ruckig;
        returns its phase index and the ticks it took."""
        n0 = len(cols)
        never = StopRequest()  # after a stop there is no further fallback than standing still
        otg = self.rk.Ruckig(self.dof, self.dt)
        inp = self._input()
        inp.current_position = seg.q[0]
        inp.current_velocity = np.zeros(self.dof)
        inp.current_acceleration = np.zeros(self.dof)
        ph = PHASES.index(seg.phase)
        self._track(otg, inp, out, seg.q, seg.qd, seg.qdd, cols, deliver, np.full(len(seg), ph), never)
        return ph, len(cols) - n0

    def _update(self, otg, inp, out):
        """``otg.update(inp, out)``, the Ruckig instance used and the new command (q, q̇, q̈ as
        lists). Where Ruckig's solver fails on a state it should solve (rare inputs, e.g. on the
        final approach to rest: it raises, or returns a non-finite command), a fresh instance is
        asked for the same target a tick later, up to ``_LATE_TICKS`` ticks: the limits still
        hold, the arm arrives that much behind."""
        first = inp.minimum_duration or 0.0
        for late in range(_LATE_TICKS + 1):
            if late:
                otg = self.rk.Ruckig(self.dof, self.dt)
                inp.minimum_duration = first + late * self.dt
            try:
                res = otg.update(inp, out)
            except self.rk.RuckigError:
                if late == _LATE_TICKS:
                    raise
                continue
            cmd = out.new_position, out.new_velocity, out.new_acceleration
            # a NaN or an infinity anywhere makes the sum non-finite; plain floats: this runs
            # at the re-plan rate, where numpy's per-call overhead shows
            if math.isfinite(sum(cmd[0]) + sum(cmd[1]) + sum(cmd[2])):
                if late:
                    self.late_replans += 1
                return res, otg, cmd
        raise self.rk.RuckigError(f"[ruckig] a non-finite command {_LATE_TICKS} ticks late")

    def _track(self, otg, inp, out, q_ref, qd_ref, qdd_ref, cols: "_Columns", deliver, phases,
               stop: StopRequest) -> int:
        """Ticks 1 … toward the end of the reference (at rest); returns how many ticks ``cols``
        holds for it (tick 0 included). Stops early when ``stop`` is set."""
        rk, L, m, dt = self.rk, self.L, self.m, self.dt
        M = len(q_ref)
        ql, qdl, qddl = (np.asarray(a, float) for a in (q_ref, qd_ref, qdd_ref))
        phases = np.asarray(phases)
        last = np.asarray(q_ref[-1], float)
        n_start = len(cols) - 1  # the tick the reference's first sample sits at
        add = cols.add
        k, k0, traj, done = 1, 1, None, False
        while k < M + _STOP_TICKS_MAX and not stop.is_set():
            if (k - 1) % m == 0:  # re-plan from the last command toward the reference
                _set_current(inp, cols)
                j = min(k - 1 + L, M - 1)
                inp.target_position = ql[j]
                inp.target_velocity = qdl[j]
                inp.target_acceleration = qddl[j]
                inp.minimum_duration = (j - k + 1) * dt if j > k - 1 else None
                try:
                    res, otg, cmd = self._update(otg, inp, out)
                except rk.RuckigError as exc:
                    if k >= M - 1 and np.abs(cols.last()[0] - last).max() < 1e-6:
                        break  # at the final rest state to rounding: done
                    stop.set(f"Ruckig failed ({str(exc).strip().splitlines()[0]})")
                    break
                traj, k0 = out.trajectory, k
                add(*cmd)
                done = res != rk.Result.Working
            else:  # between re-plans: sample the current Ruckig trajectory
                tk = (k - k0 + 1) * dt
                add(*traj.at_time(tk))
                done = tk >= traj.duration
            deliver(n_start + k, int(phases[min(k, M - 1)]))
            k += 1
            if k >= M and (done or (np.abs(cols.last()[0] - last).max() < 1e-9 and
                                    np.abs(cols.last()[1]).max() < 1e-9)):
                break
        return len(cols) - n_start


def _set_current(inp, cols: "_Columns") -> None:
    inp.current_position, inp.current_velocity, inp.current_acceleration = cols.last()


class _Columns:
    """The commands so far, in preallocated arrays: keeping Ruckig's outputs as Python lists
    would leave millions of float objects for the garbage collector to walk at 1 kHz."""

    def __init__(self, dt: float, dof: int, capacity: int = 1024):
        self.dt = dt
        self.n = 0
        self._a = np.empty((3, max(capacity, 16), dof))

    def add(self, q, qd, qdd) -> None:
        n = self.n
        if n == self._a.shape[1]:
            self._a = np.concatenate([self._a, np.empty_like(self._a)], axis=1)
        a = self._a
        a[0, n] = q
        a[1, n] = qd
        a[2, n] = qdd
        self.n = n + 1

    def last(self):
        """The latest command: q, q̇, q̈ (views)."""
        a, n = self._a, self.n - 1
        return a[0, n], a[1, n], a[2, n]

    def __len__(self) -> int:
        return self.n

    def arrays(self):
        """q, q̇, q̈ and the jerk of each tick: the change of q̈ over the tick before it (Ruckig's
        jerk averaged over that tick, so within its limit wherever Ruckig's is)."""
        q, qd, qdd = (self._a[i, :self.n].copy() for i in range(3))
        jerk = np.zeros_like(qdd)
        jerk[1:] = np.diff(qdd, axis=0) / self.dt
        return q, qd, qdd, jerk


class _Pacer:
    """Absolute deadlines every dt, so sleeping jitter does not accumulate into drift."""

    def __init__(self, dt: float):
        self.dt = dt
        self.next = None

    def start(self) -> None:
        self.next = time.perf_counter() + self.dt

    def wait(self) -> None:
        if self.next is None:
            self.start()
        delay = self.next - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        self.next += self.dt
