"""The three plugin interfaces: a dynamics model, a controller and a backend.

Units: metres, seconds, radians. The canvas frame has its origin at the bottom-left of the
drawing area, x right, y up. A plugin's tunable parameters are a pydantic model ``Params``
(defaults and bounds in one place); the constructor only validates and stores them, as in
scikit-learn, so a YAML profile maps onto ``Plugin(**params)``.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from .basis import Basis
from .errors import PlanningError, ProfileError
from .kernels import mirror
from .linalg import discretise
from .registry import PLUGIN_API_VERSION

__all__ = ["NoParams", "Plugin", "Dynamics", "Problem", "Plan", "Controller", "Execution", "Job", "Backend"]


class NoParams(BaseModel):
    model_config = ConfigDict(extra="forbid")


def describe_validation(exc: ValidationError, where: str) -> str:
    """One line from a pydantic error: where, the field path, what is wrong, what was given."""
    err = exc.errors()[0]
    path = ".".join(str(p) for p in err.get("loc", ()))
    got = err.get("input")
    msg = err.get("msg", "invalid")
    if err.get("type") == "extra_forbidden":
        msg = "is not a known field"
    more = f" (+{len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
    field_ = f"{where}.{path}" if where and path else (where or path)
    return f"'{field_}' {msg}; got {got!r}{more}"


class Plugin(ABC):
    """What every plugin has.

    Every subclass sets ``name`` (its registry name) and, if it takes parameters, ``Params``.
    ``api_version`` is inherited; a plugin built for another API version is listed as broken.
    """

    api_version: ClassVar[int] = PLUGIN_API_VERSION
    name: ClassVar[str] = ""
    Params: ClassVar[type[BaseModel]] = NoParams

    def __init__(self, _where: str = "", **params: Any):
        try:
            self.params = self.Params(**params)
        except ValidationError as exc:
            raise ProfileError(f"{self.name}: {describe_validation(exc, _where)}") from None

    def get_params(self) -> dict[str, Any]:
        return self.params.model_dump()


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

    @classmethod
    def unsupported_reason(cls, dynamics: Dynamics) -> str | None:
        """None if the controller can plan for this dynamics model, else why not."""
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
    the backend was given.
    """

    t: np.ndarray
    xy: np.ndarray
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    pen_down: np.ndarray | None = None


class Backend(Plugin):
    """Turns a plan into motion of one embodiment and writes what it produces."""

    @abstractmethod
    def execute(self, plan: Plan, job: Job, run_dir: Any) -> Execution:
        """Carry out ``plan``; extra files go to ``run_dir`` (an ergoframe.rundir.RunDir)."""
        ...
