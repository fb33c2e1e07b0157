"""Any arm of the arm backend drawing in a PyBullet simulation: the arm pipeline, physics,
physically deposited ink, a camera (docs/arms.md)."""
from .backend import ArmSimBackend, ArmSimParams, BaxterSimBackend, BaxterSimParams, SimWarning

__all__ = ["ArmSimBackend", "ArmSimParams", "BaxterSimBackend", "BaxterSimParams", "SimWarning"]
