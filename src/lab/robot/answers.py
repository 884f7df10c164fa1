"""Exactly once over a lossy wire: the answers of calls that change the queue, kept until
they were written to the client's socket, and handed to a retry of a call whose answer was
never written (Python's ``xmlrpc.client`` retries once by itself after a dropped
connection), instead of running the call a second time.

A call is the client's address plus the SHA-256 of its body. An answer is forgotten once
written, or after ``ttl_s`` (the lease: a retry later than that would find its target gone
anyway). Two identical calls from one address that both arrive are both run: only an answer
that failed to go out is replayed.

>>> m = AnswerMemory(ttl_s=60.0)
>>> h = m.remember(("10.0.0.5", b"h"), b"<answer/>", conn="10.0.0.5|conn:4001")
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

__all__ = ["AnswerMemory", "call_key"]

log = logging.getLogger(__name__)

#: at most this many answers kept at once (the oldest go first)
MAX_ANSWERS = 4096


def call_key(client: str, body: bytes) -> tuple[str, bytes]:
    """(address, SHA-256 of the request body): what makes two calls the same call."""
    return client, hashlib.sha256(body).digest()


class AnswerMemory:
    """Answers by call key: [handle, answer, undelivered, connection, expires]. Thread-safe."""

    def __init__(self, *, ttl_s: float, wait_s: float = 1.0):
        self.ttl_s, self.wait_s = float(ttl_s), float(wait_s)
        self._answers: dict[tuple, list] = {}
        self._cv = threading.Condition()
        self.replays = 0
        self.last_handle = None

    def remember(self, key: tuple, answer: bytes, *, conn: str):
        """Keep ``answer`` while it is written; returns the handle for :meth:`answered`."""
        handle = (key, object())
        with self._cv:
            while len(self._answers) >= MAX_ANSWERS:
                self._answers.pop(next(iter(self._answers)))
            self._answers.setdefault(key, []).append([handle[1], answer, False, conn,
                                                      time.monotonic() + self.ttl_s])
        self.last_handle = handle
        return handle

    def answered(self, handle, *, delivered: bool) -> None:
        """The answer of ``handle`` was written (forget it) or not (keep it for a retry)."""
        if handle is None:
            return
        key, token = handle
        with self._cv:
            entries = self._answers.get(key, [])
            for e in entries:
                if e[0] is token:
                    if delivered:
                        entries.remove(e)
                    else:
                        e[2] = True
                        log.warning("an answer to %s was not delivered; kept for the client's retry", key[0])
                    break
            if not entries:
                self._answers.pop(key, None)
            self._cv.notify_all()

    def replay(self, key: tuple, *, conn: str) -> Optional[tuple]:
        """(handle, answer, the connection it was first meant for) of an undelivered answer
        to this call, now handed to ``conn``; None when there is none (run the call)."""
        now = time.monotonic()
        with self._cv:
            # an answer to this call still being written: wait to learn whether it went out (a
            # client can see the drop and retry before the writer sees the failure); only for
            # those already there -- answers of calls after this one cannot be its first answer
            sending = {e[0] for e in self._answers.get(key, []) if not e[2]}   # tokens: hashed by identity
            if sending:
                self._cv.wait_for(lambda: not any(e[0] in sending and not e[2]
                                                  for e in self._answers.get(key, [])), timeout=self.wait_s)
            hit = next((e for e in self._answers.get(key, []) if e[2] and e[4] > now), None)
            if hit is None:
                return None
            hit[2] = False                      # handed out again: written now, or kept again
            old, hit[3] = hit[3], conn
            self.replays += 1
        handle = (key, hit[0])
        self.last_handle = handle
        log.info("replayed the unanswered answer of a retried call from %s", key[0])
        return handle, hit[1], old
