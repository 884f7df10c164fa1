"""The pick log: an append-only JSON Lines file of every target, claim, release, report and
refusal of the target server, flushed per event, replayed when the server restarts.

One event a line, ``{"e": KIND, "t": unix time, ...}``; kinds:

========== ==================================================================================
``run``     a server start: ``run`` (1, 2, ...), ``frames`` and ``model`` it serves
``target``  a queued target: ``id``, ``source`` (``<frame>#<j>``), ``frame``, ``picking`` and
            ``approach`` (6 floats, m / rad, base frame), ``class``, ``score``;
            ``requeued_from`` (an earlier id) when it is a returned target
``claim``   ``id`` served (``via`` the XML-RPC method, ``client`` identity, ``lease_s``, ``run``)
``release`` ``id`` back to the queue (``why``: lease expired, released, earlier run) as ``new_id``;
            ``target``: the new id's whole ``target`` event -- a requeue is this ONE record, so
            a kill can never retire a berry without queueing it again
``report``  ``id`` finished with ``status``
``refused`` a report / release / pose call refused: ``id``, ``why``
``reject``  a berry the picking loop could not offer: ``source``, ``reason``
``stop``    the server's summary on a clean stop (SIGINT, SIGTERM, done, max seconds)
========== ==================================================================================

:func:`replay` reads a log back into :class:`LogState`; :class:`PickLog` opens one (replaying
it first), refuses a log written for another frames source, and cuts a torn last line (the
write of an event the process did not live to acknowledge). Every event is one line
written with one ``write`` on an ``O_APPEND`` descriptor, so a ``kill -9`` between any two
writes leaves whole records; ``fsync`` (``robot.log_fsync``) is ``every`` (each record is
on disk before the call that made it is answered: a power cut loses nothing answered) or
``clean`` (only on close: a power cut may lose what the OS had not written). The log is
read line by line at start, never whole. A log has one writer: :class:`PickLog` holds an
exclusive ``flock`` on it while open (a second server on the same file is refused, named).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

__all__ = ["PickLog", "LogState", "replay", "FSYNC_POLICIES"]

#: ``robot.log_fsync``: ``every`` record, or only on a ``clean`` close
FSYNC_POLICIES: tuple[str, ...] = ("every", "clean")

log = logging.getLogger(__name__)

_KINDS = frozenset({"run", "target", "claim", "release", "report", "refused", "reject", "stop"})


@dataclass
class LogState:
    """What a pick log says. targets : id -> the ``target`` event plus ``state`` (pending,
    claimed, reported, retired), ``status`` (of a report) and ``why`` (of a release)."""

    frames: Optional[str] = None
    last_run: int = 0
    max_id: int = 0
    targets: dict[int, dict] = field(default_factory=dict)
    torn_at: Optional[int] = None      # byte offset of a torn last line (cut on open)


def replay(path: str | os.PathLike) -> LogState:
    """Read the pick log at ``path`` (missing: an empty state). A line that is not an event
    is an error naming the file and the line, except a torn last line (no newline), which
    is reported in :attr:`LogState.torn_at`."""
    path = Path(path)
    state = LogState()
    if not path.exists():
        return state
    offset = 0
    with open(path, "rb") as fh:
        for n, line in enumerate(fh, 1):   # streamed: one line in memory at a time
            last = not line.endswith(b"\n")
            if not _replay_line(state, path, n, line, last, offset):
                break
            offset += len(line)
    return state


def _replay_line(state: LogState, path: Path, n: int, line: bytes, last: bool, offset: int) -> bool:
    """Apply one line; False at a torn last line (recorded in ``state.torn_at``): one without
    its newline was not wholly written, even where its first bytes parse."""
    if last:
        state.torn_at = offset
        return False
    try:
        ev = json.loads(line)
        if not isinstance(ev, dict) or ev.get("e") not in _KINDS:
            raise ValueError(f"unknown event {str(ev)[:80]}")
        _apply(state, ev)
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: line {n} is not a pick-log event ({str(exc)[:120]}); "
                         "fix or move the file (robot.log)") from None
    return True


def _apply(state: LogState, ev: dict) -> None:
    kind = ev["e"]
    if kind == "run":
        state.last_run = max(state.last_run, int(ev["run"]))
        if state.frames is None:
            state.frames = str(ev["frames"])
    elif kind == "target":
        tid = int(ev["id"])
        state.targets[tid] = {**ev, "state": "pending"}
        state.max_id = max(state.max_id, tid)
    elif kind == "claim":
        t = state.targets[int(ev["id"])]
        t["state"], t["claimed_at"], t["lease_s"] = "claimed", float(ev["t"]), float(ev["lease_s"])
        t["claim_run"] = ev.get("run")
        t["client"] = str(ev.get("client", ""))
    elif kind == "release":
        t = state.targets[int(ev["id"])]
        t["state"], t["why"] = "retired", str(ev["why"])
        if isinstance(ev.get("target"), dict):    # the atomic requeue: the new target in the same record
            _apply(state, {**ev["target"], "e": "target"})
    elif kind == "report":
        t = state.targets[int(ev["id"])]
        t["state"], t["status"] = "reported", str(ev["status"])


#: a pick log locked by another process is tried again for this long (a server killed -9 a
#: moment ago may not have died yet), then refused
LOCK_WAIT_S = 1.0


def _lock_exclusive(fd: int, path: Path) -> None:
    """``flock(LOCK_EX | LOCK_NB)`` on ``fd``, retried for :data:`LOCK_WAIT_S`; else ``fd`` is
    closed and an OSError names ``path``."""
    deadline = time.monotonic() + LOCK_WAIT_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise OSError(f"{path}: cannot lock the pick log ({exc.strerror or exc})") from None
            if time.monotonic() >= deadline:
                os.close(fd)
                raise OSError(f"{path}: the pick log is in use by another server (locked for more than "
                              f"{LOCK_WAIT_S:g} s); stop that server or choose another robot.log") from None
        time.sleep(0.01)


class PickLog:
    """Append-only pick log at ``path`` for a server of ``frames`` / ``model``.

    Opening takes an exclusive lock on the file (``flock``, non-blocking, tried again for
    :data:`LOCK_WAIT_S`: a second server on the same log is an OSError naming it), replays it (:attr:`previous`), refuses a log of
    another frames source, cuts a torn last line, and appends a ``run`` event (:attr:`run` =
    last run + 1). :meth:`append` writes one event with one ``write`` (fsynced under
    ``fsync="every"``); thread-safe. The lock goes with :meth:`close` (or the process).
    """

    def __init__(self, path: str | os.PathLike, *, frames: str, model: str, fsync: str = "every"):
        if fsync not in FSYNC_POLICIES:
            raise ValueError(f"robot.log_fsync must be one of {', '.join(FSYNC_POLICIES)}, got {str(fsync)[:40]!r}")
        self.fsync = fsync
        self.path = Path(path)
        self._lock = threading.Lock()
        self._deferred = 0
        self._fd: Optional[int] = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OSError(f"{self.path}: cannot open the pick log ({exc.strerror or exc})") from None
        _lock_exclusive(fd, self.path)   # before reading: nobody else appends from here on
        try:
            self.previous = replay(self.path)
            if self.previous.frames is not None and self.previous.frames != str(frames):
                raise ValueError(f"{self.path}: pick log of frames {self.previous.frames!r}, not {str(frames)!r}; "
                                 "choose another robot.log for another source")
            if self.previous.torn_at is not None:
                log.warning("%s: cutting a torn last line at byte %d", self.path, self.previous.torn_at)
                os.ftruncate(fd, self.previous.torn_at)
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        self.run = self.previous.last_run + 1
        self.append({"e": "run", "run": self.run, "frames": str(frames), "model": str(model)})

    @property
    def closed(self) -> bool:
        return self._fd is None

    def append(self, event: dict) -> None:
        """Write ``event`` (plus ``t``) as one line with one ``write``; fsync it under ``every``."""
        line = (json.dumps({**event, "t": round(time.time(), 3)}, separators=(",", ":")) + "\n").encode()
        with self._lock:
            if self._fd is None:
                raise ValueError(f"{self.path}: pick log is closed")
            self._write_line(line)
            if self.fsync == "every" and not self._deferred:
                os.fsync(self._fd)

    def _write_line(self, line: bytes) -> None:
        """One ``write``; a short one (a full disk) goes on with the rest. A write that makes no
        progress, or fails part-way, cuts the part written (the lock: nobody appended since)
        and raises an OSError naming the file -- the log never holds half a line before a
        whole one."""
        start = os.lseek(self._fd, 0, os.SEEK_END)
        done = 0
        try:
            while done < len(line):
                n = os.write(self._fd, line[done:])
                if n <= 0:
                    raise OSError(errno.ENOSPC, f"wrote 0 of {len(line) - done} bytes")
                done += n
        except OSError as exc:
            if done:
                with contextlib.suppress(OSError):
                    os.ftruncate(self._fd, start)
            raise OSError(f"{self.path}: cannot append to the pick log ({exc.strerror or exc})") from None

    @contextlib.contextmanager
    def deferred_fsync(self):
        """Records appended inside are fsynced once, on leaving (under ``every``): for a batch
        no client waits on, such as the requeues of a restart before the server answers."""
        with self._lock:
            self._deferred += 1
        try:
            yield self
        finally:
            with self._lock:
                self._deferred -= 1
                if self._fd is not None and self.fsync == "every" and not self._deferred:
                    os.fsync(self._fd)

    def close(self) -> None:
        with self._lock:
            if self._fd is not None:
                os.fsync(self._fd)
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> "PickLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
