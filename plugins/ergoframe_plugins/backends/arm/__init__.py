"""The arm backend: any serial arm from its URDF; Pinocchio IK, reachability, time scaling,
Ruckig streaming, safe stop (docs/arms.md)."""
from .backend import ArmBackend, BaxterBackend
from .params import ArmParams, BaxterParams
from .pipeline import ArmPipeline, BaxterPipeline
from .stream import StreamStopped

__all__ = ["ArmBackend", "ArmParams", "ArmPipeline", "BaxterBackend", "BaxterParams", "BaxterPipeline",
           "StreamStopped"]
