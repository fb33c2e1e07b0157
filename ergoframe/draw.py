"""The drawing pipeline: profile → target → plan → backend → run directory.

The front end (CLI) calls :func:`draw`; nothing here knows a concrete plugin.
"""
from __future__ import annotations

import re
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import registry
from .basis import Basis
from .errors import ErgoframeError, IncompatibleError, PlanningError, UsageError, param
from .ink import ComputedObserver, Pen, lift_along, with_ink_metric
from .interfaces import Backend, Job, Plan, Problem
from .profile import Profile, build, load_profile
from .run import MAX_STEPS, Run, RunDir, Settings, Summary, likeness, uniform_path, write_contract
from .target import Target, load_image, load_sample, render_text

# likeness, uniform_path and MAX_STEPS live in ergoframe.run; they stay importable from here.
__all__ = ["draw", "Result", "fitted_settings", "likeness", "uniform_path", "MAX_STEPS", "write_contract"]


@dataclass
class Result:
    """Where a run went: ``out``; ``summary``, summary.json as written (a dict); ``run``, the
    same read through the model."""

    out: Path
    summary: dict[str, Any]
    record: Summary

    @property
    def run(self) -> Run:
        return Run(path=self.out, summary=self.record)


def _choose_source(profile: Profile, image, text, sample) -> tuple[np.ndarray, str]:
    given = [param(n) for n, v in (("image", image), ("text", text), ("sample", sample)) if v is not None]
    if len(given) > 1:
        raise UsageError(f"choose one source, not {' and '.join(given)}")
    aspect = profile.canvas.width / profile.canvas.height
    if image is not None:
        return load_image(image), str(image)
    if text is not None:
        return render_text(text, aspect=aspect), f"text:{text}"
    name = sample if sample is not None else profile.draw.sample
    return load_sample(name), f"sample:{name}"


def _target(profile: Profile, s: Settings, image, text, sample, contrast) -> tuple[np.ndarray, str, Target]:
    """The grey image the user gave, its name, and the target made from it on this canvas."""
    grey, source = _choose_source(profile, image, text, sample)
    return grey, source, Target.from_grey(grey, profile.size, source, contrast or profile.draw.contrast,
                                          fit=s.fit, detail=s.detail)


def compatible_controllers(dynamics) -> list[str]:
    ok = []
    for name, spec in registry.specs("controller").items():
        try:
            cls = spec.load()
        except Exception:
            continue
        if cls.unsupported_reason(dynamics) is None:
            ok.append(name)
    return ok


def _fit_dynamics(profile: Profile, s: Settings) -> Settings:
    """The profile's default dynamics model, or, when the chosen controller cannot drive it, the
    first other model the profile configures (a section, possibly empty) that it can: a stroke
    planner on a robot whose default is a pen with inertia. Unchanged when none fits: _draw then says why."""
    try:
        cls = registry.load("controller", s.controller)
        if cls.unsupported_reason(build("dynamics", s.dynamics, profile)) is None:
            return s
        for name in profile.dynamics:  # only models the profile says its robot can be planned with
            if name != s.dynamics and name in registry.names("dynamics") \
                    and cls.unsupported_reason(build("dynamics", name, profile)) is None:
                return s.model_copy(update={"dynamics": name})
    except ErgoframeError:
        pass  # an unknown or broken plugin is reported by _draw, in its words
    return s


def _load(spec):
    try:
        return spec.load()
    except Exception:
        return None


def run_controller(ctl, problem: Problem, dyn, progress=None) -> tuple[Plan, float]:
    """Plan, timed, and check what came back: a Plan of the right shapes, finite throughout."""
    t0 = time.perf_counter()
    plan = ctl.plan(problem, dyn, progress=progress)
    seconds = time.perf_counter() - t0
    who = f"controller '{ctl.name}'"
    if not isinstance(plan, Plan):
        raise PlanningError(f"{who} returned {type(plan).__name__}, not a Plan")
    n = problem.steps + 1
    for name, shape in (("t", (n,)), ("x", (n, dyn.n)), ("u", (n, dyn.m)), ("pen", (n, 2))):
        got = np.shape(getattr(plan, name))
        if got != shape:
            raise PlanningError(f"{who} returned {name} of shape {got}, expected {shape}")
    plan.check_finite()
    return plan, seconds


def draw(robot: str | Path = "canvas", *, image=None, text=None, sample=None, controller=None,
         dynamics=None, duration=None, coefficients=None, dt=None, contrast=None, seed=None,
         fit=None, feedback=None, ink=None, detail=None, backend_params: dict | None = None,
         out: str | Path | None = None, overwrite: bool = False, progress: Callable[[float], None] | None = None, pens=None,
         separation: str = "gcr") -> Result:
    """Plan an ergodic drawing and execute it on a robot; returns where the run went.

    ``fit``: how the image fits the canvas, ``contain``, ``cover`` or ``crop:x0,y0,x1,y1``
    (ergoframe.target.parse_fit; default the profile's ``draw.fit``).
    ``detail``: sharpen the image after the contrast step by this amount (ergoframe.target.sharpen;
    default the profile's ``draw.detail``).
    ``ink``: plan the ink (pen footprint, tone, lifts; default the profile's ``draw.ink``);
    ``feedback``: ``none``, ``computed`` or ``camera``, what a controller that replans
    replans from (default the profile's ``draw.feedback``; a controller that does not replan
    runs open loop, and asking it for feedback is an error).
    ``out`` is the run directory (default: a new one under ``ergoframe-runs/``); an earlier
    run there is replaced only with ``overwrite``, and a directory holding anything else never.
    ``pens`` (``cmyk``, ``profile``, ``black,red``, …): draw a colour picture with several pens,
    split by ``separation`` (ergoframe.pens).
    """
    if out is not None:
        RunDir.check(out, overwrite)  # before planning, not after it
    profile = load_profile(robot)
    if backend_params:  # checked now, before anything is planned
        profile.plugin_params("backend", profile.backend.name, backend_params,
                              overrides_source=param("backend_params"))
    s = Settings.resolve(profile.draw, duration=duration, dt=dt, coefficients=coefficients,
                         controller=controller, dynamics=dynamics, seed=seed, fit=fit,
                         feedback=feedback, ink=ink, detail=detail)
    if dynamics is None:
        s = _fit_dynamics(profile, s)
    if pens is not None:  # one plan per pen on this canvas, then the same backend and contract
        from .pens import draw_pens

        return draw_pens(profile, s, pens=pens, separation=separation, image=image, text=text, sample=sample,
                         contrast=contrast, backend_params=backend_params, out=out, overwrite=overwrite,
                         progress=progress, feedback_asked=feedback is not None)
    if duration is None:  # the profile's duration, which may follow the target (draw.max_duration)
        s = s.replace(duration_range=profile.draw.duration_range)
    grey, source, target = _target(profile, s, image, text, sample, contrast)

    return _draw(profile, s, source, target, backend_params, out, overwrite, progress, original=grey,
                 feedback_asked=feedback is not None)


def fitted_settings(robot: str | Path, *, image=None, text=None, sample=None, contrast=None,
                    coefficients=None, seed=None) -> Settings:
    """The settings ``draw(robot, image=…)`` plans with by the profile's defaults, its duration
    fitted to the image (``draw.max_duration``): the time ``compare`` gives every planner."""
    profile = load_profile(robot)
    s = Settings.resolve(profile.draw, duration=None, dt=None, coefficients=coefficients, controller=None,
                         dynamics=None, seed=seed, fit=None, feedback=None, ink=None, detail=None)
    s = _fit_dynamics(profile, s).replace(duration_range=profile.draw.duration_range)
    if s.duration_range is None:
        return s
    target = _target(profile, s, image, text, sample, contrast)[2]
    dyn = build("dynamics", s.dynamics, profile)
    ctl = build("controller", s.controller, profile)
    problem = _problem(profile, s, target, dyn, registry.load("controller", s.controller),
                       Pen.of(profile) if s.ink else None)
    return fit_duration(s, ctl, problem, dyn)[0]


def fit_duration(s: Settings, ctl, problem: Problem, dyn) -> tuple[Settings, Problem]:
    """With ``s.duration_range`` (a profile's duration and max_duration): the profile's duration
    if the controller says the target's tones fit in it (Controller.time_needed), else
    max_duration; unchanged without a range. All of the longer time, not just the need: a photo
    given barely its tones' time lays its broad tones unfaded but not yet its small dark features
    (docs/photos.md, section 8). A controller that does not say keeps the profile's duration, and
    the run records it as exact."""
    if s.duration_range is None:
        return s, problem
    need = ctl.time_needed(problem, dyn)
    if need is None or not np.isfinite(need):
        return s.replace(duration_range=None), problem
    lo, hi = s.duration_range
    duration = lo if need <= lo else hi
    s = s.replace(duration=duration, duration_needed=float(need))
    return s, replace(problem, duration=duration)


def _problem(profile, s: Settings, target, dyn, ctl_cls, pen: Pen | None) -> Problem:
    """The problem the controller plans: the target's φ_k on the canvas at the settings' K, from
    the profile's start, with the pen as the ink model sees it (with_pen)."""
    basis = Basis(s.coefficients, profile.size)
    start = np.asarray(profile.draw.start, dtype=float) * np.asarray(profile.size)
    problem = Problem(basis=basis, phik=target.phi_k(basis), duration=s.duration, dt=s.dt,
                      x0=dyn.initial_state(start), seed=s.seed, target=target.density)
    return with_pen(problem, ctl_cls, pen)


def feedback_settings(s: Settings, ctl_cls, asked: bool) -> Settings:
    """``s`` with feedback "none" where the controller cannot replan from the ink (or the ink
    model is off): an error when the caller asked for feedback, the profile's default otherwise."""
    if s.feedback == "none" or (ctl_cls.replans and s.ink):
        return s
    if asked:
        why = "the ink model is off" if not s.ink else f"controller '{s.controller}' does not replan"
        ok = [n for n, sp in registry.specs("controller").items() if getattr(_load(sp), "replans", False)]
        raise UsageError(f"{param('feedback')} {s.feedback}: {why}; controllers that replan from the "
                         f"ink: {', '.join(ok) or '(none installed)'}")
    return s.model_copy(update={"feedback": "none"})


def with_pen(problem: Problem, ctl_cls, pen: Pen | None) -> Problem:
    """The problem as the controller plans it with the ink model on: every controller optimises
    the ink's metric (the pen's footprint); one that replans gets the pen itself (lifts, tone),
    its observer is set by the caller. Unchanged for ``pen`` None (the paper's point pen)."""
    if pen is None:
        return problem
    if not ctl_cls.replans:
        return with_ink_metric(problem, pen.width)
    problem.ink = pen
    return problem


def with_lifts(plan: Plan, problem: Problem, ctl_cls, pen: Pen | None) -> Plan:
    """The plan as it is drawn with the ink model on: a controller that leaves the pen to the
    core (it does not replan from the ink and returns no ``pen_down``: E-iSAC, PTO) gets CFEC's
    pen decision along its path (ergoframe.ink.lift_along). Unchanged for ``pen`` None."""
    if pen is None or ctl_cls.replans or plan.pen_down is not None or problem.target is None:
        return plan
    return lift_along(plan, problem.target, problem.basis.size, pen)


def _backends_with_camera() -> list[str]:
    """Installed backends that override Backend.observer (a broken plugin counts as none)."""
    return [name for name, spec in registry.specs("backend").items()
            if (cls := _load(spec)) is not None and getattr(cls, "observer", Backend.observer) is not Backend.observer]


def _draw(profile, s: Settings, source, target, backend_params, out, overwrite, progress,
          original=None, feedback_asked: bool = True) -> Result:
    dyn = build("dynamics", s.dynamics, profile)
    ctl_cls = registry.load("controller", s.controller)
    why = ctl_cls.unsupported_reason(dyn)
    if why is not None:
        ok = compatible_controllers(dyn)
        raise IncompatibleError(f"controller '{s.controller}' cannot drive dynamics '{s.dynamics}': {why}. "
                                f"Controllers that can: {', '.join(ok) or '(none installed)'}")
    ctl = build("controller", s.controller, profile)
    s = s.model_copy(update={"controller_params": ctl.get_params()})
    backend = build("backend", profile.backend.name, profile, backend_params,
                    overrides_source=param("backend_params"))

    s = feedback_settings(s, ctl_cls, feedback_asked)
    pen = Pen.of(profile) if s.ink else None
    problem = _problem(profile, s, target, dyn, ctl_cls, pen)
    s, problem = fit_duration(s, ctl, problem, dyn)
    job = Job(profile=profile, target=target, problem=problem, controller=s.controller,
              dynamics=dyn, seed=s.seed)

    unique = out is None  # a default name gets a -2, -3… suffix rather than meet another run
    if out is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        tag = re.sub(r"[^A-Za-z0-9._-]+", "_", source.split(":", 1)[-1])[:24] or "drawing"
        out = Path("ergoframe-runs") / f"{stamp}-{profile.name}-{Path(tag).stem}-{s.controller}"
    with RunDir(out, overwrite=overwrite, unique=unique) as run:
        if s.feedback == "computed":
            problem.observe = ComputedObserver(profile.size, pen.width).observe
        elif s.feedback == "camera":
            job.observer = backend.observer(job, run)
            if job.observer is None:
                have = _backends_with_camera()
                raise UsageError(f"{param('feedback')} camera: backend '{profile.backend.name}' has no camera; "
                                 f"backends that have one: {', '.join(have) or '(none installed)'}")
            problem.observe = job.observer.observe
        plan, plan_seconds = run_controller(ctl, problem, dyn, progress)
        t0 = time.perf_counter()
        plan = with_lifts(plan, problem, ctl_cls, pen)
        plan_seconds += time.perf_counter() - t0
        execution = backend.execute(plan, job, run)
        summary = write_contract(run, job, plan, execution, s, plan_seconds, original=original)
    return Result(out=run.out, summary=summary.to_json(), record=summary)
