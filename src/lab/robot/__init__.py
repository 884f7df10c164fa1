"""Serve picking targets to a Universal Robots arm over XML-RPC (P2's robot loop, made safe).

P2 closes the loop with a UR5e: the robot program opens
``rpc_factory("xmlrpc", "http://HOST:50000")`` and calls ``get_next_pose()`` on a Python
``SimpleXMLRPCServer`` that answers ``[x, y, z, 0, 0, 0]`` in millimetres, which the robot
program divides by 1000. Here the server answers a UR *pose struct*
``{x, y, z, rx, ry, rz}`` -- metres and axis-angle radians in the robot base frame, the
form URScript turns straight into a ``p[...]`` pose -- with the tool's z axis along the
berry's approach axis, so the robot program does no unit conversion and no orientation
guess-work.

Pieces (pure functions first, sockets and files at the edges):

- :class:`Envelope`: the workspace safety envelope (axis-aligned box in the base frame,
  minimum and optional maximum distance from the base origin). No pose outside it and no
  NaN / infinite value is ever queued, so none is ever served.
- :class:`TargetQueue`: thread-safe FIFO of :class:`Target` s with *leases*: a claimed
  target comes back (under a new id) after ``lease_s`` without a report or on
  ``release_target``; duplicates (within ``duplicate_distance_m`` of a target accepted from
  another frame) are skipped; every rejection is logged with its reason.
- :class:`PickLog`: append-only JSON Lines of every target, claim, release, report and
  refusal, flushed per event; a restart replays it (picked berries never again, unfinished
  ones queued again, old ids refused as stale).
- :class:`TargetServer`: threaded XML-RPC server (standard library, HTTP/1.1 keep-alive,
  IPv4 or IPv6), backlog :data:`LISTEN_BACKLOG`, at most ``max_connections`` connections
  (HTTP 503 beyond), bounded request size (413) and time (``request_timeout_s`` for a whole
  request, ``connection_timeout_s`` idle), DOCTYPE / entities refused, echoes bounded;
  refuses the controller's own ports (29999, 30001-30004).
- The picking loop: :func:`iter_frames` (a Dataset-1 folder read through
  :mod:`lab.datasets`, or a folder of pictures) -> a detector (:class:`AnnotationDetector`
  or :class:`ModelDetector`, any callable ``frame -> list[Instance]``) -> picking points ->
  3-D camera frame from depth (:func:`lab.camera.depth_at` over at least ``min_valid_px``
  valid pixels, :func:`lab.camera.backproject_depth`) -> base frame via :func:`camera_pose`
  (a :class:`lab.camera.RigidTransform`) -> :meth:`TargetQueue.offer`. One frame:
  :func:`frame_targets` (rgb, depth, camera -> :class:`Candidate` s).

XML-RPC methods (see :data:`METHODS`):

=========================== ==============================================================
``hello()``                 a new session id for one robot program (optional argument
                            ``session`` of the calls below: its targets are then its own).
``get_next_pose([cid])``    P2's call, P2's answer: ``[x, y, z, 0, 0, 0]`` in **mm** (picking
                            point, base frame); :data:`P2_EMPTY_POSE` (z = -1e6 mm, 1 km
                            below the base: unreachable, never a motion) when none. The
                            client is ``cid`` when given, else the connection. Its target
                            counts as done (:data:`P2_STATUS`) at its next
                            ``get_next_pose()`` (which proves the answer arrived) unless
                            reported first.
``get_last_target_id([cid])`` id of the target this client last got from ``get_next_pose()``
                            (still claimed), else -1: a P2 program can report it.
``get_next_target([s])``   ``{id, approach, picking, class, score, source}``; ``id`` = -1
                            and both poses = :data:`EMPTY_POSE` when the queue is empty.
``get_next_target_id([s])`` claims the next target and returns its id (-1 when empty) --
                            for URScript, which reads scalars and poses, not nested
                            structs; follow with the two calls below.
``get_approach_pose(id[, s])`` approach pose of a target claimed by this caller (fault 7 else).
``get_picking_pose(id[, s])`` picking pose of a target claimed by this caller (fault 7 else).
``report_result(id, st[, s])`` ``st`` in :data:`RESULT_STATUSES`; returns True.
``release_target(id[, s])`` give a claimed target back; returns the id it is queued under.
``targets_pending()``       number of targets still queued (not yet claimed).
``system.listMethods()``    the names above.
=========================== ==============================================================

Errors are XML-RPC faults with the codes ``FAULT_*`` of :mod:`lab.robot.protocol`: 1 unknown
method, 2 bad arguments, 3 unknown / not claimed / already reported id, 4 stale id (an
earlier run, an expired lease, a released target), 5 not an XML-RPC call (malformed,
DOCTYPE / entity declarations), 6 internal error (logged; the message names nothing
inside), 7 a target claimed by another client (another session, address or connection) or a
session ``hello()`` never issued, 8 a retried call whose first run is still running (retry
later; it is never run twice). A retried call whose first answer was never written gets that
answer, not a second run (also while the first still runs: it waits for it). An
oversized body is answered HTTP 413, no Content-Length 411, over the connection
cap 503 (``xmlrpc.client.ProtocolError`` on the client). The server keeps answering after
any of them. Doubles are written as plain decimals (the XML-RPC spec has no exponent).

Layout (one job a file): ``config`` (schema of the ``robot`` section of params.yaml),
``poses`` (envelope, camera pose, tool rotation, pose structs), ``frames`` (frame
sources), ``detectors``, ``queue`` (leases), ``picklog``, ``protocol`` (XML-RPC parsing,
faults, doubles), ``answers`` (replayed answers: exactly once), ``handler`` (one HTTP
connection), ``server``, ``loop`` (:func:`frame_targets`, :func:`fill_queue`, :func:`serve`),
``cli`` (``python -m lab serve``). Every value comes from params.yaml through
:class:`RobotConfig`; the CLI's flags replace keys of that section before it is validated.
"""

from .cli import add_arguments, config_from_args, main
from .config import Approach, EnvelopeConfig, ExtrinsicsParams, RobotConfig
from .detectors import AnnotationDetector, Instance, ModelDetector, make_detector
from .frames import Frame, frame_source, iter_camera_frames, iter_frames
from .poses import (
    EMPTY_POSE,
    P2_EMPTY_POSE,
    Envelope,
    camera_pose,
    load_extrinsics,
    p2_pose,
    pose_struct,
    pose_vector,
    tool_rotation,
)
from .loop import Candidate, build_loop, fill_queue, frame_targets, serve
from .picklog import LogState, PickLog, replay
from .protocol import (
    FAULT_BAD_ARGUMENTS,
    FAULT_BAD_REQUEST,
    FAULT_BUSY,
    FAULT_INTERNAL,
    FAULT_NOT_OWNER,
    FAULT_STALE_TARGET,
    FAULT_UNKNOWN_METHOD,
    FAULT_UNKNOWN_TARGET,
)
from .queue import P2_STATUS, RESULT_STATUSES, Rejection, Target, TargetQueue, TargetRefused, owns
from .server import IDEMPOTENT, LISTEN_BACKLOG, METHODS, RESERVED_PORTS, TargetServer, check_port

__all__ = [
    "RobotConfig",
    "EnvelopeConfig",
    "ExtrinsicsParams",
    "Approach",
    "EMPTY_POSE",
    "P2_EMPTY_POSE",
    "RESULT_STATUSES",
    "P2_STATUS",
    "RESERVED_PORTS",
    "LISTEN_BACKLOG",
    "METHODS",
    "FAULT_UNKNOWN_METHOD",
    "FAULT_BAD_ARGUMENTS",
    "FAULT_UNKNOWN_TARGET",
    "FAULT_STALE_TARGET",
    "FAULT_BAD_REQUEST",
    "FAULT_INTERNAL",
    "FAULT_NOT_OWNER",
    "FAULT_BUSY",
    "IDEMPOTENT",
    "owns",
    "check_port",
    "p2_pose",
    "TargetRefused",
    "PickLog",
    "LogState",
    "replay",
    "Candidate",
    "frame_targets",
    "Envelope",
    "camera_pose",
    "load_extrinsics",
    "tool_rotation",
    "pose_vector",
    "pose_struct",
    "Instance",
    "Frame",
    "Target",
    "Rejection",
    "TargetQueue",
    "TargetServer",
    "AnnotationDetector",
    "ModelDetector",
    "make_detector",
    "iter_frames",
    "iter_camera_frames",
    "frame_source",
    "fill_queue",
    "build_loop",
    "serve",
    "config_from_args",
    "add_arguments",
    "main",
]
