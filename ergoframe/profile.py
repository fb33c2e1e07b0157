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
import math
import stat
from collections.abc import Iterator, Mapping
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Literal, Optional

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError

from . import registry
from .errors import PluginError, ProfileError, UnknownPluginError, UsageError
from .interfaces import PROFILE_QUANTITIES, Plugin, PluginRef, describe_validation, nearest, quote, reported_error

__all__ = ["Profile", "load_profile", "profile_paths", "build", "SECTIONS", "load_yaml", "read_yaml_file", "read_yaml_model",
           "YamlLimitError"]

MAX_COEFFICIENTS = 200
MAX_STEPS = 5_000_000  # duration / dt beyond this is a mistake, not a drawing
MAX_DETAIL = 10.0  # unsharp amount: far past what any drawing wants (2 is the shipped default)
MAX_SEED = 2**63 - 1  # seeds fit a signed 64-bit integer (numpy, other languages)

# What a profile may hold (docs/plugins.md, "Robot profiles"). The shipped profiles
# are ~2 KB; these bounds are checked before the YAML is parsed / expanded, so a hostile file
# costs no more than reading this many bytes.
MAX_PROFILE_BYTES = 256 * 1024
MAX_YAML_VALUES = 50_000  # scalars, lists and mappings after YAML aliases are expanded
# Physically sensible ranges, SI units. A canvas from a micrometre to a kilometre; a pen from
# a micrometre to a metre; no more elongated than 20:1 (the target grid's height follows the
# aspect ratio, so an extreme one is a memory bomb, not a drawing).
CANVAS_RANGE = (1e-6, 1e3)
PEN_WIDTH_RANGE = (1e-6, 1.0)
MAX_ASPECT = 20.0
PEN_SPEED_RANGE = (1e-6, 10.0)  # m/s
DT_RANGE = (1e-5, 10.0)  # s
MAX_DURATION = 86_400.0  # s: a day of drawing
# Every other number in a profile (plugin sections included): finite and, unless zero, of a
# magnitude in this range. Nothing a drawing robot is configured with lies outside it, in SI
# or the plugin's own units; a number beyond it (1e308, 1e-308) only overflows somewhere later.
MAGNITUDE_RANGE = (1e-12, 1e9)
# A plugin parameter named after a profile-level quantity is that quantity (docs/glossary.md):
# wherever it is set, it has the profile's range (a pen speed of 1e9 m/s is as wrong in
# dynamics.single_integrator as in pen.speed).
QUANTITY_RANGES = {"pen_speed": (*PEN_SPEED_RANGE, "m/s"), "pen_width": (*PEN_WIDTH_RANGE, "m")}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _ranged(lo: float, hi: float, description: str, default: Any = ...) -> Any:
    """A finite float field in [lo, hi] (its description says so)."""
    return Field(default, ge=lo, le=hi, allow_inf_nan=False, description=f"{description} ({lo:g} … {hi:g})")


class Canvas(_Strict):
    width: float = _ranged(*CANVAS_RANGE, "drawing area width, metres")
    height: float = _ranged(*CANVAS_RANGE, "drawing area height, metres")

    @model_validator(mode="after")
    def _aspect(self) -> "Canvas":
        ratio = max(self.width / self.height, self.height / self.width)
        if ratio > MAX_ASPECT:
            raise ValueError(f"{self.width:g} × {self.height:g} m is {ratio:.3g}:1; a canvas is at most "
                             f"{MAX_ASPECT:g}:1")
        return self


class Pen(_Strict):
    width: float = _ranged(*PEN_WIDTH_RANGE, "width of the line the pen leaves, metres; "
                           "given to every plugin parameter named pen_width")
    speed: Optional[float] = _ranged(*PEN_SPEED_RANGE, "the speed the pen draws at, m/s; "
                                     "given to every plugin parameter named pen_speed", None)
    lift_seconds: float = Field(0.0, ge=0, le=60, allow_inf_nan=False, description=(
        "machine time one pen lift costs (raise and lower, dwells included), seconds; "
        "0: lifts are free (0 … 60)"))
    machine_speed: Optional[float] = _ranged(*PEN_SPEED_RANGE, "the speed the machine draws at, m/s, when it "
                                             "is not pen.speed (a plotter runs the planned path at its "
                                             "feed); lift_seconds × this is the path a lift costs", None)


class PenSpec(_Strict):
    """One pen of a palette (``pens:``, for ``ergoframe draw --pens profile``; ergoframe.pens)."""

    name: str = Field(min_length=1, max_length=40, pattern=r"^[A-Za-z0-9][A-Za-z0-9 _.-]*$",
                      description="what the pen is called (layer names, the pen-change prompt)")
    color: str = Field(description="its ink: #rrggbb or a CSS colour name")
    width: Optional[float] = _ranged(*PEN_WIDTH_RANGE, "its line width, metres; default pen.width", None)

    @field_validator("color")
    @classmethod
    def _color(cls, value: str) -> str:
        from matplotlib.colors import to_hex  # CSS names and hex forms, as plotter tools take them

        try:
            return to_hex(value, keep_alpha=False)
        except ValueError:
            raise PydanticCustomError("color", "is not a colour: give #rrggbb or a CSS name such as cyan") from None


class DrawDefaults(_Strict):
    """Defaults for ``ergoframe draw``; every one can be overridden on the command line."""

    controller: str = "cfec"
    dynamics: str = "single_integrator"
    duration: float = Field(60.0, gt=0, le=MAX_DURATION, allow_inf_nan=False, description="seconds of drawing")
    max_duration: float | None = Field(None, gt=0, le=MAX_DURATION, allow_inf_nan=False, description=(
        "when set, a drawing whose duration is not given and whose tones need more time than duration "
        "(the controller says how much) is drawn for this long instead: a dark photo gets more time; "
        "a duration the caller gives is exact. None: duration is exact"))
    dt: float = _ranged(*DT_RANGE, "control period, seconds", 0.01)
    coefficients: int = Field(20, ge=1, le=MAX_COEFFICIENTS, description="K per axis")
    sample: str = "portrait"
    contrast: Literal["auto", "none", "clahe"] = "auto"
    detail: float = Field(0.0, ge=0, le=MAX_DETAIL, allow_inf_nan=False, description=(
        "after the contrast step, sharpen the image by this amount of unsharp masking (blur 1/64 of "
        "the image's width): small dark features — eyes, glasses, a mouth — stand out from their "
        "surroundings (0: off)"))
    fit: str = Field("contain", description="how an image fits the canvas: contain (whole image, white "
                     "margins), cover (fill the canvas, crop the overflow, centred) or crop:x0,y0,x1,y1 "
                     "(that box, fractions of the image's width and height from its top-left corner)")
    seed: int = Field(0, ge=0, le=MAX_SEED)
    ink: bool = Field(True, description="plan the ink: the pen's footprint and tone, pen lifts where no ink is "
                      "owed (false: the paper's point pen, one continuous stroke)")
    feedback: Literal["none", "computed", "camera"] = Field(
        "computed", description="what a replanning controller replans from: none (open loop), computed (the "
        "ink model of the plan so far) or camera (the backend's camera)")
    start: tuple[float, float] = Field((0.5, 0.5), description="pen start, fractions of the canvas")

    @model_validator(mode="after")
    def _steps(self) -> "DrawDefaults":
        if not all(0.0 <= f <= 1.0 for f in self.start):
            raise ValueError(f"start must be two fractions of the canvas in [0, 1]; got {list(self.start)}")
        if self.dt > self.duration:
            raise ValueError(f"dt ({self.dt:g} s) must not exceed duration ({self.duration:g} s)")
        if self.duration / self.dt > MAX_STEPS:
            raise ValueError(f"duration / dt is {self.duration / self.dt:.3g} steps; at most {MAX_STEPS:,}")
        if self.max_duration is not None:
            if self.max_duration < self.duration:
                raise ValueError(f"max_duration ({self.max_duration:g} s) must not be less than duration "
                                 f"({self.duration:g} s)")
            if self.max_duration / self.dt > MAX_STEPS:
                raise ValueError(f"max_duration / dt is {self.max_duration / self.dt:.3g} steps; "
                                 f"at most {MAX_STEPS:,}")
        return self

    @property
    def duration_range(self) -> list[float] | None:
        """[duration, max_duration] when the target's need chooses between them, else None."""
        return None if self.max_duration is None else [self.duration, self.max_duration]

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
    # A palette for drawing one picture with several pens (ergoframe.pens), in drawing order.
    pens: list[PenSpec] = Field(default_factory=list, max_length=16)
    source: Optional[str] = Field(None, exclude=True)

    @model_validator(mode="after")
    def _pen_fits(self) -> "Profile":
        if self.pen.width >= min(self.canvas.width, self.canvas.height):
            raise ValueError(f"pen.width ({self.pen.width:g} m) must be narrower than the canvas "
                             f"({self.canvas.width:g} × {self.canvas.height:g} m)")
        return self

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
        if not overrides:
            return _prepare(kind, name, section, self.section_path(kind, name), src, self.quantities)[1]
        # The profile's own section first: an error there is the file's. Then any error is the
        # overrides', whichever field it is reported on (a bed too small for the profile's
        # margin is the overridden bed's fault, reported on 'margin').
        _prepare(kind, name, section, self.section_path(kind, name), src, self.quantities)
        cls = _plugin_class(kind, name, self.section_path(kind, name), overrides_source)
        section.update(cls.upgrade_params(overrides, self.section_path(kind, name), overrides_source))
        _, kwargs = _prepare(kind, name, section, self.section_path(kind, name), overrides_source, self.quantities)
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


def _out_of_range(value: Any, path: tuple = ()) -> str | None:
    """Why a number in ``value`` (a validated section: models, lists, dicts) is not finite or
    outside MAGNITUDE_RANGE, naming its dotted path; None when every number is fine."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int) and abs(value) <= MAX_SEED:
        return None  # whole numbers are counts, seeds, ports: bounded by their own fields
    if isinstance(value, (int, float)):
        lo, hi = MAGNITUDE_RANGE
        x = abs(float(value)) if isinstance(value, float) else math.inf
        if x == 0 or lo <= x <= hi:  # inf and nan fail both
            return None
        where = ".".join(map(str, path))
        return (f"'{where}' must be a finite number of magnitude {lo:g} … {hi:g} (or 0); "
                f"got {quote(value)}")
    if isinstance(value, BaseModel):
        items: Any = ((k, getattr(value, k)) for k in type(value).model_fields)
    elif isinstance(value, Mapping):
        items = value.items()
    elif isinstance(value, (list, tuple)):
        items = enumerate(value)
    else:
        return None
    for k, v in items:
        bad = _out_of_range(v, (*path, k))
        if bad is not None:
            return bad
    return None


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
    for key in kwargs:  # what the profile sets (a plugin's own defaults are its author's)
        value = getattr(model, key, None)
        bad = None if isinstance(value, PluginRef) else _out_of_range(value, (where, key))
        if bad is None and key in QUANTITY_RANGES and isinstance(value, (int, float)):
            lo, hi, unit = QUANTITY_RANGES[key]  # the same quantity as the profile's: the same range
            if not lo <= value <= hi:
                bad = (f"'{where}.{key}' must be from {lo:g} to {hi:g} {unit}, as '{PROFILE_QUANTITIES[key]}'; "
                       f"got {quote(value)}")
        if bad is not None:
            raise ProfileError(f"{label(key)}: {bad}")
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
        if overrides:  # the profile alone built at load; what changed is the overrides
            try:
                cls(_where=profile.section_path(kind, name), **profile.plugin_params(kind, name))
            except ProfileError:
                pass
            else:
                raise ProfileError(f"{overrides_source}: {exc}") from None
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


class YamlLimitError(ValueError):
    """YAML text beyond what ergoframe reads (its size, its alias expansion, its nesting)."""


def _expanded(node: yaml.Node, limit: int) -> None:
    """Raise YamlLimitError if ``node`` expands to more than ``limit`` values, counting every
    alias as a full copy of what it names (a 500-byte alias bomb is 9⁸ values), or refers to
    itself. Aliases are shared nodes in the composed graph, so this costs one visit per node."""
    sizes: dict[int, int] = {}
    busy: set[int] = set()

    def size(n: yaml.Node, path: tuple[str, ...]) -> int:
        key = id(n)
        if key in sizes:
            return sizes[key]
        if key in busy:
            raise YamlLimitError(f"{_at(path)}a YAML alias refers to itself")
        busy.add(key)
        total = 1
        if isinstance(n, yaml.SequenceNode):
            for child in n.value:
                total += size(child, path)
        elif isinstance(n, yaml.MappingNode):
            for k, v in n.value:
                total += size(k, path) + size(v, (*path, str(k.value) if isinstance(k, yaml.ScalarNode) else "?"))
        if total > limit:
            raise YamlLimitError(f"{_at(path)}YAML aliases expand to more than {limit:,} values")
        busy.discard(key)
        sizes[key] = total
        return total

    size(node, ())


def _at(path: tuple[str, ...]) -> str:
    return f"'{'.'.join(path)}': " if path else ""


def load_yaml(text: str, max_values: int = MAX_YAML_VALUES) -> Any:
    """``yaml.safe_load(text)``, except that aliases are expanded only after the composed
    document is known to hold at most ``max_values`` values (see :func:`_expanded`). Raises
    YamlLimitError beyond that (or nested too deep to parse), yaml.YAMLError for bad YAML."""
    loader = yaml.SafeLoader(text)
    try:
        try:
            node = loader.get_single_node()
        except RecursionError:
            raise YamlLimitError("nested too deeply") from None
        if node is None:
            return None
        try:
            _expanded(node, max_values)
            return loader.construct_document(node)
        except RecursionError:
            raise YamlLimitError("nested too deeply") from None
    finally:
        loader.dispose()


def _not_a_file(path: Path) -> str | None:
    """Why ``path`` cannot be read as a file (missing, a directory, a pipe…), or None."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        return "no such file"
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if stat.S_ISREG(mode):
        return None
    return f"is {file_kind(mode)}, not a file"


def file_kind(mode: int) -> str:
    """What a non-regular file is, in words ('a directory', 'a named pipe (FIFO)', …)."""
    for test, words in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a named pipe (FIFO)"),
                        (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                        (stat.S_ISBLK, "a block device")):
        if test(mode):
            return words
    return "not a regular file"


def read_yaml_model(path: Path, model: type[BaseModel], what: str = "robot profile") -> Any:
    """``model`` validated from the YAML mapping in ``path`` (read as :func:`read_yaml_file`
    reads it); a wrong shape or field is a one-line ProfileError naming the file and field."""
    data = read_yaml_file(path, what)
    if not isinstance(data, dict):
        raise ProfileError(f"{path}: a {what} must be a YAML mapping, got {type(data).__name__}")
    try:
        return model(**data)
    except ValidationError as exc:
        raise ProfileError(f"{path}: {describe_validation(exc, '', model)}") from None


def read_yaml_file(path: Path, what: str = "robot profile") -> Any:
    """The YAML document in ``path``, read within MAX_PROFILE_BYTES and MAX_YAML_VALUES (checked
    before it is parsed, resp. expanded). Any problem is a one-line ProfileError naming the file
    (``what`` it should be: "robot profile", "grid", …)."""
    why = _not_a_file(path)
    if why == "no such file":
        raise ProfileError(f"{path}: no such {what} file")
    if why is not None:  # never opened: a FIFO would block the read
        raise ProfileError(f"{path}: {why.replace('a file', f'a {what} file')}")
    size = path.stat().st_size
    if size > MAX_PROFILE_BYTES:  # before reading: a 50 MB flow list takes minutes to parse
        raise ProfileError(f"{path}: {size:,} bytes; a {what} file is at most {MAX_PROFILE_BYTES:,}")
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_PROFILE_BYTES + 1)
    except OSError as exc:
        raise ProfileError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if len(raw) > MAX_PROFILE_BYTES:  # grew since stat
        raise ProfileError(f"{path}: more than {MAX_PROFILE_BYTES:,} bytes; a {what} file is at most that")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProfileError(f"{path}: not valid YAML (not UTF-8 text: {exc.reason} at byte {exc.start})") from None
    try:
        return load_yaml(text)
    except YamlLimitError as exc:
        raise ProfileError(f"{path}: {exc}; a {what} file is far smaller") from None
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ProfileError(f"{path}: not valid YAML ({first})") from None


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
    prof = read_yaml_model(path, Profile)
    prof.source = str(path)
    bad = _out_of_range(prof.model_dump(include={"canvas", "pen", "draw"}))
    if bad is not None:
        raise ProfileError(f"{path}: {bad}")
    prof.validate_plugins()
    return prof
