"""Former home of the run-directory writer, kept one release for third-party imports (nothing
in ergoframe uses it): the run directory (writer, reader, models) is :mod:`ergoframe.run`."""
from .run import CONTRACT, RunDir, read_csv, write_atomic

__all__ = ["CONTRACT", "RunDir", "read_csv", "write_atomic"]
