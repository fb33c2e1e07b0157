"""All exceptions and warnings ergoframe raises on purpose.

A user mistake is an :class:`ErgoframeError`: the CLI prints its one-line message and exits
with :attr:`exit_code` (2 for usage errors, 1 otherwise) instead of showing a traceback.

The library speaks in terms of its Python parameters: a message built with :func:`param`
(``f"{param('duration')} must be > 0"``) reads "duration must be > 0" as ``str(exc)``, and a
front end renders it in its own terms, e.g. ``exc.render({"duration": "--duration"})``.

A deprecated name (a renamed profile key) is an :class:`ErgoframeDeprecationWarning`, issued
through :func:`deprecated`: shown once per message by default (Python hides other
DeprecationWarnings outside ``__main__``), as one line. :func:`one_line_warnings` makes a
front end print it as ``ergoframe: warning: <message>``.
"""
from __future__ import annotations

import re
import sys
import warnings
from typing import IO, Mapping

_MARK = "\x1f"  # ASCII unit separator: never part of a real message
_PARAM = re.compile(f"{_MARK}([A-Za-z_][A-Za-z0-9_]*){_MARK}")


def param(name: str) -> str:
    """``name`` marked as a Python parameter inside an error message (see the module doc)."""
    return f"{_MARK}{name}{_MARK}"


class ErgoframeError(Exception):
    """Base class; the message is one line that names the problem."""

    exit_code = 1

    def render(self, names: Mapping[str, str] | None = None) -> str:
        """The message with each marked parameter called ``names[param]`` (default: its own name)."""
        names = names or {}
        return _PARAM.sub(lambda m: names.get(m.group(1), m.group(1)), super().__str__())

    @property
    def params(self) -> tuple[str, ...]:
        """The Python parameters the message speaks of, in order."""
        return tuple(_PARAM.findall(super().__str__()))

    def __str__(self) -> str:
        return self.render()


class UsageError(ErgoframeError, ValueError):
    """A command-line value is out of range or names nothing (exit status 2)."""

    exit_code = 2


class InputError(ErgoframeError, ValueError):
    """An input file (image, run directory) is missing, unreadable or unusable."""


class ProfileError(ErgoframeError, ValueError):
    """A robot profile is invalid; the message names the file and the field."""


class PluginError(ErgoframeError, LookupError):
    """A plugin is unknown, failed to import, or does not fit the plugin API."""


class UnknownPluginError(PluginError, UsageError):
    """No plugin of that kind has that name (exit status 2)."""


class IncompatibleError(PluginError, UsageError):
    """A controller cannot handle the chosen dynamics model (exit status 2)."""


class PlanningError(ErgoframeError, RuntimeError):
    """Planning failed (a NaN in the state, an unreachable point, ...)."""


class OutputError(ErgoframeError, OSError):
    """The run directory cannot be written."""


class TransportError(ErgoframeError, OSError):
    """A transport cannot be opened or failed while sending."""


# -- warnings -------------------------------------------------------------------------------
class ErgoframeDeprecationWarning(DeprecationWarning):
    """A deprecated name was used; it still works for one release. The message names the
    file (or plugin), the old and the new name."""


# A user who chose warning filters (-W, PYTHONWARNINGS) keeps them; otherwise these are shown,
# because the one who must act on them is the author of a profile, not of the code.
if not sys.warnoptions:
    warnings.filterwarnings("default", category=ErgoframeDeprecationWarning)

# Dedup table for deprecated(): the "default" action shows each distinct message once.
_shown: dict = {}


def deprecated(message: str) -> None:
    """Issue one :class:`ErgoframeDeprecationWarning`. It is attributed to ``<ergoframe>``
    rather than to a line of ergoframe's code, so the default format is one line with no
    source quote: ``<ergoframe>:0: ErgoframeDeprecationWarning: <message>``."""
    warnings.warn_explicit(message, ErgoframeDeprecationWarning, "<ergoframe>", 0,
                           module="ergoframe", registry=_shown)


def one_line_warnings(stream: IO[str] | None = None) -> None:
    """Print ergoframe's own warnings as ``ergoframe: warning: <message>`` on ``stream``
    (stderr by default); any other warning keeps Python's format. For front ends."""
    previous = warnings.showwarning
    if getattr(previous, "_ergoframe", False):
        return

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, ErgoframeDeprecationWarning):
            (stream or file or sys.stderr).write(f"ergoframe: warning: {message}\n")
        else:
            previous(message, category, filename, lineno, file, line)

    show._ergoframe = True  # type: ignore[attr-defined]
    warnings.showwarning = show
