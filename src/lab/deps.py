"""Which source files a stage really runs: the import closure of its notebook.

``dvc.yaml`` lists, for every stage, the ``src/lab`` files its notebook imports (directly or
through other ``lab`` modules, lazy imports inside functions included) plus the runner that
executes and renders it (:data:`RUNNER`). ``tests/test_dvc.py`` compares the two, so a stage
cannot silently miss a module: editing any file a stage runs reruns that stage.

``python -m lab deps notebooks/04_weight_ablation.ipynb`` prints the closure.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
from pathlib import Path

__all__ = ["RUNNER", "notebook_sources", "import_closure", "notebook_closure", "covered"]

#: what runs every stage besides its notebook's imports: the command line, the papermill
#: runner, paths/params, atomic output, the machine stamp and the HTML template
RUNNER: tuple[str, ...] = (
    "src/lab/__init__.py",
    "src/lab/__main__.py",
    "src/lab/pipeline.py",
    "src/lab/config.py",
    "src/lab/io.py",
    "src/lab/report.py",
    "src/lab/templates",
)


def notebook_sources(path: str | os.PathLike) -> str:
    """The code cells of a notebook as one Python source (IPython magics dropped)."""
    nb = json.loads(Path(path).read_text())
    lines = []
    for cell in nb.get("cells", []):
        if cell.get("cell_type") != "code":
            continue
        src = "".join(cell.get("source", []))
        lines += [ln for ln in src.splitlines() if not ln.lstrip().startswith(("%", "!"))]
    return "\n".join(lines)


def _module_file(name: str, src_root: Path) -> Path | None:
    """``lab.x.y`` -> its file under ``src_root`` (``x/y.py`` or ``x/y/__init__.py``)."""
    base = src_root.joinpath(*name.split("."))
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    return None


def _imports(tree: ast.AST, *, module: str, is_package: bool) -> set[str]:
    """Every ``lab`` module named by the import statements of ``tree`` (at any depth)."""
    out: set[str] = set()
    pkg = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)  # `from lab import synth`
    return {m for m in out if m == "lab" or m.startswith("lab.")}


def import_closure(modules, *, src_root: str | os.PathLike = "src") -> set[Path]:
    """Files of the ``lab`` modules named, and of everything they import, transitively.

    A module's parent packages count too (``import lab.weight.features`` runs
    ``lab/__init__.py`` and ``lab/weight/__init__.py``).
    """
    src_root = Path(src_root)
    todo = list(modules)
    seen: set[str] = set()
    files: set[Path] = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        parts = name.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))
        f = _module_file(name, src_root)
        if f is None:  # a name imported from a module, not a module
            continue
        files.add(f)
        tree = ast.parse(f.read_text(), filename=str(f))
        todo.extend(_imports(tree, module=name, is_package=f.name == "__init__.py"))
    return files


def notebook_closure(notebook: str | os.PathLike, *, src_root: str | os.PathLike = "src") -> set[Path]:
    """The ``src/lab`` files a notebook runs."""
    tree = ast.parse(notebook_sources(notebook), filename=str(notebook))
    return import_closure(_imports(tree, module="__main__", is_package=False), src_root=src_root)


def covered(path: str | os.PathLike, deps) -> bool:
    """True when ``path`` is one of ``deps`` or lies inside a folder of ``deps``."""
    p = Path(path).as_posix()
    return any(p == d or p.startswith(d.rstrip("/") + "/") for d in (Path(x).as_posix() for x in deps))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("notebooks", nargs="+", help="stage notebooks, e.g. notebooks/04_weight_ablation.ipynb")


def main(args: argparse.Namespace) -> int:
    for nb in args.notebooks:
        print(f"{nb}:")
        for f in sorted(notebook_closure(nb)):
            print(f"  - {f.as_posix()}")
    return 0
