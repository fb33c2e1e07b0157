"""Targets from files, text and samples (docs/design.md §2)."""
import cv2
import numpy as np
import pytest

from ergoframe.basis import Basis
from ergoframe.errors import InputError, UsageError
from ergoframe.target import Target, adjust_contrast, load_image, load_sample, render_text, sample_names


def _disc(h=60, w=80):
    yy, xx = np.mgrid[0:h, 0:w]
    return np.where((xx - 30) ** 2 + (yy - 25) ** 2 < 200, 0.2, 1.0)  # grey disc on white


@pytest.mark.parametrize("ext", [".png", ".jpg", ".bmp", ".tiff"])
def test_8bit_grey_files_in_every_format(tmp_path, ext):
    g = _disc()
    path = tmp_path / f"img{ext}"
    cv2.imwrite(str(path), np.round(g * 255).astype(np.uint8))
    got = load_image(path)
    assert got.shape == g.shape
    assert np.abs(got - g).mean() < 0.02


def test_16bit_rgb_and_rgba(tmp_path):
    g = _disc()
    u16 = np.round(g * 65535).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "a.png"), np.dstack([u16] * 3))
    assert np.allclose(load_image(tmp_path / "a.png"), g, atol=1e-3)
    cv2.imwrite(str(tmp_path / "b.tiff"), u16)
    assert np.allclose(load_image(tmp_path / "b.tiff"), g, atol=1e-3)
    # RGBA: a black square that is fully transparent must vanish (composited on white)
    rgba = np.zeros((40, 40, 4), np.uint8)
    rgba[..., 3] = 0
    rgba[10:20, 10:20, 3] = 255  # only this part is opaque black
    cv2.imwrite(str(tmp_path / "c.png"), rgba)
    got = load_image(tmp_path / "c.png")
    assert got[15, 15] == pytest.approx(0.0, abs=1e-6)
    assert got[30, 30] == pytest.approx(1.0, abs=1e-6)


def test_colour_becomes_luma(tmp_path):
    img = np.zeros((10, 10, 3), np.uint8)
    img[..., 2] = 255  # pure red in BGR
    cv2.imwrite(str(tmp_path / "red.png"), img)
    assert load_image(tmp_path / "red.png").mean() == pytest.approx(0.299, abs=0.01)


def test_target_fits_canvas_and_recomputes_from_its_png():
    t = Target.from_grey(_disc(), (0.4, 0.3), "disc", contrast="none")
    H, W = t.density.shape
    assert W / H == pytest.approx(0.4 / 0.3, rel=0.01)
    b = Basis(10, t.size)
    again = 1 - t.png().astype(float) / 255
    assert np.allclose(b.phi_k(again), t.phi_k(b))


def test_dark_region_is_dense_and_at_the_right_place():
    g = np.ones((100, 100))
    g[:20, :20] = 0.0  # dark top-left corner
    t = Target.from_grey(g, (1.0, 1.0), "corner", contrast="none", width_px=100)
    b = Basis(2, (1.0, 1.0))
    pk = b.phi_k(t.density)
    # Top-left: x small → cos(πx) > 0 ; y large → cos(πy) < 0
    assert pk[1, 0] > 0 and pk[0, 1] < 0


def test_auto_contrast_makes_a_grey_background_white():
    g = np.full((100, 100), 0.75)
    g[40:60, 40:60] = 0.1
    out = adjust_contrast(g, "auto")
    assert out[0, 0] == pytest.approx(1.0)
    assert out[50, 50] == pytest.approx(0.0, abs=0.02)
    # a dark background is left alone rather than bleached
    assert adjust_contrast(1 - g, "auto")[0, 0] < 0.5


def test_blank_image_is_an_error():
    with pytest.raises(InputError, match="blank"):
        Target.from_grey(np.ones((50, 50)), (1, 1), "white.png")


def test_text_renders_dark_ink_in_the_middle():
    g = render_text("N", aspect=1.0, height_px=128)
    assert g.shape == (128, 128)
    assert g.min() == 0.0 and g.max() == 1.0
    ink = g < 0.5
    ys, xs = np.nonzero(ink)
    assert abs(ys.mean() - 64) < 8 and abs(xs.mean() - 64) < 8
    with pytest.raises(UsageError, match="empty"):
        render_text("   ")


def test_samples_ship_inside_the_package():
    names = sample_names()
    assert {"portrait", "landscape", "letter"} <= set(names)
    for n in names:
        g = load_sample(n)
        assert g.ndim == 2 and 0 <= g.min() < g.max() <= 1
    with pytest.raises(UsageError, match="Did you mean 'portrait'"):
        load_sample("portrat")


# -- the detail step (unsharp masking after the contrast step) -------------------------------
def test_detail_darkens_a_small_dark_feature_and_leaves_flat_tones_alone():
    from ergoframe.target import sharpen

    grey = np.full((200, 300), 0.6)
    grey[95:105, 145:155] = 0.4  # a small dark feature, an eye at this scale
    out = sharpen(grey, 2.0)
    assert out[100, 150] < 0.4 - 0.1  # darker than it was
    assert out[100, 170] > 0.6  # a light halo beside it
    assert np.allclose(out[:40], 0.6) and np.allclose(out[:, :60], 0.6)  # flat tone, borders included
    assert np.array_equal(sharpen(grey, 0.0), grey)


def test_detail_is_applied_to_the_fitted_image_only_and_recorded(tmp_path):
    """The white paper around a contained image stays white (no dark frame at the image's
    border), and the run records the amount it was drawn with."""
    from ergoframe.draw import draw

    img = tmp_path / "grey.png"
    cv2.imwrite(str(img), np.full((100, 300), 150, np.uint8))  # flat mid-grey, wider than the canvas
    plain = Target.from_grey(cv2.imread(str(img), 0) / 255.0, (0.2, 0.2), "g", contrast="none")
    sharp = Target.from_grey(cv2.imread(str(img), 0) / 255.0, (0.2, 0.2), "g", contrast="none", detail=3.0)
    assert np.array_equal(plain.density, sharp.density)
    res = draw("canvas", text="N", detail=1.5, duration=1, out=tmp_path / "run")
    assert res.summary["detail"] == 1.5


def test_a_bad_detail_is_a_one_line_error(run_cli, tmp_path):
    code, _, err = run_cli("draw", "--text", "N", "--detail", "-1", "--out", tmp_path / "r")
    assert code == 2 and "--detail" in err and len(err.strip().splitlines()) == 1, err
