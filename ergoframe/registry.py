"""Plugin discovery through entry points, lazily, as specs looked up by name.

Each kind of plugin has one entry-point group. Listing reads only the installed metadata;
a plugin's module is imported the first time it is selected (or when ``ergoframe list``
checks everything). A plugin that fails to import, or that is built for another plugin API
version, becomes a *broken* entry: listed with its one-line error, fatal only when chosen.
"""
from __future__ import annotations

import difflib
import types
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from .errors import PluginError, UnknownPluginError

__all__ = ["GROUPS", "PLUGIN_API_VERSION", "PluginSpec", "specs", "spec", "load", "names", "check_all"]

PLUGIN_API_VERSION = 1

GROUPS = {
    "controller": "ergoframe.controllers",
    "dynamics": "ergoframe.dynamics",
    "backend": "ergoframe.backends",
    "transport": "ergoframe.transports",
    "robots": "ergoframe.robots",
}


@dataclass
class PluginSpec:
    """One entry point: its name, ``module:attr`` value and the distribution shipping it."""

    kind: str
    name: str
    value: str
    package: str
    version: str
    _obj: Any = field(default=None, repr=False)
    error: str | None = None

    def load(self) -> Any:
        """Import the plugin (once) and check it against the plugin API."""
        if self._obj is None and self.error is None:
            try:
                obj = metadata.EntryPoint(self.name, self.value, GROUPS[self.kind]).load()
            except Exception as exc:  # any failure of third-party code marks it broken
                first = (str(exc).strip().splitlines() or [""])[0]
                self.error = f"import failed: {type(exc).__name__}: {first}"
            else:
                self.error = _api_mismatch(self.kind, obj)
                if self.error is None:
                    self._obj = obj
        if self.error is not None:
            raise PluginError(f"{self.kind} '{self.name}' (from {self.package}) is broken: {self.error}")
        return self._obj

    @property
    def broken(self) -> bool:
        return self.error is not None


def _api_mismatch(kind: str, obj: Any) -> str | None:
    if kind == "robots":
        ok = isinstance(obj, types.ModuleType)
        return None if ok else "a robots entry point must name a package holding *.yaml profiles"
    got = getattr(obj, "api_version", None)
    if got != PLUGIN_API_VERSION:
        return f"plugin API version {got!r}, but this ergoframe speaks version {PLUGIN_API_VERSION}"
    return None


_cache: dict[str, dict[str, PluginSpec]] = {}


def specs(kind: str) -> dict[str, PluginSpec]:
    """All installed plugins of one kind, by name, without importing any of them."""
    if kind not in GROUPS:
        raise ValueError(f"unknown plugin kind {kind!r}; kinds: {', '.join(GROUPS)}")
    if kind not in _cache:
        found: dict[str, PluginSpec] = {}
        for ep in metadata.entry_points(group=GROUPS[kind]):
            dist = getattr(ep, "dist", None)
            pkg = dist.metadata["Name"] if dist is not None else "?"
            ver = dist.version if dist is not None else "?"
            if ep.name in found and found[ep.name].value != ep.value:
                # Two distributions claim one name: both stay visible, the later one marked.
                name = f"{ep.name}@{pkg}"
                found[name] = PluginSpec(kind, name, ep.value, pkg, ver,
                                         error=f"name '{ep.name}' is already taken by {found[ep.name].package}")
                continue
            found[ep.name] = PluginSpec(kind, ep.name, ep.value, pkg, ver)
        _cache[kind] = dict(sorted(found.items()))
    return _cache[kind]


def names(kind: str) -> list[str]:
    return list(specs(kind))


def spec(kind: str, name: str) -> PluginSpec:
    """The spec of one plugin; an unknown name fails with the valid ones and a suggestion."""
    table = specs(kind)
    if name in table:
        return table[name]
    valid = list(table)
    close = difflib.get_close_matches(name, valid, n=1)
    hint = f" Did you mean '{close[0]}'?" if close else ""
    raise UnknownPluginError(
        f"unknown {kind} '{name}'. Valid {kind} names: {', '.join(valid) or '(none installed)'}.{hint}"
        " See 'ergoframe list'."
    )


def load(kind: str, name: str) -> Any:
    return spec(kind, name).load()


def check_all() -> dict[str, dict[str, PluginSpec]]:
    """Import every plugin so the listing can show which ones are broken."""
    out = {}
    for kind in GROUPS:
        for s in specs(kind).values():
            try:
                s.load()
            except PluginError:
                pass
        out[kind] = specs(kind)
    return out


def clear_cache() -> None:
    """Forget what was discovered (after installing a package at run time, in tests)."""
    _cache.clear()
