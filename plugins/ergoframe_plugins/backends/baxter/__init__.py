"""Baxter backend: Pinocchio IK, reachability, time scaling, Ruckig streaming, safe stop."""
from .backend import BaxterBackend, BaxterParams, BaxterPipeline, StreamStopped

__all__ = ["BaxterBackend", "BaxterParams", "BaxterPipeline", "StreamStopped"]
