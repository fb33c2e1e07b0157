"""The paper's experiment grid from one call (Prabhakar et al. 2016, Figs. 2–7).

What is drawn and which claims are judged is data: ``paper_grid.yaml`` beside this module
(images × controllers × dynamics models, extra cells, the letter discrimination of Fig. 4d,
the claims), or any file of that shape. Every cell is an ordinary run directory, so every
number in the table recomputes from its files; runs are read back through
:class:`ergoframe.run.Run`.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Callable, Literal, Optional, Union

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from . import render
from .basis import Basis
from .errors import OutputError, PlanningError, UsageError, param
from .profile import read_yaml_model
from .run import Run
from .target import Target, render_text

__all__ = ["Grid", "Cell", "load_grid", "reproduce", "letter_distances", "separation_time", "check_claims",
           "metric_at"]

GRID_FILE = "paper_grid.yaml"


@dataclass(frozen=True)
class Cell:
    image: str
    controller: str
    dynamics: str

    @property
    def key(self) -> str:
        return f"{self.image}-{self.controller}-{self.dynamics}"


# -- the grid file ---------------------------------------------------------------------------
class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CellSpec(_Strict):
    image: str
    controller: str
    dynamics: str
    label: str = ""

    def cell(self) -> Cell:
        return Cell(self.image, self.controller, self.dynamics)


class Pick(_Strict):
    controller: str
    dynamics: str
    label: str


class Letters(_Strict):
    cell: CellSpec
    drawn: str
    others: list[str] = Field(min_length=1)
    coefficients: int = Field(20, ge=1, le=200)


class Extreme(_Strict):
    kind: Literal["lowest", "highest"]
    id: str
    text: str
    controller: str
    images: Optional[list[str]] = None  # None: every image


class Ratio(_Strict):
    kind: Literal["ratio"]
    id: str
    text: str
    of: Pick
    to: Pick
    at_least: float = Field(gt=0)


class Reduction(_Strict):
    kind: Literal["reduction"]
    id: str
    text: str
    cell: CellSpec
    since: float = Field(ge=0)
    also_since: Optional[float] = Field(None, ge=0)
    at_least: float = Field(gt=0, le=1)


Claim = Annotated[Union[Extreme, Ratio, Reduction], Field(discriminator="kind")]


class Grid(_Strict):
    """An experiment grid: what ``reproduce`` draws and the claims it judges."""

    robot: str = Field(description="robot profile every cell is drawn with")
    duration: float = Field(60.0, gt=0, description="seconds per drawing")
    images: dict[str, dict[str, str]] = Field(min_length=1, description="name: draw() source keywords")
    controllers: list[str] = Field(min_length=1)
    dynamics: list[str] = Field(min_length=1)
    extra_cells: list[CellSpec] = Field(default_factory=list)
    snapshots: list[float] = Field(default_factory=lambda: [10.0, 30.0, 60.0])
    letters: Optional[Letters] = None
    claims: list[Claim] = Field(default_factory=list)
    source: Optional[str] = Field(None, exclude=True)

    @property
    def cells(self) -> list[Cell]:
        """Every cell: images × dynamics × controllers, then the extra cells."""
        return [Cell(i, c, d) for i in self.images for d in self.dynamics for c in self.controllers] + \
               [e.cell() for e in self.extra_cells]

    def label(self, cell: Cell) -> str:
        for e in self.extra_cells:
            if e.cell() == cell and e.label:
                return e.label
        return f"{cell.image}, {cell.controller} on {cell.dynamics}"


def load_grid(path: str | Path | None = None) -> Grid:
    """The grid in ``path`` (a YAML file), by default the paper's (``paper_grid.yaml``)."""
    if path is None:
        with resources.as_file(resources.files("ergoframe") / GRID_FILE) as p:
            return load_grid(p)
    path = Path(path)
    if not path.exists():
        raise UsageError(f"{param('grid')} {path}: no such grid file")
    grid = read_yaml_model(path, Grid, "grid")  # bounded like a profile
    grid.source = str(path)
    return grid


def _run(path: Path | Run) -> Run:
    return path if isinstance(path, Run) else Run.open(path)


def _path(run: Path | Run) -> tuple[np.ndarray, np.ndarray, Run]:
    r = _run(run)
    tr = r.trajectory()
    return tr.t, tr.xy, r


def metric_at(run: Path | Run, t: float) -> float:
    mt, m = _run(run).metric()
    return float(np.interp(t, mt, m))


# -- letter discrimination (Fig. 4d) ---------------------------------------------------------
def letter_distances(run: Path | Run, letters=("N", "J", "L", "M"), K: int = 20, points: int = 600):
    """ε(t) of the run's path with respect to each letter's φ_k: which symbol is being drawn."""
    t, xy, r = _path(run)
    size = r.size
    b = Basis(K, size)
    at = np.unique(np.linspace(1, len(t) - 1, points).astype(int))
    out = {}
    for letter in letters:
        tgt = Target.from_grey(render_text(letter, aspect=size[0] / size[1]), size, f"text:{letter}")
        out[letter] = b.running_metric(xy, tgt.phi_k(b), at)
    return t[at], out


def separation_time(times: np.ndarray, dist: dict, drawn: str, other: str) -> float:
    """The last time at which ``other`` was at least as close as ``drawn`` (0 if never)."""
    close = np.flatnonzero(dist[other] <= dist[drawn])
    return float(times[close[-1]]) if len(close) else 0.0


# -- the paper's claims, checked on the numbers ----------------------------------------------
def check_claims(runs: dict[str, Path | Run], grid: Grid | None = None,
                 duration: float | None = None) -> list[dict]:
    """Each claim of the grid with the numbers it rests on and whether it holds here."""
    grid = grid or load_grid()
    duration = grid.duration if duration is None else duration
    opened = {k: _run(p) for k, p in runs.items()}
    eps = {k: r.summary.metric_final for k, r in opened.items()}
    claims = []

    def add(spec, holds, numbers, **where):
        fill = {"duration": f"{duration:g}", **where}
        claims.append({"id": spec.id.format(**fill), "claim": spec.text.format(**fill), "holds": bool(holds),
                       "numbers": numbers})

    for spec in grid.claims:
        if isinstance(spec, Extreme):
            pick = min if spec.kind == "lowest" else max
            for img in (spec.images or grid.images):
                for dyn in grid.dynamics:
                    cells = {c: eps.get(Cell(img, c, dyn).key) for c in grid.controllers}
                    if None in cells.values():
                        continue
                    best = pick(cells, key=cells.get)
                    add(spec, best == spec.controller, {c: round(v, 6) for c, v in cells.items()},
                        image=img, dynamics=dyn)
        elif isinstance(spec, Ratio):
            for img in grid.images:
                of, to = eps.get(Cell(img, spec.of.controller, spec.of.dynamics).key), \
                    eps.get(Cell(img, spec.to.controller, spec.to.dynamics).key)
                if of is None or to is None:
                    continue
                add(spec, of >= spec.at_least * to,
                    {spec.to.label: round(to, 6), spec.of.label: round(of, 6), "ratio": round(of / to, 3)},
                    image=img)
        elif isinstance(spec, Reduction):
            cell = spec.cell.cell()
            run = opened.get(cell.key)
            if run is None:
                continue
            mt, m = run.metric()
            end = eps[cell.key]
            e_since = float(np.interp(spec.since, mt, m))
            drop = 1 - end / e_since
            numbers = {}
            if spec.also_since is not None:
                e_also = float(np.interp(spec.also_since, mt, m))
                numbers[f"eps_{spec.also_since:g}s"] = round(e_also, 6)
            numbers[f"eps_{spec.since:g}s"] = round(e_since, 6)
            numbers["eps_end"] = round(end, 6)
            numbers[f"reduction_from_{spec.since:g}s"] = round(drop, 4)
            if spec.also_since is not None:
                numbers[f"reduction_from_{spec.also_since:g}s"] = round(1 - end / e_also, 4)
            add(spec, drop >= spec.at_least, numbers, image=cell.image, dynamics=cell.dynamics)
    return claims


# -- figures ---------------------------------------------------------------------------------
def _figure(figsize, dpi):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, dpi=dpi, layout="constrained")


def _grid_figure(path: Path, runs: dict[str, Run], grid: Grid, img: str, dyn: str) -> None:
    rows = [c for c in grid.controllers if Cell(img, c, dyn).key in runs]
    fig = _figure((10, 2.6 * len(rows)), 80)
    axes = fig.subplots(len(rows), 1 + len(grid.snapshots), squeeze=False)
    for r, ctl in enumerate(rows):
        t, xy, run = _path(runs[Cell(img, ctl, dyn).key])
        s = run.summary
        size = s.size
        ext = (0, size[0], 0, size[1])
        for c, T in enumerate(grid.snapshots):
            n = int(np.searchsorted(t, T, side="right"))
            axes[r, c].imshow(render.ink(xy[:n], size, s.pen_width, 360), cmap="gray", vmin=0, vmax=255,
                              extent=ext)
            axes[r, c].set_title(f"{ctl}, {T:g} s", fontsize=9)
        b = Basis(s.coefficients, size)
        rec = b.reconstruct(b.c_k(xy), 180, max(1, round(180 * size[1] / size[0])))
        last = axes[r, len(grid.snapshots)]
        last.imshow(rec, cmap="gray_r", extent=ext)
        last.set_title(f"reconstruction, ε = {s.metric_final:.2g}", fontsize=9)
        for ax in axes[r]:
            ax.set_xticks([]); ax.set_yticks([])
    fig.suptitle(f"{img}, {dyn.replace('_', ' ')}", fontsize=11)
    fig.savefig(path)


LINE_STYLES = ("-", "--", ":", "-.")


def _metric_figure(path: Path, runs: dict[str, Run], grid: Grid, img: str) -> None:
    fig = _figure((6, 3.6), 90)
    ax = fig.subplots()
    for i, dyn in enumerate(grid.dynamics):
        for ctl in grid.controllers:
            run = runs.get(Cell(img, ctl, dyn).key)
            if run is None:
                continue
            mt, m = run.metric()
            keep = (mt >= 0.1) & (m > 0)
            ax.semilogy(mt[keep], m[keep], LINE_STYLES[i % len(LINE_STYLES)], lw=1.2,
                        label=f"{ctl}, {dyn.split('_')[0]}")
    ax.set_xlabel("t [s]"); ax.set_ylabel("ε(t)"); ax.grid(True, which="both", alpha=0.3)
    ax.set_title(f"ergodic metric, {img}"); ax.legend(fontsize=7, ncol=2)
    fig.savefig(path)


def _letters_figure(path: Path, times, dist, cell: Cell, drawn: str) -> None:
    fig = _figure((6, 3.6), 90)
    ax = fig.subplots()
    for letter, d in dist.items():
        ax.semilogy(times, d, lw=1.4, label=f"letter {letter}")
    ax.set_xlabel("t [s]"); ax.set_ylabel(f"ε of the {drawn} path w.r.t. the letter")
    ax.set_title(f"letter discrimination ({cell.controller.upper()}, {cell.dynamics.replace('_', ' ')}, "
                 f"drawing {drawn})")
    ax.grid(True, which="both", alpha=0.3); ax.legend(fontsize=8)
    fig.savefig(path)


def _table(runs: dict[str, Run], grid: Grid, duration: float, claims: list[dict], sep: dict) -> str:
    eps_at = f"ε({duration:g} s)"
    lines = ["| image | dynamics | " + " | ".join(f"{c} {eps_at} | {c} plan s" for c in grid.controllers) + " |",
             "|---|---|" + "---:|---:|" * len(grid.controllers)]
    for img in grid.images:
        for dyn in grid.dynamics:
            cells = []
            for ctl in grid.controllers:
                run = runs.get(Cell(img, ctl, dyn).key)
                if run is None:
                    cells += ["–", "–"]
                    continue
                cells += [f"{run.summary.metric_final:.3g}", f"{run.summary.plan_seconds:.2f}"]
            lines.append(f"| {img} | {dyn} | " + " | ".join(cells) + " |")
    for extra in grid.extra_cells:
        run = runs.get(extra.cell().key)
        if run is not None:
            lines += ["", f"{grid.label(extra.cell())}: {eps_at} = {run.summary.metric_final:.3g}, "
                          f"planned in {run.summary.plan_seconds:.2f} s."]
    lines += ["", "| claim | holds here | numbers |", "|---|---|---|"]
    for c in claims:
        nums = ", ".join(f"{k} {v}" for k, v in c["numbers"].items())
        lines.append(f"| {c['claim']} | {'yes' if c['holds'] else '**no**'} | {nums} |")
    if sep and grid.letters is not None:
        L = grid.letters
        lines += ["", f"Letter discrimination (ε of the {L.cell.controller.upper()} {L.drawn} path w.r.t. each "
                  "letter): " + ", ".join(f"{k} at {duration:g} s {v['final']:.3g}, last as close as {L.drawn} at "
                                          f"{v['separates']:.2f} s" for k, v in sep.items()) + "."]
    return "\n".join(lines) + "\n"


def reproduce(out: str | Path, duration: float | None = None, cells=None, robot: str | None = None,
              progress: Callable[[str, dict], None] | None = None, grid: Grid | str | Path | None = None,
              scheduler: str | None = None, workers: int | None = None) -> Path:
    """Run the grid (default: the paper's) into ``out/runs/<cell>`` and write the figures,
    table.md and claims.json. ``duration`` and ``robot`` override the grid's; ``cells`` runs
    a subset. The cells are a sweep (ergoframe.sweep): drawn on Dask — the cluster at
    ``scheduler``, else a local one of ``workers`` processes — or here, one after another,
    when Dask is not installed; cells finished before are kept. ``progress``: the sweep's
    (see ergoframe.sweep.run_sweep). A cell that fails is left out of the figures and
    claims and reported, with its error, once the rest is written."""
    from .sweep import resolve, run_sweep

    grid = grid if isinstance(grid, Grid) else load_grid(grid)
    duration = grid.duration if duration is None else duration
    if not (isinstance(duration, (int, float)) and np.isfinite(duration) and duration > 0):
        shown = f"{duration:g}" if isinstance(duration, (int, float)) else repr(duration)
        raise UsageError(f"{param('duration')} must be a number of seconds > 0. Got {shown} instead.")
    robot = grid.robot if robot is None else robot
    out = Path(out)
    cells = grid.cells if cells is None else cells
    if out.exists() and not out.is_dir():
        raise OutputError(f"{param('out')} {out}: exists and is not a directory")
    for cell in cells:
        if cell.image not in grid.images:
            raise UsageError(f"{param('cells')}: cell {cell.key} draws image '{cell.image}', which the grid "
                             f"does not define (it has {', '.join(grid.images)})")
    # every cell is a point: the same draw() keywords the cells were always drawn with, in the
    # paper's setting: a point pen, one continuous stroke, open loop (no ink model), the image unsharpened
    points = resolve([(cell.key, {"robot": robot, "controller": cell.controller, "dynamics": cell.dynamics,
                                  "duration": duration, "ink": False, "feedback": "none", "detail": 0.0,
                                  **grid.images[cell.image]}) for cell in cells],
                     where=grid.source or GRID_FILE, base=Path(grid.source).parent if grid.source else ".")
    try:
        (out / "figures").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{param('out')} {out}: cannot write there ({exc.strerror or exc})") from None
    swept = run_sweep(points, out, scheduler=scheduler, workers=workers, progress=progress, require_dask=False)
    runs: dict[str, Run] = {cell.key: Run.open(swept.run(cell.key)) for cell in cells
                            if swept.records.get(cell.key, {}).get("status") == "done"}
    claims = check_claims(runs, grid, duration)
    sep = {}
    figs = out / "figures"
    for img in grid.images:
        drawn = False
        for dyn in grid.dynamics:
            if any(Cell(img, c, dyn).key in runs for c in grid.controllers):
                _save(figs / f"{img}_{dyn}.png", lambda p, i=img, d=dyn: _grid_figure(p, runs, grid, i, d))
                drawn = True
        if drawn:
            _save(figs / f"metric_{img}.png", lambda p, i=img: _metric_figure(p, runs, grid, i))
    L = grid.letters
    letters_run = runs.get(L.cell.cell().key) if L is not None else None
    if letters_run is not None:
        times, dist = letter_distances(letters_run, (L.drawn, *L.others), K=L.coefficients)
        sep = {k: {"final": float(d[-1]), "separates": separation_time(times, dist, L.drawn, k)}
               for k, d in dist.items() if k != L.drawn}
        _save(figs / "letters.png", lambda p: _letters_figure(p, times, dist, L.cell.cell(), L.drawn))
    for extra in grid.extra_cells:
        run = runs.get(extra.cell().key)
        if run is not None:
            t, xy, r = _path(run)
            ink = render.ink(xy, r.size, r.summary.pen_width, 360)
            _save(figs / f"{extra.image}_{extra.dynamics}.png", lambda p, ink=ink: cv2.imwrite(str(p), ink))
    _save(out / "table.md", lambda p: p.write_text(_table(runs, grid, duration, claims, sep)))
    _save(out / "claims.json", lambda p: p.write_text(json.dumps({"claims": claims, "letters": sep}, indent=2) + "\n"))
    failed = swept.failed
    if failed:
        first, why = next(iter(failed.items()))
        raise PlanningError(f"{len(failed)} of {len(cells)} cells failed, so the figures, table.md and claims.json "
                            f"in {out} leave them out (each cell's error: {out / 'index.csv'}); {first}: {why}")
    return out


def _save(path: Path, writer) -> None:
    """Write through a temporary name, then rename: no half-written figure or table."""
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        writer(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{param('out')} {path.parent}: cannot write {path.name} ({exc.strerror or exc})") from None
