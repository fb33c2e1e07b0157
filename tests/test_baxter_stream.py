"""The solved motion streamed through the real Ruckig: limits on every sample, tracking,
safe stop on a transport failure and on a real SIGINT, the run directory."""
from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from ergoframe.draw import draw
from ergoframe.run import read_csv
from ergoframe_plugins.backends.arm import BaxterParams, BaxterPipeline
from ergoframe_plugins.backends.arm.planning import PHASES, hop_path, solve_hop
from ergoframe_plugins.backends.arm.stream import StopRequest
from ergoframe_plugins.transports.udp import UdpTransport

SIZE = (0.4, 0.3)
TOL = 1e-9


def lissajous(duration=10.0, dt=0.01):
    t = np.arange(0, duration + dt / 2, dt)
    w = 2 * np.pi / duration
    xy = np.c_[0.2 + 0.15 * np.sin(2 * w * t), 0.15 + 0.1 * np.sin(3 * w * t + 0.4)]
    return t, xy


@pytest.fixture(scope="module")
def pipe():
    return BaxterPipeline(BaxterParams())


@pytest.fixture(scope="module")
def streamed(pipe):
    t, xy = lissajous()
    motion = pipe.solve(t, xy, SIZE)
    return t, xy, motion, pipe.stream(motion)


def check_limits(pipe, q, qd, qdd, jerk):
    lim = pipe.limits
    assert (q >= lim.lower - TOL).all() and (q <= lim.upper + TOL).all()
    assert (np.abs(qd) <= lim.velocity * (1 + TOL)).all(), np.abs(qd / lim.velocity).max()
    assert (np.abs(qdd) <= lim.acceleration * (1 + TOL)).all(), np.abs(qdd / lim.acceleration).max()
    assert (np.abs(jerk) <= lim.jerk * (1 + TOL)).all(), np.abs(jerk / lim.jerk).max()


def test_every_streamed_sample_is_within_the_limits(pipe, streamed):
    *_, res = streamed
    check_limits(pipe, res.q, res.qd, res.qdd, res.jerk)
    # Positions follow the velocities (a jerk switch inside a tick keeps this from being exact).
    dq = 0.5 * (res.qd[1:] + res.qd[:-1]) * pipe.dt
    assert np.abs(np.diff(res.q, axis=0) - dq).max() < 1e-4


def test_the_motion_runs_start_to_start_through_every_phase(pipe, streamed):
    *_, res = streamed
    order = [PHASES[p] for p in res.phase[np.r_[True, np.diff(res.phase) != 0]]]
    assert order == ["approach", "pen_down", "draw", "pen_up", "return"]
    np.testing.assert_allclose(res.q[0], pipe.p.start_posture)
    np.testing.assert_allclose(res.q[-1], pipe.p.start_posture, atol=1e-6)
    assert np.abs(res.qd[-1]).max() < 1e-6 and res.stopped is None


def test_pen_tip_tracks_the_planned_path_within_a_millimetre(pipe, streamed):
    t, xy, motion, res = streamed
    ev = pipe.evaluate(res, motion, t, xy)
    assert ev["tracking_max_mm"] < 1.0 and ev["timing_max_mm"] < 1.0
    assert ev["pen_height_max_mm"] < 1.0
    # Off the drawing the pen is lifted: the pen-up ends pen_lift above the board.
    P, _ = pipe.arm.fk_many(res.q[res.phase_mask("pen_up")][-1:])
    _, h = motion.board.canvas(P)
    assert h[0] == pytest.approx(pipe.p.pen_lift, abs=1e-3)


def test_a_plan_that_lifts_the_pen_is_drawn_stroke_by_stroke(pipe):
    """Three strokes: between two the pen hops, straight off the board, across pen_lift in
    front of it and straight down onto the next one, without stopping in the air."""
    t, xy = lissajous(6.0)
    pen = np.ones(len(t), bool)
    pen[150:200] = pen[380:430] = False  # two pen-up travels
    motion = pipe.solve(t, xy, SIZE, pen)
    res = pipe.stream(motion)
    check_limits(pipe, res.q, res.qd, res.qdd, res.jerk)
    order = [PHASES[p] for p in res.phase[np.r_[True, np.diff(res.phase) != 0]]]
    assert order == ["approach"] + ["pen_down", "draw", "pen_up", "travel"] * 2 + ["pen_down", "draw", "pen_up", "return"]
    assert motion.info["strokes"] == 3 and motion.info["pen_lifts"] == 2
    P, _ = pipe.arm.fk_many(res.q[res.phase_mask("travel")])
    _, height = motion.board.canvas(P)
    assert height.min() > 0.95 * pipe.p.pen_lift  # nowhere near the board between strokes
    segs = motion.segments
    hops = [segs[i : i + 3] for i in range(len(segs) - 2) if [s.phase for s in segs[i : i + 3]] == ["pen_up", "travel", "pen_down"]]
    assert len(hops) == 2
    for hop in hops:
        # one motion from stroke to stroke: at rest only at its ends, on the board
        qd = np.vstack([hop[0].qd, hop[1].qd[1:], hop[2].qd[1:]])
        speed = np.linalg.norm(qd, axis=1)
        assert speed[0] == speed[-1] == 0.0 and (speed[1:-1] > 0.0).all()
        # the pen leaves and meets the board along its normal: within 2 mm of it, < 0.1 mm sideways
        for seg, end in ((hop[0], 0), (hop[2], -1)):
            P, _ = pipe.arm.fk_many(seg.q)
            cxy, h = motion.board.canvas(P)
            near = h < 2e-3
            assert near.sum() > 2 and np.abs(cxy[near] - cxy[end]).max() < 1e-4
    ev = pipe.evaluate(res, motion, t, xy)
    assert ev["tracking_max_mm"] < 1.0 and ev["pen_height_max_mm"] < 1.0
    # the executed path: the strokes with the pen on the board, the lifts and travel between
    runs = np.count_nonzero(np.diff(np.r_[0, ev["pen"].astype(int)]) == 1)
    assert runs == 3 and (ev["height"][~ev["pen"]] > -1e-3).all()
    assert np.diff(ev["t"]).max() == pytest.approx(pipe.dt)  # no gap: every tick of the span


@pytest.mark.parametrize("gap", [0.0, 0.003, 0.02, 0.1])
def test_a_hop_of_any_gap_goes_straight_up_across_and_down(pipe, gap):
    """The hop's path for a gap of nothing (straight up and back), shorter than two lifts
    (corners of half the gap) and longer; then timed for the arm: at rest only at its ends."""
    lift, step = pipe.p.pen_lift, 0.002
    a, b = np.array([0.1, 0.12]), np.array([0.1 + gap, 0.12])
    xy, z, k_up, k_down = hop_path(a, b, lift, step)
    np.testing.assert_allclose([xy[0], xy[-1]], [a, b], atol=1e-12)
    assert z[0] == pytest.approx(0.0, abs=1e-12) and z[-1] == pytest.approx(0.0, abs=1e-12)
    # samples at most a step apart, so the top of a hop straight up and back may fall between two
    assert z.min() >= -1e-12 and lift - step < z.max() <= lift + 1e-12
    assert (np.hypot(*np.diff(xy, axis=0).T) ** 2 + np.diff(z) ** 2).max() <= step ** 2 + 1e-12
    assert (np.diff(xy[:, 0]) >= -1e-12).all()  # never back
    assert 0 < k_up <= k_down < len(z) - 1 and (z[k_up : k_down + 1] > lift - step).all()
    np.testing.assert_allclose(z[k_up + 1 : k_down], lift)  # across at the lift
    near = z < 2e-3
    assert np.abs(xy[near] - np.where((np.arange(len(z)) < len(z) // 2)[near, None], a, b)).max() < 2.5e-4
    hop = solve_hop(pipe.arm, motion_board(pipe), np.array([1.0, 2.0]), np.array([a, b]), 0, 1,
                    start_on_board(pipe, a), lift=lift, approach_speed=pipe.p.approach_speed, h=0.01,
                    max_joint_step=pipe.p.max_joint_step)
    segs = hop.timed(pipe.limits, pipe.dt)
    assert [s.phase for s in segs] == ["pen_up", "travel", "pen_down"]
    qd = np.vstack([segs[0].qd, segs[1].qd[1:], segs[2].qd[1:]])
    speed = np.linalg.norm(qd, axis=1)
    assert speed[0] == speed[-1] == 0.0 and (speed[1:-1] > 0.0).all()
    P, _ = pipe.arm.fk_many(segs[-1].q[-1:])
    cxy, height = motion_board(pipe).canvas(P)
    np.testing.assert_allclose(cxy[0], b, atol=1e-4)  # down on the next stroke's start
    assert abs(height[0]) < 1e-4
    assert segs[0].s[0] == 1.0 and segs[-1].s[-1] == 2.0  # plan time: one stroke's end, the next's start


def motion_board(pipe):
    return pipe.board(SIZE)


def start_on_board(pipe, xy):
    board = motion_board(pipe)
    return pipe.arm.solve_path(board.points(np.atleast_2d(xy)), board.axis, pipe.start, seeds=[pipe.start])[0]


def test_a_slow_path_keeps_its_canvas_timing(pipe):
    t, xy = lissajous(duration=30.0)
    motion = pipe.solve(t, xy, SIZE)
    assert motion.info["time_scale"] < 1.03 and motion.info["slowed_fraction"] < 0.05
    res = pipe.stream(motion)
    assert pipe.evaluate(res, motion, t, xy)["tracking_max_mm"] < 1.0


def test_time_is_stretched_where_the_path_exceeds_the_limits(pipe):
    t, xy = lissajous(duration=1.5)  # four times faster: ~1.6 m/s at the pen
    motion = pipe.solve(t, xy, SIZE)
    res = pipe.stream(motion)
    check_limits(pipe, res.q, res.qd, res.qdd, res.jerk)
    assert motion.info["time_scale"] > 1.5 and motion.info["slowed_fraction"] > 0.5
    assert pipe.evaluate(res, motion, t, xy)["tracking_max_mm"] < 1.0


def test_time_scaling_does_not_depend_on_the_control_rate(pipe):
    t, xy = lissajous(duration=1.5)
    fast = BaxterPipeline(BaxterParams(control_rate=1000.0))
    slow_m, fast_m = pipe.solve(t, xy, SIZE), fast.solve(t, xy, SIZE)
    assert fast_m.info["time_scale"] == pytest.approx(slow_m.info["time_scale"], rel=0.01)
    for name in ("approach", "pen_down", "draw", "pen_up", "return"):
        assert fast_m.info["phase_seconds"][name] == pytest.approx(slow_m.info["phase_seconds"][name], abs=0.011)
    res = fast.stream(fast_m)
    check_limits(fast, res.q, res.qd, res.qdd, res.jerk)
    assert fast.evaluate(res, fast_m, t, xy)["tracking_max_mm"] < 1.0


def test_the_reference_is_jerk_limited_and_starts_each_segment_gently(pipe):
    # The timing (TOPP-RA, then a sliding average) leaves the reference inside the limits
    # with room for Ruckig, with a continuous acceleration, at every rate.
    t, xy = lissajous(duration=1.5)
    fast = BaxterPipeline(BaxterParams(control_rate=1000.0))
    motion = fast.solve(t, xy, SIZE)
    lim = fast.limits
    for seg in motion.segments:
        if len(seg) < 3:
            continue
        assert (np.abs(seg.qd) <= 0.95 * lim.velocity).all(), seg.phase
        assert (np.abs(seg.qdd) <= 0.9 * lim.acceleration + 1e-9).all(), seg.phase
        jerk = np.diff(seg.qdd, axis=0) / fast.dt
        assert (np.abs(jerk) <= 0.9 * lim.jerk).all(), (seg.phase, np.abs(jerk / lim.jerk).max())
        # S-curve from rest: the first command steps the acceleration by at most a jerk tick.
        assert np.abs(seg.qdd[1]).max() <= 0.9 * lim.jerk.max() * fast.dt


def _udp_sink():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock


def test_transport_failure_brakes_within_limits_and_lifts_the_pen(pipe, streamed):
    t, xy, motion, _ = streamed
    sink = _udp_sink()
    tr = UdpTransport(port=sink.getsockname()[1], realtime=False)
    tr.open(pipe.joint_names, pipe.p.control_rate)
    draw_start = int(np.argmax(motion.stacked()["phase"] == PHASES.index("draw")))
    sent = []

    def send(k, tk, q, qd, qdd, phase):
        if k == draw_start + 150:
            sink.close()  # the receiver goes away mid-drawing: the next sends are refused
        tr.send({"seq": k, "positions": q.tolist()})
        sent.append(k)

    res = pipe.stream(motion, send=send)
    tr.close()
    assert res.stopped.startswith("transport failure (TransportError") and res.transport_errors
    assert draw_start + 150 <= res.stop_tick <= draw_start + 153
    check_limits(pipe, res.q, res.qd, res.qdd, res.jerk)
    tail = slice(res.stop_tick, None)
    phases = {PHASES[p] for p in res.phase[tail][1:]}
    assert phases == {"stop", "lift"}
    stop = res.phase_mask("stop")
    assert np.abs(res.qd[stop][-1]).max() < 1e-9  # standstill before the lift
    assert np.abs(res.qd[-1]).max() < 1e-9 and np.abs(res.qdd[-1]).max() < 1e-9
    P, _ = pipe.arm.fk_many(res.q[[-1]])
    _, h = motion.board.canvas(P)
    assert h[0] == pytest.approx(pipe.p.pen_lift, abs=1e-3)


def test_stop_request_from_another_thread(pipe, streamed):
    import threading

    *_, motion, _ = streamed
    stop = StopRequest()
    threading.Timer(0.3, stop.set, args=("operator",)).start()
    res = pipe.stream(motion, stop=stop, realtime=True)
    assert res.stopped == "operator" and 25 <= res.stop_tick <= 40
    check_limits(pipe, res.q, res.qd, res.qdd, res.jerk)
    assert np.abs(res.qd[-1]).max() < 1e-9


def _profile(tmp_path, transport):
    prof = yaml.safe_load(Path(__file__).resolve().parents[1].joinpath("robots/baxter.yaml").read_text())
    prof["name"] = "baxter_test"
    # one continuous stroke (the point pen): these tests follow the drawing phase sample by
    # sample and stop it mid-stroke; a stream with pen lifts is
    # covered in test_baxter_sim (the classic planner) and by the default draws there
    prof.setdefault("draw", {})["ink"] = False
    params = prof["backend"]["params"]
    # robots/*.yaml say pen_speed until the core rewrites renamed keys (renamed_params); the
    # backend's field is approach_speed. Without the old key this does nothing.
    if "pen_speed" in params:
        params["approach_speed"] = params.pop("pen_speed")
    params["transport"] = transport
    path = tmp_path / "baxter_test.yaml"
    path.write_text(yaml.safe_dump(prof))
    return path


def test_sigint_mid_stream_stops_safely(tmp_path, pipe):
    log = tmp_path / "commands.jsonl"
    prof = _profile(tmp_path, {"name": "file", "params": {"path": str(log), "realtime": True}})
    proc = subprocess.Popen([sys.executable, "-m", "ergoframe.cli", "draw", "--robot", str(prof), "--text", "N",
                             "--duration", "20", "-K", "10", "--out", str(tmp_path / "run"), "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    partial = tmp_path / ".commands.jsonl.partial"
    deadline = time.time() + 60
    while not partial.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert partial.exists(), proc.communicate()
    time.sleep(2.5)  # well into the drawing
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGINT, (out, err)
    assert len(err.strip().splitlines()) == 1 and "stopped by SIGINT" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()  # an interrupted run is not a result
    msgs = [json.loads(line) for line in log.read_text().splitlines()]
    assert [m["seq"] for m in msgs] == list(range(len(msgs)))
    phases = [m["phase"] for m in msgs]
    i = phases.index("stop")
    assert phases[i - 1] in ("pen_down", "draw") and set(phases[i:]) == {"stop", "lift"}
    q = np.array([m["positions"] for m in msgs])
    qd = np.array([m["velocities"] for m in msgs])
    qdd = np.array([m["accelerations"] for m in msgs])
    jerk = np.diff(qdd, axis=0) / pipe.dt
    lim = pipe.limits
    assert (np.abs(qd) <= lim.velocity * (1 + TOL)).all() and (np.abs(qdd) <= lim.acceleration * (1 + TOL)).all()
    assert (np.abs(jerk) <= lim.jerk * (1 + 1e-6)).all()
    assert np.abs(qd[i - 1]).max() > 0.01  # it was moving when the signal came
    assert np.abs(qd[-1]).max() < 1e-9
    board = pipe.board(SIZE)
    P, _ = pipe.arm.fk_many(q[[-1]])
    assert board.canvas(P)[1][0] == pytest.approx(pipe.p.pen_lift, abs=1e-3)


def test_draw_writes_joints_csv_and_the_geometry_checks_out(tmp_path, pipe):
    prof = _profile(tmp_path, {"name": "file"})
    res = draw(prof, text="N", duration=4, coefficients=10, out=tmp_path / "run")
    s = res.summary
    for key in ("tracking_rms_mm", "tracking_max_mm", "time_scale", "min_joint_margin_rad", "board_pose"):
        assert key in s
    assert s["tracking_max_mm"] < 1.0 and s["min_joint_margin_rad"] > 0
    j = read_csv(res.out / "joints.csv")
    names = pipe.joint_names
    assert list(j)[:22] == ["t", *names, *[f"{n}_vel" for n in names], *[f"{n}_acc" for n in names]]
    Q = np.c_[[j[n] for n in names]].T
    check_limits(pipe, Q, np.c_[[j[f"{n}_vel"] for n in names]].T, np.c_[[j[f"{n}_acc"] for n in names]].T,
                 np.zeros_like(Q))
    # Anyone can redo the geometry: board_pose maps trajectory.csv onto the FK of joints.csv.
    T = np.array(s["board_pose"])
    tr = read_csv(res.out / "trajectory.csv")
    drawing = j["phase"] == PHASES.index("draw")
    P, _ = pipe.arm.fk_many(Q[drawing])
    xyz = (T[:3, :3] @ np.c_[tr["x"], tr["y"], tr["height"]].T).T + T[:3, 3]
    np.testing.assert_allclose(xyz, P, atol=1e-6)
    assert (res.out / "commands.jsonl").read_text().count("\n") == len(j["t"])


# A state ur5_sim's stream met on its last tick (grace_hopper at 480 s): Ruckig 0.19's solver
# raises on it, with or without a minimum duration, though a tick later is easily reached.
_RUCKIG_EDGE = {
    "current": ([-0.24502334594416908, -1.584108726140553, 2.0661000261777533, -2.05282491062384,
                 -1.570796268485508, -9.533324598866224e-06],
                [0.006734609845386345, 0.001971512276852443, -0.007500000000005169, 0.014766355849255706,
                 -4.239037608137563e-07, -9.91948398449727e-07],
                [-0.8223318712152725, 0.0, 1.5000000000005171, -2.4704974212485253, 0.0, 0.0]),
    "target": [-0.24499892225585113, -1.5840961585084887, 2.066075026177753, -2.0527749793544956,
               -1.5707962727205291, -9.543229642794823e-06],
}


def test_a_replan_ruckigs_solver_fails_on_arrives_a_tick_later_within_the_limits():
    from ergoframe_plugins.backends.arm.stream import Streamer, _Columns
    from ergoframe_plugins.backends.arm.timing import Limits

    limits = Limits(lower=np.full(6, -3.14), upper=np.full(6, 3.14), velocity=np.array([2.0, 2, 2, 3, 3, 3]),
                    acceleration=np.array([4.0, 4, 4, 8, 8, 8]), jerk=np.array([150.0, 150, 150, 300, 300, 300]))
    dt = 0.01
    streamer = Streamer(limits, dt, lookahead=0.05)
    q0, qd0, qdd0 = (np.array(a) for a in _RUCKIG_EDGE["current"])
    goal = np.array(_RUCKIG_EDGE["target"])
    cols = _Columns(dt, 6)
    cols.add(q0, qd0, qdd0)
    rk = streamer.rk
    otg, inp, out = rk.Ruckig(6, dt), streamer._input(), rk.OutputParameter(6)
    ticks = streamer._track(otg, inp, out, np.array([q0, goal]), np.zeros((2, 6)), np.zeros((2, 6)), cols,
                            lambda k, phase: None, np.zeros(2, int), StopRequest())
    q, qd, qdd, jerk = cols.arrays()
    assert ticks >= 2 and np.abs(q[-1] - goal).max() < 1e-9 and np.abs(qd[-1]).max() < 1e-9
    assert streamer.late_replans >= 1  # reported as summary.json's ruckig_late_replans
    assert (np.abs(qd) <= limits.velocity + 1e-9).all() and (np.abs(qdd) <= limits.acceleration + 1e-9).all()
    assert (np.abs(jerk[1:]) <= limits.jerk * (1 + 1e-6)).all()
