"""The target queue between the picking loop (producer) and the XML-RPC server (consumer)."""

from __future__ import annotations

import contextlib
import logging
import math
import secrets
import threading
import time
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, replace
from typing import Optional, Sequence

import numpy as np

from ..schema import CLASSES
from .config import RobotConfig
from .poses import Envelope, pose_struct, pose_vector
from .picklog import LogState, PickLog
from .protocol import clip

__all__ = ["RESULT_STATUSES", "P2_STATUS", "KEEP_ENDED", "MAX_IDENTITIES", "Target", "Rejection", "TargetRefused",
           "TargetQueue", "owns"]

log = logging.getLogger(__name__)

#: what ``report_result`` accepts
RESULT_STATUSES: tuple[str, ...] = ("picked", "failed", "unreachable", "skipped")

#: the result of a target handed out by P2's ``get_next_pose()`` and never reported: it counts as
#: done (outcome unknown) when the same client asks ``get_next_pose()`` again
P2_STATUS = "served"

#: ended targets remembered (their result or why they are stale, their position for the
#: duplicate check, the ``served`` / ``rejected`` lists): the most recent this many
KEEP_ENDED = 4096

#: sessions of ``hello()`` and P2 client ids known at once (the least recently used go first,
#: never one that holds a claim)
MAX_IDENTITIES = 4096


@dataclass(frozen=True)
class Target:
    """A servable target. picking, approach : (6,) UR poses (m, rad) in the base frame."""

    id: int
    picking: tuple[float, ...]
    approach: tuple[float, ...]
    class_name: str = CLASSES[0]
    score: float = 1.0
    source: str = ""
    frame: str = ""        # the frame it was detected in (duplicates never merge within one)

    @property
    def position(self) -> tuple[float, float, float]:
        return self.picking[:3]

    def to_struct(self) -> dict:
        return {
            "id": self.id,
            "approach": pose_struct(self.approach),
            "picking": pose_struct(self.picking),
            "class": self.class_name,
            "score": float(self.score),
            "source": self.source,
        }


@dataclass(frozen=True)
class Rejection:
    source: str
    reason: str
    position: Optional[tuple[float, ...]] = None


#: longest piece of a client identity echoed into the pick log or a refusal
_ECHO = 40


def _echo(value) -> str:
    return clip(value, _ECHO)


def owns(owner: str, caller: Optional[str]) -> bool:
    """Whether ``caller`` may report or release a target claimed by ``owner``.

    Identities are ``"<ip>"`` (a call without a session), ``"<ip>|s:<session>"`` (a
    session issued by ``hello()``: valid from any address), ``"<ip>|n:<name>"`` (P2's
    ``client_id`` that ``hello()`` did not issue: a name valid on its host only) or
    ``"<ip>|conn:<port>"`` (P2 without a client id: its connection). A call naming a
    session must name the owner's; one without may act on the targets of its host's
    session-less and connection identities. ``caller`` None: the server itself (no check).

    >>> owns("10.0.0.5", "10.0.0.5"), owns("10.0.0.5|conn:4242", "10.0.0.5"), owns("10.0.0.5|s:a", "10.0.0.5")
    (True, True, False)
    >>> owns("10.0.0.5|s:a", "10.0.0.9|s:a"), owns("10.0.0.5|n:arm", "10.0.0.9|n:arm"), owns("10.0.0.5", "10.0.0.6")
    (True, False, False)
    """
    if caller is None or owner == caller:
        return True
    o_ip, _, o_key = owner.partition("|")
    c_ip, _, c_key = caller.partition("|")
    if c_key:
        return c_key.startswith("s:") and c_key == o_key
    return c_ip == o_ip and (not o_key or o_key.startswith("conn:"))


class TargetRefused(KeyError):
    """A call naming a target that is not claimed now. ``stale``: the id was valid once
    (an earlier run, an expired lease, a release) -- the robot must not trust it.
    ``not_owner``: it is claimed, by another client."""

    def __init__(self, target_id: int, why: str, *, stale: bool, not_owner: bool = False):
        super().__init__(target_id)
        self.target_id, self.why, self.stale, self.not_owner = target_id, why, stale, not_owner

    def __str__(self) -> str:
        return self.why


class TargetQueue:
    """Thread-safe FIFO of targets, filled by the picking loop, drained by the server.

    A target moves pending -> claimed (a lease of ``lease_s`` seconds) -> reported. A lease
    that runs out, or :meth:`release`, puts the target back at the head of the queue under a
    *new* id, so a late report for the old id is refused (:class:`TargetRefused`, stale)
    instead of being taken for another claim. :meth:`offer` refuses, with a logged reason,
    any target whose picking or approach pose is outside ``envelope`` or not finite, and
    skips one within ``duplicate_distance_m`` of a target accepted from *another* frame
    (two berries seen in one frame are two berries), and one whose source is already in the
    pick log. With a :class:`~lab.robot.picklog.PickLog`, every change is logged and the
    log's earlier runs are restored first (:meth:`restore`): reported targets are never
    served again, unfinished ones are queued again under new ids.

    >>> q = TargetQueue(Envelope((0.1, -0.5, 0.0), (0.8, 0.5, 0.9), 0.2, None),
    ...                 approach_offset_m=0.08, duplicate_distance_m=0.02, lease_s=60.0)
    >>> q.offer([0.4, 0.0, 0.4], [1, 0, 0], frame="a").approach[:3]
    (0.32, 0.0, 0.4)
    >>> q.offer([0.41, 0.0, 0.4], [1, 0, 0], frame="b") is None, q.pending()  # the same berry again
    (True, 1)
    """

    def __init__(self, envelope: Envelope, *, approach_offset_m: float, duplicate_distance_m: float,
                 lease_s: float, log: Optional[PickLog] = None, clock=time.monotonic,
                 log_fsync: Optional[str] = None):
        if not (approach_offset_m >= 0 and duplicate_distance_m >= 0):
            raise ValueError("approach_offset_m and duplicate_distance_m must be >= 0")
        if not (math.isfinite(lease_s) and lease_s > 0):
            raise ValueError(f"lease_s must be > 0 seconds (got {lease_s})")
        self.envelope = envelope
        self.approach_offset_m = float(approach_offset_m)
        self.duplicate_distance_m = float(duplicate_distance_m)
        self.lease_s = float(lease_s)
        self.log_fsync = log_fsync           # set on an attached log (None: the log's own)
        self._log: Optional[PickLog] = None
        self._clock = clock
        self._lock = threading.RLock()
        self._pending: deque[Target] = deque()
        self._claimed: dict[int, tuple[Target, float, str]] = {}   # id -> (target, deadline, owner)
        self._held: dict[int, str] = {}        # claimed in an earlier run, lease still running -> why
        # every per-target structure below ends with its target or is capped at KEEP_ENDED
        self._results: OrderedDict[int, str] = OrderedDict()   # the last KEEP_ENDED reports
        self._result_counts: Counter = Counter()                # every report of this run, by status
        self._history: OrderedDict[int, str] = OrderedDict()   # ids no longer valid -> why (the last KEEP_ENDED)
        self._grid: dict[tuple[int, int, int], dict[int, tuple[str, tuple[float, float, float]]]] = {}
        self._cell_of: dict[int, tuple[int, int, int]] = {}    # id -> its grid cell (duplicate check)
        self._ended_at: deque[int] = deque()                    # ended ids whose position is still kept
        self._sources: set[str] = set()        # sources of earlier runs in the pick log
        self._run_sources: OrderedDict[str, None] = OrderedDict()   # this run's (the last KEEP_ENDED)
        self._p2_last: dict[str, int] = {}     # P2 identity -> id handed out by get_next_pose, while claimed
        self._idents: OrderedDict[str, None] = OrderedDict()   # "s:<session>" / "<ip>|n:<name>" known
        self._next_id = 1
        self.run = 1
        self.rejected: deque[Rejection] = deque(maxlen=KEEP_ENDED)   # the last KEEP_ENDED
        self.rejected_total = 0
        self.served: deque[int] = deque(maxlen=KEEP_ENDED)           # ids, the last KEEP_ENDED
        self.served_total = 0
        self.skips: Counter = Counter()        # duplicate / logged
        self.refusals = 0
        self.requeued = 0
        if log is not None:
            self.attach_log(log)

    def attach_log(self, log: PickLog) -> None:
        """Log every change to ``log`` from now on, after restoring its earlier runs
        (:meth:`restore`); only on a queue that has not queued anything yet."""
        with self._lock:
            if self._log is not None or self._next_id != 1 or self._cell_of:
                raise ValueError("attach_log: the queue already has a log or targets")
            self._log = log
            if self.log_fsync is not None:
                log.fsync = self.log_fsync
            self.run = log.run
            self.restore(log.previous)

    @classmethod
    def from_config(cls, cfg: RobotConfig, *, log: Optional[PickLog] = None) -> "TargetQueue":
        """An empty queue with the envelope, approach offset, duplicate distance and lease of ``cfg``."""
        return cls(Envelope.from_config(cfg.envelope), approach_offset_m=cfg.approach_offset_m,
                   duplicate_distance_m=cfg.duplicate_distance_m, lease_s=cfg.lease_s, log=log,
                   log_fsync=cfg.log_fsync)

    def _write(self, event: dict) -> None:
        if self._log is not None:
            self._log.append(event)

    # -- restart
    def restore(self, state: LogState) -> None:
        """Take over a pick log's earlier runs: ids continue after the largest logged one,
        reported targets stay done, pending ones are queued again under new ids, claimed ones
        stay held (served to nobody) until their lease runs out, then are queued again under
        new ids; every old id -- held ones included -- is refused as stale."""
        batch = self._log.deferred_fsync() if self._log is not None else contextlib.nullcontext()
        with self._lock, batch:   # one fsync for the whole replay: nobody is answered before it ends
            self._next_id = max(self._next_id, state.max_id + 1)
            for tid in sorted(state.targets):
                ev = state.targets[tid]
                t = Target(tid, tuple(ev["picking"]), tuple(ev["approach"]), str(ev["class"]), float(ev["score"]),
                           str(ev["source"]), str(ev["frame"]))
                self._sources.add(t.source)
                self._known_from_log(str(ev.get("client", "")))
                if ev["state"] == "reported":
                    self._place(t)
                    self._end(tid, f"target {tid} was reported {ev['status']} in an earlier run")
                elif ev["state"] == "retired":       # its berry lives on under the id it was queued again as
                    _keep(self._history, tid, f"target {tid} is stale: {ev['why']}")
                elif ev["state"] == "claimed" and (left := ev["claimed_at"] + ev["lease_s"] - time.time()) > 0:
                    # a robot may still be at this berry: nobody else is sent there before its
                    # lease runs out; then it is queued again under a new id
                    self._place(t)
                    self._claimed[tid] = (t, self._clock() + left, str(ev.get("client", "")))
                    self._held[tid] = (f"target {tid} is stale: claimed in run {ev.get('claim_run', '?')}, before "
                                       "this server restarted; it returns to the queue when its lease runs out "
                                       "or its holder releases it")
                else:
                    self._place(t)
                    self._requeue(t, f"from run {ev.get('run', '?')}, unfinished when that server stopped",
                                  front=False)

    # -- identities: sessions of hello(), P2 client ids
    def new_session(self) -> str:
        """A new session id (``r<run>-<16 hex digits>``), known from now on (:meth:`known`)."""
        session = f"r{self.run}-{secrets.token_hex(8)}"
        with self._lock:
            self._know(f"s:{session}")
        return session

    def known(self, key: str, *, add: bool = False) -> bool:
        """Whether identity key ``key`` (``s:<session>`` or ``<ip>|n:<name>``) is known;
        ``add``: make it known. Known keys are the sessions ``hello()`` issued, the P2 client
        ids a host named itself with, and those of the pick log's claims (a robot program
        keeps its session across a server restart); at most :data:`MAX_IDENTITIES`."""
        with self._lock:
            if key in self._idents:
                self._idents.move_to_end(key)
                return True
            if add:
                self._know(key)
            return add

    def _known_from_log(self, owner: str) -> None:
        ip, _, k = owner.partition("|")
        if k.startswith("s:"):
            self._know(k)
        elif k.startswith("n:"):
            self._know(owner)

    def _know(self, key: str) -> None:
        self._idents[key] = None
        self._idents.move_to_end(key)
        if len(self._idents) > MAX_IDENTITIES:    # the least recently used that holds no claim goes
            holding = set()
            for _, _, owner in self._claimed.values():
                ip, _, k = owner.partition("|")
                holding.update((k, owner))
            for old in self._idents:
                if old not in holding and old != key:
                    del self._idents[old]
                    break

    # -- per-target bookkeeping: positions for the duplicate check, ended ids
    def _cell(self, p) -> tuple[int, int, int]:
        d = self.duplicate_distance_m or 1.0
        return (math.floor(p[0] / d), math.floor(p[1] / d), math.floor(p[2] / d))

    def _place(self, t: Target) -> None:
        """Keep ``t``'s position for the duplicate check (until it ends, then KEEP_ENDED more)."""
        cell = self._cell(t.position)
        self._grid.setdefault(cell, {})[t.id] = (t.frame, tuple(float(v) for v in t.position))
        self._cell_of[t.id] = cell

    def _unplace(self, target_id: int) -> None:
        cell = self._cell_of.pop(target_id, None)
        if cell is not None:
            entries = self._grid[cell]
            entries.pop(target_id, None)
            if not entries:
                del self._grid[cell]

    def _end(self, target_id: int, why: Optional[str] = None) -> None:
        """``target_id`` ended (reported; ``why`` for an earlier run's): its position is kept
        for the next KEEP_ENDED ended targets, then forgotten."""
        if why is not None:
            _keep(self._history, target_id, why)
        if target_id in self._cell_of:
            self._ended_at.append(target_id)
            while len(self._ended_at) > KEEP_ENDED:
                self._unplace(self._ended_at.popleft())

    def _duplicate(self, p, frame: str) -> Optional[tuple[int, float]]:
        if not self.duplicate_distance_m > 0:
            return None
        cx, cy, cz = self._cell(p)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    for tid, (fr, pos) in self._grid.get((cx + dx, cy + dy, cz + dz), {}).items():
                        d = math.dist(pos, p)
                        if d < self.duplicate_distance_m and not (frame and fr == frame):
                            return tid, d
        return None

    def _unclaim(self, target_id: int) -> tuple[Target, float, str]:
        """Pop a claim, and the P2 state that names it."""
        entry = self._claimed.pop(target_id)
        if self._p2_last.get(entry[2]) == target_id:
            del self._p2_last[entry[2]]
        return entry

    # -- producer side
    def reject(self, source: str, reason: str, position=None) -> None:
        """Record (and log) a target that the loop could not offer."""
        pos = None if position is None else tuple(float(a) for a in np.asarray(position, dtype=float).ravel())
        with self._lock:
            self.rejected.append(Rejection(source, reason, pos))
            self.rejected_total += 1
            self._write({"e": "reject", "source": source, "reason": reason})
        log.warning("rejected target from %s: %s", source or "?", reason)

    def offer(self, position: Sequence[float], axis: Optional[Sequence[float]] = None, *,
              class_name: str = CLASSES[0], score: float = 1.0, source: str = "",
              frame: str = "") -> Optional[Target]:
        """Queue a target at ``position`` (3,) m, base frame, approached along ``axis`` (3,).

        axis None -> straight down (base -z). ``frame`` names the frame it was seen in (""
        unknown: it may merge with any). Returns the queued :class:`Target`, or None when
        refused (reason logged, appended to :attr:`rejected`) or skipped (:attr:`skips`).
        """
        p = np.asarray(position, dtype=float).ravel()
        a = np.array([0.0, 0.0, -1.0]) if axis is None else np.asarray(axis, dtype=float).ravel()
        if p.shape != (3,) or a.shape != (3,):
            self.reject(source, f"position and axis need 3 values (got {p.size}, {a.size})")
            return None
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(a))):
            self.reject(source, f"non-finite position {p.tolist()} or axis {a.tolist()}", p)
            return None
        if np.linalg.norm(a) < 1e-9:
            self.reject(source, "zero approach axis", p)
            return None
        a = a / np.linalg.norm(a)
        picking = pose_vector(p, a)
        approach = pose_vector(p - self.approach_offset_m * a, a)
        for name, pose in (("picking", picking), ("approach", approach)):
            why = self.envelope.violation(pose)
            if why:
                self.reject(source, f"{name} pose outside the envelope: {why}", p)
                return None
        with self._lock:
            if source and (source in self._sources or source in self._run_sources):
                self.skips["logged"] += 1
                log.info("skipped %s: already in the pick log", source)
                return None
            if (dup := self._duplicate(p, frame)) is not None:
                self.skips["duplicate"] += 1
                log.info("skipped duplicate from %s: %.3f m from target %d", source or "?", dup[1], dup[0])
                return None
            target = Target(self._next_id, tuple(float(v) for v in picking), tuple(float(v) for v in approach),
                            class_name, float(score), source, frame)
            self._next_id += 1
            self._pending.append(target)
            self._place(target)
            if source:
                _keep(self._run_sources, source, None)
            self._log_target(target)
        return target

    def _target_event(self, t: Target, requeued_from: Optional[int] = None) -> dict:
        ev = {"e": "target", "id": t.id, "run": self.run, "source": t.source, "frame": t.frame,
              "picking": list(t.picking), "approach": list(t.approach), "class": t.class_name, "score": t.score}
        if requeued_from is not None:
            ev["requeued_from"] = requeued_from
        return ev

    def _log_target(self, t: Target) -> None:
        self._write(self._target_event(t))

    def _requeue(self, t: Target, why: str, *, front: bool = True) -> Target:
        new = replace(t, id=self._next_id)
        self._next_id += 1
        _keep(self._history, t.id, f"target {t.id} is stale: {why}; it was queued again as target {new.id}")
        self._unplace(t.id)                   # the berry's position lives on under its new id
        self._place(new)
        if front:
            self._pending.appendleft(new)
        else:
            self._pending.append(new)
        self.requeued += 1
        # ONE record: the old id retired and the new one queued together (a kill between two
        # writes would retire the berry for good)
        self._write({"e": "release", "id": t.id, "why": why, "new_id": new.id,
                     "target": self._target_event(new, requeued_from=t.id)})
        log.info("target %d back in the queue as target %d: %s", t.id, new.id, why)
        return new

    def _expire(self) -> None:
        now = self._clock()
        gone = sorted((tid for tid, (_, deadline, _) in self._claimed.items() if deadline <= now), reverse=True)
        for tid in gone:  # newest first to the head: the oldest ends up first
            t, _, client = self._unclaim(tid)
            self._held.pop(tid, None)
            self._requeue(t, f"its lease of {self.lease_s:g} s ran out without a report (client {_echo(client or '?')})")

    # -- consumer side
    def claim(self, *, client: str = "", via: str = "claim", p2: bool = False) -> Optional[Target]:
        """Pop the oldest pending target and lease it to ``client``; None when empty.

        ``client`` is the claimant's identity (:func:`owns`). ``p2``: P2's ``get_next_pose()``:
        the target this identity got from its previous ``get_next_pose()``, if still claimed,
        counts as done with :data:`P2_STATUS` -- this call proves that answer arrived.
        """
        with self._lock:
            self._expire()
            if p2:
                prev = self._p2_last.pop(client, None)
                if prev is not None and prev in self._claimed:
                    self._finish(prev, P2_STATUS)
            if not self._pending:
                return None
            t = self._pending.popleft()
            self._claimed[t.id] = (t, self._clock() + self.lease_s, client)
            self.served.append(t.id)
            self.served_total += 1
            if p2:
                self._p2_last[client] = t.id
            self._write({"e": "claim", "id": t.id, "via": via, "client": str(client)[:160], "lease_s": self.lease_s,
                         "run": self.run})
        return t

    def p2_migrate(self, old: str, new: str) -> None:
        """P2 identity ``old`` is ``new`` now (a retried call on a new connection proved it):
        the target it got from ``get_next_pose()`` moves with it -- never onto an identity
        that has one of its own (that one would be lost, never closed)."""
        with self._lock:
            if old == new or self._p2_last.get(new) in self._claimed:
                return
            target_id = self._p2_last.pop(old, None)
            entry = self._claimed.get(target_id) if target_id is not None else None
            if entry is not None:
                self._p2_last[new] = target_id
                self._claimed[target_id] = (entry[0], entry[1], new)

    def last_p2_target(self, client: str = "") -> int:
        """Id of the target ``client`` last got from ``get_next_pose()`` while still claimed, else -1."""
        with self._lock:
            self._expire()
            tid = self._p2_last.get(client, -1)
            return tid if tid in self._claimed else -1

    def _refuse(self, target_id: int, what: str, caller: Optional[str] = None) -> TargetRefused:
        entry = self._claimed.get(target_id)
        if entry is not None and not owns(entry[2], caller) and (what != "report_result" or target_id not in self._held):
            why = f"target {target_id} is claimed by another client"
            self.refusals += 1
            self._write({"e": "refused", "id": target_id, "call": what, "why": why, "client": _echo(caller)})
            log.warning("refused %s(%d) from %s: %s", what, target_id, _echo(caller), why)
            return TargetRefused(target_id, why, stale=False, not_owner=True)
        if target_id in self._held:
            why, stale = self._held[target_id], True
        elif target_id in self._results:
            why, stale = f"target {target_id} was already reported ({self._results[target_id]})", False
        elif target_id in self._history:
            why, stale = self._history[target_id], True
        elif any(t.id == target_id for t in self._pending):
            why, stale = f"target {target_id} is queued, not claimed", False
        elif 0 < target_id < self._next_id:
            why, stale = (f"target {target_id} ended earlier (only the last {KEEP_ENDED} ended targets are "
                          "remembered)"), True
        else:
            why, stale = f"target {target_id} is unknown", False
        self.refusals += 1
        self._write({"e": "refused", "id": target_id, "call": what, "why": why})
        log.warning("refused %s(%d): %s", what, target_id, why)
        return TargetRefused(target_id, why, stale=stale)

    def refused(self, call: str, why: str, *, target_id: Optional[int] = None, client: str = "") -> None:
        """Count and log a call refused before it reached a target (an unknown session)."""
        with self._lock:
            self.refusals += 1
            ev = {"e": "refused", "call": call, "why": why, "client": _echo(client)}
            if target_id is not None:
                ev["id"] = target_id
            self._write(ev)
        log.warning("refused %s from %s: %s", call, _echo(client), why)

    def claimed(self, target_id: int, *, client: Optional[str] = None) -> Target:
        """The target ``target_id`` claimed by ``client`` (None: no owner check; else
        :func:`owns`); :class:`TargetRefused` if it is not claimed now, or by another client."""
        with self._lock:
            self._expire()
            entry = self._claimed.get(target_id)
            if entry is None or target_id in self._held or not owns(entry[2], client):
                raise self._refuse(target_id, "pose", client)
            return entry[0]

    def _finish(self, target_id: int, status: str) -> None:
        self._unclaim(target_id)
        _keep(self._results, target_id, status)
        self._result_counts[status] += 1
        self._end(target_id)
        self._write({"e": "report", "id": target_id, "status": status})

    def report(self, target_id: int, status: str, *, client: Optional[str] = None) -> None:
        """Record ``status`` (one of :data:`RESULT_STATUSES`) for a target claimed by
        ``client`` (None: no owner check; else :func:`owns`)."""
        if status not in RESULT_STATUSES:
            raise ValueError(f"status must be one of {', '.join(RESULT_STATUSES)}, got {str(status)[:40]!r}")
        with self._lock:
            self._expire()
            entry = self._claimed.get(target_id)
            if entry is None or target_id in self._held or not owns(entry[2], client):
                raise self._refuse(target_id, "report_result", client)
            self._finish(target_id, status)

    def release(self, target_id: int, *, client: Optional[str] = None) -> int:
        """Give a claimed target back (a robot that will not pick it); returns its new id.
        Only its holder may (``client`` None: no check): a target held from an earlier run
        returns early only when the client that claimed it then releases it."""
        with self._lock:
            self._expire()
            entry = self._claimed.get(target_id)
            if entry is None or not owns(entry[2], client) or (target_id in self._held and client is not None
                                                                and entry[2] != client):
                raise self._refuse(target_id, "release_target", client)
            t, _, owner = self._unclaim(target_id)
            self._held.pop(target_id, None)
            return self._requeue(t, f"released by client {_echo(owner or '?')}").id

    def pending(self) -> int:
        with self._lock:
            self._expire()
            return len(self._pending)

    def in_flight(self) -> int:
        with self._lock:
            self._expire()
            return len(self._claimed)

    @property
    def results(self) -> dict[int, str]:
        """Status by id of the last :data:`KEEP_ENDED` reports (every count: :meth:`summary`)."""
        with self._lock:
            return dict(self._results)

    def summary(self) -> dict:
        """Counts of this run: served, results by status, pending, in flight, requeued, refusals, rejected."""
        with self._lock:
            return {"run": self.run, "served": self.served_total, "results": dict(self._result_counts),
                    "pending": len(self._pending), "in_flight": len(self._claimed), "requeued": self.requeued,
                    "refused": self.refusals, "rejected": self.rejected_total, "skipped": dict(self.skips)}

    def sizes(self) -> dict[str, int]:
        """Entries of every per-target and per-client structure (flat over a long shift)."""
        with self._lock:
            return {"pending": len(self._pending), "claimed": len(self._claimed), "held": len(self._held),
                    "results": len(self._results), "history": len(self._history), "positions": len(self._cell_of),
                    "grid_cells": len(self._grid), "ended_positions": len(self._ended_at),
                    "run_sources": len(self._run_sources), "p2_last": len(self._p2_last),
                    "identities": len(self._idents), "served": len(self.served), "rejected": len(self.rejected)}


def _keep(d: OrderedDict, key, value, limit: int = KEEP_ENDED) -> None:
    """``d[key] = value``, the oldest entries dropped beyond ``limit``."""
    d[key] = value
    d.move_to_end(key)
    while len(d) > limit:
        d.popitem(last=False)
