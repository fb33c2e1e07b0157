"""Draw one image with several planners at the same budget and score every drawing.

The budget is the drawing time: every planner gets the profile's ``duration`` (fitted once to the
image, with the profile's controller, when the profile sets ``draw.max_duration``) and the same
dynamics' speed bound, and pen-up travel counts toward the time for the planners that lift
the pen. Each drawing is a full run directory (made by ``ergoframe.draw.draw`` and the
profile's backend, so the same machine draws it), scored against the image as the user gave
it (``ergoframe.score``). Library functions only; the command line lives in ``cli.py``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import registry
from .errors import InputError, OutputError, UsageError, param
from .run import RunDir
from .score import Score, read_run, score

__all__ = ["compare", "Comparison", "figure", "resolve_image", "TABLE_COLUMNS", "table_markdown", "DEFAULT_PLANNERS"]

DEFAULT_PLANNERS = ("cfec", "eisac", "pto", "classic", "salient")
TABLE_COLUMNS = ("planner", "metric", "metric_ratio", "ssim_64", "tone_correlation_64", "structure_256",
                 "plan_seconds", "strokes", "pen_lifts", "robot_seconds", "ink_coverage",
                 "independent_processes")


@dataclass
class Comparison:
    out: Path
    rows: list[dict[str, Any]]
    scores: dict[str, Score] = field(default_factory=dict)
    metric_curves: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


def _dynamics_for(planner: str, profile) -> str | None:
    """The profile's dynamics model if the planner can drive it, else single_integrator when
    the planner can (stroke planners need a bounded-speed pen), else None (skip)."""
    cls = registry.load("controller", planner)
    for name in (profile.draw.dynamics, "single_integrator"):
        if name not in registry.names("dynamics"):
            continue
        dyn = registry.load("dynamics", name)(**profile.dynamics.get(name, {}))
        if cls.unsupported_reason(dyn) is None:
            return name
    return None


def resolve_image(image) -> Path:
    """An image file, or the name of a built-in sample (portrait, landscape, letter) or of a
    gallery image (``ergoframe.gallery``): the file to draw."""
    from importlib import resources

    from . import gallery
    from .target import sample_names

    p = Path(image)
    if p.is_file():
        return p
    name = str(image)
    if name in sample_names():
        return Path(str(resources.files("ergoframe.samples") / f"{name}.png"))
    if name in gallery.names():
        return gallery.path(name)
    raise InputError(f"{p}: no such image file (nor a sample: {', '.join(sample_names())}; "
                     f"nor a gallery image: {', '.join(gallery.names())})")


OUTPUTS = ("compare.json", "compare.md", "compare.png")


def _check_out(out: Path, planners, overwrite: bool) -> None:
    """``out`` may be new, empty, or an earlier comparison (replaced with ``overwrite``);
    never a directory holding anything else."""
    if not out.exists():
        return
    if not out.is_dir():
        raise OutputError(f"{param('out')} {out}: exists and is not a directory")
    names = {q.name for q in out.iterdir()}
    if not names:
        return
    if "compare.json" not in names:
        raise OutputError(f"{param('out')} {out}: is a non-empty directory that is not an earlier comparison; "
                          "choose a new path")
    if not overwrite:
        raise OutputError(f"{param('out')} {out}: holds an earlier comparison; choose a new path, or set "
                          f"{param('overwrite')} to replace it")
    for name in planners:  # each run directory is checked (and replaced) by draw itself
        RunDir.check(out / name, overwrite)


def compare(image, robot: str | Path = "canvas", planners=DEFAULT_PLANNERS, *, out: str | Path,
            duration: float | None = None, coefficients: int | None = None, seed: int | None = None,
            overwrite: bool = False, robot_seconds: Callable | None = None,
            progress: Callable[[str, float], None] | None = None) -> Comparison:
    """Run each planner on ``image`` (a file, or a sample or gallery name: :func:`resolve_image`)
    with ``robot``'s profile into ``out/<planner>/`` and score each drawing against the image.
    Writes ``out/compare.json`` (the rows) and ``out/compare.md`` (the table) and returns them;
    :func:`figure` draws the figure. An earlier comparison at ``out`` is replaced only with
    ``overwrite``."""
    from .draw import draw
    from .profile import load_profile

    planners = list(planners)
    if not planners:
        raise UsageError(f"{param('planners')}: name at least one planner")
    unknown = [p for p in planners if p not in registry.names("controller")]
    if unknown:
        raise UsageError(f"{param('planners')}: unknown planner(s) {', '.join(unknown)}; installed: "
                         f"{', '.join(registry.names('controller'))}")
    profile = load_profile(robot)
    image = resolve_image(image)
    out = Path(out)
    _check_out(out, planners, overwrite)
    K = profile.draw.coefficients if coefficients is None else int(coefficients)
    why = ""
    if duration is None and profile.draw.max_duration is not None:  # one time for all, fitted to the image
        from .draw import fitted_settings

        fitted = fitted_settings(robot, image=image, coefficients=K, seed=seed)
        duration = fitted.duration
        if fitted.duration_needed is not None:
            why = (f" (the tones need {fitted.duration_needed:.0f} s by {profile.draw.controller}; "
                   f"{profile.draw.duration:g} s if that fits, else {profile.draw.max_duration:g} s)")
    result = Comparison(out=out, rows=[])
    for name in planners:
        dyn = _dynamics_for(name, profile)
        if dyn is None:
            result.rows.append({"planner": name, "skipped": "cannot drive this robot's dynamics"})
            continue
        cb = (lambda f, name=name: progress(name, f)) if progress else None
        run = draw(robot, image=image, controller=name, dynamics=dyn, duration=duration,
                   coefficients=K, seed=seed, out=out / name, overwrite=overwrite, progress=cb)
        drawing = read_run(run.out)
        sc = score(drawing, image, coefficients=K, contrast=profile.draw.contrast, robot_seconds=robot_seconds)
        info = run.summary.get("plan_info", {})
        row = {"planner": name, "dynamics": dyn, **sc.card,
               "plan_seconds": run.summary.get("plan_seconds"),
               "metric_final": run.summary.get("metric_final"),
               "independent_processes": info.get("independent_processes", 1),
               "run": str(run.out)}
        result.rows.append(row)
        result.scores[name] = sc
        t, eps = run.run.metric()
        result.metric_curves[name] = (t, eps)
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(json.dumps(result.rows, indent=1, default=float) + "\n")
    title = f"{image.name} on {profile.name}, {duration or profile.draw.duration:g} s each{why}, K = {K}"
    (out / "compare.md").write_text(f"# {title}\n\n" + table_markdown(result.rows))
    return result


def table_markdown(rows: list[dict[str, Any]], columns=TABLE_COLUMNS) -> str:
    """The rows as a Markdown table (3 significant digits; whole numbers from 1000)."""
    def fmt(v):
        if v is None:
            return "–"
        if isinstance(v, float):
            return f"{v:.0f}" if abs(v) >= 1000 else f"{v:.3g}"  # seconds on a robot: no 1.28e+03
        return str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        if "skipped" in r:
            lines.append(f"| {r['planner']} | skipped: {r['skipped']} |")
            continue
        lines.append("| " + " | ".join(fmt(r.get(c)) for c in columns) + " |")
    return "\n".join(lines) + "\n"


def figure(result: Comparison, path, title: str = "") -> None:
    """Drawings side by side, their reconstructions φ̂ of the ink under them (with the ink's
    ε), and below ε(t) of each run's pen path (metric.csv: the time-based ε whose last value
    is summary.json's metric_final; pen-up travel included)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    names = list(result.scores)
    n = len(names)
    fig = Figure(figsize=(3.0 * (n + 1), 9.0), dpi=100, layout="constrained")
    grid = fig.add_gridspec(3, n + 1, height_ratios=[1, 1, 0.6])
    axes = np.array([[fig.add_subplot(grid[i, j]) for j in range(n + 1)] for i in range(2)])
    curve = fig.add_subplot(grid[2, :])
    for name, (t, eps) in result.metric_curves.items():
        ok = eps > 0
        curve.semilogy(t[ok], eps[ok], lw=1.2, label=name)
    curve.set_xlabel("t [s]")
    curve.set_ylabel("ε of the pen path")
    curve.grid(True, which="both", alpha=0.3)
    if result.metric_curves:
        curve.legend(fontsize=8)
    first = result.scores[names[0]] if names else None
    if first is not None:
        Lx, Ly = first.basis.size
        W = 256
        H = max(1, round(W * Ly / Lx))
        extent = (0, Lx, 0, Ly)
        axes[0, 0].imshow(first.original, cmap="gray", vmin=0, vmax=1, extent=extent)
        axes[0, 0].set_title("original", fontsize=9)
        axes[1, 0].imshow(first.basis.reconstruct(first.phik, W, H), cmap="gray_r", extent=extent)
        axes[1, 0].set_title(f"target φ̂ (K = {first.basis.K})", fontsize=9)
        for j, name in enumerate(names, start=1):
            sc = result.scores[name]
            c = sc.card
            axes[0, j].imshow(sc.ink, cmap="gray", vmin=0, vmax=255, extent=extent)
            axes[0, j].set_title(f"{name}: SSIM {c['ssim_64']:.2f}, structure {c['structure_256']:.2f}",
                                 fontsize=9)
            axes[1, j].imshow(sc.basis.reconstruct(sc.ck, W, H), cmap="gray_r", extent=extent)
            axes[1, j].set_title(f"φ̂: ε = {c['metric']:.3g} ({c['metric_ratio']:.2f} × uniform)", fontsize=9)
        for ax in axes.ravel():
            ax.set_xticks([]); ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=10)
    fig.savefig(path)
