"""lab.robot under faults: leases, the pick log across kill -9, P2's call, connection bursts,
slow and hostile clients, depth support, CLI edges.

Loopback only; every server stops by itself; subprocesses (a server to kill -9, a client to
kill mid-pick) are killed in ``finally``. The measured figures are printed (``pytest -s``).
"""

from __future__ import annotations

import contextlib
import json
from collections import Counter
import os
import re
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
import xmlrpc.client
from pathlib import Path

import numpy as np
import pytest

from lab import robot
from lab.camera import CameraModel
from lab.params import load_config

from test_robot import CAM, PARAMS, _cfg, _proxy, _rig, _write_frames, server  # noqa: F401 (fixture)

ROOT = Path(__file__).resolve().parents[1]

# A zygote: imports lab.robot once, then forks on command (it has no threads, so forking is
# safe): "server LOG N LEASE_S HOST" -> a server process replaying the pick log LOG and
# offering N fixed targets; "client PORT" -> a controller-like client that claims one target
# and hangs mid-pick. It answers "PID PORT" / "PID CLAIMED_ID". The test kills them -9.
ZYGOTE = r"""
import os, sys, time, xmlrpc.client
from lab.robot import Envelope, PickLog, TargetQueue, TargetServer

def server(w, log_path, n, lease_s, host):
    picklog = PickLog(log_path, frames="fault-test", model="fixed")
    queue = TargetQueue(Envelope((0.15, -0.45, 0.05), (0.80, 0.45, 0.85), 0.2, 0.85), approach_offset_m=0.08,
                        duplicate_distance_m=0.02, lease_s=float(lease_s), log=picklog)
    for i in range(int(n)):  # a grid 3 cm apart: no duplicates; after a restart every source is in the log
        queue.offer([0.35 + 0.03 * (i % 10), -0.2 + 0.03 * (i // 10), 0.4], [1, 0, 0], source=f"f{i}#0",
                    frame=f"f{i}")
    srv = TargetServer(queue, host, 0, max_request_bytes=16384, connection_timeout_s=5.0, request_timeout_s=2.0,
                       max_connections=100)
    srv.start()
    os.write(w, str(srv.port).encode())
    while True:
        time.sleep(3600)

def client(w, port):
    c = xmlrpc.client.ServerProxy(f"http://127.0.0.1:{port}/RPC2")
    os.write(w, str(c.get_next_target_id()).encode())
    time.sleep(60)

for line in sys.stdin:
    while True:
        try:
            if os.waitpid(-1, os.WNOHANG)[0] == 0:
                break
        except ChildProcessError:
            break
    cmd, *args = line.split()
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        try:
            os.close(r)
            (server if cmd == "server" else client)(w, *args)
        finally:
            os._exit(1)
    os.close(w)
    answer = os.read(r, 64).decode()
    os.close(r)
    print(pid, answer or "failed", flush=True)
"""


def _env():
    # one BLAS thread: the zygote forks, and a fork keeps only the calling thread
    return {**os.environ, "PYTHONHASHSEED": "0", "PYTHONPATH": str(ROOT / "src"), "OPENBLAS_NUM_THREADS": "1",
            "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class _Zygote:
    def __init__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", ZYGOTE], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, env=_env())
        self.pids: set[int] = set()

    def _ask(self, line):
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        pid, answer = self.proc.stdout.readline().split()
        self.pids.add(int(pid))
        if answer == "failed":
            raise AssertionError(f"zygote could not run {line!r}")
        return int(pid), int(answer)

    def server(self, log, n, lease_s, host="127.0.0.1"):
        """(pid, port) of a new server process."""
        return self._ask(f"server {log} {n} {lease_s} {host}")

    def client(self, port):
        """(pid, claimed id) of a client process hanging mid-pick."""
        return self._ask(f"client {port}")

    def kill9(self, pid):
        os.kill(pid, signal.SIGKILL)
        self.pids.discard(pid)

    def close(self):
        for pid in list(self.pids):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.proc.stdin.close()
        self.proc.wait(10)
        self.proc.stdout.close()


@pytest.fixture(scope="module")
def zygote():
    z = _Zygote()
    yield z
    z.close()


def _client(port, host="127.0.0.1"):
    return xmlrpc.client.ServerProxy(f"http://{host}:{port}/RPC2")


def _log_events(path):
    return [json.loads(s) for s in Path(path).read_text().splitlines()]


def _target_events(events):
    """The ``target`` events of a pick log, those inside a requeue's ``release`` record included."""
    return [e if e["e"] == "target" else e["target"] for e in events
            if e["e"] == "target" or (e["e"] == "release" and "target" in e)]


# --------------------------------------------------------------------------- leases and the pick log


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _queue(clock=None, log=None, lease_s=10.0):
    return robot.TargetQueue(robot.Envelope.from_config(_cfg().envelope), approach_offset_m=0.08,
                             duplicate_distance_m=0.02, lease_s=lease_s, log=log, clock=clock or _Clock())


def test_lease_returns_a_claimed_target_under_a_new_id_and_the_old_id_is_stale():
    clock = _Clock()
    q = _queue(clock)
    a = q.offer([0.4, 0.0, 0.4], [1, 0, 0], source="f0#0", frame="f0")
    b = q.offer([0.5, 0.0, 0.4], [1, 0, 0], source="f0#1", frame="f0")
    t = q.claim(client="robot")
    assert t.id == a.id and q.pending() == 1 and q.in_flight() == 1
    clock.t = 9.9
    assert q.in_flight() == 1
    clock.t = 10.0                                          # lease_s = 10 s without a report
    assert q.in_flight() == 0 and q.pending() == 2
    again = q.claim()
    assert again.id not in (a.id, b.id) and again.position == a.position   # back first, new id
    with pytest.raises(robot.TargetRefused) as exc:
        q.report(a.id, "picked")
    assert exc.value.stale and "lease of 10 s ran out" in exc.value.why and f"target {again.id}" in exc.value.why
    new = q.release(again.id)                               # the robot gives it back explicitly
    with pytest.raises(robot.TargetRefused, match="released"):
        q.report(again.id, "picked")
    assert q.claim().id == new
    q.report(new, "picked")
    with pytest.raises(robot.TargetRefused, match="already reported") as exc:
        q.report(new, "picked")
    assert not exc.value.stale and q.results == {new: "picked"}


def test_pick_log_restart_serves_pending_never_picked_and_refuses_old_ids(tmp_path):
    path = tmp_path / "robot" / "pick_log.jsonl"
    with robot.PickLog(path, frames="F", model="m") as log1:
        q = _queue(log=log1)
        for i in range(3):
            q.offer([0.4 + 0.05 * i, 0.0, 0.4], [1, 0, 0], source=f"s{i}#0", frame=f"s{i}")
        picked, claimed = q.claim(), q.claim()
        q.report(picked.id, "picked")
        q.reject("s9#0", "depth from 3 of 25 pixels")
        assert claimed.id == 2
    # the restart: same source
    with robot.PickLog(path, frames="F", model="m") as log2:
        assert log2.run == 2
        clock = _Clock()
        q2 = _queue(clock, log=log2)
        # s2 was pending: queued again; s1 was claimed 10 s lease ago: held, a robot may be there
        assert q2.pending() == 1 and q2.in_flight() == 1
        with pytest.raises(robot.TargetRefused, match="before this server restarted") as exc:
            q2.report(claimed.id, "picked")
        assert exc.value.stale
        with pytest.raises(robot.TargetRefused, match="earlier run") as exc:
            q2.report(picked.id, "picked")
        assert exc.value.stale
        clock.t = 10.0                                                                     # its lease ran out
        assert q2.pending() == 2 and q2.in_flight() == 0
        got = [q2.claim(), q2.claim()]
        assert [t.source for t in got] == ["s1#0", "s2#0"] and min(t.id for t in got) > 3   # ids go on
        assert q2.claim() is None                                                          # s0 never again
        with pytest.raises(robot.TargetRefused, match="lease of 10 s ran out"):
            q2.report(claimed.id, "picked")
        # the loop offers the same berries again: skipped, they are in the log
        assert q2.offer([0.4, 0.0, 0.4], [1, 0, 0], source="s0#0", frame="s0") is None
        assert q2.skips["logged"] == 1
    kinds = [e["e"] for e in _log_events(path)]
    assert kinds.count("run") == 2 and "reject" in kinds and kinds.count("refused") == 3
    with pytest.raises(ValueError, match="pick log of frames 'F', not 'G'"):
        robot.PickLog(path, frames="G", model="m")
    # a torn last line (a kill -9 mid-write) is cut; a torn line inside is an error naming it
    with open(path, "a") as fh:
        fh.write('{"e": "claim", "id"')
    with robot.PickLog(path, frames="F", model="m") as log3:
        assert log3.run == 3
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:2] + ["{oops"] + lines[2:]) + "\n")
    with pytest.raises(ValueError, match=r"pick_log.jsonl: line 3 is not a pick-log event"):
        robot.PickLog(path, frames="F", model="m")


def test_kill_client_and_kill9_server_20_cycles_lose_and_duplicate_nothing(tmp_path, zygote):
    """Per cycle: a client process claims a target and is killed -9 mid-pick (its lease
    returns the target); this client picks two; it claims one more and the server process
    is killed -9 before the report; after the restart that report is refused as stale (the
    target is held until its lease runs out, then served again under a new id)."""
    n, cycles, lease_s = 80, 20, 0.3
    log = tmp_path / "pick_log.jsonl"
    pid, port = zygote.server(log, n, lease_s)
    stale_refused = lease_returns = 0
    t0 = time.perf_counter()
    for _ in range(cycles):
        cpid, killed_id = zygote.client(port)
        zygote.kill9(cpid)
        with _client(port) as c:
            for _ in range(2):
                tid = c.get_next_target_id()
                assert tid > 0
                assert c.report_result(tid, "picked")
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:   # the lease of the killed client runs out
                if any(e["e"] == "release" and e["id"] == killed_id for e in _log_events(log)):
                    lease_returns += 1
                    break
                c.targets_pending()              # any call lets the server notice
                time.sleep(0.05)
            in_flight = c.get_next_target_id()
        zygote.kill9(pid)
        pid, port = zygote.server(log, n, lease_s)
        with _client(port) as c:
            with pytest.raises(xmlrpc.client.Fault) as exc:
                c.report_result(in_flight, "picked")
        assert exc.value.faultCode == robot.FAULT_STALE_TARGET, exc.value.faultString
        stale_refused += 1
    time.sleep(lease_s + 0.05)      # the target held since the last restart comes back
    with _client(port) as c:
        while (tid := c.get_next_target_id()) != -1:
            assert c.report_result(tid, "picked")
    zygote.kill9(pid)
    elapsed = time.perf_counter() - t0
    events = _log_events(log)
    source = {e["id"]: e["source"] for e in _target_events(events)}
    reports = [source[e["id"]] for e in events if e["e"] == "report"]
    picked_at = {}
    for k, e in enumerate(events):
        if e["e"] == "report":
            picked_at.setdefault(source[e["id"]], k)
    served_after_pick = [source[e["id"]] for k, e in enumerate(events)
                         if e["e"] == "claim" and source[e["id"]] in picked_at and k > picked_at[source[e["id"]]]]
    lost = n - len(set(reports))
    twice = len(reports) - len(set(reports))
    # served to two robots at once: a claim of a berry while an earlier claim's lease still ran
    last_claim, overlapping = {}, 0
    for e in events:
        if e["e"] == "claim":
            src = source[e["id"]]
            if src in last_claim and e["t"] < last_claim[src] + lease_s - 0.002:   # t is rounded to 1 ms
                overlapping += 1
            last_claim[src] = e["t"]
    print(f"\nfault cycles: {cycles} client kills -9 + {cycles} server kills -9 in {elapsed:.1f} s: "
          f"{lost} lost, {twice} reported twice, {len(served_after_pick)} served after picked, "
          f"{overlapping} served during a live lease, {lease_returns} lease returns, "
          f"{stale_refused} stale reports refused")
    assert lost == 0 and twice == 0 and served_after_pick == [] and overlapping == 0
    assert stale_refused == cycles and lease_returns == cycles
    assert sum(e["e"] == "run" for e in events) == cycles + 1


def test_p2_get_next_pose_is_reportable_and_ends_exit_when_done(tmp_path):
    frames = _write_frames(tmp_path / "frames")
    cfg = _cfg(frames=str(frames), log=str(tmp_path / "pick_log.jsonl"))
    ready, box = threading.Event(), {}

    def on_ready(srv):
        box["server"] = srv
        ready.set()

    th = threading.Thread(target=lambda: box.setdefault("out", robot.serve(
        cfg, exit_when_done=True, max_seconds=15, on_ready=on_ready, progress=False)), daemon=True)
    th.start()
    assert ready.wait(5)
    c = _proxy(box["server"])
    while c.targets_pending() < 4:            # the loop fills the queue
        time.sleep(0.02)
    poses = []
    while (pose := c.get_next_pose()) != robot.P2_EMPTY_POSE:
        assert len(pose) == 6 and pose[3:] == [0.0, 0.0, 0.0] and 100 < abs(pose[0]) < 1000   # mm, as P2
        poses.append(pose)
        if len(poses) == 2:                   # a program that reports
            tid = c.get_last_target_id()
            assert tid == 2 and c.report_result(tid, "failed")
            assert c.get_last_target_id() == -1
    c("close")()
    th.join(10)
    assert not th.is_alive() and box["out"]["stopped"] == "done"   # exit_when_done fired
    assert len(poses) == 4
    assert box["out"]["results"] == {1: "served", 2: "failed", 3: "served", 4: "served"}
    assert robot.P2_EMPTY_POSE[2] <= -1e6     # 1 km below the base: -1000 m after P2's /1000
    assert not robot.Envelope.from_config(cfg.envelope).contains(list(robot.EMPTY_POSE.values()))


# --------------------------------------------------------------------------- load and hostile clients


def _call_bytes(method, *params):
    body = xmlrpc.client.dumps(params, method).encode()
    return (f"POST /RPC2 HTTP/1.1\r\nHost: x\r\nContent-Type: text/xml\r\nContent-Length: {len(body)}\r\n\r\n"
            ).encode() + body


def _read_response(sock) -> bytes:
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        if not chunk:
            return data
        data += chunk
    head, _, rest = data.partition(b"\r\n\r\n")
    size = int(re.search(rb"Content-Length: (\d+)", head, re.I).group(1))
    while len(rest) < size:
        chunk = sock.recv(65536)
        if not chunk:
            break
        rest += chunk
    return head + b"\r\n\r\n" + rest


def _raw(server, request: bytes, family=socket.AF_INET) -> bytes:
    with socket.create_connection((server.host, server.port), timeout=5) as s:
        s.sendall(request)
        return _read_response(s)


def _burst(port, n):
    """n non-blocking connects at once, each sending one call: (latencies s, errors)."""
    sel = selectors.DefaultSelector()
    request = _call_bytes("targets_pending")
    t_start, lat, errors, buf = {}, [], [], {}
    for k in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        t_start[k] = time.perf_counter()
        s.connect_ex(("127.0.0.1", port))
        sel.register(s, selectors.EVENT_WRITE, k)
    deadline = time.monotonic() + 10
    while sel.get_map() and time.monotonic() < deadline:
        for key, ev in sel.select(timeout=0.5):
            s, k = key.fileobj, key.data
            try:
                if ev & selectors.EVENT_WRITE:
                    s.sendall(request)
                    sel.modify(s, selectors.EVENT_READ, k)
                    buf[k] = b""
                    continue
                chunk = s.recv(65536)
                buf[k] += chunk
                if chunk and not buf[k].endswith(b"</methodResponse>\n"):
                    continue
                if not buf[k].startswith(b"HTTP/1.1 200"):
                    errors.append(buf[k][:40])
                else:
                    lat.append(time.perf_counter() - t_start[k])
            except OSError as exc:
                errors.append(repr(exc))
            sel.unregister(s)
            s.close()
    for key in list(sel.get_map().values()):
        errors.append("timeout")
        sel.unregister(key.fileobj)
        key.fileobj.close()
    sel.close()
    return lat, errors


def test_64_simultaneous_connects_no_resets_p99(tmp_path, zygote):
    pid, port = zygote.server(tmp_path / "log.jsonl", 4, 60.0)
    try:
        _burst(port, 4)                                   # warm up
        lat, errors = [], []
        for _ in range(3):
            lt, er = _burst(port, 64)
            lat += lt
            errors += er
    finally:
        zygote.kill9(pid)
    p50, p99 = np.percentile(lat, [50, 99]) * 1000
    print(f"\n3 x 64 simultaneous connects: {len(errors)} errors/resets, p50 {p50:.1f} ms, p99 {p99:.1f} ms, "
          f"max {max(lat) * 1000:.1f} ms (connect + one call, server in its own process)")
    assert errors == [] and len(lat) == 192, errors[:5]
    # target 50 ms: 44-66 ms measured at load average 6-7 on 2 shared cores; the bound only
    # catches a regression to the old backlog (1-2 s waits), not the machine's load
    assert p99 <= 250, f"p99 {p99:.0f} ms"


def test_connection_cap_answers_503_and_idle_sockets_are_cheap():
    cfg = _cfg(max_connections=4)
    with robot.TargetServer.from_config(robot.TargetQueue.from_config(cfg), cfg) as srv:
        t0 = time.perf_counter()
        idle = [socket.create_connection((srv.host, srv.port), timeout=5) for _ in range(200)]
        opened = time.perf_counter() - t0
        try:
            deadline = time.monotonic() + 5
            while srv.busy_refusals < 196 and time.monotonic() < deadline:
                time.sleep(0.02)
            answers = []
            for s in idle[4:]:                       # the over-cap ones: HTTP 503, then closed
                answers.append(_read_response(s)[:12])
            assert set(answers) == {b"HTTP/1.1 503"}
        finally:
            for s in idle:
                s.close()
        print(f"\n200 idle sockets opened in {opened * 1000:.0f} ms; 196 answered 503 (max_connections 4)")
        assert opened < 2.0
        with _proxy(srv) as c:                       # the slots come back once the idle ones close
            assert c.targets_pending() == 0


def test_request_deadline_closes_a_dripping_client():
    cfg = _cfg(request_timeout_s=0.5, connection_timeout_s=5.0)
    with robot.TargetServer.from_config(robot.TargetQueue.from_config(cfg), cfg) as srv:
        request = _call_bytes("targets_pending")
        with socket.create_connection((srv.host, srv.port), timeout=5) as s:
            t0 = time.perf_counter()
            closed = None
            for b in request:
                try:
                    s.sendall(bytes([b]))
                except OSError:
                    closed = time.perf_counter() - t0
                    break
                time.sleep(0.1)
                s.setblocking(False)
                try:
                    if s.recv(1) == b"":
                        closed = time.perf_counter() - t0
                        break
                except BlockingIOError:
                    pass
                except OSError:
                    closed = time.perf_counter() - t0
                    break
                finally:
                    s.setblocking(True)
        print(f"\na client sending 1 byte / 0.1 s was closed after {closed:.2f} s (request_timeout_s 0.5)")
        assert closed is not None and closed < 0.5 + 0.4
        with _proxy(srv) as c:
            assert c.targets_pending() == 0


BOMB = ('<?xml version="1.0"?><!DOCTYPE m [<!ENTITY a "aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa">'
        '<!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;"><!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;">'
        '<!ENTITY d "&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;"><!ENTITY e "&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;">]>'
        '<methodCall><methodName>report_result</methodName><params><param><value><int>1</int></value></param>'
        '<param><value><string>&e;&e;&e;&e;&e;&e;</string></value></param></params></methodCall>')


def test_entity_bomb_refused_and_every_answer_is_bounded(server):
    t = server.queue.offer([0.4, 0.0, 0.4], [1, 0, 0])
    body = BOMB.encode()
    req = (f"POST /RPC2 HTTP/1.1\r\nHost: x\r\nContent-Length: {len(body)}\r\n\r\n").encode() + body
    resp = _raw(server, req)
    assert len(resp) <= 2 * len(req) + 4096
    with pytest.raises(xmlrpc.client.Fault) as exc:
        xmlrpc.client.loads(resp.partition(b"\r\n\r\n")[2])
    assert exc.value.faultCode == robot.FAULT_BAD_REQUEST and "DOCTYPE" in exc.value.faultString
    long = "x" * 6000
    calls = [("get_next_target_id",), ("get_approach_pose", t.id), ("get_picking_pose", t.id),
             ("get_next_target",), ("get_next_pose",), ("get_last_target_id",), ("targets_pending",),
             ("report_result", t.id, long), ("report_result", long, "picked"), ("release_target", long),
             ("release_target", t.id), ("get_picking_pose", 10**9), ("system.listMethods",), (long,),
             ("get_next_pose", long, long)]
    worst = 0.0
    for method, *args in calls:
        req = _call_bytes(method, *args)
        resp = _raw(server, req)
        assert resp.startswith(b"HTTP/1.1 200"), resp[:60]
        assert len(resp) <= 2 * len(req) + 4096, (method, len(req), len(resp))
        worst = max(worst, (len(resp) - 2 * len(req)))
    print(f"\nresponse bytes - 2 x request bytes: at most {worst:.0f} over {len(calls)} calls (bound 4096)")


def test_faults_name_no_python_internals_and_doubles_have_no_exponent(server, monkeypatch):
    def boom():
        raise RuntimeError("secret internals")

    monkeypatch.setitem(server._api, "targets_pending", boom)
    c = _proxy(server)
    with pytest.raises(xmlrpc.client.Fault) as exc:
        c.targets_pending()
    assert exc.value.faultCode == robot.FAULT_INTERNAL and "RuntimeError" not in exc.value.faultString
    with pytest.raises(xmlrpc.client.Fault) as exc:
        c.no_such_method()
    assert exc.value.faultCode == robot.FAULT_UNKNOWN_METHOD
    # a straight-down approach has rotation components of ~1e-17: written as plain decimals
    t = server.queue.offer([0.4, 0.0, 0.4], [0, 0, -1])
    req = _call_bytes("get_next_target")
    body = _raw(server, req).partition(b"\r\n\r\n")[2]
    doubles = re.findall(rb"<double>([^<]*)</double>", body)
    assert doubles and not any(b"e" in d.lower() for d in doubles)
    got = xmlrpc.client.loads(body)[0][0]
    assert got["id"] == t.id and np.allclose(list(got["picking"].values()), t.picking, atol=0)
    c("close")()


def test_external_entities_refused_and_faults_echo_no_addresses(server):
    """defusedxml's parser refuses a DTD / external entity; a fault echoing a caller's value
    (a DateTime's repr holds its address) names no ``0x...`` and stays bounded."""
    xxe = (b'<?xml version="1.0"?><!DOCTYPE m [<!ENTITY x SYSTEM "file:///etc/passwd">]>'
           b"<methodCall><methodName>&x;</methodName></methodCall>")
    for body in (xxe, b'<?xml version="1.0"?><!DOCTYPE m SYSTEM "http://127.0.0.1:9/x.dtd">'
                      b"<methodCall><methodName>targets_pending</methodName></methodCall>"):
        req = (f"POST /RPC2 HTTP/1.1\r\nHost: x\r\nContent-Length: {len(body)}\r\n\r\n").encode() + body
        with pytest.raises(xmlrpc.client.Fault) as exc:
            xmlrpc.client.loads(_raw(server, req).partition(b"\r\n\r\n")[2])
        assert exc.value.faultCode == robot.FAULT_BAD_REQUEST and "DOCTYPE" in exc.value.faultString
    c = _proxy(server)
    stamp = xmlrpc.client.DateTime("20240102T03:04:05")
    assert " at 0x" in repr(stamp)
    try:
        for call in (lambda: c.get_picking_pose(stamp), lambda: c.report_result(1, stamp),
                     lambda: c.release_target([stamp] * 50)):
            with pytest.raises(xmlrpc.client.Fault) as exc:
                call()
            text = exc.value.faultString
            assert exc.value.faultCode == robot.FAULT_BAD_ARGUMENTS
            assert not re.search(r"0x[0-9a-f]{4,}", text, re.I) and "DateTime" in text and len(text) <= 200, text
    finally:
        c("close")()


def test_server_pool_is_bounded_and_ends_with_the_server():
    cfg = _cfg(max_connections=3)
    srv = robot.TargetServer.from_config(robot.TargetQueue.from_config(cfg), cfg).start()
    prefix = f"lab.robot:{srv.port}_"

    def workers():
        return [th for th in threading.enumerate() if th.name.startswith(prefix)]

    clients = [_proxy(srv) for _ in range(4)]           # keep-alive: each holds a connection
    try:
        for _ in range(3):
            assert [c.targets_pending() for c in clients[:3]] == [0, 0, 0]
        assert 1 <= len(workers()) <= 3
        with pytest.raises(xmlrpc.client.ProtocolError) as exc:
            clients[3].targets_pending()               # a 4th connection: over the cap
        assert exc.value.errcode == 503
    finally:
        srv.stop()                                      # with the 3 connections still open
        for c in clients:
            c("close")()
    deadline = time.monotonic() + 3
    while workers() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert workers() == []


def test_ipv6_loopback_binds():
    if not socket.has_ipv6:
        pytest.skip("no IPv6 in this Python")
    cfg = _cfg(host="::1")
    try:
        srv = robot.TargetServer.from_config(robot.TargetQueue.from_config(cfg), cfg)
    except ValueError as exc:
        pytest.skip(f"no ::1 on this machine ({exc})")
    with srv:
        assert srv.url.startswith("http://[::1]:")
        with xmlrpc.client.ServerProxy(srv.url) as c:
            assert c.targets_pending() == 0


def test_cli_port_errors_are_one_line(tmp_path, capsys):
    from lab.__main__ import main

    import yaml

    frames = _write_frames(tmp_path / "frames")
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    try:
        for port, host, msg in ((29999, "127.0.0.1", "controller's own ports"),
                                (30002, "127.0.0.1", "controller's own ports"), (70000, "127.0.0.1", "out of range"),
                                (busy.getsockname()[1], "127.0.0.1", "in use"),
                                (0, "256.1.1.1", "not an address of this machine")):
            p = tmp_path / "params.yaml"
            p.write_text(yaml.safe_dump({"robot": {**PARAMS, "frames": str(frames), "port": port, "host": host,
                                                   "log": str(tmp_path / "log.jsonl")}}))
            assert main(["serve", "--params", str(p), "--max-seconds", "1"]) == 1
            err = capsys.readouterr().err.strip()
            assert err.startswith("serve: ") and msg in err and "\n" not in err and "Traceback" not in err, err
            assert not (tmp_path / "log.jsonl").exists()     # bad input writes nothing
    finally:
        busy.close()


def test_sigterm_flushes_the_log_and_prints_the_summary(tmp_path):
    import yaml

    frames = _write_frames(tmp_path / "frames")
    log = tmp_path / "pick_log.jsonl"
    p = tmp_path / "params.yaml"
    p.write_text(yaml.safe_dump({"robot": {**PARAMS, "frames": str(frames), "log": str(log)}}))
    proc = subprocess.Popen([sys.executable, "-m", "lab", "serve", "--params", str(p)], cwd=tmp_path, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = None
        deadline = time.monotonic() + 30
        while port is None and time.monotonic() < deadline:
            line = proc.stderr.readline()
            m = re.search(r"picking loop done", line)
            if m:
                port = True
        assert port, "server did not start"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=5)
    assert proc.returncode == 0, err[-500:]
    summary = json.loads(out.split("serve: summary ", 1)[1])
    assert summary["stopped"].startswith("interrupted") and summary["pending"] == 4
    events = _log_events(log)
    assert events[-1]["e"] == "stop" and events[-1]["summary"] == summary


# --------------------------------------------------------------------------- depth and duplicates


def test_depth_needs_min_valid_px_and_same_frame_berries_never_merge(tmp_path):
    depth = np.zeros((480, 640), np.uint16)
    depth[198:203, 298:318] = 300          # berries A (u 300) and B (u 315): 25 of 25 valid each
    depth[300:302, 100:102] = 280          # berry C: 4 of 25 valid
    cam = CameraModel.from_params(CAM)
    insts = [robot.Instance((300.0, 200.0)), robot.Instance((315.0, 200.0)), robot.Instance((100.0, 300.0))]
    cfg = _cfg(min_valid_px=13)
    cands = robot.frame_targets(np.zeros((480, 640, 3), np.uint8), depth, cam, detector=lambda f: insts,
                                T_base_cam=_rig(), cfg=cfg, stem="s0")
    assert [c.is_target for c in cands] == [True, True, False]
    assert cands[0].depth_px == 25 and cands[2].depth_px == 4
    assert "depth from 4 of 25 pixels" in cands[2].skip and "min_valid_px 13" in cands[2].skip
    # A and B 7 mm apart at 0.3 m: closer than duplicate_distance_m 0.02, but two berries of one frame
    assert np.linalg.norm(np.subtract(cands[0].position, cands[1].position)) < cfg.duplicate_distance_m
    q = robot.TargetQueue.from_config(cfg)
    frame = robot.Frame("s0", np.zeros((480, 640, 3), np.uint8), depth, tmp_path / "s0_rgb.png")
    frame1 = robot.Frame("s1", frame.rgb, depth, tmp_path / "s1_rgb.png")
    counts = robot.fill_queue(q, [frame, frame1], lambda f: insts, cam, _rig(), cfg=cfg, progress=False)
    # same frame: A and B both queued; the next frame: both duplicates; C skipped with its reason
    assert counts["queued"] == 2 and counts["duplicates"] == 2 and counts["rejected"] == 2
    assert all("min_valid_px" in r.reason for r in q.rejected)
    served = []
    while (t := q.claim()) is not None:
        served.append(t)
    assert all(t.frame == "s0" for t in served)
    # the fixture frames: every target's depth from >= min_valid_px pixels, holes skipped
    det = robot.AnnotationDetector()
    for f in robot.iter_frames(_write_frames(tmp_path / "frames"), camera=cam):
        got = robot.frame_targets(f.rgb, f.depth, cam, detector=lambda _f, f=f: det(f), T_base_cam=_rig(),
                                  cfg=cfg, stem=f.stem)
        assert all(c.depth_px >= cfg.min_valid_px for c in got if c.is_target)
    with pytest.raises(ValueError, match="min_valid_px 30 must be 1..25"):
        robot.frame_targets(frame.rgb, depth, cam, detector=lambda f: insts, T_base_cam=_rig(),
                            cfg=_cfg(min_valid_px=30))


def test_params_yaml_has_the_fault_keys():
    cfg = load_config(robot.RobotConfig, None, section="robot")
    assert cfg.lease_s > 0 and cfg.max_connections >= 64 and cfg.min_valid_px >= 1 and cfg.log.endswith(".jsonl")
    assert cfg.request_timeout_s < cfg.connection_timeout_s
    assert robot.LISTEN_BACKLOG >= 128


def test_urscript_globals_top_level_whole_path_checked():
    script = (ROOT / "robot" / "pick_strawberries.script").read_text()
    code = [ln for ln in script.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    top = {m.group(1) for ln in code if (m := re.match(r"([A-Z_]+)\s*=", ln))}
    used = set(re.findall(r"\b([A-Z][A-Z_]{2,})\b", "\n".join(code)))
    assert {"GRIP_WAIT", "SERVER_URL", "TRANSIT_V", "APPROACH_V"} <= top and used <= top, used - top
    assert not any(re.match(r"\s+[A-Z_]+\s*=", ln) for ln in code)   # no setting assigned in a function
    cycle = script[script.index("def pick_strawberries():"):]
    first_move = cycle.index("movel(")
    for pose in set(re.findall(r"movel\((\w+)", cycle)):
        assert f"is_within_safety_limits({pose})" in cycle[:first_move], pose
    assert "grasp_detected()" in cycle and 'rpc_factory("xmlrpc", SERVER_URL)' in cycle.split("while True:")[1]
    assert "is_empty_pose(" in cycle[:first_move] and "How it was checked" in script


# --------------------------------------------------------------------------- exactly once (issue 23)


def _offer_grid(q, n, prefix="f"):
    for i in range(n):
        q.offer([0.35 + 0.03 * (i % 10), -0.2 + 0.03 * (i // 10), 0.4], [1, 0, 0], source=f"{prefix}{i}#0",
                frame=f"{prefix}{i}")


def _plain_proxy(srv):
    # the stdlib transport as a robot program uses it: keep-alive, its automatic retry after a drop
    return xmlrpc.client.ServerProxy(srv.url + "/RPC2")


def test_slow_handler_runs_once_and_a_dropped_answer_is_replayed_not_rerun(monkeypatch):
    """A 1 s handler under a 0.5 s deadline: answered, executed once. An answer lost with its
    connection: the stdlib client retries by itself and gets the first answer again."""
    cfg = _cfg(request_timeout_s=0.5, connection_timeout_s=5.0)
    q = robot.TargetQueue.from_config(cfg)
    _offer_grid(q, 6)
    runs = {"claim": 0, "report": 0}
    claim, report = q.claim, q.report

    def slow_claim(**kw):
        runs["claim"] += 1
        time.sleep(1.0)
        return claim(**kw)

    def slow_report(*a, **kw):
        runs["report"] += 1
        time.sleep(1.0)
        return report(*a, **kw)

    monkeypatch.setattr(q, "claim", slow_claim)
    monkeypatch.setattr(q, "report", slow_report)
    with robot.TargetServer.from_config(q, cfg) as srv, _plain_proxy(srv) as c:
        tid = c.get_next_target_id()
        assert c.report_result(tid, "picked") is True
        pose = c.get_next_pose()
        assert pose != robot.P2_EMPTY_POSE
        assert runs == {"claim": 2, "report": 1} and srv.replays == 0
        monkeypatch.setattr(q, "claim", claim)
        monkeypatch.setattr(q, "report", report)

        # now the first answer of each call is lost on the wire (the connection drops)
        dropped = []
        end_headers = robot.server._Handler.end_headers

        def drop_first(handler):
            if b" 200 " in b"".join(handler._headers_buffer) and not dropped:
                dropped.append(1)
                handler.connection.shutdown(socket.SHUT_RDWR)
                raise BrokenPipeError("dropped by the test")
            end_headers(handler)

        monkeypatch.setattr(robot.server._Handler, "end_headers", drop_first)
        served_before = len(q.served)
        tid2 = c.get_next_target_id()                # executed once, answered on the retry
        assert dropped and len(q.served) == served_before + 1 and q.served[-1] == tid2 and srv.replays == 1
        dropped.clear()
        assert c.report_result(tid2, "picked") is True   # a re-run would answer fault 3 "already reported"
        assert srv.replays == 2 and q.results[tid2] == "picked"
        dropped.clear()
        pose2 = c.get_next_pose()                    # P2: the retry's connection gets the target
        assert srv.replays == 3 and pose2 != pose and len(q.served) == served_before + 2
        assert c.get_last_target_id() == q.served[-1]   # owned by the connection that received it
        left = []
        while (p := c.get_next_pose()) != robot.P2_EMPTY_POSE:
            left.append(p)
    # 6 berries: 2 picked, 2 + len(left) by P2, each once, none in flight or lost
    assert len(left) == 2 and q.pending() == 0 and q.in_flight() == 0
    assert sorted(Counter(q.results.values()).items()) == [("picked", 2), ("served", 4)]


def _short_run(path, clock):
    """A run touching every kind of record: claims, a report, a lease expiry, a release."""
    with robot.PickLog(path, frames="K", model="m") as log:
        q = _queue(clock, log=log, lease_s=10.0)
        _offer_grid(q, 4)
        a, b, c = q.claim(client="r"), q.claim(client="r"), q.claim(client="r")
        q.report(a.id, "picked")
        clock.t = 11.0                                # b and c: leases out, requeued
        q.pending()
        b2 = q.claim(client="r")
        q.release(b2.id, client="r")
        q.reject("f9#0", "depth from 3 of 25 pixels")
        q.report(q.claim(client="r").id, "failed")
        q.claim(client="r")                           # in flight when the server dies


def _drain_after_restart(path):
    clock = _Clock()
    with robot.PickLog(path, frames="K", model="m") as log:
        q = _queue(clock, log=log, lease_s=10.0)
        _offer_grid(q, 4)                             # the loop offers the same berries again
        clock.t = 1e6                                 # held leases from the dead run run out
        while (t := q.claim(client="r")) is not None:
            q.report(t.id, "picked")


def test_a_kill_at_every_record_boundary_loses_no_berry(tmp_path):
    full = tmp_path / "full.jsonl"
    _short_run(full, _Clock())
    data = full.read_bytes()
    ends = [i + 1 for i, b in enumerate(data) if b == ord("\n")]
    cuts = [0] + ends + [e - 5 for e in ends]          # every boundary, and torn writes inside a record
    assert any('"e":"release"' in s and '"target"' in s for s in data.decode().splitlines())
    for cut in sorted(set(cuts)):
        path = tmp_path / f"cut{cut}.jsonl"
        path.write_bytes(data[:cut])
        _drain_after_restart(path)
        events = _log_events(path)
        source = {e["id"]: e["source"] for e in _target_events(events)}
        done = Counter(source[e["id"]] for e in events if e["e"] == "report")
        assert set(done) == {f"f{i}#0" for i in range(4)}, (cut, done)        # none lost
        assert max(done.values()) == 1, (cut, done)                           # none done twice
    print(f"\n{len(set(cuts))} kills (every record boundary and inside each record): 0 berries lost")


def test_two_p2_clients_on_one_host_and_a_p2_restart_pick_each_berry_once():
    cfg = _cfg(lease_s=0.6)
    q = robot.TargetQueue.from_config(cfg)
    _offer_grid(q, 8)
    with robot.TargetServer.from_config(q, cfg) as srv:
        got = {"a": [], "b": [], "a2": []}
        a, b = _plain_proxy(srv), _plain_proxy(srv)
        got["a"].append(tuple(a.get_next_pose()))
        got["b"].append(tuple(b.get_next_pose()))
        got["b"].append(tuple(b.get_next_pose()))     # closes b's first, not a's
        assert q.in_flight() == 2 and list(q.results.values()) == ["served"]
        a("close")()                                  # a is killed mid-pick: its berry is not picked
        a2 = _plain_proxy(srv)                        # ... and restarted: a new client
        got["a2"].append(tuple(a2.get_next_pose()))
        assert q.in_flight() == 3                     # a's target still leased, not closed by a2

        def drain():                                  # both pick until the queue is empty
            while True:
                pa, pb = tuple(a2.get_next_pose()), tuple(b.get_next_pose())
                got["a2"].append(pa)
                got["b"].append(pb)
                if pa == pb == tuple(robot.P2_EMPTY_POSE):
                    return

        drain()
        assert q.in_flight() == 1 and q.pending() == 0   # only a's, leased to the dead program
        time.sleep(0.7)                               # its lease runs out: back in the queue
        drain()
        b("close")()
        a2("close")()
    empty = tuple(robot.P2_EMPTY_POSE)
    picked = [p for k in ("b", "a2") for p in got[k] if p != empty]    # a's one pose was never picked
    assert len(picked) == len(set(picked)) == 8                         # each berry once, none lost
    assert got["a"][0] in picked and q.pending() == 0 and q.in_flight() == 0
    # a P2 program naming itself: its id is its session, so it may report its own target
    q2 = robot.TargetQueue.from_config(cfg)
    _offer_grid(q2, 2)
    with robot.TargetServer.from_config(q2, cfg) as srv, _plain_proxy(srv) as c, _plain_proxy(srv) as other:
        c.get_next_pose("arm-1")
        tid = c.get_last_target_id("arm-1")
        assert tid > 0 and other.get_last_target_id() == -1
        with pytest.raises(xmlrpc.client.Fault) as exc:
            other.report_result(tid, "picked", "arm-2")
        assert exc.value.faultCode == robot.FAULT_NOT_OWNER
        assert other.report_result(tid, "picked", "arm-1") and q2.results == {tid: "picked"}


def test_targets_belong_to_their_claimant(tmp_path):
    path = tmp_path / "pick_log.jsonl"
    cfg = _cfg()
    with robot.PickLog(path, frames="O", model="m") as log:
        q = robot.TargetQueue.from_config(cfg, log=log)
        _offer_grid(q, 3)
        with robot.TargetServer.from_config(q, cfg) as srv, _proxy(srv) as c:
            s1, s2 = c.hello(), c.hello()
            assert s1 != s2
            t1 = c.get_next_target_id(s1)
            for call in (lambda: c.report_result(t1, "picked", s2), lambda: c.release_target(t1, s2),
                         lambda: c.report_result(t1, "picked")):      # another session, or none
                with pytest.raises(xmlrpc.client.Fault) as exc:
                    call()
                assert exc.value.faultCode == robot.FAULT_NOT_OWNER and "another client" in exc.value.faultString
            assert c.report_result(t1, "picked", s1)
            t2 = c.get_next_target_id(s1)             # held across a restart below
            with pytest.raises(xmlrpc.client.Fault) as exc:
                c.report_result(t2, "picked", "x" * 65)
            assert exc.value.faultCode == robot.FAULT_BAD_ARGUMENTS
    with robot.PickLog(path, frames="O", model="m") as log:
        q = robot.TargetQueue.from_config(cfg, log=log)
        with robot.TargetServer.from_config(q, cfg) as srv, _proxy(srv) as c:
            with pytest.raises(xmlrpc.client.Fault) as exc:
                c.release_target(t2, s2)              # not the holder: stays held
            assert exc.value.faultCode == robot.FAULT_NOT_OWNER and q.pending() == 1
            new = c.release_target(t2, s1)            # the holder gives it back early
            assert new > t2 and q.pending() == 2


def _raw_call(method, *params, big=None):
    """A request as bytes; ``big`` replaces the int 424242 by digits the stdlib client cannot send."""
    body = xmlrpc.client.dumps(params, method).encode()
    if big is not None:
        body = body.replace(b"424242", big.encode())
    return (f"POST /RPC2 HTTP/1.1\r\nHost: x\r\nContent-Length: {len(body)}\r\n\r\n").encode() + body


def test_refused_calls_grow_the_log_by_at_most_300_bytes(tmp_path):
    path = tmp_path / "pick_log.jsonl"
    cfg = _cfg(max_request_bytes=65536)
    with robot.PickLog(path, frames="B", model="m", fsync="clean") as log:
        q = robot.TargetQueue.from_config(cfg, log=log)
        _offer_grid(q, 1)
        with robot.TargetServer.from_config(q, cfg) as srv, _proxy(srv) as c:
            tid = c.get_next_target_id(c.hello())
            calls = [_raw_call("report_result", 424242, "picked", big="9" * 4000),
                     _raw_call("report_result", 424242, "picked", big=str(2**62)),
                     _raw_call("release_target", 2**31 - 1), _raw_call("report_result", tid, "picked", "s" * 64),
                     _raw_call("release_target", tid, "z" * 64), _raw_call("report_result", tid, "picked"),
                     _raw_call("get_picking_pose", 7), _raw_call("report_result", tid, "p" * 5000),
                     _raw_call("get_next_target_id", "q" * 5000), _raw_call("x" * 5000)]
            growth = []
            for req in calls:
                before = path.stat().st_size
                answer = _raw(srv, req)
                body = answer.split(b"\r\n\r\n", 1)[1]
                with pytest.raises(xmlrpc.client.Fault) as exc:
                    xmlrpc.client.loads(body)
                assert len(exc.value.faultString) <= 300, exc.value.faultString[:100]
                growth.append(path.stat().st_size - before)
    print(f"\npick-log growth per refused call: {growth} bytes")
    assert max(growth) <= 300 and sum(g > 0 for g in growth) >= 5


def test_200_idle_keepalive_sockets_do_not_delay_a_robot_call():
    cfg = _cfg(connection_timeout_s=2.0, request_timeout_s=0.5, max_connections=100)
    with robot.TargetServer.from_config(robot.TargetQueue.from_config(cfg), cfg) as srv:
        idle = []
        try:
            for _ in range(200):                       # each made a call and stays open, idle
                s = socket.create_connection((srv.host, srv.port), timeout=5)
                s.sendall(_call_bytes("targets_pending"))
                idle.append((s, _read_response(s)[:12]))
            assert sum(a == b"HTTP/1.1 200" for _, a in idle) >= cfg.max_connections
            time.sleep(cfg.connection_timeout_s / 20 + 0.02)
            assert len(srv._idle_since) >= 90          # the pool is full of idle keep-alive sockets
            t0 = time.perf_counter()
            with _proxy(srv) as c:
                assert c.targets_pending() == 0
            waited = time.perf_counter() - t0
        finally:
            for s, _ in idle:
                s.close()
    evicted = srv.evictions
    cfg2 = _cfg(connection_timeout_s=2.0, request_timeout_s=0.5, max_connections=2)
    with robot.TargetServer.from_config(robot.TargetQueue.from_config(cfg2), cfg2) as srv2:
        with socket.create_connection((srv2.host, srv2.port), timeout=5) as s1, \
                socket.create_connection((srv2.host, srv2.port), timeout=5) as s:   # connect, never send
            t0 = time.perf_counter()
            assert s.recv(1) == b""                    # the pool is full: the silent one goes
            silent = time.perf_counter() - t0
    assert silent < cfg.request_timeout_s + 0.5       # its slot is back after request_timeout_s, not 2 s idle
    print(f"\na robot call with 200 idle keep-alive sockets open: {waited * 1000:.0f} ms "
          f"(connection_timeout_s / 10 = {cfg.connection_timeout_s * 100:.0f} ms), {evicted} evicted; "
          f"a silent socket closed after {silent:.2f} s (request_timeout_s {cfg.request_timeout_s})")
    assert waited < cfg.connection_timeout_s / 10 and evicted >= 1


def _deep_and_duplicate_lengths(server):
    deep = "<value><array><data>" * 1400 + "<value><int>1</int></value>" + "</data></array></value>" * 1400
    body = (f"<?xml version='1.0'?><methodCall><methodName>release_target</methodName><params><param>{deep}"
            "</param></params></methodCall>").encode()
    req = f"POST /RPC2 HTTP/1.1\r\nHost: x\r\nContent-Length: {len(body)}\r\n\r\n".encode() + body
    answer = _raw(server, req)
    assert b"<int>2</int>" in answer and b"faultCode" in answer, answer[-300:]
    body = _call_bytes("targets_pending").split(b"\r\n\r\n", 1)[1]
    req = (f"POST /RPC2 HTTP/1.1\r\nHost: x\r\nContent-Length: {len(body)}\r\nContent-Length: 5\r\n\r\n").encode() + body
    assert _raw(server, req).startswith(b"HTTP/1.1 400")


def test_deep_arguments_duplicate_lengths_and_a_corrupt_frame(tmp_path, caplog):
    cfg = _cfg(max_request_bytes=65536)
    with robot.TargetServer.from_config(robot.TargetQueue.from_config(cfg), cfg) as srv:
        _deep_and_duplicate_lengths(srv)
    frames = _write_frames(tmp_path / "frames")
    bad = sorted(frames.glob("*_rdepth.npy"))[0]
    bad.write_bytes(bad.read_bytes()[:90])            # truncated mid-header
    with caplog.at_level("WARNING", logger="lab.robot.frames"):
        got = [f.stem for f in robot.iter_frames(frames, camera=CameraModel.from_params(CAM))]
    n = len(list(frames.glob("*_rdepth.npy")))
    assert len(got) == n - 1 and bad.name.split("_rdepth")[0] not in got
    assert any(bad.name in r.getMessage() and "skipped" in r.getMessage() for r in caplog.records)


def test_pick_log_fsync_policies_write_whole_lines_and_are_measured(tmp_path):
    from lab.robot.benchmark import pick_log_benchmark

    for policy in ("every", "clean"):
        path = tmp_path / f"{policy}.jsonl"
        with robot.PickLog(path, frames="P", model="m", fsync=policy) as log:
            log.append({"e": "report", "id": 1, "status": "picked"})
        assert [e["e"] for e in _log_events(path)] == ["run", "report"]
    with pytest.raises(ValueError, match="log_fsync must be one of every, clean"):
        robot.PickLog(tmp_path / "x.jsonl", frames="P", model="m", fsync="sometimes")
    q = robot.TargetQueue.from_config(_cfg(log_fsync="clean"))
    with robot.PickLog(tmp_path / "cfg.jsonl", frames="P", model="m") as log:
        q.attach_log(log)                        # the params key reaches the log the loop opened
        assert log.fsync == "clean"
    b = pick_log_benchmark(tmp_path, n=30)
    print(f"\npick log, per record: fsync every {b['every_us']:.0f} us, clean {b['clean_us']:.0f} us (n={b['n']})")
    assert b["n"] == 30 and b["every_us"] > 0 and b["clean_us"] > 0 and not list(tmp_path.glob("pick_log_bench*"))


# --------------------------------------------------------------------------- last double runs and bounds (issue 30 part 4)


def _slow_fsync(monkeypatch, seconds, *, before=None):
    """The pick log's fsync takes ``seconds`` while armed (``armed.append(1)``); ``before``
    runs first (the test drops the connection there)."""
    armed, fsync = [], os.fsync

    def slow(fd):
        if armed:
            armed.clear()
            if before is not None:
                before()
            time.sleep(seconds)
        fsync(fd)

    monkeypatch.setattr(robot.picklog.os, "fsync", slow)
    return armed


def _drop_open_connections(srv):
    for sock in list(srv._open):
        sock.shutdown(socket.SHUT_RDWR)


@contextlib.contextmanager
def _server_dropping_during_fsync(tmp_path, monkeypatch, *, request_timeout_s: float, n_targets: int):
    """A server on a fresh fsynced pick log with ``n_targets`` queued, whose every armed fsync takes 1 s and
    first drops the open connections: yields (queue, server, plain proxy, the list that arms the next fsync)."""
    cfg = _cfg(request_timeout_s=request_timeout_s)
    holder = {}
    armed = _slow_fsync(monkeypatch, 1.0, before=lambda: _drop_open_connections(holder["srv"]))
    with robot.PickLog(tmp_path / "log.jsonl", frames="R", model="m", fsync="every") as log:
        q = robot.TargetQueue.from_config(cfg, log=log)
        _offer_grid(q, n_targets)
        with robot.TargetServer.from_config(q, cfg) as srv, _plain_proxy(srv) as c:
            holder["srv"] = srv
            yield q, srv, c, armed


def test_a_retry_during_a_1s_fsync_waits_for_the_first_answer_and_runs_once(tmp_path, monkeypatch):
    """The connection drops while the claim's record is fsynced (1 s): the stdlib client
    retries at once on a new connection, which waits for the first call's answer (never
    written: its connection is gone) and gets it; the claim ran once."""
    with _server_dropping_during_fsync(tmp_path, monkeypatch, request_timeout_s=3.0, n_targets=4) as (q, srv, c, armed):
        runs = []
        claim = q.claim
        monkeypatch.setattr(q, "claim", lambda **kw: runs.append(kw["via"]) or claim(**kw))
        for call in (c.get_next_target_id, c.get_next_pose):
            armed.append(1)
            t0 = time.perf_counter()
            answer = call()
            waited = time.perf_counter() - t0
            assert not armed and waited >= 1.0
        tid, pose = q.served[0], answer
        assert runs == ["get_next_target_id", "get_next_pose"] and list(q.served) == [tid, tid + 1]
        assert srv.replays == 2 and pose != robot.P2_EMPTY_POSE
        assert c.get_last_target_id() == tid + 1            # P2's target moved to the retry's connection
        armed.append(1)                                     # a report's record, the same way
        assert c.report_result(tid, "picked") is True and srv.replays == 3 and q.results[tid] == "picked"
    print(f"\nretry during a 1 s fsync: {len(runs)} calls run once each, {srv.replays} answers replayed")


def test_a_retry_whose_first_call_outlasts_the_wait_gets_a_fault_not_a_second_run(tmp_path, monkeypatch):
    with _server_dropping_during_fsync(tmp_path, monkeypatch, request_timeout_s=0.3, n_targets=2) as (q, srv, c, armed):
        armed.append(1)
        with pytest.raises(xmlrpc.client.Fault) as exc:
            c.get_next_target_id()
        assert exc.value.faultCode == robot.FAULT_BUSY and "still running" in exc.value.faultString
        time.sleep(1.0)
        assert len(q.served) == 1 and q.in_flight() == 1     # run once; its lease brings it back if unused


def test_two_p2_programs_on_one_host_without_client_id_one_dropping_pick_every_berry_once(monkeypatch):
    """A's answer is lost (A closed before it was written); B, on its own connection, sends
    the same body: B gets a berry of its own, not A's answer; A's retry on a fresh
    connection gets A's answer. Then both drain the queue: every berry once."""
    cfg = _cfg(lease_s=30.0)
    q = robot.TargetQueue.from_config(cfg)
    _offer_grid(q, 10)
    claim, slow = q.claim, []

    def maybe_slow(**kw):
        if slow:
            slow.clear()
            time.sleep(0.3)                        # A closes meanwhile
        return claim(**kw)

    monkeypatch.setattr(q, "claim", maybe_slow)
    empty = tuple(robot.P2_EMPTY_POSE)
    with robot.TargetServer.from_config(q, cfg) as srv, _plain_proxy(srv) as b:
        got = {"a": [], "b": [tuple(b.get_next_pose())]}
        a = _plain_proxy(srv)
        got["a"].append(tuple(a.get_next_pose()))
        a("close")()
        slow.append(1)
        with socket.create_connection(("127.0.0.1", srv.port)) as raw:   # A's next call; A dies
            raw.sendall(_raw_call("get_next_pose"))
        deadline = time.monotonic() + 5
        while len(q.served) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.1)
        lost_id = q.served[-1]
        got["b"].append(tuple(b.get_next_pose()))            # the same body, B's connection: not A's answer
        assert srv.replays == 0 and len(q.served) == 4 and b.get_last_target_id() == q.served[-1]
        with _plain_proxy(srv) as a2:                         # A's retry: a fresh connection
            got["a"].append(tuple(a2.get_next_pose()))
            assert srv.replays == 1 and a2.get_last_target_id() == lost_id and len(q.served) == 4
            while True:
                pa, pb = tuple(a2.get_next_pose()), tuple(b.get_next_pose())
                got["a"].append(pa)
                got["b"].append(pb)
                if pa == pb == empty:
                    break
    picked = [p for k in ("a", "b") for p in got[k] if p != empty]
    assert len(picked) == len(set(picked)) == 10                    # each berry once, none lost
    assert q.pending() == 0 and q.in_flight() == 1                  # A's first: leased to the dead program


class _FromAddress(xmlrpc.client.Transport):
    """The stdlib transport, its connections from a chosen loopback address."""

    def __init__(self, source):
        super().__init__()
        self.source = source

    def make_connection(self, host):
        conn = super().make_connection(host)
        conn.source_address = (self.source, 0)
        return conn


def test_only_issued_sessions_are_accepted_and_pose_calls_check_the_owner():
    cfg = _cfg()
    q = robot.TargetQueue.from_config(cfg)
    _offer_grid(q, 4)
    with robot.TargetServer.from_config(q, cfg) as srv, _plain_proxy(srv) as c, \
            xmlrpc.client.ServerProxy(srv.url + "/RPC2", transport=_FromAddress("127.0.0.2")) as far:
        for call in (lambda: c.get_next_target_id("r1-guessed"), lambda: c.report_result(1, "picked", "r1-guessed"),
                     lambda: c.get_picking_pose(1, "made-up")):
            with pytest.raises(xmlrpc.client.Fault) as exc:
                call()
            assert exc.value.faultCode == robot.FAULT_NOT_OWNER and "not issued by this server's hello()" in \
                exc.value.faultString
        assert q.in_flight() == 0
        # a P2 name is its host's: another host naming it is refused
        c.get_next_pose("arm-1")
        tid = c.get_last_target_id("arm-1")
        with pytest.raises(xmlrpc.client.Fault) as exc:
            far.report_result(tid, "picked", "arm-1")
        assert exc.value.faultCode == robot.FAULT_NOT_OWNER and "unknown session" in exc.value.faultString
        assert far.get_last_target_id("arm-1") == -1
        # a session of hello() is the program's on any address; the pose calls check the owner
        s1, s2 = c.hello(), c.hello()
        t1 = c.get_next_target_id(s1)
        for pose_call in (far.get_picking_pose, far.get_approach_pose, c.get_picking_pose):
            for args in ((t1,), (t1, s2)):
                with pytest.raises(xmlrpc.client.Fault) as exc:
                    pose_call(*args)
                assert exc.value.faultCode == robot.FAULT_NOT_OWNER
        assert far.get_picking_pose(t1, s1) == c.get_picking_pose(t1, s1)
        t2 = c.get_next_target_id()                              # owned by the address 127.0.0.1
        assert c.get_approach_pose(t2)["z"] > 0
        with pytest.raises(xmlrpc.client.Fault) as exc:
            far.get_approach_pose(t2)
        assert exc.value.faultCode == robot.FAULT_NOT_OWNER
        assert far.report_result(t1, "picked", s1) and c.report_result(tid, "picked", "arm-1")


def test_sessions_survive_a_restart_through_the_pick_log(tmp_path):
    cfg = _cfg()
    path = tmp_path / "log.jsonl"
    with robot.PickLog(path, frames="S", model="m") as log:
        q = robot.TargetQueue.from_config(cfg, log=log)
        _offer_grid(q, 3)
        with robot.TargetServer.from_config(q, cfg) as srv, _plain_proxy(srv) as c:
            s = c.hello()
            c.report_result(c.get_next_target_id(s), "picked", s)
    with robot.PickLog(path, frames="S", model="m") as log:
        q = robot.TargetQueue.from_config(cfg, log=log)
        with robot.TargetServer.from_config(q, cfg) as srv, _plain_proxy(srv) as c:
            tid = c.get_next_target_id(s)                        # the program goes on with its session
            assert tid > 0 and c.report_result(tid, "picked", s)


def _dispatch(srv, body: bytes, port: int) -> bytes:
    """One call through the server in this thread, as a connection from 127.0.0.1:``port``."""
    tls = srv._tls
    tls.client, tls.port, tls.answer, tls.fresh = "127.0.0.1", port, None, False
    answer = srv._marshaled_dispatch(body)
    srv._memory.answered(tls.answer, delivered=True)
    return answer


def test_100000_targets_keep_the_servers_memory_flat():
    """A long shift in-process: 100,000 targets offered, claimed (P2, sessions, addresses),
    reported, released, expired and refused through one server; every per-target structure
    and the traced memory stay flat (within 10 %) from warm-up to the end."""
    import logging
    import tracemalloc

    logging.disable(logging.WARNING)   # 100,000 refusals logged (and kept by pytest) would be the growth measured
    clock = _Clock()
    cfg = _cfg(lease_s=5.0)
    q = robot.TargetQueue(robot.Envelope.from_config(cfg.envelope), approach_offset_m=0.08,
                          duplicate_distance_m=0.001, lease_s=5.0, clock=clock)
    n, warm = 100_000, 20_000
    srv = robot.TargetServer.from_config(q, cfg)   # never started: called in this thread
    try:
        session = srv.hello()
        pose_call = xmlrpc.client.dumps((), "get_next_pose").encode()
        sizes, mem = {}, {}
        tracemalloc.start()
        t0 = time.perf_counter()
        for i in range(n):
            # a fresh position each time: 5 mm apart in a 40 x 40 x 40 grid cycling (a berry seen
            # again after 64,000 others is long gone from the duplicate window)
            k = i % 64_000
            q.offer([0.30 + 0.005 * (k % 40), -0.10 + 0.005 * (k // 40 % 40), 0.30 + 0.005 * (k // 1600)],
                    [1, 0, 0], source=f"f{i}#0", frame=f"f{i}")
            m = i % 5
            if m == 0:                                   # P2: each call closes the previous
                _dispatch(srv, pose_call, 40_000 + i % 50)
            elif m == 1:
                srv._tls.client, srv._tls.port = "127.0.0.1", 1
                tid = srv.get_next_target_id(session)
                srv.report_result(tid, "picked", session)
            elif m == 2:
                srv._tls.client = "127.0.0.1"
                tid = srv.get_next_target_id()
                srv.release_target(tid)
                srv.report_result(srv.get_next_target_id(), "failed")
            elif m == 3:
                srv._tls.client = f"127.0.0.{2 + i % 200}"
                srv.get_next_target_id()                 # never reported: its lease runs out
                clock.t += 0.3
                if (tid := srv.get_next_target_id()) > 0:   # and picks one: the returned ones are drained
                    srv.report_result(tid, "failed")
            else:
                q.reject(f"f{i}#1", "depth from 3 of 25 pixels")
                srv._tls.client = "127.0.0.1"
                t = srv.get_next_target(session)
                for bad in (10**9 + i, t["id"]):          # unknown, or not the caller's
                    with pytest.raises(xmlrpc.client.Fault):
                        srv.report_result(bad, "picked")
                srv.report_result(t["id"], "skipped", session)
            if i + 1 in (warm, n):
                clock.t += 10.0
                q.pending()                              # every lease out
                sizes[i + 1] = {**q.sizes(), "answers": len(srv._memory)}
                mem[i + 1] = tracemalloc.get_traced_memory()[0]
        elapsed = time.perf_counter() - t0
        tracemalloc.stop()
    finally:
        logging.disable(logging.NOTSET)
        srv.server_close()
    summary = q.summary()
    print(f"\n{n} targets in {elapsed:.1f} s: traced memory {mem[warm] / 1e6:.2f} MB after {warm}, "
          f"{mem[n] / 1e6:.2f} MB after {n}; sizes {sizes[n]}")
    assert summary["served"] >= n and summary["results"]["picked"] == n // 5 and summary["pending"] <= 100
    assert mem[n] <= 1.10 * mem[warm], (mem, sizes)
    for name, size in sizes[n].items():
        assert size <= max(1.10 * sizes[warm][name], 64), (name, sizes)


def test_one_server_per_pick_log_and_a_write_of_0_bytes_raises(tmp_path, monkeypatch):
    path = tmp_path / "pick_log.jsonl"
    monkeypatch.setattr(robot.picklog, "LOCK_WAIT_S", 0.1)
    with robot.PickLog(path, frames="L", model="m") as log:
        with pytest.raises(OSError, match="in use by another server") as exc:
            robot.PickLog(path, frames="L", model="m")
        assert str(path) in str(exc.value)
        size, write, calls = path.stat().st_size, os.write, []

        def half_then_nothing(fd, data):
            calls.append(len(data))
            return write(fd, data[:5]) if len(calls) == 1 else 0

        monkeypatch.setattr(robot.picklog.os, "write", half_then_nothing)
        with pytest.raises(OSError, match="cannot append") as exc:
            log.append({"e": "reject", "source": "f1#0", "reason": "x"})
        assert str(path) in str(exc.value) and len(calls) == 2 and path.stat().st_size == size   # no half line
        monkeypatch.setattr(robot.picklog.os, "write", write)
        log.append({"e": "reject", "source": "f1#0", "reason": "x"})
    with robot.PickLog(path, frames="L", model="m") as log:     # the lock went with the close
        assert log.run == 2
