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


# --- the headline index ------------------------------------------------------------------

from lab import io, papers, report  # noqa: E402

MACHINE = {"cpu": "Test CPU", "cores": 2, "python": "3.11", "platform": "Linux-6.1-aarch64-with-glibc2.36"}


def _metrics(tmp_path):
    m = tmp_path / "metrics"
    m.mkdir()
    table3 = {"segm": {"pluckable": {"AP50": 80.0}}, "keypoints": {"pluckable": {"AP50": 70.5}}}
    io.write_json(m / "03_detectron2_R50-FPN_dataset1.json",
                  {"table3": table3, "p2": {"all": {"pluckable_precision": 0.8, "pluckable_recall": None, "map50": 85.0}},
                   "machine": MACHINE})
    io.write_json(m / "03_detectron2_R50-FPN_dataset2.json",
                  {"p2": {"illumination": {"low": {"pluckable_precision": 0.75, "pluckable_recall": 0.5}}},
                   "machine": MACHINE})
    # left from an older run: the pipeline no longer trains it, so its zeros are never shown
    io.write_json(m / "03_detectron2_X101_dataset1.json",
                  {"table3": {"segm": {"pluckable": {"AP50": 0.0}}, "keypoints": {"pluckable": {"AP50": 0.0}}},
                   "machine": MACHINE})
    io.write_json(m / "04_weight_ablation.json", {
        "methods": {"rf_p1_pca": {"pcw@0.20": {"mean": 77.5}, "pcw@0.05": {"mean": 25.5}}},
        "inputs": {"rf_p1_pca": ["annotated_mask", "depth", "intrinsics"]},
        "end_to_end": {"rf_p1_pca": {"pcw@0.20": 78.9, "inputs": ["detector_mask", "depth", "intrinsics"]}},
        "machine": MACHINE})
    io.write_json(m / "01_calibration.json", {"rms_px": 0.0673, "source": "synthetic", "machine": MACHINE})
    io.write_json(m / "05_localization_error.json",
                  {"on_plane": {"plane_box_centre": {"mean_mm": 4.2, "arm_mean_mm": 5.0}}, "table2": {"lab_detector": {"mean_mm": 4.69}},
                   "machine": MACHINE})
    io.write_json(m / "06_sim_to_real.json", {"skipped": True, "reason": "no real pictures: sdi has none",
                                              "how_to_enable": "set convert.sdi_root"})
    (tmp_path / "01_calibration.html").write_text("<html></html>")
    (tmp_path / "03_detectron2_R50-FPN_dataset1.html").write_text("<html></html>")
    return tmp_path


def _rows(page):
    body = re.search(r'<table class="headline" id="headline">.*?</table>', page, re.DOTALL).group(0)
    return re.findall(r"<tr><td>(.*?)</tr>", body, re.DOTALL)


@pytest.fixture()
def index_page(tmp_path):
    models = ["R50-FPN_dataset1", "X101-FPN_dataset1", "R50-FPN_dataset2"]
    return report.build_index(_metrics(tmp_path), models=models, commit="abc123").read_text()


def test_index_opens_with_the_four_anchors_each_in_a_cell(index_page):
    assert index_page.index('id="headline"') < index_page.index("<section>")  # the table opens the page
    for anchor in ("81.99", "94.19", "0.184", "4.23"):
        assert f'<td class="num">{anchor}</td>' in index_page, anchor
    assert "<script" not in index_page and "<b>" not in index_page


def test_index_rows_set_the_lab_beside_the_paper(index_page):
    rows = _rows(index_page)
    r50 = next(r for r in rows if "Dataset-1, R50-FPN" in r and "segm AP50" in r)
    assert '<td class="num">93.32</td><td class="num">80.00</td><td class="num">-13.32</td>' in r50
    assert 'href="03_detectron2_R50-FPN_dataset1.html"' in r50 and "renders (synthetic Dataset-1)" in r50
    pcw = next(r for r in rows if "PCW@0.2 rf_p1_pca, end to end" in r)
    assert '<td class="num">81.99</td><td class="num">78.90</td><td class="num">-3.09</td>' in pcw
    assert "camera only" in pcw
    annotated = next(r for r in rows if "PCW@0.2 rf_p1_pca, annotated" in r)
    assert "77.50" in annotated and "annotated masks" in annotated
    cal = next(r for r in rows if "calibration RMS" in r)
    assert '<td class="num">0.184</td><td class="num">0.067</td><td class="num">-0.117</td>' in cal
    assert 'href="01_calibration.html"' in cal
    loc = next(r for r in rows if "box centre, berries on the plane" in r)
    assert '<td class="num">4.23</td><td class="num">4.20</td><td class="num">-0.03</td>' in loc


def test_index_scales_the_lab_to_the_paper_s_unit(index_page):
    rows = _rows(index_page)
    map50 = next(r for r in rows if "detector map50" in r)
    assert '<td class="num">0.93</td><td class="num">0.850</td><td class="num">-0.080</td>' in map50
    low = next(r for r in rows if "detector precision (%), low light - lab R50-FPN_dataset2" in r)
    assert '<td class="num">81.3</td><td class="num">75.0</td><td class="num">-6.3</td>' in low
    arm = next(r for r in rows if "P2 Table 4" in r)
    assert '<td class="num">4.87</td><td class="num">5.00</td><td class="num">+0.13</td>' in arm


def test_index_says_not_run_with_the_reason_never_a_number(index_page):
    rows = _rows(index_page)
    x101 = [r for r in rows if "lab X101_dataset1" in r]
    assert len(x101) == 2
    for r in x101:
        assert "not run: X101_dataset1 is not trained by the default profile" in r
        assert r.count('<td class="num">') == 1  # the published figure only
    # a model declared but whose stage has not run, a null metric, a skipped stage's figure
    fpn = next(r for r in rows if "lab X101-FPN_dataset1" in r and "segm" in r)
    assert "stage not run: no reports/metrics/03_detectron2_X101-FPN_dataset1.json" in fpn
    recall = next(r for r in rows if "detector recall" in r)
    assert "p2.all.pluckable_recall is null" in recall and recall.count('<td class="num">') == 1
    pcw05 = next(r for r in rows if "PCW@0.05 rf_p1_pca, end to end" in r)
    assert "end_to_end.rf_p1_pca.pcw@0.05 is missing" in pcw05


def test_index_names_machine_commit_date_and_what_was_skipped(index_page):
    run = index_page[index_page.index('id="run"'):]
    assert "Commit abc123" in run and "ISA aarch64" in run and "Test CPU (2 cores" in run
    assert "06_sim_to_real: no real pictures: sdi has none (to run it: set convert.sdi_root)" in run
    assert "X101_dataset1: P1&#39;s X101 on Dataset-1 is not trained by the default profile" in run
    assert re.search(r"index built \d{4}-\d\d-\d\d \d\d:\d\d UTC", run)
    # the stale model's metrics name no machine and no skipped work
    assert "03_detectron2_X101_dataset1" not in run.split("Skipped")[0]


def test_index_without_metrics_has_every_figure_not_run(tmp_path):
    page = report.build_index(tmp_path, commit="abc").read_text()
    rows = _rows(page)
    assert len(rows) == len(report.paper_vs_lab({}))
    assert all("not run" in r and r.count('<td class="num">') == 1 for r in rows)


def test_paper_vs_lab_takes_every_published_number_from_papers():
    rows = report.paper_vs_lab({})
    published = {r["published"] for r in rows}
    assert papers.P1_WEIGHT_PCW["rf_p1_pca"][0.20] in published
    assert papers.P2_TABLE1_CALIBRATION["mean_reprojection_error_px"] in published
    assert papers.P2_TABLE2_LOCALIZATION_MM["mean"] in published
    assert {r["AP50"] for r in papers.table3_rows("dataset1") if r["class"] == "pluckable"} <= published
    assert all(r["lab"] is None and r["why"] and r["href"] is None for r in rows)


# --- the dvc.yaml plots -------------------------------------------------------------------

def _declared_plot_files():
    import yaml

    from lab.config import project_root

    spec = yaml.safe_load((project_root() / "dvc.yaml").read_text())
    files = {}
    for entry in spec.get("plots") or []:
        for name, plot in (entry.items() if isinstance(entry, dict) else [(entry, {})]):
            y = plot.get("y") if isinstance(plot, dict) else None
            for path in (y if isinstance(y, dict) else {name: None}):
                files.setdefault(path, []).append(name)
    return files


def test_every_declared_plot_file_is_written_by_a_stage():
    dvc_repo = pytest.importorskip("dvc.repo")
    from lab.config import project_root

    repo = dvc_repo.Repo(str(project_root()))
    outs = {str(o.def_path).rstrip("/") for st in repo.index.stages for o in st.outs}
    files = _declared_plot_files()
    assert files
    orphans = sorted(p for p in files if not any(p == o or p.startswith(o + "/") for o in outs))
    assert not orphans, f"plot files no stage writes: {orphans}"


def test_every_trained_model_has_its_learning_curves_declared():
    from lab.config import load_params

    models = report.declared_models(load_params("detection"))
    files = _declared_plot_files()
    for model in models:
        plots = files.get(f"data/models/{model}/learning_curve.json", [])
        assert {"detection_learning_curve_bbox", "detection_learning_curve_segm"} <= set(plots), model


def test_plot_csvs_of_the_noise_sweep_and_the_data_efficiency_curve(tmp_path):
    sweep = {"mask_px": {"+1": {"pcw@0.20": {"mean": 70.0, "std": 1.0}, "mae_g": {"mean": 2.0}},
                         "-2": {"pcw@0.05": {"mean": 20.0}}},
             "revolution_rf": {"mask_px": {"+1": {"pcw@0.20": {"mean": 75.0}}}}}
    rows = report.weight_noise_sweep_rows(sweep, variable="mask_px")
    path = report.write_plot_csv(tmp_path / "sweep.csv", rows, x="mask_px")
    assert path.read_text() == ("mask_px,revolution_pcw05,revolution_pcw20,revolution_rf_pcw20\n"
                                "-2.0,20.0,,\n1.0,,70.0,75.0\n")
    curve = {"n_train_images": 40, "models": {"R50-FPN": {
        "renders_only": {"0": {"box_map50": 10.0}}, "scratch": {"10": {"box_map50": 20.0}, "all": {"box_map50": None}},
        "from_renders": {"10": {"box_map50": 30.0}, "all": {"box_map50": 50.0}}}}}
    rows = report.data_efficiency_rows(curve)
    text = report.write_plot_csv(tmp_path / "eff.csv", rows, x="n_real_pictures").read_text()
    assert text == ("n_real_pictures,R50-FPN_renders_only,R50-FPN_scratch,R50-FPN_from_renders\n"
                    "0,10.0,,\n10,,20.0,30.0\n40,,,50.0\n")
    assert report.write_plot_csv(tmp_path / "none.csv", [], x="n_real_pictures").read_text() == "n_real_pictures\n"


def test_index_command_reads_the_trained_models_from_params_yaml(tmp_path, monkeypatch, capsys):
    import argparse

    (tmp_path / "reports").mkdir()
    reports = _metrics(tmp_path / "reports")
    (tmp_path / "params.yaml").write_text("detection:\n  models:\n    R50-FPN_dataset1: {}\n  chain:\n"
                                          "    R50-FPN_dataset2: {}\n")
    monkeypatch.chdir(tmp_path)
    assert report.main(argparse.Namespace(reports="reports", out=None)) == 0
    rows = _rows((reports / "index.html").read_text())
    assert all("is not trained by the default profile" in r for r in rows if "lab X101" in r)
    assert "wrote reports/index.html" in capsys.readouterr().out
