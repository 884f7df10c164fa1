"""Calibration: the renderer, recovery of known intrinsics, bad input, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

import dataclasses

from lab import calibration as C
from lab import papers
from lab.camera import CameraModel, load_camera
from lab.params import ConfigError, load_config

CFG = load_config(C.CalibrationConfig, None, section="calibration")
P2_TRUTH = papers.camera_params(CFG.truth)   # params names the camera, lab.papers holds its numbers
# a small camera keeps the tests fast; same distortion as P2's
SMALL = {**P2_TRUTH, "width": 640, "height": 480, "fx": 560.0, "fy": 558.0, "cx": 321.3, "cy": 238.6}
RENDER = dataclasses.replace(CFG.render, distance_m=[0.45, 0.8])


def test_truth_is_a_published_camera_named_in_params():
    assert CFG.truth == "p2_table1"
    cam = C.truth_camera(CFG.truth)
    assert cam.fx == papers.P2_TABLE1_CALIBRATION["fx"] and cam.dist[0] == papers.P2_TABLE1_CALIBRATION["k1"]
    with pytest.raises(ConfigError, match="truth must name a published camera"):
        load_config(C.CalibrationConfig, {**dataclasses.asdict(CFG), "truth": "p2_tabel1"}, section="calibration")


def test_config_errors_name_the_key():
    section = dataclasses.asdict(CFG)
    with pytest.raises(ConfigError, match="unknown key 'render.blur'"):
        load_config(C.CalibrationConfig, {**section, "render": {**section["render"], "blur": 1}}, section="calibration")
    del section["n_views"]
    with pytest.raises(ConfigError, match="missing key 'n_views'"):
        load_config(C.CalibrationConfig, section, section="calibration")


@pytest.fixture(scope="module")
def small_views():
    cam = CameraModel.from_params(SMALL)
    return cam, C.render_views(cam, pattern=(9, 6), square_mm=25.0, n_views=14, seed=7, render=RENDER, progress=False)


def test_board_points_spacing():
    pts = C.board_points((9, 6), 25.0)
    assert pts.shape == (54, 3)
    assert np.allclose(np.diff(pts[:9, 0]), 0.025)
    assert np.allclose(pts[9, :2], [0.0, 0.025])


def test_rendered_corners_detected_within_a_tenth_of_a_pixel(small_views):
    cam, views = small_views
    errors = []
    for v in views:
        found = C.detect_corners(v.image, (9, 6))
        assert found is not None
        errors.append(np.linalg.norm(C.match_corner_order(found, v.corners) - v.corners, axis=1))
    e = np.concatenate(errors)
    assert e.mean() < 0.1, e.mean()
    assert np.sqrt((e**2).mean()) < 0.1
    # no systematic offset (a half-pixel convention error would show here)
    bias = np.concatenate([C.match_corner_order(C.detect_corners(v.image, (9, 6)), v.corners) - v.corners for v in views]).mean(0)
    assert np.abs(bias).max() < 0.02
    # the stage's metric gives the same figures
    per_corner, summary = C.corner_detection_errors([(f"v{i}", v.image) for i, v in enumerate(views)], views,
                                                    pattern=(9, 6))
    assert np.allclose(np.sort(per_corner), np.sort(e))
    assert summary["mean_px"] == pytest.approx(e.mean()) and summary["p99_px"] >= summary["mean_px"]
    with pytest.raises(ValueError, match="2 photos for 1 rendered views"):
        C.corner_detection_errors([("a", views[0].image)] * 2, views[:1], pattern=(9, 6))


def test_renderer_is_deterministic():
    cam = CameraModel.from_params(SMALL)
    a = C.render_views(cam, pattern=(9, 6), square_mm=25.0, n_views=2, seed=3, render=RENDER, progress=False)
    b = C.render_views(cam, pattern=(9, 6), square_mm=25.0, n_views=2, seed=3, render=RENDER, progress=False)
    c = C.render_views(cam, pattern=(9, 6), square_mm=25.0, n_views=2, seed=4, render=RENDER, progress=False)
    assert all(np.array_equal(x.image, y.image) for x, y in zip(a, b))
    assert not np.array_equal(a[0].image, c[0].image)


def test_recovers_known_intrinsics(small_views):
    cam, views = small_views
    result = C.calibrate([(f"v{i}", v.image) for i, v in enumerate(views)], pattern=(9, 6), square_mm=25.0,
                         min_views=10, progress=False)
    assert result.rms_px < 0.1
    rel = C.relative_errors(result.camera, cam)
    assert rel["fx"] < 0.002 and rel["fy"] < 0.002
    assert rel["cx"] < 0.005 and rel["cy"] < 0.005
    assert abs(result.camera.dist[0] - SMALL["k1"]) < 0.01
    assert len(result.per_view_rms_px) == len(views)


def test_p2_camera_full_resolution():
    """P2's 1920x1080 camera: the stage's targets, RMS <= 0.1 px and focal within 0.2 %."""
    cam = CameraModel.from_params(P2_TRUTH)
    views = C.render_views(cam, pattern=tuple(CFG.pattern), square_mm=CFG.square_mm, n_views=12, seed=2022,
                           render=CFG.render, progress=False)
    result = C.calibrate([(f"v{i}", v.image) for i, v in enumerate(views)], pattern=tuple(CFG.pattern),
                         square_mm=CFG.square_mm, min_views=10, progress=False)
    rel = C.relative_errors(result.camera, cam)
    assert result.rms_px <= 0.1 and rel["fx"] <= 0.002 and rel["fy"] <= 0.002


def _write_views(folder, views, *, blank=()):
    folder.mkdir(parents=True, exist_ok=True)
    for i, v in enumerate(views):
        img = np.full_like(v.image, 128) if i in blank else v.image
        cv2.imwrite(str(folder / f"view_{i:02d}.png"), img)


def test_board_not_found_is_named_and_skipped(tmp_path, small_views):
    _cam, views = small_views
    _write_views(tmp_path / "photos", views, blank={3})
    with pytest.warns(UserWarning, match="view_03.png: no 9x6 chessboard found"):
        result = C.calibrate_folder(tmp_path / "photos", pattern=(9, 6), square_mm=25.0, min_views=10, progress=False)
    assert result.skipped == ["view_03.png"]
    assert "view_03.png" not in result.views and len(result.views) == len(views) - 1


def test_too_few_views_is_an_error_that_names_them(tmp_path, small_views):
    _cam, views = small_views
    _write_views(tmp_path / "photos", views[:11], blank={0, 5})
    with pytest.warns(UserWarning):
        with pytest.raises(C.CalibrationError, match=r"only 9 usable views \(need 10\).*view_00.png, view_05.png"):
            C.calibrate_folder(tmp_path / "photos", pattern=(9, 6), square_mm=25.0, min_views=10, progress=False)


def test_mixed_sizes_is_an_error_that_names_them(small_views):
    _cam, views = small_views
    images = [(f"v{i}.png", v.image) for i, v in enumerate(views[:10])]
    images.append(("odd.png", cv2.resize(views[0].image, (320, 240))))
    with pytest.raises(C.CalibrationError, match=r"different sizes.*320x240: odd.png"):
        C.calibrate(images, pattern=(9, 6), square_mm=25.0, min_views=10, progress=False)


def test_unreadable_image_is_named(tmp_path):
    (tmp_path / "broken.png").write_bytes(b"not a png")
    with pytest.raises(C.CalibrationError, match="broken.png: cannot be read"):
        C.read_images(tmp_path)


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "lab", "calibrate", *args], cwd=cwd, capture_output=True, text=True)


def test_cli_writes_camera_json(tmp_path, small_views):
    cam, views = small_views
    _write_views(tmp_path / "photos", views)
    out = tmp_path / "camera.json"
    proc = _cli("--images", "photos", "--pattern", "9x6", "--square-mm", "25", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "RMS reprojection error" in proc.stdout and "K =" in proc.stdout
    loaded = load_camera(out)
    assert abs(loaded.fx - cam.fx) / cam.fx < 0.002
    d = json.loads(out.read_text())
    assert len(d["per_view_rms_px"]) == len(views) and d["rms_px"] < 0.1


def test_cli_error_writes_nothing(tmp_path, small_views):
    _cam, views = small_views
    _write_views(tmp_path / "photos", views[:5])
    out = tmp_path / "camera.json"
    proc = _cli("--images", "photos", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 1
    assert "only 5 usable views" in proc.stderr
    assert not out.exists() and not list(tmp_path.glob(".camera.json*"))


def test_cli_rejects_bad_pattern(tmp_path):
    proc = _cli("--images", ".", "--pattern", "9by6", "--out", "x.json", cwd=tmp_path)
    assert proc.returncode == 2 and "pattern must look like 9x6" in proc.stderr
