"""ergoframe: visual input to physical drawing motion, with ergodic control as the objective.

The core (this package) holds the target, the Fourier basis and metric, the plugin
registry and interfaces, robot profiles and the run directory. Every concrete controller,
dynamics model and backend is a plugin found through entry points.
"""
__version__ = "0.1.0"

from .basis import Basis  # noqa: E402
from .errors import ErgoframeError  # noqa: E402
from .registry import PLUGIN_API_VERSION  # noqa: E402

__all__ = ["__version__", "Basis", "ErgoframeError", "PLUGIN_API_VERSION", "draw"]


def draw(*args, **kwargs):
    """Plan and execute a drawing; see :func:`ergoframe.draw.draw`."""
    from .draw import draw as _draw

    return _draw(*args, **kwargs)
