"""The ``file`` transport: joint commands as JSON Lines, one message a line."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Optional

from pydantic import BaseModel, ConfigDict, Field

from ergoframe.errors import TransportError
from ergoframe.interfaces import Transport


class FileTransport(Transport):
    """Writes every command to ``path`` (default: ``commands.jsonl`` in the run directory).

    The file is written under a temporary name and renamed when the stream ends, after a
    safe stop too, so a reader never sees half a stream. What was sent survives a stop: when
    the run fails (a stop, a transport or planning error after streaming began), no run
    directory is written, and a file inside it is moved beside it instead, as
    ``<run directory>.commands.jsonl`` (the error message says where). An absolute ``path`` is
    outside the run directory and stays where it is.
    """

    name = "file"
    realtime = False

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        path: Optional[str] = Field(None, description="output file; relative paths are relative to the run directory")
        realtime: bool = Field(False, description="pace the stream at the control rate (as a robot would)")

    def open(self, names, rate, run_dir=None):
        super().open(names, rate, run_dir)
        p = Path(self.params.path or "commands.jsonl")
        if not p.is_absolute():
            if run_dir is None:
                raise TransportError("the file transport needs an absolute 'path' when there is no run directory")
            p = Path(run_dir.path(str(p)))
            keep = getattr(run_dir, "keep", None)  # a RunDir: the stream outlives a failed run
            if keep is not None:
                keep(str(self.params.path or "commands.jsonl"), "the commands sent")
        self.target = p
        self.shown = str(self.params.path or "commands.jsonl")  # the run directory moves later
        self.tmp = p.with_name(f".{p.name}.partial")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            self.fh = open(self.tmp, "w", buffering=1 << 16)
        except OSError as exc:
            raise TransportError(f"file transport: cannot write {p} ({exc.strerror or exc})") from None
        self.count = 0

    def send(self, message: dict[str, Any]) -> None:
        try:
            self.fh.write(json.dumps(message, separators=(",", ":")) + "\n")
        except OSError as exc:
            raise TransportError(f"file transport: writing {self.target} failed ({exc.strerror or exc})") from None
        self.count += 1

    def close(self) -> None:
        fh = getattr(self, "fh", None)
        if fh is None or fh.closed:
            return
        try:
            fh.flush()
            os.fsync(fh.fileno())
            fh.close()
            os.replace(self.tmp, self.target)
        except OSError as exc:
            raise TransportError(f"file transport: finishing {self.target} failed ({exc.strerror or exc})") from None

    def summary(self):
        return {"name": self.name, "path": getattr(self, "shown", self.params.path),
                "messages": getattr(self, "count", 0)}
