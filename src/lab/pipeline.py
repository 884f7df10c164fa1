"""Run one stage notebook the way ``dvc repro`` does.

``python -m lab run-notebook notebooks/01_calibration.ipynb reports/01_calibration.html
--section calibration`` executes the notebook with papermill (kernel ``python3``) with
the ``calibration`` section of ``params.yaml`` injected as one variable, ``params``, after
its ``parameters`` cell (which holds ``params = None``: run by hand, the notebook reads the
section itself, see :func:`lab.params.load_config`), then renders it to HTML with nbconvert's
JupyterLab template minus every CDN script. ``-p key value`` overrides one key of the
section. Nothing is written to the report path unless both steps succeed.
"""

from __future__ import annotations

import argparse
import importlib.abc
import importlib.util
import os
import re
import sys
import tempfile
from pathlib import Path

from .config import load_params, project_root
from .io import atomic_path

__all__ = ["run_notebook", "render_html", "prepare_report", "parameter_rows", "collapse_long_tables",
           "quiet_kernel", "TEMPLATE_DIR", "LONG_TABLE_ROWS"]

TEMPLATE_DIR = Path(__file__).parent / "templates" / "nbconvert"

#: an HTML table in a cell's output with more rows than this is folded in a <details>
LONG_TABLE_ROWS = 30

#: what the stage kernel runs before the notebook (see :func:`quiet_kernel`)
KERNEL_SETUP = "import lab.pipeline; lab.pipeline.quiet_kernel()"


class _NoDashComm(importlib.abc.MetaPathFinder):
    """Import ``dash._jupyter`` with ``comm.create_comm`` returning a ``DummyComm``.

    ``import open3d`` imports ``open3d.visualization.draw_plotly``, which imports ``dash``;
    inside a kernel, ``dash._jupyter`` opens a ``'dash'`` comm at import time, which no
    papermill frontend handles ("No handler found for comm target 'dash'"). No stage runs a
    Dash app, so the comm is made a local dummy and never opened.
    """

    def find_spec(self, name, path=None, target=None):
        if name != "dash._jupyter":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_quietly(module):
            import comm

            create = comm.create_comm
            comm.create_comm = comm.DummyComm
            try:
                exec_module(module)
            finally:
                comm.create_comm = create

        spec.loader.exec_module = exec_quietly
        return spec


def quiet_kernel() -> None:
    """Run in the stage kernel before the notebook: no Jupyter side effects of imports.

    ``open3d`` imported in a kernel enables its WebRTC web visualizer (turned off with
    ``OPEN3D_DISABLE_WEB_VISUALIZER``) and, through ``dash``, opens a comm nothing answers.
    """
    os.environ["OPEN3D_DISABLE_WEB_VISUALIZER"] = "true"
    if "dash._jupyter" not in sys.modules and not any(isinstance(f, _NoDashComm) for f in sys.meta_path):
        sys.meta_path.insert(0, _NoDashComm())


def ipc_kernel_manager(socket_dir: str | os.PathLike) -> type:
    """A jupyter_client ``KernelManager`` class whose kernel talks over IPC sockets in
    ``socket_dir`` (not TCP on localhost: no "running over TCP without encryption")."""
    from jupyter_client.manager import KernelManager

    prefix = str(Path(socket_dir) / "kernel")

    class IPCKernelManager(KernelManager):
        def __init__(self, **kwargs):
            kwargs.setdefault("transport", "ipc")
            kwargs.setdefault("ip", prefix)
            super().__init__(**kwargs)

    return IPCKernelManager


def parameter_rows(source: str, *, width: int = 120) -> list[tuple[str, str]]:
    """The values a parameters cell assigns, as ``(name, value)`` rows for a small table:
    nested mappings flattened to dotted keys, each value its ``repr`` cut to ``width``
    characters. Statements that are not literal assignments are left out.

    >>> parameter_rows("# Parameters\\nparams = {'seed': 3, 'io': {'out': 'a.json'}}\\nn = 2")
    [('params.seed', '3'), ('params.io.out', "'a.json'"), ('n', '2')]
    """
    import ast

    try:
        tree = ast.parse(source)
    except SyntaxError:
        return []
    rows: list[tuple[str, str]] = []

    def add(key: str, value) -> None:
        if isinstance(value, dict) and value:
            for k, v in value.items():
                add(f"{key}.{k}", v)
            return
        text = repr(value)
        rows.append((key, text if len(text) <= width else text[: width - 1] + "\u2026"))

    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            try:
                add(node.targets[0].id, ast.literal_eval(node.value))
            except ValueError:
                continue
    return rows


_TABLE = re.compile(r"<table\b.*?</table>", re.IGNORECASE | re.DOTALL)
_ROW = re.compile(r"<tr\b", re.IGNORECASE)


def collapse_long_tables(html: str, *, max_rows: int = LONG_TABLE_ROWS) -> str:
    """Fold every ``<table>`` of ``html`` with more than ``max_rows`` rows (``<tr>``) in a
    ``<details class="lab-long-table">`` whose summary names the row count; shorter tables
    and the rest of the text are returned unchanged.

    >>> collapse_long_tables("<table>" + "<tr><td>1</td></tr>" * 3 + "</table>", max_rows=2)[:60]
    '<details class="lab-long-table"><summary>table of 3 rows (cl'
    """
    def fold(match) -> str:
        table = match.group(0)
        n = len(_ROW.findall(table))
        if n <= max_rows:
            return table
        return (f'<details class="lab-long-table"><summary>table of {n} rows (click to open)</summary>'
                f"{table}</details>")

    return _TABLE.sub(fold, html)


def prepare_report(nb):
    """Ready an executed notebook (``nbformat`` node, changed in place and returned) for the
    ``lab_offline`` template: the injected parameters cell gets its values as
    ``metadata.lab_parameters`` rows (:func:`parameter_rows`) and long HTML tables in the
    outputs are folded (:func:`collapse_long_tables`). The code itself is kept whole."""
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        tags = cell.metadata.get("tags", [])
        if "injected-parameters" in tags:
            cell.metadata["lab_parameters"] = [list(r) for r in parameter_rows(cell.source)]
        for out in cell.get("outputs", []):
            data = out.get("data") if isinstance(out, dict) else None
            if data and "text/html" in data:
                html = data["text/html"]
                html = "".join(html) if isinstance(html, list) else html
                data["text/html"] = collapse_long_tables(html)
    return nb


def render_html(notebook: str | os.PathLike, html: str | os.PathLike) -> Path:
    """Render an executed notebook to a self-contained offline HTML file: code folded
    behind a "show code" toggle, parameters as a table, long tables folded."""
    import nbformat
    from nbconvert import HTMLExporter

    nb = prepare_report(nbformat.read(str(notebook), as_version=4))
    exporter = HTMLExporter(template_name="lab_offline", extra_template_basedirs=[str(TEMPLATE_DIR)])
    body, _ = exporter.from_notebook_node(nb)
    with atomic_path(html) as tmp:
        tmp.write_text(body, encoding="utf-8")
    return Path(html)


def _stamp_machine(metrics_path: str | None) -> None:
    """Record the machine in a stage's metrics JSON if the notebook did not."""
    if not metrics_path or not Path(metrics_path).is_file():
        return
    from .io import read_json, write_json
    from .report import machine_info

    metrics = read_json(metrics_path)
    if isinstance(metrics, dict) and "machine" not in metrics:
        metrics["machine"] = machine_info()
        write_json(metrics_path, metrics)


def run_notebook(
    notebook: str | os.PathLike,
    html: str | os.PathLike,
    *,
    section: str | None = None,
    parameters: dict | None = None,
    executed: str | os.PathLike | None = None,
    progress: bool = True,
) -> Path:
    """Execute ``notebook`` with papermill and render it to ``html``.

    The notebook's ``params`` is ``params.yaml[section]`` updated with ``parameters``. The
    kernel runs in the project root. ``executed`` keeps the executed ``.ipynb``.
    """
    import papermill as pm

    root = project_root()
    params = dict(load_params(section)) if section else {}
    unknown = sorted(set(parameters or {}) - set(params)) if section else []
    if unknown:
        raise KeyError(f"params.yaml section '{section}' has no key {', '.join(map(repr, unknown))} to override")
    params.update(parameters or {})
    with tempfile.TemporaryDirectory(prefix="lab-nb-") as tmpdir:
        out = Path(tmpdir) / Path(notebook).name
        pm.execute_notebook(
            str(notebook),
            str(out),
            parameters={"params": params},
            kernel_name="python3",
            cwd=str(root),
            progress_bar=progress,
            log_output=False,
            kernel_manager_class=ipc_kernel_manager(tmpdir),
            extra_arguments=[f"--IPKernelApp.exec_lines={KERNEL_SETUP}"],
        )
        _stamp_machine(str(root / params["metrics"]) if params.get("metrics") else None)
        render_html(out, html)
        if executed:
            with atomic_path(executed) as tmp:
                tmp.write_bytes(out.read_bytes())
    return Path(html)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("notebook", help="the stage notebook, e.g. notebooks/01_calibration.ipynb")
    parser.add_argument("html", help="the report to write, e.g. reports/01_calibration.html")
    parser.add_argument("--section", help="params.yaml section to inject as the notebook's parameters")
    parser.add_argument(
        "-p", "--param", nargs=2, action="append", default=[], metavar=("NAME", "YAML"),
        help="override one parameter (value parsed as YAML)",
    )


def main(args: argparse.Namespace) -> int:
    import yaml

    overrides = {k: yaml.safe_load(v) for k, v in args.param}
    try:
        run_notebook(args.notebook, args.html, section=args.section, parameters=overrides)
    except Exception as exc:  # papermill's error already carries the failing cell
        print(f"run-notebook: {args.notebook} failed: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {args.html}")
    return 0
