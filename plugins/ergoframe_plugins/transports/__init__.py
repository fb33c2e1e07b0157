"""Transports: where a backend's joint commands go (a file, a UDP socket, ROS).

A transport is a plugin in the ``ergoframe.transports`` group: a subclass of the core
interface :class:`ergoframe.interfaces.Transport` (what a message holds is documented
there). ``Transport`` and ``TransportError`` are re-exported here for older imports.
"""
from __future__ import annotations

from ergoframe.errors import TransportError
from ergoframe.interfaces import Transport

__all__ = ["Transport", "TransportError", "RosUnavailableError"]


class RosUnavailableError(TransportError):
    """The ros transport was chosen but rospy, genpy or the ROS message packages cannot be imported."""
