"""The drawing pipeline: profile → target → plan → backend → run directory.

The front end (CLI) calls :func:`draw`; nothing here knows a concrete plugin.
"""
from __future__ import annotations

import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from . import __version__, registry, render
from .basis import Basis
from .errors import IncompatibleError, PlanningError, ProfileError, UsageError
from .interfaces import Execution, Job, Plan, Problem
from .profile import MAX_COEFFICIENTS, Profile, load_profile
from .rundir import RunDir
from .target import Target, load_image, load_sample, render_text

__all__ = ["draw", "Result", "likeness", "uniform_path", "MAX_STEPS"]

MAX_STEPS = 5_000_000  # duration / dt beyond this is a mistake, not a drawing
METRIC_ROWS = 3000  # metric.csv rows at most


@dataclass
class Result:
    out: Path
    summary: dict[str, Any]


def _choose_source(profile: Profile, image, text, sample) -> tuple[np.ndarray, str]:
    given = [n for n, v in (("--image", image), ("--text", text), ("--sample", sample)) if v is not None]
    if len(given) > 1:
        raise UsageError(f"choose one source, not {' and '.join(given)}")
    aspect = profile.canvas.width / profile.canvas.height
    if image is not None:
        return load_image(image), str(image)
    if text is not None:
        return render_text(text, aspect=aspect), f"text:{text}"
    name = sample if sample is not None else profile.draw.sample
    return load_sample(name), f"sample:{name}"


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


def uniform_path(t: np.ndarray, xy: np.ndarray, min_samples: int = 2000) -> np.ndarray:
    """The path sampled uniformly in time, at least ``min_samples`` points along its straight
    segments: c_k is a time average of the line the pen draws, not of a few vertices."""
    if len(t) < 2:
        return xy
    uniform = np.allclose(np.diff(t), t[1] - t[0], rtol=1e-6, atol=1e-12)
    if uniform and len(t) >= min_samples:
        return xy
    tu = np.linspace(t[0], t[-1], max(len(t), min_samples))
    return np.stack([np.interp(tu, t, xy[:, 0]), np.interp(tu, t, xy[:, 1])], 1)


def likeness(xy: np.ndarray, density: np.ndarray, size, n: int = 64, sigma: float = 1.5) -> float:
    """Pearson correlation of the blurred time density of the path and the target at n px wide."""
    Lx, Ly = size
    H = max(8, int(round(n * Ly / Lx)))
    hist, _, _ = np.histogram2d(Ly - xy[:, 1], xy[:, 0], bins=[H, n], range=[[0, Ly], [0, Lx]])
    a = cv2.GaussianBlur(hist.astype(float), (0, 0), sigma)
    b = cv2.GaussianBlur(cv2.resize(density, (n, H), interpolation=cv2.INTER_AREA), (0, 0), sigma)
    a, b = a.ravel() - a.mean(), b.ravel() - b.mean()
    den = np.linalg.norm(a) * np.linalg.norm(b)
    return float(a @ b / den) if den > 0 else 0.0


def _settings(profile: Profile, duration, dt, coefficients, controller, dynamics, seed):
    d = profile.draw
    s = dict(
        duration=d.duration if duration is None else float(duration),
        dt=d.dt if dt is None else float(dt),
        coefficients=d.coefficients if coefficients is None else int(coefficients),
        controller=controller or d.controller,
        dynamics=dynamics or d.dynamics,
        seed=d.seed if seed is None else int(seed),
    )
    if not np.isfinite(s["duration"]) or s["duration"] <= 0:
        raise UsageError(f"--duration must be a number of seconds > 0. Got {s['duration']:g} instead.")
    if not np.isfinite(s["dt"]) or s["dt"] <= 0:
        raise UsageError(f"--dt must be a number of seconds > 0. Got {s['dt']:g} instead.")
    if s["dt"] > s["duration"]:
        raise UsageError(f"--dt ({s['dt']:g} s) must not exceed --duration ({s['duration']:g} s)")
    if s["duration"] / s["dt"] > MAX_STEPS:
        raise UsageError(f"--duration / --dt is {s['duration'] / s['dt']:.3g} steps; at most {MAX_STEPS:,} "
                         "are allowed: raise --dt or shorten --duration")
    if not 1 <= s["coefficients"] <= MAX_COEFFICIENTS:
        raise UsageError(f"--coefficients must be between 1 and {MAX_COEFFICIENTS} per axis. "
                         f"Got {s['coefficients']} instead.")
    return s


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
         backend_params: dict | None = None, out: str | Path | None = None,
         progress: Callable[[float], None] | None = None) -> Result:
    """Plan an ergodic drawing and execute it on a robot; returns where the run went."""
    profile = load_profile(robot)
    if backend_params:  # command-line overrides of the profile's backend.params
        profile.backend.params = {**profile.backend.params, **backend_params}
    s = _settings(profile, duration, dt, coefficients, controller, dynamics, seed)
    grey, source = _choose_source(profile, image, text, sample)
    target = Target.from_grey(grey, profile.size, source, contrast or profile.draw.contrast)

    try:
        return _draw(profile, s, source, target, out, progress)
    except ProfileError as exc:  # a plugin's parameters are wrong: say which profile file
        raise ProfileError(f"{profile.source}: {exc}") from None


def _draw(profile, s, source, target, out, progress) -> Result:
    dyn_cls = registry.load("dynamics", s["dynamics"])
    dyn = dyn_cls(_where=f"dynamics.{s['dynamics']}", **profile.dynamics.get(s["dynamics"], {}))
    ctl_cls = registry.load("controller", s["controller"])
    why = ctl_cls.unsupported_reason(dyn)
    if why is not None:
        ok = compatible_controllers(dyn)
        raise IncompatibleError(f"controller '{s['controller']}' cannot drive dynamics '{s['dynamics']}': {why}. "
                                f"Controllers that can: {', '.join(ok) or '(none installed)'}")
    ctl = ctl_cls(_where=f"controllers.{s['controller']}", **profile.controllers.get(s["controller"], {}))
    s["controller_params"] = ctl.get_params()
    be_cls = registry.load("backend", profile.backend.name)
    backend = be_cls(_where="backend.params", **profile.backend.params)

    basis = Basis(s["coefficients"], profile.size)
    phik = target.phi_k(basis)
    start = np.asarray(profile.draw.start, dtype=float) * np.asarray(profile.size)
    problem = Problem(basis=basis, phik=phik, duration=s["duration"], dt=s["dt"],
                      x0=dyn.initial_state(start), seed=s["seed"])
    job = Job(profile=profile, target=target, problem=problem, controller=s["controller"],
              dynamics=dyn, seed=s["seed"])

    plan, plan_seconds = run_controller(ctl, problem, dyn, progress)

    if out is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        tag = source.split(":")[-1].replace("/", "_").replace(" ", "_")[:24] or "drawing"
        out = Path("ergoframe-runs") / f"{stamp}-{profile.name}-{Path(tag).stem}-{s['controller']}"
    with RunDir(out) as run:
        execution = backend.execute(plan, job, run)
        summary = write_contract(run, job, plan, execution, s, plan_seconds)
    return Result(out=run.out, summary=summary)


def write_contract(run: RunDir, job: Job, plan: Plan, ex: Execution, s: dict, plan_seconds: float) -> dict:
    """The files every backend leaves behind (DESIGN.md §6)."""
    profile, target, basis = job.profile, job.target, job.problem.basis
    size = basis.size
    t, xy = np.asarray(ex.t, float), np.asarray(ex.xy, float)
    if not (np.isfinite(t).all() and np.isfinite(xy).all()):
        raise PlanningError("the executed path has non-finite samples")
    xy_u = uniform_path(t, xy)
    phik = job.problem.phik
    ck = basis.c_k(xy_u)
    metric_final = basis.metric(ck, phik)

    stride = max(1, int(np.ceil(len(xy_u) / METRIC_ROWS)))
    at = np.unique(np.concatenate([np.arange(0, len(xy_u), stride), [len(xy_u) - 1]]))
    t_u = np.linspace(t[0], t[-1], len(xy_u))
    eps = basis.running_metric(xy_u, phik, at)

    cols = {"t": t, "x": xy[:, 0], "y": xy[:, 1], **ex.columns}
    if ex.pen_down is not None and "pen" not in cols:
        cols["pen"] = np.asarray(ex.pen_down, dtype=float)
    run.write_csv("trajectory.csv", cols)
    run.write_csv("metric.csv", {"t": t_u[at], "metric": eps})
    run.write_png("target.png", target.png())
    drawing = render.ink(xy, size, job.pen_width, pen_down=ex.pen_down)
    run.write_png("drawing.png", drawing)
    recon = basis.reconstruct(ck, 256, max(1, round(256 * size[1] / size[0])))
    title = (f"{profile.name}: {target.source}, {s['controller']} + {s['dynamics']}, K = {basis.K}, "
             f"{s['duration']:g} s, ε = {metric_final:.3g}")
    run.write_file("report.png", lambda p: render.report(
        p, target.png(), t, xy, size, job.pen_width, recon, t_u[at], eps, title, ex.pen_down))

    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    if ex.pen_down is not None:
        seg = seg[np.asarray(ex.pen_down[1:], bool)]
    path_length = float(seg.sum())
    summary = {
        "robot": profile.name,
        "profile": profile.source,
        "backend": profile.backend.name,
        "controller": s["controller"],
        "dynamics": s["dynamics"],
        "source": target.source,
        "duration": s["duration"],
        "dt": s["dt"],
        "coefficients": basis.K,
        "canvas": {"width": size[0], "height": size[1]},
        "pen_width": job.pen_width,
        "seed": s["seed"],
        "metric_final": metric_final,
        "metric_uniform": basis.metric(basis.phi_k(np.ones_like(target.density)), phik),
        "likeness": likeness(xy_u, target.density, size),
        "path_length_m": path_length,
        "ink_coverage": path_length * job.pen_width / (size[0] * size[1]),
        "ink_fraction": float(np.mean(drawing < 128)),
        "plan_seconds": plan_seconds,
        "samples": int(len(t)),
        "controller_params": s.get("controller_params", {}),
        "dynamics_params": job.dynamics.get_params(),
        "plan_info": plan.info,
        "ergoframe_version": __version__,
        "python": platform.python_version(),
    }
    summary.update(ex.summary)
    run.write_json("summary.json", summary)
    return summary

