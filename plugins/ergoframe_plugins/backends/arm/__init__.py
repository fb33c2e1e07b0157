"""Baxter backend: Pinocchio IK, reachability, time scaling, Ruckig streaming, safe stop."""
from .backend import BaxterBackend
from .params import BaxterParams
from .pipeline import BaxterPipeline
from .stream import StreamStopped

__all__ = ["BaxterBackend", "BaxterParams", "BaxterPipeline", "StreamStopped"]
