"""The ``ergoframe`` command line: the front end over the core (argparse + tqdm)."""
from __future__ import annotations

import argparse
import errno
import os
import signal
import sys
import threading

from .errors import ErgoframeError

_EPILOG = ("Examples:\n  ergoframe draw\n  ergoframe draw --text N --duration 60\n  ergoframe list\n"
           "  ergoframe compare portrait --robot plotter\n  ergoframe score drawing.svg --target photo.jpg")

# The library names its Python parameters in errors (ergoframe.errors.param); this is the one
# place that says which flag sets each, so the user reads "--duration", not "duration".
FLAGS = {
    "robot": "--robot", "image": "--image", "text": "--text", "sample": "--sample",
    "controller": "--controller", "dynamics": "--dynamics", "duration": "--duration",
    "coefficients": "--coefficients", "dt": "--dt", "contrast": "--contrast", "detail": "--detail", "seed": "--seed",
    "fit": "--fit",
    "feedback": "--feedback", "ink": "--no-ink",
    "backend_params": "--backend-param", "out": "--out", "overwrite": "--overwrite", "grid": "--grid",
    "run_dir": "RUN_DIR", "planners": "--planners", "drawing": "DRAWING", "figure": "--figure",
    "pens": "--pens", "separation": "--separation",
    "scheduler": "--scheduler", "workers": "--workers",
}


def _positive_float(name):
    def parse(text):
        try:
            return float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
    return parse


def _int(name):
    def parse(text):
        try:
            return int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number, got {text!r}") from None
    return parse


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line usage error (exit status 2) instead of the usage block."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser(backend=None) -> argparse.ArgumentParser:
    """The parser; ``backend`` (a Backend class) adds the flags it declares to ``draw``."""
    ap = _Parser(prog="ergoframe", description="Visual input to drawing motion by ergodic control.",
                                 epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    from . import __version__

    ap.add_argument("--version", action="version", version=f"ergoframe {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    d = sub.add_parser("draw", help="plan an ergodic drawing and execute it on a robot",
                       description="Plan an ergodic drawing and execute it. Defaults come from the robot profile; "
                       "with no source the profile's built-in sample (a portrait) is drawn.",
                       epilog="A backend may add flags for its own parameters: they are listed by "
                       "'ergoframe draw --robot NAME --help'.")
    d.add_argument("--robot", default="canvas", help="robot profile: a name (see 'ergoframe list') or a .yaml path")
    src = d.add_mutually_exclusive_group()
    src.add_argument("--image", metavar="FILE", help="PNG/JPEG/BMP/TIFF image to draw")
    src.add_argument("--text", metavar="TEXT", help="text to draw (Hershey font)")
    src.add_argument("--sample", metavar="NAME", help="built-in sample: portrait, landscape, letter")
    d.add_argument("--controller", help="controller plugin (profile default)")
    d.add_argument("--dynamics", help="dynamics plugin (profile default)")
    d.add_argument("--duration", type=_positive_float("--duration"), help="seconds of drawing")
    d.add_argument("--coefficients", "-K", type=_int("--coefficients"), help="Fourier coefficients per axis")
    d.add_argument("--dt", type=_positive_float("--dt"), help="control period, seconds")
    d.add_argument("--contrast", choices=("auto", "none", "clahe"),
                   help="contrast step before φ ∝ 1 − I (default auto: background level becomes white)")
    d.add_argument("--detail", type=_positive_float("--detail"), metavar="AMOUNT",
                   help="after the contrast step, sharpen small dark features (eyes, glasses, a mouth) by this "
                   "amount of unsharp masking; 0 turns it off (profile default)")
    d.add_argument("--fit", metavar="contain|cover|crop:x0,y0,x1,y1",
                   help="how the image fits the canvas: contain (whole image, white margins; the default), "
                   "cover (fill the canvas, crop the overflow, centred) or crop:x0,y0,x1,y1 (that box, in "
                   "fractions of the image's width and height from its top-left corner)")
    d.add_argument("--seed", type=_int("--seed"), help="random seed (start direction)")
    d.add_argument("--feedback", choices=("none", "computed", "camera"),
                   help="what the controller replans from while it draws: none (open loop), computed (the ink "
                   "model of the drawing so far; the default) or camera (the robot's camera, baxter_sim)")
    d.add_argument("--no-ink", dest="ink", action="store_false", default=None,
                   help="plan a point pen's time average as in the paper (no footprint, tone or pen lifts)")
    d.add_argument("--backend-param", action="append", default=[], metavar="KEY=VALUE",
                   help="override one of the profile's backend.params (YAML value), repeatable")
    d.add_argument("--pens", metavar="cmyk|cmy|profile|COLOUR,…",
                   help="draw a colour picture with several pens, one layer each: a palette, the profile's "
                   "pens: list, or colours (#rrggbb or CSS names) separated by commas (see docs/pens.md)")
    d.add_argument("--separation", choices=("gcr", "naive"), default="gcr",
                   help="with --pens: how the picture is split among them (gcr: each pen takes what the darker "
                   "ones left; naive: each pen on its own)")
    if backend is not None:
        _add_backend_flags(d, backend)
    d.add_argument("--out", metavar="DIR", help="run directory (default ergoframe-runs/<time>-…)")
    d.add_argument("--overwrite", action="store_true",
                   help="replace an earlier run at --out (never a directory holding other files)")
    d.add_argument("--quiet", "-q", action="store_true", help="no progress bar, print only the run directory")

    sub.add_parser("list", help="list installed controllers, dynamics models, backends and robots")

    r = sub.add_parser("reproduce", help="the paper's experiment grid: figures, table and claims",
                       description="Draw the paper's experiment grid (images × controllers × dynamics models, as "
                       "listed in ergoframe/paper_grid.yaml or --grid FILE), then write the paper's figures, "
                       "table.md and claims.json into --out.")
    r.add_argument("--out", metavar="DIR", default="ergoframe-reproduce", help="output directory")
    r.add_argument("--duration", type=_positive_float("--duration"), help="seconds per drawing (grid default: 60)")
    r.add_argument("--grid", metavar="FILE.yaml", help="another experiment grid of the same shape")
    r.add_argument("--quiet", "-q", action="store_true", help="print only the output directory")
    _add_engine_flags(r)

    sw = sub.add_parser("sweep", help="run a grid of draw settings on Dask: one run directory per point",
                        description="Draw every point of a grid (GRID.yaml: 'fixed' settings and 'axes' of values; "
                        "a setting is any draw option or a profile field by dotted path, e.g. pen.width) into "
                        "DIR/runs/<point>, then write DIR/index.csv, DIR/index.parquet and DIR/contact_sheet.png. "
                        "Finished points are skipped when run again. Needs pip install \"ergoframe[sweep]\"; "
                        "see docs/sweep.md.")
    sw.add_argument("grid", metavar="GRID.yaml", help="the grid file")
    sw.add_argument("--out", required=True, metavar="DIR", help="sweep directory (made if missing; resumed if it has one)")
    _add_engine_flags(sw)
    sw.add_argument("--retry-failed", action="store_true", help="run again the points that failed before")
    sw.add_argument("--quiet", "-q", action="store_true", help="no progress, print only the index file")

    e = sub.add_parser("export", help="re-execute an existing run on another robot, without planning",
                       description="Re-export a run directory for another machine (e.g. G-code for a plotter) "
                       "from its trajectory.csv, without planning again.")
    e.add_argument("run_dir", metavar="RUN_DIR", help="an ergoframe run directory")
    e.add_argument("--robot", required=True, help="robot profile: a name or a .yaml path")
    e.add_argument("--out", metavar="DIR", help="new run directory (default RUN_DIR-ROBOT)")
    e.add_argument("--overwrite", action="store_true", help="replace an earlier run at --out")
    e.add_argument("--quiet", "-q", action="store_true", help="print only the new run directory")

    sc = sub.add_parser("score", help="score any drawing against the image it was drawn from",
                        description="Score a drawing — an ergoframe run directory, an SVG (e.g. from vpype), a G-code "
                        "file or a raster image (a scan, a photo of paper, ink.png) — against its source image: ε "
                        "at K, SSIM of tones at 64 px, structure at 256 px, ink measures and the time to draw it "
                        "on --robot. What each number captures: docs/compare.md.")
    sc.add_argument("drawing", metavar="DRAWING", help="run directory, .svg, G-code (.gcode, .nc, …) or image")
    sc.add_argument("--target", required=True, metavar="IMAGE", help="the original image the drawing was made from")
    sc.add_argument("--robot", help="robot profile: places SVG/G-code on a plotter's canvas, sizes a raster, "
                    "and gives the time to draw it there")
    sc.add_argument("--coefficients", "-K", type=_int("--coefficients"), default=50,
                    help="Fourier coefficients per axis for ε (default 50)")
    sc.add_argument("--figure", metavar="FILE.png", help="write the original, both reconstructions and the drawing "
                    "side by side")
    sc.add_argument("--json", action="store_true", help="print only the scorecard as one JSON line")

    cp = sub.add_parser("compare", help="draw one image with several planners at one budget and score each",
                        description="Run each planner on the same image with the same robot and drawing time, "
                        "then write OUT/compare.png (drawings side by side, their reconstructions, ε(t)), "
                        "OUT/compare.md and OUT/compare.json (scorecard rows, plan seconds, strokes, pen lifts, "
                        "time on the robot) and one run directory per planner.")
    cp.add_argument("image", metavar="IMAGE", help="image file, or a sample or gallery name (e.g. portrait, camera)")
    cp.add_argument("--robot", default="canvas", help="robot profile: a name or a .yaml path")
    cp.add_argument("--planners", default="cfec,eisac,pto,classic,salient",
                    help="comma-separated controllers (default cfec,eisac,pto,classic,salient)")
    cp.add_argument("--duration", type=_positive_float("--duration"), help="seconds of drawing each (profile default)")
    cp.add_argument("--coefficients", "-K", type=_int("--coefficients"), help="Fourier coefficients per axis")
    cp.add_argument("--seed", type=_int("--seed"), help="random seed")
    cp.add_argument("--out", metavar="DIR", help="output directory (default ergoframe-compare/<image>-<robot>)")
    cp.add_argument("--overwrite", action="store_true", help="replace an earlier comparison at --out")
    cp.add_argument("--quiet", "-q", action="store_true", help="print only the output directory")

    c = sub.add_parser("check", help="run the conformance suite on a plugin",
                       description="Run the conformance checks on one plugin, e.g. 'ergoframe check "
                       "controller:cfec', 'ergoframe check dynamics:unicycle', 'ergoframe check robot:canvas'. "
                       "A bare NAME is looked up among controllers, dynamics models and backends.")
    c.add_argument("plugin", metavar="[KIND:]NAME")

    pl = sub.add_parser("place", help="search a board pose and size the robot reaches everywhere, with margin",
                        description="For a robot whose backend can search it (the arm backends): a board of the "
                        "profile's orientation and canvas aspect that the arm reaches everywhere with margin, "
                        "printed as a profile excerpt. Exit 1 when none exists.")
    pl.add_argument("--robot", required=True, help="robot profile (name or YAML file)")
    pl.add_argument("--margin", type=float, default=0.05, help="smallest distance of every joint to its limits, "
                    "as a share of its range (default 0.05)")
    pl.add_argument("--manipulability", type=float, default=0.3, help="smallest task manipulability, as a share "
                    "of the arm's median over its workspace (default 0.3)")
    return ap


def _add_engine_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://host:8786 "
                   "(default: a local cluster of worker processes, one per core)")
    p.add_argument("--workers", type=_int("--workers"), metavar="N", help="worker processes of the local cluster")


def _progress(quiet: bool):
    """A tqdm bar that appears only for plans longer than a second, and only on a terminal."""
    if quiet or not sys.stdout.isatty():
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=100, desc="planning", unit="%", delay=1.0, leave=False,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}")

    def update(frac: float) -> None:
        bar.update(max(0, round(100 * frac) - bar.n))

    return update, bar


def _add_backend_flags(d: argparse.ArgumentParser, backend) -> None:
    """A flag for each parameter the backend lists in ``cli_params``: ``--frames N`` sets
    backend.params.frames, as ``--backend-param frames=N`` would. Help and type come from the
    backend's Params; a name that would shadow a core flag is left to --backend-param."""
    taken = {o for a in d._actions for o in a.option_strings}
    fields = backend.Params.model_fields
    for name in getattr(backend, "cli_params", ()):
        flag = "--" + name.replace("_", "-")
        if name not in fields or flag in taken:
            continue
        info = fields[name]
        text = f"{backend.name}: {info.description or name} (= --backend-param {name}=…)"
        kind = info.annotation
        if kind is bool:
            d.add_argument(flag, dest=f"backend:{name}", action="store_true", default=None, help=text)
        else:
            parse = _int(flag) if kind is int else _positive_float(flag) if kind is float else str
            d.add_argument(flag, dest=f"backend:{name}", type=parse, default=None, help=text,
                           metavar="N" if kind is int else "X" if kind is float else "VALUE")


def _backend_class(argv: list[str]):
    """Phase one of the draw command line: the backend of the chosen --robot, whose declared
    flags phase two adds. None when there is no draw command or it names no usable profile
    (draw() then reports that)."""
    command = argv[0] if argv and not argv[0].startswith("-") else None
    if command not in (None, "draw"):
        return None
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--robot", default="canvas")
    a, _ = pre.parse_known_args([x for x in argv[1 if command else 0:] if x not in ("-h", "--help")])
    from . import registry
    from .profile import load_profile

    try:
        return registry.load("backend", load_profile(a.robot).backend.name)
    except ErgoframeError:
        return None


MAX_PARAM_BYTES = 64 * 1024  # one --backend-param value; a whole profile is ~2 KB
MAX_PARAM_VALUES = 10_000  # its values after YAML aliases are expanded


def _backend_params(a) -> dict:
    import yaml

    from .errors import UsageError
    from .interfaces import quote
    from .profile import YamlLimitError, load_yaml

    out = {}
    for item in a.backend_param:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--backend-param: expected KEY=VALUE, got {quote(item)}")
        key = key.strip()
        shown = key if len(key) <= 40 else key[:39] + "…"
        if len(value.encode("utf-8", "surrogateescape")) > MAX_PARAM_BYTES:
            raise UsageError(f"--backend-param {shown}: the value is {len(value):,} characters; "
                             f"at most {MAX_PARAM_BYTES:,} bytes are read")
        try:
            out[key] = load_yaml(value, MAX_PARAM_VALUES)
        except YamlLimitError as exc:
            raise UsageError(f"--backend-param {shown}: {exc}") from None
        except yaml.YAMLError:
            raise UsageError(f"--backend-param {shown}: {quote(value)} is not a YAML value") from None
    for dest, value in vars(a).items():  # the backend's own flags
        if dest.startswith("backend:") and value is not None:
            out[dest.split(":", 1)[1]] = value
    return out


def cmd_draw(a) -> int:
    from .draw import draw

    bar_update, bar = _progress(a.quiet)

    def update(frac: float) -> None:  # called by the controller between chunks of its plan
        _raise_received()
        if bar_update is not None:
            bar_update(frac)

    try:
        res = draw(a.robot, image=a.image, text=a.text, sample=a.sample, controller=a.controller,
                   dynamics=a.dynamics, duration=a.duration, coefficients=a.coefficients, dt=a.dt,
                   contrast=a.contrast, detail=a.detail, seed=a.seed, fit=a.fit, feedback=a.feedback,
                   ink=a.ink, backend_params=_backend_params(a), out=a.out,
                   overwrite=a.overwrite, progress=update, pens=a.pens, separation=a.separation)
    finally:
        if bar is not None:
            bar.close()
    s = res.run.summary
    if a.quiet:
        print(res.out)
    else:
        print(f"drew {s.source} with {s.controller} + {s.dynamics} on {s.robot}: "
              f"ε = {s.metric_final:.4g} (uniform ink: {s.metric_uniform:.4g}), "
              f"planned in {s.plan_seconds:.2f} s")
        if s.duration_needed is not None and s.duration > s.duration_range[0]:  # the tones chose the longer time
            print(f"drawing time {s.duration:g} s (draw.max_duration): the tones need {s.duration_needed:.0f} s, "
                  f"more than draw.duration's {s.duration_range[0]:g} s; --duration sets it exactly")
        print(f"run written to {res.out}  (open drawing.png and report.png)")
    return 0


def cmd_list(a) -> int:
    from . import registry
    from .profile import load_profile, profile_paths

    table = registry.check_all()
    titles = {"controller": "controllers", "dynamics": "dynamics", "backend": "backends",
              "transport": "transports"}
    for kind, title in titles.items():
        print(f"{title}:")
        for name, spec in table[kind].items():
            state = f"BROKEN: {spec.error}" if spec.broken else ""
            print(f"  {name:<20} {spec.package} {spec.version}  {state}".rstrip())
    print("robots:")
    for name, (path, pkg) in profile_paths().items():
        try:
            prof = load_profile(path)
            state = f"backend {prof.backend.name}"
        except ErgoframeError as exc:
            state = f"BROKEN: {exc}"
        print(f"  {name:<20} {pkg}  {state}")
    for name, spec in table["robots"].items():
        if spec.broken:
            print(f"  ({name} from {spec.package})   BROKEN: {spec.error}")
    return 0


class _SweepProgress:
    """A sweep's progress (ergoframe.sweep.run_sweep): where it runs and Dask's dashboard, then a
    tqdm bar for the whole sweep on a terminal, else a line per point."""

    def __init__(self, quiet: bool):
        self.quiet, self.bar = quiet, None

    def say(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text)
        elif not self.quiet:
            print(text, flush=True)

    def __call__(self, event: str, data: dict) -> None:
        if event == "start" and not self.quiet:
            total, pending = data["total"], data["pending"]
            if not pending:
                return self.say(f"all {total} points are finished already; nothing to run")
            before = f" ({total - pending} finished before)" if pending < total else ""
            self.say(f"{pending} of {total} points to run{before}, on {data['where']}")
            if data.get("dashboard"):
                self.say(f"Dask dashboard: {data['dashboard']}")
            if sys.stdout.isatty():
                from tqdm import tqdm

                self.bar = tqdm(total=pending, desc="sweep", unit="point")
        elif event == "point" and not self.quiet:
            if self.bar is not None:
                self.bar.update(1)
            if data.get("status") != "done":
                self.say(f"{data['point']}: failed: {data.get('error')}")
            elif self.bar is None:
                eps = f": ε = {data['metric_final']:.3g}" if "metric_final" in data else ""
                self.say(f"{data['point']}{eps}, done in {data.get('wall_seconds', 0):.1f} s")
        elif event == "end" and self.bar is not None:
            self.bar.close()
            self.bar = None


def cmd_reproduce(a) -> int:
    from .reproduce import reproduce

    out = reproduce(a.out, duration=a.duration, progress=_SweepProgress(a.quiet), grid=a.grid,
                    scheduler=a.scheduler, workers=a.workers)
    print(out if a.quiet else f"figures, table.md and claims.json written to {out}")
    return 0


def cmd_sweep(a) -> int:
    from .sweep import load_grid, run_sweep

    res = run_sweep(load_grid(a.grid), a.out, scheduler=a.scheduler, workers=a.workers,
                    progress=_SweepProgress(a.quiet), retry_failed=a.retry_failed)
    failed = res.failed
    if a.quiet:
        print(res.out / "index.csv")
    else:
        print(f"{len(res.records) - len(failed)} of {len(res.points)} points done ({res.ran} run now), "
              f"{len(failed)} failed; index and contact sheet written to {res.out} "
              "(index.csv, index.parquet, contact_sheet.png)")
    return 1 if failed else 0


def cmd_export(a) -> int:
    from .export import export

    out = export(a.run_dir, a.robot, a.out, overwrite=a.overwrite)
    print(out if a.quiet else f"exported {a.run_dir} for {a.robot} to {out}")
    return 0


def cmd_score(a) -> int:
    from .score import score_file

    sc = score_file(a.drawing, a.target, robot=a.robot, coefficients=a.coefficients)
    if a.figure:
        sc.figure(a.figure, f"{a.drawing} against {a.target}")
    if a.json:
        print(sc.json_line())
        return 0
    c = sc.card
    where = f" on {a.robot}" if a.robot else ""
    print(f"{a.drawing} against {a.target} (K = {c['coefficients']}):")
    print(f"  ε {c['metric']:.4g} ({c['metric_ratio']:.3g} × uniform ink), SSIM at 64 px {c['ssim_64']:.3f}, "
          f"tone correlation {c['tone_correlation_64']:.3f}, structure at 256 px {c['structure_256']:.3f}")
    if c["pen_down_length_m"] is not None:
        up = "?" if c["pen_up_length_m"] is None else f"{c['pen_up_length_m']:.2f}"
        print(f"  pen down {c['pen_down_length_m']:.2f} m, pen up {up} m, {c['strokes']} strokes, "
              f"{c['pen_lifts']} pen lifts, ink coverage {c['ink_coverage']:.3f}")
    secs = "unknown" if c["robot_seconds"] is None else f"{c['robot_seconds']:.1f} s"
    print(f"  ink on {100 * c['ink_fraction']:.1f}% of the page; time to draw{where}: {secs}")
    if a.figure:
        print(f"figure written to {a.figure}")
    return 0


def cmd_compare(a) -> int:
    import time
    from pathlib import Path

    from .compare import compare, figure, resolve_image, table_markdown
    from .profile import load_profile

    planners = [p.strip() for p in a.planners.split(",") if p.strip()]
    out = a.out
    if out is None:
        out = Path("ergoframe-compare") / f"{resolve_image(a.image).stem}-{load_profile(a.robot).name}"
    t0, started = time.perf_counter(), set()

    def progress(name: str, frac: float) -> None:
        if not a.quiet and name not in started:
            started.add(name)
            print(f"  {name} …", flush=True)

    res = compare(a.image, a.robot, planners, out=out, duration=a.duration, coefficients=a.coefficients,
                  seed=a.seed, overwrite=a.overwrite, progress=progress)
    figure(res, res.out / "compare.png", f"{resolve_image(a.image).name} on {a.robot}")
    if a.quiet:
        print(res.out)
        return 0
    print(table_markdown(res.rows), end="")
    print(f"figure, table and runs written to {res.out} (compare.png, compare.md, compare.json) "
          f"in {time.perf_counter() - t0:.0f} s")
    return 0


def cmd_check(a) -> int:
    from . import registry
    from .conformance import KINDS, run_checks
    from .errors import UnknownPluginError, UsageError

    kind, _, name = a.plugin.rpartition(":")
    if kind and kind not in KINDS:
        raise UsageError(f"check: unknown kind '{kind}'. Valid kinds: {', '.join(KINDS)}")
    if not kind:
        found = [k for k in ("controller", "dynamics", "backend") if name in registry.specs(k)]
        if not found:
            raise UnknownPluginError(f"check: no controller, dynamics model or backend named '{name}'. "
                                     "See 'ergoframe list'.")
        kind = found[0]
    results = run_checks(kind, name)
    for c, err in results:
        print(f"{'PASS' if err is None else 'FAIL'}  {c.id}" + ("" if err is None else f"  — {err}"))
    failed = sum(err is not None for _, err in results)
    print(f"{len(results) - failed} passed, {failed} failed")
    return 1 if failed else 0


def cmd_place(a) -> int:
    from .errors import IncompatibleError
    from .profile import build, load_profile

    prof = load_profile(a.robot)
    backend = build("backend", prof.backend.name, prof)
    finder = getattr(backend, "place", None)
    if finder is None:
        raise IncompatibleError(f"place: backend '{prof.backend.name}' of robot {prof.name} cannot search a board "
                                "placement (the arm backends can)")
    print(finder(prof.size, margin=a.margin, manipulability=a.manipulability))
    return 0


_NO_ROOM = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


class _Stopped(BaseException):
    """A stop signal (SIGTERM, SIGHUP, …) as an exception, so whatever is being written is
    cleaned up on the way out (ergoframe.run.RunDir). Not an Exception: no ``except
    Exception`` may swallow it."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


# The stop signal last received. An exception raised in a signal handler can be swallowed when
# it lands inside a C callback (numba compiling a kernel: llvmlite's object-cache hook prints
# it and goes on), and the plan would run to its end; the progress callback raises it again.
_received: list[int] = []


def _stop_on_signals():
    """SIGINT raises KeyboardInterrupt, every other catchable stop signal whose action is the
    default (not one the caller ignores, e.g. SIGHUP under nohup) raises _Stopped; each is
    remembered for :func:`_raise_received`. Returns a function restoring the previous handlers."""
    from .run import STOP_SIGNALS

    _received.clear()
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(signum, frame):
        _received.append(signum)
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise _Stopped(signum)

    old = {}
    for s in STOP_SIGNALS:
        current = signal.getsignal(s)
        if current is signal.SIG_DFL or (s == signal.SIGINT and current is signal.default_int_handler):
            old[s] = signal.signal(s, handler)

    def restore():
        for s, h in old.items():
            signal.signal(s, h)

    return restore


def _raise_received() -> None:
    """Raise the stop a signal asked for, if its own exception got lost (see _received)."""
    if _received:
        signum = _received[-1]
        raise KeyboardInterrupt if signum == signal.SIGINT else _Stopped(signum)


def _notes(exc: BaseException) -> str:
    """The notes a library added to an exception (e.g. where a kept file went), on the same line."""
    return "".join(f"; {note}" for note in getattr(exc, "__notes__", ()))


def main(argv: list[str] | None = None) -> int:
    from .errors import one_line_warnings

    one_line_warnings()  # a deprecated profile key: one line on stderr, not a source quote
    argv = list(sys.argv[1:] if argv is None else argv)
    restore = _stop_on_signals()
    try:
        ap = build_parser(_backend_class(argv))  # loads the profile: a stop may come already
        a = ap.parse_args(argv)
        if a.command is None:
            a = ap.parse_args(["draw", *argv])
        return {"draw": cmd_draw, "list": cmd_list, "check": cmd_check, "export": cmd_export,
                "reproduce": cmd_reproduce, "sweep": cmd_sweep, "score": cmd_score, "compare": cmd_compare,
                "place": cmd_place}[a.command](a)
    except ErgoframeError as exc:
        print(f"ergoframe: error: {exc.render(FLAGS)}{_notes(exc)}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt as exc:
        print(f"ergoframe: interrupted{_notes(exc)}", file=sys.stderr)
        return 130
    except _Stopped as exc:
        print(f"ergoframe: stopped by {signal.Signals(exc.signum).name}{_notes(exc)}", file=sys.stderr)
        return 128 + exc.signum
    except BrokenPipeError:  # `ergoframe list | head`: the reader left before the end
        null = os.open(os.devnull, os.O_WRONLY)  # so the exit-time flush has somewhere to go
        os.dup2(null, sys.stdout.fileno())
        os.close(null)
        return 1  # the output was cut short, as Python's own recipe reports it
    except OSError as exc:
        if exc.errno not in _NO_ROOM:
            raise
        # Outside a run directory's own writes (those are OutputErrors): e.g. a library's
        # cache (numba's) written on the way.
        where = f" {exc.filename}" if exc.filename else ""
        print(f"ergoframe: error: a write{where} failed: {exc.strerror} (the disk is full or a quota is reached)",
              file=sys.stderr)
        return 1
    finally:
        restore()


if __name__ == "__main__":
    sys.exit(main())
