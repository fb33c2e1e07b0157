"""Former home of the run-directory writer, kept so existing imports work: the run directory
(writer, reader, models) is :mod:`ergoframe.run`."""
from .run import CONTRACT, RunDir, read_csv, write_atomic

__all__ = ["CONTRACT", "RunDir", "read_csv", "write_atomic"]
