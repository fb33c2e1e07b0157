"""Transport plugins: UDP loopback at the control rate, the file format, ROS unavailability."""
from __future__ import annotations

import importlib.util
import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from ergoframe import registry
from ergoframe_plugins.backends.arm import BaxterParams, BaxterPipeline
from ergoframe import errors, interfaces
from ergoframe_plugins import transports
from ergoframe_plugins.transports import RosUnavailableError, Transport, TransportError

SIZE = (0.4, 0.3)
HAS_ROS = importlib.util.find_spec("rospy") is not None


def test_transports_are_registered_plugins():
    for name in ("file", "udp", "ros"):
        cls = registry.load("transport", name)
        assert issubclass(cls, interfaces.Transport) and cls.name == name


def test_transport_is_a_core_interface():
    # The plugin package re-exports the core's classes, for older imports.
    assert Transport is interfaces.Transport and TransportError is errors.TransportError
    assert issubclass(RosUnavailableError, errors.TransportError)
    assert interfaces.KIND_BASES["transport"] is interfaces.Transport
    assert transports.Transport.__module__ == "ergoframe.interfaces"


def test_udp_loopback_receives_every_message_in_order_at_the_rate():
    pipe = BaxterPipeline(BaxterParams())
    t = np.arange(0, 1.5001, 0.01)
    xy = np.c_[0.2 + 0.05 * np.sin(2 * np.pi * t / 1.5), 0.15 + 0.05 * np.cos(2 * np.pi * t / 1.5)]
    motion = pipe.solve(t, xy, SIZE)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    sink.settimeout(2.0)
    got: list[tuple[float, dict]] = []

    def receive():
        while True:
            try:
                data = sink.recv(65536)
            except socket.timeout:
                return
            got.append((time.perf_counter(), json.loads(data)))
            if got[-1][1]["phase"] == "return" and got[-1][1]["velocities"] == [0.0] * 7 and len(got) > 10:
                return

    th = threading.Thread(target=receive)
    th.start()
    tr = registry.load("transport", "udp")(port=sink.getsockname()[1])
    names = pipe.joint_names
    tr.open(names, pipe.p.control_rate)

    def send(k, tk, q, qd, qdd, phase):
        tr.send({"seq": k, "time": tk, "mode": "position", "names": names, "positions": q.tolist(),
                 "velocities": qd.tolist(), "phase": ["approach", "pen_down", "draw", "pen_up", "return",
                                                      "stop", "lift"][phase]})

    res = pipe.stream(motion, send=send, realtime=tr.paced)
    tr.close()
    th.join(5)
    sink.close()
    seqs = [m["seq"] for _, m in got]
    assert seqs == list(range(len(res.t)))  # every message, in order, none lost
    arrival = np.array([a for a, _ in got])
    gaps = np.diff(arrival)
    assert np.median(gaps) == pytest.approx(0.01, rel=0.1)
    assert arrival[-1] - arrival[0] == pytest.approx(res.t[-1], rel=0.03)  # no drift over the stream
    np.testing.assert_allclose([m["positions"] for _, m in got], res.q)
    assert got[0][1]["names"] == ["right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2"]


def test_udp_rejects_a_bad_port():
    from ergoframe.errors import ProfileError

    with pytest.raises(ProfileError, match=r"port.*65535"):
        registry.load("transport", "udp")(_where="backend.params.transport.params", port=70000)


def test_file_transport_writes_whole_json_lines(tmp_path):
    tr = registry.load("transport", "file")(path=str(tmp_path / "c.jsonl"))
    tr.open(["a", "b"], 100.0)
    for k in range(5):
        tr.send({"seq": k, "time": k / 100, "mode": "position", "names": ["a", "b"], "positions": [k, -k]})
        assert not (tmp_path / "c.jsonl").exists()  # only the finished file carries the name
    tr.close()
    rows = [json.loads(x) for x in (tmp_path / "c.jsonl").read_text().splitlines()]
    assert [r["seq"] for r in rows] == list(range(5)) and rows[3]["positions"] == [3, -3]
    assert {"names", "mode", "positions", "time"} <= set(rows[0])


def test_file_transport_unwritable_path_is_a_transport_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    tr = registry.load("transport", "file")(path=str(blocker / "sub" / "c.jsonl"))
    with pytest.raises(TransportError, match=r"file transport: cannot write"):
        tr.open(["a"], 100.0)


# The ros transport falls back on Debian's ROS packages; hiding that directory shows what a
# machine without any ROS sees (only meaningful where this environment has no rospy itself).
HIDE_DEBIAN_ROS = ("import sys, ergoframe_plugins.transports.ros as r; "
                   "r.DEBIAN_DIST_PACKAGES = '/nonexistent'; ")


@pytest.mark.skipif(HAS_ROS, reason="rospy is importable here; the unavailability path cannot be exercised")
def test_ros_transport_without_ros_is_a_clear_error():
    code = HIDE_DEBIAN_ROS + ("from ergoframe import registry\n"
                              "try:\n    registry.load('transport', 'ros')()\n"
                              "except r.RosUnavailableError as exc:\n    print(exc)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("ROS is not available ") and "rospy" in p.stdout
    assert "choose transport 'file' or 'udp'" in p.stdout


@pytest.mark.skipif(HAS_ROS, reason="rospy is importable here")
def test_ros_profile_fails_before_planning_with_one_line(tmp_path):
    prof = yaml.safe_load(Path(__file__).resolve().parents[1].joinpath("robots/baxter.yaml").read_text())
    prof["backend"]["params"]["transport"] = {"name": "ros"}
    path = tmp_path / "baxter_ros.yaml"
    path.write_text(yaml.safe_dump(prof))
    argv = ["draw", "--robot", str(path), "--duration", "2", "--out", str(tmp_path / "run")]
    code = HIDE_DEBIAN_ROS + f"from ergoframe.cli import main; sys.exit(main({argv!r}))"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 1
    assert len(p.stderr.strip().splitlines()) == 1 and "ROS is not available" in p.stderr
    assert "Traceback" not in p.stderr and not (tmp_path / "run").exists()
