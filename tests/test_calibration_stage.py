"""The calibration stage's steps that used to live in notebooks/01_calibration.ipynb."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lab import calibration, papers
from lab.camera import CameraModel
from lab.params import load_config


@pytest.fixture(scope="module")
def small_cfg(tmp_path_factory):
    out = tmp_path_factory.mktemp("calib")
    cfg = load_config(calibration.CalibrationConfig, None, section="calibration")
    return dataclasses.replace(cfg, images="synthetic", out_images=str(out / "images"), n_views=3)


def test_stage_photos_renders_writes_and_reads_back(small_cfg):
    truth = calibration.truth_camera(small_cfg.truth)
    views, photo_dir, photos = calibration.stage_photos(small_cfg, truth, progress=False)
    assert photo_dir == small_cfg.out_images and len(views) == len(photos) == 3
    assert [n for n, _ in photos] == ["view_00.png", "view_01.png", "view_02.png"]
    for (_, img), v in zip(photos, views):
        assert img.shape == v.image.shape[:2] and np.array_equal(img, v.image if v.image.ndim == 2 else img)
    # a second run replaces the folder as a whole
    calibration.write_views(views[:1], small_cfg.out_images)
    assert [n for n, _ in calibration.read_images(small_cfg.out_images)] == ["view_00.png"]


def test_stage_photos_reads_a_folder_of_real_photos(small_cfg, tmp_path):
    truth = calibration.truth_camera(small_cfg.truth)
    views = calibration.render_views(truth, pattern=(9, 6), square_mm=25.0, n_views=2, seed=1,
                                     render=small_cfg.render, progress=False)
    calibration.write_views(views, tmp_path / "real")
    cfg = dataclasses.replace(small_cfg, images=str(tmp_path / "real"), out_images=str(tmp_path / "empty"))
    got_views, photo_dir, photos = calibration.stage_photos(cfg, truth, progress=False)
    assert got_views is None and photo_dir == str(tmp_path / "real") and len(photos) == 2
    assert (tmp_path / "empty").is_dir() and not list((tmp_path / "empty").iterdir())


def test_parameter_table_and_metrics():
    truth = calibration.truth_camera("p2_table1")
    rec = CameraModel(K=truth.K * np.array([[1.01, 1, 1], [1, 1, 1], [1, 1, 1]]), dist=truth.dist, image_size=truth.image_size)
    t = calibration.parameter_table(rec, papers.P2_TABLE1_CALIBRATION)
    assert list(t.index) == list(calibration.PARAMETER_NAMES) and list(t.columns) == ["P2 Table 1", "recovered"]
    t = calibration.parameter_table(rec, papers.P2_TABLE1_CALIBRATION, truth)
    assert list(t.columns) == ["P2 Table 1", "truth", "recovered", "abs error", "rel error %"]
    assert t.loc["fx", "rel error %"] == pytest.approx(1.0) and t.loc["fy", "abs error"] == 0
    result = calibration.CalibrationResult(camera=rec, rms_px=0.05, views=["a", "b"], per_view_rms_px=[0.04, 0.06],
                                           skipped=["c"], corners=[], reprojected=[], pattern=(9, 6), square_mm=25.0)
    m = calibration.stage_metrics(result, source="synthetic", seconds={"render": 1.0}, machine={"cpu": "x"},
                                  truth=truth, corner_errors={"mean_px": 0.1})
    assert list(m) == ["rms_px", "n_views", "n_skipped", "source", "seconds", "machine", "relative_error", "corner_detection"]
    assert m["n_views"] == 2 and m["n_skipped"] == 1 and m["relative_error"]["fx"] == pytest.approx(0.01)
    assert "relative_error" not in calibration.stage_metrics(result, source="dir", seconds={}, machine={})
