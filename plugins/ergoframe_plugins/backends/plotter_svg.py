"""SVG for the plotter community's tools (vpype, Inkscape, AxiDraw): millimetres, the paper
as the viewBox, one Inkscape layer per pen (its colour and width on the layer), one
``<path>`` per stroke."""
from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np

__all__ = ["svg_document"]

# One layer: (name, stroke colour, stroke width in mm, strokes).
Layer = tuple[str, str, float, list[np.ndarray]]


def _num(v: float, decimals: int) -> str:
    s = f"{v:.{decimals}f}".rstrip("0").rstrip(".") if decimals else f"{v:.0f}"
    return "0" if s in ("-0", "") else s


def svg_document(layers: list[Layer], paper_mm: tuple[float, float], title: str, decimals: int = 3) -> bytes:
    """``layers`` in drawing order; each stroke an n × 2 array in paper millimetres, x right
    and y *down* from the top-left corner (SVG's frame). Layer i is ``id="layer{i}"`` with the
    label ``"{i} {name}"``, the numbering Inkscape and vpype both read."""
    W, H = paper_mm
    out = [
        '<?xml version="1.0" encoding="UTF-8" standalone="no"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" '
        f'xmlns:inkscape="http://www.inkscape.org/namespaces/inkscape" '
        f'width="{_num(W, decimals)}mm" height="{_num(H, decimals)}mm" '
        f'viewBox="0 0 {_num(W, decimals)} {_num(H, decimals)}">',
        f"<title>{title.replace('&', '&amp;').replace('<', '&lt;')}</title>",
    ]
    k = 0
    for n, (name, colour, width_mm, paths) in enumerate(layers, start=1):
        out.append(f'<g inkscape:groupmode="layer" inkscape:label={quoteattr(f"{n} {name}")} id="layer{n}" '
                   f'fill="none" stroke={quoteattr(colour)} stroke-width="{_num(width_mm, 4)}" '
                   f'stroke-linecap="round" stroke-linejoin="round">')
        for p in paths:
            if len(p) == 0:
                continue
            if len(p) == 1:  # a dot: a zero-length segment, which round caps draw
                p = np.vstack([p, p])
            k += 1
            coords = " ".join(f"{_num(x, decimals)},{_num(y, decimals)}" for x, y in p)
            head, _, rest = coords.partition(" ")
            out.append(f'<path id="stroke{k}" d="M{head} L{rest}"/>')
        out.append("</g>")
    out += ["</svg>", ""]
    return "\n".join(out).encode()
