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
- :class:`TargetQueue`: thread-safe FIFO of :class:`Target` s; duplicates (picking position
  within ``duplicate_distance_m`` of a target already accepted this session) are skipped;
  every rejection is logged with its reason and kept in ``queue.rejected``.
- :class:`TargetServer`: threaded XML-RPC server (standard library, HTTP/1.1 keep-alive),
  bounded request size (413 beyond ``max_request_bytes``), idle connections closed after
  ``connection_timeout_s``; refuses the controller's own ports (29999, 30001-30004).
- The picking loop: :func:`iter_frames` (a Dataset-1 folder read through
  :mod:`lab.datasets`, or a folder of pictures) -> a detector (:class:`AnnotationDetector`
  or :class:`ModelDetector`, any callable ``frame -> list[Instance]``) -> picking points ->
  3-D camera frame from depth (:func:`lab.camera.depth_at`, :func:`lab.camera.backproject_depth`)
  -> base frame via :func:`camera_pose` (a :class:`lab.camera.RigidTransform`) ->
  :meth:`TargetQueue.offer`.

XML-RPC methods (see :data:`METHODS`):

=========================== ==============================================================
``get_next_pose()``         next target's picking pose struct; :data:`EMPTY_POSE` (all
                            zeros) when none is queued. P2-compatible; the zero pose can
                            never be a real target because the envelope keeps every
                            target at least ``min_distance_m`` from the base origin.
``get_next_target()``       ``{id, approach, picking, class, score, source}``; ``id`` = -1
                            and both poses = :data:`EMPTY_POSE` when the queue is empty.
``get_next_target_id()``    claims the next target and returns its id (-1 when empty) --
                            for URScript, which reads scalars and poses, not nested
                            structs; follow with the two calls below.
``get_approach_pose(id)``   approach pose of a claimed target.
``get_picking_pose(id)``    picking pose of a claimed target.
``report_result(id, s)``    ``s`` in :data:`RESULT_STATUSES`; returns True.
``targets_pending()``       number of targets still queued (not yet claimed).
``system.listMethods()``    the names above.
=========================== ==============================================================

Errors are XML-RPC faults with the codes ``FAULT_*`` of :mod:`lab.robot.server` (an unknown method, wrong
argument count or types, an unknown or already reported id); an oversized request body is
answered with HTTP 413 (``xmlrpc.client.ProtocolError`` on the client). The server keeps
answering after any of them.

Layout (one job a file): ``config`` (schema of the ``robot`` section of params.yaml),
``geometry`` (envelope, camera pose, tool rotation, pose structs), ``frames`` (frame
sources), ``detectors``, ``queue``, ``server``, ``loop`` (:func:`fill_queue`, :func:`serve`),
``cli`` (``python -m lab serve``). Every value comes from params.yaml through
:class:`RobotConfig`; the CLI's flags replace keys of that section before it is validated.
"""

from .cli import add_arguments, config_from_args, main
from .config import Approach, EnvelopeConfig, RobotConfig
from .detectors import AnnotationDetector, Instance, ModelDetector, make_detector
from .frames import Frame, frame_source, iter_camera_frames, iter_frames
from .geometry import EMPTY_POSE, Envelope, camera_pose, load_extrinsics, pose_struct, pose_vector, tool_rotation
from .loop import build_loop, fill_queue, serve
from .queue import RESULT_STATUSES, Rejection, Target, TargetQueue
from .server import (
    FAULT_BAD_ARGUMENTS,
    FAULT_UNKNOWN_METHOD,
    FAULT_UNKNOWN_TARGET,
    METHODS,
    RESERVED_PORTS,
    TargetServer,
)

__all__ = [
    "RobotConfig",
    "EnvelopeConfig",
    "Approach",
    "EMPTY_POSE",
    "RESULT_STATUSES",
    "RESERVED_PORTS",
    "METHODS",
    "FAULT_UNKNOWN_METHOD",
    "FAULT_BAD_ARGUMENTS",
    "FAULT_UNKNOWN_TARGET",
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
