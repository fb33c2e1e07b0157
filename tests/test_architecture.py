"""The core knows no concrete plugin, no CLI library and no terminal I/O (STYLE.md)."""
import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

CORE = Path(__file__).resolve().parents[1] / "ergoframe"
FRONT_END = {"cli.py", "__main__.py", "vpype_plugin.py"}  # vpype_plugin: the `vpype ergoframe` command
FORBIDDEN = ("ergoframe_plugins", "argparse", "tqdm", "click", "rich")


@pytest.mark.parametrize("path", sorted(p for p in CORE.glob("*.py") if p.name not in FRONT_END),
                         ids=lambda p: p.name)
def test_core_module_imports_no_plugin_or_front_end(path):
    tree = ast.parse(path.read_text())
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    bad = [n for n in names if n.split(".")[0] in FORBIDDEN]
    assert not bad, f"{path.name} imports {bad}"
    assert "print(" not in path.read_text(), f"{path.name} prints: terminal I/O belongs to the CLI"


def test_importing_the_core_loads_no_plugin():
    code = ("import sys, ergoframe, ergoframe.draw, ergoframe.registry, ergoframe.profile, ergoframe.run,"
            " ergoframe.export, ergoframe.reproduce, ergoframe.conformance;"
            "print(sorted(m for m in sys.modules if m.startswith(('ergoframe_plugins', 'tqdm', 'argparse'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_core_modules_speak_no_flags():
    """Only the front end names command-line flags; the core names its parameters."""
    for path in CORE.glob("*.py"):
        if path.name in FRONT_END:
            continue
        text = path.read_text()
        code = re.sub(r'"""[\s\S]*?"""', "", text)  # docstrings may mention the CLI
        found = re.findall(r"""["'][^"'\n]*--[a-z][a-z-]*""", code)
        assert not found, f"{path.name} names flags: {found}"


def test_the_top_level_api_exports_what_authors_and_users_need():
    import subprocess
    import sys

    code = ("import ergoframe, ergoframe.draw, ergoframe.interfaces as i, ergoframe.run as r;"
            "assert callable(ergoframe.draw) and ergoframe.draw is ergoframe.draw.__globals__['draw'];"
            "assert ergoframe.Controller is i.Controller and ergoframe.Transport is i.Transport;"
            "assert ergoframe.Run is r.Run and ergoframe.load_profile.__module__ == 'ergoframe.profile';"
            "missing = [n for n in ergoframe.__all__ if not hasattr(ergoframe, n)]; assert not missing, missing")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
