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


#: matplotlib methods: a call ``x.<one of these>(...)`` (or ``x.set_*``) draws, whatever ``x`` is
PLOT_METHODS = frozenset({
    "imshow", "plot", "hist", "scatter", "bar", "barh", "errorbar", "fill_between", "axhline", "axvline", "axvspan",
    "axhspan", "legend", "axis", "quiver", "colorbar", "tight_layout", "show", "subplots", "figure", "add_subplot",
    "plot_trisurf", "tick_params", "suptitle", "grid", "text", "annotate", "savefig", "close", "contour", "contourf",
    "boxplot", "step", "pie", "get_color"})
#: names of matplotlib objects: a call on an attribute of one (``ax[0].foo(...)``) draws
PLOT_NAMES = re.compile(r"^(plt|fig\w*|ax\w*|axs|axes|a\d?|cbar)$")
#: builtins a plotting statement may call on its way (``range(len(x))``, ``zip(axes, names)``)
PLOT_BUILTINS = frozenset({"len", "range", "zip", "enumerate", "int", "float", "str", "list", "tuple", "max", "min", "round", "abs"})
#: formatting a displayed table: ``tab.round(3)``, ``s.to_frame()``, ``t.style.format(...)``
SHOW_METHODS = frozenset({"round", "to_frame", "format", "head", "astype"})
BLOCKS = (ast.If, ast.For, ast.While, ast.With, ast.Try, ast.FunctionDef)
MAX_NOTEBOOK_STATEMENTS = 60


def _root_name(node: ast.AST) -> str:
    while isinstance(node, (ast.Attribute, ast.Subscript, ast.Call)):
        node = node.func if isinstance(node, ast.Call) else node.value
    return node.id if isinstance(node, ast.Name) else ""


def _plotting_call(call: ast.Call) -> bool:
    f = call.func
    if isinstance(f, ast.Name):
        return f.id in PLOT_BUILTINS
    return isinstance(f, ast.Attribute) and (
        f.attr in PLOT_METHODS or f.attr.startswith("set_") or bool(PLOT_NAMES.match(_root_name(f))))


def _calls(node: ast.AST) -> list[ast.Call]:
    return [n for n in ast.walk(node) if isinstance(n, ast.Call)]


def _shown(node: ast.AST) -> bool:
    return all(_plotting_call(c) or (isinstance(c.func, ast.Attribute) and c.func.attr in SHOW_METHODS) for c in _calls(node))


def _is_plotting(stmt: ast.stmt) -> bool:
    if isinstance(stmt, ast.Expr):
        v = stmt.value
        if isinstance(v, ast.Call) and isinstance(v.func, ast.Name) and v.func.id in ("display", "print"):
            if all(_shown(a) for a in v.args):
                return True
        elif _shown(v):
            return True
    if isinstance(stmt, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Expr)):
        calls = _calls(stmt)
        return bool(calls) and all(_plotting_call(c) for c in calls)
    return False


def count_statements(stmts: list[ast.stmt]) -> int:
    """Statements of ``stmts`` that are not plotting (see :func:`test_notebooks_are_thin`)."""
    n = 0
    for s in stmts:
        if isinstance(s, BLOCKS):
            body = [*s.body, *getattr(s, "orelse", []), *(x for h in getattr(s, "handlers", []) for x in h.body),
                    *getattr(s, "finalbody", [])]
            inner = count_statements(body)
            header = [getattr(s, k) for k in ("test", "iter") if hasattr(s, k)]
            header_plots = all(_plotting_call(c) for h in header for c in _calls(h))
            n += inner + (0 if inner == 0 and header_plots and not isinstance(s, ast.FunctionDef) else 1)
        elif not _is_plotting(s):
            n += 1
    return n


def notebook_statements(path: Path) -> int:
    """Non-plotting statements in the code cells of a notebook (IPython magics dropped)."""
    n = 0
    for cell in json.loads(path.read_text())["cells"]:
        if cell["cell_type"] == "code":
            src = "".join(cell["source"])
            n += count_statements(ast.parse("\n".join(ln for ln in src.splitlines() if not ln.lstrip().startswith(("%", "!")))).body)
    return n


def _stmts(src: str) -> int:
    return count_statements(ast.parse(src).body)


def test_statement_counter():
    assert _stmts("import numpy as np\nx = np.ones(3)\ny = x + 1") == 3
    assert _stmts("fig, ax = plt.subplots(1, 2)\nax[0].imshow(img); ax[0].set_title(f'{len(x)} berries')\nplt.show()") == 0
    assert _stmts("ax.imshow(np.where(d > 0, d, np.nan))") == 1  # computing inside a plotting call counts
    assert _stmts("for a in axes.ravel():\n    a.axis('off')") == 0
    assert _stmts("for stem in stems:\n    s = read(stem)\n    ax.imshow(s)") == 2  # the loop and the read
    assert _stmts("if ok:\n    t = f(x)\n    assert t") == 3
    assert _stmts("table\ntable.round(3)\ndisplay(counts)\nprint(f'{n} images')\ntable.style.format('{:.4f}')") == 0
    assert _stmts("pd.DataFrame(rows)\nprint(json.dumps(out))") == 2  # building a table is work
    assert _stmts("def load(s):\n    return cv2.imread(s)") == 2


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebooks_are_thin(path):
    """At most 60 non-plotting statements per notebook, whatever the cell: the work is in
    tested lab functions.

    Each code cell is parsed (IPython ``%`` / ``!`` lines dropped, as
    :func:`lab.deps.notebook_sources` does). Every statement counts, at the top level and
    inside ``if`` / ``for`` / ``while`` / ``with`` / ``try`` blocks and ``def`` bodies
    (the block itself counts one, unless it only draws), imports and assertions included,
    except a *plotting* statement:

    - an assignment or expression whose calls are all on matplotlib objects: an attribute
      of ``plt``, ``fig…``, ``ax…``, ``axs``, ``axes``, ``a``/``a1``…, ``cbar`` (subscripts
      included, ``axes[0].…``), or a matplotlib method (``.imshow .plot .hist .scatter .bar
      .errorbar .legend .axis .set_* .subplots .tight_layout .show`` …, see ``PLOT_METHODS``)
      on any object, with only the builtins of ``PLOT_BUILTINS`` besides: a computation
      inside a plotting call (``ax.imshow(np.where(...))``) makes it count;
    - the display of a value: a bare expression, ``display(...)`` or ``print(...)`` of
      names, subscripts and f-strings, formatted at most with ``.round .to_frame .format
      .head .astype``; building the table (``pd.DataFrame(...)``) counts.
    """
    n = notebook_statements(path)
    assert n <= MAX_NOTEBOOK_STATEMENTS, f"{path.name}: {n} non-plotting statements (at most {MAX_NOTEBOOK_STATEMENTS}); move the work into lab"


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


def _package_of(module: str) -> str:
    """``lab.detection.runner`` -> ``lab.detection``; ``lab.camera`` -> ``lab.camera``."""
    parts = module.split(".")
    return ".".join(parts[:2])


def _import_graph() -> dict[str, set[str]]:
    """{lab top-level package or module: the other ones it imports}, lazy imports inside functions included."""
    from lab import deps

    graph: dict[str, set[str]] = {}
    for path in SRC.rglob("*.py"):
        rel = path.relative_to(SRC.parent).with_suffix("")
        is_pkg = rel.name == "__init__"
        module = ".".join(rel.parts[:-1] if is_pkg else rel.parts)
        src = _package_of(module)
        for target in deps._imports(ast.parse(path.read_text()), module=module, is_package=is_pkg):
            dst = _package_of(target)
            if dst != src and dst != "lab":
                graph.setdefault(src, set()).add(dst)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every elementary cycle found by a depth-first search (each reported once, from its smallest node)."""
    found = set()
    out = []

    def walk(start, node, path):
        for nxt in sorted(graph.get(node, ())):
            if nxt == start:
                cyc = path[:]
                key = tuple(sorted(cyc))
                if key not in found:
                    found.add(key)
                    out.append(cyc + [start])
            elif nxt not in path and nxt > start:
                walk(start, nxt, path + [nxt])

    for start in sorted(graph):
        walk(start, start, [start])
    return out


def test_cycle_finder():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle_between_packages():
    """Issue 22: no lab package imports another that imports it back (lazy imports counted): the frame ->
    robot benchmark lives in lab.robot.benchmark, above lab.detection, so detection never imports robot."""
    graph = _import_graph()
    assert "lab.robot" not in graph.get("lab.detection", set())
    assert not _cycles(graph), f"import circles between lab packages: {_cycles(graph)}"
