"""A stand-in for Baxter's ROS side, run by Debian's /usr/bin/python3 with Debian's rospy.

It does what the robot does for the ros transport: publishes /robot/state (AssemblyState)
and /robot/joint_states (JointState, every joint of the robot), enables on
/robot/set_super_enable, takes the speed ratio on /robot/limb/<side>/set_speed_ratio, and
follows every JointCommand on /robot/limb/<side>/joint_command perfectly (the joint states
report the last command). Its message classes come from genpy's dynamic generator over
the .msg files given, a code path independent of the transport's.

Prints ``ready`` when subscribed and ``received N`` at each count in --report. On SIGTERM or
SIGINT it writes everything it received as JSON to --out and exits 0 at once.

    /usr/bin/python3 ros_fake_robot.py --msg-dir DIR --out got.json [--state enabled|disabled|estop]
        [--start q0,…,q6] [--offset JOINT=RAD] [--side right] [--report 200,300]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import genpy.dynamic
import rospy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64

JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")


def load(msg_dir: Path, name: str):
    full = f"baxter_core_msgs/{name}"
    return genpy.dynamic.generate_dynamic(full, (msg_dir / f"{name}.msg").read_text())[full]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--msg-dir", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--state", choices=("enabled", "disabled", "estop"), default="disabled")
    ap.add_argument("--start", default="-1.01,-0.69,0.56,2.13,-1.50,-1.13,-0.17")
    ap.add_argument("--offset", default="")
    ap.add_argument("--side", default="right")
    ap.add_argument("--report", default="")
    a = ap.parse_args()
    JointCommand, AssemblyState = load(a.msg_dir, "JointCommand"), load(a.msg_dir, "AssemblyState")

    names = [f"{s}_{j}" for s in ("left", "right") for j in JOINTS] + ["head_pan", "torso_t0"]
    q = {n: 0.0 for n in names}
    for n, v in zip(JOINTS, a.start.split(",")):
        q[f"{a.side}_{n}"] = float(v)
    if a.offset:
        joint, rad = a.offset.split("=")
        q[joint] += float(rad)
    lock = threading.Lock()
    got = {"commands": [], "speed_ratio": [], "enable": [], "md5": JointCommand._md5sum,
           "initial": {n: q[n] for n in names}}
    state = {"enabled": a.state == "enabled", "stopped": a.state == "estop"}
    reports = {int(x) for x in a.report.split(",") if x}
    stop = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *_: stop.set())

    def on_command(msg):
        t = time.monotonic()
        with lock:
            got["commands"].append([t, msg.mode, list(msg.names), list(msg.command)])
            n = len(got["commands"])
            if state["enabled"]:
                q.update(zip(msg.names, msg.command))
        if n in reports:
            print(f"received {n}", flush=True)

    def on_enable(msg):
        with lock:
            got["enable"].append([time.monotonic(), bool(msg.data)])
            if not state["stopped"]:
                state["enabled"] = bool(msg.data)

    def on_ratio(msg):
        with lock:
            got["speed_ratio"].append([time.monotonic(), float(msg.data)])

    rospy.init_node("fake_baxter", disable_signals=True)
    st_pub = rospy.Publisher("/robot/state", AssemblyState, queue_size=1)
    js_pub = rospy.Publisher("/robot/joint_states", JointState, queue_size=1)
    rospy.Subscriber(f"/robot/limb/{a.side}/joint_command", JointCommand, on_command, queue_size=None,
                     tcp_nodelay=True)
    rospy.Subscriber("/robot/set_super_enable", Bool, on_enable)
    rospy.Subscriber(f"/robot/limb/{a.side}/set_speed_ratio", Float64, on_ratio)
    print("ready", flush=True)
    while not stop.wait(0.01):  # 100 Hz, as Baxter publishes its joint states
        with lock:
            enabled, stopped = state["enabled"], state["stopped"]
            pos = [q[n] for n in names]
        st_pub.publish(AssemblyState(ready=enabled, enabled=enabled, stopped=stopped, error=False,
                                     estop_button=AssemblyState.ESTOP_BUTTON_PRESSED if stopped else 0,
                                     estop_source=AssemblyState.ESTOP_SOURCE_USER if stopped else 0))
        js = JointState(name=names, position=pos, velocity=[0.0] * len(names), effort=[0.0] * len(names))
        js.header.stamp = rospy.Time.now()
        js_pub.publish(js)
    with lock:
        tmp = a.out.with_suffix(".partial")
        tmp.write_text(json.dumps(got))
        tmp.replace(a.out)
    sys.stdout.flush()
    # Unregister (so the next node on this master is not told about this one), but a test
    # may have frozen the master: give it a second, then leave without rospy's exit hooks.
    bye = threading.Thread(target=rospy.signal_shutdown, args=("done",), daemon=True)
    bye.start()
    bye.join(1.0)
    os._exit(0)


if __name__ == "__main__":
    main()
