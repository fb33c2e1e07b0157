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
    # Notch/letter ink is 0.17-0.20 over seeds 0-2 with the profile's 0.3 mm pen over 720 s;
    # the former 1.8 mm marker over 120 s (a scribble, not a readable N) gave 0.29-0.39.
    assert inside > 0.7 and notches < 0.25 * inside and outside < 0.03, (inside, notches, outside)
