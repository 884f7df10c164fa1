"""The HTTP side of :class:`~lab.robot.server.TargetServer`: one connection's requests
(HTTP/1.1 keep-alive), an arrival deadline per request, strict bodies (no chunks, one
Content-Length within the limit, gzip bounded), and the hand-off that tells the server
whether an answer was written (:class:`~lab.robot.answers.AnswerMemory`): not when the
connection failed, nor when the client had closed it before the answer went out."""

from __future__ import annotations

import logging
import select
import socket
import xmlrpc.client
from xmlrpc.server import SimpleXMLRPCRequestHandler

__all__: list[str] = []

log = logging.getLogger("lab.robot.server")


def _peer_closed(sock) -> bool:
    """Whether the peer of ``sock`` closed (or reset) it: readable with nothing to read."""
    try:
        poller = select.poll()                  # not select(): descriptors above 1024
        poller.register(sock, select.POLLIN)
        if not poller.poll(0):
            return False
        return sock.recv(1, socket.MSG_PEEK) == b""
    except OSError:
        return True


class _Handler(SimpleXMLRPCRequestHandler):
    protocol_version = "HTTP/1.1"   # keep-alive, as the UR controller (and P2) use
    rpc_paths = ("/", "/RPC2")
    disable_nagle_algorithm = True  # headers and body go out as two writes: no 40 ms delayed-ACK stall
    _DRAIN_LIMIT = 8 * 1024 * 1024  # read and drop at most this much of an oversized body

    def handle(self):
        """Requests until the client closes, idles past ``connection_timeout_s``, or one
        request takes longer than ``request_timeout_s`` from its first byte."""
        self.close_connection = False
        served = False
        while not self.close_connection:
            # with the pool over half full, a fresh connection that sends nothing holds its slot
            # no longer than a request may take
            crowded = not served and self.server._active > self.server.max_connections // 2
            self.connection.settimeout(min(self.server.connection_timeout_s, self.server.request_timeout_s)
                                       if crowded else self.server.connection_timeout_s)
            if served:
                self.server._idle(self.connection, True)
            try:
                if not self.rfile.peek(1):          # the client closed
                    return
            except (OSError, ValueError):           # idle timeout, reset, evicted
                return
            finally:
                if served:
                    self.server._idle(self.connection, False)
            self.connection.settimeout(self.server.request_timeout_s)
            self._token = self.server._watch(self.connection)
            try:
                self.handle_one_request()
            finally:
                self.server._unwatch(self._token)
            served = True

    def _arrived(self) -> None:
        """The request is in: the deadline stops (the work and the answer are not cut)."""
        self.server._unwatch(self._token)
        self.connection.settimeout(self.server.connection_timeout_s)

    def _refuse(self, code: int, message: str) -> None:
        body = message.encode()
        self.close_connection = True
        self.send_response(code, message)
        self.send_header("Content-Type", "text/plain")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Connection", "close")
        self.end_headers()
        self.wfile.write(body)
        log.warning("refused request from %s: %d %s", self.client_address[0], code, message[:120])

    def do_POST(self):
        limit = self.server.max_request_bytes
        if self.headers.get("transfer-encoding"):
            self._refuse(411, "chunked requests are not accepted; send Content-Length")
            return
        lengths = {v.strip() for v in self.headers.get_all("content-length") or []}
        if len(lengths) > 1:
            self._refuse(400, "differing Content-Length headers")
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
        tls = self.server._tls
        tls.client, tls.port, tls.answer = self.client_address[0], self.client_address[1], None
        tls.fresh = not getattr(self, "_served_one", False)   # this connection's first call
        self._served_one = True
        try:
            super().do_POST()
        except BaseException:
            self.server._memory.answered(tls.answer, delivered=False)
            raise
        self.server._memory.answered(tls.answer, delivered=True)

    def send_response(self, code, message=None):
        """As the stdlib's; an answer the server keeps (:class:`~lab.robot.answers.AnswerMemory`)
        is not written to a client that already closed the connection -- it cannot read it,
        and the call counts as not delivered, for the client's retry."""
        if code == 200 and self.server._tls.answer is not None and _peer_closed(self.connection):
            self.close_connection = True
            raise BrokenPipeError("the client closed the connection before its answer was written")
        super().send_response(code, message)

    def decode_request_content(self, data):
        self._arrived()
        if self.headers.get("content-encoding", "identity").lower() == "gzip":
            try:
                return xmlrpc.client.gzip_decode(data, max_decode=self.server.max_request_bytes)
            except ValueError:
                self._refuse(413, "gzip request body too large or invalid")
                return None
        return super().decode_request_content(data)

    def log_message(self, format, *args):  # noqa: A002 (stdlib signature)
        log.debug("%s - %s", self.client_address[0], format % args)
