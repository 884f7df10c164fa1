"""The notebook runner, the offline HTML, the index page and the atomic writers."""

from __future__ import annotations

import json
import re

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from lab import config, io, pipeline, report


def _notebook(path, *, body="assert params['x'] > 0\nprint('x is', params['x'])"):
    nb = new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    params = new_code_cell("params = None")
    params.metadata["tags"] = ["parameters"]
    nb.cells = [new_markdown_cell("# A stage\n$a^2$"), params, new_code_cell(body)]
    nbformat.write(nb, str(path))
    return path


def test_run_notebook_injects_parameters_and_renders_offline_html(tmp_path):
    nb = _notebook(tmp_path / "stage.ipynb", body="import matplotlib\nmatplotlib.use('Agg')\nprint('x is', params['x'])")
    html = tmp_path / "out" / "stage.html"
    executed = tmp_path / "out" / "stage.ipynb"
    pipeline.run_notebook(nb, html, parameters={"x": 41}, executed=executed, progress=False)
    text = html.read_text()
    assert "x is 41" in text
    # no script is loaded from anywhere: the report opens offline
    assert not re.findall(r"<script[^>]+src=", text)
    assert "cdnjs" not in text and "jsdelivr" not in text
    ran = nbformat.read(str(executed), as_version=4)
    assert any("injected-parameters" in c.metadata.get("tags", []) for c in ran.cells)


def test_metrics_get_the_machine_stamped(tmp_path, monkeypatch):
    monkeypatch.setenv("LAB_ROOT", str(tmp_path))
    body = "import json, pathlib\npathlib.Path(params['metrics']).write_text(json.dumps({'v': params['x']}))"
    nb = _notebook(tmp_path / "stage.ipynb", body=body)
    pipeline.run_notebook(nb, tmp_path / "stage.html", parameters={"x": 3, "metrics": "m.json"}, progress=False)
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["v"] == 3 and m["machine"]["cores"] >= 1 and "cpu" in m["machine"]


def test_failing_notebook_leaves_no_report(tmp_path):
    nb = _notebook(tmp_path / "stage.ipynb")
    html = tmp_path / "stage.html"
    with pytest.raises(Exception, match="AssertionError"):
        pipeline.run_notebook(nb, html, parameters={"x": -1}, progress=False)
    assert not html.exists() and not list(tmp_path.glob(".stage.html*"))


def test_every_stage_notebook_takes_its_section_as_one_params_variable(project_root):
    """One source for every value: the parameters cell holds `params = None` and nothing else;
    the notebook validates the injected section against its module's schema."""
    for nb_path in sorted((project_root / "notebooks").glob("*.ipynb")):
        nb = nbformat.read(str(nb_path), as_version=4)
        tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
        assert len(tagged) == 1, f"{nb_path.name}: needs exactly one cell tagged 'parameters'"
        assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), f"{nb_path.name}: committed with outputs"
        code = [ln for ln in tagged[0].source.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        assert code == ["params = None"], f"{nb_path.name}: the parameters cell must be `params = None`, got {code}"
        section = _section_for(project_root, nb_path.name)
        assert section, f"{nb_path.name}: no dvc.yaml stage runs it with --section"
        body = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
        assert re.search(rf"load_config\(\s*[\w.]+,\s*params,\s*section=\"{section}\"\)", body), (
            f"{nb_path.name}: does not validate its section with load_config(<Schema>, params, section=\"{section}\")")


def test_run_notebook_refuses_an_override_of_an_unknown_key(tmp_path, monkeypatch):
    (tmp_path / "params.yaml").write_text("stage: {x: 1}\n")
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    monkeypatch.setenv("LAB_ROOT", str(tmp_path))
    nb = _notebook(tmp_path / "stage.ipynb")
    with pytest.raises(KeyError, match="section 'stage' has no key 'y'"):
        pipeline.run_notebook(nb, tmp_path / "stage.html", section="stage", parameters={"y": 2}, progress=False)
    assert not (tmp_path / "stage.html").exists()


def _section_for(root, notebook_name):
    text = " ".join((root / "dvc.yaml").read_text().split())
    m = re.search(rf"run-notebook notebooks/{re.escape(notebook_name)} \S+ --section (\w+)", text)
    return m.group(1) if m else None


def test_index_links_reports_and_names_the_machine(tmp_path):
    (tmp_path / "metrics").mkdir()
    (tmp_path / "01_calibration.html").write_text("<html></html>")
    io.write_json(tmp_path / "metrics" / "01_calibration.json",
                  {"rms_px": 0.0673, "relative_error": {"fx": 1e-5}, "machine": {"cpu": "Test CPU", "cores": 2, "python": "3.11"}})
    page = report.build_index(tmp_path).read_text()
    assert 'href="01_calibration.html"' in page
    assert "rms_px" in page and "0.0673" in page and "relative_error.fx" in page
    assert "Test CPU (2 cores" in page
    assert "<script" not in page


def test_index_escapes_every_value(tmp_path):
    (tmp_path / "metrics").mkdir()
    io.write_json(tmp_path / "metrics" / "99_<b>odd.json", {"a<b": 1, "machine": "<script>x</script> & co"})
    page = report.build_index(tmp_path).read_text()
    assert "<b>" not in page and "<script" not in page
    assert "99_&lt;b&gt;odd" in page and "a&lt;b" in page and "&lt;script&gt;x&lt;/script&gt; &amp; co" in page
    assert page.count("<section>") == 1 and "<table><tr><td>a&lt;b</td><td>1</td></tr></table>" in page


def test_index_without_stages(tmp_path):
    page = report.build_index(tmp_path).read_text()
    assert "No stage has run yet." in page and "<section>" not in page


def test_headline_skips_machine_and_non_numbers():
    rows = dict(report.headline({"a": 1.5, "b": "text", "machine": {"cores": 2}, "c": {"d": 3}, "flag": True}))
    assert rows == {"a": 1.5, "c.d": 3}


def test_headline_puts_preferred_keys_first():
    rows = report.headline({"a": 1, "seconds": {"t": 9}, "z": {"x": 2, "y": 3}}, prefer=("z.y", "z"))
    assert [k for k, _ in rows] == ["z.y", "z.x", "a", "seconds.t"]


def test_atomic_path_keeps_old_file_on_error(tmp_path):
    target = tmp_path / "x.json"
    io.write_json(target, {"v": 1})
    with pytest.raises(RuntimeError):
        with io.atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert json.loads(target.read_text()) == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def test_atomic_dir_replaces_whole_folder(tmp_path):
    target = tmp_path / "d"
    with io.atomic_dir(target) as tmp:
        (tmp / "a").write_text("1")
    with pytest.raises(ValueError):
        with io.atomic_dir(target) as tmp:
            (tmp / "b").write_text("2")
            raise ValueError
    assert sorted(p.name for p in target.iterdir()) == ["a"]
    with io.atomic_dir(target) as tmp:
        (tmp / "c").write_text("3")
    assert sorted(p.name for p in target.iterdir()) == ["c"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_read_json_names_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{nope")
    with pytest.raises(ValueError, match="bad.json: not valid JSON"):
        io.read_json(bad)


def test_load_params_unknown_section_is_named(tmp_path):
    (tmp_path / "params.yaml").write_text("a: {b: 1}\n")
    assert config.load_params("a", path=tmp_path / "params.yaml") == {"b": 1}
    with pytest.raises(KeyError, match="no section 'z'"):
        config.load_params("z", path=tmp_path / "params.yaml")


def test_cli_help_lists_every_command(project_root):
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "lab", "--help"], capture_output=True, text=True, cwd=project_root)
    assert out.returncode == 0
    for cmd in ("calibrate", "convert", "detect", "serve", "run-notebook", "index", "deps"):
        assert cmd in out.stdout
    bad = subprocess.run([sys.executable, "-m", "lab", "nope"], capture_output=True, text=True, cwd=project_root)
    assert bad.returncode == 2 and "unknown command 'nope'" in bad.stderr
