"""Sweeps: a grid of drawing settings run on Dask distributed, one ordinary run directory per point.

A grid file (YAML) names ``fixed`` settings and ``axes``; every combination of axis values is a
point. A setting is any option of :func:`ergoframe.draw.draw` (``controller``, ``duration``,
``image``, …) or any field of the robot profile by dotted path (``pen.width``,
``controllers.eisac.horizon``, ``backend.params.frames``)::

    fixed: {robot: canvas, sample: letter, duration: 10}
    axes:
      controller: [cfec, eisac]
      pen.width: [0.00025, 0.0005]

The whole grid is validated before anything runs (:func:`load_grid`, :func:`resolve`): the
profile of every point is loaded and validated as ``ergoframe draw`` loads it, the draw
options go through the same pydantic models, every source is read. Each point is then drawn
by :func:`ergoframe.draw.draw` — the code path of ``ergoframe draw`` — on a Dask worker
(:func:`run_sweep`): a ``LocalCluster`` of worker processes by default, any running cluster
by its scheduler address. ``DIR`` gets::

    runs/<point>/          the run directory of each point (the contract of ``draw``)
    points/<point>.json    what became of it: its content hash, status, one-line error
    profiles/<hash>.yaml   the resolved profile of a point that sets profile fields
    index.csv, index.parquet   one row per point: axes, status, error, plan seconds, scorecard
    contact_sheet.png      every drawing, labelled

A point is finished when its record holds the same content hash (of its resolved profile,
draw settings, source bytes and the versions of ergoframe and the plugins used) and its run
directory is there with the summary.json the record names; finished points are skipped, so
an interrupted sweep resumes where it stopped. A run directory only ever appears whole
(:class:`ergoframe.run.RunDir`), and the record is written after it, so a point cut short
(a killed worker: Dask reschedules its task) is simply run again. Dask is imported only here,
when a sweep runs, so ``ergoframe draw`` never pays for it.
"""
from __future__ import annotations

import csv
import fcntl
import hashlib
import inspect
import io
import itertools
import json
import math
import os
import re
import shutil
import tempfile
import time
import uuid
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import yaml
from pydantic import BaseModel, ConfigDict, Field

from . import __version__, registry
from .draw import _choose_source, draw
from .errors import ErgoframeError, OutputError, ProfileError, UsageError, param
from .interfaces import nearest, quote
from .profile import Profile, load_profile, read_yaml_file, read_yaml_model
from .run import CONTRACT, Run, Settings, _WriterLock, write_atomic
from .score import Scorecard
from .target import CONTRASTS

__all__ = ["Point", "SweepResult", "load_grid", "resolve", "run_sweep", "run_point", "DRAW_OPTIONS",
           "INSTALL_HINT", "INDEX_COLUMNS", "local_cluster"]

INSTALL_HINT = 'sweeps run on Dask distributed, which is not installed: pip install "ergoframe[sweep]"'
MAX_POINTS = 100_000  # a grid larger than this is a typo in an axis, not an experiment
SHEET_TILES = 400  # the contact sheet shows at most this many drawings
_NOT_OPTIONS = {"out", "overwrite", "progress"}  # where and how a run is written: the sweep's own
# The options of ``draw``, from its signature, so a new option is an axis as soon as draw takes it.
DRAW_OPTIONS = tuple(["robot", *(p for p in inspect.signature(draw).parameters if p not in {"robot", *_NOT_OPTIONS})])
_SOURCES = ("image", "text", "sample")
_ALIASES = {"backend_param": "backend_params", "k": "coefficients"}  # draw's flag spellings
# Columns of the index after the axes; the scorecard's keys are ergoframe.score.Scorecard's.
_FIRST = ("point", "status", "error")
_SUMMARY_COLUMNS = ("controller", "dynamics", "duration", "plan_seconds", "metric_final")
_SCORE_COLUMNS = tuple(k for k in Scorecard.model_fields if k not in ("target", "coefficients"))
INDEX_COLUMNS = (*_FIRST, "<axes>", *_SUMMARY_COLUMNS, *_SCORE_COLUMNS, "wall_seconds", "ran", "run", "digest")


# -- the grid file ---------------------------------------------------------------------------
class GridFile(BaseModel):
    model_config = ConfigDict(extra="forbid")

    fixed: dict[str, Any] = Field(default_factory=dict, description="settings every point has")
    axes: dict[str, Any] = Field(description="setting: list of values; the points are every combination")


@dataclass(frozen=True)
class Point:
    """One point of a sweep, resolved: its run directory name, the values that make it a point
    (for the index), the keywords ``draw`` is called with, and its content hash."""

    name: str
    values: dict[str, Any]
    draw: dict[str, Any]
    digest: str
    profile_text: str | None = None  # the resolved profile, when the point sets profile fields

    @property
    def profile_file(self) -> str | None:
        """Its resolved profile's file name in ``DIR/profiles``: named by its content, so the
        points that share a profile share the file."""
        if self.profile_text is None:
            return None
        return f"{hashlib.sha256(self.profile_text.encode()).hexdigest()[:16]}.yaml"


def _key(name: str) -> str:
    """A setting's name as draw spells it: ``--backend-param`` → ``backend_params``."""
    if "." in name:
        return name
    k = name.lstrip("-").replace("-", "_")
    return _ALIASES.get(k.lower(), k)


def _unknown_setting(name: str, where: str) -> UsageError:
    sections = list(Profile.model_fields)
    sections.remove("source")
    head = name.split(".", 1)[0]
    if head in sections and "." not in name and head not in DRAW_OPTIONS:
        return UsageError(f"{where}: '{name}' is a section of the robot profile; name one of its fields "
                          f"by dotted path (e.g. 'pen.width', 'controllers.eisac.horizon')")
    return UsageError(f"{where}: '{name}' is neither an option of draw ({', '.join(DRAW_OPTIONS)}) nor a profile "
                      f"field by dotted path (sections: {', '.join(sections)}).{nearest(name, [*DRAW_OPTIONS, *sections])}")


def load_grid(path: str | Path) -> list[Point]:
    """Every point of the grid file at ``path``, validated (see the module doc). Any problem
    with the file or any point is a one-line UsageError naming the file."""
    path = Path(path)
    try:
        grid = read_yaml_model(path, GridFile, "sweep grid")  # bounded and checked like a profile
    except ProfileError as exc:
        raise UsageError(str(exc)) from None
    where = str(path)
    fixed = {}
    for k, v in grid.fixed.items():
        fixed[_key(k)] = v
    axes: dict[str, list] = {}
    if not grid.axes:
        raise UsageError(f"{where}: 'axes' is empty; name at least one setting and its values")
    for k, values in grid.axes.items():
        key = _key(k)
        if not isinstance(values, list):
            raise UsageError(f"{where}: axis '{k}' must be a list of values; got {quote(values)} "
                             f"(a setting every point shares belongs under 'fixed')")
        if not values:
            raise UsageError(f"{where}: axis '{k}' is empty; give it at least one value")
        seen = []
        for v in values:
            if v in seen:
                raise UsageError(f"{where}: axis '{k}' lists {quote(v)} twice")
            seen.append(v)
        if key in fixed or key in axes:
            raise UsageError(f"{where}: '{k}' is set twice (in 'fixed' and 'axes', or under two spellings)")
        axes[key] = values
    for key in [*fixed, *axes]:
        if "." not in key and key not in DRAW_OPTIONS:
            raise _unknown_setting(key, where)
    count = math.prod(len(v) for v in axes.values())
    if count > MAX_POINTS:
        raise UsageError(f"{where}: the axes make {count:,} points; a sweep has at most {MAX_POINTS:,}")
    combos = [dict(zip(axes, c)) for c in itertools.product(*axes.values())]
    names = _names(combos)
    return resolve([(n, c) for n, c in zip(names, combos)], fixed=fixed, where=where, base=path.parent)


def _text(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, str):
        return Path(v).stem if ("/" in v or "." in v and Path(v).suffix.lower() in
                                (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".yaml", ".yml")) else v
    return json.dumps(v, separators=(",", ":"), sort_keys=True, default=str)


def _names(combos: list[dict]) -> list[str]:
    """Run directory names from the axis values, ``controller=eisac_pen.width=0.0005``; long or
    clashing ones end with a short hash of their values."""
    out = []
    for c in combos:
        name = "_".join(f"{k}={_text(v)}" for k, v in c.items())
        name = re.sub(r"[^A-Za-z0-9._=+,-]+", "-", name).strip(".-") or "point"
        out.append(name)
    clash = {n for n, c in Counter(out).items() if c > 1}
    for i, (n, c) in enumerate(zip(out, combos)):
        if n in clash or len(n) > 96:
            h = hashlib.sha256(json.dumps(c, sort_keys=True, default=str).encode()).hexdigest()[:8]
            out[i] = f"{n[:80]}-{h}"
    return out


# -- resolving and validating points --------------------------------------------------------
def _set_path(doc: dict, path: str, value: Any, where: str) -> None:
    parts = path.split(".")
    node = doc
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        elif not isinstance(nxt, dict):
            head = ".".join(parts[:i + 1])
            raise UsageError(f"{where}: '{path}': '{head}' is {quote(nxt)} in the profile, "
                             "not a section with fields")
        node = nxt
    node[parts[-1]] = value


def _plugin_versions(profile: Profile, s: Settings) -> dict[str, str]:
    used = {"controller": s.controller, "dynamics": s.dynamics, "backend": profile.backend.name}
    out = {}
    for kind, name in used.items():
        spec = registry.specs(kind).get(name)
        out[f"{kind}:{name}"] = spec.version if spec is not None else "?"
    return out


class _Resolver:
    """Loads each distinct profile and source once, however many points share it."""

    def __init__(self, where: str, base: Path, tmp: Path):
        self.where, self.base, self.tmp = where, base, tmp
        self.profiles: dict[str, tuple[Profile, str | None]] = {}
        self.sources: dict[tuple, dict] = {}

    def path_like(self, value: Any) -> Any:
        """A relative path in the grid is relative to the grid file (the workers' directory
        may be another): made absolute."""
        if isinstance(value, str) and value and not os.path.isabs(value):
            return str((self.base / value).absolute())
        return value

    def profile(self, robot: str, fields: dict[str, Any], at: str) -> tuple[Profile, str | None]:
        """(the profile, its resolved YAML text when the point sets fields)."""
        key = json.dumps([robot, fields], sort_keys=True, default=str)
        if key in self.profiles:
            return self.profiles[key]
        try:
            base = load_profile(robot)
        except ErgoframeError as exc:
            raise UsageError(f"{at}: robot: {exc}") from None
        if not fields:
            got = (base, None)
        else:
            doc = read_yaml_file(Path(base.source), "robot profile")
            for path, value in fields.items():
                _set_path(doc, path, value, at)
            text = f"# {base.name} ({base.source}) with {', '.join(fields)} set by the sweep {self.where}\n" + \
                yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)
            tmp = self.tmp / f"{len(self.profiles)}.yaml"
            tmp.write_text(text)
            try:
                prof = load_profile(tmp)  # exactly as draw loads a profile: every field, every plugin section
            except ErgoframeError as exc:
                said = str(exc).replace(f"{tmp}: ", "").replace(str(tmp), "the profile")
                raise UsageError(f"{at}: {said}") from None
            got = (prof, text)
        self.profiles[key] = got
        return got

    def source(self, profile: Profile, options: dict, at: str) -> dict:
        given = {k: options.get(k) for k in _SOURCES}
        key = (json.dumps(given, sort_keys=True, default=str), profile.canvas.width / profile.canvas.height)
        if key not in self.sources:
            try:
                _choose_source(profile, **given)  # draw's own reading: a missing image, unknown sample, bad text
            except ErgoframeError as exc:
                raise UsageError(f"{at}: {exc}") from None
            ident = {k: v for k, v in given.items() if v is not None}
            if given["image"] is not None:  # its bytes, not its path: a moved image is the same drawing
                ident["image"] = hashlib.sha256(Path(given["image"]).read_bytes()).hexdigest()
            self.sources[key] = ident
        return self.sources[key]


def resolve(points: Iterable[tuple[str, Mapping[str, Any]]], fixed: Mapping[str, Any] | None = None,
            where: str = "sweep", base: str | Path = ".") -> list[Point]:
    """``(name, settings)`` pairs (draw options and dotted profile fields, as in a grid file;
    ``fixed`` is added to each) as validated :class:`Point`\\ s. A bad setting is a one-line
    UsageError naming ``where`` and the point; nothing is written."""
    fixed = {_key(k): v for k, v in (fixed or {}).items()}
    out = []
    with tempfile.TemporaryDirectory(prefix="ergoframe-sweep-") as tmp:
        r = _Resolver(where, Path(base), Path(tmp))
        for name, values in points:
            values = {_key(k): v for k, v in values.items()}
            at = f"{where}: point {name}"
            settings = {**fixed, **values}
            for key in settings:
                if "." not in key and key not in DRAW_OPTIONS:
                    raise _unknown_setting(key, where)
            options = {k: v for k, v in settings.items() if "." not in k}
            fields = {k: v for k, v in settings.items() if "." in k}
            robot = options.pop("robot", None) or "canvas"
            if not isinstance(robot, str):
                raise UsageError(f"{at}: robot must be a profile name or a .yaml path; got {quote(robot)}")
            if robot.endswith((".yaml", ".yml")) or "/" in robot:
                robot = r.path_like(robot)
            if options.get("image") is not None:
                options["image"] = r.path_like(str(options["image"]))
            profile, text = r.profile(robot, fields, at)
            given = {k: options.get(k) for k in Settings.model_fields if k in DRAW_OPTIONS}
            try:
                s = Settings.resolve(profile.draw, **given)
            except ErgoframeError as exc:
                raise UsageError(f"{at}: {exc}") from None
            for kind in ("controller", "dynamics"):
                chosen = getattr(s, kind)
                if chosen not in registry.names(kind):
                    raise UsageError(f"{at}: no installed {kind} '{chosen}'. Valid: {', '.join(registry.names(kind))}."
                                     f"{nearest(chosen, registry.names(kind))}")
            contrast = options.get("contrast")
            if contrast is not None and contrast not in CONTRASTS:
                raise UsageError(f"{at}: contrast {quote(contrast)} is not a contrast mode. Valid: {', '.join(CONTRASTS)}")
            bp = options.get("backend_params")
            if bp is not None:
                if not isinstance(bp, dict):
                    raise UsageError(f"{at}: backend_params must be a mapping KEY: VALUE; got {quote(bp)}")
                try:
                    profile.plugin_params("backend", profile.backend.name, bp,
                                          overrides_source=param("backend_params"))
                except ErgoframeError as exc:
                    raise UsageError(f"{at}: {exc}") from None
            source = r.source(profile, options, at)
            resolved = {
                "ergoframe": __version__,
                "plugins": _plugin_versions(profile, s),
                "profile": profile.model_dump(mode="json"),
                "settings": s.model_dump(mode="json", exclude={"controller_params"}),
                "contrast": contrast or profile.draw.contrast,
                "source": source,
                "options": {k: v for k, v in options.items() if k not in (*Settings.model_fields, *_SOURCES, "contrast")},
            }
            digest = hashlib.sha256(json.dumps(resolved, sort_keys=True, default=str).encode()).hexdigest()
            kwargs = {k: v for k, v in options.items() if v is not None}
            kwargs["robot"] = robot if text is None else None  # set to the profile's file when the sweep runs
            out.append(Point(name=name, values=dict(values), draw=kwargs, digest=digest, profile_text=text))
    dup = next((n for n, c in Counter(p.name for p in out).items() if c > 1), None)
    if dup is not None:
        raise UsageError(f"{where}: two points are both named {dup!r}")
    return out


# -- one point, on a worker ------------------------------------------------------------------
def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _read_record(path: Path) -> dict | None:
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def finished(task: Mapping[str, Any], retry_failed: bool = False) -> dict | None:
    """The record of ``task`` if it needs no work: the same content hash, and either done with
    its complete run directory still holding the summary.json the record names, or failed
    (unless ``retry_failed``)."""
    rec = _read_record(Path(task["record"]))
    if rec is None or rec.get("digest") != task["digest"]:
        return None
    if rec.get("status") == "failed":
        return None if retry_failed else rec
    run = Path(task["run_dir"])
    try:
        if rec.get("status") == "done" and all((run / f).is_file() for f in CONTRACT) \
                and _sha256(run / "summary.json") == rec.get("summary_sha256"):
            return rec
    except OSError:
        pass
    return None


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, ErgoframeError):
        text = str(exc)
    else:  # a plugin's bug, not a user mistake: its type says which
        text = f"{type(exc).__name__}: {exc}"
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
    return " ".join(lines)[:2000] or type(exc).__name__


def run_point(task: Mapping[str, Any]) -> dict:
    """Draw one point (a task of :func:`run_sweep`) with :func:`ergoframe.draw.draw` and write
    its record; returns the record. Run on a Dask worker. A point that fails is a record with
    its one-line error, not an exception: the other points go on."""
    rec = finished(task, task.get("retry_failed", False))
    if rec is not None:  # done before: a task rescheduled after its worker died having finished it
        return {**rec, "ran": False}
    t0 = time.perf_counter()
    rec = {"point": task["name"], "digest": task["digest"], "worker_pid": os.getpid()}
    try:
        res = draw(**task["draw"], out=task["run_dir"], overwrite=True)
        rec.update(status="done", summary_sha256=_sha256(Path(res.out) / "summary.json"),
                   metric_final=res.record.metric_final, plan_seconds=res.record.plan_seconds)
    except Exception as exc:  # noqa: BLE001 — recorded; KeyboardInterrupt and stops still end the worker
        rec.update(status="failed", error=_one_line(exc))
    rec["wall_seconds"] = time.perf_counter() - t0
    write_atomic(Path(task["record"]), (json.dumps(rec, indent=2, allow_nan=False) + "\n").encode())
    return {**rec, "ran": True}


# -- the sweep --------------------------------------------------------------------------------
@dataclass
class SweepResult:
    out: Path
    records: dict[str, dict]  # point name → its record ("ran": whether this invocation drew it)
    points: list[Point] = field(default_factory=list)
    dashboard: str | None = None

    @property
    def ran(self) -> int:
        return sum(bool(r.get("ran")) for r in self.records.values())

    @property
    def failed(self) -> dict[str, str]:
        return {n: r.get("error", "") for n, r in self.records.items() if r.get("status") != "done"}

    def run(self, name: str) -> Path:
        return self.out / "runs" / name


class _SweepLock:
    """``DIR/.sweep.lock``, flock-ed while one sweep writes ``DIR``: two sweeps into one
    directory would clean each other's half-written runs."""

    def __init__(self, out: Path):
        self.path = out / ".sweep.lock"
        self.fd: int | None = None

    def __enter__(self):
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            self.fd = None
            raise OutputError(f"{param('out')} {self.path.parent}: another sweep is writing there now") from None
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            os.close(self.fd)  # the file stays: removing it would race a sweep about to lock it


def _clean_stale(runs: Path, names: Iterable[str]) -> None:
    """Remove what a killed writer left of a run (``.NAME.*.partial``, its lock file): never a
    run, and nothing another process is writing now."""
    for name in names:
        out = runs / name
        if _WriterLock.busy(out):
            continue
        for p in runs.glob(f".{glob_escape(name)}.*.partial"):
            shutil.rmtree(p, ignore_errors=True)
        try:
            (runs / f".{name}.lock").unlink()
        except OSError:
            pass


def glob_escape(text: str) -> str:
    return re.sub(r"([*?\[])", r"[\1]", text)


def _dask():
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ErgoframeError(INSTALL_HINT) from None
    return Client, LocalCluster, as_completed


def cpu_count() -> int:
    """The cores this process may run on (a container's or taskset's share, not the machine's)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


@dataclass
class _Engine:
    client: Any
    cluster: Any
    where: str

    def close(self):
        import logging

        quiet = logging.getLogger("distributed")
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)  # closing a cluster logs comm errors of its dying workers
        try:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()
        finally:
            quiet.setLevel(level)


# Dask's nanny starts each worker with one BLAS/OpenMP thread. The number of BLAS threads changes
# the order of floating-point sums, and a chaotic pen path amplifies the last bit: the workers
# keep this process's settings, so a point is drawn bit for bit as `ergoframe draw` draws it here.
_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def local_cluster(n_workers: int, **kwargs):
    """A ``LocalCluster`` of ``n_workers`` processes of one thread each, whose workers have this
    process's environment (see _THREAD_VARS), its dashboard on 127.0.0.1:8787 (or a free port)."""
    import logging

    import dask

    _dask()
    from dask.distributed import LocalCluster

    environ = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ", {}).items()
               if k not in _THREAD_VARS}
    options = {"n_workers": n_workers, "threads_per_worker": 1, "processes": True,
               "dashboard_address": "127.0.0.1:8787", "silence_logs": logging.CRITICAL, **kwargs}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "port 8787 is in use, using another": the address is printed anyway
        return LocalCluster(**options)


def _engine(scheduler: str | None, workers: int | None, pending: int) -> _Engine:
    Client, LocalCluster, _ = _dask()
    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise UsageError(f"{param('scheduler')} {scheduler}: cannot connect to a Dask scheduler ({first})") from None
        return _Engine(client, None, f"the cluster at {scheduler}")
    n = max(1, min(workers or cpu_count(), pending))
    cluster = local_cluster(n)
    return _Engine(Client(cluster), cluster, f"a local cluster of {n} worker process{'es' * (n > 1)}")


def run_sweep(points: list[Point], out: str | Path, scheduler: str | None = None, workers: int | None = None,
              progress: Callable[[str, dict], None] | None = None, retry_failed: bool = False,
              require_dask: bool = True) -> SweepResult:
    """Draw every point not yet finished into ``out/runs/<point>`` on Dask — the cluster at
    ``scheduler``, else a LocalCluster of ``workers`` processes (default one per core) — then
    write the index and the contact sheet. ``progress(event, data)`` hears ``"start"``
    (total, pending, where, dashboard), ``"point"`` (each record as it comes) and ``"end"``.
    Without Dask, ``require_dask=False`` draws the points here, one after another."""
    if require_dask:
        _dask()  # before anything is written: without Dask, say how to install it
    out = Path(out).absolute()
    if out.exists() and not out.is_dir():
        raise OutputError(f"{param('out')} {out}: exists and is not a directory")
    runs, recs, profs = out / "runs", out / "points", out / "profiles"
    emit = progress or (lambda event, data: None)
    # a scheduler that cannot be reached is an error before anything is written
    engine = _engine(scheduler, workers, len(points)) if scheduler else None
    try:
        try:
            for d in (runs, recs, profs):
                d.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{param('out')} {out}: cannot write there ({exc.strerror or exc})") from None
        with _SweepLock(out):
            _clean_stale(runs, (p.name for p in points))
            tasks = []
            for p in points:
                kwargs = dict(p.draw)
                if p.profile_text is not None:
                    prof = profs / p.profile_file
                    if not prof.is_file() or prof.read_text() != p.profile_text:
                        write_atomic(prof, p.profile_text.encode())
                    kwargs["robot"] = str(prof)
                tasks.append({"name": p.name, "digest": p.digest, "draw": kwargs, "run_dir": str(runs / p.name),
                              "record": str(recs / f"{p.name}.json"), "retry_failed": retry_failed})
            records: dict[str, dict] = {}
            todo = []
            for t in tasks:
                rec = finished(t, retry_failed)
                if rec is None:
                    todo.append(t)
                else:
                    records[t["name"]] = {**rec, "ran": False}
            result = SweepResult(out=out, records=records, points=list(points))
            if todo and engine is None:
                try:
                    engine = _engine(None, workers, len(todo))
                except ErgoframeError as exc:
                    if require_dask or str(exc) != INSTALL_HINT:
                        raise
            started = time.time()
            try:
                _run(engine, todo, records, emit, result)
            finally:
                if engine is not None:
                    engine.close()
                    engine = None
                _clean_stale(runs, (p.name for p in points))
                for t in todo:  # stopped early: what the workers finished before they were told to stop
                    if t["name"] not in records and (rec := finished(t, retry_failed)) is not None:
                        records[t["name"]] = {**rec, "ran": Path(t["record"]).stat().st_mtime >= started}
                write_index(result)
                emit("end", {"index": str(out / "index.csv")})
            contact_sheet(result, out / "contact_sheet.png")
    finally:
        if engine is not None:
            engine.close()
    return result


def _run(engine: _Engine | None, todo: list[dict], records: dict, emit, result: SweepResult) -> None:
    """Draw the tasks on the engine's cluster (here, one after another, without one), as they come."""
    if engine is not None:
        result.dashboard = engine.client.dashboard_link
    where = engine.where if engine else ("this process, one point after another (Dask is not installed)" if todo else "")
    emit("start", {"total": len(result.points), "pending": len(todo), "dashboard": result.dashboard, "where": where})
    if engine is None:
        for t in todo:
            records[t["name"]] = rec = run_point(t)
            emit("point", rec)
        return
    if not todo:
        return
    _, _, as_completed = _dask()
    token = uuid.uuid4().hex[:8]  # keys of this invocation: never an old result the cluster still holds
    futures = engine.client.map(run_point, todo, key=[f"ergoframe-{t['name']}-{token}" for t in todo], pure=False)
    by_key = {f.key: t for f, t in zip(futures, todo)}
    for fut in as_completed(futures):
        t = by_key[fut.key]
        try:
            rec = fut.result()
        except Exception as exc:  # noqa: BLE001 — e.g. KilledWorker: the point's worker died each time
            rec = {"point": t["name"], "digest": t["digest"], "status": "failed",
                   "error": f"the Dask task failed: {_one_line(exc)}", "ran": True}  # no record: retried next time
        records[t["name"]] = rec
        emit("point", rec)


# -- the index and the contact sheet ---------------------------------------------------------
def _cell(v: Any) -> Any:
    return v if v is None or isinstance(v, (bool, int, float, str)) else json.dumps(v, sort_keys=True, default=str)


def index_rows(result: SweepResult) -> list[dict[str, Any]]:
    """One row per point, in grid order: its axis values, status, error, and for a finished
    point the numbers of its summary.json (read back, so they recompute from its files)."""
    axes = list(dict.fromkeys(k for p in result.points for k in p.values))
    rows = []
    for p in result.points:
        rec = result.records.get(p.name)
        status = "pending" if rec is None else rec.get("status", "failed")
        row: dict[str, Any] = {"point": p.name, "status": status, "error": (rec or {}).get("error")}
        row.update({a: _cell(p.values.get(a)) for a in axes})
        summary = None
        if status == "done":
            try:
                summary = Run.open(result.run(p.name)).summary
            except ErgoframeError as exc:
                row.update(status="failed", error=f"its run directory cannot be read back: {exc}")
        for k in _SUMMARY_COLUMNS:
            row[k] = getattr(summary, k, None) if summary else None
        card = summary.scorecard if summary else None
        for k in _SCORE_COLUMNS:
            row[k] = getattr(card, k, None) if card is not None else None
        row["wall_seconds"] = (rec or {}).get("wall_seconds")
        row["ran"] = bool((rec or {}).get("ran", False))
        row["run"] = f"runs/{p.name}" if summary else None
        row["digest"] = p.digest
        rows.append(row)
    return rows


def _columns(rows: list[dict]) -> dict[str, list]:
    """The rows as columns, a column of mixed kinds (an axis of numbers and words) as text."""
    cols = {k: [r.get(k) for r in rows] for k in (rows[0] if rows else {})}
    for k, vals in cols.items():
        kinds = {type(v) for v in vals if v is not None}
        if kinds - {int, float} and len(kinds) > 1:
            cols[k] = [None if v is None else str(v) for v in vals]
        elif kinds == {int, float}:
            cols[k] = [None if v is None else float(v) for v in vals]
    return cols


def write_index(result: SweepResult) -> list[dict]:
    """index.csv and (with pyarrow) index.parquet, each written to a temporary name and renamed."""
    rows = index_rows(result)
    cols = _columns(rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(cols))
    for i in range(len(rows)):
        w.writerow(["" if cols[k][i] is None else (repr(cols[k][i]) if isinstance(cols[k][i], float) else cols[k][i])
                    for k in cols])
    write_atomic(result.out / "index.csv", buf.getvalue().encode())
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        (result.out / "index.parquet").unlink(missing_ok=True)  # never one that disagrees with index.csv
        return rows
    table = pa.table({k: pa.array(v) for k, v in cols.items()}) if cols else pa.table({})
    tmp = result.out / ".index.parquet.tmp"
    pq.write_table(table, tmp)
    os.replace(tmp, result.out / "index.parquet")
    return rows


def _label_lines(pen, font, name: str, note: str, width: int) -> list[str]:
    """The point's name over at most two lines (broken between settings), then ``note``; each
    line cut to ``width`` pixels."""
    def fit(text: str) -> str:
        if pen.textlength(text, font=font) <= width:
            return text
        while text and pen.textlength(text + "…", font=font) > width:
            text = text[:-1]
        return text + "…"

    lines, line = [], ""
    for part in name.split("_"):
        cand = f"{line}_{part}" if line else part
        if line and pen.textlength(cand, font=font) > width and len(lines) < 1:
            lines.append(line)
            cand = part
        line = cand
    lines.append(line)
    return [fit(t) for t in (*lines, note) if t]


def contact_sheet(result: SweepResult, path: Path, tile: int = 220) -> Path:
    """Every point's drawing.png, labelled with its name and ε (a failed point: its error)."""
    from matplotlib import font_manager
    from PIL import Image, ImageDraw, ImageFont

    points = result.points[:SHEET_TILES]
    cols = max(1, min(len(points), math.ceil(math.sqrt(len(points)))))
    rows = max(1, math.ceil(len(points) / cols))
    label_h = 52
    sheet = Image.new("RGB", (cols * tile, rows * (tile + label_h)), "white")
    try:  # matplotlib's own DejaVu Sans: it has ε, which PIL's default font lacks
        font = ImageFont.truetype(font_manager.findfont("DejaVu Sans"), 11)
    except OSError:
        font = ImageFont.load_default()
    pen = ImageDraw.Draw(sheet)
    for i, p in enumerate(points):
        x, y = (i % cols) * tile, (i // cols) * (tile + label_h)
        rec = result.records.get(p.name) or {}
        drawing = result.run(p.name) / "drawing.png"
        if rec.get("status") == "done" and drawing.is_file():
            with Image.open(drawing) as im:
                im = im.convert("RGB")
                im.thumbnail((tile - 12, tile - 12))
                sheet.paste(im, (x + (tile - im.width) // 2, y + (tile - im.height) // 2))
            pen.rectangle((x + 4, y + 4, x + tile - 5, y + tile - 5), outline=(200, 200, 200))
            try:
                note = f"ε = {Run.open(result.run(p.name)).summary.metric_final:.3g}"
            except ErgoframeError:
                note = ""
        else:
            pen.rectangle((x + 4, y + 4, x + tile - 5, y + tile - 5), fill=(235, 235, 235))
            note = f"{rec.get('status', 'pending')}: {rec.get('error') or 'not run'}"
        for j, text in enumerate(_label_lines(pen, font, p.name, note, tile - 10)):
            pen.text((x + 5, y + tile + 1 + 15 * j), text, fill=(0, 0, 0), font=font)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    sheet.save(tmp)
    os.replace(tmp, path)
    return path
