"""Synthetic Dataset-1: RGB-D scenes of strawberry clusters as a Realsense D435i sees them.

Every berry is a 3-D body, a surface of revolution about its axis (calyx -> tip) with
radius profile

    r(s) = R * g(s / L),   g(u) = u^a (1 - u)^b / (u*^a (1 - u*)^b),   u* = a / (a + b)

(``a = b = 0.5`` and ``R = L / 2`` is a sphere; small ``a`` gives broad shoulders, ``b``
near 1 a conical tip). Its volume ``V = pi R^2 L B(2a+1, 2b+1) / (u*^a (1-u*)^b)^2`` is
known in closed form (:func:`berry_volume` integrates it numerically and the tests check
one against the other), so the weight truth is ``V x density`` with the density drawn per
berry from ``params.synth.berry.density_g_cm3``.

Scenes are rendered by vectorised numpy ray casting into a z-buffer: berry flesh by ray
marching the implicit surface (then bisection), calyx sepals as flat ellipsoids, the
peduncle as capsules, serrated leaflets as planes, and a background plane. Instance masks,
key-point visibility (COCO 0/1/2) and the depth map all come from that one z-buffer.

Depth follows a D435i model (:func:`depth_noise`, :func:`depth_holes`): stereo RMS error
``sigma_z = z^2 s / (f B)`` (:func:`lab.camera.stereo_depth_sd`; Intel, "Tuning depth
cameras for best performance"; ``s``, ``B`` and the depth unit in ``params.synth.depth_noise``),
quantised to the depth unit, and holes (0) in the stereo occlusion shadow left of foreground
objects, at depth discontinuities, on specular spots and by random dropout.

Every function takes the typed ``synth`` section (:class:`SynthConfig`, built by
``lab.params.load_config(SynthConfig, params, section="synth")``) or explicit values from it;
params.yaml is the only place a value lives. The package, one job per module:

- :mod:`~lab.synth.dataset1.config`      the schema of the ``synth`` section
- :mod:`~lab.synth.dataset1.berry`       the body: profile, volume, :class:`Berry`, 3-D key-points
- :mod:`~lab.synth.dataset1.depth`       the D435i depth noise and holes
- :mod:`~lab.synth.dataset1.placement`   :class:`Leaf`, :class:`Scene`, :func:`sample_scene`
- :mod:`~lab.synth.dataset1.render`      ray casting and shading, :func:`render_scene`
- :mod:`~lab.synth.dataset1.annotate`    masks, polygons, key-point visibility, label rows
- :mod:`~lab.synth.dataset1.generate`    :func:`make_sample`, :func:`write_sample`, :func:`generate_dataset1`
- :mod:`~lab.synth.dataset1.oracle`      the density ceiling
- :mod:`~lab.synth.dataset1.metrics`     the stage's measurements (depth-noise study, hole fraction, metrics)

Per sample ``<stem>`` the output folder holds (P1 Dataset-1 layout):

- ``<stem>_rgb.png``       (H, W, 3) uint8 RGB colour image
- ``<stem>_rdepth.npy``    (H, W) uint16 depth, mm, 0 = hole (aligned to colour)
- ``<stem>_bgremoved.png`` colour with every pixel whose depth is 0 or > ``clip_m`` black
- ``<stem>_odepth.png``    colourised depth (JET over ``odepth_range_m``, holes black)
- ``<stem>_pc.ply``        coloured point cloud, camera frame, m (depth <= ``clip_m``,
  every ``pc_stride``-th pixel)
- ``<stem>_label.npy``     (n_berries, 7) float64, one row per annotated berry:

  ====  =====================================================================
  col   meaning
  ====  =====================================================================
  0     berry id (equals the JSON annotation's ``berry_id``)
  1     weight, g
  2     class id (lab.schema: 0 pluckable, 1 unpluckable)
  3     visible mask area, pixels
  4     median measured depth on the visible mask, mm (0 if all holes)
  5     marked x, pixels (projected 3-D centroid, moved onto the visible mask)
  6     marked y, pixels
  ====  =====================================================================

- ``<stem>.json``          Detectron-2 dataset dict (format of the real annotations)
- ``<stem>_truth.json``    evaluation-only truth (volume, density, 3-D key-points, pose)

plus ``index.json`` (stems and the params used).
"""

from .annotate import annotate_scene
from .berry import RIPENESS_STAGES, Berry, berry_keypoints_3d, berry_volume, berry_volume_analytic, profile_radius
from .config import (
    BerryConfig,
    DensityConfig,
    DepthNoiseConfig,
    LeavesConfig,
    RipenessConfig,
    ShadingConfig,
    SynthConfig,
    camera_model,
    depth_focal_px,
)
from .depth import depth_holes, depth_noise
from .generate import LABEL_COLUMNS, SAMPLE_SUFFIXES, generate_dataset1, make_sample, write_sample
from .metrics import HOLE_FRACTION_IMAGES, NOISE_STUDY_Z_M, depth_noise_study, hole_fraction, stage_metrics
from .oracle import oracle_pcw, oracle_pcw_expected
from .placement import Leaf, Scene, sample_scene
from .render import render_scene
from .report import check_dataset1, depth_noise_model, keypoint_visibility, pcw_ceiling, ripeness_table

__all__ = [
    # config
    "ShadingConfig",
    "SynthConfig",
    "BerryConfig",
    "DensityConfig",
    "RipenessConfig",
    "LeavesConfig",
    "DepthNoiseConfig",
    "camera_model",
    "depth_focal_px",
    # the body
    "RIPENESS_STAGES",
    "Berry",
    "profile_radius",
    "berry_volume",
    "berry_volume_analytic",
    "berry_keypoints_3d",
    # depth model
    "depth_noise",
    "depth_holes",
    # scene, render, annotation
    "Leaf",
    "Scene",
    "sample_scene",
    "render_scene",
    "annotate_scene",
    # the data set
    "SAMPLE_SUFFIXES",
    "LABEL_COLUMNS",
    "make_sample",
    "write_sample",
    "generate_dataset1",
    # the density ceiling and the stage's measurements
    "oracle_pcw",
    "oracle_pcw_expected",
    "NOISE_STUDY_Z_M",
    "HOLE_FRACTION_IMAGES",
    "depth_noise_study",
    "hole_fraction",
    "stage_metrics",
    # the notebook's tables and checks
    "ripeness_table",
    "pcw_ceiling",
    "depth_noise_model",
    "keypoint_visibility",
    "check_dataset1",
]
