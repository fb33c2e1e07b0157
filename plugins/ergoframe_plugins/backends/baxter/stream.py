"""Ruckig streaming of a solved reference at the control rate, with a safe stop.

Each tick Ruckig is given the reference's full state (position, velocity, acceleration) a
short look-ahead ahead, with that look-ahead as the minimum duration, so it arrives on
time and never leaves the jerk, acceleration and velocity limits. SIGINT, SIGTERM or a
failing transport switch Ruckig to its velocity interface with a zero target: the arm
decelerates to standstill within the limits, then the pen is lifted off the board.
"""
from __future__ import annotations

import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ergoframe.errors import ErgoframeError

from .motion import PHASES, Limits, Segment

__all__ = ["StreamResult", "Streamer", "StopRequest", "stop_on_signals"]

_STOP_TICKS_MAX = 100_000  # a braking that takes longer than this is a bug, not a stop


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


@contextmanager
def stop_on_signals(stop: StopRequest, signals=(signal.SIGINT, signal.SIGTERM)):
    """While streaming, SIGINT/SIGTERM request a safe stop instead of killing the process.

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

    def phase_mask(self, name: str) -> np.ndarray:
        return self.phase == PHASES.index(name)


def _ruckig():
    try:
        import ruckig
    except ImportError as exc:
        raise ErgoframeError(f"the baxter backend needs Ruckig (pip install ruckig): {exc}") from None
    return ruckig


class Streamer:
    """Streams references through Ruckig at period ``dt``; ``lookahead`` in seconds."""

    def __init__(self, limits: Limits, dt: float, lookahead: float):
        self.rk = _ruckig()
        self.limits = limits
        self.dt = float(dt)
        self.L = max(1, int(round(lookahead / dt)))

    def _input(self):
        rk, lim = self.rk, self.limits
        inp = rk.InputParameter(7)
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
        otg = rk.Ruckig(7, self.dt)
        inp = self._input()
        out = rk.OutputParameter(7)
        q_ref, qd_ref, qdd_ref = ref["q"], ref["qd"], ref["qdd"]
        M = len(q_ref)
        inp.current_position = q_ref[0]
        inp.current_velocity = np.zeros(7)
        inp.current_acceleration = np.zeros(7)
        rows: list[tuple] = []
        errors: list[str] = []
        pace = _Pacer(self.dt) if realtime else None

        def emit(phase: int, s: float, jerk) -> None:
            k = len(rows)
            q, qd, qdd = np.array(out.new_position), np.array(out.new_velocity), np.array(out.new_acceleration)
            rows.append((k * self.dt, q, qd, qdd, np.array(jerk), phase, s))
            if pace is not None:
                pace.wait()
            if send is not None:
                try:
                    send(k, k * self.dt, q, qd, qdd, phase)
                except Exception as exc:  # any failure of the transport stops the arm
                    errors.append(f"{type(exc).__name__}: {exc}")
                    stop.set(f"transport failure ({type(exc).__name__}: {exc})")

        # Tick 0 is the reference's first (rest) state.
        out_first = (q_ref[0], np.zeros(7), np.zeros(7))
        rows.append((0.0, *[np.array(a) for a in out_first], np.zeros(7), int(ref["phase"][0]), float(ref["s"][0])))
        if send is not None:
            try:
                send(0, 0.0, *out_first, int(ref["phase"][0]))
            except Exception as exc:
                errors.append(f"{type(exc).__name__}: {exc}")
                stop.set(f"transport failure ({type(exc).__name__}: {exc})")
        if pace is not None:
            pace.start()

        k = 1
        while k < M + _STOP_TICKS_MAX and not stop.is_set():
            j = min(k - 1 + self.L, M - 1)
            inp.target_position = q_ref[j]
            inp.target_velocity = qd_ref[j]
            inp.target_acceleration = qdd_ref[j]
            inp.minimum_duration = (j - k + 1) * self.dt if j > k - 1 else None
            try:
                res = otg.update(inp, out)
            except rk.RuckigError as exc:
                if k >= M - 1 and np.abs(np.array(inp.current_position) - q_ref[-1]).max() < 1e-6:
                    break  # at the final rest state to rounding: done
                stop.set(f"Ruckig failed ({str(exc).strip().splitlines()[0]})")
                break
            jerk = out.new_jerk
            i = min(k, M - 1)
            emit(int(ref["phase"][i]), float(ref["s"][i]), jerk)
            out.pass_to_input(inp)
            k += 1
            if k >= M and (res == rk.Result.Finished or
                           (np.abs(np.array(inp.current_position) - q_ref[-1]).max() < 1e-9 and
                            np.abs(np.array(inp.current_velocity)).max() < 1e-9)):
                break
        stop_tick = None
        if stop.is_set():
            stop_tick = len(rows) - 1
            # Brake: velocity interface, zero target, the full limits.
            inp.control_interface = rk.ControlInterface.Velocity
            inp.target_velocity = np.zeros(7)
            inp.target_acceleration = np.zeros(7)
            inp.minimum_duration = None
            for _ in range(_STOP_TICKS_MAX):
                res = otg.update(inp, out)
                emit(PHASES.index("stop"), np.nan, out.new_jerk)
                out.pass_to_input(inp)
                if res == rk.Result.Finished:
                    break
            # Make the standstill exact for what follows (Ruckig ends at |v| ~ 1e-15).
            q_stop = np.array(out.new_position)
            if lift is not None:
                seg = lift(q_stop)
                sub = Streamer(self.limits, self.dt, self.L * self.dt)
                tail = sub._follow(seg, emit_rows=rows, send=send, errors=errors, pace=pace)
                del tail
        t, q, qd, qdd, jk, ph, s = (np.array(c) for c in zip(*rows))
        return StreamResult(t=t, q=q, qd=qd, qdd=qdd, jerk=jk, phase=ph.astype(int), s=s.astype(float),
                            stopped=stop.reason, stop_tick=stop_tick, transport_errors=errors)

    def _follow(self, seg: Segment, emit_rows: list, send, errors: list, pace) -> None:
        """Stream one at-rest-to-at-rest segment after a stop (no further stop possible)."""
        rk = self.rk
        otg = rk.Ruckig(7, self.dt)
        inp = self._input()
        out = rk.OutputParameter(7)
        inp.current_position = seg.q[0]
        inp.current_velocity = np.zeros(7)
        inp.current_acceleration = np.zeros(7)
        M = len(seg)
        ph = PHASES.index(seg.phase)
        k = 1
        while k < M + _STOP_TICKS_MAX:
            j = min(k - 1 + self.L, M - 1)
            inp.target_position = seg.q[j]
            inp.target_velocity = seg.qd[j]
            inp.target_acceleration = seg.qdd[j]
            inp.minimum_duration = (j - k + 1) * self.dt if j > k - 1 else None
            try:
                res = otg.update(inp, out)
            except rk.RuckigError:
                break  # after a stop there is no further fallback than standing still
            n = len(emit_rows)
            qq, qv, qa = np.array(out.new_position), np.array(out.new_velocity), np.array(out.new_acceleration)
            emit_rows.append((n * self.dt, qq, qv, qa, np.array(out.new_jerk), ph, np.nan))
            if pace is not None:
                pace.wait()
            if send is not None:
                try:
                    send(n, n * self.dt, qq, qv, qa, ph)
                except Exception as exc:
                    errors.append(f"{type(exc).__name__}: {exc}")
            out.pass_to_input(inp)
            k += 1
            if k >= M and (res == rk.Result.Finished or
                           (np.abs(np.array(inp.current_position) - seg.q[-1]).max() < 1e-9 and
                            np.abs(np.array(inp.current_velocity)).max() < 1e-9)):
                break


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
