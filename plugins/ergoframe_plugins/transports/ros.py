"""The ``ros`` transport: baxter_core_msgs/JointCommand on /robot/limb/<side>/joint_command.

Position mode (JointCommand.POSITION_MODE = 1), one message per control tick; Baxter holds
its position if commands stop for 0.2 s, so the backend paces the stream in real time.
Needs a ROS 1 environment with rospy and baxter_core_msgs (see docs/baxter.md).
"""
from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from ergoframe.errors import TransportError
from ergoframe.interfaces import Transport

from . import RosUnavailableError


def _ros():
    try:
        import rospy
        from baxter_core_msgs.msg import JointCommand
    except ImportError as exc:
        raise RosUnavailableError(
            f"ROS is not available ({exc}): the ros transport needs rospy and baxter_core_msgs "
            "(source your ROS workspace's setup.bash), or choose transport 'file' or 'udp'") from None
    return rospy, JointCommand


class RosTransport(Transport):
    name = "ros"
    realtime = True

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        side: Literal["right", "left"] = Field("right", description="which limb's command topic")
        node_name: str = Field("ergoframe", min_length=1)
        topic: str = Field("", description="override /robot/limb/<side>/joint_command")

    def __init__(self, _where: str = "", **params: Any):
        super().__init__(_where, **params)
        # Fail at construction, before anything is planned, when ROS is missing.
        self._rospy, self._msg = _ros()

    def open(self, names, rate, run_dir=None):
        super().open(names, rate, run_dir)
        rospy = self._rospy
        topic = self.params.topic or f"/robot/limb/{self.params.side}/joint_command"
        try:
            if not rospy.core.is_initialized():
                # Our own SIGINT handler brakes the arm; rospy must not take the signal.
                rospy.init_node(self.params.node_name, anonymous=True, disable_signals=True)
            self.pub = rospy.Publisher(topic, self._msg, queue_size=1, tcp_nodelay=True)
        except Exception as exc:  # rospy raises its own types when no master is running
            raise TransportError(f"ros transport: cannot publish on {topic} ({exc})") from None
        self.topic = topic
        self.count = 0

    def send(self, message: dict[str, Any]) -> None:
        msg = self._msg()
        msg.mode = self._msg.POSITION_MODE
        msg.names = message["names"]
        msg.command = message["positions"]
        try:
            self.pub.publish(msg)
        except Exception as exc:
            raise TransportError(f"ros transport: publishing on {self.topic} failed ({exc})") from None
        self.count += 1

    def summary(self):
        return {"name": self.name, "topic": getattr(self, "topic", None), "messages": getattr(self, "count", 0)}
