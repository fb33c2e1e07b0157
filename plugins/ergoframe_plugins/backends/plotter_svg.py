"""SVG for the plotter community's tools (vpype, Inkscape, AxiDraw): millimetres, the paper
as the viewBox, one Inkscape layer, one ``<path>`` per stroke."""
from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np

__all__ = ["svg_document"]


def _num(v: float, decimals: int) -> str:
    s = f"{v:.{decimals}f}".rstrip("0").rstrip(".") if decimals else f"{v:.0f}"
    return "0" if s in ("-0", "") else s


def svg_document(paths: list[np.ndarray], paper_mm: tuple[float, float], stroke_mm: float,
                 title: str, decimals: int = 3) -> bytes:
    """``paths``: per stroke an n × 2 array in paper millimetres, x right and y *down* from
    the top-left corner (SVG's frame)."""
    W, H = paper_mm
    out = [
        '<?xml version="1.0" encoding="UTF-8" standalone="no"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" '
        f'xmlns:inkscape="http://www.inkscape.org/namespaces/inkscape" '
        f'width="{_num(W, decimals)}mm" height="{_num(H, decimals)}mm" '
        f'viewBox="0 0 {_num(W, decimals)} {_num(H, decimals)}">',
        f"<title>{title.replace('&', '&amp;').replace('<', '&lt;')}</title>",
        f'<g inkscape:groupmode="layer" inkscape:label={quoteattr("1 ergoframe")} id="layer1" '
        f'fill="none" stroke="black" stroke-width="{_num(stroke_mm, 4)}" '
        f'stroke-linecap="round" stroke-linejoin="round">',
    ]
    for i, p in enumerate(paths):
        if len(p) == 0:
            continue
        if len(p) == 1:  # a dot: a zero-length segment, which round caps draw
            p = np.vstack([p, p])
        coords = " ".join(f"{_num(x, decimals)},{_num(y, decimals)}" for x, y in p)
        head, _, rest = coords.partition(" ")
        out.append(f'<path id="stroke{i + 1}" d="M{head} L{rest}"/>')
    out += ["</g>", "</svg>", ""]
    return "\n".join(out).encode()
