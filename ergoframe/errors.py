"""All exceptions ergoframe raises on purpose.

A user mistake is an :class:`ErgoframeError`: the CLI prints its one-line message and exits
with :attr:`exit_code` (2 for usage errors, 1 otherwise) instead of showing a traceback.
"""


class ErgoframeError(Exception):
    """Base class; the message is one line that names the problem."""

    exit_code = 1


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
