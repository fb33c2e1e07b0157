"""Pictures of a run: the drawing as ink on paper, and the report figure."""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["ink", "drawing_width_px", "line_thickness"]


def drawing_width_px(size: tuple[float, float], pen_width: float) -> int:
    """Enough pixels that the pen is about two pixels wide, within 512–2048."""
    return int(np.clip(round(2 * size[0] / pen_width), 512, 2048))


# OpenCV draws a thick line an odd number of pixels wide (thickness t → 2⌈t/2⌉ + 1 for t ≥ 2,
# and anti-aliasing adds ~0.4 px): at two or three pixels per pen that is up to 1.75× the pen.
# So lines are drawn on a finer raster where the pen is an odd number of pixels, at least PEN_PX,
# then area-averaged down.
PEN_PX = 9
MAX_FINE_PX = 12000  # the fine raster's longer side at most (memory): beyond, the pen is rounded


def line_thickness(px: float) -> tuple[int, int]:
    """OpenCV's ``thickness`` for the line nearest ``px`` pixels wide, and that line's width
    (OpenCV draws thickness t ≥ 2 as an odd 2⌈t/2⌉ + 1 pixels, with LINE_8)."""
    drawn = max(1, 2 * int(round((px - 1) / 2)) + 1)
    return (1 if drawn == 1 else drawn - 1), drawn


def ink(xy: np.ndarray, size: tuple[float, float], pen_width: float, width_px: int | None = None,
        pen_down: np.ndarray | None = None) -> np.ndarray:
    """The path drawn with a pen of ``pen_width`` metres on white paper: uint8 grey, row 0 at
    the top. The lines are the pen's width (to within a few percent), and ink saturates where
    strokes overlap, as a marker does."""
    W = width_px or drawing_width_px(size, pen_width)
    H = max(1, round(W * size[1] / size[0]))
    if len(xy) == 0:
        return np.full((H, W), 255, np.uint8)
    if pen_width > 0:  # the pen an odd number of pixels wide, at least PEN_PX and the output's
        odd = max(PEN_PX, int(np.ceil(pen_width * W / size[0])))
        fine = (odd + 1 - odd % 2) / pen_width  # pixels per metre
    else:
        fine = W / size[0]
    fine = max(min(fine, MAX_FINE_PX / max(size)), W / size[0])
    Wf, Hf = max(W, round(size[0] * fine)), max(H, round(size[1] * fine))
    can = np.full((Hf, Wf), 255, np.uint8)
    pts = np.stack([xy[:, 0] * Wf / size[0], Hf - xy[:, 1] * Hf / size[1]], 1)
    px = pen_width * Wf / size[0]
    thickness, _ = line_thickness(px)
    strokes = [pts] if pen_down is None else _strokes(pts, pen_down)
    shift = 4
    polys = [np.round(s * (1 << shift)).astype(np.int32).reshape(-1, 1, 2) for s in strokes if len(s)]
    polys = [np.repeat(p, 2, axis=0) if len(p) == 1 else p for p in polys]  # a single touch: a dot
    cv2.polylines(can, polys, False, 0, thickness, cv2.LINE_8, shift=shift)
    if (Wf, Hf) == (W, H):
        return can
    return cv2.resize(can, (W, H), interpolation=cv2.INTER_AREA)


def _strokes(pts: np.ndarray, down: np.ndarray) -> list[np.ndarray]:
    down = np.asarray(down, dtype=bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], down.astype(int), [0]])))
    return [pts[a:b] for a, b in zip(edges[::2], edges[1::2])]


def report(path_png, target_png: np.ndarray, t: np.ndarray, xy: np.ndarray, size, pen_width,
           recon: np.ndarray, metric_t: np.ndarray, metric: np.ndarray, title: str,
           pen_down: np.ndarray | None = None) -> None:
    """target, drawing at 1/6, 1/2 and the end, reconstruction φ̂, and ε(t) on a log scale."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 3.4), dpi=100, layout="constrained")
    axes = fig.subplots(1, 6)
    T = t[-1] if len(t) else 0.0
    extent = (0, size[0], 0, size[1])
    axes[0].imshow(target_png, cmap="gray", vmin=0, vmax=255, extent=extent)
    axes[0].set_title("target φ")
    for ax, frac, label in zip(axes[1:4], (1 / 6, 1 / 2, 1.0), ("1/6", "1/2", "end")):
        n = int(np.searchsorted(t, frac * T, side="right"))
        pd = None if pen_down is None else pen_down[:n]
        ax.imshow(ink(xy[:n], size, pen_width, 512, pd), cmap="gray", vmin=0, vmax=255, extent=extent)
        ax.set_title(f"drawing at {frac * T:.0f} s ({label})")
    axes[4].imshow(recon, cmap="gray_r", extent=extent)
    axes[4].set_title("reconstruction φ̂")
    for ax in axes[:5]:
        ax.set_xticks([]); ax.set_yticks([])
    ok = metric > 0
    axes[5].semilogy(metric_t[ok], metric[ok], lw=1.2)
    axes[5].set_xlabel("t [s]"); axes[5].set_title("ergodic metric ε(t)")
    axes[5].grid(True, which="both", alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.savefig(path_png)
