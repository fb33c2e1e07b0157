"""The paper's experiment machinery: letter discrimination (Fig. 4d), the spring claim, the grid."""
import json

import pytest

pytestmark = pytest.mark.timeout(600)  # the planning of 60 s drawings, on a shared machine

from ergoframe.draw import draw
from ergoframe.reproduce import Cell, letter_distances, metric_at, reproduce, separation_time


@pytest.fixture(scope="module")
def n_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("letters") / "N"
    draw("canvas", text="N", controller="cfec", dynamics="single_integrator", duration=60,
         coefficients=20, out=out)
    return out


def test_the_drawn_letter_is_recognised_and_M_separates_last(n_run):
    times, dist = letter_distances(n_run)
    final = {k: d[-1] for k, d in dist.items()}
    assert min(final, key=final.get) == "N"
    others = {k: v for k, v in final.items() if k != "N"}
    assert min(others, key=others.get) == "M"  # the most similar letter stays closest
    sep = {k: separation_time(times, dist, "N", k) for k in others}
    assert sep["M"] >= max(sep["J"], sep["L"])
    # and N is ahead of every other letter well before the end
    assert max(sep.values()) < 10.0


def test_eisac_on_the_damped_spring_reduces_the_metric(tmp_path):
    res = draw("canvas", sample="portrait", controller="eisac", dynamics="damped_spring", duration=60,
               out=tmp_path / "spring")
    e10 = metric_at(res.out, 10.0)
    assert res.summary["metric_final"] <= 0.7 * e10  # at least 30 % lower than at 10 s
    assert res.summary["metric_final"] < 0.05 * res.summary["metric_uniform"]


def test_reproduce_writes_figures_table_and_claims(tmp_path):
    cells = [Cell("N", c, "single_integrator") for c in ("cfec", "eisac", "pto")] + \
            [Cell("N", "cfec", "double_integrator")]
    out = reproduce(tmp_path / "grid", duration=6.0, cells=cells)
    for name in ("N_single_integrator.png", "N_double_integrator.png", "metric_N.png", "letters.png"):
        assert (out / "figures" / name).stat().st_size > 1000
    table = (out / "table.md").read_text()
    assert "| N | single_integrator |" in table
    claims = json.loads((out / "claims.json").read_text())
    ids = {c["id"] for c in claims["claims"]}
    assert {"a:N:single_integrator", "b:N"} <= ids
    for c in claims["claims"]:  # every verdict comes with the numbers it rests on
        assert c["numbers"] and isinstance(c["holds"], bool)
    # a cell's ε in the table is the run's own summary, recomputable from its files
    s = json.loads((out / "runs" / "N-cfec-single_integrator" / "summary.json").read_text())
    assert f"{s['metric_final']:.3g}" in table
    # the cells ran as a sweep on a local Dask cluster: its index lists them, and no worker is left
    import csv

    import psutil

    with open(out / "index.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["point"], r["status"]) for r in rows] == [(c.key, "done") for c in cells]
    assert float(rows[0]["metric_final"]) == s["metric_final"]
    assert (out / "contact_sheet.png").is_file()
    left = [p for p in psutil.Process().children(recursive=True) if "resource_tracker" not in " ".join(p.cmdline())]
    assert not left, [p.cmdline() for p in left]


def test_the_grid_is_data_and_reproduce_names_no_plugin(tmp_path):
    """What is drawn comes from a grid file; reproduce.py itself names no controller,
    dynamics model or backend."""
    from pathlib import Path

    from ergoframe import registry
    from ergoframe.reproduce import load_grid

    grid = load_grid()
    assert [c.key for c in grid.cells][:3] == ["N-cfec-single_integrator", "N-eisac-single_integrator",
                                              "N-pto-single_integrator"]
    assert len(grid.cells) == 13 and grid.cells[-1].key == "portrait-eisac-damped_spring"
    code = Path(__import__("ergoframe.reproduce", fromlist=["x"]).__file__).read_text()
    for kind in ("controller", "dynamics", "backend"):
        for name in registry.names(kind):
            assert f'"{name}"' not in code and f"'{name}'" not in code, name

    path = tmp_path / "tiny.yaml"
    path.write_text("robot: canvas\nduration: 2\nimages: {E: {text: E}}\ncontrollers: [cfec]\n"
                    "dynamics: [double_integrator]\nsnapshots: [1, 2]\nclaims:\n"
                    "  - {kind: lowest, id: 'a:{image}', text: 'cfec is lowest ({image}, {duration} s)',"
                    " controller: cfec}\n")
    out = reproduce(tmp_path / "out", grid=path)
    claims = json.loads((out / "claims.json").read_text())["claims"]
    run = out / "runs" / "E-cfec-double_integrator" / "summary.json"
    stamp, said = run.stat().st_mtime_ns, (out / "claims.json").read_text()
    events = []
    assert reproduce(tmp_path / "out", grid=path, progress=lambda e, d: events.append((e, d))) == out
    # the second time the finished cell is kept, not drawn again: the same claims from the same run
    assert events[0] == ("start", {"total": 1, "pending": 0, "dashboard": None, "where": ""})
    assert run.stat().st_mtime_ns == stamp and (out / "claims.json").read_text() == said
    assert claims == [{"id": "a:E", "claim": "cfec is lowest (E, 2 s)", "holds": True,
                       "numbers": {"cfec": claims[0]["numbers"]["cfec"]}}]
    assert "| E | double_integrator |" in (out / "table.md").read_text()
    assert (out / "figures" / "E_double_integrator.png").is_file()


def test_a_bad_grid_names_the_file_and_field(tmp_path):
    from ergoframe.errors import ProfileError, UsageError
    from ergoframe.reproduce import load_grid

    path = tmp_path / "bad.yaml"
    path.write_text("robot: canvas\nimages: {E: {text: E}}\ncontrollers: [cfec]\ndynamics: [single_integrator]\ndurration: 5\n")
    with pytest.raises(ProfileError, match=r"bad.yaml: 'durration' is not a known field"):
        load_grid(path)
    with pytest.raises(UsageError, match=r"^grid .*nope.yaml: no such grid file"):
        load_grid(tmp_path / "nope.yaml")
