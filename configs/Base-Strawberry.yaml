# Shared by every lab model, merged after the zoo base and before the backbone file.
# Class / key-point counts, OKS sigmas and the flip map come from lab.schema (set in code).
MODEL:
  WEIGHTS: ""            # from scratch: no pretrained weights can be downloaded
  MASK_ON: True
  KEYPOINT_ON: True
  BACKBONE:
    FREEZE_AT: 0         # train every stage (nothing pretrained to keep)
  PIXEL_STD: [57.375, 57.120, 58.395]   # from scratch: normalise by the std too
  RESNETS:
    NORM: "GN"           # random init + FrozenBN diverges; GN as the zoo's Misc/scratch_*
    STRIDE_IN_1X1: False
  ROI_MASK_HEAD:
    NORM: "GN"
  ROI_KEYPOINT_HEAD:
    NAME: "StrawberryKRCNNHead"   # lab.detection.heads: contiguous heat-maps (channels_last safe)
INPUT:
  RANDOM_FLIP: "horizontal"   # key-points flipped with the schema's flip map
SOLVER:
  IMS_PER_BATCH: 2
  BASE_LR: 0.001
  WARMUP_ITERS: 100
  CHECKPOINT_PERIOD: 1000000   # only model_final.pth
TEST:
  EVAL_PERIOD: 0               # evaluate once, after the last iteration
  DETECTIONS_PER_IMAGE: 50
DATALOADER:
  NUM_WORKERS: 0
  FILTER_EMPTY_ANNOTATIONS: True
VERSION: 2
