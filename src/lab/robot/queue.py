"""The target queue between the picking loop (producer) and the XML-RPC server (consumer)."""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from ..schema import CLASSES
from .config import RobotConfig
from .geometry import Envelope, pose_struct, pose_vector

__all__ = ["RESULT_STATUSES", "Target", "Rejection", "TargetQueue"]

log = logging.getLogger(__name__)

#: what ``report_result`` accepts
RESULT_STATUSES: tuple[str, ...] = ("picked", "failed", "unreachable", "skipped")


@dataclass(frozen=True)
class Target:
    """A servable target. picking, approach : (6,) UR poses (m, rad) in the base frame."""

    id: int
    picking: tuple[float, ...]
    approach: tuple[float, ...]
    class_name: str = CLASSES[0]
    score: float = 1.0
    source: str = ""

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


class TargetQueue:
    """Thread-safe FIFO of targets, filled by the picking loop, drained by the server.

    A target moves pending -> claimed (served) -> reported. :meth:`offer` refuses, with a
    logged reason, any target whose picking or approach pose is outside ``envelope`` or not
    finite, and skips any within ``duplicate_distance_m`` of a target already accepted in
    this session -- pending, being picked or reported: the same berry seen in a later frame
    is offered once, whatever the timing of the robot (start a new session to retry
    berries that failed).

    >>> q = TargetQueue(Envelope((0.1, -0.5, 0.0), (0.8, 0.5, 0.9), 0.2, None),
    ...                 approach_offset_m=0.08, duplicate_distance_m=0.02)
    >>> q.offer([0.4, 0.0, 0.4], [1, 0, 0]).approach[:3]
    (0.32, 0.0, 0.4)
    >>> q.offer([0.41, 0.0, 0.4], [1, 0, 0]) is None, q.pending()  # 1 cm away: the same berry
    (True, 1)
    """

    def __init__(self, envelope: Envelope, *, approach_offset_m: float, duplicate_distance_m: float):
        if not (approach_offset_m >= 0 and duplicate_distance_m >= 0):
            raise ValueError("approach_offset_m and duplicate_distance_m must be >= 0")
        self.envelope = envelope
        self.approach_offset_m = float(approach_offset_m)
        self.duplicate_distance_m = float(duplicate_distance_m)
        self._lock = threading.Lock()
        self._pending: deque[Target] = deque()
        self._claimed: dict[int, Target] = {}
        self._results: dict[int, str] = {}
        self._positions: list[tuple[int, tuple[float, float, float]]] = []  # every target accepted
        self._next_id = 1
        self.rejected: list[Rejection] = []
        self.served: list[int] = []

    @classmethod
    def from_config(cls, cfg: RobotConfig) -> "TargetQueue":
        """An empty queue with the envelope, approach offset and duplicate distance of ``cfg``."""
        return cls(Envelope.from_config(cfg.envelope), approach_offset_m=cfg.approach_offset_m,
                   duplicate_distance_m=cfg.duplicate_distance_m)

    # -- producer side
    def reject(self, source: str, reason: str, position=None) -> None:
        """Record (and log) a target that the loop could not offer."""
        pos = None if position is None else tuple(float(a) for a in np.asarray(position, dtype=float).ravel())
        with self._lock:
            self.rejected.append(Rejection(source, reason, pos))
        log.warning("rejected target from %s: %s", source or "?", reason)

    def offer(self, position: Sequence[float], axis: Optional[Sequence[float]] = None, *,
              class_name: str = CLASSES[0], score: float = 1.0, source: str = "") -> Optional[Target]:
        """Queue a target at ``position`` (3,) m, base frame, approached along ``axis`` (3,).

        axis None -> straight down (base -z). Returns the queued :class:`Target`, or None
        when refused (the reason is logged and appended to :attr:`rejected`).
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
            for tid, pos in self._positions:
                d = math.dist(pos, p)
                if d < self.duplicate_distance_m:
                    dup = tid
                    break
            else:
                dup = None
                target = Target(self._next_id, tuple(float(v) for v in picking),
                                tuple(float(v) for v in approach), class_name, float(score), source)
                self._next_id += 1
                self._pending.append(target)
                self._positions.append((target.id, tuple(float(v) for v in p)))
        if dup is not None:
            log.info("skipped duplicate from %s: %.3f m from target %d", source or "?", d, dup)
            return None
        return target

    # -- consumer side
    def claim(self) -> Optional[Target]:
        """Pop the oldest pending target and mark it claimed; None when empty."""
        with self._lock:
            if not self._pending:
                return None
            t = self._pending.popleft()
            self._claimed[t.id] = t
            self.served.append(t.id)
        return t

    def claimed(self, target_id: int) -> Target:
        with self._lock:
            t = self._claimed.get(target_id)
        if t is None:
            raise KeyError(target_id)
        return t

    def report(self, target_id: int, status: str) -> None:
        if status not in RESULT_STATUSES:
            raise ValueError(f"status must be one of {', '.join(RESULT_STATUSES)}, got {status!r}")
        with self._lock:
            t = self._claimed.pop(target_id, None)
            if t is None:
                raise KeyError(target_id)
            self._results[target_id] = status

    def pending(self) -> int:
        with self._lock:
            return len(self._pending)

    def in_flight(self) -> int:
        with self._lock:
            return len(self._claimed)

    @property
    def results(self) -> dict[int, str]:
        with self._lock:
            return dict(self._results)
