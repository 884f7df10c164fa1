"""The XML-RPC target server: threaded, HTTP/1.1 keep-alive, strict and bounded.

Whitelisted methods (:data:`METHODS`), faults ``FAULT_*`` of :mod:`lab.robot.protocol`;
HTTP 411 / 413 for bodies without a length or too large, 503 beyond ``max_connections``
open connections (served by a :class:`concurrent.futures.ThreadPoolExecutor` of as many
workers). A connection idle for ``connection_timeout_s`` is closed, and so is one
whose request does not *arrive* (first byte to last) within ``request_timeout_s`` -- a
client dripping one byte a second holds nothing; the handler's work and the answer are not
cut (cutting them made the stdlib client retry a call already executed). At the cap, a
keep-alive connection idle for ``connection_timeout_s / 20`` or longer is closed to make room
(the oldest first), so idle sockets left by earlier robot cycles cannot lock a robot out;
with the pool over half full, a new connection that sends nothing is closed after
``request_timeout_s``.
Listen backlog :data:`LISTEN_BACKLOG`; IPv4 or IPv6 (``host`` "::1" / "::").

Exactly once: a call that changes the queue (:data:`IDEMPOTENT`) is registered before it
runs and its answer kept until it was written to the socket
(:class:`~lab.robot.answers.AnswerMemory`); a call with the same body from the same address
whose first answer was never written (the stdlib client's automatic retry after a dropped
connection) gets that answer instead of running twice -- also when it arrives while the first
call still runs (a slow fsync): it waits for that answer up to ``request_timeout_s``, and
gets fault :data:`FAULT_BUSY` (never a second run) if the first call is still running then.
An answer counts as not written when its connection fails or its client closed the
connection before it was written.

Identity: ``hello()`` hands out a session id; a claim naming it belongs to that session, and
only a call naming it may report or release the target (else fault :data:`FAULT_NOT_OWNER`).
Only sessions ``hello()`` issued are accepted (those of the pick log's claims too, across a
restart); any other session is fault :data:`FAULT_NOT_OWNER` naming it. A claim without one
belongs to the client's address. P2's ``get_next_pose(client_id)`` is keyed by ``client_id``
when given (a session of ``hello()``, or a name that then holds on this host only), else by
the connection (address and port): a P2 program keeps one keep-alive connection, and a
restarted one is a new client whose old target comes back when its lease runs out. Its
answer is replayed only on a fresh connection (the stdlib's retry opens one); a connection
that already holds a P2 target never takes another connection's answer or state.
"""

from __future__ import annotations

import errno
import inspect
import re
import logging
import socket
import threading
import time
import xmlrpc.client
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Optional
from xmlrpc.server import SimpleXMLRPCServer

from .answers import AnswerMemory, StillRunning, call_key
from .handler import _Handler
from .config import RobotConfig
from .poses import EMPTY_POSE, P2_EMPTY_POSE, p2_pose, pose_struct
from .protocol import (
    FAULT_BAD_ARGUMENTS,
    FAULT_BAD_REQUEST,
    FAULT_BUSY,
    FAULT_INTERNAL,
    FAULT_NOT_OWNER,
    FAULT_STALE_TARGET,
    FAULT_UNKNOWN_METHOD,
    FAULT_UNKNOWN_TARGET,
    BadRequest,
    dump_response,
    parse_request,
    short,
)
from .queue import RESULT_STATUSES, Target, TargetQueue, TargetRefused

__all__ = [
    "RESERVED_PORTS",
    "METHODS",
    "LISTEN_BACKLOG",
    "FAULT_UNKNOWN_METHOD",
    "FAULT_BAD_ARGUMENTS",
    "FAULT_UNKNOWN_TARGET",
    "FAULT_STALE_TARGET",
    "FAULT_BAD_REQUEST",
    "FAULT_INTERNAL",
    "FAULT_NOT_OWNER",
    "FAULT_BUSY",
    "IDEMPOTENT",
    "TargetServer",
    "check_port",
]

log = logging.getLogger(__name__)

#: the UR controller's own ports (dashboard, primary/secondary/real-time, RTDE)
RESERVED_PORTS: frozenset[int] = frozenset({29999, 30001, 30002, 30003, 30004})

#: listen backlog (the kernel caps it at net.core.somaxconn)
LISTEN_BACKLOG = 1024

#: the XML-RPC method names a client may call
METHODS: tuple[str, ...] = ("get_next_pose", "get_last_target_id", "get_next_target", "get_next_target_id",
                            "get_approach_pose", "get_picking_pose", "report_result", "release_target",
                            "targets_pending", "hello", "system.listMethods")

#: the methods whose answer is replayed, not recomputed, for a retried call (same body, same address)
IDEMPOTENT: frozenset[str] = frozenset({"get_next_pose", "get_next_target", "get_next_target_id", "report_result",
                                        "release_target", "hello"})

_SESSION = re.compile(r"[A-Za-z0-9_.:-]{1,64}")


def check_port(port) -> int:
    """``port`` as an int in 0..65535 and not one of :data:`RESERVED_PORTS`; else ValueError."""
    if type(port) is not int:
        raise ValueError(f"port must be an integer, got {short(port)}")
    if port in RESERVED_PORTS:
        raise ValueError(f"port {port} is one of the UR controller's own ports "
                         f"({', '.join(map(str, sorted(RESERVED_PORTS)))}); choose another (params robot.port)")
    if not 0 <= port <= 65535:
        raise ValueError(f"port {port} out of range 0-65535 (params robot.port)")
    return port


#: a refused connection is read from for at most this long before it is closed
_LINGER_S = 1.0
_MAX_LINGERING = 4096


def _drain(sock) -> bool:
    """Read what a non-blocking socket holds; True once the peer closed (or it failed)."""
    try:
        while True:
            if not sock.recv(65536):
                return True
    except BlockingIOError:
        return False
    except OSError:
        return True


def _busy_answer(message: str) -> bytes:
    body = message.encode()
    return (b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain\r\nConnection: close\r\n"
            b"Content-Length: " + str(len(body)).encode() + b"\r\n\r\n" + body)


class TargetServer(SimpleXMLRPCServer):
    """Threaded XML-RPC server (HTTP/1.1) serving a :class:`TargetQueue`: one pool thread
    per open connection, at most ``max_connections`` (a ``ThreadPoolExecutor`` of that many
    workers; the connections over the cap get HTTP 503 on the accepting thread).

    ``port=0`` picks a free port (see :attr:`port`). Refuses :data:`RESERVED_PORTS`; an
    address that cannot be listened on is a ValueError naming it. Use as a context manager
    or call :meth:`start` / :meth:`stop`.
    """

    allow_reuse_address = True
    request_queue_size = LISTEN_BACKLOG

    def __init__(self, queue: TargetQueue, host: str, port: int, *, max_request_bytes: int,
                 connection_timeout_s: float, request_timeout_s: float, max_connections: int):
        port = check_port(port)
        if int(max_request_bytes) < 1024:
            raise ValueError("max_request_bytes must be at least 1024")
        if not (connection_timeout_s > 0 and request_timeout_s > 0 and int(max_connections) >= 1):
            raise ValueError("connection_timeout_s and request_timeout_s must be > 0, max_connections >= 1")
        self.queue = queue
        self.max_request_bytes = int(max_request_bytes)
        self.connection_timeout_s = float(connection_timeout_s)
        self.request_timeout_s = float(request_timeout_s)
        self.max_connections = int(max_connections)
        self.calls = 0
        self.busy_refusals = 0
        self._calls_lock = threading.Lock()
        self._conn_lock = threading.Lock()
        self._active = 0
        self._lingering: dict[socket.socket, float] = {}   # refused connections -> close time
        self._open: set[socket.socket] = set()          # connections a worker is serving
        self._stopping = False
        self._pool: Optional[ThreadPoolExecutor] = None
        self._deadlines: dict[int, tuple[float, socket.socket]] = {}
        self._tls = threading.local()
        self._idle_since: dict[socket.socket, float] = {}   # keep-alive connections waiting -> since
        self._evicted: set[socket.socket] = set()           # closed to make room: their slot is given away
        self.evictions = 0
        self._memory = AnswerMemory(ttl_s=queue.lease_s, wait_s=self.request_timeout_s)
        self._thread: Optional[threading.Thread] = None
        self._api: dict[str, Callable] = {
            "get_next_pose": self.get_next_pose,
            "get_last_target_id": self.get_last_target_id,
            "get_next_target": self.get_next_target,
            "get_next_target_id": self.get_next_target_id,
            "get_approach_pose": self.get_approach_pose,
            "get_picking_pose": self.get_picking_pose,
            "report_result": self.report_result,
            "release_target": self.release_target,
            "targets_pending": self.targets_pending,
            "hello": self.hello,
            "system.listMethods": self.list_methods,
        }
        self._signatures = {name: inspect.signature(f) for name, f in self._api.items()}
        try:
            family = socket.getaddrinfo(host, port, 0, socket.SOCK_STREAM, 0, socket.AI_PASSIVE)[0][0]
        except (socket.gaierror, UnicodeError) as exc:
            raise ValueError(f"cannot listen on {host!r}: not an address of this machine ({exc}) "
                             "(params robot.host)") from None
        self.address_family = family
        try:
            super().__init__((host, port), requestHandler=_Handler, logRequests=False,
                             allow_none=False, bind_and_activate=True)
        except OSError as exc:
            hint = {errno.EADDRINUSE: "another server on that port? choose another robot.port",
                    errno.EACCES: "ports below 1024 need privileges; choose another robot.port",
                    errno.EADDRNOTAVAIL: "not an address of this machine (params robot.host)"}.get(exc.errno, "")
            raise ValueError(f"cannot listen on {host}:{port}: {exc.strerror or exc}"
                             + (f" ({hint})" if hint else "")) from None

    @classmethod
    def from_config(cls, queue: TargetQueue, cfg: RobotConfig) -> "TargetServer":
        """A server for ``queue`` on ``cfg.host:cfg.port`` with its request and connection limits."""
        return cls(queue, cfg.host, cfg.port, max_request_bytes=cfg.max_request_bytes,
                   connection_timeout_s=cfg.connection_timeout_s, request_timeout_s=cfg.request_timeout_s,
                   max_connections=cfg.max_connections)

    @property
    def replays(self) -> int:
        """Calls answered from :class:`~lab.robot.answers.AnswerMemory` instead of run again."""
        return self._memory.replays

    @property
    def host(self) -> str:
        return self.server_address[0]

    @property
    def port(self) -> int:
        return self.server_address[1]

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"

    # -- connections: a cap, a whole-request deadline, no tracebacks on stderr
    def process_request(self, request, client_address):
        victim = None
        with self._conn_lock:
            stopping = self._stopping
            busy = self._active >= self.max_connections
            if busy and not stopping and self._idle_since:
                victim = min(self._idle_since, key=self._idle_since.__getitem__)
                if time.monotonic() - self._idle_since[victim] >= self.connection_timeout_s / 20:
                    del self._idle_since[victim]    # its slot goes to the newcomer
                    self._evicted.add(victim)
                    self._active -= 1
                    self.evictions += 1
                    busy = False
                else:
                    victim = None
            if not (busy or stopping):
                self._active += 1
                if self._pool is None:   # its threads start as connections come (evicted ones end at once)
                    self._pool = ThreadPoolExecutor(max_workers=2 * self.max_connections,
                                                    thread_name_prefix=f"lab.robot:{self.port}")
                pool = self._pool
        if victim is not None:
            try:
                victim.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if stopping:
            self.shutdown_request(request)
        elif busy:
            self._refuse_busy(request)
        else:
            pool.submit(self._serve_connection, request, client_address)

    def _serve_connection(self, request, client_address) -> None:
        """A pool worker: the connection's requests until it closes (``_Handler.handle``)."""
        try:
            with self._conn_lock:
                stopping = self._stopping
                if not stopping:
                    self._open.add(request)
            if not stopping:
                self.finish_request(request, client_address)
        except Exception:  # noqa: BLE001 -- as socketserver does: logged, the connection closed
            self.handle_error(request, client_address)
        finally:
            with self._conn_lock:
                self._open.discard(request)
                self._idle_since.pop(request, None)
                if request in self._evicted:
                    self._evicted.discard(request)
                else:
                    self._active -= 1
            self.shutdown_request(request)

    def shutdown_request(self, request):
        if request in self._lingering:   # a refused connection, closed later by service_actions
            return
        super().shutdown_request(request)

    def _refuse_busy(self, request) -> None:
        """HTTP 503 to a connection over the cap, on the accepting thread (no thread for it):
        answer, half-close, and keep reading what the client sends until it closes or
        :data:`_LINGER_S` passes (:meth:`service_actions`), so it reads the 503, not a reset."""
        self.busy_refusals += 1
        try:
            request.setblocking(False)
            _drain(request)
            request.send(_busy_answer(f"server busy: {self.max_connections} connections open "
                                      "(robot.max_connections); retry"))
            request.shutdown(socket.SHUT_WR)
        except OSError:
            request.close()
            return
        with self._conn_lock:
            if len(self._lingering) >= _MAX_LINGERING:   # a flood: the oldest goes now
                old = next(iter(self._lingering))
                self._lingering.pop(old)
                old.close()
            self._lingering[request] = time.monotonic() + _LINGER_S

    def _idle(self, sock, idle: bool) -> None:
        with self._conn_lock:
            if idle:
                self._idle_since[sock] = time.monotonic()
            else:
                self._idle_since.pop(sock, None)

    def _watch(self, sock) -> int:
        with self._conn_lock:
            self._deadlines[id(sock)] = (time.monotonic() + self.request_timeout_s, sock)
        return id(sock)

    def _unwatch(self, token: int) -> None:
        with self._conn_lock:
            self._deadlines.pop(token, None)

    def service_actions(self):
        """Between requests and every poll: shut the connections past their request deadline."""
        now = time.monotonic()
        with self._conn_lock:
            late = [k for k, (deadline, _) in self._deadlines.items() if deadline <= now]
            socks = [self._deadlines.pop(k)[1] for k in late]
        for sock in socks:
            log.warning("closing a connection whose request took longer than %g s", self.request_timeout_s)
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        with self._conn_lock:
            done = [r for r, deadline in self._lingering.items() if deadline <= now or _drain(r)]
            for r in done:
                self._lingering.pop(r)
        for r in done:
            r.close()

    def handle_error(self, request, client_address):
        log.debug("connection from %s ended with an error", client_address, exc_info=True)

    # -- dispatch: parse strictly, whitelist, check arguments, never leak internals
    def _marshaled_dispatch(self, data, dispatch_method=None, path=None):
        method, handle = None, None
        try:
            params, method = parse_request(data)
            if method in IDEMPOTENT:
                conn = self._p2_identity("")
                p2_conn = method == "get_next_pose" and params in ((), ("",))
                # P2 without a client id is its connection: only a fresh one (the stdlib's retry)
                # may take the undelivered answer of another connection of this host
                adopt = not p2_conn or (getattr(self._tls, "fresh", True) and self.queue.last_p2_target(conn) < 0)
                key = call_key(self._client, data)
                try:
                    replay = self._memory.replay(key, conn=conn, adopt=adopt)
                except StillRunning as exc:
                    return dump_response(xmlrpc.client.Fault(FAULT_BUSY, f"{exc}; retry later"))
                if replay is not None:
                    self._tls.answer, answer, old = replay
                    if old != conn and getattr(self._tls, "fresh", True):
                        # the retry on a fresh connection proves it is the old one's client
                        self.queue.p2_migrate(old, conn)
                    return answer
                handle = self._tls.answer = self._memory.begin(key, conn=conn)
            result = self._dispatch(method, params)
        except BadRequest as exc:
            result = xmlrpc.client.Fault(FAULT_BAD_REQUEST, str(exc))
        except xmlrpc.client.Fault as fault:
            result = fault
        except RecursionError:
            result = xmlrpc.client.Fault(FAULT_BAD_ARGUMENTS, "arguments nested too deeply")
        except Exception:  # noqa: BLE001 -- logged here, the client gets a code, not our internals
            log.exception("internal error answering a call")
            result = xmlrpc.client.Fault(FAULT_INTERNAL, "internal server error (logged on the server)")
        try:
            answer = dump_response(result)
        except RecursionError:
            answer = dump_response(xmlrpc.client.Fault(FAULT_BAD_ARGUMENTS, "arguments nested too deeply"))
        except (TypeError, ValueError, OverflowError):
            log.exception("cannot marshal an answer")
            answer = dump_response(xmlrpc.client.Fault(FAULT_INTERNAL, "internal server error (logged on the server)"))
        if handle is not None:
            self._memory.finish(handle, answer)
        return answer

    def _dispatch(self, method, params):
        with self._calls_lock:
            self.calls += 1
        func = self._api.get(method)
        if func is None:
            raise xmlrpc.client.Fault(FAULT_UNKNOWN_METHOD, f"unknown method {short(method)} "
                                      f"(have: {', '.join(sorted(self._api))})")
        try:
            self._signatures[method].bind(*params)
        except TypeError as exc:
            raise xmlrpc.client.Fault(FAULT_BAD_ARGUMENTS, f"{method}: {exc}") from None
        return func(*params)

    @property
    def _client(self) -> str:
        return getattr(self._tls, "client", "")

    def _identity(self, session, call: str = "", target_id: Optional[int] = None) -> str:
        """The caller: its address, ``address|s:session`` for a session of :meth:`hello`, or
        ``address|n:name`` for a P2 client id this host named itself with (see
        :func:`~lab.robot.queue.owns`); any other session is fault :data:`FAULT_NOT_OWNER`."""
        if session == "":
            return self._client
        session = self._check_session(session)
        if self.queue.known(f"s:{session}"):
            return f"{self._client}|s:{session}"
        if self.queue.known(name := f"{self._client}|n:{session}"):
            return name
        why = (f"unknown session {short(session, 24)}: not issued by this server's hello() (nor a P2 client_id "
               "of this host); call hello() and pass its answer")
        self.queue.refused(call, why, target_id=target_id, client=self._client)
        raise xmlrpc.client.Fault(FAULT_NOT_OWNER, why)

    def _p2_identity(self, client_id) -> str:
        """P2's client: this connection, the session ``client_id`` of :meth:`hello`, or the
        name ``client_id`` on this host (made known here: it may then report as a session)."""
        if client_id == "":
            return f"{self._client}|conn:{getattr(self._tls, 'port', 0)}"
        client_id = self._check_session(client_id)
        if self.queue.known(f"s:{client_id}"):
            return f"{self._client}|s:{client_id}"
        name = f"{self._client}|n:{client_id}"
        self.queue.known(name, add=True)
        return name

    @staticmethod
    def _check_session(session) -> str:
        if not isinstance(session, str) or not _SESSION.fullmatch(session):
            raise xmlrpc.client.Fault(FAULT_BAD_ARGUMENTS, "session / client_id must be 1-64 letters, digits or "
                                      f"_.:- (from hello()), got {short(session)}")
        return session

    @staticmethod
    def _check_id(target_id) -> int:
        if type(target_id) is not int or not -2**63 <= target_id < 2**63:
            raise xmlrpc.client.Fault(FAULT_BAD_ARGUMENTS, f"target_id must be a 64-bit integer, got {short(target_id)}")
        return target_id

    @staticmethod
    def _fault(exc: TargetRefused) -> xmlrpc.client.Fault:
        if exc.not_owner:
            return xmlrpc.client.Fault(FAULT_NOT_OWNER, exc.why)
        return xmlrpc.client.Fault(FAULT_STALE_TARGET if exc.stale else FAULT_UNKNOWN_TARGET, exc.why)

    def _claimed(self, target_id, session="") -> Target:
        self._check_id(target_id)
        try:
            return self.queue.claimed(target_id, client=self._identity(session, "pose", target_id))
        except TargetRefused as exc:
            raise self._fault(exc) from None

    def _claim(self, how: str, client: str, *, p2: bool = False) -> Optional[Target]:
        t = self.queue.claim(client=client, via=how, p2=p2)
        if t is not None:
            log.info("served target %d (%s) via %s: picking p[%.4f, %.4f, %.4f, %.4f, %.4f, %.4f] m/rad",
                     t.id, t.source, how, *t.picking)
        return t

    # -- the XML-RPC methods
    def hello(self) -> str:
        """A new session id: pass it to the claims, reports and releases of one robot program;
        its targets are then refused to every other caller (fault 7)."""
        return self.queue.new_session()

    def get_next_pose(self, client_id="") -> list:
        """P2's call, P2's answer: the next target's picking point ``[x, y, z, 0, 0, 0]`` in
        millimetres, base frame; :data:`P2_EMPTY_POSE` (1 km below the base, -1000 m) when
        none. The client is ``client_id`` when given, else this connection (address and
        port). The target this client got from its previous ``get_next_pose()`` counts as
        done (:data:`~lab.robot.queue.P2_STATUS`) unless reported -- the new call proves the
        old answer arrived; :meth:`get_last_target_id` names it for a program that reports."""
        who = self._p2_identity(client_id)
        t = self._claim("get_next_pose", who, p2=True)
        return p2_pose(t.picking) if t else list(P2_EMPTY_POSE)

    def get_last_target_id(self, client_id="") -> int:
        """Id of the target this client last got from ``get_next_pose()`` (still claimed), else -1."""
        return self.queue.last_p2_target(self._p2_identity(client_id))

    def get_next_target(self, session="") -> dict:
        """{id, approach, picking, class, score, source}; id -1 and EMPTY_POSE poses when none."""
        t = self._claim("get_next_target", self._identity(session, "get_next_target"))
        if t is None:
            return {"id": -1, "approach": dict(EMPTY_POSE), "picking": dict(EMPTY_POSE),
                    "class": "", "score": 0.0, "source": ""}
        return t.to_struct()

    def get_next_target_id(self, session="") -> int:
        """Claim the next target (for ``session`` of :meth:`hello`, else this address); its id,
        or -1 when none is queued."""
        t = self._claim("get_next_target_id", self._identity(session, "get_next_target_id"))
        return -1 if t is None else t.id

    def get_approach_pose(self, target_id, session="") -> dict:
        """The approach pose of a target claimed by this caller (``session``, else this
        address; as :meth:`report_result`), else fault 3 / 4 / 7."""
        return pose_struct(self._claimed(target_id, session).approach)

    def get_picking_pose(self, target_id, session="") -> dict:
        """The picking pose of a target claimed by this caller (as :meth:`get_approach_pose`)."""
        return pose_struct(self._claimed(target_id, session).picking)

    def report_result(self, target_id, status, session="") -> bool:
        self._check_id(target_id)
        if not isinstance(status, str) or status not in RESULT_STATUSES:
            raise xmlrpc.client.Fault(FAULT_BAD_ARGUMENTS,
                                      f"status must be one of {', '.join(RESULT_STATUSES)}, got {short(status)}")
        try:
            self.queue.report(target_id, status, client=self._identity(session, "report_result", target_id))
        except TargetRefused as exc:
            raise self._fault(exc) from None
        log.info("target %d: %s", target_id, status)
        return True

    def release_target(self, target_id, session="") -> int:
        """Give a claimed target back to the queue; returns the id it is queued under now.
        Only its claimant may (the same session, else the same address)."""
        try:
            return self.queue.release(self._check_id(target_id),
                                      client=self._identity(session, "release_target", target_id))
        except TargetRefused as exc:
            raise self._fault(exc) from None

    def targets_pending(self) -> int:
        return self.queue.pending()

    def list_methods(self) -> list[str]:
        return sorted(self._api)

    # -- lifecycle
    def start(self) -> "TargetServer":
        """Serve in the background: one accepting thread; each connection is served by a
        worker of the pool (at most ``max_connections``)."""
        self._thread = threading.Thread(target=self.serve_forever, kwargs={"poll_interval": 0.05},
                                        name=f"lab.robot:{self.port}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._thread is not None:
            self.shutdown()
            self._thread.join(timeout=5)
            self._thread = None
        self.server_close()

    def server_close(self) -> None:
        """Close the listening socket, the refused connections still lingering, and the open
        ones (their workers end, and so does the pool: no thread outlives the server)."""
        with self._conn_lock:
            self._stopping = True
            lingering, self._lingering = list(self._lingering), {}
            open_, pool, self._pool = list(self._open), self._pool, None
        for r in lingering:
            r.close()
        for sock in open_:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if pool is not None:
            pool.shutdown(wait=False)
        super().server_close()

    def __enter__(self) -> "TargetServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
