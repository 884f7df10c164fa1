"""lab.localization: the plane hypothesis and RGB-D methods in simulation."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from lab import camera as C
from lab import localization as L
from lab import papers
from lab.config import load_params
from lab.params import ConfigError, load_config


@pytest.fixture(scope="module")
def params():
    """params.yaml's section, the stem offset resolved as the stage does (Dataset-1's median peduncle radius)."""
    p = load_config(L.LocalizationConfig, None, section="localization")
    return dataclasses.replace(p, stem_offset_mm=L.resolve_stem_offset(p)["stem_offset_mm"])


@pytest.fixture(scope="module")
def truth():
    return papers.camera_params(load_params("calibration")["truth"])


def _detector_metrics(**override) -> dict:
    """A detection metrics file as the detection stage writes it (issue 16's contract):
    rms box-centre error 10 px (pluckable), picking point 14 px, on a 500 px focal camera."""
    groups = {"all": (40, 12.0, 16.0), "pluckable": (20, 10.0, 14.0), "unpluckable": (20, 14.0, 18.0),
              "visible": (40, 12.0, 16.0), "occluded": (0, None, None)}
    picking = {}
    for g, (n, box, pick) in groups.items():
        picking[g] = {"n": n}
        for stat, f in (("rms", 1.0), ("mean", 0.9), ("median", 0.8)):
            picking[g][f"box_centre_err_px_{stat}"] = None if box is None else box * f
            picking[g][f"pick_err_px_{stat}"] = None if pick is None else pick * f
    data = {"backbone": "R50-FPN", "dataset": "dataset1", "picking": picking,
            "camera": {"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}}
    return {**data, **override}


@pytest.fixture(scope="module")
def detector_json(tmp_path_factory):
    path = tmp_path_factory.mktemp("det") / "03_detectron2_R50-FPN_dataset1.json"
    path.write_text(json.dumps(_detector_metrics()))
    return path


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
    cam_t = np.stack([L.simulated_camera_pose(p, a).t * 1000.0 for a in g.angle_deg])
    rays = g[["true_x", "true_y", "true_z"]].to_numpy() - cam_t
    expected = L.plane_error_closed_form(20.0, rays, [0.0, -1.0, 0.0])
    np.testing.assert_allclose(g.error_mm.to_numpy(), expected, rtol=1e-9)
    assert np.all(expected >= 20.0)


def test_closed_form_on_axis_hand_case():
    # along the normal the error is the deviation; at 60 deg to the normal, twice it
    np.testing.assert_allclose(L.plane_error_closed_form(10.0, [[0, 1, 0], [np.sqrt(3), 1, 0]], [0, -1, 0]), [10.0, 20.0])


def test_seed_makes_stage_deterministic(params, truth, detector_json):
    p = dataclasses.replace(
        params, n_targets=8, detector_metrics=str(detector_json),
        sweep=L.SweepConfig(repeats=1, distance_mm=[400, 600], angle_deg=[0, 10], off_plane_mm=[0, 20]),
        noise_sweep=L.NoiseSweepConfig(noise_px=[0.0, 15.0, 30.0], n_seeds=2),
        errors=dataclasses.replace(params.errors, calibration=False, extrinsics=True))
    cams = L.build_cameras(p, camera_truth=truth)
    det = L.read_detector_errors(detector_json, statistic="rms")
    a = L.stage_metrics(L.run_stage(p, cams, detector_errors=det, progress=False), p)
    b = L.stage_metrics(L.run_stage(p, cams, detector_errors=det, progress=False), p)
    assert a == b
    # what issue 16 asks the metrics to hold
    assert set(a["noise_sweep"]) == set(L.METHODS) and set(a["noise_sweep"]["plane_box_centre"]) == {"0", "15", "30"}
    assert {"mean_px", "std_px", "n_seeds"} <= set(a["implied_pixel_noise_px"])
    lab = a["lab_detector"]
    assert lab["source"] == str(detector_json) and lab["table2_row"]["n"] == 2 * 8
    # the detector's 10 px rms on a 500 px focal camera -> 10 * fx/500 px rms on P2's, sd per axis / sqrt 2
    f2 = np.sqrt(truth["fx"] * truth["fy"])
    assert lab["pixel_noise_px"] == pytest.approx(10.0 * f2 / 500.0 / np.sqrt(2.0))
    assert lab["picking_point_noise_px"] == pytest.approx(14.0 * f2 / 500.0 / np.sqrt(2.0))
    assert a["noise"]["source"]["pixel_noise_px"] == str(detector_json)
    assert list(a["table2"]) == ["p2", "implied_noise", "lab_detector"]
    # issue 24: what (c), (d) read, the stem offset's source, both inputs on the same targets
    rgbd = a["rgbd_inputs"]
    assert rgbd["used"] == "camera" and rgbd["stem_offset"]["stem_offset_mm"] == p.stem_offset_mm
    assert set(rgbd["comparison"]) == {f"{i}.{s}.{m}" for i in ("annotated", "camera") for s in ("on_plane", "off_plane")
                                       for m in L.RGBD_METHODS}
    assert rgbd["comparison"]["camera.on_plane.rgbd_picking_point"]["mean_mm"] == a["on_plane"]["rgbd_picking_point"]["mean_mm"]
    assert set(rgbd["mask_iou_share"]) == {"0.5", "0.7", "0.9"}
    p = L.with_noise(p, 5.0, 5.0)
    d1 = L.simulate(p, cams, seed=5)
    pd.testing.assert_frame_equal(d1, L.simulate(p, cams, seed=5))
    assert not d1.error_mm.equals(L.simulate(p, cams, seed=6).error_mm)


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
    p = dataclasses.replace(L.with_noise(_quiet(params), 5.0, 5.0), n_targets=5)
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
    # the noise sweep's curve becomes vs_noise_px.csv, one column per method
    ns = L.noise_sweep(p, cams, noise_px=[0.0, 10.0], n_seeds=2)
    paths = L.write_plots({"sweeps": {}, "noise_curve": L.noise_curve(ns)}, tmp_path / "plots")
    assert [x.name for x in paths] == ["vs_noise_px.csv"]
    assert list(pd.read_csv(paths[0]).columns) == ["noise_px", *L.METHODS]


def test_choices_are_checked_when_the_section_loads():
    section = load_params("localization")
    with pytest.raises(ConfigError, match="localization'.*angle_axis must be"):
        load_config(L.LocalizationConfig, {**section, "angle_axis": "y"}, section="localization")


# --------------------------------------------------------------------------- issue 16: measured inputs


def test_default_noise_is_measured_not_hand_set(params, truth):
    """params.yaml sets no pixel noise: it comes from the detection metrics; simulate refuses
    to run with the noise unresolved rather than silently use zero."""
    assert params.pixel_noise_px is None and params.picking_point_noise_px is None
    assert params.errors.pixel_noise
    p = _quiet(params, pixel_noise=True)  # the calibration error off: no camera.json (a pipeline product) needed
    cams = L.build_cameras(p, camera_truth=truth)
    with pytest.raises(ValueError, match="resolve them first"):
        L.simulate(p, cams, seed=0, n=2)


def test_inverse_solve_recovers_a_known_noise_from_a_synthetic_curve():
    x = np.arange(0.0, 31.0, 2.0)
    # the shape the stage's curves have: a noise-free floor, then linear in the noise
    curve = np.sqrt(0.25**2 + (0.46 * x) ** 2)
    for known in (3.3, 9.2, 17.75, 29.0):
        target = float(np.sqrt(0.25**2 + (0.46 * known) ** 2))
        assert L.solve_noise(x, curve, target=target) == pytest.approx(known, abs=0.02)
    assert L.solve_noise(x, 0.5 * x + 1.0, target=6.0) == pytest.approx(10.0)  # linear: exact
    assert L.solve_noise(x, curve, target=0.1) is None       # below the noise-free error
    assert L.solve_noise(x, curve, target=100.0) is None     # beyond the largest level
    with pytest.raises(ValueError, match="increasing"):
        L.solve_noise([0.0, 0.0, 1.0], [1.0, 2.0, 3.0], target=1.5)


def test_implied_noise_is_mean_and_std_over_seed_sets():
    x = np.arange(0.0, 31.0, 5.0)
    known = [8.0, 9.0, 11.0]
    rows = [{"seed_set": k, "noise_px": v, "method": "plane_box_centre", "mean_mm": 1.0 + 3.23 * v / n}
            for k, n in enumerate(known) for v in x]
    imp = L.implied_noise(pd.DataFrame(rows), method="plane_box_centre", target_mm=4.23)
    np.testing.assert_allclose(imp["per_seed"], known)
    assert imp["mean_px"] == pytest.approx(np.mean(known))
    assert imp["std_px"] == pytest.approx(np.std(known, ddof=1))
    assert imp["rms_px_mean"] == pytest.approx(np.mean(known) * np.sqrt(2.0))
    assert (imp["n_seeds"], imp["n_bracketed"]) == (3, 3)


def test_inverse_solve_recovers_the_noise_of_a_simulated_run(params, truth):
    """End to end: the mean error simulated at 7 px, solved back from the noise sweep of
    the same target sets, gives 7 px again."""
    p = dataclasses.replace(params, n_targets=15, errors=dataclasses.replace(params.errors, calibration=False))
    cams = L.build_cameras(p, camera_truth=truth)
    sw = L.noise_sweep(p, cams, noise_px=[0.0, 4.0, 8.0, 12.0], n_seeds=2)
    target = L.pooled_table(p, cams, pixel_noise_px=7.0, picking_point_noise_px=7.0, n_seeds=2).loc["plane_box_centre", "mean_mm"]
    per_set = L.pooled_table(p, cams, pixel_noise_px=7.0, picking_point_noise_px=7.0, n_seeds=1).loc["plane_box_centre", "mean_mm"]
    first = sw[(sw.seed_set == 0) & (sw.method == "plane_box_centre")]
    assert L.solve_noise(first.noise_px, first.mean_mm, target=per_set) == pytest.approx(7.0, abs=0.3)
    a = L.noise_curve(sw).query("method == 'plane_box_centre'")
    assert L.solve_noise(a.noise_px, a.mean_mm, target=target) == pytest.approx(7.0, abs=0.3)
    assert np.all(np.diff(a.mean_mm) > 0)  # more detection error, more localization error


def test_pixel_error_conversion_between_cameras_preserves_the_angle():
    f_d435i, f_p2 = 612.41, 1385.42
    for e in (1.0, 14.5, 30.0):
        e2 = L.convert_pixel_error(e, from_focal_px=f_d435i, to_focal_px=f_p2)
        assert L.pixel_error_to_angle(e2, focal_px=f_p2) == pytest.approx(L.pixel_error_to_angle(e, focal_px=f_d435i))
        assert L.convert_pixel_error(e2, from_focal_px=f_p2, to_focal_px=f_d435i) == pytest.approx(e)
    assert L.convert_pixel_error(14.5, from_focal_px=f_d435i, to_focal_px=f_p2) == pytest.approx(14.5 * 2.2622, rel=1e-4)
    # the same angle seen through both cameras' projection: a ray 10 px off-axis on one camera
    a = C.CameraModel.from_params({"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480})
    b = C.CameraModel.from_params({"fx": 1500.0, "fy": 1500.0, "cx": 960.0, "cy": 540.0, "width": 1920, "height": 1080})
    ray = C.pixel_to_ray(a, [[330.0, 240.0]])
    uv = C.project(b, ray)
    assert uv[0, 0] - b.cx == pytest.approx(L.convert_pixel_error(10.0, from_focal_px=500.0, to_focal_px=1500.0))
    assert L.focal_length_px({"fx": 400.0, "fy": 900.0}) == pytest.approx(600.0)


def test_per_axis_sd_inverts_the_rayleigh_statistics():
    rng = np.random.default_rng(0)
    r = np.linalg.norm(rng.normal(scale=3.0, size=(200_000, 2)), axis=1)
    measured = {"rms": np.sqrt(np.mean(r**2)), "mean": r.mean(), "median": np.median(r)}
    for stat, value in measured.items():
        assert L.per_axis_sd(value, statistic=stat) == pytest.approx(3.0, rel=0.01)
    with pytest.raises(ValueError, match="statistic"):
        L.per_axis_sd(1.0, statistic="p90")


def test_detector_errors_are_read_and_checked(detector_json, tmp_path):
    det = L.read_detector_errors(detector_json, statistic="rms")
    assert det["camera"]["fx"] == 500.0 and det["picking"]["occluded"] == {"n": 0, "box_centre": None, "picking_point": None}
    ang = L.detector_angles(det, to_focal_px=1000.0, statistic="rms")
    assert ang.loc["pluckable", "box_centre_mrad"] == pytest.approx(20.0)          # 10 px / 500 px
    assert ang.loc["pluckable", "box_centre_px_target"] == pytest.approx(20.0)     # the same angle at f = 1000
    assert ang.loc["unpluckable", "picking_point_sd_px_target"] == pytest.approx(36.0 / np.sqrt(2.0))
    assert L.detector_noise_px(det, group="pluckable", to_focal_px=1000.0, statistic="rms") == pytest.approx(
        {"pixel_noise_px": 20.0 / np.sqrt(2.0), "picking_point_noise_px": 28.0 / np.sqrt(2.0)})
    with pytest.raises(ValueError, match="occluded has n = 0"):
        L.detector_noise_px(det, group="occluded", to_focal_px=1000.0, statistic="rms")

    def bad(name, data):
        path = tmp_path / name
        path.write_text(json.dumps(data))
        return path

    today = _detector_metrics()
    del today["camera"]
    with pytest.raises(ValueError, match=r"no_camera.json: no 'camera' block"):
        L.read_detector_errors(bad("no_camera.json", today), statistic="rms")
    old = _detector_metrics()
    for g in old["picking"].values():
        del g["box_centre_err_px_rms"]
    with pytest.raises(ValueError, match=r"old.json: picking.all.box_centre_err_px_rms is missing"):
        L.read_detector_errors(bad("old.json", old), statistic="rms")
    null = _detector_metrics()
    null["picking"]["pluckable"]["pick_err_px_rms"] = None
    with pytest.raises(ValueError, match=r"null.json: picking.pluckable.pick_err_px_rms is null although n = 20"):
        L.read_detector_errors(bad("null.json", null), statistic="rms")
    with pytest.raises(ValueError, match="camera lacks"):
        L.read_detector_errors(bad("cam.json", _detector_metrics(camera={"fx": 500.0})), statistic="rms")
    with pytest.raises(ValueError, match="missing.json: detection metrics not found"):
        L.read_detector_errors(tmp_path / "missing.json", statistic="rms")


def test_override_replaces_the_measured_noise(params, detector_json):
    det = L.read_detector_errors(detector_json, statistic="rms")
    got = L.resolve_noise(params, det, focal_px=1000.0)
    assert got["used"] == got["measured"] == pytest.approx({"pixel_noise_px": 20.0 / np.sqrt(2), "picking_point_noise_px": 28.0 / np.sqrt(2)})
    assert set(got["source"].values()) == {str(detector_json)}
    what_if = L.resolve_noise(dataclasses.replace(params, pixel_noise_px=3.0), det, focal_px=1000.0)
    assert what_if["used"]["pixel_noise_px"] == 3.0 and what_if["source"]["pixel_noise_px"] == "params override"
    assert what_if["used"]["picking_point_noise_px"] == got["measured"]["picking_point_noise_px"]
    # a detector that matched no berry: an error, unless both noises are overridden
    empty = dataclasses.replace(params, detector_group="occluded")
    with pytest.raises(ValueError, match="occluded has n = 0"):
        L.resolve_noise(dataclasses.replace(empty, pixel_noise_px=3.0), det, focal_px=1000.0)
    both = L.resolve_noise(dataclasses.replace(empty, pixel_noise_px=3.0, picking_point_noise_px=4.0), det, focal_px=1000.0)
    assert both["used"] == both["measured"] == {"pixel_noise_px": 3.0, "picking_point_noise_px": 4.0}


def test_noise_keys_are_checked_when_the_section_loads():
    section = load_params("localization")
    with pytest.raises(ConfigError, match="detector_group must be"):
        load_config(L.LocalizationConfig, {**section, "detector_group": "ripe"}, section="localization")
    with pytest.raises(ConfigError, match="pixel_noise_px must be >= 0"):
        load_config(L.LocalizationConfig, {**section, "pixel_noise_px": -1.0}, section="localization")
    with pytest.raises(ConfigError, match="noise_px must be"):
        load_config(L.LocalizationConfig, {**section, "noise_sweep": {"noise_px": [10, 0], "n_seeds": 3}}, section="localization")


@pytest.mark.filterwarnings("ignore:_NoneStep.value will soon raise:DeprecationWarning")  # pygtrie, under DVC
def test_the_stage_reruns_when_the_detection_metrics_change():
    """The detector's metrics file is a declared dependency of the localization stage and an
    out of the detection stage that writes it, so DVC orders the two and reruns localization
    when the detector changes."""
    import yaml
    from dvc.repo import Repo

    from lab.config import project_root

    root = project_root()
    index = Repo(str(root), config={"core": {"no_scm": True}}).index   # reads dvc.yaml, needs no git
    stages = {s.addressing: s for s in index.stages}
    loc = stages["localization"]
    path = load_params("localization")["detector_metrics"]
    assert path in {d.def_path for d in loc.deps}
    writers = [name for name, s in stages.items() if path in {o.def_path for o in s.outs}]
    assert writers == ["detection@R50-FPN_dataset1"]  # one stage per detection.models entry (foreach)
    assert index.graph.has_edge(loc, stages[writers[0]])
    assert "localization.detector_metrics" in yaml.safe_load((root / "dvc.yaml").read_text())["stages"]["localization"]["params"]


# ----------------------------------------------------------------------------- the notebook's report helpers

def _all_off():
    return L.ErrorSources(pixel_noise=False, calibration=False, off_plane=False, depth_noise=False, extrinsics=False)


def test_camera_truth_and_intrinsics_table(params, truth):
    assert L.camera_truth(dataclasses.replace(params, camera_truth=None)) == truth
    assert L.camera_truth(dataclasses.replace(params, camera_truth=truth)) is truth
    from types import SimpleNamespace

    K1, K2 = np.array([[500.0, 0, 320], [0, 501, 240], [0, 0, 1]]), np.array([[510.0, 0, 321], [0, 511, 239], [0, 0, 1]])
    t = L.intrinsics_table(SimpleNamespace(plane_truth=SimpleNamespace(K=K1), plane_est=SimpleNamespace(K=K2)))
    assert t["truth (rendering)"].tolist() == [500.0, 501.0, 320.0, 240.0]
    assert t["used by the plane hypothesis"].to_dict() == {"fx": 510.0, "fy": 511.0, "cx": 321.0, "cy": 239.0}


def test_depth_sd_and_settings_table():
    from types import SimpleNamespace

    cams = SimpleNamespace(rgbd=SimpleNamespace(fx=400.0))
    p = SimpleNamespace(distance_mm=[500, 1000.0], errors=_all_off(),
                        depth=SimpleNamespace(focal_px=None, baseline_mm=50.0, subpixel=0.1))
    # sigma_z = z^2 s / (f B): 500^2 * 0.1 / (400 * 50) = 1.25 mm; 1000 mm: 5 mm
    assert L.depth_sd_at(p, cams) == {"depth_sd_at_500_mm": 1.25, "depth_sd_at_1000_mm": 5.0}
    p.depth.focal_px = 500.0  # the configured depth focal wins over the RGB-D camera's
    assert L.depth_sd_at(p, cams)["depth_sd_at_500_mm"] == 1.0
    results = {"noise": {"used": {"pixel_noise_px": 9.0}, "source": {"pixel_noise_px": "override"}}}
    t = L.settings_table(p, cams, results)
    assert list(t.columns) == ["setting"]
    assert t["setting"].to_dict() == {"pixel_noise": False, "calibration": False, "off_plane": False,
                                      "depth_noise": False, "extrinsics": False, "pixel_noise_px": 9.0,
                                      "pixel_noise_px from": "override", "depth_sd_at_500_mm": 1.0,
                                      "depth_sd_at_1000_mm": 4.0}


def test_implied_crossover_and_off_plane_tables():
    imp = {"target_mm": 8.5, "mean_px": 4.0, "std_px": 0.5, "rms_px_mean": 3.0, "n_bracketed": 2, "n_seeds": 2,
           "per_seed": [1, 2]}
    t = L.implied_table(imp)
    assert t.columns.tolist() == ["P2's 8.5 mm is consistent with this box-centre error (sd per axis, px of P2's camera)"]
    assert t.iloc[:, 0].to_dict() == {k: imp[k] for k in ("target_mm", "mean_px", "std_px", "rms_px_mean",
                                                          "n_bracketed", "n_seeds")}
    c = L.crossover_table({"crossover_off_plane_mm": {"a_beats_b": 12.5, "c_beats_d": None}})
    assert c.index.tolist() == ["a_beats_b", "c_beats_d"] and c.iloc[0, 0] == 12.5 and pd.isna(c.iloc[1, 0])
    means = {"plane_box_centre": (1.0, 20.0), "plane_picking_point": (2.0, 22.0),
             "rgbd_mask_median": (5.0, 6.0), "rgbd_picking_point": (4.0, 7.5)}
    sw = pd.DataFrame([{"variable": "off_plane_mm", "value": v, "method": m, "mean_mm": ms[i]}
                       for m, ms in means.items() for i, v in enumerate([0.0, 30.0])])
    off = L.off_plane_differences(sw)
    assert off.index.tolist() == [0.0, 30.0]
    assert off["plane (a) - rgbd (c), mm"].tolist() == [-4.0, 14.0]
    assert off["plane (b) - rgbd (d), mm"].tolist() == [-2.0, 14.5]


def test_check_stage(tmp_path):
    from types import SimpleNamespace

    def table(mean=1.0):
        return pd.DataFrame({"mean_mm": mean, "std_mm": 0.5, "max_mm": 2.0, "min_mm": 0.0, "n": 3}, index=list(L.METHODS))

    curve = pd.DataFrame({"method": ["plane_box_centre"] * 2, "noise_px": [0.0, 10.0], "mean_mm": [1.0, 3.0]})
    results = {"table": table(), "table_off_plane": table(), "noise_curve": curve, "implied": {"mean_px": 5.0}}
    paths = []
    for var, n in (("distance_mm", 2), ("angle_deg", 3), ("off_plane_mm", 1)):
        paths.append(tmp_path / f"vs_{var}.csv")
        pd.DataFrame({var: range(n)}).to_csv(paths[-1], index=False)
    metrics = tmp_path / "m.json"
    saved = {"on_plane": {"plane_box_centre": {"mean_mm": 1.0}}, "noise_sweep": {m: {} for m in L.METHODS},
             "lab_detector": {"source": "det.json", "table2_row": {"mean_mm": 1.0}}}
    metrics.write_text(json.dumps(saved))
    p = SimpleNamespace(n_targets=3, errors=L.ErrorSources(pixel_noise=True, calibration=False, off_plane=False,
                                                           depth_noise=False, extrinsics=False),
                        sweep=SimpleNamespace(distance_mm=[1, 2], angle_deg=[1, 2, 3], off_plane_mm=[0]),
                        noise_sweep=SimpleNamespace(noise_px=[0.0, 10.0]), metrics=str(metrics),
                        detector_metrics="det.json")
    L.check_stage(results, p, paths)  # passes

    def fails(match, results=results, p=p, paths=paths):
        with pytest.raises(AssertionError, match=match):
            L.check_stage(results, p, paths)

    fails("not the methods", results={**results, "table": table().iloc[::-1]})
    fails("non-finite", results={**results, "table_off_plane": table(mean=np.nan)})
    fails("other than 4 targets", p=SimpleNamespace(**{**vars(p), "n_targets": 4}))
    fails("min <= mean <= max", results={**results, "table_off_plane": table(mean=3.0)})
    fails("exact inputs", p=SimpleNamespace(**{**vars(p), "errors": _all_off()}))
    fails("sweep.angle_deg", p=SimpleNamespace(**{**vars(p), "sweep": SimpleNamespace(distance_mm=[1, 2], angle_deg=[1],
                                                                                       off_plane_mm=[0])}))
    fails("on_plane mean", results={**results, "table": table(mean=1.5), "table_off_plane": table(mean=1.5)})
    fails("lab_detector source", p=SimpleNamespace(**{**vars(p), "detector_metrics": "other.json"}))
    fails("more detection error", results={**results, "noise_curve": curve.assign(mean_mm=[3.0, 1.0])})
    fails("outside the swept", results={**results, "implied": {"mean_px": 12.0}})
    L.check_stage({**results, "implied": {"mean_px": None}}, p, paths)  # no implied noise: nothing to check
    metrics.write_text(json.dumps({**saved, "lab_detector": {"source": "det.json", "table2_row": {"mean_mm": float("nan")}}}))
    fails("Table 2 mean is not finite")
    rgbd = {"comparison": {"annotated.on_plane.rgbd_picking_point": {"mean_mm": 43.8},
                           "camera.on_plane.rgbd_picking_point": {"mean_mm": 23.9}},
            "stem_offset": {"stem_offset_mm": 1.3, "source": "synth.berry.peduncle_radius_mm"}}
    metrics.write_text(json.dumps({**saved, "rgbd_inputs": rgbd}))
    L.check_stage(results, p, paths)  # passes
    metrics.write_text(json.dumps({**saved, "rgbd_inputs": {**rgbd, "comparison": {
        "camera.on_plane.rgbd_picking_point": {"mean_mm": 23.9}}}}))
    fails("lacks the annotated or camera run")
    metrics.write_text(json.dumps({**saved, "rgbd_inputs": {**rgbd, "stem_offset": {"stem_offset_mm": 1.3}}}))
    fails("names no source")


def test_off_plane_and_extrinsic_noise_are_typed(params):
    assert (params.off_plane_mm.dist, params.extrinsic_noise.translation_mm) == ("normal", 1.0)
    section = load_params("localization")
    with pytest.raises(ConfigError, match="unknown key 'extrinsic_noise.rotation'"):
        load_config(L.LocalizationConfig, {**section, "extrinsic_noise": {"translation_mm": 1.0, "rotation": 0.2}},
                    section="localization")
    with pytest.raises(ConfigError, match="rgbd_camera.k_1"):
        load_config(L.LocalizationConfig, {**section, "rgbd_camera": {**section["rgbd_camera"], "k_1": 0.05}},
                    section="localization")


# ----------------------------------------------------------------------------- issue 24: (c), (d) without truth

def _disc(n=80, c=(40.0, 40.0), r=15.0):
    vv, uu = np.mgrid[0:n, 0:n]
    return (uu - c[0]) ** 2 + (vv - c[1]) ** 2 <= r**2


def test_detector_mask_moves_with_the_box_and_keeps_the_shape():
    sil = _disc()
    same = L.detector_mask(sil, (0.0, 0.0), resolution=28)
    iou = (same & sil).sum() / (same | sil).sum()
    assert iou > 0.97                               # the 28 x 28 head on a 31 px berry: (nearly) the silhouette
    moved = L.detector_mask(sil, (4.0, -3.0), resolution=28)
    (v0, u0), (v1, u1) = np.argwhere(same).mean(axis=0), np.argwhere(moved).mean(axis=0)
    assert (u1 - u0, v1 - v0) == (pytest.approx(4.0, abs=0.05), pytest.approx(-3.0, abs=0.05))
    assert abs(int(moved.sum()) - int(same.sum())) <= 2
    coarse = L.detector_mask(sil, (0.0, 0.0), resolution=4)   # a coarser head loses more of the outline
    assert (coarse & sil).sum() / (coarse | sil).sum() < iou
    assert not L.detector_mask(np.zeros((5, 5), bool), (1.0, 1.0), resolution=28).any()


def test_annotated_picking_depth_and_the_shared_rule():
    # the annotated (old) (d): the nearest reading plus its own (true) offset
    assert L.nearest_picking_depth([580.0, 502.0], stem_offset_mm=[0.0, 1.5]) == (503.5, 1)
    z, k = L.nearest_picking_depth([np.nan, np.nan], stem_offset_mm=[1.3, 1.3])
    assert np.isnan(z) and k == -1
    # the camera-only (d) runs lab.picking's rule with detection.picking's values, read from params.yaml
    pk = load_params("detection")["picking"]
    assert L.picking_rule() == {"margin_ratio": pk["depth_margin_ratio"], "quantiles": tuple(pk["depth_quantiles"]),
                                "axis_offset_ratio": pk["depth_axis_offset_ratio"]}
    with pytest.raises(ValueError, match=r"detection.picking lacks \['depth_quantiles'\]"):
        L.picking_rule({"depth_margin_ratio": 0.5, "depth_axis_offset_ratio": 0.3})


def test_stem_offset_is_dataset1s_median_peduncle_radius(params):
    raw = load_config(L.LocalizationConfig, None, section="localization")
    assert raw.stem_offset_mm is None   # params.yaml sets none: it is measured
    got = L.resolve_stem_offset(raw)
    lo, hi = load_params("synth")["berry"]["peduncle_radius_mm"]
    assert got == {"stem_offset_mm": pytest.approx((lo + hi) / 2),
                   "source": "params.yaml synth.berry.peduncle_radius_mm (Dataset-1), median"}
    # not the localization scene's own (ray-cast) peduncle radius
    assert got["stem_offset_mm"] != raw.berry.stem_radius_mm
    assert L.resolve_stem_offset(raw, peduncle_radius_mm=[2.0, 3.0])["stem_offset_mm"] == 2.5
    assert L.resolve_stem_offset(dataclasses.replace(raw, stem_offset_mm=0.7)) == {"stem_offset_mm": 0.7,
                                                                                   "source": "params override"}
    with pytest.raises(ValueError, match="peduncle_radius_mm argument: .*0 < low <= high"):
        L.resolve_stem_offset(raw, peduncle_radius_mm=[1.6, 1.0])
    with pytest.raises(ValueError, match="stem_offset_mm is null: resolve it first"):
        L.simulate(dataclasses.replace(_quiet(raw), stem_offset_mm=None), L.build_cameras(_quiet(raw), camera_truth={
            **papers.camera_params(load_params("calibration")["truth"])}), seed=0, n=2)
    section = load_params("localization")
    with pytest.raises(ConfigError, match="rgbd_inputs must be one of"):
        load_config(L.LocalizationConfig, {**section, "rgbd_inputs": "truth"}, section="localization")
    with pytest.raises(ConfigError, match="stem_offset_mm must be >= 0"):
        load_config(L.LocalizationConfig, {**section, "stem_offset_mm": -1.0}, section="localization")


def _rgbd(df, method="rgbd_picking_point"):
    return df[df.method == method][["est_x", "est_y", "est_z"]].to_numpy()


def test_camera_rgbd_methods_read_no_truth_labels(params, truth, monkeypatch):
    """Poisoned truth: the renderer's surface labels (peduncle <-> backdrop swapped, the berry kept
    so the detector's mask model still sees the silhouette) change the annotated (d), which adds
    the true stem radius where the label says peduncle, and leave the camera-only (c), (d) as they are."""
    from lab.localization import simulation as S

    p = dataclasses.replace(L.with_noise(_quiet(params, depth_noise=True), 4.0, 4.0), n_targets=12)
    cams = L.build_cameras(p, camera_truth=truth)
    ann = dataclasses.replace(p, rgbd_inputs="annotated")
    clean = {m: L.simulate(q, cams, seed=7) for m, q in (("camera", p), ("annotated", ann))}
    real = S._render_patch

    def poisoned(*a, **k):
        patch = real(*a, **k)
        s = patch.surface.copy()
        s[patch.surface == 1], s[patch.surface == 2] = 2, 1
        return S._Patch(patch.z_mm, s)

    monkeypatch.setattr(S, "_render_patch", poisoned)
    bad = {m: L.simulate(q, cams, seed=7) for m, q in (("camera", p), ("annotated", ann))}
    for meth in ("rgbd_mask_median", "rgbd_picking_point"):
        np.testing.assert_array_equal(_rgbd(bad["camera"], meth), _rgbd(clean["camera"], meth))
    assert not np.allclose(_rgbd(bad["annotated"]), _rgbd(clean["annotated"]), equal_nan=True)


def test_camera_rgbd_methods_ignore_the_true_stem_radius_and_mask(params, truth, monkeypatch):
    """A fatter true peduncle brings its front surface nearer: the annotated (d) adds the true radius
    back and does not move; the camera-only (d) adds the measured offset, so its depth follows the
    front surface. The camera-only (c) reads the detector's mask, not the ray-cast one."""
    from lab.localization import simulation as S

    p = dataclasses.replace(_quiet(params), n_targets=10)   # no noise: the window sits on the peduncle
    cams = L.build_cameras(p, camera_truth=truth)

    def with_stem(q, r):
        return dataclasses.replace(q, berry=dataclasses.replace(q.berry, stem_radius_mm=r))

    ann = dataclasses.replace(p, rgbd_inputs="annotated")
    a1, a3 = (_rgbd(L.simulate(with_stem(ann, r), cams, seed=3)) for r in (1.5, 3.0))
    c1, c3 = (_rgbd(L.simulate(with_stem(p, r), cams, seed=3)) for r in (1.5, 3.0))
    np.testing.assert_allclose(a1, a3, atol=0.05)
    shift = np.linalg.norm(c1 - c3, axis=1)
    assert shift.mean() > 0.5   # the front moved and nothing added the true radius back
    # (c) reads what detector_mask returns: only the silhouette's top half moves its depth, the annotated run stays
    base = {m: _rgbd(L.simulate(q, cams, seed=3), "rgbd_mask_median") for m, q in (("camera", p), ("annotated", ann))}

    def top_half(sil, shift_px, *, resolution):
        out = np.asarray(sil, bool).copy()
        rows = np.flatnonzero(out.any(axis=1))
        out[rows[len(rows) // 2]:] = False
        return out

    monkeypatch.setattr(S, "detector_mask", top_half)
    assert not np.allclose(_rgbd(L.simulate(p, cams, seed=3), "rgbd_mask_median"), base["camera"])
    np.testing.assert_array_equal(_rgbd(L.simulate(ann, cams, seed=3), "rgbd_mask_median"), base["annotated"])


def test_mask_quality_table_sets_simulated_masks_beside_the_detectors(tmp_path):
    targets = pd.DataFrame({"method": ["rgbd_mask_median"] * 4 + ["plane_box_centre"],
                            "mask_iou": [0.4, 0.6, 0.8, 0.95, 0.0]})
    assert L.mask_iou_shares(targets) == {"0.5": 0.75, "0.7": 0.5, "0.9": 0.25}
    path = tmp_path / "det.json"
    path.write_text(json.dumps({"table3": {"segm": {"pluckable": {"AP50": 80.0, "AP70": 60.0, "AP90": 4.0}}}}))
    segm = L.read_detector_segm(path)
    assert segm == {"pluckable": {0.5: 80.0, 0.7: 60.0, 0.9: 4.0}}
    t = L.mask_quality_table(targets, segm)
    assert t.index.tolist() == ["IoU >= 0.5", "IoU >= 0.7", "IoU >= 0.9"]
    assert t["simulated masks, % at least"].tolist() == [75.0, 50.0, 25.0]
    assert t["detector segm AP, pluckable"].tolist() == [80.0, 60.0, 4.0]
    path.write_text(json.dumps({"table3": {"segm": {"pluckable": {"AP50": 80.0}}}}))
    with pytest.raises(ValueError, match=r"det.json: table3.segm.pluckable lacks \['AP70', 'AP90'\]"):
        L.read_detector_segm(path)
    path.write_text(json.dumps({"picking": {}}))
    with pytest.raises(ValueError, match="det.json: no 'table3.segm' block"):
        L.read_detector_segm(path)


def test_camera_picking_point_no_longer_serves_the_backdrop(params, truth):
    """At the detector's picking-point error the window often misses the 3 px peduncle: the
    annotated (d) then serves the backdrop (tens of mm); the camera-only (d) (lab.picking's rule)
    rejects most of those windows and serves the berry's depth."""
    p = dataclasses.replace(L.with_noise(_quiet(params, depth_noise=True), 6.0, 25.0), n_targets=30)
    cams = L.build_cameras(p, camera_truth=truth)
    cam = L.simulate(p, cams, seed=11)
    ann = L.simulate(dataclasses.replace(p, rgbd_inputs="annotated"), cams, seed=11)
    d_cam, d_ann = (df[df.method == "rgbd_picking_point"] for df in (cam, ann))
    backdrop = (d_ann["info"] == "backdrop").to_numpy()
    rejected = (d_cam["info"] == "berry depth (window rejected)").to_numpy()
    assert backdrop.sum() >= 5 and rejected.sum() >= 0.5 * backdrop.sum()
    assert not rejected[~backdrop].any()        # a window on the peduncle or berry is kept
    e_cam, e_ann = d_cam.error_mm.to_numpy(), d_ann.error_mm.to_numpy()
    assert np.all(e_cam[rejected] < 0.5 * e_ann[rejected])   # the berry's depth instead of the backdrop's
    assert e_cam.mean() < e_ann.mean()


def test_rgbd_inputs_table_lines_up_both_inputs_on_the_same_targets():
    def table(c, d):
        return pd.DataFrame({"mean_mm": [1.0, 2.0, c, d], "median_mm": [1.0, 2.0, c, d], "max_mm": [2.0, 3.0, c, d],
                             "success_rate": [1.0, 1.0, 0.5, 0.25]}, index=list(L.METHODS))

    results = {"rgbd_inputs_tables": {"annotated": {"on_plane": table(4.2, 43.8), "off_plane": table(4.7, 44.6)},
                                      "camera": {"on_plane": table(4.3, 23.9), "off_plane": table(4.8, 30.9)}}}
    t = L.rgbd_inputs_table(results)
    assert t.index.names == ["scenario", "method", "inputs"] and list(t.columns) == list(L.RGBD_TABLE_STATS)
    assert len(t) == 2 * 2 * 2 and set(t.index.get_level_values("method")) == set(L.RGBD_METHODS)
    assert t.loc[("on_plane", "rgbd_picking_point", "annotated"), "mean_mm"] == 43.8
    assert t.loc[("off_plane", "rgbd_picking_point", "camera"), "mean_mm"] == 30.9
    assert t.loc[("on_plane", "rgbd_mask_median", "camera"), "success_rate"] == 0.5
