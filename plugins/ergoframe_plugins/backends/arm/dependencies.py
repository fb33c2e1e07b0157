"""The optional dependencies of the arm backends, imported when first needed.

A missing one is then an error saying what to install (at plugin load it lists the plugin as
broken with that reason) instead of an ImportError from deep inside the planning.
"""
from __future__ import annotations

import importlib
import sys
import threading
from types import ModuleType

from ergoframe.errors import ErgoframeError

__all__ = ["require"]


_imported: dict[tuple[str, tuple[str, ...]], ModuleType] = {}  # finished imports only
_lock = threading.RLock()  # re-entrant: an import may ask for another


def require(module: str, name: str, pip: str, error: type[ErgoframeError], *,
            needed_by: str = "the arm backend", submodules: tuple[str, ...] = ()) -> ModuleType:
    """``import module`` (and ``module.<sub>`` for each of ``submodules``); if that fails,
    ``error("<needed_by> needs <name> (pip install <pip>): <reason>")``. Thread-safe: a module
    is in sys.modules from the moment its import starts, so a second thread must not take it
    from there (Pinocchio, half imported, has no buildModelFromUrdf yet)."""
    key = (module, submodules)
    mod = _imported.get(key)  # the timing asks once per segment
    if mod is not None and sys.modules.get(module) is mod:  # (still the one imported: unless taken out)
        return mod
    with _lock:
        try:
            mod = importlib.import_module(module)
            for sub in submodules:
                importlib.import_module(f"{module}.{sub}")
        except ImportError as exc:
            raise error(f"{needed_by} needs {name} (pip install {pip}): {exc}") from None
        _imported[key] = mod
    return mod
