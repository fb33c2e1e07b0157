"""Re-execute an existing run on another robot, without planning again.

The run's trajectory.csv is the plan; its target.png and summary.json say what it was drawn
for. When the robot's canvas differs from the run's, the drawing is scaled uniformly to fit
and centred (the target is fitted the same way), so every backend gets a path on its own
canvas. The new run directory holds the full run contract (ergoframe.run) plus the backend's files.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import ValidationError

from . import registry
from .basis import Basis
from .errors import ErgoframeError, IncompatibleError, InputError, UsageError, param
from .interfaces import Job, Plan, Problem
from .pens import changes_pens, pen_changing_backends
from .profile import build, load_profile
from .run import Run, RunDir, Settings, _user_error, write_contract
from .target import Target, load_image, load_sample, render_text

__all__ = ["export"]


def export(run_dir: str | Path, robot: str | Path, out: str | Path | None = None, overwrite: bool = False) -> Path:
    """Execute the path of the run in ``run_dir`` on ``robot`` (a profile name or .yaml path)
    and write a new run directory (default: ``<run_dir>-<robot name>`` beside it; an earlier
    run there is replaced only with ``overwrite``). Returns it."""
    run = Run.open(run_dir)
    summary = run.summary
    traj = run.trajectory()
    grey = run.target_grey()
    size_run = run.size
    profile = load_profile(robot)
    out = Path(out) if out is not None else run.path.with_name(f"{run.path.name}-{profile.name}")
    if out.absolute() == run.path:
        raise UsageError(f"{param('out')} {out}: is the run being exported; choose another directory")
    RunDir.check(out, overwrite)

    # The drawing on the robot's canvas: uniform scale, centred (Target.from_grey fits the
    # target image the same way).
    size = profile.size
    s = min(size[0] / size_run[0], size[1] / size_run[1])
    offset = (np.asarray(size) - s * np.asarray(size_run)) / 2
    xy = traj.xy
    tol = 1e-6 * max(size_run)
    outside = (xy < -tol) | (xy > np.asarray(size_run) + tol)
    if outside.any():
        i = int(np.argmax(outside.any(axis=1)))
        raise InputError(f"{run.path / 'trajectory.csv'}: sample {i} ({xy[i, 0]:.4g}, {xy[i, 1]:.4g}) m lies "
                         f"outside the run's {size_run[0]:g} × {size_run[1]:g} m canvas")
    xy = np.clip(xy, 0.0, size_run) * s + offset
    t = traj.t - traj.t[0]

    target = Target.from_grey(grey, size, summary.source, contrast="none", width_px=grey.shape[1])
    try:
        dyn = registry.load("dynamics", summary.dynamics)(_where=f"{run.path.name} dynamics_params",
                                                          **summary.dynamics_params)
    except ErgoframeError as exc:
        raise InputError(f"{run.path / 'summary.json'}: the run's dynamics cannot be rebuilt: {exc}") from None
    pens = summary.plan_info.get("pens") or []
    if len(pens) > 1 and not changes_pens(profile.backend.name):
        raise IncompatibleError(f"{run.path}: drawn with {len(pens)} pens ({', '.join(p['name'] for p in pens)}), "
                                f"but backend '{profile.backend.name}' ({profile.name}) cannot change pens in a "
                                f"drawing. Backends that can: {pen_changing_backends()}")
    backend = build("backend", profile.backend.name, profile)

    # The run's settings, over the span of its executed path (a backend may retime the plan).
    try:  # validated like the run's own settings: a tampered t column is not a duration
        settings = Settings.model_validate({**run.settings.model_dump(), "duration": float(t[-1]),
                                            "duration_range": None})  # the executed span, not a plan's range
    except ValidationError as exc:
        raise InputError(f"{run.path / 'trajectory.csv'}: the path spans {float(t[-1]):.4g} s, which is not a "
                         f"drawing's duration ({_user_error(Settings, exc).render()})") from None
    basis = Basis(settings.coefficients, size)
    problem = Problem(basis=basis, phik=target.phi_k(basis), duration=settings.duration, dt=settings.dt,
                      x0=dyn.initial_state(xy[0]), seed=settings.seed)
    job = Job(profile=profile, target=target, problem=problem, controller=settings.controller,
              dynamics=dyn, seed=settings.seed)
    plan = Plan(t=t, x=xy.copy(), u=np.zeros_like(xy), pen=xy, pen_down=traj.pen_down, info=dict(summary.plan_info))
    provenance = {"exported_from": str(run.path), "export_scale": s, "export_offset_m": offset.tolist()}
    with RunDir(out, overwrite=overwrite) as rd:
        execution = backend.execute(plan, job, rd)
        write_contract(rd, job, plan, execution, settings, summary.plan_seconds, provenance,
                       original=_original(summary.source, size_run))
    return rd.out


def _original(source: str, size) -> np.ndarray | None:
    """The image the run was drawn from, read again (sample:NAME, text:TEXT on the run's
    canvas, or an image path), for the scorecard; None when it cannot be (the file moved)."""
    kind, _, rest = source.partition(":")
    try:
        if kind == "sample":
            return load_sample(rest)
        if kind == "text":
            return render_text(rest, aspect=size[0] / size[1])
        return load_image(source)
    except ErgoframeError:
        return None
