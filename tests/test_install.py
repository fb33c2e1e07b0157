"""A plain, non-editable install resolves plugins, samples and robot profiles by name."""
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import json
import ergoframe, ergoframe_plugins
from ergoframe.profile import profile_paths
from ergoframe.target import sample_names
from ergoframe.cli import main
rc = main(["draw", "--robot", "canvas", "--text", "N", "--duration", "2", "--out", "run", "--quiet"])
print(json.dumps({"rc": rc, "core": ergoframe.__file__, "plugins": ergoframe_plugins.__file__,
                  "canvas": str(profile_paths()["canvas"][0]), "samples": sample_names()}))
"""


def test_non_editable_install_from_another_directory(tmp_path):
    site = tmp_path / "site"
    # A real wheel build and install of the source tree into its own directory (offline:
    # dependencies come from the running environment).
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--quiet",
                    "--target", str(site), str(ROOT)], check=True, capture_output=True, cwd=tmp_path)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=str(site))
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, cwd=work, env=env)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout.strip().splitlines()[-1])
    assert info["rc"] == 0
    for key in ("core", "plugins", "canvas"):
        assert info[key].startswith(str(site)), (key, info[key])
    assert {"portrait", "landscape", "letter"} <= set(info["samples"])
    assert (work / "run" / "summary.json").exists()
