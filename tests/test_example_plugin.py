"""The example third-party package plugins/ergoframe-unicycle, installed for real into a
temporary site directory: it is listed with its package, passes conformance and draws an N."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ergoframe_in, pip_install_target

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "plugins" / "ergoframe-unicycle"
sys.path.insert(0, str(PKG / "tests"))
from letter import letter_scores  # noqa: E402  - the package's own measure of an N


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("example")
    site = root / "site"
    # Build from a copy: an in-tree build would leave build/ and *.egg-info in the repository.
    src = root / "src"
    subprocess.run(["cp", "-r", str(PKG), str(src)], check=True)
    for junk in ("build", "ergoframe_unicycle.egg-info"):
        subprocess.run(["rm", "-rf", str(src / junk)], check=True)
    pip_install_target(src, site, root)
    return site


_ergoframe = ergoframe_in


def test_listed_with_its_package(site, tmp_path):
    r = _ergoframe(site, "list", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    lines = [ln.split() for ln in r.stdout.splitlines()]
    assert ["unicycle", "ergoframe-unicycle", "0.1.0"] in lines
    bot = next(ln for ln in lines if ln and ln[0] == "unicycle_bot")
    assert bot[1] == "ergoframe-unicycle" and "BROKEN" not in bot


def test_conformance_of_the_installed_dynamics(site, tmp_path):
    r = _ergoframe(site, "check", "dynamics:unicycle", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 failed" in r.stdout and "FAIL" not in r.stdout


def test_controller_conformance_covers_the_installed_cart(site, tmp_path):
    # E-iSAC's suite runs on the cart, with the settings its profile ships.
    r = _ergoframe(site, "check", "controller:eisac", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "PASS  controller:eisac:converges[unicycle]" in r.stdout and "0 failed" in r.stdout
    # CFEC cannot drive a nonlinear cart, and says so naming both.
    r = _ergoframe(site, "draw", "--robot", "unicycle_bot", "--controller", "cfec", "--out", tmp_path / "r",
                   cwd=tmp_path)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "cfec" in err[0] and "unicycle" in err[0], r.stderr
    assert not (tmp_path / "r").exists()


def test_draws_a_recognisable_N_with_eisac(site, tmp_path):
    out = tmp_path / "run"
    r = _ergoframe(site, "draw", "--robot", "unicycle_bot", "--controller", "eisac", "--out", out,
                   "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["dynamics"] == "unicycle" and s["plan_info"]["path"].startswith("python")
    assert s["metric_final"] < 0.01 * s["metric_uniform"]
    inside, notches, outside = letter_scores(out)
    # ink lies on the strokes, the notches between them stay light, nothing outside. The
    # default (0.3 mm pen, 720 s) gave notch/letter ink 0.17-0.20 over seeds 0-2 with the old,
    # 1.7x too wide lines (the former 1.8 mm marker over 120 s, a scribble nobody reads as an N,
    # 0.29-0.39, failed here); drawn at the pen's width, seed 0 inks 0.60 of the strokes and
    # ~0.0001 of the notches.
    assert inside > 0.5 and notches < 0.25 * inside and outside < 0.03, (inside, notches, outside)
