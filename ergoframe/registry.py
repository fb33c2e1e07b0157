"""Plugin discovery through entry points, lazily, as specs looked up by name.

Each kind of plugin has one entry-point group. Listing reads only the installed metadata;
a plugin's module is imported the first time it is selected (or when ``ergoframe list``
checks everything). On import the plugin is checked against the contract:

- the entry point names a class that subclasses its kind's base class
  (``ergoframe.interfaces.KIND_BASES``: Controller, Dynamics, Backend, Transport) and
  implements every abstract method;
- it speaks this ergoframe's plugin API version (``api_version``);
- **the entry-point name is the plugin's name**: ``cls.name`` must equal it. The entry-point
  name is what the command line, profiles and summaries use, so the two never differ.

A plugin that fails to import or breaks the contract becomes a *broken* entry: listed with
its one-line reason, fatal only when chosen. Two distributions registering one name: the
first keeps it, the second is listed as ``name@package``, broken, with the clash as reason.
"""
from __future__ import annotations

import difflib
import inspect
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
    name: str  # the key in the listing: the entry-point name, or name@package for a clash
    value: str
    package: str
    version: str
    _obj: Any = field(default=None, repr=False)
    error: str | None = None
    entry_point: str = ""  # the entry point's own name (defaults to ``name``)

    def __post_init__(self):
        self.entry_point = self.entry_point or self.name

    def load(self) -> Any:
        """Import the plugin (once) and check it against the plugin contract."""
        if self._obj is None and self.error is None:
            try:
                obj = metadata.EntryPoint(self.entry_point, self.value, GROUPS[self.kind]).load()
            except Exception as exc:  # any failure of third-party code marks it broken
                first = (str(exc).strip().splitlines() or [""])[0]
                self.error = f"import failed: {type(exc).__name__}: {first}"
            else:
                self.error = _contract_mismatch(self.kind, self.entry_point, obj)
                if self.error is None:
                    self._obj = obj
        if self.error is not None:
            raise PluginError(f"{self.kind} '{self.name}' (from {self.package}) is broken: {self.error}")
        return self._obj

    @property
    def broken(self) -> bool:
        return self.error is not None


def _contract_mismatch(kind: str, entry_point: str, obj: Any) -> str | None:
    """Why ``obj`` is not a valid plugin of ``kind`` registered as ``entry_point`` (one line),
    or None."""
    if kind == "robots":
        ok = isinstance(obj, types.ModuleType)
        return None if ok else "a robots entry point must name a package holding *.yaml profiles"
    from .interfaces import KIND_BASES  # here: interfaces imports this module

    base = KIND_BASES[kind]
    if not isinstance(obj, type):
        return (f"the entry point names a {type(obj).__name__}, not a class "
                f"(a {kind} plugin is a {base.__name__} subclass)")
    got = getattr(obj, "api_version", None)
    if got is not None and got != PLUGIN_API_VERSION:
        return f"plugin API version {got!r}, but this ergoframe speaks version {PLUGIN_API_VERSION}"
    if not issubclass(obj, base):
        other = [k for k, b in KIND_BASES.items() if issubclass(obj, b)]
        what = f"a {other[0]} plugin" if other else "no ergoframe plugin class"
        return (f"{obj.__name__} is {what}, not a {base.__name__}: a {kind} plugin must subclass "
                f"ergoframe.interfaces.{base.__name__}")
    if inspect.isabstract(obj):
        missing = ", ".join(sorted(getattr(obj, "__abstractmethods__", ())))
        return f"{obj.__name__} does not implement {missing}"
    if obj.name != entry_point:
        return (f"{obj.__name__}.name is {obj.name!r} but its entry point is named {entry_point!r}; "
                "the two must be equal")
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
                found[name] = PluginSpec(kind, name, ep.value, pkg, ver, entry_point=ep.name,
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
