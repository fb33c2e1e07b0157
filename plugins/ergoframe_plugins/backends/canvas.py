"""An ideal pen on paper: the drawing is exactly the planned pen path."""
from __future__ import annotations

from ergoframe.interfaces import Backend, Execution


class CanvasBackend(Backend):
    name = "canvas"

    def execute(self, plan, job, run_dir):
        return Execution(t=plan.t, xy=plan.pen, pen_down=plan.pen_down)
