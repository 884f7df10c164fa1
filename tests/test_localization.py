"""lab.localization: the plane hypothesis and RGB-D methods in simulation."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from lab import camera as C
from lab import localization as L
from lab.config import load_params
from lab.params import ConfigError, load_config


@pytest.fixture(scope="module")
def params():
    return load_config(L.LocalizationConfig, None, section="localization")


@pytest.fixture(scope="module")
def truth():
    return load_params("calibration")["truth"]


def _quiet(p, **errors):
    """params with every error source off, then ``errors`` switched on."""
    off = {f.name: False for f in dataclasses.fields(p.errors)}
    return dataclasses.replace(p, errors=L.ErrorSources(**(off | errors)))


def test_exact_inputs_give_exact_plane_hypothesis(params, truth):
    p = _quiet(params)
    cams = L.build_cameras(p, camera_truth=truth)
    df = L.simulate(p, cams, seed=1, n=20)
    plane = df[df.method.str.startswith("plane")]
    assert plane.error_mm.max() < 1e-6
    # RGB-D without noise: only the mask-median surface-to-centre approximation remains
    assert df[df.method == "rgbd_mask_median"].error_mm.max() < 2.0
    assert df[df.method == "rgbd_picking_point"].error_mm.max() < 0.5


def test_off_plane_error_matches_closed_form(params, truth):
    p = _quiet(params)
    cams = L.build_cameras(p, camera_truth=truth)
    df = L.simulate(p, cams, seed=3, n=25, off_plane_mm=20.0)
    g = df[df.method == "plane_box_centre"]
    cam_t = np.stack([L.camera_pose(p, a).t * 1000.0 for a in g.angle_deg])
    rays = g[["true_x", "true_y", "true_z"]].to_numpy() - cam_t
    expected = L.plane_error_closed_form(20.0, rays, [0.0, -1.0, 0.0])
    np.testing.assert_allclose(g.error_mm.to_numpy(), expected, rtol=1e-9)
    assert np.all(expected >= 20.0)


def test_closed_form_on_axis_hand_case():
    # along the normal the error is the deviation; at 60 deg to the normal, twice it
    np.testing.assert_allclose(L.plane_error_closed_form(10.0, [[0, 1, 0], [np.sqrt(3), 1, 0]], [0, -1, 0]), [10.0, 20.0])


def test_seed_makes_stage_deterministic(params, truth):
    p = dataclasses.replace(
        params, n_targets=8,
        sweep=L.SweepConfig(repeats=1, distance_mm=[400, 600], angle_deg=[0, 10], off_plane_mm=[0, 20]),
        errors=dataclasses.replace(params.errors, calibration=False, extrinsics=True))
    cams = L.build_cameras(p, camera_truth=truth)
    a = L.stage_metrics(L.run_stage(p, cams, progress=False), p)
    b = L.stage_metrics(L.run_stage(p, cams, progress=False), p)
    assert a == b
    d1 = L.simulate(p, cams, seed=5)
    pd.testing.assert_frame_equal(d1, L.simulate(p, cams, seed=5))
    assert not d1.error_mm.equals(L.simulate(p, cams, seed=6).error_mm)


def test_p2_mean_error_reproduced_on_plane(params, truth):
    """Berries on the plane, params' pixel noise, exact calibration: mean within 1 mm of P2's 4.23."""
    p = dataclasses.replace(params, errors=dataclasses.replace(params.errors, off_plane=False, calibration=False))
    cams = L.build_cameras(p, camera_truth=truth)
    tab = L.error_table(L.simulate(p, cams, seed=p.seed, n=400), tolerance_mm=p.tolerance_mm)
    assert abs(tab.loc["plane_box_centre", "mean_mm"] - L.P2_TABLE2["mean_mm"]) < 1.0


def test_calibration_error_uses_recovered_camera(params, truth, tmp_path):
    p = _quiet(params, calibration=True)
    with pytest.raises(ValueError, match="camera_json"):
        L.build_cameras(p, camera_truth=truth)
    cam = C.CameraModel.from_params(truth)
    K = cam.K.copy()
    K[0, 0] *= 1.01
    path = C.save_camera(tmp_path / "camera.json", C.CameraModel(K, cam.dist, cam.image_size))
    cams = L.build_cameras(p, camera_truth=truth, camera_json=path)
    assert cams.plane_est.fx == pytest.approx(1.01 * truth["fx"])
    err = L.simulate(p, cams, seed=2, n=10)
    assert err[err.method == "plane_box_centre"].error_mm.max() > 0.1
    small = C.save_camera(tmp_path / "small.json", C.CameraModel(K, cam.dist, (640, 480)))
    with pytest.raises(ValueError, match="small.json"):
        L.build_cameras(p, camera_truth=truth, camera_json=small)


def test_depth_noise_model():
    assert C.stereo_depth_sd(1000.0, focal_px=800.0, baseline=50.0, subpixel=0.08) == pytest.approx(2.0)
    # one model in any unit: metres in, metres out
    assert C.stereo_depth_sd(1.0, focal_px=800.0, baseline=0.05, subpixel=0.08) == pytest.approx(0.002)


def test_config_rejects_unknown_and_missing_keys():
    section = load_params("localization")
    with pytest.raises(ConfigError, match="unknown key 'errors.lens'"):
        load_config(L.LocalizationConfig, {**section, "errors": {**section["errors"], "lens": True}}, section="localization")
    with pytest.raises(ConfigError, match="missing key 'tolerance_mm'"):
        load_config(L.LocalizationConfig, {k: v for k, v in section.items() if k != "tolerance_mm"}, section="localization")
    with pytest.raises(ConfigError, match="plane_camera must be"):
        load_config(L.LocalizationConfig, {**section, "plane_camera": "phone"}, section="localization")


def test_p2_figures_come_from_lab_papers():
    from lab import papers

    assert L.P2_TABLE2["mean_mm"] == papers.P2_TABLE2_LOCALIZATION_MM["mean"] == 4.23
    assert L.P2_TABLE4["n_success"] == 46 and L.P2_TABLE4["success_rate"] == pytest.approx(0.92)


def test_error_table_and_crossover():
    df = pd.DataFrame({"method": ["plane_box_centre"] * 4, "error_mm": [1.0, 2.0, 3.0, 10.0], "arm_error_mm": [1.0, 2.0, 3.0, 10.0]})
    row = L.error_table(df, tolerance_mm=5.0).loc["plane_box_centre"]
    assert (row.mean_mm, row.max_mm, row.min_mm, row.n_success, row.success_rate) == (4.0, 10.0, 1.0, 3, 0.75)
    assert row.std_mm == pytest.approx(np.std([1, 2, 3, 10], ddof=1))
    sw = pd.DataFrame({"value": [0, 10, 20] * 2, "method": ["a"] * 3 + ["b"] * 3, "mean_mm": [1, 5, 9, 3, 3, 3]})
    assert L.crossover(sw, worse="a", better="b") == pytest.approx(5.0)
    assert L.crossover(sw, worse="b", better="a") == 0.0


def test_sweep_shapes_and_plots(params, truth, tmp_path):
    p = dataclasses.replace(_quiet(params, pixel_noise=True), n_targets=5)
    cams = L.build_cameras(p, camera_truth=truth)
    sw = L.sweep(p, cams, "off_plane_mm", [0.0, 30.0], seed=0, repeats=1)
    assert len(sw) == 2 * len(L.METHODS)
    wide = L.sweep_wide(sw)
    assert list(wide.columns) == ["off_plane_mm", *L.METHODS]
    a = wide.set_index("off_plane_mm")["plane_box_centre"]
    assert a[30.0] > a[0.0] + 20.0
    with pytest.raises(ValueError, match="cannot sweep"):
        L.sweep(p, cams, "radius_mm", [1.0], seed=0, repeats=1)
    paths = L.write_plots({"sweeps": {"off_plane_mm": sw}}, tmp_path / "plots")
    assert pd.read_csv(paths[0]).shape == (2, 5)


def test_choices_are_checked_when_the_section_loads():
    section = load_params("localization")
    with pytest.raises(ConfigError, match="localization'.*angle_axis must be"):
        load_config(L.LocalizationConfig, {**section, "angle_axis": "y"}, section="localization")
