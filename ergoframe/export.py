"""Re-execute an existing run on another robot, without planning again.

The run's trajectory.csv is the plan; its target.png and summary.json say what it was drawn
for. When the robot's canvas differs from the run's, the drawing is scaled uniformly to fit
and centred (the target is fitted the same way), so every backend gets a path on its own
canvas. The new run directory holds the full contract (DESIGN.md §6) plus the backend's files.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from . import registry
from .basis import Basis
from .draw import write_contract
from .errors import ErgoframeError, InputError, UsageError
from .interfaces import Job, Plan, Problem
from .profile import load_profile
from .rundir import RunDir, read_csv
from .target import Target

__all__ = ["export"]


def _read_run(run_dir: Path) -> tuple[dict[str, Any], dict[str, np.ndarray], np.ndarray]:
    if not run_dir.is_dir():
        raise InputError(f"{run_dir}: no such run directory")
    for name in ("trajectory.csv", "summary.json", "target.png"):
        if not (run_dir / name).is_file():
            raise InputError(f"{run_dir}: no {name}, so this is not a complete ergoframe run directory")
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{run_dir / 'summary.json'}: not valid JSON ({exc})") from None
    if not isinstance(summary, dict):
        raise InputError(f"{run_dir / 'summary.json'}: must be a JSON object")
    try:
        traj = read_csv(run_dir / "trajectory.csv")
    except (ValueError, IndexError, UnicodeDecodeError) as exc:
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise InputError(f"{run_dir / 'trajectory.csv'}: not a numeric CSV with a header row ({first})") from None
    missing = [c for c in ("t", "x", "y") if c not in traj]
    if missing:
        raise InputError(f"{run_dir / 'trajectory.csv'}: missing column(s) {', '.join(missing)}; "
                         f"found {', '.join(traj) or 'none'}")
    n = len(traj["t"])
    if n < 2:
        raise InputError(f"{run_dir / 'trajectory.csv'}: {n} sample(s); a drawing needs at least 2")
    bad = [c for c in traj if not np.isfinite(traj[c]).all()]
    if bad:
        raise InputError(f"{run_dir / 'trajectory.csv'}: column {bad[0]} has non-finite values")
    if np.any(np.diff(traj["t"]) < 0):
        raise InputError(f"{run_dir / 'trajectory.csv'}: column t must not decrease")
    grey = cv2.imread(str(run_dir / "target.png"), cv2.IMREAD_GRAYSCALE)
    if grey is None:
        raise InputError(f"{run_dir / 'target.png'}: not a readable image")
    return summary, traj, grey.astype(float) / 255.0


def _field(summary: dict, path: str, kind: type, run_dir: Path):
    obj: Any = summary
    for part in path.split("."):
        if not isinstance(obj, dict) or part not in obj:
            raise InputError(f"{run_dir / 'summary.json'}: missing field '{path}'")
        obj = obj[part]
    try:
        value = kind(obj)
    except (TypeError, ValueError):
        raise InputError(f"{run_dir / 'summary.json'}: field '{path}' must be a {kind.__name__}; "
                         f"got {obj!r}") from None
    if kind is float and not (np.isfinite(value) and value > 0):
        raise InputError(f"{run_dir / 'summary.json'}: field '{path}' must be a number > 0; got {obj!r}")
    return value


def export(run_dir: str | Path, robot: str | Path, out: str | Path | None = None) -> Path:
    """Execute the path of the run in ``run_dir`` on ``robot`` (a profile name or .yaml path)
    and write a new run directory (default: ``<run_dir>-<robot name>`` beside it). Returns it."""
    run_dir = Path(run_dir).absolute()
    summary, traj, grey = _read_run(run_dir)
    size_run = (_field(summary, "canvas.width", float, run_dir), _field(summary, "canvas.height", float, run_dir))
    K = _field(summary, "coefficients", int, run_dir)
    dt = _field(summary, "dt", float, run_dir)
    dyn_name = _field(summary, "dynamics", str, run_dir)
    profile = load_profile(robot)
    out = Path(out) if out is not None else run_dir.with_name(f"{run_dir.name}-{profile.name}")
    if out.absolute() == run_dir:
        raise UsageError(f"--out {out}: is the run being exported; choose another directory")

    # The drawing on the robot's canvas: uniform scale, centred (Target.from_grey fits the
    # target image the same way).
    size = profile.size
    s = min(size[0] / size_run[0], size[1] / size_run[1])
    offset = (np.asarray(size) - s * np.asarray(size_run)) / 2
    xy = np.column_stack([traj["x"], traj["y"]])
    tol = 1e-6 * max(size_run)
    outside = (xy < -tol) | (xy > np.asarray(size_run) + tol)
    if outside.any():
        i = int(np.argmax(outside.any(axis=1)))
        raise InputError(f"{run_dir / 'trajectory.csv'}: sample {i} ({xy[i, 0]:.4g}, {xy[i, 1]:.4g}) m lies "
                         f"outside the run's {size_run[0]:g} × {size_run[1]:g} m canvas")
    xy = np.clip(xy, 0.0, size_run) * s + offset
    t = traj["t"] - traj["t"][0]
    pen_down = traj["pen"] > 0.5 if "pen" in traj else None

    source = str(summary.get("source", run_dir.name))
    target = Target.from_grey(grey, size, source, contrast="none", width_px=grey.shape[1])
    try:
        dyn = registry.load("dynamics", dyn_name)(_where=f"{run_dir.name} dynamics_params",
                                                  **summary.get("dynamics_params", {}))
    except ErgoframeError as exc:
        raise InputError(f"{run_dir / 'summary.json'}: the run's dynamics cannot be rebuilt: {exc}") from None
    be_cls = registry.load("backend", profile.backend.name)
    try:
        backend = be_cls(_where="backend.params", **profile.backend.params)
    except ErgoframeError as exc:
        raise type(exc)(f"{profile.source}: {exc}") from None

    basis = Basis(K, size)
    duration = float(t[-1])
    problem = Problem(basis=basis, phik=target.phi_k(basis), duration=duration, dt=dt,
                      x0=dyn.initial_state(xy[0]), seed=int(summary.get("seed", 0)))
    controller = str(summary.get("controller", "unknown"))
    job = Job(profile=profile, target=target, problem=problem, controller=controller,
              dynamics=dyn, seed=problem.seed)
    plan = Plan(t=t, x=xy.copy(), u=np.zeros_like(xy), pen=xy, pen_down=pen_down,
                info=dict(summary.get("plan_info", {})))
    settings = dict(duration=duration, dt=dt, controller=controller, dynamics=dyn_name, seed=problem.seed,
                    controller_params=summary.get("controller_params", {}))
    with RunDir(out) as run:
        execution = backend.execute(plan, job, run)
        execution.summary = {**execution.summary, "exported_from": str(run_dir),
                             "export_scale": s, "export_offset_m": offset.tolist()}
        write_contract(run, job, plan, execution, settings, float(summary.get("plan_seconds", 0.0)))
    return run.out
