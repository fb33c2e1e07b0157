"""Images as users have them (issue 13, item 5): EXIF orientation applied, and how an image
fits the canvas (contain, cover, a crop box) chosen in the profile or on the command line."""
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image, ImageOps

from ergoframe import target as target_mod
from ergoframe.errors import UsageError
from ergoframe.target import Target, fit_box, fit_spec, load_image, parse_fit

ROOT = Path(__file__).resolve().parents[1]
CANVAS = (0.18, 0.20)  # robots/canvas.yaml

# The Pillow transpose that *stores* an upright picture under EXIF orientation o (the
# inverse of what a viewer applies to show it: ImageOps.exif_transpose).
STORE = {2: Image.Transpose.FLIP_LEFT_RIGHT, 3: Image.Transpose.ROTATE_180,
         4: Image.Transpose.FLIP_TOP_BOTTOM, 5: Image.Transpose.TRANSPOSE,
         6: Image.Transpose.ROTATE_90, 7: Image.Transpose.TRANSVERSE, 8: Image.Transpose.ROTATE_270}


def _upright(h=96, w=144) -> np.ndarray:
    """An RGB picture with no symmetry: a dark bar along the top, a dark block bottom-left,
    a mid-grey disc right of centre, on light grey."""
    img = np.full((h, w, 3), 235, np.uint8)
    img[6:18, 10 : w - 10] = 20
    img[h - 40 : h - 8, 8:40] = 40
    yy, xx = np.mgrid[0:h, 0:w]
    img[(xx - 100) ** 2 + (yy - 55) ** 2 < 15**2] = (60, 110, 160)
    return img


def _save_jpeg(path: Path, rgb: np.ndarray, orientation: int | None = None) -> Path:
    im = Image.fromarray(rgb)
    kw = {"quality": 95}
    if orientation is not None:
        im = im.transpose(STORE[orientation]) if orientation in STORE else im
        exif = Image.Exif()
        exif[0x0112] = orientation
        kw["exif"] = exif.tobytes()
    im.save(path, **kw)
    return path


@pytest.mark.parametrize("orientation", [1, 2, 3, 4, 5, 6, 7, 8])
def test_exif_orientation_gives_the_upright_image(tmp_path, orientation):
    up = _upright()
    upright = load_image(_save_jpeg(tmp_path / "upright.jpg", up))
    stored = _save_jpeg(tmp_path / f"o{orientation}.jpg", up, orientation)
    with Image.open(stored) as im:  # the file really is stored turned, with the tag
        assert im.getexif().get(0x0112) == orientation
        raw = np.asarray(im.convert("L"), float) / 255
        shown = np.asarray(ImageOps.exif_transpose(im).convert("L"), float) / 255  # what a viewer shows
    if orientation in (5, 6, 7, 8):
        assert raw.shape == upright.shape[::-1]
    got = load_image(stored)
    assert got.shape == upright.shape
    assert np.abs(got - shown).mean() < 0.01  # as Pillow's exif_transpose shows it
    assert np.abs(got - upright).mean() < 0.02  # = the upright picture (JPEG noise aside)
    a = Target.from_grey(got, CANVAS, "o")
    b = Target.from_grey(upright, CANVAS, "up")
    assert np.abs(a.density - b.density).mean() < 0.02


def test_exif_orientation_also_on_the_reduced_decode(tmp_path, monkeypatch):
    """A huge file is decoded at a reduced scale; it is turned once, not twice."""
    monkeypatch.setattr(target_mod, "MAX_FULL_PIXELS", 100)
    up = _upright(192, 288)
    for o in (6, 8, 3):
        got = load_image(_save_jpeg(tmp_path / f"o{o}.jpg", up, o))
        ref = cv2.resize(cv2.cvtColor(up, cv2.COLOR_RGB2GRAY), (36, 24), interpolation=cv2.INTER_AREA) / 255
        assert got.shape == (24, 36), o
        assert np.abs(got - ref).mean() < 0.05, o


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ergoframe", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd)


def _target_png(run: Path) -> np.ndarray:
    return cv2.imread(str(run / "target.png"), cv2.IMREAD_GRAYSCALE).astype(float) / 255


def test_cli_draws_a_sideways_phone_photo_upright(tmp_path):
    up = _upright()
    _save_jpeg(tmp_path / "upright.jpg", up)
    _save_jpeg(tmp_path / "phone.jpg", up, 6)  # stored sideways, as a phone held upright writes it
    for name in ("upright", "phone"):
        r = _cli("draw", "--image", tmp_path / f"{name}.jpg", "--duration", "0.5", "--out", tmp_path / name, "-q")
        assert r.returncode == 0, r.stderr
    a, b = _target_png(tmp_path / "phone"), _target_png(tmp_path / "upright")
    assert a.shape == b.shape
    assert np.abs(a - b).mean() < 0.02
    # and the bar is at the top: the upper tenth is the darkest band of the target
    rows = 1 - a.mean(axis=1)
    assert rows[: len(rows) // 2].sum() > rows[len(rows) // 2 :].sum()


def _dark_wide(path: Path) -> Path:
    """A 2:1 image with no white anywhere (textured mid-to-dark tones)."""
    rng = np.random.default_rng(0)
    g = rng.uniform(0.15, 0.6, (100, 200))
    g = cv2.GaussianBlur(g, (0, 0), 3)
    cv2.imwrite(str(path), np.round(g * 255).astype(np.uint8))
    return path


def test_cover_fills_the_canvas_with_no_white_margin(tmp_path):
    img = _dark_wide(tmp_path / "wide.png")
    for fit in ("contain", "cover"):
        r = _cli("draw", "--image", img, "--fit", fit, "--contrast", "none", "--duration", "0.5",
                 "--out", tmp_path / fit, "-q")
        assert r.returncode == 0, r.stderr
    contain, cover = _target_png(tmp_path / "contain"), _target_png(tmp_path / "cover")
    H, W = cover.shape
    assert W / H == pytest.approx(CANVAS[0] / CANVAS[1], rel=0.01)
    # contain (the default): a 2:1 image in a 0.9:1 canvas has white paper above and below
    assert (contain[0] == 1.0).all() and (contain[-1] == 1.0).all()
    # cover: every row and column carries the image, none of the canvas is left white
    assert not (cover == 1.0).all(axis=1).any()
    assert not (cover == 1.0).all(axis=0).any()
    assert (cover == 1.0).mean() < 0.01
    assert json.loads((tmp_path / "cover" / "summary.json").read_text())["fit"] == "cover"
    assert json.loads((tmp_path / "contain" / "summary.json").read_text())["fit"] == "contain"


def test_crop_box_selects_the_region(tmp_path):
    """A black disc in the top-right quarter and a grey block in the bottom-left: the box
    crop:0.5,0,1,0.5 draws the disc alone, filling the canvas's width."""
    h, w = 200, 200
    g = np.ones((h, w))
    yy, xx = np.mgrid[0:h, 0:w]
    g[(xx - 150) ** 2 + (yy - 50) ** 2 < 30**2] = 0.0
    g[130:180, 20:80] = 0.4
    cv2.imwrite(str(tmp_path / "q.png"), np.round(g * 255).astype(np.uint8))
    r = _cli("draw", "--image", tmp_path / "q.png", "--fit", "crop:0.5,0,1,0.5", "--duration", "0.5",
             "--out", tmp_path / "crop", "-q")
    assert r.returncode == 0, r.stderr
    t = 1 - _target_png(tmp_path / "crop")
    H, W = t.shape
    ys, xs = np.nonzero(t > 0.5)
    # the disc, centred in the canvas and about 60 % of its width across (60 px of a 100 px box)
    assert xs.mean() == pytest.approx(W / 2, abs=0.03 * W)
    assert ys.mean() == pytest.approx(H / 2, abs=0.03 * H)
    assert (xs.max() - xs.min()) / W == pytest.approx(0.6, abs=0.05)
    # nothing of the grey block (it is outside the box)
    assert ((t > 0.2) & (t < 0.8)).mean() < 0.01
    assert json.loads((tmp_path / "crop" / "summary.json").read_text())["fit"] == "crop:0.5,0,1,0.5"


def test_profile_sets_the_fit(tmp_path):
    canvas = (ROOT / "robots" / "canvas.yaml").read_text()
    (tmp_path / "cover.yaml").write_text(canvas.replace("  contrast: auto\n", "  contrast: none\n  fit: cover\n"))
    img = _dark_wide(tmp_path / "wide.png")
    r = _cli("draw", "--robot", tmp_path / "cover.yaml", "--image", img, "--duration", "0.5",
             "--out", tmp_path / "run", "-q")
    assert r.returncode == 0, r.stderr
    assert not (_target_png(tmp_path / "run") == 1.0).all(axis=1).any()
    # the command line overrides the profile
    r = _cli("draw", "--robot", tmp_path / "cover.yaml", "--image", img, "--fit", "contain", "--duration", "0.5",
             "--out", tmp_path / "run2", "-q")
    assert r.returncode == 0, r.stderr
    assert (_target_png(tmp_path / "run2")[0] == 1.0).all()


@pytest.mark.parametrize("value", ["sideways", "crop", "crop:0,0,1", "crop:a,0,1,1", "crop:0.6,0,0.4,1",
                                   "crop:0,0,1,1.5", "crop:-0.1,0,1,1", "crop:0,0,nan,1", "Cover"])
def test_bad_fit_is_a_one_line_error_exit_2(tmp_path, value):
    r = _cli("draw", "--fit", value, "--duration", "0.5", "--out", tmp_path / "o")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("ergoframe: error: --fit: ")
    assert repr(value) in lines[0]
    assert "contain, cover, crop:x0,y0,x1,y1" in lines[0]
    assert not (tmp_path / "o").exists()


def test_bad_fit_in_a_profile_names_the_file_and_field(tmp_path):
    canvas = (ROOT / "robots" / "canvas.yaml").read_text()
    (tmp_path / "bad.yaml").write_text(canvas.replace("  contrast: auto\n", "  contrast: auto\n  fit: stretch\n"))
    r = _cli("draw", "--robot", tmp_path / "bad.yaml", "--duration", "0.5", "--out", tmp_path / "o")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    for word in ("bad.yaml", "'draw.fit'", "'stretch'", "contain, cover, crop:x0,y0,x1,y1"):
        assert word in lines[0]


def test_library_speaks_of_its_parameter():
    with pytest.raises(UsageError) as exc:
        parse_fit("fill")
    assert exc.value.params == ("fit",)
    assert str(exc.value).startswith("fit: 'fill' is not a fit.")
    assert fit_spec(" crop:0.25, 0 ,0.75,1.0 ") == "crop:0.25,0,0.75,1"
    assert fit_box((100, 200), (1.0, 1.0), "contain") == (0, 100, 0, 200)
    assert fit_box((100, 200), (1.0, 1.0), "cover") == (0, 100, 50, 150)
    assert fit_box((200, 100), (2.0, 1.0), "cover") == (75, 125, 0, 100)
    assert fit_box((100, 200), (1.0, 1.0), "crop:0,0.5,0.5,1") == (50, 100, 0, 100)

