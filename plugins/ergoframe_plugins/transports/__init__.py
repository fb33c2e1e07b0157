"""Transports: where a backend's joint commands go (a file, a UDP socket, ROS).

A transport is a plugin in the ``ergoframe.transports`` group. The backend calls
``open(names, rate, run_dir)`` once, ``send(message)`` once per control tick and
``close()`` at the end, also after a stop. A message is a dict: ``seq``, ``time`` (s from
the start of the stream), ``mode`` ("position"), ``names``, ``positions`` (rad) and, where
the wire carries them, ``velocities``, ``accelerations`` and ``phase``.
"""
from __future__ import annotations

from abc import abstractmethod
from typing import Any, ClassVar

from ergoframe.errors import ErgoframeError
from ergoframe.interfaces import Plugin

__all__ = ["Transport", "TransportError", "RosUnavailableError"]


class TransportError(ErgoframeError, OSError):
    """A transport cannot be opened or failed while sending."""


class RosUnavailableError(TransportError):
    """The ros transport was chosen but rospy / baxter_core_msgs cannot be imported."""


class Transport(Plugin):
    """Delivers joint commands. Every subclass sets ``name`` and implements ``send``.

    ``realtime`` (a class default a subclass's Params may override with a ``realtime``
    field) says whether the backend paces the stream at the control rate: a robot needs
    it, a log file does not.
    """

    realtime: ClassVar[bool] = True

    @property
    def paced(self) -> bool:
        return bool(getattr(self.params, "realtime", self.realtime))

    def open(self, names: list[str], rate: float, run_dir: Any = None) -> None:
        self.names, self.rate = list(names), float(rate)

    @abstractmethod
    def send(self, message: dict[str, Any]) -> None:
        ...

    def close(self) -> None:
        pass

    def summary(self) -> dict[str, Any]:
        """What summary.json records about the transport."""
        return {"name": self.name, **self.get_params()}
