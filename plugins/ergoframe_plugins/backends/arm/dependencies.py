"""The optional dependencies of the arm backends, imported when first needed.

A missing one is then an error saying what to install (at plugin load it lists the plugin as
broken with that reason) instead of an ImportError from deep inside the planning.
"""
from __future__ import annotations

import importlib
import sys
from types import ModuleType

from ergoframe.errors import ErgoframeError

__all__ = ["require"]


def require(module: str, name: str, pip: str, error: type[ErgoframeError], *,
            needed_by: str = "the arm backend", submodules: tuple[str, ...] = ()) -> ModuleType:
    """``import module`` (and ``module.<sub>`` for each of ``submodules``); if that fails,
    ``error("<needed_by> needs <name> (pip install <pip>): <reason>")``."""
    mod = sys.modules.get(module)  # imported already: the timing asks once per segment
    if mod is not None and all(sys.modules.get(f"{module}.{sub}") is not None for sub in submodules):
        return mod
    try:
        mod = importlib.import_module(module)
        for sub in submodules:
            importlib.import_module(f"{module}.{sub}")
    except ImportError as exc:
        raise error(f"{needed_by} needs {name} (pip install {pip}): {exc}") from None
    return mod
