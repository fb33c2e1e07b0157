"""Ergodic iterative Sequential Action Control (E-iSAC).

Ansari & Murphey's SAC in the ergodic form of Mavrommati et al. (IEEE T-RO 2018), as used
by Prabhakar et al. (WAFR 2016); docs/design.md, E-iSAC. Every sampling period t_s:

1. predict x over the horizon [t_i, t_i + T] under the nominal schedule (what is left of
   the previous one, zero after it);
2. c_k = (memory of the whole drawing so far + prediction) / samples;
3. adjoint backwards with ∂l/∂x = (2Q/n) Σ Λ_k (c_k − φ_k) ∇F_k(p) mapped through the pen
   Jacobian, plus a border barrier gradient;
4. optimal action curve u*(t) = (hᵀρρᵀh + R)⁻¹ (hᵀρρᵀh u_nom + hᵀρ α_d), α_d = γ J;
5. application time τ = argmin dJ/dλ, duration λ by backtracking until the predicted cost
   drops, u* saturated to |u| ≤ dynamics.u_max, inserted into the schedule; repeat a few
   times per period ("iterative"), then execute the first t_s of the schedule.

One receding-horizon loop (``_eisac_loop.run_periods``) serves every model: linear models
(``Dynamics.linear_model()``) run it compiled; any other model that provides f, ∂f/∂x and
∂f/∂u runs it as Python, around the same compiled cost kernels.
The pen is reflected at the canvas border (never clamped) and a light barrier keeps it off.

Where this departs from the textbook form, and why (measured on the canvas profile):
- the adjoint is the exact discrete one, reflections included: without the mirror the
  pen was pushed into the border past a bounce and slid along it;
- R is relative to the strongest sensitivity of the horizon, because |hᵀρ| shrinks as the
  memory grows and a fixed R ended up suppressing every action late in a drawing;
- an optional soft speed limit (speed_margin × pen_speed): a pen driven through its
  acceleration otherwise rushed to ~30 m/s (the ergodic cost rewards it) and blackened the page;
- ``for_dynamics`` overrides: the spring-driven pen wants coarser, longer actions.

Why the default horizon is short (0.02 s), measured on the canvas profile (letter N, K = 50,
30 s, dt 0.002): ε grows with the horizon, 0.0015 / 0.0043 / 0.021 / 0.12 at T = 0.02 / 0.05
/ 0.1 / 0.2 s (double integrator), 0.0013 → 0.003 (single). Not a gradient bug (the adjoint
matches finite differences) but the open-loop nominal: past the scheduled actions a
double-integrator pen is predicted to coast straight (reflected) for the rest of the horizon,
and since an acceleration now moves the predicted pen in proportion to the lag, the far end
of that ray dominates hᵀρ; the pen shoots straight lines across the sheet. The cost is also
nearly linear in the few predicted samples (memory ≫ horizon), so a long horizon mostly
rewards reaching and lingering in the deepest valley of the memory field. ``nominal:
descent`` (CFEC's law as a feedback nominal: the horizon predicts what the pen would really
do) halves the damage (T = 0.1 s: 0.0049, 0.2 s: 0.015) but does not reverse it.
"""
from __future__ import annotations

from typing import Any, ClassVar, Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ergoframe.errors import PlanningError, ProfileError, deprecated
from ergoframe.interfaces import Controller, Dynamics, Plan
from ergoframe.kernels import BasisArrays, Border, as_plain

from . import _eisac_kernels as kern
from ._eisac_loop import Carry, PythonModel, Search, run_periods

CHUNKS = 50  # progress granularity
# Defaults for a pen three or more integrations away from the control (a pen on a spring):
# its response lags, so the prediction must look further with coarser, longer actions and a
# firmer speed limit. Measured on the canvas portrait: ε(60 s) 0.015 with these, 1.9 (no
# better than uniform ink) with the direct-drive defaults.
SPEED_DIAGONALS = 3.3  # default speed limit, canvas diagonals per second
SLUGGISH = {"prediction_step": 0.01, "sampling_period": 0.02, "horizon": 0.1,
            "action_duration": 0.05, "speed_weight": 1.0}


class EISAC(Controller):
    """Receding-horizon ergodic control for any control-affine dynamics model."""

    name = "eisac"
    saturates = True
    # speed_limit is not a rename: it stays a (deprecated) field, an absolute limit
    renamed_params: ClassVar[dict[str, str]] = {"Q": "metric_weight", "R": "control_weight"}

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        sampling_period: float = Field(
            0.004, gt=0, description="t_s: how often a new action is planned, s (rounded to a "
            "whole number of dt, at least one)")
        horizon: float = Field(
            0.02, gt=0, description="T: prediction horizon, s (at least one sampling period)")
        metric_weight: float = Field(1000.0, gt=0, description="Q: weight on the ergodic metric ε in the cost")
        control_weight: float = Field(
            1.0, ge=0, description="R: control weight of the action curve, relative: R = r·max_t |hᵀρ|²·I "
            "over the horizon, so one value suits any Q, canvas and time (0: SAC's minimum-norm action)")
        gamma: float = Field(-100.0, lt=0, description="γ < 0: desired sensitivity α_d = γ J, "
                             "the cost-change rate the action asks for, 1/s")
        actions: int = Field(4, ge=1, le=20, description="actions searched per sampling period "
                             "(the 'iterative' in iSAC)")
        search_window: float = Field(
            1.0, gt=0, le=1, description="application time τ is searched over this fraction "
            "of the horizon, from its start")
        action_duration: float = Field(
            0.01, gt=0, description="initial action duration λ of the backtracking search, s")
        backtrack: float = Field(0.5, gt=0, lt=1, description="factor ω shrinking λ when the "
                                 "predicted cost does not drop")
        max_backtracks: int = Field(4, ge=0, le=30, description="shrinks of λ before giving up "
                                    "on an action")
        barrier_weight: float = Field(
            0.1, ge=0, description="weight of the border barrier, relative to ε (0: none; the "
            "pen is then kept inside by reflection alone)")
        barrier_margin: float = Field(
            0.01, gt=0, lt=0.5, description="width of the barrier zone along each border, "
            "fraction of the canvas side")
        pen_speed: float | None = Field(
            None, gt=0, description="the speed the pen draws at, m/s (a profile's pen.speed); sets the "
            "soft speed limit speed_margin × pen_speed. None: the limit is 3.3 canvas diagonals per "
            "second (0.9 m/s on an 18 × 20 cm sheet)")
        speed_margin: float = Field(
            1.2, gt=0, description="the soft limit on the pen speed, for models whose state holds the "
            "pen velocity (a pen driven by acceleration has no other speed bound), as a multiple of "
            "pen_speed")
        speed_limit: float | None = Field(
            None, gt=0, description="deprecated: the soft speed limit in m/s, used as given instead of "
            "speed_margin × pen_speed (use speed_margin)")
        speed_weight: float = Field(0.1, ge=0, description="weight of the speed limit, "
                                    "relative to ε (0: no speed limit)")
        prediction_step: float | None = Field(
            None, gt=0, description="time step of the prediction, s (rounded to a whole number "
            "of dt; None: dt). A coarser step makes long horizons affordable; each predicted "
            "control is then held for that many executed steps")
        nominal: Literal["previous", "zero", "descent"] = Field(
            "previous", description="nominal control of each horizon: what is left of the "
            "previous schedule (default_control after it), default_control throughout, or "
            "'descent': CFEC's feedback law on the memory field, at the speed limit (single "
            "and double integrator pens only)")
        default_control: Optional[list[float]] = Field(
            None, description="the nominal control where no action is scheduled (None: zero). "
            "A cart that steers only while rolling needs one, e.g. [0.15, 0] for (v, ω): at rest "
            "its heading has no effect on the prediction, so no action would ever turn it. "
            "Setting it uses the Python path")
        for_dynamics: dict[str, dict[str, Any]] = Field(
            default_factory=dict, description="overrides of these fields per dynamics model "
            "name, e.g. {unicycle: {horizon: 0.1}}. Without one, a linear model whose pen is "
            "three or more integrations from the control gets the lagging-pen defaults "
            "(prediction_step 0.01, sampling_period 0.02, horizon 0.1, action_duration "
            "0.05, speed_weight 1) for every field not set explicitly")

        @field_validator("speed_limit")
        @classmethod
        def _speed_limit_is_deprecated(cls, v):
            if v is not None:
                deprecated(f"eisac: 'speed_limit' ({v:g} m/s) is deprecated: use 'speed_margin', the soft "
                           "limit as a multiple of pen_speed (the profile's pen.speed)")
            return v

        @model_validator(mode="after")
        def _check_overrides(self):
            base = self.model_dump(exclude={"for_dynamics"})
            for name, over in self.for_dynamics.items():
                if "for_dynamics" in over:
                    raise ValueError(f"for_dynamics.{name} cannot nest for_dynamics")
                try:
                    type(self)(**{**base, **over})
                except ValidationError as exc:
                    err = exc.errors()[0]
                    field = ".".join(str(x) for x in err.get("loc", ()))
                    msg = "is not a known field" if err.get("type") == "extra_forbidden" \
                        else err.get("msg", "invalid")
                    raise ValueError(f"for_dynamics.{name}.{field} {msg}; "
                                     f"got {err.get('input')!r}") from None
            return self

    def settings_for(self, dynamics: Dynamics):
        """The parameters in force for this dynamics model: the lagging-pen defaults where
        they apply and were not set, then the model's ``for_dynamics`` overrides."""
        p = self.params
        merged = p.model_dump(exclude={"for_dynamics"})
        degree = self.relative_degree(dynamics)
        if degree is not None and degree >= 3:
            merged.update({k: v for k, v in SLUGGISH.items() if k not in p.model_fields_set})
        merged.update(p.for_dynamics.get(dynamics.name, {}))
        return self.Params(**merged)

    @staticmethod
    def soft_speed_limit(p, size) -> float:
        """The soft speed limit in force, m/s: speed_margin × pen_speed, or the deprecated
        absolute speed_limit, or without either 3.3 canvas diagonals per second."""
        if p.speed_limit is not None:
            return p.speed_limit
        if p.pen_speed is not None:
            # The product as the profile's decimals mean it: 1.2 × 0.75 is 0.9, not
            # 0.8999999999999999 (a receding-horizon plan is chaotic and amplifies one ulp).
            return float(f"{p.speed_margin * p.pen_speed:.12g}")
        return SPEED_DIAGONALS * float(np.hypot(*size))

    @staticmethod
    def relative_degree(dynamics: Dynamics) -> int | None:
        """How many integrations separate the control from the pen (linear models; else None)."""
        lin = dynamics.linear_model()
        if lin is None:
            return None
        A, B = (np.asarray(a, dtype=float) for a in lin)
        C = dynamics.pen_jacobian(np.zeros(dynamics.n))
        M = B
        for k in range(1, dynamics.n + 1):
            if np.abs(C @ M).max() > 1e-12:
                return k
            M = A @ M
        return None

    @staticmethod
    def reflection_jacobian_diagonal(dyn: Dynamics, raw: np.ndarray, size) -> np.ndarray:
        """diag ∂reflect/∂x at a state that left the canvas (±1 for a mirror). The model's
        reflect() may mirror more than the pen and its velocity (a cart's heading turns too);
        the adjoint must carry what it does. Differences step outward along the pen axes, so
        a pen just past the border stays on the reflected side; central elsewhere."""
        out = np.ones(len(raw))
        outward = {}
        for axis, i in enumerate(dyn.pen_index):
            if raw[i] < 0.0:
                outward[i] = -1.0
            elif raw[i] > size[axis]:
                outward[i] = 1.0
        base = dyn.reflect(raw, size)
        for k in range(len(raw)):
            e = 1e-7 * max(1.0, abs(raw[k]))
            up = raw.copy()
            if k in outward:
                up[k] += outward[k] * e
                d = (dyn.reflect(up, size)[k] - base[k]) / (outward[k] * e)
            else:
                down = raw.copy()
                up[k] += e
                down[k] -= e
                d = (dyn.reflect(up, size)[k] - dyn.reflect(down, size)[k]) / (2 * e)
            out[k] = round(d, 6)  # a mirror's ±1 exactly, as the compiled path has
        return out

    # -- planning -------------------------------------------------------------------------
    @staticmethod
    def _sizes(p, problem):
        """(w, S, H, W, L): executed steps per prediction step; then in prediction steps the
        sampling period, horizon, search window and initial action duration."""
        w = 1 if p.prediction_step is None else max(1, int(round(p.prediction_step / problem.dt)))
        dp = w * problem.dt
        S = max(1, int(round(p.sampling_period / dp)))
        H = max(S, int(round(p.horizon / dp)))
        W = max(1, int(round(p.search_window * H)))
        L = max(1, int(round(p.action_duration / dp)))
        return w, S, H, W, L

    @staticmethod
    def _fast_path(dynamics: Dynamics, p=None):
        """(Ad, Bd) of ``dynamics.step`` over dt for linear models whose pen map, reflection
        and saturation are the interface defaults (the compiled model re-implements those),
        else None."""
        if p is not None and p.default_control is not None:
            return None
        lin = dynamics.linear_model()
        cls = type(dynamics)
        defaults = ("pen", "reflect", "pen_jacobian", "saturate")
        if lin is None or any(getattr(cls, a) is not getattr(Dynamics, a) for a in defaults):
            return None
        return lin

    def plan(self, problem, dynamics, progress=None):
        p = self.settings_for(dynamics)
        basis = problem.basis
        dt = problem.dt
        N = problem.steps
        n, m = dynamics.n, dynamics.m
        w, S_steps, H, W, L = self._sizes(p, problem)
        Lx, Ly = basis.size
        x0 = np.asarray(problem.x0, dtype=float).reshape(-1)
        if x0.shape != (n,):
            raise PlanningError(f"eisac: the initial state has {x0.size} entries; dynamics "
                                f"'{dynamics.name}' has {n}")
        if not np.isfinite(x0).all():
            raise PlanningError("eisac: the state is non-finite at step 0 (t = 0.000 s)")
        u_max = dynamics.u_max
        u_lim = float(u_max) if u_max is not None else -1.0
        ip = np.array(dynamics.pen_index, dtype=np.int64)
        iv = np.array(dynamics.pen_velocity_index if dynamics.pen_velocity_index is not None
                      else (-1, -1), dtype=np.int64)

        xs = np.empty((N + 1, n))
        us = np.zeros((N + 1, m))
        xs[0] = x0
        phik = np.ascontiguousarray(problem.phik, dtype=float)
        S_past = basis.F(dynamics.pen(x0)[None])[0].copy()
        # The seed picks the initial nominal: a gentle push (a tenth of the limit) in a random
        # direction; the first actions take over from it within a horizon.
        rng = np.random.default_rng(problem.seed)
        kick = rng.normal(size=m)
        kick *= 0.1 * (u_lim if u_lim > 0 else 1.0) / max(np.linalg.norm(kick), 1e-12)
        kick = np.asarray(dynamics.saturate(kick), dtype=float)
        if p.default_control is not None:
            if len(p.default_control) != m:
                raise ProfileError(f"eisac: 'default_control' needs {m} values ({', '.join(dynamics.input_names)}) "
                                   f"for {dynamics.name}; got {len(p.default_control)}")
            fill = np.asarray(dynamics.saturate(np.asarray(p.default_control, float)), dtype=float)
            kick = np.asarray(dynamics.saturate(fill + kick), dtype=float)
        else:
            fill = np.zeros(m)
        vref = self.soft_speed_limit(p, basis.size)
        arrays = BasisArrays.of(basis)
        cost = as_plain(kern.Cost(arrays, phik, p.metric_weight,
                                  Border(Lx, Ly, p.barrier_margin * Lx, p.barrier_margin * Ly),
                                  p.barrier_weight, iv, vref, p.speed_weight))
        feedback = p.nominal == "descent"
        search = Search(N, w, S_steps, H, W, p.actions, L, p.backtrack, p.max_backtracks, p.nominal == "zero",
                        feedback, p.control_weight, p.gamma, u_lim, fill)
        stats = np.zeros(4)
        mask = np.ones(H, dtype=np.int64)  # the seeded kick is the first horizon's nominal
        carry = Carry(x0.copy(), S_past, np.tile(kick, (H, 1)), mask, stats, xs, us)

        lin = self._fast_path(dynamics, p)
        if feedback and (lin is None or self.relative_degree(dynamics) not in (1, 2) or u_lim <= 0 or m != 2):
            raise ProfileError(f"eisac: nominal 'descent' needs a pen driven directly through "
                               f"its velocity or acceleration by a bounded 2-D control (e.g. "
                               f"single_integrator, double_integrator); '{dynamics.name}' is not; "
                               f"use nominal 'previous' or 'zero'")
        if lin is not None:
            Ad, Bd = dynamics.discrete_model(dt)
            Adp, Bdp = np.eye(n), np.zeros_like(Bd)
            for _ in range(w):  # w executed steps with the control held
                Adp, Bdp = Ad @ Adp, Ad @ Bdp + Bd
            model = kern.LinearModel.build(Ad, Bd, Adp, Bdp, dt * w, ip, iv, (Lx, Ly), u_lim, feedback, vref,
                                           arrays, phik)
            run = run_periods
            path = "compiled (linear model)"
        else:
            model = PythonModel(dynamics, basis, basis.size, dt, w, H, u_lim, self.input_scale(dynamics),
                                self.reflection_jacobian_diagonal, lambda step: self._nonfinite(step, dt, N))
            run = run_periods.py_func
            path = "python (nonlinear model)"
        periods = np.arange(0, N, S_steps * w)
        bounds = periods[np.linspace(0, len(periods), CHUNKS + 1).astype(int)[:-1]]
        bounds = np.unique(np.append(bounds, N))
        for i0, i1 in zip(bounds[:-1], bounds[1:]):
            status, step = run(model, cost, search, carry, int(i0), int(i1))
            if status == kern.COST_NONFINITE:
                self._nonfinite(step, dt, N, "the predicted cost")
            if status != kern.OK:
                self._nonfinite(step, dt, N)
            if progress is not None:
                progress(float(i1) / N)
        us[N] = us[N - 1] if N > 0 else us[N]
        pen = np.ascontiguousarray(dynamics.pen(xs), dtype=float)
        info = {
            "path": path,
            "prediction_step_s": w * dt,
            "sampling_steps": S_steps * w,
            "horizon_steps": H * w,
            "actions_applied_per_search": float(stats[1] / max(stats[0], 1)),
            "saturated_fraction": float(stats[2] / max(stats[3], 1)),
        }
        return Plan(t=problem.times, x=xs, u=us, pen=pen, info=info)

    @staticmethod
    def _nonfinite(step, dt, N, what="the state"):
        step = int(min(step, N))
        hint = ("the dynamics model and its limits" if what == "the state"
                else "the target φ_k and the weights")
        raise PlanningError(f"eisac: {what} became non-finite at step {step} "
                            f"(t = {step * dt:.3f} s); check {hint}")

    # -- any dynamics model ---------------------------------------------------------------
    @staticmethod
    def input_scale(dyn: Dynamics) -> np.ndarray:
        """Per input, the largest magnitude ``saturate`` admits along its axis (1 if unbounded).

        SAC's action u* lies along hᵀρ; when the inputs have different units (m/s and rad/s
        for a cart) one component dwarfs the other and saturating it throws the descent away:
        the cart drove straight or stopped. Scaling by the limits makes the components
        comparable; for a ball |u| ≤ u_max every scale is u_max and nothing changes.
        """
        m = dyn.m
        D = np.ones(m)
        big = 1e9
        for i in range(m):
            e = np.zeros(m)
            e[i] = big
            hi = abs(float(np.asarray(dyn.saturate(e))[i]))
            lo = abs(float(np.asarray(dyn.saturate(-e))[i]))
            span = max(hi, lo)
            D[i] = span if np.isfinite(span) and span < big else 1.0
        return D
