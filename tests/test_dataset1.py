"""Tests of lab.synth.dataset1: config, body volume, key-point projection, depth model, output layout, metrics."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest

from lab.synth import dataset1
from lab.camera import CameraModel, PinholeParams, project, rotation_matrix
from lab.config import load_params
from lab.params import ConfigError, load_config, to_dict
from lab.papers import P1_PCW_TOLERANCES
from lab.schema import KEYPOINT_NAMES, RIPENESS_TO_CLASS

#: params.yaml's synth section, typed
BASE = load_config(dataset1.SynthConfig, None, section="synth")
# a half-resolution D435 so that the renders stay fast
SMALL = replace(
    BASE,
    camera=PinholeParams(fx=306.205, fy=305.325, cx=157.125, cy=118.89, width=320, height=240),
    min_visible_px=15,
    berries_per_image=[3, 5],
)


# --- the config ----------------------------------------------------------------------------


def test_config_reads_every_key_of_params_yaml():
    section = load_params("synth")
    assert to_dict(BASE) == {k: section[k] for k in to_dict(BASE)}
    assert set(to_dict(BASE)) == set(section)
    assert BASE.berry.density_g_cm3.mean == section["berry"]["density_g_cm3"]["mean"]


def test_config_missing_key_is_named():
    section = dict(load_params("synth"))
    del section["clip_m"]
    with pytest.raises(ConfigError, match="missing key 'clip_m'"):
        load_config(dataset1.SynthConfig, section, section="synth")


def test_config_unknown_key_is_named():
    section = dict(load_params("synth"))
    section["depth_noise"] = {**section["depth_noise"], "sub_pixel": 0.1}
    with pytest.raises(ConfigError, match="sub_pixel"):
        load_config(dataset1.SynthConfig, section, section="synth")
    with pytest.raises(ConfigError, match="unknown key 'n_imgs'"):
        load_config(dataset1.SynthConfig, {**load_params("synth"), "n_imgs": 3}, section="synth")


def test_config_wrong_type_is_named():
    with pytest.raises(ConfigError, match="n_images"):
        load_config(dataset1.SynthConfig, {**load_params("synth"), "n_images": "many"}, section="synth")


def test_camera_model_and_depth_focal_length():
    cam = dataset1.camera_model(SMALL)
    assert cam.is_pinhole and cam.image_size == (320, 240) and cam.fx == 306.205
    assert dataset1.depth_focal_px(SMALL) == 306.205  # focal_px null: the colour fx
    assert dataset1.depth_focal_px(replace(SMALL, depth_noise=replace(SMALL.depth_noise, focal_px=400.0))) == 400.0


# --- the body and the weight truth --------------------------------------------------------


def test_round_profile_is_a_sphere():
    r = 0.02
    v_sphere = 4.0 / 3.0 * np.pi * r**3
    assert dataset1.berry_volume(2 * r, r, 0.5, 0.5) == pytest.approx(v_sphere, rel=1e-3)
    assert dataset1.berry_volume_analytic(2 * r, r, 0.5, 0.5) == pytest.approx(v_sphere, rel=1e-9)
    # the profile itself is a circle
    u = np.linspace(0, 1, 101)
    rr = dataset1.profile_radius(u, radius=r, a=0.5, b=0.5)
    np.testing.assert_allclose(rr, np.sqrt(r**2 - (u * 2 * r - r) ** 2), atol=1e-12)


@pytest.mark.parametrize("a,b", [(0.3, 1.0), (0.4, 0.7), (0.5, 0.5), (0.35, 0.9)])
def test_numeric_volume_matches_closed_form(a, b):
    L, R = 0.035, 0.016
    assert dataset1.berry_volume(L, R, a, b) == pytest.approx(dataset1.berry_volume_analytic(L, R, a, b), rel=2e-3)


def _berry(top=(0.0, 0.0, 0.4), axis=(0.0, 1.0, 0.0), **kw):
    args = dict(berry_id=0, top=np.array(top, float), axis=np.array(axis, float), length=0.036,
                radius=0.015, a=0.35, b=0.8, density=0.97, ripeness="ripe", picking_mm=10.0,
                peduncle_r=0.0012)
    args.update(kw)
    b = dataset1.Berry(**args)
    b.peduncle = [b.top.copy(), b.top - b.axis * 0.02, b.top - b.axis * 0.05]
    return b


def test_weight_is_rendered_body_volume_times_density():
    berry = _berry(axis=dataset1.berry.unit_rows(np.array([0.3, 1.0, 0.2])))
    # voxel count of the very implicit surface the renderer ray-marches
    c, rad = berry.bound
    g = np.linspace(-rad, rad, 90)
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    P = np.stack([X, Y, Z], axis=-1).reshape(-1, 3) + c
    inside = dataset1.render._berry_f(P, berry) < 0
    v_vox = inside.sum() * (g[1] - g[0]) ** 3
    assert v_vox == pytest.approx(berry.volume_m3, rel=0.02)
    assert berry.weight_g == pytest.approx(berry.volume_m3 * 1e6 * 0.97, rel=1e-12)


# --- projection and key-points -------------------------------------------------------------


def test_pinhole_projection_is_k_x_over_z():
    cam = dataset1.camera_model(BASE)
    pts = np.array([[0.01, -0.02, 0.3], [-0.05, 0.04, 0.55], [0.0, 0.0, 0.4]])
    uv = (cam.K @ pts.T).T
    assert np.array_equal(project(cam, pts), uv[:, :2] / uv[:, 2:3])  # bit for bit: Dataset-1 depends on it


def test_pitch_matrix_is_the_camera_models_rotation():
    for deg in (0.0, 7.5, 25.0):
        np.testing.assert_allclose(dataset1.placement._world_to_cam(np.deg2rad(deg)), rotation_matrix("x", deg), atol=1e-12)


def test_ray_directions_are_the_backprojected_pixels():
    cam = dataset1.camera_model(SMALL)
    d = dataset1.render._ray_dirs(cam)
    assert d.shape == (320 * 240, 3) and not d.flags.writeable
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    i = 37 * 320 + 101  # row 37, column 101
    np.testing.assert_allclose(project(cam, d[i : i + 1] * 0.5), [[101.0, 37.0]], atol=1e-9)


def _single_berry_scene(berry):
    cfg = replace(SMALL, leaves=dataset1.LeavesConfig(front=[0, 0], back=[0, 0], background_m=[1.2, 1.2]))
    scene = dataset1.sample_scene(np.random.default_rng(0), cfg, first_id=0)
    scene.berries, scene.stems = [berry], []
    return scene, cfg


def _annotate(scene, render, depth, cfg):
    return dataset1.annotate_scene(scene, render, depth, min_visible_px=cfg.min_visible_px,
                                min_visible_fraction=cfg.min_visible_fraction)


def test_keypoints_land_on_the_rendered_body():
    berry = _berry(top=(0.0, -0.02, 0.35), axis=(0.0, 1.0, 0.0))
    scene, p = _single_berry_scene(berry)
    render = dataset1.render_scene(scene, shading=BASE.shading)
    depth = np.round(render["z"] * 1000).astype(np.uint16)
    (ann,) = _annotate(scene, render, depth, p)
    kp = np.array(ann["annotation"]["keypoints"]).reshape(5, 3)
    k3 = np.stack([ann["keypoints_3d"][n] for n in KEYPOINT_NAMES])
    np.testing.assert_allclose(kp[:, :2], project(scene.camera, k3), atol=1e-9)
    assert (kp[:, 2] == 2).all()  # nothing occludes a lone berry hanging straight down
    mask = ann["mask"]
    ys, xs = np.nonzero(mask)
    # bottom = tip: the lowest mask row; top = calyx contact: the highest flesh row
    assert abs(kp[2, 1] - ys.max()) <= 1.5
    assert abs(kp[1, 1] - ys.min()) <= 1.5
    # grasp points: the silhouette at the widest ring, left = smaller x
    row = int(round(kp[3, 1]))
    xr = np.nonzero(mask[row])[0]
    assert kp[3, 0] < kp[4, 0]
    assert abs(kp[3, 0] - xr.min()) <= 1.5 and abs(kp[4, 0] - xr.max()) <= 1.5
    # the picking point is on the peduncle, above the calyx
    assert kp[0, 1] < kp[1, 1]
    assert render["ids"][int(round(kp[0, 1])), int(round(kp[0, 0]))] == 12  # berry 0, part 2 = peduncle
    # depth at the widest ring's centre pixel = the front surface of the body
    cx, cy = project(scene.camera, berry.top + berry.axis * dataset1.berry.u_star(berry.a, berry.b) * berry.length)[0]
    z = render["z"][int(round(cy)), int(round(cx))]
    assert z == pytest.approx(0.35 - berry.radius, abs=0.0015)
    # the box encloses every key-point with v > 0
    x0, y0, x1, y1 = ann["annotation"]["bbox"]
    assert (kp[:, 0] >= x0).all() and (kp[:, 0] <= x1).all() and (kp[:, 1] >= y0).all() and (kp[:, 1] <= y1).all()


def test_occluded_keypoint_gets_visibility_1():
    berry = _berry(top=(0.0, -0.02, 0.35), axis=(0.0, 1.0, 0.0))
    scene, p = _single_berry_scene(berry)
    # a leaf in front of the lower half of the berry
    leaf = dataset1.Leaf(centre=np.array([0.0, 0.02, 0.30]), normal=np.array([0.0, 0.0, -1.0]),
                      e1=np.array([1.0, 0.0, 0.0]), half_length=0.05, half_width=0.03, serration=10,
                      colour=np.array([0.2, 0.4, 0.1]))
    scene.leaves = [leaf]
    render = dataset1.render_scene(scene, shading=BASE.shading)
    (ann,) = _annotate(scene, render, np.zeros(render["z"].shape, np.uint16), p)
    v = ann["annotation"]["keypoints"][2::3]
    assert v[2] == 1  # the tip is behind the leaf
    assert v[0] == 2 and v[1] == 2


# --- depth model ---------------------------------------------------------------------------


@pytest.mark.parametrize("z", [0.3, 0.6, 1.0])
def test_depth_noise_std_matches_model(z):
    rng = np.random.default_rng(1)
    zz = np.full((400, 500), z)
    noisy = dataset1.depth_noise(zz, rng=rng, subpixel=0.08, focal_px=612.41, baseline_m=0.05, unit_mm=None)
    expected = z**2 * 0.08 / (612.41 * 0.05)
    assert noisy.std() == pytest.approx(expected, rel=0.1)
    assert noisy.mean() == pytest.approx(z, abs=expected * 0.05)


def test_depth_quantised_to_1mm_in_few_layers():
    rng = np.random.default_rng(2)
    kw = dict(subpixel=0.08, focal_px=612.41, baseline_m=0.05, unit_mm=1.0)
    q = dataset1.depth_noise(np.full((300, 300), 2.0), rng=rng, **kw)
    mm = q * 1000
    np.testing.assert_allclose(mm, np.round(mm), atol=1e-6)
    assert q.std() == pytest.approx(np.sqrt((4 * 0.08 / (612.41 * 0.05)) ** 2 + (1e-3) ** 2 / 12), rel=0.1)
    # a near berry comes out in few discrete layers (P1)
    near = dataset1.depth_noise(np.full((50, 50), 0.3004), rng=rng, **kw)
    assert len(np.unique(np.round(near * 1000))) <= 3
    # invalid stays 0
    z = np.full((4, 4), np.inf)
    assert (dataset1.depth_noise(z, rng=rng, **kw) == 0).all()


def test_stereo_shadow_left_of_foreground():
    rng = np.random.default_rng(3)
    z = np.full((40, 200), 1.0)
    z[:, 100:140] = 0.4
    noise = replace(BASE.depth_noise, baseline_m=0.05, stereo_shadow=True, edge_hole_p=0.0, dropout_p=0.0)
    holes = dataset1.depth_holes(z, rng=rng, noise=noise, focal_px=600.0, specular=None)
    width = 600.0 * 0.05 * (1 / 0.4 - 1 / 1.0)  # 45 px
    row = holes[20]
    shadow = np.nonzero(row[:100])[0]
    assert abs(len(shadow) - width) <= 1.5
    assert shadow.max() == 99  # directly left of the foreground edge
    assert not row[100:].any()  # foreground and right side keep their depth
    no_shadow = dataset1.depth_holes(z, rng=rng, noise=replace(noise, stereo_shadow=False), focal_px=600.0, specular=None)
    assert not no_shadow.any()


# --- the data set --------------------------------------------------------------------------


def test_oracle_pcw_matches_density_distribution():
    dens = BASE.berry.density_g_cm3
    rng = np.random.default_rng(4)
    rho = np.array([dataset1.placement._truncated_normal(rng, dens) for _ in range(20000)])
    th = [0.05, 0.1, 0.3]
    emp = dataset1.oracle_pcw(np.ones_like(rho) * 10, rho, mean_density=dens.mean, thresholds=th)
    exp = dataset1.oracle_pcw_expected(dens, th)
    for t in th:
        assert emp[t] == pytest.approx(exp[t], abs=0.015)
    assert exp[0.3] == pytest.approx(1.0)
    assert 0.6 < exp[0.05] < 0.9


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("d1") / "dataset1"
    summary = dataset1.generate_dataset1(replace(SMALL, n_images=3, seed=7, out_dir=str(out)), progress=False)
    return out, summary


def test_generated_layout_and_types(tiny):
    import open3d as o3d

    out, summary = tiny
    index = json.loads((out / "index.json").read_text())
    assert index["stems"] == ["00000", "00001", "00002"]
    expected = {f"{s}{suf}" for s in index["stems"] for suf in dataset1.SAMPLE_SUFFIXES} | {"index.json"}
    assert {p.name for p in out.iterdir()} == expected
    assert summary["n_berries"] > 0
    for stem in index["stems"]:
        rgb = cv2.imread(str(out / f"{stem}_rgb.png"))
        assert rgb.shape == (240, 320, 3) and rgb.dtype == np.uint8
        depth = np.load(out / f"{stem}_rdepth.npy")
        assert depth.shape == (240, 320) and depth.dtype == np.uint16
        assert (depth == 0).any() and (depth > 0).mean() > 0.5
        assert cv2.imread(str(out / f"{stem}_odepth.png")).shape == (240, 320, 3)
        bg = cv2.imread(str(out / f"{stem}_bgremoved.png"))
        far = (depth == 0) | (depth > 700)
        assert (bg[far] == 0).all()
        pc = o3d.io.read_point_cloud(str(out / f"{stem}_pc.ply"))
        pts = np.asarray(pc.points)
        assert len(pts) > 0 and (pts[:, 2] <= 0.7 + 1e-9).all()
        label = np.load(out / f"{stem}_label.npy")
        dd = json.loads((out / f"{stem}.json").read_text())
        truth = json.loads((out / f"{stem}_truth.json").read_text())
        assert set(dd) == {"file_name", "image_id", "height", "width", "annotations"}
        assert dd["file_name"] == f"{stem}_rgb.png" and (dd["height"], dd["width"]) == (240, 320)
        assert label.dtype == np.float64 and label.shape == (len(dd["annotations"]), 7)
        assert [a["berry_id"] for a in dd["annotations"]] == label[:, 0].astype(int).tolist()
        assert [b["berry_id"] for b in truth["berries"]] == label[:, 0].astype(int).tolist()
        assert truth["camera"]["fx"] == SMALL.camera.fx
        assert np.asarray(truth["camera_pose"]["R_world_to_cam"]).shape == (3, 3)
        for a, row, t in zip(dd["annotations"], label, truth["berries"]):
            assert set(a) == {"bbox", "bbox_mode", "segmentation", "category_id", "keypoints", "berry_id"}
            assert a["bbox_mode"] == 0 and len(a["keypoints"]) == 15
            assert all(len(poly) >= 6 and len(poly) % 2 == 0 for poly in a["segmentation"])
            assert a["category_id"] == RIPENESS_TO_CLASS[t["ripeness"]] == row[2]
            assert row[1] == pytest.approx(t["weight_g"]) == pytest.approx(t["volume_cm3"] * t["density_g_cm3"])
            x0, y0, x1, y1 = a["bbox"]
            kp = np.array(a["keypoints"]).reshape(5, 3)
            vis = kp[kp[:, 2] > 0]
            assert ((vis[:, 0] >= x0) & (vis[:, 0] <= x1) & (vis[:, 1] >= y0) & (vis[:, 1] <= y1)).all()
            assert ((kp[:, 2] == 0) == ~((kp[:, 0] > -0.5) & (kp[:, 0] < 319.5) & (kp[:, 1] > -0.5) & (kp[:, 1] < 239.5))).all()
            k3 = np.array([t["keypoints_3d_m"][n] for n in KEYPOINT_NAMES])
            K = np.array([[truth["camera"]["fx"], 0, truth["camera"]["cx"]], [0, truth["camera"]["fy"], truth["camera"]["cy"]], [0, 0, 1]])
            np.testing.assert_allclose(kp[:, :2], project(CameraModel(K, np.zeros(5), (320, 240)), k3), atol=1e-6)
            assert 0.2 < t["depth_m"] < 0.65 and row[3] >= 15
            assert x0 <= row[5] <= x1 and y0 <= row[6] <= y1


def test_reproducible_bit_for_bit(tiny, tmp_path):
    out, _ = tiny
    again = tmp_path / "again"
    dataset1.generate_dataset1(replace(SMALL, n_images=3, seed=7, out_dir=str(again)), progress=False)
    for f in sorted(out.iterdir()):
        assert (again / f.name).read_bytes() == f.read_bytes(), f.name
    other = dataset1.make_sample(0, replace(SMALL, seed=8))["rgb"]
    assert not np.array_equal(other, cv2.cvtColor(cv2.imread(str(out / "00000_rgb.png")), cv2.COLOR_BGR2RGB))


def test_bad_size_raises(tmp_path):
    with pytest.raises(ValueError, match="n_images"):
        dataset1.generate_dataset1(replace(SMALL, n_images=0, out_dir=str(tmp_path / "x")), progress=False)
    assert not (tmp_path / "x").exists()


def test_index_records_the_data_params_not_the_locations(tiny):
    out, _ = tiny
    index = json.loads((out / "index.json").read_text())
    expected = {k: v for k, v in to_dict(replace(SMALL, n_images=3, seed=7)).items() if k not in ("out_dir", "metrics")}
    assert index["params"] == json.loads(json.dumps(expected))
    assert list(index["params"])[:3] == ["seed", "n_images", "camera"]
    assert index["label_columns"] == list(dataset1.LABEL_COLUMNS)


# --- the stage's measurements (moved out of notebook 00) -----------------------------------


def test_depth_noise_study_follows_the_model():
    study = dataset1.depth_noise_study(BASE, rng=np.random.default_rng(BASE.seed))
    assert study["z"].tolist() == pytest.approx(list(dataset1.NOISE_STUDY_Z_M))
    np.testing.assert_allclose(study["model_sd"], study["z"] ** 2 * 0.08 / (612.41 * 0.05))
    assert study["raw_rel_error"] < 0.1
    q = BASE.depth_noise.unit_mm * 1e-3
    np.testing.assert_allclose(study["quantised_sd"], np.sqrt(study["model_sd"] ** 2 + q**2 / 12), rtol=0.1)
    # twice the baseline: half the noise, and the study follows its own config
    wide = dataset1.depth_noise_study(replace(BASE, depth_noise=replace(BASE.depth_noise, baseline_m=0.1)),
                                   rng=np.random.default_rng(0))
    np.testing.assert_allclose(wide["raw_sd"], study["model_sd"] / 2, rtol=0.1)


def test_hole_fraction_and_stage_metrics(tiny):
    out, summary = tiny
    by_hand = np.mean([np.mean(np.load(out / f"{s:05d}_rdepth.npy") == 0) for s in range(3)])
    holes = dataset1.hole_fraction(out)
    assert holes == pytest.approx(by_hand, abs=1e-15) and 0 < holes < 0.5
    emp = dataset1.oracle_pcw([b["volume_cm3"] for b in summary["berries"]], [b["density_g_cm3"] for b in summary["berries"]],
                           mean_density=SMALL.berry.density_g_cm3.mean, thresholds=P1_PCW_TOLERANCES)
    m = dataset1.stage_metrics(summary, oracle=emp, depth_hole_fraction=holes)
    w = [b["weight_g"] for b in summary["berries"]]
    assert m["n_images"] == 3 and m["n_berries"] == len(w) == m["n_berries_pluckable"] + m["n_berries_unpluckable"]
    assert sum(m[f"n_berries_{s}"] for s in dataset1.RIPENESS_STAGES) == len(w)
    assert m["weight_g_mean"] == pytest.approx(np.mean(w)) and m["weight_g_max"] == max(w)
    assert m["oracle_pcw_at_0.05"] == emp[0.05] and m["depth_hole_fraction"] == holes
    assert list(m)[-1] == "depth_hole_fraction"


def test_shading_is_params_and_a_bad_colour_is_named():
    sh = BASE.shading
    assert sh.flesh.over_ripe.red == [0.40, 0.02, 0.05] and sh.flesh.ripe.pale == sh.flesh.nearly_ripe.pale
    section = load_params("synth")
    bad = {**section, "shading": {**section["shading"], "mulch_rgb": [0.06, 0.06]}}
    with pytest.raises(ConfigError, match="shading.mulch_rgb"):
        load_config(dataset1.SynthConfig, bad, section="synth")
    with pytest.raises(ConfigError, match="unknown key 'shading.leaf.shine'"):
        load_config(dataset1.SynthConfig, {**section, "shading": {**section["shading"], "leaf": {"ks": 0.1, "shine": 1.0}}},
                    section="synth")


# ----------------------------------------------------------------------------- the notebook's report helpers

def test_ripeness_table_and_keypoint_visibility():
    import pandas as pd

    berries = pd.DataFrame({"ripeness": ["ripe", "ripe", "unripe", "over_ripe"],
                            **{f"v_{n}": [2, 2, 1, 0] for n in KEYPOINT_NAMES}})
    berries["v_top"] = [0, 0, 0, 0]
    t = dataset1.ripeness_table(berries)
    assert t.index.tolist() == list(dataset1.RIPENESS_STAGES)
    assert t["berries"].tolist() == [1, 0, 0, 2, 1]
    assert t["class"].tolist() == ["unpluckable", "unpluckable", "pluckable", "pluckable", "unpluckable"]
    vis = dataset1.keypoint_visibility(berries)
    assert vis.index.tolist() == list(KEYPOINT_NAMES) and vis.columns.tolist() == ["v=0 outside", "v=1 occluded", "v=2 visible"]
    assert vis.loc["picking_point"].tolist() == [0.25, 0.25, 0.5] and vis.loc["top"].tolist() == [1.0, 0.0, 0.0]


def test_pcw_ceiling_and_depth_noise_model():
    import pandas as pd

    density = dataset1.DensityConfig(mean=1.0, sd=0.05, min=0.8, max=1.2)
    berries = pd.DataFrame({"volume_cm3": [10.0, 10.0], "density_g_cm3": [1.0, 1.2]})
    # true weights 10 g and 12 g, the oracle says 10 g for both: off by 0 and by 2/12 = 16.7 %
    emp, exp, table = dataset1.pcw_ceiling(berries, density, thresholds=(0.05, 0.2))
    assert emp == {0.05: 0.5, 0.2: 1.0} and exp == dataset1.oracle_pcw_expected(density, (0.05, 0.2))
    assert table.columns.tolist() == ["tau", "oracle PCW (generated berries)", "expected from the distribution"]
    assert table["tau"].tolist() == [0.05, 0.2] and table["oracle PCW (generated berries)"].tolist() == [0.5, 1.0]
    assert list(dataset1.pcw_ceiling(berries, density)[0]) == list(P1_PCW_TOLERANCES)
    z, sd, sd_q = dataset1.depth_noise_model(BASE, 0.5, 2.0, n=4)
    dn, f = BASE.depth_noise, dataset1.depth_focal_px(BASE)
    assert z.tolist() == [0.5, 1.0, 1.5, 2.0]
    assert np.allclose(sd, z**2 * dn.subpixel / (f * dn.baseline_m), rtol=1e-12, atol=0)
    assert np.allclose(sd_q, np.sqrt(sd**2 + (dn.unit_mm / 1000) ** 2 / 12), rtol=1e-12, atol=0)
    assert len(dataset1.depth_noise_model(BASE, 0.2, 2.0)[0]) == 200


def test_check_dataset1(tiny, tmp_path):
    import shutil

    import pandas as pd

    src, summary = tiny
    out = tmp_path / "dataset1"
    shutil.copytree(src, out)
    cfg = replace(SMALL, n_images=3, seed=7, out_dir=str(out))
    stems = json.loads((out / "index.json").read_text())["stems"]
    berries = pd.DataFrame(summary["berries"])
    pcw = {t: 0.5 for t in P1_PCW_TOLERANCES}
    kw = dict(measured=pcw, expected=pcw, study={"raw_rel_error": 0.05},
              metrics={"n_berries": summary["n_berries"], "depth_hole_fraction": 0.2})
    dataset1.check_dataset1(cfg, summary, stems, berries, **kw)  # passes

    def fails(match, cfg=cfg, summary=summary, stems=stems, berries=berries, **over):
        with pytest.raises(AssertionError, match=match):
            dataset1.check_dataset1(cfg, summary, stems, berries, **{**kw, **over})

    fails("3 images made, 4 asked for", cfg=replace(cfg, n_images=4))
    fails("berries in 3 images", summary={**summary, "n_berries": 1})
    fails("a class has no berry", summary={**summary, "n_berries_per_class": {"pluckable": 0, "unpluckable": 3}})
    fails("not volume x density", berries=berries.assign(weight_g=berries.weight_g + 1))
    fails("outside 3..70 g", berries=berries.assign(weight_g=80.0, volume_cm3=80.0, density_g_cm3=1.0))
    fails(r"oracle PCW@0.05: 0.0 measured, 1.0 expected", measured={**pcw, 0.05: 0.0}, expected={**pcw, 0.05: 1.0})
    fails("off the model", study={"raw_rel_error": 0.2})
    fails("hole fraction 0.0", metrics={"n_berries": summary["n_berries"], "depth_hole_fraction": 0.0})
    (out / "stray.txt").write_text("x")
    fails("files other than")
    (out / "stray.txt").unlink()
    np.save(out / f"{stems[0]}_label.npy", np.zeros((2, 3)))
    fails(f"{stems[0]}_label.npy: shape \\(2, 3\\)")
