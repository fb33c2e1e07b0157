"""An ideal pen on paper: the drawing is exactly the planned pen path."""
from __future__ import annotations

from ergoframe.interfaces import Backend, Execution


class CanvasBackend(Backend):
    name = "canvas"
    pen_changes = True  # several pens: the run's drawing_pens.png shows them (ergoframe.pens)

    def execute(self, plan, job, run_dir):
        return Execution(t=plan.t, xy=plan.pen, pen_down=plan.pen_down)
