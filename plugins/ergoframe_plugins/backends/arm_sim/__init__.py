"""Baxter drawing in a PyBullet simulation: the baxter pipeline, physics, physically deposited ink."""
from .backend import BaxterSimBackend, BaxterSimParams, SimWarning

__all__ = ["BaxterSimBackend", "BaxterSimParams", "SimWarning"]
