"""The plugin interfaces: dynamics model, controller, backend and transport.

Units: metres, seconds, radians. The canvas frame has its origin at the bottom-left of the
drawing area, x right, y up. A plugin's tunable parameters are a pydantic model ``Params``
(defaults and bounds in one place); the constructor only validates and stores them, as in
scikit-learn, so a YAML profile maps onto ``Plugin(**params)``.

The contract the registry checks when it imports a plugin (see docs/plugins.md): the class
subclasses its kind's base here (``KIND_BASES``), inherits ``api_version``, implements every
abstract method, and its ``name`` equals its entry-point name.
"""
from __future__ import annotations

import difflib
import reprlib
import typing
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .basis import Basis
from .errors import PlanningError, ProfileError, deprecated
from .kernels import mirror
from .linalg import discretise
from .registry import PLUGIN_API_VERSION

__all__ = ["NoParams", "Plugin", "PluginRef", "Dynamics", "Problem", "Plan", "Controller", "Execution", "Job",
           "Observer", "Backend", "Transport", "KIND_BASES", "PROFILE_QUANTITIES", "describe_validation", "quote"]

# Profile-level quantities: a Params field with one of these names receives the profile's value
# (at that dotted profile path) when the core builds the plugin from a profile, unless the
# plugin's own section sets it. See docs/glossary.md for names and units.
PROFILE_QUANTITIES: dict[str, str] = {"pen_speed": "pen.speed", "pen_width": "pen.width"}

QUOTE_LIMIT = 80  # characters of a value an error message quotes at most

_repr = reprlib.Repr()
_repr.maxlevel, _repr.maxlist, _repr.maxtuple, _repr.maxdict = 3, 8, 8, 6
_repr.maxstring = _repr.maxother = _repr.maxlong = QUOTE_LIMIT


class NoParams(BaseModel):
    model_config = ConfigDict(extra="forbid")


def quote(value: Any, limit: int = QUOTE_LIMIT) -> str:
    """``repr(value)`` cut to at most ``limit`` characters. Never builds the whole repr: a
    YAML alias bomb expands to gigabytes."""
    text = _repr.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _model_of(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside an annotation (``M``, ``M | None``, ``list[M]``, …), if any."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _model_of(arg)
        if found is not None:
            return found
    return None


def _fields_at(model: type[BaseModel] | None, loc: tuple) -> list[str]:
    """The field names valid at ``loc`` (a pydantic error location) inside ``model``."""
    cur = model
    for part in loc:
        fields = getattr(cur, "model_fields", None) or {}
        if part in fields:  # list indices and dict keys leave the model where it is
            cur = _model_of(fields[part].annotation)
    fields = getattr(cur, "model_fields", None) or {}
    return [n for n, f in fields.items() if not f.exclude]


def nearest(name: str, valid: list[str], aliases: Mapping[str, str] | None = None) -> str:
    """`` Did you mean 'x'?`` for the closest of ``valid`` (or of the old names in ``aliases``,
    old → new, answered with the new name), or ``""``. The cutoff is below difflib's default
    0.6 so a misspelt word in a compound name still finds it ('q_wieght' → 'metric_weight')."""
    table = {v: v for v in valid}
    for old, new in (aliases or {}).items():
        table.setdefault(old, new)
    close = difflib.get_close_matches(str(name), list(table), n=1, cutoff=0.5)
    return f" Did you mean '{table[close[0]]}'?" if close else ""


def reported_error(exc: ValidationError) -> dict[str, Any]:
    """The one of a pydantic error's entries a message reports: an unknown key first (it
    usually explains a missing one, a misspelt name), else the first."""
    errors = exc.errors()
    return next((e for e in errors if e.get("type") == "extra_forbidden"), errors[0])


def describe_validation(exc: ValidationError, where: str, model: type[BaseModel] | None = None,
                        aliases: Mapping[str, str] | None = None) -> str:
    """One line from a pydantic error: where, the field path, what is wrong, what was given
    (at most QUOTE_LIMIT characters of it) and, for an unknown field of ``model``, the
    nearest valid name (``aliases``: a plugin's renamed_params, for top-level fields)."""
    errors = exc.errors()
    err = reported_error(exc)
    loc = tuple(err.get("loc", ()))
    path = ".".join(str(p) for p in loc)
    msg = err.get("msg", "invalid")
    hint = ""
    if err.get("type") == "extra_forbidden":
        msg = "is not a known field"
        if loc:
            hint = nearest(str(loc[-1]), _fields_at(model, loc[:-1]), aliases if len(loc) == 1 else None)
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    field_ = f"{where}.{path}" if where and path else (where or path)
    said = f"'{field_}' {msg}; got {quote(err.get('input'))}{more}"
    return f"{said}.{hint}" if hint else said


class Plugin(ABC):
    """What every plugin has.

    Every subclass sets ``name`` (equal to its entry-point name; the registry refuses a
    mismatch) and, if it takes parameters, ``Params`` (a pydantic model, ``extra="forbid"``).
    ``api_version`` is inherited; a plugin built for another API version is listed as broken.

    ``renamed_params`` maps old parameter names to new ones (``{"Q": "metric_weight"}``): an
    old key in a profile section or in the constructor's keywords is rewritten to the new one,
    with one :class:`~ergoframe.errors.ErgoframeDeprecationWarning` naming the file (or the
    plugin), the old and the new key. Keep an entry for one release after a rename.

    A ``Params`` field named after a profile-level quantity (``PROFILE_QUANTITIES``:
    ``pen_speed``, ``pen_width``) receives the profile's value (``pen.speed``, ``pen.width``)
    when the core builds the plugin from a profile, unless the plugin's section sets it. Give
    such a field a default (or None and a fallback) so the plugin also works when constructed
    directly.
    """

    api_version: ClassVar[int] = PLUGIN_API_VERSION
    name: ClassVar[str] = ""
    Params: ClassVar[type[BaseModel]] = NoParams
    renamed_params: ClassVar[dict[str, str]] = {}

    def __init__(self, _where: str = "", **params: Any):
        params = self.upgrade_params(params, _where, self.name)
        try:
            self.params = self.Params(**params)
        except ValidationError as exc:
            said = describe_validation(exc, _where, self.Params, self.renamed_params)
            raise ProfileError(f"{self.name}: {said}") from None

    @classmethod
    def upgrade_params(cls, params: Mapping[str, Any], where: str = "", source: str = "") -> dict[str, Any]:
        """``params`` with every old name of ``renamed_params`` rewritten to its new one, in
        place (the order of keys kept). One deprecation warning per old key, reading
        ``<source>: '<where>.<old>' is deprecated: use '<new>' …``. Giving both names is an error."""
        out = dict(params)
        found = [old for old in cls.renamed_params if old in out]
        if not found:
            return out
        prefix = f"{source}: " if source else ""

        def at(key: str) -> str:
            return f"{where}.{key}" if where else key

        for old in found:
            new = cls.renamed_params[old]
            if new in out:
                raise ProfileError(f"{prefix}'{at(old)}' is the old name of '{new}', which is set too; "
                                   f"keep only '{new}'")
            out = {(new if k == old else k): v for k, v in out.items()}
            deprecated(f"{prefix}'{at(old)}' is deprecated: use '{new}' "
                       "(the old name is accepted until the next release)")
        return out

    def get_params(self) -> dict[str, Any]:
        return self.params.model_dump()


class PluginRef(BaseModel):
    """A plugin chosen inside another plugin's Params: ``{name: NAME, params: {…}}``.

    Subclass it once per kind and give the field a default, e.g.::

        class TransportRef(PluginRef):
            kind: ClassVar[str] = "transport"
            name: str = "file"

    When a profile loads, ``params`` is validated against that plugin's ``Params`` like any
    other section (renamed keys rewritten, unknown names refused with the nearest valid one),
    and building from the profile gives it the profile-level quantities it declares.
    ``build()`` makes the plugin.
    """

    model_config = ConfigDict(extra="forbid")
    kind: ClassVar[str] = ""
    name: str
    params: dict[str, Any] = Field(default_factory=dict)

    def build(self, where: str = "") -> "Plugin":
        """The referenced plugin, constructed with ``params`` (``where``: this ref's field
        path, for error messages)."""
        from . import registry

        return registry.load(self.kind, self.name)(_where=f"{where}.params" if where else "params", **self.params)


# -- dynamics -------------------------------------------------------------------------------
class Dynamics(Plugin):
    """ẋ = f(x, u) with the pen position p = pen(x) ∈ R² as the output.

    Every subclass sets ``state_names``, ``input_names`` and implements ``f``, ``dfdx``,
    ``dfdu``, ``initial_state``. Some set:

    - ``pen_index`` (default (0, 1)) and ``pen_velocity_index``: where p and ṗ sit in x, used
      by the default ``pen``, ``pen_jacobian`` and ``reflect``;
    - ``integrator_order`` = 1 (ṗ = u) or 2 (p̈ = u) when the pen is a pure chain of
      integrators of the control, the only systems CFEC handles;
    - ``u_max``: the bound on |u| (Euclidean), or None when the model has no saturation;
      ``saturate(u)`` maps any control to the nearest admissible one (override it for other
      limits, e.g. a forward-only cart).
    """

    state_names: ClassVar[tuple[str, ...]] = ()
    input_names: ClassVar[tuple[str, ...]] = ("ux", "uy")
    pen_index: ClassVar[tuple[int, int]] = (0, 1)
    pen_velocity_index: ClassVar[tuple[int, int] | None] = None
    integrator_order: ClassVar[int | None] = None

    @property
    def n(self) -> int:
        return len(self.state_names)

    @property
    def m(self) -> int:
        return len(self.input_names)

    @property
    def u_max(self) -> float | None:
        return None

    def saturate(self, u: np.ndarray) -> np.ndarray:
        """The nearest admissible control. Default: scale u into the ball |u| ≤ u_max.
        Models with other limits (a cart that only drives forward) override this."""
        u = np.asarray(u, dtype=float)
        if self.u_max is None:
            return u
        norm = float(np.linalg.norm(u))
        return u if norm <= self.u_max else u * (self.u_max / norm)

    @abstractmethod
    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        ...

    @abstractmethod
    def dfdx(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        ...

    @abstractmethod
    def dfdu(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        ...

    @abstractmethod
    def initial_state(self, pen_xy: np.ndarray) -> np.ndarray:
        """A state at rest with the pen at ``pen_xy``."""
        ...

    def linear_model(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(A, B) with f(x, u) = A x + B u when the model is linear and time-invariant,
        else None. Controllers may use it for a compiled fast path."""
        return None

    def pen(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x)
        return x[..., list(self.pen_index)]

    def pen_jacobian(self, x: np.ndarray) -> np.ndarray:
        J = np.zeros((2, self.n))
        J[0, self.pen_index[0]] = J[1, self.pen_index[1]] = 1.0
        return J

    def step(self, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """One step with u held constant: classic RK4 (models may override with an exact
        step). For a linear model RK4 is the map ``discrete_model(dt)`` returns."""
        k1 = self.f(x, u)
        k2 = self.f(x + 0.5 * dt * k1, u)
        k3 = self.f(x + 0.5 * dt * k2, u)
        k4 = self.f(x + dt * k3, u)
        return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    def discrete_model(self, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(Ad, Bd) with step(x, u, dt) = Ad x + Bd u for a linear model, else None: what the
        compiled controller paths predict with (RK4's map; exact for pure integrators)."""
        lin = self.linear_model()
        return None if lin is None else discretise(lin[0], lin[1], dt, order=4)

    def reflect(self, x: np.ndarray, size: tuple[float, float]) -> np.ndarray:
        """Mirror the pen back inside the canvas (never clamp: the cosine basis has zero
        normal gradient at the border, so a clamped pen sticks there)."""
        x = np.array(x, dtype=float)
        for axis in (0, 1):
            i = self.pen_index[axis]
            if not 0.0 <= x[i] <= size[axis]:  # outside (or NaN): the rare case
                x[i], flipped = mirror(float(x[i]), 0.0, float(size[axis]))
                if flipped and self.pen_velocity_index is not None:
                    j = self.pen_velocity_index[axis]
                    x[j] = -x[j]
        return x


# -- controllers ----------------------------------------------------------------------------
@dataclass
class Problem:
    """What a controller is asked: make the pen path ergodic w.r.t. φ over [0, duration]."""

    basis: Basis
    phik: np.ndarray
    duration: float
    dt: float
    x0: np.ndarray
    seed: int = 0
    # The density φ was made from (H × W, row 0 at the top, as Target.density), for planners
    # that work on the image itself rather than on φ_k; None when the caller has no image.
    target: np.ndarray | None = None
    # The pen as the ink model sees it (ergoframe.ink.Pen: width, lift length); None: a point
    # pen whose time average is the drawing (the paper's setting, `ergoframe reproduce`).
    ink: Any = None
    # Feedback: observe(plan, upto) carries out plan samples up to ``upto`` and returns the
    # darkness seen on the canvas (Observer.observe); None: open loop. Controllers that
    # replan (Controller.replans) call it every replan period with the plan so far.
    observe: Callable[["Plan", int], np.ndarray] | None = None

    @property
    def size(self) -> tuple[float, float]:
        return self.basis.size

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.steps + 1) * self.dt


@dataclass
class Plan:
    """A planned motion sampled at t = 0, dt, …, duration (N + 1 samples).

    ``u[i]`` is the control held on [t_i, t_i+1); the last row repeats the one before.
    ``pen_down`` (optional, bool per sample) marks strokes for planners that lift the pen.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    pen: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)
    pen_down: np.ndarray | None = None

    def check_finite(self) -> None:
        for name in ("x", "u", "pen"):
            a = getattr(self, name)
            bad = ~np.isfinite(a).all(axis=tuple(range(1, a.ndim)))
            if bad.any():
                i = int(np.argmax(bad))
                raise PlanningError(f"the plan has a non-finite {name} at step {i} (t = {self.t[i]:.3f} s)")


class Controller(Plugin):
    """Plans controls that drive the ergodic metric down.

    Every subclass implements ``plan`` and, if it cannot handle every dynamics model,
    ``unsupported_reason``. ``saturates`` says whether it keeps |u| ≤ dynamics.u_max.
    """

    saturates: ClassVar[bool] = False
    # Whether plan() uses Problem.ink (pen lifts from the ink laid) and Problem.observe.
    replans: ClassVar[bool] = False

    @classmethod
    def unsupported_reason(cls, dynamics: Dynamics) -> str | None:
        """None if the controller can plan for this dynamics model, else why not."""
        return None

    def time_needed(self, problem: Problem, dynamics: Dynamics) -> float | None:
        """Seconds of drawing this controller needs to lay all of the target's tones, for a
        profile whose duration follows the target (``draw.max_duration``); None (the default):
        it does not say, and the duration stays the profile's. ``problem`` is as ``plan`` gets
        it, at the profile's duration."""
        return None

    @abstractmethod
    def plan(self, problem: Problem, dynamics: Dynamics,
             progress: Callable[[float], None] | None = None) -> Plan:
        """Plan over the whole duration; ``progress(fraction)`` may be called as it goes."""
        ...


# -- backends -------------------------------------------------------------------------------
@dataclass
class Job:
    """Everything a backend may need to know about the run it executes."""

    profile: Any  # ergoframe.profile.Profile
    target: Any  # ergoframe.target.Target
    problem: Problem
    controller: str
    dynamics: Dynamics
    seed: int = 0
    # The observer the backend made for ``--feedback camera`` (Backend.observer), so execute
    # can finish the drawing on the same simulation the camera watched; None otherwise.
    observer: Any = None

    @property
    def size(self) -> tuple[float, float]:
        return self.problem.size

    @property
    def pen_width(self) -> float:
        return float(self.profile.pen.width)


@dataclass
class Execution:
    """What a backend did with a plan: the pen path it produced and what it reports.

    ``t`` and ``xy`` (canvas metres) become trajectory.csv's first columns, ``columns`` the
    extra ones; ``summary`` is merged into summary.json. Extra files go to the run directory
    the backend was given. ``seconds``: the time the machine takes to draw it, start to finish
    (pen moves, travel, approach), when the backend knows it (a plotter's estimate, a stream's
    length); None: the span of ``t``. It is the scorecard's ``robot_seconds``.
    """

    t: np.ndarray
    xy: np.ndarray
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    pen_down: np.ndarray | None = None
    seconds: float | None = None


class Observer(ABC):
    """Sees the drawing made so far. ``observe(plan, upto)`` carries out plan samples up to
    index ``upto`` (it continues from where the previous call stopped: nothing already done is
    done again) and returns the darkness of the ink seen on the canvas so far: a float array
    H × W in [0, 1] (0 paper, 1 black), row 0 at the top of the canvas, covering exactly the
    canvas rectangle (any resolution; the caller resizes)."""

    @abstractmethod
    def observe(self, plan: Plan, upto: int) -> np.ndarray:
        ...


class Backend(Plugin):
    """Turns a plan into motion of one embodiment and writes what it produces."""

    def observer(self, job: Job, run_dir: Any) -> Observer | None:
        """A camera on this embodiment, for ``--feedback camera``; None: it has none."""
        return None

    @abstractmethod
    def execute(self, plan: Plan, job: Job, run_dir: Any) -> Execution:
        """Carry out ``plan``; extra files go to ``run_dir`` (an ergoframe.run.RunDir)."""
        ...

    def estimate_seconds(self, strokes: list[np.ndarray], size: tuple[float, float]) -> float | None:
        """The time this machine would take to draw ``strokes`` (pen-down polylines on a canvas
        of ``size``, metres), pen moves and travel included — the scorecard's time on the robot
        for a drawing it did not make (``ergoframe score --robot``). None: it cannot say."""
        return None


# -- transports -----------------------------------------------------------------------------
class Transport(Plugin):
    """Delivers a robot backend's joint commands (a file, a UDP socket, ROS).

    The backend calls ``open(names, rate, run_dir)`` once, ``prepare(start)`` before the first
    command, ``send(message)`` once per control tick (asking ``fault()`` before each) and
    ``close()`` at the end, also after a stop. A message is a dict: ``seq``, ``time``
    (s from the start of the stream), ``mode`` ("position"), ``names``, ``positions`` (rad)
    and, where the wire carries them, ``velocities``, ``accelerations`` and ``phase``. Raise
    :class:`~ergoframe.errors.TransportError` when the wire fails.

    Every subclass sets ``name`` and implements ``send``. ``realtime`` (a class default a
    subclass's Params may override with a ``realtime`` field) says whether the backend paces
    the stream at the control rate: a robot needs it, a log file does not.
    """

    realtime: ClassVar[bool] = True

    @property
    def paced(self) -> bool:
        return bool(getattr(self.params, "realtime", self.realtime))

    def open(self, names: list[str], rate: float, run_dir: Any = None) -> None:
        self.names, self.rate = list(names), float(rate)

    def prepare(self, start: list[float]) -> list[float] | None:
        """Get the receiver ready before the first command; ``start``: the positions the stream
        starts from. A robot is checked here (enabled, its state, where its joints are): raise
        TransportError to refuse. Returns the positions the joints are at when the stream
        must first move from there to ``start`` (the backend adds that move within its
        limits); None (the default): the stream starts at ``start``."""
        return None

    def fault(self) -> str | None:
        """Why the stream must stop, when the transport learns it between commands (its
        middleware went away, the robot switched itself off). The backend asks before every
        command and then stops as for a signal, still sending. None (the default): carry on."""
        return None

    @abstractmethod
    def send(self, message: dict[str, Any]) -> None:
        ...

    def close(self) -> None:
        pass

    def summary(self) -> dict[str, Any]:
        """What summary.json records about the transport."""
        return {"name": self.name, **self.get_params()}


# The base class each plugin kind must subclass (checked by the registry at import).
KIND_BASES: dict[str, type[Plugin]] = {
    "controller": Controller, "dynamics": Dynamics, "backend": Backend, "transport": Transport,
}
