"""Exactly once over a lossy wire: calls that change the queue are registered *before* they
run and their answers kept until they were written to the client's socket, so a retry of a
call whose answer was never written (Python's ``xmlrpc.client`` retries once by itself after
a dropped connection) gets that answer instead of running the call a second time -- also
when the retry arrives while the first call still runs (a slow fsync): it waits, bounded by
``wait_s``, for the first one's answer.

A call is its key (the client's address plus the SHA-256 of its body; P2's session-less
``get_next_pose()`` adds the connection, see :mod:`lab.robot.server`) and the connection it
came on. A retry may *adopt* the answer of another connection only when the server says so
(``adopt``: a fresh connection, as the stdlib's retry is) and only an answer that was not
delivered: one whose connection failed, or whose client had closed before it was written.
An answer is forgotten once written, or after ``ttl_s`` (the lease: a retry later than that
would find its target gone anyway); at most :data:`MAX_ANSWERS` are kept.

>>> m = AnswerMemory(ttl_s=60.0)
>>> h = m.begin(("10.0.0.5", b"h"), conn="10.0.0.5|conn:4001")   # registered, then run
>>> m.finish(h, b"<answer/>")
>>> m.answered(h, delivered=False)                    # the connection dropped
>>> m.replay(("10.0.0.5", b"h"), conn="10.0.0.5|conn:4002")[1:]
(b'<answer/>', '10.0.0.5|conn:4001')
>>> m.answered(m.last_handle, delivered=True)
>>> m.replay(("10.0.0.5", b"h"), conn="10.0.0.5|conn:4002") is None
True
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from typing import Optional

__all__ = ["AnswerMemory", "StillRunning", "call_key", "MAX_ANSWERS"]

log = logging.getLogger(__name__)

#: at most this many answers (and pending calls) kept at once (the oldest go first)
MAX_ANSWERS = 4096


def call_key(client: str, body: bytes) -> tuple[str, bytes]:
    """(address, SHA-256 of the request body): what makes two calls the same call."""
    return client, hashlib.sha256(body).digest()


class StillRunning(RuntimeError):
    """A retry whose first call still runs after ``wait_s``: answered with a fault, never run."""


# an entry: [token, answer (None while the call runs), undelivered, connection, expires]
_TOKEN, _ANSWER, _UNDELIVERED, _CONN, _EXPIRES = range(5)


class AnswerMemory:
    """Pending calls and their answers by call key. Thread-safe."""

    def __init__(self, *, ttl_s: float, wait_s: float = 1.0):
        self.ttl_s, self.wait_s = float(ttl_s), float(wait_s)
        self._answers: dict[tuple, list] = {}
        self._count = 0
        self._cv = threading.Condition()
        self.replays = 0
        self.last_handle = None

    def __len__(self) -> int:
        with self._cv:
            return self._count

    def begin(self, key: tuple, *, conn: str):
        """Register a call about to run; returns the handle for :meth:`finish` / :meth:`answered`."""
        handle = (key, object())
        with self._cv:
            while self._count >= MAX_ANSWERS:
                old = next(iter(self._answers))
                self._count -= len(self._answers.pop(old))
            self._answers.setdefault(key, []).append([handle[1], None, False, conn, time.monotonic() + self.ttl_s])
            self._count += 1
        self.last_handle = handle
        return handle

    def finish(self, handle, answer: bytes) -> None:
        """The call of ``handle`` ran: ``answer`` is kept while it is written."""
        key, token = handle
        with self._cv:
            for e in self._answers.get(key, []):
                if e[_TOKEN] is token:
                    e[_ANSWER], e[_EXPIRES] = answer, time.monotonic() + self.ttl_s
            self._cv.notify_all()

    def remember(self, key: tuple, answer: bytes, *, conn: str):
        """:meth:`begin` and :meth:`finish` at once (an answer computed without registering)."""
        handle = self.begin(key, conn=conn)
        self.finish(handle, answer)
        return handle

    def answered(self, handle, *, delivered: bool) -> None:
        """The answer of ``handle`` was written (forget it) or not (keep it for a retry; a call
        that never got an answer is forgotten)."""
        if handle is None:
            return
        key, token = handle
        with self._cv:
            entries = self._answers.get(key, [])
            for e in entries:
                if e[_TOKEN] is token:
                    if delivered or e[_ANSWER] is None:
                        entries.remove(e)
                        self._count -= 1
                    else:
                        e[_UNDELIVERED] = True
                        log.warning("an answer to %s was not delivered; kept for the client's retry", key[0])
                    break
            if not entries:
                self._answers.pop(key, None)
            self._cv.notify_all()

    def replay(self, key: tuple, *, conn: str, adopt: bool = True) -> Optional[tuple]:
        """(handle, answer, the connection it was first meant for) of an undelivered answer
        to this call, now handed to ``conn``; None when there is none (run the call).

        Calls of this key still running or being written (registered before this one
        arrived) are waited for, up to ``wait_s``, to learn whether their answer goes out;
        :class:`StillRunning` if one still runs then. ``adopt`` False: only answers first
        meant for ``conn`` itself are considered (and waited for)."""
        with self._cv:
            def mine(e):
                return adopt or e[_CONN] == conn

            waiting = {e[_TOKEN] for e in self._answers.get(key, []) if not e[_UNDELIVERED] and mine(e)}
            if waiting:
                self._cv.wait_for(lambda: not any(e[_TOKEN] in waiting and not e[_UNDELIVERED]
                                                  for e in self._answers.get(key, [])), timeout=self.wait_s)
            now = time.monotonic()
            entries = self._answers.get(key, [])
            hit = next((e for e in entries if e[_UNDELIVERED] and e[_EXPIRES] > now and mine(e)), None)
            if hit is None:
                if any(e[_TOKEN] in waiting and e[_ANSWER] is None for e in entries):
                    raise StillRunning(f"an identical call from {key[0]} is still running after {self.wait_s:g} s")
                return None
            hit[_UNDELIVERED] = False           # handed out again: written now, or kept again
            old, hit[_CONN] = hit[_CONN], conn
            self.replays += 1
        handle = (key, hit[_TOKEN])
        self.last_handle = handle
        log.info("replayed the unanswered answer of a retried call from %s", key[0])
        return handle, hit[_ANSWER], old
