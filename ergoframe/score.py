"""The scorecard: how close a drawing is to the image it was drawn from, whoever drew it.

The paper uses the ergodic metric to assess drawings that were not made by ergodic control
(its comparison with Paul the robot). The scorecard does that for any drawing — an ergoframe
run, an SVG, a G-code file or a raster image (a scan, ``ink.png``, another program's output)
— and adds perceptual numbers judged against the *original* image as the user gave it, and
what the drawing costs in ink and time.

Every drawing becomes a :class:`Drawing` in a canvas frame (metres, origin bottom-left, y up;
docs/design.md §2) and is scored from its *ink*: the pen-down strokes rendered with the pen
width (``ergoframe.render.ink``), or the raster itself. Both images are placed on the canvas
the way targets are: fitted keeping the aspect ratio, centred, white paper around.

Numbers (keys of :func:`scorecard`):

- ``metric``: ε = Σ Λ_k (c_k − φ_k)² at K = ``coefficients`` per axis, with c_k the cosine
  coefficients of the ink taken as a density and φ_k those of the target density (the image
  after the contrast step, as every planner sees it). ``metric_uniform`` is ε of perfectly
  uniform ink, ``metric_ratio`` = ε / ``metric_uniform`` (scale-free: below 1 is better than
  uniform ink). Ink, not the pen's time density (summary.json's ``metric_final``), because
  the ink is what any drawing has and pen-up travel leaves none.
- ``ssim_64``, ``tone_correlation_64``: tones at 64 px wide (see :func:`tone_ssim`).
- ``structure_256``: features at 256 px wide (see :func:`structure_correlation`).
- ink: ``pen_down_length_m``, ``pen_up_length_m``, ``total_length_m``, ``strokes``,
  ``pen_lifts``, ``ink_coverage`` (pen-down length × pen width ÷ canvas area),
  ``ink_fraction`` (share of ink pixels darker than mid-grey) and ``robot_seconds`` (the time
  to draw on a robot, when the caller or the run gives it). Lengths are None for a raster.
"""
from __future__ import annotations

import importlib
import json
import math
import re
import xml.parsers.expat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from . import registry, render
from .basis import Basis
from .errors import InputError, UsageError, param
from .target import Target, load_image

__all__ = ["Drawing", "Score", "Scorecard", "score", "scorecard", "score_file", "seconds_on", "json_line", "tone_ssim", "structure_correlation",
           "fit_to_canvas", "read_drawing", "read_run", "read_svg", "read_gcode", "read_raster",
           "GCODE_SUFFIXES"]

TONE_WIDTH_PX = 64
STRUCTURE_WIDTH_PX = 256
STRUCTURE_SIGMAS = (1.0, 4.0)  # band-pass (difference of Gaussians) at 256 px wide, pixels
DEFAULT_PEN_WIDTH = 0.0004  # a 0.4 mm fineliner, when a file does not say
GCODE_SUFFIXES = (".gcode", ".nc", ".ngc", ".gc", ".g", ".tap")


# -- the drawing -------------------------------------------------------------------------------
@dataclass
class Drawing:
    """A drawing on a canvas of ``size`` = (Lx, Ly) metres.

    ``strokes``: pen-down polylines (n × 2, canvas metres), when the drawing is vector;
    ``raster``: a grey image in [0, 1] (row 0 at the top, white paper = 1) covering the whole
    canvas, when that is all there is. ``pen_up_length_m`` is the pen-up travel when known,
    ``seconds`` the drawing time the source recorded (a run's executed time or a plotter's
    estimate)."""

    size: tuple[float, float]
    pen_width: float | None = None
    strokes: list[np.ndarray] | None = None
    raster: np.ndarray | None = None
    pen_up_length_m: float | None = None
    seconds: float | None = None
    source: str = ""
    notes: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_path(cls, t, xy, pen_down, size, pen_width: float, source: str = "path") -> "Drawing":
        """A timed pen path (t, xy at each sample; ``pen_down`` per sample, or None for one
        stroke): the strokes are its pen-down runs, as ``render.ink`` draws them."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        t = np.asarray(t, dtype=float)
        if pen_down is None:
            down = np.ones(len(xy), bool)
        else:
            down = np.asarray(pen_down, dtype=bool)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], down.astype(np.int8), [0]])))
        strokes = [xy[a:b] for a, b in zip(edges[::2], edges[1::2])]
        seg = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(0)
        inside = down[1:] & down[:-1] if len(xy) > 1 else np.zeros(0, bool)
        # every segment not inside a stroke is pen-up travel
        up = float(seg[~inside].sum())
        seconds = float(t[-1] - t[0]) if len(t) > 1 else None
        return cls(size=_size(size), pen_width=float(pen_width), strokes=strokes, pen_up_length_m=up,
                   seconds=seconds, source=source)

    @property
    def is_vector(self) -> bool:
        return self.strokes is not None

    def ink(self, width_px: int | None = None) -> np.ndarray:
        """The drawing as uint8 grey ink on white (row 0 at the top), ``width_px`` wide
        (vector default: the pen about two pixels wide, 512–2048 px)."""
        Lx, Ly = self.size
        if self.raster is not None:
            g = self.raster
            if width_px is not None and width_px != g.shape[1]:
                h = max(1, round(width_px * Ly / Lx))
                g = cv2.resize(g.astype(np.float32), (width_px, h), interpolation=cv2.INTER_AREA)
            return np.round(255 * np.clip(g, 0, 1)).astype(np.uint8)
        pw = self.pen_width or DEFAULT_PEN_WIDTH
        strokes = [s for s in (self.strokes or []) if len(s)]
        if not strokes:
            W = width_px or render.drawing_width_px(self.size, pw)
            return np.full((max(1, round(W * Ly / Lx)), W), 255, np.uint8)
        # one path with a pen-up sample between strokes, so render.ink draws each run apart
        xy = np.vstack([np.vstack([s, s[-1:]]) for s in strokes])
        down = np.concatenate([np.r_[np.ones(len(s), bool), False] for s in strokes])
        return render.ink(xy, self.size, pw, width_px, pen_down=down)

    def lengths(self) -> dict[str, Any]:
        if self.strokes is None:
            return {"pen_down_length_m": None, "pen_up_length_m": None, "total_length_m": None,
                    "strokes": None, "pen_lifts": None, "ink_coverage": None}
        strokes = [s for s in self.strokes if len(s)]
        down = float(sum(np.hypot(*np.diff(s, axis=0).T).sum() for s in strokes if len(s) > 1))
        up = self.pen_up_length_m
        if up is None and strokes:  # travel between consecutive strokes, straight
            up = float(sum(np.hypot(*(b[0] - a[-1])) for a, b in zip(strokes[:-1], strokes[1:])))
        area = self.size[0] * self.size[1]
        up = None if up is None else float(up)
        return {
            "pen_down_length_m": down,
            "pen_up_length_m": up,
            "total_length_m": down + (up or 0.0),
            "strokes": len(strokes),
            "pen_lifts": max(0, len(strokes) - 1),
            "ink_coverage": down * (self.pen_width or DEFAULT_PEN_WIDTH) / area,
        }


def _size(size) -> tuple[float, float]:
    Lx, Ly = (float(v) for v in size)
    if not (np.isfinite(Lx) and np.isfinite(Ly) and Lx > 0 and Ly > 0):
        raise UsageError(f"the canvas size must be two lengths > 0 in metres; got {size!r}")
    return Lx, Ly


# -- perceptual numbers ------------------------------------------------------------------------
def fit_to_canvas(grey: np.ndarray, size, width_px: int) -> np.ndarray:
    """The grey image (row 0 at the top) fitted into a ``width_px``-wide grid covering the
    canvas, keeping its aspect ratio, centred, white around — as targets are placed — but
    with its tones as given (no contrast step)."""
    Lx, Ly = size
    W = int(width_px)
    H = max(1, round(W * Ly / Lx))
    g = np.asarray(grey, dtype=np.float32)
    f = min(W / g.shape[1], H / g.shape[0])
    w, h = max(1, round(g.shape[1] * f)), max(1, round(g.shape[0] * f))
    fitted = cv2.resize(g, (w, h), interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_CUBIC)
    out = np.ones((H, W), np.float32)
    x0, y0 = (W - w) // 2, (H - h) // 2
    out[y0 : y0 + h, x0 : x0 + w] = np.clip(fitted, 0, 1)
    return out


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    a = a.ravel().astype(float) - a.mean()
    b = b.ravel().astype(float) - b.mean()
    den = float(np.linalg.norm(a) * np.linalg.norm(b))
    return float(a @ b / den) if den > 0 else 0.0


SSIM_SIGMA = 1.5
SSIM_TRUNCATE = 3.5  # Gaussian window radius in σ, as scikit-image's


def tone_ssim(drawing_tone: np.ndarray, original_tone: np.ndarray) -> float:
    """SSIM (Wang et al. 2004) of two grey images at the tone scale (64 px wide): the drawing's
    ink averaged over each pixel against the original image. Gaussian window σ = 1.5 px,
    data range 1, population covariances, mean over the pixels a whole window covers — the
    numbers of scikit-image's ``structural_similarity(..., gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False, data_range=1)`` (tests/test_score.py checks), computed with
    OpenCV so a run does not pay scikit-image's import (~0.3 s).

    Captures: whether light and dark fall where the original has them — mean tone, contrast
    and their local correlation over windows of ~10 % of the width. Does not capture: detail
    finer than ~1.5 % of the width (eyes become a few pixels), nor the line quality. It is
    sensitive to the absolute amount of ink: a drawing that renders the right shapes in
    lighter tones than the photograph (any pen drawing of a dark photograph) scores lower for
    that alone, so compare drawings of the same image made with similar amounts of ink."""
    x = np.asarray(drawing_tone, np.float64)
    y = np.asarray(original_tone, np.float64)
    r = int(SSIM_TRUNCATE * SSIM_SIGMA + 0.5)
    if min(x.shape) < 2 * r + 1:
        raise UsageError(f"SSIM needs images at least {2 * r + 1} px on each side; got {x.shape}")

    def blur(a):
        return cv2.GaussianBlur(a, (2 * r + 1, 2 * r + 1), SSIM_SIGMA, borderType=cv2.BORDER_REFLECT)

    ux, uy = blur(x), blur(y)
    vx, vy, vxy = blur(x * x) - ux * ux, blur(y * y) - uy * uy, blur(x * y) - ux * uy
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    S = (2 * ux * uy + c1) * (2 * vxy + c2) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
    return float(S[r:-r, r:-r].mean())


def structure_correlation(drawing_grey: np.ndarray, original_grey: np.ndarray,
                          sigmas: tuple[float, float] = STRUCTURE_SIGMAS) -> float:
    """Pearson correlation of the two images band-pass filtered by a difference of Gaussians
    (σ = 1 and 4 px at 256 px wide, i.e. features ~0.5–3 % of the width: eyes, mouths, edges,
    letter strokes).

    Captures: whether the drawing has its edges and small dark features where the original
    has them, independent of overall tone and ink amount (the band-pass removes both).
    Does not capture: large-scale tone (a drawing with only outlines can score high), texture
    finer than a pixel at 256 px (hatching at sub-millimetre spacing is averaged out, which is
    intended), or shifts: a feature drawn a few pixels off counts as missing."""
    s1, s2 = sigmas

    def band(g):
        g = g.astype(np.float32)
        return cv2.GaussianBlur(g, (0, 0), s1) - cv2.GaussianBlur(g, (0, 0), s2)

    return _pearson(band(drawing_grey), band(original_grey))


# -- the scorecard as summary.json keeps it ---------------------------------------------------
def _q(description: str, unit: str, default=..., **kw):
    return Field(default, description=f"{description} [{unit}]", **kw)


class Scorecard(BaseModel):
    """summary.json's ``scorecard``: the run's drawing (its executed pen path, as ink) scored
    against the image the user gave; the keys of :func:`scorecard` a run adds (the canvas
    and pen width are summary.json's own keys). What each number does and does not capture:
    docs/compare.md."""

    model_config = ConfigDict(extra="allow")

    target: str = _q("what the drawing was scored against: the original image as the user gave it (the "
                     "run's source), or 'target.png' (the processed target) when the original could not be "
                     "read again (an export whose image has moved)", "-")
    coefficients: int = _q("K per axis at which metric is taken", "1", ge=1)
    metric: float = _q("ε of the ink taken as a density against the target density (not the pen's time "
                       "density: summary.json's metric_final)", "1/m²", ge=0, allow_inf_nan=False)
    metric_uniform: float = _q("ε of perfectly uniform ink, for scale", "1/m²", ge=0, allow_inf_nan=False)
    metric_ratio: float | None = _q("metric / metric_uniform: below 1 is better than uniform ink", "1", ge=0)
    ssim_64: float = _q("SSIM of the ink's tones and the original's at 64 px wide", "1", ge=-1, le=1)
    tone_correlation_64: float = _q("Pearson correlation of the same two 64 px images", "1", ge=-1, le=1)
    structure_256: float = _q("correlation of the two images band-pass filtered at 256 px wide (features "
                              "0.5–3 % of the width: eyes, edges, strokes)", "1", ge=-1, le=1)
    pen_down_length_m: float = _q("length drawn with the pen down", "m", ge=0)
    pen_up_length_m: float = _q("length travelled with the pen up", "m", ge=0)
    total_length_m: float = _q("pen-down plus pen-up length", "m", ge=0)
    strokes: int = _q("pen-down strokes", "1", ge=0)
    pen_lifts: int = _q("pen lifts between strokes (strokes − 1)", "1", ge=0)
    ink_coverage: float = _q("pen-down length × pen width / canvas area", "1", ge=0)
    ink_fraction: float = _q("share of the ink image's pixels darker than mid-grey", "1", ge=0, le=1)
    robot_seconds: float | None = _q("time the robot takes to draw it, pen moves and travel included (the "
                                     "backend's estimate or stream, else the executed path's span)", "s", ge=0)


# -- scoring -----------------------------------------------------------------------------------
@dataclass
class Score:
    """A scored drawing: the scorecard and what it was computed from (for the figure)."""

    card: dict[str, Any]
    basis: Basis
    phik: np.ndarray
    ck: np.ndarray
    ink: np.ndarray
    original: np.ndarray
    drawing: Drawing

    def json_line(self) -> str:
        return json_line(self.card)

    def figure(self, path, title: str | None = None) -> None:
        """The original, both reconstructions φ̂ = Σ φ_k F_k (target) and Σ c_k F_k (the
        drawing's ink) side by side with ε, as the paper's comparison with Paul, and the
        drawing itself."""
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.figure import Figure

        Lx, Ly = self.basis.size
        W = 256
        H = max(1, round(W * Ly / Lx))
        extent = (0, Lx, 0, Ly)
        fig = Figure(figsize=(12, 3.6), dpi=100, layout="constrained")
        axes = fig.subplots(1, 4)
        c = self.card
        panels = [
            (self.original, "gray", "original", (0, 1)),
            (self.basis.reconstruct(self.phik, W, H), "gray_r", f"target φ̂ (K = {self.basis.K})", None),
            (self.basis.reconstruct(self.ck, W, H), "gray_r",
             f"drawing φ̂: ε = {c['metric']:.3g} ({c['metric_ratio']:.2f} × uniform)", None),
            (self.ink, "gray", f"drawing: SSIM {c['ssim_64']:.2f}, structure {c['structure_256']:.2f}", (0, 255)),
        ]
        for ax, (img, cmap, label, lim) in zip(axes, panels):
            kw = {} if lim is None else {"vmin": lim[0], "vmax": lim[1]}
            ax.imshow(img, cmap=cmap, extent=extent, **kw)
            ax.set_title(label, fontsize=9)
            ax.set_xticks([]); ax.set_yticks([])
        if title:
            fig.suptitle(title, fontsize=10)
        fig.savefig(path)


def _original(image) -> tuple[np.ndarray, str]:
    if isinstance(image, (str, Path)):
        return load_image(image), str(image)
    g = np.asarray(image, dtype=float)
    if g.ndim != 2 or min(g.shape) < 2 or not np.isfinite(g).all():
        raise UsageError("the target must be a grey image (2-D, finite, values in [0, 1])")
    return np.clip(g, 0, 1), "array"


def score(drawing: Drawing, image, *, coefficients: int = 50, contrast: str = "auto",
          robot_seconds: float | Callable[[Drawing], float] | None = None, image_source: str | None = None,
          ink: np.ndarray | None = None, target: Target | None = None) -> Score:
    """Score ``drawing`` against ``image`` (a path, or a grey array in [0, 1], as the user gave
    it). ``contrast`` is the step that makes the target density for ε (docs/design.md §2);
    the perceptual numbers use the image as it is. ``robot_seconds``: the time to draw it on
    a robot, a number or a function of the drawing; default the drawing's own record.

    A caller that has them already (a run being written) passes ``image_source`` (what the
    card names as the target), ``ink`` (``drawing.ink()``) and ``target`` (the Target made from
    ``image`` on the drawing's canvas), so nothing is rendered or fitted twice."""
    grey, target_source = _original(image)
    target_source = image_source or target_source
    size = drawing.size
    if not 1 <= int(coefficients) <= 200:
        raise UsageError(f"{param('coefficients')} must be between 1 and 200 per axis; got {coefficients}")
    ink = drawing.ink() if ink is None else ink
    dark = 1.0 - ink.astype(np.float32) / 255.0

    if target is None:
        target = Target.from_grey(grey, size, target_source, contrast)
    basis = Basis(int(coefficients), size)
    H, W = target.density.shape
    tables = basis.grid_tables(W, H)
    phik = _coefficients(target.density, tables)
    ink_grid = cv2.resize(dark, (W, H), interpolation=cv2.INTER_AREA)
    # No ink: c_k = 0, the metric of an empty drawing (worse than any ink, by the k = 0 term).
    ck = _coefficients(ink_grid, tables) if ink_grid.sum() > 0 else np.zeros_like(phik)
    metric = basis.metric(ck, phik)
    # uniform ink: on pixel centres every k > 0 sums to zero once the grid has ≥ K pixels
    uniform = basis.metric(basis.phi_k(np.ones((2 * basis.K, 2 * basis.K))), phik)

    def at(width):
        h = max(1, round(width * size[1] / size[0]))
        return (1.0 - cv2.resize(dark, (width, h), interpolation=cv2.INTER_AREA),
                fit_to_canvas(grey, size, width))

    d64, o64 = at(TONE_WIDTH_PX)
    d256, o256 = at(STRUCTURE_WIDTH_PX)
    if callable(robot_seconds):
        seconds = robot_seconds(drawing)
    else:
        seconds = drawing.seconds if robot_seconds is None else robot_seconds
    card = {
        "drawing": drawing.source,
        "target": target_source,
        "canvas": {"width": size[0], "height": size[1]},
        "pen_width": drawing.pen_width,
        "coefficients": basis.K,
        "metric": metric,
        "metric_uniform": uniform,
        "metric_ratio": metric / uniform if uniform > 0 else None,
        "ssim_64": tone_ssim(d64, o64),
        "tone_correlation_64": _pearson(d64, o64),
        "structure_256": structure_correlation(d256, o256),
        **drawing.lengths(),
        "ink_fraction": float(np.mean(ink < 128)),
        "robot_seconds": None if seconds is None else float(seconds),
    }
    return Score(card=card, basis=basis, phik=phik, ck=ck, ink=ink, original=fit_to_canvas(grey, size, 256),
                 drawing=drawing)


def _coefficients(density: np.ndarray, tables) -> np.ndarray:
    """``Basis.phi_k`` of a pixel grid, in float64 and with the products in the order that
    keeps them BLAS-sized (K × H × W, then K × W × K): ~40× faster at 512 px than
    (Cx @ dᵀ) @ Cyᵀ, the same numbers (tests/test_score.py)."""
    d = np.asarray(density, dtype=np.float64)
    Cx, Cy = tables
    return ((Cy @ d) @ Cx.T).T / d.sum()


def scorecard(drawing: Drawing, image, **kw) -> dict[str, Any]:
    """The scorecard dict of :func:`score` (keys in the module docstring)."""
    return score(drawing, image, **kw).card


def seconds_on(robot, drawing: Drawing) -> float | None:
    """The time ``robot`` (a profile, its name or path) would take to draw ``drawing``: its
    backend's ``estimate_seconds`` of the strokes, placed on the robot's canvas as ``export``
    places a run (uniform scale, centred). None for a raster, or when the backend cannot say."""
    from .profile import build, load_profile

    prof = robot if hasattr(robot, "backend") else load_profile(robot)
    if drawing.strokes is None:
        return None
    backend = build("backend", prof.backend.name, prof)
    size, own = np.asarray(prof.size), np.asarray(drawing.size)
    k = float(min(size / own))
    offset = (size - k * own) / 2
    strokes = [np.clip(np.asarray(q, float) * k + offset, 0.0, size) for q in drawing.strokes if len(q)]
    seconds = backend.estimate_seconds(strokes, prof.size)
    return None if seconds is None else float(seconds)


def score_file(path, image, *, robot=None, coefficients: int = 50) -> Score:
    """Score the drawing at ``path`` (a run directory, an SVG, a G-code file or a raster
    image: :func:`read_drawing`) against ``image``. With ``robot`` (a profile name or path):
    an SVG or G-code file is placed by that profile when its backend writes G-code, a raster
    covers its canvas, ε uses its contrast step, and ``robot_seconds`` is the time that robot
    would take (:func:`seconds_on`; else the drawing's own record)."""
    from .profile import load_profile

    prof = None if robot is None else load_profile(robot)
    placing = None
    if prof is not None and Path(path).suffix.lower() in (".svg", *GCODE_SUFFIXES):
        try:
            _plotter(prof)
            placing = prof
        except UsageError:  # not a plotter: the file's own page (SVG) or its ink's extent (G-code)
            placing = None
    drawing = read_drawing(path, size=None if prof is None else prof.size, profile=placing)
    seconds = None if prof is None else seconds_on(prof, drawing)
    return score(drawing, image, coefficients=coefficients,
                 contrast="auto" if prof is None else prof.draw.contrast,
                 robot_seconds=seconds if seconds is not None else drawing.seconds)


def json_line(card: dict[str, Any]) -> str:
    """One line of JSON for scripts; non-finite numbers become null."""
    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, (float, np.floating)):
            return float(v) if math.isfinite(v) else None
        if isinstance(v, np.integer):
            return int(v)
        return v

    return json.dumps(clean(card), separators=(",", ":"), allow_nan=False)


# -- readers -------------------------------------------------------------------------------------
def read_drawing(path, *, size=None, pen_width: float | None = None, profile=None, **kw) -> Drawing:
    """Any drawing by what the path is: a run directory, an SVG, a G-code file (by suffix:
    ``GCODE_SUFFIXES``) or else a raster image."""
    p = Path(path)
    if p.is_dir():
        return read_run(p)
    if not p.is_file():
        raise InputError(f"{p}: no such file or run directory")
    suffix = p.suffix.lower()
    if suffix == ".svg":
        return read_svg(p, pen_width=pen_width, profile=profile, **kw)
    if suffix in GCODE_SUFFIXES:
        return read_gcode(p, pen_width=pen_width, profile=profile, **kw)
    return read_raster(p, size=size)


def read_run(run_dir) -> Drawing:
    """An ergoframe run directory: the executed path in trajectory.csv (its ``pen`` column
    when the plan lifts the pen), the canvas and pen width from summary.json; ``seconds`` is
    the run's time on the robot (its scorecard's ``robot_seconds``; in older runs the plotter's
    ``plot_seconds``), else the executed time."""
    d = Path(run_dir)
    traj, summ = d / "trajectory.csv", d / "summary.json"
    for f in (traj, summ):
        if not f.is_file():
            raise InputError(f"{d}: no {f.name}, so this is not a complete ergoframe run directory")
    try:
        summary = json.loads(summ.read_text())
        size = (float(summary["canvas"]["width"]), float(summary["canvas"]["height"]))
        pen_width = float(summary["pen_width"])
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{summ}: no canvas size and pen width in it ({type(exc).__name__}: {exc})") from None
    try:
        with open(traj) as f:
            head = f.readline().strip().split(",")
        data = np.loadtxt(traj, delimiter=",", skiprows=1, ndmin=2)
    except (ValueError, OSError) as exc:
        raise InputError(f"{traj}: not a numeric CSV with a header row ({exc})") from None
    cols = {h: data[:, i] for i, h in enumerate(head) if i < data.shape[1]}
    if not {"t", "x", "y"} <= set(cols):
        raise InputError(f"{traj}: needs columns t, x, y; found {', '.join(head)}")
    pen = cols["pen"] > 0.5 if "pen" in cols else None
    drawing = Drawing.from_path(cols["t"], np.column_stack([cols["x"], cols["y"]]), pen, size, pen_width,
                                source=str(d))
    card = summary.get("scorecard") if isinstance(summary.get("scorecard"), dict) else {}
    if isinstance(card.get("robot_seconds"), (int, float)):
        drawing.seconds = float(card["robot_seconds"])
    elif isinstance(summary.get("plot_seconds"), (int, float)):  # a run written before the scorecard
        drawing.seconds = float(summary["plot_seconds"])
    drawing.notes["summary_source"] = summary.get("source")
    return drawing


def read_raster(path, *, size=None, paper: bool = True) -> Drawing:
    """A picture of a drawing (a scan, a photo of paper, ``ink.png``, another program's
    output), covering the canvas. ``size`` (metres) matters only for ε's scale; without it
    the canvas is nominally 1 m wide. ``paper``: make the paper white (the 95th percentile
    of a light image becomes 1), so a grey scan is not read as ink all over."""
    g = load_image(path)
    if paper:
        level = float(np.percentile(g, 95))
        if level >= 0.5:
            g = np.clip(g / level, 0.0, 1.0)
    H, W = g.shape
    sz = _size(size) if size is not None else (1.0, H / W)
    return Drawing(size=sz, raster=g.astype(np.float32), source=str(path),
                   notes={"size": "given" if size is not None else "nominal: 1 m wide"})


# -- SVG -----------------------------------------------------------------------------------------
_UNITS_M = {"": 0.0254 / 96, "px": 0.0254 / 96, "mm": 1e-3, "cm": 1e-2, "in": 0.0254, "pt": 0.0254 / 72,
            "pc": 0.0254 / 6, "m": 1.0}
_LENGTH = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([a-z%]*)\s*$")
_PATH_TOKEN = re.compile(r"[MmZzLlHhVvCcSsQqTtAa]|[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[\s,]+")
_SKIP = {"defs", "clipPath", "mask", "symbol", "marker", "pattern", "metadata", "title", "desc", "style",
         "script", "linearGradient", "radialGradient", "filter", "text"}


def _length_m(value: str, where: str) -> float:
    m = _LENGTH.match(value or "")
    if not m or m.group(2) not in _UNITS_M:
        raise InputError(f"{where}: cannot read the length {value!r} (a number with px, mm, cm, in, pt or pc)")
    return float(m.group(1)) * _UNITS_M[m.group(2)]


def _style(attrs: dict) -> dict:
    out = {}
    for part in attrs.get("style", "").split(";"):
        if ":" in part:
            k, v = part.split(":", 1)
            out[k.strip()] = v.strip()
    return {**{k: v for k, v in attrs.items() if k in ("stroke", "stroke-width", "display", "visibility")}, **out}


def _points_d(points: str, closed: bool) -> str:
    """Path data for a polyline's or polygon's ``points``: pairs of numbers, nothing else."""
    parts = [v for v in re.split(r"[\s,]+", points.strip()) if v]
    if len(parts) % 2:
        raise ValueError(f"points has an odd count of numbers ({len(parts)})")
    xy = [float(v) for v in parts]
    if not xy:
        return ""
    d = "M" + " L".join(f"{x},{y}" for x, y in zip(xy[::2], xy[1::2]))
    return d + " Z" if closed else d


def read_svg(path, *, pen_width: float | None = None, frame=None, profile=None,
             tolerance_m: float = 1e-4) -> Drawing:
    """An SVG drawing: every ``path``, ``polyline``, ``polygon``, ``line``, ``rect``,
    ``circle`` and ``ellipse`` that is drawn (not in ``defs``, not ``display:none``, not
    ``stroke:none``) becomes strokes, one per subpath, curves flattened within
    ``tolerance_m``; group and element transforms apply. The canvas is the page (the
    ``viewBox``, or ``width``/``height``), or ``frame`` = (x, y, w, h) in user units, or the
    canvas of a plotter ``profile`` on its paper (the SVG a gcode run writes: millimetres, the
    bed as the page). The pen width is ``pen_width``, else the profile's, else the first stroke
    width found, else 0.4 mm.

    A file that is not well-formed XML, or a malformed ``d``, ``points`` or transform, is an
    InputError naming the file and the line."""
    from svgpathtools import parse_path
    from svgpathtools.parser import parse_transform
    from svgpathtools.svg_to_paths import ellipse2pathd, rect2pathd

    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    parser = xml.parsers.expat.ParserCreate()
    root: dict = {}
    stack: list[tuple[np.ndarray, dict, bool]] = [(np.eye(3), {}, False)]
    found: list[tuple[str, dict, np.ndarray, dict, int]] = []

    def start(name, attrs):
        line = parser.CurrentLineNumber
        tag = name.rsplit(":", 1)[-1]
        M, inherited, skip = stack[-1]
        if not root:
            if tag != "svg":
                raise InputError(f"{path}: line {line}: the root element is <{name}>, not <svg>")
            root.update(attrs, line=line)
        style = {**inherited, **_style(attrs)}
        hidden = skip or tag in _SKIP or style.get("display") == "none" or style.get("visibility") == "hidden"
        if "transform" in attrs:
            try:
                M = M @ parse_transform(attrs["transform"])
            except Exception as exc:
                raise InputError(f"{path}: line {line}: cannot read transform {attrs['transform']!r} "
                                 f"({type(exc).__name__})") from None
        stack.append((M, style, hidden))
        if not hidden and tag in ("path", "polyline", "polygon", "line", "rect", "circle", "ellipse"):
            if style.get("stroke", "black") != "none":
                found.append((tag, dict(attrs), M, style, line))

    def end(name):
        stack.pop()

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        parser.Parse(data, True)
    except xml.parsers.expat.ExpatError as exc:
        raise InputError(f"{path}: line {exc.lineno}: not well-formed XML ({xml.parsers.expat.errors.messages[exc.code]})") from None
    if not root:
        raise InputError(f"{path}: line 1: no <svg> element")

    where = f"{path}: line {root['line']}"
    vb = root.get("viewBox")
    if vb:
        try:
            vx, vy, vw, vh = (float(v) for v in re.split(r"[\s,]+", vb.strip()))
        except ValueError:
            raise InputError(f"{where}: cannot read viewBox {vb!r} (four numbers)") from None
    else:
        vx = vy = 0.0
        vw = _length_m(root.get("width", ""), where) / _UNITS_M["px"] if "width" in root else None
        vh = _length_m(root.get("height", ""), where) / _UNITS_M["px"] if "height" in root else None
        if vw is None or vh is None:
            raise InputError(f"{where}: the <svg> has neither a viewBox nor width and height, so the page is unknown")
    if vw <= 0 or vh <= 0:
        raise InputError(f"{where}: the page (viewBox {vb!r}) has no area")
    # metres per user unit, from width (or height) over the viewBox
    if "width" in root and not root["width"].strip().endswith("%"):
        m_per_unit = _length_m(root["width"], where) / vw
    elif "height" in root and not root["height"].strip().endswith("%"):
        m_per_unit = _length_m(root["height"], where) / vh
    else:
        m_per_unit = _UNITS_M["px"]
    if profile is not None and frame is None:
        prof, (params, placement) = _plotter(profile)
        _, to_paper = placement(params, prof.size)
        mm = {"mm": 1.0, "in": 25.4}[params.units] * 1e-3 / m_per_unit  # user units per machine unit
        sx, sy = to_paper[0, 0] * prof.size[0], to_paper[1, 1] * prof.size[1]
        paper_h = params.paper[1]
        frame = (to_paper[0, 2] * mm, (paper_h - to_paper[1, 2] - sy) * mm, sx * mm, sy * mm)
        pen_width = prof.pen.width if pen_width is None else pen_width
    fx, fy, fw, fh = (vx, vy, vw, vh) if frame is None else (float(v) for v in frame)
    size = (fw * m_per_unit, fh * m_per_unit)
    tol_units = tolerance_m / m_per_unit

    strokes: list[np.ndarray] = []
    width_found = None
    for tag, attrs, M, style, line in found:
        try:
            if tag == "path":
                d = attrs.get("d", "")
                junk = _PATH_TOKEN.sub(" ", d).strip()
                if junk:  # svgpathtools skips what it cannot read; a drawing must not lose strokes
                    raise ValueError(f"unexpected {junk[:20]!r} in the path data")
            elif tag in ("polyline", "polygon"):
                d = _points_d(attrs.get("points", ""), closed=tag == "polygon")
            elif tag == "line":
                x1, y1, x2, y2 = (float(attrs.get(k, 0)) for k in ("x1", "y1", "x2", "y2"))
                d = f"M{x1},{y1} L{x2},{y2}"
            elif tag == "rect":
                d = rect2pathd(attrs)
            else:
                d = ellipse2pathd(attrs)
            p = parse_path(d) if d.strip() else []
        except Exception as exc:
            first = (str(exc).splitlines() or [type(exc).__name__])[0][:120]
            raise InputError(f"{path}: line {line}: cannot read the <{tag}> ({first})") from None
        if width_found is None and "stroke-width" in style:
            try:
                width_found = _length_m(style["stroke-width"], f"{path}: line {line}") / _UNITS_M["px"] \
                    * abs(np.linalg.det(M[:2, :2])) ** 0.5
            except InputError:
                pass
        for sub in (p.continuous_subpaths() if len(p) else []):
            pts = [sub[0].start]
            for seg in sub:
                if type(seg).__name__ == "Line":
                    pts.append(seg.end)
                else:
                    n = max(2, int(math.ceil(seg.length(error=1e-4) / max(tol_units, 1e-12))))
                    pts.extend(seg.point(t) for t in np.linspace(0, 1, n + 1)[1:])
            z = np.array(pts, dtype=complex)
            xy = np.column_stack([z.real, z.imag, np.ones(len(z))]) @ M.T
            u = (xy[:, 0] - fx) * m_per_unit
            v = size[1] - (xy[:, 1] - fy) * m_per_unit  # SVG y runs down
            strokes.append(np.column_stack([u, v]))
    if pen_width is None:
        pen_width = width_found * m_per_unit if width_found else DEFAULT_PEN_WIDTH
    return Drawing(size=size, pen_width=float(pen_width), strokes=strokes, source=str(path),
                   notes={"elements": len(found)})


# -- G-code --------------------------------------------------------------------------------------
_WORD = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+))")


def _gcode_words(raw: str, path: Path, n: int) -> list[tuple[str, float]]:
    """The words of one line, comments (``;…`` and ``(…)``), line numbers and Marlin
    checksums dropped; anything else that is not a letter and a number is an error."""
    text = raw.split(";", 1)[0]
    while "(" in text:
        a = text.index("(")
        b = text.find(")", a)
        if b < 0:
            raise InputError(f"{path}: line {n}: a comment '(' is not closed")
        text = text[:a] + " " + text[b + 1 :]
    if ")" in text:
        raise InputError(f"{path}: line {n}: ')' without '('")
    text = text.split("*", 1)[0].strip()
    words, pos = [], 0
    for m in _WORD.finditer(text):
        if text[pos : m.start()].strip():
            break
        words.append((m.group(1).upper(), float(m.group(2))))
        pos = m.end()
    if text[pos:].strip():
        raise InputError(f"{path}: line {n}: cannot read {text[pos:].strip()[:30]!r} "
                         f"(G-code words are a letter and a number)")
    return words


def _plotter(profile):
    """(profile, (backend params, machine_transform)) of a robot profile whose backend writes
    G-code: its module's ``machine_transform(params, size)`` places the canvas on the bed."""
    from .profile import load_profile

    prof = profile if hasattr(profile, "backend") else load_profile(profile)
    backend = registry.load("backend", prof.backend.name)
    placement = getattr(importlib.import_module(backend.__module__), "machine_transform", None)
    fields = getattr(backend.Params, "model_fields", {})
    if placement is None or not {"pen_up", "pen_down", "units"} <= set(fields):
        raise UsageError(f"profile '{prof.name}' drives backend '{prof.backend.name}', which does not "
                         "write G-code (no pen_up/pen_down lines, no machine_transform)")
    return prof, (backend.Params(**prof.backend.params), placement)


def read_gcode(path, *, profile=None, pen: str = "auto", z_down: float | None = None,
               pen_width: float | None = None, frame=None) -> Drawing:
    """A pen-plotter G-code file: G0/G1 moves with X/Y (G90/G91, G20/G21), the pen lowered
    and lifted by the file's dialect.

    ``pen``: ``servo`` (M3/M4 lower, M5 lifts; grbl-servo, robots/plotter.yaml), ``z`` (the pen
    is down while Z ≤ ``z_down``, default halfway between the lowest and highest Z in the file;
    robots/marlin_plotter.yaml), ``g1`` (G1 draws, G0 travels), or ``auto``: servo if the file
    has M3/M4/M5, else z if it moves Z, else g1. With a ``profile`` (a gcode-backend robot
    profile, or its name) its pen_down/pen_up command lines set the pen, its canvas is the
    frame (the backend's canvas-to-machine placement, its module's ``machine_transform``,
    inverted) and its pen width is used.
    Without one, the frame is ``frame`` = (x, y, w, h) in machine units, else the bounding box
    of the pen-down moves (right only if the drawing reaches its canvas's edges).

    A line that is not G-code is an InputError naming the file and the line."""
    path = Path(path)
    try:
        lines = path.read_text(errors="strict").splitlines()
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a text file ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    parsed = [_gcode_words(raw, path, i + 1) for i, raw in enumerate(lines)]

    prof = prof_params = None
    if profile is not None:
        prof, prof_params = _plotter(profile)
        down_lines = {" ".join(s.split()).upper() for s in prof_params[0].pen_down}
        up_lines = {" ".join(s.split()).upper() for s in prof_params[0].pen_up}
        pen_width = prof.pen.width if pen_width is None else pen_width
    codes = {(w, v) for ws in parsed for w, v in ws if w in "GM"}
    zs = [v for ws in parsed for w, v in ws if w == "Z"]
    mode = pen
    if prof_params is not None:
        mode = "profile"
    elif pen == "auto":
        mode = "servo" if codes & {("M", 3), ("M", 4), ("M", 5)} else ("z" if zs else "g1")
    elif pen not in ("servo", "z", "g1"):
        raise UsageError(f"pen must be auto, servo, z or g1; got {pen!r}")
    if mode == "z" and z_down is None:
        if not zs:
            raise InputError(f"{path}: pen 'z' but the file never moves Z")
        z_down = 0.5 * (min(zs) + max(zs))

    mm = 1.0  # millimetres per file unit (G21; G20: 25.4)
    absolute = True
    x = y = z = 0.0  # x, y in millimetres, z in file units
    down = False
    motion = None
    strokes: list[list[tuple[float, float]]] = []
    cur: list[tuple[float, float]] | None = None  # the stroke being drawn
    travel = 0.0
    for n, (raw, words) in enumerate(zip(lines, parsed), start=1):
        if not words:
            continue
        if mode == "profile":
            key = " ".join(raw.split(";", 1)[0].split()).upper()
            if key in down_lines or key in up_lines:
                down = key in down_lines
                if not down:
                    cur = None
                continue
        letters = dict(words)
        for w, v in words:
            if w == "G":
                g = round(v, 1)
                if g in (0, 1):
                    motion = int(g)
                elif g in (2, 3):
                    raise InputError(f"{path}: line {n}: arcs (G{int(g)}) are not supported; "
                                     "flatten them to G1 moves")
                elif g == 20:
                    mm = 25.4
                elif g == 21:
                    mm = 1.0
                elif g == 90:
                    absolute = True
                elif g == 91:
                    absolute = False
                elif g == 92:
                    raise InputError(f"{path}: line {n}: G92 (set position) is not supported")
            elif w == "M" and mode == "servo":
                if v in (3, 4):
                    down = letters.get("S", 1.0) != 0
                elif v == 5:
                    down = False
                    cur = None
        if not any(w in letters for w in "XYZ"):
            continue
        if motion is None:
            raise InputError(f"{path}: line {n}: a move before any G0 or G1")
        nx = x if "X" not in letters else (letters["X"] * mm + (0.0 if absolute else x))
        ny = y if "Y" not in letters else (letters["Y"] * mm + (0.0 if absolute else y))
        if "Z" in letters:
            z = letters["Z"] + (0.0 if absolute else z)
        if mode == "z":
            down = z <= z_down
        drawing_now = motion == 1 if mode == "g1" else down
        if drawing_now and (nx, ny) != (x, y):
            if cur is None:
                cur = [(x, y)]
                strokes.append(cur)
            cur.append((nx, ny))
        elif not drawing_now:
            travel += math.hypot(nx - x, ny - y)
            cur = None
        x, y = nx, ny
    return _gcode_drawing(path, strokes, travel, prof_params, prof, frame, pen_width, mode)


def _gcode_drawing(path, strokes, travel_mm, params, prof, frame, pen_width, mode) -> Drawing:
    """Machine millimetres → the canvas frame (metres, y up)."""
    polys = [np.array(s, dtype=float) for s in strokes if len(s) > 1]
    if params is not None:
        params, placement = params
        size = prof.size
        A, _ = placement(params, size)
        inv = np.linalg.inv(A)
        per_unit = {"mm": 1.0, "in": 25.4}[params.units]
        polys = [(p / per_unit) @ inv[:2, :2].T + inv[:2, 2] for p in polys]
        travel = travel_mm / per_unit * abs(np.linalg.det(inv[:2, :2])) ** 0.5
    else:
        if frame is not None:
            fx, fy, fw, fh = (float(v) for v in frame)
        elif polys:
            allp = np.vstack(polys)
            (fx, fy), (x1, y1) = allp.min(axis=0), allp.max(axis=0)
            fw, fh = max(x1 - fx, 1e-3), max(y1 - fy, 1e-3)
        else:
            raise InputError(f"{path}: no pen-down moves, and no frame or profile to place the page")
        size = (fw * 1e-3, fh * 1e-3)
        polys = [(p - [fx, fy]) * 1e-3 for p in polys]
        travel = travel_mm * 1e-3
    return Drawing(size=_size(size), pen_width=float(pen_width or DEFAULT_PEN_WIDTH), strokes=polys,
                   pen_up_length_m=travel, source=str(path),
                   notes={"pen": mode, "frame": "profile" if params is not None else ("given" if frame else "ink bounding box")})
