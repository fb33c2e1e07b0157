"""ergoframe-unicycle's own tests: the public conformance suite, and its default drawing is an N.

Run after installing the package: ``pytest tests/`` in plugins/ergoframe-unicycle.
"""
import json

from ergoframe.conformance import parametrize_checks
from ergoframe.draw import draw

from letter import letter_scores


@parametrize_checks("dynamics", "unicycle")
def test_conformance(check):
    check()


@parametrize_checks("robot", "unicycle_bot")
def test_profile_conformance(check):
    check()


def test_default_draw_is_an_N(tmp_path):
    res = draw("unicycle_bot", out=tmp_path / "run")
    s = json.loads((res.out / "summary.json").read_text())
    assert s["controller"] == "eisac" and s["dynamics"] == "unicycle"
    assert s["metric_final"] < 0.01 * s["metric_uniform"]
    assert 0.25 <= s["ink_coverage"] <= 0.6
    inside, notches, outside = letter_scores(res.out)
    assert inside > 0.6 and notches < 0.45 * inside and outside < 0.05, (inside, notches, outside)
