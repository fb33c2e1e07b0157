"""Robot profiles: YAML files that choose an embodiment and its defaults.

A profile is found by path, or by name among the ``*.yaml`` files of every package
registered in the ``ergoframe.robots`` entry-point group. It is validated when it loads,
with pydantic, *including every plugin section*: ``backend.params``, ``controllers.<name>``,
``dynamics.<name>`` and any plugin chosen inside them (a :class:`~ergoframe.interfaces.PluginRef`,
e.g. a backend's transport) are checked against that plugin's ``Params``, so a typo anywhere
is an error naming the file, the field path and the nearest valid name, before anything runs.
Loading imports only the plugins the profile names. Renamed keys (a plugin's
``renamed_params``) are rewritten in the loaded profile, with one deprecation warning each.

Building a plugin from a profile is done in one place, :func:`build`::

    build(kind, name, profile=None, overrides=None, *, overrides_source="overrides") -> Plugin

It constructs the plugin with :meth:`Profile.plugin_params` — the plugin's own section, then
``overrides`` (e.g. command-line values, renamed keys rewritten too), then every profile-level
quantity the plugin's ``Params`` declares and neither sets (``pen_speed`` ← ``pen.speed``,
``pen_width`` ← ``pen.width``; see ``interfaces.PROFILE_QUANTITIES``), also inside nested
plugin choices. ``Plugin(_where=..., **params)`` still works for a plugin built without a profile.
"""
from __future__ import annotations

import difflib
from collections.abc import Iterator, Mapping
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Literal, Optional

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from pydantic_core import PydanticCustomError

from . import registry
from .errors import PluginError, ProfileError, UnknownPluginError, UsageError
from .interfaces import PROFILE_QUANTITIES, Plugin, PluginRef, describe_validation, nearest, reported_error

__all__ = ["Profile", "load_profile", "profile_paths", "build", "SECTIONS"]

MAX_COEFFICIENTS = 200


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Canvas(_Strict):
    width: float = Field(gt=0, description="drawing area width, metres")
    height: float = Field(gt=0, description="drawing area height, metres")


class Pen(_Strict):
    width: float = Field(gt=0, description="width of the line the pen leaves, metres; "
                         "given to every plugin parameter named pen_width")
    speed: Optional[float] = Field(None, gt=0, description="the speed the pen draws at, m/s; "
                                   "given to every plugin parameter named pen_speed")


class DrawDefaults(_Strict):
    """Defaults for ``ergoframe draw``; every one can be overridden on the command line."""

    controller: str = "cfec"
    dynamics: str = "single_integrator"
    duration: float = Field(60.0, gt=0, description="seconds of drawing")
    dt: float = Field(0.01, gt=0, description="control period, seconds")
    coefficients: int = Field(20, ge=1, le=MAX_COEFFICIENTS, description="K per axis")
    sample: str = "portrait"
    contrast: Literal["auto", "none", "clahe"] = "auto"
    fit: str = Field("contain", description="how an image fits the canvas: contain (whole image, white "
                     "margins), cover (fill the canvas, crop the overflow, centred) or crop:x0,y0,x1,y1 "
                     "(that box, fractions of the image's width and height from its top-left corner)")
    seed: int = 0
    start: tuple[float, float] = Field((0.5, 0.5), description="pen start, fractions of the canvas")


    @field_validator("fit")
    @classmethod
    def _fit(cls, value: str) -> str:
        from .target import FIT_HELP, fit_spec  # checked here: a bad draw.fit fails when the profile loads

        try:
            return fit_spec(value)
        except UsageError:
            raise PydanticCustomError("fit", f"is not a fit. {FIT_HELP}") from None


class PluginChoice(_Strict):
    name: str
    params: dict[str, Any] = Field(default_factory=dict)


# Where each kind's parameters live in a profile (the backend's: backend.params).
SECTIONS = {"controller": "controllers", "dynamics": "dynamics"}


class Profile(_Strict):
    name: str
    description: str = ""
    backend: PluginChoice
    canvas: Canvas
    pen: Pen
    draw: DrawDefaults = Field(default_factory=DrawDefaults)
    # Parameters per plugin name, used when that controller / dynamics model is chosen.
    controllers: dict[str, dict[str, Any]] = Field(default_factory=dict)
    dynamics: dict[str, dict[str, Any]] = Field(default_factory=dict)
    source: Optional[str] = Field(None, exclude=True)

    @property
    def size(self) -> tuple[float, float]:
        return (self.canvas.width, self.canvas.height)

    @property
    def quantities(self) -> dict[str, Any]:
        """The profile-level quantities this profile sets, by plugin parameter name."""
        out = {}
        for param, path in PROFILE_QUANTITIES.items():
            value: Any = self
            for part in path.split("."):
                value = getattr(value, part, None)
            if value is not None:
                out[param] = value
        return out

    def section_path(self, kind: str, name: str) -> str:
        """Where the parameters of plugin ``kind``/``name`` sit in this profile (dotted)."""
        if kind == "backend":
            return "backend.params"
        if kind in SECTIONS:
            return f"{SECTIONS[kind]}.{name}"
        return kind

    def section(self, kind: str, name: str) -> dict[str, Any]:
        """The parameters this profile sets for one plugin (as written, renamed keys rewritten)."""
        if kind == "backend":
            return dict(self.backend.params) if name == self.backend.name else {}
        if kind in SECTIONS:
            return dict(getattr(self, SECTIONS[kind]).get(name, {}))
        if kind in registry.GROUPS:
            return {}  # transports are chosen inside a backend's params
        raise ValueError(f"unknown plugin kind {kind!r}; kinds: {', '.join(registry.GROUPS)}")

    def validate_plugins(self) -> None:
        """Check every plugin the profile names and every plugin section against that
        plugin's Params (see the module docstring); rewrite renamed keys in place.
        Raises ProfileError naming the file, the field path and the nearest valid name."""
        src = self.source or f"profile '{self.name}'"
        for kind in ("controller", "dynamics"):
            chosen = getattr(self.draw, kind)
            if chosen not in registry.specs(kind):
                raise ProfileError(f"{src}: 'draw.{kind}' {_unknown(kind, chosen)}")
        quantities = self.quantities
        self.backend.params, _ = _prepare("backend", self.backend.name, self.backend.params, "backend.params",
                                          src, quantities, name_at="backend.name")
        for kind, attr in SECTIONS.items():
            table = getattr(self, attr)
            for name in list(table):
                table[name], _ = _prepare(kind, name, table[name], f"{attr}.{name}", src, quantities)

    def plugin_params(self, kind: str, name: str, overrides: Mapping[str, Any] | None = None, *,
                      overrides_source: str = "overrides") -> dict[str, Any]:
        """The keyword arguments :func:`build` constructs plugin ``kind``/``name`` with: its
        section of this profile, then ``overrides``, then the profile-level quantities its
        Params declares and neither sets (nested plugin choices included). Validated: an
        error names this profile's file, or ``overrides_source`` for an overridden key."""
        section = self.section(kind, name)
        src = self.source or f"profile '{self.name}'"
        over = set(overrides or ())
        if overrides:
            cls = _plugin_class(kind, name, self.section_path(kind, name), overrides_source)
            section.update(cls.upgrade_params(overrides, self.section_path(kind, name), overrides_source))

        def origin(key: str) -> str:
            return overrides_source if key in over else src

        _, kwargs = _prepare(kind, name, section, self.section_path(kind, name), origin, self.quantities)
        return kwargs


def _unknown(kind: str, name: str) -> str:
    valid = registry.names(kind)
    return (f"names no installed {kind} '{name}'. Valid {kind} names: {', '.join(valid) or '(none installed)'}."
            f"{nearest(name, valid)} See 'ergoframe list'.")


def _plugin_class(kind: str, name: str, where: str, source: str) -> type[Plugin]:
    """The plugin class, or a ProfileError saying why the profile cannot use it."""
    if name not in registry.specs(kind):
        raise ProfileError(f"{source}: '{where}' {_unknown(kind, name)}")
    try:
        return registry.spec(kind, name).load()
    except PluginError as exc:  # broken: say which profile field needs it
        raise ProfileError(f"{source}: '{where}' needs {exc}") from None


def _refs(value: Any, path: tuple = ()) -> Iterator[tuple[tuple, PluginRef]]:
    """Every PluginRef inside a validated Params model, with its path of fields / indices."""
    if isinstance(value, PluginRef):
        yield path, value
    elif isinstance(value, BaseModel):
        for key in type(value).model_fields:
            yield from _refs(getattr(value, key), (*path, key))
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            yield from _refs(item, (*path, i))
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _refs(item, (*path, key))


def _get(data: Any, path: tuple) -> Any:
    for part in path:
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return None
    return data


def _set(data: Any, path: tuple, value: Any) -> Any:
    """``data`` with ``value`` at ``path``; the containers along the path are copied."""
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(data, list):
        out = list(data)
        out[head] = _set(out[head], rest, value)
        return out
    out = dict(data or {})
    out[head] = _set(out.get(head), rest, value)
    return out


def _prepare(kind: str, name: str, params: Mapping[str, Any], where: str,
             source: str | Callable[[str], str], quantities: Mapping[str, Any],
             name_at: str | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(section, keywords)`` for one plugin section: the section with renamed keys rewritten
    (what the profile keeps), and the keywords to build the plugin with (plus the
    profile-level quantities it declares and the section does not set, nested plugin choices
    likewise), both validated against the plugin's Params. ``source`` names the file in a
    message (or maps a top-level key to what it came from)."""
    label = source if callable(source) else (lambda key: source)
    cls = _plugin_class(kind, name, name_at or where, label(""))
    section = cls.upgrade_params(params, where, label(""))
    fields = cls.Params.model_fields
    injected = {q: v for q, v in quantities.items() if q in fields and q not in section}
    kwargs = {**section, **injected}
    try:
        model = cls.Params.model_validate(kwargs)
    except ValidationError as exc:
        loc = reported_error(exc).get("loc", ())
        key = str(loc[0]) if loc else ""
        said = describe_validation(exc, where, cls.Params, cls.renamed_params)
        if key in injected:  # the profile-level value does not suit this plugin
            said += f" (the profile's '{PROFILE_QUANTITIES[key]}')"
        raise ProfileError(f"{label(key)}: {said}") from None
    for path, ref in _refs(model):
        at = ".".join(str(p) for p in (where, *path))
        sub_section, sub_kwargs = _prepare(ref.kind, ref.name, ref.params, f"{at}.params", label(str(path[0])),
                                           quantities, name_at=f"{at}.name")
        raw = _get(section, path)
        if isinstance(raw, Mapping):
            if sub_section != raw.get("params", {}):
                section = _set(section, (*path, "params"), sub_section)
            kwargs = _set(kwargs, (*path, "params"), sub_kwargs)
        elif sub_kwargs != ref.params:  # a default choice that receives a profile-level quantity
            kwargs = _set(kwargs, path, {**ref.model_dump(), "params": sub_kwargs})
    return section, kwargs


def build(kind: str, name: str, profile: Profile | None = None, overrides: Mapping[str, Any] | None = None, *,
          overrides_source: str = "overrides") -> Plugin:
    """Plugin ``kind``/``name`` constructed from ``profile`` (see :meth:`Profile.plugin_params`),
    or from ``overrides`` alone when there is no profile. An unknown or broken plugin fails
    with PluginError, wrong parameters with ProfileError naming the file (or
    ``overrides_source``) and the field path."""
    cls = registry.load(kind, name)
    if profile is None:
        return cls(_where=overrides_source if overrides else "", **dict(overrides or {}))
    params = profile.plugin_params(kind, name, overrides, overrides_source=overrides_source)
    try:
        return cls(_where=profile.section_path(kind, name), **params)
    except ProfileError as exc:  # raised by the plugin's own checks beyond its Params
        raise ProfileError(f"{profile.source or profile.name}: {exc}") from None


def profile_paths() -> dict[str, tuple[Path, str]]:
    """Every profile installed by a package: name → (path, distribution)."""
    found: dict[str, tuple[Path, str]] = {}
    for spec in registry.specs("robots").values():
        try:
            pkg = spec.load()
        except Exception:
            continue  # listed as broken by `ergoframe list`
        root = resources.files(pkg.__name__)
        for entry in sorted(root.iterdir(), key=lambda p: p.name):
            if entry.name.endswith((".yaml", ".yml")):
                found.setdefault(entry.name.rsplit(".", 1)[0], (Path(str(entry)), spec.package))
    return found


def load_profile(robot: str | Path) -> Profile:
    """A profile by name or by path to a YAML file, validated with every plugin section."""
    text = str(robot)
    path = Path(text)
    if not (text.endswith((".yaml", ".yml")) or path.is_file() or "/" in text):
        table = profile_paths()
        if text not in table:
            close = difflib.get_close_matches(text, list(table), n=1)
            hint = f" Did you mean '{close[0]}'?" if close else ""
            raise UnknownPluginError(
                f"unknown robot '{text}'. Valid robots: {', '.join(table) or '(none)'}.{hint}"
                " A path to a .yaml profile works too."
            )
        path = table[text][0]
    if not path.is_file():
        raise ProfileError(f"{path}: no such robot profile file")
    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ProfileError(f"{path}: not valid YAML ({first})") from None
    if not isinstance(data, dict):
        raise ProfileError(f"{path}: a robot profile must be a YAML mapping, got {type(data).__name__}")
    try:
        prof = Profile(**data)
    except ValidationError as exc:
        raise ProfileError(f"{path}: {describe_validation(exc, '', Profile)}") from None
    prof.source = str(path)
    prof.validate_plugins()
    return prof
