"""The ros transport against a real ROS 1 master (Debian's rosmaster) and a robot node.

The robot is tests/ros_fake_robot.py, a rospy node run by Debian's own /usr/bin/python3: it
publishes /robot/state and /robot/joint_states, enables on request and records every
JointCommand with its arrival time. ergoframe runs as `ergoframe draw` in a subprocess, so
exit codes, stderr and signals are the real ones. Every wait has a deadline.
"""
from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import xmlrpc.client
from pathlib import Path

import numpy as np
import pytest
import yaml

from ergoframe_plugins.transports.ros import master_pid

ROOT = Path(__file__).resolve().parents[1]
FAKE_ROBOT = Path(__file__).with_name("ros_fake_robot.py")
DEBIAN_PYTHON = "/usr/bin/python3"
ROSMASTER = shutil.which("rosmaster") or "/usr/bin/rosmaster"
MSG_DIR = ROOT / "plugins/ergoframe_plugins/transports/msg/baxter_core_msgs"
APT = "apt-get install ros-core python3-rospy python3-genpy python3-sensor-msgs (.ci/run does it)"
# The MD5 sums the real baxter_core_msgs carries (its gencpp header, e.g. the generated
# baxter_core_msgs/JointCommand.h and AssemblyState.h of a baxter_common build; the same values
# appear in its genpy, gennodejs and roslisp output).
BAXTER_MD5 = {"JointCommand": "19bfec8434dd568ab3c633d187c36f2e", "AssemblyState": "356d9dd237ce73b2667da9235f541933"}
SIDE = "right"
NAMES = [f"{SIDE}_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]


def _debian_ros() -> str | None:
    """Why the Debian ROS 1 packages cannot be used here, or None when they can."""
    if not (os.path.exists(DEBIAN_PYTHON) and os.path.exists(ROSMASTER)):
        return f"no {DEBIAN_PYTHON} or rosmaster"
    p = subprocess.run([DEBIAN_PYTHON, "-c", "import rospy, genpy, std_msgs.msg, sensor_msgs.msg"],
                       capture_output=True, text=True, timeout=60)
    return None if p.returncode == 0 else p.stderr.strip().splitlines()[-1]


MISSING = _debian_ros()
if MISSING and os.environ.get("CI"):  # CI installs the packages: their absence is a failure there
    pytest.fail(f"Debian's ROS 1 packages are missing in CI ({MISSING}): {APT}", pytrace=False)
pytestmark = pytest.mark.skipif(MISSING is not None, reason=f"Debian's ROS 1 packages are absent ({MISSING}): {APT}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Master:
    """rosmaster on a free port, started and stopped here."""

    def __init__(self, tmp: Path):
        self.port = free_port()
        self.uri = f"http://127.0.0.1:{self.port}"
        self.env = {**os.environ, "ROS_MASTER_URI": self.uri, "ROS_IP": "127.0.0.1", "ROS_HOME": str(tmp / "ros")}
        self.env.pop("ROS_HOSTNAME", None)
        self.proc = subprocess.Popen([ROSMASTER, "--core", "-p", str(self.port)], env=self.env,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 20
        while True:
            try:
                master_pid(self.uri, 1.0)
                return
            except (OSError, xmlrpc.client.Error):
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    self.stop()
                    raise RuntimeError(f"rosmaster did not come up on port {self.port}")
                time.sleep(0.05)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGCONT)  # a test may have frozen it
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)


class Robot:
    """tests/ros_fake_robot.py in a subprocess; ``wait_for(line)``, ``finish()`` → what it received."""

    def __init__(self, master: Master, tmp: Path, *args: str):
        self.out = tmp / f"robot-{time.monotonic_ns()}.json"
        self.proc = subprocess.Popen([DEBIAN_PYTHON, str(FAKE_ROBOT), "--msg-dir", str(MSG_DIR), "--out", str(self.out),
                                      "--side", SIDE, *args], env=master.env, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, start_new_session=True)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        self.wait_for("ready", 30)

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.strip())

    def wait_for(self, text: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                if self.lines.get(timeout=max(0.01, deadline - time.monotonic())) == text:
                    return
            except queue.Empty:
                pass
            if time.monotonic() > deadline:
                raise AssertionError(f"the robot node did not report {text!r} within {timeout} s")

    def finish(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            raise
        got = json.loads(self.out.read_text())
        got["t"] = np.array([c[0] for c in got["commands"]])
        got["q"] = np.array([c[3] for c in got["commands"]]).reshape(-1, 7)
        return got

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)


@pytest.fixture(scope="module")
def shared_master(tmp_path_factory):
    m = Master(tmp_path_factory.mktemp("ros"))
    yield m
    m.stop()


@pytest.fixture
def own_master(tmp_path):
    m = Master(tmp_path)
    yield m
    m.stop()


@pytest.fixture
def robots():
    """Robot nodes and ergoframe processes a test started: killed at its end whatever happened."""
    started: list = []
    yield started
    for r in started:
        if isinstance(r, Robot):
            r.kill()
        elif r.poll() is None:
            r.kill()
            r.wait(10)


def ros_profile(tmp: Path, **transport) -> Path:
    prof = yaml.safe_load((ROOT / "robots/baxter.yaml").read_text())
    prof["backend"]["params"]["transport"] = {"name": "ros", "params": transport}
    path = tmp / "baxter_ros.yaml"
    path.write_text(yaml.safe_dump(prof))
    return path


def draw(profile: Path, out: Path, env: dict, duration: float = 1.0) -> subprocess.Popen:
    # --no-ink: one continuous stroke of the point pen, so a one-second plan streams a known
    # number of commands (the ink model may find nothing worth Baxter's 1.2 s lift in a second)
    return subprocess.Popen([sys.executable, "-m", "ergoframe.cli", "draw", "--robot", str(profile), "--duration",
                             str(duration), "--no-ink", "--out", str(out), "--quiet"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=out.parent)


def finished(p: subprocess.Popen, timeout: float = 90) -> tuple[int, str]:
    try:
        _, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        raise AssertionError(f"ergoframe draw did not finish within {timeout} s") from None
    return p.returncode, err


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def pen_heights(q: np.ndarray) -> np.ndarray:
    """The pen tip's height above the board for joint rows ``q``, by forward kinematics."""
    from ergoframe_plugins.backends.arm import BaxterParams, BaxterPipeline

    pipe = BaxterPipeline(BaxterParams())
    prof = yaml.safe_load((ROOT / "robots/baxter.yaml").read_text())
    board = pipe.board((prof["canvas"]["width"], prof["canvas"]["height"]))
    P, _ = pipe.arm.fk_many(q)
    return board.canvas(P)[1]


def check_braked_and_lifted(got: dict, stop_tick: int) -> None:
    """After ``stop_tick`` the received commands brake to standstill within the limits and
    then lift the pen off the board."""
    from ergoframe_plugins.backends.arm import BaxterParams, BaxterPipeline

    lim = BaxterPipeline(BaxterParams()).limits
    q, dt = got["q"], 0.01
    v = np.diff(q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    assert (np.abs(v) <= lim.velocity * 1.001).all()
    assert (np.abs(a) <= lim.acceleration * 1.01).all()
    h = pen_heights(q)
    pen_lift = BaxterParams().pen_lift
    assert abs(h[stop_tick]) < 1e-3, "the stop should come while the pen draws on the board"
    assert h[-1] > 0.9 * pen_lift, f"the pen ends {h[-1] * 1e3:.1f} mm off the board, not lifted"
    assert np.abs(v[-1]).max() < 0.01, "the arm ends at standstill"  # the last tick of an S-curve to rest


def test_shipped_definitions_are_wire_compatible_with_baxter_core_msgs(monkeypatch):
    from ergoframe_plugins.transports import ros

    monkeypatch.setattr(sys, "path", list(sys.path))  # later tests see the path they had
    ros._ros()  # finds Debian's rospy and genpy when this environment has none
    msgs = ros.baxter_messages()
    for name, md5 in BAXTER_MD5.items():
        assert msgs[name]._type == f"baxter_core_msgs/{name}" and msgs[name]._md5sum == md5
    J = msgs["JointCommand"]
    assert (J.POSITION_MODE, J.VELOCITY_MODE, J.TORQUE_MODE, J.RAW_POSITION_MODE) == (1, 2, 3, 4)
    assert J.__slots__ == ["mode", "command", "names"]
    assert J._slot_types == ["int32", "float64[]", "string[]"]
    # The fallback for a ROS without sensor_msgs: the shipped JointState is Debian's on the wire.
    from sensor_msgs.msg import JointState

    shipped = ros.generate("sensor_msgs/JointState")
    assert (shipped._type, shipped._md5sum) == (JointState._type, JointState._md5sum)
    assert shipped.__slots__ == JointState.__slots__


def test_stream_reaches_the_robot_whole_in_order_at_the_rate(shared_master, robots, tmp_path):
    """A disabled robot 0.15 rad off the start posture: enabled, approached within the limits,
    every command received in order at 100 Hz in POSITION_MODE with the speed ratio at 1.0."""
    out = tmp_path / "run"
    p = draw(ros_profile(tmp_path, approach_start=True), out, shared_master.env)  # plans while the robot starts
    robots.append(p)
    robot = Robot(shared_master, tmp_path, "--state", "disabled", "--offset", "right_e1=0.15")
    robots.append(robot)
    rc, err = finished(p)
    got = robot.finish()
    assert rc == 0, err
    rows = np.loadtxt(out / "joints.csv", delimiter=",", skiprows=1)
    summary = json.loads((out / "summary.json").read_text())
    n = len(got["commands"])
    assert n == len(rows) == summary["transport"]["messages"]  # none lost
    np.testing.assert_allclose(got["q"], rows[:, 1:8], atol=2e-8)  # in order, as streamed
    assert {c[1] for c in got["commands"]} == {1}  # POSITION_MODE
    assert all(c[2] == NAMES for c in got["commands"])
    gaps = np.diff(got["t"])
    rate = (n - 1) / (got["t"][-1] - got["t"][0])
    assert np.median(gaps) == pytest.approx(0.01, rel=0.1) and rate == pytest.approx(100, rel=0.1)
    first = got["t"][0]
    assert [r for t, r in got["speed_ratio"] if t < first] == [1.0]
    assert any(on for t, on in got["enable"] if t < first)
    # It started where the arm was, and the approach brought it to the start posture.
    start = np.array([got["initial"][n] for n in NAMES])
    np.testing.assert_allclose(got["q"][0], start, atol=1e-9)
    assert summary["transport"]["start_offset_joint"] == "right_e1"
    assert summary["transport"]["start_offset_rad"] == pytest.approx(0.15, abs=1e-9)
    assert summary["transport"]["joint_command_md5"] == BAXTER_MD5["JointCommand"]
    print(f"ros stream: {n} commands, median gap {np.median(gaps) * 1e3:.2f} ms, mean rate {rate:.2f} Hz")


# The transport as the backend drives it, without the planning: open, prepare, then
# ``sends`` commands at the start posture.
PREPARE = """
import json, sys
from ergoframe import registry
from ergoframe.errors import TransportError
from ergoframe_plugins.backends.arm import BaxterParams
tr = registry.load("transport", "ros")(**json.loads(sys.argv[1]))
start = list(BaxterParams().start_posture)
try:
    tr.open({names!r}, 100.0)
    tr.prepare(start)
    for k in range(int(sys.argv[2])):
        tr.send({{"seq": k, "time": k / 100, "mode": "position", "names": {names!r}, "positions": start}})
except TransportError as exc:
    print(exc)
    sys.exit(1)
finally:
    tr.close()
"""


def prepare(master: Master, params: dict, sends: int = 0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", PREPARE.format(names=NAMES), json.dumps(params), str(sends)],
                          env=master.env, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("state,args,params,expect", [
    ("estop", (), {}, "the robot is e-stopped (/robot/state: stopped, e-stop button pressed"),
    ("disabled", (), {"enable": False}, "the robot is disabled (/robot/state: enabled false) and enable is false"),
    ("enabled", ("--offset", "right_w1=-0.1"), {}, "right_w1 is -0.100 rad from the start posture"),
], ids=["e-stopped", "disabled", "elsewhere"])
def test_robot_checks_refuse_before_anything_moves(shared_master, robots, tmp_path, state, args, params, expect):
    """What the backend's prepare step meets (no planning needed to reach it): a refusal that
    names the cause, and not one command on the wire."""
    robot = Robot(shared_master, tmp_path, "--state", state, *args)
    robots.append(robot)
    p = prepare(shared_master, params)
    got = robot.finish()
    assert p.returncode == 1, p.stderr
    assert p.stdout.startswith("ros transport: ") and expect in p.stdout and "nothing was sent" in p.stdout
    assert got["commands"] == [] and (got["enable"] == [] or state != "disabled")


def test_no_robot_on_the_master_is_refused_in_time(shared_master):
    t0 = time.monotonic()
    p = prepare(shared_master, {"timeout": 0.5})
    assert p.returncode == 1 and p.stdout.startswith("ros transport: no /robot/state") and "within 0.5 s" in p.stdout
    assert time.monotonic() - t0 < 30


def test_raw_mode_streams_raw_position_and_leaves_the_speed_ratio(shared_master, robots, tmp_path):
    robot = Robot(shared_master, tmp_path, "--state", "enabled")
    robots.append(robot)
    p = prepare(shared_master, {"mode": "raw"}, sends=5)
    got = robot.finish()
    assert p.returncode == 0, p.stdout + p.stderr
    assert [c[1] for c in got["commands"]] == [4] * 5  # RAW_POSITION_MODE, all five delivered
    assert got["speed_ratio"] == []


@pytest.mark.parametrize("kind", ["nothing listening", "silent"])
def test_no_master_is_one_line_within_seconds(tmp_path, kind):
    """No master (refused) or one that accepts and never answers: fails before planning."""
    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    if kind == "silent":
        silent.listen(8)
    port = silent.getsockname()[1]
    if kind != "silent":
        silent.close()
    env = {**os.environ, "ROS_MASTER_URI": f"http://127.0.0.1:{port}", "ROS_HOME": str(tmp_path / "ros")}
    t0 = time.monotonic()
    try:
        rc, err = finished(draw(ros_profile(tmp_path), tmp_path / "run", env), timeout=60)
    finally:
        silent.close()
    elapsed = time.monotonic() - t0
    line = one_line(err)
    assert rc == 1 and f"no ROS master answers at http://127.0.0.1:{port}" in line
    assert ("timed out" if kind == "silent" else "refused") in line
    assert elapsed < 15 and not (tmp_path / "run").exists()
    print(f"no master ({kind}): exit 1 after {elapsed:.2f} s")


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGSTOP], ids=["killed", "hung"])
def test_master_lost_mid_stream_brakes_lifts_and_fails_in_one_line(own_master, robots, tmp_path, how):
    p = draw(ros_profile(tmp_path, master_timeout=0.5, watch_period=0.25), tmp_path / "run", own_master.env)
    robots.append(p)
    robot = Robot(own_master, tmp_path, "--state", "enabled", "--report", "180")
    robots.append(robot)
    robot.wait_for("received 180", 60)
    os.killpg(own_master.proc.pid, how)
    t_lost = time.monotonic()
    rc, err = finished(p, timeout=60)
    elapsed = time.monotonic() - t_lost
    got = robot.finish()
    line = one_line(err)
    assert rc == 1 and "the ROS master at" in line and "stopped answering" in line
    assert f"lifted the pen; {len(got['commands'])} commands sent" in line  # every one reached the robot
    assert elapsed < 10 and not (tmp_path / "run").exists()
    check_braked_and_lifted(got, 180)
    print(f"master {'killed' if how == signal.SIGKILL else 'hung'}: exit 1 {elapsed:.2f} s after")


def test_sigterm_mid_stream_brakes_and_lifts_over_ros(shared_master, robots, tmp_path):
    p = draw(ros_profile(tmp_path), tmp_path / "run", shared_master.env)
    robots.append(p)
    robot = Robot(shared_master, tmp_path, "--state", "enabled", "--report", "180")
    robots.append(robot)
    robot.wait_for("received 180", 60)
    p.send_signal(signal.SIGTERM)
    rc, err = finished(p, timeout=60)
    got = robot.finish()
    line = one_line(err)
    assert rc == 128 + signal.SIGTERM and "stopped by SIGTERM" in line
    assert f"the arm decelerated to standstill and lifted the pen; {len(got['commands'])} commands sent" in line
    check_braked_and_lifted(got, 180)
