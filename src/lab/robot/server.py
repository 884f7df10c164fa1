"""The XML-RPC target server: threaded, HTTP/1.1 keep-alive, bounded requests, whitelisted
methods (see :data:`METHODS`); faults ``FAULT_*`` for bad calls, HTTP 413 for oversized bodies.
"""

from __future__ import annotations

import inspect
import logging
import threading
import xmlrpc.client
from socketserver import ThreadingMixIn
from typing import Callable, Optional
from xmlrpc.server import SimpleXMLRPCRequestHandler, SimpleXMLRPCServer

from .config import RobotConfig
from .geometry import EMPTY_POSE, pose_struct
from .queue import RESULT_STATUSES, Target, TargetQueue

__all__ = [
    "RESERVED_PORTS",
    "METHODS",
    "FAULT_UNKNOWN_METHOD",
    "FAULT_BAD_ARGUMENTS",
    "FAULT_UNKNOWN_TARGET",
    "TargetServer",
]

log = logging.getLogger(__name__)

#: the UR controller's own ports (dashboard, primary/secondary/real-time, RTDE)
RESERVED_PORTS: frozenset[int] = frozenset({29999, 30001, 30002, 30003, 30004})

FAULT_UNKNOWN_METHOD = 1
FAULT_BAD_ARGUMENTS = 2
FAULT_UNKNOWN_TARGET = 3

#: the XML-RPC method names a client may call
METHODS: tuple[str, ...] = ("get_next_pose", "get_next_target", "get_next_target_id", "get_approach_pose",
                            "get_picking_pose", "report_result", "targets_pending", "system.listMethods")


class _Handler(SimpleXMLRPCRequestHandler):
    protocol_version = "HTTP/1.1"   # keep-alive, as the UR controller (and P2) use
    rpc_paths = ("/", "/RPC2")
    _DRAIN_LIMIT = 8 * 1024 * 1024  # read and drop at most this much of an oversized body

    def setup(self):
        self.timeout = self.server.connection_timeout_s
        super().setup()

    def _refuse(self, code: int, message: str) -> None:
        body = message.encode()
        self.close_connection = True
        self.send_response(code, message)
        self.send_header("Content-Type", "text/plain")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Connection", "close")
        self.end_headers()
        self.wfile.write(body)
        log.warning("refused request from %s: %d %s", self.client_address[0], code, message)

    def do_POST(self):
        limit = self.server.max_request_bytes
        if self.headers.get("transfer-encoding"):
            self._refuse(411, "chunked requests are not accepted; send Content-Length")
            return
        try:
            size = int(self.headers.get("content-length", ""))
        except ValueError:
            self._refuse(411, "Content-Length required")
            return
        if size < 0 or size > limit:
            left = min(max(size, 0), self._DRAIN_LIMIT)
            while left > 0:  # drain so the client can read the answer instead of a reset
                chunk = self.rfile.read(min(left, 65536))
                if not chunk:
                    break
                left -= len(chunk)
            self._refuse(413, f"request body of {size} bytes exceeds the limit of {limit} bytes")
            return
        if not self.is_rpc_path_valid():
            self.rfile.read(size)  # the stdlib answers 404 unread, breaking keep-alive
            self.report_404()
            return
        super().do_POST()

    def decode_request_content(self, data):
        if self.headers.get("content-encoding", "identity").lower() == "gzip":
            try:
                return xmlrpc.client.gzip_decode(data, max_decode=self.server.max_request_bytes)
            except ValueError:
                self._refuse(413, "gzip request body too large or invalid")
                return None
        return super().decode_request_content(data)

    def log_message(self, format, *args):  # noqa: A002 (stdlib signature)
        log.debug("%s - %s", self.client_address[0], format % args)


class TargetServer(ThreadingMixIn, SimpleXMLRPCServer):
    """Threaded XML-RPC server (HTTP/1.1) serving a :class:`TargetQueue`.

    ``port=0`` picks a free port (see :attr:`port`). Refuses :data:`RESERVED_PORTS`.
    Use as a context manager or call :meth:`start` / :meth:`stop`.
    """

    daemon_threads = True
    block_on_close = False
    allow_reuse_address = True

    def __init__(self, queue: TargetQueue, host: str, port: int, *,
                 max_request_bytes: int, connection_timeout_s: float):
        port = int(port)
        if port in RESERVED_PORTS:
            raise ValueError(f"port {port} is one of the UR controller's own ports "
                             f"({', '.join(map(str, sorted(RESERVED_PORTS)))}); choose another (params robot.port)")
        if not 0 <= port <= 65535:
            raise ValueError(f"port {port} out of range")
        if int(max_request_bytes) < 1024:
            raise ValueError("max_request_bytes must be at least 1024")
        self.queue = queue
        self.max_request_bytes = int(max_request_bytes)
        self.connection_timeout_s = float(connection_timeout_s)
        self.calls = 0
        self._calls_lock = threading.Lock()
        self._thread: Optional[threading.Thread] = None
        self._api: dict[str, Callable] = {
            "get_next_pose": self.get_next_pose,
            "get_next_target": self.get_next_target,
            "get_next_target_id": self.get_next_target_id,
            "get_approach_pose": self.get_approach_pose,
            "get_picking_pose": self.get_picking_pose,
            "report_result": self.report_result,
            "targets_pending": self.targets_pending,
            "system.listMethods": self.list_methods,
        }
        self._signatures = {name: inspect.signature(f) for name, f in self._api.items()}
        super().__init__((host, port), requestHandler=_Handler, logRequests=False,
                         allow_none=False, bind_and_activate=True)

    @classmethod
    def from_config(cls, queue: TargetQueue, cfg: RobotConfig) -> "TargetServer":
        """A server for ``queue`` on ``cfg.host:cfg.port`` with its request limits."""
        return cls(queue, cfg.host, cfg.port, max_request_bytes=cfg.max_request_bytes,
                   connection_timeout_s=cfg.connection_timeout_s)

    @property
    def host(self) -> str:
        return self.server_address[0]

    @property
    def port(self) -> int:
        return self.server_address[1]

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    # -- dispatch: whitelist, argument count and types checked before the call
    def _dispatch(self, method, params):
        with self._calls_lock:
            self.calls += 1
        func = self._api.get(method)
        if func is None:
            raise xmlrpc.client.Fault(FAULT_UNKNOWN_METHOD, f'unknown method "{method}" '
                                      f"(have: {', '.join(sorted(self._api))})")
        try:
            self._signatures[method].bind(*params)
        except TypeError as exc:
            raise xmlrpc.client.Fault(FAULT_BAD_ARGUMENTS, f"{method}: {exc}") from None
        return func(*params)

    @staticmethod
    def _check_id(target_id) -> int:
        if type(target_id) is not int:
            raise xmlrpc.client.Fault(FAULT_BAD_ARGUMENTS,
                                      f"target_id must be an integer, got {type(target_id).__name__}")
        return target_id

    def _claimed(self, target_id) -> Target:
        try:
            return self.queue.claimed(self._check_id(target_id))
        except KeyError:
            raise xmlrpc.client.Fault(FAULT_UNKNOWN_TARGET,
                                      f"target {target_id} is not claimed (unknown or already reported)") from None

    def _served(self, t: Optional[Target], how: str) -> None:
        if t is not None:
            p = t.picking
            log.info("served target %d (%s) via %s: picking p[%.4f, %.4f, %.4f, %.4f, %.4f, %.4f] m/rad",
                     t.id, t.source, how, *p)

    # -- the XML-RPC methods
    def get_next_pose(self) -> dict:
        """Next target's picking pose struct (m, rad, base frame); EMPTY_POSE when none."""
        t = self.queue.claim()
        self._served(t, "get_next_pose")
        return pose_struct(t.picking) if t else dict(EMPTY_POSE)

    def get_next_target(self) -> dict:
        """{id, approach, picking, class, score, source}; id -1 and EMPTY_POSE poses when none."""
        t = self.queue.claim()
        self._served(t, "get_next_target")
        if t is None:
            return {"id": -1, "approach": dict(EMPTY_POSE), "picking": dict(EMPTY_POSE),
                    "class": "", "score": 0.0, "source": ""}
        return t.to_struct()

    def get_next_target_id(self) -> int:
        """Claim the next target; its id, or -1 when none is queued."""
        t = self.queue.claim()
        self._served(t, "get_next_target_id")
        return -1 if t is None else t.id

    def get_approach_pose(self, target_id) -> dict:
        return pose_struct(self._claimed(target_id).approach)

    def get_picking_pose(self, target_id) -> dict:
        return pose_struct(self._claimed(target_id).picking)

    def report_result(self, target_id, status) -> bool:
        self._check_id(target_id)
        if not isinstance(status, str) or status not in RESULT_STATUSES:
            raise xmlrpc.client.Fault(FAULT_BAD_ARGUMENTS,
                                      f"status must be one of {', '.join(RESULT_STATUSES)}, got {status!r}")
        try:
            self.queue.report(target_id, status)
        except KeyError:
            raise xmlrpc.client.Fault(FAULT_UNKNOWN_TARGET,
                                      f"target {target_id} is not claimed (unknown or already reported)") from None
        log.info("target %d: %s", target_id, status)
        return True

    def targets_pending(self) -> int:
        return self.queue.pending()

    def list_methods(self) -> list[str]:
        return sorted(self._api)

    # -- lifecycle
    def start(self) -> "TargetServer":
        self._thread = threading.Thread(target=self.serve_forever, kwargs={"poll_interval": 0.1},
                                        name=f"lab.robot:{self.port}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._thread is not None:
            self.shutdown()
            self._thread.join(timeout=5)
            self._thread = None
        self.server_close()

    def __enter__(self) -> "TargetServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
