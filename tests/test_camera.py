"""lab.camera: geometry against hand-computed cases."""

import json

import numpy as np
import pytest

from lab import camera as C

# P2's camera (lab.papers, named by params calibration.truth), with its distortion
P2 = dict(width=1920, height=1080, fx=1385.42, fy=1382.17, cx=963.58, cy=544.21,
          k1=0.0524, k2=-0.1241, p1=-0.0008, p2=0.0013, k3=0.0895)
# camera axes in a base frame with x right, y forward, z up: x -> x, y -> -z, z -> y
R_FACING = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@pytest.fixture
def p2():
    return C.CameraModel.from_params(P2)


def test_project_backproject_round_trip_1e9(p2):
    rng = np.random.default_rng(0)
    z = rng.uniform(0.3, 0.7, 500)  # over the whole image, corners included
    X = np.column_stack([rng.uniform(-0.66, 0.66, 500) * z, rng.uniform(-0.37, 0.37, 500) * z, z])
    uv = C.project(p2, X)
    assert np.all((uv[:, 0] > 0) & (uv[:, 0] < 1920) & (uv[:, 1] > 0) & (uv[:, 1] < 1080))
    Y = C.backproject_depth(p2, uv, X[:, 2])
    assert np.max(np.linalg.norm(Y - X, axis=1)) < 1e-9


def test_pixel_to_ray_unit_and_principal_point(p2):
    rays = C.pixel_to_ray(p2, [[p2.cx, p2.cy], [10.0, 20.0]])
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)
    np.testing.assert_allclose(rays[0], [0.0, 0.0, 1.0], atol=1e-12)
    assert rays[1, 0] < 0 and rays[1, 1] < 0


D435I = {"fx": 612.41, "fy": 610.65, "cx": 314.25, "cy": 237.78, "width": 640, "height": 480}


def test_backproject_pinhole_hand_case():
    cam = C.CameraModel.from_params(D435I)
    assert cam.is_pinhole
    X = C.backproject_depth(cam, [[cam.cx + 0.1 * cam.fx, cam.cy - 0.2 * cam.fy]], 0.5)
    np.testing.assert_allclose(X[0], [0.05, -0.1, 0.5], atol=1e-12)
    # the pinhole shortcut and OpenCV's undistortion agree
    uv = np.array([[0.0, 0.0], [639.0, 479.0], [100.5, 300.25]])
    with_cv = C.CameraModel(cam.K, np.array([0.0, 0.0, 0.0, 0.0, 1e-300]), cam.image_size)
    np.testing.assert_allclose(C.backproject_depth(cam, uv, [0.4, 0.5, 0.6]),
                               C.backproject_depth(with_cv, uv, [0.4, 0.5, 0.6]), atol=1e-12)


def test_as_camera_reads_every_form(tmp_path):
    cam = C.as_camera(D435I)
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.image_size) == (612.41, 610.65, 314.25, 237.78, (640, 480))
    assert C.as_camera(cam) is cam
    path = C.save_camera(tmp_path / "camera.json", cam)
    assert C.as_camera(path).fx == C.as_camera(str(path)).fx == 612.41
    assert C.as_camera(cam.to_dict()).cy == 237.78
    with pytest.raises(ValueError, match="missing height"):
        C.as_camera({k: v for k, v in D435I.items() if k != "height"})
    with pytest.raises(TypeError):
        C.as_camera(612.41)


def test_backproject_mask_and_depth_at():
    cam = C.CameraModel.from_params(D435I)
    depth = np.zeros((480, 640), np.uint16)
    depth[240:243, 314:317] = 500
    depth[241, 315] = 0  # a hole
    mask = np.zeros((480, 640), bool)
    mask[239:244, 313:318] = True
    pts = C.backproject_mask(cam, depth, mask)
    assert pts.shape == (8, 3) and np.allclose(pts[:, 2], 0.5)
    np.testing.assert_allclose(pts[0], [(314 - 314.25) / 612.41 * 0.5, (240 - 237.78) / 610.65 * 0.5, 0.5])
    assert C.depth_at(depth, (315, 241), half_window=1) == 0.5
    assert np.isnan(C.depth_at(depth, (315, 241), half_window=0))          # the hole itself
    assert np.isnan(C.depth_at(depth, (315, 241), half_window=1, depth_range_m=(0.6, 2.0)))
    assert np.isnan(C.depth_at(depth, (700, 10), half_window=2)) and np.isnan(C.depth_at(depth, (np.nan, 1), half_window=2))
    with pytest.raises(ValueError, match="mask shape"):
        C.backproject_mask(cam, depth, mask[:10])


def test_rigid_transform_accepts_rotation_vectors_and_near_rotations():
    T = C.RigidTransform([0.0, 0.0, np.pi / 2], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(T.apply([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-12)
    typed = np.round(C.rotation_matrix("z", 30.0), 5)  # four-decimal matrix from a YAML file
    R = C.RigidTransform(typed, [0, 0, 0]).R
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    with pytest.raises(ValueError, match="NaN"):
        C.RigidTransform(np.eye(3), [np.nan, 0, 0])
    assert np.array_equal(C.RigidTransform.identity().matrix(), np.eye(4))


def test_plane_hypothesis_yawed_camera_hand_case():
    """Camera 0.4 m above the base origin, facing the plane y = 0.5 m, turned 30 deg left."""
    cam = C.CameraModel.from_params(dict(fx=1000.0, fy=1000.0, cx=960.0, cy=540.0, width=1920, height=1080))
    T = C.RigidTransform(C.rotation_matrix("z", 30.0) @ R_FACING, [0.0, 0.0, 0.4])
    u10 = cam.cx + cam.fx * np.tan(np.deg2rad(10.0))  # 10 deg right of the optical axis
    X = C.plane_hypothesis(cam, [[cam.cx, cam.cy], [u10, cam.cy]], T, [0.0, 0.5, 0.0], [0.0, -1.0, 0.0])
    # optical axis at azimuth -30 deg from +y: x = 0.5 tan(-30 deg); the other ray at -20 deg
    np.testing.assert_allclose(X[0], [0.5 * np.tan(np.deg2rad(-30.0)), 0.5, 0.4], atol=1e-12)
    np.testing.assert_allclose(X[1], [0.5 * np.tan(np.deg2rad(-20.0)), 0.5, 0.4], atol=1e-12)


def test_plane_hypothesis_tilted_down_hand_case():
    cam = C.CameraModel.from_params(dict(fx=800.0, fy=800.0, cx=320.0, cy=240.0, width=640, height=480))
    T = C.RigidTransform(C.rotation_matrix("x", -20.0) @ R_FACING, [0.1, 0.0, 0.4])
    X = C.plane_hypothesis(cam, [[cam.cx, cam.cy]], T, [0.0, 0.5, 0.0], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(X[0], [0.1, 0.5, 0.4 - 0.5 * np.tan(np.deg2rad(20.0))], atol=1e-12)


def test_ray_plane_parallel_and_behind_are_nan():
    X = C.ray_plane_intersect([0.0, 0.0, 0.0], [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 2.0, 0.0]], [0, 1.0, 0], [0, 1.0, 0])
    assert np.all(np.isnan(X[:2]))
    np.testing.assert_allclose(X[2], [0.0, 1.0, 0.0])


def test_rigid_transform_inverse_compose_params():
    A = C.RigidTransform.from_params({"rotation_deg": [10.0, -20.0, 30.0], "translation_mm": [100.0, 0.0, -50.0]})
    B = C.RigidTransform(C.rotation_matrix("y", 45.0), [0.0, 0.2, 0.0])
    x = np.array([[0.1, 0.2, 0.3], [-0.4, 0.0, 0.5]])
    np.testing.assert_allclose(A.inverse().apply(A.apply(x)), x, atol=1e-12)
    np.testing.assert_allclose((A @ B).apply(x), A.apply(B.apply(x)), atol=1e-12)
    np.testing.assert_allclose(A.t, [0.1, 0.0, -0.05])
    np.testing.assert_allclose(A.matrix()[:3, :3], A.R)
    with pytest.raises(ValueError, match="rotation"):
        C.RigidTransform(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(ValueError, match="axis"):
        C.rotation_matrix("w", 1.0)


def test_save_load_round_trip(tmp_path, p2):
    path = C.save_camera(tmp_path / "camera.json", p2, rms_px=0.2)
    cam = C.load_camera(path)
    np.testing.assert_allclose(cam.K, p2.K)
    np.testing.assert_allclose(cam.dist, p2.dist)
    assert cam.image_size == (1920, 1080) and json.loads(path.read_text())["rms_px"] == 0.2


def test_load_camera_names_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"K": [[1, 0, 0], [0, 1, 0]], "dist": [0] * 5, "image_size": [2, 2]}))
    with pytest.raises(ValueError, match="bad.json"):
        C.load_camera(bad)
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(ValueError, match="x.json.*missing K"):
        C.load_camera(tmp_path / "x.json")


def test_project_rejects_points_behind(p2):
    with pytest.raises(ValueError, match="front"):
        C.project(p2, [[0.0, 0.0, -1.0]])
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        C.pixel_to_ray(p2, np.zeros((3, 3)))


def test_a_misspelt_or_missing_distortion_key_is_an_error_naming_it():
    bad = {k: v for k, v in P2.items() if k != "k1"}
    with pytest.raises(ValueError, match="p2 camera: unknown key 'k_1'"):
        C.CameraModel.from_params({**bad, "k_1": 0.05}, source="p2 camera")
    with pytest.raises(ValueError, match="missing distortion key 'k1'"):
        C.CameraModel.from_params(bad)
    with pytest.raises(ValueError, match="robot.camera: unknown key 'k_1'"):
        C.as_camera({**D435I, "k_1": 0.05}, source="robot.camera")
    assert C.CameraModel.from_params(D435I).is_pinhole        # no distortion keys at all: a pinhole
    assert C.CameraModel.from_params(C.LensParams(**P2)).dist[0] == 0.0524
