"""lab.robot: config, envelope, queue, XML-RPC server on loopback, picking loop from frames.

Every server binds 127.0.0.1 on an ephemeral port and stops by itself; each test is
bounded by socket timeouts, so a hang fails instead of blocking CI.
"""

from __future__ import annotations

import http.client
import json
import math
import sys
import threading
import time
import types
import xmlrpc.client

import cv2
import numpy as np
import pytest

from lab import robot
from lab.camera import CameraModel, PinholeParams, RigidTransform
from lab.params import ConfigError, load_config

CAM = {"fx": 612.41, "fy": 610.65, "cx": 314.25, "cy": 237.78, "width": 640, "height": 480}
R_RIG = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]   # camera looking along base +x
T_RIG = [0.05, 0.0, 0.45]                                        # 0.45 m above the base
# a complete robot section, the fixture of every test (params.yaml's own is checked below)
PARAMS = {
    "host": "127.0.0.1", "port": 0, "max_request_bytes": 16384, "connection_timeout_s": 5.0,
    "request_timeout_s": 2.0, "max_connections": 100, "lease_s": 60.0, "log": "unused.jsonl", "log_fsync": "every", "min_valid_px": 8,
    "model": "annotations", "frames": "unused", "camera": CAM, "camera_json": None,
    "extrinsics": {"R": R_RIG, "T": T_RIG}, "extrinsics_file": None,
    "classes": ["pluckable"], "min_score": 0.5, "require_visible": True, "depth_window_px": 2,
    "depth_range_m": [0.10, 2.0], "approach": "berry", "approach_offset_m": 0.08, "duplicate_distance_m": 0.02,
    "envelope": {"box_min": [0.15, -0.45, 0.05], "box_max": [0.80, 0.45, 0.85],
                 "min_distance_m": 0.20, "max_distance_m": 0.85},
}
CFG = load_config(robot.RobotConfig, PARAMS, section="robot")
R_DEFAULT = np.array(R_RIG)
T_DEFAULT = np.array(T_RIG)
TIMEOUT = 5.0


class _TimeoutTransport(xmlrpc.client.Transport):
    """Like the controller's client, but every socket operation is bounded."""

    def make_connection(self, host):
        conn = super().make_connection(host)
        conn.timeout = TIMEOUT
        return conn


def _proxy(server):
    return xmlrpc.client.ServerProxy(server.url + "/RPC2", transport=_TimeoutTransport())


def _cfg(**changes):
    return load_config(robot.RobotConfig, {**PARAMS, **changes}, section="robot")


def _envelope():
    return robot.Envelope.from_config(CFG.envelope)


def _rig():
    return robot.camera_pose(CFG.extrinsics_spec())


@pytest.fixture
def server():
    with robot.TargetServer.from_config(robot.TargetQueue.from_config(CFG), CFG) as srv:
        yield srv


# --------------------------------------------------------------------------- fixture frames

# (frame, u, v, depth mm, class id): berries drawn into a tiny Dataset-1 folder
BERRIES = [
    ("s000", 300.0, 200.0, 300, 0),   # target 1
    ("s000", 450.0, 260.0, 350, 1),   # unpluckable: filtered
    ("s000", 120.0, 300.0, 280, 0),   # target 2
    ("s001", 300.0, 200.0, 300, 0),   # the same berry seen again: duplicate of target 1
    ("s001", 500.0, 120.0, 1500, 0),  # 1.5 m away: outside the envelope
    ("s001", 200.0, 400.0, 320, 0),   # target 3
    ("s002", 600.0, 60.0, 260, 0),    # target 4
    ("s002", 40.0, 40.0, 0, 0),       # depth hole: rejected
    ("s002", 330.0, 330.0, 300, 0),   # picking point occluded (v = 1): filtered
]
EXPECTED = [0, 2, 5, 6]               # indices into BERRIES, in serving order


def _write_frames(folder):
    folder.mkdir(parents=True, exist_ok=True)
    for stem in sorted({b[0] for b in BERRIES}):
        rgb = np.full((480, 640, 3), 60, np.uint8)
        depth = np.full((480, 640), 0, np.uint16)   # background: holes
        anns = []
        for i, (s, u, v, d, cls) in enumerate(BERRIES):
            if s != stem:
                continue
            iu, iv = int(u), int(v)
            depth[max(iv - 4, 0): iv + 5, max(iu - 4, 0): iu + 5] = d
            cv2.circle(rgb, (iu, iv + 20), 12, (200, 30, 30), -1)
            vis = 1 if (u, v) == (330.0, 330.0) else 2
            kp = [u, v, vis, u, v + 8, 2, u, v + 32, 2, u - 12, v + 15, 2, u + 12, v + 15, 2]
            anns.append({"bbox": [u - 14, v, u + 14, v + 34], "bbox_mode": 0,
                         "segmentation": [[u - 12, v + 8, u + 12, v + 8, u, v + 32]],
                         "category_id": cls, "keypoints": kp, "berry_id": i})
        cv2.imwrite(str(folder / f"{stem}_rgb.png"), rgb[:, :, ::-1])
        np.save(folder / f"{stem}_rdepth.npy", depth)
        (folder / f"{stem}.json").write_text(json.dumps(
            {"file_name": f"{stem}_rgb.png", "image_id": stem, "height": 480, "width": 640, "annotations": anns}))
    return folder


def _expected_position(i):
    _, u, v, d, _ = BERRIES[i]
    z = d / 1000.0
    p_cam = np.array([(u - CAM["cx"]) / CAM["fx"] * z, (v - CAM["cy"]) / CAM["fy"] * z, z])
    return R_DEFAULT @ p_cam + T_DEFAULT, R_DEFAULT @ (p_cam / np.linalg.norm(p_cam))


def _rotvec_z(pose):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec([pose["rx"], pose["ry"], pose["rz"]]).as_matrix()[:, 2]


def _rotvec_matrix(pose6):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(pose6[3:]).as_matrix()


def _xyz(pose):
    return np.array([pose["x"], pose["y"], pose["z"]])


# --------------------------------------------------------------------------- pure parts


def test_tool_rotation_points_z_along_axis_and_is_a_rotation():
    for axis in ([1, 0, 0], [0, 0, -1], [0, 0, 1], [0.3, -0.5, 0.2]):
        R = robot.tool_rotation(axis)
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
        assert np.allclose(R[:, 2], np.asarray(axis) / np.linalg.norm(axis))
    # straight down: rotation of pi about x, as a UR tool pointing at the floor
    assert np.allclose(np.abs(robot.pose_vector([0.4, 0, 0.3], [0, 0, -1])[3:]), [math.pi, 0, 0])
    with pytest.raises(ValueError):
        robot.tool_rotation([0, 0, 0])


def test_envelope_refuses_outside_nan_and_near_base():
    env = _envelope()
    assert env.contains([0.4, 0.0, 0.4, 0, 0, 0])
    assert "above envelope maximum" in env.violation([0.9, 0, 0.4])
    assert "below envelope minimum" in env.violation([0.4, -0.6, 0.4])
    assert "non-finite" in env.violation([0.4, float("nan"), 0.4])
    assert "non-finite" in env.violation([0.4, 0.0, 0.4, float("inf"), 0, 0])
    assert "beyond max_distance_m" in env.violation([0.75, 0.4, 0.6])
    assert not env.contains(list(robot.EMPTY_POSE.values()))  # the sentinel is never a target
    near = robot.Envelope((-1, -1, -1), (1, 1, 1), 0.2, None)
    assert "closer than min_distance_m" in near.violation([0.1, 0.1, 0.0])
    with pytest.raises(ValueError):
        robot.Envelope((0, 0, 0), (0, 1, 1), 0.1, None)
    with pytest.raises(ValueError, match="exceed"):
        robot.Envelope((0, 0, 0), (1, 1, 1), 0.3, 0.2)


def test_queue_refuses_and_logs_outside_nan_and_duplicates(caplog):
    q = robot.TargetQueue.from_config(CFG)
    assert q.offer([0.4, 0.0, 0.4], [1, 0, 0], source="a") is not None
    assert q.offer([0.95, 0.0, 0.4], [1, 0, 0], source="far") is None
    assert q.offer([0.4, 0.1, float("nan")], source="nan") is None
    assert q.offer([0.4, 0.1, 0.4], [float("inf"), 0, 0], source="inf-axis") is None
    # picking inside, approach (0.08 m back along the axis) outside the box
    assert q.offer([0.2, 0.0, 0.4], [1, 0, 0], source="approach") is None
    assert q.offer([0.41, 0.0, 0.4], [1, 0, 0], source="dup") is None  # 1 cm from target 1
    assert q.pending() == 1
    reasons = {r.source: r.reason for r in q.rejected}
    assert set(reasons) == {"far", "nan", "inf-axis", "approach"}
    assert "outside the envelope" in reasons["far"] and "non-finite" in reasons["nan"]
    assert "approach pose" in reasons["approach"]
    assert any("rejected target from far" in m for m in caplog.messages)
    t = q.claim()
    assert q.claim() is None and q.in_flight() == 1
    assert q.offer([0.41, 0.0, 0.4], [1, 0, 0], source="dup2") is None  # still being picked
    q.report(t.id, "picked")
    assert q.offer([0.41, 0.0, 0.4], [1, 0, 0], source="again") is None  # offered once a session
    assert q.offer([0.43, 0.0, 0.4], [1, 0, 0], source="next") is not None  # 3 cm away: another berry
    with pytest.raises(ValueError):
        q.report(2, "exploded")


def test_extrinsics_yaml_matrix_rotvec_and_errors(tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text("R: [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]\nT: [0.05, 0.0, 0.45]\n")
    e = robot.load_extrinsics(p)
    assert isinstance(e, RigidTransform) and np.allclose(e.apply([0, 0, 0.3]), [0.35, 0.0, 0.45])
    assert np.allclose(robot.camera_pose(str(p)).R, e.R)   # a path in robot.extrinsics
    p.write_text("R: [0.0, 0.0, 1.5707963267948966]\nT: [0.1, 0.2, 0.3]\n")
    e = robot.load_extrinsics(p)
    assert np.allclose(e.apply([1, 0, 0]), [0.1, 1.2, 0.3])
    for bad, msg in (("R: [[1, 0, 0], [0, 1, 0], [0, 0, -1]]\nT: [0, 0, 0]\n", "not a rotation"),
                     ("R: [0, 0, 0]\nT: [50, 0, 450]\n", "millimetres"),
                     ("T: [0, 0, 0]\n", "R and T")):
        p.write_text(bad)
        with pytest.raises(ValueError, match=msg) as exc:
            robot.load_extrinsics(p)
        assert str(p) in str(exc.value)
    with pytest.raises(ValueError, match="millimetres"):
        robot.camera_pose({"R": R_RIG, "T": [50.0, 0.0, 450.0]})
    with pytest.raises(TypeError, match="extrinsics"):
        robot.camera_pose(3)


def test_config_refuses_missing_unknown_and_bad_keys():
    assert CFG.approach is robot.Approach.berry and CFG.envelope.max_distance_m == 0.85
    assert _cfg(envelope={**PARAMS["envelope"], "max_distance_m": None}).envelope.max_distance_m is None
    with pytest.raises(ConfigError, match="unknown key 'prot'"):
        _cfg(prot=1)
    without = {k: v for k, v in PARAMS.items() if k != "min_score"}
    with pytest.raises(ConfigError, match="missing key 'min_score'"):
        load_config(robot.RobotConfig, without, section="robot")
    with pytest.raises(ConfigError, match="missing key 'envelope.box_max'"):
        _cfg(envelope={k: v for k, v in PARAMS["envelope"].items() if k != "box_max"})
    with pytest.raises(ConfigError, match="approach"):
        _cfg(approach="sideways")
    with pytest.raises(ConfigError, match="port"):
        _cfg(port="fifty")


def test_config_camera_and_extrinsics_are_typed_and_exactly_one_is_set(tmp_path):
    assert isinstance(CFG.camera, PinholeParams) and CFG.camera_spec() is CFG.camera
    assert isinstance(CFG.extrinsics, robot.ExtrinsicsParams) and CFG.extrinsics.T == T_RIG
    assert np.allclose(robot.camera_pose(CFG.extrinsics).R, R_DEFAULT)
    cfg = _cfg(camera=None, camera_json="cam.json", extrinsics=None, extrinsics_file="x.yaml")
    assert (cfg.camera_spec(), cfg.extrinsics_spec()) == ("cam.json", "x.yaml")
    for changes, keys in (({"camera_json": "cam.json"}, "'camera' and 'camera_json' \\(both are set\\)"),
                          ({"camera": None}, "'camera' and 'camera_json' \\(both are null\\)"),
                          ({"extrinsics_file": "x.yaml"}, "'extrinsics' and 'extrinsics_file' \\(both are set\\)"),
                          ({"extrinsics": None}, "'extrinsics' and 'extrinsics_file' \\(both are null\\)")):
        with pytest.raises(ConfigError, match=f"section 'robot': .*{keys}"):
            _cfg(**changes)
    with pytest.raises(ConfigError, match="unknown key 'camera.k1'"):   # a lens comes as a camera.json
        _cfg(camera={**CAM, "k1": 0.1})
    with pytest.raises(ConfigError, match="missing key 'camera.fy'"):
        _cfg(camera={k: v for k, v in CAM.items() if k != "fy"})
    with pytest.raises(ConfigError, match="R must be 3x3 or a rotation vector"):
        _cfg(extrinsics={"R": [[1.0, 0.0], [0.0, 1.0]], "T": T_RIG})
    with pytest.raises(ConfigError, match="T must be 3 numbers"):
        _cfg(extrinsics={"R": [0.0, 0.0, 0.1], "T": [0.0, 0.4]})
    with pytest.raises(ConfigError, match="unknown key 'extrinsics.t'"):
        _cfg(extrinsics={"R": R_RIG, "t": T_RIG})
    rotvec = _cfg(extrinsics={"R": [0.0, 0.0, 1.5707963267948966], "T": [0.1, 0.2, 0.3]})
    assert np.allclose(robot.camera_pose(rotvec.extrinsics).apply([1, 0, 0]), [0.1, 1.2, 0.3])


def test_params_yaml_robot_section_is_valid():
    cfg = load_config(robot.RobotConfig, None, section="robot")
    assert 1024 <= cfg.port <= 65535 and cfg.port not in robot.RESERVED_PORTS
    robot.Envelope.from_config(cfg.envelope)
    robot.camera_pose(cfg.extrinsics_spec())
    assert cfg.camera_json is None and cfg.extrinsics_file is None   # the default: inline D435i and rig
    assert cfg.camera == PinholeParams(**CAM)


def test_fill_queue_depth_window_and_range_come_from_the_config(tmp_path):
    # one berry at the principal point whose own pixel is a hole, 0.5 m ring around it
    depth = np.zeros((480, 640), np.uint16)
    u, v = 314, 238
    depth[v - 2: v + 3, u - 2: u + 3] = 500
    depth[v, u] = 0
    frame = robot.Frame("f", np.zeros((480, 640, 3), np.uint8), depth, tmp_path / "f_rgb.png")
    det = lambda f: [robot.Instance((float(u), float(v)))]  # noqa: E731
    cam = CameraModel.from_params(CAM)

    def run(**changes):
        cfg = _cfg(**changes)
        q = robot.TargetQueue.from_config(cfg)
        return q, robot.fill_queue(q, [frame], det, cam, _rig(), cfg=cfg, progress=False)

    q, counts = run(depth_window_px=1)
    assert counts["queued"] == 1
    z_cam = np.array([(u - CAM["cx"]) / CAM["fx"] * 0.5, (v - CAM["cy"]) / CAM["fy"] * 0.5, 0.5])
    assert np.allclose(q.claim().position, R_DEFAULT @ z_cam + T_DEFAULT, atol=1e-12)
    q, counts = run(depth_window_px=0, min_valid_px=1)  # only the hole: no depth
    assert counts["rejected"] == 1 and "no valid depth" in q.rejected[0].reason
    q, counts = run(depth_range_m=[0.6, 2.0])          # 0.5 m counts as a hole
    assert counts["rejected"] == 1
    q, counts = run(classes=["unpluckable"])
    assert counts["filtered"] == 1 and counts["queued"] == 0
    q, counts = run(min_score=1.5)
    assert counts["filtered"] == 1
    q, counts = run(approach="view")                   # tool z along the view ray
    t = q.claim()
    axis = R_DEFAULT @ (z_cam / np.linalg.norm(z_cam))
    assert np.allclose(robot.tool_rotation(axis), _rotvec_matrix(t.picking))


# --------------------------------------------------------------------------- the loop


def _filled_queue(folder):
    q = robot.TargetQueue.from_config(CFG)
    cam = CameraModel.from_params(CAM)
    counts = robot.fill_queue(q, robot.iter_frames(folder, camera=cam), robot.AnnotationDetector(),
                              cam, _rig(), cfg=CFG, progress=False)
    return q, counts


def test_fill_queue_from_dataset1_frames(tmp_path):
    q, counts = _filled_queue(_write_frames(tmp_path / "frames"))
    assert counts == {"frames": 3, "instances": 9, "queued": 4, "rejected": 2, "filtered": 2, "duplicates": 1,
                      "logged": 0}
    reasons = [r.reason for r in q.rejected]
    assert any("outside the envelope" in r for r in reasons) and any("no valid depth" in r for r in reasons)


def test_controller_client_drains_queue_in_order_in_metres(tmp_path):
    q, _ = _filled_queue(_write_frames(tmp_path / "frames"))
    env = _envelope()
    with robot.TargetServer.from_config(q, CFG) as srv:
        c = _proxy(srv)
        assert c.targets_pending() == len(EXPECTED)
        got = []
        while (t := c.get_next_target())["id"] != -1:
            got.append(t)
        assert [t["id"] for t in got] == [1, 2, 3, 4]
        for t, i in zip(got, EXPECTED):
            pos, axis = _expected_position(i)
            pick, appr = t["picking"], t["approach"]
            assert set(pick) == {"x", "y", "z", "rx", "ry", "rz"}
            assert np.allclose(_xyz(pick), pos, atol=1e-9)       # metres, base frame
            assert np.allclose(_rotvec_z(pick), axis, atol=1e-9)  # tool z along the approach
            assert np.allclose(_xyz(appr), pos - 0.08 * axis, atol=1e-9)
            assert env.contains(list(pick.values())) and env.contains(list(appr.values()))
            assert t["class"] == "pluckable" and t["source"].startswith("s00")
            assert c.report_result(t["id"], "picked") is True
        assert c.get_next_pose() == robot.P2_EMPTY_POSE
        assert c.targets_pending() == 0
        c("close")()
    assert q.results == {1: "picked", 2: "picked", 3: "picked", 4: "picked"}


def test_urscript_call_sequence_and_p2_get_next_pose(server):
    a = server.queue.offer([0.4, 0.0, 0.4], [1, 0, 0])
    b = server.queue.offer([0.5, 0.1, 0.3], [1, 0, 0])
    c = _proxy(server)
    tid = c.get_next_target_id()
    assert tid == a.id
    assert np.allclose(_xyz(c.get_approach_pose(tid)), [0.32, 0.0, 0.4])
    assert np.allclose(_xyz(c.get_picking_pose(tid)), [0.4, 0.0, 0.4])
    assert c.report_result(tid, "unreachable")
    p2 = c.get_next_pose()                                 # P2's call, P2's answer: [x, y, z, 0, 0, 0] mm
    assert np.allclose(p2, [*(1000 * np.array(b.position)), 0, 0, 0])
    assert c.get_next_target_id() == -1
    assert c.get_next_target()["id"] == -1
    assert sorted(c.system.listMethods()) == sorted(robot.METHODS)
    c("close")()


def test_malformed_calls_get_faults_and_server_keeps_answering(server):
    server.queue.offer([0.4, 0.0, 0.4], [1, 0, 0])
    c = _proxy(server)
    cases = [
        (lambda: c.no_such_method(), robot.FAULT_UNKNOWN_METHOD),
        (lambda: c.get_next_pose(1), robot.FAULT_BAD_ARGUMENTS),
        (lambda: c.report_result("1", "picked"), robot.FAULT_BAD_ARGUMENTS),
        (lambda: c.report_result(1, 3), robot.FAULT_BAD_ARGUMENTS),
        (lambda: c.report_result(1, "exploded"), robot.FAULT_BAD_ARGUMENTS),
        (lambda: c.report_result(True, "picked"), robot.FAULT_BAD_ARGUMENTS),
        (lambda: c.get_picking_pose(1.5), robot.FAULT_BAD_ARGUMENTS),
        (lambda: c.get_approach_pose(99), robot.FAULT_UNKNOWN_TARGET),
        (lambda: c.report_result(99, "picked"), robot.FAULT_UNKNOWN_TARGET),
    ]
    for call, code in cases:
        with pytest.raises(xmlrpc.client.Fault) as exc:
            call()
        assert exc.value.faultCode == code, exc.value.faultString
        assert c.targets_pending() == 1
    # oversized body: HTTP 413, then the same client (reconnecting) is answered again
    with pytest.raises(xmlrpc.client.ProtocolError) as exc:
        c.report_result(1, "x" * 50_000)
    assert exc.value.errcode == 413
    assert c.targets_pending() == 1
    # raw HTTP: not XML, no Content-Length, wrong path
    conn = http.client.HTTPConnection(server.host, server.port, timeout=TIMEOUT)
    conn.request("POST", "/RPC2", body=b"<methodCall><oops", headers={"Content-Type": "text/xml"})
    resp = conn.getresponse()
    assert resp.status == 200
    with pytest.raises(xmlrpc.client.Fault):
        xmlrpc.client.loads(resp.read())
    conn.request("POST", "/other", body=b"<x/>")
    resp = conn.getresponse()
    assert resp.status == 404
    resp.read()
    conn.putrequest("POST", "/RPC2")
    conn.endheaders()
    resp = conn.getresponse()
    assert resp.status == 411
    resp.read()
    resp.close()
    conn.close()
    # still there, target intact
    t = c.get_next_target()
    assert t["id"] == 1 and c.report_result(1, "picked")
    c("close")()


def test_gzip_bomb_is_refused(server):
    import gzip

    payload = gzip.compress(xmlrpc.client.dumps(("x" * 200_000,), "targets_pending").encode())
    assert len(payload) < server.max_request_bytes
    conn = http.client.HTTPConnection(server.host, server.port, timeout=TIMEOUT)
    conn.request("POST", "/RPC2", body=payload, headers={"Content-Type": "text/xml", "Content-Encoding": "gzip"})
    resp = conn.getresponse()
    assert resp.status == 413
    resp.read()
    resp.close()
    conn.close()
    with _proxy(server) as c:
        assert c.targets_pending() == 0


def test_reserved_ports_refused():
    q = robot.TargetQueue.from_config(CFG)
    for port in (29999, 30001, 30002, 30003, 30004):
        with pytest.raises(ValueError, match="controller"):
            robot.TargetServer.from_config(q, _cfg(port=port))
    with pytest.raises(ValueError, match="max_request_bytes"):
        robot.TargetServer.from_config(q, _cfg(max_request_bytes=10))


def test_burst_2000_calls_8_threads_loses_and_duplicates_nothing(server):
    n_targets, n_threads, calls_each = 600, 8, 250
    grid = [(0.30 + 0.03 * i, -0.30 + 0.03 * j, 0.20 + 0.03 * k)
            for i in range(10) for j in range(20) for k in range(3)][:n_targets]
    ids = [server.queue.offer(p, [1, 0, 0]).id for p in grid]
    assert server.queue.pending() == n_targets
    got: list[list[int]] = [[] for _ in range(n_threads)]
    errors: list[BaseException] = []
    start = threading.Barrier(n_threads)

    def worker(k):
        try:
            c = _proxy(server)
            start.wait(timeout=TIMEOUT)
            for _ in range(calls_each):
                t = c.get_next_target()
                if t["id"] != -1:
                    assert server.queue.envelope.contains(list(t["picking"].values()))
                    got[k].append(t["id"])
            c("close")()
        except BaseException as exc:  # surfaced below
            errors.append(exc)

    calls0 = server.calls
    threads = [threading.Thread(target=worker, args=(k,), daemon=True) for k in range(n_threads)]
    t0 = time.perf_counter()
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=30)
    elapsed = time.perf_counter() - t0
    assert not errors, errors
    assert not any(th.is_alive() for th in threads)
    served = [i for g in got for i in g]
    assert len(served) == len(set(served)) == n_targets  # none duplicated
    assert sorted(served) == ids                         # none lost
    for g in got:                                        # each thread saw FIFO order
        assert g == sorted(g)
    assert server.calls - calls0 == n_threads * calls_each
    print(f"\nburst: {n_threads * calls_each} calls in {elapsed:.2f} s = "
          f"{n_threads * calls_each / elapsed:.0f} calls/s on loopback")


# --------------------------------------------------------------------------- detectors and CLI


def test_model_detector_adapts_lab_detection_output(monkeypatch, tmp_path):
    fake = types.ModuleType("lab.detection")
    seen = {}

    def predict_instances(predictor, rgb, *, depth=None, K=None, polygons=True):
        seen["depth"], seen["K"], seen["polygons"] = depth, K, polygons
        return [
            # lab.detection's dict: picking geometry of lab.picking
            {"class": "pluckable", "class_id": 0, "score": 0.9, "picking_px": [10.0, 20.0],
             "keypoints": {"picking_point": [11.0, 21.0, 0.9]}, "picking_xyz": [0.01, -0.02, 0.3],
             "axis_xyz": [0.0, 1.0, 0.0]},
            {"picking_point": (5.0, 6.0), "score": 0.4, "category_id": 1, "approach_axis": [0, 0, 1]},
            {"keypoints": np.array([[7, 8, 2]] + [[0, 0, 0]] * 4, float), "class_id": 0},
        ]

    fake.load_predictor = lambda model_dir, exported="auto": ("predictor", str(model_dir), exported)
    fake.predict_instances = predict_instances
    monkeypatch.setitem(sys.modules, "lab.detection", fake)
    cam = CameraModel.from_params(CAM)
    det = robot.make_detector(str(tmp_path), camera=cam)
    frame = robot.Frame("f", np.zeros((32, 32, 3), np.uint8), np.full((32, 32), 300, np.uint16), tmp_path / "f_rgb.png")
    a, b, c = det(frame)
    assert seen["depth"] is frame.depth and np.array_equal(seen["K"], cam.K)
    assert seen["polygons"] is False and det.predictor[2] == "auto"  # no outlines in the robot's loop; export if any
    assert a.picking_point == (10.0, 20.0) and a.class_name == "pluckable" and a.score == 0.9
    assert a.point_cam == (0.01, -0.02, 0.3) and a.approach_axis == (-0.0, -1.0, -0.0)  # up the berry
    assert b.class_name == "unpluckable" and b.approach_axis == (0.0, 0.0, 1.0) and b.point_cam is None
    assert c.picking_point == (7.0, 8.0) and c.score == 1.0
    # the detector's 3-D point and axis are used as given, where the depth map supports the pixel
    q = robot.TargetQueue.from_config(CFG)
    counts = robot.fill_queue(q, [frame], lambda f: [a], cam, _rig(), cfg=CFG, progress=False)
    assert counts["queued"] == 1
    holed = robot.Frame("g", frame.rgb, np.zeros((32, 32), np.uint16), tmp_path / "g_rgb.png")
    q2 = robot.TargetQueue.from_config(CFG)
    counts = robot.fill_queue(q2, [holed], lambda f: [a], cam, _rig(), cfg=CFG, progress=False)
    assert counts["rejected"] == 1 and "detector point: no valid depth" in q2.rejected[0].reason
    t = q.claim()
    assert np.allclose(t.position, R_DEFAULT @ np.array(a.point_cam) + T_DEFAULT)
    assert np.allclose(robot.tool_rotation(R_DEFAULT @ np.array(a.approach_axis))[:, 2], [0, 0, 1])
    monkeypatch.setitem(sys.modules, "lab.detection", types.ModuleType("lab.detection"))
    with pytest.raises(RuntimeError, match="load_predictor"):
        robot.make_detector(str(tmp_path))
    with pytest.raises(FileNotFoundError):
        robot.make_detector(str(tmp_path / "missing"))


def test_annotation_detector_names_missing_file(tmp_path):
    folder = _write_frames(tmp_path / "frames")
    (folder / "s001.json").unlink()
    cam = CameraModel.from_params(CAM)
    with pytest.raises(FileNotFoundError, match="s001.json"):
        robot.fill_queue(robot.TargetQueue.from_config(CFG), robot.iter_frames(folder, camera=cam),
                         robot.AnnotationDetector(), cam, _rig(), cfg=CFG, progress=False)


def test_dataset1_frames_come_from_the_datasets_reader(tmp_path):
    folder = _write_frames(tmp_path / "frames")
    frames = list(robot.iter_frames(folder, camera=CameraModel.from_params(CAM)))
    assert [f.stem for f in frames] == ["s000", "s001", "s002"]
    f = frames[0]
    assert f.rgb.shape == (480, 640, 3) and f.rgb[0, 0].tolist() == [60, 60, 60]
    assert f.depth.dtype == np.uint16 and f.depth[200, 300] == 300 and f.path == folder / "s000_rgb.png"
    assert [a["berry_id"] for a in f.annotations] == [0, 1, 2]
    # a folder of pictures: RGB only, no annotations for the annotations detector
    pics = tmp_path / "pics"
    pics.mkdir()
    cv2.imwrite(str(pics / "b.jpg"), np.zeros((4, 5, 3), np.uint8))
    cv2.imwrite(str(pics / "a.png"), np.zeros((4, 5, 3), np.uint8))
    got = list(robot.iter_frames(pics, camera=None))
    assert [g.stem for g in got] == ["a", "b"] and got[0].depth is None and got[0].annotations is None
    with pytest.raises(ValueError, match="Dataset-1"):
        robot.AnnotationDetector()(got[0])


def _params_file(tmp_path, frames):
    import yaml

    p = tmp_path / "params.yaml"
    p.write_text(yaml.safe_dump({"robot": {**PARAMS, "frames": str(frames)}}))
    return p


def test_cli_dry_run_prints_targets(tmp_path, capsys):
    from lab.__main__ import main

    frames = _write_frames(tmp_path / "frames")
    assert main(["serve", "--params", str(_params_file(tmp_path, frames)), "--dry-run"]) == 0
    lines = [json.loads(s) for s in capsys.readouterr().out.splitlines() if s.startswith("{")]
    assert [t["id"] for t in lines] == [1, 2, 3, 4]
    assert np.allclose(_xyz(lines[0]["picking"]), _expected_position(0)[0])


def test_cli_bad_input_is_one_line_that_names_it(tmp_path, capsys):
    from lab.__main__ import main

    params = _params_file(tmp_path, tmp_path / "no_such_folder")
    assert main(["serve", "--params", str(params), "--dry-run"]) == 1
    err = capsys.readouterr().err
    assert err.strip() == f"serve: {tmp_path / 'no_such_folder'}: frames folder not found"
    params.write_text(params.read_text() + "  prot: 1\n")
    assert main(["serve", "--params", str(params), "--dry-run"]) == 1
    assert "unknown key 'prot'" in capsys.readouterr().err


def test_cli_flags_override_keys_of_the_typed_config(tmp_path):
    import argparse

    parser = argparse.ArgumentParser()
    robot.add_arguments(parser)
    params = _params_file(tmp_path, tmp_path / "frames")
    cfg = robot.config_from_args(parser.parse_args(["--params", str(params), "--port", "50001",
                                                    "--host", "0.0.0.0", "--frames", "camera:1"]))
    assert isinstance(cfg, robot.RobotConfig)
    assert (cfg.port, cfg.host, cfg.frames) == (50001, "0.0.0.0", "camera:1")
    assert cfg.min_score == PARAMS["min_score"] and cfg.camera == PinholeParams(**CAM)   # the rest from the file
    cfg = robot.config_from_args(parser.parse_args(["--params", str(params), "--camera", "cam.json",
                                                    "--extrinsics", "x.yaml"]))
    assert (cfg.camera, cfg.camera_json, cfg.extrinsics, cfg.extrinsics_file) == (None, "cam.json", None, "x.yaml")
    cfg = robot.config_from_args(parser.parse_args(["--params", str(params)]))
    assert cfg.frames == str(tmp_path / "frames") and cfg.port == 0
    params.write_text(params.read_text() + "  prot: 1\n")
    with pytest.raises(ConfigError, match=f"{params} section 'robot': unknown key 'prot'"):
        robot.config_from_args(parser.parse_args(["--params", str(params)]))


def test_serve_end_to_end_with_extrinsics_file(tmp_path):
    frames = _write_frames(tmp_path / "frames")
    extr = tmp_path / "extr.yaml"
    extr.write_text("R: [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]\nT: [0.05, 0.0, 0.45]\n")
    cfg = _cfg(frames=str(frames), extrinsics=None, extrinsics_file=str(extr), log=str(tmp_path / "pick_log.jsonl"))
    ready = threading.Event()
    box = {}

    def on_ready(srv):
        box["server"] = srv
        ready.set()

    def run():
        box["out"] = robot.serve(cfg, exit_when_done=True, max_seconds=15, on_ready=on_ready, progress=False)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    assert ready.wait(TIMEOUT)
    c = _proxy(box["server"])
    done = []
    deadline = time.monotonic() + 10
    while len(done) < len(EXPECTED) and time.monotonic() < deadline:
        tid = c.get_next_target_id()
        if tid == -1:
            time.sleep(0.02)  # the loop may still be filling the queue
            continue
        c.get_approach_pose(tid), c.get_picking_pose(tid)
        c.report_result(tid, "picked")
        done.append(tid)
    c("close")()
    th.join(timeout=10)
    assert not th.is_alive()
    assert done == [1, 2, 3, 4] and box["out"]["served"] == [1, 2, 3, 4]
    assert box["out"]["results"] == {1: "picked", 2: "picked", 3: "picked", 4: "picked"}


def test_urscript_calls_only_served_methods():
    import re

    from lab.config import project_root

    script = (project_root() / "robot" / "pick_strawberries.script").read_text()
    called = set(re.findall(r"\brpc\.(\w+)\(", script))
    assert called and called <= set(robot.METHODS)
    assert 'rpc_factory("xmlrpc", SERVER_URL)' in script and ":50000" in script
    statuses = set(re.findall(r'report_result\(target_id, "(\w+)"\)', script))
    assert statuses and statuses <= set(robot.RESULT_STATUSES)


class _FakeCapture:
    """Stands in for cv2.VideoCapture: three frames, then the stream ends."""

    def __init__(self, index, frames=3, opened=True):
        self.index, self.left, self.opened, self.released = index, frames, opened, False

    def isOpened(self):
        return self.opened

    def read(self):
        if self.left == 0:
            return False, None
        self.left -= 1
        img = np.zeros((4, 5, 3), np.uint8)
        img[..., 0] = 255  # blue in BGR
        return True, img

    def release(self):
        self.released = True


def test_camera_frames_are_rgb_and_the_camera_is_released():
    caps = []

    def factory(i):
        caps.append(_FakeCapture(i))
        return caps[-1]

    frames = list(robot.iter_camera_frames(2, capture_factory=factory))
    assert [f.stem for f in frames] == ["camera2_000000", "camera2_000001", "camera2_000002"]
    assert frames[0].rgb[0, 0].tolist() == [0, 0, 255] and frames[0].depth is None
    assert caps[0].index == 2 and caps[0].released
    assert len(list(robot.iter_camera_frames(0, max_frames=2, capture_factory=_FakeCapture))) == 2


def test_camera_that_cannot_open_is_a_clear_error():
    with pytest.raises(RuntimeError, match="camera 7: cannot be opened"):
        next(robot.iter_camera_frames(7, capture_factory=lambda i: _FakeCapture(i, opened=False)))


def test_frame_source_tells_cameras_from_folders(tmp_path):
    with pytest.raises(FileNotFoundError, match="frames folder not found"):
        list(robot.frame_source(tmp_path / "nope", camera=None))
    assert robot.frame_source("camera:3", camera=None).__name__ == "iter_camera_frames"


# --------------------------------------------------------------------------- the picking depth (issue 24)
MULCH_MM, BERRY_MM, PEDUNCLE_MM = 700, 300, 305


def _write_peduncle_frames(folder):
    """Two Dataset-1 frames of one pluckable berry (0.30 m, cols 300..319, rows 230..269) under a
    3-px peduncle (cols 309..311, rows 200..229: 0.305 m in p000, a depth hole in p001) in front
    of mulch at 0.70 m -- inside the envelope, so a window on the mulch would be served.
    ``<stem>_truth.json`` holds the annotated 3-D picking point (on the peduncle, 0.305 m)."""
    folder.mkdir(parents=True, exist_ok=True)
    u, v = 310.0, 215.0
    z = PEDUNCLE_MM / 1000
    pick_3d = [(u - CAM["cx"]) / CAM["fx"] * z, (v - CAM["cy"]) / CAM["fy"] * z, z]
    for stem, ped in (("p000", PEDUNCLE_MM), ("p001", 0)):
        depth = np.full((480, 640), MULCH_MM, np.uint16)
        depth[230:270, 300:320] = BERRY_MM
        depth[200:230, 309:312] = ped
        cv2.imwrite(str(folder / f"{stem}_rgb.png"), np.full((480, 640, 3), 60, np.uint8))
        np.save(folder / f"{stem}_rdepth.npy", depth)
        kp = [u, v, 2, u, 231.0, 2, u, 269.0, 2, 301.0, 250.0, 2, 318.0, 250.0, 2]
        ann = {"bbox": [300.0, 230.0, 320.0, 270.0], "bbox_mode": 0, "category_id": 0, "keypoints": kp,
               "segmentation": [[300.0, 230.0, 320.0, 230.0, 320.0, 270.0, 300.0, 270.0]], "berry_id": 7}
        (folder / f"{stem}.json").write_text(json.dumps(
            {"file_name": f"{stem}_rgb.png", "image_id": stem, "height": 480, "width": 640, "annotations": [ann]}))
        (folder / f"{stem}_truth.json").write_text(json.dumps(
            {"stem": stem, "camera": CAM, "berries": [{"berry_id": 7, "keypoints_3d_m": {"picking_point": pick_3d}}]}))
    return folder, np.array(pick_3d)


def test_dry_run_serves_the_berry_depth_not_the_mulch_behind_the_peduncle(tmp_path):
    from lab.robot.benchmark import dry_run_errors

    folder, pick_3d = _write_peduncle_frames(tmp_path / "frames")
    cam = CameraModel.from_params(CAM)
    rule = robot.loop.picking_params()
    cands = {}
    for frame in robot.iter_frames(folder, camera=cam):
        (c,) = robot.frame_targets(frame.rgb, frame.depth, cam, detector=robot.AnnotationDetector(),
                                   T_base_cam=_rig(), cfg=CFG, stem=frame.stem, picking=rule,
                                   annotations=frame.annotations)
        cands[frame.stem] = c
    # p000: the peduncle's own 15 window pixels (>= min_valid_px 8) lie on the berry: its depth
    c = cands["p000"]
    assert c.is_target and c.depth_source == "picking_point" and c.depth_px == 15
    assert np.allclose(c.position, R_DEFAULT @ pick_3d + T_DEFAULT, atol=1e-9)
    # p001: the window sees only mulch (0.40 m behind): rejected, the berry's depth is served
    c = cands["p001"]
    length_m = 38 * 0.300 / CAM["fx"]            # top -> bottom 38 px at the berry's 0.30 m
    z = 0.300 + rule.depth_axis_offset_ratio * length_m
    p_cam = np.linalg.solve(R_DEFAULT, np.array(c.position) - T_DEFAULT)
    assert c.is_target and c.depth_source == "mask" and p_cam[2] == pytest.approx(z)
    assert abs(p_cam[2] - MULCH_MM / 1000) > 0.35
    # the whole dry run over a COCO split of these frames: served targets against the annotated point
    coco = {"images": [{"id": i, "file_name": f"{s}_rgb.png", "height": 480, "width": 640,
                        "truth_file": str(folder / f"{s}_truth.json")} for i, s in enumerate(("p000", "p001"))],
            "annotations": [], "categories": [{"id": 1, "name": "pluckable"}]}
    (tmp_path / "split.json").write_text(json.dumps(coco))
    out = dry_run_errors(tmp_path / "split.json", image_root="/", robot_cfg=CFG, picking=rule)
    assert out["n_frames"] == 2 and out["n_targets"] == 2
    assert [r["depth_source"] for r in out["rows"]] == ["picking_point", "mask"]
    assert out["rows"][0]["err_mm"] == pytest.approx(0.0, abs=1e-6)
    assert out["pick_err_mm_max"] == pytest.approx(out["rows"][1]["err_mm"]) and out["pick_err_mm_max"] < 20.0
    assert out["pick_err_mm_over_20_share"] == 0.0


def test_robot_picking_rule_comes_from_detection_picking(tmp_path):
    import yaml

    rule = robot.loop.picking_params()
    from lab.config import load_params

    p = load_params("detection")["picking"]
    assert rule.depth_margin_ratio == p["depth_margin_ratio"] and list(rule.depth_quantiles) == p["depth_quantiles"]
    bad = tmp_path / "params.yaml"
    bad.write_text(yaml.safe_dump({"detection": {"picking": {"depth_margin_ratio": 0.5}}}))
    with pytest.raises(ValueError, match="depth_quantiles"):
        robot.loop.picking_params(bad)


# --------------------------------------------------------------------------- issue 29: the lean serve path
def _untrained_model(folder):
    """A 128 px RegNetY-400MF-FPN model folder with untrained weights that always detects (score threshold 0)."""
    import torch
    from detectron2.checkpoint import DetectionCheckpointer
    from detectron2.modeling import build_model

    from lab import detection as D
    from lab.config import load_params
    from lab.detection.backbones import register_backbones

    register_backbones()
    D.register_heads()
    params = load_config(D.DetectionConfig, load_params("detection"), section="detection")
    cfg = D.build_config("RegNetY-400MF-FPN", params, dataset="dataset1", output_dir=folder, overrides={
        "INPUT.MIN_SIZE_TEST": 128, "INPUT.MAX_SIZE_TEST": 160, "MODEL.ROI_HEADS.SCORE_THRESH_TEST": 0.0,
        "TEST.DETECTIONS_PER_IMAGE": 6, "MODEL.RPN.POST_NMS_TOPK_TEST": 16, "MODEL.ROI_KEYPOINT_HEAD.CONV_DIMS": [16]})
    torch.manual_seed(3)
    folder.mkdir(parents=True)
    DetectionCheckpointer(build_model(cfg).eval(), save_dir=str(folder)).save("model_final")
    (folder / "config.yaml").write_text(cfg.dump())
    return folder


def test_windowed_geometry_serves_the_targets_of_the_full_frame_masks(tmp_path):
    """The robot's detector computes each berry's picking geometry on its window of the frame: the candidates
    (picking pixels, 3-D points, skips) are those of the full-frame masks, to float rounding."""
    model = _untrained_model(tmp_path / "m")
    rng = np.random.default_rng(0)
    rgb = rng.integers(40, 90, (120, 160, 3), dtype=np.uint8)
    cv2.ellipse(rgb, (80, 60), (20, 26), 0, 0, 360, (210, 30, 40), -1)
    depth = np.full((120, 160), 600, np.uint16)
    cv2.ellipse(depth, (80, 60), (20, 26), 0, 0, 360, 350, -1)
    depth[::7, ::5] = 0                                              # holes
    cam = CameraModel(K=np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]]), dist=np.zeros(5), image_size=(160, 120))
    cfg = _cfg(min_score=0.0, classes=["pluckable", "unpluckable"], require_visible=False)
    lean, full = (robot.ModelDetector(model, camera=cam, exported="never", windowed=w) for w in (True, False))
    pk = robot.loop.picking_params()
    a, b = (robot.frame_targets(rgb, depth, cam, detector=d, T_base_cam=_rig(), cfg=cfg, picking=pk) for d in (lean, full))
    assert len(a) == len(b) == 6 and lean.times["picking_geometry"] > 0
    assert sum(c.position is not None for c in b) >= 1                 # some reached the 3-D step
    for x, y in zip(a, b):
        assert (x.source, x.class_name, x.score, x.skip is None, x.depth_px, x.depth_source) == \
               (y.source, y.class_name, y.score, y.skip is None, y.depth_px, y.depth_source)
        assert np.allclose(x.picking_px, y.picking_px, rtol=0, atol=1e-9)
        assert (x.position is None) == (y.position is None)
        if x.position is not None:
            assert np.allclose(x.position, y.position, rtol=0, atol=1e-9)
            assert np.allclose(x.axis, y.axis, rtol=0, atol=1e-9)


def test_min_score_null_takes_the_models_val_chosen_threshold(tmp_path):
    """Issue 28: ``robot.min_score: null`` is the score threshold chosen on val when the model was trained
    (``operating_point.json``); a number overrides it; null without one is an error naming the model."""
    from lab.robot.loop import min_score_of

    class Det:
        operating_threshold = 0.37
        model_dir = tmp_path / "m"

    assert min_score_of(_cfg(min_score=None), Det()) == 0.37
    assert min_score_of(_cfg(min_score=0.5), Det()) == 0.5
    assert min_score_of(_cfg(min_score=None), robot.AnnotationDetector()) == 0.0  # annotations: every berry
    Det.operating_threshold = None
    with pytest.raises(ValueError, match=r"robot.min_score is null.*m has no operating_point.json"):
        min_score_of(_cfg(min_score=None), Det())
