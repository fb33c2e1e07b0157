"""Several pens, one picture: a colour image drawn with N pens on one canvas.

The picture is split into one *separation* per pen: how much of that pen's ink each spot of
the canvas needs (a coverage a_i in [0, 1]). Inks are treated as subtractive filters: pen i
absorbs α_i = 1 − its RGB colour, and the picture needs an absorption A = 1 − RGB. The
default split, ``gcr``, is grey-component replacement generalised to any palette: the pens,
darkest first, each take as much of what is still needed as they can without putting more
than that into any channel the ink markedly darkens (``LIMITING``), and what they take is
subtracted before the next pen's turn. For
cyan, magenta, yellow and black this is 100 % GCR: black draws min(C, M, Y), and at every spot
at least one of C, M, Y is left with nothing, so the pens do not pile their inks on the same
places. ``naive`` gives each pen its own share of the picture regardless of the others (cyan
draws all the red the picture lacks, black all its darkness), as a baseline to measure against.

Each pen is then planned on its own, ergodic w.r.t. its separation, by the same controller
and dynamics as ``ergoframe draw``; its time is its share of the duration, in proportion to
the ink it must lay (coverage / pen width). The pens' plans are joined in drawing order into
one plan on one canvas: the run directory is an ordinary run (target.png is where the pens
together spend their time, so ε of the whole path is that of the joined drawing), with
``plan_info.pens`` giving each pen's sample range, colour and width, a ``pen_index`` column in
trajectory.csv and the colour preview ``drawing_pens.png``. A backend that can change pens
(its class sets ``pen_changes = True``: gcode, canvas) draws each pen as its own layer.
"""
from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import cv2
import numpy as np

from . import registry
from .basis import Basis
from .errors import IncompatibleError, PlanningError, UsageError, param
from .ink import ComputedObserver, Pen as InkPen
from .interfaces import Job, Plan, Problem
from .profile import MAX_SEED, PenSpec, Profile, build
from .render import drawing_width_px, ink
from .run import RunDir, Settings, write_contract
from .target import TARGET_WIDTH_PX, Target, fit_box, load_image, parse_fit, sharpen

__all__ = ["Pen", "PALETTES", "SEPARATIONS", "resolve_pens", "fit_colour", "separate", "stacked_fraction",
           "draw_pens", "pen_ranges", "colour_preview", "drawn_overlap", "changes_pens", "pen_changing_backends"]

# Named palettes, in drawing order.
PALETTES: dict[str, list[tuple[str, str]]] = {
    "cmyk": [("cyan", "#00ffff"), ("magenta", "#ff00ff"), ("yellow", "#ffff00"), ("black", "#000000")],
    "cmy": [("cyan", "#00ffff"), ("magenta", "#ff00ff"), ("yellow", "#ffff00")],
}
SEPARATIONS = ("gcr", "naive")
PENS_HELP = ("Valid pens: cmyk, cmy, profile (the profile's pens: list), or colours separated by commas "
             "(#rrggbb or CSS names, e.g. black,red,#1f77b4)")
MIN_ABSORPTION = 0.05  # a pen lighter than this in every channel leaves no visible ink on white paper
# GCR: a pen takes no more than its channels still need, counting only the channels it darkens
# by at least this share of its strongest one (a real red ink absorbs a little red light too;
# counting that channel would stop it wherever black has already darkened red).
LIMITING = 0.3
MAX_PENS = 16  # as many as a profile's pens: list holds
MIN_SHARE = 0.005  # a pen with less of the drawing's time than this is left out (recorded as skipped)
SEPARATION_PX = TARGET_WIDTH_PX  # the separations are made on the target's grid


@dataclass(frozen=True)
class Pen:
    name: str
    color: str  # #rrggbb
    width: float  # metres

    @property
    def rgb(self) -> np.ndarray:
        return np.array([int(self.color[i : i + 2], 16) for i in (1, 3, 5)], dtype=float) / 255.0

    @property
    def absorption(self) -> np.ndarray:
        return 1.0 - self.rgb


def resolve_pens(spec: str | Sequence[Any], profile: Profile) -> list[Pen]:
    """The pens ``spec`` names (see PENS_HELP; a list of PenSpec-like mappings works too),
    widths defaulting to the profile's pen.width."""
    from pydantic import ValidationError

    from .interfaces import describe_validation

    if isinstance(spec, str):
        key = spec.strip().lower()
        if key == "profile":
            if not profile.pens:
                raise UsageError(f"{param('pens')}: 'profile', but {profile.source or profile.name} has no pens: list. "
                                 f"{PENS_HELP}")
            specs = list(profile.pens)
        elif key in PALETTES:
            specs = [PenSpec(name=n, color=c) for n, c in PALETTES[key]]
        else:
            tokens = [t.strip() for t in spec.split(",", MAX_PENS)]  # at most MAX_PENS + 1: refused below
            if len(tokens) > MAX_PENS:
                raise UsageError(f"{param('pens')}: more than {MAX_PENS} pens; one to {MAX_PENS} are drawn")
            if not spec.strip() or any(not t for t in tokens):
                raise UsageError(f"{param('pens')}: {spec!r} is not a list of pens. {PENS_HELP}")
            specs = []
            for i, tok in enumerate(tokens):
                name = tok if tok[0].isalnum() and all(c.isalnum() or c in " _.-" for c in tok) else f"pen{i + 1}"
                try:
                    specs.append(PenSpec(name=name[:40], color=tok))
                except ValidationError:
                    raise UsageError(f"{param('pens')}: {tok!r} is not a colour or palette. {PENS_HELP}") from None
    else:
        specs = []
        spec = list(spec)[: MAX_PENS + 1]
        for i, item in enumerate(spec):
            try:
                specs.append(item if isinstance(item, PenSpec) else PenSpec.model_validate(item))
            except ValidationError as exc:
                raise UsageError(f"{param('pens')}: {describe_validation(exc, f'pens.{i}', PenSpec)}") from None
    if not 1 <= len(specs) <= MAX_PENS:
        raise UsageError(f"{param('pens')}: {len(specs)} pens; one to {MAX_PENS} are drawn")
    pens, seen = [], set()
    for s in specs:
        name = s.name if s.name not in seen else f"{s.name}-{len(pens) + 1}"
        seen.add(name)
        pen = Pen(name=name, color=s.color, width=float(s.width or profile.pen.width))
        if pen.absorption.max() < MIN_ABSORPTION:
            raise UsageError(f"{param('pens')}: pen '{pen.name}' ({pen.color}) leaves no visible ink on white "
                             "paper; choose a darker colour")
        pens.append(pen)
    return pens


def _stretch(rgb: np.ndarray, mode: str) -> np.ndarray:
    """The contrast step of ergoframe.target.adjust_contrast applied to a colour image: one
    affine map of the levels, judged on its luminance, for all three channels (so hues keep).
    ``clahe`` is local and has no colour counterpart here; it is treated as ``auto``."""
    if mode == "none":
        return rgb
    g = rgb @ np.array([0.299, 0.587, 0.114])
    h, w = g.shape
    b = max(1, round(0.03 * min(h, w)))
    frame = np.concatenate([g[:b].ravel(), g[-b:].ravel(), g[:, :b].ravel(), g[:, -b:].ravel()])
    background = float(np.median(frame))
    white = background if background >= 0.5 else float(np.percentile(g, 99))
    black = float(np.percentile(g, 1))
    if white - black < 1.0 / 255:
        return rgb
    return np.clip((rgb - black) / (white - black), 0.0, 1.0)


def fit_colour(rgb: np.ndarray, size: tuple[float, float], contrast: str = "auto", fit: str = "contain",
               width_px: int = SEPARATION_PX, detail: float = 0.0) -> np.ndarray:
    """A colour image placed on the canvas grid as Target.from_grey places a grey one (the
    part ``fit`` selects, contrast step, aspect kept, sharpened by ``detail`` channel by channel,
    centred, white paper around): H × W × 3."""
    r0, r1, c0, c1 = fit_box(rgb.shape[:2], size, fit)
    img = _stretch(np.asarray(rgb, float)[r0:r1, c0:c1], contrast)
    W = int(width_px)
    H = max(1, round(W * size[1] / size[0]))
    f = min(W / img.shape[1], H / img.shape[0])
    w, h = max(1, round(img.shape[1] * f)), max(1, round(img.shape[0] * f))
    if parse_fit(fit)[0] == "cover":
        w, h = W, H
    interp = cv2.INTER_AREA if f < 1 else cv2.INTER_CUBIC
    fitted = sharpen(np.clip(cv2.resize(img.astype(np.float32), (w, h), interpolation=interp), 0.0, 1.0), detail)
    canvas = np.ones((H, W, 3))
    x0, y0 = (W - w) // 2, (H - h) // 2
    canvas[y0 : y0 + h, x0 : x0 + w] = fitted
    return canvas


def separate(rgb: np.ndarray, pens: Sequence[Pen], method: str = "gcr") -> np.ndarray:
    """Coverage of each pen, H × W × N in [0, 1] (see the module docstring)."""
    if method not in SEPARATIONS:
        raise UsageError(f"{param('separation')}: {method!r} is not a separation. Valid: {', '.join(SEPARATIONS)}")
    need = np.clip(1.0 - np.asarray(rgb, float), 0.0, 1.0)
    out = np.zeros(need.shape[:2] + (len(pens),))
    if method == "naive":
        for i, p in enumerate(pens):
            a = p.absorption
            out[..., i] = np.clip(need @ a / (a @ a), 0.0, 1.0)
        return out
    for i in sorted(range(len(pens)), key=lambda j: -pens[j].absorption.sum()):  # darkest first
        a = pens[i].absorption
        ch = a >= LIMITING * a.max()  # the channels this ink darkens markedly
        take = np.clip((need[..., ch] / a[ch]).min(axis=-1), 0.0, 1.0)
        out[..., i] = take
        need = np.clip(need - take[..., None] * a, 0.0, 1.0)
    return out


def stacked_fraction(cover: np.ndarray) -> float:
    """The share of all ink that lies on top of another pen's: Σ(Σ_i a_i − max_i a_i) / Σ Σ_i a_i."""
    total = float(cover.sum())
    return float((cover.sum(axis=-1) - cover.max(axis=-1)).sum() / total) if total > 0 else 0.0


def _quantised(d: np.ndarray) -> np.ndarray:
    """A density scaled to peak 1 and quantised as target.png stores it (Target's convention)."""
    png = np.round(255 * (1 - d / d.max())).astype(np.uint8)
    return 1.0 - png.astype(float) / 255


def pen_ranges(info: dict[str, Any] | None, n: int) -> list[dict[str, Any]]:
    """The pens of a plan (``plan.info['pens']``) with validated sample ranges [first, stop)
    covering 0…n in order; [] when the plan is drawn with one pen. For backends."""
    pens = (info or {}).get("pens") or []
    out, at = [], 0
    for p in pens:
        first, stop = int(p["first"]), int(p["stop"])
        if first != at or stop <= first or stop > n:
            raise ValueError(f"plan_info.pens: pen '{p.get('name')}' covers samples {first}…{stop}, "
                             f"expected to start at {at} within {n}")
        out.append({**p, "first": first, "stop": stop})
        at = stop
    if out and at != n:
        raise ValueError(f"plan_info.pens ends at sample {at}, the plan has {n}")
    return out


def _pen_index(ranges: list[dict[str, Any]], n: int) -> np.ndarray:
    idx = np.zeros(n)
    for i, p in enumerate(ranges):
        idx[p["first"] : p["stop"]] = i
    return idx


def _darkness(xy, size, width, px, down) -> np.ndarray:
    return 1.0 - ink(xy, size, width, px, down).astype(float) / 255.0


def colour_preview(xy: np.ndarray, pen_down: np.ndarray | None, ranges: list[dict[str, Any]],
                   size: tuple[float, float], width_px: int | None = None) -> np.ndarray:
    """The drawing in its inks (BGR uint8, row 0 at the top): each pen's strokes rendered as
    render.ink does, overlapping inks multiplied as filters are."""
    px = width_px or drawing_width_px(size, min(float(p["width"]) for p in ranges))
    out = None
    for p in ranges:
        a, b = p["first"], p["stop"]
        down = None if pen_down is None else pen_down[a:b]
        d = _darkness(xy[a:b], size, float(p["width"]), px, down)
        rgb = Pen(p["name"], p["color"], p["width"]).rgb
        layer = 1.0 - d[..., None] * (1.0 - rgb)
        out = layer if out is None else out * layer
    return np.round(255 * out[..., ::-1]).astype(np.uint8)


def drawn_overlap(xy: np.ndarray, pen_down: np.ndarray | None, ranges: list[dict[str, Any]],
                  size: tuple[float, float], width_px: int = 1024) -> float:
    """Of the paper's inked pixels, the share more than one pen inked (each pen rendered at its
    width, a pixel inked when at least half dark)."""
    count = None
    for p in ranges:
        a, b = p["first"], p["stop"]
        down = None if pen_down is None else pen_down[a:b]
        hit = (_darkness(xy[a:b], size, float(p["width"]), width_px, down) >= 0.5).astype(int)
        count = hit if count is None else count + hit
    inked = int((count >= 1).sum())
    return float((count >= 2).sum() / inked) if inked else 0.0


def _source_rgb(profile: Profile, image, text, sample) -> tuple[np.ndarray, str]:
    from .draw import _choose_source

    if image is not None and text is None and sample is None:
        return load_image(image, colour=True), str(image)
    grey, source = _choose_source(profile, image, text, sample)  # the same checks and messages as one pen
    return np.repeat(grey[..., None], 3, axis=2), source


def changes_pens(backend: str) -> bool:
    """Whether ``backend`` draws plans of several pens (its class sets ``pen_changes``)."""
    return bool(getattr(registry.load("backend", backend), "pen_changes", False))


def pen_changing_backends() -> str:
    """The installed backends that can change pens, as errors name them."""
    able = []
    for other, spec in registry.specs("backend").items():
        try:
            if getattr(spec.load(), "pen_changes", False):
                able.append(other)
        except Exception:  # a broken plugin is listed as broken elsewhere
            continue
    return ", ".join(able) or "(none installed)"


def _backend_changes_pens(name: str) -> None:
    if not changes_pens(name):
        raise IncompatibleError(f"backend '{name}' cannot change pens in a drawing, so {param('pens')} cannot be "
                                f"drawn on it. Backends that can: {pen_changing_backends()}")


def draw_pens(profile: Profile, s: Settings, *, pens, separation: str = "gcr", image=None, text=None,
              sample=None, contrast=None, backend_params: dict | None = None, out=None, overwrite: bool = False,
              progress: Callable[[float], None] | None = None, feedback_asked: bool = False):
    """``ergoframe.draw.draw`` with several pens (it calls this when given ``pens``)."""
    from .draw import Result, compatible_controllers, feedback_settings, run_controller, with_lifts, with_pen

    chosen = resolve_pens(pens, profile)
    if separation not in SEPARATIONS:
        raise UsageError(f"{param('separation')}: {separation!r} is not a separation. "
                         f"Valid: {', '.join(SEPARATIONS)}")
    _backend_changes_pens(profile.backend.name)
    rgb, source = _source_rgb(profile, image, text, sample)
    size = profile.size
    canvas_rgb = fit_colour(rgb, size, contrast or profile.draw.contrast, s.fit, detail=s.detail)
    cover = separate(canvas_rgb, chosen, separation)
    if cover.max() < 1.0 / 255:
        raise UsageError(f"{source}: the image is blank (no ink for any pen), so there is nothing to draw")

    # Time per pen ∝ the ink it lays: coverage over its line width.
    ref_w = min(p.width for p in chosen)
    need = cover.sum(axis=(0, 1)) * np.array([ref_w / p.width for p in chosen])
    share = need / need.sum()
    drawn = [i for i in range(len(chosen)) if share[i] >= MIN_SHARE and cover[..., i].max() >= 1.0 / 255]
    skipped = [chosen[i].name for i in range(len(chosen)) if i not in drawn]
    share = share[drawn] / share[drawn].sum()
    steps = np.maximum(1, np.round(share * s.duration / s.dt)).astype(int)

    dyn = build("dynamics", s.dynamics, profile)
    ctl_cls = registry.load("controller", s.controller)
    why = ctl_cls.unsupported_reason(dyn)
    if why is not None:
        raise IncompatibleError(f"controller '{s.controller}' cannot drive dynamics '{s.dynamics}': {why}. "
                                f"Controllers that can: {', '.join(compatible_controllers(dyn)) or '(none installed)'}")
    if s.feedback == "camera":
        raise UsageError(f"{param('feedback')} camera: several pens are drawn on backends without a camera "
                         f"(canvas, gcode); use computed or none")
    s = feedback_settings(s, ctl_cls, feedback_asked)
    machine = InkPen.of(profile) if s.ink else None  # the lift's cost is the machine's, the width each pen's
    backend = build("backend", profile.backend.name, profile, backend_params,
                    overrides_source=param("backend_params"))
    basis = Basis(s.coefficients, size)
    time_density = sum(cover[..., i] * (ref_w / chosen[i].width) for i in drawn)
    target = Target(density=_quantised(time_density), size=tuple(map(float, size)), source=source)

    # Plan each pen, in drawing order, from where the previous one stopped.
    here = np.asarray(profile.draw.start, dtype=float) * np.asarray(size)
    parts, infos, params, seconds, t0 = [], [], {}, 0.0, 0.0
    total_steps = int(steps.sum())
    done, kept = 0, []
    for j, i in enumerate(drawn):
        pen = chosen[i]
        density = _quantised(cover[..., i])
        n_steps = int(steps[j])
        problem = Problem(basis=basis, phik=basis.phi_k(density), duration=n_steps * s.dt, dt=s.dt,
                          x0=dyn.initial_state(here), seed=(s.seed + j) % (MAX_SEED + 1), target=density)
        ink_pen = None if machine is None else InkPen(width=pen.width, lift_length=machine.lift_length)
        if ink_pen is not None:
            problem = with_pen(problem, ctl_cls, ink_pen)
            if s.feedback == "computed" and problem.ink is not None:
                problem.observe = ComputedObserver(size, pen.width).observe
        ctl = build("controller", s.controller, profile)
        params = ctl.get_params()
        sub_progress = None
        if progress is not None:
            sub_progress = (lambda f, a=done, n=n_steps: progress((a + f * n) / total_steps))
        plan, sec = run_controller(ctl, problem, dyn, sub_progress)
        plan = with_lifts(plan, problem, ctl_cls, ink_pen)
        done += n_steps
        seconds += sec
        down = np.ones(len(plan.t), bool) if plan.pen_down is None else np.asarray(plan.pen_down, bool)
        if not (down[1:] & down[:-1]).any():  # the ink model found nothing worth a stroke in its time
            skipped.append(pen.name)
            continue
        kept.append(i)
        parts.append(plan)
        here = np.asarray(plan.pen[-1], float)
        infos.append({"name": pen.name, "color": pen.color, "width": pen.width, "seconds": n_steps * s.dt,
                      "share": float(share[j]), "plan_info": plan.info})

    if not parts:
        raise PlanningError(f"{source}: no pen found ink worth a stroke in {s.duration:g} s; draw longer")
    kept_share = sum(info["share"] for info in infos)  # of the time drawn, without a pen left out
    for info in infos:
        info["share"] /= kept_share
    # One plan: each pen's samples in turn, one dt apart; the first sample of every pen after the
    # first is pen-up, so the move between two pens is travel, not a line.
    t_parts, downs, at = [], [], 0
    for j, plan in enumerate(parts):
        t_parts.append(plan.t - plan.t[0] + t0)
        t0 = t_parts[-1][-1] + s.dt
        down = np.ones(len(plan.t), bool) if plan.pen_down is None else np.asarray(plan.pen_down, bool).copy()
        if j > 0:
            down[0] = False
        downs.append(down)
        infos[j].update(first=at, stop=at + len(plan.t))
        at += len(plan.t)
    t = np.concatenate(t_parts)
    joined = Plan(t=t, x=np.vstack([p.x for p in parts]), u=np.vstack([p.u for p in parts]),
                  pen=np.vstack([p.pen for p in parts]), pen_down=np.concatenate(downs),
                  info={"pens": infos, "separation": separation})
    joined.check_finite()
    settings = s.model_copy(update={"duration": float(t[-1] - t[0]), "controller_params": params})
    problem = Problem(basis=basis, phik=target.phi_k(basis), duration=settings.duration, dt=s.dt,
                      x0=dyn.initial_state(np.asarray(parts[0].pen[0])), seed=s.seed, target=target.density)
    job = Job(profile=profile, target=target, problem=problem, controller=s.controller, dynamics=dyn, seed=s.seed)

    unique = out is None
    if out is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        tag = re.sub(r"[^A-Za-z0-9._-]+", "_", source.split(":", 1)[-1])[:24] or "drawing"
        out = Path("ergoframe-runs") / f"{stamp}-{profile.name}-{Path(tag).stem}-{len(kept)}pens"
    original = rgb @ np.array([0.299, 0.587, 0.114])
    with RunDir(out, overwrite=overwrite, unique=unique) as run:
        ex = backend.execute(joined, job, run)
        ranges = pen_ranges(joined.info, len(t))
        pen_down = None if ex.pen_down is None else np.asarray(ex.pen_down, bool)
        if len(ex.t) == len(t):  # a backend that keeps the plan's samples: the pens as planned
            ex.columns.setdefault("pen_index", _pen_index(ranges, len(t)))
            run.write_png("drawing_pens.png", colour_preview(np.asarray(ex.xy, float), pen_down, ranges, size))
            overlap = drawn_overlap(np.asarray(ex.xy, float), pen_down, ranges, size)
        else:
            overlap = None
        ex.summary["pens"] = {
            "separation": separation,
            "drawn": [chosen[i].name for i in kept],
            "skipped": skipped,
            "stacked_ink": {m: stacked_fraction(separate(canvas_rgb, [chosen[i] for i in drawn], m))
                            for m in SEPARATIONS},
            "drawn_overlap": overlap,
            "preview": "drawing_pens.png" if overlap is not None else None,
        }
        summary = write_contract(run, job, joined, ex, settings, seconds, original=original)
    return Result(out=run.out, summary=summary.to_json(), record=summary)
