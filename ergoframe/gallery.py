"""The benchmark gallery shipped in ``ergoframe/samples/gallery/`` (sources and licences in
its SOURCES.md): varied public-domain and CC0 images, read without any download."""
from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

from .errors import UsageError

__all__ = ["entries", "names", "path"]

_PKG = "ergoframe.samples.gallery"


def entries() -> list[dict[str, str]]:
    """Every image: name, file, kind, source, author, licence (gallery.json)."""
    return json.loads((resources.files(_PKG) / "gallery.json").read_text())


def names() -> list[str]:
    return [e["name"] for e in entries()]


def path(name: str) -> Path:
    """The image file of gallery entry ``name`` (files ship unpacked, so a plain path)."""
    for e in entries():
        if e["name"] == name:
            return Path(str(resources.files(_PKG))) / e["file"]
    raise UsageError(f"no gallery image named '{name}'. Gallery: {', '.join(names())}")
