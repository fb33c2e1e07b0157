"""ergoframe: visual input to physical drawing motion, with ergodic control as the objective.

The core (this package) holds the target, the Fourier basis and metric, the plugin
registry and interfaces, robot profiles and the run directory. Every concrete controller,
dynamics model and backend is a plugin found through entry points.

What a plugin author and a Python user need is importable from here (docs/plugins.md):
the interfaces (``Controller``, ``Dynamics``, ``Backend``, ``Transport``, ``Problem``, ``Plan``,
``Execution``, ``Job``), ``draw``, ``load_profile`` and ``build`` (a plugin from a profile), and
``Run`` (an existing run directory). All but ``draw`` are imported on first use.
"""
from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

from .errors import ErgoframeError  # noqa: E402
from .registry import PLUGIN_API_VERSION  # noqa: E402

# Imported now, not lazily: importing the submodule ergoframe.draw would otherwise rebind the
# package attribute ``draw`` to that module, and ``ergoframe.draw(...)`` would stop working.
from .draw import Result, draw  # noqa: E402

# name → module that defines it (relative to this package)
_LAZY = {
    "Basis": "basis",
    "Controller": "interfaces", "Dynamics": "interfaces", "Backend": "interfaces",
    "Transport": "interfaces", "Problem": "interfaces", "Plan": "interfaces",
    "Execution": "interfaces", "Job": "interfaces", "PluginRef": "interfaces",
    "load_profile": "profile", "build": "profile", "Profile": "profile",
    "Run": "run", "Summary": "run", "Settings": "run",
}

__all__ = ["__version__", "ErgoframeError", "PLUGIN_API_VERSION", "draw", "Result", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value  # later look-ups skip this hook
        return value
    raise AttributeError(f"module 'ergoframe' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
