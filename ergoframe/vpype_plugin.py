"""``vpype ergoframe IMAGE``: an ergodic drawing as vpype geometry.

Registered in the ``vpype.plugins`` entry-point group, so it is a vpype command once
ergoframe and vpype are installed in one environment (``pip install ergoframe[vpype]``)::

    vpype ergoframe photo.jpg --pens cmyk linesimplify -t 0.1mm layout a4 write out.svg

The drawing is made by :func:`ergoframe.draw.draw`, exactly as ``ergoframe draw`` makes it
(profile, planner, backend, run directory — kept with ``--run-dir``, else in a temporary
directory), and the executed pen path is handed to vpype: one layer per pen (``vp_name``,
``vp_color``, ``vp_pen_width``), one line per pen-down stroke, placed on the page where the
profile's plotter would draw it (a gcode profile: its bed inside the margins, the page its
sheet; any other: the canvas itself, 1:1). vpype's own unit is the CSS pixel (1/96 in);
lengths are converted from millimetres.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import click
import numpy as np
import vpype as vp
import vpype_cli

from .errors import ErgoframeError

__all__ = ["ergoframe", "document_from_run"]

PX_PER_MM = vp.convert_length("mm")
# ergoframe's parameter names → this command's options, for error messages.
_OPTIONS = {"duration": "--duration", "dt": "--dt", "coefficients": "--coefficients", "seed": "--seed",
            "fit": "--fit", "contrast": "--contrast", "detail": "--detail", "controller": "--controller", "dynamics": "--dynamics",
            "pens": "--pens", "separation": "--separation", "out": "--run-dir", "image": "IMAGE"}


def _strokes(down: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], down.astype(np.int8), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2]) if b - a >= 2]


def document_from_run(run_dir: str | Path) -> vp.Document:
    """A vpype Document of a run directory's executed path (see the module docstring)."""
    from .run import Run

    run = Run.open(run_dir)
    s = run.summary.model_dump()
    traj = run.trajectory()
    n = len(traj.t)
    Lx, Ly = run.size
    paper = s.get("paper_mm") or [Lx * 1000.0, Ly * 1000.0]
    A = np.asarray(s.get("canvas_to_paper_mm") or np.diag([1000.0, 1000.0, 1.0]), dtype=float)
    uv = traj.xy @ A[:2, :2].T + A[:2, 2]
    pts = (uv[:, 0] + 1j * (paper[1] - uv[:, 1])) * PX_PER_MM  # SVG frame: y down from the top
    down = np.ones(n, bool) if traj.pen_down is None else np.asarray(traj.pen_down, bool)
    pens = (s.get("plan_info") or {}).get("pens") or [
        {"name": "ergoframe", "color": "#000000", "width": s["pen_width"], "first": 0, "stop": n}]

    doc = vp.Document(page_size=(paper[0] * PX_PER_MM, paper[1] * PX_PER_MM))
    for pen in pens:
        a, b = int(pen["first"]), int(pen["stop"])
        lines = [pts[a + i : a + j] for i, j in _strokes(down[a:b])]
        lc = vp.LineCollection(lines, metadata={
            vp.METADATA_FIELD_NAME: str(pen["name"]),
            vp.METADATA_FIELD_COLOR: vp.Color(str(pen["color"])),
            vp.METADATA_FIELD_PEN_WIDTH: float(pen["width"]) * 1000.0 * PX_PER_MM,
        })
        doc.add(lc, None, with_metadata=True)
    return doc


@click.command()
@click.argument("image", type=click.Path(exists=True, dir_okay=False, readable=True))
@click.option("-r", "--robot", default="plotter", show_default=True,
              help="robot profile: a name (see 'ergoframe list') or a .yaml path")
@click.option("-p", "--pens", help="draw with several pens, one layer each: cmyk, cmy, profile (the profile's "
              "pens: list) or colours separated by commas (#rrggbb or CSS names)")
@click.option("--separation", type=click.Choice(["gcr", "naive"]), default="gcr", show_default=True,
              help="with --pens: how the picture is split among them")
@click.option("-d", "--duration", type=click.FloatRange(min=0, min_open=True), help="seconds of drawing")
@click.option("-K", "--coefficients", type=click.IntRange(min=1), help="Fourier coefficients per axis")
@click.option("--dt", type=click.FloatRange(min=0, min_open=True), help="control period, seconds")
@click.option("--controller", help="controller plugin (profile default)")
@click.option("--dynamics", help="dynamics plugin (profile default)")
@click.option("--contrast", type=click.Choice(["auto", "none", "clahe"]), help="contrast step (profile default)")
@click.option("--detail", type=click.FloatRange(min=0), help="sharpen small dark features by this amount (profile default)")
@click.option("--fit", help="contain, cover or crop:x0,y0,x1,y1 (profile default)")
@click.option("--seed", type=click.IntRange(min=0), help="random seed")
@click.option("--run-dir", type=click.Path(file_okay=False), help="keep ergoframe's run directory here")
@click.option("--overwrite", is_flag=True, help="replace an earlier run at --run-dir")
@vpype_cli.global_processor
def ergoframe(document: vp.Document, image, robot, pens, separation, duration, coefficients, dt, controller,
              dynamics, contrast, detail, fit, seed, run_dir, overwrite) -> vp.Document:
    """Draw IMAGE by ergodic control (ergoframe) and add it as new layers, one per pen.

    The page size becomes the profile's sheet. Everything after this command sees ordinary
    vpype geometry: linesimplify, linesort, layout, gwrite, show, write.
    """
    from .draw import draw

    try:
        with tempfile.TemporaryDirectory(prefix="ergoframe-vpype-") as tmp:
            out = Path(run_dir) if run_dir else Path(tmp) / "run"
            res = draw(robot, image=image, controller=controller, dynamics=dynamics, duration=duration,
                       coefficients=coefficients, dt=dt, contrast=contrast, detail=detail, seed=seed, fit=fit, out=out,
                       overwrite=overwrite, pens=pens, separation=separation)
            drawn = document_from_run(res.out)
    except ErgoframeError as exc:
        raise click.ClickException(f"ergoframe: {exc.render(_OPTIONS)}") from None
    for lc in drawn.layers.values():  # each pen into the lowest free layer, after what is there
        document.add(lc, None, with_metadata=True)
    document.page_size = drawn.page_size
    return document


ergoframe.help_group = "Plugins"
