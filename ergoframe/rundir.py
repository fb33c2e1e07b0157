"""The run directory (DESIGN.md §6), written whole or not at all.

Files are written into a hidden sibling directory, each file itself written to a temporary
name and renamed; the directory is renamed into place only when the run succeeded.
"""
from __future__ import annotations

import csv
import io
import json
import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from .errors import OutputError

__all__ = ["RunDir", "write_atomic"]

CONTRACT = ("summary.json", "trajectory.csv", "target.png", "metric.csv", "drawing.png", "report.png")


def write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


class RunDir:
    """Context manager: ``with RunDir(out) as run: run.write_json(...)``; on success the
    directory appears at ``out``, on an exception nothing is left behind."""

    def __init__(self, out: str | Path):
        self.out = Path(out).absolute()
        self.tmp: Path | None = None

    def __enter__(self) -> "RunDir":
        if self.out.exists():
            if not self.out.is_dir():
                raise OutputError(f"--out {self.out}: exists and is not a directory")
            if any(self.out.iterdir()) and not (self.out / "summary.json").exists():
                raise OutputError(f"--out {self.out}: is a non-empty directory that is not an ergoframe run; "
                                  "choose a new path")
        parent = self.out.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=".partial", dir=parent))
        except OSError as exc:
            raise OutputError(f"--out {self.out}: cannot write there ({exc.strerror or exc})") from None
        return self

    def __exit__(self, exc_type, exc_value, tb) -> bool:
        assert self.tmp is not None
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        try:
            if self.out.exists():  # replacing an earlier run: swap, then drop the old one
                old = self.out.with_name(f".{self.out.name}.old")
                shutil.rmtree(old, ignore_errors=True)
                os.replace(self.out, old)
                os.replace(self.tmp, self.out)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(self.tmp, self.out)
        except OSError as exc:
            shutil.rmtree(self.tmp, ignore_errors=True)
            raise OutputError(f"--out {self.out}: cannot move the run into place ({exc})") from None
        return False

    # -- writers --------------------------------------------------------------------------
    def path(self, name: str) -> Path:
        assert self.tmp is not None, "use RunDir as a context manager"
        return self.tmp / name

    def write_bytes(self, name: str, data: bytes) -> Path:
        p = self.path(name)
        write_atomic(p, data)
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

    def write_file(self, name: str, writer) -> Path:
        """``writer(tmp_path)`` writes the file; it is renamed into place afterwards."""
        p = self.path(name)
        tmp = p.with_name(f".{p.stem}.tmp{p.suffix}")
        writer(tmp)
        os.replace(tmp, p)
        return p


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], np.array(rows[1:], dtype=float).reshape(-1, len(rows[0]))
    return {h: body[:, i] for i, h in enumerate(head)}
