"""The pick log: an append-only JSON Lines file of every target, claim, release, report and
refusal of the target server, flushed per event, replayed when the server restarts.

One event a line, ``{"e": KIND, "t": unix time, ...}``; kinds:

========== ==================================================================================
``run``     a server start: ``run`` (1, 2, ...), ``frames`` and ``model`` it serves
``target``  a queued target: ``id``, ``source`` (``<frame>#<j>``), ``frame``, ``picking`` and
            ``approach`` (6 floats, m / rad, base frame), ``class``, ``score``;
            ``requeued_from`` (an earlier id) when it is a returned target
``claim``   ``id`` served (``via`` the XML-RPC method, ``client`` address, ``lease_s``, ``run``)
``release`` ``id`` back to the queue (``why``: lease expired, released, earlier run) as ``new_id``
``report``  ``id`` finished with ``status``
``refused`` a report / release / pose call refused: ``id``, ``why``
``reject``  a berry the picking loop could not offer: ``source``, ``reason``
``stop``    the server's summary on a clean stop (SIGINT, SIGTERM, done, max seconds)
========== ==================================================================================

:func:`replay` reads a log back into :class:`LogState`; :class:`PickLog` opens one (replaying
it first), refuses a log written for another frames source, and cuts a torn last line (the
write of an event the process did not live to acknowledge). Flushed per event means a
``kill -9`` loses nothing already answered; a power cut may lose what the OS had not written.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

__all__ = ["PickLog", "LogState", "replay"]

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
    raw = path.read_bytes()
    lines = raw.split(b"\n")
    offset = 0
    for n, line in enumerate(lines, 1):
        last = n == len(lines)
        if last and not line:
            break
        try:
            ev = json.loads(line)
            if not isinstance(ev, dict) or ev.get("e") not in _KINDS:
                raise ValueError(f"unknown event {str(ev)[:80]}")
            _apply(state, ev)
        except (ValueError, KeyError, TypeError) as exc:
            if last:  # no newline after it: the process died writing it
                state.torn_at = offset
                break
            raise ValueError(f"{path}: line {n} is not a pick-log event ({exc}); "
                             "fix or move the file (robot.log)") from None
        offset += len(line) + 1
    return state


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
    elif kind == "release":
        t = state.targets[int(ev["id"])]
        t["state"], t["why"] = "retired", str(ev["why"])
    elif kind == "report":
        t = state.targets[int(ev["id"])]
        t["state"], t["status"] = "reported", str(ev["status"])


class PickLog:
    """Append-only pick log at ``path`` for a server of ``frames`` / ``model``.

    Opening replays the file (:attr:`previous`), refuses a log of another frames source,
    cuts a torn last line, and appends a ``run`` event (:attr:`run` = last run + 1).
    :meth:`append` writes one event and flushes it; thread-safe.
    """

    def __init__(self, path: str | os.PathLike, *, frames: str, model: str):
        self.path = Path(path)
        self.previous = replay(self.path)
        if self.previous.frames is not None and self.previous.frames != str(frames):
            raise ValueError(f"{self.path}: pick log of frames {self.previous.frames!r}, not {str(frames)!r}; "
                             "choose another robot.log for another source")
        if self.previous.torn_at is not None:
            log.warning("%s: cutting a torn last line at byte %d", self.path, self.previous.torn_at)
            with open(self.path, "r+b") as fh:
                fh.truncate(self.previous.torn_at)
        self.run = self.previous.last_run + 1
        self._lock = threading.Lock()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "a", encoding="utf-8")
        except OSError as exc:
            raise OSError(f"{self.path}: cannot open the pick log ({exc.strerror or exc})") from None
        self.append({"e": "run", "run": self.run, "frames": str(frames), "model": str(model)})

    def append(self, event: dict) -> None:
        line = json.dumps({**event, "t": round(time.time(), 3)}, separators=(",", ":")) + "\n"
        with self._lock:
            if self._fh.closed:
                raise ValueError(f"{self.path}: pick log is closed")
            self._fh.write(line)
            self._fh.flush()

    def close(self) -> None:
        with self._lock:
            if not self._fh.closed:
                self._fh.flush()
                os.fsync(self._fh.fileno())
                self._fh.close()

    def __enter__(self) -> "PickLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
