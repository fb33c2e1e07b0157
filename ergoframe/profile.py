"""Robot profiles: YAML files that choose an embodiment and its defaults.

A profile is found by path, or by name among the ``*.yaml`` files of every package
registered in the ``ergoframe.robots`` entry-point group. It is validated at load time
with pydantic; an error names the file, the field path and what is wrong.
"""
from __future__ import annotations

import difflib
from importlib import resources
from pathlib import Path
from typing import Any, Literal, Optional

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from . import registry
from .errors import ProfileError, UnknownPluginError
from .interfaces import describe_validation

__all__ = ["Profile", "load_profile", "profile_paths"]

MAX_COEFFICIENTS = 200


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Canvas(_Strict):
    width: float = Field(gt=0, description="drawing area width, metres")
    height: float = Field(gt=0, description="drawing area height, metres")


class Pen(_Strict):
    width: float = Field(gt=0, description="width of the line the pen leaves, metres")


class DrawDefaults(_Strict):
    """Defaults for ``ergoframe draw``; every one can be overridden on the command line."""

    controller: str = "cfec"
    dynamics: str = "single_integrator"
    duration: float = Field(60.0, gt=0, description="seconds of drawing")
    dt: float = Field(0.01, gt=0, description="control period, seconds")
    coefficients: int = Field(20, ge=1, le=MAX_COEFFICIENTS, description="K per axis")
    sample: str = "portrait"
    contrast: Literal["auto", "none", "clahe"] = "auto"
    seed: int = 0
    start: tuple[float, float] = Field((0.5, 0.5), description="pen start, fractions of the canvas")


class PluginChoice(_Strict):
    name: str
    params: dict[str, Any] = Field(default_factory=dict)


class Profile(_Strict):
    name: str
    description: str = ""
    backend: PluginChoice
    canvas: Canvas
    pen: Pen
    draw: DrawDefaults = Field(default_factory=DrawDefaults)
    # Parameters per plugin name, used when that controller / dynamics model is chosen.
    controllers: dict[str, dict[str, Any]] = Field(default_factory=dict)
    dynamics: dict[str, dict[str, Any]] = Field(default_factory=dict)
    source: Optional[str] = Field(None, exclude=True)

    @property
    def size(self) -> tuple[float, float]:
        return (self.canvas.width, self.canvas.height)


def profile_paths() -> dict[str, tuple[Path, str]]:
    """Every profile installed by a package: name → (path, distribution)."""
    found: dict[str, tuple[Path, str]] = {}
    for spec in registry.specs("robots").values():
        try:
            pkg = spec.load()
        except Exception:
            continue  # listed as broken by `ergoframe list`
        root = resources.files(pkg.__name__)
        for entry in sorted(root.iterdir(), key=lambda p: p.name):
            if entry.name.endswith((".yaml", ".yml")):
                found.setdefault(entry.name.rsplit(".", 1)[0], (Path(str(entry)), spec.package))
    return found


def load_profile(robot: str | Path) -> Profile:
    """A profile by name or by path to a YAML file."""
    text = str(robot)
    path = Path(text)
    if not (text.endswith((".yaml", ".yml")) or path.is_file() or "/" in text):
        table = profile_paths()
        if text not in table:
            close = difflib.get_close_matches(text, list(table), n=1)
            hint = f" Did you mean '{close[0]}'?" if close else ""
            raise UnknownPluginError(
                f"unknown robot '{text}'. Valid robots: {', '.join(table) or '(none)'}.{hint}"
                " A path to a .yaml profile works too."
            )
        path = table[text][0]
    if not path.is_file():
        raise ProfileError(f"{path}: no such robot profile file")
    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ProfileError(f"{path}: not valid YAML ({first})") from None
    if not isinstance(data, dict):
        raise ProfileError(f"{path}: a robot profile must be a YAML mapping, got {type(data).__name__}")
    try:
        prof = Profile(**data)
    except ValidationError as exc:
        raise ProfileError(f"{path}: {describe_validation(exc, '')}") from None
    prof.source = str(path)
    return prof
