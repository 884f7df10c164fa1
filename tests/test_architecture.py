"""The shape of the lab: small modules, no defaults of their own, thin notebooks, honest __all__."""

from __future__ import annotations

import ast
import importlib
import json
import pkgutil
import re
from pathlib import Path

import pytest

import lab

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "lab"
MODULES = sorted(m.name for m in pkgutil.walk_packages(lab.__path__, "lab.") if m.name != "lab.__main__")
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
PLOTTING = re.compile(r"\b(plt\.|fig\b|fig,|axes\b|ax\.|\.imshow\(|\.plot\(|\.style\b)")


@pytest.mark.parametrize("path", sorted(SRC.rglob("*.py")), ids=lambda p: p.relative_to(SRC).as_posix())
def test_no_module_over_600_lines(path):
    n = len(path.read_text().splitlines())
    assert n <= 600, f"{path.relative_to(ROOT)}: {n} lines; split it along its jobs"


@pytest.mark.parametrize("path", sorted(SRC.rglob("*.py")), ids=lambda p: p.relative_to(SRC).as_posix())
def test_no_module_level_default_dicts(path):
    """params.yaml is the one place values live: no DEFAULTS / DEFAULT_* tables in code."""
    tree = ast.parse(path.read_text())
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        for t in targets:
            if isinstance(t, ast.Name) and t.id.lstrip("_").startswith("DEFAULT"):
                pytest.fail(f"{path.relative_to(ROOT)}:{node.lineno}: module-level {t.id} duplicates params.yaml")


@pytest.mark.parametrize("name", MODULES)
def test_all_lists_only_real_names(name):
    module = importlib.import_module(name)
    missing = [n for n in getattr(module, "__all__", []) if n not in vars(module)]
    assert not missing, f"{name}.__all__ lists names it does not define: {missing}"


def _code_lines(cell_source: str) -> list[str]:
    return [ln for ln in cell_source.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebooks_are_thin(path):
    """<= 60 lines of code outside plotting cells: the work is in tested lab functions."""
    nb = json.loads(path.read_text())
    n = 0
    for cell in nb["cells"]:
        if cell["cell_type"] != "code":
            continue
        src = "".join(cell["source"])
        if not PLOTTING.search(src):
            n += len(_code_lines(src))
    assert n <= 60, f"{path.name}: {n} lines of code outside plotting cells"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebooks_end_with_assertions(path):
    nb = json.loads(path.read_text())
    last = [c for c in nb["cells"] if c["cell_type"] == "code"][-1]
    assert "assert " in "".join(last["source"]), f"{path.name}: the last code cell should assert on what the stage made"


def test_params_yaml_writes_each_path_and_camera_once():
    """A path one stage writes and another reads, or a camera two stages use, is written once
    and referenced with a YAML alias, so changing it in one place changes it everywhere."""
    import yaml

    text = (ROOT / "params.yaml").read_text()
    params = yaml.safe_load(text)
    paths = {v for sec in params.values() if isinstance(sec, dict) for v in sec.values()
             if isinstance(v, str) and "/" in v}
    for p in sorted(paths):
        n = len(re.findall(rf"(?<![\w/.-]){re.escape(p)}(?![\w/.-])", text))
        assert n == 1, f"params.yaml writes {p!r} {n} times; write it once (&name) and alias it (*name)"
    assert text.count("fx: 612.41") == 1
