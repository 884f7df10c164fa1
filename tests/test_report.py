"""Stage reports a reader reads (code folded, parameters as a table, long tables folded)
and the headline index (paper vs lab), on tiny hand-built notebooks and metrics."""

from __future__ import annotations

import re

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from lab import pipeline

FOLDED = re.compile(r'<details class="lab-code"><summary>code</summary>.*?</details>', re.DOTALL)


def _stage_notebook(path):
    nb = new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    params = new_code_cell("params = None")
    params.metadata["tags"] = ["parameters"]
    long_table = ("rows = ''.join(f'<tr><td>{i}</td></tr>' for i in range(40))\n"
                  "from IPython.display import HTML, display\n"
                  "SECRET_CODE = 1\n"
                  "display(HTML('<table>' + rows + '</table>'))")
    nb.cells = [new_markdown_cell("# A stage\nThe headline."), params, new_code_cell(long_table),
                new_code_cell("print('short', params['seed'])")]
    nbformat.write(nb, str(path))
    return path


@pytest.fixture(scope="module")
def stage_report(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stage")
    html = pipeline.run_notebook(_stage_notebook(tmp / "stage.ipynb"), tmp / "stage.html",
                                 parameters={"seed": 7, "io": {"out": "a<b>.json"}}, progress=False)
    return html.read_text()


def test_report_folds_every_code_input_and_keeps_it(stage_report):
    outside = FOLDED.sub("", stage_report)
    assert "class=\"jp-CodeMirrorEditor" not in outside and "SECRET_CODE" not in outside
    # every code cell (the parameters, the injected parameters and the two stage cells) is kept folded
    folded = FOLDED.findall(stage_report)
    assert len(folded) == 4 and any("SECRET_CODE" in f for f in folded)
    assert stage_report.count('<details class="lab-code">') == 4 and "<details class=\"lab-code\" open" not in stage_report
    assert 'id="lab-code-toggle"' in stage_report and ">show code</button>" in stage_report
    # the outputs stay in view
    assert "short 7" in outside


def test_report_shows_the_parameters_as_a_table(stage_report):
    table = re.search(r'<table class="lab-params">.*?</table>', stage_report, re.DOTALL).group(0)
    assert "<tr><td>params.seed</td><td>7</td></tr>" in table
    assert "<tr><td>params.io.out</td><td>&#39;a&lt;b&gt;.json&#39;</td></tr>" in table or \
        "<tr><td>params.io.out</td><td>'a&lt;b&gt;.json'</td></tr>" in table


def test_report_folds_long_tables_and_stays_offline(stage_report):
    assert '<details class="lab-long-table"><summary>table of 40 rows (click to open)</summary><table>' in stage_report
    assert not re.findall(r"<script[^>]+src=", stage_report)
    assert not re.findall(r"""(?:src|href)=["']?(?:https?:)?//""", stage_report)


def test_collapse_long_tables_leaves_short_ones():
    short = "<p>x</p><table><tr><td>1</td></tr></table>"
    assert pipeline.collapse_long_tables(short, max_rows=1) == short
    long = "<table class='t'>" + "<TR><td>1</td></TR>" * 3 + "</table>"
    out = pipeline.collapse_long_tables(short + long, max_rows=2)
    assert out.startswith(short) and out.count("<details") == 1 and "table of 3 rows" in out


def test_parameter_rows_skips_what_is_not_a_literal():
    rows = pipeline.parameter_rows("import os\nparams = {'a': {'b': [1, 2]}, 'c': None}\nx = os.getcwd()\nbad(")
    assert rows == []
    rows = pipeline.parameter_rows("params = {'a': {'b': [1, 2]}, 'c': None, 'e': {}}\nx = f()")
    assert rows == [("params.a.b", "[1, 2]"), ("params.c", "None"), ("params.e", "{}")]
    assert pipeline.parameter_rows("s = 'x' * 1", width=5) == []
    assert pipeline.parameter_rows("s = '" + "y" * 20 + "'", width=5) == [("s", "'yyy\u2026")]
