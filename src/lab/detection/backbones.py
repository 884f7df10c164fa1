"""CPU-sized backbones for the robot's detector, registered for Detectron-2's yacs configs on demand
(:func:`register_backbones`), so that importing the package needs no detectron2.

Detectron-2 v0.6 ships RegNet (:class:`detectron2.modeling.backbone.regnet.RegNet`, :paper:`dds`)
but builds it only from its LazyConfigs; ``build_regnet_fpn_backbone`` is the yacs builder: the
RegNet trunk of ``MODEL.REGNETS`` (the design-space parameters of Radosavovic et al. 2020, Table
of RegNetX / RegNetY models) under Detectron-2's own FPN (``MODEL.FPN.*``) with its ``LastLevelMaxPool``.
A shallow ResNet-FPN needs no builder: ``MODEL.RESNETS.DEPTH: 18`` with ``RES2_OUT_CHANNELS: 64``.
"""

from __future__ import annotations

__all__ = ["add_regnet_config", "register_backbones"]


def add_regnet_config(cfg) -> None:
    """Add ``cfg.MODEL.REGNETS`` (the RegNet design parameters; None until a config file sets them)."""
    from detectron2.config import CfgNode as CN

    if "REGNETS" in cfg.MODEL:
        return
    cfg.MODEL.REGNETS = CN()
    cfg.MODEL.REGNETS.DEPTH = 0            # total blocks d
    cfg.MODEL.REGNETS.W_A = 0.0            # width slope w_a
    cfg.MODEL.REGNETS.W_0 = 0              # initial width w_0
    cfg.MODEL.REGNETS.W_M = 0.0            # width multiplier w_m (quantisation)
    cfg.MODEL.REGNETS.GROUP_WIDTH = 0      # channels per group of the group convolutions
    cfg.MODEL.REGNETS.STEM_WIDTH = 32
    cfg.MODEL.REGNETS.BOTTLENECK_RATIO = 1.0
    cfg.MODEL.REGNETS.SE_RATIO = 0.0       # > 0: RegNetY (squeeze-and-excitation)
    cfg.MODEL.REGNETS.OUT_FEATURES = ["s1", "s2", "s3", "s4"]


def register_backbones() -> None:
    """Register ``build_regnet_fpn_backbone`` in Detectron-2's ``BACKBONE_REGISTRY`` (idempotent)."""
    import math

    from torch import nn
    from detectron2.modeling import BACKBONE_REGISTRY

    if "build_regnet_fpn_backbone" in BACKBONE_REGISTRY:
        return
    from detectron2.modeling.backbone.fpn import FPN, LastLevelMaxPool
    from detectron2.modeling.backbone.regnet import RegNet, ResBottleneckBlock, SimpleStem

    @BACKBONE_REGISTRY.register()
    def build_regnet_fpn_backbone(cfg, input_shape):
        """RegNet trunk (``MODEL.REGNETS``, norm ``MODEL.RESNETS.NORM``) + FPN (``MODEL.FPN``)."""
        r = cfg.MODEL.REGNETS
        norm = cfg.MODEL.RESNETS.NORM
        if norm == "GN":  # RegNet widths (24, 56, 152, ...) are not multiples of 32: gcd(width, 32) groups
            def norm(channels):
                return nn.GroupNorm(math.gcd(int(channels), 32), channels)
        if r.DEPTH <= 0 or r.W_0 <= 0:
            raise ValueError("MODEL.REGNETS: DEPTH and W_0 must be set by the backbone's config file")
        trunk = RegNet(stem_class=SimpleStem, stem_width=int(r.STEM_WIDTH), block_class=ResBottleneckBlock,
                       depth=int(r.DEPTH), w_a=float(r.W_A), w_0=int(r.W_0), w_m=float(r.W_M),
                       group_width=int(r.GROUP_WIDTH), bottleneck_ratio=float(r.BOTTLENECK_RATIO),
                       se_ratio=float(r.SE_RATIO), freeze_at=int(cfg.MODEL.BACKBONE.FREEZE_AT),
                       norm=norm, out_features=list(r.OUT_FEATURES))
        return FPN(bottom_up=trunk, in_features=cfg.MODEL.FPN.IN_FEATURES, out_channels=cfg.MODEL.FPN.OUT_CHANNELS,
                   norm=cfg.MODEL.FPN.NORM, top_block=LastLevelMaxPool(), fuse_type=cfg.MODEL.FPN.FUSE_TYPE)
