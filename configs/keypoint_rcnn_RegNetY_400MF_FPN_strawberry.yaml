# RegNetY-400MF-FPN: the robot's CPU-sized backbone (issue 21), beside P1's three. Base
# COCO-Keypoints/keypoint_rcnn_R_50_FPN_3x.yaml with the trunk swapped for Detectron-2's RegNet
# (lab.detection.backbones.build_regnet_fpn_backbone; RegNetY-400MF of Radosavovic et al. 2020:
# d 16, w_a 27.89, w_0 48, w_m 2.09, group width 8, squeeze-and-excitation 0.25), + mask head, GN, scratch.
MODEL:
  BACKBONE:
    NAME: "build_regnet_fpn_backbone"
  REGNETS:
    DEPTH: 16
    W_A: 27.89
    W_0: 48
    W_M: 2.09
    GROUP_WIDTH: 8
    SE_RATIO: 0.25
    OUT_FEATURES: ["s1", "s2", "s3", "s4"]
  FPN:
    IN_FEATURES: ["s1", "s2", "s3", "s4"]
    NORM: "GN"
  ROI_BOX_HEAD:
    NAME: "FastRCNNConvFCHead"
    NUM_CONV: 4
    NUM_FC: 1
    NORM: "GN"
VERSION: 2
