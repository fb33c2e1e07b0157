"""The paper's experiment grid from one call (Prabhakar et al. 2016, Figs. 2–7).

The letter N and the built-in portrait × three controllers × two dynamics models, each drawn
for 60 s on the ideal canvas; the portrait with E-iSAC on the damped spring; the letter
discrimination of Fig. 4d. Every cell is an ordinary run directory, so every number in the
table recomputes from its files. Plugins are named here only as registry names.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from . import render
from .basis import Basis
from .draw import draw
from .rundir import read_csv
from .target import Target, render_text

__all__ = ["GRID", "reproduce", "letter_distances", "separation_time", "check_claims"]

IMAGES = {"N": {"text": "N"}, "portrait": {"sample": "portrait"}}
CONTROLLERS = ("cfec", "eisac", "pto")
DYNAMICS = ("single_integrator", "double_integrator")
SNAPSHOTS = (10.0, 30.0, 60.0)
LETTERS = ("N", "J", "L", "M")


@dataclass(frozen=True)
class Cell:
    image: str
    controller: str
    dynamics: str

    @property
    def key(self) -> str:
        return f"{self.image}-{self.controller}-{self.dynamics}"


GRID = [Cell(i, c, d) for i in IMAGES for d in DYNAMICS for c in CONTROLLERS] + \
       [Cell("portrait", "eisac", "damped_spring")]


def _path(run: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    tr = read_csv(run / "trajectory.csv")
    return tr["t"], np.stack([tr["x"], tr["y"]], 1), json.loads((run / "summary.json").read_text())


def _metric(run: Path) -> tuple[np.ndarray, np.ndarray]:
    m = read_csv(run / "metric.csv")
    return m["t"], m["metric"]


def metric_at(run: Path, t: float) -> float:
    mt, m = _metric(run)
    return float(np.interp(t, mt, m))


# -- letter discrimination (Fig. 4d) ---------------------------------------------------------
def letter_distances(run: Path, letters=LETTERS, K: int = 20, points: int = 600):
    """ε(t) of the run's path with respect to each letter's φ_k: which symbol is being drawn."""
    t, xy, s = _path(run)
    size = (s["canvas"]["width"], s["canvas"]["height"])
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
def check_claims(runs: dict[str, Path]) -> list[dict]:
    """Each claim with the numbers it rests on and whether it holds here."""
    eps = {k: json.loads((p / "summary.json").read_text())["metric_final"] for k, p in runs.items()}
    claims = []

    def add(cid, text, holds, numbers):
        claims.append({"id": cid, "claim": text, "holds": bool(holds), "numbers": numbers})

    for img in IMAGES:
        for dyn in DYNAMICS:
            cells = {c: eps.get(f"{img}-{c}-{dyn}") for c in CONTROLLERS}
            if None in cells.values():
                continue
            best = min(cells, key=cells.get)
            add(f"a:{img}:{dyn}", f"E-iSAC reaches the lowest ε at 60 s ({img}, {dyn})", best == "eisac",
                {c: round(v, 6) for c, v in cells.items()})
    for img in IMAGES:
        s, d = eps.get(f"{img}-cfec-single_integrator"), eps.get(f"{img}-cfec-double_integrator")
        if s is not None and d is not None:
            add(f"b:{img}", f"CFEC is clearly worse (≥ 1.5×) with the double than the single integrator ({img})",
                d >= 1.5 * s, {"single": round(s, 6), "double": round(d, 6), "ratio": round(d / s, 3)})
    for dyn in DYNAMICS:
        cells = {c: eps.get(f"portrait-{c}-{dyn}") for c in CONTROLLERS}
        if None not in cells.values():
            worst = max(cells, key=cells.get)
            add(f"c:{dyn}", f"PTO is worst on the portrait ({dyn})", worst == "pto",
                {c: round(v, 6) for c, v in cells.items()})
    spring = runs.get("portrait-eisac-damped_spring")
    if spring is not None:
        # The paper does not say from when its 31.5 % is counted. From 0.1 s (where its plots
        # start) any controller gains orders of magnitude, so the claim is judged from 10 s.
        mt, m = _metric(spring)
        end = eps["portrait-eisac-damped_spring"]
        e01, e10 = (float(np.interp(t, mt, m)) for t in (0.1, 10.0))
        drop = 1 - end / e10
        add("d", "E-iSAC on damped_spring reduces ε by ≥ 30 % in 60 s (paper: 31.5 %; here from 10 s on)",
            drop >= 0.30, {"eps_0.1s": round(e01, 6), "eps_10s": round(e10, 6), "eps_end": round(end, 6),
                           "reduction_from_10s": round(drop, 4), "reduction_from_0.1s": round(1 - end / e01, 4)})
    return claims


# -- figures ---------------------------------------------------------------------------------
def _grid_figure(path: Path, runs: dict[str, Path], img: str, dyn: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    rows = [c for c in CONTROLLERS if f"{img}-{c}-{dyn}" in runs]
    fig = Figure(figsize=(10, 2.6 * len(rows)), dpi=80, layout="constrained")
    axes = fig.subplots(len(rows), 4, squeeze=False)
    for r, ctl in enumerate(rows):
        run = runs[f"{img}-{ctl}-{dyn}"]
        t, xy, s = _path(run)
        size = (s["canvas"]["width"], s["canvas"]["height"])
        ext = (0, size[0], 0, size[1])
        for c, T in enumerate(SNAPSHOTS):
            n = int(np.searchsorted(t, T, side="right"))
            axes[r, c].imshow(render.ink(xy[:n], size, s["pen_width"], 360), cmap="gray", vmin=0, vmax=255,
                              extent=ext)
            axes[r, c].set_title(f"{ctl}, {T:g} s", fontsize=9)
        b = Basis(s["coefficients"], size)
        rec = b.reconstruct(b.c_k(xy), 180, max(1, round(180 * size[1] / size[0])))
        axes[r, 3].imshow(rec, cmap="gray_r", extent=ext)
        axes[r, 3].set_title(f"reconstruction, ε = {s['metric_final']:.2g}", fontsize=9)
        for ax in axes[r]:
            ax.set_xticks([]); ax.set_yticks([])
    fig.suptitle(f"{img}, {dyn.replace('_', ' ')}", fontsize=11)
    fig.savefig(path)


def _metric_figure(path: Path, runs: dict[str, Path], img: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3.6), dpi=90, layout="constrained")
    ax = fig.subplots()
    for dyn, style in zip(DYNAMICS, ("-", "--")):
        for ctl in CONTROLLERS:
            run = runs.get(f"{img}-{ctl}-{dyn}")
            if run is None:
                continue
            mt, m = _metric(run)
            keep = (mt >= 0.1) & (m > 0)
            ax.semilogy(mt[keep], m[keep], style, lw=1.2, label=f"{ctl}, {dyn.split('_')[0]}")
    ax.set_xlabel("t [s]"); ax.set_ylabel("ε(t)"); ax.grid(True, which="both", alpha=0.3)
    ax.set_title(f"ergodic metric, {img}"); ax.legend(fontsize=7, ncol=2)
    fig.savefig(path)


def _letters_figure(path: Path, times, dist) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3.6), dpi=90, layout="constrained")
    ax = fig.subplots()
    for letter, d in dist.items():
        ax.semilogy(times, d, lw=1.4, label=f"letter {letter}")
    ax.set_xlabel("t [s]"); ax.set_ylabel("ε of the N path w.r.t. the letter")
    ax.set_title("letter discrimination (CFEC, single integrator, drawing N)")
    ax.grid(True, which="both", alpha=0.3); ax.legend(fontsize=8)
    fig.savefig(path)


def _table(runs: dict[str, Path], claims: list[dict], sep: dict) -> str:
    lines = ["| image | dynamics | " + " | ".join(f"{c} ε(60 s) | {c} plan s" for c in CONTROLLERS) + " |",
             "|---|---|" + "---:|---:|" * len(CONTROLLERS)]
    for img in IMAGES:
        for dyn in DYNAMICS:
            cells = []
            for ctl in CONTROLLERS:
                run = runs.get(f"{img}-{ctl}-{dyn}")
                if run is None:
                    cells += ["–", "–"]
                    continue
                s = json.loads((run / "summary.json").read_text())
                cells += [f"{s['metric_final']:.3g}", f"{s['plan_seconds']:.2f}"]
            lines.append(f"| {img} | {dyn} | " + " | ".join(cells) + " |")
    spring = runs.get("portrait-eisac-damped_spring")
    if spring is not None:
        s = json.loads((spring / "summary.json").read_text())
        lines += ["", f"Portrait, eisac on damped_spring: ε(60 s) = {s['metric_final']:.3g}, "
                      f"planned in {s['plan_seconds']:.2f} s."]
    lines += ["", "| claim | holds here | numbers |", "|---|---|---|"]
    for c in claims:
        nums = ", ".join(f"{k} {v}" for k, v in c["numbers"].items())
        lines.append(f"| {c['claim']} | {'yes' if c['holds'] else '**no**'} | {nums} |")
    if sep:
        lines += ["", "Letter discrimination (ε of the CFEC N path w.r.t. each letter): "
                  + ", ".join(f"{k} at 60 s {v['final']:.3g}, last as close as N at {v['separates']:.2f} s"
                              for k, v in sep.items()) + "."]
    return "\n".join(lines) + "\n"


def reproduce(out: str | Path, duration: float = 60.0, cells=None, robot: str = "canvas",
              progress: Callable[[str], None] | None = None) -> Path:
    """Run the grid into ``out/runs/<cell>`` and write the figures, table.md and claims.json."""
    out = Path(out)
    cells = GRID if cells is None else cells
    runs: dict[str, Path] = {}
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    for cell in cells:
        if progress:
            progress(cell.key)
        t0 = time.perf_counter()
        res = draw(robot, controller=cell.controller, dynamics=cell.dynamics, duration=duration,
                   out=runs_dir / cell.key, **IMAGES[cell.image])
        runs[cell.key] = res.out
        if progress:
            progress(f"{cell.key}: ε = {res.summary['metric_final']:.3g} in {time.perf_counter() - t0:.1f} s")
    claims = check_claims(runs)
    sep = {}
    n_run = runs.get("N-cfec-single_integrator")
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    for img in IMAGES:
        drawn = False
        for dyn in DYNAMICS:
            if any(f"{img}-{c}-{dyn}" in runs for c in CONTROLLERS):
                _save(figs / f"{img}_{dyn}.png", lambda p, i=img, d=dyn: _grid_figure(p, runs, i, d))
                drawn = True
        if drawn:
            _save(figs / f"metric_{img}.png", lambda p, i=img: _metric_figure(p, runs, i))
    if n_run is not None:
        times, dist = letter_distances(n_run)
        sep = {k: {"final": float(d[-1]), "separates": separation_time(times, dist, "N", k)}
               for k, d in dist.items() if k != "N"}
        _save(figs / "letters.png", lambda p: _letters_figure(p, times, dist))
    spring = runs.get("portrait-eisac-damped_spring")
    if spring is not None:
        t, xy, s = _path(spring)
        size = (s["canvas"]["width"], s["canvas"]["height"])
        ink = render.ink(xy, size, s["pen_width"], 360)
        _save(figs / "portrait_damped_spring.png", lambda p: cv2.imwrite(str(p), ink))
    _save(out / "table.md", lambda p: p.write_text(_table(runs, claims, sep)))
    _save(out / "claims.json", lambda p: p.write_text(json.dumps({"claims": claims, "letters": sep}, indent=2) + "\n"))
    return out


def _save(path: Path, writer) -> None:
    """Write through a temporary name, then rename: no half-written figure or table."""
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    writer(tmp)
    os.replace(tmp, path)
