"""Targets: a grey image fitted into the canvas and turned into a density φ (dark = dense).

Image files (PNG, JPEG, BMP, TIFF; 8/16-bit; grey, RGB or RGBA), text rendered with a
Hershey font, and the built-in samples all end as a grey image I in [0, 1]; the target is
φ ∝ 1 − I after an optional contrast step, normalised so ∫ φ = 1 over the canvas.

An image file is read upright: its EXIF orientation (a phone photo stored sideways, or
mirrored: tags 2–8) is applied, as a photo viewer shows it. How the image fits the canvas is
a *fit* (:func:`parse_fit`): ``contain`` (the default: the whole image inside the canvas,
white paper around), ``cover`` (the canvas filled, the overflow cropped, centred) or
``crop:x0,y0,x1,y1`` (that box of the image, in fractions of its width and height from its
top-left corner, contained in the canvas).
"""
from __future__ import annotations

import stat
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from .basis import Basis
from .errors import InputError, UsageError, param
from .interfaces import quote

__all__ = ["Target", "load_image", "check_image_file", "render_text", "load_sample", "sample_names", "CONTRASTS",
           "FITS", "FIT_HELP", "parse_fit", "fit_spec", "fit_box", "sharpen", "DETAIL_BLUR"]

# A decoded image larger than this is read at a reduced scale, so memory stays bounded.
MAX_FULL_PIXELS = 40_000_000
# Larger images are refused: OpenCV decodes none beyond 2^30 pixels (CV_IO_MAX_IMAGE_PIXELS).
MAX_IMAGE_PIXELS = 2**30
# Text: at most this many characters, laid out in at most this many pixels before it is fitted.
MAX_TEXT = 1000
MAX_LAYOUT_PIXELS = 32_000_000
# Working resolution of the target grid along the canvas width.
TARGET_WIDTH_PX = 512
CONTRASTS = ("auto", "none", "clahe")
# How an image fits the canvas (see the module docstring and parse_fit).
FITS = ("contain", "cover", "crop:x0,y0,x1,y1")
FIT_HELP = ("Valid fits: contain, cover, crop:x0,y0,x1,y1 (a box in fractions of the image's width and "
             "height from its top-left corner, 0 <= x0 < x1 <= 1, 0 <= y0 < y1 <= 1)")

# EXIF orientation tag → the numpy transform that makes the stored pixels upright (the same
# as Pillow's ImageOps.exif_transpose: 2 mirror, 3 rotate 180°, 4 flip, 5 transpose,
# 6 rotate 90° clockwise, 7 transverse, 8 rotate 90° counter-clockwise).
_ORIENT = {
    2: lambda a: a[:, ::-1],
    3: lambda a: a[::-1, ::-1],
    4: lambda a: a[::-1],
    5: lambda a: np.swapaxes(a, 0, 1),
    6: lambda a: np.rot90(a, -1),
    7: lambda a: np.rot90(a, 2).swapaxes(0, 1),
    8: lambda a: np.rot90(a, 1),
}


def _image_header(path: Path) -> tuple[int, int, int, str]:
    """Width and height as stored, the EXIF orientation (1 = upright, 2–8; 1 when the file has
    none or an invalid one) and the format, from the file header without decoding the pixels."""
    from PIL import Image, UnidentifiedImageError

    Image.MAX_IMAGE_PIXELS = None  # only the header is read here
    try:
        with Image.open(path) as im:
            try:
                orientation = int(im.getexif().get(0x0112, 1))
            except Exception:  # a broken EXIF block: draw the pixels as stored
                orientation = 1
            return im.size[0], im.size[1], orientation if orientation in _ORIENT else 1, im.format or ""
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise InputError(f"{path}: not a readable image ({type(exc).__name__}: {quote(str(exc))})") from None


def check_image_file(path: Path) -> tuple[int, int, str, int]:
    """``(width, height, format, EXIF orientation)`` of an image file, or an InputError saying
    what it is when it is missing, not a regular file, empty, or larger than MAX_IMAGE_PIXELS."""
    from .profile import file_kind

    try:
        st = path.stat()
    except FileNotFoundError:
        raise InputError(f"{path}: no such image file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):  # never opened: a FIFO would block the read
        raise InputError(f"{path}: is {file_kind(st.st_mode)}, not an image file")
    if st.st_size == 0:
        raise InputError(f"{path}: the file is empty (0 bytes)")
    w, h, orientation, fmt = _image_header(path)
    if w * h > MAX_IMAGE_PIXELS:
        raise InputError(f"{path}: {w:,} × {h:,} pixels; ergoframe reads images of at most "
                         f"{MAX_IMAGE_PIXELS:,} pixels (2^30): shrink it first")
    return w, h, fmt, orientation


def _check_complete(path: Path, w: int, h: int, fmt: str) -> None:
    """A JPEG cut short decodes without error in OpenCV (the rest is grey): read it through
    PIL, which refuses a truncated file, at 1/8 scale (JPEG decodes scaled for free)."""
    if fmt not in ("JPEG", "MPO"):
        return  # OpenCV refuses truncated PNG, TIFF, BMP and WebP itself
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.draft("L", (max(1, w // 8), max(1, h // 8)))
            im.load()
    except (OSError, ValueError, SyntaxError) as exc:
        why = "truncated" if "truncated" in str(exc) else f"corrupt ({quote(str(exc))})"
        raise InputError(f"{path}: the JPEG file is {why}; not drawing a partial image") from None


@contextmanager
def _quiet_opencv():
    """OpenCV logs decoder errors on stderr; ergoframe reports them as one line instead."""
    logging = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging is None:
        yield
        return
    old = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        logging.setLogLevel(old)


def load_image(path: str | Path, colour: bool = False) -> np.ndarray:
    """A grey image in [0, 1] (float, row 0 at the top), upright (EXIF orientation applied);
    alpha is composited on white. ``colour``: H × W × 3 RGB instead (grey files repeated)."""
    path = Path(path)
    w, h, fmt, orientation = check_image_file(path)
    _check_complete(path, w, h, fmt)
    # OpenCV is told to ignore the orientation (IMREAD_UNCHANGED always does): it is applied
    # below from the header Pillow read, the same way for every format and size.
    with _quiet_opencv():
        try:
            if w * h > MAX_FULL_PIXELS:
                # Let the decoder shrink the image (JPEG decodes at the reduced scale directly).
                flag = cv2.IMREAD_REDUCED_COLOR_8 if colour else cv2.IMREAD_REDUCED_GRAYSCALE_8
                img = cv2.imread(str(path), flag | cv2.IMREAD_IGNORE_ORIENTATION)
            else:
                img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        except cv2.error as exc:
            raise InputError(f"{path}: the image could not be decoded ({quote(str(exc).strip())})") from None
    if img is None or img.size == 0:
        raise InputError(f"{path}: the image could not be decoded (corrupt or unsupported)")
    scale = float(np.iinfo(img.dtype).max) if np.issubdtype(img.dtype, np.integer) else 1.0
    g = img.astype(np.float32) / scale
    if g.ndim == 3:
        if g.shape[2] == 4:
            a = g[..., 3:4]
            g = g[..., :3] * a + (1.0 - a)
        if colour and g.shape[2] >= 3:
            g = np.ascontiguousarray(g[..., 2::-1])  # OpenCV's BGR → RGB
        else:
            g = cv2.cvtColor(g[..., :3], cv2.COLOR_BGR2GRAY) if g.shape[2] >= 3 else g[..., 0]
    if colour and g.ndim == 2:
        g = np.repeat(g[..., None], 3, axis=2)
    g = np.clip(np.nan_to_num(g, nan=1.0), 0.0, 1.0)
    if orientation != 1:
        g = np.ascontiguousarray(_ORIENT[orientation](g))
    max_side = 2048
    if max(g.shape) > max_side:
        f = max_side / max(g.shape)
        g = cv2.resize(g, (max(1, round(g.shape[1] * f)), max(1, round(g.shape[0] * f))),
                       interpolation=cv2.INTER_AREA)
    return g.astype(float)


def _glyphless(text: str) -> list[str]:
    """The characters of ``text`` the Hershey font cannot draw (OpenCV draws them as '?'):
    anything but printable ASCII and line breaks, each once, in order."""
    seen: dict[str, None] = {}
    for c in text:
        if c not in "\n\r" and not (" " <= c <= "~"):
            seen.setdefault(c)
    return list(seen)


def _char_name(c: str) -> str:
    import unicodedata

    name = unicodedata.name(c, "")
    code = f"U+{ord(c):04X}"
    if not c.isprintable():
        return f"{code}{' ' + name if name else ' (a control character)'}"
    return f"{c!r} ({code}{' ' + name if name else ''})"


def render_text(text: str, aspect: float = 1.0, height_px: int = 512, fill: float = 0.75) -> np.ndarray:
    """Black text on white with OpenCV's Hershey duplex font, centred, its ink filling
    ``fill`` of the frame. A literal ``\\n`` in the text starts a new line.

    The font has printable ASCII only: other characters are refused (not drawn as '?'), and
    so is text of more than MAX_TEXT characters. The layout is drawn at a scale that keeps it
    within MAX_LAYOUT_PIXELS, whatever the text."""
    if not text or not text.strip():
        raise UsageError(f"{param('text')} is empty; give at least one character")
    if len(text) > MAX_TEXT:
        raise UsageError(f"{param('text')} is {len(text):,} characters; at most {MAX_TEXT:,} can be drawn "
                         "legibly on one canvas")
    missing = _glyphless(text)
    if missing:
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise UsageError(f"{param('text')}: the Hershey font has no glyph for "
                         f"{', '.join(_char_name(c) for c in missing[:5])}{more}; it draws printable "
                         "ASCII (letters, digits, punctuation, space) and line breaks")
    lines = text.replace("\\n", "\n").splitlines() or [text]
    if not any(line.strip() for line in lines):
        raise UsageError(f"{param('text')} has only line breaks and spaces; give at least one character to draw")
    font, scale = cv2.FONT_HERSHEY_DUPLEX, 4.0
    thickness = 14  # bold strokes at this scale: a letter with a body to fill
    (lw, lh), base = max((cv2.getTextSize(s, font, scale, thickness) for s in lines), key=lambda z: z[0][0])
    pad = 4 * thickness
    rows = int(len(lines) * lh * 1.6) + 2 * pad + base
    if rows * (lw + 2 * pad) > MAX_LAYOUT_PIXELS:  # long text: a smaller font, same proportions
        f = (MAX_LAYOUT_PIXELS / (rows * (lw + 2 * pad))) ** 0.5
        scale, thickness = scale * f, max(1, round(thickness * f))
        (lw, lh), base = max((cv2.getTextSize(s, font, scale, thickness) for s in lines), key=lambda z: z[0][0])
        pad = 4 * thickness
        rows = int(len(lines) * lh * 1.6) + 2 * pad + base
    big = np.full((rows, lw + 2 * pad), 255, np.uint8)
    for i, line in enumerate(lines):
        w = cv2.getTextSize(line, font, scale, thickness)[0][0]
        y = pad + lh + int(i * lh * 1.6)
        cv2.putText(big, line, ((big.shape[1] - w) // 2, y), font, scale, 0, thickness, cv2.LINE_AA)
    ys, xs = np.nonzero(big < 255)
    ink = big[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
    W, H = max(8, round(height_px * aspect)), height_px
    f = fill * min(W / ink.shape[1], H / ink.shape[0])
    w, h = max(1, round(ink.shape[1] * f)), max(1, round(ink.shape[0] * f))
    ink = cv2.resize(ink, (w, h), interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_CUBIC)
    img = np.full((H, W), 255, np.uint8)
    x0, y0 = (W - w) // 2, (H - h) // 2
    img[y0 : y0 + h, x0 : x0 + w] = ink
    return img.astype(float) / 255.0


def sample_names() -> list[str]:
    root = resources.files("ergoframe.samples")
    return sorted(p.name[:-4] for p in root.iterdir() if p.name.endswith(".png"))


def load_sample(name: str) -> np.ndarray:
    names = sample_names()
    if name not in names:
        import difflib

        close = difflib.get_close_matches(name, names, n=1)
        hint = f" Did you mean '{close[0]}'?" if close else ""
        raise UsageError(f"{param('sample')}: no sample named '{name}'. Valid samples: {', '.join(names)}.{hint}")
    with resources.as_file(resources.files("ergoframe.samples") / f"{name}.png") as p:
        return load_image(p)


def adjust_contrast(grey: np.ndarray, mode: str = "auto") -> np.ndarray:
    """The contrast step before φ ∝ 1 − I.

    ``auto``: the background level (median of a thin frame around the image, when it is
    light) becomes white and the darkest 1 % black, so a grey studio background carries no
    ink and the ink goes to the subject. ``clahe``: local histogram equalisation, then
    ``auto``. ``none``: the raw image.
    """
    if mode not in CONTRASTS:
        raise UsageError(f"{param('contrast')}: '{mode}' is not a contrast mode. Valid modes: {', '.join(CONTRASTS)}")
    g = np.asarray(grey, dtype=float)
    if mode == "none":
        return g
    if mode == "clahe":
        u8 = np.round(g * 255).astype(np.uint8)
        g = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(u8).astype(float) / 255
    h, w = g.shape
    b = max(1, round(0.03 * min(h, w)))
    frame = np.concatenate([g[:b].ravel(), g[-b:].ravel(), g[:, :b].ravel(), g[:, -b:].ravel()])
    background = float(np.median(frame))
    white = background if background >= 0.5 else float(np.percentile(g, 99))
    black = float(np.percentile(g, 1))
    if white - black < 1.0 / 255:
        return g  # no contrast to stretch; blank images are caught by the caller
    return np.clip((g - black) / (white - black), 0.0, 1.0)


DETAIL_BLUR = 1.0 / 64  # the unsharp mask's blur, as a share of the fitted image's width


def sharpen(grey: np.ndarray, amount: float) -> np.ndarray:
    """Unsharp masking, g + amount·(g − G_σ g) clipped to [0, 1], σ = DETAIL_BLUR × the image's
    width: a feature darker than its surroundings at that scale (an eye, a glasses frame, a
    mouth) gets darker and its surroundings lighter, flat tones are unchanged. The blur mirrors
    the image at its border, so the border itself is not an edge."""
    g = np.asarray(grey, dtype=float)
    if amount <= 0:
        return g
    sigma = max(1.0, DETAIL_BLUR * g.shape[1])
    return np.clip(g + amount * (g - cv2.GaussianBlur(g, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)), 0.0, 1.0)


def parse_fit(spec: str) -> tuple[str, tuple[float, float, float, float] | None]:
    """``(mode, box)`` of a fit: ``("contain", None)``, ``("cover", None)`` or
    ``("crop", (x0, y0, x1, y1))``. A bad value is a one-line UsageError naming the value
    and the valid fits."""
    text = str(spec).strip()
    if text in ("contain", "cover"):
        return text, None
    head, sep, rest = text.partition(":")
    if head.strip() != "crop":
        raise UsageError(f"{param('fit')}: {text!r} is not a fit. {FIT_HELP}")
    parts = rest.split(",") if sep else []
    try:
        box = tuple(float(v) for v in parts)
    except ValueError:
        box = ()
    if len(box) != 4 or not all(np.isfinite(box)):
        raise UsageError(f"{param('fit')}: {text!r} is not a crop box; expected crop:x0,y0,x1,y1 with four "
                         f"numbers. {FIT_HELP}")
    x0, y0, x1, y1 = box
    if not (0 <= x0 < x1 <= 1 and 0 <= y0 < y1 <= 1):
        raise UsageError(f"{param('fit')}: {text!r} is not a box inside the image. {FIT_HELP}")
    return "crop", (x0, y0, x1, y1)


def fit_spec(spec: str) -> str:
    """The fit as it is recorded (summary.json's ``fit``): checked, without spaces, numbers
    as ``%g``."""
    mode, box = parse_fit(spec)
    return mode if box is None else "crop:" + ",".join(f"{v:g}" for v in box)


def fit_box(shape: tuple[int, int], size: tuple[float, float], fit: str = "contain") -> tuple[int, int, int, int]:
    """The part of an image of ``shape`` (rows, columns) that ``fit`` draws on a canvas of
    ``size`` (Lx, Ly): ``(r0, r1, c0, c1)``, rows r0:r1 and columns c0:c1 (at least one
    each). ``contain`` draws all of it; ``cover`` the centred part with the canvas's aspect
    ratio; ``crop`` its box."""
    h, w = int(shape[0]), int(shape[1])
    mode, box = parse_fit(fit)
    if mode == "contain":
        return 0, h, 0, w
    if mode == "cover":
        aspect = size[0] / size[1]
        if w / h > aspect:  # wider than the canvas: crop the sides
            cw = min(w, max(1, round(h * aspect)))
            c0 = (w - cw) // 2
            return 0, h, c0, c0 + cw
        ch = min(h, max(1, round(w / aspect)))
        r0 = (h - ch) // 2
        return r0, r0 + ch, 0, w
    x0, y0, x1, y1 = box  # type: ignore[misc]
    c0, r0 = min(w - 1, int(np.floor(x0 * w))), min(h - 1, int(np.floor(y0 * h)))
    c1, r1 = max(c0 + 1, int(np.ceil(x1 * w))), max(r0 + 1, int(np.ceil(y1 * h)))
    return r0, min(h, r1), c0, min(w, c1)


@dataclass
class Target:
    """The density the controller sees, on a pixel grid covering the whole canvas.

    ``density`` is 1 − I of the fitted image (row 0 at the top, y = Ly), quantised exactly
    as ``target.png`` stores it, so φ_k recomputes from the written file.
    """

    density: np.ndarray
    size: tuple[float, float]
    source: str
    # how from_grey made it: a scorecard judges a drawing against the image as given, unsharpened
    contrast: str = "auto"
    fit: str = "contain"
    detail: float = 0.0

    @classmethod
    def from_grey(cls, grey: np.ndarray, size: tuple[float, float], source: str,
                  contrast: str = "auto", width_px: int = TARGET_WIDTH_PX, fit: str = "contain",
                  detail: float = 0.0) -> "Target":
        """The target of a grey image: the part ``fit`` selects (:func:`fit_box`), its
        contrast step (judged on that part), fitted inside the canvas keeping its aspect
        ratio and sharpened by ``detail`` (:func:`sharpen`, at the fitted size), centred, white
        paper around."""
        r0, r1, c0, c1 = fit_box(np.shape(grey), size, fit)
        g = adjust_contrast(np.asarray(grey)[r0:r1, c0:c1], contrast)
        W = int(width_px)
        H = max(1, round(W * size[1] / size[0]))
        # Fit inside the canvas keeping the aspect ratio, centred; the rest is white paper.
        f = min(W / g.shape[1], H / g.shape[0])
        w, h = max(1, round(g.shape[1] * f)), max(1, round(g.shape[0] * f))
        if parse_fit(fit)[0] == "cover":  # the part has the canvas's aspect to a pixel: fill it all
            w, h = W, H
        interp = cv2.INTER_AREA if f < 1 else cv2.INTER_CUBIC
        fitted = sharpen(np.clip(cv2.resize(g, (w, h), interpolation=interp), 0.0, 1.0), detail)
        canvas = np.ones((H, W))
        x0, y0 = (W - w) // 2, (H - h) // 2
        canvas[y0 : y0 + h, x0 : x0 + w] = fitted
        dark = 1.0 - canvas
        peak = dark.max()
        if peak < 1.0 / 255:
            raise InputError(f"{source}: the image is blank (no dark pixels), so there is nothing to draw")
        png = np.round(255 * (1 - dark / peak)).astype(np.uint8)
        return cls(density=1.0 - png.astype(float) / 255, size=tuple(map(float, size)), source=source,
                   contrast=contrast, fit=fit, detail=float(detail))

    def png(self) -> np.ndarray:
        """The 8-bit grey image written as target.png (dark = dense)."""
        return np.round(255 * (1 - self.density)).astype(np.uint8)

    def phi_k(self, basis: Basis) -> np.ndarray:
        return basis.phi_k(self.density)
