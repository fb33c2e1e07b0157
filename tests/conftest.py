import os
import signal
import sys
from pathlib import Path

import pytest

# A shell without job control starts background jobs with SIGINT ignored, and the ignoring is
# inherited by every process they start; ergoframe then rightly keeps ignoring it. The SIGINT
# tests are about a terminal's Ctrl-C, so the test session has the terminal's disposition.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


@pytest.fixture
def run_cli(capsys):
    """Run the CLI in-process; returns (exit code, stdout, stderr)."""
    from ergoframe.cli import main

    def run(*args):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:  # argparse usage errors
            code = exc.code
        out, err = capsys.readouterr()
        return code, out, err

    return run


@pytest.fixture(scope="session")
def check_run():
    """The independent checker shipped in ../shared/tools (skipped when absent)."""
    tool = SHARED / "tools" / "check_run.py"
    if not tool.exists():
        pytest.skip("../shared/tools/check_run.py is not available")
    import json
    import subprocess

    def check(run_dir, *extra):
        out = subprocess.run([sys.executable, str(tool), str(run_dir), *map(str, extra)],
                             capture_output=True, text=True, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    return check


def pip_install_target(src, site, cwd):
    """A real pip install of the package at ``src`` into the directory ``site`` (offline)."""
    import subprocess

    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--quiet",
                    "--target", str(site), str(src)], check=True, capture_output=True, cwd=cwd)


def ergoframe_in(site, *args, cwd):
    """Run the ergoframe CLI in a subprocess that also sees the packages installed in ``site``."""
    import subprocess

    env = dict(os.environ, PYTHONPATH=str(site))
    return subprocess.run([sys.executable, "-m", "ergoframe.cli", *map(str, args)], capture_output=True,
                          text=True, env=env, cwd=cwd)
