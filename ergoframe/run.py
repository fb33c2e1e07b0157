"""The run directory: its typed settings and summary, the writer and the reader.

A run directory holds the contract files (:data:`CONTRACT`) every backend leaves behind, plus
the backend's own files. It is written whole or not at all: files go into a hidden sibling
directory, each written to a temporary name and renamed, and the directory is renamed into
place only when the run succeeded (:class:`RunDir`). :func:`write_contract` writes the contract
files; :meth:`Run.open` reads a run back, validated, for ``export``, ``reproduce``, conformance
and any other tool.

``summary.json`` is described by :class:`Summary`, whose JSON Schema ships with the package
(:data:`SCHEMA_PATH`, see :func:`summary_schema`). Units: SI (m, s, rad) unless a key says
otherwise; every key's description in the schema ends with its unit in brackets ([1]:
dimensionless, [-]: not a quantity). Unit-suffix rule: a key carries no unit suffix when its
unit is SI or none; a suffix names any other unit (``_mm``, ``_n`` in backend keys). Keys that
carried an SI suffix before the schema existed keep their names (``path_length_m``,
``plan_seconds``, ``export_offset_m``), because other tools read them.
"""
from __future__ import annotations

import csv
import fcntl
import io
import json
import math
import os
import platform
import shutil
import signal
import stat
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic.json_schema import SkipJsonSchema

from . import __version__, render
from .errors import ErgoframeError, InputError, OutputError, PlanningError, UsageError, param
from .profile import (CANVAS_RANGE, DT_RANGE, MAX_ASPECT, MAX_COEFFICIENTS, MAX_DETAIL, MAX_DURATION, MAX_SEED,
                      MAX_STEPS, PEN_WIDTH_RANGE)
from .score import Drawing, Scorecard, score

__all__ = ["CONTRACT", "SCHEMA_VERSION", "SCHEMA_PATH", "MAX_STEPS", "Settings", "Summary", "CanvasSize",
           "Run", "Trajectory", "RunDir", "write_contract", "summary_schema", "uniform_path", "likeness",
           "read_csv", "write_atomic"]

# The files every run directory holds, whatever the backend.
CONTRACT = ("summary.json", "trajectory.csv", "target.png", "metric.csv", "drawing.png", "report.png")
SCHEMA_VERSION = 1
SCHEMA_FILE = "summary.schema.json"
SCHEMA_PATH = Path(__file__).with_name(SCHEMA_FILE)
METRIC_ROWS = 3000  # metric.csv rows at most
MAX_TARGET_SIDE = 16_384  # target.png is TARGET_WIDTH_PX wide, at most MAX_ASPECT times that high
MAX_TABLE_BYTES = 2**30  # trajectory.csv of MAX_STEPS samples with a backend's columns is far less
MAX_SUMMARY_BYTES = 16 * 2**20  # a summary.json larger than this is not one ergoframe wrote


def _q(description: str, unit: str, default: Any = ..., **kw) -> Any:
    """A field whose description ends with its unit, as every summary key's does."""
    return Field(default, description=f"{description} [{unit}]", **kw)


# -- models --------------------------------------------------------------------------------
FEEDBACKS = ("none", "computed", "camera")
LATER_KEYS = ("ink", "feedback", "detail", "duration_range", "duration_needed")  # keys a summary of this schema version may lack (their defaults apply)


class Settings(BaseModel):
    """What a run was asked to do: the profile's draw defaults with the caller's overrides.

    Built by :meth:`resolve` from ``draw()``'s arguments (a bad value is a :class:`UsageError`
    naming the parameter) and read back from summary.json, whose keys these are.
    """

    model_config = ConfigDict(extra="forbid")

    controller: str = _q("controller plugin (registry name)", "-")
    dynamics: str = _q("dynamics plugin (registry name)", "-")
    duration: float = _q("seconds of drawing", "s", gt=0, le=MAX_DURATION, allow_inf_nan=False)
    duration_range: list[float] | None = _q(
        "the two durations the target's need chose between (the profile's duration and max_duration): "
        "duration is the first if duration_needed is at most it, else the second; null: the "
        "duration was exact (given, the profile has no max_duration, or the controller does not say what "
        "its tones need)", "s", None,
        min_length=2, max_length=2)
    duration_needed: float | None = _q(
        "the drawing time the controller said the target's tones need (Controller.time_needed), when the "
        "duration followed it; null otherwise", "s", None, ge=0, allow_inf_nan=False)
    dt: float = _q("control period", "s", ge=DT_RANGE[0], le=DT_RANGE[1], allow_inf_nan=False)
    coefficients: int = _q("K, Fourier coefficients per axis", "1", ge=1, le=MAX_COEFFICIENTS)
    seed: int = _q("random seed (the start direction)", "1", ge=0, le=MAX_SEED)
    fit: str = _q("how the image fitted the canvas: contain, cover or crop:x0,y0,x1,y1 (fractions of the "
                  "image's width and height from its top-left corner); contain in a run written before "
                  "this key", "-", "contain")
    ink: bool = _q("the ink model was planned with (pen footprint, tone, pen lifts); false: the paper's "
                   "point pen, and in a run written before this key", "-", False)
    feedback: str = _q("what the plan was replanned from: none (open loop), computed (the ink model of "
                       "the plan so far) or camera (the backend's camera); none in a run written before "
                       "this key", "-", "none")
    detail: float = _q("the target's detail step: the fitted image sharpened by this amount of unsharp "
                       "masking (ergoframe.target.sharpen); 0 in a run written before this key", "1", 0.0,
                       ge=0, le=MAX_DETAIL, allow_inf_nan=False)
    controller_params: dict[str, Any] = _q("the controller's parameters (units: its Params)", "-",
                                           default_factory=dict)

    @field_validator("fit")
    @classmethod
    def _fit(cls, value: str) -> str:
        from .target import fit_spec

        return fit_spec(value)

    @field_validator("feedback")
    @classmethod
    def _feedback(cls, value: str) -> str:
        if value not in FEEDBACKS:
            raise ValueError(f"'{value}' is not a feedback; choose from {', '.join(FEEDBACKS)}")
        return value

    @model_validator(mode="after")
    def _steps(self) -> "Settings":
        if self.dt > self.duration:
            raise UsageError(f"{param('dt')} ({self.dt:g} s) must not exceed {param('duration')} "
                             f"({self.duration:g} s)")
        if self.duration / self.dt > MAX_STEPS:
            raise UsageError(f"{param('duration')} / {param('dt')} is {self.duration / self.dt:.3g} steps; "
                             f"at most {MAX_STEPS:,} are allowed: raise {param('dt')} or shorten "
                             f"{param('duration')}")
        if self.duration_range is not None:
            lo, hi = self.duration_range
            if not 0 < lo <= self.duration <= hi:
                raise UsageError(f"{param('duration')} ({self.duration:g} s) is outside its range "
                                 f"[{lo:g}, {hi:g}] s")
        return self

    def replace(self, **update: Any) -> "Settings":
        """A copy with ``update``, validated (a bad value is a UsageError naming its parameter)."""
        try:
            return type(self).model_validate({**self.model_dump(), **update})
        except ValidationError as exc:
            raise _user_error(type(self), exc) from None

    @classmethod
    def resolve(cls, defaults: Any, **given: Any) -> "Settings":
        """The settings from ``given`` values, each None taken from ``defaults`` (a profile's
        ``draw`` section). A bad value raises a UsageError that names its parameter."""
        values = {k: getattr(defaults, k) if v is None else v for k, v in given.items()}
        try:
            return cls.model_validate(values)
        except ValidationError as exc:
            raise _user_error(cls, exc) from None


class CanvasSize(BaseModel):
    """The canvas, within the bounds a profile's canvas has (ergoframe.profile.CANVAS_RANGE)."""

    model_config = ConfigDict(extra="forbid")
    width: float = _q("drawing area width", "m", ge=CANVAS_RANGE[0], le=CANVAS_RANGE[1], allow_inf_nan=False)
    height: float = _q("drawing area height", "m", ge=CANVAS_RANGE[0], le=CANVAS_RANGE[1], allow_inf_nan=False)

    @model_validator(mode="after")
    def _aspect(self) -> "CanvasSize":
        if max(self.width / self.height, self.height / self.width) > MAX_ASPECT:
            raise ValueError(f"a canvas is at most {MAX_ASPECT:g}:1; got {self.width:g} × {self.height:g} m")
        return self


class Summary(Settings):
    """summary.json: what was drawn, with what, and how well. Backends add keys of their own
    (allowed; their names and units are the backend's)."""

    model_config = ConfigDict(extra="allow", title="ergoframe run summary (summary.json)")

    schema_version: int = _q("version of this schema; 0: a run written before summary.json had one "
                             "(same keys)", "-", 0, ge=0, le=SCHEMA_VERSION)
    robot: str = _q("robot profile name", "-")
    profile: str = _q("path of the robot profile file", "-")
    backend: str = _q("backend plugin (registry name)", "-")
    source: str = _q("what was drawn: an image path, text:TEXT or sample:NAME", "-")
    canvas: CanvasSize = _q("the drawing area (canvas frame: origin bottom-left, x right, y up)", "-")
    pen_width: float = _q("width of the line the pen leaves", "m", ge=PEN_WIDTH_RANGE[0], le=PEN_WIDTH_RANGE[1],
                          allow_inf_nan=False)
    metric_final: float = _q("ε, the ergodic metric of the executed path (c_k and φ_k are "
                             "coefficients of densities on the canvas, hence the unit)", "1/m²",
                             ge=0, allow_inf_nan=False)
    metric_uniform: float = _q("ε of uniform ink over the canvas, for scale", "1/m²", ge=0, allow_inf_nan=False)
    likeness: float = _q("Pearson correlation of the path's blurred time density and the target",
                         "1", ge=-1, le=1, allow_inf_nan=False)
    path_length_m: float = _q("length of the pen-down path", "m", ge=0, allow_inf_nan=False)
    ink_coverage: float = _q("path length × pen width / canvas area", "1", ge=0, allow_inf_nan=False)
    ink_fraction: float = _q("share of drawing.png's pixels that are dark", "1", ge=0, le=1, allow_inf_nan=False)
    plan_seconds: float = _q("wall-clock time the controller took to plan", "s", ge=0, allow_inf_nan=False)
    samples: int = _q("rows of trajectory.csv", "1", ge=0)
    dynamics_params: dict[str, Any] = _q("the dynamics model's parameters (units: its Params)", "-")
    plan_info: dict[str, Any] = _q("what the controller reports about its plan", "-")
    scorecard: Scorecard | SkipJsonSchema[None] = _q(
        "the drawing scored against the image the user gave: ε at K, tones, structure, ink and time on the "
        "robot (ergoframe.score; absent: a run written before the scorecard existed)", "-", None)
    files: list[str] | SkipJsonSchema[None] = _q("the files of this run directory as written, summary.json "
                                                 "included (absent: a run written before the list existed)",
                                                 "-", None)
    ergoframe_version: str = _q("version of ergoframe that wrote the run", "-")
    python: str = _q("Python version that wrote the run", "-")
    # Written by export only (a run re-executed on another robot).
    exported_from: str | SkipJsonSchema[None] = _q("export: the run directory the path came from", "-", None)
    export_scale: float | SkipJsonSchema[None] = _q("export: uniform scale from the run's canvas to this one",
                                                    "1", None, gt=0, allow_inf_nan=False)
    export_offset_m: list[float] | SkipJsonSchema[None] = _q(
        "export: offset (x, y) of the scaled drawing on this canvas", "m", None, min_length=2, max_length=2)

    @property
    def size(self) -> tuple[float, float]:
        return (self.canvas.width, self.canvas.height)

    def to_json(self) -> dict[str, Any]:
        """The JSON object summary.json holds: what a reader looks for first, then the other
        fields, then the backend's keys; export's keys only when set."""
        d = self.model_dump(mode="json")
        for key in ("exported_from", "export_scale", "export_offset_m", "files", "scorecard"):
            if d.get(key) is None:
                d.pop(key, None)
        first = ("schema_version", "robot", "profile", "backend", "controller", "dynamics", "source")
        return {**{k: d.pop(k) for k in first}, **d}


def summary_schema() -> dict[str, Any]:
    """The JSON Schema of summary.json, generated from :class:`Summary` (what is shipped as
    :data:`SCHEMA_PATH`; regenerate that file with ``write_schema()`` when the model changes)."""
    schema = Summary.model_json_schema(mode="serialization")
    # Required: every key the writer always writes (export's keys only when exporting).
    # ink and feedback are newer than schema version 1: a run without them is still valid.
    schema["required"] = [k for k in schema["properties"] if not k.startswith("export") and k not in LATER_KEYS]
    doc = (__doc__ or "").split("``summary.json`` is described", 1)[1]
    unit_rule = doc[doc.index("Units:"):].strip()
    schema["description"] = " ".join(f"{schema.get('description', '')} {unit_rule}".replace("``", "'").split())
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"urn:ergoframe:run-summary:{SCHEMA_VERSION}", **schema}


def write_schema(path: Path = SCHEMA_PATH) -> None:
    path.write_text(json.dumps(summary_schema(), indent=2, ensure_ascii=False) + "\n")


# -- validation messages -------------------------------------------------------------------
_UNIT_WORDS = {"s": "seconds", "m": "metres"}


def _field_at(model: type[BaseModel], loc: tuple) -> Any:
    info = None
    for part in loc:
        if not (isinstance(model, type) and issubclass(model, BaseModel)) or part not in model.model_fields:
            return None
        info = model.model_fields[part]
        model = info.annotation
    return info


def _requirement(info) -> str:
    """What a field must be, from its type, unit and bounds: 'a number of seconds > 0'."""
    unit = (info.description or "").rpartition("[")[2].rstrip("]")
    kind = "a whole number" if info.annotation is int else "a number"
    if unit in _UNIT_WORDS:
        kind += f" of {_UNIT_WORDS[unit]}"
    b = {}
    for m in info.metadata:
        for key in ("gt", "ge", "lt", "le"):
            if getattr(m, key, None) is not None:
                b[key] = getattr(m, key)
    num = {k: str(v) if isinstance(v, int) else f"{v:g}" for k, v in b.items()}
    if "ge" in b and "le" in b:
        return f"{kind} between {num['ge']} and {num['le']}"
    parts = [f"{sym} {num[key]}" for key, sym in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")) if key in b]
    return " ".join([kind, " and ".join(parts)]).strip()


def _shown(v: Any, limit: int = 60) -> str:
    text = f"{v:g}" if isinstance(v, float) else repr(v) if isinstance(v, str) else str(v)
    return text if len(text) <= limit else text[:limit - 1] + "…"  # a message stays one short line


def _user_error(model: type[BaseModel], exc: ValidationError) -> ErgoframeError:
    err = exc.errors()[0]
    raised = (err.get("ctx") or {}).get("error")
    if isinstance(raised, ErgoframeError):
        return raised
    loc = err.get("loc", ())
    info = _field_at(model, loc) if loc else None
    name = ".".join(map(str, loc))
    if info is None:
        return UsageError(f"{param(name) if name.isidentifier() else name}: {err.get('msg', 'invalid')}")
    return UsageError(f"{param(name)} must be {_requirement(info)}. Got {_shown(err.get('input'))} instead.")


def _file_error(path: Path, model: type[BaseModel], exc: ValidationError) -> InputError:
    """One line naming the file and the field."""
    errs = exc.errors()
    err = errs[0]
    more = f" (+{len(errs) - 1} more)" if len(errs) > 1 else ""
    raised = (err.get("ctx") or {}).get("error")
    loc = err.get("loc", ())
    field = ".".join(map(str, loc))
    if isinstance(raised, ErgoframeError):
        return InputError(f"{path}: {raised}{more}")
    if err.get("type") == "missing":
        return InputError(f"{path}: missing field '{field}'{more}")
    info = _field_at(model, loc)
    if info is not None and err.get("type") not in ("dict_type", "model_type", "list_type"):
        what = f"must be {_requirement(info)}" if info.annotation in (int, float) else err.get("msg", "is invalid")
    else:
        what = err.get("msg", "is invalid")
    return InputError(f"{path}: field '{field}' {what}; got {_shown(err.get('input'))}{more}")


def _nonfinite(obj: Any, where: str = "") -> str | None:
    """The key path of the first non-finite number in a JSON value, or None."""
    if isinstance(obj, float):
        return where if not math.isfinite(obj) else None
    if isinstance(obj, dict):
        items = obj.items()
    elif isinstance(obj, (list, tuple)):
        items = enumerate(obj)
    else:
        return None
    for k, v in items:
        bad = _nonfinite(v, f"{where}.{k}" if where else str(k))
        if bad is not None:
            return bad
    return None


# -- the path ------------------------------------------------------------------------------
def uniform_path(t: np.ndarray, xy: np.ndarray, min_samples: int = 2000) -> np.ndarray:
    """The path sampled uniformly in time, at least ``min_samples`` points along its straight
    segments: c_k is a time average of the line the pen draws, not of a few vertices."""
    if len(t) < 2:
        return xy
    uniform = np.allclose(np.diff(t), t[1] - t[0], rtol=1e-6, atol=1e-12)
    if uniform and len(t) >= min_samples:
        return xy
    tu = np.linspace(t[0], t[-1], max(len(t), min_samples))
    return np.stack([np.interp(tu, t, xy[:, 0]), np.interp(tu, t, xy[:, 1])], 1)


def likeness(xy: np.ndarray, density: np.ndarray, size, n: int = 64, sigma: float = 1.5) -> float:
    """Pearson correlation of the blurred time density of the path and the target at n px wide."""
    Lx, Ly = size
    H = max(8, int(round(n * Ly / Lx)))
    hist, _, _ = np.histogram2d(Ly - xy[:, 1], xy[:, 0], bins=[H, n], range=[[0, Ly], [0, Lx]])
    a = cv2.GaussianBlur(hist.astype(float), (0, 0), sigma)
    b = cv2.GaussianBlur(cv2.resize(density, (n, H), interpolation=cv2.INTER_AREA), (0, 0), sigma)
    a, b = a.ravel() - a.mean(), b.ravel() - b.mean()
    den = np.linalg.norm(a) * np.linalg.norm(b)
    return float(a @ b / den) if den > 0 else 0.0


# -- the writer ----------------------------------------------------------------------------
def write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _run_files(out: Path) -> set[str]:
    """The files a run directory was written with: its summary's ``files``, or the contract's
    for a run written before summary.json listed them."""
    path = out / "summary.json"
    try:  # a user's own summary.json may be anything: a FIFO, gigabytes
        ours = path.is_file() and path.stat().st_size <= MAX_SUMMARY_BYTES
        files = json.loads(path.read_text()).get("files") if ours else None
    except (OSError, ValueError, AttributeError, RecursionError):
        files = None
    if isinstance(files, list) and all(isinstance(f, str) for f in files):
        return set(files)
    return set(CONTRACT)


# Signals that end a process by default. The CLI turns each into an exception, so a run being
# written is cleaned up; RunDir holds them back while it renames (see _signals_deferred).
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT", "SIGXCPU",
                                                  "SIGUSR1", "SIGUSR2", "SIGALRM") if hasattr(signal, n))


@contextmanager
def _signals_deferred():
    """Catchable stop signals wait until the block is done (they are delivered right after),
    so moving a run into place or removing its temporary directory is never cut in half."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


class _WriterLock:
    """``.NAME.lock`` beside a run directory, flock-ed while one ergoframe writes that run, so
    a second writer to the same ``out`` is refused instead of replacing the first one's run.
    The kernel releases the lock when the process dies, whatever kills it."""

    def __init__(self, out: Path):
        self.path = out.with_name(f".{out.name}.lock")
        self.fd: int | None = None

    @staticmethod
    def busy(out: Path) -> bool:
        """Whether another process is writing ``out`` now (nothing is created to find out)."""
        path = out.with_name(f".{out.name}.lock")
        try:
            fd = os.open(path, os.O_RDONLY)
        except OSError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            return False
        except OSError:
            return True
        finally:
            os.close(fd)

    def acquire(self) -> bool:
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                return False
            try:  # the holder before us may have removed the file after we opened it: retry
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self.fd = fd
                return True
            os.close(fd)

    def release(self) -> None:
        if self.fd is not None:
            try:
                os.unlink(self.path)
            except OSError:
                pass
            os.close(self.fd)
            self.fd = None


class RunDir:
    """Context manager: ``with RunDir(out) as run: run.write_json(...)``; on success the
    directory appears at ``out``, on an exception nothing is left behind (and an exception
    raised by a stop signal is one, when the CLI runs: it turns every catchable stop signal
    into one).

    An existing ``out`` is used only when it is empty, or when ``overwrite`` is set and it is an
    earlier run holding nothing but that run's files; a directory with anything else in it is
    never replaced. While a run is written to ``out``, a second writer to the same ``out`` is
    refused. With ``unique`` the run goes to ``out``, or ``out-2``, ``out-3``… if taken.
    Every failure to write is an OutputError naming ``out``.

    A file registered with :meth:`keep` (what was sent to a machine) survives a failed run:
    it is moved beside ``out`` as ``<out>.<name>``, and the exception gets a note saying where.
    """

    def __init__(self, out: str | Path, overwrite: bool = False, unique: bool = False):
        self.out = Path(out).absolute()
        self.overwrite, self.unique = overwrite, unique
        self.tmp: Path | None = None
        self._lock: _WriterLock | None = None
        self._kept: dict[str, str] = {}

    @staticmethod
    def check(out: str | Path, overwrite: bool = False) -> None:
        """Raise OutputError unless a run may be written to ``out`` (see the class doc)."""
        out = Path(out).absolute()
        if _WriterLock.busy(out):
            raise OutputError(f"{param('out')} {out}: another ergoframe run is being written there now; "
                              "wait for it to finish or choose a new path")
        RunDir._check(out, overwrite)

    @staticmethod
    def _check(out: Path, overwrite: bool) -> None:
        """:meth:`check` but for the writer lock (which is ours when this is called inside)."""
        if not out.exists():
            return
        if not out.is_dir():
            raise OutputError(f"{param('out')} {out}: exists and is not a directory")
        names = {p.name for p in out.iterdir()}
        if not names:
            return
        if "summary.json" not in names or not stat.S_ISREG(os.lstat(out / "summary.json").st_mode):
            raise OutputError(f"{param('out')} {out}: is a non-empty directory that is not an ergoframe run; "
                              "choose a new path")
        foreign = sorted(names - _run_files(out))
        if foreign:
            raise OutputError(f"{param('out')} {out}: holds {foreign[0]!r}, which is not a file of the run there; "
                              "nothing was replaced: choose a new path")
        if not overwrite:
            raise OutputError(f"{param('out')} {out}: holds an earlier run; choose a new path, or set "
                              f"{param('overwrite')} to replace it")

    def __enter__(self) -> "RunDir":
        parent = self.out.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{param('out')} {self.out}: cannot write there ({exc.strerror or exc})") from None
        try:
            with _signals_deferred():
                if not self.unique:
                    self._claim()
                    self._check(self.out, self.overwrite)
                self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=".partial", dir=parent))
                os.chmod(self.tmp, 0o777 & ~_umask())  # mkdtemp's 0700 would become the run's mode
        except BaseException as exc:  # a signal delivered as the block ends included
            self._cleanup()
            if isinstance(exc, OSError) and not isinstance(exc, OutputError):
                raise OutputError(f"{param('out')} {self.out}: cannot write there ({exc.strerror or exc})") from None
            raise
        return self

    def _claim(self) -> None:
        lock = _WriterLock(self.out)
        if not lock.acquire():
            raise OutputError(f"{param('out')} {self.out}: another ergoframe run is being written there now; "
                              "wait for it to finish or choose a new path")
        self._lock = lock

    def _cleanup(self) -> None:
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def keep(self, name: str, what: str) -> None:
        """Keep file ``name`` of this run if the run fails: ``what`` it holds (e.g. "the
        commands sent") names it in the note added to the exception."""
        self._kept[name] = what

    def _rescue(self, exc: BaseException) -> None:
        """Move the kept files out of the run being discarded, beside ``out``, never over
        an existing file; note where on ``exc``."""
        assert self.tmp is not None
        for name, what in self._kept.items():
            src = self.tmp / name
            if not src.is_file():
                continue
            flat = name.replace(os.sep, "_")
            for n in range(1, 1000):
                dest = self.out.with_name(f"{self.out.name}.{flat}" if n == 1 else f"{self.out.name}-{n}.{flat}")
                try:
                    os.link(src, dest)  # fails if dest exists: nothing is ever replaced
                except FileExistsError:
                    continue
                except OSError:  # no hard links here: a rename, after checking
                    if dest.exists():
                        continue
                    try:
                        os.replace(src, dest)
                    except OSError:
                        break
                if hasattr(exc, "add_note"):
                    exc.add_note(f"{what}: kept as {dest}")
                break

    def __exit__(self, exc_type, exc_value, tb) -> bool:
        assert self.tmp is not None
        with _signals_deferred():
            if exc_type is not None:
                try:
                    self._rescue(exc_value)
                finally:
                    self._cleanup()
                return False
            try:
                self._finish()
            except BaseException:
                self._cleanup()
                raise
            if self._lock is not None:
                self._lock.release()
                self._lock = None
        return False

    def _finish(self) -> None:
        assert self.tmp is not None
        try:
            if self.unique:
                self.out = self._claim_unique()
                os.replace(self.tmp, self.out)  # onto the empty directory just claimed
            else:
                self._check(self.out, self.overwrite)  # again: the directory may have changed meanwhile
                if self.out.exists():  # an empty directory, or an earlier run: swap, then drop the old one
                    old = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=".old", dir=self.out.parent))
                    os.replace(self.out, old)
                    os.replace(self.tmp, self.out)
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    os.replace(self.tmp, self.out)
        except OutputError:
            raise
        except OSError as exc:
            raise OutputError(f"{param('out')} {self.out}: cannot move the run into place "
                              f"({exc.strerror or exc})") from None

    def _claim_unique(self) -> Path:
        """``out`` or the first free ``out-N``, claimed by creating it (atomic: two runs started
        in the same second get two directories)."""
        for n in range(1, 10_000):
            cand = self.out if n == 1 else self.out.with_name(f"{self.out.name}-{n}")
            try:
                cand.mkdir()
                return cand
            except FileExistsError:
                continue
        raise OutputError(f"{param('out')} {self.out}: no free name beside it")

    def path(self, name: str) -> Path:
        assert self.tmp is not None, "use RunDir as a context manager"
        return self.tmp / name

    def files(self) -> list[str]:
        """The files written so far (their final names)."""
        assert self.tmp is not None, "use RunDir as a context manager"
        return sorted(p.name for p in self.tmp.iterdir() if not p.name.startswith("."))

    def _failed(self, name: str, exc: OSError) -> OutputError:
        return OutputError(f"{param('out')} {self.out}: cannot write {name} ({exc.strerror or exc})")

    def write_bytes(self, name: str, data: bytes) -> Path:
        p = self.path(name)
        try:
            write_atomic(p, data)
        except OSError as exc:  # a full disk, a quota, a vanished directory
            raise self._failed(name, exc) from None
        return p

    def write_json(self, name: str, obj) -> Path:
        return self.write_bytes(name, (json.dumps(obj, indent=2, allow_nan=False) + "\n").encode())

    def write_csv(self, name: str, columns: dict[str, np.ndarray], fmt: str = "%.9g") -> Path:
        names = list(columns)
        data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
        if not np.isfinite(data).all():
            raise OutputError(f"{name}: refusing to write non-finite values")
        buf = io.StringIO()
        buf.write(",".join(names) + "\n")
        np.savetxt(buf, data, delimiter=",", fmt=fmt)
        return self.write_bytes(name, buf.getvalue().encode())

    def write_png(self, name: str, img: np.ndarray) -> Path:
        ok, enc = cv2.imencode(".png", img)
        if not ok:
            raise OutputError(f"{name}: PNG encoding failed")
        return self.write_bytes(name, enc.tobytes())

    def write_file(self, name: str, writer: Callable[[Path], Any]) -> Path:
        """``writer(tmp_path)`` writes the file; it is renamed into place afterwards."""
        p = self.path(name)
        tmp = p.with_name(f".{p.stem}.tmp{p.suffix}")
        try:
            writer(tmp)
            os.replace(tmp, p)
        except OSError as exc:
            raise self._failed(name, exc) from None
        return p


def write_contract(run: RunDir, job, plan, ex, settings: Settings, plan_seconds: float,
                   provenance: dict[str, Any] | None = None, original: np.ndarray | None = None) -> Summary:
    """Write the contract files of a run whose backend returned ``ex`` (an Execution);
    ``provenance`` sets export's keys; ``original`` is the grey image the user gave (before
    the contrast step), which the scorecard is judged against (None: the target itself).
    Returns the summary written."""
    profile, target, basis = job.profile, job.target, job.problem.basis
    size = basis.size
    t, xy = np.asarray(ex.t, float), np.asarray(ex.xy, float)
    if not (np.isfinite(t).all() and np.isfinite(xy).all()):
        raise PlanningError("the executed path has non-finite samples")
    xy_u = uniform_path(t, xy)
    phik = job.problem.phik
    ck = basis.c_k(xy_u)
    metric_final = basis.metric(ck, phik)

    stride = max(1, int(np.ceil(len(xy_u) / METRIC_ROWS)))
    at = np.unique(np.concatenate([np.arange(0, len(xy_u), stride), [len(xy_u) - 1]]))
    t_u = np.linspace(t[0], t[-1], len(xy_u))
    eps = basis.running_metric(xy_u, phik, at)

    cols = {"t": t, "x": xy[:, 0], "y": xy[:, 1], **ex.columns}
    if ex.pen_down is not None and "pen" not in cols:
        cols["pen"] = np.asarray(ex.pen_down, dtype=float)
    run.write_csv("trajectory.csv", cols)
    run.write_csv("metric.csv", {"t": t_u[at], "metric": eps})
    run.write_png("target.png", target.png())
    drawing = render.ink(xy, size, job.pen_width, pen_down=ex.pen_down)
    run.write_png("drawing.png", drawing)
    recon = basis.reconstruct(ck, 256, max(1, round(256 * size[1] / size[0])))
    title = (f"{profile.name}: {target.source}, {settings.controller} + {settings.dynamics}, K = {basis.K}, "
             f"{settings.duration:g} s, ε = {metric_final:.3g}")
    run.write_file("report.png", lambda p: render.report(
        p, target.png(), t, xy, size, job.pen_width, recon, t_u[at], eps, title, ex.pen_down))

    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    if ex.pen_down is not None:  # a line joins two pen-down samples (the SVG's, G-code's and ink model's strokes)
        down = np.asarray(ex.pen_down, bool)
        seg = seg[down[1:] & down[:-1]]
    path_length = float(seg.sum())
    values = {
        "schema_version": SCHEMA_VERSION,
        "robot": profile.name,
        "profile": profile.source,
        "backend": profile.backend.name,
        "controller": settings.controller,
        "dynamics": settings.dynamics,
        "source": target.source,
        "duration": settings.duration,
        "duration_range": settings.duration_range,
        "duration_needed": settings.duration_needed,
        "dt": settings.dt,
        "coefficients": basis.K,
        "canvas": {"width": size[0], "height": size[1]},
        "pen_width": job.pen_width,
        "seed": settings.seed,
        "fit": settings.fit,
        "ink": settings.ink,
        "feedback": settings.feedback,
        "detail": settings.detail,
        "metric_final": metric_final,
        "metric_uniform": basis.metric(basis.phi_k(np.ones_like(target.density)), phik),
        "likeness": likeness(xy_u, target.density, size),
        "path_length_m": path_length,
        "ink_coverage": path_length * job.pen_width / (size[0] * size[1]),
        "ink_fraction": float(np.mean(drawing < 128)),
        "plan_seconds": plan_seconds,
        "samples": int(len(t)),
        "controller_params": settings.controller_params,
        "dynamics_params": job.dynamics.get_params(),
        "plan_info": plan.info,
        "scorecard": _scorecard(job, ex, t, xy, drawing, original),
        "files": sorted({*run.files(), "summary.json"}),
        "ergoframe_version": __version__,
        "python": platform.python_version(),
        **(provenance or {}),
        **ex.summary,  # the backend's own keys
    }
    bad = _nonfinite(values)
    if bad is not None:
        raise OutputError(f"summary.json: refusing to write the non-finite value of '{bad}'")
    try:
        summary = Summary.model_validate(values)
    except ValidationError as exc:  # a backend reported a core key wrongly
        raise OutputError(str(_file_error(Path("summary.json"), Summary, exc))) from None
    run.write_json("summary.json", summary.to_json())
    return summary


def _scorecard(job, ex, t: np.ndarray, xy: np.ndarray, ink: np.ndarray, original) -> dict[str, Any]:
    """The executed path scored (ergoframe.score) against the original image, reusing the ink
    just rendered and the run's target, at the run's K."""
    drawing = Drawing.from_path(t, xy, ex.pen_down, job.size, job.pen_width, source="run")
    seconds = getattr(ex, "seconds", None)
    seconds = float(t[-1] - t[0]) if seconds is None else float(seconds)
    if original is None:
        grey, name = 1.0 - job.target.density, "target.png"
    else:
        grey, name = original, job.target.source
    target = job.target
    if target.detail > 0 and original is not None:  # judged against the image as given, unsharpened
        from .target import Target

        target = Target.from_grey(original, job.size, name, target.contrast, fit=target.fit)
    card = score(drawing, grey, coefficients=job.problem.basis.K, robot_seconds=seconds, image_source=name,
                 ink=ink, target=target).card
    return {k: card[k] for k in Scorecard.model_fields}


# -- the reader ----------------------------------------------------------------------------
def read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], np.array(rows[1:], dtype=float).reshape(-1, len(rows[0]))
    return {h: body[:, i] for i, h in enumerate(head)}


def _read_table(path: Path, needed: tuple[str, ...]) -> dict[str, np.ndarray]:
    size = path.stat().st_size
    if size > MAX_TABLE_BYTES:
        raise InputError(f"{path}: {size:,} bytes; a run's table is at most {MAX_TABLE_BYTES:,}")
    try:
        cols = read_csv(path)
    except (ValueError, IndexError, UnicodeDecodeError) as exc:
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise InputError(f"{path}: not a numeric CSV with a header row ({first})") from None
    missing = [c for c in needed if c not in cols]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}; found {', '.join(cols) or 'none'}")
    bad = [c for c in cols if not np.isfinite(cols[c]).all()]
    if bad:
        raise InputError(f"{path}: column {bad[0]} has non-finite values")
    return cols


@dataclass(frozen=True)
class Trajectory:
    """trajectory.csv: the executed pen path (canvas metres) and the backend's columns."""

    t: np.ndarray
    xy: np.ndarray
    pen_down: np.ndarray | None
    columns: dict[str, np.ndarray]


@dataclass(frozen=True)
class Run:
    """A run directory read back: ``Run.open(path)`` validates summary.json against
    :class:`Summary` and checks that every contract file is there; the other files are read
    (and checked) when asked for. Every problem is an InputError naming the file and field."""

    path: Path
    summary: Summary

    @classmethod
    def open(cls, path: str | Path) -> "Run":
        path = Path(path).absolute()
        if not path.is_dir():
            raise InputError(f"{path}: no such run directory")
        for name in CONTRACT:
            if not (path / name).is_file():
                raise InputError(f"{path}: no {name}, so this is not a complete ergoframe run directory")
        return cls(path=path, summary=_read_summary(path / "summary.json"))

    @property
    def size(self) -> tuple[float, float]:
        return self.summary.size

    @property
    def settings(self) -> Settings:
        """The settings the run was drawn with."""
        return Settings.model_validate(self.summary.model_dump(include=set(Settings.model_fields)))

    def trajectory(self) -> Trajectory:
        path = self.path / "trajectory.csv"
        cols = _read_table(path, ("t", "x", "y"))
        n = len(cols["t"])
        if n < 2:
            raise InputError(f"{path}: {n} sample(s); a drawing needs at least 2")
        if np.any(np.diff(cols["t"]) < 0):
            raise InputError(f"{path}: column t must not decrease")
        pen = cols["pen"] > 0.5 if "pen" in cols else None
        return Trajectory(t=cols["t"], xy=np.column_stack([cols["x"], cols["y"]]), pen_down=pen, columns=cols)

    def metric(self) -> tuple[np.ndarray, np.ndarray]:
        """metric.csv: ε of the path so far, (t, ε)."""
        cols = _read_table(self.path / "metric.csv", ("t", "metric"))
        return cols["t"], cols["metric"]

    def target_grey(self) -> np.ndarray:
        """target.png as grey levels in [0, 1] (dark = dense)."""
        from .target import TARGET_WIDTH_PX, check_image_file

        path = self.path / "target.png"
        w, h, *_ = check_image_file(path)  # a tampered one: refused from its header, not decoded
        if max(w, h) > MAX_TARGET_SIDE:
            raise InputError(f"{path}: {w:,} × {h:,} pixels; a run's target.png is {TARGET_WIDTH_PX} pixels wide "
                             f"and at most {MAX_TARGET_SIDE:,} high")
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if grey is None:
            raise InputError(f"{path}: not a readable image")
        return grey.astype(float) / 255.0

    def density(self) -> np.ndarray:
        """The target density the controller saw, as target.png stores it."""
        return 1.0 - self.target_grey()


def _read_summary(path: Path) -> Summary:
    size = path.stat().st_size
    if size > MAX_SUMMARY_BYTES:
        raise InputError(f"{path}: {size:,} bytes; a summary.json is at most {MAX_SUMMARY_BYTES:,}")

    def constant(name):
        raise ValueError(f"{name} is not a JSON number")

    try:
        obj = json.loads(path.read_text(), parse_constant=constant)
    except (json.JSONDecodeError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise InputError(f"{path}: not valid JSON ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
                         ) from None
    if not isinstance(obj, dict):
        raise InputError(f"{path}: must be a JSON object")
    bad = _nonfinite(obj)
    if bad is not None:
        raise InputError(f"{path}: field '{bad}' is not a finite number")
    try:
        return Summary.model_validate(obj, strict=True)
    except ValidationError as exc:
        if any(e.get("loc") == ("schema_version",) and e["type"] == "less_than_equal" for e in exc.errors()):
            raise InputError(f"{path}: schema_version {obj.get('schema_version')} is newer than this ergoframe "
                             f"reads ({SCHEMA_VERSION}); upgrade ergoframe") from None
        raise _file_error(path, Summary, exc) from None
